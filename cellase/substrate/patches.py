r"""Uniformly loaded elliptic FA patches on the half-space: quadrature and exact integrals.

Each FA loads an elliptic patch (SPEC §5: semi-axes a ≥ b, major axis at
the FA's angle) with a uniform traction ``f / (π a b)``; its displacement is
the patch average. The half-space kernel (:mod:`cellase.substrate.cerruti`)
is homogeneous of degree −1, ``G(x) = g(x̂) / r`` with
``g(φ) = [(1 − ν) I + ν n nᵀ] / (2πμ)``, which gives two exact reductions
(derived here, no code from elsewhere):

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
definite). The models use it for pairs closer than
:data:`cellase.substrate.analytic.LINE_RADIUS` major semi-axes (farther
pairs: :func:`patch_points` ``"moment4"``, exact to degree 3: 1e-5 at 10 a,
falling like (a/d)⁴).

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
of variable, and the result is exact to ~1e-12 (:func:`chord_field`).
Farther away the models integrate the patch with the 24-point polar rule of
:func:`disc_rule` and, beyond 10 a, take it as a point load plus its
quadrupole (second-moment) term
(:func:`~cellase.substrate.cerruti.point_quadrupole`), blending the tiers
smoothly (:data:`cellase.substrate.analytic.FIELD_TIERS`).

The quadrature helpers (:func:`gauss_legendre`, :func:`disc_rule`,
:func:`rotations`, :func:`patch_points`) are shared with the layer
correction and the models; they stay out of ``__all__``.

Lengths in µm, moduli in kPa, compliances in µm/nN.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import scipy.special as sps
from numpy.typing import NDArray

__all__ = ["chord_field", "pair_compliance", "patch_self_compliance"]


# -- quadrature rules ------------------------------------------------------------------


@lru_cache(maxsize=32)
def gauss_legendre(n: int) -> tuple[NDArray, NDArray]:
    """Gauss–Legendre nodes and weights of order n on [−1, 1] (cached, read-only).

    Examples
    --------
    >>> x, w = gauss_legendre(3)
    >>> round(float(w.sum()), 12), round(float((x * x) @ w), 12)    # ∫ 1, ∫ x² on [−1, 1]
    (2.0, 0.666666666667)
    """
    x, w = np.polynomial.legendre.leggauss(n)
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


@lru_cache(maxsize=8)
def disc_rule(kind: str) -> tuple[NDArray, NDArray]:
    """Points (q, 2) in the unit disc and weights summing to 1 (an average).

    ``kind``: ``"centre"`` (1 point), ``"moment4"`` (4 points, exact for
    polynomials of degree ≤ 3) or ``"polar24"`` (3 Gauss radii × 8 angles).
    Cached; the arrays are read-only.
    """
    if kind == "centre":
        pts, w = np.zeros((1, 2)), np.ones(1)
    elif kind == "moment4":  # exact for polynomials of degree ≤ 3 on the disc
        s = 1.0 / math.sqrt(2.0)
        pts = np.array([[s, 0.0], [-s, 0.0], [0.0, s], [0.0, -s]])
        w = np.full(4, 0.25)
    elif kind == "polar24":  # 3 Gauss radii (weight r) × 8 angles
        xr, wr = gauss_legendre(3)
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


def rotations(angles: NDArray) -> NDArray:
    """(…, 2, 2) rotation matrices whose columns are the patch axes e₁, e₂."""
    c, s = np.cos(angles), np.sin(angles)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def patch_points(
    centres: NDArray, angles: NDArray, a: float, b: float, kind: str
) -> tuple[NDArray, NDArray]:
    """Quadrature points (n, q, 2) [µm] and weights (q,) over each FA's patch.

    The :func:`disc_rule` ``kind`` mapped onto the ellipses of semi-axes
    a, b [µm] at ``centres`` (n, 2) [µm], major axes at ``angles`` (n,) [rad].
    """
    xi, w = disc_rule(kind)
    local = xi * np.array([a, b])
    rot = rotations(angles)
    return centres[:, None, :] + np.einsum("nij,qj->nqi", rot, local), w


# -- exact patch integrals of the half-space kernel ------------------------------------


@lru_cache(maxsize=64)
def self_compliance_unit(a: float, b: float, nu: float) -> tuple[float, float]:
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
    cxx, cyy = self_compliance_unit(float(a), float(b), float(nu))
    return np.diag([cxx / mu, cyy / mu])


def pair_compliance(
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
    """Exact patch–patch compliance blocks by the line integral (module docstring).

    Parameters
    ----------
    c1, c2 : ndarray, shape (P, 2)
        Centres of the two patches of each pair [µm].
    t1, t2 : ndarray, shape (P,)
        Their major-axis angles [rad].
    a, b : float
        Semi-axes [µm], a ≥ b.
    mu, nu : float
        Shear modulus [kPa] and Poisson's ratio of the half-space.
    n_phi, n_theta : int
        Gauss–Legendre points in the direction φ and along the line.

    Returns
    -------
    ndarray, shape (P, 2, 2)
        ``C_kl`` [µm/nN]: mean displacement of patch 1 per unit force on patch 2.

    Examples
    --------
    >>> import numpy as np
    >>> z, t = np.zeros((1, 2)), np.zeros(1)
    >>> c = pair_compliance(z, t, z, t, 1.0, 0.5, mu=2.332, nu=0.4993)[0]
    >>> bool(np.allclose(c, patch_self_compliance(1.0, 0.5, 2.332, 0.4993), rtol=1e-5))
    True
    """
    d = c2 - c1
    dist = np.hypot(d[:, 0], d[:, 1])
    phi_d = np.arctan2(d[:, 1], d[:, 0])
    beta = np.where(
        dist > 2 * a, np.arcsin(np.minimum(1.0, 2 * a / np.maximum(dist, 1e-300))), np.pi / 2
    )
    xp, wp = gauss_legendre(n_phi)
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
    xt, wt = gauss_legendre(n_theta)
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


def chord_field(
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

    Parameters
    ----------
    x : ndarray, shape (Q, 2)
        Surface points [µm].
    c : ndarray, shape (Q, 2)
        Centre of the loaded patch for each point [µm].
    t : ndarray, shape (Q,)
        Its major-axis angle [rad].
    a, b : float
        Semi-axes [µm], a ≥ b.
    mu, nu : float
        Shear modulus [kPa] and Poisson's ratio of the half-space.
    n_in, n_out : int
        Quadrature points in ψ for points inside / outside the patch.

    Returns
    -------
    ndarray, shape (Q, 2, 2)
        ``u = M f`` [µm/nN] for the patch's total force f.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.array([[0.0, 0.0], [1.0, 0.0], [50.0, 0.0]])   # centre, rim, far
    >>> m = chord_field(x, np.zeros((3, 2)), np.zeros(3), 1.0, 0.5, mu=2.332, nu=0.4993)
    >>> m[:, 0, 0].round(4).tolist()
    [0.1485, 0.0936, 0.0014]
    """
    rot = rotations(t)  # (Q, 2, 2)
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
            xg, wg = gauss_legendre(n_out)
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
