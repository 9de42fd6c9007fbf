"""Marker images, the cubic B-spline basis and the elastic registration (SPEC §7).

Reference values are independent of the implementation: closed-form affine
fields, finite differences, brute-force quadrature, explicit design
matrices, the least-squares projection of the exact field, and SimpleITK's
B-spline registration.

Synthetic images: markers at the TFM density (0.25 /µm² at 0.229 µm/px, one
per ~76 px²) drawn over an area larger than the image, 9 px spots; the
deformed image has the markers at x + u(x).
"""

import math

import numpy as np
import pytest
from scipy.integrate import trapezoid

from cellase.errors import FileFormatError, ParameterError
from cellase.tfm.bspline import BSplineGrid, bspline3, local_weights
from cellase.tfm.images import load_image, render_spots, save_image, to_uint16
from cellase.tfm.levels import Level
from cellase.tfm.pyramid import CubicImage, level_shape, resample
from cellase.tfm.registration import (
    RegistrationResult,
    bending_matrix,
    register,
    regularization_matrix,
    similarity,
)

PX_PER_MARKER = 1.0 / (0.25 * 0.229**2)  # ≈ 76 px²


def markers(shape, seed=0, margin=30.0):
    ny, nx = shape
    rng = np.random.default_rng(seed)
    n = int(round((nx + 2 * margin) * (ny + 2 * margin) / PX_PER_MARKER))
    return rng.uniform([-margin, -margin], [nx - 1 + margin, ny - 1 + margin], (n, 2))


def image_pair(shape, field, seed=0, margin=30.0):
    pts = markers(shape, seed, margin)
    return render_spots(pts, shape), render_spots(pts + field(pts), shape)


def pixel_points(shape):
    ny, nx = shape
    yy, xx = np.mgrid[0:ny, 0:nx].astype(float)
    return np.stack([xx, yy], axis=-1)


def on_grid(shape, field):
    return np.moveaxis(field(pixel_points(shape)), -1, 0)


def interior(a, border):
    return a[..., border:-border, border:-border]


def rms(d):
    return float(np.sqrt(np.mean(np.sum(d**2, axis=0))))


def centre_of(shape):
    return (np.asarray(shape[::-1], dtype=float) - 1.0) / 2.0


def smooth_field(shape, amp=2.0):
    """Sines of wavelength ~1/3 of the image plus a Gaussian bump: not in the 11 × 11 span."""
    ny, nx = shape

    def f(p):
        x, y = p[..., 0] / (nx - 1), p[..., 1] / (ny - 1)
        bump = np.exp(-((x - 0.4) ** 2 + (y - 0.6) ** 2) / 0.02)
        ux = 0.7 * np.sin(2 * np.pi * x / 0.33 + 0.3) * np.cos(2 * np.pi * y / 0.4) + 0.5 * bump
        uy = 0.7 * np.cos(2 * np.pi * x / 0.37) * np.sin(2 * np.pi * y / 0.3 + 1.0) - 0.4 * bump
        return amp * np.stack([ux, uy], axis=-1)

    return f


# -- the B-spline basis --------------------------------------------------------------------


def test_bspline3_pieces_and_derivatives():
    t = np.linspace(-2.5, 2.5, 1001)
    # the closed form against the local pieces of local_weights
    k, w = local_weights(np.array([0.3]), 4)
    assert k.tolist() == [0]
    assert np.allclose(w[0], bspline3(0.3 - np.arange(-1, 3)))
    for d in (1, 2):
        h = 1e-5
        fd = (bspline3(t + h, d - 1) - bspline3(t - h, d - 1)) / (2 * h)
        assert np.allclose(bspline3(t, d), fd, atol=1e-4)  # β³‴ jumps: O(h) at the knots
    assert abs(trapezoid(bspline3(t), t) - 1.0) < 1e-6


@pytest.mark.parametrize("shape,intervals", [((33, 57), 4), ((101, 101), 8), ((40, 90), (2, 5))])
def test_partition_of_unity_and_affine_reproduction(shape, intervals):
    grid = BSplineGrid(shape, intervals)
    for axis in (0, 1):
        assert np.allclose(grid.matrix(axis).sum(axis=1), 1.0, atol=1e-14)
        assert np.allclose(grid.matrix(axis, 1).sum(axis=1), 0.0, atol=1e-14)
    A = np.array([[0.05, -0.02], [0.03, 0.04]])
    b = np.array([1.5, -2.0])
    c = grid.affine(A, b)
    p = pixel_points(shape)
    assert np.allclose(grid.evaluate(c), np.moveaxis(p @ A.T + b, -1, 0), atol=1e-12)
    g = grid.gradient(c)
    assert np.allclose(g, A[:, :, None, None], atol=1e-13)
    # arbitrary points, also outside the image (polynomial continuation stays affine)
    q = np.random.default_rng(0).uniform(-10, max(shape) + 10, (200, 2))
    assert np.allclose(grid.evaluate_at(c, q), q @ A.T + b, atol=1e-11)
    assert np.allclose(grid.gradient_at(c, q), A, atol=1e-12)


def test_refine_is_exact():
    grid = BSplineGrid((70, 95), (3, 5))
    c = np.random.default_rng(1).normal(size=grid.coef_shape)
    fine = grid.refined()
    cf = grid.refine(c)
    assert cf.shape == fine.coef_shape == (2, 9, 13)
    assert np.allclose(fine.evaluate(cf), grid.evaluate(c), atol=1e-12)
    assert np.allclose(fine.gradient(cf), grid.gradient(c), atol=1e-12)
    q = np.random.default_rng(2).uniform(-5, 100, (100, 2))
    assert np.allclose(fine.evaluate_at(cf, q), grid.evaluate_at(c, q), atol=1e-12)
    # the two-scale relation holds twice in a row
    c2 = fine.refine(cf)
    assert np.allclose(fine.refined().evaluate(c2), grid.evaluate(c), atol=1e-12)


def test_project_in_span_and_weighted():
    grid = BSplineGrid((64, 80), (4, 8))
    rng = np.random.default_rng(3)
    c = rng.normal(size=grid.coef_shape)
    f = grid.evaluate(c)
    assert np.allclose(grid.project(f), c, atol=1e-10)
    w = rng.uniform(0.1, 2.0, size=grid.shape)
    assert np.allclose(grid.project(f, weights=w), c, atol=1e-9)
    # stride: samples every 3rd pixel still determine a field in the span
    assert np.allclose(grid.project_samples(f[:, ::3, ::3], stride=3), c, atol=1e-9)
    # weighted least squares = explicit normal equations with the Kronecker design matrix
    noisy = f + rng.normal(scale=0.1, size=f.shape)
    design = np.kron(grid.matrix(0), grid.matrix(1))  # (pixels, m_y m_x)
    sw = np.sqrt(w.ravel())
    ref = np.stack(
        [
            np.linalg.lstsq(design * sw[:, None], noisy[i].ravel() * sw, rcond=None)[0]
            for i in (0, 1)
        ]
    )
    assert np.allclose(grid.project(noisy, weights=w).reshape(2, -1), ref, atol=1e-9)
    ref0 = np.stack([np.linalg.lstsq(design, noisy[i].ravel(), rcond=None)[0] for i in (0, 1)])
    assert np.allclose(grid.project(noisy).reshape(2, -1), ref0, atol=1e-9)
    # zero weights in a region: the fit ignores it; coefficients it cannot see get 0
    w0 = np.ones(grid.shape)
    w0[:, :20] = 0.0  # h_x = 79 / 8: control points 0 and 1 only reach x < 2 h_x < 20
    bad = f.copy()
    bad[:, :, :20] += 5.0
    c0 = grid.project(bad, weights=w0)
    assert np.allclose(grid.evaluate(c0)[:, :, 20:], f[:, :, 20:], atol=1e-8)
    assert np.allclose(c0[:, :, :2], 0.0) and np.allclose(c0[:, :, 2:], c[:, :, 2:], atol=1e-8)


def test_normal_matrix_against_design_matrix():
    """The banded assembly (per knot interval) against the dense design matrix."""
    rng = np.random.default_rng(4)
    for shape, intervals, stride in (((30, 41), (2, 3), 1), ((97, 83), 8, 1), ((97, 83), 5, 3)):
        grid = BSplineGrid(shape, intervals)
        by, bx = grid.matrix(0)[::stride], grid.matrix(1)[::stride]
        w = rng.uniform(size=(2, len(by), len(bx)))
        design = np.kron(by, bx)
        n = grid.normal_matrix(w, stride)
        for k in range(2):
            ref = design.T @ (w[k].ravel()[:, None] * design)
            assert np.allclose(n[k], ref, atol=1e-12 * np.abs(ref).max())
    assert grid.normal_matrix(w[0], stride).shape == (64, 64)


def test_derivatives_against_finite_differences():
    grid = BSplineGrid((50, 70), (3, 4))
    c = np.random.default_rng(5).normal(size=grid.coef_shape)
    h = 1e-5
    for axis in (0, 1):
        x = np.linspace(0.3, grid.shape[axis] - 1.3, 37)
        for d in (1, 2):
            fd = (grid.matrix_at(axis, x + h, d - 1) - grid.matrix_at(axis, x - h, d - 1)) / (
                2 * h
            )
            assert np.allclose(grid.matrix_at(axis, x, d), fd, atol=1e-7)
        assert np.allclose(
            grid.matrix(axis, 1), grid.matrix_at(axis, np.arange(grid.shape[axis]), 1)
        )
    q = np.random.default_rng(6).uniform(1, 48, (50, 2))
    g = grid.gradient_at(c, q)
    for j, e in enumerate(np.eye(2)):
        fd = (grid.evaluate_at(c, q + h * e) - grid.evaluate_at(c, q - h * e)) / (2 * h)
        assert np.allclose(g[..., j], fd, atol=1e-7)
    # the pixel-grid gradient is the same as gradient_at at the pixel centres
    p = pixel_points(grid.shape)[::7, ::9]
    assert np.allclose(
        np.moveaxis(grid.gradient(c)[:, :, ::7, ::9], (0, 1), (-2, -1)), grid.gradient_at(c, p)
    )


def test_integral_gram_against_quadrature():
    grid = BSplineGrid((41, 61), (3, 4))
    for axis in (0, 1):
        x = np.linspace(0.0, grid.shape[axis] - 1.0, 24001)
        for p, q in ((0, 0), (1, 2), (2, 2)):
            bp, bq = grid.matrix_at(axis, x, p), grid.matrix_at(axis, x, q)
            ref = trapezoid(bp[:, :, None] * bq[:, None, :], x, axis=0)
            assert np.allclose(grid.integral_gram(axis, p, q), ref, atol=2e-6 * np.abs(ref).max())


def test_grid_bad_input():
    with pytest.raises(ParameterError, match="intervals"):
        BSplineGrid((20, 20), 0)
    with pytest.raises(ParameterError, match="intervals"):
        BSplineGrid((20, 20), 2.5)
    with pytest.raises(ParameterError, match="shape"):
        BSplineGrid((1, 20), 2)
    grid = BSplineGrid((20, 20), 2)
    with pytest.raises(ParameterError, match=r"coefficients have shape \(2, 4, 4\)"):
        grid.evaluate(np.zeros((2, 4, 4)))
    with pytest.raises(ParameterError, match="NaN"):
        grid.evaluate(np.full(grid.coef_shape, np.nan))
    with pytest.raises(
        ParameterError, match=r"field has shape \(2, 10, 10\); expected \(2, 20, 20\)"
    ):
        grid.project(np.zeros((2, 10, 10)))
    with pytest.raises(ParameterError, match="stride"):
        grid.project_samples(np.zeros((2, 10, 10)), stride=0)
    with pytest.raises(ParameterError, match="weights must be finite and ≥ 0"):
        grid.project(np.zeros((2, 20, 20)), weights=-np.ones((20, 20)))
    with pytest.raises(ParameterError, match="axis"):
        grid.matrix(2)


# -- images --------------------------------------------------------------------------------


def test_render_spots_convention():
    shape = (40, 50)
    img = render_spots([[20.0, 15.0]], shape, diameter=9.0, peak=2.0)
    assert img.dtype == np.float64 and img.shape == shape
    assert img[15, 20] == pytest.approx(2.0)
    # 1/e² diameter: σ = d / 4, the intensity at radius d/2 is peak / e²
    assert img[15, 20 + 4] == pytest.approx(2.0 * math.exp(-(4.0**2) / (2 * 2.25**2)))
    img2 = render_spots([[20.5, 15.0]], shape, diameter=9.0)
    assert img2[15, 25] == pytest.approx(math.exp(-2.0))
    # sub-pixel position: the intensity centroid is exact
    p = np.array([[23.37, 17.81]])
    im = render_spots(p, shape, sigma=1.5, cutoff=8.0)  # no truncation bias
    yy, xx = np.mgrid[0:40, 0:50]
    assert (im * xx).sum() / im.sum() == pytest.approx(23.37, abs=1e-6)
    assert (im * yy).sum() / im.sum() == pytest.approx(17.81, abs=1e-6)
    assert im.sum() == pytest.approx(2 * math.pi * 1.5**2, rel=1e-6)
    # sigma overrides diameter; spots sum; evaluation window of cutoff σ
    a = render_spots([[10.0, 10.0]], shape, diameter=100.0, sigma=2.25)
    b = render_spots([[10.0, 10.0]], shape)
    assert np.allclose(a, b)
    two = render_spots([[10.0, 10.0], [30.0, 20.0]], shape)
    assert np.allclose(two, b + render_spots([[30.0, 20.0]], shape))
    assert b[10, 10 + 9] > 0.0 and b[10, 10 + 10] == 0.0  # 4σ = 9 px
    assert render_spots([[10.0, 10.0]], shape, cutoff=2.0)[10, 15] == 0.0


def test_render_spots_against_brute_force_and_edges():
    shape = (60, 70)
    pts = np.random.default_rng(7).uniform(-12, 80, (80, 2))
    img = render_spots(pts, shape)
    yy, xx = np.mgrid[0:60, 0:70]
    ref = np.zeros(shape)
    for x, y in pts:
        g = np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 2.25**2))
        g[(np.abs(xx - x) > 9.0) | (np.abs(yy - y) > 9.0)] = 0.0
        ref += g
    assert np.allclose(img, ref, atol=1e-12)


def test_render_spots_many_is_vectorised():
    pts = np.random.default_rng(8).uniform(-20, 720, (10_000, 2))
    img = render_spots(pts, (700, 700))
    assert img.shape == (700, 700) and img.max() > 1.0


def test_render_spots_bad_input():
    with pytest.raises(ParameterError, match=r"points have shape \(3,\)"):
        render_spots([1.0, 2.0, 3.0], (10, 10))
    with pytest.raises(ParameterError, match="diameter"):
        render_spots([[1.0, 2.0]], (10, 10), diameter=-1.0)
    with pytest.raises(ParameterError, match="NaN"):
        render_spots([[np.nan, 2.0]], (10, 10))


def test_uint16_and_file_round_trip(tmp_path):
    assert to_uint16([[0.0, 0.25, 1.0, 3.0, -1.0]], vmax=1.0).tolist() == [
        [0, 16384, 65535, 65535, 0]
    ]
    img = render_spots(markers((48, 64)), (48, 64))
    u16 = to_uint16(img)
    assert u16.dtype == np.uint16 and u16.max() == 65535
    for name in ("a.tif", "b.tiff", "c.png", "D.TIF"):
        path = save_image(tmp_path / name, u16)
        back = load_image(path)
        assert back.dtype == np.uint16 and np.array_equal(back, u16)
    # a float image is scaled by to_uint16 on the way
    assert np.array_equal(load_image(save_image(tmp_path / "f.png", img)), u16)
    with pytest.raises(ParameterError, match=r"suffix '\.jpg'.*valid: \.tif, \.tiff, \.png"):
        save_image(tmp_path / "x.jpg", u16)
    with pytest.raises(ParameterError, match=r"suffix '\.bmp'"):
        load_image(tmp_path / "x.bmp")
    with pytest.raises(ParameterError, match="0 … 65535"):
        save_image(tmp_path / "x.tif", np.array([[70000]]))
    from PIL import Image

    Image.new("RGB", (4, 4)).save(tmp_path / "rgb.png")
    with pytest.raises(FileFormatError, match="grey-scale"):
        load_image(tmp_path / "rgb.png")


# -- the interpolant and the objective -----------------------------------------------------


def test_cubic_interpolant_is_exact_and_differentiable():
    rng = np.random.default_rng(9)
    img = rng.random((23, 31))
    ci = CubicImage(img)
    yy, xx = np.mgrid[0:23, 0:31].astype(float)
    v, dx, dy = ci(xx.ravel(), yy.ravel())
    assert np.allclose(v.reshape(23, 31), img, atol=1e-12)  # interpolation, edges included
    x = rng.uniform(-3, 33, 400)
    y = rng.uniform(-3, 25, 400)
    h = 1e-6
    v, dx, dy = ci(x, y)
    assert np.allclose(dx, (ci(x + h, y)[0] - ci(x - h, y)[0]) / (2 * h), atol=1e-6)
    assert np.allclose(dy, (ci(x, y + h)[0] - ci(x, y - h)[0]) / (2 * h), atol=1e-6)
    # mirror-symmetric continuation outside the image, the same as scipy's "mirror" mode
    from scipy import ndimage

    ref = ndimage.map_coordinates(img, [y, x], order=3, mode="mirror")
    assert np.allclose(v, ref, atol=1e-12)


def test_single_precision_interpolant_and_value_only_path():
    rng = np.random.default_rng(21)
    img = render_spots(markers((70, 90), seed=21), (70, 90))
    x, y = rng.uniform(-2, 91, 20000), rng.uniform(-2, 71, 20000)  # a few outside: mirrored
    ref = CubicImage(img)(x, y)
    single = CubicImage(img, dtype=np.float32)(x, y)
    for a, b in zip(ref, single, strict=True):
        assert b.dtype == np.float64
        assert np.abs(a - b).max() < 1e-6 * np.abs(a).max()
    assert np.array_equal(CubicImage(img)(x, y, derivatives=False)[0], ref[0])
    with pytest.raises(ParameterError, match="dtype"):
        CubicImage(img, dtype=np.int32)


@pytest.mark.parametrize("shape", [(120, 97), (9, 40), (64, 64)])
def test_pyramid_against_scipy(shape):
    """decimate() (banded operators on the spline coefficients) = smoothing + resampling."""
    from scipy import ndimage

    from cellase.tfm.pyramid import decimate, spline_coefficients

    img = np.random.default_rng(22).random(shape)
    coef = spline_coefficients(img)
    for s in (1.37, 2.0, 4.0, 8.0):
        small = level_shape(shape, s)
        factors = [(n - 1) / (k - 1) for n, k in zip(shape, small, strict=True)]
        for sigma in (0.0, 0.5 * s, 2.0 * s):  # 2 s: kernels longer than the 9 px side
            smooth = ndimage.gaussian_filter(img, sigma, mode="mirror") if sigma else img
            ref = ndimage.affine_transform(smooth, factors, output_shape=small, mode="mirror")
            assert np.allclose(decimate(coef, small, sigma), ref, atol=1e-12)
            assert np.allclose(resample(img, small, sigma), ref, atol=1e-12)
    # one axis kept: that axis is smoothed only
    keep = (shape[0], level_shape(shape, 2.0)[1])
    smooth = ndimage.gaussian_filter(img, 1.0, mode="mirror")
    ref = ndimage.affine_transform(
        smooth, [1.0, (shape[1] - 1) / (keep[1] - 1)], output_shape=keep, mode="mirror"
    )
    assert np.allclose(resample(img, keep, 1.0), ref, atol=1e-12)


def test_image_term_with_pixels_mapped_outside(small_pair):
    """Pixels mapped outside weigh 0; the value and gradient match a direct computation."""
    from cellase.tfm.similarity import ImageTerm, point_weights

    shape, (ref, dfm) = small_pair
    grid = BSplineGrid(shape, 2)
    # a 6 px shift plus 4 % stretch: a band along two borders maps outside, another near them
    c = grid.affine(0.04 * np.eye(2), [6.0, -4.0])
    c += 0.3 * np.random.default_rng(23).normal(size=grid.coef_shape)
    u = grid.evaluate(c)
    p = pixel_points(shape)
    x, y = (p[..., 0] + u[0]).ravel(), (p[..., 1] + u[1]).ravel()
    ny, nx = shape
    inside = (x > 0) & (x < nx - 1) & (y > 0) & (y < ny - 1)
    assert 0.1 < 1 - inside.mean() < 0.5
    w = point_weights(x[inside], y[inside], shape)[0]
    r = CubicImage(dfm)(x[inside], y[inside])[0] - ref.ravel()[inside]
    f_ref = float(w @ (r * r) / w.sum())
    term = ImageTerm(ref, dfm, None, grid)
    f, state = term.value(c)
    assert f == pytest.approx(f_ref, rel=1e-12)
    g, h = term.derivatives(state)
    f_s, g_s = similarity(ref, dfm, grid, c)
    assert f_s == f and np.allclose(g_s.ravel(), g, rtol=0, atol=1e-15)
    e = np.zeros(grid.coef_shape)
    e[0, 0, 3] = 1e-5  # a control point next to the border
    fd = (similarity(ref, dfm, grid, c + e)[0] - similarity(ref, dfm, grid, c - e)[0]) / 2e-5
    assert abs(fd) > 1e-3 * np.abs(g).max()
    assert fd == pytest.approx(g.reshape(grid.coef_shape)[0, 0, 3], rel=1e-5)
    assert np.allclose(h, h.T) and np.linalg.eigvalsh(h).min() > -1e-12 * np.abs(h).max()


@pytest.fixture(scope="module")
def small_pair():
    shape = (96, 112)
    return shape, image_pair(shape, smooth_field(shape, 1.5), seed=10)


def test_similarity_gradient_against_finite_differences(small_pair):
    shape, (ref, dfm) = small_pair
    grid = BSplineGrid(shape, 3)
    c = 0.3 * np.random.default_rng(11).normal(size=grid.coef_shape)
    mask = np.zeros(shape, bool)
    mask[5:-8, 10:-4] = True
    for m in (None, mask):
        f0, g = similarity(ref, dfm, grid, c, mask=m)
        h = 1e-5
        fd = np.zeros(grid.coef_shape)
        for idx in np.ndindex(grid.coef_shape):
            e = np.zeros(grid.coef_shape)
            e[idx] = h
            fp = similarity(ref, dfm, grid, c + e, mask=m)[0]
            fm = similarity(ref, dfm, grid, c - e, mask=m)[0]
            fd[idx] = (fp - fm) / (2 * h)
        assert np.allclose(g, fd, rtol=1e-5, atol=1e-6 * np.abs(g).max())


def test_level_objective_gradient_with_regularisation_and_consistency(small_pair):
    """E = both image terms + div/curl + bending + both consistency terms: exact gradient."""
    shape, (ref, dfm) = small_pair
    lev = (2, 3)
    s = 1.5
    small = level_shape(shape, s)
    scale = tuple((n - 1) / (k - 1) for n, k in zip(shape, small, strict=True))
    images = (resample(ref, small, 0.75), resample(dfm, small, 0.75))
    grid, full = BSplineGrid(small, lev), BSplineGrid(shape, lev)
    level = Level(images, None, grid, full, scale, (0.7, 30.0, 20.0), bending=0.5)
    rng = np.random.default_rng(12)
    z = 0.8 * rng.normal(size=level.size)
    f0, _, states = level.value(z)
    g, h = level.derivatives(z, states)
    step = 1e-5
    for k in rng.choice(level.size, 24, replace=False):
        e = np.zeros(level.size)
        e[k] = step
        fd = (level.value(z + e)[0] - level.value(z - e)[0]) / (2 * step)
        assert fd == pytest.approx(g[k], rel=1e-5, abs=1e-7 * np.abs(g).max())
    assert np.allclose(h, h.T)
    assert np.linalg.eigvalsh(h).min() > -1e-10 * np.abs(h).max()


def test_regularization_matrix_against_quadrature():
    grid = BSplineGrid((41, 51), (2, 3))
    c = np.random.default_rng(13).normal(size=grid.coef_shape)
    # ∇div and ∇curl from dense second-derivative matrices on a fine sample grid
    xs, ys = np.linspace(0, 50, 801), np.linspace(0, 40, 641)
    bx = [grid.matrix_at(1, xs, d) for d in range(3)]
    by = [grid.matrix_at(0, ys, d) for d in range(3)]

    def d(i, py, px):
        return by[py] @ c[i] @ bx[px].T

    div_x, div_y = d(0, 0, 2) + d(1, 1, 1), d(0, 1, 1) + d(1, 2, 0)
    curl_x, curl_y = d(1, 0, 2) - d(0, 1, 1), d(1, 1, 1) - d(0, 2, 0)

    def integral(f):
        return trapezoid(trapezoid(f, xs, axis=1), ys)

    e_div = integral(div_x**2 + div_y**2)
    e_curl = integral(curl_x**2 + curl_y**2)
    e_bend = sum(integral(d(i, 0, 2) ** 2 + 2 * d(i, 1, 1) ** 2 + d(i, 2, 0) ** 2) for i in (0, 1))
    v = c.ravel()
    assert v @ regularization_matrix(grid, 1.0, 0.0) @ v == pytest.approx(e_div, rel=1e-4)
    assert v @ regularization_matrix(grid, 0.0, 1.0) @ v == pytest.approx(e_curl, rel=1e-4)
    assert v @ regularization_matrix(grid, 2.0, 3.0) @ v == pytest.approx(
        2 * e_div + 3 * e_curl, rel=1e-4
    )
    assert v @ bending_matrix(grid) @ v == pytest.approx(e_bend, rel=1e-4)


# -- registration: affine oracles ----------------------------------------------------------

ORACLE_SHAPE = (512, 512)  # realistic size: 64 px per knot interval
BORDER = 24  # px excluded from the interior statistics


def rotation_field(deg, centre):
    a = math.radians(deg)
    r = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    return lambda p: (p - centre) @ (r - np.eye(2)).T


@pytest.fixture(scope="module")
def stretch_result():
    centre = centre_of(ORACLE_SHAPE)
    field = lambda p: 0.05 * (p - centre)  # noqa: E731 - equibiaxial 5 %
    ref, dfm = image_pair(ORACLE_SHAPE, field, seed=14)
    return field, register(ref, dfm, 8)


def test_equibiaxial_stretch_area_strain(stretch_result):
    field, res = stretch_result
    assert res.converged
    eps = interior(res.area_strain, BORDER)
    # exact: 1.05² − 1 = 0.1025; tolerance ±1e-3 on the interior mean
    dev = float(np.sqrt(np.mean((eps - 0.1025) ** 2)))
    err = rms(interior(res.displacement - on_grid(ORACLE_SHAPE, field), BORDER))
    print(f"stretch: mean ε_A {eps.mean():.5f}, RMS deviation {dev:.1e}, Δu {err:.4f} px")
    assert abs(eps.mean() - 0.1025) < 1e-3
    # local noise: the spots keep their size while the marker pattern stretches
    assert dev < 3e-3
    assert err < 0.03  # px
    g = interior(res.gradient, BORDER).mean(axis=(2, 3))
    assert np.allclose(g, 0.05 * np.eye(2), atol=1e-3)


def test_rigid_rotation_has_no_area_strain():
    field = rotation_field(3.0, centre_of(ORACLE_SHAPE))  # up to ~19 px at the corners
    ref, dfm = image_pair(ORACLE_SHAPE, field, seed=15)
    res = register(ref, dfm, 8)
    eps = interior(res.area_strain, BORDER)
    dev = float(np.sqrt(np.mean(eps**2)))
    err = rms(interior(res.displacement - on_grid(ORACLE_SHAPE, field), BORDER))
    print(f"rotation: mean ε_A {eps.mean():.1e}, RMS {dev:.1e}, Δu {err:.4f} px")
    assert abs(eps.mean()) < 1e-3
    assert dev < 1e-3
    assert err < 0.01  # px


def test_result_api(stretch_result):
    _, res = stretch_result
    assert isinstance(res, RegistrationResult)
    assert res.grid == BSplineGrid(ORACLE_SHAPE, 8)
    assert res.coefficients.shape == (2, 11, 11)
    assert res.displacement.shape == (2, *ORACLE_SHAPE)
    assert res.gradient.shape == (2, 2, *ORACLE_SHAPE)
    assert res.inverse is None
    # the default schedule: each level one octave coarser than intervals / level (the first
    # capped at 48 px per side), then the final grid again at full resolution
    assert [h.intervals for h in res.history] == [(1, 1), (2, 2), (4, 4), (8, 8), (8, 8)]
    assert [round(h.scale[0], 1) for h in res.history] == [10.9, 8, 4, 2, 1]
    assert res.history[0].shape == (48, 48)
    assert res.history[-1].shape == ORACLE_SHAPE
    assert all(h.iterations >= 1 and h.wall_time > 0 for h in res.history)
    assert res.wall_time >= sum(h.wall_time for h in res.history) * 0.99
    assert "8 × 8 intervals" in repr(res)


# -- registration: a smooth field not in the span ------------------------------------------

SMOOTH_SHAPE = (320, 320)
#: registered RMS error ≤ projection RMS error + this [px] (measured: 0.173 vs 0.160 px)
SMOOTH_TOL = 0.04


@pytest.fixture(scope="module")
def smooth_case():
    field = smooth_field(SMOOTH_SHAPE, amp=2.5)
    ref, dfm = image_pair(SMOOTH_SHAPE, field, seed=16)
    return field, ref, dfm, register(ref, dfm, 8)


def test_smooth_field_within_projection_error(smooth_case):
    field, ref, dfm, res = smooth_case
    u = on_grid(SMOOTH_SHAPE, field)
    grid = res.grid
    proj = grid.evaluate(grid.project(u))
    e_proj = rms(interior(proj - u, BORDER))
    e_reg = rms(interior(res.displacement - u, BORDER))
    print(f"smooth field: RMS error registration {e_reg:.4f} px, projection {e_proj:.4f} px")
    assert e_reg <= e_proj + SMOOTH_TOL
    # the registered field is close to the projection itself (both smooth the same way)
    assert rms(interior(res.displacement - proj, BORDER)) < 0.1


def test_initial_and_single_level(smooth_case):
    field, ref, dfm, res = smooth_case
    again = register(ref, dfm, 8, levels=[8], initial=res)
    assert again.history[0].iterations <= 3
    assert rms(again.displacement - res.displacement) < 0.01
    # a displacement field as the start, and L-BFGS-B instead of LM
    res2 = register(ref, dfm, 8, levels=[8], initial=res.displacement, method="lbfgs")
    assert rms(res2.displacement - res.displacement) < 0.02


def test_default_schedule_and_single_precision(smooth_case, monkeypatch):
    """The octave-coarser default schedule and float32 interpolants end where the old did."""
    import cellase.tfm.registration as reg

    field, ref, dfm, res = smooth_case
    old = register(ref, dfm, 8, levels=[1, 2, 4, 8])  # explicit: s = 8 (capped: 48 px), 4, 2, 1
    assert [round(h.scale[0]) for h in old.history] == [7, 4, 2, 1]
    # within the stopping tolerance (measured 2.7e-4 px; 2.8e-3 with the weakly seen corners)
    assert rms(interior(old.displacement - res.displacement, BORDER)) < 2e-3
    monkeypatch.setattr(reg, "INTERPOLANT_DTYPE", np.float64)
    double = register(ref, dfm, 8)
    assert rms(double.displacement - res.displacement) < 1e-5  # measured 4e-8 px


def test_lm_iterates_do_not_depend_on_skipped_derivatives(small_pair, monkeypatch):
    """Trial points evaluated without derivatives (and re-evaluated) change no iterate."""
    from cellase.tfm.levels import solve_lm

    shape, (ref, dfm) = small_pair
    grid = BSplineGrid(shape, 3)
    level = Level((ref, dfm), None, grid, grid, (1.0, 1.0), (0.0, 0.0, 0.0), 1e-6)
    z0 = np.zeros(level.size)
    z_ref, its, conv, f_ref, _ = solve_lm(level, z0, 0.01, 30)
    assert its >= 3
    flags = []
    value, change, derivs = Level.value, Level.field_change, Level.derivatives

    def value_spy(self, z, derivatives=True):
        flags.append(derivatives)
        self.fresh = True
        return value(self, z, derivatives)

    def predict_stop(self, step, states, maps=None):
        if getattr(self, "fresh", False):  # after a trial evaluation: the real test
            self.fresh = False
            return change(self, step, states, maps)
        return 0.0  # the prediction: always "stop", so every trial is value-only

    def derivs_spy(self, *args, **kwargs):
        self.fresh = False
        return derivs(self, *args, **kwargs)

    monkeypatch.setattr(Level, "value", value_spy)
    monkeypatch.setattr(Level, "field_change", predict_stop)
    monkeypatch.setattr(Level, "derivatives", derivs_spy)
    z, its2, conv2, f, _ = solve_lm(level, z0, 0.01, 30)
    assert flags.count(False) >= its - 1  # value-only trials, then re-evaluated
    assert np.array_equal(z, z_ref) and (its2, conv2, f) == (its, conv, f_ref)


def test_mask_restricts_the_similarity(smooth_case):
    field, ref, dfm, _ = smooth_case
    # garbage in the left quarter of the deformed image, masked out
    bad = dfm.copy()
    bad[:, :80] = np.random.default_rng(17).random((320, 80))
    mask = np.ones(SMOOTH_SHAPE, bool)
    mask[:, :100] = False  # reference pixels that would map into the garbage
    res = register(ref, bad, 8, mask=mask)
    clean = register(ref, dfm, 8, mask=mask)
    assert rms(res.displacement - clean.displacement) < 0.01  # the garbage is not seen
    u = on_grid(SMOOTH_SHAPE, field)
    assert rms((res.displacement - u)[:, 40:-40, 140:-40]) < 0.3  # measured 0.21 px


# -- regularisation and inverse consistency ------------------------------------------------


def divergence(res):
    g = res.gradient
    return g[0, 0] + g[1, 1]


def test_divergence_weight_shrinks_divergence_variations():
    shape = (192, 192)
    c = centre_of(shape)
    # a source: u = a r exp(-r²/2s²) radially, plus 3 % stretch (uniform divergence)
    field = lambda p: (  # noqa: E731
        4.0 * (p - c) / 40.0 * np.exp(-np.sum((p - c) ** 2, -1) / (2 * 40.0**2))[..., None]
        + 0.03 * (p - c)
    )
    ref, dfm = image_pair(shape, field, seed=18)
    free = register(ref, dfm, 8)
    stiff = register(ref, dfm, 8, divergence_weight=1e4)
    d_free = interior(divergence(free), BORDER)
    d_stiff = interior(divergence(stiff), BORDER)
    assert d_stiff.std() < 0.3 * d_free.std()
    # ∇div penalises variations only: the uniform part (0.06 + the source's mean) survives
    assert abs(d_stiff.mean() - d_free.mean()) < 0.01
    # the curl weight acts on the rotational part: the true field is curl-free
    curl_free = register(ref, dfm, 8, curl_weight=1e4)
    g = curl_free.gradient
    g0 = free.gradient
    curl, curl0 = interior(g[1, 0] - g[0, 1], BORDER), interior(g0[1, 0] - g0[0, 1], BORDER)
    assert curl.std() < 0.3 * curl0.std()


def inconsistency(grid, cu, cv, p):
    """RMS of u(x) + v(x + u(x)) and of v(y) + u(y + v(y)) at points p [px]."""
    u, v = grid.evaluate_at(cu, p), grid.evaluate_at(cv, p)
    fwd = u + grid.evaluate_at(cv, p + u)
    back = v + grid.evaluate_at(cu, p + v)
    return tuple(float(np.sqrt(np.mean(np.sum(d**2, 1)))) for d in (fwd, back))


def test_inverse_consistency_gives_an_inverse():
    shape = (192, 192)
    field = smooth_field(shape, amp=1.0)
    ref, dfm = image_pair(shape, field, seed=19)
    res = register(ref, dfm, 8, consistency_weight=1.0)
    assert res.inverse is not None and res.inverse.inverse is None
    assert "with inverse" in repr(res)
    assert register(ref, dfm, 2).inverse is None
    grid = res.grid
    p = pixel_points(shape)[BORDER:-BORDER:4, BORDER:-BORDER:4].reshape(-1, 2)
    # forward ∘ backward ≈ identity, both ways, better than two independent registrations
    ours = inconsistency(grid, res.coefficients, res.inverse.coefficients, p)
    fwd, bwd = register(ref, dfm, 8), register(dfm, ref, 8)
    independent = inconsistency(grid, fwd.coefficients, bwd.coefficients, p)
    print(f"inconsistency: joint {max(ours):.4f} px, independent {min(independent):.4f} px")
    assert max(ours) < 0.025 and max(ours) < 0.85 * min(independent)
    # both are still close to the truth (the constraint costs a little accuracy)
    u = on_grid(shape, field)
    assert rms(interior(res.displacement - u, BORDER)) < 0.16  # measured 0.12 (0.12 alone)
    q = p + grid.evaluate_at(res.inverse.coefficients, p)  # y + v(y) = x with x + u(x) = y
    assert np.sqrt(np.mean(np.sum((q + field(q) - p) ** 2, 1))) < 0.2


# -- SimpleITK cross-check -----------------------------------------------------------------


def test_agrees_with_simpleitk():
    sitk = pytest.importorskip("SimpleITK")
    sitk.ProcessObject_SetGlobalDefaultNumberOfThreads(1)
    shape = (192, 192)
    field = smooth_field(shape, amp=2.0)
    ref, dfm = image_pair(shape, field, seed=0)
    ours = register(ref, dfm, 8)
    fixed, moving = sitk.GetImageFromArray(ref), sitk.GetImageFromArray(dfm)
    tx = sitk.BSplineTransformInitializer(fixed, [8, 8], 3)
    method = sitk.ImageRegistrationMethod()
    method.SetMetricAsMeanSquares()
    method.SetMetricSamplingStrategy(method.RANDOM)
    method.SetMetricSamplingPercentage(0.25, 1)
    method.SetInterpolator(sitk.sitkBSpline)
    method.SetOptimizerAsLBFGSB(
        gradientConvergenceTolerance=1e-6, numberOfIterations=100, maximumNumberOfCorrections=7
    )
    method.SetInitialTransform(tx, inPlace=True)
    out = method.Execute(fixed, moving)
    disp = sitk.TransformToDisplacementField(
        out, sitk.sitkVectorFloat64, fixed.GetSize(), fixed.GetOrigin(), fixed.GetSpacing()
    )
    theirs = np.moveaxis(sitk.GetArrayFromImage(disp), -1, 0)  # (2, ny, nx), (x, y) order
    u = on_grid(shape, field)
    e_ours = rms(interior(ours.displacement - u, BORDER))
    e_sitk = rms(interior(theirs - u, BORDER))
    diff = rms(interior(ours.displacement - theirs, BORDER))
    print(f"SimpleITK: ours {e_ours:.3f} px, SimpleITK {e_sitk:.3f} px, difference {diff:.3f} px")
    assert diff < 0.15  # measured ~0.12 px, both ~0.3 px from the exact field
    assert e_ours < e_sitk + 0.05


# -- bad input -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny():
    shape = (64, 80)
    return image_pair(shape, lambda p: 0.5 + 0.0 * p, seed=20)


def test_register_bad_input(tiny):
    ref, dfm = tiny
    with pytest.raises(ParameterError, match=r"different shapes: reference \(64, 80\), deformed"):
        register(ref, dfm[:30])
    with pytest.raises(ParameterError, match="3 dimensions"):
        register(ref[None], dfm[None])
    bad = ref.copy()
    bad[3, 4] = np.nan
    with pytest.raises(ParameterError, match="deformed image has 1 NaN"):
        register(ref, bad)
    with pytest.raises(ParameterError, match="constant"):
        register(np.ones_like(ref), dfm)
    with pytest.raises(ParameterError, match="intervals"):
        register(ref, dfm, 0)
    with pytest.raises(ParameterError, match="exceed"):
        register(ref, dfm, 64)
    for name in ("consistency_weight", "divergence_weight", "curl_weight"):
        with pytest.raises(ParameterError, match=f"{name} = -1.0; expected a finite weight ≥ 0"):
            register(ref, dfm, 2, **{name: -1.0})
    with pytest.raises(ParameterError, match="divergence_weight = nan"):
        register(ref, dfm, 2, divergence_weight=float("nan"))
    with pytest.raises(ParameterError, match="tol"):
        register(ref, dfm, 2, tol=0.0)
    with pytest.raises(ParameterError, match="max_iter"):
        register(ref, dfm, 2, max_iter=0)
    with pytest.raises(ParameterError, match="method = 'newton'; valid: lm, lbfgs"):
        register(ref, dfm, 2, method="newton")
    with pytest.raises(ParameterError, match="must end with intervals"):
        register(ref, dfm, 4, levels=[1, 2])
    with pytest.raises(ParameterError, match="increasing"):
        register(ref, dfm, 4, levels=[2, 1, 4])
    with pytest.raises(ParameterError, match="scales"):
        register(ref, dfm, 4, scales=[0.5, 1, 1])
    with pytest.raises(ParameterError, match="mask has shape"):
        register(ref, dfm, 2, mask=np.ones((3, 3), bool))
    with pytest.raises(ParameterError, match="mask selects no pixel"):
        register(ref, dfm, 2, mask=np.zeros(ref.shape, bool))
    with pytest.raises(ParameterError, match="initial has shape"):
        register(ref, dfm, 2, initial=np.zeros(3))


def test_register_tiny_shift(tiny):
    ref, dfm = tiny
    res = register(ref, dfm, 1)
    assert np.allclose(res.displacement[:, 8:-8, 8:-8], 0.5, atol=0.03)
    # a non-doubling level sequence goes through the least-squares transfer
    res3 = register(ref, dfm, 3, levels=[1, 3])
    assert np.allclose(res3.displacement[:, 8:-8, 8:-8], 0.5, atol=0.05)
