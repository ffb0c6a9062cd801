"""A Foxglove WebSocket client as the Foxglove app is one: it offers both subprotocols
(``foxglove.sdk.v1`` and the legacy ``foxglove.websocket.v1``; a server built on the SDK
accepts only the first), reads ``serverInfo`` and the ``advertise`` messages, subscribes to
channels by topic and takes the binary frames: message data (opcode 1: subscription id,
log time, payload) and time (opcode 2)."""

import json
import struct
import time

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

SUBPROTOCOLS = ('foxglove.sdk.v1', 'foxglove.websocket.v1')
MESSAGE_DATA, TIME = 1, 2
_MESSAGE_HEAD = struct.Struct('<BIQ')
_TIME = struct.Struct('<BQ')


class FoxgloveClient:
    """One connection to a live view at ``url``, opened once the server listens (at most
    ``timeout`` [s] of refused connections: the server starts with the recorder)."""

    def __init__(self, url, timeout=60.0):
        deadline = time.monotonic() + timeout
        while True:
            try:
                self.ws = connect(url, subprotocols=list(SUBPROTOCOLS), open_timeout=timeout,
                                  max_size=None, compression=None, legacy=True)
                break
            except ConnectionRefusedError:  # polls for the event (the server listens)
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        self.subprotocol = self.ws.subprotocol
        self.server_info = None
        self.channels = {}  # topic -> advertised channel
        self.messages = {}  # topic -> [(log time, payload)]
        self.times = []
        self._by_subscription = {}

    def await_channels(self, topics):
        """Read until every one of ``topics`` has been advertised."""
        while not set(topics) <= set(self.channels):
            self._take(self.ws.recv(timeout=60))

    def subscribe(self, topics):
        """Subscribe to ``topics`` (advertised already)."""
        subscriptions = []
        for topic in topics:
            number = len(self._by_subscription) + 1
            self._by_subscription[number] = topic
            self.messages.setdefault(topic, [])
            subscriptions.append({'id': number, 'channelId': self.channels[topic]['id']})
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subscriptions}))

    def read_until_closed(self):
        """Take every frame until the server closes the connection."""
        try:
            while True:
                self._take(self.ws.recv())
        except ConnectionClosed:
            pass

    def close(self):
        self.ws.close()

    def drop(self):
        """End the connection without the closing handshake (a viewer that reads nothing
        would never read the server's answer)."""
        self.ws.close_socket()

    def _take(self, frame):
        if isinstance(frame, str):
            message = json.loads(frame)
            if message['op'] == 'serverInfo':
                self.server_info = message
            elif message['op'] == 'advertise':
                self.channels.update({c['topic']: c for c in message['channels']})
            return
        if frame[0] == MESSAGE_DATA:
            _, subscription, log_time = _MESSAGE_HEAD.unpack_from(frame)
            self.messages[self._by_subscription[subscription]].append(
                (log_time, bytes(frame[_MESSAGE_HEAD.size:])))
        elif frame[0] == TIME:
            self.times.append(_TIME.unpack_from(frame)[1])
