"""Conversion between the graph's messages and plain numbers (the only message code).

Times travel as integer nanoseconds (:mod:`cndsc_core.timebase`, which also reads them back
out of a message: ``stamp_ns``, ``stamp_ns_from_cdr``). This module builds messages, and the
serialized CDR the nodes publish on their per-step topics (:class:`JointStateOut`,
:func:`clock_cdr`: little-endian plain CDR, as Fast DDS writes it; what rclpy deserializes
from it equals the message :func:`joint_state` / :func:`clock` builds, tests/test_conversion.py),
and reads a serialized JointState's values (:func:`joint_state_values`).
"""

import struct

from builtin_interfaces.msg import Time
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from cndsc_core.checks import GraphFault
from cndsc_core.timebase import NS_PER_S

__all__ = ['stamp', 'joint_state', 'clock', 'JointStateOut', 'clock_cdr',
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


class JointStateOut:
    """The serialized JointState of one publisher, whose names and frame_id never change.

    ``Publisher.publish`` takes the CDR bytes as they are (``publish_raw``), so a step's
    message is packed in one ``struct`` call: the frame_id and names are serialized once, at
    construction, and per publish only the stamp and the three arrays go in. That spares
    building a Python message, converting it to C (every name a string to copy) and Fast DDS
    serializing it again.

    Parameters
    ----------
    names : sequence of str
        ``name``, one label per value.
    frame_id : str
        ``header.frame_id``.
    """

    def __init__(self, names, frame_id=''):
        body = bytearray(8)  # header.stamp, packed per message
        _put_string(body, frame_id)
        _pad(body, 4)
        body += _UINT32.pack(len(names))
        for name in names:
            _put_string(body, name)
        self._fixed = bytes(body[8:])
        self._end_of_fixed = len(body)
        self._formats = {}  # (len(position), len(velocity), len(effort)) -> struct.Struct

    def fill(self, ns, position=(), velocity=(), effort=()):
        """The CDR of the message stamped ``ns`` [ns] with these values (numbers, or 1-D
        ndarrays)."""
        if hasattr(position, 'tolist'):  # an ndarray: unpacked as floats, not numpy scalars
            position = position.tolist()
        if hasattr(velocity, 'tolist'):
            velocity = velocity.tolist()
        if hasattr(effort, 'tolist'):
            effort = effort.tolist()
        counts = (len(position), len(velocity), len(effort))
        packer = self._formats.get(counts)
        if packer is None:
            packer = self._formats[counts] = self._packer(counts)
        sec, nanosec = divmod(ns, NS_PER_S)
        return packer.pack(_CDR_LE, sec, nanosec, self._fixed, counts[0], *position,
                           counts[1], *velocity, counts[2], *effort)

    def _packer(self, counts):
        """One struct for a whole message with arrays of these lengths (zero padding where
        CDR aligns a count to 4 and the first double to 8, from the start of the body)."""
        layout = ['<4s', 'i', 'I', f'{len(self._fixed)}s']
        offset = self._end_of_fixed
        for count in counts:
            layout += [f'{-offset % 4}x', 'I']
            offset += -offset % 4 + 4
            if count:
                layout += [f'{-offset % 8}x', f'{count}d']
                offset += -offset % 8 + 8 * count
        return struct.Struct(''.join(layout))


def clock_cdr(ns):
    """The CDR of a rosgraph_msgs/Clock at ``ns`` [ns] (for ``Publisher.publish``)."""
    return _CDR_LE + _STAMP.pack(*divmod(ns, NS_PER_S))


def _put_string(body, text):
    """Append a CDR string (aligned uint32 length with the NUL, the bytes, the NUL)."""
    _pad(body, 4)
    data = text.encode() + b'\0'
    body += _UINT32.pack(len(data)) + data


def _pad(body, size):
    """Zero bytes up to the next multiple of ``size`` (``body`` is the CDR body)."""
    body += bytes(-len(body) % size)


_UINT32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')
#: The encapsulation header: plain CDR, little-endian, no options.
_CDR_LE = b'\x00\x01\x00\x00'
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
