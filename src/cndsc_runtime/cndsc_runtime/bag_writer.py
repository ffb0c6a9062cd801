"""The recorder's bag writer: rosbags' rosbag2 ``Writer`` with a batch write for MCAP.

``Writer.write`` costs ~4.4 µs a message here: it looks the connection up in a list of
dataclasses, and rosbags' MCAP storage builds every record in a ``BytesIO`` of its own with one
``to_bytes`` call per field. :meth:`BatchWriter.write_batch` writes the same bytes — each
message record's header packed in one ``struct`` call, straight into the open chunk — and
keeps the same counts and times for metadata.yaml and the chunk index, in ~1 µs a message.
It knows rosbags 0.11's MCAP writer (``requirements.txt`` pins it): for another storage or
with compression it writes message by message through ``Writer.write``.
Closing a chunk (1 MiB, ~7 000 messages) took rosbags 3 ms, two ``to_bytes`` calls per message
for the chunk's message index: a 3 ms stall of a composed real-time graph every ~1.5 s.
:class:`BatchMcapWriter` packs each channel's index in one ``struct`` call (1.6 ms).
``tests/test_bag_writer.py`` checks that both give the same bag, byte for byte.

A write that fails (ENOSPC: a full disk) never leaves half a record: the file takes each
chunk, and the summary at the close, in full or not at all (:class:`WholeRecords`). A chunk
that does not fit is cut back: of its messages the first that fit, leaving
``SUMMARY_RESERVE`` bytes for the summary, are written as a smaller chunk; the rest are
counted lost (:attr:`BatchMcapWriter.lost`; :meth:`BatchWriter.kept` counts what the bag
holds), and from then on nothing more is written but the summary and metadata.yaml at
:meth:`BatchWriter.close`. The bag opens up to its last whole chunk.
"""

import os
import struct
from collections import Counter, defaultdict
from io import BytesIO
from itertools import chain

from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionMode
from rosbags.rosbag2.errors import WriterError
from rosbags.rosbag2.storage_mcap import (
    McapWriter,
    PendingChunk,
    write_record,
    write_string,
    write_uint16,
    write_uint32,
    write_uint64,
)

__all__ = ['BatchWriter', 'BatchMcapWriter', 'WholeRecords', 'SUMMARY_RESERVE']

#: A Message record up to its data (MCAP): opcode 0x05, record length, channel id, sequence
#: (0, as rosbags writes it), log time, publish time.
_MESSAGE_HEAD = struct.Struct('<BQHIQQ')
#: The record length counts the fields after it: channel id (2), sequence (4), two times (16).
_MESSAGE_FIELDS = 22
#: rosbags' MCAP writer closes a chunk once it holds more than this many bytes.
_CHUNK_LIMIT = 2 ** 20
#: Bytes [B] kept free on a full disk for the bag's summary (schemas, channels, the chunk
#: index: a few kB) and metadata.yaml, when what fits of a refused chunk is written.
SUMMARY_RESERVE = 64 * 1024
#: Bytes a chunk adds to its messages' records: its own record and each message's index
#: entry (16 B), a channel's index header (15 B) and the chunk index in the summary (~100 B).
_CHUNK_OVERHEAD, _INDEX_ENTRY = 1024, 16


class WholeRecords:
    """The bag file as the MCAP writer sees it: what it writes is held in memory until
    :meth:`commit`, then written in full or not at all; a write the OS refuses (ENOSPC, EIO)
    is cut back to the end of the last commit, so the file ends on a whole record.

    Parameters
    ----------
    handle : file
        The open bag file (binary, written so far); its buffer is flushed here and its
        descriptor written directly from then on.
    """

    def __init__(self, handle):
        handle.flush()
        self._handle = handle
        self._fd = handle.fileno()
        #: File size [B] of what was committed.
        self.committed = handle.tell()
        self._pending = BytesIO()

    def write(self, data):
        return self._pending.write(data)

    def tell(self):
        return self.committed + self._pending.tell()

    def commit(self):
        """Write what is pending; on OSError the file is cut back to :attr:`committed`, the
        pending bytes are dropped and the error raised."""
        data, self._pending = self._pending.getvalue(), BytesIO()
        view = memoryview(data)
        try:
            done = 0
            while done < len(view):
                done += os.write(self._fd, view[done:])
        except OSError:
            os.ftruncate(self._fd, self.committed)
            os.lseek(self._fd, self.committed, os.SEEK_SET)
            raise
        self.committed += len(data)

    def room(self):
        """Bytes [B] the file system still gives this file (unprivileged)."""
        stats = os.fstatvfs(self._fd)
        return stats.f_bavail * stats.f_frsize

    def close(self):
        """Commit, then close the file (closed also when the commit fails)."""
        try:
            self.commit()
        finally:
            self._handle.close()


class BatchMcapWriter(McapWriter):
    """rosbags' MCAP storage writer with a faster :meth:`close_chunk` (the same bytes),
    whose file takes whole chunks only (:class:`WholeRecords`)."""

    def __init__(self, path, compression):
        super().__init__(path, compression)
        self.bio = WholeRecords(self.bio)
        #: Channel id → messages written to no chunk (refused by the OS).
        self.lost = Counter()
        #: The first OSError of a chunk write; from then on chunks are dropped.
        self.failure = None

    def close_chunk(self):
        """Close the pending chunk. When the OS refuses it, what fits of it (leaving
        SUMMARY_RESERVE) is written as a smaller chunk, the rest counted in :attr:`lost`,
        and the error raised; after such a failure a chunk is dropped and counted."""
        chunk, self.chunk = self.chunk, PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))
        if self.failure is None:
            try:
                self._write_chunk(chunk)
                return
            except OSError as error:
                self.failure = error
            kept = self._keep_what_fits(chunk)
        else:
            kept = None
        for channel, messages in chunk.msgs.items():
            dropped = len(messages) - (len(kept.msgs.get(channel, ())) if kept else 0)
            self.lost[channel] += dropped
            self.channel_stats[channel] -= dropped
        raise self.failure

    def _keep_what_fits(self, chunk):
        """Write the longest first part of ``chunk`` that leaves SUMMARY_RESERVE bytes of
        the room left; returns that part (None if nothing fits)."""
        try:
            room = self.bio.room() - SUMMARY_RESERVE - _CHUNK_OVERHEAD
        except OSError:
            return None
        records = sorted((offset, time, channel) for channel, messages in chunk.msgs.items()
                         for time, offset in messages)
        ends = [offset for offset, _time, _channel in records[1:]] + [chunk.bio.tell()]
        count = 0
        while count < len(records) and ends[count] + _INDEX_ENTRY * (count + 1) <= room:
            count += 1
        if not count:
            return None
        part = PendingChunk(min(t for _o, t, _c in records[:count]),
                            max(t for _o, t, _c in records[:count]),
                            BytesIO(chunk.bio.getbuffer()[:ends[count - 1]]), defaultdict(list))
        part.bio.seek(0, 2)
        for offset, time, channel in records[:count]:
            part.msgs[channel].append((time, offset))
        try:
            self._write_chunk(part)
        except OSError:
            return None
        return part

    def _write_chunk(self, chunk):
        """Write ``chunk`` to the file and index it: rosbags 0.11's
        ``McapWriter.close_chunk`` with every channel's message index packed at once; on
        OSError nothing of it is in the file or the index."""
        rec = BytesIO()
        write_uint64(rec, chunk.message_start_time)
        write_uint64(rec, chunk.message_end_time)
        write_uint64(rec, chunk.bio.tell())
        write_uint32(rec, 0)
        compressed = self.compressor(chunk.bio.getvalue())
        write_string(rec, self.compression)
        write_uint64(rec, len(compressed))
        rec.write(compressed)
        chunk_start = self.bio.tell()
        write_record(self.bio, 0x06, rec)
        chunk_end = self.bio.tell()
        offsets = []
        for channel, messages in chunk.msgs.items():  # the message index of each channel
            offsets.append((channel, self.bio.tell()))
            entries = 2 * len(messages)
            rec = BytesIO(struct.pack(f'<HI{entries}Q', channel, 8 * entries,
                                      *chain.from_iterable(messages)))
            rec.seek(0, 2)
            write_record(self.bio, 0x07, rec)
        rec = BytesIO()
        write_uint64(rec, chunk.message_start_time)
        write_uint64(rec, chunk.message_end_time)
        write_uint64(rec, chunk_start)
        write_uint64(rec, chunk_end - chunk_start)
        write_uint32(rec, len(offsets) * 10)
        for channel, offset in offsets:
            write_uint16(rec, channel)
            write_uint64(rec, offset)
        write_uint64(rec, self.bio.tell() - chunk_end)
        write_string(rec, self.compression)
        write_uint64(rec, len(compressed))
        write_uint64(rec, chunk.bio.tell())
        self.bio.commit()
        self.chunks.append(rec)


class BatchWriter(Writer):
    """rosbags' ``Writer`` (see its documentation) with :meth:`write_batch`, on
    :class:`BatchMcapWriter` for MCAP."""

    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: BatchMcapWriter}
    #: The storage's :attr:`failure`, kept once it is closed.
    _failure = None

    def write_batch(self, messages):
        """Write ``(connection, timestamp [ns], data)`` of every message in ``messages``, in
        order: the bag is the same as with one ``write`` call per message.

        Raises
        ------
        WriterError
            Bag not open, or a connection not added to it (nothing of the batch from that
            message on is written).
        OSError
            The OS refused a chunk (see the module docstring): what fitted of it is in the
            bag, nothing of the batch from that message on, and ``counts`` says what is.
        """
        storage = self.storage
        if type(storage) is not BatchMcapWriter \
                or self.compression_mode != CompressionMode.NONE:
            for connection, timestamp, data in messages:
                self.write(connection, timestamp, data)
            return
        known = {id(connection) for connection in self.connections}
        counts, stats = self.counts, storage.channel_stats
        pack = _MESSAGE_HEAD.pack
        first, last = self.min_timestamp, self.max_timestamp
        chunk = storage.chunk
        try:
            for connection, timestamp, data in messages:
                if id(connection) not in known and connection not in self.connections:
                    raise WriterError(f'Tried to write to unknown connection {connection!r}.')
                channel = connection.id
                if timestamp < chunk.message_start_time:
                    chunk.message_start_time = timestamp
                if timestamp > chunk.message_end_time:
                    chunk.message_end_time = timestamp
                first, last = min(first, timestamp), max(last, timestamp)
                bio = chunk.bio
                chunk.msgs[channel].append((timestamp, bio.tell()))
                bio.write(pack(5, _MESSAGE_FIELDS + len(data), channel, 0, timestamp, timestamp))
                bio.write(data)
                counts[channel] += 1
                stats[channel] += 1
                if bio.tell() > _CHUNK_LIMIT:
                    storage.close_chunk()
                    chunk = storage.chunk
        finally:  # the times of what was written, also when a message was refused
            self.min_timestamp, self.max_timestamp = first, last
            storage.message_start_time = min(storage.message_start_time, first)
            storage.message_end_time = max(storage.message_end_time, last)
            self._uncount_lost()

    def _uncount_lost(self):
        """Messages of a chunk the OS refused are no longer counted as in the bag."""
        storage = self.storage
        for channel in getattr(storage, 'lost', ()):
            self.counts[channel] = storage.channel_stats[channel]

    @property
    def failure(self):
        """The OSError by which the OS first refused a chunk, None while all was written."""
        return getattr(self.storage, 'failure', None) or self._failure

    def kept(self):
        """Topic → messages in the bag's chunks (written, or to be written at the close)."""
        return {connection.topic: self.counts[connection.id] for connection in self.connections}

    def close(self):
        """Close the bag: its pending chunk, the summary and metadata.yaml (``Writer.close``).
        After the OS refused a chunk (:attr:`failure`) the pending one is dropped and counted,
        and the bag still closed with what it holds.

        Raises
        ------
        OSError
            The summary or metadata.yaml could not be written (the file then ends on its
            last whole chunk, without a footer, as a killed recorder's would).
        """
        storage = self.storage
        if isinstance(storage, BatchMcapWriter) and storage.chunk.bio.tell():
            try:
                storage.close_chunk()
            except OSError:
                pass  # dropped and counted; the summary still describes what is in the file
            self._uncount_lost()
        self._failure = self.failure
        super().close()
