"""Open-loop re-evaluation: a recorded run's /plant/state and /reference fed to a controller
node, its control and function estimates compared with the recorded ones.

Three child processes on a leased ROS domain (:mod:`cndsc_tools.supervision`): the recorder,
the controller, and the feeder (:mod:`cndsc_runtime.feeder_node`, in the plant's role), which
feeds the recorded steps in lockstep. Writes into ``out``: ``bag/`` (the fed inputs, the new
/control and /controller/diagnostics), ``comparison.md``, ``comparison.json``,
``comparison.png``, ``run_params.yaml`` and ``logs/``. No rclpy here.
"""

import datetime
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from cndsc_analysis.bag import OPTIONAL_TOPICS, BagError, Run, Stream, read_run
from cndsc_analysis.feed import Feed, load_feed
from cndsc_analysis.figures import plot_reevaluation
from cndsc_analysis.reports import (
    reevaluation_comparison,
    reevaluation_markdown,
    write_json,
)
from cndsc_analysis.run_dir import load_summary
from cndsc_core import topics
from cndsc_core.controllers import ControllerError
from cndsc_core.registry import resolve
from cndsc_tools.cli import command_line
from cndsc_tools.orchestration import NODE_MODULES
from cndsc_tools.output_dir import OutputDirError, check_output_dir, fresh_output_dir
from cndsc_tools.presets import PresetError, preset_path, read_params_file, write_params_file
from cndsc_tools.supervision import (
    Child,
    DomainLease,
    Events,
    ExperimentError,
    ros_environment,
    run_graph,
    supervise,
)

__all__ = ['MARKER', 'ReevaluationSpec', 'check_reevaluation',
           'run_reevaluation']

#: Written into every output directory; --overwrite replaces only directories that hold it.
MARKER = '.reevaluate'
#: The nodes' ``graph_roles``: the feeder plays plant and reference.
GRAPH_ROLES = list(topics.ROLES)
#: What the recorder writes: the fed inputs and the controller's outputs.
RECORDED = [topics.STATE.name, topics.REFERENCE.name, topics.CONTROL.name,
            topics.DIAGNOSTICS.name]


@dataclass
class ReevaluationSpec:
    """What to re-evaluate (the arguments of ``reevaluate.py``)."""

    bag: Path
    controller: str
    out: Path
    example: int | None = None
    params: list[Path] = field(default_factory=list)
    step_timeout: float = 5.0
    startup_timeout: float = 30.0
    overwrite: bool = False
    quiet: bool = False


def check_reevaluation(spec: ReevaluationSpec) -> tuple[Feed, Run, int]:
    """Check the arguments and read the source; returns ``(feed, run, example)``.

    Raises
    ------
    ExperimentError
        Exit code 2, one line naming the argument or file and what is wrong.
    """
    try:
        resolve(spec.controller)
    except ControllerError as error:
        raise ExperimentError(f'--controller: {error}', 2) from None
    try:
        check_output_dir(spec.out, spec.overwrite, MARKER)
    except OutputDirError as error:
        raise ExperimentError(str(error), 2) from None
    for path in spec.params:
        try:
            read_params_file(path)
        except PresetError as error:
            raise ExperimentError(f'--params: {error}', 2) from None
    try:
        feed = load_feed(spec.bag)
        run = read_run(feed.bag_dir, required=[n for n in RECORDED if n not in OPTIONAL_TOPICS])
    except BagError as error:
        raise ExperimentError(str(error), 2) from None
    example = spec.example
    summary = None
    for candidate in (feed.bag_dir, feed.bag_dir.parent):
        try:
            summary = load_summary(candidate)
        except BagError:
            summary = None
        if summary is not None:
            break
    if example is None:
        example = summary.get('example') if summary else None
        if example not in (1, 2, 3):
            raise ExperimentError(f'--example: required (no summary.json next to '
                                  f'{feed.bag_dir} names the example)', 2)
    try:
        preset_path('cndsc_controller', f'example{example}.yaml')
    except PresetError as error:
        raise ExperimentError(str(error), 2) from None
    return feed, run, example


def _commands(spec: ReevaluationSpec, feed: Feed, example: int,
              run_params: Path) -> list[tuple[str, str, list[str]]]:
    files = [preset_path('cndsc_controller', f'example{example}.yaml'), *spec.params,
             run_params]
    ros_args = [a for f in files for a in ('--params-file', str(f))]

    def command(module: str, *extra: str) -> list[str]:
        return [sys.executable, '-m', module, '--ros-args', *ros_args, *extra]
    name = resolve(spec.controller).name
    return [('recorder', 'recorder', command(NODE_MODULES['recorder'])),
            (name, 'controller', command(NODE_MODULES['controller'], '-r', f'__node:={name}')),
            ('feeder', 'plant', command('cndsc_runtime.feeder_node'))]


def run_reevaluation(spec: ReevaluationSpec, argv: Sequence[str], progress: TextIO = sys.stderr,
                     checked: tuple[Feed, Run, int] | None = None) -> dict[str, Any]:
    """Check, start the nodes, feed, stop, compare; returns the comparison dict.

    ``checked`` is what :func:`check_reevaluation` returned, if the caller has it.

    Raises
    ------
    ExperimentError
        Bad input (exit 2, nothing written), a node that failed (exit 1, ``out`` kept with
        the logs), SIGINT / SIGTERM (130 / 143).
    """
    feed, original, example = checked or check_reevaluation(spec)
    out = fresh_output_dir(spec.out, MARKER, 'written by reevaluate.py\n')
    (out / 'logs').mkdir()
    bag = out / 'bag'
    run_params = out / 'run_params.yaml'
    write_params_file(run_params, {
        resolve(spec.controller).name: {
            'rate': float(feed.rate), 'graph_roles': GRAPH_ROLES, 'mode': 'lockstep',
            'step_timeout': float(spec.step_timeout), 'controller': spec.controller,
            'order': original.order},
        'recorder': {'output': str(bag), 'graph_roles': GRAPH_ROLES, 'topics': RECORDED},
        'feeder': {'source': str(feed.bag_dir), 'graph_roles': GRAPH_ROLES,
                   'step_timeout': float(spec.step_timeout),
                   'start_timeout': float(spec.startup_timeout)},
    })
    steps = len(feed.stamps) - 1
    quiet = open(os.devnull, 'w') if spec.quiet else None

    def supervise_run(children: list[Child], events: Events) -> dict[str, Any]:
        return supervise(children, events, {name: steps + 1 for name in RECORDED},
                         quiet or progress, steps, steps / feed.rate)
    try:
        with DomainLease() as lease:
            result = run_graph(_commands(spec, feed, example, run_params),
                               ros_environment(lease.domain_id), out / 'logs', bag,
                               supervise_run)
    finally:
        if quiet is not None:
            quiet.close()
    try:
        new = read_run(bag, required=tuple(RECORDED))
    except BagError as error:
        raise ExperimentError(f'the re-evaluation finished but its bag is unreadable: {error}',
                              1) from None
    truth = original.streams.get(topics.TRUTH.name)
    comparison = reevaluation_comparison(original, new, truth)
    comparison['inputs_identical'] = all(
        _same(getattr(original, s), getattr(new, s)) for s in ('state', 'reference'))
    comparison['counts'] = {
        'fed': len(feed.stamps),
        'published': {name: c['published'] for name, c in result['topics'].items()},
        'recorded': {name: c['recorded'] for name, c in result['topics'].items()}}
    figure = plot_reevaluation(original, new, out / 'comparison.png', truth)
    wall = result['wall_time_s']
    info = {
        'command': command_line(argv),
        'cwd': os.getcwd(),
        'created': datetime.datetime.now().astimezone().isoformat(timespec='seconds'),
        'source_bag': str(feed.bag_dir),
        'bag': 'bag/',
        'example': example,
        'rate_hz': feed.rate,
        'steps': steps,
        'wall_time_s': wall,
        'steps_per_s': steps / wall if wall else None,
        'figure': figure.name,
    }
    comparison['info'] = info
    write_json(out / 'comparison.json', comparison)
    (out / 'comparison.md').write_text(reevaluation_markdown(comparison, info))
    if any(n != len(feed.stamps) for n in comparison['counts']['recorded'].values()):
        raise ExperimentError(f'the bag misses messages: {comparison["counts"]}', 1)
    return comparison


def _same(a: Stream, b: Stream) -> bool:
    return bool(np.array_equal(a.stamp_ns, b.stamp_ns) and np.array_equal(a.position, b.position)
                and np.array_equal(a.velocity, b.velocity))
