"""The ``"pardiso"`` backend of :mod:`cellase.linalg`: Intel MKL's PARDISO through ctypes.

PARDISO is a supernodal sparse direct solver with a nested-dissection
ordering (METIS). On the Newton Hessians of large monolayers it
refactorises ~10× faster than QDLDL, whose scalar up-looking ``L D Lᵀ``
cannot use BLAS on the large dense fronts of a 10 mm² network (2,000
cells, 6.6 M free DOFs: 6 s against 42–50 s a refactorisation;
``benchmarks/README.md``); on a single cell's Hessian QDLDL is faster.
:func:`cellase.linalg.factorize` uses it through :class:`PardisoSolver`.

It needs MKL's single dynamic library ``libmkl_rt`` (``pip install mkl``,
or ``pip install cellase[mkl]``; a system MKL found by the loader works too;
the variable ``CELLASE_MKL_RT`` may name the file). cellase never needs it:
without MKL, :data:`HAVE_PARDISO` is False and ``"auto"`` uses QDLDL.

The factorisation is PARDISO's real symmetric positive-definite one
(``mtype = 2``, a Cholesky ``L Lᵀ``): a matrix that is not positive definite
stops it at a non-positive pivot, so every factorisation is also the
inertia test (as CHOLMOD's supernodal mode). The ordering and symbolic
factorisation (PARDISO's phase 11) are done once per sparsity pattern; each
later matrix of the pattern only refactorises (phase 22). MKL runs
sequentially (its threading layer is set so, below: one core, no OpenMP
runtime in the process), so the same matrix gives bitwise the same solution
in every run (same seed, same result).

Examples
--------
>>> import numpy as np
>>> import scipy.sparse as sp
>>> from cellase.pardiso import HAVE_PARDISO, PardisoSolver
>>> a = sp.csc_matrix([[4.0, 1.0], [1.0, 3.0]])
>>> if HAVE_PARDISO:
...     x = PardisoSolver(a).solve(np.array([1.0, 2.0]))
...     print(np.round(x, 6).tolist())
... else:
...     print([0.090909, 0.636364])
[0.090909, 0.636364]
"""

from __future__ import annotations

import ctypes
import ctypes.util
import glob
import os
import sys
import weakref

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from .errors import NotPositiveDefiniteError, ParameterError, missing_backend

__all__ = ["HAVE_PARDISO", "PardisoSolver", "require_pardiso", "upper_csr", "upper_csr_map"]

# PARDISO's error codes (MKL reference, "pardiso"): those that mean the matrix
# is not positive definite or is singular, and the names of the others
_NOT_PD = {-4: "a zero or negative pivot", -7: "the diagonal matrix is singular"}
_ERRORS = {
    -1: "input inconsistent",
    -2: "not enough memory",
    -3: "reordering problem",
    -5: "unclassified (internal) error",
    -6: "reordering failed",
    -8: "32-bit integer overflow",
    -9: "not enough memory for the out-of-core solver",
    -10: "error opening out-of-core files",
    -11: "read/write error with out-of-core files",
    -12: "pardiso_64 called from a 32-bit library",
    -13: "interrupted by the mkl_progress callback",
}
_MTYPE_SPD = 2  # real symmetric positive definite
_INT = np.int32  # MKL's LP64 interface (set explicitly below)
_INT_MAX = np.iinfo(_INT).max


def _find_mkl_rt() -> str | None:
    """Path of MKL's ``libmkl_rt``: ``CELLASE_MKL_RT``, the environment's lib/, or the loader's."""
    given = os.environ.get("CELLASE_MKL_RT")
    if given:
        return given
    for prefix in dict.fromkeys((sys.prefix, sys.base_prefix)):
        found = sorted(glob.glob(os.path.join(prefix, "lib", "libmkl_rt.so*")))
        if found:
            return found[0]
    return ctypes.util.find_library("mkl_rt")


def _load():
    path = _find_mkl_rt()
    if path is None:
        return None
    try:
        lib = ctypes.CDLL(path)
        lib.pardiso.restype = None
        lib.pardisoinit.restype = None
        lib.MKL_Set_Interface_Layer.restype = ctypes.c_int
        lib.MKL_Set_Threading_Layer.restype = ctypes.c_int
    except (OSError, AttributeError):  # pragma: no cover - a broken or foreign library
        return None
    # sequential: no Intel OpenMP runtime in the process. With it, PARDISO twice failed
    # inside its OpenMP regions in the test suite (a spin that never ended in the
    # parallel METIS, a segmentation fault in the analysis) after other tests had run
    # in the same process (GNU OpenMP users among them); sequential is also bitwise
    # reproducible run after run
    lib.MKL_Set_Threading_Layer(1)
    lib.MKL_Set_Interface_Layer(0)  # LP64: 32-bit integers, whatever MKL_INTERFACE_LAYER says
    return lib


_LIB = _load()
#: True when MKL's PARDISO is loadable (``pip install mkl``).
HAVE_PARDISO: bool = _LIB is not None


def require_pardiso(name: str, what: str = "solver") -> None:
    """Raise ParameterError when MKL, which backend *name* needs, is not loadable.

    Examples
    --------
    >>> require_pardiso("pardiso") if HAVE_PARDISO else None
    """
    if not HAVE_PARDISO:
        raise missing_backend(
            what,
            name,
            "Intel MKL's libmkl_rt, which was not found",
            "pip install mkl, or set CELLASE_MKL_RT to the library's path",
        )


def _release(pt: NDArray, iparm: NDArray, n: int) -> None:
    """PARDISO's phase -1: free the handle's memory (a finaliser)."""
    if _LIB is not None and pt.any():
        _call(pt, iparm, -1, n, np.zeros(1), np.zeros(n + 1, _INT), np.zeros(1, _INT))


def _call(pt, iparm, phase, n, values, indptr, indices, b=None, x=None) -> int:
    err = ctypes.c_int32(0)
    nrhs = 1 if b is None or b.ndim == 1 else b.shape[1]
    ref = ctypes.byref
    _LIB.pardiso(
        pt.ctypes,
        ref(ctypes.c_int32(1)),  # maxfct: one numeric factorisation per handle
        ref(ctypes.c_int32(1)),  # mnum
        ref(ctypes.c_int32(_MTYPE_SPD)),
        ref(ctypes.c_int32(phase)),
        ref(ctypes.c_int32(n)),
        values.ctypes,
        indptr.ctypes,
        indices.ctypes,
        None,  # perm: PARDISO's own ordering
        ref(ctypes.c_int32(nrhs)),
        iparm.ctypes,
        ref(ctypes.c_int32(0)),  # msglvl: silent
        None if b is None else b.ctypes,
        None if x is None else x.ctypes,
        ref(err),
    )
    return err.value


class PardisoSolver:
    """PARDISO's Cholesky factorisation of one sparse SPD matrix, refactorisable in place.

    The sparsity pattern's analysis (METIS nested dissection, symbolic
    factorisation) is done once, at construction; :meth:`factor` refactorises
    for another matrix of the same pattern (the analysis kept).

    Parameters
    ----------
    a : scipy.sparse matrix, shape (n, n), optional
        The symmetric matrix; only its upper triangle is read. Or give the
        upper triangle in CSR arrays, *upper* = ``(data, indptr, indices)``
        (sorted column indices, every diagonal entry present).
    upper : tuple of ndarrays, optional
        See *a*.
    factor : bool
        Factorise the matrix after the analysis (default). False analyses
        only, so that a matrix refused by :meth:`factor` leaves the analysis
        in place for the next one.

    Raises
    ------
    NotPositiveDefiniteError
        The matrix is not positive definite (a non-positive pivot) or singular.
    cellase.errors.ParameterError
        MKL is not loadable, or the matrix is not square.
    MemoryError
        PARDISO ran out of memory.
    RuntimeError
        Any other PARDISO error (its code and meaning in the message).

    Examples
    --------
    >>> import numpy as np
    >>> import scipy.sparse as sp
    >>> if HAVE_PARDISO:
    ...     s = PardisoSolver(sp.csc_matrix([[2.0, 0.0], [0.0, 4.0]]))
    ...     s.factor(sp.csc_matrix([[1.0, 0.0], [0.0, 2.0]]))
    ...     print(np.round(s.solve(np.ones(2)), 12).tolist())
    ... else:
    ...     print([1.0, 0.5])
    [1.0, 0.5]
    """

    def __init__(
        self, a: sp.spmatrix | None = None, *, upper: tuple | None = None, factor: bool = True
    ):
        require_pardiso("pardiso")
        if upper is None:
            if a is None or a.shape[0] != a.shape[1]:
                shape = None if a is None else a.shape
                raise ParameterError(f"PardisoSolver needs a square matrix, got shape {shape}")
            upper = upper_csr(a)
        data, indptr, indices = upper
        self.n = len(indptr) - 1
        if indptr[-1] > _INT_MAX:
            raise ParameterError(
                f"PardisoSolver: {indptr[-1]} entries in the upper triangle exceed MKL's "
                f"32-bit interface ({_INT_MAX}); use solver='qdldl' or 'amg'"
            )
        self._indptr = np.ascontiguousarray(indptr, dtype=_INT)
        self._indices = np.ascontiguousarray(indices, dtype=_INT)
        self._pt = np.zeros(64, dtype=np.int64)  # PARDISO's opaque handle
        self._iparm = np.zeros(64, dtype=_INT)
        mtype = ctypes.byref(ctypes.c_int32(_MTYPE_SPD))
        _LIB.pardisoinit(self._pt.ctypes, mtype, self._iparm.ctypes)
        self._iparm[0] = 1  # the settings below, not PARDISO's defaults
        self._iparm[1] = 2  # ordering: METIS' nested dissection
        self._iparm[7] = 0  # no iterative refinement (it does not improve these solves)
        self._iparm[34] = 1  # 0-based indices
        self._finalizer = weakref.finalize(self, _release, self._pt, self._iparm, self.n)
        self._data = np.zeros(0)
        self._phase(11, np.ascontiguousarray(data, dtype=np.float64))  # analysis
        if factor:
            self.factor(upper=(data, indptr, indices))

    def _phase(self, phase: int, data: NDArray, b: NDArray | None = None, x=None) -> None:
        err = _call(self._pt, self._iparm, phase, self.n, data, self._indptr, self._indices, b, x)
        if err == 0:
            return
        if err in _NOT_PD:
            raise NotPositiveDefiniteError(f"PARDISO: {_NOT_PD[err]} (A is not positive definite)")
        what = _ERRORS.get(err, "unknown error")
        if err == -2:
            raise MemoryError(f"PARDISO phase {phase}: {what}")
        raise RuntimeError(f"PARDISO phase {phase} failed: error {err} ({what})")

    def factor(self, a: sp.spmatrix | None = None, *, upper: tuple | None = None) -> None:
        """Refactorise for *a* (or its upper triangle's CSR arrays), of the analysed pattern.

        Raises NotPositiveDefiniteError for a matrix that is not positive
        definite; the solver then holds no factorisation until the next one
        succeeds.
        """
        data, indptr, indices = upper_csr(a) if upper is None else upper
        if len(indptr) != len(self._indptr) or not (
            np.array_equal(indptr, self._indptr) and np.array_equal(indices, self._indices)
        ):
            raise ParameterError(
                "PardisoSolver.factor: the matrix's pattern is not the analysed one"
            )
        data = np.ascontiguousarray(data, dtype=np.float64)
        self._data = np.zeros(0)
        self._phase(22, data)
        self._data = data  # PARDISO's solve reads the matrix too

    def solve(self, b: NDArray) -> NDArray:
        """The solution x of ``A x = b``; b of shape (n,) or (n, k)."""
        if not len(self._data):
            raise NotPositiveDefiniteError("PARDISO: no factorisation (the last one failed)")
        b = np.asarray(b, dtype=np.float64)
        rhs = np.asfortranarray(b)  # PARDISO reads k right-hand sides column after column
        x = np.empty_like(rhs, order="F")
        self._phase(33, self._data, rhs, x)
        return x


def upper_csr_map(a: sp.csc_matrix) -> tuple[NDArray, NDArray, NDArray]:
    """Where PARDISO's upper-triangle CSR of ``aᵀ`` (of *a*, if symmetric) takes each entry from.

    The upper triangle of ``aᵀ`` in CSR is the lower triangle of *a* in CSC,
    so the map gathers *a*'s CSC data (sorted indices, no duplicates):
    ``data = np.append(a.data, 0.0)[take]``, where ``take == a.nnz`` marks a
    diagonal entry that *a* does not store (PARDISO requires every one).

    Returns
    -------
    take, indptr, indices : ndarray
        The gather map and the CSR pattern (column indices sorted per row).

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> a = sp.csc_matrix([[0.0, 2.0], [2.0, 3.0]])   # (0, 0) not stored
    >>> [v.tolist() for v in upper_csr_map(a)]
    [[3, 0, 2], [0, 2, 3], [0, 1, 1]]
    """
    n = a.shape[0]
    cols = np.repeat(np.arange(n, dtype=a.indices.dtype), np.diff(a.indptr))
    take = np.flatnonzero(a.indices >= cols)  # the lower triangle, column by column
    rows, owners = a.indices[take], cols[take]
    stored = np.zeros(n, dtype=bool)
    stored[rows[rows == owners]] = True
    missing = np.flatnonzero(~stored)
    if len(missing):  # point at the zero appended to the data
        take = np.concatenate([take, np.full(len(missing), a.nnz)])
        rows = np.concatenate([rows, missing.astype(rows.dtype)])
        owners = np.concatenate([owners, missing.astype(owners.dtype)])
        order = np.lexsort((rows, owners))
        take, rows, owners = take[order], rows[order], owners[order]
    indptr = np.zeros(n + 1, dtype=a.indptr.dtype)
    np.cumsum(np.bincount(owners, minlength=n), out=indptr[1:])
    return take, indptr, rows


def upper_csr(a: sp.spmatrix) -> tuple[NDArray, NDArray, NDArray]:
    """The upper triangle of symmetric *a* as PARDISO reads it: CSR ``(data, indptr, indices)``.

    Column indices sorted in each row; a diagonal entry that *a* does not
    store is added as an explicit zero (:func:`upper_csr_map`).

    Examples
    --------
    >>> import scipy.sparse as sp
    >>> data, indptr, indices = upper_csr(sp.csr_matrix([[0.0, 2.0], [2.0, 3.0]]))
    >>> data.tolist(), indptr.tolist(), indices.tolist()
    ([0.0, 2.0, 3.0], [0, 2, 3], [0, 1, 1])
    """
    t = sp.csc_matrix(a.T)  # a copy; its lower triangle in CSC is a's upper one in CSR
    t.sum_duplicates()
    take, indptr, indices = upper_csr_map(t)
    return np.append(t.data, 0.0)[take], indptr, indices
