"""The OpenMM engine: platforms, the OpenMM evaluator, and its stages.

Contract: :func:`run_openmm` relaxes a chain with OpenMM and returns an
:class:`~openmm_chain.state.EngineResult` for :func:`openmm_chain.relax.relax` to check.
Every energy and force the convergence is judged on comes from an OpenMM Context; the
minimiser is the same one the reference engine uses (:func:`openmm_chain.newton.minimize`),
fed by :class:`PairListEvaluator`.

Stages, and why (measured on a shared 2-core machine, CPU platform, WS k = 6, p = 0.7,
dmax = 0.9):

(a) **Damped dynamics** (paper Eq. 1, :mod:`openmm_chain.dynamics`) on the full System
    (springs, CustomNonbondedForce repulsion, order guard), only when frames are wanted
    (``steps=None``: a reporter with ``wants_frames``): the equilibrium does not depend on
    the path, and with dt = 0.01 the dynamics relax slowly (20,000 steps leave the energy
    far above the minimum; 500 steps were half the engine's time). Substeps where
    collisions need them, within a budget (:func:`~openmm_chain.dynamics.substep_budget`).
(b) **Newton**: the gap-bounded damped Newton step with every energy and force from the
    OpenMM Context; the Hessian products and the band preconditioner are NumPy (the
    Hessian is known in closed form). 10-35 steps from ``x0`` for every network and
    N = 500..1e5 (L-BFGS: 67-520 iterations). OpenMM's own ``LocalEnergyMinimizer`` from
    ``x0`` loses the order or gives NaN in every case measured: L-BFGS line-search steps
    jump across the short-range barrier, and nothing in OpenMM caps the step length.
(c) ``openmm.LocalEnergyMinimizer.minimize`` on the same Context to the RMS force
    ``tolerance / sqrt(3)`` (below which max |F| <= tolerance is possible): it returns at
    once when (b) converged and finishes the job when (b) ran out of iterations.
    The better of the states before and after it (double-precision max |F|) is kept.

One System, no single-precision phase: the repulsion of stage (b) is a double-precision
CustomBondForce on a pair list grown as contacts form (:class:`PairListEvaluator`,
complete by construction, checked at each evaluation), so nothing runs on the CPU
platform's single-precision CustomNonbondedForce (relative force error ~1e-5 at
N = 4000, worse at contact, where L-BFGS stalled at max |F| ~5e-2).

Units: nm, ps, kJ/mol, amu.
"""

from __future__ import annotations

import math
import os
import time
import warnings

import numpy as np

from ._validate import check_choice, check_float, check_int
from .chain import recentre
from .dynamics import damped_integrator, run_dynamics, substep_budget
from .newton import DEFAULT_MAX_ITERATIONS, minimize
from .observables import is_ordered
from .openmm_system import build_system, with_contacts
from .potentials import (
    DEFAULT_GUARD_K,
    contact_gap,
    energy_and_forces,
    resolve_guard_gap,
)
from .reference import blas_one_thread, linear_equilibrium
from .reporters import Frame, emit
from .state import EngineResult

__all__ = [
    "run_openmm",
    "PairListEvaluator",
    "resolve_platform",
    "make_context",
    "roundoff",
    "PLATFORMS",
    "START_RULES",
    "TRAJECTORY_STEPS",
    "THREADS_MIN_N",
    "set_cpu_threads",
    "SKIN",
]

#: OpenMM platforms the engine knows, and the precisions each accepts (the first is the
#: default). CUDA/OpenCL default to "double": the Newton stage judges convergence on
#: forces exact to ~1e-9 kJ/mol/nm, which float32 force kernels cannot give. In "mixed"
#: the force kernels, the contacts CustomBondForce included, are float32 on positions
#: of |x| up to 5N nm: the tolerance then follows the float32 round-off floor
#: (~1e-2 kJ/mol/nm at N = 2000 for stiff contacts), so expect positions good to
#: ~1e-4..1e-3 of the spacing, not the double-precision 1e-8 (not measured here: no GPU
#: on the development machine). "mixed" is the faster choice for long trajectories.
PLATFORMS = {
    "Reference": ("double",),
    "CPU": ("mixed",),
    "CUDA": ("double", "mixed"),
    "OpenCL": ("double", "mixed"),
}
#: Where the Newton stage starts: the end of the damped dynamics, the springs-only
#: solution made ordered, or whichever of the two has the lower energy.
START_RULES = ("auto", "dynamics", "linear")
#: Below this N the CPU platform runs on one thread unless told otherwise (see
#: ``threads`` in :func:`run_openmm`).
THREADS_MIN_N = 20000
#: Damped-dynamics steps when frames are wanted and ``steps`` is not given.
TRAJECTORY_STEPS = 500
#: Pair-list skin of the Newton stage, in units of the cutoff: pairs within
#: ``(1 + SKIN) cutoff`` are listed, so small moves need no new Context.
SKIN = 0.2
#: Minimum gap of the ordered springs-only start, in units of the cutoff.
_START_GAP = 0.05
_EPS = np.finfo(float).eps


# --------------------------------------------------------------------------- platforms


def set_cpu_threads(props: dict, platform_name: str, threads, *, one_thread: bool) -> None:
    """Set the CPU platform's ``Threads`` property in ``props``: ``threads`` where given
    (CPU platform only), else one thread where ``one_thread`` and the user has not set
    ``OPENMM_CPU_THREADS``; otherwise OpenMM's default (all cores).

    Raises
    ------
    ValueError
        ``threads`` given for a platform other than CPU, or not a positive integer.
    """
    if threads is not None:
        threads = check_int("threads", threads, minimum=1)
        if platform_name != "CPU":
            raise ValueError(f"threads: only the CPU platform has threads, found platform "
                             f"{platform_name!r}")
        props["Threads"] = str(threads)
    elif platform_name == "CPU" and one_thread and "OPENMM_CPU_THREADS" not in os.environ:
        props["Threads"] = "1"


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
    if precision not in choices:
        raise ValueError(f"precision: platform {platform} accepts "
                         f"{', '.join(repr(c) for c in choices)}, found {precision!r}")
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


def roundoff(platform_name: str, precision: str) -> float:
    """Unit round-off of the force kernels the Newton stage uses: float64 everywhere
    (bonded forces are double on CPU) except CUDA/OpenCL in mixed precision, whose
    force kernels are float32 (2^-24)."""
    return 2.0**-24 if platform_name in ("CUDA", "OpenCL") and precision == "mixed" \
        else _EPS


def _kernel_precision(platform_name: str, precision: str) -> str:
    """"mixed" where the Newton stage's force kernels are float32, else "double"."""
    return "mixed" if roundoff(platform_name, precision) > _EPS else "double"


# --------------------------------------------------------------------------- evaluator


class PairListEvaluator:
    """Energy and x-forces of the chain from one OpenMM Context, all in double precision.

    The System (:func:`~openmm_chain.openmm_system.build_system` with
    ``nonbonded=False``) has the springs, the order guard and the repulsion as the
    double-precision ``contacts`` CustomBondForce on a *pair list*. While the masses stay
    in order (the Newton steps keep them so), the partners of mass ``i`` closer than a
    distance ``d`` are the masses ``i + 1 .. hi_i(d)`` with ``hi_i = searchsorted(x,
    x_i + d) - 1``, so the list is stored as ``hi`` (one int per mass): it holds every
    pair within ``cutoff + skin`` of any state it was extended at. Each evaluation checks
    in O(n log n) that every pair within the cutoff is in the list and, if not, extends it
    (:func:`~openmm_chain.openmm_system.with_contacts`: only the new pairs are added,
    in place) and makes a new Context. Pairs beyond the cutoff contribute exactly 0 (the
    law's ``step``), so the list only grows. The result is the full model's energy and
    forces to round-off, on CPU as on Reference.

    The guard group is left out of an evaluation when every gap exceeds the guard gap
    (it is then exactly zero, and its CustomCompoundBondForce costs ~1/3 of the springs).

    Parameters
    ----------
    chain : Chain
    x : ndarray, shape (n,), nm
        Ordered state the list is first made at.
    platform, properties
        ``openmm.Platform`` and its properties (:func:`resolve_platform`).
    guard_gap : float, None or False, nm
        As in :func:`~openmm_chain.openmm_system.build_system`.
    guard_k : float, kJ/mol/nm^2
    masses : float or array_like, optional
    skin : float, nm
        Extra range of the list beyond the cutoff.
    """

    def __init__(self, chain, x, platform, properties, guard_gap, guard_k, masses, skin):
        import openmm
        from openmm import unit

        self.chain, self.platform, self.props = chain, platform, dict(properties)
        self.g0 = resolve_guard_gap(chain, guard_gap)
        self.cs = build_system(chain, guard_gap=False if self.g0 is None else self.g0,
                               guard_k=guard_k, masses=masses, nonbonded=False)
        self.hi = np.arange(chain.n)
        self.reach = chain.cutoff + skin
        # a pair at exactly the cutoff has zero energy and force; the slack only adds
        # candidates, so round-off in x_j - x_i cannot drop a contributing pair
        self.rc = chain.cutoff * (1.0 + 1e-12)
        self.pos = np.zeros((chain.n, 3))
        self.context = None
        self.rebuilds = -1
        self.calls = 0
        self._integrator_cls = openmm.VerletIntegrator
        self._kj = unit.kilojoule_per_mole
        self._kjnm = unit.kilojoule_per_mole / unit.nanometer
        self._extend(x)

    def _last_within(self, x, d):
        return np.searchsorted(x, x + d, side="left") - 1

    def _extend(self, x):
        n = self.chain.n
        hi = np.maximum(self.hi, self._last_within(x, self.reach)) if self.chain.eps > 0 \
            else self.hi
        count = hi - self.hi
        total = int(count.sum())
        if total or self.context is None:
            first = np.repeat(np.arange(n), count)
            offset = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
            pairs = np.c_[first, self.hi[first] + 1 + offset]
            self.context = None  # the old Context goes before the System changes
            self.cs = with_contacts(self.cs, pairs)
            self.hi = hi
            # a Context needs an integrator; this one is never stepped
            self.integrator = self._integrator_cls(0.001)
            self.context = make_context(self.cs.system, self.integrator, self.platform,
                                        self.props, self.cs.xyz)
            self.mask_all = self.cs.group_mask()
            self.mask_free = self.cs.group_mask(*(k for k in self.cs.present if k != "guard"))
            self.rebuilds += 1

    def ensure(self, x):
        """Extend the list if a pair within the cutoff at ``x`` is missing from it."""
        if self.chain.eps > 0 and np.any(self._last_within(x, self.rc) > self.hi):
            self._extend(x)

    def __call__(self, x):
        gaps = np.diff(x)
        if not (np.all(np.isfinite(x)) and np.all(gaps > 0)):
            # cannot happen from the order-keeping steps; never evaluate a swapped state
            return float("nan"), np.full(x.size, np.nan)
        self.ensure(x)
        guard_idle = self.g0 is None or float(gaps.min()) > self.g0
        self.pos[:, 0] = x
        self.context.setPositions(self.pos)
        state = self.context.getState(getEnergy=True, getForces=True,
                                      groups=self.mask_free if guard_idle else self.mask_all)
        self.calls += 1
        energy = state.getPotentialEnergy().value_in_unit(self._kj)
        forces = state.getForces(asNumpy=True).value_in_unit(self._kjnm)
        return float(energy), np.array(forces[:, 0], dtype=float)


# ---------------------------------------------------------------------------- stages


def _ordered_linear_start(chain):
    """The springs-only equilibrium (paper Eq. 6) made ordered: the nearest sequence in
    the L2 sense whose gaps are all >= ``_START_GAP * cutoff`` (isotonic regression of
    ``x_lin - g i``), centre of mass kept."""
    from scipy.optimize import isotonic_regression

    x_lin, _ = linear_equilibrium(chain)
    gap = _START_GAP * chain.cutoff
    ramp = gap * np.arange(chain.n)
    x = isotonic_regression(x_lin - ramp).x + ramp
    return recentre(x, chain.x0)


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


def polish(evaluate, x, tolerance, max_iterations):
    """``openmm.LocalEnergyMinimizer`` on the evaluator's Context from ``x`` to the RMS
    force ``tolerance / sqrt(3)``.

    Returns ``(x_min, iterations, error, max_abs_yz)``: the x positions it ended at, its
    iterations, None or OpenMM's message, and the largest |y| or |z| (exactly 0: every
    force is along x).
    """
    import openmm

    if np.all(np.isfinite(x)):
        evaluate.ensure(x)
    ctx = evaluate.context
    pos = np.zeros((x.size, 3))
    pos[:, 0] = x
    ctx.setPositions(pos)
    counter = _CountingReporter()
    try:
        openmm.LocalEnergyMinimizer.minimize(ctx, tolerance / math.sqrt(3.0), max_iterations,
                                             counter)
        error = None
    except openmm.OpenMMException as exc:
        error = str(exc)
    final = ctx.getState(getPositions=True).getPositions(asNumpy=True)._value
    final = np.array(final, dtype=float)
    max_abs_yz = float(np.max(np.abs(final[:, 1:]))) if np.all(np.isfinite(final)) \
        else float("nan")
    return final[:, 0], counter.iterations, error, max_abs_yz


def _best_state(chain, candidates):
    """Index of the candidate with the smallest double-precision max |F| among the
    finite, ordered ones (the minimiser's result first; the state before it if the
    minimiser made it worse); 0 if none is."""
    best, best_f = 0, None
    for k, x in enumerate(candidates):
        if not np.all(np.isfinite(x)) or not is_ordered(x):
            continue
        fmax = float(np.max(np.abs(energy_and_forces(chain, x, guard_gap=False)[1])))
        if best_f is None or fmax < best_f:
            best, best_f = k, fmax
    return best


def run_openmm(
    chain,
    *,
    tolerance=None,
    max_iterations=None,
    reporters=(),
    platform=None,
    precision=None,
    threads=None,
    dt: float = 0.01,
    eta: float = 1.0,
    steps=None,
    report_interval: int = 50,
    start: str = "auto",
    guard_gap=None,
    guard_k: float = DEFAULT_GUARD_K,
    masses=None,
    skin=None,
    adaptive: bool = True,
    max_substeps=None,
) -> EngineResult:
    """The OpenMM engine (checked and wrapped by :func:`openmm_chain.relax.relax`).

    Parameters
    ----------
    chain : Chain
    tolerance : float, kJ/mol/nm, optional
        Nominal max |F| (see :func:`openmm_chain.newton.force_tolerance`).
    max_iterations : int, optional
        Newton steps allowed in stage (b), and iterations of LocalEnergyMinimizer.
    reporters : sequence of Reporter
        Get frames (start, dynamics, Newton path, final) and progress.
    platform : {"Reference", "CPU", "CUDA", "OpenCL"}, optional
        Default: CPU if available, else Reference (see :func:`resolve_platform`).
    precision : {"double", "mixed"}, optional
        CUDA/OpenCL only (CPU is "mixed", Reference "double"); default "double" there.
    threads : int, optional
        CPU platform threads. Default: the ``OPENMM_CPU_THREADS`` environment variable
        if set (:mod:`openmm_chain.sweep` sets it to 1 in its workers), else 1 below
        ``N =`` :data:`THREADS_MIN_N` (at N = 2000 two threads were measured ~1.7x
        *slower* on a 2-core machine: an evaluation is ~0.1-0.4 ms and most of the Newton
        stage is single-threaded NumPy), else every core (OpenMM's default).
    dt : float, ps
        Time step of the damped dynamics.
    eta : float, 1/ps
        Viscosity (paper Eq. 1, per unit mass).
    steps : int, optional
        Damped-dynamics steps of stage (a). Default: :data:`TRAJECTORY_STEPS` when a
        reporter wants frames, else 0.
    report_interval : int
        Steps between frames of the dynamics.
    start : {"auto", "dynamics", "linear"}
        Start of stage (b): "dynamics" the end of stage (a) (``chain.x0`` when no steps),
        "linear" the springs-only solution made ordered, "auto" the lower-energy of the
        end of stage (a) and ``chain.x0``.
    guard_gap, guard_k, masses
        Passed to :func:`~openmm_chain.openmm_system.build_system`. Masses change the
        dynamics only, not the equilibrium.
    skin : float, nm, optional
        Extra range of the pair list of stage (b) beyond the cutoff; default
        :data:`SKIN` times the cutoff.
    adaptive : bool
        Damped dynamics with substeps where collisions need them (default; see
        :func:`~openmm_chain.dynamics.damped_integrator`); False: the fixed-dt scheme,
        step for step the one of :func:`~openmm_chain.dynamics.damped_dynamics`.
    max_substeps : int, optional
        Substep budget of the adaptive dynamics; default
        :func:`~openmm_chain.dynamics.substep_budget` (2,000 at N = 2000 for 500 steps,
        a few seconds of work). When it is spent the
        dynamics stop there (``info["stages"]["dynamics"]["stopped"]``) and stage (b)
        goes on from the state reached, its steps reported as frames.

    Raises
    ------
    ValueError, TypeError
        Bad platform, precision, threads, dt, eta, steps, report_interval, start, skin or
        max_substeps.
    """
    t_start = time.perf_counter()
    import openmm  # noqa: F401  (fail here, before any work, if OpenMM is missing)

    max_iterations = DEFAULT_MAX_ITERATIONS if max_iterations is None else max_iterations
    dt = check_float("dt", dt, low=0.0, low_open=True)
    eta = check_float("eta", eta, low=0.0)
    if steps is None:
        steps = TRAJECTORY_STEPS if any(r.wants_frames for r in reporters) else 0
    steps = check_int("steps", steps, minimum=0)
    report_interval = check_int("report_interval", report_interval, minimum=1)
    check_choice("start", start, START_RULES)
    skin = SKIN * chain.cutoff if skin is None else check_float("skin", skin, low=0.0)
    max_substeps = substep_budget(steps, chain.n) if max_substeps is None else \
        check_int("max_substeps", max_substeps, minimum=1)
    if threads is not None:
        threads = check_int("threads", threads, minimum=1)
    plat, platform_name, precision, props = resolve_platform(platform, precision)
    set_cpu_threads(props, platform_name, threads, one_thread=chain.n < THREADS_MIN_N)
    g0 = resolve_guard_gap(chain, guard_gap)
    guard_arg = False if g0 is None else g0
    stages, times = {}, {}

    # (a) damped dynamics --------------------------------------------------------------
    emit(reporters, "report", Frame("start", 0.0, chain.x0.copy()))
    t0 = time.perf_counter()
    x_dyn, done, t_dyn = chain.x0.copy(), 0, 0.0
    dyn = {"steps": 0, "error": None, "refined_chunks": 0, "adaptive": bool(adaptive),
           "substeps": None, "stopped": None}
    if steps:
        full = build_system(chain, guard_gap=guard_arg, guard_k=guard_k, masses=masses)
        integ = damped_integrator(dt, eta, chain.n, adaptive=adaptive, eps=chain.eps,
                                  length=contact_gap(chain) or None,
                                  max_substeps=max_substeps)
        context = make_context(full.system, integ, plat, props, full.xyz)
        run = run_dynamics(context, integ, chain, steps=steps, dt=dt, eta=eta,
                           report_interval=report_interval, adaptive=adaptive,
                           reporters=reporters)
        del context, integ, full
        x_dyn, done, t_dyn = run.x, run.steps, run.time
        dyn.update(steps=run.steps, error=run.error, refined_chunks=run.refined_chunks,
                   substeps=run.substeps, stopped=run.stopped, time_ps=run.time)
        if run.error:
            warnings.warn(f"relax_openmm: the damped dynamics failed ({run.error}); "
                          f"try a smaller dt. Continuing from the last ordered state.",
                          RuntimeWarning, stacklevel=3)
    times["dynamics"] = dyn["time"] = time.perf_counter() - t0
    stages["dynamics"] = dyn

    # (b) Newton -----------------------------------------------------------------------
    t0 = time.perf_counter()
    if start == "linear":
        x, chosen = _ordered_linear_start(chain), "linear"
    elif start == "dynamics" or not done:
        x, chosen = x_dyn, "dynamics" if done else "x0"
    else:
        e_dyn = energy_and_forces(chain, x_dyn, guard_gap=False)[0]
        e_x0 = energy_and_forces(chain, chain.x0, guard_gap=False)[0]
        x, chosen = (x_dyn, "dynamics") if e_dyn <= e_x0 else (chain.x0, "x0")
    x = recentre(x, chain.x0)
    t_start_choice = time.perf_counter() - t0
    frame_dt = report_interval * dt  # placeholder time between frames after the dynamics

    def callback(step, y, fmax):
        emit(reporters, "report", Frame("newton", t_dyn + step * frame_dt, y.copy()))
        emit(reporters, "progress", "newton", step, None, f"max|F| {fmax:.1e}")

    with blas_one_thread():
        evaluate = PairListEvaluator(chain, x, plat, props, guard_arg, guard_k, masses, skin)
        newton = minimize(chain, x, evaluate, tolerance=tolerance,
                          max_iterations=max_iterations,
                          roundoff=roundoff(platform_name, precision),
                          precision=_kernel_precision(platform_name, precision),
                          callback=callback if reporters else None)
    x = newton.x
    times["newton"] = time.perf_counter() - t0
    stages["newton"] = {"iterations": newton.iterations, "evaluations": newton.evaluations,
                        "status": newton.status, "cg_iterations": newton.cg_iterations,
                        "max_force": newton.max_force, "tolerance": newton.tolerance,
                        "rebuilds": evaluate.rebuilds,
                        "contact_pairs": int(evaluate.cs.contact_pairs.shape[0]),
                        "time": times["newton"], "start_time": t_start_choice}

    # (c) LocalEnergyMinimizer ---------------------------------------------------------
    emit(reporters, "progress", "minimize", 0, None, "")
    t0 = time.perf_counter()
    x_min, its, min_error, max_abs_yz = polish(evaluate, x, newton.tolerance, max_iterations)
    keep = _best_state(chain, [x_min, x])
    x = recentre([x_min, x][keep], chain.x0)
    times["minimizer"] = time.perf_counter() - t0
    stages["minimizer"] = {"iterations": its, "time": times["minimizer"], "error": min_error,
                           "kept": keep == 0}
    emit(reporters, "report", Frame("final", t_dyn + (newton.iterations + 1) * frame_dt,
                                    x.copy()))
    iterations = newton.iterations + its
    message = newton.message
    if min_error and newton.status != "converged":
        message = f"{message}; LocalEnergyMinimizer: {min_error}" if message else \
            f"LocalEnergyMinimizer: {min_error}"
    return EngineResult(
        x=x, tolerance=newton.tolerance, iterations=iterations,
        method="damped+newton" if done else "newton", status=newton.status,
        message=message, guard_gap=g0, platform=platform_name, precision=precision,
        steps=done, cg_iterations=newton.cg_iterations, stage_times=times,
        info={"stages": stages, "start": chosen, "max_abs_yz": max_abs_yz,
              "threads": threads, "wall_time_engine": time.perf_counter() - t_start})
