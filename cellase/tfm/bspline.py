r"""The uniform cubic B-spline tensor basis over an image (the one definition).

Registration (:mod:`cellase.tfm.registration`) and the direct projection of
exact fields (:mod:`cellase.tfm.pipeline`) both represent a displacement on
this basis, so the two are comparable coefficient by coefficient.

Coordinates
-----------
An image has ``shape = (ny, nx)``; pixel centres sit at integer coordinates,
``x`` = column index ∈ [0, nx − 1], ``y`` = row index ∈ [0, ny − 1]. Points are
given as ``(x, y)`` in the last axis. Axis 0 of a grid array is y (rows),
axis 1 is x (columns).

Basis
-----
The spline domain is the whole image: with ``n_x`` intervals the knot spacing
is ``h_x = (nx − 1) / n_x`` and control point ``k = 0 … n_x + 2`` sits at
``x_k = (k − 1) h_x``; its basis function is ``β³(x / h_x − (k − 1))`` with the
centred cubic B-spline

.. math::  β^3(t) = \begin{cases} \tfrac23 - t^2 + \tfrac12|t|^3, & |t| < 1\\
           \tfrac16 (2 - |t|)^3, & 1 \le |t| < 2\\ 0, & |t| \ge 2. \end{cases}

So ``n`` intervals give ``m = n + 3`` control points per direction (8 → 11,
as bUnwarpJ's final 8 × 8 grid). A field is

.. math::  u_i(x, y) = \sum_{a, b} c_{i,ab}\, β^3(y / h_y - a + 1)\, β^3(x / h_x - b + 1),

coefficient arrays have shape ``(2, m_y, m_x)``, component 0 = u_x, component
1 = u_y, in pixels. On the pixel grid this is separable, ``u_i = B_y C_i B_xᵀ``
with the dense evaluation matrices of :meth:`BSplineGrid.matrix`.

Inside interval ``j`` (``j h ≤ x ≤ (j + 1) h``, local ``s = x / h − j``) exactly
the four control points ``j … j + 3`` contribute, with weights
``(1 − s)³/6, (3s³ − 6s² + 4)/6, (−3s³ + 3s² + 3s + 1)/6, s³/6``. Points outside
the image are evaluated with the polynomial piece of the nearest boundary
interval (the field's natural polynomial continuation), so affine fields stay
exact there too.

Properties used and tested: partition of unity and exact reproduction of
affine fields (``Σ_k β³(t − k) = 1``, ``Σ_k k β³(t − k) = t``, hence
:meth:`BSplineGrid.affine`); the two-scale relation
``β³(t) = ⅛ [β³(2t + 2) + 4β³(2t + 1) + 6β³(2t) + 4β³(2t − 1) + β³(2t − 2)]``,
which makes :meth:`BSplineGrid.refine` exact; C² continuity, so the analytic
first and second derivatives are continuous.

Examples
--------
>>> import numpy as np
>>> from cellase.tfm.bspline import BSplineGrid
>>> grid = BSplineGrid((65, 81), intervals=8)
>>> grid.coef_shape, grid.spacing
((2, 11, 11), (8.0, 10.0))
>>> c = grid.affine([[0.05, 0.0], [0.0, 0.05]], [1.0, -2.0])   # 5 % stretch + shift
>>> u = grid.evaluate(c)
>>> round(float(u[0, 10, 40]), 12), round(float(u[1, 10, 40]), 12)  # 0.05 x + 1, 0.05 y - 2
(3.0, -1.5)
>>> bool(np.allclose(grid.refined().evaluate(grid.refine(c)), u))
True
"""

from __future__ import annotations

from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError

__all__ = ["BSplineGrid", "bspline3", "local_weights"]

# two-scale (refinement) mask of the centred cubic B-spline, offsets -2 … 2
_TWO_SCALE = np.array([1.0, 4.0, 6.0, 4.0, 1.0]) / 8.0


def bspline3(t: ArrayLike, derivative: int = 0) -> NDArray[np.float64]:
    """The centred cubic B-spline β³ or its first or second derivative.

    Parameters
    ----------
    t : array_like
        Arguments.
    derivative : {0, 1, 2}
        Order of the derivative.

    Returns
    -------
    ndarray
        ``β³⁽ᵈ⁾(t)``, the shape of ``t``.

    Examples
    --------
    >>> bspline3([0.0, 1.0, 2.0]).tolist()
    [0.6666666666666666, 0.16666666666666666, 0.0]
    >>> bspline3([-1.0, 1.0], derivative=1).tolist()
    [0.5, -0.5]
    """
    t = np.asarray(t, dtype=float)
    a = np.abs(t)
    inner, outer = a < 1.0, (a >= 1.0) & (a < 2.0)
    if derivative == 0:
        return np.where(inner, 2.0 / 3.0 - a**2 + 0.5 * a**3, np.where(outer, (2 - a) ** 3 / 6, 0))
    if derivative == 1:
        d = np.where(inner, -2.0 * a + 1.5 * a**2, np.where(outer, -0.5 * (2 - a) ** 2, 0.0))
        return np.sign(t) * d
    if derivative == 2:
        return np.where(inner, -2.0 + 3.0 * a, np.where(outer, 2.0 - a, 0.0))
    raise ParameterError(f"derivative = {derivative!r}; expected 0, 1 or 2")


def _piece_weights(s: NDArray, derivative: int) -> NDArray[np.float64]:
    """The four cubic pieces (…, 4) at local coordinate s (d/ds for derivatives)."""
    if derivative == 0:
        s2 = s * s
        s3 = s2 * s
        w = [(1.0 - s) ** 3, 3.0 * s3 - 6.0 * s2 + 4.0, -3.0 * s3 + 3.0 * s2 + 3.0 * s + 1.0, s3]
        return np.stack(w, axis=-1) / 6.0
    if derivative == 1:
        s2 = s * s
        w = [-0.5 * (1.0 - s) ** 2, 1.5 * s2 - 2.0 * s, -1.5 * s2 + s + 0.5, 0.5 * s2]
        return np.stack(w, axis=-1)
    if derivative == 2:
        return np.stack([1.0 - s, 3.0 * s - 2.0, 1.0 - 3.0 * s, s], axis=-1)
    raise ParameterError(f"derivative = {derivative!r}; expected 0, 1 or 2")


def local_weights(
    t: ArrayLike, intervals: int, derivative: int = 0
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """The four non-zero basis weights at normalised coordinates ``t = x / h``.

    Parameters
    ----------
    t : array_like
        Coordinates in knot spacings, 0 … ``intervals`` on the domain.
    intervals : int
        Number of intervals n (control points 0 … n + 2).
    derivative : {0, 1, 2}
        Derivative with respect to t (divide by hᵈ for pixels).

    Returns
    -------
    first : ndarray of intp, shape of t
        Index of the first of the four contributing control points.
    weights : ndarray, shape ``t.shape + (4,)``
        Their weights. Outside [0, n] the boundary interval's cubic piece is
        continued.

    Examples
    --------
    >>> k, w = local_weights([0.0, 8.0], 8)
    >>> k.tolist(), w.sum(axis=-1).round(12).tolist()
    ([0, 7], [1.0, 1.0])
    """
    t = np.asarray(t, dtype=float)
    j = np.clip(np.floor(t), 0, intervals - 1)
    return j.astype(np.intp), _piece_weights(t - j, derivative)


def as_intervals(intervals: int | tuple[int, int]) -> tuple[int, int]:
    """Knot intervals ``(n_y, n_x)`` from an int or a pair (or raise).

    Parameters
    ----------
    intervals : int or (n_y, n_x)
        Intervals per direction (integers ≥ 1); one int is used for both.

    Returns
    -------
    (int, int)
        ``(n_y, n_x)``.

    Raises
    ------
    ParameterError
        Not one or two integers ≥ 1.

    Examples
    --------
    >>> as_intervals(8), as_intervals((2, 3))
    ((8, 8), (2, 3))
    >>> as_intervals(0)
    Traceback (most recent call last):
    ...
    cellase.errors.ParameterError: intervals = 0; expected integers ≥ 1
    """
    vals = np.atleast_1d(np.asarray(intervals, dtype=object))
    if vals.ndim != 1 or vals.size not in (1, 2):
        raise ParameterError(f"intervals = {intervals!r}; expected an int or (n_y, n_x)")
    out = []
    for v in vals:
        if isinstance(v, bool | np.bool_) or not isinstance(v, int | np.integer) or v < 1:
            raise ParameterError(f"intervals = {intervals!r}; expected integers ≥ 1")
        out.append(int(v))
    return (out[0], out[0]) if len(out) == 1 else (out[0], out[1])


def _as_shape(shape) -> tuple[int, int]:
    try:
        ny, nx = (int(s) for s in shape)
        ok = all(float(s) == int(s) for s in shape)
    except (TypeError, ValueError):
        raise ParameterError(f"shape = {shape!r}; expected (ny, nx) pixels") from None
    if not ok or ny < 2 or nx < 2:
        raise ParameterError(f"shape = {shape!r}; expected (ny, nx) with at least 2 pixels each")
    return ny, nx


class BSplineGrid:
    """Uniform cubic B-spline tensor basis covering an image (module docstring).

    Parameters
    ----------
    shape : (ny, nx)
        Image shape [px].
    intervals : int or (n_y, n_x)
        Knot intervals per direction (default 8, i.e. 11 × 11 control points).

    Attributes
    ----------
    shape : (ny, nx)
    intervals : (n_y, n_x)
    spacing : (h_y, h_x)
        Knot spacing [px].
    size : (m_y, m_x)
        Control points per direction, ``n + 3``.
    coef_shape : (2, m_y, m_x)
        Shape of a coefficient array (component 0 = u_x, 1 = u_y) [px].

    Examples
    --------
    >>> BSplineGrid((512, 640))
    BSplineGrid(shape=(512, 640), intervals=(8, 8), control points 11 × 11)
    """

    def __init__(self, shape: tuple[int, int], intervals: int | tuple[int, int] = 8) -> None:
        self.shape = _as_shape(shape)
        self.intervals = as_intervals(intervals)
        self.spacing = tuple((s - 1) / n for s, n in zip(self.shape, self.intervals, strict=True))
        self.size = (self.intervals[0] + 3, self.intervals[1] + 3)
        self.coef_shape = (2, *self.size)
        self._cache: dict = {}

    def __repr__(self) -> str:
        return (
            f"BSplineGrid(shape={self.shape}, intervals={self.intervals}, "
            f"control points {self.size[0]} × {self.size[1]})"
        )

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, BSplineGrid):
            return NotImplemented
        return self.shape == other.shape and self.intervals == other.intervals

    def __hash__(self) -> int:
        return hash((self.shape, self.intervals))

    @property
    def n_coefficients(self) -> int:
        """Number of scalar coefficients, ``2 m_y m_x``."""
        return 2 * self.size[0] * self.size[1]

    # -- checks -----------------------------------------------------------------------

    @staticmethod
    def _axis(axis: int) -> int:
        if axis not in (0, 1):
            raise ParameterError(f"axis = {axis!r}; expected 0 (y, rows) or 1 (x, columns)")
        return int(axis)

    @staticmethod
    def _derivative(d: int) -> int:
        if d not in (0, 1, 2):
            raise ParameterError(f"derivative = {d!r}; expected 0, 1 or 2")
        return int(d)

    def check_coefficients(self, coefs: ArrayLike) -> NDArray[np.float64]:
        """Coefficients as a float array of shape :attr:`coef_shape` (or raise).

        Examples
        --------
        >>> BSplineGrid((20, 20), 2).check_coefficients(np.zeros((2, 4, 4)))
        Traceback (most recent call last):
        ...
        cellase.errors.ParameterError: coefficients have shape (2, 4, 4); expected (2, 5, 5) ...
        """
        c = np.asarray(coefs, dtype=float)
        if c.shape != self.coef_shape:
            raise ParameterError(
                f"coefficients have shape {c.shape}; expected {self.coef_shape} "
                f"for {self.intervals[0]} × {self.intervals[1]} intervals"
            )
        if not np.all(np.isfinite(c)):
            raise ParameterError("coefficients contain NaN or infinite values")
        return c

    def _check_field(self, field: ArrayLike, shape: tuple[int, int], name: str) -> NDArray:
        f = np.asarray(field, dtype=float)
        if f.shape != (2, *shape):
            raise ParameterError(f"{name} has shape {f.shape}; expected {(2, *shape)}")
        if not np.all(np.isfinite(f)):
            raise ParameterError(f"{name} contains NaN or infinite values")
        return f

    # -- 1-D pieces ----------------------------------------------------------------------

    def nodes(self, axis: int) -> NDArray[np.float64]:
        """Control-point positions ``(k − 1) h`` [px] along an axis (0 = y, 1 = x).

        Examples
        --------
        >>> BSplineGrid((9, 17), 2).nodes(1).tolist()
        [-8.0, 0.0, 8.0, 16.0, 24.0]
        """
        axis = self._axis(axis)
        return (np.arange(self.size[axis]) - 1.0) * self.spacing[axis]

    def weights_at(
        self, axis: int, coords: ArrayLike, derivative: int = 0
    ) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
        """Local basis weights at pixel coordinates along an axis (derivatives per px).

        Returns ``(first, weights)`` as :func:`local_weights`, derivatives
        converted to pixel units.

        Examples
        --------
        >>> k, w = BSplineGrid((9, 17), 2).weights_at(1, [4.0])
        >>> k.tolist(), w.round(4).tolist()
        ([0], [[0.0208, 0.4792, 0.4792, 0.0208]])
        """
        axis = self._axis(axis)
        derivative = self._derivative(derivative)
        h = self.spacing[axis]
        t = np.asarray(coords, dtype=float) / h
        first, w = local_weights(t, self.intervals[axis], derivative)
        if derivative:
            w = w / h**derivative
        return first, w

    def matrix_at(self, axis: int, coords: ArrayLike, derivative: int = 0) -> NDArray[np.float64]:
        """Dense evaluation matrix ``(len(coords), m)`` at 1-D pixel coordinates.

        Examples
        --------
        >>> BSplineGrid((9, 17), 2).matrix_at(1, [0.0, 16.0]).round(4).tolist()
        [[0.1667, 0.6667, 0.1667, 0.0, 0.0], [0.0, 0.0, 0.1667, 0.6667, 0.1667]]
        """
        coords = np.asarray(coords, dtype=float).ravel()
        first, w = self.weights_at(axis, coords, derivative)
        out = np.zeros((coords.size, self.size[axis]))
        rows = np.arange(coords.size)[:, None]
        out[rows, first[:, None] + np.arange(4)] = w
        return out

    def matrix(self, axis: int, derivative: int = 0) -> NDArray[np.float64]:
        """Dense evaluation matrix on the pixel grid, ``(n_pixels_along_axis, m)``.

        Parameters
        ----------
        axis : {0, 1}
            0 = y (rows, ``(ny, m_y)``), 1 = x (columns, ``(nx, m_x)``).
        derivative : {0, 1, 2}
            Derivative with respect to the pixel coordinate.

        Returns
        -------
        ndarray (read-only, cached)

        Examples
        --------
        >>> B = BSplineGrid((33, 33), 4).matrix(1)
        >>> B.shape, bool(np.allclose(B.sum(axis=1), 1.0))
        ((33, 7), True)
        """
        axis = self._axis(axis)
        derivative = self._derivative(derivative)
        key = ("matrix", axis, derivative)
        if key not in self._cache:
            m = self.matrix_at(axis, np.arange(self.shape[axis], dtype=float), derivative)
            m.setflags(write=False)
            self._cache[key] = m
        return self._cache[key]

    def integral_gram(self, axis: int, p: int, q: int) -> NDArray[np.float64]:
        """Exact 1-D Gram matrix ``∫₀ᴸ φ_k⁽ᵖ⁾ φ_l⁽q⁾ dx`` over the image extent, ``(m, m)``.

        ``L = n_pixels − 1``; derivatives per pixel. Products of the cubic
        pieces have degree ≤ 6, so 4-point Gauss–Legendre per interval is
        exact. Used for the registration's regularisation quadratic forms.

        Examples
        --------
        >>> g = BSplineGrid((11, 11), 2).integral_gram(1, 0, 0)
        >>> round(float(g.sum()), 12)          # ∫ (Σφ)² = L
        10.0
        """
        axis = self._axis(axis)
        key = ("gram", axis, self._derivative(p), self._derivative(q))
        if key not in self._cache:
            n, h = self.intervals[axis], self.spacing[axis]
            xg, wg = np.polynomial.legendre.leggauss(4)
            x = ((np.arange(n)[:, None] + 0.5 * (xg + 1.0)) * h).ravel()
            w = np.tile(0.5 * h * wg, n)
            bp, bq = self.matrix_at(axis, x, p), self.matrix_at(axis, x, q)
            g = bp.T @ (w[:, None] * bq)
            g.setflags(write=False)
            self._cache[key] = g
        return self._cache[key]

    # -- fields ------------------------------------------------------------------------

    def evaluate(self, coefs: ArrayLike) -> NDArray[np.float64]:
        """The field on the pixel grid, ``(2, ny, nx)`` [px] (``B_y C_i B_xᵀ``).

        Examples
        --------
        >>> grid = BSplineGrid((5, 7), 1)
        >>> grid.evaluate(np.ones(grid.coef_shape)).shape
        (2, 5, 7)
        """
        c = self.check_coefficients(coefs)
        return self.matrix(0) @ c @ self.matrix(1).T

    def gradient(self, coefs: ArrayLike) -> NDArray[np.float64]:
        """Analytic displacement gradient on the pixel grid, ``(2, 2, ny, nx)``.

        ``[i, j] = ∂u_i/∂x_j`` with x₀ = x (columns), x₁ = y (rows).

        Examples
        --------
        >>> grid = BSplineGrid((40, 50), 4)
        >>> g = grid.gradient(grid.affine([[0.1, 0.2], [0.3, 0.4]], [0.0, 0.0]))
        >>> g[:, :, 7, 9].round(12).tolist()
        [[0.1, 0.2], [0.3, 0.4]]
        """
        c = self.check_coefficients(coefs)
        by, bx = self.matrix(0), self.matrix(1)
        out = np.empty((2, 2, *self.shape))
        out[:, 0] = by @ c @ self.matrix(1, 1).T
        out[:, 1] = self.matrix(0, 1) @ c @ bx.T
        return out

    def _point_weights(self, points: ArrayLike, dx: int, dy: int):
        p = np.asarray(points, dtype=float)
        if p.ndim < 1 or p.shape[-1] != 2:
            raise ParameterError(f"points have shape {p.shape}; expected (..., 2) as (x, y)")
        if not np.all(np.isfinite(p)):
            raise ParameterError("points contain NaN or infinite values")
        flat = p.reshape(-1, 2)
        kx, wx = self.weights_at(1, flat[:, 0], dx)
        ky, wy = self.weights_at(0, flat[:, 1], dy)
        return p.shape[:-1], kx, wx, ky, wy

    def _gather(self, c: NDArray, kx, wx, ky, wy) -> NDArray:
        """Σ_ab c[:, ky+a, kx+b] wy_a wx_b → (2, P)."""
        rows = ky[:, None] + np.arange(4)  # (P, 4)
        cols = kx[:, None] + np.arange(4)
        vals = c[:, rows[:, :, None], cols[:, None, :]]  # (2, P, 4, 4)
        return np.einsum("ipab,pa,pb->ip", vals, wy, wx)

    def evaluate_at(self, coefs: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
        """The field at arbitrary pixel points ``(…, 2)`` = (x, y); returns ``(…, 2)`` [px].

        Examples
        --------
        >>> grid = BSplineGrid((40, 50), 4)
        >>> c = grid.affine([[0.1, 0.0], [0.0, -0.1]], [1.0, 2.0])
        >>> grid.evaluate_at(c, [[10.5, 20.25]]).round(12).tolist()
        [[2.05, -0.025]]
        """
        c = self.check_coefficients(coefs)
        lead, kx, wx, ky, wy = self._point_weights(points, 0, 0)
        return self._gather(c, kx, wx, ky, wy).T.reshape(*lead, 2)

    def gradient_at(self, coefs: ArrayLike, points: ArrayLike) -> NDArray[np.float64]:
        """Displacement gradient at points ``(…, 2)``: ``(…, 2, 2)``, ``[…, i, j] = ∂u_i/∂x_j``.

        Examples
        --------
        >>> grid = BSplineGrid((40, 50), 4)
        >>> c = grid.affine([[0.1, 0.2], [0.3, 0.4]], [1.0, 2.0])
        >>> grid.gradient_at(c, [3.3, 4.4]).round(12).tolist()
        [[0.1, 0.2], [0.3, 0.4]]
        """
        c = self.check_coefficients(coefs)
        lead, kx, wx, ky, wy = self._point_weights(points, 0, 0)
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        dwx = self.weights_at(1, p[:, 0], 1)[1]
        dwy = self.weights_at(0, p[:, 1], 1)[1]
        gx = self._gather(c, kx, dwx, ky, wy)  # (2, P): ∂u_i/∂x
        gy = self._gather(c, kx, wx, ky, dwy)
        return np.stack([gx.T, gy.T], axis=-1).reshape(*lead, 2, 2)

    def affine(self, A: ArrayLike, b: ArrayLike = (0.0, 0.0)) -> NDArray[np.float64]:
        """Coefficients of the affine field ``u(x) = A x + b`` (exact: β³ reproduces lines).

        Parameters
        ----------
        A : (2, 2) array_like
            ``A[i, j] = ∂u_i/∂x_j``, (x, y) order.
        b : (2,) array_like
            Displacement at the pixel (0, 0) [px].

        Examples
        --------
        >>> grid = BSplineGrid((101, 101), 8)
        >>> c = grid.affine(0.05 * np.eye(2), -2.5 * np.ones(2))  # 5 % stretch about (50, 50)
        >>> (grid.evaluate(c)[:, [50, 100], 50].round(12) + 0.0).tolist()  # (50, 50), (50, 100)
        [[0.0, 0.0], [0.0, 2.5]]
        """
        A = np.asarray(A, dtype=float)
        b = np.asarray(b, dtype=float)
        if A.shape != (2, 2) or b.shape != (2,):
            raise ParameterError(f"A, b have shapes {A.shape}, {b.shape}; expected (2, 2), (2,)")
        if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            raise ParameterError("A and b must be finite")
        y, x = self.nodes(0)[:, None], self.nodes(1)[None, :]
        return np.stack([A[i, 0] * x + A[i, 1] * y + b[i] for i in range(2)])

    # -- projection --------------------------------------------------------------------

    @cached_property
    def _pinv(self) -> tuple[NDArray, NDArray]:
        return np.linalg.pinv(self.matrix(0)), np.linalg.pinv(self.matrix(1))

    def _bands(self, axis: int, stride: int) -> list[tuple[int, int, int, NDArray]]:
        """The samples ``[::stride]`` along an axis grouped by their knot interval.

        One ``(j, lo, hi, p)`` per interval: samples ``lo … hi − 1`` see the
        control points ``j … j + 3`` only, ``p[s, 4a + b] = w_a w_b`` their
        basis-weight products (cached).
        """
        key = ("bands", axis, stride)
        if key not in self._cache:
            coords = np.arange(0, self.shape[axis], stride, dtype=float)
            first, w = self.weights_at(axis, coords)
            cuts = np.flatnonzero(np.diff(first)) + 1  # first is non-decreasing
            bands = []
            for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, len(coords)], strict=True):
                p = (w[lo:hi, :, None] * w[lo:hi, None, :]).reshape(hi - lo, 16)
                bands.append((int(first[lo]), int(lo), int(hi), p))
            self._cache[key] = bands
        return self._cache[key]

    def normal_matrix(self, weights: ArrayLike, stride: int = 1) -> NDArray[np.float64]:
        """``Σ_pixels w φ_k φ_l`` for the tensor basis, ``(…, m_y m_x, m_y m_x)``.

        Assembled in stages (Σ over x first, then over y) without forming the
        (pixels × coefficients) design matrix, each stage banded: the pixels
        of one knot interval see only its 4 basis functions, so a stage is
        one small product per interval (4 × 4 weight products) added into
        its 4 × 4 block. Coefficients are flattened in C order of
        ``(m_y, m_x)``.

        Parameters
        ----------
        weights : array_like, shape ``(…, ny', nx')``
            One or several weight images on the pixels ``[::stride, ::stride]``.
        stride : int
            Sampling stride of ``weights``.

        Examples
        --------
        >>> grid = BSplineGrid((21, 21), 2)
        >>> N = grid.normal_matrix(np.ones((21, 21)))
        >>> N.shape, round(float(N.sum()), 9)          # Σ_pixels (Σ φ)² = 441
        ((25, 25), 441.0)
        """
        w = np.asarray(weights, dtype=float)
        bands_y, bands_x = self._bands(0, stride), self._bands(1, stride)
        ny, nx = bands_y[-1][2], bands_x[-1][2]
        if w.shape[-2:] != (ny, nx):
            raise ParameterError(f"weights have shape {w.shape}; expected (..., {ny}, {nx})")
        lead = w.shape[:-2]
        my, mx = self.size
        rows = w.reshape(-1, nx)  # (K ny, nx)
        t = np.zeros((rows.shape[0], mx, mx))
        for j, lo, hi, p in bands_x:  # Σ over x
            t[:, j : j + 4, j : j + 4] += (rows[:, lo:hi] @ p).reshape(-1, 4, 4)
        t = t.reshape(-1, ny, mx * mx)
        n = np.zeros((t.shape[0], my, my, mx * mx))
        for j, lo, hi, p in bands_y:  # Σ over y
            n[:, j : j + 4, j : j + 4] += (p.T @ t[:, lo:hi]).reshape(-1, 4, 4, mx * mx)
        n = n.reshape(-1, my, my, mx, mx).transpose(0, 1, 3, 2, 4)
        return n.reshape(*lead, my * mx, my * mx)

    def project_samples(
        self, samples: ArrayLike, stride: int = 1, weights: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """Least-squares coefficients of a field sampled every ``stride`` pixels.

        Parameters
        ----------
        samples : array_like, shape ``(2, ny', nx')``
            The field [px] on the pixels ``[::stride, ::stride]`` (so
            ``ny' = ceil(ny / stride)``).
        stride : int
            Sampling stride (1: every pixel).
        weights : array_like, shape ``(ny', nx')``, optional
            Non-negative weights of a weighted fit (0 drops a sample).

        Returns
        -------
        ndarray, shape :attr:`coef_shape`
            Unweighted: the exact least-squares fit, separable,
            ``C = B_y⁺ F B_x⁺ᵀ`` (Kronecker structure). Weighted: solves the
            normal equations (:meth:`normal_matrix`); coefficients no sample
            constrains get the minimum-norm value 0.

        Examples
        --------
        >>> grid = BSplineGrid((101, 101), 8)
        >>> yy, xx = np.mgrid[0:101, 0:101] / 100.0
        >>> f = np.stack([np.sin(3 * xx) * yy, np.cos(2 * yy)])
        >>> c = grid.project_samples(f[:, ::4, ::4], stride=4)
        >>> float(np.abs(grid.evaluate(c) - f).max()) < 1e-4
        True
        """
        return self._project(samples, stride, weights, "samples")

    def _project(self, samples, stride, weights, name: str) -> NDArray[np.float64]:
        if isinstance(stride, bool | np.bool_) or not isinstance(stride, int | np.integer):
            raise ParameterError(f"stride = {stride!r}; expected an integer ≥ 1")
        if stride < 1:
            raise ParameterError(f"stride = {stride!r}; expected an integer ≥ 1")
        stride = int(stride)
        ny, nx = (-(-s // stride) for s in self.shape)
        f = self._check_field(samples, (ny, nx), name)
        if weights is None:
            if stride == 1:
                py, px = self._pinv
            else:
                py = np.linalg.pinv(self.matrix(0)[::stride])
                px = np.linalg.pinv(self.matrix(1)[::stride])
            return py @ f @ px.T
        w = np.asarray(weights, dtype=float)
        if w.shape != (ny, nx):
            raise ParameterError(f"weights have shape {w.shape}; expected {(ny, nx)}")
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ParameterError("weights must be finite and ≥ 0")
        by, bx = self.matrix(0)[::stride], self.matrix(1)[::stride]
        n = self.normal_matrix(w, stride)
        rhs = (by.T @ (w * f) @ bx).reshape(2, -1).T
        scale = max(float(np.abs(np.diag(n)).max()), 1e-300)
        sol = np.linalg.lstsq(n / scale, rhs / scale, rcond=1e-12)[0]
        return sol.T.reshape(self.coef_shape)

    def project(self, field: ArrayLike, weights: ArrayLike | None = None) -> NDArray[np.float64]:
        """Least-squares coefficients of a field ``(2, ny, nx)`` on the pixel grid.

        The same as :meth:`project_samples` with ``stride=1``; ``weights``
        ``(ny, nx)`` ≥ 0 give a weighted fit.

        Examples
        --------
        >>> grid = BSplineGrid((60, 80), 4)
        >>> c = np.random.default_rng(0).normal(size=grid.coef_shape)
        >>> bool(np.allclose(grid.project(grid.evaluate(c)), c))   # in the span: exact
        True
        """
        return self._project(field, 1, weights, "field")

    # -- coarse to fine ------------------------------------------------------------------

    def refined(self) -> BSplineGrid:
        """The grid with twice the intervals over the same image.

        Examples
        --------
        >>> BSplineGrid((64, 64), 4).refined().intervals
        (8, 8)
        """
        return BSplineGrid(self.shape, (2 * self.intervals[0], 2 * self.intervals[1]))

    @staticmethod
    def refine_matrix(n: int) -> NDArray[np.float64]:
        """The 1-D refinement matrix from n to 2n intervals, ``(2n + 3, n + 3)``.

        Fine coefficient ``j = Σ_k mask[j − 2k + 1 + 2] c_k`` with the
        two-scale mask of β³ (module docstring); :meth:`refine` applies it
        along both axes.

        Parameters
        ----------
        n : int
            Coarse intervals along the axis.

        Returns
        -------
        ndarray, shape ``(2n + 3, n + 3)``

        Examples
        --------
        >>> r = BSplineGrid.refine_matrix(1)
        >>> r.shape, r.sum(axis=1).tolist()            # rows of the two-scale mask
        ((5, 4), [1.0, 1.0, 1.0, 1.0, 1.0])
        """
        r = np.zeros((2 * n + 3, n + 3))
        for k in range(n + 3):
            for q in range(-2, 3):
                j = 2 * k - 1 + q
                if 0 <= j < 2 * n + 3:
                    r[j, k] = _TWO_SCALE[q + 2]
        return r

    def refine(self, coefs: ArrayLike) -> NDArray[np.float64]:
        """Coefficients on :meth:`refined` that reproduce the same field exactly.

        By the two-scale relation of β³ (module docstring); fine basis
        functions whose support ends at the image border are not needed.

        Examples
        --------
        >>> grid = BSplineGrid((50, 70), (2, 3))
        >>> c = np.random.default_rng(1).normal(size=grid.coef_shape)
        >>> fine = grid.refine(c)
        >>> fine.shape, bool(np.allclose(grid.refined().evaluate(fine), grid.evaluate(c)))
        ((2, 7, 9), True)
        """
        c = self.check_coefficients(coefs)
        ry, rx = self.refine_matrix(self.intervals[0]), self.refine_matrix(self.intervals[1])
        return ry @ c @ rx.T
