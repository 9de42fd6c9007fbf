"""Sparse symmetric positive-definite solves: factorisations with an inertia check, and CG.

Every sparse solve of cellase goes through :func:`factorize`: the Newton
relaxation of networks (:mod:`cellase.optimize`), the condensed cell
tangent of the coupling (:mod:`cellase.coupling`) and the finite-element
block (:mod:`cellase.substrate.fem`). One vocabulary of backends:

``"auto"``
    QDLDL (SuperLU for systems below :data:`QDLDL_MIN_SIZE` unknowns, PARDISO
    from :data:`PARDISO_MIN_SIZE` on where MKL is loadable); without qdldl,
    CHOLMOD when scikit-sparse is importable, else SuperLU (resolved once, by
    :func:`resolve_backend`). With their analyses kept per pattern,
    QDLDL refactorises network Hessians faster than CHOLMOD too (a cell's:
    1.6 ms against 2.1 ms simplicial and 7.3 ms supernodal; a 50-cell
    monolayer's: 116 against 199 and 412 ms; ``benchmarks/README.md``). The
    FE block's 3-D tangents are another matter: there ``"auto"`` is PARDISO,
    CHOLMOD or SuperLU (:class:`~cellase.substrate.FEBlock`).
``"cholmod"``
    scikit-sparse's CHOLMOD Cholesky factorisation; it finds a matrix that
    is not positive definite while factorising it (the supernodal LLᵀ fails
    on any indefinite matrix; the simplicial LDLᵀ, which CHOLMOD's ``"auto"``
    mode may choose, need not: ``cholmod_mode="supernodal"`` where that
    matters).
``"qdldl"``
    The QDLDL package's sparse LDLᵀ factorisation (an approximate minimum
    degree ordering, no pivoting), a dependency of cellase. Without
    pivoting, ``A = L D Lᵀ`` exists exactly when every leading principal
    minor of the ordered matrix is nonzero, and by Sylvester's law of
    inertia A is positive definite iff all of D is positive: the check
    costs reading D. Given a :class:`SymbolicCache`, the ordering and
    elimination tree are kept per sparsity pattern and only the numeric
    factorisation is redone (a cell's Newton Hessian, 5,274 DOFs: 1.9 ms,
    against 8.4 ms for SuperLU in a remembered order and 12 ms with its
    ordering; its solves are ~5× faster than SuperLU's too;
    ``benchmarks/README.md``).
``"pardiso"``
    Intel MKL's PARDISO (:mod:`cellase.pardiso`, through ctypes; needs
    ``pip install mkl``): a supernodal Cholesky factorisation with a
    nested-dissection ordering, run sequentially, the one for the Newton
    systems of large monolayers (2,000 cells, 6.6 M DOFs: a refactorisation
    in ≈ 5–6 s against QDLDL's 42–50 s; ``benchmarks/README.md``). It
    refuses a matrix that is not positive definite while factorising it, whatever
    ``check_pd``; its analysis is kept per pattern in a
    :class:`SymbolicCache`, as QDLDL's.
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

from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import NDArray

from .amg import (
    AMG_COUNTERS,
    AMG_RTOL,
    HAVE_PYAMG,
    AMGSolver,
    clear_amg_cache,
    require_pyamg,
    reset_amg_counters,
)
from .errors import NotPositiveDefiniteError, ParameterError, missing_backend
from .pardiso import HAVE_PARDISO, PardisoSolver, require_pardiso, upper_csr_map

__all__ = [
    "AMG_MIN_SIZE",
    "AMGSolver",
    "BACKENDS",
    "BACKEND_ALIASES",
    "AMG_RTOL",
    "HAVE_CHOLMOD",
    "HAVE_PARDISO",
    "HAVE_PYAMG",
    "HAVE_QDLDL",
    "PARDISO_MIN_SIZE",
    "QDLDL_MIN_SIZE",
    "NotPositiveDefiniteError",
    "SPDFactor",
    "SymbolicCache",
    "auto_backend",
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

try:  # a dependency; kept optional so that cellase still imports without it
    import qdldl as _qdldl
except ImportError:  # pragma: no cover - depends on the environment
    _qdldl = None

#: Backend names accepted by :func:`factorize` (besides the aliases).
BACKENDS = ("auto", "cholmod", "qdldl", "pardiso", "superlu", "amg")
#: Other spellings accepted for a backend (kept for existing user code).
BACKEND_ALIASES = {"splu": "superlu"}
#: True when scikit-sparse's CHOLMOD is importable (``"auto"`` without qdldl).
HAVE_CHOLMOD: bool = _cholmod_cholesky is not None
#: True when the qdldl package, a dependency, is importable (what ``"auto"`` picks).
HAVE_QDLDL: bool = _qdldl is not None

#: ``"auto"`` factorises systems of fewer unknowns with SuperLU when it would
#: otherwise use QDLDL: QDLDL's set-up costs ~0.3 ms whatever the size, more
#: than SuperLU's whole factorisation of the small patches of Newton's local
#: refinement (84 DOFs: 0.32 against 0.08 ms; 554 DOFs: 0.70 against 0.83 ms;
#: ``benchmarks/README.md``).
QDLDL_MIN_SIZE = 400

#: ``"auto"`` factorises systems of at least this many unknowns with PARDISO
#: where MKL is loadable: its supernodes win over QDLDL's scalar elimination
#: on the large fronts of monolayers, not on cells (refactorisations,
#: ``benchmarks/README.md``).
PARDISO_MIN_SIZE = 200_000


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
            f"{what} = {name!r} is not known; valid: 'auto', 'cholmod', 'qdldl', 'pardiso', "
            "'superlu', 'amg' "
            "(or 'splu', an alias of 'superlu')"
        )
    return canonical


def resolve_backend(name: str = "auto", what: str = "solver") -> str:
    """The backend *name* selects here (a name of :data:`BACKENDS` other than ``"auto"``).

    ``"auto"`` is QDLDL when qdldl is importable, else CHOLMOD when
    scikit-sparse is, else SuperLU (never the iterative ``"amg"``, which is
    only used when asked for). A factorisation asked for with ``"auto"``
    picks by its size (:func:`auto_backend`): SuperLU below
    :data:`QDLDL_MIN_SIZE` unknowns instead of QDLDL, PARDISO from
    :data:`PARDISO_MIN_SIZE` on where MKL is loadable.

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
        An unknown name, ``"cholmod"`` without scikit-sparse, ``"qdldl"``
        without qdldl, ``"pardiso"`` without MKL or ``"amg"`` without pyamg.

    Examples
    --------
    >>> resolve_backend("splu")
    'superlu'
    >>> resolve_backend("auto") == _auto_backend()
    True
    """
    canonical = check_backend(name, what)
    if canonical == "auto":
        return _auto_backend()
    if canonical == "cholmod" and not HAVE_CHOLMOD:
        raise missing_backend(
            what, name, "scikit-sparse, which is not importable", "see the README: Factorisations"
        )
    if canonical == "qdldl" and not HAVE_QDLDL:
        raise missing_backend(what, name, "qdldl, which is not importable", "pip install qdldl")
    if canonical == "amg":
        require_pyamg(name, what)
    if canonical == "pardiso":
        require_pardiso(name, what)
    return canonical


def _auto_backend() -> str:
    """What ``"auto"`` is here, whatever the size (module docstring)."""
    if HAVE_QDLDL:
        return "qdldl"
    return "cholmod" if HAVE_CHOLMOD else "superlu"


def auto_backend(n: int) -> str:
    """The backend ``"auto"`` factorises a system of *n* unknowns with.

    PARDISO from :data:`PARDISO_MIN_SIZE` unknowns on where MKL is loadable;
    else :func:`resolve_backend`'s ``"auto"``, with SuperLU instead of QDLDL
    below :data:`QDLDL_MIN_SIZE` unknowns.

    Examples
    --------
    >>> auto_backend(10)
    'superlu'
    >>> auto_backend(5_000) == resolve_backend("auto")
    True
    """
    if HAVE_PARDISO and n >= PARDISO_MIN_SIZE:
        return "pardiso"
    backend = _auto_backend()
    return "superlu" if backend == "qdldl" and n < QDLDL_MIN_SIZE else backend


class _SharedPattern:
    """One sparsity pattern of QDLDL or PARDISO factorisations: its triangle and its solver.

    The triangle each backend reads is gathered from a CSC matrix of the
    pattern by one index map: QDLDL's upper triangle in CSC; PARDISO's upper
    triangle in CSR, which for a symmetric matrix is its lower triangle in
    CSC, with explicit zeros for diagonal entries the pattern lacks. The
    solver (the ordering and symbolic factorisation, and the numeric factor)
    is refactorised in place by each new matrix of the pattern; it holds the
    factor of its :attr:`owner`'s matrix. A factor whose matrix was replaced
    since refactorises a copy of its own on its next solve (:class:`SPDFactor`).
    """

    def __init__(self, a: sp.csc_matrix, backend: str):
        n = a.shape[0]
        self.backend = backend
        self.pattern = (a.indptr.copy(), a.indices.copy())
        if backend == "pardiso":
            self.take, self.indptr, self.indices = upper_csr_map(a)
        else:  # QDLDL: the upper triangle in CSC
            cols = np.repeat(np.arange(n, dtype=a.indices.dtype), np.diff(a.indptr))
            self.take = np.flatnonzero(a.indices <= cols)
            self.indices = a.indices[self.take]
            self.indptr = np.zeros(n + 1, dtype=a.indptr.dtype)
            np.cumsum(np.bincount(cols[self.take], minlength=n), out=self.indptr[1:])
        self.pad = bool(len(self.take)) and int(self.take.max()) == a.nnz  # an appended zero
        self.solver: Any = None
        self.owner: SPDFactor | None = None

    def fits(self, a: sp.csc_matrix) -> bool:
        """Whether *a* (sorted indices) has this pattern."""
        indptr, indices = self.pattern
        return np.array_equal(a.indptr, indptr) and np.array_equal(a.indices, indices)

    def triangle(self, a: sp.csc_matrix) -> Any:
        """*a*'s triangle (this pattern, sorted indices) as the backend takes it.

        QDLDL: the upper triangle, a CSC matrix; PARDISO: the upper
        triangle's CSR arrays ``(data, indptr, indices)``.
        """
        data = np.append(a.data, 0.0) if self.pad else a.data
        if self.backend == "qdldl":
            return sp.csc_matrix((data[self.take], self.indices, self.indptr), shape=a.shape)
        return data[self.take], self.indptr, self.indices

    def new_solver(self, triangle: Any) -> Any:
        """A solver of the backend for *triangle* (:meth:`triangle`), analysed and factorised."""
        if self.backend == "qdldl":
            return _qdldl.Solver(triangle, upper=True)
        return PardisoSolver(upper=triangle)

    def refactor(self, triangle: Any) -> None:
        """Factorise *triangle* (:meth:`triangle`) with this pattern's analysis (made if none).

        Raises NotPositiveDefiniteError: PARDISO at a non-positive pivot (its
        analysis stays for the next matrix), QDLDL at a zero pivot (its solver
        is dropped: QDLDL analyses and factorises in one).
        """
        if self.backend == "pardiso":
            if self.solver is None:
                self.solver = PardisoSolver(upper=triangle, factor=False)
            try:
                self.solver.factor(upper=triangle)
            except NotPositiveDefiniteError:
                self.owner = None
                raise
            return
        try:
            if self.solver is None:
                self.solver = _qdldl.Solver(triangle, upper=True)
            else:
                self.solver.update(triangle, upper=True)
        except RuntimeError as exc:  # a zero pivot: "not quasi-definite"
            self.solver = self.owner = None
            raise NotPositiveDefiniteError(f"QDLDL: {exc} (a zero pivot: A is singular)") from None


def _memory(x: NDArray) -> tuple:
    """Where an array's elements are: (address, shape, strides, dtype)."""
    return (x.__array_interface__["data"][0], x.shape, x.strides, x.dtype.str)


class SymbolicCache:
    """Symbolic factorisations kept per sparsity pattern and reused (CHOLMOD, QDLDL, PARDISO).

    The symbolic analysis (fill-reducing ordering, elimination tree) costs
    about a quarter of a CHOLMOD factorisation of a FE tangent and three
    quarters of a QDLDL factorisation of a cell's Newton Hessian; a Newton
    iteration factorises the same pattern every step. Only the ``size`` most
    recently added patterns are kept (the oldest is dropped). SuperLU ignores
    the cache.

    QDLDL and PARDISO keep their symbolic analyses inside their numeric
    factors (PARDISO's handle), so the cache
    holds one factor per pattern, refactorised by the next matrix of that
    pattern: a factor still in use after that stays correct (it refactorises
    a copy of its own matrix on its next solve, at the cost of a
    factorisation with its analysis), but the cache pays only for callers
    that are done with a factor when they factorise the next matrix of its
    pattern, as Newton's steps are.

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
        # key of index arrays seen before, by identity (held, so that their ids stay theirs):
        # a Newton's matrices share their pattern's arrays, and hashing 100 M indices costs 0.3 s
        self._seen: dict[tuple, tuple] = {}

    def __len__(self) -> int:
        return len(self._analyses)

    def _entry(self, key: tuple, make) -> Any:
        if key not in self._analyses:
            if len(self._analyses) >= self.size:
                self._analyses.pop(next(iter(self._analyses)))
            self._analyses[key] = make()
        return self._analyses[key]

    def _key(self, what: str, a: sp.csc_matrix) -> tuple[tuple, bool]:
        """The key of *a*'s pattern, and whether *a*'s index arrays are memory it was made from.

        (SciPy's constructors make new views of the arrays they are given, so
        the test is on the memory, which the held arrays keep from reuse.)
        """
        ident = (what, a.shape, _memory(a.indptr), _memory(a.indices))
        seen = self._seen.get(ident)
        if seen is not None:
            return seen[0], True
        key = (what, a.shape, a.nnz, hash(a.indptr.tobytes()), hash(a.indices.tobytes()))
        if len(self._seen) >= self.size:
            self._seen.pop(next(iter(self._seen)))
        self._seen[ident] = (key, a.indptr, a.indices)
        return key, False

    def analysis(self, a: sp.csc_matrix, mode: str = "auto") -> Any:
        """CHOLMOD's symbolic analysis of *a*'s pattern (analysed on first use).

        *a* must have sorted indices (one canonical pattern per structure).
        """
        return self._entry(self._key(mode, a)[0], lambda: _cholmod_analyze(a, mode=mode))

    def shared_pattern(self, a: sp.csc_matrix, backend: str) -> _SharedPattern:
        """The QDLDL or PARDISO pattern entry of *a* (sorted indices); created on first use."""
        key, known = self._key(backend, a)
        entry = self._entry(key, lambda: _SharedPattern(a, backend))
        if not known and not entry.fits(a):  # a hash collision: the new pattern replaces it
            entry = self._analyses[key] = _SharedPattern(a, backend)
        return entry


class SPDFactor:
    """Factorisation of a sparse symmetric positive-definite matrix.

    Parameters
    ----------
    a : scipy.sparse matrix, shape (n, n)
        The matrix (converted to CSC).
    backend : {"auto", "cholmod", "qdldl", "pardiso", "superlu"}
        Backend (``"splu"`` = ``"superlu"``); module docstring. ``"auto"``
        picks by the size of *a* (:func:`auto_backend`).
    check_pd : bool
        SuperLU and QDLDL: test the pivots' signs (inertia) and refuse a
        matrix that is not positive definite (default). False skips the test
        (SuperLU: a copy of U) for matrices positive definite by
        construction. CHOLMOD and PARDISO (Cholesky factorisations) always
        test.
    symbolic : SymbolicCache, optional
        CHOLMOD, QDLDL and PARDISO: reuse the symbolic analysis of *a*'s
        pattern from this cache (QDLDL and PARDISO: refactorise the cache's
        factor of the pattern; :class:`SymbolicCache`).
    cholmod_mode : {"auto", "supernodal", "simplicial"}
        CHOLMOD's factorisation mode (default ``"auto"``: CHOLMOD chooses).
        ``"supernodal"`` (LLᵀ) is certain to refuse an indefinite matrix.
    perm : ndarray of int, optional
        SuperLU: a fill-reducing symmetric permutation to factorise
        ``A[perm][:, perm]`` in (e.g. :func:`cellase.ordering.nested_dissection`,
        or the :attr:`order` of an earlier factorisation of the same pattern)
        instead of SuperLU's minimum degree; solves are permuted back.
        CHOLMOD, QDLDL and PARDISO order by themselves and ignore it.
    permuted : bool
        With *perm*: *a* is ``A[perm][:, perm]`` already (a caller that
        assembles the permuted matrix directly saves the permutation of every
        factorisation); :meth:`solve` still takes and returns vectors in A's
        order.

    Attributes
    ----------
    backend : str
        ``"cholmod"``, ``"qdldl"``, ``"pardiso"`` or ``"superlu"``: the backend used.
    order : ndarray of int or None
        SuperLU: the elimination order of A's rows and columns (*perm* when
        given, else that of SuperLU's minimum-degree ordering), to pass as
        *perm* to later factorisations of matrices with the same pattern —
        the ordering is most of the cost of a small factorisation (a cell's
        Newton Hessian: 17 ms with it, 10 ms without). None for the others
        (they keep their orderings in a :class:`SymbolicCache`).

    Raises
    ------
    NotPositiveDefiniteError
        The matrix is not positive definite (CHOLMOD and PARDISO; SuperLU
        and QDLDL with ``check_pd``), or exactly singular.
    cellase.errors.ParameterError
        A bad backend name, ``"cholmod"`` without scikit-sparse,
        ``"qdldl"`` without qdldl or ``"pardiso"`` without MKL.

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
        if check_backend(backend) == "auto":
            self.backend = auto_backend(a.shape[0])
        if self.backend == "amg":
            raise ParameterError(
                "SPDFactor is a direct factorisation; backend 'amg' is iterative: use "
                "factorize(a, 'amg') (an AMGSolver)"
            )
        if permuted and perm is None:
            raise ParameterError("permuted=True needs the permutation perm that was applied")
        a = sp.csc_matrix(a)
        if permuted and self.backend != "superlu":
            # they order A[perm][:, perm] by themselves; solves permute
            self._perm = np.asarray(perm, dtype=np.int64)
        if self.backend in ("qdldl", "pardiso"):
            self._factor_shared(a, symbolic, check_pd)
            return
        if self.backend == "cholmod":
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

    def _factor_shared(self, a: sp.csc_matrix, symbolic: SymbolicCache | None, check_pd: bool):
        """QDLDL's ``L D Lᵀ`` or PARDISO's ``L Lᵀ`` of *a*, refactorising its pattern's solver."""
        a = a.sorted_indices() if not a.has_sorted_indices else a
        pattern = (
            _SharedPattern(a, self.backend)
            if symbolic is None
            else symbolic.shared_pattern(a, self.backend)
        )
        self._triangle = pattern.triangle(a)
        pattern.refactor(self._triangle)
        pattern.owner = self
        self._shared = pattern
        self._factor = pattern.solver
        if check_pd and self.backend == "qdldl":
            negative = int(np.count_nonzero(~(self._factor.factors()[1] > 0.0)))
            if negative:
                raise NotPositiveDefiniteError(f"{negative} pivots of the matrix are <= 0")

    def _own_factor(self) -> Any:
        """QDLDL's or PARDISO's factor of this matrix (refactorised if the cache's moved on)."""
        if self._shared is not None and self._shared.owner is not self:
            # the cache's factor of this pattern now holds another matrix: a copy of its own
            self._factor = self._shared.new_solver(self._triangle)
            self._shared = None
        return self._factor

    def _raw_solve(self):
        """The backend's solve of ``A x = b`` in the factorised matrix's order."""
        if self.backend == "cholmod":
            return self._factor
        if self.backend == "superlu":
            return self._factor.solve
        solve = self._own_factor().solve
        if self.backend == "pardiso":
            return solve
        return lambda b: solve(b) if b.ndim == 1 else np.column_stack([solve(c) for c in b.T])

    def pivots(self) -> NDArray:
        """The pivot of each row and column of A (in A's order): QDLDL's D, SuperLU's U diagonal.

        Sylvester's law of inertia: A is positive definite exactly when every
        pivot of its ``L D Lᵀ`` is positive; on a block-diagonal A the pivots
        of each block are that block's own, which is how one factorisation
        tells which blocks are definite (with ``check_pd=False``, since the
        indefinite ones are to be found, not refused). CHOLMOD's and PARDISO's
        Cholesky factorisations have no pivots to give (they refuse an
        indefinite matrix).

        Raises
        ------
        cellase.errors.ParameterError
            The backend is CHOLMOD or PARDISO.

        Examples
        --------
        >>> import scipy.sparse as sp
        >>> a = sp.block_diag([[[2.0, 1.0], [1.0, 2.0]], [[1.0, 2.0], [2.0, 1.0]]], "csc")
        >>> piv = SPDFactor(a, "superlu", check_pd=False).pivots()
        >>> bool(all(piv[:2] > 0)), bool(all(piv[2:] > 0))      # the second block is indefinite
        (True, False)
        """
        if self.backend == "qdldl":
            _, d, p = self._own_factor().factors()
            piv = np.empty_like(d)
            piv[p] = d  # A = P (I + L) D (I + L)ᵀ Pᵀ with P[p, k] = 1
        elif self.backend == "superlu":
            # perm_c[k] is the position of column k in the factor (no off-diagonal pivots)
            piv = self._factor.U.diagonal()[self._factor.perm_c]
        else:
            raise ParameterError(
                f"pivots() needs an LDLᵀ or LU factor (QDLDL, SuperLU), not {self.backend!r}"
            )
        if self._perm is None:
            return piv
        out = np.empty_like(piv)
        out[self._perm] = piv  # the factorised matrix was A[perm][:, perm]
        return out

    @property
    def order(self) -> NDArray | None:
        """SuperLU's elimination order (class docstring); None for the other backends."""
        if self.backend != "superlu":
            return None
        if self._perm is not None:
            return self._perm
        # perm_c[k] is the position of column k in the factor: the order is its inverse
        return np.argsort(self._factor.perm_c)

    def solve(self, b: NDArray) -> NDArray:
        """The solution x of ``A x = b``; b of shape (n,) or (n, k)."""
        raw = self._raw_solve()
        b = np.asarray(b, dtype=float)
        if self._perm is None:
            return raw(b)
        x = np.empty_like(b)
        x[self._perm] = raw(b[self._perm])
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
