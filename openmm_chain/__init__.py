"""openmm_chain: prestrained elastic networks (1D, 2D, 3D) as OpenMM simulations.

Data flows one way: network -> chain -> system -> relaxed state -> observables ->
tables and figures. The names below are the public API.
"""

from ._version import __version__
from .certify import Certificate, certify
from .chain import Chain, initial_positions, make_chain, sample_prestrain
from .dynamics import damped_dynamics
from .engine_nd import relax_reference_nd
from .errors import (
    BenchmarkError,
    ConvergenceError,
    OpenMMChainError,
    OrderingError,
    ResultsFileError,
    SamplingError,
    SchedulerError,
    TrajectoryFileError,
    WorkerPoolError,
)
from .networks import (
    NETWORKS,
    end_hub,
    make_network,
    nearest_neighbour,
    scale_free,
    validate_graph,
    watts_strogatz,
)
from .newton import NewtonResult
from .observables import (
    AffineFit,
    BondStats,
    affine_fit,
    bond_stats,
    contacts_per_node,
    delta_rg2,
    energy_per_bond,
    is_ordered,
    min_gap,
    node_ratios,
    radial_ratios,
    rg2,
)
from .openmm_nd import build_system_nd, relax_openmm_nd
from .openmm_system import ChainSystem, build_system
from .reference import linear_equilibrium
from .relax import exact_equilibrium, relax, relax_openmm
from .reporters import FrameReporter, ProgressReporter, Reporter, TrajectoryReporter
from .spatial import (
    coordination,
    dilute,
    elastic_network,
    fcc_lattice,
    make_spatial_network,
    poisson_disk,
    positions,
    random_network,
    rewire,
    triangular_lattice,
)
from .state import EngineResult, RelaxedState
from .store import ResultsStore
from .sweep import Point, Sweep, chain_from_seed, rerun_trial, run_sweep
from .theory import expected_delta_rg2, expected_ratio, psi, psi_of
from .trajectory import chain_topology, read_trajectory

__all__ = [
    "__version__",
    "Certificate",
    "certify",
    "relax_reference_nd",
    "relax_openmm_nd",
    "build_system_nd",
    "Chain",
    "make_chain",
    "initial_positions",
    "sample_prestrain",
    "OpenMMChainError",
    "ConvergenceError",
    "OrderingError",
    "ResultsFileError",
    "SchedulerError",
    "TrajectoryFileError",
    "SamplingError",
    "WorkerPoolError",
    "BenchmarkError",
    "NETWORKS",
    "chain_from_seed",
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
    "radial_ratios",
    "affine_fit",
    "AffineFit",
    "bond_stats",
    "BondStats",
    "contacts_per_node",
    "energy_per_bond",
    "triangular_lattice",
    "fcc_lattice",
    "dilute",
    "poisson_disk",
    "random_network",
    "rewire",
    "elastic_network",
    "make_spatial_network",
    "positions",
    "coordination",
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
