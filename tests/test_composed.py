"""The composed graph: every node in one container process, ``--composed``.

Real processes: run_experiment.py, ab_compare.py and reevaluate.py as subprocesses, the
container as their child, a listener in the run's domain. What a composed run records
equals a separate-process run's byte for byte; other processes hear it; faults, SIGINT and
SIGTERM end it as they end a separate-process run.
"""

import json
import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from numpy.testing import assert_array_equal
from test_faults import (
    DIVERGENCE_CASES,
    Experiment,
    alive,
    assert_contiguous,
    assert_stopped_run_lost_nothing,
    params_file,
    published_counts,
)
from test_plugin_graph import write_law

from cndsc_analysis.bag import RunReader, read_run
from cndsc_core import registry, topics
from cndsc_core.builders import build_plant
from cndsc_core.reference import Sine
from cndsc_core.simulate import simulate_sampled
from cndsc_core.timebase import NS_PER_S
from cndsc_tools.supervision import DomainLease, ros_environment

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'run_experiment.py'
#: Disturbances on: the controller is remapped to /plant/measured, three more topics.
DISTURBED = ('--noise-std', '1e-3', '--drop-prob', '0.05', '--input-disturbance',
             'sine:amplitude=0.5,frequency=3', '--seed', '7')


def run(out, *arguments, controller='dsc_pe', duration=1.0, env=None, timeout=120):
    return subprocess.run([sys.executable, str(SCRIPT), '--example', '1', '--controller',
                           controller, '--duration', str(duration), '--out', str(out),
                           *arguments], capture_output=True, text=True, env=env,
                          timeout=timeout)


def raw_streams(out):
    """Topic -> the CDR bytes recorded on it, in arrival order (each topic has one writer)."""
    streams = {}
    with RunReader(Path(out) / 'bag') as reader:
        for record in reader.raw():
            streams.setdefault(record.topic, []).append(bytes(record.data))
    return streams


@pytest.mark.parametrize('arguments', [(), DISTURBED], ids=['plain', 'disturbed'])
def test_composed_equals_separate_byte_for_byte(arguments, tmp_path):
    runs = {}
    for layout in ('separate', 'composed'):
        out = tmp_path / layout
        extra = ('--composed',) if layout == 'composed' else ()
        result = run(out, *arguments, *extra)
        assert result.returncode == 0, result.stderr
        runs[layout] = out
    summaries = {k: json.loads((out / 'summary.json').read_text()) for k, out in runs.items()}
    assert summaries['composed']['composed'] and not summaries['separate']['composed']
    assert summaries['composed']['topics'] == summaries['separate']['topics']
    assert sorted(p.name for p in (runs['composed'] / 'logs').iterdir()) == ['composed.log']
    separate, composed = raw_streams(runs['separate']), raw_streams(runs['composed'])
    expected = {t.name for t in topics.recorded_topics(bool(arguments))}
    assert set(composed) == set(separate) == expected
    for name in expected:
        assert composed[name] == separate[name], f'{name} differs'
    assert len(composed[topics.STATE.name]) == 1001


LISTENER = textwrap.dedent('''
    """Print JSON {topic: [[stamp_ns, values...], ...]} of what arrives, once every topic
    has brought the last step's stamp (argv[2], ns), or after argv[1] s at most."""
    import json, signal, sys, time
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    rclpy.init()
    node = rclpy.create_node('test_composed_listener')
    # Deep enough for a whole run: a listener slower than the graph still loses nothing.
    qos = QoSProfile(depth=100000, reliability=ReliabilityPolicy.RELIABLE)
    got = {'/plant/state': [], '/control': []}
    def callback(name):
        def on_message(msg):
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            got[name].append([stamp, *msg.position, *msg.effort])
        return on_message
    for name in got:
        node.create_subscription(JointState, name, callback(name), qos)
    print('listening', flush=True)
    end, last_stamp = time.monotonic() + float(sys.argv[1]), int(sys.argv[2])
    while time.monotonic() < end and not all(
            messages and messages[-1][0] == last_stamp for messages in got.values()):
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps(got), flush=True)
    signal.setitimer(signal.ITIMER_REAL, 3.0)  # the output is out: SIGALRM bounds the teardown
    node.destroy_node()
    rclpy.try_shutdown()
''')


def test_a_subscriber_in_another_process_hears_the_composed_graph(tmp_path):
    script = tmp_path / 'listener.py'
    script.write_text(LISTENER)
    # The listener is up in the domain before the run leases it (released just before).
    lease = DomainLease()
    listener = subprocess.Popen([sys.executable, str(script), '120', str(2 * NS_PER_S)],
                                env=ros_environment(lease.domain_id), stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    try:
        assert listener.stdout.readline().strip() == 'listening'
        out = tmp_path / 'run'
        lease.release()
        # The composed graph runs 2 s of sim time in well under a second: without
        # --wait-for-subscribers a listener discovered late under load heard none of it.
        result = run(out, '--composed', '--domain-id', str(lease.domain_id),
                     '--wait-for-subscribers', '1', duration=2.0)
        assert result.returncode == 0, result.stderr
        heard, errors = listener.communicate(timeout=150)
    finally:
        lease.release()
        if listener.poll() is None:
            os.kill(listener.pid, signal.SIGKILL)
            listener.wait(5)
    assert listener.returncode in (0, -signal.SIGALRM), errors
    heard = json.loads(heard.strip().splitlines()[-1])
    recorded = read_run(out / 'bag')
    assert json.loads((out / 'summary.json').read_text())['wait_for_subscribers'] == 1
    for name, stream, values in ((topics.STATE.name, recorded.state, 'position'),
                                 (topics.CONTROL.name, recorded.control, 'effort')):
        messages = heard[name]
        # /plant/state had the listener matched before step 0, and its writer keeps 20 000
        # samples for a reader still matching it: every step. /control's writer (the
        # controller's) is matched on its own, in the same discovery round: a suffix.
        assert len(messages) == len(stream) if name == topics.STATE.name else (
            len(messages) >= 100), (name, len(messages))
        first = (len(stream) - len(messages))
        assert [m[0] for m in messages] == list(stream.stamp_ns[first:]), name
        assert_array_equal([m[1:] for m in messages], getattr(stream, values)[first:])
    assert len(recorded.state) == 2001


def test_a_run_waits_for_its_outside_subscribers(tmp_path):
    """Nobody outside listens: step 0 never comes, and the plant's start_timeout names the
    topic that lacks its subscription."""
    params = tmp_path / 'short_start.yaml'
    params.write_text('plant:\n  ros__parameters:\n    start_timeout: 3.0\n')
    result = run(tmp_path / 'run', '--composed', '--wait-for-subscribers', '1', '--params',
                 str(params))
    assert result.returncode == 1, result.stderr
    assert ('graph not matched within start_timeout = 3.0 s; still waiting for: /plant/state '
            '(2/3 matched; 1 of them from outside the graph: wait_for_subscribers)'
            in result.stderr), result.stderr


def test_an_external_controller_stays_its_own_process(tmp_path):
    node = ROOT / 'examples' / 'surface_law_node.py'
    result = subprocess.run(
        [sys.executable, str(SCRIPT), '--example', '1', '--duration', '1', '--out',
         str(tmp_path / 'run'), '--composed', '--controller-command',
         f'{sys.executable} {node}'], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    logs = sorted(p.name for p in (tmp_path / 'run' / 'logs').iterdir())
    assert logs == ['composed.log', 'external_controller.log']
    container = (tmp_path / 'run' / 'logs' / 'composed.log').read_text()
    assert '"role": "controller"' not in container
    loop = simulate_sampled(build_plant(1), registry.create(
        f'{ROOT / "examples" / "surface_law.py"}:SurfaceLaw', order=3), Sine(), 1.0, 0.001)
    assert_array_equal(read_run(tmp_path / 'run' / 'bag').control['u'], loop.u)


@pytest.fixture(scope='module')
def composed_run(tmp_path_factory):
    out = tmp_path_factory.mktemp('composed') / 'run'
    result = run(out, '--composed')
    assert result.returncode == 0, result.stderr
    return out


def test_replay_and_reevaluation_of_a_composed_run(composed_run, tmp_path, ros_env):
    result = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'reevaluate.py'),
                             str(composed_run), '--controller', 'dsc_pe', '--out',
                             str(tmp_path / 'again'), '--quiet'], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert_array_equal(read_run(tmp_path / 'again' / 'bag', required=(
        topics.CONTROL.name,)).control['u'], read_run(composed_run / 'bag').control['u'])
    replay = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'replay.py'),
                             str(composed_run / 'bag'), '--rate', '20', '--quiet'],
                            capture_output=True, text=True, env=ros_env, timeout=60)
    assert replay.returncode == 0, replay.stderr


def test_ab_compare_composed(tmp_path):
    out = tmp_path / 'ab'
    result = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'ab_compare.py'),
                             '--example', '1', '--duration', '1', '--out', str(out),
                             '--composed'], capture_output=True, text=True, timeout=240)
    assert result.returncode == 0, result.stderr
    assert (out / 'report.md').exists()
    for kind in ('dsc_pe', 'dsc_classic'):
        summary = json.loads((out / f'ex1_{kind}' / 'summary.json').read_text())
        assert summary['composed'], kind
        loop = simulate_sampled(build_plant(1), registry.create(kind, order=3), Sine(), 1.0,
                                0.001)
        assert_array_equal(read_run(out / f'ex1_{kind}' / 'bag').control['u'], loop.u)


# --------------------------------------------------------------------------- faults


def test_divergence_in_the_container(tmp_path):
    params = params_file(tmp_path / 'huge.yaml', DIVERGENCE_CASES['huge_gains'])
    out = tmp_path / 'run'
    result = run(out, '--composed', '--params', str(params), duration=2.0)
    assert result.returncode == 1, result.stderr
    assert re.search(r'plant stopped before the run completed \(exit code 1\); its last '
                     r'words:\n\[PlantNode\]: FAULT: state diverged at step \d+',
                     result.stderr), result.stderr
    assert 'Traceback' not in result.stderr
    bag = read_run(out / 'bag')  # closed: metadata.yaml written
    assert_contiguous(bag)
    for topic, count in published_counts(out).items():
        assert bag.counts[topic] == count, (topic, count, bag.counts)


LAWS = {
    'raises': 'raise ValueError("no law today")',
    'breaks_the_protocol': 'return (1.0, 2.0)',
}


@pytest.mark.parametrize('law', sorted(LAWS))
def test_a_failing_plugin_in_the_container_fails_as_in_its_own_process(law, tmp_path):
    path = write_law(tmp_path, 'Broken', LAWS[law])
    errors = {}
    for layout in ('separate', 'composed'):
        out = tmp_path / layout
        extra = ('--composed',) if layout == 'composed' else ()
        result = run(out, *extra, controller=f'{path}:Broken')
        assert result.returncode == 1, result.stderr
        assert (out / 'bag' / 'metadata.yaml').exists()  # the bag is intact
        assert read_run(out / 'bag', required=(topics.STATE.name,)).state.stamp_ns[0] == 0
        errors[layout] = [line for line in result.stderr.splitlines()
                          if not line.startswith('step ')]  # progress lines
    # The same error: the node named, its own last line (a fault, or the exception's). The
    # exit code is 1, or SIGALRM's when the exit-time clean-up after the fault hung (loaded
    # machine) and the node process's backstop cut it short.
    for layout, lines in errors.items():
        assert re.fullmatch(r'run_experiment\.py: broken stopped before the run completed '
                            r'\(exit code (1|-14)\); its last words:', lines[0]), (layout, lines)
    last = {'raises': 'ValueError: no law today',
            'breaks_the_protocol': '[ControllerNode]: FAULT: broken: step must return u or '
                                   '(u, diagnostics mapping), got a tuple of 2'}[law]
    assert errors['composed'][-1] == errors['separate'][-1] == last, errors


@pytest.mark.parametrize('signum', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_signal_stops_the_container_and_loses_nothing(signum, ros_env, tmp_path):
    out = tmp_path / 'run'
    experiment = Experiment(out, ros_env, '--composed', duration=60.0)
    try:
        container = experiment.find_children(count=4)['plant']
        experiment.wait_for_bag(1 << 20)
        os.kill(experiment.pid, signum)
        code = experiment.wait(20)
    finally:
        if experiment.process.poll() is None:
            experiment.kill_everything()
    assert code == 128 + signum, experiment.stderr()
    assert signal.Signals(signum).name in experiment.stderr()
    deadline = time.monotonic() + 10.0  # at most: the orchestrator has stopped it already
    while alive(container) and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not alive(container)
    assert_stopped_run_lost_nothing(out)


def test_the_skeleton_graph_runs_composed_and_separate(tmp_path):
    """make bench's middleware ceiling: the skeleton's plant drives every step to the end in
    both layouts (a lost message would stall it: run_skeleton then raises)."""
    from cndsc_bench.skeleton import LAYOUTS, NODES, run_skeleton
    for layout in LAYOUTS:
        rate = run_skeleton(layout, 300, tmp_path / layout)
        logs = sorted((tmp_path / layout).glob('*.log'))
        assert len(logs) == (1 if layout == 'composed' else len(NODES)), logs
        # The plant, started last, reports every step it drove, once.
        reports = [json.loads(line[6:]) for line in logs[-1].read_text().splitlines()
                   if line.startswith('CNDSC ') and '"skeleton"' in line]
        assert [(r['steps'], r['steps_per_s']) for r in reports] == [(300, rate)], reports
    with pytest.raises(ValueError, match='layout'):
        run_skeleton('threads', 300, tmp_path / 'threads')
