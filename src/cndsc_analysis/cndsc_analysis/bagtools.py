"""Bag tools: ``info`` (``ros2 bag info``'s output), ``merge`` (several runs in one bag, each
under a prefix) and ``cut`` (the messages between two sim times), without ROS.

Every bag is read through :class:`cndsc_analysis.bag.RunReader`, and written the way the
recorder writes one: rosbags' rosbag2 ``Writer``, version 9, one MCAP file, each topic with the
type, message definition, type hash, serialization format and offered QoS profiles of its
source, and the ``metadata.yaml`` rosbags writes (message counts, start, duration, topics).
Messages are copied as stored, CDR bytes and bag time unchanged: nothing is decoded and
encoded again, so a copied payload is bit for bit its source.

A bag is written into a temporary directory beside ``out`` and renamed to ``out`` once it is
closed: on bad input, or when a source turns out unreadable, nothing is left at ``out``.

``cut`` works in sim time, as replay's ``--until`` and seek do: a message is kept when its
``header.stamp`` (a /clock message's ``clock``) lies in ``[start, end]``. A message whose type
has no header (no such topic is recorded by cndsc; a foreign bag may hold one) is kept when its
bag time lies between the bag times of the first and the last stamped message kept.

Example
-------
>>> print(info_text('runs/demo/ex1_dsc_pe'))                          # doctest: +SKIP
>>> merge(['runs/demo/ex1_dsc_pe', 'runs/demo/ex1_dsc_classic'], 'runs/ab_bag')  # doctest: +SKIP
>>> cut('runs/demo/ex1_dsc_pe', 1.0, 2.5, 'runs/cut_bag')            # doctest: +SKIP
"""

import heapq
import math
import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

from cndsc_analysis.bag import BagError, BagMetadata, RawMessage, RunReader, TopicMetadata
from cndsc_analysis.run_dir import load_summary
from cndsc_core import topics
from cndsc_core.timebase import NS_PER_S

__all__ = ['BagToolError', 'Written', 'info_text', 'provenance_line', 'merge', 'cut',
           'format_size', 'format_seconds']

#: A bag or run directory as the tools take it.
PathLike = str | os.PathLike[str]
#: One segment of a ROS name: a letter or '_' first, then letters, digits, '_'.
_SEGMENT = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')
#: ``ros2 bag info``'s indentation: its longest field name ('Topic information: ').
_INDENT = 19

_T = TypeVar('_T')


class BagToolError(ValueError):
    """Bad input to a bag tool; the message names the argument and what is wrong."""


@dataclass(frozen=True)
class Written:
    """A bag a tool wrote.

    Attributes
    ----------
    path : pathlib.Path
        The bag directory.
    counts : dict
        Topic → messages written (every topic of the bag, 0 included).
    """

    path: Path
    counts: dict[str, int]

    @property
    def messages(self) -> int:
        """Messages in the bag."""
        return sum(self.counts.values())


# --------------------------------------------------------------------------- formatting


def format_size(size: int) -> str:
    """A size [B] as ``ros2 bag info`` prints it: B, KiB, MiB, GiB, TiB (one decimal above B)."""
    units = ('B', 'KiB', 'MiB', 'GiB', 'TiB')
    value, index = float(size), 0
    while value >= 1024 and index < len(units) - 1:
        value /= 1024
        index += 1
    return f'{value:.0f} {units[0]}' if index == 0 else f'{value:.1f} {units[index]}'


def format_seconds(ns: int) -> str:
    """Integer ns as seconds with nine decimals ('2.000010000'), as ``ros2 bag info``."""
    sign = '-' if ns < 0 else ''
    whole, frac = divmod(abs(ns), NS_PER_S)
    return f'{sign}{whole}.{frac:09d}'


def _time_point(ns: int) -> str:
    """``Mon dd yyyy HH:MM:SS.fffffffff (s.fffffffff)`` in local time, as ``ros2 bag info``."""
    moment = time.localtime(ns // NS_PER_S)
    day = f'{moment.tm_mday:2d}'
    return (f'{time.strftime("%b", moment)} {day} {moment.tm_year} '
            f'{time.strftime("%H:%M:%S", moment)}.{ns % NS_PER_S:09d} ({format_seconds(ns)})')


def _rows(first: str, lines: Sequence[str]) -> list[str]:
    """``first`` followed by ``lines``, the first on its line, the rest indented under it."""
    if not lines:
        return [first]
    return [first + lines[0]] + [' ' * _INDENT + line for line in lines[1:]]


# --------------------------------------------------------------------------- info


def _summary(bag_dir: Path) -> dict[str, Any] | None:
    """The run's ``summary.json`` (beside its ``bag/``), None if there is none."""
    try:
        return load_summary(bag_dir.parent)
    except BagError as error:
        raise BagToolError(str(error)) from None


def provenance_line(summary: dict[str, Any] | None) -> str:
    """One line of what ran, from a run's ``summary.json`` ('' for None).

    Controller, plant, mode, rate [Hz], duration [s], status, then the provenance: git
    commit (dirty or clean), when it was created, and the command line.
    """
    if summary is None:
        return ''
    what = [f'{summary.get("controller", "?")} on {summary.get("plant", "?")}']
    if 'mode' in summary:
        what.append(str(summary['mode']))
    if summary.get('rate_hz') is not None:
        what.append(f'{summary["rate_hz"]:g} Hz')
    if summary.get('duration_s') is not None:
        what.append(f'{summary["duration_s"]:g} s')
    if 'status' in summary:
        what.append(str(summary['status']))
    parts = [', '.join(what)]
    provenance = summary.get('provenance') or {}
    project = provenance.get('project') or {}
    if project.get('git_commit'):
        state = 'dirty' if project.get('git_dirty') else 'clean'
        parts.append(f'git {str(project["git_commit"])[:12]} ({state})')
    if provenance.get('created'):
        parts.append(f'created {provenance["created"]}')
    if provenance.get('command'):
        parts.append(f'command: {provenance["command"]}')
    return '; '.join(parts)


def _bag_size(reader: RunReader) -> int:
    """Bytes [B] of the bag's files (its ``.mcap`` and ``metadata.yaml``)."""
    return sum(path.stat().st_size for path in reader.path.iterdir() if path.is_file())


def info_text(path: PathLike) -> str:
    """``ros2 bag info``'s text for a bag or a run directory, with two lines of its own.

    The fields of ``ros2 bag info --verbose`` (files, bag size, storage id, ROS distro,
    duration, start and end in bag time, messages; per topic its type, count, size
    contribution — the bytes of its payloads — and serialization format, topics sorted by
    name; services: none), then ``Sim time:`` (the first and last header stamp [s]) and
    ``Provenance:`` (:func:`provenance_line`, when the run directory has a ``summary.json``).

    Raises
    ------
    cndsc_analysis.bag.BagError
        Not a bag, or an unreadable or truncated one.
    BagToolError
        A ``summary.json`` that is not a JSON object.
    """
    with RunReader(path) as reader:
        meta = reader.metadata()
        sizes = dict.fromkeys((t.name for t in meta.topics), 0)
        first_stamp: int | None = None
        last_stamp: int | None = None
        for record in reader.raw():
            sizes[record.topic] += len(record.data)
            stamp = reader.header_stamp(record)
            if stamp is not None:
                first_stamp = stamp if first_stamp is None else min(first_stamp, stamp)
                last_stamp = stamp if last_stamp is None else max(last_stamp, stamp)
        size = _bag_size(reader)
        summary = _summary(reader.path)
    return _format_info(meta, size, sizes, first_stamp, last_stamp, summary)


def _format_info(meta: BagMetadata, size: int, sizes: dict[str, int], first_stamp: int | None,
                 last_stamp: int | None, summary: dict[str, Any] | None) -> str:
    topic_lines = [f'Topic: {t.name} | Type: {t.msgtype} | Count: {t.message_count} | '
                   f'Size Contribution: {format_size(sizes.get(t.name, 0))} | '
                   f'Serialization Format: {t.serialization_format}'
                   for t in sorted(meta.topics, key=lambda t: t.name)]
    lines = ['']
    lines += _rows('Files:             ', list(meta.files))
    lines += [f'Bag size:          {format_size(size)}',
              f'Storage id:        {meta.storage_identifier}',
              f'ROS Distro:        {meta.ros_distro or "unknown"}',
              f'Duration:          {format_seconds(meta.duration_ns)}s',
              f'Start:             {_time_point(meta.start_ns)}',
              f'End:               {_time_point(meta.start_ns + meta.duration_ns)}',
              f'Messages:          {meta.message_count}']
    lines += _rows('Topic information: ', topic_lines)
    lines += ['Service:           0', 'Service information: ']
    if first_stamp is not None and last_stamp is not None:
        lines.append(f'Sim time:          {format_seconds(first_stamp)}s to '
                     f'{format_seconds(last_stamp)}s (header stamps)')
    line = provenance_line(summary)
    lines.append(f'Provenance:        {line or "none (no summary.json beside the bag)"}')
    return '\n'.join(lines)


# --------------------------------------------------------------------------- writing


def _check_out(out: PathLike) -> Path:
    out = Path(out)
    if out.exists() or out.is_symlink():
        raise BagToolError(f'--out {out}: exists already; a bag is never overwritten')
    if not out.parent.is_dir():
        raise BagToolError(f'--out {out}: parent directory {out.parent} does not exist')
    return out


def _write_atomically(out: Path, fill: Callable[[Path], _T]) -> _T:
    """``fill(path)`` writes a bag at ``path`` in a temporary directory beside ``out``; the
    bag is then renamed to ``out``. Nothing is left behind when ``fill`` raises."""
    work = Path(tempfile.mkdtemp(prefix=f'.{out.name}.', suffix='.partial', dir=out.parent))
    try:
        result = fill(work / out.name)
        os.rename(work / out.name, out)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return result


def _add_connection(writer: Any, name: str, topic: TopicMetadata) -> Any:
    """A connection of ``writer`` for ``topic`` renamed ``name``, with its source's
    definition, hash, serialization format and QoS (the Jazzy typestore's where it has
    none)."""
    from rosbags.typesys import Stores, get_typestore

    known = bool(topic.msgdef and topic.rihs01)
    return writer.add_connection(
        name, topic.msgtype, typestore=None if known else get_typestore(Stores.ROS2_JAZZY),
        msgdef=topic.msgdef if known else None, rihs01=topic.rihs01 if known else None,
        serialization_format=topic.serialization_format,
        offered_qos_profiles=topic.offered_qos_profiles)


def _write_bag(path: Path, connections: Sequence[tuple[str, TopicMetadata]],
               messages: Iterator[tuple[int, RawMessage]]) -> dict[str, int]:
    """Write a bag at ``path``: the connections (new name, source topic), then each
    ``(connection index, message)`` with its bag time and bytes. Returns topic → count."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    counts = dict.fromkeys((name for name, _topic in connections), 0)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        opened = [_add_connection(writer, name, topic) for name, topic in connections]
        for index, record in messages:
            writer.write(opened[index], record.recv_ns, record.data)
            counts[connections[index][0]] += 1
    return counts


# --------------------------------------------------------------------------- merge


def _prefix(text: str, argument: str) -> str:
    """``text`` as a topic prefix '/a' or '/a/b' (every segment a ROS name segment)."""
    segments = text.strip('/').split('/')
    if not text.strip('/') or not all(_SEGMENT.fullmatch(s) for s in segments):
        raise BagToolError(f'{argument} {text!r}: not a topic prefix (segments of letters, '
                           "digits and '_', not starting with a digit)")
    return '/' + '/'.join(segments)


def _controller_name(reader: RunReader) -> str:
    """The run's controller: summary.json's ``controller``, else the diagnostics frame_id."""
    summary = _summary(reader.path)
    if summary and summary.get('controller'):
        return str(summary['controller'])
    for record in reader.raw([topics.DIAGNOSTICS.name]):
        frame_id = reader.deserialize(record.data, record.msgtype).header.frame_id
        if frame_id:
            return str(frame_id)
        break
    raise BagToolError(f'RUN {reader.path}: no controller name (no summary.json with one, '
                       'no diagnostics frame_id); give --prefix for each run')


def merge(runs: Sequence[PathLike], out: PathLike,
          prefixes: Sequence[str] | None = None) -> Written:
    """One bag holding every topic of each run under a prefix, for overlaying runs.

    A topic ``/plant/state`` of a run with prefix ``/dsc_pe`` becomes ``/dsc_pe/plant/state``.
    Messages keep their bag time and bytes, and go in bag-time order across the runs (a tie
    in the order of ``runs``). To overlay runs recorded at different wall times, plot them
    against ``header.stamp`` (sim time), which every run starts at 0.

    Parameters
    ----------
    runs : sequence of path-like
        Run directories (holding ``bag/``) or bag directories; at least one, each once.
    out : path-like
        The bag directory to write; must not exist, its parent must.
    prefixes : sequence of str, optional
        One prefix per run (default: each run's controller name, from its ``summary.json``
        or its diagnostics' frame_id). They must differ.

    Returns
    -------
    Written

    Raises
    ------
    BagToolError
        No run, a run given twice, prefixes that are not one per run, not valid or not
        distinct, a run without a controller name and no prefix, or a bad ``out``.
    cndsc_analysis.bag.BagError
        A run that is not a bag, or unreadable (nothing is written).
    """
    out = _check_out(out)
    if not runs:
        raise BagToolError('RUN: give at least one run to merge')
    if prefixes and len(prefixes) != len(runs):
        raise BagToolError(f'--prefix: give one per run ({len(prefixes)} for {len(runs)} '
                           'runs), or none')
    readers = [RunReader(run) for run in runs]
    seen: dict[Path, PathLike] = {}
    for run, reader in zip(runs, readers):
        where = reader.path.resolve()
        if where in seen:
            raise BagToolError(f'RUN {run}: the same bag as {seen[where]}; a run is merged '
                               'once')
        seen[where] = run
    opened: list[RunReader] = []
    try:
        for reader in readers:
            opened.append(reader.open())
        names = ([_prefix(p, '--prefix') for p in prefixes] if prefixes else
                 [_prefix(_controller_name(reader), f'RUN {run}: controller name')
                  for run, reader in zip(runs, readers)])
        for k, name in enumerate(names):
            if name in names[:k]:
                other = names.index(name)
                hint = '' if prefixes else '; give --prefix for each run'
                raise BagToolError(f'--prefix: {runs[other]} and {runs[k]} both get prefix '
                                   f'{name}{hint}')
        connections: list[tuple[str, TopicMetadata]] = []
        index: dict[tuple[int, str], int] = {}
        for k, (reader, name) in enumerate(zip(readers, names)):
            for topic in reader.metadata().topics:
                index[k, topic.name] = len(connections)
                connections.append((name + topic.name, topic))

        def tagged(k: int, reader: RunReader) -> Iterator[tuple[int, int, int, RawMessage]]:
            for record in reader.raw():
                yield record.recv_ns, k, index[k, record.topic], record

        streams = [tagged(k, reader) for k, reader in enumerate(readers)]
        ordered = ((conn, record) for _t, _k, conn, record
                   in heapq.merge(*streams, key=lambda item: (item[0], item[1])))
        counts = _write_atomically(out, lambda path: _write_bag(path, connections, ordered))
    finally:
        for reader in opened:
            reader.close()
    return Written(out, counts)


# --------------------------------------------------------------------------- cut


def _seconds_ns(value: float, argument: str) -> int:
    if not math.isfinite(value):
        raise BagToolError(f'{argument} {value}: not a finite time [s]')
    return round(value * NS_PER_S)


def cut(bag: PathLike, start: float, end: float, out: PathLike) -> Written:
    """The messages of ``bag`` whose sim time lies in ``[start, end]``, as a new bag.

    Sim time is a message's ``header.stamp`` (a /clock message's ``clock``). A message
    without a header is kept when its bag time lies between the bag times of the first and
    the last stamped message kept. Every topic of the source is in the new bag (with 0
    messages if none is kept); messages keep their bag time and bytes.

    Parameters
    ----------
    bag : path-like
        A run directory (holding ``bag/``) or a bag directory.
    start, end : float
        Sim times [s], ``start < end``; both ends are included.
    out : path-like
        The bag directory to write; must not exist, its parent must.

    Returns
    -------
    Written

    Raises
    ------
    BagToolError
        ``start >= end`` or not finite, a bad ``out``, a bag with no stamped message, or no
        stamped message in ``[start, end]``.
    cndsc_analysis.bag.BagError
        Not a bag, or an unreadable one (nothing is written).
    """
    start_ns, end_ns = _seconds_ns(start, '--from'), _seconds_ns(end, '--to')
    if start_ns >= end_ns:
        raise BagToolError(f'--from {start:g} s: must be before --to {end:g} s')
    out = _check_out(out)
    with RunReader(bag) as reader:
        meta = reader.metadata()
        stamped = [t.name for t in meta.topics if reader.has_stamp(t.msgtype)]
        if not stamped:
            raise BagToolError(f'BAG {reader.path}: no topic with a header stamp; cut works '
                               'in sim time')
        # Messages without a header need the bag-time window of the stamped ones kept first.
        window = (_kept_window(reader, stamped, start_ns, end_ns)
                  if len(stamped) < len(meta.topics) else None)
        index = {t.name: k for k, t in enumerate(meta.topics)}
        span: list[int] = []  # the bag's first and last stamp [ns], for the error message

        def kept() -> Iterator[tuple[int, RawMessage]]:
            for record in reader.raw():
                stamp = reader.header_stamp(record)
                if stamp is None:
                    inside = window is not None and window[0] <= record.recv_ns <= window[1]
                else:
                    span[:] = [min(span[0], stamp), max(span[1], stamp)] if span else [stamp] * 2
                    inside = start_ns <= stamp <= end_ns
                if inside:
                    yield index[record.topic], record

        def fill(path: Path) -> dict[str, int]:
            counts = _write_bag(path, [(t.name, t) for t in meta.topics], kept())
            if not any(counts[name] for name in stamped):
                holds = (f'sim time {format_seconds(span[0])} s to {format_seconds(span[1])} s'
                         if span else 'no stamped message')
                raise BagToolError(f'--from {start:g} --to {end:g}: no message of '
                                   f'{reader.path} in that span (it holds {holds})')
            return counts

        counts = _write_atomically(out, fill)
    return Written(out, counts)


def _kept_window(reader: RunReader, stamped: Sequence[str], start_ns: int,
                 end_ns: int) -> tuple[int, int] | None:
    """Bag times [ns] of the first and the last message of ``stamped`` topics whose stamp
    lies in ``[start_ns, end_ns]`` (None if there is none)."""
    first = last = None
    for record in reader.raw(stamped):
        stamp = reader.header_stamp(record)
        if stamp is not None and start_ns <= stamp <= end_ns:
            first = record.recv_ns if first is None else first
            last = record.recv_ns
    return None if first is None or last is None else (first, last)
