"""The topic table: the one place that names the graph's topics, types and roles.

Plain data (no rclpy import): nodes, the recorder, the orchestrator, the bag reader and
the analysis scripts all take names and types from here (``docs/graph.md``).
"""

from dataclasses import dataclass

__all__ = ['ROLES', 'Topic', 'CLOCK', 'STATE', 'TRUTH', 'REFERENCE', 'CONTROL', 'DIAGNOSTICS',
           'MEASURED', 'APPLIED', 'LINK', 'ROS_DIAGNOSTICS', 'READY', 'RECORDED_TOPICS',
           'DISTURBANCE_TOPICS', 'JOINT_STATE', 'TIMING', 'FAILURE', 'MEMBER_PREFIX',
           'member_topics', 'recorded_topics', 'topic_by_name']

JOINT_STATE = 'sensor_msgs/msg/JointState'
#: The roles of the standard graph; a node's ``graph_roles`` names those present.
ROLES = ('plant', 'reference', 'controller', 'recorder')


@dataclass(frozen=True)
class Topic:
    """One topic of the graph.

    Attributes
    ----------
    name : str
        Fully qualified topic name.
    type : str
        ROS type name, ``pkg/msg/Type``.
    publisher : str
        Role that publishes it.
    subscribers : tuple of str
        Roles that subscribe to it in the standard graph, once per subscription.
    content : str
        What the message holds.
    """

    name: str
    type: str
    publisher: str
    subscribers: tuple
    content: str


#: The reference's one /clock subscription serves its schedule (on each /clock it publishes
#: the references ahead) and sets its use_sim_time clock; the controller's is its use_sim_time
#: TimeSource's (cndsc_runtime.sim_clock).
CLOCK = Topic('/clock', 'rosgraph_msgs/msg/Clock', 'plant',
              ('reference', 'controller', 'recorder'),
              'simulation time t_k')
STATE = Topic('/plant/state', JOINT_STATE, 'plant', ('controller', 'recorder'),
              'name x1..xn, position = x(t_k)')
TRUTH = Topic('/plant/truth', JOINT_STATE, 'plant', ('recorder',),
              'name f1..fn, g1..gn, position = f_i(x̄_i(t_k)), g_i(x̄_i(t_k))')
REFERENCE = Topic('/reference', JOINT_STATE, 'reference', ('controller', 'recorder'),
                  'name yr, position = [y_r(t_k)], velocity = [dy_r/dt(t_k)]')
CONTROL = Topic('/control', JOINT_STATE, 'controller', ('plant', 'recorder'),
                'name u, effort = [u_k], stamp = t_k of the state it answers')
DIAGNOSTICS = Topic('/controller/diagnostics', JOINT_STATE, 'controller', ('recorder',),
                    'name per signal, position = values; frame_id = controller kind')
#: With disturbances on (cndsc_core.disturbances): what the controller received, which it
#: subscribes to instead of /plant/state (remapped); published only on delivered steps.
MEASURED = Topic('/plant/measured', JOINT_STATE, 'plant', ('controller', 'recorder'),
                 'name x1..xn, position = the sample delivered at t_k (noisy, delayed)')
#: With disturbances on: the input the plant applied over [t_k, t_{k+1}).
APPLIED = Topic('/plant/applied', JOINT_STATE, 'plant', ('recorder',),
                'name u_applied, d; effort = [u_held + d_k, d_k]')
#: With disturbances on: what the link did at step k (1.0 = yes, 0.0 = no).
LINK = Topic('/plant/link', JOINT_STATE, 'plant', ('recorder',),
             'name state_dropped, control_arrived (1.0 = yes), state_source_step (the step '
             'whose sample is delivered at t_k); position = values of step k')
#: Live real-time statistics of the plant (realtime mode; not recorded: wall-clock paced).
TIMING = Topic('/plant/timing', JOINT_STATE, 'plant', (),
               'name = statistics (fresh_control_ratio, latency_p99_us, ...), position = values')
#: Every node's health, the ROS convention (not recorded): once a second.
ROS_DIAGNOSTICS = Topic('/diagnostics', 'diagnostic_msgs/msg/DiagnosticArray', 'every node',
                        (), 'one DiagnosticStatus per report: level, message, key-values')
#: Start-up handshake (not recorded): each node announces that its publishers are matched.
READY = Topic('/cndsc/ready', 'std_msgs/msg/String', 'every node', ('plant',),
              'data = name of a node whose publishers are all matched')

#: A controller's failure (raised, broke the protocol, a non-finite u) or the plant's
#: fail-over (no /control in time, stale in real time), in a run with several controllers.
FAILURE = Topic('/controller/failure', JOINT_STATE, 'controller', ('plant', 'controller',
                                                                   'recorder'),
                'stamp = t_k of the step; frame_id = NAME: cause')
#: Prefix of a controller's own topics in a run with several (shadows, standbys, fallback).
MEMBER_PREFIX = '/shadow'


def member_topics(name: str) -> tuple[Topic, Topic]:
    """The own topics of controller ``name`` in a run with several: every step it is fed,
    its u and its diagnostics, whether it commands or not (the plant also reads the control
    of a blend's incoming controller)."""
    return (Topic(f'{MEMBER_PREFIX}/{name}/control', JOINT_STATE, 'controller',
                  ('recorder',), f'as {CONTROL.name}, of controller {name}'),
            Topic(f'{MEMBER_PREFIX}/{name}/diagnostics', JOINT_STATE, 'controller',
                  ('recorder',), f'as {DIAGNOSTICS.name}, of controller {name}'))


#: Everything the recorder writes to the bag, in this order.
RECORDED_TOPICS = (CLOCK, STATE, TRUTH, REFERENCE, CONTROL, DIAGNOSTICS)
#: Recorded too in a run with disturbances.
DISTURBANCE_TOPICS = (MEASURED, APPLIED, LINK)


def recorded_topics(disturbed: bool = False) -> tuple[Topic, ...]:
    """The topics the recorder writes: :data:`RECORDED_TOPICS`, and with disturbances on
    :data:`DISTURBANCE_TOPICS` after them."""
    return RECORDED_TOPICS + (DISTURBANCE_TOPICS if disturbed else ())


def topic_by_name(name: str) -> Topic:
    """The :class:`Topic` of a recorded topic name (a member's own topics too); KeyError if it
    is not in the table."""
    for topic in RECORDED_TOPICS + DISTURBANCE_TOPICS + (FAILURE,):
        if topic.name == name:
            return topic
    parts = name.split('/')
    if len(parts) == 4 and f'/{parts[1]}' == MEMBER_PREFIX and parts[2]:
        for topic in member_topics(parts[2]):
            if topic.name == name:
                return topic
    raise KeyError(name)
