"""Recompute stored study trials with this code and compare them bit for bit.

Seeded 2D/3D relaxations are reproducible run to run (one CPU thread, a deterministic
ordering and escape direction), so a stored 2D/3D trial recomputed with the code that
made it must give the same dRg^2 and iteration count exactly (minima there are not
unique: a last-bit difference can lead to another one). A 1D equilibrium is unique, so a
1D trial is held to the engines' 1e-12 agreement instead (a change of summation order in
a 1D engine moves its last bits). This draws trials from a study results file (at
random, seeded, or by key) and reruns them.

Bit for bit holds on the kind of machine that made the file. The last bits of a 2D/3D
relaxation depend on the processor: OpenBLAS picks its kernels for it (L-BFGS's dot
products, CHOLMOD's factorisations), numba compiles the preconditioner's solve for it,
and OpenMM's CPU platform vectorises for it. On another processor a trial whose minimum
is unique (a rigid network at small prestrain) agrees to round-off, and one at large
prestrain may end in another minimum of the same network. Each trial is therefore
reported as ``same`` (bit for bit; 1D: to 1e-12), ``round-off`` (dRg^2 within
:data:`ROUND_OFF`), ``other minimum`` or ``defect`` (a 1D trial beyond 1e-12, whose
equilibrium is unique, or a result that is not finite), with the mean change of dRg^2
over the 2D/3D trials drawn and its standard error (what an ensemble mean sees). The results file
records the machine of every run (``runs.machine``, from schema 3): the script says on
which machine the drawn trials were made, how this one differs, and, where it is the
same machine with the same libraries, that a trial not reproduced bit for bit is a
defect. The exit status is 1 where a trial is a defect (on the same machine and
libraries: every trial not ``same``), else 0.

Example:
  python scripts/recheck_study.py --sample 8 --max-n 1000
  python scripts/recheck_study.py --key "$KEY"   # a trial_key of the results file
"""

from __future__ import annotations

import argparse
import math
import random
import sqlite3
import sys
from pathlib import Path

#: What a recomputed 1D trial must agree to (its equilibrium is unique).
ONE_D_AGREEMENT = 1e-12
#: A 2D/3D trial whose dRg^2 moved by at most this ended in the same minimum (two
#: certified states of one minimum differ by ~1e-13; different minima of a network by
#: 1e-6 and more, as measured in the study's reruns).
ROUND_OFF = 1e-9


def verdict(dim: int, before: float, after: float, same_iterations: bool) -> str:
    """``"same"``, ``"round-off"``, ``"other minimum"`` or ``"defect"`` (module
    docstring)."""
    change = abs(after - before)
    if not math.isfinite(change):
        return "defect"
    if dim == 1:
        return "same" if change <= ONE_D_AGREEMENT else "defect"
    if after == before and same_iterations:
        return "same"
    return "round-off" if change <= ROUND_OFF else "other minimum"


def made_here(made_on, here) -> bool:
    """Whether every drawn trial was made on this machine with these libraries (each
    ``made_on`` entry a :func:`openmm_chain.provenance.machine` dict or None)."""
    from openmm_chain.provenance import differences

    return bool(made_on) and all(differences(m, here) == [] for m in made_on)


def machine_note(made_on, here) -> list:
    """Lines on where the drawn trials were made (``made_on``: one
    :func:`openmm_chain.provenance.machine` dict, or None where not recorded, per
    trial) against ``here``, and what that means for the verdicts."""
    import json

    from openmm_chain.provenance import describe, differences

    counts = {}
    for m in made_on:
        key = None if m is None else json.dumps(m, sort_keys=True)
        counts[key] = counts.get(key, 0) + 1
    lines = [f"made on: {describe(None if k is None else json.loads(k))} ({c} trials)"
             for k, c in sorted(counts.items(), key=lambda kc: (kc[0] is None, kc[0] or ""))]
    lines.append(f"here:    {describe(here)}")
    if made_here(made_on, here):
        lines.append("the same machine and libraries: every trial must come back 'same'; "
                     "one that does not is a defect")
    else:
        named = sorted({k for m in made_on for k in (differences(m, here) or [])})
        lines.append("made elsewhere or not recorded" + (f" (differs in: {', '.join(named)})"
                                                         if named else "")
                     + ": 'round-off' and 'other minimum' are expected for 2D/3D trials; "
                     "the mean change is what must be consistent with zero")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--results", default=str(Path("results") / "study" / "study.sqlite"))
    p.add_argument("--sample", type=int, default=0, help="trials drawn at random")
    p.add_argument("--max-n", type=int, default=1000, help="largest N drawn")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--key", action="append", default=[], help="a trial key (repeatable)")
    args = p.parse_args(argv)
    from openmm_chain import study
    from openmm_chain.provenance import machine
    from openmm_chain.stats import Summary
    from openmm_chain.store import ResultsFileError, ResultsStore

    path = Path(args.results)
    if not path.is_file():
        raise SystemExit(f"--results: expected an existing results file, found {path}")
    if not args.sample and not args.key:
        raise SystemExit("--sample/--key: expected at least one trial to recompute "
                         "(--sample N or --key KEY), found none")
    try:
        with ResultsStore(path, readonly=True) as results:
            machines = {r["run_id"]: r["machine"] for r in results.runs()}
    except ResultsFileError as exc:
        raise SystemExit(f"--results: {exc}") from None
    con = sqlite3.connect(f"file:{path}?mode=ro&immutable=1", uri=True)
    # a trial is a (trial_key, engine) row: a file may hold one key for two engines
    stored = {(k, engine): (d, it, n, run) for k, engine, d, it, n, run in con.execute(
        "SELECT trial_key, engine, delta_rg2, iterations, n, run_id FROM trials")}
    unknown = sorted(set(args.key) - {k for k, _ in stored})
    if unknown:
        raise SystemExit(f"--key: expected keys of stored trials, found {unknown}")
    keys = sorted(t for t in stored if t[0] in set(args.key))
    if args.sample:
        pool = sorted(t for t, v in stored.items() if v[2] <= args.max_n and t not in keys)
        keys += random.Random(args.seed).sample(pool, min(args.sample, len(pool)))
    if not keys:
        raise SystemExit(f"--sample/--max-n: expected trials of at most {args.max_n} "
                         f"nodes to draw from, found none")
    made_on, here = [machines.get(stored[t][3]) for t in keys], machine()
    for line in machine_note(made_on, here):
        print(line, flush=True)
    same_machine = made_here(made_on, here)
    todo, counts, changes = {t: stored[t] for t in keys}, {}, []
    for part in study.PARTS:
        for sweep in study.study_sweeps(part):
            for engine in sorted({e for _, e in todo}):
                for trial in sweep.trials(study.ROOT_SEED, engine):
                    if (trial.key, engine) not in todo:
                        continue
                    d0, it0, _, _ = todo.pop((trial.key, engine))
                    r = study.run_study_trial(trial)
                    kind = verdict(trial.point.dim, d0, r.delta_rg2, r.iterations == it0)
                    counts[kind] = counts.get(kind, 0) + 1
                    if trial.point.dim > 1:
                        changes.append(r.delta_rg2 - d0)
                    print(f"{kind:13s}  {trial.key} ({engine})  stored {d0!r} ({it0} it)  now "
                          f"{r.delta_rg2!r} ({r.iterations} it)  |diff| "
                          f"{abs(r.delta_rg2 - d0):.1e}", flush=True)
    for key, engine in sorted(todo):  # no sweep of this study makes it: not recomputed
        counts["defect"] = counts.get("defect", 0) + 1
        print(f"{'defect':13s}  {key} ({engine})  not a trial of this code's study "
              f"(study.study_sweeps): not recomputed", flush=True)
    same = counts.get("same", 0)
    print(f"{same} of {len(keys)} reproduced (2D/3D bit for bit, 1D to {ONE_D_AGREEMENT:g}); "
          f"round-off (<= {ROUND_OFF:g}): {counts.get('round-off', 0)}, other minimum: "
          f"{counts.get('other minimum', 0)}, defect: {counts.get('defect', 0)}")
    if len(changes) > 1:
        c = Summary.of([{"delta_rg2": v, "converged": True} for v in changes])
        print(f"2D/3D: mean change of dRg^2 {c.mean:+.2e} +- {c.se:.2e} (SE, {c.count} "
              f"trials)")
    defects = len(keys) - same if same_machine else counts.get("defect", 0)
    return 1 if defects else 0


if __name__ == "__main__":
    sys.exit(main())
