"""Synthetic lab experiments (cellase.tfm.synthetic): each degradation does what it says."""

import math
import tomllib

import numpy as np
import pytest
from scipy import ndimage, optimize
from scipy.signal.windows import hann

from cellase.errors import ParameterError
from cellase.tfm.bspline import BSplineGrid
from cellase.tfm.markers import FieldOfView
from cellase.tfm.strain import area_strain, measure
from cellase.tfm.synthetic import Degradation, radial_contraction, synthetic_experiment

FOV = FieldOfView(origin=(-29.0, -29.0), shape=(256, 256))  # 58.4 µm square
T = np.linspace(0.0, 2.0 * np.pi, 80, endpoint=False)
OUTLINE = np.c_[9.0 * np.cos(T), 6.0 * np.sin(T)]  # an ellipse; vicinity ×2 fits the field


def zero(points):
    return np.zeros_like(points)


def make(deg=None, field=zero, fov=FOV, **kw):
    return synthetic_experiment(field, fov, OUTLINE, degradation=deg, **kw)


def electrons(exp, image):
    return (image.astype(float) - exp.offset) / exp.gain


# -- noise -------------------------------------------------------------------------------


@pytest.mark.parametrize("snr, read", [(10.0, 3.0), (30.0, 0.0), (5.0, 8.0)])
def test_noise_statistics_at_the_stated_snr(snr, read):
    # no markers, a uniform background of one spot peak: every pixel expects P photo-electrons
    deg = Degradation.at_snr(snr, read_noise=read, background=1.0)
    exp = make(deg, density=1e-9)
    assert len(exp.markers_um) == 0
    e = electrons(exp, exp.reference)
    p = deg.photons
    assert np.allclose(exp.expected["reference"], p)
    # 65536 pixels: the mean to ~0.1 %, the variance to ~0.6 % (1 σ)
    assert e.mean() == pytest.approx(p, rel=0.005)
    assert e.var() == pytest.approx(p + read**2, rel=0.03)
    assert e.mean() / e.std() == pytest.approx(snr, rel=0.02)
    assert deg.snr == pytest.approx(snr, rel=1e-12)


def test_shot_noise_is_poisson_and_bleaching_scales_the_deformed_frame():
    deg = Degradation(photons=40.0, background=1.0, bleaching=0.5)
    exp = make(deg, density=1e-9)
    ref, dfm = electrons(exp, exp.reference), electrons(exp, exp.deformed["0"])
    assert ref.var() / ref.mean() == pytest.approx(1.0, abs=0.03)  # Poisson: var = mean
    assert dfm.mean() == pytest.approx(20.0, rel=0.01)
    assert dfm.var() == pytest.approx(20.0, rel=0.04)
    # the raw counts are integers of the 16-bit ADC, here with gain > 1 count per electron
    assert exp.reference.dtype == np.uint16 and exp.gain > 100


def test_uneven_illumination_is_the_stated_vignette():
    exp = make(Degradation(background=1.0, vignette=0.3), density=1e-9)
    img = exp.expected["reference"]
    ny, nx = img.shape
    assert img[ny // 2, nx // 2] == pytest.approx(1.0, abs=1e-4)  # the centre (±half a pixel)
    assert img[0, 0] == pytest.approx(0.7, abs=1e-12)  # the corners: 1 − depth
    assert img[-1, -1] == pytest.approx(0.7, abs=1e-12)
    assert img[0, nx // 2] == pytest.approx(1.0 - 0.3 * 0.5, abs=2e-3)  # edge midpoint: r²/2


# -- blur, drift, rotation ---------------------------------------------------------------


def test_the_blur_has_its_sigma():
    exp = make(Degradation(blur_px=1.5))
    ref, dfm = exp.expected["reference"], exp.expected["0"]
    inner = (slice(20, -20), slice(20, -20))

    def misfit(sigma):
        return float(np.sum((ndimage.gaussian_filter(ref, sigma)[inner] - dfm[inner]) ** 2))

    fit = optimize.minimize_scalar(misfit, bounds=(0.5, 3.0), method="bounded")
    assert fit.x == pytest.approx(1.5, abs=0.02)
    assert misfit(fit.x) < 1e-3 * np.sum(dfm[inner] ** 2)
    assert misfit(1.3) > 20 * misfit(fit.x)
    # the blur spreads the spots' light, it does not dim the uniform background
    flat = make(Degradation(blur_px=2.0, background=1.0, bleaching=0.5), density=1e-9)
    assert np.allclose(flat.expected["0"], 0.5) and np.allclose(flat.expected["reference"], 1.0)


def phase_shift(reference, moving):
    """The image shift (dx, dy) [px] of moving relative to reference, by phase correlation."""
    from skimage.registration import phase_cross_correlation

    w = np.outer(hann(reference.shape[0]), hann(reference.shape[1]))
    a = (reference - reference.mean()) * w
    b = (moving - moving.mean()) * w
    shift = phase_cross_correlation(a, b, upsample_factor=1000, normalization=None)[0]
    return -shift[::-1]


@pytest.mark.parametrize(
    "drift, tol",
    [((0.3, 0.0), 0.01), ((2.3, -1.6), 0.02), ((-7.7, 4.2), 0.03), ((12.0, -16.0), 0.06)],
)
def test_the_drift_is_applied_exactly(drift, tol):
    pytest.importorskip("skimage")
    exp = make(Degradation(drift_px=drift))
    est = phase_shift(exp.reference.astype(float), exp.deformed["0"].astype(float))
    assert est == pytest.approx(drift, abs=tol)
    # the markers themselves moved by exactly the drift (nothing resampled)
    assert np.allclose(exp.markers_px["0"] - exp.markers_px["reference"], drift, atol=1e-12)
    # the image is filled to its border (markers were placed beyond the drift)
    edge = exp.expected["0"]
    assert min(edge[:, :20].mean(), edge[:, -20:].mean()) > 0.5 * edge.mean()


def test_rotation_and_drift_measured_back_by_the_registration():
    from cellase.tfm.registration import register

    deg = Degradation(drift_px=(1.0, -0.5), rotation_deg=0.5)
    exp = make(deg)
    reg = register(exp.expected["reference"], exp.expected["0"], intervals=2)
    ny, nx = FOV.shape
    yy, xx = np.mgrid[0:ny, 0:nx].astype(float)
    q = np.stack([xx, yy], axis=-1)
    true = np.moveaxis(exp.true_drift_px(q) - q, -1, 0)  # (2, ny, nx) px
    err = np.abs(reg.displacement - true)[:, 30:-30, 30:-30]
    assert err.max() < 0.02
    # a rotation of 0.5° about the centre moves pixel (0, 0) by 2 sin(θ/2) · 180.3 px = 1.57 px
    turn = np.hypot(*(true[:, 0, 0] - [1.0, -0.5]))
    assert turn == pytest.approx(2 * math.sin(math.radians(0.25)) * math.hypot(127.5, 127.5))


def test_drift_error_compares_the_maps_over_the_field():
    exp = make(Degradation(drift_px=(3.0, 1.0), rotation_deg=0.2))

    class Exact:
        def apply(self, p):
            return exp.true_drift_px(p)

    assert exp.drift_error_px(Exact()) < 1e-12
    assert exp.drift_error_px(lambda p: exp.true_drift_px(p) + [0.03, -0.04]) == pytest.approx(
        0.05, abs=1e-12
    )
    # forgetting the rotation: the corners are off by θ · r_corner
    no_rot = Degradation(drift_px=(3.0, 1.0))
    err = exp.drift_error_px(lambda p: no_rot.drift_map(p, FOV.shape))
    assert err == pytest.approx(
        2 * math.sin(math.radians(0.1)) * math.hypot(127.5, 127.5), rel=1e-9
    )


# -- quantisation, JPEG, beads -----------------------------------------------------------


def test_8_bit_range():
    deg = Degradation.at_snr(20.0, read_noise=2.0, bit_depth=8)
    exp = make(deg)
    for img in (exp.reference, exp.deformed["0"]):
        assert img.dtype == np.uint8
        assert 150 <= int(img.max()) <= 255  # the headroom keeps the brightest pixel in range
        assert len(np.unique(img)) > 100
    assert int(exp.reference.min()) > 0  # the offset keeps the read noise off 0
    e16 = make(Degradation.at_snr(20.0, read_noise=2.0))
    assert e16.reference.dtype == np.uint16 and int(e16.reference.max()) > 40_000
    # both quantise the same photo-electrons (same seed): within one 8-bit step
    assert np.abs(electrons(exp, exp.reference) - electrons(e16, e16.reference)).max() <= (
        0.5 / exp.gain + 0.5 / e16.gain + 1e-9
    )


def test_jpeg_compresses_the_8_bit_image():
    plain = make(Degradation(photons=400.0, bit_depth=8))
    for q, limit in ((90, 2.0), (70, 4.0)):
        jpg = make(Degradation(photons=400.0, bit_depth=8, jpeg_quality=q))
        assert jpg.reference.dtype == np.uint8
        diff = np.abs(jpg.reference.astype(float) - plain.reference)
        assert 0.2 < diff.mean() < limit
    with pytest.raises(ParameterError, match="needs bit_depth=8"):
        Degradation(jpeg_quality=90)


def test_bead_counts_lost_and_gained():
    pytest.importorskip("skimage")
    from skimage.feature import peak_local_max

    fov = FieldOfView(origin=(-45.0, -45.0), shape=(400, 400))
    exp = make(Degradation(beads_lost=0.3, beads_gained=0.1), fov=fov, density=0.01)
    n = len(exp.markers_um)
    assert exp.n_lost["0"] == round(0.3 * n) and exp.n_gained["0"] == round(0.1 * n)
    assert len(exp.markers_px["0"]) == n - exp.n_lost["0"] + exp.n_gained["0"]
    for key, img in (("reference", exp.expected["reference"]), ("0", exp.expected["0"])):
        p = exp.markers_px[key]
        inside = np.all((p >= 10) & (p <= 389), axis=1).sum()
        found = len(peak_local_max(img, min_distance=3, threshold_abs=0.5, exclude_border=10))
        assert abs(found - inside) <= max(3, 0.05 * inside), (key, found, inside)
    # of the reference's beads, 30 % are gone and 10 % more are new
    assert len(exp.markers_px["0"]) / n == pytest.approx(0.8, abs=1.0 / n)


# -- seeds, truth, files -----------------------------------------------------------------


def test_same_seed_same_images():
    deg = Degradation.at_snr(10.0, read_noise=2.0, beads_lost=0.05, beads_gained=0.05)
    field = radial_contraction(amplitude_um=0.3, width_um=6.0)
    a, b = make(deg, field, seed=4), make(deg, field, seed=4)
    assert np.array_equal(a.reference, b.reference)
    assert np.array_equal(a.deformed["0"], b.deformed["0"])
    c = make(deg.replace(seed=1), field, seed=4)  # other noise, same markers
    assert np.array_equal(a.markers_um, c.markers_um)
    assert not np.array_equal(a.reference, c.reference)
    d = make(deg, field, seed=5)
    assert not np.array_equal(a.markers_um[:10], d.markers_um[:10])


def analytic_area_strain(points, amplitude, width):
    """det(I + ∇u) − 1 of radial_contraction: eigenvalues 1 + k and 1 + k(1 − r²/w²)."""
    r2 = np.sum(points**2, axis=-1)
    k = -(amplitude / width) * np.exp(-0.5 * r2 / width**2)
    return (1 + k) * (1 + k * (1 - r2 / width**2)) - 1


def test_truth_is_the_strain_rule_on_the_exact_field():
    field = radial_contraction(amplitude_um=0.4, width_um=6.0)
    exp = make(Degradation(), field, projection_stride=1)
    t = exp.truth["0"]
    pts = FOV.grid_um()
    assert np.array_equal(t.displacement_um, field(pts))
    exact = analytic_area_strain(pts, 0.4, 6.0)
    assert np.abs(t.eps_A_exact - exact)[1:-1, 1:-1].max() < 1e-4  # central differences, O(h²)
    # noise-free Δε_A: the exact field projected onto the 8 × 8 basis, then the 4-bin rule
    grid = BSplineGrid(FOV.shape, 8)
    coef = grid.project(np.moveaxis(field(pts), -1, 0) / FOV.pixel_um)
    ref = measure(area_strain(grid.gradient(coef)), exp.regions)
    assert t.delta_eps_A == pytest.approx(ref.delta, abs=1e-12)
    assert t.delta_eps_A_robust == pytest.approx(ref.delta_robust, abs=1e-12)
    assert 0.02 < t.delta_eps_A < 0.2  # a contracting cell: stretched around, compressed under
    # a pure equibiaxial stretch has the same ε_A everywhere, exactly
    s = make(Degradation(), radial_contraction(amplitude_um=0.0, stretch=0.1))
    assert np.allclose(s.truth["0"].eps_A, 0.1, atol=1e-9)
    assert np.allclose(s.truth["0"].eps_A_exact, 0.1, atol=1e-9)


def test_displacement_error_against_the_truth():
    field = radial_contraction(amplitude_um=0.4, width_um=6.0)
    exp = make(Degradation(), field, truth_stride=2)
    u = field(FOV.grid_um())
    assert exp.displacement_error_nm(u) == pytest.approx(0.0, abs=1e-9)
    assert exp.displacement_error_nm(u + [0.003, -0.004]) == pytest.approx(5.0, rel=1e-9)
    with pytest.raises(ParameterError, match="expected"):
        exp.displacement_error_nm(u[::2])
    # a rigid motion (translation + 0.1 mrad rotation) is what rigid=True leaves out
    p = FOV.grid_um()
    moved = u + [0.02, 0.01] + 1e-4 * np.stack([-p[..., 1], p[..., 0]], axis=-1)
    assert exp.displacement_error_nm(moved) > 20.0
    assert exp.displacement_error_nm(moved, rigid=True) < 1e-6


def test_the_lab_chain_measures_the_written_files(tmp_path):
    from cellase.tfm import lab

    field = radial_contraction(amplitude_um=0.4, width_um=6.0)
    deg = Degradation.at_snr(30.0, read_noise=2.0, drift_px=(3.7, -2.2))
    exp = make(deg, field, seed=2)
    paths = exp.write(tmp_path)
    res = lab.measure(
        paths["reference"],
        paths["deformed_0"],
        paths["outline"],
        pixel_um=FOV.pixel_um,
        options={"traction": False},
    )
    assert res.fov.shape == FOV.shape
    assert exp.drift_error_px(res.drift) < 0.05
    # the best the 8 × 8 basis can do (7.3 µm knots, a 6 µm wide field): the truth's projection
    proj = np.moveaxis(BSplineGrid(FOV.shape, 8).evaluate(exp.truth["0"].coefficients), 0, -1)
    basis = exp.displacement_error_nm(proj * FOV.pixel_um)
    err = exp.displacement_error_nm(res.displacement_um, rigid=True)
    print(f"u error {err:.1f} nm, the basis's {basis:.1f} nm")
    assert err < basis + 5.0
    assert res.delta_eps_A == pytest.approx(exp.truth["0"].delta_eps_A, abs=0.01)
    assert res.delta_eps_A_robust == pytest.approx(exp.truth["0"].delta_eps_A_robust, abs=3e-3)


def test_several_load_cases_and_the_written_files(tmp_path):
    import roifile
    import tifffile

    fields = {
        "0": radial_contraction(amplitude_um=0.3, width_um=6.0),
        "10": radial_contraction(amplitude_um=0.2, width_um=6.0, stretch=0.1),
    }
    exp = synthetic_experiment(fields, FOV, OUTLINE, degradation=Degradation(bit_depth=8))
    assert exp.load_cases == ["0", "10"]
    paths = exp.write(tmp_path, truth=True)
    ref = tifffile.imread(paths["reference"])
    assert ref.dtype == np.uint8 and np.array_equal(ref, exp.reference)
    assert np.array_equal(tifffile.imread(paths["deformed_10"]), exp.deformed["10"])
    with tifffile.TiffFile(paths["reference"]) as tif:
        x_res = tif.pages[0].tags["XResolution"].value
        assert x_res[0] / x_res[1] == pytest.approx(1.0 / FOV.pixel_um, rel=1e-6)
    roi = roifile.ImagejRoi.fromfile(paths["outline"])
    coords = roi.coordinates()
    assert len(coords) == len(OUTLINE)
    assert np.allclose(coords, FOV.to_pixels(OUTLINE), atol=1e-3) or np.allclose(
        coords, FOV.to_pixels(OUTLINE) + 0.5, atol=1e-3
    )
    try:
        from cellase.tfm.outlines import read_outline
    except ImportError:
        pass
    else:
        assert np.allclose(read_outline(paths["outline"], FOV), OUTLINE, atol=1e-4)
    cfg = tomllib.loads(paths["toml"].read_text())
    assert cfg["pixel_um"] == FOV.pixel_um
    for key in ("reference", "outline"):
        assert (tmp_path / cfg[key]).is_file()
    cases = cfg["load_case"]
    assert [c["area_strain"] for c in cases] == [0.0, 0.1]
    assert all((tmp_path / c["deformed"]).is_file() for c in cases)
    sub = cfg["substrate"]
    assert sub["model"] == "layer" and sub["thickness"] == 100.0
    assert (sub["E"], sub["nu"]) == pytest.approx((6.9927, 0.4993), abs=1e-4)  # Layer()
    assert "measure" not in cfg
    try:
        from cellase.experiment.lab import read_experiments
    except ImportError:
        return
    (read,), _ = read_experiments(paths["toml"])
    assert [c.area_strain for c in read.load_cases] == [0.0, 0.1]
    truth = np.load(paths["truth"])
    assert float(truth["delta_eps_A_10"]) == exp.truth["10"].delta_eps_A


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"read_noise": 2.0}, "needs a photon count"),
        ({"bleaching": 0.0}, "bleaching"),
        ({"bit_depth": 12}, "expected 8 or 16"),
        ({"drift_px": (40.0, 40.0)}, "length <= 50"),
        ({"rotation_deg": 15.0}, "rotation_deg"),
        ({"beads_lost": 1.0}, "beads_lost"),
        ({"photons": -1.0}, "photons"),
    ],
)
def test_bad_degradations(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        Degradation(**kwargs)


def test_bad_fields():
    with pytest.raises(ParameterError, match="returned shape"):
        make(Degradation(), lambda p: p[..., :1])
    with pytest.raises(ParameterError, match="NaN"):
        make(Degradation(), lambda p: np.full_like(p, np.nan))
    with pytest.raises(ParameterError, match="expected a callable"):
        make(Degradation(), {"0": 3.0})
    with pytest.raises(ParameterError, match="outline_um is required"):
        synthetic_experiment(zero, FOV)
