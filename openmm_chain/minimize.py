"""A globally convergent minimiser for 2D/3D networks, blind to who evaluates.

Contract: :func:`minimize` takes starting positions, a function ``evaluate(x) ->
(energy, forces)`` and a function ``hessian(x) -> sparse matrix`` (the NumPy Hessian of
:mod:`openmm_chain.potentials` for either engine) and returns a frozen
:class:`MinimizeResult`. It does not know whether NumPy or OpenMM computes the energy and
forces (jax-md's ``fire_descent(energy_or_force, shift_fn)`` is the model): the reference
engine passes NumPy, the OpenMM engine passes an OpenMM Context.

Method (Levenberg-Marquardt / trust-region Newton on the exact sparse Hessian):

* each step solves ``(H + mu I) p = F`` by a sparse Cholesky factorisation
  (:func:`openmm_chain.factorize.cholesky`, CHOLMOD in METIS's nested-dissection
  order); ``mu`` is raised until ``H + mu I`` is positive definite (until the
  factorisation succeeds), so ``p`` is a descent direction even where ``H`` is
  indefinite (near a saddle) or singular (rigid-body and floppy modes);
* no two coupled masses change their separation by more than ``max_step`` in one step
  (the repulsion is short-ranged: a long step could jump a mass through another, which
  no physical relaxation does);
* a step is accepted when the energy falls by at least a tenth of the quadratic model's
  prediction (or, at round-off level, when the forces fall); ``mu`` shrinks after a good
  step and grows after a rejected one (the trust-region ratio test);
* the centre of mass is held fixed (forces sum to zero, so steps keep it up to round-off;
  it is reset after each step), and ``mu >= mu_floor > 0`` regularises the
  d(d+1)/2 rigid-body zero modes and any floppy ones.

Why this and not L-BFGS first (measured, see docs/benchmarks_nd.md): with the exact
Hessian at hand, Newton needs tens of steps where L-BFGS needs thousands near the onset
of contraction (soft modes); one sparse factorisation of a 2D network of 1e4 nodes costs
about as much as a few hundred force evaluations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import sparse

from .factorize import (
    cholesky,
    coupled_nodes,
    fill_reducing_order,
    nested_dissection,
)

__all__ = ["MinimizeResult", "minimize", "lbfgs", "newton", "laplacian_preconditioner"]


@dataclass(frozen=True, eq=False)
class MinimizeResult:
    """The outcome of :func:`minimize`.

    Attributes
    ----------
    x : ndarray, shape (n, d), nm
    energy : float, kJ/mol
    forces : ndarray, shape (n, d), kJ/mol/nm
    max_force : float, kJ/mol/nm
        Largest force component at ``x`` (the convergence measure).
    iterations : int
        Accepted steps.
    evaluations : int
        Energy/force evaluations.
    factorizations : int
        Sparse factorisations of ``H + mu I``.
    status : str
        "converged", "max_iterations" or "stalled" (no step is accepted at the largest
        damping: the energy cannot be lowered to round-off).
    factor : object or None
        Only where asked for (``keep_factor=True``): the factorisation of ``H + mu I``
        that Newton's last accepted step solved with, at the point that step started
        from (an object with ``solve(b)``; where :func:`minimize` hands back the point
        L-BFGS had converged at, a point next to it); None otherwise, where no Newton
        step was taken, or where the last Newton iteration accepted none. An
        approximate inverse of the Hessian near ``x``, which the certificate reuses
        (:func:`openmm_chain.certify.certify`'s ``solver``) instead of factorising
        again; it holds the whole sparse factor (GBs for a 3D network of 1e5 nodes),
        hence not kept by default.
    """

    x: np.ndarray
    energy: float
    forces: np.ndarray
    max_force: float
    iterations: int
    evaluations: int
    factorizations: int
    status: str
    factor: object = field(default=None, repr=False)

    @property
    def converged(self) -> bool:
        return self.status == "converged"


def laplacian_preconditioner(n: int, d: int, i, j, k, shift: float):
    """The preconditioner ``P = (L ⊗ I_d) + shift I`` of :func:`lbfgs`, factorised once:
    ``L`` is the Laplacian of the graph with links ``(i, j)`` of weights ``k`` (for a
    spring network, the springs' stiffnesses), ``shift > 0`` makes it positive definite
    (the Laplacian's null space is the translations). Returns ``g (n d,) -> P^-1 g``.

    Why: L-BFGS's scalar initial Hessian cannot see that a large network's long
    wavelengths are soft and its short ones stiff; ``L`` has the same spectrum shape
    (the springs' Hessian without its direction and tension terms), so the
    preconditioned iteration converges in a number of steps that grows far more slowly
    with N (the "Exp" / "C1" preconditioners of atomistic relaxation, Packwood et al.,
    J. Chem. Phys. 144, 164109 (2016)). It does not depend on the positions, so it is
    factorised once per minimisation, and it is n x n where the Hessian is nd x nd.
    """
    i, j = np.asarray(i), np.asarray(j)
    k = np.broadcast_to(np.asarray(k, dtype=float), i.shape)
    W = sparse.csr_matrix((np.concatenate([k, k]), (np.concatenate([i, j]),
                                                     np.concatenate([j, i]))), shape=(n, n))
    A = sparse.diags(np.asarray(W.sum(axis=1)).ravel() + shift) - W
    # CHOLMOD's supernodal Cholesky, not SuperLU's LU: its one triangle halves the
    # memory traffic of each solve, the cost of an L-BFGS iteration on a large network
    # (measured on the springs of a 3D fcc ball of 1e4 nodes, 2.4e6 nonzeros in the
    # factors, a loaded machine: 5.3 ms against 10.8 ms for the d right-hand sides);
    # packed, so that the d columns are solved in one pass over the factor instead of
    # one pass per column (quiet machine: 2.6 ms against 4.1 ms)
    f = cholesky(A, fill_reducing_order(A), packed=True)
    if f is None:  # pragma: no cover - L + shift I is positive definite for shift > 0
        raise ValueError(f"shift: expected a value that makes L + shift I positive "
                         f"definite, found {shift}")

    def apply(g):
        return f.solve(np.ascontiguousarray(g).reshape(n, d)).ravel()

    return apply


#: Relative round-off of a network's energy (a sum of ~1e5 terms): where L-BFGS's
#: predicted decrease is below ``ROUNDOFF * |E|`` the energy can no longer tell a good
#: step from a bad one, and the line search judges the step by the slope instead.
ROUNDOFF = 1e-12


def _acceptable(energy: float, e_new: float, t: float, slope: float, roundoff: float,
                slope_at) -> bool:
    """Whether :func:`lbfgs`'s line search accepts the step ``t`` along a direction of
    slope ``slope < 0`` (per unit ``t``): the Armijo test, or, where the predicted
    decrease ``-t slope`` is below the energy's ``roundoff`` and the energy did not rise
    by more than that, :func:`_slope_decrease` on the slope there (``slope_at()``, asked
    only then)."""
    if e_new <= energy + 1e-4 * t * slope:
        return True
    return (-t * slope <= roundoff and e_new <= energy + roundoff
            and _slope_decrease(slope_at(), slope))


def _slope_decrease(slope_new: float, slope: float) -> bool:
    """Hager and Zhang's approximate Wolfe conditions (SIAM J. Optim. 16, 170 (2005)),
    ``(2 delta - 1) phi'(0) >= phi'(t) >= sigma phi'(0)`` with ``delta = 0.1``,
    ``sigma = 0.9``: the sufficient decrease of the secant model of the energy along the
    line, from the slopes alone (the energy is at round-off). Used by :func:`lbfgs`
    where the energy change is below round-off; without it L-BFGS stalled at 20x the
    tolerance on a relaxed 3D fcc ball of 1e4 nodes (max |F| 1.7e-7 kJ/mol/nm, E 1.2e4
    kJ/mol), and Newton then needed four factorisations of 13 s to finish."""
    return -0.8 * slope >= slope_new >= 0.9 * slope


def lbfgs(
    x,
    evaluate,
    *,
    tolerance: float,
    max_iterations: int = 100000,
    memory: int = 10,
    max_step: float = 1.0,
    precondition=None,
    callback=None,
) -> MinimizeResult:
    """Limited-memory BFGS (two-loop recursion) with a backtracking Armijo line search
    (at round-off, the approximate Wolfe conditions: :func:`_slope_decrease`).

    The first stage of :func:`minimize`: cheap steps far from the minimum, where a
    Newton step's quadratic model holds only in a small region. No mass moves more than
    ``max_step`` (nm) in one step; the centre of mass is kept. Parameters as
    :func:`minimize`; ``memory`` is the number of correction pairs kept.

    ``precondition`` (optional, a callable ``g (n d,) -> P^-1 g``) is the initial
    inverse Hessian of the two-loop recursion in place of the usual scalar
    ``s^T y / y^T y`` (preconditioned L-BFGS, as ASE's ``PreconLBFGS``; see
    :func:`laplacian_preconditioner`).
    """
    x = np.array(x, dtype=float)
    com = x.mean(axis=0)
    energy, forces = evaluate(x)
    evaluations = 1
    g = -forces.ravel()
    fmax = float(np.max(np.abs(forces)))
    S, Y, rho = [], [], []
    status, it = "max_iterations", 0
    while True:
        if not (np.isfinite(energy) and np.isfinite(fmax)):
            status = "nan"
            break
        if fmax <= tolerance:
            status = "converged"
            break
        if it >= max_iterations:
            break
        q = g.copy()
        alphas = []
        for s_, y_, r_ in zip(reversed(S), reversed(Y), reversed(rho)):
            a = r_ * (s_ @ q)
            alphas.append(a)
            q -= a * y_
        if precondition is not None:
            q = precondition(q)
        elif S:
            q *= (S[-1] @ Y[-1]) / (Y[-1] @ Y[-1])
        else:
            q *= 1.0 / max(float(np.max(np.abs(g))), 1e-300)  # first step: 1 nm at most
        for (s_, y_, r_), a in zip(zip(S, Y, rho), reversed(alphas)):
            b = r_ * (y_ @ q)
            q += (a - b) * s_
        p = -q
        slope = float(g @ p)
        if slope >= 0:  # not a descent direction: restart from steepest descent
            S, Y, rho = [], [], []
            p = -g / max(float(np.max(np.abs(g))), 1e-300)
            slope = float(g @ p)
        longest = float(np.sqrt(np.max(np.einsum("ij,ij->i", p.reshape(x.shape),
                                                 p.reshape(x.shape)))))
        t = min(1.0, max_step / longest) if longest > 0 else 1.0
        accepted = False
        roundoff = ROUNDOFF * max(abs(energy), 1.0)
        for _ in range(40):
            x_new = x + t * p.reshape(x.shape)
            e_new, f_new = evaluate(x_new)
            evaluations += 1
            if np.isfinite(e_new) and _acceptable(energy, e_new, t, slope, roundoff,
                                                  lambda f=f_new, p=p: float(-(f.ravel() @ p))):
                accepted = True
                break
            t *= 0.25
        if not accepted:
            status = "stalled"
            break
        x_new += com - x_new.mean(axis=0)
        g_new = -f_new.ravel()
        s_vec, y_vec = t * p, g_new - g
        sy = float(s_vec @ y_vec)
        if sy > 1e-12 * float(np.sqrt((s_vec @ s_vec) * (y_vec @ y_vec))):
            S.append(s_vec)
            Y.append(y_vec)
            rho.append(1.0 / sy)
            if len(S) > memory:
                S.pop(0), Y.pop(0), rho.pop(0)
        x, energy, forces, g = x_new, e_new, f_new, g_new
        fmax = float(np.max(np.abs(forces)))
        it += 1
        if callback is not None:
            callback(it, x, energy, fmax)
    return MinimizeResult(x=x, energy=float(energy), forces=forces, max_force=fmax,
                          iterations=it, evaluations=evaluations, factorizations=0,
                          status=status)


def minimize(
    x,
    evaluate,
    hessian,
    *,
    tolerance: float,
    switch: float | None = None,
    max_iterations: int = 100000,
    max_step: float = 1.0,
    newton_steps: int = 12,
    lbfgs_iterations: int = 20000,
    precondition=None,
    callback=None,
    keep_factor: bool = False,
) -> MinimizeResult:
    """Minimise an energy from ``x`` to ``max |F| <= tolerance``: :func:`lbfgs` down to
    ``max |F| <= switch``, then :func:`newton`; if Newton has not converged after
    ``newton_steps`` steps, back to L-BFGS with a switch 100x lower, and so on (the last
    Newton stage, at ``switch <= tolerance``, runs to ``max_iterations``).

    Parameters
    ----------
    x : ndarray, shape (n, d), nm
    evaluate : callable ``x (n, d) -> (energy, forces (n, d))``
    hessian : callable ``x (n, d) -> sparse (n d, n d)``
    tolerance : float, kJ/mol/nm
    switch : float, kJ/mol/nm, optional
        Where L-BFGS hands over to Newton; default ``1e6 * tolerance``. 0: Newton
        only; ``tolerance``: L-BFGS all the way, then one Newton step to take the
        force below round-off of the tolerance (more where L-BFGS stalled short of it,
        at round-off, where the line search can no longer see the energy fall). Newton
        always takes at least one step after L-BFGS; where that leaves max |F| above
        the tolerance and Newton does not recover within its budget, the point
        L-BFGS had converged at is returned.
    newton_steps : int
        Newton steps allowed before handing back to L-BFGS.
    lbfgs_iterations : int
        L-BFGS iterations allowed in one stage: after that many Newton takes over,
        whatever the force (L-BFGS can creep for 1e5 iterations at 1e-8..1e-5 kJ/mol/nm
        on floppy 3D networks, which Newton finishes in tens of steps; measured on fcc
        balls of 500 nodes at z = 3.5 and 5, the study's only uncertified trials before
        this budget).
    precondition : callable, optional
        The L-BFGS preconditioner (:func:`lbfgs`).
    max_iterations : int
        Iterations of both stages together (a stage gets what is left of it).
    max_step : float, nm
    keep_factor : bool
        Return the last Newton stage's last factorisation in ``factor``
        (:class:`MinimizeResult`).

    Returns
    -------
    MinimizeResult
        ``iterations`` and ``evaluations`` of both stages together; ``factorizations``
        of the Newton stage.
    """
    switch = 1e6 * tolerance if switch is None else switch
    iterations = evaluations = factorizations = 0
    entry = None
    while True:
        if switch >= tolerance:
            first = lbfgs(x, evaluate, tolerance=switch,
                          max_iterations=min(max(max_iterations - iterations, 0),
                                             lbfgs_iterations),
                          max_step=max_step, precondition=precondition,
                          callback=callback)
            iterations += first.iterations
            evaluations += first.evaluations
            x = first.x
            if first.status == "nan" or iterations >= max_iterations:
                # "converged" of this stage means "reached the switch", not the tolerance
                status = first.status if (first.status == "nan"
                                          or first.max_force <= tolerance) else "max_iterations"
                return _total(first, iterations, evaluations, factorizations, status)
            entry = first if first.max_force <= tolerance else None
        # Newton gets a bounded number of steps: if the quadratic model does not take it
        # to the tolerance by then, it is still far from the basin of a minimum, where
        # L-BFGS steps are ~100x cheaper than factorisations; hand back with a lower switch
        last_try = switch <= tolerance
        left = max_iterations - iterations
        # at least one Newton step, even where L-BFGS reached the tolerance: converging
        # quadratically, it takes the force far below the tolerance, so that two
        # engines (or two runs) that end in the same minimum agree to round-off
        second = newton(x, evaluate, hessian, tolerance=tolerance,
                        max_iterations=left if last_try else min(newton_steps, left),
                        max_step=max_step, min_iterations=1, damping=1e-6,
                        callback=callback, keep_factor=keep_factor)
        iterations += second.iterations
        evaluations += second.evaluations
        factorizations += second.factorizations
        x = second.x
        if second.status != "max_iterations" or last_try or iterations >= max_iterations:
            if not second.converged and entry is not None:
                # Newton accepts a step when the energy falls; on a floppy network the
                # forced first step can raise max |F| above the tolerance, and a tight
                # budget may end there: hand back the point L-BFGS had converged at
                # (Newton's factor is of a point next to it: still kept)
                return _total(entry, iterations, evaluations, factorizations, "converged",
                              factor=second.factor)
            return _total(second, iterations, evaluations, factorizations,
                          factor=second.factor)
        second = None  # its factor is not kept alive through the next stages
        switch = max(switch * 1e-2, tolerance)


def _total(res, iterations, evaluations, factorizations, status=None, factor=None):
    return MinimizeResult(x=res.x, energy=res.energy, forces=res.forces,
                          max_force=res.max_force, iterations=iterations,
                          evaluations=evaluations, factorizations=factorizations,
                          status=res.status if status is None else status, factor=factor)


def newton(
    x,
    evaluate,
    hessian,
    *,
    tolerance: float,
    max_iterations: int = 1000,
    max_step: float = 1.0,
    mu_floor: float = 1e-12,
    backtracks: int = 2,
    min_iterations: int = 0,
    damping: float = 1e-3,
    callback=None,
    factor=cholesky,
    keep_factor: bool = False,
) -> MinimizeResult:
    """Levenberg-Marquardt Newton from ``x`` to ``max |F| <= tolerance``.

    Parameters
    ----------
    x : ndarray, shape (n, d), nm
        Start.
    evaluate : callable ``x (n, d) -> (energy, forces (n, d))``
        kJ/mol and kJ/mol/nm.
    hessian : callable ``x (n, d) -> sparse (n d, n d)``
        The Hessian, rows in ``x.ravel()`` order.
    tolerance : float, kJ/mol/nm
        Stop when the largest force component is at most this.
    max_iterations : int
        Accepted steps at most.
    max_step : float, nm
        No two coupled masses (a nonzero Hessian block: a spring or a contact) change
        their separation vector by more than this in one step. Relative, not absolute:
        the relaxation of a large network is close to a uniform contraction, in which
        far masses move far but neighbours keep their distance.
    mu_floor : float, kJ/mol/nm^2
        Smallest damping (keeps ``H + mu I`` nonsingular on the rigid-body modes).
    backtracks : int
        Times a rejected step is shortened by 4 along the same direction before the
        damping is raised (each raise costs a factorisation).
    min_iterations : int
        Steps tried even where ``max |F|`` is already within the tolerance (a step that
        cannot be accepted there ends the run, converged).
    damping : float
        First damping ``mu``, in units of the Hessian's largest diagonal element (then
        raised x8 until ``H + mu I`` is positive definite, /4 after a good step).
        :func:`minimize` hands Newton points near a minimum and passes 1e-6, so that
        the first step is nearly a full Newton step and converges quadratically (on a
        rigid 2D patch, 1e-3 took the first step from 4e-7 only to 5e-9 kJ/mol/nm,
        1e-6 to 6e-12); far from a minimum a larger one saves factorisations.
    callback : callable ``(iteration, x, energy, max_force)``, optional
        Called after each accepted step.
    factor : callable ``(A, order) -> factorisation or None``
        Who factorises ``H + mu I`` (in the symmetric ``order``): an object with
        ``solve(b)``, or None where the matrix is not positive definite. Default
        :func:`openmm_chain.factorize.cholesky` (CHOLMOD);
        :func:`openmm_chain.factorize.positive_ldl` uses SciPy's SuperLU alone.
    keep_factor : bool
        Return the factorisation of the last accepted step in ``factor``
        (:class:`MinimizeResult`).

    Returns
    -------
    MinimizeResult
    """
    x = np.array(x, dtype=float)
    shape = x.shape
    com = x.mean(axis=0)
    energy, forces = evaluate(x)
    evaluations, factorizations = 1, 0
    fmax = float(np.max(np.abs(forces)))
    mu = None
    status = "max_iterations"
    it = 0
    eye = None
    kept = None
    while True:
        if not (np.isfinite(energy) and np.isfinite(fmax)):
            status = "nan"
            break
        if fmax <= tolerance and (it >= min_iterations or it >= max_iterations):
            status = "converged"
            break
        if it >= max_iterations:
            break
        H = hessian(x).tocsc()
        if eye is None:
            eye = sparse.identity(H.shape[0], format="csc")
        scale = float(np.max(np.abs(H.diagonal())))
        ci, cj = coupled_nodes(H, shape[1])
        order = nested_dissection(ci, cj, shape[0], shape[1])
        if mu is None:
            mu = damping * scale
        mu = max(mu, mu_floor)
        accepted = False
        while mu <= 1e6 * scale + mu_floor:
            f = kept = None  # no other factor alive while the next one is made
            f = factor(H + mu * eye, order)
            factorizations += 1
            if f is None:  # not positive definite
                mu *= 8.0
                continue
            g = forces.ravel()
            p = f.solve(g).reshape(shape)
            dp = p[ci] - p[cj]
            longest = float(np.max(np.sqrt(np.einsum("ij,ij->i", dp, dp)), initial=0.0))
            t = min(1.0, max_step / longest) if longest > 0 else 1.0
            capped = t < 1.0
            # backtrack along this direction (evaluations only) before damping more
            # (a new factorisation): a rejected step is most often just too long
            for _ in range(backtracks + 1):
                pf = t * p.ravel()
                predicted = float(g @ pf - 0.5 * pf @ (H @ pf))
                x_new = x + t * p
                x_new += com - x_new.mean(axis=0)
                e_new, f_new = evaluate(x_new)
                evaluations += 1
                fmax_new = float(np.max(np.abs(f_new)))
                actual = energy - e_new
                roundoff = 1e-14 * max(abs(energy), 1.0)
                ok = np.isfinite(e_new) and (
                    actual >= 0.1 * predicted
                    or (abs(actual) <= roundoff and predicted <= roundoff
                        and fmax_new < fmax))
                if ok:
                    break
                t *= 0.25
                capped = True
            if ok:
                if actual >= 0.75 * predicted and not capped:
                    mu /= 4.0
                x, energy, forces, fmax = x_new, e_new, f_new, fmax_new
                accepted = True
                if keep_factor:
                    kept = f
                break
            mu *= 4.0
        if not accepted:
            status = "converged" if fmax <= tolerance else "stalled"
            break
        it += 1
        if callback is not None:
            callback(it, x, energy, fmax)
    return MinimizeResult(x=x, energy=float(energy), forces=forces, max_force=fmax,
                          iterations=it, evaluations=evaluations,
                          factorizations=factorizations, status=status, factor=kept)
