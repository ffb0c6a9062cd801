"""The one bag reader every script shares: a recorded run as numpy arrays.

A run's bag is a rosbag2 directory with one ``.mcap`` file holding the topics of
:data:`cndsc_core.topics.RECORDED_TOPICS`, as CDR bytes the way the recorder received them.
:class:`RunReader` opens it once with rosbags' ``AnyReader`` (the bag's own message
definitions, else the ``Stores.ROS2_JAZZY`` typestore) and gives its raw messages
(:meth:`RunReader.raw`), its decoded streams (:meth:`RunReader.streams`), the checked run
(:meth:`RunReader.run`), and for the bag tools what the bag says of itself
(:meth:`RunReader.metadata`) and each message's sim time (:meth:`RunReader.header_stamp`).
Messages are deserialized by rosbags; the regular bulk of each topic goes through
:mod:`cndsc_analysis.fastdecode` instead (same arrays, faster). No rclpy import here.

Example
-------
>>> with RunReader('runs/demo/ex1_dsc_pe') as reader:           # doctest: +SKIP
...     run = reader.run()
...     sent = [record.recv_ns for record in reader.raw(['/control'])]
>>> run = read_run('runs/demo/ex1_dsc_pe/bag')                    # doctest: +SKIP
>>> run.state.t, run.state['x1'], run.reference_rate              # doctest: +SKIP
>>> run.diagnostics.frame_id, run.counts['/control']              # doctest: +SKIP
"""

import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, NamedTuple

import numpy as np

from cndsc_analysis import fastdecode
from cndsc_analysis.fastdecode import FIELDS
from cndsc_core import topics
from cndsc_core.timebase import seconds, stamp_ns, stamp_ns_from_cdr

__all__ = ['BagError', 'RawMessage', 'TopicMetadata', 'BagMetadata', 'Stream', 'Run',
           'RunReader', 'read_run', 'REQUIRED_TOPICS', 'OPTIONAL_TOPICS', 'STREAM_TYPES']

#: Recorded topics a run may lack (absent, or with 0 messages): a controller need not publish
#: diagnostics; :attr:`Run.diagnostics` is then an empty :class:`Stream`.
OPTIONAL_TOPICS = (topics.DIAGNOSTICS.name,)
#: Topics a run's bag must hold (with at least one message each) for :meth:`RunReader.run`
#: by default: every recorded topic but :data:`OPTIONAL_TOPICS`.
REQUIRED_TOPICS = tuple(tp.name for tp in topics.RECORDED_TOPICS
                        if tp.name not in OPTIONAL_TOPICS)
#: Topic types :meth:`RunReader.streams` decodes into a :class:`Stream`.
STREAM_TYPES = (topics.JOINT_STATE, topics.CLOCK.type)
#: Message layouts of one topic (a frame_id each, e.g. the controller commanding a step) the
#: fast path decodes before the rest goes message by message through rosbags.
FAST_LAYOUTS = 16
#: Types a message may begin with for :meth:`RunReader.header_stamp` to find its sim time.
_STAMP_TYPES = ('std_msgs/msg/Header', 'builtin_interfaces/msg/Time')

#: A bag or run directory as the readers take it.
PathLike = str | os.PathLike[str]


class BagError(Exception):
    """A bag that cannot be read as a run; the message names the file and what is wrong."""


class RawMessage(NamedTuple):
    """One message as the bag stores it.

    Attributes
    ----------
    topic : str
        Topic name.
    msgtype : str
        ROS type name.
    recv_ns : int
        Bag time (the recorder's receive time) in ns.
    data : bytes
        The serialized (CDR) message.
    """

    topic: str
    msgtype: str
    recv_ns: int
    data: bytes


class TopicMetadata(NamedTuple):
    """One topic as ``metadata.yaml`` and the ``.mcap`` schema describe it.

    Attributes
    ----------
    name : str
        Topic name.
    msgtype : str
        ROS type name.
    message_count : int
        Messages ``metadata.yaml`` lists.
    serialization_format : str
        'cdr'.
    offered_qos_profiles : list
        rosbags ``Qos`` objects (empty when the writer offered none, as the recorder does).
    msgdef : str
        The message definition the bag carries ('' if none).
    rihs01 : str
        The type's hash (``RIHS01_...``; '' if none).
    """

    name: str
    msgtype: str
    message_count: int
    serialization_format: str
    offered_qos_profiles: list[Any]
    msgdef: str
    rihs01: str


@dataclass(frozen=True)
class BagMetadata:
    """What a bag's ``metadata.yaml`` says of it (``ros2 bag info``'s fields).

    Attributes
    ----------
    files : tuple of str
        Its file (a run bag has one ``.mcap``).
    storage_identifier : str
        'mcap'.
    ros_distro : str
        The writer's ``ros_distro`` ('' if none).
    start_ns : int
        Bag time of the first message [ns] (0 for an empty bag).
    duration_ns : int
        Last minus first bag time [ns] (0 for an empty bag).
    message_count : int
        Messages in the bag.
    topics : tuple of TopicMetadata
        In the order of ``metadata.yaml``.
    """

    files: tuple[str, ...]
    storage_identifier: str
    ros_distro: str
    start_ns: int
    duration_ns: int
    message_count: int
    topics: tuple[TopicMetadata, ...]


# --------------------------------------------------------------------------- streams


@dataclass
class Stream:
    """All messages of one topic, as arrays (one row per message, in bag order).

    Attributes
    ----------
    topic : str
        Topic name.
    msgtype : str
        ROS type name.
    stamp_ns : numpy.ndarray of int64
        ``header.stamp`` (simulation time) in ns (for /clock: ``clock``).
    recv_ns : numpy.ndarray of int64
        Bag time (recorder's receive time) in ns.
    names : tuple of str
        JointState ``name`` labels (empty for /clock).
    position, velocity, effort : numpy.ndarray
        ``(count, len(names))`` arrays, or ``(count, 0)`` when the field is empty.
    frame_ids : tuple of str
        Distinct ``header.frame_id`` values, in order of first appearance.
    source : str
        The bag file, for error messages.
    frame_index : numpy.ndarray of int, optional
        Per message, the index of its ``header.frame_id`` in ``frame_ids``; None: every
        message has ``frame_ids[0]`` (or '' without any). :attr:`message_frame_ids` reads it.
    """

    topic: str
    msgtype: str
    stamp_ns: np.ndarray
    recv_ns: np.ndarray
    names: tuple[str, ...] = ()
    position: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    effort: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    frame_ids: tuple[str, ...] = ()
    source: str = ''
    frame_index: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.stamp_ns.shape[0])

    @property
    def t(self) -> np.ndarray:
        """Simulation time of each message in s (float64)."""
        return seconds(self.stamp_ns)

    @property
    def recv_t(self) -> np.ndarray:
        """Bag (receive) time of each message in s since the stream's first message."""
        if len(self) == 0:
            return np.zeros(0)
        return seconds(self.recv_ns - self.recv_ns[0])

    @property
    def frame_id(self) -> str:
        """The stream's ``header.frame_id`` (its first one; '' if none)."""
        return self.frame_ids[0] if self.frame_ids else ''

    @property
    def message_frame_ids(self) -> np.ndarray:
        """Each message's ``header.frame_id`` (an object array of str, one per message): in
        a run with several controllers, /plant/state's carry the commanding controller of
        each step (:mod:`cndsc_core.switching`)."""
        names = np.asarray(self.frame_ids or ('',), dtype=object)
        if self.frame_index is None:
            return np.full(len(self), names[0], dtype=object)
        return names[self.frame_index]

    def _index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise BagError(f'{self.source}: {self.topic} has no value named {name!r} '
                           f'(names: {", ".join(self.names) or "none"})') from None

    def value(self, name: str, field: str = 'position') -> np.ndarray:
        """Column ``name`` of ``field`` ('position', 'velocity' or 'effort').

        Raises
        ------
        BagError
            If ``name`` is not among the labels or ``field`` is empty on this topic.
        """
        j = self._index(name)
        array = getattr(self, field)
        if array.shape[1] != len(self.names):
            raise BagError(f'{self.source}: {self.topic} carries no {field} values '
                           f'(wanted {name!r})')
        return array[:, j]

    def __getitem__(self, name: str) -> np.ndarray:
        """Column ``name`` of the first populated field: position, else effort, else velocity."""
        for fld in ('position', 'effort', 'velocity'):
            if getattr(self, fld).shape[1] == len(self.names) and self.names:
                return self.value(name, fld)
        self._index(name)
        raise BagError(f'{self.source}: {self.topic} carries no values (wanted {name!r})')

    def __contains__(self, name: object) -> bool:
        return name in self.names

    def columns(self, prefix: str) -> list[str]:
        """Names ``prefix1, prefix2, ...`` present on this stream, in index order."""
        out: list[str] = []
        i = 1
        while f'{prefix}{i}' in self.names:
            out.append(f'{prefix}{i}')
            i += 1
        return out

    def indices(self, prefix: str) -> list[int]:
        """The i of every name ``prefix{i}`` on this stream (any i ≥ 1, gaps allowed), sorted."""
        return sorted(int(rest) for rest in (name.removeprefix(prefix) for name in self.names
                                             if name.startswith(prefix))
                      if rest.isdigit() and not rest.startswith('0'))


@dataclass
class Run:
    """One recorded run: a :class:`Stream` per recorded topic.

    Attributes
    ----------
    path : pathlib.Path
        The bag directory.
    streams : dict
        Topic name → :class:`Stream` (every topic in the bag that has a known type).
    """

    path: Path
    streams: dict[str, Stream]

    def _get(self, topic: topics.Topic) -> Stream:
        try:
            return self.streams[topic.name]
        except KeyError:
            raise BagError(f'{self.path}: no messages on {topic.name}') from None

    @property
    def clock(self) -> Stream:
        """/clock stream (``stamp_ns`` = the clock value)."""
        return self._get(topics.CLOCK)

    @property
    def state(self) -> Stream:
        """/plant/state stream (``x1..xn``)."""
        return self._get(topics.STATE)

    @property
    def truth(self) -> Stream:
        """/plant/truth stream (``f1..fn, g1..gn``)."""
        return self._get(topics.TRUTH)

    @property
    def reference(self) -> Stream:
        """/reference stream (``yr``; position y_r, velocity dy_r/dt)."""
        return self._get(topics.REFERENCE)

    @property
    def reference_rate(self) -> np.ndarray:
        """dy_r/dt of each /reference message (its velocity)."""
        return self.reference.value('yr', 'velocity')

    @property
    def control(self) -> Stream:
        """/control stream (``u`` in effort)."""
        return self._get(topics.CONTROL)

    @property
    def diagnostics(self) -> Stream:
        """/controller/diagnostics stream (frame_id = controller name).

        Optional (:data:`OPTIONAL_TOPICS`): a run without diagnostics messages gives an empty
        stream (no messages, no names), so ``'w_norm1' in run.diagnostics`` is simply False.
        """
        stream = self.streams.get(topics.DIAGNOSTICS.name)
        if stream is None:
            empty = np.zeros(0, dtype=np.int64)
            stream = Stream(topics.DIAGNOSTICS.name, topics.DIAGNOSTICS.type, empty, empty,
                            source=str(self.path))
        return stream

    @property
    def disturbed(self) -> bool:
        """Whether the run had disturbances on (its bag holds /plant/link)."""
        return topics.LINK.name in self.streams

    @property
    def measured(self) -> Stream:
        """/plant/measured stream (``x1..xn``): what the controller received (runs with
        disturbances; delivered steps only)."""
        return self._get(topics.MEASURED)

    @property
    def applied(self) -> Stream:
        """/plant/applied stream (``u_applied``, ``d`` in effort; runs with disturbances)."""
        return self._get(topics.APPLIED)

    @property
    def link(self) -> Stream:
        """/plant/link stream (``state_dropped``, ``control_arrived`` as 0/1 and
        ``state_source_step`` in position; runs with disturbances)."""
        return self._get(topics.LINK)

    @property
    def controller(self) -> str:
        """Controller name from the diagnostics frame_id ('dsc_pe', 'pd_law', ...; '' if
        the run has no diagnostics)."""
        return self.diagnostics.frame_id

    @property
    def order(self) -> int:
        """Plant order n (number of ``x`` labels on /plant/state)."""
        return len(self.state.columns('x'))

    @property
    def counts(self) -> dict[str, int]:
        """Topic name → number of messages."""
        return {name: len(stream) for name, stream in self.streams.items()}


# --------------------------------------------------------------------------- reading


def _resolve(path: PathLike) -> tuple[Path, Path]:
    """``(bag_dir, mcap_file)`` of a rosbag2 directory or a run directory holding ``bag/``."""
    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag directory')
    if not path.is_dir():
        raise BagError(f'{path}: not a directory (a bag is a rosbag2 directory)')
    if not (path / 'metadata.yaml').exists() and (path / 'bag').is_dir():
        path = path / 'bag'
    if not any(path.iterdir()):
        raise BagError(f'{path}: empty directory, no bag in it')
    if not (path / 'metadata.yaml').is_file():
        raise BagError(f'{path / "metadata.yaml"}: missing ({path} is neither a rosbag2 '
                       'directory nor a run directory holding bag/)')
    mcaps = sorted(path.glob('*.mcap'))
    if len(mcaps) != 1:
        raise BagError(f'{path}: holds {len(mcaps)} .mcap files, a run bag has exactly one')
    return path, mcaps[0]


class RunReader:
    """A run's bag, opened once: its raw messages, decoded streams and the checked run.

    Use it as a context manager (or call :meth:`open` and :meth:`close`); the directory is
    resolved once, by the constructor, and the ``.mcap`` file is opened once, by
    :meth:`open`.

    Parameters
    ----------
    path : path-like
        The rosbag2 directory, or a run directory holding ``bag/``.

    Attributes
    ----------
    path : pathlib.Path
        The bag directory.
    mcap : pathlib.Path
        Its ``.mcap`` file.
    types : dict
        Topic → ROS type name, for every topic in the bag (filled by :meth:`open`).
    counts : dict
        Topic → number of messages ``metadata.yaml`` lists (filled by :meth:`open`).

    Raises
    ------
    BagError
        Missing or empty directory, no ``metadata.yaml``, not exactly one ``.mcap``.
    """

    def __init__(self, path: PathLike) -> None:
        self.path, self.mcap = _resolve(path)
        self.types: dict[str, str] = {}
        self.counts: dict[str, int] = {}
        self._reader: Any = None  # rosbags' AnyReader while open

    def _unreadable(self, exc: Exception) -> BagError:
        return BagError(f'{self.mcap}: cannot read the bag ({str(exc) or type(exc).__name__})')

    def open(self) -> 'RunReader':
        """Open the bag; returns ``self``.

        Raises
        ------
        BagError
            If rosbags cannot open it (corrupt or truncated file, bad metadata).
        """
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        if self._reader is not None:
            raise BagError(f'{self.mcap}: the reader is already open')
        try:
            reader = AnyReader([self.path],
                               default_typestore=get_typestore(Stores.ROS2_JAZZY))
            reader.open()
        except Exception as exc:  # rosbags raises several kinds; all mean "cannot read"
            raise self._unreadable(exc) from None
        self._reader = reader
        self.types = {c.topic: c.msgtype for c in reader.connections}
        self.counts = {name: info.msgcount for name, info in reader.topics.items()}
        return self

    def close(self) -> None:
        """Close the bag (a no-op if it is not open)."""
        reader, self._reader = self._reader, None
        if reader is not None:
            reader.close()

    def __enter__(self) -> 'RunReader':
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()

    def _open_reader(self) -> Any:
        if self._reader is None:
            raise BagError(f'{self.mcap}: the reader is not open (use it in a with block)')
        return self._reader

    def raw(self, topic_names: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """The bag's messages as stored, in bag-time order.

        Parameters
        ----------
        topic_names : iterable of str, optional
            Only these topics (default: all); names not in the bag are ignored.

        Yields
        ------
        RawMessage

        Raises
        ------
        BagError
            Unreadable or corrupt data, or (once all messages were read) fewer messages on
            a topic than ``metadata.yaml`` lists.
        """
        reader = self._open_reader()
        wanted = None if topic_names is None else set(topic_names)
        connections = [c for c in reader.connections if wanted is None or c.topic in wanted]
        if not connections:
            return  # an empty selection would mean "all" to rosbags
        seen = dict.fromkeys((c.topic for c in connections), 0)
        try:
            for connection, recv_ns, data in reader.messages(connections=connections):
                seen[connection.topic] += 1
                yield RawMessage(connection.topic, connection.msgtype, recv_ns, data)
        except Exception as exc:  # as in open(): rosbags' errors all mean "cannot read"
            raise self._unreadable(exc) from None
        for topic, count in seen.items():
            if self.counts.get(topic, count) != count:
                raise BagError(f'{self.mcap}: truncated: metadata.yaml lists '
                               f'{self.counts[topic]} messages on {topic}, the file holds '
                               f'{count}')

    def metadata(self) -> BagMetadata:
        """What the open bag's ``metadata.yaml`` (and its ``.mcap`` schemas) say of it."""
        reader = self._open_reader()
        (bag,) = reader.readers  # one rosbag2 directory
        count = reader.message_count
        # rosbags' end_time is one past the last message
        start, duration = (reader.start_time, reader.duration - 1) if count else (0, 0)
        entries = []
        for connection in bag.connections:
            ext = connection.ext
            entries.append(TopicMetadata(connection.topic, connection.msgtype,
                                         connection.msgcount, ext.serialization_format,
                                         list(ext.offered_qos_profiles),
                                         connection.msgdef.data, connection.digest or ''))
        return BagMetadata((self.mcap.name,), 'mcap', bag.ros_distro or '', start, duration,
                           count, tuple(entries))

    def has_stamp(self, msgtype: str) -> bool:
        """Whether messages of ``msgtype`` begin with a time: a ``std_msgs/Header`` (its
        stamp) or a ``builtin_interfaces/Time`` (``rosgraph_msgs/Clock``)."""
        fields = self._open_reader().typestore.fielddefs.get(msgtype, ((), ()))[1]
        return bool(fields) and fields[0][1][1] in _STAMP_TYPES

    def header_stamp(self, record: RawMessage) -> int | None:
        """The sim time [ns] of one raw message: its ``header.stamp`` (a Clock's ``clock``);
        None for a type without one (:meth:`has_stamp`).

        Raises
        ------
        BagError
            If the message is not a valid one of its type.
        """
        if not self.has_stamp(record.msgtype):
            return None
        try:
            return stamp_ns_from_cdr(record.data)
        except ValueError:  # big-endian CDR, or too short: decode it
            message = self.deserialize(record.data, record.msgtype)
            fields = self._open_reader().typestore.fielddefs[record.msgtype][1]
            first = getattr(message, fields[0][0])
            return stamp_ns(first.stamp if hasattr(first, 'stamp') else first)

    def deserialize(self, data: bytes, msgtype: str) -> Any:
        """One message decoded by rosbags (its typestore for this bag).

        Raises
        ------
        BagError
            If ``data`` is not a valid ``msgtype``.
        """
        reader = self._open_reader()
        try:
            return reader.deserialize(data, msgtype)
        except Exception as exc:
            raise BagError(f'{self.mcap}: not a valid {msgtype} ({exc})') from None

    def _decode(self, topic: str, msgtype: str, payloads: list[bytes],
                k: int | np.integer) -> Any:
        reader = self._open_reader()
        try:
            return reader.deserialize(payloads[k], msgtype)
        except Exception as exc:
            raise BagError(f'{self.mcap}: {topic}: message {k} is not a valid {msgtype} '
                           f'({exc})') from None

    def streams(self, topic_names: Iterable[str] | None = None,
                fast: bool = True) -> dict[str, Stream]:
        """Every JointState and Clock topic of the bag (or those in ``topic_names``), decoded.

        Parameters
        ----------
        topic_names : iterable of str, optional
            Only these topics (default: every topic of a type in :data:`STREAM_TYPES`).
        fast : bool
            Decode the regular bulk of each topic with :mod:`cndsc_analysis.fastdecode`
            (default); False: every message with rosbags. The arrays are the same.

        Returns
        -------
        dict
            Topic → :class:`Stream`, for the selected topics that have messages.

        Raises
        ------
        BagError
            On unreadable, truncated or corrupt input, or a topic whose messages do not
            form one stream (names or field lengths that change).
        """
        wanted = None if topic_names is None else set(topic_names)
        selected = [name for name, msgtype in self.types.items() if msgtype in STREAM_TYPES
                    and (wanted is None or name in wanted)]
        received: dict[str, tuple[list[int], list[bytes]]] = {name: ([], [])
                                                               for name in selected}
        for record in self.raw(selected):
            entry = received[record.topic]
            entry[0].append(record.recv_ns)
            entry[1].append(record.data)
        streams = {}
        for topic, (recv_list, payloads) in received.items():
            if not payloads:
                continue
            msgtype = self.types[topic]
            recv = np.asarray(recv_list, dtype=np.int64)
            if msgtype == topics.CLOCK.type:
                stamps = self._clock_stamps(topic, msgtype, payloads, fast)
                streams[topic] = Stream(topic, msgtype, stamps, recv, source=str(self.mcap))
            else:
                stamps, names, values, frame_ids, index = self._joint_states(
                    topic, msgtype, payloads, fast)
                streams[topic] = Stream(topic, msgtype, stamps, recv, names,
                                        values['position'], values['velocity'],
                                        values['effort'], frame_ids, str(self.mcap),
                                        None if len(frame_ids) == 1 else index)
        return streams

    def _clock_stamps(self, topic: str, msgtype: str, payloads: list[bytes],
                      fast: bool) -> np.ndarray:
        stamps = np.empty(len(payloads), dtype=np.int64)
        left = np.ones(len(payloads), dtype=bool)
        stamps[0] = stamp_ns(self._decode(topic, msgtype, payloads, 0).clock)
        left[0] = False
        if fast:
            rows, fast_stamps = fastdecode.clock_stamps(payloads)
            stamps[rows], left[rows] = fast_stamps, False
        for k in np.flatnonzero(left):
            stamps[k] = stamp_ns(self._decode(topic, msgtype, payloads, k).clock)
        return stamps

    def _joint_states(self, topic: str, msgtype: str, payloads: list[bytes], fast: bool
                      ) -> tuple[np.ndarray, tuple[str, ...], dict[str, np.ndarray],
                                 tuple[str, ...], np.ndarray]:
        """Stamps, names, values (field → array), frame_ids and each message's index into
        them of one JointState topic.

        The fast path decodes the messages laid out like the first one, then, for up to
        :data:`FAST_LAYOUTS` other layouts (another frame_id: a run that switches
        controllers), those laid out like the first message of each; rosbags decodes the
        rest one by one. The arrays are the same either way.
        """
        where = f'{self.mcap}: {topic}'
        first = self._decode(topic, msgtype, payloads, 0)
        names = tuple(first.name)
        widths = {name: len(getattr(first, name)) for name in FIELDS}
        for name, width in widths.items():
            if width not in (0, len(names)):
                raise BagError(f'{where}: {name} has {width} values for {len(names)} names')
        count = len(payloads)
        stamps = np.empty(count, dtype=np.int64)
        values = {name: np.empty((count, widths[name])) for name in FIELDS}
        frame_ids = [first.header.frame_id]
        index = np.zeros(count, dtype=np.int64)
        left = np.ones(count, dtype=bool)

        def take(k: int | np.integer, message: Any) -> None:
            """Check message k (decoded by rosbags) against the first and store it."""
            if tuple(message.name) != names:
                raise BagError(f'{where}: the names change at message {k} '
                               f'({", ".join(names)} → {", ".join(message.name)})')
            stamps[k] = stamp_ns(message.header.stamp)
            for name in FIELDS:
                array = getattr(message, name)
                if len(array) != widths[name]:
                    raise BagError(f'{where}: message {k} has {len(array)} {name} values, '
                                   f'message 0 has {widths[name]}')
                values[name][k] = array
            if message.header.frame_id not in frame_ids:
                frame_ids.append(message.header.frame_id)
            index[k] = frame_ids.index(message.header.frame_id)
            left[k] = False

        take(0, first)
        if fast:
            model, modelled = first, 0
            for _layout in range(FAST_LAYOUTS):
                # the model's own payload first: its length and encapsulation lead the batch
                batch = np.concatenate(([modelled], np.flatnonzero(left)))
                rows, fast_stamps, fast_values = fastdecode.joint_states(
                    [payloads[k] for k in batch], model)
                rows = batch[rows]
                stamps[rows], left[rows] = fast_stamps, False
                index[rows] = frame_ids.index(model.header.frame_id)
                for name in FIELDS:
                    values[name][rows] = fast_values[name]
                remaining = np.flatnonzero(left)
                if not len(remaining):
                    break
                modelled = int(remaining[0])  # the first message of another layout
                model = self._decode(topic, msgtype, payloads, modelled)
                take(modelled, model)
        for k in np.flatnonzero(left):
            take(k, self._decode(topic, msgtype, payloads, k))
        return stamps, names, values, tuple(frame_ids), index

    def run(self, required: Iterable[str] = REQUIRED_TOPICS, fast: bool = True) -> Run:
        """The bag as a checked :class:`Run`.

        Parameters
        ----------
        required : iterable of str
            Topics that must be present with the type of the topic table and at least one
            message (default: :data:`REQUIRED_TOPICS`, every recorded topic but the
            optional diagnostics). Any recorded topic present must have its table type.
        fast : bool
            As for :meth:`streams`.

        Returns
        -------
        Run

        Raises
        ------
        BagError
            Truncated or corrupt ``.mcap``, a foreign bag, a required topic missing, empty
            or of the wrong type, a malformed message. The message names the file and what
            is wrong.
        """
        streams = self.streams(fast=fast)
        required = tuple(required)
        types = self.types
        checked = dict.fromkeys((*required, *OPTIONAL_TOPICS))
        wrong = [f'{name} is {types[name]}, expected {topics.topic_by_name(name).type}'
                 for name in checked
                 if name in types and types[name] != topics.topic_by_name(name).type]
        if wrong:
            raise BagError(f'{self.mcap}: wrong topic types: {"; ".join(wrong)}')
        missing = [name for name in required if name not in streams]
        if missing:
            if not any(name in types for name in REQUIRED_TOPICS):
                found = ', '.join(sorted(types)) or 'no topics'
                raise BagError(f'{self.mcap}: not a cndsc run bag (missing '
                               f'{", ".join(missing)}; it holds {found})')
            raise BagError(f'{self.mcap}: missing required topics: {", ".join(missing)}')
        return Run(self.path, streams)


def read_run(path: PathLike, required: Iterable[str] = REQUIRED_TOPICS) -> Run:
    """Read a run's bag into a :class:`Run` (``RunReader(path)``, opened once).

    Parameters
    ----------
    path : path-like
        The rosbag2 directory (or a run directory holding ``bag/``).
    required : iterable of str
        As for :meth:`RunReader.run`.

    Returns
    -------
    Run

    Raises
    ------
    BagError
        Missing/empty directory, no ``metadata.yaml``, and everything
        :meth:`RunReader.run` raises.
    """
    with RunReader(path) as reader:
        return reader.run(required)

