"""The graph's message code (cndsc_runtime.conversion) against rclpy's own serialization.

Reference values come from rclpy: ``serialize_message`` / ``deserialize_message`` with the
Jazzy typesupport (rmw_fastrtps_cpp's CDR), the code the nodes published and read with before
they packed and read the CDR themselves.
"""

import random
import struct

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from cndsc_core import cdr, topics
from cndsc_core.checks import GraphFault
from cndsc_runtime import conversion


def random_joint_states(count, seed=1):
    """(ns, names, frame_id, position, velocity, effort): every alignment of the strings
    (lengths 0-8) and arrays of 0-5 values, some of them non-finite."""
    rng = random.Random(seed)
    for _ in range(count):
        names = ['n' * rng.randint(0, 8) for _ in range(rng.randint(0, 5))]
        arrays = [[rng.choice([rng.uniform(-1e6, 1e6), rng.uniform(-1, 1) * 1e-300])
                   for _ in range(rng.randint(0, 5))] for _ in range(3)]
        if rng.random() < 0.1 and arrays[0]:
            arrays[0][0] = rng.choice([float('inf'), float('-inf')])
        yield (rng.randint(0, 10 ** 13), names, 'f' * rng.randint(0, 9), *arrays)


def test_packed_cdr_deserializes_as_the_message():
    for ns, names, frame_id, position, velocity, effort in random_joint_states(300):
        out = conversion.JointStateOut(names, frame_id)
        out.fill(ns + 1, [1.0] * 7)  # another length before: its layout must not stay
        data = out.fill(ns, np.array(position), tuple(velocity), effort)
        expected = conversion.joint_state(ns, names, position, velocity, effort, frame_id)
        assert deserialize_message(data, JointState) == expected
        # rclpy's own serialization: the same bytes but where CDR pads, which it leaves
        # uninitialised (ours are zero), and sometimes 4-12 bytes more at the end
        reference = serialize_message(expected)
        assert len(data) <= len(reference)
        assert all(ours == theirs or ours == 0 for ours, theirs in zip(data, reference))
        assert conversion.joint_state_values(reference) == conversion.joint_state_values(data)


def test_packed_values_keep_every_bit():
    values = np.array([0.1, -1e-310, 2.0 ** 60 + 1.0, np.nextafter(1.0, 2.0), -0.0])
    data = conversion.JointStateOut(['a', 'b', 'c', 'd', 'e']).fill(5, values)
    back = deserialize_message(data, JointState)
    assert np.array(back.position).tobytes() == values.tobytes()
    flags = conversion.JointStateOut(['dropped', 'arrived', 'source']).fill(5, (True, False, 7))
    assert list(deserialize_message(flags, JointState).position) == [1.0, 0.0, 7.0]


def test_clock_cdr_deserializes_as_the_message():
    for ns in (0, 1, 999_999_999, 1_000_000_000, 123_456_789_012):
        back = deserialize_message(conversion.clock_cdr(ns), Clock)
        assert back == conversion.clock(ns)
        assert back.clock.sec * 10 ** 9 + back.clock.nanosec == ns


def test_values_read_from_the_cdr_equal_rclpys():
    for ns, names, frame_id, *arrays in random_joint_states(500, seed=2):
        data = serialize_message(conversion.joint_state(ns, names, *arrays, frame_id=frame_id))
        got_ns, *got = conversion.joint_state_values(data)
        message = deserialize_message(data, JointState)
        assert got_ns == message.header.stamp.sec * 10 ** 9 + message.header.stamp.nanosec
        for got_values, field in zip(got, (message.position, message.velocity,
                                           message.effort)):
            assert struct.pack(f'<{len(field)}d', *field) == \
                struct.pack(f'<{len(got_values)}d', *got_values)


def test_unreadable_cdr_is_refused():
    data = serialize_message(conversion.joint_state(5, ['x1', 'x2'], [1.0, 2.0]))
    with pytest.raises(ValueError, match='not a serialized JointState'):
        conversion.joint_state_values(data[:-9])
    big_endian = data[:1] + b'\x00' + data[2:]
    with pytest.raises(ValueError, match='little-endian'):
        conversion.joint_state_values(big_endian)
    with pytest.raises(GraphFault, match='^/control: not a serialized JointState'):
        conversion.received_joint_state(data[:20], topics.CONTROL)


def test_the_joint_state_layout_by_hand():
    # frame_id 'ab', names x1 and x2, two positions, counted from the CDR body's start: the
    # stamp at 0-7; frame_id's length 3 and 'ab\0' at 8-14, padding to 16; the name count
    # at 16; 'x1' at 20-26 and 'x2' at 28-34, padding to 36; the position count at 36 and
    # its values at 40-55 (aligned to 8); the velocity and effort counts at 56 and 60.
    layout = cdr.joint_state_layout('ab', ['x1', 'x2'], (2, 0, 0))
    assert layout.checks == ((8, b'\x03\0\0\0ab\0'), (16, b'\x02\0\0\0'),
                             (20, b'\x03\0\0\0x1\0'), (28, b'\x03\0\0\0x2\0'),
                             (36, b'\x02\0\0\0'), (56, b'\0\0\0\0'), (60, b'\0\0\0\0'))
    assert layout.fields == {'position': (40, 2), 'velocity': (60, 0), 'effort': (64, 0)}
    assert layout.end == 64
    big = cdr.joint_state_layout('ab', ['x1', 'x2'], (2, 0, 0), '>')
    assert big.checks[1] == (16, b'\0\0\0\x02') and big.fields == layout.fields
    data = conversion.JointStateOut(['x1', 'x2'], 'ab').fill(5, (1.5, -2.0))
    assert len(data) == cdr.BODY + layout.end
    for offset, expected in layout.checks:
        assert data[cdr.BODY + offset:cdr.BODY + offset + len(expected)] == expected
    assert struct.unpack_from('<2d', data, cdr.BODY + 40) == (1.5, -2.0)
