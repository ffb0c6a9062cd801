"""The shared bag reader: values, timing, the fast and the slow decode path, bad input."""

import os
from pathlib import Path

import bagfactory
import numpy as np
import pytest
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from cndsc_analysis.bag import BagError, read_run, read_streams
from cndsc_core import topics
from cndsc_runtime.conversion import joint_state

DURATION, RATE = 2.0, 1000
STEPS = int(DURATION * RATE) + 1


@pytest.fixture(scope='module')
def run_bag(tmp_path_factory):
    return bagfactory.write_run(tmp_path_factory.mktemp('run'), DURATION, RATE)


@pytest.fixture(scope='module')
def run(run_bag):
    return read_run(run_bag)


def test_counts_stamps_and_receive_times(run):
    assert run.counts == {tp.name: STEPS for tp in topics.RECORDED_TOPICS}
    k = np.arange(STEPS)
    for j, tp in enumerate(topics.RECORDED_TOPICS):
        stream = run.streams[tp.name]
        np.testing.assert_array_equal(stream.stamp_ns, k * 1_000_000)
        np.testing.assert_array_equal(stream.recv_ns,
                                      bagfactory.WALL_START_NS + k * 1_000_000 + j * 10_000)
    np.testing.assert_allclose(run.state.t[[0, 1, -1]], [0.0, 0.001, DURATION], rtol=0,
                               atol=1e-15)
    assert run.clock.names == ()


def test_values_by_name(run):
    t = np.arange(STEPS) * 1_000_000 * 1e-9  # exactly the factory's times: bit-exact values
    sig = bagfactory.signals(t)
    assert run.order == 3
    assert run.controller == 'dsc_pe'
    assert run.diagnostics.frame_ids == ('dsc_pe',)
    assert run.state.names == ('x1', 'x2', 'x3')
    for name in ('x1', 'x2', 'x3'):
        np.testing.assert_array_equal(run.state[name], sig[name])
    for name in ('f1', 'f2', 'f3', 'g1', 'g2', 'g3'):
        np.testing.assert_array_equal(run.truth[name], sig[name])
    np.testing.assert_array_equal(run.reference['yr'], sig['yr'])
    np.testing.assert_array_equal(run.reference_rate, sig['yr_dot'])
    np.testing.assert_array_equal(run.control['u'], sig['u'])
    assert run.control.position.shape == (STEPS, 0)
    np.testing.assert_array_equal(run.diagnostics['e1'], sig['e1'])
    np.testing.assert_array_equal(run.diagnostics['f_hat2'], sig['f_hat2'])
    np.testing.assert_allclose(run.diagnostics['e1'], 0.01 * np.sin(t), rtol=0, atol=1e-17)
    assert run.diagnostics.columns('w_norm') == ['w_norm1', 'w_norm2', 'w_norm3']
    with pytest.raises(BagError, match=r"has no value named 'x9'"):
        run.state['x9']
    with pytest.raises(BagError, match='no velocity'):
        run.state.value('x1', 'velocity')


def test_matches_an_independent_decoder(run, run_bag):
    """mcap + mcap_ros2 (not rosbags, not our CDR code) decode the same numbers."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    seen = {}
    with open(next(Path(run_bag).glob('*.mcap')), 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages(
                topics=[topics.DIAGNOSTICS.name, topics.REFERENCE.name]):
            seen.setdefault(channel.topic, []).append((message.log_time, decoded))
    diag = seen[topics.DIAGNOSTICS.name]
    assert len(diag) == STEPS
    for k in (0, 1, 777, STEPS - 1):
        log_time, msg = diag[k]
        assert run.diagnostics.recv_ns[k] == log_time
        assert tuple(msg.name) == run.diagnostics.names
        np.testing.assert_array_equal(run.diagnostics.position[k], msg.position)
        ref = seen[topics.REFERENCE.name][k][1]
        assert run.reference_rate[k] == ref.velocity[0]


def _write(bag, messages_by_topic):
    store = get_typestore(Stores.ROS2_JAZZY)
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {name: writer.add_connection(name, topics.topic_by_name(name).type,
                                             typestore=store) for name in messages_by_topic}
        for name, messages in messages_by_topic.items():
            for k, msg in enumerate(messages):
                writer.write(conns[name], bagfactory.WALL_START_NS + k * 1000,
                             serialize_message(msg))


def test_slow_path_for_messages_with_another_layout(tmp_path):
    """A frame_id that changes length mid-stream goes through the per-message parser."""
    msgs = [joint_state(k * 10, ['x1', 'x2'], [k, -k], frame_id='a' if k < 5 else 'longer_id')
            for k in range(10)]
    _write(tmp_path / 'bag', {topics.STATE.name: msgs})
    _, streams, _types = read_streams(tmp_path / 'bag')
    state = streams[topics.STATE.name]
    assert state.frame_ids == ('a', 'longer_id')
    np.testing.assert_array_equal(state['x1'], np.arange(10.0))
    np.testing.assert_array_equal(state['x2'], -np.arange(10.0))
    np.testing.assert_array_equal(state.stamp_ns, np.arange(10) * 10)


def test_names_that_change_are_an_error(tmp_path):
    msgs = [joint_state(k, ['x1'] if k < 3 else ['y1'], [k]) for k in range(5)]
    _write(tmp_path / 'bag', {topics.STATE.name: msgs})
    with pytest.raises(BagError, match=r'names change at message 3'):
        read_streams(tmp_path / 'bag')


def test_rosbags_serialized_messages_decode_too(tmp_path):
    """Payloads without rclpy's trailing bytes (rosbags' serializer) read the same way."""
    run = read_run(bagfactory.write_rosbags_run(tmp_path / 'run', duration=0.05, rate=1000))
    t = np.arange(51) / 1000
    np.testing.assert_allclose(run.reference['yr'], np.sin(t), atol=1e-15)
    np.testing.assert_allclose(run.diagnostics['e1'], 0.01 * np.sin(t), atol=1e-15)


# ----------------------------------------------------------------------------- bad input


def _copy_bag(src, dst):
    dst.mkdir(parents=True)
    for item in Path(src).iterdir():
        (dst / item.name).write_bytes(item.read_bytes())
    return dst


@pytest.fixture
def small_bag(tmp_path):
    return bagfactory.write_run(tmp_path / 'small', duration=0.2, rate=100)


def _bad(path, *fragments):
    with pytest.raises(BagError) as info:
        read_run(path)
    text = str(info.value)
    for fragment in fragments:
        assert str(fragment) in text, text
    return text


def test_missing_directory(tmp_path):
    _bad(tmp_path / 'nope', tmp_path / 'nope', 'no such')


def test_empty_directory(tmp_path):
    (tmp_path / 'empty').mkdir()
    _bad(tmp_path / 'empty', tmp_path / 'empty', 'empty')


def test_no_metadata(small_bag, tmp_path):
    bag = _copy_bag(small_bag, tmp_path / 'nometa')
    (bag / 'metadata.yaml').unlink()
    _bad(bag, bag / 'metadata.yaml', 'missing')


def test_truncated_mcap(small_bag, tmp_path):
    bag = _copy_bag(small_bag, tmp_path / 'trunc')
    mcap = next(bag.glob('*.mcap'))
    os.truncate(mcap, mcap.stat().st_size * 2 // 3)
    _bad(bag, mcap)


def test_corrupt_mcap(small_bag, tmp_path):
    bag = _copy_bag(small_bag, tmp_path / 'corrupt')
    mcap = next(bag.glob('*.mcap'))
    mcap.write_bytes(os.urandom(mcap.stat().st_size))
    _bad(bag, mcap, 'cannot read')


def test_foreign_bag(tmp_path):
    bag = bagfactory.write_foreign_bag(tmp_path / 'foreign')
    _bad(bag, 'not a cndsc run bag', '/chatter', '/plant/state')


def test_missing_required_topic(tmp_path):
    bag = bagfactory.write_run(tmp_path / 'partial', duration=0.1, rate=100,
                               omit=[topics.TRUTH.name])
    _bad(bag, next(bag.glob('*.mcap')), 'missing required topics', topics.TRUTH.name)


def test_run_dir_resolves_to_its_bag(small_bag):
    run = read_run(small_bag.parent)
    assert run.path == small_bag
    assert len(run.state) == 21
