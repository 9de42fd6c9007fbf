r"""The half-space's Boussinesq–Cerruti kernel: point loads and their far field.

Tangential surface point load on a linear elastic half-space,
μ = E / (2(1 + ν)):

.. math::  G_{ij}(x) = \frac{1+\nu}{\pi E}\Big[\frac{(1-\nu)\,\delta_{ij}}{r}
           + \frac{\nu\,x_i x_j}{r^3}\Big]
           = \frac{1}{2\pi\mu r}\big[(1-\nu)\,\delta_{ij} + \nu\,\hat x_i \hat x_j\big],

written with μ and ν so that ν = ½ (incompressible) is exact. It is
homogeneous of degree −1, ``G(x) = g(x̂) / r``; the exact integrals over the
FAs' elliptic patches that this allows are in :mod:`cellase.substrate.patches`.

Far from a patch, its uniform load is taken as a point load at the centre
plus its quadrupole (second-moment) term, :func:`point_quadrupole` (exact to
third order, as the odd moments of the ellipse vanish).

Offsets ``dx`` in µm, moduli in kPa, forces in nN, kernels in µm/nN.
The models are :mod:`cellase.substrate.analytic`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["cerruti_apply", "cerruti_kernel", "point_quadrupole", "second_moments"]


def cerruti_kernel(dx: NDArray, mu: float, nu: float) -> NDArray:
    """Boussinesq–Cerruti point kernel (…, 2, 2) [µm/nN] at offsets dx (…, 2), r > 0.

    Parameters
    ----------
    dx : ndarray, shape (..., 2)
        Offsets from the point load [µm], none zero (not checked).
    mu, nu : float
        Shear modulus [kPa] and Poisson's ratio.

    Returns
    -------
    ndarray, shape (..., 2, 2)

    Examples
    --------
    >>> import numpy as np
    >>> g = cerruti_kernel(np.array([1.0, 0.0]), mu=2.332, nu=0.4993)
    >>> g.round(5).tolist()          # along x: 1/(2πμr); across: (1 − ν)/(2πμr)
    [[0.06825, 0.0], [0.0, 0.03417]]
    """
    r2 = dx[..., 0] ** 2 + dx[..., 1] ** 2
    r = np.sqrt(r2)
    c = 1.0 / (2.0 * np.pi * mu * r)
    t = nu * c / r2
    out = np.empty(dx.shape[:-1] + (2, 2))
    out[..., 0, 0] = (1.0 - nu) * c + t * dx[..., 0] ** 2
    out[..., 1, 1] = (1.0 - nu) * c + t * dx[..., 1] ** 2
    out[..., 0, 1] = out[..., 1, 0] = t * dx[..., 0] * dx[..., 1]
    return out


def cerruti_apply(dx: NDArray, f: NDArray, mu: float, nu: float, weight) -> NDArray:
    """``weight · G(dx) f`` (…, 2) without forming the 2×2 kernels; 0 where weight is 0.

    ``dx`` (…, 2) [µm], ``f`` [nN] broadcastable to it, ``weight``
    broadcastable to ``dx[..., 0]``; pairs of weight 0 may have r = 0.
    ``mu`` [kPa], ``nu``: the half-space. Returns displacements [µm].

    Examples
    --------
    >>> import numpy as np
    >>> dx = np.array([[1.0, 0.0], [0.0, 0.0]])      # the second pair is masked out
    >>> u = cerruti_apply(dx, np.array([1.0, 0.0]), 2.332, 0.4993, np.array([1.0, 0.0]))
    >>> u[:, 0].round(5).tolist()
    [0.06825, 0.0]
    """
    r2 = dx[..., 0] ** 2 + dx[..., 1] ** 2
    weight = np.broadcast_to(weight, r2.shape)
    live = weight != 0.0
    r2 = np.where(live, r2, 1.0)
    inv_r = 1.0 / np.sqrt(r2)
    c = weight * inv_r / (2.0 * np.pi * mu)
    dot = nu * (dx[..., 0] * f[..., 0] + dx[..., 1] * f[..., 1]) / r2
    out = np.empty(np.broadcast_shapes(dx.shape, np.shape(f)))
    out[..., 0] = c * ((1.0 - nu) * f[..., 0] + dot * dx[..., 0])
    out[..., 1] = c * ((1.0 - nu) * f[..., 1] + dot * dx[..., 1])
    return out


def second_moments(ang: NDArray, a: float, b: float, loads: NDArray) -> dict[str, NDArray]:
    """Per-FA data of the quadrupole term: M = R diag(a², b²)/4 Rᵀ, f and M f.

    Parameters
    ----------
    ang : ndarray, shape (n,)
        Major-axis angles of the patches [rad].
    a, b : float
        Semi-axes [µm].
    loads : ndarray, shape (n, 2)
        FA loads f [nN].

    Returns
    -------
    dict of ndarray, shape (n,)
        ``mxx, mxy, myy, trm`` (M [µm²] and its trace), ``fx, fy`` and
        ``mfx, mfy`` (M f), as :func:`point_quadrupole` takes them.

    Examples
    --------
    >>> import numpy as np
    >>> mom = second_moments(np.zeros(1), 1.0, 0.5, np.array([[1.0, 0.0]]))
    >>> float(mom["mxx"][0]), float(mom["myy"][0])      # a²/4, b²/4
    (0.25, 0.0625)
    """
    c, s = np.cos(ang), np.sin(ang)
    mxx = (a * a * c * c + b * b * s * s) / 4.0
    myy = (a * a * s * s + b * b * c * c) / 4.0
    mxy = (a * a - b * b) * c * s / 4.0
    fx, fy = loads[:, 0], loads[:, 1]
    return {
        "mxx": mxx, "mxy": mxy, "myy": myy, "trm": np.full_like(mxx, (a * a + b * b) / 4.0),
        "fx": fx, "fy": fy, "mfx": mxx * fx + mxy * fy, "mfy": mxy * fx + myy * fy,
    }  # fmt: skip


def point_quadrupole(
    dx: NDArray,
    dy: NDArray,
    mom: dict[str, NDArray],
    mu: float,
    nu: float,
    extra: tuple[NDArray, NDArray] | None = None,
    reduce: bool = False,
) -> tuple[NDArray, NDArray]:
    r"""Half-space displacement (ux, uy) per pair of a patch load as point + quadrupole.

    ``u = G(X) f + ½ M_ab ∂_a∂_b G(X) f`` with ``G f = [(1 − ν) f/r + ν X (X·f)/r³]/(2πμ)``:
    ``½ M:∇∇(1/r) = (3 X·MX − r² tr M)/(2r⁵)`` and
    ``½ M:∇∇(X s/r³) = Mf/r³ − 3 s MX/r⁵ − 3 X (f·MX)/r⁵ − (3/2) X s trM/r⁵
    + (15/2) X s (X·MX)/r⁷`` (s = X·f). Pairs with r = 0 give 0.

    ``extra = (c_iso, c_xx)``: a further kernel ``c_iso I + c_xx X Xᵀ`` per pair
    (the layer's ΔG at the patch centre). ``reduce``: sum over the last axis (FAs).

    ``dx, dy`` [µm]: offsets of the points from the patch centres, (m, n)
    with the FAs along the last axis; ``mom`` from :func:`second_moments`;
    ``mu`` [kPa], ``nu``: the half-space. Returns ``(ux, uy)`` [µm].

    Examples
    --------
    >>> import numpy as np
    >>> mom = second_moments(np.zeros(1), 1.0, 0.5, np.array([[1.0, 0.0]]))
    >>> ux, uy = point_quadrupole(np.array([[50.0]]), np.array([[0.0]]), mom, 2.332, 0.4993,
    ...                           reduce=True)
    >>> ux.round(6).tolist(), uy.tolist()
    ([0.001365], [0.0])
    """
    r2 = dx * dx + dy * dy
    zero = r2 == 0.0
    if np.any(zero):
        r2 = np.where(zero, np.inf, r2)
    ir2 = 1.0 / r2
    fx, fy = mom["fx"], mom["fy"]
    mxx, mxy, myy, trm = mom["mxx"], mom["mxy"], mom["myy"], mom["trm"]
    mx = mxx * dx + mxy * dy  # M X
    my = mxy * dx + myy * dy
    xmx = dx * mx + dy * my
    sdot = dx * fx + dy * fy
    fmx = fx * mx + fy * my
    c = np.sqrt(ir2) * (1.0 / (2.0 * np.pi * mu))
    # isotropic part: (1 − ν) f [1/r + (3 X·MX − r² trM)/(2 r⁵)]
    iso = (1.0 - nu) * c * (1.0 + (1.5 * xmx * ir2 - 0.5 * trm) * ir2)
    # ν X s / r³ part and its quadrupole
    c3 = nu * c * ir2
    along = c3 * (sdot - (3.0 * fmx + 1.5 * sdot * trm) * ir2 + 7.5 * sdot * xmx * ir2 * ir2)
    across = -3.0 * c3 * sdot * ir2
    if extra is not None:
        iso = iso + extra[0]
        along = along + extra[1] * sdot
    if not reduce:
        ux = iso * fx + along * dx + across * mx + c3 * mom["mfx"]
        uy = iso * fy + along * dy + across * my + c3 * mom["mfy"]
        return ux, uy
    ux = iso @ fx + c3 @ mom["mfx"] + np.einsum("ij,ij->i", along, dx)
    uy = iso @ fy + c3 @ mom["mfy"] + np.einsum("ij,ij->i", along, dy)
    ux += np.einsum("ij,ij->i", across, mx)
    uy += np.einsum("ij,ij->i", across, my)
    return ux, uy
