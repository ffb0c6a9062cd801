"""Actuator limits and state constraints of the plant (no ROS import).

The actuator sits between the input the plant holds over [t_k, t_{k+1}) and the plant's
u. Per step k = 0..N, with v_k = u_held + d_k (the held command plus the input disturbance,
:mod:`cndsc_core.disturbances`), in this order:

1. rate limit R [1/s]: r_k = clip(v_k, r_{k-1} − R·dt, r_{k-1} + R·dt), r_{-1} = 0;
2. first-order lag τ [s], τ ż = r − z, exact for r_k held over the step: with
   a = exp(−dt/τ), z_{k+1} = r_k + (z_k − r_k)·a, z_0 = 0; the input applied over the
   step is the step's mean of z, z̄_k = r_k + (z_k − r_k)·(τ/dt)(1 − a), so the plant's
   integration keeps u held;
3. saturation u_max: u_k = clip(z̄_k, −u_max, u_max); the step is *saturated* when
   |z̄_k| > u_max.

A limit that is off (0) passes its input through: without any, u_k = v_k exactly. The
actuator starts at rest (r_{-1} = z_0 = 0).

State constraints are a box per state, low_i < x_i < high_i, checked on every x(t_k); a
violation is x_i(t_k) outside [low_i, high_i]. With ``stop_on_violation`` the run ends at
the first violating state.
"""

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from cndsc_core.checks import ParameterError, finite_scalar
from cndsc_core.schema import LIMIT_PARAMETERS

__all__ = ['PARAMETER_NAMES', 'ActuatorLimits', 'Applied', 'Actuator', 'StateBounds',
           'limits_from_parameters', 'constraint_report']

#: The plant node's actuator and constraint parameters (the run options of the same names,
#: with dashes, set them).
PARAMETER_NAMES = tuple(LIMIT_PARAMETERS)


@dataclass(frozen=True)
class ActuatorLimits:
    """The actuator's limits (0: that limit is off).

    Attributes
    ----------
    u_max : float
        Saturation |u| <= u_max (the unit of u).
    u_rate_max : float
        Rate limit |du/dt| <= R [unit of u per s].
    actuator_lag : float
        Time constant τ [s] of the first-order lag.
    """

    u_max: float = 0.0
    u_rate_max: float = 0.0
    actuator_lag: float = 0.0

    @classmethod
    def from_parameters(cls, u_max: float = 0.0, u_rate_max: float = 0.0,
                        actuator_lag: float = 0.0) -> 'ActuatorLimits':
        """Checked limits from the plant node's parameters (ParameterError names the bad
        one): each finite and >= 0, where 0 is off."""
        values = []
        for name, given in (('u_max', u_max), ('u_rate_max', u_rate_max),
                            ('actuator_lag', actuator_lag)):
            value = finite_scalar(name, given)
            if value < 0:
                raise ParameterError(f'{name}: must be > 0, or 0 for none (got {value})')
            values.append(value)
        return cls(*values)

    @property
    def active(self) -> bool:
        """Whether any limit is on."""
        return bool(self.u_max or self.u_rate_max or self.actuator_lag)

    def parameters(self) -> dict[str, float]:
        """The plant node's parameters of these limits."""
        return {'u_max': self.u_max, 'u_rate_max': self.u_rate_max,
                'actuator_lag': self.actuator_lag}

    def actuator(self, dt: float) -> 'Actuator':
        """A fresh actuator (at rest) for steps of ``dt`` [s]."""
        return Actuator(self, dt)


class Applied(NamedTuple):
    """The actuator's output of one step.

    Attributes
    ----------
    u : float
        The input applied over [t_k, t_{k+1}).
    saturated : bool
        Whether the saturation cut it (|z̄_k| > u_max).
    """

    u: float
    saturated: bool


class Actuator:
    """The actuator's state, stepped once per step k (see the module docstring).

    Parameters
    ----------
    limits : ActuatorLimits
    dt : float
        Step period [s].
    """

    def __init__(self, limits: ActuatorLimits, dt: float) -> None:
        self.limits = limits
        self.rate_step = limits.u_rate_max * dt  # largest change per step
        self.rate_out = 0.0  # r_{k-1}
        self.lag_state = 0.0  # z_k
        tau = limits.actuator_lag
        self.decay = math.exp(-dt / tau) if tau else 0.0
        self.mean = tau / dt * (1.0 - self.decay) if tau else 0.0

    def apply(self, v: float) -> Applied:
        """The input applied over the step for the actuator's input ``v`` = u_held + d_k;
        advances the actuator to the next step."""
        limits = self.limits
        r = float(v)
        if limits.u_rate_max:
            r = min(max(r, self.rate_out - self.rate_step), self.rate_out + self.rate_step)
            self.rate_out = r
        if limits.actuator_lag:
            z = self.lag_state
            self.lag_state = r + (z - r) * self.decay
            r = r + (z - r) * self.mean
        if limits.u_max and abs(r) > limits.u_max:
            return Applied(math.copysign(limits.u_max, r), True)
        return Applied(r, False)


@dataclass(frozen=True)
class StateBounds:
    """A box per state: x_i must stay in [low_i, high_i] (states not named are free).

    Attributes
    ----------
    boxes : tuple of (int, float, float)
        (i, low_i, high_i) with i = 1..n, in the order given.
    stop_on_violation : bool
        End the run at the first state outside its box.
    """

    boxes: tuple[tuple[int, float, float], ...] = ()
    stop_on_violation: bool = False

    @classmethod
    def parse(cls, entries: Sequence[str] | str, order: int | None = None,
              stop_on_violation: bool = False, name: str = 'state_bounds') -> 'StateBounds':
        """Bounds from ``xi=LOW:HIGH`` entries (comma-separated in each string, empty strings
        ignored); ParameterError naming ``name`` when an entry is malformed, names no state
        x1..xn (n = ``order``, when given), gives a state twice or has LOW >= HIGH."""
        if isinstance(entries, str):
            entries = [entries]
        items = [item.strip() for text in entries for item in str(text).split(',')]
        boxes: list[tuple[int, float, float]] = []
        for item in filter(None, items):
            state, equals, box = item.partition('=')
            low_text, colon, high_text = box.partition(':')
            state = state.strip()
            if not equals or not colon:
                raise ParameterError(f'{name}: {item!r} is not xi=LOW:HIGH (e.g. '
                                     'x1=-1.2:1.2)')
            index = int(state[1:]) if state[:1] == 'x' and state[1:].isdigit() else 0
            if index < 1 or (order is not None and index > order):
                known = f'x1..x{order}' if order else 'x1, x2, ...'
                raise ParameterError(f'{name}: unknown state {state!r} in {item!r} (known: '
                                     f'{known})')
            if any(index == i for i, _, _ in boxes):
                raise ParameterError(f'{name}: {state} given twice')
            low = finite_scalar(f'{name}: {item!r}: LOW', low_text.strip())
            high = finite_scalar(f'{name}: {item!r}: HIGH', high_text.strip())
            if not low < high:
                raise ParameterError(f'{name}: {item!r}: LOW must be < HIGH (got {low:g} >= '
                                     f'{high:g})')
            boxes.append((index, low, high))
        return cls(tuple(boxes), bool(stop_on_violation))

    @property
    def active(self) -> bool:
        """Whether any state is bounded."""
        return bool(self.boxes)

    def spec(self) -> str:
        """The ``xi=LOW:HIGH,...`` string of these bounds ('' for none)."""
        return ','.join(f'x{i}={low:g}:{high:g}' for i, low, high in self.boxes)

    def parameters(self) -> dict[str, Any]:
        """The plant node's parameters of these bounds."""
        return {'state_bounds': [self.spec()], 'stop_on_violation': self.stop_on_violation}

    def violated(self, x: Sequence[float] | np.ndarray) -> bool:
        """Whether the state ``x`` (x_1..x_n) is outside its box."""
        return any(not low <= float(x[i - 1]) <= high for i, low, high in self.boxes)

    def describe(self, x: Sequence[float] | np.ndarray) -> str:
        """The violated bounds at ``x``, e.g. 'x1 = 1.3 > 1.2'."""
        parts = []
        for i, low, high in self.boxes:
            value = float(x[i - 1])
            if value < low:
                parts.append(f'x{i} = {value:.6g} < {low:g}')
            elif value > high:
                parts.append(f'x{i} = {value:.6g} > {high:g}')
        return ', '.join(parts)


def limits_from_parameters(p: Mapping[str, Any],
                           order: int | None = None) -> tuple[ActuatorLimits, StateBounds]:
    """The checked actuator limits and state bounds of the plant node's parameters ``p``
    (:data:`PARAMETER_NAMES`; a plant of order ``order``); ParameterError names the bad one."""
    limits = ActuatorLimits.from_parameters(p['u_max'], p['u_rate_max'], p['actuator_lag'])
    return limits, StateBounds.parse(p['state_bounds'], order, p['stop_on_violation'])


def constraint_report(t: ArrayLike, x: ArrayLike, bounds: StateBounds) -> dict[str, Any]:
    """What the run did with its state constraints.

    Parameters
    ----------
    t : array_like (K,)
        Sample times [s].
    x : array_like (K, n)
        States at ``t``.
    bounds : StateBounds

    Returns
    -------
    dict
        ``bounds`` (the spec string), ``violation_steps`` (xi → samples outside its box),
        ``first_violation_s`` (the first such t, None if none), ``max_excursion`` (xi → the
        largest distance outside its box, 0 if never), ``violation_steps_total`` (samples with
        any state outside).
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float).reshape(len(t), -1)
    outside = np.zeros(len(t), dtype=bool)
    steps, excursion = {}, {}
    for i, low, high in bounds.boxes:
        distance = np.maximum(low - x[:, i - 1], x[:, i - 1] - high)
        out = distance > 0
        outside |= out
        steps[f'x{i}'] = int(out.sum())
        excursion[f'x{i}'] = float(distance[out].max()) if out.any() else 0.0
    first = float(t[np.argmax(outside)]) if outside.any() else None
    return {'bounds': bounds.spec(), 'violation_steps': steps, 'first_violation_s': first,
            'max_excursion': excursion, 'violation_steps_total': int(outside.sum())}
