"""Both engines in 2D and 3D, cross-validated: OpenMM vs NumPy vs finite differences,
exact special cases (zero prestrain, a 1D chain on the x axis, trees), the same minimum
for rigid networks at small prestrain, each engine's minima certified by the other, and
the ensemble mean of dRg2 at large prestrain.

Tolerances: energies/forces 1e-10 relative (double precision, Reference platform);
positions after Kabsch alignment 1e-5 of the spacing and energies 1e-9 relative where the
minimum is unique (rigid networks, dmax <= 0.2); at dmax 0.9 minima are not unique, so
only ensemble means are compared, within 2 standard errors.
"""

import networkx as nx
import numpy as np
import openmm
import pytest
from conftest import diluted, fcc_patch, triangular_patch
from test_potentials_nd import _jammed, _richardson

from openmm_chain.certify import certify, default_zero_tol, rigid_modes
from openmm_chain.chain import Chain, initial_positions, make_chain
from openmm_chain.engine_nd import relax_reference_nd
from openmm_chain.errors import ConvergenceError
from openmm_chain.factorize import (
    cholesky,
    factor_symmetric,
    fill_reducing_order,
    inertia,
    positive_ldl,
)
from openmm_chain.networks import make_network, nearest_neighbour
from openmm_chain.observables import kabsch_rmsd
from openmm_chain.openmm_nd import OpenMMEnergy, build_system_nd, relax_openmm_nd
from openmm_chain.potentials import energy_and_forces_nd, hessian_nd
from openmm_chain.relax import check_result, exact_equilibrium, make_context, relax
from openmm_chain.reporters import FrameReporter, ProgressReporter, Reporter


def _context(chain, platform="Reference"):
    cs = build_system_nd(chain)
    plat = openmm.Platform.getPlatformByName(platform)
    return make_context(cs.system, openmm.VerletIntegrator(0.001), plat, {}, cs.xyz)


# ------------------------------------------------------------ OpenMM vs NumPy vs FD


@pytest.mark.parametrize("which", ["tri_chain", "fcc_chain"])
def test_openmm_matches_numpy_and_finite_differences(which, request):
    chain = request.getfixturevalue(which)
    x = _jammed(chain, 0.7, seed=7)
    omm = OpenMMEnergy(_context(chain), chain.dim)
    e_omm, f_omm = omm(x)
    e_np, f_np = energy_and_forces_nd(chain, x)
    assert e_omm == pytest.approx(e_np, rel=1e-10)
    scale = np.abs(f_np).max()
    assert np.abs(f_omm - f_np).max() <= 1e-10 * scale
    # the Hessian: finite differences of OpenMM's forces against NumPy's analytic one
    fd_h = -_richardson(lambda y: omm(y)[1].ravel(), x, 1e-4)
    H = hessian_nd(chain, x).toarray()
    assert np.abs(fd_h - H).max() <= 1e-9 * np.abs(H).max()


def test_2d_stays_in_the_plane_exactly(tri_chain):
    state = relax_openmm_nd(tri_chain, platform="CPU", steps=200)
    assert state.x.shape == tri_chain.x0.shape
    assert state.info["dynamics_z_max"] == 0.0
    assert state.info["lem_z_max"] == 0.0
    assert state.converged


def test_build_system_nd_refuses_1d(ws_chain):
    with pytest.raises(ValueError, match=r"chain: expected a 2D or 3D chain"):
        build_system_nd(ws_chain)
    with pytest.raises(ValueError, match=r"chain: expected a 2D or 3D chain"):
        relax_openmm_nd(ws_chain)


def test_relax_openmm_nd_bad_options(tri_chain):
    with pytest.raises(ValueError, match=r"threads: only the CPU platform has threads"):
        relax_openmm_nd(tri_chain, platform="Reference", threads=2)
    with pytest.raises(ValueError, match=r"steps: expected an integer >= 0"):
        relax_openmm_nd(tri_chain, steps=-1)
    with pytest.raises(ValueError, match=r"x_init: expected shape"):
        relax_reference_nd(tri_chain, x_init=np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"positions: expected shape"):
        build_system_nd(tri_chain, positions=np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"masses: expected 30 positive masses"):
        build_system_nd(tri_chain, masses=np.zeros(30))


# ------------------------------------------------------------------ exact special cases


@pytest.mark.parametrize("engine", ["reference", "openmm"])
@pytest.mark.parametrize("which", ["tri_chain", "fcc_chain"])
def test_zero_prestrain_returns_x0(which, engine, request):
    chain = request.getfixturevalue(which)
    zero = chain.with_delta(np.zeros(chain.m))
    state = relax(zero, engine=engine)
    assert state.x.shape == zero.x0.shape
    np.testing.assert_allclose(state.x, zero.x0, rtol=0, atol=1e-9 * zero.spacing)
    assert state.energy <= 1e-20 and state.delta_rg2 == pytest.approx(0.0, abs=1e-12)
    assert state.converged and state.certificate.kind == "minimum"


@pytest.mark.parametrize("engine", ["reference", "openmm"])
@pytest.mark.parametrize("dim", [2, 3])
def test_1d_tree_on_the_x_axis_gives_the_1d_answer(dim, engine):
    """A nearest-neighbour chain: every spring reaches its rest length (no contacts at
    dmax 0.5), so the embedded chain stays on the axis at the 1D equilibrium, and its
    transverse motions are all floppy: n - 2 zero modes in 2D, 2n - 4 in 3D beyond the
    rigid-body ones (3 in 2D; 5 in 3D for a collinear network)."""
    n = 40
    one = make_chain(nearest_neighbour(n), 0.5, rng=4)
    x0 = np.zeros((n, dim))
    x0[:, 0] = initial_positions(n)
    emb = Chain.from_edges(x0, one.edges, one.delta, cutoff=one.cutoff)
    state = relax(emb, engine=engine)
    ref1 = exact_equilibrium(one)
    assert np.all(state.x[:, 1:] == 0.0)  # exactly on the axis
    # both stop at max |F| ~ 1e-9 gamma <degree>; the softest mode of a 40-spring chain
    # has stiffness ~ k / n^2 ~ 6e-5, so positions are fixed only to ~1e-5 nm by it
    np.testing.assert_allclose(state.x[:, 0], ref1.x, rtol=0, atol=1e-6 * one.spacing)
    cert = state.certificate
    assert cert.kind == "minimum"
    assert cert.rigid_modes == (3 if dim == 2 else 5)
    assert cert.zero_modes == (n - 2 if dim == 2 else 2 * n - 4)


@pytest.mark.parametrize("dim", [2, 3])
def test_1d_network_on_the_x_axis(dim):
    """A Watts-Strogatz chain (loops: the springs stay stressed) embedded on the x axis
    at small prestrain (no contacts): minimised without saddle escapes, it stays exactly
    on the axis at the 1D engine's equilibrium. Whether that is a minimum in 2D/3D
    depends on the sign of the transverse stiffness (compressed springs buckle); the
    certificate says which, and the escape then leaves the axis."""
    n = 60
    one = make_chain(make_network("ws", n, k=4, p=0.0, rng=1), 0.05, rng=2)
    ref1 = exact_equilibrium(one)
    assert ref1.contacts == 0
    x0 = np.zeros((n, dim))
    x0[:, 0] = initial_positions(n)
    emb = Chain.from_edges(x0, one.edges, one.delta, cutoff=one.cutoff)
    state = relax_reference_nd(emb, max_escapes=0)
    assert np.all(state.x[:, 1:] == 0.0)
    np.testing.assert_allclose(state.x[:, 0], ref1.x, rtol=0, atol=1e-6 * one.spacing)
    assert state.certificate.kind in ("minimum", "saddle")
    free = relax_reference_nd(emb)
    assert free.certificate.kind == "minimum" and free.energy <= state.energy * (1 + 1e-12)


@pytest.mark.parametrize("engine", ["reference", "openmm"])
def test_tree_relaxes_to_zero_energy(engine):
    g, pos = triangular_patch(50)
    tree = nx.minimum_spanning_tree(diluted(g, 2.0, rng=3))
    chain = make_chain(tree, 0.3, x0=pos, rng=5)
    state = relax(chain, engine=engine)
    assert state.contacts == 0
    e0 = energy_and_forces_nd(chain, chain.x0)[0]
    assert state.energy <= 1e-15 * e0
    assert state.certificate.kind == "minimum"
    assert state.certificate.zero_modes > 0  # a tree in 2D is floppy


# ----------------------------------------------------- the same minimum, certified twice


def _rigid(dim, seed, dmax=0.2):
    g, pos = triangular_patch(80) if dim == 2 else fcc_patch(108)
    return make_chain(g, dmax, x0=pos, rng=seed)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", [1, 2])
def test_rigid_networks_reach_the_same_minimum(dim, seed):
    chain = _rigid(dim, seed)
    ref = relax(chain, engine="reference")
    omm = relax(chain, engine="openmm")
    assert ref.converged and omm.converged
    assert kabsch_rmsd(ref.x, omm.x) < 1e-5 * chain.spacing
    assert omm.energy == pytest.approx(ref.energy, rel=1e-9)
    assert omm.delta_rg2 == pytest.approx(ref.delta_rg2, abs=1e-9)
    assert ref.certificate.zero_modes == 0 and omm.certificate.zero_modes == 0


@pytest.mark.parametrize("dim", [2, 3])
def test_each_engines_minimum_passes_the_others_certificate(dim):
    chain = make_chain(*(_patch := (triangular_patch(50) if dim == 2 else fcc_patch(32)))[:1],
                       0.9, x0=_patch[1], rng=9)
    ref = relax(chain, engine="reference")
    omm = relax(chain, engine="openmm", platform="CPU")
    omm_forces = OpenMMEnergy(_context(chain), dim)
    zero_tol = default_zero_tol(chain)
    for state in (ref, omm):
        for forces in (energy_and_forces_nd(chain, state.x)[1], omm_forces(state.x)[1]):
            cert = certify(state.x, forces, hessian_nd(chain, state.x),
                           tolerance=state.force_tolerance, zero_tol=zero_tol)
            assert cert.kind == "minimum", (state.engine, cert)


def test_ensemble_mean_drg2_agrees_at_large_prestrain():
    g, pos = triangular_patch(50)
    ref, omm = [], []
    for seed in range(8):
        chain = make_chain(diluted(g, 4.5, rng=seed), 0.9, x0=pos, rng=100 + seed)
        a, b = relax(chain, engine="reference"), relax(chain, engine="openmm")
        assert a.converged and b.converged
        ref.append(a.delta_rg2)
        omm.append(b.delta_rg2)
    ref, omm = np.array(ref), np.array(omm)
    se = np.sqrt(ref.var(ddof=1) / ref.size + omm.var(ddof=1) / omm.size)
    assert abs(ref.mean() - omm.mean()) <= 2 * se + 1e-12


# ----------------------------------------------------------------- the certificate


def test_certificate_counts_match_dense_eigenvalues(tri_chain):
    state = relax_reference_nd(diluted_chain := make_chain(
        diluted(triangular_patch(30)[0], 3.0, rng=1), 0.5, x0=tri_chain.x0, rng=2))
    H = hessian_nd(diluted_chain, state.x).toarray()
    ev = np.linalg.eigvalsh(H)
    tau = state.certificate.zero_tol
    assert state.certificate.negative_modes == int(np.sum(ev < -tau)) == 0
    assert state.certificate.zero_modes == int(np.sum(np.abs(ev) < tau)) - 3


def test_a_saddle_is_reported_and_escaped():
    """Three masses on a line: the two short springs are compressed (rest 12 at r = 10,
    tension -1/6 each), the long one stretched just enough to balance them (rest 120/7:
    tension +1/6). The straight state is stationary, but the middle mass's transverse
    stiffness is -1/60 per short spring: the mode (1, -2, 1) sideways has eigenvalue
    3 (-1/60) = -1/20. It must be reported as a saddle, then escaped."""
    x0 = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    chain = Chain.from_edges(x0, [[0, 2], [0, 1], [1, 2]],
                             rest_length=[120.0 / 7.0, 12.0, 12.0], eps=0.0)
    energy, forces = energy_and_forces_nd(chain, x0)
    assert np.abs(forces).max() <= 1e-15
    cert = certify(x0, forces, hessian_nd(chain, x0), tolerance=1e-9, zero_tol=1e-9)
    assert cert.kind == "saddle" and cert.negative_modes == 1
    assert cert.lowest_eigenvalue == pytest.approx(-1.0 / 20.0, rel=1e-9)
    assert cert.escape is not None
    assert not cert.is_minimum
    state = relax_reference_nd(chain)
    assert state.certificate.kind == "minimum" and state.energy < energy
    assert state.saddles_escaped == 1
    assert abs(state.x[1, 1] - 0.5 * (state.x[0, 1] + state.x[2, 1])) > 1.0  # it buckled
    # without escapes the saddle is returned as such, not as a minimum
    stuck = relax_reference_nd(chain, max_escapes=0)
    assert not stuck.converged and stuck.certificate.kind == "saddle"
    assert stuck.failure == ("no certified minimum in 2D: the Hessian says a saddle "
                             "(saddles escaped: 0)")
    with pytest.raises(ConvergenceError, match=r"no certified minimum in 2D: the Hessian "
                                               r"says a saddle .*try a larger max_escapes"):
        relax(chain, engine="reference", max_escapes=0, raise_on_failure=True)


def test_inertia_matches_dense_counts():
    rng = np.random.default_rng(0)
    from scipy import sparse

    A = sparse.random(80, 80, density=0.05, random_state=1)
    A = (A + A.T + sparse.diags(rng.normal(0.3, 1.0, 80))).tocsc()
    want = int(np.sum(np.linalg.eigvalsh(A.toarray()) < 0))
    assert inertia(A) == want
    # the same count in METIS's nested-dissection order, nodes of 1 and of 2 rows
    assert inertia(A, fill_reducing_order(A)) == want
    order = fill_reducing_order(A, 2)
    assert sorted(order) == list(range(80)) and np.all(order[1::2] == order[::2] + 1)
    assert inertia(A, order) == want
    f = factor_symmetric(A + 10 * sparse.identity(80), order)
    b = rng.normal(size=80)
    np.testing.assert_allclose((A + 10 * sparse.identity(80)) @ f.solve(b), b, atol=1e-12)


def _relaxed_tree(side):
    """A spanning tree of a diluted triangular patch of ``side`` nodes (n - 2 floppy
    modes beyond the 3 rigid ones), relaxed: ``(chain, state, H, forces, tau)``."""
    g, pos = triangular_patch(side)
    tree = nx.minimum_spanning_tree(diluted(g, 2.0, rng=3))
    chain = make_chain(tree, 0.3, x0=pos, rng=5)
    state = relax(chain, engine="reference")
    H = hessian_nd(chain, state.x).tocsc()
    forces = energy_and_forces_nd(chain, state.x)[1]
    return chain, state, H, forces, state.certificate.zero_tol


def _count_factorisations(monkeypatch):
    """Patch the certificate's factorisations (Cholesky, and the ``LDL^T`` counts by
    :func:`inertia`) to be counted; returns the dict of lists they append to."""
    import sys

    certify_module = sys.modules["openmm_chain.certify"]  # the package exports certify()
    calls = {"cholesky": [], "inertia": []}
    for name in calls:
        real = getattr(certify_module, name)
        monkeypatch.setattr(certify_module, name, lambda A, order=None, real=real, name=name:
                            calls[name].append(1) or real(A, order))
    return calls


def _counted(calls):
    return len(calls["cholesky"]), len(calls["inertia"])


def test_a_rigid_minimum_is_certified_with_two_choleskys(monkeypatch):
    """At a rigid network's minimum the near-null iteration with the Cholesky factor of
    H + zero_tol I finds the rigid modes, Kahan's bound proves them within +-zero_tol,
    and the pinned submatrix's Cholesky proves there are no more: two Cholesky
    factorisations, no LDL^T. The same Hessian with a translation pushed to -2 zero_tol
    has no Cholesky factor of H + zero_tol I, takes the two inertia counts and is a
    saddle."""
    chain = _rigid(2, 1)
    state = relax(chain, engine="reference")
    H = hessian_nd(chain, state.x)
    forces = energy_and_forces_nd(chain, state.x)[1]
    tau = state.certificate.zero_tol
    calls = _count_factorisations(monkeypatch)
    cert = certify(state.x, forces, H, tolerance=1e-8, zero_tol=tau)
    assert cert.kind == "minimum" and cert.zero_modes == 0 and _counted(calls) == (2, 0)
    ev = np.linalg.eigvalsh(H.toarray())
    assert np.sum(ev < -tau) == 0 and np.sum(ev < tau) == 3
    q = np.zeros(state.x.shape)
    q[:, 0] = 1.0
    q = q.ravel() / np.linalg.norm(q)
    from scipy import sparse

    bent = sparse.csr_matrix(H.toarray() - 2 * tau * np.outer(q, q))
    calls = _count_factorisations(monkeypatch)
    cert = certify(state.x, forces, bent, tolerance=1e-8, zero_tol=tau, want_escape=False)
    assert cert.kind == "saddle" and cert.negative_modes == 1
    assert _counted(calls) == (1, 2)


def test_a_floppy_minimum_is_certified_with_two_choleskys(monkeypatch):
    """A tree in 2D (n - 2 floppy modes beyond the 3 rigid ones): the near-null iteration
    (its block widened as the near-null modes fill it) finds the near-null subspace,
    Kahan's bound proves all those eigenvalues within +-zero_tol and the pinned Cholesky
    that there are no more: the counts of the dense spectrum with two factorisations.
    One floppy direction bent to -3 zero_tol is a saddle with one negative mode, by the
    inertia counts."""
    from scipy import sparse

    from openmm_chain.certify import MAX_FLOPPY_BOUNDED, rigid_modes

    chain, state, H, forces, tau = _relaxed_tree(50)
    ev, vec = np.linalg.eigh(H.toarray())
    floppy = int(np.sum(ev < tau)) - 3
    assert np.sum(ev < -tau) == 0 and 8 < floppy <= MAX_FLOPPY_BOUNDED
    calls = _count_factorisations(monkeypatch)
    cert = certify(state.x, forces, H, tolerance=1e-8, zero_tol=tau)
    assert cert.kind == "minimum" and cert.zero_modes == floppy
    assert _counted(calls) == (2, 0)
    # a floppy direction: orthogonal to the rigid modes, in the dense null space
    null = vec[:, ev < tau]
    Q = rigid_modes(state.x)
    q = null @ (null.T @ np.random.default_rng(1).standard_normal(H.shape[0]))
    q -= Q @ (Q.T @ q)
    q /= np.linalg.norm(q)
    bent = sparse.csr_matrix(H.toarray() - 3 * tau * np.outer(q, q))
    calls = _count_factorisations(monkeypatch)
    cert = certify(state.x, forces, bent, tolerance=1e-8, zero_tol=tau, want_escape=False)
    assert cert.kind == "saddle" and cert.negative_modes == 1 and _counted(calls) == (1, 2)
    assert cert.zero_modes == floppy - 1


def test_maxwell_count_sends_floppy_networks_to_the_inertia_counts(monkeypatch):
    """A 2D tree of 100 nodes (Maxwell: 2n - (n - 1) - 3 = 98 floppy modes, more than the
    near-null iteration looks for): given its springs, the certificate takes the two
    LDL^T inertia counts at once and no Cholesky; without them, the Cholesky path is
    tried first; the counts are those of the dense spectrum either way."""
    from openmm_chain.certify import MAX_FLOPPY_BOUNDED

    chain, state, H, forces, tau = _relaxed_tree(100)
    assert 2 * chain.n - chain.m - 3 > MAX_FLOPPY_BOUNDED
    ev = np.linalg.eigvalsh(H.toarray())
    floppy = int(np.sum(ev < tau)) - 3
    calls = _count_factorisations(monkeypatch)
    cert = certify(state.x, forces, H, tolerance=1e-8, zero_tol=tau, springs=chain.m)
    assert cert.kind == "minimum" and cert.zero_modes == floppy
    assert _counted(calls) == (0, 2)
    calls = _count_factorisations(monkeypatch)
    cert = certify(state.x, forces, H, tolerance=1e-8, zero_tol=tau)
    assert cert.kind == "minimum" and cert.zero_modes == floppy
    assert _counted(calls)[0] >= 1 and _counted(calls)[1] == 2


class _Identity:
    """A useless "approximate inverse": the near-null iteration with it finds nothing.
    Counts the certificate's calls to ``release``."""

    released = 0

    def solve(self, b):
        return np.array(b, dtype=float)

    def release(self):
        self.released += 1


def test_newtons_factor_serves_the_certificate_of_a_rigid_minimum(monkeypatch):
    """Given an approximate inverse (Newton's factor of H + mu I, mu = 1e-6 of the largest
    diagonal element, as :func:`minimize` damps its forced step), the certificate of a
    rigid minimum factorises only the pinned submatrix: one Cholesky, the same counts as
    without it. So it does with a useless one (the identity): the rigid modes are known,
    and there is no floppy mode to find. A saddle stays a saddle."""
    from scipy import sparse

    from openmm_chain.factorize import cholesky

    for chain in (_rigid(2, 1), _rigid(3, 2)):
        state = relax(chain, engine="reference")
        H = hessian_nd(chain, state.x).tocsc()
        forces = energy_and_forces_nd(chain, state.x)[1]
        tau = state.certificate.zero_tol
        eye = sparse.identity(H.shape[0], format="csc")
        newton = cholesky(H + 1e-6 * abs(H.diagonal()).max() * eye)
        plain = certify(state.x, forces, H, tolerance=1e-8, zero_tol=tau)
        assert plain.kind == "minimum"
        for solver in (newton, _Identity()):
            calls = _count_factorisations(monkeypatch)
            cert = certify(state.x, forces, H, tolerance=1e-8, zero_tol=tau, solver=solver)
            assert cert.kind == "minimum" and cert.zero_modes == plain.zero_modes
            assert _counted(calls) == (1, 0)
        # consumed: released before the pinned factorisation, so it cannot solve again
        assert solver.released >= 1
        with pytest.raises(RuntimeError, match="released"):
            newton.solve(np.ones(H.shape[0]))
        newton = cholesky(H + 1e-6 * abs(H.diagonal()).max() * eye)
        q = rigid_modes(state.x)[:, 0]
        bent = sparse.csc_matrix(H.toarray() - 2 * tau * np.outer(q, q))
        cert = certify(state.x, forces, bent, tolerance=1e-8, zero_tol=tau,
                       want_escape=False, solver=newton)
        assert cert.kind == "saddle" and cert.negative_modes == 1


def test_a_floppy_minimum_is_certified_with_newtons_factor(monkeypatch):
    """The tree of the floppy test (48 floppy modes), certified with Newton's factor at a
    point next to the minimum (the Hessian of the minimum with its entries perturbed,
    shifted by a fraction of its largest diagonal element): the counts of the dense
    spectrum with one Cholesky of its own, from entries perturbed by 1e-9 (the factor's
    Hessian 0.07 zero_tol from H) to 1e-3 (6.5e4 zero_tol: its near-null subspace far
    from H's, which the preconditioned iteration still finds). With the identity, the
    proof does not go through with it and the certificate factorises H + zero_tol I
    itself: the same counts with two or three Choleskys. What it proves never rests on
    the solver."""
    from scipy import sparse

    from openmm_chain.factorize import cholesky

    chain, state, H, forces, tau = _relaxed_tree(50)
    ev = np.linalg.eigvalsh(H.toarray())
    floppy = int(np.sum(ev < tau)) - 3
    assert floppy > 8
    def factor_near(rel, shift):
        near = H.copy()
        near.data *= 1.0 + rel * np.random.default_rng(2).standard_normal(near.nnz)
        near = 0.5 * (near + near.T)
        assert abs(near - H).sum(axis=0).max() > 1e4 * tau or rel < 1e-3
        return cholesky(near + shift * abs(H.diagonal()).max()
                        * sparse.identity(H.shape[0], format="csc"))

    for solver, good in ((factor_near(1e-9, 1e-6), True), (_Identity(), False),
                         (factor_near(1e-6, 1e-6), True), (factor_near(1e-3, 1e-2), True)):
        calls = _count_factorisations(monkeypatch)
        cert = certify(state.x, forces, H, tolerance=1e-8, zero_tol=tau, solver=solver)
        assert cert.kind == "minimum" and cert.zero_modes == floppy
        # a poor solver: its own plus the pinned one, and a pinned one that failed
        # where the solver's subspace passed Kahan's test but missed modes
        assert _counted(calls)[0] == 1 if good else _counted(calls)[0] in (2, 3)
        assert _counted(calls)[1] == 0


class _Broken(_Identity):
    """A solver that breaks down (NaN)."""

    def solve(self, b):
        return np.full(np.shape(b), np.nan)


def test_the_solver_is_released_on_every_path_and_a_broken_one_proves_nothing():
    """Released where the springs send the certificate to the inertia counts at once
    (a tree: Maxwell's count, 78 floppy modes) as where the near-null iteration runs; a
    solver that answers NaN leaves the certificate to its own factorisation, with the
    counts of the dense spectrum."""
    chain, state, H, forces, tau = _relaxed_tree(80)
    floppy = int(np.sum(np.linalg.eigvalsh(H.toarray()) < tau)) - 3
    for springs in (chain.m, None):
        for solver in (_Identity(), _Broken()):
            cert = certify(state.x, forces, H, tolerance=1e-8, zero_tol=tau,
                           springs=springs, solver=solver)
            assert cert.kind == "minimum" and cert.zero_modes == floppy
            assert solver.released >= 1


def test_relax_hands_newtons_factor_to_the_certificate(monkeypatch):
    """A relaxation (either engine: the one driver) certifies its minimum with one
    factorisation of its own beside Newton's, which the minimiser keeps only when asked
    for (it holds the whole factor)."""
    from openmm_chain.engine_nd import default_tolerance_nd
    from openmm_chain.minimize import minimize
    from openmm_chain.potentials import NdEnergy

    chain = _rigid(3, 1)
    calls = _count_factorisations(monkeypatch)
    state = relax(chain, engine="reference")
    assert state.certificate.kind == "minimum" and state.info["factorizations"] >= 1
    assert _counted(calls) == (1, 0)
    energy = NdEnergy(chain)
    tol = default_tolerance_nd(chain)
    for keep in (False, True):
        res = minimize(np.asarray(chain.x0, float), energy, energy.hessian,
                       tolerance=tol, switch=tol, max_step=chain.cutoff, keep_factor=keep)
        assert res.converged and res.factorizations >= 1
        assert (res.factor is not None) == keep
    assert hasattr(res.factor, "solve")


def test_too_few_pinned_rows_fail_the_interlacing_test():
    """The interlacing test is not fooled by a subspace that misses a near-null mode:
    with one floppy mode left out of Q, the pinned submatrix keeps an eigenvalue below
    zero_tol and its Cholesky factorisation fails; with all of them it succeeds."""
    from openmm_chain.certify import _at_most_below

    chain, state, H, forces, tau = _relaxed_tree(50)
    ev, vec = np.linalg.eigh(H.toarray())
    near = vec[:, ev < tau]
    order = fill_reducing_order(H, 2)
    assert _at_most_below(H, near, order, tau)
    assert not _at_most_below(H, near[:, 1:], order, tau)
    assert not _at_most_below(H, near[:, :-1], order, tau)


def test_an_eigenvalue_hidden_in_a_cluster_just_above_zero_tol_is_still_counted():
    """An eigenvalue at 0.999 zero_tol hidden in a cluster at 1.001 zero_tol: Kahan's
    bound holds on the 3 exact null vectors alone, but the pinned Cholesky without it
    fails, so those 3 are never reported; the Cholesky counts (the iteration separates
    it) and the inertia counts both find all 4 below zero_tol. And 80 eigenvalues at
    500-750 zero_tol, more than the block can hold, are not taken for floppy modes."""
    from scipy import sparse

    from openmm_chain.certify import (
        _at_most_below,
        _counts_by_cholesky,
        _counts_by_inertia,
        _kahan_test,
        _product_roundoff,
    )

    tau = 1e-8
    diag = np.r_[np.zeros(3), 0.999 * tau, np.full(30, 1.001 * tau), np.linspace(1, 2, 166)]
    H = sparse.diags(diag).tocsc()
    Q = np.eye(200)[:, :3]
    order = np.random.default_rng(0).permutation(200)
    assert _kahan_test(sparse.csr_matrix(H), Q, tau, _product_roundoff(sparse.csr_matrix(H)))[0]
    assert not _at_most_below(H, Q, order, tau)
    assert _counts_by_cholesky(Q, H, order, tau) == (0, 4)
    assert _counts_by_inertia(H, order, tau) == (0, 4)
    diag[3] = 1.001 * tau  # without the hidden one: proven by Cholesky, 3 below zero_tol
    assert _counts_by_cholesky(Q, sparse.diags(diag).tocsc(), order, tau) == (0, 3)
    soft = np.r_[np.zeros(3), 500 * tau * np.linspace(1, 1.5, 80), np.linspace(1, 2, 300)]
    Q = np.eye(soft.size)[:, :3]
    order = np.random.default_rng(1).permutation(soft.size)
    assert _counts_by_cholesky(Q, sparse.diags(soft).tocsc(), order, tau) == (0, 3)


def test_cholesky_solves_and_refuses_indefinite_matrices():
    from scipy import sparse

    rng = np.random.default_rng(2)
    A = sparse.random(60, 60, density=0.08, random_state=3)
    A = (A + A.T).tocsc()
    lo = float(np.linalg.eigvalsh(A.toarray())[0])
    b = rng.normal(size=(60, 3))
    for order in (None, fill_reducing_order(A)):
        f = cholesky(A + (1e-3 - lo) * sparse.identity(60), order)
        np.testing.assert_allclose((A + (1e-3 - lo) * sparse.identity(60)) @ f.solve(b), b,
                                   atol=1e-9)
        assert f.solve(b[:, 0]).shape == (60,)
        assert cholesky(A + (-1e-3 - lo) * sparse.identity(60), order) is None
        # the SciPy-only twin answers the same question
        g = positive_ldl(A + (1e-3 - lo) * sparse.identity(60), order)
        np.testing.assert_allclose(g.solve(b[:, 0]), f.solve(b[:, 0]), rtol=1e-8)
        assert positive_ldl(A + (-1e-3 - lo) * sparse.identity(60), order) is None


def test_newton_is_blind_to_who_factorises(tri_chain):
    """Newton with CHOLMOD's Cholesky and with SciPy's SuperLU LDL^T (positive pivots)
    takes the same steps to round-off and reaches the same point."""
    from openmm_chain.minimize import newton
    from openmm_chain.potentials import NdEnergy

    ev = NdEnergy(tri_chain)
    x = tri_chain.x0 * 0.97
    runs = [newton(x, ev, ev.hessian, tolerance=1e-9 * tri_chain.force_scale,
                   max_step=tri_chain.cutoff, factor=f) for f in (cholesky, positive_ldl)]
    assert all(r.converged for r in runs)
    assert runs[0].iterations == runs[1].iterations
    np.testing.assert_allclose(runs[0].x, runs[1].x, atol=1e-9 * tri_chain.spacing)


def test_laplacian_preconditioner_solves_the_shifted_laplacian(tri_chain):
    from scipy import sparse
    from scipy.sparse import linalg as sla

    from openmm_chain.engine_nd import spring_preconditioner

    k = tri_chain.gamma / tri_chain.rest_length
    i, j = tri_chain.edges.T
    n = tri_chain.n
    W = sparse.coo_matrix((np.r_[k, k], (np.r_[i, j], np.r_[j, i])), shape=(n, n)).toarray()
    P = np.diag(W.sum(axis=1) + 1e-2 * k.mean()) - W
    g = np.random.default_rng(4).normal(size=(n, 2))
    want = np.column_stack([sla.spsolve(sparse.csc_matrix(P), g[:, a]) for a in range(2)])
    np.testing.assert_allclose(spring_preconditioner(tri_chain)(g.ravel()), want.ravel(),
                               rtol=1e-10, atol=1e-12)


def test_newton_polishes_past_the_tolerance_when_asked(tri_chain):
    """A point already within the tolerance: min_iterations=1 still takes a Newton step,
    which lands far below the tolerance (quadratic convergence from a small damping)."""
    from openmm_chain.minimize import newton
    from openmm_chain.potentials import NdEnergy

    state = relax(tri_chain, engine="reference")
    ev = NdEnergy(tri_chain)
    x = state.x + 1e-6 * np.random.default_rng(5).normal(size=state.x.shape)
    fmax = float(np.abs(ev(x)[1]).max())
    lazy = newton(x, ev, ev.hessian, tolerance=2 * fmax)
    assert lazy.iterations == 0 and lazy.converged
    polished = newton(x, ev, ev.hessian, tolerance=2 * fmax, min_iterations=1, damping=1e-6)
    assert polished.converged and polished.iterations >= 1
    assert polished.max_force < 1e-3 * fmax


def test_rigid_modes_rank():
    rng = np.random.default_rng(1)
    assert rigid_modes(rng.normal(size=(10, 2))).shape == (20, 3)
    assert rigid_modes(rng.normal(size=(10, 3))).shape == (30, 6)
    line = np.zeros((10, 3))
    line[:, 0] = np.arange(10.0)
    assert rigid_modes(line).shape == (30, 5)


# ------------------------------------------------------------------------- larger


@pytest.mark.slow
@pytest.mark.parametrize("dim", [2, 3])
def test_rigid_networks_reach_the_same_minimum_larger(dim):
    g, pos = triangular_patch(1000) if dim == 2 else fcc_patch(864)
    chain = make_chain(g, 0.2, x0=pos, rng=4)
    ref = relax(chain, engine="reference")
    omm = relax(chain, engine="openmm")
    assert ref.converged and omm.converged
    assert kabsch_rmsd(ref.x, omm.x) < 1e-5 * chain.spacing
    assert omm.energy == pytest.approx(ref.energy, rel=1e-9)


GPUS = [name for name in ("CUDA", "OpenCL")
        if name in {openmm.Platform.getPlatform(i).getName()
                    for i in range(openmm.Platform.getNumPlatforms())}]


@pytest.mark.gpu
@pytest.mark.skipif(not GPUS, reason="no OpenMM CUDA or OpenCL platform")
@pytest.mark.parametrize("dim", [2, 3])
def test_gpu_engine_nd(dim):
    chain = _rigid(dim, 3)
    ref = relax(chain, engine="reference")
    omm = relax(chain, engine="openmm", platform=GPUS[0])
    assert omm.converged and omm.info["polish_forces"] == "openmm"
    assert kabsch_rmsd(ref.x, omm.x) < 1e-5 * chain.spacing
    if dim == 2:
        assert omm.info["lem_z_max"] == 0.0


@pytest.mark.parametrize("bad, match", [
    ({"tolerance": -1.0}, "tolerance"), ({"tolerance": 0.0}, "tolerance"),
    ({"tolerance": float("nan")}, "tolerance"), ({"max_iterations": 0}, "max_iterations"),
    ({"max_iterations": -3}, "max_iterations"),
])
def test_relax_checks_tolerance_and_limit_in_2d_too(tri_chain, bad, match):
    """One door for every dimension: a 2D chain's tolerance and iteration limit are
    checked like a 1D chain's, not passed on to label a true minimum 'not stationary'."""
    with pytest.raises(ValueError, match=match):
        relax(tri_chain, engine="reference", **bad)


def test_max_iterations_bounds_both_stages_together(tri_chain):
    """The limit is a total: a budget of 3 iterations cannot reach a certified minimum
    from the prestrained start, and the state says so."""
    state = relax(tri_chain, engine="reference", max_iterations=3)
    assert state.iterations <= 3
    assert not state.converged


# ------------------------------------------------------------ the one door in 2D/3D


class _Progress(Reporter):
    def __init__(self):
        self.calls, self.finished = [], None

    def progress(self, stage, done, total, text=""):
        self.calls.append((stage, done))

    def finish(self, state):
        self.finished = state


@pytest.mark.parametrize("engine, options", [
    ("reference", {}), ("openmm", {"platform": "Reference"}),
    ("openmm", {"platform": "Reference", "steps": 50}),
    ("openmm", {"platform": "Reference", "steps": 120, "report_interval": 50}),
])
def test_reporters_get_the_frames_of_a_2d_relaxation(tri_chain, engine, options):
    """2D/3D relaxations go through the same door as 1D: reporters get the start, each
    iteration of the minimiser and the final state, and the numbers do not change."""
    frames, progress = FrameReporter(), _Progress()
    state = relax(tri_chain, engine=engine, reporters=[frames, progress,
                                                       ProgressReporter(bar=False)],
                  **options)
    bare = relax(tri_chain, engine=engine, **options)
    assert state.converged and progress.finished is state
    assert frames.positions.shape[1:] == (tri_chain.n, 2)
    assert len(frames.stages) > state.iterations > 2
    assert frames.stages[0] == "start" and frames.stages[-1] == "final"
    assert ("dynamics" in frames.stages) == bool(options.get("steps"))
    assert set(frames.stages[1:-1]) <= {"dynamics", "minimize"}
    assert np.all(np.diff(frames.times) > 0)
    np.testing.assert_array_equal(frames.positions[0], tri_chain.x0)
    np.testing.assert_array_equal(frames.positions[-1], state.x)
    # the dynamics send a frame every report_interval steps (and at their end)
    steps, every = options.get("steps", 0), options.get("report_interval", 50)
    assert frames.stages.count("dynamics") == -(-steps // every)
    assert progress.calls and {s for s, _ in progress.calls} == \
        ({"minimize", "dynamics"} if steps else {"minimize"})
    np.testing.assert_array_equal(state.x, bare.x)
    assert (state.energy, state.max_force, state.iterations) == \
        (bare.energy, bare.max_force, bare.iterations)


def test_the_shared_check_builds_2d_states(tri_chain):
    """The 2D engines return an EngineResult; check_result judges it on its own NumPy
    forces: held to a tolerance below the force reached, a certified minimum is not
    converged, and the state says why."""
    from dataclasses import replace

    from openmm_chain.engine_nd import run_reference_nd

    result = run_reference_nd(tri_chain)
    assert result.certificate.is_minimum
    state = check_result(tri_chain, result, engine="reference", wall_time=0.0)
    assert state.converged and state.failure is None and state.ordered is True
    assert state.energy == energy_and_forces_nd(tri_chain, result.x)[0]
    assert state.zero_modes == result.zero_modes and state.certificate is result.certificate
    strict = replace(result, tolerance=0.5 * state.max_force)
    failed = check_result(tri_chain, strict, engine="reference", wall_time=0.0)
    assert not failed.converged and failed.certificate.is_minimum
    assert failed.failure.startswith(f"max force {state.max_force:.3e} > tolerance "
                                     f"{0.5 * state.max_force:.3e} kJ/mol/nm")
    # through relax: a tolerance no engine can reach is reported, or raised
    state = relax(tri_chain, engine="reference", tolerance=1e-25, max_iterations=50)
    assert not state.converged and state.max_force > 1e-25
    assert state.failure.startswith("max force") and "> tolerance 1.000e-25" in state.failure
    with pytest.raises(ConvergenceError, match=r"max force .* > tolerance 1\.000e-25 "
                                               r"kJ/mol/nm .*try max_iterations=100"):
        relax(tri_chain, engine="reference", tolerance=1e-25, max_iterations=50,
              raise_on_failure=True)


def test_openmm_nd_is_reproducible_run_to_run():
    """Seeds make every number reproducible: at dmax 0.9 minima are not unique, so the
    engine runs the CPU platform on one thread by default (threaded force sums differ
    in the last bits between runs and can lead to another minimum)."""
    g, pos = triangular_patch(200)
    chain = make_chain(diluted(g, 4.5, rng=3), 0.9, x0=pos, rng=4)
    a = relax(chain, engine="openmm", platform="CPU")
    b = relax(chain, engine="openmm", platform="CPU")
    assert a.converged and b.converged
    assert np.array_equal(a.x, b.x) and a.energy == b.energy


def test_set_cpu_threads_rule(monkeypatch):
    from openmm_chain.openmm_engine import set_cpu_threads

    monkeypatch.delenv("OPENMM_CPU_THREADS", raising=False)
    props = {}
    set_cpu_threads(props, "CPU", None, one_thread=True)
    assert props == {"Threads": "1"}
    props = {}
    set_cpu_threads(props, "CPU", None, one_thread=False)
    assert props == {}
    monkeypatch.setenv("OPENMM_CPU_THREADS", "2")
    props = {}
    set_cpu_threads(props, "CPU", None, one_thread=True)
    assert props == {}
    set_cpu_threads(props, "CPU", 3, one_thread=True)
    assert props == {"Threads": "3"}
    with pytest.raises(ValueError, match="threads: only the CPU platform"):
        set_cpu_threads({}, "Reference", 2, one_thread=True)


def test_newton_takes_over_when_the_lbfgs_budget_is_spent(tri_chain):
    """An L-BFGS stage that has not reached its force after lbfgs_iterations hands over
    to Newton (it once crept on for 1e5 iterations on floppy 3D networks, uncertified)."""
    from openmm_chain.minimize import minimize
    from openmm_chain.potentials import NdEnergy

    ev = NdEnergy(tri_chain)
    tol = 1e-9 * tri_chain.force_scale
    res = minimize(tri_chain.x0, ev, ev.hessian, tolerance=tol, switch=tol,
                   lbfgs_iterations=5, max_step=tri_chain.cutoff)
    assert res.converged and res.max_force <= tol and res.factorizations > 0
    assert res.iterations > 5


def test_the_escape_direction_is_the_same_run_to_run():
    """lowest_eigenpair gives the same vector, bit for bit, however often it is called
    (ARPACK's random start vector made a saddle escape, and the minimum after it, differ
    between runs of the same seed)."""
    from scipy import sparse

    from openmm_chain.certify import lowest_eigenpair

    rng = np.random.default_rng(3)
    A = sparse.random(300, 300, density=0.02, random_state=4)
    H = (A + A.T + sparse.diags(rng.uniform(0.5, 2.0, 300))).tocsc()
    lowest = float(np.linalg.eigvalsh(H.toarray())[0])
    first = lowest_eigenpair(H, lowest + 1e-3)
    for _ in range(3):
        again = lowest_eigenpair(H, lowest + 1e-3)
        assert again[0] == first[0]
        np.testing.assert_array_equal(again[1], first[1])
    assert first[0] == pytest.approx(lowest, rel=1e-9)


def _laplacian_energy(n=30, d=2, seed=0):
    """A convex quadratic (a weighted graph Laplacian ⊗ I_d): evaluator, Hessian, start."""
    from scipy import sparse

    rng = np.random.default_rng(seed)
    W = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            if j == i + 1 or rng.random() < 0.1:
                W[i, j] = W[j, i] = rng.uniform(1, 100)
    K = np.kron(np.diag(W.sum(1)) - W, np.eye(d))

    def evaluate(x):
        g = K @ x.ravel()
        return 0.5 * float(x.ravel() @ g), -g.reshape(x.shape)

    x0 = rng.normal(0, 1, (n, d))
    return evaluate, (lambda x: sparse.csc_matrix(K)), x0 - x0.mean(0)


def test_minimize_never_calls_a_budget_cut_state_converged():
    """A budget spent just as L-BFGS reaches its switch force (far above the tolerance)
    is max_iterations, not converged; a converged start with no budget is converged."""
    from openmm_chain.minimize import lbfgs, minimize

    evaluate, hessian, x0 = _laplacian_energy()
    first = lbfgs(x0, evaluate, tolerance=1e-2)
    res = minimize(x0, evaluate, hessian, tolerance=1e-8, switch=1e-2,
                   max_iterations=first.iterations)
    assert res.max_force > 1e-8 and res.status == "max_iterations" and not res.converged
    done = minimize(np.zeros_like(x0), evaluate, hessian, tolerance=1e-8, switch=0,
                    max_iterations=0)
    assert done.converged


def test_a_newton_step_that_raises_the_force_does_not_undo_convergence():
    """On a floppy 3D network the forced Newton step after a converged L-BFGS lowers the
    energy but raises max |F| above the tolerance; with no budget left to recover, the
    point L-BFGS had converged at is returned, converged (it returned the worse one)."""
    from openmm_chain.engine_nd import spring_preconditioner
    from openmm_chain.minimize import lbfgs, minimize
    from openmm_chain.potentials import NdEnergy

    g, pos = fcc_patch(150)
    chain = make_chain(diluted(g, 6.0, rng=0), 0.9, x0=pos, rng=0)
    ev, tol = NdEnergy(chain), 1e-6
    P = spring_preconditioner(chain)
    first = lbfgs(chain.x0, ev, tolerance=tol, max_iterations=20000, max_step=chain.cutoff,
                  precondition=P)
    assert first.max_force <= tol
    res = minimize(chain.x0, NdEnergy(chain), ev.hessian, tolerance=tol, switch=tol,
                   max_iterations=first.iterations + 1, max_step=chain.cutoff,
                   precondition=P)
    assert res.converged and res.max_force <= tol


def test_lbfgs_judges_steps_by_the_slope_where_the_energy_is_at_round_off(monkeypatch):
    """A quadratic whose energy carries round-off of a long sum (1e6 plus an error of
    1e-9 that grows with every evaluation, below ROUNDOFF * |E|): once the energy
    changes of good steps are smaller than it, the Armijo test rejects them all and
    L-BFGS stalled (here at max |F| ~1e-4); the approximate Wolfe conditions on the slope
    accept them, and it reaches the tolerance, at the minimum of the clean energy."""
    import sys

    from openmm_chain.minimize import lbfgs

    minimize_module = sys.modules["openmm_chain.minimize"]
    evaluate, _, x0 = _laplacian_energy()
    count = [0]

    def offset(x):
        count[0] += 1
        e, f = evaluate(x)
        return 1e6 + e + 1e-9 * count[0], f

    res = lbfgs(x0, offset, tolerance=1e-9)
    assert res.status == "converged" and res.max_force <= 1e-9
    plain = lbfgs(x0, evaluate, tolerance=1e-9)
    np.testing.assert_allclose(res.x, plain.x, rtol=0, atol=1e-8)
    monkeypatch.setattr(minimize_module, "_slope_decrease", lambda new, old: False)
    count[0] = 0
    stalled = lbfgs(x0, offset, tolerance=1e-9)
    assert stalled.status == "stalled" and stalled.max_force > 1e-8


def test_approximate_wolfe_window_and_the_round_off_guards():
    """The slope window is Hager-Zhang's (delta 0.1, sigma 0.9) for slope -1: -0.95 and
    0.85 are outside it, -0.5 and 0.7 inside; a step is judged by it only where the
    predicted decrease is below round-off and the energy rose by no more than that."""
    from openmm_chain.minimize import _acceptable, _slope_decrease

    assert not _slope_decrease(-0.95, -1.0) and not _slope_decrease(0.85, -1.0)
    assert _slope_decrease(-0.5, -1.0) and _slope_decrease(0.7, -1.0)
    energy, roundoff = 1e6, 1e-6
    inside, outside = (lambda: -0.5e-8), (lambda: 0.85e-8)
    # a clear Armijo decrease is accepted whatever the slope there
    assert _acceptable(energy, energy - 1.0, 1.0, -1.0, roundoff, outside)
    # at round-off (predicted decrease 1e-8 < 1e-6): the slope decides
    assert _acceptable(energy, energy + 0.5e-6, 1.0, -1e-8, roundoff, inside)
    assert not _acceptable(energy, energy + 0.5e-6, 1.0, -1e-8, roundoff, outside)
    # an energy jump of 10x the round-off is refused even with the slope in the window
    assert not _acceptable(energy, energy + 1e-5, 1.0, -1e-8, roundoff, inside)
    # above round-off (predicted decrease 1e-3 > 1e-6) only the Armijo test counts
    assert not _acceptable(energy, energy + 0.5e-6, 1.0, -1e-3, roundoff, inside)


def test_a_saddle_hidden_in_a_soft_subspace_is_not_certified():
    """Eigenvalues 3 x 0 (rigid), 5 floppy within +-tau/2, one at -1.1 tau and five at
    3.1 tau: a saddle with one negative mode and 5 floppy ones. (Written for the
    one-LDL^T certificate, where (H - tau I)^-1 mixed the -1.1 tau and 3.1 tau modes and
    only Kahan's residual refused the bound; now the Cholesky factor of H + tau I does
    not exist, and the inertia counts say saddle. Kahan's role is pinned by
    test_kahan_bound_refuses_a_negative_mode.)"""
    from scipy import sparse

    from openmm_chain.certify import rigid_modes

    rng = np.random.default_rng(0)
    n, d = 60, 2
    x = rng.standard_normal((n, d))
    R = rigid_modes(x)
    N = n * d
    U = np.linalg.qr(np.column_stack([R, rng.standard_normal((N, N - 3))]))[0]
    tau = 1e-7
    lam = np.concatenate([np.zeros(3), rng.uniform(-0.5, 0.5, 5) * tau, [-1.1 * tau],
                          np.full(5, 3.1 * tau), rng.uniform(0.5, 2, N - 14)])
    H = (U * lam) @ U.T
    H = sparse.csc_matrix(0.5 * (H + H.T))
    cert = certify(x, np.zeros((n, d)), H, tolerance=1e-8, zero_tol=tau, want_escape=False)
    assert cert.kind == "saddle" and cert.negative_modes == 1 and cert.zero_modes == 5


def test_kahan_bound_refuses_a_negative_mode():
    """Kahan's bound on a subspace that holds an eigenvector at -2 tau (with the exact
    null vectors) refuses [-tau, tau); on the null vectors alone it accepts; and an
    eigenvalue at -1.5 tau (between -2 tau and -tau: a shift of H + 2 tau I would pass
    it) leaves no Cholesky factor of H + tau I, so the Cholesky counts give up."""
    from scipy import sparse

    from openmm_chain.certify import _counts_by_cholesky, _kahan_test, _product_roundoff

    rng = np.random.default_rng(3)
    N, tau = 120, 1e-7
    U = np.linalg.qr(rng.standard_normal((N, N)))[0]
    for bad in (-2.0 * tau, -1.5 * tau):
        lam = np.concatenate([np.zeros(3), [bad], rng.uniform(0.5, 2, N - 4)])
        H = sparse.csr_matrix(0.5 * ((U * lam) @ U.T + ((U * lam) @ U.T).T))
        scale = _product_roundoff(H)
        assert _kahan_test(H, U[:, :3], tau, scale)[0]
        assert not _kahan_test(H, U[:, :4], tau, scale)[0]
        assert _counts_by_cholesky(U[:, :3], H, np.arange(N), tau) is None



@pytest.mark.parametrize("n", [6, 8, 16, 43])
@pytest.mark.parametrize("floppy", [0, 2])
def test_the_cholesky_counts_of_exact_zeros_in_small_and_larger_systems(n, floppy):
    """Exact zero eigenvalues beside 3 rigid modes, in systems smaller than the
    iteration's block (n - 3 < 8 dimensions left) and larger: the counts, with an exact
    solver (the certificate's own factor, which amplifies the zeros 1e8 times over the
    rest: the orthonormalisation must keep the rest) and with a shifted one."""
    from scipy import sparse

    from openmm_chain.certify import _counts_by_cholesky
    from openmm_chain.factorize import cholesky

    tau = 1e-8
    diag = np.r_[np.zeros(3 + floppy), np.linspace(1, 2, n - 3 - floppy)]
    H = sparse.diags(diag).tocsc()
    Q = np.eye(n)[:, :3]
    order = np.arange(n)
    shifted = cholesky(H + 1e-6 * sparse.identity(n, format="csc"))
    assert _counts_by_cholesky(Q, H, order, tau) == (0, 3 + floppy)
    assert _counts_by_cholesky(Q, H, order, tau, solver=shifted) == (0, 3 + floppy)


def test_beside_is_an_orthonormal_basis_of_what_lies_outside_the_blocks():
    """:func:`_beside`: orthonormal, orthogonal to the blocks, spanning the part of the
    columns outside them, never more directions than columns; it keeps the directions
    a solve with (H + tau I)^-1 leaves 1e8 times smaller than the near-null ones, and
    drops what is only round-off."""
    from openmm_chain.certify import _beside

    rng = np.random.default_rng(0)
    n = 500
    P = np.linalg.qr(rng.standard_normal((n, 6)))[0]
    X = np.linalg.qr(rng.standard_normal((n, 6)) - P @ (P.T @ rng.standard_normal((n, 6))))[0]
    X = np.linalg.qr(X - P @ (P.T @ X))[0]
    cases = {
        "random": rng.standard_normal((n, 10)),
        "amplified": (rng.standard_normal((n, 2)) @ rng.standard_normal((2, 8)) * 1e8
                      + rng.standard_normal((n, 8))),
        "graded": rng.standard_normal((n, 10)) * np.logspace(0, -12, 10),
        "mostly inside": P @ rng.standard_normal((6, 8)) + 1e-9 * rng.standard_normal((n, 8)),
        "repeated": np.repeat(rng.standard_normal((n, 3)), 3, axis=1),
    }
    for name, M in cases.items():
        B = _beside([P, X], M)
        k = B.shape[1]
        assert k <= M.shape[1], name
        np.testing.assert_allclose(B.T @ B, np.eye(k), atol=1e-13, err_msg=name)
        assert np.abs(np.hstack([P, X]).T @ B).max() < 1e-13, name
        outside = M - P @ (P.T @ M) - X @ (X.T @ M)
        left = outside - B @ (B.T @ outside)
        assert np.linalg.norm(left) <= 1e-6 * np.linalg.norm(outside), name
    assert _beside([P, X], cases["repeated"]).shape[1] == 3
    assert _beside([P, X], cases["amplified"]).shape[1] == 8
    assert _beside([P], P @ rng.standard_normal((6, 4))).shape[1] == 0  # only round-off
    assert _beside([np.empty((n, 0))], np.empty((n, 0))).shape == (n, 0)
