"""Time the OpenMM engine against the reference solver (no asserts: a table).

    python scripts/bench_openmm.py [--sizes 500 2000 4000] [--repeats 3] [--platform CPU]

Watts-Strogatz k = 6, p = 0.7, dmax = 0.9; for each N: the median wall time and the
iterations of relax_openmm and of exact_equilibrium, their ratio, and the
agreement of the two (max |dx| / spacing, |dRg2 difference|).
"""

import argparse
import statistics

import numpy as np

from openmm_chain.relax import exact_equilibrium, relax_openmm
from openmm_chain.sweep import Point, chain_from_seed


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[500, 2000, 4000])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--platform", default=None)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--steps", type=int, default=0,
                   help="damped-dynamics steps first (default 0, as relax_openmm when no "
                        "frames are wanted; 500 adds the paper's Eq. 1 dynamics)")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)

    print(f"{'N':>6} {'platform':>9} {'omm s':>8} {'omm it':>7} {'ref s':>8} {'ref it':>7} "
          f"{'ratio':>7} {'max|dx|/sp':>11} {'|dRg2 diff|':>11} {'conv':>5}")
    for n in args.sizes:
        chain = chain_from_seed(Point.make("ws", n, 0.9, k=6, p=0.7),
                                np.random.SeedSequence([args.seed, n]))
        omm, ref = [], []
        for _ in range(args.repeats):
            ref.append(exact_equilibrium(chain))
            omm.append(relax_openmm(chain, platform=args.platform, threads=args.threads,
                                    steps=args.steps))
        t_omm = statistics.median(s.wall_time for s in omm)
        t_ref = statistics.median(s.wall_time for s in ref)
        dx = np.max(np.abs(omm[-1].x - ref[-1].x)) / chain.spacing
        drg = abs(omm[-1].delta_rg2 - ref[-1].delta_rg2)
        print(f"{n:>6} {omm[-1].platform:>9} {t_omm:>8.3f} {omm[-1].iterations:>7} "
              f"{t_ref:>8.3f} {ref[-1].iterations:>7} {t_omm / t_ref:>7.1f} {dx:>11.1e} "
              f"{drg:>11.1e} {str(all(s.converged for s in omm)):>5}", flush=True)
        print("       stages (s): " + ", ".join(
            f"{k} {v:.3f}" for k, v in omm[-1].stage_times.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
