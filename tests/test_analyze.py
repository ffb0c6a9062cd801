"""analyze.py and the analysis modules: exact metrics of a synthetic run, real figures,
overlays of several runs, one metric table for every report, no ROS needed, and bad input
that writes nothing."""

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import bagfactory
import numpy as np
import pytest
import script_main

from cndsc_analysis import figures, metrics, reports
from cndsc_analysis.bag import Run, Stream, read_run
from cndsc_analysis.metrics import METRICS, Metric, compute_metrics, format_value
from cndsc_core import topics
from cndsc_core.builders import build_controller, build_plant
from cndsc_core.reference import Sine
from cndsc_core.simulate import simulate_sampled, tracking_metrics
from cndsc_core.timebase import seconds

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'analyze.py'
DURATION, RATE = 2.0, 1000

#: Runs a script (argv[1], its arguments after it) in a process that cannot import ROS: rclpy,
#: the message packages and the cndsc packages built on them. Any attempt, even one the
#: script would catch, is reported on stderr.
NO_ROS = textwrap.dedent('''
    import runpy, sys
    PREFIXES = ('rclpy', 'rcl', 'rmw', 'rosidl', 'rpyutils', 'ament', 'cndsc_runtime',
                'cndsc_tools', 'cndsc_plant', 'cndsc_reference', 'cndsc_controller')

    def is_ros(name):
        top = name.partition('.')[0]
        return top.startswith(PREFIXES) or top.endswith(('_msgs', '_interfaces'))

    class NoRos:
        attempts = []

        def find_spec(self, name, path=None, target=None):
            if is_ros(name):
                self.attempts.append(name)
                raise ModuleNotFoundError(f'No module named {name!r} (no ROS here)')
            return None

    loaded = sorted(name for name in sys.modules if is_ros(name))
    assert not loaded, f'imported before the script: {loaded}'
    sys.meta_path.insert(0, NoRos())
    sys.argv = sys.argv[1:]
    try:
        runpy.run_path(sys.argv[0], run_name='__main__')
    finally:
        if NoRos.attempts:
            print('ROS imports attempted: ' + ', '.join(NoRos.attempts), file=sys.stderr)
''')


def _env():
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join([str(ROOT / 'src' / 'cndsc_core'),
                                         str(ROOT / 'src' / 'cndsc_analysis')])
    env['MPLBACKEND'] = 'Agg'
    return env


def no_ros(script, *args):
    """Run ``script`` with ``args`` where ROS cannot be imported (see :data:`NO_ROS`)."""
    return subprocess.run([sys.executable, '-c', NO_ROS, str(script), *map(str, args)],
                          env=_env(), capture_output=True, text=True, timeout=60)


def analyze(*args):
    """analyze.py with ``args``, always without ROS; an attempted ROS import fails the test."""
    result = no_ros(SCRIPT, *args)
    assert 'ROS imports attempted' not in result.stderr, result.stderr
    return result


ANALYZE = script_main.load('analyze')


@pytest.fixture
def analyze_here(capfd):
    """analyze.py's ``main`` in this process, for tests of what it writes and prints rather
    than of its process (which runs without ROS: :func:`analyze`); returns what
    :func:`analyze` returns."""
    return lambda *args: script_main.call(ANALYZE, args, capfd)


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


def test_the_no_ros_process_cannot_import_ros(tmp_path):
    script = tmp_path / 'uses_ros.py'
    script.write_text('import sys\ntry:\n    import rclpy\nexcept ImportError:\n'
                      '    sys.exit(3)\nsys.exit(0)\n')
    result = no_ros(script)
    assert result.returncode == 3, result.stderr
    assert 'ROS imports attempted: rclpy' in result.stderr
    assert 'ROS imports attempted' not in no_ros(SCRIPT, '--help').stderr


def test_analyze_runs_without_ros(analysed):
    out, result = analysed
    assert result.returncode == 0 and result.stderr == ''
    assert (out / 'metrics.json').is_file()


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
    m = json.loads((out / 'metrics.json').read_text())
    shown = {cells[0]: cells[1] for cells in map(_cells, rows[2:])}
    assert shown == {_escape(heading): format_value(m[key])
                     for key, heading, _metric in metrics.metric_rows([m])}


def _cells(row):
    """The cells of a Markdown table row (escaped pipes stay in their cell)."""
    return row[2:-2].split(' | ')


def _escape(text):
    return text.replace('|', '\\|')


def colour_count(image):
    """The number of distinct RGB colours of an 8-bit image as matplotlib reads it (values
    k/255): one integer per pixel, which np.unique counts far sooner than rows of three."""
    rgb = np.round(image[..., :3] * 255).astype(np.uint32)
    return len(np.unique((rgb[..., 0] << 16) | (rgb[..., 1] << 8) | rgb[..., 2]))


def _png_is_a_real_figure(path, min_height=400):
    import matplotlib.image

    data = path.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n'
    assert len(data) > 20_000
    image = matplotlib.image.imread(path)
    assert image.shape[0] > min_height and image.shape[1] > 600
    assert float(np.std(image[..., :3])) > 0.02                      # not a blank page
    assert colour_count(image) > 50  # lines, text, colours


def test_figures_exist_and_are_non_trivial(analysed):
    out, _ = analysed
    for name in figures.FIGURES:
        _png_is_a_real_figure(out / name)
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [*figures.FIGURES, 'metrics.json', 'metrics.md'])


def test_overlay_of_two_controllers(tmp_path):
    pe = read_run(bagfactory.write_run(tmp_path / 'pe', 0.5, 200, kind='dsc_pe'))
    classic = read_run(bagfactory.write_run(tmp_path / 'classic', 0.5, 200,
                                            kind='dsc_classic'))
    assert [figures.run_label(r) for r in (pe, classic)] == ['DSC-PE', 'DSC-CLASSIC']
    paths = figures.write_figures([pe, classic], tmp_path, prefix='ab_')
    for path in paths:
        _png_is_a_real_figure(path)
    table = metrics.metrics_markdown([compute_metrics(pe), compute_metrics(classic)])
    assert table.splitlines()[0] == '| metric | DSC-PE | DSC-CLASSIC |'
    assert 'final ‖ŵ3‖' in table
    # DSC-CLASSIC diagnostics carry no nu/z/x_hat: the reader and metrics do not need them
    assert 'nu1' not in classic.diagnostics and 'nu1' in pe.diagnostics


# ----------------------------------------------------------------------------- one table


@pytest.fixture(scope='module')
def two_metrics(tmp_path_factory):
    root = tmp_path_factory.mktemp('two')
    return tuple(compute_metrics(read_run(bagfactory.write_run(root / kind, 1.2, 100,
                                                               kind=kind)))
                 for kind in ('dsc_pe', 'dsc_classic'))


def test_single_run_and_ab_tables_are_the_one_metric_table(two_metrics):
    pe, classic = two_metrics
    single = metrics.metrics_markdown([pe, classic]).splitlines()
    ab = reports.ab_table(pe, classic).splitlines()
    assert single[0] == '| metric | DSC-PE | DSC-CLASSIC |'
    assert ab[0] == '| metric | DSC-PE | DSC-CLASSIC | PE / CLASSIC |'
    expected = [(key, _escape(heading), metric) for metric in METRICS
                for key, heading in metric.rows(3)]
    assert len(single) == len(ab) == 2 + len(expected)
    ratios = reports.metric_ratios(pe, classic)
    assert set(ratios) == {key for key, _heading, metric in expected if metric.ratio}
    for (key, heading, metric), row, ab_row in zip(expected, single[2:], ab[2:], strict=True):
        assert _cells(row) == [heading, format_value(pe[key]), format_value(classic[key])]
        assert _cells(ab_row) == _cells(row) + [format_value(ratios[key]) if metric.ratio
                                                else '']
    assert reports.format_value is metrics.format_value


def test_reports_follow_the_metric_table(two_metrics, monkeypatch):
    pe, classic = two_metrics
    monkeypatch.setattr(metrics, 'METRICS', (Metric('iae_e1', 'area', unit='m s', ratio=False),
                                             Metric('rms_f_err', 'f{i} error')))
    single = metrics.metrics_markdown(pe).splitlines()[2:]
    ab = reports.ab_table(pe, classic).splitlines()[2:]
    headings = ['area [m s]', 'f1 error', 'f2 error', 'f3 error']
    assert [_cells(row)[0] for row in single] == [_cells(row)[0] for row in ab] == headings
    assert _cells(ab[0])[3] == ''
    assert list(reports.metric_ratios(pe, classic)) == ['rms_f_err1', 'rms_f_err2', 'rms_f_err3']


def test_one_formatter():
    assert format_value(None) == '–' and format_value(3) == '3' and format_value(True) == 'True'
    assert format_value(0.0) == '0' and format_value(0.0123456789) == '0.0123457'
    assert format_value(12345.678) == '12345.7' and format_value(123456.7) == '1.23457e+05'
    assert format_value(1.5e-7) == '1.50000e-07' and format_value(float('inf')) == 'inf'


# ----------------------------------------------------------------------------- one definition


def _run_of(loop, kind, period_ns):
    """The Run a recorder would hold for an in-process loop: the same arrays, as streams."""
    stamps = np.arange(len(loop.t), dtype=np.int64) * period_ns
    none = np.zeros((len(loop.t), 0))
    n = loop.x.shape[1]

    def stream(topic, names, position=none, velocity=none, effort=none, frame_id=''):
        return Stream(topic.name, topic.type, stamps, stamps, tuple(names), position, velocity,
                      effort, (frame_id,), 'in-process')

    diag = list(loop.diagnostics)
    streams = [
        Stream(topics.CLOCK.name, topics.CLOCK.type, stamps, stamps),
        stream(topics.STATE, [f'x{i}' for i in range(1, n + 1)], loop.x),
        stream(topics.TRUTH, [f'{p}{i}' for p in 'fg' for i in range(1, n + 1)],
               np.hstack([loop.f, loop.g])),
        stream(topics.REFERENCE, ['yr'], loop.y_r[:, None], loop.dy_r[:, None]),
        stream(topics.CONTROL, ['u'], effort=loop.u[:, None]),
        stream(topics.DIAGNOSTICS, diag, np.column_stack([loop.diagnostics[d] for d in diag]),
               frame_id=kind),
    ]
    return Run(Path('in-process'), {s.topic: s for s in streams})


def test_tracking_metrics_and_compute_metrics_agree_on_the_same_loop():
    """The in-process loop's tracking_metrics and compute_metrics of the same arrays as a
    run: bit for bit."""
    period_ns = 1_000_000
    plant = build_plant(1)
    loop = simulate_sampled(plant, build_controller('dsc_pe', plant), Sine(), 1.2,
                            seconds(period_ns))
    run = _run_of(loop, 'dsc_pe', period_ns)
    m = compute_metrics(run)
    core = tracking_metrics(loop.t, loop.e1)
    assert (m['rms_e1'], m['max_abs_e1_after_1s']) == (core['rms_e1'],
                                                      core['max_abs_e1_after_1s'])
    assert m['samples'] == 1201 and m['e1_diagnostic_max_deviation'] == 0.0
    assert m['rms_e1'] > 1e-3 and m['max_abs_e1_after_1s'] < m['rms_e1']


def test_compute_metrics_takes_them_from_tracking_metrics(two_metrics, tmp_path, monkeypatch):
    run = read_run(bagfactory.write_run(tmp_path / 'run', 1.2, 100))
    seen = []

    def fake(t, e1):
        seen.append((t, e1))
        return {'rms_e1': 1.5, 'max_abs_e1_after_1s': 2.5}

    monkeypatch.setattr(metrics, 'tracking_metrics', fake)
    m = compute_metrics(run)
    assert (m['rms_e1'], m['max_abs_e1_after_1s']) == (1.5, 2.5)
    t, _y, _yr, e1 = metrics.tracking_error(run)
    assert len(seen) == 1
    np.testing.assert_array_equal(seen[0][0], t)
    np.testing.assert_array_equal(seen[0][1], e1)
    assert tracking_metrics(t[t < 1.0], e1[t < 1.0])['max_abs_e1_after_1s'] is None
    assert two_metrics[0]['rms_e1'] == tracking_metrics(t, e1)['rms_e1']


def test_existing_output_dir_is_updated_in_place(run_dir, tmp_path, analyze_here):
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'keep.txt').write_text('mine')
    assert analyze_here(run_dir, '--out', out).returncode == 0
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
def test_damaged_run_writes_nothing(run_dir, tmp_path, damage, analyze_here):
    run = _copy(run_dir, tmp_path / 'run')
    named = damage(run)
    out = tmp_path / 'out'
    result = analyze_here(run, '--out', out)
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


def test_foreign_bag(tmp_path, analyze_here):
    bagfactory.write_foreign_bag(tmp_path / 'run' / 'bag')
    result = analyze_here(tmp_path / 'run', '--out', tmp_path / 'out')
    assert result.returncode == 2
    assert 'not a cndsc run bag' in result.stderr and 'bag.mcap' in result.stderr
    assert not (tmp_path / 'out').exists()


def test_missing_topic(tmp_path, analyze_here):
    bagfactory.write_run(tmp_path / 'run', 0.1, 100, omit=['/control'])
    result = analyze_here(tmp_path / 'run', '--out', tmp_path / 'out')
    assert result.returncode == 2
    assert '/control' in result.stderr and 'bag.mcap' in result.stderr
    assert not (tmp_path / 'out').exists()


# ----------------------------------------------------------------------------- any controller
# A controller may publish any diagnostics or none: what needs a missing one is left out with
# a note (metrics.json, metrics.md, stdout), never an error; labels fall back to its name.

DIAG_KEYS = [f'{key}{i}' for key in ('rms_f_err', 'final_w_norm') for i in (1, 2, 3)]
NO_DIAGNOSTICS = 'the bag has no /controller/diagnostics messages'

#: name → (write_run keywords, label, omitted keys, a note fragment, figures drawn)
CONTROLLERS = {
    # (a) the topic is recorded but holds no messages; the label comes from summary.json
    'silent': (dict(kind='pd_law', diagnostics=(), summary={'controller': 'pd_law'}),
               'pd_law', [*DIAG_KEYS, 'e1_diagnostic_max_deviation'], NO_DIAGNOSTICS,
               ['tracking.png', 'states_and_input.png']),
    # ... or no such topic in the bag at all (an external controller), nor a summary
    'external': (dict(omit=[topics.DIAGNOSTICS.name]), 'unknown controller',
                 [*DIAG_KEYS, 'e1_diagnostic_max_deviation'], NO_DIAGNOSTICS,
                 ['tracking.png', 'states_and_input.png']),
    # (b) only an e1 (and a custom u_p) diagnostic, (c) under its own frame_id
    'pd_law': (dict(kind='pd_law', diagnostics=('e1', 'u_p')), 'pd_law', DIAG_KEYS,
               '/controller/diagnostics has no f_hat1, f_hat2, f_hat3',
               ['tracking.png', 'states_and_input.png']),
    # some networks only: DSC with f̂2 alone
    'partial': (dict(kind='dsc_f2', diagnostics=('e1', 'f_hat2', 'w_norm2')), 'dsc_f2',
                ['rms_f_err1', 'rms_f_err3', 'final_w_norm1', 'final_w_norm3'],
                '/controller/diagnostics has no w_norm1, w_norm3', list(figures.FIGURES)),
}


@pytest.fixture(scope='module')
def custom_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp('custom')
    for name, (kwargs, *_rest) in CONTROLLERS.items():
        bagfactory.write_run(root / name, 1.2, 100, **kwargs)
    return root


@pytest.fixture(scope='module')
def full_keys(two_metrics):
    return set(two_metrics[0])


@pytest.mark.parametrize('name', CONTROLLERS)
def test_analyze_any_controller(custom_runs, tmp_path, name, analyze_here):
    _kwargs, label, omitted, fragment, drawn = CONTROLLERS[name]
    out = tmp_path / 'out'
    result = analyze_here(custom_runs / name, '--out', out)
    assert result.returncode == 0, result.stderr
    assert result.stderr == ''
    m = json.loads((out / 'metrics.json').read_text())
    assert sorted(m['omitted']) == sorted(omitted)
    assert m['figures'] == drawn
    assert sorted(p.name for p in out.iterdir()) == sorted([*drawn, 'metrics.json',
                                                            'metrics.md'])
    for figure in drawn:
        _png_is_a_real_figure(out / figure, 300)  # one panel: 340 px high
    skipped = [f for f in figures.FIGURES if f not in drawn]
    assert len(m['notes']) == len({m['omitted'][k].split(' has no ')[0] + k.rstrip('123')
                                   for k in omitted}) + len(skipped)
    assert any(fragment in note for note in m['notes']), m['notes']
    for figure in skipped:
        assert any(note.startswith(f'{figure}: not drawn') for note in m['notes'])
    stdout_notes = [line.removeprefix('note: ') for line in result.stdout.splitlines()
                    if line.startswith('note: ')]
    assert stdout_notes == m['notes']
    text = (out / 'metrics.md').read_text()
    assert text.startswith(f'# Metrics: {label} (')
    assert f'| metric | {label} |' in text
    assert text.endswith('Notes:\n\n' + ''.join(f'- {note}\n' for note in m['notes']))
    for key in ('rms_e1', 'rms_e1_second_half', 'max_abs_e1_after_1s', 'iae_e1',
                'max_abs_u'):
        assert isinstance(m[key], float) and math.isfinite(m[key])


def test_compute_metrics_omits_exactly_what_needs_a_missing_diagnostic(custom_runs,
                                                                        full_keys):
    expected = {name: set(spec[2]) for name, spec in CONTROLLERS.items()}
    for name, omitted in expected.items():
        m = compute_metrics(read_run(custom_runs / name))
        assert full_keys - set(m) == omitted, name
        assert set(m['omitted']) == omitted, name
        assert not any(isinstance(v, float) and math.isnan(v) for v in m.values())
    m = compute_metrics(read_run(custom_runs / 'partial'))
    assert m['omitted'] == {'rms_f_err1': '/controller/diagnostics has no f_hat1',
                            'rms_f_err3': '/controller/diagnostics has no f_hat3',
                            'final_w_norm1': '/controller/diagnostics has no w_norm1',
                            'final_w_norm3': '/controller/diagnostics has no w_norm3'}
    assert m['notes'] == [
        'RMS(f̂1 − f1), RMS(f̂3 − f3): left out (/controller/diagnostics has no f_hat1, '
        'f_hat3)',
        'final ‖ŵ1‖, final ‖ŵ3‖: left out (/controller/diagnostics has no w_norm1, w_norm3)']
    assert m['rms_f_err2'] == pytest.approx(0.2, rel=1e-9)
    assert m['final_w_norm2'] == pytest.approx(2 * (1 - math.exp(-1.2)), rel=1e-12)
    pd = compute_metrics(read_run(custom_runs / 'pd_law'))
    assert pd['controller'] == 'pd_law' and pd['e1_diagnostic_max_deviation'] < 1e-12
    assert compute_metrics(read_run(custom_runs / 'silent'))['controller'] == ''


def spy_on_panels(monkeypatch):
    """The axes of every figure drawn from now on, one list per figure."""
    panels = []
    real = figures._figure

    def spy(rows, height=2.6):
        fig, axes = real(rows, height)
        panels.append(axes)
        return fig, axes

    monkeypatch.setattr(figures, '_figure', spy)
    return panels


def test_function_estimate_panels_only_for_published_f_hat(custom_runs, tmp_path,
                                                           monkeypatch):
    panels = spy_on_panels(monkeypatch)
    run = read_run(custom_runs / 'partial')
    notes = []
    paths = figures.write_figures(run, tmp_path, notes=notes)
    assert [p.name for p in paths] == list(figures.FIGURES) and notes == []
    assert [len(axes) for axes in panels] == [2, 1, 1, 4]  # states: x1..x3 and u
    assert panels[1][0].get_title() == 'Weight norm of network 2'
    assert panels[2][0].get_ylabel() == '$f_2$, $\\hat f_2$'
    pd = read_run(custom_runs / 'pd_law')
    paths = figures.write_figures([run, pd], tmp_path, prefix='ab_', notes=notes)
    assert [p.name for p in paths] == [f'ab_{f}' for f in figures.FIGURES] and notes == []
    paths = figures.write_figures(pd, tmp_path, prefix='pd_', notes=notes)
    assert [p.name for p in paths] == ['pd_tracking.png', 'pd_states_and_input.png']
    assert notes == ['pd_weight_norms.png: not drawn (the run publishes no w_norm diagnostic)',
                     'pd_function_estimates.png: not drawn (the run publishes no f_hat '
                     'diagnostic)']


def test_states_figure_draws_each_command_from_the_surface_errors(tmp_path, monkeypatch):
    """x_i^c = x_i − e_i where the controller reports e_i (i >= 2); the data drawn are those."""
    run = read_run(bagfactory.write_run(tmp_path / 'run', 1.2, 100))
    panels = spy_on_panels(monkeypatch)
    figures.plot_states_and_input(run, tmp_path / 'states.png')
    axes = panels[0]
    assert len(axes) == run.order + 1
    dashed = [line for line in axes[1].get_lines() if line.get_linestyle() == '--']
    assert len(dashed) == 1 and len(axes[0].get_lines()) == 2  # y_r and x1, no command
    expected = run.state.position[:, 1] - run.diagnostics['e2']
    np.testing.assert_array_equal(dashed[0].get_ydata(), expected)
    assert axes[-1].get_yscale() == 'symlog'
    np.testing.assert_array_equal(axes[-1].get_lines()[0].get_ydata(), run.control['u'])
    _png_is_a_real_figure(tmp_path / 'states.png', 300)


def test_labels_fall_back_to_the_controller_name(custom_runs, two_metrics):
    pd = read_run(custom_runs / 'pd_law')
    assert figures.run_label(pd) == 'pd_law'
    assert figures.run_label(read_run(custom_runs / 'silent')) == 'unknown controller'
    assert metrics.kind_label('dsc_pe') == 'DSC-PE' and metrics.kind_label('pd_law') == 'pd_law'
    assert metrics.controller_label({'controller': '', 'summary': {'controller': 'mine'}}) == \
        'mine'
    table = metrics.metrics_markdown([two_metrics[0], compute_metrics(pd)])
    assert table.splitlines()[0] == '| metric | DSC-PE | pd_law |'


@pytest.fixture(scope='module')
def pe_and_pd(custom_runs, tmp_path_factory):
    pe = read_run(bagfactory.write_run(tmp_path_factory.mktemp('pe') / 'pe', 1.2, 100))
    pd = read_run(custom_runs / 'pd_law')
    return pe, pd


def _ab_data(pe_metrics, pd_metrics, figure_notes=()):
    summary = {'steps': 120, 'wall_time_s': 1.0, 'steps_per_s': 120.0}
    checks = {'reference_stamps_identical': True, 'reference_max_abs_diff': 0.0,
              'initial_state_identical': True}
    example = {'presets': ['/x/cndsc_plant/config/example1.yaml'],
               'runs': {'dsc_pe': {'dir': 'ex1_dsc_pe', 'summary': summary,
                                   'metrics': pe_metrics},
                        'pd_law': {'dir': 'ex1_pd_law', 'summary': summary,
                                   'metrics': pd_metrics}},
               'ratios': reports.metric_ratios(pe_metrics, pd_metrics), 'checks': checks,
               'figures': ['ex1_tracking.png'], 'figure_notes': list(figure_notes)}
    return {'command': 'ab_compare.py', 'cwd': '/w', 'created': 'now', 'duration_s': 1.2,
            'rate_hz': 100.0, 'mode': 'lockstep', 'reference': 'sine', 'params': [],
            'wall_time_s': 2.0, 'examples': {'1': example}}


def test_ab_report_of_dsc_pe_against_a_pd_law(pe_and_pd, tmp_path):
    pe, pd = (compute_metrics(run) for run in pe_and_pd)
    table = reports.ab_table(pe, pd)
    lines = table.splitlines()
    assert lines[0] == '| metric | DSC-PE | pd_law | PE / pd_law |'
    rows = {_cells(line)[0]: _cells(line)[1:] for line in lines[2:] if line.startswith('| ')}
    for i in (1, 2, 3):
        assert rows[f'RMS(f̂{i} − f{i})'] == [format_value(pe[f'rms_f_err{i}']), '–', '–']
        assert rows[f'final ‖ŵ{i}‖'] == [format_value(pe[f'final_w_norm{i}']), '–', '–']
    assert rows['RMS e1'] == [format_value(pe['rms_e1']), format_value(pd['rms_e1']),
                              format_value(pe['rms_e1'] / pd['rms_e1'])]
    assert rows['max \\|u\\|'][:2] == ['4', '4']
    assert f'- pd_law: {pd["notes"][0]}' in lines and f'- pd_law: {pd["notes"][1]}' in lines
    assert not any(line.startswith('- DSC-PE') for line in lines)
    report = reports.ab_report_markdown(_ab_data(pe, pd, ['ex1_weight_norms.png: not drawn']),
                                        tmp_path)
    assert report.startswith('# A/B comparison: DSC-PE vs pd_law\n')
    assert '| 1 | pd_law | [`ex1_pd_law`](ex1_pd_law) | 120 |' in report
    assert '| 1 | DSC-PE | [`ex1_dsc_pe`](ex1_dsc_pe) | 120 |' in report
    assert table in report and '(DSC-PE blue, pd_law red)' in report
    assert '- ex1_weight_norms.png: not drawn' in report
    # no run has a metric: its row is left out, no '–' row
    stripped = {k: v for k, v in pe.items() if not k.startswith('final_w_norm')}
    headings = [_cells(line)[0] for line in reports.ab_table(stripped, pd).splitlines()
                if line.startswith('| ')]
    assert 'RMS(f̂1 − f1)' in headings and 'final ‖ŵ1‖' not in headings


def test_reevaluation_report_without_diagnostics(pe_and_pd, custom_runs, tmp_path):
    pe, pd = pe_and_pd
    silent = read_run(custom_runs / 'silent')
    for original, new in ((pe, pd), (pd, pe), (silent, pe), (pe, silent)):
        comparison = reports.reevaluation_comparison(original, new, original.truth)
        text = reports.reevaluation_markdown(comparison, {
            'command': 'reevaluate.py', 'cwd': '/w', 'created': 'now', 'source_bag': 'b',
            'bag': 'bag/', 'example': 1, 'rate_hz': 100.0, 'steps': 120, 'wall_time_s': 1.0,
            'figure': 'comparison.png'})
        assert comparison['f_hat'] == {}
        assert sorted(comparison['final_w_norm']) == ['1', '2', '3']
        lacking = 'original' if original is not pe else 're-evaluated'
        name = figures.run_label(pd if pd in (original, new) else silent, '?')
        assert f'f̂1 left out: the {lacking} controller ({name}) publishes no f_hat1' in text
        assert f'final ‖ŵ2‖: – for the {lacking} controller ({name})' in text
        figures.plot_reevaluation(original, new, tmp_path / 'comparison.png', original.truth)
        _png_is_a_real_figure(tmp_path / 'comparison.png')
