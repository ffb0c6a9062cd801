"""Closed loops in-process: the sampled loop a node graph runs, and the continuous truth.

:func:`simulate_sampled` is the sampled realization of ``docs/design/equations.md``: at
t_k = k·dt the controller reads x(t_k), y_r(t_k), dy_r(t_k), returns u_k and advances its
states; the plant integrates from t_k to t_{k+1} with u_k held (RK4, optional sub-steps).
The lockstep node graph performs exactly these operations, in the same order.

:func:`simulate_continuous` integrates plant and controller states as one ODE with
scipy's ``solve_ivp`` (RK45, the ODE45 equivalent the paper used): the reference the
sampled loop is checked against.
"""

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from cndsc_core.actuator import ActuatorLimits, StateBounds
from cndsc_core.checks import ParameterError, finite_vector, positive_scalar
from cndsc_core.controllers import SampledController
from cndsc_core.disturbances import Disturbances, Link
from cndsc_core.dsc import ControllerState, DscController
from cndsc_core.plants import StrictFeedbackPlant
from cndsc_core.reference import Reference
from cndsc_core.switching import Bank

__all__ = ['LoopResult', 'rk4_step', 'sample_count', 'simulate_sampled',
           'simulate_continuous', 'tracking_metrics']


@dataclass
class LoopResult:
    """Arrays of a closed-loop run; row k belongs to t_k.

    Attributes
    ----------
    t : ndarray (N+1,)
        Sample times [s].
    x : ndarray (N+1, n)
        Plant states.
    u : ndarray (N+1,)
        Controls (u_N is computed but never applied).
    y_r, dy_r : ndarray (N+1,)
        Reference and its derivative.
    f, g : ndarray (N+1, n)
        True f_i(x̄_i), g_i(x̄_i) (ground truth).
    diagnostics : dict of ndarray (N+1,)
        Controller diagnostics by name.
    link : dict of ndarray, optional
        With disturbances (None without): ``measured`` (N+1, n), the sample the controller
        received (NaN where dropped); ``u_applied`` and ``d`` (N+1,), the applied input
        u_held + d_k (through the actuator, with limits) and d_k; ``u_commanded`` (N+1,),
        u_held; ``state_dropped``, ``control_arrived`` and ``saturated`` (N+1,) of bool. On a
        dropped step ``u`` and the diagnostics are NaN (the controller sent nothing). With
        actuator limits and no disturbances too.
    violation_step : int or None
        The step k at which a run with ``stop_on_violation`` ended (x(t_k) outside its box;
        the arrays end at that row, whose u and diagnostics are NaN); None otherwise.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    y_r: np.ndarray
    dy_r: np.ndarray
    f: np.ndarray | None = None
    g: np.ndarray | None = None
    diagnostics: dict[str, np.ndarray] = field(default_factory=dict)
    link: dict[str, np.ndarray] | None = None
    violation_step: int | None = None

    @property
    def e1(self) -> np.ndarray:
        """Tracking error y - y_r."""
        return self.x[:, 0] - self.y_r


def sample_count(duration: float, dt: float) -> int:
    """N = duration / dt, which must be an integer number of steps."""
    duration = positive_scalar('duration', duration)
    dt = positive_scalar('dt', dt)
    steps = round(duration / dt)
    if steps < 1 or abs(steps * dt - duration) > 1e-9 * max(1.0, duration):
        raise ParameterError(
            f'duration: must be a whole number of sample periods dt = {dt} s (got {duration})')
    return steps


def rk4_step(plant: StrictFeedbackPlant, t: float, x: Sequence[float] | np.ndarray, u: float,
             dt: float, substeps: int = 1) -> np.ndarray:
    """Integrate the plant from t to t + dt with u held (classic RK4, ``substeps`` steps).

    Works on Python floats (n is small; numpy's per-call cost would dominate).
    """
    h = dt / substeps
    u = float(u)
    xs = [float(v) for v in x]
    rate = plant.derivative_list
    for _ in range(substeps):
        k1 = rate(xs, u)
        k2 = rate([a + h / 2 * b for a, b in zip(xs, k1)], u)
        k3 = rate([a + h / 2 * b for a, b in zip(xs, k2)], u)
        k4 = rate([a + h * b for a, b in zip(xs, k3)], u)
        xs = [a + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
              for a, b1, b2, b3, b4 in zip(xs, k1, k2, k3, k4)]
    return np.array(xs)


def simulate_sampled(plant: StrictFeedbackPlant, controller: Any, reference: Reference,
                     duration: float, dt: float, x0: ArrayLike | None = None,
                     substeps: int = 1, disturbances: Disturbances | None = None,
                     limits: ActuatorLimits | None = None,
                     bounds: StateBounds | None = None) -> LoopResult:
    """Run the sampled closed loop for k = 0..N, N = duration / dt.

    Parameters
    ----------
    plant : cndsc_core.plants.StrictFeedbackPlant
    controller : object
        A fresh controller keeping :mod:`cndsc_core.controllers`' protocol (``step``; it
        initialises from x(0)), a :class:`~cndsc_core.controllers.SampledController`, or a
        :class:`~cndsc_core.switching.Bank` of several (switches, shadows, a fallback: what
        each answered stays in the bank).
    reference : callable
        ``reference(t) -> (y_r, dy_r)``.
    duration, dt : float
        Run length and sample period [s].
    x0 : sequence of float, optional
        x(0) (default zeros, the paper's).
    substeps : int
        RK4 sub-steps per sample.
    disturbances : cndsc_core.disturbances.Disturbances, optional
        Noise, input disturbances and link impairments, as the plant node applies them: the
        controller steps on the delivered sample; after dropped samples it first holds the
        last one over them (``hold``, as the controller node does when the next one comes);
        the plant integrates with u_held + d_k.
    limits : cndsc_core.actuator.ActuatorLimits, optional
        The actuator between u_held + d_k and the plant (:mod:`cndsc_core.actuator`).
    bounds : cndsc_core.actuator.StateBounds, optional
        With ``stop_on_violation``: the run ends at the first x(t_k) outside its box, before
        the controller sees it (as the plant node stops after publishing it).

    Returns
    -------
    LoopResult
    """
    steps = sample_count(duration, dt)
    n = plant.order
    x = np.zeros(n) if x0 is None else finite_vector('x0', x0, n)
    t = np.arange(steps + 1) * dt
    xs = np.empty((steps + 1, n))
    us = np.empty(steps + 1)
    refs = np.empty((steps + 1, 2))
    fs = np.empty((steps + 1, n))
    gs = np.empty((steps + 1, n))
    if not isinstance(controller, (SampledController, Bank)):
        controller = SampledController(controller)
    link: Link | None = None
    limited = limits is not None and limits.active
    if limited or (disturbances is not None and disturbances.active):
        link = Link((disturbances or Disturbances()).realise(n, steps, dt),
                    limits.actuator(dt) if limited else None)  # type: ignore[union-attr]
        record = {'measured': np.full((steps + 1, n), np.nan), 'u_applied': np.empty(steps + 1),
                  'd': np.empty(steps + 1), 'u_commanded': np.empty(steps + 1),
                  'state_dropped': np.zeros(steps + 1, bool),
                  'control_arrived': np.zeros(steps + 1, bool),
                  'saturated': np.zeros(steps + 1, bool)}
    stop = bounds if bounds is not None and bounds.stop_on_violation else None
    violation: int | None = None
    diagnostics: np.ndarray | None = None
    held: tuple[Any, ...] = ()  # the last sample answered (t, x, y_r, dy_r)
    holding = 0  # dropped samples since
    u: float | None
    values: Sequence[float] | float  # the step's diagnostics, NaN when it was dropped
    for k in range(steps + 1):
        t_k = t[k]
        y_r, dy_r = reference(t_k)
        if stop is not None and stop.violated(x):
            violation = k
            break
        sample = x if link is None else link.deliver(k, x)
        if sample is None:
            holding += 1
            u, values = None, np.nan
        else:
            if holding:
                controller.hold(*held, holding, dt)
                holding = 0
            u, values = controller.step(t_k, sample, y_r, dy_r, dt)
            held = (t_k, sample, y_r, dy_r)
        if diagnostics is None:  # the names are known after the first step
            # Step 0 is never dropped: its values are the diagnostics.
            diagnostics = np.empty((steps + 1, len(values)))  # type: ignore[arg-type]
        applied = u
        if link is not None:
            if u is not None:
                link.receive(k, u)
            applied, d, arrived, commanded, saturated = link.apply_input(k)
            record['u_applied'][k], record['d'][k] = applied, d
            record['u_commanded'][k], record['saturated'][k] = commanded, saturated
            record['control_arrived'][k] = arrived is not None
            record['state_dropped'][k] = sample is None
            if sample is not None:
                record['measured'][k] = sample
        xs[k], us[k], refs[k], diagnostics[k] = x, np.nan if u is None else u, (y_r, dy_r), \
            values
        fs[k], gs[k] = plant.f(x), plant.g(x)
        if k < steps:
            # Without a link every sample is delivered, so u is a number.
            x = rk4_step(plant, t_k, x, applied, dt, substeps)  # type: ignore[arg-type]
    if diagnostics is None:  # x(0) itself was outside its box
        diagnostics = np.empty((steps + 1, len(controller.diagnostic_names or ())))
    if violation is not None:  # the last row: x(t_k) only, as the plant published it
        k = violation
        xs[k], us[k], refs[k], diagnostics[k] = x, np.nan, reference(t[k]), np.nan
        fs[k], gs[k] = plant.f(x), plant.g(x)
        rows = slice(0, k + 1)
        t, us = t[rows], us[rows]
        xs, refs, fs, gs, diagnostics = (a[rows] for a in (xs, refs, fs, gs, diagnostics))
        if link is not None:
            record['measured'][k] = np.nan
            record['u_applied'][k] = record['d'][k] = record['u_commanded'][k] = np.nan
            record = {name: values[rows] for name, values in record.items()}
    return LoopResult(t, xs, us, refs[:, 0], refs[:, 1], fs, gs,
                      dict(zip(controller.diagnostic_names or (), diagnostics.T)),
                      None if link is None else record, violation)


def simulate_continuous(plant: StrictFeedbackPlant, controller: DscController,
                        reference: Reference, duration: float, t_eval: ArrayLike,
                        x0: ArrayLike | None = None, rtol: float = 1e-7, atol: float = 1e-9,
                        max_step: float = np.inf) -> LoopResult:
    """Integrate plant and controller as one continuous-time ODE (RK45).

    Parameters
    ----------
    plant, controller, reference
        As for :func:`simulate_sampled` (the controller's own state is not touched).
    duration : float
        End time [s].
    t_eval : ndarray
        Times at which to report the solution.
    x0 : sequence of float, optional
        x(0) (default zeros).
    rtol, atol, max_step
        Passed to ``scipy.integrate.solve_ivp``.

    Returns
    -------
    LoopResult
        With t, x, u, y_r, dy_r at ``t_eval`` (no diagnostics).
    """
    # Imported here: scipy.integrate costs every node process about a second at start-up,
    # and only this reference integration needs it.
    from scipy.integrate import solve_ivp

    n = plant.order
    x = np.zeros(n) if x0 is None else finite_vector('x0', x0, n)
    y_r, dy_r = reference(0.0)
    state = controller.initial_state(x)
    controller.rates(state, x, y_r, dy_r, initialise=True)
    y0 = np.concatenate([x, state.pack()])

    def closed_loop(t: float, y: np.ndarray) -> np.ndarray:
        y_r, dy_r = reference(t)
        u, rate, _ = controller.rates(ControllerState.unpack(y[n:], n), y[:n], y_r, dy_r)
        return np.concatenate([plant.dynamics(t, y[:n], u), rate.pack()])

    solution = solve_ivp(closed_loop, (0.0, duration), y0, method='RK45', t_eval=t_eval,
                         rtol=rtol, atol=atol, max_step=max_step)
    if not solution.success:
        raise RuntimeError(f'solve_ivp failed: {solution.message}')
    us = np.empty(solution.t.size)
    refs = np.array([reference(t) for t in solution.t])
    for j, y in enumerate(solution.y.T):
        us[j] = controller.rates(ControllerState.unpack(y[n:], n), y[:n], *refs[j])[0]
    return LoopResult(solution.t, solution.y[:n].T, us, refs[:, 0], refs[:, 1])


def tracking_metrics(t: ArrayLike, e1: ArrayLike) -> dict[str, float | None]:
    """RMS e1 and max |e1| after 1 s: the headline numbers of every table.

    The one definition of the two: :func:`cndsc_analysis.metrics.compute_metrics` calls it
    on a recorded run's e1, so a bag and the in-process loop report the same numbers.

    Parameters
    ----------
    t : array_like
        Sample times [s].
    e1 : array_like
        Tracking error y − y_r at ``t``.

    Returns
    -------
    dict
        ``rms_e1`` (None without samples) and ``max_abs_e1_after_1s`` (max |e1| over
        t ≥ 1 s; None if no sample is that late).
    """
    e1 = np.asarray(e1)
    late = np.asarray(t) >= 1.0
    return {'rms_e1': float(np.sqrt(np.mean(np.square(e1)))) if e1.size else None,
            'max_abs_e1_after_1s': float(np.max(np.abs(e1[late]))) if late.any() else None}
