#!/usr/bin/env python3
"""Real time beside a load: each (load, layout, rate) runs N real-time runs of example 1
with DSC-PE beside its load, after measuring the wake-up floor beside the same load, and
prints one table (cndsc_bench.load_harness). Nothing is asserted.
"""

import argparse
import sys
import tempfile
from pathlib import Path

from cndsc_bench.load_harness import LOADS, Load, harness_rows, harness_table

from cndsc_tools.experiment import ExperimentSpec
from cndsc_tools.inprocess import run_inprocess


def parse_arguments(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--loads', default=','.join(LOADS),
                        help=f'comma-separated: none, busyN, lockstep (default {",".join(LOADS)})')
    parser.add_argument('--layouts', default='separate,composed',
                        help='comma-separated: separate, composed (default both)')
    parser.add_argument('--rates', default='1000,500', help='comma-separated rates [Hz]')
    parser.add_argument('--runs', type=int, default=5, help='runs per row (default 5)')
    parser.add_argument('--duration', type=float, default=10.0, help='sim time of a run [s]')
    parser.add_argument('--rows', type=Path, default=None,
                        help='also write every run\'s row to this JSON-lines file')
    args = parser.parse_args(argv)
    try:
        args.loads = args.loads.split(',')
        for load in args.loads:
            Load(load)
        args.layouts = args.layouts.split(',')
        if set(args.layouts) - {'separate', 'composed'}:
            raise ValueError(f'layouts: {args.layouts} has more than separate, composed')
        args.rates = [float(rate) for rate in args.rates.split(',')]
        if args.runs < 1 or args.duration <= 0:
            raise ValueError('runs: at least 1, duration: > 0')
    except ValueError as error:
        parser.error(str(error))
    return args


def main(argv=None):
    args = parse_arguments(argv)
    lockstep_rms = {rate: run_inprocess(ExperimentSpec(
        example=1, controller='dsc_pe', duration=args.duration, rate=rate,
        out=Path('unused'))).metrics['rms_e1'] for rate in args.rates}
    with tempfile.TemporaryDirectory() as scratch:
        progress = open(args.rows, 'w') if args.rows else None
        try:
            rows = harness_rows(args.loads, args.layouts, args.rates, args.runs,
                                args.duration, Path(scratch), progress)
        finally:
            if progress:
                progress.close()
    print(harness_table(rows, lockstep_rms))
    print('\nfloor: the share of a lone thread\'s wake-ups (at the runs\' priority) more than '
          'half a period late, beside the same load; stale = 1 - fresh control ratio; '
          'RMS e1 / lockstep: completed runs against the in-process (= lockstep) loop')
    return 0


if __name__ == '__main__':
    sys.exit(main())
