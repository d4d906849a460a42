"""Sweeps: seeds, reproducibility, resuming after kill -9, the Dask path, bad input.

Tiny sweeps (N = 30-60, reference engine) keep this file to seconds; the interruption
test runs a real subprocess and kills it with SIGKILL.
"""

import importlib
import os
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from openmm_chain import sweep as sweep_mod
from openmm_chain.errors import ConvergenceError
from openmm_chain.stats import Summary
from openmm_chain.store import ResultsStore
from openmm_chain.sweep import (
    Point,
    SchedulerError,
    Sweep,
    rerun_trial,
    run_sweep,
    run_trial,
    trial_from_record,
)

ROOT = 7


def tiny_sweep(trials=3):
    """12 trials (2 p x 2 dmax x 3) of Watts-Strogatz N = 40."""
    return Sweep.grid("tiny", "ws", [40], [0.5, 0.9], trials, k=4, p=[0.3, 0.8])


def stored_numbers(path):
    with ResultsStore(path) as store:
        return {(r["trial_key"], r["engine"]): (r["delta_rg2"], r["iterations"], r["converged"])
                for r in store.rows()}


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """The tiny sweep run once on 2 local processes: {key: numbers} and the file."""
    path = tmp_path_factory.mktemp("local") / "r.sqlite"
    with ResultsStore(path) as store:
        report = run_sweep(tiny_sweep().trials(ROOT), store, workers=2, progress=False)
    assert report.computed == 12 and report.not_converged == 0
    return stored_numbers(path), path


# -- seeds -------------------------------------------------------------------------------

def test_trial_seeds_are_spawned_children_of_the_root():
    sw = tiny_sweep()
    trials = sw.trials(ROOT)
    point = sw.entries[0][0]
    children = np.random.SeedSequence(ROOT, spawn_key=(point.point_id,)).spawn(3)
    for t, child in zip(trials[:3], children):
        assert t.spawn_key == tuple(child.spawn_key)
        assert t.seed_sequence().generate_state(4).tolist() == child.generate_state(4).tolist()
    assert len({t.key for t in trials}) == len(trials) == 12


def test_seeds_do_not_depend_on_the_rest_of_the_sweep():
    big = {t.key: t.spawn_key for t in tiny_sweep(trials=5).trials(ROOT)}
    small = Sweep.grid("other", "ws", [40], [0.9], 2, k=4, p=0.8).trials(ROOT)
    for t in small:  # a subset of points and the first trials: the same seeds
        assert big[t.key] == t.spawn_key


def test_network_and_prestrain_come_from_the_trial_seed():
    t = tiny_sweep().trials(ROOT)[0]
    a, b = t.build_chain(), t.build_chain()
    assert np.array_equal(a.edges, b.edges) and np.array_equal(a.delta, b.delta)
    other = tiny_sweep().trials(ROOT)[1]
    assert not np.array_equal(a.delta, other.build_chain().delta)


def test_point_key_is_canonical():
    a = Point.make("ws", 40, 0.9, p=0.7, k=4)
    b = Point.make("ws", 40, 0.9, k=4, p=0.7)
    assert a == b and a.key == b.key and a.point_id == b.point_id
    assert Point.make("ws", 40, 0.9, k=4, p=0.7000000001).key != a.key


# -- reproducibility ---------------------------------------------------------------------

def test_tiny_sweep_twice_gives_identical_numbers(local_run, tmp_path):
    first, _ = local_run
    path = tmp_path / "again.sqlite"
    with ResultsStore(path) as store:
        run_sweep(tiny_sweep().trials(ROOT), store, workers=1, progress=False)
    assert stored_numbers(path) == first


def test_second_run_skips_finished_trials(local_run, tmp_path):
    first, path = local_run
    copy = tmp_path / "copy.sqlite"
    copy.write_bytes(path.read_bytes())
    with ResultsStore(copy) as store:
        report = run_sweep(tiny_sweep().trials(ROOT), store, workers=2, progress=False)
        assert (report.computed, report.reused) == (0, 12)
        assert len(store) == 12 and store.duplicates() == 0


def test_rerun_trial_reproduces_the_stored_number(local_run):
    _, path = local_run
    with ResultsStore(path) as store:
        for row in store.rows()[::5]:
            result = rerun_trial(store, row["trial_id"])
            assert result.delta_rg2 == row["delta_rg2"]  # exactly, bit for bit
            assert result.iterations == row["iterations"]


def test_trial_from_record_round_trip(local_run):
    _, path = local_run
    with ResultsStore(path) as store:
        row = store.rows()[0]
    t = trial_from_record(row)
    assert t.key == row["trial_key"] and t.engine == "reference"
    assert list(t.spawn_key) == [int(v) for v in row["spawn_key"].strip("[]").split(",")]


def test_positions_are_stored_when_asked(tmp_path):
    sw = Sweep.grid("fig1-like", "ws", [30], [0.9], 1, keep_positions=True, k=4, p=0.7)
    (trial,) = sw.trials(ROOT)
    with ResultsStore(tmp_path / "x.sqlite") as store:
        run_sweep([trial], store, workers=1, progress=False)
        row = store.get(store.rows()[0]["trial_id"])
    expected = run_trial(trial)
    assert np.array_equal(row["x"], expected.x)


# -- interruption --------------------------------------------------------------------------

_SCRIPT = textwrap.dedent("""
    import sys
    from openmm_chain.store import ResultsStore
    from openmm_chain.sweep import Sweep, run_sweep

    def main():
        sweep = Sweep.grid("kill", "ws", [300], [0.6, 0.9], 40, k=6, p=0.7)
        with ResultsStore(sys.argv[1]) as store:
            run_sweep(sweep.trials(3), store, workers=1, progress=False)

    if __name__ == "__main__":
        main()
""")


def _count(path):
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=1.0)
        try:
            return con.execute("SELECT COUNT(*) FROM trials").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return 0


def _children(pid):
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as fh:
            return [int(c) for c in fh.read().split()]
    except OSError:
        return []


def _alive(pid):
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split()[2] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_kill_minus_9_loses_only_trials_in_flight(tmp_path):
    script = tmp_path / "run.py"
    script.write_text(_SCRIPT)
    path = tmp_path / "killed.sqlite"
    total = 80
    proc = subprocess.Popen([sys.executable, str(script), str(path)], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    workers = set()
    try:
        deadline = time.monotonic() + 90
        while _count(path) < 5:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the sweep wrote nothing in 90 s"
            workers.update(_children(proc.pid))
            time.sleep(0.02)
        workers.update(_children(proc.pid))
        assert workers, "no worker process seen"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        done = _count(path)
        assert 5 <= done < total, f"kill came too late ({done} of {total} stored)"
        # Orphaned workers notice the parent's death and exit by themselves.
        deadline = time.monotonic() + 10
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(w) for w in workers), "a worker outlived its killed parent"
    finally:
        for pid in [proc.pid, *workers]:  # clean up only what this test started
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        proc.stderr.close()

    sweep = Sweep.grid("kill", "ws", [300], [0.6, 0.9], 40, k=6, p=0.7)
    with ResultsStore(path) as store:  # the file is consistent after kill -9
        before = {r["trial_key"]: r["delta_rg2"] for r in store.rows()}
        report = run_sweep(sweep.trials(3), store, workers=2, progress=False)
        assert report.reused == len(before) and report.computed == total - len(before)
        assert len(store) == total and store.duplicates() == 0
        resumed = {r["trial_key"]: r["delta_rg2"] for r in store.rows()}
    assert all(resumed[k] == v for k, v in before.items())
    # Against an uninterrupted run of the same sweep: the same numbers.
    with ResultsStore(tmp_path / "whole.sqlite") as store:
        run_sweep(sweep.trials(3), store, workers=2, progress=False)
        whole = {r["trial_key"]: r["delta_rg2"] for r in store.rows()}
    assert resumed == whole


# -- Dask ----------------------------------------------------------------------------------

def test_dask_local_cluster_stores_the_same_numbers(local_run, tmp_path):
    distributed = pytest.importorskip("distributed")
    first, _ = local_run
    # One in-process worker (light), but a real TCP scheduler bound to 127.0.0.1, reached
    # through its address as --scheduler ADDRESS would be.
    with distributed.LocalCluster(host="127.0.0.1", protocol="tcp://", n_workers=1,
                                  threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        path = tmp_path / "dask.sqlite"
        with ResultsStore(path) as store:
            report = run_sweep(tiny_sweep().trials(ROOT), store,
                               scheduler=cluster.scheduler_address, progress=False)
        assert report.computed == 12
    assert stored_numbers(path) == first


def test_unreachable_scheduler_fails_fast(monkeypatch, tmp_path):
    pytest.importorskip("distributed")
    monkeypatch.setattr(sweep_mod, "CONNECT_TIMEOUT_S", 1.0)
    t0 = time.monotonic()
    with ResultsStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(SchedulerError, match=r"could not reach the Dask scheduler at "
                                                 r"'tcp://127\.0\.0\.1:1' within 1 s"):
            run_sweep(tiny_sweep().trials(ROOT), store, scheduler="tcp://127.0.0.1:1",
                      progress=False)
    assert time.monotonic() - t0 < 15


def test_bad_scheduler_value():
    pytest.importorskip("distributed")
    with pytest.raises(ValueError, match="scheduler: expected an address"):
        list(sweep_mod.execute([], scheduler=""))


# -- bad input and failures ----------------------------------------------------------------

@pytest.mark.parametrize("workers", [0, -1])
def test_bad_worker_counts(workers, tmp_path):
    with ResultsStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(ValueError,
                           match=f"workers: expected an integer >= 1, found {workers}"):
            run_sweep(tiny_sweep().trials(ROOT), store, workers=workers, progress=False)


def test_worker_count_type():
    with pytest.raises(TypeError, match="workers: expected an integer"):
        list(sweep_mod.execute([], workers="2"))


def test_bad_point_and_trial_counts():
    with pytest.raises(ValueError, match="network: expected one of"):
        Point.make("xx", 40, 0.9)
    with pytest.raises(ValueError, match="dmax: expected a number in"):
        Point.make("ws", 40, 1.0)
    with pytest.raises(ValueError, match="trials: expected an integer >= 1"):
        Sweep.grid("s", "ws", [40], [0.9], 0, k=4, p=0.5)


def test_failed_relaxation_is_stored_as_not_converged(monkeypatch, tmp_path):
    # The package re-exports the function relax, which shadows the module name.
    relax_module = importlib.import_module("openmm_chain.relax")

    def failing(chain, engine, **options):
        raise ConvergenceError("max force 1e-3 > tolerance 1e-9")

    monkeypatch.setattr(relax_module, "relax", failing)
    (trial,) = Sweep.grid("f", "ws", [30], [0.9], 1, k=4, p=0.5).trials(ROOT)
    result = run_trial(trial)  # in this process, where the patch applies
    assert not result.converged and "ConvergenceError" in result.error
    with ResultsStore(tmp_path / "r.sqlite") as store:
        store.write(result.record())
        (row,) = store.rows()
    assert row["converged"] == 0 and row["delta_rg2"] is None
    assert Summary.of([row]).count == 0 and Summary.of([row]).failed == 1


# -- validated at the door: before any worker starts -------------------------------------

@pytest.fixture
def no_workers(monkeypatch):
    """Fail the test if a worker pool (or a trial) would start."""
    def started(*args, **kwargs):
        raise AssertionError("a worker started despite bad input")

    monkeypatch.setattr(sweep_mod, "_execute_local", started)
    monkeypatch.setattr(sweep_mod, "run_trial", started)


@pytest.mark.parametrize("network, params, error, match", [
    ("ws", {"q": 0.1}, TypeError,
     r"Point: unknown parameter\(s\) q for network 'ws'; expected some of: k, p, tries"),
    ("sf", {"p": 0.3}, TypeError,
     r"unknown parameter\(s\) p for network 'sf'; expected some of: exponent, mean_degree"),
    ("nn", {"k": 4}, TypeError, r"unknown parameter\(s\) k for network 'nn'; expected some "
                                r"of: none"),
    ("ws", {"k": 5}, ValueError, r"k: expected an even integer, found 5"),
    ("ws", {"k": 60}, ValueError, r"k: expected an integer <= 39, found 60"),
    ("ws", {"k": 6.0}, TypeError, r"k: expected an integer, found float"),
    ("eh", {"hubs": 11}, ValueError, r"hubs: expected an integer <= 10, found 11"),
    ("eh", {"keep": "both"}, ValueError, r"keep: expected one of 'node', 'hub'"),
    ("sf", {"exponent": 2.0}, ValueError, r"exponent: expected a number in \(2, inf\)"),
])
def test_bad_network_parameters_are_refused_before_a_worker_starts(
        network, params, error, match, no_workers, tmp_path):
    with pytest.raises(error, match=match):
        sweep = Sweep.grid("bad", network, [40], [0.9], 2, **params)
        with ResultsStore(tmp_path / "r.sqlite") as store:
            run_sweep(sweep.trials(ROOT), store, workers=2, progress=False)


@pytest.mark.parametrize("model, match", [
    ({"eps": -1.0}, r"eps: expected a number in \[0, inf\), found -1.0"),
    ({"gamma": 0.0}, r"gamma: expected a number in \(0, inf\), found 0.0"),
    ({"cutoff": -5.0}, r"cutoff: expected a number in \(0, inf\)"),
    ({"eps": float("nan")}, r"eps: expected a finite number"),
    ({"prestrain": "gauss"}, r"prestrain: expected one of 'uniform', 'truncnorm'"),
    ({"sigma": 0.2}, r"sigma: only the truncnorm prestrain has a width"),
])
def test_bad_model_parameters_are_refused_at_the_door(model, match, no_workers):
    with pytest.raises(ValueError, match=match):
        Sweep.grid("bad", "ws", [40], [0.9], 2, k=4, p=0.5, **model)


@pytest.mark.parametrize("dmax", [0.0, 1.0, -0.1, 1.5])
def test_dmax_interval_is_the_same_everywhere(dmax):
    from openmm_chain.chain import Chain, sample_prestrain

    match = r"dmax: expected a number in \(0, 1\)"
    with pytest.raises(ValueError, match=match):
        Point.make("ws", 40, dmax, k=4, p=0.5)
    with pytest.raises(ValueError, match=match):
        sample_prestrain(10, dmax)
    with pytest.raises(ValueError, match=match):  # no dmax check here before
        Chain.from_edges([0.0, 10.0], [[0, 1]], [0.0], dmax=dmax)


def test_eps_zero_is_a_valid_point():
    chain = Point.make("ws", 40, 0.9, k=4, p=0.5, eps=0.0)
    assert chain.eps == 0.0


@pytest.mark.parametrize("kwargs, error, match", [
    ({"engine": "openmm-typo"}, ValueError, r"engine: expected one of 'openmm', 'reference', "
                                            r"found 'openmm-typo'"),
    ({"engine": "reference", "platform": "CPU"}, ValueError,
     r"platform: options of the openmm engine, found with engine 'reference'"),
    ({"engine": "openmm", "platform": "Metal"}, ValueError,
     r"platform: expected one of 'Reference', 'CPU', 'CUDA', 'OpenCL', found 'Metal'"),
    ({"engine": "openmm", "platform": "CPU", "precision": "double"}, ValueError,
     r"precision: platform CPU accepts 'mixed', found 'double'"),
    ({"engine": "openmm", "precision": "single"}, ValueError,
     r"precision: expected 'double', 'mixed', found 'single'"),
    ({"engine": "reference", "tolerance": 0.0}, ValueError,
     r"tolerance: expected a number in \(0, inf\), found 0.0"),
])
def test_engine_and_its_options_are_refused_at_the_door(kwargs, error, match, no_workers,
                                                        tmp_path):
    engine = kwargs.pop("engine")
    with pytest.raises(error, match=match):
        trials = tiny_sweep().trials(ROOT, engine, **kwargs)
        with ResultsStore(tmp_path / "r.sqlite") as store:
            run_sweep(trials, store, workers=2, progress=False)


def test_trial_refuses_a_bad_engine_itself():
    point = Point.make("ws", 40, 0.9, k=4, p=0.5)
    with pytest.raises(ValueError, match="engine: expected one of"):
        sweep_mod.Trial(point, 0, 1, (1, 0), engine="openmm-typo")


def test_sweep_on_a_named_platform_records_it(tmp_path):
    pytest.importorskip("openmm")
    trials = Sweep.grid("plat", "ws", [30], [0.9], 2, k=4, p=0.5).trials(
        ROOT, "openmm", platform="Reference", precision="double")
    assert all(t.platform == "Reference" and t.precision == "double" for t in trials)
    path = tmp_path / "r.sqlite"
    with ResultsStore(path) as store:
        report = run_sweep(trials, store, workers=1, progress=False)
        rows = store.rows()
    assert report.computed == 2 and report.platforms == {"Reference"}
    assert [(r["platform"], r["precision"]) for r in rows] == [("Reference", "double")] * 2
    assert all(r["converged"] and r["force_tolerance_kj_mol_nm"] > 0 for r in rows)
    assert all(r["tolerance_kj_mol_nm"] is None for r in rows)  # the engine's default
    # rerun_trial rebuilds the platform and precision from the row
    t = trial_from_record(rows[0])
    assert (t.platform, t.precision) == ("Reference", "double")


def test_unavailable_platform_is_refused_before_a_worker_starts(no_workers, tmp_path):
    pytest.importorskip("openmm")
    import openmm

    names = {openmm.Platform.getPlatform(i).getName()
             for i in range(openmm.Platform.getNumPlatforms())}
    missing = next((p for p in ("CUDA", "OpenCL") if p not in names), None)
    if missing is None:
        pytest.skip("every GPU platform is installed here")
    trials = tiny_sweep().trials(ROOT, "openmm", platform=missing)
    with ResultsStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(ValueError, match=f"platform: '{missing}' is not available"):
            run_sweep(trials, store, workers=2, progress=False)


def test_sampling_failure_is_recorded_per_trial():
    # k = 2 rings at p = 1 are almost never connected: with tries=1 the sampler gives up
    (trial,) = Sweep.grid("s", "ws", [200], [0.9], 1, k=2, p=1.0, tries=1).trials(ROOT)
    result = run_trial(trial)
    assert not result.converged and result.error.startswith("SamplingError: watts_strogatz")


def test_chain_from_seed_is_the_recipe_of_every_trial():
    from openmm_chain.chain import make_chain
    from openmm_chain.networks import make_network

    point = Point.make("eh", 60, 0.7, hubs=2, p=0.3)
    seed = np.random.SeedSequence(5, spawn_key=(9,))
    net, strain = np.random.SeedSequence(5, spawn_key=(9,)).spawn(2)
    expected = make_chain(make_network("eh", 60, hubs=2, p=0.3, rng=net), 0.7, rng=strain)
    seed.spawn(3)  # children spawned before do not change the chain
    got = sweep_mod.chain_from_seed(point, seed)
    assert np.array_equal(got.edges, expected.edges) and np.array_equal(got.delta,
                                                                       expected.delta)


# -- workers ------------------------------------------------------------------------------

def test_worker_count_is_capped_by_cores_and_memory(monkeypatch, tmp_path):
    monkeypatch.setattr(sweep_mod, "default_workers", lambda: 2)
    monkeypatch.setattr(sweep_mod, "_available_memory_mb", lambda: 600.0)
    assert sweep_mod.max_workers()[0] == 4  # 600 MB / 150 MB < 4 per core x 2
    monkeypatch.setattr(sweep_mod, "_available_memory_mb", lambda: 1e6)
    limit, rule = sweep_mod.max_workers()
    assert limit == 8 and "4 per core on 2 cores" in rule
    with ResultsStore(tmp_path / "r.sqlite") as store:
        with pytest.raises(ValueError, match=r"workers: expected at most 8 local workers "
                                             r"\(4 per core on 2 cores and 150 MB each"):
            run_sweep(tiny_sweep().trials(ROOT), store, workers=1000, progress=False)
    with pytest.raises(ValueError, match="workers: expected at most 8"):
        sweep_mod.execute([], workers=9)  # refused at the call, not at the first result


# -- concurrent runs ------------------------------------------------------------------------

class _StaleStore(ResultsStore):
    """A store that read the file before another run wrote every trial to it."""

    def finished(self, *, with_positions=False):
        return set()


def test_a_run_counts_only_the_rows_it_wrote(local_run, tmp_path):
    _, path = local_run
    copy = tmp_path / "copy.sqlite"
    copy.write_bytes(path.read_bytes())
    trials = tiny_sweep().trials(ROOT)[:1]  # one trial: computed here, no pool
    with _StaleStore(copy) as store:
        report = run_sweep(trials, store, workers=1, progress=False)
        assert len(store) == 12 and store.duplicates() == 0
    assert (report.computed, report.stored_elsewhere) == (0, 1)


# -- Ctrl-C ---------------------------------------------------------------------------------

_SLOW_SCRIPT = textwrap.dedent("""
    import sys, time
    from openmm_chain import sweep
    from openmm_chain.store import ResultsStore

    _run = sweep.run_trial

    def slow_trial(trial):  # replicates 0 and 1 finish at once, the others take a minute
        if trial.replicate >= 2:
            time.sleep(60)
        return _run(trial)

    sweep.run_trial = slow_trial  # also in the workers, which import this file again

    def main():
        s = sweep.Sweep.grid("int", "ws", [40], [0.9], 8, k=4, p=0.5)
        with ResultsStore(sys.argv[1]) as store:
            sweep.run_sweep(s.trials(3), store, workers=2, progress=False)

    if __name__ == "__main__":
        main()
""")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("presses", [1, 2])
def test_ctrl_c_stops_the_workers_and_keeps_finished_trials(presses, tmp_path):
    script = tmp_path / "run.py"
    script.write_text(_SLOW_SCRIPT)
    path = tmp_path / "int.sqlite"
    proc = subprocess.Popen([sys.executable, str(script), str(path)], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    workers = set()
    try:
        deadline = time.monotonic() + 90
        while _count(path) < 2 or len(workers) < 2:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the sweep did not start in 90 s"
            workers.update(_children(proc.pid))
            time.sleep(0.05)
        time.sleep(0.5)  # both workers are now inside a one-minute trial
        stored = _count(path)
        for _ in range(presses):  # Ctrl-C at a terminal: SIGINT to the whole group
            os.killpg(proc.pid, signal.SIGINT)
            time.sleep(0.2)
        # A liveness bound, not a timing: before the fix the workers ran their minute-long
        # trials to the end, and a second Ctrl-C left the parent waiting for good.
        proc.wait(30)
        deadline = time.monotonic() + 5
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(_alive(w) for w in workers), "a worker outlived the interrupt"
        err = proc.stderr.read().decode()
        assert "KeyboardInterrupt" in err
    finally:
        for pid in [proc.pid, *workers]:  # clean up only what this test started
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)
        proc.stderr.close()
    with ResultsStore(path) as store:  # every finished trial is kept, none duplicated
        assert len(store) == stored >= 2 and store.duplicates() == 0
        assert {r["replicate"] for r in store.rows()} <= {0, 1}


# -- a script without a __main__ guard --------------------------------------------------------

_UNGUARDED = textwrap.dedent("""
    import sys
    from openmm_chain.store import ResultsStore
    from openmm_chain.sweep import Sweep, run_sweep

    with ResultsStore(sys.argv[1]) as store:
        run_sweep(Sweep.grid("u", "ws", [30], [0.9], 4, k=4, p=0.5).trials(1), store,
                  workers=2, progress=False)
""")


def test_unguarded_script_gets_a_clear_error(tmp_path):
    script = tmp_path / "unguarded.py"
    script.write_text(_UNGUARDED)
    proc = subprocess.run([sys.executable, str(script), str(tmp_path / "u.sqlite")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    assert "WorkerPoolError" in proc.stderr
    assert 'put the call under `if __name__ == "__main__":`' in proc.stderr


def test_sweep_tolerance_is_passed_and_recorded(tmp_path):
    pytest.importorskip("openmm")
    (trial,) = Sweep.grid("tol", "ws", [30], [0.9], 1, k=4, p=0.5).trials(
        ROOT, "openmm", platform="Reference", tolerance=1e-6)
    with ResultsStore(tmp_path / "r.sqlite") as store:
        run_sweep([trial], store, workers=1, progress=False)
        (row,) = store.rows()
    assert row["tolerance_kj_mol_nm"] == 1e-6 and row["converged"]
    assert row["max_force"] <= row["force_tolerance_kj_mol_nm"] <= 1e-6
    assert trial_from_record(row).tolerance == 1e-6


def test_reference_sweep_takes_a_tolerance(tmp_path):
    (trial,) = Sweep.grid("tol", "ws", [30], [0.9], 1, k=4, p=0.5).trials(ROOT,
                                                                         tolerance=1e-6)
    result = run_trial(trial)
    assert result.converged and result.force_tolerance == 1e-6
    assert result.record()["tolerance_kj_mol_nm"] == 1e-6


def test_a_local_dask_cluster_starts_its_workers_single_threaded(monkeypatch):
    """``--scheduler local``'s worker processes copy the environment when they start:
    every thread-count variable is 1 then (as for the local pool), and the caller's is
    restored after."""
    distributed = pytest.importorskip("distributed")
    seen = {}

    class FakeCluster:
        def __init__(self, **kwargs):
            seen.update({name: os.environ.get(name) for name in sweep_mod.THREAD_ENV})

        def close(self):
            pass

    class FakeClient:
        def __init__(self, cluster, timeout=None):
            pass

        def close(self):
            pass

    monkeypatch.setattr(distributed, "LocalCluster", FakeCluster)
    monkeypatch.setattr(distributed, "Client", FakeClient)
    monkeypatch.setenv("OPENMM_CHAIN_THREADS", "2")
    client, close = sweep_mod.connect("local", workers=1)
    close()
    assert "OPENMM_CHAIN_THREADS" in sweep_mod.THREAD_ENV
    assert all(seen[name] == "1" for name in sweep_mod.THREAD_ENV)
    assert os.environ["OPENMM_CHAIN_THREADS"] == "2"
