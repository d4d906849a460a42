#!/usr/bin/env python
"""Compare two results files trial by trial (same trials, e.g. one per engine).

Prints the number of common trials and the largest |dRg^2 difference|, overall and per
network. Example:

    python scripts/compare_engines.py results/results.sqlite results/openmm/results.sqlite
"""
import argparse
import sqlite3
import sys

import numpy as np


def load(path):
    # immutable: read without creating -wal/-shm files beside a committed results file
    con = sqlite3.connect(f"file:{path}?mode=ro&immutable=1", uri=True)
    rows = con.execute("select point_key, replicate, network, delta_rg2, converged from trials")
    return {(p, r): (net, d, c) for p, r, net, d, c in rows}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first")
    parser.add_argument("second")
    args = parser.parse_args(argv)
    a, b = load(args.first), load(args.second)
    common = sorted(set(a) & set(b))
    if not common:
        print("no common trials")
        return 1
    diff = np.array([abs(a[k][1] - b[k][1]) for k in common])
    both = sum(1 for k in common if a[k][2] and b[k][2])
    print(f"common trials      {len(common)} ({both} converged in both)")
    print(f"max |dRg2 diff|    {diff.max():.3e}")
    print(f"median |dRg2 diff| {np.median(diff):.3e}")
    for net in sorted({a[k][0] for k in common}):
        d = np.array([abs(a[k][1] - b[k][1]) for k in common if a[k][0] == net])
        print(f"  {net:<20} {d.size:5d} trials  max {d.max():.3e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
