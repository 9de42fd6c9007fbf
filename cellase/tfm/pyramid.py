"""The image side of the registration (:mod:`cellase.tfm.registration`).

:class:`CubicImage` is the cubic B-spline interpolant of an image with exact
first derivatives (the deformed image D of the similarity term);
:func:`resample` and :func:`level_shape` build the Gaussian pyramid of the
coarse-to-fine levels (the registration module docstring, "Coarse to fine").
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

__all__ = ["CubicImage", "level_shape", "resample"]

_PAD = 3  # padding of the image interpolant's coefficients
_CHUNK = 16384  # points per block of the interpolant (cache-sized gathers)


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

    Examples
    --------
    >>> img = np.random.default_rng(0).random((6, 7))
    >>> v, dx, dy = CubicImage(img)(np.array([3.0, 3.5]), np.array([2.0, 2.0]))
    >>> bool(abs(v[0] - img[2, 3]) < 1e-12), v.shape, dx.shape   # interpolates the pixels
    (True, (2,), (2,))
    """

    def __init__(self, image: NDArray) -> None:
        c = ndimage.spline_filter(np.asarray(image, dtype=float), order=3, mode="mirror")
        self.coef = np.pad(c, _PAD, mode="reflect")
        self.width = self.coef.shape[1]
        self.flat = self.coef.ravel()
        self.shape = image.shape

    def __call__(
        self, x: NDArray, y: NDArray, derivatives: bool = True
    ) -> tuple[NDArray, NDArray | None, NDArray | None]:
        """Values (and ∂/∂x, ∂/∂y) at flat arrays of points.

        Points outside the image are evaluated on the mirror-symmetric
        extension (the same C² spline: its coefficients are symmetric), by
        reflecting them back inside; beyond one reflection they are clamped.
        """
        ny, nx = self.shape
        x, sx = _reflect(x, nx)
        y, sy = _reflect(y, ny)
        n = x.size
        val = np.empty(n)
        dx = np.empty(n) if derivatives else None
        dy = np.empty(n) if derivatives else None
        flat, width = self.flat, self.width
        for s in range(0, n, _CHUNK):
            xs, ys = x[s : s + _CHUNK], y[s : s + _CHUNK]
            fx, fy = np.floor(xs), np.floor(ys)
            tx, ty = xs - fx, ys - fy
            base = (fy.astype(np.intp) + (_PAD - 1)) * width + fx.astype(np.intp) + (_PAD - 1)
            wx, wy = _cubic_pieces(tx), _cubic_pieces(ty)
            dwx, dwy = (_cubic_slopes(tx), _cubic_slopes(ty)) if derivatives else (None, None)
            v = gx = gy = 0.0
            for a in range(4):  # row iy - 1 + a: contract along x, then accumulate along y
                row = base + a * width
                r = [flat.take(row), flat.take(row + 1), flat.take(row + 2), flat.take(row + 3)]
                sa = wx[0] * r[0] + wx[1] * r[1] + wx[2] * r[2] + wx[3] * r[3]
                v = v + wy[a] * sa
                if derivatives:
                    da = dwx[0] * r[0] + dwx[1] * r[1] + dwx[2] * r[2] + dwx[3] * r[3]
                    gx = gx + wy[a] * da
                    gy = gy + dwy[a] * sa
            val[s : s + _CHUNK] = v
            if derivatives:
                dx[s : s + _CHUNK] = gx
                dy[s : s + _CHUNK] = gy
        if derivatives:
            dx *= sx
            dy *= sy
        return val, dx, dy


def _cubic_pieces(t: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """β³(t + 1), β³(t), β³(t − 1), β³(t − 2) for t ∈ [0, 1)."""
    t2 = t * t
    t3 = t2 * t
    omt = 1.0 - t
    return (
        omt * omt * omt / 6.0,
        0.5 * t3 - t2 + 2.0 / 3.0,
        (-3.0 * t3 + 3.0 * t2 + 3.0 * t + 1.0) / 6.0,
        t3 / 6.0,
    )


def _cubic_slopes(t: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """d/dt of :func:`_cubic_pieces`."""
    t2 = t * t
    omt = 1.0 - t
    return -0.5 * omt * omt, 1.5 * t2 - 2.0 * t, -1.5 * t2 + t + 0.5, 0.5 * t2


def _reflect(t: NDArray, n: int) -> tuple[NDArray, NDArray]:
    """Coordinates mirrored into [0, n − 1] and the sign of d(mirrored)/dt."""
    t = np.asarray(t, dtype=float)
    sign = np.ones_like(t)
    lo, hi = t < 0.0, t > n - 1
    if lo.any() or hi.any():
        t = t.copy()
        t[lo] = -t[lo]
        t[hi] = 2.0 * (n - 1) - t[hi]
        sign[lo | hi] = -1.0
        np.clip(t, 0.0, n - 1.0, out=t)
    return t, sign


# -- the Gaussian pyramid ------------------------------------------------------------------


def resample(image: NDArray, shape: tuple[int, int], sigma: float, order: int = 3) -> NDArray:
    """One pyramid image: Gaussian smoothing, then resampling onto ``shape``.

    The first and last pixel centres of the result sit on those of
    ``image`` (per-axis factor ``(n − 1) / (n_s − 1)``), so B-spline grids
    over the two share their domain (registration module docstring, "Coarse
    to fine").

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
    if tuple(shape) == image.shape:
        return image
    smooth = ndimage.gaussian_filter(image, sigma, mode="mirror") if sigma > 0 else image
    factors = [(n - 1) / (k - 1) for n, k in zip(image.shape, shape, strict=True)]
    return ndimage.affine_transform(
        smooth, factors, output_shape=tuple(shape), order=order, mode="mirror"
    )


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
