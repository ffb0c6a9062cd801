"""Stepping the plant (no ROS): in lockstep on each /control, or in real time on the clock.

Both steppers hold x(t_k) at step k = 0..N (t_k = k·dt) and integrate it to t_{k+1} with
:func:`cndsc_core.simulate.rk4_step`, u held, exactly as
:func:`cndsc_core.simulate.simulate_sampled` does. The node publishes x(t_k), tells the
stepper when (:meth:`Stepper.state_sent`), which answers whether /clock goes out with it.

* :class:`LockstepStepper`: step k waits for the /control stamped t_k; a wrong stamp, a
  non-finite u or a /control after the last step is a fault.
* :class:`RealtimeStepper`: the clock starts when u_0 arrives; tick k is due at
  started_at + k·dt on the monotonic clock, and a tick integrates every step due by then
  with the newest control received, statistics in :class:`cndsc_plant.timing.RealtimeStats`;
  a watchdog stops the run when the control applied is older than ``control_timeout_steps``
  periods (:class:`StaleControlFault`).

With state bounds that stop the run, a published x(t_k) outside its box ends it
(:class:`ViolationFault`, :meth:`Stepper.check_bounds`).

Wall times are monotonic seconds given by the caller.
"""

import math
from typing import NamedTuple

import numpy as np

from cndsc_core.checks import GraphFault
from cndsc_core.simulate import rk4_step
from cndsc_core.timebase import seconds
from cndsc_plant.timing import RealtimeStats
from cndsc_runtime import driver

__all__ = ['PlantFault', 'DivergenceFault', 'StepTimeoutFault', 'StaleControlFault',
           'ViolationFault',
           'LinkRecord', 'ClockSchedule', 'Stepper', 'LockstepStepper',
           'RealtimeStepper', 'STEPPERS']


class PlantFault(GraphFault):
    """The run must stop: a wrong /control, a missing one, or a diverged state."""

    #: The fault's kind in the node's 'fault' status line (cndsc_runtime.process).
    kind = 'fault'
    #: The real-time statistics so far (:meth:`RealtimeStats.summary`), or None.
    statistics = None

    def with_statistics(self, statistics):
        """This fault, carrying the run's statistics so far."""
        self.statistics = statistics
        return self


class DivergenceFault(PlantFault):
    """The state (or f_i, g_i at it) is no longer finite."""

    kind = 'divergence'


class StepTimeoutFault(PlantFault, driver.StepTimeoutFault):
    """No /control came within step_timeout (the driver's fault, with the plant's
    statistics)."""

    kind = 'step_timeout'


class StaleControlFault(PlantFault):
    """Real time: the control applied over a step is older than control_timeout_steps."""

    kind = 'stale_control'


class ViolationFault(PlantFault):
    """A state left its box and the run stops on violations (not a crash: a failed run)."""

    kind = 'violation'


class LinkRecord(NamedTuple):
    """What the link did at one step (published on /plant/applied and /plant/link).

    Attributes
    ----------
    ns : int
        t_k [ns].
    u_applied, d : float
        The input applied over [t_k, t_{k+1}) (the actuator's output of u_held + d_k), and
        d_k.
    state_dropped, control_arrived : bool
        Whether the controller got nothing at t_k; whether a control arrived at t_k.
    state_source : int
        The step whose measurement the link delivers at t_k (k − delay_steps, at least 0).
    """

    ns: int
    u_applied: float
    d: float
    state_dropped: bool
    control_arrived: bool
    state_source: int
    u_commanded: float = 0.0
    saturated: bool = False


class ClockSchedule:
    """Which published steps carry /clock: steps 0, P, 2P, ...; when steps are skipped
    (real time), the first published step at or past each of them.

    Parameters
    ----------
    period_steps : int
        P >= 1.
    """

    def __init__(self, period_steps):
        self.period_steps = period_steps
        self.next_k = 0

    def due(self, k):
        """Whether the state of step ``k`` (published now, k increasing) carries /clock."""
        if k < self.next_k:
            return False
        self.next_k = (k // self.period_steps + 1) * self.period_steps
        return True


class Stepper:
    """What both steppers share: x(t_k), step k, integration, the /clock schedule.

    Parameters
    ----------
    plant : cndsc_core.plants.StrictFeedbackPlant
    x0 : ndarray (n,)
        x(0).
    period_ns : int
        Step period dt [ns].
    steps : int
        N: the run ends at step N.
    substeps : int
        RK4 sub-steps per step.
    clock_period_steps : int
        P: /clock every P steps.
    step_timeout : float
        Wall time [s] a step may wait for its /control.
    log : callable, optional
        ``log(text)`` for errors worth a line that do not stop the run by themselves.
    link : cndsc_core.disturbances.Link, optional
        With disturbances: what the controller receives (:meth:`deliver`) and the input
        applied; each step's record (:class:`LinkRecord`) is kept in :attr:`link_records`
        for the node to publish.
    control_timeout_steps : int
        Real time: the largest age [periods] of the control applied at a tick before the
        run stops (0: no watchdog); lockstep ignores it.
    watch_from_step : int
        Real time: the first step the watchdog watches (0: from the start; the plant node
        moves it past a take-over by the fallback, :meth:`watch`).
    bounds : cndsc_core.actuator.StateBounds, optional
        State bounds that stop the run (:meth:`check_bounds`); None: none.
    """

    #: Real-time statistics (None in lockstep).
    stats = None
    #: Whether steps fall due on the wall clock (the spin loop then polls the node).
    paced = False

    def __init__(self, plant, x0, period_ns, steps, substeps=1, clock_period_steps=1,
                 step_timeout=5.0, log=None, link=None, control_timeout_steps=0,
                 bounds=None, watch_from_step=0):
        self.plant = plant
        self.bounds = bounds if bounds is not None and bounds.stop_on_violation else None
        self.control_timeout_steps = control_timeout_steps
        self.watch_from_step = watch_from_step
        self.x = x0
        self.period_ns = period_ns
        self.dt = seconds(period_ns)
        self.steps = steps
        self.substeps = substeps
        self.step_timeout = step_timeout
        self.clock = ClockSchedule(clock_period_steps)
        self.log = log or (lambda text: None)
        self.k = -1
        self.done = False
        self.started_at = None
        self.sent_at = None
        self.link = link
        self.link_records = []

    @property
    def started(self):
        """Whether step 0 has begun."""
        return self.k >= 0

    @property
    def ns(self):
        """t_k of the current step [ns]."""
        return self.k * self.period_ns

    def start(self, wall):
        """Begin step 0 at ``wall`` [s] (the graph is matched)."""
        self.k = 0
        self.started_at = wall

    def state_sent(self, wall):
        """x(t_k) was published at ``wall`` [s]; returns whether /clock of t_k goes too."""
        self.sent_at = wall
        return self.clock.due(self.k)

    def deliver(self):
        """With disturbances: the sample of the current step the controller receives (None:
        dropped). Called once per published step."""
        return self.link.deliver(self.k, self.x)

    def applied_input(self, u):
        """The input applied over the current step: ``u`` without disturbances, else the
        link's u_held + d_k (``u``, the control sent for this step, None if none was)."""
        if self.link is None:
            return u
        if u is not None:
            self.link.receive(self.k, u)
        applied = self.link.apply_input(self.k)
        self.link_records.append(LinkRecord(
            self.ns, applied.u, applied.d, bool(self.link.realisation.state_dropped[self.k]),
            applied.arrived is not None, max(self.k - self.link.delay, 0), applied.commanded,
            applied.saturated))
        return applied.u

    def check_bounds(self):
        """Raise ViolationFault if x(t_k) (just published) is outside its box and the run
        stops on violations."""
        if self.bounds is not None and self.bounds.violated(self.x.tolist()):
            raise ViolationFault(f'state constraint violated at step {self.k} (t = '
                                 f'{self.k * self.dt:.6f} s): '
                                 f'{self.bounds.describe(self.x.tolist())}')

    def truth(self):
        """[f_1..f_n, g_1..g_n] at x(t_k) (ground truth); a failure is divergence."""
        try:
            return self.plant.truth_list(self.x.tolist())
        except (OverflowError, ValueError, ZeroDivisionError) as error:
            raise self.divergence(f'f_i, g_i not computable at step {self.k} '
                                  f'(x = {self.x.tolist()}): {error}') from None

    def integrate(self, u):
        """x(t_k) -> x(t_{k+1}) with ``u`` held, k -> k + 1; a non-finite state is a fault."""
        try:
            x = rk4_step(self.plant, self.k * self.dt, self.x, u, self.dt, self.substeps)
        except (OverflowError, ValueError, ZeroDivisionError) as error:
            x = np.full(self.plant.order, np.nan)
            self.log(f'f_i or g_i failed integrating step {self.k}: {error}')
        if not all(map(math.isfinite, x.tolist())):
            raise self.divergence(f'state diverged at step {self.k + 1} '
                                  f'(t = {(self.k + 1) * self.dt:.6f} s): x = '
                                  f'{self.x.tolist()} -> {x.tolist()} under u = {u}')
        self.x = x
        self.k += 1

    def divergence(self, message):
        """The fault for a diverged run."""
        return DivergenceFault(message)

    @property
    def awaiting_control(self):
        """Whether the step timeout applies now (a /control is due before anything else)."""
        return not self.done

    def check_timeout(self, wall):
        """Raise PlantFault if x(t_k) has waited longer than step_timeout at ``wall`` [s]."""
        driver.check_step_timeout(wall, self.sent_at, self.step_timeout,
                                  f'step {self.k} (t = {self.k * self.dt:.6f} s)',
                                  StepTimeoutFault)

    def control(self, ns, effort, wall):
        """A /control stamped ``ns`` [ns] with ``effort`` (list of float) came at ``wall``.

        Returns
        -------
        bool
            Whether a new step is to be published now.
        """
        raise NotImplementedError

    @property
    def ticking(self):
        """Whether steps are due on the clock (:meth:`advance`)."""
        return False

    def advance(self, wall):
        """Integrate the steps due by ``wall`` [s]; returns whether one is to be published."""
        return False

    def wait_s(self, wall):
        """Wall time [s] from ``wall`` to the next due step."""
        raise NotImplementedError

    def live_timing(self):
        """Statistics since the previous call, for /plant/timing (None: none kept)."""
        return None

    def report(self):
        """Extra fields of the final report."""
        return {}


class LockstepStepper(Stepper):
    """Step k waits for the /control stamped t_k (see :class:`Stepper` for parameters)."""

    def control(self, ns, effort, wall):
        """Apply u_k and integrate to t_{k+1} (True: publish it), or finish at step N."""
        effort = list(effort)
        expected = self.k * self.period_ns
        if self.k < 0 or self.done or ns != expected:
            raise PlantFault(f'/control stamped {seconds(ns):.9f} s while waiting '
                             f'for step {self.k} (t = {seconds(expected):.9f} s)')
        if len(effort) != 1 or not math.isfinite(effort[0]):
            raise PlantFault(f'/control of step {self.k} has effort {effort}; '
                             'expected one finite value u')
        return self._finish_step(effort[0])

    def dropped(self):
        """The state of the current step was dropped: no /control will come; apply the held
        input and integrate (True: publish the next step), or finish at step N."""
        return self._finish_step(None)

    def _finish_step(self, u):
        applied = self.applied_input(u)
        if self.k == self.steps:
            self.done = True
            return False
        self.integrate(applied)
        return True


class RealtimeStepper(Stepper):
    """Steps on the monotonic clock (see :class:`Stepper` for parameters).

    The clock starts when u_0 arrives (the loop is closed); tick k is due at
    started_at + k·dt. Each step is integrated with the newest control received: fresh if
    stamped t_k, stale otherwise (u = 0 before any).
    """

    #: Steps come from the clock, not from /control: the spin loop must call the node's poll.
    paced = True

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.stats = RealtimeStats(self.dt)
        self.newest_control = (None, 0.0)  # (step of its stamp, u)
        self.clock_started = False
        self._applying = None  # (u, step of its stamp) over step k, until k is integrated

    def state_sent(self, wall):
        self.stats.state_published(self.k, wall)
        return super().state_sent(wall)

    def divergence(self, message):
        """The fault for a diverged run, with the real-time statistics so far."""
        summary = self.stats.summary()
        if self.control_timeout_steps and not self.watching:
            message += (f' (in the grace after a take-over, unwatched until step '
                        f'{self.watch_from_step})')
        return DivergenceFault(f'{message}; real-time statistics so far: '
                               f'{summary}').with_statistics(summary)

    @property
    def awaiting_control(self):
        """Only u_0 has a timeout: once the clock runs, a late control is stale, no fault."""
        return not self.clock_started

    def control(self, ns, effort, wall):
        """Keep the newest control; start the clock on u_0. Never publishes (False)."""
        effort = list(effort)
        k, remainder = divmod(ns, self.period_ns)
        if remainder or len(effort) != 1 or not math.isfinite(effort[0]):
            raise PlantFault(f'/control stamped {ns} ns with effort {effort}: '
                             'expected a stamp on the step grid and one finite value u')
        self.stats.control_received(k, wall)
        if self.newest_control[0] is None or k > self.newest_control[0]:
            self.newest_control = (k, effort[0])
            if self.link is not None:
                self.link.receive(k, effort[0])
        if not self.clock_started and k == 0:
            self.clock_started = True
            self.started_at = wall
            self.stats.tick(wall)
        return False

    @property
    def ticking(self):
        return self.clock_started and not self.done

    def due(self, wall):
        """The last step due at ``wall`` [s] (at most N)."""
        return min(int((wall - self.started_at) / self.dt + 1e-6), self.steps)

    def advance(self, wall):
        """Integrate every step due by ``wall`` [s] with the newest control; True when a
        step is to be published (the last one due; the periods before it were skipped)."""
        due = self.due(wall)
        if due <= self.k:
            return False
        skipped = due - self.k - 1
        while self.k < due:
            u, control_k = self.applying()
            self.watch(control_k)
            self._applying = None
            self.integrate(u)
            if self.link is not None and self.k < due:  # a skipped step still is measured
                self.link.deliver(self.k, self.x)
        self.stats.tick(wall, skipped)
        if self.k == self.steps:
            self.done = True
        return True

    def applying(self):
        """(u, step of its stamp) applied over step k: the newest control, or what the link
        let arrive; counted once per step, also when the watchdog stops the step and a
        fallback then takes it over."""
        if self._applying is None:
            control_k, u = self.newest_control
            if self.link is not None:  # the link decides what arrived
                u = self.applied_input(None)
                control_k = self.link.held_from
            self.stats.step_applied(self.k, control_k)
            self._applying = (u, control_k)
        return self._applying

    @property
    def watching(self):
        """Whether the watchdog watches the current step (on, and past a take-over's grace)."""
        return bool(self.control_timeout_steps) and self.k >= self.watch_from_step

    def watch(self, control_k):
        """The watchdog, at each step integrated: raise StaleControlFault if the control
        applied over step k (that of step ``control_k``) is more than control_timeout_steps
        periods old. It watches from step 0 (the first controls of a slow start are stale
        all the same) and the steps a late tick catches up on (the plant's own lateness held
        that control over them all the same); after a take-over the fallback's first
        commanded control has control_timeout_steps periods (watch_from_step)."""
        limit = self.control_timeout_steps
        age = self.k + 1 if control_k is None else self.k - control_k
        if age <= limit or not self.watching:
            return
        last = self.stats.last_fresh
        fresh = ('none yet' if last is None
                 else f'{last} (t = {last * self.dt:.6f} s)')
        raise StaleControlFault(
            f'stale control: step {self.k} (t = {self.k * self.dt:.6f} s) would apply the '
            f'control of step {control_k}, {age} periods old > '
            f'control_timeout_steps = {limit}; last fresh step {fresh}; real-time '
            f'statistics so far: {self.stats.brief()}').with_statistics(
                {**self.stats.summary(), 'last_fresh_step': last})

    def wait_s(self, wall):
        return max(0.0, self.started_at + (self.k + 1) * self.dt - wall)

    def live_timing(self):
        return self.stats.live_summary()

    def report(self):
        return {'realtime': self.stats.summary()}


#: Stepper class by the node's ``mode``.
STEPPERS = {'lockstep': LockstepStepper, 'realtime': RealtimeStepper}
