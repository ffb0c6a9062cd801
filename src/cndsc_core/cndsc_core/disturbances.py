"""Disturbances of a run: measurement noise, input disturbances and an impaired link.

Everything random is drawn once, at the start of a run, from one seed (numpy's PCG64 with
independent child streams per model), so a run is a pure function of its settings and its
seed: the lockstep graph and the in-process loop see the same numbers, and two controllers
compared on one seed meet the same realisation.

The models, per step k = 0..N (t_k = k·dt):

* measurement noise: the controller's sample is x(t_k) + σ ⊙ w_k, w_k ~ N(0, I);
* input disturbance d_k, summed over the given specs and held over [t_k, t_{k+1}):
  ``step:amplitude=A,time=T`` (A for t_k >= T), ``sine:amplitude=A,frequency=W[,phase=P]``
  (A sin(W t_k + P), W in rad/s), ``noise:std=S[,cutoff=F]`` (white, or band-limited by a
  first-order low-pass of cutoff F [Hz] whose output keeps the std S), ``impulse:amplitude=
  A,time=T`` (A during the one step that holds T);
* the link, plant → controller: the sample delivered at step k is the one measured at
  k − ``delay_steps`` (the sample of step 0 before that), and at step k >= 1 it is dropped
  with probability ``drop_prob``: the controller gets nothing and holds its last sample;
* the link, controller → plant: the control sent at step j arrives at j +
  ``control_delay_steps``; it is dropped with probability ``control_drop_prob`` (drawn per
  arrival step); a step with nothing arriving applies the last control that did (0 before
  any). The plant applies u_held + d_k, through the actuator when it has limits
  (:mod:`cndsc_core.actuator`).

No ROS import.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from cndsc_core.actuator import Actuator
from cndsc_core.checks import ParameterError, finite_scalar
from cndsc_core.schema import DISTURBANCE_PARAMETERS

__all__ = ['PARAMETER_NAMES', 'INPUT_KINDS', 'InputDisturbance', 'parse_input_disturbance',
           'Disturbances', 'Realisation', 'LinkInput', 'Link']

#: The plant node's disturbance parameters, as :meth:`Disturbances.from_parameters` takes
#: them (the run options of the same names set them).
PARAMETER_NAMES = tuple(DISTURBANCE_PARAMETERS)
#: Each input disturbance kind: its keys, and which of them must be given.
INPUT_KINDS: dict[str, dict[str, tuple[str, ...]]] = {
    'step': {'keys': ('amplitude', 'time'), 'required': ('amplitude', 'time')},
    'sine': {'keys': ('amplitude', 'frequency', 'phase'), 'required': ('amplitude',
                                                                       'frequency')},
    'noise': {'keys': ('std', 'cutoff'), 'required': ('std',)},
    'impulse': {'keys': ('amplitude', 'time'), 'required': ('amplitude', 'time')},
}


@dataclass(frozen=True)
class InputDisturbance:
    """One additive input disturbance (see the module docstring for the kinds).

    Attributes
    ----------
    kind : str
        'step', 'sine', 'noise' or 'impulse'.
    values : dict
        Its keys: amplitude, time [s], frequency [rad/s], phase [rad], std, cutoff [Hz].
    """

    kind: str
    values: dict[str, float] = field(default_factory=dict)

    def spec(self) -> str:
        """The spec string, e.g. 'step:amplitude=0.5,time=5'."""
        return self.kind + ':' + ','.join(f'{k}={v:g}' for k, v in self.values.items())


def parse_input_disturbance(text: object, name: str = 'input_disturbance') -> InputDisturbance:
    """An :class:`InputDisturbance` from ``KIND:key=value,...``; ParameterError naming
    ``name`` and what is wrong otherwise."""
    kind, _, rest = str(text).partition(':')
    kind = kind.strip()
    if kind not in INPUT_KINDS:
        raise ParameterError(f'{name}: unknown kind {kind!r} in {text!r} (known: '
                             f'{", ".join(INPUT_KINDS)}; e.g. step:amplitude=0.5,time=5)')
    allowed = INPUT_KINDS[kind]
    values: dict[str, float] = {}
    for item in filter(None, (part.strip() for part in rest.split(','))):
        key, equals, value = item.partition('=')
        key = key.strip()
        if not equals or key not in allowed['keys']:
            raise ParameterError(f'{name}: {text!r}: {item!r} is not key=value with a key of '
                                 f'{kind} ({", ".join(allowed["keys"])})')
        if key in values:
            raise ParameterError(f'{name}: {text!r}: {key} given twice')
        values[key] = finite_scalar(f'{name}: {text!r}: {key}', value.strip())
    missing = [key for key in allowed['required'] if key not in values]
    if missing:
        raise ParameterError(f'{name}: {text!r}: {kind} needs {", ".join(missing)}')
    for key in ('std', 'cutoff', 'frequency'):
        if key in values and values[key] < 0:
            raise ParameterError(f'{name}: {text!r}: {key} must be >= 0 (got {values[key]})')
    if kind == 'noise' and values.get('cutoff', 1.0) == 0:
        raise ParameterError(f'{name}: {text!r}: cutoff must be > 0 Hz (leave it out for '
                             'white noise)')
    return InputDisturbance(kind, values)


@dataclass(frozen=True)
class Disturbances:
    """The disturbance settings of a run (all off by default).

    Attributes
    ----------
    noise_std : tuple of float
        σ of the measurement noise per state (one value: every state).
    input : tuple of InputDisturbance
        Additive input disturbances, summed.
    delay_steps, control_delay_steps : int
        Delay d >= 0 [steps] of the state (plant → controller) and of the control.
    drop_prob, control_drop_prob : float
        Probability p in [0, 1) that a step's state (control) is dropped.
    seed : int
        Seed >= 0 of every random draw.
    """

    noise_std: tuple[float, ...] = (0.0,)
    input: tuple[InputDisturbance, ...] = ()
    delay_steps: int = 0
    control_delay_steps: int = 0
    drop_prob: float = 0.0
    control_drop_prob: float = 0.0
    seed: int = 0

    @classmethod
    def from_parameters(cls, noise_std: Sequence[float] = (0.0,),
                        input_disturbance: Sequence[str] = (), delay_steps: int = 0,
                        control_delay_steps: int = 0, drop_prob: float = 0.0,
                        control_drop_prob: float = 0.0, seed: int = 0) -> 'Disturbances':
        """Checked settings from the plant node's parameters (ParameterError names the bad
        one); an empty string in ``input_disturbance`` stands for none."""
        std = [finite_scalar(f'noise_std[{i}]', s) for i, s in enumerate(noise_std)]
        if not std:
            raise ParameterError('noise_std: needs one value, or one per state (got none)')
        for i, s in enumerate(std):
            if s < 0:
                raise ParameterError(f'noise_std[{i}]: must be >= 0 (got {s})')
        specs = tuple(parse_input_disturbance(text, f'input_disturbance[{i}]')
                      for i, text in enumerate(input_disturbance) if str(text).strip())
        for name, value in (('delay_steps', delay_steps),
                            ('control_delay_steps', control_delay_steps), ('seed', seed)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ParameterError(f'{name}: must be a whole number >= 0 (got {value!r})')
        for name, given in (('drop_prob', drop_prob), ('control_drop_prob', control_drop_prob)):
            p = finite_scalar(name, given)
            if not 0.0 <= p < 1.0:
                raise ParameterError(f'{name}: must be in [0, 1) (got {p})')
        return cls(tuple(std), specs, delay_steps, control_delay_steps, float(drop_prob),
                   float(control_drop_prob), seed)

    @property
    def active(self) -> bool:
        """Whether any model is on (then the plant publishes what the controller receives)."""
        return bool(any(self.noise_std) or self.input or self.delay_steps
                    or self.control_delay_steps or self.drop_prob or self.control_drop_prob)

    def parameters(self) -> dict[str, Any]:
        """The plant node's parameters of these settings (the inverse of
        :meth:`from_parameters`)."""
        return {'noise_std': [float(s) for s in self.noise_std],
                'input_disturbance': [d.spec() for d in self.input] or [''],
                'delay_steps': self.delay_steps,
                'control_delay_steps': self.control_delay_steps,
                'drop_prob': self.drop_prob, 'control_drop_prob': self.control_drop_prob,
                'seed': self.seed}

    def realise(self, order: int, steps: int, dt: float) -> 'Realisation':
        """The draws of a run of N = ``steps`` steps of ``dt`` [s] on a plant of order n."""
        return Realisation(self, order, steps, dt)


class Realisation:
    """Every per-step draw of one run, made at construction from the seed.

    Attributes
    ----------
    noise : ndarray (N+1, n)
        Measurement noise σ ⊙ w_k.
    input : ndarray (N+1,)
        d_k, the sum of the input disturbances.
    state_dropped, control_dropped : ndarray of bool (N+1,)
        Steps at which the controller (the plant) receives nothing; state_dropped[0] is
        False (the controller needs a first sample).
    """

    def __init__(self, settings: Disturbances, order: int, steps: int, dt: float) -> None:
        self.settings = settings
        std = np.asarray(settings.noise_std, dtype=float)
        if std.size not in (1, order):
            raise ParameterError(f'noise_std: needs one value or one per state, n = {order} '
                                 f'(got {std.size})')
        noise_rng, input_rng, state_rng, control_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(settings.seed).spawn(4))
        self.noise = noise_rng.standard_normal((steps + 1, order)) * std
        t = np.arange(steps + 1) * dt
        self.input = np.zeros(steps + 1)
        for disturbance in settings.input:
            self.input += _input_signal(disturbance, t, dt, input_rng)
        self.state_dropped = state_rng.random(steps + 1) < settings.drop_prob
        self.state_dropped[0] = False
        self.control_dropped = control_rng.random(steps + 1) < settings.control_drop_prob


def _input_signal(disturbance: InputDisturbance, t: np.ndarray, dt: float,
                  rng: np.random.Generator) -> np.ndarray:
    """d_k of one input disturbance at the sample times ``t``."""
    v = disturbance.values
    if disturbance.kind == 'step':
        return np.where(t >= v['time'], v['amplitude'], 0.0)
    if disturbance.kind == 'sine':
        return v['amplitude'] * np.sin(v['frequency'] * t + v.get('phase', 0.0))
    if disturbance.kind == 'impulse':
        return np.where((t <= v['time']) & (v['time'] < t + dt), v['amplitude'], 0.0)
    white = rng.standard_normal(t.size)  # noise
    if 'cutoff' not in v:
        return v['std'] * white
    # First-order low-pass y_k = a y_{k-1} + sqrt(1 - a²) w_k, started at y_0 = w_0: its
    # output is stationary with unit variance, so std keeps its meaning.
    # (A loop over time steps: scipy.signal.lfilter would do it, but importing scipy.signal
    # costs the plant node 0.7 s of start-up.)
    a = math.exp(-2.0 * math.pi * v['cutoff'] * dt)
    gain = math.sqrt(1.0 - a * a)
    filtered = white.tolist()
    for k in range(1, len(filtered)):
        filtered[k] = a * filtered[k - 1] + gain * filtered[k]
    return v['std'] * np.array(filtered)


class LinkInput(NamedTuple):
    """The input the plant applies over one step (:meth:`Link.apply`).

    Attributes
    ----------
    u : float
        The input applied: the actuator's output of u_held + d_k (without limits, that sum).
    d : float
        d_k.
    arrived : int or None
        The step j whose control arrived at k (None: none did).
    commanded : float
        u_held, the control the plant holds (the commanded one).
    saturated : bool
        Whether the actuator's saturation cut the step's input.
    """

    u: float
    d: float
    arrived: int | None
    commanded: float
    saturated: bool


class Link:
    """The plant's side of the impaired link, one step at a time (graph and in-process).

    Parameters
    ----------
    realisation : Realisation
    actuator : cndsc_core.actuator.Actuator, optional
        The actuator the applied input goes through (None: none, u = u_held + d_k).
    """

    def __init__(self, realisation: Realisation, actuator: Actuator | None = None) -> None:
        self.realisation = realisation
        self.actuator = actuator
        settings = realisation.settings
        self.delay = settings.delay_steps
        self.control_delay = settings.control_delay_steps
        self.measured: dict[int, np.ndarray] = {}  # step -> the noisy sample measured then
        # step -> the control sent then, until it arrives or is superseded
        self.sent: dict[int, float] = {}
        self.held = 0.0
        self.held_from: int | None = None  # step whose control is held

    def deliver(self, k: int, x: Sequence[float] | np.ndarray) -> np.ndarray | None:
        """The sample the controller receives at step k (x = x(t_k)), or None (dropped).
        Called once per step, k increasing.

        Returns
        -------
        ndarray (n,) or None
        """
        self.measured[k] = np.asarray(x, dtype=float) + self.realisation.noise[k]
        source = max(k - self.delay, 0)
        self.measured.pop(source - 1, None)  # never needed again
        if self.realisation.state_dropped[k]:
            return None
        return self.measured[source]

    def receive(self, j: int, u: float) -> None:
        """The controller sent ``u`` for step j (it arrives at j + control_delay_steps)."""
        self.sent[j] = float(u)

    def apply(self, k: int) -> tuple[float, float, int | None]:
        """(u, d, arrived) of :meth:`apply_input`."""
        applied = self.apply_input(k)
        return applied.u, applied.d, applied.arrived

    def apply_input(self, k: int) -> LinkInput:
        """The input applied over [t_k, t_{k+1}): the newest control that has arrived by step
        k (sent at j <= k − control_delay_steps, not dropped at its arrival j + delay), held,
        plus d_k, through the actuator. Called once per step, k increasing."""
        latest = k - self.control_delay
        arrived = None
        for j in sorted(j for j in self.sent if j <= latest):
            u = self.sent.pop(j)
            if not self.realisation.control_dropped[j + self.control_delay]:
                arrived, value = j, u
        if arrived is not None and (self.held_from is None or arrived > self.held_from):
            self.held, self.held_from = value, arrived
        else:
            arrived = None
        d = float(self.realisation.input[k])
        if self.actuator is None:
            return LinkInput(self.held + d, d, arrived, self.held, False)
        applied = self.actuator.apply(self.held + d)
        return LinkInput(applied.u, d, arrived, self.held, applied.saturated)
