"""The result of a relaxation, whichever engine produced it, and what an engine hands over.

Contract: :class:`RelaxedState` is a frozen dataclass of NumPy arrays and plain numbers,
never OpenMM objects, so it pickles, compares and stores; it is built in one place,
:func:`openmm_chain.relax.relax`, after the one end-of-relaxation check every engine
shares. :class:`EngineResult` is what an engine returns to that check: its final
positions and how it got there, nothing judged yet.

Positions have shape (n,) in 1D; the fields are written so that an engine in d
dimensions can return positions of shape (n, d) (``ordered`` and ``min_gap`` are then
None: the order on a line means nothing there).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType

import numpy as np

__all__ = ["RelaxedState", "EngineResult"]


def _frozen_array(x) -> np.ndarray:
    x = np.array(x, dtype=float, copy=True)
    x.setflags(write=False)
    return x


@dataclass(frozen=True, eq=False)
class EngineResult:
    """What an engine returns to :func:`openmm_chain.relax.relax` (not yet checked).

    Attributes
    ----------
    x : ndarray, shape (n,) or (n, d), nm
        Final positions (centre of mass that of the start).
    tolerance : float, kJ/mol/nm
        The force tolerance the state is to be held to (the engine's stopping rule at
        ``x``, :func:`openmm_chain.newton.force_tolerance`).
    iterations : int
        Iterations of the minimisers (Newton steps, plus L-BFGS iterations for OpenMM).
    method : str
        Algorithm, e.g. "newton" or "damped+newton".
    status : str
        How the engine's last stage ended (see :class:`openmm_chain.newton.NewtonResult`).
    message : str or None
        Why it stopped, where it did not converge (e.g. a numerical failure).
    guard_gap : float or None, nm
        Order-guard gap the engine's System used (None: no guard); the check requires
        every final gap above it (the guard did no work).
    platform, precision : str or None
        OpenMM platform and precision (None for NumPy engines).
    steps : int
        Damped-dynamics steps taken before minimisation.
    cg_iterations : int
        CG iterations of the Newton solves.
    stage_times : mapping str -> float, s
        Wall time of each stage.
    info : dict
        Engine-specific diagnostics (see :attr:`RelaxedState.info`).
    certificate : Certificate or None
        2D/3D engines: the certificate of the final positions
        (:class:`openmm_chain.certify.Certificate`, judged on NumPy's double-precision
        forces and Hessian); the check requires ``certificate.is_minimum``.
    zero_modes : int or None
        2D/3D: floppy modes of the final network (None in 1D).
    saddles_escaped : int
        2D/3D: saddles met and stepped off on the way.
    """

    x: np.ndarray
    tolerance: float
    iterations: int
    method: str
    status: str = "converged"
    message: str | None = None
    guard_gap: float | None = None
    platform: str | None = None
    precision: str | None = None
    steps: int = 0
    cg_iterations: int = 0
    stage_times: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    certificate: object = None
    zero_modes: int | None = None
    saddles_escaped: int = 0

    def __post_init__(self):
        object.__setattr__(self, "x", _frozen_array(self.x))


@dataclass(frozen=True, eq=False)
class RelaxedState:
    """A relaxed chain.

    Attributes
    ----------
    x : ndarray, shape (n,) (or (n, d)), nm
        Final positions (double precision), centre of mass equal to the start's. All NaN
        when the engine ended on NaN.
    energy : float, kJ/mol
        Total energy (springs + repulsion) at ``x``, evaluated in double precision.
    max_force : float, kJ/mol/nm
        Largest |force| on any mass at ``x``, evaluated in double precision.
    force_tolerance : float, kJ/mol/nm
        The tolerance ``max_force`` was held to.
    iterations : int
        Newton steps (reference) or Newton steps plus minimiser iterations (OpenMM).
    converged : bool
        Finite, ``max_force <= force_tolerance``, the order held and the order guard did
        no work at ``x`` (2D/3D: finite, ``max_force <= force_tolerance`` and a
        certified minimum).
    ordered : bool or None
        The masses kept their order on the line. In 2D/3D there is no order to keep:
        True (a 2D/3D relaxation never fails on order).
    min_gap : float or None, nm
        Smallest gap between order-adjacent masses (2D/3D: smallest distance between
        two masses).
    delta_rg2 : float
        Relative shrinkage of the squared radius of gyration (paper Eq. 12).
    engine, method : str
        Which engine and algorithm produced the state.
    wall_time : float, s
    platform, precision : str or None
        OpenMM platform and precision (None for the reference engine).
    steps : int
        Damped-dynamics steps taken before minimisation (0 if none).
    contacts : int
        Pairs of masses inside the repulsion cutoff at ``x``.
    failure : str or None
        Why the state is not converged (None when it is): the true reason, e.g. "the
        order guard is active ..." or "max force ... > tolerance ...".
    guard_gap : float or None, nm
        Order-guard gap of the engine (None: no guard).
    cg_iterations : int
        CG iterations of the Newton solves.
    stage_times : mapping str -> float, s
        Wall time of each stage of the engine (read-only).
    info : dict
        Engine-specific diagnostics, not part of the stable interface: the OpenMM
        engine's per-stage records (``info["stages"]``) and start rule
        (``info["start"]``); the reference engine's ``linear_ordered`` and
        ``linear_delta_rg2`` when asked for with ``linear=True``.
    certificate : Certificate or None
        2D/3D only (:class:`openmm_chain.certify.Certificate`): the checks behind
        ``converged``.
    zero_modes : int or None
        2D/3D: floppy modes of the relaxed network (zero eigenvalues of the Hessian
        beyond the rigid-body motions); None in 1D.
    saddles_escaped : int
        2D/3D: saddles met and stepped off before the minimum was reached.
    """

    x: np.ndarray
    energy: float
    max_force: float
    force_tolerance: float
    iterations: int
    converged: bool
    ordered: bool | None
    min_gap: float | None
    delta_rg2: float
    engine: str
    method: str
    wall_time: float
    platform: str | None = None
    precision: str | None = None
    steps: int = 0
    contacts: int = 0
    failure: str | None = None
    guard_gap: float | None = None
    cg_iterations: int = 0
    stage_times: dict = field(default_factory=dict)
    info: dict = field(default_factory=dict)
    certificate: object = None
    zero_modes: int | None = None
    saddles_escaped: int = 0

    def __post_init__(self):
        object.__setattr__(self, "x", _frozen_array(self.x))
        object.__setattr__(self, "stage_times", MappingProxyType(dict(self.stage_times)))

    def __repr__(self) -> str:
        where = self.engine if self.platform is None else \
            f"{self.engine}/{self.platform}/{self.precision}"
        verdict = "converged" if self.converged else f"NOT converged ({self.failure})"
        return (f"RelaxedState(n={self.x.shape[0]}, {where}, {verdict}, "
                f"delta_rg2={self.delta_rg2:.6g}, max_force={self.max_force:.3g} "
                f"<= {self.force_tolerance:.3g} kJ/mol/nm, iterations={self.iterations}, "
                f"wall_time={self.wall_time:.3g} s)")

    def to_dict(self, *, positions: bool = False) -> dict:
        """The typed fields as plain Python values (JSON-ready; units in the names where
        they have one). ``positions=True`` adds ``x_nm`` as a nested list."""
        out = {
            "engine": self.engine, "method": self.method, "platform": self.platform,
            "precision": self.precision, "converged": bool(self.converged),
            "failure": self.failure,
            "ordered": None if self.ordered is None else bool(self.ordered),
            "delta_rg2": float(self.delta_rg2), "energy_kj_mol": float(self.energy),
            "max_force_kj_mol_nm": float(self.max_force),
            "force_tolerance_kj_mol_nm": float(self.force_tolerance),
            "min_gap_nm": None if self.min_gap is None else float(self.min_gap),
            "guard_gap_nm": self.guard_gap, "iterations": int(self.iterations),
            "cg_iterations": int(self.cg_iterations), "steps": int(self.steps),
            "contacts": int(self.contacts), "wall_time_s": float(self.wall_time),
            "stage_times_s": {k: float(v) for k, v in self.stage_times.items()},
            "n": int(self.x.shape[0]),
            "zero_modes": self.zero_modes, "saddles_escaped": int(self.saddles_escaped),
        }
        if positions:
            out["x_nm"] = self.x.tolist()
        return out
