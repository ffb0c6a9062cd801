"""scripts/ab_compare.py end to end: real node processes, two or more controllers, one
report."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import script_main
import yaml
from test_analyze import colour_count

from cndsc_analysis.bag import read_run
from cndsc_analysis.metrics import compute_metrics

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / 'scripts' / 'ab_compare.py'
DURATION = 1.0
#: The comparisons run composed (one container process per run, the cheaper start) where the
#: layout is not what is tested: a composed run records the same bytes (test_composed).
COMPOSED = '--composed'


def ab_compare(*args, env=None, timeout=120):
    return subprocess.run([sys.executable, str(SCRIPT), *map(str, args)], capture_output=True,
                          text=True, env=env, timeout=timeout, cwd=ROOT)


@pytest.fixture
def ab_compare_here(capfd, monkeypatch):
    """ab_compare.py's main in this process, run from the repository as :func:`ab_compare`
    is, for the refusals of bad input (test_existing_out_refused runs the script's own
    process); returns what :func:`ab_compare` returns."""
    monkeypatch.chdir(ROOT)
    module = script_main.load('ab_compare')
    return lambda *args: script_main.call(module, args, capfd)


@pytest.fixture(scope='module')
def ab_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp('ab') / 'ex1'
    result = ab_compare('--example', 1, '--duration', DURATION, '--out', out, COMPOSED)
    assert result.returncode == 0, result.stderr
    assert 'report:' in result.stdout
    return out


def table_rows(markdown, header_start):
    """Rows (lists of cells) of the Markdown table whose header starts with header_start."""
    lines = markdown.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(header_start))
    rows = []
    for line in lines[start + 2:]:
        if not line.startswith('|'):
            break
        cells = re.split(r'(?<!\\)\|', line.strip())[1:-1]
        rows.append([c.strip().replace('\\|', '|') for c in cells])
    return rows


@pytest.mark.graph
def test_outputs_and_runs(ab_dir):
    for name in ('report.md', 'metrics.json', 'ex1_tracking.png', 'ex1_weight_norms.png',
                 'ex1_function_estimates.png', 'ex1_dsc_pe/bag/metadata.yaml',
                 'ex1_dsc_classic/bag/metadata.yaml', 'ex1_dsc_pe/summary.json'):
        assert (ab_dir / name).exists(), name
    data = json.loads((ab_dir / 'metrics.json').read_text())
    assert data['duration_s'] == DURATION and data['rate_hz'] == 1000.0
    assert list(data['examples']) == ['1']
    runs = data['examples']['1']['runs']
    for kind in ('dsc_pe', 'dsc_classic'):
        assert runs[kind]['summary']['steps'] == 1000
        assert runs[kind]['summary']['controller'] == kind
        assert runs[kind]['metrics']['controller'] == kind
        # metrics.json holds what the bag says
        again = compute_metrics(read_run(ab_dir / runs[kind]['dir'] / 'bag'))
        assert again['rms_e1'] == runs[kind]['metrics']['rms_e1']
        assert again['rms_f_err2'] == runs[kind]['metrics']['rms_f_err2']


@pytest.mark.graph
def test_only_the_controller_differs(ab_dir):
    pe = yaml.safe_load((ab_dir / 'ex1_dsc_pe' / 'run_params.yaml').read_text())
    classic = yaml.safe_load((ab_dir / 'ex1_dsc_classic' / 'run_params.yaml').read_text())
    # the plant's controllers names the one controller that may publish /control
    assert pe['plant']['ros__parameters'].pop('controllers') == ['dsc_pe=active']
    assert classic['plant']['ros__parameters'].pop('controllers') == ['dsc_classic=active']
    for node in ('plant', 'reference'):
        assert pe[node] == classic[node]
    assert 'dsc_pe' in pe and 'dsc_classic' in classic
    a, b = read_run(ab_dir / 'ex1_dsc_pe' / 'bag'), read_run(ab_dir / 'ex1_dsc_classic' / 'bag')
    np.testing.assert_array_equal(a.reference.position, b.reference.position)
    np.testing.assert_array_equal(a.state.position[0], b.state.position[0])
    assert not np.array_equal(a.control['u'], b.control['u'])
    checks = json.loads((ab_dir / 'metrics.json').read_text())['examples']['1']['checks']
    assert checks['reference_max_abs_diff'] == 0.0 and checks['initial_state_identical']
    assert checks['controllers'] == ['dsc_pe', 'dsc_classic']


@pytest.mark.graph
def test_report_table_and_ratios(ab_dir):
    data = json.loads((ab_dir / 'metrics.json').read_text())
    ex = data['examples']['1']
    pe, classic = ex['runs']['dsc_pe']['metrics'], ex['runs']['dsc_classic']['metrics']
    assert list(ex['ratios']) == ['dsc_classic']  # per controller, relative to the first
    ratios = ex['ratios']['dsc_classic']
    for key in ('rms_e1', 'rms_e1_second_half', 'iae_e1', 'rms_f_err1', 'rms_f_err2',
                'rms_f_err3', 'final_w_norm1', 'max_abs_u'):
        assert ratios[key] == pytest.approx(pe[key] / classic[key], rel=1e-12)
    assert 'samples' not in ratios
    report = (ab_dir / 'report.md').read_text()
    assert data['command'] in report and '--example 1' in data['command']
    rows = {row[0]: row[1:] for row in table_rows(report, '| metric | DSC-PE | DSC-CLASSIC')}
    assert len(rows) >= 12
    for key, title in (('rms_e1', 'RMS e1'), ('iae_e1', 'IAE ∫|e1| dt'),
                       ('rms_f_err2', 'RMS(f̂2 − f2)'), ('max_abs_u', 'max |u|')):
        shown_pe, shown_classic, shown_ratio = (float(v) for v in rows[title])
        assert shown_pe == pytest.approx(pe[key], rel=1e-5)
        assert shown_classic == pytest.approx(classic[key], rel=1e-5)
        assert shown_ratio == pytest.approx(pe[key] / classic[key], rel=1e-5)
    assert rows['samples'][:2] == ['1001', '1001']
    # the paper's claim on this short run already: DSC-PE estimates f_1 better
    assert ratios['rms_f_err1'] < 1.0
    run_rows = table_rows(report, '| example | controller')
    assert [r[1] for r in run_rows] == ['DSC-PE', 'DSC-CLASSIC']


@pytest.mark.graph
def test_figures_linked_and_non_trivial(ab_dir):
    from matplotlib.image import imread

    report = (ab_dir / 'report.md').read_text()
    links = re.findall(r'!\[[^\]]*\]\(([^)]+)\)', report)
    assert links == ['ex1_tracking.png', 'ex1_weight_norms.png', 'ex1_function_estimates.png',
                     'ex1_states_and_input.png']
    for link in links:
        path = ab_dir / link
        assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
        assert path.stat().st_size > 20_000
        image = imread(path)
        assert image.shape[0] > 400 and image.shape[1] > 600
        assert colour_count(image) > 50  # drawn lines and text, not a blank canvas
        # both controllers' colours (tab:blue, tab:red) are on every figure
        for rgb in ((0.12, 0.47, 0.71), (0.84, 0.15, 0.16)):
            assert np.any(np.all(np.abs(image[..., :3] - rgb) < 0.02, axis=-1)), (link, rgb)


@pytest.mark.parametrize('args, message', [
    (['--example', '4'], 'invalid choice'),
    (['--example', '1', '--duration', '-1'], '--duration'),
    (['--example', '1', '--duration', 'nan'], '--duration'),
    (['--example', '1', '--duration', '0.0005'], 'whole number of steps'),
    (['--example', '1', '--rate', '3'], '--rate'),
    (['--example', '1', '--params', '/nonexistent.yaml'], '--params'),
    (['--example', '1', '--all'], 'not allowed with'),
    ([], 'one of the arguments --example --all is required'),
])
def test_bad_arguments_exit_2_and_write_nothing(tmp_path, args, message, ab_compare_here):
    out = tmp_path / 'out'
    result = ab_compare_here(*args, '--out', out)
    assert result.returncode == 2
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert 'Traceback' not in result.stderr
    assert not out.exists()


def test_existing_out_refused(tmp_path):
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'keep.txt').write_text('mine')
    for extra in ([], ['--overwrite']):  # --overwrite replaces only a directory of this tool
        result = ab_compare('--example', '1', '--duration', '1', '--out', out, *extra)
        assert result.returncode == 2
        assert len(result.stderr.strip().splitlines()) == 1
        assert (out / 'keep.txt').read_text() == 'mine'
        assert sorted(p.name for p in out.iterdir()) == ['keep.txt']


def test_help():
    result = ab_compare('--help')
    assert result.returncode == 0 and '--example' in result.stdout and '--all' in result.stdout


@pytest.mark.graph
def test_run_failure_exits_non_zero(tmp_path):
    params = tmp_path / 'diverge.yaml'
    params.write_text('dsc_pe:\n  ros__parameters:\n    gamma: [1.0e9, 1.0e9, 1.0e9]\n')
    out = tmp_path / 'out'
    result = ab_compare('--example', '1', '--duration', '1', '--params', params, '--out', out)
    assert result.returncode == 1
    assert result.stderr.startswith('ab_compare.py: ') and 'exit code' in result.stderr
    assert not (out / 'report.md').exists()
    assert (out / 'ex1_dsc_pe' / 'logs').is_dir()  # the logs stay for the post-mortem


@pytest.mark.graph
def test_all_examples_in_one_report(tmp_path):
    out = tmp_path / 'all'
    result = ab_compare('--all', '--duration', '0.1', '--out', out, COMPOSED, timeout=180)
    assert result.returncode == 0, result.stderr
    data = json.loads((out / 'metrics.json').read_text())
    assert list(data['examples']) == ['1', '2', '3']
    report = (out / 'report.md').read_text()
    for n in (1, 2, 3):
        assert f'## Example {n}' in report
        for kind in ('dsc_pe', 'dsc_classic'):
            assert data['examples'][str(n)]['runs'][kind]['summary']['example'] == n
            assert data['examples'][str(n)]['runs'][kind]['summary']['steps'] == 100
        for name in ('tracking', 'weight_norms', 'function_estimates'):
            assert f'](ex{n}_{name}.png)' in report
            assert (out / f'ex{n}_{name}.png').stat().st_size > 20_000
    # a 0.1 s run has no sample after 1 s: shown as '–', no ratio
    assert data['examples']['1']['ratios']['dsc_classic']['max_abs_e1_after_1s'] is None
    assert '| max \\|e1\\|, t ≥ 1 s | – | – | – |' in report


PLUGIN = 'examples/surface_law.py:SurfaceLaw'


@pytest.mark.graph
def test_three_way_comparison(tmp_path):
    out = tmp_path / 'three'
    result = ab_compare('--example', 1, '--duration', DURATION, '--controllers', 'dsc_pe',
                        'dsc_classic', PLUGIN, '--out', out, COMPOSED, timeout=180)
    assert result.returncode == 0, result.stderr
    data = json.loads((out / 'metrics.json').read_text())
    names = ['dsc_pe', 'dsc_classic', 'surface_law']
    assert data['controllers'] == names
    assert data['controller_specs'] == ['dsc_pe', 'dsc_classic', PLUGIN]
    ex = data['examples']['1']
    assert list(ex['runs']) == names
    for name in names:
        assert ex['runs'][name]['dir'] == f'ex1_{name}'
        assert ex['runs'][name]['summary']['controller'] == name
        assert ex['runs'][name]['summary']['steps'] == 1000
        assert (out / f'ex1_{name}' / 'bag' / 'metadata.yaml').exists()
    assert ex['runs']['surface_law']['summary']['controller_spec'] == PLUGIN
    metrics = {name: ex['runs'][name]['metrics'] for name in names}
    assert list(ex['ratios']) == ['dsc_classic', 'surface_law']  # ratios to DSC-PE
    for name in ('dsc_classic', 'surface_law'):
        assert ex['ratios'][name]['rms_e1'] == pytest.approx(
            metrics['dsc_pe']['rms_e1'] / metrics[name]['rms_e1'], rel=1e-12)
    assert ex['ratios']['surface_law']['rms_f_err1'] is None  # no f̂: no ratio
    checks = ex['checks']
    assert checks['controllers'] == names
    assert checks['reference_max_abs_diff'] == 0.0 and checks['initial_state_identical']
    assert list(checks['against_first']) == ['dsc_classic', 'surface_law']
    for pair in checks['against_first'].values():
        assert pair['reference_stamps_identical'] and pair['reference_max_abs_diff'] == 0.0
        assert pair['initial_state_identical'] and pair['initial_truth_identical']

    report = (out / 'report.md').read_text()
    assert report.startswith('# 3-way comparison: DSC-PE vs DSC-CLASSIC vs surface_law\n')
    header = '| metric | DSC-PE | DSC-CLASSIC | surface_law | PE / CLASSIC | PE / surface_law |'
    assert header in report.splitlines()
    rows = {row[0]: row[1:] for row in table_rows(report, header)}
    shown = [float(v) for v in rows['RMS e1']]
    assert shown == pytest.approx(
        [metrics[n]['rms_e1'] for n in names]
        + [metrics['dsc_pe']['rms_e1'] / metrics[n]['rms_e1'] for n in names[1:]], rel=1e-5)
    assert rows['RMS(f̂1 − f1)'][2] == '–' and rows['RMS(f̂1 − f1)'][4] == '–'
    run_rows = table_rows(report, '| example | controller')
    assert [r[1] for r in run_rows] == ['DSC-PE', 'DSC-CLASSIC', 'surface_law']
    assert [r[2] for r in run_rows] == [f'[`ex1_{n}`](ex1_{n})' for n in names]
    assert all(r[6:] == ['yes', 'yes'] for r in run_rows)  # same /reference, same x(0)
    assert 'All 3 controllers overlaid (DSC-PE blue, DSC-CLASSIC red, surface_law green)' \
        in report
    from matplotlib.image import imread
    image = imread(out / 'ex1_tracking.png')[..., :3]
    for rgb in ((0.12, 0.47, 0.71), (0.84, 0.15, 0.16), (0.17, 0.63, 0.17)):
        assert np.any(np.all(np.abs(image - rgb) < 0.02, axis=-1)), rgb
    line = next(x for x in result.stdout.splitlines() if x.startswith('example 1:'))
    assert all(f'{label} {metrics[n]["rms_e1"]:.3e}' in line for n, label in
               zip(names, ('DSC-PE', 'DSC-CLASSIC', 'surface_law'), strict=True))
    assert 'PE / CLASSIC = ' in line and 'PE / surface_law = ' in line


@pytest.mark.parametrize('specs, message', [
    (['dsc_pe', 'no_such_controller'], '--controllers: no_such_controller: not a registered'),
    (['dsc_pe', 'examples/surface_law.py:Nope'], 'examples/surface_law.py:Nope: no Nope'),
    (['dsc_pe', 'examples/none.py:SurfaceLaw'], 'examples/none.py:SurfaceLaw: no such file'),
    (['dsc_pe', 'dsc_classic', 'dsc_pe'],
     '--controllers: dsc_pe is the name of two controllers (dsc_pe and dsc_pe)'),
    (['surface_law_copy', 'dsc_pe'], 'surface_law_copy'),
    (['dsc_pe'], 'two or more'),
])
def test_bad_controllers_exit_2_and_write_nothing(tmp_path, specs, message, ab_compare_here):
    out = tmp_path / 'out'
    result = ab_compare_here('--example', '1', '--duration', '1', '--controllers', *specs,
                             '--out', out)
    assert result.returncode == 2
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and 'Traceback' not in result.stderr
    assert not out.exists()


def test_two_specs_of_one_name_exit_2(tmp_path, ab_compare_here):
    out = tmp_path / 'out'
    result = ab_compare_here('--example', '1', '--controllers',
                             'examples/surface_law.py:SurfaceLaw', 'dsc_pe', str(ROOT / PLUGIN),
                             '--out', out)
    assert result.returncode == 2
    assert (f'surface_law is the name of two controllers (examples/surface_law.py:SurfaceLaw '
            f'and {ROOT / PLUGIN})') in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not out.exists()


NODE = 'examples/surface_law_node.py'


@pytest.mark.graph
def test_an_external_node_beside_its_plugin_and_dsc_pe(tmp_path):
    """--controller-command NAME=CMD joins the comparison under NAME; the standalone node runs
    the plugin's law, so in lockstep its /control equals the plugin's bit for bit."""
    out = tmp_path / 'ext'
    command = f'node={sys.executable} {NODE}'
    result = ab_compare('--example', 1, '--duration', DURATION, '--controllers', 'dsc_pe',
                        PLUGIN, '--controller-command', command, '--out', out, COMPOSED,
                        timeout=180)
    assert result.returncode == 0, result.stderr
    data = json.loads((out / 'metrics.json').read_text())
    assert data['controllers'] == ['dsc_pe', 'surface_law', 'node']
    assert data['controller_commands'] == {'node': f'{sys.executable} {NODE}'}
    ex = data['examples']['1']
    assert ex['runs']['node']['dir'] == 'ex1_node'
    assert ex['runs']['node']['summary']['controller_command'] == f'{sys.executable} {NODE}'
    plugin = read_run(out / 'ex1_surface_law' / 'bag')
    node = read_run(out / 'ex1_node' / 'bag')
    assert len(node.control) == 1001
    np.testing.assert_array_equal(node.control['u'], plugin.control['u'])
    assert ex['checks']['against_first']['node']['initial_state_identical']
    report = (out / 'report.md').read_text()
    assert '| metric | DSC-PE | surface_law | node | PE / surface_law | PE / node |' \
        in report.splitlines()
    assert [r[1] for r in table_rows(report, '| example | controller')] == [
        'DSC-PE', 'surface_law', 'node']
    assert 'RMS e1 DSC-PE' in result.stdout and 'PE / node = ' in result.stdout


@pytest.mark.parametrize('entries, message', [
    (['nameless'], "--controller-command: expected NAME='CMD ...'"),
    (['9x=true'], "--controller-command: expected NAME='CMD ...'"),
    (['mine=no_such_program --flag'], 'no_such_program: command not found'),
    (['dsc_pe=true'], '--controller-command: dsc_pe is the name of two controllers'),
    (['a=true', 'a=true'], '--controller-command: a is the name of two controllers'),
])
def test_bad_controller_commands_exit_2_and_write_nothing(tmp_path, entries, message,
                                                         ab_compare_here):
    out = tmp_path / 'out'
    options = [a for entry in entries for a in ('--controller-command', entry)]
    result = ab_compare_here('--example', '1', '--duration', '1', *options, '--out', out)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and 'Traceback' not in result.stderr
    assert not out.exists()


def test_a_bad_section_of_a_later_run_is_refused_before_the_first_run(tmp_path,
                                                                      ab_compare_here):
    """The DSC-CLASSIC run's parameters are checked before DSC-PE runs: nothing is written."""
    params = tmp_path / 'set_by_run.yaml'
    params.write_text('dsc_classic:\n  ros__parameters:\n    rate: 50.0\n')
    out = tmp_path / 'out'
    result = ab_compare_here('--example', '1', '--duration', '1', '--params', params,
                             '--out', out)
    assert result.returncode == 2, result.stderr
    assert 'dsc_classic.rate is set by the run' in result.stderr
    assert not out.exists()


ORDER_4 = """plant:
  ros__parameters:
    example: 0
    f: ['0.1 * x1', '0.1 * x1 * x2', '0.1 * sin(x3)', '0.1 * x4']
    g: ['1.0', '1.0', '1.0', '1.0']
    x0: [0.0]
dsc_pe:
  ros__parameters:
    example: 0
    g: ['1.0', '1.0', '1.0', '1.0']
    k: [5.0]
    gamma: [5.0]
    delta: [0.01]
    alpha: [0.01]
    beta: [5.0]
    gamma_z: [1.0]
    grid_lower: [-2.0, -2.0, -4.0, -200.0]
    grid_upper: [2.0, 2.0, 4.0, 200.0]
    grid_counts: [5, 3, 3, 3, 3, 3, 2, 2, 2, 2]
dsc_classic:
  ros__parameters:
    example: 0
    g: ['1.0', '1.0', '1.0', '1.0']
    k: [5.0]
    gamma: [5.0]
    delta: [0.01]
    alpha: [0.01]
    grid_lower: [-2.0, -2.0, -4.0, -200.0]
    grid_upper: [2.0, 2.0, 4.0, 200.0]
    grid_counts: [5, 3, 3, 3, 3, 3, 2, 2, 2, 2]
surface_law:
  ros__parameters:
    k: [5.0]
    alpha: [0.01]
"""


@pytest.mark.graph
def test_three_controllers_on_a_user_plant_of_order_4(tmp_path):
    """DSC-PE, DSC-CLASSIC and the example plugin A/B on an n = 4 plant from --params; each
    run's /control equals the in-process loop of the same controller bit for bit."""
    from cndsc_core import registry
    from cndsc_core.builders import build_plant
    from cndsc_core.reference import Sine
    from cndsc_core.simulate import simulate_sampled

    params = tmp_path / 'order4.yaml'
    params.write_text(ORDER_4)
    out = tmp_path / 'order4'
    result = ab_compare('--example', 1, '--duration', DURATION, '--controllers', 'dsc_pe',
                        'dsc_classic', PLUGIN, '--params', params, '--out', out, COMPOSED,
                        timeout=180)
    assert result.returncode == 0, result.stderr
    sections = yaml.safe_load(params.read_text())
    plant = build_plant(0, sections['plant']['ros__parameters']['f'],
                        sections['plant']['ros__parameters']['g'])
    for spec, name in (('dsc_pe', 'dsc_pe'), ('dsc_classic', 'dsc_classic'),
                       (PLUGIN, 'surface_law')):
        run = read_run(out / f'ex1_{name}' / 'bag')
        assert run.state.names == ('x1', 'x2', 'x3', 'x4')
        law = registry.create(spec, order=4, **sections[name]['ros__parameters'])
        loop = simulate_sampled(plant, law, Sine(), DURATION, 0.001)
        np.testing.assert_array_equal(run.control['u'], loop.u)
        assert np.max(np.abs(loop.e1[800:])) < 0.08  # it tracks (0.04-0.055 measured)


def test_ratio_edge_cases():
    from cndsc_analysis.reports import format_value, metric_ratios, ratio

    assert ratio(1.0, 0.0) is None and ratio(None, 1.0) is None
    assert ratio(1.0, float('nan')) is None and ratio(True, 1.0) is None
    assert ratio(3.0, 2.0) == 1.5
    ratios = metric_ratios({'order': 1, 'rms_e1': 1.0, 'samples': 3, 'rms_f_err1': 2.0},
                           {'order': 1, 'rms_e1': 4.0, 'samples': 3, 'rms_f_err1': 0.0})
    assert ratios == {'rms_e1': 0.25, 'rms_f_err1': None}
    assert format_value(None) == '–' and format_value(0.25) == '0.25'


@pytest.mark.parametrize('options, message', [
    (['--controllers', 'dsc_pe', 'pe2=dsc_pe'],
     '--controllers: pe2=dsc_pe: NAME=SPEC names a shadow, only with --shadow-compare'),
    (['--shadow-compare', '--controllers', 'pe=dsc_pe', 'dsc_classic'],
     '--controllers: pe=dsc_pe: NAME=SPEC names a shadow, only with --shadow-compare and not '
     'the first'),
    (['--shadow-compare', '--controllers', 'dsc_pe', '2x=dsc_pe'],
     '--controllers: 2x=dsc_pe: NAME must be a letter'),
    (['--shadow-compare', '--controllers', 'dsc_pe', 'dsc_pe'],
     '--controllers: dsc_pe is the name of two controllers'),
    (['--shadow-compare', '--controller-command', "ext='python3 x.py'"],
     '--shadow-compare: an external --controller-command cannot run as a shadow'),
])
def test_bad_shadow_comparisons_exit_2_and_write_nothing(tmp_path, options, message,
                                                         ab_compare_here):
    out = tmp_path / 'out'
    result = ab_compare_here('--example', '1', '--duration', '1', *options, '--out', out)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and 'Traceback' not in result.stderr
    assert not out.exists()


@pytest.mark.graph
def test_shadow_compare_is_one_run_with_the_others_as_shadows(tmp_path):
    """The first controller commands; a shadow of another kind and a shadow of the same kind
    (pe2) meet the same measurements: pe2 answers exactly what the active one applies."""
    out = tmp_path / 'shadow'
    duration = 0.5
    result = ab_compare('--example', 1, '--duration', duration, '--shadow-compare',
                        '--controllers', 'dsc_pe', 'dsc_classic', 'pe2=dsc_pe', '--out', out,
                        COMPOSED)
    assert result.returncode == 0, result.stderr
    assert 'DSC-CLASSIC (shadow): RMS |u − u_a|' in result.stdout
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ['ex1_shadow_compare']
    data = json.loads((out / 'metrics.json').read_text())
    assert data['comparison'] == 'shadow'
    ex = data['examples']['1']
    entries = ex['members']
    assert [(name, e['role']) for name, e in entries.items()] == [
        ('dsc_pe', 'active'), ('dsc_classic', 'shadow'), ('pe2', 'shadow')]
    steps = int(duration * 1000) + 1
    assert all(e['answered_steps'] == steps for e in entries.values())
    # the same law on the same measurements from the same initial state: the same commands
    assert entries['pe2']['u_diff_rms'] == 0.0 and entries['pe2']['u_diff_max'] == 0.0
    for i in (1, 2, 3):
        assert (entries['pe2']['metrics'][f'rms_f_err{i}']
                == entries['dsc_pe']['metrics'][f'rms_f_err{i}'])
    # a shadow's |u_s − u_a| is its recorded u against the applied u, from the bag itself
    run = read_run(out / ex['dir'] / 'bag')
    own = run.streams['/shadow/dsc_classic/control']
    np.testing.assert_array_equal(own.stamp_ns, run.control.stamp_ns)
    difference = np.abs(own['u'] - run.control['u'])
    assert entries['dsc_classic']['u_diff_max'] == float(np.max(difference)) > 0
    assert entries['dsc_classic']['u_diff_rms'] == pytest.approx(
        float(np.sqrt(np.mean(difference ** 2))), rel=1e-12)
    assert ex['summary']['controllers']['members']['dsc_classic']['role'] == 'shadow'
    report = (out / 'report.md').read_text()
    rows = {row[0]: row[1:] for row in table_rows(report, '| metric | DSC-PE | DSC-CLASSIC')}
    shown_pe, shown_classic, shown_pe2, ratio_classic, _ = rows['RMS(f̂2 − f2)']
    assert float(shown_classic) == pytest.approx(
        entries['dsc_classic']['metrics']['rms_f_err2'], rel=1e-5)
    assert shown_pe == shown_pe2 and float(ratio_classic) == pytest.approx(
        float(shown_pe) / float(shown_classic), rel=1e-4)
    assert rows['RMS e1'][1:3] == ['–', '–']  # the tracking is the active law's only
    commands = {row[0]: row[1:] for row in table_rows(report, '| controller | role |')}
    assert commands['pe2'][:3] == ['shadow', str(steps), '0']
    for name in ('tracking', 'weight_norms', 'function_estimates'):
        assert f'(ex1_{name}.png)' in report and (out / f'ex1_{name}.png').exists()
