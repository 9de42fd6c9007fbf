r"""The regularisation and inverse-consistency terms of the registration.

The vector-spline divergence/curl functional of Sorzano et al. and the
thin-plate bending energy as exact quadratic forms on the B-spline
coefficients (:func:`regularization_matrix`, :func:`bending_matrix`), and
the inverse-consistency term of a forward/backward pair
(:class:`Consistency`); the registration module docstring says what each
weighs and why.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import ParameterError
from .bspline import BSplineGrid
from .similarity import point_weights

__all__ = ["CONSISTENCY_SAMPLES", "Consistency", "bending_matrix", "regularization_matrix"]

#: Consistency samples per knot interval (and the minimum count per axis).
CONSISTENCY_SAMPLES = (4, 17)


def check_weight(value: Any, name: str) -> float:
    """A term weight as a float (or raise): finite and ≥ 0.

    Parameters
    ----------
    value : number
    name : str
        Its name in the error message.

    Returns
    -------
    float

    Raises
    ------
    ParameterError
        Not a number, NaN, infinite or negative.

    Examples
    --------
    >>> check_weight(2, "curl_weight")
    2.0
    >>> check_weight(-1.0, "curl_weight")
    Traceback (most recent call last):
    ...
    cellase.errors.ParameterError: curl_weight = -1.0; expected a finite weight ≥ 0
    """
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number ≥ 0, got {value!r}") from None
    if not math.isfinite(v) or v < 0.0:
        raise ParameterError(f"{name} = {value!r}; expected a finite weight ≥ 0")
    return v


# -- regularisation ------------------------------------------------------------------------

# ∇div and ∇curl as sums of (component, ∂y order, ∂x order, sign) terms
_GRAD_DIV = (((0, 0, 2, 1.0), (1, 1, 1, 1.0)), ((0, 1, 1, 1.0), (1, 2, 0, 1.0)))
_GRAD_CURL = (((1, 0, 2, 1.0), (0, 1, 1, -1.0)), ((1, 1, 1, 1.0), (0, 2, 0, -1.0)))


def regularization_matrix(
    grid: BSplineGrid, divergence_weight: float = 0.0, curl_weight: float = 0.0
) -> NDArray[np.float64]:
    r"""Quadratic form Q of the divergence/curl regularisation: ``E = cᵀ Q c``.

    ``E = w_div ∫_Ω |∇(∇·u)|² + w_curl ∫_Ω |∇(∇×u)|²`` over the image
    Ω = [0, nx − 1] × [0, ny − 1] of ``grid``, u and derivatives in its
    pixels; exact (products of 1-D Gram matrices of B-spline derivatives).

    Parameters
    ----------
    grid : BSplineGrid
    divergence_weight, curl_weight : float
        ``w_div``, ``w_curl`` ≥ 0.

    Returns
    -------
    ndarray, shape ``(2 m_y m_x, 2 m_y m_x)``
        Symmetric positive semi-definite, for coefficients flattened in C
        order of :attr:`BSplineGrid.coef_shape`.

    Examples
    --------
    >>> from cellase.tfm.bspline import BSplineGrid
    >>> grid = BSplineGrid((101, 101), 4)
    >>> Q = regularization_matrix(grid, 1.0, 1.0)
    >>> c = grid.affine([[0.1, 0.2], [0.3, 0.4]], [1.0, 2.0]).ravel()
    >>> abs(float(c @ Q @ c)) < 1e-12                       # affine fields cost nothing
    True
    """
    wd = check_weight(divergence_weight, "divergence_weight")
    wc = check_weight(curl_weight, "curl_weight")
    m = grid.size[0] * grid.size[1]
    q = np.zeros((2, m, 2, m))
    for w, ops in ((wd, _GRAD_DIV), (wc, _GRAD_CURL)):
        if w == 0.0:
            continue
        for op in ops:
            for i, py, px, a in op:
                for j, qy, qx, b in op:
                    gy = grid.integral_gram(0, py, qy)
                    gx = grid.integral_gram(1, px, qx)
                    q[i, :, j, :] += w * a * b * np.kron(gy, gx)
    return q.reshape(2 * m, 2 * m)


def bending_matrix(grid: BSplineGrid) -> NDArray[np.float64]:
    """Thin-plate bending energy ``Σ_i ∫_Ω u_i,xx² + 2 u_i,xy² + u_i,yy²`` as ``cᵀ Q c``.

    Examples
    --------
    >>> from cellase.tfm.bspline import BSplineGrid
    >>> grid = BSplineGrid((101, 101), 4)
    >>> c = grid.affine([[0.1, 0.2], [0.3, 0.4]], [1.0, 2.0]).ravel()
    >>> abs(float(c @ bending_matrix(grid) @ c)) < 1e-12
    True
    """
    m = grid.size[0] * grid.size[1]
    g = [[grid.integral_gram(a, p, p) for p in range(3)] for a in (0, 1)]
    block = np.kron(g[0][0], g[1][2]) + 2.0 * np.kron(g[0][1], g[1][1]) + np.kron(g[0][2], g[1][0])
    q = np.zeros((2 * m, 2 * m))
    q[:m, :m] = q[m:, m:] = block
    return q


# -- inverse consistency -------------------------------------------------------------------


def _tensor_weights(grid: BSplineGrid, pts: NDArray, dx: int = 0, dy: int = 0):
    """Columns (P, 16) and values (P, 16) of the tensor basis at points (P, 2)."""
    kx, wx = grid.weights_at(1, pts[:, 0], dx)
    ky, wy = grid.weights_at(0, pts[:, 1], dy)
    mx = grid.size[1]
    ar = np.arange(4)
    cols = ((ky[:, None] + ar)[:, :, None] * mx + (kx[:, None] + ar)[:, None, :]).reshape(-1, 16)
    vals = (wy[:, :, None] * wx[:, None, :]).reshape(-1, 16)
    return cols, vals


def _sparse(cols: NDArray, vals: NDArray, m: int) -> sp.csr_matrix:
    p = cols.shape[0]
    rows = np.repeat(np.arange(p), cols.shape[1])
    return sp.csr_matrix((vals.ravel(), (rows, cols.ravel())), shape=(p, m))


class Consistency:
    """w · (weighted mean of |a(x) + b(x + a(x))|² [full px²]) on sample points x.

    a, b on one level grid; the weight is the border weight ω of x + a(x), as
    for E_img, so only samples mapped inside the image count. The samples x
    are a regular grid of :data:`CONSISTENCY_SAMPLES` per knot interval.

    Parameters
    ----------
    grid : BSplineGrid
        The level's grid (level pixels).
    scale : (s_y, s_x)
        Full-resolution pixels per level pixel.
    weight : float
        w_c [1/full px²].

    Examples
    --------
    >>> from cellase.tfm.bspline import BSplineGrid
    >>> grid = BSplineGrid((40, 40), 2)
    >>> a = grid.affine(np.zeros((2, 2)), [1.0, 0.0]).ravel()     # a shift and its inverse
    >>> e, _ = Consistency(grid, (1.0, 1.0), 1.0).value(a, -a)
    >>> round(e, 12)
    0.0
    """

    def __init__(self, grid: BSplineGrid, scale: tuple[float, float], weight: float):
        self.grid = grid
        self.m = grid.size[0] * grid.size[1]
        per, least = CONSISTENCY_SAMPLES
        ny, nx = grid.shape
        xs = np.linspace(0.0, nx - 1.0, max(per * grid.intervals[1], least - 1) + 1)
        ys = np.linspace(0.0, ny - 1.0, max(per * grid.intervals[0], least - 1) + 1)
        xx, yy = np.meshgrid(xs, ys)
        self.pts = np.stack([xx.ravel(), yy.ravel()], axis=1)
        self.cols_p, self.vals_p = _tensor_weights(grid, self.pts)
        self.bp = _sparse(self.cols_p, self.vals_p, self.m)
        self.scale = np.asarray([scale[1], scale[0]])  # (sx, sy): level px → full px
        self.weight = weight

    def value(self, a: NDArray, b: NDArray):
        """(E, state) for flat coefficient vectors a, b (2 m,) [level px]."""
        m = self.m
        ap = np.stack([self.bp @ a[:m], self.bp @ a[m:]], axis=1)  # (S, 2)
        q = self.pts + ap
        ny, nx = self.grid.shape
        inside = (q[:, 0] > 0) & (q[:, 0] < nx - 1) & (q[:, 1] > 0) & (q[:, 1] < ny - 1)
        where = np.flatnonzero(inside)
        if where.size == 0:
            return 0.0, None
        qv = q[where]
        om, domx, domy = point_weights(qv[:, 0], qv[:, 1], (ny, nx))
        total = float(om.sum())
        if total <= 0.0:
            return 0.0, None
        cols, v0 = _tensor_weights(self.grid, qv)
        _, vdx = _tensor_weights(self.grid, qv, dx=1)
        _, vdy = _tensor_weights(self.grid, qv, dy=1)
        bq, bqx, bqy = (_sparse(cols, v, m) for v in (v0, vdx, vdy))
        e = (ap[where] + np.stack([bq @ b[:m], bq @ b[m:]], axis=1)) * self.scale  # full px
        e2 = np.sum(e * e, axis=1)
        mean = float(om @ e2) / total
        dv = np.stack(
            [np.stack([bqx @ b[:m], bqy @ b[:m]], 1), np.stack([bqx @ b[m:], bqy @ b[m:]], 1)], 1
        )  # (n, 2, 2): ∂b_i/∂x_j at q [level px / level px]
        state = (where, e, e2, dv, cols, v0, om, domx, domy, total, mean)
        return self.weight * mean, state

    def derivatives(self, state, off_a: int, off_b: int, size: int):
        """Exact gradient (size,) and Gauss–Newton Hessian; a at off_a, b at off_b."""
        if state is None:
            return np.zeros(size), np.zeros((size, size))
        where, e, e2, dv, cols_q, vals_q, om, domx, domy, total, mean = state
        n, m = len(where), self.m
        root = np.sqrt(self.weight * om / total)  # (n,) row scale of the weighted residuals
        cols_p, vals_p = self.cols_p[where], self.vals_p[where]
        rows, cols, vals = [], [], []
        for i in range(2):
            r = np.repeat(2 * np.arange(n) + i, 16)
            fi = root * self.scale[i]
            for j in range(2):  # ∂e_i/∂a_j = s_i (δ_ij + ∂_j b_i(q)) φ(x)
                fac = fi * ((1.0 if i == j else 0.0) + dv[:, i, j])
                rows.append(r)
                cols.append((off_a + j * m + cols_p).ravel())
                vals.append((fac[:, None] * vals_p).ravel())
            rows.append(r)  # ∂e_i/∂b_i = s_i φ(q)
            cols.append((off_b + i * m + cols_q).ravel())
            vals.append((fi[:, None] * vals_q).ravel())
        jac = sp.csr_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
            shape=(2 * n, size),
        )
        rho = (root[:, None] * e).ravel()  # row 2p + i
        g = 2.0 * (jac.T @ rho)
        # the weights move with q = x + a(x): ∂ω/∂q_j (|e|² − mean) φ(x)
        excess = self.weight * (e2 - mean) / total
        bp = self.bp[where]
        g[off_a : off_a + m] += bp.T @ (domx * excess)
        g[off_a + m : off_a + 2 * m] += bp.T @ (domy * excess)
        return g, 2.0 * (jac.T @ jac).toarray()
