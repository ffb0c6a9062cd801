"""Vectorised decoding of a topic's CDR payloads with numpy: the bag reader's fast path.

Speed is its only reason. Every message of a recorded topic has the same layout (same
names, same frame_id, same field lengths), so a whole topic decodes as a few strided numpy
views instead of one rosbags deserialization per message: about 13 times faster on a 20 s,
1 kHz run (``make bench`` prints both; docs/performance.md).

Only payloads laid out byte for byte like the topic's first message are decoded here: the
same length and encapsulation, the same length prefixes, strings and terminators. The
layout comes from the first message as rosbags decoded it; stamps and float64 values are
read at the offsets it implies. Every other payload is left to rosbags
(:class:`cndsc_analysis.bag.RunReader`), so the arrays equal rosbags' decoding of every
message. No rclpy import here.
"""

from typing import Any

import numpy as np

from cndsc_core import cdr
from cndsc_core.cdr import FIELDS
from cndsc_core.timebase import NS_PER_S

__all__ = ['FIELDS', 'joint_state_layout', 'clock_stamps', 'joint_states']


def _byteorder(payload: bytes) -> str:
    return '<' if payload[1] == 1 else '>'


def joint_state_layout(message: Any, byteorder: str) -> cdr.Layout:
    """The CDR layout (:class:`cndsc_core.cdr.Layout`) of a JointState with ``message``'s
    frame_id, names and field lengths.

    Parameters
    ----------
    message : object
        A decoded sensor_msgs/JointState (rosbags' message class, or anything with
        ``header.frame_id``, ``name``, ``position``, ``velocity``, ``effort``).
    byteorder : str
        ``'<'`` (little endian) or ``'>'``.

    Returns
    -------
    cndsc_core.cdr.Layout
    """
    return cdr.joint_state_layout(message.header.frame_id, message.name,
                                  [len(getattr(message, field)) for field in FIELDS],
                                  byteorder)


def _like_first(payloads: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the payloads with the first one's length and encapsulation, and their
    bytes as a 2-D uint8 block (one row each)."""
    first = payloads[0]
    lengths = np.fromiter(map(len, payloads), dtype=np.int64, count=len(payloads))
    rows = np.flatnonzero(lengths == len(first))
    block = np.frombuffer(b''.join([payloads[k] for k in rows]), np.uint8)
    block = block.reshape(len(rows), len(first))
    same = (block[:, 0] == first[0]) & (block[:, 1] == first[1])
    return rows[same], block[same]


def _stamps(block: np.ndarray, byteorder: str) -> np.ndarray:
    sec = block[:, 4:8].copy().view(byteorder + 'i4')[:, 0].astype(np.int64)
    nanosec = block[:, 8:12].copy().view(byteorder + 'u4')[:, 0].astype(np.int64)
    return sec * NS_PER_S + nanosec


def clock_stamps(payloads: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    """Stamps of the rosgraph_msgs/Clock payloads laid out like the first one.

    Parameters
    ----------
    payloads : list of bytes
        CDR payloads of one topic; the first one must be valid (rosbags decoded it).

    Returns
    -------
    rows : numpy.ndarray of int
        Indices of the payloads decoded here.
    stamps : numpy.ndarray of int64
        Their ``clock`` in ns.
    """
    rows, block = _like_first(payloads)
    return rows, _stamps(block, _byteorder(payloads[0]))


def joint_states(payloads: list[bytes], first: Any
                 ) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Stamps and values of the JointState payloads laid out like the first one.

    Parameters
    ----------
    payloads : list of bytes
        CDR payloads of one topic.
    first : object
        ``payloads[0]`` as rosbags decoded it.

    Returns
    -------
    rows : numpy.ndarray of int
        Indices of the payloads decoded here (the others need rosbags).
    stamps : numpy.ndarray of int64
        Their ``header.stamp`` in ns.
    values : dict
        Field name → ``(len(rows), count)`` float64 array.
    """
    byteorder = _byteorder(payloads[0])
    layout = joint_state_layout(first, byteorder)
    rows, block = _like_first(payloads)
    if cdr.BODY + layout.end > block.shape[1]:
        rows, block = rows[:0], block[:0]
    keep = np.ones(len(rows), dtype=bool)
    for offset, expected in layout.checks:
        start = cdr.BODY + offset
        keep &= np.all(block[:, start:start + len(expected)]
                       == np.frombuffer(expected, np.uint8), axis=1)
    rows, block = rows[keep], block[keep]
    values = {}
    for name in FIELDS:
        offset, count = layout.fields[name]
        start = cdr.BODY + offset
        values[name] = block[:, start:start + 8 * count].copy().view(byteorder + 'f8')
    return rows, _stamps(block, byteorder), values
