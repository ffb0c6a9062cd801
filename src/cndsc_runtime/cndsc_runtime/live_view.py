"""The live view: a Foxglove WebSocket server (foxglove-sdk) that serves recorded topics as
they arrive, their CDR bytes as they are, each channel with its ros2msg schema.

The recorder (and replay) hand every message to :meth:`LiveView.offer`, which costs the
caller a stamp read and, for the few messages the decimation keeps
(:class:`cndsc_core.live.Decimator`, ``rate_hz`` per topic by header stamp), a put into a
bounded queue (:class:`cndsc_core.live.LiveQueue`) that drops rather than waits. A thread of
its own takes the queue to the server: ``Channel.log`` with the stamp as log time, and on each
/clock message the server's time broadcast (the sim time). The server, in turn, keeps a
bounded backlog per client and drops a slow client's oldest messages; those drops happen in
the SDK's Rust core and are invisible from Python, so the counts here (``sent``, ``dropped``)
are this side's only.

No rclpy here; foxglove is imported only when a live view is started.
"""

import threading
from typing import Any

from cndsc_core import live, topics
from cndsc_core.timebase import stamp_ns_from_cdr

__all__ = ['LiveError', 'LiveView', 'schema_encoding', 'VIEWER_TOPIC']

#: A viewer is there once a client subscribed to this topic (or, if it is not served, to
#: any): what ``live_wait`` waits for, as ``wait_for_subscribers`` waits on /plant/state.
VIEWER_TOPIC = topics.STATE.name
#: How long [s] the forwarding thread may take to finish at the close.
CLOSE_WAIT_S = 1.0
#: rosbags' mark of a message definition in IDL (else it is ros2msg).
_IDL_MARK = '=' * 80 + '\nIDL: '


class LiveError(RuntimeError):
    """The live view cannot start (one line: the endpoint and the OS's reason); ``part``
    is 'host' or 'port', the part of the endpoint at fault."""

    def __init__(self, message: str, part: str = 'port') -> None:
        super().__init__(message)
        self.part = part


def schema_encoding(msgdef: str) -> str:
    """The Foxglove schema encoding of a rosbag2 message definition: 'ros2idl' for one in
    IDL, else 'ros2msg' (rosbags' rule, as the bag's MCAP schema records say)."""
    return 'ros2idl' if msgdef.startswith(_IDL_MARK) else 'ros2msg'


def _listener(view: 'LiveView') -> Any:
    """The server's callbacks (on a thread of the SDK's): who subscribed to what; the
    others are the SDK's defaults (they do nothing)."""
    from foxglove.websocket import ServerListener

    class Listener(ServerListener):
        def on_subscribe(self, client: Any, channel: Any) -> None:
            view.subscribed(client.id, channel.topic)
    return Listener()


class LiveView:
    """A Foxglove WebSocket server on ``endpoint``, fed through a dropping queue.

    Parameters
    ----------
    endpoint : cndsc_core.live.Endpoint
        Where to listen.
    rate_hz : float
        Messages per topic per second of sim time.
    name : str
        The server's name, as the Foxglove app shows it.

    Raises
    ------
    LiveError
        The port is in use or the host no address of this machine (checked with
        :func:`cndsc_core.live.check_port_free`, then by the server's own bind).
    """

    def __init__(self, endpoint: live.Endpoint, rate_hz: float = live.DEFAULT_RATE_HZ,
                 name: str = 'cndsc') -> None:
        try:
            live.check_port_free(endpoint.host, endpoint.port)
        except live.EndpointError as error:
            raise LiveError(str(error), error.part) from None
        import foxglove
        from foxglove.websocket import Capability

        self.endpoint = endpoint
        self._foxglove = foxglove
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name=name, host=endpoint.host, port=endpoint.port,
                capabilities=[Capability.Time], server_listener=_listener(self),
                context=self._context)
        except RuntimeError as error:  # FoxgloveError: the bind, after the check above
            raise LiveError(f'{endpoint.url}: cannot serve the live view '
                            f'({str(error).removeprefix("FoxgloveError: ")})') from None
        self.decimator = live.Decimator(rate_hz)
        self.queue = live.LiveQueue()
        self._channels: list[Any] = []
        self._topics: list[str] = []
        self._clock: int | None = None
        #: Topic → messages handed to the server.
        self.sent: dict[str, int] = {}
        #: Messages without a readable stamp (not little-endian CDR with a header): not sent.
        self.unstamped = 0
        #: Ids of the clients that subscribed to something.
        self.viewers: set[int] = set()
        self._viewer = threading.Event()
        self._thread = threading.Thread(target=self._forward, name='live_view', daemon=True)
        self._thread.start()

    def add_channel(self, topic: str, msgtype: str, msgdef: str) -> int:
        """Serve ``topic`` (ROS type ``msgtype``, its rosbag2 message definition ``msgdef``:
        the bag's own schema text); returns the index :meth:`offer` takes."""
        foxglove = self._foxglove
        schema = foxglove.Schema(name=msgtype, encoding=schema_encoding(msgdef),
                                 data=msgdef.encode())
        self._channels.append(foxglove.Channel(topic, schema=schema, message_encoding='cdr',
                                               context=self._context))
        self._topics.append(topic)
        self.sent[topic] = 0
        if topic == topics.CLOCK.name:
            self._clock = len(self._channels) - 1
        return len(self._channels) - 1

    def offer(self, index: int, data: bytes) -> None:
        """A message of channel ``index`` (its CDR): queued for the viewer if the decimation
        keeps it, dropped and counted if the queue is full. Never waits."""
        try:
            stamp = stamp_ns_from_cdr(data)
        except ValueError:
            self.unstamped += 1
            return
        if self.decimator.keep(index, stamp):
            self.queue.put(index, (stamp, data))

    def _forward(self) -> None:
        """The thread: queued messages to the server, the sim time with each /clock."""
        queue, channels, server = self.queue, self._channels, self._server
        while True:
            items = queue.take(0.5)
            for index, (stamp, data) in items:
                channels[index].log(data, log_time=stamp)
                self.sent[self._topics[index]] += 1
                if index == self._clock:
                    server.broadcast_time(stamp)
            if queue.closed and not items:
                return

    def subscribed(self, client: int, topic: str) -> None:
        """A client subscribed to ``topic`` (the server's callback)."""
        self.viewers.add(client)
        if topic == VIEWER_TOPIC or VIEWER_TOPIC not in self._topics:
            self._viewer.set()

    def has_viewer(self) -> bool:
        """Whether a viewer subscribed (to /plant/state where it is served)."""
        return self._viewer.is_set()

    def wait_for_viewer(self, timeout: float | None = None) -> bool:
        """Wait until :meth:`has_viewer` (at most ``timeout`` [s]); returns it."""
        return self._viewer.wait(timeout)

    def close(self) -> dict[str, Any]:
        """Forward what is queued (at most CLOSE_WAIT_S), stop the server; returns
        :meth:`report`."""
        self.queue.close()
        self._thread.join(CLOSE_WAIT_S)
        self._server.stop()
        return self.report()

    def report(self) -> dict[str, Any]:
        """The counts for summary.json's ``live``: ``url``, per topic ``sent`` and
        ``dropped`` (the queue's), ``unstamped``, ``viewers`` (clients that subscribed)."""
        dropped = {self._topics[index]: n for index, n in self.queue.dropped.items()}
        return {'url': self.endpoint.url, 'sent': dict(self.sent),
                'dropped': {topic: dropped.get(topic, 0) for topic in self._topics},
                'unstamped': self.unstamped, 'viewers': len(self.viewers)}
