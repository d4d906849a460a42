"""Gap-bounded damped Newton: the minimiser of both engines, blind to who evaluates.

Contract: :func:`minimize` takes a chain, an ordered start and an *evaluator*
``evaluate(x) -> (energy, forces)`` (kJ/mol, kJ/mol/nm; NumPy laws in
:mod:`openmm_chain.reference`, an OpenMM Context in :mod:`openmm_chain.openmm_engine`)
and returns a frozen :class:`NewtonResult`. The curvature it steps with is the model's
Hessian in closed form (:class:`BandedHessian`), so the evaluator only has to give
energies and forces, as jax-md's ``fire_descent(energy_or_force, ...)`` only needs a
function. Its stopping rule is :func:`force_tolerance`, one rule for every engine.

Linear algebra: the Hessian ``H = K + R`` (K: springs, R: repulsion curvature of contact
pairs) is a weighted graph Laplacian. Random long-range links make sparse direct
factorisations fill in (splu at N = 2000 already takes ~0.1 s and 6e5 nonzeros), so each
Newton system is solved by conjugate gradients preconditioned with the *banded part* of H:
all links and contacts between masses less than ``bw`` places apart, plus the full
diagonal (so the long links enter as their degree). The band is factorised exactly by
banded Cholesky in O(n bw^2). In 1D every contact is band-local (and so is every gap-bound
penalty of the step rule), and the long links of random networks form an expander whose
Laplacian is spectrally close to its degree matrix, so this preconditioner is good for
every topology studied here (5-30 CG iterations per solve). One mass is pinned during the
solve (the energy is translation invariant) and each step is shifted to zero mean, so the
centre of mass stays that of the start (equal masses and pairwise forces conserve it).

The step rule (:func:`gap_bounded_step`): far from the solution the plain Newton step
would swap masses, and a global step cut to keep the order would be set by the single
worst gap (steps of ~1e-3, hundreds of Newton steps at N = 2e4). Instead each step
minimises the quadratic model subject to a lower bound on every gap,
``g_i + (d_i+1 - d_i) >= min(g_i / 2, g_c)`` (``g_c``:
:func:`~openmm_chain.potentials.contact_gap`): pairs that the model drives into contact
land near contact together, all in one step, and no gap more than halves once in
contact, so the order is kept by construction. 10-35 steps from ``x0`` for every network
studied, N = 500 to 1e5.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from .potentials import contact_gap, force_scale, pairs_within, repulsion_curvature

__all__ = [
    "NewtonResult",
    "BandedHessian",
    "minimize",
    "gap_bounded_step",
    "force_tolerance",
    "tolerance_cap",
    "spring_laplacian",
    "spring_rhs",
    "hessian",
    "contact_weights",
    "DEFAULT_RTOL",
    "DEFAULT_MAX_ITERATIONS",
    "MAX_RTOL",
]

_EPS = np.finfo(float).eps
#: Default force tolerance of every engine, in units of the force scale gamma <degree>
#: (:func:`~openmm_chain.potentials.force_scale`): 1e-10, i.e. 6e-10 kJ/mol/nm for the
#: paper's networks (mean degree 6, gamma 1).
DEFAULT_RTOL = 1.0e-10
#: Default Newton steps allowed (10-35 are needed for every network studied).
DEFAULT_MAX_ITERATIONS = 200
#: Largest tolerance the round-off rule of :func:`force_tolerance` may set, in units of
#: the force scale gamma <degree>, per precision of the force kernels: a state whose
#: forces exceed this is never converged, however large the round-off floor at it (a pair
#: 1e-12 nm apart has a floor of ~1e36 kJ/mol/nm). The largest floors measured at a valid
#: equilibrium in double precision are ~2e-8 of the force scale (N = 2e4, stiff contacts
#: at |x| ~ 1e5 nm: 9.5e-8 kJ/mol/nm); float32 force kernels (CUDA/OpenCL "mixed") sit
#: ~5e8 times higher. The repulsion's own scale eps / rc^3 is no bound: at equilibrium
#: contact forces balance spring tensions, and a tiny cutoff makes eps / rc^3 huge (1e9
#: kJ/mol/nm at rc = 1e-3 nm, which would let a state with forces of 1e3 pass).
MAX_RTOL = {"double": 1.0e-6, "mixed": 1.0e-2}
#: Fraction of a gap that one Newton step may close when there is no repulsion (eps = 0).
_TAU = 0.9


# ------------------------------------------------------------------------ linear algebra


def _laplacian(n, i, j, w) -> sp.csr_matrix:
    rows = np.concatenate([i, j, i, j])
    cols = np.concatenate([j, i, i, j])
    vals = np.concatenate([-w, -w, w, w])
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))


def spring_laplacian(chain) -> sp.csr_matrix:
    """``K = D - W`` with ``W_ij = k_ij`` (sum over parallel springs), shape (n, n),
    kJ/mol/nm^2."""
    return _laplacian(chain.n, chain.edges[:, 0], chain.edges[:, 1], chain.stiffness)


def spring_rhs(chain) -> np.ndarray:
    """``b_i = gamma sum_j A_ij sign(x0_i - x0_j)`` (kJ/mol/nm): each spring pulls its
    right end by ``+k l0hat = +gamma`` and its left end by ``-gamma`` (K x = b at the
    springs-only equilibrium)."""
    i, j = chain.edges[:, 0], chain.edges[:, 1]
    kl = chain.stiffness * chain.rest_length
    return np.bincount(j, kl, minlength=chain.n) - np.bincount(i, kl, minlength=chain.n)


def hessian(chain, x, pairs=None) -> sp.csr_matrix:
    """Hessian of the total energy at an ordered state ``x``: ``K + R`` (kJ/mol/nm^2).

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


def contact_weights(chain, x, min_bw: int = 3, pairs=None):
    """Repulsion curvatures of the pairs within the cutoff at the ordered state ``x``, as
    band rows ``W`` (see :class:`BandedHessian`), and the bandwidth ``bw`` of ``W``.
    ``pairs``: those pairs if already known (:func:`~openmm_chain.potentials.pairs_within`)."""
    n = chain.n
    if chain.eps > 0:
        # i < j, so j - i is the offset in order
        pi, pj = pairs_within(x, chain.cutoff) if pairs is None else pairs
    else:
        pi = pj = np.empty(0, dtype=np.int64)
    off = pj - pi
    bw = min(max(min_bw, int(off.max()) if off.size else 1), n - 1)
    W = np.zeros((bw + 1, n))
    if pi.size:
        W[bw - off, pj] = repulsion_curvature(x[pj] - x[pi], chain.eps, chain.cutoff)
    return W, bw


class BandedHessian:
    """``H = K + W`` of one chain, applied and band-factorised without a sparse assembly
    per Newton step.

    ``K`` (springs) is constant in the ordered region: it is built once as CSR (for
    products) and its band is cached per bandwidth. ``W`` holds the pair weights that
    change every step (repulsion curvatures of the pairs within the cutoff and the
    gap-bound penalties of the step rule) as dense rows by offset, in LAPACK's upper
    banded layout: ``W[bw - o, j]`` is the weight of the pair ``(j - o, j)``. In an
    ordered 1D state every pair within the cutoff is band-local, so ``W`` enters the band
    preconditioner exactly and only the long springs are left to CG.

    Raises :class:`numpy.linalg.LinAlgError` from :meth:`set_pairs` when the band is not
    positive definite in floating point (contact curvatures ~1e12 times the springs'):
    :func:`minimize` reports that as a numerical failure.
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
        rows = W[:bw].any(axis=1)  # row bw - o holds offset o
        self.offsets = [o for o in range(1, bw + 1) if rows[bw - o]]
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
        self._buf = np.empty(n)

    def matvec(self, p: np.ndarray) -> np.ndarray:
        """``H p``. The band part works in place in one buffer (no temporaries: at
        N = 1e5 it was ~3/4 of a product)."""
        out = self.K @ p
        bw = self.W.shape[0] - 1
        n = self.n
        for o in self.offsets:
            t = self._buf[:n - o]
            np.subtract(p[o:], p[:-o], out=t)
            np.multiply(self.W[bw - o, o:], t, out=t)
            out[o:] += t
            out[:-o] -= t
        return out

    def floor(self, x: np.ndarray) -> np.ndarray:
        """``sum_j |H_ij| (|x_i| + |x_j|)`` per mass: the round-off scale of its force
        divided by the unit round-off (a pair coordinate ``x_j - x_i`` is known to
        ``u |x|``, and ``|H_ij|`` turns that into a force)."""
        ax = np.abs(x)
        out = self.absK @ ax + self.Kdiag * ax
        bw = self.W.shape[0] - 1
        n = self.n
        for o in self.offsets:
            t = self._buf[:n - o]
            np.add(ax[o:], ax[:-o], out=t)
            np.multiply(self.W[bw - o, o:], t, out=t)
            out[o:] += t
            out[:-o] += t
        return out

    def pcg(self, rhs, d0, atol, maxiter=500):
        """CG on ``H d = rhs`` with ``d[0] = 0`` (mass 0 pinned), started from ``d0``,
        preconditioned by the band; stops when ``|residual|_2 <= atol``. Returns the
        solution and the iterations taken."""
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


# ------------------------------------------------------------------------- stopping rule


def tolerance_cap(chain, precision: str = "double") -> float:
    """The largest tolerance the round-off rule may set (kJ/mol/nm):
    ``MAX_RTOL[precision] * gamma <degree>``."""
    return MAX_RTOL[precision] * force_scale(chain)


def force_tolerance(chain, floor: float, tolerance=None, precision: str = "double") -> float:
    """The stopping rule of every engine, in kJ/mol/nm.

    ``max(nominal, min(8 floor, cap))``: ``nominal`` is ``tolerance`` (default
    :data:`DEFAULT_RTOL` ``* gamma <degree>``), ``floor`` the largest round-off of a force
    at the state (``u max_i sum_j |H_ij| (|x_i| + |x_j|)``, see
    :meth:`BandedHessian.floor`) and ``cap`` :func:`tolerance_cap`. For the paper's
    networks up to N = 4000 the nominal tolerance decides; at N >= 2e4 with stiff contacts
    at |x| ~ 1e5 the floor can exceed it (then :func:`minimize` stops at the best state
    within it); near a pair that almost touches the floor is huge and the cap decides.
    """
    nominal = DEFAULT_RTOL * force_scale(chain) if tolerance is None else float(tolerance)
    return max(nominal, min(8.0 * floor, tolerance_cap(chain, precision)))


# --------------------------------------------------------------------------- the driver


@dataclass(frozen=True, eq=False)
class NewtonResult:
    """What :func:`minimize` returns.

    Attributes
    ----------
    x : ndarray, shape (n,), nm
        Final positions (the best state reached: the last one, or the best within the
        round-off floor).
    energy : float, kJ/mol
        Energy at ``x`` from the evaluator.
    forces : ndarray, shape (n,), kJ/mol/nm
        Forces at ``x`` from the evaluator.
    iterations : int
        Newton steps taken (to reach ``x``).
    status : str
        ``"converged"`` (max |F| <= the nominal tolerance), ``"floor"`` (stopped within
        the round-off floor, which exceeds the nominal tolerance), ``"max_iterations"``,
        ``"nan"`` (the evaluator gave NaN) or ``"numerical"`` (a linear solve failed in
        floating point; ``message`` says which).
    tolerance : float, kJ/mol/nm
        :func:`force_tolerance` at ``x``.
    max_force : float, kJ/mol/nm
        ``max |forces|``.
    cg_iterations, active_set_rounds, evaluations : int
        Work done: CG iterations, active-set rounds of the gap-bounded steps, evaluator
        calls.
    message : str or None
        Why it stopped, when it did not converge.
    """

    x: np.ndarray
    energy: float
    forces: np.ndarray
    iterations: int
    status: str
    tolerance: float
    max_force: float
    cg_iterations: int = 0
    active_set_rounds: int = 0
    evaluations: int = 0
    message: str | None = None

    @property
    def converged(self) -> bool:
        """``status`` is "converged" or "floor"."""
        return self.status in ("converged", "floor")


def minimize(chain, x, evaluate, *, tolerance=None, max_iterations: int = DEFAULT_MAX_ITERATIONS,
             roundoff: float = _EPS, precision: str = "double", callback=None, beta=0.5,
             kappa=1e6, max_rounds=50, inner_rtol=1e-3) -> NewtonResult:
    """Gap-bounded damped Newton from the ordered ``x`` with energies and forces from
    ``evaluate``.

    Parameters
    ----------
    chain : Chain
    x : ndarray, shape (n,), nm
        Ordered start (strictly increasing).
    evaluate : callable
        ``evaluate(x) -> (energy, forces)``: kJ/mol and an ndarray (n,) of kJ/mol/nm.
        NaN is allowed (reported as status "nan"), never for an ordered ``x`` in practice.
        An evaluator that also has ``pairs_at(x)`` (the pairs within the cutoff at the
        ``x`` it last evaluated, else None) saves the minimiser a pair search per step.
    tolerance : float, kJ/mol/nm, optional
        Nominal max |F|; default :data:`DEFAULT_RTOL` ``* gamma <degree>``. The rule held
        to is :func:`force_tolerance`.
    max_iterations : int
        Newton steps allowed.
    roundoff : float
        Unit round-off of the evaluator's forces (float64 eps; 2^-24 for float32 kernels).
    precision : {"double", "mixed"}
        Which :data:`MAX_RTOL` caps the round-off rule.
    callback : callable, optional
        ``callback(iteration, x, max_force)`` after each step (progress, frames).
    beta, kappa, max_rounds, inner_rtol
        Step-rule constants (see :func:`gap_bounded_step`).

    Returns
    -------
    NewtonResult

    Notes
    -----
    Stopping rule: ``max |F| <= tolerance``. Only where the nominal tolerance is below the
    round-off floor of :func:`force_tolerance` (stiff contacts at large |x|, N >~ 1e4)
    and a further step no longer halves the max force does it stop at the best state
    within that floor (status "floor"); the floor never counts above
    :func:`tolerance_cap`.
    """
    op = BandedHessian(chain)
    nominal = DEFAULT_RTOL * force_scale(chain) if tolerance is None else float(tolerance)
    cap = tolerance_cap(chain, precision)
    energy, forces = evaluate(x)
    evaluations, cg_total, rounds_total = 1, 0, 0
    status, message, it = "max_iterations", None, 0
    floor = float("inf")
    best = None  # (max force, x, energy, forces, step, floor) of the best state at round-off
    fmax = float("nan")
    pairs_at = getattr(evaluate, "pairs_at", lambda y: None)
    for it in range(max_iterations + 1):
        fmax = float(np.max(np.abs(forces)))
        if not (np.isfinite(energy) and np.isfinite(fmax)):
            status, message = "nan", "the evaluator gave NaN energy or forces"
            break
        try:
            W, bw = contact_weights(chain, x, pairs=pairs_at(x))
            op.set_pairs(W)
            if fmax <= nominal:
                status = "converged"
                break
            floor = 8.0 * roundoff * float(np.max(op.floor(x)))
            if fmax <= min(floor, cap):
                # Within the round-off floor: keep stepping while a step still halves the
                # max force (it often reaches the nominal tolerance), stop at the best
                # state once round-off stalls it.
                if best is not None and fmax > 0.5 * best[0]:
                    status = "floor"
                    break
                if best is None or fmax < best[0]:
                    best = (fmax, x, energy, forces, it, floor)
            if it == max_iterations:
                break
            step = gap_bounded_step(chain, op, W, bw, x, energy, forces, evaluate,
                                    beta=beta, kappa=kappa, max_rounds=max_rounds,
                                    inner_rtol=inner_rtol)
        except np.linalg.LinAlgError as exc:
            status = "numerical"
            message = (f"the banded Cholesky factorisation of the Hessian failed in floating "
                       f"point ({exc}): contact curvatures ~{float(np.max(W)):.1e} "
                       f"kJ/mol/nm^2 against springs of "
                       f"~{float(np.median(chain.stiffness)):.1e}")
            break
        cg_total += step.cg_iterations
        rounds_total += step.active_set_rounds
        evaluations += step.evaluations
        x, energy, forces = step.x, step.energy, step.forces
        if callback is not None:
            callback(it + 1, x, float(np.max(np.abs(forces))))
    if best is not None and (status not in ("converged", "floor") or best[0] < fmax):
        status = "floor"
        fmax, x, energy, forces, it, floor = best
    if fmax <= nominal:
        tol = nominal
    else:
        if not np.isfinite(floor) and status != "numerical" and np.all(np.isfinite(x)):
            op.set_pairs(contact_weights(chain, x)[0])
            floor = 8.0 * roundoff * float(np.max(op.floor(x)))
        tol = max(nominal, min(floor, cap)) if np.isfinite(floor) else nominal
    if status == "max_iterations":
        message = f"no convergence in {max_iterations} Newton steps"
    return NewtonResult(x=x, energy=float(energy), forces=forces, iterations=it,
                        status=status, tolerance=float(tol), max_force=float(fmax),
                        cg_iterations=cg_total, active_set_rounds=rounds_total,
                        evaluations=evaluations, message=message)


# ---------------------------------------------------------------------------- one step


@dataclass(frozen=True, eq=False)
class Step:
    """One gap-bounded Newton step: the new state, its step length and the work done."""

    x: np.ndarray
    energy: float
    forces: np.ndarray
    alpha: float
    cg_iterations: int
    active_set_rounds: int
    evaluations: int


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


def gap_bounded_step(chain, op, W, bw, x, energy, forces, evaluate, *, beta=0.5, kappa=1e6,
                     max_rounds=50, inner_rtol=1e-3) -> Step:
    """One damped Newton step that keeps the order.

    The direction minimises the quadratic model (Hessian ``op`` with contact weights
    ``W``, band ``bw``) with every gap bounded below by ``min(beta g, g_c)`` (a
    primal-dual active set, :func:`_bounded_direction`); it is shortened so that no gap
    falls below half its bound (the order is kept strictly), then backtracked on the
    energy of ``evaluate(x) -> (energy, forces)`` until the Armijo condition holds or the
    decrease falls below the round-off of the energy (the quadratic regime).

    ``beta``: largest fraction a gap in contact may keep per step (1/2); ``kappa``:
    penalty stiffness of a gap bound relative to the diagonal (1e6: a bound is held to
    ~1e-6 of the force over the stiffness); ``inner_rtol``: relative CG tolerance of the
    active-set solves. The linear systems are solved to the forcing term
    ``min(0.1, |F|/F_scale)`` (inexact Newton, quadratic near the end).
    """
    n = chain.n
    fmax = float(np.max(np.abs(forces)))
    fscale = force_scale(chain)
    g = np.diff(x)
    atol = min(0.1, max(fmax / fscale, 1e-14)) * np.linalg.norm(forces[1:])
    if chain.eps > 0:
        lower = np.minimum(beta * g, contact_gap(chain))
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
    return Step(x=x_new, energy=e_new, forces=f_new, alpha=alpha, cg_iterations=cg,
                active_set_rounds=rounds, evaluations=evaluations)
