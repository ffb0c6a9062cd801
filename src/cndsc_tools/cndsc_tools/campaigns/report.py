"""A campaign's report: metrics aggregated over seeds, one figure per swept axis, PE/CLASSIC
ratios, the failed points and what the graph verified.

Writes ``DIR/aggregate.csv`` (per point: the runs, the failed ones and the failure rate;
every metric: n, mean, std, median, min, max, worst, CVaR at 0.1 and 0.5 over the seeds),
``DIR/report.md`` and ``DIR/<axis>.png``: the metric against the axis, one line per
controller, a band from min to max over the seeds, one panel per value of the other axes.
Only rows with status ``ok`` enter the statistics of a metric; a row that diverged, violated
its state bounds or failed otherwise (a watchdog's stop too) counts in the failure rate.
The worst case of a metric is its largest value (every metric here is a cost), and
CVaR_α the mean of the worst ⌈α·n⌉ of the n completed runs. matplotlib (Agg); no rclpy.
"""

import csv
import math
import re
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cndsc_analysis.bag import PathLike
from cndsc_analysis.metrics import format_value, kind_label
from cndsc_tools.campaigns.results import STATUSES, cell
from cndsc_tools.campaigns.spec import Campaign

__all__ = ['HEADLINE', 'RATIO_METRICS', 'FAILED', 'CVAR_LEVELS', 'STATISTICS', 'cvar',
           'statistics', 'group_key', 'aggregate', 'ratio_rows', 'write_report']

#: The metrics of the report's tables, with their headings.
HEADLINE = (('rms_e1', 'RMS e1'), ('max_abs_e1_after_1s', 'max |e1|, t ≥ 1 s'),
            ('iae_e1', 'IAE'), ('max_abs_u', 'max |u|'))
#: Metrics of the PE/CLASSIC ratio table.
RATIO_METRICS = (('rms_e1', 'RMS e1'), ('rms_e1_second_half', 'RMS e1, 2nd half'),
                 ('max_abs_e1_after_1s', 'max |e1|, t ≥ 1 s'), ('iae_e1', 'IAE'))
#: Most panels of one axis's figure (further combinations are listed, not drawn).
MAX_PANELS = 9
PAIR = ('dsc_pe', 'dsc_classic')
#: The statuses of a failed run (every status but 'ok').
FAILED = tuple(s for s in STATUSES if s != 'ok')
#: The levels α of the CVaR columns.
CVAR_LEVELS = (0.1, 0.5)
#: The statistics of each metric, in aggregate.csv's order.
STATISTICS = ('n', 'mean', 'std', 'median', 'min', 'max', 'worst', 'cvar10', 'cvar50')


def group_key(record: Mapping[str, Any], axes: Iterable[str]) -> tuple[str, ...]:
    """The cells of ``axes`` in ``record``: what identifies a point across seeds."""
    return tuple(cell(record.get(axis)) for axis in axes)


def cvar(values: Iterable[float], alpha: float) -> float:
    """CVaR_α of a cost: the mean of the worst (largest) ⌈α·n⌉ of the n ``values``."""
    ordered = np.sort(np.asarray(list(values), float))[::-1]
    # ⌈α·n⌉, not fooled by a rounding of α·n just above a whole number (0.1 · 30)
    return float(np.mean(ordered[:max(1, math.ceil(alpha * len(ordered) - 1e-9))]))


def statistics(values: Iterable[object]) -> dict[str, Any]:
    """:data:`STATISTICS` of the numbers among ``values`` (None where there are none):
    std is the population's (numpy's default), worst the largest value."""
    values = [v for v in values if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if not values:
        return {'n': 0, **dict.fromkeys(STATISTICS[1:])}
    array = np.asarray(values, float)
    return {'n': len(values), 'mean': float(np.mean(array)), 'std': float(np.std(array)),
            'median': float(np.median(array)), 'min': float(np.min(array)),
            'max': float(np.max(array)), 'worst': float(np.max(array)),
            **{f'cvar{round(100 * alpha)}': cvar(array, alpha) for alpha in CVAR_LEVELS}}



def aggregate(records: Iterable[Mapping[str, Any]], axes: Iterable[str],
              metrics: Iterable[str]) -> dict[tuple[str, ...], dict[str, Any]]:
    """Per point (``axes`` without ``seed``): ``{key: {'axes': {...}, 'runs': n,
    'failed': n, 'failure_rate': share, metric: stats}}``, each metric's :func:`statistics`
    over the seeds' ``ok`` rows, in the order the points first appear."""
    point_axes = [axis for axis in axes if axis != 'seed']
    groups: dict[tuple[str, ...], dict[str, Any]] = {}
    for record in records:
        key = group_key(record, point_axes)
        group = groups.setdefault(key, {'axes': {a: record.get(a) for a in point_axes},
                                        'rows': [], 'runs': 0, 'failed': 0})
        group['runs'] += 1
        if record.get('status') == 'ok':
            group['rows'].append(record)
        else:
            group['failed'] += 1
    return {key: {'axes': group['axes'], 'runs': group['runs'], 'failed': group['failed'],
                  'failure_rate': group['failed'] / group['runs'],
                  **{m: statistics([row.get(m) for row in group['rows']]) for m in metrics}}
            for key, group in groups.items()}


def ratio_rows(records: Iterable[Mapping[str, Any]], axes: Iterable[str]
               ) -> list[dict[str, Any]]:
    """PE/CLASSIC per combination of the axes other than controller and seed: the ratio of
    the means over each side's completed seeds, with seeds the min..max of the per-seed
    ratios (seeds both completed), and ``lost``: the seeds each side did not complete."""
    others = [a for a in axes if a not in ('controller', 'seed')]
    by: dict[tuple[str, ...], dict[str, dict[str, Mapping[str, Any]]]] = {}
    lost: dict[tuple[str, ...], dict[str, int]] = {}
    for record in records:
        if record.get('controller') not in PAIR:
            continue
        key = group_key(record, others)
        counts = lost.setdefault(key, dict.fromkeys(PAIR, 0))
        if record.get('status') == 'ok':
            by.setdefault(key, {}).setdefault(
                record['controller'], {})[cell(record.get('seed'))] = record
        else:
            counts[record['controller']] += 1
    rows = []
    for key, pair in by.items():
        if set(pair) != set(PAIR):
            continue
        pe, classic = pair['dsc_pe'], pair['dsc_classic']
        row: dict[str, Any] = {'axes': dict(zip(others, key)), 'lost': lost[key]}
        for metric, _title in RATIO_METRICS:
            a: list[Any] = [r.get(metric) for r in pe.values()]
            b: list[Any] = [r.get(metric) for r in classic.values()]
            row[metric] = (float(np.mean(a) / np.mean(b)) if all(v is not None for v in a + b)
                           and np.mean(b) else None)
            seeds = sorted(set(pe) & set(classic))
            per_seed = [pe[s][metric] / classic[s][metric] for s in seeds
                        if pe[s].get(metric) is not None and classic[s].get(metric)]
            row[f'{metric}_range'] = (min(per_seed), max(per_seed)) if per_seed else None
        rows.append(row)
    return rows


def _numeric(values: Iterable[object]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _file_name(axis: str) -> str:
    return re.sub(r'[^A-Za-z0-9_]+', '_', axis).strip('_') + '.png'


def _panels(records: Iterable[Mapping[str, Any]], others: Sequence[str]
            ) -> dict[tuple[str, ...], list[Mapping[str, Any]]]:
    """Records split by the values of the ``others`` axes, in order."""
    panels: dict[tuple[str, ...], list[Mapping[str, Any]]] = {}
    for record in records:
        panels.setdefault(group_key(record, others), []).append(record)
    return panels


def _figure(out: PathLike, records: Sequence[Mapping[str, Any]], axis: str, others: Sequence[str],
            metric: str = 'rms_e1') -> tuple[str, int]:
    """The figure of one swept axis; returns (file name, panels not drawn)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    panels = _panels([r for r in records if r.get('status') == 'ok'], others)
    drawn = list(panels.items())[:MAX_PANELS]
    columns = min(3, max(1, len(drawn)))
    rows = max(1, math.ceil(len(drawn) / columns))
    figure, grid = plt.subplots(rows, columns, figsize=(4.2 * columns, 3.2 * rows),
                                squeeze=False)
    values = list(dict.fromkeys(cell(r.get(axis)) for r in records))
    numeric = _numeric([r.get(axis) for r in records])
    xs_all: list[Any] = [r.get(axis) for r in records]
    for ax, (key, group) in zip(grid.flat, drawn):
        for controller in dict.fromkeys(r['controller'] for r in group):
            stats = aggregate([r for r in group if r['controller'] == controller], [axis],
                              [metric])
            points = [(s['axes'][axis], s[metric]) for s in stats.values() if s[metric]['n']]
            xs: list[Any] | np.ndarray = [p[0] if numeric else values.index(cell(p[0]))
                                          for p in points]
            order = np.argsort(xs)
            xs = np.asarray(xs, float)[order]
            mean = np.asarray([p[1]['mean'] for p in points])[order]
            line, = ax.plot(xs, mean, marker='o', label=kind_label(controller))
            low = np.asarray([p[1]['min'] for p in points])[order]
            high = np.asarray([p[1]['max'] for p in points])[order]
            if np.any(high > low):
                ax.fill_between(xs, low, high, color=line.get_color(), alpha=0.2)
        ax.set_title(', '.join(f'{a} = {v}' for a, v in zip(others, key)) or axis,
                     fontsize=9)
        ax.set_xlabel(axis)
        ax.set_ylabel(metric)
        if not numeric:
            ax.set_xticks(range(len(values)), values)
        if numeric and min(xs_all) > 0 and max(xs_all) >= 10 * min(xs_all):
            ax.set_xscale('log')
        ax.set_yscale('log')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=8)
    for ax in list(grid.flat)[len(drawn):]:
        ax.set_visible(False)
    figure.tight_layout()
    name = _file_name(axis)
    figure.savefig(Path(out) / name, dpi=110)
    plt.close(figure)
    return name, len(panels) - len(drawn)


def _write_aggregate(out: PathLike, stats: Mapping[tuple[str, ...], Mapping[str, Any]],
                     metrics: Sequence[str]) -> None:
    axes = list(next(iter(stats.values()))['axes']) if stats else []
    counts = ('runs', 'failed', 'failure_rate')
    with open(Path(out) / 'aggregate.csv', 'w', newline='') as handle:
        writer = csv.writer(handle, lineterminator='\n')
        writer.writerow(axes + list(counts) + [f'{m}_{s}' for m in metrics for s in STATISTICS])
        for group in stats.values():
            writer.writerow([cell(group['axes'][a]) for a in axes]
                            + [cell(group[c]) for c in counts]
                            + [cell(group[m][s]) for m in metrics for s in STATISTICS])


def _table(headings: Sequence[object], rows: Iterable[Iterable[object]]) -> str:
    def line(cells: Iterable[object]) -> str:
        return '| ' + ' | '.join(str(c).replace('|', '\\|') for c in cells) + ' |'
    lines = [line(headings), '|' + '---|' * len(headings)] + [line(row) for row in rows]
    return '\n'.join(lines) + '\n'


def _value(value: object) -> str:
    return format_value(value) if isinstance(value, float) or value is None else cell(value)


def write_report(out: PathLike, campaign: Campaign, records: Sequence[Mapping[str, Any]],
                 metrics: Sequence[str], command: str,
                 verification: Sequence[Mapping[str, Any]] = (),
                 timing: str | None = None) -> Path:
    """Write ``aggregate.csv``, the figures and ``report.md`` into ``out``.

    Parameters
    ----------
    out : Path
    campaign : cndsc_tools.campaigns.spec.Campaign
    records : list of dict
        The parsed rows of ``results.csv``.
    metrics : list of str
        The metric columns.
    command : str
        The command line, shown in the report.
    verification : list of dict
        The records of ``verification.csv``.
    timing : str, optional
        One sentence on the wall time.

    Returns
    -------
    Path
        ``out / 'report.md'``.
    """
    out = Path(out)
    axes = ['example', 'controller'] + [a for a in campaign.axes
                                        if a not in ('example', 'controller')]
    stats = aggregate(records, axes, metrics)
    _write_aggregate(out, stats, metrics)
    counts = {s: sum(r.get('status') == s for r in records) for s in STATUSES}
    text = [f'# Campaign: {campaign.source}\n', f'Command: `{command}`\n',
            f'{len(records)} rows: {counts["ok"]} ok, {counts["diverged"]} diverged, '
            + (f'{counts["violated"]} violated, ' if counts['violated'] else '')
            + f'{counts["failed"]} failed.' + (f' {timing}' if timing else '') + '\n',
            f'Base: `{cell(campaign.base)}`; grid: '
            + ', '.join(f'`{k}` ({len(v)} values)' for k, v in campaign.grid.items())
            + (f'; {len(campaign.seeds)} seeds.' if campaign.seeds else '.') + '\n',
            '## Metrics over seeds\n' if campaign.seeds else '## Metrics\n',
            'Per point: the completed runs (status ok) of all its runs, the failure rate (runs '
            'that diverged, violated their state bounds or failed otherwise, a watchdog\'s stop '
            'too; they are kept out of every statistic), then RMS e1 over the completed runs: '
            'mean ± std, median, the worst case (largest) and CVaR_α, the mean of the worst '
            '⌈α·n⌉ of the n completed runs (with 10 seeds CVaR0.1 is the worst case); then '
            'means of the other metrics, and the mean share of saturated steps with actuator '
            'limits. Every metric\'s statistics are in `aggregate.csv`.\n']
    point_axes = [a for a in axes if a != 'seed']
    saturation = any(group.get('saturation_fraction', {}).get('n') for group in stats.values())
    headings = point_axes + ['ok / runs', 'failure rate', 'RMS e1 mean ± std', 'median',
                             'worst', 'CVaR0.1', 'CVaR0.5'] + [
        f'{title} mean' for _m, title in HEADLINE[1:]] + (['saturated steps'] if saturation
                                                          else [])
    rows = []
    row: list[Any] | dict[str, Any]  # a table row here, a ratio row below
    for group in stats.values():
        rms = group['rms_e1']
        row = [cell(group['axes'][a]) for a in point_axes]
        row += [f'{rms["n"]} / {group["runs"]}', f'{100 * group["failure_rate"]:.0f} %',
                _value(rms['mean']) + ('' if rms['std'] is None else f' ± {rms["std"]:.3g}')]
        row += [_value(rms[s]) for s in ('median', 'worst', 'cvar10', 'cvar50')]
        row += [_value(group[m]['mean']) for m, _t in HEADLINE[1:]]
        if saturation:
            fraction = group['saturation_fraction']['mean']
            row.append('–' if fraction is None else f'{100 * fraction:.2f} %')
        rows.append(row)
    text.append(_table(headings, rows))
    ratios = ratio_rows(records, axes)
    if ratios:
        others = [a for a in axes if a not in ('controller', 'seed')]
        seeded = campaign.seeds is not None
        text += ['## DSC-PE / DSC-CLASSIC\n',
                 'Ratio of the means over each side\'s completed seeds' + (
                     ' (in brackets: min..max of the per-seed ratios, over the seeds both '
                     'completed)' if seeded else '') + '; lost: the seeds each side did not '
                 'complete (PE / CLASSIC).\n']
        table = []
        for row in ratios:
            cells = [_value(row['axes'][a]) for a in others]
            for metric, _title in RATIO_METRICS:
                span = row[f'{metric}_range']
                cells.append(_value(row[metric]) + (f' [{span[0]:.3g}..{span[1]:.3g}]'
                                                    if seeded and span else ''))
            cells.append(f'{row["lost"]["dsc_pe"]} / {row["lost"]["dsc_classic"]}')
            table.append(cells)
        text.append(_table(others + [t for _m, t in RATIO_METRICS] + ['lost'], table))
    swept = [a for a in campaign.axes if a not in ('controller', 'seed')]
    if swept:
        text.append('## Figures\n')
    for axis in swept:
        others = [a for a in swept if a != axis]
        name, hidden = _figure(out, records, axis, others)
        text.append(f'RMS e1 against `{axis}`, one line per controller'
                    + (', band: min..max over seeds' if campaign.seeds else '')
                    + (f' ({hidden} more panels not drawn)' if hidden else '')
                    + f':\n\n![{axis}]({name})\n')
    bad = [r for r in records if r.get('status') != 'ok']
    if bad:
        text.append('## Points that did not complete\n')
        text.append(_table(axes + ['status', 'error'], [
            [cell(r.get(a)) for a in axes] + [r['status'], r.get('error') or '']
            for r in bad]))
    text.append(_verification_text(verification))
    path = out / 'report.md'
    path.write_text('\n'.join(text))
    return path


def _verification_text(records: Sequence[Mapping[str, Any]]) -> str:
    if not records:
        return ''
    equal = sum(r.get('verdict') in ('equal', 'both failed') for r in records)
    lines = ['## Verified on the node graph\n',
             f'{len(records)} points, chosen by a hash of their id (the same ones on every '
             'call), re-run as full node graphs in lockstep and compared with the in-process '
             'loop of the same point, bit for bit: the recorded /control against u, '
             '/plant/state against x, every diagnostic, and the graph\'s metrics against the '
             f'in-process row. {equal} of {len(records)} agree.\n',
             _table(['point_id', 'point', 'graph', 'u', 'x', 'diagnostics', 'metrics',
                     'max |Δu|', 'verdict'],
                    [[r['point_id'], f'`{cell(r.get("point"))}`', r.get('graph_status'),
                      *(_yes(r.get(c)) for c in ('u_equal', 'x_equal', 'diagnostics_equal',
                                                 'metrics_equal')),
                      _value(r.get('max_abs_du')), r.get('verdict')] for r in records])]
    return '\n'.join(lines)


def _yes(value: bool | None) -> str:
    return {True: 'equal', False: 'differs', None: '–'}.get(value, str(value))

