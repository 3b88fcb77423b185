"""Hydraulic jack model: first-order lag, rate limit, force limit.

This is **the** jack model shared by the offline simulation
(:mod:`tankcar_sim.simulation.simulate`) and the actuator ROS node; both call
:meth:`JackActuator.step` once per control period with the commanded forces
``u_cmd[k]`` and apply the returned forces over ``[t_k, t_k+1)``.

Order of operations in one step (fixed, documented, tested)::

    c      = u_cmd[k]            (non-finite elements replaced by F[k-1]: hold)
    F_lag  = a F[k-1] + b c      a = exp(-dt/tau), b = 1 - a = -expm1(-dt/tau)
    F_rate = clip(F_lag, F[k-1] - r dt, F[k-1] + r dt)
    F[k]   = clip(F_rate, -F_max, +F_max)

``F_lag`` is the exact solution of ``tau dF/dt = c - F`` after ``dt`` with the
command held constant over the step (zero-order hold), so the lag is exact
for any ``dt``; ``tau = 0`` is an ideal jack (``F_lag = c``). The force
applied over step ``k`` is the jack force at the end of the lag update, so a
command takes effect in the same step (no extra one-step delay).

A non-finite command element (NaN, +-inf) is **rejected**: that jack holds
its present force for the step (the lag then keeps it unchanged) and
:attr:`JackActuator.n_rejected` counts it. Holding is chosen over dropping to
zero because a sudden force step on the body is itself a disturbance; a
persistent fault is for the supervisor (node diagnostics) to act on.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numba import njit

from tankcar_sim.configfile import read_config

__all__ = ['ActuatorError', 'JackParams', 'load_jack_params', 'JackActuator', 'first_limit_step']


class ActuatorError(ValueError):
    """Invalid jack parameters or command shape."""


@dataclass(frozen=True)
class JackParams:
    """Jack parameters (SI).

    Attributes:
        time_constant: first-order lag time constant tau, s (>= 0; 0 = ideal).
        rate_limit: maximum force rate r, N/s (> 0; ``inf`` = none).
        force_limit: maximum force magnitude F_max, N (> 0; ``inf`` = none).
    """

    time_constant: float
    rate_limit: float
    force_limit: float

    def __post_init__(self) -> None:
        for name in ('time_constant', 'rate_limit', 'force_limit'):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or math.isnan(value):
                raise ActuatorError(f'jack {name} must be a number, got {value!r}')
        if not 0.0 <= self.time_constant < math.inf:
            raise ActuatorError(
                f'jack time_constant must be finite and >= 0 s, got {self.time_constant!r}')
        if not self.rate_limit > 0.0:
            raise ActuatorError(f'jack rate_limit must be > 0 N/s, got {self.rate_limit!r}')
        if not self.force_limit > 0.0:
            raise ActuatorError(f'jack force_limit must be > 0 N, got {self.force_limit!r}')


def load_jack_params(path: str | Path | None = None) -> JackParams:
    """Load jack parameters from YAML.

    The file maps ``time_constant``, ``rate_limit``, ``force_limit`` to
    ``{value, unit, provenance}`` (``value`` may be ``.inf`` for no limit).

    Args:
        path: YAML file; ``None`` = packaged ``config/actuator.yaml``.

    Returns:
        The validated :class:`JackParams`.

    Raises:
        ActuatorError: missing file or key, wrong unit, invalid value.
    """
    data, source = read_config(path, 'actuator.yaml', 'jack parameter', ActuatorError)
    expected_units = {'time_constant': 's', 'rate_limit': 'N/s', 'force_limit': 'N'}
    values: dict[str, float] = {}
    for key, unit in expected_units.items():
        entry = data.get(key)
        if not isinstance(entry, dict) or 'value' not in entry:
            raise ActuatorError(f'{source!r}: missing {key}: {{value, unit, provenance}}')
        if entry.get('unit') != unit:
            raise ActuatorError(
                f'{source!r}: {key} unit must be {unit!r}, got {entry.get("unit")!r}')
        try:
            values[key] = float(entry['value'])
        except (TypeError, ValueError):
            raise ActuatorError(f'{source!r}: {key} value {entry["value"]!r} is not a number') from None
    return JackParams(**values)


class JackActuator:
    """Bank of ``n`` identical jacks (optionally ``batch`` independent banks).

    Args:
        params: jack parameters.
        dt: control period, s (> 0, finite).
        n: number of jacks (4 for the tank car, ``layout.JACK_NAMES`` order).
        batch: ``None`` for a single bank (forces shaped ``(n,)``), else the
            number of independent banks (forces shaped ``(n, batch)``), used
            by the batch simulation. The arithmetic is elementwise, so every
            column of a batch is bit-identical to a single bank.

    Raises:
        ActuatorError: invalid ``dt``, ``n`` or ``batch``.
    """

    def __init__(self, params: JackParams, dt: float, n: int = 4, batch: int | None = None) -> None:
        if not isinstance(params, JackParams):
            raise ActuatorError(f'params must be JackParams, got {type(params).__name__}')
        if not (isinstance(dt, (int, float)) and math.isfinite(dt) and dt > 0):
            raise ActuatorError(f'jack dt must be finite and > 0 s, got {dt!r}')
        if not (isinstance(n, int) and n >= 1):
            raise ActuatorError(f'number of jacks n must be an int >= 1, got {n!r}')
        if batch is not None and not (isinstance(batch, int) and batch >= 1):
            raise ActuatorError(f'batch must be None or an int >= 1, got {batch!r}')
        self.params = params
        self.dt = float(dt)
        self.n = n
        self.batch = batch
        self.shape: tuple[int, ...] = (n,) if batch is None else (n, batch)
        tau = params.time_constant
        # a, b of the exact ZOH solution of tau dF/dt = c - F; expm1 keeps b
        # accurate when dt << tau.
        self.a = math.exp(-self.dt / tau) if tau > 0 else 0.0
        self.b = -math.expm1(-self.dt / tau) if tau > 0 else 1.0
        self.max_delta = params.rate_limit * self.dt  # inf when unlimited
        self.n_rejected = 0
        self._force = np.zeros(self.shape)

    @property
    def force(self) -> np.ndarray:
        """Present jack forces ``F[k]`` in N (a copy), shape :attr:`shape`."""
        return self._force.copy()

    def reset(self, force: np.ndarray | None = None) -> None:
        """Set the jack forces to zero (or to ``force``) and clear the rejection count.

        Raises:
            ActuatorError: ``force`` has the wrong shape or is not finite.
        """
        if force is None:
            self._force = np.zeros(self.shape)
        else:
            f = np.array(force, dtype=float)
            if f.shape != self.shape or not np.all(np.isfinite(f)):
                raise ActuatorError(
                    f'reset force must be finite with shape {self.shape}, got shape {f.shape}')
            self._force = f
        self.n_rejected = 0

    def step(self, command: np.ndarray) -> np.ndarray:
        r"""Advance the jacks by one period with ``command`` held; return the applied forces.

        .. math::

            F_k = \mathrm{sat}_{F_{max}}\big(\mathrm{sat}_{F_{k-1} \pm r\,dt}
                  (a F_{k-1} + b\,c_k)\big)

        Args:
            command: commanded forces ``c_k`` in N, shape :attr:`shape`.
                Non-finite elements are rejected (held, see module doc).

        Returns:
            Applied forces ``F_k`` in N (a new array), shape :attr:`shape`.

        Raises:
            ActuatorError: ``command`` has the wrong shape.
        """
        c = np.asarray(command, dtype=float)
        if c.shape != self.shape:
            raise ActuatorError(f'jack command shape {c.shape} does not match {self.shape}')
        prev = self._force
        bad = ~np.isfinite(c)
        if bad.any():
            self.n_rejected += int(bad.sum())
            c = np.where(bad, prev, c)
        f = self.a * prev + self.b * c
        # np.minimum(np.maximum(.)) is np.clip's result (lo <= hi, no NaN here) at ~1/3 of its cost
        if self.max_delta < math.inf:
            f = np.minimum(np.maximum(f, prev - self.max_delta), prev + self.max_delta)
        if self.params.force_limit < math.inf:
            f = np.minimum(np.maximum(f, -self.params.force_limit), self.params.force_limit)
        self._force = f
        return f.copy()


@njit(cache=True, nogil=True)
def first_limit_step(Z, i0, i1, col0, max_delta, force_limit):  # pragma: no cover - compiled
    r"""Return the first step ``i`` in ``i0 .. i1-1`` whose jack force breaks a limit, else -1.

    With ``F_i = Z[i, :, col0:]`` (the force applied over step ``i - 1``), step
    ``i`` breaks a limit where for some column and jack
    :math:`|F_{i+1} - F_i| \le \Delta F_{max}` or :math:`|F_{i+1}| \le F_{max}`
    fails or :math:`F_{i+1}` is not finite (comparisons with NaN fail, and
    ``inf`` is caught where a limit is ``inf`` too). One pass, no temporaries:
    the fast engines scan every block of 256 steps.

    Args:
        Z: (rows, R, col0 + 4) the augmented states.
        i0, i1: the steps.
        col0: the first force column.
        max_delta, force_limit: the limits (N per step, N; ``inf`` when unlimited).
    """
    R, width = Z.shape[1], Z.shape[2]
    for i in range(i0, i1):
        prev, cur = Z[i], Z[i + 1]
        for c in range(R):
            for j in range(col0, width):
                f = cur[c, j]
                if not (np.isfinite(f) and abs(f - prev[c, j]) <= max_delta and abs(f) <= force_limit):
                    return i
    return -1
