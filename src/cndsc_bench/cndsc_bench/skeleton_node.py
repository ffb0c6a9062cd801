"""The lockstep graph's skeleton: what rclpy and Fast DDS alone allow a layout here.

Four nodes with the real graph's names, topics (the topic table), QoS, use_sim_time and
start-up handshake, publishing and subscribing per step exactly as the real nodes do (the
plant /plant/state, /clock and /plant/truth; the reference one /reference per /clock; the
controller /control and /controller/diagnostics once it has a step's state and reference; the
recorder every recorded topic), but computing nothing: no plant model, no law, no bag. Run
composed (``python -m cndsc_runtime.container --node cndsc_bench.skeleton_node:SkeletonPlant
--node ...``) or one process each; the plant reports ``CNDSC {"event": "skeleton", "steps":
N, "steps_per_s": R}`` once N steps are through. ``make bench`` (scripts/bench_composed.py)
sets it beside the real graph, so the composed / separate ratio of the middleware can be read
apart from the nodes' own work.
"""

import time

from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from cndsc_core import protocol, topics
from cndsc_core.timebase import NS_PER_S, stamp_ns_from_cdr
from cndsc_runtime import conversion
from cndsc_runtime.driver import Driver, StartGate
from cndsc_runtime.handshake import ReadyAnnouncer, expected_subscribers, status
from cndsc_runtime.messaging import DATA_QOS, READY_QOS, wall_timer
from cndsc_runtime.parameters import declare, finish_parameters
from cndsc_runtime.sim_clock import use_cdr_time_source

__all__ = ['SkeletonPlant', 'SkeletonReference', 'SkeletonController', 'SkeletonRecorder',
           'NODES']

#: The plant's state, the truth (f, g) and the diagnostics carry as many values as in
#: example 1 with DSC-PE.
ORDER = 3
DIAGNOSTIC_COUNT = 15
STEP_NS = 1_000_000
SIM_TIME = [Parameter('use_sim_time', value=True)]


class SkeletonPlant(Node):
    """Drives ``steps`` lockstep steps once the graph is matched, then reports the rate."""

    def __init__(self, **node_options):
        super().__init__('plant', **node_options)
        self.steps = declare(self, 'steps', 10000, 'lockstep steps to drive', 1, 10 ** 9)
        finish_parameters(self)
        self.clock_pub = self.create_publisher(Clock, topics.CLOCK.name, DATA_QOS)
        self.state_pub = self.create_publisher(JointState, topics.STATE.name, DATA_QOS)
        self.truth_pub = self.create_publisher(JointState, topics.TRUTH.name, DATA_QOS)
        self.create_subscription(JointState, topics.CONTROL.name, self.on_control, DATA_QOS,
                                 raw=True)
        self.create_subscription(String, topics.READY.name,
                                 lambda message: self.driver.gate.announced(message.data),
                                 READY_QOS)
        self.state_out = conversion.JointStateOut(conversion.state_names(ORDER))
        self.truth_out = conversion.JointStateOut(conversion.truth_names(ORDER))
        self.watched = {pub.topic_name: pub for pub in (self.clock_pub, self.state_pub,
                                                          self.truth_pub)}
        self.driver = Driver(
            StartGate({name: expected_subscribers(topic, topics.ROLES) for name, topic
                       in ((t.name, t) for t in (topics.CLOCK, topics.STATE, topics.TRUTH))},
                      ['reference', 'controller', 'recorder'], 60.0, time.monotonic()),
            self.steps, NS_PER_S / STEP_NS, status)
        self.k = None
        self.started_at = None
        self.timer = wall_timer(self, 0.02, self.on_tick)

    def on_tick(self):
        if self.driver.try_start(time.monotonic(), {name: pub.get_subscription_count()
                                                    for name, pub in self.watched.items()}):
            self.timer.cancel()
            self.k = 0
            self.started_at = time.perf_counter()
            self.publish_step()

    def publish_step(self):
        ns = self.k * STEP_NS
        self.state_pub.publish(self.state_out.fill(ns, (0.1, 0.2, 0.3)))
        self.clock_pub.publish(conversion.clock_cdr(ns))
        self.truth_pub.publish(self.truth_out.fill(ns, (1.0,) * (2 * ORDER)))

    def on_control(self, _data):
        self.k += 1
        if self.k < self.steps:
            self.publish_step()
        elif self.k == self.steps:
            status(protocol.Skeleton(
                steps=self.steps,
                steps_per_s=self.steps / (time.perf_counter() - self.started_at)))

    def close(self):
        """Nothing to report at a stop."""


class SkeletonReference(Node):
    """On each /clock, one /reference of that step (on sim time, like the real reference)."""

    def __init__(self, **node_options):
        super().__init__('reference', parameter_overrides=SIM_TIME, **node_options)
        self.clock_source = use_cdr_time_source(self, subscribe=False)
        finish_parameters(self)
        self.publisher = self.create_publisher(JointState, topics.REFERENCE.name, DATA_QOS)
        self.create_subscription(Clock, topics.CLOCK.name, self.on_clock, DATA_QOS, raw=True)
        self.out = conversion.JointStateOut(['yr'])
        self.ready = ReadyAnnouncer(self, 'reference', [
            (self.publisher, expected_subscribers(topics.REFERENCE, topics.ROLES))])

    def on_clock(self, data):
        ns = stamp_ns_from_cdr(data)
        self.clock_source.set_ns(ns)
        self.publisher.publish(self.out.fill(ns, (0.0,), (1.0,)))

    def close(self):
        """Nothing to report at a stop."""


class SkeletonController(Node):
    """Answers a step once its state and reference are in (on sim time)."""

    def __init__(self, **node_options):
        super().__init__('controller', parameter_overrides=SIM_TIME, **node_options)
        use_cdr_time_source(self)
        finish_parameters(self)
        self.control_pub = self.create_publisher(JointState, topics.CONTROL.name, DATA_QOS)
        self.diagnostics_pub = self.create_publisher(JointState, topics.DIAGNOSTICS.name,
                                                     DATA_QOS)
        self.create_subscription(JointState, topics.STATE.name, self.on_message, DATA_QOS,
                                 raw=True)
        self.create_subscription(JointState, topics.REFERENCE.name, self.on_message,
                                 DATA_QOS, raw=True)
        self.control_out = conversion.JointStateOut(['u'])
        self.diagnostics_out = conversion.JointStateOut(
            [f'd{i}' for i in range(DIAGNOSTIC_COUNT)])
        self.halves = set()
        self.ready = ReadyAnnouncer(self, 'controller', [
            (self.control_pub, expected_subscribers(topics.CONTROL, topics.ROLES)),
            (self.diagnostics_pub, expected_subscribers(topics.DIAGNOSTICS, topics.ROLES))])

    def on_message(self, data):
        ns = conversion.joint_state_values(data)[0]
        if ns not in self.halves:
            self.halves.add(ns)
            return
        self.halves.remove(ns)
        self.control_pub.publish(self.control_out.fill(ns, effort=(0.0,)))
        self.diagnostics_pub.publish(self.diagnostics_out.fill(ns, (0.5,) * DIAGNOSTIC_COUNT))

    def close(self):
        """Nothing to report at a stop."""


class SkeletonRecorder(Node):
    """Takes every recorded topic (raw, like the real recorder) and only counts."""

    def __init__(self, **node_options):
        super().__init__('recorder', **node_options)
        finish_parameters(self)
        self.received = 0
        for topic in topics.RECORDED_TOPICS:
            message_class = Clock if topic is topics.CLOCK else JointState
            self.create_subscription(message_class, topic.name, self.on_message, DATA_QOS,
                                     raw=True)
        self.ready = ReadyAnnouncer(self, 'recorder', [])

    def on_message(self, _data):
        self.received += 1

    def close(self):
        """Nothing to report at a stop."""


#: Role -> ``MODULE:CLASS`` for the container.
NODES = {role: f'{__name__}:{cls.__name__}' for role, cls in (
    ('plant', SkeletonPlant), ('reference', SkeletonReference),
    ('controller', SkeletonController), ('recorder', SkeletonRecorder))}
