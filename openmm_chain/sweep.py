"""Parameter sweeps: a grid of model parameters times a number of trials, run in parallel.

Contract
--------
* A :class:`Point` is one set of model parameters (network, size, generator parameters,
  prestrain bound and law, force parameters); a :class:`Sweep` is a named list of points,
  each with its number of trials. :meth:`Sweep.trials` expands it into :class:`Trial`
  objects for a root seed and an engine.
* Seeds (SPEC 7). The trials of a point are ``SeedSequence(root, spawn_key=(point_id,))
  .spawn(trials)``, where ``point_id`` is a 32-bit CRC of the point's canonical key; so
  trial ``r`` of a point has the seed ``SeedSequence(root, spawn_key=(point_id, r))``
  whatever else the sweep holds (adding a point or more trials never changes the others,
  and the ``--quick`` trials are the first trials of the full run). Each trial splits its
  seed once more, ``network_seed, prestrain_seed = seed.spawn(2)``: its network AND its
  prestrain come from its own stream. The root entropy and the spawn key are stored with
  the result, and :func:`rerun_trial` rebuilds the trial from them alone.
* :func:`run_sweep` runs the trials that the results store does not hold yet, on local
  processes (default: one single-threaded worker per core) or on a Dask ``distributed``
  cluster (``scheduler=ADDRESS``, ``"local"`` or a ``distributed.Client``). Results are
  written by the calling process, one committed row per trial, as they complete: a sweep
  killed at any moment loses at most the trials in flight, and running it again skips
  the finished ones.
* A relaxation that did not converge is stored with ``converged = 0`` and left out of
  every mean (:func:`summarize` counts it separately).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import itertools
import json
import math
import multiprocessing as mp
import os
import signal
import threading
import time
import zlib
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

import numpy as np

from ._validate import check_choice, check_int, check_model
from .chain import PRESTRAIN_LAWS, make_chain
from .errors import OpenMMChainError, SchedulerError, WorkerPoolError
from .networks import NETWORKS, make_network
from .relax import ENGINES, PLATFORMS

__all__ = [
    "Point",
    "Sweep",
    "Trial",
    "TrialResult",
    "SchedulerError",
    "chain_from_seed",
    "network_from_seed",
    "store_record",
    "check_engine_options",
    "run_trial",
    "run_sweep",
    "run_recorded",
    "rerun_trial",
    "trial_from_record",
    "execute",
    "connect",
    "default_workers",
    "max_workers",
    "SweepReport",
    "WORKER_MEMORY_MB",
    "WORKERS_PER_CORE",
]

#: Thread-count variables set to 1 in every worker: the trials are the parallelism, and
#: BLAS/OpenMP threads on top of one process per core only oversubscribe the machine.
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
              "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS", "OPENMM_CPU_THREADS",
              "OPENMM_CHAIN_THREADS")

#: Seconds to wait for a Dask scheduler before giving up with :class:`SchedulerError`.
CONNECT_TIMEOUT_S = 5.0

#: Memory budgeted per local worker process (MB): a spawned worker that has run one
#: N = 2000 trial peaks at ~100 MB (reference engine) to ~120 MB (OpenMM engine).
WORKER_MEMORY_MB = 150
#: Local workers allowed per core: the trials are CPU-bound and single-threaded, so more
#: processes than cores only share the same cores; a few per core are tolerated.
WORKERS_PER_CORE = 4

#: Seconds a terminated worker gets to exit before it is killed (after Ctrl-C).
_STOP_GRACE_S = 1.0


# ---------------------------------------------------------------------------------------
# definitions
# ---------------------------------------------------------------------------------------

def _fmt(value) -> str:
    """Canonical text of a parameter value (repr of floats: exact, round-trips)."""
    if isinstance(value, bool):
        return str(value)
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    if value is None:
        return "default"
    return str(value)


@dataclass(frozen=True)
class Point:
    """One set of model parameters, checked when made (before any worker starts).

    Attributes
    ----------
    network : {"ws", "sf", "eh", "nn"}
        A kind of :data:`openmm_chain.networks.NETWORKS`.
    n : int
        Number of masses (at least the kind's ``min_n``).
    params : tuple of (str, value) pairs
        Generator parameters, sorted by name (pass a dict to :meth:`make`); names and
        values are checked against the kind's parameters (unknown names refused). Only
        the given ones are kept: the rest take the generator's defaults.
    dmax : float
        Prestrain bound, in (0, 1).
    gamma : float, kJ/mol/nm
        Stiffness scale, > 0.
    eps : float, kJ/mol nm^2
        Repulsion strength, >= 0 (0: no repulsion).
    cutoff : float or None, nm
        Repulsion range, > 0 (None: the chain's default, half the spacing).
    prestrain : {"uniform", "truncnorm"}
        Prestrain law.
    sigma : float or None
        Width of the "truncnorm" law (None: dmax / 2); only with that law.

    Raises
    ------
    ValueError, TypeError
        For any bad value, naming the attribute (unknown generator parameters: TypeError
        listing the accepted names).
    """

    network: str
    n: int
    params: tuple = ()
    dmax: float = 0.9
    gamma: float = 1.0
    eps: float = 1.0
    cutoff: float | None = None
    prestrain: str = "uniform"
    sigma: float | None = None

    def __post_init__(self):
        check_choice("network", self.network, tuple(NETWORKS))
        kind = NETWORKS[self.network]
        check_int("n", self.n, minimum=kind.min_n)
        if isinstance(self.params, dict):
            object.__setattr__(self, "params", tuple(sorted(self.params.items())))
        kind.check(dict(self.params), self.n, where="Point")
        check_model("dmax", self.dmax)
        check_model("gamma", self.gamma)
        check_model("eps", self.eps)
        if self.cutoff is not None:
            check_model("cutoff", self.cutoff)
        check_choice("prestrain", self.prestrain, PRESTRAIN_LAWS)
        if self.sigma is not None:
            check_model("sigma", self.sigma)
            if self.prestrain != "truncnorm":
                raise ValueError(f"sigma: only the truncnorm prestrain has a width, found "
                                 f"prestrain {self.prestrain!r}")

    @classmethod
    def make(cls, network, n, dmax, **params) -> "Point":
        """``Point.make("ws", 2000, 0.9, k=6, p=0.7)``; ``gamma``, ``eps``, ``cutoff``,
        ``prestrain`` and ``sigma`` are taken from ``params`` if given, the rest go to the
        network generator."""
        model = {name: params.pop(name) for name in
                 ("gamma", "eps", "cutoff", "prestrain", "sigma") if name in params}
        return cls(network=network, n=n, params=tuple(sorted(params.items())),
                   dmax=dmax, **model)

    @property
    def param_dict(self) -> dict:
        return dict(self.params)

    @property
    def key(self) -> str:
        """Canonical text of every parameter: equal keys mean the same model."""
        gen = ",".join(f"{k}={_fmt(v)}" for k, v in self.params)
        key = (f"{self.network}|n={self.n}|{gen}|dmax={_fmt(self.dmax)}|"
               f"gamma={_fmt(self.gamma)}|eps={_fmt(self.eps)}|cutoff={_fmt(self.cutoff)}|"
               f"prestrain={self.prestrain}")
        # sigma joined the key later: absent when not set, so older keys are unchanged
        return key if self.sigma is None else f"{key}|sigma={_fmt(self.sigma)}"

    @property
    def point_id(self) -> int:
        """32-bit CRC of :attr:`key`: the first element of the trials' spawn keys."""
        return zlib.crc32(self.key.encode())

    def get(self, name, default=None):
        """A generator parameter by name."""
        return self.param_dict.get(name, default)


def _fresh_seed(seed) -> np.random.SeedSequence:
    """A SeedSequence equal to ``seed`` (an int or SeedSequence) with no child spawned."""
    if isinstance(seed, np.random.SeedSequence):
        return np.random.SeedSequence(seed.entropy, spawn_key=tuple(seed.spawn_key),
                                      pool_size=seed.pool_size)
    return np.random.SeedSequence(check_int("seed", seed, minimum=0))


def chain_from_seed(point: Point, seed):
    """The chain of one realisation of ``point``: the recipe of every trial.

    ``network_seed, prestrain_seed = seed.spawn(2)``: the network comes from the first
    child, the prestrain from the second. The result depends only on the seed's entropy
    and spawn key (not on children spawned from it before), so it can be rebuilt alone.

    Parameters
    ----------
    point : Point
    seed : int or numpy.random.SeedSequence

    Returns
    -------
    Chain

    Examples
    --------
    >>> a = chain_from_seed(Point.make("ws", 40, 0.9, k=4, p=0.5), 7)
    >>> b = chain_from_seed(Point.make("ws", 40, 0.9, k=4, p=0.5), 7)
    >>> bool((a.delta == b.delta).all()), a.n, a.m
    (True, 40, 80)
    """
    net_seed, strain_seed = _fresh_seed(seed).spawn(2)
    graph = make_network(point.network, point.n, rng=net_seed, **point.param_dict)
    return make_chain(graph, point.dmax, gamma=point.gamma, eps=point.eps,
                      cutoff=point.cutoff, prestrain=point.prestrain, sigma=point.sigma,
                      rng=strain_seed)


def network_from_seed(point: Point, seed):
    """The network alone of one realisation of ``point``: the graph
    :func:`chain_from_seed` builds from the same seed (its first child stream).

    Examples
    --------
    >>> p = Point.make("ws", 40, 0.9, k=4, p=0.5)
    >>> sorted(network_from_seed(p, 7).edges) == sorted(map(tuple, chain_from_seed(p, 7).edges))
    True
    """
    net_seed, _ = _fresh_seed(seed).spawn(2)
    return make_network(point.network, point.n, rng=net_seed, **point.param_dict)


def check_engine_options(engine, *, tolerance=None, platform=None, precision=None) -> None:
    """Check the engine and its options where they enter (a trial, a sweep, the command
    line), before any worker starts.

    ``tolerance`` (kJ/mol/nm, > 0) applies to both engines; ``platform`` and
    ``precision`` to the OpenMM engine only. Whether a platform is installed here is
    checked by :func:`run_sweep` (a Dask worker elsewhere may have one this machine lacks).
    """
    check_choice("engine", engine, ENGINES)
    if tolerance is not None:
        check_model("tolerance", tolerance)
    if engine != "openmm":
        given = [n for n, v in (("platform", platform), ("precision", precision))
                 if v is not None]
        if given:
            raise ValueError(f"{', '.join(given)}: options of the openmm engine, found with "
                             f"engine {engine!r} (which has no platform or precision)")
        return
    if platform is not None:
        check_choice("platform", platform, tuple(PLATFORMS))
    if precision is not None:
        accepted = PLATFORMS[platform] if platform is not None else tuple(
            dict.fromkeys(p for ps in PLATFORMS.values() for p in ps))
        if precision not in accepted:
            where = f"platform {platform} accepts" if platform is not None else "expected"
            raise ValueError(f"precision: {where} {', '.join(repr(c) for c in accepted)}, "
                             f"found {precision!r}")


@dataclass(frozen=True)
class Trial:
    """One realisation of a :class:`Point` (its network and prestrain) on one engine.

    ``tolerance`` (kJ/mol/nm; None: the engine's default), ``platform`` and ``precision``
    (OpenMM engine only; None: its defaults) are passed to :func:`openmm_chain.relax`
    and recorded with the result. They are not part of :attr:`key`: a trial is the same
    model realisation whatever platform relaxes it.
    """

    point: Point
    replicate: int
    entropy: int
    spawn_key: tuple
    engine: str = "reference"
    keep_positions: bool = False
    tolerance: float | None = None
    platform: str | None = None
    precision: str | None = None

    def __post_init__(self):
        check_engine_options(self.engine, tolerance=self.tolerance, platform=self.platform,
                             precision=self.precision)

    @property
    def key(self) -> str:
        """Unique text of the trial (with :attr:`engine` it is the store's unique key)."""
        return f"{self.point.key}#{self.replicate}@{self.entropy}"

    def seed_sequence(self) -> np.random.SeedSequence:
        """The trial's own seed, rebuilt from the stored entropy and spawn key."""
        return np.random.SeedSequence(self.entropy, spawn_key=tuple(self.spawn_key))

    def build_chain(self):
        """The trial's chain: :func:`chain_from_seed` of its point and seed."""
        return chain_from_seed(self.point, self.seed_sequence())

    def engine_options(self) -> dict:
        """Keyword arguments of :func:`openmm_chain.relax` for this trial."""
        options = {"tolerance": self.tolerance, "platform": self.platform,
                   "precision": self.precision}
        return {k: v for k, v in options.items() if v is not None}


@dataclass(frozen=True)
class Sweep:
    """A named grid of points, each with its number of trials.

    Attributes
    ----------
    name : str
    entries : tuple of (Point, int)
        Each point and how many trials it gets.
    keep_positions : bool
        Store the final positions of every trial (Fig. 1 needs them for the per-node
        histograms).
    """

    name: str
    entries: tuple
    keep_positions: bool = False

    def __post_init__(self):
        entries = tuple((pt, check_int(f"{self.name}: trials", t, minimum=1))
                        for pt, t in self.entries)
        object.__setattr__(self, "entries", entries)

    @classmethod
    def grid(cls, name, network, ns, dmaxs, trials, keep_positions=False, **axes) -> "Sweep":
        """Every combination of ``ns`` x ``dmaxs`` x the values of ``axes``.

        ``trials`` is an int or a mapping ``{n: trials}``; each keyword of ``axes`` is a
        generator (or model) parameter with a sequence (or one value). Every point is
        checked here (:class:`Point`).
        """
        names = sorted(axes)
        values = [axes[a] if isinstance(axes[a], (list, tuple)) else (axes[a],) for a in names]
        entries = []
        for n in ns:
            t = trials[n] if isinstance(trials, dict) else trials
            for combo in itertools.product(*values):
                for dmax in dmaxs:
                    entries.append((Point.make(network, n, dmax, **dict(zip(names, combo))), t))
        return cls(name, tuple(entries), keep_positions)

    @property
    def n_trials(self) -> int:
        return sum(t for _, t in self.entries)

    def trials(self, root_seed: int, engine: str = "reference", *, tolerance=None,
               platform=None, precision=None) -> list[Trial]:
        """The sweep's trials for ``root_seed`` (an int: the root entropy) on ``engine``.

        ``tolerance``, ``platform`` and ``precision`` go to every trial (see
        :class:`Trial`); all are checked here, before any worker starts.
        """
        root_seed = check_int("root_seed", root_seed, minimum=0)
        check_engine_options(engine, tolerance=tolerance, platform=platform,
                             precision=precision)
        out = []
        for point, count in self.entries:
            parent = np.random.SeedSequence(root_seed, spawn_key=(point.point_id,))
            for r, child in enumerate(parent.spawn(count)):
                out.append(Trial(point, r, int(child.entropy), tuple(child.spawn_key),
                                 engine, self.keep_positions, tolerance, platform,
                                 precision))
        return out


# ---------------------------------------------------------------------------------------
# one trial
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class TrialResult:
    """What a trial produced (plain numbers and arrays: it pickles across processes).

    ``force_tolerance`` (kJ/mol/nm) is the tolerance the relaxation applied (the
    trial's ``tolerance`` or the engine's default); ``platform``/``precision`` those it
    ran on.
    """

    trial: Trial
    delta_rg2: float
    converged: bool
    ordered: bool
    iterations: int
    max_force: float
    min_gap: float
    wall_time: float
    engine: str
    platform: str | None
    method: str | None
    error: str | None = None
    x: np.ndarray | None = None
    precision: str | None = None
    force_tolerance: float | None = None

    def record(self) -> dict:
        """The row written to the results store."""
        p = self.trial.point
        return store_record(self.trial, self, prestrain=p.prestrain, sigma=p.sigma,
                            ordered=self.ordered)


def store_record(trial, result, *, prestrain: str, sigma, ordered: bool) -> dict:
    """The row of the results store's ``trials`` table for ``trial`` and its ``result``:
    the one layout of a stored trial (sweeps and the 2D/3D study write it alike).

    ``trial`` has ``key``, ``point`` (with ``key``, ``network``, ``n``, ``params``,
    ``dmax``, ``gamma``, ``eps``, ``cutoff``), ``replicate``, ``entropy``, ``spawn_key``
    and ``tolerance``; ``result`` the fields of :class:`TrialResult`.
    """
    t, p, r = trial, trial.point, result
    return {
        "trial_key": t.key, "point_key": p.key, "network": p.network, "n": p.n,
        "params_json": json.dumps(dict(p.params), sort_keys=True), "dmax": p.dmax,
        "gamma": p.gamma, "eps": p.eps, "cutoff": p.cutoff, "prestrain": prestrain,
        "sigma": sigma, "replicate": t.replicate, "seed_entropy": str(t.entropy),
        "spawn_key": json.dumps(list(t.spawn_key)), "engine": r.engine,
        "platform": r.platform, "precision": r.precision,
        "tolerance_kj_mol_nm": t.tolerance,
        "force_tolerance_kj_mol_nm": r.force_tolerance, "method": r.method,
        "delta_rg2": r.delta_rg2, "converged": int(r.converged),
        "ordered": int(ordered), "iterations": r.iterations,
        "max_force": r.max_force, "min_gap": r.min_gap,
        "wall_time_s": r.wall_time, "error": r.error, "x": r.x,
    }


def run_trial(trial: Trial) -> TrialResult:
    """Build the trial's chain from its seed and relax it on ``trial.engine``.

    A failure of the package (:class:`~openmm_chain.errors.OpenMMChainError`: no
    connected network sampled, no convergence, a lost ordering) gives a result with
    ``converged=False`` and the message in ``error``; any other exception (a bug, a
    missing engine) propagates. The trial's input was checked when it was made.
    """
    from .relax import relax

    t0 = time.perf_counter()
    try:
        chain = trial.build_chain()
        state = relax(chain, engine=trial.engine, **trial.engine_options())
    except OpenMMChainError as exc:
        return TrialResult(trial, math.nan, False, False, 0, math.nan, math.nan,
                           time.perf_counter() - t0, trial.engine, trial.platform, None,
                           error=f"{type(exc).__name__}: {exc}", precision=trial.precision)
    x = np.array(state.x, dtype=float) if trial.keep_positions else None
    error = None if state.converged else state.failure  # the engine's true reason
    return TrialResult(
        trial=trial, delta_rg2=float(state.delta_rg2), converged=bool(state.converged),
        ordered=bool(state.ordered), iterations=int(state.iterations),
        max_force=float(state.max_force), min_gap=float(state.min_gap),
        wall_time=time.perf_counter() - t0, engine=state.engine, platform=state.platform,
        method=state.method, error=error, x=x,
        precision=state.precision,
        force_tolerance=float(state.force_tolerance))


def trial_from_record(row) -> Trial:
    """Rebuild a :class:`Trial` from a stored row (a mapping of its columns)."""
    params = json.loads(row["params_json"])
    sigma = row.get("sigma")
    point = Point(network=row["network"], n=int(row["n"]), params=tuple(sorted(params.items())),
                  dmax=float(row["dmax"]), gamma=float(row["gamma"]), eps=float(row["eps"]),
                  cutoff=None if row["cutoff"] is None else float(row["cutoff"]),
                  prestrain=row["prestrain"], sigma=None if sigma is None else float(sigma))
    openmm = row["engine"] == "openmm"
    tolerance = row.get("tolerance_kj_mol_nm")
    return Trial(point, int(row["replicate"]), int(row["seed_entropy"]),
                 tuple(json.loads(row["spawn_key"])), row["engine"],
                 keep_positions=row.get("x") is not None,
                 tolerance=None if tolerance is None else float(tolerance),
                 platform=row.get("platform") if openmm else None,
                 precision=row.get("precision") if openmm else None)


def rerun_trial(store, trial_id: int) -> TrialResult:
    """Re-run one stored trial alone, from its stored parameters, seed, engine, platform,
    precision and tolerance.

    With the same engine and platform the result equals the stored one (the reference
    engine is deterministic to the last bit).
    """
    return run_trial(trial_from_record(store.get(trial_id)))


# ---------------------------------------------------------------------------------------
# execution
# ---------------------------------------------------------------------------------------

def default_workers() -> int:
    """One worker per core available to this process."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _available_memory_mb() -> float | None:
    """Memory available to new processes (MB; Linux MemAvailable), None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") / 2**20
    except (ValueError, OSError, AttributeError):
        return None


def max_workers() -> tuple[int, str]:
    """The most local worker processes this machine allows, and the rule in words.

    ``min(WORKERS_PER_CORE x cores, available memory / WORKER_MEMORY_MB)``, at least 1.
    """
    cores = default_workers()
    limit, parts = WORKERS_PER_CORE * cores, [f"{WORKERS_PER_CORE} per core on {cores} cores"]
    memory = _available_memory_mb()
    if memory is not None:
        limit = min(limit, int(memory // WORKER_MEMORY_MB))
        parts.append(f"{WORKER_MEMORY_MB} MB each in {memory / 1024:.1f} GiB available")
    return max(1, limit), " and ".join(parts)


def check_workers(workers, *, name: str | None = "workers") -> int | None:
    """``workers`` (None: the default) as an int in ``[1, max_workers()]``."""
    if workers is None:
        return None
    workers = check_int(name, workers, minimum=1)
    limit, rule = max_workers()
    if workers > limit:
        text = f"expected at most {limit} local workers ({rule}), found {workers}"
        raise ValueError(text if name is None else f"{name}: {text}")
    return workers


def check_run_workers(workers, scheduler) -> int | None:
    """``workers`` of a run on ``scheduler``: local processes (None or "local": at most
    :func:`max_workers`, :func:`check_workers`) or a Dask cluster's (any count >= 1)."""
    if scheduler in (None, "local"):
        return check_workers(workers)
    return None if workers is None else check_int("workers", workers, minimum=1)


def _watch_parent(parent_pid: int) -> None:
    # A worker whose parent was killed (kill -9) would otherwise wait forever on the
    # task queue, since it holds that queue's write end itself.
    while True:
        if os.getppid() != parent_pid:
            os._exit(1)
        time.sleep(0.5)


def _worker_init(parent_pid: int) -> None:
    """Runs in each local worker: single-threaded, Ctrl-C left to the parent (which
    terminates the workers itself, see :func:`_stop_workers`)."""
    for name in THREAD_ENV:
        os.environ[name] = "1"
    with contextlib.suppress(ImportError):
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=_watch_parent, args=(parent_pid,), daemon=True).start()


@contextlib.contextmanager
def _single_threaded_env():
    """Set the thread variables while worker processes start (they copy the environment
    at spawn, before NumPy loads its BLAS), and restore the caller's afterwards."""
    saved = {name: os.environ.get(name) for name in THREAD_ENV}
    os.environ.update({name: "1" for name in THREAD_ENV})
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


@contextlib.contextmanager
def _no_interrupt():
    """Hold off Ctrl-C while the workers are being stopped: a second Ctrl-C in the middle
    of it would leave workers running, and the interpreter would then wait for them at
    exit (for good). The interrupt already under way is the one that counts."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler if previous is None
                      else previous)


@contextlib.contextmanager
def _sigint_blocked():
    """Block SIGINT in this thread while worker processes are started: they inherit the
    mask, so a Ctrl-C while a worker is still importing does not print its traceback
    (the worker would ignore SIGINT from its initializer on anyway). A Ctrl-C meanwhile
    stays pending here and is delivered when the block ends; nothing is lost."""
    if not hasattr(signal, "pthread_sigmask"):  # not POSIX
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def _stop_workers(pool) -> None:
    """Terminate the pool's workers now, kill any still alive after a grace period, then
    shut the pool down. The processes are read BEFORE ``shutdown``, which empties the
    pool's table of them."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.terminate()
    deadline = time.monotonic() + _STOP_GRACE_S
    for proc in procs:
        with contextlib.suppress(Exception):
            proc.join(max(0.0, deadline - time.monotonic()))
            if proc.is_alive():
                proc.kill()
                proc.join(_STOP_GRACE_S)
    pool.shutdown(wait=False, cancel_futures=True)


_BROKEN_POOL_ADVICE = (
    "the local worker processes died before finishing their trials ({}). If the sweep "
    "was started from a script, put the call under `if __name__ == \"__main__\":` "
    "(workers start with the 'spawn' method and import the script again, so an "
    "unguarded call starts a new sweep inside every worker: that is the RuntimeError "
    "about freeze_support printed above). Otherwise a worker was killed (out of memory? "
    "try fewer --workers); the finished trials are stored: run again to resume.")


def _execute_local(trials, workers, runner=None) -> Iterator[TrialResult]:
    # "spawn": a fresh interpreter per worker (no forked locks or threads of the parent,
    # same behaviour on every OS); its start-up cost (~1 s) is paid once per worker.
    # Workers may start at any submit, so the single-threaded environment is kept for
    # the pool's whole life (the parent's BLAS is already loaded and unaffected).
    ctx = mp.get_context("spawn")
    with _single_threaded_env():
        pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                      initializer=_worker_init, initargs=(os.getpid(),))
        clean = False
        try:
            with _sigint_blocked():  # workers start (at submit) with Ctrl-C blocked
                futures = [pool.submit(runner or run_trial, t) for t in trials]
            pending = set(futures)
            try:
                for fut in cf.as_completed(futures):
                    pending.discard(fut)
                    yield fut.result()
            except KeyboardInterrupt:
                with _no_interrupt():
                    _stop_workers(pool)
                # Trials that finished before the interrupt are kept, not thrown away.
                for fut in [f for f in pending if f.done() and not f.cancelled()]:
                    if fut.exception() is None:
                        yield fut.result()
                raise
            except BrokenProcessPool as exc:
                raise WorkerPoolError(_BROKEN_POOL_ADVICE.format(
                    f"{type(exc).__name__}: {exc}")) from None
            clean = True
        finally:
            if clean:
                pool.shutdown(wait=True)
            else:  # an error, Ctrl-C or the consumer stopped early: stop the workers now
                with _no_interrupt():
                    _stop_workers(pool)


def connect(scheduler, workers=None, timeout=None):
    """A ``distributed.Client`` for ``scheduler`` and a closer for what was started here.

    ``scheduler`` is an address (``tcp://host:8786``), ``"local"`` (a ``LocalCluster`` of
    ``workers`` single-threaded processes bound to 127.0.0.1) or a ``Client``.
    ``timeout`` (s) defaults to :data:`CONNECT_TIMEOUT_S`.

    Needs the ``[dask]`` extra (``dask``, ``distributed``). The workers of a remote
    scheduler run the trials themselves: each needs the same openmm_chain (and its
    dependencies) installed, since tasks refer to the package's functions by name.
    """
    timeout = CONNECT_TIMEOUT_S if timeout is None else float(timeout)
    try:
        import distributed
    except ImportError as exc:
        raise SchedulerError(
            "the Dask path needs the 'distributed' package: pip install "
            "'openmm_chain[dask]' (or run without --scheduler for local processes)") from exc
    if isinstance(scheduler, distributed.Client):
        return scheduler, (lambda: None)
    if not isinstance(scheduler, str) or not scheduler.strip():
        raise ValueError(f"scheduler: expected an address such as tcp://127.0.0.1:8786 or "
                         f"'local', found {scheduler!r}")
    if scheduler == "local":
        with _single_threaded_env():  # the worker processes copy it, as the local pool's
            cluster = distributed.LocalCluster(
                host="127.0.0.1", n_workers=workers or default_workers(),
                threads_per_worker=1, processes=True, dashboard_address=None)
        client = distributed.Client(cluster, timeout=timeout)

        def close():
            client.close()
            cluster.close()

        return client, close
    try:
        client = distributed.Client(scheduler, timeout=timeout)
    except (OSError, TimeoutError, ValueError) as exc:
        raise SchedulerError(
            f"could not reach the Dask scheduler at {scheduler!r} within {timeout:g} s "
            f"({type(exc).__name__}: {exc}). Check the address (e.g. tcp://host:8786) and "
            "that a scheduler is running there, or use --scheduler local.") from None
    return client, client.close


def _execute_dask(trials, scheduler, workers, runner=None) -> Iterator[TrialResult]:
    from distributed import as_completed

    client, close = connect(scheduler, workers)
    try:
        futures = [client.submit(runner or run_trial, t, pure=False,
                                 key=f"trial-{i}-{zlib.crc32(t.key.encode())}")
                   for i, t in enumerate(trials)]
        try:
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            client.cancel(futures)
    finally:
        close()


def _is_local(scheduler) -> bool:
    return scheduler is None or scheduler == "local"


def execute(trials: Iterable[Trial], *, workers: int | None = None,
            scheduler=None, runner: Callable | None = None) -> Iterator[TrialResult]:
    """Run ``trials`` and yield their results as they complete (in no fixed order).

    Parameters
    ----------
    trials : iterable of Trial
    workers : int, optional
        Local processes (default: one per core, at most :func:`max_workers`); with
        ``scheduler="local"`` the number of Dask workers.
    scheduler : None, str or distributed.Client
        None: local processes. An address, ``"local"`` or a Client: Dask ``distributed``.
    runner : callable, optional
        ``trial -> result`` run in the workers (a module-level function, so it pickles);
        default :func:`run_trial`. The study's trials use their own (``openmm_chain.study``).

    Raises
    ------
    ValueError
        If ``workers`` is not an integer in ``[1, max_workers()]`` (checked at the call,
        before anything starts).
    SchedulerError
        If the scheduler cannot be reached within :data:`CONNECT_TIMEOUT_S`.
    WorkerPoolError
        If the local worker processes die (e.g. a script without a ``__main__`` guard).
    """
    trials = list(trials)
    if _is_local(scheduler):
        workers = check_workers(workers)
    elif workers is not None:
        workers = check_int("workers", workers, minimum=1)
    return _execute(trials, workers, scheduler, runner)


def _execute(trials, workers, scheduler, runner=None) -> Iterator[TrialResult]:
    if scheduler is not None:
        yield from _execute_dask(trials, scheduler, workers, runner)
        return
    if not trials:
        return
    workers = min(workers or default_workers(), len(trials))
    if workers == 1 and len(trials) == 1:
        yield (runner or run_trial)(trials[0])  # no process start-up for a single trial
        return
    yield from _execute_local(trials, workers, runner)


@dataclass
class SweepReport:
    """What :func:`run_sweep` did.

    ``computed`` counts the rows this run wrote; ``stored_elsewhere`` the trials it
    computed that another run had written to the same file meanwhile (not counted in
    ``computed``).
    """

    requested: int = 0
    reused: int = 0
    computed: int = 0
    not_converged: int = 0
    stored_elsewhere: int = 0
    wall_time: float = 0.0
    platforms: set = field(default_factory=set)


def _check_platforms(trials) -> None:
    """Resolve every OpenMM platform/precision pair of ``trials`` here (is it installed?),
    before a worker starts."""
    from .relax import resolve_platform

    for platform, precision in sorted({(t.platform, t.precision) for t in trials
                                       if t.engine == "openmm"}, key=str):
        if platform is not None or precision is not None:
            resolve_platform(platform, precision)


def run_recorded(trials, store, run_id: int, *, t0: float, workers=None, scheduler=None,
                 progress=None, runner=None) -> SweepReport:
    """:func:`run_sweep` under ``run_id`` of ``store``, then the run's counts and wall time
    (since ``t0``, a ``time.perf_counter()``) into the store's runs table, also on Ctrl-C
    or an error: what was done is recorded. Returns the run's :class:`SweepReport`."""
    report = SweepReport()
    extra = {} if runner is None else {"runner": runner}
    try:
        run_sweep(trials, store, workers=workers, scheduler=scheduler, progress=progress,
                  run_id=run_id, report=report, **extra)
    finally:
        store.finish_run(
            run_id, trials_requested=report.requested, trials_reused=report.reused,
            trials_computed=report.computed, trials_not_converged=report.not_converged,
            platform=",".join(sorted(report.platforms)) or None,
            wall_time_s=time.perf_counter() - t0)
    return report


def run_sweep(trials: Iterable[Trial], store, *, workers: int | None = None, scheduler=None,
              progress: bool | None = None, run_id: int | None = None,
              on_result: Callable[[TrialResult], None] | None = None,
              report: SweepReport | None = None,
              runner: Callable | None = None) -> SweepReport:
    """Run the trials that ``store`` does not hold yet; write each result at once.

    Parameters
    ----------
    trials : iterable of Trial
        Duplicates (same key and engine) are run once. A trial already stored is reused
        whatever platform, precision or tolerance computed it.
    store : ResultsStore
    workers, scheduler
        See :func:`execute`.
    progress : bool, optional
        Show a progress bar (``tqdm.auto``: a widget in a notebook; trials done, rate,
        time left); None: only on a terminal.
    run_id : int, optional
        The store's run record to attach the rows to.
    on_result : callable, optional
        Called with each :class:`TrialResult` after it is stored.
    report : SweepReport, optional
        Filled in place (so a caller still has the counts when the sweep is
        interrupted); a new one by default.
    runner : callable, optional
        See :func:`execute`.

    Returns
    -------
    SweepReport

    Notes
    -----
    Ctrl-C stops the local workers at once (they are terminated, not waited for), keeps
    every trial that had finished, and raises KeyboardInterrupt; run again to resume.
    """
    from tqdm.auto import tqdm

    t0 = time.perf_counter()
    unique = {}
    for t in trials:
        prev = unique.get((t.key, t.engine))
        if prev is None or (t.keep_positions and not prev.keep_positions):
            unique[(t.key, t.engine)] = t
    done = store.finished(with_positions=False)
    with_x = store.finished(with_positions=True)
    todo = [t for (key, eng), t in unique.items()
            if (key, eng) not in (with_x if t.keep_positions else done)]
    if _is_local(scheduler):
        _check_platforms(todo)
    results = execute(todo, workers=workers, scheduler=scheduler,  # checks workers now
                      runner=runner)
    report = SweepReport() if report is None else report
    report.requested, report.reused = len(unique), len(unique) - len(todo)
    bar = tqdm(total=len(todo), unit="trial", desc="trials", dynamic_ncols=True,
               disable=(None if progress is None else not progress) if todo else True)
    try:
        with contextlib.closing(results):  # stops the workers even if the loop is left early
            for result in results:
                if store.write(result.record(), run_id=run_id):
                    report.computed += 1
                    report.not_converged += not result.converged
                else:  # another run wrote this trial after we read the file
                    report.stored_elsewhere += 1
                if result.platform:
                    report.platforms.add(result.platform)
                if on_result is not None:
                    on_result(result)
                bar.update(1)
    finally:
        bar.close()
        report.wall_time = time.perf_counter() - t0
    return report
