#!/usr/bin/env python3
"""A/B comparison of DSC-PE and DSC-CLASSIC on identical plant and reference parameters.

For each example both controllers run on the node graph (``run_experiment``: plant,
reference, controller and recorder processes, lockstep); only the controller node differs.
Writes into DIR: ``ex{N}_dsc_pe/`` and ``ex{N}_dsc_classic/`` (bag, summary.json, logs),
``report.md`` (the command, metrics side by side with PE / CLASSIC ratios, the figures),
``metrics.json`` and ``ex{N}_*.png`` (both controllers overlaid).

Exit codes: 0 done; 2 bad arguments (one line on stderr, nothing written); 1 a run failed
(the orchestrator's message on stderr; the run directories stay for their logs);
130 / 143 interrupted.
"""

import shutil
import sys
from pathlib import Path

from cndsc_analysis.reports import AB_KINDS
from cndsc_tools.cli import ArgumentParser, UsageError
from cndsc_tools.comparison import REFERENCES, check_comparison, run_comparison
from cndsc_tools.supervision import ExperimentError

PROG = 'ab_compare.py'


def parse_arguments(argv=None):
    """Command-line arguments; UsageError on bad ones."""
    parser = ArgumentParser(prog=PROG, description=__doc__.split('\n\n')[0],
                     epilog='Example: ab_compare.py --example 1 --out runs/demo --overwrite')
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument('--example', type=int, choices=[1, 2, 3],
                       help="the paper's example (plant and known g_i)")
    group.add_argument('--all', action='store_true', help='all three examples, one report')
    parser.add_argument('--duration', type=float, default=20.0,
                        help='simulated time per run [s] (default 20)')
    parser.add_argument('--rate', type=float, default=1000.0, help='step rate [Hz] (default 1000)')
    parser.add_argument('--reference', default='sine', choices=REFERENCES,
                        help="reference preset (default sine: the paper's y_r = sin t)")
    parser.add_argument('--params', type=Path, nargs='+', default=[], metavar='FILE.yaml',
                        help='extra ROS parameter files, applied to both runs after the presets')
    parser.add_argument('--step-timeout', type=float, default=5.0,
                        help='wall seconds a node waits for a message of the current step')
    parser.add_argument('--out', type=Path, required=True, help='output directory to create')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace an existing --out (only one written by this tool)')
    args = parser.parse_args(argv)
    args.examples = [1, 2, 3] if args.all else [args.example]
    return args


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
        print(f'{PROG}: {error}', file=sys.stderr)
        if error.exit_code == 2:  # a bad parameter only a node could see: leave nothing
            shutil.rmtree(args.out, ignore_errors=True)
        return error.exit_code or 1
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted', file=sys.stderr)
        return 130
    for number, ex in data['examples'].items():
        pe, classic = (ex['runs'][k]['metrics'] for k in AB_KINDS)
        r = ex['ratios']['rms_e1']
        print(f'example {number}: RMS e1 DSC-PE {pe["rms_e1"]:.3e}, DSC-CLASSIC '
              f'{classic["rms_e1"]:.3e} (PE / CLASSIC = {r:.3g})' if r is not None else
              f'example {number}: RMS e1 DSC-PE {pe["rms_e1"]:.3e}, DSC-CLASSIC '
              f'{classic["rms_e1"]:.3e}')
    print(f'report: {args.out / "report.md"} ({data["wall_time_s"]:.1f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
