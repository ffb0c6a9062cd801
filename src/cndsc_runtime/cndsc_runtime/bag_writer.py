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
"""

import struct
from collections import defaultdict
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

__all__ = ['BatchWriter', 'BatchMcapWriter']

#: A Message record up to its data (MCAP): opcode 0x05, record length, channel id, sequence
#: (0, as rosbags writes it), log time, publish time.
_MESSAGE_HEAD = struct.Struct('<BQHIQQ')
#: The record length counts the fields after it: channel id (2), sequence (4), two times (16).
_MESSAGE_FIELDS = 22
#: rosbags' MCAP writer closes a chunk once it holds more than this many bytes.
_CHUNK_LIMIT = 2 ** 20


class BatchMcapWriter(McapWriter):
    """rosbags' MCAP storage writer with a faster :meth:`close_chunk` (the same bytes)."""

    def close_chunk(self):
        """Close the pending chunk: rosbags 0.11's ``McapWriter.close_chunk`` with every
        channel's message index packed at once."""
        chunk = self.chunk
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
        self.chunks.append(rec)
        self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))


class BatchWriter(Writer):
    """rosbags' ``Writer`` (see its documentation) with :meth:`write_batch`, on
    :class:`BatchMcapWriter` for MCAP."""

    STORAGE_PLUGINS = {**Writer.STORAGE_PLUGINS, StoragePlugin.MCAP: BatchMcapWriter}

    def write_batch(self, messages):
        """Write ``(connection, timestamp [ns], data)`` of every message in ``messages``, in
        order: the bag is the same as with one ``write`` call per message.

        Raises
        ------
        WriterError
            Bag not open, or a connection not added to it (nothing of the batch from that
            message on is written).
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
