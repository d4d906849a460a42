#!/usr/bin/env python
"""Benchmark both engines: the same as ``openmm-chain bench``.

Example: python scripts/bench.py --networks ws-p0.7 --sizes 500 2000 4000 --csv docs/bench.csv
"""
import sys

from openmm_chain.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
