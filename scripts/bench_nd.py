"""Benchmark the 2D/3D engines against what a user would write with SciPy.

Each (network, N, z, method, repeat) runs in a fresh child process (its peak resident
memory is its own); methods of one case are interleaved repeat by repeat, so the ratios
compare like with like on a noisy machine. Printed as a Markdown table (and written as
CSV with --csv).

Every child runs with one BLAS thread (OPENBLAS_NUM_THREADS=1 and friends): with the
default threads, SciPy's L-BFGS-B was ~10x slower per iteration on a loaded 2-core
machine, which would flatter the package's engines (they limit BLAS to one thread
themselves).

Methods:
  reference  relax(chain, engine="reference"): L-BFGS -> Newton -> certificate
  openmm     relax(chain, engine="openmm"): LocalEnergyMinimizer (CPU) -> polish -> certificate
  scipy      scipy.optimize.minimize(method="L-BFGS-B") on energy_and_forces_nd, then the
             package's Newton to the same force tolerance (not certified: its time is a
             lower bound of a certified run)

Example:
  python scripts/bench_nd.py --dim 2 --n 2000 --repeats 3
  python scripts/bench_nd.py --dim 2 3 --n 1000 10000 --z rigid onset
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import statistics
import subprocess
import sys
import time

METHODS = ("reference", "openmm", "scipy")
ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
#: Mean coordination of each case: full lattice, rigid (diluted, above 2d), near the
#: onset of contraction (2D z = 3.2, 3D z = 4.5: where relaxation is slowest).
Z = {2: {"full": None, "rigid": 5.0, "onset": 3.2}, 3: {"full": None, "rigid": 8.0,
                                                        "onset": 4.5}}


def _chain(dim, n, z, seed, dmax):
    from openmm_chain import make_chain, make_spatial_network

    name = "triangular" if dim == 2 else "fcc"
    g = make_spatial_network(name, n, z=Z[dim][z], rng=seed)
    return make_chain(g, dmax, rng=seed + 1000)


def _scipy(chain):
    """L-BFGS-B on the NumPy energy (the hand-over force of the package's engines),
    then Newton to 1e-9 gamma <degree>."""
    from scipy.optimize import minimize as scipy_minimize

    from openmm_chain.minimize import newton
    from openmm_chain.potentials import energy_and_forces_nd, hessian_nd

    tol = 1e-9 * chain.force_scale
    gtol = (1e6 if chain.dim == 2 else 1e3) * tol

    def fun(v):
        e, f = energy_and_forces_nd(chain, v.reshape(chain.x0.shape))
        return e, -f.ravel()

    res = scipy_minimize(fun, chain.x0.ravel(), jac=True, method="L-BFGS-B",
                         options={"maxiter": 10**6, "maxfun": 10**6, "gtol": gtol,
                                  "ftol": 0.0})
    pol = newton(res.x.reshape(chain.x0.shape), lambda x: energy_and_forces_nd(chain, x),
                 lambda x: hessian_nd(chain, x), tolerance=tol, max_step=chain.cutoff)
    return {"iterations": int(res.nit + pol.iterations), "energy": pol.energy,
            "converged": bool(pol.converged), "certified": None,
            "delta_rg2": None, "zero_modes": None}


def child(args):
    from openmm_chain import relax

    chain = _chain(args.dim, args.n, args.z, args.seed, args.dmax)
    t0 = time.perf_counter()
    if args.method == "scipy":
        out = _scipy(chain)
    else:
        st = relax(chain, engine=args.method)
        out = {"iterations": st.iterations, "energy": st.energy,
               "converged": bool(st.max_force <= st.force_tolerance),
               "certified": st.certificate.kind, "delta_rg2": st.delta_rg2,
               "zero_modes": st.zero_modes}
    out["time_s"] = time.perf_counter() - t0
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    out["m"] = chain.m
    out["z_reached"] = 2.0 * chain.m / chain.n
    print(json.dumps(out))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--dim", type=int, nargs="+", default=[2, 3], choices=[2, 3])
    p.add_argument("--n", type=int, nargs="+", default=[2000])
    p.add_argument("--z", nargs="+", default=["full"], choices=["full", "rigid", "onset"])
    p.add_argument("--dmax", type=float, default=0.9)
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--timeout", type=float, default=1800.0)
    p.add_argument("--csv")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--method", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        args.dim, args.n, args.z = args.dim[0], args.n[0], args.z[0]
        return child(args)
    rows = []
    for dim in args.dim:
        for n in args.n:
            for z in args.z:
                runs = {m: [] for m in args.methods}
                for rep in range(args.repeats):
                    for method in args.methods:
                        cmd = [sys.executable, __file__, "--child", "--dim", str(dim),
                               "--n", str(n), "--z", z, "--dmax", str(args.dmax),
                               "--seed", str(args.seed + rep), "--method", method]
                        try:
                            proc = subprocess.run(cmd, capture_output=True, text=True,
                                                  timeout=args.timeout, env=ENV)
                            out = json.loads(proc.stdout.strip().splitlines()[-1])
                        except (subprocess.TimeoutExpired, IndexError, ValueError):
                            out = {"time_s": float("nan"), "iterations": None,
                                   "converged": False, "certified": "failed",
                                   "peak_rss_mb": float("nan")}
                        runs[method].append(out)
                        print(f"# d={dim} N={n} z={z} {method} rep {rep}: "
                              f"{out['time_s']:.2f} s", file=sys.stderr, flush=True)
                base = {m: statistics.median(r["time_s"] for r in rs)
                        for m, rs in runs.items()}
                for method, rs in runs.items():
                    rows.append({
                        "dim": dim, "n": n, "z": z,
                        "z_reached": round(rs[0].get("z_reached", float("nan")), 2),
                        "method": method,
                        "time_s": round(base[method], 2),
                        "vs_scipy": (round(base["scipy"] / base[method], 2)
                                     if "scipy" in base and base[method] else None),
                        "iterations": statistics.median(
                            r["iterations"] for r in rs if r["iterations"] is not None)
                        if any(r["iterations"] is not None for r in rs) else None,
                        "peak_rss_mb": round(max(r["peak_rss_mb"] for r in rs), 1),
                        "certified": ",".join(sorted({str(r["certified"]) for r in rs})),
                        "converged": all(r["converged"] for r in rs),
                    })
    keys = list(rows[0])
    print("| " + " | ".join(keys) + " |")
    print("|" + "---|" * len(keys))
    for r in rows:
        print("| " + " | ".join(str(r[k]) for k in keys) + " |")
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=keys)
            w.writeheader()
            w.writerows(rows)


if __name__ == "__main__":
    sys.exit(main())
