"""Relaxation of 2D/3D networks: minimise, certify, step off saddles, build the state.

Contract: :func:`minimize_certified` is the one driver both 2D/3D engines use (it takes
an evaluator, so it is blind to who evaluates): :func:`openmm_chain.minimize.minimize`,
then the certificate of :mod:`openmm_chain.certify` on double-precision NumPy forces and
the analytic Hessian; at a saddle it steps along the negative-curvature direction and
minimises again. :func:`relax_reference_nd` is the NumPy engine; the OpenMM engine is
:func:`openmm_chain.openmm_nd.relax_openmm_nd`. :func:`nd_state` is where a 2D/3D
:class:`~openmm_chain.state.RelaxedState` is built.
"""

from __future__ import annotations

import time

import numpy as np

from .certify import certify, default_zero_tol
from .minimize import MinimizeResult, minimize
from .observables import delta_rg2
from .potentials import NdEnergy, pairs_within_nd
from .state import RelaxedState

__all__ = ["relax_reference_nd", "minimize_certified", "nd_state", "default_tolerance_nd",
           "DEFAULT_RTOL_ND", "MAX_ESCAPES"]

#: Default force tolerance in units of gamma <degree>: nine digits below the spring forces.
DEFAULT_RTOL_ND = 1.0e-9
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
                       switch=None, max_step: float | None = None):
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
        Passed to :func:`openmm_chain.minimize.minimize` (``switch`` default: 1e6 x the
        tolerance in 2D, 1e3 x in 3D; ``max_step`` default: the cutoff).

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
                                   max_escapes, switch, max_step)


def _minimize_certified(chain, x, evaluate, tolerance, zero_tol, max_iterations,
                        max_escapes, switch, max_step):
    numpy_energy = NdEnergy(chain)
    tol = default_tolerance_nd(chain) if tolerance is None else float(tolerance)
    zero_tol = default_zero_tol(chain) if zero_tol is None else float(zero_tol)
    max_step = chain.cutoff if max_step is None else float(max_step)
    if switch is None:
        # where L-BFGS hands over to Newton (measured, docs/benchmarks_nd.md): a sparse
        # factorisation of a 2D network is cheap (~30 ms at N = 2000), of a 3D one ~25x
        # dearer (fill-in), so 3D lets L-BFGS go three decades further
        switch = (1e6 if chain.dim == 2 else 1e3) * tol
    iterations = evaluations = factorizations = escapes = 0
    while True:
        res = minimize(x, evaluate, numpy_energy.hessian, tolerance=tol, switch=switch,
                       max_iterations=max_iterations, max_step=max_step)
        iterations += res.iterations
        evaluations += res.evaluations
        factorizations += res.factorizations
        # the certificate is judged on NumPy's double-precision forces and Hessian
        energy, forces = numpy_energy(res.x)
        H = numpy_energy.hessian(res.x)
        held = tol if tolerance is not None else max(tol, default_tolerance_nd(chain, res.x,
                                                                               H))
        cert = certify(res.x, forces, H, tolerance=held, zero_tol=zero_tol)
        res = MinimizeResult(x=res.x, energy=float(energy), forces=forces,
                             max_force=cert.max_force, iterations=iterations,
                             evaluations=evaluations, factorizations=factorizations,
                             status=res.status)
        if cert.kind != "saddle" or cert.escape is None or escapes >= max_escapes:
            return res, cert, escapes
        escapes += 1
        x = _step_off(chain, res.x, energy, cert.escape, numpy_energy)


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


def nd_state(chain, result, cert, *, engine, method, wall_time, escapes=0,
             platform=None, precision=None, steps=0, info=None) -> RelaxedState:
    """The one place a 2D/3D :class:`RelaxedState` is built."""
    x = result.x
    i, j = pairs_within_nd(x, chain.cutoff)
    from scipy.spatial import cKDTree

    closest = float(cKDTree(x).query(x, k=2)[0][:, 1].min())
    return RelaxedState(
        x=x, energy=float(result.energy), max_force=float(cert.max_force),
        force_tolerance=float(cert.tolerance), iterations=int(result.iterations),
        converged=bool(cert.is_minimum), ordered=True, min_gap=closest,
        delta_rg2=delta_rg2(chain.x0, x), engine=engine, method=method,
        wall_time=float(wall_time), platform=platform, precision=precision, steps=steps,
        contacts=int(i.size), info=dict(info or {}, evaluations=result.evaluations,
                                        factorizations=result.factorizations,
                                        status=result.status, kind=cert.kind),
        certificate=cert, zero_modes=cert.zero_modes, saddles_escaped=escapes)


def relax_reference_nd(chain, *, tolerance=None, max_iterations: int = 100000,
                       zero_tol=None, x_init=None, switch=None,
                       max_escapes: int = MAX_ESCAPES) -> RelaxedState:
    """The NumPy/SciPy engine in 2D/3D: L-BFGS then Levenberg-Marquardt Newton on the
    exact sparse Hessian, certified (see :mod:`openmm_chain.minimize`,
    :mod:`openmm_chain.certify`).

    Parameters
    ----------
    chain : Chain
        ``chain.dim`` in {2, 3}.
    tolerance : float, kJ/mol/nm, optional
        Largest force component allowed; default ``1e-9 gamma <degree>`` (or 8x the
        force round-off at the end, if larger).
    max_iterations : int
        Per minimisation stage.
    zero_tol : float, kJ/mol/nm^2, optional
        Eigenvalues below this in magnitude count as zero.
    x_init : array_like, shape (n, d), optional
        Start; default ``chain.x0``. The centre of mass is moved to x0's.
    switch : float, optional
        Force at which L-BFGS hands over to Newton (see :func:`~openmm_chain.minimize.minimize`).

    Returns
    -------
    RelaxedState
        ``converged`` is True only for a certified minimum.
    """
    t0 = time.perf_counter()
    x = np.array(chain.x0 if x_init is None else x_init, dtype=float)
    if x.shape != chain.x0.shape:
        raise ValueError(f"x_init: expected shape {chain.x0.shape}, found {x.shape}")
    x += chain.x0.mean(axis=0) - x.mean(axis=0)
    result, cert, escapes = minimize_certified(
        chain, x, NdEnergy(chain), tolerance=tolerance, zero_tol=zero_tol,
        max_iterations=max_iterations, max_escapes=max_escapes, switch=switch)
    return nd_state(chain, result, cert, engine="reference", method="lbfgs+newton",
                    wall_time=time.perf_counter() - t0, escapes=escapes)
