#!/usr/bin/env python3
"""Compare controllers (default DSC-PE, DSC-CLASSIC) on identical plant and reference parameters.

For each example every controller runs on the node graph (``run_experiment``: plant,
reference, controller and recorder processes, lockstep); only the controller node differs.
The controllers are the specs of --controllers (a built-in kind, an installed plugin's name,
PATH.py:CLASS or module:CLASS), then the external nodes of --controller-command NAME='CMD'
(two or more in all). Writes into DIR: ``ex{N}_{name}/`` per controller (its resolved
name; bag, summary.json, logs), ``report.md`` (the command, metrics side by side with the
ratios of the first controller to each other, e.g. PE / CLASSIC, the figures),
``metrics.json`` and ``ex{N}_*.png`` (all controllers overlaid).

With --shadow-compare, one run per example instead: the first of --controllers commands the
plant and the others run beside it as shadows on the same measurements (their commands
recorded, never applied; a later entry may be NAME=SPEC to run two of one kind). DIR then
holds ``ex{N}_shadow_compare/`` and a report of the active law's metrics beside each
shadow's |u_s − u_a| (RMS, max), its f̂ − f errors on the true trajectory and its weight
norms.

Exit codes: 0 done; 2 bad arguments, a bad controller spec or command, or two controllers
of the same name (one line on stderr, nothing written; a bad value only a node sees, in a
later run, keeps the finished runs); 1 a run failed
(the orchestrator's message on stderr; the run directories stay for their logs);
130 / 143 interrupted.
"""

import shutil
import sys
from pathlib import Path

from cndsc_analysis.metrics import kind_label, short_label
from cndsc_analysis.reports import AB_KINDS
from cndsc_core.plants import EXAMPLES
from cndsc_tools.cli import (
    COMPOSED_HELP,
    ArgumentParser,
    UsageError,
    add_disturbance_options,
    add_limit_options,
    add_live_options,
)
from cndsc_tools.comparison import REFERENCES, check_comparison, run_comparison
from cndsc_tools.supervision import ExperimentError

PROG = 'ab_compare.py'


def parse_arguments(argv=None):
    """Command-line arguments; UsageError on bad ones."""
    parser = ArgumentParser(prog=PROG, description=__doc__.split('\n\n')[0],
                     epilog='Example: ab_compare.py --example 1 --out runs/demo --overwrite')
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument('--example', type=int, choices=sorted(EXAMPLES),
                       help="the paper's example (plant and known g_i)")
    group.add_argument('--all', action='store_true', help='all three examples, one report')
    parser.add_argument('--controllers', nargs='+', default=list(AB_KINDS), metavar='SPEC',
                        help='two or more controller specs, the first the reference of the '
                        'ratios (default: dsc_pe dsc_classic)')
    parser.add_argument('--controller-command', action='append', default=[],
                        metavar="NAME='CMD ...'",
                        help='also run this command as the controller role (any node that '
                        'speaks the topic contract, docs/controllers.md), named NAME in the '
                        'report; repeat for more; they come after --controllers')
    parser.add_argument('--shadow-compare', action='store_true',
                        help='one run per example: the first of --controllers active, the '
                        'others its shadows (fed the same measurements, never applied)')
    parser.add_argument('--duration', type=float, default=20.0,
                        help='simulated time per run [s] (default 20)')
    parser.add_argument('--rate', type=float, default=1000.0, help='step rate [Hz] (default 1000)')
    parser.add_argument('--reference', default='sine', choices=REFERENCES,
                        help="reference preset (default sine: the paper's y_r = sin t)")
    parser.add_argument('--params', type=Path, nargs='+', default=[], metavar='FILE.yaml',
                        help='extra ROS parameter files, applied to every run after the presets')
    parser.add_argument('--step-timeout', type=float, default=5.0,
                        help='wall seconds a node waits for a message of the current step')
    parser.add_argument('--out', type=Path, required=True, help='output directory to create')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace an existing --out (only one written by this tool)')
    parser.add_argument('--composed', action='store_true', help=COMPOSED_HELP)
    add_disturbance_options(parser)
    add_limit_options(parser)
    add_live_options(parser, 'the recorder of each run in turn')
    args = parser.parse_args(argv)
    args.examples = sorted(EXAMPLES) if args.all else [args.example]
    return args


def shadow_line(ex):
    """'RMS e1 DSC-PE 1.234e-03 (active); DSC-CLASSIC (shadow): RMS |u − u_a| 12.3, ...'
    of one example of a shadow comparison."""
    names = list(ex['members'])
    active = ex['members'][names[0]]['metrics'].get('rms_e1')
    parts = [f'RMS e1 {kind_label(names[0])} '
             + ('–' if active is None else f'{active:.3e}') + ' (active)']
    for name in names[1:]:
        entry = ex['members'][name]
        diff = entry.get('u_diff_rms')
        parts.append(f'{kind_label(name)} (shadow): RMS |u − u_a| '
                     + ('–' if diff is None else f'{diff:.4g}')
                     + f', {entry.get("answered_steps")} steps answered')
    return '; '.join(parts)


def summary_line(ex):
    """'RMS e1 DSC-PE 1.234e-03, DSC-CLASSIC ... (PE / CLASSIC = 0.5, ...)' of one example."""
    if 'members' in ex:
        return shadow_line(ex)
    labels = {name: kind_label(name) for name in ex['runs']}
    first = short_label(next(iter(labels.values())))
    values = ', '.join(f'{label} {ex["runs"][name]["metrics"]["rms_e1"]:.3e}'
                       if ex['runs'][name]['metrics'].get('rms_e1') is not None else
                       f'{label} –' for name, label in labels.items())
    ratios = [f'{first} / {short_label(labels[name])} = {r["rms_e1"]:.3g}'
              for name, r in ex['ratios'].items() if r.get('rms_e1') is not None]
    return f'RMS e1 {values}' + (f' ({", ".join(ratios)})' if ratios else '')


def main(argv=None):
    """Entry point; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parse_arguments(argv)
        check_comparison(args)
    except (UsageError, ExperimentError) as error:
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return 2
    try:
        data = run_comparison(args, argv)
    except ExperimentError as error:
        finished = getattr(args, 'finished', [])
        kept = (f'; the finished runs are kept: {", ".join(str(p) for p in finished)}'
                if finished else '')
        print(f'{PROG}: {error}{kept}', file=sys.stderr)
        if error.exit_code == 2 and not finished:  # a bad parameter only a node could see
            shutil.rmtree(args.out, ignore_errors=True)
        return error.exit_code or 1
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130
    for number, ex in data['examples'].items():
        print(f'example {number}: {summary_line(ex)}')
    print(f'report: {args.out / "report.md"} ({data["wall_time_s"]:.1f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
