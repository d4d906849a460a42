"""Benchmark the exact reference solver (openmm_chain.exact_equilibrium).

Prints one row per size: median wall time per equilibrium over seeds (and repeats),
Newton steps, CG iterations, the final max force over the tolerance, and the
tolerance over the nominal 1e-10 * gamma * <degree> (> 1 means the round-off floor of
force_tolerance decided). No timed asserts: this only measures.

    python scripts/bench_reference.py                      # ws p=0.7, N=500..20000
    python scripts/bench_reference.py --large              # adds N=100000
    python scripts/bench_reference.py --network eh --sizes 2000 4000 --seeds 3
"""

from __future__ import annotations

import argparse
import statistics
import time

from openmm_chain import exact_equilibrium, make_chain, make_network
from openmm_chain.networks import NETWORKS
from openmm_chain.newton import DEFAULT_RTOL


def _network_params(args):
    """--p where given (the registry refuses it for sf); the rest the registry's defaults."""
    given = {} if args.p is None else {"p": args.p}
    return {**NETWORKS[args.network].defaults, **NETWORKS[args.network].check(given)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--network", choices=("ws", "sf", "eh"), default="ws")
    ap.add_argument("--p", type=float, default=None, help="rewiring probability (ws, eh)")
    ap.add_argument("--dmax", type=float, default=0.9)
    ap.add_argument("--sizes", type=int, nargs="+", default=[500, 2000, 4000, 20000])
    ap.add_argument("--large", action="store_true", help="also N = 100000")
    ap.add_argument("--seeds", type=int, default=3, help="realisations per size")
    ap.add_argument("--repeat", type=int, default=1, help="timed runs per realisation")
    ap.add_argument("--max-iter", type=int, default=1000)
    args = ap.parse_args(argv)
    sizes = list(args.sizes) + ([100000] if args.large and 100000 not in args.sizes else [])
    params = _network_params(args)
    print(f"# network={args.network} {params} dmax={args.dmax} seeds={args.seeds} "
          f"repeat={args.repeat} (network rng=s, prestrain rng=s+1, s=1..{args.seeds})")
    head = (f"{'N':>7} {'t_med/s':>8} {'t_min/s':>8} {'t_max/s':>8} {'newton':>7} "
            f"{'cg':>6} {'conv':>5} {'F/tol':>8} {'tol/nom':>8}")
    print(head, flush=True)
    for n in sizes:
        times, steps, cgs, ratios, floors, conv = [], [], [], [], [], 0
        for s in range(1, args.seeds + 1):
            chain = make_chain(make_network(args.network, n, rng=s, **params), args.dmax,
                               rng=s + 1)
            nominal = DEFAULT_RTOL * chain.gamma * 2.0 * chain.m / chain.n
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                st = exact_equilibrium(chain, max_iterations=args.max_iter)
                times.append(time.perf_counter() - t0)
            steps.append(st.iterations)
            cgs.append(st.cg_iterations)
            ratios.append(st.max_force / st.force_tolerance)
            floors.append(st.force_tolerance / nominal)
            conv += bool(st.converged and st.ordered)
        print(f"{n:>7} {statistics.median(times):>8.3f} {min(times):>8.3f} {max(times):>8.3f} "
              f"{statistics.median(steps):>7.0f} {statistics.median(cgs):>6.0f} "
              f"{conv:>2}/{args.seeds:<2} {max(ratios):>8.2g} {max(floors):>8.3g}", flush=True)


if __name__ == "__main__":
    main()
