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

import argparse
import datetime
import math
import os
import shlex
import shutil
import sys
import time
from pathlib import Path

from cndsc_analysis.analysis import compute_metrics, write_figures
from cndsc_analysis.bag import BagError, read_run
from cndsc_analysis.reports import (
    AB_KINDS,
    ab_report_markdown,
    input_checks,
    metric_ratios,
    write_json,
)
from cndsc_core.timebase import period_ns
from cndsc_tools.orchestration import ExperimentError, ExperimentSpec, run_experiment
from cndsc_tools.output_dir import OutputDirError, check_output_dir
from cndsc_tools.presets import PresetError, check_params_file, example_presets

PROG = 'ab_compare.py'
#: Marks a directory this tool wrote (``--overwrite`` replaces only such directories).
MARKER = '.ab_compare'
REFERENCES = ('sine', 'sum_of_sines', 'filtered_step')


class UsageError(Exception):
    """A bad argument: one line, exit 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(message)


def parse_arguments(argv=None):
    """Command-line arguments; UsageError on bad ones."""
    parser = _Parser(prog=PROG, description=__doc__.split('\n\n')[0],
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
    check_arguments(args)
    return args


def check_arguments(args):
    """Everything that can be checked before a run starts; UsageError names the argument."""
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError(f'--duration: must be a finite number > 0 s (got {args.duration})')
    if not math.isfinite(args.rate):
        raise UsageError(f'--rate: must be finite (got {args.rate})')
    try:
        period = period_ns(args.rate, '--rate')
    except ValueError as error:
        raise UsageError(str(error)) from None
    steps = args.duration * 1e9 / period
    if abs(steps - round(steps)) > 1e-6:
        raise UsageError(f'--duration: {args.duration} s is not a whole number of steps at '
                         f'{args.rate} Hz')
    if not (math.isfinite(args.step_timeout) and 0.01 <= args.step_timeout <= 3600):
        raise UsageError(f'--step-timeout: must be 0.01..3600 s (got {args.step_timeout})')
    for path in args.params:
        try:
            check_params_file(path)
        except PresetError as error:
            raise UsageError(f'--params: {error}') from None
    for example in args.examples:
        try:
            example_presets(example, args.reference)
        except PresetError as error:
            raise UsageError(str(error)) from None
    try:
        check_output_dir(args.out, args.overwrite, MARKER)
    except OutputDirError as error:
        raise UsageError(str(error)) from None


def spec_for(args, example, kind):
    """The ExperimentSpec of one run: everything but the controller is shared."""
    return ExperimentSpec(example=example, controller=kind, duration=args.duration,
                          out=args.out / f'ex{example}_{kind}', rate=args.rate,
                          mode='lockstep', params=list(args.params), overwrite=True,
                          reference=args.reference, step_timeout=args.step_timeout)


def command_line(argv):
    """The exact command, shell-quoted."""
    return shlex.join([os.path.relpath(sys.executable), sys.argv[0], *argv])


def run_comparison(args, argv, progress=sys.stderr):
    """Run both controllers per example, then write report.md, metrics.json and figures.

    Returns
    -------
    dict
        The ``metrics.json`` data.
    """
    started = time.monotonic()
    out = args.out
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    (out / MARKER).write_text(f'written by {PROG}\n')
    data = {
        'tool': PROG,
        'command': command_line(argv),
        'cwd': os.getcwd(),
        'created': datetime.datetime.now().astimezone().isoformat(timespec='seconds'),
        'duration_s': float(args.duration),
        'rate_hz': float(args.rate),
        'mode': 'lockstep',
        'reference': args.reference,
        'params': [str(p) for p in args.params],
        'examples': {},
    }
    for example in args.examples:
        runs, entry = {}, {'presets': [str(p) for p in example_presets(example, args.reference)],
                           'runs': {}}
        for kind in AB_KINDS:
            spec = spec_for(args, example, kind)
            print(f'{PROG}: example {example}, {kind}: {args.duration:g} s at {args.rate:g} Hz '
                  f'→ {spec.out}', file=progress, flush=True)
            summary = run_experiment(spec, progress=progress)
            try:
                run = read_run(spec.out / 'bag')
                metrics = compute_metrics(run)
            except BagError as error:
                raise ExperimentError(f'{spec.out}: the run finished but its bag cannot be '
                                      f'analysed: {error}', 1) from None
            runs[kind] = run
            entry['runs'][kind] = {'dir': spec.out.name, 'summary': summary, 'metrics': metrics}
        entry['ratios'] = metric_ratios(entry['runs']['dsc_pe']['metrics'],
                                        entry['runs']['dsc_classic']['metrics'])
        entry['checks'] = input_checks(runs['dsc_pe'], runs['dsc_classic'])
        figures = write_figures([runs[k] for k in AB_KINDS], out, prefix=f'ex{example}_')
        entry['figures'] = [p.name for p in figures]
        data['examples'][str(example)] = entry
    data['wall_time_s'] = time.monotonic() - started
    write_json(out / 'metrics.json', data)
    (out / 'report.md').write_text(ab_report_markdown(data, out))
    return data


def main(argv=None):
    """Entry point; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parse_arguments(argv)
    except UsageError as error:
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
