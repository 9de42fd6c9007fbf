"""Tests of cellase.build: single-cell networks, geometry helpers, Poisson disc."""

from __future__ import annotations

import hashlib
import json
import math
import types

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial.distance import pdist

from cellase.build import endothelial_cell
from cellase.build.cell import cell_network, random_polygon
from cellase.build.geometry import (
    Ellipse,
    clip_segments,
    point_segment_distance,
    polygon_area,
    polygon_centroid,
    validate_convex_polygon,
)
from cellase.build.sampling import poisson_disc
from cellase.errors import GeometryError, ParameterError, UnknownParameterError
from cellase.materials import FIBRE_CLASSES, fibre_code, load_params, node_kind_code
from cellase.topology import get_bonds, summary

SEEDS = (0, 1, 2, 3)
CORTEX, MEMBRANE, NUCLEAR = (node_kind_code(k) for k in ("cortex", "membrane", "nuclear_membrane"))


@pytest.fixture(scope="module")
def cells():
    return {s: endothelial_cell(seed=s) for s in SEEDS}


def _xy(atoms):
    return atoms.get_positions()[:, :2]


def _boundary_distance(points, polygon):
    poly = np.asarray(polygon)
    a, b = poly, np.roll(poly, -1, axis=0)
    return point_segment_distance(points[:, None, :], a[None], b[None]).min(axis=1)


def _ellipse(atoms):
    info = atoms.info["cellase_nucleus"]
    return Ellipse(tuple(info["centre"]), *info["semi_axes"], info["angle_deg"])


# --------------------------------------------------------------------------
# reproducibility
# --------------------------------------------------------------------------


def test_same_seed_bit_identical(cells):
    again = endothelial_cell(seed=1)
    ref = cells[1]
    assert np.array_equal(again.get_positions(), ref.get_positions())
    b1, b2 = get_bonds(again), get_bonds(ref)
    for name in ("i", "j", "fibre_class", "r0", "activation", "k_t", "k_c", "fibre_id"):
        assert np.array_equal(getattr(b1, name), getattr(b2, name)), name
    for name in ("node_kind", "fa", "cell_id"):
        assert np.array_equal(again.arrays[name], ref.arrays[name]), name
    assert again.info["cellase_nucleus"] == ref.info["cellase_nucleus"]


def test_generator_seed_equivalent_to_int():
    a = endothelial_cell(seed=np.random.default_rng(7))
    b = endothelial_cell(seed=7)
    assert np.array_equal(a.get_positions(), b.get_positions())


def test_different_seeds_differ(cells):
    p0, p1 = cells[0].get_positions(), cells[1].get_positions()
    assert p0.shape != p1.shape or not np.array_equal(p0, p1)
    assert cells[0].info["cellase_membrane"] != cells[1].info["cellase_membrane"]


# --------------------------------------------------------------------------
# counts and structure (SPEC §1)
# --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", SEEDS)
def test_counts_in_spec_ranges(cells, seed):
    atoms = cells[seed]
    s = summary(atoms)
    poly = np.array(atoms.info["cellase_membrane"])
    area = polygon_area(poly)
    assert len(poly) == 6 and 5000.0 - 1e-6 <= area <= 7500.0 + 1e-6  # size_rule "area"
    assert 200 <= s["n_fa"] <= 300
    assert 35 <= s["fibres"]["ventral_sf"] <= 40
    assert s["bonds"]["ventral_sf"] == s["fibres"]["ventral_sf"]
    assert 10 <= s["fibres"]["perinuclear_sf"] <= 20
    assert s["bonds"]["perinuclear_sf"] == 2 * s["fibres"]["perinuclear_sf"]
    assert s["fibres"]["nuclear_actin"] == 50
    assert s["bonds"]["membrane"] == s["nodes"]["membrane"]  # closed ring
    assert s["bonds"]["nuclear_membrane"] == s["nodes"]["nuclear_membrane"]
    # a cortex node per ~2.5 µm² (radius 1.75 µm): 2,000-3,000 cortex nodes in 5,000-7,500 µm²
    assert 1500 < s["nodes"]["cortex"] < 3500


@pytest.mark.parametrize("seed", SEEDS)
def test_polygon_convex_ccw_centred(cells, seed):
    atoms = cells[seed]
    poly = np.array(atoms.info["cellase_membrane"])
    assert np.array_equal(validate_convex_polygon(poly), poly)  # already CCW
    assert np.allclose(polygon_centroid(poly), 0.0, atol=1e-9)
    json.dumps({k: v for k, v in atoms.info.items() if k != "cellase_topology"})
    assert atoms.info["cellase_convention"] == "force-strain"


@pytest.mark.parametrize("seed", SEEDS)
def test_one_component_and_degrees(cells, seed):
    atoms = cells[seed]
    b = get_bonds(atoms)
    n = len(atoms)
    graph = coo_matrix((np.ones(len(b)), (b.i, b.j)), shape=(n, n))
    assert connected_components(graph, directed=False)[0] == 1
    kind = atoms.arrays["node_kind"]
    deg = np.bincount(np.concatenate([b.i, b.j]), minlength=n)
    assert deg[kind == CORTEX].min() >= 2
    assert deg[kind == NUCLEAR].min() >= 2
    # every membrane node except the polygon vertices carries a cortex bond
    cortex = b.of_class("cortex")
    attached = np.zeros(n, bool)
    attached[b.i[cortex]] = attached[b.j[cortex]] = True
    poly = np.array(atoms.info["cellase_membrane"])
    xy = _xy(atoms)
    is_vertex = (np.abs(xy[:, None, :] - poly[None]).max(axis=2) < 1e-12).any(axis=1)
    assert np.all(attached | ~(kind == MEMBRANE) | is_vertex)
    assert is_vertex.sum() == len(poly)
    # no self-loops, no duplicate bonds; only two perinuclear SFs from one FA relayed
    # by the same nuclear node share their FA-nucleus segment (as two fibres)
    pairs = np.sort(np.stack([b.i, b.j], axis=1), axis=1)
    assert np.all(pairs[:, 0] != pairs[:, 1])
    peri = b.of_class("perinuclear_sf")
    assert len(np.unique(pairs[~peri], axis=0)) == np.count_nonzero(~peri)
    tagged = np.column_stack([pairs, np.where(peri, b.fibre_id, -1)])
    assert len(np.unique(tagged, axis=0)) == len(pairs)
    other = {tuple(p) for p in pairs[~peri].tolist()}
    assert not other & {tuple(p) for p in pairs[peri].tolist()}


@pytest.mark.parametrize("seed", SEEDS)
def test_bond_values(cells, seed):
    atoms = cells[seed]
    params = load_params()
    b = get_bonds(atoms)
    assert np.all(b.r0 > 1e-9)
    assert np.allclose(b.lengths(atoms.get_positions()), b.r0, rtol=0, atol=1e-12)
    for cls in np.unique(b.fibre_class):
        law = params.fibre(FIBRE_CLASSES[cls])
        m = b.fibre_class == cls
        assert np.all(b.activation[m] == law.a)
        assert np.all(b.k_t[m] == law.K_t) and np.all(b.k_c[m] == law.K_c)
    # cortex and membrane fibres respect the minimum length (polygon edges may be short
    # only if both ends are vertices, which these seeds do not have)
    cm = b.of_class("cortex") | b.of_class("membrane")
    assert b.r0[cm].min() >= params["min_fibre_length"] == 0.25
    # fibre ids: unique except the two bonds of each perinuclear SF
    peri = b.of_class("perinuclear_sf")
    assert len(np.unique(b.fibre_id[~peri])) == np.count_nonzero(~peri)
    ids, counts = np.unique(b.fibre_id[peri], return_counts=True)
    assert np.all(counts == 2)
    assert not np.isin(ids, b.fibre_id[~peri]).any()


@pytest.mark.parametrize("seed", SEEDS)
def test_node_placement(cells, seed):
    atoms = cells[seed]
    xy = _xy(atoms)
    kind = atoms.arrays["node_kind"]
    poly = np.array(atoms.info["cellase_membrane"])
    assert np.all(atoms.get_positions()[:, 2] == 0.0)
    assert np.array_equal(atoms.arrays["reference"], atoms.get_positions())
    assert np.all(atoms.arrays["cell_id"] == 0)
    assert np.all(_boundary_distance(xy[kind == MEMBRANE], poly) < 1e-9)
    # cortex nodes strictly inside (all edge-line distances positive)
    e = np.roll(poly, -1, axis=0) - poly
    cross = e[None, :, 0] * (xy[kind == CORTEX][:, None, 1] - poly[None, :, 1]) - e[None, :, 1] * (
        xy[kind == CORTEX][:, None, 0] - poly[None, :, 0]
    )
    assert np.all(cross > 0)
    # nuclear-membrane nodes on the ellipse, ellipse clear of the membrane by >= 8 µm
    ell = _ellipse(atoms)
    a, b = ell.semi_major, ell.semi_minor
    assert 8.0 <= a <= 11.0 and 5.0 <= b <= 7.0
    q = (xy[kind == NUCLEAR] - ell.centre) @ ell.axes.T / [a, b]
    assert np.allclose((q**2).sum(axis=1), 1.0, atol=1e-9)
    dense = ell.boundary(0.01)
    assert _boundary_distance(dense, poly).min() >= 8.0 - 1e-6
    # nuclear segments about nuclear_segment_length long
    ring = xy[kind == NUCLEAR]
    seg = np.hypot(*(np.roll(ring, -1, axis=0) - ring).T)
    assert np.all(np.abs(seg - 1.5) < 0.3)


@pytest.mark.parametrize("seed", SEEDS)
def test_focal_adhesions_and_stress_fibres(cells, seed):
    atoms = cells[seed]
    xy = _xy(atoms)
    kind = atoms.arrays["node_kind"]
    fa = atoms.arrays["fa"]
    assert np.all(kind[fa] == CORTEX)
    b = get_bonds(atoms)
    ventral = b.of_class("ventral_sf")
    assert np.all(fa[b.i[ventral]] & fa[b.j[ventral]])
    assert b.r0[ventral].min() >= 30.0
    vpairs = {tuple(sorted(p)) for p in zip(b.i[ventral], b.j[ventral], strict=True)}
    assert len(vpairs) == np.count_nonzero(ventral)

    ell = _ellipse(atoms)
    peri = np.flatnonzero(b.of_class("perinuclear_sf"))
    by_fibre: dict[int, list[int]] = {}
    for k in peri:
        by_fibre.setdefault(int(b.fibre_id[k]), []).append(k)
    fa_pairs = set()
    rim = ell.boundary(0.01)
    for k1, k2 in by_fibre.values():
        relay = b.j[k1]
        assert b.i[k2] == relay and kind[relay] == NUCLEAR
        p, q = xy[b.i[k1]], xy[b.j[k2]]
        assert fa[b.i[k1]] and fa[b.j[k2]]
        assert np.hypot(*(q - p)) >= 30.0
        fa_pairs.add(tuple(sorted((b.i[k1], b.j[k2]))))
        line = p + np.linspace(0.0, 1.0, 2001)[:, None] * (q - p)
        assert not ell.contains(line).any()  # misses the nucleus
        assert not ell.segment_intersects(p, q)
        d = point_segment_distance(rim, p, q)
        assert d.min() <= 5.0 + 1e-3  # passes within perinuclear_max_gap
        closest = rim[np.argmin(d)]
        s = np.dot(closest - p, q - p) / np.dot(q - p, q - p)
        assert 0 < s < 1  # closest at an interior point of the segment
        # relay: the nuclear node nearest the segment
        dn = point_segment_distance(xy[kind == NUCLEAR], p, q)
        assert math.isclose(dn.min(), point_segment_distance(xy[relay], p, q))
    assert len(fa_pairs) == len(by_fibre)
    assert not fa_pairs & vpairs


def test_raw_network_has_short_fibres():
    raw = endothelial_cell(params={"min_fibre_length": 0.0}, seed=3)
    merged = endothelial_cell(seed=3)
    br, bm = get_bonds(raw), get_bonds(merged)
    cm_r = br.of_class("cortex") | br.of_class("membrane")
    cm_m = bm.of_class("cortex") | bm.of_class("membrane")
    assert br.r0[cm_r].min() < 0.05 < 0.25 <= bm.r0[cm_m].min()
    assert br.r0.min() > 1e-9
    assert len(raw) > len(merged) + 100
    # Voronoi edges crossing the membrane twice: a cortex bond between two
    # connection points on different edges, inside the cell
    kind = raw.arrays["node_kind"]
    chord = br.of_class("cortex") & (kind[br.i] == MEMBRANE) & (kind[br.j] == MEMBRANE)
    assert chord.any()
    poly = np.array(raw.info["cellase_membrane"])
    xy = _xy(raw)
    mid = 0.5 * (xy[br.i[chord]] + xy[br.j[chord]])
    assert np.all(_boundary_distance(mid, poly) > 1e-6)
    assert np.all(_boundary_distance(xy[br.i[chord]], poly) < 1e-9)
    # same polygon and nucleus: the contraction is the only difference
    assert raw.info["cellase_membrane"] == merged.info["cellase_membrane"]
    assert raw.info["cellase_nucleus"] == merged.info["cellase_nucleus"]


def test_longer_minimum_length():
    atoms = endothelial_cell(params={"min_fibre_length": 1.0}, seed=3)
    b = get_bonds(atoms)
    cm = b.of_class("cortex") | b.of_class("membrane")
    assert b.r0[cm].min() >= 1.0


def test_no_fa_under_nucleus_with_zero_weight():
    atoms = endothelial_cell(params={"fa_nucleus_weight": 0.0}, seed=0)
    ell = _ellipse(atoms)
    assert not ell.contains(_xy(atoms)[atoms.arrays["fa"]]).any()


# --------------------------------------------------------------------------
# explicit inputs
# --------------------------------------------------------------------------

SQUARE_CW = [[0.0, 0.0], [0.0, 80.0], [80.0, 80.0], [80.0, 0.0]]


def test_explicit_polygon_and_nucleus():
    params = {
        "membrane.polygon": SQUARE_CW,
        "nucleus.centre": [40.0, 45.0],
        "nucleus.angle_deg": 30.0,
    }
    atoms = endothelial_cell(params=params, seed=5)
    poly = np.array(atoms.info["cellase_membrane"])
    assert polygon_area(poly) == pytest.approx(6400.0)  # CCW after normalising
    assert np.allclose(poly, np.array(SQUARE_CW)[::-1] - 40.0)
    nuc = atoms.info["cellase_nucleus"]
    assert nuc["centre"] == pytest.approx([0.0, 5.0])
    assert nuc["angle_deg"] == 30.0
    assert 200 <= summary(atoms)["n_fa"] <= 300


def test_cell_network_core():
    net = cell_network(SQUARE_CW, rng=np.random.default_rng(3))
    assert len(net.corner_nodes) == 4
    assert np.array_equal(net.positions[net.corner_nodes], np.array(SQUARE_CW)[::-1])
    assert np.all(net.node_kind[net.membrane_ring] == MEMBRANE)
    assert 200 <= net.fa.sum() <= 300
    assert "FAs" in repr(net)


def test_random_polygon():
    params = load_params({"membrane.size_rule": "box"})
    rng = np.random.default_rng(11)
    for _ in range(5):
        poly = random_polygon(params, rng)
        assert len(poly) == 6 and polygon_area(poly) >= 3000.0
        assert np.all((poly >= 0) & (poly <= 100))
        validate_convex_polygon(poly)


def test_random_polygon_area_rule_scales_the_box_shape():
    # the same draws as the box rule, plus one uniform area: the shape scaled about its centroid
    box = load_params({"membrane.size_rule": "box"})
    area = load_params({"membrane.cell_area_range": [6000.0, 6000.0]})
    p_box = random_polygon(box, np.random.default_rng(11))
    p_area = random_polygon(area, np.random.default_rng(11))
    assert polygon_area(p_area) == pytest.approx(6000.0, rel=1e-12)
    c = polygon_centroid(p_box)
    np.testing.assert_allclose(polygon_centroid(p_area), c, atol=1e-9)
    k = np.sqrt(6000.0 / polygon_area(p_box))
    np.testing.assert_allclose(p_area, c + k * (p_box - c), rtol=0, atol=1e-9)
    validate_convex_polygon(p_area)


def test_cell_size_matches_the_reference_density():
    # SPEC §1: ≈ 0.04 FA/µm² (200-300 FAs on 5,000-7,500 µm²); the old "box" rule gave 0.05-0.08
    dens = {}
    for rule in ("area", "box"):
        p = {"membrane.size_rule": rule, "cortex.poisson_radius": 2.5}  # coarse: fast
        p["focal_adhesions.n_fa_range"] = [200, 300]
        d = []
        for seed in range(30):
            atoms = endothelial_cell(params=p, seed=seed)
            n_fa = int(atoms.arrays["fa"].sum())
            d.append(n_fa / polygon_area(np.array(atoms.info["cellase_membrane"])))
        dens[rule] = np.array(d)
    assert 0.036 < np.median(dens["area"]) < 0.045
    assert np.all((dens["area"] >= 200 / 7500 - 1e-12) & (dens["area"] <= 300 / 5000 + 1e-12))
    assert np.median(dens["box"]) > 0.055  # the literal rule is one setting away, and denser


def test_default_cortex_bond_is_the_reference_filament_length(cells):
    # SPEC §1: the cortex stiffness comes from a 1.5 µm mean filament; radius 1.75 µm gives it
    bonds = [get_bonds(cells[s]) for s in SEEDS]
    means = [b.r0[b.of_class("cortex")].mean() for b in bonds]
    assert np.mean(means) == pytest.approx(1.5, abs=0.03)


# --------------------------------------------------------------------------
# bad inputs
# --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("polygon", "message"),
    [
        ([[0, 0], [60, 0], [30, 10], [60, 60], [0, 60]], "not convex"),
        ([[0, 0], [60, 60], [60, 0], [0, 60]], "self-intersecting"),
        ([[0, 0], [30, 0], [60, 0], [60, 60], [0, 60]], "collinear"),
        ([[0, 0], [60, 0], [60, 0], [0, 60]], "coincide"),
    ],
)
def test_bad_polygon(polygon, message):
    with pytest.raises(GeometryError, match=message):
        endothelial_cell(params={"membrane.polygon": polygon}, seed=0)


def test_too_few_vertices():
    with pytest.raises(GeometryError, match="at least 3"):
        validate_convex_polygon([[0, 0], [1, 1]])


def test_nucleus_outside_cell():
    params = {"membrane.polygon": SQUARE_CW, "nucleus.centre": [120.0, 40.0]}
    with pytest.raises(GeometryError, match="nucleus outside the cell"):
        endothelial_cell(params=params, seed=0)
    params["nucleus.centre"] = [12.0, 40.0]  # inside, but closer than the clearance
    with pytest.raises(GeometryError, match="nucleus outside the cell"):
        endothelial_cell(params=params, seed=0)


def test_nucleus_does_not_fit():
    small = [[0, 0], [25, 0], [25, 25], [0, 25]]  # 2 (semi_minor + clearance) >= 26
    with pytest.raises(GeometryError, match="nucleus outside the cell"):
        endothelial_cell(params={"membrane.polygon": small}, seed=0)


def test_more_fas_than_cortex_nodes():
    params = {
        "membrane.polygon": [[0, 0], [12, 0], [12, 12], [0, 12]],
        "semi_major_range": [2.0, 2.0],
        "semi_minor_range": [1.0, 1.0],
        "nucleus_clearance": 1.0,
        "n_nuclear_actin": 0,
    }
    with pytest.raises(GeometryError, match=r"more FAs than cortex nodes: n_FA = \d+ .* has \d+"):
        endothelial_cell(params=params, seed=0)


def test_not_enough_ventral_pairs():
    with pytest.raises(GeometryError, match="ventral"):
        endothelial_cell(params={"ventral_min_length": 500.0}, seed=0)


def test_unreachable_nucleus():
    with pytest.raises(GeometryError, match="nucleus is not connected"):
        endothelial_cell(params={"n_perinuclear_range": [0, 0]}, seed=0)


def test_parameter_errors_from_materials():
    with pytest.raises(ParameterError, match="NaN"):
        endothelial_cell(params={"fibres.cortex.K_t": float("nan")})
    with pytest.raises(ParameterError):
        endothelial_cell(params={"fibres.ventral_sf.a": 0.0})
    with pytest.raises(UnknownParameterError):
        endothelial_cell(params={"no_such_key": 1.0})
    with pytest.raises(KeyError):
        endothelial_cell(params={"cortex.poisson_radiu": 2.0})


# --------------------------------------------------------------------------
# helpers: Poisson disc and geometry
# --------------------------------------------------------------------------


def test_poisson_disc_properties():
    rng = np.random.default_rng(0)
    pts = poisson_disc((-10.0, 5.0, 50.0, 45.0), 1.5, rng)
    assert pdist(pts).min() >= 1.5
    assert np.all((pts >= [-10.0, 5.0]) & (pts < [50.0, 45.0]))
    # nearly maximal: no big hole away from the box border
    g = np.stack(np.meshgrid(np.linspace(-5, 45, 101), np.linspace(10, 40, 61)), -1)
    d = np.hypot(*(g.reshape(-1, 1, 2) - pts[None]).T).min(axis=0)
    assert d.max() < 3.0 * 1.5
    again = poisson_disc((-10.0, 5.0, 50.0, 45.0), 1.5, np.random.default_rng(0))
    assert np.array_equal(pts, again)
    with pytest.raises(ParameterError):
        poisson_disc((0, 0, 1, 1), 0.0, rng)


# poisson_disc's points and generator use, fixed by the vectorised NumPy version
# it replaced (sha256 of the points as little-endian float64, first point, the
# generator's next draw): every default network depends on them
POISSON_DISC_POINTS = [
    # bounds, radius, seed, k, n, sha256[:16], first point, next draw
    ((-10.0, 5.0, 50.0, 45.0), 1.5, 0, 30, 691, "d41388b7c4c12ab9",
     (28.21770123928726, 15.791468550554812), 0.32759604367277617),
    ((0.0, 0.0, 3.0, 1.0), 0.4, 7, 5, 9, "ac94dadf892d20ad",
     (1.875286399814001, 0.8972138009695755), 0.6399361962616053),
    ((0.0, 0.0, 40.0, 3.0), 0.5, 4, 1, 11, "9d0520eb4c3e460b",
     (37.7222442228947, 1.533982658443085), 0.6565253321844833),
    ((-52.4, -76.4, 51.7, 59.3), 1.75, 1, 30, 2919, "851bb35ad6a9f7d4",
     (0.8806311312967239, 52.577923591429396), 0.9558812488831098),
]  # fmt: skip


@pytest.mark.parametrize(
    ("bounds", "radius", "seed", "k", "n", "sha", "first", "after"), POISSON_DISC_POINTS
)
def test_poisson_disc_exact_points(bounds, radius, seed, k, n, sha, first, after):
    rng = np.random.default_rng(seed)
    pts = poisson_disc(bounds, radius, rng, k)
    assert pts.shape == (n, 2) and pts.dtype == np.float64
    assert tuple(pts[0].tolist()) == first
    assert hashlib.sha256(pts.astype("<f8").tobytes()).hexdigest()[:16] == sha
    assert rng.random() == after


def _reference_poisson_disc(bounds, radius, rng, k):
    """The former vectorised implementation (the specification of the points)."""
    from cellase.build import sampling

    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    width, height = xmax - xmin, ymax - ymin
    cell = radius / sampling.math.sqrt(2.0)
    inv_cell = 1.0 / cell
    nx, ny = int(math.ceil(width / cell)), int(math.ceil(height / cell))
    stride = ny + 12
    grid = np.full((nx + 12) * stride, -1, dtype=np.int64)
    hood = np.array([(i, j) for i in range(-2, 3) for j in range(-2, 3) if abs(i) + abs(j) < 4])
    offsets = (hood[:, 0] * stride + hood[:, 1])[None, :]
    r2 = radius * radius
    px, py = [], []

    def flat_cell(x, y):
        ix, iy = (x * inv_cell).astype(np.int64), (y * inv_cell).astype(np.int64)
        return ix * stride + iy + 6 * stride + 6

    first = rng.random(2) * (width, height)
    px.append(first[0])
    py.append(first[1])
    grid[flat_cell(first[:1], first[1:])[0]] = 0
    active = [0]
    it = 256
    while active:
        if it == 256:
            u = rng.random((256, 2 * k + 1))
            picks = u[:, 0].tolist()
            rho = radius * np.sqrt(1.0 + 3.0 * u[:, 1 : k + 1])
            phi = 2.0 * math.pi * u[:, k + 1 :]
            off_x, off_y = rho * np.cos(phi), rho * np.sin(phi)
            it = 0
        pick = int(picks[it] * len(active))
        centre = active[pick]
        cx, cy = px[centre] + off_x[it], py[centre] + off_y[it]
        it += 1
        inside = (cx >= 0.0) & (cx < width) & (cy >= 0.0) & (cy < height)
        cells = flat_cell(cx, cy)
        near = grid[cells[:, None] + offsets]
        sx, sy = np.array(px + [1e30]), np.array(py + [1e30])  # -1: the empty-cell sample
        d2 = (sx[near] - cx[:, None]) ** 2 + (sy[near] - cy[:, None]) ** 2
        ok = np.nonzero(inside & (d2 >= r2).all(axis=1))[0]
        if len(ok) == 0:
            active[pick] = active[-1]
            active.pop()
            continue
        xs, ys = cx[ok].tolist(), cy[ok].tolist()
        taken = []
        for c in range(len(xs)):
            if all((xs[c] - xs[t]) ** 2 + (ys[c] - ys[t]) ** 2 >= r2 for t in taken):
                taken.append(c)
        for c in taken:
            grid[cells[ok[c]]] = len(px)
            active.append(len(px))
            px.append(xs[c])
            py.append(ys[c])
    return np.stack([np.array(px) + xmin, np.array(py) + ymin], axis=1)


@pytest.mark.parametrize(
    ("bounds", "radius", "k"),
    [
        ((0.0, 0.0, 0.001, 0.001), 1.0, 30),  # box inside one grid cell
        ((0.0, 0.0, 1.0, 1.0), 1.0, 30),  # radius = box
        ((3.0, -2.0, 5.5, 9.0), 2.0, 5),
        ((0.0, 0.0, 200.0, 0.5), 1.0, 30),  # long and thin
        ((0.0, 0.0, 0.3, 60.0), 0.25, 1),  # k = 1
        ((-1e4, 1e4, -9.96e3, 1.003e4), 1.75, 30),  # far from the origin
        ((0.0, 0.0, 3e30, 3e30), 1e30, 12),  # empty cells' stand-in sample at 1e30 matters
    ],
)
def test_poisson_disc_same_as_reference(bounds, radius, k):
    for seed in range(3):
        rng, ref_rng = np.random.default_rng(seed), np.random.default_rng(seed)
        with np.errstate(over="ignore"):
            ref = _reference_poisson_disc(bounds, radius, ref_rng, k)
        assert np.array_equal(poisson_disc(bounds, radius, rng, k), ref)
        assert rng.bit_generator.state == ref_rng.bit_generator.state


def test_poisson_disc_two_samples_in_a_cell(monkeypatch):
    """Grid cells as wide as the radius (sqrt(2) -> 1) put two samples in one cell."""
    from cellase.build import sampling

    fake = types.SimpleNamespace(
        **{n: getattr(math, n) for n in dir(math) if not n.startswith("_")}
    )
    fake.sqrt = lambda v: 1.0 if v == 2.0 else math.sqrt(v)
    monkeypatch.setattr(sampling, "math", fake)
    shared = 0
    for seed in range(4):
        rng, ref_rng = np.random.default_rng(seed), np.random.default_rng(seed)
        pts = poisson_disc((0.0, 0.0, 30.0, 20.0), 1.0, rng)
        assert np.array_equal(
            pts, _reference_poisson_disc((0.0, 0.0, 30.0, 20.0), 1.0, ref_rng, 30)
        )
        assert rng.bit_generator.state == ref_rng.bit_generator.state
        shared += len(pts) - len(np.unique(pts.astype(np.int64), axis=0))
    assert shared > 0  # the case was exercised


def test_clip_segments_two_crossings():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    a = np.array([[-1.0, 0.5], [0.5, 0.5], [-1.0, 2.0], [0.2, 0.2]])
    b = np.array([[2.0, 0.5], [0.5, 3.0], [2.0, 2.0], [0.8, 0.7]])
    t_in, t_out, e_in, e_out = clip_segments(a, b, square)
    assert t_in[0] == pytest.approx(1 / 3) and t_out[0] == pytest.approx(2 / 3)
    assert (e_in[0], e_out[0]) == (3, 1)
    assert t_in[1] == 0.0 and t_out[1] == pytest.approx(0.2) and e_out[1] == 2
    assert t_in[2] >= t_out[2]  # misses
    assert (t_in[3], t_out[3], e_in[3], e_out[3]) == (0.0, 1.0, -1, -1)


def test_ellipse_line_relation_brute_force():
    ell = Ellipse((1.0, -2.0), 6.0, 3.0, 35.0)
    rng = np.random.default_rng(4)
    a = rng.uniform(-20, 20, (200, 2))
    b = rng.uniform(-20, 20, (200, 2))
    gap, t = ell.line_relation(a, b)
    rim = ell.boundary(0.01)
    d = b - a
    length = np.hypot(d[:, 0], d[:, 1])
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1) / length[:, None]
    signed = np.einsum("rk,lk->lr", rim, normal) - np.einsum("lk,lk->l", a, normal)[:, None]
    crosses = (signed.min(axis=1) < 0) & (signed.max(axis=1) > 0)
    assert np.array_equal(gap <= 0, crosses)
    line_gap = np.abs(signed).min(axis=1)
    assert np.allclose(gap[~crosses], line_gap[~crosses], atol=1e-3)
    nearest = rim[np.argmin(np.abs(signed), axis=1)]
    along = np.einsum("lk,lk->l", nearest - a, d) / length
    assert np.allclose((t * length)[~crosses], along[~crosses], atol=0.02)
    inner = ~crosses & (t > 0) & (t < 1)
    assert inner.sum() > 20
    for k in np.flatnonzero(inner):
        dist = point_segment_distance(rim, a[k], b[k])
        assert dist.min() == pytest.approx(gap[k], abs=1e-3)
        assert not ell.segment_intersects(a[k], b[k])


def test_ellipse_centre_region():
    square = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]])
    ell = Ellipse((0.0, 0.0), 10.0, 5.0, 0.0)
    region = ell.centre_region(square, 2.0)
    assert np.allclose(region.min(axis=0), [12.0, 7.0]) and np.allclose(
        region.max(axis=0), [28.0, 33.0]
    )
    moved = Ellipse((12.0, 7.0), 10.0, 5.0, 0.0)
    assert moved.gap_to_polygon(square) == pytest.approx(2.0)


def test_fibre_codes_consistent():
    atoms = endothelial_cell(seed=0)
    b = get_bonds(atoms)
    assert set(np.unique(b.fibre_class)) == {
        fibre_code(c) for c in FIBRE_CLASSES if c != "junction"
    }
