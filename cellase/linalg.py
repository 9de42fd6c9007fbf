"""Sparse symmetric positive-definite solves: factorisations with an inertia check, and CG.

Every sparse solve of cellase goes through :func:`factorize`: the Newton
relaxation of networks (:mod:`cellase.optimize`), the condensed cell
tangent of the coupling (:mod:`cellase.coupling`) and the finite-element
block (:mod:`cellase.substrate.fem`). One vocabulary of backends:

``"auto"``
    CHOLMOD when scikit-sparse is importable, else SuperLU (resolved once,
    by :func:`resolve_backend`).
``"cholmod"``
    scikit-sparse's CHOLMOD Cholesky factorisation; it finds a matrix that
    is not positive definite while factorising it (the supernodal LLᵀ fails
    on any indefinite matrix; the simplicial LDLᵀ, which CHOLMOD's ``"auto"``
    mode may choose, need not: ``cholmod_mode="supernodal"`` where that
    matters).
``"superlu"`` (alias ``"splu"``)
    SciPy's SuperLU with a symmetric ordering (minimum degree on Aᵀ + A) and
    diagonal pivoting (``diag_pivot_thresh = 0``), so that ``P A Pᵀ = L U``
    is congruent to A: U's diagonal holds the pivots of ``A = L D Lᵀ``, and
    by Sylvester's law of inertia A is positive definite iff they are all
    positive (the check costs a copy of U; ``check_pd=False`` skips it).
``"amg"``
    Conjugate gradients preconditioned by one V-cycle of pyamg's
    smoothed-aggregation algebraic multigrid (:class:`AMGSolver`), for
    systems too large to factorise: Newton on monolayers of thousands of
    cells, whose SuperLU factorisation grows faster than the DOFs. Systems
    below :data:`AMG_MIN_SIZE` unknowns (the patches of Newton's local
    refinement, networks up to ~1,000 cells) are factorised directly with
    ``"auto"``'s backend. It is not a factorisation: :func:`factorize`
    returns an object with the same ``solve(b)``, and that solve is
    *inexact*, to a relative residual ``rtol`` (Newton passes its
    inexact-Newton forcing term). ``check_pd`` refuses, by
    :class:`NotPositiveDefiniteError`, a matrix with a diagonal entry or
    2 × 2 diagonal block that is not positive definite (at set-up) and a
    solve on which CG meets negative curvature (``pᵀAp ≤ 0``) — so Newton's
    exact Hessian falls back to the modified one as with a direct backend;
    without ``check_pd`` such a solve stops there and returns its last
    iterate, a descent direction (truncated Newton–CG).

A bad backend name raises :class:`cellase.errors.ParameterError`; a matrix
found not positive definite (or exactly singular) raises
:class:`NotPositiveDefiniteError`. CHOLMOD's symbolic analysis (fill-reducing
ordering, elimination tree) can be kept per sparsity pattern in a
:class:`SymbolicCache` and reused by every factorisation of that pattern.

Examples
--------
>>> import numpy as np
>>> import scipy.sparse as sp
>>> from cellase.linalg import factorize
>>> f = factorize(sp.csc_matrix([[4.0, 1.0], [1.0, 3.0]]), "superlu")
>>> f.backend, f.solve(np.array([1.0, 2.0])).round(6).tolist()
('superlu', [0.090909, 0.636364])
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from .errors import NotPositiveDefiniteError, ParameterError

__all__ = [
    "AMG_MIN_SIZE",
    "AMGSolver",
    "BACKENDS",
    "BACKEND_ALIASES",
    "AMG_RTOL",
    "HAVE_CHOLMOD",
    "HAVE_PYAMG",
    "NotPositiveDefiniteError",
    "SPDFactor",
    "SymbolicCache",
    "check_backend",
    "clear_amg_cache",
    "factorize",
    "reset_amg_counters",
    "resolve_backend",
]

try:  # optional: much faster and leaner than SuperLU on large systems
    from sksparse.cholmod import CholmodNotPositiveDefiniteError as _CholmodNotPD
    from sksparse.cholmod import analyze as _cholmod_analyze
    from sksparse.cholmod import cholesky as _cholmod_cholesky
except ImportError:  # pragma: no cover - depends on the environment
    _CholmodNotPD = None
    _cholmod_analyze = _cholmod_cholesky = None

try:  # optional: the iterative backend
    import pyamg as _pyamg
except ImportError:  # pragma: no cover - depends on the environment
    _pyamg = None

#: Backend names accepted by :func:`factorize` (besides the aliases).
BACKENDS = ("auto", "cholmod", "superlu", "amg")
#: Other spellings accepted for a backend (kept for existing user code).
BACKEND_ALIASES = {"splu": "superlu"}
#: True when scikit-sparse's CHOLMOD is importable (what ``"auto"`` picks then).
HAVE_CHOLMOD: bool = _cholmod_cholesky is not None
#: True when pyamg is importable (needed by the ``"amg"`` backend).
HAVE_PYAMG: bool = _pyamg is not None


def check_backend(name: str, what: str = "solver") -> str:
    """The canonical spelling of a backend name: one of :data:`BACKENDS`.

    Does not resolve ``"auto"`` (see :func:`resolve_backend`).

    Parameters
    ----------
    name : str
        One of :data:`BACKENDS` or an alias (``"splu"`` = ``"superlu"``).
    what : str
        Name of the parameter, for the error message.

    Returns
    -------
    str

    Raises
    ------
    cellase.errors.ParameterError
        An unknown name (the message names it and the valid ones).

    Examples
    --------
    >>> check_backend("splu"), check_backend("auto")
    ('superlu', 'auto')
    """
    canonical = BACKEND_ALIASES.get(name, name) if isinstance(name, str) else name
    if canonical not in BACKENDS:
        raise ParameterError(
            f"{what} = {name!r} is not known; valid: 'auto', 'cholmod', 'superlu', 'amg' "
            "(or 'splu', an alias of 'superlu')"
        )
    return canonical


def resolve_backend(name: str = "auto", what: str = "solver") -> str:
    """The backend that *name* selects here: ``"cholmod"``, ``"superlu"`` or ``"amg"``.

    ``"auto"`` is CHOLMOD when scikit-sparse is importable, else SuperLU
    (never the iterative ``"amg"``, which is only used when asked for).

    Parameters
    ----------
    name : str
        One of :data:`BACKENDS` or an alias (``"splu"`` = ``"superlu"``).
    what : str
        Name of the parameter, for the error message.

    Returns
    -------
    str

    Raises
    ------
    cellase.errors.ParameterError
        An unknown name, ``"cholmod"`` without scikit-sparse or ``"amg"``
        without pyamg.

    Examples
    --------
    >>> resolve_backend("splu")
    'superlu'
    >>> resolve_backend("auto") == ("cholmod" if HAVE_CHOLMOD else "superlu")
    True
    """
    canonical = check_backend(name, what)
    if canonical == "auto":
        return "cholmod" if HAVE_CHOLMOD else "superlu"
    if canonical == "cholmod" and not HAVE_CHOLMOD:
        raise ParameterError(
            f"{what} = {name!r} needs scikit-sparse, which is not importable; "
            "valid here: 'auto', 'superlu'"
        )
    if canonical == "amg" and not HAVE_PYAMG:
        raise ParameterError(
            f"{what} = {name!r} needs pyamg, which is not importable (pip install pyamg); "
            "valid here: 'auto', 'superlu'"
        )
    return canonical


class SymbolicCache:
    """CHOLMOD's symbolic analyses, kept per sparsity pattern and reused.

    The symbolic analysis (fill-reducing ordering, elimination tree) costs
    about a quarter of a factorisation of a FE tangent; a Newton iteration
    factorises the same pattern every step. Only the ``size`` most recently
    added patterns are kept (the oldest is dropped). SuperLU ignores the cache.

    Parameters
    ----------
    size : int
        Most patterns kept (default 4).

    Examples
    --------
    >>> cache = SymbolicCache()
    >>> len(cache)
    0
    """

    def __init__(self, size: int = 4):
        self.size = int(size)
        self._analyses: dict[tuple, Any] = {}

    def __len__(self) -> int:
        return len(self._analyses)

    def analysis(self, a: sp.csc_matrix, mode: str = "auto") -> Any:
        """CHOLMOD's symbolic analysis of *a*'s pattern (analysed on first use).

        *a* must have sorted indices (one canonical pattern per structure).
        """
        key = (mode, a.shape, a.nnz, hash(a.indptr.tobytes()), hash(a.indices.tobytes()))
        if key not in self._analyses:
            if len(self._analyses) >= self.size:
                self._analyses.pop(next(iter(self._analyses)))
            self._analyses[key] = _cholmod_analyze(a, mode=mode)
        return self._analyses[key]


class SPDFactor:
    """Factorisation of a sparse symmetric positive-definite matrix.

    Parameters
    ----------
    a : scipy.sparse matrix, shape (n, n)
        The matrix (converted to CSC).
    backend : {"auto", "cholmod", "superlu"}
        Backend (``"splu"`` = ``"superlu"``); module docstring.
    check_pd : bool
        SuperLU: test the pivots' signs (inertia) and refuse a matrix that is
        not positive definite (default). False skips the test (a copy of U)
        for matrices positive definite by construction. CHOLMOD always tests.
    symbolic : SymbolicCache, optional
        CHOLMOD: reuse the symbolic analysis of *a*'s pattern from this cache.
    cholmod_mode : {"auto", "supernodal", "simplicial"}
        CHOLMOD's factorisation mode (default ``"auto"``: CHOLMOD chooses).
        ``"supernodal"`` (LLᵀ) is certain to refuse an indefinite matrix.
    perm : ndarray of int, optional
        SuperLU: a fill-reducing symmetric permutation to factorise
        ``A[perm][:, perm]`` in (e.g. :func:`cellase.ordering.nested_dissection`,
        or the :attr:`order` of an earlier factorisation of the same pattern)
        instead of SuperLU's minimum degree; solves are permuted back.
        CHOLMOD orders by itself and ignores it.
    permuted : bool
        With *perm*: *a* is ``A[perm][:, perm]`` already (a caller that
        assembles the permuted matrix directly saves the permutation of every
        factorisation); :meth:`solve` still takes and returns vectors in A's
        order.

    Attributes
    ----------
    backend : str
        ``"cholmod"`` or ``"superlu"``: the backend used.
    order : ndarray of int or None
        SuperLU: the elimination order of A's rows and columns (*perm* when
        given, else that of SuperLU's minimum-degree ordering), to pass as
        *perm* to later factorisations of matrices with the same pattern —
        the ordering is most of the cost of a small factorisation (a cell's
        Newton Hessian: 17 ms with it, 10 ms without). None for CHOLMOD.

    Raises
    ------
    NotPositiveDefiniteError
        The matrix is not positive definite (CHOLMOD; SuperLU with
        ``check_pd``), or exactly singular.
    cellase.errors.ParameterError
        A bad backend name, or ``"cholmod"`` without scikit-sparse.

    Examples
    --------
    >>> import numpy as np
    >>> import scipy.sparse as sp
    >>> SPDFactor(sp.csc_matrix([[2.0, 0.0], [0.0, 4.0]]), "splu").solve(np.ones(2)).tolist()
    [0.5, 0.25]
    >>> SPDFactor(sp.csc_matrix([[1.0, 2.0], [2.0, 1.0]]), "superlu")
    Traceback (most recent call last):
    ...
    cellase.errors.NotPositiveDefiniteError: 1 pivots of the matrix are <= 0
    """

    def __init__(
        self,
        a: sp.spmatrix,
        backend: str = "auto",
        *,
        check_pd: bool = True,
        symbolic: SymbolicCache | None = None,
        cholmod_mode: str = "auto",
        perm: NDArray | None = None,
        permuted: bool = False,
    ):
        self.backend = resolve_backend(backend)
        self._perm = None
        if self.backend == "amg":
            raise ParameterError(
                "SPDFactor is a direct factorisation; backend 'amg' is iterative: use "
                "factorize(a, 'amg') (an AMGSolver)"
            )
        if permuted and perm is None:
            raise ParameterError("permuted=True needs the permutation perm that was applied")
        a = sp.csc_matrix(a)
        if self.backend == "cholmod":
            if permuted:  # CHOLMOD orders A[perm][:, perm] by itself; solves permute
                self._perm = np.asarray(perm, dtype=np.int64)
            try:
                if symbolic is None:
                    self._factor = _cholmod_cholesky(a, mode=cholmod_mode)
                else:
                    a = a.sorted_indices()  # one canonical pattern per sparsity structure
                    self._factor = symbolic.analysis(a, cholmod_mode).cholesky(a)
            except _CholmodNotPD as exc:
                raise NotPositiveDefiniteError(str(exc)) from None
            return
        spec = "MMD_AT_PLUS_A"
        if perm is not None:  # a given fill-reducing order (cellase.ordering), used as is
            self._perm = np.asarray(perm, dtype=np.int64)
            if not permuted:
                a = a[self._perm][:, self._perm].tocsc()
            spec = "NATURAL"
        try:
            self._factor = spla.splu(
                a,
                permc_spec=spec,
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )
        except RuntimeError as exc:  # "Factor is exactly singular"
            raise NotPositiveDefiniteError(f"SuperLU: {exc}") from None
        if check_pd:
            if not np.array_equal(self._factor.perm_r, self._factor.perm_c):  # a zero pivot
                raise NotPositiveDefiniteError("SuperLU pivoted off the diagonal: A is singular")
            negative = int(np.count_nonzero(self._factor.U.diagonal() <= 0.0))
            if negative:
                raise NotPositiveDefiniteError(f"{negative} pivots of the matrix are <= 0")

    @property
    def order(self) -> NDArray | None:
        """SuperLU's elimination order (class docstring); None for CHOLMOD."""
        if self.backend == "cholmod":
            return None
        if self._perm is not None:
            return self._perm
        # perm_c[k] is the position of column k in the factor: the order is its inverse
        return np.argsort(self._factor.perm_c)

    def solve(self, b: NDArray) -> NDArray:
        """The solution x of ``A x = b``; b of shape (n,) or (n, k)."""
        raw = self._factor if self.backend == "cholmod" else self._factor.solve
        if self._perm is None:
            return raw(b)
        x = np.empty_like(np.asarray(b, dtype=float))
        x[self._perm] = raw(np.asarray(b, dtype=float)[self._perm])
        return x

    __call__ = solve

    def __repr__(self) -> str:
        return f"SPDFactor(backend={self.backend!r})"


#: Systems with fewer unknowns are factorised directly by the ``"amg"`` backend
#: (with ``"auto"``'s backend), where that is faster: the patches of Newton's
#: local refinement, and whole networks up to ~1,000 cells. Measured by the
#: first author of this backend on monolayer Hessians (2 DOFs per node; CPU
#: seconds on the shared 2-core machine): SuperLU factorises 0.67 M DOFs
#: (203 cells) in 5.3 s, 1.6 M (500 cells) in 13.5 s and 3.3 M (1,000 cells)
#: in 52 s — faster than linear — while a CG + AMG solve grows linearly, but
#: the inexact Newton takes ~1.5× the global steps; whole relaxations to
#: 1 pN at 0 %: 203 cells SuperLU 96 s, AMG 137 s; 500 cells 337 s and 446 s.
#: The 203-cell comparison is re-measured in ``benchmarks/README.md``
#: (``benchmarks/monolayer.py --cells 203 --solver superlu,amg``).
AMG_MIN_SIZE = 2_500_000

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
            resolve_backend("amg")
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


def factorize(
    a: sp.spmatrix,
    backend: str = "auto",
    *,
    check_pd: bool = True,
    symbolic: SymbolicCache | None = None,
    cholmod_mode: str = "auto",
    rtol: float | None = None,
    perm: NDArray | None = None,
    permuted: bool = False,
) -> SPDFactor | AMGSolver:
    """Factorise a sparse SPD matrix: :class:`SPDFactor`, or :class:`AMGSolver` for ``"amg"``.

    The parameters are :class:`SPDFactor`'s; *rtol* is :class:`AMGSolver`'s
    (the relative residual of the iterative backend's solves; a direct
    factorisation solves exactly and ignores it). ``"amg"`` factorises
    systems of fewer than :data:`AMG_MIN_SIZE` unknowns directly, with
    ``"auto"``'s backend. With ``"amg"`` and ``check_pd``, ``solve`` may
    raise :class:`NotPositiveDefiniteError` too (see :class:`AMGSolver`).

    Examples
    --------
    >>> import numpy as np
    >>> import scipy.sparse as sp
    >>> a = sp.csc_matrix([[1.0, 2.0], [2.0, 1.0]])     # eigenvalues 3, -1
    >>> try:
    ...     factorize(a, "superlu")
    ... except NotPositiveDefiniteError as exc:
    ...     print(exc)
    1 pivots of the matrix are <= 0
    >>> factorize(a, "superlu", check_pd=False).solve(np.array([3.0, 3.0])).tolist()
    [1.0, 1.0]
    >>> factorize(sp.identity(2, format="csc"), "amg").backend in ("superlu", "cholmod")
    True
    """
    if resolve_backend(backend) == "amg":
        if a.shape[0] >= AMG_MIN_SIZE:
            if permuted:  # AMG takes the matrix in its own order
                raise ParameterError("factorize(..., 'amg'): permuted=True needs a direct backend")
            return AMGSolver(a, check_pd=check_pd, rtol=rtol)
        AMG_COUNTERS["direct"] += 1
        backend = "auto"
    return SPDFactor(
        a,
        backend,
        check_pd=check_pd,
        symbolic=symbolic,
        cholmod_mode=cholmod_mode,
        perm=perm,
        permuted=permuted,
    )
