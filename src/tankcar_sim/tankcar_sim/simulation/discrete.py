r"""The plant: exact zero-order-hold discretisation and **the** step function.

The continuous tank-car model ``x_dot = A x + B u + G w``
(:class:`tankcar_sim.vehicle.model.TankCarModel`) is discretised at a fixed step
``dt`` with the inputs ``u`` (jack forces) and ``w`` (track excitation) held
constant over each step:

.. math::

    x_{k+1} = A_d x_k + B_d u_k + G_d w_k,\qquad
    \exp\!\left(\begin{bmatrix} A & [B\;G] \\ 0 & 0\end{bmatrix} dt\right)
    = \begin{bmatrix} A_d & [B_d\;G_d] \\ 0 & I\end{bmatrix}

computed by :func:`tankcar_lqr.design.zoh` (matrix exponential of the
augmented matrix). This is exact for piecewise-constant inputs: the only
error relative to the continuous model is the hold of ``u`` and ``w``.

A :class:`Plant` may carry a :class:`NonlinearTerm` ``N f(x, w)`` (e.g. a
nonlinear wheel-rail force): the model is then
``x_dot = A x + B u + G w + N f(x, w)`` and :attr:`Plant.is_linear` is False,
so the linear-only fast paths (closed-loop matrix, superposition) refuse it.
Its step is ``s = substeps`` sub-steps of ``h = dt / s``, each the
second-order exponential Runge-Kutta step ETD2RK (Cox & Matthews, J. Comput.
Phys. 176 (2002) 430-455, Eqs. (20)-(22); Hochbruck & Ostermann, Acta
Numerica 19 (2010) 209-286, Sec. 2.3): the linear part is solved exactly,
``f`` is taken at the start and at an exponential-Euler predictor ``a`` and
interpolated linearly over the sub-step,

.. math::

    a &= A_{d,h} x + B_{d,h} u_k + G_{d,h} w_k + N_{d,h} f(x, w_k),\\
    x &\leftarrow a + N_{2,h} \bigl(f(a, w_k) - f(x, w_k)\bigr),\\
    [B_{d,h}\;G_{d,h}\;N_{d,h}] &= \int_0^h e^{A s} ds\,[B\;G\;N],\qquad
    N_{2,h} = \frac1h \int_0^h e^{A (h - s)} s\, ds\, N

(second order in ``h`` for a smooth ``f``, exact for a constant one).

:func:`step` is the single step function used by the offline simulation,
the batch engine, the contribution analysis and the plant node (through
:mod:`tankcar_sim.simulation.loop`), so all produce bit-identical states
from the same inputs. The linear arithmetic is fixed:
``(Ad @ x + Bd @ u) + Gd @ w`` in float64.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from tankcar_lqr.design import zoh

from tankcar_sim.vehicle import layout
__all__ = ['DiscreteError', 'NonlinearTerm', 'SubstepMatrices', 'Plant', 'DiscretePlant', 'discretize',
           'discretize_matrices', 'ramp_input_matrix', 'step', 'zoh_matrices', 'term_name']


class DiscreteError(ValueError):
    """Invalid step size, model, nonlinear term or step arguments."""


@runtime_checkable
class NonlinearTerm(Protocol):
    r"""A nonlinear generalised force ``N f(x, w)`` added to the linear model.

    The continuous model becomes :math:`\dot x = A x + B u + G w + N f(x, w)`.

    Attributes:
        input_matrix: ``N``, (n_states, m) continuous-time matrix mapping the
            term's ``m`` generalised forces into ``x_dot`` (for a force on a
            DOF: the inverse mass matrix column in the velocity rows).
        substeps: sub-steps per plant step, int >= 1 (each sub-step of
            ``dt / substeps`` is one ETD2RK step, module doc: ``f`` at its start
            and at the predictor, interpolated linearly over it).
        name: optional; names the term in error messages (default: its class).

    Optional method ``advance_column(sub, x, held, w) -> x_next``: the
    term's own implementation of :func:`step`'s sub-step loop for one
    column (``x`` (n,)), the same arithmetic compiled (it may round
    differently from the array loop, never more than rounding).
    """

    input_matrix: np.ndarray
    substeps: int

    def force(self, x: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Return ``f(x, w)``: (m,) for x (n,), w (p,); (m, batch) for x (n, batch), w (p, batch)."""
        ...


def term_name(term: Any) -> str:
    """Name of a nonlinear term for messages: its ``name`` attribute, else its class name."""
    return str(getattr(term, 'name', None) or type(term).__name__)


@dataclass(frozen=True)
class SubstepMatrices:
    """Exact ZOH of the linear part at the sub-step ``h = dt / substeps``.

    Attributes:
        Ad: (n, n) ``exp(A h)``.
        Bd, Gd, Nd: (n, 4), (n, 48), (n, m) ``int_0^h exp(A s) ds [B G N]``.
        h: sub-step, s.
        Nd2: (n, m) ``(1/h) int_0^h exp(A (h - s)) s ds N`` (``h phi_2(A h) N``), the
            weight of the force's change over the sub-step (ETD2RK, module doc).
    """

    Ad: np.ndarray
    Bd: np.ndarray
    Gd: np.ndarray
    Nd: np.ndarray
    h: float
    Nd2: np.ndarray


@dataclass(frozen=True)
class Plant:
    """Discrete-time plant at step ``dt``: the linear ZOH part and an optional nonlinear term.

    Attributes:
        Ad: (44, 44) state transition ``exp(A dt)``.
        Bd: (44, 4) jack-force input matrix, N -> state.
        Gd: (44, 48) track-excitation input matrix.
        dt: step, s.
        state_names, input_names, disturbance_names: from :mod:`tankcar_sim.vehicle.layout`.
        nonlinear: the :class:`NonlinearTerm` or ``None`` (linear plant).
        substep: its sub-step matrices (:func:`discretize` builds them; required
            with ``nonlinear``).

    Raises:
        DiscreteError: a nonlinear term without matching sub-step matrices.
    """

    Ad: np.ndarray
    Bd: np.ndarray
    Gd: np.ndarray
    dt: float
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    disturbance_names: tuple[str, ...]
    nonlinear: NonlinearTerm | None = None
    substep: SubstepMatrices | None = None

    def __post_init__(self) -> None:
        if self.nonlinear is None:
            return
        name = term_name(self.nonlinear)
        if self.substep is None:
            raise DiscreteError(f'nonlinear term {name!r} needs its sub-step matrices: '
                                'build the plant with discretize(..., nonlinear=term)')
        s = _check_substeps(self.nonlinear)
        if not math.isclose(self.substep.h * s, self.dt, rel_tol=1e-12):
            raise DiscreteError(f'sub-step matrices of {name!r} are for h = {self.substep.h!r} s, '
                                f'not dt / substeps = {self.dt / s!r} s')

    @property
    def n_states(self) -> int:
        """Number of states (44)."""
        return self.Ad.shape[0]

    @property
    def is_linear(self) -> bool:
        """True when the plant has no nonlinear term (fast linear paths apply)."""
        return self.nonlinear is None


#: The former name of :class:`Plant` (same class).
DiscretePlant = Plant


def zoh_matrices(A: np.ndarray, B: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    r"""Exact ZOH ``(Ad, Bd)`` of ``x_dot = A x + B v`` for step ``dt``.

    Delegates to :func:`tankcar_lqr.design.zoh` (the project's one
    implementation); ``B`` may be the stacked ``[B G]``.

    Args:
        A: (n, n) continuous state matrix.
        B: (n, m) continuous input matrix.
        dt: step, s (finite, > 0).

    Returns:
        ``(Ad, Bd)`` with ``Ad = e^{A dt}``, ``Bd = \int_0^{dt} e^{A s} ds\, B``.

    Raises:
        DiscreteError: invalid ``dt`` or shapes.
    """
    _check_dt(dt)
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise DiscreteError(f'ZOH needs A (n, n) and B (n, m); got A {A.shape}, B {B.shape}')
    Ad, Bd = zoh(A, B, float(dt))
    return np.asarray(Ad, dtype=float), np.asarray(Bd, dtype=float)


def ramp_input_matrix(A: np.ndarray, N: np.ndarray, h: float) -> np.ndarray:
    r"""Return ``N_2 = (1/h) int_0^h e^{A (h - s)} s ds N``: the step's response to a ramp input.

    The state after ``h`` of ``x_dot = A x + N v(s)`` from ``x = 0`` with the
    ramp ``v(s) = (s / h) dv`` is ``N_2 dv`` (``N_2 = h phi_2(A h) N``,
    ``phi_2(0) = 1/2``). Computed exactly from the matrix exponential of the
    augmented system ``x_dot = A x + N v, v_dot = c, c_dot = 0``:

    .. math:: \exp\left(\begin{bmatrix} A & N & 0 \\ 0 & 0 & I \\ 0 & 0 & 0\end{bmatrix} h\right)
              = \begin{bmatrix} e^{A h} & \cdot & h N_2 \\ 0 & I & h I \\ 0 & 0 & I \end{bmatrix}.

    Args:
        A: (n, n) continuous state matrix.
        N: (n, m) input matrix.
        h: step, s (finite, > 0).

    Returns:
        ``N_2`` (n, m).

    Raises:
        DiscreteError: invalid ``h`` or shapes.
    """
    from scipy.linalg import expm
    _check_dt(h)
    A = np.asarray(A, dtype=float)
    N = np.asarray(N, dtype=float)
    n = A.shape[0]
    if A.ndim != 2 or A.shape != (n, n) or N.ndim != 2 or N.shape[0] != n:
        raise DiscreteError(f'ramp input matrix needs A (n, n) and N (n, m); got A {A.shape}, N {N.shape}')
    m = N.shape[1]
    M = np.zeros((n + 2 * m, n + 2 * m))
    M[:n, :n] = A
    M[:n, n:n + m] = N
    M[n:n + m, n + m:] = np.eye(m)
    E = expm(M * float(h))
    return E[:n, n + m:] / float(h)


def discretize_matrices(A: np.ndarray, B: np.ndarray, G: np.ndarray, dt: float,
                        nonlinear: NonlinearTerm | None = None,
                        state_names: tuple[str, ...] | None = None,
                        input_names: tuple[str, ...] | None = None,
                        disturbance_names: tuple[str, ...] | None = None) -> Plant:
    """Discretise ``x_dot = A x + B u + G w [+ N f(x, w)]`` of any size exactly at step ``dt``.

    Args:
        A, B, G: (n, n), (n, m_u), (n, m_w) continuous matrices.
        dt: step, s (finite, > 0).
        nonlinear: optional :class:`NonlinearTerm` (``input_matrix`` (n, m)).
        state_names, input_names, disturbance_names: names (default ``x0..``, ``u0..``, ``w0..``).

    Returns:
        The :class:`Plant`.

    Raises:
        DiscreteError: invalid ``dt``, shapes or nonlinear term.
    """
    _check_dt(dt)
    A, B, G = (np.asarray(M, dtype=float) for M in (A, B, G))
    n = A.shape[0]
    if A.ndim != 2 or A.shape != (n, n) or B.ndim != 2 or G.ndim != 2 or B.shape[0] != n or G.shape[0] != n:
        raise DiscreteError(f'need A (n, n), B (n, m), G (n, p); got {A.shape}, {B.shape}, {G.shape}')
    m = B.shape[1]
    Ad, BGd = zoh_matrices(A, np.hstack([B, G]), dt)
    substep = None
    if nonlinear is not None:
        s = _check_substeps(nonlinear)
        N = np.asarray(nonlinear.input_matrix, dtype=float)
        if N.ndim != 2 or N.shape[0] != n:
            raise DiscreteError(f'input_matrix of nonlinear term {term_name(nonlinear)!r} must be '
                                f'({n}, m), got {N.shape}')
        h = float(dt) / s
        Ad_h, BGN = zoh_matrices(A, np.hstack([B, G, N]), h)
        p = G.shape[1]
        substep = SubstepMatrices(
            Ad=np.ascontiguousarray(Ad_h), Bd=np.ascontiguousarray(BGN[:, :m]),
            Gd=np.ascontiguousarray(BGN[:, m:m + p]), Nd=np.ascontiguousarray(BGN[:, m + p:]), h=h,
            Nd2=np.ascontiguousarray(ramp_input_matrix(A, N, h)))
    # contiguous copies: the per-step matmuls then read memory linearly.
    return Plant(
        Ad=np.ascontiguousarray(Ad), Bd=np.ascontiguousarray(BGd[:, :m]),
        Gd=np.ascontiguousarray(BGd[:, m:]), dt=float(dt),
        state_names=tuple(state_names or (f'x{i}' for i in range(n))),
        input_names=tuple(input_names or (f'u{i}' for i in range(m))),
        disturbance_names=tuple(disturbance_names or (f'w{i}' for i in range(G.shape[1]))),
        nonlinear=nonlinear, substep=substep)


def discretize(model, dt: float = 1e-3, nonlinear: NonlinearTerm | None = None) -> Plant:
    """Discretise a tank-car model exactly (ZOH on ``[B G]``) at step ``dt``.

    Args:
        model: :class:`tankcar_sim.vehicle.model.TankCarModel` (needs ``A``, ``B``, ``G``).
        dt: step, s (finite, > 0; default 1 ms).
        nonlinear: optional :class:`NonlinearTerm` (``input_matrix`` (44, m)):
            the plant is then nonlinear (module doc).

    Returns:
        The :class:`Plant`.

    Raises:
        DiscreteError: invalid ``dt``, model matrix shapes or nonlinear term.
    """
    _check_dt(dt)
    A, B, G = (np.asarray(getattr(model, name), dtype=float) for name in ('A', 'B', 'G'))
    n, m, p = layout.N_STATES, layout.N_JACKS, layout.N_DISTURBANCES
    if A.shape != (n, n) or B.shape != (n, m) or G.shape != (n, p):
        raise DiscreteError(
            f'model matrices must be A ({n}, {n}), B ({n}, {m}), G ({n}, {p}); '
            f'got {A.shape}, {B.shape}, {G.shape}')
    return discretize_matrices(
        A, B, G, dt, nonlinear=nonlinear,
        state_names=tuple(getattr(model, 'state_names', layout.STATE_NAMES)),
        input_names=tuple(getattr(model, 'input_names', layout.JACK_NAMES)),
        disturbance_names=tuple(getattr(model, 'disturbance_names', layout.DISTURBANCE_NAMES)))


def step(plant: Plant, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
    r"""Advance the plant one step with ``u`` and ``w`` held over it.

    Linear plant: :math:`x_{k+1} = A_d x_k + B_d u_k + G_d w_k` (fixed
    arithmetic). Nonlinear plant: ``substeps`` ETD2RK sub-steps (module doc),
    two force evaluations each.

    Args:
        plant: the discrete plant.
        x: state (44,) or (44, batch).
        u: applied jack forces, N: (4,) or (4, batch).
        w: track excitation (48,) or (48, batch) in ``layout.DISTURBANCE_NAMES`` order.

    Returns:
        ``x_{k+1}``, same shape as ``x`` (new array). Non-finite inputs
        propagate; callers that take external data check finiteness first.

    Raises:
        DiscreteError: leading dimensions do not match the plant, or the
            nonlinear term returns a force of the wrong shape.
    """
    if (x.shape[0] != plant.Ad.shape[0] or u.shape[0] != plant.Bd.shape[1]
            or w.shape[0] != plant.Gd.shape[1] or x.ndim != u.ndim or x.ndim != w.ndim):
        raise DiscreteError(
            f'step needs x ({plant.Ad.shape[0]}[, b]), u ({plant.Bd.shape[1]}[, b]), '
            f'w ({plant.Gd.shape[1]}[, b]); got {x.shape}, {u.shape}, {w.shape}')
    term = getattr(plant, 'nonlinear', None)   # any object with Ad, Bd, Gd is a linear plant
    if term is None:
        return plant.Ad @ x + plant.Bd @ u + plant.Gd @ w
    sub = plant.substep
    held = sub.Bd @ u + sub.Gd @ w   # u and w are held over the whole step
    column = getattr(term, 'advance_column', None)
    if column is not None and x.ndim == 1:
        return column(sub, x, held, w)   # the same sub-steps, compiled (NonlinearTerm)
    want = (sub.Nd.shape[1],) + x.shape[1:]
    for _ in range(term.substeps):
        f = _force(term, x, w, want)
        a = sub.Ad @ x + held + sub.Nd @ f        # exponential Euler: the predictor
        x = a + sub.Nd2 @ (_force(term, a, w, want) - f)
    return x


def _force(term: NonlinearTerm, x: np.ndarray, w: np.ndarray, want: tuple[int, ...]) -> np.ndarray:
    f = np.asarray(term.force(x, w), dtype=float)
    if f.shape != want:
        raise DiscreteError(f'nonlinear term {term_name(term)!r} returned a force of '
                            f'shape {f.shape}, expected {want}')
    return f


def _check_substeps(term: Any) -> int:
    s = getattr(term, 'substeps', None)
    if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 1:
        raise DiscreteError(f'substeps of nonlinear term {term_name(term)!r} must be an int >= 1, got {s!r}')
    return int(s)


def _check_dt(dt: float) -> None:
    if isinstance(dt, bool) or not isinstance(dt, (int, float, np.floating)) \
            or not math.isfinite(dt) or dt <= 0:
        raise DiscreteError(f'step dt must be a finite number > 0 s, got {dt!r}')
