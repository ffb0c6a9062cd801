"""The recorder's batch write (cndsc_runtime.bag_writer) gives the bag rosbags' own
``Writer.write`` gives, byte for byte: the .mcap file and metadata.yaml."""

import numpy as np
import pytest
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.rosbag2.errors import WriterError
from rosbags.typesys import Stores, get_typestore

from cndsc_runtime.bag_writer import BatchWriter

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
TOPICS = [('/clock', 'rosgraph_msgs/msg/Clock'), ('/plant/state', 'sensor_msgs/msg/JointState'),
          ('/control', 'sensor_msgs/msg/JointState')]


def messages(count, seed=3):
    """(topic index, timestamp, data): sizes 12-400 bytes, times not in order everywhere
    (a receive time may be earlier than the one before: bag times are wall-clock)."""
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.integers(-50, 1000, count)) + 10 ** 18
    return [(int(rng.integers(len(TOPICS))), int(t), rng.bytes(int(rng.integers(12, 400))))
            for t in times]


def write_bag(path, writer_class, batch, compression=None, as_memoryview=False):
    writer = writer_class(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if compression is not None:
        writer.set_compression(*compression)
    writer.open()
    connections = [writer.add_connection(topic, kind, typestore=TYPESTORE)
                   for topic, kind in TOPICS]
    noted = [(connections[i], t, memoryview(data) if as_memoryview else data)
             for i, t, data in batch]
    if writer_class is BatchWriter:
        for start in range(0, len(noted), 64):
            writer.write_batch(noted[start:start + 64])
    else:
        for connection, t, data in noted:
            writer.write(connection, t, data)
    writer.close()
    return (path / f'{path.name}.mcap').read_bytes(), (path / 'metadata.yaml').read_text()


@pytest.mark.parametrize('count, as_memoryview', [(1, False), (200, True), (12000, False)],
                         ids=['one', 'memoryview', 'three-chunks'])
def test_batch_write_gives_the_writers_bag_byte_for_byte(tmp_path, count, as_memoryview):
    batch = messages(count)
    (tmp_path / 'plain').mkdir()
    (tmp_path / 'batched').mkdir()
    plain = write_bag(tmp_path / 'plain' / 'bag', Writer, batch)
    batched = write_bag(tmp_path / 'batched' / 'bag', BatchWriter, batch,
                        as_memoryview=as_memoryview)
    assert batched == plain
    if count == 12000:  # > 2 MiB of messages: the chunk closed on the way (1 MiB each)
        assert len(plain[0]) > 2 ** 21
    with Reader(tmp_path / 'batched' / 'bag') as reader:
        read = [(c.topic, t, bytes(d)) for c, t, d in reader.messages()]
    assert sorted(read, key=lambda m: m[1]) == sorted(
        ((TOPICS[i][0], t, d) for i, t, d in batch), key=lambda m: m[1])


def test_with_compression_it_writes_through_write(tmp_path):
    batch = messages(300)
    (tmp_path / 'plain').mkdir()
    (tmp_path / 'batched').mkdir()
    mode = (CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    assert write_bag(tmp_path / 'batched' / 'bag', BatchWriter, batch, mode) == \
        write_bag(tmp_path / 'plain' / 'bag', Writer, batch, mode)


def test_an_unknown_connection_is_refused_and_what_came_before_is_kept(tmp_path):
    other = BatchWriter(tmp_path / 'other', version=9, storage_plugin=StoragePlugin.MCAP)
    other.open()
    stranger = other.add_connection('/stranger', 'sensor_msgs/msg/JointState',
                                    typestore=TYPESTORE)
    writer = BatchWriter(tmp_path / 'bag', version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    known = writer.add_connection('/known', 'sensor_msgs/msg/JointState', typestore=TYPESTORE)
    with pytest.raises(WriterError, match='unknown connection'):
        writer.write_batch([(known, 5, b'\x00\x01\x00\x00'), (stranger, 7, b'x')])
    writer.close()
    other.close()
    assert writer.counts[known.id] == 1
    assert (writer.min_timestamp, writer.max_timestamp) == (5, 5)
