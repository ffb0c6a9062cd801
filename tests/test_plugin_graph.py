"""A controller written outside the project, run on the node graph as a plugin spec."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_array_equal
from test_realtime_load import assert_ended_by_load, assert_realtime_bag

from cndsc_analysis.bag import read_run
from cndsc_core import registry
from cndsc_core.builders import build_plant
from cndsc_core.reference import Sine
from cndsc_core.simulate import simulate_sampled
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.supervision import ExperimentError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = f'{ROOT / "examples" / "surface_law.py"}:SurfaceLaw'
SCRIPT = ROOT / 'scripts' / 'run_experiment.py'
#: The real-time runs' watchdog [periods] by rate: 10 ms at 1 kHz (example 1 under DSC
#: diverges from a constant delay of 17 ms), one period at 100 Hz (the surface law there
#: diverges from a delay of 2 periods). A loaded machine ends the run by it, not by a
#: divergence (assert_ended_by_load).
REALTIME_WATCHDOG = {1000.0: 10, 100.0: 1}
# The lockstep comparisons run composed (one container process, the cheaper start): the
# layout records the same bytes (test_composed); the faults and the external node run apart.


@pytest.mark.graph
def test_plugin_in_lockstep_equals_the_in_process_loop(tmp_path):
    with open('/dev/null', 'w') as quiet:
        summary = run_experiment(ExperimentSpec(example=1, controller=EXAMPLE, duration=1.0,
                                                out=tmp_path / 'run', composed=True),
                                 progress=quiet)
    assert summary['controller'] == 'surface_law' and summary['controller_spec'] == EXAMPLE
    run = read_run(tmp_path / 'run' / 'bag')
    loop = simulate_sampled(build_plant(1), registry.create(EXAMPLE, order=3), Sine(), 1.0,
                            0.001)
    assert_array_equal(np.column_stack([run.state[f'x{i}'] for i in (1, 2, 3)]), loop.x)
    assert_array_equal(run.control['u'], loop.u)
    assert run.diagnostics.names == ('e1', 'e2', 'e3')
    assert run.diagnostics.frame_id == 'surface_law'
    for name in loop.diagnostics:
        assert_array_equal(run.diagnostics[name], loop.diagnostics[name])
    assert all(c['published'] == c['recorded'] for c in summary['topics'].values())


@pytest.mark.graph
def test_plugin_parameters_come_from_its_own_section(tmp_path):
    params = tmp_path / 'gains.yaml'
    params.write_text('surface_law:\n  ros__parameters:\n    k: [5.0, 5.0, 5.0]\n')
    with open('/dev/null', 'w') as quiet:
        run_experiment(ExperimentSpec(example=1, controller=EXAMPLE, duration=0.5,
                                      out=tmp_path / 'run', params=[params], composed=True),
                       progress=quiet)
    run = read_run(tmp_path / 'run' / 'bag')
    loop = simulate_sampled(build_plant(1), registry.create(EXAMPLE, order=3, k=[5.0] * 3),
                            Sine(), 0.5, 0.001)
    assert_array_equal(run.control['u'], loop.u)


def realtime_or_ended_by_load(tmp_path, spec):
    """The summary of the real-time run ``spec``, or None when a load ended it early (the
    watchdog): then its record holds what ran."""
    with open('/dev/null', 'w') as quiet:
        try:
            return run_experiment(spec, progress=quiet)
        except ExperimentError as error:
            summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
            assert error.exit_code == 1 and summary['status'] == 'failed', summary
            assert_ended_by_load(summary['fault'])
            assert_realtime_bag(tmp_path / 'run' / 'bag', spec.rate)
            return None


@pytest.mark.graph
def test_plugin_in_real_time(tmp_path):
    summary = realtime_or_ended_by_load(tmp_path, ExperimentSpec(
        example=1, controller=EXAMPLE, duration=1.0, out=tmp_path / 'run', mode='realtime',
        control_timeout_steps=REALTIME_WATCHDOG[1000.0]))
    # The mode works for a plugin; how fresh and how well it tracks beside a load is make
    # bench's (the load harness), not an assertion.
    if summary is not None:
        assert summary['status'] == 'completed' and summary['steps'] == 1000
        assert 0 < summary['fresh_control_ratio'] <= 1 and np.isfinite(summary['rms_e1'])
        assert summary['controller_answered_steps'] == summary['topics']['/control'][
            'published']


@pytest.mark.parametrize('spec, message', [
    ('no_such_law', '--controller: no_such_law: not a registered controller'),
    ('missing.py:Law', '--controller: missing.py:Law: no such file missing.py'),
    (f'{ROOT / "examples" / "surface_law.py"}:Nothing', 'no Nothing in'),
])
def test_bad_specs_exit_2_before_anything_starts(tmp_path, spec, message):
    out = tmp_path / 'run'
    result = subprocess.run([sys.executable, str(SCRIPT), '--example', '1', '--controller',
                             spec, '--duration', '1', '--out', str(out)], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1
    assert not out.exists()


def write_law(directory, name, step_body, imports=''):
    """A plugin file with class ``name`` whose step runs the statement ``step_body``; its
    path."""
    law = directory / f'{name.lower()}.py'
    law.write_text(f'{imports}class {name}:\n    def __init__(self, order):\n        pass\n'
                   '    def step(self, t, x, y_r, dy_r, dt):\n'
                   f'        {step_body}\n')
    return law


def run_law(tmp_path, name, step_body, imports=''):
    """run_experiment.py (1 s, example 1) with the plugin of :func:`write_law`; the finished
    process."""
    law = write_law(tmp_path, name, step_body, imports)
    return subprocess.run([sys.executable, str(SCRIPT), '--example', '1', '--controller',
                           f'{law}:{name}', '--duration', '1', '--out', str(tmp_path / 'run')],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.graph
def test_a_plugin_that_fails_at_run_time_stops_the_run_with_its_line(tmp_path):
    result = run_law(tmp_path, 'Broken', 'return (1.0, 2.0)')
    assert result.returncode == 1, result.stderr
    assert 'broken stopped before the run completed' in result.stderr
    assert 'FAULT: broken: step must return u or (u, diagnostics mapping)' in result.stderr
    assert (tmp_path / 'run' / 'bag' / 'metadata.yaml').exists()  # the bag is intact
    assert read_run(tmp_path / 'run' / 'bag', required=('/plant/state',)).state.stamp_ns[0] == 0


@pytest.mark.graph
def test_a_diagnostic_that_turns_non_finite_stops_the_run_naming_it(tmp_path):
    result = run_law(tmp_path, 'NanLater',
                     'return 0.0, {"fine": 1.0, "gone": math.nan if t >= 0.05 else 0.0}',
                     imports='import math\n')
    assert result.returncode == 1, result.stderr
    assert 'FAULT: gone is not finite at t = 0.050000 s' in result.stderr
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    assert summary['fault']['kind'] == 'divergence'  # a campaign row reads it as diverged
    run = read_run(tmp_path / 'run' / 'bag')
    assert len(run.control) == 50  # every step before it was answered and recorded


NODE = ROOT / 'examples' / 'surface_law_node.py'


def external(tmp_path, mode='lockstep', duration=1.0, rate=1000.0, node_args=''):
    command = f'{sys.executable} {NODE} --ros-args -p rate:={rate} {node_args}'
    spec = ExperimentSpec(example=1, controller=None, duration=duration, out=tmp_path / 'run',
                          mode=mode, rate=rate, controller_command=command,
                          control_timeout_steps=REALTIME_WATCHDOG.get(rate, 10))
    if mode == 'realtime':
        return realtime_or_ended_by_load(tmp_path, spec)
    with open('/dev/null', 'w') as quiet:
        return run_experiment(spec, progress=quiet)


@pytest.mark.graph
def test_an_external_node_in_lockstep_equals_the_plugin_in_process(tmp_path):
    summary = external(tmp_path)
    assert summary['controller'] == 'external_controller'
    run = read_run(tmp_path / 'run' / 'bag')
    loop = simulate_sampled(build_plant(1), registry.create(EXAMPLE, order=3), Sine(), 1.0,
                            0.001)
    assert_array_equal(run.control['u'], loop.u)
    assert_array_equal(run.diagnostics['e2'], loop.diagnostics['e2'])
    assert run.diagnostics.frame_id == 'surface_law_node'
    # the plant received a /control for every step: the recorder has each of them
    assert summary['topics']['/control'] == {'published': 1001, 'recorded': 1001}
    assert (tmp_path / 'run' / 'logs' / 'external_controller.log').exists()


@pytest.mark.graph
def test_an_external_node_in_real_time(tmp_path):
    # 100 Hz (filters alpha = 0.02 s, as explicit Euler needs dt <= alpha / 2): a bare
    # rclpy.spin node beside other loads can fall behind at 500 Hz or more, and its stale
    # controls then let the plant diverge; the mode, not the speed, is tested.
    summary = external(tmp_path, mode='realtime', rate=100.0, node_args='-p alpha:=[0.02]')
    if summary is not None:  # else a load ended it: its bag was checked on what ran
        assert summary['status'] == 'completed' and summary['steps'] == 100
        assert 0 < summary['fresh_control_ratio'] <= 1 and np.isfinite(summary['rms_e1'])
    control = read_run(tmp_path / 'run' / 'bag').control
    assert len(control) > 0 and not np.any(control.stamp_ns % 10_000_000)  # on the step grid
    # The external node answered the run: its log is kept with the run's.
    assert (tmp_path / 'run' / 'logs' / 'external_controller.log').exists()


@pytest.mark.graph
@pytest.mark.parametrize('command, code, message', [
    ('no_such_program --flag', 2, '--controller-command: no_such_program: command not found'),
    (f'{sys.executable} -c "import sys; sys.exit(3)"', 1,
     'external_controller stopped before the run completed (exit code 3)'),
])
def test_bad_controller_commands(tmp_path, command, code, message):
    result = subprocess.run([sys.executable, str(SCRIPT), '--example', '1', '--duration', '1',
                             '--controller-command', command, '--out', str(tmp_path / 'run')],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == code, result.stderr
    assert message in result.stderr
    assert (tmp_path / 'run').exists() == (code == 1)


USER_PLANT = """plant:
  ros__parameters:
    example: 0
    f: ['0.5 * x1', '-x1 - x2 + x1 * x2']
    g: ['1.0', '1.0']
    x0: [0.0]
{name}:
  ros__parameters:
    example: 0
    g: ['1.0', '1.0']
    k: [20.0]
    gamma: [10.0]
    delta: [0.001]
    alpha: [0.005]
    grid_lower: [-2.0, -2.0]
    grid_upper: [2.0, 2.0]
    grid_counts: [7, 7, 7]
"""


@pytest.mark.graph
@pytest.mark.parametrize('controller', ['dsc_pe', 'dsc_classic', EXAMPLE])
def test_a_user_plant_of_order_2_on_the_graph(tmp_path, controller):
    """n = 2 from a --params file: the controller learns n from the run; in lockstep the graph
    equals the in-process loop."""
    name = registry.resolve(controller).name
    text = USER_PLANT.format(name=name)
    if name == 'surface_law':  # it has only k and alpha
        text = text[:text.index(f'{name}:')]
    extra = {'beta': [5.0], 'gamma_z': [1.0]} if name == 'dsc_pe' else {}
    text += ''.join(f'    {key}: {value}\n' for key, value in extra.items())
    params = tmp_path / 'plant2.yaml'
    params.write_text(text)
    with open('/dev/null', 'w') as quiet:
        run_experiment(ExperimentSpec(example=1, controller=controller, duration=1.0,
                                      out=tmp_path / 'run', params=[params], composed=True),
                       progress=quiet)
    run = read_run(tmp_path / 'run' / 'bag')
    plant = build_plant(0, ['0.5 * x1', '-x1 - x2 + x1 * x2'], ['1.0', '1.0'])
    if name == 'surface_law':
        law = registry.create(controller, order=2)
    else:
        law = registry.create(controller, order=2, example=0, g=['1.0', '1.0'], k=[20.0],
                              gamma=[10.0], delta=[0.001], alpha=[0.005],
                              grid_lower=[-2.0, -2.0], grid_upper=[2.0, 2.0],
                              grid_counts=[7, 7, 7], **extra)
    loop = simulate_sampled(plant, law, Sine(), 1.0, 0.001)
    assert run.state.names == ('x1', 'x2')
    assert_array_equal(run.control['u'], loop.u)
    assert np.max(np.abs(loop.u)) > 0.5


@pytest.mark.graph
def test_an_external_node_whose_topics_never_match_stops_the_run(tmp_path):
    """A command that never joins the graph: the plant's start_timeout ends the run with the
    missing /control publisher named, exit 1, the (empty) bag and the logs kept."""
    params = tmp_path / 'short_start.yaml'
    params.write_text('plant:\n  ros__parameters:\n    start_timeout: 4.0\n')
    silent = f'{sys.executable} -c "import time; time.sleep(120)"'
    result = subprocess.run([sys.executable, str(SCRIPT), '--example', '1', '--duration', '1',
                             '--controller-command', silent, '--params', str(params),
                             '--out', str(tmp_path / 'run')],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 1, result.stderr
    assert 'graph not matched within start_timeout = 4.0 s' in result.stderr
    assert '/control publisher (the external controller) (0/1 matched)' in result.stderr
    assert (tmp_path / 'run' / 'bag' / 'metadata.yaml').exists()
    assert (tmp_path / 'run' / 'logs' / 'external_controller.log').exists()
