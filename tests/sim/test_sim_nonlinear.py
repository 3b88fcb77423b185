"""The nonlinear plant term: ETD2RK sub-steps against closed form and solve_ivp.

The mechanism (``discrete.step`` on a plant with a ``NonlinearTerm``) is
checked on a 1-DOF oscillator, where closed forms exist, and on the tank
car with a toy cubic lateral spring on wheelset 1, against SciPy's
``solve_ivp`` with the same zero-order hold of the inputs. ETD2RK (Cox &
Matthews, J. Comput. Phys. 176 (2002), Eq. 22; Hochbruck & Ostermann, Acta
Numerica 19 (2010), Sec. 2.3) is exact for a constant term and second order
in the sub-step for a smooth one: doubling the sub-steps quarters the error.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from tankcar_sim.simulation.discrete import DiscreteError, Plant, discretize, discretize_matrices, step
from tankcar_sim.vehicle import layout

# 1-DOF oscillator m q'' + c q' + k q = F_w + f(x): x = (q, q_dot), u = a jack force, w = a force.
M1, C1, K1 = 2.0, 0.8, 50.0
A1 = np.array([[0.0, 1.0], [-K1 / M1, -C1 / M1]])
B1 = np.array([[0.0], [1.0 / M1]])
G1 = np.array([[0.0], [1.0 / M1]])
N1 = np.array([[0.0], [1.0 / M1]])


@dataclass
class ConstantForce:
    input_matrix: np.ndarray
    substeps: int
    value: float
    name: str = 'constant'

    def force(self, x, w):
        return np.full((1,) + x.shape[1:], self.value)


@dataclass
class LinearSpring:
    """f = -k_extra q: the exact answer is expm((A + N k C) t)."""

    input_matrix: np.ndarray
    substeps: int
    k_extra: float
    name: str = 'extra spring'

    def force(self, x, w):
        return -self.k_extra * x[:1]


@dataclass
class CubicSpring:
    """f = -k3 q^3 on the coordinate ``index`` (a hardening spring)."""

    input_matrix: np.ndarray
    substeps: int
    k3: float
    index: int = 0
    name: str = 'cubic spring'

    def force(self, x, w):
        q = x[self.index:self.index + 1]
        return -self.k3 * q ** 3


def _oscillator(term=None, dt=0.01) -> Plant:
    return discretize_matrices(A1, B1, G1, dt, nonlinear=term)


def test_constant_term_is_exact_for_any_substeps():
    # N f with f constant is one more held input: the ZOH of [B G N] at dt is exact.
    dt, f0 = 0.01, 3.5
    top = expm(np.block([[A1, np.hstack([B1, G1, N1])], [np.zeros((3, 5))]]) * dt)[:2]
    Ad, BGN = top[:, :2], top[:, 2:]
    x, u, w = np.array([0.01, -0.2]), np.array([1.0]), np.array([-2.0])
    want = Ad @ x + BGN @ np.array([u[0], w[0], f0])
    for s in (1, 3, 10):
        got = step(_oscillator(ConstantForce(N1, s, f0), dt), x, u, w)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)


def _free_error(plant: Plant, exact_transition: np.ndarray, n: int, x0: np.ndarray) -> float:
    """Largest error over the run relative to the largest exact state component."""
    x, xe, err, scale = x0.copy(), x0.copy(), 0.0, 0.0
    u, w = np.zeros(1), np.zeros(1)
    for _ in range(n):
        x = step(plant, x, u, w)
        xe = exact_transition @ xe
        err = max(err, float(np.abs(x - xe).max()))
        scale = max(scale, float(np.abs(xe).max()))
    return err / scale


def test_ramp_input_matrix_is_the_closed_form_phi2():
    """``N_2 = (1/h) int_0^h e^{A (h-s)} s ds N``: scalar closed form ``(e^{ah} - 1 - ah) / (a^2 h)``, A = 0: h/2."""
    from tankcar_sim.simulation.discrete import ramp_input_matrix
    h = 1e-3
    for a in (-580.0, -3.0, 0.5):
        want = (np.exp(a * h) - 1.0 - a * h) / (a * a * h)
        assert ramp_input_matrix(np.array([[a]]), np.array([[2.0]]), h)[0, 0] == pytest.approx(2.0 * want, rel=1e-9)
    np.testing.assert_allclose(ramp_input_matrix(np.zeros((2, 2)), np.eye(2), h), np.eye(2) * h / 2, rtol=1e-12)
    # against quadrature on the oscillator
    s = np.linspace(0.0, 0.01, 20001)
    vals = np.array([expm(A1 * (0.01 - si)) @ N1 * si for si in s])[:, :, 0]
    quad = np.trapezoid(vals, s, axis=0) / 0.01
    np.testing.assert_allclose(ramp_input_matrix(A1, N1, 0.01)[:, 0], quad, rtol=1e-6, atol=1e-12)
    with pytest.raises(DiscreteError, match='N'):
        ramp_input_matrix(A1, np.zeros((3, 1)), h)


def test_linear_term_converges_second_order_to_the_matrix_exponential():
    # f = -k q added to k q: exact motion expm((A + N k [1 0]) dt)^n (closed form).
    dt, k_extra, n = 0.01, 30.0, 100
    exact = expm((A1 - N1 @ np.array([[k_extra, 0.0]])) * dt)
    x0 = np.array([0.01, 0.0])
    errs = [_free_error(_oscillator(LinearSpring(N1, s, k_extra), dt), exact, n, x0) for s in (2, 4, 8, 16, 32)]
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 3.8) & (ratios < 4.2)), ratios    # second order: error ~ h^2
    assert errs[-1] < 2e-3


def _reference(A, B, G, N, term, x0, u, W, dt):
    """solve_ivp (DOP853, tight tolerances) over each step with u and w held (the ZOH of the model)."""
    def rhs(_t, x, uk, wk):
        return A @ x + B @ uk + G @ wk + N @ term.force(x, wk)

    xs = [x0]
    x = x0
    for k in range(W.shape[0]):
        sol = solve_ivp(rhs, (0.0, dt), x, method='DOP853', rtol=1e-12, atol=1e-14, args=(u, W[k]))
        x = sol.y[:, -1]
        xs.append(x)
    return np.array(xs)


def test_cubic_oscillator_converges_second_order_to_solve_ivp():
    dt, k3 = 0.01, 2e4             # k3 q^3 = k q at q = 0.05: as strong as the linear spring
    t = np.arange(150) * dt
    W = (20.0 * np.sin(7.0 * t))[:, None]
    x0, u = np.array([0.05, 0.0]), np.array([0.0])
    term0 = CubicSpring(N1, 1, k3)
    ref = _reference(A1, B1, G1, N1, term0, x0, u, W, dt)
    assert np.abs(ref[:, 0]).max() > 0.03         # the cubic force matters over the run
    errs = []
    for s in (4, 8, 16, 32):
        plant = _oscillator(CubicSpring(N1, s, k3), dt)
        x, worst = x0.copy(), 0.0
        for k in range(W.shape[0]):
            x = step(plant, x, u, W[k])
            worst = max(worst, float(np.abs(x[0] - ref[k + 1, 0])))
        errs.append(worst)
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 3.6) & (ratios < 4.4)), (errs, ratios)
    assert errs[-1] < 1e-2 * np.abs(ref[:, 0]).max()   # 32 sub-steps: within 1 % of the amplitude


@pytest.fixture(scope='module')
def model():
    from tankcar_sim.vehicle.model import build_model
    from tankcar_sim.vehicle.params import load_params
    return build_model(load_params(), 40.0 / 3.6)


def _wheelset_cubic(model, substeps: int, k3: float) -> CubicSpring:
    """Return a toy hardening lateral spring -k3 y_w1^3 on wheelset 1 (a stand-in for flange contact)."""
    j = layout.dof_index('wheelset1_lateral')
    e = np.zeros(layout.N_DOF)
    e[j] = 1.0
    N = np.concatenate([np.zeros(layout.N_DOF), np.linalg.solve(model.M, e)])[:, None]
    return CubicSpring(N, substeps, k3, index=j)


def test_tank_car_cubic_spring_converges_to_solve_ivp(model):
    # Wheelset 1 released from 5 mm off the centreline on a track with a 2 mm
    # alignment step, against a cubic spring of 1e11 N/m^3 (12.5 kN at 5 mm):
    # second-order convergence to the ODE solution.
    dt, n = 1e-3, 60
    k3 = 1e11
    W = np.zeros((n, layout.N_DISTURBANCES))
    W[:, layout.disturbance_index('wheelset1_alignment')] = 0.002
    j = layout.dof_index('wheelset1_lateral')
    x0, u = np.zeros(layout.N_STATES), np.zeros(layout.N_JACKS)
    x0[j] = 0.005
    ref = _reference(model.A, model.B, model.G, _wheelset_cubic(model, 1, k3).input_matrix,
                     _wheelset_cubic(model, 1, k3), x0, u, W, dt)
    lin = discretize(model, dt)
    y_lin = [x0[j]]
    x = x0
    for k in range(n):
        x = step(lin, x, u, W[k])
        y_lin.append(x[j])
    # the cubic force changes the answer well beyond the errors measured below
    assert np.abs(np.array(y_lin) - ref[:, j]).max() > 0.05 * np.abs(ref[:, j]).max()
    errs = []
    for s in (1, 2, 4):
        plant = discretize(model, dt, nonlinear=_wheelset_cubic(model, s, k3))
        assert not plant.is_linear and lin.is_linear
        x, worst = x0, 0.0
        for k in range(n):
            x = step(plant, x, u, W[k])
            worst = max(worst, float(np.abs(x - ref[k + 1]).max() / np.abs(ref).max()))
        errs.append(worst)
    ratios = np.array(errs[:-1]) / np.array(errs[1:])
    assert np.all((ratios > 3.6) & (ratios < 4.4)), (errs, ratios)


def test_nonlinear_step_is_vectorised_over_columns(model):
    plant = discretize(model, 1e-3, nonlinear=_wheelset_cubic(model, 3, 1e11))
    rng = np.random.default_rng(1)
    X = 1e-3 * rng.normal(size=(layout.N_STATES, 3))
    U = rng.normal(size=(layout.N_JACKS, 3))
    W = 1e-3 * rng.normal(size=(layout.N_DISTURBANCES, 3))
    both = step(plant, X, U, W)
    for c in range(3):
        np.testing.assert_allclose(both[:, c], step(plant, X[:, c], U[:, c], W[:, c]),
                                   rtol=1e-12, atol=1e-15 * np.abs(both).max())


def test_bad_nonlinear_terms_are_named(model):
    term = _wheelset_cubic(model, 0, 1.0)
    with pytest.raises(DiscreteError, match='substeps of nonlinear term .cubic spring. must be an int >= 1'):
        discretize(model, 1e-3, nonlinear=term)
    bad = CubicSpring(np.zeros((5, 1)), 1, 1.0)
    with pytest.raises(DiscreteError, match=r'input_matrix of nonlinear term .cubic spring. must be \(44, m\)'):
        discretize(model, 1e-3, nonlinear=bad)
    lin = discretize(model, 1e-3)
    with pytest.raises(DiscreteError, match='needs its sub-step matrices'):
        Plant(lin.Ad, lin.Bd, lin.Gd, lin.dt, lin.state_names, lin.input_names, lin.disturbance_names,
              nonlinear=_wheelset_cubic(model, 1, 1.0))

    class WrongShape(CubicSpring):
        def force(self, x, w):
            return np.zeros(2)

    plant = discretize(model, 1e-3, nonlinear=WrongShape(term.input_matrix, 1, 1.0))
    with pytest.raises(DiscreteError, match=r'returned a force of shape \(2,\), expected \(1,\)'):
        step(plant, np.zeros(44), np.zeros(4), np.zeros(48))
