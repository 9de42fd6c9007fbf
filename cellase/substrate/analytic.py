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

This module holds the models — :class:`HalfSpace`, :class:`Layer`, their
bound form :class:`GreenSubstrate` and the SPEC §5 material
(:func:`default_material`, :data:`C10`, :data:`D1`) — and how they assemble
the FA compliance and the surface field from the kernels beside it:

:mod:`cellase.substrate.cerruti`
    The half-space's Boussinesq–Cerruti point kernel ``G(x) = g(x̂)/r`` and
    a patch load as point load plus quadrupole (the far field).
:mod:`cellase.substrate.patches`
    Quadrature over the elliptic patches and the exact patch integrals of
    the half-space kernel: the line integral (any two patches), its closed
    form for the self term (:func:`patch_self_compliance`: 7.93 nN/µm along
    the major axis, 8.88 across for the SPEC material and patch) and the
    chord formula (the displacement at a point near or on a patch).
:mod:`cellase.substrate.layer_kernel`
    The finite layer's Fourier kernel ``G̃ = A k̂k̂ + B (I − k̂k̂)`` and the
    smooth correction ``ΔG = G_layer − G_half-space`` (Hankel transforms,
    tabulated once per ν).

FA compliance: the exact line integral for pairs closer than
:data:`LINE_RADIUS` major semi-axes; farther pairs use a 4-point rule on
each patch (exact to degree 3: 1e-5 at 10 a, falling like (a/d)⁴). A layer
adds ΔG, averaged over both patches with the 4-point rule (error O((a/h)⁴)).

Surface field: the chord formula near a patch (exact to ~1e-12, finite on
the patch), a 24-point polar Gauss rule farther out and beyond 10 a a point
load plus its quadrupole term, blended smoothly (:data:`FIELD_TIERS`). The
point + quadrupole field (with a layer's ΔG at the patch centres) is summed
over all (point, FA) pairs by :class:`~cellase.substrate.cerruti.QuadrupoleSum`
and the pairs closer than 10 a are then corrected to their tier's rule.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..checks import as_points, check_patch_size, check_poisson, check_positive
from ..errors import ParameterError
from .base import LinearBoundSubstrate, SubstrateModel
from .cerruti import (
    QuadrupoleSum,
    cerruti_apply,
    cerruti_kernel,
    point_quadrupole,
    second_moments,
)
from .layer_kernel import RHO_MAX, correction_grid, layer_correction, layer_parts
from .patches import chord_field, pair_compliance, patch_points, patch_self_compliance, rotations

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

_CHUNK = 2048  # points per pass of the near-pair corrections of the surface field
_BLOCK = 128  # points per block of its dense part (work arrays of 128 × n_FA, reused) ...
_PAIRS = 2**18  # ... or fewer, to keep a block within this many (point, FA) pairs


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


def _smootherstep(t: NDArray) -> NDArray:
    """C² step: 0 for t ≤ 0, 1 for t ≥ 1."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * t * (t * (6.0 * t - 15.0) + 10.0)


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
        g = cerruti_kernel(d, self.mu, self.nu)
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
        rot = rotations(ang)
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
            blocks[k] = pair_compliance(
                pos[iu[k]], ang[iu[k]], pos[ju[k]], ang[ju[k]], a, b, mu, nu
            )
        fi = np.flatnonzero(~near)
        if len(fi):
            pts, w = patch_points(pos, ang, a, b, "moment4")
            for s in range(0, len(fi), 8192):
                k = fi[s : s + 8192]
                dx = pts[iu[k]][:, :, None, :] - pts[ju[k]][:, None, :, :]
                blocks[k] = np.einsum("p,q,npqij->nij", w, w, cerruti_kernel(dx, mu, nu))
        g[iu, ju] = blocks
        g[ju, iu] = blocks.transpose(0, 2, 1)
        if self._has_smooth:  # layer: + ΔG averaged over both patches
            # ΔG is even in the offset and a symmetric tensor, so block (j, i) is block (i, j):
            # each row band is evaluated from its diagonal on and mirrored below it
            pts, w = patch_points(pos, ang, a, b, "moment4")
            q = len(w)
            flat = pts.reshape(-1, 2)
            ww = np.outer(np.ones(n), w).ravel()
            for s in range(0, n, 64):
                e = min(s + 64, n)
                rows = flat[s * q : e * q]
                dg = self._smooth(rows[:, None, :] - flat[None, s * q :, :])  # (R, (n-s) q, 2, 2)
                dg = dg * ww[None, s * q :, None, None]
                dg = dg.reshape(e - s, q, n - s, q, 2, 2).sum(axis=3)
                dg = np.einsum("q,rqnij->rnij", w, dg)  # (e - s, n - s, 2, 2)
                g[s:e, s:] += dg
                g[e:, s:e] += dg[:, e - s :].transpose(1, 0, 3, 2)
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
        rules = {kind: patch_points(pos, ang, a, b, kind) for kind, _, _ in FIELD_TIERS[1:]}
        mom = second_moments(ang, a, b, loads)
        thin = self._has_smooth and not self._smooth_is_flat()
        if thin:
            smooth_pts, smooth_w = patch_points(pos, ang, a, b, "moment4")
        block = max(1, min(_BLOCK, _PAIRS // len(pos)))
        dense = QuadrupoleSum(pos, mom, mu, nu, self._centre_radial(), block=block)
        out = np.empty((len(pts), 2))
        near_r2 = (FIELD_TIERS[-1][1] * a) ** 2
        thin_r2 = (THIN_RADIUS * a) ** 2
        radii = (near_r2, thin_r2) if thin else (near_r2,)
        for s in range(0, len(pts), _CHUNK):
            x = pts[s : s + _CHUNK]
            u = out[s : s + _CHUNK]
            pairs = [[] for _ in radii]  # (point, FA, dx, dy) of the pairs within each radius
            for o in range(0, len(x), block):
                u[o : o + block], dxx, dyy, r2 = dense.block(x[o : o + block])
                for found, r2max in zip(pairs, radii, strict=True):
                    i, k = np.nonzero(r2 < r2max)
                    found.append((i + o, k, dxx[i, k], dyy[i, k]))
            i, k, ddx, ddy = (np.concatenate(c) for c in zip(*pairs[0], strict=True))
            if len(i):
                u += self._near_correction(x, i, k, ddx, ddy, pos, ang, loads, mom, rules)
            if thin:
                i, k, ddx, ddy = (np.concatenate(c) for c in zip(*pairs[1], strict=True))
                dx = np.stack([ddx, ddy], axis=1)
                dg = self._smooth(x[i, None, :] - smooth_pts[k])  # (P, 4, 2, 2)
                m = np.einsum("q,pqij->pij", smooth_w, dg) - self._smooth(dx)
                v = np.einsum("pij,pj->pi", m, loads[k])
                u[:, 0] += np.bincount(i, v[:, 0], len(x))
                u[:, 1] += np.bincount(i, v[:, 1], len(x))
        return out

    def _centre_radial(self) -> tuple | None:
        """ΔG at the patch centres as :class:`.cerruti.QuadrupoleSum` takes it (None: none)."""
        return None

    def _smooth_centre(self, r2: NDArray) -> tuple[NDArray, NDArray]:
        """ΔG at the patch centres as ``c_iso I + c_xx X Xᵀ`` per pair (layers only)."""
        raise NotImplementedError  # pragma: no cover - models with _has_smooth override it

    def _near_correction(self, x, i, k, ddx, ddy, pos, ang, loads, mom, rules) -> NDArray:
        """Σ over near pairs (i, k), offsets (ddx, ddy): tiered patch rule − point + quadrupole."""
        a, b = self.semi_axes
        mu, nu = self.mu, self.nu
        u = np.zeros((len(x), 2))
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
                m = chord_field(x[ii], pos[kk], ang[kk], a, b, mu, nu)
                v = np.einsum("pij,pj->pi", m, f[sel])
            else:
                qp, w = rules[kind]
                v = cerruti_apply(x[ii, None, :] - qp[kk], f[sel, None, :], mu, nu, w)
                v = np.einsum("pqc->pc", v)  # Σ over the rule's points (5× .sum(axis=1))
            v *= wt[sel, None]
            u[:, 0] += np.bincount(ii, v[:, 0], len(x))
            u[:, 1] += np.bincount(ii, v[:, 1], len(x))
        sel = np.flatnonzero(prev > 0.0)
        sub = {key: val[k[sel]] for key, val in mom.items()}
        vx, vy = point_quadrupole(ddx[sel], ddy[sel], sub, mu, nu)
        u[:, 0] -= np.bincount(i[sel], prev[sel] * vx, len(x))
        u[:, 1] -= np.bincount(i[sel], prev[sel] * vy, len(x))
        return u

    def _smooth_is_flat(self) -> bool:
        return True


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
    Formulas and numerics: :mod:`cellase.substrate.analytic` (and the kernel
    modules it names). Each FA loads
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
    Kernel = half-space kernel + the smooth correction ΔG
    (:mod:`cellase.substrate.layer_kernel`);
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
        ``A = 2(1 − ν²)/(E k γ)`` and ``B = tanh(kh)/(μk)``
        (:mod:`cellase.substrate.layer_kernel`), computed overflow-free for
        any kh. At k = 0 both take their finite limit ``A(0) = B(0) = h/μ``:
        a uniform traction t shears the layer uniformly, ``u = t h/μ``
        (simple shear of a bonded layer; 1/γ ≈ kh/(1 − ν) for small kh). For
        kh → ∞ they tend to the half-space's ``(1 − ν)/(μk)`` and ``1/(μk)``.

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
        inv_gamma_q, th_q = layer_parts(kk * h, self.nu, per_q=True)
        scale = h / self.mu
        return scale * (1.0 - self.nu) * inv_gamma_q, scale * th_q

    _has_smooth = True

    def _smooth(self, dx: NDArray) -> NDArray:
        return layer_correction(dx, self.mu, self.nu, self.thickness)

    def _smooth_is_flat(self) -> bool:
        # ΔG varies on the scale h: a centre value is enough for h ≥ 20 a (error (a/h)²)
        return self.thickness >= 20.0 * self.semi_axes[0]

    def _centre_radial(self) -> tuple:
        # the tables of _smooth_centre, for QuadrupoleSum (which interpolates them the same way)
        f0t, f2t = correction_grid(self.nu)
        c = 1.0 / (4.0 * np.pi * self.mu * self.thickness)
        return f0t, f2t, c, self.thickness, (-(2.0 - self.nu), self.nu), RHO_MAX

    def _smooth_centre(self, r2: NDArray) -> tuple[NDArray, NDArray]:
        # the per-pair definition of what _centre_radial tabulates (tests compare the two)
        # ΔG = c [F₀ I − F₂ (2 x̂x̂ − I)] = c (F₀ + F₂) I − 2 c F₂ X Xᵀ / r², c = 1/(4πμh)
        f0t, f2t = correction_grid(self.nu)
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
        Finite and continuous on and near the patches. Cost: ~40 ns per
        (point, FA) pair (:class:`~cellase.substrate.cerruti.QuadrupoleSum`
        over blocks of 128 points or ~2.6e5 pairs, work arrays ~10 × 128 ×
        n_FA, at most ~30 MB), plus the patch rules of the pairs closer
        than 10 a.

        Examples
        --------
        >>> from cellase.substrate import HalfSpace
        >>> sub = HalfSpace().bind([[0.0, 0.0]], orientations=[0.0])
        >>> u = sub.surface_displacement([[0.0, 0.0], [1.0, 0.0], [50.0, 0.0]], [[1.0, 0.0]])
        >>> u[:, 0].round(4).tolist()      # on the patch centre, its rim, far [µm]
        [0.1485, 0.0936, 0.0014]
        """
        f = self.fa_loads(loads, u)
        pts = as_points(points, "points")
        shape = pts.shape
        flat = pts.reshape(-1, 2)
        out = self.model._field(flat, self.positions, self.angles, f).reshape(shape)
        if include_prestretch:
            out = out + self.prestretch.displacement(pts)
        return out
