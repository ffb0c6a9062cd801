"""Every node parameter, declared once: name, type (that of the default), default, description
and range.

The nodes declare their parameters from these tables (``cndsc_runtime.parameters.
declare_table``), the in-process stand-in checks the values it builds from against them, the
orchestrator takes its ranges and the command line its choices from them, and
docs/parameters.md's tables are written from them (:mod:`cndsc_core.parameter_docs`).
Adding a node parameter is one :class:`Parameter` line in its node's table, plus its use.
No ROS import.
"""

from collections.abc import Iterable
from dataclasses import dataclass, replace
from typing import Any

from cndsc_core import live, topics
from cndsc_core.checks import declared_value
from cndsc_core.reference import REFERENCE_KINDS
from cndsc_core.timebase import CONTROL_TIMEOUT_STEPS, MAX_CONTROL_TIMEOUT_STEPS

__all__ = ['Parameter', 'table', 'pick', 'MODES', 'EXECUTOR_KINDS', 'IMPLICIT_PARAMETERS',
           'RUN_PARAMETERS', 'EVERY_NODE', 'PLANT_PARAMETERS', 'DISTURBANCE_PARAMETERS',
           'LIMIT_PARAMETERS',
           'PLANT_NODE', 'REFERENCE_PARAMETERS', 'KIND_PARAMETERS', 'REFERENCE_NODE',
           'CONTROLLER_NODE', 'FEEDER_NODE', 'RECORDER_NODE', 'NODE_TABLES', 'node_table']


@dataclass(frozen=True)
class Parameter:
    """One declared parameter: of a node, or of a controller (its ``PARAMETERS``).

    Attributes
    ----------
    name : str
        Parameter name (in the node's ``--params`` section).
    default : bool, int, float, str or list of them
        Its value when not given; its type is the parameter's (an integer is accepted where
        a float is meant).
    description : str
        What it is, with symbol and unit (the ROS descriptor's description).
    low, high : float, optional
        Inclusive bounds of every value.
    above : float, optional
        Exclusive lower bound of every value (a rule "> 0").
    choices : tuple, optional
        Allowed values of every element.
    """

    name: str
    default: object
    description: str
    low: float | None = None
    high: float | None = None
    above: float | None = None
    choices: tuple | None = None

    def check(self, value: object) -> object:
        """``value`` checked as the nodes check it (:func:`cndsc_core.checks.declared_value`);
        returns it (floats where meant), raises ParameterError naming the parameter."""
        return declared_value(self.name, value, self.default, self.low, self.high,
                              self.above, self.choices)

    def but(self, **changes: Any) -> 'Parameter':
        """This parameter with some fields changed (e.g. another default)."""
        return replace(self, **changes)


def table(*parameters: Parameter) -> dict:
    """name -> :class:`Parameter`, in the order given (a name given twice is an error)."""
    named = {}
    for parameter in parameters:
        if parameter.name in named:
            raise ValueError(f'{parameter.name}: declared twice')
        named[parameter.name] = parameter
    return named


def pick(parameters: dict, *names: str) -> list:
    """The entries ``names`` of the table ``parameters``, as a list in that order."""
    return [parameters[name] for name in names]


#: The stepping modes of the graph.
MODES = ('lockstep', 'realtime')
#: The rclpy executors a node can spin on (``cndsc_runtime.process.EXECUTORS``).
EXECUTOR_KINDS = ('events', 'single')
#: Parameters every rclpy node declares by itself.
IMPLICIT_PARAMETERS = ('use_sim_time', 'start_type_description_service')

#: The run-level parameters, one meaning in every node that has them (the run sets most).
RUN_PARAMETERS = table(
    Parameter('rate', 1000.0, 'step rate 1/dt of the plant [Hz]', 1.0, 1e6),
    Parameter('duration', 20.0, 'simulated time [s]; N = duration·rate steps', 1e-6, 1e6),
    Parameter('mode', 'lockstep', 'lockstep (the plant waits for each /control, the controller '
              'answers every step in order) or realtime (the plant steps on the wall clock, '
              'the controller answers the newest state; a skipped step has no /clock)',
              choices=MODES),
    Parameter('step_timeout', 5.0, 'wall time [s] to wait for what a step needs (the plant '
              'and the feeder: its /control; the controller: the partner of a state or '
              'reference)', 0.01, 3600.0),
    Parameter('start_timeout', 60.0, 'wall time [s] to wait for the graph to be matched',
              0.1, 3600.0),
    Parameter('clock_period_steps', 1, 'the plant publishes /clock every this many steps (P; '
              'on each /clock the reference publishes the references ahead; the reference\'s '
              'must equal the plant\'s)', 1, 1000000),
    Parameter('graph_roles', list(topics.ROLES), 'roles present in the graph (sets the '
              'subscriptions to wait for)', choices=tuple(topics.ROLES)),
    Parameter('executor', 'events', 'rclpy executor: events (EventsExecutor, fastest here) or '
              'single (SingleThreadedExecutor)', choices=EXECUTOR_KINDS),
    Parameter('realtime_priority', 0, 'SCHED_FIFO priority of all the node\'s threads (1-99; '
              '0 = the normal time-sharing scheduler)', 0, 99),
    Parameter('wildcard_parameters', [''], 'names set in /** sections of the parameter files '
              '(set by the run): a node that does not declare one ignores it'),
    Parameter('controllers', [''], 'the run\'s controllers as NAME=ROLE entries, ROLE active, '
              'standby, shadow or fallback (set by the run; empty: the one controller alone)'),
    Parameter('transfer', 'none', 'hand-over at a switch: none (the incoming controller starts '
              'from its initial state), warm (to a shadow, its law live) or blend:T (u ramps '
              'from the outgoing to the incoming command over T s)'),
)
#: What every node declares last (``declare_roles`` and ``finish_parameters``).
EVERY_NODE = table(*pick(RUN_PARAMETERS, 'graph_roles', 'executor', 'realtime_priority',
                         'wildcard_parameters'))

#: The plant node's parameters that define the plant and its integration.
PLANT_PARAMETERS = table(
    Parameter('example', 1, 'paper example 1-3 (Section VI); 0 = use f, g', 0, 3),
    Parameter('f', [''], 'f_1..f_n as expressions in x1..xi (example 0 only)'),
    Parameter('g', [''], 'g_1..g_n as expressions in x1..xi (example 0 only)'),
    Parameter('x0', [0.0], 'initial state x(0), one value per state (a single value is used '
              'for every state)'),
    Parameter('substeps', 1, 'RK4 sub-steps per sample', 1, 1000),
    Parameter('g_factor', [1.0], 'model mismatch: factor on the true g_i, one value or one per '
              'state (the controller keeps its nominal g_i)'),
)
#: The plant's disturbance parameters (:meth:`cndsc_core.disturbances.Disturbances.
#: from_parameters` checks them together).
DISTURBANCE_PARAMETERS = table(
    Parameter('noise_std', [0.0], 'measurement noise σ on what the controller receives, one '
              'value or one per state', low=0.0),
    Parameter('input_disturbance', [''], 'input disturbances added to u, summed: '
              'step:amplitude=A,time=T, sine:amplitude=A,frequency=W, noise:std=S[,cutoff=F], '
              'impulse:amplitude=A,time=T (empty: none)'),
    Parameter('delay_steps', 0, 'delay of the state, plant → controller [steps]', 0, 1000000),
    Parameter('control_delay_steps', 0, 'delay of the control, controller → plant [steps]',
              0, 1000000),
    Parameter('drop_prob', 0.0, 'probability that a step\'s state is dropped (the controller '
              'holds its last one), in [0, 1)', 0.0),
    Parameter('control_drop_prob', 0.0, 'probability that a step\'s control is dropped (the '
              'plant holds its last u), in [0, 1)', 0.0),
    Parameter('seed', 0, 'seed of every random draw of the disturbances', 0, 2**62),
)
#: The plant's actuator limits and state constraints (:mod:`cndsc_core.actuator`).
LIMIT_PARAMETERS = table(
    Parameter('u_max', 0.0, 'actuator saturation |u| <= u_max, applied after the rate limit '
              'and the lag (0: none)', 0.0, 1e12),
    Parameter('u_rate_max', 0.0, 'actuator rate limit |du/dt| <= R [1/s], on u_held + d '
              '(0: none)', 0.0, 1e15),
    Parameter('actuator_lag', 0.0, 'time constant τ [s] of a first-order actuator lag, exact '
              'for the input held over a step (0: none)', 0.0, 1e6),
    Parameter('state_bounds', [''], 'state constraints: xi=LOW:HIGH entries, LOW < HIGH (e.g. '
              'x1=-1.2:1.2; empty: none)'),
    Parameter('stop_on_violation', False, 'end the run (exit 1, status violated) at the first '
              'published state outside its bounds'),
)
#: A run whose controller is an outside command (run_experiment --controller-command).
EXTERNAL_CONTROLLER = Parameter('external_controller', False, 'the controller is not a cndsc '
                                'node: start once its /control publisher is matched, without '
                                'its ready announcement')
#: The plant node (plant_node.py), in the order it declares them.
PLANT_NODE = table(
    *PLANT_PARAMETERS.values(),
    *pick(RUN_PARAMETERS, 'rate', 'duration', 'step_timeout', 'start_timeout',
          'clock_period_steps', 'mode'),
    Parameter('wait_for_subscribers', 0, 'step 0 also waits until this many subscriptions '
              'outside the graph (a viewer, a recorder on another host) have matched '
              '/plant/state', 0, 1000),
    EXTERNAL_CONTROLLER,
    Parameter('control_timeout_steps', CONTROL_TIMEOUT_STEPS, 'real time: stop the run when '
              'the control applied over a step is older than this many periods, from step 0 '
              '(0: no watchdog)', 0, MAX_CONTROL_TIMEOUT_STEPS),
    *DISTURBANCE_PARAMETERS.values(),
    *LIMIT_PARAMETERS.values(),
    *pick(RUN_PARAMETERS, 'controllers', 'transfer'),
    Parameter('switches', [''], 'scheduled switches T=NAME (T in s of sim time, on the step '
              'grid, increasing; NAME in controllers)'),
)

#: The reference node's parameters that define the signal: the kind, and every kind's own
#: (:data:`KIND_PARAMETERS`).
REFERENCE_PARAMETERS = table(
    Parameter('kind', 'sine', 'reference signal', choices=tuple(REFERENCE_KINDS)),
    Parameter('amplitude', 1.0, 'amplitude A / step height (filtered_step, step)'),
    Parameter('frequency', 1.0, 'angular frequency ω [rad/s] (sine)', above=0, high=1e9),
    Parameter('phase', 0.0, 'phase [rad] (sine)'),
    Parameter('offset', 0.0, 'constant offset'),
    Parameter('amplitudes', [1.0, 0.5], 'A_j (sum_of_sines)'),
    Parameter('frequencies', [1.0, 2.0], 'ω_j [rad/s] (sum_of_sines)', above=0, high=1e9),
    Parameter('phases', [0.0, 0.0], 'φ_j [rad] (sum_of_sines)'),
    Parameter('step_time', 1.0, 'step time t0 [s] (filtered_step, step)', 0.0, 1e9),
    Parameter('bandwidth', 2.0, 'filter corner ω [rad/s] (filtered_step)', above=0, high=1e9),
)
#: The parameters of each reference kind (the reference refuses the others).
KIND_PARAMETERS = {
    'sine': ('amplitude', 'frequency', 'phase', 'offset'),
    'sum_of_sines': ('amplitudes', 'frequencies', 'phases', 'offset'),
    'filtered_step': ('amplitude', 'step_time', 'bandwidth', 'offset'),
    'step': ('amplitude', 'step_time', 'offset'),
}
#: The reference node (reference_node.py).
REFERENCE_NODE = table(
    *REFERENCE_PARAMETERS.values(),
    *pick(RUN_PARAMETERS, 'rate', 'duration', 'clock_period_steps', 'mode'),
)

#: The controller node (controller_node.py) besides its controller's own parameters; the
#: default of ``controller`` is the node's name.
CONTROLLER_NODE = table(
    Parameter('controller', '', 'controller spec: a registered name, PATH.py:CLASS or '
              'module:CLASS (default: the node\'s name)'),
    Parameter('order', 0, 'plant order n (0: from the known gains of a DSC kind)', 0, 1000),
    *pick(RUN_PARAMETERS, 'rate', 'step_timeout', 'mode'),
    Parameter('state_drops', False, 'the link drops states (set by the run): in lockstep a '
              'step without one is held, as in real time'),
    Parameter('inject_delay_s', 0.0, 'test knob: busy-wait this long [s] before publishing '
              'each /control', 0.0, 10.0),
    *pick(RUN_PARAMETERS, 'controllers', 'transfer'),
)

#: The re-evaluation feeder (feeder_node.py).
FEEDER_NODE = table(
    Parameter('source', '', 'recorded bag directory whose inputs to feed'),
    RUN_PARAMETERS['step_timeout'],
    RUN_PARAMETERS['start_timeout'].but(default=30.0),
)

#: The recorder (recorder_node.py).
RECORDER_NODE = table(
    Parameter('output', '', 'bag directory to create (must not exist)'),
    Parameter('topics', [t.name for t in topics.RECORDED_TOPICS],
              'topics to record (from the topic table)'),
    Parameter('live_port', 0, 'TCP port of the live view, a Foxglove WebSocket server that '
              'serves every recorded topic as it arrives (0: no live view)', 0, 65535),
    Parameter('live_host', live.DEFAULT_HOST, 'address the live view listens on (127.0.0.1: '
              'this machine only; 0.0.0.0: every interface)'),
    Parameter('live_rate', live.DEFAULT_RATE_HZ, 'live view: per topic, the first message of '
              'each 1/live_rate of sim time (header stamps) goes to the viewer [Hz]',
              above=0.0, high=live.MAX_RATE_HZ),
    Parameter('live_wait', False, 'the recorder announces ready (and step 0 waits) only once a '
              'live viewer has subscribed to /plant/state'),
    EXTERNAL_CONTROLLER.but(description='the controller is not a cndsc node: announce ready '
                            'only once /control has a publisher matched (it announces nothing '
                            'itself)'),
)

#: Each node's own table (without :data:`EVERY_NODE`), by role.
NODE_TABLES = {'plant': PLANT_NODE, 'reference': REFERENCE_NODE, 'controller': CONTROLLER_NODE,
               'feeder': FEEDER_NODE, 'recorder': RECORDER_NODE}


def node_table(node: str, controller_parameters: Iterable[Parameter] = ()) -> dict:
    """Every parameter the node of role ``node`` declares: its table, a controller's own
    ``controller_parameters`` (:class:`Parameter`, the controller node only), then
    :data:`EVERY_NODE`."""
    return table(*NODE_TABLES[node].values(), *controller_parameters, *EVERY_NODE.values())
