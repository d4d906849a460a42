"""Benchmark suite: time, iterations and memory per equilibrium, both engines.

Contract: ``openmm-chain bench`` (or :func:`run_benchmark`) relaxes each case in a fresh
child process (so peak memory is that case's own), prints one table, writes it as CSV,
and draws time against N on log-log axes with fitted slopes. It measures and prints; it
asserts nothing about time (the machines are shared and noisy).

Each row: network, N, engine, median wall time of the relaxation alone (network and
chain construction excluded), Newton steps / minimiser iterations, peak resident memory
of the child and its growth during the relaxation, whether every repeat converged, and
the ratio OpenMM / reference measured in the same run.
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

from .errors import OpenMMChainError

__all__ = ["CASES", "BenchRow", "BenchmarkError", "run_case", "run_benchmark", "register"]

#: Network cases of issue 5: label -> (generator name, parameters).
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


class BenchmarkError(OpenMMChainError, RuntimeError):
    """A benchmark case failed (or timed out) in its child process; the message names the
    case and quotes the child's error."""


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
             seed: int = 0, options: dict | None = None) -> dict:
    """Relax ``repeats`` seeded chains of one case in this process; return a summary."""
    from .chain import make_chain
    from .networks import make_network
    from .relax import relax

    name, params = CASES[network]
    times, iterations, converged, platform = [], [], [], "numpy"
    growth = 0.0
    for child in np.random.SeedSequence(seed).spawn(repeats):
        net_seed, strain_seed = child.spawn(2)
        chain = make_chain(make_network(name, n, rng=net_seed, **params), dmax, rng=strain_seed)
        before = _rss_mb()
        t0 = time.perf_counter()
        state = relax(chain, engine=engine, **(options or {}))
        times.append(time.perf_counter() - t0)
        growth = max(growth, _rss_mb() - before)
        iterations.append(state.iterations)
        converged.append(bool(state.converged))
        platform = state.platform or "numpy"
    return {"network": network, "n": n, "engine": engine, "platform": platform,
            "time_s": float(np.median(times)), "time_min_s": float(np.min(times)),
            "iterations": float(np.median(iterations)), "peak_rss_mb": _rss_mb(),
            "rss_growth_mb": growth, "converged": all(converged), "repeats": repeats}


def _run_child(network, n, engine, dmax, repeats, seed, options, timeout) -> dict:
    code = ("import json, sys; from openmm_chain.bench import run_case; "
            "a = json.loads(sys.argv[1]); print(json.dumps(run_case(**a)))")
    arg = json.dumps({"network": network, "n": n, "engine": engine, "dmax": dmax,
                      "repeats": repeats, "seed": seed, "options": options})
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
                  progress=True) -> list[BenchRow]:
    """Run every (network, N, engine) case in a child process; return the rows.

    Every argument is checked (and an OpenMM platform in ``openmm_options`` resolved)
    before the first child starts: ValueError/TypeError for bad input. A case that fails
    in its child raises :class:`BenchmarkError`.
    """
    from tqdm import tqdm

    from ._validate import check_choice, check_float, check_int

    for name in networks:
        if name not in CASES:
            raise ValueError(f"networks: expected names from {sorted(CASES)}, found {name!r}")
    for n in sizes:
        check_int("sizes", n, minimum=10)
    for e in engines:
        check_choice("engines", e, ("openmm", "reference"))
    dmax = check_float("dmax", dmax, low=0.0, high=1.0, low_open=True, high_open=True)
    repeats = check_int("repeats", repeats, minimum=1)
    seed = check_int("seed", seed, minimum=0)
    if openmm_options and "openmm" in engines and (
            openmm_options.get("platform") is not None
            or openmm_options.get("precision") is not None):
        from .relax import resolve_platform

        resolve_platform(openmm_options.get("platform"), openmm_options.get("precision"))
    jobs = [(w, n, e) for w in networks for n in sizes for e in engines]
    results = {}
    for w, n, e in tqdm(jobs, desc="bench", unit="case", disable=not progress):
        opts = openmm_options if e == "openmm" else None
        results[w, n, e] = _run_child(w, n, e, dmax, repeats, seed, opts, timeout)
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
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(asdict(rows[0])))
        writer.writeheader()
        for r in rows:
            writer.writerow(asdict(r))
    os.replace(tmp, path)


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


def _check_platform(name: str, platform) -> None:
    """Resolve an OpenMM platform name now; the ValueError names the option ``name``."""
    from .relax import resolve_platform

    try:
        resolve_platform(platform)
    except (ValueError, TypeError) as exc:
        text = str(exc)
        if text.startswith("platform:"):
            text = text[len("platform:"):].lstrip()
        raise type(exc)(f"{name}: {text}") from None


def _cmd_bench(args) -> int:
    from ._validate import check_float, check_int, check_output_path

    # Every check runs before the first child starts and before anything is written.
    check_int("--repeats", args.repeats, minimum=1)
    for n in args.sizes:
        check_int("--sizes", n, minimum=10)
    check_float("--dmax", args.dmax, low=0.0, high=1.0, low_open=True, high_open=True)
    check_int("--seed", args.seed, minimum=0)
    if args.platform is not None and "openmm" in args.engines:
        _check_platform("--platform", args.platform)
    # Existing files are kept unless --overwrite: a finished benchmark is minutes of work.
    csv_path = check_output_path("--csv", args.csv, overwrite=args.overwrite)
    plot_path = (check_output_path("--plot", args.plot, overwrite=args.overwrite)
                 if args.plot else None)
    sizes = tuple(args.sizes) + (LARGE_SIZES if args.large else ())
    opts = {"platform": args.platform} if args.platform else None
    try:
        rows = run_benchmark(args.networks, sizes, args.engines, dmax=args.dmax,
                             repeats=args.repeats, seed=args.seed, openmm_options=opts)
    except BenchmarkError as exc:  # a runtime failure, not a usage error: exit status 1
        print(f"openmm-chain bench: error: {exc}", file=sys.stderr)
        return 1
    print(format_table(rows))
    for (network, engine), slope in fitted_slopes(rows).items():
        print(f"slope log t / log N  {network:<10} {engine:<9} {slope:.2f}")
    write_csv(rows, csv_path)
    print(f"wrote {csv_path}")
    if plot_path:
        plot_scaling(rows, plot_path)
        print(f"wrote {plot_path}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("bench", help="benchmark both engines (time, iterations, memory)")
    p.add_argument("--networks", nargs="+", default=list(CASES), choices=list(CASES))
    p.add_argument("--sizes", nargs="+", type=int, default=list(DEFAULT_SIZES))
    p.add_argument("--large", action="store_true", help="also N = 100000")
    p.add_argument("--engines", nargs="+", default=["openmm", "reference"],
                   choices=["openmm", "reference"])
    p.add_argument("--platform", default=None, help="OpenMM platform (default: the engine's)")
    p.add_argument("--dmax", type=float, default=0.9)
    p.add_argument("--repeats", type=int, default=3, help="seeds per case (median taken)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--csv", default="bench.csv", help="where to write the table (default "
                   "bench.csv in the current folder; an existing file needs --overwrite)")
    p.add_argument("--plot", default="bench.png", help="log-log plot of time against N "
                   "(default bench.png; '' for none; an existing file needs --overwrite)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing --csv/--plot files")
    p.set_defaults(func=_cmd_bench)
