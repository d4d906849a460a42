"""The 2D/3D study: its grid and seeds, the measurements of a trial, the store with its
observables, the findings' arithmetic, and the command end to end on a tiny grid."""

import math
import sqlite3

import numpy as np
import pytest

from openmm_chain import study as st
from openmm_chain import study_report as rep
from openmm_chain.chain import Chain
from openmm_chain.spatial import positions, triangular_lattice
from openmm_chain.theory import expected_delta_rg2

# ------------------------------------------------------------------ points, parts, seeds


def test_point_checks_its_input():
    with pytest.raises(ValueError, match="network"):
        st.StudyPoint.make("square", 100, 0.5)
    with pytest.raises(ValueError, match="dmax"):
        st.StudyPoint.make("triangular", 100, 1.5)
    with pytest.raises(ValueError, match="n"):
        st.StudyPoint.make("triangular", 1, 0.5)


def test_parse_parts():
    assert st.parse_parts("all") == st.PARTS
    assert st.parse_parts("z, enm,z") == ("z", "enm")
    with pytest.raises(ValueError, match="part: expected one of"):
        st.parse_parts("z,bogus")
    with pytest.raises(ValueError, match="part"):
        st.study_sweeps("bogus")


def test_point_dim_and_key():
    assert st.StudyPoint.make("fcc", 50, 0.5).dim == 3
    assert st.StudyPoint.make("random", 50, 0.5, dim=3).dim == 3
    assert st.StudyPoint.make("ws", 50, 0.5, k=4, p=0.0).dim == 1
    a = st.StudyPoint.make("triangular", 50, 0.5, z=4.0)
    assert a.key != st.StudyPoint.make("triangular", 50, 0.5, z=4.0, eps=0.0).key
    assert st.StudyPoint.make("triangular", 50, 0.5, z=None).key == \
        st.StudyPoint.make("triangular", 50, 0.5).key


def test_quick_trials_are_the_first_trials_of_the_full_run():
    """A point in both grids gets the same seeds: quick trial r is full trial r."""
    full = {t.key: t for p in st.PARTS for sw in st.study_sweeps(p)
            for t in sw.trials(st.ROOT_SEED, "openmm")}
    quick = [t for sw in st.study_sweeps("z", quick=True) for t in sw.trials(st.ROOT_SEED,
                                                                             "openmm")]
    shared = [t for t in quick if t.key in full]
    assert shared, "the quick z grid should share points with the full one"
    for t in shared:
        assert full[t.key].spawn_key == t.spawn_key


def test_a_trial_is_rebuilt_from_its_seed():
    pt = st.StudyPoint.make("triangular", 61, 0.5, z=4.0)
    t1, t2 = st.StudySweep("x", "x", ((pt, 2),)).trials(3, "reference")
    a, b = t1.build_chain(), t1.build_chain()
    assert np.array_equal(a.edges, b.edges) and np.array_equal(a.delta, b.delta)
    c = t2.build_chain()  # another replicate: another network and prestrain
    assert not (a.edges.shape == c.edges.shape and np.array_equal(a.edges, c.edges))


def test_expected_cost_orders_3d_and_onset_first():
    cheap = st.StudyPoint.make("triangular", 500, 0.9)
    onset = st.StudyPoint.make("triangular", 500, 0.9, z=3.0)
    big3d = st.StudyPoint.make("fcc", 2000, 0.9)
    assert st.expected_cost(big3d) > st.expected_cost(onset) > st.expected_cost(cheap)


def test_structure_path_is_the_bundled_pdb():
    assert st.structure_path(st.ENM_STRUCTURE).is_file()


# ------------------------------------------------------------------ measure


def _patch_chain(n=37, rest=None):
    g = triangular_lattice(n)
    x0 = positions(g)
    edges = np.array(sorted(g.edges()))
    if rest is None:
        rest = np.linalg.norm(x0[edges[:, 1]] - x0[edges[:, 0]], axis=1)
    return Chain.from_edges(x0, edges, rest_length=rest)


def test_measure_of_a_pure_similarity_map():
    chain = _patch_chain()
    c = np.cos(0.3), np.sin(0.3)
    rot = np.array([[c[0], -c[1]], [c[1], c[0]]])
    x = 0.7 * chain.x0 @ rot.T + [3.0, -1.0]
    m = st.measure(chain, x)
    assert m["lambda"] == pytest.approx(0.7, abs=1e-12)
    assert m["nonaffine_part"] == pytest.approx(0.0, abs=1e-12)
    assert m["lambda_bond"] == pytest.approx(0.7, abs=1e-12)
    assert m["wperp2"] == pytest.approx(0.0, abs=1e-12)
    assert m["r_over_rest_mean"] == pytest.approx(0.7, abs=1e-12)
    assert m["lambda_rest"] == pytest.approx(1.0, abs=1e-12)


def test_bonds_at_their_rest_lengths_make_the_prediction_exact():
    """If every bond ends at l0hat, lambda_pred equals the bonds' least-squares scale
    lambda_bond exactly (the folding identity r.Re = sqrt(r^2 - w_perp^2))."""
    rng = np.random.default_rng(4)
    base = _patch_chain()
    x = base.x0 * 0.8 + rng.normal(scale=1.5, size=base.x0.shape)
    i, j = base.edges[:, 0], base.edges[:, 1]
    r = np.linalg.norm(x[j] - x[i], axis=1)
    chain = _patch_chain(rest=r)
    m = st.measure(chain, x)
    assert m["lambda_pred"] == pytest.approx(m["lambda_bond"], abs=1e-12)
    assert m["r_over_rest_rms"] == pytest.approx(0.0, abs=1e-12)
    assert m["wperp2"] > 0.0
    # and the affine split is exact
    d0 = base.x0 - base.x0.mean(0)
    d = x - x.mean(0)
    assert m["affine_part"] + m["nonaffine_part"] == pytest.approx(
        np.sum(d * d) / np.sum(d0 * d0) - 1.0, abs=1e-12)


def test_measure_in_1d_has_no_transverse_part():
    x0 = np.linspace(-50.0, 50.0, 11)
    edges = np.array([(k, k + 1) for k in range(10)] + [(k, k + 2) for k in range(9)])
    chain = Chain.from_edges(x0, edges, np.full(len(edges), 0.1))
    m = st.measure(chain, 0.9 * x0)
    assert m["wperp2"] == 0.0
    assert m["lambda_pred"] == pytest.approx(m["lambda_rest"], abs=1e-12)
    assert m["lambda_rest"] == pytest.approx(1.1, abs=1e-12)
    assert m["lambda"] == pytest.approx(0.9, abs=1e-12)


# ------------------------------------------------------------------ a trial, the store


@pytest.fixture(scope="module")
def small_result():
    pt = st.StudyPoint.make("triangular", 61, 0.5, z=4.0)
    trial = st.StudySweep("x", "x", ((pt, 1),)).trials(5, "reference")[0]
    return st.run_study_trial(trial)


def test_a_trial_keeps_energy_certificate_and_split(small_result):
    r = small_result
    assert r.converged and r.error is None
    o = r.observables
    assert o["kind"] == "minimum" and o["negative_modes"] == 0
    assert math.isfinite(o["energy"]) and o["energy"] >= 0.0
    assert o["affine_part"] + o["nonaffine_part"] == pytest.approx(r.delta_rg2, abs=1e-10)
    assert o["z"] == pytest.approx(4.0, abs=0.05)


def test_store_joins_observables(tmp_path, small_result):
    path = tmp_path / "s.sqlite"
    with st.StudyStore(path) as store:
        assert store.write(small_result.record())
        assert not store.write(small_result.record())  # stored once
        (row,) = store.rows()
        assert row["obs"]["energy"] == small_result.observables["energy"]
        assert (row["trial_key"], "reference") in store.finished()
    with st.StudyStore(path, readonly=True) as store:
        assert len(store.rows()) == 1
    con = sqlite3.connect(path)
    assert con.execute("SELECT COUNT(*) FROM study_observables").fetchone()[0] == 1
    con.close()


# ------------------------------------------------------------------ the findings' arithmetic


def _row(dmax, drg2, converged=1, **obs):
    return {"delta_rg2": drg2, "dmax": dmax, "converged": converged, "obs": obs}


def test_f_summary_leaves_out_uncertified_trials():
    t = expected_delta_rg2(0.9)
    s = rep.f_summary([_row(0.9, t), _row(0.9, 0.5 * t), _row(0.9, 99.0, converged=0)])
    assert s.mean == pytest.approx(0.75)
    assert s.count == 2 and s.failed == 1
    assert s.se == pytest.approx(0.25)


def test_onset_interpolates_the_crossing():
    S = rep.Summary.of
    curve = [(2.0, S([_row(0, 0.0), _row(0, 0.2)])), (4.0, S([_row(0, 0.9), _row(0, 0.9)]))]
    assert rep._onset(curve) == pytest.approx(2.0 + 2.0 * 0.4 / 0.8)
    assert math.isnan(rep._onset(curve[1:]))


def test_findings_say_not_measured_without_trials():
    findings = rep.evaluate({})
    assert findings and all(f.verdict == rep.NOT_MEASURED for f in findings)


# ------------------------------------------------------------------ the command


def _tiny(part, quick=False):
    pts = {
        "z": [st.StudyPoint.make("triangular", 37, 0.5), st.StudyPoint.make("ws", 40, 0.5,
                                                                             k=4, p=0.0)],
        "snapshot": [st.StudyPoint.make("triangular", 37, 0.5, z=4.0)],
    }.get(part, [])
    return [st.StudySweep(part, part, tuple((p, 2) for p in pts),
                          keep_positions=part == "snapshot")] if pts else []


def test_study_runs_resumes_and_keeps_quick_apart(tmp_path, monkeypatch):
    monkeypatch.setattr(st, "study_sweeps", _tiny)
    out = tmp_path / "full"
    first = st.study(("z", "snapshot"), engine="reference", workers=1, out=out,
                     progress=False)
    assert first["report"].computed == 6 and first["report"].not_converged == 0
    md = (out / "findings.md").read_text()
    assert "- mode: full" in md and "not measured" in md
    from openmm_chain.provenance import machine

    assert f"- machine: {machine()['cpu']} (numba target" in md
    assert (out / "study.sqlite").is_file()
    assert (out / "study_snapshot.png").is_file()
    again = st.study(("z", "snapshot"), engine="reference", workers=1, out=out,
                     progress=False)
    assert again["report"].computed == 0 and again["report"].reused == 6
    with pytest.raises(ValueError, match="quick"):
        st.study(("z",), quick=True, engine="reference", workers=1, out=out)
    with pytest.raises(ValueError, match="part"):
        st.study(("bogus",), out=tmp_path / "x")


def test_cli_refuses_a_bad_part(capsys):
    from openmm_chain.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["study", "--part", "bogus"])
    assert exc.value.code == 2
    assert "part" in capsys.readouterr().err


def test_execute_takes_a_runner():
    from openmm_chain.sweep import execute

    trial = st.StudySweep("x", "x", ((st.StudyPoint.make("triangular", 37, 0.3), 1),)
                          ).trials(1, "reference")[0]
    (result,) = list(execute([trial], workers=1, runner=st.run_study_trial))
    assert isinstance(result, st.StudyResult) and result.converged


def test_recheck_script_refuses_unknown_keys_and_files(tmp_path):
    """scripts/recheck_study.py (recompute stored trials bit for bit): bad input is
    refused with the argument named, before any trial runs."""
    import runpy
    import sqlite3
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "recheck_study.py"
    main = runpy.run_path(str(script))["main"]
    with pytest.raises(SystemExit, match="--results: expected an existing results file"):
        main(["--results", str(tmp_path / "missing.sqlite")])
    committed = script.parents[1] / "results" / "study" / "study.sqlite"
    with pytest.raises(SystemExit, match=r"--key: expected keys of stored trials"):
        main(["--results", str(committed), "--key", "study:nothing#0@1"])
    with pytest.raises(SystemExit, match=r"--sample/--key: expected at least one trial"):
        main(["--results", str(committed)])
    with pytest.raises(SystemExit, match=r"--sample/--max-n: expected trials of at most 3 "):
        main(["--results", str(committed), "--sample", "2", "--max-n", "3"])
    not_a_store = tmp_path / "other.sqlite"
    sqlite3.connect(not_a_store).execute("CREATE TABLE t (x)").connection.commit()
    with pytest.raises(SystemExit, match=r"--results: "):
        main(["--results", str(not_a_store), "--sample", "1"])
    assert "openmm_chain" in sys.modules


def test_recheck_verdicts():
    """scripts/recheck_study.py's verdicts: bit for bit (1D: to 1e-12), the same minimum
    to round-off, another minimum, and a defect (a 1D trial beyond 1e-12, or NaN)."""
    import runpy
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "scripts" / "recheck_study.py"
    verdict = runpy.run_path(str(script))["verdict"]
    assert verdict(2, -0.25, -0.25, True) == "same"
    assert verdict(3, -0.25, -0.25, False) == "round-off"  # same value, other path
    assert verdict(3, -0.25, -0.25 + 4e-16, True) == "round-off"
    assert verdict(2, -0.25, -0.25 + 2e-9, True) == "other minimum"
    assert verdict(1, -0.25, -0.25 + 5e-13, False) == "same"
    assert verdict(1, -0.25, -0.25 + 5e-12, True) == "defect"  # a 1D minimum is unique
    assert verdict(3, -0.25, float("nan"), True) == "defect"


def test_recheck_says_where_the_trials_were_made():
    """The machine note of scripts/recheck_study.py: on the machine and libraries that
    made the trials, a trial not reproduced bit for bit is a defect; elsewhere (or not
    recorded) round-off and other minima are expected, and it says what differs."""
    import runpy
    from pathlib import Path

    from openmm_chain.provenance import machine

    script = Path(__file__).resolve().parents[1] / "scripts" / "recheck_study.py"
    note = runpy.run_path(str(script))["machine_note"]
    here = machine()
    same = note([here, dict(here)], here)
    assert same[0].endswith("(2 trials)") and "defect" in same[-1]
    other = note([dict(here, cpu="Another CPU", numba_target="x"), None], here)
    assert "not recorded (1 trials)" in other[1] and "Another CPU" in other[0]
    assert "differs in: cpu, numba_target" in other[-1] and "expected" in other[-1]
