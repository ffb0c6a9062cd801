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

from cndsc_core import cdr
from cndsc_core.checks import GraphFault
from cndsc_core.timebase import NS_PER_S

__all__ = ['stamp', 'joint_state', 'clock', 'JointStateOut', 'clock_cdr',
           'joint_state_values', 'received_joint_state', 'frame_id_of', 'state_names',
           'truth_names']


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
    message is packed in one ``struct`` call: the frame_id, names and counts are laid out once
    per field lengths (:func:`cndsc_core.cdr.joint_state_layout`), and per publish only the
    stamp and the values go in. That spares building a Python message, converting it to C
    (every name a string to copy) and Fast DDS serializing it again.

    Parameters
    ----------
    names : sequence of str
        ``name``, one label per value.
    frame_id : str
        ``header.frame_id``.
    """

    def __init__(self, names, frame_id=''):
        self.names = self._names = tuple(names)
        self._frame_id = frame_id
        self._formats = {}  # (len(position), len(velocity), len(effort)) -> (Struct, bytes)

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
        packed, (before_position, before_velocity, before_effort) = packer
        sec, nanosec = divmod(ns, NS_PER_S)
        return packed.pack(cdr.ENCAPSULATION_LE, sec, nanosec, before_position, *position,
                           before_velocity, *velocity, before_effort, *effort)

    def _packer(self, counts):
        """One struct for a whole message with arrays of these lengths, and the constant bytes
        before each array's values: strings, counts and zero padding."""
        layout = cdr.joint_state_layout(self._frame_id, self._names, counts)
        body = bytearray(layout.end)
        for offset, expected in layout.checks:
            body[offset:offset + len(expected)] = expected
        formats, constants, start = ['<4siI'], [], cdr.STAMP.size
        for field in cdr.FIELDS:
            offset, count = layout.fields[field]
            constants.append(bytes(body[start:offset]))
            formats += [f'{offset - start}s', f'{count}d']
            start = offset + 8 * count
        return struct.Struct(''.join(formats)), tuple(constants)


def clock_cdr(ns):
    """The CDR of a rosgraph_msgs/Clock at ``ns`` [ns] (for ``Publisher.publish``)."""
    return cdr.ENCAPSULATION_LE + cdr.STAMP.pack(*divmod(ns, NS_PER_S))


def joint_state_values(data):
    """(stamp [ns], position, velocity, effort) of a serialized sensor_msgs/JointState.

    For a subscription with ``raw=True``: reads the little-endian CDR (XCDR1, as Fast DDS
    writes it; :mod:`cndsc_core.cdr`) directly instead of deserializing into a message (a
    third of the cost). The names and frame_id are skipped; the three arrays come back as
    tuples of float.

    Raises
    ------
    ValueError
        Not a little-endian CDR JointState (too short, or another encapsulation).
    """
    try:
        if data[1] != 1:
            raise ValueError('not a little-endian CDR message')
        body = memoryview(data)[cdr.BODY:]
        sec, nanosec = cdr.STAMP.unpack_from(body, 0)
        offset = cdr.STAMP.size
        offset += 4 + cdr.UINT32.unpack_from(body, offset)[0]  # header.frame_id
        offset = cdr.aligned(offset, 4)
        (count,) = cdr.UINT32.unpack_from(body, offset)  # name[]
        offset += 4
        for _ in range(count):
            offset = cdr.aligned(offset, 4)
            offset += 4 + cdr.UINT32.unpack_from(body, offset)[0]
        arrays = []
        for _ in cdr.FIELDS:
            offset = cdr.aligned(offset, 4)
            (count,) = cdr.UINT32.unpack_from(body, offset)
            offset += 4
            if count:
                offset = cdr.aligned(offset, 8)
                arrays.append(struct.unpack_from(f'<{count}d', body, offset))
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


def frame_id_of(data):
    """header.frame_id of a serialized JointState ('' if it cannot be read)."""
    try:
        offset = cdr.BODY + cdr.STAMP.size
        (length,) = cdr.UINT32.unpack_from(data, offset)
        return bytes(data[offset + 4:offset + 3 + length]).decode('utf-8', 'replace')
    except (struct.error, IndexError):
        return ''


def state_names(order):
    """['x1', ..., 'xn']."""
    return [f'x{i}' for i in range(1, order + 1)]


def truth_names(order):
    """['f1', ..., 'fn', 'g1', ..., 'gn']."""
    return [f'f{i}' for i in range(1, order + 1)] + [f'g{i}' for i in range(1, order + 1)]
