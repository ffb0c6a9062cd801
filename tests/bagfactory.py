"""Synthetic rosbag2 bags written exactly the way the recorder writes them.

``rosbags.rosbag2.Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)``, one connection
per recorded topic with the ``Stores.ROS2_JAZZY`` typestore, CDR bytes from
``rclpy.serialization.serialize_message`` of real ``sensor_msgs/JointState`` and
``rosgraph_msgs/Clock`` messages, bag time = a wall-clock-like receive time in ns.

The signals are analytic so that tests can assert metrics exactly:

- ``y_r = sin t``, ``dy_r/dt = cos t``;
- ``e1 = E1_AMPLITUDE · sin t`` (``x1 = y_r + e1``), ``e2 = e3 = 0``;
- ``f_i = i · cos t``, ``f̂_i = f_i + FHAT_OFFSET[i]`` (so RMS(f̂_i − f_i) = |offset|);
- ``w_norm_i = i · (1 − exp(−t))``;
- ``u = U_AMPLITUDE · cos(2t)``.
"""

import json
import math
from pathlib import Path

import numpy as np
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from cndsc_core import topics
from cndsc_runtime.conversion import clock, joint_state, period_ns, state_names, truth_names

__all__ = ['E1_AMPLITUDE', 'FHAT_OFFSET', 'U_AMPLITUDE', 'WALL_START_NS', 'signals',
           'write_run', 'write_bag', 'write_foreign_bag', 'expected_metrics']

E1_AMPLITUDE = 0.01
FHAT_OFFSET = {1: 0.1, 2: -0.2, 3: 0.3}
U_AMPLITUDE = 4.0
WALL_START_NS = 1_765_000_000_000_000_000

_TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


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


def _diag_names(order, kind):
    names = []
    groups = ['e', 'f_hat', 'w_norm']
    if kind == 'dsc_pe':
        groups += ['nu', 'z', 'z_nn', 'x_hat']
    for group in groups:
        names += [f'{group}{i}' for i in range(1, order + 1)]
    return names


def write_run(run_dir, duration=2.0, rate=1000, order=3, kind='dsc_pe', omit=(),
              wall_period_ns=None, wall_start_ns=WALL_START_NS, summary=None):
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
        Controller kind written to the diagnostics ``frame_id``.
    omit : iterable of str
        Topic names to leave out of the bag entirely.
    wall_period_ns : int, optional
        Bag-time spacing of steps (default: the sim period, i.e. real time).
    wall_start_ns : int
        Bag time of step 0.
    summary : dict, optional
        Written as ``summary.json``.

    Returns
    -------
    pathlib.Path
        The bag directory.
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    bag = run_dir / 'bag'
    write_bag(bag, duration, rate, order, kind, omit, wall_period_ns, wall_start_ns)
    if summary is not None:
        (run_dir / 'summary.json').write_text(json.dumps(summary))
    return bag


def write_bag(bag, duration=2.0, rate=1000, order=3, kind='dsc_pe', omit=(),
              wall_period_ns=None, wall_start_ns=WALL_START_NS, topic_names=None):
    """Write one rosbag2 MCAP directory ``bag`` with the recorder's message layout.

    Per step the messages go in the lockstep order (clock, state, truth, reference,
    control, diagnostics), each 10 µs of bag time after the previous one.
    ``topic_names`` (optional) restricts the topics written.
    """
    dt_ns = period_ns(rate)
    wall_dt = dt_ns if wall_period_ns is None else int(wall_period_ns)
    steps = int(round(duration * rate))
    wanted = [tp for tp in topics.RECORDED_TOPICS
              if tp.name not in set(omit) and (topic_names is None or tp.name in topic_names)]
    diag = _diag_names(order, kind)
    xs, fg = state_names(order), truth_names(order)
    writer = Writer(Path(bag), version=9, storage_plugin=StoragePlugin.MCAP)
    with writer:
        conns = {tp.name: writer.add_connection(tp.name, tp.type, typestore=_TYPESTORE)
                 for tp in wanted}
        t_all = np.arange(steps + 1) * dt_ns * 1e-9
        sig = signals(t_all, order)
        zero = np.zeros_like(t_all)

        def rows(names):
            return np.column_stack([sig.get(n, zero) for n in names]).tolist()

        x_rows, fg_rows, diag_rows = rows(xs), rows(fg), rows(diag)
        yr, yr_dot, u = sig['yr'].tolist(), sig['yr_dot'].tolist(), sig['u'].tolist()
        builders = {
            topics.CLOCK.name: lambda k, ns: clock(ns),
            topics.STATE.name: lambda k, ns: joint_state(ns, xs, x_rows[k]),
            topics.TRUTH.name: lambda k, ns: joint_state(ns, fg, fg_rows[k]),
            topics.REFERENCE.name: lambda k, ns: joint_state(ns, ['yr'], [yr[k]], [yr_dot[k]]),
            topics.CONTROL.name: lambda k, ns: joint_state(ns, ['u'], effort=[u[k]]),
            topics.DIAGNOSTICS.name: lambda k, ns: joint_state(ns, diag, diag_rows[k],
                                                               frame_id=kind),
        }
        for k in range(steps + 1):
            ns = k * dt_ns
            wall = wall_start_ns + k * wall_dt
            for j, tp in enumerate(wanted):
                writer.write(conns[tp.name], wall + j * 10_000,
                             serialize_message(builders[tp.name](k, ns)))
    return Path(bag)


def write_foreign_bag(bag, count=10):
    """A valid rosbag2 MCAP bag that holds only ``/chatter`` (std_msgs/String)."""
    from std_msgs.msg import String

    writer = Writer(Path(bag), version=9, storage_plugin=StoragePlugin.MCAP)
    with writer:
        conn = writer.add_connection('/chatter', 'std_msgs/msg/String', typestore=_TYPESTORE)
        for k in range(count):
            writer.write(conn, WALL_START_NS + k * 1_000_000,
                         serialize_message(String(data=f'hello {k}')))
    return Path(bag)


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


def write_rosbags_run(run_dir, duration, rate, order=3, kind='dsc_pe'):
    """A synthetic run bag in the recorder's layout, serialized with rosbags (no rclpy):
    payloads without the trailing bytes of rclpy's serializer."""
    store = get_typestore(Stores.ROS2_JAZZY)
    JointState = store.types['sensor_msgs/msg/JointState']
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']
    Clock = store.types['rosgraph_msgs/msg/Clock']
    dt = round(1e9 / rate)
    steps = int(round(duration * rate))
    xs = [f'x{i}' for i in range(1, order + 1)]
    fg = [f'f{i}' for i in range(1, order + 1)] + [f'g{i}' for i in range(1, order + 1)]
    diag = [f'{g}{i}' for g in ('e', 'f_hat', 'w_norm', 'nu', 'z', 'z_nn', 'x_hat')
            for i in range(1, order + 1)]
    empty = np.zeros(0)

    def js(ns, names, pos=empty, vel=empty, eff=empty, frame=''):
        header = Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000),
                        frame_id=frame)
        return store.serialize_cdr(JointState(header=header, name=names, position=pos,
                                              velocity=vel, effort=eff), topics.JOINT_STATE)

    Path(run_dir).mkdir(parents=True, exist_ok=True)
    with Writer(Path(run_dir) / 'bag', version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = [writer.add_connection(tp.name, tp.type, typestore=store)
                 for tp in topics.RECORDED_TOPICS]
        for k in range(steps + 1):
            ns, t = k * dt, k * dt * 1e-9
            x = np.array([math.sin(t) + 0.01 * math.sin(t)] + [math.cos(t)] * (order - 1))
            payloads = [
                store.serialize_cdr(Clock(clock=Time(sec=ns // 10**9, nanosec=ns % 10**9)),
                                    topics.CLOCK.type),
                js(ns, xs, x), js(ns, fg, np.concatenate([x ** 2, np.ones(order)])),
                js(ns, ['yr'], np.array([math.sin(t)]), np.array([math.cos(t)])),
                js(ns, ['u'], eff=np.array([math.cos(2 * t)])),
                js(ns, diag, np.concatenate([[0.01 * math.sin(t)], np.zeros(order - 1),
                                             x ** 2 + 0.1, np.full(order, 1 - math.exp(-t)),
                                             np.zeros(4 * order)]), frame=kind),
            ]
            for j, (conn, data) in enumerate(zip(conns, payloads, strict=True)):
                writer.write(conn, 1_765_000_000_000_000_000 + ns + 10_000 * j, data)
    return Path(run_dir)
