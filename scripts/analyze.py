#!/usr/bin/env python3
"""Metrics table and the paper's figures of one recorded run.

Reads ``RUN_DIR/bag`` (a rosbag2 MCAP directory) and, if present, ``RUN_DIR/summary.json``;
writes into ``--out``: ``metrics.json``, ``metrics.md`` (Markdown table), ``tracking.png``
(y vs y_r and e1), ``weight_norms.png`` (‖ŵ_i‖) and ``function_estimates.png`` (f_i vs f̂_i).
Any controller: a metric or figure its diagnostics do not allow (no ``w_norm{i}``,
``f_hat{i}``, ``e1``, or no /controller/diagnostics at all) is left out with a note, in
``metrics.md`` and one ``note:`` line each on stdout, and the exit code stays 0.
Outputs are moved into place only when all of them were made: on bad input nothing is
written, one line goes to stderr and the exit code is 2.
"""

import argparse
import sys
import time

from cndsc_analysis.bag import BagError
from cndsc_analysis.figures import FIGURES
from cndsc_analysis.metrics import format_value
from cndsc_analysis.run_dir import analyze_run_dir


def parse_args(argv=None):
    """Command-line arguments."""
    parser = argparse.ArgumentParser(
        description='Metrics (metrics.json, metrics.md) and figures (' + ', '.join(FIGURES)
        + ') of a recorded cndsc run.')
    parser.add_argument('run_dir', metavar='RUN_DIR',
                        help='run directory holding bag/ (and maybe summary.json), '
                             'or a rosbag2 directory')
    parser.add_argument('--out', required=True, metavar='DIR', help='output directory')
    return parser.parse_args(argv)


def main(argv=None):
    """Entry point; returns the exit code."""
    args = parse_args(argv)
    start = time.perf_counter()
    try:
        metrics = analyze_run_dir(args.run_dir, args.out)
    except BagError as exc:
        print(f'analyze.py: error: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        print(f'analyze.py: error: {exc}', file=sys.stderr)
        return 2
    print(f'{metrics["controller"] or "?"}: RMS e1 {format_value(metrics["rms_e1"])}, '
          f'max |e1| after 1 s {format_value(metrics["max_abs_e1_after_1s"])}, '
          f'{metrics["samples"]} samples; wrote {args.out} '
          f'in {time.perf_counter() - start:.2f} s')
    for note in metrics['notes']:
        print(f'note: {note}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
