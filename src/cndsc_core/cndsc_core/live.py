"""The live view's pure parts: its endpoint, the decimation by sim stamp and the bounded
queue that drops for the viewer and counts what it dropped.

The live view is a Foxglove WebSocket server (``cndsc_runtime.live_view``) that forwards the
recorded CDR as it is. Between the recorder's callbacks and the server stands a
:class:`LiveQueue`: the callback only puts (never waits); when the queue is full the newest
message is dropped and counted, so a slow viewer costs the run nothing but its own view.
No ROS import, no foxglove import.
"""

from __future__ import annotations

import argparse
import math
import socket
import threading
from collections import deque
from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any

from cndsc_core.timebase import NS_PER_S

__all__ = ['DEFAULT_HOST', 'DEFAULT_RATE_HZ', 'MAX_RATE_HZ', 'QUEUE_CAPACITY', 'EndpointError',
           'Endpoint', 'parse_endpoint', 'url', 'check_port_free', 'check_rate', 'LiveSettings',
           'LiveOptionError', 'live_settings', 'add_live_options', 'Decimator', 'LiveQueue']

#: Where the live view listens unless told otherwise: this machine only.
DEFAULT_HOST = '127.0.0.1'
#: Messages per topic per second of sim time [Hz] a viewer gets by default (a plot's rate).
DEFAULT_RATE_HZ = 50.0
#: The highest ``--live-rate`` [Hz]: one bucket a nanosecond of sim time, every message.
MAX_RATE_HZ = 1e9
#: Messages the queue between the recorder and the server holds before it drops.
QUEUE_CAPACITY = 4096


class EndpointError(ValueError):
    """A live-view endpoint that cannot be served (its message names what is wrong);
    ``part`` is 'host' or 'port', the part at fault."""

    def __init__(self, message: str, part: str = 'port') -> None:
        super().__init__(message)
        self.part = part


@dataclass(frozen=True)
class Endpoint:
    """Where the live view listens.

    Attributes
    ----------
    host : str
        Address to bind (a name, an IPv4 or an IPv6 address).
    port : int
        TCP port, 1..65535.
    """

    host: str
    port: int

    @property
    def url(self) -> str:
        """``ws://HOST:PORT`` (an IPv6 address in brackets)."""
        return url(self.host, self.port)


def parse_endpoint(text: str, default_host: str = DEFAULT_HOST) -> Endpoint:
    """The :class:`Endpoint` of ``[HOST:]PORT`` (``[::1]:8765`` for an IPv6 address).

    Raises
    ------
    EndpointError
        No port, a port that is no whole number in 1..65535, or an empty host.
    """
    text = str(text).strip()
    if text.startswith('['):  # [IPv6]:PORT
        host, bracket, port = text[1:].partition(']')
        if not bracket or not port.startswith(':'):
            raise EndpointError(f'expected [HOST:]PORT, e.g. 8765 or 0.0.0.0:8765 (got {text!r})')
        port = port[1:]
    elif text.count(':') == 1:
        host, _, port = text.partition(':')
    elif ':' in text:
        raise EndpointError(f'an IPv6 host goes in brackets, [HOST]:PORT (got {text!r})')
    else:
        host, port = default_host, text
    if not host:
        raise EndpointError(f'empty host in {text!r} (leave HOST: out for {default_host})',
                            'host')
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise EndpointError(f'the port must be a whole number 1..65535 (got {text!r})')
    return Endpoint(host, int(port))


def url(host: str, port: int) -> str:
    """``ws://HOST:PORT`` of a live view (an IPv6 address in brackets)."""
    return f'ws://[{host}]:{port}' if ':' in host else f'ws://{host}:{port}'


def check_port_free(host: str, port: int) -> None:
    """Whether a server could listen on ``host``:``port`` now: a trial bind with
    SO_REUSEADDR, as the server's own (a port whose last connections wait in TIME_WAIT is
    free; one another process listens on is not).

    Raises
    ------
    EndpointError
        The host is no address of this machine, or the port is in use (the OS's reason).
    """
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError as error:
        raise EndpointError(f'{host}: not an address of this machine '
                            f'({error.strerror or error})', 'host') from None
    family, kind, protocol, _name, address = infos[0]
    with socket.socket(family, kind, protocol) as trial:
        trial.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            trial.bind(address)
        except OSError as error:
            reason = error.strerror or str(error)
            if error.errno in (98, 48):  # EADDRINUSE (Linux, BSD)
                raise EndpointError(f'{url(host, port)}: port {port} is in use ({reason}); '
                                    'choose another') from None
            raise EndpointError(f'{url(host, port)}: cannot listen there ({reason})',
                                'host') from None


def check_rate(rate_hz: object) -> float:
    """``rate_hz`` as a float in (0, MAX_RATE_HZ]; EndpointError otherwise."""
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) \
            or not math.isfinite(rate_hz) or not 0 < rate_hz <= MAX_RATE_HZ:
        raise EndpointError(f'must be a number of Hz in (0, {MAX_RATE_HZ:g}] (got {rate_hz!r})')
    return float(rate_hz)


@dataclass(frozen=True)
class LiveSettings:
    """A run's live view, as its options gave it.

    Attributes
    ----------
    endpoint : Endpoint
        Where it listens.
    rate_hz : float
        Messages per topic per second of sim time.
    wait : bool
        Step 0 (or a replay's start) waits for a viewer.
    """

    endpoint: Endpoint
    rate_hz: float = DEFAULT_RATE_HZ
    wait: bool = False

    def parameters(self) -> dict[str, Any]:
        """The recorder's parameters of this live view (``live_host``, ``live_port``,
        ``live_rate``, ``live_wait``)."""
        return {'live_host': self.endpoint.host, 'live_port': self.endpoint.port,
                'live_rate': self.rate_hz, 'live_wait': self.wait}


class LiveOptionError(ValueError):
    """A bad live-view option; ``option`` names it (``--live``, ``--live-rate``,
    ``--live-wait``) and the message says what is wrong."""

    def __init__(self, option: str, message: str) -> None:
        super().__init__(f'{option}: {message}')
        self.option = option


def live_settings(live: str | None, rate_hz: float | None = None, wait: bool = False,
                  check_port: bool = True) -> LiveSettings | None:
    """The :class:`LiveSettings` of the options ``--live [HOST:]PORT``, ``--live-rate HZ``
    (None: DEFAULT_RATE_HZ) and ``--live-wait``; None without ``--live``.

    Parameters
    ----------
    check_port : bool
        Also check that the port is free now (:func:`check_port_free`).

    Raises
    ------
    LiveOptionError
        A malformed endpoint, a port out of range or in use, a host that is no address of
        this machine, a bad rate, or ``--live-rate`` / ``--live-wait`` without ``--live``.
    """
    if live is None:
        for given, option in ((rate_hz is not None, '--live-rate'), (wait, '--live-wait')):
            if given:
                raise LiveOptionError(option, 'needs --live [HOST:]PORT')
        return None
    try:
        endpoint = parse_endpoint(live)
        if check_port:
            check_port_free(endpoint.host, endpoint.port)
    except EndpointError as error:
        raise LiveOptionError('--live', str(error)) from None
    try:
        rate = DEFAULT_RATE_HZ if rate_hz is None else check_rate(rate_hz)
    except EndpointError as error:
        raise LiveOptionError('--live-rate', str(error)) from None
    return LiveSettings(endpoint, rate, bool(wait))


def add_live_options(parser: argparse.ArgumentParser, what: str = 'the recorder',
                     start: str = 'step 0') -> None:
    """The live-view options (:mod:`cndsc_core.live`) of run_experiment.py, ab_compare.py,
    campaign.py and replay.py: ``what`` serves the view, ``--live-wait`` holds ``start``.
    Their values are checked by the run (:func:`live_settings`)."""
    group = parser.add_argument_group('live view in Foxglove (docs/ros_tools.md)')
    group.add_argument('--live', metavar='[HOST:]PORT',
                       help=f'serve a live view from {what}: a Foxglove WebSocket server with '
                       'every recorded topic (CDR, ros2msg schemas) and the sim time; HOST '
                       f'defaults to {DEFAULT_HOST} (this machine only), 0.0.0.0 binds '
                       'every interface')
    group.add_argument('--live-rate', type=float, default=None, metavar='HZ',
                       help='per topic, the first message of each 1/HZ of sim time (header '
                       f'stamps) goes to the viewer (default {DEFAULT_RATE_HZ:g})')
    group.add_argument('--live-wait', action='store_true',
                       help=f'wait for a viewer (a subscription to /plant/state) before '
                       f'{start}')


class Decimator:
    """Keeps, per topic, the first message of each ``1 / rate_hz`` of sim time: of stamps
    t, those whose period ``t // period`` is later than the last kept one's (at 1 kHz and
    50 Hz the stamps 0, 20, 40, ... ms). A message of the period just before is late and
    skipped (a replay's /clock from header stamps steps back where the reference was
    published ahead); one further back starts anew (a replay that loops).

    Parameters
    ----------
    rate_hz : float
        Messages per topic per second of sim time, > 0.
    """

    def __init__(self, rate_hz: float) -> None:
        #: The period [ns] of sim time each kept message stands for.
        self.period_ns = max(1, round(NS_PER_S / check_rate(rate_hz)))
        self._last: dict[Hashable, int] = {}

    def keep(self, topic: Hashable, stamp_ns: int) -> bool:
        """Whether the message of ``topic`` stamped ``stamp_ns`` [ns] goes to the viewer."""
        bucket = stamp_ns // self.period_ns
        last = self._last.get(topic)
        if last is not None and last - 1 <= bucket <= last:
            return False
        self._last[topic] = bucket
        return True


class LiveQueue:
    """A bounded queue between producers that must never wait and one consumer thread.

    :meth:`put` never blocks: when the queue holds ``capacity`` items the new one is dropped
    and counted under its topic (:attr:`dropped`).

    Parameters
    ----------
    capacity : int
        Items held at most.
    """

    def __init__(self, capacity: int = QUEUE_CAPACITY) -> None:
        self.capacity = capacity
        #: Topic → items dropped because the queue was full.
        self.dropped: dict[Hashable, int] = {}
        self._items: deque[tuple[Hashable, Any]] = deque()
        self._ready = threading.Condition()
        self._closed = False

    def put(self, topic: Hashable, item: Any) -> bool:
        """Queue ``item`` of ``topic``; False (and counted) when the queue is full or
        closed."""
        with self._ready:
            if self._closed or len(self._items) >= self.capacity:
                self.dropped[topic] = self.dropped.get(topic, 0) + 1
                return False
            self._items.append((topic, item))
            self._ready.notify()
        return True

    def take(self, timeout: float | None = None) -> list[tuple[Hashable, Any]]:
        """Every item queued, in order, once there is one (or ``timeout`` [s] has passed, or
        the queue is closed: then possibly none)."""
        with self._ready:
            if not self._items and not self._closed:
                self._ready.wait(timeout)
            items = list(self._items)
            self._items.clear()
        return items

    def close(self) -> None:
        """Refuse (and count) every later item; a waiting :meth:`take` returns."""
        with self._ready:
            self._closed = True
            self._ready.notify_all()

    @property
    def closed(self) -> bool:
        """Whether :meth:`close` was called."""
        return self._closed
