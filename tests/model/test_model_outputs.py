"""Output quantities against hand computations for known states."""
from __future__ import annotations

import numpy as np
import pytest

from vectors import dist, state
from tankcar_sim.vehicle.model import build_model
from tankcar_sim.vehicle.outputs import (
    OUTPUT_NAMES, OUTPUT_UNITS, OutputsError, compute_outputs, nadal_limit)
from tankcar_sim.vehicle.params import load_params

V = 40.0 / 3.6


@pytest.fixture(scope='module')
def model():
    # The hand computations below are of the linear tread map; the nonlinear contact's
    # corrections (flange force, creep saturation) are tested in test_contact.py.
    return build_model(load_params(overrides={'contact': 'linear'}), V)


def out(model, x, u=None, w=None):
    return dict(zip(OUTPUT_NAMES, compute_outputs(model, x, u, w)))




def test_names_units_and_shapes(model):
    assert len(set(OUTPUT_NAMES)) == len(OUTPUT_NAMES)
    for name in ('wheelset1_lateral', 'wheelset4_roll', 'bogie2_roll', 'body_lateral', 'body_roll',
                 'pendulum_angle', 'pendulum_acceleration', 'wheel1left_Y', 'wheel1left_Q',
                 'wheel1left_YQ', 'wheelset3_flange_contact', 'wheel2right_nadal_exceeded'):
        assert name in OUTPUT_NAMES
    assert OUTPUT_UNITS['wheel1left_Q'] == 'N' and OUTPUT_UNITS['pendulum_acceleration'] == 'rad/s^2'
    z = compute_outputs(model, np.zeros((5, 44)), np.zeros((5, 4)), np.zeros((5, 48)))
    assert z.shape == (5, len(OUTPUT_NAMES))
    with pytest.raises(OutputsError, match='u must be'):
        compute_outputs(model, np.zeros((5, 44)), np.zeros((4, 4)))


def test_rest_state_static_loads(model):
    p = model.params
    o = out(model, np.zeros(44))
    q0 = (p.W_ext + p.m_w * p.g) / 2
    assert o['wheel1left_Q'] == pytest.approx(q0) and o['wheel4right_Q'] == pytest.approx(q0)
    # Tread contact: the normal force leans by the cone angle, Y/Q = lambda less a tiny spin term.
    assert o['wheel1left_YQ'] == pytest.approx(p.conicity - p.f12 * p.conicity / p.r0 / q0)
    assert o['wheelset1_flange_contact'] == 0.0 and o['wheel1left_nadal_exceeded'] == 0.0


def test_wheelset_roll_and_rail_relative_lateral(model):
    p = model.params
    o = out(model, state(wheelset2_lateral=0.004),
            w=dist(wheelset2_alignment=0.001, wheelset2_cross_level=0.003))
    assert o['wheelset2_lateral'] == pytest.approx(0.004)
    assert o['wheelset2_lateral_rail'] == pytest.approx(0.003)
    assert o['wheelset2_roll'] == pytest.approx(p.conicity * 0.003 / p.a + 0.003 / (2 * p.a))


def test_loads_from_bogie_bounce_and_roll(model):
    p = model.params
    z, phi = 0.002, 0.001
    o = out(model, state(bogie1_vertical=z, bogie1_roll=phi))
    q0 = p.wheel_load
    # Bogie up and rolled left-up relieve the springs: less load, more on the left than right lost.
    left = q0 - p.K_pz * z - p.K_pz * p.b1 ** 2 * phi / p.a
    right = q0 - p.K_pz * z + p.K_pz * p.b1 ** 2 * phi / p.a
    for j in (1, 2):
        assert o[f'wheel{j}left_Q'] == pytest.approx(left)
        assert o[f'wheel{j}right_Q'] == pytest.approx(right)
    assert o['wheel3left_Q'] == pytest.approx(q0)


def test_rail_profile_loads_springs(model):
    p = model.params
    o = out(model, np.zeros(44), w=dist(wheelset3_vertical_profile=0.001))
    assert o['wheel3left_Q'] == pytest.approx(p.wheel_load + p.K_pz * 0.001)
    o = out(model, np.zeros(44), w=dist(wheelset3_vertical_profile_rate=0.01))
    assert o['wheel3right_Q'] == pytest.approx(p.wheel_load + p.C_pz * 0.01)


def test_lateral_force_and_quotient_hand_computed(model):
    p = model.params
    y, psi = 0.003, 0.002
    o = out(model, state(wheelset1_lateral=y, wheelset1_yaw=psi))
    q0, lam = p.wheel_load, p.conicity
    xi = -psi                       # lateral creepage (no rates)
    phi_w = lam * y / p.a           # axle roll from conicity
    y_left = p.f11 * xi - p.f12 * lam / p.r0 + q0 * (lam + phi_w)
    y_right = -p.f11 * xi - p.f12 * lam / p.r0 + q0 * (lam - phi_w)
    assert o['wheel1left_Y'] == pytest.approx(y_left)
    assert o['wheel1right_Y'] == pytest.approx(y_right)
    # Rail-on-wheelset total lateral force -2 f11 xi - W phi_w, transferred across the axle at r0.
    y_w = -2 * p.f11 * xi - 2 * q0 * phi_w
    assert -o['wheel1left_Y'] + o['wheel1right_Y'] == pytest.approx(y_w)
    q_left = q0 - p.r0 * y_w / (2 * p.a)
    assert o['wheel1left_Q'] == pytest.approx(q_left)
    assert o['wheel1left_YQ'] == pytest.approx(y_left / q_left)


def test_pendulum_acceleration_from_lagrangian(model):
    p = model.params
    phi = 0.05
    o = out(model, state(pendulum_roll=phi))
    m = np.diag([p.m_c, p.I_cx, p.I_p - p.m_p * p.l_p ** 2]) + p.m_p * np.outer(
        [1, -p.h_i, p.l_p], [1, -p.h_i, p.l_p])
    acc = np.linalg.solve(m, [0.0, 0.0, -p.m_p * p.g * p.l_p * phi])
    assert o['pendulum_angle'] == phi
    assert o['pendulum_acceleration'] == pytest.approx(acc[2])
    # Jacks act on the body only; the pendulum feels them through the coupled mass matrix.
    o_u = out(model, np.zeros(44), u=np.array([1e4, -1e4, 1e4, -1e4]))
    torque = 4 * 1e4 * p.b2
    acc_u = np.linalg.solve(m, [0.0, torque, 0.0])
    assert o_u['pendulum_acceleration'] == pytest.approx(acc_u[2])


def test_flags(model):
    p = model.params
    o = out(model, state(wheelset1_lateral=p.flange_clearance * 1.01))
    assert o['wheelset1_flange_contact'] == 1.0 and o['wheelset2_flange_contact'] == 0.0
    # Large outward yaw of wheelset 1: creep force drives the left flange, Y/Q above 0.8.
    o = out(model, state(wheelset1_yaw=-0.05))
    assert o['wheel1left_YQ'] > p.yq_limit and o['wheel1left_nadal_exceeded'] == 1.0
    assert o['wheel1right_nadal_exceeded'] == 0.0


def test_nadal_limit():
    assert nadal_limit(np.radians(65), 0.5) == pytest.approx(0.794, abs=1e-3)
    assert nadal_limit(np.radians(65), 0.0) == pytest.approx(np.tan(np.radians(65)))
    with pytest.raises(OutputsError, match='beta'):
        nadal_limit(2.0, 0.3)
    with pytest.raises(OutputsError, match='mu'):
        nadal_limit(1.0, -0.1)


@pytest.mark.parametrize('names', [None, ('wheelset1_lateral', 'body_roll', 'wheel1left_YQ', 'wheel3right_Q')])
def test_batch_products_from_the_non_zeros_are_the_dense_products(model, names):
    """x_part_rows, add_u_part_rows and w_part_rows (the batch engines') = the dense C_x, D_u, D_w products."""
    from tankcar_sim.vehicle.outputs import OutputMap
    omap = OutputMap(model, names)
    rng = np.random.default_rng(4)
    rows = rng.normal(size=(6, 5, 48))             # augmented [x; F] rows, as the fast engines keep them
    nxt = rng.normal(size=(6, 5, 48))
    w = rng.normal(size=(6, 5, 48))
    lin = omap.x_part_rows(rows)
    np.testing.assert_allclose(lin, rows[..., :44] @ omap.Cx_T, rtol=1e-13, atol=1e-13)
    want = lin + nxt[..., 44:] @ omap.Du_T
    np.testing.assert_allclose(omap.add_u_part_rows(lin, nxt, 44), want, rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(omap.w_part_rows(w), omap.w_part(w), rtol=1e-13, atol=1e-13)
    assert omap.x_part_rows(rows[:, :, :44].copy()).shape == (6, 5, omap.n_lin)
