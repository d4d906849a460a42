"""Benchmark suite: time, iterations and memory per equilibrium, both engines.

Contract: ``openmm-chain bench`` (or :func:`run_benchmark`) relaxes each seeded chain of
each case in a fresh child process (so peak memory is that relaxation's own), prints one
table, writes it as CSV, and draws time against N on log-log axes with fitted slopes. It
measures and prints; it asserts nothing about time (the machines are shared and noisy).

The engines are interleaved: for each case, repeat ``r`` runs the ``r``-th seeded chain
with every engine, one child after the other, before repeat ``r + 1`` starts, so a change
of machine load falls on both engines and the ratio compares like with like. Each child
first relaxes one other seeded chain of the same case untimed (``warmup``): what a
process pays once (importing OpenMM, the first Context, the 1D engine's kept window) is
left out, as in a sweep, where it is paid once for thousands of trials.

Each row: network, N, engine, median wall time of the relaxation alone (network and
chain construction excluded) and the fastest, Newton steps / minimiser iterations, peak
resident memory of the children and their growth during the relaxation, whether every
repeat converged, and the ratio OpenMM / reference of the medians, measured in the same
run.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from ._validate import check_choice, check_int, check_model
from .errors import BenchmarkError
from .relax import ENGINES
from .sweep import Point, chain_from_seed, check_engine_options

__all__ = ["CASES", "DEFAULT_SIZES", "LARGE_SIZES", "BenchRow", "run_case", "run_benchmark",
           "format_table", "fitted_slopes", "write_csv", "plot_scaling"]

#: Benchmark network cases: label -> (network kind, generator parameters), checked
#: against :data:`openmm_chain.networks.NETWORKS` like any sweep point.
CASES = {
    "ws-p0": ("ws", {"k": 6, "p": 0.0}),
    "ws-p0.1": ("ws", {"k": 6, "p": 0.1}),
    "ws-p0.7": ("ws", {"k": 6, "p": 0.7}),
    "ws-p1": ("ws", {"k": 6, "p": 1.0}),
    "sf-2.5": ("sf", {"exponent": 2.5}),
    "eh-3-0.2": ("eh", {"hubs": 3, "p": 0.2}),
}
DEFAULT_SIZES = (500, 2000, 4000, 20000)
LARGE_SIZES = (100000,)


@dataclass(frozen=True)
class BenchRow:
    network: str
    n: int
    engine: str
    platform: str
    time_s: float
    time_min_s: float
    iterations: float
    peak_rss_mb: float
    rss_growth_mb: float
    converged: bool
    repeats: int
    ratio_to_reference: float = float("nan")


def _rss_mb() -> float:
    import resource

    # ru_maxrss is in KiB on Linux
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_case(network: str, n: int, engine: str, *, dmax: float = 0.9, repeats: int = 3,
             seed: int = 0, options: dict | None = None, index: int | None = None,
             warmup: bool = False) -> dict:
    """Relax seeded chains of one case in this process; return a summary.

    Repeat ``r`` is :func:`~openmm_chain.sweep.chain_from_seed` of the case's point and
    the ``r``-th child of ``SeedSequence(seed)``: all ``repeats`` of them, or only repeat
    ``index``. With ``warmup``, the ``repeats``-th child (a chain no repeat uses) is
    relaxed first, untimed. Called by :func:`run_benchmark` in a child process, with
    arguments it has checked.
    """
    from .relax import relax

    name, params = CASES[network]
    point = Point.make(name, n, dmax, **params)
    children = np.random.SeedSequence(seed).spawn(repeats + 1)
    if warmup:
        relax(chain_from_seed(point, children[repeats]), engine=engine, **(options or {}))
    timed = children[:repeats] if index is None else [children[index]]
    times, iterations, converged, platform = [], [], [], "numpy"
    growth = 0.0
    for child in timed:
        chain = chain_from_seed(point, child)
        before = _rss_mb()
        t0 = time.perf_counter()
        state = relax(chain, engine=engine, **(options or {}))
        times.append(time.perf_counter() - t0)
        growth = max(growth, _rss_mb() - before)
        iterations.append(state.iterations)
        converged.append(bool(state.converged))
        platform = state.platform or "numpy"
    raw = {"network": network, "n": n, "engine": engine, "platform": platform,
           "times": times, "iteration_counts": iterations, "peak_rss_mb": _rss_mb(),
           "rss_growth_mb": growth, "converged": all(converged)}
    return {**_summary([raw]), "times": times, "iteration_counts": iterations}


def _summary(parts) -> dict:
    """One row's fields from the summaries of :func:`run_case` of one case and engine
    (one per child: their timed relaxations pooled)."""
    times = [t for p in parts for t in p["times"]]
    return {"network": parts[0]["network"], "n": parts[0]["n"],
            "engine": parts[0]["engine"], "platform": parts[-1]["platform"],
            "time_s": float(np.median(times)), "time_min_s": float(np.min(times)),
            "iterations": float(np.median([i for p in parts for i in p["iteration_counts"]])),
            "peak_rss_mb": max(p["peak_rss_mb"] for p in parts),
            "rss_growth_mb": max(p["rss_growth_mb"] for p in parts),
            "converged": all(p["converged"] for p in parts), "repeats": len(times)}


def _run_child(network, n, engine, dmax, repeats, seed, options, timeout, index=None,
               warmup=False) -> dict:
    code = ("import json, sys; from openmm_chain.bench import run_case; "
            "a = json.loads(sys.argv[1]); print(json.dumps(run_case(**a)))")
    arg = json.dumps({"network": network, "n": n, "engine": engine, "dmax": dmax,
                      "repeats": repeats, "seed": seed, "options": options,
                      "index": index, "warmup": warmup})
    env = dict(os.environ)
    case = f"benchmark case {network} N={n} engine={engine}"
    try:
        proc = subprocess.run([sys.executable, "-c", code, arg], capture_output=True,
                              text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        raise BenchmarkError(f"{case} did not finish within {timeout} s; expected it to "
                             "(use smaller --sizes or fewer --repeats)") from None
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1:] or [f"exit status {proc.returncode}, "
                                                          "no error output"]
        raise BenchmarkError(f"{case} failed in its child process: {tail[0]}")
    lines = proc.stdout.strip().splitlines()
    try:
        return json.loads(lines[-1])
    except (IndexError, json.JSONDecodeError):
        raise BenchmarkError(f"{case}: expected a JSON summary from the child process, "
                             f"found {(lines[-1] if lines else '(no output)')!r}") from None


def run_benchmark(networks=("ws-p0.7",), sizes=DEFAULT_SIZES, engines=("openmm", "reference"),
                  *, dmax=0.9, repeats=3, seed=0, openmm_options=None, timeout=1800,
                  warmup=True, progress=True) -> list[BenchRow]:
    """Run every (network, N) case, repeat by repeat with the engines interleaved, each
    relaxation in a child process (after an untimed one of another chain of the same
    case with ``warmup``); return the rows.

    Every argument is checked (and an OpenMM platform in ``openmm_options`` resolved)
    before the first child starts: ValueError/TypeError for bad input. A case that fails
    in its child raises :class:`~openmm_chain.errors.BenchmarkError`.
    """
    from tqdm.auto import tqdm

    for name in networks:
        if name not in CASES:
            raise ValueError(f"networks: expected names from {sorted(CASES)}, found {name!r}")
    for n in sizes:
        check_int("sizes", n, minimum=10)
    for e in engines:
        check_choice("engines", e, ENGINES)
    dmax = check_model("dmax", dmax)
    repeats = check_int("repeats", repeats, minimum=1)
    seed = check_int("seed", seed, minimum=0)
    if openmm_options and "openmm" in engines:
        platform = openmm_options.get("platform")
        precision = openmm_options.get("precision")
        check_engine_options("openmm", platform=platform, precision=precision)
        if platform is not None or precision is not None:
            from .relax import resolve_platform

            resolve_platform(platform, precision)  # installed here?
    jobs = [(w, n, r, e) for w in networks for n in sizes for r in range(repeats)
            for e in engines]
    parts = {}
    for w, n, r, e in tqdm(jobs, desc="bench", unit="relaxation", disable=not progress):
        opts = openmm_options if e == "openmm" else None
        parts.setdefault((w, n, e), []).append(
            _run_child(w, n, e, dmax, repeats, seed, opts, timeout, index=r,
                       warmup=bool(warmup)))
    results = {key: _summary(p) for key, p in parts.items()}
    rows = []
    for (w, n, e), r in results.items():
        ref = results.get((w, n, "reference"))
        ratio = r["time_s"] / ref["time_s"] if (ref and e != "reference") else float("nan")
        rows.append(BenchRow(**r, ratio_to_reference=ratio))
    return rows


def format_table(rows) -> str:
    head = (f"{'network':<10} {'N':>7} {'engine':<9} {'platform':<9} {'median s':>9} "
            f"{'iter':>7} {'peak MB':>8} {'+MB':>7} {'conv':>5} {'ratio':>6}")
    lines = [head, "-" * len(head)]
    for r in rows:
        ratio = "" if np.isnan(r.ratio_to_reference) else f"{r.ratio_to_reference:6.2f}"
        lines.append(f"{r.network:<10} {r.n:>7} {r.engine:<9} {r.platform:<9} {r.time_s:>9.3f} "
                     f"{r.iterations:>7.0f} {r.peak_rss_mb:>8.0f} {r.rss_growth_mb:>7.1f} "
                     f"{'yes' if r.converged else 'NO':>5} {ratio:>6}")
    return "\n".join(lines)


def fitted_slopes(rows) -> dict:
    """Least-squares slope of log(time) against log(N) per (network, engine)."""
    slopes = {}
    for key in sorted({(r.network, r.engine) for r in rows}):
        pts = [(r.n, r.time_s) for r in rows if (r.network, r.engine) == key]
        if len(pts) >= 2:
            n, t = np.log(np.array(pts, dtype=float)).T
            slopes[key] = float(np.polyfit(n, t, 1)[0])
    return slopes


def write_csv(rows, path) -> None:
    """Write the rows as CSV, atomically (a temporary file beside ``path``, removed if
    the write fails)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    try:
        with open(tmp, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(asdict(rows[0])))
            writer.writeheader()
            for r in rows:
                writer.writerow(asdict(r))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def plot_scaling(rows, path=None, *, ax=None):
    """Log-log wall time against N, one line per (network, engine), with fitted slopes.

    Parameters
    ----------
    rows : list of BenchRow
    path : path-like, optional
        Also write the figure there.
    ax : matplotlib Axes, optional
        Draw into it; default a new figure.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    slopes = fitted_slopes(rows)
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(6.5, 4.5), constrained_layout=True)
    fig = ax.figure
    for (network, engine), slope in slopes.items():
        pts = sorted((r.n, r.time_s) for r in rows if (r.network, r.engine) == (network, engine))
        n, t = np.array(pts).T
        ax.loglog(n, t, "o-" if engine == "openmm" else "s--",
                  label=f"{network} {engine} (slope {slope:.2f})")
    ax.set_xlabel("N (masses)")
    ax.set_ylabel("median wall time per equilibrium (s)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    if path is not None:
        fig.savefig(path, dpi=150)
        if own:
            plt.close(fig)
    return fig
