"""Conversion between the graph's messages and plain numbers (the only message code).

Times travel as integer nanoseconds (:mod:`cndsc_core.timebase`, which also reads them back
out of a message: ``stamp_ns``, ``stamp_ns_from_cdr``); this module builds the messages.
"""

from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from cndsc_core.timebase import NS_PER_S

__all__ = ['stamp', 'joint_state', 'clock', 'state_names', 'truth_names']


def stamp(ns):
    """builtin_interfaces/Time of ``ns`` nanoseconds."""
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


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
