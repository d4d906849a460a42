"""The 2D/3D assembly of the laws: energy, forces and the analytic Hessian against finite
differences (contacts active), Newton's third law, no torque, the pair search."""

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from openmm_chain.chain import Chain
from openmm_chain.potentials import (
    energy_and_forces_nd,
    hessian_nd,
    pairs_within_nd,
    repulsion_energy,
    spring_energy,
)


def _jammed(chain, scale, seed):
    """Positions with several pairs inside the cutoff and none within 1 % of it (so a
    finite-difference stencil never crosses the cutoff, where U'' jumps)."""
    rng = np.random.default_rng(seed)
    for _ in range(200):
        x = chain.x0 * scale + rng.normal(0.0, 2.0, chain.x0.shape)
        r = pdist(x)
        inside = r < chain.cutoff
        near = np.abs(r - chain.cutoff) < 0.01 * chain.cutoff
        if inside.sum() >= 3 and not near.any() and r.min() > 1.0:
            return x
    raise AssertionError("no jammed configuration found")


def _richardson(fun, x, h):
    """Central differences of ``fun`` (scalar or vector valued) in every coordinate of
    ``x``, Richardson-extrapolated from h and h/2 (error O(h^4))."""
    flat = x.ravel()
    out = []
    for k in range(flat.size):
        def diff(step, k=k):
            xp, xm = flat.copy(), flat.copy()
            xp[k] += step
            xm[k] -= step
            return (np.asarray(fun(xp.reshape(x.shape))) - np.asarray(fun(xm.reshape(x.shape)))) \
                / (2 * step)
        d1, d2 = diff(h), diff(h / 2)
        out.append((4 * d2 - d1) / 3)
    return np.array(out)


@pytest.mark.parametrize("which", ["tri_chain", "fcc_chain"])
def test_forces_and_hessian_match_finite_differences(which, request):
    chain = request.getfixturevalue(which)
    x = _jammed(chain, 0.7, seed=3)
    pi, pj = pairs_within_nd(x, chain.cutoff)
    assert pi.size >= 3  # contacts active
    energy, forces = energy_and_forces_nd(chain, x)
    # energy by hand
    i, j = chain.edges.T
    r = np.linalg.norm(x[j] - x[i], axis=1)
    rp = np.linalg.norm(x[pj] - x[pi], axis=1)
    by_hand = spring_energy(r, chain.rest_length, chain.gamma).sum() \
        + repulsion_energy(rp, chain.eps, chain.cutoff).sum()
    assert energy == pytest.approx(by_hand, rel=1e-14)
    fd = -_richardson(lambda y: energy_and_forces_nd(chain, y)[0], x, 1e-3)
    scale = np.abs(forces).max()
    assert np.abs(fd - forces.ravel()).max() <= 1e-10 * scale
    H = hessian_nd(chain, x)
    assert H.shape == (x.size, x.size)
    assert abs(H - H.T).max() <= 1e-15 * abs(H).max()  # summation order only
    fd_h = -_richardson(lambda y: energy_and_forces_nd(chain, y)[1].ravel(), x, 1e-4)
    Hd = H.toarray()
    assert np.abs(fd_h - Hd).max() <= 1e-10 * np.abs(Hd).max()


@pytest.mark.parametrize("which", ["tri_chain", "fcc_chain"])
def test_newtons_third_law_and_no_torque(which, request):
    chain = request.getfixturevalue(which)
    x = _jammed(chain, 0.7, seed=4)
    _, f = energy_and_forces_nd(chain, x)
    scale = np.abs(f).max()
    assert np.abs(f.sum(axis=0)).max() <= 1e-12 * scale * chain.n
    c = x - x.mean(axis=0)
    if chain.dim == 2:
        torque = np.sum(c[:, 0] * f[:, 1] - c[:, 1] * f[:, 0])
    else:
        torque = np.cross(c, f).sum(axis=0)
    assert np.abs(torque).max() <= 1e-12 * scale * np.abs(c).max() * chain.n
    # translations are in the Hessian's null space at any x
    H = hessian_nd(chain, x)
    for a in range(chain.dim):
        t = np.zeros_like(x)
        t[:, a] = 1.0
        assert np.abs(H @ t.ravel()).max() <= 1e-12 * abs(H).max()


def test_zero_prestrain_start_is_force_free(tri_chain):
    zero = tri_chain.with_delta(np.zeros(tri_chain.m))
    energy, f = energy_and_forces_nd(zero, zero.x0)
    assert energy == 0.0  # no pair starts inside the cutoff, every spring at rest
    assert np.abs(f).max() <= 1e-14


def test_pairs_within_nd_is_complete_and_exact():
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 20, (200, 3))
    i, j = pairs_within_nd(x, 3.0)
    d = np.linalg.norm(x[:, None] - x[None], axis=2)
    want = {(a, b) for a, b in zip(*np.nonzero(np.triu(d < 3.0, 1)))}
    assert set(zip(i.tolist(), j.tolist())) == want
    assert np.all(i < j)
    # a pair at exactly rc is not inside
    i, j = pairs_within_nd(np.array([[0.0, 0.0], [3.0, 0.0]]), 3.0)
    assert i.size == 0


def test_extra_pairs_change_nothing(tri_chain):
    x = _jammed(tri_chain, 0.7, seed=5)
    wide = pairs_within_nd(x, 2 * tri_chain.cutoff)
    e1, f1 = energy_and_forces_nd(tri_chain, x)
    e2, f2 = energy_and_forces_nd(tri_chain, x, pairs=wide)
    assert e1 == pytest.approx(e2, rel=1e-14)
    np.testing.assert_allclose(f1, f2, rtol=0, atol=1e-13 * np.abs(f1).max())
    assert abs(hessian_nd(tri_chain, x) - hessian_nd(tri_chain, x, pairs=wide)).max() \
        <= 1e-14 * abs(hessian_nd(tri_chain, x)).max()


def test_spring_block_formula():
    # one spring along x in 2D, stretched: the block is k diag(1, 1 - l/r)
    chain = Chain.from_edges([[0.0, 0.0], [10.0, 0.0]], [[0, 1]], rest_length=[8.0], eps=0.0)
    x = np.array([[0.0, 0.0], [12.0, 0.0]])
    H = hessian_nd(chain, x).toarray()
    k = 1.0 / 8.0
    np.testing.assert_allclose(H[:2, :2], k * np.diag([1.0, 1 - 8.0 / 12.0]), rtol=1e-15)
    np.testing.assert_allclose(H[:2, 2:], -H[:2, :2], rtol=1e-15)


# ------------------------------------------------ the minimiser's evaluator (NdEnergy)


def _rotation(dim, angle):
    c, s = np.cos(angle), np.sin(angle)
    R = np.eye(dim)
    R[:2, :2] = [[c, -s], [s, c]]
    return R


@pytest.mark.parametrize("which", ["tri_chain", "fcc_chain"])
def test_nd_energy_equals_the_plain_sums_through_a_relaxation_path(which, request):
    """NdEnergy (compiled sums, Verlet list with the affine test) against
    energy_and_forces_nd (every pair searched afresh) along a path that contracts,
    rotates, jitters and finally pushes two far masses into contact."""
    from openmm_chain.potentials import NdEnergy

    chain = request.getfixturevalue(which)
    ev = NdEnergy(chain)
    rng = np.random.default_rng(3)
    c = chain.x0.mean(axis=0)
    path = []
    for k, s in enumerate(np.linspace(1.0, 0.88, 9)):  # bound: 0.88 x 6.5 - 2 x 0.1 > 5
        R = _rotation(chain.dim, 0.05 * k)
        path.append(c + s * (chain.x0 - c) @ R.T + rng.uniform(-0.03, 0.03, chain.x0.shape))
    far = path[-1].copy()
    d = np.linalg.norm(far - far[0], axis=1)
    j = int(np.argmax(d))
    far[j] = far[0] + 0.5 * chain.cutoff * (far[j] - far[0]) / d[j]  # a new contact
    path.append(far)
    for x in path:
        e1, f1 = ev(x)
        e2, f2 = energy_and_forces_nd(chain, x)
        assert e1 == pytest.approx(e2, rel=1e-13)
        np.testing.assert_allclose(f1, f2, rtol=0, atol=1e-12 * np.abs(f2).max())
    # the contraction and rotation alone kept the list; the jump made a new one
    assert ev.builds == 2


@pytest.mark.parametrize("which", ["tri_chain", "fcc_chain"])
def test_nd_energy_finds_the_contacts_of_a_few_far_movers_without_a_new_list(which,
                                                                             request):
    """A few masses that jump far (more than skin / 2) are searched beside the list: a
    mass set down next to one it was never listed with, and two movers set down next to
    each other, are found as contacts, the list is kept, and the sums equal the plain
    ones (every pair searched afresh)."""
    from openmm_chain.potentials import NdEnergy

    chain = request.getfixturevalue(which)
    ev = NdEnergy(chain)
    ev(chain.x0)
    x = chain.x0.copy()
    c = x.mean(axis=0)
    order = np.argsort(np.linalg.norm(x - c, axis=1))
    inner, a, b = order[0], order[-1], order[-2]  # the centre, two far boundary masses
    offset = np.zeros(chain.dim)
    offset[0] = 0.4 * chain.cutoff
    x[a] = x[inner] + offset                       # a next to the centre mass
    x[b] = x[a] + np.roll(offset, 1)               # b next to a: mover-mover contact
    listed = set(zip(*[p.tolist() for p in ev.pairs]))
    assert (min(a, inner), max(a, inner)) not in listed
    # far from where a was searched: a is searched again there (with its old
    # candidates alone this contact would be missed)
    other = next(k for k in order[::-1][2:]
                 if np.linalg.norm(x[k] - x[inner]) > 2 * (chain.cutoff + ev.skin))
    jumped = x.copy()
    jumped[a], jumped[b] = x[other] + offset, x[other] + offset + np.roll(offset, 1)
    # then both movers move a little further (their candidates are kept), then a jumps
    for y, partner in ((x, inner), (x + 0.05, inner), (jumped, other)):
        e1, f1 = ev(y)
        e2, f2 = energy_and_forces_nd(chain, y)
        assert e1 == pytest.approx(e2, rel=1e-13)
        np.testing.assert_allclose(f1, f2, rtol=0, atol=1e-12 * np.abs(f2).max())
        extra = set(zip(*[p.tolist() for p in ev._extra]))
        assert {(min(a, partner), max(a, partner)), (min(a, b), max(a, b))} <= extra
    assert ev.builds == 1


def _counted_pairs(ev, x):
    """The pairs closer than the cutoff that ``NdEnergy`` summed at its last call, in a
    list (duplicates kept): the list's close ones and the movers' extra ones."""
    rc = ev.chain.cutoff
    i, j = ev.pairs
    s = x[j] - x[i]
    close = np.einsum("ij,ij->i", s, s) < rc * rc
    got = list(zip(i[close].tolist(), j[close].tolist()))
    if ev._extra is not None:
        assert np.all(ev._extra[0] < ev._extra[1])
        got += list(zip(*[p.tolist() for p in ev._extra]))
    return got


@pytest.mark.parametrize("which", ["tri_chain", "fcc_chain"])
def test_nd_energy_counts_every_contact_once_along_random_jumps(which, request):
    """A random walk of the kind L-BFGS makes and worse: a few masses jump next to
    others, drift by just under and just over skin / 2 from where they were searched,
    come back and jump again; contractions, moves of every mass (rebuilds). At each step
    the pairs summed are exactly the pairs closer than the cutoff (searched afresh),
    none twice, and the sums equal the plain ones."""
    from openmm_chain.potentials import NdEnergy

    chain = request.getfixturevalue(which)
    n, d = chain.x0.shape
    rng = np.random.default_rng(11)
    builds = 0
    for trial in range(10):
        ev = NdEnergy(chain)
        h = 0.5 * ev.skin
        base = x = chain.x0.copy()
        ev(x)
        movers = rng.choice(n, rng.integers(1, 9), replace=False)
        for step in range(50):
            u = rng.random()
            y = base + rng.uniform(-1, 1, (n, d)) * (0.49 * h / np.sqrt(d)) * rng.random()
            if u < 0.5:
                for a in movers:
                    v = rng.normal(size=d)
                    v /= np.linalg.norm(v)
                    w = rng.random()
                    if w < 0.4:    # next to some mass
                        y[a] = ev.x_ref[rng.integers(n)] + v * chain.cutoff * rng.uniform(0.3, 1.6)
                    elif w < 0.8:  # on from where it was, around skin / 2
                        y[a] = x[a] + v * h * rng.choice([0.5, 0.999, 1.001, 1.5, 3.0])
                    else:          # back home
                        y[a] = base[a]
            elif u < 0.6:
                y = y * rng.uniform(0.97, 1.0)
            elif u < 0.65:
                y = base + rng.normal(size=(n, d)) * h
            elif u < 0.75:
                movers = rng.choice(n, rng.integers(1, 9), replace=False)
                y = x.copy()
            x = y
            e1, f1 = ev(x)
            e2, f2 = energy_and_forces_nd(chain, x)
            got = _counted_pairs(ev, x)
            pi, pj = pairs_within_nd(x, chain.cutoff)
            assert len(got) == len(set(got)), (trial, step)
            assert set(got) == set(zip(pi.tolist(), pj.tolist())), (trial, step)
            assert e1 == pytest.approx(e2, rel=1e-12)
            np.testing.assert_allclose(f1, f2, rtol=0, atol=1e-10 * np.abs(f2).max())
        builds += ev.builds
    assert builds > 6  # the walk rebuilt some lists (and kept others)


def test_nd_energy_movers_at_the_bounds_of_their_search(tri_chain):
    """Contacts that close to within 1e-6 rc of the cutoff after a mover and its partner
    moved to just under their limits (the partner under skin / 2 from the list's
    positions, the mover under h = skin / 2 from where it was searched, or over it and
    searched again): found, and counted once (a second reader's boundary cases)."""
    from openmm_chain.potentials import NdEnergy

    chain = tri_chain
    rc = chain.cutoff
    dl = 1e-6 * rc
    order = np.argsort(np.linalg.norm(chain.x0 - chain.x0.mean(axis=0), axis=1))
    b, a = order[0], order[-1]
    u = np.array([1.0, 0.0])
    # (where a is searched from b's list position, how far a then moves; b moves h)
    for far, move_a in (("rc + skin", "h"), ("rc + skin + h", "h"),
                        ("rc + skin + h / 2", "1.5 h")):
        ev = NdEnergy(chain)
        ev(chain.x0)
        h = 0.5 * ev.skin
        D = {"rc + skin": rc + 2 * h - 2 * dl, "rc + skin + h": rc + 3 * h - 3 * dl,
             "rc + skin + h / 2": rc + 2.5 * h - 2 * dl}[far]
        y = chain.x0.copy()
        y[a] = ev.x_ref[b] + u * D  # a searched here, beyond the cutoff of b
        ev(y)
        y[a] -= u * {"h": h - dl, "1.5 h": 1.5 * h}[move_a]
        y[b] += u * (h - dl / 2)
        e1, f1 = ev(y)
        e2, f2 = energy_and_forces_nd(chain, y)
        got = _counted_pairs(ev, y)
        pi, pj = pairs_within_nd(y, rc)
        assert len(got) == len(set(got)) and set(got) == set(zip(pi.tolist(), pj.tolist()))
        np.testing.assert_allclose(f1, f2, rtol=0, atol=1e-12 * np.abs(f2).max())


def test_nd_energy_forgets_the_movers_searched_before_a_new_list(tri_chain):
    """A mover searched next to a mass, then a new list (every mass moved), then the
    mover back near where it was searched: it is searched again against the new list
    (its old candidates, checked against the old list, would count the contact twice:
    the new list has it)."""
    from openmm_chain.potentials import NdEnergy

    chain = tri_chain
    ev = NdEnergy(chain)
    ev(chain.x0)
    h = 0.5 * ev.skin
    order = np.argsort(np.linalg.norm(chain.x0 - chain.x0.mean(axis=0), axis=1))
    inner, a = order[0], order[-1]
    u = np.array([1.0, 0.0])
    P = chain.x0[inner] + 0.4 * chain.cutoff * u
    y = chain.x0.copy()
    y[a] = P                          # searched at P
    ev(y)
    y[a] = P + 0.9 * h * u            # within h of P: kept
    ev(y)
    y = y + np.random.default_rng(2).normal(size=y.shape) * h
    y[a], y[inner] = P + 0.9 * h * u, chain.x0[inner]
    ev(y)                             # every mass moved: a new list
    assert ev.builds == 2
    y[a] = P - 0.2 * h * u            # a mover again, 0.2 h from P
    e1, f1 = ev(y)
    e2, f2 = energy_and_forces_nd(chain, y)
    got = _counted_pairs(ev, y)
    assert len(got) == len(set(got))
    assert e1 == pytest.approx(e2, rel=1e-13)
    np.testing.assert_allclose(f1, f2, rtol=0, atol=1e-12 * np.abs(f2).max())


def test_nd_energy_counts_contacts_at_jammed_positions(tri_chain):
    from openmm_chain.potentials import NdEnergy

    x = _jammed(tri_chain, 0.7, seed=5)
    e1, f1 = NdEnergy(tri_chain)(x)
    e2, f2 = energy_and_forces_nd(tri_chain, x)
    assert e1 == pytest.approx(e2, rel=1e-14)
    np.testing.assert_allclose(f1, f2, rtol=0, atol=1e-13 * np.abs(f2).max())
