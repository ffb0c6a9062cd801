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


#: The exits of a replay that did its work: 0, or SIGALRM, by which replay.py ends a hung
#: exit-time clean-up after its last message (docs/troubleshooting.md; a loaded machine's
#: Fast DDS clean-up can take that long).
REPLAY_DONE = (0, -signal.SIGALRM)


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
    assert replay.returncode in REPLAY_DONE, err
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
    out, err = replay.communicate(timeout=60)
    assert replay.returncode in REPLAY_DONE, err
    assert 'interrupted' in out
    stamps = [s for _t, s in json.loads(got.strip().splitlines()[-1])[topics.STATE.name]]
    assert len(stamps) > 21 * 2, len(stamps)
    assert stamps[:21] == [k * 10_000_000 for k in range(21)]
    assert stamps[21] == 0  # the second pass starts over


DRIVER = textwrap.dedent('''
    """Drive a paused replay through its services (a plain rclpy client) while listening.

    argv: the topics to hear, the messages of one step, the seek target [s], the messages
    expected in all. Prints JSON {'answers': {call: [success, text]}, 'heard': {phase:
    [[topic, stamp_ns], ...]}} at the end.
    """
    import json, signal, sys, time
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger
    from cndsc_interfaces.srv import Seek, SetRate
    from cndsc_core.timebase import NS_PER_S

    names, step_messages = sys.argv[1].split(','), int(sys.argv[2])
    seek_to, expected = float(sys.argv[3]), int(sys.argv[4])
    rclpy.init()
    node = rclpy.create_node('test_replay_driver')
    qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    heard = []
    def callback(name):
        def on_message(msg):
            stamp = msg.clock if name == '/clock' else msg.header.stamp
            heard.append([name, stamp.sec * NS_PER_S + stamp.nanosec])
        return on_message
    for name in names:
        node.create_subscription(Clock if name == '/clock' else JointState, name,
                                 callback(name), qos)
    print('listening', flush=True)
    deadline = time.monotonic() + 120.0  # against a hang only

    def spin_until(done):
        while not done():
            assert time.monotonic() < deadline, heard
            rclpy.spin_once(node, timeout_sec=0.05)

    answers = {}
    def call(label, kind, name, **fields):
        client = node.create_client(kind, '/cndsc_replay/' + name)
        assert client.wait_for_service(timeout_sec=60.0), name
        future = client.call_async(kind.Request(**fields))
        spin_until(future.done)
        result = future.result()
        answers[label] = [result.success, result.message if kind is Trigger else result.reason]

    def quiet_second():
        """Spin until no message came for 1 s after the last one."""
        count, last = len(heard), time.monotonic()
        while time.monotonic() - last < 1.0:
            rclpy.spin_once(node, timeout_sec=0.05)
            if len(heard) != count:
                count, last = len(heard), time.monotonic()

    phases = {}
    call('rate 0', SetRate, 'set_rate', rate=0.0)
    call('rate nan', SetRate, 'set_rate', rate=float('nan'))
    call('rate 4', SetRate, 'set_rate', rate=4.0)
    call('seek out', Seek, 'seek', time=99.0)
    call('pause', Trigger, 'pause')
    call('play_next', Trigger, 'play_next')
    spin_until(lambda: len(heard) >= step_messages)
    quiet_second()
    phases['play_next'] = list(heard)
    call('seek', Seek, 'seek', time=seek_to)
    spin_until(lambda: len(heard) > len(phases['play_next']))
    phases['seek'] = heard[len(phases['play_next']):]
    call('resume', Trigger, 'resume')
    spin_until(lambda: len(heard) >= expected)
    phases['resume'] = heard[len(phases['play_next']) + len(phases['seek']):]
    print(json.dumps({'answers': answers, 'heard': phases}), flush=True)
    signal.setitimer(signal.ITIMER_REAL, 3.0)  # the output is out: SIGALRM bounds the teardown
    node.destroy_node()
    rclpy.try_shutdown()
''')


def _per_topic(heard):
    out = {}
    for topic, stamp in heard:
        out.setdefault(topic, []).append(stamp)
    return out


@pytest.mark.graph
def test_driven_replay(procs, tmp_path, bag):
    """One replay, started paused with --clock, --until 1.5 and /plant/state remapped, driven
    by a client process: bad set_rate and seek calls are refused with a reason and change
    nothing; play_next sends step 0 of every topic and nothing more (a quiet second); a seek
    to 1.0 s publishes /clock 1.0 s at once; resume plays from the step at 1.0 s up to the
    one at 1.5 s, where the replay ends by itself."""
    data_topics = ['/replayed/state', topics.TRUTH.name, topics.REFERENCE.name,
                   topics.CONTROL.name, topics.DIAGNOSTICS.name]
    names = [topics.CLOCK.name, *data_topics]
    # step 0 (6 messages with its /clock), the seek's /clock, then steps 100..150: their
    # data, and the /clock of each but the first (published at the seek)
    expected = 6 + 1 + 51 * 5 + 50
    script = tmp_path / 'driver.py'
    script.write_text(DRIVER)
    driver = procs.start(script, ','.join(names), 6, 1.0, expected)
    assert driver.stdout.readline().strip() == 'listening'
    replay = procs.start(SCRIPT, bag, '--start-paused', '--clock', '--until', '1.5',
                         '--remap', f'{topics.STATE.name}:=/replayed/state',
                         '--wait-for-subscribers', '1')
    got, derr = driver.communicate(timeout=180)
    assert driver.returncode in (0, -signal.SIGALRM), derr
    out, err = replay.communicate(timeout=60)
    assert replay.returncode in REPLAY_DONE, err
    report = json.loads(got.strip().splitlines()[-1])
    answers, heard = report['answers'], report['heard']

    assert answers['rate 0'] == [False, 'rate must be finite and > 0 (got 0.0)']
    assert answers['rate nan'] == [False, 'rate must be finite and > 0 (got nan)']
    assert answers['rate 4'] == [True, 'rate 4']
    assert answers['seek out'] == [False, 'time 99.0 s is outside the replayed steps '
                                          '(0.000000 s to 1.500000 s)']
    assert answers['pause'][0] is True
    assert answers['play_next'] == [True, 'played step 0/151 (t = 0.000000 s, 5 messages)']
    assert answers['seek'] == [True, 'next: step 100/151 (t = 1.000000 s, 5 messages)']
    assert answers['resume'][0] is True

    # play_next: exactly step 0, on every topic (and the remapped name), then nothing
    assert sorted(heard['play_next']) == sorted([name, 0] for name in names)
    # the seek: /clock jumps to 1.0 s, with no data
    assert heard['seek'] == [[topics.CLOCK.name, 1_000_000_000]]
    # resume: from the step at 1.0 s to the one at 1.5 s, each once, in order per topic
    after = _per_topic(heard['resume'])
    steps = [k * 10_000_000 for k in range(100, 151)]
    assert after == {topics.CLOCK.name: steps[1:], **{name: steps for name in data_topics}}
    assert f'replayed {5 + 51 * 5} messages' in out
    assert '[replay] play_next: played step 0/151' in err
    assert 'Traceback' not in err


@pytest.mark.parametrize('args,fragment', [
    (['{missing}'], 'no such bag directory'),
    (['{bag}', '--topics', '/nope'], 'no topic /nope'),
    (['{bag}', '--start-offset', '99'], 'past the end'),
    (['{bag}', '--rate', '0'], '--rate must be > 0'),
    (['{bag}', '--remap', '/nope:=/x'], '--remap /nope:=/x: no topic /nope is replayed'),
    (['{bag}', '--topics', '/control', '--remap', '/plant/state:=/x'],
     '--remap /plant/state:=/x: no topic /plant/state is replayed (the replay publishes '
     '/control)'),
    (['{bag}', '--remap', '/control'], '--remap /control: expected FROM:=TO'),
    (['{bag}', '--remap', '/control:=/plant/state'],
     '--remap: /control and /plant/state would both be published on /plant/state'),
    (['{bag}', '--until', 'nan'], '--until must be a finite sim time in s (got nan)'),
    (['{bag}', '--start-offset', '1', '--until', '0.5'],
     '--until 0.5 s is before the first step played (t = 1.000000 s)'),
])
def test_bad_input(tmp_path, bag, args, fragment, ros_env):
    """One line naming the option or the file, exit 2, before any node starts."""
    args = [a.format(missing=tmp_path / 'missing', bag=bag) for a in args]
    result = subprocess.run([sys.executable, str(SCRIPT), *args], env=ros_env,
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2
    assert result.stderr.count('\n') == 1 and result.stderr.startswith('replay.py: error: ')
    assert fragment in result.stderr
    assert result.stdout == ''
    if fragment == 'no such bag directory':
        assert str(tmp_path / 'missing') in result.stderr
    elif 'past the end' in fragment or 'no topic /nope' == fragment or 'first step' in fragment:
        assert 'bag.mcap' in result.stderr


def test_help(ros_env):
    result = subprocess.run([sys.executable, str(SCRIPT), '--help'], env=ros_env,
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 0
    for option in ('--wait-for-subscribers', '--start-paused', '--until', '--remap'):
        assert option in result.stdout
