"""Synthetic rosbag2 bags written the way the recorder writes them, without ROS.

``rosbags.rosbag2.Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)``, one connection
per recorded topic with the ``Stores.ROS2_JAZZY`` typestore, bag time = a wall-clock-like
receive time in ns. Payloads are serialized by rosbags (``Typestore.serialize_cdr``), which
gives the bytes the recorder stores for the same message (CDR as received from DDS); rclpy's
``serialize_message`` would not do: its buffer has trailing bytes that rosbags rejects.

The signals are analytic so that tests can assert metrics exactly:

- ``y_r = sin t``, ``dy_r/dt = cos t``;
- ``e1 = E1_AMPLITUDE · sin t`` (``x1 = y_r + e1``), ``e2 = e3 = 0``;
- ``f_i = i · cos t``, ``f̂_i = f_i + FHAT_OFFSET[i]`` (so RMS(f̂_i − f_i) = |offset|);
- ``w_norm_i = i · (1 − exp(−t))``;
- ``u = U_AMPLITUDE · cos(2t)``;
- any other diagnostic name (a custom controller's, e.g. ``u_p``) is 0.

Controllers other than the built-in ones: ``kind`` is any frame_id (``'pd_law'``) and
``diagnostics`` the names it publishes (``()``: the topic is recorded with 0 messages;
``omit=[topics.DIAGNOSTICS.name]``: no such topic in the bag).

A run with several controllers (:func:`write_team_bag`): /plant/state carries each step's
token in its frame_id, no /controller/diagnostics, and every member NAME its own
``/shadow/NAME/control`` (u + :data:`MEMBER_U_OFFSET` [NAME]) and
``/shadow/NAME/diagnostics`` (f̂_i = f_i + FHAT_OFFSET[i] + :data:`MEMBER_FHAT_OFFSET` [NAME])
on the steps it answered.
"""

import json
import math
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from cndsc_core import topics
from cndsc_core.timebase import NS_PER_S, period_ns, seconds

__all__ = ['E1_AMPLITUDE', 'FHAT_OFFSET', 'U_AMPLITUDE', 'WALL_START_NS', 'TYPESTORE',
           'MEMBER_U_OFFSET', 'MEMBER_FHAT_OFFSET', 'signals', 'joint_state', 'clock',
           'serialize', 'write_messages', 'write_run', 'write_bag', 'write_team_bag',
           'write_foreign_bag', 'expected_metrics']

E1_AMPLITUDE = 0.01
FHAT_OFFSET = {1: 0.1, 2: -0.2, 3: 0.3}
U_AMPLITUDE = 4.0
WALL_START_NS = 1_765_000_000_000_000_000

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
_T = TYPESTORE.types


def signals(t, order=3):
    """The analytic signals at sim times ``t`` (array), as a dict of arrays."""
    t = np.asarray(t, dtype=float)
    out = {'yr': np.sin(t), 'yr_dot': np.cos(t), 'e1': E1_AMPLITUDE * np.sin(t),
           'u': U_AMPLITUDE * np.cos(2 * t)}
    out['x1'] = out['yr'] + out['e1']
    for i in range(2, order + 1):
        out[f'x{i}'] = 0.5 * i * np.cos(t)
        out[f'e{i}'] = np.zeros_like(t)
    for i in range(1, order + 1):
        out[f'f{i}'] = i * np.cos(t)
        out[f'g{i}'] = np.ones_like(t)
        out[f'f_hat{i}'] = out[f'f{i}'] + FHAT_OFFSET.get(i, 0.0)
        out[f'w_norm{i}'] = i * (1.0 - np.exp(-t))
    return out


def _time(ns):
    return _T['builtin_interfaces/msg/Time'](sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def joint_state(ns, names, position=(), velocity=(), effort=(), frame_id=''):
    """A sensor_msgs/JointState (rosbags' message class) stamped ``ns``."""
    header = _T['std_msgs/msg/Header'](stamp=_time(ns), frame_id=frame_id)
    return _T[topics.JOINT_STATE](header=header, name=list(names),
                                  position=np.asarray(position, dtype=np.float64),
                                  velocity=np.asarray(velocity, dtype=np.float64),
                                  effort=np.asarray(effort, dtype=np.float64))


def clock(ns):
    """A rosgraph_msgs/Clock (rosbags' message class) at ``ns``."""
    return _T[topics.CLOCK.type](clock=_time(ns))


def serialize(message, little_endian=True):
    """CDR bytes of a rosbags message, as the recorder would store them."""
    return bytes(TYPESTORE.serialize_cdr(message, message.__msgtype__,
                                         little_endian=little_endian))


def write_messages(bag, payloads_by_topic, types=None):
    """A rosbag2 MCAP directory with the given payloads, 1 µs of bag time apart per topic.

    Parameters
    ----------
    bag : path-like
        The directory to create.
    payloads_by_topic : dict
        Topic → list of CDR payloads (bytes).
    types : dict, optional
        Topic → ROS type name (default: the topic table's type).
    """
    types = types or {}
    with Writer(Path(bag), version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for name, payloads in payloads_by_topic.items():
            msgtype = types.get(name) or topics.topic_by_name(name).type
            conn = writer.add_connection(name, msgtype, typestore=TYPESTORE)
            for k, data in enumerate(payloads):
                writer.write(conn, WALL_START_NS + k * 1000, data)
    return Path(bag)


def _diag_names(order, kind):
    names = []
    groups = ['e', 'f_hat', 'w_norm']
    if kind == 'dsc_pe':
        groups += ['nu', 'z', 'z_nn', 'x_hat']
    for group in groups:
        names += [f'{group}{i}' for i in range(1, order + 1)]
    return names


def write_run(run_dir, duration=2.0, rate=1000, order=3, kind='dsc_pe', omit=(),
              wall_period_ns=None, wall_start_ns=WALL_START_NS, summary=None,
              diagnostics=None):
    """Write ``run_dir/bag`` (and ``summary.json`` if ``summary`` is a dict).

    Parameters
    ----------
    run_dir : path-like
        Run directory; created.
    duration : float
        Simulated seconds; steps k = 0..N with N = duration · rate.
    rate : int
        Steps per simulated second.
    order : int
        Plant order n.
    kind : str
        Controller name written to the diagnostics ``frame_id`` (any string).
    omit : iterable of str
        Topic names to leave out of the bag entirely.
    wall_period_ns : int, optional
        Bag-time spacing of steps (default: the sim period, i.e. real time).
    wall_start_ns : int
        Bag time of step 0.
    summary : dict, optional
        Written as ``summary.json``.
    diagnostics : sequence of str, optional
        The diagnostic names the controller publishes (default: those of a DSC controller,
        with DSC-PE's extra ones for ``kind='dsc_pe'``); empty: the diagnostics topic is in
        the bag with no messages.

    Returns
    -------
    pathlib.Path
        The bag directory.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    bag = run_dir / 'bag'
    write_bag(bag, duration, rate, order, kind, omit, wall_period_ns, wall_start_ns,
              diagnostics=diagnostics)
    if summary is not None:
        (run_dir / 'summary.json').write_text(json.dumps(summary))
    return bag


def write_bag(bag, duration=2.0, rate=1000, order=3, kind='dsc_pe', omit=(),
              wall_period_ns=None, wall_start_ns=WALL_START_NS, topic_names=None,
              little_endian=True, diagnostics=None):
    """Write one rosbag2 MCAP directory ``bag`` with the recorder's message layout.

    Per step the messages go in the lockstep order (clock, state, truth, reference,
    control, diagnostics), each 10 µs of bag time after the previous one.
    ``topic_names`` (optional) restricts the topics written; ``little_endian=False`` writes
    big-endian CDR (valid, though no DDS on this machine produces it); ``diagnostics`` as
    for :func:`write_run`.
    """
    dt_ns = period_ns(rate)
    wall_dt = dt_ns if wall_period_ns is None else int(wall_period_ns)
    steps = int(round(duration * rate))
    wanted = [tp for tp in topics.RECORDED_TOPICS
              if tp.name not in set(omit) and (topic_names is None or tp.name in topic_names)]
    diag = _diag_names(order, kind) if diagnostics is None else list(diagnostics)
    xs = [f'x{i}' for i in range(1, order + 1)]
    fg = [f'f{i}' for i in range(1, order + 1)] + [f'g{i}' for i in range(1, order + 1)]
    t_all = seconds(np.arange(steps + 1) * dt_ns)
    sig = signals(t_all, order)
    zero = np.zeros_like(t_all)

    def rows(names):
        return np.column_stack([sig.get(n, zero) for n in names])

    x_rows, fg_rows = rows(xs), rows(fg)
    diag_rows = rows(diag) if diag else None
    yr, yr_dot, u = sig['yr'], sig['yr_dot'], sig['u']
    builders = {
        topics.CLOCK.name: lambda k, ns: clock(ns),
        topics.STATE.name: lambda k, ns: joint_state(ns, xs, x_rows[k]),
        topics.TRUTH.name: lambda k, ns: joint_state(ns, fg, fg_rows[k]),
        topics.REFERENCE.name: lambda k, ns: joint_state(ns, ['yr'], yr[k:k + 1],
                                                         yr_dot[k:k + 1]),
        topics.CONTROL.name: lambda k, ns: joint_state(ns, ['u'], effort=u[k:k + 1]),
        topics.DIAGNOSTICS.name: lambda k, ns: joint_state(ns, diag, diag_rows[k],
                                                           frame_id=kind),
    }
    with Writer(Path(bag), version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {tp.name: writer.add_connection(tp.name, tp.type, typestore=TYPESTORE)
                 for tp in wanted}
        for k in range(steps + 1):
            ns = k * dt_ns
            wall = wall_start_ns + k * wall_dt
            for j, tp in enumerate(wanted):
                if tp.name == topics.DIAGNOSTICS.name and not diag:
                    continue  # a controller that publishes no diagnostics: 0 messages
                writer.write(conns[tp.name], wall + j * 10_000,
                             serialize(builders[tp.name](k, ns), little_endian))
    return Path(bag)


#: A member's u minus the applied u of :func:`signals`, and its f̂_i's extra offset (0 for
#: a name not listed).
MEMBER_U_OFFSET = {'shadow': 0.5}
MEMBER_FHAT_OFFSET = {'shadow': 0.05}


def write_team_bag(bag, tokens, answered, duration=2.0, rate=1000, order=3):
    """A run with several controllers: ``tokens`` (one str per step k = 0..N) on
    /plant/state's frame_id, and per member name of ``answered`` (name → bool array, the
    steps it answered) its own topics; /control is the applied u of :func:`signals`.
    """
    dt_ns = period_ns(rate)
    steps = int(round(duration * rate))
    assert len(tokens) == steps + 1
    t = seconds(np.arange(steps + 1) * dt_ns)
    sig = signals(t, order)
    xs = [f'x{i}' for i in range(1, order + 1)]
    fg = [f'f{i}' for i in range(1, order + 1)] + [f'g{i}' for i in range(1, order + 1)]
    diag = _diag_names(order, 'dsc_pe')
    payloads = {topics.CLOCK.name: [], topics.STATE.name: [], topics.TRUTH.name: [],
                topics.REFERENCE.name: [], topics.CONTROL.name: []}
    for name in answered:
        for topic in topics.member_topics(name):
            payloads[topic.name] = []
    for k in range(steps + 1):
        ns = k * dt_ns
        payloads[topics.CLOCK.name].append(serialize(clock(ns)))
        payloads[topics.STATE.name].append(serialize(joint_state(
            ns, xs, [sig[x][k] for x in xs], frame_id=tokens[k])))
        payloads[topics.TRUTH.name].append(serialize(joint_state(ns, fg,
                                                                 [sig[n][k] for n in fg])))
        payloads[topics.REFERENCE.name].append(serialize(joint_state(
            ns, ['yr'], [sig['yr'][k]], [sig['yr_dot'][k]])))
        payloads[topics.CONTROL.name].append(serialize(joint_state(
            ns, ['u'], effort=[sig['u'][k]], frame_id=tokens[k].split('>')[0])))
        for name, steps_answered in answered.items():
            if not steps_answered[k]:
                continue
            control, diagnostics = (topic.name for topic in topics.member_topics(name))
            payloads[control].append(serialize(joint_state(
                ns, ['u'], effort=[sig['u'][k] + MEMBER_U_OFFSET.get(name, 0.0)], frame_id=name)))
            values = [sig.get(n, np.zeros_like(t))[k]
                      + (MEMBER_FHAT_OFFSET.get(name, 0.0) if n.startswith('f_hat') else 0.0)
                      for n in diag]
            payloads[diagnostics].append(serialize(joint_state(ns, diag, values,
                                                               frame_id='dsc_pe')))
    return write_messages(bag, payloads)


def write_foreign_bag(bag, count=10):
    """A valid rosbag2 MCAP bag that holds only ``/chatter`` (std_msgs/String)."""
    string = _T['std_msgs/msg/String']
    return write_messages(bag, {'/chatter': [serialize(string(data=f'hello {k}'))
                                             for k in range(count)]},
                          types={'/chatter': 'std_msgs/msg/String'})


def expected_metrics(duration=2.0, rate=1000, order=3):
    """The metrics the analysis should find for :func:`write_run`'s bag (analytic/discrete)."""
    steps = int(round(duration * rate))
    t = np.arange(steps + 1) / rate
    sig = signals(t, order)
    e1 = sig['e1']
    half = t >= duration / 2
    after = t >= 1.0
    out = {
        # continuous: RMS of 0.01 sin t over [0, T] = 0.01 sqrt(1/2 - sin(2T)/(4T))
        'rms_e1_analytic': E1_AMPLITUDE * math.sqrt(0.5 - math.sin(2 * duration) / (4 * duration)),
        'rms_e1': float(np.sqrt(np.mean(e1 ** 2))),
        'rms_e1_second_half': float(np.sqrt(np.mean(e1[half] ** 2))),
        'max_abs_e1_after_1s': float(np.max(np.abs(e1[after]))) if after.any() else None,
        # ∫ |0.01 sin t| dt over [0, T] for T <= π is 0.01 (1 - cos T)
        'iae_e1_analytic': E1_AMPLITUDE * (1 - math.cos(duration)),
        'max_abs_u': float(np.max(np.abs(sig['u']))),
    }
    for i in range(1, order + 1):
        out[f'rms_f_err{i}'] = abs(FHAT_OFFSET.get(i, 0.0))
        out[f'final_w_norm{i}'] = float(sig[f'w_norm{i}'][-1])
    return out
