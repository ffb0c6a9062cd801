#!/usr/bin/env python3
"""Open-loop re-evaluation: feed a recorded run's /plant/state and /reference to a controller
node and compare its control and function estimates with the recorded ones.

A controller node (``--controller``) and a recorder node run as child processes on a leased
ROS domain; this script is the feeder, standing in for the plant and the reference (it has
their roles in ``graph_roles``, so the controller announces ready only once its /control
reaches both the recorder and the feeder). Lockstep: for each recorded step k the feeder
publishes the recorded /reference and /plant/state bytes of t_k, then waits for the
controller's /control of t_k before feeding k+1 — deterministic, no timing dependence.

Writes into DIR: ``bag/`` (the fed /plant/state and /reference, the new /control and
/controller/diagnostics), ``comparison.md``, ``comparison.json``, ``comparison.png``,
``run_params.yaml`` and ``logs/``. Re-evaluating a DSC-PE bag with ``dsc_pe`` reproduces the
recorded /control exactly; ``dsc_classic`` shows what the baseline would have commanded
on the same trajectory.

Exit codes: 0 done; 2 bad input (one line on stderr, nothing written); 1 a node failed or
a step timed out (DIR stays, with the node logs); 130 / 143 interrupted.
"""

import argparse
import datetime
import math
import os
import queue
import shlex
import shutil
import signal
import sys
import time
from pathlib import Path

from cndsc_analysis.analysis import load_summary
from cndsc_analysis.bag import BagError, header_stamp_ns, open_bag_dir, read_raw, read_run
from cndsc_analysis.reports import (
    plot_reevaluation,
    reevaluation_comparison,
    reevaluation_markdown,
    write_json,
)
from cndsc_core import topics
from cndsc_core.timebase import period_ns
from cndsc_tools.orchestration import (
    NODE_MODULES,
    Child,
    DomainLease,
    ExperimentError,
    ros_environment,
)
from cndsc_tools.output_dir import OutputDirError, check_output_dir
from cndsc_tools.presets import PresetError, check_params_file, preset_path, write_params_file

PROG = 'reevaluate.py'
MARKER = '.reevaluate'
CONTROLLERS = ('dsc_pe', 'dsc_classic')
#: Roles in the nodes' ``graph_roles``: the feeder plays plant and reference.
GRAPH_ROLES = ['plant', 'reference', 'controller', 'recorder']
#: Roles that really subscribe to what the feeder publishes.
RUNNING_SUBSCRIBERS = ['controller', 'recorder']
#: What the recorder writes: the fed inputs and the controller's outputs.
RECORDED = [topics.STATE.name, topics.REFERENCE.name, topics.CONTROL.name,
            topics.DIAGNOSTICS.name]
#: What the source bag must hold.
SOURCE_REQUIRED = (topics.STATE.name, topics.REFERENCE.name, topics.CONTROL.name,
                   topics.DIAGNOSTICS.name)


class UsageError(Exception):
    """Bad input: one line, exit 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(message)


class _Interrupted(Exception):
    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


def parse_arguments(argv=None):
    """Command-line arguments; UsageError on bad ones."""
    parser = _Parser(prog=PROG, description=__doc__.split('\n\n')[0],
                     epilog='Example: reevaluate.py runs/demo/ex1_dsc_pe --controller '
                            'dsc_classic --out runs/reeval_classic')
    parser.add_argument('bag', type=Path, metavar='BAG',
                        help='recorded rosbag2 directory (or a run directory holding bag/)')
    parser.add_argument('--controller', required=True, choices=CONTROLLERS,
                        help='controller node to re-evaluate')
    parser.add_argument('--out', type=Path, required=True, help='output directory to create')
    parser.add_argument('--example', type=int, choices=[1, 2, 3],
                        help="the paper's example whose controller preset and known g_i to use "
                             '(default: from summary.json next to the bag)')
    parser.add_argument('--params', type=Path, nargs='+', default=[], metavar='FILE.yaml',
                        help='extra ROS parameter files for the controller, after the preset')
    parser.add_argument('--step-timeout', type=float, default=5.0,
                        help='wall seconds to wait for the control of one step (default 5)')
    parser.add_argument('--startup-timeout', type=float, default=30.0,
                        help='wall seconds to wait for the nodes to be ready (default 30)')
    parser.add_argument('--overwrite', action='store_true',
                        help='replace an existing --out (only one written by this tool)')
    parser.add_argument('--quiet', action='store_true', help='no progress lines')
    args = parser.parse_args(argv)
    for name in ('step_timeout', 'startup_timeout'):
        value = getattr(args, name)
        if not (math.isfinite(value) and 0.01 <= value <= 3600):
            raise UsageError(f'--{name.replace("_", "-")}: must be 0.01..3600 s (got {value})')
    return args


def check_out(out, overwrite):
    """Refuse an existing output directory unless --overwrite (and it is ours or empty)."""
    try:
        check_output_dir(out, overwrite, MARKER)
    except OutputDirError as error:
        raise UsageError(str(error)) from None


def load_source(args):
    """Read and check the source bag.

    Returns
    -------
    dict
        ``bag_dir``, ``run`` (the original Run), ``stamps`` (sorted ns), ``state`` and
        ``reference`` (stamp → CDR bytes), ``period_ns``, ``rate``, ``example``.
    """
    try:
        bag_dir, mcap = open_bag_dir(args.bag)
        run = read_run(bag_dir, required=SOURCE_REQUIRED)
        _, _, _, raw = read_raw(bag_dir, [topics.STATE.name, topics.REFERENCE.name])
    except BagError as error:
        raise UsageError(str(error)) from None
    payloads = {}
    for name in (topics.STATE.name, topics.REFERENCE.name):
        by_stamp = {}
        for data in raw[name][1]:
            data = bytes(data)
            try:
                ns = header_stamp_ns(data)
            except ValueError:
                raise UsageError(f'{mcap}: {name}: a message has no readable stamp') from None
            if ns in by_stamp:
                raise UsageError(f'{mcap}: {name}: two messages stamped {ns * 1e-9:.9f} s')
            by_stamp[ns] = data
        payloads[name] = by_stamp
    state, reference = payloads[topics.STATE.name], payloads[topics.REFERENCE.name]
    if set(state) != set(reference):
        only = sorted(set(state) ^ set(reference))
        raise UsageError(f'{mcap}: /plant/state and /reference differ in stamps (first: '
                         f'{only[0] * 1e-9:.9f} s); every step needs both')
    stamps = sorted(state)
    if len(stamps) < 2:
        raise UsageError(f'{mcap}: needs at least two steps (has {len(stamps)})')
    steps = {b - a for a, b in zip(stamps, stamps[1:])}
    if len(steps) != 1:
        raise UsageError(f'{mcap}: the state stamps are not evenly spaced (periods '
                         f'{sorted(steps)[:3]} ns ...); a lockstep controller needs one period')
    period = steps.pop()
    rate = 1e9 / period
    try:
        if period_ns(rate) != period:
            raise ValueError
    except ValueError:
        raise UsageError(f'{mcap}: the step period {period} ns is not 1 s / a rate') from None
    if stamps[0] % period:
        raise UsageError(f'{mcap}: the first stamp {stamps[0]} ns is not on the {period} ns '
                         'grid')
    example = args.example
    summary = None
    for candidate in (bag_dir, bag_dir.parent):
        try:
            summary = load_summary(candidate)
        except BagError:
            summary = None
        if summary is not None:
            break
    if example is None:
        example = summary.get('example') if summary else None
        if example not in (1, 2, 3):
            raise UsageError(f'--example: required (no summary.json next to {bag_dir} names '
                             'the example)')
    return {'bag_dir': bag_dir, 'run': run, 'stamps': stamps, 'state': state,
            'reference': reference, 'period_ns': period, 'rate': rate, 'example': example,
            'summary': summary}


def write_run_params(path, kind, rate, step_timeout, bag):
    """The controller's and recorder's own parameters (the last params file)."""
    write_params_file(path, {
        kind: {'rate': float(rate), 'graph_roles': GRAPH_ROLES, 'mode': 'lockstep',
               'step_timeout': float(step_timeout)},
        'recorder': {'output': str(bag), 'graph_roles': GRAPH_ROLES, 'topics': RECORDED},
    })


class Feeder:
    """The in-process rclpy node that feeds the recorded steps and waits for /control."""

    def __init__(self, children, events, step_timeout, startup_timeout):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from std_msgs.msg import String

        from cndsc_runtime.node_support import DATA_QOS, READY_QOS, expected_subscribers

        self.children, self.events = children, events
        self.step_timeout, self.startup_timeout = step_timeout, startup_timeout
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('cndsc_reevaluation_feeder', context=self.context,
                                      start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.reference_pub = self.node.create_publisher(JointState, topics.REFERENCE.name,
                                                        DATA_QOS)
        self.state_pub = self.node.create_publisher(JointState, topics.STATE.name, DATA_QOS)
        self.needed = [(self.reference_pub, expected_subscribers(topics.REFERENCE,
                                                                 RUNNING_SUBSCRIBERS)),
                       (self.state_pub, expected_subscribers(topics.STATE, RUNNING_SUBSCRIBERS))]
        self.controls = []
        self.control_sub = self.node.create_subscription(
            JointState, topics.CONTROL.name, self._on_control, DATA_QOS, raw=True)
        self.ready = set()
        self.node.create_subscription(String, topics.READY.name,
                                      lambda m: self.ready.add(m.data), READY_QOS)

    def _on_control(self, data):
        self.controls.append(header_stamp_ns(bytes(data)))

    def check_children(self):
        """ExperimentError if a child has exited."""
        for child in self.children:
            if child.process.poll() is not None:
                raise ExperimentError(f'{child.name} stopped (exit code '
                                      f'{child.process.returncode}); its last words:\n'
                                      f'{child.last_words()}', 1)

    def wait_ready(self):
        """Until controller and recorder announced ready and both feeds are matched."""
        deadline = time.monotonic() + self.startup_timeout
        while True:
            self.executor.spin_once(timeout_sec=0.02)
            if ({'controller', 'recorder'} <= self.ready
                    and all(p.get_subscription_count() >= n for p, n in self.needed)
                    and self.control_sub.get_publisher_count() >= 1):
                return
            self.check_children()
            if time.monotonic() > deadline:
                raise ExperimentError(f'the nodes were not ready within {self.startup_timeout}'
                                      f' s (ready: {", ".join(sorted(self.ready)) or "none"})', 1)

    def feed(self, stamps, state, reference, progress=None):
        """Lockstep: reference and state of step k, then wait for /control of step k."""
        started = time.monotonic()
        next_report = started + 2.0
        for k, ns in enumerate(stamps):
            self.reference_pub.publish(reference[ns])
            self.state_pub.publish(state[ns])
            deadline = time.monotonic() + self.step_timeout
            while len(self.controls) <= k:
                self.executor.spin_once(timeout_sec=0.05)
                if len(self.controls) <= k:
                    self.check_children()
                    if time.monotonic() > deadline:
                        raise ExperimentError(f'no /control for t = {ns * 1e-9:.6f} s (step '
                                              f'{k}) within {self.step_timeout} s', 1)
            if self.controls[k] != ns:
                raise ExperimentError(f'/control stamped {self.controls[k] * 1e-9:.9f} s '
                                      f'answered the step fed at {ns * 1e-9:.9f} s', 1)
            if progress is not None and time.monotonic() > next_report:
                next_report = time.monotonic() + 2.0
                wall = time.monotonic() - started
                print(f'step {k}/{len(stamps) - 1}  {k / wall:6.0f} steps/s', file=progress,
                      flush=True)
        return time.monotonic() - started

    def close(self):
        """Destroy the node and shut the private context down."""
        self.node.destroy_node()
        self.context.try_shutdown()


def wait_recorded(recorder, events, expected, timeout=30.0):
    """Until the recorder reports ``expected`` messages per topic."""
    recorded = {}
    deadline = time.monotonic() + timeout
    while any(recorded.get(t, 0) < expected for t in RECORDED):
        if recorder.process.poll() is not None:
            raise ExperimentError(f'recorder stopped (exit code {recorder.process.returncode})'
                                  f'; its last words:\n{recorder.last_words()}', 1)
        if time.monotonic() > deadline:
            raise ExperimentError(f'the recorder did not get every message within {timeout} s '
                                  f'(recorded {recorded})', 1)
        try:
            child, event = events.get(timeout=0.1)
        except queue.Empty:
            continue
        if child is recorder and event['event'] == 'recorded':
            recorded = event['recorded']


def run_reevaluation(args, source, argv, progress=sys.stderr):
    """Start the nodes, feed, stop, compare; returns the comparison dict."""
    out = args.out
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    (out / MARKER).write_text(f'written by {PROG}\n')
    (out / 'logs').mkdir()
    bag = out / 'bag'
    run_params = out / 'run_params.yaml'
    kind = args.controller
    write_run_params(run_params, kind, source['rate'], args.step_timeout, bag)
    files = [preset_path('cndsc_controller', f'example{source["example"]}.yaml'),
             *args.params, run_params]
    ros_args = [a for f in files for a in ('--params-file', str(f))]

    def command(node):
        return [sys.executable, '-m', NODE_MODULES[node], '--ros-args', *ros_args]

    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

    def on_signal(signum, _frame):
        raise _Interrupted(signum)

    lease = DomainLease()
    env = ros_environment(lease.domain_id)
    saved = {k: os.environ.get(k) for k in ('ROS_DOMAIN_ID', 'ROS_AUTOMATIC_DISCOVERY_RANGE',
                                             'ROS_LOCALHOST_ONLY')}
    children, events, feeder = [], queue.Queue(), None
    try:
        for s in previous:
            signal.signal(s, on_signal)
        os.environ.pop('ROS_LOCALHOST_ONLY', None)
        os.environ.update(ROS_DOMAIN_ID=env['ROS_DOMAIN_ID'],
                          ROS_AUTOMATIC_DISCOVERY_RANGE=env['ROS_AUTOMATIC_DISCOVERY_RANGE'])
        children.append(Child('recorder', 'recorder', command('recorder'), env, events,
                              out / 'logs'))
        children.append(Child(kind, 'controller', command(kind), env, events, out / 'logs'))
        feeder = Feeder(children, events, args.step_timeout, args.startup_timeout)
        feeder.wait_ready()
        wall = feeder.feed(source['stamps'], source['state'], source['reference'],
                           None if args.quiet else progress)
        wait_recorded(children[0], events, len(source['stamps']))
        feeder.close()
        feeder = None
        for child in (children[1], children[0]):  # controller first, the recorder last
            code = child.stop()
            if code != 0:
                raise ExperimentError(f'{child.name} failed while stopping (exit code {code})'
                                      f'; its last words:\n{child.last_words()}', 1)
    except _Interrupted as interrupted:
        raise ExperimentError(f'interrupted by {signal.Signals(interrupted.signum).name}',
                              128 + interrupted.signum) from None
    finally:
        if feeder is not None:
            feeder.close()
        for child in sorted(children, key=lambda c: c.role == 'recorder'):
            child.stop()
        for s, handler in previous.items():
            signal.signal(s, handler)
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        lease.release()

    counts = {}
    while not events.empty():
        child, event = events.get()
        if event['event'] == 'counts':
            counts[child.role] = event
    try:
        new = read_run(bag, required=RECORDED)
    except BagError as error:
        raise ExperimentError(f'the re-evaluation finished but its bag is unreadable: {error}',
                              1) from None
    original = source['run']
    truth = original.streams.get(topics.TRUTH.name)
    comparison = reevaluation_comparison(original, new, truth)
    comparison['inputs_identical'] = all(
        _same(getattr(original, s), getattr(new, s)) for s in ('state', 'reference'))
    comparison['counts'] = {
        'fed': len(source['stamps']),
        'published': counts.get('controller', {}).get('published'),
        'recorded': counts.get('recorder', {}).get('recorded')}
    figure = plot_reevaluation(original, new, out / 'comparison.png', truth)
    info = {
        'command': shlex.join([os.path.relpath(sys.executable), sys.argv[0], *argv]),
        'cwd': os.getcwd(),
        'created': datetime.datetime.now().astimezone().isoformat(timespec='seconds'),
        'source_bag': str(source['bag_dir']),
        'bag': 'bag/',
        'example': source['example'],
        'rate_hz': source['rate'],
        'steps': len(source['stamps']) - 1,
        'wall_time_s': wall,
        'steps_per_s': (len(source['stamps']) - 1) / wall if wall else None,
        'figure': figure.name,
    }
    comparison['info'] = info
    write_json(out / 'comparison.json', comparison)
    (out / 'comparison.md').write_text(reevaluation_markdown(comparison, info))
    if comparison['counts']['recorded'] is not None and any(
            n != len(source['stamps']) for n in comparison['counts']['recorded'].values()):
        raise ExperimentError(f'the bag misses messages: {comparison["counts"]}', 1)
    return comparison


def _same(a, b):
    import numpy as np

    return bool(np.array_equal(a.stamp_ns, b.stamp_ns) and np.array_equal(a.position, b.position)
                and np.array_equal(a.velocity, b.velocity))


def main(argv=None):
    """Entry point; returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = parse_arguments(argv)
        check_out(args.out, args.overwrite)
        for path in args.params:
            try:
                check_params_file(path)
            except PresetError as error:
                raise UsageError(f'--params: {error}') from None
        source = load_source(args)
        preset_path('cndsc_controller', f'example{source["example"]}.yaml')
    except (UsageError, PresetError) as error:
        print(f'{PROG}: error: {error}', file=sys.stderr)
        return 2
    try:
        comparison = run_reevaluation(args, source, argv)
    except ExperimentError as error:
        print(f'{PROG}: {error}', file=sys.stderr)
        return error.exit_code or 1
    u = comparison['u']
    print(f'{comparison["reevaluated_controller"]} on the {comparison["original_controller"]} '
          f'trajectory of {source["bag_dir"]}: {comparison["steps_compared"]} controls compared, '
          f'RMS(u − u_original) = {u["rms_diff"]:.3e}, max |u − u_original| = '
          f'{u["max_abs_diff"]:.3e}; {args.out / "comparison.md"} '
          f'({comparison["info"]["wall_time_s"]:.1f} s)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
