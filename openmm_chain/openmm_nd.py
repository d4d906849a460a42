"""The OpenMM engine in 2D and 3D: the System, and damped dynamics ->
``LocalEnergyMinimizer`` -> double-precision Newton polish -> certificate.

Contract: :func:`build_system_nd` turns a 2D/3D :class:`~openmm_chain.chain.Chain` into a
:class:`~openmm_chain.openmm_system.ChainSystem` whose energy and forces equal
:func:`openmm_chain.potentials.energy_and_forces_nd` (tested to 1e-10 on the Reference
platform); :func:`run_openmm_nd` relaxes it and returns an
:class:`~openmm_chain.state.EngineResult` with its certificate (the engine
:func:`openmm_chain.relax.relax` runs for ``engine="openmm"`` on a 2D/3D chain, which
checks it and builds the state); :func:`relax_openmm_nd` is ``relax(chain,
engine="openmm", ...)`` for a 2D/3D chain.

The System:

* ``springs``: the 1D ``CustomBondForce`` :data:`~openmm_chain.potentials.SPRING_EXPRESSION`
  on ``r = |x_j - x_i|`` (it is r-based, so it holds in any d);
* ``repulsion``: ``CustomNonbondedForce``
  :data:`~openmm_chain.potentials.REPULSION_EXPRESSION`, ``CutoffNonPeriodic`` at the
  cutoff: OpenMM's neighbour list (cell list) finds the pairs, so the cost grows as N
  (1e5 nodes are fine). No exclusions: the repulsion acts on every pair closer than the
  cutoff, bonded or not. No order guard (in 2D/3D nodes may pass each other; the
  repulsion keeps them apart).

2D networks live in the plane z = 0: every particle starts there, every force is
central, so the z forces are exactly 0; the damped integrator's mask is (1, 1, 0) and
L-BFGS never moves a coordinate whose gradient has always been exactly 0, so z stays
exactly 0 (tested).

Relaxation (:func:`run_openmm_nd`):

1. ``steps`` of the paper's damped dynamics (:func:`openmm_chain.relax.damped_integrator`,
   adaptive substeps), default none;
2. ``openmm.LocalEnergyMinimizer`` to an RMS force of ``lem_tolerance``;
3. the polish: :func:`openmm_chain.engine_nd.minimize_certified` (the reference engine's
   L-BFGS/Newton driver and certificate) from the minimiser's positions. Its energies and
   forces come from OpenMM where OpenMM computes them in double precision (Reference;
   CUDA/OpenCL in "double"), and from NumPy on the CPU platform, whose
   ``CustomNonbondedForce`` works in single precision on positions (relative force errors
   ~1e-5, four decades above the 1e-9 tolerance: it could not certify anything).
   The certificate is always on NumPy's double-precision forces and Hessian, which
   the tests hold equal to OpenMM's to 1e-10.
"""

from __future__ import annotations

import time

import numpy as np

from ._validate import check_float, check_int
from .engine_nd import FrameFeed, minimize_certified, nd_result
from .openmm_system import FORCE_GROUPS, ChainSystem, repulsion_force, spring_force
from .potentials import NdEnergy
from .reporters import Frame, emit

__all__ = ["build_system_nd", "relax_openmm_nd", "run_openmm_nd", "OpenMMEnergy",
           "nd_positions"]


def nd_positions(x) -> np.ndarray:
    """(n, d) positions as OpenMM's (n, 3), zero z in 2D."""
    x = np.asarray(x, dtype=float)
    pos = np.zeros((x.shape[0], 3))
    pos[:, : x.shape[1]] = x
    return pos


def build_system_nd(chain, *, masses=None, positions=None) -> ChainSystem:
    """Build the OpenMM System of a 2D/3D chain.

    Parameters
    ----------
    chain : Chain
        ``chain.dim`` in {2, 3}.
    masses : float or array_like (n,), amu, optional
        Default 1 (they change the dynamics, not the minima).
    positions : array_like, shape (n, d), nm, optional
        Default ``chain.x0``.

    Returns
    -------
    ChainSystem
        ``xyz`` of shape (n, 3) (z = 0 in 2D); no guard, no contact list.

    Raises
    ------
    ValueError
        If the chain is 1D (use :func:`openmm_chain.openmm_system.build_system`) or a
        mass is not positive.

    Examples
    --------
    >>> from openmm_chain.chain import Chain
    >>> tri = Chain.from_edges([[0, 0], [10, 0], [5, 8]], [[0, 1], [1, 2], [0, 2]],
    ...                        rest_length=[9.0, 9.0, 9.0])
    >>> cs = build_system_nd(tri)
    >>> cs.system.getNumParticles(), cs.xyz.shape, cs.present
    (3, (3, 3), ('springs', 'repulsion'))
    """
    import openmm

    if chain.dim == 1:
        raise ValueError("chain: expected a 2D or 3D chain, found a 1D one (use "
                         "openmm_chain.openmm_system.build_system)")
    n = chain.n
    if masses is None:
        masses = np.ones(n)
    elif np.ndim(masses) == 0:
        masses = np.full(n, check_float("masses", masses, low=0.0, low_open=True))
    else:
        masses = np.asarray(masses, dtype=float)
        if masses.shape != (n,) or np.any(~(masses > 0)):
            raise ValueError(f"masses: expected {n} positive masses, found shape "
                             f"{masses.shape}")
    x = chain.x0 if positions is None else np.asarray(positions, dtype=float)
    if x.shape != chain.x0.shape:
        raise ValueError(f"positions: expected shape {chain.x0.shape}, found {x.shape}")

    system = openmm.System()
    for mass in masses.tolist():
        system.addParticle(mass)
    system.addForce(spring_force(chain))
    system.addForce(repulsion_force(chain))

    pos = nd_positions(x)
    pos.setflags(write=False)
    masses = np.array(masses, dtype=float)
    masses.setflags(write=False)
    empty = np.empty((0, 2), dtype=np.int64)
    empty.setflags(write=False)
    return ChainSystem(system=system, xyz=pos, groups=FORCE_GROUPS, guard_gap=None,
                       guard_k=0.0, contact_pairs=empty, masses=masses, nonbonded=True,
                       parameters={"chain_gamma": chain.gamma, "chain_eps": chain.eps,
                                   "chain_rc": chain.cutoff})


class OpenMMEnergy:
    """Energy and (n, d) forces of a 2D/3D chain from one OpenMM Context."""

    def __init__(self, context, dim):
        from openmm import unit

        self.context, self.dim = context, dim
        self.calls = 0
        self._kj = unit.kilojoule_per_mole
        self._kjnm = unit.kilojoule_per_mole / unit.nanometer

    def __call__(self, x):
        x = np.asarray(x, dtype=float)
        if not np.all(np.isfinite(x)):
            return float("nan"), np.full(x.shape, np.nan)
        self.context.setPositions(nd_positions(x))
        state = self.context.getState(getEnergy=True, getForces=True)
        self.calls += 1
        energy = state.getPotentialEnergy().value_in_unit(self._kj)
        forces = state.getForces(asNumpy=True).value_in_unit(self._kjnm)
        return float(energy), np.array(forces[:, : self.dim], dtype=float)


def relax_openmm_nd(chain, **options):
    """``relax(chain, engine="openmm", **options)`` for a 2D/3D chain: the options of
    :func:`run_openmm_nd`, checked and turned into a state by
    :func:`openmm_chain.relax.check_result`. ``converged`` only for a certified
    minimum; ``info["polish_forces"]`` says who evaluated the polish ("openmm" or
    "numpy")."""
    from .relax import relax

    if chain.dim == 1:
        raise ValueError("chain: expected a 2D or 3D chain, found a 1D one (use "
                         "openmm_chain.relax.relax_openmm)")
    return relax(chain, engine="openmm", **options)


def run_openmm_nd(
    chain,
    *,
    reporters=(),
    platform=None,
    precision=None,
    threads=None,
    steps: int = 0,
    dt: float = 0.01,
    eta: float = 1.0,
    report_interval: int = 50,
    lem_tolerance=None,
    lem_iterations: int = 0,
    tolerance=None,
    max_iterations=None,
    zero_tol=None,
):
    """Relax a 2D/3D chain with OpenMM and certify the result (see the module notes).

    Parameters
    ----------
    chain : Chain
        ``chain.dim`` in {2, 3}.
    reporters : sequence of Reporter
        Get the start, the positions after the dynamics and after
        ``LocalEnergyMinimizer``, and every iteration of the polish, as frames.
    platform, precision : str, optional
        As :func:`openmm_chain.relax.resolve_platform` (default CPU, else Reference).
    threads : int, optional
        CPU platform threads (default one, unless ``OPENMM_CPU_THREADS`` is set: the
        result is then reproducible run to run).
    steps : int
        Damped-dynamics steps before minimisation (default 0: the minimum reached
        depends on the path in 2D/3D, but no path is more right than another; dynamics
        cost more than they save).
    dt, eta : float
        Step (ps) and damping (1/ps) of the dynamics.
    report_interval : int
        Dynamics steps between the frames sent to ``reporters`` (the dynamics run in
        chunks of this many steps; a chunk that gives NaN ends them at the last good
        chunk's positions).
    lem_tolerance : float, kJ/mol/nm, optional
        RMS force at which ``LocalEnergyMinimizer`` stops; default ``1e-3 gamma
        <degree>`` (where the Newton polish takes over).
    lem_iterations : int
        Iteration limit of ``LocalEnergyMinimizer`` (0: until ``lem_tolerance``).
    tolerance, max_iterations, zero_tol :
        Of the polish and the certificate, as :func:`openmm_chain.engine_nd.run_reference_nd`.

    Returns
    -------
    EngineResult
        With the certificate; ``info["polish_forces"]`` says who evaluated the polish
        ("openmm" or "numpy").
    """
    import openmm

    from .dynamics import damped_integrator
    from .openmm_engine import make_context, resolve_platform, set_cpu_threads

    if chain.dim == 1:
        raise ValueError("chain: expected a 2D or 3D chain, found a 1D one (use "
                         "openmm_chain.relax.relax_openmm)")
    steps = check_int("steps", steps, minimum=0)
    report_interval = check_int("report_interval", report_interval, minimum=1)
    lem_iterations = check_int("lem_iterations", lem_iterations, minimum=0)
    plat, platform_name, precision, props = resolve_platform(platform, precision)
    # One thread unless told: threaded force sums change in the last bits from run to
    # run, and in 2D/3D (minima not unique at large prestrain) that can change which
    # minimum is reached; one thread makes every seeded result reproducible.
    set_cpu_threads(props, platform_name, threads, one_thread=True)
    lem_tol = 1e-3 * chain.force_scale if lem_tolerance is None else check_float(
        "lem_tolerance", lem_tolerance, low=0.0, low_open=True)
    cs = build_system_nd(chain)
    d = chain.dim
    info = {"lem_status": "skipped"}
    x = np.array(chain.x0, dtype=float)
    emit(reporters, "report", Frame("start", 0.0, x.copy()))
    substeps = None
    t_stage = time.perf_counter()
    if steps:
        integ = damped_integrator(dt, eta, chain.n, adaptive=True, eps=max(chain.eps, 1e-12),
                                  length=0.35 if chain.eps > 0 else chain.cutoff)
        mask = openmm.Vec3(1.0, 1.0, 0.0) if d == 2 else openmm.Vec3(1.0, 1.0, 1.0)
        integ.setPerDofVariableByName("mask", [mask] * chain.n)
        context = make_context(cs.system, integ, plat, props, cs.xyz)
        info["dynamics_status"], info["dynamics_z_max"], done = "ok", 0.0, 0
        while done < steps:
            chunk = min(report_interval, steps - done)
            try:
                integ.step(chunk)
                pos = _positions(context)
            except openmm.OpenMMException as exc:  # NaN: keep the last good chunk's x
                info["dynamics_status"] = f"failed: {exc}"
                break
            if not np.all(np.isfinite(pos)):
                info["dynamics_status"] = "nan"
                break
            x = pos[:, :d]
            done += chunk
            if d == 2:
                info["dynamics_z_max"] = max(info["dynamics_z_max"],
                                             float(np.max(np.abs(pos[:, 2]))))
            emit(reporters, "report", Frame("dynamics", done * dt, x.copy()))
            emit(reporters, "progress", "dynamics", done, steps, "")
        if d != 2:
            info["dynamics_z_max"] = None
        info["dynamics_steps"] = done
        substeps = integ.getGlobalVariableByName("substeps")
        del context, integ
    times = {"dynamics": time.perf_counter() - t_stage} if steps else {}
    t_stage = time.perf_counter()
    context = make_context(cs.system, openmm.VerletIntegrator(0.001), plat, props,
                           nd_positions(x))
    try:
        openmm.LocalEnergyMinimizer.minimize(context, lem_tol, lem_iterations)
        pos = _positions(context)
        if np.all(np.isfinite(pos)):
            x = pos[:, :d]
            info["lem_status"] = "ok"
            info["lem_z_max"] = float(np.max(np.abs(pos[:, 2]))) if d == 2 else None
        else:
            info["lem_status"] = "nan"
    except openmm.OpenMMException as exc:  # e.g. "Particle coordinate is NaN"
        info["lem_status"] = f"failed: {exc}"
    x = x + (chain.x0.mean(axis=0) - x.mean(axis=0))
    t_frame = steps * dt + 1.0
    emit(reporters, "report", Frame("minimize", t_frame, x.copy()))
    times["minimizer"] = time.perf_counter() - t_stage
    t_stage = time.perf_counter()
    double = platform_name == "Reference" or precision == "double"
    evaluate = OpenMMEnergy(context, d) if double else NdEnergy(chain)
    info["polish_forces"] = "openmm" if double else "numpy"
    feed = FrameFeed(reporters, t0=t_frame)
    result, cert, escapes = minimize_certified(
        chain, x, evaluate, tolerance=tolerance, zero_tol=zero_tol,
        max_iterations=100000 if max_iterations is None else max_iterations,
        callback=feed.callback)
    feed.final(result.x)
    times["polish"] = time.perf_counter() - t_stage
    if substeps is not None:
        info["substeps"] = int(substeps)
    return nd_result(chain, result, cert,
                     method="lem+newton" if not steps else "dynamics+lem+newton",
                     stage_times=times, escapes=escapes, platform=platform_name,
                     precision=precision, steps=steps, info=info)


def _positions(context) -> np.ndarray:
    from openmm import unit

    state = context.getState(getPositions=True)
    return np.array(state.getPositions(asNumpy=True).value_in_unit(unit.nanometer),
                    dtype=float)
