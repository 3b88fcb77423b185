"""OpenBLAS threads of a process that does many small products (nodes, batch engine).

OpenBLAS threads its level-2 and level-3 routines from a size threshold on
(a 44 x 44 product already). For the small products of one plant step
that only costs: on this 2-core machine, with another process busy, a
44 x 44 matrix-vector product took 14 us with OpenBLAS's default 2 threads
and 2.8 us with one, and the contact force's 48 x 44 product 56 against
8.6 us (measured 2026-12-17); at SCHED_FIFO a spinning BLAS worker also
takes a core from the rest of the realtime chain. Every tankcar node
(:func:`tankcar_ros.process.run_node`) and the batch engine therefore run
OpenBLAS on one thread unless the user set ``OPENBLAS_NUM_THREADS``.

Found the way ``threadpoolctl`` does it, reduced to what is needed here: the
shared objects named ``*openblas*`` in ``/proc/self/maps`` and their
``[scipy_]openblas_{get,set}_num_threads[64_]`` symbols.
"""
from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

__all__ = ['BLAS_THREAD_VARIABLES', 'openblas_controls', 'blas_threads', 'limit_blas_threads']

#: Environment variables by which a user chooses BLAS threads on purpose.
BLAS_THREAD_VARIABLES: tuple[str, ...] = ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS')

#: (get, set) pairs of the OpenBLAS thread controls loaded in this process.
_CONTROLS: list[tuple[Any, Any]] | None = None


def openblas_controls() -> list[tuple[Any, Any]]:
    """Return the thread getters/setters of every OpenBLAS loaded in this process (numpy's, SciPy's).

    Empty where that is not available (non-Linux, other BLAS, none loaded
    yet): limiting threads is then a no-op. Cached once an OpenBLAS was found.
    """
    global _CONTROLS
    if _CONTROLS is not None:
        return _CONTROLS
    import ctypes
    controls: list[tuple[Any, Any]] = []
    try:
        with open('/proc/self/maps') as maps:
            paths = sorted({line.split()[-1] for line in maps
                            if 'openblas' in line.lower() and '.so' in line})
    except OSError:
        paths = []
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for prefix in ('scipy_openblas', 'openblas'):
            for suffix in ('64_', ''):
                get = getattr(lib, f'{prefix}_get_num_threads{suffix}', None)
                put = getattr(lib, f'{prefix}_set_num_threads{suffix}', None)
                if get is not None and put is not None:
                    get.restype, put.argtypes = ctypes.c_int, [ctypes.c_int]
                    controls.append((get, put))
                    break
            else:
                continue
            break
    if controls:
        _CONTROLS = controls
    return controls


def _set_threads(n: int) -> list[int]:
    """Set every OpenBLAS loaded to ``n`` threads; return the previous counts (in control order)."""
    controls = openblas_controls()
    saved = [get() for get, _ in controls]
    for _, put in controls:
        put(int(n))
    return saved


@contextmanager
def blas_threads(n: int | None) -> Iterator[None]:
    """Limit OpenBLAS to ``n`` threads inside the block (``None``: leave as is).

    Process-wide while active (BLAS has no per-thread setting); restored after.
    """
    controls = openblas_controls() if n is not None else []
    saved = _set_threads(n) if controls else []
    try:
        yield
    finally:
        for (_, put), value in zip(controls, saved):
            put(value)


def limit_blas_threads(n: int = 1, environ: dict[str, str] | None = None) -> list[int] | None:
    """Set OpenBLAS to ``n`` threads for the rest of the process, unless the user chose a number.

    Loads numpy first (its OpenBLAS is the one to limit; it must be loaded to be found).

    Args:
        n: threads (>= 1).
        environ: the environment to look for the user's choice in (default ``os.environ``).

    Returns:
        The previous thread counts, or ``None`` if the user set one of
        :data:`BLAS_THREAD_VARIABLES` (then nothing is changed).

    Raises:
        ValueError: ``n`` < 1.
    """
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f'BLAS threads must be an int >= 1, got {n!r}')
    env = os.environ if environ is None else environ
    if any(env.get(v, '').strip() for v in BLAS_THREAD_VARIABLES):
        return None
    import numpy  # noqa: F401 - loads OpenBLAS
    return _set_threads(n)
