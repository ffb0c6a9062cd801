"""Conversion between the graph's messages and plain numbers (the only message code).

Times travel as integer nanoseconds (:mod:`cndsc_core.timebase`); this module turns them
into builtin_interfaces/Time and back.
"""

from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from cndsc_core.timebase import NS_PER_S, period_ns, seconds, stamp_ns_from_cdr

__all__ = ['NS_PER_S', 'period_ns', 'stamp', 'stamp_ns', 'seconds', 'joint_state', 'clock',
           'state_names', 'truth_names', 'stamp_ns_from_cdr']


def stamp(ns):
    """builtin_interfaces/Time of ``ns`` nanoseconds."""
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def stamp_ns(time_msg):
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return time_msg.sec * NS_PER_S + time_msg.nanosec


def joint_state(ns, names, position=(), velocity=(), effort=(), frame_id=''):
    """A JointState stamped ``ns`` with the given labelled values."""
    message = JointState()
    message.header.stamp = stamp(ns)
    message.header.frame_id = frame_id
    message.name = list(names)
    message.position = [float(v) for v in position]
    message.velocity = [float(v) for v in velocity]
    message.effort = [float(v) for v in effort]
    return message


def clock(ns):
    """A rosgraph_msgs/Clock at ``ns``."""
    return Clock(clock=stamp(ns))


def state_names(order):
    """['x1', ..., 'xn']."""
    return [f'x{i}' for i in range(1, order + 1)]


def truth_names(order):
    """['f1', ..., 'fn', 'g1', ..., 'gn']."""
    return [f'f{i}' for i in range(1, order + 1)] + [f'g{i}' for i in range(1, order + 1)]
