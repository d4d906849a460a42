"""Relaxation of 2D/3D networks: minimise, certify, step off saddles.

Contract: :func:`minimize_certified` is the one driver both 2D/3D engines use (it takes
an evaluator, so it is blind to who evaluates): :func:`openmm_chain.minimize.minimize`,
then the certificate of :mod:`openmm_chain.certify` on double-precision NumPy forces and
the analytic Hessian; at a saddle it steps along the negative-curvature direction and
minimises again. :func:`run_reference_nd` is the NumPy engine; the OpenMM engine is
:func:`openmm_chain.openmm_nd.run_openmm_nd`. Both return an
:class:`~openmm_chain.state.EngineResult` (:func:`nd_result`) with the certificate;
:func:`openmm_chain.relax.check_result` builds the state, as in 1D.
"""

from __future__ import annotations

import time

import numpy as np

from .certify import certify, default_zero_tol
from .minimize import MinimizeResult, laplacian_preconditioner, minimize
from .potentials import NdEnergy
from .reporters import Frame, emit
from .state import EngineResult, RelaxedState

__all__ = ["relax_reference_nd", "run_reference_nd", "minimize_certified", "nd_result",
           "FrameFeed", "default_tolerance_nd", "spring_preconditioner",
           "DEFAULT_RTOL_ND", "MAX_ESCAPES", "PRECONDITIONER_SHIFT"]

#: Default force tolerance in units of gamma <degree>: nine digits below the spring forces.
DEFAULT_RTOL_ND = 1.0e-9
#: Shift of the L-BFGS preconditioner, in units of the mean spring stiffness (measured,
#: docs/benchmarks_nd.md: 1e-2 took 2.3x (3D) to 3x (2D) fewer L-BFGS iterations than
#: no preconditioner on N = 2000 lattices at dmax 0.9; 1e-1 and 1 fewer than none but
#: more than 1e-2).
PRECONDITIONER_SHIFT = 1.0e-2
#: Where L-BFGS hands over to Newton in 2D, in units of the force tolerance (in 3D:
#: 1, L-BFGS all the way).
SWITCH_2D = 1.0e2
#: Saddles a relaxation may step off before it gives up (reported, never returned as
#: a minimum).
MAX_ESCAPES = 5
_EPS = np.finfo(float).eps


def default_tolerance_nd(chain, x=None, H=None) -> float:
    """``max(1e-9 gamma <degree>, 8 floor)`` kJ/mol/nm, the 1D rule: ``floor`` is the
    round-off of a force at ``x`` (``eps sum_j |H_ij| |x_j|``, largest over the rows)."""
    tol = DEFAULT_RTOL_ND * chain.force_scale
    if x is not None and H is not None:
        floor = _EPS * float(np.max(abs(H) @ np.abs(np.asarray(x)).ravel()))
        tol = max(tol, 8.0 * floor)
    return tol


def minimize_certified(chain, x, evaluate, *, tolerance=None, zero_tol=None,
                       max_iterations: int = 100000, max_escapes: int = MAX_ESCAPES,
                       switch=None, max_step: float | None = None, callback=None):
    """Minimise from ``x`` with ``evaluate`` and certify on NumPy; escape saddles.

    Parameters
    ----------
    chain : Chain (2D/3D)
    x : ndarray, shape (n, d), nm
    evaluate : callable ``x -> (energy, forces)``
        Who evaluates during the minimisation (NumPy or OpenMM).
    tolerance : float, kJ/mol/nm, optional
        Default :func:`default_tolerance_nd`.
    zero_tol : float, optional
        Default :func:`openmm_chain.certify.default_zero_tol`.
    max_iterations : int
    max_escapes : int
    switch, max_step :
        Passed to :func:`openmm_chain.minimize.minimize` (``switch`` default: 1e2 x the
        tolerance in 2D, the tolerance in 3D; ``max_step`` default: the cutoff).
    callback : callable ``(iteration, x, energy, max_force)``, optional
        Called at each iteration of every minimisation (:class:`FrameFeed`).

    Returns
    -------
    result : MinimizeResult
        Of the last minimisation (``iterations``/``evaluations`` summed over all).
    certificate : Certificate
    escapes : int
    """
    # One BLAS thread: the vectors and factorisations here are small, and threaded BLAS
    # on a loaded 2-core machine made each L-BFGS iteration ~10x slower (measured: a
    # 2D N = 1000 relaxation's L-BFGS-B stage 15 s with the default threads, 1.7 s with one).
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _minimize_certified(chain, x, evaluate, tolerance, zero_tol, max_iterations,
                                   max_escapes, switch, max_step, callback)


def _minimize_certified(chain, x, evaluate, tolerance, zero_tol, max_iterations,
                        max_escapes, switch, max_step, callback):
    numpy_energy = NdEnergy(chain)
    tol = default_tolerance_nd(chain) if tolerance is None else float(tolerance)
    zero_tol = default_zero_tol(chain) if zero_tol is None else float(zero_tol)
    max_step = chain.cutoff if max_step is None else float(max_step)
    if switch is None:
        # where L-BFGS hands over to Newton (measured, docs/benchmarks_nd.md): with the
        # spring-Laplacian preconditioner L-BFGS converges fast to the end; a sparse
        # factorisation of a 3D Hessian costs hundreds of its iterations, of a 2D one
        # tens, so 3D runs L-BFGS all the way and 2D hands over two decades early
        switch = (SWITCH_2D if chain.dim == 2 else 1.0) * tol
    precondition = spring_preconditioner(chain)
    iterations = evaluations = factorizations = escapes = 0
    while True:
        res = minimize(x, evaluate, numpy_energy.hessian, tolerance=tol, switch=switch,
                       max_iterations=max_iterations, max_step=max_step,
                       precondition=precondition, callback=callback, keep_factor=True)
        iterations += res.iterations
        evaluations += res.evaluations
        factorizations += res.factorizations
        # the certificate is judged on NumPy's double-precision forces and Hessian
        energy, forces = numpy_energy(res.x)
        H = numpy_energy.hessian(res.x)
        held = tol if tolerance is not None else max(tol, default_tolerance_nd(chain, res.x,
                                                                               H))
        # Newton's last factorisation (of the Hessian where its last step started, a
        # hair from res.x) preconditions the certificate's near-null search: one sparse
        # factorisation fewer per relaxation (in 3D, as dear as hundreds of L-BFGS
        # iterations); the proof itself is computed with H
        cert = certify(res.x, forces, H, tolerance=held, zero_tol=zero_tol,
                       springs=chain.m, solver=res.factor)
        res = MinimizeResult(x=res.x, energy=float(energy), forces=forces,
                             max_force=cert.max_force, iterations=iterations,
                             evaluations=evaluations, factorizations=factorizations,
                             status=res.status)
        if cert.kind != "saddle" or cert.escape is None or escapes >= max_escapes:
            return res, cert, escapes
        escapes += 1
        x = _step_off(chain, res.x, energy, cert.escape, numpy_energy)


def spring_preconditioner(chain, shift: float = PRECONDITIONER_SHIFT):
    """The L-BFGS preconditioner of a 2D/3D chain: the Laplacian of its springs weighted
    by their stiffnesses ``gamma / l0hat``, shifted by ``shift`` times their mean
    (:func:`openmm_chain.minimize.laplacian_preconditioner`)."""
    k = np.broadcast_to(chain.gamma / np.asarray(chain.rest_length, dtype=float),
                        (chain.m,))
    return laplacian_preconditioner(chain.n, chain.dim, chain.edges[:, 0],
                                    chain.edges[:, 1], k, shift * float(np.mean(k)))


def _step_off(chain, x, energy, v, numpy_energy):
    """Step along the negative-curvature direction ``v`` (both signs tried), as far as
    0.1 of the spacing for the mass that moves most, halving until the energy falls."""
    v = v - v.mean(axis=0)
    v = v / float(np.max(np.linalg.norm(v, axis=1)))
    step = 0.1 * chain.spacing
    for _ in range(30):
        trials = [x + s * step * v for s in (1.0, -1.0)]
        energies = [numpy_energy(t)[0] for t in trials]
        best = int(np.argmin(energies))
        if energies[best] < energy:
            return trials[best]
        step *= 0.5
    return x + step * v  # pragma: no cover - a negative eigenvalue always lowers E


def nd_result(chain, result, cert, *, method, stage_times, escapes=0, platform=None,
              precision=None, steps=0, info=None) -> EngineResult:
    """What a 2D/3D engine hands to :func:`openmm_chain.relax.check_result` (which builds
    the state): the final positions, the certificate and how they were reached."""
    return EngineResult(
        x=result.x, tolerance=float(cert.tolerance), iterations=int(result.iterations),
        method=method, status=result.status, platform=platform, precision=precision,
        steps=steps, stage_times=stage_times,
        info=dict(info or {}, evaluations=result.evaluations,
                  factorizations=result.factorizations, status=result.status,
                  kind=cert.kind),
        certificate=cert, zero_modes=cert.zero_modes, saddles_escaped=escapes)


class FrameFeed:
    """The minimiser's ``callback`` that sends each iteration to ``reporters`` as a
    :class:`~openmm_chain.reporters.Frame` of stage "minimize" (placeholder times
    ``t0 + 1, t0 + 2, ...``, one per iteration over every minimisation) with a progress
    line, and the final positions (:meth:`final`)."""

    def __init__(self, reporters, t0: float = 0.0):
        self.reporters, self.t0, self.count = reporters, float(t0), 0

    @property
    def callback(self):
        """The callback to hand the minimiser; None without reporters (no extra work)."""
        return self if self.reporters else None

    def __call__(self, iteration, x, energy, fmax):
        self.count += 1
        emit(self.reporters, "report",
             Frame("minimize", self.t0 + self.count, np.array(x, dtype=float)))
        emit(self.reporters, "progress", "minimize", self.count, None, f"max|F| {fmax:.1e}")

    def final(self, x):
        emit(self.reporters, "report",
             Frame("final", self.t0 + self.count + 1, np.array(x, dtype=float)))


def run_reference_nd(chain, *, tolerance=None, max_iterations=None, reporters=(),
                     zero_tol=None, x_init=None, switch=None,
                     max_escapes: int = MAX_ESCAPES) -> EngineResult:
    """The NumPy/SciPy engine in 2D/3D: L-BFGS then Levenberg-Marquardt Newton on the
    exact sparse Hessian, certified (see :mod:`openmm_chain.minimize`,
    :mod:`openmm_chain.certify`); the engine :func:`openmm_chain.relax.relax` runs for
    ``engine="reference"`` on a 2D/3D chain.

    Parameters
    ----------
    chain : Chain
        ``chain.dim`` in {2, 3}.
    tolerance : float, kJ/mol/nm, optional
        Largest force component allowed; default ``1e-9 gamma <degree>`` (or 8x the
        force round-off at the end, if larger).
    max_iterations : int, optional
        Per minimisation stage (default 100000).
    reporters : sequence of Reporter
        Get the start and every iteration of the minimiser as frames.
    zero_tol : float, kJ/mol/nm^2, optional
        Eigenvalues below this in magnitude count as zero.
    x_init : array_like, shape (n, d), optional
        Start; default ``chain.x0``. The centre of mass is moved to x0's.
    switch : float, optional
        Force at which L-BFGS hands over to Newton (see :func:`~openmm_chain.minimize.minimize`).
    max_escapes : int
        Saddles the relaxation may step off.

    Returns
    -------
    EngineResult
        With the certificate; :func:`openmm_chain.relax.check_result` judges it.
    """
    t0 = time.perf_counter()
    if chain.dim == 1:
        raise ValueError("chain: expected a 2D or 3D chain, found a 1D one (use "
                         "openmm_chain.relax.exact_equilibrium)")
    x = np.array(chain.x0 if x_init is None else x_init, dtype=float)
    if x.shape != chain.x0.shape:
        raise ValueError(f"x_init: expected shape {chain.x0.shape}, found {x.shape}")
    x += chain.x0.mean(axis=0) - x.mean(axis=0)
    emit(reporters, "report", Frame("start", 0.0, x.copy()))
    feed = FrameFeed(reporters)
    result, cert, escapes = minimize_certified(
        chain, x, NdEnergy(chain), tolerance=tolerance, zero_tol=zero_tol,
        max_iterations=100000 if max_iterations is None else max_iterations,
        max_escapes=max_escapes, switch=switch, callback=feed.callback)
    feed.final(result.x)
    return nd_result(chain, result, cert, method="lbfgs+newton", escapes=escapes,
                     stage_times={"minimize": time.perf_counter() - t0})


def relax_reference_nd(chain, **options) -> RelaxedState:
    """``relax(chain, engine="reference", **options)`` for a 2D/3D chain: the options
    of :func:`run_reference_nd`, checked and turned into a state by
    :func:`openmm_chain.relax.check_result`. ``converged`` is True only for a
    certified minimum."""
    from .relax import relax

    if chain.dim == 1:
        raise ValueError("chain: expected a 2D or 3D chain, found a 1D one (use "
                         "openmm_chain.relax.exact_equilibrium)")
    return relax(chain, engine="reference", **options)
