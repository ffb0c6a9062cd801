#!/usr/bin/env python3
"""Open-loop re-evaluation: feed a recorded run's /plant/state and /reference to a controller
node and compare its control and function estimates with the recorded ones.

A recorder, the controller (``--controller``) and a feeder node run as child processes on a
leased ROS domain; the feeder stands in for plant and reference and feeds the recorded steps
in lockstep (step k, then wait for the /control of t_k): deterministic, no timing dependence.

Writes into DIR: ``bag/`` (the fed /plant/state and /reference, the new /control and
/controller/diagnostics), ``comparison.md``, ``comparison.json``, ``comparison.png``,
``run_params.yaml`` and ``logs/``. Re-evaluating a DSC-PE bag with ``dsc_pe`` reproduces the
recorded /control exactly; ``dsc_classic`` shows what the baseline would have commanded
on the same trajectory.

Exit codes: 0 done; 2 bad input (one line on stderr, nothing written); 1 a node failed or
a step timed out (DIR stays, with the node logs); 130 / 143 interrupted.
"""

import math
import sys
from pathlib import Path

from cndsc_core.plants import EXAMPLES
from cndsc_tools.cli import ArgumentParser, UsageError
from cndsc_tools.reevaluation import (
    ReevaluationSpec,
    check_reevaluation,
    run_reevaluation,
)
from cndsc_tools.supervision import ExperimentError

PROG = 'reevaluate.py'


def parse_arguments(argv=None):
    """Command-line arguments as a ReevaluationSpec; UsageError on bad ones."""
    parser = ArgumentParser(prog=PROG, description=__doc__.split('\n\n')[0],
                     epilog='Example: reevaluate.py runs/demo/ex1_dsc_pe --controller '
                            'dsc_classic --out runs/reeval_classic')
    parser.add_argument('bag', type=Path, metavar='BAG',
                        help='recorded rosbag2 directory (or a run directory holding bag/)')
    parser.add_argument('--controller', required=True, metavar='SPEC',
                        help='controller to re-evaluate: dsc_pe, dsc_classic, an installed '
                             "plugin's name, PATH.py:CLASS or module:CLASS")
    parser.add_argument('--out', type=Path, required=True, help='output directory to create')
    parser.add_argument('--example', type=int, choices=sorted(EXAMPLES),
                        help="the paper's example whose controller preset and known g_i to use "
                             '(default: from summary.json next to the bag)')
    parser.add_argument('--params', type=Path, nargs='+', default=[], metavar='FILE.yaml',
                        help='extra ROS parameter files for the controller, after the preset')
    parser.add_argument('--step-timeout', type=float, default=5.0,
                        help='wall seconds to wait for the control of one step (default 5)')
    parser.add_argument('--startup-timeout', type=float, default=30.0,
                        help='wall seconds to wait for the nodes to be ready (default 30)')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace an existing --out (only one written by this tool)')
    parser.add_argument('--quiet', action='store_true', help='no progress lines')
    args = parser.parse_args(argv)
    for name in ('step_timeout', 'startup_timeout'):
        value = getattr(args, name)
        if not (math.isfinite(value) and 0.01 <= value <= 3600):
            raise UsageError(f'--{name.replace("_", "-")}: must be 0.01..3600 s (got {value})')
    return ReevaluationSpec(**vars(args))


def main(argv=None):
    """Entry point; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        spec = parse_arguments(argv)
        checked = check_reevaluation(spec)
    except UsageError as error:
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return 2
    except ExperimentError as error:
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return error.exit_code
    try:
        comparison = run_reevaluation(spec, argv, checked=checked)
    except ExperimentError as error:
        print(f'{PROG}: {error}', file=sys.stderr)
        return error.exit_code or 1
    u = comparison['u']
    print(f'{comparison["reevaluated_controller"]} on the {comparison["original_controller"]} '
          f'trajectory of {checked[0].bag_dir}: {comparison["steps_compared"]} controls '
          f'compared, RMS(u − u_original) = {u["rms_diff"]:.3e}, max |u − u_original| = '
          f'{u["max_abs_diff"]:.3e}; {spec.out / "comparison.md"} '
          f'({comparison["info"]["wall_time_s"]:.1f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
