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
    m.add_argument("--eps", type=float, default=1.0, help="repulsion strength (kJ/mol nm)")
    m.add_argument("--cutoff", type=float, default=None,
                   help="repulsion range (nm; default half the spacing)")
    m.add_argument("--prestrain", default="uniform", choices=("uniform", "truncnorm"))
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
                           cutoff=args.cutoff, prestrain=args.prestrain, rng=strain_seed)
        yield child, chain


def _cmd_relax(args) -> int:
    from tqdm import tqdm

    from .relax import relax
    from .theory import expected_delta_rg2

    if args.trials < 1:
        raise ValueError(f"--trials: expected an integer >= 1, found {args.trials}")
    t0 = time.perf_counter()
    values, all_ordered, all_converged = [], True, True
    bar = tqdm(trial_chains(args), total=args.trials, desc="relax", unit="trial",
               disable=args.trials == 1 or not sys.stderr.isatty())
    for _, chain in bar:
        state = relax(chain, engine=args.engine)
        all_ordered &= state.ordered
        all_converged &= state.converged
        if state.converged:
            values.append(state.delta_rg2)
    theory = expected_delta_rg2(args.dmax)
    values = np.array(values)
    mean = float(values.mean()) if values.size else float("nan")
    sem = float(values.std(ddof=1) / np.sqrt(values.size)) if values.size > 1 else float("nan")
    print(f"network      {args.network} n={args.n} {network_params(args)}  dmax={args.dmax}")
    print(f"engine       {args.engine}")
    print(f"trials       {values.size} converged of {args.trials}")
    print(f"dRg2         {mean:.6f} +- {sem:.6f} (mean +- standard error)")
    print(f"theory       {theory:.6f} (1/psi^2 - 1)")
    print(f"deviation    {100 * (mean - theory) / abs(theory):+.2f} % of |theory|")
    print(f"order held   {'yes' if all_ordered else 'NO'}")
    print(f"time         {time.perf_counter() - t0:.2f} s")
    return 0 if (all_converged and all_ordered) else 1


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="openmm-chain",
        description="Prestrained 1D elastic networks: relax, reproduce the paper, benchmark.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("relax", help="relax prestrained networks and compare with the theory")
    _add_network_arguments(p)
    p.add_argument("--engine", default="openmm", choices=("openmm", "reference"))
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
    except KeyboardInterrupt:
        parser.exit(130, "openmm-chain: interrupted\n")


if __name__ == "__main__":
    sys.exit(main())
