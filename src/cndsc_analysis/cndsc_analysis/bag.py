"""The one bag reader every script shares: a recorded run as numpy arrays.

A run's bag (``shared/design/interface.md``, "Bags") is a rosbag2 directory with one
``.mcap`` file holding the topics of :data:`cndsc_core.topics.RECORDED_TOPICS`. The
container is read with rosbags' ``AnyReader`` (``Stores.ROS2_JAZZY`` typestore); the CDR
payloads are decoded here, vectorised with numpy, because

- rosbags' ``deserialize_cdr`` rejects what ``rclpy.serialization.serialize_message``
  produces for ``sensor_msgs/JointState`` ("CDR message size mismatch": rclpy's buffer has
  trailing bytes), and
- one topic's messages all share one layout (same names, same frame_id), so a whole topic
  decodes as a few strided numpy views: ~0.5 s for 6 × 20001 messages instead of ~1.5 s.

Messages whose layout differs from the topic's first message are decoded one by one by a
plain CDR parser (same result, slower). No rclpy import here.

Example
-------
>>> run = read_run('runs/demo/dsc_pe/bag')            # doctest: +SKIP
>>> run.state.t, run.state['x1'], run.reference_rate   # doctest: +SKIP
>>> run.diagnostics.frame_id, run.counts['/control']   # doctest: +SKIP
"""

import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cndsc_core import topics

__all__ = ['BagError', 'Stream', 'Run', 'read_run', 'read_streams', 'read_raw', 'open_bag_dir',
           'header_stamp_ns', 'REQUIRED_TOPICS']

#: Topics a run's bag must hold (with at least one message each) for :func:`read_run`.
REQUIRED_TOPICS = tuple(tp.name for tp in topics.RECORDED_TOPICS)

_NS = 1_000_000_000
_FIELDS = ('position', 'velocity', 'effort')


class BagError(Exception):
    """A bag that cannot be read as a run; the message names the file and what is wrong."""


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
    """

    topic: str
    msgtype: str
    stamp_ns: np.ndarray
    recv_ns: np.ndarray
    names: tuple = ()
    position: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    velocity: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    effort: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    frame_ids: tuple = ()
    source: str = ''

    def __len__(self):
        return int(self.stamp_ns.shape[0])

    @property
    def t(self):
        """Simulation time of each message in s (float64)."""
        return self.stamp_ns * 1e-9

    @property
    def recv_t(self):
        """Bag (receive) time of each message in s since the stream's first message."""
        if len(self) == 0:
            return np.zeros(0)
        return (self.recv_ns - self.recv_ns[0]) * 1e-9

    @property
    def frame_id(self):
        """The stream's ``header.frame_id`` (its first one; '' if none)."""
        return self.frame_ids[0] if self.frame_ids else ''

    def _index(self, name):
        try:
            return self.names.index(name)
        except ValueError:
            raise BagError(f'{self.source}: {self.topic} has no value named {name!r} '
                           f'(names: {", ".join(self.names) or "none"})') from None

    def value(self, name, field='position'):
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

    def __getitem__(self, name):
        """Column ``name`` of the first populated field: position, else effort, else velocity."""
        for fld in ('position', 'effort', 'velocity'):
            if getattr(self, fld).shape[1] == len(self.names) and self.names:
                return self.value(name, fld)
        self._index(name)
        raise BagError(f'{self.source}: {self.topic} carries no values (wanted {name!r})')

    def __contains__(self, name):
        return name in self.names

    def columns(self, prefix):
        """Names ``prefix1, prefix2, ...`` present on this stream, in index order."""
        out, i = [], 1
        while f'{prefix}{i}' in self.names:
            out.append(f'{prefix}{i}')
            i += 1
        return out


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
    streams: dict

    def _get(self, topic):
        try:
            return self.streams[topic.name]
        except KeyError:
            raise BagError(f'{self.path}: no messages on {topic.name}') from None

    @property
    def clock(self):
        """/clock stream (``stamp_ns`` = the clock value)."""
        return self._get(topics.CLOCK)

    @property
    def state(self):
        """/plant/state stream (``x1..xn``)."""
        return self._get(topics.STATE)

    @property
    def truth(self):
        """/plant/truth stream (``f1..fn, g1..gn``)."""
        return self._get(topics.TRUTH)

    @property
    def reference(self):
        """/reference stream (``yr``; position y_r, velocity dy_r/dt)."""
        return self._get(topics.REFERENCE)

    @property
    def reference_rate(self):
        """dy_r/dt of each /reference message (its velocity)."""
        return self.reference.value('yr', 'velocity')

    @property
    def control(self):
        """/control stream (``u`` in effort)."""
        return self._get(topics.CONTROL)

    @property
    def diagnostics(self):
        """/controller/diagnostics stream (frame_id = controller kind)."""
        return self._get(topics.DIAGNOSTICS)

    @property
    def controller(self):
        """Controller kind from the diagnostics frame_id ('dsc_pe' / 'dsc_classic')."""
        return self.diagnostics.frame_id

    @property
    def order(self):
        """Plant order n (number of ``x`` labels on /plant/state)."""
        return len(self.state.columns('x'))

    @property
    def counts(self):
        """Topic name → number of messages."""
        return {name: len(stream) for name, stream in self.streams.items()}


# --------------------------------------------------------------------------- CDR


def _endian(raw, source, topic):
    if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
        raise BagError(f'{source}: {topic}: message is not CDR (XCDR1) encapsulated')
    return '<' if raw[1] == 1 else '>'


class _Layout:
    """Where one JointState message keeps its parts (offsets into the payload after the
    4-byte encapsulation header)."""

    __slots__ = ('checks', 'end', 'fields', 'frame_id', 'names')

    def __init__(self, frame_id, names, fields, checks, end):
        self.frame_id = frame_id
        self.names = names
        self.fields = fields          # {'position': (offset, count), ...}
        self.checks = checks          # [(offset, bytes)] that identify the layout
        self.end = end


def _joint_state_layout(payload, e):
    """Parse the layout of one JointState payload; ValueError if truncated/malformed."""
    size = len(payload)
    u32 = struct.Struct(e + 'I')
    checks = []
    pos = 8  # stamp: int32 sec, uint32 nanosec

    def need(n):
        if pos + n > size:
            raise ValueError(f'truncated at byte {pos + 4} (needs {n} more)')

    def read_string():
        nonlocal pos
        pos = (pos + 3) & ~3
        need(4)
        length = u32.unpack_from(payload, pos)[0]
        start = pos
        pos += 4
        need(length)
        if length == 0:
            raise ValueError(f'string without terminator at byte {start + 4}')
        text = bytes(payload[pos:pos + length - 1])
        checks.append((start, bytes(payload[start:pos + length])))
        pos += length
        return text.decode('utf-8')

    frame_id = read_string()
    pos = (pos + 3) & ~3
    need(4)
    count = u32.unpack_from(payload, pos)[0]
    checks.append((pos, bytes(payload[pos:pos + 4])))
    pos += 4
    if count > size:
        raise ValueError(f'implausible name count {count}')
    names = tuple(read_string() for _ in range(count))
    fields = {}
    for name in _FIELDS:
        pos = (pos + 3) & ~3
        need(4)
        count = u32.unpack_from(payload, pos)[0]
        checks.append((pos, bytes(payload[pos:pos + 4])))
        pos += 4
        if count:
            pos = (pos + 7) & ~7
        need(8 * count)
        fields[name] = (pos, count)
        pos += 8 * count
    return _Layout(frame_id, names, fields, checks, pos)


def _stamps(block, e):
    sec = block[:, 4:8].copy().view(e + 'i4')[:, 0].astype(np.int64)
    nsec = block[:, 8:12].copy().view(e + 'u4')[:, 0].astype(np.int64)
    return sec * _NS + nsec


def _decode_clock(raws, source, topic):
    stamps = np.empty(len(raws), dtype=np.int64)
    if not raws:
        return stamps
    e = _endian(raws[0], source, topic)
    lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=len(raws))
    if lengths.min() < 12:
        k = int(np.argmin(lengths))
        raise BagError(f'{source}: {topic}: message {k} is truncated ({lengths[k]} bytes)')
    for length in np.unique(lengths):
        idx = np.flatnonzero(lengths == length)
        block = np.frombuffer(b''.join(raws[i] for i in idx), np.uint8).reshape(len(idx), -1)
        if np.any(block[:, 1] != block[0, 1]) or block[0, 1] != raws[0][1]:
            raise BagError(f'{source}: {topic}: mixed CDR byte orders')
        stamps[idx] = _stamps(block, e)
    return stamps


def _decode_joint_states(raws, source, topic):
    """Stamps, names, value arrays and frame_ids of a list of JointState CDR payloads."""
    count = len(raws)
    stamps = np.empty(count, dtype=np.int64)
    if count == 0:
        return stamps, (), {f: np.zeros((0, 0)) for f in _FIELDS}, ()
    e = _endian(raws[0], source, topic)

    def layout_of(k):
        raw = raws[k]
        if _endian(raw, source, topic) != e:
            raise BagError(f'{source}: {topic}: mixed CDR byte orders (message {k})')
        try:
            return _joint_state_layout(memoryview(raw)[4:], e)
        except (ValueError, UnicodeDecodeError) as exc:
            raise BagError(f'{source}: {topic}: message {k} is not a valid JointState '
                           f'({exc})') from None

    first = layout_of(0)
    names = first.names
    widths = {f: (first.fields[f][1] if first.fields[f][1] == len(names) else 0)
              for f in _FIELDS}
    for f in _FIELDS:
        if first.fields[f][1] not in (0, len(names)):
            raise BagError(f'{source}: {topic}: {f} has {first.fields[f][1]} values for '
                           f'{len(names)} names')
    values = {f: np.empty((count, widths[f])) for f in _FIELDS}
    frame_ids = [first.frame_id]

    lengths = np.fromiter((len(r) for r in raws), dtype=np.int64, count=count)
    same = np.flatnonzero(lengths == lengths[0])
    fast = np.zeros(count, dtype=bool)
    if len(same):
        block = np.frombuffer(b''.join(raws[i] for i in same), np.uint8).reshape(len(same), -1)
        ok = np.ones(len(same), dtype=bool)
        for offset, expected in first.checks:
            ref = np.frombuffer(expected, np.uint8)
            ok &= np.all(block[:, 4 + offset:4 + offset + len(ref)] == ref, axis=1)
        ok &= block[:, 1] == block[0, 1]
        rows = same[ok]
        block = block[ok]
        stamps[rows] = _stamps(block, e)
        for f in _FIELDS:
            offset, n = first.fields[f]
            if widths[f]:
                start = 4 + offset
                values[f][rows] = block[:, start:start + 8 * n].copy().view(e + 'f8')
        fast[rows] = True
    f8 = np.dtype(e + 'f8')
    for k in np.flatnonzero(~fast):
        lay = layout_of(k)
        if lay.names != names:
            raise BagError(f'{source}: {topic}: the names change at message {k} '
                           f'({", ".join(names)} → {", ".join(lay.names)})')
        payload = memoryview(raws[k])[4:]
        sec, nsec = struct.unpack_from(e + 'iI', payload, 0)
        stamps[k] = sec * _NS + nsec
        for f in _FIELDS:
            offset, n = lay.fields[f]
            if n != widths[f]:
                raise BagError(f'{source}: {topic}: message {k} has {n} {f} values, '
                               f'message 0 has {widths[f]}')
            if n:
                values[f][k] = np.frombuffer(payload, f8, count=n, offset=offset)
        if lay.frame_id not in frame_ids:
            frame_ids.append(lay.frame_id)
    return stamps, names, values, tuple(frame_ids)


# --------------------------------------------------------------------------- reading


def open_bag_dir(path):
    """Resolve and check a bag directory; returns ``(bag_dir, mcap_file)``.

    ``path`` may be the rosbag2 directory itself or a run directory holding ``bag/``.

    Raises
    ------
    BagError
        Missing or empty directory, no ``metadata.yaml``, not exactly one ``.mcap``.
    """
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


def read_raw(path, topic_names=None):
    """The serialized messages of a bag, in bag-time order.

    Parameters
    ----------
    path : path-like
        Bag directory (or a run directory holding ``bag/``).
    topic_names : iterable of str, optional
        Only these topics (default: all).

    Returns
    -------
    bag_dir : pathlib.Path
    mcap : pathlib.Path
        The bag's ``.mcap`` file.
    types : dict
        Topic → ROS type name, for every topic in the bag.
    messages : dict
        Topic → ``(recv_ns list, payload list)`` for the selected topics (lists may be
        empty).

    Raises
    ------
    BagError
        On any unreadable, truncated or corrupt input.
    """
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag_dir, mcap = open_bag_dir(path)
    wanted = None if topic_names is None else set(topic_names)
    raw = {}
    try:
        with AnyReader([bag_dir], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            meta = {name: info.msgcount for name, info in reader.topics.items()}
            types = {c.topic: c.msgtype for c in reader.connections}
            conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
            for c in conns:
                raw.setdefault(c.topic, ([], []))
            if conns:
                for connection, timestamp, data in reader.messages(connections=conns):
                    entry = raw[connection.topic]
                    entry[0].append(timestamp)
                    entry[1].append(data)
    except BagError:
        raise
    except Exception as exc:  # rosbags raises several kinds; all mean "cannot read"
        text = str(exc) or type(exc).__name__
        raise BagError(f'{mcap}: cannot read the bag ({text})') from None
    for topic, (_recv, datas) in raw.items():
        if meta.get(topic, len(datas)) != len(datas):
            raise BagError(f'{mcap}: truncated: metadata.yaml lists {meta[topic]} messages on '
                           f'{topic}, the file holds {len(datas)}')
    return bag_dir, mcap, types, raw


def header_stamp_ns(data):
    """``header.stamp`` (or Clock's ``clock``) in ns of a CDR payload whose message starts
    with a builtin_interfaces/Time (JointState, Clock, anything with a Header)."""
    if len(data) < 12 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError('not an XCDR1 payload holding a stamp')
    sec, nsec = struct.unpack_from('<iI' if data[1] else '>iI', data, 4)
    return sec * _NS + nsec


def read_streams(path, topic_names=None):
    """Every JointState / Clock stream (or those in ``topic_names``) of a bag, decoded.

    Parameters
    ----------
    path : path-like
        Bag directory (or a run directory holding ``bag/``).
    topic_names : iterable of str, optional
        Only these topics (default: all topics whose type is JointState or Clock).

    Returns
    -------
    bag_dir : pathlib.Path
    streams : dict
        Topic → :class:`Stream`, for topics that have messages.
    types : dict
        Topic → ROS type name, for every topic in the bag.

    Raises
    ------
    BagError
        On any unreadable, truncated or corrupt input.
    """
    bag_dir, mcap = open_bag_dir(path)
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        with AnyReader([bag_dir], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
            types = {c.topic: c.msgtype for c in reader.connections}
    except Exception as exc:
        raise BagError(f'{mcap}: cannot read the bag ({str(exc) or type(exc).__name__})') \
            from None
    known = {topics.JOINT_STATE, topics.CLOCK.type}
    selected = [name for name, typ in types.items() if typ in known
                and (topic_names is None or name in set(topic_names))]
    bag_dir, mcap, types, raw = read_raw(bag_dir, selected)
    streams = {}
    for topic, (stamps_recv, datas) in raw.items():
        if not datas:
            continue
        recv = np.asarray(stamps_recv, dtype=np.int64)
        if types[topic] == topics.CLOCK.type:
            streams[topic] = Stream(topic, types[topic], _decode_clock(datas, mcap, topic), recv,
                                    source=str(mcap))
        else:
            stamps, names, values, frame_ids = _decode_joint_states(datas, mcap, topic)
            streams[topic] = Stream(topic, types[topic], stamps, recv, names, values['position'],
                                    values['velocity'], values['effort'], frame_ids, str(mcap))
    return bag_dir, streams, types


def read_run(bag_dir, required=REQUIRED_TOPICS):
    """Read a run's bag into a :class:`Run`.

    Parameters
    ----------
    bag_dir : path-like
        The rosbag2 directory (or a run directory holding ``bag/``).
    required : iterable of str
        Topics that must be present with the type of the topic table and at least one
        message (default: every recorded topic).

    Returns
    -------
    Run

    Raises
    ------
    BagError
        Missing/empty directory, no ``metadata.yaml``, truncated or corrupt ``.mcap``, a
        foreign bag, a required topic missing, empty or of the wrong type, a malformed
        message. The message names the file and what is wrong.
    """
    path, streams, types = read_streams(bag_dir)
    required = tuple(required)
    mcap = open_bag_dir(path)[1]
    wrong = [f'{name} is {types[name]}, expected {topics.topic_by_name(name).type}'
             for name in required if name in types and types[name] != topics.topic_by_name(
                 name).type]
    if wrong:
        raise BagError(f'{mcap}: wrong topic types: {"; ".join(wrong)}')
    missing = [name for name in required if name not in streams]
    if missing:
        if not any(name in types for name in REQUIRED_TOPICS):
            found = ', '.join(sorted(types)) or 'no topics'
            raise BagError(f'{mcap}: not a cndsc run bag (missing {", ".join(missing)}; '
                           f'it holds {found})')
        raise BagError(f'{mcap}: missing required topics: {", ".join(missing)}')
    return Run(path, streams)
