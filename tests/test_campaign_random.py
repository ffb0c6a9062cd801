"""Randomised plants and failure-aware statistics in campaigns: draws from (seed, key), the
statistics against numpy and CVaR by hand, failures in the rate, and one small in-process
campaign with distributions, actuator limits and a violation stop. No ROS process starts."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from cndsc_tools.campaigns.draws import DRAW_STREAM, draw
from cndsc_tools.campaigns.report import aggregate, cvar, ratio_rows, statistics
from cndsc_tools.campaigns.spec import SpecError, parse_campaign

ROOT = Path(__file__).resolve().parents[1]
X0 = {'uniform': [[-0.1, 0.1], [-0.2, 0.2], [0.0, 0.05]]}
G = {'uniform': [0.9, 1.1]}


def test_draws_are_reproducible_from_the_seed_and_differ_across_seeds_and_keys():
    assert draw(G, 3, 'plant.g_factor') == draw(G, 3, 'plant.g_factor')
    assert draw(G, 3, 'plant.g_factor') != draw(G, 4, 'plant.g_factor')
    assert draw(G, 3, 'plant.g_factor') != draw(G, 3, 'controller.sigma_scale')
    x0 = draw(X0, 3, 'plant.x0')
    assert len(x0) == 3 and -0.1 <= x0[0] <= 0.1 and -0.2 <= x0[1] <= 0.2
    assert 0 <= x0[2] <= 0.05
    values = [draw({'normal': [1.0, 0.1]}, seed, 'k') for seed in range(2000)]
    assert abs(np.mean(values) - 1.0) < 0.01 and abs(np.std(values) - 0.1) < 0.01
    # its own stream: not the first draw of numpy's generator of the bare seed
    assert draw(G, 3, 'plant.g_factor') != 0.9 + 0.2 * np.random.default_rng(3).random()
    assert DRAW_STREAM != 3


def test_both_controllers_of_a_seed_meet_the_same_plant(tmp_path):
    campaign = parse_campaign({
        'base': {'example': 1, 'duration': 0.1, 'plant.x0': X0, 'plant.g_factor': G},
        'grid': {'controller': ['dsc_pe', 'dsc_classic']}, 'seeds': 3})
    points = campaign.points()
    assert campaign.drawn_keys == ['plant.x0', 'plant.g_factor']
    by_seed = {}
    for point in points:
        by_seed.setdefault(point.seed, []).append(point.drawn())
    assert all(len(d) == 2 and d[0] == d[1] for d in by_seed.values())
    assert by_seed[0] != by_seed[1] != by_seed[2]
    spec = points[0].experiment(tmp_path / 'run', tmp_path / 'p.yaml')
    section = yaml.safe_load((tmp_path / 'p.yaml').read_text())['plant']['ros__parameters']
    assert section == {'x0': points[0].drawn()['plant.x0'],
                       'g_factor': [points[0].drawn()['plant.g_factor']]}
    assert spec.params[-1] == tmp_path / 'p.yaml'


def test_a_distribution_may_be_one_value_of_a_grid_list():
    campaign = parse_campaign({
        'base': {'example': 1, 'duration': 0.1, 'controller': 'dsc_pe'},
        'grid': {'plant.g_factor': [1.0, G]}, 'seeds': [5]})
    fixed, drawn = campaign.points()
    assert fixed.drawn() == {} and drawn.drawn() == {'plant.g_factor': draw(G, 5,
                                                                            'plant.g_factor')}


@pytest.mark.parametrize('base, start', [
    ({'plant.g_factor': {'triangular': [0, 1]}},
     "spec: base.plant.g_factor: unknown distribution 'triangular' (known: uniform, normal)"),
    ({'plant.g_factor': {'uniform': [1.1, 0.9]}}, 'spec: base.plant.g_factor: uniform: low'),
    ({'plant.g_factor': {'normal': [1.0, -1]}}, 'spec: base.plant.g_factor: normal: std'),
    ({'plant.x0': {'uniform': [[0, 1], [0]]}}, 'spec: base.plant.x0: uniform: needs'),
    ({'duration': {'uniform': [1, 2]}}, 'spec: base.duration: a distribution may stand only'),
    ({'u_max': 0}, 'spec: base.u_max = 0: --u-max: must be a finite number > 0'),
    ({'state_bounds': 'x9=-1:1'}, "spec: base.state_bounds = 'x9=-1:1': --state-bounds: "
                                  "unknown state 'x9'"),
])
def test_a_bad_distribution_or_limit_is_one_line_naming_the_key(base, start):
    with pytest.raises(SpecError) as caught:
        parse_campaign({'base': {'example': 1, 'duration': 0.1, 'controller': 'dsc_pe',
                                 **base}})
    assert str(caught.value).startswith(start), str(caught.value)
    assert '\n' not in str(caught.value)


def test_the_script_refuses_an_unknown_distribution_with_exit_2_and_writes_nothing(tmp_path):
    spec = tmp_path / 'spec.yaml'
    spec.write_text(yaml.safe_dump({'base': {'example': 1, 'duration': 0.1,
                                             'controller': 'dsc_pe',
                                             'plant.g_factor': {'beta': [1, 2]}}}))
    out = tmp_path / 'out'
    done = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'campaign.py'), str(spec),
                           '--out', str(out)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert len(done.stderr.splitlines()) == 1 and "unknown distribution 'beta'" in done.stderr
    assert not out.exists()


def test_statistics_against_numpy_and_cvar_by_hand():
    values = [0.3, 0.1, 0.7, 0.2, 0.9, 0.4, 0.6, 0.5, 0.8, 1.0]
    s = statistics(values)
    assert s['n'] == 10 and s['mean'] == np.mean(values) and s['std'] == np.std(values)
    assert s['median'] == np.median(values) and s['min'] == 0.1 and s['max'] == 1.0
    assert s['worst'] == 1.0
    assert s['cvar10'] == 1.0  # the worst ⌈0.1·10⌉ = 1 run: the worst case
    assert s['cvar50'] == pytest.approx((1.0 + 0.9 + 0.8 + 0.7 + 0.6) / 5)
    assert cvar(list(range(30)), 0.1) == pytest.approx((29 + 28 + 27) / 3)  # ⌈3.0000…4⌉ = 3
    assert cvar([2.0, 1.0, 3.0], 0.1) == 3.0 and cvar([2.0, 1.0, 3.0], 0.5) == 2.5
    assert statistics([None, 'x'])['n'] == 0 and statistics([])['cvar50'] is None


def test_failures_count_in_the_rate_and_stay_out_of_the_statistics():
    records = [{'controller': 'dsc_pe', 'seed': s, 'status': status, 'rms_e1': value}
               for s, (status, value) in enumerate([('ok', 1.0), ('ok', 3.0),
                                                    ('diverged', None), ('violated', 50.0),
                                                    ('failed', None)])]
    records += [{'controller': 'dsc_classic', 'seed': s, 'status': 'ok', 'rms_e1': 2.0}
                for s in range(5)]
    stats = aggregate(records, ['controller', 'seed'], ['rms_e1'])
    pe = next(g for g in stats.values() if g['axes']['controller'] == 'dsc_pe')
    assert (pe['runs'], pe['failed'], pe['failure_rate']) == (5, 3, 0.6)
    assert pe['rms_e1']['n'] == 2 and pe['rms_e1']['mean'] == 2.0 and pe['rms_e1']['max'] == 3
    ratios, = ratio_rows(records, ['controller', 'seed'])
    assert ratios['lost'] == {'dsc_pe': 3, 'dsc_classic': 0}
    assert ratios['rms_e1'] == 1.0 and ratios['rms_e1_range'] == (0.5, 1.5)


def test_a_random_limited_campaign_end_to_end(tmp_path):
    spec = tmp_path / 'spec.yaml'
    spec.write_text(yaml.safe_dump({
        'base': {'example': 1, 'duration': 0.3, 'plant.x0': X0, 'plant.g_factor': G,
                 'u_max': 500, 'state_bounds': 'x3=-8:8'},
        'grid': {'controller': ['dsc_pe', 'dsc_classic'], 'stop_on_violation': [False, True]},
        'seeds': 2}))
    out = tmp_path / 'out'
    done = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'campaign.py'), str(spec),
                           '--out', str(out), '--quiet', '--workers', '1'],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    with open(out / 'results.csv', newline='') as handle:
        found = list(csv.DictReader(handle))
    assert len(found) == 8
    for seed in ('0', '1'):
        drawn = {(r['drawn.plant.x0'], r['drawn.plant.g_factor']) for r in found
                 if r['seed'] == seed}
        assert len(drawn) == 1  # every controller and setting of a seed: the same plant
    assert len({r['drawn.plant.x0'] for r in found}) == 2
    stopped = [r for r in found if r['stop_on_violation'] == 'True']
    assert {r['status'] for r in stopped} == {'violated'}
    counted = [r for r in found if r['stop_on_violation'] == 'False']
    assert {r['status'] for r in counted} == {'ok'}
    assert all(int(r['violation_steps']) > 0 and 0 < float(r['saturation_fraction']) < 1
               for r in counted)
    x0 = json.loads(counted[0]['drawn.plant.x0'])
    assert len(x0) == 3 and abs(x0[0]) <= 0.1
    with open(out / 'aggregate.csv', newline='') as handle:
        aggregated = list(csv.DictReader(handle))
    assert {'failure_rate', 'rms_e1_cvar10', 'rms_e1_cvar50', 'rms_e1_median',
            'saturation_fraction_mean'} <= set(aggregated[0])
    assert sorted(float(a['failure_rate']) for a in aggregated) == [0.0, 0.0, 1.0, 1.0]
    report = (out / 'report.md').read_text()
    assert '4 violated' in report and 'CVaR0.1' in report and 'saturated steps' in report
    assert '| 0 / 2 |' in report  # the violated points: none of their 2 runs completed
