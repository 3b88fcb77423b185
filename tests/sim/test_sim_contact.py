"""The nonlinear wheel-rail contact through the one loop: regression, start state, batch, sub-steps."""
from __future__ import annotations

import numpy as np
import pytest

from tankcar_sim.simulation.discrete import discretize
from tankcar_sim.simulation.scenario import paper_scenario
from tankcar_sim.simulation.simulate import (SimulationError, TrackBatch, excitation_w, initial_state,
                                             run_scenario, simulate_batch, vehicle_plant)
from tankcar_sim.vehicle import layout
from tankcar_sim.vehicle.contact import WheelRailContact, quasi_static_state
from tankcar_sim.vehicle.model import build_model
from tankcar_sim.vehicle.outputs import OUTPUT_NAMES

WHEELS = [f'wheel{j}{s}' for j in range(1, 5) for s in ('left', 'right')]


def _scenario(duration, contact='nonlinear'):
    return paper_scenario(duration=duration, overrides={'contact': contact})


def test_linear_contact_from_rest_is_todays_plant_exactly():
    """contact: linear and start='rest' is the linear ZOH recursion of before, bit for bit."""
    sc = _scenario(0.3, 'linear')
    model = build_model(sc.params, sc.speed)
    plant = vehicle_plant(model, sc.dt)
    assert plant.is_linear and plant.nonlinear is None
    traj = run_scenario(sc, 'passive', model=model, start='rest', outputs=False)
    ref = discretize(model, sc.dt)
    w = excitation_w(sc.track(), sc.n_steps + 1, sc.dt)
    x = np.zeros(44)
    for k in range(sc.n_steps + 1):
        assert np.array_equal(traj.x[k], x)
        x = ref.Ad @ x + ref.Bd @ np.zeros(4) + ref.Gd @ w[k]
    # The equilibrium start differs only by the start: the same recursion from x0.
    eq = run_scenario(sc, 'passive', model=model, outputs=False)
    x0 = quasi_static_state(model, w[0])
    assert np.array_equal(eq.x[0], x0) and np.any(x0 != 0)
    assert np.array_equal(eq.x[1], ref.Ad @ x0 + ref.Bd @ np.zeros(4) + ref.Gd @ w[0])


def test_paper_run_starts_from_equilibrium_without_flange_contact():
    sc = _scenario(1.0)
    model = build_model(sc.params, sc.speed)
    plant = vehicle_plant(model, sc.dt)
    assert not plant.is_linear and isinstance(plant.nonlinear, WheelRailContact)
    traj = run_scenario(sc, 'passive', model=model, plant=plant)
    assert traj.meta['start'] == 'equilibrium' and traj.meta['contact'] == 'nonlinear'
    o = traj.outputs
    ff = o[:, [OUTPUT_NAMES.index(f'{w}_flange_force') for w in WHEELS]]
    assert np.all(ff[0] == 0.0)                              # no flange contact (or impact) at t = 0
    # The start is the quasi-static state: no acceleration at t = 0 on the track values.
    ws = traj.w[0].copy()
    ws[1::2] = 0.0
    x0 = traj.x[0]
    acc = model.A @ x0 + model.G @ ws + plant.nonlinear.input_matrix @ plant.nonlinear.force(x0, ws)
    assert np.max(np.abs(acc)) < 1e-6
    # ... and the rails are already 14-19 mm off at t = 0: from rest the wheelsets would sit there.
    rail = o[0, [OUTPUT_NAMES.index(f'wheelset{j}_lateral_rail') for j in range(1, 5)]]
    al = traj.w[0, [layout.disturbance_index(f'wheelset{j}_alignment') for j in range(1, 5)]]
    assert np.all(np.abs(al) > 0.01) and np.all(np.abs(rail) < 0.004)
    # The start transient stays inside the clearance (the first second).
    pen = o[:, [OUTPUT_NAMES.index(f'{w}_flange_penetration') for w in WHEELS]]
    assert np.all(pen < 0.0)


def test_batch_equals_offline_with_the_nonlinear_contact():
    sc = _scenario(0.5)
    model = build_model(sc.params, sc.speed)
    plant = vehicle_plant(model, sc.dt)
    names = ['wheelset1_lateral_rail', 'wheel1left_YQ', 'wheel2right_Q', 'wheel1right_flange_force']
    res = simulate_batch(plant, TrackBatch.from_scenario(sc, [0, 3]), sc.n_steps, controllers=('passive',),
                         model=model, method='exact', quantities=names)
    for col, r in enumerate((0, 3)):
        traj = run_scenario(sc.with_(realization=r), 'passive', model=model, plant=plant)
        scale = np.max(np.abs(traj.x))
        assert np.max(np.abs(res.final_state[:, col] - traj.x[-1])) <= 1e-10 * scale
        for i, n in enumerate(res.output_names):
            assert res.peak_abs[col, i] == pytest.approx(np.max(np.abs(traj.get(n))), rel=1e-9, abs=1e-9)
    # the fast engine has its own path for the contact (simulation.contact_batch): the same to rounding
    fast = simulate_batch(plant, TrackBatch.from_scenario(sc, [0, 3]), sc.n_steps, controllers=('passive',),
                          model=model, method='fast', quantities=names)
    np.testing.assert_allclose(fast.peak_abs, res.peak_abs, rtol=1e-9, atol=1e-9)
    # a nonlinear term without affine rows still has no fast engine
    from tankcar_sim.simulation.discrete import discretize

    class Cubic:
        name, substeps = 'cubic', 1
        input_matrix = plant.nonlinear.input_matrix

        def force(self, x, w):
            return np.zeros((8,) + x.shape[1:])
    with pytest.raises(SimulationError, match="fast.*'cubic'"):
        simulate_batch(discretize(model, sc.dt, nonlinear=Cubic()), TrackBatch.from_scenario(sc, [0]),
                       sc.n_steps, controllers=('passive',), model=model, method='fast')


def test_initial_state_choices():
    sc = _scenario(0.1)
    model = build_model(sc.params, sc.speed)
    plant = vehicle_plant(model, sc.dt)
    w0 = excitation_w(sc.track(), 1, sc.dt)[0]
    assert np.all(initial_state(model, plant, w0, 'rest') == 0.0)
    assert np.array_equal(initial_state(model, plant, w0), quasi_static_state(model, w0, plant.nonlinear))
    with pytest.raises(SimulationError, match="unknown start 'moving'"):
        initial_state(model, plant, w0, 'moving')


@pytest.mark.parametrize('preset', [None, 'y25'])
def test_substeps_converge_on_the_paper_track(preset):
    """Peaks (flange forces, Y/Q, rail-relative lateral) change < 1 % from N to 2N sub-steps.

    N is each preset's own ``contact_substeps`` (paper 1, y25 2). 6 s of the paper run (tangent
    track with class-3 irregularities): the wheelsets reach the flange several times (the
    stiffest part of the term, k_f on m_w: 19 Hz).
    """
    from tankcar_sim.vehicle.params import preset_path
    sc = paper_scenario(duration=6.0, overrides={'contact': 'nonlinear'},
                        params_path=None if preset is None else preset_path(preset))
    model = build_model(sc.params, sc.speed)
    n1 = vehicle_plant(model, sc.dt).nonlinear.substeps
    assert n1 == int(sc.params.contact_substeps) == (1 if preset is None else 2)
    names = ([f'{w}_flange_force' for w in WHEELS] + [f'{w}_YQ' for w in WHEELS]
             + [f'wheelset{j}_lateral_rail' for j in range(1, 5)])
    peaks = {}
    for s in (n1, 2 * n1):
        plant = discretize(model, sc.dt, nonlinear=WheelRailContact(model, substeps=s))
        traj = run_scenario(sc, 'passive', model=model, plant=plant)
        peaks[s] = np.array([np.max(np.abs(traj.get(n))) for n in names])
    n, n2 = peaks[n1], peaks[2 * n1]
    assert np.max(n[:8]) > 5e3                      # the comparison is not vacuous: flange contact
    rel = np.abs(n - n2) / np.maximum(np.abs(n2), 1e-12)
    assert np.all(rel[n2 > 0] < 0.01), dict(zip(names, rel))


def test_where_newton_fails_the_plant_relaxes_onto_the_equilibrium():
    """Seed 0, realization 58: where Newton stalls at a flange kink, the relaxed start is a root.

    Newton and hybrid Powell leave 1.2 kN there; the relaxed start solves the
    same equations, in a batch and alone.
    """
    from tankcar_sim.vehicle.contact import QuasiStaticError
    sc = paper_scenario(seed=0)
    model = build_model(sc.params, sc.speed)
    plant = vehicle_plant(model, sc.dt)
    w0 = np.stack([excitation_w(sc.with_(realization=r).track(), 1, sc.dt)[0] for r in (57, 58)], axis=1)
    with pytest.raises(QuasiStaticError, match=r'column 1: 1\.\d+e\+03 N') as info:
        quasi_static_state(model, w0, plant.nonlinear)
    assert list(info.value.columns) == [1]
    x0 = initial_state(model, plant, w0)
    ws = w0.copy()
    ws[1::2] = 0.0
    acc = model.A @ x0 + model.G @ ws + plant.nonlinear.input_matrix @ plant.nonlinear.force(x0, ws)
    tol = 1e-9 * model.params.wheel_load   # quasi_static_state's own tolerance on the force residual
    force_residual = model.M @ acc[layout.N_DOF:]
    assert np.max(np.abs(force_residual)) < tol
    assert np.all(x0[layout.N_DOF:] == 0.0)
    # the converged column is Newton's own; neither depends on the batch beyond rounding
    np.testing.assert_allclose(x0[:, 0], quasi_static_state(model, w0[:, 0], plant.nonlinear), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(initial_state(model, plant, w0[:, 1]), x0[:, 1], rtol=1e-9, atol=1e-12)
