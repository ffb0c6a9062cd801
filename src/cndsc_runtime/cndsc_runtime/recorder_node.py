"""Recorder node: every topic of the table into a rosbag2 MCAP bag, as serialized CDR.

Subscriptions are ``raw=True`` (the callback gets the CDR bytes; nothing is deserialized).
A callback only notes the message and its receive time; every WRITE_BATCH messages (and
every 0.1 s) those noted go into rosbags' rosbag2 writer (version 9, one .mcap file, ros2msg
schemas from the Jazzy typestore) in the order received, in one
:meth:`~cndsc_runtime.bag_writer.BatchWriter.write_batch` (~1 µs a message; the same bag as
``Writer.write``'s ~3-5 µs), and a batch is short enough (~0.1 ms) not to hold up a
real-time step in a composed graph (one batch every 0.1 s raised the composed real-time
jitter p99 to 0.7-1.1 ms; 0.2-0.4 ms with 64). A
message's bag time is the wall-clock receive time, rosbag2's default; the simulation time
stays in header.stamp. The bag is closed — its metadata.yaml written, every noted message in
it — on every way out: a normal stop, SIGINT, SIGTERM or a fault.
Counts per topic go to stdout every 0.1 s and at the end, for the orchestrator.

With ``live_port`` the recorder also serves a live view (:mod:`cndsc_runtime.live_view`, a
Foxglove WebSocket server): every recorded topic, each with the schema its bag connection
carries, its CDR bytes forwarded as received, decimated to ``live_rate`` per topic by
header stamp; a callback then also offers its message to the view, which never waits (a
full queue drops for the viewer, counted in the final counts' ``live``). With
``live_wait`` the recorder announces ready only once a viewer has subscribed to
/plant/state, so the plant's step 0 waits for it. A port in use or a host that is no
address here is a bad parameter (``live_port`` / ``live_host``), before the bag exists.

A write the OS refuses (ENOSPC: a full disk) is a fault (:class:`WriteRefused`, kind
``disk_full``, or ``fault`` for another error): one line naming the bag file, what it keeps
and the error, and exit 1. The bag keeps its chunks up to the last whole one (see
:mod:`cndsc_runtime.bag_writer`) and is closed with what it holds; its counts then say what
is in it, and ``lost`` what was received but not written. A refusal at the close itself (the
last chunk, the summary or metadata.yaml) is reported by the node itself: its FAULT line and
its 'fault' status line.
"""

import errno
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.node import Node
from rosbags.rosbag2 import StoragePlugin
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from cndsc_core import protocol, topics
from cndsc_core.checks import GraphFault, ParameterError
from cndsc_core.live import Endpoint
from cndsc_core.schema import RECORDER_NODE
from cndsc_runtime.bag_writer import BatchWriter
from cndsc_runtime.diagnostics import DiagnosticsReporter
from cndsc_runtime.handshake import ReadyAnnouncer, status
from cndsc_runtime.live_view import LiveError, LiveView
from cndsc_runtime.messaging import DATA_QOS, take_pending, wall_timer
from cndsc_runtime.parameters import declare_roles, declare_table, finish_parameters
from cndsc_runtime.process import run_node

#: Messages noted before they are written (about 10 lockstep steps).
WRITE_BATCH = 64
#: errno values of a full disk (its quota included): fault kind 'disk_full'.
DISK_FULL = (errno.ENOSPC, errno.EDQUOT)
#: The message class of each type in the topic table.
MESSAGE_CLASSES = {topics.JOINT_STATE: JointState, topics.CLOCK.type: Clock}


class WriteRefused(GraphFault):
    """The OS refused a write of the bag; ``kind`` (the 'fault' status line's) 'disk_full'
    for ENOSPC and EDQUOT, else 'fault'."""

    def __init__(self, message, error):
        super().__init__(message)
        self.kind = 'disk_full' if error.errno in DISK_FULL else 'fault'


class RecorderNode(Node):
    """The recorder (role 'recorder'); see the module docstring."""

    #: Its role in the graph (a bad parameter's 'fault' event names it).
    role = 'recorder'
    #: The live view (None without ``live_port``), bound before the bag is created.
    live = None

    def __init__(self, **node_options):
        super().__init__('recorder', **node_options)
        p = declare_table(self, RECORDER_NODE)
        output, names = p['output'], p['topics']
        declare_roles(self)
        finish_parameters(self)
        if not output:
            raise ParameterError('output: the bag directory to write is required')
        path = Path(output)
        if path.exists():
            raise ParameterError(f'output: {path} exists already; rosbag2 bags are never '
                                 'overwritten')
        if not path.parent.is_dir():
            raise ParameterError(f'output: parent directory {path.parent} does not exist')
        table = {}
        for name in names:
            try:
                table[name] = topics.topic_by_name(name)
            except KeyError:
                known = ', '.join(t.name for t in topics.recorded_topics(disturbed=True))
                raise ParameterError(f'topics: {name} is not in the topic table ({known}, '
                                     f'{topics.FAILURE.name}, {topics.MEMBER_PREFIX}/NAME/'
                                     'control|diagnostics)') from None
        if p['live_wait'] and not p['live_port']:
            raise ParameterError('live_wait: needs a live view to wait for (live_port is 0)')
        if p['live_port']:
            try:
                self.live = LiveView(Endpoint(p['live_host'], p['live_port']), p['live_rate'])
            except LiveError as error:
                raise ParameterError(f'live_{error.part}: {error}') from None
            self.get_logger().info(f'live view on {self.live.endpoint.url}'
                                   + (', waiting for a viewer' if p['live_wait'] else ''))
        self.writer = BatchWriter(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        typestore = get_typestore(Stores.ROS2_JAZZY)
        self.recorded = {}
        control = None  # the /control subscription, if /control is recorded
        self.pending = []  # (connection, receive time [ns], CDR) not yet written
        for name in names:
            topic = table[name]
            connection = self.writer.add_connection(name, topic.type, typestore=typestore)
            self.recorded[name] = 0
            # The live view's schema is the one the bag carries for the topic.
            channel = None if self.live is None else self.live.add_channel(
                name, topic.type, connection.msgdef.data)
            subscription = self.create_subscription(
                MESSAGE_CLASSES[topic.type], name, self._writer_for(name, connection, channel),
                DATA_QOS, raw=True)
            if name == topics.CONTROL.name:
                control = subscription
        self.path = path
        #: The one fault line of a write the OS refused ('' while every write succeeded).
        self.write_fault = ''
        #: In :meth:`close`: a refusal is reported by the node itself.
        self.closing = False
        conditions = []
        if self.live is not None and p['live_wait']:
            conditions.append(self.live.has_viewer)
        if p['external_controller'] and control is not None:
            # An outside controller announces nothing: what it publishes before this
            # subscription has matched its publisher would be lost to the bag.
            conditions.append(lambda: control.get_publisher_count() > 0)
        self.ready = ReadyAnnouncer(self, 'recorder', [], until=(
            (lambda: all(condition() for condition in conditions)) if conditions else None))
        self.report = wall_timer(self, 0.1, self.on_report)
        self.health = DiagnosticsReporter(self)

    def _writer_for(self, name, connection, channel=None):
        """The callback of topic ``name``: note the message for the bag's ``connection``
        and, with a live view, offer it to the view's ``channel``."""
        pending = self.pending
        recorded = self.recorded
        if channel is not None:
            offer = self.live.offer

            def on_message_live(data):
                pending.append((connection, time.time_ns(), data))
                recorded[name] += 1
                offer(channel, data)
                if len(pending) >= WRITE_BATCH:
                    self.write_pending()
            return on_message_live

        def on_message(data):
            pending.append((connection, time.time_ns(), data))
            recorded[name] += 1
            if len(pending) >= WRITE_BATCH:
                self.write_pending()
        return on_message

    def write_pending(self):
        """Write the messages noted since the last call, in the order received; after a
        refused write they are dropped (counted lost at the close).

        Raises
        ------
        WriteRefused
            The OS refused the write (see the module docstring).
        """
        if self.write_fault:
            self.pending.clear()
            return
        try:
            self.writer.write_batch(self.pending)
        except OSError as error:
            raise WriteRefused(self.refused(error), error) from None
        finally:
            self.pending.clear()

    def refused(self, error):
        """The fault line of the OS's refusal ``error``: the first one's, kept. A first
        refusal met by :meth:`close` (where the run's fault handling no longer sees it) is
        reported here: the node's FAULT line and its 'fault' status line."""
        if not self.write_fault:
            kept = self.writer.kept()
            state = kept.get(topics.STATE.name)
            self.write_fault = (
                f'{error.strerror or error} writing {self.path / f"{self.path.name}.mcap"}: '
                f'the bag keeps {sum(kept.values())} of the {sum(self.recorded.values())} '
                f'messages received'
                + ('' if state is None else f' ({state} of {topics.STATE.name})'))
            if self.closing:
                self.get_logger().error(f'FAULT: {self.write_fault}')
                status(protocol.Fault(kind=WriteRefused(self.write_fault, error).kind,
                                      node=self.get_name(), message=self.write_fault))
        return self.write_fault

    def on_report(self):
        self.write_pending()
        status(protocol.Recorded(recorded=self.recorded))

    def drain(self):
        """Write every message still queued in the subscriptions (a stop request ends the
        spin between callbacks, possibly with messages received but not yet handed over)."""
        drained = 0
        for subscription in self.subscriptions:
            for data in take_pending(subscription):
                subscription.callback(data)
                drained += 1
        return drained

    def diagnostics(self):
        """/diagnostics: messages recorded per topic (in the bag within 0.1 s); with a live
        view, its address and what it sent and dropped."""
        values = dict(self.recorded)
        if self.live is not None:
            values.update(live_url=self.live.endpoint.url,
                          live_sent=sum(self.live.sent.values()),
                          live_dropped=sum(self.live.queue.dropped.values()))
        return DiagnosticStatus.OK, f'recording to {self.path}', values

    def close(self):
        """Write what is still queued, close the bag (writes metadata.yaml), report counts:
        after a refused write, what the bag holds and what was ``lost``."""
        self.closing = True
        try:
            drained = self.drain()
            self.write_pending()
        except WriteRefused:  # reported by refused(); the bag is closed below
            drained = 0
        try:
            self.writer.close()
        except OSError as error:  # the file ends on its last whole chunk, without a footer
            self.refused(error)
        if self.writer.failure is not None:  # e.g. the last chunk, refused at the close
            self.refused(self.writer.failure)
        live, self.live = self.live, None
        viewed = None if live is None else live.close()
        recorded, lost = self.recorded, {}
        if self.write_fault:
            recorded = {name: self.writer.kept().get(name, 0) for name in self.recorded}
            lost = {name: n - recorded[name] for name, n in self.recorded.items()}
        status(protocol.Counts(role='recorder', recorded=recorded, bag=str(self.path),
                               drained_at_stop=drained,
                               lost=lost if self.write_fault else None, live=viewed))


def main(args=None):
    """Entry point ``recorder_node``."""
    return run_node(RecorderNode, args)


if __name__ == '__main__':
    raise SystemExit(main())
