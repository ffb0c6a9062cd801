"""Across hosts: the controller in one network namespace, plant, reference and
recorder in another, a veth pair between them, Fast DDS over UDPv4 on the link.

The namespaces, the veth pair and any netem qdisc are made by the ``link`` fixture and
removed at its end, also on failure (tests/netns.py). Bad --prefix / --peers / --discovery
values are checked without namespaces (fast tier).
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from netns import Link, LinkUnavailable
from numpy.testing import assert_array_equal
from test_realtime_load import assert_ended_by_load

from cndsc_analysis.bag import read_run
from cndsc_tools.hosts import Network

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'run_experiment.py'
STREAMS = ('state', 'truth', 'reference', 'control', 'diagnostics')
#: Steps of each run (1 s at 1 kHz): N + 1 states.
STEPS = 1000
#: Streams that cross the link every step, each way (a -> b: /plant/state, /reference, /clock
#: to the controller; b -> a: /control to plant and recorder, diagnostics): a packet lower
#: bound per step and direction that shared memory would never reach.
CROSSING_PER_STEP = 2
#: Real-time runs step at this rate [Hz]: half of 1 kHz leaves a loaded machine slack
#: (docs/robot.md), and DSC-PE takes dt <= 2.5 ms.
REALTIME_RATE_HZ = 500
#: The netem delay [ms] on the controller's egress: one period at REALTIME_RATE_HZ.
NETEM_DELAY_MS = 2


def run(out, *arguments, env=None, duration=1.0, wait=True):
    """run_experiment.py for example 1, DSC-PE; the CompletedProcess, or with ``wait=False``
    the Popen (stdout and stderr to files beside ``out``)."""
    command = [sys.executable, str(SCRIPT), '--example', '1', '--controller', 'dsc_pe',
               '--duration', str(duration), '--out', str(out), *map(str, arguments)]
    if wait:
        return subprocess.run(command, capture_output=True, text=True, timeout=180, env=env)
    with open(f'{out}.stdout', 'w') as stdout, open(f'{out}.stderr', 'w') as stderr:
        return subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=stdout,
                                stderr=stderr, env=env)


def streams(out):
    bag = read_run(Path(out) / 'bag')
    return {name: getattr(bag, name) for name in STREAMS}


def assert_same_streams(out, reference_out):
    ours, theirs = streams(out), streams(reference_out)
    for name in STREAMS:
        for field in ('stamp_ns', 'position', 'velocity', 'effort'):
            assert_array_equal(getattr(ours[name], field), getattr(theirs[name], field),
                               err_msg=f'{out}: {name}.{field} differs from {reference_out}')
    assert len(ours['state']) == STEPS + 1


def summary(out):
    return json.loads((Path(out) / 'summary.json').read_text())


def across(link, *arguments, peers=True):
    """Options of a run with the controller in b, the rest in a: static peers both ends, or
    (``peers=False``) discovery by multicast on the subnet."""
    prefixes = [f'{role}={link.prefix(link.a)}' for role in ('plant', 'reference', 'recorder')]
    # setsid -w forks and passes no signal on, as ssh does: the stop goes by stdin.
    prefixes.append(f'controller={link.prefix(link.b)} setsid -w')
    discovery = ['--peers', f'{link.a_ip},{link.b_ip}'] if peers else ['--discovery', 'subnet']
    return [*(a for p in prefixes for a in ('--prefix', p)), *discovery, *arguments]


@pytest.fixture(scope='module')
def link():
    """The two namespaces and their veth pair, removed at the end (even on failure)."""
    made = Link()
    try:
        made.create()
    except LinkUnavailable as reason:
        made.remove()
        pytest.skip(f'network namespaces unavailable here: {reason}')
    except BaseException:
        made.remove()
        raise
    try:
        yield made
    finally:
        made.remove()


@pytest.fixture(scope='module')
def localhost_run(tmp_path_factory):
    """The localhost reference run, with a prefix that passes no signal on (its nodes are
    stopped through stdin, the way a prefix like ssh needs)."""
    out = tmp_path_factory.mktemp('localhost') / 'run'
    result = run(out, '--prefix', 'controller=setsid -w', '--prefix', 'plant=setsid -w')
    return out, result


# --------------------------------------------------------------------------- options


@pytest.mark.parametrize('arguments, message', [
    (['--prefix', 'robot=ssh robot'], "--prefix: 'robot=ssh robot': expected ROLE=CMD"),
    (['--prefix', 'controller='], '--prefix: controller: empty command'),
    (['--prefix', 'controller=no-such-prefix-cmd x'],
     '--prefix: controller: no-such-prefix-cmd: command not found'),
    (['--peers', '10.0.0.1,10.0.0.300'], "--peers: '10.0.0.300' is not an IPv4 address"),
    (['--discovery', 'everywhere'], "--discovery: must be one of localhost, subnet"),
])
def test_bad_network_options_exit_2_with_one_line(arguments, message, tmp_path):
    result = run(tmp_path / 'run', *arguments)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], result.stderr
    assert not (tmp_path / 'run').exists()


def test_network_environment():
    base = {'ROS_DOMAIN_ID': '7', 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
    local = Network.from_options().environment(base)
    assert local == base  # no peers: localhost discovery, the default profile
    remote = Network.from_options(['controller=ip netns exec hostb'], '10.1.0.1, 10.1.0.2',
                                  'subnet')
    env = remote.environment(base)
    assert env['ROS_STATIC_PEERS'] == '10.1.0.1;10.1.0.2'
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    assert env['CNDSC_FASTDDS_TRANSPORT'] == 'udp'
    assert remote.command('controller', ['python']) == ['ip', 'netns', 'exec', 'hostb',
                                                        'python']
    assert remote.command('plant', ['python']) == ['python']


def test_udp_profile_is_chosen_for_a_run_across_hosts(monkeypatch):
    from cndsc_runtime import dds
    for variable in dds.PROFILE_VARIABLES:
        monkeypatch.delenv(variable, raising=False)
    monkeypatch.setenv('CNDSC_FASTDDS_TRANSPORT', 'udp')
    dds.use_fastdds_profile()
    chosen = Path(os.environ[dds.PROFILE_VARIABLES[0]])
    assert chosen == dds.FASTDDS_UDP_PROFILE
    text = chosen.read_text()
    assert '<useBuiltinTransports>false</useBuiltinTransports>' in text
    assert '<type>UDPv4</type>' in text and 'SHM' not in text


# --------------------------------------------------------------------------- graph


@pytest.mark.graph
def test_a_prefix_that_passes_no_signal_still_stops_cleanly(localhost_run):
    out, result = localhost_run
    assert result.returncode == 0, result.stderr
    counts = summary(out)['topics']
    assert all(c['published'] == c['recorded'] == STEPS + 1 for c in counts.values()), counts


@pytest.mark.graph
def test_lockstep_across_the_link_equals_localhost(link, localhost_run, tmp_path):
    """Two runs at once over the veth, each on its own leased domain: both record exactly
    the localhost run's streams (they never hear each other), and the samples crossed the
    veth, not /dev/shm."""
    reference_out, reference = localhost_run
    assert reference.returncode == 0, reference.stderr
    received, sent = link.packets()
    outs = [tmp_path / f'run{i}' for i in range(2)]
    processes = [run(out, *across(link), wait=False) for out in outs]
    codes = [process.wait(180) for process in processes]
    received, sent = (now - before for now, before in zip(link.packets(), (received, sent)))
    for out, code in zip(outs, codes):
        assert code == 0, Path(f'{out}.stderr').read_text()
        assert f"ROS_STATIC_PEERS='{link.a_ip};{link.b_ip}'" in Path(f'{out}.stdout').read_text()
        assert_same_streams(out, reference_out)
        assert summary(out)['network']['fastdds_profile'] == 'udpv4'
    assert summary(outs[0])['domain_id'] != summary(outs[1])['domain_id']
    crossing = len(outs) * CROSSING_PER_STEP * (STEPS + 1)
    print(f'veth ({link.a} side): {received} packets received, {sent} sent; '
          + ', '.join(f'{summary(o)["steps_per_s"]:.0f} steps/s' for o in outs)
          + f' (localhost {summary(reference_out)["steps_per_s"]:.0f})')
    assert received >= crossing and sent >= crossing, (received, sent)


@pytest.mark.graph
def test_realtime_across_the_link_reports_its_latency(link, tmp_path):
    """Real time, the participants found by subnet discovery (multicast on the veth)."""
    out = tmp_path / 'rt'
    # The watchdog at 10 ms (5 periods at 500 Hz): a load stops the run before example 1
    # diverges (from a constant delay of 20 ms at 500 Hz).
    result = run(out, *across(link, '--mode', 'realtime', '--rate', REALTIME_RATE_HZ,
                              '--control-timeout-steps', '5', peers=False))
    stats = summary(out)
    if result.returncode == 0:
        assert 'latency p50 / p99 / max' in result.stdout
    else:  # a loaded machine may end it early; the statistics so far are reported the same
        assert result.returncode == 1, result.stderr
        assert_ended_by_load(stats['fault'])
    assert stats['network']['discovery'] == 'subnet' and not stats['network']['peers']
    print(f'real time over the veth: latency p50 / p99 / max {stats["latency_p50_us"]:.0f} / '
          f'{stats["latency_p99_us"]:.0f} / {stats["latency_max_us"]:.0f} us, fresh '
          f'{100 * stats["fresh_control_ratio"]:.2f} %')
    assert 0 < stats['latency_p50_us'] <= stats['latency_p99_us'] <= stats['latency_max_us']


def netem_or_skip(link):
    """Skip where the kernel has no netem; else leave the link without a delay."""
    refused = link.add_netem_delay(NETEM_DELAY_MS)
    if refused:
        pytest.skip(f'kernel lacks sch_netem: {refused}')
    link.remove_netem()


@pytest.mark.graph
def test_netem_delay_keeps_lockstep(link, request, tmp_path):
    """With netem delaying the controller's egress, lockstep records the same streams, only
    slower."""
    netem_or_skip(link)
    reference_out, reference = request.getfixturevalue('localhost_run')
    assert reference.returncode == 0, reference.stderr
    assert not link.add_netem_delay(NETEM_DELAY_MS)
    try:
        lockstep = tmp_path / 'lockstep_delayed'
        result = run(lockstep, *across(link))
        assert result.returncode == 0, result.stderr
    finally:
        link.remove_netem()
    assert_same_streams(lockstep, reference_out)


@pytest.mark.graph
@pytest.mark.perf
def test_netem_delay_raises_realtime_latency(link, tmp_path):
    """With netem delaying the controller's egress, real-time latency rises by about the
    delay."""
    netem_or_skip(link)
    before = tmp_path / 'rt_before'
    result = run(before, *across(link, '--mode', 'realtime', '--rate', REALTIME_RATE_HZ))
    assert result.returncode == 0, result.stderr
    assert not link.add_netem_delay(NETEM_DELAY_MS)
    try:
        delayed = tmp_path / 'rt_delayed'
        result = run(delayed, *across(link, '--mode', 'realtime', '--rate', REALTIME_RATE_HZ))
        assert result.returncode == 0, result.stderr
    finally:
        link.remove_netem()
    rise_us = summary(delayed)['latency_p50_us'] - summary(before)['latency_p50_us']
    print(f'netem {NETEM_DELAY_MS} ms: latency p50 rose by {rise_us:.0f} us')
    assert rise_us >= 0.5 * NETEM_DELAY_MS * 1000, rise_us  # the delay is on the link


def node_pid(orchestrator, module, timeout=60.0):
    """Pid of the node process running ``module`` below ``orchestrator`` (any depth)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        pending = [orchestrator]
        while pending:
            pid = pending.pop()
            try:
                args = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
                children = Path(f'/proc/{pid}/task/{pid}/children').read_text().split()
            except OSError:
                continue
            if module.encode() in args and args[0] != b'setsid':
                return pid
            pending += map(int, children)
        time.sleep(0.1)
    raise AssertionError(f'no {module} process below {orchestrator}')


def shared_memory(link):
    """Namespace -> the Fast DDS shared-memory segments its processes have mapped."""
    mapped = {}
    for namespace, pid in link_processes(link):
        try:
            maps = Path(f'/proc/{pid}/maps').read_text().splitlines()
        except OSError:
            continue
        mapped.setdefault(namespace, set()).update(
            line.split()[-1] for line in maps if '/dev/shm/fastrtps_' in line)
    return mapped


@pytest.mark.graph
def test_a_node_dying_on_the_other_host_stops_the_run(link, tmp_path):
    """Mid-run, no Fast DDS shared-memory segment is mapped on both sides of the link (rmw
    adds shared memory back for localhost discovery, used within a host only); then the
    controller is killed in its namespace."""
    out = tmp_path / 'killed'
    process = run(out, *across(link), duration=120.0, wait=False)
    try:
        controller = node_pid(process.pid, 'cndsc_controller.controller_node')
        # Well into the run: the recorder has its first MCAP chunk (1 MiB) on disk.
        while process.poll() is None and not any(
                bag.stat().st_size >= 1 << 20 for bag in (out / 'bag').glob('*.mcap')):
            time.sleep(0.1)
        assert process.poll() is None, Path(f'{out}.stderr').read_text()
        mapped = shared_memory(link)
        in_a, in_b = mapped.get(link.a, set()), mapped.get(link.b, set())
        print(f'Fast DDS shared memory mapped: {len(in_a)} segments in {link.a}, {len(in_b)} '
              f'in {link.b}, {len(in_a & in_b)} in both')
        assert in_a and in_b and not in_a & in_b, mapped
        os.kill(controller, signal.SIGKILL)
        code = process.wait(30)
    finally:
        if process.poll() is None:
            process.kill()
    stderr = Path(f'{out}.stderr').read_text()
    assert code == 1, stderr
    assert 'dsc_pe stopped before the run completed' in stderr, stderr
    assert not list(link_processes(link)), 'a node outlived the run'


def link_processes(link):
    """(namespace, pid) of the processes running in the link's namespaces."""
    for namespace in (link.a, link.b):
        listed = subprocess.run(['ip', 'netns', 'pids', namespace], capture_output=True,
                                text=True, timeout=30).stdout.split()
        yield from ((namespace, int(pid)) for pid in listed)
