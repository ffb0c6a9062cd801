"""The driver of the graph's steps, ROS-free: the plant, the re-evaluation feeder in its role,
and the skeleton benchmark's plant all go gate → start → progress → timeout → done through
:class:`Driver`. The node hands in counts, role names and times, and publishes the steps.
"""

from collections import Counter
from collections.abc import Callable

from cndsc_core import protocol
from cndsc_core.checks import GraphFault

__all__ = ['PROGRESS_PERIOD_S', 'StartGate', 'Progress', 'Driver', 'StepTimeoutFault',
           'check_step_timeout']

#: Wall time [s] between two progress reports of a running driver.
PROGRESS_PERIOD_S = 0.5


class StartGate:
    """Open once every publisher has its subscriptions and every other role has announced
    on /cndsc/ready; a fault naming what is missing (the roles not ready and the topics not
    matched: a role waits for its own subscribers, so both lists point at the cause) once
    ``timeout`` has passed without.

    Parameters
    ----------
    needed : dict
        Topic name → matched subscriptions its publisher must reach.
    roles : iterable of str
        Roles whose announcement on /cndsc/ready the driver waits for (a role listed k times,
        as 'controller' in a run of k controllers, waits for k announcements).
    timeout : float
        ``start_timeout`` [s].
    created_at : float
        Wall time [s] (steady clock) from which the timeout runs.
    notes : dict, optional
        Topic name → what the fault adds to its count (where the needed count comes from).
    """

    def __init__(self, needed, roles, timeout, created_at, notes=None):
        self.needed = dict(needed)
        self.notes = dict(notes or {})
        self.waiting_for = Counter(roles)
        self.timeout = timeout
        self.created_at = created_at

    def announced(self, role):
        """A role announced on /cndsc/ready (an unknown role, or one more announcement than
        expected, changes nothing)."""
        if self.waiting_for[role] > 0:
            self.waiting_for[role] -= 1

    def is_open(self, t, matched):
        """Whether step 0 may start at wall time ``t``, given ``matched`` (topic name →
        matched subscriptions now). Raises GraphFault once the timeout is over."""
        short = [f'{name} ({matched.get(name, 0)}/{count} matched{self.notes.get(name, "")})'
                 for name, count in self.needed.items() if matched.get(name, 0) < count]
        if not short and not +self.waiting_for:
            return True
        if t - self.created_at > self.timeout:
            missing = [f'{role} (not ready)' for role in sorted(+self.waiting_for)] + short
            raise GraphFault(f'graph not matched within start_timeout = {self.timeout} s; '
                             f'still waiting for: {", ".join(missing)}')
        return False


class Progress:
    """Says when the next progress report is due: at the first call, then at most once every
    ``period`` [s]."""

    def __init__(self, period=PROGRESS_PERIOD_S):
        self.period = period
        self.reported_at = None

    def due(self, t):
        """Whether to report at wall time ``t`` (it then counts as reported)."""
        if self.reported_at is not None and t - self.reported_at < self.period:
            return False
        self.reported_at = t
        return True


class StepTimeoutFault(GraphFault):
    """No /control came within step_timeout."""

    #: The fault's kind in the node's 'fault' status line (cndsc_runtime.process).
    kind = 'step_timeout'


def check_step_timeout(t: float, sent_at: float | None, step_timeout: float | None, step: str,
                       fault: type[GraphFault] = StepTimeoutFault) -> None:
    """Raise ``fault`` naming ``step`` (e.g. 'step 3 (t = 0.003000 s)') if the step published
    at ``sent_at`` has waited longer than ``step_timeout`` at ``t`` [s] (None: not yet sent,
    or no timeout)."""
    if step_timeout is not None and sent_at is not None and t - sent_at > step_timeout:
        raise fault(f'no /control for {step} within step_timeout = {step_timeout} s')


class Driver:
    """A graph driver's life from its start-up gate to its last step, reported to the
    orchestrator: 'started' once the gate opens, 'progress' at most every ``period``, a
    :class:`StepTimeoutFault` when a step waits past ``step_timeout``, 'done' once.

    Parameters
    ----------
    gate : StartGate
    steps : int
        N: the run has steps k = 0..N.
    rate_hz : float
        Steps per sim second (the progress's sim time is step / rate_hz).
    report : callable
        Takes each :mod:`cndsc_core.protocol` event (the node's status line).
    step_timeout : float or None
        Wall seconds a published step may wait for its /control (None: no timeout).
    period : float
        Wall seconds between two progress reports.
    """

    def __init__(self, gate: StartGate, steps: int, rate_hz: float,
                 report: Callable[[object], None], step_timeout: float | None = None,
                 period: float = PROGRESS_PERIOD_S):
        self.gate = gate
        self.steps = steps
        self.rate_hz = rate_hz
        self.report = report
        self.step_timeout = step_timeout
        self.progress = Progress(period)
        self.started_at: float | None = None
        self.sent_at: float | None = None
        self.finished = False

    @property
    def started(self) -> bool:
        """Whether step 0 has started."""
        return self.started_at is not None

    def try_start(self, t: float, matched: dict) -> bool:
        """Whether step 0 starts now, at wall time ``t`` [s] with ``matched`` (topic →
        matched subscriptions): true once, when the gate opens ('started' reported). Raises
        GraphFault once the gate's timeout is over."""
        if self.started or not self.gate.is_open(t, matched):
            return False
        self.started_at = t
        self.report(protocol.Started(steps=self.steps, rate_hz=self.rate_hz))
        return True

    def sent(self, t: float) -> None:
        """A step was published at wall time ``t`` [s]: its /control is awaited from now."""
        self.sent_at = t

    def check_timeout(self, t: float, step: str) -> None:
        """:func:`check_step_timeout` of the step published last, named ``step``."""
        check_step_timeout(t, self.sent_at, self.step_timeout, step)

    def progress_due(self, t: float) -> bool:
        """Whether a progress report is due at ``t`` [s] (it then counts as reported)."""
        return self.started and self.progress.due(t)

    def report_progress(self, t: float, step: int, since: float | None = None) -> None:
        """Report 'progress' at ``step`` (call when :meth:`progress_due`); its wall time runs
        from ``since`` [s] (default: the start; the real-time plant's clock starts at u_0)."""
        self.report(protocol.Progress(step=step, sim_time=step / self.rate_hz,
                                      wall_time=t - (self.started_at if since is None
                                                     else since)))

    def finish(self, t: float, since: float | None = None, **fields) -> bool:
        """Report 'done' at ``t`` [s] (wall time from ``since`` as in :meth:`report_progress`;
        ``fields``, e.g. the real-time summary), once; returns whether this call reported
        it."""
        if self.finished:
            return False
        self.finished = True
        self.report(protocol.Done(steps=self.steps, wall_time=t - (
            self.started_at if since is None else since), **fields))
        return True
