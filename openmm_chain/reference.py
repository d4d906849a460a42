"""The NumPy/SciPy reference engine: exact equilibria and the paper's damped dynamics.

Contract: everything here is double precision and checked to round-off; it is the ground
truth that the OpenMM engine is tested against.

* :func:`linear_equilibrium` - the springs-only equilibrium with the order frozen: one
  sparse solve of ``K x = b`` (the paper's Eq. 6, with the sign convention of FINDINGS:
  ``K = D - W`` positive semi-definite, ``b_i = gamma sum_j A_ij sign(x0_i - x0_j)``),
  translation mode removed. It ignores the repulsion, so it may violate the order.
* :func:`exact_equilibrium` - the equilibrium of the full model (springs + repulsion)
  inside the ordered region, where the energy is convex and the minimum unique up to a
  translation: damped Newton with an order-keeping step rule, converged to round-off.
* :func:`damped_dynamics` - Eq. 1 of the paper integrated with the same scheme, in the
  same floating-point order, as the OpenMM engine's integrator.

Linear algebra: the Hessian ``H = K + R`` (R: repulsion curvature of contact pairs) is a
weighted graph Laplacian. Random long-range links make sparse direct factorisations fill
in (splu at N = 2000 already takes ~0.1 s and 6e5 nonzeros), so each Newton system is
solved by conjugate gradients preconditioned with the *banded part* of H: all links and
contacts between masses less than ``bw`` places apart, plus the full diagonal (so the
long links enter as their degree). The band is factorised exactly by banded Cholesky in
O(n bw^2). In 1D every contact is band-local, and the long links of random networks form
an expander whose Laplacian is spectrally close to its degree matrix, so this
preconditioner is good for every topology studied here (10-60 CG iterations).
One mass is pinned during the solve (the energy is translation invariant); the centre of
mass is restored afterwards (equal masses and pairwise forces conserve it).
"""

from __future__ import annotations

import time

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from ._validate import check_float, check_int
from .errors import ConvergenceError, OrderingError
from .observables import delta_rg2, is_ordered, min_gap
from .potentials import (
    energy_and_forces,
    pairs_within,
    repulsion_curvature,
)
from .state import RelaxedState

__all__ = [
    "spring_laplacian",
    "spring_rhs",
    "hessian",
    "linear_equilibrium",
    "exact_equilibrium",
    "damped_dynamics",
    "force_tolerance",
]

_EPS = np.finfo(float).eps
#: Relative force tolerance of the exact solver, in units of gamma * mean degree.
DEFAULT_RTOL = 1.0e-10
#: Fraction of a gap that one Newton step may close (keeps the order strictly).
_TAU = 0.9


def spring_laplacian(chain) -> sp.csr_matrix:
    """``K = D - W`` with ``W_ij = k_ij`` (sum over parallel springs), shape (n, n)."""
    return _laplacian(chain.n, chain.edges[:, 0], chain.edges[:, 1], chain.stiffness)


def _laplacian(n, i, j, w) -> sp.csr_matrix:
    rows = np.concatenate([i, j, i, j])
    cols = np.concatenate([j, i, i, j])
    vals = np.concatenate([-w, -w, w, w])
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))


def spring_rhs(chain) -> np.ndarray:
    """``b_i = gamma sum_j A_ij sign(x0_i - x0_j)``: each spring pulls its right end by
    ``+k l0hat = +gamma`` and its left end by ``-gamma`` (K x = b at equilibrium)."""
    i, j = chain.edges[:, 0], chain.edges[:, 1]
    kl = chain.stiffness * chain.rest_length
    return np.bincount(j, kl, minlength=chain.n) - np.bincount(i, kl, minlength=chain.n)


def hessian(chain, x, pairs=None) -> sp.csr_matrix:
    """Hessian of the total energy at an ordered state ``x``: ``K + R``.

    ``R`` is the Laplacian of the repulsion curvatures ``3 eps / r^4`` of the pairs closer
    than the cutoff (``pairs``, from :func:`~openmm_chain.potentials.pairs_within`).
    """
    i, j = chain.edges[:, 0], chain.edges[:, 1]
    w = chain.stiffness
    if chain.eps > 0:
        pi, pj = pairs_within(x, chain.cutoff) if pairs is None else pairs
        if pi.size:
            c = repulsion_curvature(x[pj] - x[pi], chain.eps, chain.cutoff)
            i, j, w = np.concatenate([i, pi]), np.concatenate([j, pj]), np.concatenate([w, c])
    return _laplacian(chain.n, i, j, w)


def force_tolerance(chain, x, H, rtol=DEFAULT_RTOL) -> float:
    """The exact solver's stopping rule, in kJ/mol/nm.

    ``max(rtol * gamma * <degree>, 8 * floor)``, where ``floor`` is the largest round-off
    of a force at ``x``: a pair coordinate ``x_j - x_i`` is known to ``eps |x|``, so mass
    i's force is uncertain by ``eps sum_j c_ij (|x_i| + |x_j|)`` (c: pair stiffness).
    For the paper's networks up to N = 4000 the first term decides (1e-10 of the force
    scale); at N >= 2e4 with stiff contacts at |x| ~ 1e5 the floor can exceed it.
    """
    absH = abs(H)
    ax = np.abs(x)
    diag = H.diagonal()
    floor = _EPS * ((absH @ ax) - diag * ax + diag * ax)  # sum_j c_ij |x_j| + c_ii |x_i|
    mean_degree = 2.0 * chain.m / chain.n
    return max(rtol * chain.gamma * mean_degree, 8.0 * float(np.max(floor)))


class _BandedPCG:
    """CG on ``H[1:, 1:] y = r[1:]`` (mass 0 pinned), preconditioned by the band of H."""

    def __init__(self, H: sp.csr_matrix, bw: int):
        Hr = H[1:, 1:].tocsr()
        self.H = Hr
        coo = Hr.tocoo()
        keep = (coo.col >= coo.row) & (coo.col - coo.row <= bw)
        ab = np.zeros((bw + 1, Hr.shape[0]))
        # upper banded storage: ab[bw + i - j, j] = H[i, j] for i <= j <= i + bw
        np.add.at(ab, (bw + coo.row[keep] - coo.col[keep], coo.col[keep]), coo.data[keep])
        self.cb = sla.cholesky_banded(ab, lower=False, check_finite=False)

    def solve(self, rhs: np.ndarray, rtol: float, maxiter: int = 500):
        b = rhs[1:]
        y = np.zeros_like(b)
        r = b.copy()
        z = sla.cho_solve_banded((self.cb, False), r, check_finite=False)
        p = z.copy()
        rz = r @ z
        bnorm = np.linalg.norm(b)
        its = 0
        while its < maxiter and np.linalg.norm(r) > rtol * bnorm:
            Hp = self.H @ p
            alpha = rz / (p @ Hp)
            y += alpha * p
            r -= alpha * Hp
            z = sla.cho_solve_banded((self.cb, False), r, check_finite=False)
            rz_new = r @ z
            p = z + (rz_new / rz) * p
            rz = rz_new
            its += 1
        return np.concatenate([[0.0], y]), its


def _bandwidth(chain, pairs, base: int = 3) -> int:
    """Band of the preconditioner: local links (offset <= base, e.g. the ring lattice's
    k/2 = 3) and every contact pair; capped at n - 2."""
    offsets = [base]
    if pairs[0].size:
        offsets.append(int(np.max(pairs[1] - pairs[0])))
    return max(1, min(max(offsets), chain.n - 2))


def linear_equilibrium(chain) -> tuple[np.ndarray, bool]:
    """Springs-only equilibrium with the order frozen (paper Eq. 6).

    Returns
    -------
    x : ndarray, shape (n,), nm
        Solution of ``K x = b``, with the centre of mass of ``x0``.
    ordered : bool
        Whether it keeps the masses in order (it often does not, FINDINGS.md).
    """
    K = spring_laplacian(chain)
    b = spring_rhs(chain)
    solver = _BandedPCG(K, _bandwidth(chain, (np.empty(0), np.empty(0))))
    dx, _ = solver.solve(b - K @ chain.x0, rtol=1e-14, maxiter=5000)
    x = chain.x0 + dx
    x += chain.x0.mean() - x.mean()
    return x, is_ordered(x)


def exact_equilibrium(
    chain,
    *,
    x_init=None,
    rtol: float = DEFAULT_RTOL,
    max_iter: int = 200,
    raise_on_failure: bool = False,
) -> RelaxedState:
    """Exact ordered equilibrium of springs + repulsion (the ground truth).

    Parameters
    ----------
    chain : Chain
    x_init : array_like, shape (n,), optional
        Ordered starting positions; default ``chain.x0``.
    rtol : float
        Force tolerance in units of ``gamma * <degree>`` (see :func:`force_tolerance`).
    max_iter : int
        Newton steps allowed.
    raise_on_failure : bool
        Raise :class:`ConvergenceError` instead of returning ``converged=False``.

    Returns
    -------
    RelaxedState
        ``engine="reference"``, ``method="newton"``; ``info`` has ``linear_ordered``
        (whether the springs-only solution kept the order), ``cg_iterations`` and
        ``linear_delta_rg2``.

    Notes
    -----
    Damped Newton on the convex energy of the ordered region. Each step solves
    ``H d = F`` (inexactly while far from the solution: CG tolerance min(0.1, |F|/F_scale)),
    is shortened so that no gap closes by more than 90 % (the order is kept strictly),
    then backtracked until the Armijo condition holds. Near the solution the decrease
    falls below the round-off of the energy; there full steps are taken, which is the
    quadratic-convergence region of Newton's method.
    """
    t0 = time.perf_counter()
    rtol = check_float("rtol", rtol, low=0.0, low_open=True)
    max_iter = check_int("max_iter", max_iter, minimum=1)
    x = np.array(chain.x0 if x_init is None else x_init, dtype=float)
    if x.shape != (chain.n,):
        raise ValueError(f"x_init: expected shape ({chain.n},), found {x.shape}")
    if not is_ordered(x):
        raise ValueError("x_init: expected ordered positions (strictly increasing), found a swap")
    com = chain.x0.mean()
    fscale = chain.gamma * 2.0 * chain.m / chain.n
    energy, forces = energy_and_forces(chain, x, guard_gap=False)
    cg_total = 0
    converged = False
    tol = np.inf
    iterations = 0
    for iterations in range(max_iter + 1):
        pairs = pairs_within(x, chain.cutoff) if chain.eps > 0 else (np.empty(0, int),) * 2
        H = hessian(chain, x, pairs)
        tol = force_tolerance(chain, x, H, rtol)
        fmax = float(np.max(np.abs(forces)))
        if fmax <= tol:
            converged = True
            break
        if iterations == max_iter:
            break
        solver = _BandedPCG(H, _bandwidth(chain, pairs))
        d, its = solver.solve(forces, rtol=min(0.1, max(fmax / fscale, 1e-14)))
        cg_total += its
        dg = np.diff(d)
        closing = dg < 0
        alpha = 1.0
        if np.any(closing):
            alpha = min(1.0, _TAU * float(np.min(np.diff(x)[closing] / -dg[closing])))
        slope = float(forces @ d)  # = -dE/dalpha at alpha = 0, > 0 for a descent step
        while True:
            x_new = x + alpha * d
            e_new, f_new = energy_and_forces(chain, x_new, guard_gap=False)
            if e_new <= energy - 1e-4 * alpha * slope:
                break
            if alpha * slope < 64 * _EPS * max(abs(energy), 1.0):
                break  # decrease below round-off of E: accept (quadratic regime)
            alpha *= 0.5
        x, energy, forces = x_new, e_new, f_new
    x += com - x.mean()
    energy, forces = energy_and_forces(chain, x, guard_gap=False)
    fmax = float(np.max(np.abs(forces)))
    ordered = is_ordered(x)
    converged = converged and ordered
    x_lin, lin_ordered = linear_equilibrium(chain)
    state = RelaxedState(
        x=x,
        energy=energy,
        max_force=fmax,
        force_tolerance=tol,
        iterations=iterations,
        converged=converged,
        ordered=ordered,
        min_gap=min_gap(x),
        delta_rg2=delta_rg2(chain.x0, x),
        engine="reference",
        method="newton",
        wall_time=time.perf_counter() - t0,
        contacts=int(pairs_within(x, chain.cutoff)[0].size) if chain.eps > 0 else 0,
        info={
            "cg_iterations": cg_total,
            "linear_ordered": lin_ordered,
            "linear_delta_rg2": delta_rg2(chain.x0, x_lin),
        },
    )
    if raise_on_failure and not converged:
        if not ordered:
            raise OrderingError("exact_equilibrium lost the ordering; this is a bug, please report")
        raise ConvergenceError(
            f"exact_equilibrium: max force {fmax:.3e} > tolerance {tol:.3e} after "
            f"{iterations} Newton steps; try max_iter={2 * max_iter} or a larger rtol")
    return state


def damped_dynamics(
    chain,
    x,
    v=None,
    *,
    steps: int,
    dt: float,
    eta: float,
    masses=1.0,
    guard_gap=None,
    report_interval: int = 0,
):
    """Integrate the paper's Eq. 1, ``m x'' = F(x) - m eta x'``, in NumPy.

    The scheme is the one of the OpenMM engine's ``DampedIntegrator`` (a "middle"
    scheme: LangevinMiddleIntegrator at zero temperature), per step::

        v <- v + dt F(x) / m
        x <- x + dt/2 v
        v <- exp(-eta dt) v
        x <- x + dt/2 v

    Parameters
    ----------
    chain : Chain
    x : ndarray, shape (n,)
        Start positions; ``v`` start velocities (default 0).
    steps : int
    dt : float, ps
    eta : float, 1/ps
        Viscosity per unit mass (the paper's eta for unit masses).
    masses : float or ndarray
    guard_gap : float, None or False
        Order guard as in :func:`~openmm_chain.potentials.energy_and_forces`.
    report_interval : int
        If > 0, also return the positions every ``report_interval`` steps.

    Returns
    -------
    x, v : ndarray, shape (n,)
    frames : ndarray, shape (steps // report_interval, n)
        Positions after steps ``report_interval, 2 report_interval, ...`` (empty if 0).
    """
    steps = check_int("steps", steps, minimum=0)
    dt = check_float("dt", dt, low=0.0, low_open=True)
    eta = check_float("eta", eta, low=0.0)
    x = np.array(x, dtype=float)
    v = np.zeros_like(x) if v is None else np.array(v, dtype=float)
    a = np.exp(-eta * dt)
    frames = []
    for step in range(1, steps + 1):
        _, f = energy_and_forces(chain, x, guard_gap=guard_gap)
        v = v + dt * f / masses
        x = x + 0.5 * dt * v
        v = a * v
        x = x + 0.5 * dt * v
        if report_interval and step % report_interval == 0:
            frames.append(x.copy())
    frames = np.array(frames) if frames else np.empty((0, x.size))
    return x, v, frames
