"""The ``recorder`` node: every graph topic, byte for byte, into a rosbag2 bag.

Thin adapter over :mod:`tankcar_sim.bags.writer`: raw (``raw=True``) subscriptions
hand the CDR bytes to :class:`~tankcar_sim.bags.writer.RawBagWriter` unchanged,
which writes them in log-time order. The log time of each message is chosen by
``log_time``: its header stamp (simulated time; the lockstep graph) or its DDS
receive time (system clock, ns; made strictly increasing per topic: a repaired
sample is received after its successors but delivered before them). The MCAP
publish time is the DDS source timestamp (system clock) in both cases, as
rosbag2 writes it. ``custom_data['log_time_clock']`` says which clock the log
times follow (``sim`` or ``system``).

Run as ``ros2 run tankcar_sim recorder --ros-args -p output:=runs/x/bag``.

Parameters
----------
output : str
    Bag directory to create (must not exist); default ``tankcar_<YYYYmmdd_HHMMSS>``.
storage : str
    ``mcap`` (default) or ``sqlite3``.
compression : str
    ``none`` (default), ``zstd`` or ``lz4``: MCAP chunk compression (SQLite:
    ``zstd`` = rosbag2 file compression at close). zstd makes a paper-run bag
    about 3x smaller (docs/analysis.md); both are read by rosbags and mcap.
log_time : str
    ``receive`` (default: the receive time, system clock, as ``ros2 bag
    record``) or ``stamp``: the message's header stamp, so a lockstep bag is on
    simulated time (steps of exactly ``dt`` from 0). Messages of a type without
    a leading stamp get the newest stamp seen (as rosbag2's ``--use-sim-time``
    takes /clock).
topics : str[]
    Topics to record, ``/topic`` (graph topics, type known) or
    ``/topic:pkg/msg/Type``; default: the graph topics of
    :data:`tankcar_sim.bags.writer.GRAPH_TOPICS`.
record_rosout : bool
    Also record ``/rosout`` (default false).
depth : int
    Reliable KEEP_LAST history depth per subscription (default 5000), so a
    burst is queued rather than dropped. Best-effort publishers are not
    matched by the reliable subscriptions.
flush_period : float
    Seconds between flushes (default 0.15).
reorder_window : float
    Seconds a message is held so that it is written in log-time order
    (default 0.15: three 50 ms writer heartbeats, the delay of a delivery DDS
    repairs; up to twice that). **A SIGKILL loses at most the messages
    received in the last flush_period + 2 x reorder_window + 0.1 s** (0.55 s
    by default; plus any
    still in the DDS queue); :func:`tankcar_sim.bags.recovery.recover_bag`
    restores the rest.
batch_period : float
    Pause (s, default 0.005, at most 0.1) after each round of taking
    messages, so one wake-up takes a batch: at 1 kHz on 4 topics this cuts
    the recorder's CPU several-fold; messages wait in the DDS queue meanwhile
    (their receive time is kept).
scenario, seed, realization, controller, mode, params_hash, params, fill, gains_hash,
gains_path, jack, git_revision : str
    Written into the bag's ``custom_data`` (:data:`tankcar_sim.bags.writer.RUN_METADATA_KEYS`;
    meanings in docs/analysis.md; ``git_revision`` defaults to the revision
    of the source tree, if it is a git checkout). ``tankcar graph`` sets
    them all (``scenario`` = JSON of ``Scenario.describe()``), so
    ``tankcar report`` needs no assumptions.

Stopping: SIGINT or SIGTERM drains the messages already received (up to
``drain_timeout`` s, default 1.0), closes the bag (complete and valid) and
logs the message count per topic, which is also written to the metadata
(``custom_data.message_counts`` and the per-topic counts of rosbag2).
"""
from __future__ import annotations

import importlib
import json
import signal
import sys
import time
from collections.abc import Callable, Sequence
from typing import Any

from tankcar_ros.process import TeardownDeadline, middleware_teardown
from tankcar_sim.bags import writer as bagcore
from tankcar_lqr.node import SENSORS_TOPIC
from tankcar_sim.cores.common import CLOCK_TOPIC, JACK_COMMAND_TOPIC, JACK_FORCE_TOPIC, STATE_TOPIC, TRACK_TOPIC
from tankcar_ros.process import apply_discovery_default

#: Topics with one message per step, in step order: the watermark of a lockstep bag
#: (:class:`tankcar_sim.bags.writer.RawBagWriter` ``watermark_topics``).
STEP_TOPICS: tuple[str, ...] = (STATE_TOPIC, JACK_COMMAND_TOPIC, JACK_FORCE_TOPIC, TRACK_TOPIC,
                                CLOCK_TOPIC, SENSORS_TOPIC)

__all__ = ['SPIN_TIMEOUT', 'make_recorder_class', 'main']

#: Longest blocking wait of the spin loop (s); adds to the SIGKILL loss bound.
SPIN_TIMEOUT = 0.1

#: Choices of the ``log_time`` parameter (module docstring).
LOG_TIMES: tuple[str, ...] = ('receive', 'stamp')


def _message_class(msgtype: str) -> type:
    """Import the rclpy message class of ``pkg/msg/Name``.

    Raises:
        bagcore.BagError: the package or message is not installed.
    """
    pkg, _, name = msgtype.split('/')
    try:
        return getattr(importlib.import_module(f'{pkg}.msg'), name)
    except (ImportError, AttributeError):
        raise bagcore.BagError(f'message type {msgtype!r} is not installed for rclpy') from None


def make_recorder_class() -> type:
    """Return the ``Recorder`` node class (rclpy imported only now).

    Deferred so ``import tankcar_sim.nodes.recorder`` works without rclpy
    (documentation, entry-point checks). In-process users (the graph runner)
    instantiate it after ``rclpy.init``, spin it with their executor, call
    ``node.writer.flush_if_due()`` regularly and ``node.close()`` at the end.
    """
    from rcl_interfaces.msg import ParameterDescriptor
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    class Recorder(Node):
        """Subscribe raw to the configured topics and write them to one bag."""

        def __init__(self) -> None:
            super().__init__('recorder')
            text = ParameterDescriptor(dynamic_typing=True)
            self.declare_parameter('output', '')
            self.declare_parameter('storage', 'mcap')
            self.declare_parameter('compression', bagcore.DEFAULT_COMPRESSION)
            self.declare_parameter('log_time', 'receive')
            self.declare_parameter('reorder_window', bagcore.DEFAULT_REORDER_WINDOW)
            self.declare_parameter('topics', list(bagcore.GRAPH_TOPICS))
            self.declare_parameter('record_rosout', False)
            self.declare_parameter('depth', 5000)
            self.declare_parameter('flush_period', bagcore.DEFAULT_FLUSH_PERIOD)
            self.declare_parameter('drain_timeout', 1.0)
            self.declare_parameter('batch_period', 0.005)
            for key in bagcore.RUN_METADATA_KEYS:
                self.declare_parameter(key, '', text)

            output = self._param('output') or time.strftime('tankcar_%Y%m%d_%H%M%S')
            depth = int(self._param('depth'))
            if depth < 1:
                raise bagcore.BagError(f'depth must be >= 1, got {depth}')
            self.drain_timeout = float(self._param('drain_timeout'))
            self.batch_period = float(self._param('batch_period'))
            if not 0.0 <= self.batch_period <= 0.1:
                raise bagcore.BagError(f'batch_period must be in [0, 0.1] s, got {self.batch_period}')
            specs = list(self._param('topics'))
            if self._param('record_rosout'):
                specs.append(bagcore.ROSOUT_TOPIC[0])
            topics = dict(bagcore.parse_topic_spec(s) for s in specs)

            log_time = str(self._param('log_time'))
            if log_time not in LOG_TIMES:
                raise bagcore.BagError(f'log_time must be one of {", ".join(LOG_TIMES)}, got {log_time!r}')
            self.by_stamp = log_time == 'stamp'
            custom = {'recorded_by': 'tankcar_sim recorder',
                      bagcore.LOG_TIME_CLOCK_KEY: 'sim' if self.by_stamp else 'system'}
            for key in bagcore.RUN_METADATA_KEYS:
                value = self._param(key)
                custom[key] = '' if value is None else str(value)
            if not custom['git_revision']:
                custom['git_revision'] = bagcore.git_revision()
            self.writer = bagcore.RawBagWriter(
                output, storage=str(self._param('storage')),
                compression=str(self._param('compression')), custom_data=custom,
                flush_period=float(self._param('flush_period')),
                reorder_window=float(self._param('reorder_window')),
                monotonic=not self.by_stamp,  # stamps are exact; receive times need it
                # lockstep: the per-step topics bound what can still come (a late repair waits)
                watermark_topics=STEP_TOPICS if self.by_stamp else ())
            #: per topic: does the message start with its stamp (:func:`bagcore.stamped_type`)
            self._stamped = {t: bagcore.stamped_type(m) for t, m in topics.items()}
            self._sim_now = 0  # newest stamp seen: the log time of unstamped types
            classes = {t: _message_class(m) for t, m in topics.items()}  # fail before creating files
            self.writer.open()
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
            self._subs = []
            self._tapped: dict[str, list[tuple[int, bytes]]] = {}
            for topic, msgtype in topics.items():
                self.writer.add_topic(topic, msgtype, offered_qos=[bagcore.recorder_qos(depth)])
                self._subs.append((topic, self.create_subscription(
                    classes[topic], topic, self._callback(topic), qos, raw=True)))
            self.get_logger().info(
                f'recording {len(topics)} topics ({", ".join(topics)}) to '
                f'{self.writer.path} [{self.writer.storage}, compression {self.writer.compression}, '
                f'log time = {log_time}, flush every {self.writer.flush_period:g} s]')

        def _param(self, name: str) -> Any:
            return self.get_parameter(name).value

        def _callback(self, topic: str) -> Callable[[bytes, Any], None]:
            def on_message(data: bytes, info: Any) -> None:
                now = time.time_ns()
                self._write(topic, [(info.get('received_timestamp') or now, data,
                                     info.get('source_timestamp') or now)])
            return on_message

        def _write(self, topic: str, batch: list[tuple[int, bytes, int]]) -> None:
            """Write ``(receive time, data, source time)`` messages of ``topic`` with the chosen log time."""
            if self.by_stamp:
                if self._stamped[topic]:
                    stamp = bagcore.message_stamp_ns
                    try:
                        batch = [(stamp(data), data, sent) for _, data, sent in batch]
                    except bagcore.BagError:  # a message too short for a stamp: keep it, on sim time
                        batch = [(self._safe_stamp(data), data, sent) for _, data, sent in batch]
                    self._sim_now = max(self._sim_now, batch[-1][0])
                else:
                    batch = [(self._sim_now, data, sent) for _, data, sent in batch]
            self.writer.write_many(topic, batch)

        def _safe_stamp(self, data: bytes) -> int:
            try:
                return bagcore.message_stamp_ns(data)
            except bagcore.BagError:
                return self._sim_now

        def tap(self, topic: str) -> Callable[[bytes], None]:
            """Record ``topic`` from an in-process publisher instead of a DDS subscription.

            For nodes composed in this process (``tankcar graph
            --single-process``): the returned ``sink(data)`` takes the CDR bytes
            the publisher hands to DDS, stamped with the system clock (ns) as a
            DDS receive time would be; :meth:`take_pending` writes them in
            batches. The topic's subscription is destroyed, so DDS no longer
            delivers a copy to the recorder (~2.5 us per message) and messages
            from publishers *outside* this process on ``topic`` are no longer
            recorded.

            Raises:
                bagcore.BagError: ``topic`` is not recorded (names it).
            """
            for i, (name, sub) in enumerate(self._subs):
                if name == topic:
                    self.destroy_subscription(sub)
                    del self._subs[i]
                    break
            else:
                if topic not in self._tapped:
                    raise bagcore.BagError(f'topic {topic!r} is not recorded by this recorder '
                                           f'(recorded: {sorted(self.writer.counts)})')
            queue = self._tapped.setdefault(topic, [])
            append, time_ns = queue.append, time.time_ns

            def sink(data: bytes) -> None:
                now = time_ns()
                append((now, data, now))
            return sink

        def take_pending(self) -> int:
            """Write every message already queued, without a wait-set round per message.

            The executor costs ~0.1-0.2 ms per callback; taking directly (as the
            executor itself does) keeps a 1 kHz graph of 4-5 topics cheap.
            Messages handed over by :meth:`tap` sinks are written too.

            Returns:
                Number of messages taken.
            """
            taken = 0
            write = self._write
            for topic, queue in self._tapped.items():
                if queue:
                    batch = queue[:]
                    queue.clear()  # the sink keeps appending to this same list
                    write(topic, batch)
                    taken += len(batch)
            time_ns = time.time_ns
            for topic, sub in self._subs:
                # the handle's take directly, as LeanExecutor does: no context
                # manager per message (this loop runs for every recorded message)
                take, msg_type = sub.handle.take_message, sub.msg_type
                got = take(msg_type, True)
                if got is None:
                    continue
                batch = []
                while got is not None:
                    data, info = got
                    now = time_ns()
                    batch.append((info.get('received_timestamp') or now, data,
                                  info.get('source_timestamp') or now))
                    got = take(msg_type, True)
                write(topic, batch)
                taken += len(batch)
            return taken

        @property
        def total(self) -> int:
            """Messages written so far (all topics)."""
            return sum(self.writer.counts.values())

        def close(self) -> dict[str, int]:
            """Write what the taps handed over, close the bag, log the per-topic counts; return them."""
            if self._tapped:
                self.take_pending()
            counts = self.writer.close()
            self.get_logger().info(
                f'bag {self.writer.path} closed; messages per topic: '
                f'{json.dumps(counts, sort_keys=True)}')
            return counts

    return Recorder


def main(args: Sequence[str] | None = None) -> int:
    """Run the recorder until SIGINT/SIGTERM; return the exit code."""
    apply_discovery_default()
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    # Own handlers (not rclpy's): rclpy's would shut the context down at once,
    # losing what is still queued; ours let the loop drain, then close the bag.
    stop = {'requested': 0}

    def request_stop(signum: int, _frame: object) -> None:
        stop['requested'] += 1
        if stop['requested'] > 1:
            raise KeyboardInterrupt  # second signal: stop draining now

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    previous = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    code = 0
    try:
        node = make_recorder_class()()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        spin = min(SPIN_TIMEOUT, node.writer.flush_period / 2)
        while not stop['requested'] and rclpy.ok():
            executor.spin_once(timeout_sec=spin)  # sleeps until data (or a service call)
            node.take_pending()
            node.writer.flush_if_due()  # idle topics still get flushed
            if node.batch_period:
                time.sleep(node.batch_period)  # let messages gather: one wake-up per batch
        # Drain: take what DDS already delivered, until two quiet rounds.
        deadline = time.monotonic() + node.drain_timeout
        quiet = 0
        while rclpy.ok() and quiet < 2 and time.monotonic() < deadline:
            before = node.total
            executor.spin_once(timeout_sec=0.05)
            node.take_pending()
            quiet = quiet + 1 if node.total == before else 0
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except bagcore.BagError as exc:
        print(f'recorder: error: {exc}', file=sys.stderr)
        code = 1
    finally:
        for s in previous:  # a further Ctrl-C must not cut the bag's close short
            signal.signal(s, signal.SIG_IGN)
        if node is not None and hasattr(node, 'writer') and node.writer.is_open:
            node.close()
        with TeardownDeadline(code):  # the bag is closed: a hung teardown must not hold us
            middleware_teardown(node)
        for s, handler in previous.items():
            signal.signal(s, handler)
    return code


if __name__ == '__main__':
    sys.exit(main())
