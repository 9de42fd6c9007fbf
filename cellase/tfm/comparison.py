"""FTTC against the ground truth: :func:`compare` and :class:`TFMComparison`.

Recovered total force, strain energy and contractile moment against the
exact FA forces of a coupled run (:class:`cellase.CoupledResult`); the
definitions: the module docstring of :mod:`cellase.tfm.fttc`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError
from .traction import TractionField, check_mask, first_moment

__all__ = ["TFMComparison", "compare"]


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
        From :func:`~cellase.tfm.fttc.fttc`.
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
    >>> from cellase.tfm.fttc import fttc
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
    m = check_mask(mask, tf.shape)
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
