"""What to run: an experiment's arguments (:class:`ExperimentSpec`), checked and resolved once
into a frozen :class:`ResolvedRun`.

:meth:`ExperimentSpec.resolve` reads each parameter file once, checks every argument (one line
naming the option or the file, exit 2) and derives what every consumer needs: the node
names, the plant order, the resolved controller, the disturbances, the network and the run's
own node sections. The graph run (:mod:`cndsc_tools.orchestration`), the in-process loop
(:mod:`cndsc_tools.inprocess`), comparisons and campaigns take the resolved run. No rclpy.
"""

import math
import shlex
import shutil
import subprocess
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from cndsc_core import schema, topics
from cndsc_core.actuator import ActuatorLimits, StateBounds
from cndsc_core.checks import ParameterError
from cndsc_core.controllers import ControllerError
from cndsc_core.disturbances import PARAMETER_NAMES, Disturbances, Realisation
from cndsc_core.live import LiveOptionError, LiveSettings, live_settings
from cndsc_core.plants import EXAMPLES
from cndsc_core.registry import ControllerSpec, controller_names, resolve
from cndsc_core.simulate import sample_count
from cndsc_core.switching import Member, Roster, Switch, Transfer, parse_switches
from cndsc_core.timebase import (
    CONTROL_TIMEOUT_STEPS,
    MAX_CONTROL_TIMEOUT_STEPS,
    period_ns,
    seconds,
)
from cndsc_tools.hosts import Network
from cndsc_tools.output_dir import OutputDirError, check_output_dir
from cndsc_tools.presets import (
    WILDCARD,
    ParamsFile,
    PresetError,
    example_presets,
    merge_parameters,
    read_params_file,
)
from cndsc_tools.supervision import ExperimentError

__all__ = ['ExperimentSpec', 'ResolvedRun', 'resolved', 'member_spec', 'GRAPH_NODES',
           'check_time_grid', 'check_step_timeout', 'check_controller_command', 'fifo_refused',
           'RUN_OPTIONS', 'EXTERNAL_CONTROLLER', 'RUN_MARKER']

ROLES = list(topics.ROLES)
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
    'controllers': '--standby, --shadow, --fallback', 'transfer': '--transfer',
    'switches': '--switch',
    'live_host': '--live', 'live_port': '--live', 'live_rate': '--live-rate',
    'live_wait': '--live-wait',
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
#: The recorder's live-view parameters, and their values without a live view.
LIVE_PARAMETERS = ('live_host', 'live_port', 'live_rate', 'live_wait')
NO_LIVE = {name: schema.RECORDER_NODE[name].default for name in LIVE_PARAMETERS}
#: The child's name (and log) of a controller given as a command.
EXTERNAL_CONTROLLER = 'external_controller'
#: Written into every run directory; --overwrite replaces only directories that hold it.
RUN_MARKER = 'run_params.yaml'


def check_controller_command(command: str, controller: str | None) -> None:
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


def check_time_grid(duration: float, rate: float) -> int:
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


def check_step_timeout(step_timeout: float) -> None:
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
        Real time: the plant stops the run when the control applied over a step is older than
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
    argv : str or None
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
    standby, shadows : tuple of str
        ``[NAME=]SPEC`` controllers beside the active one: configured and fed only once a
        switch activates them (``--standby``); fed every step, commands recorded, never
        applied (``--shadow``). NAME (default: the spec's name) tells two of one kind apart.
    fallback : str or None
        ``[NAME=]SPEC`` of the controller that takes over when the commanding one fails
        (``--fallback``).
    switches : tuple of str
        ``T=NAME`` switches in sim time (``--switch``).
    transfer : str
        Hand-over policy: none, warm or blend:T (``--transfer``;
        :class:`cndsc_core.switching.Transfer`).
    live : str or None
        ``[HOST:]PORT`` of a live view (``--live``: a Foxglove WebSocket server in the
        recorder, :mod:`cndsc_core.live`); None: none.
    live_rate : float or None
        Messages per topic per second of sim time for the viewer [Hz] (``--live-rate``;
        None: :data:`cndsc_core.live.DEFAULT_RATE_HZ`).
    live_wait : bool
        Step 0 waits until a viewer has subscribed to /plant/state (``--live-wait``).
    """

    example: int
    controller: str | None
    duration: float
    out: Path
    rate: float = 1000.0
    mode: str = 'lockstep'
    params: list[Path] = field(default_factory=list)
    overwrite: bool = False
    domain_id: int | None = None
    reference: str = 'sine'
    step_timeout: float = 5.0
    clock_period_steps: int | None = None
    realtime_priority: int | None = None
    wait_for_subscribers: int = 0
    control_timeout_steps: int = CONTROL_TIMEOUT_STEPS
    controller_command: str | None = None
    sibling_controllers: tuple[str, ...] = ()
    argv: str | None = None
    noise_std: tuple[float, ...] = (0.0,)
    input_disturbance: tuple[str, ...] = ()
    delay_steps: int = 0
    control_delay_steps: int = 0
    drop_prob: float = 0.0
    control_drop_prob: float = 0.0
    seed: int = 0
    u_max: float | None = None
    u_rate_max: float | None = None
    actuator_lag: float | None = None
    state_bounds: str = ''
    stop_on_violation: bool = False
    prefixes: tuple[str, ...] = ()
    peers: str = ''
    discovery: str = 'localhost'
    composed: bool = False
    standby: tuple[str, ...] = ()
    shadows: tuple[str, ...] = ()
    fallback: str | None = None
    switches: tuple[str, ...] = ()
    transfer: str = 'none'
    live: str | None = None
    live_rate: float | None = None
    live_wait: bool = False

    def resolve(self, output: bool = True) -> 'ResolvedRun':
        """Check every argument and resolve the run once.

        Parameters
        ----------
        output : bool
            Check ``out`` too (it must be new, or an earlier run's with ``overwrite``); an
            in-process run writes nothing and passes False.

        Returns
        -------
        ResolvedRun

        Raises
        ------
        ExperimentError
            Exit 2, one line naming the option or the file and what is wrong.
        """
        if self.example not in (1, 2, 3):
            raise ExperimentError(f'--example: must be 1, 2 or 3 (got {self.example})', 2)
        limits = self._limits()
        network = Network.from_options(self.prefixes, self.peers, self.discovery)
        inside = [role for role in network.prefixes
                  if self.composed and (role != 'controller' or self.controller_command is None)]
        if inside:
            raise ExperimentError(f'--prefix: {inside[0]} runs inside the one container process '
                                  'of --composed; only an external --controller-command takes '
                                  'a prefix there', 2)
        disturbances = self._disturbances()
        controller = None
        if self.controller_command is not None:
            check_controller_command(self.controller_command, self.controller)
            name = EXTERNAL_CONTROLLER
        else:
            try:
                controller = resolve(self.controller)
            except ControllerError as error:
                raise ExperimentError(f'--controller: {error}', 2) from None
            name = controller.name
        if self.mode not in MODES:
            raise ExperimentError(f'--mode: must be one of {", ".join(MODES)} '
                                  f'(got {self.mode})', 2)
        steps = check_time_grid(self.duration, self.rate)
        roster, members, switches, transfer = self._roster(name, controller, steps)
        check_step_timeout(self.step_timeout)
        try:
            presets = tuple(read_params_file(path)
                            for path in example_presets(self.example, self.reference))
        except PresetError as error:
            raise ExperimentError(str(error), 2) from None
        accepted = list(dict.fromkeys(['plant', 'reference', 'recorder', *controller_names(),
                                       *self.sibling_controllers, name, *members]))
        try:
            files = tuple(read_params_file(path, accepted) for path in self.params)
        except PresetError as error:
            raise ExperimentError(f'--params: {error}', 2) from None
        nodes = ('plant', 'reference', 'recorder') + (() if controller is None else (name,)) \
            + tuple(member for member in members if member != name)
        order = _plant_order(self.example, files)
        try:
            bounds = StateBounds.parse(self.state_bounds or '', order, self.stop_on_violation)
        except ParameterError as error:
            raise ExperimentError(f'--state-bounds: {str(error).partition(":")[2].strip()}',
                                  2) from None
        if self.stop_on_violation and not bounds.active:
            raise ExperimentError('--stop-on-violation: needs --state-bounds', 2)
        try:  # the port is checked where the run starts a server (output)
            live = live_settings(self.live, self.live_rate, self.live_wait, check_port=output)
        except LiveOptionError as error:
            raise ExperimentError(str(error), 2) from None
        run = ResolvedRun(
            spec=self, presets=presets, params=files, controller=controller,
            controller_name=name, nodes=nodes, plant_order=order,
            disturbances=disturbances, limits=limits, bounds=bounds, network=network,
            live=live, steps=steps,
            clock_period=self._clock_period(steps),
            wildcards=tuple(dict.fromkeys(n for f in files for n in f.wildcard)),
            roster=roster, members=members, switches=switches, transfer=transfer,
            aliases=_aliases(presets, members))
        if disturbances.active:
            try:
                disturbances.realise(run.plant_order, 0, 1.0)
            except ParameterError as error:
                raise ExperimentError(f'--noise-std: {str(error).partition(":")[2].strip()}',
                                      2) from None
        own = run.sections(Path(self.out) / 'bag', 0)
        for params_file in files:
            for node, section in params_file.sections.items():
                for parameter in section:
                    set_by_run = (any(parameter in values for values in own.values())
                                  if node == WILDCARD else parameter in own.get(node, {}))
                    if set_by_run or parameter == 'use_sim_time':
                        raise ExperimentError(
                            f'--params: {params_file.path}: {node}.{parameter} is set by the '
                            f'run (a value here would be overridden); use '
                            f'{RUN_OPTIONS[parameter]}', 2)
        if output:
            try:
                check_output_dir(self.out, self.overwrite, RUN_MARKER)
            except OutputDirError as error:
                raise ExperimentError(str(error), 2) from None
        if self.clock_period_steps is not None and not (
                isinstance(self.clock_period_steps, int)
                and 1 <= self.clock_period_steps <= max(1, steps)):
            raise ExperimentError(f'--clock-period-steps: must be a whole number from 1 to the '
                                  f'step count {steps} (got {self.clock_period_steps})', 2)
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
        return run

    def check(self) -> None:
        """:meth:`resolve`, for a caller that needs only its verdict."""
        self.resolve()

    def _roster(self, name: str, controller: ControllerSpec | None, steps: int
                ) -> tuple[Roster | None, dict[str, ControllerSpec], tuple[Switch, ...],
                           Transfer]:
        """The run's controllers (None: the active one alone), each member's resolved spec
        by node name, the switch schedule and the hand-over policy."""
        try:
            transfer = Transfer.parse(self.transfer)
        except ParameterError as error:
            raise ExperimentError(f'--{error}', 2) from None
        given = [(option, text) for option, texts in (('--standby', self.standby),
                                                      ('--shadow', self.shadows),
                                                      ('--fallback', (self.fallback,)))
                 for text in texts if text is not None]
        if not given:
            for option, value in (('--switch', self.switches),
                                  ('--transfer', self.transfer != 'none')):
                if value:
                    raise ExperimentError(f'{option}: needs a second controller in the run '
                                          '(--standby, --shadow or --fallback)', 2)
            return None, ({} if controller is None else {name: controller}), (), transfer
        if controller is None:
            raise ExperimentError(f'{given[0][0]}: the external --controller-command is not a '
                                  'lifecycle node; a run with it hosts no other controllers', 2)
        members = {name: controller}
        roles = [Member(name, 'active', controller.spec)]
        role_of = {'--standby': 'standby', '--shadow': 'shadow', '--fallback': 'fallback'}
        for option, text in given:
            member, sep, spec_text = text.rpartition('=')
            if sep and not member.isidentifier():
                raise ExperimentError(f'{option}: {text}: NAME must be a node name (letters, '
                                      'digits, _)', 2)
            try:
                member, spec = member_spec(text)
            except ControllerError as error:
                raise ExperimentError(f'{option}: {text}: {error}', 2) from None
            if member in GRAPH_NODES:
                raise ExperimentError(f'{option}: {text}: {member} is a node of the graph '
                                      f'already ({", ".join(GRAPH_NODES)}); give NAME=', 2)
            if member in members:
                what = ('the active one' if member == name else 'another controller of the run')
                raise ExperimentError(f'{option}: {text}: {member} is {what} already (NAME= '
                                      'tells two instances apart)', 2)
            members[member] = spec
            roles.append(Member(member, role_of[option], spec.spec))
        roster = Roster(tuple(roles))
        try:
            switches = parse_switches(self.switches, seconds(period_ns(self.rate)), steps,
                                      roster, transfer)
        except ParameterError as error:
            raise ExperimentError(f'--{error}', 2) from None
        return roster, members, switches, transfer

    def _disturbances(self) -> Disturbances:
        """The checked :class:`Disturbances`; ExperimentError (exit 2) names the option."""
        try:
            return Disturbances.from_parameters(
                **{name: getattr(self, name) for name in PARAMETER_NAMES})
        except ParameterError as error:
            name, _, rest = str(error).partition(':')
            option = RUN_OPTIONS.get(name.split('[')[0], name)
            raise ExperimentError(f'{option}: {rest.strip()}', 2) from None

    def _limits(self) -> ActuatorLimits:
        """The checked :class:`ActuatorLimits`; ExperimentError (exit 2) names the option."""
        values = {}
        for name in ('u_max', 'u_rate_max', 'actuator_lag'):
            value = getattr(self, name)
            if value is None:
                values[name] = 0.0
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value <= 0:
                raise ExperimentError(f'{RUN_OPTIONS[name]}: must be a finite number > 0 (got '
                                      f'{value!r})', 2)
            values[name] = float(value)
        return ActuatorLimits(**values)

    def _clock_period(self, steps: int) -> int:
        """P: /clock every P steps (--clock-period-steps; default 1, in real time 10)."""
        if self.clock_period_steps is not None:
            return self.clock_period_steps
        return 1 if self.mode == 'lockstep' else min(REALTIME_CLOCK_PERIOD_STEPS,
                                                     max(1, steps))

    def priority(self) -> tuple[int, str]:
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


#: Node names of the graph besides the controllers (a controller may not take one).
GRAPH_NODES = ('plant', 'reference', 'recorder', 'controller_manager')


def member_spec(text: str) -> tuple[str, ControllerSpec]:
    """(node name, resolved spec) of a ``[NAME=]SPEC`` entry (``--standby``, ``--shadow``,
    ``--fallback``, the campaign keys): NAME, else the spec's own name. ControllerError for a
    spec that does not resolve."""
    name, _, spec_text = text.rpartition('=')
    spec = resolve(spec_text)
    return name or spec.name, spec


def _aliases(presets: Iterable[ParamsFile], members: dict[str, ControllerSpec]
             ) -> dict[str, dict[str, Any]]:
    """The preset section of each member named apart from its kind (``NAME=SPEC``): its
    kind's preset values, under its own node name."""
    renamed = {member: spec.name for member, spec in members.items() if member != spec.name}
    merged = merge_parameters(list(presets), list(dict.fromkeys(renamed.values())))
    return {member: dict(merged.get(kind, {})) for member, kind in renamed.items()
            if merged.get(kind)}


def _plant_order(example: int, files: Iterable[ParamsFile]) -> int:
    """n of the plant: its example's, or (example 0 in a params file) len(f)."""
    plant = merge_parameters(files, ['plant'])['plant']
    example = plant.get('example', example)
    return len(EXAMPLES[example]['f']) if example else len(plant.get('f') or [])


@dataclass(frozen=True)
class ResolvedRun:
    """A checked run (:meth:`ExperimentSpec.resolve`): what every consumer derives from the
    arguments, derived once.

    Attributes
    ----------
    spec : ExperimentSpec
        The arguments it was resolved from.
    presets : tuple of ParamsFile
        The example's plant, controller and reference presets, first on every command line.
    params : tuple of ParamsFile
        The ``--params`` files, read once.
    controller : ControllerSpec or None
        The resolved controller; None for a ``controller_command``.
    controller_name : str
        The controller node's name (:data:`EXTERNAL_CONTROLLER` for a command).
    nodes : tuple of str
        The graph's node names (an external controller's is unknown and not among them).
    plant_order : int
        n, the plant's states.
    disturbances : Disturbances
    limits : ActuatorLimits
        The actuator's saturation, rate limit and lag (:mod:`cndsc_core.actuator`).
    bounds : StateBounds
        The state constraints.
    network : Network
    live : LiveSettings or None
        The live view (None: none).
    steps : int
        N: the run has states k = 0..N.
    clock_period : int
        P: /clock every P steps.
    wildcards : tuple of str
        Names the ``/**`` sections of ``params`` set.
    roster : Roster or None
        The run's controllers and their roles (None: the active one alone).
    members : dict
        Node name → resolved ControllerSpec of every cndsc controller of the run.
    switches : tuple of Switch
        The switch schedule on the step grid.
    transfer : Transfer
    aliases : dict
        Node name → preset values of a member named apart from its kind (written after the
        presets).
    """

    spec: 'ExperimentSpec'
    presets: tuple[ParamsFile, ...]
    params: tuple[ParamsFile, ...]
    controller: ControllerSpec | None
    controller_name: str
    nodes: tuple[str, ...]
    plant_order: int
    disturbances: Disturbances
    limits: ActuatorLimits
    bounds: StateBounds
    network: Network
    live: LiveSettings | None
    steps: int
    clock_period: int
    wildcards: tuple[str, ...]
    roster: Roster | None = None
    members: dict[str, ControllerSpec] = field(default_factory=dict)
    switches: tuple[Switch, ...] = ()
    transfer: Transfer = field(default_factory=Transfer)
    aliases: dict[str, dict[str, Any]] = field(default_factory=dict)

    @property
    def dt(self) -> float:
        """The step [s]."""
        return seconds(period_ns(self.spec.rate))

    @property
    def link_active(self) -> bool:
        """Whether the plant runs its link (disturbances or actuator limits on): then it
        publishes /plant/measured, /plant/applied and /plant/link."""
        return self.disturbances.active or self.limits.active

    def sections(self, bag_dir: Path, priority: int) -> dict[str, dict[str, Any]]:
        """The run's own node parameters, ``{node: {name: value}}``: written as the last
        params file, so they win over the presets."""
        spec, disturbances = self.spec, self.disturbances
        run = {'rate': float(spec.rate), 'graph_roles': ROLES, 'mode': spec.mode}
        clock = {'clock_period_steps': self.clock_period}
        # The critical path of a step: plant, controller, and the reference, whose bursts 2P
        # ahead the controller needs for every step.
        critical = {'realtime_priority': int(priority)}
        sections = {
            'plant': {**run, **clock, **critical, 'duration': float(spec.duration),
                      'step_timeout': float(spec.step_timeout),
                      'external_controller': spec.controller_command is not None,
                      'wait_for_subscribers': spec.wait_for_subscribers,
                      'control_timeout_steps': spec.control_timeout_steps,
                      **disturbances.parameters(), **self.limits.parameters(),
                      **self.bounds.parameters()},
            'reference': {**run, **clock, **critical, 'duration': float(spec.duration)},
            'recorder': {'output': str(bag_dir), 'graph_roles': ROLES,
                         'external_controller': spec.controller_command is not None,
                         'topics': [t.name for t in topics.recorded_topics(
                             self.link_active)],
                         **(NO_LIVE if self.live is None else self.live.parameters())},
        }
        for member, resolved_spec in self.members.items():
            sections[member] = {
                **run, **critical, 'step_timeout': float(spec.step_timeout),
                'controller': (spec.controller if member == self.controller_name
                               else resolved_spec.spec),
                'order': self.plant_order, 'state_drops': disturbances.drop_prob > 0}
        if self.roster is None and self.controller is not None:  # who may publish /control
            sections['plant']['controllers'] = [f'{self.controller_name}=active']
        if self.roster is not None:
            team = {'controllers': self.roster.parameter(), 'transfer': self.transfer.text()}
            for node in (*self.members, 'plant'):
                sections[node].update(team)
            sections['plant']['switches'] = [s.text(self.dt) for s in self.switches] or ['']
            sections['recorder']['topics'] += [
                t.name for member in self.roster.names for t in topics.member_topics(member)]
            sections['recorder']['topics'].append(topics.FAILURE.name)
            roles = ROLES + ['controller'] * (len(self.roster.members) - 1)
            for section in sections.values():
                section['graph_roles'] = roles
        if self.wildcards:
            for section in sections.values():
                section['wildcard_parameters'] = list(self.wildcards)
        return sections

    def node_parameters(self) -> dict[str, dict[str, Any]]:
        """What each node of the graph is given, ``{node: {name: value}}``: the presets, the
        ``--params`` files, then the run's own sections (:func:`merge_parameters`)."""
        own = ParamsFile(Path(RUN_MARKER), self.sections(Path(self.spec.out) / 'bag', 0))
        return merge_parameters([*self.presets, *self.alias_files(), *self.params, own],
                                self.nodes)

    def alias_files(self) -> tuple[ParamsFile, ...]:
        """The :attr:`aliases` as a parameter file (none without)."""
        return (ParamsFile(Path('aliases.yaml'), self.aliases),) if self.aliases else ()

    def realisation(self) -> Realisation | None:
        """The link's draws for the run's steps (None without the link: no disturbance and
        no actuator limit on)."""
        if not self.link_active:
            return None
        return self.disturbances.realise(self.plant_order, self.steps, self.dt)

    def origins(self, node: str, name: str) -> list[str]:
        """Where the ``--params`` files set parameter ``name`` of ``node``: 'FILE, section
        S' for each."""
        return [f'{f.path}, section {section}' for f in self.params
                for section in (node, WILDCARD) if name in f.sections.get(section, {})]

    def check_wildcards(self, declared: Iterable[str]) -> None:
        """A ``/**`` entry that no node declares (``declared``: every declared name) is a
        typo; raises ExperimentError (exit 2) naming it."""
        for params_file in self.params:
            unknown = sorted(set(params_file.wildcard) - set(declared))
            if unknown:
                raise ExperimentError(f'--params: {params_file.path}: section {WILDCARD}: '
                                      f'{unknown[0]} is a parameter of no node of this graph',
                                      2)


def resolved(run: ExperimentSpec | ResolvedRun, output: bool = True) -> ResolvedRun:
    """``run`` as a :class:`ResolvedRun`: as it is, or an ExperimentSpec resolved."""
    return run if isinstance(run, ResolvedRun) else run.resolve(output)


def fifo_refused(priority: int) -> str:
    """'' when a process of this user may use SCHED_FIFO at ``priority``, else the reason
    (tried in a throwaway child process)."""
    if not priority:
        return ''
    probe = subprocess.run(
        [sys.executable, '-c', 'import os, sys\ntry:\n    os.sched_setscheduler(0, '
         f'os.SCHED_FIFO, os.sched_param({int(priority)}))\nexcept OSError as e:\n'
         '    sys.exit(e.strerror)'], capture_output=True, text=True, timeout=30)
    return '' if probe.returncode == 0 else (probe.stderr.strip() or 'refused')


