"""The node graph end to end: real node processes over DDS, started by the orchestrator."""

import functools
import json
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from numpy.testing import assert_array_equal
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from cndsc_analysis.bag import read_run
from cndsc_core import topics
from cndsc_core.builders import build_controller, build_plant
from cndsc_core.reference import Sine
from cndsc_core.simulate import simulate_sampled
from cndsc_core.timebase import period_ns, seconds
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.supervision import DomainLease

ROOT = Path(__file__).resolve().parents[1]
DURATION = 1.0
RATE = 1000.0


@functools.cache
def graph_run(tmp_root, example, controller, tag='', clock_period_steps=None):
    out = Path(tmp_root) / f'ex{example}_{controller}{tag}'
    spec = ExperimentSpec(example=example, controller=controller, duration=DURATION, out=out,
                          rate=RATE, clock_period_steps=clock_period_steps)
    summary = run_experiment(spec, progress=open('/dev/null', 'w'))
    return out, summary


@pytest.fixture(scope='module')
def tmp_root(tmp_path_factory):
    return str(tmp_path_factory.mktemp('graph'))


def participant_segment(name):
    """Whether a /dev/shm name is a participant's data segment (not a port or its lock)."""
    return 'port' not in name and not name.endswith('_el')


def shared_memory_segments():
    """Fast DDS's shared-memory segments in /dev/shm (one per participant, ~0.5 MB)."""
    return {path.name for path in Path('/dev/shm').glob('fastrtps_*')
            if participant_segment(path.name)}


def mapped_segments(domain_id=None):
    """The /dev/shm segments some live process has mapped (its participant's, in use); with
    ``domain_id``, only processes whose environment sets that ROS_DOMAIN_ID."""
    names = set()
    tag = None if domain_id is None else f'ROS_DOMAIN_ID={domain_id}'.encode()
    for process in Path('/proc').glob('[0-9]*'):
        try:
            if tag is not None and tag not in (process / 'environ').read_bytes().split(b'\0'):
                continue
            lines = (process / 'maps').read_text().splitlines()
        except OSError:
            continue
        names.update(line.rsplit('/', 1)[-1].removesuffix(' (deleted)') for line in lines
                     if '/dev/shm/fastrtps_' in line)
    return names


@pytest.mark.graph
def test_a_run_leaves_no_shared_memory_behind(tmp_path):
    """The nodes exit through Fast DDS's exit-time clean-up, which removes their segments
    (an os._exit after the teardown left all four behind, run after run). The run's own
    segments are those its processes (found by their ROS_DOMAIN_ID) map while it goes: other
    runs on the machine (the other test process's, nodes killed by SIGKILL) leave theirs."""
    with DomainLease() as lease:
        domain_id = lease.domain_id
    spec = ExperimentSpec(example=1, controller='dsc_pe', duration=0.5, out=tmp_path / 'run',
                          rate=RATE, domain_id=domain_id)
    seen, done = set(), threading.Event()

    def watch():
        while not done.wait(0.05):  # the poll period; the run's nodes live for seconds
            seen.update(mapped_segments(domain_id))
    watcher = threading.Thread(target=watch)
    watcher.start()
    try:
        run_experiment(spec, progress=open('/dev/null', 'w'))
    finally:
        done.set()
        watcher.join()
    ours = set(filter(participant_segment, seen))
    assert ours, 'no segment of the run was seen mapped'
    assert not ours & shared_memory_segments(), ours & shared_memory_segments()


@pytest.mark.graph
@pytest.mark.parametrize('controller', ['dsc_pe', 'dsc_classic'])
def test_lockstep_graph_equals_in_process_loop(tmp_root, controller):
    out, summary = graph_run(tmp_root, 3, controller)
    run = read_run(out / 'bag')
    plant = build_plant(3)
    loop = simulate_sampled(plant, build_controller(controller, plant), Sine(), DURATION,
                            seconds(period_ns(RATE)))
    assert_array_equal(run.state.stamp_ns, np.arange(summary['steps'] + 1) * 1_000_000)
    x = np.column_stack([run.state[f'x{i}'] for i in (1, 2, 3)])
    # Same core, same arithmetic, same t_k = k·dt: equal to the last bit, not only within
    # 1e-9.
    assert_array_equal(x, loop.x)
    assert_array_equal(run.control['u'], loop.u)
    assert_array_equal(run.reference['yr'], loop.y_r)
    for name in loop.diagnostics:
        assert_array_equal(run.diagnostics[name], loop.diagnostics[name])
    assert np.max(np.abs(loop.u)) > 1.0  # a real trajectory, not zeros


@pytest.mark.graph
def test_thinned_clock_changes_nothing_but_the_clock(tmp_root):
    """/clock every 7 steps (not a divisor of N = 1000): the reference node, which publishes
    on /clock, still gives every step its y_r in time; the run equals the every-step one."""
    every, _ = graph_run(tmp_root, 3, 'dsc_pe')
    thinned, summary = graph_run(tmp_root, 3, 'dsc_pe', tag='_clock7', clock_period_steps=7)
    a, b = read_run(every / 'bag'), read_run(thinned / 'bag')
    for topic in ('state', 'control', 'diagnostics', 'truth', 'reference'):
        assert_array_equal(getattr(a, topic).position, getattr(b, topic).position)
    assert_array_equal(b.clock.stamp_ns, np.arange(0, 1001, 7) * 1_000_000)
    assert summary['topics']['/clock'] == {'published': 143, 'recorded': 143}
    assert summary['clock_period_steps'] == 7


@pytest.mark.graph
def test_two_graph_runs_are_identical(tmp_root):
    first, _ = graph_run(tmp_root, 3, 'dsc_pe')
    second, _ = graph_run(tmp_root, 3, 'dsc_pe', tag='_again')
    a, b = read_run(first / 'bag'), read_run(second / 'bag')
    for topic in ('state', 'control', 'diagnostics', 'truth', 'reference'):
        sa, sb = getattr(a, topic), getattr(b, topic)
        assert_array_equal(sa.stamp_ns, sb.stamp_ns)
        assert_array_equal(sa.position, sb.position)
        assert_array_equal(sa.effort, sb.effort)


@pytest.mark.graph
def test_summary_and_counts(tmp_root):
    out, summary = graph_run(tmp_root, 3, 'dsc_pe')
    on_disk = json.loads((out / 'summary.json').read_text())
    assert on_disk == summary
    steps = round(DURATION * RATE)
    assert summary['steps'] == steps
    for name in (t.name for t in topics.RECORDED_TOPICS):
        assert summary['topics'][name] == {'published': steps + 1, 'recorded': steps + 1}
    for key in ('example', 'controller', 'mode', 'rate_hz', 'duration_s', 'wall_time_s',
                'steps_per_s', 'rms_e1', 'max_abs_e1_after_1s'):
        assert key in summary
    assert summary['mode'] == 'lockstep' and summary['controller'] == 'dsc_pe'
    assert 0 < summary['rms_e1'] < 0.05


@pytest.mark.graph
def test_bag_decodes_with_rosbags_anyreader(tmp_root):
    out, _ = graph_run(tmp_root, 3, 'dsc_pe')
    bag = out / 'bag'
    assert (bag / 'metadata.yaml').is_file()
    assert len(list(bag.glob('*.mcap'))) == 1
    counts = {}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        assert {c.topic for c in reader.connections} == {t.name for t in topics.RECORDED_TOPICS}
        for connection, _, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
            if connection.topic == topics.DIAGNOSTICS.name:
                last_diagnostics = message
    assert set(counts.values()) == {1001}
    assert last_diagnostics.header.frame_id == 'dsc_pe'
    names = list(last_diagnostics.name)
    for prefix in ('e', 'f_hat', 'w_norm', 'nu', 'z', 'z_nn', 'x_hat'):
        assert [f'{prefix}{i}' in names for i in (1, 2, 3)] == [True] * 3


@pytest.mark.graph
def test_bag_decodes_with_mcap_ros2(tmp_root):
    out, _ = graph_run(tmp_root, 3, 'dsc_pe')
    mcap_file = next((out / 'bag').glob('*.mcap'))
    states = []
    with open(mcap_file, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, _, _, message in reader.iter_decoded_messages(topics=['/plant/state']):
            states.append((message.header.stamp.sec, message.header.stamp.nanosec,
                           list(message.position)))
    assert len(states) == 1001
    assert states[0] == (0, 0, [0.0, 0.0, 0.0])
    assert states[-1][:2] == (1, 0)
    run = read_run(out / 'bag')
    assert np.allclose(np.array([s[2] for s in states]), run.state.position, rtol=0, atol=0)


def test_run_experiment_script_help():
    result = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'run_experiment.py'),
                             '--help'], capture_output=True, text=True, timeout=30)
    assert result.returncode == 0
    assert '--controller' in result.stdout and '--mode' in result.stdout
