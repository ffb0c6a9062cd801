"""Reference generator node: y_r(t_k) and dy_r/dt(t_k) on /reference, one per plant step.

The node follows /clock (reading only its stamp), which the plant publishes every
``clock_period_steps`` = P steps. On the /clock of step c it publishes, in one burst, every
reference not yet published up to step c + 2P: the step grid is fixed, so y_r ahead of time
is known. That keeps the node off the critical path of a step (the controller already holds
y_r(t_k) when x(t_k) arrives, with P steps to spare) and lets it wake once per P steps
rather than once per step. Exactly one /reference is published for every t_k, k = 0..N, in
both modes (in real time the controller simply drops those of steps the plant skipped).
The schedule is ROS-free (:mod:`cndsc_reference.schedule`); this node publishes it.
"""

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from cndsc_core import protocol, topics
from cndsc_core.builders import reference_from_parameters, unused_reference_parameters
from cndsc_core.schema import REFERENCE_NODE
from cndsc_core.simulate import sample_count
from cndsc_core.timebase import period_ns, seconds, stamp_ns_from_cdr
from cndsc_reference.schedule import ReferenceSchedule
from cndsc_runtime import conversion
from cndsc_runtime.diagnostics import DiagnosticsReporter
from cndsc_runtime.handshake import ReadyAnnouncer, expected_subscribers, status
from cndsc_runtime.messaging import DATA_QOS
from cndsc_runtime.parameters import declare_roles, declare_table, finish_parameters
from cndsc_runtime.process import run_node
from cndsc_runtime.sim_clock import use_cdr_time_source


class ReferenceNode(Node):
    """The reference generator (role 'reference'); see the module docstring."""

    #: Its role in the graph (a bad parameter's 'fault' event names it).
    role = 'reference'

    def __init__(self, **node_options):
        super().__init__('reference', **node_options)
        # its use_sim_time clock is set from the /clock it subscribes to for the schedule
        self.clock_source = use_cdr_time_source(self, subscribe=False)
        p = declare_table(self, REFERENCE_NODE)
        rate, duration, clock_period = p['rate'], p['duration'], p['clock_period_steps']
        lockstep = p['mode'] == 'lockstep'
        roles = declare_roles(self)
        finish_parameters(self, unused=unused_reference_parameters(p['kind']))
        signal = reference_from_parameters(p, given=self._parameter_overrides)
        period = period_ns(rate)
        steps = sample_count(duration, seconds(period))
        self.schedule = ReferenceSchedule(signal, period, steps, clock_period, lockstep)
        self.publisher = self.create_publisher(JointState, topics.REFERENCE.name, DATA_QOS)
        self.reference_out = conversion.JointStateOut(['yr'])
        self.create_subscription(Clock, topics.CLOCK.name, self.on_clock, DATA_QOS, raw=True)
        self.published = 0
        self.health = DiagnosticsReporter(self)
        self.ready = ReadyAnnouncer(self, 'reference', [
            (self.publisher, expected_subscribers(topics.REFERENCE, roles))])

    def on_clock(self, data):
        """On the /clock of step c: publish the references through step c + 2P."""
        clock_ns = stamp_ns_from_cdr(data)
        self.clock_source.set_ns(clock_ns)
        for ns, y_r, dy_r in self.schedule.on_clock(clock_ns):
            self.publisher.publish(self.reference_out.fill(ns, (y_r,), (dy_r,)))
            self.published += 1

    def diagnostics(self):
        """/diagnostics: how many references went out."""
        return DiagnosticStatus.OK, 'running', {'published': self.published}

    def close(self):
        """Report the published count."""
        status(protocol.Counts(role='reference',
                               published={topics.REFERENCE.name: self.published}))


def main(args=None):
    """Entry point ``reference_node``."""
    return run_node(ReferenceNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
