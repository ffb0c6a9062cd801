"""Campaigns on Dask: the local cluster, a scheduler and two workers started apart, resume
(also after a kill), a diverging point. In-process points only: no ROS process starts. A test
that starts a cluster waits seconds for it: it is marked ``slow``."""

import csv
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from cndsc_tools.campaigns.results import ResultsFile, columns
from cndsc_tools.campaigns.spec import parse_campaign
from cndsc_tools.inprocess import run_inprocess

ROOT = Path(__file__).resolve().parents[1]
DASK = Path(sys.executable).parent / 'dask'
SPEC = {'base': {'duration': 1, 'rate': 1000},
        'grid': {'example': [1, 2, 3], 'controller': ['dsc_pe', 'dsc_classic']}}


def write_spec(path, data):
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def campaign(spec, out, *options, timeout=300):
    """Run scripts/campaign.py; returns the finished process."""
    return subprocess.run([sys.executable, str(ROOT / 'scripts' / 'campaign.py'), str(spec),
                           '--out', str(out), '--quiet', *options], capture_output=True,
                          text=True, timeout=timeout)


def rows(out):
    with open(Path(out) / 'results.csv', newline='') as handle:
        return list(csv.DictReader(handle))


@pytest.mark.slow
def test_a_sweep_on_the_local_cluster_then_a_resume(tmp_path):
    spec = write_spec(tmp_path / 'spec.yaml', SPEC)
    out = tmp_path / 'out'
    done = campaign(spec, out, '--workers', '2')
    assert done.returncode == 0, done.stderr
    assert '6 points (6 run now' in done.stdout
    found = rows(out)
    assert sorted((r['example'], r['controller']) for r in found) == sorted(
        (str(e), c) for e in (1, 2, 3) for c in ('dsc_pe', 'dsc_classic'))
    assert {r['status'] for r in found} == {'ok'}
    assert {'rms_e1', 'max_abs_e1_after_1s', 'iae_e1', 'rms_f_err3', 'final_w_norm3',
            'max_abs_u', 'wall_time_s'} <= set(found[0])
    # A row holds what the in-process run of its point gives, to the last bit.
    point = next(p for p in parse_campaign(SPEC).points() if p.point_id == found[0]['point_id'])
    metrics = run_inprocess(point.experiment(tmp_path / 'x', tmp_path / 'x.yaml')).metrics
    assert float(found[0]['rms_e1']) == metrics['rms_e1']
    assert float(found[0]['iae_e1']) == metrics['iae_e1']
    report = (out / 'report.md').read_text()
    assert '## DSC-PE / DSC-CLASSIC' in report and '![example](example.png)' in report
    from matplotlib.image import imread
    image = imread(out / 'example.png')
    assert image.shape[0] > 300 and image.shape[1] > 400
    # Both controllers' curves are drawn (matplotlib's first two colours, tab:blue and
    # tab:orange), not a blank canvas.
    for rgb in ((0.12, 0.47, 0.71), (1.0, 0.50, 0.05)):
        assert np.any(np.all(np.abs(image[..., :3] - rgb) < 0.02, axis=-1)), rgb
    # Again: nothing left to run. A grid grown by one value runs only the new points (one
    # worker is enough for that).
    again = campaign(spec, out, '--workers', '1')
    assert again.returncode == 0 and '6 points (0 run now' in again.stdout
    assert rows(out) == found
    grown = write_spec(tmp_path / 'grown.yaml', {
        **SPEC, 'grid': {**SPEC['grid'], 'controller': ['dsc_pe', 'dsc_classic',
                                                        'examples/surface_law.py:SurfaceLaw']}})
    more = subprocess.run([sys.executable, str(ROOT / 'scripts' / 'campaign.py'), str(grown),
                           '--out', str(out), '--quiet', '--workers', '1'], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert more.returncode == 0, more.stderr
    assert '9 points (3 run now' in more.stdout
    assert rows(out)[:6] == found and len(rows(out)) == 9


@pytest.mark.slow
def test_a_diverging_point_is_a_row_not_a_crash(tmp_path):
    spec = write_spec(tmp_path / 'spec.yaml', {
        'base': {'duration': 1, 'example': 1, 'controller': 'dsc_pe'},
        'grid': {'plant.x0': [[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]}})
    done = campaign(spec, tmp_path / 'out', '--workers', '1')
    assert done.returncode == 0, done.stderr
    by_x0 = {r['plant.x0']: r for r in rows(tmp_path / 'out')}
    assert by_x0['[0.0, 0.0, 0.0]']['status'] == 'ok'
    diverged = by_x0['[3.0, 0.0, 0.0]']
    assert diverged['status'] == 'diverged' and diverged['error']
    assert diverged['rms_e1'] == ''
    report = (tmp_path / 'out' / 'report.md').read_text()
    assert '## Points that did not complete' in report and 'diverged' in report


@pytest.mark.slow
def test_a_killed_campaign_loses_only_the_points_in_flight(tmp_path):
    spec = write_spec(tmp_path / 'spec.yaml', {
        'base': {'duration': 2, 'example': 1},
        'grid': {'controller': ['dsc_pe', 'dsc_classic'],
                 'controller.sigma_scale': [0.5, 0.75, 1.0, 1.5, 2.0]}})
    out = tmp_path / 'out'
    process = subprocess.Popen([sys.executable, str(ROOT / 'scripts' / 'campaign.py'),
                                str(spec), '--out', str(out), '--quiet', '--workers', '1'],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (
                (out / 'results.csv').exists() and len(rows(out)) >= 2):
            time.sleep(0.05)
    finally:
        os.killpg(process.pid, signal.SIGKILL)  # the campaign, its cluster and its workers
        process.wait(timeout=30)
    kept = rows(out)
    assert 2 <= len(kept) < 10
    done = campaign(spec, out, '--workers', '1')
    assert done.returncode == 0, done.stderr
    assert f'10 points ({10 - len(kept)} run now' in done.stdout
    final = rows(out)
    assert final[:len(kept)] == kept
    assert len({r['point_id'] for r in final}) == 10 and {r['status'] for r in final} == {'ok'}


def test_a_torn_last_line_is_dropped_when_the_file_is_opened_again(tmp_path):
    header = columns(['example', 'controller'], 3)
    path = tmp_path / 'results.csv'
    results = ResultsFile(path, header)
    results.append({'point_id': 'a1', 'example': 1, 'controller': 'dsc_pe', 'status': 'ok',
                    'rms_e1': 0.1 + 0.2})
    with open(path, 'a') as handle:
        handle.write('b2,2,dsc_pe,o')  # a kill in the middle of a row
    reopened = ResultsFile(path, header)
    assert reopened.done == {'a1'}
    assert reopened.records()[0]['rms_e1'] == 0.1 + 0.2  # exact, not rounded
    assert path.read_text().endswith('\n')


def free_port():
    with socket.socket() as probe:
        probe.bind(('127.0.0.1', 0))
        return probe.getsockname()[1]


def stop(processes):
    for process in processes:
        if process.poll() is None:
            process.terminate()
    for process in processes:
        try:
            process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=10)


@pytest.mark.slow
def test_a_separately_started_scheduler_and_two_workers(tmp_path):
    port = free_port()
    address = f'tcp://127.0.0.1:{port}'
    started = []
    try:
        started.append(subprocess.Popen(
            [str(DASK), 'scheduler', '--host', '127.0.0.1', '--port', str(port),
             '--no-dashboard'], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        for name in ('w1', 'w2'):
            started.append(subprocess.Popen(
                [str(DASK), 'worker', address, '--nthreads', '1', '--name', name,
                 '--host', '127.0.0.1', '--no-dashboard'],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        from dask.distributed import Client
        with Client(address, timeout='60s') as client:
            client.wait_for_workers(2, timeout=60)
        spec = write_spec(tmp_path / 'spec.yaml', SPEC)
        done = campaign(spec, tmp_path / 'remote', '--scheduler', address, '--workers', '2')
        assert done.returncode == 0, done.stderr
        assert '6 points (6 run now' in done.stdout
        remote = {r['point_id']: r for r in rows(tmp_path / 'remote')}
        assert {r['status'] for r in remote.values()} == {'ok'}
        # The same numbers as in this process (the cluster changes where, not what).
        for point in parse_campaign(SPEC).points()[:2]:
            metrics = run_inprocess(point.experiment(tmp_path / 'x', tmp_path / 'x.yaml'))
            assert float(remote[point.point_id]['rms_e1']) == metrics.metrics['rms_e1']
        assert f'(inprocess, {address})' in (tmp_path / 'remote' / 'report.md').read_text()
        with Client(address, timeout='60s') as client:  # both workers ran points
            ran = client.run(lambda dask_worker: sum(
                'inprocess_task' in str(entry[0]) and entry[2] == 'memory'
                for entry in dask_worker.state.log))
        assert len(ran) == 2 and sum(ran.values()) == 6 and min(ran.values()) >= 1
    finally:
        stop(started[::-1])


@pytest.mark.slow
def test_an_unreachable_scheduler_is_exit_2(tmp_path):
    spec = write_spec(tmp_path / 'spec.yaml', SPEC)
    done = campaign(spec, tmp_path / 'out', '--scheduler', f'tcp://127.0.0.1:{free_port()}',
                    timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().startswith('campaign.py: --scheduler: cannot connect to')


@pytest.mark.parametrize('options, start', [
    (['--backend', 'graph', '--verify-on-graph', '1'], 'campaign.py: --verify-on-graph: '),
    (['--verify-on-graph', '7'], 'campaign.py: --verify-on-graph: must be 0..6'),
    (['--workers', '0'], 'campaign.py: --workers: must be >= 1'),
    (['--composed'], 'campaign.py: --composed: puts graph runs in one container process'),
])
def test_bad_options_are_exit_2_and_run_nothing(tmp_path, options, start):
    spec = write_spec(tmp_path / 'spec.yaml', SPEC)
    done = campaign(spec, tmp_path / 'out', *options, timeout=120)
    assert done.returncode == 2 and done.stderr.startswith(start)
    assert not (tmp_path / 'out').exists()
