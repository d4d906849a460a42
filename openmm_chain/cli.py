"""The ``openmm-chain`` command line: ``relax``, ``reproduce`` and ``bench``.

Contract: thin, and the only module that knows argparse. Each subcommand parses its
options (every value checked by the parser, with the package's own checks, so a bad
value is refused as a usage error naming the option), checks what depends on several
options and every output path before any work starts, calls the package, and prints or
writes files. The library modules raise the package's errors (ValueError/TypeError for
bad input, :class:`~openmm_chain.errors.OpenMMChainError` for failures); here they become
exit status 2 (usage) or 1 (a run that failed), with the message and no traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

from . import bench, reproduce
from ._validate import check_int, check_model, check_output_path
from ._version import __version__
from .errors import OpenMMChainError
from .networks import NETWORKS
from .relax import ENGINES, PLATFORMS, resolve_platform
from .sweep import Point, chain_from_seed, check_workers, default_workers, max_workers

__all__ = ["main", "build_parser"]

#: Precisions any platform accepts (each platform's own list is in relax.PLATFORMS).
PRECISIONS = tuple(dict.fromkeys(p for ps in PLATFORMS.values() for p in ps))


# ---------------------------------------------------------------------------------------
# parser helpers
# ---------------------------------------------------------------------------------------

class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Show every option's default (except None/False: their help says what happens),
    and keep the examples' line breaks."""

    def _get_help_string(self, action):
        if action.default is None or action.default is False:
            return action.help
        return super()._get_help_string(action)


def _typed(convert, check=None, **limits):
    """An argparse ``type``: ``convert`` the text, then ``check(None, value, **limits)``
    (one of the package's checks, unnamed: argparse names the option)."""
    def parse(text):
        try:
            value = convert(text)
        except ValueError:
            kind = "an integer" if convert is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {kind}, found {text!r}") from None
        if check is None:
            return value
        try:
            return check(None, value, **limits)
        except (ValueError, TypeError) as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None

    parse.__name__ = getattr(convert, "__name__", "value")
    return parse


def _int_at_least(minimum):
    return _typed(int, check_int, minimum=minimum)


def _model(parameter):
    return _typed(float, lambda name, value: check_model(parameter, value, name=name))


def _workers(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, found {text!r}") from None
    try:
        return check_workers(value, name=None)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _figures(text):
    try:
        return reproduce.parse_figures(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _option(name: str) -> str:
    return "--" + name.replace("_", "-")


def _given(args, names) -> list[str]:
    return [_option(n) for n in names if getattr(args, n, None) not in (None, False)]


def _add_engine_options(p, *, steps: bool) -> None:
    """--engine and the OpenMM engine's options (shared by relax and reproduce)."""
    p.add_argument("--tolerance", type=_model("tolerance"), default=None, metavar="F",
                   help="force tolerance, kJ/mol/nm (default: the engine's, relative to "
                        "gamma x mean degree)")
    o = p.add_argument_group("openmm engine")
    o.add_argument("--platform", default=None, choices=tuple(PLATFORMS),
                   help="OpenMM platform (default: CPU if available, else Reference)")
    o.add_argument("--precision", default=None, choices=PRECISIONS,
                   help="Reference: double; CPU: mixed (its bonded forces, used for "
                        "convergence, are double); CUDA/OpenCL: double (default) or mixed")
    if steps:
        o.add_argument("--threads", type=_int_at_least(1), default=None,
                       help="CPU platform threads (default: 1 below N = 20000, else all)")
        o.add_argument("--steps", type=_int_at_least(0), default=None,
                       help="damped-dynamics steps (the paper's Eq. 1) before convergence; "
                            "default 500 when a trajectory or plot is asked for, else 0 "
                            "(the equilibrium does not depend on the path)")
        o.add_argument("--report-interval", type=_int_at_least(1), default=50,
                       help="steps between trajectory frames")


def _check_openmm_only(args, names=("platform", "precision", "threads", "steps")) -> None:
    """Refuse OpenMM options with another engine; resolve the platform now (installed
    here? precision accepted?) so a bad request fails before any work."""
    if args.engine != "openmm":
        given = _given(args, names)
        if given:
            raise ValueError(f"{', '.join(given)}: options of the openmm engine, found with "
                             f"--engine {args.engine} (which has no platform or dynamics)")
        return
    if args.platform is not None or args.precision is not None:
        resolve_platform(args.platform, args.precision)


# ---------------------------------------------------------------------------------------
# relax
# ---------------------------------------------------------------------------------------

def _network_parameters():
    """Every generator parameter of the registry once: ``{name: [(kind, Parameter)]}``
    (``dim`` is ``--dim``, an option of every network: see :func:`network_dimensions`)."""
    out: dict = {}
    for kind in NETWORKS.values():
        for par in kind.parameters:
            if par.name != "dim":
                out.setdefault(par.name, []).append((kind, par))
    return out


#: The network ``--dim`` picks when no ``--network`` is given.
_DEFAULT_NETWORK = {1: "ws", 2: "triangular", 3: "fcc"}


def network_dimensions(name) -> tuple:
    """The dimensions a network of the registry can have: (1,) for the 1D kinds."""
    from .spatial import DIMENSIONS

    return DIMENSIONS.get(name, (1,))


def _resolve_dimension(args) -> int:
    """Fill in ``--network`` from ``--dim`` (and ``--dim`` from the network); refuse a
    dimension the network does not have."""
    if args.network is None:
        args.network = _DEFAULT_NETWORK[args.dim or 1]
    dims = network_dimensions(args.network)
    if args.dim is None:
        return dims[0]
    if args.dim not in dims:
        have = " or ".join(f"{d}D" for d in dims)
        raise ValueError(f"--dim: expected {' or '.join(map(str, dims))} for --network "
                         f"{args.network} (a {have} network), found --dim {args.dim}")
    return args.dim


def _add_network_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("network (a parameter applies only to the networks named "
                             "in its help)")
    g.add_argument("--network", default=None, choices=tuple(NETWORKS),
                   help="; ".join(f"{k.name}: {k.help}" for k in NETWORKS.values())
                   + " (default: ws in 1D, triangular in 2D, fcc in 3D)")
    g.add_argument("--dim", type=int, default=None, choices=(1, 2, 3),
                   help="dimension: 1 (a chain on the line, the paper) or 2, 3 (networks "
                        "in the plane or in space; delaunay takes either; default: the "
                        "network's own)")
    g.add_argument("--n", type=_int_at_least(2), default=2000, help="number of masses")
    for name, uses in _network_parameters().items():
        first = uses[0][1]
        convert = {int: int, float: float, str: str}[first.type]
        kwargs = {"choices": first.choices} if first.choices else {
            "type": _typed(convert, _static_check(first))}
        g.add_argument(_option(name), default=None, help=_parameter_help(uses), **kwargs)
    m = p.add_argument_group("model")
    m.add_argument("--dmax", type=_model("dmax"), default=0.9,
                   help="prestrain bound, in (0, 1): |delta| <= dmax")
    m.add_argument("--gamma", type=_model("gamma"), default=1.0,
                   help="stiffness gamma = k l0hat, kJ/mol/nm")
    m.add_argument("--eps", type=_model("eps"), default=1.0,
                   help="repulsion strength eps (force eps/r^3), kJ/mol nm^2; 0: none")
    m.add_argument("--cutoff", type=_model("cutoff"), default=None,
                   help="repulsion range, nm (default: half the initial spacing)")
    m.add_argument("--prestrain", default="uniform", choices=("uniform", "truncnorm"),
                   help="prestrain law: U[-dmax, dmax] (the paper) or a truncated normal")
    m.add_argument("--sigma", type=_model("sigma"), default=None,
                   help="truncnorm: standard deviation (default dmax/2)")
    m.add_argument("--seed", type=_int_at_least(0), default=1, help="root seed")
    m.add_argument("--trials", type=_int_at_least(1), default=1,
                   help="independent realisations")


def _parameter_help(uses) -> str:
    """One help text for a parameter shared by several networks, e.g. "ws, eh: rewiring
    probability, a number in [0, 1] (default 0.7 for ws, 0.2 for eh)"."""
    groups: dict = {}
    for kind, par in uses:
        groups.setdefault((par.help, par.describe()), []).append((kind.name, par.default))
    parts = []
    for (text, accepted), kinds in groups.items():
        defaults = {d for _, d in kinds}
        default = (str(kinds[0][1]) if len(defaults) == 1 else
                   ", ".join(f"{d} for {k}" for k, d in kinds))
        default = "not set by default" if defaults == {None} else f"default {default}"
        parts.append(f"{', '.join(k for k, _ in kinds)}: {text}, {accepted} ({default})")
    return "; ".join(parts)


def _static_check(par):
    """The parameter's check without ``n`` (bounds that depend on n wait for --n)."""
    return lambda name, value: par.check(value, None, name=name)


def network_params(args) -> dict:
    """The generator parameters given on the command line, checked for ``--network``
    (also against ``--n``); a parameter of another network is refused."""
    _resolve_dimension(args)
    kind = NETWORKS[args.network]
    accepted = [par.name for par in kind.parameters]  # in the generator's order
    others = [name for name in _network_parameters() if name not in accepted]
    wrong = _given(args, others)
    if wrong:
        mine = ", ".join(_option(n) for n in accepted) or "none"
        raise ValueError(f"{', '.join(wrong)}: not a parameter of --network {kind.name} "
                         f"({kind.help}); its parameters: {mine}")
    given = {name: getattr(args, name) for name in accepted
             if getattr(args, name) is not None}
    if args.n < kind.min_n:
        raise ValueError(f"--n: expected an integer >= {kind.min_n} for --network "
                         f"{kind.name}, found {args.n}")
    return kind.check(given, args.n, names={name: _option(name) for name in given})


def _relax_point(args) -> Point:
    if args.sigma is not None and args.prestrain != "truncnorm":
        raise ValueError(f"--sigma: only the truncnorm prestrain has a width, found "
                         f"--prestrain {args.prestrain}")
    params = network_params(args)  # fills in --network from --dim first
    return Point(network=args.network, n=args.n, params=params, dmax=args.dmax,
                 gamma=args.gamma, eps=args.eps, cutoff=args.cutoff,
                 prestrain=args.prestrain, sigma=args.sigma)


def trial_chains(args):
    """Yield ``(seed_sequence, chain)`` per trial: trial ``r`` is
    :func:`~openmm_chain.sweep.chain_from_seed` of the point and the ``r``-th child of
    ``SeedSequence(args.seed)`` (reproducible one by one)."""
    point = _relax_point(args)
    for child in np.random.SeedSequence(args.seed).spawn(args.trials):
        yield child, chain_from_seed(point, child)


def _relax_options(args, dim: int = 1) -> dict:
    """Engine options from the command line (the OpenMM engine's, in 1D and in 2D/3D,
    include the report interval of its dynamics)."""
    options = {} if args.tolerance is None else {"tolerance": args.tolerance}
    if args.engine != "openmm":
        return options
    options = {**options, "platform": args.platform, "precision": args.precision,
               "threads": args.threads, "steps": args.steps,
               "report_interval": args.report_interval}
    if dim > 1:
        return {k: v for k, v in options.items() if v is not None}
    return options


def _plot_suffixes() -> tuple:
    from matplotlib.backend_bases import FigureCanvasBase

    return tuple(f".{ext}" for ext in sorted(FigureCanvasBase.get_supported_filetypes()))


def _check_relax_outputs(args, dim: int = 1) -> None:
    """Check every output path before any work (nothing is half-written on error)."""
    from .trajectory import FORMATS

    wants_files = args.trajectory is not None or args.plot_relaxation is not None
    if dim > 1 and args.plot_relaxation is not None:
        raise ValueError(f"--plot-relaxation: plots positions on the line, expected --dim 1, "
                         f"found --dim {dim} (open the --trajectory in a viewer instead)")
    if wants_files and args.engine != "openmm" and dim == 1:
        raise ValueError("--trajectory/--plot-relaxation: expected --engine openmm (the "
                         f"reference engine has no dynamics), found --engine {args.engine}")
    if wants_files and args.trials != 1:
        raise ValueError(f"--trajectory/--plot-relaxation: expected --trials 1, found "
                         f"--trials {args.trials}")
    if args.trajectory is not None:
        check_output_path("--trajectory", args.trajectory, overwrite=args.overwrite,
                          suffixes=tuple(FORMATS))
    if args.plot_relaxation is not None:
        check_output_path("--plot-relaxation", args.plot_relaxation,
                          overwrite=args.overwrite, suffixes=_plot_suffixes())


def _cmd_relax(args) -> int:
    from tqdm.auto import tqdm

    from .relax import relax
    from .theory import psi_for_law

    _check_openmm_only(args)
    point = _relax_point(args)
    dim = _resolve_dimension(args)
    _check_relax_outputs(args, dim)
    options = _relax_options(args, dim)
    single = args.trials == 1
    reporters, frames = [], None
    if single:
        from .reporters import FrameReporter, ProgressReporter, TrajectoryReporter

        # a bar on a terminal, a log line every few seconds elsewhere
        reporters.append(ProgressReporter())
        if args.trajectory is not None:
            reporters.append(TrajectoryReporter(args.trajectory, overwrite=args.overwrite))
        if args.plot_relaxation is not None:
            frames = FrameReporter()
            reporters.append(frames)
    t0 = time.perf_counter()
    values, all_ordered, all_converged = [], True, True
    state = None
    bar = tqdm(trial_chains(args), total=args.trials, desc="relax", unit="trial",
               disable=single or not sys.stderr.isatty())
    for _, chain in bar:
        state = relax(chain, engine=args.engine, reporters=reporters, **options)
        all_ordered &= state.ordered
        all_converged &= state.converged
        if state.converged:
            values.append(state.delta_rg2)
    if frames is not None:
        from .trajectory import plot_relaxation

        plot_relaxation(frames.times, frames.positions, args.plot_relaxation,
                        overwrite=args.overwrite)
    # the theory of the prestrain law actually used (psi = E[1/(1+delta)], Eq. 9 for U)
    theory = 1.0 / psi_for_law(args.dmax, args.prestrain, args.sigma) ** 2 - 1.0
    values = np.array(values)
    mean = float(values.mean()) if values.size else float("nan")
    sem = float(values.std(ddof=1) / np.sqrt(values.size)) if values.size > 1 else float("nan")
    shown = NETWORKS[args.network].resolved(point.param_dict)  # alternatives: one shown
    print(f"network      {args.network} n={args.n} {shown}  dmax={args.dmax}")
    engine = args.engine
    if args.engine == "openmm" and state is not None:
        engine += f" ({state.platform}, {state.precision})"
    print(f"engine       {engine}")
    print(f"trials       {values.size} converged of {args.trials}")
    if values.size > 1:
        print(f"dRg2         {mean:.6f} +- {sem:.6f} (mean +- standard error)")
    else:
        print(f"dRg2         {mean:.6f} (one trial: no standard error)")
    print(f"theory       {theory:.6f} (1/psi^2 - 1, {args.prestrain} prestrain)")
    print(f"deviation    {100 * (mean - theory) / abs(theory):+.2f} % of |theory|")
    f_values = values / theory
    if values.size > 1:
        print(f"f            {f_values.mean():.4f} +- {sem / abs(theory):.4f} "
              "(<dRg2> / (1/psi^2 - 1): 1 is the theory)")
    else:
        print(f"f            {mean / theory:.4f} (<dRg2> / (1/psi^2 - 1): 1 is the theory)")
    if dim == 1:
        print(f"order held   {'yes' if all_ordered else 'NO'}")
        if single and state is not None and not state.converged:
            print(f"failure      {state.failure}")
        if single and state is not None and state.steps:
            from .openmm_engine import TRAJECTORY_STEPS

            wanted = args.steps if args.steps is not None else TRAJECTORY_STEPS
            note = "" if state.steps >= wanted else \
                " (substep budget spent: the Newton stage relaxed the rest)"
            print(f"dynamics     {state.steps} of {wanted} steps{note}")
    else:
        print(f"certified    {'yes' if all_converged else 'NO'} (every state a minimum: "
              "forces within tolerance, Hessian positive beyond the rigid-body modes)")
    if args.trajectory is not None:
        print(f"trajectory   {args.trajectory}")
        if str(args.trajectory).lower().endswith(".dcd"):  # a DCD has no topology inside
            from .trajectory import topology_path

            print(f"topology     {topology_path(args.trajectory)} (PDBx/mmCIF, for viewers)")
    if args.plot_relaxation is not None:
        print(f"plot         {args.plot_relaxation}")
    print(f"time         {time.perf_counter() - t0:.2f} s")
    return 0 if (all_converged and all_ordered) else 1


def _add_relax_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--engine", default="openmm", choices=ENGINES,
                   help="openmm: OpenMM Newton + LocalEnergyMinimizer; reference: the "
                        "exact NumPy/SciPy solver")
    _add_engine_options(p, steps=True)
    o = p.add_argument_group("output (openmm engine, --trials 1)")
    o.add_argument("--trajectory", default=None, metavar="FILE",
                   help="write the relaxation to FILE (.h5 HDF5, or .dcd)")
    o.add_argument("--plot-relaxation", default=None, metavar="FILE",
                   help="plot positions against time to FILE (.png, .pdf, .svg, ...)")
    o.add_argument("--overwrite", action="store_true",
                   help="replace existing --trajectory/--plot-relaxation files")


_RELAX_EXAMPLES = """examples:
  openmm-chain relax                                   # WS N=2000, k=6, p=0.7, dmax=0.9
  openmm-chain relax --network sf --exponent 3 --n 1000 --engine reference --trials 10
  openmm-chain relax --network eh --hubs 3 --p 0.4 --platform Reference
  openmm-chain relax --n 200 --trajectory relax.h5 --plot-relaxation relax.png
"""


# ---------------------------------------------------------------------------------------
# reproduce
# ---------------------------------------------------------------------------------------

_REPRODUCE_EXAMPLES = """examples:
  openmm-chain reproduce --quick --figure 1 --out quick/   # a preview, minutes
  openmm-chain reproduce --engine reference --workers 2     # the whole paper
  openmm-chain reproduce --figure 2,3 --platform CUDA --precision double
  openmm-chain reproduce --scheduler tcp://host:8786        # on a Dask cluster
"""


def _add_reproduce_arguments(p) -> None:
    p.add_argument("--figure", type=_figures, default="all",
                   metavar="1..6|all", help="figure(s) to reproduce: 1-5 as in the paper, "
                   "6 (or 'beyond') the theory's limits, a list like 2,3, or all")
    p.add_argument("--quick", action="store_true",
                   help="a few trials per point (minutes): a preview of every figure")
    p.add_argument("--engine", choices=ENGINES, default=reproduce.DEFAULT_ENGINE,
                   help="relaxation engine (reference: the exact NumPy/SciPy solver; "
                        "about 3 minutes each for the whole paper on 2 cores)")
    _add_engine_options(p, steps=False)
    limit, rule = max_workers()
    p.add_argument("--workers", type=_workers, default=None,
                   help="local worker processes, or Dask workers with --scheduler local "
                        f"(default: one per core, here {default_workers()}; at most "
                        f"{limit}: {rule})")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on a Dask distributed scheduler (tcp://host:8786), or 'local' "
                        "for a LocalCluster on 127.0.0.1 (workers need the same "
                        "openmm_chain installed)")
    p.add_argument("--results", type=Path, default=None, metavar="FILE",
                   help="SQLite results file (default OUT/results.sqlite); reused across "
                        "runs: stored trials are not computed again, whatever platform "
                        "computed them")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help=f"folder for the figures and claims.md (default "
                        f"{reproduce.DEFAULT_OUT}/, with --quick {reproduce.QUICK_OUT}/: a "
                        "quick run never replaces a full one)")
    p.add_argument("--seed", type=_int_at_least(0), default=reproduce.ROOT_SEED,
                   help="root seed of every trial")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _cmd_reproduce(args) -> int:
    _check_openmm_only(args, names=("platform", "precision"))
    if args.out is None:
        args.out = Path(reproduce.QUICK_OUT if args.quick else reproduce.DEFAULT_OUT)
    reproduce.check_destination(args.out, args.results, names=("--out", "--results"))
    try:
        summary = reproduce.reproduce(
            figures=args.figure, quick=args.quick, engine=args.engine, workers=args.workers,
            scheduler=args.scheduler, results=args.results, out=args.out, seed=args.seed,
            progress=False if args.no_progress else None, platform=args.platform,
            precision=args.precision, tolerance=args.tolerance,
            command=" ".join(["openmm-chain", *sys.argv[1:]]))
    except NotImplementedError as exc:
        print(f"openmm-chain reproduce: error: engine {args.engine!r} is not available: {exc}",
              file=sys.stderr)
        return 1
    for line in summary["lines"]:
        print(line)
    return 0


# ---------------------------------------------------------------------------------------
# study (the 2D/3D study: openmm_chain.study)
# ---------------------------------------------------------------------------------------

_STUDY_EXAMPLES = """examples:
  openmm-chain study --quick                       # a preview, < 5 minutes on 2 cores
  openmm-chain study --workers 2                   # the full study (10-30 minutes)
  openmm-chain study --part z,enm --scheduler local
"""


def _add_study_arguments(p) -> None:
    from . import study

    p.add_argument("--part", type=study.parse_parts, default=study.PARTS,
                   metavar="|".join(study.PARTS) + "|all",
                   help="part(s) of the study, a comma-separated list, or all")
    p.add_argument("--quick", action="store_true",
                   help=f"a small grid, 2 trials per point (default out {study.QUICK_OUT})")
    p.add_argument("--engine", choices=ENGINES, default=study.DEFAULT_ENGINE,
                   help="relaxation engine of every trial")
    p.add_argument("--workers", type=_workers, default=None,
                   help="local worker processes, or Dask workers with --scheduler local")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="Dask scheduler address, or 'local'")
    p.add_argument("--results", type=Path, default=None, metavar="FILE",
                   help="SQLite results file (default OUT/study.sqlite); stored trials "
                        "are reused")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help=f"folder for the figures and findings.md (default "
                        f"{study.DEFAULT_OUT}, with --quick {study.QUICK_OUT})")
    p.add_argument("--seed", type=_int_at_least(0), default=study.ROOT_SEED,
                   help="root seed of every trial")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _cmd_study(args) -> int:
    from . import study

    summary = study.study(
        parts=args.part, quick=args.quick, engine=args.engine, workers=args.workers,
        scheduler=args.scheduler, results=args.results, out=args.out, seed=args.seed,
        progress=False if args.no_progress else None,
        command=" ".join(["openmm-chain", *sys.argv[1:]]))
    for line in summary["lines"]:
        print(line)
    return 0


# ---------------------------------------------------------------------------------------
# bench
# ---------------------------------------------------------------------------------------

_BENCH_EXAMPLES = """examples:
  openmm-chain bench --networks ws-p0.7 --sizes 500 2000 --repeats 1
  openmm-chain bench --engines reference --large --csv ref.csv --plot ref.png
"""


def _add_bench_arguments(p) -> None:
    p.add_argument("--networks", nargs="+", default=list(bench.CASES),
                   choices=list(bench.CASES), metavar="CASE",
                   help=f"network cases, from {', '.join(bench.CASES)}")
    p.add_argument("--sizes", nargs="+", type=_int_at_least(10),
                   default=list(bench.DEFAULT_SIZES), metavar="N", help="numbers of masses")
    p.add_argument("--large", action="store_true",
                   help=f"also N = {', '.join(map(str, bench.LARGE_SIZES))}")
    p.add_argument("--engines", nargs="+", default=list(ENGINES), choices=ENGINES,
                   help="engines to time")
    p.add_argument("--platform", default=None, choices=tuple(PLATFORMS),
                   help="OpenMM platform (default: the engine's, CPU if available)")
    p.add_argument("--dmax", type=_model("dmax"), default=0.9, help="prestrain bound")
    p.add_argument("--repeats", type=_int_at_least(1), default=3,
                   help="seeded chains per case (the median time is reported)")
    p.add_argument("--seed", type=_int_at_least(0), default=0, help="root seed")
    p.add_argument("--no-warmup", dest="warmup", action="store_false",
                   help="time each child's first relaxation too (by default each child "
                        "first relaxes another chain of its case, untimed)")
    p.add_argument("--csv", default="bench.csv", metavar="FILE",
                   help="where to write the table (an existing file needs --overwrite)")
    p.add_argument("--plot", default="bench.png", metavar="FILE",
                   help="log-log plot of time against N ('' for none; an existing file "
                        "needs --overwrite)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace existing --csv/--plot files")


def _cmd_bench(args) -> int:
    # Every check runs before the first child starts and before anything is written.
    if args.platform is not None and "openmm" in args.engines:
        resolve_platform(args.platform)
    # Existing files are kept unless --overwrite: a finished benchmark is minutes of work.
    csv_path = check_output_path("--csv", args.csv, overwrite=args.overwrite,
                                 suffixes=(".csv",))
    plot_path = (check_output_path("--plot", args.plot, overwrite=args.overwrite,
                                   suffixes=_plot_suffixes()) if args.plot else None)
    sizes = tuple(args.sizes) + (bench.LARGE_SIZES if args.large else ())
    opts = {"platform": args.platform} if args.platform else None
    rows = bench.run_benchmark(args.networks, sizes, args.engines, dmax=args.dmax,
                               repeats=args.repeats, seed=args.seed, openmm_options=opts,
                               warmup=args.warmup, progress=sys.stderr.isatty())
    print(bench.format_table(rows))
    for (network, engine), slope in bench.fitted_slopes(rows).items():
        print(f"slope log t / log N  {network:<10} {engine:<9} {slope:.2f}")
    bench.write_csv(rows, csv_path)
    print(f"wrote {csv_path}")
    if plot_path:
        bench.plot_scaling(rows, plot_path)
        print(f"wrote {plot_path}")
    return 0


# ---------------------------------------------------------------------------------------
# the parser and main
# ---------------------------------------------------------------------------------------

def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="openmm-chain", formatter_class=_Formatter,
        description="Prestrained 1D elastic networks: relax, reproduce the paper, benchmark.",
        epilog="see 'openmm-chain COMMAND --help' for the options and examples of each")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    # Not required=True: argparse would then report "--bogus" as a missing command.
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    p = sub.add_parser(
        "relax", help="relax prestrained networks and compare with the theory",
        description=textwrap.fill(
            "Build seeded prestrained networks, relax them to their ordered "
                    "equilibrium and compare the mean dRg^2 with the theory 1/psi^2 - 1."),
        epilog=_RELAX_EXAMPLES, formatter_class=_Formatter)
    _add_network_arguments(p)
    _add_relax_arguments(p)
    p.set_defaults(func=_cmd_relax)
    p = sub.add_parser(
        "reproduce", help="reproduce the paper's figures 1-5 (+ one beyond) and its claims",
        description=textwrap.fill(
            "Run the paper's sweeps (skipping trials already in the results file), "
                    "draw the figures (PNG and PDF) and write the claims report."),
        epilog=_REPRODUCE_EXAMPLES, formatter_class=_Formatter)
    _add_reproduce_arguments(p)
    p.set_defaults(func=_cmd_reproduce)
    p = sub.add_parser(
        "bench", help="benchmark both engines (time, iterations, memory)",
        description=textwrap.fill(
            "Relax each (network, N, engine) case in a fresh child process; print "
                    "a table of median wall times, iterations and peak memory, write it as "
                    "CSV and plot time against N with fitted slopes. Measures, asserts "
                    "nothing."),
        epilog=_BENCH_EXAMPLES, formatter_class=_Formatter)
    _add_bench_arguments(p)
    p.set_defaults(func=_cmd_bench)
    p = sub.add_parser(
        "study", help="the 2D/3D study: contraction across the rigidity transition",
        description=textwrap.fill(
            "Run the study's seeded sweeps in 1D, 2D and 3D (skipping stored trials), "
            "draw its figures and write findings.md."),
        epilog=_STUDY_EXAMPLES, formatter_class=_Formatter)
    _add_study_arguments(p)
    p.set_defaults(func=_cmd_study)
    return parser


def _headless_plots() -> None:
    """The command line only writes figure files: matplotlib's Agg backend, chosen here
    and nowhere in the library (a notebook keeps its inline backend). Left alone when
    the caller already imported matplotlib or set ``MPLBACKEND``."""
    if "matplotlib" not in sys.modules:
        os.environ.setdefault("MPLBACKEND", "Agg")


def main(argv=None) -> int:
    _headless_plots()
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.error(f"expected a command: {', '.join(('relax', 'reproduce', 'bench', 'study'))} "
                     "(see openmm-chain --help)")
    prefix = f"openmm-chain {args.command}"
    try:
        return int(args.func(args) or 0)
    except OpenMMChainError as exc:  # a failure of the physics or of a run, not of usage
        print(f"{prefix}: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    except (ValueError, TypeError) as exc:  # bad input: a usage error, as argparse's own
        parser.exit(2, f"{prefix}: error: {exc}\n")
    except KeyboardInterrupt:
        print(f"{prefix}: interrupted (finished trials are kept)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
