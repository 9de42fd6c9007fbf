r"""Fourier-transform traction cytometry (FTTC) on a finite layer or a half-space.

Recovers the traction field a cell applies to the substrate surface from a
displacement field on a pixel grid, and compares it with the toolkit's exact
FA forces (:class:`cellase.CoupledResult`): the toolkit as a ground-truth
bench for TFM analysis.

Method
------
The surface displacement of a linear substrate under a tangential traction
field is a convolution, ``u = G * t``, diagonal in Fourier space
(``f̃(k) = ∫ f(x) e^{−ik·x} d²x``):

.. math::  \tilde u(\mathbf k) = \tilde G(\mathbf k)\,\tilde t(\mathbf k),\qquad
           \tilde G = A(k)\,\hat k\hat k + B(k)\,(I - \hat k\hat k),

with the longitudinal and transverse kernels ``A, B`` of the model
(:meth:`cellase.substrate.Layer.fourier_kernel`: the bonded layer of del
Álamo et al., PNAS 104, 13343 (2007) and Trepat et al., Nat. Phys. 5, 426
(2009); :meth:`cellase.substrate.HalfSpace.fourier_kernel`: Butler et al.,
Am. J. Physiol. Cell 282, C595 (2002)). Zeroth-order Tikhonov regularisation
per wave vector (Sabass et al., Biophys. J. 94, 207 (2008)),

.. math::  \tilde t = (\tilde G^\mathsf{T}\tilde G + \lambda^2 I)^{-1}\tilde G^\mathsf{T}\tilde u
           = \frac{A}{A^2 + \lambda^2}\,\hat k(\hat k\cdot\tilde u)
           + \frac{B}{B^2 + \lambda^2}\,(I - \hat k\hat k)\,\tilde u ,

is a filter on the exact inverse: each mode is kept with the factor
``G²/(G² + λ²)`` (G = A or B).

Regularisation parameter
    ``regularization`` is the dimensionless α in ``λ = α · B(k_N)``, the
    transverse kernel at the Nyquist wavenumber ``k_N = π/Δ`` of the grid
    (Δ the pixel size). For kh ≫ 1, B = 1/(μk), the filter factor of the
    transverse modes is ``1/(1 + α² k²/k_N²)``: α = 1 halves the Nyquist
    mode, and α damps wavelengths shorter than about ``2αΔ``, whatever the
    material (so the same α smooths more, in µm, on a coarser grid).
    ``"gcv"`` (generalised cross-validation) or ``"lcurve"`` (the corner of
    the L-curve, largest curvature of log‖residual‖ against log‖traction‖)
    choose α among :data:`ALPHA_GRID` from the data — meant for noisy
    (registered) fields; on noise-free fields the choice means little
    (measured on the exact field: GCV α = 0.8 at 0.229 µm/px, where the
    aliasing of the sharp FA patches acts as noise, but 1e-4 at 0.458 µm/px;
    the L-curve has no corner and takes the smallest α). The default
    :data:`DEFAULT_REGULARIZATION` = 0.1 keeps every resolved mode (filter
    ≥ 0.99) and bounds the amplification of pixel noise by 1/λ. Measured on
    the exact field of a realistic cell at 0.229 µm/px
    (``benchmarks/fttc.py``): strain energy and contractile moment change by
    < 1 % between α = 0 and 0.1 and by ~2 % at α = 1; the total force
    ``∫|t| dA`` is the sensitive one — the ringing of the sharp-edged 2 × 1 µm
    FA patches adds ~12 % at α = 0.1, ~2 % at α = 1.

Field of view (``pad``)
    The FFT assumes a periodic field; a field of view is not. ``"zero"``
    (default) embeds the field in a grid of twice its size (a fast FFT length)
    filled with zeros (no data taken as no displacement); ``"reflect"``
    extends it by its mirror images (even in both directions, period 2n:
    continuous, with a kink in the normal component at each border);
    ``"none"``: periodic as given (exact for periodic data). Each puts
    spurious tractions along the border of the field of view — the jump
    (or kink) of the extended field. Measured on a realistic cell
    (``benchmarks/fttc.py``, 148 µm field at 0.229 µm/px, α = 0.1): within
    5 µm of the cell outline the three agree to ~1 % (contractile moment
    1.003 / 0.997 / 1.006 of the truth, strain energy 0.999 / 0.998 /
    1.001); over the whole field the border tractions, with their long
    lever arms, bias the contractile moment by +76 % (zero), −17 %
    (reflect) and +153 % (none), the total force by +38 / +20 / +68 %, the
    strain energy by +1 / −1 / +2 %. Zero padding is the default (the
    standard choice; border artefacts confined to the border, the smaller
    net-force residual); for whole-field measures integrate over a mask
    (:meth:`TractionField.masked`, ``compare(..., mask=...)``) or confine
    the tractions (below).

Confined tractions (``support``)
    ``support="fov"`` (or a mask) solves instead the regularised least
    squares problem with the tractions confined to the field of view (or
    the mask) and zero net force, fitting the data on the field of view only
    and assuming nothing outside:
    ``min ‖g * t − u‖² + λ² ‖t‖²`` with ``g *`` the exact aperiodic
    convolution (the band-limited kernel embedded in the 2n grid, Hockney's
    method; :func:`traction_to_displacement`), by conjugate gradients
    preconditioned with the direct inverse and started from it (15–45
    iterations of three FFT pairs on the 2n grid: ~0.1 s each at 325²,
    ~0.5 s at 650² on one core, ~20 s in all). It inverts its forward model exactly (α → 0) and
    removes the border bias: on the realistic cell the whole-field
    contractile moment comes out within 0.2 %, the strain energy within
    0.1 %, with no net force.

Net force
    The direct inversion sets the k = 0 mode of the traction to zero: a cell
    in balance applies no net force, and the mean displacement (k = 0 of the
    data) is taken as a rigid drift, not as a traction (on a half-space it
    has no finite traction anyway). With padding the net force is then zero
    over the padded grid, and the field of view keeps a small residual
    (:attr:`TractionField.net_force`, a few nN against ~400 nN of total
    force). The confined solve projects onto zero net force over its
    support. The Nyquist modes of an even-sized grid are dropped (their k̂k̂
    coupling is not real-valued).

Definitions match :class:`cellase.CoupledResult` (the FA forces f_C, the
force the cell applies to the substrate, are the traction forces): total
force ``∫|t| dA`` (vs ``Σ_k |f_k|``), strain energy ``½ ∫ t·u dA`` (vs
``CoupledResult.strain_energy``), first moment ``M_ij = ∫ x_i t_j dA`` with
x about the traction-weighted centre (:func:`first_moment`, also used by
``CoupledResult.dipole_moment``), contractile moment ``−tr M``.
:func:`compare` takes the true moment with the FAs at their reference
positions X, the frame of the displacement field;
``CoupledResult.contractile_moment`` has them where the coupled state puts
them (``√(1 + ε_A) X + u``): 2.5 % smaller for the benchmark cell at 0 %
strain (inward FA displacements), 1.7 % larger at 10 % pre-stretch (lever
arms × 1.049). What
smoothing costs: the exact field projected onto the 8 × 8-interval B-spline
basis of the registration (knots 18.6 µm apart) keeps the contractile
moment (1.002 under the cell) but only 45 % of the strain energy and 90 %
of the total force (``benchmarks/fttc.py``).

Grid convention (as :class:`cellase.tfm.markers.FieldOfView`):
``displacement[0]`` = u_x, ``displacement[1]`` = u_y; pixel (row i, column j)
is centred at ``x = x0 + j·Δ``, ``y = y0 + i·Δ``. Units: µm, kPa (= nN/µm²),
nN, nN·µm.

Modules
-------
This module is the inversion (:func:`fttc`, the choice of α, the confined
solve); the traction field and its measures are
:mod:`cellase.tfm.traction` (:class:`TractionField`,
:func:`first_moment`), the Fourier kernels on the grid, the padding and
the forward map :mod:`cellase.tfm.fourier`
(:func:`traction_to_displacement`, :data:`PAD_MODES`), and the comparison
with the truth :mod:`cellase.tfm.comparison` (:func:`compare`,
:class:`TFMComparison`); all of these are re-exported here.

Examples
--------
A traction dipole on a 1 µm grid, its displacement, and back:

>>> import numpy as np
>>> from cellase.substrate import Layer
>>> from cellase.tfm.fttc import fttc, traction_to_displacement
>>> y, x = np.mgrid[-32:32, -32:32].astype(float)
>>> blob = lambda cx: np.exp(-((x - cx) ** 2 + y**2) / 8.0)
>>> t = np.stack([blob(-8.0) - blob(8.0), np.zeros_like(x)])   # pulls inwards [kPa]
>>> u = traction_to_displacement(t, 1.0, Layer(), periodic=True)
>>> tf = fttc(u, 1.0, Layer(), regularization=0.0, pad="none")
>>> float(np.abs(tf.traction - t).max()) < 1e-8
True
>>> round(tf.contractile_moment, 1)                # 2 × 8 µm × 8π nN [nN·µm]
402.1
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError
from .comparison import TFMComparison, compare
from .fourier import (
    PAD_MODES,
    AperiodicConvolution,
    Modes,
    Spectrum,
    apply_tensor,
    check_model,
    filter_field,
    filter_tensor,
    forward,
    inverse,
    kernel_modes,
    padded_shape,
    spectrum,
    traction_to_displacement,
)
from .traction import TractionField, check_field, check_origin, check_pixel, first_moment

__all__ = [
    "ALPHA_GRID",
    "DEFAULT_REGULARIZATION",
    "PAD_MODES",
    "TFMComparison",
    "TractionField",
    "compare",
    "first_moment",
    "fttc",
    "traction_to_displacement",
]

#: Default dimensionless regularisation α (λ = α · B(π/Δ); module docstring).
DEFAULT_REGULARIZATION = 0.1
#: The α values ``"gcv"`` and ``"lcurve"`` choose from (log-spaced, 1e-4 to 1e3).
ALPHA_GRID = np.logspace(-4.0, 3.0, 71)
ALPHA_GRID.setflags(write=False)
#: Data-driven choices of α.
SELECTIONS = ("gcv", "lcurve")


# -- regularisation parameter --------------------------------------------------------------


def _regularization(value) -> float | str:
    if isinstance(value, str):
        if value not in SELECTIONS:
            raise ParameterError(
                f"regularization = {value!r}; expected a number >= 0 or one of "
                f"{', '.join(map(repr, SELECTIONS))}"
            )
        return value
    try:
        a = float(value)
    except (TypeError, ValueError):
        raise ParameterError(
            f"regularization = {value!r} must be a number >= 0 (dimensionless α) or 'gcv' / "
            "'lcurve'"
        ) from None
    if not math.isfinite(a) or a < 0.0:
        raise ParameterError(
            f"regularization = {value!r}; expected a finite α >= 0 (λ = α · B(π/Δ), "
            "module cellase.tfm.fttc) or 'gcv' / 'lcurve'"
        )
    return a


def _lambda(alpha: float, pixel: float, model) -> float:
    """λ = α · B(π/Δ) [µm³/nN]."""
    _, b = model.fourier_kernel(np.pi / pixel)
    return float(alpha) * float(b)


def _choose(spec: Spectrum, scale: float, how: str) -> tuple[float, dict]:
    """α from the data by GCV or the L-curve corner (over ALPHA_GRID)."""
    w = spec.weight[spec.live]
    a2, b2 = spec.A[spec.live] ** 2, spec.B[spec.live] ** 2
    ul = np.abs(spec.lon[spec.live]) ** 2 * w
    ut = np.abs(spec.tra[spec.live]) ** 2 * w
    dead = float(np.sum(spec.weight[~spec.live] * (np.abs(spec.lon[~spec.live]) ** 2)))
    dead += float(np.sum(spec.weight[~spec.live] * (np.abs(spec.tra[~spec.live]) ** 2)))
    n = 2.0 * spec.shape[0] * spec.shape[1]
    res, sol, gcv = [], [], []
    for alpha in ALPHA_GRID:
        l2 = (alpha * scale) ** 2
        fl, ft = a2 / (a2 + l2), b2 / (b2 + l2)
        r = float(np.sum((1.0 - fl) ** 2 * ul + (1.0 - ft) ** 2 * ut)) + dead
        s = float(np.sum(fl**2 / a2 * ul + ft**2 / b2 * ut))
        tr = float(np.sum(w * (fl + ft)))
        res.append(r)
        sol.append(s)
        gcv.append((r / n) / (1.0 - tr / n) ** 2)
    res, sol, gcv = np.array(res), np.array(sol), np.array(gcv)
    if how == "gcv":
        i = int(np.argmin(gcv))
    else:  # largest curvature of (log ‖r‖, log ‖t‖) against log α
        x = 0.5 * np.log(np.maximum(res, 1e-300))
        y = 0.5 * np.log(np.maximum(sol, 1e-300))
        s = np.log(ALPHA_GRID)
        dx, dy = np.gradient(x, s), np.gradient(y, s)
        ddx, ddy = np.gradient(dx, s), np.gradient(dy, s)
        kappa = (dx * ddy - ddx * dy) / np.maximum((dx * dx + dy * dy) ** 1.5, 1e-300)
        i = int(np.argmax(kappa[2:-2])) + 2
    info = {"alpha_grid": np.asarray(ALPHA_GRID), "residual": res, "solution": sol, "gcv": gcv}
    return float(ALPHA_GRID[i]), info


# -- the inversion -------------------------------------------------------------------------


def _support(support, shape) -> NDArray[np.bool_] | None:
    if support is None:
        return None
    if isinstance(support, str):
        if support != "fov":
            raise ParameterError(
                f"support = {support!r}; expected None, 'fov' or a boolean mask (ny, nx)"
            )
        return np.ones(shape, bool)
    m = np.asarray(support)
    if m.shape != tuple(shape) or m.dtype != bool:
        raise ParameterError(
            f"support has shape {m.shape} and dtype {m.dtype}; expected None, 'fov' or a "
            f"boolean mask of shape {tuple(shape)}"
        )
    if m.sum() < 2:
        raise ParameterError("support has fewer than 2 pixels: no traction field fits in it")
    return m


def _constrained(
    u: NDArray,
    start: NDArray,
    spec: Modes,
    op: AperiodicConvolution,
    lam2: float,
    mask: NDArray,
    tol: float,
    max_iter: int,
) -> tuple[NDArray, dict]:
    """Tikhonov least squares with the traction confined to ``mask``, zero net force (PCG)."""
    ny, nx = u.shape[1:]
    count = float(mask.sum())

    def proj(t):  # onto tractions in the support with zero net force
        t = t * mask
        return t - mask * (t.sum(axis=(1, 2)) / count)[:, None, None]

    def normal(t):
        return proj(op(op(t)) + lam2 * t)

    live = spec.live
    a2, b2 = spec.A**2, spec.B**2
    with np.errstate(divide="ignore"):
        pl = np.where(live, 1.0 / (a2 + lam2), 0.0)
        pt = np.where(live, 1.0 / (b2 + lam2), 0.0)

    tensor = filter_tensor(spec, pl, pt)

    def precond(r):  # the direct inverse, on the zero-padded grid of spec
        return proj(inverse(apply_tensor(forward(r, "zero"), tensor), spec.shape, (ny, nx)))

    rhs = proj(op(u))
    x = proj(start)
    r = rhs - normal(x)
    z = precond(r)
    p = z.copy()
    rz = float(np.vdot(r, z))
    norm0 = float(np.linalg.norm(rhs)) or 1.0
    history = [float(np.linalg.norm(r)) / norm0]
    its = 0
    while history[-1] > tol and its < max_iter and rz > 0.0:
        ap = normal(p)
        step = rz / float(np.vdot(p, ap))
        x += step * p
        r -= step * ap
        z = precond(r)
        rz_new = float(np.vdot(r, z))
        p = z + (rz_new / rz) * p
        rz = rz_new
        its += 1
        history.append(float(np.linalg.norm(r)) / norm0)
    misfit = float(np.linalg.norm(op(x) - u) / max(np.linalg.norm(u), 1e-300))
    return x, {"iterations": its, "residual_history": history, "data_misfit": misfit}


def fttc(
    displacement: ArrayLike,
    pixel_um: float,
    model=None,
    *,
    regularization: float | str = DEFAULT_REGULARIZATION,
    pad: str = "zero",
    origin: ArrayLike = (0.0, 0.0),
    support: str | ArrayLike | None = None,
    tol: float = 1e-5,
    max_iter: int = 200,
) -> TractionField:
    """Tractions from a surface displacement field by regularised FTTC.

    Parameters
    ----------
    displacement : array_like, shape (2, ny, nx)
        ``u_x, u_y`` [µm] on a pixel grid (component 0 along the columns,
        1 along the rows; pixel (i, j) at ``(x0 + j·Δ, y0 + i·Δ)``).
    pixel_um : float
        Pixel size Δ [µm] (> 0).
    model : substrate model, optional
        Anything with ``fourier_kernel(k) -> (A, B)``:
        :class:`~cellase.substrate.Layer` (default ``Layer()``, the SPEC §5
        elastomer, 100 µm on a rigid base) or
        :class:`~cellase.substrate.HalfSpace`.
    regularization : float or {"gcv", "lcurve"}
        Dimensionless α ≥ 0 of ``λ = α · B(π/Δ)`` (0: the exact inverse), or
        a data-driven choice (module docstring; with ``support`` the choice
        is made on the direct spectrum). Default
        :data:`DEFAULT_REGULARIZATION`.
    pad : {"zero", "reflect", "none"}
        How the direct inversion makes the field of view periodic (module
        docstring; default zero padding to twice the size).
    origin : (float, float)
        Centre of pixel (0, 0) [µm]; only positions (moments) depend on it.
    support : None, "fov" or bool array (ny, nx)
        None (default): the direct per-mode inversion. ``"fov"`` or a mask:
        the tractions are confined to the field of view (or the mask) with
        zero net force, and fitted to the data on the field of view only —
        the displacement outside is not assumed (module docstring,
        "Confined tractions"); solved by preconditioned conjugate gradients
        starting from the direct solution. Removes the border artefacts of
        the direct inversion; ~0.5 s per iteration on a 650² grid.
    tol, max_iter
        With ``support``: relative residual of the normal equations at which
        the iteration stops, and its cap.

    Returns
    -------
    TractionField
        ``traction`` (2, ny, nx) [kPa] on the input grid, with the input
        displacement, α, λ and ``info`` (``model``, ``pad``, ``grid``; with
        ``support`` also ``iterations``, ``residual_history`` and
        ``data_misfit``, the relative misfit ‖g * t − u‖/‖u‖).

    Raises
    ------
    ParameterError
        Wrong shape or a non-finite entry of ``displacement``, ``pixel_um``
        ≤ 0, a negative or unknown ``regularization``, an unknown ``pad`` or
        ``support``, a model without a Fourier kernel.

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.substrate import Layer
    >>> sub = Layer().bind([[-10.0, 0.0], [10.0, 0.0]], orientations=[0.0, 0.0])
    >>> y, x = np.mgrid[-40:41, -40:41].astype(float)
    >>> pts = np.stack([x, y], axis=-1)
    >>> f = [[5.0, 0.0], [-5.0, 0.0]]                  # the cell pulls the FAs together [nN]
    >>> u = np.moveaxis(sub.surface_displacement(pts, f), -1, 0)
    >>> tf = fttc(u, 1.0, origin=(-40.0, -40.0))       # direct, zero padding, α = 0.1
    >>> near = (np.abs(x) < 20) & (np.abs(y) < 10)
    >>> round(tf.masked(near).contractile_moment, 1)   # true: 2 × 10 µm × 5 nN = 100 nN·µm
    101.9
    >>> round(tf.contractile_moment, 1)                # whole field: the border tractions
    157.3
    >>> tf = fttc(u, 1.0, origin=(-40.0, -40.0), support="fov")    # confined
    >>> round(tf.contractile_moment, 1)
    100.8
    """
    px = check_pixel(pixel_um)
    u = check_field(displacement, "displacement", "µm")
    org = check_origin(origin)
    reg = _regularization(regularization)
    mod = check_model(model)
    sup = _support(support, u.shape[1:])
    if sup is not None:
        tol = float(tol)
        if not (math.isfinite(tol) and tol > 0.0):
            raise ParameterError(f"tol = {tol!r}; expected a finite relative residual > 0")
        if int(max_iter) != max_iter or max_iter < 0:
            raise ParameterError(f"max_iter = {max_iter!r}; expected an integer >= 0")
    ny, nx = u.shape[1:]
    grid = padded_shape((ny, nx), pad)
    modes = kernel_modes(grid, px, mod)
    f = forward(u, pad)
    scale = _lambda(1.0, px, mod)
    info: dict = {"model": repr(mod), "pad": pad, "grid": grid}
    if isinstance(reg, str):
        alpha, curves = _choose(spectrum(f, px, mod, modes=modes), scale, reg)
        info.update(selection=reg, **curves)
    else:
        alpha = reg
    lam2 = (alpha * scale) ** 2
    t = inverse(filter_field(f, modes, lam2), grid, (ny, nx))
    if sup is not None:
        if pad != "zero":  # the iteration lives on the zero-padded grid
            grid = padded_shape((ny, nx), "zero")
            modes = kernel_modes(grid, px, mod)
        op = AperiodicConvolution((ny, nx), px, mod, grid)
        t, details = _constrained(u, t, modes, op, lam2, sup, tol, int(max_iter))
        info.update(support="fov" if isinstance(support, str) else "mask", **details)
    return TractionField(
        traction=t,
        pixel_um=px,
        origin=org,
        displacement=u,
        regularization=float(alpha),
        lambda_=float(alpha * scale),
        info=info,
    )
