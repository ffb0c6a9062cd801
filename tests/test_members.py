"""A recorded run with several controllers, read from a synthetic bag: who commanded each
step, the switches, each controller's own view, its figures and its report sections."""

import json

import bagfactory
import numpy as np
import pytest
from matplotlib.image import imread
from test_analyze import colour_count

from cndsc_analysis import members
from cndsc_analysis.bag import read_run
from cndsc_analysis.figures import controller_views, plot_tracking, write_figures
from cndsc_analysis.metrics import compute_metrics, member_metrics
from cndsc_analysis.reports import controllers_markdown
from cndsc_analysis.run_dir import analyze_run_dir
from cndsc_tools.comparison import shadow_members
from cndsc_tools.experiment import ExperimentSpec

DURATION, RATE = 1.0, 100
STEPS = int(DURATION * RATE)
#: a commands 0..39, blends into b over 40..49, b commands 50..79, the fallback c from 80 on;
#: the shadow answers every step.
TOKENS = ['a'] * 40 + ['a>b'] * 10 + ['b'] * 30 + ['c'] * (STEPS + 1 - 80)
K = np.arange(STEPS + 1)
ANSWERED = {'a': K < 50, 'b': K >= 40, 'c': K >= 0, 'shadow': K >= 0}
#: the figure's height in px per panel row, and its margin (figures._figure: 100 dpi)
ROW_PX, MARGIN_PX = 300, 120

SECTION = {
    'members': {'a': {'spec': 'dsc_classic', 'role': 'active', 'answered_steps': 50,
                      'u_diff_rms': 0.0, 'u_diff_max': 0.0, 'rms_f_err1': 0.1,
                      'final_w_norm1': 0.2},
                'shadow': {'spec': 'dsc_pe', 'role': 'shadow', 'answered_steps': 101,
                           'u_diff_rms': 0.5, 'u_diff_max': 0.5, 'rms_f_err1': 0.15,
                           'final_w_norm1': 0.2}},
    'transfer': 'blend:0.1', 'schedule': ['0.4=b'],
    'switches': [{'step': 40, 'time_s': 0.4, 'from': 'a', 'to': 'b', 'transfer': 'blend:0.1',
                  'cause': 'scheduled', 'bump': 0.25, 'rms_e1_after': 0.0031},
                 {'step': 80, 'time_s': 0.8, 'from': 'b', 'to': 'c', 'transfer': 'warm',
                  'cause': 'RuntimeError: boom', 'bump': None, 'rms_e1_after': 0.002}],
    'failures': [{'step': 80, 'name': 'b', 'cause': 'RuntimeError: boom'}],
    'lost': [], 'refused_control': {'stray_node': 3}}


@pytest.fixture(scope='module')
def team_bag(tmp_path_factory):
    bag = tmp_path_factory.mktemp('team') / 'run' / 'bag'
    bag.parent.mkdir()
    return bagfactory.write_team_bag(bag, TOKENS, ANSWERED, DURATION, RATE)


def test_the_tokens_give_who_commanded_and_the_switches(team_bag):
    run = read_run(team_bag)
    assert list(run.state.message_frame_ids) == TOKENS
    assert members.member_names(run) == ['a', 'b', 'c', 'shadow']
    assert members.has_members(run)
    assert [(s.start_s, s.end_s, s.names, s.blend) for s in members.segments(run)] == [
        (0.0, 0.4, ('a',), False), (0.4, 0.5, ('a', 'b'), True), (0.5, 0.8, ('b',), False),
        (0.8, 1.0, ('c',), False)]
    # the blend's start is the switch to b; its end is none; the fail-over to c is one
    assert members.switch_points(run) == [(0.4, 'b'), (0.8, 'c')]


def test_a_run_of_one_controller_has_no_members(tmp_path):
    run = read_run(bagfactory.write_bag(tmp_path / 'bag', 0.2, 100))
    assert not members.has_members(run)
    assert members.segments(run) == [] and members.switch_points(run) == []


def test_a_member_view_is_the_run_as_that_controller_saw_it(team_bag):
    run = read_run(team_bag)
    own = compute_metrics(members.member_run(run, 'shadow', own_control=True))
    for i in (1, 2, 3):
        expected = abs(bagfactory.FHAT_OFFSET[i] + bagfactory.MEMBER_FHAT_OFFSET['shadow'])
        assert own[f'rms_f_err{i}'] == pytest.approx(expected, rel=1e-9)
    assert own['max_abs_u'] == pytest.approx(bagfactory.U_AMPLITUDE + 0.5)
    # the applied /control stays unless the view asks for its own
    assert members.member_run(run, 'shadow').control is run.control
    with pytest.raises(KeyError):
        members.member_run(run, 'nobody')


def _rows(path):
    """Panel rows of a figure drawn by cndsc_analysis.figures, from its height."""
    return (imread(path).shape[0] - MARGIN_PX) / ROW_PX


def test_the_tracking_figure_marks_commands_switches_and_each_own_u(team_bag, tmp_path):
    run = read_run(team_bag)
    path = plot_tracking(run, tmp_path / 'tracking.png', ['A'])
    # y and e1, then one panel per controller that did not command every step: all four
    assert _rows(path) == 2 + 4
    image = imread(path)
    assert colour_count(image) > 50
    # the shades of the commanding controllers (cyan, olive, pink at alpha 0.15 on white)
    for rgb in ((0.09, 0.75, 0.81), (0.74, 0.74, 0.13), (0.89, 0.47, 0.76)):
        shade = 1.0 - 0.15 * (1.0 - np.asarray(rgb))
        assert np.any(np.all(np.abs(image[..., :3] - shade) < 0.02, axis=-1)), rgb
    # a run of one controller: no marks, no extra panels
    single = plot_tracking(read_run(bagfactory.write_bag(tmp_path / 'one', 1.0, 100)),
                           tmp_path / 'single.png')
    assert _rows(single) == 2


def test_a_shadow_that_only_shadows_gets_a_panel_and_the_commanding_one_none(tmp_path):
    tokens = ['a'] * (STEPS + 1)
    bag = bagfactory.write_team_bag(tmp_path / 'bag', tokens,
                                    {'a': K >= 0, 'shadow': K >= 0}, DURATION, RATE)
    assert _rows(plot_tracking(read_run(bag), tmp_path / 'tracking.png')) == 2 + 1


def test_the_estimator_figures_overlay_every_controller(team_bag, tmp_path):
    run = read_run(team_bag)
    assert len(run.diagnostics) == 0  # a run with several publishes no /controller/diagnostics
    views, labels = controller_views(run, ['A'])
    assert labels == ['a', 'b', 'c', 'shadow']  # in order of first command, then the others
    assert [len(view.diagnostics) for view in views] == [50, 61, 101, 101]
    notes = []
    drawn = write_figures(run, tmp_path, ['A'], notes=notes)
    assert [p.name for p in drawn] == ['tracking.png', 'weight_norms.png',
                                       'function_estimates.png', 'states_and_input.png']
    assert notes == []


def test_the_controllers_section_has_members_switches_and_failures():
    text = controllers_markdown(SECTION)
    lines = text.splitlines()
    assert lines[0] == '## Controllers'
    assert '`blend:0.1`' in text and '`0.4=b`' in text
    assert ('| shadow | `dsc_pe` | shadow | 101 | 0.5 | 0.5 | 0.15 | 0.2 |') in lines
    assert '| 40 | 0.4 | a | b | scheduled | blend:0.1 | 0.25 | 0.0031 |' in lines
    assert '| 80 | 0.8 | b | c | RuntimeError: boom | warm | – | 0.002 |' in lines
    assert '### Failures' in lines and '| 80 | b | RuntimeError: boom |' in lines
    assert '| stray_node | 3 |' in lines
    assert controllers_markdown(None) == ''
    quiet = controllers_markdown({**SECTION, 'switches': []}, level=3, members=False)
    assert quiet.startswith('### Controllers') and '| controller | spec |' not in quiet
    assert 'None: the active controller commanded every step.' in quiet


def test_analyze_reports_the_controllers_section(team_bag, tmp_path):
    run_dir = team_bag.parent
    (run_dir / 'summary.json').write_text(json.dumps({'controller': 'a',
                                                      'controllers': SECTION}))
    metrics = analyze_run_dir(run_dir, tmp_path / 'out')
    report = (tmp_path / 'out' / 'metrics.md').read_text()
    assert '## Controllers' in report and '### Switches' in report
    assert '| 40 | 0.4 | a | b | scheduled | blend:0.1 | 0.25 | 0.0031 |' in report
    assert set(metrics['figures']) >= {'tracking.png', 'weight_norms.png'}


def test_a_shadow_comparison_column_holds_its_own_estimator_and_command(tmp_path):
    """shadow_members reads each controller of a shadow comparison's bag as it saw it."""
    tokens = ['dsc_pe'] * (STEPS + 1)
    bag = bagfactory.write_team_bag(tmp_path / 'bag', tokens,
                                    {'dsc_pe': K >= 0, 'shadow': K >= 0}, DURATION, RATE)
    run = read_run(bag)
    resolved = ExperimentSpec(example=1, controller='dsc_pe', shadows=('shadow=dsc_classic',),
                              duration=DURATION, rate=RATE, out=tmp_path / 'unused'
                              ).resolve(output=False)
    table = shadow_members(run, resolved)
    assert list(table) == ['dsc_pe', 'shadow']
    assert (table['dsc_pe']['role'], table['shadow']['role']) == ('active', 'shadow')
    assert table['shadow']['spec'] == 'dsc_classic'
    assert table['shadow']['u_diff_rms'] == pytest.approx(0.5)
    assert table['shadow'] == {**table['shadow'], **member_metrics(run, 'shadow')}
    active, shadow = table['dsc_pe']['metrics'], table['shadow']['metrics']
    assert active['rms_e1'] == compute_metrics(run)['rms_e1']
    assert active['rms_f_err2'] == pytest.approx(abs(bagfactory.FHAT_OFFSET[2]), rel=1e-9)
    assert 'rms_e1' not in shadow and 'samples' not in shadow  # the active law's trajectory
    assert shadow['rms_f_err2'] == pytest.approx(
        abs(bagfactory.FHAT_OFFSET[2] + bagfactory.MEMBER_FHAT_OFFSET['shadow']), rel=1e-9)
    assert shadow['final_w_norm3'] == active['final_w_norm3']
    assert shadow['max_abs_u'] == pytest.approx(bagfactory.U_AMPLITUDE + 0.5)
