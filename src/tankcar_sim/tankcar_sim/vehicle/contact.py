r"""Nonlinear wheel-rail contact: flange contact and creep-force saturation.

The linear model (:func:`tankcar_sim.vehicle.model.contact_matrices`, paper
Eqs. 1-3) has linear Kalker creep on a coned tread and no flange. This module
adds, per wheelset ``j``, the generalized forces

.. math::
    f_j = \begin{bmatrix} \Delta F_{y,j} \\ \Delta M_{z,j} \end{bmatrix}, \qquad
    \dot x = A x + B u + G w + N f(x, w), \quad N = \begin{bmatrix} 0 \\ M^{-1} E \end{bmatrix}

(``E`` selects ``wheelset{j}_lateral`` and ``wheelset{j}_yaw``), the
*correction* to the linear forces already in ``A`` and ``G``: with the
saturation off and no wheelset beyond the clearance ``f`` is exactly zero
and the plant is the linear one. It implements
:class:`tankcar_sim.simulation.discrete.NonlinearTerm` (``input_matrix``,
``substeps``, ``force(x, w)``, vectorised over a trailing batch axis).

**Flange contact** (Cooperrider 1972; Knudsen, Feldberg & True 1991; Garg &
Dukkipati 1984): a lateral deadband spring ``k_f`` with a damper ``c_f``
between the wheelset and the *actual* rail on each side. Rails follow from
the track input (:mod:`tankcar_track.channels`): left rail at
``y_a + g/2``, right rail at ``y_a - g/2`` (gauge deviation ``g``), so the
flange penetrations of wheelset ``j`` are

.. math::
    \delta_L = (y_w - y_a) - (d + g/2), \qquad \delta_R = -(y_w - y_a) - (d + g/2),

and the flange of side ``s`` pushes the wheel away from its rail with
``P_s = max(0, k_f delta_s + c_f delta_s_dot)`` when ``delta_s > 0`` (else 0):
never a pull. The flange force acts laterally at the wheelset centre (no yaw
moment, no flange friction). It adds ``P_s`` to the wheel's lateral force
``Y_s`` (wheel on rail, outward positive) and, through the wheelset roll
balance ``a (Q_L - Q_R) = b_1 (D_L - D_R) - r_0 Y_w`` of
:mod:`tankcar_sim.vehicle.outputs`, loads the flanging wheel.

**Creep saturation** (Shen, Hedrick & Elkins 1983, the Johnson & Vermeulen
1964 law applied to the Kalker resultant): per wheel the linear creep force
``(F_x, F_y)`` of the model (``F_x = -+f33 (a kappa + lambda (y - y_a)/r_0
+ a psi_dot/V)``, ``F_y = -f11 xi_y - f12 (psi_dot/V + kappa -+ lambda/r_0)``,
left/right) and its spin moment are scaled by

.. math::
    \varepsilon = \frac{\mu Q\, J(u)}{F}, \quad u = \frac{F}{\mu Q}, \quad
    J(u) = \begin{cases} u - u^2/3 + u^3/27 & u < 3 \\ 1 & u \ge 3 \end{cases}

with ``F = sqrt(F_x^2 + F_y^2)``, the friction coefficient ``mu`` and the
instantaneous wheel load ``Q`` (the output map's load including the flange
force's transfer; ``Q <= 0``: the wheel has lifted, no creep force). The
correction is ``(epsilon - 1)`` times the linear force. The load transfer of
the creep-force *reduction* itself is not fed back into ``Q`` of the
saturation (one explicit pass; second order); the outputs include it.

Every quantity the term needs is affine in ``(x, w)`` and is evaluated as
``R_x x + (R_w w + r_0)`` (:attr:`WheelRailContact.rows`; the ``w`` part is
reused by the sub-steps of one plant step); the nonlinear part is a few
element-wise operations on (8, batch) arrays.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tankcar_sim.vehicle import layout
from tankcar_sim.vehicle.contact_kernel import TINY as _TINY, advance_column, wheel_rail_forces
from tankcar_sim.vehicle.params import CHOICE_PARAMS

__all__ = ['ContactError', 'CONTACT_MODELS', 'DEFAULT_SUBSTEPS', 'FORCE_NAMES', 'WHEEL_NAMES',
           'ContactState', 'WheelRailContact', 'ColumnForceKernel', 'contact_term', 'johnson_vermeulen',
           'saturation_factor', 'flange_force', 'flange_friction_balance', 'quasi_static_state',
           'QuasiStaticError']

#: The choices of the vehicle parameter ``contact``.
CONTACT_MODELS: tuple[str, ...] = CHOICE_PARAMS['contact']

#: Sub-steps of the 1 ms plant step for a term built without a vehicle's ``contact_substeps``
#: (the presets set their own: tests/sim/test_sim_contact.py measures the convergence of the
#: peaks from N to 2N sub-steps per preset).
DEFAULT_SUBSTEPS = 1

_J = tuple(range(1, layout.N_WHEELSETS + 1))
#: The wheels, in the order of the per-wheel arrays: all left wheels (wheelsets 1-4), then all right.
WHEEL_NAMES: tuple[str, ...] = tuple(f'wheel{j}left' for j in _J) + tuple(f'wheel{j}right' for j in _J)
#: The generalized forces ``f``: lateral force on each wheelset (N), then yaw moment (N m).
FORCE_NAMES: tuple[str, ...] = (tuple(f'wheelset{j}_lateral_force' for j in _J)
                                + tuple(f'wheelset{j}_yaw_moment' for j in _J))

#: Blocks of :attr:`WheelRailContact.rows`, 8 rows each (the wheels in :data:`WHEEL_NAMES` order).
_BLOCKS = ('penetration', 'flange_spring', 'creep_longitudinal', 'creep_lateral', 'creep_yaw', 'friction_limit')


class ContactError(ValueError):
    """Invalid contact input (model, shapes, friction, substeps); the message names the value."""


class QuasiStaticError(ContactError):
    """The quasi-static state's equations did not converge for some batch columns.

    Attributes:
        columns: indices of the columns that did not converge.
        q: (22, batch) the best displacements found (converged columns exact).
        residual: (len(columns),) their remaining acceleration residual, N.
    """

    def __init__(self, message: str, columns: np.ndarray, q: np.ndarray, residual: np.ndarray) -> None:
        super().__init__(message)
        self.columns = columns
        self.q = q
        self.residual = residual


def johnson_vermeulen(u):
    r"""Johnson-Vermeulen saturation law ``F_sat / (mu Q)`` against ``u = F_lin / (mu Q)``.

    .. math:: J(u) = 1 - (1 - u/3)^3 = u - u^2/3 + u^3/27 \; (u < 3), \qquad 1 \; (u \ge 3)

    Johnson & Vermeulen (1964), J. Appl. Mech. 31, 350-354, in the form of
    Shen, Hedrick & Elkins (1983), Proc. 8th IAVSD Symp., with ``u`` the
    linear (Kalker) creep force over the friction limit. ``J(0) = 0``,
    ``J'(0) = 1`` (linear creep at small creepage), ``J(3) = 1``,
    ``J'(3) = 0`` (smooth full sliding).

    Args:
        u: normalised linear creep force, >= 0 (array or scalar).

    Returns:
        ``J(u)`` of the same shape, in [0, 1].

    Raises:
        ContactError: negative or non-finite ``u``.
    """
    u = np.asarray(u, dtype=float)
    if np.any(~np.isfinite(u)) or np.any(u < 0.0):
        raise ContactError(f'normalised creep force u must be finite and >= 0, got {u!r}')
    return np.where(u < 3.0, u - u * u / 3.0 + u ** 3 / 27.0, 1.0)


def saturation_factor(f_lin, mu_q):
    r"""Reduction factor ``epsilon = mu Q J(F / (mu Q)) / F`` of a linear creep force ``F``.

    Args:
        f_lin: magnitude of the linear creep force ``F`` (N), >= 0.
        mu_q: friction limit ``mu Q`` (N); ``<= 0`` (wheel lifted) gives 0.

    Returns:
        ``epsilon`` in [0, 1] (1 for ``F = 0``).
    """
    f_lin = np.asarray(f_lin, dtype=float)
    mu_q = np.maximum(np.asarray(mu_q, dtype=float), 0.0)
    u = np.minimum(f_lin / np.maximum(mu_q, _TINY), 3.0)
    return np.where(u < 3.0, 1.0 - u / 3.0 + u * u / 27.0, mu_q / np.maximum(f_lin, _TINY))


def flange_force(penetration, penetration_rate, stiffness: float, damping: float):
    r"""Flange force ``P`` (N, >= 0) pushing a wheel away from its rail.

    .. math:: P = \max(0,\; k_f \delta + c_f \dot\delta) \text{ for } \delta > 0, \quad 0 \text{ otherwise}

    Args:
        penetration: ``delta`` (m), the lateral displacement towards the rail beyond the clearance.
        penetration_rate: ``delta_dot`` (m/s).
        stiffness: ``k_f`` (N/m) >= 0.
        damping: ``c_f`` (N s/m) >= 0.

    Returns:
        ``P`` with the broadcast shape.
    """
    d = np.asarray(penetration, dtype=float)
    return np.where(d > 0.0, np.maximum(stiffness * d + damping * np.asarray(penetration_rate, dtype=float),
                                        0.0), 0.0)


def flange_friction_balance(yq, beta: float, mu: float):
    r"""Net force along the flange, per unit ``Q``, of a wheel carried on its flange alone.

    A wheel pushing its rail outwards with ``Y`` and down with ``Q`` on a flange
    inclined at ``beta``, with the friction ``mu N`` acting on the wheel *up* the
    flange (a positive angle of attack makes the flange slide down the rail,
    Nadal 1896, Iwnicki 2006 ch. 8):

    .. math::
        \frac{1}{Q}\left[Y \cos\beta - Q \sin\beta + \mu (Y \sin\beta + Q \cos\beta)\right]

    The wheel climbs when this is positive, i.e. for
    ``Y/Q > (tan beta - mu) / (1 + mu tan beta)`` (Nadal's limit,
    :func:`tankcar_sim.vehicle.outputs.nadal_limit`).

    Args:
        yq: ``Y / Q`` (array or scalar).
        beta: flange angle (rad).
        mu: friction coefficient.

    Returns:
        The net force up the flange over ``Q`` (same shape as ``yq``).
    """
    yq = np.asarray(yq, dtype=float)
    return yq * math.cos(beta) - math.sin(beta) + mu * (yq * math.sin(beta) + math.cos(beta))


@dataclass(frozen=True)
class ContactState:
    """Contact quantities at given ``(x, w)``; per-wheel arrays (8[, batch]) in :data:`WHEEL_NAMES` order.

    Attributes:
        flange_force: ``P`` (N, >= 0) of each wheel's flange on its rail.
        penetration: ``delta`` (m) beyond the clearance towards the wheel's rail (> 0: contact).
        saturation: ``epsilon`` in [0, 1] applied to the wheel's linear creep force.
        lateral_force: (4[, batch]) correction of the rail-on-wheelset lateral force ``Y_w`` (N).
        yaw_moment: (4[, batch]) correction of the wheelset yaw moment (N m).
        wheel_lateral: correction of each wheel's lateral force ``Y`` (outward, N).
        wheel_load: correction of each wheel's vertical load ``Q`` (N).
    """

    flange_force: np.ndarray
    penetration: np.ndarray
    saturation: np.ndarray
    lateral_force: np.ndarray
    yaw_moment: np.ndarray
    wheel_lateral: np.ndarray
    wheel_load: np.ndarray


class WheelRailContact:
    """The nonlinear wheel-rail contact term ``N f(x, w)`` of one tank-car model (module doc).

    Args:
        model: :class:`tankcar_sim.vehicle.model.TankCarModel` (its params give
            ``mu``, ``flange_clearance``, ``flange_stiffness``, ``flange_damping``).
        substeps: sub-steps of the plant step (>= 1).
        saturation: apply the creep-force saturation.
        flange: apply the flange contact.

    Raises:
        ContactError: a bad ``substeps``, a negative ``mu`` or a model without the matrices.

    Attributes:
        input_matrix: ``N`` (44, 8), continuous time.
        substeps: sub-steps per plant step.
        force_names: :data:`FORCE_NAMES`.
        rows: ``(R (48, 92), r_0 (48,))``: the affine quantities of :data:`_BLOCKS`,
            ``R [x; w] + r_0``.
    """

    def __init__(self, model, substeps: int = DEFAULT_SUBSTEPS, saturation: bool = True,
                 flange: bool = True) -> None:
        if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
            raise ContactError(f'substeps must be an integer >= 1, got {substeps!r}')
        p = getattr(model, 'params', None)
        if p is None or getattr(model, 'M', None) is None:
            raise ContactError(f'contact needs a TankCarModel, got {type(model).__name__}')
        if not (math.isfinite(p.mu) and p.mu >= 0.0):
            raise ContactError(f'friction coefficient mu must be >= 0, got {p.mu!r}')
        self.model = model
        self.substeps = int(substeps)
        self.saturation = bool(saturation)
        self.flange = bool(flange)
        self.force_names = FORCE_NAMES
        self.mu = float(p.mu)
        self.transfer = float(p.r0 / (2.0 * p.a))
        nd, n = layout.N_DOF, layout.N_WHEELSETS
        e = np.zeros((nd, 2 * n))
        for k, j in enumerate(_J):
            e[layout.dof_index(f'wheelset{j}_lateral'), k] = 1.0
            e[layout.dof_index(f'wheelset{j}_yaw'), n + k] = 1.0
        self.dof_matrix = e
        inp = np.zeros((layout.N_STATES, e.shape[1]))
        inp[nd:] = np.linalg.solve(model.M, e)
        inp.setflags(write=False)
        self.input_matrix = inp
        self.rows = _affine_rows(model)
        rows, r0 = self.rows
        self._rx = np.ascontiguousarray(rows[:, :layout.N_STATES])
        self._rw = np.ascontiguousarray(rows[:, layout.N_STATES:])
        self._r0 = r0
        # R_w w + r_0 of the last w: the sub-steps of one plant step share w_k (compared by value,
        # so a caller's reused buffer cannot give a stale result; the arithmetic is the same either way).
        self._w_key: np.ndarray | None = None
        self._w_part: np.ndarray | None = None
        # the flange's share of the friction limit: the per-wheel part is compiled (contact_kernel)
        self._mu_transfer = self.mu * self.transfer
        self._sub_cache: tuple | None = None   # (sub-step matrices, their C-ordered Ad, Nd, Nd2)

    @property
    def is_zero(self) -> bool:
        """True when both mechanisms are switched off (``f`` is then exactly zero)."""
        return not (self.saturation or self.flange)

    def _blocks(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        key = self._w_key
        # by bytes: ~1 us against ~8 for array_equal, 4 times per plant step (a -0.0 against a
        # 0.0 only recomputes the same part)
        if key is None or key.shape != w.shape or key.tobytes() != w.tobytes():
            part = self._rw @ w
            part += self._r0 if w.ndim == 1 else self._r0[:, None]
            self._w_key, self._w_part = w.copy(), part
        z = self._rx @ x
        z += self._w_part
        return z.reshape((len(_BLOCKS), 2 * layout.N_WHEELSETS) + x.shape[1:])

    def _check(self, x, w) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, dtype=float)
        w = np.asarray(w, dtype=float)
        if x.shape[0] != layout.N_STATES or w.shape[0] != layout.N_DISTURBANCES or x.ndim != w.ndim \
                or x.ndim > 2 or x.shape[1:] != w.shape[1:]:
            raise ContactError(f'contact force needs x ({layout.N_STATES}[, b]) and w '
                               f'({layout.N_DISTURBANCES}[, b]); got {x.shape}, {w.shape}')
        return x, w

    def _evaluate(self, x: np.ndarray, w: np.ndarray, full: bool):
        z = self._blocks(x, w).reshape(len(_BLOCKS) * 2 * layout.N_WHEELSETS, -1)
        cols = z.shape[1]
        n, n8 = layout.N_WHEELSETS, 2 * layout.N_WHEELSETS
        f = np.empty((n8, cols))
        if self.is_zero:
            f[...] = 0.0
            if not full:
                return f if x.ndim > 1 else f[:, 0]
        parts, e1 = np.empty((3 * n8, cols)), np.empty((n8, cols))
        wheel_rail_forces(z, self._mu_transfer, self.flange, self.saturation, f, parts, e1)
        if x.ndim == 1:
            f, parts, e1, z = f[:, 0], parts[:, 0], e1[:, 0], z[:, 0]
        if not full:
            return f
        flange, dfy = parts[2 * n8:], parts[:n8]
        # Y: left wheel -F_y,L, right wheel +F_y,R (outward positive), plus the flange force.
        dy = np.concatenate([-dfy[:n], dfy[n:]]) + flange
        dq = self.transfer * f[:n]
        return ContactState(flange_force=flange, penetration=z[:n8], saturation=e1 + 1.0,
                            lateral_force=f[:n], yaw_moment=f[n:], wheel_lateral=dy,
                            wheel_load=np.concatenate([-dq, dq]))

    def column_kernel(self, n_cols: int) -> 'ColumnForceKernel':
        """Return the force evaluation from the affine quantities (batch engine, :class:`ColumnForceKernel`)."""
        return ColumnForceKernel(self, n_cols)

    def force(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Generalized forces ``f`` (8[, batch]) in :data:`FORCE_NAMES` order.

        Args:
            x: state (44,) or (44, batch).
            w: track excitation (48,) or (48, batch).

        Returns:
            ``f``; exactly zero without flange contact when the saturation is off.
        """
        if x.shape[0] != layout.N_STATES or w.shape[0] != layout.N_DISTURBANCES or x.ndim != w.ndim:
            x, w = self._check(x, w)
        return self._evaluate(x, w, full=False)

    def advance_column(self, sub, x: np.ndarray, held: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Return one plant step of one column (the sub-step loop of :func:`~tankcar_sim.simulation.discrete.step`).

        Compiled (:func:`~tankcar_sim.vehicle.contact_kernel.advance_column`):
        the plant node's step in realtime, the sub-steps' 44-state products
        and two forces each, costs a few microseconds instead of ~100 as numpy calls.

        Args:
            sub: the plant's :class:`~tankcar_sim.simulation.discrete.SubstepMatrices`.
            x: (44,) state; held: (44,) ``B_h u + G_h w``; w: (48,) excitation.
        """
        part = self._rw @ w
        part += self._r0
        cache = self._sub_cache
        if cache is None or cache[0] is not sub:
            cache = self._sub_cache = (sub, np.ascontiguousarray(sub.Ad), np.ascontiguousarray(sub.Nd),
                                       np.ascontiguousarray(sub.Nd2))
        return advance_column(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(held),
                              cache[1], cache[2], cache[3], self._rx, part, self._mu_transfer,
                              self.flange, self.saturation, self.substeps)

    def evaluate(self, x, w) -> ContactState:
        """All contact quantities (:class:`ContactState`) at ``(x, w)`` (same shapes as :meth:`force`)."""
        x, w = self._check(x, w)
        return self._evaluate(x, w, full=True)

    def generalized_force(self, x, w) -> np.ndarray:
        """Generalized force on the 22 DOF ``E f`` (22[, batch]) (N, N m)."""
        return self.dof_matrix @ self.force(np.asarray(x, dtype=float), np.asarray(w, dtype=float))


class ColumnForceKernel:
    r"""The force of :meth:`WheelRailContact.force` from its affine quantities, into preallocated buffers.

    For a caller that has the affine quantities ``z = R_x x + R_w w + r_0``
    (:attr:`WheelRailContact.rows`: blocks of :data:`_BLOCKS`, 8 wheels each)
    as columns ``(48, n_cols)``: this evaluates ``f`` from them with the one
    kernel of :meth:`WheelRailContact.force`
    (:func:`~tankcar_sim.vehicle.contact_kernel.wheel_rail_forces`), so it is
    that force bit for bit, without allocations (the fast batch engine,
    :mod:`tankcar_sim.simulation.contact_batch`, calls the kernel itself in its
    compiled loop, and turns the force parts it records into the outputs'
    corrections by :func:`~tankcar_sim.vehicle.contact_kernel.add_contact_parts`).

    Args:
        term: the contact term.
        n_cols: batch columns per call.
    """

    def __init__(self, term: WheelRailContact, n_cols: int) -> None:
        n8 = 2 * layout.N_WHEELSETS
        self.term = term
        self.n_cols = int(n_cols)
        self._parts = np.zeros((3 * n8, self.n_cols))   # [corr F_y (8), corr M_z (8), P (8)]
        self._e1 = np.empty((n8, self.n_cols))
        self._mu_transfer = term.mu * term.transfer

    def __call__(self, z: np.ndarray, out: np.ndarray, parts: np.ndarray | None = None) -> np.ndarray:
        """Write ``f`` (8, n_cols) (:data:`FORCE_NAMES` order) for the quantities ``z`` (48, n_cols) into ``out``.

        Args:
            z: affine quantities, row blocks of :data:`_BLOCKS`, C-contiguous.
            out: C-contiguous (8, n_cols) receiving the forces.
            parts: optional C-contiguous (24, n_cols) receiving the per-wheel parts
                ``[e1 F_y (8), e1 M_z (8), P (8)]`` (the outputs' corrections are made
                from them, :func:`~tankcar_sim.vehicle.contact_kernel.add_contact_parts`);
                default an internal buffer.

        Returns:
            ``out``.
        """
        t = self.term
        wheel_rail_forces(z, self._mu_transfer, t.flange, t.saturation, out,
                          self._parts if parts is None else parts, self._e1)
        return out


def contact_term(model, substeps: int | None = None) -> WheelRailContact | None:
    """Return the plant's nonlinear term for the model's ``params.contact``.

    Args:
        model: the tank-car model.
        substeps: sub-steps (default: the vehicle's ``contact_substeps``, else
            :data:`DEFAULT_SUBSTEPS`).

    Returns:
        ``None`` for ``contact: linear`` (the plant is then linear), else the
        :class:`WheelRailContact`.

    Raises:
        ContactError: an unknown ``params.contact``.
    """
    kind = getattr(model.params, 'contact', 'linear')
    if kind not in CONTACT_MODELS:
        raise ContactError(f'unknown contact model {kind!r}; choose from {", ".join(CONTACT_MODELS)}')
    if kind == 'linear':
        return None
    if substeps is None:
        substeps = int(getattr(model.params, 'contact_substeps', DEFAULT_SUBSTEPS))
    return WheelRailContact(model, substeps)


def _affine_rows(model) -> tuple[np.ndarray, np.ndarray]:
    """Rows ``R [x; w] + r_0`` of the contact's affine quantities (:data:`_BLOCKS`)."""
    from tankcar_sim.vehicle.linear_outputs import LINEAR_OUTPUT_NAMES, output_matrices
    p, v = model.params, model.speed
    lam, a, r0 = p.conicity, p.a, p.r0
    eps = r0 * lam / a
    k_f, c_f = p.flange_stiffness, p.flange_damping
    nd, ns, nw = layout.N_DOF, layout.N_STATES, layout.N_DISTURBANCES
    nwh = 2 * layout.N_WHEELSETS
    rx = np.zeros((len(_BLOCKS), nwh, ns))
    rw = np.zeros((len(_BLOCKS), nwh, nw))
    r0v = np.zeros((len(_BLOCKS), nwh))
    blk = {name: k for k, name in enumerate(_BLOCKS)}
    cx, du, dw, z0 = output_matrices(model)
    orow = {name: k for k, name in enumerate(LINEAR_OUTPUT_NAMES)}

    def wc(j: int, ch: str, rate: bool = False) -> int:
        return layout.disturbance_index(f'wheelset{j}_{ch}' + ('_rate' if rate else ''))

    for k, j in enumerate(_J):
        iy, ip = layout.dof_index(f'wheelset{j}_lateral'), layout.dof_index(f'wheelset{j}_yaw')
        # Lateral creepage xi_y, spin part sp = psi_dot/V + kappa, longitudinal xl (model.contact_matrices).
        xi_x, xi_w = np.zeros(ns), np.zeros(nw)
        xi_x[nd + iy], xi_x[ip] = (1.0 + eps) / v, -1.0
        xi_w[wc(j, 'alignment', True)] = -eps / v
        xi_w[wc(j, 'cross_level', True)] = r0 / (2.0 * a * v)
        sp_x, sp_w = np.zeros(ns), np.zeros(nw)
        sp_x[nd + ip], sp_w[wc(j, 'curvature')] = 1.0 / v, 1.0
        xl_x, xl_w = np.zeros(ns), np.zeros(nw)
        xl_x[iy], xl_x[nd + ip] = lam / r0, a / v
        xl_w[wc(j, 'curvature')], xl_w[wc(j, 'alignment')] = a, -lam / r0
        for side, sgn, col in (('left', 1.0, k), ('right', -1.0, layout.N_WHEELSETS + k)):
            # Penetration towards this side's rail: sgn (y - y_a) - g/2 - d; its rate.
            gx, gw = np.zeros(ns), np.zeros(nw)
            gx[iy], gw[wc(j, 'alignment')], gw[wc(j, 'gauge')] = sgn, -sgn, -0.5
            hx, hw = np.zeros(ns), np.zeros(nw)
            hx[nd + iy], hw[wc(j, 'alignment', True)], hw[wc(j, 'gauge', True)] = sgn, -sgn, -0.5
            rx[blk['penetration'], col], rw[blk['penetration'], col] = gx, gw
            r0v[blk['penetration'], col] = -p.flange_clearance
            # Flange spring and damper force k_f delta + c_f delta_dot.
            rx[blk['flange_spring'], col] = k_f * gx + c_f * hx
            rw[blk['flange_spring'], col] = k_f * gw + c_f * hw
            r0v[blk['flange_spring'], col] = -k_f * p.flange_clearance
            # F_y = -f11 xi_y - f12 (sp -+ lambda/r0); F_x = +-f33 xl; spin moment f12 xi_y - f22 (sp -+ lambda/r0).
            rx[blk['creep_lateral'], col] = -p.f11 * xi_x - p.f12 * sp_x
            rw[blk['creep_lateral'], col] = -p.f11 * xi_w - p.f12 * sp_w
            r0v[blk['creep_lateral'], col] = sgn * p.f12 * lam / r0
            rx[blk['creep_longitudinal'], col] = sgn * p.f33 * xl_x
            rw[blk['creep_longitudinal'], col] = sgn * p.f33 * xl_w
            # Yaw moment of the wheel's creep forces: spin moment - y_wheel F_x (y_wheel = +-a).
            rx[blk['creep_yaw'], col] = p.f12 * xi_x - p.f22 * sp_x - a * p.f33 * xl_x
            rw[blk['creep_yaw'], col] = p.f12 * xi_w - p.f22 * sp_w - a * p.f33 * xl_w
            r0v[blk['creep_yaw'], col] = sgn * p.f22 * lam / r0
            # Friction limit mu Q of the linear output map's wheel load.
            rq = orow[f'wheel{j}{side}_Q']
            if np.any(du[rq] != 0.0):
                raise ContactError('wheel loads depend on the jack forces directly; the contact term '
                                   'has no u input')
            rx[blk['friction_limit'], col] = p.mu * cx[rq]
            rw[blk['friction_limit'], col] = p.mu * dw[rq]
            r0v[blk['friction_limit'], col] = p.mu * z0[rq]
    rows = np.ascontiguousarray(np.concatenate([rx, rw], axis=2).reshape(len(_BLOCKS) * nwh, ns + nw))
    r0v = np.ascontiguousarray(r0v.reshape(-1))
    for m in (rows, r0v):
        m.setflags(write=False)
    return rows, r0v


def quasi_static_state(model, w0, nonlinear=None, *, tol: float = 1e-9, max_iter: int = 30,
                       guess: np.ndarray | None = None) -> np.ndarray:
    r"""Return the car's quasi-static state for the track at ``t = 0``.

    The car at rest on the track as it is at ``t = 0``: the values of every
    channel (curvature, cant, irregularities) with their rates set to zero,
    ``w_s`` = ``w0`` without its rate columns. Linear contact:

    .. math:: A x_0 + G w_s = 0, \quad x_0 = [q_0; 0], \quad K q_0 = D_w w_s.

    With a nonlinear term the acceleration rows
    ``-K q + D_w w_s + E f([q; 0], w_s) = 0`` are solved for ``q_0`` by Newton's
    method (finite-difference Jacobian, step halving) from the linear solution,
    all columns of a batch at once; a column where Newton cycles at a kink (a
    flange just at contact) is solved by ``scipy.optimize.root`` (hybrid Powell).

    Why the rates are left out: the alternative "steady ramp" (the track
    continuing with its ``t = 0`` rates, ``q = q_0 + qdot_0 t``) has no
    acceleration at ``t = 0`` but puts the damper forces of the diverging
    axle rates into ``q_0`` -- with the paper's equivalent viscous primary
    dampers (docs/model.md Sec. 12.3) that pushes wheelsets 14-16 mm off
    their rails on the paper track, onto the flange at ``t = 0``. At rest
    on the ``t = 0`` values the wheelsets sit within 3 mm of their rails and
    the start transient stays within the clearance (docs/model.md Sec. 14).

    Args:
        model: the tank-car model.
        w0: (48,) or (48, batch) the track excitation at ``t = 0`` (rate columns ignored).
        nonlinear: the plant's nonlinear term (``None`` = linear), with
            ``generalized_force`` (:class:`WheelRailContact`) or ``input_matrix``/``force``.
        tol: convergence on the acceleration residual, relative to the static wheel load (N).
        max_iter: Newton iterations.
        guess: (22[, batch]) displacements to start Newton from (default: the
            linear solution), e.g. a state the plant relaxed to on the frozen
            track (:func:`tankcar_sim.simulation.simulate.initial_state`).

    Returns:
        ``x_0`` (44,) or (44, batch), zero rates.

    Raises:
        ContactError: a bad ``w0`` or ``guess``.
        QuasiStaticError: no convergence (the message gives the columns and residuals).
    """
    w0 = np.asarray(w0, dtype=float)
    if w0.ndim not in (1, 2) or w0.shape[0] != layout.N_DISTURBANCES or not np.all(np.isfinite(w0)):
        raise ContactError(f'w0 must be finite with shape ({layout.N_DISTURBANCES}[, batch]), got {w0.shape}')
    single = w0.ndim == 1
    ws = w0.reshape(layout.N_DISTURBANCES, -1).copy()
    ws[1::2] = 0.0                  # DISTURBANCE_NAMES: each channel's value, then its rate
    nd, nb = layout.N_DOF, ws.shape[1]
    k_mat, dw = np.asarray(model.K), np.asarray(model.Dw)
    drive = dw @ ws
    q = np.linalg.solve(k_mat, drive)
    if guess is not None:
        g = np.asarray(guess, dtype=float).reshape(nd, -1)
        if g.shape != q.shape or not np.all(np.isfinite(g)):
            raise ContactError(f'guess must be finite with shape ({nd}[, {nb}]), got {np.shape(guess)}')
        q = g.copy()
    zero = np.zeros((nd, nb))
    if nonlinear is not None:
        q = _newton(model, nonlinear, ws, drive, q, tol, max_iter)
    x0 = np.concatenate([q, zero])
    return x0[:, 0] if single else x0


def _newton(model, nonlinear, ws, drive, q, tol, max_iter):
    """Solve ``drive - K q + E f([q; 0], w_s) = 0`` for every column of ``q`` (:func:`quasi_static_state`)."""
    start = q.copy()   # where hybrid Powell starts for columns Newton leaves
    nd, nb = layout.N_DOF, ws.shape[1]
    k_mat = np.asarray(model.K)
    if hasattr(nonlinear, 'generalized_force'):
        gen = nonlinear.generalized_force
    else:
        m_mat = np.asarray(model.M)
        nmat = np.asarray(nonlinear.input_matrix)[nd:]

        def gen(x, w):
            return m_mat @ (nmat @ nonlinear.force(x, w))
    scale = tol * max(float(model.params.wheel_load), 1.0)

    def residual(qv: np.ndarray, wv: np.ndarray) -> np.ndarray:
        dv = drive if wv is ws else np.repeat(drive, qv.shape[1] // nb, axis=1)
        return dv - k_mat @ qv + gen(np.concatenate([qv, np.zeros_like(qv)]), wv)

    # Finite-difference columns of all batch columns in one call: (22, (22 + 1) nb).
    w_fd = np.repeat(ws, nd + 1, axis=1)
    drive_fd = np.repeat(drive, nd + 1, axis=1)
    r = residual(q, ws)
    res = np.max(np.abs(r), axis=0)
    for _it in range(max_iter):
        if np.all(res <= scale):
            return q
        h = 1e-7 * np.maximum(1.0, np.abs(q))                            # (22, nb)
        qs = np.repeat(q, nd + 1, axis=1).reshape(nd, nb, nd + 1)
        idx = np.arange(nd)
        qs[idx, :, idx + 1] += h                                           # column i + 1 perturbs DOF i
        qs = qs.reshape(nd, -1)
        rs = (drive_fd - k_mat @ qs + gen(np.concatenate([qs, np.zeros_like(qs)]), w_fd)).reshape(nd, nb, nd + 1)
        jac = (rs[:, :, :1] - rs[:, :, 1:]) / h.T[None, :, :]              # -d residual / dq: (22, nb, 22)
        dq = np.linalg.solve(np.transpose(jac, (1, 0, 2)), r.T[:, :, None])[:, :, 0].T
        t = np.ones(nb)
        while True:
            qn = q + t * dq
            rn = residual(qn, ws)
            resn = np.max(np.abs(rn), axis=0)
            worse = (resn >= res) & (t > 1e-6) & (res > scale)
            if not worse.any():
                break
            t = np.where(worse, 0.5 * t, t)
        done = res <= scale
        q = np.where(done, q, qn)
        r = np.where(done, r, rn)
        res = np.where(done, res, resn)
    if np.all(res <= scale):
        return q
    # Newton can cycle between the sides of a kink (a flange just in or out of contact, the
    # saturation's full-sliding branch): those columns go to MINPACK's hybrid Powell method
    # (scipy.optimize.root 'hybr'), which stays robust there, from the linear solution.
    from scipy.optimize import root
    q0 = start
    failed, left = [], []
    for b in np.flatnonzero(res > scale):
        wb, db = ws[:, b], drive[:, b]

        def fun(qv: np.ndarray, wb: np.ndarray = wb, db: np.ndarray = db) -> np.ndarray:
            return db - k_mat @ qv + gen(np.concatenate([qv, np.zeros(nd)]), wb)

        sol = root(fun, q0[:, b], method='hybr', options={'xtol': 1e-13})
        rb = float(np.max(np.abs(fun(sol.x))))
        if rb > scale:
            failed.append(b)
            left.append(rb)
            if rb < float(res[b]):
                q[:, b] = sol.x
            continue
        q[:, b] = sol.x
    if failed:
        cols = np.array(failed)
        listed = ', '.join(f'column {b}: {r:.3g} N' for b, r in zip(failed, left))
        raise QuasiStaticError(f'quasi-static state did not converge ({listed}) after {max_iter} Newton '
                               f'steps and the hybrid Powell method', cols, q, np.array(left))
    return q
