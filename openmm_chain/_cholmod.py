"""CHOLMOD's own solve with many right-hand sides, called on cvxopt's factor.

Contract: :func:`solve_all` solves ``A X = B`` for all columns of ``B`` at once with a
CHOLMOD factor made by ``cvxopt.cholmod.numeric`` (an ``L L^T`` of a real matrix), by
calling ``cholmod_l_solve`` in the CHOLMOD library cvxopt's extension module links;
:func:`available` says whether that call works here. Nothing here knows about networks.

Why: cvxopt's ``cholmod.solve`` loops over the columns of its right-hand side, so a
block of ``k`` columns streams the factor ``k`` times. CHOLMOD itself takes all the
columns in one pass, as dense blocks per supernode (BLAS-3). The certificate's subspace
iteration solves blocks of 8-74 columns with the Hessian's factor (measured on the
shifted Hessian of a relaxed 3D fcc ball of 1e4 nodes, a factor of 3e7 nonzeros:
22 columns 1.05 s -> 0.14 s, 74 columns 3.3 s -> 0.37 s; on one of 1e5 nodes,
~1.1 s per column through cvxopt).

How: the factor's address comes from cvxopt's ``PyCapsule`` (named ``"CHOLMOD FACTOR D
L"`` for a real matrix given by its lower triangle), the right-hand side goes in as a
``cholmod_dense`` over the caller's memory, and the answer CHOLMOD allocates is copied
out and freed. The library is found through the extension module, whose symbol scope
holds the CHOLMOD it was linked with (a wheel's bundled copy or a system one), and
checked once per process on a 3 x 3 system; where any of this fails, :func:`available`
is False and callers keep cvxopt's column loop.
"""

from __future__ import annotations

import ctypes
import threading

import numpy as np

__all__ = ["available", "solve_all"]

#: CHOLMOD's constants (cholmod_core.h): the system ``A x = b``, real entries, doubles.
_CHOLMOD_A, _CHOLMOD_REAL, _CHOLMOD_DOUBLE = 0, 1, 0
#: Bytes reserved for a ``cholmod_common`` (a few KB in CHOLMOD 3-5).
_COMMON_BYTES = 1 << 16
#: cvxopt's names for CHOLMOD factors of real matrices (given by their lower or upper
#: triangle); "Z" ones are complex.
_REAL_FACTORS = (b"CHOLMOD FACTOR D L", b"CHOLMOD FACTOR D U")


class _Dense(ctypes.Structure):
    """``cholmod_dense`` (cholmod_core.h, unchanged from CHOLMOD 1 to 5)."""

    _fields_ = [("nrow", ctypes.c_size_t), ("ncol", ctypes.c_size_t),
                ("nzmax", ctypes.c_size_t), ("d", ctypes.c_size_t),
                ("x", ctypes.c_void_p), ("z", ctypes.c_void_p),
                ("xtype", ctypes.c_int), ("dtype", ctypes.c_int)]


class _Library:
    """The CHOLMOD functions and the one ``cholmod_common`` this process uses (a lock
    keeps calls from threads apart: the common holds CHOLMOD's workspace)."""

    def __init__(self):
        from cvxopt import cholmod

        lib = ctypes.CDLL(cholmod.__file__)
        self.solve = lib.cholmod_l_solve
        self.solve.restype = ctypes.POINTER(_Dense)
        self.solve.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(_Dense),
                               ctypes.c_void_p]
        self.free = lib.cholmod_l_free_dense
        self.free.argtypes = [ctypes.POINTER(ctypes.POINTER(_Dense)), ctypes.c_void_p]
        start = lib.cholmod_l_start
        start.argtypes = [ctypes.c_void_p]
        self.common = ctypes.create_string_buffer(_COMMON_BYTES)
        if not start(self.common):
            raise OSError("cholmod_l_start failed")
        self.lock = threading.Lock()
        name = ctypes.pythonapi.PyCapsule_GetName
        name.restype, name.argtypes = ctypes.c_char_p, [ctypes.py_object]
        pointer = ctypes.pythonapi.PyCapsule_GetPointer
        pointer.restype, pointer.argtypes = ctypes.c_void_p, [ctypes.py_object,
                                                               ctypes.c_char_p]
        self.name, self.pointer = name, pointer


_library = None
_checked = None


def _load():
    global _library
    if _library is None:
        _library = _Library()
    return _library


def available() -> bool:
    """Whether :func:`solve_all` works in this process: the library loads, and a 3 x 3
    system is solved to round-off (checked once)."""
    global _checked
    if _checked is None:
        try:
            from cvxopt import cholmod, spmatrix

            A = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.25], [0.5, 0.25, 2.0]])
            i, j = np.tril_indices(3)
            As = spmatrix(A[i, j].tolist(), i.tolist(), j.tolist(), (3, 3))
            F = cholmod.symbolic(As, uplo="L")
            cholmod.numeric(As, F)
            B = np.arange(6.0).reshape(3, 2) + 1.0
            _checked = bool(np.allclose(A @ solve_all(F, B), B, rtol=0.0, atol=1e-12))
        except Exception:  # a probe: whatever goes wrong, the column loop stays
            _checked = False
    return _checked


def solve_all(factor, b):
    """``A^-1 b`` for ``b`` of shape (n, k), all ``k`` columns in one CHOLMOD solve;
    ``factor``: cvxopt's CHOLMOD factor of the ``n x n`` real matrix ``A`` (supernodal
    ``L L^T`` as :func:`openmm_chain.factorize.cholesky` makes, or simplicial: CHOLMOD
    solves with either). Call only where :func:`available` is True."""
    lib = _load()
    if type(factor).__name__ != "PyCapsule":
        raise TypeError(f"factor: expected cvxopt's CHOLMOD factor (a PyCapsule), found "
                        f"{type(factor).__name__}")
    name = lib.name(factor)
    if name not in _REAL_FACTORS:
        raise ValueError(f"factor: expected cvxopt's CHOLMOD factor of a real matrix, "
                         f"found a capsule named {name!r}")
    B = np.asfortranarray(b, dtype=float)
    if B.ndim != 2:
        raise ValueError(f"b: expected shape (n, k), found {B.shape}")
    n, k = B.shape
    dense = _Dense(n, k, n * k, n, B.ctypes.data, None, _CHOLMOD_REAL, _CHOLMOD_DOUBLE)
    with lib.lock:
        X = lib.solve(_CHOLMOD_A, lib.pointer(factor, name), ctypes.byref(dense),
                      lib.common)
        if not X:
            raise RuntimeError(f"cholmod_l_solve: no answer for b of shape {B.shape} "
                               "(out of memory, or b does not match the factor; CHOLMOD "
                               "prints its reason on standard output)")
        try:
            x = X.contents
            values = ctypes.cast(x.x, ctypes.POINTER(ctypes.c_double))
            out = np.ctypeslib.as_array(values, shape=(x.ncol, x.d))[:, :x.nrow].T.copy()
        finally:
            lib.free(ctypes.byref(X), lib.common)
    return out
