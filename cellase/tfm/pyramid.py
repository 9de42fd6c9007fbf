"""The image side of the registration (:mod:`cellase.tfm.registration`).

:class:`CubicImage` is the cubic B-spline interpolant of an image with exact
first derivatives (the deformed image D of the similarity term);
:func:`resample`, :func:`decimate` and :func:`level_shape` build the
Gaussian pyramid of the coarse-to-fine levels (the registration module
docstring, "Coarse to fine").
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from ..errors import ParameterError

__all__ = ["CubicImage", "decimate", "level_shape", "resample", "spline_coefficients"]

_PAD = 3  # padding of the image interpolant's coefficients
_CHUNK = 8192  # points per block of the interpolant (cache-sized gathers)
_BLOCK = 32  # output rows per block of the banded pyramid operators
_TRUNCATE = 4.0  # Gaussian kernel radius in σ (scipy.ndimage's default)


# -- image interpolant ---------------------------------------------------------------------


class CubicImage:
    """Cubic B-spline interpolant of an image with exact first derivatives.

    Coefficients by ``scipy.ndimage.spline_filter`` (mirror boundary),
    padded by their mirror extension, so any point inside
    ``[0, nx − 1] × [0, ny − 1]`` reads only stored coefficients.

    Parameters
    ----------
    image : (ny, nx) array
        The image sampled at the pixel centres (integer coordinates).
    coefficients : (ny, nx) array, optional
        Its spline coefficients, if already computed
        (:func:`spline_coefficients`).
    dtype : {numpy.float64, numpy.float32}
        Precision of the stored coefficients and of the evaluation (the
        results are float64 either way). Single precision is ~30 % faster
        (half the memory traffic) and agrees with double to ~10⁻⁷ relative:
        values and derivatives are then those of the same spline to that
        rounding, no longer exact to the last bit (finite-difference
        checks need double).

    Attributes
    ----------
    image : ndarray
        The image (not copied).

    Examples
    --------
    >>> img = np.random.default_rng(0).random((6, 7))
    >>> v, dx, dy = CubicImage(img)(np.array([3.0, 3.5]), np.array([2.0, 2.0]))
    >>> bool(abs(v[0] - img[2, 3]) < 1e-12), v.shape, dx.shape   # interpolates the pixels
    (True, (2,), (2,))
    >>> v32 = CubicImage(img, dtype=np.float32)(np.array([3.0, 3.5]), np.array([2.0, 2.0]))[0]
    >>> bool(np.abs(v32 - v).max() < 1e-6), v32.dtype
    (True, dtype('float64'))
    """

    def __init__(
        self, image: NDArray, coefficients: NDArray | None = None, dtype=np.float64
    ) -> None:
        self.image = np.asarray(image, dtype=float)
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float64, np.float32):
            raise ParameterError(f"dtype = {dtype!r}; expected float64 or float32")
        c = spline_coefficients(self.image) if coefficients is None else coefficients
        self.coef = np.pad(np.asarray(c, dtype=self.dtype), _PAD, mode="reflect")
        self.width = self.coef.shape[1]
        self.flat = self.coef.ravel()
        self.shape = self.image.shape

    def __call__(
        self, x: NDArray, y: NDArray, derivatives: bool = True
    ) -> tuple[NDArray, NDArray | None, NDArray | None]:
        """Values (and ∂/∂x, ∂/∂y) at flat arrays of points.

        Points outside the image are evaluated on the mirror-symmetric
        extension (the same C² spline: its coefficients are symmetric), by
        reflecting them back inside; beyond one reflection they are clamped.
        The 4 × 4 coefficients of a point are gathered row by row and
        contracted along x, then along y, in blocks of :data:`_CHUNK` points
        (cache-sized), the weights as polynomials in Horner form, in the
        interpolant's precision; the results are float64.
        """
        ny, nx = self.shape
        x, sx = _reflect(x, nx)
        y, sy = _reflect(y, ny)
        n = x.size
        val = np.empty(n)
        dx = np.empty(n) if derivatives else None
        dy = np.empty(n) if derivatives else None
        width, single = self.width, self.dtype == np.float32
        f0, f1, f2, f3 = (self.flat[k:] for k in range(4))  # f_k.take(i) = flat[i + k]
        corner = (_PAD - 1) * (width + 1)  # flat index of the first tap of pixel (0, 0)
        for s in range(0, n, _CHUNK):
            e = min(s + _CHUNK, n)
            xs, ys = x[s:e], y[s:e]
            fx, fy = np.floor(xs), np.floor(ys)
            tx, ty = xs - fx, ys - fy
            if single:
                tx, ty = tx.astype(np.float32), ty.astype(np.float32)
            wx, dwx = _cubic_weights(tx, derivatives)
            wy, dwy = _cubic_weights(ty, derivatives)
            idx = fy.astype(np.intp)
            idx *= width
            idx += fx.astype(np.intp)
            idx += corner
            v = gx = gy = None
            for a in range(4):  # row iy - 1 + a: contract along x, then accumulate along y
                r0, r1, r2, r3 = f0.take(idx), f1.take(idx), f2.take(idx), f3.take(idx)
                idx += width
                sa = wx[0] * r0
                sa += wx[1] * r1
                sa += wx[2] * r2
                sa += wx[3] * r3
                if derivatives:
                    da = dwx[0] * r0
                    da += dwx[1] * r1
                    da += dwx[2] * r2
                    da += dwx[3] * r3
                if a == 0:
                    v = wy[0] * sa
                    if derivatives:
                        gx, gy = wy[0] * da, dwy[0] * sa
                else:
                    v += wy[a] * sa
                    if derivatives:
                        gx += wy[a] * da
                        gy += dwy[a] * sa
            val[s:e] = v
            if derivatives:
                dx[s:e] = gx
                dy[s:e] = gy
        if derivatives and sx is not None:
            dx *= sx
        if derivatives and sy is not None:
            dy *= sy
        return val, dx, dy


def _cubic_weights(t: NDArray, slopes: bool = True):
    """β³(t + 1), β³(t), β³(t − 1), β³(t − 2) for t ∈ [0, 1), and their d/dt (or None).

    The middle two from the partition of unity (Σ = 1, Σ d/dt = 0).
    """
    t2 = t * t
    omt = 1.0 - t
    w0 = omt * omt
    w0 *= omt
    w0 *= 1.0 / 6.0
    w3 = t2 * t
    w3 *= 1.0 / 6.0
    w1 = t - 2.0
    w1 *= t2
    w1 *= 0.5
    w1 += 2.0 / 3.0
    w2 = 1.0 - w0
    w2 -= w1
    w2 -= w3
    if not slopes:
        return (w0, w1, w2, w3), None
    d0 = omt * omt
    d0 *= -0.5
    d3 = 0.5 * t2
    d1 = 1.5 * t
    d1 -= 2.0
    d1 *= t
    d2 = d0 + d1
    d2 += d3
    np.negative(d2, out=d2)
    return (w0, w1, w2, w3), (d0, d1, d2, d3)


def _reflect(t: NDArray, n: int) -> tuple[NDArray, NDArray | None]:
    """Coordinates mirrored into [0, n − 1] and the sign of d(mirrored)/dt (None: all +1)."""
    t = np.asarray(t, dtype=float)
    lo, hi = t < 0.0, t > n - 1
    if not (lo.any() or hi.any()):
        return t, None
    sign = np.ones_like(t)
    t = t.copy()
    t[lo] = -t[lo]
    t[hi] = 2.0 * (n - 1) - t[hi]
    sign[lo | hi] = -1.0
    np.clip(t, 0.0, n - 1.0, out=t)
    return t, sign


# -- the Gaussian pyramid ------------------------------------------------------------------


def spline_coefficients(image: NDArray) -> NDArray:
    """Cubic B-spline coefficients of an image, mirror boundary (``ndimage.spline_filter``).

    Examples
    --------
    >>> spline_coefficients(np.ones((4, 5))).round(12).tolist()[0]
    [1.0, 1.0, 1.0, 1.0, 1.0]
    """
    return ndimage.spline_filter(np.asarray(image, dtype=float), order=3, mode="mirror")


def resample(image: NDArray, shape: tuple[int, int], sigma: float, order: int = 3) -> NDArray:
    """One pyramid image: Gaussian smoothing, then resampling onto ``shape``.

    The first and last pixel centres of the result sit on those of
    ``image`` (per-axis factor ``(n − 1) / (n_s − 1)``), so B-spline grids
    over the two share their domain (registration module docstring, "Coarse
    to fine"): ``scipy.ndimage.gaussian_filter`` (mirror boundary) followed
    by ``scipy.ndimage.affine_transform`` with that diagonal matrix (mirror
    boundary, spline prefilter). For ``order=3`` computed as
    :func:`decimate` of the image's spline coefficients (the same to
    rounding).

    Parameters
    ----------
    image : (ny, nx) array
    shape : (ny', nx')
        Shape of the result [px].
    sigma : float
        Standard deviation of the Gaussian smoothing [px of ``image``]; 0:
        none.
    order : int
        Spline order of the resampling (default 3).

    Returns
    -------
    ndarray, shape ``shape``
        ``image`` itself when ``shape`` is its shape.

    Examples
    --------
    >>> img = np.add.outer(np.arange(9.0), np.arange(9.0))    # a linear ramp
    >>> resample(img, (5, 5), 0.0)[2].round(12).tolist()     # every second pixel
    [4.0, 6.0, 8.0, 10.0, 12.0]
    """
    shape = (int(shape[0]), int(shape[1]))
    if shape == image.shape:
        return image
    if order == 3:
        return decimate(spline_coefficients(image), shape, sigma)
    factors = [(n - 1) / (k - 1) for n, k in zip(image.shape, shape, strict=True)]
    smooth = ndimage.gaussian_filter(image, sigma, mode="mirror") if sigma > 0 else image
    return ndimage.affine_transform(
        smooth, factors, output_shape=shape, order=order, mode="mirror"
    )


def decimate(coefficients: NDArray, shape: tuple[int, int], sigma: float) -> NDArray:
    """The pyramid image of :func:`resample` from the image's spline coefficients.

    Smoothing (a symmetric convolution on the mirror extension), the spline
    prefilter (its inverse on the mirror extension) and the cubic
    interpolation are linear operators along one axis each, and the first
    two commute; so the resampled image is ``K_y C K_xᵀ`` with C the
    coefficients (:func:`spline_coefficients`, computed once per image and
    shared by all levels) and per axis ``K = interpolation · smoothing``, a
    banded ``(n_s, n)`` matrix (4 + 2 ⌊4σ + ½⌋ taps per row, mirrored at
    the ends; cached), applied by blocks of rows: about 4 + 8σ/s
    multiply–adds per full-resolution pixel and axis, where smoothing the
    full image costs 8σ + 1.

    Parameters
    ----------
    coefficients : (ny, nx) array
        Spline coefficients of the full image.
    shape : (ny', nx')
        Shape of the result [px].
    sigma : float
        Gaussian σ [px of the full image]; 0: none.

    Returns
    -------
    ndarray, shape ``shape``

    Examples
    --------
    >>> img = np.random.default_rng(0).random((40, 50))
    >>> ref = ndimage.affine_transform(
    ...     ndimage.gaussian_filter(img, 1.5, mode="mirror"), [39 / 19, 49 / 24],
    ...     output_shape=(20, 25), mode="mirror")
    >>> bool(np.allclose(decimate(spline_coefficients(img), (20, 25), 1.5), ref, atol=1e-12))
    True
    """
    c = np.asarray(coefficients, dtype=float)
    (ny, nx), (ky, kx) = c.shape, (int(shape[0]), int(shape[1]))
    sigma = float(sigma)
    t = np.empty((ky, nx))
    op, blocks = _operator(ny, ky, sigma)
    for b0, b1, lo, hi in blocks:  # along y
        np.matmul(op[b0:b1, lo:hi], c[lo:hi], out=t[b0:b1])
    out = np.empty((ky, kx))
    op, blocks = _operator(nx, kx, sigma)
    for b0, b1, lo, hi in blocks:  # along x
        np.matmul(t[:, lo:hi], op[b0:b1, lo:hi].T, out=out[:, b0:b1])
    return out


@lru_cache(maxsize=16)
def _operator(n: int, k: int, sigma: float) -> tuple[NDArray, tuple[tuple[int, int, int, int]]]:
    """K (k, n) of :func:`decimate` on spline coefficients, and its row blocks.

    Row i: the cubic B-spline weights at ``p = i (n − 1) / (k − 1)`` (taps
    ⌊p⌋ − 1 … ⌊p⌋ + 2) convolved with the normalised Gaussian of
    ``scipy.ndimage.gaussian_filter1d`` (radius ⌊4σ + ½⌋), indices folded
    by the mirror extension (period 2 (n − 1)). Blocks ``(b0, b1, lo, hi)``:
    rows ``b0 … b1 − 1`` are zero outside the columns ``lo … hi − 1``.
    """
    factor = (n - 1) / (k - 1) if k > 1 else 0.0
    p = np.arange(k) * factor
    p = np.where(p > n - 1, 2.0 * (n - 1) - p, p)  # rounding past the last pixel: mirror
    f = np.floor(p)
    w, _ = _cubic_weights(p - f, slopes=False)
    w = np.stack(w, axis=1)  # (k, 4)
    if sigma > 0.0:
        r = int(_TRUNCATE * sigma + 0.5)
        g = np.exp(-0.5 / (sigma * sigma) * np.arange(-r, r + 1.0) ** 2)
        g /= g.sum()
    else:
        r, g = 0, np.ones(1)
    cols = f.astype(np.intp)[:, None, None] + np.arange(-1, 3)[:, None] + np.arange(-r, r + 1)
    period = 2 * (n - 1)
    cols = np.abs(cols) % period if period else np.zeros_like(cols)
    cols = np.where(cols > n - 1, period - cols, cols)
    op = np.zeros((k, n))
    rows = np.broadcast_to(np.arange(k)[:, None, None], cols.shape)
    np.add.at(op, (rows, cols), w[:, :, None] * g)
    nz = op != 0.0
    first = np.where(nz.any(axis=1), nz.argmax(axis=1), n)
    last = np.where(nz.any(axis=1), n - nz[:, ::-1].argmax(axis=1), 0)
    blocks = []
    for b0 in range(0, k, _BLOCK):
        b1 = min(b0 + _BLOCK, k)
        lo, hi = int(first[b0:b1].min()), int(last[b0:b1].max())
        blocks.append((b0, b1, min(lo, hi), max(lo, hi)))
    op.setflags(write=False)
    return op, tuple(blocks)


def level_shape(shape: tuple[int, int], s: float) -> tuple[int, int]:
    """The image shape of a pyramid level of scale factor ``s`` (≥ 2 px per side).

    Parameters
    ----------
    shape : (ny, nx)
        Full-resolution shape [px].
    s : float
        Full-resolution pixels per level pixel.

    Returns
    -------
    (ny', nx')
        ``round((n − 1) / s) + 1`` per axis.

    Examples
    --------
    >>> level_shape((650, 650), 8.0), level_shape((650, 650), 1.0)
    ((82, 82), (650, 650))
    """
    return tuple(max(2, int(round((n - 1) / s)) + 1) for n in shape)
