"""Shared pieces of the tankcar ROS 2 nodes: topics, QoS, step stamps, a
pre-serialised ``sensor_msgs/JointState`` codec and a lean spin loop.

Why not plain rclpy messages and ``SingleThreadedExecutor``? Measured on the
2-core target machine with the 5-process lockstep graph (docs/interfaces.md,
benchmarks/bench_graph.py): the stock executor with typed messages runs
~670 steps/s, the loop below with raw CDR ~1400 steps/s; in one process the
gap is 1500 versus 7700 steps/s. The executor rebuilds a wait set and a task
per callback in Python (~100 us); rclpy message conversion copies 22-48
names and floats per message both ways. Here:

* :class:`JointStateCodec` builds the CDR bytes of a ``JointState`` with
  fixed names once; publishing patches the stamp and the float arrays in
  place; receiving compares the names section byte for byte (fast path)
  and reads the floats with ``numpy.frombuffer`` -- exact float64 values,
  as with typed messages.
* :class:`LeanExecutor` keeps one low-level wait set over the subscriptions
  of its nodes, calls the nodes' own subscription callbacks, and serves
  services/timers through a stock executor a few times per second.

``tankcar_track/node.py`` and ``tankcar_lqr/node.py`` carry minimal copies of
the codec and loop (they must not import ``tankcar_sim``);
``tests/graph/test_graph_codec.py`` checks that all copies produce identical
bytes.

No rclpy import at module level: the codec is plain Python/numpy, so bag
readers and tests use it without ROS.
"""
from __future__ import annotations

import json
import math
import os
import signal
import struct
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    'NodeError', 'STATE_TOPIC', 'TRACK_TOPIC', 'JACK_COMMAND_TOPIC', 'JACK_FORCE_TOPIC',
    'CLOCK_TOPIC', 'DIAGNOSTICS_TOPIC', 'ENABLE_TOPIC', 'QOS_DEPTH', 'ACK_TIMEOUT', 'TRACK_FRAME_ID', 'track_joint_names',
    'graph_qos', 'StepClock', 'JointStateCodec', 'DecodedJointState', 'parse_joint_state',
    'describe_name_mismatch', 'Refusals', 'stamp_step',
    'encode_clock', 'decode_stamp_ns', 'LeanExecutor', 'StopFlag', 'run_node', 'percentiles',
    'write_json', 'wait_for_matches', 'wait_for_acks', 'publish_diagnostic', 'cpu_seconds']

# ----------------------------------------------------------------- contract

#: Topics of the graph (docs/interfaces.md). Nodes use these absolute names;
#: ROS remapping (``-r /tankcar/state:=/x``) still applies.
STATE_TOPIC = '/tankcar/state'
TRACK_TOPIC = '/tankcar/track'
JACK_COMMAND_TOPIC = '/tankcar/jack_command'
JACK_FORCE_TOPIC = '/tankcar/jack_force'
CLOCK_TOPIC = '/clock'
DIAGNOSTICS_TOPIC = '/diagnostics'
#: ``std_msgs/Bool``: True enables the jacks, False is the e-stop (passive, ramp to zero).
ENABLE_TOPIC = '/tankcar/enable'

#: History depth of every graph publisher and subscription (reliable,
#: volatile, keep-last). 5 s of 1 kHz traffic: a reader that lags (the
#: recorder on a busy machine) catches up instead of losing samples.
QOS_DEPTH = 5000

#: Seconds a node waits at exit for its last messages to be acknowledged by
#: every reliable subscriber (the recorder). FastDDS acknowledges on the
#: writer's heartbeat: 3 s by default, 50 ms with the graph runner's profile
#: (``tankcar_sim.graph.FASTDDS_PROFILE``); 3.5 s covers the default.
ACK_TIMEOUT = 3.5


def _track_layout_version() -> int:
    from tankcar_track.channels import LAYOUT_VERSION
    return int(LAYOUT_VERSION)


#: ``header.frame_id`` of every /tankcar/track message: names the layout
#: version of :mod:`tankcar_track.channels` (a reader refuses other versions).
TRACK_FRAME_ID = f'tankcar_track_layout/{_track_layout_version()}'


def track_joint_names(n_axles: int = 4) -> tuple[str, ...]:
    """Joint names of the track topic: ``axle{j}/{channel}``, j = 1..n_axles, CHANNELS order.

    Args:
        n_axles: number of axles (wheelsets), front to rear.

    Returns:
        ``n_axles * len(CHANNELS)`` names; entry ``(j - 1) * len(CHANNELS) + c``
        is axle ``j``, channel ``CHANNELS[c]`` (the row-major flattening of
        the ``(n_axles, len(CHANNELS))`` excitation arrays).
    """
    from tankcar_track.channels import CHANNELS
    return tuple(f'axle{j}/{c}' for j in range(1, n_axles + 1) for c in CHANNELS)


class NodeError(RuntimeError):
    """A graph node cannot start or continue; the message names the value, topic or node at fault."""


def graph_qos(depth: int = QOS_DEPTH) -> Any:
    """Reliable, volatile, keep-last ``depth`` QoS of every graph topic.

    Raises:
        NodeError: ``depth`` < 1.
    """
    if int(depth) < 1:
        raise NodeError(f'QoS depth must be >= 1, got {depth!r}')
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


class StepClock:
    """Map step index k to the message stamp ``t_k = k dt`` and back, in integer nanoseconds.

    Stamps are built from integers (``k * dt_ns``), never from accumulated
    floats, so every node derives the same k from a stamp.

    Args:
        dt: step, s; must be a whole number of nanoseconds (e.g. 1e-3).

    Raises:
        NodeError: ``dt`` not finite, not > 0, or not a whole number of ns.
    """

    def __init__(self, dt: float) -> None:
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not math.isfinite(dt) or dt <= 0:
            raise NodeError(f'step dt must be a finite number > 0 s, got {dt!r}')
        dt_ns = round(dt * 1e9)
        if dt_ns < 1 or abs(dt * 1e9 - dt_ns) > 1e-3:
            raise NodeError(f'step dt = {dt!r} s is not a whole number of nanoseconds')
        self.dt = float(dt)
        self.dt_ns = int(dt_ns)

    def stamp_ns(self, k: int) -> int:
        """Stamp of step ``k`` in ns."""
        return int(k) * self.dt_ns

    def step_of(self, stamp_ns: int) -> int:
        """Step index of a stamp.

        Raises:
            NodeError: the stamp is not on the step grid (names the stamp).
        """
        k, rest = divmod(int(stamp_ns), self.dt_ns)
        if rest:
            raise NodeError(f'stamp {stamp_ns} ns is not on the step grid dt = {self.dt_ns} ns')
        return k


# ------------------------------------------------------------------- codec
# sensor_msgs/JointState in XCDR1 little endian (what rmw_fastrtps writes):
#   encapsulation 00 01 00 00 | int32 sec | uint32 nanosec | string frame_id |
#   sequence<string> name | sequence<double> position, velocity, effort
# strings: uint32 length incl. NUL, bytes, NUL; primitives aligned to their
# size relative to the end of the 4-byte encapsulation; a double array is
# aligned to 8 only when it has elements (as Fast-CDR does).

_ENCAPSULATION_LE = b'\x00\x01\x00\x00'
_FIELDS = ('position', 'velocity', 'effort')


def _pad(buf: bytearray, size: int) -> None:
    while (len(buf) - 4) % size:
        buf.append(0)


def _cdr_string(buf: bytearray, text: str) -> None:
    data = text.encode('utf-8') + b'\x00'
    _pad(buf, 4)
    buf += struct.pack('<I', len(data))
    buf += data


def encode_clock(stamp_ns: int) -> bytes:
    """CDR bytes of ``rosgraph_msgs/Clock`` at ``stamp_ns``."""
    sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
    return _ENCAPSULATION_LE + struct.pack('<iI', sec, nsec)


def decode_stamp_ns(data: bytes) -> int:
    """Stamp (ns) of a CDR ``Clock`` or any message starting with ``std_msgs/Header``.

    Raises:
        NodeError: too short or not little-endian CDR.
    """
    if len(data) < 12 or data[:2] != b'\x00\x01':
        raise NodeError(f'not a little-endian CDR message with a stamp ({len(data)} bytes)')
    sec, nsec = struct.unpack_from('<iI', data, 4)
    return sec * 1_000_000_000 + nsec


class DecodedJointState:
    """A ``JointState`` read by :func:`parse_joint_state` (arrays are read-only views or copies)."""

    __slots__ = ('stamp_ns', 'frame_id', 'names', 'position', 'velocity', 'effort')

    def __init__(self, stamp_ns: int, frame_id: str, names: tuple[str, ...],
                 position: np.ndarray, velocity: np.ndarray, effort: np.ndarray) -> None:
        self.stamp_ns = stamp_ns
        self.frame_id = frame_id
        self.names = names
        self.position = position
        self.velocity = velocity
        self.effort = effort


def parse_joint_state(data: bytes) -> DecodedJointState:
    """Decode any CDR ``sensor_msgs/JointState`` (general, slower path).

    Args:
        data: serialized message (rclpy raw subscription or a bag record).

    Returns:
        The decoded message.

    Raises:
        NodeError: not little-endian CDR, or truncated (names the offset).
    """
    view = memoryview(data)
    if len(view) < 16 or bytes(view[:2]) != b'\x00\x01':
        raise NodeError(f'JointState: not little-endian CDR ({len(view)} bytes, '
                        f'header {bytes(view[:4]).hex()})')
    pos = 4

    def align(size: int) -> None:
        nonlocal pos
        pos += (-(pos - 4)) % size

    def u32() -> int:
        nonlocal pos
        align(4)
        if pos + 4 > len(view):
            raise NodeError(f'JointState truncated at byte {pos} of {len(view)}')
        value = struct.unpack_from('<I', view, pos)[0]
        pos += 4
        return value

    def string() -> str:
        nonlocal pos
        n = u32()
        if n < 1 or pos + n > len(view):
            raise NodeError(f'JointState: bad string length {n} at byte {pos}')
        text = bytes(view[pos:pos + n - 1]).decode('utf-8', errors='replace')
        pos += n
        return text

    def doubles() -> np.ndarray:
        nonlocal pos
        n = u32()
        if n == 0:
            return np.zeros(0)
        align(8)
        if pos + 8 * n > len(view):
            raise NodeError(f'JointState: {n} doubles at byte {pos} overrun {len(view)} bytes')
        arr = np.frombuffer(data, dtype='<f8', count=n, offset=pos)
        pos += 8 * n
        return arr

    sec, nsec = struct.unpack_from('<iI', view, 4)
    pos = 12
    frame_id = string()
    count = u32()
    if count > len(view):
        raise NodeError(f'JointState: name count {count} exceeds message size {len(view)}')
    names = tuple(string() for _ in range(count))
    position, velocity, effort = doubles(), doubles(), doubles()
    return DecodedJointState(sec * 1_000_000_000 + nsec, frame_id, names,
                             position, velocity, effort)


class JointStateCodec:
    """Pre-serialised ``sensor_msgs/JointState`` with fixed names and frame_id.

    :meth:`encode` patches stamp and arrays into a template and returns the
    CDR bytes (publish them with ``Publisher.publish(bytes)``).
    :meth:`decode` reads a received message: when its frame_id and names
    are byte-identical to the template (the normal case) it only reads the
    stamp and the floats; otherwise it falls back to
    :func:`parse_joint_state` and raises with the offending names.

    Args:
        names: joint names, in order.
        fields: which of ``position``, ``velocity``, ``effort`` carry
            ``len(names)`` values (the others are empty).
        frame_id: ``header.frame_id``.

    Raises:
        NodeError: empty or duplicate names, unknown field.
    """

    def __init__(self, names: Sequence[str], fields: Sequence[str], frame_id: str = '') -> None:
        names = tuple(str(n) for n in names)
        if not names or len(set(names)) != len(names):
            raise NodeError(f'JointState names must be non-empty and unique, got {names!r}')
        unknown = [f for f in fields if f not in _FIELDS]
        if unknown or not fields:
            raise NodeError(f'JointState fields must be a non-empty subset of {_FIELDS}, got {tuple(fields)!r}')
        self.names = names
        self.fields = tuple(f for f in _FIELDS if f in fields)
        self.frame_id = str(frame_id)
        n = len(names)
        buf = bytearray(_ENCAPSULATION_LE)
        buf += struct.pack('<iI', 0, 0)
        _cdr_string(buf, self.frame_id)
        _pad(buf, 4)
        buf += struct.pack('<I', n)
        for name in names:
            _cdr_string(buf, name)
        self.offsets: dict[str, int] = {}
        count_slices: list[tuple[int, int]] = []
        for field in _FIELDS:
            _pad(buf, 4)
            count_at = len(buf)
            if field in self.fields:
                buf += struct.pack('<I', n)
                _pad(buf, 8)
                self.offsets[field] = len(buf)
                buf += bytes(8 * n)
            else:
                buf += struct.pack('<I', 0)
            count_slices.append((count_at, count_at + 4))
        self._buf = buf
        self.size = len(buf)
        # bytes that identify the layout: frame_id, names, the three counts
        self._layout_checks = [(12, count_slices[0][1])] + count_slices[1:]
        self._layout_bytes = [bytes(buf[a:b]) for a, b in self._layout_checks]
        self._views = {f: np.frombuffer(buf, dtype='<f8', count=n, offset=o)
                       for f, o in self.offsets.items()}

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.names)

    def encode(self, stamp_ns: int, **arrays: np.ndarray) -> bytes:
        """CDR bytes of the message at ``stamp_ns`` with the given arrays.

        Args:
            stamp_ns: header stamp, ns (>= 0).
            **arrays: ``position=``, ``velocity=``, ``effort=`` values (each
                ``len(names)`` floats); a field not given keeps its last value.

        Returns:
            The serialized message.

        Raises:
            NodeError: unknown field or wrong length.
        """
        sec, nsec = divmod(int(stamp_ns), 1_000_000_000)
        struct.pack_into('<iI', self._buf, 4, sec, nsec)
        for field, values in arrays.items():
            view = self._views.get(field)
            if view is None:
                raise NodeError(f'field {field!r} is not part of this JointState layout {self.fields}')
            values = np.asarray(values, dtype=float)
            if values.shape != (self.n,):
                raise NodeError(f'{field} needs {self.n} values, got shape {values.shape}')
            view[:] = values
        return bytes(self._buf)

    def matches(self, data: bytes) -> bool:
        """True when ``data`` has exactly this layout (frame_id, names, counts)."""
        if len(data) < self.size or data[:2] != b'\x00\x01':
            return False
        for (a, b), ref in zip(self._layout_checks, self._layout_bytes):
            if data[a:b] != ref:
                return False
        return True

    def decode(self, data: bytes) -> tuple[int, dict[str, np.ndarray]]:
        """Stamp and arrays of a received message of this layout.

        Args:
            data: CDR bytes.

        Returns:
            ``(stamp_ns, {field: (n,) read-only float64 view})`` for the fields
            of this codec.

        Raises:
            NodeError: the message's names, frame_id or array sizes differ
                from this layout (the message names the offending entries).
        """
        if self.matches(data):
            sec, nsec = struct.unpack_from('<iI', data, 4)
            return (sec * 1_000_000_000 + nsec,
                    {f: np.frombuffer(data, dtype='<f8', count=self.n, offset=o)
                     for f, o in self.offsets.items()})
        msg = parse_joint_state(data)
        self.check(msg)
        return msg.stamp_ns, {f: getattr(msg, f) for f in self.fields}

    def check(self, msg: DecodedJointState) -> None:
        """Raise unless ``msg`` has this codec's names, frame_id and array sizes.

        Raises:
            NodeError: describing the first difference (names missing,
                unexpected, order, frame_id, array length).
        """
        if msg.names != self.names:
            raise NodeError(describe_name_mismatch(self.names, msg.names))
        if msg.frame_id != self.frame_id:
            raise NodeError(f'frame_id {msg.frame_id!r} differs from the expected {self.frame_id!r}')
        for field in _FIELDS:
            want = self.n if field in self.fields else None
            got = len(getattr(msg, field))
            if want is not None and got != want:
                raise NodeError(f'{field} has {got} values, expected {want}')


def describe_name_mismatch(expected: Sequence[str], got: Sequence[str]) -> str:
    """One line naming how ``got`` differs from ``expected`` (missing, unexpected, order)."""
    expected, got = tuple(expected), tuple(got)
    missing = [n for n in expected if n not in got]
    unexpected = [n for n in got if n not in expected]
    parts = [f'joint names differ from the expected {len(expected)} names (got {len(got)})']
    if missing:
        parts.append(f'missing {missing[:6]}{" ..." if len(missing) > 6 else ""}')
    if unexpected:
        parts.append(f'unexpected {unexpected[:6]}{" ..." if len(unexpected) > 6 else ""}')
    if not missing and not unexpected:
        i = next((i for i, (a, b) in enumerate(zip(expected, got)) if a != b), None)
        if i is not None:
            parts.append(f'order differs first at index {i}: got {got[i]!r}, expected {expected[i]!r}')
        else:  # same names, repeated
            parts.append(f'repeated names {sorted({n for n in got if got.count(n) > 1})[:6]}')
    return '; '.join(parts)


class Refusals:
    """Input messages a node refused, counted per kind; each kind logged once.

    A node must never turn a bad message into plant state or a jack
    command, nor flood its log with one line per message at 1 kHz. Every
    refusal is counted under its kind (``'non-finite jack force'``,
    ``'stale stamp'``, ...); the first one of each kind is queued with the
    offending value for the node to log (:meth:`take_log`).
    """

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}
        self.first: dict[str, str] = {}
        self._log: list[str] = []

    def refuse(self, kind: str, detail: str) -> bool:
        """Count a refusal of ``kind``; queue ``detail`` for logging if it is the first. Returns False."""
        self.counts[kind] = self.counts.get(kind, 0) + 1
        if kind not in self.first:
            self.first[kind] = detail
            self._log.append(f'{kind}: {detail}')
        return False

    def take_log(self) -> list[str]:
        """Lines to log now (first refusal of each kind), then forget them."""
        lines, self._log = self._log, []
        return lines

    @property
    def total(self) -> int:
        """All refusals."""
        return sum(self.counts.values())

    def summary(self) -> dict[str, Any]:
        """``{kind: {'count', 'first'}}`` (JSON-able)."""
        return {k: {'count': n, 'first': self.first.get(k, '')} for k, n in self.counts.items()}


def stamp_step(clock: StepClock, stamp_ns: int, refusals: Refusals, what: str) -> int | None:
    """Step index of a received stamp, or ``None`` (refused: negative or off the grid)."""
    if stamp_ns < 0:
        refusals.refuse('negative stamp', f'{what} stamped {stamp_ns} ns')
        return None
    k, rest = divmod(int(stamp_ns), clock.dt_ns)
    if rest:
        refusals.refuse('off-grid stamp', f'{what} stamped {stamp_ns} ns is not a multiple of '
                                          f'dt = {clock.dt_ns} ns')
        return None
    return k


# -------------------------------------------------------------- spin loop

class StopFlag:
    """SIGINT/SIGTERM -> a flag the spin loop polls (rclpy's own handlers disabled).

    rclpy's handler would shut the context down at once, so a node could not
    wait for its last messages to be acknowledged or write its statistics.
    A second signal raises ``KeyboardInterrupt`` (stop now).
    """

    def __init__(self) -> None:
        self.requested = 0
        self._previous: dict[int, Any] = {}

    def install(self) -> 'StopFlag':
        """Install the handlers (main thread only); return self."""
        for signum in (signal.SIGINT, signal.SIGTERM):
            self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def _handle(self, signum: int, _frame: object) -> None:
        self.requested += 1
        if self.requested > 1:
            raise KeyboardInterrupt

    def restore(self) -> None:
        """Put the previous handlers back."""
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()

    def __bool__(self) -> bool:
        return self.requested > 0


class LeanExecutor:
    """Single-threaded spin loop over the subscriptions of one or more nodes.

    Each wake-up takes every ready message of every subscription and calls
    that subscription's own callback (raw or typed, with or without
    ``MessageInfo``), in the order the subscriptions were created. Nodes may
    define ``lean_deadline() -> float | None`` (a ``time.monotonic()``
    instant) and ``lean_tick(now)``; the loop wakes up at the earliest
    deadline and calls ``lean_tick`` of every node whose deadline passed.
    Services, timers and other waitables (parameter services) are served
    every ``service_period`` s by a stock ``SingleThreadedExecutor``.

    Args:
        context: rclpy context (default: the global one).
        max_wait: longest blocking wait, s (bounds the reaction to a stop request).
        service_period: seconds between service/timer rounds.
        drain: True = take every queued message of a ready subscription per
            wake-up (a burst costs one round); False = one message per ready
            subscription per wake-up (the rest make the next wait return at
            once), which saves the empty take that ends each drain: the
            lockstep chain in one process never queues more than one.
        chase: True = after a round that dispatched anything, the next
            :meth:`spin_once` takes once from every subscription without a
            wait (an empty take costs ~0.4 us, a wait round ~10 us of Python);
            only a sweep that finds nothing goes back to waiting. For nodes
            in one process, whose publishes are delivered synchronously:
            the answer to a callback's message is already queued.
    """

    def __init__(self, context: Any = None, max_wait: float = 0.1,
                 service_period: float = 0.25, drain: bool = True, chase: bool = False) -> None:
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.utilities import get_default_context
        self.context = context or get_default_context()
        self.max_wait = float(max_wait)
        self.service_period = float(service_period)
        self.drain = bool(drain)
        self.chase = bool(chase)
        self._chasing = False
        self.nodes: list[Any] = []
        self._passive: set[int] = set()
        self.hooks: list[Callable[[], None]] = []
        self._services = SingleThreadedExecutor(context=self.context)
        self._entities: list[tuple[Any, Any, bool, Callable[..., None], bool]] = []
        self._handles: list[Any] = []
        self._by_pointer: dict[int, tuple[Any, Any, bool, Callable[..., None], bool]] = {}
        self._order: dict[int, int] = {}
        self._timed: list[Any] = []
        self._wait_set = None

    def add_node(self, node: Any, *, wait: bool = True) -> None:
        """Spin ``node`` too (after it created all its subscriptions).

        Args:
            node: the node.
            wait: False = leave its subscriptions out of the wait set: the
                owner takes their messages itself (e.g. a recorder draining
                its queues in batches from a hook), so they neither wake the
                loop nor cost a wait-set entry and an empty take every round.
                Services and timers are still served.
        """
        self.nodes.append(node)
        if not wait:
            self._passive.add(id(node))
        self._services.add_node(node)
        self.refresh()

    def add_hook(self, hook: Callable[[], None]) -> None:
        """Call ``hook()`` after every wake-up (e.g. a bag writer's periodic flush)."""
        self.hooks.append(hook)

    def refresh(self) -> None:
        """Re-read the nodes' subscriptions (call after creating more)."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.subscription import Subscription
        subs = [s for node in self.nodes if id(node) not in self._passive
                for s in node.subscriptions]
        self._entities = [
            (s.handle, s.msg_type, bool(s.raw), s.callback,
             s._callback_type is Subscription.CallbackType.WithMessageInfo) for s in subs]
        self._handles = [e[0] for e in self._entities]
        self._by_pointer = {e[0].pointer: e for e in self._entities}
        self._order = {e[0].pointer: i for i, e in enumerate(self._entities)}
        self._wait_set = _rclpy.WaitSet(len(subs), 0, 0, 0, 0, 0, self.context.handle)
        self._timed = [n for n in self.nodes if hasattr(n, 'lean_deadline')]

    def spin_once(self, timeout: float | None = None) -> int:
        """Wait up to ``timeout`` s (default ``max_wait``, capped by node deadlines) and dispatch.

        Returns:
            The number of messages dispatched.

        Raises:
            ExternalShutdownException: the context was shut down.
        """
        # Hot path (runs 1-3 times per lockstep step): keep it free of
        # per-call allocations beyond what rclpy needs.
        dispatched = 0
        if self._chasing:
            # the last round dispatched and this process delivers to its own
            # subscriptions synchronously: take from every subscription once
            # (an empty take is ~0.4 us, a wait round ~10 us)
            for handle, msg_type, raw, callback, with_info in self._entities:
                taken = handle.take_message(msg_type, raw)
                if taken is not None:
                    dispatched += 1
                    callback(*taken) if with_info else callback(taken[0])
        else:
            now = time.monotonic()
            wait = self.max_wait if timeout is None else min(float(timeout), self.max_wait)
            for node in self._timed:
                deadline = node.lean_deadline()
                if deadline is not None and deadline - now < wait:
                    wait = max(0.0, deadline - now)
            ws = self._wait_set
            ws.clear_entities()
            for handle in self._handles:
                ws.add_subscription(handle)
            ws.wait(int(wait * 1e9))
            ready = ws.get_ready_entities('subscription')
            if ready:
                by_pointer = self._by_pointer
                drain = self.drain
                # in creation order; drain each (a burst is handled in one wake-up)
                for pointer in sorted(ready, key=self._order.__getitem__):
                    handle, msg_type, raw, callback, with_info = by_pointer[pointer]
                    taken = handle.take_message(msg_type, raw)
                    while taken is not None:
                        dispatched += 1
                        callback(*taken) if with_info else callback(taken[0])
                        taken = handle.take_message(msg_type, raw) if drain else None
        self._chasing = self.chase and dispatched > 0
        now = time.monotonic()
        for node in self._timed:
            deadline = node.lean_deadline()
            if deadline is not None and deadline <= now:
                node.lean_tick(now)
        for hook in self.hooks:
            hook()
        if now >= self._next_service:
            # a few times a second: services/timers, and notice a shut-down context
            self._next_service = now + self.service_period
            from rclpy.executors import ExternalShutdownException
            if not self.context.ok():
                raise ExternalShutdownException()
            self._services.spin_once(timeout_sec=0.0)
        return dispatched

    _next_service = 0.0

    def spin(self, until: Callable[[], bool] = lambda: False, stop: StopFlag | None = None) -> None:
        """Spin until ``until()`` is true or ``stop`` was requested.

        Raises:
            ExternalShutdownException: the context was shut down.
        """
        while not until() and not (stop is not None and stop):
            self.spin_once()

    def shutdown(self) -> None:
        """Release the helper executor (nodes stay alive)."""
        self._services.shutdown(timeout_sec=0.0)


def _none() -> None:
    return None


def wait_for_matches(node: Any, publishers: Iterable[tuple[Any, int]] = (),
                     subscriptions: Iterable[tuple[Any, int]] = (), timeout: float = 30.0,
                     stop: StopFlag | None = None) -> list[str]:
    """Block until each publisher / subscription has enough matched peers.

    Args:
        node: the node (only for the clock and context).
        publishers: ``(publisher, minimum subscribers)`` pairs.
        subscriptions: ``(subscription, minimum publishers)`` pairs.
        timeout: seconds; ``<= 0`` = check once.
        stop: abort early when set.

    Returns:
        Descriptions of what is still unmatched (empty = all matched).
    """
    publishers, subscriptions = list(publishers), list(subscriptions)
    deadline = time.monotonic() + max(0.0, timeout)

    def missing() -> list[str]:
        out = [f'{p.topic_name}: {p.get_subscription_count()}/{n} subscribers'
               for p, n in publishers if p.get_subscription_count() < n]
        out += [f'{s.topic_name}: {s.get_publisher_count()}/{n} publishers'
                for s, n in subscriptions if s.get_publisher_count() < n]
        return out

    left = missing()
    while left and time.monotonic() < deadline and not (stop is not None and stop):
        time.sleep(0.01)
        left = missing()
    return left


def wait_for_acks(node: Any, publishers: Iterable[Any], timeout: float = ACK_TIMEOUT) -> bool:
    """Wait until every matched subscriber acknowledged what ``publishers`` sent (bounded).

    Publishers without subscribers are skipped (nothing to wait for; a
    subscriber that left cleanly is unmatched at once). A timeout is logged
    as a warning naming the topic.

    Returns:
        True when everything was acknowledged in time.
    """
    from rclpy.duration import Duration
    deadline = time.monotonic() + timeout
    ok = True
    for pub in publishers:
        if pub.get_subscription_count() == 0:
            continue
        left = max(0.0, deadline - time.monotonic())
        if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
            ok = False
            node.get_logger().warning(
                f'not all messages on {pub.topic_name} acknowledged within {timeout:g} s')
    return ok


def publish_diagnostic(publisher: Any, node: Any, level: str, message: str,
                       values: dict[str, Any], stamp_ns: int | None = None,
                       name: str | None = None) -> None:
    """Publish one ``diagnostic_msgs/DiagnosticArray`` with a single status.

    Args:
        publisher: a DiagnosticArray publisher.
        node: the publishing node (name and clock).
        level: ``'OK'``, ``'WARN'``, ``'ERROR'`` or ``'STALE'``.
        message: human-readable summary.
        values: key -> value (stringified).
        stamp_ns: header stamp (default: the node's clock).
        name: status name (default ``tankcar/<node name>``).
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    array = DiagnosticArray()
    if stamp_ns is None:
        array.header.stamp = node.get_clock().now().to_msg()
    else:
        array.header.stamp.sec, array.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    status = DiagnosticStatus()
    status.level = getattr(DiagnosticStatus, level)
    status.name = name or f'tankcar/{node.get_name()}'
    status.message = message
    status.hardware_id = node.get_name()
    status.values = [KeyValue(key=str(k), value=_value_text(v)) for k, v in values.items()]
    array.status = [status]
    publisher.publish(array)


def _value_text(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)
    return str(value)


def cpu_seconds() -> float:
    """CPU time (user + system, all threads incl. DDS) this process used so far, s."""
    import resource
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def percentiles(samples: Sequence[float] | np.ndarray, qs: Sequence[float] = (50, 99)) -> dict[str, float | None]:
    """``{'p50': ..., 'p99': ..., 'max': ...}`` of ``samples`` (None when empty)."""
    arr = np.asarray(samples, dtype=float)
    out: dict[str, float | None] = {}
    for q in qs:
        out[f'p{q:g}'] = float(np.percentile(arr, q)) if arr.size else None
    out['max'] = float(arr.max()) if arr.size else None
    return out


def write_json(path: str | os.PathLike[str], data: dict[str, Any]) -> Path:
    """Write ``data`` as indented JSON (atomically: temp file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + '.tmp')
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=_json_default) + '\n')
    os.replace(tmp, path)
    return path


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    return str(value)


def _freeze_heap() -> None:
    """Move everything allocated at startup out of the garbage collector's reach.

    A full collection over the startup heap (numpy, scipy, rclpy) takes
    milliseconds -- a latency spike in realtime mode; the loop itself
    allocates only short-lived arrays.
    """
    import gc
    gc.collect()
    gc.freeze()


def run_node(make_node: Callable[[StopFlag], Any], args: Sequence[str] | None = None,
             name: str = 'node') -> int:
    """``main()`` body of a tankcar node: init, spin with :class:`LeanExecutor`, shut down.

    ``make_node(stop)`` returns a node with ``finished() -> bool`` and
    ``close() -> int`` (flush, write statistics, return the exit code) and
    optionally ``start()`` (called once before spinning, e.g. to wait for
    the graph). The node runs until it is finished or SIGINT/SIGTERM arrives.

    Args:
        make_node: node factory (called after ``rclpy.init``).
        args: command line (default ``sys.argv``; ROS arguments after ``--ros-args``).
        name: label of error messages.

    Returns:
        The exit code: 0, or 1 after an error (printed as one line on stderr).
    """
    import sys

    from tankcar_sim.rosenv import apply_discovery_default
    apply_discovery_default()
    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    stop = StopFlag()
    rclpy.init(args=list(args) if args is not None else None,
               signal_handler_options=SignalHandlerOptions.NO)
    stop.install()
    node = None
    code = 0
    executor = None
    try:
        node = make_node(stop)
        if hasattr(node, 'start'):
            node.start()
        _freeze_heap()
        executor = LeanExecutor()
        executor.add_node(node)
        executor.spin(until=node.finished, stop=stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (NodeError, ValueError, OSError, ParameterException) as exc:
        # ValueError covers the *Error classes of the cores (params, track, gains, ...);
        # ParameterException a ROS parameter of the wrong type
        print(f'{name}: error: {exc}', file=sys.stderr, flush=True)
        code = 1
    finally:
        stop.restore()
        for signum in (signal.SIGINT, signal.SIGTERM):  # do not cut the close short
            signal.signal(signum, signal.SIG_IGN)
        try:
            if node is not None:
                try:
                    code = max(code, int(node.close() or 0))
                except Exception as exc:  # noqa: BLE001 - report, keep shutting down
                    print(f'{name}: error while closing: {exc}', file=sys.stderr, flush=True)
                    code = max(code, 1)
                node.destroy_node()
            if executor is not None:
                executor.shutdown()
        finally:
            rclpy.try_shutdown()
            for signum in (signal.SIGINT, signal.SIGTERM):
                signal.signal(signum, signal.SIG_DFL)
    return code
