"""``--verify-on-graph K``: K points of an in-process campaign re-run on the node graph.

The K points are chosen reproducibly: the points ordered by a hash of their id, the first K
taken (the same points for the same spec, spread over the grid). Each is run as a full node
graph (:func:`cndsc_tools.campaigns.execution.run_on_graph`) into ``DIR/verify/<point_id>/`` and
compared, in lockstep bit for bit, with the in-process loop of the same point: the recorded
/control against u, /plant/state against x, every diagnostic, and the graph's metrics
against the point's in-process row of ``results.csv``. Records go to
``DIR/verification.csv``. No rclpy import.
"""

import csv
import hashlib
import json
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from cndsc_analysis.bag import PathLike, read_run
from cndsc_analysis.metrics import compute_metrics
from cndsc_core.timebase import period_ns
from cndsc_tools.campaigns.execution import run_on_graph
from cndsc_tools.campaigns.results import cell, metric_columns, parse_cell
from cndsc_tools.campaigns.spec import Point
from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.inprocess import run_inprocess

__all__ = ['VERIFICATION', 'CHECKS', 'choose_points', 'verify_task', 'write_verification',
           'read_verification']

VERIFICATION = 'verification.csv'
#: What each verified point compares, graph against in-process.
CHECKS = ('u_equal', 'x_equal', 'diagnostics_equal', 'metrics_equal')
#: Columns read back as text.
TEXT = ('point_id', 'point', 'graph_status', 'verdict', 'error')
COLUMNS = ('point_id', 'point', 'graph_status', *CHECKS, 'max_abs_du', 'verdict', 'error',
           'wall_time_s')


def choose_points(points: Iterable[Point], count: int) -> list[Point]:
    """``count`` of ``points``, the same ones on every call: ordered by a hash of the id."""
    ordered = sorted(points, key=lambda p: hashlib.sha256(f'verify {p.point_id}'.encode())
                     .hexdigest())
    return ordered[:count]


def _equal(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a, b))


def _compare(run_dir: PathLike, spec: ExperimentSpec, row: Mapping[str, Any]) -> dict[str, Any]:
    """The checks of one verified point whose graph run completed."""
    recorded = read_run(Path(run_dir) / 'bag')
    loop = run_inprocess(spec).loop
    answered = recorded.control.stamp_ns // period_ns(spec.rate)
    u = recorded.control['u']
    in_process_u = loop.u[answered]
    n = loop.x.shape[1]
    x = np.column_stack([recorded.state[f'x{i}'] for i in range(1, n + 1)])
    diagnostics = all(name in recorded.diagnostics and _equal(
        recorded.diagnostics[name], loop.diagnostics[name][answered]) for name in loop.diagnostics)
    graph = compute_metrics(recorded)
    keys = metric_columns(graph['order'])
    checks: dict[str, bool | float | str | None] = {
        'u_equal': _equal(u, in_process_u) and len(answered) == np.count_nonzero(
            ~np.isnan(loop.u)),
        'x_equal': _equal(x, loop.x), 'diagnostics_equal': diagnostics,
        'metrics_equal': all(graph.get(key) == row.get(key) for key in keys),
        'max_abs_du': float(np.max(np.abs(u - in_process_u))) if u.shape == in_process_u.shape
        else None,
    }
    checks['verdict'] = 'equal' if all(checks[name] for name in CHECKS) else 'differs'
    return checks


def verify_task(point: Point, run_dir: PathLike, slots: int, row: Mapping[str, Any],
                composed: bool = False) -> dict[str, Any]:
    """Re-run ``point`` on the graph (``composed``: in one container) and compare it with
    its in-process ``row``."""
    start = time.perf_counter()
    record: dict[str, Any] = {'point_id': point.point_id,
                              'point': json.dumps(point.axes, default=str)}
    code, line, spec = run_on_graph(point, run_dir, slots, composed)
    record['graph_status'] = 'ok' if code == 0 else f'exit {code}'
    if code == 0 and row.get('status') == 'ok':
        try:
            record.update(_compare(run_dir, spec, row))
        except Exception as error:  # a comparison that breaks is a finding, not a crash
            record.update(verdict='differs', error=f'{type(error).__name__}: {error}')
    elif code != 0 and row.get('status') != 'ok':
        record.update(verdict='both failed', error=line)
    else:
        record.update(verdict='differs', error=line or f'in-process status {row.get("status")}')
    record['wall_time_s'] = time.perf_counter() - start
    return record


def write_verification(out: PathLike, records: Iterable[Mapping[str, Any]]) -> Path:
    """Write ``DIR/verification.csv``; returns its path."""
    path = Path(out) / VERIFICATION
    with open(path, 'w', newline='') as handle:
        writer = csv.writer(handle, lineterminator='\n')
        writer.writerow(COLUMNS)
        for record in records:
            writer.writerow([cell(record.get(key)).replace('\n', ' ') for key in COLUMNS])
    return path


def read_verification(out: PathLike) -> list[dict[str, Any]]:
    """The records of ``DIR/verification.csv`` (empty if there is none)."""
    path = Path(out) / VERIFICATION
    if not path.exists():
        return []
    with open(path, newline='') as handle:
        return [{key: _parsed(key, value) for key, value in row.items()}
                for row in csv.DictReader(handle)]


def _parsed(key: str, text: str) -> Any:
    if key in CHECKS:
        return {'True': True, 'False': False}.get(text)
    return text if key in TEXT else parse_cell(text)
