"""The result of a relaxation, whichever engine produced it.

Contract: :class:`RelaxedState` is a frozen dataclass of NumPy arrays and plain numbers,
never OpenMM objects, so it pickles, compares and stores.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["RelaxedState"]


@dataclass(frozen=True, eq=False)
class RelaxedState:
    """A relaxed chain.

    Attributes
    ----------
    x : ndarray, shape (n,) or (n, d), nm
        Final positions (double precision, the shape of the chain's ``x0``), centre of
        mass equal to the start's.
    energy : float, kJ/mol
        Total energy (springs + repulsion) at ``x``.
    max_force : float, kJ/mol/nm
        Largest |force| on any mass at ``x``, evaluated in double precision.
    force_tolerance : float, kJ/mol/nm
        The tolerance ``max_force`` was held to.
    iterations : int
        Newton steps (reference) or minimiser/preconditioned iterations (OpenMM).
    converged : bool
        ``max_force <= force_tolerance`` and the order held (1D), or the state is a
        certified minimum (2D/3D: see ``certificate``).
    ordered : bool
        The masses kept their order on the line (always True in 2D/3D, where there is
        no order to keep).
    min_gap : float, nm
        Smallest gap between order-adjacent masses (2D/3D: smallest distance between
        two masses).
    delta_rg2 : float
        Relative shrinkage of the squared radius of gyration (paper Eq. 12; about the
        centre of mass in 2D/3D).
    engine, method : str
        Which engine and algorithm produced the state.
    wall_time : float, s
    platform, precision : str or None
        OpenMM platform and precision (None for the reference engine).
    steps : int
        Damped-dynamics steps taken before minimisation (0 if none).
    contacts : int
        Pairs of masses inside the repulsion cutoff at ``x``.
    info : dict
        Engine-specific extras (e.g. ``linear_ordered`` for the reference engine).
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
    ordered: bool
    min_gap: float
    delta_rg2: float
    engine: str
    method: str
    wall_time: float
    platform: str | None = None
    precision: str | None = None
    steps: int = 0
    contacts: int = 0
    info: dict = field(default_factory=dict)
    certificate: object = None
    zero_modes: int | None = None
    saddles_escaped: int = 0

    def __post_init__(self):
        x = np.array(self.x, dtype=float, copy=True)
        x.setflags(write=False)
        object.__setattr__(self, "x", x)
