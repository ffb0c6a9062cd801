"""Republish a recorded bag with its recorded timing, like ``ros2 bag play``.

Messages go out in bag-time order, each at ``start + (bag_time − first_bag_time) / rate``,
as the recorded CDR bytes (no decoding), on publishers of the recorded types (RELIABLE,
KEEP_LAST ``--qos-depth``).

``--clock`` publishes ``/clock`` (rosgraph_msgs/Clock) from the recorded header stamps
(simulation time): one Clock message just before the first replayed message of each new
stamp. The recorded ``/clock`` topic is then not replayed (one source of time only).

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
import signal
import sys
import time

from cndsc_analysis.bag import BagError, RunReader
from cndsc_core import topics
from cndsc_core.live import LiveOptionError, add_live_options, live_settings
from cndsc_core.timebase import NS_PER_S, seconds, stamp_ns_from_cdr

__all__ = ['parse_args', 'message_class', 'load', 'Progress', 'main']

PROG = 'replay.py'


def parse_args(argv=None):
    """Command-line arguments (argparse exits with 2 on malformed ones)."""
    parser = argparse.ArgumentParser(
        description='Republish a rosbag2 MCAP bag with its recorded timing (bag receive '
                    'times), optionally publishing /clock from the header stamps.')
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
    if not args.rate > 0:
        parser.error(f'--rate must be > 0 (got {args.rate})')
    if args.start_offset < 0:
        parser.error(f'--start-offset must be >= 0 (got {args.start_offset})')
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
    """Check the input and build the schedule: ``(mcap, types, schedule, first_ns)``.

    ``schedule`` is a list of ``(bag_ns, topic, payload bytes, stamp_ns or None)`` in bag
    order, starting at ``--start-offset``. ``args.msgdefs`` is set to the bag's message
    definition of each topic (the live view's schemas).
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
        schedule = []
        for record in reader.raw(selected):
            data = bytes(record.data)
            stamp = None
            if args.clock and record.msgtype in (topics.JOINT_STATE, topics.CLOCK.type):
                try:
                    stamp = stamp_ns_from_cdr(data)
                except ValueError:
                    raise BagError(f'{mcap}: {record.topic}: a message has no readable '
                                   'stamp') from None
            schedule.append((record.recv_ns, record.topic, data, stamp))
    if not schedule:
        raise BagError(f'{mcap}: no messages to replay')
    schedule.sort(key=lambda item: item[0])
    first, last = schedule[0][0], schedule[-1][0]
    begin = first + round(args.start_offset * NS_PER_S)
    schedule = [item for item in schedule if item[0] >= begin]
    if not schedule:
        raise BagError(f'{mcap}: --start-offset {args.start_offset} s is past the end of the '
                       f'bag ({seconds(last - first):.3f} s long)')
    return mcap, types, schedule, begin


class Progress:
    """Progress line on stderr (carriage-return updates on a terminal, lines otherwise)."""

    def __init__(self, total, span_s, quiet):
        self.total, self.span_s, self.quiet = total, span_s, quiet
        self.tty = sys.stderr.isatty()
        self.next = 0.0
        self.period = 0.25 if self.tty else 2.0

    def update(self, now, done, bag_s, lag_s, loop, force=False):
        if self.quiet or (now < self.next and not force):
            return
        self.next = now + self.period
        line = (f'[replay] {bag_s:7.2f}/{self.span_s:.2f} s bag time, {done}/{self.total} '
                f'msgs, lag {lag_s * 1e3:6.2f} ms' + (f', loop {loop}' if loop else ''))
        sys.stderr.write(('\r' + line) if self.tty else line + '\n')
        sys.stderr.flush()

    def close(self):
        if not self.quiet and self.tty:
            sys.stderr.write('\n')


def _short_topics(pubs, count):
    """The topics whose publisher has fewer than ``count`` matched subscriptions."""
    return [topic for topic, pub in pubs.items() if pub.get_subscription_count() < count]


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


def _live_view(settings, msgtypes, args):
    """The live view of ``--live``: a channel for each published topic (``msgtypes``:
    topic → ROS type) with the bag's schema (a /clock the bag lacks: the one rosbags writes
    for its type, as the recorder's bag would carry); returns ``(view, {topic: channel})``."""
    from rosbags.typesys import Stores, get_typestore

    from cndsc_runtime.live_view import LiveView

    view = LiveView(settings.endpoint, settings.rate_hz, name=PROG)
    channels = {}
    for topic, msgtype in msgtypes.items():
        msgdef = args.msgdefs.get(topic) or get_typestore(Stores.ROS2_JAZZY).generate_msgdef(
            msgtype, ros_version=2)[0]
        channels[topic] = view.add_channel(topic, msgtype, msgdef)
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


def _play(schedule, begin, pubs, clock_pub, args, stop, tap=None):
    """Publish the schedule at ``--rate`` (over and over with ``--loop``) until done or
    stopped, each message also to ``tap(topic, data)`` (the live view); the number of
    messages sent."""
    from cndsc_runtime.conversion import clock, clock_cdr

    progress = Progress(len(schedule), seconds(schedule[-1][0] - begin), args.quiet)
    inv_rate = 1.0 / args.rate
    loop = 0
    sent = 0
    while not stop:
        t0 = time.monotonic()
        last_stamp = None
        for done, (bag_ns, topic, data, stamp) in enumerate(schedule, start=1):
            due = t0 + seconds(bag_ns - begin) * inv_rate
            now = time.monotonic()
            if due > now:
                time.sleep(due - now)
                now = time.monotonic()
            if stop:
                break
            if clock_pub is not None and stamp is not None and stamp != last_stamp:
                clock_pub.publish(clock(stamp))
                if tap is not None:
                    tap(topics.CLOCK.name, clock_cdr(stamp))
                last_stamp = stamp
            pubs[topic].publish(data)
            if tap is not None:
                tap(topic, data)
            sent += 1
            progress.update(now, done, seconds(bag_ns - begin), now - due, loop)
        progress.update(time.monotonic(), done, seconds(bag_ns - begin),
                        time.monotonic() - due, loop, force=True)
        loop += 1
        if not args.loop:
            break
    progress.close()
    return sent


def main(argv=None):
    """Entry point; returns the exit code."""
    args = parse_args(argv)
    try:
        mcap, types, schedule, begin = load(args)
        classes = {topic: message_class(types[topic]) for topic in {s[1] for s in schedule}}
        if args.clock:
            classes[topics.CLOCK.name] = message_class(topics.CLOCK.type)
        settings = live_settings(args.live, args.live_rate, args.live_wait)
    except (BagError, LiveOptionError) as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return 2

    import rclpy
    from rclpy.duration import Duration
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
    view = tap = None
    try:
        if settings is not None:
            from cndsc_runtime.live_view import LiveError
            try:
                view, channels = _live_view(settings, {
                    topic: types.get(topic, topics.CLOCK.type) for topic in classes}, args)
            except LiveError as error:
                print(f'{PROG}: error: --live: {error}', file=sys.stderr)
                return 2

            def tap(topic, data):
                view.offer(channels[topic], data)
        pubs = {topic: node.create_publisher(cls, topic, qos) for topic, cls in classes.items()}
        clock_pub = pubs.get(topics.CLOCK.name) if args.clock else None
        if args.wait_for_subscribers and not _wait_for_subscribers(pubs, args, stop):
            return 3
        if view is not None and settings.wait and not _wait_for_viewer(view, args, stop):
            return 3
        t_start = time.monotonic()
        sent = _play(schedule, begin, pubs, clock_pub, args, stop, tap)
        elapsed = time.monotonic() - t_start
        for pub in pubs.values():
            pub.wait_for_all_acked(Duration(seconds=args.ack_timeout))
        print(f'replayed {sent} messages from {mcap} in {elapsed:.3f} s'
              f'{" (interrupted)" if stop else ""}')
    finally:
        if view is not None:
            view.close()
        limit_time_left()  # a DDS teardown hang must not keep a finished replay running
        node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0


if __name__ == '__main__':
    sys.exit(main())
