"""Where a serialized sensor_msgs/JointState keeps its parts: the one layout the nodes' packer
(:class:`cndsc_runtime.conversion.JointStateOut`), their reader
(:func:`~cndsc_runtime.conversion.joint_state_values`) and the bag reader's fast path
(:mod:`cndsc_analysis.fastdecode`) share. No ROS import.

Plain CDR (XCDR1), as Fast DDS and rosbags write it: a 4-byte encapsulation header (byte 1 is
1 for little-endian, 0 for big-endian), then the body. Alignment counts from the body's start,
and so do the offsets here. The body holds header.stamp (int32 sec, uint32 nanosec) at 0, then
header.frame_id, name[], position[], velocity[], effort[]. A string is a uint32 length (the
NUL included) aligned to 4, its bytes and the NUL; a sequence is a uint32 count aligned to 4,
then its float64 values aligned to 8. Padding bytes are undefined (DDS leaves them as they
were; the nodes write zeros).
"""

import struct
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = ['ENCAPSULATION_LE', 'BODY', 'STAMP', 'UINT32', 'FIELDS', 'Layout', 'aligned',
           'joint_state_layout']

#: The encapsulation header of plain little-endian CDR, no options.
ENCAPSULATION_LE = b'\x00\x01\x00\x00'
#: Where the body starts in a payload (after the encapsulation header).
BODY = 4
#: builtin_interfaces/Time, little-endian: int32 sec, uint32 nanosec.
STAMP = struct.Struct('<iI')
#: A little-endian length or count.
UINT32 = struct.Struct('<I')
#: The float64 sequences of a sensor_msgs/JointState, in CDR order.
FIELDS = ('position', 'velocity', 'effort')


def aligned(offset: int, size: int) -> int:
    """``offset`` (from the body's start) moved up to a multiple of ``size``."""
    return -(-offset // size) * size


@dataclass(frozen=True)
class Layout:
    """Where a JointState payload keeps its parts (offsets from the body's start).

    Attributes
    ----------
    checks : tuple of (int, bytes)
        Bytes every payload of this layout holds at these offsets (length prefixes, strings
        with their terminators, counts); alignment padding is not among them.
    fields : dict
        Field name (:data:`FIELDS`) → ``(offset, count)`` of its float64 values.
    end : int
        Offset just past the last value.
    """

    checks: tuple[tuple[int, bytes], ...]
    fields: dict[str, tuple[int, int]]
    end: int


def joint_state_layout(frame_id: str, names: Sequence[str], counts: Sequence[int],
                       byteorder: str = '<') -> Layout:
    """The layout of a JointState with this frame_id, these names and field lengths.

    Parameters
    ----------
    frame_id : str
        ``header.frame_id``.
    names : sequence of str
        ``name``.
    counts : sequence of int, length 3
        How many values position, velocity and effort hold.
    byteorder : str
        ``'<'`` (little-endian) or ``'>'``.

    Returns
    -------
    Layout
    """
    u32 = struct.Struct(byteorder + 'I')
    checks = []
    position = STAMP.size

    def string(text: str) -> None:
        nonlocal position
        position = aligned(position, 4)
        encoded = text.encode() + b'\0'
        checks.append((position, u32.pack(len(encoded)) + encoded))
        position += 4 + len(encoded)

    string(frame_id)
    position = aligned(position, 4)
    checks.append((position, u32.pack(len(names))))
    position += 4
    for name in names:
        string(name)
    fields = {}
    for field, count in zip(FIELDS, counts, strict=True):
        position = aligned(position, 4)
        checks.append((position, u32.pack(count)))
        position += 4
        if count:
            position = aligned(position, 8)
        fields[field] = (position, count)
        position += 8 * count
    return Layout(tuple(checks), fields, position)
