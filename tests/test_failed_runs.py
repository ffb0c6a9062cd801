"""What a failed run leaves: summary.json with its fault, and a full disk handled as a fault.

- the bag writer and the recorder on a disk that refuses a write (ENOSPC injected at the
  file's writes): one line, a bag that opens up to its last whole chunk, counts of what it
  holds and what was lost;
- the supervisor on a log it cannot write: it gives the log up and keeps supervising;
- the fault kind: a node's own 'fault' event, else its exit; summary.json of a failed run;
  a campaign row classed by the kind;
- real graphs: a step timeout's summary.json, and a run on a 600 kB tmpfs.
"""

import errno
import json
import os
import queue
import re
import subprocess
import sys
import threading
import types
from pathlib import Path

import pytest
from rosbags.rosbag2 import Reader, StoragePlugin
from test_bag_writer import TOPICS, TYPESTORE, messages
from test_faults import NOISE, SCRIPT, params_file

from cndsc_analysis.bag import read_run
from cndsc_core.checks import GraphFault
from cndsc_runtime import bag_writer
from cndsc_runtime.bag_writer import SUMMARY_RESERVE, BatchWriter
from cndsc_runtime.recorder_node import RecorderNode, WriteRefused
from cndsc_tools import supervision
from cndsc_tools.campaigns.execution import graph_status
from cndsc_tools.orchestration import expected_counts, failed_summary, write_summary
from cndsc_tools.supervision import ExperimentError

#: A disk this big [B] takes the bag writer's first 1 MiB chunk and refuses the second.
DISK_BYTES = 1_500_000


class SmallDisk:
    """The bag file's writes (bag_writer's ``os.write``) on a disk of ``size`` bytes: what
    fits of a write is written, then ENOSPC, as the OS does; ``room`` is what is left."""

    def __init__(self, monkeypatch, size):
        self.size = size
        write = os.write

        def limited(fd, data):
            left = self.size - os.fstat(fd).st_size
            if left <= 0:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            return write(fd, bytes(data[:left]))
        monkeypatch.setattr(bag_writer.os, 'write', limited)
        monkeypatch.setattr(bag_writer.WholeRecords, 'room',
                            lambda records: self.size - records.committed)


def open_writer(path):
    writer = BatchWriter(path, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    return writer, [writer.add_connection(topic, kind, typestore=TYPESTORE)
                    for topic, kind in TOPICS]


def read_back(path):
    with Reader(path) as reader:
        return [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]


# --------------------------------------------------------------------------- bag writer


def test_a_refused_chunk_leaves_a_bag_that_opens_up_to_its_last_whole_chunk(tmp_path,
                                                                            monkeypatch):
    SmallDisk(monkeypatch, DISK_BYTES)
    writer, connections = open_writer(tmp_path / 'bag')
    noted = [(connections[i], t, data) for i, t, data in messages(12000)]
    with pytest.raises(OSError) as refused:
        for start_at in range(0, len(noted), 64):
            writer.write_batch(noted[start_at:start_at + 64])
    assert refused.value.errno == errno.ENOSPC
    assert writer.failure is refused.value
    writer.write_batch(noted[-64:])  # after the refusal: held in memory, dropped at the close
    writer.close()
    kept = sum(writer.kept().values())
    read = read_back(tmp_path / 'bag')
    # Whole messages only, the first ones (a reader gives them in time order): the first
    # chunk, and of the refused one what fitted leaving SUMMARY_RESERVE.
    assert sorted((t, d) for _topic, t, d in read) == sorted(
        (t, bytes(d)) for _c, t, d in noted[:kept])
    assert 0 < kept < len(noted)
    size = (tmp_path / 'bag' / 'bag.mcap').stat().st_size
    assert DISK_BYTES - SUMMARY_RESERVE - 2048 <= size <= DISK_BYTES, size


def test_a_chunk_refused_at_the_close_is_dropped_and_the_bag_still_closed(tmp_path,
                                                                         monkeypatch):
    writer, connections = open_writer(tmp_path / 'bag')
    noted = [(connections[i], t, data) for i, t, data in messages(300)]
    writer.write_batch(noted)
    SmallDisk(monkeypatch, (tmp_path / 'bag' / 'bag.mcap').stat().st_size + 20_000)
    writer.close()  # the one chunk (~60 kB) does not fit, the summary does
    assert writer.failure is not None and writer.failure.errno == errno.ENOSPC
    assert read_back(tmp_path / 'bag') == []
    assert sum(writer.kept().values()) == 0


# --------------------------------------------------------------------------- recorder


class FakeRecorder(types.SimpleNamespace):
    """What RecorderNode's write path uses of the node, around a real BatchWriter."""

    def __init__(self, path):
        writer, connections = open_writer(path)
        errors = []
        logger = types.SimpleNamespace(error=errors.append)
        super().__init__(writer=writer, connections=connections, pending=[], path=path,
                         recorded={topic: 0 for topic, _kind in TOPICS}, write_fault='',
                         closing=False, live=None,
                         errors=errors, get_logger=lambda: logger,
                         get_name=lambda: 'recorder', drain=lambda: 0)
        for name in ('write_pending', 'refused', 'close'):
            setattr(self, name, getattr(RecorderNode, name).__get__(self))

    def note(self, index, stamp, data):
        self.pending.append((self.connections[index], stamp, data))
        self.recorded[TOPICS[index][0]] += 1


def status_events(text):
    return [json.loads(line[6:]) for line in text.splitlines() if line.startswith('CNDSC ')]


def test_the_recorder_on_a_full_disk_says_it_in_one_line_and_closes_its_bag(
        tmp_path, monkeypatch, capsys):
    SmallDisk(monkeypatch, DISK_BYTES)
    recorder = FakeRecorder(tmp_path / 'bag')
    batch = messages(12000)
    with pytest.raises(WriteRefused) as fault:
        for index, stamp, data in batch:
            recorder.note(index, stamp, data)
            if len(recorder.pending) >= 64:
                recorder.write_pending()
    line = str(fault.value)
    assert isinstance(fault.value, GraphFault) and fault.value.kind == 'disk_full'
    assert '\n' not in line
    assert line.startswith(f'{os.strerror(errno.ENOSPC)} writing {tmp_path / "bag" / "bag.mcap"}')
    kept = sum(recorder.writer.kept().values())
    assert f'the bag keeps {kept} of the {sum(recorder.recorded.values())} messages' in line
    recorder.note(0, batch[-1][1], batch[-1][2])  # arrives after the fault
    recorder.close()
    # The fault's line and 'fault' status line are run_nodes' (the fault left a callback);
    # the close, which wrote what it held, has nothing more to say.
    assert recorder.errors == []
    events = status_events(capsys.readouterr().out)
    assert [e for e in events if e['event'] == 'fault'] == []
    counts = next(e for e in events if e['event'] == 'counts')
    in_bag = {}
    for topic, _stamp, _data in read_back(tmp_path / 'bag'):
        in_bag[topic] = in_bag.get(topic, 0) + 1
    assert {t: n for t, n in counts['recorded'].items() if n} == in_bag
    assert {t: counts['recorded'][t] + counts['lost'][t] for t in counts['lost']} == \
        recorder.recorded


def test_a_refusal_at_the_recorders_close_is_reported_by_the_recorder(tmp_path, monkeypatch,
                                                                      capsys):
    recorder = FakeRecorder(tmp_path / 'bag')
    for index, stamp, data in messages(300):  # less than a chunk: written at the close
        recorder.note(index, stamp, data)
    recorder.write_pending()
    SmallDisk(monkeypatch, (tmp_path / 'bag' / 'bag.mcap').stat().st_size + 20_000)
    recorder.close()
    line = (f'{os.strerror(errno.ENOSPC)} writing {tmp_path / "bag" / "bag.mcap"}: the bag '
            f'keeps 0 of the 300 messages received')
    assert recorder.errors[0].startswith(f'FAULT: {line}') and len(recorder.errors) == 1
    events = status_events(capsys.readouterr().out)
    fault = [e for e in events if e['event'] == 'fault']
    assert fault == [{'event': 'fault', 'kind': 'disk_full', 'node': 'recorder',
                      'message': recorder.errors[0][len('FAULT: '):]}]
    counts = next(e for e in events if e['event'] == 'counts')
    assert sum(counts['recorded'].values()) == 0 and sum(counts['lost'].values()) == 300
    assert read_back(tmp_path / 'bag') == []  # closed: it opens, and holds nothing


# --------------------------------------------------------------------------- summary.json


def test_summary_json_is_written_compact_when_the_indented_one_does_not_fit(tmp_path,
                                                                           monkeypatch):
    summary = {'status': 'failed', 'fault': {'kind': 'disk_full'}, 'topics': {'/a': 1}}
    write_text = Path.write_text

    def fits(limit):
        def write(path, text, *args, **kwargs):
            if len(text) > limit:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
            return write_text(path, text, *args, **kwargs)
        return write
    monkeypatch.setattr(Path, 'write_text', fits(len(json.dumps(summary)) + 1))
    assert write_summary(tmp_path, summary) == ''
    assert json.loads((tmp_path / 'summary.json').read_text()) == summary
    (tmp_path / 'summary.json').unlink()
    monkeypatch.setattr(Path, 'write_text', fits(0))
    assert write_summary(tmp_path, summary) == (f'{tmp_path / "summary.json"} not written: '
                                                f'{os.strerror(errno.ENOSPC)}')
    assert sorted(tmp_path.iterdir()) == []


def test_failed_summary_holds_the_fault_and_the_counts_known_so_far():
    fault = {'message': '[PlantNode]: FAULT: x', 'node': 'plant', 'kind': 'step_timeout'}
    error = ExperimentError('plant stopped before the run completed', 1, fault)
    error.known = {'published': {'/clock': 7}, 'recorded': {'/clock': 6, '/control': 5},
                   'log_errors': []}
    expected = expected_counts(100)
    summary = failed_summary(error, {'step': 6, 'recorded': {}}, expected, 100)
    assert summary['status'] == 'failed' and summary['exit_code'] == 1
    assert summary['fault'] == {**fault, 'step': 6}
    assert summary['steps'] == 100 and summary['steps_reached'] == 6
    assert set(summary['topics']) == set(expected)
    assert summary['topics']['/clock'] == {'published': 7, 'recorded': 6}
    assert summary['topics']['/plant/state'] == {'published': None, 'recorded': 0}
    assert 'log_errors' not in summary and 'controllers_report' not in summary
    # The plant's report on the controllers, made at its stop, is kept (run_experiment turns
    # it into refused_control or controllers, as for a complete run).
    report = {'switches': [{'step': 501, 'from': 'a', 'to': 'b'}], 'failures': [],
              'refused_control': {'stray': 3}}
    error.known['controllers_report'] = report
    assert failed_summary(error, {'step': 6}, expected, 100)['controllers_report'] == report
    stopped = ExperimentError('interrupted by SIGINT', 130,
                              {'message': 'interrupted by SIGINT', 'node': None,
                               'kind': 'interrupted'})
    assert failed_summary(stopped, {}, expected, 100)['status'] == 'interrupted'


@pytest.mark.parametrize('kind, status', [
    ('divergence', 'diverged'),
    ('step_timeout', 'failed'),
    ('disk_full', 'failed'),
    ('fault', 'failed'),
    (None, 'failed'),
])
def test_a_campaign_row_is_classed_by_the_fault_kind(tmp_path, kind, status):
    """Only the kind counts (no summary.json: failed), whatever the error line says."""
    if kind is not None:
        (tmp_path / 'summary.json').write_text(json.dumps({'fault': {'kind': kind}}))
    assert graph_status(tmp_path) == status


# --------------------------------------------------------------------------- supervisor


def stub(tmp_path, name, role, source, events):
    return supervision.Child(name, role, [sys.executable, '-c', source], dict(os.environ),
                             events, tmp_path)


@pytest.fixture
def thread_errors(monkeypatch):
    """Exceptions that end a thread (threading.excepthook), collected."""
    caught = []
    monkeypatch.setattr(threading, 'excepthook', caught.append)
    return caught


@pytest.mark.graph
@pytest.mark.parametrize('room', [100, 10 ** 6], ids=['at-a-line', 'at-the-close'])
def test_a_log_the_disk_refuses_is_given_up_and_supervision_goes_on(tmp_path, monkeypatch,
                                                                    thread_errors, room):
    class FullLog:
        """A log file on a disk with ``room`` bytes; its close (the last flush) fails."""

        def __init__(self, path, mode, buffering):
            self.written = 0

        def write(self, line):
            if self.written + len(line) > room:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            self.written += len(line)

        def close(self):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    monkeypatch.setattr(supervision, 'open', FullLog, raising=False)
    events = queue.Queue()
    source = ('import json\nfor i in range(50):\n    print("x" * 40, flush=True)\n'
              'print("CNDSC " + json.dumps({"event": "counts", "role": "recorder", '
              '"recorded": {"/clock": 3}}), flush=True)\n'
              'print("[ERROR] [1.5] [RecorderNode]: FAULT: disk full", flush=True)\n'
              'raise SystemExit(1)')
    child = stub(tmp_path, 'recorder', 'recorder', source, events)
    child.process.wait(20)
    assert child._finish() == 1
    assert thread_errors == []
    assert child.log_error == (f'{tmp_path / "recorder.log"}: '
                               f'{os.strerror(errno.ENOSPC)}')
    child.took(events.get(timeout=5)[1])
    assert child.counts['recorder'].recorded == {'/clock': 3}
    assert child.last_words() == '[RecorderNode]: FAULT: disk full'
    assert supervision.known_so_far([child], events)['log_errors'] == [child.log_error]


FAULT_EVENT = ('print("CNDSC " + json.dumps({"event": "fault", "kind": "step_timeout", '
               '"node": "plant", "message": "no /control for step 3"}), flush=True)\n')


@pytest.mark.graph
@pytest.mark.parametrize('source, kind, message', [
    ('import json\n' + FAULT_EVENT
     + 'print("[ERROR] [1.5] [PlantNode]: FAULT: no /control for step 3", flush=True)\n'
     'raise SystemExit(1)', 'step_timeout', '[PlantNode]: FAULT: no /control for step 3'),
    ('import json\n' + FAULT_EVENT + 'raise SystemExit(1)', 'step_timeout',
     'no /control for step 3'),
    ('print("PlantNode: FAULT: x", flush=True)\nraise SystemExit(1)', 'fault',
     'PlantNode: FAULT: x'),
    ('raise KeyError("bug")', 'fault', "KeyError: 'bug'"),
    ('import os, signal\nprint("working", flush=True)\nos.kill(os.getpid(), signal.SIGKILL)',
     'node_died', 'working'),
], ids=['event', 'event-only', 'own-line', 'traceback', 'killed'])
def test_the_fault_kind_is_the_nodes_own_else_its_exit(tmp_path, source, kind, message):
    """The error of a node's death carries its 'fault' event (kind, node, message: its own
    line where it printed one), or the kind its exit says."""
    events = queue.Queue()
    dead = stub(tmp_path, 'plant', 'plant', source, events)
    dead.process.wait(20)
    error = supervision.failure(dead, [dead], events, 'stopped before the run completed')
    assert error.exit_code == 1
    assert error.fault['kind'] == kind and error.fault['node'] == 'plant'
    assert error.fault['message'] == message


@pytest.mark.graph
def test_run_graph_carries_the_fault_and_what_was_known(tmp_path):
    source = ('import json, time\n'
              'print("CNDSC " + json.dumps({"event": "recorded", "recorded": {"/clock": 4}}), '
              'flush=True)\n'
              'print("CNDSC " + json.dumps({"event": "fault", "kind": "disk_full", "node": '
              '"recorder", "message": "No space left on device writing bag"}), flush=True)\n'
              'print("[ERROR] [1.5] [RecorderNode]: FAULT: No space left on device writing '
              'bag", flush=True)\ntime.sleep(0.3)\nraise SystemExit(1)')
    commands = [('recorder', 'recorder', [sys.executable, '-c', source]),
                ('plant', 'plant', [sys.executable, '-c', 'import time; time.sleep(60)'])]

    def run(children, events):
        while True:
            supervision.next_event(events, children)
    with pytest.raises(ExperimentError) as raised:
        supervision.run_graph(commands, dict(os.environ), tmp_path, tmp_path / 'bag', run)
    error = raised.value
    assert error.exit_code == 1
    assert str(error).splitlines()[1:] == [
        '[RecorderNode]: FAULT: No space left on device writing bag']
    assert error.fault == {'message': '[RecorderNode]: FAULT: No space left on device '
                           'writing bag', 'node': 'recorder', 'kind': 'disk_full',
                           'node_exit_code': 1}
    assert error.known == {'published': {}, 'recorded': None, 'live': None, 'scheduling': {},
                           'log_errors': []}


# --------------------------------------------------------------------------- real graphs


def run_script(out, env, duration, *arguments):
    """run_experiment.py (example 1, dsc_pe) to its end: (exit code, stderr); its output
    is captured, so that none of it lands on the disk under test."""
    done = subprocess.run([sys.executable, str(SCRIPT), '--example', '1', '--controller',
                           'dsc_pe', '--duration', str(duration), '--out', str(out),
                           *arguments], env=env, stdin=subprocess.DEVNULL,
                          capture_output=True, text=True, timeout=120)
    return done.returncode, done.stderr


def error_lines(stderr):
    """The script's error line and what follows it (progress lines before it left out)."""
    lines = stderr.splitlines()
    first = next(i for i, line in enumerate(lines) if line.startswith('run_experiment.py: '))
    return lines[first:]


@pytest.mark.graph
def test_a_failed_run_leaves_summary_json_with_its_fault(ros_env, tmp_path):
    """A controller that busy-waits 5 s on its first state, a step timeout of 0.05 s: the
    plant stops the run at step 0, and summary.json says so. The controller, still in its
    busy-wait (where SIGTERM only sets a flag), is killed by the hurried stop: it never gets
    to a step timeout of its own."""
    params = params_file(tmp_path / 'slow.yaml',
                         {'dsc_pe': {'ros__parameters': {'inject_delay_s': 5.0}}})
    run_dir = tmp_path / 'run'
    code, stderr = run_script(run_dir, ros_env, 1.0, '--params', str(params),
                              '--step-timeout', '0.05')
    assert code == 1, stderr
    assert not [line for line in stderr.splitlines() if NOISE.search(line)], stderr
    lines = error_lines(stderr)
    assert lines[0] == ('run_experiment.py: plant stopped before the run completed (exit '
                        'code 1); its last words:'), stderr
    assert len(lines) == 3 and lines[2].startswith('dsc_pe did not stop in time after '
                                                   'SIGTERM'), stderr
    own = lines[1]
    assert re.fullmatch(r'\[PlantNode\]: FAULT: no /control for step 0 .* within '
                        r'step_timeout = 0.05 s', own), stderr
    summary = json.loads((run_dir / 'summary.json').read_text())
    assert summary['status'] == 'failed' and summary['exit_code'] == 1
    assert summary['fault'] == {'message': own, 'node': 'plant', 'kind': 'step_timeout',
                                'node_exit_code': 1, 'step': 0}
    assert summary['provenance']['command'].endswith(f'--out {run_dir} --params {params} '
                                                     '--step-timeout 0.05')
    assert (run_dir / 'effective_params.yaml').is_file()
    assert (summary['mode'], summary['rate_hz'], summary['controller']) == (
        'lockstep', 1000.0, 'dsc_pe')
    assert summary['plant'] == 'example 1'
    in_bag = dict.fromkeys(summary['topics'], 0)
    for topic, _stamp, _data in read_back(run_dir / 'bag'):
        in_bag[topic] += 1
    assert {name: c['recorded'] for name, c in summary['topics'].items()} == in_bag
    assert in_bag['/plant/state'] == 1 and in_bag['/control'] == 0
    assert summary['topics']['/reference']['published'] == in_bag['/reference']
    # The bag holds no /control: no metrics, and why.
    assert summary['rms_e1'] is None and summary['max_abs_u'] is None
    assert summary['metrics_error'].endswith('missing required topics: /control')


TINY_DISK = '600k'


@pytest.fixture
def tiny_disk(tmp_path):
    """A 600 kB tmpfs at tmp_path/tiny, unmounted after the test; skipped where this sandbox
    may not mount one."""
    where = tmp_path / 'tiny'
    where.mkdir()
    try:
        mounted = subprocess.run(['mount', '-t', 'tmpfs', '-o', f'size={TINY_DISK}', 'tmpfs',
                                  str(where)], capture_output=True, text=True)
    except OSError as error:  # no mount(8) here
        pytest.skip(f'cannot mount a {TINY_DISK} tmpfs here: {error}')
    if mounted.returncode != 0:
        pytest.skip(f'cannot mount a {TINY_DISK} tmpfs here: '
                    f'{(mounted.stderr or mounted.stdout).strip()}')
    try:
        yield where
    finally:
        unmounted = subprocess.run(['umount', str(where)], capture_output=True, text=True)
        if unmounted.returncode != 0:  # still in use: detached, and the test fails
            subprocess.run(['umount', '-l', str(where)], check=False)
            raise AssertionError(f'{where} still in use after the run: {unmounted.stderr}')


@pytest.mark.graph
def test_a_run_on_a_full_disk_stops_with_one_line_and_a_readable_bag(ros_env, tiny_disk):
    """Lockstep for 3 s of simulated time: its first MiB chunk does not fit on 600 kB."""
    run_dir = tiny_disk / 'run'
    code, stderr = run_script(run_dir, ros_env, 3.0)
    assert code == 1, stderr
    assert not [line for line in stderr.splitlines() if NOISE.search(line)], stderr
    lines = error_lines(stderr)
    bag = run_dir / 'bag'
    assert lines[0] == ('run_experiment.py: recorder stopped before the run completed (exit '
                        'code 1); its last words:'), stderr
    assert lines[1].startswith(f'[RecorderNode]: FAULT: {os.strerror(errno.ENOSPC)} writing '
                               f'{bag / "bag.mcap"}: the bag keeps '), stderr
    assert len(lines) == 2, stderr
    run = read_run(bag)  # closed, metadata.yaml and all: no recovery needed
    assert len(run.state) > 0
    summary = json.loads((run_dir / 'summary.json').read_text())
    assert summary['status'] == 'failed'
    assert summary['fault']['kind'] == 'disk_full' and summary['fault']['node'] == 'recorder'
    assert summary['fault']['message'] == lines[1]
    assert summary['fault']['step'] > 0
    assert {name: c['recorded'] for name, c in summary['topics'].items()} == run.counts
    assert summary['rms_e1'] is not None
