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
import json
import math
import multiprocessing as mp
import os
import signal
import threading
import time
import zlib
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

import numpy as np

from ._validate import check_choice, check_float, check_int
from .errors import OpenMMChainError, SchedulerError

__all__ = [
    "Point",
    "Sweep",
    "Trial",
    "TrialResult",
    "SchedulerError",
    "run_trial",
    "run_sweep",
    "rerun_trial",
    "trial_from_record",
    "execute",
    "connect",
    "default_workers",
    "SweepReport",
    "summarize",
    "Summary",
    "NETWORKS",
]

#: Short network names accepted in a :class:`Point` (see :func:`networks.make_network`).
NETWORKS = ("ws", "sf", "eh", "nn")

#: Thread-count variables set to 1 in every worker: the trials are the parallelism, and
#: BLAS/OpenMP threads on top of one process per core only oversubscribe the machine.
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
              "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS", "OPENMM_CPU_THREADS")

#: Seconds to wait for a Dask scheduler before giving up with :class:`SchedulerError`.
CONNECT_TIMEOUT_S = 5.0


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
    """One set of model parameters.

    Attributes
    ----------
    network : {"ws", "sf", "eh", "nn"}
        Generator, see :func:`openmm_chain.networks.make_network`.
    n : int
        Number of masses.
    params : tuple of (str, value) pairs
        Generator parameters, sorted by name (pass a dict to :meth:`make`).
    dmax : float
        Prestrain bound, in (0, 1).
    gamma : float, kJ/mol/nm
    eps : float, kJ/mol nm^2
    cutoff : float or None, nm
        Repulsion parameters (None: the chain's default, half the spacing).
    prestrain : str
        Prestrain law.
    """

    network: str
    n: int
    params: tuple = ()
    dmax: float = 0.9
    gamma: float = 1.0
    eps: float = 1.0
    cutoff: float | None = None
    prestrain: str = "uniform"

    def __post_init__(self):
        check_choice("network", self.network, NETWORKS)
        check_int("n", self.n, minimum=2)
        check_float("dmax", self.dmax, low=0.0, high=1.0, low_open=True, high_open=True)
        if isinstance(self.params, dict):
            object.__setattr__(self, "params", tuple(sorted(self.params.items())))

    @classmethod
    def make(cls, network, n, dmax, **params) -> "Point":
        """``Point.make("ws", 2000, 0.9, k=6, p=0.7)``; ``gamma``, ``eps``, ``cutoff``
        and ``prestrain`` are taken from ``params`` if given, the rest go to the
        network generator."""
        model = {name: params.pop(name) for name in ("gamma", "eps", "cutoff", "prestrain")
                 if name in params}
        return cls(network=network, n=int(n), params=tuple(sorted(params.items())),
                   dmax=float(dmax), **model)

    @property
    def param_dict(self) -> dict:
        return dict(self.params)

    @property
    def key(self) -> str:
        """Canonical text of every parameter: equal keys mean the same model."""
        gen = ",".join(f"{k}={_fmt(v)}" for k, v in self.params)
        return (f"{self.network}|n={self.n}|{gen}|dmax={_fmt(self.dmax)}|"
                f"gamma={_fmt(self.gamma)}|eps={_fmt(self.eps)}|cutoff={_fmt(self.cutoff)}|"
                f"prestrain={self.prestrain}")

    @property
    def point_id(self) -> int:
        """32-bit CRC of :attr:`key`: the first element of the trials' spawn keys."""
        return zlib.crc32(self.key.encode())

    def get(self, name, default=None):
        """A generator parameter by name."""
        return self.param_dict.get(name, default)


@dataclass(frozen=True)
class Trial:
    """One realisation of a :class:`Point` (its network and prestrain) on one engine."""

    point: Point
    replicate: int
    entropy: int
    spawn_key: tuple
    engine: str = "reference"
    keep_positions: bool = False

    @property
    def key(self) -> str:
        """Unique text of the trial (with :attr:`engine` it is the store's unique key)."""
        return f"{self.point.key}#{self.replicate}@{self.entropy}"

    def seed_sequence(self) -> np.random.SeedSequence:
        """The trial's own seed, rebuilt from the stored entropy and spawn key."""
        return np.random.SeedSequence(self.entropy, spawn_key=tuple(self.spawn_key))

    def build_chain(self):
        """Network from the first child of the trial's seed, prestrain from the second."""
        from .chain import make_chain
        from .networks import make_network

        p = self.point
        net_seed, strain_seed = self.seed_sequence().spawn(2)
        graph = make_network(p.network, p.n, rng=net_seed, **p.param_dict)
        return make_chain(graph, p.dmax, gamma=p.gamma, eps=p.eps, cutoff=p.cutoff,
                          prestrain=p.prestrain, rng=strain_seed)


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
        generator parameter with a sequence (or one value).
        """
        names = sorted(axes)
        values = [axes[a] if isinstance(axes[a], (list, tuple)) else (axes[a],) for a in names]
        entries = []
        for n in ns:
            t = trials[n] if isinstance(trials, dict) else trials
            for combo in _product(values):
                for dmax in dmaxs:
                    entries.append((Point.make(network, n, dmax, **dict(zip(names, combo))), t))
        return cls(name, tuple(entries), keep_positions)

    @property
    def n_trials(self) -> int:
        return sum(t for _, t in self.entries)

    def trials(self, root_seed: int, engine: str = "reference") -> list[Trial]:
        """The sweep's trials for ``root_seed`` (an int: the root entropy) on ``engine``."""
        root_seed = check_int("root_seed", root_seed, minimum=0)
        out = []
        for point, count in self.entries:
            parent = np.random.SeedSequence(root_seed, spawn_key=(point.point_id,))
            for r, child in enumerate(parent.spawn(count)):
                out.append(Trial(point, r, int(child.entropy), tuple(child.spawn_key),
                                 engine, self.keep_positions))
        return out


def _product(values):
    if not values:
        yield ()
        return
    for v in values[0]:
        for rest in _product(values[1:]):
            yield (v, *rest)


# ---------------------------------------------------------------------------------------
# one trial
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class TrialResult:
    """What a trial produced (plain numbers and arrays: it pickles across processes)."""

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

    def record(self) -> dict:
        """The row written to the results store."""
        t, p = self.trial, self.trial.point
        return {
            "trial_key": t.key, "point_key": p.key, "network": p.network, "n": p.n,
            "params_json": json.dumps(dict(p.params), sort_keys=True), "dmax": p.dmax,
            "gamma": p.gamma, "eps": p.eps, "cutoff": p.cutoff, "prestrain": p.prestrain,
            "replicate": t.replicate, "seed_entropy": str(t.entropy),
            "spawn_key": json.dumps(list(t.spawn_key)), "engine": self.engine,
            "platform": self.platform, "method": self.method, "delta_rg2": self.delta_rg2,
            "converged": int(self.converged), "ordered": int(self.ordered),
            "iterations": self.iterations, "max_force": self.max_force,
            "min_gap": self.min_gap, "wall_time_s": self.wall_time, "error": self.error,
            "x": self.x,
        }


def run_trial(trial: Trial) -> TrialResult:
    """Build the trial's chain from its seed and relax it on ``trial.engine``.

    A relaxation that fails in the physics (:class:`~openmm_chain.errors.OpenMMChainError`:
    no convergence, a lost ordering) gives a result with ``converged=False`` and the
    message in ``error``; any other exception (a bug, a missing engine) propagates.
    """
    from .relax import relax

    t0 = time.perf_counter()
    chain = trial.build_chain()
    try:
        state = relax(chain, engine=trial.engine)
    except OpenMMChainError as exc:
        return TrialResult(trial, math.nan, False, False, 0, math.nan, math.nan,
                           time.perf_counter() - t0, trial.engine, None, None,
                           error=f"{type(exc).__name__}: {exc}")
    x = np.array(state.x, dtype=float) if trial.keep_positions else None
    error = None if state.converged else state.failure  # the engine's true reason
    return TrialResult(
        trial=trial, delta_rg2=float(state.delta_rg2), converged=bool(state.converged),
        ordered=bool(state.ordered), iterations=int(state.iterations),
        max_force=float(state.max_force), min_gap=float(state.min_gap),
        wall_time=time.perf_counter() - t0, engine=state.engine, platform=state.platform,
        method=state.method, error=error, x=x)


def trial_from_record(row) -> Trial:
    """Rebuild a :class:`Trial` from a stored row (a mapping of its columns)."""
    params = json.loads(row["params_json"])
    point = Point(network=row["network"], n=int(row["n"]), params=tuple(sorted(params.items())),
                  dmax=float(row["dmax"]), gamma=float(row["gamma"]), eps=float(row["eps"]),
                  cutoff=None if row["cutoff"] is None else float(row["cutoff"]),
                  prestrain=row["prestrain"])
    return Trial(point, int(row["replicate"]), int(row["seed_entropy"]),
                 tuple(json.loads(row["spawn_key"])), row["engine"],
                 keep_positions=row.get("x") is not None)


def rerun_trial(store, trial_id: int) -> TrialResult:
    """Re-run one stored trial alone, from its stored parameters, seed and engine.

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


def _watch_parent(parent_pid: int) -> None:
    # A worker whose parent was killed (kill -9) would otherwise wait forever on the
    # task queue, since it holds that queue's write end itself.
    while True:
        if os.getppid() != parent_pid:
            os._exit(1)
        time.sleep(0.5)


def _worker_init(parent_pid: int) -> None:
    """Runs in each local worker: single-threaded, Ctrl-C left to the parent."""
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


def _execute_local(trials, workers) -> Iterator[TrialResult]:
    # "spawn": a fresh interpreter per worker (no forked locks or threads of the parent,
    # same behaviour on every OS); its start-up cost (~1 s) is paid once per worker.
    # Workers may start at any submit, so the single-threaded environment is kept for
    # the pool's whole life (the parent's BLAS is already loaded and unaffected).
    ctx = mp.get_context("spawn")
    with _single_threaded_env():
        pool = cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                      initializer=_worker_init, initargs=(os.getpid(),))
        futures = [pool.submit(run_trial, t) for t in trials]
        clean = False
        try:
            for fut in cf.as_completed(futures):
                yield fut.result()
            clean = True
        finally:
            if clean:
                pool.shutdown(wait=True)
            else:  # an error or Ctrl-C: drop the queue and stop the workers now
                pool.shutdown(wait=False, cancel_futures=True)
                # ProcessPoolExecutor has no public terminate before Python 3.14.
                for proc in list((getattr(pool, "_processes", None) or {}).values()):
                    with contextlib.suppress(Exception):
                        proc.terminate()


def connect(scheduler, workers=None, timeout=None):
    """A ``distributed.Client`` for ``scheduler`` and a closer for what was started here.

    ``scheduler`` is an address (``tcp://host:8786``), ``"local"`` (a ``LocalCluster`` of
    ``workers`` single-threaded processes bound to 127.0.0.1) or a ``Client``.
    ``timeout`` (s) defaults to :data:`CONNECT_TIMEOUT_S`.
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
        cluster = distributed.LocalCluster(
            host="127.0.0.1", n_workers=workers or default_workers(), threads_per_worker=1,
            processes=True, dashboard_address=None)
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


def _execute_dask(trials, scheduler, workers) -> Iterator[TrialResult]:
    from distributed import as_completed

    client, close = connect(scheduler, workers)
    try:
        futures = [client.submit(run_trial, t, pure=False,
                                 key=f"trial-{i}-{zlib.crc32(t.key.encode())}")
                   for i, t in enumerate(trials)]
        try:
            for fut in as_completed(futures):
                yield fut.result()
        finally:
            client.cancel(futures)
    finally:
        close()


def execute(trials: Iterable[Trial], *, workers: int | None = None,
            scheduler=None) -> Iterator[TrialResult]:
    """Run ``trials`` and yield their results as they complete (in no fixed order).

    Parameters
    ----------
    trials : iterable of Trial
    workers : int, optional
        Local processes (default: one per core); with ``scheduler="local"`` the number
        of Dask workers.
    scheduler : None, str or distributed.Client
        None: local processes. An address, ``"local"`` or a Client: Dask ``distributed``.

    Raises
    ------
    ValueError
        If ``workers`` is not an integer >= 1.
    SchedulerError
        If the scheduler cannot be reached within :data:`CONNECT_TIMEOUT_S`.
    """
    trials = list(trials)
    if workers is not None:
        workers = check_int("workers", workers, minimum=1)
    if scheduler is not None:
        yield from _execute_dask(trials, scheduler, workers)
        return
    if not trials:
        return
    workers = min(workers or default_workers(), len(trials))
    if workers == 1 and len(trials) == 1:
        yield run_trial(trials[0])  # no process start-up for a single trial
        return
    yield from _execute_local(trials, workers)


@dataclass
class SweepReport:
    """What :func:`run_sweep` did."""

    requested: int = 0
    reused: int = 0
    computed: int = 0
    not_converged: int = 0
    wall_time: float = 0.0
    platforms: set = field(default_factory=set)


def run_sweep(trials: Iterable[Trial], store, *, workers: int | None = None, scheduler=None,
              progress: bool | None = None, run_id: int | None = None,
              on_result: Callable[[TrialResult], None] | None = None,
              report: SweepReport | None = None) -> SweepReport:
    """Run the trials that ``store`` does not hold yet; write each result at once.

    Parameters
    ----------
    trials : iterable of Trial
        Duplicates (same key and engine) are run once.
    store : ResultsStore
    workers, scheduler
        See :func:`execute`.
    progress : bool, optional
        Show a tqdm progress bar (trials done, rate, time left); None: only on a terminal.
    run_id : int, optional
        The store's run record to attach the rows to.
    on_result : callable, optional
        Called with each :class:`TrialResult` after it is stored.
    report : SweepReport, optional
        Filled in place (so a caller still has the counts when the sweep is
        interrupted); a new one by default.

    Returns
    -------
    SweepReport
    """
    t0 = time.perf_counter()
    if workers is not None:
        workers = check_int("workers", workers, minimum=1)
    unique = {}
    for t in trials:
        prev = unique.get((t.key, t.engine))
        if prev is None or (t.keep_positions and not prev.keep_positions):
            unique[(t.key, t.engine)] = t
    done = store.finished(with_positions=False)
    with_x = store.finished(with_positions=True)
    todo = [t for (key, eng), t in unique.items()
            if (key, eng) not in (with_x if t.keep_positions else done)]
    report = SweepReport() if report is None else report
    report.requested, report.reused = len(unique), len(unique) - len(todo)
    from tqdm import tqdm

    bar = tqdm(total=len(todo), unit="trial", desc="trials", dynamic_ncols=True,
               disable=(None if progress is None else not progress) if todo else True)
    try:
        for result in execute(todo, workers=workers, scheduler=scheduler):
            store.write(result.record(), run_id=run_id)
            report.computed += 1
            report.not_converged += not result.converged
            if result.platform:
                report.platforms.add(result.platform)
            if on_result is not None:
                on_result(result)
            bar.update(1)
    finally:
        bar.close()
        report.wall_time = time.perf_counter() - t0
    return report


# ---------------------------------------------------------------------------------------
# gathering results
# ---------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Summary:
    """Mean and standard error of the converged trials of a group.

    ``values`` holds the converged values; ``failed`` counts the trials left out.
    """

    mean: float
    se: float
    sd: float
    count: int
    failed: int
    values: np.ndarray

    @classmethod
    def of(cls, rows) -> "Summary":
        vals = np.array([r["delta_rg2"] for r in rows if r["converged"]], dtype=float)
        failed = sum(1 for r in rows if not r["converged"])
        n = vals.size
        mean = float(vals.mean()) if n else math.nan
        sd = float(vals.std(ddof=1)) if n > 1 else math.nan
        se = sd / math.sqrt(n) if n > 1 else math.nan
        return cls(mean, se, sd, n, failed, vals)


def summarize(rows, by: Callable[[dict], object]) -> dict:
    """Group stored rows by ``by(row)`` and summarise each group (sorted by group)."""
    groups: dict = {}
    for r in rows:
        groups.setdefault(by(r), []).append(r)
    return {g: Summary.of(groups[g]) for g in sorted(groups)}
