"""Start the node graph as child processes, run one experiment, stop everything cleanly.

No rclpy here: the orchestrator manages processes. Each child is a node started as
``python -m <module> --ros-args --params-file ...`` with the run's own ROS_DOMAIN_ID and
localhost-only discovery; it reports to the orchestrator by ``CNDSC {json}`` lines on its
stdout (ready, started, progress, done, recorded, counts).

The stop sequence loses nothing: after the plant's last step the orchestrator waits until
the recorder has every message the graph published, then stops plant, reference and
controller, and the recorder last, and finally compares published and recorded counts
per topic.

Every run whose nodes started leaves ``summary.json``: ``status`` 'completed', 'failed' or
'interrupted', and for the latter two the ``fault`` that ended it and what was known by then
(docs/graph.md, "summary.json").
"""

import contextlib
import json
import shlex
import shutil
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, TextIO

from cndsc_analysis.bag import BagError, read_run
from cndsc_analysis.metrics import (
    STEP_METRICS,
    compute_metrics,
    member_metrics,
    saturation_fraction,
    step_of,
    switch_metrics,
)
from cndsc_core import schema, topics
from cndsc_core.actuator import constraint_report
from cndsc_core.disturbances import Disturbances, Realisation
from cndsc_core.protocol import Parameters
from cndsc_core.reference import StepChange
from cndsc_tools.experiment import (
    RUN_MARKER,
    ExperimentSpec,
    ResolvedRun,
    resolved,
)
from cndsc_tools.output_dir import fresh_output_dir
from cndsc_tools.presets import PresetError, write_normalised_copy, write_params_file
from cndsc_tools.provenance import plant_label, provenance
from cndsc_tools.supervision import (
    Child,
    DomainLease,
    Events,
    ExperimentError,
    ros_environment,
    run_graph,
    supervise,
)

__all__ = ['NODE_MODULES', 'run_experiment', 'expected_counts', 'failed_summary']

#: Python module of each role's node; the controller node is named after its controller.
NODE_MODULES = {
    'plant': 'cndsc_plant.plant_node',
    'reference': 'cndsc_reference.reference_node',
    'controller': 'cndsc_controller.controller_node',
    'recorder': 'cndsc_runtime.recorder_node',
}
#: Each role's node class, for a container (``--composed``).
NODE_CLASSES = {'plant': 'PlantNode', 'reference': 'ReferenceNode',
                'controller': 'ControllerNode', 'recorder': 'RecorderNode'}
#: The container process of a composed run (its child's name and log).
COMPOSED = 'composed'
#: A container closes its nodes in this order: the recorder last, once it has drained what
#: the others published.
COMPOSED_ORDER = ('plant', 'reference', 'controller', 'recorder')
#: The environment a ROS tool needs to see a run's graph (printed at start).
ATTACH_VARIABLES = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS')
#: Metrics of the bag that go into summary.json.
SUMMARY_METRICS = ('rms_e1', 'rms_e1_second_half', 'max_abs_e1_after_1s', 'iae_e1', 'max_abs_u')


def expected_counts(steps: int, clock_period_steps: int = 1,
                    realisation: Realisation | None = None,
                    fed_always: Sequence[str] = ()) -> dict[str, int]:
    """Messages each recorded topic carries in a complete lockstep run of N = ``steps``; with
    the disturbances' ``realisation``, the disturbance topics too, and the answered steps
    only (a dropped state gets no /control); the own topics of the controllers
    ``fed_always`` (shadows, the fallback: they answer every step too)."""
    counts = {t.name: steps + 1 for t in topics.recorded_topics(realisation is not None)}
    counts[topics.CLOCK.name] = steps // clock_period_steps + 1
    answered = steps + 1
    if realisation is not None:
        answered -= int(realisation.state_dropped.sum())
        for topic in (topics.MEASURED, topics.CONTROL, topics.DIAGNOSTICS):
            counts[topic.name] = answered
    for name in fed_always:
        counts.update((topic.name, answered) for topic in topics.member_topics(name))
    return counts


def prepare_params_files(run: ResolvedRun, out: Path) -> list[Path]:
    """Copy each ``--params`` file into ``out/params/`` as given (``NN_name.yaml``) and as the
    nodes read it (``NN_name.rcl.yaml``, :func:`write_normalised_copy`); returns the latter."""
    directory = out / 'params'
    directory.mkdir()
    normalised = []
    if run.aliases:  # the presets of members named apart from their kind, as nodes read them
        write_params_file(directory / 'aliases.rcl.yaml', run.aliases)
        normalised.append(directory / 'aliases.rcl.yaml')
    for index, params_file in enumerate(run.params):
        stem = f'{index:02d}_{Path(params_file.path).stem}'
        shutil.copyfile(params_file.path, directory / f'{stem}.yaml')
        write_normalised_copy(params_file, directory / f'{stem}.rcl.yaml', run.nodes)
        normalised.append(directory / f'{stem}.rcl.yaml')
    return normalised


def _commands(run: ResolvedRun, run_params: Path,
              params_files: Iterable[Path]) -> list[tuple[Any, ...]]:
    spec = run.spec
    files = [str(p.path) for p in run.presets]
    files += [str(p) for p in params_files] + [str(run_params)]
    args = [a for f in files for a in ('--params-file', f)]
    name = run.controller_name
    # With disturbances the controller reads what the link delivers (ROS remapping).
    measured = (['-r', f'{topics.STATE.name}:={topics.MEASURED.name}']
                if run.link_active else [])

    def ros_args(role: str, node: str = name) -> list[str]:
        extra = ['-p', 'use_sim_time:=true'] if role in ('reference', 'controller') else []
        if role == 'controller':
            extra += ['-r', f'__node:={node}', *measured]
        return ['--ros-args', *args, *extra]
    others = [member for member in run.members if member != name]
    external = None
    if spec.controller_command is not None:  # its own process, the run's environment
        external = (name, 'controller', shlex.split(spec.controller_command)
                    + (['--ros-args', *measured] if measured else []), True)
    network = run.network

    def behind_prefix(name: str, role: str, argv: Sequence[str],
                      external: bool = False) -> tuple[str, str, list[str], bool, bool]:
        return (name, role, network.command(role, argv), external, role in network.prefixes)
    if spec.composed:  # resolve() refuses a prefix on a role of the container
        roles = [role for role in COMPOSED_ORDER if role != 'controller' or external is None]
        container = [sys.executable, '-m', 'cndsc_runtime.container']
        for role in roles:
            for node in ([name, *others] if role == 'controller' else [role]):
                container += ['--node', f'{NODE_MODULES[role]}:{NODE_CLASSES[role]}',
                              *ros_args(role, node)]
        roles = [r for role in roles for r in [role] * (1 + len(others) * (role == 'controller'))]
        return [*([behind_prefix(*external)] if external else []),
                (COMPOSED, tuple(roles), container)]

    def command(role: str, node: str = name) -> list[str]:
        return [sys.executable, '-m', NODE_MODULES[role], *ros_args(role, node)]
    # Start order: recorder first (it must hear step 0), the plant last (it drives).
    controller = external or (name, 'controller', command('controller'))
    return [behind_prefix(*entry) for entry in (
        ('recorder', 'recorder', command('recorder')), controller,
        *((member, 'controller', command('controller', member)) for member in others),
        ('reference', 'reference', command('reference')), ('plant', 'plant', command('plant')))]


def optional_members(run: ResolvedRun) -> dict[str, tuple[str, ...]]:
    """The controllers whose process may end before the run does, each with the topics it
    would have published: a shadow always; with a fallback, every controller but it (a
    failure hands over to the fallback)."""
    if run.roster is None:
        return {}
    fallback = run.roster.fallback
    return {m.name: tuple(t.name for t in topics.member_topics(m.name))
            for m in run.roster.members
            if m.role == 'shadow' or (fallback is not None and m.name != fallback)}


def disturbance_summary(disturbances: Disturbances,
                        realisation: Realisation | None) -> dict[str, Any]:
    """summary.json's ``disturbances``: the settings (the plant's parameters), and for a run
    with any on, how many states the link dropped (in lockstep: exactly these steps)."""
    if realisation is None:
        return {'active': False}
    return {'active': True, **disturbances.parameters(),
            'dropped_states': int(realisation.state_dropped.sum())}


def with_origin(message: str, fault: Mapping[str, Any] | None, run: ResolvedRun) -> str:
    """A node's bad-parameter error, with the --params file and section that set the
    parameter (if one did): '[PlantNode]: bad parameter: x0: ...' → '... (set in FILE,
    section plant)'. ``fault`` is the error's fault record (its ``role`` and ``parameter``,
    from the node's 'fault' event of kind 'bad_parameter'; None: ``message`` as it is),
    ``run`` the :class:`~cndsc_tools.experiment.ResolvedRun`."""
    if not fault or fault.get('kind') != 'bad_parameter' or not fault.get('parameter'):
        return message
    role = fault.get('role') or ''  # a node class without a role: only /** entries
    origins = run.origins(run.controller_name if role == 'controller' else role,
                          fault['parameter'])
    return message + (f' (set in {"; ".join(origins)})' if origins else '')


def summary_metrics(bag_dir: Path, step: StepChange | None = None) -> dict[str, Any]:
    """Tracking metrics of a finished run, read back from its bag; with the ``step`` of a
    step reference also the step-response metrics."""
    try:
        metrics = compute_metrics(read_run(bag_dir), step)
    except BagError as error:
        raise ExperimentError(f'the run finished but its bag is unreadable: {error}') from None
    names = SUMMARY_METRICS + (tuple(key for key, _ in STEP_METRICS) if step else ())
    return {name: metrics[name] for name in names}


def reference_fields(reference: Mapping[str, Any] | None) -> dict[str, Any] | None:
    """summary.json's ``reference``: the kind and its own parameters, from the reference
    node's effective parameters (None where it reported none)."""
    if not reference or reference.get('kind') not in schema.KIND_PARAMETERS:
        return None
    return {'kind': reference['kind'], **{name: reference.get(name) for name in
                                          schema.KIND_PARAMETERS[reference['kind']]}}


def partial_metrics(bag_dir: Path) -> dict[str, Any]:
    """:func:`summary_metrics` of what the bag of a failed run holds; each None, with
    ``metrics_error`` saying why, when it holds too little or cannot be read."""
    try:
        metrics = compute_metrics(read_run(bag_dir))
    except (BagError, ValueError, IndexError, KeyError, OSError) as error:  # e.g. no states
        return {**dict.fromkeys(SUMMARY_METRICS), 'metrics_error': f'{bag_dir}: '
                f'{str(error).splitlines()[0] if str(error) else type(error).__name__}'}
    return {name: metrics[name] for name in SUMMARY_METRICS}


def limit_summary(run: ResolvedRun, bag_dir: Path) -> dict[str, Any]:
    """summary.json's ``actuator`` (the limits; with any on, ``saturation_fraction``: the
    share of applied steps the saturation cut) and ``constraints`` (with bounds, their
    :func:`~cndsc_core.actuator.constraint_report` on the recorded states), read back from
    the bag (what it holds, for a failed run)."""
    limits, bounds = run.limits, run.bounds
    actuator: dict[str, Any] = {'active': limits.active, **limits.parameters()}
    constraints: dict[str, Any] = {'active': bounds.active,
                                   'stop_on_violation': bounds.stop_on_violation}
    if not (limits.active or bounds.active):
        return {'actuator': actuator, 'constraints': constraints}
    try:
        recorded = read_run(bag_dir)
        if limits.active:
            actuator['saturation_fraction'] = saturation_fraction(recorded)
        if bounds.active:
            constraints.update(constraint_report(recorded.state.t, recorded.state.position,
                                                 bounds))
    except (BagError, ValueError, IndexError, KeyError, OSError) as error:
        reason = f'{bag_dir}: {str(error).splitlines()[0] if str(error) else error!r}'
        actuator.setdefault('error', reason)
        constraints.setdefault('error', reason)
    return {'actuator': actuator, 'constraints': constraints}


def controllers_summary(run: ResolvedRun, bag_dir: Path, report: Mapping[str, Any],
                        lost: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """summary.json's ``controllers`` of a run with several: each one's spec and role and,
    from the bag, its own metrics (:func:`~cndsc_analysis.metrics.member_metrics`; for a
    shadow and the fallback also ``stale_steps``, the delivered steps it did not answer: in
    real time those it fell behind on, never waited for); the
    transfer policy, the schedule, every switch and fail-over done (with its bump and the
    RMS of e1 after it), the controllers lost (failed or ended), the /control refused."""
    assert run.roster is not None
    switches = [dict(event) for event in report.get('switches', [])]
    members: dict[str, Any] = {m.name: {'spec': run.members[m.name].spec, 'role': m.role}
                               for m in run.roster.members}
    error = ''
    try:
        recorded = read_run(bag_dir)
        realisation = run.realisation()
        delivered = run.steps + 1 - (0 if realisation is None
                                     else int(realisation.state_dropped.sum()))
        for m in run.roster.members:
            member = members[m.name]
            member.update(member_metrics(recorded, m.name))
            if m.fed_always:  # a shadow or the fallback answers every delivered step
                member['stale_steps'] = delivered - member['answered_steps']
        for event, metrics in zip(switches, switch_metrics(
                recorded, round(run.dt * 1e9), [event['step'] for event in switches])):
            event.update(metrics)
    except (BagError, ValueError, IndexError, KeyError, OSError) as problem:
        error = f'{bag_dir}: {str(problem).splitlines()[0] if str(problem) else problem!r}'
    return {'members': members, 'transfer': run.transfer.text(),
            'schedule': [s.text(run.dt) for s in run.switches], 'switches': switches,
            'failures': list(report.get('failures', [])), 'lost': list(lost),
            'refused_control': dict(report.get('refused_control', {})),
            **({'error': error} if error else {})}


def live_summary(run: ResolvedRun, reported: Mapping[str, Any] | None) -> dict[str, Any]:
    """summary.json's ``live``: ``active``; with a live view its ``url``, ``rate_hz``,
    ``wait`` and what the recorder ``reported`` of it (per topic ``sent`` to the server and
    ``dropped`` by its queue, ``unstamped``, ``viewers``; absent if it reported nothing).
    Drops inside foxglove-sdk (a slow client's backlog) are not seen from Python."""
    if run.live is None:
        return {'active': False}
    return {'active': True, 'url': run.live.endpoint.url, 'rate_hz': run.live.rate_hz,
            'wait': run.live.wait, **{k: v for k, v in (reported or {}).items() if k != 'url'}}


def write_summary(out: Path, summary: Mapping[str, Any]) -> str:
    """Write ``out/summary.json`` whole (a temporary file renamed) or not at all; on a full
    disk its compact form is tried. Returns '' when written, else why not (one line)."""
    temporary = out / 'summary.json.tmp'
    for indent in (2, None):
        try:
            temporary.write_text(json.dumps(summary, indent=indent) + '\n')
            temporary.replace(out / 'summary.json')
            return ''
        except OSError as error:
            reason = f'{out / "summary.json"} not written: {error.strerror or error}'
            with contextlib.suppress(OSError):
                temporary.unlink()
    return reason


def plant_fields(plant: Mapping[str, Any]) -> dict[str, Any]:
    """summary.json's plant fields from the plant's effective parameters (None where the
    plant reported none: a run that failed before it was built)."""
    if not plant:
        return dict(plant=None, plant_g_factor=None)
    return dict(plant=plant_label(plant),
                **({'plant_f': plant['f'], 'plant_g': plant['g']}
                   if plant_label(plant) == 'custom' else {}),
                plant_g_factor=plant.get('g_factor'))


#: summary.json's ``status`` of a run ended by a fault of this kind (else 'failed').
FAULT_STATUS = {'interrupted': 'interrupted', 'violation': 'violated'}


def failed_summary(error: ExperimentError, known: Mapping[str, Any],
                   expected: Mapping[str, int], steps: int) -> dict[str, Any]:
    """The fields a failed or interrupted run's summary.json has beyond the run's settings:
    ``status``, ``fault`` (the error's, with ``step``: the driver's last reported step),
    ``exit_code``, ``steps``, ``steps_reached``, the ``topics`` counts known so far,
    the plant's ``controllers_report`` when it made one (switches, failures, refused
    /control up to the fault) and, when the fault carried them, the real-time statistics so
    far (fresh_control_ratio, latency_p50_us, ... as a complete run's; with the watchdog
    also last_fresh_step).

    Parameters
    ----------
    error : ExperimentError
        As :func:`~cndsc_tools.supervision.run_graph` raised it (its ``fault``, ``known``).
    known : dict
        What :func:`~cndsc_tools.supervision.supervise` filled in (``step``, ``recorded``).
    expected : dict
        Topic → messages of a complete run (the topics listed).
    steps : int
        N of a complete run.
    """
    fault = dict(error.fault or {'message': str(error).splitlines()[0], 'node': None,
                                 'kind': 'fault'})
    fault['step'] = known.get('step')
    published = error.known.get('published', {})
    recorded = error.known.get('recorded') or known.get('recorded') or {}
    # The real-time statistics so far, where the fault carried them, as a complete run's.
    statistics = fault.pop('statistics', {})
    return {'status': FAULT_STATUS.get(fault['kind'], 'failed'),
            **statistics,
            'fault': fault, 'exit_code': error.exit_code, 'steps': steps,
            'steps_reached': known.get('step'),
            'scheduling': error.known.get('scheduling', {}),
            'topics': {name: {'published': published.get(name),
                              'recorded': recorded.get(name, 0)} for name in expected},
            **({'log_errors': error.known['log_errors']}
               if error.known.get('log_errors') else {}),
            **({'controllers_report': error.known['controllers_report']}
               if error.known.get('controllers_report') else {})}


def run_experiment(spec: ExperimentSpec | ResolvedRun,
                   progress: TextIO = sys.stderr) -> dict[str, Any]:
    """Run one experiment; return the summary dict (also written to ``out/summary.json``).

    Parameters
    ----------
    spec : ExperimentSpec or ResolvedRun
        What to run (an ExperimentSpec is resolved here).
    progress : file
        Where progress lines go (a terminal gets one updating line).

    Raises
    ------
    ExperimentError
        Bad arguments (exit 2), a node that failed or died (exit 1), a count mismatch
        (exit 1), or SIGINT / SIGTERM (exit 130 / 143).
    """
    run = resolved(spec)
    spec = run.spec
    created = not Path(spec.out).exists()
    bag_dir = Path(spec.out) / 'bag'
    priority, priority_reason = spec.priority()
    sections = run.sections(bag_dir, priority)
    try:
        out = fresh_output_dir(spec.out)  # its marker is run_params.yaml, written below
        (out / 'logs').mkdir()
        run_params = out / RUN_MARKER
        write_params_file(run_params, sections)
        commands = _commands(run, run_params, prepare_params_files(run, out))
    except PresetError as error:
        shutil.rmtree(spec.out)
        raise ExperimentError(str(error), 2) from None
    except OSError as error:  # e.g. a full disk before any node started
        raise ExperimentError(f'--out: {error.filename or spec.out}: cannot write the run '
                              f'directory: {error.strerror or error}', 1) from None

    disturbances = run.disturbances
    realisation = run.realisation()
    expected = expected_counts(run.steps, run.clock_period, realisation, [
        m.name for m in (run.roster.members if run.roster else ()) if m.fed_always])
    if spec.controller_command is not None or run.roster is not None:
        # Optional for an external controller; with several, each one's are on its own topic.
        del expected[topics.DIAGNOSTICS.name]

    known: dict[str, Any] = {}

    def supervise_run(children: list[Child], events: Events) -> dict[str, Any]:
        return supervise(children, events, expected, progress, run.steps, spec.duration,
                         spec.mode == 'realtime', on_started=check_wildcards, known=known,
                         optional=optional_members(run))

    def check_wildcards(parameters: dict[str, Parameters]) -> None:
        """A /** entry that no node declares is a typo: unknown names stay errors."""
        run.check_wildcards({name for event in parameters.values() for name in event.values})

    with DomainLease(spec.domain_id) as lease:
        environment = run.network.environment(ros_environment(lease.domain_id))
        attach = ' '.join(f'{name}={shlex.quote(environment[name])}'
                          for name in ATTACH_VARIABLES if name in environment)
        print(f'ROS graph of this run: {attach} (to attach: export {attach})', flush=True)
        if run.live is not None:
            print(f'live view: {run.live.endpoint.url} (Foxglove: Open connection → Foxglove '
                  'WebSocket)' + ('; step 0 waits for a viewer of /plant/state (--live-wait)'
                                  if run.live.wait else ''), flush=True)
        try:
            summary = run_graph(commands, environment, out / 'logs', bag_dir, supervise_run)
        except ExperimentError as error:
            if error.exit_code == 2 and created:
                shutil.rmtree(out, ignore_errors=True)  # bad parameter: leave nothing behind
            if error.exit_code == 2:
                raise ExperimentError(with_origin(str(error), error.fault, run), 2) from None
            summary = failed_summary(error, known, expected, run.steps)
            summary.update(partial_metrics(bag_dir))
            failed: ExperimentError | None = error
            viewed = error.known.get('live')
        else:
            summary = {'status': 'completed', **summary}
            failed = None
            viewed = summary.pop('live', None)
        node_parameters = summary.pop('node_parameters', known.get('node_parameters', {}))
        report = summary.pop('controllers_report', None) or {}
        lost = summary.pop('lost_controllers', [])
        if run.roster is None and report.get('refused_control'):
            summary['refused_control'] = report['refused_control']
    try:
        run_provenance = provenance(out, spec.argv, spec.params, node_parameters,
                                    {node: set(values) for node, values in sections.items()})
    except OSError as error:  # effective_params.yaml did not fit: the rest is still said
        run_provenance = {'command': spec.argv, 'error': f'{error.filename}: {error.strerror}'}
    plant, reference = node_parameters.get('plant'), node_parameters.get('reference')
    summary.update(**plant_fields(plant.values if plant else {}),
                   reference=reference_fields(reference.values if reference else {}),
                   provenance=run_provenance)
    summary.update(example=spec.example, controller=run.controller_name,
                   controller_spec=spec.controller, controller_command=spec.controller_command,
                   mode=spec.mode,
                   rate_hz=float(spec.rate), duration_s=float(spec.duration),
                   domain_id=lease.domain_id, bag=str(bag_dir),
                   clock_period_steps=run.clock_period, realtime_priority=priority,
                   wait_for_subscribers=spec.wait_for_subscribers,
                   control_timeout_steps=(spec.control_timeout_steps
                                          if spec.mode == 'realtime' else None),
                   realtime_priority_reason=priority_reason, composed=spec.composed,
                   disturbances=disturbance_summary(
                       disturbances, realisation if disturbances.active else None),
                   **limit_summary(run, bag_dir),
                   live=live_summary(run, viewed),
                   network=run.network.summary())
    if run.roster is not None:  # of a failed run too: the hand-overs up to the fault
        summary['controllers'] = controllers_summary(run, bag_dir, report, lost)
    if failed is not None:
        unwritten = write_summary(out, summary)
        raise ExperimentError(str(failed) + (f'\n{unwritten}' if unwritten else ''),
                              failed.exit_code, summary['fault'])
    summary.update(summary_metrics(bag_dir, step_of(summary['reference'])))
    # What an external controller published is known only where the plant vouches for it.
    unknown = (spec.controller_command is not None and spec.mode == 'realtime')
    # /control refused from outside the run is recorded too (real time: the run went on).
    strays = bool(summary.get('refused_control')
                  or summary.get('controllers', {}).get('refused_control'))
    mismatched = [name for name, c in summary['topics'].items()
                  if c['published'] != c['recorded']
                  and not (unknown and name == topics.CONTROL.name)
                  and not (strays and name == topics.CONTROL.name
                           and c['recorded'] >= (c['published'] or 0))]
    message = (f'recorded counts differ from published counts on {", ".join(mismatched)} '
               f'(see {out / "summary.json"})')
    if mismatched:
        summary.update(status='failed', exit_code=1, fault={
            'message': message, 'node': None, 'kind': 'count_mismatch',
            'step': summary['steps']})
    unwritten = write_summary(out, summary)
    if mismatched or unwritten:
        raise ExperimentError(message if mismatched else unwritten, 1, summary.get('fault'))
    return summary
