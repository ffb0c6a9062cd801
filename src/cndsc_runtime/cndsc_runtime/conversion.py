"""Conversion between the graph's messages and plain numbers (the only message code).

Times travel as integer nanoseconds (:mod:`cndsc_core.timebase`, which also reads them back
out of a message: ``stamp_ns``, ``stamp_ns_from_cdr``); this module builds the messages and
reads a serialized JointState's values.

The nodes publish through :class:`JointStateOut` and :class:`ClockOut`: one message per
publisher, refilled for every publish. ``Publisher.publish`` serializes the message before it
returns, so refilling it for the next step cannot change what went out; this spares building
a message, a header and a stamp per publish, and the values go in as ``array('d')``, which the
message's setters take without checking element by element. The CDR is the same, byte for
byte, as that of :func:`joint_state` (tests/test_conversion.py).
"""

import struct
from array import array

from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from cndsc_core.checks import GraphFault
from cndsc_core.timebase import NS_PER_S

__all__ = ['stamp', 'joint_state', 'clock', 'JointStateOut', 'ClockOut',
           'joint_state_values', 'received_joint_state', 'state_names', 'truth_names']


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


def _doubles(values):
    """``values`` (a sequence of numbers or a 1-D ndarray) as ``array('d')``."""
    return array('d', values.tolist() if hasattr(values, 'tolist') else values)


class JointStateOut:
    """The JointState of one publisher, with fixed names and frame_id, refilled per publish.

    Parameters
    ----------
    names : sequence of str
        ``name``, one label per value.
    frame_id : str
        ``header.frame_id``.
    """

    def __init__(self, names, frame_id=''):
        self.message = joint_state(0, names, frame_id=frame_id)
        self._stamp = self.message.header.stamp

    def fill(self, ns, position=(), velocity=(), effort=()):
        """The message stamped ``ns`` [ns] with these values (valid until the next fill)."""
        self._stamp.sec, self._stamp.nanosec = divmod(ns, NS_PER_S)
        message = self.message
        if len(position) or len(message.position):  # an array empty before and now stays
            message.position = _doubles(position)
        if len(velocity) or len(message.velocity):
            message.velocity = _doubles(velocity)
        if len(effort) or len(message.effort):
            message.effort = _doubles(effort)
        return message


class ClockOut:
    """The rosgraph_msgs/Clock of one publisher, refilled per publish."""

    def __init__(self):
        self.message = clock(0)
        self._stamp = self.message.clock

    def fill(self, ns):
        """The message at ``ns`` [ns] (valid until the next fill)."""
        self._stamp.sec, self._stamp.nanosec = divmod(ns, NS_PER_S)
        return self.message


_UINT32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')
#: Where the CDR body starts: after the 4-byte encapsulation header; alignment counts from it.
_BODY = 4


def joint_state_values(data):
    """(stamp [ns], position, velocity, effort) of a serialized sensor_msgs/JointState.

    For a subscription with ``raw=True``: reads the little-endian CDR (XCDR1, as Fast DDS
    writes it) directly instead of deserializing into a message (a third of the cost). The
    names and frame_id are skipped; the three arrays come back as tuples of float.

    Raises
    ------
    ValueError
        Not a little-endian CDR JointState (too short, or another encapsulation).
    """
    try:
        if data[1] != 1:
            raise ValueError('not a little-endian CDR message')
        sec, nanosec = _STAMP.unpack_from(data, _BODY)
        offset = _BODY + 8
        offset += 4 + _UINT32.unpack_from(data, offset)[0]  # header.frame_id
        offset = _aligned(offset, 4)
        (count,) = _UINT32.unpack_from(data, offset)  # name[]
        offset += 4
        for _ in range(count):
            offset = _aligned(offset, 4)
            offset += 4 + _UINT32.unpack_from(data, offset)[0]
        arrays = []
        for _ in range(3):  # position[], velocity[], effort[]
            offset = _aligned(offset, 4)
            (count,) = _UINT32.unpack_from(data, offset)
            offset += 4
            if count:
                offset = _aligned(offset, 8)
                arrays.append(struct.unpack_from(f'<{count}d', data, offset))
                offset += 8 * count
            else:
                arrays.append(())
    except (struct.error, IndexError):
        raise ValueError(f'not a serialized JointState ({len(data)} bytes)') from None
    return (sec * NS_PER_S + nanosec, *arrays)


def received_joint_state(data, topic):
    """:func:`joint_state_values` of a message received on ``topic``
    (:class:`cndsc_core.topics.Topic`); one it cannot read stops the run (GraphFault)."""
    try:
        return joint_state_values(data)
    except ValueError as error:
        raise GraphFault(f'{topic.name}: {error}') from None


def _aligned(offset, size):
    """``offset`` moved up to a multiple of ``size`` from the start of the CDR body."""
    return _BODY + -(-(offset - _BODY) // size) * size


def state_names(order):
    """['x1', ..., 'xn']."""
    return [f'x{i}' for i in range(1, order + 1)]


def truth_names(order):
    """['f1', ..., 'fn', 'g1', ..., 'gn']."""
    return [f'f{i}' for i in range(1, order + 1)] + [f'g{i}' for i in range(1, order + 1)]
