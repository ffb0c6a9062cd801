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
import math
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

from cndsc_analysis.bag import BagError, read_run
from cndsc_analysis.metrics import STEP_METRICS, compute_metrics, saturation_fraction, step_of
from cndsc_core import schema, topics
from cndsc_core.actuator import ActuatorLimits, StateBounds, constraint_report
from cndsc_core.checks import ParameterError
from cndsc_core.controllers import ControllerError
from cndsc_core.disturbances import PARAMETER_NAMES, Disturbances
from cndsc_core.plants import EXAMPLES
from cndsc_core.registry import controller_names, resolve
from cndsc_core.simulate import sample_count
from cndsc_core.timebase import (
    CONTROL_TIMEOUT_STEPS,
    MAX_CONTROL_TIMEOUT_STEPS,
    period_ns,
    seconds,
)
from cndsc_tools.hosts import Network
from cndsc_tools.output_dir import OutputDirError, check_output_dir, fresh_output_dir
from cndsc_tools.presets import (
    WILDCARD,
    PresetError,
    check_params_file,
    example_presets,
    wildcard_names,
    write_normalised_copy,
    write_params_file,
)
from cndsc_tools.provenance import plant_label, provenance
from cndsc_tools.supervision import (
    DomainLease,
    ExperimentError,
    ros_environment,
    run_graph,
    supervise,
)

__all__ = ['check_time_grid', 'check_step_timeout', 'ExperimentSpec', 'NODE_MODULES',
           'run_experiment', 'expected_counts', 'failed_summary']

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
ROLES = list(topics.ROLES)
#: Metrics of the bag that go into summary.json.
SUMMARY_METRICS = ('rms_e1', 'rms_e1_second_half', 'max_abs_e1_after_1s', 'iae_e1', 'max_abs_u')
MODES = schema.MODES
#: The option that sets each node parameter the run itself sets (its params file comes
#: last, so a user's value in --params would be overridden silently: it is refused).
RUN_OPTIONS = {
    'rate': '--rate', 'duration': '--duration', 'mode': '--mode',
    'step_timeout': '--step-timeout', 'clock_period_steps': '--clock-period-steps',
    'wait_for_subscribers': '--wait-for-subscribers',
    'control_timeout_steps': '--control-timeout-steps',
    'realtime_priority': '--realtime-priority', 'graph_roles': 'nothing (the graph is fixed)',
    'controller': '--controller', 'order': "nothing (the plant's order)",
    'external_controller': '--controller-command',
    'noise_std': '--noise-std', 'input_disturbance': '--input-disturbance',
    'delay_steps': '--delay-steps', 'control_delay_steps': '--control-delay-steps',
    'drop_prob': '--drop-prob', 'control_drop_prob': '--control-drop-prob', 'seed': '--seed',
    'state_drops': '--drop-prob', 'u_max': '--u-max', 'u_rate_max': '--u-rate-max',
    'actuator_lag': '--actuator-lag', 'state_bounds': '--state-bounds',
    'stop_on_violation': '--stop-on-violation',
    'topics': 'nothing (the run records the topic table)',
    'output': '--out',
    'use_sim_time': 'nothing (reference and controller run on sim time, plant and recorder '
                    'on the wall clock)',
}
#: /clock every this many steps in real time unless --clock-period-steps says otherwise:
#: each /clock costs three deliveries (docs/performance.md).
REALTIME_CLOCK_PERIOD_STEPS = 10
#: SCHED_FIFO priority of plant, reference and controller in real time where the OS allows it.
REALTIME_PRIORITY = 80
#: The nodes' ranges of ``rate`` [Hz] and ``step_timeout`` [s] (their parameter declarations).
MIN_RATE_HZ = schema.RUN_PARAMETERS['rate'].low
MAX_RATE_HZ = schema.RUN_PARAMETERS['rate'].high
MIN_STEP_TIMEOUT_S = schema.RUN_PARAMETERS['step_timeout'].low
MAX_STEP_TIMEOUT_S = schema.RUN_PARAMETERS['step_timeout'].high
#: The plant's range of ``wait_for_subscribers`` (its parameter declaration).
MAX_WAIT_FOR_SUBSCRIBERS = schema.PLANT_NODE['wait_for_subscribers'].high
#: The nodes' range of ``realtime_priority``.
MAX_REALTIME_PRIORITY = schema.RUN_PARAMETERS['realtime_priority'].high
#: The child's name (and log) of a controller given as a command.
EXTERNAL_CONTROLLER = 'external_controller'
#: The environment a ROS tool needs to see a run's graph (printed at start).
ATTACH_VARIABLES = ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_STATIC_PEERS')
#: Written into every run directory; --overwrite replaces only directories that hold it.
RUN_MARKER = 'run_params.yaml'


def check_controller_command(command, controller):
    """``--controller-command``: a command line whose program exists (and no --controller
    beside it); raises ExperimentError (exit 2) otherwise."""
    if controller is not None:
        raise ExperimentError('--controller-command: give it or --controller, not both', 2)
    try:
        argv = shlex.split(command)
    except ValueError as error:
        raise ExperimentError(f'--controller-command: {command!r}: {error}', 2) from None
    if not argv:
        raise ExperimentError('--controller-command: empty command', 2)
    if shutil.which(argv[0]) is None:
        raise ExperimentError(f'--controller-command: {argv[0]}: command not found (or not '
                              'executable)', 2)


def check_time_grid(duration, rate):
    """``--duration`` [s] and ``--rate`` [Hz] give N = duration / dt whole steps of a whole
    number of ns, by the nodes' own rule (:func:`cndsc_core.simulate.sample_count`);
    returns N, raises ExperimentError (exit 2) naming the option otherwise."""
    if not (math.isfinite(duration) and duration > 0):
        raise ExperimentError(f'--duration: must be a finite number > 0 s (got {duration})', 2)
    if not (math.isfinite(rate) and MIN_RATE_HZ <= rate <= MAX_RATE_HZ):
        raise ExperimentError(f'--rate: must be {MIN_RATE_HZ:g}..{MAX_RATE_HZ:g} Hz (got {rate})',
                              2)
    try:
        return sample_count(duration, seconds(period_ns(rate, '--rate')))
    except ParameterError as error:
        message = str(error)
        if message.startswith('duration:'):
            message = (f'--duration: {duration} s is not a whole number of steps at {rate} Hz '
                       f'(dt = {seconds(period_ns(rate))} s)')
        raise ExperimentError(message, 2) from None


def check_step_timeout(step_timeout):
    """``--step-timeout`` [s] in the nodes' range; raises ExperimentError (exit 2)."""
    if not (math.isfinite(step_timeout) and MIN_STEP_TIMEOUT_S <= step_timeout
            <= MAX_STEP_TIMEOUT_S):
        raise ExperimentError(f'--step-timeout: must be {MIN_STEP_TIMEOUT_S:g}..'
                              f'{MAX_STEP_TIMEOUT_S:g} s (got {step_timeout})', 2)


@dataclass
class ExperimentSpec:
    """What to run (the arguments of ``run_experiment.py``).

    Attributes
    ----------
    example : int
        Paper example 1-3 (plant preset and the known g_i of the controller).
    controller : str or None
        Controller spec (a registered name, PATH.py:CLASS or module:CLASS); None with
        ``controller_command``.
    duration : float
        Simulated time [s].
    out : Path
        Run directory to create: ``bag/``, ``summary.json``, ``run_params.yaml``, ``logs/``.
    rate : float
        Step rate [Hz].
    mode : str
        'lockstep' (or 'realtime').
    params : list of Path
        Extra ROS parameter files, applied after the presets.
    overwrite : bool
        Replace an existing ``out``.
    domain_id : int or None
        ROS_DOMAIN_ID; None takes a free one (see :class:`DomainLease`).
    reference : str
        Reference preset name (sine, sum_of_sines, filtered_step).
    step_timeout : float
        Wall seconds a node waits for a message of the current step.
    clock_period_steps, realtime_priority : int or None
        ``--clock-period-steps``, ``--realtime-priority`` (None: the mode's default).
    control_timeout_steps : int
        Real time: the plant stops the run when the control applied at a tick is older than
        this many periods (``--control-timeout-steps``; 0: no watchdog).
    wait_for_subscribers : int
        Subscriptions outside the graph that must match /plant/state before step 0
        (``--wait-for-subscribers``: a viewer or a recorder elsewhere sees every step).
    controller_command : str or None
        Run this command as the controller role instead of ``controller``.
    sibling_controllers : tuple of str
        Node sections the --params files may hold for the other runs of a comparison
        (accepted, not used by this run).
    noise_std : sequence of float
        Measurement noise σ, one value or one per state (``--noise-std``).
    input_disturbance : sequence of str
        Input disturbance specs, summed (``--input-disturbance``).
    delay_steps, control_delay_steps : int
        Link delays [steps] of the state and of the control.
    drop_prob, control_drop_prob : float
        Probabilities in [0, 1) that a step's state or control is dropped.
    seed : int
        Seed of every disturbance draw (:mod:`cndsc_core.disturbances`).
    u_max, u_rate_max, actuator_lag : float or None
        Actuator saturation, rate limit [1/s] and lag τ [s] (``--u-max``, ``--u-rate-max``,
        ``--actuator-lag``; None: none; :mod:`cndsc_core.actuator`).
    state_bounds : str
        ``xi=LOW:HIGH,...`` state constraints (``--state-bounds``; '': none).
    stop_on_violation : bool
        End the run at the first state outside its bounds (exit 1, status 'violated').
    argv : sequence of str or None
        The command line that asked for the run (recorded in summary.json's provenance).
    prefixes : tuple of str
        ``ROLE=CMD`` launch prefixes (``--prefix``; :mod:`cndsc_tools.hosts`).
    peers : str
        ``IP[,IP...]``, the static peers (``--peers``).
    discovery : str
        'localhost' or 'subnet' (``--discovery``).
    composed : bool
        Plant, reference, controller (not a ``controller_command``) and recorder as separate
        nodes in one container process (:mod:`cndsc_runtime.container`) instead of one
        process each.
    """

    example: int
    controller: str
    duration: float
    out: Path
    rate: float = 1000.0
    mode: str = 'lockstep'
    params: list = field(default_factory=list)
    overwrite: bool = False
    domain_id: int = None
    reference: str = 'sine'
    step_timeout: float = 5.0
    clock_period_steps: int = None
    realtime_priority: int = None
    wait_for_subscribers: int = 0
    control_timeout_steps: int = CONTROL_TIMEOUT_STEPS
    controller_command: str = None
    sibling_controllers: tuple = ()
    argv: tuple = None
    noise_std: tuple = (0.0,)
    input_disturbance: tuple = ()
    delay_steps: int = 0
    control_delay_steps: int = 0
    drop_prob: float = 0.0
    control_drop_prob: float = 0.0
    seed: int = 0
    u_max: float = None
    u_rate_max: float = None
    actuator_lag: float = None
    state_bounds: str = ''
    stop_on_violation: bool = False
    prefixes: tuple = ()
    peers: str = ''
    discovery: str = 'localhost'
    composed: bool = False

    def network(self):
        """The checked :class:`~cndsc_tools.hosts.Network` (ExperimentError, exit 2)."""
        return Network.from_options(self.prefixes, self.peers, self.discovery)

    @property
    def disturbances(self):
        """The checked :class:`Disturbances`; ExperimentError (exit 2) names the option."""
        try:
            return Disturbances.from_parameters(
                **{name: getattr(self, name) for name in PARAMETER_NAMES})
        except ParameterError as error:
            name, _, rest = str(error).partition(':')
            option = RUN_OPTIONS.get(name.split('[')[0], name)
            raise ExperimentError(f'{option}: {rest.strip()}', 2) from None

    @property
    def limits(self):
        """The checked :class:`ActuatorLimits`; ExperimentError (exit 2) names the option."""
        values = {}
        for name in ('u_max', 'u_rate_max', 'actuator_lag'):
            value = getattr(self, name)
            option = RUN_OPTIONS[name]
            if value is None:
                values[name] = 0.0
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value <= 0:
                raise ExperimentError(f'{option}: must be a finite number > 0 (got {value!r})',
                                      2)
            values[name] = float(value)
        return ActuatorLimits(**values)

    @property
    def bounds(self):
        """The checked :class:`StateBounds`; ExperimentError (exit 2) names the option."""
        try:
            return StateBounds.parse(self.state_bounds or '', self.plant_order(),
                                     self.stop_on_violation)
        except ParameterError as error:
            raise ExperimentError(f'--state-bounds: {str(error).partition(":")[2].strip()}',
                                  2) from None

    @property
    def link_active(self):
        """Whether the plant runs its link (disturbances or actuator limits on): then it
        publishes /plant/measured, /plant/applied and /plant/link."""
        return self.disturbances.active or self.limits.active

    def check(self):
        """Raise ExperimentError (exit 2) naming the bad argument."""
        if self.example not in (1, 2, 3):
            raise ExperimentError(f'--example: must be 1, 2 or 3 (got {self.example})', 2)
        if self.stop_on_violation and not self.bounds.active:
            raise ExperimentError('--stop-on-violation: needs --state-bounds', 2)
        network = self.network()
        inside = [role for role in network.prefixes
                  if self.composed and (role != 'controller' or self.controller_command is None)]
        if inside:
            raise ExperimentError(f'--prefix: {inside[0]} runs inside the one container process '
                                  'of --composed; only an external --controller-command takes '
                                  'a prefix there', 2)
        disturbances = self.disturbances
        if disturbances.active:
            try:
                disturbances.realise(self.plant_order(), 0, 1.0)
            except ParameterError as error:
                raise ExperimentError(f'--noise-std: {str(error).partition(":")[2].strip()}',
                                      2) from None
        if self.controller_command is not None:
            check_controller_command(self.controller_command, self.controller)
        else:
            try:
                resolve(self.controller)
            except ControllerError as error:
                raise ExperimentError(f'--controller: {error}', 2) from None
        if self.mode not in MODES:
            raise ExperimentError(f'--mode: must be one of {", ".join(MODES)} '
                                  f'(got {self.mode})', 2)
        check_time_grid(self.duration, self.rate)
        check_step_timeout(self.step_timeout)
        run = run_sections(self, Path(self.out) / 'bag', 0)
        nodes = ['plant', 'reference', 'recorder', *controller_names(),
                 *self.sibling_controllers, self.controller_name]
        for path in self.params:
            try:
                sections = check_params_file(path, list(dict.fromkeys(nodes)))
            except PresetError as error:
                raise ExperimentError(f'--params: {error}', 2) from None
            for node, section in sections.items():
                for name in section['ros__parameters']:
                    set_by_run = (any(name in values for values in run.values())
                                  if node == WILDCARD else name in run.get(node, {}))
                    if set_by_run or name == 'use_sim_time':
                        raise ExperimentError(
                            f'--params: {path}: {node}.{name} is set by the run (a value '
                            f'here would be overridden); use {RUN_OPTIONS[name]}', 2)
        try:
            check_output_dir(self.out, self.overwrite, RUN_MARKER)
        except OutputDirError as error:
            raise ExperimentError(str(error), 2) from None
        if self.clock_period_steps is not None and not (
                isinstance(self.clock_period_steps, int)
                and 1 <= self.clock_period_steps <= max(1, self.steps)):
            raise ExperimentError(f'--clock-period-steps: must be a whole number from 1 to the '
                                  f'step count {self.steps} (got {self.clock_period_steps})', 2)
        if self.realtime_priority is not None:
            if not (isinstance(self.realtime_priority, int) and 0 <= self.realtime_priority
                    <= MAX_REALTIME_PRIORITY):
                raise ExperimentError(f'--realtime-priority: must be 0 (normal scheduling) or '
                                      f'a SCHED_FIFO priority 1-{MAX_REALTIME_PRIORITY} (got '
                                      f'{self.realtime_priority})', 2)
            refused = fifo_refused(self.realtime_priority)
            if refused:
                raise ExperimentError(f'--realtime-priority: {self.realtime_priority} needs '
                                      f'SCHED_FIFO, which this user may not use ({refused}); '
                                      'run as root or with CAP_SYS_NICE or an rtprio limit '
                                      '(ulimit -r), or pass 0', 2)
        if not (isinstance(self.wait_for_subscribers, int)
                and 0 <= self.wait_for_subscribers <= MAX_WAIT_FOR_SUBSCRIBERS):
            raise ExperimentError(f'--wait-for-subscribers: must be a whole number from 0 to '
                                  f'{MAX_WAIT_FOR_SUBSCRIBERS} (got {self.wait_for_subscribers})',
                                  2)
        if not (isinstance(self.control_timeout_steps, int)
                and not isinstance(self.control_timeout_steps, bool)
                and 0 <= self.control_timeout_steps <= MAX_CONTROL_TIMEOUT_STEPS):
            raise ExperimentError(f'--control-timeout-steps: must be a whole number from 0 (no '
                                  f'watchdog) to {MAX_CONTROL_TIMEOUT_STEPS} (got '
                                  f'{self.control_timeout_steps})', 2)
        if self.domain_id is not None and not 0 <= self.domain_id <= 232:
            raise ExperimentError(f'--domain-id: must be 0..232 (got {self.domain_id})', 2)

    @property
    def controller_name(self):
        """The controller node's name: the resolved spec's, or EXTERNAL_CONTROLLER for a
        command."""
        if self.controller_command is not None:
            return EXTERNAL_CONTROLLER
        return resolve(self.controller).name

    def plant_order(self):
        """n of the run's plant: its example's, or (example 0 in a --params file) len(f)."""
        example, f = self.example, None
        for path in self.params:
            try:
                sections = check_params_file(path)
            except PresetError:  # reported by check(), which reads every file
                continue
            section = {**sections.get(WILDCARD, {}).get('ros__parameters', {}),
                       **sections.get('plant', {}).get('ros__parameters', {})}
            example = section.get('example', example)
            f = section.get('f', f)
        return len(EXAMPLES[example]['f']) if example else len(f or [])

    @property
    def steps(self):
        """N: the run has states k = 0..N."""
        return sample_count(self.duration, seconds(period_ns(self.rate)))

    @property
    def clock_period(self):
        """P: /clock every P steps (--clock-period-steps; default 1, in real time 10)."""
        if self.clock_period_steps is not None:
            return self.clock_period_steps
        return 1 if self.mode == 'lockstep' else min(REALTIME_CLOCK_PERIOD_STEPS,
                                                     max(1, self.steps))

    def priority(self):
        """SCHED_FIFO priority of the critical nodes, and why (--realtime-priority; default
        0 in lockstep, in real time REALTIME_PRIORITY where the OS allows it, else 0)."""
        if self.realtime_priority is not None:
            return self.realtime_priority, 'as asked'
        if self.mode == 'lockstep':
            return 0, 'lockstep needs no priority'
        refused = fifo_refused(REALTIME_PRIORITY)
        if refused:
            return 0, f'SCHED_FIFO refused here ({refused}): normal scheduling'
        return REALTIME_PRIORITY, 'SCHED_FIFO permitted'


def fifo_refused(priority):
    """'' when a process of this user may use SCHED_FIFO at ``priority``, else the reason
    (tried in a throwaway child process)."""
    if not priority:
        return ''
    probe = subprocess.run(
        [sys.executable, '-c', 'import os, sys\ntry:\n    os.sched_setscheduler(0, '
         f'os.SCHED_FIFO, os.sched_param({int(priority)}))\nexcept OSError as e:\n'
         '    sys.exit(e.strerror)'], capture_output=True, text=True, timeout=30)
    return '' if probe.returncode == 0 else (probe.stderr.strip() or 'refused')


def expected_counts(steps, clock_period_steps=1, realisation=None):
    """Messages each recorded topic carries in a complete lockstep run of N = ``steps``; with
    the disturbances' ``realisation``, the disturbance topics too, and the answered steps
    only (a dropped state gets no /control)."""
    counts = {t.name: steps + 1 for t in topics.recorded_topics(realisation is not None)}
    counts[topics.CLOCK.name] = steps // clock_period_steps + 1
    if realisation is not None:
        answered = steps + 1 - int(realisation.state_dropped.sum())
        for topic in (topics.MEASURED, topics.CONTROL, topics.DIAGNOSTICS):
            counts[topic.name] = answered
    return counts


def run_sections(spec, bag_dir, priority):
    """The run's own node parameters, ``{node: {name: value}}``: written as the last params
    file, so they win over the presets."""
    run = {'rate': float(spec.rate), 'graph_roles': ROLES, 'mode': spec.mode}
    clock = {'clock_period_steps': spec.clock_period}
    # The critical path of a step: plant, controller, and the reference, whose bursts 2P ahead
    # the controller needs for every step (beside busy loops a reference at normal priority
    # came too late and the controller, short of references, stopped answering).
    critical = {'realtime_priority': int(priority)}
    disturbances = spec.disturbances
    sections = {
        'plant': {**run, **clock, **critical, 'duration': float(spec.duration),
                  'step_timeout': float(spec.step_timeout),
                  'external_controller': spec.controller_command is not None,
                  'wait_for_subscribers': spec.wait_for_subscribers,
                  'control_timeout_steps': spec.control_timeout_steps,
                  **disturbances.parameters(), **spec.limits.parameters(),
                  **spec.bounds.parameters()},
        'reference': {**run, **clock, **critical, 'duration': float(spec.duration)},
        'recorder': {'output': str(bag_dir), 'graph_roles': ROLES,
                     'topics': [t.name for t in topics.recorded_topics(spec.link_active)]},
    }
    if spec.controller_command is None:
        sections[spec.controller_name] = {
            **run, **critical, 'step_timeout': float(spec.step_timeout),
            'controller': spec.controller, 'order': spec.plant_order(),
            'state_drops': disturbances.drop_prob > 0}
    wildcards = wildcard_names(spec.params)
    if wildcards:
        for section in sections.values():
            section['wildcard_parameters'] = wildcards
    return sections


def run_nodes(spec):
    """The node names of the run's graph (an external controller's is unknown)."""
    return ['plant', 'reference', 'recorder'] + (
        [] if spec.controller_command is not None else [spec.controller_name])


def prepare_params_files(spec, out):
    """Copy each ``--params`` file into ``out/params/`` as given (``NN_name.yaml``) and as the
    nodes read it (``NN_name.rcl.yaml``, :func:`write_normalised_copy`); returns the latter."""
    directory = out / 'params'
    directory.mkdir()
    normalised = []
    for index, path in enumerate(spec.params):
        stem = f'{index:02d}_{Path(path).stem}'
        shutil.copyfile(path, directory / f'{stem}.yaml')
        write_normalised_copy(path, directory / f'{stem}.rcl.yaml', run_nodes(spec))
        normalised.append(directory / f'{stem}.rcl.yaml')
    return normalised


def _commands(spec, run_params, params_files):
    files = [str(p) for p in example_presets(spec.example, spec.reference)]
    files += [str(p) for p in params_files] + [str(run_params)]
    args = [a for f in files for a in ('--params-file', f)]
    name = spec.controller_name
    # With disturbances the controller reads what the link delivers (ROS remapping).
    measured = (['-r', f'{topics.STATE.name}:={topics.MEASURED.name}']
                if spec.link_active else [])

    def ros_args(role):
        extra = ['-p', 'use_sim_time:=true'] if role in ('reference', 'controller') else []
        if role == 'controller':
            extra += ['-r', f'__node:={name}', *measured]
        return ['--ros-args', *args, *extra]
    external = None
    if spec.controller_command is not None:  # its own process, the run's environment
        external = (name, 'controller', shlex.split(spec.controller_command)
                    + (['--ros-args', *measured] if measured else []), True)
    network = spec.network()

    def behind_prefix(name, role, argv, external=False):
        return (name, role, network.command(role, argv), external, role in network.prefixes)
    if spec.composed:  # check() refuses a prefix on a role of the container
        roles = [role for role in COMPOSED_ORDER if role != 'controller' or external is None]
        container = [sys.executable, '-m', 'cndsc_runtime.container']
        for role in roles:
            container += ['--node', f'{NODE_MODULES[role]}:{NODE_CLASSES[role]}',
                          *ros_args(role)]
        return [*([behind_prefix(*external)] if external else []),
                (COMPOSED, tuple(roles), container)]

    def command(role):
        return [sys.executable, '-m', NODE_MODULES[role], *ros_args(role)]
    # Start order: recorder first (it must hear step 0), the plant last (it drives).
    controller = external or (name, 'controller', command('controller'))
    return [behind_prefix(*entry) for entry in (
        ('recorder', 'recorder', command('recorder')), controller,
        ('reference', 'reference', command('reference')), ('plant', 'plant', command('plant')))]


def disturbance_summary(disturbances, realisation):
    """summary.json's ``disturbances``: the settings (the plant's parameters), and for a run
    with any on, how many states the link dropped (in lockstep: exactly these steps)."""
    if realisation is None:
        return {'active': False}
    return {'active': True, **disturbances.parameters(),
            'dropped_states': int(realisation.state_dropped.sum())}


def with_origin(message, fault, params, controller):
    """A node's bad-parameter error, with the --params file and section that set the
    parameter (if one did): '[PlantNode]: bad parameter: x0: ...' → '... (set in FILE,
    section plant)'. ``fault`` is the error's fault record (its ``role`` and ``parameter``,
    from the node's 'fault' event of kind 'bad_parameter'; None: ``message`` as it is),
    ``controller`` the controller node's name (its section)."""
    if not fault or fault.get('kind') != 'bad_parameter' or not fault.get('parameter'):
        return message
    role, name = fault.get('role'), fault['parameter']
    node = controller if role == 'controller' else role
    origins = []
    for path in params:
        try:
            sections = check_params_file(path)
        except PresetError:
            continue
        for section in (node, WILDCARD):
            if name in sections.get(section, {}).get('ros__parameters', {}):
                origins.append(f'{path}, section {section}')
    return message + (f' (set in {"; ".join(origins)})' if origins else '')


def summary_metrics(bag_dir, step=None):
    """Tracking metrics of a finished run, read back from its bag; with the ``step`` of a
    step reference also the step-response metrics."""
    try:
        metrics = compute_metrics(read_run(bag_dir), step)
    except BagError as error:
        raise ExperimentError(f'the run finished but its bag is unreadable: {error}') from None
    names = SUMMARY_METRICS + (tuple(key for key, _ in STEP_METRICS) if step else ())
    return {name: metrics[name] for name in names}


def reference_fields(reference):
    """summary.json's ``reference``: the kind and its own parameters, from the reference
    node's effective parameters (None where it reported none)."""
    if not reference or reference.get('kind') not in schema.KIND_PARAMETERS:
        return None
    return {'kind': reference['kind'], **{name: reference.get(name) for name in
                                          schema.KIND_PARAMETERS[reference['kind']]}}


def partial_metrics(bag_dir):
    """:func:`summary_metrics` of what the bag of a failed run holds; each None, with
    ``metrics_error`` saying why, when it holds too little or cannot be read."""
    try:
        metrics = compute_metrics(read_run(bag_dir))
    except (BagError, ValueError, IndexError, KeyError, OSError) as error:  # e.g. no states
        return {**dict.fromkeys(SUMMARY_METRICS), 'metrics_error': f'{bag_dir}: '
                f'{str(error).splitlines()[0] if str(error) else type(error).__name__}'}
    return {name: metrics[name] for name in SUMMARY_METRICS}


def limit_summary(spec, bag_dir):
    """summary.json's ``actuator`` (the limits; with any on, ``saturation_fraction``: the
    share of applied steps the saturation cut) and ``constraints`` (with bounds, their
    :func:`~cndsc_core.actuator.constraint_report` on the recorded states), read back from
    the bag (what it holds, for a failed run)."""
    limits, bounds = spec.limits, spec.bounds
    actuator = {'active': limits.active, **limits.parameters()}
    constraints = {'active': bounds.active, 'stop_on_violation': bounds.stop_on_violation}
    if not (limits.active or bounds.active):
        return {'actuator': actuator, 'constraints': constraints}
    try:
        run = read_run(bag_dir)
        if limits.active:
            actuator['saturation_fraction'] = saturation_fraction(run)
        if bounds.active:
            constraints.update(constraint_report(run.state.t, run.state.position, bounds))
    except (BagError, ValueError, IndexError, KeyError, OSError) as error:
        reason = f'{bag_dir}: {str(error).splitlines()[0] if str(error) else error!r}'
        actuator.setdefault('error', reason)
        constraints.setdefault('error', reason)
    return {'actuator': actuator, 'constraints': constraints}


def write_summary(out, summary):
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


def plant_fields(plant):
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


def failed_summary(error, known, expected, steps):
    """The fields a failed or interrupted run's summary.json has beyond the run's settings:
    ``status``, ``fault`` (the error's, with ``step``: the driver's last reported step),
    ``exit_code``, ``steps``, ``steps_reached``, the ``topics`` counts known so far and,
    when the fault carried them, the real-time statistics so far (fresh_control_ratio,
    latency_p50_us, ... as a complete run's; with the watchdog also last_fresh_step).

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
               if error.known.get('log_errors') else {})}


def run_experiment(spec, progress=sys.stderr):
    """Run one experiment; return the summary dict (also written to ``out/summary.json``).

    Parameters
    ----------
    spec : ExperimentSpec
    progress : file
        Where progress lines go (a terminal gets one updating line).

    Raises
    ------
    ExperimentError
        Bad arguments (exit 2), a node that failed or died (exit 1), a count mismatch
        (exit 1), or SIGINT / SIGTERM (exit 130 / 143).
    """
    spec.check()
    created = not Path(spec.out).exists()
    bag_dir = Path(spec.out) / 'bag'
    priority, priority_reason = spec.priority()
    sections = run_sections(spec, bag_dir, priority)
    try:
        out = fresh_output_dir(spec.out)  # its marker is run_params.yaml, written below
        (out / 'logs').mkdir()
        run_params = out / RUN_MARKER
        write_params_file(run_params, sections)
        commands = _commands(spec, run_params, prepare_params_files(spec, out))
    except PresetError as error:
        shutil.rmtree(spec.out)
        raise ExperimentError(str(error), 2) from None
    except OSError as error:  # e.g. a full disk before any node started
        raise ExperimentError(f'--out: {error.filename or spec.out}: cannot write the run '
                              f'directory: {error.strerror or error}', 1) from None

    disturbances = spec.disturbances
    realisation = (disturbances.realise(spec.plant_order(), spec.steps,
                                        seconds(period_ns(spec.rate)))
                   if spec.link_active else None)
    expected = expected_counts(spec.steps, spec.clock_period, realisation)
    if spec.controller_command is not None:  # its diagnostics are optional
        del expected[topics.DIAGNOSTICS.name]

    known = {}

    def supervise_run(children, events):
        return supervise(children, events, expected, progress, spec.steps, spec.duration,
                         spec.mode == 'realtime', on_started=check_wildcards, known=known)

    def check_wildcards(parameters):
        """A /** entry that no node declares is a typo: unknown names stay errors."""
        declared = {name for event in parameters.values() for name in event.values}
        for path in spec.params:
            section = check_params_file(path).get(WILDCARD, {}).get('ros__parameters', {})
            unknown = sorted(set(section) - declared)
            if unknown:
                raise ExperimentError(f'--params: {path}: section {WILDCARD}: {unknown[0]} is '
                                      f'a parameter of no node of this graph', 2)

    with DomainLease(spec.domain_id) as lease:
        environment = spec.network().environment(ros_environment(lease.domain_id))
        attach = ' '.join(f'{name}={shlex.quote(environment[name])}'
                          for name in ATTACH_VARIABLES if name in environment)
        print(f'ROS graph of this run: {attach} (to attach: export {attach})', flush=True)
        try:
            summary = run_graph(commands, environment, out / 'logs', bag_dir, supervise_run)
        except ExperimentError as error:
            if error.exit_code == 2 and created:
                shutil.rmtree(out, ignore_errors=True)  # bad parameter: leave nothing behind
            if error.exit_code == 2:
                raise ExperimentError(with_origin(str(error), error.fault, spec.params,
                                                  spec.controller_name), 2) from None
            summary = failed_summary(error, known, expected, spec.steps)
            summary.update(partial_metrics(bag_dir))
            failed = error
        else:
            summary = {'status': 'completed', **summary}
            failed = None
        node_parameters = summary.pop('node_parameters', known.get('node_parameters', {}))
    try:
        run_provenance = provenance(out, spec.argv, spec.params, node_parameters,
                                    {node: set(values) for node, values in sections.items()})
    except OSError as error:  # effective_params.yaml did not fit: the rest is still said
        run_provenance = {'command': spec.argv, 'error': f'{error.filename}: {error.strerror}'}
    plant, reference = node_parameters.get('plant'), node_parameters.get('reference')
    summary.update(**plant_fields(plant.values if plant else {}),
                   reference=reference_fields(reference.values if reference else {}),
                   provenance=run_provenance)
    summary.update(example=spec.example, controller=spec.controller_name,
                   controller_spec=spec.controller, controller_command=spec.controller_command,
                   mode=spec.mode,
                   rate_hz=float(spec.rate), duration_s=float(spec.duration),
                   domain_id=lease.domain_id, bag=str(bag_dir),
                   clock_period_steps=spec.clock_period, realtime_priority=priority,
                   wait_for_subscribers=spec.wait_for_subscribers,
                   control_timeout_steps=(spec.control_timeout_steps
                                          if spec.mode == 'realtime' else None),
                   realtime_priority_reason=priority_reason, composed=spec.composed,
                   disturbances=disturbance_summary(
                       disturbances, realisation if disturbances.active else None),
                   **limit_summary(spec, bag_dir),
                   network=spec.network().summary())
    if failed is not None:
        unwritten = write_summary(out, summary)
        raise ExperimentError(str(failed) + (f'\n{unwritten}' if unwritten else ''),
                              failed.exit_code, summary['fault'])
    summary.update(summary_metrics(bag_dir, step_of(summary['reference'])))
    # What an external controller published is known only where the plant vouches for it.
    unknown = (spec.controller_command is not None and spec.mode == 'realtime')
    mismatched = [name for name, c in summary['topics'].items()
                  if c['published'] != c['recorded']
                  and not (unknown and name == topics.CONTROL.name)]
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
