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
third order, as the odd moments of the ellipse vanish); :class:`QuadrupoleSum`
sums that field over all FAs at many points (the dense part of a bound
substrate's surface field), the same values in about 2/3 of the time.

Offsets ``dx`` in µm, moduli in kPa, forces in nN, kernels in µm/nN.
The models are :mod:`cellase.substrate.analytic`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "QuadrupoleSum",
    "cerruti_apply",
    "cerruti_kernel",
    "point_quadrupole",
    "second_moments",
]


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


class QuadrupoleSum:
    r"""The dense far field at many points: Σ over all FAs of point load + quadrupole.

    The same field as ``point_quadrupole(dx, dy, mom, mu, nu, extra, reduce=True)``
    over every (point, FA) pair, the algebra regrouped into ~50 passes over a
    block of work arrays (reused from block to block) instead of ~80 over
    fresh ones, and the layer's table read once per pair as one complex value
    and slope: ~35 ns per pair instead of ~47 (one core), the same values to
    round-off (``tests/test_substrate.py``). With ``X`` = point − FA centre,
    ``s = 1/r``, ``q = X·MX / r²``, ``σ = X·f`` and ``φ = Mf·X``:

    .. math::  u = \sum_k\; (1-\nu)\,c\,\alpha\, f + \nu c\,[\,s^3\, Mf + \beta X
               - 3\gamma\, MX\,] + c_{iso} f + c_{xx} X\sigma,

    ``c = 1/(2πμ)``, ``α = s (1 + s² (1.5 q − tr M/2))``,
    ``β = s³ (σ (1 + s² (7.5 q − 1.5 tr M)) − 3 φ s²)``, ``γ = s⁵ σ``; the
    sums ``Σ α f`` and ``Σ s³ Mf`` are matrix products.

    ``radial``: the layer's ΔG at the patch centre, ``c_iso I + c_xx X Xᵀ``, as
    :class:`~cellase.substrate.Layer` tabulates it, ``(F0, F2, scale, h, far,
    rho_max)``: ``F0, F2`` on the uniform grid ρ = r/h ∈ [0, rho_max], linearly
    interpolated as the model's per-pair ``_smooth_centre`` does,
    ``c_iso = scale (F₀ + F₂)``, ``c_xx r² = −2 scale F₂`` (scale = 1/(4πμh)),
    and beyond rho_max ``F₀ = far[0]/ρ``, ``F₂ = far[1]/ρ``.

    Parameters
    ----------
    pos : ndarray, shape (n, 2)
        FA (patch) centres [µm].
    mom : dict
        From :func:`second_moments` (the loads f [nN] and the patch moments).
    mu, nu : float
        Shear modulus [kPa] and Poisson's ratio of the half-space.
    radial : tuple, optional
        ``(F0, F2, scale, h, far, rho_max)``, see above.
    block : int
        Points per block (the work arrays are ``block × n``).

    Examples
    --------
    >>> import numpy as np
    >>> mom = second_moments(np.zeros(1), 1.0, 0.5, np.array([[1.0, 0.0]]))
    >>> u, *_ = QuadrupoleSum(np.zeros((1, 2)), mom, 2.332, 0.4993).block(np.array([[50.0, 0.0]]))
    >>> u.round(6).tolist()
    [[0.001365, 0.0]]
    """

    def __init__(
        self,
        pos: NDArray,
        mom: dict[str, NDArray],
        mu: float,
        nu: float,
        radial: tuple | None = None,
        block: int = 64,
    ):
        n = len(pos)
        k0 = 1.0 / (2.0 * np.pi * mu)
        self.size = int(block)
        self._px, self._py = np.ascontiguousarray(pos[:, 0]), np.ascontiguousarray(pos[:, 1])
        self._k_iso = (1.0 - nu) * k0
        self._k_w = nu * k0
        self._fx, self._fy = mom["fx"], mom["fy"]
        self._mfx3, self._mfy3 = 3.0 * mom["mfx"], 3.0 * mom["mfy"]
        self._mxx, self._myy, self._mxy2 = mom["mxx"], mom["myy"], 2.0 * mom["mxy"]
        self._mxx3, self._myy3, self._mxy3 = 3.0 * mom["mxx"], 3.0 * mom["myy"], -3.0 * mom["mxy"]
        self._htrm, self._trm15 = 0.5 * mom["trm"], 1.5 * mom["trm"]
        self._f = self._k_iso * np.stack([mom["fx"], mom["fy"]], axis=1)
        self._mf = np.stack([mom["mfx"], mom["mfy"]], axis=1)
        self._work = np.empty((10, self.size, n))
        self._radial = None
        if radial is not None:
            f0t, f2t, scale, h, far, rho_max = radial
            # value + slope of each linear piece, c_iso / k_iso and c_xx r² as one complex table
            iso = (scale / self._k_iso) * (f0t + f2t)
            cxx = -2.0 * scale * f2t
            val = iso[:-1] + 1j * cxx[:-1]
            slope = (iso[1:] - iso[:-1]) + 1j * (cxx[1:] - cxx[:-1])
            self._radial = (val, slope, len(f0t), (len(f0t) - 1) / (rho_max * h), radial)
            self._index = np.empty((self.size, n), np.intp)
            self._cwork = np.empty((2, self.size, n), complex)

    def block(self, x: NDArray) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """``(u (m, 2), dx, dy, r2)`` at up to ``size`` points ``x`` (m, 2) [µm].

        ``dx, dy, r2`` (m, n) are the offsets from the FA centres and r²; they
        are views into work arrays that the next call overwrites.
        """
        m = len(x)
        dx, dy, r2, ir2, s, t1, t2, t3, t4, t5 = self._work[:, :m]
        np.subtract(x[:, 0, None], self._px, out=dx)
        np.subtract(x[:, 1, None], self._py, out=dy)
        np.multiply(dx, dx, out=t1)
        np.multiply(dy, dy, out=t2)
        np.add(t1, t2, out=r2)
        with np.errstate(divide="ignore"):
            np.divide(1.0, r2, out=ir2)
        if not r2.min() > 0.0:  # a point on an FA centre: no point load there
            ir2[r2 == 0.0] = 0.0
        np.sqrt(ir2, out=s)
        # q = X·MX / r² = (mxx dx² + myy dy² + 2 mxy dx dy) / r²
        t1 *= self._mxx
        t2 *= self._myy
        t1 += t2
        np.multiply(dx, dy, out=t2)
        t2 *= self._mxy2
        t1 += t2
        t1 *= ir2
        # σ = X·f ; 3 φ s² = 3 (Mf)·X / r²
        np.multiply(dx, self._fx, out=t2)
        np.multiply(dy, self._fy, out=t3)
        t2 += t3
        np.multiply(dx, self._mfx3, out=t3)
        np.multiply(dy, self._mfy3, out=t4)
        t3 += t4
        t3 *= ir2
        # α = s (1 + s² (1.5 q − tr M / 2)) (+ c_iso / k_iso)
        np.multiply(t1, 1.5, out=t4)
        t4 -= self._htrm
        t4 *= ir2
        t4 += 1.0
        t4 *= s
        if self._radial is not None:
            self._centre_table(r2, ir2, s, t4, t5)
        u = t4 @ self._f
        # ν c s³, then its Mf term
        s *= ir2
        s *= self._k_w
        u += s @ self._mf
        # along X: ν c β (+ c_xx σ)
        t1 *= 7.5
        t1 -= self._trm15
        t1 *= ir2
        t1 += 1.0
        t1 *= t2
        t1 -= t3
        t1 *= s
        if self._radial is not None:
            np.multiply(t5, t2, out=t3)
            t1 += t3
        # ν c γ = ν c s⁵ σ; the MX term −3 ν c γ MX folded into the X and Y sums
        t2 *= s
        t2 *= ir2
        np.multiply(t2, self._mxx3, out=t3)
        np.subtract(t1, t3, out=t3)
        np.multiply(t2, self._myy3, out=t4)
        np.subtract(t1, t4, out=t4)
        t2 *= self._mxy3
        u[:, 0] += np.einsum("ij,ij->i", t3, dx)
        u[:, 0] += np.einsum("ij,ij->i", t2, dy)
        u[:, 1] += np.einsum("ij,ij->i", t2, dx)
        u[:, 1] += np.einsum("ij,ij->i", t4, dy)
        return u, dx, dy, r2

    def _centre_table(self, r2, ir2, s, iso, cxx) -> None:
        """iso += c_iso / k_iso; cxx = c_xx (the radial kernel, linear in ρ)."""
        val, slope, n_tab, zscale, (f0t, f2t, scale, h, far, rho_max) = self._radial
        m = len(r2)
        z = cxx  # work array until the end
        j = self._index[:m]
        tv, dv = self._cwork[:, :m]
        np.multiply(r2, s, out=z)  # r
        beyond = None
        if z.max() * zscale >= n_tab - 1:  # past the table (ρ ≥ ρ_max): as _smooth_centre
            rho = z * (1.0 / h)
            beyond = rho > rho_max
            np.minimum(rho, rho_max, out=z)
            z *= (n_tab - 1) / rho_max
            np.copyto(j, z, casting="unsafe")
            np.minimum(j, n_tab - 2, out=j)
        else:
            z *= zscale
            np.copyto(j, z, casting="unsafe")
        z -= j
        np.take(val, j, out=tv, mode="clip")
        np.take(slope, j, out=dv, mode="clip")
        dv.view(float).reshape(m, -1, 2)[...] *= z[..., None]
        dv += tv
        if beyond is not None and np.any(beyond):  # there F₀ = far[0]/ρ, F₂ = far[1]/ρ
            rr = np.maximum(rho[beyond], rho_max)
            f0, f2 = far[0] / rr, far[1] / rr
            dv[beyond] = (scale / self._k_iso) * (f0 + f2) - 2j * scale * f2
        iso += dv.real
        np.multiply(dv.imag, ir2, out=cxx)
