"""The shared bag reader: values, timing, one open, raw records, both decode paths, bad input."""

import os
from pathlib import Path

import bagfactory
import numpy as np
import pytest

from cndsc_analysis import bag as bag_module
from cndsc_analysis import fastdecode
from cndsc_analysis.bag import FAST_LAYOUTS, BagError, RawMessage, RunReader, read_run
from cndsc_core import topics
from cndsc_core.timebase import seconds, stamp_ns_from_cdr

DURATION, RATE = 2.0, 1000
STEPS = int(DURATION * RATE) + 1
ARRAYS = ('stamp_ns', 'recv_ns', 'position', 'velocity', 'effort')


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
    t = seconds(np.arange(STEPS) * 1_000_000)  # exactly the factory's times: bit-exact values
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
    """mcap + mcap_ros2 (neither rosbags nor our numpy code) decode the same numbers."""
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


# ----------------------------------------------------------------------------- one reader


def _count_calls(monkeypatch, owner, name, when=lambda *args: True):
    calls = []
    original = getattr(owner, name)

    def counting(*args, **kwargs):
        if when(*args):
            calls.append(args)
        return original(*args, **kwargs)

    monkeypatch.setattr(owner, name, counting)
    return calls


def test_one_reader_resolves_and_opens_the_bag_once(run_bag, monkeypatch):
    resolved = _count_calls(monkeypatch, bag_module, '_resolve')
    opened = _count_calls(monkeypatch, Path, 'open', lambda path, *_: path.suffix == '.mcap')
    with RunReader(run_bag.parent) as reader:
        run = reader.run()
        records = list(reader.raw([topics.CONTROL.name]))
        streams = reader.streams([topics.CLOCK.name])
    assert (len(resolved), len(opened)) == (1, 1)
    assert reader.path == run_bag and reader.mcap == run_bag / 'bag.mcap'
    assert len(records) == STEPS and list(streams) == [topics.CLOCK.name]
    np.testing.assert_array_equal(streams[topics.CLOCK.name].stamp_ns, run.clock.stamp_ns)
    read_run(run_bag)
    assert (len(resolved), len(opened)) == (2, 2)


def test_types_and_counts_of_the_open_reader(run_bag):
    with RunReader(run_bag) as reader:
        assert reader.types == {tp.name: tp.type for tp in topics.RECORDED_TOPICS}
        assert reader.counts == {tp.name: STEPS for tp in topics.RECORDED_TOPICS}


def test_raw_records_in_bag_time_order(run_bag):
    with RunReader(run_bag) as reader:
        records = list(reader.raw())
        control = list(reader.raw([topics.CONTROL.name, '/not/in/the/bag']))
        assert list(reader.raw(())) == []
    assert len(records) == 6 * STEPS
    assert all(isinstance(r, RawMessage) for r in records)
    recv = [r.recv_ns for r in records]
    assert recv == sorted(recv)
    first = records[:6]
    assert [r.topic for r in first] == [tp.name for tp in topics.RECORDED_TOPICS]
    assert [r.msgtype for r in first] == [tp.type for tp in topics.RECORDED_TOPICS]
    assert {r.topic for r in control} == {topics.CONTROL.name}
    assert [stamp_ns_from_cdr(r.data) for r in control] == [k * 1_000_000 for k in range(STEPS)]
    k = 7
    expected = bagfactory.joint_state(k * 1_000_000, ['u'],
                                      effort=[bagfactory.U_AMPLITUDE * np.cos(2 * k * 1e-3)])
    assert control[k].data == bagfactory.serialize(expected)
    assert control[k].recv_ns == bagfactory.WALL_START_NS + k * 1_000_000 + 4 * 10_000


def test_a_closed_reader_reads_nothing(run_bag):
    reader = RunReader(run_bag)
    with pytest.raises(BagError, match='not open'):
        list(reader.raw())
    with reader:
        assert next(reader.raw()).topic == topics.CLOCK.name
    with pytest.raises(BagError, match='not open'):
        reader.run()


# ----------------------------------------------------------------------------- decode paths


def _streams(bag, fast):
    with RunReader(bag) as reader:
        return reader.streams(fast=fast)


def assert_same_streams(a, b):
    assert list(a) == list(b)
    for topic, stream in a.items():
        other = b[topic]
        assert (stream.names, stream.frame_ids) == (other.names, other.frame_ids), topic
        assert list(stream.message_frame_ids) == list(other.message_frame_ids), topic
        for name in ARRAYS:
            x, y = getattr(stream, name), getattr(other, name)
            assert x.dtype == y.dtype and x.shape == y.shape, (topic, name)
            assert x.tobytes() == y.tobytes(), (topic, name)  # bit for bit, NaN and -0 too


def _joint_state_payloads(bag):
    with RunReader(bag) as reader:
        payloads = {}
        for record in reader.raw():
            payloads.setdefault(record.topic, []).append(record.data)
        first = {topic: reader.deserialize(datas[0], reader.types[topic])
                 for topic, datas in payloads.items()}
    return payloads, first


@pytest.mark.parametrize('kind', ['dsc_pe', 'dsc_classic'])
@pytest.mark.parametrize('little_endian', [True, False])
def test_fast_path_takes_every_regular_message_and_equals_rosbags(tmp_path, kind,
                                                                  little_endian):
    bag = bagfactory.write_bag(tmp_path / 'bag', 0.3, 100, kind=kind,
                               little_endian=little_endian)
    payloads, first = _joint_state_payloads(bag)
    for topic, datas in payloads.items():
        if topic == topics.CLOCK.name:
            rows, _stamps = fastdecode.clock_stamps(datas)
        else:
            rows, _stamps, _values = fastdecode.joint_states(datas, first[topic])
        np.testing.assert_array_equal(rows, np.arange(len(datas)), err_msg=topic)
    fast, slow = _streams(bag, True), _streams(bag, False)
    assert_same_streams(fast, slow)
    assert fast[topics.DIAGNOSTICS.name].frame_ids == (kind,)
    t = seconds(np.arange(31) * 10_000_000)  # the factory's times
    np.testing.assert_array_equal(fast[topics.STATE.name]['x1'], bagfactory.signals(t)['x1'])


def _payload_padding(message, byteorder='<'):
    """Offsets (from the payload start) of the alignment padding of a JointState."""
    layout = fastdecode.joint_state_layout(message, byteorder)
    used = np.zeros(4 + layout.end, dtype=bool)
    used[:12] = True  # encapsulation, stamp
    for offset, expected in layout.checks:
        used[4 + offset:4 + offset + len(expected)] = True
    for offset, count in layout.fields.values():
        used[4 + offset:4 + offset + 8 * count] = True
    return np.flatnonzero(~used)


def test_padding_bytes_are_not_part_of_the_layout(tmp_path):
    """DDS leaves alignment padding undefined; rosbags ignores it and so does the fast path."""
    messages = [bagfactory.joint_state(k, ['x1', 'x2'], [k, -k], frame_id='ab')
                for k in range(10)]
    padding = _payload_padding(messages[0])
    assert len(padding) > 0
    payloads = []
    for message in messages:
        data = np.frombuffer(bagfactory.serialize(message), np.uint8).copy()
        data[padding] = 0xAB
        payloads.append(data.tobytes())
    bag = bagfactory.write_messages(tmp_path / 'bag', {topics.STATE.name: payloads})
    first = _joint_state_payloads(bag)[1][topics.STATE.name]
    rows, _stamps, _values = fastdecode.joint_states(payloads, first)
    assert len(rows) == 10
    fast = _streams(bag, True)
    assert_same_streams(fast, _streams(bag, False))
    np.testing.assert_array_equal(fast[topics.STATE.name]['x2'], -np.arange(10.0))


def test_messages_of_each_layout_are_decoded_fast_and_keep_their_frame_id(tmp_path,
                                                                         monkeypatch):
    """A frame_id that changes (same length, then longer, then back) mid-stream, as the
    commanding controller's token does: fastdecode takes the messages laid out like its model;
    the reader decodes by rosbags only the first message of each layout and equals rosbags'
    decoding of every message, each message's frame_id included."""
    frames = ['aa'] * 4 + ['bb'] * 3 + ['longer_id'] * 3 + ['aa'] * 2
    msgs = [bagfactory.joint_state(k * 10, ['x1', 'x2'], [k, -k], frame_id=frame)
            for k, frame in enumerate(frames)]
    payloads = [bagfactory.serialize(m) for m in msgs]
    bag = bagfactory.write_messages(tmp_path / 'bag', {topics.STATE.name: payloads})
    rows, _stamps, _values = fastdecode.joint_states(payloads, msgs[0])
    np.testing.assert_array_equal(rows, [0, 1, 2, 3, 10, 11])
    decoded = []
    original = RunReader._decode
    monkeypatch.setattr(RunReader, '_decode', lambda self, topic, msgtype, data, k: (
        decoded.append(int(k)), original(self, topic, msgtype, data, k))[1])
    fast = _streams(bag, True)
    assert decoded == [0, 4, 7]  # the first message of each layout
    decoded.clear()
    assert_same_streams(fast, _streams(bag, False))
    assert len(decoded) == len(frames)
    state = fast[topics.STATE.name]
    assert state.frame_ids == ('aa', 'bb', 'longer_id')
    assert list(state.message_frame_ids) == frames
    np.testing.assert_array_equal(state['x1'], np.arange(12.0))
    np.testing.assert_array_equal(state['x2'], -np.arange(12.0))
    np.testing.assert_array_equal(state.stamp_ns, np.arange(12) * 10)


def test_more_layouts_than_the_fast_path_takes_go_to_rosbags(tmp_path):
    frames = [f'c{k % (FAST_LAYOUTS + 4)}' for k in range(3 * (FAST_LAYOUTS + 4))]
    payloads = [bagfactory.serialize(bagfactory.joint_state(k, ['x1'], [k], frame_id=frame))
                for k, frame in enumerate(frames)]
    bag = bagfactory.write_messages(tmp_path / 'bag', {topics.STATE.name: payloads})
    fast = _streams(bag, True)
    assert_same_streams(fast, _streams(bag, False))
    assert list(fast[topics.STATE.name].message_frame_ids) == frames


def test_a_stream_of_one_frame_id_gives_it_for_every_message(run_bag):
    run = read_run(run_bag)
    assert run.diagnostics.frame_index is None
    assert list(run.diagnostics.message_frame_ids) == ['dsc_pe'] * len(run.diagnostics)
    assert set(run.state.message_frame_ids) == {''}


@pytest.mark.parametrize('fast', [True, False])
def test_names_that_change_are_an_error(tmp_path, fast):
    payloads = [bagfactory.serialize(bagfactory.joint_state(k, ['x1'] if k < 3 else ['y1'], [k]))
                for k in range(5)]
    bag = bagfactory.write_messages(tmp_path / 'bag', {topics.STATE.name: payloads})
    with pytest.raises(BagError, match=r'names change at message 3'):
        _streams(bag, fast)


@pytest.mark.parametrize('fast', [True, False])
@pytest.mark.parametrize('from_message', [0, 3])
def test_trailing_bytes_are_rejected_on_both_paths(tmp_path, fast, from_message):
    """rclpy's serialize_message leaves 8 bytes after the message; rosbags rejects such a
    payload, and the fast path, which takes only payloads laid out like a valid first one,
    does too."""
    payloads = [bagfactory.serialize(bagfactory.joint_state(k, ['x1'], [k])) for k in range(6)]
    payloads = [p + bytes(8) if k >= from_message else p for k, p in enumerate(payloads)]
    bag = bagfactory.write_messages(tmp_path / 'bag', {topics.STATE.name: payloads})
    with pytest.raises(BagError, match=rf'message {from_message} is not a valid '
                                       r'sensor_msgs/msg/JointState .*size mismatch'):
        _streams(bag, fast)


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


def test_malformed_message(tmp_path):
    payloads = [bagfactory.serialize(bagfactory.joint_state(k, ['x1'], [k])) for k in range(4)]
    payloads[2] = payloads[2][:20]
    bag = bagfactory.write_messages(tmp_path / 'bag', {topics.STATE.name: payloads})
    with pytest.raises(BagError, match=r'bag.mcap: /plant/state: message 2 is not a valid'):
        _streams(bag, True)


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


# ----------------------------------------------------------------------------- optional topic


@pytest.mark.parametrize('how', ['absent', 'no messages'])
def test_a_run_without_diagnostics_reads(tmp_path, how):
    """/controller/diagnostics is optional (an external controller may publish none): absent
    or empty, it reads as an empty stream; asked for explicitly it is still required."""
    kwargs = ({'omit': [topics.DIAGNOSTICS.name]} if how == 'absent'
              else {'diagnostics': ()})
    bag = bagfactory.write_run(tmp_path / 'pd', duration=0.1, rate=100, **kwargs)
    with RunReader(bag) as reader:
        assert (topics.DIAGNOSTICS.name in reader.types) == (how == 'no messages')
    run = read_run(bag)
    assert topics.DIAGNOSTICS.name not in run.counts and len(run.state) == 11
    diag = run.diagnostics
    assert len(diag) == 0 and diag.names == () and 'e1' not in diag
    assert diag.columns('w_norm') == [] and diag.indices('f_hat') == []
    assert run.controller == ''
    assert topics.DIAGNOSTICS.name not in bag_module.REQUIRED_TOPICS
    _bad_required = pytest.raises(BagError, match='missing required topics: /controller/diag')
    with _bad_required:
        read_run(bag, required=[*bag_module.REQUIRED_TOPICS, topics.DIAGNOSTICS.name])


def test_custom_diagnostics_and_frame_id(tmp_path):
    bag = bagfactory.write_run(tmp_path / 'pd', duration=0.1, rate=100, kind='pd_law',
                               diagnostics=('e1', 'u_p', 'f_hat2', 'f_hat10', 'f_hat02'))
    run = read_run(bag)
    assert run.controller == 'pd_law' and run.diagnostics.names[:2] == ('e1', 'u_p')
    assert run.diagnostics.indices('f_hat') == [2, 10]
    assert run.diagnostics.columns('f_hat') == []
    np.testing.assert_array_equal(run.diagnostics['u_p'], np.zeros(11))
