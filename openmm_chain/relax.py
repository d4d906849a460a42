"""Relaxation of a chain to its equilibrium, by either engine: the one door.

Contract: :func:`relax` takes a :class:`~openmm_chain.chain.Chain`, runs an engine,
checks what it returns with the one end-of-relaxation check every engine shares
(:func:`check_result`) and builds the :class:`~openmm_chain.state.RelaxedState` (here,
and nowhere else). It never returns a silently wrong state: NaN, a lost ordering, an
order guard that did work, a force above the tolerance and a numerical failure are
reported in the state (``converged=False`` with the true reason in ``failure``), or
raised with ``raise_on_failure=True``.

Engines (:data:`ENGINES`; a new one is a function ``engine(chain, *, tolerance,
max_iterations, reporters, **options) -> EngineResult``, registered with
:func:`register_engine`):

* ``"reference"`` - :func:`openmm_chain.reference.run_reference`: gap-bounded Newton
  (:mod:`openmm_chain.newton`) on the NumPy laws, the ground truth.
* ``"openmm"`` - :func:`openmm_chain.openmm_engine.run_openmm`: [the paper's damped
  dynamics in OpenMM, when frames are wanted], the same Newton driver fed by OpenMM
  energies and forces, then ``LocalEnergyMinimizer``.

In 2D/3D the same names run :func:`openmm_chain.engine_nd.run_reference_nd` and
:func:`openmm_chain.openmm_nd.run_openmm_nd` (certified minima); their results go
through the same check, reporters included.

Both hold the state to one absolute force tolerance (kJ/mol/nm), the rule of
:func:`openmm_chain.newton.force_tolerance`: by default ``1e-10 gamma <degree>``, raised
to the round-off floor of the state where that is larger, but never above
:func:`openmm_chain.newton.tolerance_cap`.
"""

from __future__ import annotations

import time

import numpy as np

from ._validate import check_choice, check_float, check_int, strip_units
from .chain import check_chain
from .errors import ConvergenceError, OrderingError
from .newton import DEFAULT_MAX_ITERATIONS
from .observables import delta_rg2, is_ordered, min_gap
from .potentials import energy_and_forces, energy_and_forces_nd, pairs_within, pairs_within_nd
from .reporters import Reporter, emit
from .state import EngineResult, RelaxedState

__all__ = ["relax", "relax_openmm", "exact_equilibrium", "check_result", "register_engine",
           "ENGINES", "PLATFORMS", "resolve_platform"]

# Re-exported for the callers that pick a platform before relaxing (cli, bench), and
# for those of the earlier layout (the integrator and the Context helper lived here).
from .dynamics import damped_integrator  # noqa: E402, F401
from .openmm_engine import PLATFORMS, make_context, resolve_platform  # noqa: E402, F401


def _openmm(chain, **kwargs):
    if chain.dim > 1:
        from .openmm_nd import run_openmm_nd

        return run_openmm_nd(chain, **kwargs)
    from .openmm_engine import run_openmm

    return run_openmm(chain, **kwargs)


def _reference(chain, **kwargs):
    if chain.dim > 1:
        from .engine_nd import run_reference_nd

        return run_reference_nd(chain, **kwargs)
    from .reference import run_reference

    return run_reference(chain, **kwargs)


_REGISTRY = {"openmm": _openmm, "reference": _reference}
#: Unit of each option that has one (converted at the door, :func:`relax`).
_OPTION_UNITS = {"tolerance": "kJ/mol/nm", "dt": "ps", "eta": "1/ps", "guard_gap": "nm",
                 "guard_k": "kJ/mol/nm^2"}
#: Names of the engines :func:`relax` knows.
ENGINES = ("openmm", "reference")


def register_engine(name: str, engine) -> None:
    """Make ``engine`` available as ``relax(chain, engine=name)``.

    ``engine(chain, *, tolerance, max_iterations, reporters, **options)`` must return an
    :class:`~openmm_chain.state.EngineResult`; :func:`relax` checks it (:func:`check_result`)
    and builds the state. For positions of shape (n, d) the check needs
    :func:`~openmm_chain.potentials.energy_and_forces` to accept them.
    """
    global ENGINES
    if not isinstance(name, str) or not callable(engine):
        raise TypeError("register_engine: expected a name (str) and a callable engine")
    _REGISTRY[name] = engine
    ENGINES = tuple(_REGISTRY)


def relax(chain, engine: str = "openmm", *, tolerance=None, max_iterations=None,
          raise_on_failure: bool = False, reporters=(), **engine_options) -> RelaxedState:
    """Relax ``chain`` to its ordered equilibrium.

    Parameters
    ----------
    chain : Chain
    engine : {"openmm", "reference"}
        ``"reference"``: the exact NumPy/SciPy solver; ``"openmm"``: OpenMM computes every
        energy and force (see :mod:`openmm_chain.openmm_engine`).
    tolerance : float, kJ/mol/nm, optional
        Largest max |F| of a converged state, for both engines. Default
        ``1e-10 * gamma * <degree>`` (:data:`~openmm_chain.newton.DEFAULT_RTOL`; 6e-10
        kJ/mol/nm for the paper's networks). Where the round-off floor of the state's
        forces exceeds it (stiff contacts at |x| >~ 1e5 nm) the floor is held to instead,
        never more than :func:`~openmm_chain.newton.tolerance_cap` (1e-6 of the force
        scale in double precision).
    max_iterations : int, optional
        Newton steps allowed (default
        :data:`~openmm_chain.newton.DEFAULT_MAX_ITERATIONS` = 200; 10-35 are needed); the
        OpenMM engine allows as many LocalEnergyMinimizer iterations after them. 2D/3D:
        minimiser iterations in all (default 100000).
    raise_on_failure : bool
        Raise instead of returning a state with ``converged=False``.
    reporters : sequence of Reporter
        Frames and progress (:mod:`openmm_chain.reporters`): e.g.
        ``[TrajectoryReporter("relax.h5"), ProgressReporter()]``.
    **engine_options
        Options of the engine: ``x_init``, ``linear`` for "reference"
        (:func:`~openmm_chain.reference.run_reference`); ``platform``, ``precision``,
        ``threads``, ``steps``, ``dt``, ``eta``, ``report_interval``, ``start``, ... for
        "openmm" (:func:`~openmm_chain.openmm_engine.run_openmm`); in 2D/3D those of
        :func:`~openmm_chain.engine_nd.run_reference_nd` and
        :func:`~openmm_chain.openmm_nd.run_openmm_nd`.

    Returns
    -------
    RelaxedState

    Raises
    ------
    TypeError
        ``chain`` is not a Chain, a reporter is not a Reporter, an option of the wrong
        type or one the engine does not have.
    ValueError
        Unknown engine, a tolerance or iteration limit out of range, bad engine options.
    ConvergenceError
        With ``raise_on_failure=True``: no convergence, NaN, or a numerical failure.
    OrderingError
        With ``raise_on_failure=True``: the masses passed each other, or the order guard
        did work at the final state.

    Examples
    --------
    >>> import openmm_chain as oc
    >>> chain = oc.make_chain(oc.watts_strogatz(60, 6, 0.7, rng=11), 0.9, rng=12)
    >>> state = oc.relax(chain, engine="reference", tolerance=1e-8)
    >>> state.converged, state.max_force <= 1e-8, round(state.delta_rg2, 6)
    (True, True, -0.572739)
    """
    t0 = time.perf_counter()
    check_chain(chain)
    check_choice("engine", engine, tuple(_REGISTRY))
    tolerance = strip_units("tolerance", tolerance, _OPTION_UNITS["tolerance"])
    for name, unit in _OPTION_UNITS.items():
        if name in engine_options:
            engine_options[name] = strip_units(name, engine_options[name], unit)
    # Checked here, once, for every dimension and engine.
    if tolerance is not None:
        tolerance = check_float("tolerance", tolerance, low=0.0, low_open=True)
    if max_iterations is not None:
        max_iterations = check_int("max_iterations", max_iterations, minimum=1)
    if max_iterations is None and chain.dim == 1:  # 2D/3D: the engine's own default
        max_iterations = DEFAULT_MAX_ITERATIONS
    if isinstance(reporters, Reporter):
        reporters = (reporters,)
    reporters = tuple(reporters)
    for r in reporters:
        if not isinstance(r, Reporter):
            raise TypeError(f"reporters: expected Reporter objects, found "
                            f"{type(r).__name__}")
    emit(reporters, "start", chain)
    try:
        result = _REGISTRY[engine](chain, tolerance=tolerance, max_iterations=max_iterations,
                                   reporters=reporters, **engine_options)
        state = check_result(chain, result, engine=engine,
                             wall_time=time.perf_counter() - t0)
    except BaseException:
        emit(reporters, "abort")
        raise
    emit(reporters, "finish", state)
    if raise_on_failure and not state.converged:
        raise _failure_error(state, max_iterations)
    return state


def exact_equilibrium(chain, **options) -> RelaxedState:
    """``relax(chain, engine="reference", **options)``: the exact ordered equilibrium
    (the ground truth). See :func:`relax` and
    :func:`~openmm_chain.reference.run_reference` for the options."""
    return relax(chain, engine="reference", **options)


def relax_openmm(chain, **options) -> RelaxedState:
    """``relax(chain, engine="openmm", **options)``. See :func:`relax` and
    :func:`~openmm_chain.openmm_engine.run_openmm` for the options."""
    return relax(chain, engine="openmm", **options)


def check_result(chain, result: EngineResult, *, engine: str, wall_time: float) -> RelaxedState:
    """The one end-of-relaxation check, and the one place a RelaxedState is built.

    In double precision with NumPy (all pairs: :func:`~openmm_chain.potentials.energy_and_forces`
    in 1D, :func:`~openmm_chain.potentials.energy_and_forces_nd` in 2D/3D): finite
    positions and forces and max |F| <= ``result.tolerance``; in 1D also ordered, and
    every gap above the engine's guard gap (the guard did no work; with a guard the
    forces are those of the guarded model, equal to the free one's when it is idle);
    in 2D/3D also a certified minimum (``result.certificate``, no order to keep:
    ``ordered`` True, ``min_gap`` the smallest distance between two masses).
    ``failure`` states the first of these that fails, and the engine's own message
    where it has one (a numerical failure).
    """
    x = np.asarray(result.x, dtype=float)
    one_d = x.ndim == 1
    g0 = result.guard_gap
    finite = bool(np.all(np.isfinite(x)))
    energy, fmax = float("nan"), float("nan")
    if finite and one_d:
        energy, forces = energy_and_forces(chain, x, guard_gap=False)
        if g0 is not None:
            forces = energy_and_forces(chain, x, guard_gap=g0)[1]
    elif finite:
        energy, forces = energy_and_forces_nd(chain, x)
    if finite:
        finite = bool(np.all(np.isfinite(forces)))
        fmax = float(np.max(np.abs(forces))) if finite else float("nan")
    cert = result.certificate
    if one_d:
        ordered = finite and is_ordered(x)
        gap = min_gap(x) if finite else float("nan")
    else:
        ordered = True
        gap = _closest_distance(x) if finite else float("nan")
    guard_idle = g0 is None or (bool(ordered) and gap > g0)
    certified = one_d or (cert is not None and cert.is_minimum)
    tol = float(result.tolerance)
    converged = bool(finite and ordered and guard_idle and fmax <= tol and certified)
    failure = None
    if not converged:
        if not finite:
            failure = "NaN positions or forces"
        elif not ordered:
            failure = f"masses passed each other (min gap {gap:.3g} nm)"
        elif not guard_idle:
            failure = (f"the order guard is active at the final state (min gap {gap:.3g} nm "
                       f"<= guard gap {g0:.3g} nm)")
        elif fmax > tol:
            failure = (f"max force {fmax:.3e} > tolerance {tol:.3e} kJ/mol/nm after "
                       f"{result.iterations} iterations")
        else:
            kind = "no certificate" if cert is None else f"a {cert.kind}"
            failure = (f"no certified minimum in {chain.dim}D: the Hessian says {kind} "
                       f"(saddles escaped: {result.saddles_escaped})")
        if result.message and result.status in ("numerical", "nan"):
            failure = f"{result.message}; {failure}"
    contacts = 0
    if finite and chain.eps > 0:
        contacts = int((pairs_within(x, chain.cutoff) if one_d else
                        pairs_within_nd(x, chain.cutoff))[0].size)
    return RelaxedState(
        x=x if finite else np.full(x.shape, np.nan),
        energy=float(energy) if finite else float("nan"),
        max_force=fmax,
        force_tolerance=tol,
        iterations=int(result.iterations),
        converged=converged,
        ordered=bool(ordered),
        min_gap=float(gap),
        delta_rg2=delta_rg2(chain.x0, x) if finite else float("nan"),
        engine=engine,
        method=result.method,
        wall_time=wall_time,
        platform=result.platform,
        precision=result.precision,
        steps=int(result.steps),
        contacts=contacts,
        failure=failure,
        guard_gap=g0,
        cg_iterations=int(result.cg_iterations),
        stage_times=result.stage_times,
        info=dict(result.info),
        certificate=cert,
        zero_modes=result.zero_modes,
        saddles_escaped=int(result.saddles_escaped),
    )


def _closest_distance(x) -> float:
    """Smallest distance between two of the (n, d) positions ``x`` (a k-d tree)."""
    from scipy.spatial import cKDTree

    return float(cKDTree(x).query(x, k=2)[0][:, 1].min())


def _failure_error(state: RelaxedState, max_iterations: int) -> Exception:
    """The exception for a failed state, with its reason and what to try."""
    where = f"engine {state.engine}" + (
        f" on platform {state.platform} ({state.precision})" if state.platform else "")
    reason = state.failure
    if state.ordered is False:
        return OrderingError(f"relax: {reason} ({where}); try a larger guard_k"
                             + ("" if state.engine == "openmm" else
                                "; this is a bug, please report"))
    if reason.startswith("the order guard"):
        return OrderingError(f"relax: {reason} ({where}); try a smaller guard_gap")
    if reason.startswith("no certified minimum"):
        return ConvergenceError(f"relax: {reason} ({where}); try a larger max_escapes or "
                                "another start (x_init)")
    more = "a larger max_iterations" if max_iterations is None else \
        f"max_iterations={2 * max_iterations}"
    hint = (f"try {more} or a larger tolerance"
            + (" or platform='Reference'" if state.engine == "openmm" else ""))
    if reason.startswith("NaN"):
        hint = "try platform='Reference' or a smaller dt" if state.engine == "openmm" \
            else "check the chain's parameters"
    return ConvergenceError(f"relax: {reason} ({where}); {hint}")
