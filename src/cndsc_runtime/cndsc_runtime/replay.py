"""Republish a recorded bag with its recorded timing, like ``ros2 bag play``.

Messages go out by sim step (:mod:`cndsc_runtime.player`: every message of one header stamp,
in bag order), each step at ``start + (bag_time − first_bag_time) / rate`` of its first
message, as the recorded CDR bytes (no decoding), on publishers of the recorded types
(RELIABLE, KEEP_LAST ``--qos-depth``); ``--remap FROM:=TO`` publishes a topic under another
name.

The node ``/cndsc_replay`` serves ``~/pause``, ``~/resume``, ``~/toggle_paused`` and
``~/play_next`` (std_srvs/Trigger; play_next plays one whole sim step), ``~/seek``
(cndsc_interfaces/Seek, to a sim time) and ``~/set_rate`` (cndsc_interfaces/SetRate).
``--start-paused`` waits for them before the first step; ``--until T`` ends after the last
step stamped T s or earlier. Seek and ``--until`` are in sim time (header stamps),
``--start-offset`` in bag time.

``--clock`` publishes ``/clock`` (rosgraph_msgs/Clock) from the recorded header stamps
(simulation time): one Clock message just before each step, and one at each seek (the clock
jumps with it). The recorded ``/clock`` topic is then not replayed (one source of time only).

``--wait-for-subscribers N`` holds the start until every replayed topic (and /clock with
``--clock``) has at least N matched subscriptions, so nothing is lost at the start; at the
end replay waits (up to ``--ack-timeout`` s) until reliable subscribers acknowledged
everything.

``--live [HOST:]PORT`` serves what is replayed to Foxglove as well (a live view,
:mod:`cndsc_runtime.live_view`: each topic with the schema the bag carries, decimated to
``--live-rate`` by header stamp; with ``--clock`` the /clock it publishes, whose stamps are
the view's sim time); ``--live-wait`` holds the start until a viewer subscribed (exit 3
after ``--wait-timeout``).

The ROS domain is whatever the caller's environment says (``ROS_DOMAIN_ID``,
``ROS_AUTOMATIC_DISCOVERY_RANGE``); replay sets nothing global. Progress goes to stderr, a
one-line summary to stdout. Exit codes: 0 done (or interrupted), 2 bad input, 3 subscribers
did not appear within ``--wait-timeout``.

The command line is ``scripts/replay.py`` (or ``python -m cndsc_runtime.replay``); rclpy is
imported only once the input has been checked, so ``--help`` and bad input stay fast.
"""

import argparse
import importlib
import math
import signal
import sys
import time

from cndsc_analysis.bag import BagError, RunReader
from cndsc_core import topics
from cndsc_core.live import LiveOptionError, add_live_options, live_settings
from cndsc_core.timebase import seconds
from cndsc_runtime.player import Player, Record, RemapError, group_steps, parse_remaps, trim_steps

__all__ = ['parse_args', 'message_class', 'load', 'Progress', 'main']

PROG = 'replay.py'
#: The player's services on the node (``~/NAME``): std_srvs/Trigger ones, then the others.
TRIGGERS = ('pause', 'resume', 'toggle_paused', 'play_next')
#: While playing, wall seconds at most between two turns of the services.
SERVICE_PERIOD_S = 0.02
#: The longest wait [s] for a service call before a stop (SIGINT, SIGTERM) is looked at.
IDLE_WAIT_S = 0.1


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line (``replay.py: error: ...``), exit 2."""

    def error(self, message):
        print(f'{PROG}: error: {message}', file=sys.stderr)
        sys.exit(2)


def parse_args(argv=None):
    """Command-line arguments (one line and exit 2 on malformed ones)."""
    parser = _Parser(
        prog=PROG,
        description='Republish a rosbag2 MCAP bag with its recorded timing (bag receive '
                    'times), optionally publishing /clock from the header stamps; the node '
                    '/cndsc_replay pauses, steps by sim step, seeks and changes rate through '
                    'its services (~/pause, ~/resume, ~/toggle_paused, ~/play_next, ~/seek, '
                    '~/set_rate).')
    parser.add_argument('bag', metavar='BAG', help='rosbag2 directory (or run dir with bag/)')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='playback speed factor (default 1.0; 2 = twice as fast)')
    parser.add_argument('--clock', action='store_true',
                        help='publish /clock from the recorded header stamps (sim time) '
                             'instead of replaying the recorded /clock')
    parser.add_argument('--loop', action='store_true', help='start over at the end, until '
                        'interrupted')
    parser.add_argument('--topics', nargs='+', metavar='TOPIC',
                        help='replay only these topics (default: all)')
    parser.add_argument('--start-offset', type=float, default=0.0, metavar='S',
                        help='start S seconds (bag time) into the bag (default 0)')
    parser.add_argument('--start-paused', action='store_true',
                        help='start paused: the ~/resume, ~/toggle_paused or ~/play_next '
                             'service starts the playback')
    parser.add_argument('--until', type=float, metavar='T',
                        help='end after the last step stamped T s or earlier (sim time, '
                             'header stamps)')
    parser.add_argument('--remap', action='append', default=[], metavar='FROM:=TO',
                        help='publish topic FROM as TO (repeatable)')
    parser.add_argument('--wait-for-subscribers', type=int, default=0, metavar='N',
                        help='wait until each replayed topic has N matched subscriptions '
                             '(default 0: start at once)')
    parser.add_argument('--wait-timeout', type=float, default=30.0, metavar='S',
                        help='give up waiting for subscribers after S s (exit 3; default 30)')
    parser.add_argument('--ack-timeout', type=float, default=5.0, metavar='S',
                        help='at the end, wait up to S s for reliable subscribers to '
                             'acknowledge (default 5)')
    parser.add_argument('--qos-depth', type=int, default=1000, help='publisher history depth')
    parser.add_argument('--quiet', action='store_true', help='no progress line')
    add_live_options(parser, 'the replay', 'playback (exit 3 after --wait-timeout)')
    args = parser.parse_args(argv)
    if not (args.rate > 0 and math.isfinite(args.rate)):
        parser.error(f'--rate must be > 0 (got {args.rate})')
    if not args.start_offset >= 0:
        parser.error(f'--start-offset must be >= 0 (got {args.start_offset})')
    if args.until is not None and not math.isfinite(args.until):
        parser.error(f'--until must be a finite sim time in s (got {args.until})')
    if args.wait_for_subscribers < 0 or args.qos_depth < 1:
        parser.error('--wait-for-subscribers must be >= 0 and --qos-depth >= 1')
    return args


def message_class(type_name):
    """The rclpy message class of ``pkg/msg/Type``; BagError if it is not installed."""
    try:
        package, kind, name = type_name.split('/')
        return getattr(importlib.import_module(f'{package}.{kind}'), name)
    except (ValueError, ImportError, AttributeError):
        raise BagError(f'message type {type_name} is not available in this environment '
                       '(its Python package is not installed)') from None


def load(args):
    """Check the input and build the steps to play: ``(mcap, types, steps)``.

    ``steps`` is a list of :class:`cndsc_runtime.player.Step` in stamp order, from
    ``--start-offset`` (bag time) to ``--until`` (sim time). ``args.msgdefs`` is set to the
    bag's message definition of each topic (the live view's schemas).
    """
    with RunReader(args.bag) as reader:
        mcap, types = reader.mcap, reader.types
        args.msgdefs = {topic.name: topic.msgdef for topic in reader.metadata().topics}
        if args.topics:
            unknown = [name for name in args.topics if name not in types]
            if unknown:
                raise BagError(f'{mcap}: no topic {", ".join(unknown)} in the bag '
                               f'(it has {", ".join(sorted(types)) or "no topics"})')
        selected = list(args.topics) if args.topics else sorted(types)
        if args.clock:
            selected = [name for name in selected if name != topics.CLOCK.name]
        records = [Record(record.recv_ns, record.topic, bytes(record.data),
                          reader.header_stamp(record)) for record in reader.raw(selected)]
    records.sort(key=lambda record: record.bag_ns)
    try:
        steps = trim_steps(group_steps(records), args.start_offset, args.until)
    except ValueError as exc:
        raise BagError(f'{mcap}: {exc}') from None
    return mcap, types, steps


class Progress:
    """Progress line on stderr (carriage-return updates on a terminal, lines otherwise)."""

    def __init__(self, player, quiet):
        self.player, self.quiet = player, quiet
        self.first_ns = min(step.bag_ns for step in player.steps)
        self.span_s = seconds(max(step.bag_ns for step in player.steps) - self.first_ns)
        self.tty = sys.stderr.isatty()
        self.next = 0.0
        self.period = 0.25 if self.tty else 2.0

    def update(self, now, sent, force=False):
        if self.quiet or (now < self.next and not force):
            return
        self.next = now + self.period
        player = self.player
        step = player.steps[player.position]
        sim = '' if step.stamp_ns is None else f', sim {seconds(step.stamp_ns):.3f} s'
        line = (f'[replay] {seconds(step.bag_ns - self.first_ns):7.2f}/{self.span_s:.2f} s '
                f'bag time{sim}, step {player.position}/{len(player.steps)}, {sent} msgs, '
                f'lag {player.lag(now) * 1e3:6.2f} ms' + (', paused' if player.paused else '')
                + (f', loop {player.passes}' if player.passes else ''))
        sys.stderr.write(('\r' + line) if self.tty else line + '\n')
        sys.stderr.flush()

    def note(self, line):
        """A line of its own (a service call's answer), unless ``--quiet``."""
        if not self.quiet:
            # on a terminal, over the progress line (cleared to its end)
            sys.stderr.write(('\r\x1b[K' if self.tty else '') + f'[replay] {line}\n')
            sys.stderr.flush()

    def close(self):
        if not self.quiet and self.tty:
            sys.stderr.write('\n')


def _short_topics(pubs, count):
    """The topics whose publisher has fewer than ``count`` matched subscriptions (the names
    published, after ``--remap``)."""
    return [pub.topic_name for pub in pubs.values() if pub.get_subscription_count() < count]


def _wait_for_subscribers(pubs, args, stop):
    """Hold until every publisher has ``--wait-for-subscribers`` matches (or a stop);
    False when ``--wait-timeout`` passed first."""
    deadline = time.monotonic() + args.wait_timeout
    while not stop and _short_topics(pubs, args.wait_for_subscribers):
        if time.monotonic() > deadline:
            print(f'{PROG}: error: no {args.wait_for_subscribers} subscriber(s) on '
                  f'{", ".join(_short_topics(pubs, args.wait_for_subscribers))} within '
                  f'{args.wait_timeout} s', file=sys.stderr)
            return False
        time.sleep(0.01)
    return True


def _live_view(settings, msgtypes, args, remaps):
    """The live view of ``--live``: a channel for each published topic (``msgtypes``:
    topic → ROS type; named as published, after ``remaps``) with the bag's schema (a /clock
    the bag lacks: the one rosbags writes for its type, as the recorder's bag would carry);
    returns ``(view, {topic: channel})``."""
    from rosbags.typesys import Stores, get_typestore

    from cndsc_runtime.live_view import LiveView

    view = LiveView(settings.endpoint, settings.rate_hz, name=PROG)
    channels = {}
    for topic, msgtype in msgtypes.items():
        msgdef = args.msgdefs.get(topic) or get_typestore(Stores.ROS2_JAZZY).generate_msgdef(
            msgtype, ros_version=2)[0]
        channels[topic] = view.add_channel(remaps.get(topic, topic), msgtype, msgdef)
    return view, channels


def _wait_for_viewer(view, args, stop):
    """Hold until a live viewer subscribed (or a stop); False when ``--wait-timeout``
    passed first."""
    deadline = time.monotonic() + args.wait_timeout
    while not stop and not view.wait_for_viewer(0.05):
        if time.monotonic() > deadline:
            print(f'{PROG}: error: no live viewer on {view.endpoint.url} within '
                  f'{args.wait_timeout} s', file=sys.stderr)
            return False
    return True


class Output:
    """What the replay publishes: each step's messages, and /clock with ``--clock`` (one per
    new stamp); each also to ``tap(topic, data)`` (the live view) if given."""

    def __init__(self, pubs, clock_pub, tap=None):
        from cndsc_runtime.conversion import clock_cdr

        self.pubs, self.clock_pub, self.tap, self.clock_cdr = pubs, clock_pub, tap, clock_cdr
        self.clock_ns = None
        self.sent = 0

    def clock(self, stamp_ns):
        """/clock at ``stamp_ns`` [ns], unless it is there already (or no ``--clock``)."""
        if self.clock_pub is not None and stamp_ns is not None and stamp_ns != self.clock_ns:
            data = self.clock_cdr(stamp_ns)
            self.clock_pub.publish(data)
            if self.tap is not None:
                self.tap(topics.CLOCK.name, data)
            self.clock_ns = stamp_ns

    def step(self, step):
        """The step's /clock, then its messages."""
        self.clock(step.stamp_ns)
        for topic, data in step.messages:
            self.pubs[topic].publish(data)
            if self.tap is not None:
                self.tap(topic, data)
        self.sent += len(step.messages)


def _services(node, player, output, progress):
    """The player's services on ``node`` (``~/NAME``): each converts the request, asks the
    player and publishes what it hands back (play_next's step, seek's /clock)."""
    from std_srvs.srv import Trigger

    from cndsc_interfaces.srv import Seek, SetRate

    def play_next(now):
        answer, step = player.play_next(now)
        if step is not None:
            output.step(step)
        return answer

    def seek(request, now):
        answer, step = player.seek(request.time, now)
        if step is not None:
            output.clock(step.stamp_ns)  # the clock jumps with the seek
        return answer

    actions = {'pause': lambda now: player.pause(), 'resume': player.resume,
               'toggle_paused': player.toggle_paused, 'play_next': play_next}

    def serve(name, call, answer_field):
        def callback(request, response):
            answer = call(request, time.monotonic())
            response.success = answer.success
            setattr(response, answer_field, answer.message)  # Trigger: message; others: reason
            progress.note(f'{name}: {answer.message}')
            return response
        return callback

    for name in TRIGGERS:
        node.create_service(Trigger, f'~/{name}', serve(
            name, lambda _request, now, act=actions[name]: act(now), 'message'))
    node.create_service(Seek, '~/seek', serve('seek', seek, 'reason'))
    node.create_service(SetRate, '~/set_rate', serve(
        'set_rate', lambda request, now: player.set_rate(request.rate, now), 'reason'))


def _play(player, executor, output, progress, stop):
    """Play until the player finished or a stop; the service calls are answered between
    steps (at least every ``SERVICE_PERIOD_S`` while playing)."""
    player.start(time.monotonic())
    served = time.monotonic()
    while not stop and not player.finished:
        now = time.monotonic()
        due = player.next_due(now)
        if due is not None:
            output.step(due[1])
            progress.update(now, output.sent)
            if player.finished:
                break
        now = time.monotonic()
        wait = player.wait(now)
        if wait is None or wait > SERVICE_PERIOD_S or now - served >= SERVICE_PERIOD_S:
            # a service call ends the wait at once
            executor.spin_once(timeout_sec=IDLE_WAIT_S if wait is None
                               else min(wait, IDLE_WAIT_S))
            served = time.monotonic()
        elif wait > 0:
            time.sleep(wait)  # a step due within SERVICE_PERIOD_S: on time
    progress.update(time.monotonic(), output.sent, force=True)
    progress.close()
    return output.sent


def main(argv=None):
    """Entry point; returns the exit code."""
    args = parse_args(argv)
    try:
        mcap, types, steps = load(args)
        classes = {topic: message_class(types[topic])
                   for topic in {topic for step in steps for topic, _data in step.messages}}
        if args.clock:
            classes[topics.CLOCK.name] = message_class(topics.CLOCK.type)
        remaps = parse_remaps(args.remap, classes)
        for service in ('std_srvs/srv/Trigger', 'cndsc_interfaces/srv/Seek',
                        'cndsc_interfaces/srv/SetRate'):
            message_class(service)
        settings = live_settings(args.live, args.live_rate, args.live_wait)
    except (BagError, RemapError, LiveOptionError) as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2

    import rclpy
    from rclpy.duration import Duration
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions

    from cndsc_runtime.process import limit_time_left

    # SIGINT / SIGTERM only ask the playback to stop: the summary and the acknowledgement
    # wait still run, and the exit code stays 0.
    stop = []
    rclpy.init(args=None, signal_handler_options=SignalHandlerOptions.NO)
    previous = {sig: signal.signal(sig, lambda *_: stop.append(True))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    node = rclpy.create_node('cndsc_replay', start_parameter_services=False)
    qos = QoSProfile(depth=args.qos_depth, history=HistoryPolicy.KEEP_LAST,
                     reliability=ReliabilityPolicy.RELIABLE)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    view = tap = None
    try:
        if settings is not None:
            from cndsc_runtime.live_view import LiveError
            try:
                view, channels = _live_view(settings, {
                    topic: types.get(topic, topics.CLOCK.type) for topic in classes}, args,
                    remaps)
            except LiveError as error:
                print(f'{PROG}: error: --live: {error}', file=sys.stderr)
                return 2

            def tap(topic, data):
                view.offer(channels[topic], data)
        pubs = {topic: node.create_publisher(cls, remaps.get(topic, topic), qos)
                for topic, cls in classes.items()}
        clock_pub = pubs.get(topics.CLOCK.name) if args.clock else None
        player = Player(steps, args.rate, paused=args.start_paused, loop=args.loop)
        output = Output(pubs, clock_pub, tap)
        progress = Progress(player, args.quiet)
        _services(node, player, output, progress)
        if args.wait_for_subscribers and not _wait_for_subscribers(pubs, args, stop):
            return 3
        if view is not None and settings.wait and not _wait_for_viewer(view, args, stop):
            return 3
        if args.start_paused:
            name = node.get_fully_qualified_name()
            progress.note(f'paused before {player.describe(0)}: call {name}/resume or '
                          f'{name}/play_next')
        t_start = time.monotonic()
        sent = _play(player, executor, output, progress, stop)
        elapsed = time.monotonic() - t_start
        for pub in pubs.values():
            pub.wait_for_all_acked(Duration(seconds=args.ack_timeout))
        print(f'replayed {sent} messages from {mcap} in {elapsed:.3f} s'
              f'{" (interrupted)" if stop else ""}')
    finally:
        if view is not None:
            view.close()
        limit_time_left()  # a DDS teardown hang must not keep a finished replay running
        executor.remove_node(node)
        node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


if __name__ == '__main__':
    sys.exit(main())
