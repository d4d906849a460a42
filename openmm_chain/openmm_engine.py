"""The OpenMM engine: platforms, the OpenMM evaluator, and its stages.

Contract: :func:`run_openmm` relaxes a chain with OpenMM and returns an
:class:`~openmm_chain.state.EngineResult` for :func:`openmm_chain.relax.relax` to check.
Every energy and force the convergence is judged on comes from an OpenMM Context; the
minimiser is the same one the reference engine uses (:func:`openmm_chain.newton.minimize`),
fed by :class:`BandEvaluator`.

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
(c) ``openmm.LocalEnergyMinimizer.minimize`` to the RMS force ``tolerance / sqrt(3)``
    (below which max |F| <= tolerance is possible), on one Context of the whole model,
    only when (b) did not converge: it finishes the job when (b) ran out of iterations.
    When (b) converged, the RMS rule already holds and the minimiser returns its start
    unchanged (checked bit for bit), so it is skipped with the Context it would need.
    The better of the states before and after it (double-precision max |F|) is kept.

No single-precision phase: the repulsion of stage (b) is a double-precision
CustomBondForce evaluated over windows of the ordered chain (:class:`BandEvaluator`,
complete by construction, checked at each evaluation), so nothing runs on the CPU
platform's single-precision CustomNonbondedForce (relative force error ~1e-5 at
N = 4000, worse at contact, where L-BFGS stalled at max |F| ~5e-2).

Units: nm, ps, kJ/mol, amu.
"""

from __future__ import annotations

import math
import os
import threading
import time
import warnings

import numpy as np

from ._validate import check_choice, check_float, check_int
from .chain import recentre
from .dynamics import damped_integrator, run_dynamics, substep_budget
from .newton import DEFAULT_MAX_ITERATIONS, minimize
from .observables import is_ordered
from .openmm_system import MAX_FORCE_GROUPS, build_system
from .potentials import (
    DEFAULT_GUARD_K,
    contact_gap,
    energy_and_forces,
    ordered_pairs_within,
    partner_counts,
    resolve_guard_gap,
)
from .reference import blas_one_thread, linear_equilibrium
from .reporters import Frame, emit
from .state import EngineResult

__all__ = [
    "run_openmm",
    "BandEvaluator",
    "window_stride",
    "resolve_platform",
    "make_context",
    "roundoff",
    "PLATFORMS",
    "START_RULES",
    "TRAJECTORY_STEPS",
    "THREADS_MIN_N",
    "set_cpu_threads",
    "SKIN",
    "clear_window_cache",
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
#: Pair-list skin of stage (c), in units of the cutoff: the minimiser's Context lists
#: the pairs within ``(1 + SKIN) cutoff`` of its start (and every pair within the cutoff
#: at a state stage (b) evaluated).
SKIN = 0.2
#: Minimum gap of the ordered springs-only start, in units of the cutoff.
_START_GAP = 0.05
_EPS = np.finfo(float).eps
#: Strides (one window Context each) kept per thread, the most recently used.
_WINDOWS_KEPT = 4
#: The kept windows: thread id -> {(platform, properties, stride): (band, (Context,
#: integrator))}, least recently used first.
_kept = {}


def _kept_windows() -> dict:
    """This thread's kept window Contexts (see :data:`_kept`)."""
    return _kept.setdefault(threading.get_ident(), {})


def clear_window_cache() -> None:
    """Drop the window Contexts :class:`BandEvaluator` keeps for later relaxations in
    this thread (their memory is freed with the last evaluator using them)."""
    _kept.pop(threading.get_ident(), None)


def _disown_inherited_windows() -> None:
    # A forked child inherits the kept Contexts but not the worker threads of their
    # Reference platform's ThreadPool (each Context starts its own): destroying one there
    # joins threads that do not exist, and the child hangs (checked with os.fork). So the
    # child forgets them without destroying them; their memory goes with the child.
    for kept in _kept.values():
        for _band, (context, integrator) in kept.values():
            context.thisown = False
            integrator.thisown = False
    _kept.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_disown_inherited_windows)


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


class BandEvaluator:
    """Energy and x-forces of the chain from OpenMM Contexts, all in double precision.

    Three Contexts, none of them rebuilt as contacts form:

    * the **springs** (:func:`~openmm_chain.openmm_system.harmonic_spring_force` on the
      n masses: the law of :func:`~openmm_chain.openmm_system.spring_force` bit for bit,
      at about half its build cost), made once;
    * the **repulsion** as a window of the chain
      (:func:`~openmm_chain.openmm_system.contact_band`: a double-precision
      ``CustomBondForce`` on every pair ``(p, p + o)``, ``p < stride``, ``o <= band``),
      evaluated once per window: its particles are set to the masses ``s ..
      s + stride + band - 1`` for ``s = 0, stride, 2 stride, ...`` and the window's
      forces added to those masses. While the masses stay in order (the Newton steps keep
      them so), the pairs within the cutoff of mass ``i`` are ``i + 1 .. hi_i`` with
      ``hi_i = searchsorted(x, x_i + cutoff) - 1``, so the windows give the whole
      repulsion whenever ``band >= max(hi_i - i)``; each evaluation checks that in
      O(n log n). Each offset is a force group of its own, so a window evaluates only
      the offsets its pairs within the cutoff need, whatever the window's band; only a
      wider band than it has makes a new window (``stride * band`` bonds, built with
      headroom). The window is kept per thread and stride and shared by later
      evaluators (:func:`clear_window_cache`), so a sweep at one N builds it about once.
      Windows with no pair within the cutoff are skipped (they contribute exactly 0);
    * the **order guard** (:func:`~openmm_chain.openmm_system.guard_force`), made the
      first time a gap is below the guard gap (where every gap exceeds it, the guard is
      exactly zero).

    Why windows and not a pair list: a list of the pairs within the cutoff (plus a skin)
    has to grow by ``addBond`` calls from Python (~1 us each; ~2e4 pairs at N = 2000)
    and needs a new Context at each growth, which was ~half of the engine's time at
    N <= 4000; the window's bonds do not depend on the chain.

    The result is the full model's energy and forces to round-off (only the order of the
    sums differs from one Context of everything), on CPU as on Reference.

    Parameters
    ----------
    chain : Chain
    platform, properties
        ``openmm.Platform`` and its properties (:func:`resolve_platform`). CPU runs
        these Contexts on Reference: the same kernels without the CPU platform's
        thread-pool round trip per read (see the comment in the code).
    guard_gap : float, None or False, nm
        As in :func:`~openmm_chain.openmm_system.build_system`.
    guard_k : float, kJ/mol/nm^2
    stride : int, optional
        Left masses per window; default :func:`window_stride`.
    """

    def __init__(self, chain, platform, properties, guard_gap, guard_k, stride=None):
        import openmm

        from .openmm_system import harmonic_spring_force, unit_mass_system

        self._asked = (platform, dict(properties))  # for full_context
        if platform.getName() == "CPU":
            # The CPU platform has no kernels of its own for CustomBondForce and
            # CustomCompoundBondForce: it runs the Reference platform's, bit for bit the
            # same energies and forces (tests/test_relax.py checks it), adding only its
            # per-read setup and force reduction over its thread pool (~10 us, and a
            # worker-thread wake-up that waited 3-9 ms per read on a loaded 2-core
            # machine). These Contexts hold only such forces, and the springs'
            # HarmonicBondForce, whose Reference kernel is the custom springs' arithmetic
            # bit for bit (tests/test_openmm_system.py), so they run on Reference.
            platform, properties = openmm.Platform.getPlatformByName("Reference"), {}
        self.chain, self.platform, self.props = chain, platform, dict(properties)
        n = chain.n
        self.g0 = resolve_guard_gap(chain, guard_gap)
        self.guard_k = guard_k
        self.stride = window_stride(n) if stride is None else check_int("stride", stride,
                                                                           minimum=1)
        # window Contexts are kept for later evaluators with the same key (see _set_band)
        self._cache_key = (platform.getName(), tuple(sorted(self.props.items())),
                           self.stride)
        self.pos = np.zeros((n, 3))
        self._integrator_cls = openmm.VerletIntegrator
        self._forces_type = openmm.State.Forces
        self._buffers = {}
        self.system = unit_mass_system(n)  # masses play no part in energies and forces
        self.system.addForce(harmonic_spring_force(chain))
        self.springs = self._context(self.system)
        self.band = 0
        self.band_rebuilds = 0
        self.windows_built = 0
        self.windows_evaluated = 0
        #: bonds of the window Contexts evaluated, all windows and calls together
        self.bonds_evaluated = 0
        self.window = None
        self.guard = None
        #: per mass, the last partner within the cutoff at any state evaluated
        self.hi = np.arange(n)
        self.calls = 0
        self._last = (None, None)

    def pairs_at(self, x):
        """The pairs within the cutoff at ``x`` (those of
        :func:`~openmm_chain.potentials.pairs_within`) if ``x`` is the state last
        evaluated (the same array object), else None: the minimiser then needs no pair
        search of its own."""
        last, count = self._last
        return ordered_pairs_within(x, self.chain.cutoff, count) if last is x else None

    def _context(self, system):
        # a Context needs an integrator; this one is never stepped
        integrator = self._integrator_cls(0.001)
        context = make_context(system, integrator, self.platform, self.props,
                               np.zeros((system.getNumParticles(), 3)))
        return context, integrator

    def _set_band(self, band):
        """Switch to a window of at least ``band``: this thread's kept window of this
        stride if it is wide enough, else a new one ``band + max(2, band // 4)`` wide,
        kept in its place.

        Why keep it: the window's bonds depend only on ``stride`` and its band (eps and
        the cutoff are global parameters, set before each evaluation), so a sweep's
        relaxations at one N share it instead of building ``stride * band`` bonds and a
        Context each (~4 ms of ~50 at N = 2000, WS p = 0.7). A wider window costs no
        evaluation time (only the offsets needed are evaluated, :meth:`_windows`) and
        gives the same numbers bit for bit; the headroom lets the next chains, whose
        band differs by a few, reuse it (measured bands at N = 2000-4000: 14-16).
        """
        from .openmm_system import contact_band

        self.window = None
        kept = _kept_windows()
        entry = kept.pop(self._cache_key, None)
        if entry is None or entry[0] < band:
            entry = None  # the narrower window goes first
            width = band + max(2, band // 4)
            entry = (width, self._context(contact_band(self.stride, width, self.chain.eps,
                                                       self.chain.cutoff)))
            self.windows_built += 1
            while len(kept) >= _WINDOWS_KEPT:
                del kept[next(iter(kept))]  # the least recently used stride
        kept[self._cache_key] = entry
        self.band, self.window = entry
        self.wpos = np.zeros((self.stride + self.band, 3))
        self.band_rebuilds += 1

    def _guard_context(self):

        from .openmm_system import guard_force, unit_mass_system

        system = unit_mass_system(self.chain.n)
        system.addForce(guard_force(self.chain.n, self.g0, self.guard_k))
        return self._context(system)

    def _read(self, context, pos, groups=-1):
        """Energy (kJ/mol) and x-forces (kJ/mol/nm, a view into a buffer reused by the
        next read of a Context with as many particles) of the force groups ``groups`` (a
        bit mask; default all) of ``context`` at ``pos``."""
        context.setPositions(pos)
        state = context.getState(getEnergy=True, getForces=True, groups=groups)
        buf = self._buffers.get(pos.shape[0])
        if buf is None:
            buf = self._buffers[pos.shape[0]] = np.empty((pos.shape[0], 3))
        # State.getForces(asNumpy=True) builds a new array and a unit quotient per call
        # (~10 us, a third of a small window's cost); State's own SWIG method fills a
        # buffer in OpenMM's units, kJ/mol/nm.
        state._getVectorAsNumpy(self._forces_type, buf)
        return state.getPotentialEnergy()._value, buf[:, 0]

    def __call__(self, x):
        gaps = np.diff(x)
        if not (np.all(np.isfinite(x)) and np.all(gaps > 0)):
            # cannot happen from the order-keeping steps; never evaluate a swapped state
            return float("nan"), np.full(x.size, np.nan)
        self.calls += 1
        n = x.size
        self.pos[:, 0] = x
        energy, fx = self._read(self.springs[0], self.pos)
        forces = fx.copy()
        self._last = (None, None)
        if self.chain.eps > 0:
            # the candidates of pairs_within: a pair within the cutoff is never more
            # than count_i places right of its left mass i
            count = partner_counts(x, self.chain.cutoff)
            self._last = (x, count)
            np.maximum(self.hi, np.arange(n) + count, out=self.hi)
            band = int(count.max())
            if band > self.band:
                self._set_band(band)
            if band:
                energy += self._windows(x, count, forces)
        if self.g0 is not None and float(gaps.min()) <= self.g0:
            if self.guard is None:
                self.guard = self._guard_context()
            e, fx = self._read(self.guard[0], self.pos)
            energy += e
            forces += fx
        return float(energy), forces

    def full_context(self, x, *, masses=None, skin=0.0):
        """One Context of the whole model at ``x`` (springs, the guard where there is one,
        the repulsion as the double-precision ``contacts`` force on a pair list: every
        pair within the cutoff at a state evaluated so far, or within ``cutoff + skin``
        of ``x``), on the platform asked for, for ``openmm.LocalEnergyMinimizer``."""
        n = self.chain.n
        hi = self.hi.copy()
        if self.chain.eps > 0 and np.all(np.isfinite(x)):
            reach = self.chain.cutoff + skin
            np.maximum(hi, np.searchsorted(x, x + reach, side="left") - 1, out=hi)
        count = hi - np.arange(n)
        total = int(count.sum())
        first = np.repeat(np.arange(n), count)
        offset = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
        cs = build_system(self.chain, guard_gap=False if self.g0 is None else self.g0,
                          guard_k=self.guard_k, masses=masses, nonbonded=False,
                          contact_pairs=np.c_[first, first + 1 + offset])
        integrator = self._integrator_cls(0.001)
        platform, props = self._asked
        return make_context(cs.system, integrator, platform, props, cs.xyz), integrator

    def _windows(self, x, offset, forces):
        """Add the repulsion forces of every window with a pair within the cutoff to
        ``forces``; return its energy."""
        n, stride, band = x.size, self.stride, self.band
        context = self.window[0]
        # the window may be shared with another evaluator of this thread (_set_band)
        context.setParameter("chain_eps", self.chain.eps)
        context.setParameter("chain_rc", self.chain.cutoff)
        wpos = self.wpos
        starts = np.arange(0, n, stride)
        # per window, the widest offset within the cutoff: only those force groups
        # (contact_band) are evaluated; the narrower windows skip bonds that are exactly 0
        widest = np.minimum(np.maximum.reduceat(offset, starts), MAX_FORCE_GROUPS)
        active = widest > 0
        energy = 0.0
        for s, width in zip(starts[active].tolist(), widest[active].tolist()):
            m = min(n - s, stride + band)
            wpos[:m, 0] = x[s:s + m]
            if m < stride + band:
                # past the last mass: parked beyond the cutoff of it and of each other
                wpos[m:, 0] = x[-1] + 2.0 * self.chain.cutoff * np.arange(1, stride + band
                                                                         - m + 1)
            e, fx = self._read(context, wpos, (1 << width) - 1)
            energy += e
            forces[s:s + m] += fx[:m]
            self.windows_evaluated += 1
            self.bonds_evaluated += stride * (width if width < MAX_FORCE_GROUPS else band)
        return energy


def window_stride(n: int) -> int:
    """Default left masses per window of :class:`BandEvaluator`: ``sqrt(64 n)``, between
    64 and 8192 (358 at N = 2000, 1131 at 2e4, 2530 at 1e5).

    Why: a read of a window costs ~15-20 us besides its bonds (~15 ns each, Reference
    kernels), and building one ~1 us per bond (``stride * band``), so with ~15-20
    evaluations and a band built a few times up to ~15-20 the two balance near
    ``sqrt(13 n)``, and the optimum is flat (~1 ms more at N = 2000 for twice the
    stride). The larger stride halves the reads, which cost more where a read has a
    larger fixed cost: a thread-pool round trip on the CPU platform (3-9 ms on a loaded
    machine, before these Contexts moved to Reference), a kernel launch on a GPU.
    """
    return int(min(8192, max(64, round(math.sqrt(64.0 * n)))))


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


def polish(context, x, tolerance, max_iterations):
    """``openmm.LocalEnergyMinimizer`` on ``context`` (one Context of the whole model,
    :meth:`BandEvaluator.full_context`) from ``x`` to the RMS force
    ``tolerance / sqrt(3)``.

    Returns ``(x_min, iterations, error, max_abs_yz)``: the x positions it ended at, its
    iterations, None or OpenMM's message, and the largest |y| or |z| (exactly 0: every
    force is along x).
    """
    import openmm

    pos = np.zeros((x.size, 3))
    pos[:, 0] = x
    context.setPositions(pos)
    counter = _CountingReporter()
    try:
        openmm.LocalEnergyMinimizer.minimize(context, tolerance / math.sqrt(3.0),
                                             max_iterations, counter)
        error = None
    except openmm.OpenMMException as exc:
        error = str(exc)
    final = context.getState(getPositions=True).getPositions(asNumpy=True)._value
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
        Extra range of the pair list of stage (c) beyond the cutoff; default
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
        evaluate = BandEvaluator(chain, plat, props, guard_arg, guard_k)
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
                        "band": evaluate.band, "band_rebuilds": evaluate.band_rebuilds,
                        "windows_built": evaluate.windows_built,
                        "window_bonds_evaluated": evaluate.bonds_evaluated,
                        "window_stride": evaluate.stride,
                        "evaluator_platform": evaluate.platform.getName(),
                        "windows_evaluated": evaluate.windows_evaluated,
                        "time": times["newton"], "start_time": t_start_choice}

    # (c) LocalEnergyMinimizer ---------------------------------------------------------
    emit(reporters, "progress", "minimize", 0, None, "")
    t0 = time.perf_counter()
    if newton.converged:
        # Its RMS-force rule, tolerance / sqrt(3), already holds at x (RMS over the 3n
        # components <= max |F| / sqrt(3)), so it would return x unchanged (checked bit
        # for bit on 60 relaxations); skip it and the whole-model Context it needs.
        its, min_error, max_abs_yz, keep = 0, None, 0.0, 1
        x = recentre(x, chain.x0)
        stages["minimizer"] = {"skipped": True}
    else:
        context, _integrator = evaluate.full_context(x, masses=masses, skin=skin)
        x_min, its, min_error, max_abs_yz = polish(context, x, newton.tolerance,
                                                   max_iterations)
        del context, _integrator
        keep = _best_state(chain, [x_min, x])
        x = recentre([x_min, x][keep], chain.x0)
        stages["minimizer"] = {"skipped": False}
    times["minimizer"] = time.perf_counter() - t0
    stages["minimizer"].update(iterations=its, time=times["minimizer"], error=min_error,
                               kept=keep == 0)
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
