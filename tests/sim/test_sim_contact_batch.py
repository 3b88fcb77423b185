"""The fast batch engine of the nonlinear contact (simulation.contact_batch) against the reference loop."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tankcar_sim.simulation.actuator import load_jack_params
from tankcar_sim.simulation.contact_batch import ContactStepMatrices, advance_rows, supports, track_quantities
from tankcar_sim.simulation.discrete import step
from tankcar_sim.simulation.scenario import paper_scenario
from tankcar_sim.simulation.simulate import TrackBatch, simulate_batch, vehicle_plant
from tankcar_sim.vehicle.contact import WheelRailContact
from tankcar_sim.vehicle.model import build_model

WHEELS = [f'wheel{j}{s}' for j in range(1, 5) for s in ('left', 'right')]


@pytest.fixture(scope='module')
def paper():
    sc = paper_scenario(duration=6.0, overrides={'contact': 'nonlinear'})
    model = build_model(sc.params, sc.speed)
    return sc, model, vehicle_plant(model, sc.dt)


@pytest.fixture(scope='module')
def gain(paper):
    from tankcar_sim.control.design import design_gains
    sc, model, _ = paper
    return design_gains(sc.params, sc.speed, sc.dt, model=model, **dict(sc.design_options)).K


def _quantities(model, n: int, rng) -> tuple[np.ndarray, np.ndarray]:
    """States and excitations spanning no contact, flange contact, full sliding and lifted wheels."""
    scale = np.concatenate([np.full(22, 4e-3), np.full(22, 0.3)])
    x = rng.normal(size=(44, n)) * scale[:, None] * rng.choice([0.05, 0.3, 1.0, 3.0], size=n)
    w = rng.normal(size=(48, n)) * 4e-3
    return x, w


@pytest.mark.parametrize('saturation, flange', [(True, True), (True, False), (False, True), (False, False)])
def test_column_kernel_is_the_force_bit_for_bit(paper, saturation, flange):
    _, model, _ = paper
    term = WheelRailContact(model, saturation=saturation, flange=flange)
    x, w = _quantities(model, 400, np.random.default_rng(3))
    z = term._rx @ x + (term._rw @ w + term._r0[:, None])
    pen = z[:8]
    assert np.any(pen > 0) and np.any(np.all(pen <= 0, axis=0))        # both branches are exercised
    kernel = term.column_kernel(x.shape[1])
    out, parts = np.empty((8, x.shape[1])), np.empty((24, x.shape[1]))
    assert np.array_equal(kernel(z, out), term.force(x, w))
    # the exact no-contact shortcut: columns without contact alone give the same values
    free = np.flatnonzero(np.all(pen <= 0, axis=0))
    sub = term.column_kernel(free.size)
    assert np.array_equal(sub(np.ascontiguousarray(z[:, free]), np.empty((8, free.size))), term.force(x, w)[:, free])
    # the recorded parts give the outputs' corrections of evaluate(), for every wheel's Y, Q and flange force
    from tankcar_sim.vehicle.contact_kernel import add_contact_parts
    from tankcar_sim.vehicle.outputs import OutputMap
    kernel(z, out, parts)
    st = term.evaluate(x, w)
    omap = OutputMap(model)
    kinds, wheels, cols = omap.contact_columns
    lin0 = np.random.default_rng(9).normal(size=(x.shape[1], omap.n_lin))
    got = lin0.copy()
    add_contact_parts(parts, term.transfer, kinds, wheels, cols, got)
    want = omap.add_contact_state(lin0.copy(), st.wheel_lateral, st.wheel_load, st.flange_force)
    assert set(zip(kinds.tolist(), wheels.tolist())) == {(k, i) for k in range(3) for i in range(8)}
    exact = cols[kinds != 1]                                  # Y and flange force: bit for bit
    assert np.array_equal(got[:, exact], want[:, exact])
    np.testing.assert_allclose(got[:, cols[kinds == 1]], want[:, cols[kinds == 1]], rtol=1e-13, atol=1e-9)
    # ... and are the kernel's sums in numpy, bit for bit (also from a strided view of the parts)
    lateral = ((parts[:4] + parts[4:8]) - parts[16:20]) + parts[20:]
    sums = omap.add_contact_state(lin0.copy(), np.concatenate([-parts[:4], parts[4:8]]) + parts[16:],
                                  np.concatenate([-term.transfer * lateral, term.transfer * lateral]), parts[16:])
    assert np.array_equal(got, sums)
    view = np.stack([parts, parts], axis=1)[:, 1]
    strided = lin0.copy()
    add_contact_parts(view, term.transfer, kinds, wheels, cols, strided)
    assert np.array_equal(strided, got)


def test_output_corrections_in_one_pass_for_a_selection(paper):
    """add_contact_parts (the fast engine's outputs) on a selection: the kernel's sums, every kind and side."""
    from tankcar_sim.vehicle.contact_kernel import add_contact_parts
    from tankcar_sim.vehicle.outputs import OutputMap
    _, model, _ = paper
    names = ('wheel1left_YQ', 'wheel4right_YQ', 'wheel2left_Y', 'wheel3right_Q', 'wheel1right_flange_force',
             'wheel4left_flange_force', 'body_roll')
    omap = OutputMap(model, names)
    kinds, wheels, cols = omap.contact_columns
    assert set(kinds.tolist()) == {0, 1, 2} and {w < 4 for w in wheels.tolist()} == {True, False}
    term = WheelRailContact(model)
    x, w = _quantities(model, 300, np.random.default_rng(8))
    kernel = term.column_kernel(x.shape[1])
    parts = np.empty((24, x.shape[1]))
    kernel(term._rx @ x + (term._rw @ w + term._r0[:, None]), np.empty((8, x.shape[1])), parts)
    assert np.any(parts[16:] > 0)
    lin = np.random.default_rng(9).normal(size=(x.shape[1], omap.n_lin))
    lateral = ((parts[:4] + parts[4:8]) - parts[16:20]) + parts[20:]
    want = omap.add_contact_state(lin.copy(), np.concatenate([-parts[:4], parts[4:8]]) + parts[16:],
                                  np.concatenate([-term.transfer * lateral, term.transfer * lateral]), parts[16:])
    add_contact_parts(parts, term.transfer, kinds, wheels, cols, lin)
    assert np.array_equal(lin, want)


def test_saturation_branches_are_covered(paper):
    _, model, _ = paper
    term = WheelRailContact(model)
    x, w = _quantities(model, 400, np.random.default_rng(3))
    st = term.evaluate(x, w)
    assert np.any(st.saturation < 1.0 / 3.0 + 1e-12) and np.any(st.saturation > 0.99)


def test_rearranged_step_is_the_etd2rk_step(paper):
    """One step of the compiled rows recursion (module doc of contact_batch) is step() to rounding.

    Also the recorded parts: those of the kernel at the sample (the outputs' contact corrections).
    """
    _, model, plant = paper
    pred = ContactStepMatrices(plant)
    term = plant.nonlinear
    R = 50
    x, w = _quantities(model, R, np.random.default_rng(5))
    u = np.random.default_rng(6).normal(size=(4, R)) * 1e4
    assert np.any(term.evaluate(x, w).flange_force > 0)       # not vacuous: flange contact in some columns
    ref = step(plant, x, u, w)
    w2 = w + np.random.default_rng(7).normal(size=w.shape) * 1e-3      # a second step, another w
    ref2 = step(plant, ref, u, w2)
    S = np.empty((3, R, 44))
    S[0] = x.T
    S[1] = (plant.Bd @ u + plant.Gd @ w).T       # the engine pre-fills the inputs' part
    S[2] = (plant.Bd @ u + plant.Gd @ w2).T
    U = np.empty((2, 48, R))
    track_quantities(np.ascontiguousarray(np.stack([w.T, w2.T])), 0, 2, *pred.w_rows,
                     np.repeat(pred.p0[:, None], R, axis=1), U, np.empty((48, R)))
    np.testing.assert_allclose(U[0], term._rw @ w + term._r0[:, None], rtol=1e-13, atol=1e-9)
    parts = np.empty((2, 24, R))
    work = pred.work_arrays(R)
    advance_rows(S, 0, 2, U, 0, *pred.car(plant.Ad), *pred.x_rows, term.mu * term.transfer, term.flange,
                 term.saturation, parts, *work)
    assert pred.x_rows[1].size < 200 and pred.w_rows[1].size < 200     # the non-zeros only
    assert np.max(np.abs(S[1].T - ref)) <= 1e-12 * np.max(np.abs(ref))
    # the second step starts from the carried quantities
    assert np.max(np.abs(S[2].T - ref2)) <= 1e-12 * np.max(np.abs(ref2))
    kernel = term.column_kernel(R)
    want = np.empty((24, R))
    kernel(term._rx @ x + (term._rw @ w + term._r0[:, None]), np.empty((8, R)), want)
    np.testing.assert_allclose(parts[0], want, rtol=1e-9, atol=1e-6)
    np.testing.assert_array_equal(parts[0, 16:] > 0, want[16:] > 0)   # the same wheels on their flanges


def test_more_than_one_substep_runs_the_reference_loop(paper):
    """The fast engine is for one ETD2RK sub-step; a plant with two is refused by name and 'auto' is exact."""
    sc, model, _ = paper
    from tankcar_sim.simulation.discrete import discretize
    from tankcar_sim.simulation.loop import SimulationError
    plant2 = discretize(model, sc.dt, nonlinear=WheelRailContact(model, substeps=2))
    assert not supports(plant2)
    with pytest.raises(SimulationError, match="2 sub-steps"):
        ContactStepMatrices(plant2)
    tb = TrackBatch.from_scenario(sc.with_(duration=0.2), [0])
    with pytest.raises(SimulationError, match=r"one sub-step only; this plant has 2"):
        simulate_batch(plant2, tb, 200, model=model, controllers=('passive',), method='fast')
    auto = simulate_batch(plant2, tb, 200, model=model, controllers=('passive',))
    exact = simulate_batch(plant2, tb, 200, model=model, controllers=('passive',), method='exact')
    assert np.array_equal(auto.final_state, exact.final_state)


def _compare(fast, exact, rel=1e-9):
    scale = np.max(np.abs(exact.final_state))
    assert np.max(np.abs(fast.final_state - exact.final_state)) <= 1e-10 * scale
    np.testing.assert_allclose(fast.peak_abs, exact.peak_abs, rtol=rel, atol=1e-9)
    np.testing.assert_allclose(fast.peak_max, exact.peak_max, rtol=rel, atol=1e-9)
    np.testing.assert_allclose(fast.jack_peak_abs, exact.jack_peak_abs, rtol=rel, atol=1e-6)


def test_fast_engine_equals_the_reference_loop_through_flange_contact(paper, gain):
    sc, model, plant = paper
    assert supports(plant)
    tb = TrackBatch.from_scenario(sc, [0, 1])
    kw = dict(K=gain, jack_params=load_jack_params(), model=model)
    fast = simulate_batch(plant, tb, sc.n_steps, method='fast', **kw)
    exact = simulate_batch(plant, tb, sc.n_steps, method='exact', **kw)
    ff = [fast.output_names.index(f'{w}_flange_force') for w in WHEELS]
    assert np.max(exact.peak_abs[:, ff]) > 5e3                   # not vacuous: the flanges are hit
    _compare(fast, exact)
    assert 0 < fast.exact_steps < exact.exact_steps             # the jack start transient only


@pytest.mark.parametrize('chunk', [None, 300])      # 300: chunks that end inside a block of 256 steps
def test_fast_engine_falls_back_to_the_reference_loop_at_jack_limits(paper, gain, chunk):
    sc, model, plant = paper
    sc = sc.with_(duration=1.5)
    jack = dataclasses.replace(load_jack_params(), force_limit=3e3)     # clips most of the time
    tb = TrackBatch.from_scenario(sc, [2])
    kw = dict(K=gain, jack_params=jack, model=model, controllers=('lqr', 'passive'),
              quantities=['wheel1left_YQ', 'wheelset1_lateral_rail', 'wheel2right_flange_force',
                          'wheel2right_YQ', 'wheel1right_Q'], decimate=1, chunk=chunk)
    fast = simulate_batch(plant, tb, sc.n_steps, method='fast', **kw)
    exact = simulate_batch(plant, tb, sc.n_steps, method='exact', **kw)
    assert fast.exact_steps > 512
    _compare(fast, exact)
    # every sample's outputs, also in the blocks the reference loop took over part-way: the
    # contact terms of those rows must come from the recomputed states, not the fast rows
    scale = np.max(np.abs(exact.outputs_decimated), axis=(0, 2), keepdims=True)
    np.testing.assert_allclose(fast.outputs_decimated, exact.outputs_decimated, rtol=0,
                               atol=1e-9 * np.max(scale))
    np.testing.assert_allclose(fast.outputs_decimated / np.maximum(scale, 1e-30),
                               exact.outputs_decimated / np.maximum(scale, 1e-30), rtol=0, atol=1e-10)


def test_passive_only_batch(paper):
    sc, model, plant = paper
    sc = sc.with_(duration=1.0)
    tb = TrackBatch.from_scenario(sc, [0, 4, 5])
    kw = dict(controllers=('passive',), model=model, quantities=['wheel3right_Q', 'wheel1left_flange_force'],
              decimate=97, chunk=400)
    fast = simulate_batch(plant, tb, sc.n_steps, method='fast', **kw)
    exact = simulate_batch(plant, tb, sc.n_steps, method='exact', **kw)
    _compare(fast, exact)
    assert np.array_equal(fast.t_decimated, exact.t_decimated)
    np.testing.assert_allclose(fast.x_decimated, exact.x_decimated, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.outputs_decimated, exact.outputs_decimated, rtol=1e-9, atol=1e-6)
