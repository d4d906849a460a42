"""openmm_chain: prestrained 1D elastic networks as OpenMM simulations.

Data flows one way: network -> chain -> system -> relaxed state -> observables ->
tables and figures. The names below are the public API.
"""

from ._version import __version__
from .chain import Chain, initial_positions, make_chain, sample_prestrain
from .dynamics import damped_dynamics
from .errors import (
    ConvergenceError,
    OpenMMChainError,
    OrderingError,
    ResultsFileError,
    SchedulerError,
)
from .networks import (
    end_hub,
    make_network,
    nearest_neighbour,
    scale_free,
    validate_graph,
    watts_strogatz,
)
from .newton import NewtonResult
from .observables import delta_rg2, is_ordered, min_gap, node_ratios, rg2
from .openmm_system import ChainSystem, build_system
from .reference import linear_equilibrium
from .relax import exact_equilibrium, relax, relax_openmm
from .reporters import FrameReporter, ProgressReporter, Reporter, TrajectoryReporter
from .state import EngineResult, RelaxedState
from .store import ResultsStore
from .sweep import Point, Sweep, rerun_trial, run_sweep
from .theory import expected_delta_rg2, expected_ratio, psi, psi_of
from .trajectory import chain_topology, read_trajectory

__all__ = [
    "__version__",
    "Chain",
    "make_chain",
    "initial_positions",
    "sample_prestrain",
    "OpenMMChainError",
    "ConvergenceError",
    "OrderingError",
    "ResultsFileError",
    "SchedulerError",
    "Point",
    "Sweep",
    "run_sweep",
    "rerun_trial",
    "ResultsStore",
    "watts_strogatz",
    "scale_free",
    "end_hub",
    "nearest_neighbour",
    "make_network",
    "validate_graph",
    "rg2",
    "delta_rg2",
    "node_ratios",
    "is_ordered",
    "min_gap",
    "build_system",
    "ChainSystem",
    "relax",
    "relax_openmm",
    "chain_topology",
    "read_trajectory",
    "exact_equilibrium",
    "linear_equilibrium",
    "damped_dynamics",
    "RelaxedState",
    "EngineResult",
    "NewtonResult",
    "Reporter",
    "TrajectoryReporter",
    "FrameReporter",
    "ProgressReporter",
    "psi",
    "psi_of",
    "expected_ratio",
    "expected_delta_rg2",
]
