"""Campaigns on the node graph: --verify-on-graph, and the graph backend's rows equal to the
in-process rows of the same spec."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from cndsc_tools.campaigns.results import metric_columns

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[1]
SPEC = {'base': {'duration': 0.5, 'example': 2, 'plant.x0': [0.05, 0.0, 0.0]},
        'grid': {'controller': ['dsc_pe', 'dsc_classic'],
                 'controller.sigma_scale': [0.5, 1.0]}}


def campaign(spec, out, *options):
    return subprocess.run([sys.executable, str(ROOT / 'scripts' / 'campaign.py'), str(spec),
                           '--out', str(out), '--quiet', '--workers', '2', *options],
                          capture_output=True, text=True, timeout=600)


def read(path):
    with open(path, newline='') as handle:
        return {row['point_id']: row for row in csv.DictReader(handle)}


@pytest.fixture(scope='module')
def spec(tmp_path_factory):
    path = tmp_path_factory.mktemp('campaign') / 'spec.yaml'
    path.write_text(yaml.safe_dump(SPEC))
    return path


def test_verify_on_graph_compares_k_points_bit_for_bit(spec, tmp_path):
    done = campaign(spec, tmp_path / 'out', '--verify-on-graph', '2')
    assert done.returncode == 0, done.stderr
    assert 'verified on the graph: 2 equal' in done.stdout
    verified = read(tmp_path / 'out' / 'verification.csv')
    assert len(verified) == 2
    for record in verified.values():
        assert record['graph_status'] == 'ok'
        assert [record[c] for c in ('u_equal', 'x_equal', 'diagnostics_equal',
                                    'metrics_equal')] == ['True'] * 4
        assert float(record['max_abs_du']) == 0.0
        assert (tmp_path / 'out' / 'verify' / record['point_id'] / 'bag').is_dir()
    report = (tmp_path / 'out' / 'report.md').read_text()
    assert '## Verified on the node graph' in report and '2 of 2 agree' in report


def test_the_graph_backend_gives_the_in_process_rows(tmp_path):
    spec = tmp_path / 'spec.yaml'
    spec.write_text(yaml.safe_dump({**SPEC, 'grid': {**SPEC['grid'],
                                                     'controller.sigma_scale': [0.5]}}))
    graph = campaign(spec, tmp_path / 'graph', '--backend', 'graph')
    assert graph.returncode == 0, graph.stderr
    inprocess = campaign(spec, tmp_path / 'inprocess')
    assert inprocess.returncode == 0, inprocess.stderr
    on_graph, in_process = read(tmp_path / 'graph' / 'results.csv'), read(
        tmp_path / 'inprocess' / 'results.csv')
    assert set(on_graph) == set(in_process) and len(on_graph) == 2
    for point_id, row in on_graph.items():
        assert row['status'] == 'ok' and row['backend'] == 'graph'
        assert (tmp_path / 'graph' / 'runs' / point_id / 'summary.json').is_file()
        for key in metric_columns(3):
            assert row[key] == in_process[point_id][key], key


def test_verify_on_graph_composed(spec, tmp_path):
    """--composed: the verified point runs in one container process, bit for bit equal."""
    done = campaign(spec, tmp_path / 'out', '--verify-on-graph', '1', '--composed')
    assert done.returncode == 0, done.stderr
    assert 'verified on the graph: 1 equal' in done.stdout
    [record] = read(tmp_path / 'out' / 'verification.csv').values()
    run_dir = tmp_path / 'out' / 'verify' / record['point_id']
    assert json.loads((run_dir / 'summary.json').read_text())['composed']
    assert sorted(p.name for p in (run_dir / 'logs').iterdir()) == ['composed.log']
