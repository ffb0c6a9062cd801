"""Running a campaign's points on Dask distributed, in-process or on the node graph.

Each point is one Dask task that returns its row; the client appends rows to
``results.csv`` as they complete (:class:`~cndsc_tools.campaigns.results.ResultsFile`), so
a second call runs only the points without a row. A point that diverges or fails is a row
with its status and error line; even a task that Dask itself loses (a worker killed) becomes
a ``failed`` row, never the end of the campaign.

* ``inprocess``: :func:`cndsc_tools.inprocess.run_inprocess` in the worker.
* ``graph``: a full node graph per point (:mod:`cndsc_tools.campaigns.point`, its own
  process, its own leased ROS domain), its run directory ``DIR/runs/<point_id>/``. At most
  ``slots`` graphs run at once per machine, whatever the number of Dask workers on it: a
  graph holds one of ``slots`` lock files in the machine's temporary directory.

The cluster is a local one of ``workers`` processes (one thread each), started and stopped
here, or the running cluster whose scheduler is at ``scheduler``. No rclpy import.
"""

import dataclasses
import fcntl
import json
import logging
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from tqdm import tqdm

from cndsc_analysis.bag import BagError, PathLike, read_run
from cndsc_analysis.metrics import compute_metrics, step_of, switch_metrics
from cndsc_core.actuator import constraint_report
from cndsc_core.switching import Bank
from cndsc_core.timebase import period_ns
from cndsc_tools.campaigns.point import spec_fields
from cndsc_tools.campaigns.results import DRAWN, EXTRA_COLUMNS, metric_columns
from cndsc_tools.campaigns.spec import Point
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.inprocess import InprocessRun, loop_run, run_inprocess

if TYPE_CHECKING:  # Dask is imported where it is used: a worker's tasks do not need it
    from dask.distributed import Client

__all__ = ['BACKENDS', 'ClusterError', 'dask_client', 'point_row', 'switching_cells',
           'inprocess_task',
           'graph_slot', 'run_on_graph', 'graph_status', 'graph_task', 'execute',
           'run_campaign_points']

BACKENDS = ('inprocess', 'graph')
#: Lock files of the graph slots of a machine.
SLOT_FILE = 'cndsc-campaign-graph-slot-{}.lock'
#: How long a client waits for a scheduler to answer.
CONNECT_TIMEOUT = '5s'
#: A task of :func:`execute`: ``(function, args, fallback)``; ``function(*args)`` is a row.
Task = tuple[Callable[..., dict[str, Any]], tuple[Any, ...], Mapping[str, Any]]


class ClusterError(RuntimeError):
    """The Dask cluster cannot be reached or started (one line)."""


def _load_point_code() -> None:
    """On a worker: import what the tasks run (its import time is the worker's start-up, not
    a point's)."""
    import cndsc_tools.inprocess  # noqa: F401  (the in-process loop and its core)


def _ready(client: 'Client', where: str) -> 'Client':
    """Every worker so far can import the tasks' code (a worker of another environment is
    named here, not in every row)."""
    try:
        client.run(_load_point_code)
    except Exception as error:  # the worker's own exception, whatever it is
        raise ClusterError(f'{where}: a worker cannot load cndsc_tools (run the workers in '
                           f'this project\'s environment): {_error_line(error)}') from None
    return client


@contextmanager
def dask_client(workers: int, scheduler: str | None = None) -> Iterator['Client']:
    """A Dask client: of a local cluster of ``workers`` processes, or of ``scheduler``."""
    from dask.distributed import Client, LocalCluster
    if scheduler:
        try:
            client = Client(scheduler, timeout=CONNECT_TIMEOUT)
        except (OSError, TimeoutError) as error:
            raise ClusterError(f'--scheduler: cannot connect to {scheduler}: {error}') from None
        with client:
            yield _ready(client, '--scheduler')
        return
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=None, silence_logs=logging.ERROR) as cluster, \
            Client(cluster) as client:
        yield _ready(client, 'local cluster')


def point_row(point: Point, backend: str) -> dict[str, Any]:
    """The row cells a point has before it runs: id, axes, the drawn values, example,
    controller, backend."""
    return {'point_id': point.point_id, **point.axes,
            **{f'{DRAWN}{key}': value for key, value in point.drawn().items()},
            'example': point.settings['example'], 'controller': point.settings['controller'],
            'backend': backend}


def _metrics(metrics: Mapping[str, Any],
             constraints: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The row's metric cells: the analysis' metrics, and those of :data:`EXTRA_COLUMNS`
    (``constraints``: a :func:`~cndsc_core.actuator.constraint_report`, or summary.json's
    ``constraints``)."""
    constraints = constraints or {}
    cells = {key: metrics.get(key) for key in (*metric_columns(metrics.get('order') or 0),
                                               *EXTRA_COLUMNS)}
    cells.update(violation_steps=constraints.get('violation_steps_total'),
                 first_violation_s=constraints.get('first_violation_s'))
    return cells


#: The causes of a switch (:class:`cndsc_core.switching.Switch`: on the schedule, or asked for
#: through the manager's switch_controller); any other cause is a fail-over's, the failure.
SWITCH_CAUSES = ('scheduled', 'requested')


def switching_cells(switches: Sequence[Mapping[str, Any]], failed: Iterable[str]
                    ) -> dict[str, Any]:
    """The row's :data:`~cndsc_tools.campaigns.results.SWITCHING_COLUMNS` of a point with
    several controllers.

    Parameters
    ----------
    switches : list of dict
        Every switch and fail-over done, in order (summary.json's ``controllers.switches``,
        or a :class:`~cndsc_core.switching.Selector`'s ``events`` with
        :func:`~cndsc_analysis.metrics.switch_metrics` merged in): ``cause`` (one of
        :data:`SWITCH_CAUSES` for a switch, the failure's for a fail-over), ``bump``,
        ``rms_e1_after``.
    failed : iterable of str
        The names of the controllers that failed or were lost (repeats allowed).
    """
    done = sum(event.get('cause') in SWITCH_CAUSES for event in switches)
    bumps = [event['bump'] for event in switches if event.get('bump') is not None]
    return {'switches_done': done, 'failovers': len(switches) - done,
            'failed_controllers': len(set(failed)), 'max_bump': max(bumps) if bumps else None,
            'rms_e1_after_last_switch': switches[-1].get('rms_e1_after') if switches else None}


def _inprocess_switching(result: InprocessRun, rate: float, name: str) -> dict[str, Any]:
    """:func:`switching_cells` of an in-process run ({} with one controller): the bank's
    switches with their bump and RMS e1 after, measured on the loop as on a bag."""
    bank = result.controller
    if not isinstance(bank, Bank):
        return {}
    step_ns = period_ns(rate)
    events = [dict(event) for event in bank.selector.events]
    for event, metrics in zip(events, switch_metrics(loop_run(result.loop, step_ns, name),
                                                     step_ns, [e['step'] for e in events])):
        event.update(metrics)
    return switching_cells(events, [failure['name'] for failure in bank.failures])


def _graph_switching(summary: Mapping[str, Any]) -> dict[str, Any]:
    """:func:`switching_cells` of a graph run from its summary.json ({} with one
    controller)."""
    section = summary.get('controllers')
    if not section:
        return {}
    failed = [entry.get('name') for key in ('failures', 'lost') for entry in section.get(key, [])]
    return switching_cells(section.get('switches', []), [n for n in failed if n])


def _error_line(error: BaseException) -> str:
    return f'{type(error).__name__}: {error}'.splitlines()[0]


def inprocess_task(point: Point) -> dict[str, Any]:
    """Run ``point`` in this worker; return its row."""
    start = time.perf_counter()
    row = point_row(point, 'inprocess')
    with tempfile.TemporaryDirectory(prefix='cndsc-point-') as tmp:
        spec = point.experiment(Path(tmp) / 'run', Path(tmp) / 'point.yaml')
        try:
            resolved_run = spec.resolve(output=False)
            with np.errstate(all='ignore'):  # a diverging loop overflows on its way out
                result = run_inprocess(resolved_run)
            loop, bounds = result.loop, resolved_run.bounds
            constraints = constraint_report(loop.t, loop.x, bounds) if bounds.active else None
            # a run stopped on a state violation is a failure, its metrics those it reached
            row.update(status='ok' if loop.violation_step is None else 'violated',
                       **_metrics(result.metrics, constraints),
                       **_inprocess_switching(result, spec.rate,
                                              resolved_run.controller_name))
        except ArithmeticError as error:  # DivergenceError: u not finite
            row.update(status='diverged', error=_error_line(error))
        except Exception as error:  # any failure of the point is its row, not the campaign's
            row.update(status='failed', error=_error_line(error))
    row['wall_time_s'] = time.perf_counter() - start
    return row


@contextmanager
def graph_slot(slots: int, poll_s: float = 0.2) -> Iterator[int]:
    """Hold one of this machine's ``slots`` graph slots (blocks until one is free)."""
    while True:
        for index in range(slots):
            handle = open(Path(tempfile.gettempdir()) / SLOT_FILE.format(index), 'w')
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                handle.close()
                continue
            try:
                yield index
            finally:
                handle.close()
            return
        time.sleep(poll_s)


def run_on_graph(point: Point, run_dir: PathLike, slots: int, composed: bool = False,
                 live: Mapping[str, Any] | None = None) -> tuple[int, str, ExperimentSpec]:
    """Run ``point`` as a node graph into ``run_dir`` (a slot held; ``composed``: its nodes
    in one container process; ``live``: the ExperimentSpec's live-view fields, ``live``,
    ``live_rate``, ``live_wait``); returns ``(exit code, last error line, spec)``."""
    run_dir = Path(run_dir)
    run_dir.parent.mkdir(parents=True, exist_ok=True)
    spec = point.experiment(run_dir, run_dir.parent / f'{run_dir.name}.params.yaml')
    # overwrite: a run a killed campaign left behind
    spec = dataclasses.replace(spec, overwrite=True, composed=composed, **(live or {}))
    with graph_slot(slots):
        done = subprocess.run([sys.executable, '-m', 'cndsc_tools.campaigns.point',
                               json.dumps(spec_fields(spec))],
                              capture_output=True, text=True)
    lines = [line for line in done.stderr.splitlines() if line.strip()]
    return done.returncode, (lines[-1] if lines else ''), spec


def graph_status(run_dir: PathLike) -> str:
    """'diverged', 'violated' or 'failed', for a graph run that exited non-zero: by the fault
    kind in its summary.json ('divergence' is diverged, 'violation' violated; any other kind,
    or no summary.json, failed)."""
    try:
        kind = json.loads((Path(run_dir) / 'summary.json').read_text())['fault']['kind']
    except (OSError, ValueError, KeyError, TypeError):
        kind = None
    return {'divergence': 'diverged', 'violation': 'violated'}.get(kind, 'failed')


def graph_task(point: Point, run_dir: PathLike, slots: int, composed: bool = False,
               live: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Run ``point`` on the node graph (``composed``, ``live`` as :func:`run_on_graph`);
    return its row (metrics read back from the bag)."""
    start = time.perf_counter()
    row = point_row(point, 'graph')
    code, line, _spec = run_on_graph(point, run_dir, slots, composed, live)
    if code == 0:
        try:
            summary = json.loads((Path(run_dir) / 'summary.json').read_text())
            metrics = compute_metrics(read_run(Path(run_dir) / 'bag'),
                                      step_of(summary.get('reference')))
            row.update(status='ok', **_metrics(metrics, summary.get('constraints')),
                       **_graph_switching(summary))
        except (BagError, OSError, ValueError) as error:
            row.update(status='failed', error=str(error))
    else:
        row.update(status=graph_status(run_dir),
                   error=f'exit {code}: {line}' if line else f'exit {code}')
        try:  # what a failed run with several controllers did before it stopped
            row.update(_graph_switching(json.loads((Path(run_dir) / 'summary.json')
                                                   .read_text())))
        except (OSError, ValueError, AttributeError, TypeError):
            pass
    row['wall_time_s'] = time.perf_counter() - start
    return row


def execute(client: 'Client', tasks: Iterable[Task], on_row: Callable[[dict[str, Any]], object],
            progress: bool = True, label: str = 'points') -> float:
    """Run ``tasks`` on ``client`` and hand each row to ``on_row`` as it completes.

    Parameters
    ----------
    client : dask.distributed.Client
    tasks : list of (callable, tuple, dict)
        ``(function, args, fallback)``: a task whose future fails (a lost worker) becomes
        ``fallback`` with status 'failed' and the error line.
    on_row : callable
        ``on_row(row)``, in the client, once per task.
    progress : bool
        Show a progress bar with the ETA (stderr).
    label : str
        The bar's description.

    Returns
    -------
    float
        Wall time [s] from the first submission to the last row.
    """
    from dask.distributed import as_completed
    start = time.perf_counter()
    futures = {}
    for function, args, fallback in tasks:
        futures[client.submit(function, *args, pure=False)] = fallback
    failed = 0
    with tqdm(total=len(futures), desc=label, unit='pt', file=sys.stderr,
              disable=not progress, dynamic_ncols=True) as bar:
        for future in as_completed(futures):
            try:
                row = future.result()
            except Exception as error:  # the task itself was lost, not just its point
                row = {**futures[future], 'status': 'failed', 'error': _error_line(error)}
            finally:
                future.release()
            failed += row.get('status') != 'ok'
            on_row(row)
            bar.set_postfix(failed=failed, refresh=False)
            bar.update()
    return time.perf_counter() - start


def run_campaign_points(client: 'Client', points: Iterable[Point], backend: str, out: PathLike,
                        slots: int, on_row: Callable[[dict[str, Any]], object],
                        progress: bool = True, composed: bool = False,
                        live: Mapping[str, Any] | None = None) -> float:
    """Run ``points`` with ``backend`` (graph points ``composed`` or not, with the live
    view's fields ``live``, see :func:`run_on_graph`); rows go to ``on_row``; returns the
    wall time [s]."""
    if backend == 'inprocess':
        tasks: list[Task] = [(inprocess_task, (p,), point_row(p, backend)) for p in points]
    else:
        tasks = [(graph_task, (p, str(Path(out).resolve() / 'runs' / p.point_id), slots,
                               composed, live),
                  point_row(p, backend)) for p in points]
    return execute(client, tasks, on_row, progress)
