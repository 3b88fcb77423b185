"""Monte Carlo throughput: realizations per second with 1 and 2 local Dask workers.

Figures (all "realizations" are passive + active runs of the full paper
scenario unless ``duration`` is given):

- ``engine_realizations_per_s_per_worker``: ``PaperEngine.run_batch`` on one
  lane group, timed inside a single Dask worker (single-threaded BLAS), after
  a warm-up batch of ``WARMUP_DURATION`` s in that worker: a fresh worker's
  first batch also loads the compiled kernels (numba's cache) and builds
  TRACK's chirp plan (the same for any duration), a cost paid once per
  worker, not per realization (``engine_warmup_cpu_s``: the CPU time of the
  whole warm-up batch, so an upper bound of that cost: it includes the 1 s
  run's own start from equilibrium and steps; before 2026-12-18 the timed
  batch was the worker's first and carried the load, ~2 s of a ~9 s group);
- ``single_run_realizations_per_s``: the single-run reference loop
  (``run_scenario`` passive + lqr) for one realization, same worker;
  ``batched_vs_single_speedup`` is their ratio;
- ``study_1_worker_realizations_per_s`` / ``study_2_workers_realizations_per_s``:
  whole studies (tasks, storage, statistics) on an embedded local cluster,
  steady state (cluster start-up and gain design excluded, reported apart);
  ``scaling_2_vs_1`` is their ratio;
- ``extrapolated_1000_runs_2_workers_s``: start-up + finish (summary, table,
  figures) + 1000 / (2-worker rate): measured on a subset
  (``GROUPS_PER_WORKER`` lane groups per worker, 200 realizations) and
  extrapolated linearly (every batch does the same work).
- ``extrapolated_1000_runs_2_cores_from_cpu_s``: the same from the engine's
  CPU seconds per realization (all its threads) spread over 2 cores, plus one
  worker warm-up batch (the two workers warm up side by side; an upper bound
  of the one-time cost, see above): less sensitive to other jobs on the
  machine than the wall-clock rates.
- ``linear_contact_*``: the same 2-worker study with ``contact: linear``
  (the vehicle's other contact model), in the same run: it does everything
  the default study does except the contact's own work (its forces, their
  quantities and corrections), so it is the floor of the default study on
  this machine. ``study_2_workers_vs_linear_contact`` is the rate ratio
  (linear over default: how much longer the default takes), and
  ``extrapolated_1000_runs_2_workers_s_linear_contact`` the floor of the
  1000-run figure.
- ``load_average_1min``: the machine's load when the benchmark ended (other
  work on the 2 cores lowers every rate).

Usage: ``python benchmarks/run.py montecarlo`` (about 2-3 min on 2 cores).
Whole 1000-realization studies (``tankcar montecarlo --runs 1000 --workers 2``)
measured directly on 2026-12-18: 187-205 s wall with the default nonlinear
contact, 114-131 s with ``--set contact=linear`` (target 120 s); docs/montecarlo.md.
The two studies of ``linear_contact_*`` run one after the other, not interleaved,
so their ratio moves with the machine's speed between them.
"""
from __future__ import annotations

import os
import tempfile
import time
from typing import Any

import numpy as np

from tankcar_sim.montecarlo.study import PaperEngine, StudyConfig, dask_client, run_study

LANES = 25
GROUPS_PER_WORKER = 4
#: Simulated seconds of the engine's warm-up batch in the timing worker (module doc).
WARMUP_DURATION = 1.0


def _engine_task(engine: PaperEngine, warmup: Any, setup: Any, realizations: np.ndarray) -> dict[str, float]:
    c0 = time.process_time()
    engine.run_batch(warmup, realizations)       # the worker's first batch: loads the compiled code
    warm_cpu = time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    engine.run_batch(setup, realizations)
    t1, c1 = time.perf_counter(), time.process_time()
    engine.run_single(setup, int(realizations[0]))
    t2 = time.perf_counter()
    return {'batch_wall': t1 - t0, 'batch_cpu': c1 - c0, 'single_wall': t2 - t1, 'warmup_cpu': warm_cpu,
            'threads': os.environ.get('OPENBLAS_NUM_THREADS', '')}


def _study(workers: int, groups_per_worker: int, duration: float | None,
           contact: str | None = None) -> dict[str, float]:
    """Return a whole study on a local cluster; rates from the compute phase (submit -> last result).

    ``contact`` overrides the vehicle's contact model (None: the preset's).
    """
    runs = LANES * groups_per_worker * workers
    cfg = StudyConfig(runs=runs, seed=11, duration=duration, batch_size=LANES,
                      overrides=() if contact is None else (('contact', contact),))
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        outcome = run_study(cfg, os.path.join(tmp, 'study'), engine=PaperEngine(lanes=LANES),
                            workers=workers, progress=None, figures=True)
        total = time.perf_counter() - t0
    if not outcome.complete:
        raise RuntimeError(f'benchmark study with {workers} workers did not complete')
    return {'runs': runs, 'total_s': total, 'startup_s': outcome.startup_s,
            'compute_s': outcome.compute_s, 'finish_s': outcome.finish_s,
            'rate': runs / outcome.compute_s}


def _extrapolated_1000_s(study: dict[str, float]) -> float:
    """Return a study's start-up + finish + 1000 runs at its compute-phase rate, s."""
    return study['startup_s'] + study['finish_s'] + 1000.0 / study['rate']


def run(duration: float | None = None) -> dict[str, Any]:
    """Measure and return the figures listed in the module docstring.

    Args:
        duration: simulated seconds per run (None = the paper scenario's full run).
    """
    cfg = StudyConfig(runs=LANES, seed=11, duration=duration)
    engine = PaperEngine(lanes=LANES)
    t0 = time.perf_counter()
    setup = engine.prepare(cfg, cfg.cases[0])
    prepare_s = time.perf_counter() - t0
    warm_cfg = StudyConfig(runs=LANES, seed=11, duration=WARMUP_DURATION)
    warmup = engine.prepare(warm_cfg, warm_cfg.cases[0])
    with dask_client(workers=1) as client:
        timing = client.submit(_engine_task, engine, warmup, setup, np.arange(LANES), pure=False).result()
    engine_rate = LANES / timing['batch_wall']
    single_rate = 1.0 / timing['single_wall']
    one = _study(1, GROUPS_PER_WORKER, duration)
    two = _study(2, GROUPS_PER_WORKER, duration)
    fixed = two['startup_s'] + two['finish_s']
    floor = _study(2, GROUPS_PER_WORKER, duration, contact='linear')
    return {
        'scenario': 'paper', 'duration_s': setup.scenario.duration,
        'n_steps': setup.scenario.n_steps, 'lanes': LANES, 'batch_size': LANES,
        'prepare_case_s': round(prepare_s, 3),
        'engine_realizations_per_s_per_worker': round(engine_rate, 3),
        'engine_cpu_s_per_realization': round(timing['batch_cpu'] / LANES, 4),
        'engine_warmup_cpu_s': round(timing['warmup_cpu'], 2),
        'contact': setup.scenario.params.contact,
        'single_run_realizations_per_s': round(single_rate, 3),
        'batched_vs_single_speedup': round(engine_rate / single_rate, 2),
        'study_1_worker_realizations_per_s': round(one['rate'], 3),
        'study_2_workers_realizations_per_s': round(two['rate'], 3),
        'scaling_2_vs_1': round(two['rate'] / one['rate'], 3),
        'engine_vs_study_1_worker': round(engine_rate / one['rate'], 3),
        'study_2_workers_startup_s': round(two['startup_s'], 2),
        'study_2_workers_finish_s': round(two['finish_s'], 2),
        'study_runs_measured': {'1_worker': one['runs'], '2_workers': two['runs']},
        'extrapolated_1000_runs_2_workers_s': round(_extrapolated_1000_s(two), 1),
        # Load-independent estimate: engine CPU seconds shared by 2 busy cores.
        'extrapolated_1000_runs_2_cores_from_cpu_s': round(
            fixed + timing['warmup_cpu'] + 1000.0 * timing['batch_cpu'] / LANES / 2.0, 1),
        'linear_contact_study_2_workers_realizations_per_s': round(floor['rate'], 3),
        'study_2_workers_vs_linear_contact': round(floor['rate'] / two['rate'], 3),
        'extrapolated_1000_runs_2_workers_s_linear_contact': round(_extrapolated_1000_s(floor), 1),
        'target_1000_runs_s': 120.0,
        'load_average_1min': round(os.getloadavg()[0], 2),
    }


if __name__ == '__main__':
    import json
    import sys
    print(json.dumps(run(float(sys.argv[1]) if len(sys.argv) > 1 else None), indent=2))
