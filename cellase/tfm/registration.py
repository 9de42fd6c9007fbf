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
  against finite differences in the tests). :func:`register` evaluates
  the interpolants in single precision (:data:`INTERPOLANT_DTYPE`; the
  gather is ~30 % faster): values and derivatives to ~10⁻⁷ relative, the
  registered field within ~10⁻⁷ px of double precision (4·10⁻⁸ px RMS on
  the test fields); :func:`similarity` stays in double.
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
three weight images ω ∂_iD ∂_jD in stages — Σ over x, then Σ over y, each
banded: the pixels of one knot interval see only its 4 × 4 basis
products — without forming J (:meth:`BSplineGrid.normal_matrix`); the
consistency term's Jacobian is a small sparse matrix. Damping
``λ (diag H + 10⁻⁹ mean diag H)`` with Nielsen's update, a step is
accepted if it lowers E. A level stops when an accepted step changes u by
at most ``tol`` pixels of that level on the pixels that see the image
(ω = 1), or lowers E by less than :data:`FTOL` = 10⁻⁶ relative, or after
``max_iter`` iterations; a trial point whose step already meets ``tol``
is evaluated without the image derivatives (the level ends there if it is
accepted; :func:`~cellase.tfm.levels.solve_lm`). Every pixel of the mask
is evaluated, ω and ∂ω only where the warped position is within
:data:`BORDER_BAND` of the border (elsewhere ω = 1). One LM iteration at
650 × 650 px costs ~0.05 s on one core (the interpolation at 422 000
points is about three quarters of it), and a level needs 1–5 (up to ~10
on small or stretched images). ``method="lbfgs"`` runs scipy's L-BFGS-B
on the same objective and exact gradient instead: after 200 iterations
per level it is not converged yet, though close to the same error, and
~25–50× slower on the benchmark, so LM is the default
(``benchmarks/registration.py``).

Coarse to fine
--------------
Levels 1 → 2 → 4 → 8 intervals by default (doubling up to ``intervals``);
coefficients carry over exactly by :meth:`BSplineGrid.refine` (or by a
least-squares projection for a non-doubling step). Each level registers
images of a Gaussian pyramid of scale factor s (full-resolution pixels per
level pixel), capped so the level image keeps ≥ 48 px per side, σ =
``s / 2`` full-resolution pixels of Gaussian smoothing before resampling
(none at ``s = 1``), and resampling at exactly the positions that map the
first and last pixel centres onto those of the full image (per-axis
factor ``(n − 1) / (n_s − 1)``), so the spline domains coincide and
coefficients only change units. The pyramid images are computed from the
full images' spline coefficients, once per image, by one banded operator
per axis (:func:`~cellase.tfm.pyramid.decimate`: the same as smoothing and
resampling the image, to rounding, at a fraction of the cost).

* Default schedule (``levels`` and ``scales`` not given, w_c = 0): each
  level at ``s =`` :data:`COARSE_FACTOR` · (final intervals) / (level
  intervals) — 16, 8, 4, 2 for 1 → 8, i.e. ~40 px per knot interval at
  650 px —, then the final grid once more on the full-resolution images.
  The first full-resolution step then starts within ~0.2 px of its end
  point, where before the 4 → 8 refinement (~2 px) was made there
  (benchmark: 5–6 full-resolution iterations, now 2–3; default-cell TFM
  images: 2–3, now 1–2), and the coarser first level captures the 10 %
  area-strain pre-stretch of the TFM images in 6–12 iterations where
  s = 8 took 18–30 (30: the cap). The registered field is the same to the
  stopping tolerance (benchmark: the errors against the exact field to 3–4
  digits); from 650 px up it is 1.2–1.4 × faster than the old schedule,
  below ~500 px no faster (the full-resolution steps then crawl on a few
  pixels next to the border).
* ``levels`` or ``scales`` given, or w_c > 0: exactly those levels, by
  default at ``s = (final intervals) / (level intervals)`` (every level
  ~80 px per knot interval at 650 px), the last at full resolution. With
  inverse consistency the result depends on the path to the stopping
  tolerance (at w_c = 10 the smooth benchmark field is not converged after
  100 iterations at tol 0.002 px, and another schedule ends at another
  point: 2.1 instead of 1.7 × the projection's error), so that mode keeps
  the schedule its reference numbers were taken with.

The pyramid matters for large displacements: a 5 % stretch (16 px at the
corners of 650 px) is far outside the capture range of 9 px spots, and a
single 8-interval level fails on it (benchmark), while 1 → 8 with the
pyramid recovers it to 0.01 px. ``scales=[16, 8, 4, 2]`` registers the
last level on half-resolution images: faster and within 0.007 px RMS of
the full-resolution result for the 9 px spots (benchmark; the spots'
spectrum is negligible beyond the halved Nyquist frequency), but not a
safe default for smaller spots.

Modules
-------
This module is the coarse-to-fine driver (:func:`register`,
:class:`RegistrationResult`); the parts live in
:mod:`cellase.tfm.pyramid` (the image interpolant and the Gaussian
pyramid), :mod:`cellase.tfm.similarity` (E_img, :func:`similarity`),
:mod:`cellase.tfm.regularization` (the quadratic forms and the consistency
term) and :mod:`cellase.tfm.levels` (the objective of one level, the LM and
L-BFGS-B optimisers). :func:`similarity`, :func:`regularization_matrix`,
:func:`bending_matrix`, :data:`BORDER_BAND`, :data:`FTOL` and
:data:`CONSISTENCY_SAMPLES` are re-exported here; the tunables
:func:`register` reads itself (:data:`MIN_LEVEL_PIXELS`,
:data:`PYRAMID_SIGMA`, :data:`COARSE_BENDING`, :data:`FINAL_BENDING`,
:data:`COARSE_FACTOR`, :data:`INTERPOLANT_DTYPE`) are defined here.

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
RegistrationResult(2 × 2 intervals, 5 × 5 control points, 3 levels, converged)
>>> g = res.gradient[:, :, 20:-20, 20:-20].mean(axis=(2, 3))
>>> bool(np.abs(g - 0.03 * np.eye(2)).max() < 1e-3)
True
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..checks import check_positive
from ..errors import ParameterError
from .bspline import BSplineGrid, as_intervals
from .levels import FTOL as FTOL
from .levels import Level, solve_lbfgs, solve_lm
from .pyramid import CubicImage, decimate, level_shape, resample, spline_coefficients
from .regularization import CONSISTENCY_SAMPLES as CONSISTENCY_SAMPLES
from .regularization import bending_matrix, check_weight, regularization_matrix
from .similarity import BORDER_BAND as BORDER_BAND
from .similarity import check_image, check_image_mask, similarity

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
#: Thin-plate bending weight on the coarse levels (not the last).
COARSE_BENDING = 0.1
#: Thin-plate bending weight on the last level: a null-space stabiliser.
FINAL_BENDING = 1e-6
#: The default schedule (no ``levels``, no ``scales``) registers every level on pyramid
#: images this factor coarser than ``scales``' rule, then the final grid again at s = 1.
COARSE_FACTOR = 2.0
#: Precision of the image interpolants of :func:`register` (float32: ~30 % faster).
INTERPOLANT_DTYPE = np.float32


# -- the coarse-to-fine schedule ----------------------------------------------------------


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
        out = [as_intervals(lev) for lev in levels]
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


def _default_scale(
    shape: tuple[int, int], level: tuple[int, int], final: tuple[int, int], factor: float = 1.0
) -> float:
    s = factor * max(f / lv for f, lv in zip(final, level, strict=True))
    cap = (min(shape) - 1) / (MIN_LEVEL_PIXELS - 1)
    return max(1.0, min(s, cap))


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
            m = BSplineGrid.refine_matrix(n) @ m
            n *= 2
        mats.append(m)
    if mats is not None:
        return mats[0] @ out @ mats[1].T
    return dst.project(src.evaluate(c))


class _Pyramid:
    """The normalised images and masks of the levels of one registration (cached).

    The full images' spline coefficients are computed once and serve every
    decimated level (:func:`~cellase.tfm.pyramid.decimate`) and the
    interpolants of the full-resolution level. The images that are warped
    (D, and R too when ``both``) come as :class:`CubicImage` interpolants in
    :data:`INTERPOLANT_DTYPE`.
    """

    def __init__(self, ref: NDArray, dfm: NDArray, msk: NDArray | None, both: bool) -> None:
        self.images, self.msk, self.both = (ref, dfm), msk, both
        self.coefs: list[NDArray | None] = [None, None]
        self.levels: dict[tuple, tuple] = {}

    def coef(self, i: int) -> NDArray:
        if self.coefs[i] is None:
            self.coefs[i] = spline_coefficients(self.images[i])
        return self.coefs[i]

    def level(self, shape: tuple[int, int], sigma: float):
        """``((R, D), mask)`` of a level: R, D divided by the level's std of R."""
        key = (shape, sigma)
        if key not in self.levels:
            ref, dfm = self.images
            m_s = self.msk
            if shape == ref.shape:
                norm = float(ref.std())
                out: list = [ref / norm, dfm / norm]
                coefs = [None, None]
                for i in (0, 1) if self.both else (1,):
                    coefs[i] = self.coef(i) / norm
            else:
                out = [decimate(self.coef(i), shape, sigma) for i in (0, 1)]
                norm = float(out[0].std())
                if norm == 0.0:
                    norm = float(ref.std())
                out = [a / norm for a in out]
                coefs = [None, None]
                if m_s is not None:
                    m_s = resample(m_s.astype(float), shape, 0, 1) > 0.5
                    if not m_s.any():
                        m_s = None
            for i in (0, 1) if self.both else (1,):  # the images that are warped
                out[i] = CubicImage(out[i], coefs[i], dtype=INTERPOLANT_DTYPE)
            self.levels[key] = (tuple(out), m_s)
        return self.levels[key]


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
        img = check_image(deformed, "deformed")
        if img.shape != self.grid.shape:
            raise ParameterError(f"image has shape {img.shape}; expected {self.grid.shape}")
        ny, nx = img.shape
        u = self.displacement
        x = np.arange(nx) + u[0]
        y = np.arange(ny)[:, None] + u[1]
        inside = (x >= 0) & (x <= nx - 1) & (y >= 0) & (y <= ny - 1)
        out = np.full(img.shape, np.nan)
        out[inside] = CubicImage(img)(x[inside], y[inside], derivatives=False)[0]
        return out


# -- public entry point --------------------------------------------------------------------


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
        ``intervals`` (default 1, 2, 4, …, ``intervals``, and without
        ``scales`` and consistency the final grid twice, at s = 2 and 1:
        module docstring, "Coarse to fine").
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
    ref = check_image(reference, "reference")
    dfm = check_image(deformed, "deformed")
    if ref.shape != dfm.shape:
        raise ParameterError(
            f"images have different shapes: reference {ref.shape}, deformed {dfm.shape}"
        )
    final = as_intervals(intervals)
    for n, s, name in zip(final, ref.shape, ("n_y", "n_x"), strict=True):
        if n > s - 1:
            raise ParameterError(
                f"intervals {name} = {n} exceed the {s - 1} pixel spacings of the image"
            )
    wc = check_weight(consistency_weight, "consistency_weight")
    lv = _levels(levels, final)
    octave = levels is None and scales is None and wc == 0.0  # the default forward schedule
    if scales is None:
        factor = COARSE_FACTOR if octave else 1.0
        sc = [_default_scale(ref.shape, lev, final, factor) for lev in lv]
    else:
        try:
            sc = [float(s) for s in scales]
        except (TypeError, ValueError):
            raise ParameterError(f"scales = {scales!r}; expected numbers ≥ 1") from None
        if len(sc) != len(lv) or not all(math.isfinite(s) and s >= 1.0 for s in sc):
            raise ParameterError(
                f"scales = {scales!r}; expected {len(lv)} numbers ≥ 1 (one per level)"
            )
    schedule = list(zip(lv, sc, strict=True))
    if octave and sc[-1] > 1.0:
        schedule.append((final, 1.0))  # the final grid once more, at full resolution
    wd = check_weight(divergence_weight, "divergence_weight")
    wr = check_weight(curl_weight, "curl_weight")
    tol_f = check_positive(tol, "tol", "px")
    if isinstance(max_iter, bool | np.bool_) or not isinstance(max_iter, int | np.integer):
        raise ParameterError(f"max_iter = {max_iter!r}; expected an integer ≥ 1")
    if max_iter < 1:
        raise ParameterError(f"max_iter = {max_iter!r}; expected an integer ≥ 1")
    if method not in METHODS:
        raise ParameterError(f"method = {method!r}; valid: {', '.join(METHODS)}")
    msk = check_image_mask(mask, ref.shape)
    solve = solve_lm if method == "lm" else solve_lbfgs

    prev = BSplineGrid(ref.shape, lv[0])
    c_fwd, c_bwd = _initial(initial, prev)
    if c_bwd is None:
        c_bwd = np.zeros(prev.coef_shape)
    history: list[LevelInfo] = []
    converged_all = True
    sims = [math.nan]
    pyramid = _Pyramid(ref, dfm, msk, wc > 0.0)
    for lev, s in schedule:
        t0 = time.perf_counter()
        full = BSplineGrid(ref.shape, lev)
        c_fwd = _transfer(c_fwd, prev, full)
        c_bwd = _transfer(c_bwd, prev, full)
        prev = full
        shape = level_shape(ref.shape, s)
        scale = tuple((n - 1) / (k - 1) for n, k in zip(ref.shape, shape, strict=True))
        images, m_s = pyramid.level(shape, PYRAMID_SIGMA * s if shape != ref.shape else 0.0)
        grid = BSplineGrid(shape, lev)
        bend = COARSE_BENDING if lev != final else FINAL_BENDING
        level = Level(images, m_s, grid, full, scale, (wc, wd, wr), bend)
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
