"""Pairing of /plant/state and /reference by stamp, for the controller node (no ROS).

The two halves of step k, the state x(t_k) and the reference (y_r, dy_r/dt)(t_k), arrive
separately and in any order, keyed by their stamp t_k in integer ns. A step is answered
as soon as both halves are in:

* lockstep: its stamp must lie on the step grid and follow the previously answered stamp
  by exactly one period, otherwise the run stops;
* real time: only the newest complete step is answered (:meth:`StepPairing.newest`, after
  the node has taken every half pending in its subscriptions); answering it drops every
  older unanswered half (the plant has moved on), and the steps between the previously
  answered stamp and this one count as skipped, for the controller to integrate with the
  last sample held. A half older than the last answered step is dropped on arrival;
* lockstep over a link that drops states (``state_drops``): a step may follow the previous
  one by several periods, the steps between are held as in real time, and a reference
  whose state never comes is dropped with them.

A half that waits longer than ``step_timeout`` for its partner stops the run (over a link
that drops states, only a state can: its reference always comes).
"""

from typing import NamedTuple

from cndsc_core import topics
from cndsc_core.checks import GraphFault
from cndsc_core.timebase import seconds

__all__ = ['PairingFault', 'PartnerTimeoutFault', 'Sample', 'Pair', 'StepPairing']


class PairingFault(GraphFault):
    """The run must stop: a message of the wrong shape, a stamp off the lockstep grid, or a
    half whose partner did not come in time."""

    #: The fault's kind in the node's 'fault' status line (cndsc_runtime.process).
    kind = 'fault'


class PartnerTimeoutFault(PairingFault):
    """A half waited longer than step_timeout for its partner."""

    kind = 'step_timeout'


class Sample(NamedTuple):
    """The controller's input of one step.

    Attributes
    ----------
    t : float
        t_k [s].
    x : list of float
        Plant state x(t_k).
    y_r, dy_r : float
        Reference y_r(t_k) and its derivative dy_r/dt(t_k).
    """

    t: float
    x: list
    y_r: float
    dy_r: float


class Pair(NamedTuple):
    """A step ready to be answered.

    Attributes
    ----------
    ns : int
        Its stamp t_k [ns].
    sample : Sample
        Its state and reference.
    skipped : int
        Steps between the previously answered one and this one (0 in lockstep).
    held : Sample or None
        The previously answered sample, to hold over the skipped steps (None at first).
    """

    ns: int
    sample: Sample
    skipped: int
    held: Sample | None


class StepPairing:
    """Pair states and references by stamp and check the step order.

    Parameters
    ----------
    period_ns : int
        Step period dt [ns].
    order : int
        n, the number of states a /plant/state must carry.
    step_timeout : float
        Wall time [s] a half may wait for its partner.
    realtime : bool
        Real-time behaviour (drop older halves, count skipped steps) instead of lockstep.
    state_drops : bool
        Lockstep over a link that drops states: gaps on the grid are held, not faults.
    """

    def __init__(self, period_ns, order, step_timeout, realtime=False, state_drops=False):
        self.period_ns = period_ns
        self.dt = seconds(period_ns)
        self.order = order
        self.step_timeout = step_timeout
        self.realtime = realtime
        self.state_drops = state_drops
        self.states = {}  # ns -> (wall [s] at arrival, x)
        self.references = {}  # ns -> (wall [s] at arrival, y_r, dy_r)
        self.last_ns = None
        self.last_sample = None
        self.skipped_steps = 0
        self.answered_steps = 0

    def add_state(self, ns: int, x, wall: float, pair: bool = True) -> 'Pair | None':
        """Take x(t_k) stamped ``ns`` [ns], received at ``wall`` [s].

        Parameters
        ----------
        pair : bool
            Answer its step if its reference is in too (False: only keep it, for
            :meth:`newest`).

        Returns
        -------
        Pair or None
            The step, if its reference is in too (and ``pair``).
        """
        if len(x) != self.order:
            raise PairingFault(f'{topics.STATE.name} has {len(x)} values, the '
                               f'controller is for n = {self.order}')
        if self._moot(ns):
            return None
        self.states[ns] = (wall, list(x))
        return self._pair(ns) if pair else None

    def add_reference(self, ns: int, position, velocity, wall: float,
                      pair: bool = True) -> 'Pair | None':
        """Take ``position`` = [y_r] and ``velocity`` = [dy_r/dt] stamped ``ns`` [ns],
        received at ``wall`` [s] (``pair`` as in :meth:`add_state`).

        Returns
        -------
        Pair or None
            The step, if its state is in too (and ``pair``).
        """
        if len(position) != 1 or len(velocity) != 1:
            raise PairingFault(f'{topics.REFERENCE.name} must carry position [y_r] and '
                               'velocity [dy_r/dt]')
        if self.state_drops and self.last_ns is not None and ns <= self.last_ns:
            return None  # its state was dropped: a later step is answered already
        if self._moot(ns):
            return None
        self.references[ns] = (wall, position[0], velocity[0])
        return self._pair(ns) if pair else None

    def _moot(self, ns):
        """Real time: a half at or before the last answered step will never be answered."""
        return self.realtime and self.last_ns is not None and ns <= self.last_ns

    def newest(self) -> 'Pair | None':
        """Real time: answer the newest step whose two halves are in, dropping every older
        half and counting the steps between as skipped; None if no step is complete."""
        complete = self.states.keys() & self.references.keys()
        return self._pair(max(complete)) if complete else None

    def _pair(self, ns):
        if ns not in self.states or ns not in self.references:
            return None
        if self.realtime:
            self._drop_older_than(ns)
            skipped = self._skipped_before(ns)
        elif self.state_drops:
            self._check_grid(ns, gaps=True)
            self._drop_older_than(ns)
            skipped = self._skipped_before(ns)
        else:
            self._check_grid(ns)
            skipped = 0
        _, x = self.states.pop(ns)
        _, y_r, dy_r = self.references.pop(ns)
        held = self.last_sample
        self.last_ns = ns
        self.last_sample = Sample(seconds(ns), x, y_r, dy_r)
        self.skipped_steps += skipped
        self.answered_steps += 1
        return Pair(ns, self.last_sample, skipped, held)

    @property
    def last_step(self) -> int:
        """k of the last answered step (-1 before any); answered_steps + skipped_steps is
        last_step + 1 in every mode."""
        return -1 if self.last_ns is None else self.last_ns // self.period_ns

    def _check_grid(self, ns, gaps=False):
        """Lockstep: the stamp is on the grid and one period after the last answered (with
        ``gaps``: any whole number of periods after it)."""
        follows = (self.last_ns is None or ns == self.last_ns + self.period_ns
                   or (gaps and ns > self.last_ns))
        if ns % self.period_ns or not follows:
            raise PairingFault(f'step stamped {seconds(ns):.9f} s does not follow '
                               f'{seconds(self.last_ns or 0):.9f} s by '
                               f'{"whole periods" if gaps else "one period"} ({self.dt} s)')

    def _drop_older_than(self, ns):
        """Real time: halves older than the step answered now will never be answered."""
        for pending in (self.states, self.references):
            for old in [j for j in pending if j < ns]:
                del pending[old]

    def _skipped_before(self, ns):
        """Real time: whole steps between the last answered stamp and ``ns``."""
        if self.last_ns is None:
            return 0
        return max((ns - self.last_ns) // self.period_ns - 1, 0)

    def overdue(self, wall):
        """The first half that has waited longer than step_timeout at ``wall`` [s].

        Returns
        -------
        (str, int) or None
            The topic that did not deliver the partner, and the stamp [ns].
        """
        waiting = [(topics.REFERENCE.name, self.states)]
        if not self.state_drops:
            waiting.append((topics.STATE.name, self.references))
        for missing, pending in waiting:
            for ns, entry in pending.items():
                if wall - entry[0] > self.step_timeout:
                    return missing, ns
        return None

    def check_timeout(self, wall):
        """Raise PairingFault if a half has waited longer than step_timeout at ``wall`` [s]."""
        late = self.overdue(wall)
        if late is not None:
            missing, ns = late
            raise PartnerTimeoutFault(f'no {missing} for t = {seconds(ns):.6f} s '
                               f'within step_timeout = {self.step_timeout} s')
