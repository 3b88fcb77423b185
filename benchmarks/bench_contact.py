"""Cost of the nonlinear wheel-rail contact (issue 16) against the linear contact, same run.

Figures (``*_cpu_s``: process CPU seconds, all threads; the machine is shared,
so the ratios measured here in one run are the meaningful numbers):

* ``single_*``: one run of ``SPAN`` s of the paper scenario (best of ``REPEATS``), passive car, the
  single-run reference loop (:func:`tankcar_sim.simulation.simulate.run_scenario`,
  outputs not computed): linear contact, nonlinear contact
  (the paper preset's ``contact_substeps`` ETD2RK sub-steps per 1 ms, ``substeps``),
  ``single_nonlinear_vs_linear``;
* ``batch_*``: ``REALIZATIONS`` realisations x (passive, LQR) over ``SPAN`` s (and
  ``SHORT_SPAN`` s), least CPU time of ``BATCH_ROUNDS`` rounds over all cases after a warm-up call each
  (TRACK's page cache cleared before each timed run: the irregularity synthesis is part of a batch),
  through :func:`tankcar_sim.simulation.simulate.simulate_batch` with the Monte
  Carlo quantities: linear contact with the fast engine (the Monte Carlo's
  default), linear with the exact engine (the reference loop, vectorised over
  the columns), nonlinear with the fast engine (:mod:`tankcar_sim.simulation.contact_batch`,
  the Monte Carlo's engine for it) and with the exact one;
  ``batch_cpu_s_per_realization_*`` extrapolated to the paper run (68 s) from
  the two spans, ``c(68) = c(SHORT) + (c(SPAN) - c(SHORT)) (68 - SHORT) / (SPAN - SHORT)``,
  so the costs paid once per batch (the start from equilibrium, with its
  relaxation for realisations 58 and 64, and the LQR car's start transient
  in the reference loop) are counted once and not scaled with the run (the
  spans are 4 and 16 s: the difference of the two is scaled by 5.3; with 1 and
  4 s it was scaled by 22, and a slow spell of the shared machine in one run
  moved the ratio by up to 0.5: measured 2026-12-18, the nonlinear/linear ratio
  of the cost per simulated second was 1.75, 1.51 and 1.76 over 1-4, 4-12 and
  12-68 s, and 1.74 for whole 68 s runs); and the
  ratios ``batch_nonlinear_vs_linear_fast`` (fast vs fast: issue 16 target
  within 1.5x), ``batch_nonlinear_exact_vs_linear_fast``, ``_vs_linear_exact``
  and ``batch_nonlinear_fast_vs_exact`` (the speed-up of the contact engine);
* ``paper_100_realizations_nonlinear_cpu_s``: the extrapolated CPU time of 100
  paper runs with the nonlinear fast engine in one process (Monte Carlo target
  < 10 s on 2 cores; the study itself: ``bench_montecarlo.py``).

* ``mc_group_cpu_s_{linear,nonlinear}``: the Monte Carlo engine
  (:class:`tankcar_sim.montecarlo.study.PaperEngine`, its default 25 lanes,
  fast engine) on one lane group of the full paper run (seed 0, realisations
  0-24, passive + LQR), warm (compiled code loaded, buffers grown) but with
  TRACK's page cache cleared before each run, as in a study, where each group's
  irregularities are synthesised once; ``mc_group_nonlinear_vs_linear`` and the
  extrapolations ``mc_{100,1000}_runs_2_cores_s_*`` (engine CPU only, spread
  over 2 cores: targets 10 s and 120 s; no start-up or statistics).

The realisations are ``REALIZATION_LIST`` (0-99). Two of them (58, 64) need
the relaxed quasi-static start (:func:`tankcar_sim.simulation.simulate.initial_state`),
about 1 s once per batch, inside the timed figures (once, by the extrapolation).
The Monte Carlo groups run alternately, ``REPEATS`` times each, and the
figure is each one's least CPU time (the machine is shared: the ratio of
two single runs moves by 20 %).
"""
from __future__ import annotations

import os
import time

SPAN = 16.0
#: The shorter span of the batch cases' extrapolation (module doc).
SHORT_SPAN = 4.0
#: Realisations of the batch cases (module doc).
REALIZATION_LIST = tuple(range(100))
REALIZATIONS = len(REALIZATION_LIST)
#: Timed runs of each single run and Monte Carlo group (the figure is the one with the least CPU time).
REPEATS = 3
#: Timed rounds over all batch cases (module doc).
BATCH_ROUNDS = 2


def _timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def _best(fn) -> tuple[float, float]:
    """Return ``(wall, cpu)`` s of the run of ``fn`` with the least CPU time out of ``REPEATS``."""
    return min((_timed(fn)[1:] for _ in range(REPEATS)), key=lambda t: t[1])


def run() -> dict:
    """Measure and return the figures listed in the module docstring."""
    from tankcar_sim.control.design import design_gains
    from tankcar_sim.montecarlo.study import QUANTITIES
    from tankcar_sim.simulation.actuator import load_jack_params
    from tankcar_sim.simulation.scenario import paper_scenario
    from tankcar_sim.simulation.simulate import TrackBatch, run_scenario, simulate_batch, vehicle_plant
    from tankcar_sim.vehicle.model import build_model

    full = paper_scenario().duration
    cases = {}
    for contact in ('linear', 'nonlinear'):
        sc = paper_scenario(duration=SPAN, overrides={'contact': contact})
        model = build_model(sc.params, sc.speed)
        cases[contact] = (sc, model, vehicle_plant(model, sc.dt))
    sc_lin, model_lin, _ = cases['linear']
    K = design_gains(sc_lin.params, sc_lin.speed, sc_lin.dt, model=model_lin, **dict(sc_lin.design_options)).K
    jack = load_jack_params()
    out: dict = {'span_s': SPAN, 'short_span_s': SHORT_SPAN, 'paper_duration_s': full,
                 'substeps': cases['nonlinear'][2].nonlinear.substeps,
                 'realizations': REALIZATIONS}
    single = {}
    for contact, (sc, model, plant) in cases.items():
        # best of REPEATS: the first run in a process may compile the contact kernel (numba, a few s
        # when its cache is stale), which is not the run's cost
        wall, cpu = _best(lambda: run_scenario(sc, 'passive', model=model, plant=plant, outputs=False))
        single[contact] = cpu
        out[f'single_{contact}_s'] = round(wall, 3)
        out[f'single_{contact}_cpu_s'] = round(cpu, 3)
    out['single_nonlinear_vs_linear'] = round(single['nonlinear'] / single['linear'], 2)
    per = {}
    jobs = {}
    for label, contact, method in (('linear_fast', 'linear', 'fast'), ('linear_exact', 'linear', 'exact'),
                                   ('nonlinear', 'nonlinear', 'fast'), ('nonlinear_exact', 'nonlinear', 'exact')):
        sc, model, plant = cases[contact]
        for span in (SHORT_SPAN, SPAN):
            scs = sc.with_(duration=span)
            tb = TrackBatch.from_scenario(scs, REALIZATION_LIST)
            jobs[label, span] = (lambda plant=plant, tb=tb, scs=scs, model=model, method=method:
                                 simulate_batch(plant, tb, scs.n_steps, K=K, jack_params=jack, model=model,
                                                quantities=QUANTITIES, method=method))
    # every case once first (the short span: the chunk size, and so the buffers, do not depend on the span):
    # the first call of a size pays first-call costs (TRACK's plans, fresh pages of the chunk buffers: glibc
    # maps them anew until its mmap threshold has grown); a Monte Carlo worker runs many batches in one
    # process, so the warm figure is its cost. Then BATCH_ROUNDS rounds over all jobs, so a slow spell of
    # the shared machine falls on every case alike; each job's least CPU time counts.
    for (_, span), job in jobs.items():
        if span == SHORT_SPAN:
            job()
    from tankcar_track.batch import clear_cache
    times: dict = {key: [] for key in jobs}
    for _ in range(BATCH_ROUNDS):
        for key, job in jobs.items():
            clear_cache()           # each run synthesises its irregularities, as a batch of a study does
            times[key].append(_timed(job)[1:])
    for label in dict.fromkeys(key[0] for key in jobs):
        (_, c1), (w2, c2) = (min(times[label, span], key=lambda t: t[1]) for span in (SHORT_SPAN, SPAN))
        per[label] = (c1 + (c2 - c1) * (full - SHORT_SPAN) / (SPAN - SHORT_SPAN)) / REALIZATIONS
        out[f'batch_{label}_s'] = round(w2, 3)
        out[f'batch_{label}_start_cpu_s'] = round(max(0.0, c1 - (c2 - c1) * SHORT_SPAN / (SPAN - SHORT_SPAN)), 3)
        out[f'batch_cpu_s_per_realization_{label}'] = round(per[label], 3)
    out['batch_nonlinear_vs_linear_fast'] = round(per['nonlinear'] / per['linear_fast'], 2)
    out['batch_nonlinear_vs_linear_exact'] = round(per['nonlinear'] / per['linear_exact'], 2)
    out['batch_nonlinear_exact_vs_linear_fast'] = round(per['nonlinear_exact'] / per['linear_fast'], 2)
    out['batch_nonlinear_fast_vs_exact'] = round(per['nonlinear'] / per['nonlinear_exact'], 2)
    out['target_within_1_5x_of_linear_met'] = bool(per['nonlinear'] <= 1.5 * per['linear_fast'])
    out['paper_100_realizations_nonlinear_cpu_s'] = round(per['nonlinear'] * 100, 1)
    out.update(_montecarlo_groups())
    out['load_average_1min'] = round(os.getloadavg()[0], 2)
    out['measured_at'] = time.strftime('%Y-%m-%dT%H:%M:%S%z')
    return out


def _montecarlo_groups() -> dict:
    """Measure the Monte Carlo engine's CPU time for one lane group per contact model (module doc)."""
    import numpy as np

    from tankcar_sim.montecarlo.study import PaperEngine, StudyConfig
    from tankcar_track.batch import clear_cache
    out: dict = {}
    engines = {}
    for contact in ('linear', 'nonlinear'):
        cfg = StudyConfig(runs=25, seed=0, overrides=(('contact', contact),))
        engine = PaperEngine(lanes=25)
        setup = engine.prepare(cfg, cfg.cases[0])
        engine.run_batch(setup, np.arange(2))    # warm-up: the engine runs the whole group
        engines[contact] = (engine, setup)
    runs: dict = {contact: [] for contact in engines}
    for _ in range(REPEATS):                     # alternately, so both see the same machine
        for contact, (engine, setup) in engines.items():
            # a study computes each group's track pages once: without this the warm-up's cached pages
            # (~1.1 s of irregularity synthesis per group) would be left out of the figure
            clear_cache()
            runs[contact].append(_timed(lambda: engine.run_batch(setup, np.arange(25)))[2])
    cpu = {contact: min(t) for contact, t in runs.items()}
    for contact in engines:
        out[f'mc_group_cpu_s_{contact}'] = round(cpu[contact], 2)
        out[f'mc_group_cpu_s_{contact}_all'] = [round(t, 2) for t in runs[contact]]
        out[f'mc_100_runs_2_cores_s_{contact}'] = round(4 * cpu[contact] / 2, 1)
        out[f'mc_1000_runs_2_cores_s_{contact}'] = round(40 * cpu[contact] / 2, 1)
    out['mc_group_nonlinear_vs_linear'] = round(cpu['nonlinear'] / cpu['linear'], 2)
    out['mc_targets_met_nonlinear'] = bool(out['mc_100_runs_2_cores_s_nonlinear'] < 10.0
                                           and out['mc_1000_runs_2_cores_s_nonlinear'] < 120.0)
    return out
