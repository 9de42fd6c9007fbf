r"""The finite layer (thickness h, bonded to a rigid base): Fourier kernel and ΔG.

Fourier kernel of the surface displacement under surface traction, split
into longitudinal (along k) and transverse parts,
``G̃ = A(k) k̂k̂ + B(k) (I − k̂k̂)``:

.. math::  B = \frac{\tanh kh}{\mu k},\qquad
           A = \frac{2(1-\nu^2)}{E\,k\,\gamma},\qquad
           \gamma = \frac{(3-4\nu)\cosh^2 kh + (1-2\nu)^2 + (kh)^2}
                         {(3-4\nu)\sinh kh\,\cosh kh + kh}

(the kernel of finite-thickness Fourier-transform traction cytometry: del
Álamo et al., PNAS 104, 13343 (2007); Trepat et al., Nat. Phys. 5, 426
(2009), supplement). Checked here against the plane-strain Navier solution
of a bonded layer (``tests/test_substrate.py``); for kh → ∞ it tends to the
half-space kernel ``2(1+ν)/(E k³) [k² δ − ν k k]`` (Butler et al., Am. J.
Physiol. Cell 282, C595 (2002)), i.e. ``A = (1 − ν)/(μk)``, ``B = 1/(μk)``.
For kh → 0 both tend to ``h/μ`` (1/γ ≈ kh/(1 − ν)): a uniform traction
shears the layer uniformly. :meth:`Layer.fourier_kernel` and
:meth:`HalfSpace.fourier_kernel` return ``(A, B)`` [µm³/nN] for
``ũ = G̃ t̃``, ``f̃(k) = ∫ f(x) e^{−ik·x} d²x``; the layer's γ is computed in
one place (:func:`layer_parts`, overflow-free), shared with ΔG below.

In real space, by the angular integrals of ``e^{ik·x}`` and ``k̂k̂ e^{ik·x}``
(Hankel transforms of order 0 and 2),

.. math::  G(x) = \frac{1}{4\pi}\int_0^\infty \big[(A + B) J_0(kr)\,I
           - (A - B) J_2(kr)\,(2\hat x\hat x - I)\big]\,k\,dk .

The layer kernel is computed as the half-space kernel plus the correction
``ΔG = G_layer − G_half-space``, whose Fourier kernel decays exponentially
in kh, so ΔG is smooth (finite at r = 0), varies on the scale h and tends
to −G_half-space for r ≫ h (the layer's own kernel decays exponentially
there). With q = kh, ρ = r/h:

.. math::  \Delta G = \frac{1}{4\pi\mu h}\big[F_0(\rho)\,I - F_2(\rho)\,(2\hat x\hat x - I)\big],
           \quad F_n(\rho) = \int_0^\infty f_n(q)\,J_n(q\rho)\,dq,

``f₀ = (1 − ν)(1/γ − 1) + tanh q − 1``, ``f₂ = (1 − ν)(1/γ − 1) − tanh q + 1``.
``F_n`` is tabulated once per ν (``f_n(0) e^{−2q}`` is transformed in closed
form, the smooth rest by composite Gauss–Legendre quadrature; spline on
0 ≤ ρ ≤ ``RHO_MAX``, beyond which ΔG = −G_half-space to round-off). The
models (:mod:`cellase.substrate.analytic`) keep the singular half-space
part's exact patch treatment and average ΔG over both patches with a
4-point rule (error O((a/h)⁴)).

Lengths in µm, moduli in kPa, kernels in µm/nN (Fourier: µm³/nN).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
import scipy.special as sps
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline

from .cerruti import cerruti_kernel
from .patches import gauss_legendre

__all__ = ["RHO_MAX", "layer_correction", "layer_parts"]

#: The layer correction is tabulated for 0 ≤ r/h ≤ RHO_MAX (beyond: ΔG = −G_half-space).
RHO_MAX = 50.0


def layer_parts(q: NDArray, nu: float, per_q: bool = False) -> tuple[NDArray, NDArray]:
    r"""The layer's Fourier kernel at q = kh ≥ 0 as ``(1/γ, tanh q)`` (the one γ formula).

    ``μk A = (1 − ν)/γ`` and ``μk B = tanh q`` (module docstring). Multiplying
    the numerator and denominator of 1/γ by sech² q keeps it overflow-free:

    .. math::  \frac{1}{\gamma} = \frac{(3-4\nu)\tanh q + q\,\mathrm{sech}^2 q}
               {(3-4\nu) + \big((1-2\nu)^2 + q^2\big)\,\mathrm{sech}^2 q}

    (the denominator is ≥ 1 for ν ≤ ½). ``per_q=True`` returns both divided by
    q — then ``μA/h = (1 − ν)/(qγ)`` and ``μB/h = tanh(q)/q``, finite at q = 0
    (both → 1 there: 1/γ ≈ q/(1 − ν) for small q). From q = 350 on the sech²
    terms (< 1e-303) are dropped.

    Examples
    --------
    >>> import numpy as np
    >>> inv_gamma, th = layer_parts(np.array([0.0, 400.0]), 0.4993)
    >>> inv_gamma.tolist(), th.tolist()     # no response at q = 0, the half-space's far out
    ([0.0, 1.0], [0.0, 1.0])
    """
    th = np.tanh(q)
    qc = np.minimum(q, 350.0)
    sech2 = np.where(q < 350.0, 1.0 / np.cosh(qc) ** 2, 0.0)
    if per_q:
        th = np.where(q > 0.0, th / np.where(q > 0.0, q, 1.0), 1.0)
        lin = sech2
    else:
        lin = qc * sech2
    inv_gamma = ((3 - 4 * nu) * th + lin) / ((3 - 4 * nu) + ((1 - 2 * nu) ** 2 + qc * qc) * sech2)
    return inv_gamma, th


def correction_spectra(q: NDArray, nu: float) -> tuple[NDArray, NDArray]:
    """f₀, f₂ (layer minus half-space Fourier kernels × μk) at q = kh > 0, overflow-free.

    The integrands of the Hankel transforms F₀, F₂ (module docstring).
    """
    inv_gamma, th = layer_parts(q, nu)
    lon = (1.0 - nu) * (inv_gamma - 1.0)
    return lon + th - 1.0, lon - th + 1.0


@lru_cache(maxsize=8)
def correction_splines(nu: float) -> tuple[CubicSpline, CubicSpline]:
    """Splines of F₀(ρ), F₂(ρ) on 0 ≤ ρ ≤ RHO_MAX (module docstring); cached per ν."""
    f00, f20 = -(2.0 - nu), nu  # f₀(0), f₂(0)
    # composite Gauss–Legendre on q ∈ [0, 20] (the remainder decays like q² e^{−2q})
    width, order = 0.05, 8
    xg, wg = gauss_legendre(order)
    edges = np.arange(0.0, 20.0, width)
    q = (edges[:, None] + 0.5 * width * (xg + 1.0)).ravel()
    wq = np.tile(0.5 * width * wg, len(edges))
    f0, f2 = correction_spectra(q, nu)
    e2 = np.exp(-2.0 * q)
    r0 = (f0 - f00 * e2) * wq
    r2 = (f2 - f20 * e2) * wq
    # spline nodes: Δρ = 0.02 up to ρ = 5, 0.05 beyond (F is ~1/ρ plus a decaying part there)
    rho = np.concatenate([np.linspace(0.0, 5.0, 251), np.arange(5.05, RHO_MAX + 1e-9, 0.05)])
    F0 = np.empty_like(rho)
    F2 = np.empty_like(rho)
    for i in range(0, len(rho), 256):
        z = np.outer(rho[i : i + 256], q)
        j0 = sps.j0(z)
        with np.errstate(invalid="ignore", divide="ignore"):
            j2 = np.where(z > 1e-8, 2.0 * sps.j1(z) / np.where(z > 0, z, 1.0) - j0, z * z / 8.0)
        F0[i : i + 256] = j0 @ r0
        F2[i : i + 256] = j2 @ r2
    sq = np.sqrt(4.0 + rho**2)
    F0 += f00 / sq  # ∫ e^{−2q} J₀(qρ) dq = 1/√(4 + ρ²)
    F2 += f20 * rho**2 / ((sq + 2.0) ** 2 * sq)  # ∫ e^{−2q} J₂(qρ) dq
    return CubicSpline(rho, F0), CubicSpline(rho, F2)


@lru_cache(maxsize=8)
def correction_grid(nu: float) -> tuple[NDArray, NDArray]:
    """F₀, F₂ on the uniform grid ρ = 0, Δ, …, RHO_MAX (Δ = 1e-3), for fast lookup.

    Sampled from :func:`correction_splines`; cached per ν, read-only.
    """
    s0, s2 = correction_splines(nu)
    rho = np.linspace(0.0, RHO_MAX, int(round(RHO_MAX / 1e-3)) + 1)
    f0, f2 = s0(rho), s2(rho)
    for arr in (f0, f2):
        arr.setflags(write=False)
    return f0, f2


def layer_correction(dx: NDArray, mu: float, nu: float, h: float) -> NDArray:
    """ΔG = G_layer − G_half-space (…, 2, 2) [µm/nN] at offsets dx (…, 2); smooth at 0.

    Parameters
    ----------
    dx : ndarray, shape (..., 2)
        Offsets [µm], any r ≥ 0.
    mu, nu : float
        Shear modulus [kPa] and Poisson's ratio of the layer.
    h : float
        Layer thickness [µm].

    Returns
    -------
    ndarray, shape (..., 2, 2)
        Beyond r = ``RHO_MAX`` h exactly −G_half-space (the layer's own kernel
        is zero to round-off there).

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.substrate.cerruti import cerruti_kernel
    >>> dg = layer_correction(np.array([[0.0, 0.0], [1e4, 0.0]]), mu=2.332, nu=0.4993, h=100.0)
    >>> (dg[0] * 4 * np.pi * 2.332 * 100).round(4).tolist()     # finite at r = 0: F₀(0) I
    [[-1.0402, -0.0], [-0.0, -1.0402]]
    >>> bool(np.array_equal(dg[1], -cerruti_kernel(np.array([1e4, 0.0]), 2.332, 0.4993)))
    True
    """
    r = np.hypot(dx[..., 0], dx[..., 1])
    rho = r / h
    s0, s2 = correction_splines(nu)
    near = rho <= RHO_MAX
    rr = np.where(near, rho, 0.0)
    c = 1.0 / (4.0 * np.pi * mu * h)
    g0 = c * s0(rr)
    g2 = c * s2(rr)
    with np.errstate(invalid="ignore", divide="ignore"):
        ex = np.where(r > 0, dx[..., 0] / np.where(r > 0, r, 1.0), 1.0)
        ey = np.where(r > 0, dx[..., 1] / np.where(r > 0, r, 1.0), 0.0)
    out = np.empty(dx.shape[:-1] + (2, 2))
    out[..., 0, 0] = g0 - g2 * (2 * ex * ex - 1.0)
    out[..., 1, 1] = g0 - g2 * (2 * ey * ey - 1.0)
    out[..., 0, 1] = out[..., 1, 0] = -g2 * 2 * ex * ey
    if not np.all(near):  # the layer's own kernel is zero to round-off there
        far = ~near
        out[far] = -cerruti_kernel(dx[far], mu, nu)
    return out
