"""The ``openmm-chain`` command line.

Contract: thin. Each subcommand parses arguments, calls the package and prints or writes
files; no physics here. Subcommands living in other modules register themselves through
a ``register(subparsers)`` function that sets ``func`` on their parser (see
``_PLUGINS``), so each piece of the command line sits beside the code it drives.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time

import numpy as np

from ._version import __version__
from .errors import OpenMMChainError

__all__ = ["main", "build_parser"]

#: Modules that add subcommands (``reproduce``, ``bench``) when present.
_PLUGINS = ("openmm_chain.reproduce", "openmm_chain.bench")

_NETWORK_PARAMS = {
    "ws": ("k", "p"),
    "sf": ("exponent", "mean_degree"),
    "eh": ("hubs", "p"),
    "nn": (),
}


def _add_network_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("network")
    g.add_argument("--network", default="ws", choices=sorted(_NETWORK_PARAMS),
                   help="ws: Watts-Strogatz, sf: scale-free, eh: End-Hub, nn: open chain")
    g.add_argument("--n", type=int, default=2000, help="number of masses (default 2000)")
    g.add_argument("--k", type=int, default=6, help="ws: neighbours, k = 2 rho_av (default 6)")
    g.add_argument("--p", type=float, default=None,
                   help="ws/eh: rewiring probability (default 0.7 for ws, 0.2 for eh)")
    g.add_argument("--exponent", type=float, default=2.5, help="sf: degree exponent")
    g.add_argument("--mean-degree", type=float, default=6.0, help="sf: mean degree")
    g.add_argument("--hubs", type=int, default=3, help="eh: hubs per end")
    m = p.add_argument_group("model")
    m.add_argument("--dmax", type=float, default=0.9, help="prestrain bound (default 0.9)")
    m.add_argument("--gamma", type=float, default=1.0, help="stiffness gamma (kJ/mol/nm)")
    m.add_argument("--eps", type=float, default=1.0, help="repulsion strength (kJ/mol nm^2)")
    m.add_argument("--cutoff", type=float, default=None,
                   help="repulsion range (nm; default half the spacing)")
    m.add_argument("--prestrain", default="uniform", choices=("uniform", "truncnorm"),
                   help="prestrain law: U[-dmax, dmax] (the paper) or a truncated normal")
    m.add_argument("--sigma", type=float, default=None,
                   help="truncnorm: standard deviation (default dmax/2)")
    m.add_argument("--seed", type=int, default=1, help="root seed (default 1)")
    m.add_argument("--trials", type=int, default=1, help="independent realisations")


def network_params(args) -> dict:
    """The generator parameters selected on the command line for ``args.network``."""
    values = {"k": args.k, "exponent": args.exponent, "mean_degree": args.mean_degree,
              "hubs": args.hubs,
              "p": args.p if args.p is not None else (0.7 if args.network == "ws" else 0.2)}
    return {name: values[name] for name in _NETWORK_PARAMS[args.network]}


def trial_chains(args):
    """Yield ``(seed_sequence, chain)`` per trial: each trial's network and prestrain
    come from its own child of ``SeedSequence(args.seed)`` (reproducible one by one)."""
    from .chain import make_chain
    from .networks import make_network

    for child in np.random.SeedSequence(args.seed).spawn(args.trials):
        net_seed, strain_seed = child.spawn(2)
        graph = make_network(args.network, args.n, rng=net_seed, **network_params(args))
        chain = make_chain(graph, args.dmax, gamma=args.gamma, eps=args.eps,
                           cutoff=args.cutoff, prestrain=args.prestrain, sigma=args.sigma,
                           rng=strain_seed)
        yield child, chain


def _relax_options(args) -> dict:
    """Engine options from the command line (openmm engine only)."""
    if args.engine != "openmm":
        return {}
    return {"platform": args.platform, "precision": args.precision, "threads": args.threads,
            "steps": args.steps, "report_interval": args.report_interval}


def _check_relax_outputs(args) -> None:
    """Check every output path before any work (nothing is half-written on error)."""
    from ._validate import check_output_path
    from .trajectory import FORMATS

    wants_files = args.trajectory is not None or args.plot_relaxation is not None
    if wants_files and args.engine != "openmm":
        raise ValueError("--trajectory/--plot-relaxation: expected --engine openmm (the "
                         f"reference engine has no dynamics), found --engine {args.engine}")
    if wants_files and args.trials != 1:
        raise ValueError(f"--trajectory/--plot-relaxation: expected --trials 1, found "
                         f"--trials {args.trials}")
    if args.trajectory is not None:
        from pathlib import Path

        ext = Path(args.trajectory).suffix.lower()
        if ext not in FORMATS:
            raise ValueError(f"--trajectory: expected a file ending in one of "
                             f"{', '.join(FORMATS)}, found {args.trajectory!r}")
        check_output_path("--trajectory", args.trajectory, overwrite=args.overwrite)
    if args.plot_relaxation is not None:
        check_output_path("--plot-relaxation", args.plot_relaxation, overwrite=args.overwrite)


def _cmd_relax(args) -> int:
    from tqdm import tqdm

    from ._validate import check_int
    from .relax import relax
    from .theory import psi_for_law

    check_int("--trials", args.trials, minimum=1)
    check_int("--seed", args.seed, minimum=0)
    if args.sigma is not None and args.prestrain != "truncnorm":
        raise ValueError(f"--sigma: only the truncnorm prestrain has a width, found "
                         f"--prestrain {args.prestrain}")
    if args.engine == "reference":
        given = [flag for flag, value in (("--platform", args.platform),
                                          ("--precision", args.precision),
                                          ("--threads", args.threads),
                                          ("--steps", args.steps)) if value is not None]
        if given:
            raise ValueError(f"{', '.join(given)}: options of the openmm engine, found with "
                             "--engine reference (which has no platform or dynamics)")
    _check_relax_outputs(args)
    options = _relax_options(args)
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
    print(f"network      {args.network} n={args.n} {network_params(args)}  dmax={args.dmax}")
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
    print(f"order held   {'yes' if all_ordered else 'NO'}")
    if single and state is not None and not state.converged:
        print(f"failure      {state.failure}")
    if single and state is not None and state.steps:
        from .openmm_engine import TRAJECTORY_STEPS

        wanted = args.steps if args.steps is not None else TRAJECTORY_STEPS
        note = "" if state.steps >= wanted else \
            " (substep budget spent: the Newton stage relaxed the rest)"
        print(f"dynamics     {state.steps} of {wanted} steps{note}")
    if args.trajectory is not None:
        print(f"trajectory   {args.trajectory}")
    if args.plot_relaxation is not None:
        print(f"plot         {args.plot_relaxation}")
    print(f"time         {time.perf_counter() - t0:.2f} s")
    return 0 if (all_converged and all_ordered) else 1


def _add_relax_arguments(p: argparse.ArgumentParser) -> None:
    from .relax import PLATFORMS

    p.add_argument("--engine", default="openmm", choices=("openmm", "reference"))
    o = p.add_argument_group("openmm engine")
    o.add_argument("--platform", default=None, choices=tuple(PLATFORMS),
                   help="OpenMM platform (default: CPU if available, else Reference)")
    o.add_argument("--precision", default=None,
                   help="CUDA/OpenCL: double (default) or mixed; Reference: double; "
                        "CPU: mixed (its bonded forces, used for convergence, are double)")
    o.add_argument("--threads", type=int, default=None, help="CPU platform threads")
    o.add_argument("--steps", type=int, default=None,
                   help="damped-dynamics steps (the paper's Eq. 1) before convergence; "
                        "default 500 when a trajectory or plot is asked for, else 0 "
                        "(the equilibrium does not depend on the path)")
    o.add_argument("--report-interval", type=int, default=50,
                   help="steps between trajectory frames (default 50)")
    o.add_argument("--trajectory", default=None, metavar="FILE",
                   help="write the relaxation to FILE (.h5 HDF5, or .dcd); --trials 1")
    o.add_argument("--plot-relaxation", default=None, metavar="FILE",
                   help="plot positions against time to FILE (e.g. relax.png); --trials 1")
    o.add_argument("--overwrite", action="store_true",
                   help="replace existing --trajectory/--plot-relaxation files")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="openmm-chain",
        description="Prestrained 1D elastic networks: relax, reproduce the paper, benchmark.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("relax", help="relax prestrained networks and compare with the theory")
    _add_network_arguments(p)
    _add_relax_arguments(p)
    p.set_defaults(func=_cmd_relax)
    for name in _PLUGINS:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, TypeError) as exc:
        parser.exit(2, f"openmm-chain: error: {exc}\n")
    except OpenMMChainError as exc:  # a failure of the physics or of a run, not of usage
        parser.exit(1, f"openmm-chain: {type(exc).__name__}: {exc}\n")
    except KeyboardInterrupt:
        parser.exit(130, "openmm-chain: interrupted\n")


if __name__ == "__main__":
    sys.exit(main())
