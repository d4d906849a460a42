#!/usr/bin/env python
"""Compare two results files trial by trial (same trials, e.g. one per engine).

Prints the number of common trials, how many of them were left out because they did not
converge in one file or both (their dRg^2 may be NaN or meaningless), and the largest
|dRg^2 difference| over the trials converged in both, overall and per network. Example:

    python scripts/compare_engines.py results/results.sqlite results/openmm/results.sqlite

Exit status 0 on success, 1 if no trial converged in both files, 2 for a missing or
unreadable file.
"""
import argparse
import math
import os
import sqlite3
import sys
from urllib.parse import quote

import numpy as np


def load(path):
    """``{(point_key, replicate): (network, delta_rg2, converged)}`` of one results file."""
    # immutable: read without creating -wal/-shm files beside a committed results file
    uri = f"file:{quote(os.path.abspath(path))}?mode=ro&immutable=1"
    con = sqlite3.connect(uri, uri=True)
    try:
        rows = con.execute(
            "select point_key, replicate, network, delta_rg2, converged from trials")
        return {(p, r): (net, d, c) for p, r, net, d, c in rows}
    finally:
        con.close()


def _usable(entry) -> bool:
    _, d, converged = entry
    return bool(converged) and d is not None and math.isfinite(d)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("first", help="results file (SQLite)")
    parser.add_argument("second", help="results file (SQLite)")
    args = parser.parse_args(argv)
    for name in ("first", "second"):
        path = getattr(args, name)
        if not os.path.isfile(path):
            found = "a folder" if os.path.isdir(path) else "nothing"
            parser.error(f"{name}: expected an existing results file, found {found} at "
                         f"{path!r}")
    data = {}
    for name in ("first", "second"):
        path = getattr(args, name)
        try:
            data[name] = load(path)
        except sqlite3.Error as exc:
            parser.error(f"{name}: expected an openmm_chain results file (SQLite with a "
                         f"trials table), found {path!r}: {exc}")
    a, b = data["first"], data["second"]
    common = sorted(set(a) & set(b))
    if not common:
        print("no common trials")
        return 1
    used = [k for k in common if _usable(a[k]) and _usable(b[k])]
    excluded = len(common) - len(used)
    print(f"common trials      {len(common)} ({len(used)} converged in both, "
          f"{excluded} excluded: not converged in one file or both)")
    if not used:
        print("no trial converged in both files: nothing to compare")
        return 1
    diff = np.array([abs(a[k][1] - b[k][1]) for k in used])
    print(f"max |dRg2 diff|    {diff.max():.3e}")
    print(f"median |dRg2 diff| {np.median(diff):.3e}")
    for net in sorted({a[k][0] for k in used}):
        d = np.array([abs(a[k][1] - b[k][1]) for k in used if a[k][0] == net])
        print(f"  {net:<20} {d.size:5d} trials  max {d.max():.3e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
