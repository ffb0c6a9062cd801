"""cndsc_tools.inprocess: a graph run's ExperimentSpec run in-process, with the parameters the
nodes would hold; the graph test shows its u equals the recorded /control bit for bit."""

import numpy as np
import pytest
import yaml
from numpy.testing import assert_array_equal

from cndsc_analysis.bag import read_run
from cndsc_analysis.metrics import compute_metrics
from cndsc_core.builders import build_controller, build_plant
from cndsc_core.reference import Sine
from cndsc_core.simulate import simulate_sampled
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.inprocess import node_parameters, run_inprocess
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.supervision import ExperimentError


def params_file(path, sections):
    path.write_text(yaml.safe_dump({node: {'ros__parameters': values}
                                    for node, values in sections.items()}))
    return path


def spec(tmp_path, **fields):
    values = dict(example=1, controller='dsc_pe', duration=0.5, out=tmp_path / 'run')
    return ExperimentSpec(**{**values, **fields})


def test_later_files_win_per_parameter_and_the_run_sets_its_own(tmp_path):
    first = params_file(tmp_path / 'a.yaml', {'dsc_pe': {'k': [30.0], 'beta': [2.0]},
                                              'plant': {'x0': [0.1]}})
    second = params_file(tmp_path / 'b.yaml', {'dsc_pe': {'k': [40.0]}})
    merged = node_parameters(spec(tmp_path, params=[first, second], rate=500.0))
    assert merged['dsc_pe']['k'] == [40.0]          # the later file
    assert merged['dsc_pe']['beta'] == [2.0]        # kept from the earlier one
    assert merged['dsc_pe']['gamma'] == [10.0, 10.0, 10.0]  # the preset
    assert merged['dsc_pe']['rate'] == 500.0        # the run's own section, last
    assert merged['plant']['x0'] == [0.1] and merged['plant']['example'] == 1


def test_presets_alone_give_the_in_process_loop_of_the_core(tmp_path):
    result = run_inprocess(spec(tmp_path, example=3, controller='dsc_classic'))
    plant = build_plant(3)
    loop = simulate_sampled(plant, build_controller('dsc_classic', plant), Sine(), 0.5, 1e-3)
    assert_array_equal(result.loop.u, loop.u)
    assert_array_equal(result.loop.x, loop.x)
    assert result.metrics['rms_e1'] == pytest.approx(np.sqrt(np.mean(loop.e1 ** 2)), rel=1e-12)
    assert not (tmp_path / 'run').exists()


@pytest.mark.parametrize('sections, message', [
    ({'dsc_pe': {'sigma_scale': 'wide'}}, "dsc_pe: sigma_scale: must be a number (got "
                                          "'wide')"),
    ({'dsc_pe': {'k': [20, 20.0, 'x']}}, "dsc_pe: k[2]: must be a number (got 'x')"),
    ({'dsc_pe': {'sigma_scale': -1.0}}, 'dsc_pe: sigma_scale: must be > 0.0 (got -1.0)'),
    ({'plant': {'x0s': [0.0]}}, 'plant: x0s: unknown parameter of node plant'),
    ({'reference': {'step_time': 2.0}}, "reference: step_time: not a parameter of reference "
                                        "kind 'sine'"),
    ({'plant': {'x0': [0.0, 1.0]}}, 'plant: x0'),
])
def test_what_a_node_would_refuse_is_refused_naming_node_and_parameter(tmp_path, sections,
                                                                      message):
    path = params_file(tmp_path / 'bad.yaml', sections)
    with pytest.raises(ExperimentError) as caught:
        run_inprocess(spec(tmp_path, params=[path]))
    assert caught.value.exit_code == 2
    assert str(caught.value).startswith(message)


@pytest.mark.graph
def test_graph_control_equals_in_process_u_with_changed_gains(tmp_path):
    gains = params_file(tmp_path / 'gains.yaml', {
        'dsc_classic': {'k': [25.0, 18.0, 15.0], 'sigma_scale': 0.7},
        'plant': {'x0': [0.05, 0.0, 0.0]}, 'reference': {'amplitude': 0.8}})
    # Composed (one container process, the cheaper start): the layout records the same bytes
    # (test_composed).
    run = spec(tmp_path, example=2, controller='dsc_classic', duration=1.0, params=[gains],
               composed=True)
    summary = run_experiment(run, progress=open('/dev/null', 'w'))
    recorded = read_run(run.out / 'bag')
    result = run_inprocess(run)
    assert_array_equal(recorded.control['u'], result.loop.u)
    assert_array_equal(np.column_stack([recorded.state[f'x{i}'] for i in (1, 2, 3)]),
                       result.loop.x)
    for name in result.loop.diagnostics:
        assert_array_equal(recorded.diagnostics[name], result.loop.diagnostics[name])
    graph_metrics = compute_metrics(recorded)
    graph_metrics.pop('message_counts')
    metrics = dict(result.metrics)
    metrics.pop('message_counts')
    assert metrics == graph_metrics
    assert summary['rms_e1'] == result.metrics['rms_e1']
    # The params file did change the run: the presets' gains give another trajectory.
    preset = run_inprocess(spec(tmp_path, example=2, controller='dsc_classic', duration=1.0))
    assert not np.array_equal(preset.loop.u, result.loop.u)


@pytest.mark.graph
def test_graph_equals_in_process_with_noise_drops_and_model_mismatch(tmp_path):
    mismatch = params_file(tmp_path / 'mismatch.yaml', {'plant': {'g_factor': [1.2, 1.0, 0.8]}})
    run = spec(tmp_path, duration=1.0, params=[mismatch], noise_std=(1e-3,), seed=5,
               drop_prob=0.05, input_disturbance=('sine:amplitude=2,frequency=3',),
               composed=True)
    run_experiment(run, progress=open('/dev/null', 'w'))
    recorded = read_run(run.out / 'bag')
    result = run_inprocess(run)
    answered = recorded.control.stamp_ns // 1_000_000
    assert 0 < np.count_nonzero(np.isnan(result.loop.u)) == 1001 - len(answered)
    assert_array_equal(recorded.control['u'], result.loop.u[answered])
    assert_array_equal(recorded.state.position, result.loop.x)
    graph_metrics = compute_metrics(recorded)
    for key in ('rms_e1', 'iae_e1', 'max_abs_u', 'rms_f_err2', 'final_w_norm3',
                'e1_diagnostic_max_deviation'):
        assert result.metrics[key] == graph_metrics[key], key


def test_integers_and_wildcard_sections_as_the_nodes_take_them(tmp_path):
    """k: [20, 20, 20] is k = 20.0 each; a /** entry reaches every node that declares it."""
    path = tmp_path / 'ros.yaml'
    path.write_text('/**:\n  ros__parameters:\n    sigma_scale: 2\n    start_timeout: 30.0\n'
                    '/dsc_pe:\n  ros__parameters:\n    k: [20, 20, 20]\n')
    spec = ExperimentSpec(example=1, controller='dsc_pe', duration=0.2, out=tmp_path / 'run',
                          params=[path])
    values = node_parameters(spec)
    assert values['dsc_pe']['k'] == [20, 20, 20] and values['dsc_pe']['sigma_scale'] == 2
    assert values['plant']['start_timeout'] == 30.0
    mine = run_inprocess(spec).loop
    reference = run_inprocess(ExperimentSpec(example=1, controller='dsc_pe', duration=0.2,
                                             out=tmp_path / 'other', params=[
                                                 params_file(tmp_path / 'floats.yaml', {
                                                     'dsc_pe': {'k': [20.0] * 3,
                                                                'sigma_scale': 2.0}})])).loop
    np.testing.assert_array_equal(mine.u, reference.u)
