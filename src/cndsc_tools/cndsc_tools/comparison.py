"""A/B comparison of DSC-PE and DSC-CLASSIC on identical plant and reference parameters.

For each example both controllers run on the node graph (:func:`run_experiment`), only the
controller node differs. Writes into ``out``: ``ex{N}_dsc_pe/`` and ``ex{N}_dsc_classic/``
(bag, summary.json, logs), ``report.md`` (the command, metrics side by side with PE /
CLASSIC ratios, the figures), ``metrics.json`` and ``ex{N}_*.png`` (both controllers
overlaid). No rclpy here.
"""

import datetime
import os
import sys
import time

from cndsc_analysis.bag import BagError, read_run
from cndsc_analysis.figures import write_figures
from cndsc_analysis.metrics import compute_metrics
from cndsc_analysis.reports import (
    AB_KINDS,
    ab_report_markdown,
    input_checks,
    metric_ratios,
    write_json,
)
from cndsc_tools.cli import command_line
from cndsc_tools.orchestration import (
    ExperimentSpec,
    check_step_timeout,
    check_time_grid,
    run_experiment,
)
from cndsc_tools.output_dir import OutputDirError, check_output_dir, fresh_output_dir
from cndsc_tools.presets import PresetError, check_params_file, example_presets
from cndsc_tools.supervision import ExperimentError

__all__ = ['MARKER', 'REFERENCES', 'check_comparison', 'spec_for', 'run_comparison']

PROG = 'ab_compare.py'
#: Marks a directory this tool wrote (``--overwrite`` replaces only such directories).
MARKER = '.ab_compare'
REFERENCES = ('sine', 'sum_of_sines', 'filtered_step')


def check_comparison(args):
    """Everything that can be checked before a run starts.

    Raises
    ------
    ExperimentError
        Exit code 2, one line naming the argument.
    """
    check_time_grid(args.duration, args.rate)
    check_step_timeout(args.step_timeout)
    for path in args.params:
        try:
            check_params_file(path)
        except PresetError as error:
            raise ExperimentError(f'--params: {error}', 2) from None
    for example in args.examples:
        try:
            example_presets(example, args.reference)
        except PresetError as error:
            raise ExperimentError(str(error), 2) from None
    try:
        check_output_dir(args.out, args.overwrite, MARKER)
    except OutputDirError as error:
        raise ExperimentError(str(error), 2) from None


def spec_for(args, example, kind):
    """The ExperimentSpec of one run: everything but the controller is shared."""
    return ExperimentSpec(example=example, controller=kind, duration=args.duration,
                          out=args.out / f'ex{example}_{kind}', rate=args.rate,
                          mode='lockstep', params=list(args.params), overwrite=True,
                          reference=args.reference, step_timeout=args.step_timeout)


def run_comparison(args, argv, progress=sys.stderr):
    """Run both controllers per example, then write report.md, metrics.json and figures.

    ``args`` holds ``examples``, ``duration``, ``rate``, ``reference``, ``params``,
    ``step_timeout``, ``out`` and ``overwrite`` (the script's arguments).

    Returns
    -------
    dict
        The ``metrics.json`` data.
    """
    started = time.monotonic()
    out = fresh_output_dir(args.out, MARKER, f'written by {PROG}\n')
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
