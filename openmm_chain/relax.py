"""Relaxation of a chain to its equilibrium, by either engine.

Contract: :func:`relax` takes a :class:`~openmm_chain.chain.Chain` and returns a
:class:`~openmm_chain.state.RelaxedState`; it never returns a silently wrong state
(non-convergence, NaN and a lost ordering are reported in the state, or raised with
``raise_on_failure=True``).

* ``engine="reference"``: the exact NumPy/SciPy solver (:mod:`openmm_chain.reference`).
* ``engine="openmm"``: the paper's damped dynamics in OpenMM followed by
  ``LocalEnergyMinimizer`` (see :func:`relax_openmm`).
"""

from __future__ import annotations

from ._validate import check_choice
from .reference import exact_equilibrium

__all__ = ["relax", "ENGINES"]

ENGINES = ("openmm", "reference")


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


def relax_openmm(chain, **options):
    """Placeholder until the OpenMM engine lands (issue 3)."""
    raise NotImplementedError("engine='openmm' is not implemented yet; use engine='reference'")
