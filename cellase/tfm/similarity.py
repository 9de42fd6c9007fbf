r"""The similarity term of the registration: SSD with exact gradients.

E_img = Σ ω r² / Σ ω, r = D(x + u(x)) − R(x), over the mask pixels, ω the
border weight of the warped position (the registration module docstring,
"Similarity"). :class:`ImageTerm` is the term of one direction at one
pyramid level, with its exact gradient and Gauss–Newton Hessian;
:func:`similarity` evaluates it on raw images.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError
from .bspline import BSplineGrid
from .pyramid import CubicImage

__all__ = ["BORDER_BAND", "ImageTerm", "similarity"]

#: Width [level px] of the band inside the border over which a pixel's weight in the
#: similarity falls smoothly to 0 as its warped position approaches the border.
BORDER_BAND = 2.0


# -- checks --------------------------------------------------------------------------------


def check_image(a: ArrayLike, name: str) -> NDArray[np.float64]:
    """A grey-scale image as a float array (or raise), for registration.

    Parameters
    ----------
    a : array_like
        The image, 2-D, at least 8 × 8 px, finite, not constant.
    name : str
        Its name in the error messages (``"reference"``, ``"deformed"``).

    Returns
    -------
    ndarray, shape (ny, nx)

    Raises
    ------
    ParameterError
        Not numeric, not 2-D, smaller than 8 × 8 px, NaN or infinite pixels,
        constant.

    Examples
    --------
    >>> check_image(np.zeros((8, 8)), "reference")
    Traceback (most recent call last):
    ...
    cellase.errors.ParameterError: reference image is constant: nothing to register
    """
    try:
        img = np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} image is not a numeric array") from None
    if img.ndim != 2:
        raise ParameterError(
            f"{name} image has {img.ndim} dimensions (shape {img.shape}); expected a 2-D "
            "grey-scale image"
        )
    if min(img.shape) < 8:
        raise ParameterError(f"{name} image has shape {img.shape}; expected at least 8 × 8 px")
    bad = int(np.count_nonzero(~np.isfinite(img)))
    if bad:
        raise ParameterError(f"{name} image has {bad} NaN or infinite pixels")
    if float(img.std()) == 0.0:
        raise ParameterError(f"{name} image is constant: nothing to register")
    return img


def check_image_mask(mask: ArrayLike | None, shape: tuple[int, int]) -> NDArray | None:
    """A pixel mask of the registration as a bool array (or raise); None stays None.

    Parameters
    ----------
    mask : (ny, nx) bool or 0/1 array, or None
    shape : (ny, nx)
        The image shape.

    Returns
    -------
    ndarray of bool, shape (ny, nx), or None

    Raises
    ------
    ParameterError
        Wrong shape, values other than 0/1, no pixel selected.

    Examples
    --------
    >>> check_image_mask([[0, 1], [1, 0]], (2, 2)).tolist()
    [[False, True], [True, False]]
    """
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.shape != tuple(shape):
        raise ParameterError(f"mask has shape {m.shape}; expected the image shape {tuple(shape)}")
    if m.dtype != bool:
        if not np.all(np.isin(m, (0, 1))):
            raise ParameterError("mask must be boolean (or 0/1)")
        m = m.astype(bool)
    if not m.any():
        raise ParameterError("mask selects no pixel")
    return m


# -- the term of one level -----------------------------------------------------------------


def _border_weight(t: NDArray, n: int) -> tuple[NDArray, NDArray]:
    """Weight of warped coordinates t in [0, n − 1] and its derivative d/dt.

    A C¹ smoothstep from 0 at the border to 1 at :data:`BORDER_BAND` inside;
    0 outside the image.
    """
    near = t <= 0.5 * (n - 1)
    d = np.where(near, t, (n - 1) - t) / BORDER_BAND
    s = np.clip(d, 0.0, 1.0)
    w = s * s * (3.0 - 2.0 * s)
    dw = 6.0 * s * (1.0 - s) / BORDER_BAND
    return w, np.where(near, dw, -dw)


def point_weights(
    x: NDArray, y: NDArray, shape: tuple[int, int]
) -> tuple[NDArray, NDArray, NDArray]:
    """ω(x, y) = ω_x ω_y and its gradient (∂ω/∂x, ∂ω/∂y).

    Parameters
    ----------
    x, y : ndarray
        Warped positions [level px].
    shape : (ny, nx)
        The image shape [level px].

    Returns
    -------
    w, dw_dx, dw_dy : ndarray
        The border weight (per axis a C¹ smoothstep from 0 at the border to 1
        at :data:`BORDER_BAND` inside, 0 outside) and its partial derivatives,
        the shape of ``x``.

    Examples
    --------
    >>> w, dx, dy = point_weights(np.array([0.0, 1.0, 5.0]), np.array([5.0, 5.0, 5.0]), (11, 11))
    >>> w.tolist(), dx.tolist(), dy.tolist()
    ([0.0, 0.5, 1.0], [0.0, 0.75, 0.0], [0.0, 0.0, 0.0])
    """
    wx, dwx = _border_weight(x, shape[1])
    wy, dwy = _border_weight(y, shape[0])
    return wx * wy, dwx * wy, wx * dwy


class ImageTerm:
    """E_img of one direction at one pyramid level (grid in level pixels).

    The weighted mean ``Σ ω r² / Σ ω`` over the mask pixels, ω = the border
    weight of the warped position (:func:`_border_weight`): the mean over the
    pixels mapped inside the image, made differentiable at the border.

    Parameters
    ----------
    fixed, moving : (ny, nx) arrays
        The image compared against and the one warped (``R`` and ``D`` for
        the forward direction).
    mask : (ny, nx) bool array or None
        The pixels of ``fixed`` that count (None: all).
    grid : BSplineGrid
        Over the level's image shape.

    Attributes
    ----------
    idx : ndarray of intp or None
        Flat indices of the mask pixels (None: all pixels).

    Examples
    --------
    >>> from cellase.tfm.bspline import BSplineGrid
    >>> img = np.random.default_rng(0).random((16, 16))
    >>> grid = BSplineGrid((16, 16), 1)
    >>> f, state = ImageTerm(img, img, None, grid).value(np.zeros(grid.coef_shape))
    >>> round(f, 12)                                  # identical images, no motion
    0.0
    """

    def __init__(self, fixed: NDArray, moving: NDArray, mask: NDArray | None, grid: BSplineGrid):
        self.grid = grid
        self.moving = CubicImage(moving)
        ny, nx = grid.shape
        self.idx = None if mask is None else np.flatnonzero(mask)
        yy, xx = np.mgrid[0:ny, 0:nx]
        self.px, self.py = self._pick(xx.astype(float)), self._pick(yy.astype(float))
        self.fixed = self._pick(fixed)
        self.by, self.bx = grid.matrix(0), grid.matrix(1)

    def _pick(self, a: NDArray) -> NDArray:
        return a.ravel() if self.idx is None else a.ravel()[self.idx]

    def _scatter(self, where: NDArray, vals: NDArray) -> NDArray:
        """Values at the picked pixels ``where`` as a (ny, nx) image (0 elsewhere)."""
        ny, nx = self.grid.shape
        out = np.zeros(ny * nx)
        out[where if self.idx is None else self.idx[where]] = vals
        return out.reshape(ny, nx)

    def value(self, c: NDArray, derivatives: bool = True):
        """(E_img, state) at coefficients c (2, m_y, m_x) [level px]; state None if empty."""
        ny, nx = self.grid.shape
        u = self.by @ c @ self.bx.T
        x = self.px + self._pick(u[0])
        y = self.py + self._pick(u[1])
        inside = (x > 0.0) & (x < nx - 1) & (y > 0.0) & (y < ny - 1)  # NaN: outside
        where = np.flatnonzero(inside)
        if where.size == 0:
            return math.inf, None
        xi, yi = x[where], y[where]
        w, dwx, dwy = point_weights(xi, yi, (ny, nx))
        total = float(w.sum())
        if total <= 0.0:
            return math.inf, None
        v, gx, gy = self.moving(xi, yi, derivatives)
        r = v - self.fixed[where]
        f = float(w @ (r * r)) / total
        return f, (where, r, gx, gy, w, dwx, dwy, total, f)

    def derivatives(self, state, hessian: bool = True):
        """Exact gradient (2 m,) and Gauss–Newton Hessian (2 m, 2 m) of E_img."""
        where, r, gx, gy, w, dwx, dwy, total, f = state
        excess = r * r - f
        a = np.stack(
            [
                self._scatter(where, 2.0 * w * r * gx + dwx * excess),
                self._scatter(where, 2.0 * w * r * gy + dwy * excess),
            ]
        )
        g = (self.by.T @ a @ self.bx).ravel() / total
        if not hessian:
            return g, None
        wgx = w * gx
        q = np.stack(
            [
                self._scatter(where, wgx * gx),
                self._scatter(where, wgx * gy),
                self._scatter(where, w * gy * gy),
            ]
        )
        nm = self.grid.normal_matrix(q)
        h = (2.0 / total) * np.block([[nm[0], nm[1]], [nm[1], nm[2]]])
        return g, h


# -- public entry points -------------------------------------------------------------------


def similarity(
    reference: ArrayLike,
    deformed: ArrayLike,
    grid: BSplineGrid,
    coefficients: ArrayLike,
    mask: ArrayLike | None = None,
) -> tuple[float, NDArray[np.float64]]:
    """E_img and its exact gradient with respect to the coefficients.

    ``E_img = Σ ω r² / Σ ω`` with ``r = D(x + u(x)) − R(x)`` over the pixels
    of ``mask``, ω = the border weight of the warped position (1 inside,
    falling smoothly to 0 over :data:`BORDER_BAND` px at the image border, 0
    outside), with raw intensities (:func:`~cellase.tfm.registration.register` divides them by the
    reference's standard deviation first). E_img is continuously
    differentiable in the coefficients, and the gradient is exact.

    Parameters
    ----------
    reference, deformed : (ny, nx) arrays
    grid : BSplineGrid
        Over the same image shape.
    coefficients : array_like, shape ``grid.coef_shape`` [px]
    mask : (ny, nx) bool array, optional

    Returns
    -------
    value : float
    gradient : ndarray, shape ``grid.coef_shape``

    Examples
    --------
    >>> from cellase.tfm.images import render_spots
    >>> from cellase.tfm.bspline import BSplineGrid
    >>> pts = np.random.default_rng(2).uniform(0, 64, (60, 2))
    >>> ref, dfm = render_spots(pts, (64, 64)), render_spots(pts + [1.0, 0.0], (64, 64))
    >>> grid = BSplineGrid((64, 64), 1)
    >>> e0, g0 = similarity(ref, dfm, grid, np.zeros(grid.coef_shape))
    >>> e1, _ = similarity(ref, dfm, grid, grid.affine(np.zeros((2, 2)), [1.0, 0.0]))
    >>> bool(e1 < 1e-3 * e0), bool(g0[0].sum() < 0)           # downhill: +x
    (True, True)
    """
    ref = check_image(reference, "reference")
    dfm = check_image(deformed, "deformed")
    if ref.shape != dfm.shape or grid.shape != ref.shape:
        raise ParameterError(
            f"shapes differ: reference {ref.shape}, deformed {dfm.shape}, grid {grid.shape}"
        )
    c = grid.check_coefficients(coefficients)
    msk = check_image_mask(mask, ref.shape)
    term = ImageTerm(ref, dfm, msk, grid)
    f, state = term.value(c)
    if state is None:
        return math.inf, np.zeros(grid.coef_shape)
    g, _ = term.derivatives(state, hessian=False)
    return f, g.reshape(grid.coef_shape)
