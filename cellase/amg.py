"""The iterative ``"amg"`` backend of :mod:`cellase.linalg`: CG preconditioned by AMG.

Conjugate gradients preconditioned by one V-cycle of pyamg's
smoothed-aggregation algebraic multigrid (:class:`AMGSolver`), for the
Newton systems of monolayers too large to factorise. It is reached through
:func:`cellase.linalg.factorize` (``backend="amg"``), which factorises systems
below :data:`cellase.linalg.AMG_MIN_SIZE` unknowns directly instead; its
names are re-exported there.

Examples
--------
>>> import numpy as np
>>> import scipy.sparse as sp
>>> from cellase.amg import AMGSolver
>>> a = sp.diags([-np.ones(99), 2.0 * np.ones(100), -np.ones(99)], [-1, 0, 1]).tocsr()
>>> x = AMGSolver(a, rtol=1e-10).solve(np.ones(100))
>>> bool(np.allclose(a @ x, 1.0))
True
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .errors import NotPositiveDefiniteError, ParameterError, missing_backend

try:  # optional: the iterative backend
    import pyamg as _pyamg
except ImportError:  # pragma: no cover - depends on the environment
    _pyamg = None

__all__ = [
    "AMGSolver",
    "AMG_COUNTERS",
    "AMG_MAXITER",
    "AMG_OPTIONS",
    "AMG_REUSE",
    "AMG_RTOL",
    "HAVE_PYAMG",
    "clear_amg_cache",
    "require_pyamg",
    "reset_amg_counters",
]

#: True when pyamg is importable (needed by the ``"amg"`` backend).
HAVE_PYAMG: bool = _pyamg is not None


def require_pyamg(name: str, what: str = "solver") -> None:
    """Raise ParameterError when pyamg, which backend *name* needs, is not importable.

    Examples
    --------
    >>> require_pyamg("amg") if HAVE_PYAMG else None
    """
    if not HAVE_PYAMG:
        raise missing_backend(what, name, "pyamg, which is not importable", "pip install pyamg")


#: pyamg's smoothed aggregation as the ``"amg"`` backend builds it: 2 × 2
#: blocks (one node's in-plane DOFs, when the size is even), prolongation
#: smoothing weighted row by row (no spectral-radius estimate), no candidate
#: improvement, and a dense pseudo-inverse on a coarsest level of at most
#: 250 block rows. Measured on the first Newton Hessian of the
#: 203-cell monolayer (666k DOFs, CPU seconds on the loaded 2-core machine;
#: SuperLU factorises it in 4.4 s): set-up 1.29 s, CG to 1e-2 in 3 iterations
#: (0.5 s), to 1e-6 in 191 (29.8 s); pyamg's default prolongation smoothing
#: 1.71 s and 218 iterations to 1e-6; pyamg's candidate improvement 1.47 s
#: and 163 iterations (3 to 1e-2) — possibly worth it, not yet measured on
#: whole relaxations; a coarsest level of 1,000 blocks changed nothing. The smoothers are pyamg's
#: defaults, written out because CG needs them: a symmetric block
#: Gauss–Seidel sweep before and after the coarse correction (and R = Pᵀ)
#: make the V-cycle a symmetric operator, positive definite when A is.
AMG_OPTIONS: dict[str, Any] = {
    "max_coarse": 250,
    "smooth": ("jacobi", {"omega": 4.0 / 3.0, "weighting": "local"}),
    "improve_candidates": None,
    "presmoother": ("block_gauss_seidel", {"sweep": "symmetric"}),
    "postsmoother": ("block_gauss_seidel", {"sweep": "symmetric"}),
}

#: A hierarchy's prolongations are reused this many times for later matrices
#: of the same sparsity pattern (Newton's next Hessians) before a hierarchy
#: is built afresh; only the Galerkin coarse operators ``Pᵀ A P`` and the
#: smoothers are recomputed. With P of full column rank and A positive
#: definite, ``Pᵀ A P`` is positive definite too, so the V-cycle stays a
#: valid (symmetric positive-definite) preconditioner; only its quality can
#: drift as A changes. Measured on two successive 203-cell Hessians: set-up
#: 0.37 s instead of 1.29 s, CG iterations unchanged (3 to 1e-2, 191 to
#: 1e-6). 0 turns reuse off.
AMG_REUSE = 8

#: Iteration cap of one CG solve of the ``"amg"`` backend (it then returns
#: its last iterate, a descent direction; :attr:`AMGSolver.status` says so).
AMG_MAXITER = 500

#: Relative residual of an ``"amg"`` solve when :func:`factorize` is given no
#: ``rtol`` (a near-exact solve; :class:`cellase.optimize.Newton` passes its
#: inexact-Newton forcing term instead).
AMG_RTOL = 1e-8

#: Work counters of the ``"amg"`` backend since the process started (or since
#: :func:`reset_amg_counters`): hierarchies built afresh (``setups``) and from
#: reused prolongations (``reuses``), their seconds (``setup_s``), solves, CG
#: iterations, matrices refused by the diagonal test (``refused``), solves
#: that met negative curvature (``negative``), direct factorisations of
#: systems below :data:`AMG_MIN_SIZE` (``direct``).
AMG_COUNTERS: dict[str, float] = {}


def reset_amg_counters() -> dict[str, float]:
    """Zero :data:`AMG_COUNTERS` and return their previous values.

    Examples
    --------
    >>> _ = reset_amg_counters()
    >>> AMG_COUNTERS["solves"]
    0
    """
    old = dict(AMG_COUNTERS)
    AMG_COUNTERS.update(
        setups=0, reuses=0, setup_s=0.0, solves=0, iterations=0, refused=0, negative=0, direct=0
    )
    return old


reset_amg_counters()

#: The prolongations kept for reuse (one sparsity pattern: the last one set up afresh).
_REUSE: dict[str, Any] = {}


def clear_amg_cache() -> None:
    """Drop the prolongations the ``"amg"`` backend keeps for reuse (:data:`AMG_REUSE`).

    Examples
    --------
    >>> clear_amg_cache()
    """
    _REUSE.clear()


def _pattern_key(a: sp.bsr_matrix) -> tuple:
    """One key per sparsity pattern (and block size) of a BSR matrix."""
    return (
        a.shape,
        a.blocksize,
        a.nnz,
        hash(a.indptr.tobytes()),
        hash(a.indices.tobytes()),
    )


def _hierarchy(a: sp.spmatrix) -> Any:
    """A smoothed-aggregation hierarchy for *a*: fresh, or on the kept prolongations."""
    from pyamg.multilevel import MultilevelSolver
    from pyamg.relaxation.smoothing import change_smoothers

    key = _pattern_key(a)
    if _REUSE.get("key") == key and _REUSE["uses"] < AMG_REUSE:
        _REUSE["uses"] += 1
        AMG_COUNTERS["reuses"] += 1
        levels = []
        for p, r in _REUSE["prolongations"]:
            level = MultilevelSolver.Level()
            level.A, level.P, level.R = a, p, r
            levels.append(level)
            a = r @ a @ p  # the Galerkin coarse operator, as pyamg forms it
        level = MultilevelSolver.Level()
        level.A = a
        ml = MultilevelSolver([*levels, level], coarse_solver="pinv")
        change_smoothers(ml, AMG_OPTIONS["presmoother"], AMG_OPTIONS["postsmoother"])
        return ml
    AMG_COUNTERS["setups"] += 1
    ml = _pyamg.smoothed_aggregation_solver(a, **AMG_OPTIONS)
    _REUSE.clear()
    if AMG_REUSE > 0:  # keep P and R only (not the operators: they are rebuilt)
        _REUSE.update(key=key, uses=0, prolongations=[(lv.P, lv.R) for lv in ml.levels[:-1]])
    return ml


def _check_diagonal_blocks(a: sp.spmatrix, blocksize: int) -> None:
    """Raise NotPositiveDefiniteError when a diagonal entry (or 2 × 2 block) is not PD.

    Principal submatrices of a positive-definite matrix are positive
    definite: a certain and cheap test, the one that catches a node whose
    own bonds are compressed.
    """
    d = a.diagonal()
    bad = int(np.count_nonzero(~(d > 0.0)))
    if not bad and blocksize == 2:
        xy = a.diagonal(1)[0::2]
        bad = int(np.count_nonzero(~(d[0::2] * d[1::2] - xy * xy > 0.0)))
    if bad:
        AMG_COUNTERS["refused"] += 1
        raise NotPositiveDefiniteError(
            f"{bad} diagonal {'entries' if blocksize == 1 else '2 × 2 blocks'} of the matrix "
            "are not positive definite"
        )


class AMGSolver:
    """Conjugate gradients preconditioned by smoothed-aggregation AMG (the ``"amg"`` backend).

    For symmetric positive-definite systems too large to factorise: the
    Newton relaxation of monolayers of thousands of cells (millions of
    DOFs; ``benchmarks/monolayer.py --cells``). The preconditioner is one
    V-cycle of a pyamg smoothed-aggregation hierarchy (:data:`AMG_OPTIONS`),
    built for the matrix or — for the next matrices of the same sparsity
    pattern, up to :data:`AMG_REUSE` times — on the last hierarchy's
    prolongations with fresh coarse operators. It is a fixed symmetric
    positive-definite operator when A is positive definite, so CG applies;
    each :meth:`solve` runs preconditioned CG from zero to the relative
    residual ``rtol``.

    Parameters
    ----------
    a : scipy.sparse matrix, shape (n, n)
        Symmetric matrix (a CSC matrix is read as its transpose, the same
        matrix, without a copy).
    check_pd : bool
        True (default): refuse a matrix found not positive definite, by
        :class:`NotPositiveDefiniteError` — here when one of its diagonal
        entries (2 × 2 diagonal blocks, with ``blocksize`` 2) is not
        positive definite, and in :meth:`solve` when CG meets negative
        curvature (``pᵀAp ≤ 0``) or an indefinite preconditioner
        (``rᵀz ≤ 0``). That is no proof of positive definiteness: CG only
        sees the Krylov space of the right-hand side, but on that space its
        iterate is then a descent direction, all that Newton needs. False:
        no test (A positive semi-definite by construction); a solve that
        meets negative curvature returns its last iterate (truncated
        Newton–CG), still a descent direction.
    rtol : float, optional
        Relative residual ``‖b − A x‖ / ‖b‖`` of every solve (default
        :data:`AMG_RTOL`).
    maxiter : int
        Iteration cap of one solve (default :data:`AMG_MAXITER`); the last
        iterate is returned when it is reached.
    blocksize : int, optional
        Block size of the aggregation and of the smoother (default 2 — one
        network node's x and y — when n is even, else 1).

    Attributes
    ----------
    backend : str
        ``"amg"``.
    iterations : int
        CG iterations of the last solve.
    residual : float
        Relative residual ``‖b − A x‖ / ‖b‖`` of the last solve (CG's
        recursively updated residual).
    status : str
        How the last solve ended: ``"converged"``, ``"maxiter"`` or
        ``"negative curvature"``.

    Raises
    ------
    NotPositiveDefiniteError
        ``check_pd`` and the matrix found not positive definite (above).
    cellase.errors.ParameterError
        pyamg not installed; a bad rtol, maxiter or blocksize.

    Examples
    --------
    >>> import numpy as np
    >>> import scipy.sparse as sp
    >>> n = 400
    >>> lap = sp.diags([-np.ones(n - 1), 2.0 * np.ones(n), -np.ones(n - 1)], [-1, 0, 1])
    >>> amg = AMGSolver(lap.tocsr(), rtol=1e-10)
    >>> b = np.ones(n)
    >>> x = amg.solve(b)
    >>> bool(np.linalg.norm(lap @ x - b) <= 1e-10 * np.linalg.norm(b)), amg.status
    (True, 'converged')
    """

    backend = "amg"

    def __init__(
        self,
        a: sp.spmatrix,
        *,
        check_pd: bool = True,
        rtol: float | None = None,
        maxiter: int = AMG_MAXITER,
        blocksize: int | None = None,
    ):
        if _pyamg is None:  # pragma: no cover - depends on the environment
            require_pyamg("amg")
        rtol = AMG_RTOL if rtol is None else rtol
        if not (isinstance(rtol, float | int) and 0.0 < rtol < 1.0):
            raise ParameterError(f"rtol = {rtol!r} must be a number in (0, 1)")
        if not (isinstance(maxiter, int | np.integer) and maxiter >= 1):
            raise ParameterError(f"maxiter = {maxiter!r} must be an integer >= 1")
        n = a.shape[0]
        if a.ndim != 2 or a.shape[1] != n:
            raise ParameterError(f"the matrix must be square, got shape {a.shape}")
        if blocksize is None:
            blocksize = 2 if n % 2 == 0 else 1
        if not (isinstance(blocksize, int | np.integer) and blocksize >= 1 and n % blocksize == 0):
            raise ParameterError(f"blocksize = {blocksize!r} must be an integer >= 1 dividing {n}")
        # symmetric: CSC(A) is CSR(Aᵀ) = CSR(A), a view
        a = a.T if sp.issparse(a) and a.format == "csc" else sp.csr_matrix(a)
        self.check_pd = bool(check_pd)
        self.rtol = float(rtol)
        self.maxiter = int(maxiter)
        self.iterations = 0
        self.residual = math.nan
        self.status = ""
        if self.check_pd:
            _check_diagonal_blocks(a, blocksize)
        t0 = time.perf_counter()
        a = a.tobsr(blocksize=(blocksize, blocksize))
        self._ml = _hierarchy(a)
        self._a = self._ml.levels[0].A
        AMG_COUNTERS["setup_s"] += time.perf_counter() - t0

    @property
    def levels(self) -> int:
        """Number of levels of the multigrid hierarchy."""
        return len(self._ml.levels)

    def _vcycle(self, b: NDArray, lvl: int = 0) -> NDArray:
        """One V-cycle on ``A_lvl x = b`` from x = 0.

        pyamg's own (``MultilevelSolver.aspreconditioner``) also computes the
        residual norm before and after the cycle: two more fine-level
        products per CG iteration.
        """
        levels = self._ml.levels
        if lvl == len(levels) - 1:
            return np.asarray(self._ml.coarse_solver(levels[lvl].A, b)).reshape(b.shape)
        level = levels[lvl]
        x = np.zeros_like(b)
        level.presmoother(level.A, x, b)
        coarse = self._vcycle(level.R @ (b - level.A @ x), lvl + 1)
        x += level.P @ coarse
        level.postsmoother(level.A, x, b)
        return x

    def _pcg(self, b: NDArray) -> tuple[NDArray, int, str, float]:
        """Preconditioned CG from 0: (x, iterations, status, ‖r‖).

        Stops at negative curvature or an indefinite preconditioner with the
        last iterate (x = 0 is never returned for b ≠ 0: the preconditioned b,
        or b itself, stand in). While ``rᵀz > 0`` and ``pᵀAp > 0`` hold, every
        ``bᵀp_j = r_jᵀz_j > 0`` and every step length is positive, so
        ``bᵀx > 0``: x is a descent direction of ``½ xᵀAx − bᵀx``.
        """
        a = self._a
        x = np.zeros_like(b)
        r = b.copy()
        norm_r = float(np.linalg.norm(b))
        target = self.rtol * norm_r
        if not target > 0.0:
            return x, 0, "converged", norm_r
        z = self._vcycle(r)
        rz = float(r @ z)
        if not rz > 0.0:  # the preconditioner is not positive definite here
            return r, 0, "negative curvature", norm_r  # b itself: a descent direction
        p = z.copy()
        for k in range(self.maxiter):
            ap = a @ p
            curvature = float(p @ ap)
            if not curvature > 0.0:
                if k == 0:
                    return z, 0, "negative curvature", norm_r  # the preconditioned b
                return x, k, "negative curvature", norm_r
            alpha = rz / curvature
            x += alpha * p
            r -= alpha * ap
            norm_r = float(np.linalg.norm(r))
            if norm_r <= target:
                return x, k + 1, "converged", norm_r
            z = self._vcycle(r)
            rz_new = float(r @ z)
            if not rz_new > 0.0:
                return x, k + 1, "negative curvature", norm_r
            p *= rz_new / rz
            p += z
            rz = rz_new
        return x, self.maxiter, "maxiter", norm_r

    def solve(self, b: NDArray) -> NDArray:
        """An (inexact) solution x of ``A x = b``; b of shape (n,) or (n, k).

        Raises
        ------
        NotPositiveDefiniteError
            ``check_pd`` and CG met negative curvature (or an indefinite
            preconditioner); without ``check_pd`` the last iterate, a
            descent direction, is returned and :attr:`status` says so.
        """
        b = np.asarray(b, dtype=np.float64)
        if b.ndim == 2:
            return np.column_stack([self.solve(col) for col in b.T])
        x, k, status, norm_r = self._pcg(b)
        norm_b = float(np.linalg.norm(b))
        self.iterations, self.status = k, status
        self.residual = norm_r / norm_b if norm_b > 0 else 0.0
        AMG_COUNTERS["solves"] += 1
        AMG_COUNTERS["iterations"] += k
        if status == "negative curvature":
            AMG_COUNTERS["negative"] += 1
            if self.check_pd:
                raise NotPositiveDefiniteError(
                    f"CG met negative curvature in iteration {k + 1}: the matrix is not "
                    "positive definite"
                )
        return x

    __call__ = solve

    def __repr__(self) -> str:
        return f"AMGSolver(n={self._a.shape[0]}, levels={self.levels})"
