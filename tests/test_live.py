"""The live view: a Foxglove WebSocket server in the recorder (and replay) that serves the
recorded CDR as it is, decimated by sim stamp, through a queue that drops for the viewer.

The pure parts (the endpoint, the options, the decimation, the queue) and the server itself
(:class:`cndsc_runtime.live_view.LiveView`, no ROS) are tested here without nodes; one
lockstep graph run with two viewers serves the end-to-end checks."""

import json
import socket
import subprocess
import sys
import threading
from pathlib import Path

import bagfactory
import pytest
import script_main
from foxglove_client import SUBPROTOCOLS, FoxgloveClient
from numpy.testing import assert_array_equal
from rosbags.typesys import Stores, get_typestore

from cndsc_analysis.bag import RunReader, read_run
from cndsc_core import live, topics
from cndsc_core.live import (
    Decimator,
    Endpoint,
    EndpointError,
    LiveOptionError,
    LiveQueue,
    check_port_free,
    live_settings,
    parse_endpoint,
)
from cndsc_core.timebase import NS_PER_S, stamp_ns_from_cdr
from cndsc_runtime.live_view import LiveError, LiveView
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.inprocess import run_inprocess
from cndsc_tools.orchestration import run_experiment

ROOT = Path(__file__).resolve().parents[1]
LAYOUT = ROOT / 'docs' / 'foxglove_layout.json'
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def free_port():
    """A port nothing listens on now (the OS's pick)."""
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


@pytest.fixture
def busy_port():
    """A port another socket listens on for the test's length."""
    with socket.socket() as holder:
        holder.bind(('127.0.0.1', 0))
        holder.listen()
        yield holder.getsockname()[1]


def msgdef(msgtype):
    """The message definition the recorder's bag carries for ``msgtype``."""
    return TYPESTORE.generate_msgdef(msgtype, ros_version=2)[0]


# --------------------------------------------------------------------------- pure parts


@pytest.mark.parametrize('text, host, port', [
    ('8765', '127.0.0.1', 8765), ('0.0.0.0:9000', '0.0.0.0', 9000),
    ('localhost:1', 'localhost', 1), ('[::1]:65535', '::1', 65535)])
def test_an_endpoint_is_host_and_port_with_localhost_by_default(text, host, port):
    assert parse_endpoint(text) == Endpoint(host, port)


def test_an_ipv6_endpoint_has_its_host_in_brackets():
    assert Endpoint('::1', 8765).url == 'ws://[::1]:8765'
    assert Endpoint('127.0.0.1', 8765).url == 'ws://127.0.0.1:8765'


@pytest.mark.parametrize('text, part', [
    ('0', 'port'), ('65536', 'port'), ('-1', 'port'), ('port', 'port'), ('1.5', 'port'),
    ('host:', 'port'), (':8765', 'host'), ('::1:8765', 'port'), ('[::1]8765', 'port')])
def test_a_bad_endpoint_is_refused_naming_its_part(text, part):
    with pytest.raises(EndpointError) as raised:
        parse_endpoint(text)
    assert raised.value.part == part


def test_a_port_in_use_and_a_host_not_here_are_refused(busy_port):
    with pytest.raises(EndpointError, match=f'port {busy_port} is in use') as raised:
        check_port_free('127.0.0.1', busy_port)
    assert raised.value.part == 'port'
    with pytest.raises(EndpointError, match='not an address of this machine') as raised:
        check_port_free('256.1.1.1', 8765)
    assert raised.value.part == 'host'
    check_port_free('127.0.0.1', free_port())


@pytest.mark.parametrize('options, option, words', [
    (('8765', 0.0, False), '--live-rate', 'must be'),
    (('8765', float('nan'), False), '--live-rate', 'nan'),
    (('8765', 2e9, False), '--live-rate', 'must be'),
    (('99999', None, False), '--live', '1..65535'),
    ((None, 10.0, False), '--live-rate', 'needs --live'),
    ((None, None, True), '--live-wait', 'needs --live')])
def test_each_bad_live_option_is_named(options, option, words):
    with pytest.raises(LiveOptionError) as raised:
        live_settings(*options)
    assert raised.value.option == option
    assert str(raised.value).startswith(f'{option}: ') and words in str(raised.value)


def test_the_options_give_the_recorders_parameters():
    settings = live_settings('0.0.0.0:8765', None, True, check_port=False)
    assert settings.parameters() == {'live_host': '0.0.0.0', 'live_port': 8765,
                                     'live_rate': live.DEFAULT_RATE_HZ, 'live_wait': True}
    assert live_settings(None) is None


def test_decimation_keeps_the_first_message_of_each_period_per_topic():
    decimator = Decimator(50.0)
    stamps = [k * 1_000_000 for k in range(101)]  # 1 kHz, 0.1 s
    kept = [t for t in stamps if decimator.keep('/plant/state', t)]
    assert kept == [0, 20_000_000, 40_000_000, 60_000_000, 80_000_000, 100_000_000]
    # another topic has its own periods; a reference stamped ahead keeps its own stamps
    assert [t for t in stamps[3:] if decimator.keep('/reference', t)] == [
        3_000_000, 20_000_000, 40_000_000, 60_000_000, 80_000_000, 100_000_000]
    # late by a period or less: skipped; further back (a replay that starts over): kept
    assert not decimator.keep('/plant/state', 99_000_000)
    assert not decimator.keep('/plant/state', 80_000_000)
    assert decimator.keep('/plant/state', 0)
    assert decimator.keep('/plant/state', 20_000_000)
    assert Decimator(live.MAX_RATE_HZ).period_ns == 1


def test_the_queue_drops_the_newest_when_full_and_counts_by_topic():
    queue = LiveQueue(capacity=3)
    assert [queue.put(t, n) for n, t in enumerate('aabbc')] == [True, True, True, False, False]
    assert queue.dropped == {'b': 1, 'c': 1}
    assert queue.take() == [('a', 0), ('a', 1), ('b', 2)]
    assert queue.put('c', 5)
    queue.close()
    assert not queue.put('a', 6)
    assert queue.take() == [('c', 5)]
    assert queue.take(timeout=None) == []  # closed: returns at once
    assert queue.dropped == {'b': 1, 'c': 1, 'a': 1}


def test_a_waiting_take_returns_at_the_close():
    queue = LiveQueue()
    taken = []
    reader = threading.Thread(target=lambda: taken.append(queue.take(timeout=None)))
    reader.start()
    queue.close()
    reader.join(10)
    assert not reader.is_alive() and taken == [[]]


# --------------------------------------------------------------------------- the server


def test_the_server_forwards_the_cdr_decimated_with_the_sim_time():
    """No ROS: the view on a free port, a client that offers both subprotocols; the payloads
    arrive as offered, decimated by stamp, each /clock as the server's time."""
    view = LiveView(Endpoint('127.0.0.1', free_port()), rate_hz=100.0)
    try:
        state = view.add_channel(topics.STATE.name, topics.JOINT_STATE,
                                 msgdef(topics.JOINT_STATE))
        clock = view.add_channel(topics.CLOCK.name, topics.CLOCK.type, msgdef(topics.CLOCK.type))
        client = FoxgloveClient(view.endpoint.url)
        assert client.subprotocol == SUBPROTOCOLS[0]
        client.await_channels([topics.STATE.name, topics.CLOCK.name])
        advertised = client.channels[topics.STATE.name]
        assert (advertised['encoding'], advertised['schemaEncoding'],
                advertised['schemaName']) == ('cdr', 'ros2msg', topics.JOINT_STATE)
        assert advertised['schema'] == msgdef(topics.JOINT_STATE)
        client.subscribe([topics.CLOCK.name, topics.STATE.name])
        assert view.wait_for_viewer(30)
        payloads = {}
        for k in range(51):  # 1 kHz, 50 ms
            ns = k * 1_000_000
            payloads[ns] = bagfactory.serialize(bagfactory.joint_state(ns, ['x1'], [0.1 * k]))
            view.offer(clock, bagfactory.serialize(bagfactory.clock(ns)))
            view.offer(state, payloads[ns])
        view.offer(state, b'\x00\x00\x00\x00big-endian')  # no readable stamp: not sent
        kept = [0, 10_000_000, 20_000_000, 30_000_000, 40_000_000, 50_000_000]
        while len(client.messages[topics.STATE.name]) < len(kept) or len(client.times) < 6:
            client._take(client.ws.recv(timeout=30))
        assert client.messages[topics.STATE.name] == [(ns, payloads[ns]) for ns in kept]
        assert client.times == kept
    finally:
        report = view.close()
    assert report['sent'] == {topics.STATE.name: 6, topics.CLOCK.name: 6}
    assert report['dropped'] == {topics.STATE.name: 0, topics.CLOCK.name: 0}
    assert report['unstamped'] == 1 and report['viewers'] == 1


def test_a_viewer_is_a_subscription_to_the_state_where_it_is_served():
    view = LiveView(Endpoint('127.0.0.1', free_port()))
    replay = LiveView(Endpoint('127.0.0.1', free_port()))
    try:
        for name, msgtype in ((topics.CLOCK.name, topics.CLOCK.type),
                              (topics.STATE.name, topics.JOINT_STATE)):
            view.add_channel(name, msgtype, msgdef(msgtype))
        view.subscribed(1, topics.CLOCK.name)
        assert not view.has_viewer()
        view.subscribed(2, topics.STATE.name)
        assert view.has_viewer()
        replay.add_channel(topics.REFERENCE.name, topics.JOINT_STATE, msgdef(topics.JOINT_STATE))
        replay.subscribed(1, topics.REFERENCE.name)  # no /plant/state served: any topic
        assert replay.has_viewer()
    finally:
        assert view.close()['viewers'] == 2
        replay.close()


def test_the_server_refuses_a_port_in_use_and_names_the_part(busy_port):
    with pytest.raises(LiveError, match='in use') as raised:
        LiveView(Endpoint('127.0.0.1', busy_port))
    assert raised.value.part == 'port'
    with pytest.raises(LiveError, match='not an address') as raised:
        LiveView(Endpoint('256.1.1.1', busy_port))
    assert raised.value.part == 'host'


# --------------------------------------------------------------------------- bad input


def test_run_experiment_refuses_a_port_in_use_with_one_line_and_nothing_written(
        busy_port, tmp_path):
    out = tmp_path / 'run'
    result = subprocess.run(
        [sys.executable, str(ROOT / 'scripts' / 'run_experiment.py'), '--example', '1',
         '--controller', 'dsc_pe', '--duration', '0.5', '--out', str(out), '--live',
         f'127.0.0.1:{busy_port}', '--live-wait'],
        capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('run_experiment.py: --live: ')
    assert f'port {busy_port} is in use' in lines[0] and 'Traceback' not in result.stderr
    assert not out.exists()


@pytest.mark.parametrize('script, arguments, words', [
    ('ab_compare', ['--example', '1', '--live', 'PORT'], '--live: ws://127.0.0.1:PORT: port'),
    ('ab_compare', ['--example', '1', '--live-wait'], '--live-wait: needs --live'),
    ('campaign', ['SPEC', '--backend', 'graph', '--workers', '2', '--live', '8765'],
     '--live: one point at a time'),
    ('campaign', ['SPEC', '--live', '8765'], '--live: serves the recorder of a graph run'),
    ('campaign', ['SPEC', '--backend', 'graph', '--workers', '1', '--live', 'PORT'],
     '--live: ws://127.0.0.1:PORT: port'),
    ('replay', ['BAG', '--live', 'PORT'], '--live: ws://127.0.0.1:PORT: port'),
    ('replay', ['BAG', '--live', '8765', '--live-rate', '0'], '--live-rate: must be'),
])
def test_the_other_tools_refuse_bad_live_options_with_one_line(script, arguments, words,
                                                               busy_port, tmp_path, capfd):
    spec = tmp_path / 'spec.yaml'
    spec.write_text('base: {duration: 0.1}\ngrid: {example: [1], controller: [dsc_pe]}\n')
    bagfactory.write_run(tmp_path / 'src', duration=0.1)
    swap = {'PORT': str(busy_port), 'SPEC': str(spec), 'BAG': str(tmp_path / 'src')}
    arguments = [swap.get(a, a) for a in arguments]
    out = tmp_path / 'out'
    if script != 'replay':
        arguments += ['--out', str(out)]
    result = script_main.call(script_main.load(script), arguments, capfd)
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and words.replace('PORT', str(busy_port)) in lines[0], lines
    assert not out.exists()


# --------------------------------------------------------------------------- the layout


def test_the_layout_plots_the_signals_its_labels_name():
    """Each series of docs/foxglove_layout.json reads a recorded topic (or the layout's own
    script output) at the index of the signal its label names, for DSC-PE and DSC-CLASSIC
    on the paper's third-order plants."""
    from cndsc_core.builders import build_controller, build_plant
    from cndsc_runtime import conversion

    layout = json.loads(LAYOUT.read_text())
    script = next(iter(layout['userNodes'].values()))['sourceCode']
    names = {topics.STATE.name: conversion.state_names(3),
             topics.TRUTH.name: conversion.truth_names(3), topics.REFERENCE.name: ['yr'],
             topics.CONTROL.name: ['u'], '/studio_script/commands': ['x_c1', 'x_c2', 'x_c3']}
    laws = [build_controller(kind, build_plant(example)) for kind in ('dsc_pe', 'dsc_classic')
            for example in (1, 2, 3)]
    series = [s for panel in layout['configById'].values() for s in panel['paths']]
    assert len(series) >= 12
    for entry in series:
        path, _, index = entry['value'].rstrip(']').rpartition('[')
        topic, _, field = path.rpartition('.')
        assert field in ('position', 'effort', 'x_c'), entry
        if topic == topics.DIAGNOSTICS.name:
            for law in laws:
                assert law.diagnostic_names[int(index)] == entry['label'], entry
        else:
            assert names[topic][int(index)] == entry['label'], entry
        assert topic in script or topic != '/studio_script/commands'
    assert 'export const output = "/studio_script/commands"' in script
    plotted = {entry['label'] for entry in series}
    assert {'x1', 'yr', 'e1', 'u', 'x2', 'x_c2', 'x3', 'x_c3', 'w_norm1', 'w_norm2', 'w_norm3',
            'f1', 'f_hat1', 'f2', 'f_hat2', 'f3', 'f_hat3'} <= plotted
    panels = json.dumps(layout['layout'])
    assert all(panel in panels for panel in layout['configById'])


# --------------------------------------------------------------------------- the graph


@pytest.mark.graph
def test_a_live_run_serves_the_bags_cdr_and_a_silent_viewer_changes_nothing(tmp_path):
    """One lockstep run with --live-wait and two viewers: one reads nothing after it
    subscribed (everything but /plant/state), the other subscribes to /plant/state, which
    opens step 0, and reads all. The second receives the bag's /plant/state payloads bit for
    bit at the decimated stamps, with the sim time; the run equals the in-process loop bit
    for bit, and its summary counts what the view sent and dropped."""
    rate = 100.0  # every 10th step of 1 kHz
    url = f'ws://127.0.0.1:{free_port()}'
    spec = ExperimentSpec(example=1, controller='dsc_pe', duration=1.0, out=tmp_path / 'run',
                          composed=True, live=url.removeprefix('ws://'), live_rate=rate,
                          live_wait=True)
    silent_subscribed, run_over = threading.Event(), threading.Event()
    viewers, errors = {}, []

    def silent():
        client = FoxgloveClient(url)
        others = [t.name for t in topics.RECORDED_TOPICS if t.name != topics.STATE.name]
        client.await_channels(others)
        client.subscribe(others)
        silent_subscribed.set()
        run_over.wait(300)  # reads nothing more: the server's backlog for it fills
        client.drop()

    def reader():
        client = FoxgloveClient(url)
        viewers['reader'] = client
        client.await_channels([topics.STATE.name])
        silent_subscribed.wait(60)
        client.subscribe([topics.STATE.name])
        client.read_until_closed()

    def guarded(target):
        def run():
            try:
                target()
            except Exception as error:  # reported by the test, not lost in the thread
                errors.append(error)
        return threading.Thread(target=run, daemon=True)
    threads = [guarded(silent), guarded(reader)]
    for thread in threads:
        thread.start()
    try:
        with open('/dev/null', 'w') as quiet:
            summary = run_experiment(spec, progress=quiet)
    finally:
        run_over.set()
        for thread in threads:
            thread.join(60)
    assert not errors, errors

    period = round(NS_PER_S / rate)
    with RunReader(spec.out / 'bag') as bag:
        recorded = [(stamp_ns_from_cdr(m.data), bytes(m.data))
                    for m in bag.raw([topics.STATE.name])]
    expected = [(stamp, data) for stamp, data in recorded if stamp % period == 0]
    assert len(expected) == 101
    assert viewers['reader'].messages[topics.STATE.name] == expected
    assert viewers['reader'].times == [stamp for stamp, _ in expected]  # /clock every step

    run = read_run(spec.out / 'bag')
    loop = run_inprocess(ExperimentSpec(example=1, controller='dsc_pe', duration=1.0,
                                        out=tmp_path / 'unused')).loop
    assert_array_equal(run.state.position, loop.x)
    assert_array_equal(run.control['u'], loop.u)
    assert summary['status'] == 'completed'
    view = summary['live']
    assert view['active'] and view['url'] == url and view['wait'] and view['viewers'] == 2
    assert view['sent'] == {t.name: 101 for t in topics.RECORDED_TOPICS}
    assert view['dropped'] == {t.name: 0 for t in topics.RECORDED_TOPICS}

