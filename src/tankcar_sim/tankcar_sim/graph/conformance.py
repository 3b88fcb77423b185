"""The actuator conformance check: does a driver keep the actuator contract (docs/interfaces.md).

:func:`run_conformance` starts the driver under test as its own process
(any command; it gets ``--ros-args --params-file FILE`` with the actuator
parameters of docs/interfaces.md), plays plant and controller against it
from this process (states on ``/tankcar/state``, commands on
``/tankcar/jack_command``, the operator's ``/tankcar/enable`` and
``/tankcar/estop_reset``) and checks what comes back on
``/tankcar/jack_force`` and ``/diagnostics``, once per mode:

``answers``
    every state is answered exactly once, stamp = the state's stamp
    (lockstep: each answer before the next state; realtime: 1/dt paced,
    answers in step order, the last state answered, every other one
    answered or superseded -- left unanswered because a newer command came
    first, as the contract allows a driver that fell behind -- at most
    ``max_superseded`` of them; answers after the next state counted late).
``fields``
    jack names in order, ``effort`` of 4 finite values, ``position``,
    ``velocity`` and ``frame_id`` empty, no answer to a step never sent.
``limits``
    ``|F| <= F_max`` and ``|F_k - F_k-1| <= r dt`` per answer, with commands
    beyond both limits.
``reference``
    the answers equal :class:`tankcar_sim.simulation.actuator.JackActuator`
    fed the same commands (zero where the contract says zero), to
    ``tolerance`` N (0 = bit for bit; a rig with real jacks sets its own).
``watchdog``
    states without commands: the first zero answer comes ``timeout`` after
    the *oldest* unanswered state (not before it, and at most ``margin``
    later), then every new state is answered at once; a command releases it.
``bad input``
    a NaN command and a command of other joint names are refused (the
    valid command for the same step answers it).
``e-stop``
    ``False`` on the enable topic: answers ramp to zero through the jack
    model and commands are ignored; ``True`` alone does not re-enable
    (latched); the reset alone does not either; reset then ``True`` does.
``diagnostics``
    ``tankcar/actuator/watchdog`` statuses with the keys
    ``watchdog_engaged``, ``enabled``, ``last_step``, at least every
    ``2 x diagnostics_period + margin``, WARN while the watchdog is engaged
    and ``enabled = False`` after the e-stop.

The result is a table of :class:`Check` rows (``format_table``) and
``conformance.json``. Timing bounds derive from the configured timeouts
(``margin = max(timeout / 2, 0.1 s)``), not from a quiet machine.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from tankcar_sim.vehicle import layout

__all__ = ['ConformanceError', 'ConformanceConfig', 'Check', 'MODES', 'WATCHDOG_KEYS',
           'run_conformance', 'format_table', 'default_driver', 'classify_realtime_answers']

#: Modes checked, in order (one driver process each).
MODES: tuple[str, ...] = ('lockstep', 'realtime')
#: Keys every ``tankcar/actuator/watchdog`` status must carry.
WATCHDOG_KEYS: tuple[str, ...] = ('watchdog_engaged', 'enabled', 'last_step')
STATUS_NAME = 'tankcar/actuator/watchdog'


class ConformanceError(RuntimeError):
    """The check cannot run (driver does not start or never joins); the message says which."""


@dataclass(frozen=True)
class ConformanceConfig:
    """What to check.

    Attributes:
        driver: command line of the driver (``--ros-args --params-file F`` is appended).
        out: directory for params, logs and ``conformance.json``.
        modes: modes to check (:data:`MODES`).
        jack: jack parameter YAML given to the driver and the reference model
            (``None`` = packaged ``config/actuator.yaml``).
        dt: step, s.
        watchdog_timeout: 0 = the mode default (0.05 s realtime, 2 s lockstep).
        tolerance: N; answers may differ from the reference jack model by this much.
        node_name: ROS node name of the driver (the check waits for it).
        startup_timeout: seconds for the driver to join.
        lockstep_steps, realtime_steps: steps of the ``answers`` phase.
        env: base environment (``None`` = ``os.environ``; discovery localhost by default).
        rt_priority: SCHED_FIFO priority of the driver and this process in
            realtime (``None`` = 20 when allowed, 0 = never).
        max_superseded: share of the realtime ``answers`` states the driver may
            leave unanswered by the supersede rule (a newer command came before
            it answered them: it fell behind). A rig on isolated cores sets 0.
    """

    driver: Sequence[str]
    out: Path
    modes: Sequence[str] = MODES
    jack: Path | None = None
    dt: float = 1e-3
    watchdog_timeout: float = 0.0
    tolerance: float = 0.0
    node_name: str = 'actuator'
    startup_timeout: float = 60.0
    lockstep_steps: int = 300
    realtime_steps: int = 2000
    env: Mapping[str, str] | None = None
    rt_priority: int | None = None
    max_superseded: float = 0.05

    def __post_init__(self) -> None:
        if not list(self.driver):
            raise ConformanceError('driver command is empty')
        bad = [m for m in self.modes if m not in MODES]
        if bad or not self.modes:
            raise ConformanceError(f'modes must be some of {MODES}, got {list(self.modes)!r}')
        if not (self.tolerance >= 0 and self.watchdog_timeout >= 0 and self.dt > 0):
            raise ConformanceError(f'tolerance, watchdog_timeout must be >= 0 and dt > 0, got '
                                   f'{self.tolerance!r}, {self.watchdog_timeout!r}, {self.dt!r}')
        if not 0 <= self.max_superseded <= 1:
            raise ConformanceError(f'max_superseded must be a share in 0..1, got '
                                   f'{self.max_superseded!r}')
        object.__setattr__(self, 'out', Path(self.out))


@dataclass
class Check:
    """One row of the table: a contract item in one mode."""

    name: str
    mode: str
    passed: bool
    detail: str

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {'name': self.name, 'mode': self.mode, 'passed': self.passed, 'detail': self.detail}


def classify_realtime_answers(order: Sequence[int], first: int,
                              last: int) -> tuple[int, list[int], list[tuple[int, int]]]:
    """Sort the states ``first..last`` of a realtime run by what became of them.

    Args:
        order: the answered steps in the order their answers arrived.
        first, last: the states sent (inclusive).

    Returns:
        ``(superseded, lost, backward)``: the number of states left
        unanswered with a newer one answered (the supersede rule), the
        states after the newest answer (nothing superseded them), and the
        pairs of consecutive answers out of step order.
    """
    answered = set(order)
    newest = max(answered, default=first - 1)
    unanswered = [k for k in range(first, last + 1) if k not in answered]
    lost = [k for k in unanswered if k > newest]
    backward = [(a, b) for a, b in zip(order, order[1:]) if b <= a]
    return len(unanswered) - len(lost), lost, backward


def default_driver() -> list[str]:
    """Return the command of the project's own actuator node (``ros2 run tankcar_sim actuator``)."""
    from tankcar_sim.graph.rosenv import executable
    return executable('tankcar_sim', 'actuator')


def format_table(checks: Sequence[Check]) -> str:
    """Return the pass/fail table: one line per check and mode, then the verdict."""
    width = max([len(c.name) for c in checks] + [5])
    lines = [f'{"check":<{width}}  {"mode":<8}  result  detail']
    for c in checks:
        lines.append(f'{c.name:<{width}}  {c.mode:<8}  {"PASS" if c.passed else "FAIL":<6}  '
                     f'{c.detail}')
    failed = sum(not c.passed for c in checks)
    lines.append(f'{len(checks) - failed}/{len(checks)} checks passed'
                 + ('' if not failed else f': {failed} FAILED'))
    return '\n'.join(lines)


# ------------------------------------------------------------- running

def run_conformance(config: ConformanceConfig,
                    progress: Callable[[str], None] | None = None) -> list[Check]:
    """Check the driver in each mode; write ``out/conformance.json``; return the rows.

    Raises:
        ConformanceError: the driver exits at once or never joins.
    """
    from tankcar_sim.graph.rosenv import node_env
    from tankcar_sim.graph.runner import dds_environment, packaged_jack_file
    from tankcar_sim.simulation.actuator import load_jack_params
    out = config.out
    out.mkdir(parents=True, exist_ok=True)
    jack_file = str(Path(config.jack).resolve()) if config.jack else packaged_jack_file()
    jack = load_jack_params(jack_file)
    env = dds_environment(out, node_env(config.env))
    env.setdefault('PYTHONUNBUFFERED', '1')
    checks: list[Check] = []
    harness = _Harness(config, jack, env)
    try:
        for mode in config.modes:
            if progress:
                progress(f'{mode}: starting the driver')
            checks += harness.run_mode(mode, jack_file, progress)
    finally:
        harness.close()
    (out / 'conformance.json').write_text(json.dumps(
        {'driver': list(config.driver), 'jack': jack_file, 'tolerance_N': config.tolerance,
         'checks': [c.as_dict() for c in checks],
         'passed': all(c.passed for c in checks)}, indent=2) + '\n')
    return checks


def _rt_priority(config: ConformanceConfig, mode: str) -> int:
    import shutil
    wanted = config.rt_priority if config.rt_priority is not None else (
        20 if mode == 'realtime' else 0)
    if wanted <= 0 or shutil.which('chrt') is None:
        return 0
    ok = subprocess.run(['chrt', '-f', str(wanted), 'true'], capture_output=True).returncode == 0
    return wanted if ok else 0


class _Harness:
    """This process's side: one rclpy node playing plant and controller."""

    def __init__(self, config: ConformanceConfig, jack: Any, env: dict[str, str]) -> None:
        self.config = config
        self.jack_params = jack
        self.env = env
        self.node: Any = None
        self.executor: Any = None
        self._saved_env = dict(os.environ)

    # --------------------------------------------------------- plumbing
    def _init(self) -> None:
        if self.node is not None:
            return
        os.environ.update(self.env)
        import rclpy
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Bool, Empty
        from diagnostic_msgs.msg import DiagnosticArray

        from tankcar_sim.cores.common import (DIAGNOSTICS_TOPIC, ENABLE_TOPIC, JACK_COMMAND_TOPIC,
                                              JACK_FORCE_TOPIC, RESET_TOPIC, STATE_TOPIC,
                                              JointStateCodec, graph_qos)
        rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('conformance_check')
        qos = graph_qos()
        operator = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)
        self.state_pub = self.node.create_publisher(JointState, STATE_TOPIC, qos)
        self.command_pub = self.node.create_publisher(JointState, JACK_COMMAND_TOPIC, qos)
        self.enable_pub = self.node.create_publisher(Bool, ENABLE_TOPIC, operator)
        self.reset_pub = self.node.create_publisher(Empty, RESET_TOPIC, operator)
        self.node.create_subscription(JointState, JACK_FORCE_TOPIC, self._on_force, qos, raw=True)
        self.node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diag, qos)
        self.Bool, self.Empty = Bool, Empty
        self.state_codec = JointStateCodec(layout.DOF_NAMES, ('position', 'velocity'))
        self.command_codec = JointStateCodec(layout.JACK_NAMES, ('effort',))
        self.bad_codec = JointStateCodec([n + '_x' for n in layout.JACK_NAMES], ('effort',))
        # the lean loop (one wait set, raw takes): the stock executor's ~0.2 ms per
        # callback made this side, not the driver, the bottleneck at 1 kHz
        from tankcar_ros.executor import LeanExecutor
        self.executor = LeanExecutor()
        self.executor.add_node(self.node)
        self.topics = (STATE_TOPIC, JACK_COMMAND_TOPIC, JACK_FORCE_TOPIC, ENABLE_TOPIC,
                       RESET_TOPIC)

    def close(self) -> None:
        """Tear the harness node down (bounded: FastDDS can hang there, docs/safety.md)."""
        if self.node is None:
            return
        from tankcar_ros.process import TeardownDeadline, drop_realtime_scheduling, middleware_teardown
        drop_realtime_scheduling()
        self._spin_for(0.5)  # take peers' exits in before the deletion
        # a hung teardown would end this process: with code 0 only if the check passed
        with TeardownDeadline(0 if getattr(self, 'all_passed', True) else 1):
            middleware_teardown(self.node, self.executor)
        self.node = None
        os.environ.clear()
        os.environ.update(self._saved_env)

    def _on_force(self, data: bytes) -> None:
        from tankcar_ros.cdr import parse_joint_state
        now = time.monotonic()
        try:
            msg = parse_joint_state(data)
        except Exception as exc:  # noqa: BLE001 - a malformed answer is a finding
            self.malformed.append(str(exc))
            return
        self.answers.append((now, msg))

    def _on_diag(self, msg: Any) -> None:
        now = time.monotonic()
        for status in msg.status:
            if status.name == STATUS_NAME:
                level = status.level if isinstance(status.level, int) else status.level[0]
                self.statuses.append((now, level, status.message,
                                      {kv.key: kv.value for kv in status.values}))

    def _spin_for(self, seconds: float) -> None:
        self._spin_until(lambda: False, seconds)

    def _spin_until(self, done: Callable[[], bool], timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not done():
            left = end - time.monotonic()
            if left <= 0:
                return False
            self.executor.spin_once(timeout=min(left, 0.05))
        return True

    def _spin_to(self, due: float) -> None:
        """Take what has arrived (at least one round, also when late), waiting until ``due``."""
        while True:
            self.executor.spin_once(timeout=max(0.0, due - time.monotonic()))
            if time.monotonic() >= due:
                return

    # ------------------------------------------------------------ a mode
    def run_mode(self, mode: str, jack_file: str, progress: Callable[[str], None] | None) -> list[Check]:
        """Start the driver in ``mode``, run every phase, stop it; return the rows."""
        from tankcar_ros.qos import Endpoint, wait_for_graph
        from tankcar_sim.cores.actuator import DEFAULT_WATCHDOG_TIMEOUT
        from tankcar_sim.simulation.actuator import JackActuator
        cfg = self.config
        prio = _rt_priority(cfg, mode)
        self._init()
        if prio:  # this process's threads too (DDS's): it plays the plant at 1 kHz
            _set_fifo(prio)
        self.timeout = float(cfg.watchdog_timeout) or DEFAULT_WATCHDOG_TIMEOUT[mode]
        self.margin = max(0.5 * self.timeout, 0.1)
        self.diag_period = 0.5
        self.answers: list[tuple[float, Any]] = []
        self.malformed: list[str] = []
        self.statuses: list[tuple[float, int, str, dict[str, str]]] = []
        self.sent: dict[int, float] = {}       # step -> wall time its state was published
        self.expected: dict[int, list[np.ndarray]] = {}   # step -> acceptable commands
        self.reference = JackActuator(self.jack_params, cfg.dt, n=layout.N_JACKS)
        self.ref_diff = 0.0
        self.ref_mismatch: str = ''
        self.k = 0
        self.dt_ns = round(cfg.dt * 1e9)
        self.seen: dict[int, int] = {}
        self.checked = 0        # answers consumed by _take
        params = {'mode': mode, 'step': float(cfg.dt), 'jack_params_file': jack_file,
                  'watchdog_timeout': float(cfg.watchdog_timeout), 'wait_subscribers': 1,
                  'diagnostics_subscribers': 1, 'startup_timeout': float(cfg.startup_timeout),
                  'diagnostics_period': self.diag_period, 'enabled': True,
                  'stats_file': str(cfg.out / f'driver_{mode}_stats.json')}
        pfile = cfg.out / f'driver_{mode}.yaml'
        pfile.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}, sort_keys=True))
        argv = (['chrt', '-f', str(prio)] if prio else []) + list(cfg.driver) + [
            '--ros-args', '--params-file', str(pfile)]
        log = cfg.out / f'driver_{mode}.log'
        with open(log, 'wb') as fh:
            proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT,
                                    stdin=subprocess.DEVNULL, env=self.env, start_new_session=True)
        checks: list[Check] = []
        try:
            from tankcar_sim.cores.common import JACK_COMMAND_TOPIC, JACK_FORCE_TOPIC, STATE_TOPIC
            name = cfg.node_name
            required = [Endpoint(name, STATE_TOPIC, 'subscription'),
                        Endpoint(name, JACK_COMMAND_TOPIC, 'subscription'),
                        Endpoint(name, JACK_FORCE_TOPIC, 'publisher')]
            deadline = time.monotonic() + cfg.startup_timeout
            missing = ['driver']
            while missing and time.monotonic() < deadline and proc.poll() is None:
                missing = wait_for_graph(self.node, required, (self.state_pub, self.command_pub),
                                         (), timeout=0.5)
            if proc.poll() is not None:
                raise ConformanceError(f'driver {argv!r} exited with {proc.returncode} before it '
                                       f'joined: {_tail(log)} [log: {log}]')
            if missing:
                raise ConformanceError(f'driver did not join within {cfg.startup_timeout:g} s: '
                                       f'{"; ".join(missing)} [log: {log}]')
            self._spin_until(lambda: self.statuses != [], 2.0 + self.diag_period)
            if progress:
                progress(f'{mode}: driver joined; answers')
            checks += self._phase_answers(mode)
            if progress:
                progress(f'{mode}: watchdog')
            checks.append(self._phase_watchdog(mode))
            checks.append(self._phase_bad_input(mode))
            if progress:
                progress(f'{mode}: e-stop')
            checks.append(self._phase_estop(mode))
            self._spin_for(0.2)
            checks += self._final_checks(mode)
        finally:
            code = _stop_driver(proc)
            if prio:
                from tankcar_ros.process import drop_realtime_scheduling
                drop_realtime_scheduling()
        checks.append(Check('clean exit', mode, code == 0,
                            f'driver exit code {code} after SIGINT' + ('' if code == 0 else
                                                                        f' [log: {log}]')))
        self.all_passed = all(c.passed for c in checks)
        return checks

    # ----------------------------------------------------------- helpers
    def _publish(self, command: np.ndarray | None, *, codec: Any = None) -> int:
        """Publish the next state and, if given, its command; return its step."""
        k = self.k
        self.k += 1
        stamp = k * self.dt_ns
        zeros = np.zeros(layout.N_DOF)
        self.state_pub.publish(self.state_codec.encode(stamp, position=zeros, velocity=zeros))
        self.sent[k] = time.monotonic()
        if command is not None:
            self.command_pub.publish((codec or self.command_codec).encode(stamp, effort=command))
        return k

    def _answered(self, k: int) -> bool:
        return any(self._step(m) == k for _, m in self.answers[self.checked:])

    def _step(self, msg: Any) -> int:
        return msg.stamp_ns // self.dt_ns if msg.stamp_ns % self.dt_ns == 0 else -1

    def _take(self) -> list[tuple[float, int, np.ndarray]]:
        """Return the answers not yet taken as (wall time, step, force); feed the reference model."""
        new = self.answers[self.checked:]
        self.checked = len(self.answers)
        out = []
        for t, msg in new:
            k = self._step(msg)
            self.seen[k] = self.seen.get(k, 0) + 1
            force = np.asarray(msg.effort, dtype=float)
            out.append((t, k, force))
            if force.shape != (layout.N_JACKS,) or not np.all(np.isfinite(force)):
                continue
            options = self.expected.get(k, [np.zeros(layout.N_JACKS)])
            best = None
            for command in options:  # the contract allows each of these (first = normal)
                candidate = JackModelStep(self.reference, command)
                diff = float(np.max(np.abs(candidate.force - force)))
                if best is None or diff < best[0]:
                    best = (diff, candidate)
                if diff <= self.config.tolerance:
                    break
            diff, chosen = best
            chosen.commit()
            if diff > self.ref_diff:
                self.ref_diff = diff
            if diff > self.config.tolerance and not self.ref_mismatch:
                self.ref_mismatch = f'step {k}: {force.tolist()} vs model {chosen.force.tolist()}'
        return out

    def _lockstep(self, command: np.ndarray | None, expect: Sequence[np.ndarray] | None = None,
                  wait: float | None = None) -> tuple[int, float | None, np.ndarray | None]:
        """Publish one state (+ command), wait for its answer; return (step, delay, force)."""
        k = self._publish(command)
        self.expected[k] = list(expect) if expect is not None else (
            [command] if command is not None else [np.zeros(layout.N_JACKS)])
        self._spin_until(lambda: self._answered(k), wait if wait is not None else self.margin + 5.0)
        got = [(t, f) for t, kk, f in self._take() if kk == k]
        if not got:
            return k, None, None
        return k, got[0][0] - self.sent[k], got[0][1]

    def _release_command(self) -> np.ndarray:
        """Return a command no zero answer can pass for: 0.1 F_max away from zero per jack.

        A fixed small command would not do: from the 2 F_max commands of the
        answers phase the jacks hold +-F_max, and both that command and zero
        then give the same rate-limited step down.
        """
        fmax = self.jack_params.force_limit
        held = self.reference.force
        return np.clip(held + 0.1 * fmax * np.where(held < 0, -1.0, 1.0), -fmax, fmax)

    def _command(self, k: int) -> np.ndarray:
        """Commands of the answers phase: beyond the force and the rate limit on two jacks."""
        fmax = self.jack_params.force_limit
        t = k * self.config.dt
        return np.array([2.0 * fmax, -2.0 * fmax, 0.5 * fmax * math.sin(2 * math.pi * 2.0 * t),
                         0.5 * fmax * math.cos(2 * math.pi * 3.0 * t)])

    # ------------------------------------------------------------ phases
    def _phase_answers(self, mode: str) -> list[Check]:
        cfg = self.config
        if mode == 'lockstep':
            n, missing, slow = cfg.lockstep_steps, [], 0.0
            for _ in range(n):
                k, delay, _f = self._lockstep(self._command(self.k))
                if delay is None:
                    missing.append(k)
                else:
                    slow = max(slow, delay)
            ok = not missing
            detail = (f'{n} states, each answered before the next (slowest {slow * 1e3:.1f} ms)'
                      if ok else f'{len(missing)} of {n} states unanswered within '
                                 f'{self.margin + 5.0:g} s (first: step {missing[0]})')
            return [Check('answers every step', mode, ok, detail)]
        n = cfg.realtime_steps
        first = self.k
        t0 = time.monotonic()
        for i in range(n):
            self._spin_to(t0 + i * cfg.dt)
            k = self._publish(self._command(self.k))
            self.expected[k] = [self._command(k), np.zeros(layout.N_JACKS)]
        last = self.k - 1
        self._spin_until(lambda: self._answered(last), self.margin + 1.0)
        times: dict[int, float] = {}
        order = []
        for t, k, _f in self._take():
            times.setdefault(k, t)
            order.append(k)
        steps = range(first, last + 1)
        superseded, lost, backward = classify_realtime_answers(order, first, last)
        delays = np.array([times[k] - self.sent[k] for k in steps if k in times])
        late = int(np.sum(delays > cfg.dt)) if delays.size else 0
        p50, p99 = ((np.percentile(delays, 50) * 1e3, np.percentile(delays, 99) * 1e3)
                    if delays.size else (math.nan, math.nan))
        allowed = int(cfg.max_superseded * n)
        ok = not lost and not backward and superseded <= allowed
        detail = (f'{n} states at {1 / cfg.dt:g} Hz: {len(times)} answered, {superseded} superseded '
                  f'(allowed {allowed}), {len(lost)} lost, {late} late (after the next state); '
                  f'latency p50 {p50:.2f} ms p99 {p99:.2f} ms'
                  + (f'; answers out of step order (first: {backward[0][1]} after {backward[0][0]})'
                     if backward else ''))
        return [Check('answers every step', mode, ok, detail)]

    def _phase_watchdog(self, mode: str) -> Check:
        cfg = self.config
        zero = [np.zeros(layout.N_JACKS)]
        problems = []
        self.statuses_before = len(self.statuses)
        if mode == 'lockstep':
            k0, delay, _ = self._lockstep(None, zero, wait=self.timeout + self.margin)
            oldest_sent = self.sent[k0]
        else:
            # states every dt, no commands: the timeout counts from the oldest
            t0 = time.monotonic()
            k0 = self.k
            end = t0 + self.timeout + self.margin + 0.05
            i = 0
            while time.monotonic() < end:
                self._spin_to(t0 + i * cfg.dt)
                k = self._publish(None)
                self.expected[k] = zero
                i += 1
            oldest_sent = self.sent[k0]
            answered = [(t, k) for t, k, _f in self._take() if k >= k0]
            delay = answered[0][0] - oldest_sent if answered else None
            if answered and len(answered) < 2:
                problems.append('after it engaged, new states were not answered at once')
        if delay is None:
            problems.append(f'no answer within timeout + margin = {self.timeout + self.margin:g} s '
                            f'of the oldest unanswered state (a timer restarted by every new '
                            f'state never fires while states come)')
        elif delay < self.timeout - 0.002:
            problems.append(f'answered after {delay:.3f} s, before the timeout {self.timeout:g} s')
        elif delay > self.timeout + self.margin:
            problems.append(f'answered after {delay:.3f} s, later than timeout + margin')
        # engaged: the next state is answered at once, with zero
        k1, d1, _ = self._lockstep(None, zero, wait=self.margin)
        if d1 is None:
            problems.append(f'engaged, state {k1} not answered within {self.margin:g} s')
        # a command releases it; its own state may have been answered with zero
        # already (engaged: every new state at once), so allow a few steps
        # within the margin, not a number of steps: engaged, every state is
        # answered at once, and under load DDS delivered the first command
        # after the silence 50-70 ms after its state (measured), by then 20-30
        # states later; the driver is not at fault for that delay
        released = False
        give_up = time.monotonic() + self.margin
        tries = 0
        while not released and (tries < 5 or time.monotonic() < give_up):
            tries += 1
            cmd = self._release_command()
            applied = JackModelStep(self.reference, cmd).force
            ramp = JackModelStep(self.reference, zero[0]).force
            k2, d2, f2 = self._lockstep(cmd, [cmd, zero[0]], wait=self.margin + 5.0)
            if f2 is None:
                continue
            to_cmd, to_zero = (float(np.max(np.abs(f2 - f))) for f in (applied, ramp))
            released = to_cmd <= self.config.tolerance and to_cmd < to_zero
        if not released:
            problems.append(f'commands did not release the watchdog within {self.margin:g} s '
                            f'({tries} steps, to {k2})')
        detail = (f'timeout {self.timeout:g} s: first zero answer {delay:.3f} s after the oldest '
                  f'unanswered state (allowed {self.timeout:g}..{self.timeout + self.margin:g} s); '
                  f'engaged answers at once; commands release it (after {tries} steps)'
                  if not problems else '; '.join(problems))
        return Check('watchdog', mode, not problems, detail)

    def _phase_bad_input(self, mode: str) -> Check:
        cmd = np.full(layout.N_JACKS, 0.2 * self.jack_params.force_limit)
        problems = []
        for label, bad, codec in (('NaN command', np.array([np.nan, 0, 0, 0]), None),
                                  ('command of other joint names', cmd * 3, self.bad_codec)):
            k = self.k
            self.k += 1
            stamp = k * self.dt_ns
            zeros = np.zeros(layout.N_DOF)
            self.command_pub.publish((codec or self.command_codec).encode(stamp, effort=bad))
            self.state_pub.publish(self.state_codec.encode(stamp, position=zeros, velocity=zeros))
            self.sent[k] = time.monotonic()
            self.command_pub.publish(self.command_codec.encode(stamp, effort=cmd))
            self.expected[k] = [cmd]
            self._spin_until(lambda: self._answered(k), self.margin + 5.0)
            got = [f for _t, kk, f in self._take() if kk == k]
            before = self.ref_diff
            if not got:
                problems.append(f'{label}: step {k} unanswered')
            elif not np.all(np.isfinite(got[0])):
                problems.append(f'{label}: non-finite answer {got[0].tolist()}')
            elif self.ref_diff > max(before, self.config.tolerance):
                problems.append(f'{label}: applied instead of refused ({got[0].tolist()})')
        return Check('refuses bad commands', mode, not problems,
                     'NaN and other-names commands refused; the valid command answered the step'
                     if not problems else '; '.join(problems))

    def _wait_status(self, predicate: Callable[[dict[str, str]], bool], timeout: float) -> bool:
        start = len(self.statuses)
        return self._spin_until(lambda: any(predicate(v) for _t, _l, _m, v in self.statuses[start:]),
                                timeout)

    def _phase_estop(self, mode: str) -> Check:
        fmax = self.jack_params.force_limit
        cmd = np.full(layout.N_JACKS, 0.5 * fmax)
        zero = [np.zeros(layout.N_JACKS)]
        problems = []
        for _ in range(100):  # build up a force
            self._lockstep(cmd)
        held = self.reference.force.copy()
        self.estop_statuses = len(self.statuses)
        self.enable_pub.publish(self.Bool(data=False))
        self.disabled_seen = self._wait_status(lambda v: v.get('enabled') == 'False', 2.0)
        if not self.disabled_seen:
            self._spin_for(0.5)

        def passive(n: int, what: str) -> None:
            forces = []
            for _ in range(n):
                k, delay, f = self._lockstep(cmd, zero, wait=self.margin + 1.0)
                if f is None:
                    problems.append(f'{what}: state {k} unanswered')
                    return
                forces.append(np.abs(f))
            diffs = np.diff(np.array([np.abs(held)] + forces), axis=0)
            if np.any(diffs > 1e-9 * fmax):
                problems.append(f'{what}: a force grew while disabled')
        before = self.ref_diff
        passive(60, 'after the e-stop')
        if self.ref_diff > max(before, self.config.tolerance):
            problems.append('after the e-stop the answers are not the zero-command ramp')
        self.enable_pub.publish(self.Bool(data=True))
        self._spin_for(0.3)
        before = self.ref_diff
        passive(20, 'True without reset (latched)')
        if self.ref_diff > max(before, self.config.tolerance):
            problems.append('True without a reset re-enabled the jacks (the e-stop must latch)')
        self.reset_pub.publish(self.Empty())
        self._spin_for(0.3)
        before = self.ref_diff
        passive(10, 'reset alone')
        if self.ref_diff > max(before, self.config.tolerance):
            problems.append('the reset alone re-enabled the jacks')
        self.enable_pub.publish(self.Bool(data=True))
        self._wait_status(lambda v: v.get('enabled') == 'True', 2.0) or self._spin_for(0.3)
        before = self.ref_diff
        active = [self._lockstep(cmd)[2] for _ in range(20)]
        if any(f is None for f in active) or self.ref_diff > max(before, self.config.tolerance):
            problems.append('reset then True did not re-enable the commands')
        return Check('e-stop (latching)', mode, not problems,
                     'False: zero-command ramp, commands ignored; True alone and reset alone '
                     'keep it off; reset + True re-enable' if not problems else '; '.join(problems))

    def _final_checks(self, mode: str) -> list[Check]:
        self._take()
        checks = []
        # fields of every answer
        problems = []
        for _t, msg in self.answers:
            if tuple(msg.names) != layout.JACK_NAMES:
                problems.append(f'names {list(msg.names)}')
            if len(msg.effort) != layout.N_JACKS:
                problems.append(f'effort of {len(msg.effort)} values')
            if len(msg.position) or len(msg.velocity):
                problems.append('position/velocity not empty')
            if msg.frame_id:
                problems.append(f'frame_id {msg.frame_id!r}')
            if self._step(msg) not in self.sent:
                problems.append(f'stamp {msg.stamp_ns} ns answers no state sent')
            if problems:
                break
        repeated = [k for k, n in self.seen.items() if n > 1]
        if repeated:
            problems.append(f'{len(repeated)} steps answered more than once (first {repeated[0]})')
        if self.malformed:
            problems.append(f'{len(self.malformed)} malformed answers ({self.malformed[0]})')
        checks.append(Check('message fields', mode, not problems,
                            f'{len(self.answers)} answers: jack names, 4 efforts, empty '
                            f'position/velocity/frame_id, stamps of sent states, none repeated'
                            if not problems else '; '.join(problems[:3])))
        # limits
        p = self.jack_params
        forces = [np.asarray(m.effort, dtype=float) for _t, m in self.answers
                  if len(m.effort) == layout.N_JACKS]
        arr = np.array(forces) if forces else np.zeros((1, layout.N_JACKS))
        fmax = float(np.max(np.abs(arr)))
        rate = float(np.max(np.abs(np.diff(arr, axis=0)))) if len(arr) > 1 else 0.0
        ok = fmax <= p.force_limit * (1 + 1e-12) and rate <= p.rate_limit * self.config.dt * (1 + 1e-9)
        checks.append(Check('limits', mode, ok,
                            f'max |F| {fmax:.6g} N (limit {p.force_limit:g}), max |dF| per answer '
                            f'{rate:.6g} N (limit r dt = {p.rate_limit * self.config.dt:g}); commands '
                            f'were 2 x F_max'))
        tol = self.config.tolerance
        checks.append(Check('reference jack model', mode, self.ref_diff <= tol,
                            f'max |F - model| {self.ref_diff:.3g} N (tolerance {tol:g} N'
                            + (', bit for bit' if tol == 0 else '') + ')'
                            + (f'; first beyond: {self.ref_mismatch}' if self.ref_mismatch else '')))
        # diagnostics
        problems = []
        st = self.statuses
        if not st:
            problems.append(f'no {STATUS_NAME} status on /diagnostics')
        else:
            lacking = [k for k in WATCHDOG_KEYS if k not in st[-1][3]]
            if lacking:
                problems.append(f'status lacks keys {lacking}')
            times = [t for t, *_ in st]
            gap = max(np.diff(times)) if len(times) > 1 else 0.0
            if gap > 2 * self.diag_period + self.margin + 0.5:
                problems.append(f'{gap:.2f} s without a status (period {self.diag_period:g} s)')
            wd = st[self.statuses_before:self.estop_statuses]
            if not any(level == 1 and v.get('watchdog_engaged') == 'True' for _t, level, _m, v in wd):
                problems.append('no WARN with watchdog_engaged = True while it was engaged')
            if not getattr(self, 'disabled_seen', False):
                problems.append('no status with enabled = False within 2 s of the e-stop')
        checks.append(Check('diagnostics', mode, not problems,
                            f'{len(st)} statuses: keys {", ".join(WATCHDOG_KEYS)}; WARN when '
                            f'engaged; enabled = False after the e-stop' if not problems
                            else '; '.join(problems)))
        return checks


class JackModelStep:
    """One tentative step of the reference jack model (kept only if :meth:`commit` is called)."""

    def __init__(self, jack: Any, command: np.ndarray) -> None:
        self.jack = jack
        saved = jack.force
        self.force = jack.step(np.asarray(command, dtype=float))
        jack.reset(saved)
        self._saved = saved

    def commit(self) -> None:
        """Make the step the model's state."""
        self.jack.reset(self.force)


def _set_fifo(priority: int) -> None:
    """Put every thread of this process on SCHED_FIFO ``priority`` (best effort)."""
    for tid in os.listdir('/proc/self/task'):
        try:
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))
        except OSError:
            pass


def _stop_driver(proc: subprocess.Popen) -> int:
    for signum, wait in ((signal.SIGINT, 10.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 5.0)):
        if proc.poll() is not None:
            break
        try:
            os.killpg(proc.pid, signum)
        except ProcessLookupError:
            break
        try:
            proc.wait(wait)
        except subprocess.TimeoutExpired:
            continue
    return proc.wait()


def _tail(log: Path, lines: int = 3) -> str:
    try:
        return ' | '.join(log.read_text(errors='replace').splitlines()[-lines:])
    except OSError:
        return ''
