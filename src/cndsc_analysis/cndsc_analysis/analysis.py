"""Metrics and the paper's figures from recorded runs (:class:`cndsc_analysis.bag.Run`).

Every plotting function takes one run or several, so an A/B script overlays DSC-PE and
DSC-CLASSIC on the same axes (labelled by controller kind). Figures are drawn with
matplotlib's Agg canvas on private ``Figure`` objects (no pyplot, no global state).
No rclpy import here.

The tracking error is taken from the plant's side, e1 = x1(t_k) − y_r(t_k) with /plant/state
and /reference matched by stamp; the controller's own ``e1`` diagnostic is compared with it
(``e1_diagnostic_max_deviation``).
"""

import json
import math
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from cndsc_analysis.bag import BagError, Run, read_run

__all__ = ['KIND_LABELS', 'FIGURES', 'run_label', 'match_stamps', 'tracking_error',
           'estimate_errors', 'compute_metrics', 'metrics_markdown', 'plot_tracking',
           'plot_weight_norms', 'plot_function_estimates', 'write_figures', 'analyze_run_dir',
           'load_summary']

#: Display names of the controller kinds (diagnostics frame_id).
KIND_LABELS = {'dsc_pe': 'DSC-PE', 'dsc_classic': 'DSC-CLASSIC'}
#: File names of the figures :func:`write_figures` draws.
FIGURES = ('tracking.png', 'weight_norms.png', 'function_estimates.png')

_COLORS = ('tab:blue', 'tab:red', 'tab:green', 'tab:purple', 'tab:orange', 'tab:brown')


def _runs(runs):
    if isinstance(runs, Run):
        return [runs]
    runs = list(runs)
    if not runs:
        raise ValueError('no runs given')
    return runs


def run_label(run):
    """Display label of a run: its controller kind ('DSC-PE', 'DSC-CLASSIC', ...)."""
    kind = run.controller
    return KIND_LABELS.get(kind, kind or 'unknown controller')


def _labels(runs, labels=None):
    if labels is not None:
        labels = list(labels)
        if len(labels) != len(runs):
            raise ValueError(f'{len(labels)} labels for {len(runs)} runs')
        return labels
    out, seen = [], {}
    for run in runs:
        label = run_label(run)
        seen[label] = seen.get(label, 0) + 1
        out.append(label if seen[label] == 1 else f'{label} ({seen[label]})')
    return out


# --------------------------------------------------------------------------- metrics


def match_stamps(a_ns, b_ns):
    """Indices ``(ia, ib)`` of the stamps common to two streams, in time order.

    Parameters
    ----------
    a_ns, b_ns : numpy.ndarray of int64
        Stamps in ns (duplicates: the first occurrence counts).

    Returns
    -------
    ia, ib : numpy.ndarray of int
        ``a_ns[ia] == b_ns[ib]``, increasing.
    """
    _common, ia, ib = np.intersect1d(a_ns, b_ns, assume_unique=False, return_indices=True)
    return ia, ib


def tracking_error(run):
    """Plant-side tracking error: ``(t, y, y_r, e1)`` at the stamps state and reference share.

    Raises
    ------
    BagError
        If /plant/state and /reference share no stamp.
    """
    state, reference = run.state, run.reference
    ia, ib = match_stamps(state.stamp_ns, reference.stamp_ns)
    if len(ia) == 0:
        raise BagError(f'{state.source}: /plant/state and /reference share no stamp')
    y = state['x1'][ia]
    yr = reference['yr'][ib]
    return state.t[ia], y, yr, y - yr


def _e1_stamps(run):
    return run.state.stamp_ns[match_stamps(run.state.stamp_ns, run.reference.stamp_ns)[0]]


def estimate_errors(run):
    """Per i: ``(t, f_i, f̂_i)`` with /plant/truth and diagnostics matched by stamp.

    Returns
    -------
    dict
        ``i → (t, f, f_hat)`` for every i that has both ``f{i}`` and ``f_hat{i}``.
    """
    truth, diag = run.truth, run.diagnostics
    ia, ib = match_stamps(truth.stamp_ns, diag.stamp_ns)
    out = {}
    for i in range(1, len(truth.columns('f')) + 1):
        if f'f_hat{i}' in diag and len(ia):
            out[i] = (truth.t[ia], truth[f'f{i}'][ia], diag[f'f_hat{i}'][ib])
    return out


def _rms(x):
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else None


def _trapezoid(y, t):
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def compute_metrics(run):
    """The run's metrics as a flat JSON-ready dict.

    Keys: ``controller``, ``order``, ``samples``, ``t_start_s``, ``t_end_s``, ``rms_e1``,
    ``rms_e1_second_half`` (t ≥ t_start + (t_end − t_start)/2), ``max_abs_e1_after_1s``
    (None if the run is shorter), ``iae_e1`` (∫|e1| dt, trapezoid), ``rms_f_err{i}`` (RMS of
    f̂_i − f_i), ``final_w_norm{i}``, ``max_abs_u``, ``e1_diagnostic_max_deviation``,
    ``message_counts``.
    """
    t, _y, _yr, e1 = tracking_error(run)
    t0, t1 = float(t[0]), float(t[-1])
    half = t >= t0 + 0.5 * (t1 - t0)
    after = t >= 1.0
    m = {
        'controller': run.controller,
        'order': run.order,
        'samples': len(t),
        't_start_s': t0,
        't_end_s': t1,
        'rms_e1': _rms(e1),
        'rms_e1_second_half': _rms(e1[half]),
        'max_abs_e1_after_1s': float(np.max(np.abs(e1[after]))) if after.any() else None,
        'iae_e1': _trapezoid(np.abs(e1), t),
    }
    for i, (_t, f, f_hat) in estimate_errors(run).items():
        m[f'rms_f_err{i}'] = _rms(f_hat - f)
    diag = run.diagnostics
    for name in diag.columns('w_norm'):
        m[f'final_{name}'] = float(diag[name][-1])
    u = run.control['u']
    m['max_abs_u'] = float(np.max(np.abs(u)))
    if 'e1' in diag:
        ia, ib = match_stamps(_e1_stamps(run), diag.stamp_ns)
        m['e1_diagnostic_max_deviation'] = (float(np.max(np.abs(e1[ia] - diag['e1'][ib])))
                                            if len(ia) else None)
    m['message_counts'] = run.counts
    return m


_ROWS = [('rms_e1', 'RMS e1'), ('rms_e1_second_half', 'RMS e1, second half'),
         ('max_abs_e1_after_1s', 'max |e1|, t ≥ 1 s'), ('iae_e1', 'IAE ∫|e1| dt'),
         ('rms_f_err', 'RMS(f̂{i} − f{i})'), ('final_w_norm', 'final ‖ŵ{i}‖'),
         ('max_abs_u', 'max |u|'), ('e1_diagnostic_max_deviation', 'max |e1 diag − e1 plant|'),
         ('samples', 'samples'), ('t_end_s', 'end time [s]')]


def _fmt(value):
    if value is None:
        return '–'
    if isinstance(value, float):
        if value == 0 or math.isfinite(value) and 1e-3 <= abs(value) < 1e4:
            return f'{value:.6g}'
        return f'{value:.4e}'
    return str(value)


def metrics_markdown(metrics, labels=None):
    """A Markdown table of one metrics dict or several (one column per run).

    Parameters
    ----------
    metrics : dict or list of dict
        From :func:`compute_metrics`.
    labels : list of str, optional
        Column headings (default: the controller kinds).
    """
    metrics = [metrics] if isinstance(metrics, dict) else list(metrics)
    if labels is None:
        labels = [KIND_LABELS.get(m.get('controller'), m.get('controller') or '?')
                  for m in metrics]
    lines = ['| metric | ' + ' | '.join(labels) + ' |',
             '|---|' + '---:|' * len(metrics)]
    order = max((m.get('order', 0) for m in metrics), default=0)
    for key, title in _ROWS:
        keys = ([(f'{key}{i}', title.format(i=i)) for i in range(1, order + 1)]
                if '{i}' in title else [(key, title)])
        for k, text in keys:
            if any(k in m for m in metrics):
                text = text.replace('|', '\\|')
                lines.append(f'| {text} | ' + ' | '.join(_fmt(m.get(k)) for m in metrics) + ' |')
    return '\n'.join(lines) + '\n'


# --------------------------------------------------------------------------- figures


def _figure(rows, height=2.6):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 1.2 + height * rows), dpi=100, layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel('time t [s]')
    return fig, axes


def _save(fig, path):
    path = Path(path)
    fig.savefig(path, format='png')
    return path


def plot_tracking(runs, path, labels=None):
    """Tracking figure: y vs y_r (top) and the tracking error e1 (bottom).

    The error panel's y range is fitted to t ≥ 1 s when the start-up transient is much larger
    than the steady error (the clipping is said in the panel's title).

    Parameters
    ----------
    runs : Run or list of Run
    path : path-like
        PNG file to write.
    labels : list of str, optional
        One per run (default: controller kinds).

    Returns
    -------
    pathlib.Path
    """
    runs = _runs(runs)
    labels = _labels(runs, labels)
    fig, (ax_y, ax_e) = _figure(2, 3.0)
    steady, peak = 0.0, 0.0
    for k, (run, label) in enumerate(zip(runs, labels, strict=True)):
        t, y, yr, e1 = tracking_error(run)
        color = _COLORS[k % len(_COLORS)]
        if k == 0:
            ax_y.plot(t, yr, color='black', lw=2.2, alpha=0.45, label='reference $y_r$')
        ax_y.plot(t, y, color=color, lw=1.0, ls='--' if k else '-', label=f'output $y$ ({label})')
        ax_e.plot(t, e1, color=color, lw=1.0, label=f'$e_1 = y - y_r$ ({label})')
        peak = max(peak, float(np.max(np.abs(e1))))
        after = t >= min(1.0, 0.5 * float(t[-1]))
        if after.any():
            steady = max(steady, float(np.max(np.abs(e1[after]))))
    ax_y.set_ylabel('y, $y_r$')
    ax_y.set_title('Tracking: output y and reference $y_r$')
    ax_y.legend(loc='upper right', fontsize='small')
    ax_e.set_ylabel('tracking error $e_1$')
    title = 'Tracking error $e_1$'
    if 0 < steady < 0.3 * peak:
        ax_e.set_ylim(-1.25 * steady, 1.25 * steady)
        title += f' (y axis zoomed to the steady part; peak |$e_1$| = {peak:.3g})'
    ax_e.set_title(title)
    ax_e.axhline(0.0, color='black', lw=0.6)
    ax_e.legend(loc='upper right', fontsize='small')
    return _save(fig, path)


def plot_weight_norms(runs, path, labels=None):
    """NN weight norms ‖ŵ_i‖ over time, one subplot per network i (runs overlaid)."""
    runs = _runs(runs)
    labels = _labels(runs, labels)
    order = max(len(run.diagnostics.columns('w_norm')) for run in runs)
    if order == 0:
        raise BagError(f'{runs[0].diagnostics.source}: /controller/diagnostics has no w_norm1')
    fig, axes = _figure(order, 2.2)
    for i, ax in enumerate(axes, start=1):
        for k, (run, label) in enumerate(zip(runs, labels, strict=True)):
            diag = run.diagnostics
            if f'w_norm{i}' in diag:
                ax.plot(diag.t, diag[f'w_norm{i}'], color=_COLORS[k % len(_COLORS)], lw=1.2,
                        label=label)
        ax.set_ylabel(f'$\\|\\hat w_{i}\\|$')
        ax.set_title(f'Weight norm of network {i}')
        ax.legend(loc='lower right', fontsize='small')
    fig.suptitle('NN weight norms')
    return _save(fig, path)


def plot_function_estimates(runs, path, labels=None):
    """f_i (plant truth) vs f̂_i (network estimate) over time, one subplot per i."""
    runs = _runs(runs)
    labels = _labels(runs, labels)
    estimates = [estimate_errors(run) for run in runs]
    order = max((max(e) if e else 0) for e in estimates)
    if order == 0:
        raise BagError(f'{runs[0].truth.source}: no f_i / f_hat_i pairs to plot')
    fig, axes = _figure(order, 2.4)
    for i, ax in enumerate(axes, start=1):
        for k, (est, label) in enumerate(zip(estimates, labels, strict=True)):
            if i not in est:
                continue
            t, f, f_hat = est[i]
            color = _COLORS[k % len(_COLORS)]
            ax.plot(t, f, color=color, lw=2.2, alpha=0.35, label=f'$f_{i}$ ({label})')
            ax.plot(t, f_hat, color=color, lw=1.0, ls='--', label=f'$\\hat f_{i}$ ({label})')
        ax.set_ylabel(f'$f_{i}$, $\\hat f_{i}$')
        ax.set_title(f'Unknown function $f_{i}$ and its estimate $\\hat f_{i}$')
        ax.legend(loc='upper right', fontsize='small', ncol=2)
    fig.suptitle('Function approximation')
    return _save(fig, path)


def write_figures(runs, out_dir, labels=None, prefix=''):
    """Draw all three figures into ``out_dir``; returns the list of paths."""
    out_dir = Path(out_dir)
    return [plot(runs, out_dir / f'{prefix}{name}', labels)
            for plot, name in zip((plot_tracking, plot_weight_norms, plot_function_estimates),
                                  FIGURES, strict=True)]


# --------------------------------------------------------------------------- run dirs


def load_summary(run_dir):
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


def _install(tmp, out_dir):
    """Move the finished files of ``tmp`` into ``out_dir`` (created if needed)."""
    out_dir = Path(out_dir)
    if not out_dir.exists():
        os.replace(tmp, out_dir)
        return
    for item in Path(tmp).iterdir():
        os.replace(item, out_dir / item.name)
    shutil.rmtree(tmp, ignore_errors=True)


def analyze_run_dir(run_dir, out_dir):
    """Metrics (``metrics.json``, ``metrics.md``) and figures of one run directory.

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
        The metrics (with ``summary`` if the run has one).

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
    metrics = compute_metrics(run)
    metrics['bag'] = str(run.path)
    if summary is not None:
        metrics['summary'] = summary
    parent = out_dir.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f'.{out_dir.name}.tmp-', dir=parent))
    umask = os.umask(0)
    os.umask(umask)
    tmp.chmod(0o777 & ~umask)
    try:
        write_figures(run, tmp)
        (tmp / 'metrics.json').write_text(json.dumps(metrics, indent=2) + '\n')
        (tmp / 'metrics.md').write_text(
            f'# Metrics: {run_label(run)} ({run.path})\n\n' + metrics_markdown(metrics))
        _install(tmp, out_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return metrics
