"""The ``actuator`` node: the hardware boundary between controller and car.

Takes jack force commands on ``/tankcar/jack_command``, runs them through
the jack model :class:`tankcar_sim.simulation.actuator.JackActuator` (the same model
as the offline simulation) and publishes the applied forces on
``/tankcar/jack_force`` with the stamp of the command. A hardware driver
replaces exactly this node (same topics, same stamps).

One jack step per plant step: the node also subscribes to
``/tankcar/state`` so it knows which steps exist. Every state stamped t_k
is answered exactly once, normally by the command stamped t_k.

Watchdog: when no valid command answers a state within
``watchdog_timeout`` s (wall clock), the node answers that state itself
with a zero command -- the jack lag and rate limit ramp the forces to zero
(the passive car) -- and publishes a WARN status on ``/diagnostics``. While
engaged, every new state is answered at once with a zero command. The first
valid command disengages it (OK status) and control resumes. A command is
valid when its joint names are the jack names, every value is finite and
its stamp is on the step grid and at most 100 steps past the newest state;
invalid commands (and malformed, off-grid or backward state stamps) are
refused -- counted per kind, logged once per kind with the value -- and do
not feed the watchdog. A command beyond the force limit goes through the
jack model, which clamps the applied force (counted as
``clamped_commands``, logged once): the envelope holds whatever the
command source.

Enable / e-stop: ``std_msgs/Bool`` on ``enable_topic`` (``/tankcar/enable``).
False disables the jacks: every state is answered at once with a zero
command (the forces ramp to zero through the jack model), commands are
refused. The e-stop latches: True is refused until a ``std_msgs/Empty`` on
``reset_topic`` (``/tankcar/estop_reset``) resets it, and the reset enables
nothing by itself: True after the reset enables the jacks again. The
parameter ``enabled`` is the state at start: true in simulation (default),
**false for hardware** (enable explicitly once the machine is ready; not an
e-stop, so no reset is needed). See docs/safety.md.

Plant silence: no state for ``state_timeout`` s after the first one is
logged and reported on /diagnostics (``tankcar/actuator/plant``, WARN).

Run as ``ros2 run tankcar_sim actuator --ros-args -p mode:=realtime``.

Parameters
----------
mode : str
    ``lockstep`` or ``realtime`` (only the default watchdog timeout differs).
step : float
    Control period dt, s (default 1e-3; must equal the plant's).
jack_params_file : str
    Jack parameter YAML (default ``''`` = packaged ``config/actuator.yaml``).
watchdog_timeout : float
    Wall seconds without a valid command before the watchdog engages
    (0 = default: 0.05 s realtime, 2.0 s lockstep, where a slow but alive
    controller must never be overridden).
wait_subscribers, diagnostics_subscribers : int
    Subscriptions /tankcar/jack_force and /diagnostics must have before the
    first answer (defaults 1: the plant, and 0; +1 each for a recorder).
startup_timeout : float
    Seconds to wait for them (default 30; then a warning, and go on).
diagnostics_period : float
    Wall seconds between periodic status messages (default 1; 0 = only on changes).
stats_file : str
    Write counts and watchdog events as JSON at exit.
enabled : bool
    Jacks enabled at start (default true = simulation; false for hardware).
enable_topic : str
    ``std_msgs/Bool`` enable / e-stop topic (default ``/tankcar/enable``; ``''`` = none).
reset_topic : str
    ``std_msgs/Empty`` e-stop reset topic (default ``/tankcar/estop_reset``; ``''`` = none:
    then an e-stop holds until the node restarts).
state_timeout : float
    Wall seconds without a state before the plant is reported silent (default 1).
"""
from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from typing import Any

import numpy as np


from tankcar_sim.vehicle import layout
from tankcar_sim.nodes.common import (DIAGNOSTICS_TOPIC, ENABLE_TOPIC, JACK_COMMAND_TOPIC,
                                      JACK_FORCE_TOPIC, RESET_TOPIC, STATE_TOPIC, JointStateCodec, NodeError,
                                      StepClock, StopFlag, cpu_seconds, publish_diagnostic, run_node, wait_for_acks,
                                      wait_for_matches, write_json)

from tankcar_sim.cores.actuator import DEFAULT_WATCHDOG_TIMEOUT, ActuatorCore

__all__ = ['make_actuator_node', 'main']

def make_actuator_node(stop: StopFlag | None = None, *, node_name: str = 'actuator',
                       context: Any = None, parameter_overrides: Sequence[Any] | None = None) -> Any:
    """Create the actuator node (rclpy imported here).

    Args:
        stop: stop flag polled while waiting for subscribers.
        node_name: ROS node name.
        context: rclpy context.
        parameter_overrides: ``rclpy.parameter.Parameter`` list.

    Returns:
        The node.

    Raises:
        NodeError, ActuatorError: bad parameters.
    """
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Bool, Empty
    from diagnostic_msgs.msg import DiagnosticArray

    from tankcar_sim.simulation.actuator import JackActuator, load_jack_params
    from tankcar_sim.nodes.common import graph_qos

    class Actuator(Node):
        """ROS adapter of :class:`ActuatorCore` (see module docstring)."""

        def __init__(self) -> None:
            super().__init__(node_name, context=context,
                             parameter_overrides=list(parameter_overrides or []))
            p = {
                'mode': self.declare_parameter('mode', 'lockstep').value,
                'step': self.declare_parameter('step', 1e-3).value,
                'jack_params_file': self.declare_parameter('jack_params_file', '').value,
                'watchdog_timeout': self.declare_parameter('watchdog_timeout', 0.0).value,
                'wait_subscribers': self.declare_parameter('wait_subscribers', 1).value,
                'diagnostics_subscribers':
                    self.declare_parameter('diagnostics_subscribers', 0).value,
                'startup_timeout': self.declare_parameter('startup_timeout', 30.0).value,
                'diagnostics_period': self.declare_parameter('diagnostics_period', 1.0).value,
                'stats_file': self.declare_parameter('stats_file', '').value,
                'enabled': self.declare_parameter('enabled', True).value,
                'enable_topic': self.declare_parameter('enable_topic', ENABLE_TOPIC).value,
                'reset_topic': self.declare_parameter('reset_topic', RESET_TOPIC).value,
                'state_timeout': self.declare_parameter('state_timeout', 1.0).value,
            }
            if p['mode'] not in DEFAULT_WATCHDOG_TIMEOUT:
                raise NodeError(f'actuator parameter mode must be one of '
                                f'{tuple(DEFAULT_WATCHDOG_TIMEOUT)}, got {p["mode"]!r}')
            self.p = p
            self.stop = stop
            self.clock = StepClock(float(p['step']))
            jack_params = load_jack_params(p['jack_params_file'] or None)
            self.jack = JackActuator(jack_params, self.clock.dt, n=layout.N_JACKS)
            timeout = float(p['watchdog_timeout']) or DEFAULT_WATCHDOG_TIMEOUT[p['mode']]
            if not isinstance(p['enabled'], bool):
                raise NodeError(f'actuator parameter enabled must be true or false, got {p["enabled"]!r}')
            self.core = ActuatorCore(self.jack, timeout, dt=self.clock.dt, enabled=p['enabled'],
                                     state_timeout=float(p['state_timeout']))
            self.codec = JointStateCodec(layout.JACK_NAMES, ('effort',))
            qos = graph_qos()
            self.force_pub = self.create_publisher(JointState, JACK_FORCE_TOPIC, qos)
            self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, qos)
            self.state_sub = self.create_subscription(
                JointState, STATE_TOPIC, self.on_state, qos, raw=True)
            self.command_sub = self.create_subscription(
                JointState, JACK_COMMAND_TOPIC, self.on_command, qos, raw=True)
            # volatile reliable: matches latched (transient-local) and plain publishers
            enable_qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                                    reliability=ReliabilityPolicy.RELIABLE,
                                    durability=DurabilityPolicy.VOLATILE)
            # the reset before the enable: the executor takes ready subscriptions in creation
            # order, and `tankcar estop --reset --enable` sends the reset first (acknowledged
            # before the enable goes out), so a busy node that finds both queued takes them in
            # that order instead of refusing the enable as "enable while latched"
            self.reset_sub = (self.create_subscription(Empty, p['reset_topic'], self.on_reset,
                                                       enable_qos)
                              if p['reset_topic'] else None)
            self.enable_sub = (self.create_subscription(Bool, p['enable_topic'], self.on_enable,
                                                        enable_qos)
                               if p['enable_topic'] else None)
            self.counts = {'published': {JACK_FORCE_TOPIC: 0, DIAGNOSTICS_TOPIC: 0},
                           'received': {STATE_TOPIC: 0, JACK_COMMAND_TOPIC: 0, 'enable': 0, 'reset': 0},
                           'refused_commands': 0}
            period = float(p['diagnostics_period'])
            self.next_diag = time.monotonic() if period > 0 else math.inf
            self.get_logger().info(
                f'actuator ready: {p["mode"]}, dt = {self.clock.dt:g} s, jack tau = '
                f'{jack_params.time_constant:g} s, rate limit {jack_params.rate_limit:g} N/s, '
                f'force limit {jack_params.force_limit:g} N, watchdog {timeout:g} s, '
                + ('enabled' if p['enabled'] else
                   f'DISABLED until True on {p["enable_topic"] or "(no enable topic)"}'))

        def start(self) -> None:
            missing = wait_for_matches(self, [(self.force_pub, int(self.p['wait_subscribers'])),
                                              (self.diag_pub, int(self.p['diagnostics_subscribers']))],
                                       timeout=float(self.p['startup_timeout']), stop=self.stop)
            if missing:
                self.get_logger().warning(f'starting without all subscribers: {"; ".join(missing)}')

        def finished(self) -> bool:
            return False

        def close(self) -> int:
            wait_for_acks(self, (self.force_pub, self.diag_pub))
            if self.p['stats_file']:
                write_json(self.p['stats_file'], self.summary())
            return 0

        def summary(self) -> dict[str, Any]:
            return {'node': self.get_name(), 'mode': self.p['mode'], 'counts': self.counts,
                    'core': dict(self.core.counts), 'watchdog_events': list(self.core.events),
                    'watchdog_engaged': self.core.engaged, 'enabled': self.core.enabled,
                    'refused': self.core.refusals.summary(),
                    'input_events': list(self.core.input_events),
                    'jack_rejected_elements': self.jack.n_rejected, 'cpu_s': cpu_seconds()}

        # --------------------------------------------------------- receive
        def on_state(self, data: bytes) -> None:
            self.counts['received'][STATE_TOPIC] += 1
            was_silent = self.core.state_watch.silent
            self._publish(self.core.state_message(data, time.monotonic()))
            self._after_input(STATE_TOPIC)
            if was_silent and not self.core.state_watch.silent:
                self._input_events()

        def on_command(self, data: bytes) -> None:
            self.counts['received'][JACK_COMMAND_TOPIC] += 1
            was_engaged = self.core.engaged
            before = self.core.refusals.total
            self._publish(self.core.command_message(data, time.monotonic()))
            self.counts['refused_commands'] += self.core.refusals.total - before
            self._after_input(JACK_COMMAND_TOPIC)
            if was_engaged and not self.core.engaged:
                k = self.core.events[-1]['step']   # the releasing command's step
                self.get_logger().info(f'commands resumed at step {k} (newest state '
                                       f'{self.core.newest_state}): control active')
                self._status('OK', f'commands resumed on {JACK_COMMAND_TOPIC}: control active')

        def on_enable(self, msg: Any) -> None:
            self.counts['received']['enable'] += 1
            flag = bool(msg.data)
            if flag and self.core.latched:
                self.core.set_enabled(True, time.monotonic())  # counted and refused
                self._after_input(self.p['enable_topic'])
                self._status('WARN', f'enable refused on {self.p["enable_topic"]}: the e-stop is '
                                     f'latched; publish on {self.p["reset_topic"] or "(no reset topic)"} '
                                     f'first, then enable')
                return
            if flag == self.core.enabled:
                self.core.set_enabled(flag, time.monotonic())  # a repeated e-stop latches
                return
            self._publish(self.core.set_enabled(flag, time.monotonic()))
            if flag:
                message = f'enabled on {self.p["enable_topic"]}: commands are applied again'
                self.get_logger().info(message)
                self._status('OK', message)
            else:
                message = (f'DISABLED (e-stop) on {self.p["enable_topic"]}: commands ignored, '
                           f'jacks ramping to zero (passive car)')
                self.get_logger().warning(message)
                self._status('WARN', message)

        def on_reset(self, msg: Any) -> None:
            self.counts['received']['reset'] += 1
            if self.core.reset(time.monotonic()):
                message = (f'e-stop reset on {self.p["reset_topic"]}: jacks still disabled until '
                           f'True on {self.p["enable_topic"]}')
                self.get_logger().info(message)
                self._status('WARN', message)

        def _after_input(self, topic: str) -> None:
            for line in self.core.refusals.take_log():  # once per kind, with the value
                self.get_logger().error(f'refusing {topic} message ({line}); further ones of '
                                        f'this kind are only counted')

        def _input_events(self) -> None:
            for event in self.core.take_input_events():
                if event['event'] == 'state_silent':
                    # counted only while this node owes no answer (the plant does not
                    # wait for us); the ROS graph tells a dead plant from a waiting one,
                    # though a killed process leaves the graph only at its DDS lease
                    why = ('its publisher is still in the ROS graph: in lockstep it may wait '
                           'for another node, e.g. the track'
                           if self.count_publishers(STATE_TOPIC) else
                           f'no publisher left on {STATE_TOPIC}')
                    message = (f'no state on {STATE_TOPIC} for {event["silent_s"]:.2f} s after '
                               f'step {event["step"]}, which was answered (plant node stopped '
                               f'or silent; {why})')
                    self.get_logger().warning(message)
                    self._status('WARN', message, name='tankcar/actuator/plant')
                else:
                    message = f'states on {STATE_TOPIC} again from step {event["step"]}'
                    self.get_logger().info(message)
                    self._status('OK', message, name='tankcar/actuator/plant')

        def _publish(self, answers: list[tuple[int, np.ndarray]]) -> None:
            for k, force in answers:
                self.force_pub.publish(self.codec.encode(self.clock.stamp_ns(k), effort=force))
                self.counts['published'][JACK_FORCE_TOPIC] += 1

        # ------------------------------------------------------- deadlines
        def lean_deadline(self) -> float | None:
            d = self.core.deadline()
            return self.next_diag if d is None else min(d, self.next_diag)

        def lean_tick(self, now: float) -> None:
            was_engaged = self.core.engaged
            answers = self.core.poll(now)
            self._publish(answers)
            self._input_events()
            if self.core.engaged and not was_engaged:
                step = answers[0][0] if answers else -1
                message = (f'no valid command on {JACK_COMMAND_TOPIC} for '
                           f'{self.core.timeout:g} s (state step {step}): jacks ramping to '
                           f'zero (passive car)')
                self.get_logger().warning(message)
                self._status('WARN', message)
            if now >= self.next_diag:
                self.next_diag = now + float(self.p['diagnostics_period'])
                if not self.core.enabled:
                    self._status('WARN', 'disabled (e-stop): passive')
                else:
                    self._status('WARN' if self.core.engaged else 'OK',
                                 'watchdog engaged: passive' if self.core.engaged
                                 else 'control active')

        def _status(self, level: str, message: str, name: str = 'tankcar/actuator/watchdog') -> None:
            f = self.jack.force
            values = {'watchdog_engaged': self.core.engaged, 'enabled': self.core.enabled,
                      'estop_latched': self.core.latched,
                      'last_step': self.core.last_answered,
                      'refused_commands': self.counts['refused_commands'],
                      'clamped_commands': self.core.counts['clamped_commands'],
                      'watchdog_answers': self.core.counts['watchdog_answers'],
                      **{name: float(f[i]) for i, name in enumerate(layout.JACK_NAMES)}}
            stamp = self.clock.stamp_ns(max(self.core.last_answered, 0))
            publish_diagnostic(self.diag_pub, self, level, message, values, stamp_ns=stamp,
                               name=name)
            self.counts['published'][DIAGNOSTICS_TOPIC] += 1

    return Actuator()


def main(args: Sequence[str] | None = None) -> int:
    """Run the actuator node (``ros2 run tankcar_sim actuator``); return the exit code."""
    return run_node(make_actuator_node, args, name='actuator')


if __name__ == '__main__':
    sys.exit(main())
