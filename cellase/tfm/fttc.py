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
from dataclasses import dataclass, field

import numpy as np
import scipy.fft
from numpy.typing import ArrayLike, NDArray

from ..checks import check_positive
from ..errors import ParameterError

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

#: Ways to extend the field of view to a periodic grid (module docstring).
PAD_MODES = ("zero", "reflect", "none")
#: Default dimensionless regularisation α (λ = α · B(π/Δ); module docstring).
DEFAULT_REGULARIZATION = 0.1
#: The α values ``"gcv"`` and ``"lcurve"`` choose from (log-spaced, 1e-4 to 1e3).
ALPHA_GRID = np.logspace(-4.0, 3.0, 71)
ALPHA_GRID.setflags(write=False)
#: Data-driven choices of α.
SELECTIONS = ("gcv", "lcurve")


# -- one definition of the first moment -------------------------------------------------


def first_moment(
    points: ArrayLike, forces: ArrayLike, centre: ArrayLike | None = None
) -> NDArray[np.float64]:
    """First moment of point forces ``M_ij = Σ_k (x_k − c)_i f_kj`` [nN·µm].

    Parameters
    ----------
    points : array_like, shape (n, 2)
        Where the forces act [µm].
    forces : array_like, shape (n, 2)
        The forces [nN] (for TFM: the force the cell applies to the substrate).
    centre : array_like, shape (2,), optional
        The reference point c [µm]; default the (unweighted) centroid of the
        points. For forces in balance M does not depend on it.

    Returns
    -------
    ndarray, shape (2, 2)
        ``−tr M`` is the contractile moment (positive for inward forces).

    Examples
    --------
    >>> M = first_moment([[-1.0, 0.0], [1.0, 0.0]], [[1.0, 0.0], [-1.0, 0.0]])
    >>> M.tolist(), float(-np.trace(M))                # a contractile pair
    ([[-2.0, 0.0], [0.0, 0.0]], 2.0)
    """
    x = np.asarray(points, dtype=float)
    f = np.asarray(forces, dtype=float)
    c = x.mean(axis=0) if centre is None else np.asarray(centre, dtype=float)
    return np.einsum("ki,kj->ij", x - c, f)


# -- validation -----------------------------------------------------------------------------


def _pixel(pixel_um) -> float:
    return check_positive(pixel_um, "pixel_um", "µm")


def _origin(origin) -> tuple[float, float]:
    try:
        ox, oy = (float(v) for v in origin)
    except (TypeError, ValueError):
        raise ParameterError(f"origin = {origin!r} must be (x0, y0) in µm") from None
    if not (math.isfinite(ox) and math.isfinite(oy)):
        raise ParameterError(f"origin = {origin!r}; expected finite coordinates [µm]")
    return ox, oy


def _field(values: ArrayLike, name: str, unit: str, shape=None) -> NDArray[np.float64]:
    """A (2, ny, nx) finite float array (ny, nx ≥ 2), else ParameterError naming it."""
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be an array of numbers of shape (2, ny, nx)") from None
    if arr.ndim != 3 or arr.shape[0] != 2 or min(arr.shape[1:]) < 2:
        raise ParameterError(
            f"{name} has shape {arr.shape}; expected (2, ny, nx) with ny, nx >= 2 "
            f"(component 0 = x, 1 = y, in {unit})"
        )
    if shape is not None and arr.shape[1:] != tuple(shape):
        raise ParameterError(
            f"{name} has shape {arr.shape}; expected (2, {shape[0]}, {shape[1]}) like the "
            "traction field"
        )
    bad = ~np.isfinite(arr)
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ParameterError(
            f"{name}{list(idx)} = {float(arr[idx])} is not finite; {name} must be finite "
            f"numbers [{unit}]"
        )
    return arr


def _mask(mask, shape) -> NDArray[np.bool_] | None:
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.shape != tuple(shape) or m.dtype != bool:
        raise ParameterError(
            f"mask has shape {m.shape} and dtype {m.dtype}; expected a boolean array of "
            f"shape {tuple(shape)} (ny, nx) like the traction field"
        )
    return m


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


def _model(model):
    if model is None:
        from ..substrate import Layer

        return Layer()
    if not callable(getattr(model, "fourier_kernel", None)):
        raise ParameterError(
            f"model = {model!r} has no Fourier kernel; FTTC needs a linear substrate model "
            "with fourier_kernel(k), e.g. cellase.substrate.Layer() or HalfSpace()"
        )
    return model


# -- spectra ---------------------------------------------------------------------------------


def _extend(u: NDArray, pad: str) -> NDArray:
    """The field extended to the periodic grid of the FFT (module docstring)."""
    if pad not in PAD_MODES:
        raise ParameterError(f"pad = {pad!r}; expected one of {', '.join(map(repr, PAD_MODES))}")
    if pad == "none":
        return u
    ny, nx = u.shape[1:]
    if pad == "reflect":
        return np.pad(u, ((0, 0), (0, ny), (0, nx)), mode="symmetric")
    py, px = scipy.fft.next_fast_len(2 * ny, real=True), scipy.fft.next_fast_len(2 * nx, real=True)
    out = np.zeros((2, py, px))
    out[:, :ny, :nx] = u
    return out


@dataclass
class _Spectrum:
    """Longitudinal and transverse parts of a field's spectrum and the kernels there."""

    shape: tuple[int, int]
    kx: NDArray
    ky: NDArray
    A: NDArray
    B: NDArray
    live: NDArray  # modes that are inverted (not k = 0, not Nyquist)
    ex: NDArray  # k̂ (components, broadcast to the spectrum)
    ey: NDArray
    lon: NDArray  # k̂ · f̃ (complex)
    tra: NDArray  # k̂⊥ · f̃
    weight: NDArray  # multiplicity of each rfft mode in the full spectrum


def _spectrum(ext: NDArray, pixel: float, model) -> _Spectrum:
    py, px = ext.shape[1:]
    f = scipy.fft.rfft2(ext, workers=1)
    kx = 2.0 * np.pi * scipy.fft.rfftfreq(px, d=pixel)
    ky = 2.0 * np.pi * scipy.fft.fftfreq(py, d=pixel)
    kk = np.hypot(kx[None, :], ky[:, None])
    live = kk > 0.0
    if px % 2 == 0:
        live[:, -1] = False
    if py % 2 == 0:
        live[py // 2, :] = False
    safe = np.where(live, kk, 1.0)
    ex, ey = kx[None, :] / safe, ky[:, None] / safe
    a, b = model.fourier_kernel(safe)
    weight = np.full(kk.shape, 2.0)
    weight[:, 0] = 1.0
    if px % 2 == 0:
        weight[:, -1] = 1.0
    return _Spectrum(
        shape=(py, px),
        kx=kx,
        ky=ky,
        A=np.where(live, a, 0.0),
        B=np.where(live, b, 0.0),
        live=live,
        ex=ex,
        ey=ey,
        lon=ex * f[0] + ey * f[1],
        tra=-ey * f[0] + ex * f[1],
        weight=weight,
    )


def _lambda(alpha: float, pixel: float, model) -> float:
    """λ = α · B(π/Δ) [µm³/nN]."""
    _, b = model.fourier_kernel(np.pi / pixel)
    return float(alpha) * float(b)


def _choose(spec: _Spectrum, scale: float, how: str) -> tuple[float, dict]:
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


# -- the traction field ---------------------------------------------------------------------------


@dataclass
class TractionField:
    """A traction field on a pixel grid (the output of :func:`fttc`).

    Attributes
    ----------
    traction : ndarray, shape (2, ny, nx)
        ``t_x, t_y`` [kPa = nN/µm²]: the force per area the cell applies to
        the substrate surface.
    pixel_um : float
        Pixel size Δ [µm]; each pixel stands for an area Δ².
    origin : (float, float)
        Centre of pixel (row 0, column 0), ``(x0, y0)`` [µm].
    displacement : ndarray, shape (2, ny, nx), optional
        The displacement field it was recovered from [µm] (the default of
        :meth:`strain_energy`).
    regularization : float
        The dimensionless α used (NaN when not from :func:`fttc`).
    lambda_ : float
        The absolute Tikhonov parameter λ = α · B(π/Δ) [µm³/nN].
    info : dict
        Details of the recovery (``model``, ``pad``, ``grid`` of the FFT,
        and for ``"gcv"``/``"lcurve"`` the curves over :data:`ALPHA_GRID`).

    Examples
    --------
    >>> import numpy as np
    >>> t = np.zeros((2, 4, 4)); t[0, 1, 1], t[0, 1, 2] = 1.0, -1.0
    >>> tf = TractionField(t, pixel_um=0.5)
    >>> tf.total_force(), tf.net_force.tolist(), tf.contractile_moment   # nN, nN, nN·µm
    (0.5, [0.0, 0.0], 0.125)
    """

    traction: NDArray[np.float64]
    pixel_um: float
    origin: tuple[float, float] = (0.0, 0.0)
    displacement: NDArray[np.float64] | None = field(default=None, repr=False)
    regularization: float = math.nan
    lambda_: float = math.nan
    info: dict = field(default_factory=dict, repr=False)

    def __post_init__(self):
        self.pixel_um = _pixel(self.pixel_um)
        self.origin = _origin(self.origin)
        self.traction = _field(self.traction, "traction", "kPa")
        if self.displacement is not None:
            self.displacement = _field(self.displacement, "displacement", "µm", self.shape)

    def __repr__(self) -> str:
        ny, nx = self.shape
        return (
            f"TractionField({ny} × {nx} px of {self.pixel_um:g} µm, "
            f"alpha={self.regularization:.3g}, total_force={self.total_force():.4g} nN, "
            f"contractile_moment={self.contractile_moment:.4g} nN·µm)"
        )

    @property
    def shape(self) -> tuple[int, int]:
        """``(ny, nx)`` pixels."""
        return tuple(self.traction.shape[1:])

    @property
    def pixel_area(self) -> float:
        """Δ² [µm²]."""
        return self.pixel_um**2

    def axes_um(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Pixel-centre coordinates ``(x (nx,), y (ny,))`` [µm]."""
        ny, nx = self.shape
        x0, y0 = self.origin
        return x0 + self.pixel_um * np.arange(nx), y0 + self.pixel_um * np.arange(ny)

    @property
    def points(self) -> NDArray[np.float64]:
        """Pixel centres ``(ny, nx, 2)`` [µm] (e.g. for ``CoupledResult.surface_displacement``)."""
        x, y = self.axes_um()
        xx, yy = np.meshgrid(x, y)
        return np.stack([xx, yy], axis=-1)

    @property
    def magnitude(self) -> NDArray[np.float64]:
        """``|t|`` per pixel (ny, nx) [kPa]."""
        return np.hypot(self.traction[0], self.traction[1])

    def masked(self, mask: ArrayLike) -> TractionField:
        """The same field with the traction set to zero outside ``mask`` (ny, nx) bool.

        E.g. ``tf.masked(under_cell).contractile_moment``.
        """
        m = _mask(mask, self.shape)
        return TractionField(
            self.traction * m,
            self.pixel_um,
            self.origin,
            self.displacement,
            self.regularization,
            self.lambda_,
            dict(self.info),
        )

    def total_force(self, mask: ArrayLike | None = None) -> float:
        """``∫ |t| dA`` [nN] over the grid or over ``mask`` (ny, nx) bool.

        The counterpart of ``Σ_k |f_C(k)|`` of the FAs.
        """
        mag = self.magnitude
        m = _mask(mask, self.shape)
        if m is not None:
            mag = mag[m]
        return float(mag.sum() * self.pixel_area)

    @property
    def net_force(self) -> NDArray[np.float64]:
        """``∫ t dA`` (2,) [nN] (≈ 0 for a cell in balance)."""
        return self.traction.sum(axis=(1, 2)) * self.pixel_area

    def strain_energy(
        self, displacement: ArrayLike | None = None, mask: ArrayLike | None = None
    ) -> float:
        """``½ ∫ t·u dA`` [nN·µm = fJ]: the work of the tractions on the displacement.

        Parameters
        ----------
        displacement : array_like, shape (2, ny, nx), optional
            The surface displacement [µm]; default :attr:`displacement` (the
            field the tractions were recovered from).
        mask : array_like of bool, shape (ny, nx), optional
            Integrate over these pixels only.

        Compare with ``CoupledResult.strain_energy`` (½ Σ_k f_C(k)·u(k)).
        """
        if displacement is None:
            if self.displacement is None:
                raise ParameterError(
                    "strain_energy needs the displacement field [µm]: pass it, or use a "
                    "TractionField from fttc(), which keeps its input"
                )
            u = self.displacement
        else:
            u = _field(displacement, "displacement", "µm", self.shape)
        work = np.einsum("cij,cij->ij", self.traction, u)
        m = _mask(mask, self.shape)
        if m is not None:
            work = work[m]
        return float(0.5 * work.sum() * self.pixel_area)

    @property
    def centre(self) -> NDArray[np.float64]:
        """The traction-weighted centre ``∫ x |t| dA / ∫ |t| dA`` (2,) [µm].

        The grid's centre when the traction is zero everywhere.
        """
        mag = self.magnitude
        x, y = self.axes_um()
        tot = mag.sum()
        if not tot > 0.0:
            return np.array([x.mean(), y.mean()])
        return np.array([(mag.sum(axis=0) @ x) / tot, (mag.sum(axis=1) @ y) / tot])

    @property
    def dipole_moment(self) -> NDArray[np.float64]:
        """First moment ``M_ij = ∫ x_i t_j dA`` (2, 2) [nN·µm], x about :attr:`centre`.

        As ``CoupledResult.dipole_moment`` (:func:`first_moment`; there x
        is about the FA centroid): for tractions in balance it does not
        depend on the origin.
        """
        pts = self.points.reshape(-1, 2)
        forces = self.traction.reshape(2, -1).T * self.pixel_area
        return first_moment(pts, forces, self.centre)

    @property
    def contractile_moment(self) -> float:
        """``−tr M`` [nN·µm]: positive for a cell that pulls inwards."""
        return float(-np.trace(self.dipole_moment))


# -- forward and inverse ----------------------------------------------------------------------


def _back(spec: _Spectrum, lon: NDArray, tra: NDArray) -> NDArray:
    """The real field (2, py, px) of longitudinal and transverse spectra."""
    ex, ey = spec.ex, spec.ey
    ft = np.stack([ex * lon - ey * tra, ey * lon + ex * tra])
    return scipy.fft.irfft2(ft, s=spec.shape, workers=1)


class _Aperiodic:
    """The exact (aperiodic) discrete convolution ``u = g * t`` from a grid onto itself.

    The band-limited discrete kernel ``g`` (the inverse DFT of G̃ sampled on a
    grid of period Q ≥ n + reach, so its periodic images are negligible:
    Q = n + max(n, min(3n, 8h/Δ)); a half-space's 1/r tail is cut at 3n) is
    taken at the offsets |d| < n and embedded in a 2n grid, whose FFT then
    gives the aperiodic convolution of a field on the n grid exactly
    (Hockney's embedding). On the Nyquist lines of the Q grid the xy coupling
    is taken as zero (the mean of its values at ±k_N).
    """

    def __init__(self, shape: tuple[int, int], pixel: float, model, grid: tuple[int, int]):
        ny, nx = shape
        h = getattr(model, "thickness", None)
        q = []
        for n in (ny, nx):
            reach = 3 * n if h is None else min(3 * n, math.ceil(8.0 * float(h) / pixel))
            q.append(scipy.fft.next_fast_len(n + max(n, reach), real=True))
        qy, qx = q
        kx = 2.0 * np.pi * scipy.fft.rfftfreq(qx, d=pixel)
        ky = 2.0 * np.pi * scipy.fft.fftfreq(qy, d=pixel)
        kk = np.hypot(kx[None, :], ky[:, None])
        safe = np.where(kk > 0.0, kk, 1.0)
        ex, ey = kx[None, :] / safe, ky[:, None] / safe
        a, b = model.fourier_kernel(safe)
        a0, b0 = (float(v) for v in model.fourier_kernel(0.0))
        zero = kk == 0.0
        a = np.where(zero, a0 if math.isfinite(a0) else 0.0, a)
        b = np.where(zero, b0 if math.isfinite(b0) else 0.0, b)
        cxy = (a - b) * ex * ey
        if qx % 2 == 0:
            cxy[:, -1] = 0.0
        if qy % 2 == 0:
            cxy[qy // 2, :] = 0.0
        g = scipy.fft.irfft2(
            np.stack([b + (a - b) * ex * ex, cxy, b + (a - b) * ey * ey]), s=(qy, qx), workers=1
        )
        py, px = grid
        dy = np.arange(-(ny - 1), ny)
        dx = np.arange(-(nx - 1), nx)
        emb = np.zeros((3, py, px))
        rows, cols = (dy % py)[:, None], (dx % px)[None, :]
        emb[:, rows, cols] = g[:, (dy % qy)[:, None], (dx % qx)[None, :]]
        self.kernel = scipy.fft.rfft2(emb, workers=1).real  # g is even: its DFT is real
        self.shape = shape
        self.grid = grid

    def __call__(self, t: NDArray) -> NDArray:
        ny, nx = self.shape
        e = np.zeros((2,) + self.grid)
        e[:, :ny, :nx] = t
        f = scipy.fft.rfft2(e, workers=1)
        gxx, gxy, gyy = self.kernel
        out = np.stack([gxx * f[0] + gxy * f[1], gxy * f[0] + gyy * f[1]])
        return scipy.fft.irfft2(out, s=self.grid, workers=1)[:, :ny, :nx]


def traction_to_displacement(
    traction: ArrayLike, pixel_um: float, model=None, *, periodic: bool = False
) -> NDArray[np.float64]:
    """The surface displacement (2, ny, nx) [µm] of a traction field on a grid (forward FTTC).

    Parameters
    ----------
    traction : array_like, shape (2, ny, nx)
        ``t_x, t_y`` [kPa], zero outside the grid.
    pixel_um : float
        Pixel size [µm].
    model : substrate model, optional
        Anything with ``fourier_kernel(k)``; default ``Layer()`` (SPEC §5).
    periodic : bool
        False (default): the aperiodic convolution with the band-limited
        kernel (the traction is zero outside the grid; the model that
        ``fttc(..., support=...)`` inverts). True: the periodic convolution
        on the grid itself, ``ũ = G̃ t̃`` per DFT mode with the k = 0 and
        Nyquist modes dropped (what ``fttc(..., pad="none")`` inverts
        exactly).

    Examples
    --------
    >>> import numpy as np
    >>> t = np.zeros((2, 16, 16)); t[0, 8, 6], t[0, 8, 10] = 1.0, -1.0
    >>> u = traction_to_displacement(t, 1.0)
    >>> bool(u[0, 8, 6] > 0 > u[0, 8, 10])          # the pulled points move inwards
    True
    """
    px = _pixel(pixel_um)
    t = _field(traction, "traction", "kPa")
    mod = _model(model)
    ny, nx = t.shape[1:]
    if periodic:
        spec = _spectrum(t, px, mod)
        return _back(spec, spec.A * spec.lon, spec.B * spec.tra)
    grid = _extend(t, "zero").shape[1:]
    return _Aperiodic((ny, nx), px, mod, grid)(t)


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
    spec: _Spectrum,
    op: _Aperiodic,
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

    def precond(r):
        e = np.zeros((2,) + spec.shape)
        e[:, :ny, :nx] = r
        f = scipy.fft.rfft2(e, workers=1)
        lon = spec.ex * f[0] + spec.ey * f[1]
        tra = -spec.ey * f[0] + spec.ex * f[1]
        return proj(_back(spec, pl * lon, pt * tra)[:, :ny, :nx])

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
    px = _pixel(pixel_um)
    u = _field(displacement, "displacement", "µm")
    org = _origin(origin)
    reg = _regularization(regularization)
    mod = _model(model)
    sup = _support(support, u.shape[1:])
    if sup is not None:
        tol = float(tol)
        if not (math.isfinite(tol) and tol > 0.0):
            raise ParameterError(f"tol = {tol!r}; expected a finite relative residual > 0")
        if int(max_iter) != max_iter or max_iter < 0:
            raise ParameterError(f"max_iter = {max_iter!r}; expected an integer >= 0")
    ny, nx = u.shape[1:]
    spec = _spectrum(_extend(u, pad), px, mod)
    scale = _lambda(1.0, px, mod)
    info: dict = {"model": repr(mod), "pad": pad, "grid": spec.shape}
    if isinstance(reg, str):
        alpha, curves = _choose(spec, scale, reg)
        info.update(selection=reg, **curves)
    else:
        alpha = reg
    lam2 = (alpha * scale) ** 2
    a, b = spec.A, spec.B
    with np.errstate(invalid="ignore", divide="ignore"):
        fa = np.where(spec.live, a / (a * a + lam2), 0.0)
        fb = np.where(spec.live, b / (b * b + lam2), 0.0)
    t = _back(spec, fa * spec.lon, fb * spec.tra)[:, :ny, :nx].copy()
    if sup is not None:
        if pad != "zero":  # the iteration lives on the zero-padded grid
            spec = _spectrum(_extend(u, "zero"), px, mod)
        op = _Aperiodic((ny, nx), px, mod, spec.shape)
        t, details = _constrained(u, t, spec, op, lam2, sup, tol, int(max_iter))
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


# -- comparison with the ground truth -----------------------------------------------------------


@dataclass(frozen=True)
class TFMComparison:
    """Recovered vs true traction measures (the output of :func:`compare`).

    Attributes
    ----------
    total_force, total_force_true : float
        ``∫|t| dA`` and ``Σ_k |f_C(k)|`` [nN] (with a mask: the FAs whose
        nearest pixel is in it).
    strain_energy, strain_energy_true : float
        ``½ ∫ t·u dA`` and ``CoupledResult.strain_energy`` [nN·µm] (NaN
        without a displacement field).
    contractile_moment, contractile_moment_true : float
        ``−tr M`` [nN·µm]; the true one with the FAs at their reference
        positions X, the frame of the displacement field (the pixel grid).
    contractile_moment_coupled : float
        ``CoupledResult.contractile_moment``, with the FAs where the coupled
        state has them (``√(1 + ε_A) X + u``): larger lever arms by the
        pre-stretch, smaller by the inward FA displacements.
    net_force : ndarray, shape (2,)
        ``∫ t dA`` [nN] of the (masked) recovered field.
    """

    total_force: float
    total_force_true: float
    strain_energy: float
    strain_energy_true: float
    contractile_moment: float
    contractile_moment_true: float
    contractile_moment_coupled: float
    net_force: NDArray[np.float64] = field(repr=False)

    @property
    def total_force_ratio(self) -> float:
        """Recovered / true total force."""
        return self.total_force / self.total_force_true

    @property
    def strain_energy_ratio(self) -> float:
        """Recovered / true strain energy."""
        return self.strain_energy / self.strain_energy_true

    @property
    def contractile_moment_ratio(self) -> float:
        """Recovered / true (reference-frame) contractile moment."""
        return self.contractile_moment / self.contractile_moment_true

    def as_dict(self) -> dict:
        """All fields and ratios as a flat dict of floats."""
        out = {
            k: float(getattr(self, k))
            for k in (
                "total_force", "total_force_true", "total_force_ratio",
                "strain_energy", "strain_energy_true", "strain_energy_ratio",
                "contractile_moment", "contractile_moment_true", "contractile_moment_ratio",
                "contractile_moment_coupled",
            )
        }  # fmt: skip
        out["net_force_x"], out["net_force_y"] = (float(v) for v in self.net_force)
        return out


def compare(
    traction_field: TractionField,
    coupled_result,
    displacement: ArrayLike | None = None,
    mask: ArrayLike | None = None,
) -> TFMComparison:
    """Recovered vs true total force, strain energy and contractile moment.

    Parameters
    ----------
    traction_field : TractionField
        From :func:`fttc`.
    coupled_result : cellase.CoupledResult
        The ground truth (FA forces f_C, substrate energy, FA positions).
    displacement : array_like, shape (2, ny, nx), optional
        The displacement for the strain energy [µm]; default the field the
        tractions came from.
    mask : array_like of bool, shape (ny, nx), optional
        Integrate the recovered field over these pixels only (e.g. the cell
        outline grown by a few µm); the true total force then counts the FAs
        whose nearest pixel is in the mask. The true energy and moments are
        always the whole cell's.

    Returns
    -------
    TFMComparison

    Notes
    -----
    ``coupled_result`` may be anything with ``fa_forces_cell`` (n, 2) [nN],
    ``substrate.positions`` (n, 2) [µm], ``strain_energy`` [nN·µm] and
    ``contractile_moment`` [nN·µm] (e.g. a bound substrate and its loads).

    Examples
    --------
    >>> import numpy as np
    >>> from types import SimpleNamespace
    >>> from cellase.substrate import Layer
    >>> f = np.array([[5.0, 0.0], [-5.0, 0.0]])          # nN, the cell pulls inwards
    >>> sub = Layer().bind([[-10.0, 0.0], [10.0, 0.0]], orientations=f)
    >>> truth = SimpleNamespace(fa_forces_cell=f, substrate=sub, contractile_moment=100.0,
    ...                         strain_energy=sub.energy(sub.fa_displacements(f)))
    >>> y, x = np.mgrid[-80:80, -80:80] * 0.5
    >>> u = np.moveaxis(sub.surface_displacement(np.stack([x, y], axis=-1), f), -1, 0)
    >>> c = compare(fttc(u, 0.5, origin=(-40.0, -40.0), support="fov"), truth)
    >>> round(c.strain_energy_ratio, 2), round(c.contractile_moment_ratio, 2)
    (0.93, 1.0)
    """
    if not isinstance(traction_field, TractionField):
        raise ParameterError(
            f"traction_field is a {type(traction_field).__name__}; expected a TractionField "
            "(from fttc)"
        )
    tf = traction_field
    m = _mask(mask, tf.shape)
    if m is not None:
        tf = tf.masked(m)
    f = np.asarray(coupled_result.fa_forces_cell, dtype=float)
    x_ref = np.asarray(coupled_result.substrate.positions, dtype=float)
    mags = np.linalg.norm(f, axis=1)
    if m is not None:
        ij = np.rint((x_ref - np.asarray(tf.origin)) / tf.pixel_um).astype(int)[:, ::-1]
        ny, nx = tf.shape
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < ny) & (ij[:, 1] >= 0) & (ij[:, 1] < nx)
        inside = np.zeros(len(f), bool)
        inside[ok] = m[ij[ok, 0], ij[ok, 1]]
        mags = mags[inside]
    u = displacement if displacement is not None else traction_field.displacement
    energy = math.nan if u is None else tf.strain_energy(u)
    return TFMComparison(
        total_force=tf.total_force(),
        total_force_true=float(mags.sum()),
        strain_energy=energy,
        strain_energy_true=float(coupled_result.strain_energy),
        contractile_moment=tf.contractile_moment,
        contractile_moment_true=float(-np.trace(first_moment(x_ref, f))),
        contractile_moment_coupled=float(coupled_result.contractile_moment),
        net_force=tf.net_force,
    )
