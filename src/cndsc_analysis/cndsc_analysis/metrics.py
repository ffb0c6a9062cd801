"""Metrics of recorded runs (:class:`cndsc_analysis.bag.Run`) and the one metric table.

The tracking error is taken from the plant's side, e1 = x1(t_k) − y_r(t_k) with
/plant/state and /reference matched by stamp; the controller's own ``e1`` diagnostic is
compared with it (``e1_diagnostic_max_deviation``). RMS e1 and max |e1| after 1 s are
:func:`cndsc_core.simulate.tracking_metrics` of that e1, the same numbers the in-process
loop reports.

:data:`METRICS` is the table every report shows (single run, A/B, and anything else that
lists metrics) and :func:`format_value` the one way a value is printed in it. Plain numpy
and Python: no matplotlib, no rclpy.

Any controller: a metric that needs a diagnostic the controller does not publish (``f_hat{i}``,
``w_norm{i}``, ``e1``) is left out of the dict, never NaN and never an error; the dict's
``omitted`` (key → reason) and ``notes`` (one line per metric) say which and why. Tables show
'–' for a run that lacks a row and list the notes under the table.
"""

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from cndsc_analysis.bag import BagError, Run
from cndsc_core import topics
from cndsc_core.reference import StepChange
from cndsc_core.schema import KIND_PARAMETERS
from cndsc_core.simulate import tracking_metrics

__all__ = ['KIND_LABELS', 'Metric', 'METRICS', 'kind_label', 'controller_label',
           'short_label', 'metric_rows', 'format_value', 'metrics_markdown', 'notes_markdown',
           'rms', 'max_abs', 'saturation_fraction', 'STEP_METRICS', 'step_response',
           'step_of', 'match_stamps', 'tracking_error', 'estimate_errors', 'compute_metrics']

#: Display names of the built-in controller kinds (diagnostics frame_id); any other
#: controller is shown by its own name.
KIND_LABELS = {'dsc_pe': 'DSC-PE', 'dsc_classic': 'DSC-CLASSIC'}


def kind_label(kind: str | None, unknown: str = '?') -> str:
    """Display name of a controller: 'DSC-PE' for a built-in kind, else the name itself.

    Parameters
    ----------
    kind : str or None
        The controller's name (diagnostics frame_id or summary.json ``controller``).
    unknown : str
        Shown when ``kind`` is empty or None.
    """
    return KIND_LABELS.get(kind or '', kind or unknown)


def controller_label(metrics: dict[str, Any], summary: dict[str, Any] | None = None,
                     unknown: str = '?') -> str:
    """Display name of the controller of a metrics dict.

    The name is ``metrics['controller']`` (the diagnostics frame_id), else the
    ``controller`` of ``summary`` (default: ``metrics['summary']``, the run's summary.json).

    Parameters
    ----------
    metrics : dict
        From :func:`compute_metrics`.
    summary : dict, optional
        The run's summary.json data.
    unknown : str
        Shown when neither names the controller.

    Returns
    -------
    str
    """
    summary = metrics.get('summary') if summary is None else summary
    kind = metrics.get('controller') or (summary or {}).get('controller')
    return kind_label(kind, unknown)


def short_label(label: str) -> str:
    """A label for ratio headings: 'DSC-PE' → 'PE', any other label unchanged."""
    return label.removeprefix('DSC-')


@dataclass(frozen=True)
class Metric:
    """One row (or, per network, n rows) of the metric tables.

    Attributes
    ----------
    key : str
        Key in a metrics dict from :func:`compute_metrics`; for a per-network metric the
        prefix of ``key1 .. keyn``.
    title : str
        Row title; ``{i}`` marks a per-network metric and stands for the network index.
    unit : str
        Unit shown after the title (``''``: a count, or the unit of the signal itself).
    ratio : bool
        Whether a DSC-PE / DSC-CLASSIC ratio means something (not for counts and for
        consistency checks that should be ≈ 0).
    """

    key: str
    title: str
    unit: str = ''
    ratio: bool = True

    @property
    def per_network(self) -> bool:
        """True if the metric has one value per network i = 1..n."""
        return '{i}' in self.title

    def rows(self, order: int) -> list[tuple[str, str]]:
        """``(key, heading)`` of each row for a plant of order ``order``."""
        unit = f' [{self.unit}]' if self.unit else ''
        if self.per_network:
            return [(f'{self.key}{i}', self.title.format(i=i) + unit)
                    for i in range(1, order + 1)]
        return [(self.key, self.title + unit)]


#: The metric table, in display order.
METRICS = (
    Metric('rms_e1', 'RMS e1'),
    Metric('rms_e1_second_half', 'RMS e1, second half'),
    Metric('max_abs_e1_after_1s', 'max |e1|, t ≥ 1 s'),
    Metric('iae_e1', 'IAE ∫|e1| dt'),
    Metric('rms_f_err', 'RMS(f̂{i} − f{i})'),
    Metric('final_w_norm', 'final ‖ŵ{i}‖'),
    Metric('max_abs_u', 'max |u|'),
    Metric('e1_diagnostic_max_deviation', 'max |e1 diag − e1 plant|', ratio=False),
    Metric('samples', 'samples', ratio=False),
    Metric('t_end_s', 'end time', unit='s', ratio=False),
)


def metric_rows(metrics: Sequence[dict[str, Any]]) -> list[tuple[str, str, Metric]]:
    """The table's rows present in any of ``metrics``, in order.

    Parameters
    ----------
    metrics : list of dict
        Metrics dicts (``order`` gives the number of per-network rows).

    Returns
    -------
    list of (str, str, Metric)
        ``(key, heading, metric)``.
    """
    order = max((m.get('order') or 0 for m in metrics), default=0)
    return [(key, heading, metric) for metric in METRICS
            for key, heading in metric.rows(order) if any(key in m for m in metrics)]


def format_value(value: object) -> str:
    """A metric for a table: 6 significant digits, '–' for missing."""
    if value is None:
        return '–'
    if isinstance(value, bool) or not isinstance(value, float):
        return str(value)
    if not math.isfinite(value):
        return str(value)
    if value == 0 or 1e-3 <= abs(value) < 1e5:
        return f'{value:.6g}'
    return f'{value:.5e}'


def _escape(text: str) -> str:
    return text.replace('|', '\\|')


def notes_markdown(metrics: dict[str, Any] | Iterable[dict[str, Any]],
                   labels: Sequence[str] | None = None) -> str:
    """The metrics' notes (what was left out and why) as a Markdown list, '' if none.

    Parameters
    ----------
    metrics : dict or list of dict
        From :func:`compute_metrics` (their ``notes``).
    labels : list of str, optional
        One per dict; with several dicts each note is prefixed by its run's label (default:
        :func:`controller_label`).

    Returns
    -------
    str
        ``'Notes:\\n\\n- ...\\n'`` or ``''``.
    """
    metrics = [metrics] if isinstance(metrics, dict) else list(metrics)
    if labels is None:
        labels = [controller_label(m) for m in metrics]
    lines = [f'- {label}: {note}' if len(metrics) > 1 else f'- {note}'
             for m, label in zip(metrics, labels, strict=True) for note in m.get('notes', ())]
    return 'Notes:\n\n' + '\n'.join(lines) + '\n' if lines else ''


def metrics_markdown(metrics: dict[str, Any] | Iterable[dict[str, Any]],
                     labels: Sequence[str] | None = None,
                     extra: tuple[str, dict[str, str]] | None = None,
                     notes: bool = True) -> str:
    """The metric table as Markdown: one row per metric, one column per run.

    A row is shown if any run has the metric; a run without it shows '–'. With ``notes``
    the runs' notes (:func:`notes_markdown`) follow the table after a blank line.

    Parameters
    ----------
    metrics : dict or list of dict
        From :func:`compute_metrics`.
    labels : list of str, optional
        Column headings (default: :func:`controller_label` of each).
    extra : (str, dict), optional
        One more column: its heading and key → cell text (empty where a key is absent).
    notes : bool
        Append the notes (default True).

    Returns
    -------
    str
    """
    metrics = [metrics] if isinstance(metrics, dict) else list(metrics)
    if labels is None:
        labels = [controller_label(m) for m in metrics]
    headings = list(labels) + ([extra[0]] if extra else [])
    lines = ['| metric | ' + ' | '.join(headings) + ' |',
             '|---|' + '---:|' * len(headings)]
    for key, heading, _metric in metric_rows(metrics):
        cells = [format_value(m.get(key)) for m in metrics]
        if extra:
            cells.append(extra[1].get(key, ''))
        lines.append(f'| {_escape(heading)} | ' + ' | '.join(cells) + ' |')
    text = '\n'.join(lines) + '\n'
    listed = notes_markdown(metrics, labels) if notes else ''
    return text + '\n' + listed if listed else text


def rms(x: np.ndarray) -> float | None:
    """Root mean square of ``x``; None if it is empty."""
    return float(np.sqrt(np.mean(np.square(x)))) if len(x) else None


def max_abs(x: np.ndarray) -> float | None:
    """max |x|; None if it is empty."""
    return float(np.max(np.abs(x))) if len(x) else None


def saturation_fraction(run: Run) -> float | None:
    """The share of the steps on /plant/applied whose input the actuator's saturation cut
    (its ``saturated`` flag); None when the run has no such record (no actuator limits)."""
    if topics.APPLIED.name not in run.streams:
        return None
    applied = run.applied
    if 'saturated' not in applied.names or len(applied) == 0:
        return None
    return float(np.mean(applied.value('saturated', 'effort') > 0.5))


#: Step-response metrics (:func:`step_response`): key, title.
STEP_METRICS = (('step_rise_time_s', 'rise time 10–90 % [s]'),
                ('step_settling_time_s', 'settling time, 2 % band [s]'),
                ('step_overshoot_pct', 'overshoot [%]'),
                ('step_steady_state_error', 'steady-state error'))
#: The settling band: a fraction of the step's height.
SETTLING_BAND = 0.02


def step_of(reference: dict[str, Any] | None) -> StepChange | None:
    """The step of a step reference from the reference node's parameters (``kind``,
    ``amplitude``, ``step_time``, ``offset``); None for any other kind (or none given)."""
    if not reference or reference.get('kind') not in ('step', 'filtered_step') \
            or not set(KIND_PARAMETERS[reference['kind']]) <= set(reference):
        return None
    offset = float(reference['offset'])
    return StepChange(float(reference['step_time']), offset,
                      offset + float(reference['amplitude']))


def step_response(t: ArrayLike, y: ArrayLike, step: StepChange) -> dict[str, float | None]:
    """Step-response metrics of the output ``y`` at ``t`` [s], all measured against the
    step's final value y_f (from y_0 = ``step.initial``, at t0 = ``step.time``; samples from
    t0 on, h = y_f − y_0).

    Returns
    -------
    dict
        ``step_rise_time_s``: from the first sample at which (y − y_0)/h ≥ 0.1 to the first
        at which it is ≥ 0.9 (None if it never gets there); ``step_settling_time_s``: from t0
        to the first sample after which |y − y_f| ≤ 2 % |h| holds to the end (None if the
        last sample is outside the band); ``step_overshoot_pct``: 100·max((y − y_f)/h, 0)
        over the samples; ``step_steady_state_error``: y_f − y at the last sample. All None
        for a step of height 0 or without samples from t0 on.
    """
    t, y = np.asarray(t, dtype=float), np.asarray(y, dtype=float)
    after = t >= step.time
    height = step.final - step.initial
    if not after.any() or height == 0:
        return {key: None for key, _ in STEP_METRICS}
    t, y = t[after], y[after]
    progress = (y - step.initial) / height
    ten, ninety = np.flatnonzero(progress >= 0.1), np.flatnonzero(progress >= 0.9)
    rise = float(t[ninety[0]] - t[ten[0]]) if ten.size and ninety.size else None
    outside = np.flatnonzero(np.abs(y - step.final) > SETTLING_BAND * abs(height))
    if not outside.size:
        settling: float | None = 0.0
    elif outside[-1] == len(y) - 1:
        settling = None
    else:
        settling = float(t[outside[-1] + 1] - step.time)
    return {'step_rise_time_s': rise, 'step_settling_time_s': settling,
            'step_overshoot_pct': float(100.0 * max(float(np.max(progress)) - 1.0, 0.0)),
            'step_steady_state_error': float(step.final - y[-1])}


def match_stamps(a_ns: ArrayLike, b_ns: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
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


def tracking_error(run: Run) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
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


def _e1_stamps(run: Run) -> np.ndarray:
    return run.state.stamp_ns[match_stamps(run.state.stamp_ns, run.reference.stamp_ns)[0]]


def estimate_errors(run: Run) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per i: ``(t, f_i, f̂_i)`` with /plant/truth and diagnostics matched by stamp.

    Returns
    -------
    dict
        ``i → (t, f, f_hat)`` for every i that has both ``f{i}`` and ``f_hat{i}``.
    """
    truth, diag = run.truth, run.diagnostics
    ia, ib = match_stamps(truth.stamp_ns, diag.stamp_ns)
    out: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    for i in diag.indices('f_hat'):
        if f'f{i}' in truth and len(ia):
            out[i] = (truth.t[ia], truth[f'f{i}'][ia], diag[f'f_hat{i}'][ib])
    return out


def _trapezoid(y: np.ndarray, t: np.ndarray) -> float:
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))


def _omit(m: dict[str, Any], metric: Metric, reasons: dict[str, str], note: str) -> None:
    """Leave keys of ``metric`` out of ``m``: ``reasons`` (key → reason) go to ``omitted``,
    one line (the keys' headings and ``note``) to ``notes``."""
    if not reasons:
        return
    headings = dict(metric.rows(m['order']))
    m['omitted'].update(reasons)
    m['notes'].append(f'{", ".join(headings.get(k, k) for k in reasons)}: left out ({note})')


def compute_metrics(run: Run, step: StepChange | None = None) -> dict[str, Any]:
    """The run's metrics as a flat JSON-ready dict.

    Keys: ``controller`` (diagnostics frame_id, '' if none), ``order``, ``samples``,
    ``t_start_s``, ``t_end_s``, ``rms_e1`` and ``max_abs_e1_after_1s``
    (:func:`cndsc_core.simulate.tracking_metrics`; the latter None if the run is shorter),
    ``rms_e1_second_half`` (t ≥ t_start + (t_end − t_start)/2), ``iae_e1`` (∫|e1| dt,
    trapezoid), ``rms_f_err{i}`` (RMS of f̂_i − f_i), ``final_w_norm{i}``, ``max_abs_u``,
    ``e1_diagnostic_max_deviation``, ``saturation_fraction`` (runs with actuator limits
    only: :func:`saturation_fraction`), with a ``step`` (the reference's,
    :func:`step_of`) the :data:`STEP_METRICS` of y = x1 (:func:`step_response`),
    ``message_counts``, ``omitted``, ``notes``.

    The tracking metrics and max |u| come from the plant, reference and control topics and
    are always there. ``rms_f_err{i}``, ``final_w_norm{i}`` (i = 1..n) and
    ``e1_diagnostic_max_deviation`` need the controller's ``f_hat{i}``, ``w_norm{i}`` and
    ``e1`` diagnostics: a key whose diagnostic is missing is absent from the dict and listed
    in ``omitted`` (key → reason, e.g. ``'/controller/diagnostics has no f_hat2'``), and
    ``notes`` holds one line per metric left out (its row headings and the reason).
    """
    t, y, _yr, e1 = tracking_error(run)
    t0, t1 = float(t[0]), float(t[-1])
    half = t >= t0 + 0.5 * (t1 - t0)
    tracking = tracking_metrics(t, e1)
    m: dict[str, Any] = {
        'controller': run.controller,
        'order': run.order,
        'samples': len(t),
        't_start_s': t0,
        't_end_s': t1,
        'rms_e1': tracking['rms_e1'],
        'rms_e1_second_half': rms(e1[half]),
        'max_abs_e1_after_1s': tracking['max_abs_e1_after_1s'],
        'iae_e1': _trapezoid(np.abs(e1), t),
    }
    m['omitted'], m['notes'] = {}, []
    by_key = {metric.key: metric for metric in METRICS}
    diag, network = run.diagnostics, range(1, m['order'] + 1)
    # One reason for everything the diagnostics would give when there are none at all.
    none = 'the bag has no /controller/diagnostics messages' if len(diag) == 0 else None
    estimates = estimate_errors(run)
    for i, (_t, f, f_hat) in estimates.items():
        m[f'rms_f_err{i}'] = rms(f_hat - f)
    for prefix, key in (('f_hat', 'rms_f_err'), ('w_norm', 'final_w_norm')):
        lacking = [f'{prefix}{i}' for i in network if f'{prefix}{i}' not in diag]
        _omit(m, by_key[key], {key + name.removeprefix(prefix):
                               none or f'/controller/diagnostics has no {name}'
                               for name in lacking},
              none or f'/controller/diagnostics has no {", ".join(lacking)}')
    unmatched = 'no f_i on /plant/truth at the stamps of the diagnostics'
    _omit(m, by_key['rms_f_err'], {f'rms_f_err{i}': unmatched for i in network
                                   if f'f_hat{i}' in diag and i not in estimates}, unmatched)
    for i in diag.indices('w_norm'):
        m[f'final_w_norm{i}'] = float(diag[f'w_norm{i}'][-1])
    m['max_abs_u'] = max_abs(run.control['u'])
    if 'e1' in diag:
        ia, ib = match_stamps(_e1_stamps(run), diag.stamp_ns)
        m['e1_diagnostic_max_deviation'] = max_abs(e1[ia] - diag['e1'][ib])
    else:
        reason = none or '/controller/diagnostics has no e1'
        _omit(m, by_key['e1_diagnostic_max_deviation'],
              {'e1_diagnostic_max_deviation': reason}, reason)
    if step is not None:
        m.update(step_response(t, y, step))
    saturated = saturation_fraction(run)
    if saturated is not None:  # a run with actuator limits
        m['saturation_fraction'] = saturated
    m['message_counts'] = run.counts
    m['omitted'], m['notes'] = m.pop('omitted'), m.pop('notes')  # last in metrics.json
    return m


def member_metrics(run: Run, name: str) -> dict[str, Any]:
    """What controller ``name`` of a run with several did, from its own topics
    (/shadow/NAME/control and /diagnostics; :func:`cndsc_core.topics.member_topics`).

    Keys: ``answered_steps``; ``u_diff_rms`` and ``u_diff_max``, |u_NAME − u| against the
    /control applied at the same stamps (None where none is shared); ``rms_f_err{i}``, its
    f̂_i − f_i on the true trajectory, and ``final_w_norm{i}``, where its diagnostics have
    them.
    """
    control_topic, diagnostics_topic = topics.member_topics(name)
    own = run.streams.get(control_topic.name)
    out: dict[str, Any] = {'answered_steps': 0 if own is None else len(own)}
    if own is None or len(own) == 0:
        return out
    applied = run.control
    ia, ib = match_stamps(applied.stamp_ns, own.stamp_ns)
    difference = np.abs(own.effort[ib, 0] - applied.effort[ia, 0]) if len(ia) else None
    out['u_diff_rms'] = None if difference is None else rms(difference)
    out['u_diff_max'] = None if difference is None else float(np.max(difference))
    diagnostics = run.streams.get(diagnostics_topic.name)
    if diagnostics is None or len(diagnostics) == 0:
        return out
    truth = run.truth
    ta, tb = match_stamps(truth.stamp_ns, diagnostics.stamp_ns)
    for i in diagnostics.indices('f_hat'):
        if f'f{i}' in truth and len(ta):
            out[f'rms_f_err{i}'] = rms(diagnostics[f'f_hat{i}'][tb] - truth[f'f{i}'][ta])
    for i in diagnostics.indices('w_norm'):
        out[f'final_w_norm{i}'] = float(diagnostics[f'w_norm{i}'][-1])
    return out


def switch_metrics(run: Run, step_ns: int, switch_steps: Iterable[int]) -> list[dict[str, Any]]:
    """Per switch step k_s: ``bump`` |u(k_s) − u(k_s − 1)| of the recorded /control and
    ``rms_e1_after`` (RMS of e1 from t_{k_s} on); None where the bag lacks the steps."""
    control = run.control
    by_stamp = dict(zip(control.stamp_ns.tolist(), control.effort[:, 0].tolist()))
    t, _, _, e1 = tracking_error(run)
    out = []
    for k in switch_steps:
        now, before = by_stamp.get(k * step_ns), by_stamp.get((k - 1) * step_ns)
        after = t >= k * step_ns / 1e9 - 1e-12
        out.append({'bump': None if now is None or before is None else abs(now - before),
                    'rms_e1_after': rms(e1[after]) if after.any() else None})
    return out
