"""Comparison of two or more controllers (default DSC-PE and DSC-CLASSIC) on identical plant
and reference parameters.

For each example every controller runs on the node graph (:func:`run_experiment`), only the
controller node differs. Writes into ``out``: ``ex{N}_{name}/`` per controller (its resolved
name; bag, summary.json, logs), ``report.md`` (the command, metrics side by side with the
ratios of the first controller to each other, e.g. PE / CLASSIC, the figures),
``metrics.json`` and ``ex{N}_*.png`` (all controllers overlaid).

A *shadow comparison* (``--shadow-compare``) runs one run per example instead, the first
controller active and the others its shadows (:mod:`cndsc_core.switching`): every
controller meets the same measurements, the active one's trajectory. Its ``report.md`` puts
the active law's metrics beside each shadow's own |u_s − u_a|, f̂_i − f_i and ‖ŵ_i‖
(:func:`~cndsc_analysis.reports.shadow_report_markdown`). No rclpy here.
"""

import argparse
import datetime
import os
import re
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, TextIO

from cndsc_analysis.bag import BagError, Run, read_run
from cndsc_analysis.figures import write_figures
from cndsc_analysis.members import member_run
from cndsc_analysis.metrics import compute_metrics, kind_label, member_metrics
from cndsc_analysis.reports import (
    ab_report_markdown,
    comparison_ratios,
    input_checks,
    shadow_columns,
    shadow_report_markdown,
    write_json,
)
from cndsc_core.controllers import ControllerError
from cndsc_core.registry import resolve
from cndsc_core.schema import REFERENCE_PARAMETERS
from cndsc_tools.cli import command_line, disturbance_fields, limit_fields, live_fields
from cndsc_tools.experiment import ExperimentSpec, ResolvedRun, check_controller_command
from cndsc_tools.orchestration import run_experiment
from cndsc_tools.output_dir import OutputDirError, check_output_dir, fresh_output_dir
from cndsc_tools.supervision import ExperimentError

__all__ = ['MARKER', 'REFERENCES', 'SHADOW_RUN', 'check_comparison', 'controller_names',
           'spec_for', 'shadow_spec_for', 'shadow_members', 'shadow_example', 'run_comparison']

PROG = 'ab_compare.py'
#: Marks a directory this tool wrote (``--overwrite`` replaces only such directories).
MARKER = '.ab_compare'
#: The reference presets (the reference kinds).
REFERENCES = REFERENCE_PARAMETERS['kind'].choices
#: The name given to an external controller command (it names its run directory), or to a
#: shadow of a shadow comparison.
COMMAND_NAME = re.compile(r'[A-Za-z][A-Za-z0-9_]*')
#: The run directory of an example's shadow comparison: ``ex{N}_`` + this.
SHADOW_RUN = 'shadow_compare'


def check_comparison(args: argparse.Namespace) -> None:
    """Everything that can be checked before a run starts: each run is resolved here, once
    (``args.runs``: (example, name) → :class:`~cndsc_tools.experiment.ResolvedRun`).

    Raises
    ------
    ExperimentError
        Exit code 2, one line naming the argument.
    """
    shadow = getattr(args, 'shadow_compare', False)
    if shadow and args.controller_command:
        raise ExperimentError('--shadow-compare: an external --controller-command cannot run '
                              'as a shadow (it is not a lifecycle node); give its law as a '
                              'spec in --controllers', 2)
    args.controller_names = controller_names(args.controllers, args.controller_command,
                                             named=shadow)
    try:
        check_output_dir(args.out, args.overwrite, MARKER)
    except OutputDirError as error:
        raise ExperimentError(str(error), 2) from None
    if shadow:
        args.runs = {(example, SHADOW_RUN): shadow_spec_for(args, example).resolve()
                     for example in args.examples}
        return
    args.runs = {(example, name): spec_for(args, example, name).resolve()
                 for example in args.examples for name in args.controller_names}


def controller_names(specs: Iterable[str], commands: Iterable[str] = (), named: bool = False
                     ) -> dict[str, tuple[str | None, str | None]]:
    """The name of each controller, in order: the resolved name of each spec, then the name
    given to each external command.

    Parameters
    ----------
    specs : list of str
        Controller specs (``--controllers``).
    commands : list of str
        ``NAME=CMD ...`` entries (``--controller-command``).
    named : bool
        A spec after the first may be ``NAME=SPEC`` (a shadow comparison's shadows: NAME
        tells two of one kind apart).

    Returns
    -------
    dict
        Name → (spec, None) or (None, command), in column order.

    Raises
    ------
    ExperimentError
        Exit code 2, one line naming the spec or command: one that does not resolve, a
        command not found, or two controllers of the same name (their run directories
        would collide).
    """
    names: dict[str, tuple[str | None, str | None]] = {}

    def add(name: str, given: str, entry: tuple[str | None, str | None]) -> None:
        if name in names:
            raise ExperimentError(f'{option}: {name} is the name of two controllers '
                                  f'({names[name][0] or names[name][1]} and {given}); give '
                                  'each its own', 2)
        names[name] = entry

    option = '--controllers'
    for position, given in enumerate(specs):
        name, equals, spec = given.rpartition('=')
        if equals and not (named and position):
            raise ExperimentError(f'--controllers: {given}: NAME=SPEC names a shadow, only with '
                                  '--shadow-compare and not the first (the active controller '
                                  'is named by its spec)', 2)
        if equals and not COMMAND_NAME.fullmatch(name):
            raise ExperimentError(f'--controllers: {given}: NAME must be a letter, then letters, '
                                  'digits or _', 2)
        try:
            add(name or resolve(spec).name, given, (spec, None))
        except ControllerError as error:
            raise ExperimentError(f'--controllers: {error}', 2) from None
    option = '--controller-command'
    for given in commands:
        name, equals, command = given.partition('=')
        if not equals or not COMMAND_NAME.fullmatch(name):
            raise ExperimentError(f"--controller-command: expected NAME='CMD ...' with NAME "
                                  f"a letter, then letters, digits or _ (got {given!r})", 2)
        check_controller_command(command, None)
        add(name, given, (None, command))
    if len(names) < 2:
        raise ExperimentError(f'--controllers, --controller-command: give two or more '
                              f'controllers (got {len(names)})', 2)
    return names


def spec_for(args: argparse.Namespace, example: int, name: str) -> ExperimentSpec:
    """The ExperimentSpec of one run: everything but the controller is shared.

    ``name`` is a key of ``args.controller_names`` (from :func:`check_comparison`); it names
    the run directory ``ex{example}_{name}``.
    """
    controller, command = args.controller_names[name]
    return ExperimentSpec(example=example, controller=controller, controller_command=command,
                          duration=args.duration, out=args.out / f'ex{example}_{name}',
                          rate=args.rate, mode='lockstep', params=list(args.params),
                          overwrite=True, reference=args.reference,
                          step_timeout=args.step_timeout,
                          sibling_controllers=tuple(args.controller_names),
                          composed=args.composed, **disturbance_fields(args),
                          **limit_fields(args), **live_fields(args))


def shadow_spec_for(args: argparse.Namespace, example: int) -> ExperimentSpec:
    """The ExperimentSpec of an example's shadow comparison: the first controller of
    ``args.controller_names`` active, the others its shadows (``NAME=SPEC`` each), in
    ``ex{example}_shadow_compare``."""
    (_active, (controller, _)), *others = args.controller_names.items()
    return ExperimentSpec(example=example, controller=controller,
                          shadows=tuple(f'{name}={spec}' for name, (spec, _) in others),
                          duration=args.duration, out=args.out / f'ex{example}_{SHADOW_RUN}',
                          rate=args.rate, mode='lockstep', params=list(args.params),
                          overwrite=True, reference=args.reference,
                          step_timeout=args.step_timeout, composed=args.composed,
                          **disturbance_fields(args), **limit_fields(args),
                          **live_fields(args))


def disturbance_settings(args: argparse.Namespace) -> dict[str, Any]:
    """metrics.json's ``disturbances``: ``active`` and, when on, the plant's parameters (the
    same for every run: each run's spec takes them from ``args``)."""
    disturbances = next(iter(args.runs.values())).disturbances
    return {'active': disturbances.active,
            **(disturbances.parameters() if disturbances.active else {})}


def run_comparison(args: argparse.Namespace, argv: Sequence[str],
                   progress: TextIO = sys.stderr) -> dict[str, Any]:
    """Run every controller per example, then write report.md, metrics.json and figures.

    ``args`` holds ``controllers`` (specs), ``controller_command`` (``NAME=CMD`` entries),
    ``controller_names`` (name → (spec, command), from :func:`check_comparison`),
    ``examples``, ``duration``, ``rate``, ``reference``, ``params``,
    ``step_timeout``, ``out``, ``overwrite`` and ``composed`` (the script's arguments).

    Returns
    -------
    dict
        The ``metrics.json`` data.
    """
    started = time.monotonic()
    args.finished = []  # run directories complete so far: never removed after a later failure
    out = fresh_output_dir(args.out, MARKER, f'written by {PROG}\n')
    shadow = getattr(args, 'shadow_compare', False)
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
        'controllers': list(args.controller_names),
        'controller_specs': list(args.controllers),
        'controller_commands': {name: command for name, (_, command)
                                in args.controller_names.items() if command is not None},
        'disturbances': disturbance_settings(args),
        **({'comparison': 'shadow'} if shadow else {}),
        'examples': {},
    }
    for example in args.examples:
        if shadow:
            data['examples'][str(example)] = shadow_example(args, example, out, progress)
            continue
        runs: dict[str, Run]
        entry: dict[str, Any]
        runs, entry = {}, {'presets': None, 'runs': {}}
        for kind in args.controller_names:
            resolved_run = args.runs[(example, kind)]
            entry['presets'] = [str(p.path) for p in resolved_run.presets]
            spec = resolved_run.spec
            print(f'{PROG}: example {example}, {kind}: {args.duration:g} s at {args.rate:g} Hz '
                  f'→ {spec.out}', file=progress, flush=True)
            summary = run_experiment(resolved_run, progress=progress)
            args.finished.append(spec.out)
            run = _analysed(Path(spec.out))
            try:
                metrics = compute_metrics(run)
            except BagError as error:
                raise ExperimentError(f'{spec.out}: the run finished but its bag cannot be '
                                      f'analysed: {error}', 1) from None
            runs[kind] = run
            entry['runs'][kind] = {'dir': spec.out.name, 'summary': summary, 'metrics': metrics}
        entry['ratios'] = comparison_ratios({k: r['metrics'] for k, r in entry['runs'].items()})
        entry['checks'] = input_checks(*runs.values(), names=list(runs))
        notes: list[str] = []
        figures = write_figures(list(runs.values()), out, labels=[kind_label(k) for k in runs],
                                prefix=f'ex{example}_', notes=notes)
        entry['figures'] = [p.name for p in figures]
        if notes:
            entry['figure_notes'] = notes
        data['examples'][str(example)] = entry
    data['wall_time_s'] = time.monotonic() - started
    write_json(out / 'metrics.json', data)
    report = shadow_report_markdown if shadow else ab_report_markdown
    (out / 'report.md').write_text(report(data, out))
    return data


def _analysed(run_dir: Path) -> Run:
    """The bag of a finished run; ExperimentError (exit 1) if it cannot be analysed."""
    try:
        return read_run(run_dir / 'bag')
    except BagError as error:
        raise ExperimentError(f'{run_dir}: the run finished but its bag cannot be '
                              f'analysed: {error}', 1) from None


def shadow_members(run: Run, resolved_run: ResolvedRun) -> dict[str, dict[str, Any]]:
    """Each controller of a shadow comparison's run, the active one first: its ``role`` and
    ``spec``, :func:`~cndsc_analysis.metrics.member_metrics` (steps answered, |u − u
    applied|) and ``metrics``, its column of the report
    (:func:`~cndsc_analysis.reports.shadow_columns`: the active one's metrics of the run as
    it saw it, a shadow's own estimator and command; empty for one that answered nothing).
    """
    assert resolved_run.roster is not None
    names = resolved_run.roster.names
    seen = {}
    for position, name in enumerate(names):
        try:
            seen[name] = compute_metrics(member_run(run, name, own_control=position > 0))
        except (KeyError, BagError):  # it answered no step
            seen[name] = {'controller': name, 'order': run.order, 'omitted': {}, 'notes': []}
    columns = shadow_columns(seen[names[0]], {name: seen[name] for name in names[1:]})
    return {name: {'role': resolved_run.roster.role(name),
                   'spec': resolved_run.members[name].spec,
                   **member_metrics(run, name), 'metrics': column}
            for name, column in zip(names, columns, strict=True)}


def shadow_example(args: argparse.Namespace, example: int, out: Path,
                   progress: TextIO) -> dict[str, Any]:
    """Run one example's shadow comparison; its entry of ``metrics.json``: ``presets``,
    ``dir``, ``summary``, ``active``, ``members`` (:func:`shadow_members`), ``ratios`` (the
    active one's column to each shadow's), ``figures`` and ``figure_notes``."""
    resolved_run = args.runs[(example, SHADOW_RUN)]
    spec = resolved_run.spec
    names = list(args.controller_names)
    print(f'{PROG}: example {example}, {names[0]} active, shadows {", ".join(names[1:])}: '
          f'{args.duration:g} s at {args.rate:g} Hz → {spec.out}', file=progress, flush=True)
    summary = run_experiment(resolved_run, progress=progress)
    args.finished.append(spec.out)
    run = _analysed(Path(spec.out))
    entry: dict[str, Any] = {'presets': [str(p.path) for p in resolved_run.presets],
                             'dir': Path(spec.out).name, 'summary': summary,
                             'active': names[0]}
    entry['members'] = shadow_members(run, resolved_run)
    entry['ratios'] = comparison_ratios({name: member['metrics']
                                         for name, member in entry['members'].items()})
    notes: list[str] = []
    figures = write_figures(run, out, labels=[kind_label(names[0])], prefix=f'ex{example}_',
                            notes=notes)
    entry['figures'] = [p.name for p in figures]
    if notes:
        entry['figure_notes'] = notes
    return entry
