"""Nonlinear wheel-rail contact against closed-form physics (tankcar_sim.vehicle.contact).

Sources: Johnson & Vermeulen (1964) and Shen, Hedrick & Elkins (1983) for the
saturation law; Cooperrider (1972) / Knudsen, Feldberg & True (1991) for the
deadband flange spring; Nadal (1896) for the flange-climb limit.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from tankcar_sim.vehicle import layout
from vectors import dist, state
from tankcar_sim.vehicle.contact import (
    FORCE_NAMES, WHEEL_NAMES, ContactError, WheelRailContact, contact_term, flange_force,
    flange_friction_balance, johnson_vermeulen, quasi_static_state, saturation_factor)
from tankcar_sim.vehicle.model import build_model, contact_matrices
from tankcar_sim.vehicle.outputs import OUTPUT_NAMES, compute_outputs, nadal_limit
from tankcar_sim.vehicle.params import ParamsError, load_params

V = 40.0 / 3.6


@pytest.fixture(scope='module')
def model():
    return build_model(load_params(), V)


@pytest.fixture(scope='module')
def term(model):
    return WheelRailContact(model)




def curve(kappa, cant=0.0):
    w = np.zeros(48)
    for j in range(1, 5):
        w[layout.disturbance_index(f'wheelset{j}_curvature')] = kappa
        w[layout.disturbance_index(f'wheelset{j}_cant')] = cant
    return w


# ----------------------------------------------------------------- parameters

def test_contact_parameter_default_nonlinear_and_switchable():
    p = load_params()
    assert p.contact == 'nonlinear' and p.provenance['contact'] == 'assumption'
    assert p.flange_stiffness == pytest.approx(1.823e7) and p.flange_damping > 0
    lin = load_params(overrides={'contact': 'linear'})
    assert lin.contact == 'linear' and lin.provenance['contact'] == 'override'
    assert lin.digest() != p.digest()        # the plant node's digest check sees the choice
    assert lin.choices() == {'contact': 'linear'} and 'contact' not in lin.values()
    with pytest.raises(ParamsError, match="'contact' must be one of linear, nonlinear, got 'hertz'"):
        load_params(overrides={'contact': 'hertz'})


def test_linear_contact_gives_a_linear_plant_and_today_outputs():
    lin = build_model(load_params(overrides={'contact': 'linear'}), V)
    assert contact_term(lin) is None
    non = build_model(load_params(), V)
    assert isinstance(contact_term(non), WheelRailContact)
    # Model matrices do not depend on the contact choice: the nonlinear part is the term only.
    for name in ('A', 'B', 'G'):
        assert np.array_equal(getattr(lin, name), getattr(non, name))
    rng = np.random.default_rng(3)
    x, w = rng.normal(size=(7, 44)) * 1e-3, rng.normal(size=(7, 48)) * 1e-3
    out = compute_outputs(lin, x, None, w)
    ff = [OUTPUT_NAMES.index(f'{wh}_flange_force') for wh in WHEEL_NAMES]
    assert np.all(out[:, ff] == 0.0)


# ------------------------------------------------------------ saturation law

def test_johnson_vermeulen_is_the_published_cubic_with_its_limits():
    u = np.linspace(0.0, 6.0, 601)
    j = johnson_vermeulen(u)
    below = u < 3.0
    # Johnson & Vermeulen: F / (mu N) = 1 - (1 - u/3)^3 up to full sliding at u = 3, then 1.
    assert np.allclose(j[below], 1.0 - (1.0 - u[below] / 3.0) ** 3, rtol=0, atol=1e-15)
    assert np.all(j[~below] == 1.0)
    # Small creep: the linear (Kalker) law, slope 1; the secant J(u)/u = 1 - u/3 + O(u^2).
    assert johnson_vermeulen(1e-6) / 1e-6 == pytest.approx(1.0, abs=1e-6)
    assert johnson_vermeulen(0.03) / 0.03 == pytest.approx(1.0 - 0.01 + 0.03 ** 2 / 27, rel=1e-12)
    # Continuous with zero slope at full sliding, monotonic, never above mu N.
    assert johnson_vermeulen(3.0 - 1e-9) == pytest.approx(1.0, abs=1e-12)
    assert (johnson_vermeulen(3.0) - johnson_vermeulen(3.0 - 1e-4)) / 1e-4 == pytest.approx(0.0, abs=1e-8)
    assert np.all(np.diff(j) >= 0.0) and np.all(j <= 1.0)
    with pytest.raises(ContactError, match='>= 0'):
        johnson_vermeulen(-0.1)


def test_saturation_factor_limits():
    assert saturation_factor(0.0, 1e4) == 1.0
    assert saturation_factor(1e-3, 1e4) == pytest.approx(1.0, abs=1e-6)
    assert saturation_factor(5e4, 1e4) == pytest.approx(0.2)     # full sliding: mu Q / F
    assert saturation_factor(1e4, 0.0) == 0.0                    # lifted wheel: no creep force
    assert saturation_factor(1e4, -5.0) == 0.0
    f = np.linspace(1.0, 9e4, 50)
    assert np.allclose(saturation_factor(f, 3e4) * f, 3e4 * johnson_vermeulen(np.minimum(f / 3e4, 1e9)))


def test_saturated_lateral_creep_force_of_a_yawed_wheelset(model, term):
    """A yawed wheelset: per wheel eps F = mu Q J(F / (mu Q)); linear at small yaw, mu Q at large."""
    p = model.params
    lin = build_model(load_params(overrides={'contact': 'linear'}), V)
    for psi in (1e-6, 2e-3, 5e-2):
        x = state(wheelset1_yaw=psi)
        st = term.evaluate(x, np.zeros(48))
        # Linear creep per wheel: xi_y = -psi, spin -+lambda/r0; no longitudinal creep.
        fy = np.array([p.f11 * psi + p.f12 * p.conicity / p.r0, p.f11 * psi - p.f12 * p.conicity / p.r0])
        o = compute_outputs(lin, x)
        q = np.array([o[OUTPUT_NAMES.index('wheel1left_Q')], o[OUTPUT_NAMES.index('wheel1right_Q')]])
        eps = st.saturation[[WHEEL_NAMES.index('wheel1left'), WHEEL_NAMES.index('wheel1right')]]
        u = np.abs(fy) / (p.mu * q)
        assert np.allclose(eps * np.abs(fy), p.mu * q * johnson_vermeulen(np.minimum(u, 3.0)), rtol=1e-12)
        corrected = np.sum(eps * fy)
        assert st.lateral_force[0] == pytest.approx(corrected - np.sum(fy), rel=1e-12)
        if psi < 1e-5:
            assert np.all(eps > 0.99) and np.all(u < 0.03)             # small creep: ~ linear
        if psi > 1e-2:
            assert corrected == pytest.approx(p.mu * np.sum(q), rel=1e-12)   # full sliding: mu (Q_L + Q_R)
        assert np.all(eps * np.abs(fy) <= p.mu * q * (1 + 1e-12))


def test_zero_without_saturation_and_flange_exactly(model):
    off = WheelRailContact(model, saturation=False, flange=False)
    rng = np.random.default_rng(0)
    x, w = rng.normal(size=(44, 9)) * 1e-3, rng.normal(size=(48, 9)) * 1e-3
    assert off.is_zero and np.array_equal(off.force(x, w), np.zeros((8, 9)))
    # Flange only, all wheelsets inside the clearance: still exactly zero.
    fl = WheelRailContact(model, saturation=False)
    assert np.array_equal(fl.force(x, w), np.zeros((8, 9)))


def test_creep_rows_sum_to_the_linear_model(model, term):
    """Per-wheel creep forces of the term add up to the model's creep terms (contact_matrices)."""
    p = model.params
    rng = np.random.default_rng(1)
    x, w = rng.normal(size=44) * 1e-3, rng.normal(size=48) * 1e-3
    k_c, c_c, dw_c = contact_matrices(p, V)
    total = -k_c @ x[:22] - c_c @ x[22:] + dw_c @ w
    blocks = (term.rows[0] @ np.concatenate([x, w]) + term.rows[1]).reshape(6, 8)
    fy, mz = blocks[3], blocks[4]
    lam, a, r0 = p.conicity, p.a, p.r0
    for k, j in enumerate(range(1, 5)):
        iy, ip = layout.dof_index(f'wheelset{j}_lateral'), layout.dof_index(f'wheelset{j}_yaw')
        y_rel = x[iy] - w[layout.disturbance_index(f'wheelset{j}_alignment')]
        phi_w = lam * y_rel / a + w[layout.disturbance_index(f'wheelset{j}_cross_level')] / (2 * a)
        grav = -p.axle_load * phi_w
        assert fy[k] + fy[4 + k] == pytest.approx(total[iy] - grav, rel=1e-10, abs=1e-9)
        phi_dot = (lam * (x[22 + iy] - w[layout.disturbance_index(f'wheelset{j}_alignment_rate')]) / a
                   + w[layout.disturbance_index(f'wheelset{j}_cross_level_rate')] / (2 * a))
        other = (p.axle_load * a * lam * (x[ip] - w[layout.disturbance_index(f'wheelset{j}_alignment_rate')] / V)
                 - p.I_wy * V / r0 * phi_dot)
        assert mz[k] + mz[4 + k] == pytest.approx(total[ip] - other, rel=1e-10, abs=1e-9)


# ---------------------------------------------------------------- flange law

def test_flange_force_deflection_law(model):
    p = model.params
    fl = WheelRailContact(model, saturation=False)
    d, k, c = p.flange_clearance, p.flange_stiffness, p.flange_damping
    for delta in (0.0, 1e-4, 1e-3, 3e-3):
        for side, sgn in (('left', 1.0), ('right', -1.0)):
            f = fl.force(state(wheelset2_lateral=sgn * (d + delta)), np.zeros(48))
            # Rail on wheelset: -k delta towards the track centre; nothing on the other wheelsets / yaw.
            assert f[1] == pytest.approx(-sgn * k * delta, rel=1e-12, abs=1e-6)
            assert np.all(f[[0, 2, 3, 4, 5, 6, 7]] == 0.0)
            st = fl.evaluate(state(wheelset2_lateral=sgn * (d + delta)), np.zeros(48))
            wheel = WHEEL_NAMES.index(f'wheel2{side}')
            assert st.flange_force[wheel] == pytest.approx(k * delta, rel=1e-12, abs=1e-6)
    # Inside the clearance: nothing, at any speed.
    assert np.all(fl.force(state(wheelset2_lateral=0.99 * d, wheelset2_lateral_rate=1.0), np.zeros(48)) == 0)
    # Damping in contact; a fast retreat never pulls the wheel back to the rail.
    x = state(wheelset2_lateral=d + 1e-3, wheelset2_lateral_rate=0.05)
    assert fl.force(x, np.zeros(48))[1] == pytest.approx(-(k * 1e-3 + c * 0.05))
    x = state(wheelset2_lateral=d + 1e-4, wheelset2_lateral_rate=-1.0)
    assert fl.force(x, np.zeros(48))[1] == 0.0
    assert flange_force(2e-3, 0.0, k, c) == pytest.approx(k * 2e-3)


def test_flange_is_relative_to_the_actual_rails(model):
    p = model.params
    fl = WheelRailContact(model, saturation=False)
    d, k = p.flange_clearance, p.flange_stiffness
    # Rails shifted 5 mm left (alignment): the same wheelset position is 5 mm further from the left rail.
    f = fl.force(state(wheelset1_lateral=d + 6e-3), dist(wheelset1_alignment=5e-3))
    assert f[0] == pytest.approx(-k * 1e-3)
    # A 4 mm wider gauge moves each rail out by 2 mm.
    f = fl.force(state(wheelset1_lateral=-(d + 3e-3)), dist(wheelset1_gauge=4e-3))
    assert f[0] == pytest.approx(k * 1e-3)
    # The rail's lateral velocity enters the damper.
    f = fl.force(state(wheelset1_lateral=d + 1e-3), dist(wheelset1_alignment_rate=-0.01))
    assert f[0] == pytest.approx(-(k * 1e-3 + p.flange_damping * 0.01))


def test_flange_force_enters_Y_and_Q_of_the_flanging_wheel(model):
    p = model.params
    lin = build_model(load_params(overrides={'contact': 'linear'}), V)
    x = state(wheelset3_lateral=p.flange_clearance + 2e-3)
    o = dict(zip(OUTPUT_NAMES, compute_outputs(model, x)))
    o_lin = dict(zip(OUTPUT_NAMES, compute_outputs(lin, x)))
    st = WheelRailContact(model).evaluate(x, np.zeros(48))
    p_f = p.flange_stiffness * 2e-3
    assert o['wheel3left_flange_force'] == pytest.approx(p_f) and o['wheel3right_flange_force'] == 0.0
    assert o['wheel3left_flange_penetration'] == pytest.approx(2e-3)
    assert o['wheel3right_flange_penetration'] == pytest.approx(-2 * p.flange_clearance - 2e-3)
    assert o_lin['wheel3left_flange_penetration'] == pytest.approx(2e-3)   # kinematic: either model
    k = WHEEL_NAMES.index('wheel3left')
    assert o['wheel3left_Y'] == pytest.approx(o_lin['wheel3left_Y'] + st.wheel_lateral[k], rel=1e-12)
    # Left flange pushes the wheelset right at rail level: the flanging (left) wheel gains r0 P / (2a).
    dq = p.r0 * st.lateral_force[2] / (2 * p.a)
    assert o['wheel3left_Q'] == pytest.approx(o_lin['wheel3left_Q'] - dq, rel=1e-12)
    assert o['wheel3left_Q'] > o_lin['wheel3left_Q'] + 0.9 * p.r0 * p_f / (2 * p.a)
    assert o['wheel3left_YQ'] == pytest.approx(o['wheel3left_Y'] / o['wheel3left_Q'])
    assert o['wheel3left_YQ'] > 0.8 * p_f / o['wheel3left_Q']


# ------------------------------------------------------------------ Nadal

def test_nadal_limit_is_the_friction_balance_on_the_flange():
    beta = math.radians(65.0)
    for mu in (0.0, 0.2, 0.3, 0.5):
        lim = nadal_limit(beta, mu)
        assert flange_friction_balance(lim, beta, mu) == pytest.approx(0.0, abs=1e-12)
        assert flange_friction_balance(lim * 1.01, beta, mu) > 0.0      # climbs
        assert flange_friction_balance(lim * 0.99, beta, mu) < 0.0      # holds
    assert nadal_limit(beta, 0.5) == pytest.approx(0.794, abs=5e-4)
    assert nadal_limit(beta, 0.2) == pytest.approx(1.361, abs=5e-4)


# --------------------------------------------------------- quasi-static state

def test_quasi_static_state_linear_is_the_static_solution_for_the_track_values(model):
    rng = np.random.default_rng(5)
    w0 = curve(1 / 700, math.radians(5)) + rng.normal(size=48) * 2e-3
    x0 = quasi_static_state(model, w0)
    w_values = w0.copy()
    w_values[1::2] = 0.0
    assert np.all(x0[22:] == 0.0)
    assert np.allclose(model.A @ x0 + model.G @ w_values, 0.0, atol=1e-9)
    assert np.array_equal(quasi_static_state(model, w_values), x0)      # rates do not enter
    with pytest.raises(ContactError, match='w0 must be finite'):
        quasi_static_state(model, np.full(48, np.nan))


def test_quasi_static_steady_curve_matches_the_linear_solution(model, term):
    """On the paper's main curve (tread contact only) the contact changes the steady state a little."""
    w0 = curve(1 / 700, math.radians(5))
    x_lin = quasi_static_state(model, w0)
    x_non = quasi_static_state(model, w0, term)
    res = model.A @ x_non + model.G @ w0 + term.input_matrix @ term.force(x_non, w0)
    assert np.max(np.abs(res)) < 1e-6
    body = layout.state_index('body_lateral')
    assert x_non[body] == pytest.approx(x_lin[body], rel=0.05)
    assert np.all(term.evaluate(x_non, w0).flange_force == 0.0)


def test_static_equilibrium_of_wheelsets_pushed_onto_the_flange(model, term):
    """R = 150 m without cant at 40 km/h: 0.82 m/s^2 outwards, the wheelsets go onto the outer flange."""
    p = model.params
    w0 = curve(1 / 150)
    x_lin = quasi_static_state(model, w0)
    x_non = quasi_static_state(model, w0, term)
    d = p.flange_clearance
    ys = [layout.state_index(f'wheelset{j}_lateral') for j in range(1, 5)]
    assert np.all(x_lin[ys] < -2 * d)                      # the linear tread model would leave the rail
    st = term.evaluate(x_non, w0)
    right = [WHEEL_NAMES.index(f'wheel{j}right') for j in range(1, 5)]
    pen = -x_non[ys] - d
    assert np.all(pen > 0) and np.all(pen < 3e-3)          # on the flange, a few mm at most
    assert np.allclose(st.flange_force[right], p.flange_stiffness * pen, rtol=1e-9)   # static: spring only
    assert np.all(st.flange_force[:4] == 0.0)
    # Whole-car lateral balance: rail forces carry the centrifugal load of every mass.
    o = dict(zip(OUTPUT_NAMES, compute_outputs(model, x_non, None, w0)))
    rails = sum(o[f'wheel{j}left_Y'] - o[f'wheel{j}right_Y'] for j in range(1, 5))
    mass = p.m_c + p.m_p + 2 * p.m_t + 4 * p.m_w
    assert rails == pytest.approx(-mass * V ** 2 / 150, rel=1e-8)
    # Each wheelset: the flange carries what creep and gravity do not.
    for k, j in enumerate(range(1, 5)):
        assert o[f'wheel{j}right_flange_force'] == pytest.approx(st.flange_force[right[k]])
        assert o[f'wheel{j}right_Y'] > o[f'wheel{j}left_Y']


def test_force_is_vectorised_and_checks_shapes(term):
    rng = np.random.default_rng(2)
    x, w = rng.normal(size=(44, 5)) * 5e-3, rng.normal(size=(48, 5)) * 5e-3
    f = term.force(x, w)
    assert f.shape == (8, 5) and len(FORCE_NAMES) == 8
    for b in range(5):
        assert np.allclose(f[:, b], term.force(x[:, b].copy(), w[:, b].copy()), rtol=1e-12, atol=1e-9)
    assert term.input_matrix.shape == (44, 8)
    with pytest.raises(ContactError, match='x \\(44'):
        term.force(np.zeros(43), np.zeros(48))
    with pytest.raises(ContactError, match='substeps'):
        WheelRailContact(term.model, substeps=0)


def test_quasi_static_state_converges_at_the_flange_kink():
    """A 0.4 mm clearance puts several wheels just onto the flange at t = 0 (Newton cycles there)."""
    from tankcar_sim.simulation.scenario import paper_scenario
    from tankcar_sim.simulation.simulate import excitation_w
    sc = paper_scenario(duration=0.1, overrides={'flange_clearance': 0.0004})
    model = build_model(sc.params, sc.speed)
    term = WheelRailContact(model)
    w0 = excitation_w(sc.track(), 1, sc.dt)[0]
    x0 = quasi_static_state(model, w0, term)
    ws = w0.copy()
    ws[1::2] = 0.0
    assert np.max(np.abs(model.A @ x0 + model.G @ ws + term.input_matrix @ term.force(x0, ws))) < 1e-8
    assert np.count_nonzero(term.evaluate(x0, ws).flange_force) >= 2      # static flange loads


def test_one_column_force_is_the_batch_force_bit_for_bit_through_flange_contact():
    """force() of one column (the plant node's path) equals the column of a batch exactly."""
    from tankcar_sim.simulation.discrete import step
    from tankcar_sim.simulation.scenario import paper_scenario
    from tankcar_sim.simulation.simulate import excitation_w, initial_state, vehicle_plant
    sc = paper_scenario(duration=2.0)
    m = build_model(sc.params, sc.speed)
    plant = vehicle_plant(m, sc.dt)
    term = plant.nonlinear
    w = excitation_w(sc.track(), sc.n_steps + 1, sc.dt)
    x = initial_state(m, plant, w[0])
    in_contact = 0
    for k in range(sc.n_steps):
        f = term.force(x, w[k])
        assert np.array_equal(f, term.force(x[:, None], w[k][:, None])[:, 0]), k
        in_contact += bool(np.any(term.evaluate(x, w[k]).flange_force > 0.0))
        x = step(plant, x, np.zeros(layout.N_JACKS), w[k])
    assert in_contact > 10  # the comparison covered flange contact


@pytest.mark.parametrize('saturation, flange', [(True, True), (True, False), (False, True), (False, False)])
def test_compiled_force_equals_the_closed_form_laws_per_wheel(model, saturation, flange):
    """The compiled kernel against the module doc's laws, written out with the public closed forms.

    Quantities span no contact, flange contact, partial and full sliding and lifted wheels.
    """
    term = WheelRailContact(model, saturation=saturation, flange=flange)
    rng = np.random.default_rng(11)
    n = 600
    scale = np.concatenate([np.full(22, 4e-3), np.full(22, 0.3)])
    x = rng.normal(size=(44, n)) * scale[:, None] * rng.choice([0.05, 0.3, 1.0, 3.0], size=n)
    w = rng.normal(size=(48, n)) * 4e-3
    rows, r0 = term.rows
    z = (rows @ np.vstack([x, w]) + r0[:, None]).reshape(6, 8, n)
    pen, spring, fx, fy, mz, limit = z
    # flange: P = max(0, k d + c d_dot) in contact -- the spring row is k d + c d_dot itself
    p = np.where(pen > 0.0, np.maximum(spring, 0.0), 0.0) if flange else np.zeros_like(pen)
    push = p[4:] - p[:4]                                       # P_R - P_L on each wheelset
    # friction limit with the flange's load transfer r0/(2a): onto the flanging wheel
    mu_q = np.maximum(limit + term.mu * term.transfer * np.concatenate([-push, push]), 0.0)
    eps = saturation_factor(np.hypot(fx, fy), mu_q) if saturation else np.ones_like(pen)
    dfy, dmz = (eps - 1.0) * fy, (eps - 1.0) * mz
    expected = np.concatenate([dfy[:4] + dfy[4:] + push, dmz[:4] + dmz[4:]])
    got = term.force(x, w)
    assert np.any(pen > 0) and np.any(mu_q == 0.0)                            # branches covered
    assert np.any(eps < 0.5) or not saturation
    assert np.any(got != 0.0) or not (saturation or flange)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-9 * np.max(np.abs(expected)))
    st = term.evaluate(x, w)
    np.testing.assert_allclose(st.flange_force, p, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(st.saturation, eps, rtol=1e-12, atol=1e-15)
