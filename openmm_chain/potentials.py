"""Every energy law of the model, once: NumPy functions beside the OpenMM expressions.

Contract: each law is given as (a) vectorised NumPy functions of the pair coordinate for
energy, first and second derivative, used by the reference solver and the NumPy
integrator, and (b) the OpenMM Lepton expression string that encodes the same law, used
by :mod:`openmm_chain.openmm_system`. ``tests/test_potentials.py`` checks each against
hand-computed values, finite differences and OpenMM's own evaluation.

Laws (r = |x_j - x_i|, g = x_j - x_i signed for j = i + 1):

* spring:     U = gamma / (2 l) (r - l)^2,   l = l0 (1 + delta)  (paper Eq. 1: k = gamma/l)
* repulsion:  U = eps (1/(2 r^2) - 1/(2 rc^2) + (r - rc)/rc^3)  for r < rc, else 0,
              so F = -dU/dr = eps (1/r^3 - 1/rc^3): the paper's r^-3 force, shifted so that
              force and energy vanish at the cutoff (no impulse when a pair leaves range).
* order guard: U = k_g/2 (g_0 - g)^2 for g < g_0, else 0, on order-adjacent pairs only.
              It is zero at every state whose gaps all exceed g_0, so it cannot move an
              equilibrium whose gaps exceed g_0; it only makes a step that swaps two
              masses (g < 0) expensive for a line search and repels the dynamics.

The laws are functions of r alone, so they hold in 2D and 3D unchanged; the functions
``*_nd`` at the end assemble them for positions of shape (n, d) (energy, forces and the
analytic sparse Hessian; pairs by a k-d tree). The order guard is 1D only.

Global parameters of the OpenMM forces carry the prefix ``chain_`` (``chain_gamma``,
``chain_eps``, ``chain_rc``, ``chain_guard_k``, ``chain_guard_gap``).
"""

from __future__ import annotations

import numpy as np

from ._validate import check_float

__all__ = [
    "SPRING_EXPRESSION",
    "SIGNED_SPRING_EXPRESSION",
    "REPULSION_EXPRESSION",
    "repulsion_expression",
    "GUARD_EXPRESSION",
    "spring_energy",
    "spring_derivative",
    "repulsion_energy",
    "repulsion_derivative",
    "repulsion_curvature",
    "guard_energy",
    "guard_derivative",
    "pairs_within",
    "partner_counts",
    "ordered_pairs_within",
    "energy_and_forces",
    "default_guard_gap",
    "resolve_guard_gap",
    "force_scale",
    "contact_gap",
    "DEFAULT_GUARD_K",
    "GUARD_CONTACT_FRACTION",
    "pairs_within_nd",
    "energy_and_forces_nd",
    "hessian_nd",
    "NdEnergy",
]

#: CustomBondForce energy, per-bond parameter ``l`` (rest length l0hat).
SPRING_EXPRESSION = "0.5*chain_gamma/l*(r-l)^2"
#: CustomCompoundBondForce energy on the signed separation (particle 1 left of 2).
SIGNED_SPRING_EXPRESSION = "0.5*chain_gamma/l*(x2-x1-l)^2"


def repulsion_expression(r: str = "r") -> str:
    """The repulsion law as a Lepton expression of the distance variable ``r``."""
    return (f"step(chain_rc-{r})*chain_eps*(0.5/{r}^2-0.5/chain_rc^2+({r}-chain_rc)"
            f"/chain_rc^3)")


#: CustomNonbondedForce energy; OpenMM applies the cutoff, the step() makes it explicit.
REPULSION_EXPRESSION = repulsion_expression("r")
#: CustomCompoundBondForce energy of the order guard (particle 1 left of particle 2).
GUARD_EXPRESSION = "step(chain_guard_gap-g)*0.5*chain_guard_k*(chain_guard_gap-g)^2; g=x2-x1"

#: Guard stiffness (kJ/mol/nm^2): a swap by 1 nm costs ~5e5 kJ/mol, far above the total
#: spring energy of the networks studied here, so no line search accepts it.
DEFAULT_GUARD_K = 1.0e6


#: Largest guard gap as a fraction of :func:`contact_gap`. Contact gaps at equilibrium
#: reach down to ~contact_gap / 5 where hubs push (End-Hub hubs carry ~100 times the mean
#: force, and a gap scales as force^(-1/3)); 0.05 keeps the guard four times below that.
#: For the paper's parameters (contact gap 0.35 nm) the spacing rule (0.01 nm) is the
#: smaller one, so the guard gap there is unchanged by this bound.
GUARD_CONTACT_FRACTION = 0.05


def force_scale(chain) -> float:
    """``gamma <degree>`` (kJ/mol/nm): the force one unit of strain puts on a mass, the
    scale every force tolerance of the package is relative to."""
    return chain.gamma * 2.0 * chain.m / chain.n


def contact_gap(chain) -> float:
    """Gap (nm) at which the repulsion balances 4 times the force scale ``gamma
    <degree>``, at most half the cutoff; 0 without repulsion (``eps = 0``).

    ``(eps / (4 gamma <degree> + eps / rc^3))^(1/3)``: 0.35 nm for eps = gamma = 1, rc = 5
    (contact gaps at equilibrium are 0.3-0.45 nm there). It bounds the gaps of the Newton
    step rule and sets the order guard's gap (:func:`default_guard_gap`).
    """
    if chain.eps <= 0:
        return 0.0
    eps, rc = chain.eps, chain.cutoff
    return min((eps / (4.0 * force_scale(chain) + eps / rc**3)) ** (1.0 / 3.0), 0.5 * rc)


def default_guard_gap(spacing: float, contact: float | None = None) -> float:
    """Gap (nm) below which the order guard acts.

    ``1e-3 * spacing`` (0.01 nm for the paper's spacing 10), and at most
    :data:`GUARD_CONTACT_FRACTION` times the contact gap ``contact`` (nm, see
    :func:`contact_gap`) when one is given: stiff springs (gamma 1e6), a weak or short
    repulsion (eps/gamma <= 1e-6, a tiny cutoff) put contact gaps far below 1e-3 of the
    spacing, and a guard above them would do work at a valid equilibrium. The guard is
    then inactive at every equilibrium; relax() verifies this at the end.
    """
    gap = 1.0e-3 * spacing
    if contact is not None and contact > 0:
        gap = min(gap, GUARD_CONTACT_FRACTION * contact)
    return gap


def resolve_guard_gap(chain, guard_gap=None) -> float | None:
    """The guard gap (nm) that ``guard_gap`` asks for on ``chain``: None -> the default
    (:func:`default_guard_gap` of the chain's spacing and contact gap), False -> None
    (no guard), a number -> itself (ValueError unless finite and > 0)."""
    if guard_gap is None:
        return default_guard_gap(chain.spacing, contact_gap(chain))
    if guard_gap is False:
        return None
    return check_float("guard_gap", guard_gap, low=0.0, low_open=True)


def spring_energy(r, rest, gamma):
    """Spring energy ``gamma/(2 l) (r - l)^2`` (kJ/mol); arrays broadcast."""
    return 0.5 * gamma / rest * (r - rest) ** 2


def spring_derivative(r, rest, gamma):
    """``dU/dr = gamma (r - l) / l`` (kJ/mol/nm); the tension of the spring."""
    return gamma * (r - rest) / rest


def repulsion_energy(r, eps, rc):
    """Shifted-force repulsion energy (kJ/mol), zero for ``r >= rc``."""
    r = np.asarray(r, dtype=float)
    inside = r < rc
    if inside.all():  # pairs from pairs_within: the same values without the masking
        return eps * (0.5 / r**2 - 0.5 / rc**2 + (r - rc) / rc**3)
    rr = np.where(inside, r, rc)
    return np.where(inside, eps * (0.5 / rr**2 - 0.5 / rc**2 + (rr - rc) / rc**3), 0.0)


def repulsion_derivative(r, eps, rc):
    """``dU/dr = -eps (1/r^3 - 1/rc^3)`` for ``r < rc``, else 0 (kJ/mol/nm)."""
    r = np.asarray(r, dtype=float)
    inside = r < rc
    if inside.all():
        return -eps * (1.0 / r**3 - 1.0 / rc**3)
    rr = np.where(inside, r, rc)
    return np.where(inside, -eps * (1.0 / rr**3 - 1.0 / rc**3), 0.0)


def repulsion_curvature(r, eps, rc):
    """``d2U/dr2 = 3 eps / r^4`` for ``r < rc``, else 0 (kJ/mol/nm^2)."""
    r = np.asarray(r, dtype=float)
    inside = r < rc
    if inside.all():
        return 3.0 * eps / r**4
    rr = np.where(inside, r, rc)
    return np.where(inside, 3.0 * eps / rr**4, 0.0)


def guard_energy(g, k, g0):
    """Order-guard energy of a signed gap ``g`` (kJ/mol)."""
    g = np.asarray(g, dtype=float)
    return np.where(g < g0, 0.5 * k * (g0 - g) ** 2, 0.0)


def guard_derivative(g, k, g0):
    """``dU/dg`` of the order guard (kJ/mol/nm)."""
    g = np.asarray(g, dtype=float)
    return np.where(g < g0, -k * (g0 - g), 0.0)


def pairs_within(x, rc):
    """All pairs of masses closer than ``rc``, whatever their order.

    Parameters
    ----------
    x : ndarray, shape (n,)
    rc : float

    Returns
    -------
    i, j : ndarray of int64
        Pairs with ``i < j`` and ``|x_i - x_j| < rc``.

    Notes
    -----
    Sorts once; for each mass a binary search bounds its partners from above (with a
    relative slack of 1e-12 so that round-off can only add candidates), then the exact
    test ``xs_j - xs_i < rc`` filters them: O(n log n + number of pairs) in 1D, with no
    Python loop.
    """
    x = np.asarray(x, dtype=float)
    n = x.size
    ordered = n < 2 or bool(np.all(x[1:] > x[:-1]))
    # an ordered state (every engine's iterate) needs no sort: the order is the identity
    order = None if ordered else np.argsort(x, kind="stable")
    xs = x if ordered else x[order]
    first, second = ordered_pairs_within(xs, rc, partner_counts(xs, rc))
    if ordered:
        return first, second
    a, b = order[first], order[second]
    return np.minimum(a, b), np.maximum(a, b)


def partner_counts(xs, rc):
    """Per mass of the increasing ``xs``, how many masses to its right may be closer than
    ``rc``: a binary search with a relative slack of 1e-12, so that round-off can only add
    candidates (:func:`pairs_within`). ``i + count_i`` bounds the partners of mass ``i``.
    """
    reach = xs + rc + 1e-12 * (np.abs(xs) + rc)
    count = np.searchsorted(xs, reach, side="right") - np.arange(xs.size) - 1
    return np.maximum(count, 0)


def ordered_pairs_within(xs, rc, count):
    """The pairs ``i < j`` of the increasing ``xs`` with ``xs_j - xs_i < rc``, from the
    candidate counts of :func:`partner_counts` (the exact test filters them)."""
    n = xs.size
    total = int(count.sum())
    if total == 0:
        empty = np.empty(0, dtype=np.int64)
        return empty, empty
    first = np.repeat(np.arange(n), count)
    offset = np.arange(total) - np.repeat(np.cumsum(count) - count, count) + 1
    second = first + offset
    close = xs[second] - xs[first] < rc
    return first[close], second[close]


def energy_and_forces(chain, x, *, guard_gap=None, guard_k=DEFAULT_GUARD_K, pairs=None):
    """Total energy and forces of the full model at positions ``x``.

    This is the NumPy twin of the OpenMM System: springs on ``r = |x_j - x_i|``, the
    repulsion on every pair closer than the cutoff, and (unless ``guard_gap`` is
    ``False``) the order guard on order-adjacent pairs ``(i, i + 1)``.

    Parameters
    ----------
    chain : Chain
    x : ndarray, shape (n,), nm
    guard_gap : float, None or False
        Guard threshold (see :func:`resolve_guard_gap`); None: the default, False leaves
        the guard out.
    guard_k : float
        Guard stiffness.
    pairs : (ndarray, ndarray), optional
        The pairs within the cutoff at ``x`` (:func:`pairs_within`), if already known.

    Returns
    -------
    energy : float, kJ/mol
    forces : ndarray, shape (n,), kJ/mol/nm
        ``-dE/dx``; they sum to zero (pairwise, Newton's third law).

    Raises
    ------
    ValueError
        ``x`` does not have shape (n,).
    """
    x = np.asarray(x, dtype=float)
    if x.shape != (chain.n,):
        raise ValueError(f"x: expected an array of shape ({chain.n},), found shape {x.shape}")
    i, j = chain.edges[:, 0], chain.edges[:, 1]
    sep = x[j] - x[i]
    r = np.abs(sep)
    rest = chain.rest_length
    energy = float(np.sum(spring_energy(r, rest, chain.gamma)))
    # force on j along +x is -dU/dr * sign(sep); on i the opposite.
    fj = -spring_derivative(r, rest, chain.gamma) * np.sign(sep)
    forces = np.bincount(j, fj, minlength=chain.n) - np.bincount(i, fj, minlength=chain.n)
    if chain.eps > 0:
        pi, pj = pairs_within(x, chain.cutoff) if pairs is None else pairs
        if pi.size:
            psep = x[pj] - x[pi]
            ahead = bool(np.all(psep > 0))  # ordered: |psep| = psep, sign 1 (same values)
            pr = psep if ahead else np.abs(psep)
            energy += float(np.sum(repulsion_energy(pr, chain.eps, chain.cutoff)))
            pf = -repulsion_derivative(pr, chain.eps, chain.cutoff)
            if not ahead:
                pf = pf * np.sign(psep)
            forces += np.bincount(pj, pf, minlength=chain.n)
            forces -= np.bincount(pi, pf, minlength=chain.n)
    g0 = resolve_guard_gap(chain, guard_gap)
    if g0 is not None:
        gaps = np.diff(x)
        energy += float(np.sum(guard_energy(gaps, guard_k, g0)))
        gf = -guard_derivative(gaps, guard_k, g0)
        forces[1:] += gf
        forces[:-1] -= gf
    return energy, forces


# ------------------------------------------------------------------- d = 2, 3 dimensions
#
# The same laws on r = |x_j - x_i| for positions of shape (n, d). Each pair potential U(r)
# contributes to the Hessian the d x d block (Newton's third law: +B on the diagonal
# blocks of i and j, -B off the diagonal)
#
#     B = U''(r) n n^T + U'(r)/r (I - n n^T),   n = (x_j - x_i) / r,
#
# which for a spring (U' = k (r - l), U'' = k, k = gamma / l) is the spring block
# k [(1 - l/r)(I - n n^T) + n n^T], and for the repulsion U' = -eps (1/r^3 - 1/rc^3),
# U'' = 3 eps / r^4.


def pairs_within_nd(x, rc):
    """All pairs of masses closer than ``rc`` in 2D or 3D (a k-d tree).

    Parameters
    ----------
    x : ndarray, shape (n, d), nm
    rc : float, nm

    Returns
    -------
    i, j : ndarray of int64
        Pairs with ``i < j`` and ``|x_j - x_i| < rc``, in no particular order.

    Notes
    -----
    ``scipy.spatial.cKDTree.query_pairs`` returns pairs with ``r <= rc``; the pairs at
    exactly ``rc`` are dropped here (the shifted-force law is 0 there anyway).
    """
    from scipy.spatial import cKDTree

    x = np.asarray(x, dtype=float)
    i, j = _tree_pairs(cKDTree(x), rc)
    keep = np.einsum("ij,ij->i", x[j] - x[i], x[j] - x[i]) < rc * rc
    return i[keep], j[keep]


def _tree_pairs(tree, r):
    """Pairs ``i < j`` (int64 arrays) of a k-d tree's points with ``|x_j - x_i| <= r``."""
    pairs = tree.query_pairs(r, output_type="ndarray")
    if pairs.size == 0:
        empty = np.empty(0, dtype=np.int64)
        return empty, empty
    return pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)


def _pair_terms(chain, x, pairs):
    """Ends, separations ``x_j - x_i`` and distances of every term: the ``chain.m``
    springs first, then the repulsion pairs closer than the cutoff (a listed pair beyond
    it contributes exactly 0 and is dropped here). Returns ``(i, j, sep, r)``."""
    i, j = chain.edges[:, 0], chain.edges[:, 1]
    sep = x[j] - x[i]
    if chain.eps > 0:
        pi, pj = pairs_within_nd(x, chain.cutoff) if pairs is None else pairs
        psep = x[pj] - x[pi]
        close = np.einsum("ij,ij->i", psep, psep) < chain.cutoff ** 2
        if np.any(close):
            i, j = np.concatenate([i, pi[close]]), np.concatenate([j, pj[close]])
            sep = np.concatenate([sep, psep[close]])
    r = np.sqrt(np.einsum("ij,ij->i", sep, sep))
    return i, j, sep, r


def energy_and_forces_nd(chain, x, pairs=None):
    """Total energy and forces of a 2D/3D chain at positions ``x`` (the NumPy twin of
    :func:`openmm_chain.openmm_nd.build_system_nd`).

    Parameters
    ----------
    chain : Chain
        With ``chain.dim`` in {2, 3}.
    x : ndarray, shape (n, d), nm
    pairs : tuple of int arrays (i, j), optional
        The repulsion pairs to use; default every pair closer than the cutoff
        (:func:`pairs_within_nd`). A list with extra pairs (a neighbour list with a
        skin) gives the same result: pairs beyond the cutoff contribute exactly 0.

    Returns
    -------
    energy : float, kJ/mol
    forces : ndarray, shape (n, d), kJ/mol/nm
        ``-dE/dx``; they sum to zero and exert no torque.
    """
    x = np.asarray(x, dtype=float)
    m = chain.m
    i, j, sep, r = _pair_terms(chain, x, pairs)
    rest = chain.rest_length
    energy = float(np.sum(spring_energy(r[:m], rest, chain.gamma)))
    du = np.empty_like(r)
    du[:m] = spring_derivative(r[:m], rest, chain.gamma)
    if r.size > m:
        energy += float(np.sum(repulsion_energy(r[m:], chain.eps, chain.cutoff)))
        du[m:] = repulsion_derivative(r[m:], chain.eps, chain.cutoff)
    # force on j is -U'(r) n, on i the opposite
    fj = -(du / r)[:, None] * sep
    n, d = x.shape
    forces = np.empty((n, d))
    for a in range(d):
        forces[:, a] = (np.bincount(j, fj[:, a], minlength=n)
                        - np.bincount(i, fj[:, a], minlength=n))
    return energy, forces


def hessian_nd(chain, x, pairs=None):
    """Analytic Hessian of the total energy of a 2D/3D chain, sparse (nd x nd).

    Degrees of freedom are ordered node by node: row ``d * k + a`` is coordinate ``a`` of
    mass ``k`` (``x.ravel()``'s order). See the block formula above this function.

    Parameters
    ----------
    chain : Chain
    x : ndarray, shape (n, d), nm
    pairs : tuple of int arrays (i, j), optional
        As in :func:`energy_and_forces_nd`.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (n d, n d), kJ/mol/nm^2
        Symmetric; translations are in its null space at any ``x``, rotations at an
        equilibrium.
    """
    x = np.asarray(x, dtype=float)
    m = chain.m
    n, d = x.shape
    i, j, sep, r = _pair_terms(chain, x, pairs)
    rest = chain.rest_length
    du = np.empty_like(r)
    d2u = np.empty_like(r)
    du[:m] = spring_derivative(r[:m], rest, chain.gamma)
    d2u[:m] = chain.gamma / rest
    if r.size > m:
        du[m:] = repulsion_derivative(r[m:], chain.eps, chain.cutoff)
        d2u[m:] = repulsion_curvature(r[m:], chain.eps, chain.cutoff)
    return _assemble_blocks(n, d, i, j, sep / r[:, None], du / r, d2u)


def _assemble_blocks(n, d, i, j, unit, transverse, axial):
    """Sum the pair blocks ``B = transverse I + (axial - transverse) n n^T`` into a CSR
    matrix: +B at (i, i) and (j, j), -B at (i, j) and (j, i)."""
    from scipy import sparse

    blocks = (axial - transverse)[:, None, None] * unit[:, :, None] * unit[:, None, :]
    idx = np.arange(d)
    blocks[:, idx, idx] += transverse[:, None]
    a = np.repeat(idx, d)  # row offset inside a block
    b = np.tile(idx, d)    # column offset
    flat = blocks.reshape(-1, d * d)
    ri = (d * i)[:, None] + a
    rj = (d * j)[:, None] + a
    ci = (d * i)[:, None] + b
    cj = (d * j)[:, None] + b
    rows = np.concatenate([ri, rj, ri, rj]).ravel()
    cols = np.concatenate([ci, cj, cj, ci]).ravel()
    vals = np.concatenate([flat, flat, -flat, -flat]).ravel()
    return sparse.csr_matrix((vals, (rows, cols)), shape=(n * d, n * d))


class NdEnergy:
    """The reference energy, forces and Hessian of a 2D/3D chain, with a neighbour list
    (NumPy/SciPy, the sums in compiled loops).

    ``energy(x)`` as :func:`energy_and_forces_nd` (the same sums, to round-off), made
    for the thousands of calls of a minimisation:

    * the sums over springs and pairs are compiled loops (:mod:`openmm_chain._loops`,
      numba), each in the order of the NumPy expressions they replaced (products with
      the signed incidence matrix, ``einsum``, ``bincount``), so they give the same
      bits;
    * the repulsion pairs come from a Verlet list: every pair within ``cutoff + skin``
      of the positions ``x_ref`` the list was built at. The list stays valid while no
      pair left out of it can have come closer than the cutoff. With the best affine
      fit of the displacement, ``y - c = (I + A)(x_ref - c) + w``, a pair that was at
      least ``cutoff + skin`` apart is now at least
      ``s_min (cutoff + skin) - 2 max |w|`` apart (``s_min``: the smallest singular
      value of ``I + A``), so the list is kept while that bound is at least the
      cutoff. Unlike the usual test (no mass moved more than ``skin / 2``), this one
      keeps the list through the uniform contraction and rotation of a large network,
      where far masses move far but neighbours keep their distance;
    * where only a few masses (at most 5 %) moved more than ``skin / 2``, their pairs
      are searched (in a k-d tree of the list's positions) and evaluated beside the
      list: a pair closer than the cutoff that is not in the list has such a mover in
      it (this search is tried before the affine bound: it is cheaper, and where the
      bound holds it finds nothing). Only when more masses moved and the bound fails
      is the list rebuilt (one k-d tree query). L-BFGS often moves a few floppy masses
      far in one step, which made every third evaluation a rebuild;
    * the repulsion's forces are summed over the pairs closer than the cutoff alone
      (about half of the list on a relaxed 3D network at dmax 0.9).

    Pairs in the list but beyond the cutoff contribute exactly 0.

    Parameters
    ----------
    chain : Chain
        ``chain.dim`` in {2, 3}.
    skin : float, nm, optional
        Default ``0.3 * chain.cutoff``.

    Examples
    --------
    >>> import networkx as nx
    >>> from openmm_chain.chain import Chain
    >>> tri = Chain.from_edges([[0, 0], [10, 0], [5, 8]], [[0, 1], [1, 2], [0, 2]],
    ...                        rest_length=[9.0, 9.0, 9.0])
    >>> energy, forces = NdEnergy(tri)(tri.x0)
    >>> forces.shape, round(energy, 6) == round(energy_and_forces_nd(tri, tri.x0)[0], 6)
    ((3, 2), True)
    """

    #: Largest fraction of the masses whose pairs are searched beside the list.
    MOVERS = 0.05

    def __init__(self, chain, skin: float | None = None):
        self.chain = chain
        self.skin = 0.3 * chain.cutoff if skin is None else float(skin)
        self.x_ref = None
        self.pairs = None
        self.builds = 0
        self.calls = 0
        # numba is imported here, not with the package (~0.3 s): only 2D/3D need it
        from . import _loops

        self._loops = _loops
        self._i = np.ascontiguousarray(chain.edges[:, 0], dtype=np.int64)
        self._j = np.ascontiguousarray(chain.edges[:, 1], dtype=np.int64)
        self._rest = np.asarray(chain.rest_length, dtype=float)
        self._k = chain.gamma / self._rest
        self._ref_centred = self._ref_pinv = self._tree = self._keys = None
        self._extra = None
        self._searched = self._searched_at = self._cand = None

    def _affine_valid(self, x) -> bool:
        """Whether the affine bound of the class docstring proves the list complete."""
        y = x - x.mean(axis=0)
        M = self._ref_pinv @ y  # least squares: y ~ x_ref_centred @ M, M = (I + A)^T
        w = y - self._ref_centred @ M
        s_min = float(np.linalg.svd(M, compute_uv=False).min())
        wmax = float(np.sqrt(np.max(np.einsum("ij,ij->i", w, w))))
        return s_min * (self.chain.cutoff + self.skin) - 2.0 * wmax >= self.chain.cutoff

    def _update(self, x) -> bool:
        """Make the pairs complete at ``x`` without a new list where possible: True if
        the list (with ``self._extra``, the pairs of the few masses that moved more than
        ``skin / 2``) covers every pair closer than the cutoff."""
        self._extra = None
        if self.x_ref is None:
            return False
        moved = x - self.x_ref
        far = np.einsum("ij,ij->i", moved, moved) >= (0.5 * self.skin) ** 2
        movers = np.flatnonzero(far)
        if movers.size == 0:
            return True  # the usual test: nobody moved more than skin / 2
        if movers.size > max(16, int(self.MOVERS * self.chain.n)):
            return self._affine_valid(x)
        # a few movers: their pairs are searched (where the affine bound holds this finds
        # no pair the list lacks, so the forces are the same either way; the search is
        # cheaper than the bound)
        from scipy.spatial import cKDTree

        rc = self.chain.cutoff
        a, b = self._mover_candidates(x, movers, far)
        mi, mj = _tree_pairs(cKDTree(x[movers]), rc)
        mi, mj = movers[mi], movers[mj]  # i < j: movers is sorted
        new = self._not_listed(mi, mj)
        mi, mj = mi[new], mj[new]
        i = np.concatenate([np.minimum(a, b), mi])
        j = np.concatenate([np.maximum(a, b), mj])
        sep = x[j] - x[i]
        close = np.einsum("ij,ij->i", sep, sep) < rc * rc
        self._extra = (i[close], j[close])
        return True

    def _mover_candidates(self, x, movers, far):
        """Pairs ``(a, b)``, ``a`` one of ``movers`` and ``b`` not (``far`` marks the
        movers; pairs of two movers the caller searches at their positions now), that are
        not in the list and can be closer than the cutoff at ``x``: the list's reference
        positions (``b`` moved less than ``skin / 2`` from its own) within
        ``cutoff + skin / 2 + h`` (``h = skin / 2``) of where ``a`` was when its
        candidates were searched, kept while ``a`` is within ``h`` of there. A mover is
        searched again only when it is new or has gone further (the few movers of a
        relaxation stay movers until the list is rebuilt: searching all of them at
        every evaluation cost ~2 ms of ~9 on a 3D network of 1e4 nodes)."""
        h = 0.5 * self.skin
        if self._searched is None:
            self._searched = np.zeros(self.chain.n, dtype=bool)
            self._searched_at = np.zeros_like(self.x_ref)
            self._cand = (np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64))
        done = movers[self._searched[movers]]
        moved = x[done] - self._searched_at[done]
        stale = done[np.einsum("ij,ij->i", moved, moved) >= h * h]
        again = np.concatenate([movers[~self._searched[movers]], stale])
        if again.size:
            ca, cb = self._cand
            if stale.size:
                keep = ~np.isin(ca, stale)
                ca, cb = ca[keep], cb[keep]
            from scipy.spatial import cKDTree

            found = cKDTree(x[again]).sparse_distance_matrix(
                self._tree, self.chain.cutoff + 0.5 * self.skin + h, output_type="ndarray")
            na, nb = again[found["i"]], found["j"].astype(np.int64)
            new = self._not_listed(np.minimum(na, nb), np.maximum(na, nb))
            na, nb = na[new], nb[new]
            self._cand = (np.concatenate([ca, na]), np.concatenate([cb, nb]))
            self._searched[again] = True
            self._searched_at[again] = x[again]
        ca, cb = self._cand
        use = far[ca] & ~far[cb]
        return ca[use], cb[use]

    def _not_listed(self, i, j):
        """Which of the pairs ``i < j`` are not in the Verlet list (a boolean mask)."""
        key = i * self.chain.n + j
        if self._keys.size == 0 or key.size == 0:
            return np.ones(key.size, dtype=bool)
        at = np.minimum(np.searchsorted(self._keys, key), self._keys.size - 1)
        return self._keys[at] != key

    def pairs_at(self, x):
        """Every pair that can be closer than the cutoff at ``x``: the Verlet list,
        rebuilt when it may have missed a pair, and the few extra pairs of the masses
        that moved far since it was built."""
        if self.chain.eps == 0:
            empty = np.empty(0, dtype=np.int64)
            return empty, empty
        if not self._update(x):
            self._build(x)
        if self._extra is None or self._extra[0].size == 0:
            return self.pairs
        return (np.concatenate([self.pairs[0], self._extra[0]]),
                np.concatenate([self.pairs[1], self._extra[1]]))

    def _build(self, x):
        from scipy.spatial import cKDTree

        self.x_ref = np.array(x, dtype=float)
        self._ref_centred = self.x_ref - self.x_ref.mean(axis=0)
        self._ref_pinv = np.linalg.pinv(self._ref_centred)
        self._tree = cKDTree(self.x_ref)
        i, j = _tree_pairs(self._tree, self.chain.cutoff + self.skin)
        self.pairs = (i, j)
        self._keys = np.sort(i * self.chain.n + j)
        self._extra = None
        self._searched = self._searched_at = self._cand = None
        self.builds += 1

    def __call__(self, x):
        x = np.ascontiguousarray(x, dtype=float)  # the compiled loops want C order
        if x.shape != self.chain.x0.shape:  # the compiled loops read x[:, :d] unchecked
            raise ValueError(f"x: expected shape {self.chain.x0.shape} (n, d), found "
                             f"{x.shape}")
        self.calls += 1
        if not np.all(np.isfinite(x)):
            return float("nan"), np.full(x.shape, np.nan)
        _, sep, r = self._loops.gather(x, self._i, self._j, np.inf)
        stretch = r - self._rest
        energy = 0.5 * float(self._k @ (stretch * stretch))
        forces = self._loops.scatter_signed(self.chain.n, self._i, self._j,
                                            -self._k * stretch / r, sep)
        if self.chain.eps > 0:
            energy += self._repulsion(x, forces)
        return energy, forces

    def _repulsion(self, x, forces) -> float:
        """Add the repulsion's forces to ``forces``; return its energy."""
        if not self._update(x):
            self._build(x)
        energy = self._add_pairs(x, *self.pairs, forces)
        if self._extra is not None:
            energy += self._add_pairs(x, *self._extra, forces)
        return energy

    def _add_pairs(self, x, i, j, forces) -> float:
        """Add the repulsion's forces of those pairs ``(i, j)`` that are closer than the
        cutoff at ``x`` to ``forces``; return their energy."""
        chain = self.chain
        close, sep, r = self._loops.gather(x, i, j, chain.cutoff ** 2)
        if r.size == 0:
            return 0.0
        coef = -(repulsion_derivative(r, chain.eps, chain.cutoff) / r)
        self._loops.scatter_pairs(forces, i[close], j[close], coef, sep)
        return float(np.sum(repulsion_energy(r, chain.eps, chain.cutoff)))

    def hessian(self, x):
        """:func:`hessian_nd` at ``x`` on the neighbour list."""
        x = np.asarray(x, dtype=float)
        return hessian_nd(self.chain, x, pairs=self.pairs_at(x))
