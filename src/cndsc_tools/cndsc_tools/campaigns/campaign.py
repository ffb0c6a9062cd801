"""Campaigns: sweeps and Monte-Carlo over controllers, examples, gains and disturbances.

:func:`run_campaign` reads a spec (:mod:`cndsc_tools.campaigns.spec`), checks every point,
runs the points that ``DIR/results.csv`` does not hold yet on Dask
(:mod:`cndsc_tools.campaigns.execution`), optionally re-runs K of them on the node graph
(:mod:`cndsc_tools.campaigns.verify`) and writes the report
(:mod:`cndsc_tools.campaigns.report`). ``DIR/campaign.yaml`` keeps the spec; a later call
with the same base resumes, and may add grid values or seeds. No rclpy import.
"""

import json
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from cndsc_analysis.bag import PathLike
from cndsc_core.live import LiveOptionError, live_settings
from cndsc_tools.campaigns.execution import (
    BACKENDS,
    ClusterError,
    dask_client,
    execute,
    run_campaign_points,
)
from cndsc_tools.campaigns.report import write_report
from cndsc_tools.campaigns.results import (
    DRAWN,
    RESULTS,
    STATUSES,
    ResultsError,
    ResultsFile,
    columns,
)
from cndsc_tools.campaigns.spec import Campaign, SpecError, load_campaign
from cndsc_tools.campaigns.verify import (
    choose_points,
    read_verification,
    verify_task,
    write_verification,
)
from cndsc_tools.supervision import ExperimentError

__all__ = ['CampaignError', 'SPEC_COPY', 'run_campaign']

#: The spec as this directory's campaign ran it; its base must match for a resume.
SPEC_COPY = 'campaign.yaml'


class CampaignError(RuntimeError):
    """A campaign that cannot run (``exit_code`` 2: bad input, nothing run) or whose
    verification found a difference (1)."""

    def __init__(self, message: str, exit_code: int = 2) -> None:
        super().__init__(message)
        self.exit_code = exit_code


def _plant_order(campaign: Campaign) -> int:
    """The largest plant order among the points."""
    with tempfile.TemporaryDirectory(prefix='cndsc-campaign-order-') as tmp:
        return max(point.experiment(Path(tmp) / 'run', Path(tmp) / 'p.yaml').resolve(
            output=False).plant_order for point in campaign.points())


def _check_out(out: PathLike, campaign: Campaign) -> None:
    """``out`` is new, empty, or this campaign's earlier directory (same base)."""
    out = Path(out)
    if not out.exists():
        return
    if not out.is_dir():
        raise CampaignError(f'--out: {out} exists and is not a directory')
    copy = out / SPEC_COPY
    if not copy.exists():
        if any(out.iterdir()):
            raise CampaignError(f'--out: {out} is not empty and holds no {SPEC_COPY}: not a '
                                'campaign directory; choose a new one')
        return
    earlier = yaml.safe_load(copy.read_text()) or {}
    if earlier.get('base') != campaign.identity():
        raise CampaignError(f'--out: {out} holds a campaign of another base ({copy}); resume '
                            'with the same base, or choose a new --out')


def _open_results(out: Path, campaign: Campaign, header: Sequence[str]) -> ResultsFile:
    """Create (or reopen) ``out`` with its results file and its copy of the spec."""
    out.mkdir(parents=True, exist_ok=True)
    try:
        results = ResultsFile(out / RESULTS, header)
    except ResultsError as error:
        raise CampaignError(str(error)) from None
    (out / SPEC_COPY).write_text(yaml.safe_dump(
        {'base': campaign.identity(), 'grid': campaign.grid, 'seeds': campaign.seeds},
        sort_keys=False))
    return results


def _check_live(live: Mapping[str, Any] | None, backend: str, workers: int,
                scheduler: str | None) -> None:
    """The live-view options: one graph run at a time, on this machine, a free port."""
    if not live:
        return
    if live.get('live') is not None:
        if backend != 'graph':
            raise CampaignError('--live: serves the recorder of a graph run; use it with '
                                '--backend graph')
        if workers != 1 or scheduler:
            raise CampaignError(f'--live: one point at a time on this machine; use it with '
                                f'--workers 1 and no --scheduler (got --workers {workers}'
                                + (f', --scheduler {scheduler})' if scheduler else ')'))
    try:
        live_settings(live.get('live'), live.get('live_rate'), bool(live.get('live_wait')))
    except LiveOptionError as error:
        raise CampaignError(str(error)) from None


def run_campaign(spec_path: PathLike, out: PathLike, backend: str = 'inprocess',
                 workers: int | None = None, scheduler: str | None = None, verify: int = 0,
                 progress: bool = True, command: str = '', composed: bool = False,
                 live: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Run (or resume) a campaign; write ``results.csv``, ``report.md`` and the figures.

    Parameters
    ----------
    spec_path : path-like
        The campaign's YAML spec.
    out : path-like
        The campaign directory.
    backend : str
        'inprocess' or 'graph'.
    workers : int, optional
        Processes of the local cluster, and the most graphs at once per machine (default:
        the CPU count).
    scheduler : str, optional
        ``tcp://HOST:PORT`` of a running Dask scheduler instead of a local cluster.
    verify : int
        Points to re-run on the graph and compare (in-process backend only).
    progress : bool
        Show progress bars.
    command : str
        The command line, for the report.
    composed : bool
        Graph runs (``backend`` 'graph', or verification) with their nodes in one container
        process (``--composed``).
    live : dict, optional
        The live view of each graph run in turn: the ExperimentSpec's fields ``live``
        (``[HOST:]PORT``), ``live_rate`` and ``live_wait``; only with ``backend`` 'graph', one
        local worker.

    Returns
    -------
    dict
        ``points``, ``ran``, ``wall_s``, ``statuses`` (status -> rows), ``verified``
        (verdict -> points), ``report``.

    Raises
    ------
    CampaignError
        Exit 2, one line, nothing run: a bad spec or option, a foreign ``out``, a cluster
        that cannot be reached. Exit 1: a verified point differs (everything written).
    """
    workers = (os.cpu_count() or 1) if workers is None else workers
    if backend not in BACKENDS:
        raise CampaignError(f'--backend: must be one of {", ".join(BACKENDS)} (got {backend})')
    if workers < 1:
        raise CampaignError(f'--workers: must be >= 1 (got {workers})')
    try:
        campaign = load_campaign(spec_path)
    except SpecError as error:
        raise CampaignError(str(error)) from None
    points = campaign.points()
    if verify and backend != 'inprocess':
        raise CampaignError('--verify-on-graph: compares in-process rows with the graph; '
                            'use it with --backend inprocess')
    if composed and backend != 'graph' and not verify:
        raise CampaignError('--composed: puts graph runs in one container process; use it '
                            'with --backend graph or --verify-on-graph')
    _check_live(live, backend, workers, scheduler)
    if not 0 <= verify <= len(points):
        raise CampaignError(f'--verify-on-graph: must be 0..{len(points)}, the number of '
                            f'points (got {verify})')
    _check_out(out, campaign)
    header = columns(campaign.axes, _plant_order(campaign),
                     [f'{DRAWN}{key}' for key in campaign.drawn_keys], campaign.switching)
    out = Path(out)
    verification: list[dict[str, Any]] = []
    try:
        with dask_client(workers, scheduler) as client:  # reached before anything is written
            results = _open_results(out, campaign, header)
            todo = [point for point in points if point.point_id not in results.done]
            wall = run_campaign_points(client, todo, backend, out, workers, results.append,
                                       progress, composed, live) if todo else 0.0
            if verify:
                rows = {r['point_id']: r for r in results.records()}
                tasks = [(verify_task, (p, str(out.resolve() / 'verify' / p.point_id),
                                        workers, rows[p.point_id], composed),
                          {'point_id': p.point_id, 'verdict': 'differs'})
                         for p in choose_points(points, verify)]
                execute(client, tasks, verification.append, progress, label='verify')
                write_verification(out, verification)
            else:  # an earlier call's verification still holds: rows are never re-run
                verification = read_verification(out)
    except ClusterError as error:
        raise CampaignError(str(error)) from None
    except ExperimentError as error:
        raise CampaignError(str(error), error.exit_code) from None
    position = {point.point_id: index for index, point in enumerate(points)}
    records = sorted(results.records(), key=lambda r: position.get(r['point_id'], len(points)))
    statuses = {s: sum(r['status'] == s for r in records) for s in STATUSES}
    timing = (f'This call ran {len(todo)} points in {wall:.1f} s ({backend}, '
              f'{scheduler or f"{workers} local workers"}).')
    report = write_report(out, campaign, records, header[header.index('backend') + 1:],
                          command, verification, timing)
    verdicts: dict[str | None, int] = {}
    for record in verification if verify else ():
        verdicts[record.get('verdict')] = verdicts.get(record.get('verdict'), 0) + 1
    summary = {'points': len(points), 'ran': len(todo), 'wall_s': wall, 'statuses': statuses,
               'verified': verdicts, 'report': str(report)}
    if verdicts.get('differs'):
        raise CampaignError(f'--verify-on-graph: {verdicts["differs"]} of {verify} points '
                            f'differ between graph and in-process (see {report}): '
                            f'{json.dumps(verdicts)}', 1)
    return summary
