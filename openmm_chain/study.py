"""``openmm-chain study``: how prestrained networks contract in 1D, 2D and 3D.

Contract
--------
* :func:`study_sweeps` defines what each part of the study needs (the constants below
  are its grid); :func:`study` runs the trials that its results file does not hold yet
  (local processes or Dask, through :func:`openmm_chain.sweep.run_sweep`), then draws the
  figures (:mod:`openmm_chain.study_plots`) and writes the findings
  (:mod:`openmm_chain.study_report`) from the stored trials alone. Nothing here does
  physics beyond calling the package: a trial builds its network and prestrain from its
  own seed, relaxes it with :func:`openmm_chain.relax`, and measures it with
  :mod:`openmm_chain.observables`.
* A :class:`StudyPoint` is one model (network kind and parameters, N, dmax, gamma, eps,
  rc); every point is an ensemble of independent trials, each with its own network (where
  the generator is random: diluted lattices, random points, rewiring) AND its own
  prestrain. Seeds follow :mod:`openmm_chain.sweep`: trial ``r`` of a point has
  ``SeedSequence(root, spawn_key=(crc32(point key), r))``, split once into a network and a
  prestrain seed; ``--quick`` runs the first trials of the same points (plus a smaller
  grid), so its seeds are those of the full run, but into a folder and results file of
  its own.
* Each stored trial keeps, besides the ``trials`` row of the results store (dRg^2,
  converged = certified minimum, max force, iterations, wall time, seed), a row of the
  table ``study_observables`` (JSON): the energy, the certificate (kind, zero and
  negative modes, saddles escaped), the affine/non-affine split and the bond
  measurements of :func:`measure`. A trial that is not a certified minimum is stored with
  ``converged = 0``, counted, and left out of every mean.

Choices (the grid)
------------------
* Networks: 2D triangular discs and 3D fcc balls (``openmm_chain.spatial``, spacing
  a = 10, rc = a/2), diluted to a mean coordination z with a protected random spanning
  tree; random Poisson-disk points joined by Delaunay, diluted to the same z; the
  lattices rewired with probability p; the two limits, a spanning tree (the lattice
  diluted to z = 2 (N-1)/N) and a dense random network (all pairs closer than
  ``DENSE_RADIUS``). 1D: Watts-Strogatz networks of N = 1000 at k = 2 ... 16 (z = k),
  as ring lattices (p = 0, the 1D analogue of a lattice patch) and small worlds
  (p = 0.7, the paper's), and the open nearest-neighbour chain (a tree). z counts every
  node, boundary ones included.
* ``Z_GRID_2D``, ``Z_GRID_3D``, ``Z_GRID_1D``: the z axis; ``None`` = the full lattice
  (z = 5.67 for the 500-node disc in the bulk, 5.6 with its boundary; 9.9 for the
  500-node ball).
* ``DMAX_Z``: the three prestrain bounds of the z sweep, 0.2, 0.5, 0.9.
* Sizes: see ``SIZE_*`` (2D 500 ... 20000 at three z, the full 2D lattice also at
  50000; 3D 300 ... 10000 at three z); dmax sweep ``DMAX_SMALL`` down to 0.05.
* Repulsion: eps in ``EPS_GRID`` at rc = a/2, and rc in ``RC_GRID`` at eps = 1.
* ENM: C-alpha network of the villin headpiece (``test.pdb`` shipped with OpenMM,
  35 residues) at ANM cutoffs ``ENM_CUTOFFS_NM``; the structure is fixed, so its ensemble
  is over prestrains only.
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._validate import check_choice, check_int, check_model
from .errors import OpenMMChainError
from .sweep import Trial

__all__ = [
    "ROOT_SEED", "PARTS", "DEFAULT_ENGINE", "DEFAULT_OUT", "QUICK_OUT", "STUDY_NETWORKS",
    "StudyPoint", "StudySweep", "StudyTrial", "StudyResult", "StudyStore", "measure",
    "run_study_trial", "study_sweeps", "parse_parts", "expected_cost", "study", "structure_path",
]

#: Root entropy of every trial seed of the study.
ROOT_SEED = 20261215

#: The parts of the study (``--part``).
PARTS = ("z", "size", "dmax", "topology", "repulsion", "enm", "snapshot")

#: Engine of ``study`` when --engine is not given; see the README for the measured costs.
DEFAULT_ENGINE = "openmm"

DEFAULT_OUT = os.path.join("results", "study")
QUICK_OUT = os.path.join("results", "study-quick")

#: Network kinds of a StudyPoint and their dimension (None: the ``dim`` parameter).
STUDY_NETWORKS = {"triangular": 2, "fcc": 3, "random": None, "ws": 1, "nn": 1, "enm": 3}

N_2D = 500
N_3D = 500
N_1D = 1000
DMAX_Z = (0.2, 0.5, 0.9)
DMAX_MAIN = 0.9
Z_GRID_2D = (2.5, 3.0, 3.5, 4.0, 4.5, 5.0, None)
Z_GRID_3D = (3.0, 3.5, 4.0, 5.0, 6.0, 8.0, None)
Z_GRID_1D = (2, 4, 6, 10, 16)  # Watts-Strogatz k = z, plus the open chain
#: 1D families: the ring lattice (p = 0, the analogue of a lattice patch) and the
#: paper's small world (p = 0.7).
WS_P = (0.0, 0.7)
TRIALS_Z = 4

SIZE_2D = (500, 1000, 2000, 4000, 8000, 20000)
SIZE_3D = (300, 500, 1000, 2000, 4000, 10000)
SIZE_Z_2D = (3.5, 4.5, None)
SIZE_Z_3D = (6.0, 8.0, None)
TRIALS_SIZE = {300: 4, 500: 4, 1000: 4, 2000: 3, 4000: 3, 8000: 2, 10000: 2, 20000: 2,
               50000: 2}
#: Larger 2D patches for the full lattice only (is its f growing like log N?).
SIZE_FULL_2D = (50000,)

DMAX_SMALL = (0.05, 0.1, 0.2, 0.3, 0.5, 0.7, 0.9)
DMAX_NETWORKS = (("triangular", 4.0), ("triangular", None), ("fcc", 6.0), ("fcc", None))
TRIALS_DMAX = 3

TOPOLOGY_Z = {2: 4.0, 3: 6.0}
REWIRE_P = (0.1, 0.5, 1.0)
#: Dense networks: every pair of random points closer than this (nm; a = 10).
DENSE_RADIUS = {2: 25.0, 3: 20.0}
TRIALS_TOPOLOGY = 4

EPS_GRID = (0.0, 0.1, 1.0, 10.0)
RC_GRID = (2.5, 5.0, 7.5)
REPULSION_NETWORKS = (("triangular", 4.0), ("fcc", 6.0))
TRIALS_REPULSION = 3

ENM_STRUCTURE = "openmm:test.pdb"
ENM_CUTOFFS_NM = (0.7, 0.8, 1.0, 1.2, 1.5, 2.0)
ENM_DMAX = (0.5, 0.9)
TRIALS_ENM = 6

SNAPSHOT = ("triangular", 500, 4.0, 0.9)

#: --quick: the same kinds of points on a much smaller grid, first trials only.
QUICK = {
    "z_2d": (3.0, 4.0, None), "z_3d": (6.0, None), "z_1d": (2, 6), "dmax_z": (0.5, 0.9),
    "trials": 2, "size_2d": (300, 1000), "size_3d": (300,), "size_z_2d": (4.5,),
    "size_z_3d": (None,), "dmax_small": (0.1, 0.9), "dmax_networks": (("triangular", None),),
    "rewire_p": (1.0,), "eps": (0.0, 1.0), "rc": (2.5,), "enm_cutoffs": (1.0, 1.5),
    "enm_dmax": (0.9,), "n_2d": 300, "n_3d": 300, "n_1d": 400,
}


def structure_path(name: str) -> Path:
    """A structure file by name: ``"openmm:FILE"`` is ``FILE`` in OpenMM's bundled
    ``openmm/app/data`` folder (so every installation has it); anything else is a
    path."""
    if name.startswith("openmm:"):
        import openmm.app

        return Path(openmm.app.__file__).parent / "data" / name.split(":", 1)[1]
    return Path(name)


def _fmt(value) -> str:
    if value is None:
        return "default"
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return str(value)


@dataclass(frozen=True)
class StudyPoint:
    """One model of the study.

    Attributes
    ----------
    network : str
        A key of :data:`STUDY_NETWORKS`.
    n : int
        Nodes (for ``"enm"``: the residues of the structure, for the record).
    params : tuple of (name, value)
        Generator parameters: ``z`` (dilution target, spatial kinds), ``p`` (rewiring,
        spatial kinds; Watts-Strogatz for ``"ws"``), ``k`` (``"ws"``), ``dim``/``join``
        (``"random"``), ``structure``/``enm_cutoff`` (``"enm"``, nm of the structure).
    dmax, gamma, eps, cutoff
        As :func:`openmm_chain.chain.make_chain` (cutoff None: a/2).
    """

    network: str
    n: int
    params: tuple = ()
    dmax: float = 0.9
    gamma: float = 1.0
    eps: float = 1.0
    cutoff: float | None = None

    def __post_init__(self):
        check_choice("network", self.network, tuple(STUDY_NETWORKS))
        check_int("n", self.n, minimum=2)
        if isinstance(self.params, dict):
            object.__setattr__(self, "params", tuple(sorted(self.params.items())))
        check_model("dmax", self.dmax)
        check_model("gamma", self.gamma)
        check_model("eps", self.eps)
        if self.cutoff is not None:
            check_model("cutoff", self.cutoff)

    @classmethod
    def make(cls, network, n, dmax, *, eps=1.0, cutoff=None, **params) -> "StudyPoint":
        params = {k: v for k, v in params.items() if v is not None}
        return cls(network, int(n), tuple(sorted(params.items())), float(dmax), 1.0,
                   float(eps), None if cutoff is None else float(cutoff))

    @property
    def param_dict(self) -> dict:
        return dict(self.params)

    @property
    def dim(self) -> int:
        d = STUDY_NETWORKS[self.network]
        return int(self.param_dict.get("dim", 2)) if d is None else d

    @property
    def key(self) -> str:
        gen = ",".join(f"{k}={_fmt(v)}" for k, v in self.params)
        return (f"study:{self.network}|n={self.n}|{gen}|dmax={_fmt(self.dmax)}|"
                f"gamma={_fmt(self.gamma)}|eps={_fmt(self.eps)}|cutoff={_fmt(self.cutoff)}")

    @property
    def point_id(self) -> int:
        return zlib.crc32(self.key.encode())

    def graph(self, rng):
        """The network of one realisation (``rng``: its network seed)."""
        params = self.param_dict
        if self.network in ("ws", "nn"):
            from .networks import make_network

            return make_network(self.network, self.n, rng=rng, **params)
        if self.network == "enm":
            from .spatial import elastic_network

            return elastic_network(structure_path(params["structure"]),
                                   cutoff=params["enm_cutoff"])
        # the patch or the random points, then dilution to z and rewiring with p, all from
        # one Generator (the order of openmm_chain.spatial's named kinds, which refuse
        # z < 2: the spanning tree z = 2 (n-1)/n is reached through dilute itself)
        from .spatial import dilute, fcc_lattice, random_network, rewire, triangular_lattice

        z = params.pop("z", None)
        p = params.pop("p", 0.0)
        gen = np.random.default_rng(rng)
        if self.network == "random":
            graph = random_network(self.n, params.pop("dim", 2), rng=gen, **params)
        else:
            make = triangular_lattice if self.network == "triangular" else fcc_lattice
            graph = make(self.n, **params)
        if z is not None:
            graph = dilute(graph, z, rng=gen)
        return rewire(graph, p, rng=gen) if p > 0.0 else graph

    def chain(self, seed):
        """The chain of one realisation: network from ``seed.spawn(2)[0]``, prestrain
        from ``[1]`` (as :func:`openmm_chain.sweep.chain_from_seed`)."""
        from .chain import make_chain

        net_seed, strain_seed = np.random.SeedSequence(
            seed.entropy, spawn_key=tuple(seed.spawn_key)).spawn(2)
        return make_chain(self.graph(net_seed), self.dmax, gamma=self.gamma, eps=self.eps,
                          cutoff=self.cutoff, rng=strain_seed)


@dataclass(frozen=True)
class StudyTrial(Trial):
    """One realisation of a :class:`StudyPoint` on one engine: a sweep
    :class:`~openmm_chain.sweep.Trial` (same key, seed and engine options, checked the
    same way) whose chain its point builds, on the OpenMM engine by default."""

    engine: str = "openmm"

    def build_chain(self):
        return self.point.chain(self.seed_sequence())


@dataclass(frozen=True)
class StudySweep:
    """A named list of ``(StudyPoint, trials)`` of one part of the study."""

    part: str
    name: str
    entries: tuple
    keep_positions: bool = False

    @property
    def n_trials(self) -> int:
        return sum(t for _, t in self.entries)

    def trials(self, root_seed: int, engine: str, **options) -> list:
        out = []
        for point, count in self.entries:
            parent = np.random.SeedSequence(root_seed, spawn_key=(point.point_id,))
            for r, child in enumerate(parent.spawn(count)):
                out.append(StudyTrial(point, r, int(child.entropy), tuple(child.spawn_key),
                                      engine, self.keep_positions, **options))
        return out


# ---------------------------------------------------------------------------------------
# one trial: relax and measure
# ---------------------------------------------------------------------------------------

def measure(chain, x) -> dict:
    """What the study records of a relaxed state ``x`` of ``chain`` (plain floats).

    The affine/non-affine split is :func:`openmm_chain.observables.affine_fit`: with the
    best similarity map (scale lambda, rotation R) and the non-affine field u,
    ``dRg^2 = (lambda^2 - 1) + sum |u|^2 / (n Rg0^2)`` exactly.

    The bond test of the folding mechanism: a bond b from i to j with initial vector
    ``l0 e`` ends as ``r_b = lambda l0 R e + w``, ``w = u_j - u_i``. Split ``w`` along
    ``R e`` (``w_par``) and across it (``w_perp``); then exactly
    ``r_b . R e = lambda l0 + w_par`` and ``(r_b . R e)^2 = r_b^2 - |w_perp|^2``. The
    least-squares scale of the bond vectors is therefore

        lambda_bond = sum l0 (r . R e) / sum l0^2
                    = sum l0 sign(r . R e) sqrt(r^2 - |w_perp|^2) / sum l0^2,

    and if every bond ends at its rest length (``r = l0hat``), the prediction is

        lambda_pred = sum l0 sign(r . R e) sqrt(max(l0hat^2 - |w_perp|^2, 0)) / sum l0^2,

    with no folding (``w_perp = 0``) ``lambda_rest = sum l0 l0hat / sum l0^2`` (~1 for
    equal l0: bonds at their rest lengths and no folding give no contraction at all).
    In 1D there is no transverse direction: ``w_perp = 0``.

    Returns
    -------
    dict
        ``lambda``, ``affine_part``, ``nonaffine_part``, ``lambda_bond``,
        ``lambda_pred``, ``lambda_rest``, ``wperp2`` (mean |w_perp|^2 / l0^2),
        ``folded`` (fraction of bonds with |w_perp| > l0hat), ``inverted`` (fraction with
        ``r . R e < 0``), ``r_over_rest_mean``, ``r_over_rest_rms`` (rms of r/l0hat - 1),
        ``r_over_rest_mean_w`` (stiffness-weighted mean), ``z`` (2 m / n).
    """
    from .observables import affine_fit, bond_stats

    x = np.asarray(x, dtype=float)
    x0 = np.asarray(chain.x0, dtype=float)
    fit = affine_fit(x0, x)
    i, j = chain.edges[:, 0], chain.edges[:, 1]
    b = bond_stats(chain, x)
    l0 = np.asarray(chain.l0, dtype=float)
    lhat = np.asarray(chain.rest_length, dtype=float)
    r = b.r
    if x.ndim == 1:
        e = np.sign(x0[j] - x0[i]) * float(np.sign(fit.scale) or 1.0)
        proj = (x[j] - x[i]) * e
        wperp2 = np.zeros_like(r)
    else:
        e = (x0[j] - x0[i]) @ fit.rotation.T / l0[:, None]
        d = x[j] - x[i]
        proj = np.einsum("ij,ij->i", d, e)
        wperp2 = np.maximum(r * r - proj * proj, 0.0)
    sgn = np.where(proj < 0, -1.0, 1.0)
    s2 = float(np.sum(l0 * l0))
    k = chain.stiffness
    return {
        "lambda": float(fit.scale), "affine_part": float(fit.affine_part),
        "nonaffine_part": float(fit.nonaffine_part),
        "lambda_bond": float(np.sum(l0 * proj) / s2),
        "lambda_pred": float(np.sum(l0 * sgn * np.sqrt(np.maximum(lhat**2 - wperp2, 0.0)))
                             / s2),
        "lambda_rest": float(np.sum(l0 * lhat) / s2),
        "wperp2": float(np.mean(wperp2 / l0**2)),
        "folded": float(np.mean(wperp2 > lhat**2)),
        "inverted": float(np.mean(proj < 0)),
        "r_over_rest_mean": float(np.mean(b.over_rest)),
        "r_over_rest_rms": float(np.sqrt(np.mean((b.over_rest - 1.0) ** 2))),
        "r_over_rest_mean_w": float(np.sum(k * b.over_rest) / np.sum(k)),
        "z": float(2.0 * chain.m / chain.n),
    }


@dataclass(frozen=True, eq=False)
class StudyResult:
    """What a study trial produced (pickles across processes)."""

    trial: StudyTrial
    delta_rg2: float
    converged: bool
    iterations: int
    max_force: float
    min_gap: float
    wall_time: float
    engine: str
    platform: str | None
    method: str | None
    observables: dict
    error: str | None = None
    x: np.ndarray | None = None
    precision: str | None = None
    force_tolerance: float | None = None

    def record(self) -> dict:
        """The results-store row (``trials`` columns) plus ``observables``."""
        from .sweep import store_record

        row = store_record(self.trial, self, prestrain="uniform", sigma=None, ordered=True)
        row["observables"] = self.observables
        return row


def run_study_trial(trial: StudyTrial) -> StudyResult:
    """Build, relax and measure one trial (the ``runner`` of :func:`run_sweep`).

    A failure of the package (no network sampled, no certified minimum) gives a result
    with ``converged=False`` and the message in ``error``; other exceptions propagate.
    """
    from .relax import relax

    t0 = time.perf_counter()
    try:
        chain = trial.build_chain()
        state = relax(chain, engine=trial.engine, **trial.engine_options())
    except OpenMMChainError as exc:
        return StudyResult(trial, math.nan, False, 0, math.nan, math.nan,
                           time.perf_counter() - t0, trial.engine, trial.platform, None,
                           {}, error=f"{type(exc).__name__}: {exc}")
    cert = state.certificate
    obs = {"energy": float(state.energy), "dim": chain.dim, "n": chain.n, "m": chain.m,
           "kind": None if cert is None else cert.kind,
           "zero_modes": state.zero_modes,
           "negative_modes": None if cert is None else cert.negative_modes,
           "saddles_escaped": int(state.saddles_escaped), "contacts": int(state.contacts)}
    if np.all(np.isfinite(state.x)):
        obs.update(measure(chain, state.x))
    error = None
    if not state.converged:
        error = (f"not a certified minimum ({obs['kind']}), max force "
                 f"{state.max_force:.3e}, tolerance {state.force_tolerance:.3e}")
    return StudyResult(
        trial=trial, delta_rg2=float(state.delta_rg2), converged=bool(state.converged),
        iterations=int(state.iterations), max_force=float(state.max_force),
        min_gap=float(state.min_gap), wall_time=time.perf_counter() - t0,
        engine=state.engine, platform=state.platform, method=state.method,
        observables=obs, error=error,
        x=np.array(state.x, dtype=float) if trial.keep_positions else None,
        precision=state.precision, force_tolerance=float(state.force_tolerance))


# ---------------------------------------------------------------------------------------
# the store: the results file plus one table of observables
# ---------------------------------------------------------------------------------------

_OBS_SCHEMA = """CREATE TABLE IF NOT EXISTS study_observables (
    trial_key TEXT NOT NULL, engine TEXT NOT NULL, observables_json TEXT NOT NULL,
    PRIMARY KEY (trial_key, engine))"""


class StudyStore:
    """A :class:`~openmm_chain.store.ResultsStore` with the table ``study_observables``
    beside its ``trials``: what :func:`run_sweep` needs (``finished``, ``write``) and
    :meth:`rows`, each stored trial joined with its observables.

    The observables are committed before the trial row, so a trial counted as finished
    always has them (a run killed in between recomputes the trial and replaces them).
    """

    def __init__(self, path, *, readonly: bool = False):
        from .store import ResultsStore

        self.results = ResultsStore(path, readonly=readonly)
        self.path = self.results.path
        mode = "ro" if readonly else "rw"
        self._con = sqlite3.connect(f"file:{os.path.abspath(self.path)}?mode={mode}",
                                    uri=True, timeout=30.0)
        if not readonly:
            with self._con:
                self._con.execute(_OBS_SCHEMA)

    def close(self) -> None:
        self._con.close()
        self.results.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def finished(self, *, with_positions: bool = False) -> set:
        return self.results.finished(with_positions=with_positions)

    def write(self, record: dict, *, run_id=None) -> bool:
        obs = record.get("observables") or {}
        with self._con:
            self._con.execute(
                "INSERT OR REPLACE INTO study_observables VALUES (?, ?, ?)",
                (record["trial_key"], record["engine"],
                 json.dumps(obs, sort_keys=True, allow_nan=True)))
        return self.results.write(record, run_id=run_id)

    def start_run(self, **info) -> int:
        return self.results.start_run(**info)

    def finish_run(self, run_id, **info) -> None:
        self.results.finish_run(run_id, **info)

    def runs(self) -> list:
        return self.results.runs()

    def get(self, trial_id):
        return self.results.get(trial_id)

    def rows(self, *, engine=None, positions=False) -> list:
        obs = {(k, e): json.loads(j) for k, e, j in self._con.execute(
            "SELECT trial_key, engine, observables_json FROM study_observables")}
        out = []
        for r in self.results.rows(engine=engine, positions=positions):
            r = dict(r)
            r["obs"] = obs.get((r["trial_key"], r["engine"]), {})
            out.append(r)
        return out


# ---------------------------------------------------------------------------------------
# the grid
# ---------------------------------------------------------------------------------------

def _lattice(dim):
    return "triangular" if dim == 2 else "fcc"


def study_sweeps(part: str, quick: bool = False) -> list:
    """The sweeps of one part of the study (see the module notes for the grid)."""
    q = QUICK if quick else None
    trials = (lambda full: q["trials"]) if q else (lambda full: full)
    n2 = q["n_2d"] if q else N_2D
    n3 = q["n_3d"] if q else N_3D
    n1 = q["n_1d"] if q else N_1D
    P = StudyPoint.make
    if part == "z":
        dmaxs = q["dmax_z"] if q else DMAX_Z
        t = trials(TRIALS_Z)
        e = []
        for dmax in dmaxs:
            e += [(P("triangular", n2, dmax, z=z), t) for z in (q["z_2d"] if q else Z_GRID_2D)]
            e += [(P("fcc", n3, dmax, z=z), t) for z in (q["z_3d"] if q else Z_GRID_3D)]
            e += [(P("ws", n1, dmax, k=k, p=p), t) for k in (q["z_1d"] if q else Z_GRID_1D)
                  for p in WS_P]
            e.append((P("nn", n1, dmax), t))
        return [StudySweep("z", "z", tuple(e))]
    if part == "size":
        e = []
        for name, ns, zs in (("triangular", q["size_2d"] if q else SIZE_2D,
                              q["size_z_2d"] if q else SIZE_Z_2D),
                             ("fcc", q["size_3d"] if q else SIZE_3D,
                              q["size_z_3d"] if q else SIZE_Z_3D)):
            for n in ns:
                e += [(P(name, n, DMAX_MAIN, z=z), trials(TRIALS_SIZE.get(n, 2))) for z in zs]
        if not q:
            e += [(P("triangular", n, DMAX_MAIN), TRIALS_SIZE[n]) for n in SIZE_FULL_2D]
        return [StudySweep("size", "size", tuple(e))]
    if part == "dmax":
        e = []
        for name, z in (q["dmax_networks"] if q else DMAX_NETWORKS):
            n = n2 if name == "triangular" else n3
            e += [(P(name, n, dmax, z=z), trials(TRIALS_DMAX))
                  for dmax in (q["dmax_small"] if q else DMAX_SMALL)]
        return [StudySweep("dmax", "dmax", tuple(e))]
    if part == "topology":
        e = []
        t = trials(TRIALS_TOPOLOGY)
        for dim in (2, 3):
            n, z = (n2 if dim == 2 else n3), TOPOLOGY_Z[dim]
            e.append((P(_lattice(dim), n, DMAX_MAIN, z=z), t))
            e.append((P("random", n, DMAX_MAIN, z=z, dim=dim, join="delaunay"), t))
            e += [(P(_lattice(dim), n, DMAX_MAIN, z=z, p=p), t)
                  for p in (q["rewire_p"] if q else REWIRE_P)]
            # the two limits: a spanning tree (springs in series) and a dense network
            e.append((P(_lattice(dim), n, DMAX_MAIN, z=2.0 * (n - 1) / n), t))
            e.append((P("random", n, DMAX_MAIN, dim=dim, join="radius",
                        radius=DENSE_RADIUS[dim]), t))
        return [StudySweep("topology", "topology", tuple(e))]
    if part == "repulsion":
        e = []
        t = trials(TRIALS_REPULSION)
        for name, z in REPULSION_NETWORKS:
            n = n2 if name == "triangular" else n3
            e += [(P(name, n, DMAX_MAIN, z=z, eps=eps), t)
                  for eps in (q["eps"] if q else EPS_GRID)]
            e += [(P(name, n, DMAX_MAIN, z=z, cutoff=rc), t)
                  for rc in (q["rc"] if q else RC_GRID)]
        return [StudySweep("repulsion", "repulsion", tuple(e))]
    if part == "enm":
        e = [(P("enm", 35, dmax, structure=ENM_STRUCTURE, enm_cutoff=c), trials(TRIALS_ENM))
             for dmax in (q["enm_dmax"] if q else ENM_DMAX)
             for c in (q["enm_cutoffs"] if q else ENM_CUTOFFS_NM)]
        return [StudySweep("enm", "enm", tuple(e))]
    if part == "snapshot":
        name, n, z, dmax = SNAPSHOT
        return [StudySweep("snapshot", "snapshot",
                           ((P(name, n2 if q else n, dmax, z=z), 1),), keep_positions=True)]
    raise ValueError(f"part: expected one of {', '.join(PARTS)}, found {part!r}")


def expected_cost(point: StudyPoint) -> float:
    """A rough relative cost of one trial (to start the long ones first; measured on
    2 cores: N^1.5, 3D about 5x 2D, below Maxwell's z = 2d about 5x more)."""
    d = point.dim
    cost = (point.n / 500.0) ** 1.5 * (5.0 if d == 3 else 1.0 if d == 2 else 0.1)
    z = point.param_dict.get("z")
    if d > 1 and z is not None and 2.5 < z < 2 * d:
        cost *= 5.0
    return cost


def parse_parts(text: str) -> tuple:
    """``"all"``, one part or a comma-separated list -> part names.

    Raises
    ------
    ValueError
        For a name that is not a part (the message lists them).
    """
    names = []
    for part in str(text).split(","):
        part = part.strip().lower()
        if part == "all":
            names.extend(PARTS)
        elif part in PARTS:
            names.append(part)
        else:
            raise ValueError(f"part: expected one of {', '.join(PARTS)}, a comma-separated "
                             f"list of them or 'all', found {part!r}")
    return tuple(dict.fromkeys(names))


def part_rows(part, rows, quick, seed, engine) -> list:
    """The stored rows of ``part``'s trials (each gains ``point``: its StudyPoint, and
    ``trial``: its StudyTrial)."""
    by_key = {r["trial_key"]: r for r in rows}
    out = []
    for sw in study_sweeps(part, quick):
        for t in sw.trials(seed, engine):
            r = by_key.get(t.key)
            if r is not None:
                out.append(dict(r, point=t.point, trial=t, part=part))
    return out


# ---------------------------------------------------------------------------------------
# the command
# ---------------------------------------------------------------------------------------

def study(parts=PARTS, *, quick=False, engine=DEFAULT_ENGINE, workers=None, scheduler=None,
          results=None, out=None, seed=ROOT_SEED, progress=None, command=None,
          platform=None, precision=None) -> dict:
    """Run the study's sweeps that the results file does not hold yet, then draw the
    figures and write ``findings.md`` from the stored trials.

    Parameters
    ----------
    parts : sequence of str
        See :data:`PARTS`.
    quick : bool
        The small grid of :data:`QUICK` (minutes); default folder :data:`QUICK_OUT`.
    engine : {"openmm", "reference"}
    workers, scheduler
        As :func:`openmm_chain.reproduce.reproduce`.
    results : path, optional
        Default ``out/study.sqlite``.
    out : path, optional
        Default :data:`DEFAULT_OUT` (:data:`QUICK_OUT` with ``quick``).

    Returns
    -------
    dict
        ``files``, ``report`` (SweepReport), ``run_id``, ``lines``.

    Raises
    ------
    ValueError
        Bad part names, engine, platform, workers, seed, ``out`` or ``results``; a
        quick run into a full run's folder or results file (checked before anything is
        created).
    """
    from . import study_plots, study_report
    from .reproduce import check_destination
    from .sweep import (
        check_engine_options,
        check_run_workers,
        connect,
        default_workers,
        run_recorded,
    )

    t0 = time.perf_counter()
    parts = tuple(parts)
    for p in parts:
        check_choice("part", p, PARTS)
    check_engine_options(engine, platform=platform, precision=precision)
    workers = check_run_workers(workers, scheduler)
    check_int("seed", seed, minimum=0)
    if out is None:
        out = QUICK_OUT if quick else DEFAULT_OUT
    out, results = check_destination(out, results)
    if results == out / "results.sqlite":
        results = out / "study.sqlite"
    _refuse_mixing(out, results, quick)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"out: cannot create the folder {str(out)!r}: {exc.strerror}") from None

    options = {k: v for k, v in (("platform", platform), ("precision", precision))
               if v is not None}
    with StudyStore(results) as store:
        client, close = (None, lambda: None)
        if scheduler is not None:
            client, close = connect(scheduler, workers)
        try:
            trials = [t for p in parts for sw in study_sweeps(p, quick)
                      for t in sw.trials(seed, engine, **options)]
            # the longest trials first, so that the run does not end waiting on one
            trials.sort(key=lambda t: -expected_cost(t.point))
            run_id = store.start_run(
                command=command, figures="study:" + ",".join(parts), quick=int(quick),
                engine=engine,
                workers=None if client is not None else (workers or default_workers()),
                scheduler=None if scheduler is None else str(scheduler))
            report = run_recorded(trials, store, run_id, t0=t0, workers=workers,
                                  scheduler=client, progress=progress,
                                  runner=run_study_trial)
        finally:
            close()
        rows = store.rows(engine=engine, positions=True)
        data = {p: part_rows(p, rows, quick, seed, engine) for p in PARTS}
        files = study_plots.draw_all(data, out, parts=parts)
        wall = time.perf_counter() - t0
        store.finish_run(run_id, wall_time_s=wall)
        md = study_report.report(data, runs=store.runs(), engine=engine, quick=quick,
                                 seed=seed, run_id=run_id, figures=files)
    path = out / "findings.md"
    path.write_text(md)
    files.append(path)
    lines = [
        f"engine       {engine}",
        f"trials       {report.requested} requested: {report.computed} computed, "
        f"{report.reused} reused from {results}",
        f"not certified {report.not_converged} (stored with converged=0, left out of means)",
        f"wall time    {wall:.1f} s",
        *[f"wrote        {p}" for p in files],
    ]
    return {"files": files, "report": report, "run_id": run_id, "lines": lines}


def _refuse_mixing(out, results, quick) -> None:
    """A quick run never writes into a full run's folder or results file, nor a full
    run into a quick one's (their trials would mix in one report)."""
    md = Path(out) / "findings.md"
    if md.is_file():
        text = md.read_text(errors="replace")
        full = "- mode: full" in text
        if quick and full:
            raise ValueError(f"quick: {str(out)!r} holds the findings of a full run; a "
                             f"--quick run goes to a folder of its own (default {QUICK_OUT})")
        if not quick and "- mode: **quick**" in text:
            raise ValueError(f"out: {str(out)!r} holds the findings of a --quick run; a full "
                             f"run goes to a folder of its own (default {DEFAULT_OUT})")
    if Path(results).is_file():
        try:
            con = sqlite3.connect(f"file:{os.path.abspath(results)}?mode=ro", uri=True)
            try:
                modes = {int(q) for (q,) in con.execute(
                    "SELECT quick FROM runs WHERE quick IS NOT NULL")}
            finally:
                con.close()
        except sqlite3.Error:
            return  # not a results file: the store says so with its own message
        if modes and (1 if quick else 0) not in modes:
            kind = "full" if quick else "--quick"
            raise ValueError(f"results: {str(results)!r} holds a {kind} run; quick and full "
                             "runs keep separate results files (omit --results and --out "
                             "for the defaults)")
