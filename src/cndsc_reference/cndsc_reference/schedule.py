"""The reference node's burst-ahead schedule (no ROS).

The plant publishes /clock every P = ``clock_period_steps`` steps. On the /clock of step c
the reference node publishes, in one burst, every reference not yet published through step
c + 2P (at most through step N): y_r on the fixed step grid is known ahead of time, so the
controller holds y_r(t_k) before x(t_k) arrives. Each step's reference is published once.
"""

from cndsc_core.checks import GraphFault
from cndsc_core.timebase import seconds

__all__ = ['ScheduleFault', 'ReferenceSchedule']


class ScheduleFault(GraphFault):
    """The run must stop: a /clock off the step grid, or (lockstep) a /clock gap larger than
    P."""


class ReferenceSchedule:
    """Which references to publish on each /clock, and their values.

    Parameters
    ----------
    signal : callable
        ``signal(t) -> (y_r, dy_r)``, t [s].
    period_ns : int
        Step period dt [ns].
    steps : int
        N: references are published for steps 0..N.
    clock_period_steps : int
        P: the plant's /clock period in steps.
    lockstep : bool
        Lockstep, where every /clock comes at most P steps after the previous one (in real
        time the plant may skip steps and with them a /clock).
    """

    def __init__(self, signal, period_ns, steps, clock_period_steps=1, lockstep=True):
        self.signal = signal
        self.period_ns = period_ns
        self.dt = seconds(period_ns)
        self.steps = steps
        self.clock_period = clock_period_steps
        self.horizon = 2 * clock_period_steps
        self.lockstep = lockstep
        self.last_clock_k = None
        self.next_k = 0

    def on_clock(self, ns):
        """The /clock of t_c = ``ns`` [ns] came: the references to publish now.

        Returns
        -------
        list of (int, float, float)
            (t_k [ns], y_r(t_k), dy_r/dt(t_k)) of every step not yet published through step
            c + 2P (at most N), in step order.
        """
        c, remainder = divmod(ns, self.period_ns)
        if remainder:
            raise ScheduleFault(f'/clock {ns} ns is not a multiple of the period '
                                f'{self.period_ns} ns (rate mismatch between plant and '
                                'reference)')
        if self.lockstep and self.last_clock_k is not None \
                and c - self.last_clock_k > self.clock_period:
            raise ScheduleFault(f'/clock of step {c} follows step {self.last_clock_k}: more '
                                f'than clock_period_steps = {self.clock_period} apart; give '
                                'plant and reference the same clock_period_steps')
        self.last_clock_k = c
        burst = []
        for k in range(self.next_k, min(c + self.horizon, self.steps) + 1):
            # t_k = k · dt, as the in-process loop computes it (ns · 1e-9 can differ in
            # the last bit).
            y_r, dy_r = self.signal(k * self.dt)
            burst.append((k * self.period_ns, y_r, dy_r))
            self.next_k = k + 1
        return burst
