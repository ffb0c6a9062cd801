"""One experiment in-process: the node graph's computation without the nodes.

:func:`run_inprocess` takes the :class:`~cndsc_tools.experiment.ExperimentSpec` of a graph
run and runs the same closed loop in this process with :func:`cndsc_core.simulate.
simulate_sampled`. It merges the parameter files the graph run gives its nodes (the presets,
the ``--params`` files, the run's own sections) as rcl does (per node section, a later file
wins per parameter), checks each value as the nodes' declarations do (rclpy's type rule, the
ranges), and builds plant, reference and controller as the nodes build them. In lockstep the
graph's /control then equals this loop's u bit for bit.

:func:`loop_run` presents a :class:`~cndsc_core.simulate.LoopResult` as the
:class:`~cndsc_analysis.bag.Run` its bag would be, so :func:`cndsc_analysis.metrics.
compute_metrics` gives an in-process run the metrics of a recorded one, from the same
definitions. No rclpy import.
"""

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cndsc_analysis.bag import Run, Stream
from cndsc_analysis.metrics import compute_metrics
from cndsc_core import registry, topics
from cndsc_core.builders import plant_from_parameters, reference_from_parameters
from cndsc_core.checks import ParameterError
from cndsc_core.controllers import SampledController
from cndsc_core.plants import StrictFeedbackPlant
from cndsc_core.reference import Reference, StepChange
from cndsc_core.registry import ControllerSpec
from cndsc_core.schema import IMPLICIT_PARAMETERS, Parameter, node_table
from cndsc_core.simulate import LoopResult, simulate_sampled
from cndsc_core.switching import Bank
from cndsc_core.timebase import period_ns
from cndsc_core.topics import Topic
from cndsc_tools.experiment import ExperimentSpec, ResolvedRun, resolved
from cndsc_tools.supervision import ExperimentError

__all__ = ['InprocessRun', 'node_parameters', 'declared_values', 'build_loop',
           'run_inprocess', 'loop_run', 'loop_metrics']


@dataclass
class InprocessRun:
    """The result of :func:`run_inprocess`.

    Attributes
    ----------
    loop : LoopResult
    metrics : dict
        :func:`loop_metrics` of the loop (the keys of a recorded run's metrics).
    parameters : dict
        ``{node: {name: value}}`` as the nodes would have held them.
    controller : object
        The loop's controller after the run: with several controllers the
        :class:`~cndsc_core.switching.Bank` (its switches in ``selector.events``, its
        ``failures``).
    """

    loop: LoopResult
    metrics: dict[str, Any]
    parameters: dict[str, dict[str, Any]]
    controller: Any = None


def node_parameters(spec: ExperimentSpec | ResolvedRun) -> dict[str, dict[str, Any]]:
    """The parameters each node of the graph run of ``spec`` is given, ``{node: {name:
    value}}``: presets, then ``spec.params``, then the run's own sections; per node section,
    a later file wins per parameter (rcl's rule, :func:`cndsc_tools.presets.
    merge_parameters`). An ExperimentSpec is resolved without checking its ``out``."""
    return resolved(spec, output=False).node_parameters()


def declared_values(node: str, section: Mapping[str, Any], declarations: Mapping[str, Parameter],
                    accepted: Iterable[str] = ()) -> dict[str, Any]:
    """The values a node holds: each declared parameter from ``section`` (else its default),
    checked (:meth:`cndsc_core.schema.Parameter.check`); a name neither declared nor
    ``accepted`` is an error, as at the node's start-up.

    Parameters
    ----------
    node : str
        The node's name (in the message).
    section : dict
        name -> value given.
    declarations : dict
        name -> :class:`cndsc_core.schema.Parameter`, every parameter the node declares.
    accepted : sequence of str
        Names the node takes without declaring them (rclpy's own, ``/**`` names).

    Returns
    -------
    dict
        name -> value of every declared parameter.
    """
    known = set(declarations) | set(IMPLICIT_PARAMETERS) | set(accepted)
    unknown = sorted(set(section) - known)
    if unknown:
        raise ParameterError(f'{unknown[0]}: unknown parameter of node {node}; known: '
                             f'{", ".join(sorted(known))}')
    return {name: parameter.check(section.get(name, parameter.default))
            for name, parameter in declarations.items()}


def _plant(section: Mapping[str, Any], accepted: Iterable[str]
           ) -> tuple[StrictFeedbackPlant, np.ndarray, int]:
    p = declared_values('plant', section, node_table('plant'), accepted)
    plant, x0 = plant_from_parameters(p)
    return plant, x0, p['substeps']


def _reference(section: Mapping[str, Any], accepted: Iterable[str]) -> Reference:
    p = declared_values('reference', section, node_table('reference'), accepted)
    return reference_from_parameters(p, given=section)


def _controller(node: str, resolved_controller: ControllerSpec, section: Mapping[str, Any],
                accepted: Iterable[str]) -> SampledController:
    declarations = node_table('controller', resolved_controller.parameters)
    declarations['controller'] = declarations['controller'].but(default=node)
    values = declared_values(node, section, declarations, accepted)
    own = {p.name for p in resolved_controller.parameters}
    controller, _ = registry.host(resolved_controller, values['order'],
                                  {name: values[name] for name in own}, values['rate'])
    return controller


def build_loop(spec: ExperimentSpec | ResolvedRun) -> dict[str, Any]:
    """Plant, x(0), sub-steps, reference, controller and dt of ``spec``'s graph run, built
    from :func:`node_parameters` as the nodes build them (an ExperimentSpec is resolved
    without checking its ``out``).

    Returns
    -------
    dict
        ``plant``, ``x0``, ``substeps``, ``reference``, ``controller`` (with several
        controllers a :class:`~cndsc_core.switching.Bank`), ``dt``, ``parameters`` (the
        merged node parameters).

    Raises
    ------
    ExperimentError
        Exit 2, one line naming the node and the parameter, for what a node would refuse.
    """
    run = resolved(spec, output=False)
    if run.controller is None:
        raise ExperimentError('in-process runs take a registry controller (no '
                              '--controller-command)', 2)
    parameters = run.node_parameters()
    node = run.controller_name
    built = {'dt': run.dt, 'parameters': parameters}
    builders = (
        ('plant', lambda s, a: dict(zip(('plant', 'x0', 'substeps'), _plant(s, a)))),
        ('reference', lambda s, a: {'reference': _reference(s, a)}),
        (node, lambda s, a: {'controller': _controller(node, run.controller, s, a)}))
    for name, build in builders:
        try:
            built.update(build(parameters.get(name, {}), run.wildcards))
        except ParameterError as error:
            raise ExperimentError(f'{name}: {error}', 2) from None
    if run.roster is not None:  # several controllers: the bank runs them as the graph does
        def factory(member: str) -> Any:
            return lambda: _controller(member, run.members[member], parameters.get(member, {}),
                                       run.wildcards)
        for member in run.roster.names:
            try:
                factory(member)()
            except ParameterError as error:
                raise ExperimentError(f'{member}: {error}', 2) from None
        built['controller'] = Bank(run.roster, {m: factory(m) for m in run.roster.names},
                                   run.switches, run.transfer, run.dt, run.steps)
    return built


def run_inprocess(spec: ExperimentSpec | ResolvedRun) -> InprocessRun:
    """Run ``spec`` in this process instead of on the node graph (lockstep semantics).

    ``spec`` is checked as :func:`~cndsc_tools.orchestration.run_experiment` checks it,
    except for ``spec.out``, which is neither checked nor written.

    Parameters
    ----------
    spec : ExperimentSpec or ResolvedRun
        A lockstep run of a registry controller (not a ``controller_command``).

    Returns
    -------
    InprocessRun

    Raises
    ------
    ExperimentError
        Exit 2 for what the graph run would refuse.
    cndsc_core.controllers.DivergenceError, ControllerError
        From the loop, when the control diverges or the controller breaks its protocol.
    """
    run = resolved(spec, output=False)
    spec = run.spec
    if spec.controller_command is not None or spec.mode != 'lockstep':
        raise ExperimentError('in-process runs take a lockstep run of a registry controller '
                              '(no --controller-command, no --mode realtime)', 2)
    built = build_loop(run)
    loop = simulate_sampled(built['plant'], built['controller'], built['reference'],
                            spec.duration, built['dt'], built['x0'], built['substeps'],
                            disturbances=run.disturbances, limits=run.limits,
                            bounds=run.bounds)
    step = getattr(built['reference'], 'step_change', None)
    return InprocessRun(loop, loop_metrics(loop, period_ns(spec.rate), run.controller_name,
                                           step() if step else None), built['parameters'],
                        built['controller'])


def _stream(topic: Topic, stamps: np.ndarray, names: Iterable[str] = (),
            frame_ids: tuple[str, ...] = (), **fields: np.ndarray) -> Stream:
    count = len(stamps)
    arrays = {name: fields.get(name, np.zeros((count, 0)))
              for name in ('position', 'velocity', 'effort')}
    return Stream(topic.name, topic.type, stamps, stamps, tuple(names), frame_ids=frame_ids,
                  source='<in-process loop>', **arrays)


def loop_run(loop: LoopResult, step_ns: int, controller_name: str) -> Run:
    """A :class:`~cndsc_analysis.bag.Run` holding what a lockstep graph run of ``loop`` would
    have recorded: the topics the metrics read, stamped t_k = k·dt in integer ns; /control and
    the diagnostics only at the steps the controller answered (u not NaN).

    Parameters
    ----------
    loop : LoopResult
    step_ns : int
        dt [ns].
    controller_name : str
        The diagnostics frame_id.
    """
    assert loop.f is not None and loop.g is not None  # a sampled loop has them
    stamps = np.arange(len(loop.t), dtype=np.int64) * step_ns
    answered = ~np.isnan(loop.u)  # a step whose state the link dropped has no /control
    n = loop.x.shape[1]
    truth_names = [f'f{i}' for i in range(1, n + 1)] + [f'g{i}' for i in range(1, n + 1)]
    names = list(loop.diagnostics)
    values = (np.column_stack([loop.diagnostics[name] for name in names]) if names
              else np.zeros((len(stamps), 0)))[answered]
    streams = {
        topics.CLOCK.name: _stream(topics.CLOCK, stamps),
        topics.STATE.name: _stream(topics.STATE, stamps, [f'x{i}' for i in range(1, n + 1)],
                                   position=loop.x),
        topics.TRUTH.name: _stream(topics.TRUTH, stamps, truth_names,
                                   position=np.hstack([loop.f, loop.g])),
        topics.REFERENCE.name: _stream(topics.REFERENCE, stamps, ['yr'],
                                       position=loop.y_r[:, None],
                                       velocity=loop.dy_r[:, None]),
        topics.CONTROL.name: _stream(topics.CONTROL, stamps[answered], ['u'],
                                     effort=loop.u[answered, None]),
        topics.DIAGNOSTICS.name: _stream(topics.DIAGNOSTICS, stamps[answered], names,
                                         (controller_name,), position=values),
    }
    if loop.link is not None:  # what the plant applied, as /plant/applied records it
        applied_names = ['u_applied', 'd', 'u_commanded', 'saturated']
        applied = np.column_stack([loop.link[name] for name in applied_names]).astype(float)
        kept = ~np.isnan(applied[:, 0])  # a run stopped on a violation applied nothing last
        streams[topics.APPLIED.name] = _stream(topics.APPLIED, stamps[kept], applied_names,
                                               effort=applied[kept])
    return Run(Path('<in-process loop>'), streams)


def loop_metrics(loop: LoopResult, step_ns: int, controller_name: str,
                 step: StepChange | None = None) -> dict[str, Any]:
    """:func:`cndsc_analysis.metrics.compute_metrics` of a loop (see :func:`loop_run`), with
    the step-response metrics of a reference's ``step``
    (:class:`~cndsc_core.reference.StepChange`)."""
    return compute_metrics(loop_run(loop, step_ns, controller_name), step)
