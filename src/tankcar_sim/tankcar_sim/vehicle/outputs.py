"""Output quantities of the tank car as functions of state, jack forces and track input.

Most outputs are affine in ``(x, u, w)``: ``z = C_x x + D_u u + D_w w + z_0``
(:func:`output_matrices`, usable for weighting or fast post-processing); the
derailment quotients ``Y/Q`` and the flags are evaluated from them.

Definitions (docs/model.md, "Outputs"):

``wheelset{j}_lateral``
    ``y_wj`` from the design track centreline (m).
``wheelset{j}_lateral_rail``
    ``y_wj - y_a``, from the actual (irregular) track centreline (m).
``wheelset{j}_roll``
    roll of the axle relative to the design track plane (i.e. relative to the
    cant): ``phi_w = lambda (y_w - y_a) / a + z_cl / (2 a)`` -- coned wheels on
    rails lift the axle end on the side the wheelset moves to, and the rails'
    cross-level irregularity tilts it (rad).
``bogie{i}_lateral``, ``bogie{i}_roll``, ``body_lateral``, ``body_roll``
    the DOF themselves: coordinates are already relative to the canted track.
``pendulum_angle``, ``pendulum_acceleration``
    ``phi_p`` (rad, from the track-plane normal) and its second derivative
    from ``x_dot = A x + B u + G w`` (rad/s^2).
``wheel{j}{left|right}_Q``
    vertical wheel load (N): static ``Q_0 = W/2`` plus the dynamic load of the
    primary vertical spring and damper above it and the load transfer across
    the axle from the wheelset roll balance
    ``a (Q_L - Q_R) = b_1 (D_L - D_R) - r_0 Y_w`` (``D`` = dynamic downward
    primary force, ``Y_w`` = total rail-on-wheelset lateral force). Consistent
    with the model, which (like the paper) has no weight-shift moment of the
    laterally displaced body weight, so the curving load transfer is a lower
    bound (docs/model.md Sec. 12.4).
``wheel{j}{left|right}_Y``
    lateral wheel-rail force (N), positive when the wheel pushes its rail
    outwards (towards the field side: +y on the left rail, -y on the right),
    the flange-climbing sense of Nadal's quotient: creep force of the wheel
    plus the lateral component of the normal force, ``Q_0 (lambda +- phi_w)``
    (static ``Q_0`` so the two wheels sum exactly to the model's ``Y_w``).
``wheel{j}{left|right}_YQ``
    derailment quotient ``Y / Q`` (-).
``wheelset{j}_flange_contact``
    1.0 when ``|y_w - y_a| > d`` (flange clearance), else 0.0: the linear
    contact model is then outside its validity.
``wheel{j}{left|right}_nadal_exceeded``
    1.0 when ``Y/Q > yq_limit`` (0.8, Sec. 7), else 0.0.
``wheel{j}{left|right}_flange_force``
    force of the wheel's flange on its rail (N, >= 0), with the nonlinear
    contact (:mod:`tankcar_sim.vehicle.contact`); 0 with ``contact: linear``.
``wheel{j}{left|right}_flange_penetration``
    how far the wheelset is past the flange clearance towards this wheel's
    *actual* rail (m; > 0: flange contact): ``+-(y_w - y_a) - g/2 - d``
    (gauge ``g``), for either contact model.

With ``params.contact == 'nonlinear'`` the wheel's ``Y`` and ``Q`` are no
longer affine: :func:`compute_outputs` adds the contact term's corrections
(:meth:`tankcar_sim.vehicle.contact.WheelRailContact.evaluate`) -- the
flange force in ``Y`` of the flanging wheel, the saturated creep force in
place of the linear one, and the load transfer of both in ``Q`` -- so
``Y/Q`` and the Nadal flag mean what they mean at flange contact.
:func:`output_matrices` stays the linear map (the linear contact, or the
nonlinear plant linearised on the tread).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit

from tankcar_sim.vehicle import layout
from tankcar_sim.vehicle.contact import WHEEL_NAMES, WheelRailContact
from tankcar_sim.vehicle.linear_outputs import (  # noqa: F401 (re-exported: one output map)
    _J, _SIDES, LINEAR_OUTPUT_NAMES, OUTPUT_NAMES, OUTPUT_UNITS, OutputsError, _unit, flange_contact,
    nadal_exceeded, nadal_limit, output_matrices, tread_normal_lateral, yq_ratio)
from tankcar_sim.vehicle.model import TankCarModel

__all__ = ['OutputsError', 'LINEAR_OUTPUT_NAMES', 'OUTPUT_NAMES', 'OUTPUT_UNITS', 'nadal_limit',
           'output_matrices', 'compute_outputs',
           'OutputMap', 'yq_ratio', 'flange_contact', 'nadal_exceeded', 'tread_normal_lateral']


def compute_outputs(model: TankCarModel, x: np.ndarray, u: np.ndarray | None = None,
                    w: np.ndarray | None = None) -> np.ndarray:
    """Evaluate :data:`OUTPUT_NAMES` for states, jack forces and track inputs.

    Args:
        model: the tank-car model.
        x: states (n, 44) or (44,).
        u: jack forces (n, 4) or (4,); ``None`` = zero.
        w: track excitation (n, 48) or (48,); ``None`` = zero (straight, ideal track).

    Returns:
        Array (n, len(OUTPUT_NAMES)), or (len(OUTPUT_NAMES),) for 1-D ``x``.

    Raises:
        OutputsError: shapes that do not match the layout or each other.
    """
    x = np.asarray(x, dtype=float)
    single = x.ndim == 1
    x2 = np.atleast_2d(x)
    n = x2.shape[0]
    if x2.ndim != 2 or x2.shape[1] != layout.N_STATES:
        raise OutputsError(f'x must be (n, {layout.N_STATES}), got shape {x.shape}')

    def arr(value, width, name):
        if value is None:
            return np.zeros((n, width))
        a2 = np.atleast_2d(np.asarray(value, dtype=float))
        if a2.shape != (n, width):
            raise OutputsError(f'{name} must be ({n}, {width}) to match x, got shape {np.shape(value)}')
        return a2

    u2 = arr(u, layout.N_JACKS, 'u')
    w2 = arr(w, layout.N_DISTURBANCES, 'w')
    cx, du, dw, z0 = output_matrices(model)
    lin = x2 @ cx.T + u2 @ du.T + w2 @ dw.T + z0
    idx = {name: k for k, name in enumerate(LINEAR_OUTPUT_NAMES)}
    flange = np.zeros((n, 2 * layout.N_WHEELSETS))
    term = _contact(model)
    if term is not None:
        st = term.evaluate(x2.T, w2.T)
        for k, wheel in enumerate(WHEEL_NAMES):
            lin[:, idx[f'{wheel}_Y']] += st.wheel_lateral[k]
            lin[:, idx[f'{wheel}_Q']] += st.wheel_load[k]
        flange = st.flange_force.T
    extra = []
    for j in _J:
        for s in _SIDES:
            extra.append(yq_ratio(lin[:, idx[f'wheel{j}{s}_Y']], lin[:, idx[f'wheel{j}{s}_Q']]))
    p = model.params
    for j in _J:
        extra.append(flange_contact(lin[:, idx[f'wheelset{j}_lateral_rail']], p.flange_clearance)
                     .astype(float))
    for k in range(2 * layout.N_WHEELSETS):
        extra.append(nadal_exceeded(extra[k], p.yq_limit).astype(float))
    order = [WHEEL_NAMES.index(f'wheel{j}{s}') for j in _J for s in _SIDES]
    out = np.hstack([lin, np.column_stack(extra), flange[:, order]])
    return out[0] if single else out


def _contact(model):
    """Return the model's nonlinear contact term (cached), or None for ``contact: linear``."""
    if getattr(model.params, 'contact', 'linear') == 'linear':
        return None
    cached = _CONTACT_CACHE.get(id(model))
    if cached is not None and cached[0] is model:
        return cached[1]
    term = WheelRailContact(model)
    _CONTACT_CACHE.clear()      # one model at a time is the common case; keeps no stale ids
    _CONTACT_CACHE[id(model)] = (model, term)
    return term


_CONTACT_CACHE: dict[int, tuple] = {}


@njit(cache=True, nogil=True)
def _sparse_product(X, offset, owner, index, coeffs, base, accumulate, out):  # pragma: no cover - compiled
    """``out[n, o] (+)= base[o] + sum_{p: owner[p] = o} coeffs[p] X[n, offset + index[p]]``.

    The non-zeros of one output matrix (:func:`_nonzeros`); ``X`` (N, width)
    rows, each read once.
    """
    n_out = out.shape[1]
    E = index.shape[0]
    for n in range(X.shape[0]):
        xr, orow = X[n], out[n]
        if accumulate:
            for o in range(n_out):
                orow[o] += base[o]
        else:
            for o in range(n_out):
                orow[o] = base[o]
        for p in range(E):
            orow[owner[p]] += coeffs[p] * xr[offset + index[p]]


def _nonzeros(M_T: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(owner, index, coeffs)``: the non-zeros of ``M_T`` (inputs, outputs), output by output."""
    owner, index = np.nonzero(M_T.T)          # row-major: by output, then input
    return owner.astype(np.int64), index.astype(np.int64), np.ascontiguousarray(M_T[index, owner], dtype=float)


class OutputMap:
    """Selected output quantities, matrices built once (batch engine, validity monitor).

    The definitions of :func:`compute_outputs` (:func:`output_matrices`,
    then :func:`yq_ratio`, :func:`flange_contact`, :func:`nadal_exceeded`)
    for ``names`` only, with the ``w`` part computable once for cars that
    share the track. Agrees with :func:`compute_outputs` to rounding (other
    summation order).

    Layout of the affine part ``lin`` (..., n_lin): column ``p < len(names)``
    holds the affine quantity output ``p`` is made from (the output itself,
    the ``Y`` of a ``Y/Q`` or Nadal flag, the rail-relative lateral of a
    flange flag); the ``Q`` columns follow. Only the non-affine columns then
    need any work in :meth:`from_linear`.

    Args:
        model: the ``TankCarModel``.
        names: output names (default: all of ``OUTPUT_NAMES``).

    Raises:
        OutputsError: unknown output name.
    """

    def __init__(self, model, names: Sequence[str] | None = None) -> None:
        self.names = tuple(OUTPUT_NAMES) if names is None else tuple(names)
        unknown = [n for n in self.names if n not in OUTPUT_NAMES]
        if unknown:
            raise OutputsError(f'unknown output quantities {unknown}')
        lin_idx = {n: k for k, n in enumerate(LINEAR_OUTPUT_NAMES)}
        primary: list[str] = []
        extra: list[str] = []
        ops: list[tuple[str, str | None]] = []
        for n in self.names:
            if n in lin_idx:
                op, first, second = 'lin', n, None
            elif n.endswith('_YQ'):
                base = n[:-3]
                op, first, second = 'yq', f'{base}_Y', f'{base}_Q'
            elif n.endswith('_nadal_exceeded'):
                base = n[:-len('_nadal_exceeded')]
                op, first, second = 'nadal', f'{base}_Y', f'{base}_Q'
            elif n.endswith('_flange_contact'):
                op, first, second = 'flange', f'{n[:-len("_flange_contact")]}_lateral_rail', None
            elif n.endswith('_flange_force'):
                op, first, second = 'force', None, None     # filled by apply_contact (0: linear)
            else:  # pragma: no cover - OUTPUT_NAMES has no other kinds
                raise OutputsError(f'no evaluation rule for output {n!r}')
            primary.append(first)
            ops.append((op, second))
            if second is not None and second not in extra:
                extra.append(second)
        n_out = len(self.names)
        col2 = {d: n_out + k for k, d in enumerate(extra)}
        groups: dict[str, tuple[list[int], list[int]]] = {op: ([], []) for op in ('yq', 'nadal', 'flange')}
        for p, (op, second) in enumerate(ops):
            if op not in ('lin', 'force'):
                groups[op][0].append(p)
                groups[op][1].append(col2[second] if second is not None else p)
        self._groups = {op: tuple(np.array(v, dtype=np.intp) for v in g)
                        for op, g in groups.items() if g[0]}
        # A flange-force output has no affine part: a zero row, which apply_contact overwrites.
        zero = len(LINEAR_OUTPUT_NAMES)
        rows = [zero if d is None else lin_idx[d] for d in primary + extra]
        cx, du, dw, z0 = output_matrices(model)
        cx, du, dw = (np.vstack([m, np.zeros((1, m.shape[1]))]) for m in (cx, du, dw))
        z0 = np.append(z0, 0.0)
        self.Cx_T = np.ascontiguousarray(cx[rows].T)
        self.Du_T = np.ascontiguousarray(du[rows].T)
        self.Dw_T = np.ascontiguousarray(dw[rows].T)
        self.z0 = np.asarray(z0, dtype=float)[rows]
        # the batch engines' products from the non-zeros (27 of 748 for the Monte Carlo quantities)
        self._sparse = {k: _nonzeros(M) for k, M in (('x', self.Cx_T), ('u', self.Du_T), ('w', self.Dw_T))}
        self._no_base = np.zeros(self.z0.shape[0])
        # The nonlinear contact's corrections: lin columns of each wheel's Y and Q, and the flange forces.
        self.contact = _contact(model)
        self._wheel_cols = None
        #: ``(kinds, wheels, cols)`` of the ``lin`` columns the contact corrects (kind 0 Y, 1 Q, 2 P;
        #: :func:`~tankcar_sim.vehicle.contact_kernel.add_contact_parts`); empty without the contact.
        self.contact_columns = tuple(np.zeros(0, dtype=np.int64) for _ in range(3))
        if self.contact is not None:
            labels = primary + extra
            cols = {'Y': ([], []), 'Q': ([], []), 'P': ([], [])}
            for c, d in enumerate(labels):
                if d is None:
                    base = self.names[c][:-len('_flange_force')]
                    cols['P'][0].append(c)
                    cols['P'][1].append(WHEEL_NAMES.index(base))
                elif d.endswith(('_Y', '_Q')) and d[:-2] in WHEEL_NAMES:
                    cols[d[-1]][0].append(c)
                    cols[d[-1]][1].append(WHEEL_NAMES.index(d[:-2]))
            self._wheel_cols = {k: (np.array(a, dtype=np.intp), np.array(b, dtype=np.intp))
                                for k, (a, b) in cols.items() if a}
            order = [(kind, w, c) for kind, key in enumerate('YQP') for c, w in zip(*cols[key])]
            self.contact_columns = tuple(np.array([t[k] for t in order], dtype=np.int64) for k in range(3))
        self.flange_clearance = float(model.params.flange_clearance)
        self.yq_limit = float(model.params.yq_limit)
        # consecutive positions as slices (views): cheaper per plant step than index arrays
        self._groups = {op: tuple(_index(v) for v in g) for op, g in self._groups.items()}

    @property
    def n_lin(self) -> int:
        """Width of the affine part ``lin``."""
        return self.z0.shape[0]

    def w_part(self, w: np.ndarray) -> np.ndarray:
        """``D_w w + z_0`` for rows (..., 48) -> (..., n_lin)."""
        out = w @ self.Dw_T
        out += self.z0
        return out

    def _rows_product(self, key: str, rows: np.ndarray, offset: int, base: np.ndarray,
                      out: np.ndarray | None) -> np.ndarray:
        """Return ``base + M rows[..., offset:]`` (..., n_lin) of matrix ``key``, new or added to ``out``."""
        lead = rows.shape[:-1]
        R2 = rows.reshape(-1, rows.shape[-1])
        if out is None:
            target = np.empty((R2.shape[0], self.n_lin))
            accumulate = False
        else:
            target = out.reshape(-1, self.n_lin)
            if not np.shares_memory(target, out):   # pragma: no cover - reshape of a contiguous array is a view
                raise OutputsError('the output rows must be contiguous')
            accumulate = True
        _sparse_product(R2, offset, *self._sparse[key], base, accumulate, target)
        return target.reshape(lead + (self.n_lin,)) if out is None else out

    def x_part_rows(self, rows: np.ndarray) -> np.ndarray:
        """``C_x x`` (..., n_lin) of state rows (..., >= 44) (``x = rows[..., :44]``), from ``C_x``'s non-zeros.

        The batch engines' form of the product (rows may be the 48-wide
        augmented states); to rounding the ``x @ C_x^T`` of :meth:`__call__`.
        """
        return self._rows_product('x', rows, 0, self._no_base, None)

    def add_u_part_rows(self, lin: np.ndarray, rows: np.ndarray, offset: int = 0) -> np.ndarray:
        """Add ``D_u u`` to ``lin`` (..., n_lin, contiguous), ``u = rows[..., offset:offset + 4]`` (none if 0)."""
        if self._sparse['u'][1].size:
            self._rows_product('u', rows, offset, self._no_base, lin)
        return lin

    def w_part_rows(self, w: np.ndarray) -> np.ndarray:
        """:meth:`w_part` (``D_w w + z_0``, (..., n_lin)) of rows (..., 48), from ``D_w``'s non-zeros (batches)."""
        return self._rows_product('w', w, 0, self.z0, None)

    def __call__(self, x: np.ndarray, u: np.ndarray, w_part: np.ndarray,
                 w: np.ndarray | None = None) -> np.ndarray:
        """Return outputs (..., len(names)) from x (..., 44), u (..., 4) and ``w_part(w)`` (..., n_lin).

        ``w`` (..., 48) is needed with the nonlinear contact (:meth:`apply_contact`).
        """
        lin = np.matmul(x, self.Cx_T)
        lin += np.matmul(u, self.Du_T)
        lin += w_part
        if self.contact is not None:
            if w is None:
                raise OutputsError('outputs of the nonlinear contact need w as well as w_part')
            self.apply_contact(lin, x, w)
        return self.from_linear(lin)

    def apply_contact(self, lin: np.ndarray, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Add the nonlinear contact's corrections to the affine part ``lin`` (..., n_lin), in place.

        The wheels' ``Y`` and ``Q`` get :class:`tankcar_sim.vehicle.contact.ContactState`'s
        ``wheel_lateral`` and ``wheel_load``, the flange-force outputs its
        ``flange_force`` (as :func:`compute_outputs`). Nothing for ``contact: linear``.

        Args:
            lin: the affine part (..., n_lin), modified.
            x: states (..., 44).
            w: track excitation (..., 48).

        Returns:
            ``lin``.
        """
        if self.contact is None or not self._wheel_cols:
            return lin
        st = self.contact.evaluate(x.reshape(-1, layout.N_STATES).T, w.reshape(-1, layout.N_DISTURBANCES).T)
        return self.add_contact_state(lin, st.wheel_lateral, st.wheel_load, st.flange_force)

    def add_contact_state(self, lin: np.ndarray, wheel_lateral: np.ndarray, wheel_load: np.ndarray,
                          flange_force: np.ndarray) -> np.ndarray:
        """Add given contact corrections to ``lin`` (..., n_lin) in place (the second half of :meth:`apply_contact`).

        Args:
            lin: the affine part (..., n_lin), modified.
            wheel_lateral, wheel_load, flange_force: (8, prod(...)) per wheel
                (:class:`tankcar_sim.vehicle.contact.ContactState`), columns in ``lin``'s row order.

        Returns:
            ``lin``.
        """
        if self.contact is None or not self._wheel_cols:
            return lin
        lead = lin.shape[:-1]
        for key, src in (('Y', wheel_lateral), ('Q', wheel_load), ('P', flange_force)):
            if key not in self._wheel_cols:
                continue
            cols, wheels = self._wheel_cols[key]
            values = src[wheels].T.reshape(lead + (len(cols),))
            if key == 'P':
                lin[..., cols] = values
            else:
                lin[..., cols] += values
        return lin

    def from_linear(self, lin: np.ndarray) -> np.ndarray:
        """Return outputs (..., len(names)) from the affine part ``C_x x + D_u u + D_w w + z_0`` (..., n_lin).

        ``lin`` is overwritten: the result is a view of its first ``len(names)`` columns.
        """
        out = lin[..., :len(self.names)]
        g = self._groups
        if 'yq' in g:
            pos, q = g['yq']
            out[..., pos] = yq_ratio(lin[..., pos], lin[..., q])
        if 'nadal' in g:
            pos, q = g['nadal']
            out[..., pos] = nadal_exceeded(yq_ratio(lin[..., pos], lin[..., q]), self.yq_limit)
        if 'flange' in g:
            pos, _ = g['flange']
            out[..., pos] = flange_contact(lin[..., pos], self.flange_clearance)
        return out


def _index(positions: np.ndarray) -> slice | np.ndarray:
    """Return a slice for consecutive positions (a view: cheaper per plant step), else the index array."""
    first = int(positions[0])
    if np.array_equal(positions, np.arange(first, first + positions.size)):
        return slice(first, first + positions.size)
    return positions
