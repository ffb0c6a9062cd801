"""Faults, isolation and completeness of the node graph, with real
processes: run_experiment.py as a subprocess, its nodes as its children.

- divergence: NaN/inf caught at the step it appears; the bag holds every step before;
- a node killed with SIGKILL mid-run: the rest stopped within 2 s, non-zero exit naming
  the node, the bag readable up to the kill (recovered when the recorder itself died);
- SIGINT / SIGTERM to the orchestrator: children stopped, bag closed, exit 130 / 143;
- two experiments at once do not hear each other; an existing --out is refused;
- a 60 s lockstep run at 1 kHz records every published message.
"""

import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from numpy.testing import assert_array_equal

from cndsc_analysis.bag import BagError, RunReader, read_run
from cndsc_analysis.recovery import RecoveryError, recover_bag, scan_mcap
from cndsc_core import topics
from cndsc_core.timebase import NS_PER_S
from cndsc_tools import supervision

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'run_experiment.py'
PERIOD_NS = 1_000_000
NAMES = {'plant': 'cndsc_plant.plant_node', 'reference': 'cndsc_reference.reference_node',
         'dsc_pe': 'cndsc_controller.controller_node', 'recorder': 'cndsc_runtime.recorder_node'}
NOISE = re.compile(r'Traceback|^\s+File "')
STREAMS = ('clock', 'state', 'truth', 'reference', 'control', 'diagnostics')


# --------------------------------------------------------------------------- processes


class Experiment:
    """run_experiment.py in a subprocess (its own pid; its nodes are its children)."""

    def __init__(self, out, env, *arguments, duration=30.0, example=1,
                 controller='dsc_pe'):
        self.out = Path(out)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self.stdout_path = self.out.parent / f'{self.out.name}.stdout'
        self.stderr_path = self.out.parent / f'{self.out.name}.stderr'
        command = [sys.executable, str(SCRIPT), '--example', str(example), '--controller',
                   controller, '--duration', str(duration), '--out', str(self.out),
                   *arguments]
        self.started = time.monotonic()
        with open(self.stdout_path, 'w') as stdout, open(self.stderr_path, 'w') as stderr:
            self.process = subprocess.Popen(command, env=env, stdin=subprocess.DEVNULL,
                                            stdout=stdout, stderr=stderr)
        self.children = {}

    @property
    def pid(self):
        return self.process.pid

    def stderr(self):
        return self.stderr_path.read_text()

    def wait(self, timeout):
        """Exit code; on timeout the orchestrator (our own child) is killed by pid."""
        try:
            return self.process.wait(timeout)
        except subprocess.TimeoutExpired:
            self.kill_everything()
            raise

    def find_children(self, count=4, timeout=120.0):
        """Node name -> pid of the orchestrator's child processes."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = {}
            for pid in child_pids(self.pid):
                args = cmdline(pid)
                for name, module in NAMES.items():
                    if module in args:
                        found[name] = pid
            if len(found) >= count:
                self.children = found
                return found
            assert self.process.poll() is None, f'orchestrator exited: {self.stderr()}'
            time.sleep(0.05)
        raise AssertionError(f'only {found} of the nodes started: {self.stderr()}')

    def wait_for_bag(self, size, timeout=120.0, ended=False):
        """Block until the recorder has ``size`` bytes of the bag on disk (MCAP chunks are
        written 1 MiB at a time; the logs under out/logs are not flushed while running).
        With ``ended``, a run that ended before returns None instead of failing."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if ended and self.process.poll() is not None:
                return None
            assert self.process.poll() is None, f'the run ended early: {self.stderr()}'
            files = list((self.out / 'bag').glob('*.mcap'))
            if files and files[0].stat().st_size >= size:
                return files[0].stat().st_size
            time.sleep(0.05)
        raise AssertionError(f'no {size} bytes of bag in {timeout} s: {self.stderr()}')

    def kill_everything(self):
        """Test clean-up: SIGKILL the orchestrator and the nodes this test started, by pid."""
        for pid in list(self.children.values()) + [self.pid]:
            if alive(pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        self.process.wait(5)


def child_pids(pid):
    pids = []
    for task in Path(f'/proc/{pid}/task').glob('*'):
        try:
            pids += [int(p) for p in (task / 'children').read_text().split()]
        except OSError:
            continue
    return pids


def cmdline(pid):
    try:
        return Path(f'/proc/{pid}/cmdline').read_bytes().replace(b'\0', b' ').decode()
    except OSError:
        return ''


def alive(pid):
    """The process exists and is not a zombie."""
    try:
        fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    except OSError:
        return False
    return fields[0] != 'Z'


def wait_gone(pids, timeout):
    """Seconds until every pid is gone (or None if some outlive ``timeout``)."""
    return slowest(gone_times(dict(enumerate(pids)), timeout))


def slowest(times):
    """The last time of ``gone_times`` (None if some process outlived its timeout)."""
    return None if None in times.values() else max(times.values(), default=0.0)


def gone_times(pids, timeout):
    """Name -> seconds until that process was gone (None if it outlived ``timeout``)."""
    start = time.monotonic()
    times = dict.fromkeys(pids)
    while time.monotonic() - start < timeout and None in times.values():
        for name, pid in pids.items():
            if times[name] is None and not alive(pid):
                times[name] = round(time.monotonic() - start, 3)
        time.sleep(0.01)
    return times


@pytest.fixture
def experiments():
    """Experiments a test starts; any still running at its end are killed (by pid)."""
    started = []
    yield started
    for experiment in started:
        if experiment.process.poll() is None:
            experiment.kill_everything()


def start(experiments, out, env, *arguments, **options):
    experiment = Experiment(out, env, *arguments, **options)
    experiments.append(experiment)
    return experiment


# --------------------------------------------------------------------------- bags


def published_counts(out):
    """Topic -> count each node reported on its way out (CNDSC counts lines in logs/)."""
    published = {}
    for log in (Path(out) / 'logs').glob('*.log'):
        for line in log.read_text().splitlines():
            if line.startswith('CNDSC ') and '"counts"' in line:
                published.update(json.loads(line[6:]).get('published', {}))
    return published


def assert_contiguous(run):
    """Every stream runs k = 0, 1, 2, ... without a gap, and holds finite values only."""
    for name in STREAMS:
        stream = getattr(run, name)
        assert_array_equal(stream.stamp_ns, np.arange(len(stream)) * PERIOD_NS,
                           err_msg=f'{stream.topic} has a gap or a duplicate')
        for values in (stream.position, stream.velocity, stream.effort):
            assert np.all(np.isfinite(values)), f'{stream.topic} holds non-finite values'


def assert_consistent_step_counts(run, dead=()):
    """Counts of one lockstep prefix of K steps, as any stop may leave it: plant topics K;
    control and diagnostics K or K-1 (the last state may be unanswered; K+1 too with the plant
    killed, whose last state may reach the controller and not the recorder); reference K-1 to
    K+2 (on the /clock of step c it publishes through c + 2, and state K-1 needs reference
    K-2; the graph's nodes are stopped together, so the reference may go before it hears the
    last /clock); never a control without its reference. The nodes in ``dead`` were killed
    and may have stopped anywhere: only the relations between the others are checked."""
    counts = run.counts
    k, clocks = counts['/plant/state'], counts['/clock']
    heard = clocks  # the /clock messages the reference may have heard beyond the bag's
    answered = (k, k - 1)  # the controls the recorded states allow
    if 'plant' in dead:  # it publishes state, /clock, truth: a kill may fall in between
        assert k - 1 <= clocks <= k and clocks - 1 <= counts['/plant/truth'] <= clocks, counts
        # and within one publish: its last /clock may have reached the reference, its last
        # state the controller, but not the recorder (Fast DDS writes to one reader after
        # the other)
        heard = clocks + 1
        answered = (k + 1, k, k - 1)
    else:
        assert clocks == counts['/plant/truth'] == k, counts
    if 'reference' not in dead:
        assert clocks - 1 <= counts['/reference'] <= heard + 2, counts
        assert counts['/control'] <= counts['/reference'], counts
    if 'dsc_pe' not in dead:
        assert counts['/control'] == counts['/controller/diagnostics'], counts
        assert counts['/control'] in answered, counts


def has_summary(path):
    try:
        with open(path, 'rb') as stream:
            return make_reader(stream).get_summary() is not None
    except Exception:
        return False


# --------------------------------------------------------------------------- 2. divergence


def params_file(path, data):
    path.write_text(yaml.safe_dump(data))
    return path


DIVERGENCE_CASES = {
    # f_1 = x1^5 from x1(0) = 3 escapes in finite time (about 3 ms).
    'user_plant': {'plant': {'ros__parameters': {
        'example': 0, 'f': ['x1**5', '0', '0'], 'g': ['1', '1', '1'],
        'x0': [3.0, 0.0, 0.0]}}},
    # Gains of 1e9: u overshoots so far that the loop blows up within a few steps.
    'huge_gains': {'dsc_pe': {'ros__parameters': {'k': [1.0e9, 1.0e9, 1.0e9]}}},
}


@pytest.mark.graph
@pytest.mark.parametrize('label', sorted(DIVERGENCE_CASES))
def test_divergence_stops_at_the_step_and_keeps_the_bag(label, ros_env, tmp_path,
                                                        experiments):
    params = params_file(tmp_path / f'{label}.yaml', DIVERGENCE_CASES[label])
    run_dir = tmp_path / 'run'
    experiment = start(experiments, run_dir, ros_env, '--params', str(params), duration=2.0)
    code = experiment.wait(40)
    stderr = experiment.stderr()
    assert code == 1, stderr
    lines = [line for line in stderr.splitlines()
             if re.search(r'diverged|not finite|non-finite', line)]
    assert lines, f'no line says what diverged:\n{stderr}'
    line = lines[-1]
    match = re.search(r'step (\d+)', line)
    if match:
        step = int(match.group(1))
    else:
        match = re.search(r't = ([0-9.]+) s', line)
        assert match, f'the message gives neither the step nor the time: {line!r}'
        step = round(float(match.group(1)) * NS_PER_S / PERIOD_NS)
    assert re.search(r'\b(x\d?|u|e\d|f_hat\d|w_norm\d|z\d|nu\d|x_hat\d)\b', line), \
        f'the message does not name the signal: {line!r}'
    assert 1 <= step < 2000, line
    bag = run_dir / 'bag'
    assert (bag / 'metadata.yaml').is_file(), 'the bag of a diverged run was not closed'
    run = read_run(bag)
    assert_contiguous(run)
    # Every step before the faulty one is in the bag: its state, reference and control.
    assert len(run.control) == step, (step, run.counts)
    assert len(run.state) in (step, step + 1), (step, run.counts)
    assert len(run.reference) >= step
    published = published_counts(run_dir)
    for topic, count in published.items():
        assert run.counts[topic] == count, (topic, count, run.counts)
    # Last, the form: one clean message, no Python traceback of the node's callback.
    noise = [line for line in stderr.splitlines() if NOISE.search(line)]
    assert not noise, f'traceback in the error message: {noise[0]!r}\n{stderr}'


# --------------------------------------------------------------------------- 3. kill -9


KILL_AT_BYTES = 2 << 20  # two MCAP chunks (1 MiB, ~1200 steps each) on disk before the kill
KILL_AT_STEP = 2000  # at least this many steps are then in the bag
#: Wall time [s] a failed run's orchestrator may take to read its ~2 MiB bag back (cold:
#: ~1 s on a loaded 2-core machine) for summary.json's metrics.
SUMMARY_READ_S = 1.5
#: At most this long [s] the test waits for the other nodes to be gone after a kill.
KILL_GONE_WITHIN_S = 20.0


@pytest.fixture(scope='module')
def killed_runs(tmp_path_factory):
    """One 30 s run per node, that node SIGKILLed mid-run; results by node name."""
    return {}


def kill_run(node, env, root):
    out = root / f'kill_{node}'
    experiment = Experiment(out, env, duration=30.0)
    try:
        pids = experiment.find_children()
        step = experiment.wait_for_bag(KILL_AT_BYTES)
        others = {name: pid for name, pid in pids.items() if name != node}
        killed_at = time.monotonic()
        os.kill(pids[node], signal.SIGKILL)
        gone = gone_times(others, KILL_GONE_WITHIN_S)
        others_gone = slowest(gone)
        code = experiment.wait(15)
        exited = time.monotonic() - killed_at
        stray = [pid for pid in pids.values() if alive(pid)]
    finally:
        if experiment.process.poll() is None:
            experiment.kill_everything()
    # Keep the bag as the orchestrator left it, before any test touches it.
    snapshot = root / f'kill_{node}_as_left'
    if (out / 'bag').exists():
        shutil.copytree(out / 'bag', snapshot / 'bag')
    for damaged in out.glob('*.mcap'):
        shutil.copy2(damaged, snapshot / damaged.name)
    return {'out': out, 'snapshot': snapshot, 'code': code, 'stderr': experiment.stderr(),
            'bytes': step, 'others_gone_s': others_gone, 'gone_s': gone, 'exit_s': exited,
            'stray': stray}


@pytest.mark.graph
@pytest.mark.parametrize('node', ['plant', 'reference', 'dsc_pe', 'recorder'])
def test_killed_node_stops_the_run(node, killed_runs, ros_env, tmp_path_factory):
    result = killed_runs.setdefault(node, kill_run(node, ros_env,
                                                   tmp_path_factory.mktemp('kill')))
    print(f'kill -9 {node} at {result["bytes"]} bytes of bag: others gone after '
          f'{result["gone_s"]} s, orchestrator exit after {result["exit_s"]:.2f} s')
    assert result['code'] == 1, result['stderr']
    assert result['others_gone_s'] is not None, \
        f'others not gone {KILL_GONE_WITHIN_S} s after the kill\n{result["stderr"]}'
    recovered = killed_recorder(node, result)
    assert not result['stray'], f'processes left running: {result["stray"]}'
    assert node in result['stderr'] and re.search(r'SIGKILL|killed|-9', result['stderr']), \
        result['stderr']
    # The bag is readable (for the recorder: recovered by the orchestrator) up to the kill.
    run = read_run(result['out'] / 'bag')
    assert_contiguous(run)
    assert len(run.state) >= KILL_AT_STEP
    if recovered:
        assert 'bag recovered:' in result['stderr'], result['stderr']
    else:
        # The recorder survived: it holds everything the surviving nodes published (those
        # the orchestrator had to kill reported nothing, like the dead node).
        killed = re.search(r'\n(.*) did not stop in time after SIGTERM', result['stderr'])
        dead = {node, *(killed.group(1).split(', ') if killed else [])}
        assert_consistent_step_counts(run, dead=dead)
        for topic, count in published_counts(result['out']).items():
            assert run.counts[topic] == count, (topic, count, run.counts)


def killed_recorder(node, result):
    """Whether the recorder of a kill run was killed: the node killed, or a recorder stuck in
    DDS after the death (the dead node held its shared-memory lock), killed too; its bag is
    then recovered, and may lack the end."""
    return node == 'recorder' or 'recorder did not stop in time' in result['stderr']


@pytest.mark.graph
@pytest.mark.perf
@pytest.mark.parametrize('node', ['plant', 'reference', 'dsc_pe', 'recorder'])
def test_killed_node_stops_the_others_within_two_seconds(node, killed_runs, ros_env,
                                                          tmp_path_factory):
    result = killed_runs.setdefault(node, kill_run(node, ros_env,
                                                   tmp_path_factory.mktemp('kill')))
    assert result['others_gone_s'] is not None and result['others_gone_s'] <= 2.0, \
        f'others gone after {result["gone_s"]} s\n{result["stderr"]}'
    # The exit includes reading the bag back for the failed run's summary.json metrics.
    assert result['exit_s'] <= 2.0 + SUMMARY_READ_S + (3.0 if killed_recorder(node, result)
                                                        else 0.0), result


def cpu_seconds(pid):
    """User plus system CPU time [s] the process ``pid`` has used so far."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


#: The controller's busy-wait before its first /control [s]: the test knob's maximum, far
#: longer than the orchestrator's grace, so the controller is still in it when killed.
STUCK_FOR_S = 10.0


def stuck_after_a_death(env, tmp_path, experiments):
    """Kill the plant while the controller busy-waits in its first callback; returns (name
    -> seconds until that node was gone after the kill, the orchestrator's stderr)."""
    params = params_file(tmp_path / 'stuck.yaml',
                         {'dsc_pe': {'ros__parameters': {'inject_delay_s': STUCK_FOR_S}}})
    experiment = start(experiments, tmp_path / 'run', env, '--params', str(params),
                       duration=2.0)
    pids = experiment.find_children()
    plant_log = tmp_path / 'run' / 'logs' / 'plant.log'
    deadline = time.monotonic() + 60.0
    while '"started"' not in (plant_log.read_text() if plant_log.exists() else ''):
        assert time.monotonic() < deadline, f'the plant never started: {experiment.stderr()}'
        time.sleep(0.05)
    # The plant has sent state 0; the controller is in its busy-wait once it burns CPU
    # (an idle spin uses next to none).
    busy_from = cpu_seconds(pids['dsc_pe'])
    while cpu_seconds(pids['dsc_pe']) - busy_from < 0.3:
        assert time.monotonic() < deadline, f'the controller never got busy: {experiment.stderr()}'
        time.sleep(0.05)
    os.kill(pids['plant'], signal.SIGKILL)
    gone = gone_times({n: p for n, p in pids.items() if n != 'plant'}, 30.0)
    assert experiment.wait(30) == 1, experiment.stderr()
    return gone, experiment.stderr()


@pytest.mark.graph
def test_a_node_stuck_after_a_death_is_killed(ros_env, tmp_path, experiments):
    """After a node's death, a graph node that does not stop within HURRIED_STOP_GRACE_S of
    its SIGTERM is killed, and the error says so. The controller stands for a node stuck in
    DDS (a send to the dead node's locked shared-memory port): it busy-waits in its first
    callback, where SIGTERM only sets the flag its spin loop reads afterwards."""
    gone, stderr = stuck_after_a_death(ros_env, tmp_path, experiments)
    assert 'dsc_pe did not stop in time after SIGTERM' in stderr, stderr
    assert 'plant stopped before the run completed (exit code -9)' in stderr, stderr
    assert None not in gone.values(), (gone, stderr)
    # It had its grace before the kill, and was killed before its busy-wait ended.
    assert supervision.HURRIED_STOP_GRACE_S - 0.1 <= gone['dsc_pe'] < STUCK_FOR_S, \
        (gone, stderr)


@pytest.mark.graph
@pytest.mark.perf
def test_a_node_stuck_after_a_death_is_killed_at_its_grace(ros_env, tmp_path, experiments):
    gone, stderr = stuck_after_a_death(ros_env, tmp_path, experiments)
    grace = supervision.HURRIED_STOP_GRACE_S
    assert grace - 0.1 <= gone['dsc_pe'] <= grace + 0.9, (gone, stderr)
    assert max(gone.values()) <= 2.0, (gone, stderr)


def stub_child(tmp_path, name, role, source):
    """An supervision.Child running ``source`` (no DDS), once it has printed 'up'."""
    child = supervision.Child(name, role, [sys.executable, '-c', source], dict(os.environ),
                                queue.Queue(), tmp_path)
    deadline = time.monotonic() + 60
    while 'up' not in child.log_path.read_text():
        assert time.monotonic() < deadline, f'{name} did not start'
        time.sleep(0.02)
    return child


@pytest.mark.parametrize('dead_code', [1, 2], ids=['fault', 'bad_parameter'])
def test_after_a_death_what_ignores_sigterm_is_killed(tmp_path, dead_code):
    """The orchestrator's backstop (real processes, no DDS): after a node's death, a child
    that ignores SIGTERM is killed after HURRIED_STOP_GRACE_S and named in the error; not
    after a bad parameter, where the parameter's line is the whole message."""
    dead = stub_child(tmp_path, 'reference', 'reference',
                      f'print("up", flush=True); print("ReferenceNode: FAULT: x", flush=True); '
                      f'import time; time.sleep(0.5); raise SystemExit({dead_code})')
    stubborn = stub_child(tmp_path, 'plant', 'plant',
                          'import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); '
                          'print("up", flush=True); time.sleep(60)')
    dead.process.wait(30)
    started = time.monotonic()
    error = supervision.failure(dead, [dead, stubborn], queue.Queue(), 'stopped')
    elapsed = time.monotonic() - started
    assert stubborn.process.returncode == -signal.SIGKILL
    assert elapsed >= supervision.HURRIED_STOP_GRACE_S, elapsed  # it had its grace first
    assert error.exit_code == dead_code
    assert ('plant did not stop in time after SIGTERM' in str(error)) == (dead_code == 1), error


@pytest.mark.graph
def test_recover_bag_of_a_killed_recorder(killed_runs, ros_env, tmp_path_factory, tmp_path):
    """recover_bag on the bag a really SIGKILLed recorder left: no footer, no metadata."""
    result = killed_runs.setdefault('recorder', kill_run('recorder', ros_env,
                                                         tmp_path_factory.mktemp('kill')))
    snapshot = result['snapshot']
    damaged = sorted(snapshot.glob('*.damaged.mcap'))  # the orchestrator recovered it
    source = damaged[0] if damaged else next((snapshot / 'bag').glob('*.mcap'))
    bag = tmp_path / 'bag'
    bag.mkdir()
    shutil.copy2(source, bag / 'bag.mcap')
    assert not (bag / 'metadata.yaml').exists()
    with pytest.raises(BagError):
        read_run(bag)
    assert not has_summary(bag / 'bag.mcap')  # no footer / summary: seeking readers fail
    original = scan_mcap(bag / 'bag.mcap')
    assert not original['complete'] and original['messages']

    report = recover_bag(bag)
    print(f'recovered {report["messages"]} messages: {report["topics"]}')
    assert (bag / 'metadata.yaml').is_file()
    assert sorted(p.name for p in bag.iterdir()) == ['bag.mcap', 'metadata.yaml']
    assert Path(report['damaged']).read_bytes() == source.read_bytes()
    meta = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert {t['topic_metadata']['name']: t['message_count']
            for t in meta['topics_with_message_count']} == report['topics']
    assert set(report['topics']) == {t.name for t in topics.RECORDED_TOPICS}
    assert report['messages'] == len(original['messages'])
    # A valid MCAP: summary, ros2 profile, ros2msg schemas, cdr.
    with open(bag / 'bag.mcap', 'rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {'ros2msg'}
        assert {c.message_encoding for c in summary.channels.values()} == {'cdr'}
    # Every complete message kept, bit for bit, with its bag time.
    with RunReader(bag) as reader:
        records = list(reader.raw())
    channels = original['channels']
    expected = {}
    for channel_id, log_time, data in original['messages']:
        entry = expected.setdefault(channels[channel_id].topic, ([], []))
        entry[0].append(log_time)
        entry[1].append(bytes(data))
    for topic, (times, datas) in expected.items():
        assert [(r.recv_ns, r.data) for r in records if r.topic == topic] == list(
            zip(times, datas)), topic
    run = read_run(bag)
    assert_contiguous(run)
    assert run.counts == report['topics']
    assert len(run.state) >= 1000
    with pytest.raises(RecoveryError):
        recover_bag(bag)  # closed now: nothing to recover


@pytest.mark.graph
def test_recover_bag_at_any_cut(tmp_path, ros_env, experiments):
    """A complete bag cut at arbitrary bytes recovers to a prefix of its messages. The run
    is composed (one container process, the cheaper start): its bag is the same bytes."""
    run_dir = tmp_path / 'run'
    experiment = start(experiments, run_dir, ros_env, '--composed', duration=2.0)
    assert experiment.wait(60) == 0, experiment.stderr()
    full = next((run_dir / 'bag').glob('*.mcap'))
    everything = scan_mcap(full)
    assert everything['complete'] and not everything['stopped']
    whole = [(c, t, bytes(d)) for c, t, d in everything['messages']]
    size = full.stat().st_size
    kept = []
    for cut in (8, 200, size // 3, size // 2 + 17, size - 100):
        bag = tmp_path / f'cut{cut}' / 'bag'
        bag.mkdir(parents=True)
        with open(full, 'rb') as source:
            (bag / 'bag.mcap').write_bytes(source.read(cut))
        report = recover_bag(bag, keep_damaged=False)
        assert not report['complete'] and report['damaged'] is None
        recovered = scan_mcap(bag / 'bag.mcap')
        assert recovered['complete']
        messages = [(recovered['channels'][c].topic, t, bytes(d))
                    for c, t, d in recovered['messages']]
        prefix = [(everything['channels'][c].topic, t, d) for c, t, d in whole]
        assert messages == prefix[:len(messages)], cut
        kept.append(report['messages'])
    assert kept == sorted(kept) and kept[-1] > 0


# --------------------------------------------------------------------------- 4. signals


@pytest.mark.graph
@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signal_to_orchestrator_stops_everything(signum, ros_env, tmp_path, experiments):
    run_dir = tmp_path / 'run'
    experiment = start(experiments, run_dir, ros_env, duration=30.0)
    pids = experiment.find_children()
    experiment.wait_for_bag(1 << 20)
    sent = time.monotonic()
    os.kill(experiment.pid, signum)
    code = experiment.wait(20)
    elapsed = time.monotonic() - sent
    print(f'{signal.Signals(signum).name}: orchestrator exit after {elapsed:.2f} s')
    assert code == 128 + signum, experiment.stderr()
    assert wait_gone(pids.values(), 10.0) is not None, \
        f'nodes left running: {[p for p in pids.values() if alive(p)]}'
    assert signal.Signals(signum).name in experiment.stderr()
    assert (run_dir / 'bag' / 'metadata.yaml').is_file()
    assert_stopped_run_lost_nothing(run_dir)


def assert_stopped_run_lost_nothing(run_dir):
    """The bag of a run stopped by a signal after 1 000 steps or more: contiguous, consistent
    step counts, and every topic recorded as often as its publisher published."""
    run = read_run(Path(run_dir) / 'bag')
    assert_contiguous(run)
    assert_consistent_step_counts(run)
    assert len(run.state) >= 1000
    published = published_counts(run_dir)
    assert set(published) == {t.name for t in topics.RECORDED_TOPICS}, published
    for topic, count in published.items():
        assert run.counts[topic] == count, (topic, count, run.counts)


# --------------------------------------------------------------------------- 5. isolation


def bag_arrays(out):
    run = read_run(Path(out) / 'bag')
    return {name: (getattr(run, name).stamp_ns, getattr(run, name).position,
                   getattr(run, name).velocity, getattr(run, name).effort)
            for name in STREAMS}


@pytest.mark.graph
def test_two_experiments_at_once_do_not_hear_each_other(ros_env, tmp_path, experiments):
    configs = {'a': dict(example=1, controller='dsc_pe'),
               'b': dict(example=3, controller='dsc_classic')}
    together = {key: start(experiments, tmp_path / f'together_{key}', ros_env, duration=1.0,
                           **config) for key, config in configs.items()}
    for experiment in together.values():
        assert experiment.wait(90) == 0, experiment.stderr()
    domains = {json.loads((tmp_path / f'together_{key}' / 'summary.json').read_text())
               ['domain_id'] for key in configs}
    assert len(domains) == 2, 'both runs used one ROS domain'
    for key, config in configs.items():
        solo_dir = tmp_path / f'solo_{key}'
        solo_dir.mkdir()  # an earlier run directory of the tool
        (solo_dir / 'run_params.yaml').write_text('{}\n')
        (solo_dir / 'marker').write_text('old')
        refused = start(experiments, solo_dir, ros_env, duration=1.0, **config)
        assert refused.wait(30) == 2
        assert '--out' in refused.stderr() and '--overwrite' in refused.stderr()
        assert (solo_dir / 'marker').read_text() == 'old', 'a refused --out was touched'
        solo = start(experiments, solo_dir, ros_env, '--overwrite', duration=1.0, **config)
        assert solo.wait(60) == 0, solo.stderr()
        assert not (solo_dir / 'marker').exists()
        a, b = bag_arrays(tmp_path / f'together_{key}'), bag_arrays(solo_dir)
        for name in STREAMS:
            for x, y in zip(a[name], b[name]):
                assert_array_equal(x, y, err_msg=f'{key}: {name} differs from the solo run')
        assert len(a['state'][0]) == 1001


# --------------------------------------------------------------------------- 6. nothing lost


@pytest.mark.graph
def test_sixty_seconds_at_one_kilohertz_lose_nothing(ros_env, tmp_path, experiments):
    run_dir = tmp_path / 'run'
    experiment = start(experiments, run_dir, ros_env, duration=60.0)
    code = experiment.wait(1200)  # a hang guard: 60 s of lockstep took 160 s on a slow day
    assert code == 0, experiment.stderr()
    summary = json.loads((run_dir / 'summary.json').read_text())
    print(f'60 s run: wall {summary["wall_time_s"]:.1f} s, {summary["steps_per_s"]:.0f} '
          'steps/s')
    assert summary['steps'] == 60000
    assert set(summary['topics']) == {t.name for t in topics.RECORDED_TOPICS}
    for topic, counts in summary['topics'].items():
        assert counts == {'published': 60001, 'recorded': 60001}, (topic, counts)
    run = read_run(run_dir / 'bag')
    assert set(run.counts.values()) == {60001}
    assert_contiguous(run)


# --------------------------------------------------------------------------- clock mismatch

CLOCK_PUBLISHER = '''
import sys, threading, rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
rclpy.init()
node = rclpy.create_node('test_clock')
pub = node.create_publisher(Clock, '/clock', QoSProfile(depth=10,
                            reliability=ReliabilityPolicy.RELIABLE))
closed = threading.Event()  # the test closes stdin when it is done
threading.Thread(target=lambda: (sys.stdin.read(), closed.set()), daemon=True).start()
# Every 5 steps at 1 kHz, in order (one reliable writer), until stdin closes: a reader that
# matches late (a loaded machine) still gets two of them in a row.
k = 0
while not closed.is_set():
    if pub.get_subscription_count() > 0:
        message = Clock()
        message.clock.sec, message.clock.nanosec = divmod(k * 1_000_000, 1_000_000_000)
        pub.publish(message)
        k += 5
    rclpy.spin_once(node, timeout_sec=0.02)  # paces the stream; wakes on the graph's events
'''


@pytest.mark.graph
def test_reference_refuses_a_clock_thinner_than_its_clock_period(ros_env):
    """Launched by hand (the orchestrator gives plant and reference one value), a plant on
    clock_period_steps 5 and a reference on 1 would stall lockstep: the reference says so
    at the second /clock, naming the parameter."""
    reference = subprocess.Popen(
        [sys.executable, '-m', 'cndsc_reference.reference_node', '--ros-args', '-p',
         'clock_period_steps:=1', '-p', 'use_sim_time:=true'],
        env=ros_env, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    publisher = subprocess.Popen([sys.executable, '-c', CLOCK_PUBLISHER], env=ros_env,
                                 stdin=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                 stderr=subprocess.DEVNULL)
    try:
        _, stderr = reference.communicate(timeout=90)
    finally:
        if reference.poll() is None:
            reference.kill()
            reference.wait()
        publisher.stdin.close()  # the publisher ends at the end of its stdin
        try:
            publisher.wait(30)
        except subprocess.TimeoutExpired:
            publisher.kill()
            publisher.wait()
    # Exit code 1 for the fault; or SIGALRM, which bounds an exit-time clean-up that a
    # loaded machine makes slow (cndsc_runtime.process.EXIT_LIMIT_S), after the same FAULT line.
    assert reference.returncode in (1, -signal.SIGALRM), stderr
    fault = re.search(r'FAULT: /clock of step (\d+) follows step (\d+).*clock_period_steps = 1',
                      stderr)
    assert fault and int(fault[1]) - int(fault[2]) == 5, stderr  # two /clock in a row
