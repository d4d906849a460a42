"""Time two source trees of the package against each other, interleaved in one run.

    python scripts/bench_interleaved.py OLD_TREE NEW_TREE [--networks ws-p0.7 sf-2.5]
        [--sizes 2000 20000] [--engines reference openmm] [--rounds 2] [--repeats 1]

Each case (network, N, engine) is run by ``openmm_chain.bench.run_case`` of each tree in
a fresh child process with that tree on PYTHONPATH, alternating old, new, old, new ...
(``--rounds`` times), so both see the same load of a shared machine. Prints, per case,
the median time of each tree, new/old, and the OpenMM/reference ratio of each tree.
Only measures; asserts nothing.
"""

import argparse
import json
import os
import statistics
import subprocess
import sys


def run(tree, network, n, engine, repeats, seed):
    code = ("import json, sys; from openmm_chain.bench import run_case; "
            "print(json.dumps(run_case(**json.loads(sys.argv[1]))))")
    arg = json.dumps({"network": network, "n": n, "engine": engine, "repeats": repeats,
                      "seed": seed})
    env = dict(os.environ, PYTHONPATH=os.path.abspath(tree))
    out = subprocess.run([sys.executable, "-c", code, arg], capture_output=True, text=True,
                         env=env, check=True, cwd=os.path.abspath(tree))
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("--networks", nargs="+", default=["ws-p0.7", "sf-2.5", "eh-3-0.2"])
    p.add_argument("--sizes", type=int, nargs="+", default=[2000, 4000, 20000])
    p.add_argument("--engines", nargs="+", default=["reference", "openmm"])
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--repeats", type=int, default=1, help="seeds per child (run_case)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    print(f"{'network':>9} {'N':>7} {'engine':>9} {'old s':>8} {'new s':>8} {'new/old':>8} "
          f"{'conv':>5}", flush=True)
    table = {}
    for network in args.networks:
        for n in args.sizes:
            for engine in args.engines:
                times = {"old": [], "new": []}
                conv = True
                for _ in range(args.rounds):
                    for tag in ("old", "new"):
                        row = run(getattr(args, tag), network, n, engine, args.repeats,
                                  args.seed)
                        times[tag].append(row["time_s"])
                        conv &= row["converged"]
                old, new = statistics.median(times["old"]), statistics.median(times["new"])
                table[network, n, engine] = old, new
                print(f"{network:>9} {n:>7} {engine:>9} {old:>8.3f} {new:>8.3f} "
                      f"{new / old:>8.2f} {str(conv):>5}", flush=True)
    if {"openmm", "reference"} <= set(args.engines):
        print(f"\n{'network':>9} {'N':>7} {'omm/ref old':>12} {'omm/ref new':>12}")
        for network in args.networks:
            for n in args.sizes:
                o_old, o_new = table[network, n, "openmm"]
                r_old, r_new = table[network, n, "reference"]
                print(f"{network:>9} {n:>7} {o_old / r_old:>12.2f} {o_new / r_new:>12.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
