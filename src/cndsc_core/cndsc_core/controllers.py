"""The controller protocol: what the in-process loop (and the controller node) need of a law.

A controller is any object with

- ``step(t, x, y_r, dy_r, dt)`` returning ``u``, or ``(u, diagnostics)`` with ``diagnostics`` a
  mapping name -> float whose names stay the same through the run: the control to hold over
  [t_k, t_k + dt), computed from x(t_k), y_r(t_k), dy_r/dt(t_k), the controller advancing its
  own states to t_k + dt;

and, optionally, with sensible defaults:

- ``name`` (default: the class name), the label in bags and reports;
- ``PARAMETERS``, a sequence of :class:`Parameter` (:mod:`cndsc_core.schema`'s, importable
  from here; default: none), the parameters a host declares for it; a class is built as
  ``Class(order=n, **values)``;
- ``max_dt`` [s] (default: no limit), the largest sample period it accepts;
- ``hold(t, x, y_r, dy_r, steps, dt)`` (default: ``steps`` calls of ``step`` with the outputs
  dropped), to advance over samples that never came (real time: steps the plant skipped);
- ``step_values(t, x, y_r, dy_r, dt)`` returning ``(u, values)`` in the order of a
  ``diagnostic_names`` attribute: a faster ``step`` that builds no mapping.

:class:`SampledController` wraps such an object and checks what it returns, so the loop and
the node handle every controller alike. No ROS import.
"""

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from cndsc_core.checks import ParameterError, positive_scalar
from cndsc_core.schema import Parameter

__all__ = ['Parameter', 'ControllerError', 'DivergenceError', 'SampledController']


class ControllerError(ValueError):
    """A controller that does not keep the protocol; the message names it and what is wrong."""


class DivergenceError(ArithmeticError):
    """A signal became NaN or infinite; the message names the signal and the time."""


class SampledController:
    """A controller as the sampled loop runs it: the protocol checked at every step.

    Parameters
    ----------
    law : object
        Any object with ``step`` (see the module docstring).
    name : str, optional
        Label in errors and bags (default: ``law.name``, else its class name).

    Raises
    ------
    ControllerError
        If ``law`` has no callable ``step``.
    """

    def __init__(self, law: Any, name: str | None = None) -> None:
        self.law = law
        self.name = name or getattr(law, 'name', None) or type(law).__name__
        if not callable(getattr(law, 'step', None)):
            raise ControllerError(f'{self.name}: has no method step(t, x, y_r, dy_r, dt)')
        self.max_dt = float(getattr(law, 'max_dt', math.inf))
        fast = getattr(law, 'step_values', None)
        names = getattr(law, 'diagnostic_names', None)
        self._step_values: Callable[..., tuple[float, Sequence[float]]] | None = None
        self.diagnostic_names: tuple[str, ...] | None = None
        if callable(fast) and names is not None:
            self._step_values = fast
            self.diagnostic_names = tuple(names)

    def step(self, t: float, x: Sequence[float] | np.ndarray, y_r: float, dy_r: float,
             dt: float) -> tuple[float, Sequence[float]]:
        """u and the diagnostics' values (in :attr:`diagnostic_names` order) of one sample.

        Raises
        ------
        ParameterError
            ``dt`` above the controller's ``max_dt``.
        ControllerError
            ``step`` returned something other than u or (u, mapping), or new names.
        DivergenceError
            u (or a diagnostic) is not finite.
        """
        if not 0.0 < dt <= self.max_dt:
            positive_scalar('dt', dt)
            raise ParameterError(f'dt: {self.name} accepts at most {self.max_dt} s (got {dt})')
        if self._step_values is not None:
            u, values = self._step_values(t, x, y_r, dy_r, dt)
        else:
            u, values = self._checked(self.law.step(t, x, y_r, dy_r, dt), t)
        if not math.isfinite(u):
            raise DivergenceError(f'u is {u} at t = {t:.6f} s')
        return u, values

    def _checked(self, result: Any, t: float) -> tuple[float, list[float]]:
        diagnostics: Mapping[Any, Any] = {}
        if isinstance(result, tuple):
            if len(result) != 2 or not isinstance(result[1], Mapping):
                raise ControllerError(f'{self.name}: step must return u or (u, diagnostics '
                                      f'mapping), got a tuple of {len(result)}')
            result, diagnostics = result
        try:
            u = float(result)
        except (TypeError, ValueError):
            raise ControllerError(f'{self.name}: step must return u (a number) or (u, '
                                  f'diagnostics), got {type(result).__name__}') from None
        names = tuple(diagnostics)
        if self.diagnostic_names is None:
            if not all(isinstance(n, str) and n for n in names):
                raise ControllerError(f'{self.name}: diagnostic names must be non-empty '
                                      f'strings (got {list(names)})')
            self.diagnostic_names = names
        elif names != self.diagnostic_names:
            raise ControllerError(f'{self.name}: diagnostic names changed at t = {t:.6f} s '
                                  f'(from {list(self.diagnostic_names)} to {list(names)})')
        try:
            values = [float(v) for v in diagnostics.values()]
        except (TypeError, ValueError):
            raise ControllerError(f'{self.name}: diagnostics must be numbers') from None
        return u, values

    def hold(self, t: float, x: Sequence[float] | np.ndarray, y_r: float, dy_r: float,
             steps: int, dt: float) -> None:
        """Advance over ``steps`` samples with (x, y_r, dy_r) of time ``t`` held."""
        hold = getattr(self.law, 'hold', None)
        if callable(hold):
            hold(t, x, y_r, dy_r, steps, dt)
            return
        for _ in range(steps):
            self.step(t, x, y_r, dy_r, dt)
