"""Actuator limits and state constraints (cndsc_core.actuator): values by hand, the order of
the stages, the in-process loop with them, and bad values of the run options."""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cndsc_core.actuator import ActuatorLimits, StateBounds, constraint_report
from cndsc_core.builders import build_controller, build_plant
from cndsc_core.checks import ParameterError
from cndsc_core.disturbances import Disturbances, Link
from cndsc_core.reference import Sine
from cndsc_core.simulate import simulate_sampled
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.inprocess import loop_metrics

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'run_experiment.py'


def outputs(limits, inputs, dt=0.01):
    actuator = limits.actuator(dt)
    return [actuator.apply(v) for v in inputs]


def test_saturation_clips_to_u_max_and_says_so():
    applied = outputs(ActuatorLimits(u_max=2.0), [1.0, 2.0, 2.5, -3.0, -2.0])
    assert [a.u for a in applied] == [1.0, 2.0, 2.0, -2.0, -2.0]
    assert [a.saturated for a in applied] == [False, False, True, True, False]


def test_rate_limit_moves_at_most_r_dt_per_step_from_rest():
    # R = 100 /s, dt = 0.01 s: at most 1 per step, starting at 0
    applied = outputs(ActuatorLimits(u_rate_max=100.0), [5.0, 5.0, 5.0, 2.5, -10.0, -10.0])
    assert [a.u for a in applied] == [1.0, 2.0, 3.0, 2.5, 1.5, 0.5]
    assert not any(a.saturated for a in applied)


def test_lag_is_exact_for_the_input_held_over_the_step():
    tau, dt = 0.05, 0.01
    a = math.exp(-dt / tau)
    applied = outputs(ActuatorLimits(actuator_lag=tau), [1.0] * 3, dt)
    z = [0.0, 1 - a, 1 - a * a]  # z(t_k) of tau z' = 1 - z, z(0) = 0
    # the mean of z over [t_k, t_k+1]: 1 - (1 - z_k) (tau / dt) (1 - a)
    means = [1 - (1 - zk) * tau / dt * (1 - a) for zk in z]
    assert [u.u for u in applied] == pytest.approx(means, rel=1e-12)
    assert 0 < applied[0].u < z[1]  # between the step's start and end values


def test_the_stages_come_in_order_rate_then_lag_then_saturation():
    # A rate limit of 1 per step, then saturation at 1.5: the saturation sees the limited rate
    applied = outputs(ActuatorLimits(u_max=1.5, u_rate_max=100.0), [10.0, 10.0, 10.0])
    assert [a.u for a in applied] == [1.0, 1.5, 1.5]
    assert [a.saturated for a in applied] == [False, True, True]


def test_the_link_adds_the_disturbance_before_the_actuator():
    realisation = Disturbances(input=()).realise(3, 5, 0.01)
    realisation.input[:] = 1.0  # d_k = 1
    link = Link(realisation, ActuatorLimits(u_max=1.5).actuator(0.01))
    link.receive(0, 1.0)
    applied = link.apply_input(0)
    assert (applied.u, applied.d, applied.commanded, applied.saturated) == (1.5, 1.0, 1.0, True)


def test_no_limit_passes_the_input_through_exactly():
    plant = build_plant(1)
    free = simulate_sampled(plant, build_controller('dsc_pe', plant), Sine(), 0.3, 0.001)
    loose = simulate_sampled(plant, build_controller('dsc_pe', plant), Sine(), 0.3, 0.001,
                             limits=ActuatorLimits(u_max=1e9))
    np.testing.assert_array_equal(free.x, loose.x)
    assert not loose.link['saturated'].any()
    np.testing.assert_array_equal(loose.link['u_commanded'], loose.link['u_applied'])


def test_saturated_loop_applies_at_most_u_max_and_reports_the_fraction():
    plant = build_plant(1)
    loop = simulate_sampled(plant, build_controller('dsc_pe', plant), Sine(), 0.5, 0.001,
                            limits=ActuatorLimits(u_max=300.0))
    assert np.abs(loop.link['u_applied']).max() == 300.0
    saturated = loop.link['saturated']
    assert np.array_equal(saturated, np.abs(loop.link['u_commanded']) > 300.0)
    metrics = loop_metrics(loop, 1_000_000, 'dsc_pe')
    assert metrics['saturation_fraction'] == saturated.mean() and 0 < saturated.mean() < 1


def test_state_bounds_parse_and_report_by_hand():
    bounds = StateBounds.parse(['x1=-1:1,x3=-2:2'], 3)
    assert bounds.spec() == 'x1=-1:1,x3=-2:2' and bounds.active
    x = np.array([[0.0, 9, 0.0], [1.5, 0, 0], [0.0, 0, -2.5], [-1.2, 0, 3.0], [0, 0, 0]])
    report = constraint_report([0.0, 0.1, 0.2, 0.3, 0.4], x, bounds)
    assert report['violation_steps'] == {'x1': 2, 'x3': 2}
    assert report['violation_steps_total'] == 3 and report['first_violation_s'] == 0.1
    assert report['max_excursion'] == pytest.approx({'x1': 0.5, 'x3': 1.0})
    assert bounds.violated(x[1]) and not bounds.violated(x[0])
    assert constraint_report([0.0], [[0, 0, 0]], bounds)['first_violation_s'] is None


@pytest.mark.parametrize('text, message', [
    ('x1=1:-1', 'LOW must be < HIGH'),
    ('x1=1:1', 'LOW must be < HIGH'),
    ('x4=-1:1', "unknown state 'x4'"),
    ('y1=-1:1', "unknown state 'y1'"),
    ('x1=-1', 'is not xi=LOW:HIGH'),
    ('x1=-1:1,x1=0:2', 'x1 given twice'),
    ('x1=a:1', 'LOW'),
])
def test_bad_bounds_name_what_is_wrong(text, message):
    with pytest.raises(ParameterError, match='state_bounds') as raised:
        StateBounds.parse(text, 3)
    assert message in str(raised.value)


def test_stop_on_violation_ends_the_loop_at_the_violating_state():
    plant = build_plant(1)
    bounds = StateBounds.parse('x3=-10:10', 3, stop_on_violation=True)
    loop = simulate_sampled(plant, build_controller('dsc_pe', plant), Sine(), 1.0, 0.001,
                            bounds=bounds)
    k = loop.violation_step
    assert k is not None and len(loop.t) == k + 1 and abs(loop.x[k, 2]) > 10
    assert np.all(np.abs(loop.x[:k, 2]) <= 10) and np.isnan(loop.u[k])
    assert not np.isnan(loop.u[:k]).any()
    counted = simulate_sampled(plant, build_controller('dsc_pe', plant), Sine(), 1.0, 0.001,
                               bounds=StateBounds.parse('x3=-10:10', 3))
    assert counted.violation_step is None and len(counted.t) == 1001
    np.testing.assert_array_equal(counted.x[:k + 1], loop.x)


def test_the_spec_sets_the_plant_parameters(tmp_path):
    spec = ExperimentSpec(example=1, controller='dsc_pe', duration=1.0, out=tmp_path / 'r',
                          u_max=500, u_rate_max=1e5, state_bounds='x1=-2:2',
                          stop_on_violation=True)
    run = spec.resolve()
    assert run.link_active
    assert run.limits == ActuatorLimits(500.0, 1e5, 0.0)
    assert run.bounds.parameters() == {'state_bounds': ['x1=-2:2'], 'stop_on_violation': True}
    plant = run.sections(tmp_path / 'bag', 0)['plant']
    assert (plant['u_max'], plant['state_bounds']) == (500.0, ['x1=-2:2'])


@pytest.mark.parametrize('options, message', [
    (['--u-max', '0'], '--u-max: must be a finite number > 0 (got 0.0)'),
    (['--u-max', '-5'], '--u-max: must be a finite number > 0'),
    (['--u-rate-max', 'nan'], '--u-rate-max: must be a finite number > 0'),
    (['--actuator-lag', '-0.1'], '--actuator-lag: must be a finite number > 0'),
    (['--state-bounds', 'x1=1:-1'], '--state-bounds: '),
    (['--state-bounds', 'x7=-1:1'], "--state-bounds: unknown state 'x7'"),
    (['--stop-on-violation'], '--stop-on-violation: needs --state-bounds'),
])
def test_bad_values_exit_2_with_one_line_and_nothing_written(options, message, tmp_path):
    out = tmp_path / 'run'
    result = subprocess.run([sys.executable, str(SCRIPT), '--example', '1', '--controller',
                             'dsc_pe', '--duration', '1', '--out', str(out), *options],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and 'Traceback' not in result.stderr
    assert not out.exists()


def test_a_limit_in_params_is_refused(tmp_path):
    params = tmp_path / 'p.yaml'
    params.write_text('plant:\n  ros__parameters:\n    u_max: 10.0\n')
    result = subprocess.run([sys.executable, str(SCRIPT), '--example', '1', '--controller',
                             'dsc_pe', '--duration', '1', '--out', str(tmp_path / 'run'),
                             '--params', str(params)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2
    assert 'plant.u_max is set by the run' in result.stderr and '--u-max' in result.stderr


def test_the_run_report_states_the_limits_and_the_violations():
    from cndsc_analysis.reports import run_context_markdown
    summary = {'plant': 'example 1',
               'actuator': {'active': True, 'u_max': 400.0, 'u_rate_max': 0.0,
                            'actuator_lag': 0.002, 'saturation_fraction': 0.125},
               'constraints': {'active': True, 'stop_on_violation': False,
                               'bounds': 'x3=-15:15', 'violation_steps': {'x3': 12},
                               'first_violation_s': 0.04, 'max_excursion': {'x3': 2.5},
                               'violation_steps_total': 12}}
    text = run_context_markdown(summary)
    assert ('Actuator limits: `u_max` = 400, `actuator_lag` = 0.002; saturated steps: '
            '12.50 %.') in text
    assert 'State constraints `x3=-15:15`: violation steps x3 12; first violation at t = ' \
        '0.04 s; largest excursion x3 2.5.' in text
    assert 'Actuator' not in run_context_markdown({'plant': 'example 1',
                                                   'actuator': {'active': False}})
