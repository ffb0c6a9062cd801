"""Several controllers in one run on the node graph: a scheduled switch, shadows and a blend
equal the in-process bank bit for bit (separate processes and composed); a shadow's commands
equal an open-loop re-evaluation; a live switch from a client lands on the step it asked for;
the fallback takes over the step the active law fails on; a killed shadow does not stop the
run; a stray publisher of /control is refused and named.

Real processes over DDS: run_experiment.py and reevaluate.py as subprocesses, rclpy clients
and a stray node in the run's domain. Gates are plugins that block on a FIFO the test writes.
"""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from test_realtime_load import assert_ended_by_load

from cndsc_analysis.bag import RunReader
from cndsc_core import topics
from cndsc_core.simulate import simulate_sampled
from cndsc_core.switching import read_notice
from cndsc_runtime.conversion import frame_id_of, joint_state_values
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.inprocess import build_loop
from cndsc_tools.supervision import DomainLease, ros_environment

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'run_experiment.py'

#: A proportional law that blocks at step STEP until a line comes on the FIFO named by
#: CNDSC_TEST_GATE: a test holds the run there.
GATE = textwrap.dedent('''
    import os
    class Gate:
        def __init__(self, order):
            self.k = 0
        def step(self, t, x, y_r, dy_r, dt):
            if self.k == {step}:
                with open(os.environ['CNDSC_TEST_GATE']) as fifo:
                    fifo.readline()
            self.k += 1
            return -10.0 * (x[0] - y_r)
''')
#: DSC-classic with example 1's preset, blocking at step STEP as :data:`GATE` does.
GATED_CLASSIC = textwrap.dedent('''
    import os
    from cndsc_core import registry
    from cndsc_tools.presets import preset_path, read_params_file
    class GatedClassic:
        def __init__(self, order):
            preset = read_params_file(preset_path('cndsc_controller', 'example1.yaml'))
            self.law = registry.create('dsc_classic', order, **preset.sections['dsc_classic'])
            self.k = 0
        def step(self, t, x, y_r, dy_r, dt):
            if self.k == {step}:
                with open(os.environ['CNDSC_TEST_GATE']) as fifo:
                    fifo.readline()
            self.k += 1
            return self.law.step(t, x, y_r, dy_r, dt)[0]
''')
#: A law that fails at step 300: it raises, or its process kills itself.
FAILING = textwrap.dedent('''
    import os, signal, threading
    from cndsc_core import registry
    from cndsc_tools.presets import preset_path, read_params_file
    class Raises:
        def __init__(self, order):
            preset = read_params_file(preset_path('cndsc_controller', 'example1.yaml'))
            self.law = registry.create('dsc_classic', order, **preset.sections['dsc_classic'])
            self.k = 0
        def step(self, t, x, y_r, dy_r, dt):
            self.k += 1
            if self.k > 300:
                raise RuntimeError('the plugin broke')
            return self.law.step(t, x, y_r, dy_r, dt)[0]
    class Stalls(Raises):
        def step(self, t, x, y_r, dy_r, dt):
            # The fault itself: step blocks 3 s (a law stuck in a call), so its control goes
            # stale. Blocked, not spinning: a spin at SCHED_FIFO 80 takes a core from all the
            # rest, the recorder's DDS threads too, which then lose messages (a counted loss).
            if self.k == 300:
                threading.Event().wait(3.0)
            return super().step(t, x, y_r, dy_r, dt)
    class Dies(Raises):
        def step(self, t, x, y_r, dy_r, dt):
            if self.k == 300:
                os.kill(os.getpid(), signal.SIGKILL)
            return super().step(t, x, y_r, dy_r, dt)
''')
#: An rclpy client: it calls what argv[1] (a JSON list of calls) says and prints each answer
#: as a JSON line. ['list', NAMES] asks the manager, then the lifecycle state of NAMES (not
#: of a gated controller: the gate may be holding its executor); ['diagnostics', NAME, TEXT]
#: waits for a /diagnostics status of node NAME whose message contains TEXT; ['release']
#: writes a line on the FIFO of argv[2].
CLIENT = textwrap.dedent('''
    import json, sys, time
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from cndsc_interfaces.srv import ListControllers, SwitchController
    from lifecycle_msgs.srv import GetState
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('cndsc_test_client')
    node.create_subscription(JointState, '/plant/state', lambda m: None, 10)
    def call(kind, name, request):
        client = node.create_client(kind, name)
        assert client.wait_for_service(timeout_sec=120.0), name
        future = client.call_async(request)
        rclpy.spin_until_future_complete(node, future, timeout_sec=60.0)
        return future.result()
    for what in json.loads(sys.argv[1]):
        if what[0] == 'switch':
            r = call(SwitchController, '/controller_manager/switch_controller',
                     SwitchController.Request(activate=what[1], deactivate=what[2],
                                              strictness=2, at_step=what[3]))
            print(json.dumps(['switch', r.ok, r.reason, r.step]), flush=True)
        elif what[0] == 'list':
            r = call(ListControllers, '/controller_manager/list_controllers',
                     ListControllers.Request())
            states = {n: call(GetState, f'/{n}/get_state', GetState.Request())
                      .current_state.label for n in what[1]}
            print(json.dumps(['list', list(zip(r.names, r.specs, r.states, r.roles)), states]),
                  flush=True)
        elif what[0] == 'diagnostics':
            seen = []
            def on_report(message):
                seen.extend((s.name, s.message, {v.key: v.value for v in s.values})
                            for s in message.status)
            node.create_subscription(DiagnosticArray, '/diagnostics', on_report, 10)
            deadline = time.monotonic() + 300.0  # at most, against a run that failed
            while not any(n.endswith(what[1]) and what[2] in m for n, m, _ in seen):
                assert time.monotonic() < deadline, f'no {what[2]!r} from {what[1]}: {seen[-3:]}'
                rclpy.spin_once(node, timeout_sec=1.0)
            print(json.dumps(['diagnostics', next(s for s in seen if what[2] in s[1])]),
                  flush=True)
        elif what[0] == 'release':
            with open(sys.argv[2], 'w') as fifo:
                fifo.write('go\\n')
            print(json.dumps(['released']), flush=True)
''')


def run(out, *arguments, controller='dsc_classic', duration=1.0, env=None):
    return subprocess.run([sys.executable, str(SCRIPT), '--example', '1', '--controller',
                           controller, '--duration', str(duration), '--out', str(out),
                           *arguments], capture_output=True, text=True, env=env, timeout=600)


def recorded(out):
    """Topic -> [(stamp ns, frame_id, values), ...] of the run's bag, in arrival order."""
    streams = {}
    with RunReader(Path(out) / 'bag') as reader:
        for record in reader.raw():
            data = bytes(record.data)
            if record.msgtype == 'sensor_msgs/msg/JointState':
                ns, position, _, effort = joint_state_values(data)
                streams.setdefault(record.topic, []).append(
                    (ns, frame_id_of(data), effort or position))
    return streams


def effort_of(messages):
    """u by step (the stamps must be 0, dt, 2 dt, ... in order)."""
    return np.array([values[0] for _, _, values in messages])


def bank_answers(bank, name):
    us = np.array(bank.answers[name][0])
    return us[~np.isnan(us)]


@pytest.fixture
def domain():
    """A leased domain: the test starts its own processes in it, then releases it for the
    run (``--domain-id``), which leases it again."""
    lease = DomainLease()
    try:
        yield lease
    finally:
        lease.release()


@pytest.fixture
def gate(tmp_path):
    fifo = tmp_path / 'gate.fifo'
    os.mkfifo(fifo)
    return fifo


@pytest.mark.parametrize('layout', ['separate', 'composed'])
def test_a_schedule_with_shadows_equals_the_in_process_bank_bit_for_bit(layout, tmp_path):
    """Separate processes: a switch with transfer none, a shadow re-evaluated open loop;
    composed: a blend."""
    options = dict(standby=('dsc_pe',), shadows=('spy=dsc_pe',), switches=('0.5=dsc_pe',),
                   transfer='none' if layout == 'separate' else 'blend:0.05')
    arguments = ['--standby', 'dsc_pe', '--shadow', 'spy=dsc_pe', '--switch', '0.5=dsc_pe',
                 '--transfer', options['transfer']]
    if layout == 'composed':
        arguments.append('--composed')
    result = run(tmp_path / 'run', *arguments)
    assert result.returncode == 0, result.stderr
    loop, bank = simulated(tmp_path, options)
    streams = recorded(tmp_path / 'run')
    control = streams[topics.CONTROL.name]
    assert [ns for ns, _, _ in control] == [k * 1_000_000 for k in range(1001)]
    # /control is the commanding law's u; the plant applied the loop's (a blend's mix).
    np.testing.assert_array_equal(effort_of(control)[:500], loop.u[:500])
    if layout == 'separate':
        np.testing.assert_array_equal(effort_of(control), loop.u)
    else:
        np.testing.assert_array_equal(effort_of(control)[550:], loop.u[550:])
    ramp = ['dsc_classic>dsc_pe'] * 50 if layout == 'composed' else []
    commanding = [frame for _, frame, _ in control]  # during a ramp, the outgoing law
    assert commanding == ['dsc_classic'] * (500 + len(ramp)) + ['dsc_pe'] * (501 - len(ramp))
    tokens = [frame for _, frame, _ in streams[topics.STATE.name]]
    assert tokens == ['dsc_classic'] * 500 + ramp + ['dsc_pe'] * (501 - len(ramp))
    spy = streams['/shadow/spy/control']
    assert len(spy) == 1001 and topics.DIAGNOSTICS.name not in streams
    np.testing.assert_array_equal(effort_of(spy), bank_answers(bank, 'spy'))
    np.testing.assert_array_equal(effort_of(streams['/shadow/dsc_pe/control']),
                                  bank_answers(bank, 'dsc_pe'))
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    switch, = summary['controllers']['switches']
    assert (switch['step'], switch['from'], switch['to'], switch['cause']) == (
        500, 'dsc_classic', 'dsc_pe', 'scheduled')
    assert switch['bump'] == abs(effort_of(control)[500] - effort_of(control)[499])
    assert summary['controllers']['members']['spy']['answered_steps'] == 1001
    assert summary['controllers']['members']['spy']['stale_steps'] == 0
    if layout == 'composed':
        return
    # The shadow is an open-loop re-evaluation done live: reevaluate.py gives its commands.
    reevaluated = subprocess.run(
        [sys.executable, str(ROOT / 'scripts' / 'reevaluate.py'), str(tmp_path / 'run'),
         '--controller', 'dsc_pe', '--out', str(tmp_path / 'reeval'), '--quiet'],
        capture_output=True, text=True, timeout=600)
    assert reevaluated.returncode == 0, reevaluated.stderr
    again = recorded(tmp_path / 'reeval')[topics.CONTROL.name]
    assert [ns for ns, _, _ in again] == [ns for ns, _, _ in spy]
    np.testing.assert_array_equal(effort_of(again), effort_of(spy))


def simulated(tmp_path, options):
    """The in-process loop of the run and its bank, after the loop."""
    spec = ExperimentSpec(example=1, controller='dsc_classic', duration=1.0,
                          out=tmp_path / 'unused', **options)
    built = build_loop(spec)
    loop = simulate_sampled(built['plant'], built['controller'], built['reference'], 1.0,
                            built['dt'], built['x0'], built['substeps'])
    return loop, built['controller']


@pytest.fixture
def client(tmp_path):
    """Start the rclpy client (:data:`CLIENT`) with its calls; ended by PID after the test
    if it is still up (a run that failed)."""
    started = []

    def start(env, calls, fifo):
        script = tmp_path / 'client.py'
        script.write_text(CLIENT)
        started.append(subprocess.Popen(
            [sys.executable, str(script), json.dumps(calls), str(fifo)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env))
        return started[-1]
    yield start
    for process in started:
        if process.poll() is None:
            process.kill()
            process.wait()


def answers(process):
    """The client's JSON lines, once it has ended (killed if it has not within 600 s)."""
    try:
        out, err = process.communicate(timeout=600)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    assert process.returncode == 0, err
    return [json.loads(line) for line in out.splitlines()]


def test_a_live_switch_lands_on_its_step_and_the_states_match_the_roles(tmp_path, gate,
                                                                         domain, client):
    law = tmp_path / 'gate.py'
    law.write_text(GATE.format(step=300))
    env = {**ros_environment(domain.domain_id), 'CNDSC_TEST_GATE': str(gate)}
    caller = client(env, [['switch', ['nobody'], [], 700],
                          ['switch', ['dsc_pe'], ['gate'], 700],
                          ['list', ['dsc_pe', 'dsc_classic']], ['release']], gate)
    domain.release()
    result = run(tmp_path / 'run', '--standby', 'dsc_pe', '--shadow', 'dsc_classic',
                 '--step-timeout', '300', '--wait-for-subscribers', '1',
                 '--domain-id', env['ROS_DOMAIN_ID'], controller=f'{law}:Gate', env=env)
    assert result.returncode == 0, result.stderr
    refused, accepted, listed, released = answers(caller)
    assert refused[:2] == ['switch', False] and "no controller named 'nobody'" in refused[2]
    assert accepted == ['switch', True, '', 700]
    rows, states = listed[1], listed[2]
    assert rows == [['gate', f'{law}:Gate', 'active', 'active'],
                    ['dsc_pe', 'dsc_pe', 'inactive', 'standby'],
                    ['dsc_classic', 'dsc_classic', 'active', 'shadow']]
    assert states == {name: state for name, _, state, _ in rows[1:]}
    assert released == ['released']
    control = recorded(tmp_path / 'run')[topics.CONTROL.name]
    frames = [frame for _, frame, _ in control]
    assert set(frames[:700]) == {'gate'} and set(frames[700:]) == {'dsc_pe'}
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    assert [(s['step'], s['cause']) for s in summary['controllers']['switches']] == [
        (700, 'requested')]


def test_the_fallback_takes_over_the_step_the_law_fails_on(tmp_path, gate, domain, client):
    laws = tmp_path / 'laws.py'
    laws.write_text(FAILING)
    fallback = tmp_path / 'gated.py'
    fallback.write_text(GATED_CLASSIC.format(step=600))  # held until /diagnostics said it
    env = {**ros_environment(domain.domain_id), 'CNDSC_TEST_GATE': str(gate)}
    caller = client(env, [['diagnostics', 'plant', 'took over'], ['release']], gate)
    domain.release()
    result = run(tmp_path / 'run', '--fallback', f'{fallback}:GatedClassic',
                 '--wait-for-subscribers',
                 '1', '--step-timeout', '300', '--domain-id', env['ROS_DOMAIN_ID'],
                 controller=f'{laws}:Raises', env=env)
    assert result.returncode == 0, result.stderr
    (_, (name, message, values)), released = answers(caller)
    assert message == 'fallback gated_classic took over from raises at step 300'
    assert 'RuntimeError: the plugin broke' in values['fail_over_step_300']
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    switch, = summary['controllers']['switches']
    assert (switch['step'], switch['from'], switch['to']) == (300, 'raises', 'gated_classic')
    assert 'RuntimeError: the plugin broke' in switch['cause']
    assert summary['controllers']['failures'][0]['step'] == 300
    control = recorded(tmp_path / 'run')[topics.CONTROL.name]
    assert [ns for ns, _, _ in control] == [k * 1_000_000 for k in range(1001)]
    assert {frame for _, frame, _ in control[300:]} == {'gated_classic'}
    assert 'raises → gated_classic (fault: RuntimeError' in result.stdout


def test_a_killed_shadow_does_not_stop_the_run(tmp_path):
    laws = tmp_path / 'laws.py'
    laws.write_text(FAILING)
    result = run(tmp_path / 'run', '--shadow', f'{laws}:Dies', duration=2.0)
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    lost = summary['controllers']['lost']
    assert [entry['name'] for entry in lost] == ['dies'] and lost[0]['exit_code'] == -9
    streams = recorded(tmp_path / 'run')
    assert len(streams[topics.CONTROL.name]) == 2001
    assert len(streams['/shadow/dies/control']) == 300
    assert '/shadow/dies/control' not in summary['topics']


def test_in_real_time_the_fallback_takes_over_a_stale_control(tmp_path):
    # The watchdog at its default, 10 periods (10 ms at 1 kHz): the law's 3 s stall goes
    # stale past it. On a loaded machine late controls may go stale first; the hand-over is
    # the same. Should the fallback's controls go stale too, the run stops by the watchdog
    # (a divergence only inside the take-over's few periods of grace: assert_ended_by_load).
    laws = tmp_path / 'laws.py'
    laws.write_text(FAILING)
    result = run(tmp_path / 'run', '--mode', 'realtime', '--fallback', 'dsc_classic',
                 controller=f'{laws}:Stalls', duration=2.0)
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    if result.returncode != 0:  # a failed run's summary keeps the switches up to the fault
        assert result.returncode == 1 and summary['status'] == 'failed', result.stderr
        assert_ended_by_load(summary['fault'])
    switches = [(switch['from'], switch['to'], switch['step'], switch['cause'])
                for switch in summary['controllers']['switches']]
    assert switches, summary.get('fault')  # a stale control of the law hands over
    # The plant's notices in the bag say the same.
    notices = recorded(tmp_path / 'run').get(topics.FAILURE.name, [])
    assert [(*read_notice(frame_id)[:2], ns // 1_000_000, read_notice(frame_id)[2])
            for ns, frame_id, _ in notices] == switches
    failed, to, step, cause = switches[0]
    assert (failed, to) == ('stalls', 'dsc_classic')
    # The clock starts on u_0: no control is stale before step 11 (11 periods old > 10). On
    # an idle machine the stall, from the law's 300th answer on, makes it step 311 or later.
    assert cause.startswith('stale control: step ') and step >= 11, switches


STRAY = textwrap.dedent('''
    import rclpy
    from sensor_msgs.msg import JointState
    rclpy.init()
    node = rclpy.create_node('stray')
    publisher = node.create_publisher(JointState, '/control', 10)
    def answer(state):
        publisher.publish(JointState(header=state.header, name=['u'], effort=[0.0]))
    node.create_subscription(JointState, '/plant/state', answer, 10)
    print('up', flush=True)
    rclpy.spin(node)
''')


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_an_outside_publisher_on_control_is_refused_and_named(mode, tmp_path, domain):
    script = tmp_path / 'stray.py'
    script.write_text(STRAY)
    env = ros_environment(domain.domain_id)
    stray = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert stray.stdout.readline() == 'up\n'
        domain.release()
        # The stray subscribes /plant/state: the run starts once the graph knows it.
        result = run(tmp_path / 'run', '--mode', mode, '--wait-for-subscribers', '1',
                     '--domain-id', env['ROS_DOMAIN_ID'], env=env, duration=2.0)
    finally:
        stray.kill()
        stray.communicate(timeout=30)
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    if mode == 'lockstep':
        assert result.returncode == 1
        assert ('/control refused: node /stray publishes it and is not a controller of the '
                'run (dsc_classic)') in result.stderr, result.stderr
        assert summary['status'] == 'failed'
    elif result.returncode == 1:  # a load ended it early: what was refused is still said
        assert_ended_by_load(summary['fault'])
        # by node, or by frame_id ('' here) before the ROS graph named the node
        assert set(summary.get('refused_control', {})) <= {'stray', "''"}, summary
    else:
        assert result.returncode == 0, result.stderr
        assert summary['refused_control']['stray'] >= 1, summary['refused_control']
