"""How often different engines and starts reach different minima in 2D/3D.

For each network kind, prestrain bound and seed: the reference engine from x0, the
OpenMM engine, and the reference engine from x0 plus Gaussian noise (0.5 nm), each a
certified minimum; pairs (reference, OpenMM) and (reference, noisy start) are compared
after Kabsch alignment. "same" = energies equal to 1e-9 relative. Prints one line per
case (the README's table came from the defaults).

Example:
  python scripts/minima_nd.py --n 300 --seeds 5
"""

from __future__ import annotations

import argparse

import numpy as np

from openmm_chain import make_chain, make_spatial_network, relax
from openmm_chain.observables import kabsch_rmsd

CASES = (("triangular", None), ("triangular", 4.0), ("fcc", None), ("fcc", 6.0))



def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=300)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--dmax", type=float, nargs="+", default=[0.2, 0.9])
    args = p.parse_args(argv)
    for name, z in CASES:
        for dmax in args.dmax:
            same, rmsd, de, drg = 0, [], [], []
            for seed in range(args.seeds):
                chain = make_chain(make_spatial_network(name, args.n, z=z, rng=seed), dmax,
                                   rng=50 + seed)
                noise = np.random.default_rng(seed).normal(0.0, 0.5, chain.x0.shape)
                a = relax(chain, engine="reference")
                for b in (relax(chain, engine="openmm"),
                          relax(chain, engine="reference", x_init=chain.x0 + noise)):
                    assert a.converged and b.converged
                    rel = abs(a.energy - b.energy) / a.energy
                    same += rel < 1e-9
                    rmsd.append(kabsch_rmsd(a.x, b.x) / chain.spacing)
                    de.append(rel)
                    drg.append(abs(a.delta_rg2 - b.delta_rg2))
            print(f"{name:10s} z={z} dmax={dmax}: same {same}/{2 * args.seeds}, "
                  f"RMSD/a {min(rmsd):.2g}-{max(rmsd):.2g}, energies up to {max(de):.1e} "
                  f"apart, dRg2 up to {max(drg):.3f} apart", flush=True)


if __name__ == "__main__":
    main()
