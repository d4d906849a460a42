"""Benchmark the two costs of a large 2D/3D relaxation that do not depend on its path.

1. The L-BFGS preconditioner's solve (the springs' Laplacian, three columns), on one
   thread and on two (``openmm_chain._supernodal``): the fastest of ``--repeats`` solves
   each, and whether the two answers have the same bits.
2. The certificate of the relaxed state: with Newton's last factor (the engines' path,
   ``certify(..., solver=res.factor)``) and with its own factorisations only, timed on
   the same state, with the number of Cholesky factorisations each made.

One BLAS thread (as the engines use). Printed as a Markdown table.

Example:
  python scripts/bench_solve_cert.py --dim 2 3 --n 10000
  python scripts/bench_solve_cert.py --dim 3 --n 100000 --only solve
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def _solve_row(chain, repeats):
    from openmm_chain import _supernodal, engine_nd, factorize, minimize

    made = {}
    original = factorize.cholesky

    def keep(A, order=None, **options):
        made["f"] = original(A, order, **options)
        return made["f"]

    minimize.cholesky = keep
    try:
        engine_nd.spring_preconditioner(chain)
    finally:
        minimize.cholesky = original
    f = made["f"].packed
    b = np.random.default_rng(0).standard_normal((chain.n, chain.dim))
    times, answers = {}, {}
    for threads in ("1", "2"):
        os.environ["OPENMM_CHAIN_THREADS"] = threads
        answers[threads] = f.solve(b)
        best = np.inf
        for _ in range(repeats):
            t = time.perf_counter()
            f.solve(b)
            best = min(best, time.perf_counter() - t)
        times[threads] = best
    os.environ.pop("OPENMM_CHAIN_THREADS")
    parallel = f._split is not None and f.vals.size >= _supernodal.PARALLEL_VALUES
    return dict(values=f.vals.size, one_ms=1e3 * times["1"], two_ms=1e3 * times["2"],
                same_bits=bool(np.array_equal(answers["1"], answers["2"])),
                two_threads_used=parallel)


def _certificate_row(chain):
    """The engine's own minimisation and certificate (``minimize_certified``), its
    certificate timed, then the same state certified again without Newton's factor."""
    from openmm_chain import engine_nd
    from openmm_chain.potentials import NdEnergy

    certify_mod = sys.modules["openmm_chain.certify"]
    row = {}
    count = [0]
    original, certify = certify_mod.cholesky, engine_nd.certify

    def counting(A, order=None, **options):
        count[0] += 1
        return original(A, order, **options)

    def both(x, forces, H, **options):
        for name, solver in (("newton", options.pop("solver")), ("own", None)):
            count[0] = 0
            t = time.perf_counter()
            cert = certify(x, forces, H, solver=solver, **options)
            # summed over the certificates of a run (one more after each saddle escape)
            row[f"{name}_s"] = row.get(f"{name}_s", 0.0) + time.perf_counter() - t
            row[f"{name}_choleskys"] = row.get(f"{name}_choleskys", 0) + count[0]
            row[f"{name}_kind"] = f"{cert.kind} ({cert.zero_modes} floppy)"
            if name == "newton":
                kept = cert
        return kept

    certify_mod.cholesky, engine_nd.certify = counting, both
    try:
        t = time.perf_counter()
        res, _, _ = engine_nd.minimize_certified(chain, np.asarray(chain.x0, float),
                                                 NdEnergy(chain))
        total = time.perf_counter() - t
    finally:
        certify_mod.cholesky, engine_nd.certify = original, certify
    row.update(minimise_s=total - row["newton_s"] - row["own_s"], iterations=res.iterations)
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dim", type=int, nargs="+", default=[2, 3], choices=[2, 3])
    parser.add_argument("--n", type=int, nargs="+", default=[10000])
    parser.add_argument("--z", default="rigid", choices=["full", "rigid", "onset"])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--dmax", type=float, default=0.9)
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--only", choices=["solve", "certificate"])
    args = parser.parse_args(argv)

    from bench_nd import _chain
    from threadpoolctl import threadpool_limits

    print("| d | N | z | values in L | solve 1 thread ms | 2 threads ms | same bits "
          "| minimise s | certificate with Newton's factor s (Choleskys) | own s "
          "(Choleskys) | verdict |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    with threadpool_limits(limits=1, user_api="blas"):
        for dim in args.dim:
            for n in args.n:
                chain = _chain(dim, n, args.z, args.seed, args.dmax)
                s = _solve_row(chain, args.repeats) if args.only != "certificate" else {}
                c = _certificate_row(chain) if args.only != "solve" else {}
                cells = [dim, n, args.z]
                cells += ([s["values"], f"{s['one_ms']:.2f}",
                           f"{s['two_ms']:.2f}" + ("" if s["two_threads_used"] else
                                                   " (one thread: small)"),
                           s["same_bits"]] if s else ["", "", "", ""])
                cells += ([f"{c['minimise_s']:.1f}",
                           f"{c['newton_s']:.2f} ({c['newton_choleskys']})",
                           f"{c['own_s']:.2f} ({c['own_choleskys']})", c["newton_kind"]]
                          if c else ["", "", "", ""])
                print("| " + " | ".join(str(x) for x in cells) + " |", flush=True)


if __name__ == "__main__":
    main()
