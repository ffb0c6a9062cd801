"""Reports that compare runs: the A/B report (DSC-PE vs DSC-CLASSIC, or any two or more
controllers, with ratios of the first to each other) and the open-loop re-evaluation
comparison. Plain data in, Markdown and JSON-ready dicts out.

Any controller: a metric a run lacks shows '–' (its row is left out when no run has it) and
the notes under the table say why; a controller that is not a built-in kind is labelled by
its own name (:func:`cndsc_analysis.metrics.controller_label`).

Used by ``scripts/ab_compare.py`` and ``scripts/reevaluate.py``. Rows, titles, ratios and
number formats come from the one metric table, :data:`cndsc_analysis.metrics.METRICS`, and
:func:`cndsc_analysis.metrics.format_value`; the re-evaluation figure is
:func:`cndsc_analysis.figures.plot_reevaluation`. No rclpy import here.
"""

import json
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cndsc_analysis.bag import Run, Stream
from cndsc_analysis.metrics import (
    STEP_METRICS,
    controller_label,
    format_value,
    kind_label,
    match_stamps,
    max_abs,
    metric_rows,
    metrics_markdown,
    notes_markdown,
    rms,
    short_label,
)
from cndsc_core.rbf import center_box_line
from cndsc_core.reference import StepChange

#: A metrics dict of :func:`cndsc_analysis.metrics.compute_metrics`.
Metrics = dict[str, Any]

__all__ = ['run_context_markdown', 'step_markdown', 'AB_KINDS', 'ratio', 'metric_ratios',
           'comparison_ratios', 'format_value', 'ab_table', 'disturbance_realisation',
           'input_checks', 'ab_report_markdown', 'controllers_markdown', 'shadow_columns',
           'shadow_report_markdown', 'write_json', 'reevaluation_comparison',
           'reevaluation_markdown']

#: The default controllers of an A/B comparison, in column order.
AB_KINDS = ('dsc_pe', 'dsc_classic')
#: Colour names of the overlaid runs, in order (those of :mod:`cndsc_analysis.figures`).
RUN_COLOURS = ('blue', 'red', 'green', 'purple', 'orange', 'brown')


def ratio(numerator: object, denominator: object) -> float | None:
    """``numerator / denominator``, or None if either is missing, not finite, or the
    denominator is 0."""
    if not isinstance(numerator, (int, float)) or not isinstance(denominator, (int, float)):
        return None
    if isinstance(numerator, bool) or isinstance(denominator, bool):
        return None
    if denominator == 0 or not (math.isfinite(numerator) and math.isfinite(denominator)):
        return None
    return float(numerator) / float(denominator)


def metric_ratios(numerator: Metrics, denominator: Metrics) -> dict[str, float | None]:
    """Per row of the metric table, ``numerator[key] / denominator[key]`` (None if undefined).

    Parameters
    ----------
    numerator, denominator : dict
        Metrics dicts from :func:`cndsc_analysis.metrics.compute_metrics` (PE, CLASSIC).

    Returns
    -------
    dict
        key → ratio, for every row present whose :class:`~cndsc_analysis.metrics.Metric`
        has ``ratio`` set.
    """
    return {key: ratio(numerator.get(key), denominator.get(key))
            for key, _heading, metric in metric_rows([numerator, denominator])
            if metric.ratio}


def comparison_ratios(metrics: dict[str, Metrics]) -> dict[str, dict[str, float | None]]:
    """Ratios of the first run's metrics to each other run's: name → :func:`metric_ratios`.

    Parameters
    ----------
    metrics : dict
        Run name → metrics dict, in column order (the first is the numerator of every ratio).

    Returns
    -------
    dict
        Each name but the first → ``metric_ratios(first, metrics[name])``.
    """
    (_first_name, first), *others = metrics.items()
    return {name: metric_ratios(first, other) for name, other in others}


def ab_table(first: Metrics, *others: Metrics,
             ratios: dict[str, float | None] | list[dict[str, float | None]] | None = None,
             labels: Sequence[str] | None = None) -> str:
    """Markdown table: metric | DSC-PE | DSC-CLASSIC | ... | PE / CLASSIC | ..., then the
    runs' notes.

    :func:`cndsc_analysis.metrics.metrics_markdown` of the runs with one ratio column per run
    after the first (first / that run); a metric a run lacks shows '–' (its ratio '–' too).

    Parameters
    ----------
    first, *others : dict
        Metrics of the runs (any controllers, in column order; at least one other).
    ratios : dict or list of dict, optional
        One :func:`metric_ratios` dict per other run (one dict alone for a single other
        run); computed if not given.
    labels : list of str, optional
        The run column headings (default: :func:`controller_label` of each, e.g. 'DSC-PE'
        or 'pd_law'); the ratio columns are headed by their short forms, 'PE / CLASSIC'.
    """
    metrics = [first, *others]
    if ratios is None:
        ratios = [metric_ratios(first, other) for other in others]
    elif isinstance(ratios, dict):
        ratios = [ratios]
    labels = [controller_label(m) for m in metrics] if labels is None else list(labels)
    headings = [f'{short_label(labels[0])} / {short_label(label)}' for label in labels[1:]]
    table = metrics_markdown(metrics, labels, notes=False).rstrip('\n').splitlines()
    keys = [key for key, _heading, _metric in metric_rows(metrics)]
    lines = [table[0] + ' ' + ' | '.join(headings) + ' |', table[1] + '---:|' * len(headings)]
    for line, key in zip(table[2:], keys, strict=True):
        cells = [format_value(r[key]) if key in r else '' for r in ratios]
        lines.append(line + ' ' + ' | '.join(cells) + ' |')
    text = '\n'.join(lines) + '\n'
    listed = notes_markdown(metrics, labels)
    return text + '\n' + listed if listed else text


def _run_labels(runs: Iterable[str]) -> dict[str, str]:
    """Label of each run entry of an A/B example, by key: the key is the controller's name in
    the comparison (a resolved spec's name, or the name given to an external command)."""
    return {key: kind_label(key) for key in runs}


def disturbance_realisation(run: Run) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the disturbances drew in a run with them: d_k, the dropped-state flags, and the
    measurement noise (each delivered sample minus the true state it was measured from).

    Returns
    -------
    (ndarray, ndarray, ndarray)
        d (N+1,), state_dropped (N+1,) of bool, noise (delivered steps, n).
    """
    link, state, measured = run.link, run.state, run.measured
    row = {int(ns): k for k, ns in enumerate(state.stamp_ns)}
    steps = [row[int(ns)] for ns in measured.stamp_ns]
    sources = link.value('state_source_step').astype(int)
    noise = measured.position - state.position[sources[steps]]
    return run.applied.value('d', 'effort'), link.value('state_dropped') > 0.5, noise


def _same_disturbances(run_a: Run, run_b: Run) -> bool | None:
    """Whether two runs met the same disturbance realisation (None: neither had any)."""
    if not (run_a.disturbed or run_b.disturbed):
        return None
    if not (run_a.disturbed and run_b.disturbed):
        return False
    (d_a, dropped_a, noise_a), (d_b, dropped_b, noise_b) = (
        disturbance_realisation(run) for run in (run_a, run_b))
    if not (np.array_equal(d_a, d_b) and np.array_equal(dropped_a, dropped_b)
            and noise_a.shape == noise_b.shape):
        return False
    # (x + w) − x recovers w to a rounding of x: the states differ, so allow a few ulps.
    scale = max(1.0, float(np.max(np.abs(run_a.state.position))),
                float(np.max(np.abs(run_b.state.position))))
    return bool(np.allclose(noise_a, noise_b, rtol=0.0, atol=8 * np.finfo(float).eps * scale))


def _pair_checks(run_a: Run, run_b: Run) -> dict[str, Any]:
    ra, rb = run_a.reference, run_b.reference
    ia, ib = match_stamps(ra.stamp_ns, rb.stamp_ns)
    diff = 0.0
    if len(ia):
        diff = max(float(np.max(np.abs(ra.position[ia] - rb.position[ib]))),
                   float(np.max(np.abs(ra.velocity[ia] - rb.velocity[ib]))))
    return {
        'reference_stamps_identical': bool(np.array_equal(ra.stamp_ns, rb.stamp_ns)),
        'reference_max_abs_diff': diff if len(ia) else None,
        'initial_state_identical': bool(run_a.state.names == run_b.state.names and np.array_equal(
            run_a.state.position[0], run_b.state.position[0])),
        'initial_truth_identical': bool(run_a.truth.names == run_b.truth.names and np.array_equal(
            run_a.truth.position[0], run_b.truth.position[0])),
        'disturbance_identical': _same_disturbances(run_a, run_b),
    }


def input_checks(first: Run, *others: Run, names: Iterable[str] | None = None
                 ) -> dict[str, Any]:
    """Evidence that the runs had the same plant and reference: each run's streams against
    the first's.

    Parameters
    ----------
    first, *others : cndsc_analysis.bag.Run
        At least one other run.
    names : list of str, optional
        A name per run (default: their diagnostics frame_ids, else their positions).

    Returns
    -------
    dict
        Over all runs: ``reference_max_abs_diff`` (y_r and dy_r/dt over common stamps, the
        largest; None if a pair has no common stamp), ``reference_stamps_identical``,
        ``initial_state_identical`` (x(t_0)), ``initial_truth_identical`` (f_i, g_i at t_0:
        same plant functions at the same state), ``disturbance_identical`` (the same d_k,
        dropped states and measurement noise, :func:`disturbance_realisation`; None when no
        run had disturbances), ``controllers`` (the diagnostics frame_ids);
        ``against_first``: name of each other run → those five for that run.
    """
    runs = [first, *others]
    names = list(names) if names is not None else [
        run.controller or str(k) for k, run in enumerate(runs)]
    pairs = {name: _pair_checks(first, run) for name, run in zip(names[1:], others, strict=True)}
    diffs = [p['reference_max_abs_diff'] for p in pairs.values()]
    flags = ('reference_stamps_identical', 'initial_state_identical', 'initial_truth_identical')
    result: dict[str, Any] = {flag: all(p[flag] for p in pairs.values()) for flag in flags}
    same = [p['disturbance_identical'] for p in pairs.values()]
    result['disturbance_identical'] = None if all(v is None for v in same) else all(same)
    result['reference_max_abs_diff'] = None if None in diffs else max(diffs)
    result['controllers'] = [run.controller for run in runs]
    result['against_first'] = pairs
    return result


def _figure_lines(ex: dict, number: int, out_dir: str | os.PathLike[str]) -> list[str]:
    """The Markdown lines of an example's figures (each linked relative to ``out_dir``) and
    their notes."""
    lines: list[str] = []
    for path in ex['figures']:
        name = Path(path).name
        title = name.removeprefix(f'ex{number}_').removesuffix('.png').replace('_', ' ')
        link = path if not Path(path).is_absolute() else _relative(path, out_dir)
        lines += [f'![Example {number}: {title}]({link})', '']
    lines += [f'- {note}' for note in ex.get('figure_notes', ())]
    lines += [''] if ex.get('figure_notes') else []
    return lines


def _relative(path: str | os.PathLike[str], start: str | os.PathLike[str]) -> str:
    return os.path.relpath(Path(path), Path(start)).replace(os.sep, '/')


def _example_ratios(ex: dict[str, Any]) -> list[dict[str, Any]] | None:
    """``ratios`` of an example, as one dict per run after the first, in column order.

    Accepts the per-controller shape (name → :func:`metric_ratios`) and, for two runs, one
    flat :func:`metric_ratios` dict.
    """
    ratios, others = ex.get('ratios'), list(ex['runs'])[1:]
    if ratios is None:
        return None
    if len(others) == 1 and not all(isinstance(v, dict) or v is None for v in ratios.values()):
        return [ratios]
    return [ratios.get(name, {}) for name in others]


def _same(checks: dict[str, Any]) -> tuple[str, str]:
    """The report's 'same /reference' and 'same x(0)' cells for one set of checks."""
    same_ref = ('yes' if checks['reference_stamps_identical']
                and checks['reference_max_abs_diff'] == 0 else
                f'no (max diff {format_value(checks["reference_max_abs_diff"])})')
    return same_ref, 'yes' if checks['initial_state_identical'] else 'no'


def _colours(names: Iterable[str]) -> str:
    return ', '.join(f'{name} {RUN_COLOURS[k % len(RUN_COLOURS)]}'
                     for k, name in enumerate(names))


def run_context_markdown(summary: dict[str, Any] | None) -> str:
    """What a run's summary.json says of the conditions it ran under, for its metrics.md:
    the plant, the disturbance settings, a warning when the states left the RBF center box
    ('' without a summary)."""
    if not summary:
        return ''
    plant = summary.get('plant', '?')
    if plant == 'custom':
        plant += f' (f = {summary.get("plant_f")}, g = {summary.get("plant_g")})'
    factor = summary.get('plant_g_factor')
    if factor and any(c != 1.0 for c in factor):
        plant += f', true g_i scaled by g_factor = {factor} (model mismatch)'
    lines = [f'Plant: {plant}.']
    disturbances = summary.get('disturbances') or {}
    if disturbances.get('active'):
        settings = ', '.join(f'`{k}` = {v}' for k, v in disturbances.items()
                             if k not in ('active', 'dropped_states'))
        lines.append(f'Disturbances: {settings}; {disturbances["dropped_states"]} states '
                     'dropped. e1 and every metric are on the true state /plant/state.')
    actuator = summary.get('actuator') or {}
    if actuator.get('active'):
        limits = ', '.join(f'`{k}` = {actuator[k]:g}' for k in ('u_max', 'u_rate_max',
                                                                 'actuator_lag') if actuator[k])
        fraction = actuator.get('saturation_fraction')
        lines.append(f'Actuator limits: {limits}; '
                     + ('saturated steps: –' if fraction is None
                        else f'saturated steps: {100 * fraction:.2f} %') + '.')
    constraints = summary.get('constraints') or {}
    if constraints.get('active') and 'violation_steps' in constraints:
        first = constraints['first_violation_s']
        lines.append(f'State constraints `{constraints["bounds"]}`'
                     + (' (the run stops on a violation)' if constraints['stop_on_violation']
                        else '') + ': violation steps '
                     + ', '.join(f'{k} {v}' for k, v in constraints['violation_steps'].items())
                     + ('; none violated.' if first is None else
                        f'; first violation at t = {first:.6g} s; largest excursion '
                        + ', '.join(f'{k} {v:.4g}'
                                    for k, v in constraints['max_excursion'].items()) + '.'))
    if summary.get('center_box'):
        lines.append('**Warning**: the states left the RBF center box, where f̂ cannot '
                     f'follow: {center_box_line(summary["center_box"])}.')
    return '\n\n'.join(lines) + '\n\n'


def step_markdown(metrics: dict[str, Any], step: StepChange | None) -> str:
    """The step-response section of a run's metrics.md ('' without a step reference)."""
    if step is None:
        return ''
    lines = ['', '## Step response', '',
             f'y = x1 against the step from {step.initial:g} to its final value '
             f'{step.final:g} at t0 = {step.time:g} s (rise 10–90 %, settling in a 2 % band, '
             'both from the first sample that meets them; steady-state error y_f − y at the '
             'last sample).', '', '| metric | value |', '|---|---:|']
    lines += [f'| {title} | {format_value(metrics.get(key))} |' for key, title in STEP_METRICS]
    return '\n'.join(lines) + '\n'


def _center_box_warnings(ex: dict[str, Any]) -> list[str]:
    """Report lines for each run whose states left its RBF center box (summary.json)."""
    lines = [f'- **Warning**: {kind_label(kind)}: the states left the RBF center box, where f̂ '
             f'cannot follow: {center_box_line(run["summary"]["center_box"])}.'
             for kind, run in ex['runs'].items() if run['summary'].get('center_box')]
    return lines + [''] if lines else []


def ab_report_markdown(data: dict[str, Any], out_dir: str | os.PathLike[str]) -> str:
    """The comparison report (``report.md``) from the ``metrics.json`` data of
    ``ab_compare.py``.

    Parameters
    ----------
    data : dict
        ``command``, ``cwd``, ``created``, ``duration_s``, ``rate_hz``, ``mode``,
        ``reference``, ``params``, ``wall_time_s`` and ``examples``: example number (str) →
        ``presets``, ``runs`` (two or more entries, in column order: name → ``dir``,
        ``summary``, ``metrics``; labelled by :func:`kind_label` of the name), ``ratios``
        (name of each run after the first → :func:`metric_ratios` of the first to it; for two runs
        one flat dict also does), ``checks`` (:func:`input_checks`; a run's own
        ``against_first`` entry, where there is one, fills its row), ``figures`` (paths
        relative to ``out_dir``, or absolute), optional ``figure_notes``.
    out_dir : path-like
        Where the report goes; run directories and figures are linked relative to it.

    Returns
    -------
    str
    """
    examples = data['examples']
    first = _run_labels(next(iter(examples.values()))['runs']) if examples else {}
    count = len(first) or 2
    every = 'both controllers' if count == 2 else f'all {count} controllers'
    lines = [
        ('# A/B comparison: ' if count == 2 else f'# {count}-way comparison: ')
        + ' vs '.join(first.values() or ('DSC-PE', 'DSC-CLASSIC')),
        '',
        f'Example{"s" if len(examples) > 1 else ""} {", ".join(examples)}: '
        f'{data["duration_s"]:g} s of simulated time at '
        f'{data["rate_hz"]:g} Hz, {data["mode"]} mode, reference preset '
        f'`{data["reference"]}`. Generated {data["created"]}.',
        '',
        'Command (run in `' + data['cwd'] + '`):',
        '',
        '```sh',
        data['command'],
        '```',
        '',
        '## What was run',
        '',
        f'For each example {every} ran on the node graph (plant, reference, '
        'controller and recorder as separate processes, lockstep over DDS) with the same '
        'plant and reference parameter files; only the controller node was swapped. The '
        f'streams confirm it: the /reference streams of the {"two" if count == 2 else count} '
        'runs are identical and the plant starts from the same state (table below'
        + ('' if count == 2 else '; each run against the first') + '). Each run directory '
        'holds the bag, `summary.json`, `run_params.yaml` and the node logs.',
        '',
    ]
    if data.get('params'):
        lines += [f'Extra parameter files (given to {"both" if count == 2 else "all"} runs): '
                  + ', '.join(f'`{p}`' for p in data['params']), '']
    disturbed = bool(data.get('disturbances', {}).get('active'))
    if disturbed:
        settings = {k: v for k, v in data['disturbances'].items()
                    if k not in ('active', 'dropped_states')}
        lines += ['Disturbances, the same settings and seed in every run (the realisation '
                  'is checked in the table: d_k, dropped states and measurement noise): '
                  + ', '.join(f'`{k}` = {v}' for k, v in settings.items()) + '. Metrics are '
                  'on the true state /plant/state.', '']
    lines += ['| example | controller | run directory | steps | wall time [s] | steps/s | '
              'same /reference | same x(0) |' + (' same disturbances |' if disturbed else ''),
              '|---|---|---|---:|---:|---:|---|---|' + ('---|' if disturbed else '')]
    for number, ex in examples.items():
        checks = ex['checks']
        own = checks.get('against_first') or {}
        for kind, label in _run_labels(ex['runs']).items():
            run = ex['runs'][kind]
            summary = run['summary']
            pair = own.get(kind, checks)
            same_ref, same_x0 = _same(pair)
            same_d = ''
            if disturbed:
                same_d = ' ' + ('yes' if pair.get('disturbance_identical', True) else
                                '**no**') + ' |'
            lines.append(f'| {number} | {label} | [`{run["dir"]}`]({run["dir"]}) | '
                         f'{summary["steps"]} | {summary["wall_time_s"]:.2f} | '
                         f'{summary["steps_per_s"]:.0f} | {same_ref} | {same_x0} |{same_d}')
    lines += ['', f'Total wall time of the comparison: {data["wall_time_s"]:.1f} s.', '']
    for number, ex in examples.items():
        names = list(_run_labels(ex['runs']).values())
        metrics = [run['metrics'] for run in ex['runs'].values()]
        lines += [f'## Example {number}', '',
                  'Presets: ' + ', '.join(f'`{Path(p).parent.parent.name}/config/'
                                          f'{Path(p).name}`' for p in ex['presets']) + '.', '',
                  '### Metrics', '',
                  'e1 = x1 − y_r from the plant\'s /plant/state and /reference; f̂_i from the '
                  'controller\'s diagnostics against the plant\'s /plant/truth. '
                  + ('A ratio below 1 ' if len(names) == 2 else
                     f'Each ratio is {names[0]} / that controller; below 1 ')
                  + f'means {names[0]} has the smaller value; – marks a metric a controller '
                  'does not publish the diagnostics for.', '',
                  ab_table(*metrics, ratios=_example_ratios(ex), labels=names),
                  *_center_box_warnings(ex),
                  '### Figures', '',
                  f'{"Both" if len(names) == 2 else f"All {len(names)}"} controllers overlaid '
                  f'({_colours(names)}).', '']
        lines += _figure_lines(ex, number, out_dir)
    return '\n'.join(lines)


# --------------------------------------------------------------------------- several controllers


def _cell(value: object) -> str:
    """A table cell: numbers by :func:`format_value`, text with its '|' escaped."""
    return format_value(value).replace('|', '\\|')


def _records_table(records: Sequence[dict[str, Any]]) -> list[str]:
    """Markdown table lines of a list of dicts, one column per key (in order of first use)."""
    keys = list(dict.fromkeys(key for record in records for key in record))
    lines = ['| ' + ' | '.join(keys) + ' |', '|' + '---|' * len(keys)]
    lines += ['| ' + ' | '.join(_cell(record.get(key)) for key in keys) + ' |'
              for record in records]
    return lines


#: The members table's columns before the per-network ones: key, heading.
MEMBER_COLUMNS = (('answered_steps', 'steps answered'),
                  ('u_diff_rms', 'RMS \\|u − u applied\\|'),
                  ('u_diff_max', 'max \\|u − u applied\\|'))
#: The switches table's columns: key, heading.
SWITCH_COLUMNS = (('step', 'step'), ('time_s', 't [s]'), ('from', 'from'), ('to', 'to'),
                  ('cause', 'cause'), ('transfer', 'transfer'),
                  ('bump', 'bump \\|u(k_s) − u(k_s − 1)\\|'),
                  ('rms_e1_after', 'RMS e1 after'))


def _network_indices(records: Iterable[dict[str, Any]], prefix: str) -> list[int]:
    found = {key.removeprefix(prefix) for record in records for key in record
             if key.startswith(prefix)}
    return sorted(int(i) for i in found if i.isdigit())


def controllers_markdown(section: dict[str, Any] | None, level: int = 2,
                         members: bool = True) -> str:
    """summary.json's ``controllers`` (a run with several controllers) as Markdown: the
    members (spec, role, steps answered, |u − u applied| against /control, their own
    RMS(f̂_i − f_i) on the true trajectory and final ‖ŵ_i‖), every switch and fail-over with
    its bump and the RMS of e1 after it, the failures, the controllers lost and the /control
    refused; '' without a section.

    Parameters
    ----------
    section : dict or None
        summary.json's ``controllers``.
    level : int
        Heading level of the section (its tables' headings one deeper).
    members : bool
        Include the members table (a report that shows them otherwise leaves it out).
    """
    if not section:
        return ''
    head, sub = '#' * level, '#' * (level + 1)
    schedule = ', '.join(f'`{entry}`' for entry in section.get('schedule', [])) or 'none'
    lines = [f'{head} Controllers', '',
             f'Several controllers in one run; hand-over policy `{section.get("transfer")}`, '
             f'switch schedule {schedule}. A controller\'s u and f̂_i are its own '
             '(/shadow/NAME/control, /shadow/NAME/diagnostics), on the true trajectory of the '
             'run; |u − u applied| is against /control at the same steps.', '']
    if section.get('error'):
        lines += [f'Its metrics could not be read from the bag: {section["error"]}', '']
    entries = section.get('members') or {}
    if members and entries:
        f_err = _network_indices(entries.values(), 'rms_f_err')
        w_norm = _network_indices(entries.values(), 'final_w_norm')
        columns = [*MEMBER_COLUMNS, *((f'rms_f_err{i}', f'RMS(f̂{i} − f{i})') for i in f_err),
                   *((f'final_w_norm{i}', f'final ‖ŵ{i}‖') for i in w_norm)]
        lines += ['| controller | spec | role | ' + ' | '.join(h for _, h in columns) + ' |',
                  '|---|---|---|' + '---:|' * len(columns)]
        for name, entry in entries.items():
            lines.append(f'| {_cell(name)} | `{entry.get("spec")}` | {entry.get("role")} | '
                         + ' | '.join(_cell(entry.get(key)) for key, _ in columns) + ' |')
        lines.append('')
    switches = section.get('switches') or []
    lines += [f'{sub} Switches', '']
    if switches:
        lines += ['| ' + ' | '.join(h for _, h in SWITCH_COLUMNS) + ' |',
                  '|---:|---:|---|---|---|---|---:|---:|']
        lines += ['| ' + ' | '.join(_cell(event.get(key)) for key, _ in SWITCH_COLUMNS) + ' |'
                  for event in switches]
    else:
        lines.append('None: the active controller commanded every step.')
    lines.append('')
    for key, title in (('failures', 'Failures'), ('lost', 'Controllers lost')):
        if section.get(key):
            lines += [f'{sub} {title}', '', *_records_table(section[key]), '']
    refused = section.get('refused_control') or {}
    if refused:
        lines += [f'{sub} /control refused', '',
                  *_records_table([{'publisher': who, 'messages': count}
                                   for who, count in refused.items()]), '']
    return '\n'.join(lines) + '\n'


#: The keys a shadow's column of the comparison table shows: what its own estimator and
#: commands did on the trajectory it did not steer.
SHADOW_KEYS = ('rms_f_err', 'final_w_norm', 'max_abs_u')


def shadow_columns(active: Metrics, shadows: dict[str, Metrics]) -> list[Metrics]:
    """The columns of a shadow comparison's metric table: the active controller's metrics
    whole, then each shadow's own metrics restricted to :data:`SHADOW_KEYS` (its estimator
    errors, weight norms and max |u|; the tracking metrics are the active one's trajectory).

    Parameters
    ----------
    active : dict
        :func:`~cndsc_analysis.metrics.compute_metrics` of the run as the active controller
        sees it (its own diagnostics).
    shadows : dict
        Name → compute_metrics of the run as that shadow sees it (its own diagnostics and u).
    """
    def kept(key: str) -> bool:
        return any(key == prefix or (key.startswith(prefix) and key[len(prefix):].isdigit())
                   for prefix in SHADOW_KEYS)

    columns = [active]
    for name, metrics in shadows.items():
        column: Metrics = {key: value for key, value in metrics.items() if kept(key)}
        column.update(controller=name, order=metrics.get('order'),
                      omitted={k: v for k, v in metrics.get('omitted', {}).items() if kept(k)},
                      notes=[note for note in metrics.get('notes', [])
                             if any(word in note for word in ('f̂', 'ŵ', '|u|'))])
        columns.append(column)
    return columns


def shadow_report_markdown(data: dict[str, Any], out_dir: str | os.PathLike[str]) -> str:
    """The report (``report.md``) of ``ab_compare.py --shadow-compare`` from its
    ``metrics.json`` data: one run per example, the first controller active, the others its
    shadows.

    Parameters
    ----------
    data : dict
        As for :func:`ab_report_markdown`, but each example holds ``dir``, ``summary`` and
        ``active`` (its name), ``members`` (name → ``role``, ``spec``, ``answered_steps``,
        ``u_diff_rms``, ``u_diff_max``, ``metrics``: the column of :func:`shadow_columns`),
        ``ratios`` (name of each shadow → :func:`metric_ratios` of the active one to it),
        ``presets``, ``figures`` and optional ``figure_notes``.
    out_dir : path-like
        Where the report goes; run directories and figures are linked relative to it.
    """
    examples = data['examples']
    names = list(data['controllers'])
    labels = {name: kind_label(name) for name in names}
    active, shadows = labels[names[0]], [labels[name] for name in names[1:]]
    lines = [f'# Shadow comparison: {active} active, {", ".join(shadows)} as '
             f'shadow{"s" if len(shadows) > 1 else ""}', '',
             f'Example{"s" if len(examples) > 1 else ""} {", ".join(examples)}: '
             f'{data["duration_s"]:g} s of simulated time at {data["rate_hz"]:g} Hz, '
             f'{data["mode"]} mode, reference preset `{data["reference"]}`. Generated '
             f'{data["created"]}.', '',
             'Command (run in `' + data['cwd'] + '`):', '', '```sh', data['command'], '```', '',
             '## What was run', '',
             f'One run per example on the node graph. {active} commanded the plant; '
             + ', '.join(shadows) + ' ran beside it as shadows: fed the same /plant/measured '
             'and /reference every step, their commands recorded on /shadow/NAME/control '
             'and never applied. Every controller therefore met the same trajectory, the one '
             f'{active} steered: a shadow\'s f̂_i − f_i and ‖ŵ_i‖ are its estimator\'s on '
             'that trajectory, |u_s − u_a| how far its command was from the applied one. '
             'The tracking metrics (e1) are the active law\'s only.', '',
             f'Caveat: for a shadow the loop is open. A DSC shadow takes its errors e_2..e_n '
             f'against its own command filters x_i^c, which the states steered by {active} '
             'do not follow, so its u and its weights may drift far from what they would be '
             'in command; what it would do in command is a switch to it '
             '(run_experiment.py --switch), not its shadow record.', '']
    if data.get('params'):
        lines += ['Extra parameter files: ' + ', '.join(f'`{p}`' for p in data['params']), '']
    if data.get('disturbances', {}).get('active'):
        settings = {k: v for k, v in data['disturbances'].items()
                    if k not in ('active', 'dropped_states')}
        lines += ['Disturbances (every controller met the same realisation): '
                  + ', '.join(f'`{k}` = {v}' for k, v in settings.items()) + '.', '']
    lines += ['| example | run directory | steps | wall time [s] | steps/s |',
              '|---|---|---:|---:|---:|']
    for number, ex in examples.items():
        summary = ex['summary']
        lines.append(f'| {number} | [`{ex["dir"]}`]({ex["dir"]}) | {summary["steps"]} | '
                     f'{summary["wall_time_s"]:.2f} | {summary["steps_per_s"]:.0f} |')
    lines += ['', f'Total wall time of the comparison: {data["wall_time_s"]:.1f} s.', '']
    for number, ex in examples.items():
        entries = ex['members']
        columns = [entries[name]['metrics'] for name in names]
        ratios = [ex['ratios'].get(name, {}) for name in names[1:]]
        lines += [f'## Example {number}', '',
                  'Presets: ' + ', '.join(f'`{Path(p).parent.parent.name}/config/'
                                          f'{Path(p).name}`' for p in ex['presets']) + '.', '',
                  '### Metrics', '',
                  f'{active}\'s column is the run\'s (e1 from /plant/state and /reference, '
                  'its f̂_i from its own diagnostics against /plant/truth); a shadow\'s holds '
                  'its own estimator and command only. Each ratio is '
                  f'{active} / that shadow; – marks what a column does not have.', '',
                  ab_table(*columns, ratios=ratios, labels=[labels[n] for n in names]),
                  '### Commands against the applied u', '',
                  '| controller | role | steps answered | RMS \\|u − u applied\\| | '
                  'max \\|u − u applied\\| |', '|---|---|---:|---:|---:|']
        for name in names:
            entry = entries[name]
            lines.append(f'| {labels[name]} | {entry.get("role")} | '
                         f'{_cell(entry.get("answered_steps"))} | '
                         f'{_cell(entry.get("u_diff_rms"))} | {_cell(entry.get("u_diff_max"))} |')
        lines.append('')
        section = ex['summary'].get('controllers') or {}
        if section.get('failures') or section.get('lost') or section.get('switches'):
            lines.append(controllers_markdown(section, level=3, members=False))
        if ex['summary'].get('center_box'):
            lines += [f'- **Warning**: the states left the RBF center box, where f̂ cannot '
                      f'follow: {center_box_line(ex["summary"]["center_box"])}.', '']
        lines += ['### Figures', '',
                  'The tracking figure shades the commanding controller and shows each '
                  'shadow\'s u beside the applied u (one colour per controller in every '
                  'figure); the estimator figures overlay every controller\'s own '
                  'diagnostics.', '']
        lines += _figure_lines(ex, number, out_dir)
    return '\n'.join(lines)


def write_json(path: str | os.PathLike[str], data: Any) -> Path:
    """Write ``data`` as indented JSON (via a temporary file, then renamed)."""
    path = Path(path)
    temporary = path.with_name(path.name + '.tmp')
    temporary.write_text(json.dumps(data, indent=2, allow_nan=False) + '\n')
    temporary.replace(path)
    return path


# --------------------------------------------------------------------------- re-evaluation


def reevaluation_comparison(original: Run, reevaluated: Run,
                            truth: Stream | None = None) -> dict[str, Any]:
    """Compare a re-evaluated controller's outputs with the original run's.

    Parameters
    ----------
    original : cndsc_analysis.bag.Run
        The recorded run (needs /control; its diagnostics may be missing or partial).
    reevaluated : cndsc_analysis.bag.Run
        The re-evaluation's bag (/control; diagnostics as for ``original``).
    truth : cndsc_analysis.bag.Stream, optional
        /plant/truth of the original run, for RMS(f̂_i − f_i) of both controllers.

    Returns
    -------
    dict
        ``original_controller``, ``reevaluated_controller``, ``steps_compared``,
        ``u``: ``rms_diff``, ``max_abs_diff``, ``rms_original``, ``rms_reevaluated``;
        ``f_hat``: i → ``rms_diff`` (f̂ new − f̂ original), ``max_abs_diff`` and, with
        ``truth``, ``rms_err_original``, ``rms_err_reevaluated`` (RMS(f̂_i − f_i)) and
        ``ratio`` (re-evaluated / original), for each i both controllers publish
        ``f_hat{i}``; ``final_w_norm``: i → both (None for a controller without
        ``w_norm{i}``), for each i either publishes; ``notes``: one line per f̂_i / ŵ_i
        left out or half-empty, naming the controller that lacks it.
    """
    uo, un = original.control, reevaluated.control
    io, inew = match_stamps(uo.stamp_ns, un.stamp_ns)
    du = un['u'][inew] - uo['u'][io]
    result: dict[str, Any] = {
        'original_controller': original.controller,
        'reevaluated_controller': reevaluated.controller,
        'steps_original': len(uo),
        'steps_reevaluated': len(un),
        'steps_compared': int(len(io)),
        'u': {'rms_diff': rms(du), 'max_abs_diff': max_abs(du),
              'rms_original': rms(uo['u'][io]), 'rms_reevaluated': rms(un['u'][inew]),
              'max_abs_original': max_abs(uo['u'][io]),
              'max_abs_reevaluated': max_abs(un['u'][inew])},
        'f_hat': {},
        'final_w_norm': {},
    }
    do, dn = original.diagnostics, reevaluated.diagnostics
    names = {'original': kind_label(original.controller),
             'reevaluated': kind_label(reevaluated.controller)}
    jo, jn = match_stamps(do.stamp_ns, dn.stamp_ns)
    notes: list[str] = []
    result['notes'] = notes
    for i in sorted(set(do.indices('f_hat')) | set(dn.indices('f_hat'))):
        name = f'f_hat{i}'
        if name not in do or name not in dn:
            # Compared only when both publish it; say which one does not.
            lacking = 'original' if name not in do else 'reevaluated'
            notes.append(f'f̂{i} left out: the {lacking.replace("ree", "re-e")} controller '
                         f'({names[lacking]}) publishes no {name}')
            continue
        entry: dict[str, float | None] = {
            'rms_diff': rms(dn[name][jn] - do[name][jo]),
            'max_abs_diff': max_abs(dn[name][jn] - do[name][jo])}
        if truth is not None and f'f{i}' in truth:
            for label, diag in (('original', do), ('reevaluated', dn)):
                ta, tb = match_stamps(truth.stamp_ns, diag.stamp_ns)
                entry[f'rms_err_{label}'] = rms(diag[name][tb] - truth[f'f{i}'][ta])
            entry['ratio'] = ratio(entry['rms_err_reevaluated'], entry['rms_err_original'])
        result['f_hat'][str(i)] = entry
    if not do.indices('f_hat') and not dn.indices('f_hat'):
        notes.append('f̂_i: neither controller publishes f_hat diagnostics')
    for i in sorted(set(do.indices('w_norm')) | set(dn.indices('w_norm'))):
        name = f'w_norm{i}'
        result['final_w_norm'][str(i)] = {
            label: float(diag[name][-1]) if name in diag else None
            for label, diag in (('original', do), ('reevaluated', dn))}
        for label, diag in (('original', do), ('reevaluated', dn)):
            if name not in diag:
                notes.append(f'final ‖ŵ{i}‖: – for the {label.replace("ree", "re-e")} '
                             f'controller ({names[label]}), it publishes no {name}')
    if not result['final_w_norm']:
        notes.append('final ‖ŵ_i‖: neither controller publishes w_norm diagnostics')
    return result


def reevaluation_markdown(comparison: dict[str, Any], info: dict[str, Any]) -> str:
    """``comparison.md`` of ``reevaluate.py``.

    Parameters
    ----------
    comparison : dict
        From :func:`reevaluation_comparison`.
    info : dict
        ``command``, ``cwd``, ``created``, ``source_bag``, ``bag``, ``example``,
        ``rate_hz``, ``steps``, ``wall_time_s``, ``figure`` (relative path or None).
    """
    orig = kind_label(comparison['original_controller'])
    new = kind_label(comparison['reevaluated_controller'])
    u = comparison['u']
    lines = [
        f'# Open-loop re-evaluation: {new} on the trajectory of {orig}',
        '',
        f'Source bag `{info["source_bag"]}` (example {info["example"]}, '
        f'{info["rate_hz"]:g} Hz, {info["steps"]} steps). Generated {info["created"]}.',
        '',
        'Command (run in `' + info['cwd'] + '`):',
        '',
        '```sh',
        info['command'],
        '```',
        '',
        f'The recorded /plant/state and /reference were fed, step by step in lockstep, to a '
        f'fresh {new} controller node (its /control of step k received before step k+1 was '
        f'fed). Its /control and /controller/diagnostics, with the fed inputs, are in '
        f'`{info["bag"]}`. Open loop: the re-evaluated u is not applied to any plant, so '
        f'both controllers see exactly the same states. Wall time '
        f'{info["wall_time_s"]:.2f} s.',
        '',
        'Inputs fed = inputs recorded (stamps and values of /plant/state and /reference): '
        + ('yes.' if comparison.get('inputs_identical') else '**no**.'),
        '',
    ]
    if comparison['original_controller'] != comparison['reevaluated_controller']:
        lines += [
            f'Caveat: open loop, {new} does not steer the trajectory it sees. Its errors '
            'e_2..e_n are taken against its own command filters x_i^c, which the recorded '
            f'states (steered by {orig}) do not follow, so its u and f̂_i here are not its '
            'closed-loop performance (run ab_compare.py for that); they show how the two '
            'laws differ on the same inputs.',
            '',
        ]
    lines += [
        '## Control u',
        '',
        f'| quantity | original ({orig}) | re-evaluated ({new}) |',
        '|---|---:|---:|',
        f'| RMS u | {format_value(u["rms_original"])} | {format_value(u["rms_reevaluated"])} |',
        f'| max \\|u\\| | {format_value(u["max_abs_original"])} | '
        f'{format_value(u["max_abs_reevaluated"])} |',
        '',
        f'Over {comparison["steps_compared"]} common steps: RMS(u_re-evaluated − u_original) = '
        f'{format_value(u["rms_diff"])}, max |difference| = {format_value(u["max_abs_diff"])}.',
        '',
        '## Function estimates f̂_i',
        '',
        f'| i | RMS(f̂_i − f_i), original ({orig}) | RMS(f̂_i − f_i), re-evaluated ({new}) | '
        're-evaluated / original | RMS(f̂_i new − f̂_i original) | max \\|difference\\| |',
        '|---|---:|---:|---:|---:|---:|',
    ]
    for i, entry in comparison['f_hat'].items():
        lines.append(f'| {i} | {format_value(entry.get("rms_err_original"))} | '
                     f'{format_value(entry.get("rms_err_reevaluated"))} | '
                     f'{format_value(entry.get("ratio"))} | {format_value(entry["rms_diff"])} | '
                     f'{format_value(entry["max_abs_diff"])} |')
    lines += ['', '## Final weight norms', '', f'| i | original ({orig}) | re-evaluated ({new}) |',
              '|---|---:|---:|']
    for i, entry in comparison['final_w_norm'].items():
        lines.append(f'| {i} | {format_value(entry["original"])} | '
                     f'{format_value(entry["reevaluated"])} |')
    if comparison.get('notes'):
        lines += ['', 'Notes:', ''] + [f'- {note}' for note in comparison['notes']]
    if info.get('figure'):
        lines += ['', '## Figure', '', f'![u and f̂_i, original vs re-evaluated]'
                  f'({info["figure"]})']
    return '\n'.join(lines) + '\n'
