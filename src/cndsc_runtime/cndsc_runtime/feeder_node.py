"""Feeder node: a recorded run's /reference and /plant/state, fed in lockstep to a controller.

Stands in for plant and reference in an open-loop re-evaluation (role 'plant', the graph's
driver). Once the controller and the recorder have announced on /cndsc/ready and both feeds
are matched, it publishes the recorded /reference and /plant/state bytes of step k, waits
for the /control stamped t_k, then feeds step k+1: deterministic, no timing dependence.
A /control with another stamp, or none within ``step_timeout``, stops the run (exit 1).
"""

from time import monotonic

from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from cndsc_analysis.bag import BagError
from cndsc_analysis.feed import load_feed
from cndsc_core import protocol, topics
from cndsc_core.checks import GraphFault, ParameterError
from cndsc_core.schema import FEEDER_NODE
from cndsc_core.timebase import seconds, stamp_ns_from_cdr
from cndsc_runtime.driver import Driver, StartGate
from cndsc_runtime.handshake import expected_subscribers, status
from cndsc_runtime.messaging import DATA_QOS, READY_QOS, wall_timer
from cndsc_runtime.parameters import declare_roles, declare_table, finish_parameters
from cndsc_runtime.process import run_node


class FeederNode(Node):
    """The feeder (role 'plant'); see the module docstring."""

    #: Its role in the graph (a bad parameter's 'fault' event names it).
    role = 'plant'

    def __init__(self):
        super().__init__('feeder')
        p = declare_table(self, FEEDER_NODE)
        source, self.step_timeout = p['source'], p['step_timeout']
        self.start_timeout = p['start_timeout']
        roles = declare_roles(self)
        finish_parameters(self)
        if not source:
            raise ParameterError('source: the recorded bag to feed is required')
        try:
            self.feed = load_feed(source)
        except BagError as error:
            raise ParameterError(f'source: {error}') from None
        self.reference_pub = self.create_publisher(JointState, topics.REFERENCE.name, DATA_QOS)
        self.state_pub = self.create_publisher(JointState, topics.STATE.name, DATA_QOS)
        watched = ((self.reference_pub, topics.REFERENCE), (self.state_pub, topics.STATE))
        self.watched = [pub for pub, _ in watched]
        self.driver = Driver(StartGate(
            {pub.topic_name: expected_subscribers(topic, roles) for pub, topic in watched},
            [role for role in roles if role in ('controller', 'recorder')],
            self.start_timeout, monotonic()), self.steps, self.feed.rate, status,
            self.step_timeout)
        self.create_subscription(JointState, topics.CONTROL.name, self.on_control, DATA_QOS,
                                 raw=True)
        self.create_subscription(String, topics.READY.name, self.on_ready, READY_QOS)
        self.k = -1
        self.fed = 0
        self.timer = wall_timer(self, 0.02, self.on_tick)

    @property
    def steps(self):
        """N: the feed has steps k = 0..N."""
        return len(self.feed.stamps) - 1

    def on_ready(self, message):
        self.driver.gate.announced(message.data)

    def on_tick(self):
        """Start when matched; watch the step timeout; report progress every 0.5 s."""
        t = monotonic()
        if self.k < 0:
            matched = {pub.topic_name: pub.get_subscription_count() for pub in self.watched}
            if self.driver.try_start(t, matched):
                self.k = 0
                self.publish_step()
            return
        if self.k > self.steps:
            return
        self.driver.check_timeout(
            t, f'step {self.k} (t = {seconds(self.feed.stamps[self.k]):.6f} s)')
        if self.driver.progress_due(t):
            self.driver.report_progress(t, self.k)

    def publish_step(self):
        """The recorded reference, then the state, of step k."""
        self.reference_pub.publish(self.feed.reference[self.k])
        self.state_pub.publish(self.feed.state[self.k])
        self.driver.sent(monotonic())
        self.fed += 1

    def on_control(self, data):
        """The answer to step k: feed step k + 1, or finish."""
        ns = stamp_ns_from_cdr(bytes(data))
        expected = self.feed.stamps[self.k] if 0 <= self.k <= self.steps else None
        if ns != expected:
            raise GraphFault(f'/control stamped {seconds(ns):.9f} s while waiting for step '
                             f'{self.k}')
        self.k += 1
        if self.k > self.steps:
            self.driver.finish(monotonic())
            return
        self.publish_step()

    def close(self):
        """Report the published counts."""
        status(protocol.Counts(role='plant', published={topics.REFERENCE.name: self.fed,
                                                        topics.STATE.name: self.fed}))


def main(args=None):
    """Entry point ``feeder_node``."""
    return run_node(FeederNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
