#!/usr/bin/env python
"""Reproduce the paper's figures and claims report: a thin wrapper around
``openmm-chain reproduce`` (same options), e.g.::

    python scripts/reproduce_paper.py --engine reference --out results/
"""

import sys

from openmm_chain.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", *sys.argv[1:]]))
