r"""Fast batch engine for a plant with the nonlinear wheel-rail contact (issue 16).

The reference step (:func:`tankcar_sim.simulation.discrete.step`) with one
sub-step is the ETD2RK step: the force ``f`` at the sample, an
exponential-Euler predictor ``a`` and ``f`` again there. The contact force
depends on ``x`` only through the 48 affine quantities ``z = R_x x + R_w w +
r_0`` of :attr:`tankcar_sim.vehicle.contact.WheelRailContact.rows`, and
``R_x`` has 160 non-zeros (each quantity reads 1 to 8 wheelset and bogie
states). Per step and car (``zeta`` the car's state, ``x`` or ``[x; jack
force]``, ``T`` its linear step, ``N = [N_d; 0]``, ``N_2 = [N_{2,d}; 0]``):

.. math::

    f_k &= f(R_x \zeta_k + R_w w_k + r_0), \qquad
    a = T \zeta_k + G_d w_k + N f_k, \qquad f_a = f(R_x a + R_w w_k + r_0),\\
    \zeta_{k+1} &= a + N_2 (f_a - f_k)

-- the reference step's arithmetic in another order (``T zeta_k + G_d w_k``
is the linear engine's recursion, with the jack in the closed-loop state of
:func:`~tankcar_sim.simulation.simulate.closed_loop_matrix`): equal up to
rounding, not bit for bit. :func:`advance_rows` runs a block of steps of one
car in one compiled call: the products with ``T``, ``N`` and ``N_2`` (and
the carried quantities' ``R_x N_2``) accumulate in place by BLAS ``dgemm``
(:mod:`tankcar_sim.simulation.gemm`), the quantities come from ``R_x``'s compressed rows, and
the force is the one kernel
(:func:`~tankcar_sim.vehicle.contact_kernel.wheel_rail_forces`). The ``w``
parts ``R_w w + r_0`` are computed once per block for all cars
(:func:`track_quantities`). The reference loop
(:class:`~tankcar_sim.simulation.loop.ClosedLoop`, the real :func:`step`)
takes over for an active car from a step at which a jack limit would
engage, as in the linear engine. A plant with more than one sub-step per
step runs the reference loop (``method='auto'``).

The chunk driver is ``simulate._run_fast_contact`` (it shares the linear
engine's chunking, prefetch and output statistics there); this module holds
the step's matrices and kernels only, so the import goes one way.

Agreement with the reference loop (``method='exact'``): rounding only
(the documented bound of the batch engines, 1e-8 relative; measured
4e-13 of the largest state and 6e-13 on the peaks over 6 s of the paper
scenario with flange contact, ``tests/sim/test_sim_contact_batch.py``).
"""
from __future__ import annotations

from typing import Any

import numpy as np

from numba import njit

from tankcar_sim.simulation.discrete import Plant, term_name
from tankcar_sim.simulation.gemm import DGEMM, GemmArgs, dgemm_update
from tankcar_sim.simulation.loop import SimulationError
from tankcar_sim.vehicle.contact_kernel import add_contact_parts, wheel_rail_forces

__all__ = ['ContactStepMatrices', 'supports']

#: Steps per block of :func:`track_quantities` and :func:`advance_rows` calls (buffer: block x 48 x R floats).
_W_BLOCK = 64


def supports(plant: Plant) -> bool:
    """Tell whether the fast nonlinear engine applies: one sub-step, a term with affine rows and a row kernel."""
    term = getattr(plant, 'nonlinear', None)
    return term is not None and hasattr(term, 'rows') and hasattr(term, 'column_kernel') \
        and getattr(plant, 'substep', None) is not None and int(getattr(term, 'substeps', 0)) == 1


@njit(cache=True, nogil=True)
def _sparse_rows(X, indptr, indices, coeffs, base, xt, z):  # pragma: no cover - compiled
    """Write ``z[r, c] = base[r, c] + sum_p coeffs[p] X[c, indices[p]]`` over row ``r``'s entries.

    ``X`` (R, n) is first transposed into ``xt`` (>= max index + 1, R), so the
    sums run along contiguous columns.
    """
    R = X.shape[0]
    for c in range(R):
        for k in range(xt.shape[0]):
            xt[k, c] = X[c, k]
    for r in range(z.shape[0]):
        for c in range(R):
            z[r, c] = base[r, c]
        for p in range(indptr[r], indptr[r + 1]):
            k = indices[p]
            a = coeffs[p]
            for c in range(R):
                z[r, c] += a * xt[k, c]


@njit(cache=True, nogil=True)
def track_quantities(W, j0, j1, indptr, indices, coeffs, r0, U, wt):  # pragma: no cover - compiled
    """Write the ``w`` parts ``U[k] = R_w w_{j0+k} + r_0`` (q, R) of steps ``j0 .. j1-1``.

    Args:
        W: (steps, R, p) the excitation rows; ``indptr, indices, coeffs``: ``R_w`` in
            compressed rows; r0: (q, R) ``r_0`` in every column; U: (>= j1 - j0, q, R)
            receives the parts; wt: (p, R) work.
    """
    for k in range(j1 - j0):
        _sparse_rows(W[j0 + k], indptr, indices, coeffs, r0, wt, U[k])


@njit(cache=True, nogil=True)
def advance_rows(S, i0, i1, U, j0, AT, N1T, N2T, RxN2, indptr, indices, coeffs, mu_transfer, flange,
                 saturation, parts, fn, flags, ints, ones, zk, za, f0, fa, prt, e1, xt):  # pragma: no cover
    r"""Advance one car's rows ``i0 .. i1`` by the ETD2RK step (module doc), all columns.

    ``n_a`` is the car's state size, ``q`` quantities, ``m`` forces, ``R`` columns;
    all arrays C order. The quantities at the sample are computed from the
    state at ``i0`` and carried after: ``z_{k+1} = z_a - U_k + U_{k+1} + R_x N_2 (f_a - f_k)``.
    The products accumulate in place by BLAS ``dgemm`` (:mod:`tankcar_sim.simulation.gemm`).

    Args:
        S: (rows, R, n_a) the car's states, row ``i + 1`` pre-filled with ``G_d w_i``.
        i0, i1: the rows to advance.
        U: (block, q, R) ``R_w w_i + r_0`` at ``[i - j0]`` (:func:`track_quantities`).
        AT, N1T, N2T: (n_a, n_a), (m, n_a), (m, n_a) ``T^T``, ``N^T``, ``N_2^T``; RxN2: (q, m) ``R_x N_2``.
        indptr, indices, coeffs: ``R_x`` in compressed rows.
        mu_transfer, flange, saturation: as
            :func:`~tankcar_sim.vehicle.contact_kernel.wheel_rail_forces`.
        parts: (rows, 24, R) receives the force parts at each sample (the outputs' contact terms).
        fn, flags, ints, ones: :data:`~tankcar_sim.simulation.gemm.DGEMM` and
            :meth:`~tankcar_sim.simulation.gemm.GemmArgs.tuple`.
        zk, za, f0, fa, prt, e1, xt: work arrays (q, R), (q, R), (m, R), (m, R), (24, R) (the
            predictor's force parts), (8, R), (max index of ``R_x`` + 1, R).
    """
    R = S.shape[1]
    na = S.shape[2]
    q = zk.shape[0]
    m = f0.shape[0]
    at, n1, n2, rxn2 = AT.ctypes.data, N1T.ctypes.data, N2T.ctypes.data, RxN2.ctypes.data
    pf, pa, pz = f0.ctypes.data, fa.ctypes.data, zk.ctypes.data
    _sparse_rows(S[i0], indptr, indices, coeffs, U[i0 - j0], xt, zk)
    for i in range(i0, i1):
        x, nxt, u = S[i], S[i + 1], U[i - j0]
        # f_k; its force parts go straight to the record (the outputs' contact terms at the sample)
        wheel_rail_forces(zk, mu_transfer, flange, saturation, f0, parts[i], e1)
        # the predictor a in row i + 1: nxt^T += T x^T + N f_k (column-major: nxt^T is n_a x R)
        px = nxt.ctypes.data
        dgemm_update(fn, 0, na, R, na, at, na, x.ctypes.data, na, px, na, flags, ints, ones)
        dgemm_update(fn, 1, na, R, m, n1, na, pf, R, px, na, flags, ints, ones)
        _sparse_rows(nxt, indptr, indices, coeffs, u, xt, za)
        wheel_rail_forces(za, mu_transfer, flange, saturation, fa, prt, e1)    # f_a
        fa -= f0
        dgemm_update(fn, 1, na, R, m, n2, na, pa, R, px, na, flags, ints, ones)   # + N_2 (f_a - f_k)
        if i + 1 < i1:                      # z_{k+1}: z^T (R x q) += (f_a - f_k)^T (R_x N_2)^T
            un = U[i + 1 - j0]
            for r in range(q):
                for c in range(R):
                    zk[r, c] = (za[r, c] - u[r, c]) + un[r, c]
            dgemm_update(fn, 0, R, q, m, pa, R, rxn2, m, pz, R, flags, ints, ones)


class ContactStepMatrices:
    r"""The matrices of the fast step (module doc) for one plant.

    Args:
        plant: a nonlinear :class:`~tankcar_sim.simulation.discrete.Plant` with one
            sub-step whose term has ``rows`` (``(R, r_0)``, ``R`` (q, n + p)) and ``column_kernel``.

    Raises:
        SimulationError: the term does not provide them, or has more than one sub-step.

    Attributes:
        q: quantities (48); m: forces (8).
        x_rows, w_rows: ``R_x`` (q, n) and ``R_w`` (q, p) in compressed rows
            ``(indptr, indices, coeffs)`` (160 and 176 non-zeros).
        x_span: the states ``R_x`` reads, ``x[:x_span]`` (37).
        p0: (q,) ``r_0``.
        Nd, Nd2: (n, m) the sub-step's ``N_d`` and ``N_{2,d}``; RxN2: (q, m) ``R_x N_{2,d}``.
    """

    def __init__(self, plant: Plant) -> None:
        if not supports(plant):
            raise SimulationError(f'the fast nonlinear engine needs a contact term with affine rows and one '
                                  f'sub-step; {term_name(plant.nonlinear)!r} has '
                                  f'{getattr(plant.nonlinear, "substeps", None)!r} sub-steps'
                                  + ('' if hasattr(plant.nonlinear, 'rows') else ' and no rows'))
        term, sub = plant.nonlinear, plant.substep
        rows, r0 = term.rows
        n = plant.Ad.shape[0]
        rx = np.asarray(rows[:, :n], dtype=float)
        self.q, self.m = rows.shape[0], sub.Nd.shape[1]
        self.x_rows = _compressed(rx)
        self.x_span = int(self.x_rows[1].max()) + 1 if self.x_rows[1].size else 1
        self.w_rows = _compressed(np.asarray(rows[:, n:], dtype=float))
        self.p0 = np.ascontiguousarray(r0, dtype=float)
        self.Nd, self.Nd2 = sub.Nd, sub.Nd2
        self.RxN2 = np.ascontiguousarray(rx @ sub.Nd2)

    def car(self, transition: np.ndarray) -> tuple[np.ndarray, ...]:
        """C-ordered ``(T^T, N^T, N_2^T, R_x N_2)`` of one car with state ``zeta`` (n_a,) = x or [x; jack force].

        Args:
            transition: (n_a, n_a) the car's linear step ``T`` (``A_d`` or the closed loop).

        Returns:
            ``T^T`` (n_a, n_a), the forces' effects ``N^T``, ``N_2^T`` (m, n_a) and ``R_x N_2`` (q, m).
        """
        na, n = transition.shape[0], self.Nd.shape[0]

        def padded_T(M: np.ndarray) -> np.ndarray:   # (m, n_a): no force on the jack states
            out = np.zeros((self.m, na))
            out[:, :n] = M.T
            return out
        return np.ascontiguousarray(transition.T), padded_T(self.Nd), padded_T(self.Nd2), self.RxN2

    def work_arrays(self, n_cols: int) -> tuple[Any, ...]:
        """Return the trailing arguments of :func:`advance_rows` for one car.

        ``fn, flags, ints, ones`` (BLAS) and the work arrays ``zk, za, f0, fa, prt, e1, xt``.

        Args:
            n_cols: columns ``R``.
        """
        q, m, R = self.q, self.m, n_cols
        return (DGEMM, *GemmArgs().tuple(), np.empty((q, R)), np.empty((q, R)), np.empty((m, R)),
                np.empty((m, R)), np.empty((3 * m, R)), np.empty((m, R)), np.empty((self.x_span, R)))


def _compressed(M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``M`` in compressed rows: ``(indptr, indices, coeffs)``, the non-zeros of each row in column order."""
    nz = [np.flatnonzero(row) for row in M]
    indptr = np.concatenate([[0], np.cumsum([len(k) for k in nz])]).astype(np.int64)
    indices = np.concatenate(nz).astype(np.int64) if nz else np.zeros(0, np.int64)
    return indptr, indices, np.ascontiguousarray(np.concatenate([row[k] for row, k in zip(M, nz)]))


class _Kernel:
    """The per-step recursion of the module doc for the columns of several cars (:func:`advance_rows`).

    The cars are independent given ``w``: each advances a whole block of steps
    in one compiled call; the force parts at the samples go to a
    ``(rows, 24, R)`` array per car for the outputs (step-major, so the
    kernel writes each step's parts where the force evaluation puts them).
    """

    def __init__(self, pred: ContactStepMatrices, term: Any, cars: list[Any], n_real: int, rows: int) -> None:
        self.pred, self.cars, self.n_real, self.term = pred, cars, n_real, term
        self.parts = [np.empty((rows, 3 * pred.m, n_real)) for _ in cars]
        self.work = [pred.work_arrays(n_real) for _ in cars]

    def run(self, states: list[np.ndarray], U: np.ndarray, j0: int, i0: int, i1: int) -> None:
        """Advance ``states[c]`` rows ``i0 .. i1`` (row ``i + 1`` pre-filled with ``G_d w_i``).

        ``U[i - j0]`` (q, R): ``R_w w_i + r_0`` (:func:`track_quantities`).
        """
        t, rows = self.term, self.pred.x_rows
        for k, (car, S) in enumerate(zip(self.cars, states)):
            advance_rows(S, i0, i1, U, j0, *car.mats, *rows, t.mu * t.transfer, t.flange, t.saturation,
                         self.parts[k], *self.work[k])


class _LinearPart:
    """An output map whose contact corrections the engine's views have already added."""

    contact = None

    def __init__(self, selection: Any) -> None:
        self.w_part_rows = selection.w_part_rows
        self.from_linear = selection.from_linear


def _contact_outputs(selection: Any, kernel: Any, lin: np.ndarray, x: np.ndarray, W: np.ndarray,
                     j0: int, j1: int, source: list) -> None:
    """Add the contact's output corrections of chunk rows ``j0 .. j1-1`` to ``lin`` (rows, R, n_lin).

    From the force parts the kernel recorded at those steps' samples (the
    contact at the samples themselves), else (rows the reference loop ran) by
    :meth:`~tankcar_sim.vehicle.outputs.OutputMap.apply_contact`.
    """
    if selection.contact is None:
        return
    for b0, b1, parts in source:
        if b0 <= j0 and j1 <= b1:
            _add_parts_rows(parts, j0, j1, kernel.term.transfer, *selection.contact_columns, lin)
            return
    selection.apply_contact(lin, x, W[j0:j1])


@njit(cache=True, nogil=True)
def _add_parts_rows(parts, j0, j1, transfer, kinds, wheels, cols, lin):  # pragma: no cover - compiled
    """:func:`~tankcar_sim.vehicle.contact_kernel.add_contact_parts` of each recorded row ``j0 .. j1-1``.

    ``parts`` (rows, 24, R) as :func:`advance_rows` records them; ``lin`` (j1 - j0, R, n_lin).
    """
    for i in range(j0, j1):
        add_contact_parts(parts[i], transfer, kinds, wheels, cols, lin[i - j0])


class _Car:
    """One car's matrices and its fallback to the reference loop (active cars: ``_ActiveCar``)."""

    def __init__(self, name: str, mats: tuple[np.ndarray, ...], active: Any) -> None:
        self.name, self.mats, self.active = name, mats, active
