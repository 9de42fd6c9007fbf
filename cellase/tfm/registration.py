r"""Elastic cubic B-spline image registration (SPEC §7), in the manner of bUnwarpJ.

:func:`register` finds the displacement u (pixels, reference frame) with

.. math::  D(x + u(x)) \approx R(x),

i.e. a reference pixel x has moved to ``x + u(x)`` in the deformed image D.
u lives on the cubic B-spline basis of :class:`~cellase.tfm.bspline.BSplineGrid`
(final grid 8 × 8 intervals = 11 × 11 control points, like the lab's
bUnwarpJ "very fine" setting).

Objective
---------
At each pyramid level (below), with both images divided by the standard
deviation of that level's reference image,

.. math::  E(u) = \underbrace{\frac{\sum_x ω(x + u(x))\,\big(D(x+u(x)) - R(x)\big)^2}
           {\sum_x ω(x + u(x))}}_{E_{img}}
           + w_{div}\int_\Omega |\nabla(\nabla\cdot u)|^2
           + w_{curl}\int_\Omega |\nabla(\nabla\times u)|^2
           + w_{c} E_{cons} + w_b \int_\Omega |\nabla^2 u|^2 ,

sums over the pixels of ``mask`` (default all).

* **Similarity** — the mean of squared differences over the pixels whose
  warped position lies inside the image: ω is 1 inside, 0 outside, and falls
  from 1 to 0 by a C¹ smoothstep over the last :data:`BORDER_BAND` = 2 px
  before the border, so E_img is differentiable while pixels cross the
  border (a hard in/out set makes LM cycle between pixel sets). D is a cubic
  B-spline interpolant (``scipy.ndimage.spline_filter``, mirror boundary)
  evaluated, with its exact first derivatives, by a vectorised 4 × 4
  gather; the gradient is exact — including the ∂ω terms —, on the pixel
  grid ``∂E_img/∂C_i = B_yᵀ A_i B_x / Σω`` with the per-pixel
  ``A_i = 2ω r ∂_iD + ∂_iω (r² − E_img)`` (:func:`similarity`, checked
  against finite differences in the tests).
* **Regularisation** — the vector-spline functional of Sorzano et al.
  (IEEE TBME 52, 652 (2005), the one in bUnwarpJ): the squared gradients of
  divergence and curl, ``∇(∇·u) = (u_x,xx + u_y,xy, u_x,xy + u_y,yy)``,
  ``∇(∇×u) = (u_y,xx − u_x,xy, u_y,xy − u_x,yy)``, integrated over the image
  Ω = [0, nx − 1] × [0, ny − 1] with u and x in full-resolution pixels (the
  integral is dimensionless, independent of the pixel size). It is an exact
  quadratic form ``cᵀQc`` on the coefficients (:func:`regularization_matrix`,
  built from 1-D Gram matrices of B-spline derivatives). It does **not**
  penalise affine fields: a large ``divergence_weight`` makes the divergence
  uniform, not zero — the equibiaxial pre-stretch of the TFM images is
  untouched. E_img at convergence is ~10⁻², while the benchmark's 2.6 px
  field (wavelengths ~1/3 of 650 px) has ∫|∇div|² ≈ 1.8 and
  ∫|∇curl|² ≈ 1.1, so weights ≳ 10⁻³ start to matter (w_div = w_curl =
  100 multiplies its error by 6.5). Default 0 (as bUnwarpJ).
* **Inverse consistency** (``consistency_weight`` w_c > 0) — as bUnwarpJ, the
  backward transform v (``R(y + v(y)) ≈ D(y)``) is registered at the same
  time (its own E_img, same regularisation) with
  ``E_cons = ⟨|u(x) + v(x + u(x))|²⟩ + ⟨|v(y) + u(y + v(y))|²⟩`` [full px²],
  i.e. ‖x − g(f(x))‖² for f = x + u, g = y + v, both ways: ω-weighted means
  over a regular grid of 4 samples per knot interval (at least 17 × 17).
  The backward result is :attr:`RegistrationResult.inverse`. The inverse of
  a field in the 11 × 11 span is not in the span (its second-order part
  (∇u)u has twice the frequencies), so consistency costs accuracy: for a
  2.5 px field on 320 × 320 px, w_c = 1 makes forward and backward
  consistent to 0.06 px instead of the 0.08 px of two independent
  registrations, but the RMS error rises by 5–15 % (benchmark: 1.01 →
  1.05–1.12 and 0.96 → 1.10 × the projection's error; w_c = 10: 1.7–2×),
  at 2–3× the time. Default 0 (forward only).
* **Bending** ``w_b ∫|∇²u|² = w_b Σ_i ∫ u_i,xx² + 2u_i,xy² + u_i,yy²``
  (:func:`bending_matrix`), not a user option: ``w_b =``
  :data:`COARSE_BENDING` = 0.1 on the coarse levels (strong: the coarse
  levels only need the large-scale part), where a 1–4-interval
  fit of a field it cannot represent overshoots in the image corners (the
  least-squares projection of a 3 px field onto 4 intervals reaches 9 px
  there) and the next level then spends ~20 iterations pulling it back;
  :data:`FINAL_BENDING` = 10⁻⁶ on the last level, a null-space stabiliser
  for control points whose support has no data (corner points when the
  corners map out of the image, e.g. under a stretch: H then has
  eigenvalues 10⁻⁹ × the largest and LM crawls: 30 iterations instead of
  7 on a stretched 192 × 192 px pair). Affine fields cost nothing, and the
  benchmark errors are the same or better with them (without the coarse
  bending: 0.2311 instead of 0.2296 px, at 2–3× the time).

Optimiser
---------
Levenberg–Marquardt on the Gauss–Newton Hessian (default ``method="lm"``).
JᵀJ of the image term (242 × 242 for 11 × 11 × 2) is assembled from the
three weight images ω ∂_iD ∂_jD in stages — Σ over x with the products
``B_x[:, b] B_x[:, d]``, then Σ over y — without forming J
(:meth:`BSplineGrid.normal_matrix`); the consistency term's Jacobian is a
small sparse matrix. Damping ``λ (diag H + 10⁻⁹ mean diag H)`` with
Nielsen's update, a step is accepted if it lowers E. A level stops when an
accepted step changes u by at most ``tol`` pixels of that level on the
pixels that see the image (ω = 1), or lowers E by less than
:data:`FTOL` = 10⁻⁶ relative, or after ``max_iter`` iterations. One LM
iteration at 650 × 650 px costs 0.1–0.2 s (the interpolation at 422 000 points
dominates), and a level needs 2–8. ``method="lbfgs"`` runs scipy's
L-BFGS-B on the same objective and exact gradient instead: after 200
iterations per level it is not converged yet, though close to the same
error, and ~15–20× slower on the benchmark, so LM is the default
(``benchmarks/registration.py``).

Coarse to fine
--------------
Levels 1 → 2 → 4 → 8 intervals by default (doubling up to ``intervals``);
coefficients carry over exactly by :meth:`BSplineGrid.refine` (or by a
least-squares projection for a non-doubling step). Each level registers
images of a Gaussian pyramid: scale factor ``s = (final intervals) / (level
intervals)`` (so every level has the same number of pixels per knot
interval, ~80 at 650 px), capped so the level image keeps ≥ 48 px per side,
σ = ``s / 2`` full-resolution pixels of Gaussian smoothing before
resampling (none at ``s = 1``), and resampling at exactly the positions that
map the first and last pixel centres onto those of the full image (per-axis
factor ``(n − 1) / (n_s − 1)``), so the spline domains coincide and
coefficients only change units. The final level uses the full-resolution
images. The pyramid matters for large displacements: a 5 % stretch (16 px
at the corners of 650 px) is far outside the capture range of 9 px spots,
and a single 8-interval level fails on it (benchmark), while 1 → 8 with the
pyramid recovers it to 0.01 px. ``scales=[16, 8, 4, 2]`` registers the
last level on half-resolution images: 2.5× faster and within 0.007 px RMS
of the full-resolution result for the 9 px spots (benchmark; the spots'
spectrum is negligible beyond the halved Nyquist frequency), but not a
safe default for smaller spots.

Examples
--------
>>> import numpy as np
>>> from cellase.tfm.images import render_spots
>>> from cellase.tfm.registration import register
>>> rng = np.random.default_rng(0)
>>> pts = rng.uniform(-20, 180, size=(500, 2))               # markers beyond the image
>>> ref = render_spots(pts, (160, 160))
>>> c = np.array([79.5, 79.5])
>>> dfm = render_spots(c + 1.03 * (pts - c), (160, 160))       # 3 % equibiaxial stretch
>>> res = register(ref, dfm, intervals=2)
>>> res
RegistrationResult(2 × 2 intervals, 5 × 5 control points, 2 levels, converged)
>>> g = res.gradient[:, :, 20:-20, 20:-20].mean(axis=(2, 3))
>>> bool(np.abs(g - 0.03 * np.eye(2)).max() < 1e-3)
True
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

from ..checks import check_positive
from ..errors import ParameterError
from .bspline import BSplineGrid, _as_intervals

__all__ = [
    "LevelInfo",
    "RegistrationResult",
    "bending_matrix",
    "register",
    "regularization_matrix",
    "similarity",
    "METHODS",
]

#: Optimisers of :func:`register`.
METHODS = ("lm", "lbfgs")
#: Pyramid levels keep at least this many pixels along the shorter image side.
MIN_LEVEL_PIXELS = 48
#: Gaussian smoothing before decimation by s: σ = PYRAMID_SIGMA · s full-resolution px.
PYRAMID_SIGMA = 0.5
#: Width [level px] of the band inside the border over which a pixel's weight in the
#: similarity falls smoothly to 0 as its warped position approaches the border.
BORDER_BAND = 2.0
#: A level also stops when a step lowers the objective by less than this fraction.
FTOL = 1e-6
#: Thin-plate bending weight on the coarse levels (not the last).
COARSE_BENDING = 0.1
#: Thin-plate bending weight on the last level: a null-space stabiliser.
FINAL_BENDING = 1e-6
#: Consistency samples per knot interval (and the minimum count per axis).
CONSISTENCY_SAMPLES = (4, 17)

_PAD = 3  # padding of the image interpolant's coefficients
_CHUNK = 16384  # points per block of the interpolant (cache-sized gathers)


# -- image interpolant ---------------------------------------------------------------------


class _CubicImage:
    """Cubic B-spline interpolant of an image with exact first derivatives.

    Coefficients by ``scipy.ndimage.spline_filter`` (mirror boundary),
    padded by their mirror extension, so any point inside
    ``[0, nx − 1] × [0, ny − 1]`` reads only stored coefficients.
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


# -- checks --------------------------------------------------------------------------------


def _image(a: ArrayLike, name: str) -> NDArray[np.float64]:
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


def _weight(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be a number ≥ 0, got {value!r}") from None
    if not math.isfinite(v) or v < 0.0:
        raise ParameterError(f"{name} = {value!r}; expected a finite weight ≥ 0")
    return v


def _levels(levels, final: tuple[int, int]) -> list[tuple[int, int]]:
    if levels is None:
        k = int(math.floor(math.log2(max(final))))
        out = []
        for j in range(k, -1, -1):
            lev = tuple(max(1, -(-n // 2**j)) for n in final)
            if not out or lev != out[-1]:
                out.append(lev)
        return out
    if isinstance(levels, int | np.integer):
        levels = [levels]
    try:
        out = [_as_intervals(lev) for lev in levels]
    except TypeError:
        raise ParameterError(f"levels = {levels!r}; expected a sequence of intervals") from None
    if not out:
        raise ParameterError("levels is empty; expected at least the final intervals")
    if out[-1] != final:
        raise ParameterError(f"levels = {levels!r} must end with intervals = {final}")
    for a, b in zip(out, out[1:], strict=False):
        if b[0] < a[0] or b[1] < a[1] or a == b:
            raise ParameterError(f"levels = {levels!r}; expected increasing intervals")
    return out


def _default_scale(shape: tuple[int, int], level: tuple[int, int], final: tuple[int, int]):
    s = max(f / lv for f, lv in zip(final, level, strict=True))
    cap = (min(shape) - 1) / (MIN_LEVEL_PIXELS - 1)
    return max(1.0, min(s, cap))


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
    wd = _weight(divergence_weight, "divergence_weight")
    wc = _weight(curl_weight, "curl_weight")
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


# -- one level -----------------------------------------------------------------------------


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


def _point_weights(x: NDArray, y: NDArray, shape: tuple[int, int]):
    """ω(x, y) = ω_x ω_y and its gradient (∂ω/∂x, ∂ω/∂y)."""
    wx, dwx = _border_weight(x, shape[1])
    wy, dwy = _border_weight(y, shape[0])
    return wx * wy, dwx * wy, wx * dwy


class _ImageTerm:
    """E_img of one direction at one pyramid level (grid in level pixels).

    The weighted mean ``Σ ω r² / Σ ω`` over the mask pixels, ω = the border
    weight of the warped position (:func:`_border_weight`): the mean over the
    pixels mapped inside the image, made differentiable at the border.
    """

    def __init__(self, fixed: NDArray, moving: NDArray, mask: NDArray | None, grid: BSplineGrid):
        self.grid = grid
        self.moving = _CubicImage(moving)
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
        w, dwx, dwy = _point_weights(xi, yi, (ny, nx))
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


class _Consistency:
    """w · (weighted mean of |a(x) + b(x + a(x))|² [full px²]) on sample points x.

    a, b on one level grid; the weight is the border weight ω of x + a(x), as
    for E_img, so only samples mapped inside the image count.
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
        om, domx, domy = _point_weights(qv[:, 0], qv[:, 1], (ny, nx))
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


class _Level:
    """The objective of one pyramid level: image term(s), regularisation, consistency."""

    def __init__(
        self,
        images: tuple[NDArray, NDArray],
        mask: NDArray | None,
        grid: BSplineGrid,
        full_grid: BSplineGrid,
        scale: tuple[float, float],
        weights: tuple[float, float, float],
        bending: float = 0.0,
    ) -> None:
        wc, wd, wr = weights
        ref, dfm = images
        self.grid = grid
        self.m = grid.size[0] * grid.size[1]
        self.bidirectional = wc > 0.0
        self.terms = [_ImageTerm(ref, dfm, mask, grid)]
        self.cons = None
        if self.bidirectional:
            self.terms.append(_ImageTerm(dfm, ref, mask, grid))
            self.cons = _Consistency(grid, scale, wc)
        sdiag = np.repeat([scale[1], scale[0]], self.m)  # level px → full px per component
        q = regularization_matrix(full_grid, wd, wr) if (wd or wr) else None
        if bending > 0.0:
            qb = bending * bending_matrix(full_grid)
            q = qb if q is None else q + qb
        self.reg = None if q is None else sdiag[:, None] * q * sdiag[None, :]
        self.size = 2 * self.m * len(self.terms)

    def split(self, z: NDArray) -> list[NDArray]:
        n = 2 * self.m
        return [z[k * n : (k + 1) * n] for k in range(len(self.terms))]

    def field_change(self, step: NDArray, states) -> float:
        """max |Δu| [level px] of a coefficient step over the pixels that see the image.

        (Pixels mapped outside the image do not constrain the field there;
        the weakly determined corner control points may still drift.)
        """
        by, bx = self.grid.matrix(0), self.grid.matrix(1)
        out = 0.0
        for term, c, st in zip(self.terms, self.split(step), states, strict=False):
            du = by @ c.reshape(self.grid.coef_shape) @ bx.T
            where = st[0][st[4] >= 1.0]  # fully weighted pixels
            if where.size:
                where = where if term.idx is None else term.idx[where]
                out = max(out, float(np.abs(du.reshape(2, -1)[:, where]).max()))
        return out

    def _pairs(self, z: NDArray):
        u, v = self.split(z)
        return ((u, v, 0, 2 * self.m), (v, u, 2 * self.m, 0))

    def value(self, z: NDArray, derivatives: bool = True):
        """(E, image similarities, states); E = inf if an image term has no pixel left."""
        f, sims, states = 0.0, [], []
        for term, c in zip(self.terms, self.split(z), strict=True):
            fi, st = term.value(c.reshape(self.grid.coef_shape), derivatives)
            f += fi
            sims.append(fi)
            states.append(st)
        if not math.isfinite(f):
            return math.inf, sims, None
        if self.reg is not None:
            f += sum(float(c @ self.reg @ c) for c in self.split(z))
        if self.bidirectional:
            for a, b, _, _ in self._pairs(z):
                fc, st = self.cons.value(a, b)
                f += fc
                states.append(st)
        return f, sims, states

    def derivatives(self, z: NDArray, states, hessian: bool = True):
        """Exact gradient (size,) and Gauss–Newton Hessian of E at z."""
        n = 2 * self.m
        g = np.zeros(self.size)
        h = np.zeros((self.size, self.size)) if hessian else None
        k = len(self.terms)
        for i, term in enumerate(self.terms):
            gi, hi = term.derivatives(states[i], hessian)
            sl = slice(i * n, (i + 1) * n)
            g[sl] += gi
            if self.reg is not None:
                g[sl] += 2.0 * self.reg @ z[sl]
            if hessian:
                h[sl, sl] += hi if self.reg is None else hi + 2.0 * self.reg
        if self.bidirectional:
            for (_, _, oa, ob), st in zip(self._pairs(z), states[k:], strict=True):
                gc, hc = self.cons.derivatives(st, oa, ob, self.size)
                g += gc
                if hessian:
                    h += hc
        return g, h


# -- optimisers ----------------------------------------------------------------------------


def _start(level: _Level, z: NDArray):
    f, sims, states = level.value(z)
    if states is None:
        raise ParameterError("no pixel of the reference maps inside the deformed image")
    return f, sims, states


def _solve_lm(level: _Level, z: NDArray, tol: float, max_iter: int):
    """Levenberg–Marquardt; returns (z, iterations, converged, E, similarities)."""
    f, sims, states = _start(level, z)
    g, h = level.derivatives(z, states)
    lam, nu = 1e-3, 2.0
    it = 0
    while it < max_iter:
        it += 1
        d = np.diag(h)
        damp = d + 1e-9 * max(float(d.mean()), 1e-300)
        while True:
            if lam > 1e12:
                return z, it, True, f, sims  # no descent direction left: stationary
            try:
                cf = scipy.linalg.cho_factor(h + lam * np.diag(damp), check_finite=False)
            except (np.linalg.LinAlgError, scipy.linalg.LinAlgError):
                lam, nu = lam * nu, nu * 2.0
                continue
            step = -scipy.linalg.cho_solve(cf, g, check_finite=False)
            f_new, sims_new, states_new = level.value(z + step)
            if f_new < f:
                pred = -(g @ step + 0.5 * step @ h @ step)
                rho = (f - f_new) / pred if pred > 0 else 0.0
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                break
            lam, nu = lam * nu, nu * 2.0
        stalled = f - f_new <= FTOL * f
        z, f, sims, states = z + step, f_new, sims_new, states_new
        if stalled or level.field_change(step, states) <= tol:
            return z, it, True, f, sims
        g, h = level.derivatives(z, states)
    return z, it, False, f, sims


def _solve_lbfgs(level: _Level, z: NDArray, tol: float, max_iter: int):
    """scipy's L-BFGS-B on the same objective and exact gradient."""
    from scipy.optimize import minimize

    _start(level, z)

    def fun(x):
        f, _, states = level.value(x)
        if states is None:
            return 1e300, np.zeros_like(x)
        return f, level.derivatives(x, states, hessian=False)[0]

    res = minimize(
        fun, z, jac=True, method="L-BFGS-B",
        options=dict(maxiter=max_iter, ftol=1e-12, gtol=1e-10, maxcor=20),
    )  # fmt: skip
    f, sims, _ = level.value(res.x, derivatives=False)
    return res.x, int(res.nit), int(res.nit) < max_iter, f, sims


# -- pyramid -------------------------------------------------------------------------------


def _resample(image: NDArray, shape: tuple[int, int], sigma: float, order: int = 3) -> NDArray:
    if tuple(shape) == image.shape:
        return image
    smooth = ndimage.gaussian_filter(image, sigma, mode="mirror") if sigma > 0 else image
    factors = [(n - 1) / (k - 1) for n, k in zip(image.shape, shape, strict=True)]
    return ndimage.affine_transform(
        smooth, factors, output_shape=tuple(shape), order=order, mode="mirror"
    )


def _level_shape(shape: tuple[int, int], s: float) -> tuple[int, int]:
    return tuple(max(2, int(round((n - 1) / s)) + 1) for n in shape)


def _transfer(c: NDArray, src: BSplineGrid, dst: BSplineGrid) -> NDArray:
    """Coefficients of the same field on another grid (exact when refining by 2^k)."""
    if src == dst:
        return c
    out = c
    mats = []
    for axis in (0, 1):
        a, b = src.intervals[axis], dst.intervals[axis]
        r = b // a if b % a == 0 else 0
        if r < 1 or r & (r - 1):
            mats = None
            break
        m = np.eye(a + 3)
        n = a
        while n < b:
            m = BSplineGrid._refine_matrix(n) @ m
            n *= 2
        mats.append(m)
    if mats is not None:
        return mats[0] @ out @ mats[1].T
    return dst.project(src.evaluate(c))


# -- result --------------------------------------------------------------------------------


@dataclass
class LevelInfo:
    """One coarse-to-fine level of :func:`register`.

    Attributes
    ----------
    intervals : (n_y, n_x)
        B-spline intervals of the level.
    scale : (s_y, s_x)
        Pyramid scale factor: full-resolution pixels per level pixel.
    shape : (ny, nx)
        Level image shape [px].
    iterations : int
        Optimiser iterations.
    similarity : float
        Final E_img (mean squared difference of the level's normalised
        intensities) of the forward transform.
    objective : float
        Final total objective.
    wall_time : float
        Seconds spent on the level (pyramid images included).
    converged : bool
    """

    intervals: tuple[int, int]
    scale: tuple[float, float]
    shape: tuple[int, int]
    iterations: int
    similarity: float
    objective: float
    wall_time: float
    converged: bool


@dataclass
class RegistrationResult:
    """The outcome of :func:`register`.

    Attributes
    ----------
    grid : BSplineGrid
        The final grid over the full-resolution image.
    coefficients : ndarray, shape ``grid.coef_shape``
        Control-point displacements [px] (component 0 = u_x, 1 = u_y).
    inverse : RegistrationResult or None
        The backward transform v (``reference(y + v(y)) ≈ deformed(y)``, in
        the deformed frame) when registered with ``consistency_weight > 0``.
    history : list of LevelInfo
        Per coarse-to-fine level.
    wall_time : float
        Seconds for the whole registration.
    converged : bool
        Whether every level met ``tol`` within ``max_iter`` iterations.
    similarity : float
        Final E_img of the last level.
    """

    grid: BSplineGrid
    coefficients: NDArray[np.float64] = field(repr=False)
    inverse: RegistrationResult | None = field(default=None, repr=False)
    history: list[LevelInfo] = field(default_factory=list, repr=False)
    wall_time: float = 0.0
    converged: bool = True
    similarity: float = math.nan

    def __repr__(self) -> str:
        (ny, nx), (my, mx) = self.grid.intervals, self.grid.size
        state = "converged" if self.converged else "not converged"
        inv = ", with inverse" if self.inverse is not None else ""
        return (
            f"RegistrationResult({ny} × {nx} intervals, {my} × {mx} control points, "
            f"{len(self.history)} levels, {state}{inv})"
        )

    @property
    def displacement(self) -> NDArray[np.float64]:
        """u on the pixel grid, ``(2, ny, nx)`` [px]."""
        return self.grid.evaluate(self.coefficients)

    @property
    def gradient(self) -> NDArray[np.float64]:
        """Analytic ∇u on the pixel grid, ``(2, 2, ny, nx)``, ``[i, j] = ∂u_i/∂x_j``."""
        return self.grid.gradient(self.coefficients)

    @property
    def area_strain(self) -> NDArray[np.float64]:
        """``det(I + ∇u) − 1`` on the pixel grid, ``(ny, nx)``."""
        g = self.gradient
        return (1.0 + g[0, 0]) * (1.0 + g[1, 1]) - g[0, 1] * g[1, 0] - 1.0

    def warp(self, deformed: ArrayLike) -> NDArray[np.float64]:
        """The deformed image pulled back onto the reference grid, ``D(x + u(x))``.

        Cubic B-spline interpolation; pixels mapped outside the image are NaN.
        """
        img = _image(deformed, "deformed")
        if img.shape != self.grid.shape:
            raise ParameterError(f"image has shape {img.shape}; expected {self.grid.shape}")
        ny, nx = img.shape
        u = self.displacement
        x = np.arange(nx) + u[0]
        y = np.arange(ny)[:, None] + u[1]
        inside = (x >= 0) & (x <= nx - 1) & (y >= 0) & (y <= ny - 1)
        out = np.full(img.shape, np.nan)
        out[inside] = _CubicImage(img)(x[inside], y[inside], derivatives=False)[0]
        return out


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
    outside), with raw intensities (:func:`register` divides them by the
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
    ref = _image(reference, "reference")
    dfm = _image(deformed, "deformed")
    if ref.shape != dfm.shape or grid.shape != ref.shape:
        raise ParameterError(
            f"shapes differ: reference {ref.shape}, deformed {dfm.shape}, grid {grid.shape}"
        )
    c = grid.check_coefficients(coefficients)
    msk = _mask(mask, ref.shape)
    term = _ImageTerm(ref, dfm, msk, grid)
    f, state = term.value(c)
    if state is None:
        return math.inf, np.zeros(grid.coef_shape)
    g, _ = term.derivatives(state, hessian=False)
    return f, g.reshape(grid.coef_shape)


def _mask(mask, shape) -> NDArray | None:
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


def _initial(initial, full: BSplineGrid) -> tuple[NDArray, NDArray | None]:
    """Initial full-resolution coefficients on ``full`` (and of the inverse, if any)."""
    if initial is None:
        return np.zeros(full.coef_shape), None
    if isinstance(initial, RegistrationResult):
        if initial.grid.shape != full.shape:
            raise ParameterError(
                f"initial result is for images of shape {initial.grid.shape}; "
                f"expected {full.shape}"
            )
        c = _transfer(initial.coefficients, initial.grid, full)
        inv = initial.inverse
        ci = None if inv is None else _transfer(inv.coefficients, inv.grid, full)
        return c, ci
    a = np.asarray(initial, dtype=float)
    if a.shape == full.coef_shape:
        return full.check_coefficients(a), None
    if a.shape == (2, *full.shape):
        if not np.all(np.isfinite(a)):
            raise ParameterError("initial displacement contains NaN or infinite values")
        return full.project(a), None
    raise ParameterError(
        f"initial has shape {a.shape}; expected a RegistrationResult, a displacement "
        f"{(2, *full.shape)} [px] or coefficients {full.coef_shape}"
    )


def register(
    reference: ArrayLike,
    deformed: ArrayLike,
    intervals: int | tuple[int, int] = 8,
    *,
    levels=None,
    scales=None,
    consistency_weight: float = 0.0,
    divergence_weight: float = 0.0,
    curl_weight: float = 0.0,
    mask: ArrayLike | None = None,
    tol: float = 0.05,
    max_iter: int = 30,
    initial=None,
    method: str = "lm",
) -> RegistrationResult:
    """Elastic cubic B-spline registration, coarse to fine (module docstring).

    Parameters
    ----------
    reference, deformed : (ny, nx) arrays
        Grey-scale images of the same shape (any intensity scale).
    intervals : int or (n_y, n_x)
        Final B-spline intervals (default 8: 11 × 11 control points).
    levels : sequence of int or (n_y, n_x), optional
        Intervals per coarse-to-fine level, increasing, ending with
        ``intervals`` (default 1, 2, 4, …, ``intervals``).
    scales : sequence of float, optional
        Pyramid scale factor (≥ 1, full-resolution px per level px) per
        level (default: module docstring; the last level is usually 1).
    consistency_weight : float
        w_c ≥ 0 [1/px²]; > 0 registers the backward transform too, with the
        inverse-consistency term (default 0: forward only — consistency
        costs accuracy, module docstring).
    divergence_weight, curl_weight : float
        w_div, w_curl ≥ 0 of the vector-spline regularisation (default 0).
    mask : (ny, nx) bool array, optional
        Pixels used in the similarity (of the reference; with consistency
        also of the deformed image for the backward term: a region of the
        field of view).
    tol : float
        Stop a level when a step changes u by at most this many pixels of
        the level on the pixels that see the image (default 0.05; the
        result is then within ~10⁻³ px of the fully converged one,
        benchmark).
    max_iter : int
        Iterations per level (default 30).
    initial : RegistrationResult, (2, ny, nx) array or coefficients, optional
        Starting transform, projected onto the first level's grid (so pass
        ``levels=[intervals]`` to start at the final grid from a result on it).
    method : {"lm", "lbfgs"}
        Optimiser (default Levenberg–Marquardt).

    Returns
    -------
    RegistrationResult

    Raises
    ------
    ParameterError
        Images of different shapes, not 2-D, with NaN, constant; intervals
        < 1 or more than pixels; negative or NaN weights; bad tol,
        max_iter, levels, scales, mask, initial or method.

    Examples
    --------
    >>> from cellase.tfm.images import render_spots
    >>> pts = np.random.default_rng(3).uniform(-10, 110, (250, 2))
    >>> ref = render_spots(pts, (100, 100))
    >>> dfm = render_spots(pts + [1.5, -0.5], (100, 100))        # uniform shift
    >>> res = register(ref, dfm, intervals=2)
    >>> res.displacement[:, 20:-20, 20:-20].mean(axis=(1, 2)).round(3).tolist()
    [1.5, -0.5]
    >>> register(ref, dfm[:50])
    Traceback (most recent call last):
    ...
    cellase.errors.ParameterError: images have different shapes: reference (100, 100), ...
    """
    t_start = time.perf_counter()
    ref = _image(reference, "reference")
    dfm = _image(deformed, "deformed")
    if ref.shape != dfm.shape:
        raise ParameterError(
            f"images have different shapes: reference {ref.shape}, deformed {dfm.shape}"
        )
    final = _as_intervals(intervals)
    for n, s, name in zip(final, ref.shape, ("n_y", "n_x"), strict=True):
        if n > s - 1:
            raise ParameterError(
                f"intervals {name} = {n} exceed the {s - 1} pixel spacings of the image"
            )
    lv = _levels(levels, final)
    if scales is None:
        sc = [_default_scale(ref.shape, lev, final) for lev in lv]
    else:
        try:
            sc = [float(s) for s in scales]
        except (TypeError, ValueError):
            raise ParameterError(f"scales = {scales!r}; expected numbers ≥ 1") from None
        if len(sc) != len(lv) or not all(math.isfinite(s) and s >= 1.0 for s in sc):
            raise ParameterError(
                f"scales = {scales!r}; expected {len(lv)} numbers ≥ 1 (one per level)"
            )
    wc = _weight(consistency_weight, "consistency_weight")
    wd = _weight(divergence_weight, "divergence_weight")
    wr = _weight(curl_weight, "curl_weight")
    tol_f = check_positive(tol, "tol", "px")
    if isinstance(max_iter, bool | np.bool_) or not isinstance(max_iter, int | np.integer):
        raise ParameterError(f"max_iter = {max_iter!r}; expected an integer ≥ 1")
    if max_iter < 1:
        raise ParameterError(f"max_iter = {max_iter!r}; expected an integer ≥ 1")
    if method not in METHODS:
        raise ParameterError(f"method = {method!r}; valid: {', '.join(METHODS)}")
    msk = _mask(mask, ref.shape)
    solve = _solve_lm if method == "lm" else _solve_lbfgs

    prev = BSplineGrid(ref.shape, lv[0])
    c_fwd, c_bwd = _initial(initial, prev)
    if c_bwd is None:
        c_bwd = np.zeros(prev.coef_shape)
    history: list[LevelInfo] = []
    converged_all = True
    sims = [math.nan]
    for lev, s in zip(lv, sc, strict=True):
        t0 = time.perf_counter()
        full = BSplineGrid(ref.shape, lev)
        c_fwd = _transfer(c_fwd, prev, full)
        c_bwd = _transfer(c_bwd, prev, full)
        prev = full
        shape = _level_shape(ref.shape, s)
        scale = tuple((n - 1) / (k - 1) for n, k in zip(ref.shape, shape, strict=True))
        sigma = PYRAMID_SIGMA * s if shape != ref.shape else 0.0
        r_s = _resample(ref, shape, sigma)
        d_s = _resample(dfm, shape, sigma)
        norm = float(r_s.std())
        if norm == 0.0:
            norm = float(ref.std())
        m_s = None
        if msk is not None:
            m_s = msk if shape == ref.shape else _resample(msk.astype(float), shape, 0, 1) > 0.5
            if not m_s.any():
                m_s = None
        grid = BSplineGrid(shape, lev)
        bend = COARSE_BENDING if lev != final else FINAL_BENDING
        level = _Level((r_s / norm, d_s / norm), m_s, grid, full, scale, (wc, wd, wr), bend)
        to_level = np.array([1.0 / scale[1], 1.0 / scale[0]])[:, None, None]
        parts = [(c_fwd * to_level).ravel()]
        if level.bidirectional:
            parts.append((c_bwd * to_level).ravel())
        z, its, conv, f_final, sims = solve(level, np.concatenate(parts), tol_f, int(max_iter))
        zs = level.split(z)
        c_fwd = zs[0].reshape(grid.coef_shape) / to_level
        if level.bidirectional:
            c_bwd = zs[1].reshape(grid.coef_shape) / to_level
        converged_all &= conv
        history.append(
            LevelInfo(
                intervals=lev,
                scale=scale,
                shape=shape,
                iterations=its,
                similarity=float(sims[0]),
                objective=float(f_final),
                wall_time=time.perf_counter() - t0,
                converged=bool(conv),
            )
        )
    wall = time.perf_counter() - t_start
    inverse = None
    if wc > 0.0:
        inverse = RegistrationResult(
            prev, c_bwd, None, history, wall, converged_all, float(sims[-1])
        )
    return RegistrationResult(prev, c_fwd, inverse, history, wall, converged_all, float(sims[0]))
