"""Writing rosbag2 bags of raw (CDR) messages: in log-time order, crash-safe, compressed on request.

The core of the ``recorder`` node, with no rclpy import: the node hands over
serialized messages exactly as received and :class:`RawBagWriter` writes them
unchanged into a rosbag2 version 9 bag as ROS 2 Kilted's rosbag2 writes it,
with the storage libraries' public types:

* MCAP (default): :class:`tankcar_sim.bags.mcap_file.McapFile`, the mcap
  library's record types with the message records packed at once (3x cheaper
  than :class:`mcap.writer.Writer`, which made the recorder fall behind under
  load: that module's docstring), profile ``ros2``; per type a ``ros2msg`` schema (definition from the ``ROS2_KILTED``
  typestore), per topic a ``cdr`` channel whose metadata holds
  ``offered_qos_profiles`` (YAML) and ``topic_type_hash`` (RIHS01), as
  rosbag2_storage_mcap writes them; a ``rosbag2`` metadata record with
  ``ROS_DISTRO``. Chunk compression ``zstd`` or ``lz4`` on request
  (``compression``); rosbag2 calls that storage compression, so
  ``metadata.yaml`` says ``compression_mode: ''`` as for its ``zstd_fast``
  preset.
* SQLite 3: Python's :mod:`sqlite3` with rosbag2's schema (version 4:
  ``schema``, ``metadata``, ``topics`` with ``type_description_hash``,
  ``message_definitions``, ``messages``). ``compression='zstd'`` is rosbag2's
  file compression: at close the file becomes ``<name>.db3.zstd``
  (``compression_mode: file``); ``lz4`` is refused (rosbag2 has no such mode).

``metadata.yaml`` (version 9) holds ``ros_distro: kilted``, per topic the
offered QoS profiles and the type description hash, ``custom_data``, and
``files``. Both rosbags and the mcap library read the bags (tests).

Time order
----------
Messages are written in **log-time order**: MCAP readers that replay in file
order (and ``mcap doctor``) expect ``log_time`` never to decrease through the
file, and chunks whose time ranges overlap force indexed readers to merge.
A message is held for ``reorder_window`` seconds (default
:data:`DEFAULT_REORDER_WINDOW`, 150 ms, on the writer's clock: three
heartbeats of the graph's writers, the delay of a delivery DDS repairs) and then released
with everything else that old, sorted by (log time, arrival), except those
with a log time above the lowest one still held, which wait up to twice the
window (the recorder hands over topic after topic). Messages that
arrive later than the window behind a newer one already released ("late") get
the log time of the newest released message, so the order holds; they are
counted in ``custom_data['late_messages']``. With ``watermark_topics`` (the
recorder's lockstep bags: the per-step topics) a held message is written as
soon as every one of those topics has passed its log time, and waits for them
otherwise (at most twice the window): under a CPU hog a lockstep run wrote
74 of 5009 messages late with a 50 ms window and none with the watermark
(2026-12-17). Which clock the log times follow is
the caller's choice, stated in ``custom_data['log_time_clock']``
(:data:`LOG_TIME_CLOCK_KEY`): the recorder uses each message's header stamp
(``sim``) in lockstep runs and the receive time (``system``) otherwise.

Crash safety
------------
A SIGKILL loses what is in memory. :class:`RawBagWriter` therefore *flushes*
at least every ``flush_period`` seconds (default :data:`DEFAULT_FLUSH_PERIOD` =
0.15 s): the released messages are written, the MCAP chunk is closed and the
file flushed (``Writer.flush()``), or the SQLite transaction is committed.
Flushing is checked on every :meth:`RawBagWriter.write` and by the owner's timer
(:meth:`RawBagWriter.flush_if_due`). Hence a SIGKILL loses at most the messages
handed over during the last ``flush_period + 2 * reorder_window`` (0.45 s by
default; plus any still queued in DDS and not yet handed over); everything older
is in the file (in the OS page cache: it survives the process, not a power loss).

While a bag is open, a sidecar file :data:`IN_PROGRESS_FILE` in the bag
directory holds what ``metadata.yaml`` will hold (topics, types, hashes,
custom data); a clean :meth:`RawBagWriter.close` writes ``metadata.yaml`` and
removes it. :mod:`tankcar_sim.bags.recovery` turns a bag left by a killed
recorder into a valid bag of everything readable.
"""
from __future__ import annotations

import bisect
import json
import os
import sqlite3
import struct
import subprocess
import time
from collections.abc import Callable, Collection, Iterable, Mapping, Sequence
from functools import lru_cache
from pathlib import Path
from typing import Any

__all__ = ['GRAPH_TOPICS', 'ROSOUT_TOPIC', 'STORAGES', 'RUN_METADATA_KEYS', 'DEFAULT_FLUSH_PERIOD',
           'DEFAULT_REORDER_WINDOW', 'COMPRESSIONS', 'DEFAULT_COMPRESSION', 'LOG_TIME_CLOCKS',
           'LOG_TIME_CLOCK_KEY', 'ROS_DISTRO', 'IN_PROGRESS_FILE', 'BagError', 'typestore',
           'parse_topic_spec', 'git_revision', 'recorder_qos', 'stamped_type', 'message_stamp_ns',
           'RawBagWriter', 'read_metadata']

#: Topics of the tankcar graph and their message types (recorded by default).
GRAPH_TOPICS: dict[str, str] = {
    '/tankcar/state': 'sensor_msgs/msg/JointState',
    '/tankcar/track': 'sensor_msgs/msg/JointState',
    '/tankcar/jack_command': 'sensor_msgs/msg/JointState',
    '/tankcar/jack_force': 'sensor_msgs/msg/JointState',
    '/tankcar/sensors': 'sensor_msgs/msg/JointState',
    '/clock': 'rosgraph_msgs/msg/Clock',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    # the operator's e-stop, enable and reset (rare: the bag shows when the jacks were off)
    '/tankcar/enable': 'std_msgs/msg/Bool',
    '/tankcar/estop_reset': 'std_msgs/msg/Empty',
}

#: Optional extra topic (recorded on request): the ROS log.
ROSOUT_TOPIC: tuple[str, str] = ('/rosout', 'rcl_interfaces/msg/Log')

#: Storage plugins the writer supports.
STORAGES: tuple[str, ...] = ('mcap', 'sqlite3')

#: Custom metadata keys that describe the run (set by the recorder's parameters;
#: meanings in docs/analysis.md, read back by :mod:`tankcar_sim.bags.reader`).
RUN_METADATA_KEYS: tuple[str, ...] = (
    'scenario', 'seed', 'realization', 'controller', 'mode', 'params_hash', 'params', 'fill',
    'gains_hash', 'gains_path', 'jack', 'git_revision')

#: Longest time (s) released messages may stay unflushed; with the reorder window
#: it bounds the SIGKILL loss (module docstring).
DEFAULT_FLUSH_PERIOD = 0.15

#: Messages are held this long (s, writer's clock; at most twice as long) before
#: they are released in log-time order, so one that a busy machine delivered a
#: little late still lands in order (module docstring).
DEFAULT_REORDER_WINDOW = 0.15

#: Compression choices: MCAP chunk compression (``zstd``, ``lz4``); SQLite 3:
#: rosbag2's file compression (``zstd``: ``<name>.db3.zstd`` written at close).
COMPRESSIONS: tuple[str, ...] = ('none', 'zstd', 'lz4')

#: Default compression (none, as rosbag2: compressed bags are asked for).
DEFAULT_COMPRESSION = 'none'

#: Clocks a bag's log times can follow (``custom_data[LOG_TIME_CLOCK_KEY]``).
LOG_TIME_CLOCKS: tuple[str, ...] = ('sim', 'system')

#: ``custom_data`` key naming the clock of the log times: ``sim`` = each message's
#: header stamp (simulated time, lockstep), ``system`` = receive time (wall clock).
LOG_TIME_CLOCK_KEY = 'log_time_clock'

#: ``ros_distro`` written into the metadata, as rosbag2 of ROS 2 Kilted does
#: (the message definitions and hashes are those of the Kilted typestore).
ROS_DISTRO = 'kilted'

#: Sidecar present while a bag is being written; its presence means "not closed".
IN_PROGRESS_FILE = 'tankcar_recording.json'

_BAG_VERSION = 9
_FILE_SUFFIX = {'mcap': '.mcap', 'sqlite3': '.db3'}
#: rosbag2's SQLite schema version with message definitions (Iron and later).
_SQLITE_SCHEMA_VERSION = 4


class BagError(ValueError):
    """A bag cannot be written, read or recovered; the message names the value at fault."""


@lru_cache(maxsize=1)
def typestore() -> Any:
    """Return the rosbags typestore for ROS 2 Kilted (message definitions and hashes)."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_KILTED)


def parse_topic_spec(spec: str) -> tuple[str, str]:
    """Split a topic entry of the recorder's ``topics`` parameter.

    Args:
        spec: ``'/topic'`` (type from :data:`GRAPH_TOPICS` or :data:`ROSOUT_TOPIC`)
            or ``'/topic:pkg/msg/Type'``.

    Returns:
        ``(topic, msgtype)`` with ``msgtype`` like ``'sensor_msgs/msg/JointState'``.

    Raises:
        BagError: empty or relative topic, unknown type for a bare topic, or a
            type not of the form ``pkg/msg/Name``.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise BagError(f'empty topic entry {spec!r}')
    topic, _, msgtype = spec.strip().partition(':')
    if not topic.startswith('/'):
        raise BagError(f'topic {topic!r} must be absolute (start with "/")')
    if not msgtype:
        known = dict(GRAPH_TOPICS)
        known[ROSOUT_TOPIC[0]] = ROSOUT_TOPIC[1]
        try:
            msgtype = known[topic]
        except KeyError:
            raise BagError(
                f'no known type for topic {topic!r}; write it as {topic}:pkg/msg/Type') from None
    parts = msgtype.split('/')
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        raise BagError(f'message type {msgtype!r} of topic {topic!r} is not pkg/msg/Name')
    return topic, msgtype


def git_revision(start: str | os.PathLike[str] | None = None) -> str:
    """Best-effort git revision of the tankcar source tree (``''`` if unknown).

    Args:
        start: directory inside the repository; default: this file's directory.

    Returns:
        ``git rev-parse HEAD`` with a ``-dirty`` suffix when tracked files are
        modified, or ``''`` when git or the repository is unavailable (e.g. an
        installed wheel).
    """
    cwd = Path(start) if start is not None else Path(__file__).resolve().parent
    try:
        rev = subprocess.run(['git', 'rev-parse', 'HEAD'], cwd=cwd, capture_output=True,
                             text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '--untracked-files=no'],
                               cwd=cwd, capture_output=True, text=True, timeout=5,
                               check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ''
    return f'{rev}-dirty' if dirty else rev


def recorder_qos(depth: int) -> dict[str, Any]:
    """Return the QoS profile the recorder subscribes with, as rosbag2 v9 stores offered QoS.

    Args:
        depth: history depth (KEEP_LAST).

    Returns:
        The ``offered_qos_profiles`` entry (metadata version 9 form): reliable,
        volatile, keep-last ``depth``, infinite deadline/lifespan/lease (rmw's
        "infinite" = 2147483647 s 4294967295 ns), automatic liveliness.
    """
    infinite = {'sec': 0x7FFFFFFF, 'nsec': 0xFFFFFFFF}
    return {'history': 'keep_last', 'depth': int(depth), 'reliability': 'reliable',
            'durability': 'volatile', 'deadline': dict(infinite), 'lifespan': dict(infinite),
            'liveliness': 'automatic', 'liveliness_lease_duration': dict(infinite),
            'avoid_ros_namespace_conventions': False}


def _qos_yaml(profiles: Sequence[Mapping[str, Any]]) -> str:
    """YAML text of QoS profiles, as rosbag2 stores them in MCAP channels and SQLite topics."""
    import yaml
    return yaml.safe_dump([dict(p) for p in profiles], default_flow_style=False, sort_keys=False).strip() \
        if profiles else ''


@lru_cache(maxsize=None)
def stamped_type(msgtype: str) -> bool:
    """Return True if the first field of ``msgtype`` is a ``std_msgs/Header`` or a ``builtin_interfaces/Time``.

    Then the CDR bytes of such a message start (after the 4-byte encapsulation)
    with the stamp, and :func:`message_stamp_ns` reads it without decoding.
    True for every graph topic (JointState, DiagnosticArray: header; Clock,
    rcl_interfaces/Log: time).
    """
    store = typestore()
    fields = store.fielddefs.get(msgtype)
    if not fields or not fields[1]:
        return False
    _name, (kind, ref) = fields[1][0]
    return ref in ('std_msgs/msg/Header', 'builtin_interfaces/msg/Time')


def message_stamp_ns(data: bytes | memoryview) -> int:
    """Return the stamp (ns) at the start of a CDR message of a :func:`stamped_type`.

    Args:
        data: serialized message (CDR little or big endian encapsulation).

    Raises:
        BagError: shorter than encapsulation + stamp, or an unknown encapsulation.
    """
    if len(data) < 12:
        raise BagError(f'message of {len(data)} bytes is too short to hold a stamp')
    kind = data[1]
    if kind == 1:
        sec, nanosec = _STAMP_LE.unpack_from(data, 4)
    elif kind == 0:
        sec, nanosec = _STAMP_BE.unpack_from(data, 4)
    else:
        raise BagError(f'CDR encapsulation {bytes(data[:2])!r} is neither CDR_BE nor CDR_LE')
    return sec * 1_000_000_000 + nanosec


#: builtin_interfaces/Time (int32 sec, uint32 nanosec) after the 4-byte CDR encapsulation.
_STAMP_LE, _STAMP_BE = struct.Struct('<iI'), struct.Struct('>iI')


class _McapStorage:
    """MCAP storage: :class:`tankcar_sim.bags.mcap_file.McapFile` (mcap's record types; why: its docstring)."""

    def __init__(self, path: Path, compression: str) -> None:
        from tankcar_sim.bags.mcap_file import McapFile
        self.path = path / f'{path.name}.mcap'
        self.file = McapFile(self.path, compression, library=f'tankcar_sim recorder; {_mcap_version()}')
        self.schemas: dict[str, int] = {}
        self.write = self.file.write

    def add_topic(self, topic: str, msgtype: str, msgdef: str, type_hash: str, qos: str) -> int:
        if msgtype not in self.schemas:
            self.schemas[msgtype] = self.file.add_schema(msgtype, 'ros2msg', msgdef.encode('utf8'))
        return self.file.add_channel(topic, 'cdr', self.schemas[msgtype],
                                     {'offered_qos_profiles': qos, 'topic_type_hash': type_hash})

    def flush(self) -> None:
        self.file.flush()

    def close(self, metadata: Mapping[str, Any]) -> str:
        self.file.close({'rosbag2': {'ROS_DISTRO': ROS_DISTRO}})
        return self.path.name

    def abort(self) -> None:
        self.file.abort()  # no summary, no footer: exactly what a kill leaves


def _mcap_version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return f'mcap-python records {version("mcap")}'
    except PackageNotFoundError:
        return 'mcap-python records'


class _SqliteStorage:
    """SQLite 3 storage with rosbag2's schema, through Python's :mod:`sqlite3`."""

    SCHEMA = f"""
    CREATE TABLE schema(schema_version INTEGER PRIMARY KEY, ros_distro TEXT NOT NULL);
    CREATE TABLE metadata(id INTEGER PRIMARY KEY, metadata_version INTEGER NOT NULL,
                          metadata TEXT NOT NULL);
    CREATE TABLE topics(id INTEGER PRIMARY KEY, name TEXT NOT NULL, type TEXT NOT NULL,
                        serialization_format TEXT NOT NULL, offered_qos_profiles TEXT NOT NULL,
                        type_description_hash TEXT NOT NULL);
    CREATE TABLE message_definitions(id INTEGER PRIMARY KEY, topic_type TEXT NOT NULL,
                                     encoding TEXT NOT NULL, encoded_message_definition TEXT NOT NULL,
                                     type_description_hash TEXT NOT NULL);
    CREATE TABLE messages(id INTEGER PRIMARY KEY, topic_id INTEGER NOT NULL,
                          timestamp INTEGER NOT NULL, data BLOB NOT NULL);
    CREATE INDEX timestamp_idx ON messages (timestamp ASC);
    INSERT INTO schema(schema_version, ros_distro) VALUES ({_SQLITE_SCHEMA_VERSION}, '{ROS_DISTRO}');
    """

    def __init__(self, path: Path, compression: str) -> None:
        self.path = path / f'{path.name}.db3'
        self.compression = compression
        self.conn = sqlite3.connect(f'file:{self.path}?mode=rwc', uri=True)
        self.conn.executescript(self.SCHEMA)
        self.conn.commit()
        self.types: set[str] = set()

    def add_topic(self, topic: str, msgtype: str, msgdef: str, type_hash: str, qos: str) -> int:
        if msgtype not in self.types:
            self.conn.execute(
                'INSERT INTO message_definitions (topic_type, encoding, encoded_message_definition, '
                'type_description_hash) VALUES (?, ?, ?, ?)', (msgtype, 'ros2msg', msgdef, type_hash))
            self.types.add(msgtype)
        cur = self.conn.execute(
            'INSERT INTO topics (name, type, serialization_format, offered_qos_profiles, '
            'type_description_hash) VALUES (?, ?, ?, ?, ?)', (topic, msgtype, 'cdr', qos, type_hash))
        return int(cur.lastrowid)

    def write(self, entries: Sequence[tuple[int, int, int, bytes, int]]) -> None:
        self.conn.executemany('INSERT INTO messages (topic_id, timestamp, data) VALUES (?, ?, ?)',
                              [(cid, log, data) for log, _seq, cid, data, _pub in entries])

    def flush(self) -> None:
        self.conn.commit()

    def close(self, metadata: Mapping[str, Any]) -> str:
        import yaml
        self.conn.execute('INSERT INTO metadata (metadata_version, metadata) VALUES (?, ?)',
                          (_BAG_VERSION, yaml.safe_dump(dict(metadata), sort_keys=False)))
        self.conn.commit()
        self.conn.close()
        if self.compression == 'zstd':  # rosbag2 file compression: the whole file, at close
            import zstandard
            target = self.path.with_name(self.path.name + '.zstd')
            with self.path.open('rb') as src, target.open('xb') as dst:
                zstandard.ZstdCompressor().copy_stream(src, dst)
            self.path.unlink()
            return target.name
        return self.path.name

    def abort(self) -> None:
        self.conn.commit()
        self.conn.close()


class RawBagWriter:
    """Write serialized ROS 2 messages unchanged into a rosbag2 bag (time order, crash-safe flushing).

    Use as a context manager or call :meth:`open` / :meth:`close`::

        with RawBagWriter('run1/bag', storage='mcap', custom_data={'seed': '0'}) as bag:
            bag.add_topic('/tankcar/state', 'sensor_msgs/msg/JointState')
            bag.write('/tankcar/state', log_time_ns, cdr_bytes)

    Args:
        path: bag directory to create (must not exist).
        storage: ``'mcap'`` (default) or ``'sqlite3'``.
        compression: ``'none'`` (default), ``'zstd'`` or ``'lz4'`` (MCAP chunks;
            SQLite: ``'zstd'`` file compression only). See the module docstring.
        custom_data: string metadata written into the bag's ``custom_data``.
        flush_period: longest time (s) a released message stays unflushed
            (> 0); with ``reorder_window`` the SIGKILL loss bound.
        reorder_window: time (s, >= 0) a message is held before it is written
            in log-time order (module docstring); 0 writes at every flush.
        clock: monotonic time source in seconds (injectable for tests).
        monotonic: make log times strictly increasing per topic (default):
            a message written with a log time not after the previous one on
            its topic gets that time + 1 ns. For receive times: they are not
            monotonic in delivery order when a lost sample is repaired (the
            repair arrives later than its successors but is delivered first);
            this keeps replay order = delivery order = publication order.
            Off for header stamps, which are exact and may repeat across
            publishers of one topic.
        watermark_topics: topics that carry one message per step, stamped in
            step order (a lockstep graph's state, command, force, track,
            clock, sensors). Once any of them has been handed over, a held
            message whose log time is at most the *watermark* -- the lowest
            of these topics' newest log times -- is written at the next flush
            without waiting for the window: nothing older can still come on
            them. A message above it waits for the watermark or, at most, twice
            the window (a topic that stopped, e.g. a killed controller). So a
            delivery DDS repairs late is still written in order, however late,
            as long as the watermark waits for it. Log times must be the
            messages' stamps (``monotonic=False``) for this to mean anything.

    Raises:
        BagError: unknown storage or compression, non-positive flush period,
            negative reorder window, non-string custom data, or ``path``
            already exists.
    """

    def __init__(self, path: str | os.PathLike[str], *, storage: str = 'mcap',
                 compression: str = DEFAULT_COMPRESSION,
                 custom_data: Mapping[str, str] | None = None,
                 flush_period: float = DEFAULT_FLUSH_PERIOD,
                 reorder_window: float = DEFAULT_REORDER_WINDOW,
                 clock: Callable[[], float] = time.monotonic,
                 monotonic: bool = True, watermark_topics: Collection[str] = ()) -> None:
        if storage not in STORAGES:
            raise BagError(f'unknown storage {storage!r}; valid: {", ".join(STORAGES)}')
        if compression not in COMPRESSIONS:
            raise BagError(f'unknown compression {compression!r}; valid: {", ".join(COMPRESSIONS)}')
        if storage == 'sqlite3' and compression == 'lz4':
            raise BagError("compression 'lz4' is for MCAP chunks; sqlite3 bags take 'zstd' "
                           "(rosbag2 file compression) or 'none'")
        if not (isinstance(flush_period, (int, float)) and flush_period > 0):
            raise BagError(f'flush_period must be a positive number of seconds, got {flush_period!r}')
        if not (isinstance(reorder_window, (int, float)) and reorder_window >= 0):
            raise BagError(f'reorder_window must be >= 0 s, got {reorder_window!r}')
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'bag path {str(self.path)!r} exists already; choose a new one')
        self.storage = storage
        self.compression = compression
        self.flush_period = float(flush_period)
        self.reorder_window = float(reorder_window)
        self._clock = clock
        self._store: _McapStorage | _SqliteStorage | None = None
        self._custom: dict[str, str] = {}
        for key, value in (custom_data or {}).items():
            self.set_custom_data(key, value)
        self._ids: dict[str, int] = {}
        self._topics: dict[str, dict[str, Any]] = {}
        self.counts: dict[str, int] = {}
        self.monotonic = bool(monotonic)
        self._last_time: dict[str, int] = {}
        #: Held messages: (hand-over time, [(log, seq, channel id, data, publish), ...]) batches.
        self._held: list[tuple[float, list[tuple[int, int, int, bytes, int]]]] = []
        self._seq = 0
        self._unflushed = 0
        self._last_flush = clock()
        self._closed = False
        #: Log time of the newest message written (-1: none yet); first written log time.
        self._newest = -1
        self._first = -1
        #: Messages written with a raised log time to keep the order (module docstring).
        self.late_messages = 0
        self.watermark_topics = frozenset(watermark_topics)
        #: newest log time handed over per watermark topic (those seen so far)
        self._wm_newest: dict[str, int] = {}

    # -- lifecycle ---------------------------------------------------------
    def open(self) -> RawBagWriter:
        """Create the bag directory and storage file; return ``self``.

        Raises:
            BagError: the writer was already opened, or the directory cannot be created.
        """
        if self._store is not None or self._closed:
            raise BagError(f'bag {str(self.path)!r} was already opened')
        try:
            self.path.mkdir(mode=0o755, parents=True)
        except FileExistsError:
            raise BagError(f'bag path {str(self.path)!r} exists already; choose a new one') from None
        except OSError as exc:
            raise BagError(f'cannot create bag {str(self.path)!r}: {exc.strerror}') from None
        backend = _McapStorage if self.storage == 'mcap' else _SqliteStorage
        self._store = backend(self.path, self.compression)
        self._last_flush = self._clock()
        self._write_sidecar()
        self._store.flush()  # header and schema reach the file at once
        return self

    def __enter__(self) -> RawBagWriter:
        return self if self._store is not None else self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        """True between :meth:`open` and :meth:`close`."""
        return self._store is not None

    def add_topic(self, topic: str, msgtype: str, *, msgdef: str | None = None,
                  type_hash: str | None = None,
                  offered_qos: Iterable[Mapping[str, Any]] = ()) -> None:
        """Register ``topic`` with type ``msgtype``.

        Args:
            topic: absolute topic name.
            msgtype: ``pkg/msg/Name``.
            msgdef: the type's ``ros2msg`` definition (with its dependencies);
                default: generated from the ROS 2 Kilted typestore.
            type_hash: the RIHS01 type description hash; default: the typestore's.
            offered_qos: QoS profiles to store with the topic, in the form of
                :func:`recorder_qos`.

        Raises:
            BagError: bag not open, topic added twice, or no definition given and
                the type unknown to the ROS 2 Kilted typestore.
        """
        self._require_open()
        if topic in self._ids:
            raise BagError(f'topic {topic!r} was already added to bag {str(self.path)!r}')
        if msgdef is None or type_hash is None:
            store = typestore()
            if msgtype not in store.fielddefs:
                raise BagError(f'message type {msgtype!r} of topic {topic!r} is not in the '
                               f'ROS 2 Kilted typestore; its definition cannot be embedded')
            msgdef = msgdef if msgdef is not None else store.generate_msgdef(msgtype, ros_version=2)[0]
            type_hash = type_hash if type_hash is not None else store.hash_rihs01(msgtype)
        profiles = [dict(p) for p in offered_qos]
        assert self._store is not None
        self._ids[topic] = self._store.add_topic(topic, msgtype, msgdef, type_hash, _qos_yaml(profiles))
        self._topics[topic] = {'type': msgtype, 'type_description_hash': type_hash,
                               'offered_qos_profiles': profiles}
        self.counts[topic] = 0
        self._write_sidecar()
        self._store.flush()

    def set_custom_data(self, key: str, value: str) -> None:
        """Set one ``custom_data`` entry of the bag metadata.

        Raises:
            BagError: key or value is not a string, or the key is empty.
        """
        if not isinstance(key, str) or not key:
            raise BagError(f'custom data key must be a non-empty string, got {key!r}')
        if not isinstance(value, str):
            raise BagError(f'custom data {key!r} must be a string, got {value!r}')
        self._custom[key] = value
        if self._store is not None:
            self._write_sidecar()

    def write(self, topic: str, log_time_ns: int, data: bytes | memoryview,
              publish_time_ns: int | None = None) -> None:
        """Write one serialized message unchanged; flush if the flush period elapsed.

        Args:
            topic: a topic added with :meth:`add_topic`.
            log_time_ns: log time, ns (the header stamp or the receive time; made
                strictly increasing per topic when ``monotonic``).
            data: the CDR bytes as received.
            publish_time_ns: MCAP publish time (ns); default: the log time.

        Raises:
            BagError: bag not open or topic never added.
        """
        self.write_many(topic, [(log_time_ns, data) if publish_time_ns is None
                                else (log_time_ns, data, publish_time_ns)])

    def write_many(self, topic: str, messages: Sequence[tuple[Any, ...]]) -> None:
        """Write several messages of one topic, in delivery order: :meth:`write` for each, cheaper.

        Args:
            topic: a topic added with :meth:`add_topic`.
            messages: ``(log_time_ns, data)`` or ``(log_time_ns, data, publish_time_ns)``.

        Raises:
            BagError: bag not open or topic never added.
        """
        self._require_open()
        try:
            cid = self._ids[topic]
        except KeyError:
            raise BagError(f'topic {topic!r} was not added to bag {str(self.path)!r}') from None
        if not messages:
            return
        batch = []
        append = batch.append
        seq = self._seq
        last = self._last_time.get(topic)
        monotonic = self.monotonic
        for m in messages:
            stamp = int(m[0])
            if monotonic:
                if last is not None and stamp <= last:
                    stamp = last + 1
                last = stamp
            data = m[1]
            append((stamp, seq, cid, data if type(data) is bytes else bytes(data),
                    int(m[2]) if len(m) > 2 else stamp))
            seq += 1
        self._seq = seq
        if monotonic:
            self._last_time[topic] = last
        if topic in self.watermark_topics:
            newest = max(e[0] for e in batch)
            if newest > self._wm_newest.get(topic, -1):
                self._wm_newest[topic] = newest
        now = self._clock()
        self._held.append((now, batch))
        self.counts[topic] += len(batch)
        if now - self._last_flush >= self.flush_period:
            self.flush()

    def _release(self, everything: bool) -> int:
        """Write the held messages older than the reorder window (all: ``everything``), in log-time order.

        Of those, a message with a log time above the lowest one still held
        (handed over within the window) waits too, unless its batch is twice
        the window old: a caller that hands over per-topic batches (the
        recorder takes topic after topic) must not have one topic's newer
        messages written before the other topic's older ones.
        """
        held = self._held
        if not held:
            return 0
        now = self._clock()
        if self._wm_newest and not everything:
            return self._write_sorted(self._take_below_watermark(now))
        if everything or self.reorder_window <= 0:
            n = len(held)
        else:
            cutoff = now - self.reorder_window
            n = 0
            while n < len(held) and held[n][0] <= cutoff:
                n += 1
            if not n:
                return 0
        oldest = held[0][0]
        entries = [e for _, batch in held[:n] for e in batch]
        del held[:n]
        entries.sort()  # (log time, arrival sequence): unique keys, the data is never compared
        if held and not everything and oldest > now - 2 * self.reorder_window:
            young = min(e[0] for _, batch in held for e in batch)
            keep = bisect.bisect_right(entries, (young, float('inf')))
            if keep < len(entries):
                held.insert(0, (oldest, entries[keep:]))
                del entries[keep:]
            if not entries:
                return 0
        return self._write_sorted(entries)

    def _take_below_watermark(self, now: float) -> list[tuple[int, int, int, bytes, int]]:
        """Remove and return the held messages at or below the watermark, and those held too long."""
        watermark = min(self._wm_newest.values())
        forced = now - 2 * self.reorder_window
        out, keep = [], []
        for arrived, batch in self._held:
            if arrived <= forced:
                out.extend(batch)
                continue
            young = [e for e in batch if e[0] > watermark]
            if len(young) < len(batch):
                out.extend(e for e in batch if e[0] <= watermark)
            if young:
                keep.append((arrived, young))
        self._held = keep
        out.sort()  # (log time, arrival sequence): unique keys, the data is never compared
        return out

    def _write_sorted(self, entries: list[tuple[int, int, int, bytes, int]]) -> int:
        """Write ``entries`` (sorted by log time); raise those behind the newest written (late)."""
        if not entries:
            return 0
        newest = self._newest
        late = bisect.bisect_left(entries, (newest,)) if newest >= 0 else 0
        if late:  # behind what is already written: keep the order, count them
            entries[:late] = [(newest,) + e[1:] for e in entries[:late]]
            self.late_messages += late
        assert self._store is not None
        self._store.write(entries)
        if self._first < 0:
            self._first = entries[0][0]
        self._newest = entries[-1][0]
        self._unflushed += len(entries)
        return len(entries)

    def flush_if_due(self) -> bool:
        """Flush if messages are held and ``flush_period`` elapsed since the last flush.

        Returns:
            True if a flush happened.
        """
        if self._store is None or not (self._held or self._unflushed):
            return False
        if self._clock() - self._last_flush < self.flush_period:
            return False
        self.flush()
        return True

    def flush(self) -> int:
        """Make every message held longer than the reorder window durable against a process kill.

        The released messages are written in log-time order; MCAP: the chunk is
        closed and the file flushed; SQLite: committed.

        Returns:
            Number of messages flushed by this call.
        """
        self._require_open()
        self._release(everything=False)
        assert self._store is not None
        self._store.flush()
        flushed, self._unflushed = self._unflushed, 0
        self._last_flush = self._clock()
        return flushed

    def close(self) -> dict[str, int]:
        """Finish the bag: every held message, counts into ``custom_data``, metadata.yaml, sidecar removed.

        Idempotent.

        Returns:
            Messages written per topic.
        """
        if self._store is not None:
            self._release(everything=True)
            self._custom['message_counts'] = json.dumps(self.counts, sort_keys=True)
            self._custom['late_messages'] = str(self.late_messages)
            self._custom['compression'] = self.compression
            info = self._metadata('')
            name = self._store.close(info)
            info = self._metadata(name)
            tmp = self.path / 'metadata.yaml.tmp'
            import yaml
            tmp.write_text(yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False),
                           encoding='utf8')
            tmp.replace(self.path / 'metadata.yaml')
            self._store = None
            (self.path / IN_PROGRESS_FILE).unlink(missing_ok=True)
        self._closed = True
        return dict(self.counts)

    def abort(self) -> None:
        """Stop without finishing (as a crash would, after a flush); the bag needs recovery."""
        if self._store is not None:
            self.flush()
            self._store.abort()
            self._store = None
        self._closed = True

    def _metadata(self, file_name: str) -> dict[str, Any]:
        """rosbag2 ``BagMetadata`` version 9 of the bag as written so far."""
        count = sum(self.counts.values())
        start = max(self._first, 0)
        duration = max(self._newest - start, 0)
        # MCAP chunk compression is rosbag2's storage compression: not in these two fields
        file_mode = self.storage == 'sqlite3' and self.compression != 'none'
        return {
            'version': _BAG_VERSION,
            'storage_identifier': self.storage,
            'duration': {'nanoseconds': duration},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': topic, 'type': info['type'], 'serialization_format': 'cdr',
                                    'offered_qos_profiles': info['offered_qos_profiles'],
                                    'type_description_hash': info['type_description_hash']},
                 'message_count': self.counts[topic]}
                for topic, info in self._topics.items()],
            'compression_format': self.compression if file_mode else '',
            'compression_mode': 'file' if file_mode else '',
            'relative_file_paths': [file_name],
            'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                       'duration': {'nanoseconds': duration}, 'message_count': count}],
            'custom_data': dict(self._custom),
            'ros_distro': ROS_DISTRO,
        }

    def _require_open(self) -> None:
        if self._store is None:
            raise BagError(f'bag {str(self.path)!r} is not open')

    def _write_sidecar(self) -> None:
        info = {
            'storage': self.storage,
            'compression': self.compression,
            'flush_period': self.flush_period,
            'reorder_window': self.reorder_window,
            'pid': os.getpid(),
            'topics': self._topics,
            'custom_data': self._custom,
        }
        sidecar = self.path / IN_PROGRESS_FILE
        tmp = sidecar.with_suffix('.tmp')
        tmp.write_text(json.dumps(info, indent=1, sort_keys=True), encoding='utf8')
        tmp.replace(sidecar)  # atomic: a kill never leaves half a sidecar


def read_metadata(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Return the ``rosbag2_bagfile_information`` mapping of a bag's ``metadata.yaml``.

    Args:
        path: bag directory.

    Returns:
        The mapping (``custom_data`` holds the run metadata and message counts).

    Raises:
        BagError: no ``metadata.yaml`` (bag open, or left by a kill: see
            :func:`tankcar_sim.bags.recovery.recover_bag`) or it is not rosbag2 metadata.
    """
    import yaml
    meta = Path(path) / 'metadata.yaml'
    if not meta.is_file():
        raise BagError(f'{str(meta)!r} does not exist; the bag is open or needs recover_bag()')
    data = yaml.safe_load(meta.read_text(encoding='utf8'))
    if not isinstance(data, dict) or 'rosbag2_bagfile_information' not in data:
        raise BagError(f'{str(meta)!r} is not rosbag2 metadata')
    return data['rosbag2_bagfile_information']
