"""``openmm-chain reproduce``: the paper's figures 1-5, one figure beyond it, and a claims
report, from one command.

Contract: :func:`figure_sweeps` defines what each figure needs (the constants below are
the choices made where the paper leaves a parameter open); :func:`reproduce` runs the
trials that the results file does not hold yet (local processes or Dask), then draws the
requested figures from the stored results and writes the claims report beside them.
Nothing here does physics.

Choices where the paper is silent or vague
------------------------------------------
* ``ROOT_SEED``: the root entropy of every trial seed (``--seed`` changes it).
* ``DMAX_GRID``: dmax = 0.1, 0.2, ..., 0.9 (Figs. 1, 2, 6); the paper shows "0.1 ... 0.9".
* ``FIG2_RHO_AV``: rho_av = 2, 3, 4, 5 links per node, i.e. Watts-Strogatz k = 4, 6, 8,
  10 (the paper says "varying average coordination numbers" without listing them);
  rewiring p = 0.7 as in the paper.
* ``P_GRID``: rewiring p = 0, 0.1, ..., 1 (11 values) for Figs. 3 and 5b. p = 0 is drawn
  in red in Fig. 3, as the paper does; "low p" in the claims is p = 0.1, "high p" 1.
* ``FIG4_EXPONENTS``: degree exponents 2.25, 2.5, ..., 3.5 (the paper gives no range).
  Two readings of the paper's generator, both run: the hidden-variable model with a
  fixed minimum weight ``FIG4_MIN_DEGREE`` = 3 (Caldarelli et al. 2002 as usually
  written; the mean degree then falls from about 11 at exponent 2.25 to about 5 at 3.5),
  the reading of Fig. 4; and, as a control, the mean degree held at ``FIG4_MEAN_DEGREE``
  = 6 (rho_av = 3, as in Fig. 3) for every exponent. The paper gives neither.
* ``FIG5_HUBS`` = 3 hubs per end as in the paper. The paper does not say which end of a
  rewired link stays; both readings are run (``FIG5_KEEP``): the ordinary node stays
  (``keep="node"``, the generator's default) or the hub stays (``keep="hub"``, with the
  rule that never takes a node's last link; see :func:`openmm_chain.networks.end_hub`).
  At p = 0 nothing is rewired, so the two readings share the p = 0 trials.
* Fig. 1 uses one network per dmax (as the paper: "a new network was generated"),
  replicate 0 of that point; the histograms leave out the nodes with |x0| < 5 % of the
  half-length (the ratio x_f/x_0 of two small numbers is noise there).
* Prestrain law uniform on [-dmax, dmax], gamma = 1, repulsion eps/r^3 with eps = 1 and
  cutoff half the initial spacing (the package defaults), x0 = linspace(-5N, 5N, N).
* ``BEYOND_*``: the figure beyond the paper (fig6): N = 1000; (a) dRg^2 against dmax for
  the open nearest-neighbour chain (springs in series), the ring lattice k = 2, k = 6 at
  p = 0 and 0.7, and a dense random network k = 20 at p = 1; (b) at dmax = 0.9, the
  fraction of the predicted shrinkage reached, against the mean degree k = 4 ... 24 for
  p = 0, 0.1 and 1.
* ``QUICK``: ``--quick`` keeps every grid but Fig. 2's (dmax 0.1, 0.3, ..., 0.9) and runs
  the first few trials of each point (the same seeds as the full run, so a later full
  run reuses them).
"""

from __future__ import annotations

import contextlib
import os
import time
from pathlib import Path

from ._validate import check_choice, check_int, check_output_folder, check_output_path
from .sweep import (
    Sweep,
    check_engine_options,
    check_run_workers,
    connect,
    default_workers,
    run_recorded,
)

__all__ = [
    "ROOT_SEED", "DMAX_GRID", "FIG1_N", "FIG1_K", "FIG1_P", "FIG2_N", "FIG2_RHO_AV",
    "FIG2_P", "FIG2_TRIALS", "P_GRID", "FIG3_N", "FIG3_K", "FIG3_TRIALS", "FIG4_N",
    "FIG4_EXPONENTS", "FIG4_MIN_DEGREE", "FIG4_MEAN_DEGREE", "FIG4_TRIALS", "FIG5_HUBS",
    "FIG5_KEEP", "FIG5_TRIALS",
    "FIG_DMAX", "BEYOND_N", "BEYOND_TRIALS", "BEYOND_K_GRID", "BEYOND_P", "QUICK",
    "FIGURES", "DEFAULT_ENGINE", "figure_sweeps", "parse_figures", "reproduce",
]

#: Root entropy of all trial seeds.
ROOT_SEED = 20190404
#: Prestrain bounds of Figs. 1, 2 and 6a.
DMAX_GRID = tuple(round(0.1 * i, 10) for i in range(1, 10))
#: Prestrain bound of Figs. 3-5 and 6b (the paper's "maximum", 0.9).
FIG_DMAX = 0.9

FIG1_N, FIG1_K, FIG1_P = 2000, 6, 0.7

FIG2_N = (500, 2000, 4000)
#: rho_av = links per node; Watts-Strogatz k = 2 rho_av.
FIG2_RHO_AV = (2, 3, 4, 5)
FIG2_P = 0.7
FIG2_TRIALS = 6

#: Rewiring probabilities of Figs. 3 and 5b.
P_GRID = tuple(round(0.1 * i, 10) for i in range(11))
FIG3_N = (1000, 2000)
FIG3_K = 6
FIG3_TRIALS = 50

FIG4_N = (1000, 2000)
FIG4_EXPONENTS = (2.25, 2.5, 2.75, 3.0, 3.25, 3.5)
#: Minimum weight (expected degree) of the scale-free reading of Fig. 4.
FIG4_MIN_DEGREE = 3.0
#: Mean degree of the control sweep of Fig. 4 (held fixed for every exponent).
FIG4_MEAN_DEGREE = 6.0
FIG4_TRIALS = 50

FIG5_HUBS = 3
#: The two readings of End-Hub rewiring in Fig. 5: which end of a rewired link stays.
FIG5_KEEP = ("node", "hub")
FIG5_TRIALS = {1000: 35, 2000: 16}

BEYOND_N = 1000
BEYOND_TRIALS = 10
#: (label, network, params) of the curves of Fig. 6a, from series towards parallel.
BEYOND_SERIES = (
    ("open chain (springs in series)", "nn", {}),
    ("ring lattice, k = 2", "ws", {"k": 2, "p": 0.0}),
    ("ring lattice, k = 6", "ws", {"k": 6, "p": 0.0}),
    ("Watts-Strogatz, k = 6, p = 0.7", "ws", {"k": 6, "p": 0.7}),
    ("random, k = 20, p = 1", "ws", {"k": 20, "p": 1.0}),
)
BEYOND_K_GRID = (4, 6, 10, 16, 24)
BEYOND_P = (0.0, 0.1, 1.0)
BEYOND_B_TRIALS = 10

#: --quick: trials per point and Fig. 2's dmax grid.
QUICK = {
    "fig2_trials": 2, "fig2_dmax": (0.1, 0.3, 0.5, 0.7, 0.9), "fig3_trials": 5,
    "fig4_trials": 5, "fig5_trials": {1000: 4, 2000: 2}, "beyond_trials": 2,
    "beyond_b_trials": 3,
}

#: Engine of ``reproduce`` when --engine is not given: OpenMM, the package's engine (the
#: paper's trial counts take ~3 minutes on 2 cores with either engine; the two agree
#: trial by trial to 3e-11 in dRg^2, see scripts/compare_engines.py).
DEFAULT_ENGINE = "openmm"

#: Default output folder of a full run, and of a ``--quick`` run (kept apart, so a
#: preview never replaces the shipped full-run figures, claims.md and results file).
DEFAULT_OUT = "results"
QUICK_OUT = "results-quick"

#: Figure names accepted by --figure ("6" is the figure beyond the paper).
FIGURES = ("1", "2", "3", "4", "5", "6")
_ALIASES = {"beyond": "6", "all": "all"}


def figure_sweeps(figure: str, quick: bool = False) -> list[Sweep]:
    """The sweeps whose trials figure ``figure`` ("1" ... "6") is drawn from."""
    q = QUICK if quick else None
    if figure == "1":
        return [Sweep.grid("fig1", "ws", [FIG1_N], DMAX_GRID, 1, keep_positions=True,
                           k=FIG1_K, p=FIG1_P)]
    if figure == "2":
        dmaxs = q["fig2_dmax"] if q else DMAX_GRID
        trials = q["fig2_trials"] if q else FIG2_TRIALS
        return [Sweep.grid("fig2", "ws", FIG2_N, dmaxs, trials,
                           k=[2 * r for r in FIG2_RHO_AV], p=FIG2_P)]
    if figure == "3":
        return [Sweep.grid("fig3", "ws", FIG3_N, [FIG_DMAX],
                           q["fig3_trials"] if q else FIG3_TRIALS, k=FIG3_K, p=list(P_GRID))]
    if figure == "4":
        t = q["fig4_trials"] if q else FIG4_TRIALS
        return [Sweep.grid("fig4", "sf", FIG4_N, [FIG_DMAX], t,
                           exponent=list(FIG4_EXPONENTS), min_degree=FIG4_MIN_DEGREE),
                Sweep.grid("fig4-mean", "sf", FIG4_N, [FIG_DMAX], t,
                           exponent=list(FIG4_EXPONENTS), mean_degree=FIG4_MEAN_DEGREE)]
    if figure == "5":
        t = q["fig5_trials"] if q else FIG5_TRIALS
        # keep="node" is the generator's default and stays out of the parameters, so its
        # trials keep their keys and seeds. At p = 0 nothing is rewired: the other
        # readings share those trials instead of drawing the same model again.
        return [Sweep.grid("fig5", "eh", sorted(FIG5_TRIALS), [FIG_DMAX], t, hubs=FIG5_HUBS,
                           p=list(P_GRID))] + [
                Sweep.grid(f"fig5-{keep}", "eh", sorted(FIG5_TRIALS), [FIG_DMAX], t,
                           hubs=FIG5_HUBS, p=[p for p in P_GRID if p > 0], keep=keep)
                for keep in FIG5_KEEP if keep != "node"]
    if figure == "6":
        ta = q["beyond_trials"] if q else BEYOND_TRIALS
        tb = q["beyond_b_trials"] if q else BEYOND_B_TRIALS
        a = [Sweep.grid("fig6a", net, [BEYOND_N], DMAX_GRID, ta, **params)
             for _, net, params in BEYOND_SERIES]
        b = [Sweep.grid("fig6b", "ws", [BEYOND_N], [FIG_DMAX], tb, k=list(BEYOND_K_GRID),
                        p=list(BEYOND_P)),
             Sweep.grid("fig6b", "nn", [BEYOND_N], [FIG_DMAX], tb)]
        return a + b
    raise ValueError(f"figure: expected one of {', '.join(FIGURES)}, found {figure!r}")


def parse_figures(text: str) -> tuple[str, ...]:
    """``"all"``, one figure or a comma-separated list ("2,3") -> figure names.

    Raises
    ------
    ValueError
        For a name that is not a figure (the message lists the accepted ones).
    """
    names = []
    for part in str(text).split(","):
        part = part.strip().lower()
        part = _ALIASES.get(part, part)
        if part == "all":
            names.extend(FIGURES)
        elif part in FIGURES:
            names.append(part)
        else:
            raise ValueError(
                f"expected 1, 2, 3, 4, 5, 6 (or 'beyond'), a comma-separated list of them "
                f"or 'all', found {part!r}")
    return tuple(dict.fromkeys(names))


def check_destination(out, results, *, names=("out", "results")):
    """Check the ``out`` folder and the ``results`` file before anything is created;
    return ``(out, results)`` as Paths (``results`` defaults to ``out/results.sqlite``).
    ``names`` are the names the messages use (the keyword arguments, or the command
    line's options)."""
    out_name, results_name = names
    out = check_output_folder(out_name, out)
    if results is None:
        return out, out / "results.sqlite"
    results = Path(results)
    if results.is_dir():
        raise ValueError(f"{results_name}: expected an SQLite file path (e.g. "
                         f"results/results.sqlite), found the folder {str(results)!r}")
    # A results file in the --out folder is fine: that folder is created below.
    if os.path.abspath(results.parent) != os.path.abspath(out):
        check_output_path(results_name, results, overwrite=True)
    return out, results


def _refuse_quick_over_full(out, results) -> None:
    """A quick run must not write into a full run's results file or folder: its figures
    and claims.md would replace the full-run ones, and its trials mix into the file."""
    import sqlite3

    why = None
    claims_md = Path(out) / "claims.md"
    if claims_md.is_file() and "- mode: full" in claims_md.read_text(errors="replace"):
        why = f"{str(out)!r} holds the figures and claims.md of a full run"
    elif Path(results).is_file():
        try:  # read-only and immutable: looking must not change the file or add -wal files
            # as_uri percent-encodes: '#', '?', '%' in the name stay part of the name
            con = sqlite3.connect(Path(results).absolute().as_uri() + "?mode=ro&immutable=1",
                                  uri=True)
            try:
                full = con.execute("SELECT COUNT(*) FROM runs WHERE quick = 0").fetchone()[0]
            finally:
                con.close()
        except sqlite3.Error:
            full = 0  # not a results file: ResultsStore says so with its own message
        if full:
            why = f"the results file {str(results)!r} holds a full run"
    if why:
        raise ValueError(f"quick: {why}; a --quick run would mix quick trials and figures "
                         f"into it. Expected a folder of its own: omit --out (default "
                         f"{QUICK_OUT}/) or pass a new --out and --results")


def reproduce(figures=FIGURES, *, quick=False, engine=DEFAULT_ENGINE, workers=None,
              scheduler=None, results=None, out=None, seed=ROOT_SEED, progress=None,
              command=None, platform=None, precision=None, tolerance=None) -> dict:
    """Run, plot and report.

    Parameters
    ----------
    figures : sequence of str
        Figure names, see :data:`FIGURES`.
    quick : bool
        Reduced trial counts (:data:`QUICK`).
    engine : {"openmm", "reference"}
    workers : int, optional
        Local processes (default one per core) or Dask workers for ``scheduler="local"``.
    scheduler : str or distributed.Client, optional
        Dask scheduler address, ``"local"``, or a Client.
    results : path, optional
        Results file; default ``out/results.sqlite``. Its folder must exist (or be
        ``out``).
    out : path, optional
        Folder for the figures and ``claims.md``; created (with missing parents) if it
        does not exist, refused if it is a file. Default :data:`DEFAULT_OUT`, or
        :data:`QUICK_OUT` with ``quick``.
    seed : int
        Root seed of every trial, >= 0.
    platform, precision : str, optional
        OpenMM platform ("Reference", "CPU", "CUDA", "OpenCL") and precision ("double",
        "mixed") of every trial (OpenMM engine only; None: the engine's defaults).
        Recorded with each trial; trials already in the results file are reused
        whatever platform computed them.
    tolerance : float, kJ/mol/nm, optional
        Force tolerance of every relaxation (None: the engine's default).

    Returns
    -------
    dict
        ``files`` (written paths), ``report`` (:class:`~openmm_chain.sweep.SweepReport`),
        ``run_id`` and ``lines`` (a printable summary).

    Raises
    ------
    ValueError
        Bad figure names, engine, platform, precision, tolerance, worker count, seed,
        ``out`` or ``results`` (checked before anything is created); a ``quick`` run into
        a results file or ``out`` folder that holds a full run (it would replace full-run
        figures and claims with quick ones).
    ResultsFileError
        The results file is corrupt or from another version.
    SchedulerError
        The Dask scheduler cannot be reached.
    """
    from . import claims, plots
    from .store import ResultsStore

    t0 = time.perf_counter()
    figures = tuple(figures)
    for f in figures:
        check_choice("figure", f, FIGURES)
    check_engine_options(engine, tolerance=tolerance, platform=platform, precision=precision)
    workers = check_run_workers(workers, scheduler)
    check_int("seed", seed, minimum=0)
    if out is None:
        out = QUICK_OUT if quick else DEFAULT_OUT
    out, results = check_destination(out, results)
    if quick:
        _refuse_quick_over_full(out, results)
    created = [d for d in (out, *out.parents) if not d.exists()]  # deepest first
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"out: cannot create the folder {str(out)!r}: {exc.strerror}; "
                         "expected a folder that can be created") from None
    try:
        store = ResultsStore(results)
    except BaseException:
        for d in created:  # a refused results file leaves no empty --out behind
            with contextlib.suppress(OSError):
                d.rmdir()
        raise

    with store:
        client, close = (None, lambda: None)
        if scheduler is not None:
            client, close = connect(scheduler, workers)  # fail fast on a bad address
        try:
            trials = [t for f in figures for sw in figure_sweeps(f, quick)
                      for t in sw.trials(seed, engine, tolerance=tolerance,
                                         platform=platform, precision=precision)]
            run_id = store.start_run(
                command=command, figures=",".join(figures), quick=int(quick), engine=engine,
                workers=None if client is not None else (workers or default_workers()),
                scheduler=None if scheduler is None else str(scheduler))
            report = run_recorded(trials, store, run_id, t0=t0, workers=workers,
                                  scheduler=client, progress=progress)
        finally:
            close()

        rows = store.rows(engine=engine, positions=False)
        files = []
        for f in figures:
            files += plots.draw(f, _figure_rows(store, f, quick, seed, engine, rows), out)
        # The claims use every figure's data that is in the file (a figure not run is
        # reported as not measured).
        data = {f: _figure_rows(store, f, quick, seed, engine, rows) for f in FIGURES}
        wall = time.perf_counter() - t0
        store.finish_run(run_id, wall_time_s=wall)
        md = claims.report(data, runs=store.runs(), engine=engine, quick=quick, seed=seed,
                           run_id=run_id)
        path = out / "claims.md"
        path.write_text(md)
        files.append(path)

    lines = [
        f"engine       {engine}" + (f" ({', '.join(sorted(report.platforms))})"
                                     if report.platforms else ""),
        f"trials       {report.requested} requested: {report.computed} computed, "
        f"{report.reused} reused from {results}",
        f"not conv.    {report.not_converged} (stored with converged=0, left out of means)",
        *([f"concurrent   {report.stored_elsewhere} computed here but stored first by "
           "another run on the same file (not counted above)"]
          if report.stored_elsewhere else []),
        f"wall time    {wall:.1f} s",
        *[f"wrote        {p}" for p in files],
    ]
    return {"files": files, "report": report, "run_id": run_id, "lines": lines}


def _figure_rows(store, figure, quick, seed, engine, rows) -> list:
    """Stored rows of ``figure``'s trials (each dict gains ``sweep``), positions decoded
    for Fig. 1 only."""
    by_key = {r["trial_key"]: r for r in rows}
    out = []
    for sw in figure_sweeps(figure, quick):
        for t in sw.trials(seed, engine):
            r = by_key.get(t.key)
            if r is None:
                continue
            r = dict(r, sweep=sw.name)
            if sw.keep_positions and r["has_positions"]:
                r["x"] = store.get(r["trial_id"])["x"]
            out.append(r)
    return out
