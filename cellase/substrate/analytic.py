r"""Analytic substrates: the elastic half-space and a finite layer on a rigid base.

Both are linear elastic, loaded tangentially on the surface through the FAs'
elliptic patches (SPEC §5: 2 × 1 µm, major axis along the FA orientation),
each patch carrying a **uniform traction** ``f / (π a b)``. An FA's
displacement is the **patch average** of the surface displacement, so the
FA compliance block of FAs k, l is

.. math::  C_{kl} = \frac{1}{A_k A_l} \int_{P_k}\int_{P_l} G(x - y)\,dy\,dx,

the Gram matrix of the patch tractions in the energy inner product:
symmetric and positive definite whatever the overlap of the patches
(FAs 0.26 µm apart occur in real cells). A uniformly loaded patch is ~8 %
more compliant than a rigid one (the FE block's kinematic coupling).

Half-space (Boussinesq–Cerruti)
-------------------------------
Tangential surface point load, μ = E / (2(1 + ν)):

.. math::  G_{ij}(x) = \frac{1+\nu}{\pi E}\Big[\frac{(1-\nu)\,\delta_{ij}}{r}
           + \frac{\nu\,x_i x_j}{r^3}\Big]
           = \frac{1}{2\pi\mu r}\big[(1-\nu)\,\delta_{ij} + \nu\,\hat x_i \hat x_j\big],

written with μ and ν so that ν = ½ (incompressible) is exact.
It is homogeneous of degree −1, ``G(x) = g(x̂) / r``, which gives two exact
reductions (derived here, no code from elsewhere):

*Line integral* (any two patches). Writing ``y = x + ρ n(φ)`` with signed ρ
and φ ∈ [0, π), ``dy = |ρ| dρ dφ`` cancels the 1/|ρ|, and

.. math::  C_{kl} = \frac{1}{A_k A_l}\int_0^\pi g(\varphi)
           \int_{-\infty}^{\infty} L_k(\varphi, p)\,L_l(\varphi, p)\,dp\,d\varphi,

with ``L(φ, p)`` the chord of a patch along the line of direction φ at
offset p. For an ellipse the chord is ``L₀ √(1 − ((p − p_c)/h)²)``, with h
its half-width across the line and ``L₀ = 2ab/h``. The p integral runs over
the overlap of the two supports (substitution ``p = mid + half·sin θ``
removes the square-root end points); φ runs over the window where the
supports overlap (Gauss–Legendre, 128 × 20 points: ≤ 1e-5 relative, and
continuous in the FA positions, so nearly coincident FAs stay positive
definite). Used for all pairs closer than ``LINE_RADIUS`` major semi-axes;
farther pairs use a 4-point rule on each patch (exact to degree 3: 1e-5 at
10 a, falling like (a/d)⁴).

*Self term* (the same line integral for k = l, closed form):
``C = (16 / (3π²)) ∫₀^π g(φ) / h(φ) dφ``, which in the patch frame (x along
the major axis a, y along b; m = 1 − b²/a², complete elliptic integrals
K(m), E(m)) is

.. math::  C_{xx} = \frac{16}{3\pi^2}\,\frac{1}{2\pi\mu}\,\frac{2}{a}
           \Big[(1-\nu) K + \nu\,\frac{K - E}{m}\Big],\qquad
           C_{yy} = \frac{16}{3\pi^2}\,\frac{1}{2\pi\mu}\,\frac{2}{a}
           \Big[K - \nu\,\frac{K - E}{m}\Big].

A circle gives ``4(2 − ν)/(3π² μ a)`` (the rigid punch: ``(2 − ν)/(8 μ a)``).
For the SPEC material and patch: 7.93 nN/µm along the major axis, 8.88
across.

*Chord formula* (displacement at a point x, for the surface field near a
patch): with ``y = x + ρ n`` again, the displacement of patch k is
``∫₀^π g(φ) chord_k(x, φ) dφ · f / A``: smooth and finite everywhere, also
on the patch (its gradient is log-singular at the rim); in the patch's
unit-disc coordinates the chord's square-root ends are removed by a change
of variable, and the result is exact to ~1e-12. Farther away the patch is
integrated by a 24-point polar Gauss rule, and beyond 10 a taken as a point
load plus its quadrupole (second-moment) term, with smooth blending between
the tiers (:data:`FIELD_TIERS`).

Finite layer (thickness h, bonded to a rigid base)
--------------------------------------------------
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
one place (``_layer_parts``, overflow-free), shared with ΔG below.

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
singular half-space part keeps its exact patch treatment; ΔG is averaged
over both patches with the 4-point rule (error O((a/h)⁴)).
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import scipy.special as sps
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import CubicSpline

from ..checks import as_points, check_patch_size, check_poisson, check_positive
from ..errors import ParameterError
from .base import LinearBoundSubstrate, SubstrateModel

__all__ = [
    "C10",
    "D1",
    "HalfSpace",
    "Layer",
    "GreenSubstrate",
    "default_material",
    "patch_self_compliance",
]

#: Neo-Hookean constants of the SPEC §5 elastomer: C₁₀ [kPa] and D₁ [1/kPa] (1.2008 MPa⁻¹).
C10 = 1.166
D1 = 1.2008e-3

#: Pairs of FAs closer than this many major semi-axes use the exact line integral.
LINE_RADIUS = 10.0
#: Surface-field tiers ``(rule, radius, band)``, distances in major semi-axes a
#: from the patch centre: a tier is used up to ``radius`` and blended into the
#: next one over its last ``band``; beyond the last, a point load with its
#: quadrupole (second-moment) correction. Errors where each starts being used
#: (relative, worst orientation): chord formula exact; 24-point polar rule 2e-5
#: at 2.5 a; point + quadrupole 4e-5 at 8 a, falling like (a/d)⁴.
FIELD_TIERS = (("chord", 3.0, 0.5), ("polar24", 10.0, 2.0))
#: A thin layer (h < 20 a) also averages ΔG over the patch for pairs closer than this [a].
THIN_RADIUS = 36.0
#: The layer correction is tabulated for 0 ≤ r/h ≤ RHO_MAX (beyond: ΔG = −G_half-space).
RHO_MAX = 50.0

_CHUNK = 512  # points per block of the surface field (arrays of 512 × n_FA stay in cache)


def default_material() -> tuple[float, float]:
    r"""``(E, ν)`` of the SPEC §5 elastomer, from its neo-Hookean constants.

    μ = 2 C₁₀ = 2.332 kPa, bulk modulus κ = 2 / D₁ = 1665.6 kPa, so
    ν = (3κ − 2μ) / (2(3κ + μ)) and E = 2μ(1 + ν) (small-strain limit).

    Examples
    --------
    >>> E, nu = default_material()
    >>> round(E, 4), round(nu, 5)
    (6.9927, 0.4993)
    """
    mu = 2.0 * C10
    kappa = 2.0 / D1
    nu = (3.0 * kappa - 2.0 * mu) / (2.0 * (3.0 * kappa + mu))
    return 2.0 * mu * (1.0 + nu), nu


# -- quadrature rules ------------------------------------------------------------------


@lru_cache(maxsize=32)
def _gauss(n: int) -> tuple[NDArray, NDArray]:
    x, w = np.polynomial.legendre.leggauss(n)
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


@lru_cache(maxsize=8)
def _disc_rule(kind: str) -> tuple[NDArray, NDArray]:
    """Points (q, 2) in the unit disc and weights summing to 1 (an average)."""
    if kind == "centre":
        pts, w = np.zeros((1, 2)), np.ones(1)
    elif kind == "moment4":  # exact for polynomials of degree ≤ 3 on the disc
        s = 1.0 / math.sqrt(2.0)
        pts = np.array([[s, 0.0], [-s, 0.0], [0.0, s], [0.0, -s]])
        w = np.full(4, 0.25)
    elif kind == "polar24":  # 3 Gauss radii (weight r) × 8 angles
        xr, wr = _gauss(3)
        r = 0.5 * (xr + 1.0)
        wr = wr * r
        t = (np.arange(8) + 0.5) * (2.0 * np.pi / 8)
        pts = np.stack([np.outer(r, np.cos(t)).ravel(), np.outer(r, np.sin(t)).ravel()], axis=1)
        w = np.outer(wr, np.ones(8)).ravel()
        w = w / w.sum()
    else:  # pragma: no cover - internal
        raise KeyError(kind)
    pts.setflags(write=False)
    w.setflags(write=False)
    return pts, w


def _rotations(angles: NDArray) -> NDArray:
    """(…, 2, 2) rotation matrices whose columns are the patch axes e₁, e₂."""
    c, s = np.cos(angles), np.sin(angles)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def _patch_points(centres: NDArray, angles: NDArray, a: float, b: float, kind: str):
    """Quadrature points (n, q, 2) and weights (q,) over each FA's patch."""
    xi, w = _disc_rule(kind)
    local = xi * np.array([a, b])
    rot = _rotations(angles)
    return centres[:, None, :] + np.einsum("nij,qj->nqi", rot, local), w


# -- half-space kernel pieces ----------------------------------------------------------


def _cerruti(dx: NDArray, mu: float, nu: float) -> NDArray:
    """Boussinesq–Cerruti point kernel (…, 2, 2) [µm/nN] at offsets dx (…, 2), r > 0."""
    r2 = dx[..., 0] ** 2 + dx[..., 1] ** 2
    r = np.sqrt(r2)
    c = 1.0 / (2.0 * np.pi * mu * r)
    t = nu * c / r2
    out = np.empty(dx.shape[:-1] + (2, 2))
    out[..., 0, 0] = (1.0 - nu) * c + t * dx[..., 0] ** 2
    out[..., 1, 1] = (1.0 - nu) * c + t * dx[..., 1] ** 2
    out[..., 0, 1] = out[..., 1, 0] = t * dx[..., 0] * dx[..., 1]
    return out


@lru_cache(maxsize=64)
def _self_unit(a: float, b: float, nu: float) -> tuple[float, float]:
    """Local-frame self compliance × μ (closed form, complete elliptic integrals)."""
    m = 1.0 - (b / a) ** 2
    k = float(sps.ellipk(m))
    km_e = np.pi / 4.0 * (1.0 + 3.0 * m / 8.0) if m < 1e-6 else (k - float(sps.ellipe(m))) / m
    pre = 16.0 / (3.0 * np.pi**2) / (2.0 * np.pi) * 2.0 / a
    return pre * ((1.0 - nu) * k + nu * km_e), pre * (k - nu * km_e)


def patch_self_compliance(a: float, b: float, mu: float, nu: float) -> NDArray[np.float64]:
    """Patch-averaged self compliance of a uniformly loaded ellipse, patch frame [µm/nN].

    Parameters
    ----------
    a, b : float
        Semi-axes [µm], a ≥ b (a along the local x axis).
    mu, nu : float
        Shear modulus [kPa] and Poisson's ratio of the half-space.

    Returns
    -------
    ndarray, shape (2, 2)
        ``diag(C_xx, C_yy)`` (module docstring for the formula).

    Examples
    --------
    >>> c = patch_self_compliance(1.0, 0.5, mu=2.332, nu=0.4993)
    >>> (1 / c.diagonal()).round(2).tolist()     # stiffness along / across [nN/µm]
    [7.93, 8.88]
    """
    cxx, cyy = _self_unit(float(a), float(b), float(nu))
    return np.diag([cxx / mu, cyy / mu])


def _pair_line(
    c1: NDArray,
    t1: NDArray,
    c2: NDArray,
    t2: NDArray,
    a: float,
    b: float,
    mu: float,
    nu: float,
    n_phi: int = 128,
    n_theta: int = 20,
) -> NDArray:
    """Exact patch–patch compliance blocks (P, 2, 2) by the line integral (module docstring)."""
    d = c2 - c1
    dist = np.hypot(d[:, 0], d[:, 1])
    phi_d = np.arctan2(d[:, 1], d[:, 0])
    beta = np.where(
        dist > 2 * a, np.arcsin(np.minimum(1.0, 2 * a / np.maximum(dist, 1e-300))), np.pi / 2
    )
    xp, wp = _gauss(n_phi)
    phi = phi_d[:, None] + beta[:, None] * xp[None, :]  # (P, F)
    wphi = beta[:, None] * wp[None, :]
    sn, cs = np.sin(phi), np.cos(phi)
    # offsets of the two centres across the line, and half-widths of the supports
    p1 = -c1[:, 0, None] * sn + c1[:, 1, None] * cs
    p2 = -c2[:, 0, None] * sn + c2[:, 1, None] * cs
    h1 = np.sqrt((a * np.sin(t1[:, None] - phi)) ** 2 + (b * np.cos(t1[:, None] - phi)) ** 2)
    h2 = np.sqrt((a * np.sin(t2[:, None] - phi)) ** 2 + (b * np.cos(t2[:, None] - phi)) ** 2)
    lo = np.maximum(p1 - h1, p2 - h2)
    hi = np.minimum(p1 + h1, p2 + h2)
    half = np.maximum(0.5 * (hi - lo), 0.0)
    mid = 0.5 * (hi + lo)
    xt, wt = _gauss(n_theta)
    th = 0.5 * np.pi * xt
    wth = 0.5 * np.pi * wt * np.cos(th)
    p = mid[..., None] + half[..., None] * np.sin(th)  # (P, F, T)
    q1 = 1.0 - ((p - p1[..., None]) / h1[..., None]) ** 2
    q2 = 1.0 - ((p - p2[..., None]) / h2[..., None]) ** 2
    j = half * (np.sqrt(np.maximum(q1, 0.0) * np.maximum(q2, 0.0)) @ wth)  # (P, F)
    s = wphi * 4.0 * j / (np.pi**2 * h1 * h2)
    c = 1.0 / (2.0 * np.pi * mu)
    out = np.empty((len(d), 2, 2))
    tot = s.sum(axis=1)
    out[:, 0, 0] = c * ((1.0 - nu) * tot + nu * (s * cs * cs).sum(axis=1))
    out[:, 1, 1] = c * ((1.0 - nu) * tot + nu * (s * sn * sn).sum(axis=1))
    out[:, 0, 1] = out[:, 1, 0] = c * nu * (s * cs * sn).sum(axis=1)
    return out


def _chord_field(
    x: NDArray,
    c: NDArray,
    t: NDArray,
    a: float,
    b: float,
    mu: float,
    nu: float,
    n_in: int = 256,
    n_out: int = 64,
) -> NDArray:
    """Displacement per unit FA force (Q, 2, 2) at points x of uniformly loaded patches.

    Chord formula in the patch's unit-disc coordinates ξ = T⁻¹Rᵀ(x − c),
    T = diag(a, b); directions ψ in ξ space, v = T m̂(ψ):
    ``u = 1/(2π²μ) ∫₀^π [(1 − ν) I/|v| + ν v vᵀ/|v|³] chord_ξ(ψ) dψ · f``
    (inside the patch: trapezoid in ψ; outside: ψ = ψ₀ + asin(sin θ / s),
    which turns the chord's square-root ends into a smooth integrand).
    """
    rot = _rotations(t)  # (Q, 2, 2)
    loc = np.einsum("qji,qj->qi", rot, x - c)
    xi = loc / np.array([a, b])
    s = np.hypot(xi[:, 0], xi[:, 1])
    psi0 = np.arctan2(xi[:, 1], xi[:, 0])
    m_loc = np.zeros((len(x), 2, 2))
    inside = s < 1.0
    for mask, outside in ((inside, False), (~inside, True)):
        if not np.any(mask):
            continue
        if outside:
            xg, wg = _gauss(n_out)
            th = 0.5 * np.pi * xg
            ss = s[mask, None]
            psi = psi0[mask, None] + np.arcsin(np.sin(th) / ss)
            w = (0.5 * np.pi * wg) * 2.0 * np.cos(th) ** 2 / np.sqrt(ss**2 - np.sin(th) ** 2)
        else:
            psi = np.arange(n_in) * (np.pi / n_in)
            psi = np.broadcast_to(psi, (int(mask.sum()), n_in))
            chord = 2.0 * np.sqrt(
                np.maximum(0.0, 1.0 - (s[mask, None] * np.sin(psi - psi0[mask, None])) ** 2)
            )
            w = chord * (np.pi / n_in)
        vx, vy = a * np.cos(psi), b * np.sin(psi)
        v2 = vx * vx + vy * vy
        iv = 1.0 / np.sqrt(v2)
        iv3 = nu * iv / v2
        base = ((1.0 - nu) * iv * w).sum(axis=1)
        mm = np.empty((int(mask.sum()), 2, 2))
        mm[:, 0, 0] = base + (iv3 * vx * vx * w).sum(axis=1)
        mm[:, 1, 1] = base + (iv3 * vy * vy * w).sum(axis=1)
        mm[:, 0, 1] = mm[:, 1, 0] = (iv3 * vx * vy * w).sum(axis=1)
        m_loc[mask] = mm
    m_loc /= 2.0 * np.pi**2 * mu
    return np.einsum("qij,qjk,qlk->qil", rot, m_loc, rot)


# -- layer correction ------------------------------------------------------------------


def _layer_parts(q: NDArray, nu: float, per_q: bool = False) -> tuple[NDArray, NDArray]:
    r"""The layer's Fourier kernel at q = kh ≥ 0 as ``(1/γ, tanh q)`` (the one γ formula).

    ``μk A = (1 − ν)/γ`` and ``μk B = tanh q`` (module docstring). Multiplying
    the numerator and denominator of 1/γ by sech² q keeps it overflow-free:

    .. math::  \frac{1}{\gamma} = \frac{(3-4\nu)\tanh q + q\,\mathrm{sech}^2 q}
               {(3-4\nu) + \big((1-2\nu)^2 + q^2\big)\,\mathrm{sech}^2 q}

    (the denominator is ≥ 1 for ν ≤ ½). ``per_q=True`` returns both divided by
    q — then ``μA/h = (1 − ν)/(qγ)`` and ``μB/h = tanh(q)/q``, finite at q = 0
    (both → 1 there: 1/γ ≈ q/(1 − ν) for small q). From q = 350 on the sech²
    terms (< 1e-303) are dropped.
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


def _layer_f(q: NDArray, nu: float) -> tuple[NDArray, NDArray]:
    """f₀, f₂ (layer minus half-space Fourier kernels × μk) at q = kh > 0, overflow-free."""
    inv_gamma, th = _layer_parts(q, nu)
    lon = (1.0 - nu) * (inv_gamma - 1.0)
    return lon + th - 1.0, lon - th + 1.0


def _wavenumbers(k: ArrayLike) -> NDArray[np.float64]:
    """Wavenumbers as a float array, all finite and ≥ 0, else ParameterError naming one."""
    try:
        arr = np.asarray(k, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError("k must be an array of wavenumbers >= 0 [1/µm]") from None
    bad = ~(np.isfinite(arr) & (arr >= 0.0))
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        where = f"k{list(idx)}" if idx else "k"
        raise ParameterError(
            f"{where} = {float(arr[idx])}; wavenumbers must be finite and >= 0 [1/µm]"
        )
    return arr


@lru_cache(maxsize=8)
def _layer_table(nu: float) -> tuple[CubicSpline, CubicSpline]:
    """Splines of F₀(ρ), F₂(ρ) on 0 ≤ ρ ≤ RHO_MAX (module docstring)."""
    f00, f20 = -(2.0 - nu), nu  # f₀(0), f₂(0)
    # composite Gauss–Legendre on q ∈ [0, 20] (the remainder decays like q² e^{−2q})
    width, order = 0.05, 8
    xg, wg = _gauss(order)
    edges = np.arange(0.0, 20.0, width)
    q = (edges[:, None] + 0.5 * width * (xg + 1.0)).ravel()
    wq = np.tile(0.5 * width * wg, len(edges))
    f0, f2 = _layer_f(q, nu)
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
def _layer_uniform(nu: float) -> tuple[NDArray, NDArray]:
    """F₀, F₂ on the uniform grid ρ = 0, Δ, …, RHO_MAX (Δ = 1e-3), for fast lookup."""
    s0, s2 = _layer_table(nu)
    rho = np.linspace(0.0, RHO_MAX, int(round(RHO_MAX / 1e-3)) + 1)
    f0, f2 = s0(rho), s2(rho)
    for arr in (f0, f2):
        arr.setflags(write=False)
    return f0, f2


def _layer_correction(dx: NDArray, mu: float, nu: float, h: float) -> NDArray:
    """ΔG = G_layer − G_half-space (…, 2, 2) [µm/nN] at offsets dx (…, 2); smooth at 0."""
    r = np.hypot(dx[..., 0], dx[..., 1])
    rho = r / h
    s0, s2 = _layer_table(nu)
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
        out[far] = -_cerruti(dx[far], mu, nu)
    return out


# -- models ----------------------------------------------------------------------------


class _GreenModel(SubstrateModel):
    """Shared parts of the Green's-function models (material, patch, kernels)."""

    _has_smooth = False

    def __init__(self, E: float | None, nu: float | None, patch_size=(2.0, 1.0)):
        e0, nu0 = default_material()
        self.E = e0 if E is None else check_positive(E, "E", "kPa")
        self.nu = nu0 if nu is None else check_poisson(nu)
        major, minor = check_patch_size(patch_size)
        self.patch_size = (major, minor)

    @property
    def mu(self) -> float:
        """Shear modulus μ = E / (2(1 + ν)) [kPa]."""
        return self.E / (2.0 * (1.0 + self.nu))

    @property
    def semi_axes(self) -> tuple[float, float]:
        """Patch semi-axes (a, b) [µm]."""
        return 0.5 * self.patch_size[0], 0.5 * self.patch_size[1]

    def _smooth(self, dx: NDArray) -> NDArray | None:
        """The smooth part of the kernel added to the half-space one (None: none)."""
        return None

    def kernel(self, dx: ArrayLike) -> NDArray[np.float64]:
        """Surface Green's function ``G(x)`` (…, 2, 2) [µm/nN] of a point load, r > 0.

        ``u = G(x − x₀) f`` is the surface displacement at x of a tangential
        point force f at x₀.
        """
        d = as_points(dx, "dx")
        if np.any(np.hypot(d[..., 0], d[..., 1]) == 0.0):
            raise ParameterError(
                "the point kernel is singular at r = 0; use bind(...).surface_displacement "
                "for the (finite) displacement of a loaded patch"
            )
        g = _cerruti(d, self.mu, self.nu)
        extra = self._smooth(d)
        return g if extra is None else g + extra

    def bind(self, positions, orientations=None, area_strain=0.0) -> GreenSubstrate:
        return GreenSubstrate(self, positions, orientations, area_strain)

    # -- assembly, used by GreenSubstrate ----------------------------------------------
    def _compliance(self, pos: NDArray, ang: NDArray) -> NDArray:
        n = len(pos)
        a, b = self.semi_axes
        mu, nu = self.mu, self.nu
        g = np.zeros((n, n, 2, 2))
        rot = _rotations(ang)
        g[np.arange(n), np.arange(n)] = (
            rot @ patch_self_compliance(a, b, mu, nu) @ rot.transpose(0, 2, 1)
        )
        iu, ju = np.triu_indices(n, 1)
        dist = np.linalg.norm(pos[ju] - pos[iu], axis=1)
        near = dist < LINE_RADIUS * a
        blocks = np.empty((len(iu), 2, 2))
        ni = np.flatnonzero(near)
        for s in range(0, len(ni), 256):
            k = ni[s : s + 256]
            blocks[k] = _pair_line(pos[iu[k]], ang[iu[k]], pos[ju[k]], ang[ju[k]], a, b, mu, nu)
        fi = np.flatnonzero(~near)
        if len(fi):
            pts, w = _patch_points(pos, ang, a, b, "moment4")
            for s in range(0, len(fi), 8192):
                k = fi[s : s + 8192]
                dx = pts[iu[k]][:, :, None, :] - pts[ju[k]][:, None, :, :]
                blocks[k] = np.einsum("p,q,npqij->nij", w, w, _cerruti(dx, mu, nu))
        g[iu, ju] = blocks
        g[ju, iu] = blocks.transpose(0, 2, 1)
        if self._has_smooth:  # layer: + ΔG averaged over both patches
            pts, w = _patch_points(pos, ang, a, b, "moment4")
            flat = pts.reshape(-1, 2)
            ww = np.outer(np.ones(n), w).ravel()
            for s in range(0, n, 64):
                rows = flat[s * len(w) : (s + 64) * len(w)]
                dg = self._smooth(rows[:, None, :] - flat[None, :, :])  # (R, n q, 2, 2)
                dg = dg * ww[None, :, None, None]
                dg = dg.reshape(-1, len(w), n, len(w), 2, 2).sum(axis=3)
                dg = np.einsum("q,rqnij->rnij", w, dg)
                g[s : s + 64] += dg
        return g.transpose(0, 2, 1, 3).reshape(2 * n, 2 * n)

    def _field(self, pts: NDArray, pos: NDArray, ang: NDArray, loads: NDArray) -> NDArray:
        """Surface displacement (m, 2) at points (m, 2) of FA loads (n, 2).

        Every (point, FA) pair is first taken as a point load at the patch
        centre plus its quadrupole correction ``½ M : ∇∇G f`` (M the
        patch's second-moment tensor; exact to third order as the odd
        moments vanish), dense over all pairs. Pairs closer than the last
        :data:`FIELD_TIERS` radius then swap that for the tier's patch rule;
        across the last ``band`` of a tier the neighbouring tiers are blended
        with a C² smoothstep, so the field and its gradient (the strain) have
        no steps. A layer adds ΔG at the patch centre (a thin layer,
        h < 20 a, averages it over the patch for pairs within
        :data:`THIN_RADIUS`).
        """
        a, b = self.semi_axes
        mu, nu = self.mu, self.nu
        rules = {kind: _patch_points(pos, ang, a, b, kind) for kind, _, _ in FIELD_TIERS[1:]}
        mom = _second_moments(ang, a, b, loads)
        thin = self._has_smooth and not self._smooth_is_flat()
        if thin:
            smooth_pts, smooth_w = _patch_points(pos, ang, a, b, "moment4")
        out = np.empty((len(pts), 2))
        near_r2 = (FIELD_TIERS[-1][1] * a) ** 2
        thin_r2 = (THIN_RADIUS * a) ** 2
        for s in range(0, len(pts), _CHUNK):
            x = pts[s : s + _CHUNK]
            dxx = x[:, 0, None] - pos[None, :, 0]  # (m, n)
            dyy = x[:, 1, None] - pos[None, :, 1]
            r2 = dxx * dxx + dyy * dyy
            extra = self._smooth_centre(r2) if self._has_smooth else None
            u = np.stack(_point_quad(dxx, dyy, mom, mu, nu, extra, reduce=True), axis=1)
            i, k = np.nonzero(r2 < near_r2)
            if len(i):
                u += self._near_correction(x, i, k, dxx, dyy, pos, ang, loads, mom, rules)
            if thin:
                i, k = np.nonzero(r2 < thin_r2)
                dx = np.stack([dxx[i, k], dyy[i, k]], axis=1)
                dg = self._smooth(x[i, None, :] - smooth_pts[k])  # (P, 4, 2, 2)
                m = np.einsum("q,pqij->pij", smooth_w, dg) - self._smooth(dx)
                v = np.einsum("pij,pj->pi", m, loads[k])
                u[:, 0] += np.bincount(i, v[:, 0], len(x))
                u[:, 1] += np.bincount(i, v[:, 1], len(x))
            out[s : s + _CHUNK] = u
        return out

    def _smooth_centre(self, r2: NDArray) -> tuple[NDArray, NDArray]:
        """ΔG at the patch centres as ``c_iso I + c_xx X Xᵀ`` per pair (layers only)."""
        raise NotImplementedError  # pragma: no cover - models with _has_smooth override it

    def _near_correction(self, x, i, k, dxx, dyy, pos, ang, loads, mom, rules) -> NDArray:
        """Σ over near pairs (i, k) of (tiered patch rule − point + quadrupole), half-space."""
        a, b = self.semi_axes
        mu, nu = self.mu, self.nu
        u = np.zeros((len(x), 2))
        ddx, ddy = dxx[i, k], dyy[i, k]
        d = np.sqrt(ddx * ddx + ddy * ddy) / a
        f = loads[k]
        # W_j = 1 well inside tier j's radius, 0 beyond; tier j gets W_j − W_(j−1),
        # the point + quadrupole keeps 1 − W_last (so W_last of it is removed here)
        prev = None
        for kind, radius, band in FIELD_TIERS:
            wj = _smootherstep((radius - d) / band)
            wt = wj if prev is None else wj - prev
            prev = wj
            sel = np.flatnonzero(wt > 0.0)
            if not len(sel):
                continue
            ii, kk = i[sel], k[sel]
            if kind == "chord":
                m = _chord_field(x[ii], pos[kk], ang[kk], a, b, mu, nu)
                v = np.einsum("pij,pj->pi", m, f[sel])
            else:
                qp, w = rules[kind]
                v = _cerruti_apply(x[ii, None, :] - qp[kk], f[sel, None, :], mu, nu, w).sum(axis=1)
            v *= wt[sel, None]
            u[:, 0] += np.bincount(ii, v[:, 0], len(x))
            u[:, 1] += np.bincount(ii, v[:, 1], len(x))
        sel = np.flatnonzero(prev > 0.0)
        sub = {key: val[k[sel]] for key, val in mom.items()}
        vx, vy = _point_quad(ddx[sel], ddy[sel], sub, mu, nu)
        u[:, 0] -= np.bincount(i[sel], prev[sel] * vx, len(x))
        u[:, 1] -= np.bincount(i[sel], prev[sel] * vy, len(x))
        return u

    def _smooth_is_flat(self) -> bool:
        return True


def _second_moments(ang: NDArray, a: float, b: float, loads: NDArray) -> dict[str, NDArray]:
    """Per-FA data of the quadrupole term: M = R diag(a², b²)/4 Rᵀ, f and M f."""
    c, s = np.cos(ang), np.sin(ang)
    mxx = (a * a * c * c + b * b * s * s) / 4.0
    myy = (a * a * s * s + b * b * c * c) / 4.0
    mxy = (a * a - b * b) * c * s / 4.0
    fx, fy = loads[:, 0], loads[:, 1]
    return {
        "mxx": mxx, "mxy": mxy, "myy": myy, "trm": np.full_like(mxx, (a * a + b * b) / 4.0),
        "fx": fx, "fy": fy, "mfx": mxx * fx + mxy * fy, "mfy": mxy * fx + myy * fy,
    }  # fmt: skip


def _point_quad(dx, dy, mom: dict, mu: float, nu: float, extra=None, reduce: bool = False):
    r"""Half-space displacement (ux, uy) per pair of a patch load as point + quadrupole.

    ``u = G(X) f + ½ M_ab ∂_a∂_b G(X) f`` with ``G f = [(1 − ν) f/r + ν X (X·f)/r³]/(2πμ)``:
    ``½ M:∇∇(1/r) = (3 X·MX − r² tr M)/(2r⁵)`` and
    ``½ M:∇∇(X s/r³) = Mf/r³ − 3 s MX/r⁵ − 3 X (f·MX)/r⁵ − (3/2) X s trM/r⁵
    + (15/2) X s (X·MX)/r⁷`` (s = X·f). Pairs with r = 0 give 0.

    ``extra = (c_iso, c_xx)``: a further kernel ``c_iso I + c_xx X Xᵀ`` per pair
    (the layer's ΔG at the patch centre). ``reduce``: sum over the last axis (FAs).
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


def _smootherstep(t: NDArray) -> NDArray:
    """C² step: 0 for t ≤ 0, 1 for t ≥ 1."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * t * (t * (6.0 * t - 15.0) + 10.0)


def _cerruti_apply(dx: NDArray, f: NDArray, mu: float, nu: float, weight) -> NDArray:
    """``weight · G(dx) f`` (…, 2) without forming the 2×2 kernels; 0 where weight is 0.

    ``dx`` (…, 2), ``f`` broadcastable to it, ``weight`` broadcastable to
    ``dx[..., 0]``; pairs of weight 0 may have r = 0.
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


class HalfSpace(_GreenModel):
    r"""Linear elastic half-space under tangential surface loads (Boussinesq–Cerruti).

    Parameters
    ----------
    E : float, optional
        Young's modulus [kPa] (> 0); default the SPEC §5 elastomer, 6.99 kPa
        (:func:`default_material`).
    nu : float, optional
        Poisson's ratio in (−1, 0.5]; default 0.4993. ``nu=0.5`` (exactly
        incompressible) is handled exactly.
    patch_size : (float, float)
        Full major and minor axes of each FA's elliptic patch [µm] (2 × 1).

    Notes
    -----
    Formulas and numerics: :mod:`cellase.substrate.analytic`. Each FA loads
    its patch with a uniform traction; its displacement is the patch average.

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.substrate import HalfSpace
    >>> hs = HalfSpace()
    >>> sub = hs.bind([[0.0, 0.0], [10.0, 0.0]], orientations=[0.0, 0.0])
    >>> k = sub.stiffness()
    >>> k.shape, bool(np.allclose(k, k.T))
    ((4, 4), True)
    >>> sub.forces([[0.1, 0.0], [0.0, 0.0]])[:, 0].round(3).tolist()   # x forces [nN]
    [-0.796, 0.043]
    """

    def __init__(self, E: float | None = None, nu: float | None = None, patch_size=(2.0, 1.0)):
        super().__init__(E, nu, patch_size)

    def __repr__(self) -> str:
        return f"HalfSpace(E={self.E:.6g} kPa, nu={self.nu:.6g})"

    def fourier_kernel(self, k: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        r"""Longitudinal and transverse Fourier kernels ``(A, B)`` [µm³/nN] at wavenumbers k.

        ``G̃(k) = A k̂k̂ + B (I − k̂k̂)``, ``ũ = G̃ t̃`` (tractions in kPa =
        nN/µm², displacements in µm, ``f̃(k) = ∫ f(x) e^{−ik·x} d²x``):
        ``A = (1 − ν)/(μk)``, ``B = 1/(μk)`` (Butler et al. 2002). The
        half-space has no finite response to a net force: k = 0 gives
        ``inf`` (:func:`cellase.tfm.fttc.fttc` drops that mode).

        Parameters
        ----------
        k : array_like
            Wavenumbers |k| ≥ 0 [1/µm].

        Returns
        -------
        A, B : ndarray
            Same shape as k.

        Examples
        --------
        >>> from cellase.substrate import HalfSpace
        >>> hs = HalfSpace()
        >>> a, b = hs.fourier_kernel([0.5, 1.0])
        >>> (b * hs.mu).round(6).tolist(), (a / b).round(4).tolist()   # 1/k and 1 − ν
        ([2.0, 1.0], [0.5007, 0.5007])
        """
        kk = _wavenumbers(k)
        with np.errstate(divide="ignore"):
            b = 1.0 / (self.mu * kk)
        return (1.0 - self.nu) * b, b


class Layer(_GreenModel):
    r"""Linear elastic layer of finite thickness bonded to a rigid base.

    Parameters
    ----------
    E, nu, patch_size
        As for :class:`HalfSpace` (defaults: the SPEC §5 elastomer).
    thickness : float
        Layer thickness h [µm] (> 0; SPEC block: 100 µm).

    Notes
    -----
    Kernel = half-space kernel + the smooth correction ΔG (module docstring);
    ΔG is averaged over each patch with a 4-point rule, accurate to
    O((a/h)⁴) — fine for h ≳ 5 µm with the 2 × 1 µm patches.

    Examples
    --------
    >>> from cellase.substrate import HalfSpace, Layer
    >>> pos = [[0.0, 0.0], [30.0, 0.0]]
    >>> k_layer = Layer(thickness=20.0).bind(pos, [0.0, 0.0]).stiffness()
    >>> k_half = HalfSpace().bind(pos, [0.0, 0.0]).stiffness()
    >>> bool(k_layer[0, 0] > k_half[0, 0])        # a thin layer is stiffer
    True
    """

    def __init__(
        self,
        E: float | None = None,
        nu: float | None = None,
        thickness: float = 100.0,
        patch_size=(2.0, 1.0),
    ):
        super().__init__(E, nu, patch_size)
        self.thickness = check_positive(thickness, "thickness", "µm")

    def __repr__(self) -> str:
        return f"Layer(E={self.E:.6g} kPa, nu={self.nu:.6g}, thickness={self.thickness:g} µm)"

    def fourier_kernel(self, k: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        r"""Longitudinal and transverse Fourier kernels ``(A, B)`` [µm³/nN] at wavenumbers k.

        ``G̃(k) = A k̂k̂ + B (I − k̂k̂)``, ``ũ = G̃ t̃`` (tractions in kPa =
        nN/µm², displacements in µm, ``f̃(k) = ∫ f(x) e^{−ik·x} d²x``), with
        ``A = 2(1 − ν²)/(E k γ)`` and ``B = tanh(kh)/(μk)`` (module
        docstring), computed overflow-free for any kh. At k = 0 both take
        their finite limit ``A(0) = B(0) = h/μ``: a uniform traction t
        shears the layer uniformly, ``u = t h/μ`` (simple shear of a bonded
        layer; 1/γ ≈ kh/(1 − ν) for small kh). For kh → ∞ they tend to the
        half-space's ``(1 − ν)/(μk)`` and ``1/(μk)``.

        Parameters
        ----------
        k : array_like
            Wavenumbers |k| ≥ 0 [1/µm].

        Returns
        -------
        A, B : ndarray
            Same shape as k.

        Examples
        --------
        >>> from cellase.substrate import Layer
        >>> lay = Layer(thickness=100.0)
        >>> a, b = lay.fourier_kernel([0.0, 1e-4, 10.0])
        >>> (a * lay.mu / 100).round(6).tolist()    # h/μ at k = 0, (1 − ν)/(μk) at large kh
        [1.0, 0.999834, 0.000501]
        >>> (b * lay.mu / 100).round(6).tolist()    # h/μ at k = 0, 1/(μk) at large kh
        [1.0, 0.999967, 0.001]
        """
        kk = _wavenumbers(k)
        h = self.thickness
        inv_gamma_q, th_q = _layer_parts(kk * h, self.nu, per_q=True)
        scale = h / self.mu
        return scale * (1.0 - self.nu) * inv_gamma_q, scale * th_q

    _has_smooth = True

    def _smooth(self, dx: NDArray) -> NDArray:
        return _layer_correction(dx, self.mu, self.nu, self.thickness)

    def _smooth_is_flat(self) -> bool:
        # ΔG varies on the scale h: a centre value is enough for h ≥ 20 a (error (a/h)²)
        return self.thickness >= 20.0 * self.semi_axes[0]

    def _smooth_centre(self, r2: NDArray) -> tuple[NDArray, NDArray]:
        # ΔG = c [F₀ I − F₂ (2 x̂x̂ − I)] = c (F₀ + F₂) I − 2 c F₂ X Xᵀ / r², c = 1/(4πμh)
        f0t, f2t = _layer_uniform(self.nu)
        h = self.thickness
        rho = np.sqrt(r2) * (1.0 / h)
        z = np.minimum(rho, RHO_MAX) * ((len(f0t) - 1) / RHO_MAX)
        j = np.minimum(z.astype(np.intp), len(f0t) - 2)
        z -= j
        f0 = f0t[j] + z * (f0t[j + 1] - f0t[j])
        f2 = f2t[j] + z * (f2t[j + 1] - f2t[j])
        beyond = rho > RHO_MAX
        if np.any(beyond):  # there F₀ = −(2 − ν)/ρ and F₂ = ν/ρ to round-off
            f0 = np.where(beyond, -(2.0 - self.nu) / np.maximum(rho, RHO_MAX), f0)
            f2 = np.where(beyond, self.nu / np.maximum(rho, RHO_MAX), f2)
        c = 1.0 / (4.0 * np.pi * self.mu * h)
        with np.errstate(divide="ignore"):
            ir2 = np.where(r2 > 0.0, 1.0 / r2, 0.0)
        return c * (f0 + f2), -2.0 * c * f2 * ir2

    def correction(self, dx: ArrayLike) -> NDArray[np.float64]:
        """The smooth correction ``ΔG = G_layer − G_half-space`` (…, 2, 2) [µm/nN] (any r ≥ 0)."""
        return self._smooth(as_points(dx, "dx"))


class GreenSubstrate(LinearBoundSubstrate):
    """A :class:`HalfSpace` or :class:`Layer` bound to FAs (made by ``model.bind``).

    The dense FA compliance is assembled from the Green's function with the
    patch averaging of :mod:`cellase.substrate.analytic`; the stiffness is its
    Cholesky inverse.
    """

    def _assemble_compliance(self) -> NDArray[np.float64]:
        return self.model._compliance(self.positions, self.angles)

    def surface_displacement(self, points, loads=None, *, u=None, include_prestretch=False):
        """Surface displacement [µm] at reference points (..., 2) (see BoundSubstrate).

        Each FA load is spread uniformly over its patch: exact (chord
        formula) within 3 major semi-axes of the patch centre, a 24-point
        rule over the patch out to 10, point load + quadrupole beyond,
        blended smoothly (relative error ≲ 1e-4; :data:`FIELD_TIERS`).
        Finite and continuous on and near the patches. Cost: ~0.1 µs per
        (point, FA) pair, in blocks of 512 points (memory ~ 512 × n_FA).

        Examples
        --------
        >>> from cellase.substrate import HalfSpace
        >>> sub = HalfSpace().bind([[0.0, 0.0]], orientations=[0.0])
        >>> u = sub.surface_displacement([[0.0, 0.0], [1.0, 0.0], [50.0, 0.0]], [[1.0, 0.0]])
        >>> u[:, 0].round(4).tolist()      # on the patch centre, its rim, far [µm]
        [0.1485, 0.0936, 0.0014]
        """
        f = self._loads_from(loads, u)
        pts = as_points(points, "points")
        shape = pts.shape
        flat = pts.reshape(-1, 2)
        out = self.model._field(flat, self.positions, self.angles, f).reshape(shape)
        if include_prestretch:
            out = out + self.prestretch.displacement(pts)
        return out
