r"""The wheel-rail contact force from its affine quantities: the one compiled kernel.

:class:`tankcar_sim.vehicle.contact.WheelRailContact` evaluates its 48
affine quantities ``z = R_x x + R_w w + r_0`` (8 wheels per block:
penetration ``delta``, flange spring ``k_f delta + c_f delta_dot``, linear
creep forces ``F_x``, ``F_y``, spin moment ``M_z``, friction limit ``mu Q``)
and hands them to :func:`wheel_rail_forces`, which does the rest per wheel
and batch column (module doc of :mod:`~tankcar_sim.vehicle.contact`):

.. math::
    P &= \max(0, k_f \delta + c_f \dot\delta) \ [\delta > 0], \qquad
    \mu Q' = \max\bigl(0, \mu Q \pm \mu \tfrac{r_0}{2a} (P_L - P_R)\bigr), \\
    v &= F / \max(\mu Q', \epsilon_0), \quad F = \sqrt{F_x^2 + F_y^2}, \qquad
    \varepsilon - 1 = \begin{cases} v (v/27 - 1/3) & v < 3 \\
                       \mu Q' / \max(F, \epsilon_0) - 1 & \text{else} \end{cases}

and the generalized forces per wheelset ``j`` (left ``L``, right ``R``)

.. math::
    \Delta F_{y,j} = ((\Delta F_{y,L} + \Delta F_{y,R}) - P_L) + P_R, \qquad
    \Delta M_{z,j} = \Delta M_{z,L} + \Delta M_{z,R}

with ``Delta F_y = (epsilon - 1) F_y``, ``Delta M_z = (epsilon - 1) M_z``, in
this order of operations. One formula for every path: the plant node's
single column, the offline and batch reference loops and the fast batch
engine; compiled with numba (no fast-math: plain IEEE operations, the same
per column whatever the batch width or the path; the affine products before
it are BLAS's and may round differently for other widths). Why compiled: per
column and force evaluation this is ~150 floating-point operations, and as
numpy calls on 8-element slabs it cost 50-80 us, twice per 1 ms plant step
(ETD2RK) in the realtime plant node; the fast batch engine calls it from its
own compiled loop.
"""
from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ['TINY', 'wheel_rail_forces', 'add_contact_parts', 'advance_column']

#: Force (N) below which a friction limit or a creep force counts as zero (avoids 0/0).
TINY = 1e-9

_N = 4          # wheelsets
_N8 = 2 * _N    # wheels: left 1-4, then right 1-4


@njit(cache=True, nogil=True)
def wheel_rail_forces(z, mu_transfer, flange, saturation, f, parts, e1):  # pragma: no cover - compiled
    """Write the contact forces of the quantities ``z`` (module doc).

    Each wheel's law runs along the columns in the innermost loop, with the
    branches as selects (both sides computed, the same value chosen), so the
    compiler can vectorise it; per element the operations are the same IEEE
    operations in the same order as the scalar law, so the result does not
    depend on the batch width.

    Args:
        z: (48, c) C-contiguous affine quantities, blocks of 8 wheels.
        mu_transfer: ``mu r_0 / (2 a)``, the friction limit's share of a flange force.
        flange: apply the flange contact.
        saturation: apply the creep saturation.
        f: (8, c) receives the generalized forces (lateral per wheelset, then yaw).
        parts: (24, c) receives ``[(eps - 1) F_y (8), (eps - 1) M_z (8), P (8)]``.
        e1: (8, c) receives ``eps - 1`` (0 without the saturation).
    """
    cols = z.shape[1]
    third = 1.0 / 3.0
    ninth3 = 1.0 / 27.0
    for i in range(_N8):
        if not flange:
            for c in range(cols):
                parts[2 * _N8 + i, c] = 0.0
            continue
        for c in range(cols):
            s = z[_N8 + i, c]
            p = s if not s <= 0.0 else 0.0      # max(0, .) as numpy's: NaN propagates
            parts[2 * _N8 + i, c] = p if z[i, c] > 0.0 else 0.0
    for i in range(_N8):
        if not saturation:
            for c in range(cols):
                e1[i, c] = 0.0
                parts[i, c] = 0.0
                parts[_N8 + i, c] = 0.0
            continue
        # the left wheel gains mu r0/(2a) (P_L - P_R), the right one the opposite
        own = 2 * _N8 + i
        other = own + _N if i < _N else own - _N
        for c in range(cols):
            lim = z[5 * _N8 + i, c] + (mu_transfer * parts[own, c] - mu_transfer * parts[other, c])
            lim = 0.0 if lim <= 0.0 else lim      # NaN stays NaN
            a = z[2 * _N8 + i, c]
            b = z[3 * _N8 + i, c]
            f_lin = np.sqrt(a * a + b * b)
            # max(., TINY) as numpy's: NaN propagates
            v = f_lin / (lim if not lim <= TINY else TINY)
            e_slip = v * (v * ninth3 - third)
            e_full = lim / (f_lin if not f_lin <= TINY else TINY) - 1.0
            e = e_slip if v < 3.0 else e_full
            e1[i, c] = e
            parts[i, c] = e * b
            parts[_N8 + i, c] = e * z[4 * _N8 + i, c]
    for j in range(_N):
        for c in range(cols):
            f[j, c] = ((parts[j, c] + parts[_N + j, c]) - parts[2 * _N8 + j, c]) + parts[2 * _N8 + _N + j, c]
            f[_N + j, c] = parts[_N8 + j, c] + parts[_N8 + _N + j, c]


@njit(cache=True, nogil=True)
def add_contact_parts(parts, transfer, kinds, wheels, cols, lin):  # pragma: no cover - compiled
    r"""Add the contact's output corrections from recorded ``parts`` to the columns that take them, in one pass.

    Per wheel, from the parts (24, N) of :func:`wheel_rail_forces`:

    .. math::
        \Delta Y_{L,j} = -\Delta F_{y,L} + P_L, \quad \Delta Y_{R,j} = \Delta F_{y,R} + P_R, \qquad
        \Delta Q_{R,j} = -\Delta Q_{L,j} = \frac{r_0}{2a} \Delta F_{y,j}

    with ``Delta F_{y,j}`` the kernel's generalized lateral force (the same
    sums in the same order): the ``wheel_lateral``, ``wheel_load`` and
    ``flange_force`` of :class:`tankcar_sim.vehicle.contact.ContactState`.
    Only the wheels an output reads are computed: ``lin[c, cols[e]] +=``
    wheel ``wheels[e]``'s ``wheel_lateral`` (``kinds[e]`` 0) or
    ``wheel_load`` (1), or ``=`` its ``flange_force`` (2), as
    :meth:`tankcar_sim.vehicle.outputs.OutputMap.add_contact_state` adds them.

    Args:
        parts: (24, N) recorded parts; transfer: ``r_0 / (2 a)``.
        kinds, wheels, cols: (E,) the corrected columns
            (:attr:`tankcar_sim.vehicle.outputs.OutputMap.contact_columns`).
        lin: (N, n_lin) the affine outputs, modified.
    """
    n = parts.shape[1]
    for e in range(kinds.shape[0]):
        i, col, kind = wheels[e], cols[e], kinds[e]
        j = i % _N
        for c in range(n):
            if kind == 0:
                d = parts[i, c]
                lin[c, col] += (-d if i < _N else d) + parts[2 * _N8 + i, c]
            elif kind == 1:
                dq = transfer * (((parts[j, c] + parts[_N + j, c]) - parts[2 * _N8 + j, c])
                                 + parts[2 * _N8 + _N + j, c])
                lin[c, col] += -dq if i < _N else dq
            else:
                lin[c, col] = parts[2 * _N8 + i, c]


@njit(cache=True, nogil=True)
def _quantities(rx, cur, w_part, z):  # pragma: no cover - compiled
    """Write ``z = R_x x + (R_w w + r_0)`` (products summed in index order)."""
    for r in range(rx.shape[0]):
        acc = 0.0
        for k in range(cur.shape[0]):
            acc += rx[r, k] * cur[k]
        z[r, 0] = acc + w_part[r]


@njit(cache=True, nogil=True)
def advance_column(x, held, sub_ad, sub_nd, sub_nd2, rx, w_part, mu_transfer, flange, saturation,
                   substeps):  # pragma: no cover - compiled
    r"""Return one plant step of one column: ``substeps`` ETD2RK sub-steps with the contact.

    .. math::
        a = A_{d,h} x + (B_{d,h} u + G_{d,h} w) + N_{d,h} f(x, w), \qquad
        x \leftarrow a + N_{2,h} (f(a, w) - f(x, w))

    the loop of :func:`tankcar_sim.simulation.discrete.step`, with the
    products as plain loops (summed in index order; BLAS may order them
    otherwise, so this agrees with the array loop to rounding, not bit for bit).

    Args:
        x: (n,) state.
        held: (n,) ``B_{d,h} u + G_{d,h} w``, held over the step.
        sub_ad, sub_nd, sub_nd2: (n, n), (n, 8), (n, 8) the sub-step matrices.
        rx: (48, n) the quantities' state rows; ``w_part``: (48,) ``R_w w + r_0``.
        mu_transfer, flange, saturation: as :func:`wheel_rail_forces`.
        substeps: sub-steps per plant step.
    """
    n = x.shape[0]
    q = rx.shape[0]
    m = sub_nd.shape[1]
    z = np.empty((q, 1))
    f = np.empty((m, 1))
    fa = np.empty((m, 1))
    parts = np.empty((3 * _N8, 1))
    e1 = np.empty((_N8, 1))
    cur = x.copy()
    nxt = np.empty(n)
    for _ in range(substeps):
        _quantities(rx, cur, w_part, z)
        wheel_rail_forces(z, mu_transfer, flange, saturation, f, parts, e1)
        for r in range(n):
            acc = 0.0
            for k in range(n):
                acc += sub_ad[r, k] * cur[k]
            nf = 0.0
            for k in range(m):
                nf += sub_nd[r, k] * f[k, 0]
            nxt[r] = (acc + held[r]) + nf
        _quantities(rx, nxt, w_part, z)
        wheel_rail_forces(z, mu_transfer, flange, saturation, fa, parts, e1)
        for r in range(n):
            nf = 0.0
            for k in range(m):
                nf += sub_nd2[r, k] * (fa[k, 0] - f[k, 0])
            nxt[r] += nf
        cur, nxt = nxt, cur
    return cur
