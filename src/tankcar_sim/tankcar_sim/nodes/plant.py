"""The ``plant`` node: the 44-state tank car, advanced with :func:`tankcar_sim.discrete.step`.

Publishes the state on ``/tankcar/state`` (``sensor_msgs/JointState``: the 22
``layout.DOF_NAMES``, position = q, velocity = q_dot, stamp = sim time t_k)
and ``/clock``; takes the applied jack forces from ``/tankcar/jack_force``
and the track excitation from ``/tankcar/track`` (docs/interfaces.md).

Modes
-----
lockstep
    Deterministic: step k -> k+1 happens only once the jack force and the
    track excitation stamped t_k have arrived. Equals the offline
    ``tankcar simulate`` loop (:mod:`tankcar_sim.simulate`) bit for bit.
    A missing answer stops the node with an error naming the topic and the
    node expected to publish it, after ``timeout`` s (wall clock).
realtime
    Paced by the wall clock at 1/dt; each step uses the latest force and
    excitation received (held). Loop statistics (rate, period jitter, state
    -> applied-force latency, late/lost answers) go to /diagnostics every
    ``diagnostics_period`` s and to ``stats_file`` at exit.

Run as ``ros2 run tankcar_sim plant --ros-args -p mode:=lockstep -p duration:=2.0``.

Parameters
----------
scenario : str
    Scenario name (``paper``).
params_file : str
    Vehicle parameter YAML (default ``''`` = packaged paper preset).
set : str[]
    Vehicle parameter overrides ``key=value`` (as ``tankcar --set``).
fill : float
    Tank fill fraction (0 = scenario default 0.5).
speed : float
    Speed, m/s (0 = scenario default 40 km/h). Given in m/s so a runner
    can pass the exact float it used.
step : float
    Step dt, s (0 = scenario default 1e-3); a whole number of ns.
duration : float
    Simulated time, s (0 = scenario default); ``N = round(duration/dt)``
    steps, states k = 0..N are published.
seed : int
    Irregularity seed (-1 = scenario default); only for the scenario record
    (the excitation comes from the track node).
mode : str
    ``lockstep`` (default) or ``realtime``.
timeout : float
    Lockstep: wall seconds to wait for the answers to one state (default 10).
startup_timeout : float
    Wall seconds to wait for the graph to connect (default 60).
state_subscribers, clock_subscribers, diagnostics_subscribers : int
    Subscriptions /tankcar/state, /clock and /diagnostics must have before
    step 0 (defaults 2: controller + actuator, 1: track, 0; +1 each for a
    recorder).
params_digest : str
    If set, the resolved vehicle parameters must have this
    ``VehicleParams.digest()`` (guards against a runner/node mismatch).
stats_file : str
    Write loop statistics and message counts as JSON at exit.
trajectory_file : str
    Write the trajectory (t, x, u_applied, w) as ``.npz`` at exit, with
    ``wall_published`` / ``wall_answered``: when state k was published and
    its applied force arrived (``time.perf_counter`` s, NaN = never).
progress_period : float
    Wall seconds between progress log lines (0 = none; default 1).
diagnostics_period : float
    Wall seconds between /diagnostics loop-statistics messages (default 1;
    0 = none; percentiles of the states since the previous message, late
    and lost answers counted since the start); also the least interval
    between validity statuses.
input_timeout : float
    Realtime: wall seconds without an accepted applied force before the
    jacks are treated as passive (zero force; WARN ``tankcar/plant/inputs``,
    logged), until the next force (default 0.2; must exceed the actuator's
    watchdog timeout, whose ramp to zero answers a silent controller: the
    graph runner passes ``max(0.2, 2 x watchdog + 0.05)``).

Bad input (another layout, NaN/inf, negative, off-grid, stale, repeated or
future stamps) is refused, counted per kind and logged once per kind with
the value (:class:`PlantStepper`); it never reaches the state. The model's
validity (flange contact, Y/Q beyond the limit; :class:`ValidityMonitor`)
is checked at every step and reported on /diagnostics
(``tankcar/plant/validity``, WARN at the first flag, then at most every
``diagnostics_period``, and a run summary).
"""
from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tankcar_sim import layout
from tankcar_sim.discrete import step as discrete_step
from tankcar_sim.nodes.common import (CLOCK_TOPIC, DIAGNOSTICS_TOPIC, JACK_FORCE_TOPIC,
                                      STATE_TOPIC, TRACK_FRAME_ID, TRACK_TOPIC, JointStateCodec,
                                      NodeError, Refusals, StepClock, StopFlag, cpu_seconds,
                                      encode_clock, percentiles, stamp_step,
                                      publish_diagnostic, run_node, track_joint_names,
                                      wait_for_acks, wait_for_matches, write_json)

__all__ = ['MODES', 'PlantStepper', 'ValidityMonitor', 'LoopStats', 'housekeeping_due',
           'make_plant_node', 'main']

#: Stepping modes of the plant.
MODES: tuple[str, ...] = ('lockstep', 'realtime')

#: Realtime: wall seconds past its due time the plant waits for the answer
#: to the last state before it finishes.
REALTIME_LAST_ANSWER_WAIT = 0.1

#: Realtime: progress lines and loop diagnostics (~1 ms of work) wait for the
#: answer to the state in flight, which would wait for them otherwise; at
#: most this many seconds (no answers at all: they still go out).
HOUSEKEEPING_HOLD = 0.1


def housekeeping_due(next_progress: float, next_diag: float, in_flight: bool) -> float:
    """When the realtime plant may write its progress line / loop diagnostics.

    Args:
        next_progress, next_diag: when each is due (``time.monotonic`` s).
        in_flight: the newest state is not answered yet.

    Returns:
        The earlier of the two, plus :data:`HOUSEKEEPING_HOLD` while a state
        is in flight (its answer comes first; an answer arriving ends the hold).
    """
    return min(next_progress, next_diag) + (HOUSEKEEPING_HOLD if in_flight else 0.0)


def _w_order() -> np.ndarray:
    """Indices that gather ``[values.ravel(); rates.ravel()]`` into ``layout.disturbance_vector`` order."""
    n_ch = layout.N_DISTURBANCES // (2 * layout.N_WHEELSETS)
    n = layout.N_WHEELSETS * n_ch
    index = np.arange(2 * n, dtype=float)
    order = layout.disturbance_vector(index[:n].reshape(layout.N_WHEELSETS, n_ch),
                                      index[n:].reshape(layout.N_WHEELSETS, n_ch))
    return order.astype(np.intp)


_W_ORDER = _w_order()


class PlantStepper:
    """Inputs matched to steps and the plant step, without ROS.

    Step ``k`` uses the applied force ``u_k`` and excitation ``w_k`` stamped
    ``t_k`` (lockstep) or the latest received (``hold=True``, realtime; zeros
    before the first message), then ``x_{k+1} = step(plant, x_k, u_k, w_k)``.
    The run has ``n_steps`` steps; states k = 0..n_steps exist.

    Bad input never reaches the state: a message of another layout (names,
    frame_id, array lengths), a non-finite value, a stamp that is negative,
    off the step grid, older than the one held (stale), a repeat of it
    (duplicate) or newer than the newest published state (future: an
    answer to a state that was never published) is **refused** -- counted
    per kind in :attr:`refusals`, the first of each kind queued for the log
    with the offending value. In lockstep a refused answer leaves the step
    waiting, so a persistent fault ends in the plant's stall error, which
    names the refusals.

    Args:
        plant: the discrete plant (:func:`tankcar_sim.discrete.discretize`).
        n_steps: N >= 0.
        x0: initial state (default zeros, as the offline simulation).
        hold: realtime semantics (use the latest inputs).
        record: keep t, x, u_applied, w of every step (for ``trajectory_file``).
        dt: step, s, for the stamps (default ``plant.dt``).
        monitor: a :class:`ValidityMonitor` checked at every step (or ``None``).

    Raises:
        NodeError: bad n_steps, x0 or dt.
    """

    def __init__(self, plant: Any, n_steps: int, x0: np.ndarray | None = None,
                 hold: bool = False, record: bool = False, dt: float | None = None,
                 monitor: 'ValidityMonitor | None' = None) -> None:
        if isinstance(n_steps, bool) or not isinstance(n_steps, int) or n_steps < 0:
            raise NodeError(f'n_steps must be an int >= 0, got {n_steps!r}')
        self.plant = plant
        self.n_steps = n_steps
        self.hold = hold
        self.k = 0
        self.x = np.zeros(layout.N_STATES) if x0 is None else np.array(x0, dtype=float)
        if self.x.shape != (layout.N_STATES,) or not np.isfinite(self.x).all():
            raise NodeError(f'x0 must be finite with shape ({layout.N_STATES},)')
        self.clock = StepClock(dt if dt is not None else float(getattr(plant, 'dt', 1e-3)))
        self.force_codec = JointStateCodec(layout.JACK_NAMES, ('effort',))
        self.track_codec = JointStateCodec(track_joint_names(layout.N_WHEELSETS),
                                           ('position', 'velocity'), TRACK_FRAME_ID)
        self.refusals = Refusals()
        self.monitor = monitor
        self.force_k = -1
        self.track_k = -1
        self.force = np.zeros(layout.N_JACKS)
        self.w = np.zeros(layout.N_DISTURBANCES)
        self.stale = 0
        self.early = 0
        self.finished = False
        self.record = record
        if record:
            self.xs = np.empty((n_steps + 1, layout.N_STATES))
            self.us = np.zeros((n_steps + 1, layout.N_JACKS))
            self.ws = np.zeros((n_steps + 1, layout.N_DISTURBANCES))

    # ------------------------------------------------------------ messages
    def offer_force_message(self, data: bytes) -> bool:
        """Decode a ``/tankcar/jack_force`` message and :meth:`offer_force` it (refused if bad)."""
        try:
            stamp, arrays = self.force_codec.decode(data)
        except NodeError as exc:
            return self.refusals.refuse('jack force of another layout', str(exc))
        k = stamp_step(self.clock, stamp, self.refusals, 'jack force')
        return k is not None and self.offer_force(k, arrays['effort'])

    def offer_track_message(self, data: bytes) -> bool:
        """Decode a ``/tankcar/track`` message and :meth:`offer_track` it (refused if bad)."""
        try:
            stamp, arrays = self.track_codec.decode(data)
        except NodeError as exc:
            return self.refusals.refuse('track of another layout',
                                        f'{TRACK_TOPIC} layout is not {TRACK_FRAME_ID}: {exc}')
        k = stamp_step(self.clock, stamp, self.refusals, 'track excitation')
        return k is not None and self.offer_track(k, arrays['position'], arrays['velocity'])

    # -------------------------------------------------------------- values
    def _stamp_ok(self, k: int, held: int, what: str) -> bool:
        if k > self.k:
            self.early += 1
            return self.refusals.refuse('future stamp', f'{what} stamped step {k} arrived while '
                                        f'the plant is at step {self.k} (answer to a state that '
                                        f'was never published)')
        if k < held or (not self.hold and k < self.k):
            self.stale += 1
            return self.refusals.refuse('stale stamp', f'{what} stamped step {k}, older than '
                                        f'{"the held step " + str(held) if k < held else "step " + str(self.k)}')
        if k == held:
            return self.refusals.refuse('duplicate stamp', f'a second {what} stamped step {k}')
        return True

    def offer_force(self, k: int, force: np.ndarray) -> bool:
        """Take the applied force stamped step ``k``; return whether it was accepted.

        Lockstep accepts exactly step k; realtime anything newer than the
        force held, up to the newest published state. Everything else is
        refused (class doc).
        """
        force = np.asarray(force, dtype=float)
        if force.shape != (layout.N_JACKS,):
            return self.refusals.refuse('wrong length', f'jack force stamped step {k} has shape '
                                        f'{force.shape}, expected ({layout.N_JACKS},)')
        if not np.isfinite(force).all():
            return self.refusals.refuse('non-finite jack force', f'stamped step {k}: {force.tolist()}')
        if not self._stamp_ok(k, self.force_k, 'jack force'):
            return False
        self.force = np.array(force, dtype=float)
        self.force_k = k
        return True

    def offer_track(self, k: int, values: np.ndarray, rates: np.ndarray) -> bool:
        """Take the excitation stamped step ``k`` (per-axle values and rates, flat or (4, 6)).

        Refused like :meth:`offer_force`; also when the sizes are not 4 * 6.
        """
        n = layout.N_DISTURBANCES // 2
        values, rates = np.ravel(values), np.ravel(rates)
        if values.shape != (n,) or rates.shape != (n,):
            return self.refusals.refuse('wrong length', f'track excitation stamped step {k} has '
                                        f'{values.size} values and {rates.size} rates, expected {n}')
        # w = layout.disturbance_vector(values, rates) as a precomputed gather
        # (a pure copy, so bit-identical; checked against it in the tests)
        w = np.concatenate([values, rates])[_W_ORDER]
        if not np.isfinite(w).all():
            bad = [layout.DISTURBANCE_NAMES[i] for i in np.flatnonzero(~np.isfinite(w))[:4]]
            return self.refusals.refuse('non-finite track excitation',
                                        f'stamped step {k}: {bad} not finite')
        if not self._stamp_ok(k, self.track_k, 'track excitation'):
            return False
        self.w = w
        self.track_k = k
        return True

    def drop_force(self) -> None:
        """Realtime: the jacks are treated as passive (zero force) until the next accepted force."""
        self.force = np.zeros(layout.N_JACKS)

    @property
    def ready(self) -> bool:
        """Lockstep: both inputs of step k are here."""
        return self.force_k == self.k and self.track_k == self.k

    @property
    def in_flight(self) -> bool:
        """State k has no applied force yet."""
        return self.force_k < self.k

    def advance(self) -> bool:
        """Use the inputs of step k; step to k+1 unless k = N (then the run is finished).

        Returns:
            True when a new state ``x_{k+1}`` was produced.

        Raises:
            NodeError: lockstep inputs of step k missing.
        """
        if self.finished:
            return False
        if not self.hold and not self.ready:
            raise NodeError(f'inputs of step {self.k} missing (force step {self.force_k}, '
                            f'track step {self.track_k})')
        if self.record:
            self.xs[self.k] = self.x
            self.us[self.k] = self.force
            self.ws[self.k] = self.w
        if self.monitor is not None:
            self.monitor.check(self.k, self.x, self.force, self.w)
        if self.k >= self.n_steps:
            self.finished = True
            return False
        self.x = discrete_step(self.plant, self.x, self.force, self.w)
        self.k += 1
        return True

    def save(self, path: str | Path, dt: float, **extra: np.ndarray) -> Path:
        """Write the recorded trajectory as ``.npz`` (t, x, u_applied, w, state_names).

        Args:
            path: the ``.npz`` file.
            dt: step, s (for ``t``).
            **extra: more arrays of one row per state, cut to the same rows.

        Raises:
            NodeError: the stepper was not recording.
        """
        if not self.record:
            raise NodeError('the plant did not record its trajectory (record=False)')
        n = self.k + 1 if not self.finished else self.n_steps + 1
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, t=np.arange(n) * dt, x=self.xs[:n], u_applied=self.us[:n], w=self.ws[:n],
                 state_names=np.array(layout.STATE_NAMES),
                 **{name: np.asarray(a)[:n] for name, a in extra.items()})
        return path


class ValidityMonitor:
    """Where the linear model leaves its validity, checked at every plant step (no ROS).

    The same definitions as :mod:`tankcar_sim.outputs` (and so the offline
    metrics): wheelset ``j`` is in **flange contact** when
    ``|y_wj - y_aj| > d`` (flange clearance ``d``; the linear contact model
    no longer holds), wheel ``j left|right`` **exceeds Nadal's limit**
    when ``Y/Q > yq_limit``. Only the 20 affine output rows needed are
    evaluated (``C_x x + D_u u + D_w w + z_0`` from
    :func:`tankcar_sim.outputs.output_matrices`), a few microseconds per step.

    Args:
        model: the :class:`tankcar_sim.model.TankCarModel` the plant steps.

    Attributes:
        names: the flag names, ``wheelset{j}_flange_contact`` then
            ``wheel{j}{side}_nadal_exceeded`` (those of ``OUTPUT_NAMES``).
        steps: steps flagged per name.
        first_step: first flagged step per name.
        peak: largest ``|y_w - y_a| / d`` and ``(Y/Q) / limit`` per name.
    """

    def __init__(self, model: Any) -> None:
        from tankcar_sim.outputs import LINEAR_OUTPUT_NAMES, output_matrices
        cx, du, dw, z0 = output_matrices(model)
        idx = {n: i for i, n in enumerate(LINEAR_OUTPUT_NAMES)}
        wheels = [f'wheel{j}{s}' for j in range(1, layout.N_WHEELSETS + 1) for s in ('left', 'right')]
        rows = ([idx[f'wheelset{j}_lateral_rail'] for j in range(1, layout.N_WHEELSETS + 1)]
                + [idx[f'{w}_Y'] for w in wheels] + [idx[f'{w}_Q'] for w in wheels])
        self.cx, self.du, self.dw, self.z0 = cx[rows], du[rows], dw[rows], z0[rows]
        self.clearance = float(model.params.flange_clearance)
        self.limit = float(model.params.yq_limit)
        self.names = (tuple(f'wheelset{j}_flange_contact' for j in range(1, layout.N_WHEELSETS + 1))
                      + tuple(f'{w}_nadal_exceeded' for w in wheels))
        self.steps = np.zeros(len(self.names), dtype=np.int64)
        self.first_step: dict[str, int] = {}
        self._peak = np.zeros(len(self.names))
        self._seen = np.zeros(len(self.names), dtype=bool)  # names in first_step
        self.checked = 0
        self._new: list[str] = []
        nw = layout.N_WHEELSETS
        self._slices = (slice(0, nw), slice(nw, 3 * nw), slice(3 * nw, 5 * nw))
        self._nw = nw
        self._ratio = np.empty(len(self.names))  # reused per step

    def check(self, k: int, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> None:
        """Evaluate step ``k`` (state, applied force, excitation of that step)."""
        z = self.cx @ x + self.du @ u + self.dw @ w + self.z0
        rail, Y, Q = z[self._slices[0]], z[self._slices[1]], z[self._slices[2]]
        ratio = self._ratio
        if Q.all():  # the usual case: no 0/0, so no errstate context (~5 us per step)
            np.divide(np.abs(rail), self.clearance, out=ratio[:self._nw])
            np.divide(Y / Q, self.limit, out=ratio[self._nw:])
        else:
            with np.errstate(divide='ignore', invalid='ignore'):
                np.divide(np.abs(rail), self.clearance, out=ratio[:self._nw])
                np.divide(Y / Q, self.limit, out=ratio[self._nw:])
        self.checked += 1
        flagged = ratio > 1.0  # NaN (Q = 0) compares False, as in outputs
        # fmax skips NaN (= nan_to_num's 0, as peak >= 0); +inf is folded in `peak`
        np.fmax(self._peak, ratio, out=self._peak)
        if flagged.any():
            self.steps += flagged
            # once flagged a name stays flagged for many steps: walk only new ones
            if (flagged > self._seen).any():
                for i in np.flatnonzero(flagged > self._seen):
                    name = self.names[i]
                    self.first_step[name] = int(k)
                    self._new.append(name)
                np.logical_or(self._seen, flagged, out=self._seen)

    @property
    def peak(self) -> np.ndarray:
        """Largest ratio per name so far (+inf as the largest float, like ``nan_to_num``)."""
        peak = self._peak.copy()
        peak[peak == np.inf] = np.finfo(float).max
        return peak

    def take_new(self) -> list[str]:
        """Flags raised for the first time since the last call."""
        new, self._new = self._new, []
        return new

    @property
    def any(self) -> bool:
        """True once any flag was raised."""
        return bool(self.first_step)

    def summary(self) -> dict[str, Any]:
        """JSON-able counts: steps per flag, first step, peak ratios (1 = at the limit)."""
        return {'checked_steps': self.checked, 'flange_clearance_m': self.clearance,
                'yq_limit': self.limit,
                'flagged_steps': {n: int(c) for n, c in zip(self.names, self.steps) if c},
                'first_step': dict(self.first_step),
                'peak_ratio': {n: float(r) for n, r in zip(self.names, self.peak)}}

    def values(self) -> dict[str, Any]:
        """Diagnostic key/values: one per raised flag (steps, first step) plus the worst ratios."""
        out: dict[str, Any] = {'checked_steps': self.checked}
        for name, c in zip(self.names, self.steps):
            if c:
                out[name] = f'{int(c)} steps from step {self.first_step[name]}'
        nw = layout.N_WHEELSETS
        peak = self.peak
        out['max_rail_offset_over_clearance'] = float(peak[:nw].max())
        out['max_YQ_over_limit'] = float(peak[nw:].max())
        return out


class LoopStats:
    """Per-step timing of the plant loop (wall clock, ``time.perf_counter`` s).

    Records when state k was published and when its applied force arrived.
    Derived figures (:meth:`summary`): achieved step rate, period and period
    jitter percentiles, state -> applied-force latency percentiles, answers
    that came after the next step was due (late) or never (lost).

    Args:
        n_steps: N (states 0..N).
        dt: nominal period, s.
    """

    def __init__(self, n_steps: int, dt: float) -> None:
        self.dt = float(dt)
        self.published = np.full(n_steps + 1, np.nan)
        self.answered = np.full(n_steps + 1, np.nan)
        self.publish_call = np.full(n_steps + 1, np.nan)

    def on_publish(self, k: int, now: float, began: float | None = None) -> None:
        """State k published at ``now`` (its ``publish()`` returned; called at ``began``)."""
        if 0 <= k < self.published.size:
            self.published[k] = now
            if began is not None:
                self.publish_call[k] = now - began

    def on_answer(self, k: int, now: float) -> None:
        """First applied force for state k arrived at ``now``."""
        if 0 <= k < self.answered.size and math.isnan(self.answered[k]):
            self.answered[k] = now

    def summary(self, start: int = 0, stop: int | None = None) -> dict[str, Any]:
        """JSON-able statistics (times in s; rate in steps/s) of states ``start .. stop - 1``.

        Args:
            start, stop: the window (default: every state). The loop's
                periodic diagnostics take the states since the last report:
                the whole record costs ~3 ms per 60 s of run, every report.
        """
        stop = self.published.size if stop is None else min(int(stop), self.published.size)
        start = max(0, min(int(start), stop))
        published = self.published[start:stop]
        answered = self.answered[start:stop]
        publish_call = self.publish_call[start:stop]
        pub = published[~np.isnan(published)]
        n_pub = int(pub.size)
        periods = np.diff(pub)
        mask = ~np.isnan(published)
        latency = (answered - published)[mask & ~np.isnan(answered)]
        lost = int(np.count_nonzero(mask & np.isnan(answered)))
        nxt = self.published[start + 1:stop + 1]
        if nxt.size < published.size:  # the last state has no successor
            nxt = np.append(nxt, np.nan)
        late = int(np.count_nonzero(mask & ~np.isnan(answered) & ~np.isnan(nxt)
                                    & (answered > nxt)))
        wall = float(pub[-1] - pub[0]) if n_pub > 1 else 0.0
        return {
            'states_published': n_pub,
            'wall_time_s': wall,
            'achieved_rate_hz': (n_pub - 1) / wall if wall > 0 else None,
            'nominal_rate_hz': 1.0 / self.dt,
            'period_s': percentiles(periods),
            'period_jitter_s': percentiles(np.abs(periods - self.dt)),
            'latency_s': percentiles(latency),
            'state_publish_s': percentiles(publish_call[~np.isnan(publish_call)]),
            'answers_late': late,
            'answers_lost': lost,
        }


def _scenario_from_parameters(p: dict[str, Any]):
    """Build the scenario exactly as the graph runner / offline CLI do."""
    from tankcar_sim.params import parse_overrides
    from tankcar_sim.scenario import scenario_from_args_dict
    speed = float(p['speed'])
    kwargs: dict[str, Any] = {
        'duration': float(p['duration']) if p['duration'] > 0 else None,
        'seed': int(p['seed']) if p['seed'] >= 0 else None,
        'dt': float(p['step']) if p['step'] > 0 else None,
        'speed_kmh': speed * 3.6 if speed > 0 else None,
        'params_path': p['params_file'] or None,
        'overrides': parse_overrides(list(p['set'] or [])) or None,
        'fill': float(p['fill']) if p['fill'] > 0 else None,
    }
    scenario = scenario_from_args_dict(p['scenario'], **kwargs)
    if speed > 0 and scenario.speed != speed:
        # km/h round trip may move the last bit; the runner's m/s value is the truth
        scenario = scenario.with_(speed=speed)
    return scenario


def make_plant_node(stop: StopFlag | None = None, *, node_name: str = 'plant',
                    context: Any = None, parameter_overrides: Sequence[Any] | None = None) -> Any:
    """Create the plant node (rclpy imported here, so this module imports without ROS).

    Args:
        stop: stop flag polled while waiting for the graph.
        node_name: ROS node name.
        context: rclpy context (default global).
        parameter_overrides: ``rclpy.parameter.Parameter`` list (tests, single process).

    Returns:
        The node (``finished()``, ``close()``, ``start()``, ``lean_deadline()``, ``lean_tick()``).

    Raises:
        NodeError, ValueError subclasses: bad parameters (messages name them).
    """
    from rclpy.node import Node
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from rosgraph_msgs.msg import Clock
    from diagnostic_msgs.msg import DiagnosticArray

    from tankcar_sim.discrete import discretize
    from tankcar_sim.model import build_model
    from tankcar_sim.nodes.common import graph_qos

    class Plant(Node):
        """ROS adapter of :class:`PlantStepper` (see module docstring)."""

        def __init__(self) -> None:
            super().__init__(node_name, context=context,
                             parameter_overrides=list(parameter_overrides or []))
            p = {
                'scenario': self.declare_parameter('scenario', 'paper').value,
                'params_file': self.declare_parameter('params_file', '').value,
                'set': self.declare_parameter('set', Parameter.Type.STRING_ARRAY).value or [],
                'fill': self.declare_parameter('fill', 0.0).value,
                'speed': self.declare_parameter('speed', 0.0).value,
                'step': self.declare_parameter('step', 0.0).value,
                'duration': self.declare_parameter('duration', 0.0).value,
                'seed': self.declare_parameter('seed', -1).value,
                'mode': self.declare_parameter('mode', 'lockstep').value,
                'timeout': self.declare_parameter('timeout', 10.0).value,
                'startup_timeout': self.declare_parameter('startup_timeout', 60.0).value,
                'state_subscribers': self.declare_parameter('state_subscribers', 2).value,
                'clock_subscribers': self.declare_parameter('clock_subscribers', 1).value,
                'diagnostics_subscribers':
                    self.declare_parameter('diagnostics_subscribers', 0).value,
                'params_digest': self.declare_parameter('params_digest', '').value,
                'stats_file': self.declare_parameter('stats_file', '').value,
                'trajectory_file': self.declare_parameter('trajectory_file', '').value,
                'progress_period': self.declare_parameter('progress_period', 1.0).value,
                'diagnostics_period': self.declare_parameter('diagnostics_period', 1.0).value,
                'input_timeout': self.declare_parameter('input_timeout', 0.2).value,
            }
            if p['mode'] not in MODES:
                raise NodeError(f'plant parameter mode must be one of {MODES}, got {p["mode"]!r}')
            for key in ('timeout', 'startup_timeout', 'input_timeout'):
                if not p[key] > 0:
                    raise NodeError(f'plant parameter {key} must be > 0 s, got {p[key]!r}')
            self.p = p
            self.stop = stop
            self.scenario = _scenario_from_parameters(p)
            params = self.scenario.params
            if p['params_digest'] and params.digest() != p['params_digest']:
                raise NodeError(f'vehicle parameters digest {params.digest()} differs from the '
                                f'expected params_digest {p["params_digest"]!r}')
            self.clock = StepClock(self.scenario.dt)
            model = build_model(params, self.scenario.speed)
            self.dplant = discretize(model, self.scenario.dt)
            n = self.scenario.n_steps
            self.realtime = p['mode'] == 'realtime'
            self.validity = ValidityMonitor(model)
            self.stepper = PlantStepper(self.dplant, n, hold=self.realtime,
                                        record=bool(p['trajectory_file']), dt=self.scenario.dt,
                                        monitor=self.validity)
            self.stats = LoopStats(n, self.scenario.dt)
            self.diag_from = 0    # first state of the next loop diagnostics window
            self.diag_late = 0    # late / lost answers reported so far
            self.diag_lost = 0
            qos = graph_qos()
            self.state_codec = JointStateCodec(layout.DOF_NAMES, ('position', 'velocity'))
            self.state_pub = self.create_publisher(JointState, STATE_TOPIC, qos)
            self.clock_pub = self.create_publisher(Clock, CLOCK_TOPIC, qos)
            self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, qos)
            self.force_sub = self.create_subscription(
                JointState, JACK_FORCE_TOPIC, self.on_force, qos, raw=True)
            self.track_sub = self.create_subscription(
                JointState, TRACK_TOPIC, self.on_track, qos, raw=True)
            self.counts = {'published': {STATE_TOPIC: 0, CLOCK_TOPIC: 0, DIAGNOSTICS_TOPIC: 0},
                           'received': {JACK_FORCE_TOPIC: 0, TRACK_TOPIC: 0}}
            self.started = False
            self.cpu_start = 0.0
            self.cpu_loop: float | None = None  # CPU s of this process during the loop
            self.error: str | None = None
            self.t_start = 0.0
            self.t_sent = 0.0          # wall time the current state was published
            self.next_due = math.inf   # realtime: when step k+1 is due
            self.next_progress = math.inf
            self.next_diag = math.inf
            self.next_validity = 0.0   # validity status: first at once, then rate-limited
            self.validity_reported = 0  # flagged steps at the last validity status
            self.validity_final_sent = False
            self.last_force_time = math.inf  # realtime: monotonic time of the last accepted force
            self.jacks_passive = False  # realtime: no force within input_timeout
            self.warming_up = False     # realtime: waiting for the answer to state 0
            self.input_events: list[dict[str, Any]] = []
            self.get_logger().info(
                f'plant ready: scenario {self.scenario.name}, {p["mode"]}, '
                f'V = {self.scenario.speed:.6g} m/s, dt = {self.scenario.dt:g} s, '
                f'N = {n} steps ({self.scenario.duration:g} s), params {params.digest()[:12]}')

        # -------------------------------------------------------- lifecycle
        def start(self) -> None:
            """Wait until the graph is connected, then publish state 0."""
            t0 = time.monotonic()
            missing = wait_for_matches(
                self, [(self.state_pub, int(self.p['state_subscribers'])),
                       (self.clock_pub, int(self.p['clock_subscribers'])),
                       (self.diag_pub, int(self.p['diagnostics_subscribers']))],
                [(self.force_sub, 1), (self.track_sub, 1)],
                timeout=float(self.p['startup_timeout']), stop=self.stop)
            if self.stop is not None and self.stop:
                return
            if missing:
                raise NodeError(
                    f'graph not connected after {self.p["startup_timeout"]:g} s: '
                    f'{"; ".join(missing)} (state: controller + actuator [+ recorder]; '
                    f'clock: track [+ recorder]; jack_force: actuator; track: track node)')
            self.started = True
            self.cpu_start = cpu_seconds()
            self.get_logger().info(f'graph connected after {time.monotonic() - t0:.2f} s')
            now = time.perf_counter()
            self.t_start = now
            self.next_progress = time.monotonic() + float(self.p['progress_period'] or math.inf)
            self.next_diag = (time.monotonic() + float(self.p['diagnostics_period'])
                              if self.realtime and self.p['diagnostics_period'] > 0 else math.inf)
            self.publish_state()
            if self.realtime:
                # the pacing starts when state 0 is answered (at most input_timeout
                # later): the chain's first message is slow (DDS and Python warm-up),
                # and a late start would make states 1, 2, ... queue behind it
                self.next_due = time.monotonic() + float(self.p['input_timeout'])
                self.warming_up = True
                self.last_force_time = time.monotonic()

        def finished(self) -> bool:
            done = self.stepper.finished or self.error is not None
            if done and self.cpu_loop is None and self.started:
                self.cpu_loop = cpu_seconds() - self.cpu_start
            return done

        def close(self) -> int:
            """Wait for acknowledgements, write statistics/trajectory; return the exit code."""
            wait_for_acks(self, (self.state_pub, self.clock_pub, self.diag_pub))
            summary = self.summary()
            if self.p['stats_file']:
                write_json(self.p['stats_file'], summary)
            if self.p['trajectory_file'] and self.started:
                # wall times (perf_counter, s) of each state's publish and its answer
                self.stepper.save(self.p['trajectory_file'], self.scenario.dt,
                                  wall_published=self.stats.published,
                                  wall_answered=self.stats.answered)
            if self.started:
                s = summary['loop']
                rate = s['achieved_rate_hz']
                self.get_logger().info(
                    f'plant done: {s["states_published"]} states, '
                    f'{rate:.0f} steps/s' if rate else 'plant done')
            if self.error:
                print(f'plant: error: {self.error}', file=sys.stderr, flush=True)
                return 1
            return 0

        def summary(self) -> dict[str, Any]:
            return {'node': self.get_name(), 'mode': self.p['mode'],
                    'n_steps': self.stepper.n_steps, 'dt': self.scenario.dt,
                    'last_step': self.stepper.k, 'finished': self.stepper.finished,
                    'error': self.error, 'counts': self.counts,
                    'stale_answers': self.stepper.stale,
                    'refused': self.stepper.refusals.summary(),
                    'validity': self.validity.summary(),
                    'input_events': list(self.input_events),
                    'params_digest': self.scenario.params.digest(),
                    'cpu_s': cpu_seconds(), 'loop_cpu_s': self.cpu_loop,
                    'loop': self.stats.summary()}

        # ---------------------------------------------------------- publish
        def publish_state(self) -> None:
            k = self.stepper.k
            x = self.stepper.x
            stamp = self.clock.stamp_ns(k)
            data = self.state_codec.encode(stamp, position=x[:layout.N_DOF],
                                           velocity=x[layout.N_DOF:])
            began = time.perf_counter()
            self.state_pub.publish(data)
            self.t_sent = time.perf_counter()  # latency counts from here, not after /clock
            self.stats.on_publish(k, self.t_sent, began)
            self.clock_pub.publish(encode_clock(stamp))
            c = self.counts['published']
            c[STATE_TOPIC] += 1
            c[CLOCK_TOPIC] += 1

        # --------------------------------------------------------- receive
        def on_force(self, data: bytes) -> None:
            self.counts['received'][JACK_FORCE_TOPIC] += 1
            accepted = self.stepper.offer_force_message(data)
            self._log_refusals(JACK_FORCE_TOPIC)
            if accepted:
                self.stats.on_answer(self.stepper.force_k, time.perf_counter())
                if self.realtime:
                    self.last_force_time = time.monotonic()
                    if self.warming_up:
                        self.warming_up = False
                        self.next_due = self.last_force_time + self.scenario.dt
                    if self.jacks_passive:
                        self._jacks_back()
                self._lockstep_advance()

        def on_track(self, data: bytes) -> None:
            self.counts['received'][TRACK_TOPIC] += 1
            accepted = self.stepper.offer_track_message(data)
            self._log_refusals(TRACK_TOPIC)
            if accepted:
                self._lockstep_advance()

        def _log_refusals(self, topic: str) -> None:
            for line in self.stepper.refusals.take_log():  # once per kind
                self.get_logger().error(f'refusing {topic} message ({line}); further ones of '
                                        f'this kind are only counted')

        # ------------------------------------------------- input faults
        def _jacks_passive_now(self, now: float) -> None:
            self.jacks_passive = True
            self.stepper.drop_force()
            waited = now - self.last_force_time
            message = (f'no applied force on {JACK_FORCE_TOPIC} for {waited:.3f} s (actuator node '
                       f'missing or silent) at step {self.stepper.k}: jacks treated as passive '
                       f'(zero force)')
            self.input_events.append({'event': 'jacks_passive', 'step': self.stepper.k})
            self.get_logger().warning(message)
            self._input_status('WARN', message)

        def _jacks_back(self) -> None:
            self.jacks_passive = False
            message = (f'applied forces on {JACK_FORCE_TOPIC} again from step '
                       f'{self.stepper.force_k}: jacks active')
            self.input_events.append({'event': 'jacks_back', 'step': self.stepper.force_k})
            self.get_logger().info(message)
            self._input_status('OK', message)

        def _input_status(self, level: str, message: str) -> None:
            values = {'step': self.stepper.k, 'jacks_passive': self.jacks_passive,
                      'last_force_step': self.stepper.force_k,
                      'last_track_step': self.stepper.track_k,
                      'refused': self.stepper.refusals.total}
            publish_diagnostic(self.diag_pub, self, level, message, values,
                               stamp_ns=self.clock.stamp_ns(self.stepper.k),
                               name='tankcar/plant/inputs')
            self.counts['published'][DIAGNOSTICS_TOPIC] += 1

        def _check_validity(self, final: bool = False) -> None:
            """Validity status: at a new flag at once, else at most every diagnostics_period."""
            v = self.validity
            new = v.take_new()
            for name in new:
                self.get_logger().warning(
                    f'model validity: {name} at step {v.first_step[name]} (t = '
                    f'{v.first_step[name] * self.scenario.dt:.6g} s): '
                    + ('wheelset lateral displacement beyond the flange clearance '
                       f'{v.clearance:g} m (flange contact; the linear contact model no longer '
                       'holds)' if 'flange' in name else
                       f'Y/Q beyond the limit {v.limit:g} (Nadal)'))
            now = time.monotonic()
            if not (new or final) and now < self.next_validity:
                return  # runs every step once flagged: skip the sum until a report is due
            flagged = int(v.steps.sum())
            due = now >= self.next_validity and flagged > self.validity_reported
            if not (new or due or (final and v.any)):
                return
            self.next_validity = now + float(self.p['diagnostics_period'] or 1.0)
            self.validity_reported = flagged
            names = [n for n, c in zip(v.names, v.steps) if c]
            message = (f'model outside its validity at step {self.stepper.k}: '
                       f'{", ".join(names)}' + (' (run summary)' if final else ''))
            publish_diagnostic(self.diag_pub, self, 'WARN', message, v.values(),
                               stamp_ns=self.clock.stamp_ns(self.stepper.k),
                               name='tankcar/plant/validity')
            self.counts['published'][DIAGNOSTICS_TOPIC] += 1

        def _lockstep_advance(self) -> None:
            if self.realtime or not self.started or not self.stepper.ready:
                return
            if self.stepper.advance():
                self.publish_state()
            self._after_step()

        def _after_step(self) -> None:
            if self.validity_final_sent:
                return
            if self.stepper.finished:
                self.validity_final_sent = True
                self._check_validity(final=True)
            elif self.validity.any:
                self._check_validity()

        # ------------------------------------------------------- deadlines
        def lean_deadline(self) -> float | None:
            if not self.started:
                return None
            if self.realtime:
                due = self.next_due
                in_flight = self.stepper.in_flight
                if in_flight and self.stepper.k >= self.stepper.n_steps:
                    due += REALTIME_LAST_ANSWER_WAIT  # no busy wait at the end
                return min(due, housekeeping_due(self.next_progress, self.next_diag, in_flight))
            return min(time.monotonic() + 0.5, self.next_progress)  # timeout checks

        def lean_tick(self, now: float) -> None:
            if self.realtime and now >= self.next_due and not self.stepper.finished:
                # the last state gets a little longer for its answer (row N of
                # the record, and no false "lost" count at the end)
                waiting_last = (self.stepper.k >= self.stepper.n_steps
                                and self.stepper.in_flight
                                and now < self.next_due + REALTIME_LAST_ANSWER_WAIT)
                if self.warming_up:  # state 0 unanswered within input_timeout: go on
                    self.warming_up = False
                    self.next_due = now
                if not waiting_last:
                    self.next_due += self.scenario.dt
                    if now - self.next_due > 1.0:  # fell > 1 s behind: resynchronise
                        self.next_due = now + self.scenario.dt
                    if (not self.jacks_passive
                            and now - self.last_force_time > float(self.p['input_timeout'])):
                        self._jacks_passive_now(now)
                    if self.stepper.advance():
                        self.publish_state()
                    self._after_step()
            if not self.realtime and not self.stepper.finished:
                waited = time.perf_counter() - self.t_sent
                if waited > self.p['timeout']:
                    self.error = self._timeout_message(waited)
            if self.realtime and now < housekeeping_due(
                    self.next_progress, self.next_diag, self.stepper.in_flight):
                return
            if now >= self.next_progress:
                self.next_progress = now + float(self.p['progress_period'])
                self._log_progress()
            if now >= self.next_diag:
                self.next_diag = now + float(self.p['diagnostics_period'])
                self._publish_loop_diagnostics()

        def _timeout_message(self, waited: float) -> str:
            k = self.stepper.k
            missing = []
            if self.stepper.force_k != k:
                missing.append(f'{JACK_FORCE_TOPIC} (actuator node; last answered step: '
                               f'{self.stepper.force_k if self.stepper.force_k >= 0 else "none"})')
            if self.stepper.track_k != k:
                missing.append(f'{TRACK_TOPIC} (track node)')
            refused = self.stepper.refusals
            extra = ('; refused meanwhile: ' + ', '.join(
                f'{n} x {kind} (first: {refused.first[kind]})'
                for kind, n in refused.counts.items())) if refused.total else ''
            return (f'lockstep stalled at step {k} (t = {k * self.scenario.dt:.6g} s): no answer '
                    f'within {waited:.1f} s on {" and ".join(missing)}{extra}')

        def _log_progress(self) -> None:
            k, n = self.stepper.k, self.stepper.n_steps
            wall = time.perf_counter() - self.t_start
            rate = k / wall if wall > 0 else 0.0
            self.get_logger().info(
                f'progress t={k * self.scenario.dt:.3f}/{self.scenario.duration:.3f} s '
                f'step {k}/{n} ({rate:.0f} steps/s)')

        def _publish_loop_diagnostics(self) -> None:
            # the states since the last report (the newest may be in flight);
            # late / lost answers are counted since the start
            k = self.stepper.k
            s = self.stats.summary(self.diag_from, k)
            self.diag_from = k
            self.diag_late += s['answers_late']
            self.diag_lost += s['answers_lost']
            values = {
                'step': k, 'achieved_rate_hz': s['achieved_rate_hz'],
                'period_p99_s': s['period_s']['p99'], 'jitter_p99_s': s['period_jitter_s']['p99'],
                'latency_p50_s': s['latency_s']['p50'], 'latency_p99_s': s['latency_s']['p99'],
                'answers_late': self.diag_late, 'answers_lost': self.diag_lost}
            late = self.diag_late
            level = 'OK' if late == 0 else 'WARN'
            publish_diagnostic(self.diag_pub, self, level,
                               f'realtime loop at step {self.stepper.k}: '
                               f'{(s["achieved_rate_hz"] or 0):.0f} Hz, {late} late answers',
                               values, stamp_ns=self.clock.stamp_ns(self.stepper.k),
                               name='tankcar/plant/loop')
            self.counts['published'][DIAGNOSTICS_TOPIC] += 1

    return Plant()


def main(args: Sequence[str] | None = None) -> int:
    """Run the plant node (``ros2 run tankcar_sim plant``); return the exit code."""
    return run_node(make_plant_node, args, name='plant')


if __name__ == '__main__':
    sys.exit(main())
