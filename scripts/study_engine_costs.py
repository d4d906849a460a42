#!/usr/bin/env python
"""Per-trial cost of the two 2D/3D engines on the study's kinds of networks.

Each case is one seeded network and prestrain (``openmm_chain.study.StudyPoint``),
relaxed by the reference engine and then by the OpenMM engine in the same process, one
after the other (interleaved, so that both sides see the same machine load). Prints the
wall time, whether the state is a certified minimum, and dRg^2 of each; then the sums.
Measures, asserts nothing. Example (about 4 minutes on 2 busy cores):

    OMP_NUM_THREADS=1 python scripts/study_engine_costs.py
"""
import time

from openmm_chain.relax import relax
from openmm_chain.study import StudyPoint, StudySweep

CASES = [("triangular", 500, 3.0, 0.9), ("triangular", 500, 4.0, 0.9),
         ("triangular", 500, None, 0.9), ("triangular", 2000, 4.0, 0.9),
         ("fcc", 500, 4.0, 0.9), ("fcc", 500, 6.0, 0.9), ("fcc", 500, None, 0.5),
         ("triangular", 500, 3.0, 0.2), ("fcc", 2000, 6.0, 0.9)]


def main():
    total = {"reference": 0.0, "openmm": 0.0}
    for name, n, z, dmax in CASES:
        point = StudyPoint.make(name, n, dmax, z=z)
        chain = StudySweep("cost", "cost", ((point, 1),)).trials(1, "openmm")[0].build_chain()
        for engine in ("reference", "openmm"):
            t0 = time.perf_counter()
            state = relax(chain, engine=engine)
            dt = time.perf_counter() - t0
            total[engine] += dt
            print(f"{name:<10} N={n:<5} z={'full' if z is None else z:<4} dmax={dmax:<4} "
                  f"{engine:<9} {dt:7.2f} s  certified={state.converged}  "
                  f"dRg2={state.delta_rg2:.4f}", flush=True)
    print(f"sum: reference {total['reference']:.1f} s, openmm {total['openmm']:.1f} s, "
          f"ratio reference/openmm {total['reference'] / total['openmm']:.2f}")


if __name__ == "__main__":
    main()
