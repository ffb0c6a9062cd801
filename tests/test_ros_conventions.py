"""What a ROS 2 user expects of a run: provenance, the domain printed at start,
read-only parameters, parameter files as rcl reads them, /diagnostics, ROS logging, the
center-box warning, and multi-run tools that keep finished runs."""

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.testing import assert_array_equal

from cndsc_analysis.bag import read_run

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'run_experiment.py'
DOMAIN_LINE = re.compile(r'ROS graph of this run: ROS_DOMAIN_ID=(\d+) '
                         r'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \(to attach: export '
                         r'ROS_DOMAIN_ID=\1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST\)')

PARAMS = """/**:
  ros__parameters:
    executor: events
/dsc_pe:
  ros__parameters:
    k: &gains [20, 20, 20]
    gamma: *gains
"""


def run(*options, timeout=120):
    return subprocess.run([sys.executable, str(SCRIPT), '--example', '1', '--controller',
                           'dsc_pe', *map(str, options)], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT)


def test_provenance_records_what_ran_and_reproduces_it(tmp_path):
    params = tmp_path / 'ros_style.yaml'
    params.write_text(PARAMS)
    first = run('--duration', '1', '--params', params, '--out', tmp_path / 'a')
    assert first.returncode == 0, first.stderr
    summary = json.loads((tmp_path / 'a' / 'summary.json').read_text())
    # the domain, printed before the run with the line to attach
    found = DOMAIN_LINE.search(first.stdout)
    assert found and int(found.group(1)) == summary['domain_id']
    # the --params file as given, and as the nodes read it (no anchors, /** expanded)
    copies = tmp_path / 'a' / 'params'
    assert (copies / '00_ros_style.yaml').read_text() == PARAMS
    read = yaml.safe_load((copies / '00_ros_style.rcl.yaml').read_text())
    assert '&' not in (copies / '00_ros_style.rcl.yaml').read_text()
    assert set(read) == {'plant', 'reference', 'recorder', 'dsc_pe'}
    assert read['dsc_pe']['ros__parameters']['gamma'] == [20, 20, 20]
    # every node's effective parameters; integers became the floats the law takes
    effective = yaml.safe_load((tmp_path / 'a' / 'effective_params.yaml').read_text())
    assert set(effective) == {'plant', 'reference', 'recorder', 'dsc_pe'}
    gains = effective['dsc_pe']['ros__parameters']
    assert gains['k'] == gains['gamma'] == [20.0, 20.0, 20.0]
    assert gains['grid_counts'] == [21, 7, 7, 7, 7, 3] and 'rate' not in gains  # run-set out
    assert all(effective[n]['ros__parameters']['executor'] == 'events' for n in effective)
    prov = summary['provenance']
    assert '--params' in prov['command'] and prov['params_files'] == [str(params)]
    head = subprocess.run(['git', '-C', str(ROOT), 'rev-parse', 'HEAD'], capture_output=True,
                          text=True).stdout.strip()
    assert prov['project']['git_commit'] == head
    assert prov['packages']['numpy'] == np.__version__
    assert prov['rmw_implementation'] == 'rmw_fastrtps_cpp'
    assert summary['plant'] == 'example 1'
    # given back with the same options, the effective parameters reproduce the run
    again = run('--duration', '1', '--params', tmp_path / 'a' / 'effective_params.yaml',
                '--out', tmp_path / 'b')
    assert again.returncode == 0, again.stderr
    assert_array_equal(read_run(tmp_path / 'b' / 'bag').control['u'],
                       read_run(tmp_path / 'a' / 'bag').control['u'])


def test_a_custom_plant_is_named_custom(tmp_path):
    params = tmp_path / 'plant.yaml'
    params.write_text("plant:\n  ros__parameters:\n    example: 0\n"
                      "    f: ['0.5 * x1', 'x1 * x2', '0']\n    g: ['1', '1', '1']\n")
    # composed (one container process, the cheaper start): the name is the run's, whatever
    # the layout
    result = run('--duration', '0.5', '--params', params, '--out', tmp_path / 'run',
                 '--composed')
    assert result.returncode == 0, result.stderr
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    assert summary['plant'] == 'custom'
    assert summary['plant_f'] == ['0.5 * x1', 'x1 * x2', '0']
    assert 'dsc_pe on custom:' in result.stdout


def test_a_wildcard_entry_of_no_node_stops_the_run_at_start(tmp_path):
    params = tmp_path / 'typo.yaml'
    params.write_text('/**:\n  ros__parameters:\n    exeutor: events\n')
    result = run('--duration', '1', '--params', params, '--out', tmp_path / 'run')
    assert result.returncode == 2
    assert result.stderr.strip() == (f'run_experiment.py: --params: {params}: section /**: '
                                     'exeutor is a parameter of no node of this graph')
    assert not (tmp_path / 'run').exists()


def test_a_bad_value_names_its_file_and_section_in_a_ros_log_line(tmp_path):
    params = tmp_path / 'bad.yaml'
    params.write_text('/dsc_pe:\n  ros__parameters:\n    gamma: [10.0, -1.0, 10.0]\n')
    result = run('--duration', '1', '--params', params, '--out', tmp_path / 'run')
    assert result.returncode == 2
    assert (f'[ControllerNode]: bad parameter: gamma[1]: must be > 0.0 (got -1.0) (set in '
            f'{params}, section dsc_pe)') in result.stderr
    assert len(result.stderr.strip().splitlines()) == 2 and not (tmp_path / 'run').exists()


LIVE_CLIENT = r'''
import json, sys, time
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
from rcl_interfaces.srv import SetParameters
rclpy.init()
node = rclpy.create_node('cndsc_test_client')
seen = {}
node.create_subscription(DiagnosticArray, '/diagnostics',
                         lambda m: seen.update({s.name: (s.level[0] if isinstance(s.level, bytes)
                                                         else s.level, s.message)
                                                for s in m.status}), 10)
client = node.create_client(SetParameters, '/dsc_pe/set_parameters')
assert client.wait_for_service(timeout_sec=20.0), 'no /dsc_pe/set_parameters service'
request = SetParameters.Request(parameters=[Parameter(name='k', value=ParameterValue(
    type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=[1.0, 1.0, 1.0]))])
future = client.call_async(request)
rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
result = future.result().results[0]


def call(kind, service, request):
    client = node.create_client(kind, service)
    assert client.wait_for_service(timeout_sec=20.0), f'no {service} service'
    future = client.call_async(request)
    rclpy.spin_until_future_complete(node, future, timeout_sec=10.0)
    return future.result()


lifecycle = {'state': call(GetState, '/dsc_pe/get_state', GetState.Request()).current_state.label,
             'transitions': sorted(t.transition.label for t in call(
                 GetAvailableTransitions, '/dsc_pe/get_available_transitions',
                 GetAvailableTransitions.Request()).available_transitions),
             # configure is not a transition of an active node: refused, the node stays active
             'configure': call(ChangeState, '/dsc_pe/change_state', ChangeState.Request(
                 transition=Transition(id=Transition.TRANSITION_CONFIGURE))).success}
lifecycle['after'] = call(GetState, '/dsc_pe/get_state', GetState.Request()).current_state.label
deadline = time.monotonic() + 60.0  # at most, against a hang
while len(seen) < 4 and time.monotonic() < deadline:
    rclpy.spin_once(node, timeout_sec=0.1)
print(json.dumps({'successful': result.successful, 'reason': result.reason,
                  'diagnostics': seen, 'lifecycle': lifecycle}), flush=True)
'''


def test_a_live_set_is_refused_and_every_node_reports_on_diagnostics(tmp_path):
    """While a run goes (lockstep, 300 s of sim time, stopped by SIGINT once the client has
    its answer), a client in its domain (read from the line printed at start) asks to change
    k: refused as read-only; /diagnostics has every node; the controller's lifecycle services
    say it is active. Lockstep: a real-time run beside a load may diverge in its warm-up."""
    command = [sys.executable, str(SCRIPT), '--example', '1', '--controller', 'dsc_pe',
               '--duration', '300', '--rate', '500', '--out', str(tmp_path / 'run')]
    with subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                          cwd=ROOT) as experiment:
        try:
            line = experiment.stdout.readline()
            found = DOMAIN_LINE.search(line)
            assert found, line
            env = {**os.environ, 'ROS_DOMAIN_ID': found.group(1),
                   'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
            client = subprocess.run([sys.executable, '-c', LIVE_CLIENT], env=env,
                                    capture_output=True, text=True, timeout=180)
            assert client.returncode == 0, client.stderr
            answer = json.loads(client.stdout.strip().splitlines()[-1])
        finally:
            experiment.send_signal(signal.SIGINT)
            experiment.communicate(timeout=60)
    assert answer['successful'] is False
    assert 'read-only' in answer['reason'] or 'read only' in answer['reason'], answer
    assert answer['lifecycle'] == {'state': 'active', 'transitions': ['deactivate', 'shutdown'],
                                   'configure': False, 'after': 'active'}, answer['lifecycle']
    names = set(answer['diagnostics'])
    assert {'/plant', '/reference', '/recorder', '/dsc_pe'} <= names, names
    level, message = answer['diagnostics']['/plant']
    assert level == 0 and message in ('running', 'waiting for the graph to match'), (level,
                                                                                   message)


def test_states_leaving_the_center_box_are_reported(tmp_path):
    """Example 1's start-up transient takes x3 far outside the networks' ±5 box."""
    result = run('--duration', '1', '--out', tmp_path / 'run')
    assert result.returncode == 0, result.stderr
    box = json.loads((tmp_path / 'run' / 'summary.json').read_text())['center_box']
    assert box['x3']['box'] == [-5.0, 5.0] and box['x3']['largest_excursion'] > 10
    assert 0 < box['x3']['fraction_outside'] < 0.5
    state = read_run(tmp_path / 'run' / 'bag').state.value('x3')
    assert box['x3']['value'] == pytest.approx(state[np.argmax(np.abs(state))], rel=1e-12)
    assert 'warning: the states left the RBF center box' in result.stderr
    log = (tmp_path / 'run' / 'logs' / 'dsc_pe.log').read_text()
    assert re.search(r'\[WARN\] \[[\d.]+\] \[dsc_pe\]: states left the RBF center box: .*x3 '
                     r'outside', log)


def test_ab_compare_keeps_finished_runs_when_a_later_one_fails(tmp_path):
    """A bad value only the DSC-CLASSIC node sees: exit 2, the DSC-PE run is kept."""
    params = tmp_path / 'later.yaml'
    params.write_text('dsc_classic:\n  ros__parameters:\n    alpha: [0.0, 0.005]\n')
    out = tmp_path / 'ab'
    result = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'ab_compare.py'),
                             '--example', '1', '--duration', '1', '--params', str(params),
                             '--out', str(out)], capture_output=True, text=True, timeout=180)
    assert result.returncode == 2, result.stderr
    assert 'alpha[0]: must be > 0' in result.stderr
    assert f'the finished runs are kept: {out / "ex1_dsc_pe"}' in result.stderr
    assert (out / 'ex1_dsc_pe' / 'summary.json').exists()
    assert not (out / 'ex1_dsc_classic').exists() and not (out / 'report.md').exists()
