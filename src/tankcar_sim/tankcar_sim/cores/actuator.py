"""The actuator node's core without rclpy: which step to answer with which force, watchdog, enable."""
from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from tankcar_sim.vehicle import layout
from tankcar_ros.silence import SilenceWatch

from tankcar_sim.cores.common import (JointStateCodec, NodeError, Refusals, StepClock,
                                      decode_stamp_ns, stamp_step)

__all__ = ['DEFAULT_WATCHDOG_TIMEOUT', 'ActuatorCore']

#: Watchdog timeout (wall s) per mode when the parameter is 0.
DEFAULT_WATCHDOG_TIMEOUT: dict[str, float] = {'realtime': 0.05, 'lockstep': 2.0}


class ActuatorCore:
    """Which step to answer with which force, the watchdog and the enable input, without ROS.

    Every method returns the answers to publish now, as ``(k, applied force)``
    pairs in step order; each step is answered at most once, and every
    answer is one jack step (:class:`tankcar_sim.simulation.actuator.JackActuator`,
    whose lag, rate limit and force limit bound every applied force,
    whatever the command). A state overtaken by a newer one before it was
    answered (realtime only: lockstep never has two pending) is left
    unanswered (``superseded_states``): no burst of catch-up jack steps.

    Input checks (:meth:`state_message`, :meth:`command_message`): a
    message of another layout, a non-finite command, a stamp that is
    negative, off the step grid, a repeat or older than the newest state
    (stale), or a command stamped more than ``max_lead`` steps past both the
    newest state and the last answered step (future), is refused: counted per kind in
    :attr:`refusals`, the first of each kind queued for the log. A command
    beyond the jack's force limit is applied through the jack model, which
    clamps the force, and counted (``clamped_commands``; logged once).

    Disabled (``enabled=False`` or :meth:`set_enabled`): every state is
    answered at once with a zero command through the jack model -- the
    forces ramp to zero at the jack's own rate, the passive car -- and
    commands are refused (kind ``'disabled'``).

    The e-stop latches: after ``set_enabled(False)`` an enable is refused
    (kind ``'enable while latched'``) until :meth:`reset`; the reset itself
    enables nothing (as IEC 60204-1 asks of a stop reset), a further
    ``set_enabled(True)`` does. Disabled at start (``enabled=False``, the
    hardware default) is not an e-stop: one enable suffices.

    Supersede rule: a state is answered by the command with its stamp. A
    command for step k answers every older pending state at once by the one
    jack step of k (they stay unanswered, ``superseded_states``); a state is
    never superseded by a newer *state*, so a late command is still applied
    to its state while no newer command came. The watchdog counts from the
    oldest unanswered state (its arrival), not from the newest.

    Release: while engaged, a valid command releases the watchdog if it is
    for the newest answered state or a newer one, or for a state that
    arrived at most ``timeout`` before the command (the controller answered
    within the watchdog's own bound: live, only overtaken by the zero
    answers the engaged watchdog gives at once). A command for an older
    state (a restarted controller's backlog) is stale and releases nothing.

    Args:
        jack: the jack model (stepped once per answer).
        timeout: watchdog timeout, wall s (> 0).
        dt: step, s (default ``jack.dt``).
        enabled: start enabled (simulation default) or disabled (hardware default).
        max_lead: steps a command may be ahead of the newest state seen and the last answer.
        state_timeout: wall s without a state before :meth:`poll` reports the
            plant silent (``input_events``).

    Raises:
        NodeError: timeout or state_timeout not > 0, bad dt.
    """

    def __init__(self, jack: Any, timeout: float, *, dt: float | None = None,
                 enabled: bool = True, max_lead: int = 100, state_timeout: float = 1.0) -> None:
        for name, value in (('watchdog timeout', timeout), ('state_timeout', state_timeout)):
            if not (isinstance(value, (int, float)) and value > 0 and math.isfinite(value)):
                raise NodeError(f'{name} must be finite and > 0 s, got {value!r}')
        self.jack = jack
        self.timeout = float(timeout)
        self.state_watch = SilenceWatch(state_timeout)  # the plant, via its states
        self.clock = StepClock(dt if dt is not None else float(getattr(jack, 'dt', 1e-3)))
        self.codec = JointStateCodec(layout.JACK_NAMES, ('effort',))
        self.force_limit = float(getattr(getattr(jack, 'params', None), 'force_limit', math.inf))
        self.max_lead = int(max_lead)
        self.refusals = Refusals()
        self.enabled = bool(enabled)
        self.latched = False  # e-stop seen and not reset yet
        self.last_answered = -1
        self.newest_state = -1
        self.pending: deque[tuple[int, float]] = deque()   # (step, time it arrived)
        # (step, arrival) of states answered by the engaged watchdog within the
        # last timeout: a command for one of them comes from a live controller
        self._engaged_states: deque[tuple[int, float]] = deque()
        # newest command refused while disabled for a step not answered yet
        # (it can overtake its state; see set_enabled)
        self._held: tuple[int, np.ndarray] | None = None
        self.engaged = False
        self.events: list[dict[str, Any]] = []               # watchdog engage / release, enable
        self.input_events: list[dict[str, Any]] = []         # plant silent / back
        self._new_input_events: list[dict[str, Any]] = []
        self.counts = {'commands': 0, 'stale_commands': 0, 'watchdog_answers': 0,
                       'command_answers': 0, 'superseded_states': 0, 'disabled_answers': 0,
                       'clamped_commands': 0, 'refused_enables': 0, 'resets': 0}
        self._zero = np.zeros(jack.shape)

    # ------------------------------------------------------------ messages
    def state_message(self, data: bytes, now: float) -> list[tuple[int, np.ndarray]]:
        """Return a ``/tankcar/state`` message arrived (only its stamp is used)."""
        try:
            stamp = decode_stamp_ns(data)
        except NodeError as exc:
            self.refusals.refuse('malformed state', str(exc))
            return []
        k = stamp_step(self.clock, stamp, self.refusals, 'state')
        if k is None:
            return []
        if k <= self.newest_state:
            self.refusals.refuse('stale state stamp', f'state stamped step {k}, not newer than '
                                 f'step {self.newest_state}')
            return []
        return self.on_state(k, now)

    def command_message(self, data: bytes, now: float) -> list[tuple[int, np.ndarray]]:
        """Return a ``/tankcar/jack_command`` message arrived: check it, then :meth:`on_command`."""
        try:
            stamp, arrays = self.codec.decode(data)
        except NodeError as exc:
            self.refusals.refuse('command of another layout', str(exc))
            return []
        k = stamp_step(self.clock, stamp, self.refusals, 'command')
        if k is None:
            return []
        command = arrays['effort']
        largest = float(np.abs(command).max())  # NaN or inf if any element is
        if not math.isfinite(largest):
            self.refusals.refuse('non-finite command', f'stamped step {k}: {command.tolist()}')
            return []
        # ahead of the newest state *and* of the newest answer: a command may overtake its
        # state (it is answered then), and under load DDS held the states back for more
        # than 100 steps while the commands, each answered, kept coming (seen beside a hog)
        ref = max(self.newest_state, self.last_answered)
        if k > ref + self.max_lead:
            self.refusals.refuse('future stamp', f'command stamped step {k}, more than '
                                 f'{self.max_lead} steps past the newest state {self.newest_state} '
                                 f'and the last answered step {self.last_answered}')
            return []
        if not self.enabled:
            self.refusals.refuse('disabled', f'command stamped step {k} while the jacks are '
                                 f'disabled (passive)')
            if k > self.last_answered:
                self._held = (k, np.array(command, dtype=float))
            return []
        if largest > self.force_limit:
            self.counts['clamped_commands'] += 1
            if self.counts['clamped_commands'] == 1:
                self.refusals._log.append(
                    f'command beyond the force limit {self.force_limit:g} N (the jack clamps '
                    f'it; counted as clamped_commands): stamped step {k}: {command.tolist()}')
        return self.on_command(k, command, now)

    # --------------------------------------------------------------- logic
    def on_state(self, k: int, now: float) -> list[tuple[int, np.ndarray]]:
        """Return a state stamped step ``k`` arrived at ``now``."""
        self.newest_state = max(self.newest_state, k)
        if self.state_watch.heard(now):
            self._input_event({'event': 'state_back', 'step': k, 'wall': now})
        if k <= self.last_answered or any(p == k for p, _ in self.pending):
            return []
        if self.engaged or not self.enabled:
            if self.engaged:
                self._note_engaged_state(k, now)
            return self._answer_zero_through(k, 'disabled_answers' if not self.enabled
                                             else 'watchdog_answers', now)
        self.pending.append((k, now))
        return []

    def on_command(self, k: int, command: np.ndarray, now: float) -> list[tuple[int, np.ndarray]]:
        """Return a valid command stamped step ``k`` arrived at ``now`` (finite, jack order, enabled)."""
        self.counts['commands'] += 1
        out: list[tuple[int, np.ndarray]] = []
        if self.engaged:
            if k < self.last_answered and not self._live(k, now):
                # a state the watchdog answered longer than the timeout ago: a
                # restarted controller working through states DDS still held for
                # it, not yet a live one; releasing now would only re-engage
                # after the timeout, again and again while the backlog lasts
                self.counts['stale_commands'] += 1
                return out
            # live: its state is newer or came within the timeout (the watchdog
            # would have waited for this command); engaged, the plant's next
            # states are answered at once, so a live controller's command
            # usually finds its own state answered with zero already
            self.engaged = False
            self._engaged_states.clear()
            self.events.append({'event': 'released', 'step': k, 'wall': now})
        if k <= self.last_answered:
            self.counts['stale_commands'] += 1
            return out
        # states older than k never got their command (realtime): the newer
        # command supersedes them; they stay unanswered (the plant holds the
        # latest force) rather than replaying a burst of jack steps
        while self.pending and self.pending[0][0] < k:
            self.pending.popleft()
            self.counts['superseded_states'] += 1
        if self.pending and self.pending[0][0] == k:
            self.pending.popleft()
        out.append((k, self.jack.step(command)))
        self.counts['command_answers'] += 1
        self.last_answered = k
        self._answered(now)
        return out

    def set_enabled(self, enabled: bool, now: float) -> list[tuple[int, np.ndarray]]:
        """Enable or disable (e-stop) the jacks; disabling answers a pending state with zero.

        Enabling applies the newest command refused while disabled if its step
        is still unanswered: a command can reach the actuator before its own
        state (the controller answered first); its state then arrives enabled,
        and without the command it would wait for the watchdog (2 s in
        lockstep) although its command came.
        """
        enabled = bool(enabled)
        if enabled and self.latched:
            self.counts['refused_enables'] += 1
            self.refusals.refuse('enable while latched', f'enable at state step {self.newest_state} '
                                 f'after an e-stop: reset the e-stop first')
            return []
        if not enabled:
            self.latched = True  # also when already disabled: an e-stop is an e-stop
        if enabled == self.enabled:
            return []
        self.enabled = enabled
        self.events.append({'event': 'enabled' if enabled else 'disabled',
                            'step': self.newest_state, 'wall': now})
        held, self._held = self._held, None
        if not enabled and self.pending:
            return self._answer_zero_through(self.pending[-1][0], 'disabled_answers', now)
        if enabled and held is not None and held[0] > self.last_answered:
            return self.on_command(held[0], held[1], now)
        return []

    def reset(self, now: float) -> bool:
        """Reset a latched e-stop (the jacks stay disabled until enabled); return True if it was latched."""
        if not self.latched:
            return False
        self.latched = False
        self.counts['resets'] += 1
        self.events.append({'event': 'reset', 'step': self.newest_state, 'wall': now})
        return True

    def deadline(self) -> float | None:
        """Wall time of the next check: a pending state's watchdog, or the plant-silence timeout."""
        d = self.pending[0][1] + self.timeout if self.pending else None
        # while a state waits for our answer the plant waits for us: not silent
        silent_at = None if self.pending else self.state_watch.deadline()
        if silent_at is not None:
            d = silent_at if d is None else min(d, silent_at)
        return d

    def poll(self, now: float) -> list[tuple[int, np.ndarray]]:
        """Engage the watchdog if the oldest pending state waited longer than the timeout.

        Also note a silent plant (no state for ``state_timeout``).
        """
        waited = None if self.pending else self.state_watch.check(now)
        if waited is not None:
            self._input_event({'event': 'state_silent', 'step': self.newest_state, 'wall': now,
                               'silent_s': waited})
        if not self.pending or now < self.pending[0][1] + self.timeout:
            return []
        self.engaged = True
        self.events.append({'event': 'engaged', 'step': self.pending[0][0], 'wall': now})
        return self._answer_zero_through(self.pending[-1][0], 'watchdog_answers', now)

    def take_input_events(self) -> list[dict[str, Any]]:
        """Plant-silence events since the last call (for the node to log and report)."""
        new, self._new_input_events = self._new_input_events, []
        return new

    def _note_engaged_state(self, k: int, now: float) -> None:
        self._engaged_states.append((k, now))
        while self._engaged_states and self._engaged_states[0][1] < now - self.timeout:
            self._engaged_states.popleft()

    def _live(self, k: int, now: float) -> bool:
        # the state of command k arrived, engaged, at most the timeout before now
        return any(s == k and now - t <= self.timeout for s, t in self._engaged_states)

    def _input_event(self, event: dict[str, Any]) -> None:
        self.input_events.append(event)
        self._new_input_events.append(event)

    def _answered(self, now: float) -> None:
        # the plant's next state can only follow our answer (lockstep): its
        # silence counts from the answer, not from the state we held
        if self.state_watch.last is not None and not self.state_watch.silent:
            self.state_watch.last = max(self.state_watch.last, now)

    def _answer_zero_through(self, k: int, counter: str,
                             now: float) -> list[tuple[int, np.ndarray]]:
        # one jack step with a zero command, for the newest state only: the
        # ramp to zero starts now, from the force the jacks hold (older
        # pending states stay unanswered, as with a superseding command)
        newest = max([k] + [p for p, _ in self.pending])
        self.counts['superseded_states'] += sum(1 for p, _ in self.pending if p < newest)
        self.pending.clear()
        if newest <= self.last_answered:
            return []
        self.counts[counter] += 1
        self.last_answered = newest
        self._answered(now)
        return [(newest, self.jack.step(self._zero))]


