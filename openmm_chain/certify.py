"""The certificate of a 2D/3D minimum: stationary in double precision, and no direction
of negative curvature beyond the rigid-body motions.

Contract: :func:`certify` takes positions, the forces at them (double precision, from
whichever engine) and the Hessian (the analytic one of :mod:`openmm_chain.potentials`)
and returns a frozen :class:`Certificate`. It never calls a point a minimum that it has
not checked: ``kind`` is "minimum" only if ``max |F| <= tolerance`` and the Hessian has no
eigenvalue below ``-zero_tol``.

How (Sylvester's law of inertia; scikit-sparse's shifted Cholesky is not a dependency):
the number of eigenvalues of ``H`` below a shift ``s`` equals the number of negative
pivots of an ``LDL^T`` factorisation of ``H - s I``
(:func:`openmm_chain.minimize.inertia`, SuperLU in symmetric mode, in METIS's
nested-dissection order: :func:`openmm_chain.minimize.fill_reducing_order`). The counts
below ``s = -zero_tol`` and ``s = +zero_tol`` give

* ``negative_modes``: eigenvalues ``< -zero_tol`` (0 at a minimum; > 0 at a saddle);
* ``zero_modes``: eigenvalues in ``[-zero_tol, zero_tol)`` less the ``rigid_modes``
  (translations and rotations, d(d+1)/2 for a network that is not collinear; their
  eigenvalues vanish at any equilibrium): the floppy modes of the relaxed network.

The count at ``+zero_tol`` takes one factorisation; so does the one at ``-zero_tol``,
except where the eigenvalues below ``+zero_tol`` are proven to lie in
``[-zero_tol, zero_tol)`` from a subspace of that dimension (Kahan's residual bound,
:func:`_near_null_bounded`: the rigid-body modes, and the floppy ones found by a few
steps of inverse iteration with the first factorisation): then none is below
``-zero_tol``, and the certificate of a minimum costs one factorisation, not two.

At a saddle, the eigenvector of the lowest eigenvalue (shift-invert Lanczos at a shift
below it, found by bisection on the inertia) is returned in ``escape`` so that the
engine can step off the saddle and minimise again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse import linalg as sla

from .minimize import factor_symmetric, fill_reducing_order, inertia, negative_pivots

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
            want_escape: bool = True) -> Certificate:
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

    Returns
    -------
    Certificate
    """
    x = np.asarray(x, dtype=float)
    fmax = float(np.max(np.abs(forces)))
    n_rigid = int(rigid_modes(x).shape[1])
    H = sparse.csc_matrix(H)
    eye = sparse.identity(H.shape[0], format="csc")
    order = fill_reducing_order(H, x.shape[1])
    factor = factor_symmetric(H - zero_tol * eye, order)
    below_plus = negative_pivots(factor)
    below_minus = None
    if below_plus is not None and _near_null_bounded(x, H, factor, below_plus, zero_tol):
        below_minus = 0  # the only eigenvalues below +zero_tol lie in [-zero_tol, zero_tol)
    elif below_plus is not None:
        below_minus = inertia(H + zero_tol * eye, order)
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
#: :func:`_near_null_bounded` finds by subspace iteration; more fall back to a second
#: factorisation (a block of that many vectors costs more than it saves).
MAX_FLOPPY_BOUNDED = 64


def _near_null_bounded(x, H, factor, count: int, zero_tol: float,
                       iterations: int = 6) -> bool:
    """Whether the ``count`` eigenvalues of ``H`` below ``+zero_tol`` (the negative pivots
    of ``factor``, an ``LDL^T`` factorisation of ``H - zero_tol I``) all lie in
    ``[-zero_tol, zero_tol)``, proven from a ``count``-dimensional subspace (Kahan's
    theorem: for an orthonormal ``Q`` of ``k`` columns, with Ritz values ``theta`` (the
    eigenvalues of ``Q^T H Q``) and residual ``R = H Q - Q Q^T H Q``, ``H`` has ``k``
    eigenvalues ``lambda_i`` with ``|lambda_i - theta_i| <= ||R||_2``). Then these are
    the ``count`` eigenvalues below ``+zero_tol``, so none lies below ``-zero_tol``, and
    the certificate's second factorisation (``H + zero_tol I``) is not needed.

    The subspace: the rigid-body modes where ``count`` is their number (translations are
    exact null vectors at every equilibrium, rotations null up to the residual forces);
    otherwise (floppy modes) the rigid modes and ``count - r + 4`` random vectors (a
    fixed seed), a few steps of subspace iteration with ``factor`` (inverse iteration:
    ``(H - zero_tol I)^-1`` amplifies each eigenvector by ``1 / |lambda - zero_tol|``, so
    the near-null ones, and any eigenvalues just above ``zero_tol``, come to span the
    block; where more than the 4 spare columns' worth of eigenvalues lie within
    ``zero_tol`` above it, the bound may never hold and the second factorisation is
    taken) and Rayleigh-Ritz. A Ritz value below ``-zero_tol`` proves an eigenvalue
    there (the lowest Ritz value bounds the lowest eigenvalue from above): then it
    stops at once. Measured on a relaxed 3D fcc ball of 1e4 nodes (z = 8, dmax 0.9: 6
    rigid + 8 floppy modes): proven after 2 steps, 0.45 s each, against 12.8 s for the
    second factorisation.

    This rests on one inertia count (at ``+zero_tol``) and the subspace proof, where the
    two-factorisation certificate had two independent counts; both assume the
    factorisation's pivots have the signs of ``H``'s (a small backward error, as every
    inertia count does)."""
    Q = rigid_modes(x)
    r = Q.shape[1]
    if count < r or count - r > MAX_FLOPPY_BOUNDED:
        return False
    H = sparse.csr_matrix(H)
    scale = _product_roundoff(H)
    if count == r:
        return _kahan_bound(H, Q, zero_tol, scale)
    rng = np.random.default_rng(0)
    V = np.linalg.qr(np.hstack([Q, rng.standard_normal((H.shape[0], count - r + 4))]))[0]
    for it in range(iterations):
        V = np.linalg.qr(factor.solve(V))[0]
        if it >= 1:
            HV = H @ V
            theta, Y = np.linalg.eigh(_symmetric(V.T @ HV))
            if theta[0] < -zero_tol:
                return False  # an eigenvalue below -zero_tol: the count there says how many
            if _kahan_bound(H, V @ Y[:, :count], zero_tol, scale):
                return True
    return False


def _product_roundoff(H) -> float:
    """``m u ||H||_1`` (``m`` the most nonzeros in a row of the CSR ``H``, ``u`` the unit
    round-off): what round-off can hide in ``H @ q`` for a unit vector ``q``."""
    row_nnz = int(np.max(np.diff(H.indptr), initial=0))
    norm1 = float(abs(H).sum(axis=0).max()) if H.nnz else 0.0
    return row_nnz * np.finfo(float).eps * norm1


def _kahan_bound(H, Q, zero_tol: float, scale: float) -> bool:
    """Kahan's bound: ``H`` has ``Q.shape[1]`` eigenvalues in ``[-zero_tol, zero_tol)``
    (``Q`` orthonormal columns up to round-off).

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
    return bool(np.all(theta - residual >= -zero_tol) and np.all(theta + residual < zero_tol))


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
