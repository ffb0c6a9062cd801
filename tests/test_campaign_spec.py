"""Campaign specs: base, grid and seeds parsed into points; every bad spec one line naming
the key, exit 2, nothing run or written."""

import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cndsc_tools.campaigns.execution import _graph_switching, inprocess_task, switching_cells
from cndsc_tools.campaigns.results import SWITCHING_COLUMNS, columns
from cndsc_tools.campaigns.spec import SpecError, parse_campaign
from cndsc_tools.campaigns.verify import choose_points
from cndsc_tools.inprocess import run_inprocess

ROOT = Path(__file__).resolve().parents[1]
SWEEP_SPEC = {'base': {'duration': 20, 'rate': 1000},
              'grid': {'example': [1, 2, 3], 'controller': ['dsc_pe', 'dsc_classic']}}


def test_a_sweep_spec_gives_the_product_of_its_grid():
    points = parse_campaign(SWEEP_SPEC).points()
    assert [(p.axes['example'], p.axes['controller']) for p in points] == [
        (e, c) for e in (1, 2, 3) for c in ('dsc_pe', 'dsc_classic')]
    assert len({p.point_id for p in points}) == 6
    assert all(p.settings['duration'] == 20 for p in points)
    spec = points[0].experiment(Path('/tmp/unused'), Path('/tmp/unused.yaml'))
    assert (spec.example, spec.controller, spec.duration, spec.rate) == (1, 'dsc_pe', 20.0,
                                                                         1000.0)
    assert spec.params == []  # no node parameters: no params file


def test_point_ids_depend_only_on_the_axis_values():
    again = parse_campaign({**SWEEP_SPEC, 'grid': dict(reversed(SWEEP_SPEC['grid'].items()))})
    assert ({p.point_id for p in parse_campaign(SWEEP_SPEC).points()}
            == {p.point_id for p in again.points()})


def test_the_points_to_verify_are_the_same_on_every_call_and_spread():
    points = parse_campaign({**SWEEP_SPEC, 'grid': {**SWEEP_SPEC['grid'],
                                                    'controller.sigma_scale': [0.5, 1, 2]}})
    chosen = [p.point_id for p in choose_points(points.points(), 4)]
    again = [p.point_id for p in choose_points(list(reversed(points.points())), 4)]
    assert chosen == again and len(set(chosen)) == 4
    assert chosen != [p.point_id for p in points.points()[:4]]  # not simply the first ones


def test_controller_keys_follow_the_controller_and_values_take_the_declared_type():
    campaign = parse_campaign({
        'base': {'duration': 1, 'example': 1, 'controller.k': 30, 'dsc_pe.beta': [2],
                 'plant.x0': [0, 0, 0], 'reference.amplitude': 1},
        'grid': {'controller': ['dsc_pe', 'dsc_classic'], 'controller.sigma_scale': [1, 2]}})
    sections = {(p.axes['controller'], p.axes['controller.sigma_scale']): p.sections()
                for p in campaign.points()}
    assert sections['dsc_pe', 2] == {
        'dsc_pe': {'k': [30.0], 'beta': [2.0], 'sigma_scale': 2.0},
        'plant': {'x0': [0.0, 0.0, 0.0]}, 'reference': {'amplitude': 1.0}}
    assert sections['dsc_classic', 1]['dsc_classic'] == {'k': [30.0], 'sigma_scale': 1.0}


def test_seeds_are_a_count_or_a_list_and_set_the_seed_option():
    counted = parse_campaign({**SWEEP_SPEC, 'seeds': 3})
    assert counted.axes[-1] == 'seed' and len(counted.points()) == 18
    listed = parse_campaign({**SWEEP_SPEC, 'seeds': [7, 11]})
    assert {p.settings['seed'] for p in listed.points()} == {7, 11}


def bad(base=None, grid=None, **top):
    return {'base': {'duration': 1, **(base or {})},
            'grid': {'example': [1], 'controller': ['dsc_pe'], **(grid or {})}, **top}


@pytest.mark.parametrize('data, start', [
    (bad(top_level=1), 'spec: top_level: unknown key'),
    (bad(base={'durations': 1}), 'spec: base.durations: unknown key; run options: example'),
    (bad(grid={'rate': []}), 'spec: grid.rate: must be a non-empty list'),
    (bad(grid={'rate': 1000}), 'spec: grid.rate: must be a non-empty list'),
    (bad(grid={'example': [1, 4]}), 'spec: grid.example = 4: --example: must be 1, 2 or 3'),
    (bad(base={'duration': 1.0005}), 'spec: base.duration = 1.0005: --duration: 1.0005 s is '
                                     'not a whole number of steps'),
    (bad(base={'duration': 'long'}), "spec: base.duration = 'long': must be a number"),
    (bad(grid={'controller': ['dsc_pe', 'nope']}), 'spec: grid.controller: nope: not a '
                                                   'registered controller'),
    (bad(grid={'controller.sigma_scale': [1, -1]}), 'spec: grid.controller.sigma_scale = -1:'
                                                    ' dsc_pe: sigma_scale: must be > 0'),
    (bad(base={'controller.beta': [2.0]}, grid={'controller': ['dsc_pe', 'dsc_classic']}),
     'spec: base.controller.beta: dsc_classic has no parameter beta'),
    (bad(base={'plant.x0': [1.0, 2.0]}), 'spec: base.plant.x0 = [1.0, 2.0]: plant: x0: '),
    (bad(base={'plant.x1': [1.0]}), 'spec: base.plant.x1: not a parameter of the plant node'),
    (bad(base={'plant.rate': 10}), 'spec: base.plant.rate: set by the run; use the key rate'),
    (bad(base={'noise_std': -0.1}), 'spec: base.noise_std = -0.1: --noise-std: '),
    (bad(base={'rate': 100}), 'spec: base.rate = 100: dsc_pe: rate: 100.0 Hz gives dt = 0.01 s'),
    (bad(base={'reference.step_time': 2.0}), 'spec: base.reference.step_time = 2.0: '
                                             'reference: step_time: not a parameter of '
                                             "reference kind 'sine'"),
    (bad(base={'reference': 'square'}), "spec: base.reference = 'square': must be one of"),
    (bad(base={'gains.k': 1}), 'spec: base.gains.k: gains is neither plant, reference'),
    (bad(base={'params': ['missing.yaml']}), 'spec: base.params = '),
    ({'base': {'duration': 1}, 'grid': {'example': [1]}}, 'spec: controller: required'),
    (bad(base={'example': 2}), 'spec: grid.example: also in base'),
    (bad(base={'standby': 'pe2=dsc_pe'}, grid={'switch': ['0.5=pe2', '1.5=pe2']}),
     "spec: grid.switch = '1.5=pe2': --switch: 1.5=pe2: 1.5 s is outside the run (0, 1] s"),
    (bad(base={'standby': 'pe2=dsc_pe', 'switch': '0.5=nobody'}),
     "spec: base.switch = '0.5=nobody': --switch: 0.5=nobody: no controller named 'nobody'"),
    (bad(base={'switch': '0.5=dsc_pe'}),
     "spec: base.switch = '0.5=dsc_pe': --switch: needs a second controller in the run"),
    (bad(base={'switch': 0.5}), 'spec: base.switch = 0.5: must be T=NAME (T in s of sim time) '
                                'or a list of them'),
    (bad(base={'shadow': 'dsc_pe'}), "spec: base.shadow = 'dsc_pe': --shadow: dsc_pe: dsc_pe "
                                     'is the active one already'),
    (bad(base={'shadow': ['dsc_classic', 7]}), "spec: base.shadow = ['dsc_classic', 7]: must "
                                               'be [NAME=]SPEC or a list of them'),
    (bad(base={'standby': '2x=dsc_classic'}), "spec: base.standby = '2x=dsc_classic': "
                                              '--standby: 2x=dsc_classic: NAME must be'),
    (bad(base={'fallback': 'nope'}), "spec: base.fallback = 'nope': --fallback: nope: nope: "
                                     'not a registered controller'),
    (bad(base={'shadow': 'dsc_classic'}, grid={'transfer': ['none', 'blend:0']}),
     "spec: grid.transfer = 'blend:0': --transfer: blend:0: blend:T needs a duration T > 0 s"),
    (bad(base={'transfer': ['warm']}), "spec: base.transfer = ['warm']: must be none, warm or "
                                       'blend:T'),
    (bad(base={'standby': 'pe2=dsc_classic', 'switch': '0.5=pe2', 'transfer': 'warm'}),
     "spec: base.switch = '0.5=pe2': --switch: 0.5=pe2: --transfer warm switches to a shadow"),
    (bad(base={'shadow': 'pe2=dsc_classic', 'pe2.beta': [2.0]}),
     'spec: base.pe2.beta: pe2 has no parameter beta'),
    (bad(base={'shadow': 'pe2=dsc_pe', 'pe2.sigma_scale': -1}),
     'spec: base.pe2.sigma_scale = -1: pe2: sigma_scale: must be > 0'),
])
def test_a_bad_spec_is_one_line_naming_the_key(data, start):
    with pytest.raises(SpecError) as caught:
        parse_campaign(data)
    assert str(caught.value).startswith(start)
    assert '\n' not in str(caught.value)


def test_the_script_refuses_a_bad_spec_with_exit_2_and_writes_nothing(tmp_path):
    spec = tmp_path / 'spec.yaml'
    spec.write_text(yaml.safe_dump(bad(grid={'controller.gamma': [10.0, 0.0]})))
    out = tmp_path / 'out'
    done = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'campaign.py'), str(spec),
                           '--out', str(out)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.splitlines() == [
        f'campaign.py: {spec}: grid.controller.gamma = 0.0: dsc_pe: gamma[0]: must be > 0.0 '
        '(got 0.0)']
    assert not out.exists()


def test_a_user_plant_of_order_2_from_node_parameters(tmp_path):
    law = {'controller.k': [20.0], 'controller.gamma': [10.0], 'controller.delta': [0.001],
           'controller.alpha': [0.005],
           'controller.grid_lower': [-1.0, -3.0], 'controller.grid_upper': [1.0, 3.0],
           'controller.grid_counts': [21, 7, 7], 'dsc_pe.beta': [5.0], 'dsc_pe.gamma_z': [1.0]}
    campaign = parse_campaign({'base': {
        'duration': 1, 'example': 1, 'plant.example': 0, 'plant.f': ['x1**2', '0'],
        'plant.g': ['1', '1 + x1**2'], 'plant.x0': [0.0], 'controller.example': 0,
        'controller.g': ['1', '1 + x1**2'], **law},
        'grid': {'controller': ['dsc_pe', 'dsc_classic']}})
    spec = campaign.points()[1].experiment(tmp_path / 'run', tmp_path / 'point.yaml')
    assert spec.resolve().plant_order == 2
    sections = yaml.safe_load((tmp_path / 'point.yaml').read_text())
    assert sections['dsc_classic']['ros__parameters']['g'] == ['1', '1 + x1**2']
    assert 'beta' not in sections['dsc_classic']['ros__parameters']
    header = columns(campaign.axes, spec.resolve().plant_order)
    assert 'final_w_norm2' in header and 'final_w_norm3' not in header


SWITCHING_SPEC = {'base': {'duration': 1, 'example': 1, 'controller': 'dsc_classic',
                           'standby': 'pe2=dsc_pe', 'shadow': ['dsc_pe'],
                           'pe2.sigma_scale': 2, 'dsc_pe.beta': 3},
                  'grid': {'switch': ['0.5=pe2', ['0.25=pe2', '0.75=dsc_classic']],
                           'transfer': ['none', 'blend:0.1']}}


def test_switching_keys_set_the_run_and_its_controllers_sections(tmp_path):
    campaign = parse_campaign(SWITCHING_SPEC)
    assert campaign.switching and not parse_campaign(SWEEP_SPEC).switching
    points = campaign.points()
    assert len(points) == 4
    point = points[1]
    assert point.members() == {'pe2': 'dsc_pe', 'dsc_pe': 'dsc_pe'}
    # a member's own section, in its kind's declared types; controller.NAME is the active one's
    assert point.sections() == {'pe2': {'sigma_scale': 2.0}, 'dsc_pe': {'beta': [3.0]}}
    spec = point.experiment(tmp_path / 'run', tmp_path / 'point.yaml')
    assert (spec.standby, spec.shadows, spec.switches, spec.transfer, spec.fallback) == (
        ('pe2=dsc_pe',), ('dsc_pe',), ('0.5=pe2',), 'blend:0.1', None)
    assert points[2].experiment(tmp_path / 'r2', tmp_path / 'p2.yaml').switches == (
        '0.25=pe2', '0.75=dsc_classic')
    resolved = spec.resolve(output=False)
    assert resolved.node_parameters()['pe2']['sigma_scale'] == 2.0
    assert [(s.step, s.to) for s in resolved.switches] == [(500, 'pe2')]
    header = columns(campaign.axes, 3, switching=campaign.switching)
    assert header[-len(SWITCHING_COLUMNS):] == list(SWITCHING_COLUMNS)
    assert not set(SWITCHING_COLUMNS) & set(columns(campaign.axes, 3))


def test_switching_cells_count_switches_failovers_and_failed_controllers():
    assert switching_cells([], []) == {'switches_done': 0, 'failovers': 0,
                                       'failed_controllers': 0, 'max_bump': None,
                                       'rms_e1_after_last_switch': None}
    events = [{'cause': 'scheduled', 'bump': 2.0, 'rms_e1_after': 0.1},
              {'cause': 'RuntimeError: boom', 'bump': 5.0, 'rms_e1_after': 0.2},
              {'cause': 'requested', 'bump': None, 'rms_e1_after': 0.3}]
    assert switching_cells(events, ['a', 'b', 'a']) == {
        'switches_done': 2, 'failovers': 1, 'failed_controllers': 2, 'max_bump': 5.0,
        'rms_e1_after_last_switch': 0.3}


FAILING_LAW = """
class Failing:
    \"\"\"u = -k (x1 - y_r); raises from t = 0.2 s on.\"\"\"

    def __init__(self, order, **parameters):
        self.order = order

    def step(self, t, x, y_r, dy_r, dt):
        if t >= 0.2 - 1e-12:
            raise RuntimeError('boom')
        return -50.0 * (x[0] - y_r)
"""


def test_in_process_rows_carry_the_switch_and_fallback_outcome(tmp_path):
    law = tmp_path / 'failing.py'
    law.write_text(FAILING_LAW)
    campaign = parse_campaign({
        'base': {'duration': 0.5, 'example': 1, 'standby': 'pe2=dsc_pe', 'fallback': 'dsc_pe',
                 'switch': '0.3=pe2'},
        'grid': {'controller': ['dsc_classic', f'{law}:Failing']}})
    switched, failed = (inprocess_task(point) for point in campaign.points())
    assert switched['status'] == 'ok', switched.get('error')
    assert (switched['switches_done'], switched['failovers'],
            switched['failed_controllers']) == (1, 0, 0)
    # the bump is |u(k_s) − u(k_s − 1)| of the loop's own u at the switch step
    loop = run_inprocess(campaign.points()[0].experiment(tmp_path / 'a', tmp_path / 'a.yaml')
                         ).loop
    assert switched['max_bump'] == abs(loop.u[300] - loop.u[299])
    assert failed['status'] == 'ok', failed.get('error')
    # the law fails at step 200, the fallback takes that step; the switch to pe2 still lands
    assert (failed['switches_done'], failed['failovers'], failed['failed_controllers']) == (
        1, 1, 1)


def test_graph_rows_take_the_outcome_from_the_summary():
    summary = {'controllers': {
        'switches': [{'cause': 'scheduled', 'bump': 1.5, 'rms_e1_after': 0.01},
                     {'cause': 'stale control', 'bump': 0.5, 'rms_e1_after': 0.02}],
        'failures': [{'step': 9, 'name': 'pe2', 'cause': 'stale control'}],
        'lost': [{'name': 'shadow', 'exit_code': -9, 'cause': ''}]}}
    assert _graph_switching(summary) == {
        'switches_done': 1, 'failovers': 1, 'failed_controllers': 2, 'max_bump': 1.5,
        'rms_e1_after_last_switch': 0.02}
    assert _graph_switching({'rms_e1': 0.1}) == {}  # a run of one controller
