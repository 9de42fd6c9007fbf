"""Sparse symmetric positive-definite factorisation with an inertia check.

Every sparse direct solve of cellase goes through :func:`factorize`: the
Newton relaxation of networks (:mod:`cellase.optimize`), the condensed cell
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

from .errors import NotPositiveDefiniteError, ParameterError

__all__ = [
    "BACKENDS",
    "BACKEND_ALIASES",
    "HAVE_CHOLMOD",
    "NotPositiveDefiniteError",
    "SPDFactor",
    "SymbolicCache",
    "check_backend",
    "factorize",
    "resolve_backend",
]

try:  # optional: much faster and leaner than SuperLU on large systems
    from sksparse.cholmod import CholmodNotPositiveDefiniteError as _CholmodNotPD
    from sksparse.cholmod import analyze as _cholmod_analyze
    from sksparse.cholmod import cholesky as _cholmod_cholesky
except ImportError:  # pragma: no cover - depends on the environment
    _CholmodNotPD = None
    _cholmod_analyze = _cholmod_cholesky = None

#: Backend names accepted by :func:`factorize` (besides the aliases).
BACKENDS = ("auto", "cholmod", "superlu")
#: Other spellings accepted for a backend (kept for existing user code).
BACKEND_ALIASES = {"splu": "superlu"}
#: True when scikit-sparse's CHOLMOD is importable (what ``"auto"`` picks then).
HAVE_CHOLMOD: bool = _cholmod_cholesky is not None


def check_backend(name: str, what: str = "solver") -> str:
    """The canonical spelling of a backend name: ``"auto"``, ``"cholmod"`` or ``"superlu"``.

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
            f"{what} = {name!r} is not known; valid: 'auto', 'cholmod', 'superlu' "
            "(or 'splu', an alias of 'superlu')"
        )
    return canonical


def resolve_backend(name: str = "auto", what: str = "solver") -> str:
    """The backend that *name* selects here: ``"cholmod"`` or ``"superlu"``.

    ``"auto"`` is CHOLMOD when scikit-sparse is importable, else SuperLU.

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
        An unknown name, or ``"cholmod"`` without scikit-sparse.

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

    Attributes
    ----------
    backend : str
        ``"cholmod"`` or ``"superlu"``: the backend used.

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
    ):
        self.backend = resolve_backend(backend)
        a = sp.csc_matrix(a)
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
        try:
            self._factor = spla.splu(
                a,
                permc_spec="MMD_AT_PLUS_A",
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

    def solve(self, b: NDArray) -> NDArray:
        """The solution x of ``A x = b``; b of shape (n,) or (n, k)."""
        if self.backend == "cholmod":
            return self._factor(b)
        return self._factor.solve(b)

    __call__ = solve

    def __repr__(self) -> str:
        return f"SPDFactor(backend={self.backend!r})"


def factorize(
    a: sp.spmatrix,
    backend: str = "auto",
    *,
    check_pd: bool = True,
    symbolic: SymbolicCache | None = None,
    cholmod_mode: str = "auto",
) -> SPDFactor:
    """Factorise a sparse SPD matrix: :class:`SPDFactor` (same parameters).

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
    """
    return SPDFactor(a, backend, check_pd=check_pd, symbolic=symbolic, cholmod_mode=cholmod_mode)
