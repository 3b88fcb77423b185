r"""Monte Carlo studies over track-irregularity realizations, speeds and fill levels.

A *study* runs, for every *case* (speed x fill) and every realization index
``k = 0 .. runs-1``, the paper scenario with each car of the study (a car is
named by its controller, :mod:`tankcar_sim.control.cars`; default the
``passive`` and the ``lqr`` car), and keeps the peak of each reported quantity
(:data:`QUANTITIES`). Realization ``k`` is the track drawn from ``(seed, k)``;
every case uses the same tracks (common random numbers), so speeds and fills
are compared on identical track.

Work is split into batches of consecutive realizations; a Dask task advances a
whole batch with the batched engine (:class:`PaperEngine`). Results are keyed by
realization index and statistics are computed over the realizations sorted by
index, so they do not depend on worker count, batch size or completion order.
Each finished batch is stored atomically (:mod:`tankcar_sim.montecarlo.store`);
``resume=True`` continues an interrupted study. A failed batch is resubmitted
up to ``retries`` times and, if it still fails, reported in the summary; it is
never dropped silently.

Statistics per case and quantity (``q^(k)`` = peak of realization ``k``,
``n`` realizations):

.. math::

    \\bar q = \\frac{1}{n}\\sum_k q^{(k)}, \\quad
    P_{p} = \\text{percentile}_p\\{q^{(k)}\\}\\ (\\text{linear interpolation}), \\quad
    r_c^{(k)} = 100\\,\\frac{q_\\text{passive}^{(k)} - q_c^{(k)}}
                         {q_\\text{passive}^{(k)}}\\ \\%\\ \\text{(car } c \\text{, with the passive car in the study)},

and the derailment exceedance probability
``P(max_t Y/Q > limit) = #{k: q_YQ^(k) > limit} / n`` with its Wilson 95 %
interval.

This module imports no ROS; the engine and the simulation core are plain numpy.
"""
from __future__ import annotations

import logging
import math
import os
import sys
import time
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np

from tankcar_sim.montecarlo.store import (
    FIGURE_DIR, SUMMARY_FILE, BatchRecord, StoreError, StudyStore, digest, merge_records)

#: Peak quantities reported per realization, in column order (paper Tables 3-4,
#: Figs. 20-27). Wheelset and bogie roll are relative to the track cant.
QUANTITIES: tuple[str, ...] = (
    tuple(f'wheelset{j}_lateral' for j in range(1, 5))
    + tuple(f'wheelset{j}_roll' for j in range(1, 5))
    + ('bogie1_lateral', 'bogie2_lateral', 'bogie1_roll', 'bogie2_roll',
       'body_lateral', 'body_roll', 'pendulum_angle', 'wheel1left_YQ'))

#: The quantity whose exceedance of the Y/Q limit is reported.
YQ_QUANTITY = 'wheel1left_YQ'

#: Quantities whose peak is the signed maximum ``max_t y(t)`` rather than
#: ``max_t |y(t)|``: Y/Q is positive in the flange-climbing sense (the wheel
#: pushing its rail outwards, ``tankcar_sim.vehicle.outputs``); a negative Y/Q is no
#: derailment risk.
SIGNED_PEAK: frozenset[str] = frozenset({YQ_QUANTITY})

#: Default derailment limit on Y/Q (Nadal, 65 deg flange, mu = 0.5; EN 14363 R >= 250 m).
DEFAULT_YQ_LIMIT = 0.8

#: Gain modes: one LQR gain designed for every case, or the nominal-case gain everywhere.
GAIN_MODES: tuple[str, ...] = ('per-case', 'nominal')

#: Scenarios known to the default engine.
SCENARIOS: tuple[str, ...] = ('paper',)

#: Percentiles reported for every distribution.
PERCENTILES: tuple[float, ...] = (50.0, 95.0, 99.0)

_MAX_RUNS = 10_000_000  # realization index is zero-padded to 7 digits in file names


class MonteCarloError(ValueError):
    """Invalid study settings, an unreachable scheduler or an inconsistent result."""


# ---------------------------------------------------------------------------
# Study description
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Case:
    """One operating point of a study.

    Attributes:
        index: position in :attr:`StudyConfig.cases` (speed-major order).
        speed_kmh: running speed V in km/h.
        fill: tank fill fraction in (0, 1).
    """

    index: int
    speed_kmh: float
    fill: float

    @property
    def speed(self) -> float:
        """Running speed V in m/s."""
        return self.speed_kmh / 3.6

    @property
    def label(self) -> str:
        """Short human-readable name, e.g. ``40 km/h, fill 0.5``."""
        return f'{self.speed_kmh:g} km/h, fill {self.fill:g}'

    def columns(self) -> dict[str, Any]:
        """Columns that identify this case in ``runs.csv``."""
        return {'case': self.index, 'speed_kmh': self.speed_kmh, 'fill': self.fill}


@dataclass(frozen=True)
class StudyConfig:
    """Everything a study's results depend on, plus how it is cut into batches.

    Attributes:
        runs: number of realizations per case, N >= 1.
        seed: track seed S; realization k is the track drawn from (S, k).
        speeds_kmh: running speeds in km/h (each > 0).
        fills: fill fractions (each in (0, 1)).
        scenario: scenario name (:data:`SCENARIOS`).
        cars: the cars compared, named by their controller (any subset of the
            registered cars, :func:`tankcar_sim.control.cars.parse_cars`).
        gain: 'per-case' (LQR designed for each speed x fill) or 'nominal'
            (one gain designed at ``nominal_speed_kmh`` / ``nominal_fill``).
        duration: simulated time per run in s; None = the scenario's default.
        dt: time step in s (plant ZOH and discrete LQR).
        yq_limit: Y/Q limit for the exceedance probability.
        params_path: vehicle parameter file; None = packaged paper preset.
        overrides: parameter overrides as sorted (key, value) pairs.
        track_input: track-input reading (``tankcar_track.readings``) as sorted
            (key, value) pairs; empty = the scenario file's.
        nominal_speed_kmh: speed of the nominal case (gain='nominal').
        nominal_fill: fill of the nominal case (gain='nominal').
        batch_size: realizations per task (does not change results).
        retries: resubmissions of a failed batch before it is reported as failed.
    """

    runs: int
    seed: int = 0
    speeds_kmh: tuple[float, ...] = (40.0,)
    fills: tuple[float, ...] = (0.5,)
    scenario: str = 'paper'
    cars: tuple[str, ...] = ('passive', 'lqr')
    gain: str = 'per-case'
    duration: float | None = None
    dt: float = 1e-3
    yq_limit: float = DEFAULT_YQ_LIMIT
    params_path: str | None = None
    overrides: tuple[tuple[str, str], ...] = ()
    track_input: tuple[tuple[str, str], ...] = ()
    nominal_speed_kmh: float = 40.0
    nominal_fill: float = 0.5
    batch_size: int = 25
    retries: int = 2

    def __post_init__(self) -> None:
        # Normalise sequences so equal studies compare (and hash) equal.
        object.__setattr__(self, 'speeds_kmh', tuple(float(v) for v in self.speeds_kmh))
        object.__setattr__(self, 'fills', tuple(float(v) for v in self.fills))
        from tankcar_sim.control.cars import CarError, parse_cars
        try:
            object.__setattr__(self, 'cars', parse_cars(self.cars))
        except CarError as exc:
            raise MonteCarloError(str(exc)) from None
        object.__setattr__(self, 'overrides', tuple(sorted(
            (str(k), str(v)) for k, v in (self.overrides.items() if isinstance(self.overrides, Mapping)
                                          else self.overrides))))
        object.__setattr__(self, 'track_input', tuple(sorted(
            (str(k), str(v)) for k, v in (self.track_input.items() if isinstance(self.track_input, Mapping)
                                          else self.track_input))))
        _check_int('runs', self.runs, 1, _MAX_RUNS)
        _check_int('seed', self.seed, 0, 2**63 - 1)
        _check_int('batch size', self.batch_size, 1, _MAX_RUNS)
        _check_int('retries', self.retries, 0, 100)
        if not self.speeds_kmh:
            raise MonteCarloError('at least one speed is required')
        if not self.fills:
            raise MonteCarloError('at least one fill level is required')
        for v in self.speeds_kmh + (self.nominal_speed_kmh,):
            if not (math.isfinite(v) and v > 0):
                raise MonteCarloError(f'speed must be > 0 km/h, got {v!r}')
        for f in self.fills + (self.nominal_fill,):
            if not (math.isfinite(f) and 0 < f < 1):
                raise MonteCarloError(f'fill must be in (0, 1), got {f!r}')
        for name, values in (('speeds', self.speeds_kmh), ('fills', self.fills)):
            if len(set(values)) != len(values):
                raise MonteCarloError(f'{name} repeat a value: {list(values)}')
        if self.scenario not in SCENARIOS:
            raise MonteCarloError(f'unknown scenario {self.scenario!r}; known: {", ".join(SCENARIOS)}')
        if self.gain not in GAIN_MODES:
            raise MonteCarloError(f'unknown gain mode {self.gain!r}; choose {" or ".join(GAIN_MODES)}')
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise MonteCarloError(f'duration must be > 0 s, got {self.duration!r}')
        if not (math.isfinite(self.dt) and 0 < self.dt <= 0.1):
            raise MonteCarloError(f'time step must be in (0, 0.1] s, got {self.dt!r}')
        if not (math.isfinite(self.yq_limit) and self.yq_limit > 0):
            raise MonteCarloError(f'Y/Q limit must be > 0, got {self.yq_limit!r}')

    @property
    def cases(self) -> tuple[Case, ...]:
        """Speed x fill cases, speed-major, numbered from 0."""
        pairs = [(v, f) for v in self.speeds_kmh for f in self.fills]
        return tuple(Case(i, v, f) for i, (v, f) in enumerate(pairs))

    @property
    def nominal_case(self) -> Case:
        """The case the gain is designed for when ``gain == 'nominal'`` (index -1)."""
        return Case(-1, self.nominal_speed_kmh, self.nominal_fill)

    def identity(self) -> dict[str, Any]:
        """Return settings the results depend on (batch size and retries excluded)."""
        out = asdict(self)
        for key in ('batch_size', 'retries'):
            out.pop(key)
        if self.gain != 'nominal':
            out.pop('nominal_speed_kmh')
            out.pop('nominal_fill')
        out['overrides'] = dict(self.overrides)
        if self.track_input:
            out['track_input'] = dict(self.track_input)
        else:
            out.pop('track_input')  # identity of studies from before the option
        return out


def _check_int(name: str, value: Any, low: int, high: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise MonteCarloError(f'{name} must be an integer, got {value!r}')
    if value < low:
        raise MonteCarloError(f'{name} must be >= {low}, got {value!r}')
    if value > high:
        raise MonteCarloError(f'{name} must be <= {high}, got {value!r}')


# ---------------------------------------------------------------------------
# Engine interface
# ---------------------------------------------------------------------------
class Engine(Protocol):
    """What a study needs from a simulator (the default is :class:`PaperEngine`).

    The engine object and the per-case setup are pickled to the Dask workers,
    so both must be picklable and importable there.
    """

    #: Short name stored in the study identity.
    name: str
    #: Column names of the peak arrays (normally :data:`QUANTITIES`).
    quantities: tuple[str, ...]
    #: Unit of each quantity.
    units: Mapping[str, str]

    def prepare(self, config: StudyConfig, case: Case) -> Any:
        """Build the per-case setup on the client (model, discrete plant, gain)."""

    def fingerprint(self, setup: Any) -> dict[str, Any]:
        """JSON-able digest of a setup (parameters, gain, grid) for the study identity."""

    def run_batch(self, setup: Any, realizations: np.ndarray) -> dict[str, np.ndarray]:
        """Return ``{car: peaks (len(realizations), n_quantities)}`` for the study's cars, in order."""

    def run_single(self, setup: Any, realization: int) -> dict[str, np.ndarray]:
        """Return reference: ``{car: peaks (n_quantities,)}`` of one realization via the offline run."""


@dataclass(frozen=True)
class PaperSetup:
    """Everything a worker needs to simulate one case of the paper scenario.

    Attributes:
        case: the case.
        scenario: :class:`tankcar_sim.simulation.scenario.Scenario` at the case's speed and fill.
        model: :class:`tankcar_sim.vehicle.model.TankCarModel` (for the output quantities).
        plant: :class:`tankcar_sim.simulation.discrete.DiscretePlant` at ``scenario.dt``.
        cars: car name -> :class:`tankcar_sim.control.cars.BuiltCar` (the
            study's cars, controllers designed for ``gain_case``).
        jack: :class:`tankcar_sim.simulation.actuator.JackParams`.
        gain_case: the case the gain was designed for (``case`` or the nominal case).
        gains_provenance: car name -> provenance of its controller (JSON-able).
        lanes: realizations per engine call (fixed, see :class:`PaperEngine`).
        chunk: steps per chunk of the batched engine.
        sensors: the case's :class:`tankcar_sim.vehicle.sensors.SensorModel`
            (packaged sensors file and seed) when a car measures the sensors
            (``lqg``, ``skyhook``), else ``None``; realization ``k`` measures
            with :func:`tankcar_sim.vehicle.sensors.realization_seed` ``(seed, k)``.
    """

    case: Case
    scenario: Any
    model: Any
    plant: Any
    cars: Mapping[str, Any]
    jack: Any
    gain_case: Case
    gains_provenance: Mapping[str, Any]
    lanes: int
    chunk: int
    sensors: Any = None


class PaperEngine:
    """The paper scenario through ENGINE's batched offline simulation.

    :meth:`prepare` designs the LQR gain on the client (per case or once at the
    nominal case) so workers only simulate. :meth:`run_batch` advances
    realizations with :func:`tankcar_sim.simulation.simulate.simulate_batch`, all cars
    together. Any set of registered cars runs: ``passive`` and static gains
    (``lqr``) on a fast engine (the linear contact's, exact; the nonlinear
    contact's, :mod:`tankcar_sim.simulation.contact_batch`, exact to rounding,
    when the contact takes one sub-step); the output-feedback cars ``lqg`` and
    ``skyhook``, and every car when the contact takes more sub-steps, on the
    reference loop vectorised over the lane's columns (``method='exact'``), see
    :meth:`_engines`. A car that
    measures the sensors sees, in realization ``k``, the packaged sensor
    model with the seed :func:`tankcar_sim.vehicle.sensors.realization_seed`
    ``(sensors seed, k)``: its noise and bias depend on ``k`` only, and
    :meth:`run_single` (one offline run with that seed) is its reference.

    Why ``lanes``: BLAS ``gemm`` rounds a column differently depending on the
    matrix width and the column's position in it, so a realization simulated
    in a batch of 7 differs from the same one in a batch of 50 in the last
    bits. The engine therefore always simulates fixed groups of ``lanes``
    realizations ``g*lanes .. (g+1)*lanes - 1`` with realization ``k`` in
    lane ``k mod lanes``; a batch that covers part of a group still computes
    the whole group and keeps what was asked. Results are then bit-identical
    for every batch size and worker count (on workers with the same CPU
    kernel and library versions). Batch sizes that are multiples of ``lanes``
    waste nothing.

    Args:
        lanes: realizations per engine call (>= 1).
        chunk: steps per chunk in ``simulate_batch`` (memory bound, not results).
        method: ``simulate_batch`` engine, ``'fast'`` (closed-loop recursion
            with the exact jack loop wherever a limit engages, for the cars
            where it is exact: linear plant and static gains; the others run
            the exact engine, :meth:`_engines`) or ``'exact'`` (control law and
            jack every step, every car); they agree to ~1e-13.
    """

    name = 'paper-batched'
    quantities = QUANTITIES

    def __init__(self, lanes: int = 25, chunk: int = 3000, method: str = 'fast') -> None:
        from tankcar_sim.simulation.simulate import BATCH_METHODS
        _check_int('lanes', lanes, 1, 100_000)
        _check_int('chunk', chunk, 1, 10_000_000)
        if method not in BATCH_METHODS:
            raise MonteCarloError(f'unknown batch method {method!r}; choose from {", ".join(BATCH_METHODS)}')
        self.lanes = int(lanes)
        self.chunk = int(chunk)
        self.method = method

    @property
    def units(self) -> dict[str, str]:
        """Units of :data:`QUANTITIES` (from :mod:`tankcar_sim.vehicle.outputs`)."""
        from tankcar_sim.vehicle import outputs
        return {q: outputs.OUTPUT_UNITS.get(q, '') for q in self.quantities}

    def prepare(self, config: StudyConfig, case: Case) -> PaperSetup:
        """Build scenario, model, plant and gain of ``case``.

        The scenario is :func:`tankcar_sim.simulation.scenario.paper_scenario` at the
        case's speed and fill with the study's seed, dt, duration and vehicle
        parameters. With ``config.gain == 'nominal'`` the gain is designed for
        the nominal speed and fill and used unchanged in every case.

        Raises:
            MonteCarloError: the scenario or the gain design rejects a value.
        """
        from tankcar_sim.simulation.actuator import load_jack_params
        from tankcar_sim.simulation.simulate import vehicle_plant
        from tankcar_sim.vehicle.model import build_model
        scenario = self._scenario(config, case)
        model = build_model(scenario.params, scenario.speed)
        plant = vehicle_plant(model, scenario.dt)
        gain_case = case if config.gain == 'per-case' else config.nominal_case
        gain_scenario = scenario if gain_case is case else self._scenario(config, gain_case)
        cars = {c: _build_car(c, gain_scenario, model if gain_case is case else None) for c in config.cars}
        provenance = {c: dict(car.provenance) for c, car in cars.items() if car.commands}
        sensors = None
        if any(getattr(car.controller, 'measures', None) == 'sensors' for car in cars.values()):
            from tankcar_sim.vehicle.sensors import build_sensor_model
            sensors = build_sensor_model(model)   # the case's model: its speed enters H
        return PaperSetup(case=case, scenario=scenario, model=model, plant=plant, cars=cars,
                          jack=load_jack_params(), gain_case=gain_case,
                          gains_provenance=provenance, lanes=self.lanes, chunk=self.chunk,
                          sensors=sensors)

    @staticmethod
    def _scenario(config: StudyConfig, case: Case) -> Any:
        from tankcar_sim.simulation.scenario import paper_scenario
        try:
            return paper_scenario(duration=config.duration, seed=config.seed, dt=config.dt,
                                  speed_kmh=case.speed_kmh, fill=case.fill,
                                  params_path=config.params_path,
                                  overrides=dict(config.overrides) or None,
                                  track_input=dict(config.track_input) or None)
        except ValueError as exc:
            raise MonteCarloError(f'case {case.label}: {exc}') from None

    def fingerprint(self, setup: PaperSetup) -> dict[str, Any]:
        """Digest of the setup: parameter digest, gain and plant digests, grid, lanes, chunk.

        With dynamic cars also ``controller_digests`` (their ``Ac, Bc, Cc, Dc``)
        and ``sensors`` (the sensor matrices, noise and bias levels, seed and
        the per-realization seed rule); a passive/static-gain study's
        fingerprint is unchanged by them.
        """
        scenario = setup.scenario
        extra: dict[str, Any] = {}
        dynamic = {c: car.controller for c, car in setup.cars.items()
                   if car.static_gain is None and car.controller is not None}
        if dynamic:
            extra['controller_digests'] = {c: _array_digest(law.Ac, law.Bc, law.Cc, law.Dc)
                                           if all(hasattr(law, a) for a in ('Ac', 'Bc', 'Cc', 'Dc'))
                                           else repr(law) for c, law in dynamic.items()}
        if setup.sensors is not None:
            sn = setup.sensors
            extra['sensors'] = {'digest': _array_digest(sn.C, sn.D, sn.H, sn.noise_std, sn.bias_level),
                                'seed': sn.seed, 'realization_seed': 'SeedSequence([seed, 3, k]) 63 bits'}
        return {'params_digest': scenario.params.digest(),
                'gain_digests': {c: _array_digest(car.static_gain) for c, car in setup.cars.items()
                                 if car.static_gain is not None},
                'plant_digest': _array_digest(setup.plant.Ad, setup.plant.Bd, setup.plant.Gd),
                'jack': [float(setup.jack.time_constant), float(setup.jack.rate_limit),
                         float(setup.jack.force_limit)],
                'gain_case': {'speed_kmh': setup.gain_case.speed_kmh, 'fill': setup.gain_case.fill},
                'dt': scenario.dt, 'n_steps': scenario.n_steps,
                'track_overrides': {k: repr(v) for k, v in dict(scenario.track_overrides).items()},
                # Chunk boundaries change the summation blocks of the batched
                # products, so they are part of what makes results bit-identical.
                'lanes': setup.lanes, 'chunk': setup.chunk,
                # The batch engine's arithmetic (and, for 'fast', its limit-check
                # blocks) is part of the last bits too.
                **self._engine_arithmetic(), **extra}

    def _engine_arithmetic(self) -> dict[str, Any]:
        from tankcar_sim.simulation import simulate
        out: dict[str, Any] = {'batch_method': self.method}
        if self.method == 'fast':
            out['fast_block'] = simulate._FAST_BLOCK
        return out

    def run_batch(self, setup: PaperSetup, realizations: np.ndarray) -> dict[str, np.ndarray]:
        """Peaks of every car's runs of ``realizations``.

        The peak is ``max_t |y(t)|``, for :data:`SIGNED_PEAK` quantities ``max_t y(t)``.

        Returns:
            ``{car: (len(realizations), len(QUANTITIES))}`` in the study's car order.
        """
        from tankcar_sim.simulation.simulate import simulate_batch
        realizations = np.asarray(realizations, dtype=np.int64)
        lanes = setup.lanes
        cars = tuple(setup.cars)
        out = {c: np.empty((realizations.size, len(self.quantities))) for c in cars}
        groups = realizations // lanes
        for names, method in self._engines(setup):
            controllers = [_car_controller(c, setup.cars[c]) for c in names]
            for g in np.unique(groups):
                members = np.arange(g * lanes, (g + 1) * lanes)
                excitations = lane_track(setup.scenario, members)
                # sensor columns seeded by the members' realization indices (simulate_batch default)
                result = simulate_batch(setup.plant, excitations, setup.scenario.n_steps,
                                        jack_params=setup.jack, controllers=controllers,
                                        model=setup.model, chunk=setup.chunk,
                                        quantities=self.quantities, method=method, sensors=setup.sensors)
                cols = _output_columns(result.output_names, self.quantities)
                signed = np.array([q in SIGNED_PEAK for q in self.quantities])
                peaks = np.where(signed, result.peak_max[:, cols], result.peak_abs[:, cols])
                rows = np.flatnonzero(groups == g)
                lane = realizations[rows] - g * lanes
                for c in names:
                    out[c][rows] = peaks[result_cols(result, lane, c)]
        return out

    def _engines(self, setup: PaperSetup) -> list[tuple[tuple[str, ...], str]]:
        """Return the ``simulate_batch`` calls of a lane group: ``[(car names, method), ...]``.

        The fast engine is exact only for a linear plant and static gains. With
        ``method='fast'`` and the linear contact the static-gain cars (and
        ``passive``) take it, the dynamic cars (``lqg``, ``skyhook``) the reference
        loop in a second call on the same track: a car's numbers do not depend on
        which other cars are in the study. The nonlinear contact has a fast engine of
        its own (:mod:`tankcar_sim.simulation.contact_batch`, exact to rounding), split
        the same way; any other nonlinear term runs every car in the reference loop.
        """
        from tankcar_sim.simulation.contact_batch import supports as supports_fast_nonlinear
        names = tuple(setup.cars)
        if self.method == 'exact' or not (setup.plant.is_linear or supports_fast_nonlinear(setup.plant)):
            return [(names, 'exact')]
        dynamic = tuple(c for c, car in setup.cars.items() if car.static_gain is None and car.controller is not None)
        static = tuple(c for c in names if c not in dynamic)
        return [(group, method) for group, method in ((static, 'fast'), (dynamic, 'exact')) if group]

    def run_single(self, setup: PaperSetup, realization: int) -> dict[str, np.ndarray]:
        """Peaks of one realization per car with the offline run (reference loop).

        A car on the sensors measures with ``realization_seed(sensors seed, realization)``,
        as in :meth:`run_batch`.
        """
        from tankcar_sim.workflows.offline import run_car
        scenario = setup.scenario.with_(realization=int(realization))
        excitation = scenario.track()
        sensors = None
        if setup.sensors is not None:
            from tankcar_sim.vehicle.sensors import realization_seed
            sensors = setup.sensors.with_seed(realization_seed(setup.sensors.seed, int(realization)))
        peaks = {}
        for name, car in setup.cars.items():
            traj = run_car(scenario, car, jack_params=setup.jack, model=setup.model, plant=setup.plant,
                           excitation=excitation, sensors=sensors)
            cols = _output_columns(traj.output_names, self.quantities)
            y = traj.outputs[:, cols]
            signed = np.array([q in SIGNED_PEAK for q in self.quantities])
            peaks[name] = np.where(signed, y.max(axis=0), np.abs(y).max(axis=0))
        return peaks


def _car_controller(name: str, car: Any) -> Any:
    """Return the loop controller of a built car: its static gain, its dynamic controller, or passive (u = 0).

    Args:
        name: the car's name (the batch columns are named by it).
        car: the :class:`tankcar_sim.control.cars.BuiltCar`.

    Returns:
        A ``tankcar_lqr.controllers`` controller named ``name``.
    """
    from tankcar_lqr.controllers import Passive, StaticGain
    from tankcar_sim.vehicle import layout
    if car.static_gain is not None:
        return StaticGain(car.static_gain, name=name)
    if car.controller is not None:
        return car.controller
    return Passive(layout.N_JACKS, layout.N_STATES, name=name)


def lane_track(scenario: Any, realizations: Sequence[int]) -> Any:
    """Return the track excitations of a lane group, sampled together.

    A :class:`tankcar_sim.simulation.simulate.TrackBatch` of ``scenario``'s track (TRACK's
    batch path: one chirp-z plan, shared geometry, batched FFTs) for
    ``realizations``. Realization ``k`` equals ``scenario.track(realization=k)``
    to ~1e-12 of the amplitude.
    """
    from tankcar_sim.simulation.simulate import TrackBatch
    return TrackBatch.from_scenario(scenario, realizations)


def result_cols(result: Any, lanes: np.ndarray, controller: str) -> np.ndarray:
    """Column indices of ``(lane, controller)`` in a ``simulate_batch`` result."""
    return np.array([result.column(int(r), controller) for r in lanes], dtype=np.int64)


def _output_columns(names: Sequence[str], quantities: Sequence[str]) -> list[int]:
    missing = [q for q in quantities if q not in names]
    if missing:
        raise MonteCarloError(f'the simulation has no output {missing[0]!r} '
                              f'(outputs: {", ".join(names)})')
    return [list(names).index(q) for q in quantities]


def _array_digest(*arrays: np.ndarray) -> str:
    import hashlib
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a, dtype=float)
        h.update(repr(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


_CAR_CACHE: dict[tuple[Any, ...], Any] = {}


def _build_car(name: str, scenario: Any, model: Any = None) -> Any:
    """Car ``name`` built for a scenario by the car registry (cached per process; nothing saved)."""
    from tankcar_sim.control.cars import CarRequest, build_car
    options = dict(scenario.design_options)
    key = (name, scenario.params.digest(), scenario.speed, scenario.dt, repr(sorted(options.items())))
    if key not in _CAR_CACHE:
        try:
            _CAR_CACHE[key] = build_car(name, CarRequest(scenario, model))
        except ValueError as exc:
            raise MonteCarloError(f'car {name} at {scenario.speed_kmh:g} km/h: {exc}') from None
    return _CAR_CACHE[key]


# ---------------------------------------------------------------------------
# Tasks
# ---------------------------------------------------------------------------
class InjectedFault(RuntimeError):
    """Raised by a batch task on purpose (fault injection for tests and drills)."""


def _batch_task(engine: Engine, setup: Any, case: int, realizations: np.ndarray,
                attempt: int, failing_attempts: int) -> tuple[int, np.ndarray, dict[str, np.ndarray]]:
    """Run one batch on a worker; attempts ``< failing_attempts`` fail on purpose."""
    if attempt < failing_attempts:
        raise InjectedFault(f'injected failure of case {case} batch '
                            f'{int(realizations[0])}-{int(realizations[-1])}, attempt {attempt + 1}')
    peaks = engine.run_batch(setup, realizations)
    return case, realizations, {c: np.asarray(v, dtype=float) for c, v in dict(peaks).items()}


def _check_batch(result: Any, case: int, realizations: np.ndarray,
                 quantities: tuple[str, ...], cars: tuple[str, ...]) -> BatchRecord:
    """Validate a task result; a wrong shape, car set or a non-finite peak is a batch failure."""
    rcase, ridx, peaks = result
    shape = (realizations.shape[0], len(quantities))
    if rcase != case or not np.array_equal(ridx, realizations):
        raise MonteCarloError(f'batch result for case {rcase} does not match the request (case {case})')
    if tuple(peaks) != cars:
        raise MonteCarloError(f'engine returned peaks of cars {list(peaks)}, expected {list(cars)}')
    shapes = {c: v.shape for c, v in peaks.items()}
    if any(v != shape for v in shapes.values()):
        raise MonteCarloError(f'engine returned peaks of shapes {shapes}, expected {shape}')
    for label, values in peaks.items():
        bad = ~np.isfinite(values)
        if bad.any():
            i, j = map(int, np.argwhere(bad)[0])
            raise MonteCarloError(f'non-finite {label} peak {quantities[j]} = {values[i, j]} '
                                  f'in case {case}, realization {int(realizations[i])}')
    return BatchRecord(case, realizations, dict(peaks), quantities)


def plan_batches(missing: np.ndarray, batch_size: int) -> list[np.ndarray]:
    """Cut sorted missing realization indices into batches of consecutive indices.

    Batch boundaries sit at multiples of ``batch_size`` (and at gaps left by a
    resumed study), so the same study always cuts the same batches and, with
    ``batch_size`` a multiple of the engine's lane width, every batch covers
    whole engine groups.

    Args:
        missing: ascending realization indices still to run.
        batch_size: maximum realizations per batch.

    Returns:
        List of index arrays, each consecutive and at most ``batch_size`` long.
    """
    missing = np.asarray(missing, dtype=np.int64)
    if missing.size == 0:
        return []
    breaks = np.flatnonzero((np.diff(missing) != 1) | (missing[1:] // batch_size != missing[:-1] // batch_size)) + 1
    return list(np.split(missing, breaks))


# ---------------------------------------------------------------------------
# Progress
# ---------------------------------------------------------------------------
class Progress:
    """Plain-text progress bar with ETA on a stream (stderr by default).

    On a terminal the line is redrawn in place; otherwise a line is printed at
    most every ``interval`` seconds and at the end.

    Args:
        total: realizations to run in this session.
        stream: where to write; None disables output.
        interval: minimum seconds between lines when not on a terminal.
        clock: monotonic time source (injectable for tests).
    """

    def __init__(self, total: int, stream: IO[str] | None = None, interval: float = 5.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.total = total
        self.done = 0
        self.failed_batches = 0
        self.retried = 0
        self.stream = stream
        self.interval = interval
        self.clock = clock
        self.start = clock()
        self._last = -math.inf
        self._tty = bool(stream is not None and getattr(stream, 'isatty', lambda: False)())

    def rate(self) -> float:
        """Realizations per second so far in this session."""
        elapsed = self.clock() - self.start
        return self.done / elapsed if elapsed > 0 else 0.0

    def line(self) -> str:
        """Return the current progress line, e.g. ``[#####.....] 50/100 runs 50 % 12.3 runs/s ETA 0:04``."""
        frac = self.done / self.total if self.total else 1.0
        width = 24
        bar = '#' * int(round(frac * width))
        rate = self.rate()
        eta = (self.total - self.done) / rate if rate > 0 else math.nan
        extra = ''
        if self.retried:
            extra += f', {self.retried} retried'
        if self.failed_batches:
            extra += f', {self.failed_batches} batches FAILED'
        return (f'montecarlo [{bar:<{width}}] {self.done}/{self.total} runs {100 * frac:3.0f} % '
                f'{rate:.1f} runs/s ETA {_hms(eta)}{extra}')

    def update(self, runs: int = 0, *, retried: int = 0, failed: int = 0, final: bool = False) -> None:
        """Record ``runs`` finished realizations (and retries/failures) and maybe redraw."""
        self.done += runs
        self.retried += retried
        self.failed_batches += failed
        if self.stream is None:
            return
        now = self.clock()
        if self._tty:
            self.stream.write('\r' + self.line() + ('\n' if final else ''))
        elif final or now - self._last >= self.interval or failed or retried:
            self.stream.write(self.line() + '\n')
            self._last = now
        self.stream.flush()

    def note(self, message: str) -> None:
        """Print a message on its own line (keeps the bar intact on a terminal)."""
        if self.stream is not None:
            self.stream.write(('\n' if self._tty else '') + f'montecarlo: {message}\n')
            self.stream.flush()


def _hms(seconds: float) -> str:
    if not math.isfinite(seconds):
        return '--:--'
    seconds = int(round(seconds))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f'{h}:{m:02d}:{s:02d}' if h else f'{m}:{s:02d}'


# ---------------------------------------------------------------------------
# Dask
# ---------------------------------------------------------------------------
@contextmanager
def dask_client(workers: int | None = None, scheduler: str | None = None, *,
                dashboard: bool = False, connect_timeout: float = 10.0) -> Iterator[Any]:
    """Yield a ``distributed.Client``: an embedded local cluster or an existing scheduler.

    The local cluster listens on 127.0.0.1 only (scheduler, workers, nannies)
    and has no dashboard unless ``dashboard`` is set (then also on 127.0.0.1).
    Both are shut down when the context exits.

    Args:
        workers: local worker processes (one thread each); None = CPU count.
        scheduler: address of an existing scheduler (e.g. ``tcp://10.0.0.5:8786``);
            excludes ``workers``.
        dashboard: serve the Dask dashboard of the local cluster on 127.0.0.1:8787.
        connect_timeout: seconds to wait for ``scheduler``.

    Raises:
        MonteCarloError: both or invalid ``workers``/``scheduler``, or the
            scheduler cannot be reached (the message names the address).
    """
    from distributed import Client, LocalCluster
    if scheduler is not None and workers is not None:
        raise MonteCarloError(f'give either --workers ({workers}) or --scheduler ({scheduler!r}), not both')
    if scheduler is not None:
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise MonteCarloError(f'invalid scheduler address {scheduler!r}')
        from distributed.comm.addressing import parse_address
        from distributed.comm.registry import get_backend
        try:
            # Reject a bad scheme before Client(): a half-built Client hangs in __del__.
            get_backend(parse_address(scheduler)[0])
        except ValueError as exc:
            raise MonteCarloError(f'invalid scheduler address {scheduler!r}: {exc}') from None
        try:
            client = Client(scheduler, timeout=connect_timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise MonteCarloError(f'cannot reach Dask scheduler {scheduler!r}: {exc}') from None
        with client:
            yield client
        return
    n = (os.cpu_count() or 1) if workers is None else workers
    _check_int('workers', n, 1, 4096)
    # dashboard_address=None still starts the scheduler's small HTTP API on the
    # fixed port 8787; pin it to a free loopback port so studies do not collide.
    http = {} if dashboard else {'scheduler_kwargs': {'dashboard': False,
                                                      'dashboard_address': '127.0.0.1:0'}}
    import dask
    housekeeping = {} if dashboard else cluster_config()
    # In the global config for the scheduler and the nannies as they start; passed to the
    # nannies as well, so that a worker they respawn later (a memory-limit restart, a crash,
    # Client.restart) starts with it too: a nanny's copy of the global config is shallow.
    workers_config = {'config': housekeeping} if housekeeping else {}
    with dask.config.set({'distributed.nanny.pre-spawn-environ': worker_environ(), **housekeeping}), \
            _workers_ignore_sigint():
        # silence_logs=ERROR: cancelled-task warnings on Ctrl-C are noise next to our progress.
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host='127.0.0.1',
                               dashboard_address='127.0.0.1:8787' if dashboard else None,
                               silence_logs=logging.ERROR, **http, **workers_config)
    with cluster, Client(cluster, set_as_default=False) as client:
        yield client


@contextmanager
def _workers_ignore_sigint() -> Iterator[None]:
    """Ignore SIGINT while the worker processes are spawned (they inherit it).

    Ctrl-C reaches the whole process group; the client alone should handle it
    and shut the cluster down, instead of every worker printing a
    KeyboardInterrupt traceback.
    """
    import signal
    import threading
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


#: glibc malloc settings for the local workers (see :func:`worker_environ`).
WORKER_MALLOC_ENV: dict[str, str] = {'MALLOC_TRIM_THRESHOLD_': str(1 << 30),
                                     'MALLOC_MMAP_THRESHOLD_': str(32 << 20)}


#: Thread-count variables set to 1 for the local workers (see :func:`worker_environ`).
WORKER_BLAS_ENV: tuple[str, ...] = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS')


def worker_environ() -> dict[str, Any]:
    """Environment set before the local worker processes start.

    Dask's default (``distributed.nanny.pre-spawn-environ``) keeps BLAS
    single-threaded, which we want, but sets ``MALLOC_TRIM_THRESHOLD_=65536``:
    that returns every freed large temporary to the kernel, and the engine
    allocates tens of MB per chunk, so each chunk page-faults its buffers in
    again. Measured on the paper engine (25 lanes): 12x the page faults and
    ~2x the wall time. A high trim threshold with a 32 MiB mmap threshold
    keeps those buffers in the heap (sys time 1.1 s -> 0.05 s per 10 s of 25
    realizations). Variables already set in the environment take precedence
    (Dask's rule), so a user can still override them.
    """
    import dask
    import distributed  # noqa: F401  (loads distributed's config defaults into dask.config)
    environ = dict(dask.config.get('distributed.nanny.pre-spawn-environ', {}) or {})
    # Single-threaded BLAS in every worker whatever the Dask configuration: the
    # engine's products are small, one worker per core, and BLAS threads on a
    # busy core only spin (2.6x the engine CPU measured with 2 threads).
    for name in WORKER_BLAS_ENV:
        environ.setdefault(name, '1')
    environ.update(WORKER_MALLOC_ENV)
    return environ


#: Dask's housekeeping for the embedded cluster of a batch study (see :func:`cluster_config`).
CLUSTER_DASK_CONFIG: dict[str, Any] = {
    'distributed.worker.profile.enabled': False,              # stack samples every 10 ms (dashboard)
    'distributed.admin.system-monitor.interval': '5s',        # psutil counters every 500 ms (dashboard)
    'distributed.worker.memory.monitor-interval': '1s',       # memory limit check every 100 ms
    'distributed.admin.tick.interval': '1s',                  # blocked-event-loop watch every 20 ms
}


def cluster_config() -> dict[str, Any]:
    """Dask settings of the embedded local cluster without a dashboard: less housekeeping.

    Dask's defaults serve an interactive cluster: each worker samples its
    task's stack every 10 ms for the dashboard's profile, reads psutil's
    counters every 500 ms, its memory every 100 ms, and wakes its event loop
    every 20 ms. On the paper study (2 workers, 2 cores) that cost each
    worker's main thread 0.8-1.2 s CPU per lane group (10-14 s wall in the
    study), taken from the engines; with :data:`CLUSTER_DASK_CONFIG`
    0.06-0.17 s (measured 2026-12-18, ``docs/montecarlo.md``). The memory
    limits (pause, spill, terminate) are then checked every 1 s instead of
    every 100 ms.

    A key the user has set keeps the user's value: one in a Dask config file
    or a ``DASK_*`` variable (even at Dask's default), or set in the process
    to anything but the default. With ``--dashboard`` none of this is applied.

    Returns:
        ``{key: value}`` (dotted keys) for :func:`dask.config.set` and the nannies.
    """
    import dask
    import distributed  # noqa: F401  (loads distributed's config defaults into dask.config)
    defaults = dask.config.merge(*dask.config.defaults)
    by_user = dask.config.collect()          # config files and DASK_* variables
    unset = object()
    return {key: value for key, value in CLUSTER_DASK_CONFIG.items()
            if dask.config.get(key, unset, config=by_user) is unset
            and dask.config.get(key, unset) == dask.config.get(key, unset, config=defaults)}


# ---------------------------------------------------------------------------
# Study
# ---------------------------------------------------------------------------
@dataclass
class StudyOutcome:
    """What :func:`run_study` did.

    Attributes:
        out_dir: the study directory.
        summary: the statistics written to ``summary.json`` (None if interrupted).
        failures: batches that failed after all retries (case, first, last, attempts, error).
        retried: number of resubmissions in this session.
        new_batches: batches computed in this session.
        resumed: a stored study was continued.
        interrupted: stopped early (``stop_after_batches``); batches stored so far are kept.
        elapsed: wall-clock seconds of this session.
        runs_per_second: realizations (all cars) per second in this session.
        startup_s: seconds before the first task was submitted (case setup, gain
            design, cluster start).
        compute_s: seconds from the first submission to the last result.
        finish_s: seconds for table, summary and figures.
    """

    out_dir: Path
    summary: dict[str, Any] | None
    failures: list[dict[str, Any]] = field(default_factory=list)
    retried: int = 0
    new_batches: int = 0
    resumed: bool = False
    interrupted: bool = False
    elapsed: float = 0.0
    runs_per_second: float = 0.0
    startup_s: float = 0.0
    compute_s: float = 0.0
    finish_s: float = 0.0

    @property
    def complete(self) -> bool:
        """True if every realization of every case has a result."""
        return bool(self.summary and self.summary['complete'])


def run_study(config: StudyConfig, out_dir: str | os.PathLike[str], *,
              engine: Engine | None = None, workers: int | None = None,
              scheduler: str | None = None, client: Any = None, resume: bool = False,
              dashboard: bool = False, connect_timeout: float = 10.0,
              faults: Mapping[tuple[int, int], int] | None = None,
              stop_after_batches: int | None = None, figures: bool = True,
              progress: IO[str] | None = sys.stderr) -> StudyOutcome:
    """Run (or resume) a Monte Carlo study and write its results to ``out_dir``.

    Args:
        config: the study.
        out_dir: study directory (see :mod:`tankcar_sim.montecarlo.store`).
        engine: simulator; None = :class:`PaperEngine`.
        workers: local cluster size (default CPU count); excludes ``scheduler``.
        scheduler: address of an existing Dask scheduler.
        client: an existing ``distributed.Client`` to use as is (excludes both above).
        resume: continue the study stored in ``out_dir`` (identity must match).
        dashboard: serve the local cluster's dashboard on 127.0.0.1.
        connect_timeout: seconds to wait for ``scheduler``.
        faults: fault injection, ``{(case, first realization of batch): n}``: the
            first ``n`` attempts of that batch raise :class:`InjectedFault`.
        stop_after_batches: stop after storing this many batches in this session,
            as if interrupted (for tests and drills).
        figures: write histograms and convergence plots.
        progress: stream for the progress bar (None = silent).

    Returns:
        The outcome; ``outcome.failures`` is non-empty if a batch finally failed.

    Raises:
        MonteCarloError: invalid arguments, unreachable scheduler, or the study
            directory holds another study (also :class:`StoreError`, a ValueError).
    """
    t_start = time.perf_counter()
    engine = engine if engine is not None else PaperEngine()
    if client is not None and (workers is not None or scheduler is not None):
        raise MonteCarloError('give an existing client or workers/scheduler, not both')
    if workers is not None:
        _check_int('workers', workers, 1, 4096)
    if stop_after_batches is not None:
        _check_int('stop_after_batches', stop_after_batches, 0, _MAX_RUNS)
    faults = dict(faults or {})
    quantities = tuple(engine.quantities)
    cases = config.cases

    setups = [engine.prepare(config, case) for case in cases]
    identity = {**config.identity(), 'engine': engine.name, 'quantities': list(quantities),
                'cases': [{**asdict(c), 'setup': engine.fingerprint(s)} for c, s in zip(cases, setups)]}
    study_digest = digest(identity)
    store = StudyStore(out_dir)
    resumed = store.check(identity, resume=resume)

    stored: dict[int, BatchRecord | None] = {
        c.index: (store.load_case(c.index, quantities, study_digest) if resumed else None)
        for c in cases}
    all_idx = np.arange(config.runs, dtype=np.int64)
    plan: list[tuple[int, np.ndarray]] = []
    for c in cases:
        have = stored[c.index].realizations if stored[c.index] is not None else np.empty(0, np.int64)
        plan += [(c.index, b) for b in plan_batches(np.setdiff1d(all_idx, have), config.batch_size)]

    bar = Progress(sum(b.size for _, b in plan), progress)
    if resumed:
        bar.note(f'resuming {store.root}: {sum(b.size for _, b in plan)} of '
                 f'{config.runs * len(cases)} realizations left')
    failures: list[dict[str, Any]] = []
    new_records: dict[int, list[BatchRecord]] = {c.index: [] for c in cases}
    outcome = StudyOutcome(Path(out_dir), None, resumed=resumed)

    if plan:
        if client is not None:
            ctx = nullcontext(client)
        else:
            ctx = dask_client(workers, scheduler, dashboard=dashboard, connect_timeout=connect_timeout)
        with ctx as dclient:
            if not resumed:
                store.create(identity)
            n_workers = len(dclient.scheduler_info().get('workers', {}))
            t_submit = time.perf_counter()
            outcome.startup_s = t_submit - t_start
            outcome.interrupted = _run_plan(
                dclient, engine, setups, plan, quantities, config.cars, config.retries, faults,
                stop_after_batches, store, study_digest, new_records, failures, bar, outcome)
            outcome.compute_s = time.perf_counter() - t_submit
            bar.update(final=True)
    else:
        n_workers = 0
        if not resumed:
            store.create(identity)

    outcome.failures = failures
    t_finish = time.perf_counter()
    if not outcome.interrupted:
        merged: dict[int, BatchRecord | None] = {}
        for c in cases:
            parts = ([stored[c.index]] if stored[c.index] is not None else []) + new_records[c.index]
            merged[c.index] = merge_records(parts) if parts else None
        summary = summarize(config, cases, merged, quantities, engine.units, failures)
        store.write_table((c.columns(), merged[c.index]) for c in cases if merged[c.index] is not None)
        store.write_json(SUMMARY_FILE, summary)
        if figures:
            write_figures(Path(out_dir) / FIGURE_DIR, config, cases, merged, quantities, engine.units)
        outcome.summary = summary
    outcome.finish_s = time.perf_counter() - t_finish
    outcome.elapsed = time.perf_counter() - t_start
    outcome.runs_per_second = bar.done / outcome.elapsed if outcome.elapsed > 0 else 0.0
    store.append_log({'time': time.strftime('%Y-%m-%dT%H:%M:%S%z'), 'resumed': resumed,
                      'workers': n_workers, 'scheduler': scheduler, 'batch_size': config.batch_size,
                      'new_batches': outcome.new_batches, 'new_runs': bar.done,
                      'retried': outcome.retried, 'failures': failures,
                      'interrupted': outcome.interrupted, 'elapsed_s': outcome.elapsed,
                      'startup_s': outcome.startup_s, 'compute_s': outcome.compute_s,
                      'finish_s': outcome.finish_s, 'runs_per_s': outcome.runs_per_second})
    return outcome


def _run_plan(client: Any, engine: Engine, setups: Sequence[Any], plan: Sequence[tuple[int, np.ndarray]],
              quantities: tuple[str, ...], cars: tuple[str, ...], retries: int, faults: Mapping[tuple[int, int], int],
              stop_after: int | None, store: StudyStore, study_digest: str,
              new_records: dict[int, list[BatchRecord]], failures: list[dict[str, Any]],
              bar: Progress, outcome: StudyOutcome) -> bool:
    """Submit all batches, store results as they complete, retry failures.

    Returns:
        True if stopped early because ``stop_after`` batches were stored.
    """
    from distributed import as_completed
    session = uuid.uuid4().hex[:8]
    # Scatter inside a list: scatter() would split a dict or list setup into pieces.
    engine_future, *setup_list = client.scatter([engine, *setups], broadcast=True, hash=False)
    setup_futures = dict(enumerate(setup_list))

    def submit(case: int, idx: np.ndarray, attempt: int) -> Any:
        key = f'montecarlo-{session}-c{case}-r{int(idx[0])}-{int(idx[-1])}-a{attempt}'
        return client.submit(_batch_task, engine_future, setup_futures[case], case, idx, attempt,
                             faults.get((case, int(idx[0])), 0), key=key, pure=False, retries=0)

    pending = {}
    for case, idx in plan:
        pending[submit(case, idx, 0)] = (case, idx, 0)
    stored_now = 0
    queue = as_completed(list(pending), loop=client.loop)
    try:
        for future in queue:
            case, idx, attempt = pending.pop(future)
            error: BaseException | None = None
            if future.status == 'finished':
                try:
                    record = _check_batch(future.result(), case, idx, quantities, cars)
                except MonteCarloError as exc:
                    error = exc
            else:
                error = future.exception() if future.status == 'error' else RuntimeError(future.status)
            future.release()
            if error is None:
                store.write_batch(record, study_digest)
                new_records[case].append(record)
                outcome.new_batches += 1
                stored_now += 1
                bar.update(idx.size)
                if stop_after is not None and stored_now >= stop_after:
                    return True
                continue
            message = f'{type(error).__name__}: {error}'
            if attempt < retries:
                outcome.retried += 1
                bar.note(f'case {case} batch {int(idx[0])}-{int(idx[-1])} failed '
                         f'(attempt {attempt + 1} of {retries + 1}): {message}; retrying')
                retry = submit(case, idx, attempt + 1)
                pending[retry] = (case, idx, attempt + 1)
                queue.add(retry)
                bar.update(retried=1)
            else:
                failures.append({'case': case, 'first': int(idx[0]), 'last': int(idx[-1]),
                                 'attempts': attempt + 1, 'error': message})
                bar.note(f'case {case} batch {int(idx[0])}-{int(idx[-1])} FAILED after '
                         f'{attempt + 1} attempts: {message}')
                bar.update(failed=1)
    finally:
        for future in pending:
            future.cancel()
    return False


# ---------------------------------------------------------------------------
# Statistics
# ---------------------------------------------------------------------------
def describe(values: np.ndarray) -> dict[str, float | int]:
    """Distribution summary of a 1-D sample.

    Args:
        values: sample, shape (n,); non-finite entries are ignored.

    Returns:
        ``n, mean, std`` (ddof = 1; NaN for n < 2), ``min``, ``p50, p95, p99``
        (:func:`numpy.percentile`, linear interpolation), ``max``.
    """
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    out: dict[str, float | int] = {'n': int(v.size)}
    if v.size == 0:
        out.update({k: math.nan for k in ('mean', 'std', 'min', 'p50', 'p95', 'p99', 'max')})
        return out
    out['mean'] = float(np.mean(v))
    out['std'] = float(np.std(v, ddof=1)) if v.size > 1 else math.nan
    out['min'] = float(np.min(v))
    for p, value in zip(PERCENTILES, np.percentile(v, PERCENTILES)):
        out[f'p{p:g}'] = float(value)
    out['max'] = float(np.max(v))
    return out


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    r"""Wilson score interval of a binomial proportion (default 95 %).

    .. math::

        \\frac{\\hat p + z^2/2n \\pm z\\sqrt{\\hat p(1-\\hat p)/n + z^2/4n^2}}{1 + z^2/n}

    Returns:
        (low, high); (nan, nan) for n = 0.
    """
    if n <= 0:
        return (math.nan, math.nan)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # Exact bounds at the ends (the formula leaves rounding residue there).
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return (low, high)


def reduction_percent(passive: np.ndarray, car: np.ndarray) -> np.ndarray:
    """Per-realization reduction of a car's peak relative to the passive car, ``100 (q_p - q_c) / q_p`` in %.

    Realizations with ``q_p == 0`` give NaN (no reduction defined).
    """
    passive = np.asarray(passive, dtype=float)
    car = np.asarray(car, dtype=float)
    with np.errstate(divide='ignore', invalid='ignore'):
        r = 100.0 * (passive - car) / passive
    return np.where(passive != 0, r, np.nan)


def exceedance(values: np.ndarray, limit: float) -> dict[str, float | int]:
    """Probability that a peak exceeds ``limit``: count, n, probability, Wilson 95 % interval."""
    v = np.asarray(values, dtype=float)
    count = int(np.count_nonzero(v > limit))
    low, high = wilson_interval(count, v.size)
    return {'count': count, 'n': int(v.size), 'probability': count / v.size if v.size else math.nan,
            'ci95_low': low, 'ci95_high': high}


def summarize_case(case: Case, record: BatchRecord, units: Mapping[str, str],
                   yq_limit: float) -> dict[str, Any]:
    """Statistics of one case over its realizations (sorted by index).

    Returns:
        Dict with the case, ``n_runs``, per quantity ``{car: describe}`` for
        every car (:func:`describe`) and, with the passive car in the study,
        ``reduction_percent``, ``reduction_of_mean_percent`` and
        ``reduction_of_p95_percent``, each ``{car: ...}`` for the other cars
        (the first is :func:`describe` of the per-realization reduction plus
        ``p5`` and ``fraction_improved``), and ``yq_exceedance`` (per car).
    """
    order = np.argsort(record.realizations, kind='stable')
    peaks = {c: v[order] for c, v in record.peaks.items()}
    others = [c for c in peaks if c != 'passive'] if 'passive' in peaks else []
    out: dict[str, Any] = {**case.columns(), 'label': case.label, 'n_runs': int(order.size),
                           'cars': list(peaks), 'quantities': {}}
    for j, q in enumerate(record.quantities):
        d = {c: describe(v[:, j]) for c, v in peaks.items()}
        entry: dict[str, Any] = {'unit': units.get(q, ''), **d}
        if others:
            reds = {}
            for c in others:
                r = reduction_percent(peaks['passive'][:, j], peaks[c][:, j])
                finite = r[np.isfinite(r)]
                red = describe(r)
                red['p5'] = float(np.percentile(finite, 5)) if finite.size else math.nan
                red['fraction_improved'] = float(np.mean(finite > 0)) if finite.size else math.nan
                reds[c] = red
            entry['reduction_percent'] = reds
            entry['reduction_of_mean_percent'] = {c: _pct(d['passive']['mean'], d[c]['mean']) for c in others}
            entry['reduction_of_p95_percent'] = {c: _pct(d['passive']['p95'], d[c]['p95']) for c in others}
        out['quantities'][q] = entry
    if YQ_QUANTITY in record.quantities:
        j = record.quantities.index(YQ_QUANTITY)
        out['yq_exceedance'] = {'quantity': YQ_QUANTITY, 'limit': yq_limit,
                                **{c: exceedance(v[:, j], yq_limit) for c, v in peaks.items()}}
    return out


def _pct(passive: float, car: float) -> float:
    return 100.0 * (passive - car) / passive if passive else math.nan


def summarize(config: StudyConfig, cases: Sequence[Case], merged: Mapping[int, BatchRecord | None],
              quantities: Sequence[str], units: Mapping[str, str],
              failures: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """Return the whole ``summary.json``: study settings, per-case statistics, failures.

    The summary holds no timing or worker information, so the same study gives
    the same summary however it was run (timings go to ``run-log.jsonl``).
    """
    cases_out = []
    complete = not failures
    for c in cases:
        record = merged.get(c.index)
        n = 0 if record is None else int(record.realizations.size)
        complete = complete and n == config.runs
        entry = summarize_case(c, record, units, config.yq_limit) if n else {
            **c.columns(), 'label': c.label, 'n_runs': 0}
        entry['missing_runs'] = config.runs - n
        cases_out.append(entry)
    return {'study': config.identity(), 'quantities': list(quantities),
            'units': {q: units.get(q, '') for q in quantities},
            'percentile_method': 'numpy.percentile linear', 'complete': complete,
            'failures': [dict(f) for f in failures], 'cases': cases_out}


def convergence(values: np.ndarray, limit: float | None = None,
                points: int = 60) -> dict[str, np.ndarray]:
    """Return running statistics over the first n realizations (in index order).

    Args:
        values: peaks sorted by realization index, shape (N,).
        limit: if given, also the running exceedance probability.
        points: number of n values (log-spaced from 1 to N).

    Returns:
        ``n`` and running ``mean``, ``p95``, ``p99`` (and ``exceedance``).
    """
    v = np.asarray(values, dtype=float)
    ns = np.unique(np.geomspace(1, v.size, num=min(points, v.size)).round().astype(int))
    out = {'n': ns,
           'mean': np.cumsum(v)[ns - 1] / ns,
           'p95': np.array([np.percentile(v[:n], 95) for n in ns]),
           'p99': np.array([np.percentile(v[:n], 99) for n in ns])}
    if limit is not None:
        out['exceedance'] = np.cumsum(v > limit)[ns - 1] / ns
    return out


# ---------------------------------------------------------------------------
# Figures
# ---------------------------------------------------------------------------
#: Colour of each car in the Monte Carlo figures (others: the matplotlib cycle).
_CAR_COLORS = {'passive': 'tab:red', 'lqr': 'tab:blue'}


def write_figures(fig_dir: Path, config: StudyConfig, cases: Sequence[Case],
                  merged: Mapping[int, BatchRecord | None], quantities: Sequence[str],
                  units: Mapping[str, str]) -> list[Path]:
    """Histograms (one per car), reduction histograms (vs the passive car) and convergence plots per case.

    Returns:
        Paths of the PNG files written (``hist-case<c>.png``,
        ``reduction-case<c>.png``, ``convergence-case<c>.png``).
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig_dir.mkdir(parents=True, exist_ok=True)
    written = []
    ncol = 4
    nrow = math.ceil(len(quantities) / ncol)
    for c in cases:
        record = merged.get(c.index)
        if record is None or record.realizations.size == 0:
            continue
        title = f'{c.label}: {record.realizations.size} realizations (seed {config.seed})'
        colors = {car: _CAR_COLORS.get(car, f'C{k + 2}') for k, car in enumerate(record.peaks)}
        # Peak distributions.
        fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 2.8 * nrow), squeeze=False)
        for j, q in enumerate(quantities):
            ax = axes.flat[j]
            bins = np.histogram_bin_edges(np.concatenate([v[:, j] for v in record.peaks.values()]),
                                          bins='auto')[:60]
            if bins.size < 2:
                bins = 10
            for car, v in record.peaks.items():
                ax.hist(v[:, j], bins=bins, alpha=0.55, label=car, color=colors[car], histtype='stepfilled')
            if q == YQ_QUANTITY:
                ax.axvline(config.yq_limit, color='k', ls='--', lw=1, label=f'limit {config.yq_limit:g}')
            ax.set_title(f'peak {q} [{units.get(q, "")}]', fontsize=9)
            ax.tick_params(labelsize=7)
        for ax in axes.flat[len(quantities):]:
            ax.axis('off')
        axes.flat[0].legend(fontsize=7)
        fig.suptitle(title)
        fig.subplots_adjust(left=0.05, right=0.98, bottom=0.08, top=0.9, wspace=0.3, hspace=0.55)
        written.append(_save(fig, fig_dir / f'hist-case{c.index}.png'))
        # Reduction distributions (each car relative to the passive car).
        others = [car for car in record.peaks if car != 'passive'] if 'passive' in record.peaks else []
        if others:
            fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 2.8 * nrow), squeeze=False)
            for j, q in enumerate(quantities):
                ax = axes.flat[j]
                for car in others:
                    r = reduction_percent(record.peaks['passive'][:, j], record.peaks[car][:, j])
                    r = r[np.isfinite(r)]
                    if r.size:
                        ax.hist(r, bins='auto' if np.ptp(r) > 0 else 10, color=colors[car], alpha=0.55,
                                histtype='stepfilled', label=car)
                        ax.axvline(float(np.median(r)), color=colors[car], lw=1)
                ax.set_title(f'reduction of peak {q} [%]', fontsize=9)
                ax.tick_params(labelsize=7)
            for ax in axes.flat[len(quantities):]:
                ax.axis('off')
            axes.flat[0].legend(fontsize=7)
            fig.suptitle(f'{title}: 100 (passive - car) / passive, median marked')
            fig.subplots_adjust(left=0.05, right=0.98, bottom=0.08, top=0.9, wspace=0.3, hspace=0.55)
            written.append(_save(fig, fig_dir / f'reduction-case{c.index}.png'))
        # Convergence of the statistics with the number of runs.
        shown = [q for q in (YQ_QUANTITY, 'body_roll', 'wheelset1_lateral') if q in quantities]
        fig, axes = plt.subplots(1, len(shown) + 1, figsize=(4.5 * (len(shown) + 1), 3.6),
                                 squeeze=False)
        for ax, q in zip(axes.flat, shown):
            j = quantities.index(q)
            for label, values in record.peaks.items():
                color = colors[label]
                conv = convergence(values[:, j])
                ax.plot(conv['n'], conv['mean'], color=color, label=f'{label} mean')
                ax.plot(conv['n'], conv['p95'], color=color, ls='--', label=f'{label} P95')
                ax.plot(conv['n'], conv['p99'], color=color, ls=':', label=f'{label} P99')
            ax.set_xscale('log')
            ax.set_xlabel('number of runs')
            ax.set_title(f'peak {q} [{units.get(q, "")}]', fontsize=9)
        axes.flat[0].legend(fontsize=7)
        ax = axes.flat[len(shown)]
        if YQ_QUANTITY in quantities:
            j = quantities.index(YQ_QUANTITY)
            for label, values in record.peaks.items():
                color = colors[label]
                conv = convergence(values[:, j], limit=config.yq_limit)
                ax.plot(conv['n'], conv['exceedance'], color=color, label=label)
            ax.set_xscale('log')
            ax.set_xlabel('number of runs')
            ax.set_title(f'P(peak Y/Q > {config.yq_limit:g})', fontsize=9)
            ax.legend(fontsize=7)
        fig.suptitle(f'{title}: convergence')
        fig.subplots_adjust(left=0.05, right=0.98, bottom=0.15, top=0.8, wspace=0.3)
        written.append(_save(fig, fig_dir / f'convergence-case{c.index}.png'))
    return written


def _save(fig: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt
    tmp = path.with_name(f'.{path.name}.tmp.png')
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    os.replace(tmp, path)
    return path


__all__ = [
    'QUANTITIES', 'YQ_QUANTITY', 'DEFAULT_YQ_LIMIT', 'GAIN_MODES', 'SCENARIOS', 'MonteCarloError',
    'StoreError', 'Case', 'StudyConfig', 'Engine', 'PaperEngine', 'InjectedFault', 'plan_batches',
    'Progress', 'dask_client', 'StudyOutcome', 'run_study', 'describe', 'wilson_interval',
    'reduction_percent', 'exceedance', 'summarize_case', 'summarize', 'convergence', 'write_figures']
