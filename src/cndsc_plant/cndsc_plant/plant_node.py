"""Plant simulator node: a strict-feedback plant (2)/(46), in lockstep or in real time.

Lockstep (``mode: lockstep``, deterministic): step k publishes /clock, /plant/state and
/plant/truth stamped t_k = k·dt, waits for the /control stamped t_k, integrates to t_{k+1}
with u held (RK4, ``substeps``); k = 0..N. A /control that does not come within
``step_timeout``, a wrong stamp, or a non-finite value stops the run (exit 1).

Real time (``mode: realtime``): x(0) is published as in lockstep, and the wall clock
starts at t_0, when u_0 arrives (the loop is closed; a u_0 that does not come within
``step_timeout`` is a fault). Then the node's spin loop waits for the next tick t_0 + k·dt on
the steady clock (``poll``: the executor's own wait with a timeout, so a /control wakes it
early and a tick costs no timer thread); each tick integrates the elapsed step(s) with the
newest /control received and publishes the state of the tick, stamped with the sim time
k·dt = time since start. Freshness of the applied control, latency, jitter and overruns
(:mod:`cndsc_plant.timing`) go live to /plant/timing and into the final report.

Either way the node is the graph's driver: it starts step 0 only when every other node has
announced on /cndsc/ready that its publishers are matched and its own publishers have all
their subscriptions.
"""

import math

import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from cndsc_core import topics
from cndsc_core.builders import build_plant
from cndsc_core.checks import ParameterError, finite_vector
from cndsc_core.simulate import rk4_step, sample_count
from cndsc_plant.timing import TIMING_NAMES, RealtimeStats
from cndsc_runtime import conversion
from cndsc_runtime.node_support import (
    DATA_QOS,
    READY_QOS,
    SPIN_SLICE_S,
    GraphFault,
    declare,
    declare_roles,
    expected_subscribers,
    finish_parameters,
    run_node,
    status,
    wall_timer,
)
from cndsc_runtime.node_support import monotonic as now


class PlantNode(Node):
    """The plant of the graph (role 'plant'); see the module docstring."""

    def __init__(self):
        super().__init__('plant')
        example = declare(self, 'example', 1, 'paper example 1-3 (Section VI); 0 = use f, g',
                          0, 3)
        f = declare(self, 'f', [''], 'f_1..f_n as expressions in x1..xi (example 0 only)')
        g = declare(self, 'g', [''], 'g_1..g_n as expressions in x1..xi (example 0 only)')
        x0 = declare(self, 'x0', [0.0], 'initial state x(0), one value per state '
                     '(a single value is used for every state)')
        rate = declare(self, 'rate', 1000.0, 'step rate 1/dt [Hz]', 1.0, 1e6)
        duration = declare(self, 'duration', 20.0, 'simulated time [s]; N = duration·rate',
                           1e-6, 1e6)
        self.substeps = declare(self, 'substeps', 1, 'RK4 sub-steps per sample', 1, 1000)
        self.step_timeout = declare(self, 'step_timeout', 5.0,
                                    'wall time [s] to wait for /control of a step', 0.01, 3600.0)
        self.start_timeout = declare(self, 'start_timeout', 60.0,
                                     'wall time [s] to wait for the graph to be matched',
                                     0.1, 3600.0)
        self.clock_every = declare(self, 'clock_period_steps', 1,
                                   'publish /clock every this many steps (P; the reference '
                                   'node publishes on /clock)', 1, 1000000)
        self.mode = declare(self, 'mode', 'lockstep', 'lockstep (waits for each /control) or '
                            'realtime (steps on the wall clock)', choices=['lockstep', 'realtime'])
        roles = declare_roles(self)
        finish_parameters(self)
        if example == 0 and (f == [''] or g == ['']):
            raise ParameterError('f: example 0 needs the expressions f and g of the plant')
        if example != 0 and (f != [''] or g != ['']):
            raise ParameterError(f'f: f and g are given by example {example}; set example: 0 '
                                 'to define your own plant')
        self.plant = build_plant(example, f, g)
        n = self.plant.order
        self.x = finite_vector('x0', x0[0] if len(x0) == 1 else x0, n)
        self.period_ns = conversion.period_ns(rate)
        self.dt = conversion.seconds(self.period_ns)
        self.steps = sample_count(duration, self.dt)
        self.state_names = conversion.state_names(n)
        self.truth_names = conversion.truth_names(n)

        self.clock_pub = self.create_publisher(Clock, topics.CLOCK.name, DATA_QOS)
        self.state_pub = self.create_publisher(JointState, topics.STATE.name, DATA_QOS)
        self.truth_pub = self.create_publisher(JointState, topics.TRUTH.name, DATA_QOS)
        self.create_subscription(JointState, topics.CONTROL.name, self.on_control, DATA_QOS)
        self.create_subscription(String, topics.READY.name, self.on_ready, READY_QOS)
        self.expected = [(pub, expected_subscribers(topic, roles)) for pub, topic in (
            (self.clock_pub, topics.CLOCK), (self.state_pub, topics.STATE),
            (self.truth_pub, topics.TRUTH))]
        self.waiting_for = {role for role in roles if role != 'plant'}
        self.published = {t.name: 0 for t in (topics.CLOCK, topics.STATE, topics.TRUTH)}
        self.k = -1
        self.next_clock_k = 0
        self.done = False
        self.created_at = now()
        self.sent_at = None
        self.started_at = None
        self.progress_at = 0.0
        self.timer = wall_timer(self, 0.02, self.on_tick)
        if self.mode == 'realtime':
            self.stats = RealtimeStats(self.dt)
            self.timing_pub = self.create_publisher(JointState, topics.TIMING.name, DATA_QOS)
            self.newest_control = (None, 0.0)  # (step k of its stamp, u)
            self.clock_started = False

    def on_ready(self, message):
        self.waiting_for.discard(message.data)

    def on_tick(self):
        """Start when matched; watch the step timeout; report progress."""
        t = now()
        if self.k < 0:
            matched = all(pub.get_subscription_count() >= c for pub, c in self.expected)
            if matched and not self.waiting_for:
                self.k = 0
                self.started_at = t
                status('started', steps=self.steps, rate_hz=1.0 / self.dt)
                self.publish_step()
            elif t - self.created_at > self.start_timeout:
                missing = sorted(self.waiting_for) or [
                    f'{pub.topic_name} ({pub.get_subscription_count()}/{c} subscriptions)'
                    for pub, c in self.expected if pub.get_subscription_count() < c]
                raise GraphFault(f'graph not matched within start_timeout = '
                                 f'{self.start_timeout} s; still waiting for: '
                                 f'{", ".join(missing)}')
            return
        clock_running = self.mode == 'realtime' and self.clock_started
        if self.done or clock_running:  # real time reports from poll()
            return
        if t - self.sent_at > self.step_timeout:
            raise GraphFault(f'no /control for step {self.k} (t = {self.k * self.dt:.6f} s) '
                             f'within step_timeout = {self.step_timeout} s')
        self.report_progress(t)

    def report_progress(self, t):
        """Every 0.5 s: progress to the orchestrator and, in real time, /plant/timing."""
        if t - self.progress_at < 0.5:
            return
        self.progress_at = t
        if self.mode == 'realtime':
            summary = self.stats.live_summary()
            self.timing_pub.publish(conversion.joint_state(
                self.k * self.period_ns, TIMING_NAMES, [summary[n] for n in TIMING_NAMES]))
        status('progress', step=self.k, sim_time=self.k * self.dt,
               wall_time=t - self.started_at)

    def publish_step(self):
        """Publish /plant/state, /clock (at steps 0, P, 2P, ...; in real time the first step
        at or past each, as steps may be skipped) and /plant/truth of t_k."""
        ns = self.k * self.period_ns
        self.state_pub.publish(conversion.joint_state(ns, self.state_names, self.x))
        self.sent_at = now()  # the state first: it is the critical path of the step
        if self.k >= self.next_clock_k:
            self.clock_pub.publish(conversion.clock(ns))
            self.published[topics.CLOCK.name] += 1
            self.next_clock_k = (self.k // self.clock_every + 1) * self.clock_every
        try:
            values = np.concatenate([self.plant.f(self.x), self.plant.g(self.x)])
        except (OverflowError, ValueError, ZeroDivisionError) as error:
            raise self.divergence(f'f_i, g_i not computable at step {self.k} '
                                  f'(x = {self.x.tolist()}): {error}') from None
        self.truth_pub.publish(conversion.joint_state(ns, self.truth_names, values))
        self.published[topics.STATE.name] += 1
        self.published[topics.TRUTH.name] += 1
        if self.mode == 'realtime':
            self.stats.state_published(self.k, self.sent_at)

    def integrate(self, u):
        """x(t_k) -> x(t_{k+1}) with u held; a non-finite state stops the run."""
        try:
            x = rk4_step(self.plant, self.k * self.dt, self.x, u, self.dt, self.substeps)
        except (OverflowError, ValueError, ZeroDivisionError) as error:
            x = np.full(self.plant.order, np.nan)
            self.get_logger().error(f'f_i or g_i failed integrating step {self.k}: {error}')
        if not np.all(np.isfinite(x)):
            raise self.divergence(f'state diverged at step {self.k + 1} '
                                  f'(t = {(self.k + 1) * self.dt:.6f} s): x = '
                                  f'{self.x.tolist()} -> {x.tolist()} under u = {u}')
        self.x = x
        self.k += 1

    def divergence(self, message):
        """The fault to raise for a diverged run (with the real-time statistics so far)."""
        if self.mode == 'realtime':
            message += f'; real-time statistics so far: {self.stats.summary()}'
        return GraphFault(message)

    def poll(self):
        """Real time: run the tick if it is due; the spin loop then waits until the next."""
        if self.mode != 'realtime' or not self.clock_started or self.done:
            return SPIN_SLICE_S
        t = now()
        due = min(int((t - self.started_at) / self.dt + 1e-6), self.steps)
        if due > self.k:
            self.on_realtime_tick(t, due)
            if self.done:
                return SPIN_SLICE_S
            # Right after a tick: the report uses the slack of the period, not a tick's time.
            self.report_progress(t)
            t = now()
        return max(0.0, self.started_at + (self.k + 1) * self.dt - t)

    def on_realtime_tick(self, t, due):
        """Integrate every step due by t with the newest control; publish the last one."""
        skipped = due - self.k - 1
        while self.k < due:
            control_k, u = self.newest_control
            self.stats.step_applied(self.k, control_k)
            self.integrate(u)
        self.stats.tick(t, skipped)
        self.publish_step()
        if self.k == self.steps:
            self.done = True
            status('done', steps=self.steps, wall_time=now() - self.started_at,
                   realtime=self.stats.summary())

    def on_control(self, message):
        """Apply u_k, integrate to t_{k+1}, publish the next step (or finish)."""
        ns = conversion.stamp_ns(message.header.stamp)
        if self.mode == 'realtime':
            self.on_realtime_control(ns, message)
            return
        expected = self.k * self.period_ns
        if self.k < 0 or self.done or ns != expected:
            raise GraphFault(f'/control stamped {conversion.seconds(ns):.9f} s while waiting '
                             f'for step {self.k} (t = {conversion.seconds(expected):.9f} s)')
        if len(message.effort) != 1 or not math.isfinite(message.effort[0]):
            raise GraphFault(f'/control of step {self.k} has effort {list(message.effort)}; '
                             'expected one finite value u')
        if self.k == self.steps:
            self.done = True
            status('done', steps=self.steps, wall_time=now() - self.started_at)
            return
        self.integrate(message.effort[0])
        self.publish_step()

    def on_realtime_control(self, ns, message):
        """Keep the newest control; a stale or late one is counted, not a fault."""
        k, remainder = divmod(ns, self.period_ns)
        if remainder or len(message.effort) != 1 or not math.isfinite(message.effort[0]):
            raise GraphFault(f'/control stamped {ns} ns with effort {list(message.effort)}: '
                             'expected a stamp on the step grid and one finite value u')
        t = now()
        self.stats.control_received(k, t)
        if self.newest_control[0] is None or k > self.newest_control[0]:
            self.newest_control = (k, message.effort[0])
        if not self.clock_started and k == 0:
            # The wall clock starts when the loop is closed: u_0, computed from x(0) by a
            # controller that initialises from it, is in. Tick k then comes at t + k·dt.
            self.clock_started = True
            self.started_at = t
            self.stats.tick(t)

    def close(self):
        """Report the published counts (the orchestrator checks them against the bag)."""
        status('counts', role='plant', published=self.published)


def main(args=None):
    """Entry point ``plant_node``."""
    return run_node(PlantNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
