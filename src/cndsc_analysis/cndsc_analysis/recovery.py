"""Recover the bag of a recorder that died (kill -9, crash, power loss): keep every complete
message and make the directory a valid rosbag2 bag again.

A recorder that never closed its writer leaves a ``.mcap`` without summary and footer (and
without the chunk it was still filling in memory) and no ``metadata.yaml``. Such a file
cannot be opened by seeking readers (rosbags' ``AnyReader``, ``mcap``'s seeking reader),
but its records up to the cut are intact: :func:`recover_bag` reads them with ``mcap``'s
non-seeking ``StreamReader`` until the first incomplete record, then writes every complete
message again, with its original bag time and CDR bytes, through ``rosbags.rosbag2.Writer``
(version 9, one MCAP file, ros2 profile, ``ros2msg`` schemas from the file, ``cdr``) — the
same writer the recorder uses — which also writes ``metadata.yaml``.

The damaged file is kept next to the bag directory (``<bag>.damaged.mcap``) unless asked
otherwise, so nothing is thrown away. No rclpy import here.

Example
-------
>>> report = recover_bag('runs/x/bag')     # doctest: +SKIP
>>> report['topics']['/plant/state']       # doctest: +SKIP
2711
"""

import os
import shutil
from pathlib import Path
from typing import IO, Any, BinaryIO, cast

from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader

__all__ = ['RecoveryError', 'recover_bag', 'scan_mcap']


class RecoveryError(RuntimeError):
    """The directory is not a bag that can (or needs to) be recovered."""


class _Forward:
    """A file seen as a pure stream (read only, no seek), so the reader cannot rely on the
    summary at the end that a killed writer never wrote."""

    def __init__(self, handle: BinaryIO) -> None:
        self._handle = handle

    def read(self, size: int = -1) -> bytes:
        return self._handle.read(size)


def scan_mcap(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read an MCAP file front to back and keep what is complete.

    Parameters
    ----------
    path : path-like
        The ``.mcap`` file (complete or truncated).

    Returns
    -------
    dict
        ``schemas`` (id → Schema), ``channels`` (id → Channel), ``messages`` (list of
        ``(channel_id, log_time, data)`` in file order), ``complete`` (the footer was
        reached), ``stopped`` (why reading stopped: '' if complete) and ``size`` (bytes).
    """
    path = Path(path)
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[tuple[int, int, bytes]] = []
    complete, stopped = False, ''
    with open(path, 'rb') as handle:
        # The reader reads any object with read(); a _Forward is one, and not a RawIOBase,
        # which the reader would wrap in a BufferedReader.
        reader = StreamReader(cast(IO[bytes], _Forward(handle)), validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Message):
                    if record.channel_id in channels:
                        messages.append((record.channel_id, record.log_time, record.data))
                elif isinstance(record, Channel):
                    channels.setdefault(record.id, record)
                elif isinstance(record, Schema):
                    schemas.setdefault(record.id, record)
                elif isinstance(record, Footer):
                    complete = True
        except (McapError, EOFError, ValueError, OSError) as error:  # the cut, wherever
            stopped = f'{type(error).__name__}: {error}' if str(error) else type(error).__name__
        except Exception as error:  # a half chunk may fail in the decoder
            stopped = f'{type(error).__name__}: {error}'
    if not complete and not stopped:
        stopped = 'end of file before the footer'
    return {'schemas': schemas, 'channels': channels, 'messages': messages,
            'complete': complete, 'stopped': stopped, 'size': path.stat().st_size}


def _qos(channel: Channel) -> Any:
    text = channel.metadata.get('offered_qos_profiles', '')
    if not text.strip() or text.strip() == '[]':
        return ()
    try:
        from rosbags.rosbag2.storage_mcap import get_qos
        return get_qos(text.encode())
    except Exception:  # QoS is informative; never lose messages for it
        return ()


def recover_bag(bag_dir: str | os.PathLike[str], keep_damaged: bool = True) -> dict[str, Any]:
    """Make ``bag_dir`` (left by a recorder that died) a complete rosbag2 bag again.

    Parameters
    ----------
    bag_dir : path-like
        The rosbag2 directory: exactly one ``.mcap``, no ``metadata.yaml``.
    keep_damaged : bool
        Move the original file to ``<bag_dir>.damaged.mcap`` next to the directory
        (default) instead of deleting it.

    Returns
    -------
    dict
        ``topics``: topic → messages kept; ``messages``: their total; ``complete``: the
        file had its footer (nothing was cut); ``stopped``: why reading stopped;
        ``damaged``: where the original file is now (None if deleted); ``mcap``: the new
        file.

    Raises
    ------
    RecoveryError
        No such directory, not exactly one ``.mcap``, a ``metadata.yaml`` already there
        (the bag was closed: nothing to recover), or a message type the Jazzy typestore
        does not know.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise RecoveryError(f'{bag_dir}: no such bag directory')
    if (bag_dir / 'metadata.yaml').exists():
        raise RecoveryError(f'{bag_dir}: has metadata.yaml, the bag was closed; nothing to '
                            'recover')
    mcaps = sorted(bag_dir.glob('*.mcap'))
    if len(mcaps) != 1:
        raise RecoveryError(f'{bag_dir}: holds {len(mcaps)} .mcap files, expected one')
    original = mcaps[0]
    scan = scan_mcap(original)

    typestore = get_typestore(Stores.ROS2_JAZZY)
    work = bag_dir.parent / f'.{bag_dir.name}.recovering'
    if work.exists():
        shutil.rmtree(work)
    work.mkdir()
    target = work / bag_dir.name
    counts: dict[str, int] = {}
    try:
        writer = Writer(target, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        connections: dict[int, Any] = {}
        for channel_id, channel in sorted(scan['channels'].items()):
            schema = scan['schemas'].get(channel.schema_id)
            if schema is None:
                continue  # a channel without its schema cannot be described; skip it
            msgtype = schema.name
            if msgtype not in typestore.fielddefs:
                raise RecoveryError(f'{original}: topic {channel.topic} has type {msgtype}, '
                                    'unknown to the ROS 2 Jazzy typestore')
            msgdef = schema.data.decode() if schema.encoding == 'ros2msg' else None
            rihs01 = typestore.hash_rihs01(msgtype)
            connections[channel_id] = writer.add_connection(
                channel.topic, msgtype, typestore=typestore, msgdef=msgdef, rihs01=rihs01,
                serialization_format=channel.message_encoding or 'cdr',
                offered_qos_profiles=_qos(channel))
            counts[channel.topic] = 0
        for channel_id, log_time, data in scan['messages']:
            connection = connections.get(channel_id)
            if connection is None:
                continue
            writer.write(connection, log_time, data)
            counts[connection.topic] += 1
        writer.close()
        new_files = sorted(target.iterdir())
        damaged: Path | None = bag_dir.parent / f'{bag_dir.name}.damaged.mcap'
        if keep_damaged:
            shutil.move(str(original), str(damaged))
        else:
            original.unlink()
            damaged = None
        for path in new_files:
            shutil.move(str(path), str(bag_dir / path.name))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {'topics': counts, 'messages': sum(counts.values()), 'complete': scan['complete'],
            'stopped': scan['stopped'], 'damaged': None if damaged is None else str(damaged),
            'mcap': str(bag_dir / f'{bag_dir.name}.mcap')}
