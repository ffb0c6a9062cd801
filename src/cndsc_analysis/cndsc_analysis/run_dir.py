"""One run directory in, its metrics and figures out (what ``scripts/analyze.py`` does).

A run directory holds ``bag/`` and maybe ``summary.json``. Any controller: what its
diagnostics do not allow (metrics, figures) is left out with a note in ``metrics.json``
(``notes``), ``metrics.md`` and the caller's output, never an error. No rclpy import here.
"""

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from cndsc_analysis.bag import BagError, PathLike, read_run
from cndsc_analysis.figures import write_figures
from cndsc_analysis.metrics import compute_metrics, controller_label, metrics_markdown, step_of
from cndsc_analysis.reports import controllers_markdown, run_context_markdown, step_markdown

__all__ = ['load_summary', 'analyze_run_dir']


def load_summary(run_dir: PathLike) -> dict[str, Any] | None:
    """``run_dir/summary.json`` as a dict, None if absent; BagError if unreadable."""
    path = Path(run_dir) / 'summary.json'
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise BagError(f'{path}: not valid JSON ({exc})') from None
    if not isinstance(data, dict):
        raise BagError(f'{path}: not a JSON object')
    return data


def _install(tmp: Path, out_dir: PathLike) -> None:
    """Move the finished files of ``tmp`` into ``out_dir`` (created if needed)."""
    out_dir = Path(out_dir)
    if not out_dir.exists():
        os.replace(tmp, out_dir)
        return
    for item in Path(tmp).iterdir():
        os.replace(item, out_dir / item.name)
    shutil.rmtree(tmp, ignore_errors=True)


def _section(text: str) -> str:
    """``text`` as a section after the tables ('' stays '')."""
    return '\n' + text if text else ''


def analyze_run_dir(run_dir: PathLike, out_dir: PathLike) -> dict[str, Any]:
    """Metrics (``metrics.json``, ``metrics.md``) and figures of one run directory. A run
    with several controllers gets the figures' marks of who commanded
    (:mod:`cndsc_analysis.figures`) and, from its summary.json, a Controllers section in
    ``metrics.md`` (:func:`~cndsc_analysis.reports.controllers_markdown`).

    Everything is computed and drawn in a temporary directory next to ``out_dir`` and moved
    into place only when all of it succeeded, so bad input writes nothing.

    Parameters
    ----------
    run_dir : path-like
        Holds ``bag/`` and maybe ``summary.json`` (a bare bag directory also works).
    out_dir : path-like
        Output directory (created).

    Returns
    -------
    dict
        The metrics (with ``summary`` if the run has one; ``controller`` is the diagnostics
        frame_id, else the summary's ``controller``), ``figures`` (the file names drawn) and
        ``notes``: the metric notes of :func:`~cndsc_analysis.metrics.compute_metrics`, then
        one per figure skipped.

    Raises
    ------
    BagError
        Bad input (the message names the file).
    """
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    if not run_dir.is_dir():
        raise BagError(f'{run_dir}: no such run directory')
    summary = load_summary(run_dir)
    run = read_run(run_dir)
    step = step_of((summary or {}).get('reference'))
    metrics = compute_metrics(run, step)
    metrics['bag'] = str(run.path)
    if summary is not None:
        metrics['summary'] = summary
        metrics['controller'] = metrics['controller'] or summary.get('controller') or ''
    label = controller_label(metrics, unknown='unknown controller')
    parent = out_dir.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f'.{out_dir.name}.tmp-', dir=parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)
    try:
        drawn = write_figures(run, tmp, [label], notes=metrics['notes'])
        metrics['figures'] = [path.name for path in drawn]
        (tmp / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
        (tmp / 'metrics.md').write_text(
            f'# Metrics: {label} ({run.path})\n\n' + run_context_markdown(summary)
            + metrics_markdown(metrics, [label]) + step_markdown(metrics, step)
            + _section(controllers_markdown((summary or {}).get('controllers'))))
        _install(tmp, out_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return metrics
