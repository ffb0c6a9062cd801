"""Conversion between the graph's messages and plain numbers (the only message code).

Times travel as integer nanoseconds: t_k = k · period_ns, so every node derives the same
stamp for step k. The core works in float seconds, t = ns · 1e-9.
"""

import struct

from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from cndsc_core.checks import ParameterError

__all__ = ['NS_PER_S', 'period_ns', 'stamp', 'stamp_ns', 'seconds', 'joint_state', 'clock',
           'state_names', 'truth_names', 'stamp_ns_from_cdr']

NS_PER_S = 1_000_000_000
_STAMP = struct.Struct('<iI')


def period_ns(rate_hz, parameter='rate'):
    """Sample period in integer ns; the rate must divide one second into whole ns."""
    if not rate_hz > 0:
        raise ParameterError(f'{parameter}: must be > 0 Hz (got {rate_hz})')
    period = NS_PER_S / rate_hz
    if abs(period - round(period)) > 1e-6:
        raise ParameterError(
            f'{parameter}: 1 s / {rate_hz} Hz is not a whole number of nanoseconds; '
            'choose a rate that divides 1e9 (e.g. 250, 500, 1000, 2000)')
    return int(round(period))


def stamp(ns):
    """builtin_interfaces/Time of ``ns`` nanoseconds."""
    return Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def stamp_ns(time_msg):
    """Integer nanoseconds of a builtin_interfaces/Time."""
    return time_msg.sec * NS_PER_S + time_msg.nanosec


def seconds(ns):
    """Float seconds of integer nanoseconds (the core's time)."""
    return ns * 1e-9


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


def stamp_ns_from_cdr(data):
    """The first time [ns] of a serialized message that begins with a builtin_interfaces/Time:
    the header.stamp of a message with a std_msgs/Header, or a rosgraph_msgs/Clock.

    Reads the little-endian CDR directly (4-byte encapsulation, then int32 sec, uint32
    nanosec), so a node that needs only the stamp skips deserialization.
    """
    if len(data) < 12 or data[1] != 1:
        raise ValueError('not a little-endian CDR message with a header')
    sec, nanosec = _STAMP.unpack_from(data, 4)
    return sec * NS_PER_S + nanosec
