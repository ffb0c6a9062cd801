"""scripts/reevaluate.py: a recorded trajectory fed in lockstep to a real controller node."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cndsc_analysis.bag import read_run
from cndsc_core import topics
from cndsc_core.builders import build_controller
from cndsc_core.plants import EXAMPLES, KnownGains
from cndsc_core.timebase import seconds
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.orchestration import run_experiment

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'reevaluate.py'
DURATION = 1.0
RECORDED = {topics.STATE.name, topics.REFERENCE.name, topics.CONTROL.name,
            topics.DIAGNOSTICS.name}


def reevaluate(*args, timeout=90):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT)


@pytest.fixture(scope='module')
def source(tmp_path_factory):
    """A DSC-PE run of example 1 on the node graph, composed (one container process, the
    cheaper start; the layout records the same bytes, test_composed)."""
    out = tmp_path_factory.mktemp('reeval') / 'ex1_dsc_pe'
    with open('/dev/null', 'w') as devnull:
        run_experiment(ExperimentSpec(example=1, controller='dsc_pe', duration=DURATION,
                                      out=out, composed=True), progress=devnull)
    return out


@pytest.fixture(scope='module')
def reevaluated(source, tmp_path_factory):
    """Kind → output directory of re-evaluating the source with that controller."""
    root = tmp_path_factory.mktemp('reeval_out')
    outs = {}
    for kind in ('dsc_pe', 'dsc_classic'):
        out = root / kind
        result = reevaluate(source, '--controller', kind, '--out', out, '--quiet')
        assert result.returncode == 0, result.stderr
        outs[kind] = out
    return outs


@pytest.mark.graph
def test_same_controller_reproduces_the_recorded_control(source, reevaluated):
    original, new = read_run(source / 'bag'), read_run(
        reevaluated['dsc_pe'] / 'bag', required=RECORDED)
    assert set(new.streams) == RECORDED
    steps = round(DURATION * 1000)
    for name in RECORDED:
        assert len(new.streams[name]) == steps + 1
    np.testing.assert_array_equal(new.control.stamp_ns, original.control.stamp_ns)
    assert np.max(np.abs(new.control['u'] - original.control['u'])) <= 1e-9
    assert np.max(np.abs(original.control['u'])) > 1.0  # a real control, not zeros
    assert new.diagnostics.names == original.diagnostics.names
    assert np.max(np.abs(new.diagnostics.position - original.diagnostics.position)) <= 1e-9
    # the inputs in the new bag are the recorded ones
    np.testing.assert_array_equal(new.state.position, original.state.position)
    np.testing.assert_array_equal(new.reference.velocity, original.reference.velocity)
    comparison = json.loads((reevaluated['dsc_pe'] / 'comparison.json').read_text())
    assert comparison['u']['max_abs_diff'] <= 1e-9
    assert comparison['steps_compared'] == steps + 1
    assert comparison['inputs_identical'] is True
    for entry in comparison['f_hat'].values():
        assert entry['ratio'] == pytest.approx(1.0, abs=1e-12)


@pytest.mark.graph
def test_other_controller_differs_and_matches_the_law(source, reevaluated):
    original = read_run(source / 'bag')
    new = read_run(reevaluated['dsc_classic'] / 'bag', required=RECORDED)
    assert new.controller == 'dsc_classic'
    du = new.control['u'] - original.control['u']
    assert np.max(np.abs(du)) > 1e-3
    # the node's u is DSC-CLASSIC's law on the recorded inputs (computed here, in process)
    law = build_controller('dsc_classic', KnownGains(EXAMPLES[1]['g']))
    x = np.column_stack([original.state[f'x{i}'] for i in (1, 2, 3)])
    yr, dyr = original.reference['yr'], original.reference_rate
    u = [law.step_values(t, xk, a, b, seconds(1_000_000))[0]
         for t, xk, a, b in zip(original.state.t, x, yr, dyr, strict=True)]
    assert np.max(np.abs(np.asarray(u) - new.control['u'])) <= 1e-9
    comparison = json.loads((reevaluated['dsc_classic'] / 'comparison.json').read_text())
    assert comparison['u']['rms_diff'] == pytest.approx(float(np.sqrt(np.mean(du ** 2))),
                                                        rel=1e-12)
    truth = original.truth
    for i in (1, 2, 3):
        entry = comparison['f_hat'][str(i)]
        for label, run in (('original', original), ('reevaluated', new)):
            err = run.diagnostics[f'f_hat{i}'] - truth[f'f{i}']
            assert entry[f'rms_err_{label}'] == pytest.approx(
                float(np.sqrt(np.mean(err ** 2))), rel=1e-12)
    report = (reevaluated['dsc_classic'] / 'comparison.md').read_text()
    assert 'original (DSC-PE)' in report and 're-evaluated (DSC-CLASSIC)' in report
    assert f'{comparison["u"]["rms_diff"]:.6g}' in report
    assert (reevaluated['dsc_classic'] / 'comparison.png').stat().st_size > 20_000


@pytest.mark.graph
def test_bad_input_exit_2_and_write_nothing(source, tmp_path):
    out = tmp_path / 'out'
    bare = tmp_path / 'bare_bag'
    shutil.copytree(source / 'bag', bare)  # no summary.json: the example is unknown
    for args, message in [
        ([tmp_path / 'missing', '--controller', 'dsc_pe'], 'no such bag directory'),
        ([source, '--controller', 'dsc_x'], '--controller: dsc_x: not a registered controller'),
        ([source, '--controller', 'dsc_pe', '--example', '5'], 'invalid choice'),
        ([bare, '--controller', 'dsc_pe'], '--example: required'),
        ([source, '--controller', 'dsc_pe', '--step-timeout', '0'], '--step-timeout'),
    ]:
        result = reevaluate(*args, '--out', out)
        assert result.returncode == 2, (args, result.stderr)
        assert message in result.stderr, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1
        assert not out.exists()
    out.mkdir()
    result = reevaluate(source, '--controller', 'dsc_pe', '--out', out)
    assert result.returncode == 2 and 'exists' in result.stderr
    assert list(out.iterdir()) == []


def test_help():
    result = reevaluate('--help')
    assert result.returncode == 0 and '--controller' in result.stdout
