r"""Offline simulation of the tank car: one run (reference) and batches.

**The loop** is :mod:`tankcar_sim.simulation.loop` (the ROS graph reproduces
exactly its sequence across processes)::

    for k = 0 .. N:                        t_k = k dt
        u_cmd[k] = controller.output(k, x[k])   tankcar_lqr.controllers: Passive (0) or StaticGain (-K x)
        u_app[k] = jack.step(u_cmd[k])     tankcar_sim.simulation.actuator.JackActuator
        w[k]     = track sample k          TrackExcitation.sample on t_k = k dt, layout.disturbance_vector
        x[k+1]   = step(plant, x[k], u_app[k], w[k])   tankcar_sim.simulation.discrete.step   (k < N)

Row ``k`` of a trajectory is ``(t_k, x[k], u_cmd[k], u_app[k], w[k])``.
"Passive" means no jack force at all (``u_cmd = u_app = 0``): the passive
controller commands zeros, and the jack turns a zero command into exactly
zero force.

:func:`simulate` (one run, ``x`` shaped ``(44,)``) is the **reference**
(the ROS lockstep graph reproduces it bit for bit); its arithmetic is fixed.

:func:`simulate_batch` advances many realisations and any set of cars together.
Its default ``method='auto'`` is ``'fast'`` where that is exact (a linear
plant, static gains only) and ``'exact'`` otherwise (the nonlinear contact,
dynamic and output-feedback cars such as ``lqg`` and ``skyhook``: their
controller state is kept per column, and each column reads its own sensor
noise, :class:`tankcar_sim.vehicle.sensors.SensorColumns`).
The ``'fast'`` engine uses that the loop is linear while no
jack limit is engaged (so it is chosen only for a linear plant and
static-gain controllers, and refuses anything else by name): the passive car is ``x_{k+1} = A_d x_k + G_d w_k``,
the active car the closed loop of state and jack force
(:func:`closed_loop_matrix`), each one in-place BLAS ``gemm`` per step for
all columns; every 256 steps the jack forces are checked against the rate
and force limits, and from the first step at which a limit would engage the
exact loop above (``control_law``, :class:`JackActuator`, plant step) takes
over for the rest of that block (and the next, if a limit clipped).
``method='exact'`` runs the loop above every step (:class:`~tankcar_sim.simulation.loop.ClosedLoop`,
any plant and controller). Both agree with
:func:`simulate` to rounding, not bit for bit (``gemm`` summation order,
closed-loop matrix products, track samples taken in chunks by TRACK's batch
path): documented bound 1e-8 relative, measured ~1e-13 on the paper
scenario (peaks, final states, jack peaks; ``tests/sim/test_sim_fast.py``,
``benchmarks/bench_sim.py``). In the paper scenario no limit ever engages
(peak jack force 19 kN of 60 kN, peak rate 37 kN/s of 1 MN/s), so the whole
run takes the fast path. A batch's results depend on its inputs, ``chunk``
and number of realisations only (BLAS rounds a column by the matrix width),
hence the fixed lane groups of :mod:`tankcar_sim.montecarlo.study`.

Memory (float64): a recorded single run holds ``(44 + 4 + 4 + 48 + n_out + 1)``
numbers per step (~1.3 kB/step with the 56 outputs; the 68 s paper run at
1 ms ~ 90 MB per car). A batch never stores full trajectories: per column it
keeps streaming peak statistics (``3 n_out`` numbers) and, if asked, every
``decimate``-th sample (``44 + n_out`` numbers per column). Its working set is
one chunk of ``chunk`` steps, independent of the run length: per realisation
and chunk step the track samples (TRACK's values and rates plus the
step-major ``w``) and ``G_d w``, twice (two reused buffer sets, one filled
by the prefetch thread), plus the active car's states and jack forces:
measured peak RSS growth 55 MB for 10 and 227 MB for 40 realisations at
``chunk = 2000`` (~5.6 MB per realisation); with the default chunk
(:func:`auto_chunk`: 3000 steps up to 54 realisations, shorter beyond)
195 MB for 25, 496 MB for 100 and 645 MB for 200 realisations.
"""
from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tankcar_lqr.controllers import Controller, Passive, StaticGain

from tankcar_ros import blas
from tankcar_sim.vehicle import layout
from tankcar_sim.simulation.actuator import JackActuator, JackParams, first_limit_step
from tankcar_sim.simulation.contact_batch import (_W_BLOCK, ContactStepMatrices, _Car, _contact_outputs, _Kernel,
                                                  _LinearPart, track_quantities)
from tankcar_sim.simulation.contact_batch import supports as supports_fast_nonlinear
from tankcar_sim.simulation import gemm as _blas
from tankcar_sim.simulation.discrete import DiscretePlant, step, term_name
from tankcar_sim.simulation.loop import ClosedLoop, SimulationError, Trajectory, require_linear, run_loop
from tankcar_sim.vehicle.outputs import OutputMap

__all__ = ['SimulationError', 'CONTROLLERS', 'car_controller', 'BATCH_METHODS', 'Trajectory', 'BatchResult',
           'TrackBatch', 'OutputSelection', 'closed_loop_matrix', 'auto_chunk', 'simulate',
           'run_scenario', 'simulate_batch', 'excitation_w', 'save_trajectory',
           'load_trajectory', 'add_outputs', 'vehicle_plant', 'initial_state', 'STARTS']

#: How a run starts: ``'equilibrium'`` (default) = the quasi-static state for the track at
#: ``t = 0`` (:func:`tankcar_sim.vehicle.contact.quasi_static_state`), ``'rest'`` = ``x_0 = 0``.
STARTS: tuple[str, ...] = ('equilibrium', 'rest')


def vehicle_plant(model, dt: float):
    """Return **the** plant of a model: its ZOH at ``dt`` with the contact term of ``params.contact``.

    ``contact: linear`` gives the linear plant (``nonlinear = None``, exactly
    today's arithmetic), ``nonlinear`` the plant with
    :class:`tankcar_sim.vehicle.contact.WheelRailContact`. Every run (offline,
    batch, Monte Carlo, plant node) builds its plant here.
    """
    from tankcar_sim.simulation.discrete import discretize
    from tankcar_sim.vehicle.contact import contact_term
    return discretize(model, dt, nonlinear=contact_term(model))


def initial_state(model, plant, w0: np.ndarray, start: str = 'equilibrium') -> np.ndarray:
    """Return the run's ``x_0`` for the track excitation ``w0`` (48,) or (48, batch) at ``t = 0``.

    Args:
        model: the tank-car model.
        plant: the plant (its ``nonlinear`` term enters the equilibrium).
        w0: excitation at ``t = 0``.
        start: one of :data:`STARTS`.

    With the nonlinear contact the equilibrium is found by Newton's method
    (:func:`~tankcar_sim.vehicle.contact.quasi_static_state`). Where it does
    not converge (about 2 % of the paper track's realizations: a flange just at
    contact with saturated creep, where the Jacobian jumps), the column is
    **relaxed**: the plant itself is stepped on the frozen track (values of
    ``w0``, rates zero, no jack force) from the best estimate -- dynamic
    relaxation, the car settling onto its equilibrium under its own damping --
    in rounds of :data:`RELAX_STEPS` steps, after each of which Newton is
    restarted from the relaxed displacements, up to :data:`RELAX_MAX_STEPS`.
    The result is the same equation's root (residual within the tolerance),
    only reached from another start.

    Raises:
        SimulationError: an unknown ``start``; no equilibrium found after the
            relaxation (names the columns and residuals).
    """
    if start not in STARTS:
        raise SimulationError(f'unknown start {start!r}; choose from {", ".join(STARTS)}')
    w0 = np.asarray(w0, dtype=float)
    if start == 'rest':
        return np.zeros((layout.N_STATES,) + w0.shape[1:])
    from tankcar_sim.vehicle.contact import QuasiStaticError, quasi_static_state
    term = getattr(plant, 'nonlinear', None)
    try:
        return quasi_static_state(model, w0, term)
    except QuasiStaticError as exc:
        failed = exc
    single = w0.ndim == 1
    wb = w0.reshape(layout.N_DISTURBANCES, -1)
    q = failed.q.copy()
    cols = failed.columns
    ws = wb[:, cols].copy()
    ws[1::2] = 0.0      # the frozen track: each channel's value, its rate zero
    x = np.concatenate([q[:, cols], np.zeros_like(q[:, cols])])
    u = np.zeros((layout.N_JACKS, cols.size))
    steps = 0
    while True:
        for _ in range(RELAX_STEPS):
            x = step(plant, x, u, ws)
        steps += RELAX_STEPS
        try:
            q[:, cols] = quasi_static_state(model, wb[:, cols], term, guess=x[:layout.N_DOF])[:layout.N_DOF]
            break
        except QuasiStaticError as exc:
            if steps >= RELAX_MAX_STEPS:
                raise SimulationError(f'no quasi-static state for the track at t = 0 after Newton, hybrid '
                                      f'Powell and {steps} relaxation steps: {exc}') from exc
    x0 = np.concatenate([q, np.zeros_like(q)])
    return x0[:, 0] if single else x0


#: Plant steps per relaxation round of :func:`initial_state` (2 s at 1 ms: the wheelsets'
#: and bogies' modes settle; the slosh pendulum does not need to, Newton finishes it).
RELAX_STEPS = 2000
#: Most relaxation steps before :func:`initial_state` gives up (30 s at 1 ms).
RELAX_MAX_STEPS = 30000

#: Rows per output-statistics sub-chunk (bounds the (rows, n_cols, n_out) buffer).
_STATS_ROWS = 256

#: Controller choices: 'lqr' = digital state feedback through the jacks, 'passive' = u = 0.
CONTROLLERS: tuple[str, ...] = ('passive', 'lqr')


def _check_K(K: np.ndarray | None) -> np.ndarray | None:
    if K is None:
        return None
    K = np.asarray(K, dtype=float)
    if K.shape != (layout.N_JACKS, layout.N_STATES) or not np.all(np.isfinite(K)):
        raise SimulationError(
            f'gain K must be finite with shape ({layout.N_JACKS}, {layout.N_STATES}), got {K.shape}')
    return np.ascontiguousarray(K)


def car_controller(controller: str | Controller, K: np.ndarray | None = None) -> Controller:
    """Return the controller of a car: ``'passive'``, ``'lqr'`` (``StaticGain(K)``) or a ready controller.

    Args:
        controller: a name of :data:`CONTROLLERS` or a ``tankcar_lqr.controllers.Controller``.
        K: (4, 44) gain for ``'lqr'``.

    Raises:
        SimulationError: unknown name, ``'lqr'`` without a gain, malformed gain.
    """
    if not isinstance(controller, str):
        return controller
    if controller not in CONTROLLERS:
        raise SimulationError(f'unknown controller {controller!r}; choose from {", ".join(CONTROLLERS)}')
    if controller == 'passive':
        return Passive(layout.N_JACKS, layout.N_STATES)
    K = _check_K(K)
    if K is None:
        raise SimulationError("controller 'lqr' needs a gain K")
    return StaticGain(K, name='lqr')


def simulate(plant: DiscretePlant, w: np.ndarray, K: np.ndarray | None = None,
             jack_params: JackParams | None = None, x0: np.ndarray | None = None,
             controller: str | None = None) -> Trajectory:
    """Run the reference loop (:func:`tankcar_sim.simulation.loop.run_loop`) with a passive or LQR car.

    Args:
        plant: discrete plant.
        w: (n, 48) excitation, row k = w[k] at t_k = k dt (n >= 1 samples;
            the run has n - 1 steps).
        K: (4, 44) state-feedback gain for ``u_cmd = control_law(K, x)``
            (``StaticGain``); ``None`` = passive.
        jack_params: jack model for the active car (required when ``K`` given).
        x0: initial state (44,) (default zeros: the car at rest on the
            straight, undisturbed track).
        controller: label stored in the trajectory (default from ``K``).

    Returns:
        The :class:`Trajectory` (without outputs).

    Raises:
        SimulationError: shapes, missing jack parameters, non-finite inputs.
    """
    K = _check_K(K)
    if K is not None and jack_params is None:
        raise SimulationError('an active run (K given) needs jack_params')
    ctrl = car_controller('passive' if K is None else 'lqr', K)
    jack = JackActuator(jack_params, plant.dt, n=layout.N_JACKS) if jack_params is not None else None
    traj = run_loop(plant, ctrl, jack, w, x0=x0)
    if controller:
        traj.controller = controller
    return traj


def excitation_w(excitation, n_samples: int, dt: float) -> np.ndarray:
    """Excitation rows ``w[k]``, k = 0..n_samples-1, from ``TrackExcitation.sample``.

    Args:
        excitation: a ``TrackExcitation`` (4 axles).
        n_samples: number of samples on ``t_k = k dt``.
        dt: step, s.

    Returns:
        (n_samples, 48) in ``layout.DISTURBANCE_NAMES`` order.
    """
    values, rates = excitation.sample(n_samples, dt)
    return layout.disturbance_vector(values, rates)


def add_outputs(traj: Trajectory, model) -> Trajectory:
    """Fill ``traj.outputs`` with :func:`tankcar_sim.vehicle.outputs.compute_outputs` (applied forces).

    Returns:
        ``traj`` (modified in place).
    """
    from tankcar_sim.vehicle.outputs import OUTPUT_NAMES, OUTPUT_UNITS, compute_outputs
    traj.outputs = np.asarray(compute_outputs(model, traj.x, traj.u_applied, traj.w), dtype=float)
    traj.output_names = tuple(OUTPUT_NAMES)
    traj.output_units = {n: OUTPUT_UNITS.get(n, '') for n in OUTPUT_NAMES}
    return traj


def run_scenario(scenario, controller: str | Controller = 'lqr', K: np.ndarray | None = None,
                 jack_params: JackParams | None = None, model=None,
                 plant: DiscretePlant | None = None, excitation=None,
                 outputs: bool = True, start: str = 'equilibrium', sensors=None) -> Trajectory:
    """Simulate a :class:`tankcar_sim.simulation.scenario.Scenario` with one controller.

    Args:
        scenario: the scenario (vehicle, speed, dt, duration, track).
        controller: ``'lqr'`` (needs ``K``), ``'passive'``, or a
            ``tankcar_lqr.controllers.Controller`` (then ``K`` is not used).
        K: (4, 44) gain (from a gains file / ``design_gains``).
        jack_params: jack model (default: packaged ``config/actuator.yaml``).
        model, plant, excitation: reuse already built objects (else built
            from the scenario; the plant by :func:`vehicle_plant`).
        outputs: compute the output quantities.
        start: :data:`STARTS`; ``'equilibrium'`` starts from the quasi-static
            state for the track at ``t = 0`` (the plant node does the same).
        sensors: the sensor model a ``measures == 'sensors'`` controller reads
            (default: :func:`tankcar_sim.vehicle.sensors.build_sensor_model`
            of the scenario's model, packaged sensors file and its seed).

    Returns:
        The trajectory with ``t_k = k dt``, k = 0..N.

    Raises:
        SimulationError: unknown controller or missing gain.
    """
    ctrl = car_controller(controller, K)
    if model is None:
        from tankcar_sim.vehicle.model import build_model
        model = build_model(scenario.params, scenario.speed)
    if plant is None:
        plant = vehicle_plant(model, scenario.dt)
    if excitation is None:
        excitation = scenario.track()
    if jack_params is None:
        from tankcar_sim.simulation.actuator import load_jack_params
        jack_params = load_jack_params()
    w = excitation_w(excitation, scenario.n_steps + 1, scenario.dt)
    if ctrl.measures == 'sensors' and sensors is None:
        from tankcar_sim.vehicle.sensors import build_sensor_model
        sensors = build_sensor_model(model)
    x0 = initial_state(model, plant, w[0], start)
    traj = run_loop(plant, ctrl, JackActuator(jack_params, plant.dt, n=layout.N_JACKS), w, x0=x0,
                    sensors=sensors if ctrl.measures == 'sensors' else None)
    traj.meta = {'scenario': scenario.describe(), 'controller': ctrl.name, 'start': start,
                 'contact': getattr(scenario.params, 'contact', 'linear'),
                 'jack': {'time_constant_s': jack_params.time_constant,
                          'rate_limit_N_per_s': jack_params.rate_limit,
                          'force_limit_N': jack_params.force_limit}}
    if ctrl.measures == 'sensors':
        traj.meta['sensors'] = dict(sensors.provenance)
    if outputs:
        add_outputs(traj, model)
    return traj


# ---------------------------------------------------------------- batch

#: The batch's output evaluation is the one output map's (former name).
OutputSelection = OutputMap


@dataclass
class BatchResult:
    """Result of :func:`simulate_batch`.

    Attributes:
        columns: per column ``(realization, controller)``.
        output_names: output quantity names.
        peak_abs, peak_max, peak_min: (n_cols, n_out) streaming max |y|, max y, min y.
        jack_peak_abs: (n_cols,) max |applied jack force|, N.
        t_decimated: (m,) sample times of the decimated record (or ``None``).
        x_decimated: (m, 44, n_cols) decimated states (or ``None``).
        outputs_decimated: (m, n_out, n_cols) decimated outputs (or ``None``).
        final_state: (44, n_cols) state at the last sample.
        n_steps, dt: run length and step.
        exact_steps: samples at which the active columns were advanced by the
            exact per-step loop (control law, jack, plant step): all of them
            with ``method='exact'``; with ``'fast'`` those from a step at which
            a jack limit would engage (0 if none ever does).
    """

    columns: list[tuple[int, str]]
    output_names: tuple[str, ...]
    peak_abs: np.ndarray
    peak_max: np.ndarray
    peak_min: np.ndarray
    jack_peak_abs: np.ndarray
    t_decimated: np.ndarray | None
    x_decimated: np.ndarray | None
    outputs_decimated: np.ndarray | None
    final_state: np.ndarray
    n_steps: int
    dt: float
    exact_steps: int = 0

    def column(self, realization: int, controller: str) -> int:
        """Index of the column for ``(realization, controller)``.

        Raises:
            KeyError: not in this batch.
        """
        try:
            return self.columns.index((realization, controller))
        except ValueError:
            raise KeyError(f'batch has no column ({realization}, {controller!r})') from None

    def peak(self, name: str, realization: int, controller: str) -> float:
        """Peak |output ``name``| of one column."""
        return float(self.peak_abs[self.column(realization, controller),
                                   self.output_names.index(name)])


class TrackBatch:
    """Many irregularity realisations of the paper track, sampled together.

    Wraps :func:`tankcar_track.presets.paper_track_batch` (TRACK's fast batch
    path: one chirp-z plan, shared geometry channels). Realisation ``r``
    equals ``paper_track(speed, axle_offsets, seed, r, **overrides)`` to
    ~1e-12 of the signal amplitude.

    Args:
        speed: V, m/s.
        axle_offsets: axle distances behind wheelset 1, m.
        seed: irregularity seed.
        realizations: realisation indices.
        **overrides: ``paper_track`` overrides.
    """

    def __init__(self, speed: float, axle_offsets: Sequence[float], seed: int,
                 realizations: Sequence[int], **overrides: Any) -> None:
        self.speed = float(speed)
        self.axle_offsets = tuple(float(d) for d in axle_offsets)
        self.seed = int(seed)
        self.realizations = tuple(int(r) for r in realizations)
        if not self.realizations:
            raise SimulationError('TrackBatch needs at least one realization')
        self.overrides = dict(overrides)

    def __len__(self) -> int:
        return len(self.realizations)

    def sample(self, n_steps: int, dt: float, t0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """``(values, rates)`` each (R, n_steps, 4, len(CHANNELS)) on ``t0 + k dt``."""
        from tankcar_track.presets import paper_track_batch
        return paper_track_batch(self.speed, self.axle_offsets, self.seed, self.realizations,
                                 n_steps, dt, t0, **self.overrides)

    def sample_step_major(self, n_steps: int, dt: float, t0: float = 0.0,
                          out: np.ndarray | None = None) -> np.ndarray:
        """:meth:`sample` as ``w`` (n_steps, R, 4, len(CHANNELS), 2), value then rate, into ``out`` if given.

        The same numbers (TRACK's step-major fill); this layout is the batch
        loop's, so no second pass reorders them.
        """
        from tankcar_track.presets import paper_track_batch_step_major
        return paper_track_batch_step_major(self.speed, self.axle_offsets, self.seed, self.realizations,
                                            n_steps, dt, t0, out=out, **self.overrides)

    @classmethod
    def from_scenario(cls, scenario, realizations: Sequence[int]) -> 'TrackBatch':
        """Return the realisations ``realizations`` of ``scenario``'s track (its seed and overrides)."""
        from tankcar_sim.simulation.scenario import _track_kwargs
        return cls(scenario.speed, scenario.params.axle_offsets, scenario.seed, realizations,
                   **_track_kwargs(scenario.transition_start_time, scenario.track_overrides))


def _batch_w(excitations, n: int, dt: float, k0: int) -> np.ndarray:
    """(n_real, n, 48) excitation rows k0 .. k0+n-1 of every realisation."""
    return np.ascontiguousarray(np.swapaxes(_batch_w_step_major(excitations, n, dt, k0), 0, 1))


def _batch_w_step_major(excitations, n: int, dt: float, k0: int,
                        out: np.ndarray | None = None) -> np.ndarray:
    """(n, n_real, 48) excitation rows k0 .. k0+n-1, step-major for the batch loop.

    Same element order as ``layout.disturbance_vector`` (per wheelset, per
    channel: value then rate), written straight into the step-major buffer
    ``out`` (allocated if ``None``).
    """
    n_real = len(excitations)
    if out is None:
        out = np.empty((n, n_real, layout.N_DISTURBANCES))
    if isinstance(excitations, TrackBatch):
        excitations.sample_step_major(n, dt, t0=k0 * dt, out=out.reshape(n, n_real, layout.N_WHEELSETS, -1, 2))
        return out
    for r, exc in enumerate(excitations):
        values, rates = exc.sample(n, dt, t0=k0 * dt)
        out[:, r] = layout.disturbance_vector(values, rates)
    return out


#: Largest automatic chunk, steps (:func:`auto_chunk`).
AUTO_CHUNK_MAX = 3000

#: Smallest automatic chunk, steps.
AUTO_CHUNK_MIN = 250

#: Bytes per realisation and step of each of TRACK's per-chunk arrays (values, rates).
_TRACK_SAMPLE_BYTES = layout.N_DISTURBANCES // 2 * 8

#: Per-chunk arrays above glibc's largest dynamic mmap threshold (32 MiB) are
#: mapped fresh and zeroed on every chunk; stay a little below it.
_CHUNK_ARRAY_BYTES = 30 << 20


def auto_chunk(n_real: int) -> int:
    """Default chunk of :func:`simulate_batch` for ``n_real`` realisations.

    ``min(AUTO_CHUNK_MAX, 30 MiB / (n_real * 192 B))``, at least
    ``AUTO_CHUNK_MIN``: the largest chunk whose track samples (TRACK returns
    fresh value and rate arrays of 192 B per realisation and step each) stay
    below glibc's 32 MiB mmap threshold, so their memory is reused instead of
    mapped and zeroed anew every chunk (measured at 100 realisations: 3000
    steps 1.5 s system time per 20 s simulated, 1500 steps 0.5 s). Long
    chunks make TRACK's FFTs cheap, hence the upper bound.

    Raises:
        SimulationError: ``n_real`` < 1.
    """
    if isinstance(n_real, bool) or not isinstance(n_real, (int, np.integer)) or n_real < 1:
        raise SimulationError(f'auto_chunk needs n_real >= 1, got {n_real!r}')
    cap = _CHUNK_ARRAY_BYTES // (int(n_real) * _TRACK_SAMPLE_BYTES)
    return int(max(AUTO_CHUNK_MIN, min(AUTO_CHUNK_MAX, cap)))


#: Batch engines of :func:`simulate_batch` (module doc of the function); ``'auto'`` picks
#: ``'fast'`` where it is exact (linear plant, static gains only), else ``'exact'``.
BATCH_METHODS: tuple[str, ...] = ('auto', 'fast', 'exact')

#: Steps per jack-limit check of the fast batch path: after a block in which a
#: jack limit engaged, the next block is run on the exact loop.
_FAST_BLOCK = 256

#: Relative margin below a jack limit under which an exact block counts as unclipped.
_CLIP_MARGIN = 1e-9

_GEMM: Any = None

def _np_gemm(MF: np.ndarray, S: np.ndarray, i0: int, i1: int) -> None:
    """``S[i+1] += S[i] M^T`` for ``i = i0 .. i1-1`` with numpy (stand-in for the compiled BLAS recursion)."""
    for i in range(i0, i1):
        S[i + 1] += S[i] @ MF.T


def _blas_recur(MF: np.ndarray, S: np.ndarray, i0: int, i1: int) -> None:
    """``S[i+1] += S[i] M^T`` by :func:`tankcar_sim.simulation.gemm.recur`: one compiled call for all steps.

    ``MF`` is ``M`` in Fortran order (``MF.T`` C-ordered, no copy); the
    by-reference scalars are fresh per call, so concurrent calls share nothing.
    """
    _blas.recur(_blas.DGEMM, MF.T, S, i0, i1, *_blas.GemmArgs().tuple())


def _inplace_gemm() -> Any:
    """Return the recursion ``gemm(MF, S, i0, i1)`` of the fast engines: compiled BLAS ``dgemm``, else numpy.

    It does ``S[i+1] += S[i] M^T`` for ``i = i0 .. i1-1`` in place (rows
    pre-filled with the inputs), ``MF`` being ``M`` in Fortran order.

    The fast recursion runs one product per step and car; a compiled loop
    over SciPy's BLAS routine (:mod:`tankcar_sim.simulation.gemm`) costs one
    Python call per block instead of one per step (the same routine and
    arguments as SciPy's ``dgemm`` wrapper: the same bits). Checked once on a
    small case, because a call that silently missed the buffer would lose
    the update.
    """
    global _GEMM
    if _GEMM is None:
        recur: Any = _np_gemm
        try:
            M = np.arange(1.0, 5.0).reshape(2, 2)
            s = np.ones((2, 3, 2))
            _blas_recur(np.asfortranarray(M), s, 0, 1)
            if np.array_equal(s[1], 1.0 + np.ones((3, 2)) @ M.T):
                recur = _blas_recur
        except Exception:  # pragma: no cover - any BLAS or numba trouble: numpy path
            pass
        _GEMM = recur
    return _GEMM


class _PeakStats:
    """Streaming peak statistics and the decimated record of a batch."""

    def __init__(self, n_cols: int, n_out: int, decimate: int | None, dt: float) -> None:
        self.peak_abs = np.zeros((n_cols, n_out))
        self.peak_max = np.full((n_cols, n_out), -np.inf)
        self.peak_min = np.full((n_cols, n_out), np.inf)
        self.jack_peak = np.zeros(n_cols)
        self.decimate = decimate
        self.dt = dt
        self.keep_t: list[np.ndarray] = []
        self.keep_x: list[np.ndarray] = []
        self.keep_y: list[np.ndarray] = []

    def add(self, Y: np.ndarray, cols: slice) -> None:
        """Fold outputs ``Y`` (rows, len(cols), n_out) of columns ``cols`` into the peaks."""
        y_max = Y.max(axis=0)
        y_min = Y.min(axis=0)
        # max |y| = max(max y, -min y) exactly (also for inf and NaN), one pass fewer
        pa = self.peak_abs[cols]
        np.maximum(pa, y_max, out=pa)
        np.maximum(pa, -y_min, out=pa)
        np.maximum(self.peak_max[cols], y_max, out=self.peak_max[cols])
        np.minimum(self.peak_min[cols], y_min, out=self.peak_min[cols])

    def record(self, k_first: int, rows: int, outputs: Any, states: Any) -> None:
        """Keep the decimated samples among ``k_first .. k_first+rows-1``.

        ``outputs(idx)`` / ``states(idx)`` return the (len(idx), n_out, n_cols)
        outputs and (len(idx), 44, n_cols) states of the sub-chunk rows ``idx``.
        """
        idx = np.flatnonzero((np.arange(k_first, k_first + rows) % self.decimate) == 0)
        if idx.size:
            self.keep_t.append((k_first + idx) * self.dt)
            self.keep_x.append(states(idx))
            self.keep_y.append(outputs(idx))

    def add_jack(self, cols: slice, forces: np.ndarray) -> None:
        """Fold applied jack forces (rows, len(cols), 4) into the jack peaks."""
        if forces.shape[0]:
            np.maximum(self.jack_peak[cols], np.abs(forces).max(axis=(0, 2)), out=self.jack_peak[cols])

    def result(self, columns: list[tuple[int, str]], out_names: tuple[str, ...],
               final: np.ndarray, n_steps: int, exact_steps: int) -> 'BatchResult':
        dec = bool(self.decimate)
        return BatchResult(
            columns=columns, output_names=out_names, peak_abs=self.peak_abs,
            peak_max=self.peak_max, peak_min=self.peak_min, jack_peak_abs=self.jack_peak,
            t_decimated=np.concatenate(self.keep_t) if dec else None,
            x_decimated=np.concatenate(self.keep_x) if dec else None,
            outputs_decimated=np.concatenate(self.keep_y) if dec else None,
            final_state=final, n_steps=n_steps, dt=self.dt, exact_steps=exact_steps)


def closed_loop_matrix(plant: DiscretePlant, K: np.ndarray, jack: JackActuator) -> np.ndarray:
    r"""Transition matrix of the active car while no jack limit is engaged.

    With the augmented state :math:`z_k = [x_k;\ F_{k-1}]` (44 states, then the
    4 jack forces of the previous step) the loop of the module doc, with the
    unclipped jack :math:`F_k = a F_{k-1} + b\,(-K x_k)`, is linear:

    .. math::

        z_{k+1} = \begin{bmatrix} A_d - b B_d K & a B_d \\ -b K & a I \end{bmatrix} z_k
                  + \begin{bmatrix} G_d \\ 0 \end{bmatrix} w_k ,

    and the force applied over step ``k`` is the last block of :math:`z_{k+1}`.

    Args:
        plant: discrete plant.
        K: (4, 44) gain.
        jack: the jack model (its lag coefficients ``a``, ``b``).

    Returns:
        (48, 48) matrix.
    """
    nx, nu = layout.N_STATES, layout.N_JACKS
    Acl = np.empty((nx + nu, nx + nu))
    Acl[:nx, :nx] = plant.Ad - jack.b * (plant.Bd @ K)
    Acl[:nx, nx:] = jack.a * plant.Bd
    Acl[nx:, :nx] = -jack.b * K
    Acl[nx:, nx:] = jack.a * np.eye(nu)
    return Acl


class _ActiveCar:
    """Fast propagation of a static-gain car's columns with the exact loop as fallback.

    Blocks of :data:`_FAST_BLOCK` steps are propagated with the linear
    closed-loop recursion (:func:`closed_loop_matrix`), then the forces are
    checked: if one would exceed the rate or force limit (or is not finite) at
    step ``s``, everything from ``s`` on in that block is recomputed with the
    reference loop (:class:`~tankcar_sim.simulation.loop.ClosedLoop`:
    controller, :meth:`JackActuator.step`, plant step), and the next block too
    if a limit actually clipped there. Without an engaged limit the two agree
    to rounding, so the result is the reference loop's to rounding.
    """

    def __init__(self, plant: DiscretePlant, controller: Controller, jack_params: JackParams,
                 n_real: int, n_steps: int, gemm: Any) -> None:
        self.plant = plant
        self.controller = controller
        self.n_steps = n_steps
        self.jack = JackActuator(jack_params, plant.dt, n=layout.N_JACKS, batch=n_real)
        self.AclF = np.asfortranarray(closed_loop_matrix(plant, controller.static_gain, self.jack))
        self.max_delta = self.jack.max_delta
        self.force_limit = jack_params.force_limit
        self.gemm = gemm
        self.exact_next = False
        self.exact_steps = 0

    def _violation(self, Z: np.ndarray, i0: int, i1: int, margin: float = 0.0) -> int | None:
        """First step in ``i0 .. i1-1`` whose force breaks a limit (or is not finite), else None."""
        s = first_limit_step(Z, i0, i1, layout.N_STATES, self.max_delta * (1.0 - margin),
                             self.force_limit * (1.0 - margin))
        return None if s < 0 else int(s)

    def _exact(self, Z: np.ndarray, W: np.ndarray, k0: int, i0: int, i1: int) -> bool:
        """Run the reference loop for chunk rows ``i0 .. i1-1`` (samples ``k0 + i``); True if a limit clipped."""
        nx = layout.N_STATES
        loop = ClosedLoop(self.plant, self.controller, self.jack, self.n_steps,
                          x0=Z[i0, :, :nx].T, k0=k0 + i0)
        self.jack.reset(np.ascontiguousarray(Z[i0, :, nx:].T))   # continue from the force reached
        # (rows, 44 | 4, R) views of Z: x_k into rows i, the applied force into rows i + 1
        done = loop.run(np.swapaxes(W[i0:i1], 1, 2), x_out=np.swapaxes(Z[i0:i1, :, :nx], 1, 2),
                        u_applied_out=np.swapaxes(Z[i0 + 1:i1 + 1, :, nx:], 1, 2))
        Z[i0 + done, :, :nx] = loop.state.x.T   # the state after the last step (x_N again at the end)
        self.exact_steps += i1 - i0
        return self.jack.n_rejected > 0 or self._violation(Z, i0, i1, _CLIP_MARGIN) is not None

    def run(self, Z: np.ndarray, GW: np.ndarray, W: np.ndarray, k0: int, m: int) -> None:
        """Advance ``Z`` rows 0 .. m (row 0 = initial state; ``GW[1:m+1]`` = ``G_d w``, ``W`` the chunk)."""
        for i0 in range(0, m, _FAST_BLOCK):
            i1 = min(i0 + _FAST_BLOCK, m)
            if self.exact_next:
                self.exact_next = self._exact(Z, W, k0, i0, i1)
                continue
            _prefill(Z, GW, i0, i1)
            self.gemm(self.AclF, Z, i0, i1)
            s = self._violation(Z, i0, i1)
            if s is not None:
                self.exact_next = self._exact(Z, W, k0, s, i1)


def _prefill(S: np.ndarray, GW: np.ndarray, i0: int, i1: int) -> None:
    """Pre-fill rows ``i0 + 1 .. i1`` of a car's states with their inputs: ``G_d w``, and 0 in any jack columns.

    The fast recursions then add the car's step to them in place.
    """
    nx = GW.shape[2]
    S[i0 + 1:i1 + 1, :, :nx] = GW[i0 + 1:i1 + 1]
    if S.shape[2] > nx:
        S[i0 + 1:i1 + 1, :, nx:] = 0.0


def _commands_nothing(controller: Controller) -> bool:
    """Tell whether a controller's law is exactly ``u = 0`` (a zero static gain): the passive car."""
    K = controller.static_gain
    return K is not None and not np.any(K)


def _batch_cars(controllers: Sequence[str | Controller], K: np.ndarray | None,
                jack_params: JackParams | None) -> dict[str, Controller]:
    """Return the batch's controllers by car name (from names of :data:`CONTROLLERS` or controllers)."""
    specs = tuple(controllers)
    if not specs:
        raise SimulationError('simulate_batch needs at least one controller')
    cars: dict[str, Controller] = {}
    for spec in specs:
        ctrl = car_controller(spec, K)
        if ctrl.name in cars:
            raise SimulationError(f'controllers must have distinct names, {ctrl.name!r} is given twice')
        if not _commands_nothing(ctrl) and not isinstance(jack_params, JackParams):
            raise SimulationError(f'{ctrl.name!r} columns need jack_params (JackParams), '
                                  f'got {type(jack_params).__name__}')
        cars[ctrl.name] = ctrl
    return cars


def _batch_sensors(cars: dict[str, Controller], excitations, model, sensors: Any,
                   sensor_seeds: Sequence[int] | None) -> dict[str, Any]:
    """Return ``{car: SensorColumns}`` for the cars that measure ``'sensors'`` (see :func:`simulate_batch`).

    Raises:
        SimulationError: sensors needed but neither ``sensors`` nor ``model``
            given; a column count or seed count that is not the batch's.
    """
    from tankcar_sim.vehicle.sensors import SensorColumns, SensorError, build_sensor_model, realization_seed
    sensing = [c for c, ctrl in cars.items() if ctrl.measures == 'sensors']
    if not sensing:
        return {}
    n_real = len(excitations)
    if sensors is None:
        if model is None:
            raise SimulationError(f'car {sensing[0]!r} measures sensors: simulate_batch needs sensors=... '
                                  'or the model (for the packaged sensor model)')
        sensors = build_sensor_model(model)
    try:
        if isinstance(sensors, SensorColumns):
            if sensor_seeds is not None:
                raise SimulationError('give sensor_seeds or SensorColumns, not both')
            base, seeds = sensors, list(sensors.seeds)
        elif sensor_seeds is not None:
            base, seeds = sensors, list(sensor_seeds)
        else:
            reals = excitations.realizations if isinstance(excitations, TrackBatch) else range(n_real)
            base, seeds = sensors, [realization_seed(sensors.seed, r) for r in reals]
        if len(seeds) != n_real:
            raise SimulationError(f'{len(seeds)} sensor seeds/columns for {n_real} realizations')
        # one object for every sensing car: its noise is a function of (seed, k) only
        columns = base if isinstance(base, SensorColumns) else SensorColumns(base, seeds)
        return {c: columns for c in sensing}
    except SensorError as exc:
        raise SimulationError(str(exc)) from None


def simulate_batch(plant: DiscretePlant, excitations, n_steps: int,
                   K: np.ndarray | None = None, jack_params: JackParams | None = None,
                   controllers: Sequence[str | Controller] = ('passive', 'lqr'), model=None,
                   decimate: int | None = None, chunk: int | None = None,
                   prefetch: bool = True, quantities: Sequence[str] | None = None,
                   method: str = 'auto', blas_threads: int | None = 1,
                   start: str | None = None, sensors: Any = None,
                   sensor_seeds: Sequence[int] | None = None) -> BatchResult:
    r"""Advance all realisations x controllers together, one matrix product per step and car.

    Columns are ordered ``[(r, c) for c in controllers for r in realisations]``;
    both cars of a realisation see the same ``w``. Internally states are rows
    (columns x states) and ``G_d W`` is formed per chunk in one product.

    ``method='auto'`` (default) is ``'fast'`` for a linear plant whose cars
    all have a static gain (passive, ``lqr``), else ``'exact'`` (a nonlinear
    contact, or a dynamic/output-feedback car such as ``lqg`` or ``skyhook``).

    ``method='fast'``: the passive car is ``x_{k+1} = A_d x_k + G_d
    w_k``, one in-place BLAS call per step for all its columns; the active car
    is the linear closed loop of :func:`closed_loop_matrix` (state and jack
    force together) while no jack limit is engaged, checked every
    :data:`_FAST_BLOCK` steps, with the exact loop (``control_law``, batched
    :class:`JackActuator`) from the first step at which a limit would engage.
    Output quantities are then evaluated from the recorded states in large
    products per sub-chunk. It agrees with ``method='exact'`` (the loop of the
    module doc per step: control law, jack, plant step) and with
    :func:`simulate` to rounding: relative differences ~1e-13, documented
    bound 1e-8 (``docs/validation.md``).

    ``method='exact'`` runs :class:`~tankcar_sim.simulation.loop.ClosedLoop`
    per car on all columns at once: any controller (a dynamic one keeps its
    state per column) and any plant. A car that measures ``'sensors'`` reads
    :class:`~tankcar_sim.vehicle.sensors.SensorColumns`: column ``r`` with the
    seed ``sensor_seeds[r]``, by default
    :func:`~tankcar_sim.vehicle.sensors.realization_seed` ``(sensors.seed, r)``
    of its realisation index ``r`` (``excitations.realizations`` of a
    :class:`TrackBatch`, else the position 0 .. R-1), so its noise and bias
    are a single run's with ``sensors.with_seed(that seed)`` bit for bit,
    whatever the batch width or order.

    Results are deterministic for given inputs, ``chunk`` and number of
    realisations; a column's last bits may change with the batch width (BLAS
    blocking), hence the fixed lane groups of :mod:`tankcar_sim.montecarlo.study`.

    The next chunk's track samples and ``G_d W`` are computed in a background
    thread while the current chunk is simulated (FFT and BLAS release the GIL),
    into one of two reused buffer sets (fresh pages cost more than the step).

    Args:
        plant: discrete plant.
        excitations: a :class:`TrackBatch` (fast) or a sequence of
            ``TrackExcitation`` (one per realisation), sampled on
            ``t_k = k dt`` in chunks via ``sample(n, dt, t0 = k0 dt)``.
        n_steps: N; samples k = 0..N are evaluated.
        K: gain for the ``'lqr'`` columns.
        jack_params: jack model for the columns of every car but the passive one.
        controllers: names of :data:`CONTROLLERS` or ``tankcar_lqr.controllers``
            controllers (distinct names; columns are named by them): static
            gains, dynamic controllers, controllers on the sensors. The
            fast engine takes static gains only (and a linear plant).
        model: ``TankCarModel`` for the output quantities (``None`` = state
            peaks only: outputs are then the 44 states).
        decimate: keep every ``decimate``-th sample (``None`` = peaks only).
        chunk: steps per chunk (bounds the working memory, module doc);
            ``None`` = :func:`auto_chunk` of the number of realisations.
            Results depend on it in the last bits (product blocking).
        prefetch: sample the next chunk's track in a background thread.
        quantities: output names to keep statistics of (default: all
            ``OUTPUT_NAMES``; fewer is faster). Ignored without ``model``.
        method: ``'auto'``, ``'fast'`` or ``'exact'`` (:data:`BATCH_METHODS`). With the
            nonlinear contact ``'fast'`` is :mod:`tankcar_sim.simulation.contact_batch` (the
            same ETD2RK step compiled over the columns, exact to rounding; one sub-step
            only); ``'auto'`` takes ``'fast'`` wherever it is exact (static gains; a linear
            plant or the contact term with one sub-step).
        blas_threads: OpenBLAS threads while the batch runs (restored after;
            ``None`` = leave as is). One is fastest: the batch runs its own
            two threads, and BLAS threads on top only spin.
        start: :data:`STARTS`; ``'equilibrium'`` (needs ``model``) starts each
            column from the quasi-static state for its track at ``t = 0``;
            ``None`` = ``'equilibrium'`` with a model, ``'rest'`` without one
            (state peaks of a bare plant).
        sensors: the instruments of the cars that measure ``'sensors'``: a
            :class:`~tankcar_sim.vehicle.sensors.SensorModel` (default: the
            packaged one of ``model``, :func:`~tankcar_sim.vehicle.sensors.build_sensor_model`)
            or ready :class:`~tankcar_sim.vehicle.sensors.SensorColumns` of R columns.
        sensor_seeds: noise and bias seed per realisation (R), instead of the
            :func:`~tankcar_sim.vehicle.sensors.realization_seed` default.

    Returns:
        The :class:`BatchResult`.

    Raises:
        SimulationError: invalid arguments; ``method='fast'`` for a nonlinear
            plant other than the contact term or a controller without a static gain
            (named); a sensor car without a model or sensors.
    """
    if method not in BATCH_METHODS:
        raise SimulationError(f'unknown batch method {method!r}; choose from {", ".join(BATCH_METHODS)}')
    cars = _batch_cars(controllers, K, jack_params)
    if method == 'auto':
        exact_fast = plant.is_linear or supports_fast_nonlinear(plant)
        method = 'fast' if exact_fast and all(c.static_gain is not None for c in cars.values()) else 'exact'
    nonlinear_fast = method == 'fast' and supports_fast_nonlinear(plant)
    if method == 'fast':
        term = getattr(plant, 'nonlinear', None)
        if term is not None and not nonlinear_fast and hasattr(term, 'rows'):
            raise SimulationError(f"simulate_batch(method='fast') is exact for the contact term "
                                  f"{term_name(term)!r} with one sub-step only; this plant has "
                                  f"{getattr(term, 'substeps', None)!r}: use method='exact' or 'auto'")
        # the nonlinear contact has its own fast engine (simulation.contact_batch): check the controllers only
        require_linear(None if nonlinear_fast else plant, list(cars.values()), "simulate_batch(method='fast')")
    n_real = len(excitations)
    if n_real < 1:
        raise SimulationError('simulate_batch needs at least one excitation')
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 0:
        raise SimulationError(f'n_steps must be an int >= 0, got {n_steps!r}')
    n_steps = int(n_steps)
    if chunk is None:
        chunk = auto_chunk(n_real)
    if isinstance(chunk, bool) or not (isinstance(chunk, int) and chunk >= 1):
        raise SimulationError(f'chunk must be an int >= 1, got {chunk!r}')
    if decimate is not None and (isinstance(decimate, bool)
                                 or not (isinstance(decimate, int) and decimate >= 1)):
        raise SimulationError(f'decimate must be None or an int >= 1, got {decimate!r}')
    columns = [(r, c) for c in cars for r in range(n_real)]
    blocks = {c: slice(i * n_real, (i + 1) * n_real) for i, c in enumerate(cars)}
    selection = OutputMap(model, quantities) if model is not None else None
    out_names = selection.names if selection is not None else layout.STATE_NAMES
    stats = _PeakStats(len(columns), len(out_names), decimate, plant.dt)
    if blas_threads is not None and (isinstance(blas_threads, bool) or not isinstance(blas_threads, int)
                                     or blas_threads < 1):
        raise SimulationError(f'blas_threads must be None or an int >= 1, got {blas_threads!r}')
    if start is None:
        start = 'rest' if model is None else 'equilibrium'
    if start not in STARTS:
        raise SimulationError(f'unknown start {start!r}; choose from {", ".join(STARTS)}')
    if start == 'equilibrium' and model is None:
        raise SimulationError("simulate_batch(start='equilibrium') needs the model")

    def start_of(w0: np.ndarray) -> np.ndarray:
        return initial_state(model, plant, w0, start)
    columns_of = _batch_sensors(cars, excitations, model, sensors, sensor_seeds)
    with blas.blas_threads(blas_threads):
        if method == 'exact':
            final, exact_steps = _run_exact(plant, excitations, n_steps, cars, jack_params, blocks,
                                            selection, stats, chunk, prefetch, start_of, columns_of)
        else:   # static gains only: no sensor columns
            run = _run_fast_contact if nonlinear_fast else _run_fast
            final, exact_steps = run(plant, excitations, n_steps, cars, jack_params, blocks, selection,
                                     stats, chunk, prefetch, start_of)
    return stats.result(columns, out_names, final, n_steps, exact_steps)


class _Prefetch:
    """Track samples ``W`` and ``G_d W`` per chunk, the next one computed in a background thread.

    ``get(ci)`` returns ``(W, GW)`` for chunk ``ci``: ``W`` (m, R, 48)
    step-major and ``GW`` (m + 1, R, 44) with ``GW[i + 1] = G_d w_i`` (row 0
    free for the caller's initial state). With a thread there are two reused
    buffer sets: chunk ``ci + 1`` is filled while ``ci`` is in use, so the
    caller must be done with chunk ``ci - 1`` (and have copied what it keeps)
    before asking for ``ci``.
    """

    def __init__(self, plant: DiscretePlant, excitations, starts: list[int], n_samples: int,
                 chunk: int, prefetch: bool, gw: bool = True) -> None:
        self.excitations = excitations
        self.starts = starts
        self.n_samples = n_samples
        self.dt = plant.dt
        self.GdT = np.ascontiguousarray(plant.Gd.T)
        m = min(chunk, n_samples)
        n_real = len(excitations)
        self.chunk = chunk
        self.pool = None
        if prefetch and len(starts) > 1:
            from concurrent.futures import ThreadPoolExecutor
            self.pool = ThreadPoolExecutor(max_workers=1)
        n_buf = 2 if self.pool else 1
        self.W = [np.empty((m, n_real, layout.N_DISTURBANCES)) for _ in range(n_buf)]
        self.GW = [np.empty((m + 1, n_real, layout.N_STATES)) if gw else None for _ in range(n_buf)]
        self.pending = self.pool.submit(self._fill, 0) if self.pool else None

    def _fill(self, ci: int) -> tuple[np.ndarray, np.ndarray]:
        k0 = self.starts[ci]
        m = min(self.chunk, self.n_samples - k0)
        b = ci % len(self.W)
        W = _batch_w_step_major(self.excitations, m, self.dt, k0, out=self.W[b][:m])
        if self.GW[b] is None:   # the exact engine steps with w itself
            return W, None
        GW = self.GW[b][:m + 1]
        np.matmul(W.reshape(-1, layout.N_DISTURBANCES), self.GdT,
                  out=GW[1:].reshape(-1, layout.N_STATES))
        return W, GW

    def get(self, ci: int) -> tuple[np.ndarray, np.ndarray]:
        if self.pool is None:
            return self._fill(ci)
        W, GW = self.pending.result()
        if ci + 1 < len(self.starts):
            self.pending = self.pool.submit(self._fill, ci + 1)
        return W, GW

    def close(self) -> None:
        if self.pool:
            self.pool.shutdown(wait=True, cancel_futures=True)


def _outputs(selection: OutputSelection | None, stats: _PeakStats, blocks: dict[str, slice],
             k0: int, W: np.ndarray, views: dict[str, Any], r0: int, r1: int) -> None:
    """Output statistics of chunk rows ``r0 .. r1-1`` in sub-chunks of :data:`_STATS_ROWS` rows.

    ``views[c](j0, j1, lin)`` returns ``(x, lin)`` of controller ``c`` for
    chunk rows ``j0 .. j1-1``: the states (rows, R, 44) and, if ``lin``, the
    affine output part ``C_x x + D_u u`` (rows, R, n_lin) as a new array.
    Rows are independent, so the statistics do not depend on how a chunk's
    rows are split into calls (the engines call this per block of steps,
    while the block's states are still in the cache).
    """
    n_cols = sum(b.stop - b.start for b in blocks.values())
    for j0 in range(r0, r1, _STATS_ROWS):
        j1 = min(j0 + _STATS_ROWS, r1)
        wpart = selection.w_part_rows(W[j0:j1]) if selection is not None else None
        xs: dict[str, np.ndarray] = {}
        ys: dict[str, np.ndarray] = {}
        for c, blk in blocks.items():
            x, lin = views[c](j0, j1, selection is not None)
            if selection is None:
                y = x
            else:
                lin += wpart
                if selection.contact is not None:
                    selection.apply_contact(lin, x, W[j0:j1])
                y = selection.from_linear(lin)
            stats.add(y, blk)
            xs[c], ys[c] = x, y
        if stats.decimate:
            def gather(parts: dict[str, np.ndarray], idx: np.ndarray) -> np.ndarray:
                first = next(iter(parts.values()))
                out = np.empty((idx.size, first.shape[-1], n_cols))
                for c, blk in blocks.items():
                    out[:, :, blk] = np.swapaxes(parts[c][idx], 1, 2)
                return out

            stats.record(k0 + j0, j1 - j0, lambda idx: gather(ys, idx), lambda idx: gather(xs, idx))


def _run_fast(plant, excitations, n_steps, cars, jack_params, blocks, selection, stats,
              chunk, prefetch, start_of, sensors=None) -> np.ndarray:
    """Return the ``'fast'`` engine (see :func:`simulate_batch`; static gains, linear plant).

    Returns:
        The final state (44, n_cols) and the number of exact-loop steps.
    """
    del sensors   # static gains measure the state
    nx = layout.N_STATES
    n_real = len(excitations)
    n_samples = n_steps + 1
    gemm = _inplace_gemm()
    AdF = np.asfortranarray(plant.Ad)
    active = {c: _ActiveCar(plant, ctrl, jack_params, n_real, n_steps, gemm)
              for c, ctrl in cars.items() if not _commands_nothing(ctrl)}
    passive = [c for c in cars if c not in active]
    m_max = min(chunk, n_samples)
    Z = {c: np.empty((m_max + 1, n_real, nx + layout.N_JACKS)) for c in active}
    z_last = {c: np.zeros((n_real, nx + layout.N_JACKS)) for c in active}
    # the last passive car overwrites the chunk's G_d W in place; any other gets its own buffer
    Xp_buf = {c: np.empty((m_max + 1, n_real, nx)) for c in passive[:-1]}
    x_last = {c: np.zeros((n_real, nx)) for c in passive}
    starts = list(range(0, n_samples, chunk))
    feed = _Prefetch(plant, excitations, starts, n_samples, chunk, prefetch)
    final = np.empty((len(blocks) * n_real, nx))
    try:
        for ci, k0 in enumerate(starts):
            W, GW = feed.get(ci)
            m = W.shape[0]
            if ci == 0:      # every car of a realisation starts from the same state
                x0 = start_of(W[0].T).T
                for c in z_last:
                    z_last[c][:, :nx] = x0
                for c in x_last:
                    x_last[c][:] = x0
            views: dict[str, Any] = {}
            for c, car in active.items():
                Za = Z[c][:m + 1]
                Za[0] = z_last[c]
                car.run(Za, GW, W, k0, m)        # reads GW before the passive car overwrites it
                z_last[c] = Za[m].copy()
                final[blocks[c]] = Za[m - 1, :, :nx]
                stats.add_jack(blocks[c], Za[1:m + 1, :, nx:])

                def active_view(j0: int, j1: int, lin: bool, Za: np.ndarray = Za):
                    x = Za[j0:j1, :, :nx]
                    if not lin:
                        return x, None
                    y = selection.x_part_rows(Za[j0:j1])           # [x; F] rows: C_x reads x
                    return x, selection.add_u_part_rows(y, Za[j0 + 1:j1 + 1], nx)
                views[c] = active_view
            for c in passive:
                if c in Xp_buf:
                    Xp = Xp_buf[c][:m + 1]
                    _prefill(Xp, GW, 0, m)
                else:
                    Xp = GW                   # the passive states overwrite their inputs in place
                Xp[0] = x_last[c]
                gemm(AdF, Xp, 0, m)
                x_last[c] = Xp[m].copy()
                final[blocks[c]] = Xp[m - 1]

                def passive_view(j0: int, j1: int, lin: bool, Xp: np.ndarray = Xp):
                    x = Xp[j0:j1]
                    if not lin:
                        return x, None
                    return x, selection.x_part_rows(x)
                views[c] = passive_view
            _outputs(selection, stats, blocks, k0, W, views, 0, m)
    finally:
        feed.close()
    return final.T.copy(), sum(car.exact_steps for car in active.values())


def _run_exact(plant, excitations, n_steps, cars, jack_params, blocks, selection, stats,
               chunk, prefetch, start_of, sensors=None) -> np.ndarray:
    """Return the ``'exact'`` engine: the reference loop (:class:`ClosedLoop`) per car, all columns at once.

    ``sensors`` maps each car that measures ``'sensors'`` to its
    :class:`~tankcar_sim.vehicle.sensors.SensorColumns`; the controllers keep
    their state per column ((n_c, R), allocated by the controller at the
    first measurement).

    Returns:
        The final state (44, n_cols) and the number of exact-loop steps.
    """
    nx, nu = layout.N_STATES, layout.N_JACKS
    n_real = len(excitations)
    n_samples = n_steps + 1
    starts = list(range(0, n_samples, chunk))
    feed = _Prefetch(plant, excitations, starts, n_samples, chunk, prefetch, gw=False)
    loops = None
    m_max = min(chunk, n_samples)
    Xs_buf = {c: np.empty((m_max, nx, n_real)) for c in cars}
    Us_buf = {c: np.zeros((m_max, nu, n_real)) for c in cars}
    final = np.empty((len(blocks) * n_real, nx))
    try:
        for ci, k0 in enumerate(starts):
            W, _ = feed.get(ci)
            m = W.shape[0]
            if loops is None:   # every car of a realisation starts from the same state
                x0 = start_of(W[0].T)
                loops = {c: ClosedLoop(plant, ctrl, JackActuator(jack_params, plant.dt, n=nu, batch=n_real)
                                       if jack_params is not None else None, n_steps, x0=x0.copy(),
                                       sensors=(sensors or {}).get(c))
                         for c, ctrl in cars.items()}
            views: dict[str, Any] = {}
            for c, loop in loops.items():
                # the loop's (rows, 44, R) layout, seen as the engine's (rows, R, 44)
                Xs, Us = Xs_buf[c][:m], Us_buf[c][:m]
                loop.run(np.swapaxes(W, 1, 2), x_out=Xs, u_applied_out=Us)
                Xr, Ur = np.swapaxes(Xs, 1, 2), np.swapaxes(Us, 1, 2)
                final[blocks[c]] = Xr[m - 1]
                if not _commands_nothing(cars[c]):
                    stats.add_jack(blocks[c], Ur)
                views[c] = (lambda j0, j1, lin, Xr=Xr, Ur=Ur: (
                    Xr[j0:j1],
                    (np.matmul(Xr[j0:j1], selection.Cx_T) + np.matmul(Ur[j0:j1], selection.Du_T))
                    if lin else None))
            _outputs(selection, stats, blocks, k0, W, views, 0, m)
    finally:
        feed.close()
    any_active = any(not _commands_nothing(ctrl) for ctrl in cars.values())
    return final.T.copy(), (n_samples if any_active else 0)


def _run_fast_contact(plant, excitations, n_steps, cars, jack_params, blocks, selection, stats,
                       chunk, prefetch, start_of) -> tuple[np.ndarray, int]:
    """Run the ``'fast'`` batch engine for a nonlinear contact plant (module doc; static gains).

    Same arguments and chunking as ``simulate._run_fast``; the output statistics
    are the same code (``simulate._outputs``).

    Returns:
        The final state (44, n_cols) and the number of exact-loop steps.
    """
    nx, nu = layout.N_STATES, layout.N_JACKS
    n_real = len(excitations)
    n_samples = n_steps + 1
    gemm = _inplace_gemm()
    pred = ContactStepMatrices(plant)
    models: list[_Car] = []
    for c, ctrl in cars.items():
        if _commands_nothing(ctrl):
            models.append(_Car(c, pred.car(plant.Ad), None))
        else:
            act = _ActiveCar(plant, ctrl, jack_params, n_real, n_steps, gemm)
            models.append(_Car(c, pred.car(np.ascontiguousarray(act.AclF)), act))
    width = {car.name: nx + (nu if car.active is not None else 0) for car in models}
    m_max = min(chunk, n_samples)
    # the last passive car advances in the chunk's G_d W in place (as in _run_fast); any other gets a buffer
    in_place = [car.name for car in models if car.active is None][-1:]
    buf = {car.name: np.empty((m_max + 1, n_real, width[car.name])) for car in models if car.name not in in_place}
    last = {car.name: np.zeros((n_real, width[car.name])) for car in models}
    kernels: dict[tuple[str, ...], _Kernel] = {}
    starts = list(range(0, n_samples, chunk))
    feed = _Prefetch(plant, excitations, starts, n_samples, chunk, prefetch)
    final = np.empty((len(blocks) * n_real, nx))
    U = np.empty((_W_BLOCK, pred.q, n_real))
    wt = np.empty((layout.N_DISTURBANCES, n_real))
    r0 = np.repeat(pred.p0[:, None], n_real, axis=1)
    kernel_of = plant.nonlinear.column_kernel(1)
    # the views add the contact's corrections themselves (from the recorded parts)
    linear_part = None if selection is None else _LinearPart(selection)
    try:
        for ci, k0 in enumerate(starts):
            W, GW = feed.get(ci)
            m = W.shape[0]
            if ci == 0:      # every car of a realisation starts from the same state
                x0 = start_of(W[0].T).T
                for car in models:
                    last[car.name][:, :nx] = x0
            Ss = {}
            source: dict[str, list] = {car.name: [] for car in models}   # rows with recorded contact parts
            for car in models:
                S = GW if car.name in in_place else buf[car.name][:m + 1]
                S[0] = last[car.name]
                Ss[car.name] = S
            views: dict[str, Any] = {}
            for car in models:
                def view(j0: int, j1: int, lin: bool, S: np.ndarray = Ss[car.name],
                         active: bool = car.active is not None, src: list = source[car.name]):
                    x = S[j0:j1, :, :nx]
                    if not lin:
                        return x, None
                    y = selection.x_part_rows(S[j0:j1])        # [x; F] rows for the active car
                    if active:
                        selection.add_u_part_rows(y, S[j0 + 1:j1 + 1], nx)
                    _contact_outputs(selection, kernel_of, y, x, W, j0, j1, src)
                    return x, y
                views[car.name] = view
            for b0 in range(0, m, _FAST_BLOCK):
                b1 = min(b0 + _FAST_BLOCK, m)
                for car in models:     # before any car advances: the in-place car overwrites GW
                    if car.name not in in_place:
                        _prefill(Ss[car.name], GW, b0, b1)
                fast = [car for car in models if car.active is None or not car.active.exact_next]
                if fast:
                    key = tuple(car.name for car in fast)
                    if key not in kernels:
                        kernels[key] = _Kernel(pred, plant.nonlinear, fast, n_real, m_max)
                    kern = kernels[key]
                    for p, car in enumerate(fast):
                        source[car.name].append((b0, b1, kern.parts[p]))
                    for j0 in range(b0, b1, _W_BLOCK):
                        j1 = min(j0 + _W_BLOCK, b1)
                        track_quantities(W, j0, j1, *pred.w_rows, r0, U, wt)
                        kern.run([Ss[car.name] for car in fast], U, j0, j0, j1)
                for car in models:
                    act = car.active
                    if act is None:
                        continue
                    S = Ss[car.name]
                    if act.exact_next:
                        act.exact_next = act._exact(S, W, k0, b0, b1)
                    else:
                        v = act._violation(S, b0, b1)
                        if v is not None:    # the reference loop recomputes the rows from v on
                            act.exact_next = act._exact(S, W, k0, v, b1)
                            # the contact parts the kernel recorded hold for rows b0 .. v only
                            # (row v keeps its state); later rows' outputs come from their states
                            start, _, parts = source[car.name][-1]
                            source[car.name][-1] = (start, v + 1, parts)
                    stats.add_jack(blocks[car.name], S[b0 + 1:b1 + 1, :, nx:])
                # the block's outputs while its rows are in the cache
                _outputs(linear_part, stats, blocks, k0, W, views, b0, b1)
            for car in models:
                S = Ss[car.name]
                last[car.name] = S[m].copy()
                final[blocks[car.name]] = S[m - 1, :, :nx]
    finally:
        feed.close()
    return final.T.copy(), sum(car.active.exact_steps for car in models if car.active is not None)


# ---------------------------------------------------------------- files

def save_trajectory(path: str | Path, traj: Trajectory) -> Path:
    """Write ``traj`` as ``.npz``: t, x, u_command, u_applied, w, outputs and name arrays.

    Keys: ``t, x, u_command, u_applied, w, outputs, state_names, input_names,
    disturbance_names, output_names, output_units, controller, meta`` (meta
    as a JSON string).

    Returns:
        The written path.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    names = traj.output_names
    np.savez(
        path, t=traj.t, x=traj.x, u_command=traj.u_command, u_applied=traj.u_applied, w=traj.w,
        outputs=traj.outputs if traj.outputs is not None else np.zeros((len(traj), 0)),
        state_names=np.array(layout.STATE_NAMES), input_names=np.array(layout.JACK_NAMES),
        disturbance_names=np.array(layout.DISTURBANCE_NAMES),
        output_names=np.array(names, dtype=str),
        output_units=np.array([traj.output_units.get(n, '') for n in names], dtype=str),
        controller=np.array(traj.controller), meta=np.array(json.dumps(traj.meta, default=_json_default)))
    return path


def load_trajectory(path: str | Path) -> Trajectory:
    """Read a trajectory written by :func:`save_trajectory`.

    Raises:
        SimulationError: the file lacks a key or its names do not match the layout.
    """
    path = Path(path)
    with np.load(path, allow_pickle=False) as data:
        missing = {'t', 'x', 'u_command', 'u_applied', 'w'} - set(data.files)
        if missing:
            raise SimulationError(f'trajectory file {str(path)!r} lacks {sorted(missing)}')
        if 'state_names' in data.files and tuple(data['state_names']) != layout.STATE_NAMES:
            raise SimulationError(f'trajectory file {str(path)!r} has a different state layout')
        names = tuple(str(n) for n in data['output_names']) if 'output_names' in data.files else ()
        units = [str(u) for u in data['output_units']] if 'output_units' in data.files else []
        outputs = data['outputs'] if names else None
        return Trajectory(
            t=data['t'], x=data['x'], u_command=data['u_command'], u_applied=data['u_applied'],
            w=data['w'], controller=str(data['controller']) if 'controller' in data.files else '',
            outputs=outputs, output_names=names, output_units=dict(zip(names, units)),
            meta=json.loads(str(data['meta'])) if 'meta' in data.files else {})


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    return str(value)
