"""FTTC (cellase.tfm.fttc) and the Fourier kernels of the analytic substrates.

References are independent of the code under test where it matters: the
plane-strain Navier solution of a bonded layer (tests/test_substrate.py),
direct real-space quadrature with the Hankel-transformed Layer kernel, the
exact FA forces and energies of bound substrates and coupled cells.
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.fft
from networks import SMALL
from test_substrate import navier_layer

import cellase
from cellase.errors import ParameterError
from cellase.substrate import HalfSpace, Layer
from cellase.tfm.fourier import (
    extend,
    field_from_spectra,
    filter_field,
    forward,
    inverse,
    kernel_modes,
    padded_shape,
    spectrum,
)
from cellase.tfm.fttc import (
    ALPHA_GRID,
    PAD_MODES,
    TractionField,
    compare,
    first_moment,
    fttc,
    traction_to_displacement,
)

# -- the Fourier kernels ---------------------------------------------------------------------


@pytest.mark.parametrize("nu", [0.0, 0.3, 0.4993, 0.5])
def test_layer_fourier_kernel_is_the_navier_solution(nu):
    lay = Layer(E=2.0 * (1.0 + nu), nu=nu, thickness=1.0)  # μ = 1, h = 1
    k = np.array([0.05, 0.5, 1.0, 2.0, 5.0])
    a, b = lay.fourier_kernel(k)
    for i, q in enumerate(k):
        lon, tra = navier_layer(q, 1.0, min(nu, 0.49999))  # Navier needs ν < ½
        assert a[i] == pytest.approx(lon, rel=1e-4 if nu == 0.5 else 1e-9)
        assert b[i] == pytest.approx(tra, rel=1e-12)


@pytest.mark.parametrize("nu", [0.0, 0.4993, 0.5])
def test_layer_fourier_kernel_limits(nu):
    lay = Layer(nu=nu, thickness=100.0)
    hm = lay.thickness / lay.mu
    a, b = lay.fourier_kernel([0.0, 1e-9, 1e-6])
    # k = 0: the finite simple-shear limit h/μ, approached continuously (O((kh)²))
    np.testing.assert_allclose(a, hm, rtol=1e-7)
    np.testing.assert_allclose(b, hm, rtol=1e-7)
    assert a[0] == pytest.approx(hm, rel=1e-14) and b[0] == pytest.approx(hm, rel=1e-14)
    # kh → ∞: the half-space, and no overflow or NaN for any finite k
    k = np.array([1.0, 10.0, 1e6, 1e300])
    with np.errstate(all="raise"):
        a, b = lay.fourier_kernel(k)
    ah, bh = HalfSpace(nu=nu).fourier_kernel(k)
    np.testing.assert_allclose(a, ah, rtol=1e-14)
    np.testing.assert_allclose(b, bh, rtol=1e-14)
    assert np.all(np.isfinite(a)) and np.all(a > 0)
    # decreasing in k, longitudinal ≤ transverse (ν ≥ 0)
    k = np.geomspace(1e-4, 10.0, 200)
    a, b = lay.fourier_kernel(k)
    assert np.all(np.diff(a) < 0) and np.all(np.diff(b) < 0)
    assert np.all(a <= b * (1 + 1e-12))


def test_halfspace_fourier_kernel():
    hs = HalfSpace()
    a, b = hs.fourier_kernel([0.0, 0.5])
    assert math.isinf(a[0]) and math.isinf(b[0])
    assert b[1] == pytest.approx(2.0 / hs.mu) and a[1] == pytest.approx((1 - hs.nu) * b[1])


@pytest.mark.parametrize("bad", [-1.0, math.nan, math.inf])
def test_fourier_kernel_rejects_bad_wavenumbers(bad):
    for model in (Layer(), HalfSpace()):
        with pytest.raises(ParameterError, match=r"k\[1\] = "):
            model.fourier_kernel([0.5, bad])


def gaussian_blob(x, y, centre, s, force):
    """Traction [kPa] of a Gaussian blob carrying ``force`` [nN], width s [µm]."""
    r2 = (x - centre[0]) ** 2 + (y - centre[1]) ** 2
    g = np.exp(-r2 / (2 * s * s)) / (2 * np.pi * s * s)
    return np.stack([force[0] * g, force[1] * g])


@pytest.mark.parametrize(
    "thickness, pixel, s", [(10.0, 0.5, 1.0), (100.0, 2.0, 4.0)], ids=["h10", "h100"]
)
def test_fourier_kernel_against_the_real_space_layer(thickness, pixel, s):
    """A smooth blob through ``fourier_kernel`` vs ∫ G(x − y) t(y) dy with the real-space kernel.

    The real-space Layer kernel is the half-space one plus ΔG from Hankel
    transforms (tabulated): an independent path to the displacement. This
    fails for a swapped A/B, a wrong k = 0 limit or a wrong scale.
    """
    model = Layer(thickness=thickness)
    n = 128
    y, x = (np.mgrid[0:n, 0:n] * pixel).astype(float)
    c = np.array([40.0, 50.0]) * pixel
    f = np.array([3.0, -2.0])
    u = traction_to_displacement(gaussian_blob(x, y, c, s, f), pixel, model)
    # reference: fine quadrature of the blob (trapezoid, spectrally exact) at far points
    h = s / 4.0
    q = np.arange(-6 * s, 6 * s + h / 2, h)
    qy, qx = np.meshgrid(q, q, indexing="ij")
    w = (np.exp(-(qx**2 + qy**2) / (2 * s * s)) / (2 * np.pi * s * s) * h * h).ravel()
    src = np.stack([qx.ravel(), qy.ravel()], axis=1) + c
    for di, dj in [(0, 16), (18, 0), (-14, -14), (20, 35), (60, -30), (60, 70)]:  # ≥ 7 s away
        i, j = int(round(c[1] / pixel)) + di, int(round(c[0] / pixel)) + dj
        g = model.kernel(np.array([x[i, j], y[i, j]]) - src)  # (m, 2, 2)
        ref = np.einsum("m,mij,j->i", w, g, f)
        scale = np.abs(model.kernel(np.array([[5 * s, 0.0]]))[0]).max() * np.abs(f).max()
        np.testing.assert_allclose(u[:, i, j], ref, atol=3e-4 * scale, rtol=1e-3)


# -- round trips --------------------------------------------------------------------------------


def band_limited(shape, pixel, seed, kmax_frac=0.5):
    """A smooth random traction field (2, ny, nx) [kPa], |k| < kmax_frac · k_N, zero mean."""
    rng = np.random.default_rng(seed)
    ny, nx = shape
    spec = rng.normal(size=(2, ny, nx // 2 + 1)) + 1j * rng.normal(size=(2, ny, nx // 2 + 1))
    kx = 2 * np.pi * np.fft.rfftfreq(nx, pixel)
    ky = 2 * np.pi * np.fft.fftfreq(ny, pixel)
    kk = np.hypot(kx[None, :], ky[:, None])
    spec *= (kk < kmax_frac * np.pi / pixel) & (kk > 0)
    return np.fft.irfft2(spec, s=shape)


@pytest.mark.parametrize("model", [Layer(), HalfSpace(), Layer(thickness=5.0)], ids=repr)
def test_periodic_round_trip_is_exact(model):
    t = band_limited((48, 64), 0.7, seed=1)  # not square: catches an x/y mix-up
    u = traction_to_displacement(t, 0.7, model, periodic=True)
    tf = fttc(u, 0.7, model, regularization=0.0, pad="none")
    np.testing.assert_allclose(tf.traction, t, atol=1e-9 * np.abs(t).max())
    # the regularised inverse is a filter: α > 0 shrinks it, never grows it
    tf1 = fttc(u, 0.7, model, regularization=1.0, pad="none")
    assert np.linalg.norm(tf1.traction) < np.linalg.norm(t)


def test_confined_round_trip_is_exact():
    pixel = 0.5
    y, x = (np.mgrid[0:56, 0:72] * pixel).astype(float)
    t = gaussian_blob(x, y, (10.0, 12.0), 1.5, (2.0, 1.0))
    t += gaussian_blob(x, y, (25.0, 16.0), 1.0, (-2.0, 0.5))
    t += gaussian_blob(x, y, (18.0, 14.0), 2.0, (0.0, -1.5))  # zero net force
    u = traction_to_displacement(t, pixel)
    tf = fttc(u, pixel, regularization=0.0, support="fov", tol=1e-11, max_iter=500)
    assert tf.info["iterations"] < 150
    np.testing.assert_allclose(tf.traction, t, atol=1e-6 * np.abs(t).max())
    # the direct inversion of the same (non-periodic) field is not exact
    direct = fttc(u, pixel, regularization=0.0)
    assert np.abs(direct.traction - t).max() > 1e-2 * np.abs(t).max()
    # a mask as the support: the traction stays inside it
    inside = (x > 4) & (x < 32) & (y > 2) & (y < 24)
    tm = fttc(u, pixel, regularization=0.0, support=inside, tol=1e-11, max_iter=500)
    assert np.all(tm.traction[:, ~inside] == 0.0)
    np.testing.assert_allclose(tm.traction, t, atol=1e-3 * np.abs(t).max())


# -- the grid computations: each mode and FFT once, the same values ---------------------------


@pytest.mark.parametrize("grid", [(18, 18), (17, 17), (12, 18), (15, 10), (9, 8)])
@pytest.mark.parametrize("model", [Layer(), HalfSpace()], ids=repr)
def test_kernel_modes_are_the_kernels_at_every_mode(grid, model):
    # mirrored k_y rows and (square grids) the transposed triangle: bit for bit the kernel
    # evaluated at every mode of the rfft grid
    py, px = grid
    kx = 2.0 * np.pi * scipy.fft.rfftfreq(px, d=0.3)
    ky = 2.0 * np.pi * scipy.fft.fftfreq(py, d=0.3)
    kk = np.hypot(kx[None, :], ky[:, None])
    live = kk > 0.0
    if px % 2 == 0:
        live[:, -1] = False
    if py % 2 == 0:
        live[py // 2] = False
    safe = np.where(live, kk, 1.0)
    a, b = model.fourier_kernel(safe)
    m = kernel_modes(grid, 0.3, model)
    np.testing.assert_array_equal(m.live, live)
    np.testing.assert_array_equal(m.A, np.where(live, a, 0.0))
    np.testing.assert_array_equal(m.B, np.where(live, b, 0.0))
    np.testing.assert_array_equal(m.ex, kx[None, :] / safe)
    np.testing.assert_array_equal(m.ey, ky[:, None] / safe)


@pytest.mark.parametrize("pad", PAD_MODES)
def test_pruned_transforms_and_tensor_filter_are_the_plain_ones(pad):
    rng = np.random.default_rng(2)
    u = rng.normal(size=(2, 21, 26))
    ext = extend(u, pad)
    grid = padded_shape(u.shape[1:], pad)
    assert ext.shape[1:] == grid
    f = forward(u, pad)
    np.testing.assert_allclose(f, scipy.fft.rfft2(ext), rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        inverse(f, grid, (21, 26)), scipy.fft.irfft2(f, s=grid)[:, :21, :26], rtol=0, atol=1e-14
    )
    # fttc's tensor filter = filtering the longitudinal and transverse parts (the old route)
    tf = fttc(u, 0.5, Layer(), regularization=0.1, pad=pad)
    lam2 = tf.lambda_**2
    spec = spectrum(ext, 0.5, Layer())
    with np.errstate(divide="ignore", invalid="ignore"):
        fa = np.where(spec.live, spec.A / (spec.A**2 + lam2), 0.0)
        fb = np.where(spec.live, spec.B / (spec.B**2 + lam2), 0.0)
    ref = field_from_spectra(spec, fa * spec.lon, fb * spec.tra)[:, :21, :26]
    np.testing.assert_allclose(tf.traction, ref, rtol=0, atol=1e-12 * np.abs(ref).max())
    got = inverse(filter_field(f, spec, lam2), grid, (21, 26))
    np.testing.assert_array_equal(got, tf.traction)


def test_gcv_picks_a_useful_alpha_on_noisy_data():
    pixel = 0.5
    t = band_limited((64, 64), pixel, seed=3, kmax_frac=0.2)
    u = traction_to_displacement(t, pixel, periodic=True)
    rng = np.random.default_rng(4)
    noisy = u + rng.normal(0.0, 0.05 * np.abs(u).max(), u.shape)
    err = {}
    for reg in (0.0, "gcv", "lcurve"):
        tf = fttc(noisy, pixel, regularization=reg, pad="none")
        err[reg] = np.linalg.norm(tf.traction - t) / np.linalg.norm(t)
        if reg != 0.0:
            assert ALPHA_GRID[0] < tf.regularization < ALPHA_GRID[-1]
            assert len(tf.info["gcv"]) == len(ALPHA_GRID)
    assert err["gcv"] < 0.5 * err[0.0]
    assert err["lcurve"] < 0.5 * err[0.0]


# -- definitions (as CoupledResult's) -------------------------------------------------------------


def test_traction_field_measures_are_the_fa_definitions():
    pixel = 0.5
    rng = np.random.default_rng(0)
    ij = np.array([[10, 12], [30, 40], [22, 7], [5, 33]])
    f = rng.normal(size=(4, 2))
    f[-1] -= f.sum(axis=0)  # in balance
    t = np.zeros((2, 40, 50))
    t[:, ij[:, 0], ij[:, 1]] = f.T / pixel**2  # one pixel per force
    tf = TractionField(t, pixel, origin=(-3.0, 2.0))
    pos = np.array([-3.0, 2.0]) + pixel * ij[:, ::-1]  # (x, y) of (row, col)
    assert tf.total_force() == pytest.approx(np.linalg.norm(f, axis=1).sum())
    np.testing.assert_allclose(tf.net_force, 0.0, atol=1e-12)
    np.testing.assert_allclose(tf.dipole_moment, first_moment(pos, f), atol=1e-12)
    assert tf.contractile_moment == pytest.approx(-np.trace(first_moment(pos, f)))
    u = rng.normal(size=t.shape)
    e = 0.5 * sum(f[k] @ u[:, ij[k, 0], ij[k, 1]] for k in range(4))
    assert tf.strain_energy(u) == pytest.approx(e)
    # a mask keeps what is inside it
    m = np.zeros((40, 50), bool)
    m[ij[0, 0], ij[0, 1]] = True
    assert tf.total_force(m) == pytest.approx(np.linalg.norm(f[0]))
    assert tf.masked(m).net_force == pytest.approx(f[0])


def test_dipole_moment_of_a_field_is_first_moment_of_its_pixels():
    # the separable sums over rows and columns: first_moment of every pixel's force about
    # the traction-weighted centre (a field not in balance: the centre matters)
    rng = np.random.default_rng(5)
    t = rng.normal(size=(2, 31, 44)) + 0.3
    tf = TractionField(t, 0.4, origin=(7.0, -3.0))
    forces = t.reshape(2, -1).T * tf.pixel_area
    ref = first_moment(tf.points.reshape(-1, 2), forces, tf.centre)
    np.testing.assert_allclose(tf.dipole_moment, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())


def test_first_moment_is_coupledresult_dipole_moment():
    cell = cellase.build.endothelial_cell(params=SMALL, seed=2)
    res = cellase.couple(cell, Layer())
    x = res.atoms.positions[res.fa_indices, :2]
    x = x - x.mean(axis=0)
    np.testing.assert_allclose(
        res.dipole_moment, np.einsum("ki,kj->ij", x, res.fa_forces_cell), rtol=1e-14
    )


# -- FA patch loads and a coupled cell ------------------------------------------------------------


@pytest.fixture(scope="module")
def patches():
    """Six FAs of a contracting cell-like force set (zero net force) on the SPEC layer."""
    pos = np.array([[-20.0, -5.0], [-12.0, 14.0], [4.0, 18.0], [19.0, 3.0], [10.0, -16.0],
                    [-6.0, -13.0]])  # fmt: skip
    centre = pos.mean(axis=0)
    f = 0.25 * (centre - pos) * np.array([1.0, 0.8])
    f -= f.mean(axis=0)
    sub = Layer().bind(pos, orientations=f)
    pixel = 0.25
    n = 320  # 80 µm
    origin = (-40.0, -40.0)
    ax = origin[0] + pixel * np.arange(n)
    xx, yy = np.meshgrid(ax, ax)
    u = np.moveaxis(sub.surface_displacement(np.stack([xx, yy], axis=-1), f), -1, 0)
    truth = SimpleNamespace(
        fa_forces_cell=f,
        substrate=sub,
        strain_energy=sub.energy(sub.fa_displacements(f)),
        contractile_moment=float(-np.trace(first_moment(pos, f))),
    )
    near = np.min(np.hypot(xx[..., None] - pos[:, 0], yy[..., None] - pos[:, 1]), axis=-1) < 6.0
    return SimpleNamespace(u=u, pixel=pixel, origin=origin, truth=truth, near=near)


@pytest.mark.parametrize("alpha", [0.0, 0.1, 1.0])
def test_fa_patch_loads_recovered(patches, alpha):
    p = patches
    # direct inversion: energy and the moment near the FAs
    tf = fttc(p.u, p.pixel, origin=p.origin, regularization=alpha)
    c = compare(tf, p.truth, mask=p.near)
    tol_e = {0.0: 0.02, 0.1: 0.02, 1.0: 0.05}[alpha]
    assert compare(tf, p.truth).strain_energy_ratio == pytest.approx(1.0, abs=tol_e)
    assert c.contractile_moment_ratio == pytest.approx(1.0, abs=0.01)
    assert c.total_force_ratio == pytest.approx(1.0, abs=0.25)  # ringing of the patch edges
    total = c.total_force_true
    assert np.linalg.norm(tf.net_force) < 0.05 * total
    # confined: also the whole-field moment, and no net force at all
    tc = fttc(p.u, p.pixel, origin=p.origin, regularization=alpha, support="fov")
    cc = compare(tc, p.truth)
    assert cc.contractile_moment_ratio == pytest.approx(1.0, abs=0.01)
    assert cc.strain_energy_ratio == pytest.approx(1.0, abs=tol_e)
    assert np.linalg.norm(tc.net_force) < 1e-9 * total


def test_coupled_cell_compare():
    cell = cellase.build.endothelial_cell(params=SMALL, seed=2)
    res = cellase.couple(cell, Layer())
    pixel, n = 0.5, 200
    centre = 0.5 * (res.substrate.positions.min(axis=0) + res.substrate.positions.max(axis=0))
    origin = centre - 0.5 * (n - 1) * pixel
    tf0 = TractionField(np.zeros((2, n, n)), pixel, tuple(origin))
    u = np.moveaxis(res.surface_displacement(tf0.points), -1, 0)
    tf = fttc(u, pixel, origin=origin, support="fov")
    c = compare(tf, res)
    d = c.as_dict()
    assert d["strain_energy_true"] == pytest.approx(res.strain_energy)
    assert d["contractile_moment_coupled"] == pytest.approx(res.contractile_moment)
    assert c.strain_energy_ratio == pytest.approx(1.0, abs=0.03)
    assert c.contractile_moment_ratio == pytest.approx(1.0, abs=0.01)
    # the coupled state's moment uses the displaced FAs: a few % smaller lever arms
    assert 0.9 < res.contractile_moment / c.contractile_moment_true < 1.0


# -- bad input ------------------------------------------------------------------------------------


def test_bad_input_raises_parameter_error():
    u = np.zeros((2, 16, 16))
    with pytest.raises(ParameterError, match=r"shape \(3, 16, 16\)"):
        fttc(np.zeros((3, 16, 16)), 1.0)
    with pytest.raises(ParameterError, match=r"shape \(2, 16\)"):
        fttc(np.zeros((2, 16)), 1.0)
    bad = u.copy()
    bad[1, 3, 4] = np.nan
    with pytest.raises(ParameterError, match=r"displacement\[1, 3, 4\] = nan"):
        fttc(bad, 1.0)
    for px in (0.0, -0.2, math.nan, "a"):
        with pytest.raises(ParameterError, match="pixel_um"):
            fttc(u, px)
    with pytest.raises(ParameterError, match=r"regularization = -0\.5"):
        fttc(u, 1.0, regularization=-0.5)
    with pytest.raises(ParameterError, match="regularization = 'aic'"):
        fttc(u, 1.0, regularization="aic")
    with pytest.raises(ParameterError, match="pad = 'mirror'"):
        fttc(u, 1.0, pad="mirror")
    with pytest.raises(ParameterError, match="support has shape"):
        fttc(u, 1.0, support=np.ones((8, 8), bool))
    with pytest.raises(ParameterError, match="no Fourier kernel"):
        fttc(u, 1.0, model=object())
    with pytest.raises(ParameterError, match="origin"):
        fttc(u, 1.0, origin=(0.0, math.inf))
    tf = fttc(u, 1.0)
    with pytest.raises(ParameterError, match="mask has shape"):
        tf.total_force(np.ones((16, 15), bool))
    with pytest.raises(ParameterError, match=r"displacement has shape \(2, 4, 4\)"):
        tf.strain_energy(np.zeros((2, 4, 4)))
    with pytest.raises(ParameterError, match="needs the displacement"):
        TractionField(np.zeros((2, 4, 4)), 1.0).strain_energy()
