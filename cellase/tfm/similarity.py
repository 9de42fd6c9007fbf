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

    Every mask pixel is evaluated (no compaction to the pixels that map
    inside): ω is 1 on the pixels whose warped position is at least
    :data:`BORDER_BAND` inside the image (the "core"), is computed only on
    the others, and pixels mapped outside (or to NaN) get ω = ∂ω = 0 and
    are interpolated at a stand-in position inside, so they add nothing to
    any sum. Without a mask the per-pixel arrays are the level's images, so
    the gradient and Hessian weights need no scatter.

    Parameters
    ----------
    fixed, moving : (ny, nx) arrays or CubicImage
        The image compared against and the one warped (``R`` and ``D`` for
        the forward direction); an interpolant is not rebuilt.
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

    def __init__(
        self,
        fixed: NDArray | CubicImage,
        moving: NDArray | CubicImage,
        mask: NDArray | None,
        grid: BSplineGrid,
    ) -> None:
        self.grid = grid
        self.moving = moving if isinstance(moving, CubicImage) else CubicImage(moving)
        ny, nx = grid.shape
        self.idx = None if mask is None else np.flatnonzero(mask)
        fixed = fixed.image if isinstance(fixed, CubicImage) else fixed
        self.fixed = self._pick(np.asarray(fixed, dtype=float))
        self.ax, self.ay = np.arange(nx, dtype=float), np.arange(ny, dtype=float)[:, None]
        if self.idx is not None:
            self.px, self.py = self.idx % nx + 0.0, self.idx // nx + 0.0
        self.by, self.bx = grid.matrix(0), grid.matrix(1)

    def _pick(self, a: NDArray) -> NDArray:
        return a.ravel() if self.idx is None else a.ravel()[self.idx]

    def _image(self, vals: NDArray) -> NDArray:
        """Values at the mask pixels as a (…, ny, nx) image (0 off the mask)."""
        ny, nx = self.grid.shape
        if self.idx is None:
            return vals.reshape(*vals.shape[:-1], ny, nx)
        out = np.zeros((*vals.shape[:-1], ny * nx))
        out[..., self.idx] = vals
        return out.reshape(*vals.shape[:-1], ny, nx)

    def positions(self, c: NDArray) -> tuple[NDArray, NDArray]:
        """Warped positions x + u(x) of the mask pixels [level px], flat arrays."""
        u = self.by @ c @ self.bx.T
        if self.idx is None:
            u[0] += self.ax
            u[1] += self.ay
            return u[0].ravel(), u[1].ravel()
        return self.px + u[0].ravel()[self.idx], self.py + u[1].ravel()[self.idx]

    def value(self, c: NDArray, derivatives: bool = True):
        """(E_img, state) at coefficients c (2, m_y, m_x) [level px]; state None if empty.

        Without ``derivatives`` the state cannot be passed to :meth:`derivatives`.
        """
        ny, nx = self.grid.shape
        x, y = self.positions(c)
        b = BORDER_BAND
        core = (x >= b) & (x <= nx - 1 - b) & (y >= b) & (y <= ny - 1 - b)  # ω = 1 (NaN: no)
        band = np.flatnonzero(~core)
        w = np.ones(x.size)
        dwx = dwy = None
        n_in = x.size - band.size
        if band.size:
            xb, yb = x[band], y[band]
            inside = (xb > 0.0) & (xb < nx - 1) & (yb > 0.0) & (yb < ny - 1)  # NaN: outside
            n_in += int(np.count_nonzero(inside))
            wb, dwx, dwy = np.zeros(band.size), np.zeros(band.size), np.zeros(band.size)
            wb[inside], dwx[inside], dwy[inside] = point_weights(xb[inside], yb[inside], (ny, nx))
            w[band] = wb
            xb[~inside] = yb[~inside] = 1.0  # stand-in inside position: ω = 0 there
            x[band], y[band] = xb, yb
        if n_in == 0:
            return math.inf, None
        total = float(w.sum())
        if total <= 0.0:
            return math.inf, None
        v, gx, gy = self.moving(x, y, derivatives)
        r = v
        r -= self.fixed
        f = float(w @ (r * r)) / total
        return f, (r, gx, gy, w, band, dwx, dwy, total, f, core)

    def derivatives(self, state, hessian: bool = True):
        """Exact gradient (2 m,) and Gauss–Newton Hessian (2 m, 2 m) of E_img."""
        r, gx, gy, w, band, dwx, dwy, total, f, _ = state
        wr = 2.0 * w * r
        a = np.empty((2, r.size))
        np.multiply(wr, gx, out=a[0])
        np.multiply(wr, gy, out=a[1])
        if band.size:
            excess = r[band] ** 2 - f
            a[0, band] += dwx * excess
            a[1, band] += dwy * excess
        g = (self.by.T @ self._image(a) @ self.bx).ravel() / total
        if not hessian:
            return g, None
        q = np.empty((3, r.size))
        wgx = np.multiply(w, gx, out=q[1])
        np.multiply(wgx, gx, out=q[0])
        wgx *= gy
        np.multiply(w, gy, out=q[2])
        q[2] *= gy
        nm = self.grid.normal_matrix(self._image(q))
        h = (2.0 / total) * np.block([[nm[0], nm[1]], [nm[1], nm[2]]])
        return g, h

    def change_map(self, c: NDArray) -> NDArray:
        """``max(|Δu_x|, |Δu_y|)`` [level px] of coefficients c at the mask pixels (flat)."""
        du = np.abs(self.by @ c @ self.bx.T)
        return self._pick(np.maximum(du[0], du[1]))

    def field_change(self, change: NDArray, state) -> float:
        """The largest value of a :meth:`change_map` over the pixels with ω = 1 in ``state``."""
        return float(np.max(change, where=state[9], initial=0.0))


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
