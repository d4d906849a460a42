"""scripts/bench_nd.py: its jax-md model is the package's energy (skipped without jax-md);
scripts/bench_solve_cert.py runs and reports what it measured."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from openmm_chain import make_chain, make_spatial_network
from openmm_chain.potentials import energy_and_forces_nd, pairs_within_nd

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench_nd.py"


def _bench_nd():
    spec = importlib.util.spec_from_file_location("bench_nd", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("dim, network, z", [(2, "triangular", 3.5), (3, "fcc", 5.0)])
def test_jax_model_equals_numpy_energy_with_contacts(dim, network, z):
    pytest.importorskip("jax_md")
    import jax

    bench = _bench_nd()
    chain = make_chain(make_spatial_network(network, 40, z=z, rng=3), 0.9, rng=4)
    energy_fn, neighbor_fn, offset = bench.jax_model(chain)
    # squeeze the lattice (spacing 10 nm -> 4.5 nm, about the 5 nm cutoff) and jitter it:
    # (a diluted lattice) linked pairs and unlinked ones are in contact, at uneven distances
    rng = np.random.default_rng(5)
    x = 0.45 * chain.x0 + rng.normal(scale=0.5, size=chain.x0.shape)
    linked = {tuple(e) for e in np.sort(chain.edges, axis=1)}
    contacts = set(zip(*np.sort(pairs_within_nd(x, chain.cutoff), axis=0)))
    assert len(contacts & linked) >= 10 and len(contacts - linked) >= 10
    e_np, f_np = energy_and_forces_nd(chain, x)
    xj = jax.numpy.asarray(x + offset)
    nbrs = neighbor_fn.allocate(xj)
    e_jax, grad = jax.value_and_grad(energy_fn)(xj, nbrs)
    assert abs(float(e_jax) - e_np) <= 1e-10 * abs(e_np)
    assert np.max(np.abs(-np.asarray(grad) - f_np)) <= 1e-10 * np.max(np.abs(f_np))


@pytest.mark.slow  # ~10 s of jit compiling
def test_jaxmd_method_converges_and_a_capped_run_says_it_did_not(monkeypatch):
    pytest.importorskip("jax_md")
    bench = _bench_nd()
    chain = make_chain(make_spatial_network("triangular", 20, rng=3), 0.9, rng=4)
    out = bench._jaxmd(chain)
    assert out["converged"] and out["hand_over_force"] <= bench._hand_over(chain)
    assert out["iterations"] > out["fire_steps"] > 0  # FIRE, then Newton
    monkeypatch.setattr(bench, "FIRE_MAX_STEPS", 3)
    out = bench._jaxmd(chain)
    assert not out["converged"] and out["fire_steps"] == 3


def test_the_solve_and_certificate_benchmark_reports_same_bits_and_a_minimum(capsys,
                                                                            monkeypatch):
    """scripts/bench_solve_cert.py on a small 3D ball, its two-thread solve forced (the
    ball's factor is below the size where the solve uses two threads): one row, the same
    bits on one thread and two, and a minimum certified both ways."""
    import sys

    from openmm_chain import _supernodal

    monkeypatch.setattr(_supernodal, "PARALLEL_VALUES", 0)
    monkeypatch.syspath_prepend(str(SCRIPT.parent))
    spec = importlib.util.spec_from_file_location(
        "bench_solve_cert", SCRIPT.parent / "bench_solve_cert.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    monkeypatch.delenv("OPENMM_CHAIN_THREADS", raising=False)
    module.main(["--dim", "3", "--n", "400", "--repeats", "2"])
    assert "OPENMM_CHAIN_THREADS" not in __import__("os").environ
    rows = [line for line in capsys.readouterr().out.splitlines()
            if line.startswith("| 3 ")]
    assert len(rows) == 1
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    assert cells[6] == "True" and "(one thread" not in cells[5]
    assert cells[-1].startswith("minimum")
    assert cells[-3].endswith("(1)") or cells[-3].endswith("(2)")
    assert sys.modules["bench_nd"]  # the chains come from bench_nd's builder


def test_a_child_times_the_engine_stages_and_puts_them_back(capsys):
    """bench_nd's child on a small 3D ball: its record has the seconds of L-BFGS, Newton
    and the certificate, which add up to at most the run's time, and the timed stages
    are the package's own functions again afterwards."""
    import argparse
    import json

    from openmm_chain import engine_nd, minimize

    originals = (minimize.lbfgs, minimize.newton, engine_nd.certify)
    bench = _bench_nd()
    args = argparse.Namespace(dim=3, n=200, z="rigid", seed=1, dmax=0.9,
                              method="reference", polish_factor="superlu")
    bench.child(args)
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["certified"] == "minimum"
    stages = out["stages_s"]
    assert set(stages) == {"lbfgs", "newton", "certify"}
    assert all(v >= 0 for v in stages.values()) and stages["lbfgs"] > 0  # 3 decimals
    assert sum(stages.values()) <= out["time_s"]
    assert (minimize.lbfgs, minimize.newton, engine_nd.certify) == originals
