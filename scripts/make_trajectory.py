"""Relax a default network with the OpenMM engine; write its trajectory and a plot.

    python scripts/make_trajectory.py --out relax.h5 --plot relax.png

Thin: argument parsing and file names only; the work is openmm_chain.relax with
reporters (a trajectory file, the frames for the plot, progress).
"""

import argparse

from openmm_chain.networks import NETWORKS
from openmm_chain.relax import relax
from openmm_chain.reporters import FrameReporter, ProgressReporter, TrajectoryReporter
from openmm_chain.sweep import Point, chain_from_seed
from openmm_chain.trajectory import plot_relaxation


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--network", default="ws", choices=tuple(NETWORKS),
                   help="network kind, with its default parameters (default ws)")
    p.add_argument("--n", type=int, default=200, help="masses (default 200)")
    p.add_argument("--dmax", type=float, default=0.9)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--steps", type=int, default=2000, help="damped-dynamics steps")
    p.add_argument("--report-interval", type=int, default=20)
    p.add_argument("--platform", default=None)
    p.add_argument("--out", default="relax.h5", help="trajectory (.h5 or .dcd)")
    p.add_argument("--plot", default="relax.png", help="figure of positions against time")
    p.add_argument("--overwrite", action="store_true")
    args = p.parse_args(argv)

    from openmm_chain._validate import check_output_path

    check_output_path("--plot", args.plot, overwrite=args.overwrite)  # before any work
    trajectory = TrajectoryReporter(args.out, overwrite=args.overwrite)
    frames = FrameReporter()
    chain = chain_from_seed(Point(args.network, args.n, dmax=args.dmax), args.seed)
    state = relax(chain, engine="openmm", platform=args.platform, steps=args.steps,
                  report_interval=args.report_interval,
                  reporters=[trajectory, frames, ProgressReporter()])
    plot_relaxation(frames.times, frames.positions, args.plot, overwrite=args.overwrite)
    print(f"converged {state.converged}  dRg2 {state.delta_rg2:.6f}  "
          f"max|F| {state.max_force:.2e} kJ/mol/nm  {state.wall_time:.2f} s "
          f"({state.platform})  -> {args.out}, {args.plot}")
    return 0 if state.converged else 1


if __name__ == "__main__":
    raise SystemExit(main())
