"""Analytic substrates (HalfSpace, Layer) and the SubstrateCalculator.

Every reference value here is computed independently of the implementation:
closed-form point-load fields, the covariogram form of the patch integrals,
brute-force quadrature, the plane-strain Navier solution of a bonded layer,
direct Hankel quadrature.
"""

import math

import numpy as np
import pytest
from ase.calculators.mixing import SumCalculator
from scipy import integrate, special
from scipy.linalg import expm

import cellase
from cellase.calculators import NetworkCalculator
from cellase.errors import ParameterError, TopologyError
from cellase.optimize import Newton
from cellase.relaxation import prepare
from cellase.substrate import (
    HalfSpace,
    Layer,
    Prestretch,
    SubstrateCalculator,
    analytic,
    default_material,
    orientation_angles,
    patch_self_compliance,
)
from cellase.substrate.cerruti import QuadrupoleSum, point_quadrupole, second_moments
from cellase.substrate.layer_kernel import correction_spectra, correction_splines
from cellase.substrate.patches import chord_field, pair_compliance

MU, NU = 2.332, 0.4993
A, B = 1.0, 0.5


# -- shared fixtures ---------------------------------------------------------------------


@pytest.fixture(scope="module")
def cell():
    return cellase.build.endothelial_cell(seed=1)


@pytest.fixture(scope="module")
def fa(cell):
    return cell.positions[cell.arrays["fa"], :2]


@pytest.fixture(scope="module")
def fa_loads(cell):
    return cellase.relax(cell, 0.0).fa_forces


@pytest.fixture(scope="module")
def half_bound(fa, fa_loads):
    return HalfSpace().bind(fa, orientations=fa_loads)


@pytest.fixture(scope="module")
def layer_bound(fa, fa_loads):
    return Layer().bind(fa, orientations=fa_loads)


# -- independent references ----------------------------------------------------------------


def cerruti_closed_form(x, f, E, nu):
    """Boussinesq–Cerruti surface displacement of a tangential point force f at the origin."""
    r = np.linalg.norm(x, axis=-1, keepdims=True)
    return (1 + nu) / (np.pi * E) * ((1 - nu) * f / r + nu * x * (x @ f)[..., None] / r**3)


def g_dir(phi, mu=MU, nu=NU):
    n = np.array([np.cos(phi), np.sin(phi)])
    return ((1 - nu) * np.eye(2) + nu * np.outer(n, n)) / (2 * np.pi * mu)


def ellipse_covariogram(z, a=A, b=B):
    """Area of E ∩ (E + z) for the ellipse x²/a² + y²/b² ≤ 1 (the disc's, scaled)."""
    s = min(np.hypot(z[0] / a, z[1] / b), 2.0)
    return a * b * (2 * np.arccos(s / 2) - (s / 2) * np.sqrt(4 - s * s))


def covariogram_compliance(i, j, shift=(0.0, 0.0), tol=1e-9):
    """(1/A²) ∫∫ G(x − y) over E and E + shift, as ∫ G(z) |E ∩ (E + z + shift)| dz (polar z)."""
    area = np.pi * A * B
    d = np.asarray(shift)

    def f(rho, phi):
        z = rho * np.array([np.cos(phi), np.sin(phi)])
        return g_dir(phi)[i, j] * ellipse_covariogram(z + d)

    rmax = 2 * A + np.linalg.norm(d)
    v, _ = integrate.dblquad(f, 0, 2 * np.pi, 0, rmax, epsabs=1e-12, epsrel=tol)
    return v / area**2


def polar_rule(nr, nt):
    x, w = np.polynomial.legendre.leggauss(nr)
    r = 0.5 * (x + 1)
    w = w * r
    t = (np.arange(nt) + 0.5) * 2 * np.pi / nt
    pts = np.stack([np.outer(r, np.cos(t)).ravel(), np.outer(r, np.sin(t)).ravel()], 1)
    return pts, (np.outer(w, np.ones(nt)).ravel() / np.sum(np.outer(w, np.ones(nt))))


def ellipse_points(centre, angle, nr=24, nt=48):
    xi, w = polar_rule(nr, nt)
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    return np.asarray(centre) + (xi * [A, B]) @ rot.T, w


# -- material ------------------------------------------------------------------------------


def test_default_material_from_neo_hookean_constants():
    E, nu = default_material()
    mu, kappa = 2 * 1.166, 2 / 1.2008e-3
    assert kappa == pytest.approx(1665.56, abs=0.01)
    assert nu == pytest.approx((3 * kappa - 2 * mu) / (2 * (3 * kappa + mu)), rel=1e-14)
    assert nu == pytest.approx(0.4993, abs=1e-4)
    assert E == pytest.approx(2 * mu * (1 + nu), rel=1e-14)
    assert E == pytest.approx(6.99, abs=0.01)
    hs = HalfSpace()
    assert (hs.E, hs.nu, hs.mu) == pytest.approx((E, nu, mu))
    assert Layer().thickness == 100.0


# -- half-space --------------------------------------------------------------------------


@pytest.mark.parametrize("nu", [0.0, 0.3, 0.4993, 0.5])
def test_far_field_is_boussinesq_cerruti(nu):
    E = 5.0
    f = np.array([3.0, -1.5])
    sub = HalfSpace(E=E, nu=nu).bind([[0.0, 0.0]], orientations=[0.7])
    phi = np.linspace(0, 2 * np.pi, 37)
    errs = []
    for r in (40.0, 300.0):
        x = np.c_[r * np.cos(phi), r * np.sin(phi)]
        ref = cerruti_closed_form(x, f, E, nu)
        got = sub.surface_displacement(x, [f])
        errs.append(np.linalg.norm(got - ref, axis=1) / np.linalg.norm(ref, axis=1) * (r / A) ** 2)
    # the 2 × 1 µm patch differs from a point load by its second moments only: the
    # relative difference is c(φ) (a/r)², with the same c at every distance
    assert np.all(errs[0] < 0.4)
    np.testing.assert_allclose(errs[0], errs[1], rtol=1e-3, atol=1e-5)
    x = np.c_[40 * np.cos(phi), 40 * np.sin(phi)]
    # the point kernel itself is the closed form exactly
    np.testing.assert_allclose(
        HalfSpace(E=E, nu=nu).kernel(x) @ f, cerruti_closed_form(x, f, E, nu), rtol=1e-13
    )


def test_self_compliance_closed_form_vs_covariogram_integral():
    c = patch_self_compliance(A, B, MU, NU)
    ref = [covariogram_compliance(0, 0, tol=1e-7), covariogram_compliance(1, 1, tol=1e-7)]
    np.testing.assert_allclose(c.diagonal(), ref, rtol=1e-7)
    assert c[0, 1] == 0.0
    # a circle of radius a: 4 (2 − ν) / (3 π² μ a)
    circ = patch_self_compliance(0.7, 0.7, MU, NU)
    np.testing.assert_allclose(circ, np.eye(2) * 4 * (2 - NU) / (3 * np.pi**2 * MU * 0.7))
    # the SPEC patch: stiffer across than along the major axis, ~8 nN/µm
    k = 1 / c.diagonal()
    assert 7.8 < k[0] < 8.1 and 8.7 < k[1] < 9.0


def test_overlapping_patches_vs_covariogram_integral():
    shift = np.array([1.3 * np.cos(0.4), 1.3 * np.sin(0.4)])  # 1.3 µm apart, overlapping
    got = pair_compliance(np.zeros((1, 2)), np.zeros(1), shift[None], np.zeros(1), A, B, MU, NU)[0]
    ref = covariogram_compliance(0, 0, shift, tol=1e-6)
    assert got[0, 0] == pytest.approx(ref, rel=2e-5)
    # at zero distance the pair formula reproduces the self term
    zero = pair_compliance(
        np.zeros((1, 2)), np.zeros(1), np.zeros((1, 2)), np.zeros(1), A, B, MU, NU
    )
    np.testing.assert_allclose(zero[0], patch_self_compliance(A, B, MU, NU), atol=1e-15)


def test_separated_patches_vs_gauss_product_rule():
    c1, t1, c2, t2 = np.array([0.0, 0.0]), 0.3, np.array([2.6, 1.6]), 1.9  # no overlap
    p1, w1 = ellipse_points(c1, t1, 24, 48)
    p2, w2 = ellipse_points(c2, t2, 24, 48)
    dx = p1[:, None, :] - p2[None, :, :]
    r = np.linalg.norm(dx, axis=-1)
    g = ((1 - NU) * np.eye(2) / r[..., None, None]) + NU * dx[..., :, None] * dx[..., None, :] / (
        r[..., None, None] ** 3
    )
    ref = np.einsum("p,q,pqij->ij", w1, w2, g) / (2 * np.pi * MU)
    got = pair_compliance(c1[None], np.array([t1]), c2[None], np.array([t2]), A, B, MU, NU)[0]
    np.testing.assert_allclose(got, ref, rtol=0, atol=2e-5 * np.abs(ref).max())


def _ray_length(x, phi, c, angle):
    """Length of {ρ ≥ 0 : x + ρ n(φ) inside the ellipse} (quadratic in ρ)."""
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    xl = rot.T @ (x - c)
    nl = rot.T @ np.array([np.cos(phi), np.sin(phi)])
    qa = (nl[0] / A) ** 2 + (nl[1] / B) ** 2
    qb = 2 * (xl[0] * nl[0] / A**2 + xl[1] * nl[1] / B**2)
    qc = (xl[0] / A) ** 2 + (xl[1] / B) ** 2 - 1
    disc = qb * qb - 4 * qa * qc
    if disc <= 0:
        return 0.0
    r1, r2 = (-qb - np.sqrt(disc)) / (2 * qa), (-qb + np.sqrt(disc)) / (2 * qa)
    return max(r2, 0.0) - max(r1, 0.0)


@pytest.mark.parametrize("where", [0.0, 0.6, 0.999, 1.02, 2.0])
def test_patch_field_vs_polar_quadrature(where):
    c, angle = np.array([0.3, -0.2]), 0.7
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    x = c + rot @ np.array([A * where * np.cos(0.9), B * where * np.sin(0.9)])
    ref = np.zeros((2, 2))
    for i, j in ((0, 0), (0, 1), (1, 1)):
        ref[i, j] = integrate.quad(
            lambda p, i=i, j=j: g_dir(p)[i, j] * _ray_length(x, p, c, angle),
            0, 2 * np.pi, limit=400, epsabs=1e-12,
        )[0] / (np.pi * A * B)  # fmt: skip
    ref[1, 0] = ref[0, 1]
    got = chord_field(x[None], c[None], np.array([angle]), A, B, MU, NU)[0]
    np.testing.assert_allclose(got, ref, atol=1e-8 * np.abs(ref).max())


@pytest.mark.parametrize("which", ["half", "layer"])
def test_compliance_spd_and_symmetric_on_a_real_cell(which, half_bound, layer_bound):
    sub = half_bound if which == "half" else layer_bound
    g = sub.compliance()
    n = sub.n_fa
    assert 200 <= n <= 300 and g.shape == (2 * n, 2 * n)
    np.testing.assert_array_equal(g, g.T)  # reciprocity: G_kl = G_lkᵀ
    ev = np.linalg.eigvalsh(g)
    assert ev.min() > ev.max() / 5000  # positive definite, condition number < 5000
    k = sub.stiffness()
    np.testing.assert_allclose(k @ g, np.eye(2 * n), atol=1e-9)
    assert np.all(np.linalg.eigvalsh(k) > 0)


def test_incompressible_limit_is_exact(fa):
    sub = HalfSpace(nu=0.5).bind(fa[:40])
    assert np.all(np.isfinite(sub.compliance())) and np.all(
        np.linalg.eigvalsh(sub.stiffness()) > 0
    )
    sub = Layer(nu=0.5, thickness=50.0).bind(fa[:40])
    assert np.all(np.linalg.eigvalsh(sub.stiffness()) > 0)


def test_rotating_everything_rotates_the_compliance(fa):
    ang = orientation_angles(None, fa[:30])
    alpha = 0.83
    rot = np.array([[np.cos(alpha), -np.sin(alpha)], [np.sin(alpha), np.cos(alpha)]])
    g0 = HalfSpace().bind(fa[:30], ang).compliance().reshape(30, 2, 30, 2)
    g1 = HalfSpace().bind(fa[:30] @ rot.T, ang + alpha).compliance().reshape(30, 2, 30, 2)
    np.testing.assert_allclose(g1, np.einsum("ia,kalb,jb->kilj", rot, g0, rot), atol=1e-12)


def test_stiffness_scales_with_E(fa):
    k1 = HalfSpace(E=3.0, nu=0.45).bind(fa[:25]).stiffness()
    k2 = HalfSpace(E=6.0, nu=0.45).bind(fa[:25]).stiffness()
    np.testing.assert_allclose(k2, 2 * k1, rtol=1e-10)
    l1 = Layer(E=3.0, nu=0.45, thickness=40.0).bind(fa[:25]).stiffness()
    l2 = Layer(E=6.0, nu=0.45, thickness=40.0).bind(fa[:25]).stiffness()
    np.testing.assert_allclose(l2, 2 * l1, rtol=1e-10)


@pytest.mark.parametrize("which", ["half", "layer"])
def test_field_averaged_over_patches_is_the_fa_displacement(
    which, half_bound, layer_bound, fa_loads
):
    sub = half_bound if which == "half" else layer_bound
    u = sub.fa_displacements(fa_loads)
    for k in (0, 17, 100, 200):  # incl. FAs whose patches overlap others
        pts, w = ellipse_points(sub.positions[k], sub.angles[k], 20, 40)
        avg = w @ sub.surface_displacement(pts, fa_loads)
        np.testing.assert_allclose(avg, u[k], atol=2e-5 * np.abs(u).max())
    # giving u instead of the loads is the same field
    pts = sub.positions[:5] + 0.3
    np.testing.assert_allclose(
        sub.surface_displacement(pts, u=u), sub.surface_displacement(pts, fa_loads), rtol=1e-8
    )


def test_field_is_finite_and_smooth_across_tiers():
    sub = HalfSpace().bind([[0.0, 0.0]], orientations=[0.4])
    # along a ray from the patch centre through every tier boundary (2.5–3 a, 8–10 a)
    t = np.linspace(0.0, 14.0, 14001)
    x = np.c_[t * np.cos(1.1), t * np.sin(1.1)]
    u = sub.surface_displacement(x, [[1.0, 0.5]])
    assert np.all(np.isfinite(u))
    assert np.abs(u).max() < 0.15  # ~ f × self compliance, no blow-up on the patch
    # second differences: no steps in the gradient away from the rim (log-singular there)
    d2 = np.abs(np.diff(u, 2, axis=0))[:, 0]
    off_rim = t[1:-1] > 2.0
    assert d2[off_rim].max() < 1e-7


def _dense_reference(model, x, pos, mom):
    """The dense far field as the models summed it before QuadrupoleSum: point_quadrupole."""
    dx = x[:, 0, None] - pos[None, :, 0]
    dy = x[:, 1, None] - pos[None, :, 1]
    extra = model._smooth_centre(dx * dx + dy * dy) if model._has_smooth else None
    ux, uy = point_quadrupole(dx, dy, mom, model.mu, model.nu, extra, reduce=True)
    return np.stack([ux, uy], axis=1)


@pytest.mark.parametrize(
    "model",
    [HalfSpace(), Layer(), Layer(thickness=1.0), Layer(nu=0.0), HalfSpace(nu=0.5)],
    ids=repr,
)
def test_quadrupole_sum_is_point_quadrupole(model):
    # the regrouped dense field equals point_quadrupole (+ the layer's ΔG at the centres)
    # summed over all pairs: on an FA centre (r = 0), far beyond the ΔG table (ρ > 50 for
    # h = 1 µm), and block after block through the same work arrays
    rng = np.random.default_rng(3)
    pos = rng.uniform(-40.0, 40.0, (23, 2))
    loads = rng.normal(size=(23, 2))
    mom = second_moments(rng.uniform(-np.pi, np.pi, 23), *model.semi_axes, loads)
    dense = QuadrupoleSum(pos, mom, model.mu, model.nu, model._centre_radial(), block=16)
    sets = [rng.uniform(-120.0, 120.0, (16, 2)), np.r_[pos[:3], pos[:2] + 1e-2], [[600.0, 0.0]]]
    for x in sets:
        x = np.asarray(x, dtype=float)
        ref = _dense_reference(model, x, pos, mom)
        u, dx, dy, r2 = dense.block(x)
        # round-off of the terms, point load ~ 1/r and quadrupole ~ a²/r³ (far out the
        # layer's ΔG cancels the half-space kernel; near a centre the quadrupole is huge)
        with np.errstate(divide="ignore"):
            inv = np.where(r2 > 0, 1.0 / np.sqrt(r2), 0.0)
        terms = ((inv + inv**3) * np.hypot(*loads.T)).sum(axis=1) / model.mu
        assert np.all(np.abs(u - ref).max(axis=1) <= 1e-14 * terms)
        np.testing.assert_array_equal(r2, dx * dx + dy * dy)


@pytest.mark.parametrize("model", [HalfSpace(), Layer(), Layer(thickness=5.0)], ids=repr)
def test_surface_field_does_not_depend_on_the_blocks(model, monkeypatch):
    # blocks of the dense part and passes of the near-pair corrections are only a schedule
    rng = np.random.default_rng(4)
    sub = model.bind(rng.uniform(-20.0, 20.0, (30, 2)))
    loads = rng.normal(size=(30, 2))
    x = np.r_[rng.uniform(-30.0, 30.0, (700, 2)), sub.positions + 0.3]
    ref = sub.surface_displacement(x, loads)
    monkeypatch.setattr(analytic, "_BLOCK", 7)
    monkeypatch.setattr(analytic, "_CHUNK", 50)
    np.testing.assert_allclose(sub.surface_displacement(x, loads), ref, rtol=1e-12, atol=1e-13)
    monkeypatch.setattr(analytic, "_PAIRS", 40)  # one point per block
    np.testing.assert_allclose(sub.surface_displacement(x, loads), ref, rtol=1e-12, atol=1e-13)


# -- layer ------------------------------------------------------------------------------------


def navier_layer(k, h, nu, mu=1.0):
    """Surface compliances (longitudinal, transverse) of a bonded layer, plane strain."""
    lam = 2 * mu * nu / (1 - 2 * nu)
    c = lam + 2 * mu
    i = 1j
    # y = (U, W, U', W'), U = u_x(z) e^{ikx}, W = u_z(z) e^{ikx}; z = 0 bonded, z = h loaded
    m = np.array(
        [
            [0, 0, 1, 0],
            [0, 0, 0, 1],
            [c * k * k / mu, 0, 0, -(lam + mu) * i * k / mu],
            [0, mu * k * k / c, -(lam + mu) * i * k / c, 0],
        ],
        complex,
    )
    p = expm(m * h)
    # σ_xz = μ(U' + ikW) = 1 and σ_zz = λ ik U + (λ + 2μ) W' = 0 at z = h
    lhs = np.array(
        [
            [mu * (p[2, 2] + i * k * p[1, 2]), mu * (p[2, 3] + i * k * p[1, 3])],
            [lam * i * k * p[0, 2] + c * p[3, 2], lam * i * k * p[0, 3] + c * p[3, 3]],
        ]
    )
    al, be = np.linalg.solve(lhs, [1.0, 0.0])
    longitudinal = (p[0, 2] * al + p[0, 3] * be).real
    transverse = math.sinh(k * h) / (mu * k * math.cosh(k * h))  # μ U'' = μk² U, U(0)=0
    return longitudinal, transverse


@pytest.mark.parametrize("nu", [0.0, 0.3, 0.49])
def test_layer_fourier_kernel_is_the_navier_solution(nu):
    for q in (0.05, 0.5, 1.0, 2.0, 5.0):
        f0, f2 = correction_spectra(np.array([q]), nu)
        # A μk = (1 − ν) + (f₀ + f₂)/2, B μk = 1 + (f₀ − f₂)/2 (μ = 1, h = 1, k = q)
        lon, tra = navier_layer(q, 1.0, nu)
        assert ((1 - nu) + 0.5 * (f0[0] + f2[0])) / q == pytest.approx(lon, rel=1e-9)
        assert (1 + 0.5 * (f0[0] - f2[0])) / q == pytest.approx(tra, rel=1e-12)
    # kh → ∞: the half-space kernel 2(1+ν)/(E k³)[k²δ − ν kk], i.e. no correction
    assert np.abs(correction_spectra(np.array([40.0]), nu)).max() < 1e-30


def test_layer_correction_vs_direct_hankel_quadrature():
    nu = 0.4993
    s0, s2 = correction_splines(nu)
    for rho in (0.0, 0.4, 1.0, 3.0):
        f0 = integrate.quad(
            lambda q, rho=rho: correction_spectra(np.array([q]), nu)[0][0] * special.j0(q * rho),
            0, 60,
            limit=400, epsabs=1e-13,
        )[0]  # fmt: skip
        f2 = integrate.quad(
            lambda q, rho=rho: correction_spectra(np.array([q]), nu)[1][0]
            * special.jv(2, q * rho),
            0, 60,
            limit=400, epsabs=1e-13,
        )[0]  # fmt: skip
        assert float(s0(rho)) == pytest.approx(f0, abs=1e-9)
        assert float(s2(rho)) == pytest.approx(f2, abs=1e-9)
    # far away the layer kernel vanishes: ΔG = −G_half-space
    lay = Layer(thickness=2.0)
    x = np.array([[150.0, 40.0]])
    np.testing.assert_allclose(
        lay.kernel(x), 0.0, atol=1e-12 * np.abs(HalfSpace().kernel(x)).max()
    )


def test_layer_tends_to_halfspace(fa):
    r = np.geomspace(1.0, 100.0, 12)
    x = np.c_[r * np.cos(0.3), r * np.sin(0.3)]
    g_half = HalfSpace().kernel(x)
    g_lay = Layer(thickness=1e4).kernel(x)
    scale = np.abs(g_half).max(axis=(1, 2))[:, None, None]
    assert np.abs(g_lay - g_half).max(axis=(1, 2)).max() / scale.min() < 0.01
    assert np.all(np.abs(g_lay - g_half) / scale < 0.01)
    c_half = HalfSpace().bind(fa[:40]).compliance()
    c_lay = Layer(thickness=1e4).bind(fa[:40]).compliance()
    assert np.abs(c_lay - c_half).max() < 0.01 * np.abs(c_half).max()
    c_100 = Layer(thickness=100.0).bind(fa[:40]).compliance()
    assert np.abs(c_100 - c_half).max() > np.abs(c_lay - c_half).max()  # converges with h


def test_thinner_layer_is_stiffer(fa):
    g100 = Layer(thickness=100.0).bind(fa[:40]).compliance()
    g20 = Layer(thickness=20.0).bind(fa[:40]).compliance()
    ghalf = HalfSpace().bind(fa[:40]).compliance()
    # the compliance falls with h as a quadratic form: G(h₁) − G(h₂) is PSD for h₁ > h₂
    for big, small in ((ghalf, g100), (g100, g20)):
        ev = np.linalg.eigvalsh(big - small)
        assert ev.min() > -1e-9 * np.abs(big).max()
        assert ev.max() > 0
    assert np.all(np.diag(np.linalg.inv(g20)) > np.diag(np.linalg.inv(g100)))


def test_thin_layer_field_consistent_with_compliance():
    pos = np.array([[0.0, 0.0], [2.5, 0.8], [7.0, -3.0]])
    sub = Layer(thickness=8.0).bind(pos, orientations=[0.2, 1.3, -0.4])
    loads = np.array([[1.0, -0.5], [-0.3, 0.8], [0.2, 0.1]])
    u = sub.fa_displacements(loads)
    for k in range(3):
        pts, w = ellipse_points(pos[k], sub.angles[k], 20, 40)
        avg = w @ sub.surface_displacement(pts, loads)
        np.testing.assert_allclose(avg, u[k], atol=2e-4 * np.abs(u).max())


# -- pre-stretch ---------------------------------------------------------------------------------


def test_prestretch_background_field(fa, fa_loads):
    sub = HalfSpace().bind(fa, orientations=fa_loads, area_strain=0.1)
    lam = math.sqrt(1.1)
    np.testing.assert_allclose(sub.reference_positions, lam * fa)
    # linear superposition: the cell's FA response is that of the unstretched substrate
    np.testing.assert_allclose(sub.stiffness(), HalfSpace().bind(fa, fa_loads).stiffness())
    # far from the cell the surface area strain is the imposed 10 %
    h = 1e-3
    x0 = np.array([800.0, -600.0])
    pts = x0 + np.array([[0, 0], [h, 0], [0, h]])
    u = sub.surface_displacement(pts, fa_loads, include_prestretch=True)
    grad = np.stack([(u[1] - u[0]) / h, (u[2] - u[0]) / h], axis=1)
    assert np.linalg.det(np.eye(2) + grad) - 1 == pytest.approx(0.10, abs=1e-6)
    with pytest.raises(ParameterError, match="area_strain"):
        Prestretch(-1.0)


# -- bad input -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: HalfSpace(E=0.0), "E = 0.0"),
        (lambda: HalfSpace(E=-3), "E = -3"),
        (lambda: HalfSpace(E=float("nan")), "E = nan"),
        (lambda: HalfSpace(E="soft"), "E = 'soft'"),
        (lambda: HalfSpace(nu=0.6), r"nu = 0.6 .*\(-1, 0.5\]"),
        (lambda: HalfSpace(nu=-1.0), r"nu = -1.0"),
        (lambda: HalfSpace(nu=float("nan")), "nu = nan"),
        (lambda: Layer(thickness=0.0), "thickness = 0.0"),
        (lambda: Layer(thickness=-5), "thickness = -5"),
        (lambda: HalfSpace(patch_size=(1.0, 2.0)), "major axis"),
        (lambda: HalfSpace(patch_size=(2.0, 0.0)), "minor axis"),
    ],
)
def test_bad_material_raises(make, match):
    with pytest.raises(ParameterError, match=match):
        make()


def test_bad_arrays_raise():
    hs = HalfSpace()
    with pytest.raises(ParameterError, match=r"positions has shape \(3,\)"):
        hs.bind([1.0, 2.0, 3.0])
    with pytest.raises(ParameterError, match=r"positions\[1, 0\] = nan is not finite"):
        hs.bind([[0.0, 0.0], [np.nan, 1.0]])
    with pytest.raises(ParameterError, match=r"orientations has shape \(3,\)"):
        hs.bind([[0.0, 0.0], [5.0, 1.0]], orientations=[0.0, 1.0, 2.0])
    with pytest.raises(ParameterError, match=r"orientations\[0\] = \[0.0, 0.0\]"):
        hs.bind([[0.0, 0.0], [5.0, 1.0]], orientations=[[0.0, 0.0], [1.0, 0.0]])
    sub = hs.bind([[0.0, 0.0], [5.0, 1.0]])
    with pytest.raises(ParameterError, match=r"u has shape \(3, 2\); expected \(2, 2\)"):
        sub.forces(np.zeros((3, 2)))
    with pytest.raises(ParameterError, match=r"u\[0, 1\] = inf"):
        sub.forces([[0.0, np.inf], [0.0, 0.0]])
    with pytest.raises(ParameterError, match="exactly one of loads"):
        sub.surface_displacement([[1.0, 1.0]])
    with pytest.raises(ParameterError, match=r"points\[0, 1\] = nan"):
        sub.surface_displacement([[1.0, np.nan]], np.zeros((2, 2)))
    with pytest.raises(ParameterError, match="singular at r = 0"):
        hs.kernel([0.0, 0.0])


def test_coincident_fas_raise_a_clear_error():
    from cellase.errors import GeometryError

    sub = HalfSpace().bind([[0.0, 0.0], [0.0, 0.0], [9.0, 0.0]], orientations=[0.0, 0.0, 1.0])
    with pytest.raises(GeometryError, match="closest FAs are 0 and 1, 0 µm apart"):
        sub.stiffness()


def test_orientations_angles_or_vectors(fa):
    vec = np.c_[np.cos([0.1, 2.0]), np.sin([0.1, 2.0])] * 3.0
    np.testing.assert_allclose(orientation_angles(vec, fa[:2]), [0.1, 2.0])
    towards = orientation_angles(None, fa[:5])
    d = fa[:5].mean(axis=0) - fa[:5]
    np.testing.assert_allclose(
        np.c_[np.cos(towards), np.sin(towards)] * np.hypot(*d.T)[:, None], d
    )


# -- calculator ----------------------------------------------------------------------------------


def test_calculator_energy_forces_hessian(cell, half_bound):
    atoms = cell.copy()
    calc = SubstrateCalculator(half_bound)
    atoms.calc = calc
    fa_idx = np.flatnonzero(atoms.arrays["fa"])
    rng = np.random.default_rng(5)
    atoms.positions[fa_idx, :2] += rng.normal(scale=0.05, size=(len(fa_idx), 2))
    e0 = atoms.get_potential_energy()
    f = atoms.get_forces()
    assert np.all(f[~atoms.arrays["fa"]] == 0) and np.all(f[:, 2] == 0)
    assert atoms.get_potential_energies().sum() == pytest.approx(e0, rel=1e-12)
    # forces are −dE/dx (central differences; E is quadratic so they are exact up to round-off)
    h = 1e-4
    for k in fa_idx[[0, 50, 150]]:
        for c in range(2):
            p = atoms.positions.copy()
            p[k, c] += h
            atoms.positions = p
            ep = atoms.get_potential_energy()
            p[k, c] -= 2 * h
            atoms.positions = p
            em = atoms.get_potential_energy()
            p[k, c] += h
            atoms.positions = p
            assert -(ep - em) / (2 * h) == pytest.approx(f[k, c], rel=1e-6, abs=1e-9)
    hess = calc.get_hessian(atoms)
    assert hess.shape == (2 * len(atoms), 2 * len(atoms))
    dof = (2 * fa_idx[:, None] + np.arange(2)).ravel()
    np.testing.assert_allclose(hess[dof][:, dof].toarray(), half_bound.stiffness())
    assert hess.nnz == len(dof) ** 2
    u = calc.fa_displacements(atoms)
    np.testing.assert_allclose(f[fa_idx, :2].ravel(), -half_bound.stiffness() @ u.ravel())


def test_calculator_binds_a_model_to_the_fa_reference(cell):
    atoms = prepare(cell, area_strain=0.1)
    atoms.set_constraint()
    atoms.calc = SubstrateCalculator(HalfSpace(), area_strain=0.1)
    # prepare() puts the FAs at √1.1 X: u = 0
    assert atoms.get_potential_energy() == pytest.approx(0.0, abs=1e-20)
    assert np.abs(atoms.get_forces()).max() < 1e-12
    with pytest.raises(TopologyError, match="no FA nodes"):
        no_fa = cell.copy()
        no_fa.arrays["fa"][:] = False
        no_fa.calc = SubstrateCalculator(HalfSpace())
        no_fa.get_potential_energy()
    with pytest.raises(ParameterError, match="SubstrateModel"):
        SubstrateCalculator("halfspace")


@pytest.fixture(scope="module")
def small_cell():
    from networks import SMALL

    return cellase.build.endothelial_cell(params=SMALL, seed=2)


@pytest.mark.parametrize("E", [7.0, 1e5])
def test_coupled_cell_and_substrate(small_cell, E):
    atoms = prepare(small_cell, area_strain=0.0)
    atoms.set_constraint()  # the FAs are free: the substrate holds them
    sub = HalfSpace(E=E).bind(atoms.arrays["reference"][atoms.arrays["fa"], :2])
    net = NetworkCalculator(activated=True)
    atoms.calc = SumCalculator([net, SubstrateCalculator(sub)])  # Newton sums the Hessians
    assert Newton(atoms, logfile=None, norm="l2").run(fmax=1e-7, steps=200)
    fa_idx = np.flatnonzero(atoms.arrays["fa"])
    u = atoms.positions[fa_idx, :2] - sub.reference_positions
    net.calculate(atoms, ["forces"])
    f_cell = net.results["forces"][fa_idx, :2]  # force the network exerts on the FAs
    # equilibrium at every FA: f_S + f_C = 0, i.e. u = G f_C
    np.testing.assert_allclose(sub.forces(u) + f_cell, 0.0, atol=1e-6)
    np.testing.assert_allclose(u, sub.fa_displacements(f_cell), atol=1e-6 * np.abs(u).max())
    if E > 1e4:  # a very stiff substrate: FAs hardly move, forces are the rigid ones
        rigid = cellase.relax(small_cell, 0.0)
        assert np.abs(u).max() < 2e-4
        np.testing.assert_allclose(
            f_cell, rigid.fa_forces, atol=1e-2 * np.abs(rigid.fa_forces).max()
        )
    else:
        assert np.abs(u).max() > 0.1  # a 7 kPa gel gives way by a fraction of a µm


def test_layer_compliance_adds_the_patch_averaged_correction_to_the_half_space():
    """C_layer − C_half-space is Σ_pq w_p w_q ΔG(x_ip − x_jq) over the patches' rules.

    70 FAs, so the row bands of the assembly (64 FAs, evaluated from the
    diagonal on and mirrored) end inside the matrix; a 10 µm layer, so that
    ΔG varies across the 60 µm spread of the FAs.
    """
    from cellase.substrate.layer_kernel import layer_correction
    from cellase.substrate.patches import patch_points

    rng = np.random.default_rng(3)
    pos = rng.uniform(0.0, 60.0, (70, 2))
    ang = rng.uniform(0.0, np.pi, 70)
    layer = Layer(thickness=10.0)
    half = HalfSpace(E=layer.E, nu=layer.nu)
    diff = (
        layer.bind(pos, orientations=ang).compliance()
        - half.bind(pos, orientations=ang).compliance()
    )
    a, b = layer.semi_axes
    pts, w = patch_points(pos, ang, a, b, "moment4")
    dx = pts[:, :, None, None, :] - pts[None, None, :, :, :]  # (i, p, j, q, 2)
    dg = layer_correction(dx, layer.mu, layer.nu, layer.thickness)
    ref = np.einsum("p,q,ipjqkl->ikjl", w, w, dg).reshape(140, 140)
    ref = 0.5 * (ref + ref.T)
    np.testing.assert_allclose(diff, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
