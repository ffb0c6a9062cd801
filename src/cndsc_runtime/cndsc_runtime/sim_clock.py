"""Sim time from /clock's CDR: a node's use_sim_time clock without a Python message per tick.

rclpy's TimeSource subscribes to /clock with a deserializing subscription: every /clock
becomes a Python ``Clock`` message, then an ``rclpy.time.Time`` from it, before the node's
clock is set. :class:`CdrTimeSource` is that TimeSource (the same topic, QoS, parameter
handling and clocks) reading the stamp straight from the CDR bytes. A node that subscribes
to /clock for its own work anyway (the reference, whose schedule runs on it) passes its
stamps on (:meth:`CdrTimeSource.set_ns`) and the time source keeps no subscription
of its own: one /clock delivery per node, not two.

:func:`use_cdr_time_source` puts one in place of the node's own (``Node`` builds its
TimeSource in ``__init__``; rclpy has no option for another kind).
"""

from rclpy.clock_type import ClockType
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rclpy.time_source import CLOCK_TOPIC, TimeSource
from rosgraph_msgs.msg import Clock

from cndsc_core.timebase import stamp_ns_from_cdr

__all__ = ['CdrTimeSource', 'use_cdr_time_source']

#: rclpy's TimeSource's /clock QoS (rclpy 7.1, time_source.py).
TIME_SOURCE_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)


class CdrTimeSource(TimeSource):
    """rclpy's TimeSource reading /clock raw.

    Parameters
    ----------
    node : rclpy.node.Node
        The node whose ``use_sim_time`` parameter switches ROS time on and off.
    subscribe : bool
        Whether it subscribes to /clock itself (with rclpy's QoS) while ROS time is active;
        False: the node hands it the stamp of every /clock it receives (:meth:`set_ns`).
    """

    def __init__(self, node, subscribe=True):
        self._subscribes = subscribe
        super().__init__(node=node)

    def _subscribe_to_clock_topic(self):
        if self._subscribes and self._clock_sub is None:
            node = self._get_node()
            if node is not None:
                self._clock_sub = node.create_subscription(
                    Clock, CLOCK_TOPIC, self.set_from_cdr, TIME_SOURCE_QOS, raw=True)

    def set_from_cdr(self, data):
        """Set every attached clock to the stamp of /clock's CDR ``data`` (as rclpy's
        ``clock_callback`` does with a message). ValueError if ``data`` is no Clock."""
        self.set_ns(stamp_ns_from_cdr(data))

    def set_ns(self, ns):
        """Set every attached clock to ``ns`` [ns] of ROS time (a /clock its node read)."""
        time = Time(nanoseconds=ns, clock_type=ClockType.ROS_TIME)
        self._last_time_set = time
        for clock in self._associated_clocks:
            clock.set_ros_time_override(time)


def use_cdr_time_source(node, subscribe=True):
    """Replace ``node``'s TimeSource by a :class:`CdrTimeSource` driving its clock; returns
    it. Call it right after ``Node.__init__``, before the node's clock is read."""
    built = node._time_source  # rclpy's, attached in Node.__init__
    node.remove_on_set_parameters_callback(built._on_parameter_event)
    built.detach_node()  # destroys its /clock subscription, if it made one
    source = CdrTimeSource(node, subscribe)
    source.attach_clock(node.get_clock())
    node._time_source = source
    return source
