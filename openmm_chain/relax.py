"""Relaxation of a chain to its equilibrium, by either engine.

Contract: :func:`relax` takes a :class:`~openmm_chain.chain.Chain` and returns a
:class:`~openmm_chain.state.RelaxedState`; it never returns a silently wrong state
(non-convergence, NaN and a lost ordering are reported in the state, or raised with
``raise_on_failure=True``).

* ``engine="reference"``: the exact NumPy/SciPy solver (:mod:`openmm_chain.reference`).
* ``engine="openmm"``: [the paper's damped dynamics in OpenMM, when frames are wanted],
  then the reference solver's gap-bounded damped Newton step driven by OpenMM energies
  and forces, then ``LocalEnergyMinimizer`` (see :func:`relax_openmm`, whose Notes say
  why it is built that way).

Choices of the OpenMM engine, and why (measured on a shared 2-core machine, CPU
platform, WS k = 6, p = 0.7, dmax = 0.9):

* No dynamics unless a trajectory or frames are asked for (``steps=None``): the
  equilibrium does not depend on the path, and 500 steps were half the engine's time.
  ``steps > 0`` runs the paper's Eq. 1, with substeps where collisions need them
  (:func:`damped_integrator` ``adaptive=True``, the default): End-Hub and scale-free
  trajectories no longer blow up; where the substep rule does not bind the scheme is
  step for step :func:`~openmm_chain.reference.damped_dynamics`.
* Newton instead of L-BFGS: 10-35 steps from ``x0`` for every network and N = 500..1e5
  (L-BFGS: 67-520 iterations). The Hessian is known in closed form, so the band
  preconditioner and the Hessian products are NumPy (the reference's helpers); OpenMM
  computes every energy and force, including the ones convergence is judged on.
* One System, no single-precision phase: the repulsion is a double-precision
  CustomBondForce on a pair list grown as contacts form (:class:`_PairListEvaluator`,
  complete by construction, checked at each evaluation), so nothing runs on the CPU
  platform's single-precision CustomNonbondedForce and there is no coarse-to-fine switch.
* Per evaluation: one ``setPositions`` of a preallocated (n, 3) array, one ``getState``
  of energy and forces of the needed force groups only, ``asNumpy`` and one unit
  conversion each; the System grows in place (no rebuild of the springs).

Result: N = 2000 in ~0.1 s (was 1.05 s), 2-3x the reference solver; N = 1e5 in ~10 s.
"""

from __future__ import annotations

import math
import os
import time
import warnings

import numpy as np

from ._validate import check_choice, check_float, check_int, strip_units
from .errors import ConvergenceError, OrderingError
from .observables import delta_rg2, is_ordered, min_gap
from .openmm_system import build_system, with_contacts
from .potentials import (
    DEFAULT_GUARD_K,
    default_guard_gap,
    energy_and_forces,
    pairs_within,
)
from .reference import _contact_gap, exact_equilibrium, linear_equilibrium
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
    "TRAJECTORY_STEPS",
    "THREADS_MIN_N",
    "SKIN",
]

ENGINES = ("openmm", "reference")
#: OpenMM platforms the engine knows, and the precisions each accepts (the first is the
#: default). CUDA/OpenCL default to "double": the Newton stage judges convergence on
#: forces exact to ~1e-9 kJ/mol/nm, which float32 force kernels cannot give. In "mixed"
#: the force kernels, the contacts CustomBondForce included, are float32 on positions
#: of |x| up to 5N nm: the default tolerance then becomes 8 x the float32 round-off floor
#: (~1e-2 kJ/mol/nm at N = 2000 for stiff contacts), so expect positions good to
#: ~1e-4..1e-3 of the spacing, not the double-precision 1e-8 (not measured here: no GPU
#: on the development machine). "mixed" is the faster choice for long trajectories.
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
#: Below this N the CPU platform runs on one thread unless told otherwise (see
#: ``threads`` in :func:`relax_openmm`).
THREADS_MIN_N = 20000
#: Damped-dynamics steps when a trajectory is asked for and ``steps`` is not given.
TRAJECTORY_STEPS = 500
#: Pair-list skin of the Newton stage, in units of the cutoff: pairs within
#: ``(1 + SKIN) cutoff`` are listed, so small moves need no new Context.
SKIN = 0.2
#: How often the damped dynamics may divide a failed chunk's step by 4 and redo it.
_RETRIES = 2
#: Minimum gap of the ordered springs-only start, in units of the cutoff.
_START_GAP = 0.05


#: Unit of each engine option that has one (converted at the door, :func:`relax`).
_OPTION_UNITS = {"tolerance": "kJ/mol/nm", "dt": "ps", "eta": "1/ps", "guard_gap": "nm",
                 "guard_k": "kJ/mol/nm^2"}


def relax(chain, engine: str = "openmm", **options):
    """Relax ``chain`` to its ordered equilibrium (1D) or a certified minimum (2D/3D).

    Parameters
    ----------
    chain : Chain
    engine : {"openmm", "reference"}
    **options
        Passed to the engine: :func:`~openmm_chain.reference.exact_equilibrium` or
        :func:`relax_openmm` in 1D, :func:`~openmm_chain.engine_nd.relax_reference_nd`
        or :func:`~openmm_chain.openmm_nd.relax_openmm_nd` in 2D/3D.

    Returns
    -------
    RelaxedState

    Notes
    -----
    Options with a unit (``tolerance`` kJ/mol/nm, ``dt`` ps, ``eta`` 1/ps, ``guard_gap``
    nm, ``guard_k`` kJ/mol/nm^2) are plain floats in those units or ``openmm.unit``
    quantities, converted here.
    """
    check_choice("engine", engine, ENGINES)
    for name, unit in _OPTION_UNITS.items():
        if name in options:
            options[name] = strip_units(name, options[name], unit)
    if chain.dim > 1:  # 2D/3D: no order, certified minima (openmm_chain.engine_nd)
        if engine == "reference":
            from .engine_nd import relax_reference_nd

            return relax_reference_nd(chain, **options)
        from .openmm_nd import relax_openmm_nd

        return relax_openmm_nd(chain, **options)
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


def damped_integrator(dt: float, eta: float, n: int, *, adaptive: bool = False,
                      eps: float = 1.0, length: float | None = None):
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

    With ``adaptive=True`` each step of ``dt`` is done as substeps ``h`` of the same
    scheme, ``h = min(time left in the step, 0.1 min_i r_i / |v_i|, 0.2 / sqrt(k_max))``
    with ``r_i = min(length, (eps/|f_i|)^(1/3))``: ``r_i`` is the gap at which the
    repulsion alone would give mass i its force (so it shrinks as a mass runs into a
    contact), and no mass moves more than a tenth of it per substep (``length``,
    default the contact gap, ~0.35 nm for eps = gamma = 1, caps it for free masses);
    ``k_max`` is the stiffest the repulsion can be where it balances the largest force on
    a mass, ``3 eps^(-1/3) |f|^(4/3) / m`` (the stiffness of ``eps/r^3`` at ``r_i``;
    0.2/sqrt(k) is a tenth of the stability limit 2/sqrt(k)). Why: masses driven by
    hubs (End-Hub: 560 kJ/mol/nm on one unit mass at the start, N = 2000) hit their
    neighbours at ~100 nm/ps and turn round at gaps of ~0.01 nm, where the barrier
    stiffness is ~3e8: no fixed dt of the paper's scheme resolves that and also relaxes
    in reasonable time. The maxima are
    taken as (sum x^16)^(1/16) and (sum k^8)^(1/8) (CustomIntegrator has sums, not
    maxima; both are upper bounds, so the rule only errs on the safe side). Where the
    rule does not bind, ``h = dt`` exactly and the step is bit for bit the fixed one.
    A substep is never shorter than ``dt * 1e-6``. The global ``substeps`` counts them.

    Parameters
    ----------
    dt : float, ps
    eta : float, 1/ps
    n : int
        Number of particles (sizes the mask).
    adaptive : bool
        Substep as above (default False: the fixed scheme).
    eps : float, kJ/mol nm^2
        Repulsion strength of the chain (adaptive only).
    length : float, nm, optional
        Length scale of the velocity rule (adaptive only).
    """
    import openmm

    dt = check_float("dt", dt, low=0.0, low_open=True)
    eta = check_float("eta", eta, low=0.0)
    integrator = openmm.CustomIntegrator(dt)
    integrator.addGlobalVariable("a", math.exp(-eta * dt))
    integrator.addPerDofVariable("mask", 0.0)
    integrator.addUpdateContextState()
    if not adaptive:
        integrator.addComputePerDof("v", "mask*(v+dt*f/m)")
        integrator.addComputePerDof("x", "x+0.5*dt*v")
        integrator.addComputePerDof("v", "a*v")
        integrator.addComputePerDof("x", "x+0.5*dt*v")
    else:
        eps = check_float("eps", eps, low=0.0, low_open=True)
        length = 0.35 if length is None else check_float("length", length, low=0.0,
                                                          low_open=True)
        for name, value in (("eta", eta), ("ilen", 1.0 / length), ("eps", eps),
                            ("keps", 3.0 * eps ** (-1.0 / 3.0)), ("hmin", 1e-6 * dt),
                            ("left", 0.0), ("h", 0.0), ("ah", 0.0), ("s16", 0.0),
                            ("s8", 0.0), ("substeps", 0.0)):
            integrator.addGlobalVariable(name, value)
        integrator.addComputeGlobal("left", "dt")
        integrator.beginWhileBlock("left > 0")
        integrator.addComputeSum("s16", "(mask*v*max(ilen, (abs(f)/eps)^(1/3)))^16")
        integrator.addComputeSum("s8", "(mask*keps*abs(f)^(4/3)/m)^8")
        integrator.addComputeGlobal(
            "h", "max(hmin, min(left, min(0.1/max(s16^0.0625, 1e-300), "
                 "0.2/sqrt(max(s8^0.125, 1e-300)))))")
        integrator.addComputeGlobal("h", "min(h, left)")
        integrator.addComputeGlobal("ah", "select(h-dt, exp(-eta*h), a)")
        integrator.addComputePerDof("v", "mask*(v+h*f/m)")
        integrator.addComputePerDof("x", "x+0.5*h*v")
        integrator.addComputePerDof("v", "ah*v")
        integrator.addComputePerDof("x", "x+0.5*h*v")
        integrator.addComputeGlobal("left", "left-h")
        integrator.addComputeGlobal("substeps", "substeps+1")
        integrator.endBlock()
    integrator.setPerDofVariableByName("mask", [openmm.Vec3(1.0, 0.0, 0.0)] * n)
    return integrator


# ------------------------------------------------------------------- evaluation helpers


class _PairListEvaluator:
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
    in place) and makes a new Context. Pairs beyond the
    cutoff contribute exactly 0 (the law's ``step``), so the list only grows. The result
    is the full model's energy and forces to round-off, on CPU as on Reference (the CPU
    ``CustomNonbondedForce`` is single precision on positions: at |x| ~ 5N nm its
    forces are uncertain by ~5e-2 kJ/mol/nm at contact, and minimisers stall on that).

    The guard group is left out of an evaluation when every gap exceeds the guard gap
    (it is then exactly zero, and its CustomCompoundBondForce costs ~1/3 of the springs).
    """

    def __init__(self, chain, x, platform, props, guard_gap, guard_k, masses, skin):
        import openmm
        from openmm import unit

        self.chain, self.platform, self.props = chain, platform, dict(props)
        self.g0 = None if guard_gap is False else (
            default_guard_gap(chain.spacing) if guard_gap is None else float(guard_gap))
        self.cs = build_system(chain, guard_gap=guard_gap, guard_k=guard_k, masses=masses,
                               nonbonded=False)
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
                                        self.props, self.cs.positions)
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


def _newton(chain, x, evaluate, tolerance, max_iterations, bar=None, roundoff=_EPS):
    """Gap-bounded damped Newton (the reference solver's step rule) on OpenMM energies
    and forces.

    Each step is the one of :func:`openmm_chain.reference.exact_equilibrium` (its helpers
    are used, so both engines take the same kind of step): the Newton direction of the
    quadratic model with every gap bounded below by ``min(g/2, g_c)``, solved by a
    primal-dual active set and CG preconditioned with the band of the Hessian (NumPy),
    with the forces of the right-hand side from ``evaluate`` (OpenMM); cut so that no gap
    falls below half its bound (the order is kept by construction), then backtracked on
    OpenMM's energy until the Armijo condition holds or the decrease is below the energy's
    round-off. Stops when the OpenMM max |F| <= the tolerance.
    """
    from .reference import _contact_weights, _Hessian, gap_bounded_step

    op = _Hessian(chain)
    energy, forces = evaluate(x)
    evaluations, cg_total, it = 1, 0, 0
    status, tol = "max_iterations", tolerance
    for it in range(max_iterations + 1):
        if not (np.isfinite(energy) and np.all(np.isfinite(forces))):
            status = "nan"
            break
        W, bw = _contact_weights(chain, x)
        op.set_pairs(W)
        fmax = float(np.max(np.abs(forces)))
        if tolerance is None:
            tol = _default_tolerance(chain, roundoff * float(np.max(op.floor(x))))
        if fmax <= tol:
            status = "converged"
            break
        if it == max_iterations:
            break
        x_new, e_new, f_new, _, cg, _, evals = gap_bounded_step(
            chain, op, W, bw, x, energy, forces, evaluate)
        cg_total += cg
        evaluations += evals
        x, energy, forces = x_new, e_new, f_new
        if bar is not None:
            bar.set_postfix_str(f"max|F| {fmax:.1e}")
    if tol is None:
        tol = _default_tolerance(chain, 0.0)
    return x, {"iterations": it, "evaluations": evaluations, "status": status,
               "cg_iterations": cg_total, "max_force": float(np.max(np.abs(forces))),
               "tolerance": float(tol)}


def _roundoff(platform_name, precision):
    """Unit round-off of the force kernels the Newton stage uses: float64 everywhere
    (bonded forces are double on CPU) except CUDA/OpenCL in mixed precision, whose
    force kernels are float32 (2^-24)."""
    return 2.0**-24 if platform_name in ("CUDA", "OpenCL") and precision == "mixed" \
        else _EPS


def _default_tolerance(chain, floor):
    """``max(DEFAULT_RTOL gamma <degree>, 8 floor)`` (the reference's rule, rtol 1e-9)."""
    return max(DEFAULT_RTOL * chain.gamma * 2.0 * chain.m / chain.n, 8.0 * floor)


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
    steps=None,
    report_interval: int = 50,
    tolerance=None,
    max_iterations: int = 200,
    start: str = "auto",
    trajectory=None,
    overwrite: bool = False,
    keep_frames: bool = False,
    progress: bool = False,
    raise_on_failure: bool = False,
    guard_gap=None,
    guard_k: float = DEFAULT_GUARD_K,
    masses=None,
    skin=None,
    adaptive: bool = True,
):
    """Relax ``chain`` with OpenMM: [damped dynamics], Newton, LocalEnergyMinimizer.

    Parameters
    ----------
    chain : Chain
    platform : {"Reference", "CPU", "CUDA", "OpenCL"}, optional
        Default: CPU if available, else Reference (see :func:`resolve_platform`).
    precision : {"double", "mixed"}, optional
        CUDA/OpenCL only (CPU is "mixed", Reference "double"); default "double" there.
    threads : int, optional
        CPU platform threads. Default: the ``OPENMM_CPU_THREADS`` environment variable
        if set (:mod:`openmm_chain.sweep` sets it to 1 in its workers), else 1 below
        ``N =`` :data:`THREADS_MIN_N` (at N = 2000 two threads were measured ~1.7x
        *slower* on a 2-core machine: an evaluation is ~0.1-0.4 ms and most of the
        Newton stage is single-threaded NumPy), else every core (OpenMM's default), so
        one large relaxation uses the whole machine. A sweep worker can also pass
        ``threads=1``.
    dt : float, ps
        Time step of the damped dynamics.
    eta : float, 1/ps
        Viscosity (paper Eq. 1, per unit mass).
    steps : int, optional
        Damped-dynamics steps of stage (a). Default: :data:`TRAJECTORY_STEPS` when a
        ``trajectory`` or ``keep_frames`` is asked for, else 0 (only the equilibrium is
        wanted, and it does not depend on the path to it).
    report_interval : int
        Steps between trajectory frames.
    tolerance : float, kJ/mol/nm, optional
        Max |F| to reach; default ``max(1e-9 gamma <degree>, 8 x round-off floor)``.
    max_iterations : int
        Newton steps allowed in stage (b), and iterations of LocalEnergyMinimizer.
    start : {"auto", "dynamics", "linear"}
        Start of stage (b): "dynamics" the end of stage (a) (``chain.x0`` when no steps),
        "linear" the springs-only solution made ordered, "auto" the lower-energy of the
        end of stage (a) and ``chain.x0``.
    trajectory : path, optional
        Write frames of stage (a) plus the final state (HDF5 ``.h5``, or ``.dcd``).
    overwrite : bool
        Replace an existing ``trajectory`` file.
    keep_frames : bool
        Keep the frames in ``info["times"]``, ``info["frames"]``.
    progress : bool
        Show a tqdm progress bar over the steps and stages.
    raise_on_failure : bool
        Raise :class:`~openmm_chain.errors.ConvergenceError` (no convergence, NaN) or
        :class:`~openmm_chain.errors.OrderingError` (order lost, guard active) instead of
        returning ``converged=False``.
    guard_gap, guard_k, masses
        Passed to :func:`~openmm_chain.openmm_system.build_system`. Masses change the
        dynamics only, not the equilibrium.
    adaptive : bool
        Damped dynamics with substeps where collisions need them (default; see
        :func:`damped_integrator`); False: the fixed-dt scheme, step for step the one of
        :func:`~openmm_chain.reference.damped_dynamics`.
    skin : float, nm, optional
        Extra range of the pair list of stage (b) beyond the cutoff; default
        :data:`SKIN` times the cutoff.

    Returns
    -------
    RelaxedState
        ``engine="openmm"``, ``method="newton"`` (``"damped+newton"`` after dynamics),
        with ``platform``, ``precision``, ``steps``, ``wall_time``; ``info["stages"]``
        holds the time and iterations of each stage, ``info["start"]`` the start chosen,
        ``info["max_abs_yz"]`` the largest |y| or |z| of the final positions (exactly 0).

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
        :func:`damped_integrator`, on the full System (springs, CustomNonbondedForce
        repulsion, order guard); frames go to the trajectory. This is the paper's
        physics, and what trajectories show. It is *off by default when no trajectory is
        asked for*: with dt = 0.01 it relaxes slowly (20,000 steps, ~14 s at N = 2000,
        leave the energy far above the minimum), the equilibrium does not depend on it, and 500
        steps were half the engine's time. A chunk of steps that gives NaN or a swap is
        redone with dt/4 and dt/16; if that fails too the dynamics stop with a warning
        (``info["stages"]["dynamics"]["error"]``) and stage (b) starts from ``x0``.
    (b) **Newton** (:func:`_newton`): the reference solver's gap-bounded damped Newton
        step, with every energy and force from the OpenMM Context. Masses are free when
        only the equilibrium is wanted, so the curvature is used directly: the Hessian
        products and the band preconditioner are NumPy (the Hessian is the Laplacian of
        the spring stiffnesses plus the contact curvatures, known in closed form). Each
        step minimises the quadratic model with every gap bounded below, so pairs land
        near contact together and the order is kept by construction; 10-35 steps from
        ``x0`` for every network (the band-preconditioned L-BFGS it replaces took
        67-520 iterations at N = 500-4000, and the 500 dynamics steps before it as long
        again). The OpenMM System is the double-precision pair-list System of
        :class:`_PairListEvaluator`; no phase on the full System is needed: the pair
        list holds every pair within the cutoff by construction (checked at every
        evaluation, extended when not), so there is no single-precision
        CustomNonbondedForce to leave and nothing to switch.
    (c) ``openmm.LocalEnergyMinimizer.minimize`` on the same Context to the RMS force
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
    if steps is None:
        steps = TRAJECTORY_STEPS if (trajectory is not None or keep_frames) else 0
    steps = check_int("steps", steps, minimum=0)
    report_interval = check_int("report_interval", report_interval, minimum=1)
    max_iterations = check_int("max_iterations", max_iterations, minimum=1)
    check_choice("start", start, START_RULES)
    if tolerance is not None:
        tolerance = check_float("tolerance", tolerance, low=0.0, low_open=True)
    skin = SKIN * chain.cutoff if skin is None else check_float("skin", skin, low=0.0)
    if threads is not None:
        threads = check_int("threads", threads, minimum=1)
    plat, platform_name, precision, props = resolve_platform(platform, precision)
    if threads is not None:
        if platform_name != "CPU":
            raise ValueError(f"threads: only the CPU platform has threads, found platform "
                             f"{platform_name!r}")
        props["Threads"] = str(threads)
    elif platform_name == "CPU" and chain.n < THREADS_MIN_N \
            and "OPENMM_CPU_THREADS" not in os.environ:
        props["Threads"] = "1"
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
        x_dyn, dyn_error, done, refined, substeps = chain.x0.copy(), None, 0, 0, None
        if writer is not None:
            writer.write(chain.x0, 0.0)  # the prestrained start, t = 0
        if keep_frames:
            times.append(0.0)
            frames.append(chain.x0.copy())
        if steps:
            full = build_system(chain, guard_gap=guard_gap, guard_k=guard_k, masses=masses)
            integ = damped_integrator(dt, eta, chain.n, adaptive=adaptive, eps=chain.eps,
                                      length=_contact_gap(chain) or None)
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
            if adaptive:
                substeps = int(integ.getGlobalVariableByName("substeps"))
            del context, integ, full
        stages["dynamics"] = {"steps": done, "time": time.perf_counter() - t0,
                              "error": dyn_error, "refined_chunks": refined,
                              "adaptive": bool(adaptive), "substeps": substeps}
        if dyn_error:
            warnings.warn(f"relax_openmm: the damped dynamics failed ({dyn_error}); "
                          f"try a smaller dt. Continuing from the last ordered state.",
                          RuntimeWarning, stacklevel=2)

        # (b) Newton ------------------------------------------------------------------
        if bar is not None:
            bar.set_description("newton")
        t0 = time.perf_counter()
        if start == "linear":
            x, chosen = _ordered_linear_start(chain), "linear"
        elif start == "dynamics" or not done:
            x, chosen = x_dyn, "dynamics" if done else "x0"
        else:
            e_dyn = energy_and_forces(chain, x_dyn, guard_gap=False)[0]
            e_x0 = energy_and_forces(chain, chain.x0, guard_gap=False)[0]
            x, chosen = (x_dyn, "dynamics") if e_dyn <= e_x0 else (chain.x0, "x0")
        x = x + (chain.x0.mean() - x.mean())
        t_start_choice = time.perf_counter() - t0

        with _one_blas_thread():
            evaluate = _PairListEvaluator(chain, x, plat, props, guard_gap, guard_k, masses,
                                          skin)
            x, info_newton = _newton(chain, x, evaluate, tolerance, max_iterations, bar,
                                     roundoff=_roundoff(platform_name, precision))
        info_newton["rebuilds"] = evaluate.rebuilds
        info_newton["contact_pairs"] = int(evaluate.cs.contact_pairs.shape[0])
        info_newton["time"] = time.perf_counter() - t0
        info_newton["start_time"] = t_start_choice
        stages["newton"] = info_newton
        tol = info_newton["tolerance"]

        # (c) LocalEnergyMinimizer --------------------------------------------------
        if bar is not None:
            bar.set_description("minimize")
        t0 = time.perf_counter()
        x_before = x.copy()
        if np.all(np.isfinite(x)):
            evaluate.ensure(x)
        ctx = evaluate.context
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

    iterations = stages["newton"]["iterations"] + stages["minimizer"]["iterations"]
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
        method="damped+newton" if done else "newton",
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
    resolved by dt = 0.01 nor even 0.001, while a Watts-Strogatz chain is (measured:
    End-Hub and scale-free chains give NaN at fixed dt = 0.001).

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
