"""Disturbances on the node graph: every model in lockstep equals the in-process loop bit
for bit with the same seed; what the bag records; real time; bad values."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import script_main
from numpy.testing import assert_array_equal
from test_realtime_load import assert_ended_by_load

from cndsc_analysis.bag import read_run
from cndsc_analysis.metrics import compute_metrics
from cndsc_analysis.reports import disturbance_realisation
from cndsc_analysis.run_dir import analyze_run_dir
from cndsc_core import registry
from cndsc_core.builders import build_controller, build_plant
from cndsc_core.disturbances import Disturbances
from cndsc_core.reference import Sine
from cndsc_core.simulate import simulate_sampled
from cndsc_core.timebase import period_ns
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.supervision import ExperimentError

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'run_experiment.py'
DURATION, DT = 1.0, 0.001

MODELS = {
    'noise': {'noise_std': (1e-3, 2e-3, 5e-3), 'seed': 5},
    'input': {'input_disturbance': ('step:amplitude=0.5,time=0.3',
                                    'sine:amplitude=0.2,frequency=20',
                                    'noise:std=0.1,cutoff=5', 'impulse:amplitude=3,time=0.5'),
              'seed': 2},
    'delays': {'delay_steps': 3, 'control_delay_steps': 2},
    'drops': {'drop_prob': 0.15, 'control_drop_prob': 0.1, 'seed': 9},
}


def graph_run(out, controller='dsc_pe', params=(), duration=DURATION, composed=True,
              **fields):
    """A run on the graph; composed (one container process, the cheaper start) unless the
    test needs otherwise: the layout records the same bytes (test_composed)."""
    with open('/dev/null', 'w') as quiet:
        summary = run_experiment(ExperimentSpec(example=1, controller=controller,
                                                duration=duration, out=out,
                                                params=list(params), composed=composed,
                                                **fields), progress=quiet)
    return summary, read_run(out / 'bag')


def in_process(plant=None, controller='dsc_pe', **fields):
    plant = plant or build_plant(1)
    settings = Disturbances.from_parameters(**{k: list(v) if isinstance(v, tuple) else v
                                               for k, v in fields.items()})
    return simulate_sampled(plant, build_controller(controller, plant), Sine(), DURATION, DT,
                            disturbances=settings)


@pytest.mark.graph
@pytest.mark.parametrize('model', sorted(MODELS))
def test_each_model_on_the_graph_equals_the_in_process_loop(model, tmp_path):
    summary, run = graph_run(tmp_path / 'run', **MODELS[model])
    loop = in_process(**MODELS[model])
    sent = ~loop.link['state_dropped']
    assert_array_equal(run.state.position, loop.x)  # the true state
    assert_array_equal(run.control['u'], loop.u[sent])
    assert_array_equal(run.measured.position, loop.link['measured'][sent])
    assert_array_equal(run.applied.value('u_applied', 'effort'), loop.link['u_applied'])
    assert_array_equal(run.applied.value('d', 'effort'), loop.link['d'])
    assert_array_equal(run.link.value('state_dropped') > 0.5, loop.link['state_dropped'])
    assert_array_equal(run.link.value('control_arrived') > 0.5, loop.link['control_arrived'])
    assert summary['disturbances']['active']
    assert summary['disturbances']['dropped_states'] == int((~sent).sum())
    for name, counts in summary['topics'].items():
        assert counts['published'] == counts['recorded'], name
    if model == 'drops':
        assert 100 < (~sent).sum() < 200 and len(run.control) == sent.sum()


@pytest.mark.graph
def test_model_mismatch_from_a_params_file(tmp_path):
    params = tmp_path / 'mismatch.yaml'
    params.write_text('plant:\n  ros__parameters:\n    g_factor: [1.5, 1.0, 0.7]\n')
    summary, run = graph_run(tmp_path / 'run', params=[params])
    nominal = build_plant(1)
    loop = simulate_sampled(build_plant(1, g_factor=[1.5, 1.0, 0.7]),
                            build_controller('dsc_pe', nominal), Sine(), DURATION, DT)
    assert_array_equal(run.control['u'], loop.u)
    assert not summary['disturbances']['active']  # a plant parameter: no link topics
    assert run.truth.value('g1')[0] == 1.5


@pytest.mark.graph
def test_same_seed_same_streams_other_seed_other_noise(tmp_path):
    settings = {'noise_std': (1e-3,), 'drop_prob': 0.05}
    _, first = graph_run(tmp_path / 'a', seed=1, **settings)
    _, again = graph_run(tmp_path / 'b', seed=1, **settings)
    _, other = graph_run(tmp_path / 'c', seed=2, **settings)
    for stream in ('state', 'measured', 'control', 'applied', 'link', 'diagnostics'):
        a, b = getattr(first, stream), getattr(again, stream)
        assert_array_equal(a.stamp_ns, b.stamp_ns)
        for field in ('position', 'velocity', 'effort'):
            assert_array_equal(getattr(a, field), getattr(b, field))
    assert not np.array_equal(disturbance_realisation(first)[1],
                              disturbance_realisation(other)[1])


@pytest.mark.graph
def test_a_noisy_run_records_what_the_controller_received(tmp_path):
    sigma = 1e-2
    summary, run = graph_run(tmp_path / 'run', noise_std=(sigma,), seed=3)
    noise = run.measured.position - run.state.position  # no delay: the same steps
    assert noise.std() == pytest.approx(sigma, rel=0.03)
    assert np.all(np.abs(noise.mean(axis=0)) < 4 * sigma / np.sqrt(len(noise)))
    # summary.json's RMS e1 is on the true state, not on what the controller saw
    e1_true = run.state.value('x1') - run.reference.value('yr')
    assert summary['rms_e1'] == pytest.approx(np.sqrt(np.mean(e1_true ** 2)), rel=1e-12)
    e1_seen = run.measured.value('x1') - run.reference.value('yr')
    assert abs(summary['rms_e1'] - np.sqrt(np.mean(e1_seen ** 2))) > 1e-4
    assert compute_metrics(run)['rms_e1'] == summary['rms_e1']
    saved = json.loads((tmp_path / 'run' / 'summary.json').read_text())
    assert saved['disturbances']['noise_std'] == [sigma] and saved['disturbances']['seed'] == 3
    analyze_run_dir(tmp_path / 'run', tmp_path / 'analysis')  # its report names the settings
    report = (tmp_path / 'analysis' / 'metrics.md').read_text()
    assert 'Disturbances: `noise_std` = [0.01]' in report and '`seed` = 3' in report
    assert 'metric are on the true state' in report


@pytest.mark.graph
def test_real_time_with_noise_and_drops(tmp_path):
    """Each step the plant ran applied that step's draws, however late the controller was.

    How well a loaded machine tracks is make bench's; beside a load the run may be stopped
    by the watchdog (test_realtime_load), and what it ran is checked the same way."""
    out = tmp_path / 'run'
    fields = {'noise_std': (1e-3,), 'drop_prob': 0.05, 'control_drop_prob': 0.05, 'seed': 4}
    try:
        summary, run = graph_run(out, mode='realtime', composed=False, **fields)
    except ExperimentError:
        summary, run = json.loads((out / 'summary.json').read_text()), read_run(out / 'bag')
        assert_ended_by_load(summary['fault'])
    else:
        assert summary['steps'] == 1000 and 0 < summary['fresh_control_ratio'] < 1
    assert summary['disturbances']['active'] and summary['disturbances']['seed'] == 4
    draws = Disturbances.from_parameters(**{k: list(v) if isinstance(v, tuple) else v
                                            for k, v in fields.items()}).realise(3, 1000, DT)
    period = period_ns(1 / DT)
    ran = run.link.stamp_ns // period  # every step the plant applied an input at
    assert len(ran) > 0 and np.all(ran == np.arange(len(ran)))
    assert_array_equal(run.link.value('state_dropped') > 0.5, draws.state_dropped[ran])
    assert_array_equal(run.applied.value('d', 'effort'), draws.input[ran])
    # What the plant takes up when a control arrives is one the control draw let through.
    passed = ~draws.control_dropped[run.control.stamp_ns // period]
    arrived = run.link.value('control_arrived') > 0.5
    held = (run.applied.value('u_applied', 'effort') - run.applied.value('d', 'effort'))[arrived]
    gap = np.abs(held[:, None] - run.control['u'][passed][None, :]).min(axis=1, initial=np.inf)
    assert np.all(gap <= 1e-9 * (1 + np.abs(held)))
    # The controller saw the true state plus that step's noise, at published steps the
    # link did not drop (a step the plant was late for is not published).
    seen = run.measured.stamp_ns // period
    assert len(seen) > 0 and not draws.state_dropped[seen].any()
    truth = run.state.position[np.searchsorted(run.state.stamp_ns // period, seen)]
    assert_array_equal(run.measured.position, truth + draws.noise[seen])


@pytest.mark.graph
def test_an_external_node_reads_what_the_link_delivers(tmp_path):
    """The orchestrator remaps an external command's /plant/state to /plant/measured."""
    node = ROOT / 'examples' / 'surface_law_node.py'
    with open('/dev/null', 'w') as quiet:
        run_experiment(ExperimentSpec(example=1, controller=None, duration=DURATION,
                                      out=tmp_path / 'run', noise_std=(1e-3,), seed=6,
                                      controller_command=f'{sys.executable} {node}'),
                       progress=quiet)
    run = read_run(tmp_path / 'run' / 'bag')
    spec = f'{ROOT / "examples" / "surface_law.py"}:SurfaceLaw'
    loop = simulate_sampled(build_plant(1), registry.create(spec, order=3), Sine(), DURATION,
                            DT, disturbances=Disturbances.from_parameters(noise_std=[1e-3],
                                                                          seed=6))
    assert_array_equal(run.control['u'], loop.u)


@pytest.mark.parametrize('options, message', [
    (['--noise-std', '-1'], '--noise-std: must be >= 0 (got -1.0)'),
    (['--noise-std', '1e-3,1e-3'], '--noise-std: needs one value or one per state, n = 3'),
    (['--drop-prob', '1'], '--drop-prob: must be in [0, 1) (got 1.0)'),
    (['--control-drop-prob', '-0.5'], '--control-drop-prob: must be in [0, 1)'),
    (['--delay-steps', '-2'], '--delay-steps: must be a whole number >= 0 (got -2)'),
    (['--control-delay-steps', '-1'], '--control-delay-steps: must be a whole number >= 0'),
    (['--seed', '-1'], '--seed: must be a whole number >= 0'),
    (['--input-disturbance', 'square:amplitude=1'], "--input-disturbance: unknown kind"),
    (['--input-disturbance', 'step:amplitude=1'], 'step needs time'),
])
def test_bad_values_exit_2_with_one_line_and_nothing_written(options, message, tmp_path,
                                                             capfd):
    """run_experiment.py's main in this process (the next test runs the script's own)."""
    out = tmp_path / 'run'
    result = script_main.call(script_main.load('run_experiment'), [
        '--example', '1', '--controller', 'dsc_pe', '--duration', '1', '--out', out,
        *options], capfd)
    assert result.returncode == 2
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and 'Traceback' not in result.stderr
    assert not out.exists()


def test_a_disturbance_parameter_in_params_is_refused(tmp_path):
    params = tmp_path / 'p.yaml'
    params.write_text('plant:\n  ros__parameters:\n    noise_std: [0.1]\n')
    result = subprocess.run([sys.executable, str(SCRIPT), '--example', '1', '--controller',
                             'dsc_pe', '--duration', '1', '--out', str(tmp_path / 'run'),
                             '--params', str(params)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2
    assert 'plant.noise_std is set by the run' in result.stderr and '--noise-std' in \
        result.stderr


@pytest.mark.graph
def test_ab_compare_gives_every_controller_the_same_realisation(tmp_path):
    out = tmp_path / 'ab'
    result = subprocess.run(
        [sys.executable, str(ROOT / 'scripts' / 'ab_compare.py'), '--example', '1',
         '--duration', '1', '--noise-std', '1e-3', '--drop-prob', '0.05',
         '--input-disturbance', 'noise:std=0.05', '--seed', '11', '--out', str(out)],
        capture_output=True, text=True, timeout=180)
    assert result.returncode == 0, result.stderr
    data = json.loads((out / 'metrics.json').read_text())
    assert data['disturbances']['noise_std'] == [1e-3] and data['disturbances']['seed'] == 11
    assert data['examples']['1']['checks']['disturbance_identical'] is True
    pe, classic = (read_run(out / f'ex1_{name}' / 'bag') for name in ('dsc_pe', 'dsc_classic'))
    assert not np.array_equal(pe.control['u'], classic.control['u'])
    for drawn_pe, drawn_classic in zip(disturbance_realisation(pe),
                                       disturbance_realisation(classic), strict=True):
        np.testing.assert_allclose(drawn_pe, drawn_classic, rtol=0, atol=1e-14)
    report = (out / 'report.md').read_text()
    assert '| same disturbances |' in report and '`seed` = 11' in report
    rows = [line for line in report.splitlines() if line.startswith('| 1 |')]
    assert len(rows) == 2 and all(row.endswith('| yes | yes | yes |') for row in rows)
