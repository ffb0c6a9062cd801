"""Reference signals y_r(t) with their exact derivatives dy_r/dt.

The controller may use y_r and dy_r/dt only (Section II). Each signal is a callable
``signal(t) -> (y_r, dy_r)``; :func:`make_reference` builds one from a kind name and its
parameters, as ROS parameters and presets give them.
"""

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from cndsc_core.checks import (
    ParameterError,
    finite_scalar,
    finite_vector,
    positive_scalar,
    positive_vector,
)

__all__ = ['Reference', 'Sine', 'SumOfSines', 'FilteredStep', 'Step', 'StepChange',
           'REFERENCE_KINDS', 'make_reference']

#: A reference signal: ``signal(t) -> (y_r, dy_r)``, t in seconds.
Reference = Callable[[float], tuple[float, float]]


class StepChange(NamedTuple):
    """The step a step reference makes (what step-response metrics are measured against).

    Attributes
    ----------
    time : float
        t0 [s].
    initial, final : float
        y_r before the step and the step's final value (units of y).
    """

    time: float
    initial: float
    final: float


class Sine:
    """y_r = offset + amplitude · sin(ω t + phase); the paper uses sin t.

    Parameters
    ----------
    amplitude : float
        Amplitude A (units of y).
    frequency : float
        Angular frequency ω [rad/s], > 0.
    phase : float
        Phase [rad].
    offset : float
        Constant offset (units of y).
    """

    def __init__(self, amplitude: float = 1.0, frequency: float = 1.0, phase: float = 0.0,
                 offset: float = 0.0) -> None:
        self.amplitude = finite_scalar('reference.amplitude', amplitude)
        self.frequency = positive_scalar('reference.frequency', frequency)
        self.phase = finite_scalar('reference.phase', phase)
        self.offset = finite_scalar('reference.offset', offset)

    def __call__(self, t: float) -> tuple[float, float]:
        angle = self.frequency * t + self.phase
        return (self.offset + self.amplitude * math.sin(angle),
                self.amplitude * self.frequency * math.cos(angle))


class SumOfSines:
    """y_r = offset + Σ_j A_j sin(ω_j t + φ_j).

    Parameters
    ----------
    amplitudes : sequence of float
        A_j (units of y).
    frequencies : sequence of float
        ω_j [rad/s], > 0, one per amplitude.
    phases : sequence of float, optional
        φ_j [rad], one per amplitude (default all 0).
    offset : float
        Constant offset.
    """

    def __init__(self, amplitudes: ArrayLike = (1.0, 0.5), frequencies: ArrayLike = (1.0, 2.0),
                 phases: ArrayLike | None = None, offset: float = 0.0) -> None:
        self.amplitudes = finite_vector('reference.amplitudes', amplitudes)
        count = self.amplitudes.size
        self.frequencies = positive_vector('reference.frequencies', frequencies, count)
        self.phases = finite_vector('reference.phases',
                                    np.zeros(count) if phases is None else phases, count)
        self.offset = finite_scalar('reference.offset', offset)

    def __call__(self, t: float) -> tuple[float, float]:
        angles = self.frequencies * t + self.phases
        return (self.offset + float(self.amplitudes @ np.sin(angles)),
                float((self.amplitudes * self.frequencies) @ np.cos(angles)))


class FilteredStep:
    """A step of height A at t0, smoothed by a critically damped second-order filter.

    y_r = offset + A (1 - (1 + ω τ) e^{-ω τ}),  dy_r/dt = A ω² τ e^{-ω τ},  τ = t - t0 ≥ 0
    (y_r = offset before t0). y_r and dy_r/dt are continuous; the response of
    ω² / (s + ω)² to the step.

    Parameters
    ----------
    amplitude : float
        Step height A (units of y).
    step_time : float
        t0 [s], >= 0.
    bandwidth : float
        Filter corner ω [rad/s], > 0.
    offset : float
        Value before the step.
    """

    def __init__(self, amplitude: float = 0.5, step_time: float = 1.0, bandwidth: float = 2.0,
                 offset: float = 0.0) -> None:
        self.amplitude = finite_scalar('reference.amplitude', amplitude)
        self.step_time = finite_scalar('reference.step_time', step_time)
        if self.step_time < 0:
            raise ParameterError(f'reference.step_time: must be >= 0 (got {self.step_time})')
        self.bandwidth = positive_scalar('reference.bandwidth', bandwidth)
        self.offset = finite_scalar('reference.offset', offset)

    def __call__(self, t: float) -> tuple[float, float]:
        tau = t - self.step_time
        if tau <= 0.0:
            return self.offset, 0.0
        w = self.bandwidth
        decay = math.exp(-w * tau)
        return (self.offset + self.amplitude * (1.0 - (1.0 + w * tau) * decay),
                self.amplitude * w * w * tau * decay)

    def step_change(self) -> StepChange:
        """From offset to offset + A at t0."""
        return StepChange(self.step_time, self.offset, self.offset + self.amplitude)


class Step:
    """A plain step: y_r = offset + A for t ≥ t0, offset before; dy_r/dt = 0 (the Dirac
    impulse of the derivative at t0 is not passed on).

    Parameters
    ----------
    amplitude : float
        Step height A (units of y).
    step_time : float
        t0 [s], >= 0.
    offset : float
        Value before the step.
    """

    def __init__(self, amplitude: float = 0.5, step_time: float = 1.0,
                 offset: float = 0.0) -> None:
        self.amplitude = finite_scalar('reference.amplitude', amplitude)
        self.step_time = finite_scalar('reference.step_time', step_time)
        if self.step_time < 0:
            raise ParameterError(f'reference.step_time: must be >= 0 (got {self.step_time})')
        self.offset = finite_scalar('reference.offset', offset)

    def __call__(self, t: float) -> tuple[float, float]:
        return (self.offset + self.amplitude if t >= self.step_time else self.offset), 0.0

    def step_change(self) -> StepChange:
        """From offset to offset + A at t0."""
        return StepChange(self.step_time, self.offset, self.offset + self.amplitude)


#: Reference kinds by name, as the ``kind`` parameter of the reference node gives them.
REFERENCE_KINDS: dict[str, type[Sine | SumOfSines | FilteredStep | Step]] = {
    'sine': Sine, 'sum_of_sines': SumOfSines, 'filtered_step': FilteredStep, 'step': Step}


def make_reference(kind: str = 'sine', **parameters: Any
                   ) -> Sine | SumOfSines | FilteredStep | Step:
    """Build a reference signal by kind name.

    Parameters
    ----------
    kind : str
        One of :data:`REFERENCE_KINDS`.
    **parameters
        Keyword parameters of that kind's class.
    """
    if kind not in REFERENCE_KINDS:
        raise ParameterError(
            f'reference.kind: must be one of {", ".join(REFERENCE_KINDS)} (got {kind!r})')
    try:
        return REFERENCE_KINDS[kind](**parameters)
    except TypeError as error:
        raise ParameterError(f'reference ({kind}): {error}') from None
