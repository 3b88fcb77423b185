"""Offline simulation speed: exact-ZOH engine vs scipy solve_ivp, and batch throughput.

Figures (all measured in the same run; ``*_cpu_s`` are process CPU seconds,
all threads, less sensitive to other jobs on the machine than wall time):

* ``engine_paper_s``: one paper-scenario run (68 s simulated, 1 ms steps,
  active car: control law + jack + ZOH step per step) with the single-run
  reference :func:`tankcar_sim.simulation.simulate.simulate`, excitation sampled
  beforehand, outputs not computed;
* ``ivp_rk45_s_per_sim_s``: scipy ``solve_ivp`` (RK45, rtol 1e-8, atol 1e-12)
  on the same model and the same piecewise-constant excitation (passive car,
  one call with ``w`` looked up per 1 ms step), timed over ``IVP_SPAN`` s and
  scaled to the paper duration (``ivp_paper_s_scaled``); the controller loop
  would force a restart every 1 ms and make it slower still;
* ``speedup_vs_ivp`` = scaled solve_ivp time / engine time (target >= 50);
* ``ivp_max_rel_diff``: max |x_engine - x_ivp| / max |x_ivp| over the span;
* ``batch_*``: ``BATCH_REALIZATIONS`` realisations x (passive, active) of the
  full paper scenario through :func:`tankcar_sim.simulation.simulate.simulate_batch`
  (``method='fast'``, default chunk :func:`tankcar_sim.simulation.simulate.auto_chunk`)
  with TRACK's batch excitation and streaming peaks of the Monte Carlo
  quantities (target: 100 in < 10 s on 2 cores);
* ``batch_track_only_*``: the track sampling alone (TRACK's value and rate
  arrays, same chunks, single-threaded BLAS as inside the batch) for as many
  other realisations (other indices, so no cached track pages are reused);
* ``exact_*``: ``EXACT_REALIZATIONS`` of them with ``method='exact'`` (the
  per-step control-law + jack loop) and with ``'fast'``, same realisations:
  ``fast_vs_exact_speedup`` (engine CPU per realisation, track excluded) and
  ``fast_vs_exact_max_rel_diff`` (peaks);
* ``load_average_1min``: the machine's load at the end.
"""
from __future__ import annotations

import os
import time

import numpy as np

IVP_SPAN = 2.0
BATCH_REALIZATIONS = 100
EXACT_REALIZATIONS = 25


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def run() -> dict:
    """Measure and return the figures listed in the module docstring."""
    from scipy.integrate import solve_ivp

    from tankcar_sim.simulation.actuator import load_jack_params
    from tankcar_sim.control.design import design_gains
    from tankcar_sim.simulation.discrete import discretize
    from tankcar_sim.vehicle.model import build_model
    from tankcar_sim.montecarlo.study import QUANTITIES
    from tankcar_sim.simulation.scenario import paper_scenario
    from tankcar_ros.blas import blas_threads
    from tankcar_sim.simulation.simulate import TrackBatch, auto_chunk, excitation_w, simulate, simulate_batch

    # the linear tread contact: these are the linear engine's figures (bench_contact.py has the
    # nonlinear contact's cost against them)
    sc = paper_scenario(overrides={'contact': 'linear'})
    model = build_model(sc.params, sc.speed)
    plant = discretize(model, sc.dt)
    gains = design_gains(sc.params, sc.speed, sc.dt, model=model, **dict(sc.design_options))
    jack = load_jack_params()
    w = excitation_w(sc.track(), sc.n_steps + 1, sc.dt)

    _, engine_s, _ = _timed(lambda: simulate(plant, w, K=gains.K, jack_params=jack))
    passive, engine_passive_s, _ = _timed(lambda: simulate(plant, w))

    # solve_ivp on the passive car with the same held excitation
    n_span = int(round(IVP_SPAN / sc.dt))
    A, G = model.A, model.G
    Gw = w[:n_span + 1] @ G.T

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        k = min(int(t / sc.dt + 1e-9), n_span - 1)
        return A @ x + Gw[k]

    sol, ivp_s, _ = _timed(lambda: solve_ivp(
        rhs, (0.0, n_span * sc.dt), np.zeros(44), method='RK45', rtol=1e-8, atol=1e-12,
        t_eval=np.arange(n_span + 1) * sc.dt))
    ivp_scaled = ivp_s * sc.duration / IVP_SPAN
    ref = sol.y.T
    diff = float(np.abs(passive.x[:n_span + 1] - ref).max() / np.abs(ref).max())

    def batch(realizations, method='fast'):
        tb = TrackBatch.from_scenario(sc, realizations)
        return simulate_batch(plant, tb, sc.n_steps, K=gains.K, jack_params=jack, model=model,
                              quantities=QUANTITIES, method=method)

    def track_only(realizations):
        tb = TrackBatch.from_scenario(sc, realizations)
        chunk = auto_chunk(len(tb))
        with blas_threads(1):
            for k0 in range(0, sc.n_steps + 1, chunk):
                tb.sample(min(chunk, sc.n_steps + 1 - k0), sc.dt, k0 * sc.dt)

    n = BATCH_REALIZATIONS
    _, batch_s, batch_cpu = _timed(lambda: batch(range(n)))
    _, track_s, track_cpu = _timed(lambda: track_only(range(n, 2 * n)))

    ne = EXACT_REALIZATIONS
    reals = range(2 * n, 2 * n + ne)
    exact, exact_s, exact_cpu = _timed(lambda: batch(reals, 'exact'))
    fast, fast_s, fast_cpu = _timed(lambda: batch(reals, 'fast'))
    _, _, sub_track_cpu = _timed(lambda: track_only(range(2 * n + ne, 2 * n + 2 * ne)))
    rel = float(np.nanmax(np.abs(fast.peak_abs - exact.peak_abs) / np.abs(exact.peak_abs)))
    engine_fast = max(fast_cpu - sub_track_cpu, 1e-9)
    engine_exact = max(exact_cpu - sub_track_cpu, 1e-9)
    return {
        'paper_duration_s': sc.duration, 'dt_s': sc.dt, 'n_steps': sc.n_steps,
        'engine_paper_s': round(engine_s, 4),
        'engine_paper_passive_s': round(engine_passive_s, 4),
        'engine_steps_per_s': round(sc.n_steps / engine_s),
        'ivp_span_s': IVP_SPAN, 'ivp_nfev': int(sol.nfev),
        'ivp_rk45_s_per_sim_s': round(ivp_s / IVP_SPAN, 4),
        'ivp_paper_s_scaled': round(ivp_scaled, 3),
        'speedup_vs_ivp': round(ivp_scaled / engine_s, 1),
        'speedup_vs_ivp_passive': round(ivp_scaled / engine_passive_s, 1),
        'ivp_max_rel_diff': diff,
        'batch_realizations': n,
        'batch_columns': 2 * n,
        'batch_chunk': auto_chunk(n),
        'batch_s': round(batch_s, 3),
        'batch_cpu_s': round(batch_cpu, 3),
        'batch_realizations_per_s': round(n / batch_s, 2),
        'batch_track_only_s': round(track_s, 3),
        'batch_track_only_cpu_s': round(track_cpu, 3),
        'batch_engine_cpu_s_per_realization': round((batch_cpu - track_cpu) / n, 4),
        'batch_vs_single_loop_ratio': round(2 * n * engine_s / batch_s, 1),
        'exact_realizations': ne,
        'exact_batch_s': round(exact_s, 3), 'exact_batch_cpu_s': round(exact_cpu, 3),
        'fast_batch_s': round(fast_s, 3), 'fast_batch_cpu_s': round(fast_cpu, 3),
        'fast_vs_exact_speedup': round(engine_exact / engine_fast, 2),
        'fast_vs_exact_max_rel_diff': rel,
        'target_speedup_met': bool(ivp_scaled / engine_s >= 50),
        'target_batch_10s_met': bool(batch_s < 10.0),
        'load_average_1min': round(os.getloadavg()[0], 2),
    }


if __name__ == '__main__':
    import json
    print(json.dumps(run(), indent=2))
