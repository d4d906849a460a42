"""Relaxation of a chain to its equilibrium, by either engine.

Contract: :func:`relax` takes a :class:`~openmm_chain.chain.Chain` and returns a
:class:`~openmm_chain.state.RelaxedState`; it never returns a silently wrong state
(non-convergence, NaN and a lost ordering are reported in the state, or raised with
``raise_on_failure=True``).

* ``engine="reference"``: the exact NumPy/SciPy solver (:mod:`openmm_chain.reference`).
* ``engine="openmm"``: the paper's damped dynamics in OpenMM followed by a
  preconditioned convergence stage and ``LocalEnergyMinimizer`` (see
  :func:`relax_openmm`, whose Notes say why it is built that way).
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np
import scipy.linalg as sla

from ._validate import check_choice, check_float, check_int
from .errors import ConvergenceError, OrderingError
from .observables import delta_rg2, is_ordered, min_gap
from .openmm_system import build_system
from .potentials import (
    DEFAULT_GUARD_K,
    default_guard_gap,
    energy_and_forces,
    pairs_within,
    repulsion_curvature,
)
from .reference import exact_equilibrium, linear_equilibrium
from .state import RelaxedState

__all__ = [
    "relax",
    "relax_openmm",
    "damped_integrator",
    "make_context",
    "resolve_platform",
    "ENGINES",
    "PLATFORMS",
    "START_RULES",
]

ENGINES = ("openmm", "reference")
#: OpenMM platforms the engine knows, and the precisions each accepts (None: the
#: platform's only mode). CUDA/OpenCL default to "double": the convergence stage needs
#: forces exact to ~1e-9 kJ/mol/nm, which single-precision force kernels cannot give.
PLATFORMS = {
    "Reference": ("double",),
    "CPU": ("mixed",),
    "CUDA": ("double", "mixed"),
    "OpenCL": ("double", "mixed"),
}
#: Where the convergence stage starts: the end of the damped dynamics, the springs-only
#: solution made ordered, or whichever of the two has the lower energy.
START_RULES = ("auto", "dynamics", "linear")

_EPS = np.finfo(float).eps
#: Default force tolerance in units of gamma * mean degree (the reference uses 1e-10).
DEFAULT_RTOL = 1.0e-9
#: L-BFGS memory of the convergence stage.
_MEMORY = 10
#: Preconditioner refresh period (iterations): the contact curvatures change slowly.
_REFRESH = 5
#: Fraction of a gap that one step may close (order kept strictly, as in the reference).
_TAU = 0.5
#: How often the damped dynamics may divide a failed chunk's step by 4 and redo it.
_RETRIES = 2
#: Force (in units of gamma) below which the coarse stage hands over to the
#: double-precision stage: the CPU platform's single-precision CustomNonbondedForce
#: gives force noise of ~5e-2 kJ/mol/nm at |x| ~ 1e4 nm (FINDINGS).
_SWITCH_FORCE = 1.0
#: Minimum gap of the ordered springs-only start, in units of the cutoff.
_START_GAP = 0.05


def relax(chain, engine: str = "openmm", **options):
    """Relax ``chain`` to its ordered equilibrium.

    Parameters
    ----------
    chain : Chain
    engine : {"openmm", "reference"}
    **options
        Passed to the engine: :func:`~openmm_chain.reference.exact_equilibrium` or
        :func:`relax_openmm`.

    Returns
    -------
    RelaxedState
    """
    check_choice("engine", engine, ENGINES)
    if engine == "reference":
        return exact_equilibrium(chain, **options)
    return relax_openmm(chain, **options)


# --------------------------------------------------------------------------- platforms


def resolve_platform(platform=None, precision=None):
    """Check a platform/precision request and return ``(openmm.Platform, name, precision,
    properties)``.

    ``platform=None`` picks CPU if available, else Reference (CPU is ~5x faster per force
    evaluation at N = 2000 and, with the contact list of the convergence stage, exact to
    double-precision round-off; Reference is double everywhere but its
    CustomNonbondedForce costs ~2.8 ms per evaluation at N = 2000). ``precision=None``
    picks the platform's first entry in :data:`PLATFORMS`.
    """
    import openmm

    available = [openmm.Platform.getPlatform(i).getName()
                 for i in range(openmm.Platform.getNumPlatforms())]
    if platform is None:
        platform = "CPU" if "CPU" in available else "Reference"
    if not isinstance(platform, str):
        raise TypeError(f"platform: expected a platform name, found {type(platform).__name__}")
    check_choice("platform", platform, tuple(PLATFORMS))
    if platform not in available:
        raise ValueError(f"platform: {platform!r} is not available in this OpenMM "
                         f"installation; available: {', '.join(available)}")
    choices = PLATFORMS[platform]
    if precision is None:
        precision = choices[0]
    check_choice("precision", precision, choices)
    plat = openmm.Platform.getPlatformByName(platform)
    props = {}
    if platform in ("CUDA", "OpenCL"):
        props["Precision"] = precision
    return plat, platform, precision, props


def make_context(system, integrator, platform, properties, positions):
    """An ``openmm.Context`` at ``positions`` (n, 3) nm, velocities zero."""
    import openmm

    context = openmm.Context(system, integrator, platform, dict(properties))
    context.setPositions(positions)
    return context


def damped_integrator(dt: float, eta: float, n: int):
    """The paper's Eq. 1, ``m x'' = F - m eta x'``, as an OpenMM ``CustomIntegrator``.

    Per step (the scheme and floating-point order of
    :func:`openmm_chain.reference.damped_dynamics`, a "middle" scheme:
    LangevinMiddleIntegrator at zero temperature)::

        v <- mask (v + dt f / m)
        x <- x + dt/2 v
        v <- exp(-eta dt) v
        x <- x + dt/2 v

    ``mask`` is a per-DOF variable equal to (1, 0, 0) for every particle, so y and z stay
    exactly 0 (1D-constrained motion) whatever the forces.

    Parameters
    ----------
    dt : float, ps
    eta : float, 1/ps
    n : int
        Number of particles (sizes the mask).
    """
    import openmm

    dt = check_float("dt", dt, low=0.0, low_open=True)
    eta = check_float("eta", eta, low=0.0)
    integrator = openmm.CustomIntegrator(dt)
    integrator.addGlobalVariable("a", math.exp(-eta * dt))
    integrator.addPerDofVariable("mask", 0.0)
    integrator.addUpdateContextState()
    integrator.addComputePerDof("v", "mask*(v+dt*f/m)")
    integrator.addComputePerDof("x", "x+0.5*dt*v")
    integrator.addComputePerDof("v", "a*v")
    integrator.addComputePerDof("x", "x+0.5*dt*v")
    integrator.setPerDofVariableByName("mask", [openmm.Vec3(1.0, 0.0, 0.0)] * n)
    return integrator


# ------------------------------------------------------------------- evaluation helpers


class _Evaluator:
    """Energy and x-forces of a Context at 1D positions (the only OpenMM calls of the
    convergence stage)."""

    def __init__(self, context, groups: int, n: int):
        self.context = context
        self.groups = groups
        self.pos = np.zeros((n, 3))
        self.calls = 0

    def __call__(self, x):
        from openmm import unit

        self.pos[:, 0] = x
        self.context.setPositions(self.pos)
        state = self.context.getState(getEnergy=True, getForces=True, groups=self.groups)
        self.calls += 1
        energy = state.getPotentialEnergy().value_in_unit(unit.kilojoule_per_mole)
        forces = state.getForces(asNumpy=True).value_in_unit(
            unit.kilojoule_per_mole / unit.nanometer)
        return float(energy), np.array(forces[:, 0], dtype=float)


def _band_preconditioner(chain, x, guard_gap, guard_k):
    """``z = P^-1 r`` with P the band of the Hessian at ``x`` (all links and contacts
    less than ``bw`` places apart plus the full diagonal, so long links enter through
    their degree), factorised by banded Cholesky in O(n bw^2).

    Why this and not the Jacobi (diagonal) preconditioner: at N = 2000, dmax = 0.9 the
    Jacobi-scaled Hessian at equilibrium still has condition numbers 7e4 (WS), 1.2e5
    (SF), 4.2e5 (EH), because jammed clusters of 10+ masses in contact are stiff chains
    that a diagonal cannot capture; in 1D every contact is band-local, so the band
    captures them exactly. Also returns the force tolerance's round-off floor at ``x``.
    """
    n = chain.n
    i, j, w = chain.edges[:, 0], chain.edges[:, 1], chain.stiffness
    pi_max = None
    if chain.eps > 0:
        pi, pj = pairs_within(x, chain.cutoff)
        if pi.size:
            pi_max = int(np.max(pj - pi))
            c = repulsion_curvature(x[pj] - x[pi], chain.eps, chain.cutoff)
            i, j, w = np.concatenate([i, pi]), np.concatenate([j, pj]), np.concatenate([w, c])
    if guard_gap is not None:
        gi = np.flatnonzero(np.diff(x) < guard_gap)
        if gi.size:
            i, j = np.concatenate([i, gi]), np.concatenate([j, gi + 1])
            w = np.concatenate([w, np.full(gi.size, guard_k)])
    off = j - i
    bw = 3 if pi_max is None else max(3, pi_max)
    bw = max(1, min(n - 1, bw))
    diag = np.bincount(i, w, minlength=n) + np.bincount(j, w, minlength=n)
    ab = np.zeros((bw + 1, n))
    ab[bw] = diag
    inband = off <= bw
    ab[:bw] -= np.bincount((bw - off[inband]) * n + j[inband], w[inband],
                           minlength=bw * n).reshape(bw, n)
    # The Hessian is a Laplacian (translation mode); a relative shift of 1e-10 makes the
    # band positive definite without changing the directions that matter. The
    # translation component of each step is removed by the caller.
    ab[bw] += 1e-10 * float(np.max(diag))
    cb = sla.cholesky_banded(ab, lower=False, check_finite=False)
    # Round-off floor of the forces (as reference.force_tolerance): a pair coordinate is
    # known to eps |x|, so mass k's force is uncertain by eps sum c_kl (|x_k| + |x_l|).
    ax = np.abs(x)
    floor = _EPS * (diag * ax + np.bincount(i, w * ax[j], minlength=n)
                    + np.bincount(j, w * ax[i], minlength=n))
    return (lambda r: sla.cho_solve_banded((cb, False), r, check_finite=False)), \
        float(np.max(floor))


def _one_blas_thread():
    """Limit BLAS/LAPACK to one thread (if threadpoolctl is installed).

    Why: OpenBLAS's threaded banded Cholesky (``pbtrf``) at n = 2000, bandwidth 20 takes
    ~200-400 ms on a loaded 2-core machine and 0.3 ms on one thread (measured); these
    factorisations are far too small to gain from threads.
    """
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - threadpoolctl comes with PyTables' blosc2
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _default_tolerance(chain, floor):
    """``max(DEFAULT_RTOL gamma <degree>, 8 floor)`` (the reference's rule, rtol 1e-9)."""
    return max(DEFAULT_RTOL * chain.gamma * 2.0 * chain.m / chain.n, 8.0 * floor)


class _LBFGS:
    """Preconditioned L-BFGS on the ordered region, with an order-keeping step rule.

    Each step is the two-loop L-BFGS direction with ``H0 = P^-1`` (the band
    preconditioner), translation removed, shortened so that no gap closes by more than
    ``_TAU`` of itself (the order is kept by construction, as in the reference solver),
    then backtracked until the Armijo condition holds (or the decrease is below the
    round-off ``noise`` of the energy, where full steps are taken).
    """

    def __init__(self, chain, guard_gap, guard_k):
        self.chain = chain
        self.guard_gap = guard_gap
        self.guard_k = guard_k
        self.S, self.Y = [], []
        self.pinv = None
        self.floor = 0.0

    def refresh(self, x):
        self.pinv, self.floor = _band_preconditioner(self.chain, x, self.guard_gap,
                                                     self.guard_k)

    def direction(self, g):
        q = g.copy()
        alphas = []
        for s, y in zip(reversed(self.S), reversed(self.Y)):
            a = (s @ q) / (y @ s)
            alphas.append(a)
            q -= a * y
        r = self.pinv(q)
        for (s, y), a in zip(zip(self.S, self.Y), reversed(alphas)):
            b = (y @ r) / (y @ s)
            r += s * (a - b)
        d = -r
        d -= d.mean()
        if g @ d >= 0:  # memory spoilt (e.g. by a noisy force): restart from P^-1
            self.S, self.Y = [], []
            d = -self.pinv(g)
            d -= d.mean()
        return d

    def update(self, s, y):
        if s @ y > 1e-300:
            self.S.append(s)
            self.Y.append(y)
            if len(self.S) > _MEMORY:
                self.S.pop(0)
                self.Y.pop(0)


# ----------------------------------------------------------------------------- engine


def _ordered_linear_start(chain):
    """The springs-only equilibrium (paper Eq. 6) made ordered: the nearest sequence in
    the L2 sense whose gaps are all >= ``_START_GAP * cutoff`` (isotonic regression of
    ``x_lin - g i``), centre of mass kept."""
    from scipy.optimize import isotonic_regression

    x_lin, _ = linear_equilibrium(chain)
    gap = _START_GAP * chain.cutoff
    ramp = gap * np.arange(chain.n)
    x = isotonic_regression(x_lin - ramp).x + ramp
    return x + (chain.x0.mean() - x.mean())


def relax_openmm(
    chain,
    *,
    platform=None,
    precision=None,
    threads=None,
    dt: float = 0.01,
    eta: float = 1.0,
    steps: int = 500,
    report_interval: int = 50,
    tolerance=None,
    max_iterations: int = 20000,
    start: str = "auto",
    trajectory=None,
    overwrite: bool = False,
    keep_frames: bool = False,
    progress: bool = False,
    raise_on_failure: bool = False,
    guard_gap=None,
    guard_k: float = DEFAULT_GUARD_K,
    masses=None,
):
    """Relax ``chain`` with OpenMM: damped dynamics, convergence, LocalEnergyMinimizer.

    Parameters
    ----------
    chain : Chain
    platform : {"Reference", "CPU", "CUDA", "OpenCL"}, optional
        Default: CPU if available, else Reference (see :func:`resolve_platform`).
    precision : str, optional
        "double" or "mixed" for CUDA/OpenCL (default "double"); Reference is "double",
        CPU "mixed" (single-precision nonbonded kernel, double bonded ones).
    threads : int, optional
        CPU threads (platform property "Threads"); default: OpenMM's choice.
    dt : float, ps
        Time step of the damped dynamics (0.01 is stable with the repulsion; 0.05 is not,
        FINDINGS).
    eta : float, 1/ps
        Viscosity of the paper's Eq. 1 (unit masses).
    steps : int
        Damped-dynamics steps (stage a). 0 skips the dynamics.
    report_interval : int
        Steps between trajectory frames.
    tolerance : float, kJ/mol/nm, optional
        Largest |force| allowed on any mass at the returned state. Default:
        ``max(1e-9 gamma <degree>, 8 x round-off floor)``
        (:func:`openmm_chain.reference.force_tolerance` with rtol 1e-9).
    max_iterations : int
        Iterations allowed to the convergence stage (and to the minimiser).
    start : {"auto", "dynamics", "linear"}
        Where the convergence stage starts (see Notes).
    trajectory : path, optional
        Trajectory file (``.h5`` HDF5, default format, or ``.dcd``), checked before any
        work; the start (t = 0), frames every ``report_interval`` steps of the dynamics,
        and the final state (stamped one interval after the dynamics' end).
    overwrite : bool
        Replace an existing trajectory file.
    keep_frames : bool
        Also return the frames in ``info["times"]`` (ps) and ``info["frames"]`` (nm).
    progress : bool
        Show a tqdm progress bar over the steps and stages.
    raise_on_failure : bool
        Raise :class:`~openmm_chain.errors.ConvergenceError` (no convergence, NaN) or
        :class:`~openmm_chain.errors.OrderingError` (order lost, guard active) instead of
        returning ``converged=False``.
    guard_gap, guard_k, masses
        Passed to :func:`~openmm_chain.openmm_system.build_system`. Masses change the
        dynamics only, not the equilibrium.

    Returns
    -------
    RelaxedState
        ``engine="openmm"``, ``method="damped+lbfgs"``, with ``platform``, ``precision``,
        ``steps``, ``wall_time``; ``info["stages"]`` holds the time and iterations of each
        stage, ``info["start"]`` the start chosen, ``info["max_abs_yz"]`` the largest
        |y| or |z| of the final positions (exactly 0).

    Raises
    ------
    ValueError
        Bad platform, precision, dt, tolerance, steps or trajectory path.
    ConvergenceError, OrderingError
        With ``raise_on_failure=True``, as above.

    Notes
    -----
    Stages, and why:

    (a) **Damped dynamics** (paper Eq. 1) from ``chain.x0`` with
        :func:`damped_integrator`, on the full System; frames go to the trajectory.
        This is the paper's physics; with dt = 0.01 it relaxes slowly (FINDINGS: 20,000
        steps leave the energy far above the minimum), so it is not relied on for the
        equilibrium.
    (b) **Convergence**: preconditioned L-BFGS (:class:`_LBFGS`), driven from Python with
        energies and forces from the OpenMM Context. Masses are free when only the
        equilibrium is wanted, so the preconditioner is chosen for speed: the band of the
        Hessian (banded Cholesky, refreshed every few iterations). Measured at N = 2000,
        dmax = 0.9: 160-520 iterations from the ordered springs-only start, against an
        estimated 3,000-7,000 for a Jacobi-preconditioned damped integrator (its
        condition numbers are 7e4-4e5) and ~16,000 for plain L-BFGS (FINDINGS). The step
        rule never closes a gap by more than half, so the order is kept by construction;
        the order guard is a second line of defence that is never reached.
        It runs in two parts: *coarse*, on the full System, until max |F| < ``gamma``
        (the CPU CustomNonbondedForce's single precision, force noise ~5e-2 kJ/mol/nm at
        |x| ~ 1e4 nm, is harmless there); then *fine*, on a System without the
        CustomNonbondedForce whose repulsion is a double-precision CustomBondForce on
        every pair ``(i, i + m)``, ``m <= M`` (:class:`_FineContext`): the order is fixed,
        so that list holds every pair within the cutoff as long as each
        ``x[i + M + 1] - x[i]`` exceeds it, which is checked at every evaluation (the
        System is rebuilt with a larger ``M`` when not). So the forces the tolerance is
        judged on are double precision on CPU as on Reference.
        The start is ``start``: "dynamics" (end of stage a), "linear" (the springs-only
        solution of :func:`~openmm_chain.reference.linear_equilibrium` made ordered with
        a minimum gap), "auto" (the lower-energy of the two; nearly always "linear", which
        cuts the iterations by 2-3x).

    Measured (2-core shared machine, CPU platform, 1 thread, WS k = 6, p = 0.7,
    dmax = 0.9, 500 dynamics steps): N = 2000 in ~1 s (0.4 s dynamics, 0.5 s coarse,
    0.1 s fine), max |dx| ~ 1e-8 of the spacing from the exact solver. The damped
    dynamics of hub-dominated networks (scale-free, End-Hub) are violent at unit masses
    (a hub starts with a force of ~560 kJ/mol/nm at N = 2000): a chunk that gives NaN or
    a swap is redone with dt/4 and dt/16; if that fails too the dynamics stop with a
    warning (recorded in ``info["stages"]["dynamics"]["error"]``) and the convergence
    starts from the ordered linear start. The equilibrium does not depend on it.
    (c) ``openmm.LocalEnergyMinimizer.minimize`` on the fine Context to the RMS force
        ``tolerance / sqrt(3)`` (below which max |F| <= tolerance is possible); it returns
        at once when (b) converged, and finishes the job when (b) ran out of iterations.
    (d) **Check** in double precision with
        :func:`~openmm_chain.potentials.energy_and_forces` (all pairs, NumPy): finite,
        max |F| <= tolerance, ordered, every gap above the guard gap (the guard did no
        work). Otherwise ``converged=False`` (or an exception).
    """
    t_start = time.perf_counter()
    import openmm

    from .trajectory import TrajectoryWriter

    dt = check_float("dt", dt, low=0.0, low_open=True)
    eta = check_float("eta", eta, low=0.0)
    steps = check_int("steps", steps, minimum=0)
    report_interval = check_int("report_interval", report_interval, minimum=1)
    max_iterations = check_int("max_iterations", max_iterations, minimum=1)
    check_choice("start", start, START_RULES)
    if tolerance is not None:
        tolerance = check_float("tolerance", tolerance, low=0.0, low_open=True)
    if threads is not None:
        threads = check_int("threads", threads, minimum=1)
    plat, platform_name, precision, props = resolve_platform(platform, precision)
    if threads is not None:
        if platform_name != "CPU":
            raise ValueError(f"threads: only the CPU platform has threads, found platform "
                             f"{platform_name!r}")
        props["Threads"] = str(threads)
    writer = None
    if trajectory is not None:
        writer = TrajectoryWriter(trajectory, chain, overwrite=overwrite)  # checks the path

    g0 = default_guard_gap(chain.spacing) if guard_gap is None else guard_gap
    g0 = None if g0 is False else float(g0)
    stages = {}
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=steps, desc="dynamics", unit="step", leave=False)
    times, frames = [], []
    try:
        # (a) damped dynamics ------------------------------------------------------
        t0 = time.perf_counter()
        full = build_system(chain, guard_gap=guard_gap, guard_k=guard_k, masses=masses)
        x_dyn, dyn_error, done, refined = chain.x0.copy(), None, 0, 0
        if writer is not None:
            writer.write(chain.x0, 0.0)  # the prestrained start, t = 0
        if keep_frames:
            times.append(0.0)
            frames.append(chain.x0.copy())
        if steps:
            integ = damped_integrator(dt, eta, chain.n)
            context = make_context(full.system, integ, plat, props, full.positions)
            while done < steps:
                chunk = min(report_interval, steps - done)
                x, dyn_error, level = _dynamics_chunk(context, integ, chunk, dt, eta)
                refined += level > 0
                if dyn_error:
                    break
                done += chunk
                x_dyn = x
                if writer is not None:
                    writer.write(x, done * dt)
                if keep_frames:
                    times.append(done * dt)
                    frames.append(x)
                if bar is not None:
                    bar.update(chunk)
            del context, integ
        stages["dynamics"] = {"steps": done, "time": time.perf_counter() - t0,
                              "error": dyn_error, "refined_chunks": refined}
        if dyn_error:
            warnings.warn(f"relax_openmm: the damped dynamics failed ({dyn_error}); "
                          f"try a smaller dt. Continuing from the ordered linear start.",
                          RuntimeWarning, stacklevel=2)

        # (b) convergence -----------------------------------------------------------
        if bar is not None:
            bar.set_description("converge")
        t0 = time.perf_counter()
        x_lin = _ordered_linear_start(chain) if start in ("auto", "linear") else None
        dyn_usable = dyn_error is None and is_ordered(x_dyn)
        if start == "dynamics" and not dyn_usable:
            x_lin = _ordered_linear_start(chain)
        if start == "linear" or x_lin is not None and not dyn_usable:
            chosen = "linear"
        elif start == "dynamics":
            chosen = "dynamics"
        else:
            e_dyn = energy_and_forces(chain, x_dyn, guard_gap=False)[0]
            e_lin = energy_and_forces(chain, x_lin, guard_gap=False)[0]
            chosen = "linear" if e_lin < e_dyn else "dynamics"
        x = x_lin if chosen == "linear" else x_dyn
        x = x + (chain.x0.mean() - x.mean())
        t_start_choice = time.perf_counter() - t0

        blas = _one_blas_thread()
        blas.__enter__()
        solver = _LBFGS(chain, g0, guard_k)
        integ_b = openmm.VerletIntegrator(dt)  # never stepped: a Context needs one
        integ_b.setIntegrationForceGroups(
            {full.groups[k] for k in ("springs", "repulsion", "guard")})
        ctx_b = make_context(full.system, integ_b, plat, props, full.positions)
        coarse = _Evaluator(ctx_b, full.group_mask("springs", "repulsion", "guard"), chain.n)
        x, info_coarse = _minimise(solver, coarse, x, chain, tolerance, g0,
                                   switch=_SWITCH_FORCE * chain.gamma,
                                   max_iterations=max_iterations, noise=_cpu_noise(plat),
                                   bar=bar)
        del ctx_b
        info_coarse["time"] = time.perf_counter() - t0
        info_coarse["start_time"] = t_start_choice
        stages["coarse"] = info_coarse

        t0 = time.perf_counter()
        fine = _FineContext(chain, x, plat, props, guard_gap, guard_k, masses, dt)
        x, info_fine = _minimise(solver, fine, x, chain, tolerance, g0, switch=None,
                                 max_iterations=max(1, max_iterations
                                                    - info_coarse["iterations"]),
                                 noise=0.0, bar=bar)
        info_fine["rebuilds"] = fine.rebuilds
        info_fine["contact_pairs"] = int(fine.pairs.shape[0])
        info_fine["time"] = time.perf_counter() - t0
        stages["fine"] = info_fine
        blas.__exit__(None, None, None)
        tol = info_fine["tolerance"]

        # (c) LocalEnergyMinimizer --------------------------------------------------
        if bar is not None:
            bar.set_description("minimize")
        t0 = time.perf_counter()
        x_before = x.copy()
        fine.ensure(x)
        ctx = fine.context
        pos = np.zeros((chain.n, 3))
        pos[:, 0] = x
        ctx.setPositions(pos)
        counter = _CountingReporter()
        try:
            openmm.LocalEnergyMinimizer.minimize(ctx, tol / math.sqrt(3.0), max_iterations,
                                                 counter)
            min_error = None
        except openmm.OpenMMException as exc:
            min_error = str(exc)
        final = ctx.getState(getPositions=True).getPositions(asNumpy=True)._value
        final = np.array(final, dtype=float)
        max_abs_yz = float(np.max(np.abs(final[:, 1:]))) if np.all(np.isfinite(final)) \
            else float("nan")
        x_min = final[:, 0]
        stages["minimizer"] = {"iterations": counter.iterations,
                               "time": time.perf_counter() - t0, "error": min_error}

        # (d) double-precision check ------------------------------------------------
        t0 = time.perf_counter()
        x, energy, fmax, choice = _best_state(chain, [x_min, x_before], g0)
        stages["minimizer"]["kept"] = choice == 0
        x = x + (chain.x0.mean() - x.mean())
        energy, forces = energy_and_forces(chain, x, guard_gap=False)
        _, forces_g = energy_and_forces(chain, x, guard_gap=g0 if g0 is not None else False,
                                        guard_k=guard_k)
        finite = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(forces_g)))
        fmax = float(np.max(np.abs(forces_g))) if finite else float("nan")
        ordered = finite and is_ordered(x)
        gap = min_gap(x) if finite else float("nan")
        guard_idle = ordered and (g0 is None or gap > g0)
        converged = bool(finite and ordered and guard_idle and fmax <= tol)
        stages["check"] = {"time": time.perf_counter() - t0}

        if writer is not None:
            if finite:
                writer.write(x, (done + report_interval) * dt)
            writer.close()
            writer = None
        if keep_frames and finite:
            times.append((done + report_interval) * dt)
            frames.append(x.copy())
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    finally:
        if bar is not None:
            bar.close()

    iterations = (stages["coarse"]["iterations"] + stages["fine"]["iterations"]
                  + stages["minimizer"]["iterations"])
    info = {"stages": stages, "start": chosen, "max_abs_yz": max_abs_yz,
            "guard_gap": g0, "threads": threads}
    if keep_frames:
        info["times"] = np.array(times)
        info["frames"] = np.array(frames) if frames else np.empty((0, chain.n))
    state = RelaxedState(
        x=x if finite else np.full(chain.n, np.nan),
        energy=float(energy) if finite else float("nan"),
        max_force=fmax,
        force_tolerance=float(tol),
        iterations=int(iterations),
        converged=converged,
        ordered=bool(ordered),
        min_gap=float(gap),
        delta_rg2=delta_rg2(chain.x0, x) if finite else float("nan"),
        engine="openmm",
        method="damped+lbfgs",
        wall_time=time.perf_counter() - t_start,
        platform=platform_name,
        precision=precision,
        steps=int(done),
        contacts=int(pairs_within(x, chain.cutoff)[0].size) if finite and chain.eps > 0
        else 0,
        info=info,
    )
    if raise_on_failure and not converged:
        where = f"platform {platform_name} ({precision})"
        if not finite:
            raise ConvergenceError(f"relax_openmm: NaN positions or forces on {where}; "
                                   f"try platform='Reference' or a smaller dt")
        if not ordered:
            raise OrderingError(f"relax_openmm: masses passed each other (min gap "
                                f"{gap:.3g} nm) on {where}; try a larger guard_k")
        if not guard_idle:
            raise OrderingError(f"relax_openmm: the order guard is active at the final "
                                f"state (min gap {gap:.3g} nm <= guard gap {g0:.3g} nm); "
                                f"try a smaller guard_gap")
        raise ConvergenceError(
            f"relax_openmm: max force {fmax:.3e} > tolerance {tol:.3e} kJ/mol/nm after "
            f"{iterations} iterations on {where}; try max_iterations={2 * max_iterations}, "
            f"a larger tolerance or platform='Reference'")
    return state


def _dynamics_chunk(context, integ, chunk, dt, eta):
    """Advance ``chunk`` steps of ``dt``; if that gives NaN or a swap, restore the state
    and redo the chunk with the step divided by 4 (4x the steps), up to ``_RETRIES``
    times. The scheme stays the paper's, only finer in time: collisions of masses driven
    by hubs (End-Hub: 560 kJ/mol/nm on one unit mass at the start, N = 2000) are not
    resolved by dt = 0.01 nor even 0.001, while a Watts-Strogatz chain is (FINDINGS).

    Returns ``(x, error, level)``: positions, None or a message, refinements used.
    """
    import openmm

    saved = context.getState(getPositions=True, getVelocities=True)
    error = None
    for level in range(_RETRIES + 1):
        if level:
            context.setState(saved)
            integ.setStepSize(dt / 4**level)
            integ.setGlobalVariableByName("a", math.exp(-eta * dt / 4**level))
        try:
            integ.step(chunk * 4**level)
            pos = context.getState(getPositions=True).getPositions(asNumpy=True)._value
            x = np.array(pos[:, 0], dtype=float)
            if not np.all(np.isfinite(x)):
                error = "NaN positions"
            elif not is_ordered(x):
                error = "masses passed each other"
            else:
                error = None
        except openmm.OpenMMException as exc:  # e.g. "Particle coordinate is NaN"
            error = str(exc).split(".")[0]
        if error is None:
            break
    if level:
        integ.setStepSize(dt)
        integ.setGlobalVariableByName("a", math.exp(-eta * dt))
    if error is not None:
        error = f"{error} even with dt/{4**_RETRIES}"
        return None, error, level
    return x, None, level


def _cpu_noise(platform) -> float:
    """Relative energy noise of a platform's evaluation (CPU/GPU nonbonded kernels work in
    single precision); used as the round-off floor of the coarse line search."""
    return 0.0 if platform.getName() == "Reference" else 1e-6


class _CountingReporter:
    """A MinimizationReporter that counts iterations (report must return a bool)."""

    def __new__(cls):
        import openmm

        class Reporter(openmm.MinimizationReporter):
            iterations = 0

            def report(self, iteration, x, grad, args):
                self.iterations = iteration + 1
                return False

        return Reporter()


class _FineContext:
    """Evaluator on a System whose repulsion is a double-precision CustomBondForce.

    The order never changes during the convergence stage, so every pair within the
    cutoff is one of the pairs ``(i, i + m)`` with ``m <= M``, as long as every
    ``x[i + M + 1] - x[i]`` exceeds the cutoff. The System lists all those pairs
    (``n M`` bonds; those beyond the cutoff contribute exactly 0) and has no
    CustomNonbondedForce, so every force it computes is double precision on every
    platform that has double bonded kernels. :meth:`ensure` checks the condition at each
    evaluation (O(n)) and rebuilds with a larger ``M`` when it fails (rare: M only grows
    when new masses jam into a cluster).
    """

    def __init__(self, chain, x, platform, props, guard_gap, guard_k, masses, dt):
        self.chain, self.platform, self.props = chain, platform, props
        self.guard_gap, self.guard_k, self.masses, self.dt = guard_gap, guard_k, masses, dt
        self.rebuilds = -1
        self.calls = 0
        self.M = 0
        self._build(x)

    def _needed(self, x):
        m = 0
        while m + 1 < x.size and np.min(x[m + 1:] - x[:-(m + 1)]) < self.chain.cutoff:
            m += 1
        return m

    def _build(self, x):
        import openmm

        # One spare offset, so a cluster that gains one mass does not force a rebuild.
        self.M = min(self._needed(x) + 1, self.chain.n - 1)
        n = self.chain.n
        pairs = [np.c_[np.arange(n - m), np.arange(m, n)] for m in range(1, self.M + 1)]
        self.pairs = np.concatenate(pairs) if pairs else np.empty((0, 2), dtype=np.int64)
        cs = build_system(self.chain, guard_gap=self.guard_gap, guard_k=self.guard_k,
                          masses=self.masses, contact_pairs=self.pairs, nonbonded=False)
        integ = openmm.VerletIntegrator(self.dt)  # never stepped: a Context needs one
        self.context = make_context(cs.system, integ, self.platform, self.props,
                                    cs.positions)
        self.integrator = integ
        self.evaluate = _Evaluator(self.context, cs.group_mask(), self.chain.n)
        self.rebuilds += 1

    def ensure(self, x):
        m = self.M + 1
        if m < x.size and np.min(x[m:] - x[:-m]) < self.chain.cutoff:
            self._build(x)

    def __call__(self, x):
        self.ensure(x)
        self.calls += 1
        return self.evaluate(x)


def _minimise(solver, evaluate, x, chain, tolerance, guard_gap, *, switch, max_iterations,
              noise, bar):
    """Run :class:`_LBFGS` with ``evaluate`` until max |F| <= tolerance (or < switch)."""
    energy, forces = evaluate(x)
    evaluations = 1
    iterations = 0
    status = "max_iterations"
    tol = tolerance
    stalls = 0
    while iterations < max_iterations:
        if not (np.isfinite(energy) and np.all(np.isfinite(forces))):
            status = "nan"
            break
        if iterations % _REFRESH == 0:
            solver.refresh(x)
            if tolerance is None:
                tol = _default_tolerance(chain, solver.floor)
        fmax = float(np.max(np.abs(forces)))
        if fmax <= tol:
            status = "converged"
            break
        if switch is not None and fmax < switch:
            status = "switch"
            break
        g = -forces
        d = solver.direction(g)
        slope = float(g @ d)
        dg = np.diff(d)
        closing = dg < 0
        alpha = 1.0
        if np.any(closing):
            alpha = min(1.0, _TAU * float(np.min(np.diff(x)[closing] / -dg[closing])))
        floor = max(64 * np.finfo(float).eps, noise) * max(abs(energy), 1.0)
        while True:
            x_new = x + alpha * d
            e_new, f_new = evaluate(x_new)
            evaluations += 1
            if e_new <= energy + 1e-4 * alpha * slope:
                break
            if abs(alpha * slope) < floor or not np.isfinite(e_new):
                break  # below the round-off of E: accept (or report the NaN next loop)
            alpha *= 0.5
        if e_new > energy + floor:
            stalls += 1
            if switch is not None and stalls >= 3:
                status = "noise"  # the coarse evaluation's noise: hand over
                break
        solver.update(x_new - x, forces - f_new)
        x, energy, forces = x_new, e_new, f_new
        iterations += 1
    if tolerance is None:
        solver.refresh(x)
        tol = _default_tolerance(chain, solver.floor)
    return x, {"iterations": iterations, "evaluations": evaluations, "status": status,
               "max_force": float(np.max(np.abs(forces))), "tolerance": tol}


def _best_state(chain, candidates, guard_gap):
    """The candidate with the smallest double-precision max |F| among the finite, ordered
    ones (the minimiser's result first; the state before it if the minimiser made it
    worse)."""
    best = None
    for k, x in enumerate(candidates):
        if not np.all(np.isfinite(x)) or not is_ordered(x):
            continue
        energy, forces = energy_and_forces(chain, x, guard_gap=False)
        fmax = float(np.max(np.abs(forces)))
        if best is None or fmax < best[2]:
            best = (x, energy, fmax, k)
    if best is None:
        return candidates[0], float("nan"), float("nan"), 0
    return best
