"""When the graph's driver (the plant, or the feeder in its role) may start step 0, and how
often it reports progress. ROS-free: the node hands in counts, role names and times.
"""

from cndsc_core.checks import GraphFault

__all__ = ['PROGRESS_PERIOD_S', 'StartGate', 'Progress']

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
        Roles whose announcement on /cndsc/ready the driver waits for.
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
        self.waiting_for = set(roles)
        self.timeout = timeout
        self.created_at = created_at

    def announced(self, role):
        """A role announced on /cndsc/ready (a repeat or an unknown role changes nothing)."""
        self.waiting_for.discard(role)

    def is_open(self, t, matched):
        """Whether step 0 may start at wall time ``t``, given ``matched`` (topic name →
        matched subscriptions now). Raises GraphFault once the timeout is over."""
        short = [f'{name} ({matched.get(name, 0)}/{count} matched{self.notes.get(name, "")})'
                 for name, count in self.needed.items() if matched.get(name, 0) < count]
        if not short and not self.waiting_for:
            return True
        if t - self.created_at > self.timeout:
            missing = [f'{role} (not ready)' for role in sorted(self.waiting_for)] + short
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
