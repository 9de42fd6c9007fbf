"""A traction field on a pixel grid and its measures (:class:`TractionField`).

The output of :func:`cellase.tfm.fttc.fttc`: total force, net force,
strain energy, first (dipole) and contractile moments (the one definition
of the first moment of point forces, :func:`first_moment`, lives in
:mod:`cellase.substrate.base`: ``CoupledResult.dipole_moment`` uses it
too). Definitions and the grid convention: the module docstring of
:mod:`cellase.tfm.fttc`. Units: µm,
kPa (= nN/µm²), nN, nN·µm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..checks import check_positive
from ..errors import ParameterError
from ..substrate.base import first_moment

__all__ = ["TractionField", "first_moment"]


# -- validation ----------------------------------------------------------------------------


def check_pixel(pixel_um: float) -> float:
    """The pixel size Δ [µm] as a float (or raise): finite and > 0.

    Examples
    --------
    >>> check_pixel(0.229)
    0.229
    """
    return check_positive(pixel_um, "pixel_um", "µm")


def check_origin(origin: ArrayLike) -> tuple[float, float]:
    """The centre of pixel (0, 0) ``(x0, y0)`` [µm] as floats (or raise).

    Parameters
    ----------
    origin : (float, float)

    Returns
    -------
    (float, float)

    Raises
    ------
    ParameterError
        Not a pair of numbers, or not finite.

    Examples
    --------
    >>> check_origin((1, -2.5))
    (1.0, -2.5)
    """
    try:
        ox, oy = (float(v) for v in origin)
    except (TypeError, ValueError):
        raise ParameterError(f"origin = {origin!r} must be (x0, y0) in µm") from None
    if not (math.isfinite(ox) and math.isfinite(oy)):
        raise ParameterError(f"origin = {origin!r}; expected finite coordinates [µm]")
    return ox, oy


def check_field(
    values: ArrayLike, name: str, unit: str, shape: tuple[int, int] | None = None
) -> NDArray[np.float64]:
    """A (2, ny, nx) finite float array (ny, nx ≥ 2), else ParameterError naming it.

    Parameters
    ----------
    values : array_like, shape (2, ny, nx)
        A vector field on the pixel grid (component 0 = x, 1 = y).
    name, unit : str
        Its name and unit in the error messages.
    shape : (ny, nx), optional
        The grid it must have (that of the traction field).

    Returns
    -------
    ndarray, shape (2, ny, nx)

    Examples
    --------
    >>> check_field(np.zeros((2, 3, 4)), "traction", "kPa").shape
    (2, 3, 4)
    >>> check_field(np.zeros((3, 4)), "traction", "kPa")
    Traceback (most recent call last):
    ...
    cellase.errors.ParameterError: traction has shape (3, 4); expected (2, ny, nx) ...
    """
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


def check_mask(mask: ArrayLike | None, shape: tuple[int, int]) -> NDArray[np.bool_] | None:
    """A boolean pixel mask of shape ``shape`` (ny, nx) (or raise); None stays None.

    Examples
    --------
    >>> check_mask(np.ones((2, 3), bool), (2, 3)).shape
    (2, 3)
    """
    if mask is None:
        return None
    m = np.asarray(mask)
    if m.shape != tuple(shape) or m.dtype != bool:
        raise ParameterError(
            f"mask has shape {m.shape} and dtype {m.dtype}; expected a boolean array of "
            f"shape {tuple(shape)} (ny, nx) like the traction field"
        )
    return m


# -- the traction field --------------------------------------------------------------------


@dataclass
class TractionField:
    """A traction field on a pixel grid (the output of :func:`~cellase.tfm.fttc.fttc`).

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
        The dimensionless α used (NaN when not from
        :func:`~cellase.tfm.fttc.fttc`).
    lambda_ : float
        The absolute Tikhonov parameter λ = α · B(π/Δ) [µm³/nN].
    info : dict
        Details of the recovery (``model``, ``pad``, ``grid`` of the FFT,
        and for ``"gcv"``/``"lcurve"`` the curves over
        :data:`~cellase.tfm.fttc.ALPHA_GRID`).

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
        self.pixel_um = check_pixel(self.pixel_um)
        self.origin = check_origin(self.origin)
        self.traction = check_field(self.traction, "traction", "kPa")
        if self.displacement is not None:
            self.displacement = check_field(self.displacement, "displacement", "µm", self.shape)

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
        m = check_mask(mask, self.shape)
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
        m = check_mask(mask, self.shape)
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
            u = check_field(displacement, "displacement", "µm", self.shape)
        work = np.einsum("cij,cij->ij", self.traction, u)
        m = check_mask(mask, self.shape)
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
        depend on the origin. ``first_moment(self.points, t Δ², centre)``,
        summed separably on the grid: ``M_xj = Σ_col (x − c_x) Σ_row t_j Δ²``
        and ``M_yj = Σ_row (y − c_y) Σ_col t_j Δ²``.

        Examples
        --------
        >>> import numpy as np
        >>> t = np.random.default_rng(0).normal(size=(2, 5, 6))
        >>> tf = TractionField(t, pixel_um=0.5, origin=(1.0, -2.0))
        >>> forces = t.reshape(2, -1).T * tf.pixel_area
        >>> ref = first_moment(tf.points.reshape(-1, 2), forces, tf.centre)
        >>> bool(np.allclose(tf.dipole_moment, ref, rtol=1e-12, atol=1e-14))
        True
        """
        x, y = self.axes_um()
        c = self.centre
        along_x = self.traction.sum(axis=1) @ (x - c[0])  # (2,): Σ (x − c_x) t_j
        along_y = self.traction.sum(axis=2) @ (y - c[1])
        return np.stack([along_x, along_y]) * self.pixel_area

    @property
    def contractile_moment(self) -> float:
        """``−tr M`` [nN·µm]: positive for a cell that pulls inwards."""
        return float(-np.trace(self.dipole_moment))
