"""Actuator limits and state constraints on the node graph: lockstep equals the in-process
loop bit for bit, with limits on and with a run stopped on a violation."""

import json

import numpy as np
import pytest
from numpy.testing import assert_array_equal

from cndsc_analysis.bag import read_run
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.inprocess import run_inprocess
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.supervision import ExperimentError

DURATION = 0.5


def spec(out, **fields):
    """A short composed run (one container process: the cheaper start)."""
    return ExperimentSpec(example=1, controller='dsc_pe', duration=DURATION, out=out,
                          composed=True, **fields)


@pytest.mark.graph
def test_limits_on_the_graph_equal_the_in_process_loop(tmp_path):
    fields = {'u_max': 400.0, 'u_rate_max': 2e5, 'actuator_lag': 0.002,
              'state_bounds': 'x1=-1.2:1.2,x3=-15:15',
              'input_disturbance': ('step:amplitude=5,time=0.2',)}
    with open('/dev/null', 'w') as quiet:
        summary = run_experiment(spec(tmp_path / 'run', **fields), progress=quiet)
    run = read_run(tmp_path / 'run' / 'bag')
    loop = run_inprocess(spec(tmp_path / 'unused', **fields))
    assert_array_equal(run.state.position, loop.loop.x)
    assert_array_equal(run.control['u'], loop.loop.u)
    for name in ('u_applied', 'd', 'u_commanded'):
        assert_array_equal(run.applied.value(name, 'effort'), loop.loop.link[name])
    assert_array_equal(run.applied.value('saturated', 'effort') > 0.5,
                       loop.loop.link['saturated'])
    assert np.abs(run.applied.value('u_applied', 'effort')).max() == 400.0
    fraction = summary['actuator']['saturation_fraction']
    assert fraction == loop.metrics['saturation_fraction'] and 0 < fraction < 1
    constraints = summary['constraints']
    assert constraints['violation_steps']['x3'] > 0 and constraints['first_violation_s'] > 0
    assert summary['status'] == 'completed'
    for name, counts in summary['topics'].items():
        assert counts['published'] == counts['recorded'], name


@pytest.mark.graph
def test_a_violation_stops_the_run_as_the_in_process_loop_does(tmp_path):
    fields = {'state_bounds': 'x3=-10:10', 'stop_on_violation': True}
    with open('/dev/null', 'w') as quiet, pytest.raises(ExperimentError) as raised:
        run_experiment(spec(tmp_path / 'run', **fields), progress=quiet)
    assert raised.value.exit_code == 1
    summary = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    assert summary['status'] == 'violated' and summary['fault']['kind'] == 'violation'
    loop = run_inprocess(spec(tmp_path / 'unused', **fields)).loop
    k = loop.violation_step
    assert k is not None and f'at step {k} ' in summary['fault']['message']
    run = read_run(tmp_path / 'run' / 'bag')
    assert_array_equal(run.state.position, loop.x)  # x(t_0) .. x(t_k), the violating one
    assert_array_equal(run.control['u'][:k], loop.u[:k])
    assert summary['constraints']['first_violation_s'] == pytest.approx(k * 1e-3, abs=1e-12)
