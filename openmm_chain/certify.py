"""The certificate of a 2D/3D minimum: stationary in double precision, and no direction
of negative curvature beyond the rigid-body motions.

Contract: :func:`certify` takes positions, the forces at them (double precision, from
whichever engine) and the Hessian (the analytic one of :mod:`openmm_chain.potentials`)
and returns a frozen :class:`Certificate`. It never calls a point a minimum that it has
not checked: ``kind`` is "minimum" only if ``max |F| <= tolerance`` and the Hessian has no
eigenvalue below ``-zero_tol``.

How. Let ``r`` be the rigid-body modes (translations and rotations, d(d+1)/2 for a
network that is not collinear; their eigenvalues vanish at any equilibrium) and ``k``
the number of eigenvalues below ``+zero_tol``. The certificate reports

* ``negative_modes``: eigenvalues ``< -zero_tol`` (0 at a minimum; > 0 at a saddle);
* ``zero_modes``: eigenvalues in ``[-zero_tol, zero_tol)`` less the ``r`` rigid ones:
  the floppy modes of the relaxed network.

At a minimum both come from Cholesky factorisations (:func:`_counts_by_cholesky`, CHOLMOD,
9x faster than an ``LDL^T`` on a 3D network of 1e4 nodes) and two theorems:

* Kahan's residual bound on a ``k``-dimensional subspace ``Q`` (the rigid modes, and
  the floppy ones found by preconditioned inverse iteration with Newton's last factor
  where the engine hands it over, or with the Cholesky factor of ``H + zero_tol I``)
  proves ``k`` eigenvalues in ``[-zero_tol, zero_tol)``;
* Cauchy's interlacing theorem: if the principal submatrix of ``H - zero_tol I`` without
  ``k`` of its rows and columns is positive definite (its Cholesky factorisation
  succeeds; the rows are those where ``Q`` is best conditioned, QR with column
  pivoting), then ``H - zero_tol I`` has at most ``k`` eigenvalues ``<= 0``.

Together: exactly ``k`` eigenvalues lie below ``+zero_tol``, all of them in
``[-zero_tol, zero_tol)``, so none below ``-zero_tol``: two factorisations per
minimum, rigid or floppy, or one where the engine hands over the factorisation its
last Newton step solved with (``solver``). Both theorems are applied to ``H`` itself,
so what is proven does not depend on where ``Q`` came from: a poor ``Q`` only makes
the proof fail, and the certificate then factorises ``H + zero_tol I`` itself.

Where that proof does not go through (a saddle, whose ``H + zero_tol I`` is not positive
definite, or a spectrum it cannot resolve), or is not tried (a network whose springs,
by Maxwell's count, leave more floppy modes than it looks for), the counts come from
Sylvester's law of inertia (:func:`_counts_by_inertia`): the number of eigenvalues
below a shift ``s`` is
the number of negative pivots of an ``LDL^T`` factorisation of ``H - s I``
(:func:`openmm_chain.factorize.inertia`, SuperLU in symmetric mode), at
``s = -zero_tol`` and ``s = +zero_tol``. Every factorisation is in METIS's
nested-dissection order (:func:`openmm_chain.factorize.fill_reducing_order`).

At a saddle, the eigenvector of the lowest eigenvalue (shift-invert Lanczos at a shift
below it, found by bisection on the inertia) is returned in ``escape`` so that the
engine can step off the saddle and minimise again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as sla

from .factorize import cholesky, fill_reducing_order, inertia

__all__ = ["Certificate", "certify", "rigid_modes", "default_zero_tol", "KINDS"]

#: What a certified point is: a minimum, a saddle (a negative eigenvalue beyond the
#: rigid-body modes), not stationary (max |F| above the tolerance), or unknown (the
#: inertia could not be determined: a singular or pivoted factorisation).
KINDS = ("minimum", "saddle", "not stationary", "unknown")


@dataclass(frozen=True, eq=False)
class Certificate:
    """What was checked at a relaxed state.

    Attributes
    ----------
    kind : str
        One of :data:`KINDS`.
    max_force : float, kJ/mol/nm
        Largest force component, double precision.
    tolerance : float, kJ/mol/nm
        The stationarity tolerance ``max_force`` was held to.
    zero_tol : float, kJ/mol/nm^2
        Eigenvalues with ``|lambda| < zero_tol`` count as zero.
    rigid_modes : int
        Independent rigid-body motions at ``x`` (3 in 2D, 6 in 3D, fewer if collinear).
    zero_modes : int or None
        Floppy modes: zero eigenvalues beyond the rigid-body ones.
    negative_modes : int or None
        Eigenvalues below ``-zero_tol``.
    lowest_eigenvalue : float or None, kJ/mol/nm^2
        At a saddle, the lowest eigenvalue (its eigenvector is ``escape``).
    escape : ndarray, shape (n, d), or None
        Unit direction of negative curvature (saddles only).
    """

    kind: str
    max_force: float
    tolerance: float
    zero_tol: float
    rigid_modes: int
    zero_modes: int | None
    negative_modes: int | None
    lowest_eigenvalue: float | None = None
    escape: np.ndarray | None = None

    @property
    def is_minimum(self) -> bool:
        return self.kind == "minimum"


def default_zero_tol(chain) -> float:
    """``1e-7 gamma / spacing`` (kJ/mol/nm^2): seven decades below a lattice spring's
    stiffness ``gamma / a``. A floppy mode stiffened by a residual force ``F`` has an
    eigenvalue ~ ``F / a``, ~1e-10 at the default force tolerance, well below this."""
    return 1e-7 * chain.gamma / chain.spacing


def rigid_modes(x) -> np.ndarray:
    """Orthonormal basis of the rigid-body motions at positions ``x`` (n, d).

    Returns
    -------
    ndarray, shape (n d, r)
        Columns span the d translations and the d(d-1)/2 infinitesimal rotations about
        the centre of mass; ``r`` is their rank (one rotation fewer for collinear
        positions in 3D, where the rotation about the line moves nothing).
    """
    x = np.asarray(x, dtype=float)
    n, d = x.shape
    c = x - x.mean(axis=0)
    cols = []
    for a in range(d):
        t = np.zeros((n, d))
        t[:, a] = 1.0
        cols.append(t.ravel())
    for a in range(d):
        for b in range(a + 1, d):
            r = np.zeros((n, d))
            r[:, a], r[:, b] = -c[:, b], c[:, a]
            cols.append(r.ravel())
    M = np.column_stack(cols)
    u, s, _ = np.linalg.svd(M, full_matrices=False)
    keep = s > 1e-10 * s.max()
    return u[:, keep]


def certify(x, forces, H, *, tolerance: float, zero_tol: float,
            want_escape: bool = True, springs: int | None = None,
            solver=None) -> Certificate:
    """Certify positions ``x`` as a minimum, a saddle or not stationary.

    Parameters
    ----------
    x : ndarray, shape (n, d), nm
    forces : ndarray, shape (n, d), kJ/mol/nm
        Forces at ``x`` in double precision.
    H : sparse matrix, shape (n d, n d)
        Hessian at ``x``.
    tolerance : float, kJ/mol/nm
    zero_tol : float, kJ/mol/nm^2
    want_escape : bool
        At a saddle, also compute the lowest eigenpair (a few more factorisations).
    springs : int, optional
        The network's number of springs, if known: where Maxwell's count
        ``d n - springs - rigid modes`` exceeds :data:`MAX_FLOPPY_BOUNDED`, the counts
        come from the inertia at once (cheaper for floppy networks; the same counts).
    solver : object with ``solve(b)``, optional
        An approximate inverse of ``H + s I`` for a small shift ``s > 0``: Newton's last
        factorisation, made at a point next to ``x`` (:class:`MinimizeResult`'s
        ``factor``). The iteration that finds the near-null space (:func:`_near_null`) then runs
        with it, and the certificate saves its own factorisation of ``H + zero_tol I``.
        What it proves does not rest on ``solver``: Kahan's bound and the interlacing
        factorisation are computed with ``H`` itself. Where the proof does not go
        through with it, the certificate proceeds as without it. Consumed: its
        ``release()`` (if it has one) is called once that iteration is done,
        before the certificate's next factorisation.

    Returns
    -------
    Certificate
    """
    x = np.asarray(x, dtype=float)
    fmax = float(np.max(np.abs(forces)))
    rigid = rigid_modes(x)
    n_rigid = int(rigid.shape[1])
    H = sparse.csc_matrix(H)
    n, d = x.shape
    order = fill_reducing_order(H, d)
    counts = None
    # Maxwell's count of the springs alone (degrees of freedom less springs less rigid
    # modes) says how many floppy modes to expect in a network below isostaticity: far
    # more than the near-null iteration looks for, and then the inertia counts are
    # cheaper than its failed attempt (a diluted 2D network of 8000 nodes at z = 3.5,
    # 228 floppy modes: 0.3 s against 1.3-1.7 s). A choice of path only: both give the
    # same counts.
    if springs is None or d * n - int(springs) - n_rigid <= MAX_FLOPPY_BOUNDED:
        counts = _counts_by_cholesky(rigid, H, order, zero_tol, solver=solver)
    _release(solver)  # (released there already) where it is not tried: not needed below
    if counts is None:
        counts = _counts_by_inertia(H, order, zero_tol)
    below_minus, below_plus = counts
    common = dict(max_force=fmax, tolerance=float(tolerance), zero_tol=float(zero_tol),
                  rigid_modes=n_rigid)
    if below_minus is None or below_plus is None:
        return Certificate(kind="unknown", zero_modes=None, negative_modes=None, **common)
    zero = below_plus - below_minus - n_rigid
    if below_minus > 0:
        lam, vec = (None, None)
        if want_escape:
            lam, vec = lowest_eigenpair(H, -zero_tol, order)
            vec = None if vec is None else vec.reshape(x.shape)
        kind = "saddle" if fmax <= tolerance else "not stationary"
        return Certificate(kind=kind, zero_modes=max(zero, 0), negative_modes=below_minus,
                           lowest_eigenvalue=lam, escape=vec, **common)
    kind = "minimum" if fmax <= tolerance and zero >= 0 else "not stationary"
    return Certificate(kind=kind, zero_modes=max(zero, 0), negative_modes=0, **common)


#: Largest number of floppy modes (beyond the rigid-body ones) that
#: :func:`_counts_by_cholesky` looks for (:func:`_near_null`); with more, the counts
#: come from :func:`_counts_by_inertia` (a block of that many vectors costs more than the
#: factorisations it saves).
MAX_FLOPPY_BOUNDED = 64
#: Spare columns of the near-null iteration beyond the modes it has found.
_SPARE = 4
#: Ritz values below ``_SOFT * zero_tol`` count as near-null modes the block must hold
#: (the block widens for them, and Kahan's bound waits while they fall): a floppy mode's
#: Ritz value starts at a few to tens of zero_tol when the solver is Newton's factor
#: (3-22 zero_tol measured), far below the stiffest networks' lowest elastic modes
#: (4e3-1e4 zero_tol on the rigid 2D and 3D patches of 1e4-1e5 nodes).
_SOFT = 1e3


def _counts_by_inertia(H, order, zero_tol: float):
    """``(below -zero_tol, below +zero_tol)`` eigenvalue counts of ``H`` by two ``LDL^T``
    factorisations (Sylvester); a count is None where its factorisation is singular or
    had to pivot."""
    eye = sparse.identity(H.shape[0], format="csc")
    return inertia(H + zero_tol * eye, order), inertia(H - zero_tol * eye, order)


def _counts_by_cholesky(Q, H, order, zero_tol: float, iterations: int = 12, solver=None):
    """``(0, k)``: the ``k`` eigenvalues of ``H`` below ``+zero_tol`` all lie in
    ``[-zero_tol, zero_tol)``, proven by Kahan's bound and Cauchy's interlacing (module
    docstring); None where the proof does not go through. ``Q``: the rigid modes
    (:func:`rigid_modes`).

    The near-null subspace comes from a preconditioned iteration (:func:`_near_null`) with
    ``solver`` where one is given (:func:`certify`), else with the Cholesky factor of
    ``H + zero_tol I`` (which exists only if no eigenvalue is at or below ``-zero_tol``:
    None at a saddle); then the pinned submatrix's factorisation
    (:func:`_at_most_below`): two factorisations in all, one with a ``solver``. Where
    the proof fails with ``solver`` (its shift too large for the iteration to resolve
    the spectrum, or a mode it missed), it is tried again as without one."""
    H = sparse.csr_matrix(H)
    scale = _product_roundoff(H)
    if solver is not None:
        near = _near_null(Q, H, solver, zero_tol, scale, iterations)
        # done with it, whatever comes next: free it before the next factorisation
        # (a 3D network of 1e5 nodes: two factors of ~8e8 nonzeros do not fit in 24 GB)
        _release(solver)
        if near is not None and _at_most_below(H, near, order, zero_tol):
            return 0, near.shape[1]
    plus = cholesky(H + zero_tol * sparse.identity(H.shape[0], format="csr"), order)
    if plus is None:
        return None  # an eigenvalue at or below -zero_tol: the inertia says how many
    near = _near_null(Q, H, plus, zero_tol, scale, iterations)
    del plus  # freed before the pinned factorisation, as the solver above
    if near is None:
        return None
    return (0, near.shape[1]) if _at_most_below(H, near, order, zero_tol) else None


def _release(solver):
    """Free ``solver``'s factor (``release()``, where it has one); again is harmless."""
    if hasattr(solver, "release"):
        solver.release()


def _near_null(Q, H, solver, zero_tol: float, scale: float, iterations: int):
    """An orthonormal basis of ``k`` vectors on which Kahan's bound proves ``k``
    eigenvalues of ``H`` in ``[-zero_tol, zero_tol)``, ``k`` at least the rigid modes
    ``Q``'s number; None where none is found in ``iterations`` solves.

    A block preconditioned inverse iteration with Rayleigh-Ritz (PINVIT; LOBPCG without
    its third block: Knyazev, SIAM J. Sci. Comput. 23, 517 (2001)) beside the rigid
    modes, ``solver`` (an approximate ``(H + s I)^-1``, ``s > 0`` small) the
    preconditioner: the block ``X`` (orthogonal to ``Q``) and its Ritz values ``theta``
    with ``H`` are replaced by ``H``'s Ritz vectors in ``span[X, solver(H X - X
    theta)]``, the lowest as many as ``X`` has. With the exact ``(H + s I)^-1`` that
    span holds the plain inverse iteration's ``solver(X)``, which amplifies each
    eigenvector by ``~1 / (lambda + s)``; with the factor of a Hessian that differs from
    ``H`` (Newton's, made before its last step) the residual still takes it to ``H``'s
    own near-null space, where the plain iteration stays in the other matrix's (measured
    on the relaxed 3D fcc ball of 1e5 nodes, 47 floppy modes, where that step changed
    ``H`` by up to 447 zero_tol: after the first step the plain iteration's floppy Ritz
    values were 16-22 zero_tol and stayed there; with the residual, 1e-5..6e-3 zero_tol
    after one more, proven after two). The rigid modes stay in the block as they are (at
    a stationary point they are eigenvectors of eigenvalue ~ the residual force, far
    below ``zero_tol``), so only the vectors beside them are solved for.

    The block (``2 _SPARE`` columns at first, fewer where there is less room beside
    ``Q``) widens while all but ``_SPARE`` of its Ritz values are below ``_SOFT
    zero_tol``, up to ``MAX_FLOPPY_BOUNDED + _SPARE`` columns; at that width, too many
    below ``zero_tol`` itself end the search (more floppy modes than it looks for).
    Kahan's bound is tried once the count ``k`` is the same in two steps running (one
    step may hold only the rigid modes below ``zero_tol``, with floppy ones still above
    it); the iteration gives up where the bound's residual did not fall 4x twice in a
    row (the solver of a matrix too far from ``H``)."""
    r = Q.shape[1]
    n = H.shape[0]
    rng = np.random.default_rng(0)
    room = n - r  # dimensions beside the rigid modes
    if room == 0:
        return Q if _kahan_test(H, Q, zero_tol, scale)[0] else None
    m = min(2 * _SPARE, room)
    X = HX = np.empty((n, 0))
    W = solver.solve(_beside([Q], rng.standard_normal((n, m))))
    solves = 1
    if not np.all(np.isfinite(W)):
        return None  # a solver that breaks down proves nothing: not found
    last, stalls, last_k, before = np.inf, 0, -1, None
    while True:
        # the search space: X and W's part beside [Q, X]; its Ritz vectors with H
        W = _beside([Q, X], W)
        HW = H @ W
        m = min(m, X.shape[1] + W.shape[1])
        if m == 0:  # pragma: no cover - a solver that maps everything into span Q
            return None
        theta, X, HX = _ritz(X, HX, W, HW, m)
        floppy = int(np.sum(theta < zero_tol))
        soft = int(np.sum(theta < _SOFT * zero_tol))
        # the block may be too small: widen it, unless it fills the room beside Q. Too
        # many below zero_tol: beyond what it looks for, give up; too many only below
        # _SOFT zero_tol (eigenvalues above zero_tol, or floppy modes on their way
        # down), widen up to that and go on
        full = m >= MAX_FLOPPY_BOUNDED + _SPARE
        if floppy > m - _SPARE and m < room and full:
            return None
        if (floppy if full else soft) > m - _SPARE and m < room:
            extra = min(m, MAX_FLOPPY_BOUNDED + _SPARE - m, room - m)
            W = rng.standard_normal((n, extra))
            m += extra
            last, stalls, last_k, before = np.inf, 0, -1, None
            continue
        k = r + floppy
        # the soft Ritz values above zero_tol are floppy modes still on their way down,
        # or eigenvalues above zero_tol whose Ritz values have settled (within 1 %)
        settled = soft == floppy or (
            before is not None and before.size == theta.size
            and np.all(np.abs(theta[floppy:soft] - before[floppy:soft])
                       <= 0.01 * theta[floppy:soft]))
        before = theta
        if k == last_k and settled:
            near = np.hstack([Q, X[:, :floppy]])
            ok, residual = _kahan_test(H, near, zero_tol, scale)
            if ok:
                return near
            # not converging to H's near-null subspace: twice in a row the residual
            # did not fall 4x
            stalls = stalls + 1 if residual > 0.25 * last else 0
            if stalls >= 2:
                return None
            last = residual
        else:
            last, stalls = np.inf, 0
        last_k = k
        if solves >= iterations:
            return None
        W = solver.solve(HX - X * theta)
        solves += 1
        if not np.all(np.isfinite(W)):
            return None


def _ritz(X, HX, W, HW, m):
    """The lowest ``m`` Ritz values of ``H`` in ``span [X, W]`` (orthonormal columns,
    ``X`` orthogonal to ``W``; ``HX = H X``, ``HW = H W``), their Ritz vectors and
    ``H`` times them; the blocks are never joined (a copy of 2e5 x 100 each time)."""
    a = X.shape[1]
    T = np.empty((a + W.shape[1],) * 2)
    T[:a, :a] = X.T @ HX
    T[:a, a:] = HX.T @ W  # X^T H W, H symmetric
    T[a:, :a] = T[:a, a:].T
    T[a:, a:] = W.T @ HW
    theta, Y = np.linalg.eigh(_symmetric(T))
    Y = Y[:, :m]
    return theta[:m], X @ Y[:a] + W @ Y[a:], HX @ Y[:a] + HW @ Y[a:]


def _beside(blocks, M):
    """An orthonormal basis of ``M``'s columns less their part in the span of
    ``blocks`` (matrices of orthonormal columns, orthogonal to one another).

    Block classical Gram-Schmidt, twice, then an orthonormalisation of what is left from
    the eigenvectors of its Gram matrix (SVQB: Stathopoulos and Wu, SIAM J. Sci. Comput.
    23, 2165 (2002)): matrix products only, where Householder QR of the joined blocks
    took 1.3 s each time (14 s of a 21 s certificate) on a 2D network of 1e5 nodes. The
    Gram matrix resolves directions down to 1e-7 of the largest (each column scaled to
    unit length first); what lies below (a solve with ``(H + tau I)^-1`` amplifies the
    near-null directions by up to ``1 / tau`` over the rest) is taken in another round,
    beside the directions found. Dropped: columns with less than 1e-13 of their length
    beside the blocks, and directions at the round-off of the projection (which grows
    as a column shrinks); never more directions than ``M`` has columns."""
    size = np.linalg.norm(M, axis=0)
    blocks = [P for P in blocks if P.shape[1]]
    found = []
    for _ in range(4):
        R = M
        for _sweep in range(2):
            for P in blocks + found:
                R = R - P @ (P.T @ R)
        length = np.linalg.norm(R, axis=0)
        alive = length > 1e-13 * size
        if not np.any(alive):
            break
        # each column scaled to unit length: its round-off grows as it shrank
        noise = np.sqrt(alive.sum()) * np.finfo(float).eps * np.max(size[alive] / length[alive])
        R = R[:, alive] / length[alive]
        lam, U = np.linalg.eigh(R.T @ R)
        sigma = np.sqrt(np.maximum(lam, 0.0))
        resolved = sigma > 1e-7 * sigma.max()
        keep = resolved & (sigma > 1e2 * noise)
        keep[:max(keep.size - (M.shape[1] - sum(F.shape[1] for F in found)), 0)] = False
        if not np.any(keep):
            break
        N = R @ (U[:, keep] / sigma[keep])
        # once more beside everything, now that N is well conditioned
        for P in blocks + found:
            N = N - P @ (P.T @ N)
        lam, U = np.linalg.eigh(N.T @ N)
        found.append(N @ (U / np.sqrt(lam)))
        if np.all(resolved | (sigma <= 1e2 * noise)):
            break  # nothing left that another round could resolve
    if not found:
        return np.empty((M.shape[0], 0))
    return found[0] if len(found) == 1 else np.hstack(found)


def _at_most_below(H, Q, order, zero_tol: float) -> bool:
    """Whether ``H`` has at most ``k = Q.shape[1]`` eigenvalues ``<= zero_tol``: true if
    the principal submatrix of ``H - zero_tol I`` without ``k`` rows (those where the
    basis ``Q`` of the near-null subspace is best conditioned: QR with column pivoting of
    ``Q^T``) is positive definite, by Cauchy's interlacing theorem (the smallest
    eigenvalue of that submatrix is at most the ``k+1``-th of the whole)."""
    from scipy.linalg import qr

    k = Q.shape[1]
    pinned = qr(Q.T, mode="r", pivoting=True)[1][:k]
    keep = np.ones(H.shape[0], dtype=bool)
    keep[pinned] = False
    index = np.cumsum(keep) - 1
    sub = H[keep][:, keep] - zero_tol * sparse.identity(int(keep.sum()), format="csr")
    return cholesky(sub, index[order[keep[order]]]) is not None


def _product_roundoff(H) -> float:
    """``m u ||H||_1`` (``m`` the most nonzeros in a row of the CSR ``H``, ``u`` the unit
    round-off): what round-off can hide in ``H @ q`` for a unit vector ``q``."""
    row_nnz = int(np.max(np.diff(H.indptr), initial=0))
    norm1 = float(abs(H).sum(axis=0).max()) if H.nnz else 0.0
    return row_nnz * np.finfo(float).eps * norm1


def _kahan_test(H, Q, zero_tol: float, scale: float):
    """Kahan's bound: whether ``H`` has ``Q.shape[1]`` eigenvalues in ``[-zero_tol,
    zero_tol)`` (``Q`` orthonormal columns up to round-off), and the widened residual it
    was judged on.

    The residual is widened by what floating point can hide: the error of the computed
    ``H @ Q`` (``sqrt(k)`` times ``scale``, :func:`_product_roundoff`) and the departure
    of ``Q`` from orthonormality (``2 ||Q^T Q - I||_2 max |theta|``); both are ~1e-14
    zero_tol on relaxed networks."""
    HQ = H @ Q
    T = Q.T @ HQ
    theta = np.linalg.eigvalsh(_symmetric(T))
    k = Q.shape[1]
    ortho = float(np.linalg.norm(Q.T @ Q - np.eye(k), 2))
    residual = (float(np.linalg.norm(HQ - Q @ T, 2)) + np.sqrt(k) * scale
                + 2.0 * ortho * float(np.max(np.abs(theta), initial=0.0)))
    ok = bool(np.all(theta - residual >= -zero_tol) and np.all(theta + residual < zero_tol))
    return ok, residual


def _symmetric(T):
    return 0.5 * (T + T.T)


def lowest_eigenpair(H, below: float, order=None):
    """Lowest eigenvalue and unit eigenvector of ``H``, known to be ``< below``.

    A lower bound ``lo`` (Gershgorin) is tightened by bisection on the inertia until only
    the lowest eigenvalue lies below the midpoint's upper end; then shift-invert Lanczos
    at ``lo`` converges to it (it is the eigenvalue nearest ``lo``)."""
    H = sparse.csc_matrix(H)
    eye = sparse.identity(H.shape[0], format="csc")
    absH = abs(H)
    lo = float(np.min(H.diagonal() - (np.asarray(absH.sum(axis=1)).ravel()
                                      - np.abs(H.diagonal()))))
    hi = float(below)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        count = inertia(H - mid * eye, order)
        if count is None:
            break
        if count == 0:
            lo = mid
        else:
            hi = mid
            if count == 1:
                break
    # a fixed start vector: ARPACK's own is random (its generator's state carries over
    # from call to call), and the escape direction, to round-off, decides the path of
    # the minimisation that follows (a study trial with two escapes gave dRg^2 differing
    # by 3e-7 between runs of the same seed)
    v0 = np.random.default_rng(0).standard_normal(H.shape[0])
    try:
        vals, vecs = sla.eigsh(H, k=1, sigma=lo - 1e-9 * max(abs(lo), 1.0), which="LM",
                               v0=v0)
    except (RuntimeError, sla.ArpackNoConvergence):  # pragma: no cover - ARPACK failure
        return None, None
    v = vecs[:, 0]
    return float(vals[0]), v / np.linalg.norm(v)
