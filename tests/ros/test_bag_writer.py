"""tankcar_sim.bags.writer without ROS: raw writing, flushing, crash recovery, errors."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from tankcar_sim.bags import writer as bagcore
from tankcar_sim.bags.recovery import recover_bag, scan_bag
from tankcar_sim.bags.writer import BagError, RawBagWriter

STATE = '/tankcar/state'
CLOCK = '/clock'


def _state_cdr(k: int) -> bytes:
    ts = bagcore.typestore()
    T = ts.types['builtin_interfaces/msg/Time']
    msg = ts.types['sensor_msgs/msg/JointState'](
        header=ts.types['std_msgs/msg/Header'](stamp=T(sec=k, nanosec=7), frame_id='f'),
        name=['a', 'b'], position=np.array([float(k), -1.5]), velocity=np.array([], float),
        effort=np.array([], float))
    return bytes(ts.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))


def _clock_cdr(k: int) -> bytes:
    ts = bagcore.typestore()
    msg = ts.types['rosgraph_msgs/msg/Clock'](clock=ts.types['builtin_interfaces/msg/Time'](sec=k, nanosec=0))
    return bytes(ts.serialize_cdr(msg, 'rosgraph_msgs/msg/Clock'))


class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _read_all(bag: Path) -> list[tuple[str, int, bytes]]:
    from rosbags.rosbag2 import Reader
    with Reader(bag) as reader:
        return [(c.topic, t, bytes(raw)) for c, t, raw in reader.messages()]


def _open_writer(path: Path, storage: str = 'mcap', **kw) -> RawBagWriter:
    writer = RawBagWriter(path, storage=storage, custom_data={'seed': '3'}, **kw).open()
    writer.add_topic(STATE, 'sensor_msgs/msg/JointState')
    writer.add_topic(CLOCK, 'rosgraph_msgs/msg/Clock')
    return writer


@pytest.mark.parametrize('storage', bagcore.STORAGES)
def test_bytes_round_trip_unchanged(tmp_path, storage):
    bag = tmp_path / 'bag'
    with _open_writer(bag, storage) as writer:
        for k in range(30):
            writer.write(STATE, 1_000 + k, _state_cdr(k))
            writer.write(CLOCK, 1_000 + k, _clock_cdr(k))
    expected = [(t, 1_000 + k, f(k)) for k in range(30) for t, f in ((STATE, _state_cdr), (CLOCK, _clock_cdr))]
    assert _read_all(bag) == expected
    meta = bagcore.read_metadata(bag)
    assert meta['custom_data']['seed'] == '3'
    assert json.loads(meta['custom_data']['message_counts']) == {STATE: 30, CLOCK: 30}
    hashes = {t['topic_metadata']['name']: t['topic_metadata']['type_description_hash']
              for t in meta['topics_with_message_count']}
    # The hash rmw_fastrtps reports for JointState in ROS 2 Kilted.
    assert hashes[STATE] == 'RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e'
    assert not (bag / bagcore.IN_PROGRESS_FILE).exists()
    assert recover_bag(bag).status == 'intact'


@pytest.mark.parametrize('storage', bagcore.STORAGES)
def test_flush_period_bounds_what_a_crash_loses(tmp_path, storage):
    """A kill loses at most what was handed over in the last flush_period + reorder_window."""
    clock = FakeClock()
    bag = tmp_path / 'bag'
    writer = _open_writer(bag, storage, flush_period=0.25, reorder_window=0.05, clock=clock)
    for k in range(10):
        writer.write(STATE, k, _state_cdr(k))
    assert scan_bag(bag)[STATE] == 0  # within the period: still buffered
    assert not writer.flush_if_due()
    clock.t = 0.3
    assert writer.flush_if_due()
    assert scan_bag(bag) == {STATE: 10, CLOCK: 0}
    clock.t = 0.4
    writer.write(STATE, 10, _state_cdr(10))  # 0.1 s after the flush: buffered
    assert scan_bag(bag)[STATE] == 10
    clock.t = 0.6
    writer.write(STATE, 11, _state_cdr(11))  # period elapsed: write itself flushes ...
    assert scan_bag(bag)[STATE] == 11  # ... what is older than the reorder window
    writer.abort()  # what a SIGKILL leaves: the message of the last 0.05 s is lost
    summary = recover_bag(bag)
    assert summary.status == 'recovered' and summary.message_counts == {STATE: 11, CLOCK: 0}
    assert [raw for _, _, raw in _read_all(bag)] == [_state_cdr(k) for k in range(11)]
    custom = bagcore.read_metadata(bag)['custom_data']
    assert custom['seed'] == '3' and custom['recovered'] == 'true'
    assert 'metadata.yaml missing' in custom['recovery_notes']


def test_truncated_mcap_recovers_a_prefix(tmp_path):
    """Cut the MCAP file anywhere: recovery yields the first m messages, m growing with the cut."""
    bag = tmp_path / 'bag'
    writer = _open_writer(bag, 'mcap', flush_period=1e-9, reorder_window=0)  # a chunk per write
    sizes = []
    file = bag / 'bag.mcap'
    for k in range(12):
        writer.write(STATE, k, _state_cdr(k))
        sizes.append(file.stat().st_size)
    writer.close()
    full = file.read_bytes()
    expected = [_state_cdr(k) for k in range(12)]
    previous = 0
    cuts = sorted(set(range(8, len(full), 97)) | set(sizes) | {s - 1 for s in sizes})
    for cut in cuts:
        damaged = tmp_path / f'cut{cut}'
        damaged.mkdir()
        (damaged / f'cut{cut}.mcap').write_bytes(full[:cut])
        summary = recover_bag(damaged, keep_original=False)
        got = [raw for topic, _, raw in _read_all(damaged) if topic == STATE]
        assert got == expected[:len(got)], cut
        assert len(got) >= previous, cut
        if cut in sizes:  # exactly the file after k+1 flushed writes
            assert len(got) == sizes.index(cut) + 1
        previous = len(got)
        assert summary.original is None and not damaged.with_name(damaged.name + '.orig').exists()
        shutil.rmtree(damaged)
    assert previous == 12


def test_zstd_chunks_are_recovered(tmp_path):
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    bag = tmp_path / 'bag'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        pass
    shutil.rmtree(bag)
    writer = Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    writer.open()
    conn = writer.add_connection(STATE, 'sensor_msgs/msg/JointState', typestore=bagcore.typestore())
    for k in range(5):
        writer.write(conn, k, _state_cdr(k))
    writer.close()
    (bag / 'metadata.yaml').unlink()
    data = (bag / 'bag.mcap').read_bytes()
    (bag / 'bag.mcap').write_bytes(data[:len(data) - 40])  # footer and part of the summary gone
    summary = recover_bag(bag)
    assert summary.message_counts == {STATE: 5}
    assert [raw for _, _, raw in _read_all(bag)] == [_state_cdr(k) for k in range(5)]


def test_killed_before_first_flush_keeps_topics(tmp_path):
    bag = tmp_path / 'bag'
    writer = _open_writer(bag, 'mcap', flush_period=100.0)
    writer.write(STATE, 1, _state_cdr(1))
    writer._store.file.file.close()  # die without flushing the first chunk
    summary = recover_bag(bag)
    assert summary.message_counts == {STATE: 0, CLOCK: 0}
    assert bagcore.read_metadata(bag)['custom_data']['seed'] == '3'


def test_sqlite_uncommitted_rows_are_rolled_back(tmp_path):
    clock = FakeClock()
    bag = tmp_path / 'bag'
    writer = _open_writer(bag, 'sqlite3', clock=clock, reorder_window=0)
    writer.write(CLOCK, 0, _clock_cdr(0))
    writer.flush()
    writer.write(CLOCK, 1, _clock_cdr(1))
    # A copy taken now is what a kill leaves: one committed row, one in the open transaction.
    crashed = tmp_path / 'crashed'
    shutil.copytree(bag, crashed)
    (crashed / 'bag.db3').rename(crashed / 'crashed.db3')
    if (crashed / 'bag.db3-journal').exists():
        (crashed / 'bag.db3-journal').rename(crashed / 'crashed.db3-journal')
    writer.close()
    summary = recover_bag(crashed)
    assert summary.message_counts == {STATE: 0, CLOCK: 1}
    assert [raw for _, _, raw in _read_all(crashed)] == [_clock_cdr(0)]


def test_recover_refuses_and_reports(tmp_path):
    with pytest.raises(BagError, match='is not a directory'):
        recover_bag(tmp_path / 'missing')
    empty = tmp_path / 'empty'
    empty.mkdir()
    with pytest.raises(BagError, match=r'exactly one \.mcap or \.db3 file, found \[\]'):
        recover_bag(empty)
    bag = tmp_path / 'bag'
    writer = _open_writer(bag, 'mcap')
    writer.abort()
    (tmp_path / 'bag.orig').mkdir()
    with pytest.raises(BagError, match='bag.orig.*exists'):
        recover_bag(bag)
    with pytest.raises(BagError, match='not start with the MCAP magic'):
        (empty / 'x.mcap').write_bytes(b'not an mcap file')
        recover_bag(empty)


def test_writer_rejects_bad_arguments(tmp_path):
    with pytest.raises(BagError, match="unknown storage 'rosbag1'"):
        RawBagWriter(tmp_path / 'a', storage='rosbag1')
    with pytest.raises(BagError, match='flush_period .* got 0'):
        RawBagWriter(tmp_path / 'a', flush_period=0)
    with pytest.raises(BagError, match="custom data 'seed' must be a string, got 3"):
        RawBagWriter(tmp_path / 'a', custom_data={'seed': 3})
    (tmp_path / 'exists').mkdir()
    with pytest.raises(BagError, match='exists already'):
        RawBagWriter(tmp_path / 'exists')
    writer = RawBagWriter(tmp_path / 'b')
    with pytest.raises(BagError, match='is not open'):
        writer.write(STATE, 0, b'')
    writer.open()
    with pytest.raises(BagError, match='already opened'):
        writer.open()
    with pytest.raises(BagError, match="'my_msgs/msg/Thing' of topic '/x' is not in the"):
        writer.add_topic('/x', 'my_msgs/msg/Thing')
    writer.add_topic(STATE, 'sensor_msgs/msg/JointState')
    with pytest.raises(BagError, match="topic '/tankcar/state' was already added"):
        writer.add_topic(STATE, 'sensor_msgs/msg/JointState')
    with pytest.raises(BagError, match="topic '/nope' was not added"):
        writer.write('/nope', 0, b'')
    assert writer.close() == {STATE: 0}
    assert writer.close() == {STATE: 0}  # idempotent
    with pytest.raises(BagError, match='does not exist; the bag is open or needs recover_bag'):
        bagcore.read_metadata(tmp_path / 'a')


@pytest.mark.parametrize('spec, expected', [
    ('/tankcar/state', ('/tankcar/state', 'sensor_msgs/msg/JointState')),
    ('/clock', ('/clock', 'rosgraph_msgs/msg/Clock')),
    ('/rosout', ('/rosout', 'rcl_interfaces/msg/Log')),
    (' /x:std_msgs/msg/Float64 ', ('/x', 'std_msgs/msg/Float64')),
])
def test_topic_specs(spec, expected):
    assert bagcore.parse_topic_spec(spec) == expected


@pytest.mark.parametrize('spec, message', [
    ('', 'empty topic entry'),
    ('tankcar/state', "topic 'tankcar/state' must be absolute"),
    ('/unknown', "no known type for topic '/unknown'"),
    ('/x:std_msgs/Float64', "'std_msgs/Float64' of topic '/x' is not pkg/msg/Name"),
])
def test_bad_topic_specs(spec, message):
    with pytest.raises(BagError, match=message):
        bagcore.parse_topic_spec(spec)


def test_git_revision(tmp_path):
    assert bagcore.git_revision(tmp_path) == ''  # not a repository
    rev = bagcore.git_revision()
    assert rev == '' or len(rev.removesuffix('-dirty')) == 40


def test_graph_topics_use_the_contract_types():
    # docs/interfaces contract: JointState on the tankcar topics (the sensors too), Clock,
    # DiagnosticArray, and the operator's Bool enable / Empty e-stop reset.
    assert bagcore.GRAPH_TOPICS == {
        '/tankcar/state': 'sensor_msgs/msg/JointState', '/tankcar/track': 'sensor_msgs/msg/JointState',
        '/tankcar/jack_command': 'sensor_msgs/msg/JointState',
        '/tankcar/jack_force': 'sensor_msgs/msg/JointState', '/tankcar/sensors': 'sensor_msgs/msg/JointState',
        '/clock': 'rosgraph_msgs/msg/Clock', '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
        '/tankcar/enable': 'std_msgs/msg/Bool', '/tankcar/estop_reset': 'std_msgs/msg/Empty'}
    store = bagcore.typestore()
    assert all(t in store.fielddefs for t in bagcore.GRAPH_TOPICS.values())


def test_log_times_strictly_increase_per_topic(tmp_path):
    bag = tmp_path / 'bag'
    with _open_writer(bag) as writer:
        # A repaired sample: delivered in order, but received after its successors.
        for topic, stamp in [(STATE, 100), (STATE, 250), (CLOCK, 90), (STATE, 200), (STATE, 200),
                             (CLOCK, 90), (STATE, 300)]:
            writer.write(topic, stamp, _state_cdr(stamp) if topic == STATE else _clock_cdr(stamp))
    got = [(t, s) for t, s, _ in _read_all(bag)]
    assert [s for t, s in got if t == STATE] == [100, 250, 251, 252, 300]
    assert [s for t, s in got if t == CLOCK] == [90, 91]
    # Delivery order is kept within each topic.
    assert [raw for t, _, raw in _read_all(bag) if t == STATE] == [
        _state_cdr(k) for k in (100, 250, 200, 200, 300)]


def _file_order(bag: Path) -> list[tuple[str, int, int]]:
    """(topic, log time, publish time) of every message in MCAP file order (mcap's own reader)."""
    from mcap.reader import make_reader
    with next(bag.glob('*.mcap')).open('rb') as f:
        return [(c.topic, m.log_time, m.publish_time)
                for _, c, m in make_reader(f).iter_messages(log_time_order=False)]


def test_messages_are_written_in_log_time_order_and_late_ones_keep_it(tmp_path):
    """Within the reorder window any arrival order is sorted; a later straggler is counted."""
    clock = FakeClock()
    bag = tmp_path / 'bag'
    writer = _open_writer(bag, flush_period=0.2, reorder_window=0.05, clock=clock, monotonic=False)
    # per-topic batches as the recorder takes them: the topics interleave in time
    writer.write_many(STATE, [(k, _state_cdr(k)) for k in range(0, 20, 2)])
    writer.write_many(CLOCK, [(k, _clock_cdr(k)) for k in range(1, 20, 2)])
    clock.t = 0.3
    assert writer.flush() == 20
    writer.write(STATE, 15, _state_cdr(15))  # arrives after 19 was written
    writer.write(CLOCK, 25, _clock_cdr(25), publish_time_ns=99)
    assert writer.close() == {STATE: 11, CLOCK: 11}
    order = _file_order(bag)
    assert [t for _, t, _ in order] == list(range(20)) + [19, 25]  # never backwards (mcap doctor)
    assert order[20][0] == STATE and order[-1] == (CLOCK, 25, 99)
    assert writer.late_messages == 1
    custom = bagcore.read_metadata(bag)['custom_data']
    assert custom['late_messages'] == '1'
    from mcap.reader import make_reader
    with (bag / 'bag.mcap').open('rb') as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert all(b.message_start_time >= a.message_end_time for a, b in zip(chunks, chunks[1:]))


@pytest.mark.parametrize('storage', bagcore.STORAGES)
def test_metadata_is_what_rosbag2_kilted_writes(tmp_path, storage):
    bag = tmp_path / 'bag'
    writer = RawBagWriter(bag, storage=storage).open()
    writer.add_topic(STATE, 'sensor_msgs/msg/JointState', offered_qos=[bagcore.recorder_qos(7)])
    writer.write(STATE, 5, _state_cdr(0))
    writer.close()
    meta = bagcore.read_metadata(bag)
    assert meta['version'] == 9 and meta['ros_distro'] == 'kilted'
    suffix = {'mcap': '.mcap', 'sqlite3': '.db3'}[storage]
    assert meta['storage_identifier'] == storage and meta['relative_file_paths'] == [f'bag{suffix}']
    topic = meta['topics_with_message_count'][0]['topic_metadata']
    rihs = 'RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e'
    assert topic['type_description_hash'] == rihs
    assert topic['offered_qos_profiles'][0]['depth'] == 7  # a list of mappings in version 9
    assert topic['offered_qos_profiles'][0]['reliability'] == 'reliable'
    from rosbags.rosbag2 import Reader
    with Reader(bag) as reader:  # rosbags parses the QoS and the hash
        (conn,) = reader.connections
        assert conn.digest == rihs and conn.ext.offered_qos_profiles[0].depth == 7
    if storage == 'mcap':
        from mcap.reader import make_reader
        with (bag / 'bag.mcap').open('rb') as f:
            reader = make_reader(f)
            assert reader.get_header().profile == 'ros2'
            (channel,) = reader.get_summary().channels.values()
            assert channel.metadata['topic_type_hash'] == rihs  # as rosbag2_storage_mcap
            assert 'depth: 7' in channel.metadata['offered_qos_profiles']
            assert [(m.name, m.metadata) for m in reader.iter_metadata()] == [
                ('rosbag2', {'ROS_DISTRO': 'kilted'})]
    else:
        import sqlite3
        conn = sqlite3.connect(bag / 'bag.db3')
        assert conn.execute('SELECT schema_version, ros_distro FROM schema').fetchall() == [(4, 'kilted')]
        assert conn.execute('SELECT type_description_hash FROM topics').fetchall() == [(rihs,)]
        conn.close()


@pytest.mark.parametrize('storage, compression', [('mcap', 'zstd'), ('mcap', 'lz4'), ('sqlite3', 'zstd')])
def test_compressed_bags_read_back_unchanged_with_rosbags_and_mcap(tmp_path, storage, compression):
    plain, packed = tmp_path / 'plain', tmp_path / 'packed'
    for bag, comp in ((plain, 'none'), (packed, compression)):
        with _open_writer(bag, storage, compression=comp) as writer:
            for k in range(400):
                writer.write(STATE, k, _state_cdr(k % 7))
                writer.write(CLOCK, k, _clock_cdr(k % 7))
    assert _read_all(packed) == _read_all(plain)  # rosbags
    size = {b: sum(f.stat().st_size for f in b.iterdir()) for b in (plain, packed)}
    assert size[packed] < size[plain] / 2
    meta = bagcore.read_metadata(packed)
    assert meta['custom_data']['compression'] == compression
    if storage == 'mcap':  # chunk compression: rosbag2's "storage" compression, not in these fields
        assert (meta['compression_mode'], meta['compression_format']) == ('', '')
        from mcap.reader import make_reader
        with (packed / 'packed.mcap').open('rb') as f:
            reader = make_reader(f)
            assert {c.compression for c in reader.get_summary().chunk_indexes} == {compression}
            assert [bytes(m.data) for _, _, m in reader.iter_messages()] == [
                raw for _, _, raw in _read_all(plain)]
    else:  # rosbag2 file compression
        assert (meta['compression_mode'], meta['compression_format']) == ('file', 'zstd')
        assert meta['relative_file_paths'] == ['packed.db3.zstd']


def test_sqlite3_refuses_lz4_and_unknown_compressions(tmp_path):
    with pytest.raises(BagError, match="compression 'lz4' is for MCAP chunks"):
        RawBagWriter(tmp_path / 'a', storage='sqlite3', compression='lz4')
    with pytest.raises(BagError, match="unknown compression 'bz2'"):
        RawBagWriter(tmp_path / 'a', compression='bz2')


@pytest.mark.parametrize('msgtype', ['sensor_msgs/msg/JointState', 'rosgraph_msgs/msg/Clock',
                                     'diagnostic_msgs/msg/DiagnosticArray', 'rcl_interfaces/msg/Log'])
def test_the_stamp_is_read_from_the_cdr_bytes_of_stamped_types(msgtype):
    store = bagcore.typestore()
    T = store.types['builtin_interfaces/msg/Time']
    stamp = T(sec=1234, nanosec=567_890_123)
    msg = {'sensor_msgs/msg/JointState': lambda: _state_msg(store, stamp),
           'rosgraph_msgs/msg/Clock': lambda: store.types[msgtype](clock=stamp),
           'diagnostic_msgs/msg/DiagnosticArray': lambda: store.types[msgtype](
               header=store.types['std_msgs/msg/Header'](stamp=stamp, frame_id='x'), status=[]),
           'rcl_interfaces/msg/Log': lambda: store.types[msgtype](
               stamp=stamp, level=20, name='n', msg='m', file='f', function='g', line=3)}[msgtype]()
    assert bagcore.stamped_type(msgtype)
    for serialize in (store.serialize_cdr, lambda m, t: store.serialize_cdr(m, t, little_endian=False)):
        assert bagcore.message_stamp_ns(bytes(serialize(msg, msgtype))) == 1234_567_890_123
    assert not bagcore.stamped_type('std_msgs/msg/Float64')
    with pytest.raises(BagError, match='too short'):
        bagcore.message_stamp_ns(b'\x00\x01\x00\x00')


def _state_msg(store, stamp):
    return store.types['sensor_msgs/msg/JointState'](
        header=store.types['std_msgs/msg/Header'](stamp=stamp, frame_id=''), name=[],
        position=np.array([], float), velocity=np.array([], float), effort=np.array([], float))


def test_per_topic_batches_split_by_the_window_still_land_in_order(tmp_path):
    """The recorder hands over topic after topic: a window edge between two batches must not reorder."""
    clock = FakeClock()
    bag = tmp_path / 'bag'
    writer = _open_writer(bag, flush_period=1.0, reorder_window=0.05, clock=clock, monotonic=False)
    writer.write_many(STATE, [(k, _state_cdr(k)) for k in range(10)])
    clock.t = 0.06  # the state batch is past the window, the clock batch of the same round is not
    writer.write_many(CLOCK, [(k, _clock_cdr(k)) for k in range(10)])
    writer.flush()
    assert scan_bag(bag) == {STATE: 1, CLOCK: 0}  # only state 0: the held clock batch starts at 0
    clock.t = 0.2
    writer.flush()
    assert scan_bag(bag) == {STATE: 10, CLOCK: 10}
    writer.close()
    assert [t for _, t, _ in _file_order(bag)] == sorted(k for k in range(10) for _ in range(2))
    assert writer.late_messages == 0


@pytest.mark.parametrize('watermark', [False, True])
def test_a_lagging_step_topic_holds_the_others_behind_the_watermark(tmp_path, watermark):
    """A repaired delivery later than the window is late without a watermark, in order with one."""
    clock = FakeClock()
    bag = tmp_path / 'bag'
    writer = _open_writer(bag, flush_period=0.2, reorder_window=0.05, clock=clock, monotonic=False,
                          watermark_topics=(STATE, CLOCK) if watermark else ())
    writer.write_many(STATE, [(k, _state_cdr(k)) for k in range(10)])
    writer.write_many(CLOCK, [(k, _clock_cdr(k)) for k in range(4)])   # clock 4.. delayed
    clock.t = 0.08   # past the window, within twice the window
    assert writer.flush() == (8 if watermark else 14)   # watermark min(9, 3) = 3: steps 0..3 of both
    writer.write_many(CLOCK, [(k, _clock_cdr(k)) for k in range(4, 10)])
    clock.t = 0.2
    writer.flush()
    writer.close()
    times = [t for _, t, _ in _file_order(bag)]
    assert times == sorted(times)
    if watermark:
        assert writer.late_messages == 0 and times == sorted(list(range(10)) * 2)
    else:
        assert writer.late_messages == 5       # clock 4..8 came after state 9 was written


def test_a_stopped_step_topic_holds_the_others_at_most_twice_the_window(tmp_path):
    clock = FakeClock()
    bag = tmp_path / 'bag'
    writer = _open_writer(bag, flush_period=0.2, reorder_window=0.05, clock=clock, monotonic=False,
                          watermark_topics=(STATE, CLOCK))
    writer.write_many(CLOCK, [(0, _clock_cdr(0))])
    writer.write_many(STATE, [(k, _state_cdr(k)) for k in range(5)])   # the clock stopped at 0
    clock.t = 0.09
    assert writer.flush() == 2         # state 0 and clock 0: the rest waits
    clock.t = 0.11
    assert writer.flush() == 4         # held twice the window: written anyway, in order
    writer.close()
    assert writer.late_messages == 0
