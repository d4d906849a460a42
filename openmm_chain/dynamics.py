"""The paper's damped dynamics (Eq. 1), in OpenMM and in NumPy, step for step the same.

Contract:

* :func:`damped_integrator` - Eq. 1, ``m x'' = F - m eta x'``, as an OpenMM
  ``CustomIntegrator`` (a "middle" scheme: LangevinMiddleIntegrator at zero
  temperature), optionally with substeps where collisions need them.
* :func:`damped_dynamics` - its NumPy twin: the same scheme in the same floating-point
  order (``tests/test_dynamics.py`` checks them against each other to 1e-10 nm).
* :func:`run_dynamics` - the OpenMM engine's dynamics stage: steps in chunks of
  ``report_interval``, a frame to the reporters after each, a chunk that gives NaN or a
  swap redone with a finer step, and a budget of substeps so that hub-driven collisions
  cannot make a trajectory cost minutes.

Units: nm, ps, kJ/mol, amu.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from ._validate import check_float, check_int
from .errors import ConvergenceError
from .observables import is_ordered
from .potentials import energy_and_forces
from .reporters import Frame, emit

__all__ = ["damped_integrator", "damped_dynamics", "run_dynamics", "DynamicsResult",
           "substep_budget", "SUBSTEP_BUDGET", "SUBSTEP_WORK", "RETRIES"]

#: Substeps allowed per step of ``dt`` (adaptive dynamics), and the least total substep
#: work, in mass-substeps: a run of ``steps`` steps of ``n`` masses may take
#: ``max(SUBSTEP_BUDGET * steps, SUBSTEP_WORK / n)`` substeps; once they are spent the
#: dynamics stop where they are and the Newton stage takes over (see
#: :func:`substep_budget`). Where the substep rule does not bind (Watts-Strogatz) a step
#: is one substep and the budget is never reached; End-Hub chains at N = 2000 needed ~140
#: substeps per step (14,048 for 100 steps, ~36 s on a loaded 2-core machine; 500 steps
#: took 203 s). At N = 2000 the budget is 2,000 substeps, a few seconds.
SUBSTEP_BUDGET = 4
SUBSTEP_WORK = 4.0e6
#: How often the dynamics may divide a failed chunk's step by 4 and redo it.
RETRIES = 2


def substep_budget(steps: int, n: int) -> int:
    """Default substep budget of ``steps`` adaptive steps of ``n`` masses:
    ``max(SUBSTEP_BUDGET * steps, SUBSTEP_WORK / n)``."""
    return int(max(SUBSTEP_BUDGET * steps, SUBSTEP_WORK / n))


def damped_integrator(dt: float, eta: float, n: int, *, adaptive: bool = False,
                      eps: float = 1.0, length: float | None = None,
                      max_substeps: float | None = None):
    """The paper's Eq. 1, ``m x'' = F - m eta x'``, as an OpenMM ``CustomIntegrator``.

    Per step (the scheme and floating-point order of :func:`damped_dynamics`)::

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
    in reasonable time. The maxima are taken as (sum x^16)^(1/16) and (sum k^8)^(1/8)
    (CustomIntegrator has sums, not maxima; both are upper bounds, so the rule only errs
    on the safe side). Where the rule does not bind, ``h = dt`` exactly and the step is
    bit for bit the fixed one. A substep is never shorter than ``dt * 1e-6``. The global
    ``substeps`` counts them and ``elapsed`` sums their lengths (ps); once ``substeps``
    reaches ``max_substeps`` no substep is taken any more (the run stops where it is).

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
    max_substeps : float, optional
        Budget of substeps (adaptive only; default none).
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
        budget = 1e300 if max_substeps is None else float(max_substeps)
        for name, value in (("eta", eta), ("ilen", 1.0 / length), ("eps", eps),
                            ("keps", 3.0 * eps ** (-1.0 / 3.0)), ("hmin", 1e-6 * dt),
                            ("left", 0.0), ("h", 0.0), ("ah", 0.0), ("s16", 0.0),
                            ("s8", 0.0), ("substeps", 0.0), ("elapsed", 0.0),
                            ("budget", budget), ("go", 0.0)):
            integrator.addGlobalVariable(name, value)
        integrator.addComputeGlobal("left", "dt")
        integrator.addComputeGlobal("go", "step(budget-substeps-1)")
        integrator.beginWhileBlock("go > 0.5")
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
        integrator.addComputeGlobal("elapsed", "elapsed+h")
        integrator.addComputeGlobal("go", "(1-step(-left))*step(budget-substeps-1)")
        integrator.endBlock()
    integrator.setPerDofVariableByName("mask", [openmm.Vec3(1.0, 0.0, 0.0)] * n)
    return integrator


def damped_dynamics(
    chain,
    x,
    v=None,
    *,
    steps: int,
    dt: float,
    eta: float,
    masses=1.0,
    guard_gap=None,
    report_interval: int = 0,
):
    """Integrate the paper's Eq. 1, ``m x'' = F(x) - m eta x'``, in NumPy.

    The scheme is the one of :func:`damped_integrator` (a "middle" scheme:
    LangevinMiddleIntegrator at zero temperature), per step::

        v <- v + dt F(x) / m
        x <- x + dt/2 v
        v <- exp(-eta dt) v
        x <- x + dt/2 v

    Parameters
    ----------
    chain : Chain
    x : ndarray, shape (n,), nm
        Start positions; ``v`` start velocities (nm/ps, default 0).
    steps : int
    dt : float, ps
    eta : float, 1/ps
        Viscosity per unit mass (the paper's eta for unit masses).
    masses : float or ndarray, amu
    guard_gap : float, None or False, nm
        Order guard as in :func:`~openmm_chain.potentials.energy_and_forces`.
    report_interval : int
        If > 0, also return the positions every ``report_interval`` steps.

    Returns
    -------
    x, v : ndarray, shape (n,)
    frames : ndarray, shape (steps // report_interval, n)
        Positions after steps ``report_interval, 2 report_interval, ...`` (empty if 0).

    Raises
    ------
    ConvergenceError
        The positions became NaN or infinite (dt too large for the collisions).

    Examples
    --------
    >>> from openmm_chain.chain import make_chain
    >>> from openmm_chain.networks import nearest_neighbour
    >>> chain = make_chain(nearest_neighbour(4), 0.5, rng=1)
    >>> x, v, frames = damped_dynamics(chain, chain.x0, steps=10, dt=0.01, eta=1.0,
    ...                                report_interval=5)
    >>> frames.shape
    (2, 4)
    """
    steps = check_int("steps", steps, minimum=0)
    dt = check_float("dt", dt, low=0.0, low_open=True)
    eta = check_float("eta", eta, low=0.0)
    x = np.array(x, dtype=float)
    v = np.zeros_like(x) if v is None else np.array(v, dtype=float)
    a = np.exp(-eta * dt)
    frames = []
    for step in range(1, steps + 1):
        _, f = energy_and_forces(chain, x, guard_gap=guard_gap)
        v = v + dt * f / masses
        x = x + 0.5 * dt * v
        v = a * v
        x = x + 0.5 * dt * v
        if not np.all(np.isfinite(x)):
            raise ConvergenceError(
                f"damped_dynamics: positions became NaN/infinite at step {step}; dt={dt:g} is "
                "too large for the collisions of this chain (try dt=0.01 or smaller)")
        if report_interval and step % report_interval == 0:
            frames.append(x.copy())
    frames = np.array(frames) if frames else np.empty((0, x.size))
    return x, v, frames


@dataclass(frozen=True, eq=False)
class DynamicsResult:
    """What :func:`run_dynamics` returns.

    Attributes
    ----------
    x : ndarray, shape (n,), nm
        Positions at the end (the last good chunk; the start if none).
    steps : int
        Steps of ``dt`` completed.
    time : float, ps
        Time the dynamics reached.
    substeps : int or None
        Substeps taken (adaptive only).
    refined_chunks : int
        Chunks redone with a finer step.
    error : str or None
        Why the dynamics failed (NaN or a swap even with the finest step).
    stopped : str or None
        Why they stopped early without failing ("substep budget").
    wall_time : float, s
    """

    x: np.ndarray
    steps: int
    time: float
    substeps: int | None
    refined_chunks: int
    error: str | None
    stopped: str | None
    wall_time: float


def run_dynamics(context, integrator, chain, *, steps: int, dt: float, eta: float,
                 report_interval: int, adaptive: bool, reporters=()) -> DynamicsResult:
    """Run ``steps`` damped steps on ``context`` in chunks of ``report_interval``.

    After each chunk a "dynamics" :class:`~openmm_chain.reporters.Frame` goes to the
    reporters. A chunk that gives NaN or a swap is redone from its start with the step
    divided by 4, then 16 (:data:`RETRIES`): the scheme stays the paper's, only finer in
    time. With ``adaptive`` the run stops once the integrator's substep budget is spent
    (``stopped="substep budget"``). Frame times are the times the dynamics reached.
    """
    t0 = time.perf_counter()
    x_dyn, error, stopped, done, refined, t_dyn = chain.x0.copy(), None, None, 0, 0, 0.0
    budget = integrator.getGlobalVariableByName("budget") if adaptive else None
    while done < steps:
        chunk = min(report_interval, steps - done)
        x, error, level = _chunk(context, integrator, chunk, dt, eta, adaptive)
        refined += level > 0
        if error:
            break
        x_dyn = x
        if adaptive:
            t_dyn = integrator.getGlobalVariableByName("elapsed")
            used = integrator.getGlobalVariableByName("substeps")
            if used >= budget:
                done = min(steps, max(done, int(math.floor(t_dyn / dt + 1e-9))))
                stopped = "substep budget"
                emit(reporters, "report", Frame("dynamics", t_dyn, x.copy()))
                break
        done += chunk
        if not adaptive:
            t_dyn = done * dt
        emit(reporters, "report", Frame("dynamics", t_dyn, x.copy()))
        emit(reporters, "progress", "dynamics", done, steps, "")
    substeps = int(integrator.getGlobalVariableByName("substeps")) if adaptive else None
    return DynamicsResult(x=x_dyn, steps=done, time=t_dyn, substeps=substeps,
                          refined_chunks=refined, error=error, stopped=stopped,
                          wall_time=time.perf_counter() - t0)


def _chunk(context, integ, chunk, dt, eta, adaptive):
    """Advance ``chunk`` steps of ``dt``; if that gives NaN or a swap, restore the state
    and redo the chunk with the step divided by 4 (4x the steps), up to :data:`RETRIES`
    times. Collisions of masses driven by hubs (End-Hub: 560 kJ/mol/nm on one unit mass
    at the start, N = 2000) are not resolved by a fixed dt = 0.01 nor even 0.001, while a
    Watts-Strogatz chain's are.

    Returns ``(x, error, level)``: positions, None or a message, refinements used.
    """
    import openmm

    saved = context.getState(getPositions=True, getVelocities=True)
    counters = ({name: integ.getGlobalVariableByName(name) for name in ("substeps", "elapsed")}
                if adaptive else {})
    error = None
    for level in range(RETRIES + 1):
        if level:
            context.setState(saved)
            for name, value in counters.items():
                integ.setGlobalVariableByName(name, value)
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
        error = f"{error} even with dt/{4**RETRIES}"
        return None, error, level
    return x, None, level
