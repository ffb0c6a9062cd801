"""analyze.py and the analysis module: exact metrics of a synthetic run, real figures,
overlays of several runs, and bad input that writes nothing."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import bagfactory
import numpy as np
import pytest

from cndsc_analysis import analysis
from cndsc_analysis.bag import read_run

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'analyze.py'
DURATION, RATE = 2.0, 1000


def _env():
    env = dict(os.environ)
    src = [str(ROOT / 'src' / 'cndsc_core'), str(ROOT / 'src' / 'cndsc_analysis')]
    env['PYTHONPATH'] = os.pathsep.join(src + [env.get('PYTHONPATH', '')]).rstrip(os.pathsep)
    env['MPLBACKEND'] = 'Agg'
    return env


def analyze(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], env=_env(),
                          capture_output=True, text=True, timeout=60)


@pytest.fixture(scope='module')
def run_dir(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp('runs') / 'pe'
    bagfactory.write_run(run_dir, DURATION, RATE, summary={'example': 1, 'steps': 2001})
    return run_dir


@pytest.fixture(scope='module')
def analysed(run_dir, tmp_path_factory):
    out = tmp_path_factory.mktemp('out') / 'analysis'
    result = analyze(run_dir, '--out', out)
    assert result.returncode == 0, result.stderr
    return out, result


def test_metrics_are_the_known_numbers(analysed):
    out, _ = analysed
    m = json.loads((out / 'metrics.json').read_text())
    expected = bagfactory.expected_metrics(DURATION, RATE)
    # e1 = 0.01 sin t on t = 0..2 s: discrete RMS exactly, continuous RMS to sampling accuracy
    assert m['rms_e1'] == pytest.approx(expected['rms_e1'], rel=1e-12)
    assert m['rms_e1'] == pytest.approx(expected['rms_e1_analytic'], rel=1e-3)
    assert m['rms_e1'] == pytest.approx(0.01 * math.sqrt(0.5 - math.sin(4.0) / 8.0), rel=1e-3)
    assert m['rms_e1_second_half'] == pytest.approx(expected['rms_e1_second_half'], rel=1e-12)
    # ∫_1^2 (0.01 sin t)^2 dt = 1e-4 (1/2 − (sin 4 − sin 2)/4): RMS over the second half
    second = 0.01 * math.sqrt(0.5 - (math.sin(4.0) - math.sin(2.0)) / 4.0)
    assert m['rms_e1_second_half'] == pytest.approx(second, rel=2e-3)
    assert m['max_abs_e1_after_1s'] == pytest.approx(0.01, rel=1e-6)  # sin peaks at π/2
    assert m['iae_e1'] == pytest.approx(expected['iae_e1_analytic'], rel=1e-6)
    for i, offset in ((1, 0.1), (2, 0.2), (3, 0.3)):
        assert m[f'rms_f_err{i}'] == pytest.approx(offset, rel=1e-9)
        assert m[f'final_w_norm{i}'] == pytest.approx(i * (1 - math.exp(-DURATION)), rel=1e-12)
    assert m['max_abs_u'] == pytest.approx(4.0, rel=1e-12)
    assert m['e1_diagnostic_max_deviation'] < 1e-12
    assert m['controller'] == 'dsc_pe'
    assert m['samples'] == 2001
    assert m['message_counts']['/controller/diagnostics'] == 2001
    assert m['summary'] == {'example': 1, 'steps': 2001}


def test_metrics_markdown_table(analysed):
    out, result = analysed
    text = (out / 'metrics.md').read_text()
    assert '| metric | DSC-PE |' in text
    assert '| RMS e1 | 0.00' in text
    assert '| max \\|u\\| | 4 |' in text
    rows = [line for line in text.splitlines() if line.startswith('|')]
    assert len(rows) >= 14
    assert all(line.count('|') - line.count('\\|') == 3 for line in rows), rows
    assert 'RMS e1' in result.stdout


def _png_is_a_real_figure(path):
    import matplotlib.image

    data = path.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n'
    assert len(data) > 20_000
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 400 and image.shape[1] > 600
    assert float(np.std(image[..., :3])) > 0.02                      # not a blank page
    assert len(np.unique(image[..., :3].reshape(-1, 3), axis=0)) > 50  # lines, text, colours


def test_figures_exist_and_are_non_trivial(analysed):
    out, _ = analysed
    for name in analysis.FIGURES:
        _png_is_a_real_figure(out / name)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [*analysis.FIGURES, 'metrics.json', 'metrics.md'])


def test_overlay_of_two_controllers(tmp_path):
    pe = read_run(bagfactory.write_run(tmp_path / 'pe', 0.5, 200, kind='dsc_pe'))
    classic = read_run(bagfactory.write_run(tmp_path / 'classic', 0.5, 200,
                                            kind='dsc_classic'))
    assert [analysis.run_label(r) for r in (pe, classic)] == ['DSC-PE', 'DSC-CLASSIC']
    paths = analysis.write_figures([pe, classic], tmp_path,
                                   prefix='ab_')
    for path in paths:
        _png_is_a_real_figure(path)
    table = analysis.metrics_markdown([analysis.compute_metrics(pe),
                                       analysis.compute_metrics(classic)])
    assert table.splitlines()[0] == '| metric | DSC-PE | DSC-CLASSIC |'
    assert 'final ‖ŵ3‖' in table
    # DSC-CLASSIC diagnostics carry no nu/z/x_hat: the reader and metrics do not need them
    assert 'nu1' not in classic.diagnostics and 'nu1' in pe.diagnostics


def test_existing_output_dir_is_updated_in_place(run_dir, tmp_path):
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'keep.txt').write_text('mine')
    assert analyze(run_dir, '--out', out).returncode == 0
    assert (out / 'keep.txt').read_text() == 'mine'
    assert (out / 'metrics.json').is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith('.out.tmp')]


def test_help():
    result = analyze('--help')
    assert result.returncode == 0
    assert '--out' in result.stdout


# ----------------------------------------------------------------------------- bad input


def _copy(src, dst):
    dst.mkdir(parents=True)
    for item in Path(src).iterdir():
        if item.is_dir():
            _copy(item, dst / item.name)
        else:
            (dst / item.name).write_bytes(item.read_bytes())
    return dst


def _truncate(run):
    mcap = next((run / 'bag').glob('*.mcap'))
    os.truncate(mcap, mcap.stat().st_size // 2)
    return mcap


def _corrupt(run):
    mcap = next((run / 'bag').glob('*.mcap'))
    data = bytearray(mcap.read_bytes())
    data[100:4000] = os.urandom(3900)
    mcap.write_bytes(bytes(data))
    return mcap


def _no_metadata(run):
    (run / 'bag' / 'metadata.yaml').unlink()
    return run / 'bag' / 'metadata.yaml'


def _bad_summary(run):
    (run / 'summary.json').write_text('{"example": 1,')
    return run / 'summary.json'


def _empty_bag_dir(run):
    for item in (run / 'bag').iterdir():
        item.unlink()
    return run / 'bag'


@pytest.mark.parametrize('damage', [_truncate, _corrupt, _no_metadata, _bad_summary,
                                    _empty_bag_dir])
def test_damaged_run_writes_nothing(run_dir, tmp_path, damage):
    run = _copy(run_dir, tmp_path / 'run')
    named = damage(run)
    out = tmp_path / 'out'
    result = analyze(run, '--out', out)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert str(named) in lines[0]
    assert 'Traceback' not in result.stderr
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir()] == ['run']


def test_missing_run_dir(tmp_path):
    result = analyze(tmp_path / 'nothing', '--out', tmp_path / 'out')
    assert result.returncode == 2
    assert str(tmp_path / 'nothing') in result.stderr
    assert not (tmp_path / 'out').exists()


def test_foreign_bag(tmp_path):
    bagfactory.write_foreign_bag(tmp_path / 'run' / 'bag')
    result = analyze(tmp_path / 'run', '--out', tmp_path / 'out')
    assert result.returncode == 2
    assert 'not a cndsc run bag' in result.stderr and 'bag.mcap' in result.stderr
    assert not (tmp_path / 'out').exists()


def test_missing_topic(tmp_path):
    bagfactory.write_run(tmp_path / 'run', 0.1, 100, omit=['/controller/diagnostics'])
    result = analyze(tmp_path / 'run', '--out', tmp_path / 'out')
    assert result.returncode == 2
    assert '/controller/diagnostics' in result.stderr and 'bag.mcap' in result.stderr
    assert not (tmp_path / 'out').exists()
