"""scripts/bag.py and cndsc_analysis.bagtools: info, merge and cut on synthetic bags (no ROS)."""

import importlib.util
import json
import shutil
from pathlib import Path

import bagfactory
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from cndsc_analysis.bagtools import format_seconds, format_size
from cndsc_core import topics
from cndsc_core.timebase import NS_PER_S, period_ns

ROOT = Path(__file__).resolve().parents[1]
_SPEC = importlib.util.spec_from_file_location('bag_script', ROOT / 'scripts' / 'bag.py')
bag_script = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(bag_script)

DURATION, RATE = 0.2, 1000
STEPS = int(DURATION * RATE) + 1  # messages per topic
NAMES = [tp.name for tp in topics.RECORDED_TOPICS]
SUMMARY = {'controller': 'dsc_pe', 'plant': 'example 1', 'mode': 'lockstep', 'rate_hz': 1000.0,
           'duration_s': DURATION, 'status': 'completed',
           'provenance': {'command': 'scripts/run_experiment.py --example 1',
                          'created': '2026-01-01T00:00:00+00:00',
                          'project': {'git_commit': '0123456789abcdef', 'git_dirty': False}}}


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    """Two runs: ``pe`` with a summary.json (controller dsc_pe), ``classic`` without one
    (its controller name only in the diagnostics frame_id)."""
    root = tmp_path_factory.mktemp('bagtools')
    bagfactory.write_run(root / 'pe', DURATION, RATE, summary=SUMMARY)
    bagfactory.write_run(root / 'classic', DURATION, RATE, kind='dsc_classic')
    return root


def run(argv, capsys):
    """bag.py's main in this process: ``(exit code, stdout, stderr)``."""
    code = bag_script.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def messages(bag):
    """Topic → [(bag time, payload)] as rosbags' Reader reads ``bag``."""
    found = {}
    with Reader(bag) as reader:
        for connection in reader.connections:
            found.setdefault(connection.topic, [])
        for connection, recv_ns, data in reader.messages():
            found[connection.topic].append((recv_ns, bytes(data)))
    return found


def mcap_messages(bag):
    """Topic → [(log time, payload)] and topic → schema name, as the mcap package reads it."""
    found, schemas = {}, {}
    with open(next(Path(bag).glob('*.mcap')), 'rb') as handle:
        for schema, channel, message in make_reader(handle).iter_messages():
            found.setdefault(channel.topic, []).append((message.log_time, message.data))
            schemas[channel.topic] = schema.name
    return found, schemas


def metadata(bag):
    return yaml.safe_load((Path(bag) / 'metadata.yaml').read_text())['rosbag2_bagfile_information']


def entries(bag):
    """Topic → its metadata.yaml entry (message_count, topic_metadata)."""
    return {e['topic_metadata']['name']: e for e in metadata(bag)['topics_with_message_count']}


def check_metadata(bag, expected):
    """metadata.yaml of ``bag`` lists ``expected`` (topic → [(bag time, payload)])."""
    meta = metadata(bag)
    times = [t for found in expected.values() for t, _data in found]
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['relative_file_paths'] == [f'{Path(bag).name}.mcap']
    assert meta['message_count'] == len(times)
    assert meta['starting_time']['nanoseconds_since_epoch'] == min(times)
    assert meta['duration']['nanoseconds'] == max(times) - min(times)
    assert {name: e['message_count'] for name, e in entries(bag).items()} == {
        name: len(found) for name, found in expected.items()}


def test_info_prints_what_ros2_bag_info_prints_and_the_provenance(runs, capsys):
    code, out, err = run(['info', runs / 'pe'], capsys)
    assert code == 0 and not err
    lines = out.splitlines()
    bag = runs / 'pe' / 'bag'
    size = sum(path.stat().st_size for path in bag.iterdir())
    # the last message: step STEPS - 1's diagnostics, 5 · 10 µs after its /clock
    duration_ns = (STEPS - 1) * period_ns(RATE) + 5 * 10_000
    assert lines[1:5] == ['Files:             bag.mcap', f'Bag size:          {format_size(size)}',
                          'Storage id:        mcap', 'ROS Distro:        rosbags']
    assert lines[5] == f'Duration:          {format_seconds(duration_ns)}s'
    assert lines[5] == 'Duration:          0.200050000s'
    start = bagfactory.WALL_START_NS
    assert lines[6].endswith(f'({start // NS_PER_S}.{start % NS_PER_S:09d})')
    assert lines[7].endswith(f'({format_seconds(start + duration_ns)})')
    assert lines[8] == f'Messages:          {STEPS * len(NAMES)}'
    topic_lines = [line.removeprefix('Topic information: ').strip() for line in lines[9:15]]
    assert [line.split(' | ')[0] for line in topic_lines] == [f'Topic: {n}' for n in sorted(NAMES)]
    for line in topic_lines:
        name = line.split(' | ')[0].removeprefix('Topic: ')
        fields = line.split(' | ')
        assert fields[1] == f'Type: {topics.topic_by_name(name).type}'
        assert fields[2] == f'Count: {STEPS}'
        assert fields[-1] == 'Serialization Format: cdr'
    clock_line = next(line for line in topic_lines if line.startswith('Topic: /clock '))
    assert f'Size Contribution: {format_size(STEPS * 12)}' in clock_line  # 4 + int32 + uint32
    assert 'Sim time:          0.000000000s to 0.200000000s (header stamps)' in lines
    assert lines[-1] == ('Provenance:        dsc_pe on example 1, lockstep, 1000 Hz, 0.2 s, '
                         'completed; git 0123456789ab (clean); created 2026-01-01T00:00:00+00:00;'
                         ' command: scripts/run_experiment.py --example 1')


def test_info_of_a_bag_without_summary_says_so(runs, capsys):
    code, out, _err = run(['info', runs / 'classic' / 'bag'], capsys)
    assert code == 0
    assert out.splitlines()[-1] == 'Provenance:        none (no summary.json beside the bag)'


@pytest.mark.parametrize('prefixes', [None, ['run_a', 'ab/run_b']])
def test_merge_puts_each_run_under_its_prefix_bit_for_bit(runs, tmp_path, capsys, prefixes):
    out = tmp_path / 'merged'
    argv = ['merge', runs / 'pe', runs / 'classic' / 'bag', '--out', out]
    for prefix in prefixes or ():
        argv += ['--prefix', prefix]
    code, stdout, err = run(argv, capsys)
    assert code == 0 and not err, err
    assert stdout.strip() == f'wrote {out}: {2 * STEPS * len(NAMES)} messages on 12 topics'
    assert sorted(p.name for p in tmp_path.iterdir()) == ['merged']  # no temporary left
    first, second = ('/dsc_pe', '/dsc_classic') if prefixes is None else ('/run_a', '/ab/run_b')
    sources = {first: messages(runs / 'pe' / 'bag'), second: messages(runs / 'classic' / 'bag')}
    expected = {prefix + name: found for prefix, source in sources.items()
                for name, found in source.items()}
    merged = messages(out)
    assert merged == expected  # topics, counts, bag times, payloads bit for bit
    via_mcap, schemas = mcap_messages(out)
    assert via_mcap == expected
    assert schemas == {name: topics.topic_by_name(name.removeprefix(prefix)).type
                       for prefix in sources for name in expected if name.startswith(prefix)}
    check_metadata(out, expected)
    source_entries = {first: entries(runs / 'pe' / 'bag'),
                      second: entries(runs / 'classic' / 'bag')}
    merged_entries = entries(out)
    for prefix, source in source_entries.items():
        for name, original in source.items():
            entry = merged_entries[prefix + name]['topic_metadata']
            for key in ('type', 'serialization_format', 'offered_qos_profiles',
                        'type_description_hash'):
                assert entry[key] == original['topic_metadata'][key]


def test_cut_keeps_the_messages_stamped_inside_the_span(runs, tmp_path, capsys):
    out = tmp_path / 'cut'
    code, _out, err = run(['cut', runs / 'pe', '--from', 0.05, '--to', '0.1', '--out', out],
                          capsys)
    assert code == 0 and not err, err
    kept = range(50, 101)  # steps whose stamp t_k lies in [0.05, 0.1] s, both ends included
    source = messages(runs / 'pe' / 'bag')
    expected = {name: [found[k] for k in kept] for name, found in source.items()}
    assert messages(out) == expected
    assert mcap_messages(out)[0] == expected
    check_metadata(out, expected)
    code, stdout, _err = run(['info', out], capsys)
    assert 'Sim time:          0.050000000s to 0.100000000s (header stamps)' in stdout


def test_cut_reads_the_stamps_of_big_endian_cdr(tmp_path, capsys):
    bag = bagfactory.write_bag(tmp_path / 'big', 0.02, RATE, little_endian=False,
                               topic_names=[topics.CLOCK.name, topics.STATE.name])
    out = tmp_path / 'cut'
    code, _out, err = run(['cut', bag, '--from', '0.005', '--to', '0.0104', '--out', out],
                          capsys)
    assert code == 0 and not err, err
    expected = {name: found[5:11] for name, found in messages(bag).items()}
    assert messages(out) == expected


def test_cut_keeps_headerless_messages_within_the_kept_bag_times(tmp_path, capsys):
    """/chatter (std_msgs/String) has no header: it is kept between the bag times of the
    first and last stamped message kept."""
    string = bagfactory.TYPESTORE.types['std_msgs/msg/String']
    states = [bagfactory.serialize(bagfactory.joint_state(k * 10_000_000, ['x1'], [k]))
              for k in range(10)]
    chatter = [bagfactory.serialize(string(data=f'hello {k}')) for k in range(10)]
    bag = bagfactory.write_messages(tmp_path / 'mixed', {'/plant/state': states,
                                                         '/chatter': chatter},
                                    types={'/chatter': 'std_msgs/msg/String'})
    out = tmp_path / 'cut'
    code, _out, err = run(['cut', bag, '--from', '0.02', '--to', '0.05', '--out', out], capsys)
    assert code == 0 and not err, err
    source = messages(bag)
    expected = {name: found[2:6] for name, found in source.items()}
    assert messages(out) == expected
    check_metadata(out, expected)


def _bad_cases(root, runs):
    """(argv, the name the error line must contain) of each bad input."""
    (root / 'file.txt').write_text('not a bag')
    (root / 'empty').mkdir()
    (root / 'exists').mkdir()
    twin = root / 'twin'
    shutil.copytree(runs / 'pe', twin)
    foreign = bagfactory.write_foreign_bag(root / 'foreign')
    pe, classic, out = runs / 'pe', runs / 'classic', root / 'out'
    return {
        'info of a missing bag': (['info', root / 'missing'], 'missing'),
        'info of a file': (['info', root / 'file.txt'], 'file.txt'),
        'cut of an empty directory': (['cut', root / 'empty', '--from', 0, '--to', 1,
                                       '--out', out], 'empty'),
        'merge of a missing run': (['merge', pe, root / 'missing', '--out', out], 'missing'),
        'from after to': (['cut', pe, '--from', 0.1, '--to', 0.1, '--out', out], '--from'),
        'from not finite': (['cut', pe, '--from', 'nan', '--to', 0.1, '--out', out], '--from'),
        'a span outside the bag': (['cut', pe, '--from', 5, '--to', 6, '--out', out], '--from'),
        'cut of a bag without stamps': (['cut', foreign, '--from', 0, '--to', 1, '--out', out],
                                        'foreign'),
        'cut to an existing out': (['cut', pe, '--from', 0, '--to', 0.1, '--out',
                                    root / 'exists'], '--out'),
        'merge to an existing out': (['merge', pe, classic, '--out', root / 'exists'], '--out'),
        'out without its parent': (['merge', pe, classic, '--out', root / 'no' / 'out'],
                                   '--out'),
        'two runs of one controller': (['merge', pe, twin, '--out', out], '--prefix'),
        'one prefix twice': (['merge', pe, classic, '--prefix', 'a', '--prefix', '/a/',
                              '--out', out], '--prefix'),
        'prefixes not one per run': (['merge', pe, classic, '--prefix', 'a', '--out', out],
                                     '--prefix'),
        'a bad prefix': (['merge', pe, classic, '--prefix', 'a', '--prefix', '9b',
                          '--out', out], '--prefix'),
        'a run merged into itself': (['merge', pe, pe / 'bag', '--out', out], 'RUN'),
    }


def test_bad_input_gives_one_line_exit_2_and_writes_nothing(runs, tmp_path, capsys):
    cases = _bad_cases(tmp_path, runs)
    before = sorted(tmp_path.rglob('*')), sorted(runs.rglob('*'))
    for case, (argv, named) in cases.items():
        code, out, err = run(argv, capsys)
        assert code == 2, case
        assert not out and len(err.splitlines()) == 1, (case, err)
        assert err.startswith(f'bag.py {argv[0]}: error: ') and named in err, (case, err)
        assert (sorted(tmp_path.rglob('*')), sorted(runs.rglob('*'))) == before, case


def test_summary_that_is_not_json_is_named(runs, tmp_path, capsys):
    shutil.copytree(runs / 'classic', tmp_path / 'run')
    (tmp_path / 'run' / 'summary.json').write_text('{not json')
    code, out, err = run(['info', tmp_path / 'run'], capsys)
    assert code == 2 and not out and 'summary.json' in err and len(err.splitlines()) == 1


def test_summary_json_provenance_fields_may_be_missing(runs, tmp_path, capsys):
    shutil.copytree(runs / 'classic', tmp_path / 'run')
    (tmp_path / 'run' / 'summary.json').write_text(json.dumps({'controller': 'x'}))
    code, out, _err = run(['info', tmp_path / 'run'], capsys)
    assert code == 0 and out.splitlines()[-1] == 'Provenance:        x on ?'
