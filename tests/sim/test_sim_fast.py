"""The fast batch engine: closed-loop recursion, exact jack fallback, buffers, BLAS threads.

Uses the synthetic 44-state plant of ``test_sim_loop`` (no tank-car
physics) so the limit regimes can be chosen freely, plus one short paper
run where the jack rate limit engages now and then.
"""
from __future__ import annotations

import numpy as np
import pytest

from tankcar_sim.vehicle import layout
from tankcar_sim.simulation import simulate as sim
from tankcar_sim.simulation.actuator import JackActuator, JackParams, load_jack_params
from tankcar_sim.simulation.discrete import discretize
from tankcar_sim.simulation.simulate import (SimulationError, TrackBatch, closed_loop_matrix, simulate,
                                  simulate_batch)

from test_sim_loop import FakeExcitation, synthetic_model

N_STEPS = 700


@pytest.fixture(scope='module')
def plant():
    return discretize(synthetic_model(), 1e-3)


@pytest.fixture(scope='module')
def gain():
    return np.random.default_rng(5).normal(scale=50.0, size=(4, 44))


def _free_peaks(plant, gain):
    """Largest |force| and |force step| of the unlimited jack on the fake excitations."""
    jp = JackParams(0.01, float('inf'), float('inf'))
    f, d = 0.0, 0.0
    for p in (0.0, 0.7, 1.9):
        w = layout.disturbance_vector(*FakeExcitation(p).sample(N_STEPS + 1, plant.dt))
        u = simulate(plant, w, K=gain, jack_params=jp).u_applied
        f = max(f, np.abs(u).max())
        d = max(d, np.abs(np.diff(u, axis=0)).max())
    return f, d


def _compare(plant, gain, jp, excs, chunk=160):
    fast = simulate_batch(plant, excs, N_STEPS, K=gain, jack_params=jp, decimate=1, chunk=chunk)
    exact = simulate_batch(plant, excs, N_STEPS, K=gain, jack_params=jp, decimate=1, chunk=chunk,
                           method='exact')
    for r, exc in enumerate(excs):
        w = layout.disturbance_vector(*exc.sample(N_STEPS + 1, plant.dt))
        for ctrl, K in (('passive', None), ('lqr', gain)):
            ref = simulate(plant, w, K=K, jack_params=jp)
            col = fast.column(r, ctrl)
            scale = np.abs(ref.x).max()
            assert np.abs(fast.x_decimated[:, :, col] - ref.x).max() <= 1e-12 * scale
            assert np.abs(exact.x_decimated[:, :, col] - ref.x).max() <= 1e-12 * scale
            np.testing.assert_allclose(fast.peak_abs[col], np.abs(ref.x).max(axis=0),
                                       rtol=1e-10, atol=1e-12 * scale)
            peak_u = np.abs(ref.u_applied).max()
            assert fast.jack_peak_abs[col] == pytest.approx(peak_u, rel=1e-10, abs=1e-12)
    np.testing.assert_allclose(fast.final_state, exact.final_state, rtol=0,
                               atol=1e-12 * np.abs(exact.x_decimated).max())
    assert exact.exact_steps == N_STEPS + 1
    return fast


def test_closed_loop_matrix_is_one_unclipped_loop_step(plant, gain):
    jp = JackParams(0.01, float('inf'), float('inf'))
    jack = JackActuator(jp, plant.dt)
    rng = np.random.default_rng(1)
    x, f_prev, w = rng.normal(size=44), rng.normal(size=4), rng.normal(size=48)
    jack.reset(f_prev)
    f = jack.step(-gain @ x)
    x_next = plant.Ad @ x + plant.Bd @ f + plant.Gd @ w
    z_next = closed_loop_matrix(plant, gain, jack) @ np.concatenate([x, f_prev])
    z_next[:44] += plant.Gd @ w
    np.testing.assert_allclose(z_next[:44], x_next, rtol=1e-12, atol=1e-12 * np.abs(x_next).max())
    np.testing.assert_allclose(z_next[44:], f, rtol=1e-12)


def test_no_limit_engaged_runs_without_fallback(plant, gain):
    fmax, dmax = _free_peaks(plant, gain)
    jp = JackParams(0.01, 2.0 * dmax / plant.dt, 2.0 * fmax)
    fast = _compare(plant, gain, jp, [FakeExcitation(p) for p in (0.0, 0.7, 1.9)])
    assert fast.exact_steps == 0


def test_limits_engaging_now_and_then_fall_back_to_the_exact_loop(plant, gain):
    fmax, dmax = _free_peaks(plant, gain)
    # below the free peaks: both limits clip part of the time
    jp = JackParams(0.01, 0.7 * dmax / plant.dt, 0.8 * fmax)
    fast = _compare(plant, gain, jp, [FakeExcitation(p) for p in (0.0, 0.7, 1.9)])
    assert 0 < fast.exact_steps <= N_STEPS + 1


def test_limits_engaged_all_the_time(plant, gain):
    jp = JackParams(0.0, 20.0, 0.1)  # ideal lag, tiny limits
    fast = _compare(plant, gain, jp, [FakeExcitation(p) for p in (0.3, 2.2)], chunk=97)
    assert fast.exact_steps > N_STEPS // 2


def test_results_do_not_depend_on_prefetch_or_blas_fallback(plant, gain, monkeypatch):
    jp = JackParams(0.01, 1e3, 1.0)
    excs = [FakeExcitation(p) for p in (0.1, 0.9, 1.7, 2.5)]
    kwargs = dict(K=gain, jack_params=jp, decimate=7, chunk=50)
    a = simulate_batch(plant, excs, N_STEPS, prefetch=True, **kwargs)
    b = simulate_batch(plant, excs, N_STEPS, prefetch=False, **kwargs)
    for key in ('peak_abs', 'peak_max', 'peak_min', 'jack_peak_abs', 'x_decimated',
                'outputs_decimated', 'final_state', 't_decimated'):
        assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert a.exact_steps == b.exact_steps
    # numpy stand-in for the compiled in-place BLAS recursion: same results to rounding
    monkeypatch.setattr(sim, '_GEMM', sim._np_gemm)
    c = simulate_batch(plant, excs, N_STEPS, prefetch=True, **kwargs)
    np.testing.assert_allclose(c.x_decimated, a.x_decimated, rtol=0,
                               atol=1e-12 * np.abs(a.x_decimated).max())


def test_inplace_gemm_updates_the_buffer():
    gemm = sim._inplace_gemm()
    assert gemm is sim._blas_recur  # the compiled BLAS recursion works in place here
    rng = np.random.default_rng(2)
    M = rng.normal(size=(5, 5))
    S = rng.normal(size=(4, 3, 5))
    expected = S.copy()
    for i in range(3):
        expected[i + 1] += expected[i] @ M.T
    gemm(np.asfortranarray(M), S, 0, 3)
    np.testing.assert_allclose(S, expected, rtol=1e-13)


def test_blas_threads_limited_during_the_batch_and_restored(plant):
    from tankcar_ros.blas import openblas_controls
    controls = openblas_controls()
    assert controls  # numpy's and SciPy's OpenBLAS in this environment
    before = [get() for get, _ in controls]
    seen: list[list[int]] = []

    class Probe(FakeExcitation):
        def sample(self, n_steps, dt, t0=0.0):
            seen.append([get() for get, _ in controls])
            return super().sample(n_steps, dt, t0)

    simulate_batch(plant, [Probe(0.0)], 120, controllers=('passive',), chunk=50, prefetch=False)
    assert seen and all(v == [1] * len(controls) for v in seen)
    assert [get() for get, _ in controls] == before
    seen.clear()
    simulate_batch(plant, [Probe(0.0)], 20, controllers=('passive',), blas_threads=None)
    assert seen == [before]


def test_invalid_method_and_threads_are_named(plant):
    with pytest.raises(SimulationError, match="'turbo'"):
        simulate_batch(plant, [FakeExcitation(0.0)], 10, controllers=('passive',), method='turbo')
    with pytest.raises(SimulationError, match='blas_threads'):
        simulate_batch(plant, [FakeExcitation(0.0)], 10, controllers=('passive',), blas_threads=0)


def test_paper_run_with_a_rate_limit_that_engages():
    from tankcar_sim.control.design import design_gains
    from tankcar_sim.vehicle.model import build_model
    from tankcar_sim.montecarlo.study import QUANTITIES
    from tankcar_sim.simulation.scenario import paper_scenario
    sc = paper_scenario(duration=1.5)
    model = build_model(sc.params, sc.speed)
    plant = discretize(model, sc.dt)
    K = design_gains(sc.params, sc.speed, sc.dt, model=model, **sc.design_options).K
    nominal = load_jack_params()
    tb = TrackBatch.from_scenario(sc, (0, 1, 2))
    runs = {}
    for label, jp in (('nominal', nominal),
                      ('tight', JackParams(nominal.time_constant, 1.5e4, nominal.force_limit))):
        for method in ('fast', 'exact'):
            # from rest: the equilibrium start's step command at t = 0 would engage the limits
            runs[label, method] = simulate_batch(plant, tb, sc.n_steps, K=K, jack_params=jp,
                                                 model=model, quantities=QUANTITIES, chunk=600,
                                                 method=method, start='rest')
    assert runs['nominal', 'fast'].exact_steps == 0
    assert 0 < runs['tight', 'fast'].exact_steps < sc.n_steps
    for label in ('nominal', 'tight'):
        fast, exact = runs[label, 'fast'], runs[label, 'exact']
        np.testing.assert_allclose(fast.peak_abs, exact.peak_abs, rtol=1e-10)
        np.testing.assert_allclose(fast.peak_max, exact.peak_max, rtol=1e-10, atol=1e-15)
        np.testing.assert_allclose(fast.jack_peak_abs, exact.jack_peak_abs, rtol=1e-10)
    # the tight rate limit changes the active car, not the passive one
    a = runs['tight', 'fast']
    lqr = [a.column(r, 'lqr') for r in range(3)]
    assert not np.allclose(a.peak_abs[lqr], runs['nominal', 'fast'].peak_abs[lqr], rtol=1e-6)


def test_auto_chunk_keeps_track_arrays_below_the_mmap_threshold(plant):
    from tankcar_sim.simulation.simulate import AUTO_CHUNK_MAX, AUTO_CHUNK_MIN, auto_chunk
    assert auto_chunk(1) == auto_chunk(25) == AUTO_CHUNK_MAX
    for n in (60, 100, 200):
        c = auto_chunk(n)
        assert c < AUTO_CHUNK_MAX and c * n * 24 * 8 < 32 << 20
    assert auto_chunk(10 ** 6) == AUTO_CHUNK_MIN
    with pytest.raises(SimulationError, match='0'):
        auto_chunk(0)
    # the default is auto_chunk(number of realisations), bit for bit
    excs = [FakeExcitation(p) for p in (0.4, 1.3)]
    a = simulate_batch(plant, excs, 3100, controllers=('passive',))
    b = simulate_batch(plant, excs, 3100, controllers=('passive',), chunk=auto_chunk(2))
    assert np.array_equal(a.peak_abs, b.peak_abs) and np.array_equal(a.final_state, b.final_state)


@pytest.mark.filterwarnings('ignore::RuntimeWarning')
def test_runaway_loop_without_limits_falls_back_instead_of_failing(plant):
    # An unstable gain and no limits: forces overflow to inf/NaN; |inf| <= inf
    # must still count as a violation, and the exact loop (which holds
    # non-finite commands) takes over without error.
    jp = JackParams(0.01, float('inf'), float('inf'))
    K = -1e7 * np.ones((4, 44))
    excs = [FakeExcitation(0.1), FakeExcitation(0.9)]
    for method in ('fast', 'exact'):
        res = simulate_batch(plant, excs, 3000, K=K, jack_params=jp, chunk=500, method=method)
        lqr = [res.column(r, 'lqr') for r in range(2)]
        assert np.all(res.jack_peak_abs[lqr] > 1e100)
        assert res.exact_steps > 0


def test_controller_subsets_and_order_give_the_same_columns(plant, gain):
    jp = JackParams(0.01, 1e3, 1.0)
    excs = [FakeExcitation(0.1), FakeExcitation(0.9)]
    kw = dict(K=gain, jack_params=jp, chunk=120)
    both = simulate_batch(plant, excs, 500, **kw)
    active = simulate_batch(plant, excs, 500, controllers=('lqr',), **kw)
    reverse = simulate_batch(plant, excs, 500, controllers=('lqr', 'passive'), **kw)
    for r in range(2):
        for ctrl in ('passive', 'lqr'):
            ref = both.peak_abs[both.column(r, ctrl)]
            assert np.array_equal(reverse.peak_abs[reverse.column(r, ctrl)], ref)
        assert np.array_equal(active.peak_abs[active.column(r, 'lqr')], both.peak_abs[both.column(r, 'lqr')])
    zero = simulate_batch(plant, excs, 0, **kw)  # one sample, no step
    assert not zero.final_state.any() and not zero.jack_peak_abs.any()


def test_several_static_gain_cars_on_the_fast_path_equal_the_reference_loop(plant, gain):
    # Two active cars (own closed-loop matrices, limits engaging now and then) and
    # two zero-gain cars (one in the shared G_d w buffer, one in its own).
    from tankcar_lqr.controllers import Passive, StaticGain
    from tankcar_sim.simulation.loop import run_loop
    jp = JackParams(0.01, 20.0, 0.1)
    cars = ('passive', StaticGain(gain, name='lqr'), StaticGain(0.5 * gain, name='soft'),
            Passive(4, 44, name='idle'))
    excs = [FakeExcitation(0.3), FakeExcitation(1.4)]
    fast = simulate_batch(plant, excs, 400, K=gain, jack_params=jp, controllers=cars, decimate=1, chunk=90)
    assert fast.exact_steps > 0    # the limits made the fallback run
    for r, exc in enumerate(excs):
        w = layout.disturbance_vector(*exc.sample(401, plant.dt))
        for car in cars:
            ctrl = sim.car_controller(car, gain)
            ref = run_loop(plant, ctrl, JackActuator(jp, plant.dt), w)
            got = fast.x_decimated[:, :, fast.column(r, ctrl.name)]
            assert np.abs(got - ref.x).max() <= 1e-12 * np.abs(ref.x).max(), ctrl.name
            assert fast.jack_peak_abs[fast.column(r, ctrl.name)] == pytest.approx(
                np.abs(ref.u_applied).max(), rel=1e-10, abs=1e-12)
    with pytest.raises(SimulationError, match="'lqr' is given twice"):
        simulate_batch(plant, excs, 10, K=gain, jack_params=jp, controllers=('lqr', StaticGain(gain)))


def test_compiled_recursion_equals_scipys_dgemm_wrapper_bit_for_bit():
    # the same BLAS routine with the same arguments as SciPy's wrapper (the recursion before it)
    from scipy.linalg.blas import dgemm
    rng = np.random.default_rng(5)
    MF = np.asfortranarray(rng.normal(size=(48, 48)) * 0.1)
    S = rng.normal(size=(40, 25, 48))
    expected = S.copy()
    for i in range(39):
        dgemm(1.0, MF, expected[i].T, 1.0, expected[i + 1].T, overwrite_c=1)
    sim._blas_recur(MF, S, 0, 39)
    assert np.array_equal(S, expected)


def test_dgemm_update_accumulates_with_and_without_transposed_b():
    from tankcar_sim.simulation import gemm
    rng = np.random.default_rng(6)
    A = np.asfortranarray(rng.normal(size=(7, 3)))     # m x k
    B = np.asfortranarray(rng.normal(size=(3, 5)))     # k x n
    Bt = np.asfortranarray(B.T.copy())                 # n x k, op(B) = B^T
    C0 = np.asfortranarray(rng.normal(size=(7, 5)))
    args = gemm.GemmArgs().tuple()
    for trans_b, b, ldb in ((0, B, 3), (1, Bt, 5)):
        C = C0.copy(order='F')
        gemm.dgemm_update(gemm.DGEMM, trans_b, 7, 5, 3, A.ctypes.data, 7, b.ctypes.data, ldb, C.ctypes.data, 7,
                          *args)
        np.testing.assert_allclose(C, C0 + A @ B, rtol=1e-14, atol=1e-14)
