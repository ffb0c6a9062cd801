"""replay.py as a real process, heard by a real rclpy subscriber process.

Each test uses its own ROS domain (100-199, from the pid) on localhost discovery only, and
ends only the processes it started, by PID.
"""

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import bagfactory
import pytest

from cndsc_core import topics

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'replay.py'

SUBSCRIBER = textwrap.dedent('''
    """Count what arrives; print JSON {topic: [[monotonic_s, stamp_ns], ...]} at the end."""
    import json, signal, sys, time
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from cndsc_core.timebase import NS_PER_S

    names, expected, timeout = sys.argv[1].split(','), int(sys.argv[2]), float(sys.argv[3])
    rclpy.init()
    node = rclpy.create_node('test_replay_listener')
    qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    got = {name: [] for name in names}
    def callback(name):
        def on_message(msg):
            stamp = msg.clock if name == '/clock' else msg.header.stamp
            got[name].append([time.monotonic(), stamp.sec * NS_PER_S + stamp.nanosec])
        return on_message
    for name in names:
        node.create_subscription(Clock if name == '/clock' else JointState, name,
                                 callback(name), qos)
    print('listening', flush=True)
    end = time.monotonic() + timeout
    while time.monotonic() < end and sum(map(len, got.values())) < expected:
        rclpy.spin_once(node, timeout_sec=0.05)
    quiet_until = time.monotonic() + 0.3  # catch extra messages (duplicates) after the count
    while time.monotonic() < min(quiet_until, end):
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps(got), flush=True)
    signal.setitimer(signal.ITIMER_REAL, 3.0)  # the output is out: SIGALRM bounds the teardown
    node.destroy_node()
    rclpy.try_shutdown()
''')


class Processes:
    """The processes a test started (in the test's own ROS domain); ended by PID."""

    def __init__(self, env):
        self.env = env
        self.procs = []

    def start(self, *args):
        proc = subprocess.Popen([sys.executable, *map(str, args)], env=self.env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.procs.append(proc)
        return proc

    def close(self):
        for proc in self.procs:
            if proc.poll() is None:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(timeout=5)


@pytest.fixture
def procs(ros_env):
    p = Processes(ros_env)
    yield p
    p.close()


@pytest.fixture(scope='module')
def bag(tmp_path_factory):
    # 201 steps 10 ms apart: 2 s of bag time on each of the six topics
    return bagfactory.write_run(tmp_path_factory.mktemp('replay'), duration=2.0, rate=100)


def _listen(procs, tmp_path, names, expected, timeout=120.0):
    script = tmp_path / 'listener.py'
    script.write_text(SUBSCRIBER)
    listener = procs.start(script, ','.join(names), expected, timeout)
    assert listener.stdout.readline().strip() == 'listening'
    return listener


def _finish(listener, replay):
    out, err = replay.communicate(timeout=120)
    assert replay.returncode == 0, err
    got, lerr = listener.communicate(timeout=150)
    # The listener prints what it heard before its rclpy teardown, which its SIGALRM bounds
    # to 3 s: an exit by SIGALRM still leaves complete output.
    assert listener.returncode in (0, -signal.SIGALRM), lerr
    return json.loads(got.strip().splitlines()[-1]), out, err


def _count_and_order(procs, tmp_path, bag):
    """Replay two topics at --rate 2; what the listener heard, replay's stdout and stderr."""
    names = [topics.STATE.name, topics.CONTROL.name]
    listener = _listen(procs, tmp_path, names, 2 * 201)
    replay = procs.start(SCRIPT, bag.parent, '--rate', '2', '--topics', *names,
                         '--wait-for-subscribers', '1')
    got, out, err = _finish(listener, replay)
    for name in names:
        stamps = [s for _t, s in got[name]]
        assert stamps == [k * 10_000_000 for k in range(201)], name  # all, once, in order
    return got, out, err


@pytest.mark.graph
def test_count_and_order(procs, tmp_path, bag):
    _got, out, err = _count_and_order(procs, tmp_path, bag)
    assert 'replayed 402 messages' in out
    assert '[replay]' in err


@pytest.mark.graph
@pytest.mark.perf
def test_pacing(procs, tmp_path, bag):
    got, _out, _err = _count_and_order(procs, tmp_path, bag)
    arrivals = [t for t, _s in got[topics.STATE.name]]
    span = arrivals[-1] - arrivals[0]
    assert 0.6 < span < 1.6, span  # 2 s of bag time at --rate 2; unpaced would be ~0.02 s
    halfway = arrivals[100] - arrivals[0]
    assert 0.3 < halfway < 0.8, halfway  # evenly paced, not bunched


@pytest.mark.graph
def test_clock_from_header_stamps(procs, tmp_path, bag):
    names = [topics.CLOCK.name, topics.REFERENCE.name]
    listener = _listen(procs, tmp_path, names, 2 * 201)
    replay = procs.start(SCRIPT, bag, '--rate', '4', '--clock', '--topics', *names,
                         '--wait-for-subscribers', '1', '--quiet')
    got, _out, err = _finish(listener, replay)
    assert err == ''
    clock = [s for _t, s in got[topics.CLOCK.name]]
    # one /clock per new stamp, generated (the recorded /clock is not replayed as well)
    assert clock == [k * 10_000_000 for k in range(201)]
    assert len(got[topics.REFERENCE.name]) == 201


@pytest.mark.graph
def test_start_offset(procs, tmp_path, bag):
    names = [topics.STATE.name]
    listener = _listen(procs, tmp_path, names, 101)
    replay = procs.start(SCRIPT, bag, '--rate', '4', '--start-offset', '1.0', '--topics',
                         *names, '--wait-for-subscribers', '1')
    got, _out, _err = _finish(listener, replay)
    stamps = [s for _t, s in got[topics.STATE.name]]
    assert stamps == [k * 10_000_000 for k in range(100, 201)]


@pytest.mark.graph
def test_loop_until_interrupted(procs, tmp_path, tmp_path_factory):
    short = bagfactory.write_run(tmp_path_factory.mktemp('short'), duration=0.2, rate=100)
    names = [topics.STATE.name]
    # The listener leaves once it has heard more than two passes of 21 messages; only then
    # is the replay, still looping, interrupted.
    listener = _listen(procs, tmp_path, names, 2 * 21 + 1)
    replay = procs.start(SCRIPT, short, '--rate', '2', '--loop', '--topics', *names,
                         '--wait-for-subscribers', '1')
    got, _ = listener.communicate(timeout=150)
    assert replay.poll() is None, 'the replay stopped looping by itself'
    os.kill(replay.pid, signal.SIGINT)
    out, _err = replay.communicate(timeout=60)
    assert replay.returncode == 0
    assert 'interrupted' in out
    stamps = [s for _t, s in json.loads(got.strip().splitlines()[-1])[topics.STATE.name]]
    assert len(stamps) > 21 * 2, len(stamps)
    assert stamps[:21] == [k * 10_000_000 for k in range(21)]
    assert stamps[21] == 0  # the second pass starts over


@pytest.mark.parametrize('args,fragment', [
    (['{missing}'], 'no such bag directory'),
    (['{bag}', '--topics', '/nope'], 'no topic /nope'),
    (['{bag}', '--start-offset', '99'], 'past the end'),
    (['{bag}', '--rate', '0'], '--rate must be > 0'),
])
def test_bad_input(tmp_path, bag, args, fragment, ros_env):
    args = [a.format(missing=tmp_path / 'missing', bag=bag) for a in args]
    result = subprocess.run([sys.executable, str(SCRIPT), *args], env=ros_env,
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert fragment in result.stderr
    assert 'Traceback' not in result.stderr
    if fragment == 'no such bag directory':
        assert str(tmp_path / 'missing') in result.stderr
    elif fragment != '--rate must be > 0':
        assert 'bag.mcap' in result.stderr


def test_help(ros_env):
    result = subprocess.run([sys.executable, str(SCRIPT), '--help'], env=ros_env,
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 0
    assert '--wait-for-subscribers' in result.stdout
