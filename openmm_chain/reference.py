"""The NumPy/SciPy reference engine: exact equilibria and the paper's damped dynamics.

Contract: everything here is double precision and checked to round-off; it is the ground
truth that the OpenMM engine is tested against.

* :func:`linear_equilibrium` - the springs-only equilibrium with the order frozen: one
  sparse solve of ``K x = b`` (the paper's Eq. 6, with ``K = D - W`` the positive
  semi-definite Laplacian of the stiffnesses and ``b_i = gamma sum_j A_ij
  sign(x0_i - x0_j)``; the paper's B has the opposite sign because it writes
  ``L = A - D``; check: at delta = 0, x = x0 solves it exactly), translation mode
  removed. It ignores the repulsion, so it may violate the order.
* :func:`exact_equilibrium` - the equilibrium of the full model (springs + repulsion)
  inside the ordered region, where the energy is convex and the minimum unique up to a
  translation: damped Newton whose steps minimise the quadratic model under a lower
  bound on every gap (a primal-dual active set per step), converged to round-off.
  Far from the solution the plain Newton step would swap masses and a global step cut
  would be set by the single worst gap; the bounded step brings every pair that the model
  drives into contact to contact at once, so the step count stays ~12-25 from N = 500 to
  1e5 for every network studied (it was 50-280 and grew with N, End-Hub N = 2e4 did not
  converge in 1000 steps).
* :func:`damped_dynamics` - Eq. 1 of the paper integrated with the same scheme, in the
  same floating-point order, as the OpenMM engine's integrator.

Linear algebra: the Hessian ``H = K + R`` (R: repulsion curvature of contact pairs) is a
weighted graph Laplacian. Random long-range links make sparse direct factorisations fill
in (splu at N = 2000 already takes ~0.1 s and 6e5 nonzeros), so each Newton system is
solved by conjugate gradients preconditioned with the *banded part* of H: all links and
contacts between masses less than ``bw`` places apart, plus the full diagonal (so the
long links enter as their degree). The band is factorised exactly by banded Cholesky in
O(n bw^2). In 1D every contact is band-local (and so is every gap-bound penalty of the
step rule), and the long links of random networks form an expander whose Laplacian is
spectrally close to its degree matrix, so this preconditioner is good for every topology
studied here (5-30 CG iterations per solve). K is assembled once per solve; only the
band rows of the contacts change per step. One mass is pinned during the solve (the
energy is translation invariant) and each step is shifted to zero mean, so the centre of
mass stays that of x0 (equal masses and pairwise forces conserve it).
BLAS runs single-threaded inside the solver (threadpoolctl, when installed).
"""

from __future__ import annotations

import contextlib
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
#: Fraction of a gap that one Newton step may close when there is no repulsion (eps = 0).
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
    floor = _EPS * (absH @ ax)  # sum_j c_ij |x_j| + c_ii |x_i|
    mean_degree = 2.0 * chain.m / chain.n
    return max(rtol * chain.gamma * mean_degree, 8.0 * float(np.max(floor)))


class _Hessian:
    """``H = K + W`` of one chain, applied and band-factorised without a sparse
    assembly per Newton step.

    ``K`` (springs) is constant in the ordered region: it is built once as CSR (for
    products) and its band is cached per bandwidth. ``W`` holds the pair weights that
    change every step (repulsion curvatures of the pairs within the cutoff and the
    gap-bound penalties of the step rule) as dense rows by offset, in LAPACK's upper
    banded layout: ``W[bw - o, j]`` is the weight of the pair ``(j - o, j)``. In an
    ordered 1D state every pair within the cutoff is band-local, so ``W`` enters the
    band preconditioner exactly and only the long springs are left to CG.
    """

    def __init__(self, chain):
        n = chain.n
        self.n = n
        self.K = spring_laplacian(chain)
        self.absK = abs(self.K)
        self.Kdiag = self.K.diagonal()
        i, j = chain.edges[:, 0], chain.edges[:, 1]
        self._koff, self._kcol, self._kval = j - i, j, chain.stiffness
        self._kband = {}

    def _k_band(self, bw: int) -> np.ndarray:
        """Off-diagonal rows of K's band, shape (bw, n) (row ``bw - o``: offset o)."""
        if bw not in self._kband:
            near = self._koff <= bw
            flat = (bw - self._koff[near]) * self.n + self._kcol[near]
            kb = np.bincount(flat, -self._kval[near], minlength=bw * self.n)
            self._kband[bw] = kb.reshape(bw, self.n)
        return self._kband[bw]

    def set_pairs(self, W: np.ndarray):
        """Use the pair weights ``W`` (shape (bw + 1, n); row bw unused) from now on,
        and factorise the band of ``H[1:, 1:]`` (mass 0 pinned)."""
        bw = W.shape[0] - 1
        n = self.n
        self.W = W
        self.offsets = [o for o in range(1, bw + 1) if W[bw - o].any()]
        diag = self.Kdiag.copy()
        for o in self.offsets:
            w = W[bw - o, o:]
            diag[o:] += w
            diag[:-o] += w
        pb = min(bw, n - 2)  # offset n - 1 is the pair (0, n - 1): outside H[1:, 1:]
        ab = np.empty((pb + 1, n))
        ab[:pb] = self._k_band(pb) - W[bw - pb:bw]
        ab[pb] = diag
        self.cb = sla.cholesky_banded(ab[:, 1:], lower=False, check_finite=False)

    def matvec(self, p: np.ndarray) -> np.ndarray:
        out = self.K @ p
        bw = self.W.shape[0] - 1
        for o in self.offsets:
            t = self.W[bw - o, o:] * (p[o:] - p[:-o])
            out[o:] += t
            out[:-o] -= t
        return out

    def floor(self, x: np.ndarray) -> np.ndarray:
        """``sum_j |H_ij| (|x_i| + |x_j|)`` per mass: the round-off scale of its force
        (the same number :func:`force_tolerance` computes from an assembled H)."""
        ax = np.abs(x)
        out = self.absK @ ax + self.Kdiag * ax
        bw = self.W.shape[0] - 1
        for o in self.offsets:
            t = self.W[bw - o, o:] * (ax[o:] + ax[:-o])
            out[o:] += t
            out[:-o] += t
        return out

    def pcg(self, rhs, d0, atol, maxiter=500):
        """CG on ``H d = rhs`` with ``d[0] = 0`` (mass 0 pinned), started from ``d0``,
        preconditioned by the band; stops when ``|residual|_2 <= atol``."""
        d = d0.copy()
        d[0] = 0.0
        r = rhs - self.matvec(d)
        r[0] = 0.0
        z = np.zeros_like(r)
        z[1:] = sla.cho_solve_banded((self.cb, False), r[1:], check_finite=False)
        p = z.copy()
        rz = r @ z
        its = 0
        while its < maxiter and np.sqrt(r @ r) > atol:
            Hp = self.matvec(p)
            Hp[0] = 0.0
            alpha = rz / (p @ Hp)
            d += alpha * p
            r -= alpha * Hp
            z[1:] = sla.cho_solve_banded((self.cb, False), r[1:], check_finite=False)
            rz_new = r @ z
            p *= rz_new / rz
            p += z
            rz = rz_new
            its += 1
        return d, its


def _contact_weights(chain, x, min_bw: int = 3):
    """Repulsion curvatures of the pairs within the cutoff at the ordered state ``x``,
    as band rows ``W`` (see :class:`_Hessian`), and the bandwidth ``bw`` of ``W``."""
    n = chain.n
    if chain.eps > 0:
        pi, pj = pairs_within(x, chain.cutoff)  # i < j, so j - i is the offset in order
    else:
        pi = pj = np.empty(0, dtype=np.int64)
    off = pj - pi
    bw = min(max(min_bw, int(off.max()) if off.size else 1), n - 1)
    W = np.zeros((bw + 1, n))
    if pi.size:
        W[bw - off, pj] = repulsion_curvature(x[pj] - x[pi], chain.eps, chain.cutoff)
    return W, bw


def _contact_gap(chain) -> float:
    """Gap at which the repulsion balances 4 times the force scale gamma <degree>:
    the gap bound of the step rule (contact gaps at equilibrium are 0.3-0.45 nm for
    eps = gamma = 1; a bound a bit below them lets a pair land just inside its contact,
    from where Newton's method on the r^-3 law converges monotonically)."""
    if chain.eps <= 0:
        return 0.0
    fscale = chain.gamma * 2.0 * chain.m / chain.n
    eps, rc = chain.eps, chain.cutoff
    return min((eps / (4.0 * fscale + eps / rc**3)) ** (1.0 / 3.0), 0.5 * rc)


def _bounded_direction(op, W, bw, forces, g, lower, atol, atol_inner, kappa, max_rounds):
    """Newton direction of the quadratic model with every gap bounded below:
    ``min -F.d + d.H.d/2`` subject to ``g + diff(d) >= lower``.

    Primal-dual active set (Hintermueller, Ito & Kunisch 2002) on the bounds, each bound
    held by a one-sided penalty spring of stiffness ``kappa * (H_ii + H_i+1,i+1)`` on the
    order-adjacent pair: it lies in the band, so the preconditioner absorbs it exactly.
    The active set is only as good as the solves that choose it, so those after the
    first are tighter (``atol_inner``). Returns the direction, CG iterations and
    active-set rounds."""
    d, cg = op.pcg(forces, np.zeros_like(forces), atol)
    active = np.zeros(g.size, dtype=bool)
    rounds = 0
    while rounds < max_rounds:
        new = g + np.diff(d) < lower
        if np.array_equal(new, active):
            break
        active = new
        rounds += 1
        kap = np.where(active, kappa * (op.Kdiag[:-1] + op.Kdiag[1:]), 0.0)
        Wp = W.copy()
        Wp[bw - 1, 1:] += kap
        op.set_pairs(Wp)
        push = kap * (lower - g)  # penalty spring of rest length lower: pulls to the bound
        rhs = forces.copy()
        rhs[1:] += push
        rhs[:-1] -= push
        d, its = op.pcg(rhs, d, atol_inner)
        cg += its
    return d, cg, rounds


def _thread_limit():
    """Single-threaded BLAS for the solve: its vectors are too short to gain from
    threads, and on a shared 2-core machine a threaded OpenBLAS dot product of 2e4
    doubles was measured 100x slower (0.4 ms vs 4 us) than a single-threaded one."""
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
        Whether it keeps the masses in order (at large dmax it does not in almost
        every non-tree network: the repulsion is part of the answer).
    """
    with _thread_limit():
        op = _Hessian(chain)
        op.set_pairs(np.zeros((min(3, chain.n - 1) + 1, chain.n)))
        r = spring_rhs(chain) - op.K @ chain.x0
        dx, _ = op.pcg(r, np.zeros(chain.n), 1e-14 * np.linalg.norm(r[1:]), maxiter=5000)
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
        (whether the springs-only solution kept the order), ``cg_iterations``,
        ``linear_delta_rg2``, ``active_set_rounds`` (inner rounds of the gap-bounded
        steps) and ``linear_solver`` (``"banded-pcg"``).

    Notes
    -----
    Damped Newton on the convex energy of the ordered region. The quadratic model has no
    curvature for pairs beyond the cutoff, so far from the solution its minimiser swaps
    masses; a global step length cut to keep the order is then set by the single worst
    gap (steps of ~1e-3, hundreds of Newton steps at N = 2e4). Instead each step
    minimises the model subject to a lower bound on every gap,
    ``g_i + (d_i+1 - d_i) >= min(g_i / 2, g_c)`` (:func:`_contact_gap`): pairs that the
    model drives into contact land near contact together, all in one step, and no gap
    more than halves once in contact. From ``x0`` the first step is the springs-only
    problem with hard contacts. The bounded model is solved by a primal-dual active set
    (:func:`_bounded_direction`), the linear systems by CG preconditioned with the band
    of H (forcing term min(0.1, |F|/F_scale)). The step is then backtracked until the
    Armijo condition holds; near the solution the decrease falls below the round-off of
    the energy and full steps are taken (Newton's quadratic regime).

    Stopping rule: ``max |F| <= rtol * gamma * <degree>`` (the nominal tolerance,
    reported as ``force_tolerance``). Only where that is below the round-off floor of
    :func:`force_tolerance` (stiff contacts at large |x|, N >~ 1e4) and a further step
    no longer halves the max force does the solver stop at the best state within that
    floor, and then reports the floor-based tolerance.
    """
    t0 = time.perf_counter()
    rtol = check_float("rtol", rtol, low=0.0, low_open=True)
    max_iter = check_int("max_iter", max_iter, minimum=1)
    x = np.array(chain.x0 if x_init is None else x_init, dtype=float)
    if x.shape != (chain.n,):
        raise ValueError(f"x_init: expected shape ({chain.n},), found {x.shape}")
    if not is_ordered(x):
        raise ValueError("x_init: expected ordered positions (strictly increasing), found a swap")
    # Newton steps are taken with zero mean (translation is a null mode of H), so the
    # centre of mass stays that of x0 and the state tested for convergence is returned.
    x += chain.x0.mean() - x.mean()
    with _thread_limit():
        x, iterations, converged, cg_total, rounds = _newton(chain, x, rtol, max_iter)
        x_lin, lin_ordered = linear_equilibrium(chain)
    energy, forces = energy_and_forces(chain, x, guard_gap=False)
    fmax = float(np.max(np.abs(forces)))
    nominal = rtol * chain.gamma * 2.0 * chain.m / chain.n
    # the tolerance held to: the nominal one where it was reached, else the round-off floor
    tol = nominal if fmax <= nominal else force_tolerance(chain, x, hessian(chain, x), rtol)
    ordered = is_ordered(x)
    converged = converged and ordered and fmax <= tol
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
            "active_set_rounds": rounds,
            "linear_solver": "banded-pcg",
        },
    )
    if raise_on_failure and not converged:
        if not ordered:
            raise OrderingError(
                "exact_equilibrium lost the ordering; this is a bug, please report")
        raise ConvergenceError(
            f"exact_equilibrium: max force {fmax:.3e} > tolerance {tol:.3e} after "
            f"{iterations} Newton steps; try max_iter={2 * max_iter} or a larger rtol")
    return state


def _newton(chain, x, rtol, max_iter, *, beta=0.5, kappa=1e6, max_rounds=50, inner_rtol=1e-3,
            trace=None):
    """The Newton iteration of :func:`exact_equilibrium` from the ordered ``x``.

    Returns ``x, steps, converged, cg_iterations, active_set_rounds``. ``beta``: largest
    fraction a gap in contact may keep per step (1/2); ``kappa``: penalty stiffness of a
    gap bound relative to the diagonal (1e6: a bound is held to ~1e-6 of the force over
    the stiffness); ``inner_rtol``: relative CG tolerance of the active-set solves;
    ``trace``: a list that receives (step, energy, max force, alpha)."""
    op = _Hessian(chain)
    fscale = chain.gamma * 2.0 * chain.m / chain.n

    def evaluate(y):
        return energy_and_forces(chain, y, guard_gap=False)

    energy, forces = evaluate(x)
    cg_total = rounds_total = 0
    converged = False
    it = 0
    nominal = rtol * fscale
    best = None  # (max force, x, energy, forces, step) of the best state at round-off
    for it in range(max_iter + 1):
        W, bw = _contact_weights(chain, x)
        op.set_pairs(W)
        fmax = float(np.max(np.abs(forces)))
        if fmax <= nominal:
            converged = True
            break
        if fmax <= 8.0 * _EPS * float(np.max(op.floor(x))):
            # Within the round-off floor of force_tolerance: keep stepping while a step
            # still halves the max force (it often reaches the nominal tolerance), stop
            # at the best state once round-off stalls it.
            if best is not None and fmax > 0.5 * best[0]:
                converged = True
                break
            if best is None or fmax < best[0]:
                best = (fmax, x, energy, forces, it)
        if it == max_iter:
            break
        x_new, e_new, f_new, alpha, cg, rounds, _ = gap_bounded_step(
            chain, op, W, bw, x, energy, forces, evaluate, beta=beta, kappa=kappa,
            max_rounds=max_rounds, inner_rtol=inner_rtol)
        cg_total += cg
        rounds_total += rounds
        if trace is not None:
            trace.append((it, energy, fmax, alpha, cg, rounds))
        x, energy, forces = x_new, e_new, f_new
    if best is not None and (not converged or best[0] < fmax):
        converged = True
        _, x, energy, forces, it = best
    return x, it, converged, cg_total, rounds_total


def gap_bounded_step(chain, op, W, bw, x, energy, forces, evaluate, *, beta=0.5, kappa=1e6,
                     max_rounds=50, inner_rtol=1e-3):
    """One damped Newton step that keeps the order: the step rule of both engines.

    The direction minimises the quadratic model (Hessian ``op`` with contact weights
    ``W``, band ``bw``) with every gap bounded below by ``min(beta g, g_c)`` (a
    primal-dual active set, :func:`_bounded_direction`); it is shortened so that no gap
    falls below half its bound (the order is kept strictly), then backtracked on the
    energy of ``evaluate(x) -> (energy, forces)`` until the Armijo condition holds or the
    decrease falls below the round-off of the energy (the quadratic regime). The engines
    differ only in ``evaluate``: NumPy laws here, OpenMM in :mod:`openmm_chain.relax`.

    Returns
    -------
    x_new, energy_new, forces_new, alpha, cg_iterations, active_set_rounds, evaluations
    """
    n = chain.n
    fmax = float(np.max(np.abs(forces)))
    fscale = chain.gamma * 2.0 * chain.m / n
    g = np.diff(x)
    # inexact Newton: forcing term min(0.1, |F|/F_scale) (quadratic near the end)
    atol = min(0.1, max(fmax / fscale, 1e-14)) * np.linalg.norm(forces[1:])
    if chain.eps > 0:
        lower = np.minimum(beta * g, _contact_gap(chain))
        d, cg, rounds = _bounded_direction(
            op, W, bw, forces, g, lower, atol,
            min(atol, inner_rtol * np.linalg.norm(forces[1:])), kappa, max_rounds)
        # safety net for an inexact inner solve: no gap below half its bound
        floor_gap = 0.5 * lower
    else:
        d, cg = op.pcg(forces, np.zeros(n), atol)
        rounds = 0
        floor_gap = (1.0 - _TAU) * g
    d -= d.mean()
    dg = np.diff(d)
    closing = g + dg < floor_gap
    alpha = 1.0
    if np.any(closing):
        alpha = min(1.0, float(np.min((g[closing] - floor_gap[closing]) / -dg[closing])))
    slope = float(forces @ d)  # = -dE/dalpha at alpha = 0, > 0 for a descent step
    evaluations = 0
    while True:
        x_new = x + alpha * d
        e_new, f_new = evaluate(x_new)
        evaluations += 1
        if e_new <= energy - 1e-4 * alpha * slope:
            break
        if alpha * slope < 64 * _EPS * max(abs(energy), 1.0) or not np.isfinite(e_new):
            break  # decrease below round-off of E: accept (or report NaN next step)
        alpha *= 0.5
    return x_new, e_new, f_new, alpha, cg, rounds, evaluations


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
        if not np.all(np.isfinite(x)):
            raise ConvergenceError(
                f"damped_dynamics: positions became NaN/infinite at step {step}; dt={dt:g} is "
                "too large for the collisions of this chain (try dt=0.01 or smaller)")
        if report_interval and step % report_interval == 0:
            frames.append(x.copy())
    frames = np.array(frames) if frames else np.empty((0, x.size))
    return x, v, frames
