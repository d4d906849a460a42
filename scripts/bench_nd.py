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
             (both package engines: the child's record, printed on stderr, gives
             stages_s, the seconds in L-BFGS, Newton and the certificate)
  openmm     relax(chain, engine="openmm"): LocalEnergyMinimizer (CPU) -> polish -> certificate
             (both: numba is imported before the clock starts, as OpenMM is; loading its
             compiled loops from the cache, ~0.3 s, is timed)
  scipy      scipy.optimize.minimize(method="L-BFGS-B") on energy_and_forces_nd, then the
             package's Newton to the same force tolerance, factorising with SciPy's
             SuperLU (--polish-factor superlu, the default: what a user with SciPy
             would write) or with the package's CHOLMOD Cholesky (--polish-factor
             cholmod); not certified: its time is a lower bound of a certified run
  jaxmd      jax_md.minimize.fire_descent on the same energy written in JAX (float64, a
             jax_md.partition cell list for the repulsion), to the same hand-over force,
             then the same Newton (not certified). Optional: left out, with a note, where
             jax-md is not installed (pip install jax-md, or the package's bench extra).
             time_s is the first run in a fresh process (jit compiling included);
             compile_s the part of it jax spent lowering and compiling (XLA); warm_s the
             same run again in the same process, everything compiled (the steady state).
             Not converged where FIRE did not reach the hand-over force in
             FIRE_MAX_STEPS steps.

Example:
  python scripts/bench_nd.py --dim 2 --n 2000 --repeats 3
  python scripts/bench_nd.py --dim 2 3 --n 1000 10000 --z rigid onset
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import importlib.util
import json
import os
import resource
import statistics
import subprocess
import sys
import time
import types

METHODS = ("reference", "openmm", "scipy", "jaxmd")
#: One thread everywhere, XLA's CPU backend included (its Eigen pool), and jax on the CPU.
ENV = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
           XLA_FLAGS="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1",
           JAX_PLATFORMS="cpu")
#: Mean coordination of each case: full lattice, rigid (diluted, above 2d), near the
#: onset of contraction (2D z = 3.2, 3D z = 4.5: where relaxation is slowest).
Z = {2: {"full": None, "rigid": 5.0, "onset": 3.2}, 3: {"full": None, "rigid": 8.0,
                                                        "onset": 4.5}}


#: The stages of a package engine's run that a child times (module, function), summed
#: over their calls and printed in its record as ``stages_s``: L-BFGS, Newton, and the
#: certificate (with the factorisation of its own that it makes).
STAGES = (("openmm_chain.minimize", "lbfgs"), ("openmm_chain.minimize", "newton"),
          ("openmm_chain.engine_nd", "certify"))


@contextlib.contextmanager
def timed_stages():
    """Inside: each of :data:`STAGES` replaced by itself timed; yields the seconds spent
    in each (a dict, filled as they run). The originals are put back on the way out."""
    spent = {}
    saved = []

    def timed(f, name):
        def run(*args, **kwargs):
            t = time.perf_counter()
            try:
                return f(*args, **kwargs)
            finally:
                spent[name] = spent.get(name, 0.0) + time.perf_counter() - t
        return run

    try:
        for module_name, name in STAGES:
            module = importlib.import_module(module_name)
            original = getattr(module, name)
            saved.append((module, name, original))
            setattr(module, name, timed(original, name))
        yield spent
    finally:
        for module, name, original in saved:
            setattr(module, name, original)


def _chain(dim, n, z, seed, dmax):
    from openmm_chain import make_chain, make_spatial_network

    name = "triangular" if dim == 2 else "fcc"
    g = make_spatial_network(name, n, z=Z[dim][z], rng=seed)
    return make_chain(g, dmax, rng=seed + 1000)


def _hand_over(chain):
    """Force (kJ/mol/nm) at which a first-order minimiser hands over to Newton: the
    package engines' hand-over, 1e-3 gamma <degree> in 2D and 1e-6 in 3D."""
    return (1e6 if chain.dim == 2 else 1e3) * _tolerance(chain)


def _tolerance(chain):
    """Final force tolerance (kJ/mol/nm), the engines': 1e-9 gamma <degree>."""
    return 1e-9 * chain.force_scale


#: How the SciPy and jax-md recipes' Newton polish factorises: "superlu" (SciPy alone,
#: what a user with SciPy would write: SuperLU's LDL^T, positive pivots) or "cholmod"
#: (the package's own Newton, CHOLMOD's Cholesky through cvxopt: a lower bound).
POLISH_FACTORS = ("superlu", "cholmod")


def _polish(chain, x, iterations, factor="superlu"):
    """The package's Newton from ``x`` to :func:`_tolerance`, factorising by ``factor``
    (:data:`POLISH_FACTORS`); ``iterations`` are those of the minimiser before it (added
    to Newton's)."""
    from openmm_chain.factorize import cholesky, positive_ldl
    from openmm_chain.minimize import newton
    from openmm_chain.potentials import energy_and_forces_nd, hessian_nd

    t0 = time.perf_counter()
    pol = newton(x, lambda x: energy_and_forces_nd(chain, x),
                 lambda x: hessian_nd(chain, x), tolerance=_tolerance(chain),
                 max_step=chain.cutoff,
                 factor=cholesky if factor == "cholmod" else positive_ldl)
    return {"iterations": int(iterations + pol.iterations), "energy": pol.energy,
            "converged": bool(pol.converged), "certified": None,
            "delta_rg2": None, "zero_modes": None, "newton_iterations": pol.iterations,
            "newton_s": time.perf_counter() - t0}


def _scipy(chain, factor="superlu"):
    """L-BFGS-B on the NumPy energy down to the hand-over force, then Newton."""
    from scipy.optimize import minimize as scipy_minimize

    from openmm_chain.potentials import energy_and_forces_nd

    def fun(v):
        e, f = energy_and_forces_nd(chain, v.reshape(chain.x0.shape))
        return e, -f.ravel()

    res = scipy_minimize(fun, chain.x0.ravel(), jac=True, method="L-BFGS-B",
                         options={"maxiter": 10**6, "maxfun": 10**6,
                                  "gtol": _hand_over(chain), "ftol": 0.0})
    return _polish(chain, res.x.reshape(chain.x0.shape), res.nit, factor)


#: jax-md FIRE (the jaxmd method), in the package's units (nm, ps, kJ/mol, unit masses).
#: Time steps are set by the stiffest curvature FIRE meets: springs are soft (k = gamma/l,
#: 0.1-1 kJ/mol/nm^2 for spacing 10 nm, gamma 1, rest lengths 1-19 nm), but a contact at
#: the 0.3-0.5 nm gaps of a jammed pair has U'' = 3 eps / r^4 ~ 1e2-4e2 kJ/mol/nm^2,
#: stable for velocity Verlet only below dt = 2 / sqrt(U'') ~ 0.1-0.2 ps. FIRE halves dt on
#: every uphill step and grows it by 1.1 per downhill step up to FIRE_DT_MAX.
FIRE_DT_START = 0.1
FIRE_DT_MAX = 0.4
#: FIRE steps at most: a run that has not reached the hand-over force by then stops and
#: is reported as not converged.
FIRE_MAX_STEPS = 100_000
#: Neighbour-list skin (nm): pairs are listed out to cutoff + skin, and the list is rebuilt
#: once a mass has moved half the skin since the last build.
JAX_SKIN = 2.0


def jax_model(chain):
    """The chain's energy as a JAX function (float64) with a jax-md neighbour list.

    The same law as :func:`openmm_chain.potentials.energy_and_forces_nd`: springs
    ``gamma / (2 l) (r - l)^2`` on the links, and the shifted-force repulsion
    ``eps (1/(2 r^2) - 1/(2 rc^2) + (r - rc)/rc^3)`` on every pair (linked or not) closer
    than ``rc = chain.cutoff``, found by a ``jax_md.partition`` cell list.

    Returns ``(energy_fn, neighbor_fn, offset)``: ``energy_fn(x, neighbor)`` in kJ/mol at
    positions ``x`` (n, d) in nm, ``neighbor_fn`` the ``NeighborListFns`` whose lists it
    takes, and ``offset`` (d,) nm, to add to the chain's positions before use (it puts
    them inside the cell list's box; the energy does not depend on a translation).
    """
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp
    from jax_md import partition, space

    from openmm_chain.potentials import spring_energy

    n = chain.n
    i, j = jnp.asarray(chain.edges[:, 0]), jnp.asarray(chain.edges[:, 1])
    rest = jnp.asarray(chain.rest_length)
    gamma, eps, rc = chain.gamma, chain.eps, chain.cutoff

    def energy_fn(x, neighbor):
        sep = x[j] - x[i]
        r = jnp.sqrt(jnp.sum(sep * sep, axis=1))
        energy = jnp.sum(spring_energy(r, rest, gamma))  # plain arithmetic: traces
        # OrderedSparse: each pair once, unused slots hold the index n
        pi, pj = neighbor.idx
        psep = x[jnp.minimum(pj, n - 1)] - x[jnp.minimum(pi, n - 1)]
        r2 = jnp.sum(psep * psep, axis=1)
        close = (pi < n) & (r2 < rc * rc)
        # r = rc where a pair is out of range: there the law and its derivative are 0,
        # so the masked branch passes no NaN into the gradient
        r = jnp.sqrt(jnp.where(close, r2, rc * rc))
        # potentials.repulsion_energy's law (that one converts to NumPy, so no tracing)
        u = eps * (0.5 / r**2 - 0.5 / rc**2 + (r - rc) / rc**3)
        return energy + jnp.sum(jnp.where(close, u, 0.0))

    lo, hi = chain.x0.min(axis=0), chain.x0.max(axis=0)
    margin = rc + JAX_SKIN
    displacement, _ = space.free()
    neighbor_fn = partition.neighbor_list(
        displacement, jnp.asarray(hi - lo + 2 * margin), rc, dr_threshold=JAX_SKIN,
        format=partition.OrderedSparse)
    return energy_fn, neighbor_fn, margin - lo


def _fire(chain):
    """What :func:`_jaxmd` compiles, built once per chain, so that a second run in the
    same process finds every function compiled (the steady state)."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax_md import minimize, space

    energy_fn, neighbor_fn, offset = jax_model(chain)
    _, shift = space.free()
    init_fn, apply_fn = minimize.fire_descent(energy_fn, shift, dt_start=FIRE_DT_START,
                                              dt_max=FIRE_DT_MAX)
    hand_over = _hand_over(chain)

    def run(state, nbrs, limit):
        """FIRE steps until max |F| <= hand_over, ``limit`` steps, or a neighbour list
        overflow (then the last step, taken with an incomplete list, is undone)."""
        def cond(c):
            _, state, nbrs, it = c
            return ((it < limit) & (jnp.max(jnp.abs(state.force)) > hand_over)
                    & (nbrs.did_buffer_overflow == 0))

        def body(c):
            _, state, nbrs, it = c
            nbrs = nbrs.update(state.position)
            return state, apply_fn(state, neighbor=nbrs), nbrs, it + 1

        prev, state, nbrs, it = jax.lax.while_loop(cond, body, (state, state, nbrs, 0))
        bad = nbrs.did_buffer_overflow != 0  # a bit mask (uint8), not a bool
        return (jax.tree_util.tree_map(lambda a, b: jnp.where(bad, a, b), prev, state),
                bad, it - bad)

    # room for twice as many contacts as links (slots per mass) before the first
    # reallocation: each one recompiles the loop for the new capacity
    room = 2 * -(-chain.m // chain.n) + 1
    lists = []

    def allocate(x):
        """A neighbour list at ``x``; the one allocated before at exactly ``x`` if any:
        a new list carries new functions, and the loop would compile again for it."""
        key = np.asarray(x)  # compared on the host: an eager jax op would compile
        for x_old, nbrs in lists:
            if np.array_equal(x_old, key):
                return nbrs
        nbrs = neighbor_fn.allocate(x, extra_capacity=room)
        lists.append((key, nbrs))
        return nbrs

    return types.SimpleNamespace(energy_fn=energy_fn, allocate=allocate, offset=offset,
                                 init_fn=init_fn, loop=jax.jit(run))


def _jaxmd(chain, fire=None, factor="superlu"):
    """jax-md FIRE on :func:`jax_model` down to the hand-over force, then Newton.
    ``fire``: a :func:`_fire` of this chain to reuse (built here if not given)."""
    import jax.numpy as jnp
    import numpy as np

    from openmm_chain.potentials import energy_and_forces_nd

    fire = _fire(chain) if fire is None else fire
    x = jnp.asarray(chain.x0 + fire.offset)
    nbrs = fire.allocate(x)
    state = fire.init_fn(x, neighbor=nbrs)
    steps, reallocations = 0, 0
    while True:
        state, overflow, it = fire.loop(state, nbrs, FIRE_MAX_STEPS - steps)
        steps += int(it)
        if not bool(overflow):
            break
        nbrs = fire.allocate(state.position)
        reallocations += 1
    fmax = float(jnp.max(jnp.abs(state.force)))
    out = {"fire_steps": steps, "reallocations": reallocations}
    if not fmax <= _hand_over(chain):  # the step cap, or NaN
        return dict(out, iterations=steps,
                    energy=float(fire.energy_fn(state.position, nbrs)),
                    converged=False, certified=None, delta_rg2=None, zero_modes=None)
    x = np.asarray(state.position) - fire.offset
    # the hand-over force by the package's own evaluation (the polish starts from it)
    out["hand_over_force"] = float(np.max(np.abs(energy_and_forces_nd(chain, x)[1])))
    return dict(out, **_polish(chain, x, steps, factor))


class _CompileTimer:
    """Seconds jax spends lowering and compiling (XLA) while it is registered: the first
    call of each jitted shape, as against the steady state."""

    EVENTS = ("/jax/core/compile/jaxpr_to_mlir_module_duration",
              "/jax/core/compile/backend_compile_duration")

    def __init__(self):
        import jax

        self.seconds = 0.0
        jax.monitoring.register_event_duration_secs_listener(self)

    def __call__(self, event, duration_secs, **kwargs):
        if event in self.EVENTS:
            self.seconds += duration_secs


def child(args):
    from openmm_chain import relax

    chain = _chain(args.dim, args.n, args.z, args.seed, args.dmax)
    if args.method == "jaxmd":
        import jax_md  # noqa: F401  (importing takes seconds; not the method's time)

        timer = _CompileTimer()
    else:
        # numba, which the package imports at the first 2D/3D evaluation (~0.3 s once
        # per process, like importing OpenMM; loading the compiled loops stays timed)
        import openmm_chain._loops  # noqa: F401
    t0 = time.perf_counter()
    if args.method == "scipy":
        out = _scipy(chain, args.polish_factor)
    elif args.method == "jaxmd":
        fire = _fire(chain)
        out = _jaxmd(chain, fire, args.polish_factor)
    else:
        with timed_stages() as stages:
            st = relax(chain, engine=args.method)
        out = {"iterations": st.iterations, "energy": st.energy,
               "stages_s": {k: round(v, 3) for k, v in stages.items()},
               "converged": bool(st.max_force <= st.force_tolerance),
               "certified": st.certificate.kind, "delta_rg2": st.delta_rg2,
               "zero_modes": st.zero_modes}
    out["time_s"] = time.perf_counter() - t0
    if args.method == "jaxmd":
        out["compile_s"] = timer.seconds
        # the same run again, everything compiled: the steady state
        t0 = time.perf_counter()
        again = _jaxmd(chain, fire, args.polish_factor)
        out["warm_s"] = time.perf_counter() - t0
        out["warm_same_steps"] = again["fire_steps"] == out["fire_steps"]
        out["warm_compile_s"] = timer.seconds - out["compile_s"]  # 0 if all was reused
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
    p.add_argument("--polish-factor", default="superlu", choices=POLISH_FACTORS,
                   help="how the scipy and jaxmd methods' Newton polish factorises: "
                        "superlu (SciPy alone, default) or cholmod (the package's)")
    p.add_argument("--csv")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--method", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        args.dim, args.n, args.z = args.dim[0], args.n[0], args.z[0]
        return child(args)
    if "jaxmd" in args.methods and importlib.util.find_spec("jax_md") is None:
        print("# jaxmd left out: jax-md is not installed (pip install jax-md)",
              file=sys.stderr)
        args.methods = [m for m in args.methods if m != "jaxmd"]
    rows = []
    for dim in args.dim:
        for n in args.n:
            for z in args.z:
                runs = {m: [] for m in args.methods}
                for rep in range(args.repeats):
                    for method in args.methods:
                        cmd = [sys.executable, __file__, "--child", "--dim", str(dim),
                               "--n", str(n), "--z", z, "--dmax", str(args.dmax),
                               "--seed", str(args.seed + rep), "--method", method,
                               "--polish-factor", args.polish_factor]
                        proc = None
                        try:
                            proc = subprocess.run(cmd, capture_output=True, text=True,
                                                  timeout=args.timeout, env=ENV)
                            out = json.loads(proc.stdout.strip().splitlines()[-1])
                        except (subprocess.TimeoutExpired, IndexError, ValueError):
                            if proc is not None and proc.returncode:  # say why it failed
                                print("# " + proc.stderr.strip()[-2000:], file=sys.stderr)
                            out = {"time_s": float("nan"), "iterations": None,
                                   "converged": False, "certified": "failed",
                                   "peak_rss_mb": float("nan")}
                        runs[method].append(out)
                        # the child's whole record (e.g. jaxmd's FIRE steps and reallocations)
                        print(f"# d={dim} N={n} z={z} {method} rep {rep}: "
                              f"{out['time_s']:.2f} s {json.dumps(out)}", file=sys.stderr,
                              flush=True)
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
                        "compile_s": (round(statistics.median(r["compile_s"] for r in rs), 2)
                                      if all("compile_s" in r for r in rs) else None),
                        "warm_s": (round(statistics.median(r["warm_s"] for r in rs), 2)
                                   if all("warm_s" in r for r in rs) else None),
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
