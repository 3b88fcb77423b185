#!/usr/bin/env python3
"""An actuator driver of one's own for the tankcar graph: rclpy and standard messages only.

This is what a hardware-in-the-loop rig replaces the ``actuator`` node with.
It imports nothing of tankcar: everything it does follows the contract in
docs/interfaces.md ("The actuator contract"), so it also shows that the
contract is complete. Here the "hardware" is the same jack model as the
project's (first-order lag, rate limit, force limit); on a rig
:meth:`ExternalActuator.apply` would send the command to the valves and
return the measured forces.

Run it against the graph (the runner starts every other node and prints the
environment and params file to use)::

    tankcar graph --external actuator --duration 5 --out runs/hil
    python examples/external_actuator.py --ros-args --params-file runs/hil/params/actuator.yaml

and check it with the conformance check (docs/interfaces.md)::

    tankcar conformance --driver "python examples/external_actuator.py"

Topics: subscribes ``/tankcar/state`` and ``/tankcar/jack_command``
(``sensor_msgs/JointState``), ``/tankcar/enable`` (``std_msgs/Bool``) and
``/tankcar/estop_reset`` (``std_msgs/Empty``); publishes
``/tankcar/jack_force`` (``sensor_msgs/JointState``: the jack names, effort
= applied force in N, position/velocity/frame_id empty, stamp = the state's)
and ``/diagnostics`` (``diagnostic_msgs/DiagnosticArray``).
"""
from __future__ import annotations

import json
import math
import signal
import struct
import sys
import time
from collections import deque
from typing import Any

import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Empty

#: The jacks, in this order on /tankcar/jack_command and /tankcar/jack_force.
JACK_NAMES = ('jack_bogie1_left', 'jack_bogie1_right', 'jack_bogie2_left', 'jack_bogie2_right')
#: Watchdog timeout (s) per mode when the parameter is 0.
DEFAULT_WATCHDOG = {'lockstep': 2.0, 'realtime': 0.05}
#: Graph QoS: reliable, volatile, keep-last 5000.
GRAPH_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000,
                       reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
OPERATOR_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
#: A command stamped more than this many steps past the newest state is refused.
MAX_LEAD = 100


class Jacks:
    """Four jacks: ``F = clip(clip(a F + b c, F -+ r dt), -+F_max)``, ``a = exp(-dt/tau)``, ``b = -expm1(-dt/tau)``."""

    def __init__(self, tau: float, rate_limit: float, force_limit: float, dt: float) -> None:
        self.a = math.exp(-dt / tau) if tau > 0 else 0.0
        self.b = -math.expm1(-dt / tau) if tau > 0 else 1.0
        self.step_limit = rate_limit * dt
        self.force_limit = force_limit
        self.force = [0.0] * len(JACK_NAMES)

    def step(self, command: list[float]) -> list[float]:
        """Advance one period with ``command`` (N) held; return the applied forces (N)."""
        out = []
        for prev, c in zip(self.force, command):
            f = self.a * prev + self.b * c
            f = min(max(f, prev - self.step_limit), prev + self.step_limit)
            out.append(min(max(f, -self.force_limit), self.force_limit))
        self.force = out
        return list(out)


def load_jacks(path: str, dt: float) -> Jacks:
    """Read the jack parameter file (``{time_constant, rate_limit, force_limit}: {value, unit}``)."""
    with open(path) as fh:
        data = yaml.safe_load(fh)
    units = {'time_constant': 's', 'rate_limit': 'N/s', 'force_limit': 'N'}
    values = {}
    for key, unit in units.items():
        entry = data[key]
        if entry.get('unit') != unit:
            raise ValueError(f'{path}: {key} unit must be {unit!r}, got {entry.get("unit")!r}')
        values[key] = float(entry['value'])
    return Jacks(values['time_constant'], values['rate_limit'], values['force_limit'], dt)


class ExternalActuator(Node):
    """Answer every state once: with its command, else with zero after the watchdog timeout."""

    def __init__(self) -> None:
        # no parameter services: WaitLoop serves only the subscriptions (the
        # parameters come from the params file at start)
        super().__init__('actuator', start_parameter_services=False, enable_rosout=False)
        p = {name: self.declare_parameter(name, default).value for name, default in (
            ('mode', 'lockstep'), ('step', 1e-3), ('jack_params_file', ''),
            ('watchdog_timeout', 0.0), ('wait_subscribers', 1), ('startup_timeout', 30.0),
            ('diagnostics_period', 1.0), ('stats_file', ''), ('enabled', True),
            ('enable_topic', '/tankcar/enable'), ('reset_topic', '/tankcar/estop_reset'))}
        if not p['jack_params_file']:
            raise ValueError('parameter jack_params_file is required (the runner passes it)')
        self.p = p
        self.dt_ns = round(p['step'] * 1e9)
        self.jacks = load_jacks(p['jack_params_file'], p['step'])
        self.timeout = p['watchdog_timeout'] or DEFAULT_WATCHDOG[p['mode']]
        self.enabled = bool(p['enabled'])
        self.latched = False
        self.engaged = False
        self.pending: deque[tuple[int, float]] = deque()  # (step, arrival): unanswered states
        self.engaged_states: deque[tuple[int, float]] = deque()  # answered by the watchdog
        self.newest_state = -1
        self.last_answered = -1
        self.held: tuple[int, list[float]] | None = None  # command refused while disabled
        self.counts = {'commands': 0, 'command_answers': 0, 'watchdog_answers': 0,
                       'disabled_answers': 0, 'superseded_states': 0, 'refused_commands': 0,
                       'clamped_commands': 0, 'refused_enables': 0, 'published': 0}
        self.events: list[dict[str, Any]] = []
        self.force_pub = self.create_publisher(JointState, '/tankcar/jack_force', GRAPH_QOS)
        self.diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', GRAPH_QOS)
        # raw (serialized) messages: a state's 22 joint names need not be decoded for
        # its stamp, and at 1 kHz the decoding would cost more than the rest
        self.create_subscription(JointState, '/tankcar/state', self.on_state, GRAPH_QOS, raw=True)
        self.create_subscription(JointState, '/tankcar/jack_command', self.on_command, GRAPH_QOS,
                                 raw=True)
        # the reset before the enable: ready subscriptions are taken in creation order, and an
        # operator's reset-then-enable can arrive together at a busy node
        if p['reset_topic']:
            self.create_subscription(Empty, p['reset_topic'], self.on_reset, OPERATOR_QOS)
        if p['enable_topic']:
            self.create_subscription(Bool, p['enable_topic'], self.on_enable, OPERATOR_QOS)
        self.next_diag = time.monotonic()
        self.get_logger().info(f'external actuator ready: {p["mode"]}, watchdog {self.timeout:g} s')

    # ------------------------------------------------------------ input
    def step_of(self, sec: int, nanosec: int) -> int | None:
        ns = sec * 1_000_000_000 + nanosec
        return ns // self.dt_ns if ns >= 0 and ns % self.dt_ns == 0 else None

    def on_state(self, data: bytes) -> None:
        # CDR: 4-byte encapsulation header, then header.stamp (int32 sec, uint32 nanosec)
        if len(data) < 12 or data[1] != 1:  # little-endian CDR only
            return
        k = self.step_of(*struct.unpack_from('<iI', data, 4))
        if k is None or k <= self.newest_state:
            return  # off the grid, repeated or backward: refused
        self.newest_state = k
        if k <= self.last_answered:
            return  # its command came first and answered it already
        now = time.monotonic()
        if self.engaged:
            # kept for one timeout: a command for one of these is from a live controller
            self.engaged_states.append((k, now))
            while self.engaged_states[0][1] < now - self.timeout:
                self.engaged_states.popleft()
        if self.engaged or not self.enabled:
            self.answer_zero(k)
        else:
            self.pending.append((k, now))

    def on_command(self, data: bytes) -> None:
        try:
            msg = deserialize_message(data, JointState)
        except Exception:  # noqa: BLE001 - garbage is refused like any bad command
            self.counts['refused_commands'] += 1
            return
        k = self.step_of(msg.header.stamp.sec, msg.header.stamp.nanosec)
        command = list(msg.effort)
        if (k is None or tuple(msg.name) != JACK_NAMES or len(command) != len(JACK_NAMES)
                or not all(math.isfinite(c) for c in command)
                or k > max(self.newest_state, self.last_answered) + MAX_LEAD):
            self.counts['refused_commands'] += 1
            return
        if not self.enabled:
            self.counts['refused_commands'] += 1
            if k > self.last_answered:
                self.held = (k, command)
            return
        if max(abs(c) for c in command) > self.jacks.force_limit:
            self.counts['clamped_commands'] += 1
        self.apply_command(k, command)

    def apply_command(self, k: int, command: list[float]) -> None:
        self.counts['commands'] += 1
        if self.engaged:
            now = time.monotonic()
            if k < self.last_answered and not any(
                    s == k and now - t <= self.timeout for s, t in self.engaged_states):
                return  # a backlog (its state came longer than the timeout ago): not live yet
            self.engaged = False
            self.engaged_states.clear()
            self.events.append({'event': 'released', 'step': k})
            self.status(0, 'commands resumed: control active')
        if k <= self.last_answered:
            return  # its state was answered already (watchdog)
        while self.pending and self.pending[0][0] < k:  # superseded by this newer command
            self.pending.popleft()
            self.counts['superseded_states'] += 1
        if self.pending and self.pending[0][0] == k:
            self.pending.popleft()
        self.publish(k, self.apply(command))
        self.counts['command_answers'] += 1

    def on_enable(self, msg: Bool) -> None:
        if not msg.data:
            self.latched = True
            if self.enabled:
                self.enabled = False
                self.events.append({'event': 'disabled', 'step': self.newest_state})
                self.held = None
                if self.pending:
                    self.answer_zero(self.pending[-1][0])
                self.status(1, 'DISABLED (e-stop): jacks ramping to zero')
        elif self.latched:
            self.counts['refused_enables'] += 1
            self.status(1, 'enable refused: e-stop latched, reset first')
        elif not self.enabled:
            self.enabled = True
            self.events.append({'event': 'enabled', 'step': self.newest_state})
            self.status(0, 'enabled: commands are applied again')
            held, self.held = self.held, None
            if held is not None and held[0] > self.last_answered:
                self.apply_command(*held)

    def on_reset(self, msg: Empty) -> None:
        if self.latched:
            self.latched = False
            self.events.append({'event': 'reset', 'step': self.newest_state})
            self.status(1, 'e-stop reset: still disabled until enabled')

    # ----------------------------------------------------------- output
    def apply(self, command: list[float]) -> list[float]:
        """Drive the jacks for one period; on a rig: send to the valves, return measured forces."""
        return self.jacks.step(command)

    def answer_zero(self, k: int) -> None:
        """Answer the newest unanswered state (through ``k``) with a zero command; older ones stay unanswered."""
        newest = max([k] + [s for s, _ in self.pending])
        self.counts['superseded_states'] += sum(1 for s, _ in self.pending if s < newest)
        self.pending.clear()
        if newest > self.last_answered:
            self.counts['disabled_answers' if not self.enabled else 'watchdog_answers'] += 1
            self.publish(newest, self.apply([0.0] * len(JACK_NAMES)))

    def publish(self, k: int, force: list[float]) -> None:
        msg = JointState()
        ns = k * self.dt_ns
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        msg.name = list(JACK_NAMES)
        msg.effort = force
        self.force_pub.publish(msg)
        self.last_answered = k
        self.counts['published'] += 1

    def status(self, level: int, message: str) -> None:
        array = DiagnosticArray()
        ns = max(self.last_answered, 0) * self.dt_ns
        array.header.stamp.sec, array.header.stamp.nanosec = divmod(ns, 1_000_000_000)
        values = {'watchdog_engaged': self.engaged, 'enabled': self.enabled,
                  'estop_latched': self.latched, 'last_step': self.last_answered,
                  'refused_commands': self.counts['refused_commands'],
                  'clamped_commands': self.counts['clamped_commands'],
                  'watchdog_answers': self.counts['watchdog_answers'],
                  **dict(zip(JACK_NAMES, self.jacks.force))}
        array.status = [DiagnosticStatus(
            level=bytes([level]), name='tankcar/actuator/watchdog', message=message,
            hardware_id=self.get_name(),
            values=[KeyValue(key=k, value=repr(v) if isinstance(v, float) else str(v))
                    for k, v in values.items()])]
        self.diag_pub.publish(array)

    # ------------------------------------------------------------- time
    def deadline(self) -> float:
        due = self.pending[0][1] + self.timeout if self.pending else math.inf
        return min(due, self.next_diag)

    def tick(self, now: float) -> None:
        """Engage the watchdog when the *oldest* unanswered state waited ``timeout``; periodic status."""
        if self.pending and now >= self.pending[0][1] + self.timeout:
            self.engaged = True
            self.events.append({'event': 'engaged', 'step': self.pending[0][0]})
            self.answer_zero(self.pending[-1][0])
            self.status(1, f'no valid command for {self.timeout:g} s: jacks ramping to zero')
        if now >= self.next_diag:
            self.next_diag = now + (self.p['diagnostics_period'] or math.inf)
            if not self.enabled:
                self.status(1, 'disabled (e-stop): passive')
            else:
                self.status(1 if self.engaged else 0,
                            'watchdog engaged: passive' if self.engaged else 'control active')

    def wait_for_subscribers(self) -> None:
        end = time.monotonic() + self.p['startup_timeout']
        while (self.force_pub.get_subscription_count() < self.p['wait_subscribers']
               and time.monotonic() < end):
            time.sleep(0.01)

    def write_stats(self) -> None:
        if self.p['stats_file']:
            with open(self.p['stats_file'], 'w') as fh:
                json.dump({'node': self.get_name(), 'mode': self.p['mode'],
                           'counts': {'published': {'/tankcar/jack_force': self.counts['published']},
                                      'refused_commands': self.counts['refused_commands']},
                           'core': self.counts, 'watchdog_events': self.events,
                           'enabled': self.enabled}, fh, indent=2)


class WaitLoop:
    """Wait on the node's subscriptions and call their callbacks: what ``rclpy.wait_for_message`` does.

    rclpy's ``SingleThreadedExecutor`` rebuilds its wait set and a task per
    callback in Python: 0.8 ms per callback measured on a loaded 2-core
    machine, too slow for a state and a command every millisecond. This
    loop keeps one wait set and drains each ready subscription (states
    before commands, the order they were created in).
    """

    def __init__(self, node: Node) -> None:
        self.subs = list(node.subscriptions)
        self.wait_set = _rclpy.WaitSet(len(self.subs), 0, 0, 0, 0, 0, node.context.handle)

    def spin_once(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for messages; dispatch every one that has arrived."""
        ws = self.wait_set
        ws.clear_entities()
        for sub in self.subs:
            ws.add_subscription(sub.handle)
        ws.wait(int(timeout * 1e9))
        ready = ws.get_ready_entities('subscription')
        for sub in self.subs:
            if sub.handle.pointer in ready:
                taken = sub.handle.take_message(sub.msg_type, sub.raw)
                while taken is not None:
                    sub.callback(taken[0])
                    taken = sub.handle.take_message(sub.msg_type, sub.raw)


def _stop_on_sigterm(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def main(args: list[str] | None = None) -> int:
    """Run the driver until SIGINT/SIGTERM; return the exit code."""
    rclpy.init(args=args)
    signal.signal(signal.SIGTERM, _stop_on_sigterm)
    node = None
    try:
        node = ExternalActuator()
        node.wait_for_subscribers()
        loop = WaitLoop(node)
        while rclpy.ok():
            loop.spin_once(min(max(0.0, node.deadline() - time.monotonic()), 0.1))
            node.tick(time.monotonic())
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (ValueError, OSError, KeyError) as exc:
        print(f'external_actuator: error: {exc}', file=sys.stderr, flush=True)
        return 1
    finally:
        if node is not None:
            node.write_stats()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
