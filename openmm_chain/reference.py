"""The NumPy/SciPy reference engine: exact equilibria, and the springs-only diagnostic.

Contract: everything here is double precision and checked to round-off; it is the ground
truth that the OpenMM engine is tested against.

* :class:`NumpyEvaluator` - energy and forces of the full model from the NumPy laws of
  :mod:`openmm_chain.potentials` (no order guard: the Newton steps keep the order).
* :func:`run_reference` - the engine: :func:`openmm_chain.newton.minimize` driven by
  :class:`NumpyEvaluator` from an ordered start. It finds the equilibrium of the full
  model (springs + repulsion) inside the ordered region, where the energy is convex and
  the minimum unique up to a translation, converged to round-off. Call it through
  :func:`openmm_chain.relax.relax` (``engine="reference"``) or
  :func:`openmm_chain.relax.exact_equilibrium`, which check it and build the state.
* :func:`linear_equilibrium` - the springs-only equilibrium with the order frozen: one
  sparse solve of ``K x = b`` (the paper's Eq. 6, with ``K = D - W`` positive
  semi-definite and ``b_i = gamma sum_j A_ij sign(x0_i - x0_j)``; the paper's B has the
  opposite sign because it writes L = A - D; at delta = 0, x = x0 solves it exactly),
  translation mode removed. It ignores the repulsion, so it may violate the order (it
  does in almost every realisation of a non-tree network at large prestrain): a
  diagnostic, computed only when asked for (``linear=True``).

BLAS runs single-threaded inside the solver (threadpoolctl, when installed).
"""

from __future__ import annotations

import contextlib
import time

import numpy as np

from .chain import recentre
from .newton import DEFAULT_MAX_ITERATIONS, BandedHessian, minimize, spring_rhs
from .observables import delta_rg2, is_ordered
from .potentials import energy_and_forces, pairs_within
from .reporters import Frame, emit
from .state import EngineResult

__all__ = ["NumpyEvaluator", "run_reference", "linear_equilibrium", "blas_one_thread"]


class NumpyEvaluator:
    """``evaluate(x) -> (energy, forces)`` of ``chain`` from the NumPy laws (kJ/mol,
    kJ/mol/nm), without the order guard. Counts its calls in :attr:`calls`;
    :meth:`pairs_at` gives the minimiser the pairs of the last evaluation."""

    def __init__(self, chain):
        self.chain = chain
        self.calls = 0
        self._last = (None, None)

    def __call__(self, x):
        self.calls += 1
        pairs = pairs_within(x, self.chain.cutoff) if self.chain.eps > 0 else None
        self._last = (x, pairs)
        return energy_and_forces(self.chain, x, guard_gap=False, pairs=pairs)

    def pairs_at(self, x):
        """The pairs within the cutoff at ``x`` if ``x`` is the state last evaluated
        (the same array object), else None."""
        last, pairs = self._last
        return pairs if last is x else None


def blas_one_thread():
    """Single-threaded BLAS for the solve (a context manager; a no-op without
    threadpoolctl). Its vectors are too short to gain from threads: on a shared 2-core
    machine a threaded OpenBLAS dot product of 2e4 doubles was measured 100x slower
    (0.4 ms vs 4 us), and OpenBLAS's threaded banded Cholesky at n = 2000, bandwidth 20
    200-400 ms against 0.3 ms on one thread."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: without it, BLAS keeps its own setting
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def linear_equilibrium(chain) -> tuple[np.ndarray, bool]:
    """Springs-only equilibrium with the order frozen (paper Eq. 6).

    Returns
    -------
    x : ndarray, shape (n,), nm
        Solution of ``K x = b``, with the centre of mass of ``x0``.
    ordered : bool
        Whether it keeps the masses in order.

    Examples
    --------
    >>> from openmm_chain.chain import Chain
    >>> chain = Chain.from_edges([0.0, 10.0], [[0, 1]], [0.1], gamma=2.0)
    >>> x, ordered = linear_equilibrium(chain)
    >>> round(float(x[1] - x[0]), 12), ordered
    (11.0, True)
    """
    with blas_one_thread():
        op = BandedHessian(chain)
        op.set_pairs(np.zeros((min(3, chain.n - 1) + 1, chain.n)))
        r = spring_rhs(chain) - op.K @ chain.x0
        dx, _ = op.pcg(r, np.zeros(chain.n), 1e-14 * np.linalg.norm(r[1:]), maxiter=5000)
    x = chain.x0 + dx
    x += chain.x0.mean() - x.mean()
    return x, is_ordered(x)


def run_reference(chain, *, tolerance=None, max_iterations=None, reporters=(), x_init=None,
                  linear: bool = False) -> EngineResult:
    """The reference engine (checked and wrapped by :func:`openmm_chain.relax.relax`).

    Parameters
    ----------
    chain : Chain
    tolerance : float, kJ/mol/nm, optional
        Nominal max |F| (see :func:`openmm_chain.newton.force_tolerance`).
    max_iterations : int, optional
        Newton steps allowed (default :data:`~openmm_chain.newton.DEFAULT_MAX_ITERATIONS`).
    reporters : sequence of Reporter
        Get the start, each Newton step (times: the step number, a placeholder) and
        progress.
    x_init : array_like, shape (n,), nm, optional
        Ordered starting positions; default ``chain.x0``.
    linear : bool
        Also solve the springs-only problem and record ``info["linear_ordered"]`` and
        ``info["linear_delta_rg2"]`` (costs ~10-20 % more).

    Raises
    ------
    ValueError
        ``x_init`` of the wrong shape or not ordered.
    """
    max_iterations = DEFAULT_MAX_ITERATIONS if max_iterations is None else max_iterations
    x = np.array(chain.x0 if x_init is None else x_init, dtype=float)
    if x.shape != (chain.n,):
        raise ValueError(f"x_init: expected shape ({chain.n},), found {x.shape}")
    if not is_ordered(x):
        raise ValueError("x_init: expected ordered positions (strictly increasing), found a swap")
    # Newton steps are taken with zero mean (translation is a null mode of H), so the
    # centre of mass stays that of x0 and the state tested for convergence is returned.
    x = recentre(x, chain.x0)
    emit(reporters, "report", Frame("start", 0.0, x.copy()))

    def callback(step, y, fmax):
        emit(reporters, "report", Frame("newton", float(step), y.copy()))
        emit(reporters, "progress", "newton", step, None, f"max|F| {fmax:.1e}")

    t0 = time.perf_counter()
    with blas_one_thread():
        result = minimize(chain, x, NumpyEvaluator(chain), tolerance=tolerance,
                          max_iterations=max_iterations,
                          callback=callback if reporters else None)
    times = {"newton": time.perf_counter() - t0}
    info = {"cg_iterations": result.cg_iterations,
            "active_set_rounds": result.active_set_rounds,
            "status": result.status, "linear_solver": "banded-pcg"}
    if linear:
        t0 = time.perf_counter()
        x_lin, lin_ordered = linear_equilibrium(chain)
        info["linear_ordered"] = lin_ordered
        info["linear_delta_rg2"] = delta_rg2(chain.x0, x_lin)
        times["linear"] = time.perf_counter() - t0
    return EngineResult(x=result.x, tolerance=result.tolerance, iterations=result.iterations,
                        method="newton", status=result.status, message=result.message,
                        cg_iterations=result.cg_iterations, stage_times=times, info=info)
