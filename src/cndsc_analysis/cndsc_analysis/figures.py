"""The paper's figures from recorded runs (:class:`cndsc_analysis.bag.Run`).

Every plotting function takes one run or several, so an A/B script overlays DSC-PE and
DSC-CLASSIC on the same axes (labelled by controller kind). Figures are drawn with
matplotlib's Agg canvas on private ``Figure`` objects (no pyplot, no global state); the
curves come from :mod:`cndsc_analysis.metrics`. No rclpy import here.

Any controller: the tracking figure is always drawn; the weight-norm and function-estimate
figures have a panel per ``w_norm{i}`` / ``f_hat{i}`` some run publishes, and
:func:`write_figures` skips a figure no run has data for, with a note.

A run with several controllers (:mod:`cndsc_analysis.members`): its tracking figure shades
each step by the controller that commanded it (a blend hatched), draws each switch as a
vertical line labelled by the incoming controller, and adds a panel per controller that did
not command every step, its own u beside the applied u; the weight-norm and
function-estimate figures overlay every controller's own diagnostics.
"""

import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from cndsc_analysis import members
from cndsc_analysis.bag import BagError, PathLike, Run, Stream
from cndsc_analysis.metrics import estimate_errors, kind_label, match_stamps, rms, tracking_error
from cndsc_core import topics

__all__ = ['FIGURES', 'run_label', 'weight_norm_indices', 'estimate_indices', 'plot_tracking',
           'plot_weight_norms', 'plot_function_estimates', 'plot_states_and_input',
           'write_figures', 'controller_views', 'plot_reevaluation']

#: File names of the figures :func:`write_figures` draws.
FIGURES = ('tracking.png', 'weight_norms.png', 'function_estimates.png',
           'states_and_input.png')

#: One run, or several to overlay.
Runs = Run | Iterable[Run]

_COLORS = ('tab:blue', 'tab:red', 'tab:green', 'tab:purple', 'tab:orange', 'tab:brown')
#: Shades of the commanding controller in a run with several, in order of first command.
_COMMAND_COLORS = ('tab:cyan', 'tab:olive', 'tab:pink', 'tab:gray', 'gold', 'lightgreen')


def _runs(runs: Runs) -> list[Run]:
    if isinstance(runs, Run):
        return [runs]
    runs = list(runs)
    if not runs:
        raise ValueError('no runs given')
    return runs


def run_label(run: Run, unknown: str = 'unknown controller') -> str:
    """Display label of a run: 'DSC-PE' / 'DSC-CLASSIC' for a built-in kind, else the
    controller's own name (diagnostics frame_id); ``unknown`` if it has none."""
    return kind_label(run.controller, unknown)


def weight_norm_indices(runs: Runs) -> list[int]:
    """The i (sorted) for which some run publishes the ``w_norm{i}`` diagnostic."""
    return sorted({i for run in _runs(runs) for i in run.diagnostics.indices('w_norm')})


def estimate_indices(runs: Runs) -> list[int]:
    """The i (sorted) for which some run has ``f_hat{i}`` and the plant's ``f{i}``."""
    return sorted({i for run in _runs(runs) for i in estimate_errors(run)})


def _labels(runs: list[Run], labels: Iterable[str] | None = None) -> list[str]:
    if labels is not None:
        labels = list(labels)
        if len(labels) != len(runs):
            raise ValueError(f'{len(labels)} labels for {len(runs)} runs')
        return labels
    out: list[str] = []
    seen: dict[str, int] = {}
    for run in runs:
        label = run_label(run)
        seen[label] = seen.get(label, 0) + 1
        out.append(label if seen[label] == 1 else f'{label} ({seen[label]})')
    return out


def _figure(rows: int, height: float = 2.6) -> tuple[Any, np.ndarray]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 1.2 + height * rows), dpi=100, layout='constrained')
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax in axes:
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel('time t [s]')
    return fig, axes


def _save(fig: Any, path: PathLike) -> Path:
    path = Path(path)
    fig.savefig(path, format='png')
    return path


def plot_tracking(runs: Runs, path: PathLike, labels: Iterable[str] | None = None) -> Path:
    """Tracking figure: y vs y_r (top) and the tracking error e1 (bottom).

    The error panel's y range is fitted to t ≥ 1 s when the start-up transient is much larger
    than the steady error (the clipping is said in the panel's title).

    One run with several controllers (:func:`cndsc_analysis.members.has_members`): the
    panels are shaded by the commanding controller of each step (from /plant/state's
    frame_id; a blend hatched), each switch is a dotted vertical line labelled '→ NAME', and
    one more panel per controller that did not command every step shows its own u
    (/shadow/NAME/control) beside the applied u.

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
    team = runs[0] if len(runs) == 1 and members.has_members(runs[0]) else None
    own = _own_controls(team) if team is not None else []
    fig, axes = _figure(2 + len(own), 3.0)
    ax_y, ax_e = axes[:2]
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
    if team is not None:
        _mark_commands(team, axes)
        for ax, (name, control) in zip(axes[2:], own, strict=True):
            _plot_own_control(ax, team, name, control)
    ax_y.set_ylabel('y, $y_r$')
    ax_y.set_title('Tracking: output y and reference $y_r$'
                   + (' (shaded: the commanding controller)' if team is not None else ''))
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


def _member_order(run: Run) -> list[str]:
    """The controllers of a run with several: in order of their first command, then those
    that never commanded (in bag order). Their colours follow it in every figure."""
    names = [n for segment in members.segments(run) for n in segment.names]
    return list(dict.fromkeys(names + members.member_names(run)))


def _command_colors(run: Run) -> dict[str, str]:
    """A shade per controller of the run (:func:`_member_order`)."""
    return {name: _COMMAND_COLORS[k % len(_COMMAND_COLORS)]
            for k, name in enumerate(_member_order(run))}


def _mark_commands(run: Run, axes: np.ndarray) -> None:
    """Shade every panel by the commanding controller of each step (a blend hatched, in the
    incoming one's shade), and draw each switch as a vertical line labelled on top."""
    colors = _command_colors(run)
    labelled: set[tuple[str, ...]] = set()
    for segment in members.segments(run):
        if not segment.names:
            continue
        color = colors[segment.names[-1]]
        label = (f'blend {kind_label(segment.names[0])} → {kind_label(segment.names[1])}'
                 if segment.blend else f'commands: {kind_label(segment.names[0])}')
        for k, ax in enumerate(axes):
            ax.axvspan(segment.start_s, segment.end_s, color=color, alpha=0.15, lw=0,
                       hatch='//' if segment.blend else None,
                       label=label if k == 0 and segment.names not in labelled else None)
        labelled.add(segment.names)
    top = axes[0]
    for t, name in members.switch_points(run):
        for ax in axes:
            ax.axvline(t, color='black', lw=0.9, ls=':')
        top.annotate(f'→ {kind_label(name)}', (t, 1.0), xycoords=('data', 'axes fraction'),
                     xytext=(3, -3), textcoords='offset points', va='top', fontsize='small')


def _own_controls(run: Run) -> list[tuple[str, Stream]]:
    """(name, its /shadow/NAME/control) of each controller that did not command every step
    (a shadow, a standby, one switched from or to)."""
    t, marks = members.tokens(run)
    always = {str(marks[0])} if len(marks) and all(m == marks[0] for m in marks) else set()
    control = {name: run.streams[topics.member_topics(name)[0].name]
               for name in members.member_names(run)}
    return [(name, stream) for name, stream in control.items() if name not in always]


def _plot_own_control(ax: Any, run: Run, name: str, own: Stream) -> None:
    """One controller's own u beside the applied u (symlog), RMS |u_own − u| in the title."""
    applied = run.control
    ax.plot(applied.t, applied['u'], color='black', lw=2.0, alpha=0.4, label='applied u')
    color = _COLORS[_member_order(run).index(name) % len(_COLORS)]
    ax.plot(own.t, own['u'], color=color, lw=0.9, label=f'u of {kind_label(name)}')
    ia, ib = match_stamps(applied.stamp_ns, own.stamp_ns)
    difference = rms(own['u'][ib] - applied['u'][ia]) if len(ia) else None
    # linear within the applied u's typical decade, so that it stays readable beside a
    # shadow's larger u
    magnitude = np.abs(applied['u'])
    typical = max(float(np.percentile(magnitude, 90)), 1e-6) if len(magnitude) else 1.0
    ax.set_yscale('symlog', linthresh=10.0 ** math.ceil(math.log10(typical)))
    ax.set_ylabel('u (symlog)')
    ax.set_title(f'{kind_label(name)}: its own u beside the applied u'
                 + ('' if difference is None else f' (RMS |Δu| = {difference:.3g})'))
    ax.legend(loc='upper right', fontsize='small')


def plot_weight_norms(runs: Runs, path: PathLike,
                      labels: Iterable[str] | None = None) -> Path:
    """NN weight norms ‖ŵ_i‖ over time, one subplot per i some run publishes (runs overlaid).

    Raises
    ------
    BagError
        If no run publishes a ``w_norm{i}`` diagnostic (:func:`write_figures` skips the
        figure instead).
    """
    runs = _runs(runs)
    labels = _labels(runs, labels)
    indices = weight_norm_indices(runs)
    if not indices:
        raise BagError(f'{runs[0].diagnostics.source}: no run has a w_norm diagnostic')
    fig, axes = _figure(len(indices), 2.2)
    for i, ax in zip(indices, axes, strict=True):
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


def plot_function_estimates(runs: Runs, path: PathLike,
                            labels: Iterable[str] | None = None) -> Path:
    """f_i (plant truth) vs f̂_i (estimate) over time, one subplot per i some run publishes.

    Raises
    ------
    BagError
        If no run has an ``f_hat{i}`` diagnostic matching /plant/truth (:func:`write_figures`
        skips the figure instead).
    """
    runs = _runs(runs)
    labels = _labels(runs, labels)
    estimates = [estimate_errors(run) for run in runs]
    indices = sorted({i for est in estimates for i in est})
    if not indices:
        raise BagError(f'{runs[0].truth.source}: no f_i / f_hat_i pairs to plot')
    fig, axes = _figure(len(indices), 2.4)
    for i, ax in zip(indices, axes, strict=True):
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


def _commands(run: Run, i: int) -> tuple[np.ndarray, np.ndarray] | None:
    """(t, x_i^c) of a run whose controller reports e_i = x_i − x_i^c (the DSC surfaces
    (18), (28), i >= 2), on the stamps both streams have; None otherwise."""
    name = f'e{i}'
    if i < 2 or name not in run.diagnostics:
        return None
    state, diagnostics = run.state, run.diagnostics
    common, at_state, at_diag = np.intersect1d(state.stamp_ns, diagnostics.stamp_ns,
                                               return_indices=True)
    x = state.position[at_state, i - 1]
    return common * 1e-9, x - diagnostics[name][at_diag]


def plot_states_and_input(runs: Runs, path: PathLike,
                          labels: Iterable[str] | None = None) -> Path:
    """x_1 with y_r, each x_i (i >= 2) with its command x_i^c where the controller reports
    one (x_i − e_i), and u(t); one colour per run.

    The u panel has a symmetric-log axis: the start-up transient of u is several orders of
    magnitude above its steady level.
    """
    runs = _runs(runs)
    labels = _labels(runs, labels)
    order = max(run.order for run in runs)
    fig, axes = _figure(order + 1, 2.2)
    first = runs[0].reference
    axes[0].plot(first.t, first.value('yr'), color='black', lw=2.2, alpha=0.4,
                 label='$y_r$')
    for run, label, color in zip(runs, labels, _COLORS, strict=False):
        state = run.state
        for i in range(1, run.order + 1):
            ax = axes[i - 1]
            ax.plot(state.t, state.position[:, i - 1], color=color, lw=1.0,
                    label=f'$x_{i}$ ({label})')
            command = _commands(run, i)
            if command is not None:
                ax.plot(*command, color=color, lw=1.0, ls='--',
                        label=f'$x_{i}^c$ ({label})')
        axes[-1].plot(run.control.t, run.control['u'], color=color, lw=0.8, label=label)
    for i, ax in enumerate(axes[:-1], start=1):
        ax.set_ylabel(f'$x_{i}$')
    ax = axes[-1]
    magnitude = np.concatenate([np.abs(run.control['u']) for run in runs])
    # Linear within the decade that holds 90 % of |u|: a power of ten, so that no decade tick
    # falls inside the (short) linear band, where its label would overlap 0's.
    typical = max(float(np.percentile(magnitude, 90)), 1e-6)
    ax.set_yscale('symlog', linthresh=10.0 ** math.ceil(math.log10(typical)))
    ax.set_ylabel('u (symlog)')
    axes[0].set_title('States, commands $x_i^c$ (dashed) and control')
    for ax in axes:
        ax.legend(loc='upper right', fontsize='small')
    return _save(fig, path)


def write_figures(runs: Runs, out_dir: PathLike, labels: Iterable[str] | None = None,
                  prefix: str = '', notes: list[str] | None = None) -> list[Path]:
    """Draw the figures of :data:`FIGURES` the runs have data for into ``out_dir``.

    The tracking and the states-and-input figures are always drawn; the weight-norm figure
    only if some run publishes ``w_norm{i}``, the function-estimate figure only if some run
    has ``f_hat{i}``.

    Parameters
    ----------
    runs : Run or list of Run
    out_dir : path-like
        Existing directory.
    labels : list of str, optional
        One per run (default: controller names).
    prefix : str
        Prepended to each file name.
    notes : list, optional
        A line saying why is appended for each figure skipped.

    Returns
    -------
    list of pathlib.Path
        The figures written, in :data:`FIGURES` order.
    """
    runs, out_dir = _runs(runs), Path(out_dir)
    labels = _labels(runs, labels)
    estimators, estimator_labels = controller_views(runs, labels)
    skipped = {
        FIGURES[1]: None if weight_norm_indices(estimators) else 'w_norm',
        FIGURES[2]: None if estimate_indices(estimators) else 'f_hat',
    }
    written: list[Path] = []
    plots = (plot_tracking, plot_weight_norms, plot_function_estimates, plot_states_and_input)
    for plot, name in zip(plots, FIGURES, strict=True):
        if skipped.get(name):
            if notes is not None:
                who = 'no run publishes a' if len(runs) > 1 else 'the run publishes no'
                notes.append(f'{prefix}{name}: not drawn ({who} {skipped[name]} diagnostic)')
            continue
        own = name in (FIGURES[1], FIGURES[2])
        written.append(plot(estimators if own else runs, out_dir / f'{prefix}{name}',
                            estimator_labels if own else labels))
    return written


def controller_views(runs: Runs, labels: Iterable[str] | None = None
                     ) -> tuple[list[Run], list[str]]:
    """The runs whose diagnostics the estimator figures overlay, with their labels: a run
    with several controllers (and no /controller/diagnostics) stands for one view per
    controller (:func:`cndsc_analysis.members.member_run`; in order of first command, then
    the others), labelled by its name (after the run's label when there are several runs);
    any other run for itself."""
    runs = _runs(runs)
    labels = _labels(runs, labels)
    views: list[Run] = []
    view_labels: list[str] = []
    for run, label in zip(runs, labels, strict=True):
        names = [name for name in _member_order(run) if name in members.member_names(run)]
        if len(run.diagnostics) or not names:
            views.append(run)
            view_labels.append(label)
            continue
        for name in names:
            views.append(members.member_run(run, name))
            view_labels.append(kind_label(name) if len(runs) == 1
                               else f'{label}: {kind_label(name)}')
    return views, view_labels


def plot_reevaluation(original: Run, reevaluated: Run, path: PathLike,
                      truth: Stream | None = None) -> Path:
    """u (top) and f̂_i (one panel per i, with f_i if ``truth``), original vs re-evaluated.

    Parameters
    ----------
    original, reevaluated : Run
        The recorded run and the re-evaluation's bag (either may lack diagnostics: one
        panel per f̂_i either publishes).
    path : path-like
        PNG file to write.
    truth : cndsc_analysis.bag.Stream, optional
        /plant/truth of the original run.

    Returns
    -------
    pathlib.Path
    """
    orig = kind_label(original.controller)
    new = kind_label(reevaluated.controller)
    indices = sorted({i for run in (original, reevaluated)
                      for i in run.diagnostics.indices('f_hat')})
    fig, axes = _figure(len(indices) + 1, 2.4)
    ax = axes[0]
    ax.plot(original.control.t, original.control['u'], color='tab:blue', lw=1.0,
            label=f'u original ({orig})')
    ax.plot(reevaluated.control.t, reevaluated.control['u'], color='tab:red', lw=1.0, ls='--',
            label=f'u re-evaluated ({new})')
    ax.set_ylabel('u')
    ax.set_title('Control on the recorded trajectory')
    for i, ax in zip(indices, axes[1:], strict=True):
        name = f'f_hat{i}'
        if truth is not None and f'f{i}' in truth:
            ax.plot(truth.t, truth[f'f{i}'], color='black', lw=2.2, alpha=0.4,
                    label=f'$f_{i}$ (plant truth)')
        if name in original.diagnostics:
            ax.plot(original.diagnostics.t, original.diagnostics[name], color='tab:blue', lw=1.0,
                    label=f'$\\hat f_{i}$ original ({orig})')
        if name in reevaluated.diagnostics:
            ax.plot(reevaluated.diagnostics.t, reevaluated.diagnostics[name], color='tab:red',
                    lw=1.0, ls='--', label=f'$\\hat f_{i}$ re-evaluated ({new})')
        ax.set_ylabel(f'$f_{i}$, $\\hat f_{i}$')
    for ax in axes:
        ax.legend(loc='upper right', fontsize='small')
    return _save(fig, path)
