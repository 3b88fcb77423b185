"""Jack actuator: exact lag, rate limit, force limit, NaN rejection, batch identity."""
from __future__ import annotations

import math

import numpy as np
import pytest

from tankcar_sim.simulation.actuator import ActuatorError, JackActuator, JackParams, load_jack_params

INF = math.inf


def test_packaged_params_load_with_units():
    p = load_jack_params()
    assert p.time_constant > 0 and p.rate_limit > 0 and p.force_limit > 0


def test_lag_is_exact_first_order_step_response():
    tau, dt = 0.02, 1e-3
    jack = JackActuator(JackParams(tau, INF, INF), dt, n=1)
    f = np.array([jack.step(np.array([1000.0]))[0] for _ in range(100)])
    k = np.arange(1, 101)
    # applied force after k steps of a held 1 kN command: 1 - exp(-k dt / tau)
    np.testing.assert_allclose(f, 1000.0 * (1.0 - np.exp(-k * dt / tau)), rtol=1e-12)
    # after one time constant (20 steps) 63.2 % reached
    assert abs(f[19] / 1000.0 - (1 - math.exp(-1))) < 1e-12


def test_lag_exact_for_any_dt():
    # two steps of dt equal one step of 2 dt with the command held (exact ZOH)
    p = JackParams(0.01, INF, INF)
    a, b = JackActuator(p, 1e-3, n=1), JackActuator(p, 2e-3, n=1)
    a.step(np.array([5.0]))
    fa = a.step(np.array([5.0]))
    fb = b.step(np.array([5.0]))
    assert abs(fa[0] - fb[0]) < 1e-12


def test_zero_time_constant_passes_command():
    jack = JackActuator(JackParams(0.0, INF, INF), 1e-3)
    cmd = np.array([1.0, -2.0, 3.0, -4.0])
    np.testing.assert_array_equal(jack.step(cmd), cmd)


def test_rate_limit_bounds_the_change_per_step():
    jack = JackActuator(JackParams(0.0, 1e5, INF), 1e-3, n=1)
    f = [jack.step(np.array([1000.0]))[0] for _ in range(12)]
    # 1e5 N/s * 1 ms = 100 N per step until the command is reached
    np.testing.assert_allclose(f[:10], 100.0 * np.arange(1, 11), rtol=1e-12)
    assert f[10] == 1000.0 and f[11] == 1000.0


def test_force_limit_saturates_both_signs():
    jack = JackActuator(JackParams(0.0, INF, 500.0), 1e-3, n=2)
    np.testing.assert_array_equal(jack.step(np.array([1e4, -1e4])), [500.0, -500.0])


def test_order_lag_then_rate_then_force_limit():
    tau, dt, r, fmax = 0.01, 1e-3, 2e4, 50.0
    jack = JackActuator(JackParams(tau, r, fmax), dt, n=1)
    a = math.exp(-dt / tau)
    prev, expected = 0.0, []
    for _ in range(30):
        lag = a * prev + (1 - a) * 1000.0
        rate = min(max(lag, prev - r * dt), prev + r * dt)
        prev = min(max(rate, -fmax), fmax)
        expected.append(prev)
    got = [jack.step(np.array([1000.0]))[0] for _ in range(30)]
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)
    # lag alone would give 95 N after one step; the rate limit allows 20 N,
    # and from the third step on the force limit holds 50 N.
    assert got[0] == pytest.approx(20.0) and got[1] == pytest.approx(40.0)
    assert got[2:] == [50.0] * 28


def test_nan_and_inf_commands_are_rejected_and_held():
    jack = JackActuator(JackParams(0.005, INF, INF), 1e-3)
    f1 = jack.step(np.array([100.0, 200.0, 300.0, 400.0]))
    f2 = jack.step(np.array([np.nan, np.inf, -np.inf, 400.0]))
    assert np.all(np.isfinite(f2))
    np.testing.assert_array_equal(f2[:3], f1[:3])  # held
    assert f2[3] > f1[3]  # the healthy jack keeps following
    assert jack.n_rejected == 3
    jack.reset()
    assert jack.n_rejected == 0 and np.all(jack.force == 0.0)


def test_batch_columns_bit_identical_to_single():
    p = JackParams(0.01, 2e5, 800.0)
    rng = np.random.default_rng(1)
    cmds = rng.normal(0, 1500, size=(50, 4, 3))
    single = [JackActuator(p, 1e-3) for _ in range(3)]
    batch = JackActuator(p, 1e-3, batch=3)
    for c in cmds:
        fb = batch.step(c)
        for j, s in enumerate(single):
            assert np.array_equal(s.step(c[:, j].copy()), fb[:, j])


@pytest.mark.parametrize('kwargs', [
    dict(time_constant=-1.0, rate_limit=1.0, force_limit=1.0),
    dict(time_constant=math.nan, rate_limit=1.0, force_limit=1.0),
    dict(time_constant=0.1, rate_limit=0.0, force_limit=1.0),
    dict(time_constant=0.1, rate_limit=1.0, force_limit=-5.0),
])
def test_invalid_params_name_the_value(kwargs):
    with pytest.raises(ActuatorError) as err:
        JackParams(**kwargs)
    bad = [k for k, v in kwargs.items() if not (v == 1.0 or v == 0.1)][0]
    assert bad in str(err.value)


def test_wrong_command_shape_and_dt_rejected(tmp_path):
    jack = JackActuator(JackParams(0.01, INF, INF), 1e-3)
    with pytest.raises(ActuatorError, match=r'\(3,\)'):
        jack.step(np.zeros(3))
    with pytest.raises(ActuatorError, match='-0.001'):
        JackActuator(JackParams(0.01, INF, INF), -0.001)
    bad = tmp_path / 'jack.yaml'
    bad.write_text('time_constant: {value: 0.01, unit: ms}\n'
                   'rate_limit: {value: 1, unit: N/s}\nforce_limit: {value: 1, unit: N}\n')
    with pytest.raises(ActuatorError, match="'ms'"):
        load_jack_params(bad)


def _numpy_first_limit_step(Z, i0, i1, col0, max_delta, force_limit):
    F = Z[i0:i1 + 1, :, col0:]
    ok = np.isfinite(F[1:]) & (np.abs(F[1:] - F[:-1]) <= max_delta) & (np.abs(F[1:]) <= force_limit)
    bad = ~ok.all(axis=(1, 2))
    return i0 + int(np.argmax(bad)) if bad.any() else -1


@pytest.mark.parametrize('case', ['none', 'rate', 'force', 'nan', 'inf', 'unlimited_inf', 'first', 'last'])
def test_first_limit_step_is_the_numpy_scan(case):
    from tankcar_sim.simulation.actuator import first_limit_step
    rng = np.random.default_rng(11)
    Z = rng.normal(size=(40, 5, 48))
    Z[..., 44:] = np.cumsum(rng.uniform(-1.0, 1.0, size=(40, 5, 4)), axis=0)   # steps of at most 1
    limits = (1.0, 30.0)
    where = {'rate': 17, 'force': 33, 'nan': 9, 'inf': 30, 'unlimited_inf': 12, 'first': 4, 'last': 35}.get(case)
    if case == 'rate':
        Z[where + 1:, 2, 45] += 1.5
    elif case == 'force':
        Z[:, 4, 47] = 0.9 * np.arange(40)      # within the rate limit, above 30 from row 34
    elif case in ('nan', 'inf', 'unlimited_inf'):
        Z[where + 1, 1, 44] = np.nan if case == 'nan' else np.inf
        if case == 'unlimited_inf':
            limits = (np.inf, np.inf)
    elif case in ('first', 'last'):
        Z[where + 1, 0, 46] += 5.0
    i0, i1 = 4, 36
    got = first_limit_step(Z, i0, i1, 44, *limits)
    assert got == _numpy_first_limit_step(Z, i0, i1, 44, *limits)
    assert (got == -1) == (case == 'none')
    if case != 'none':
        assert got == where
