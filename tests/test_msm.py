"""Monolayer stress microscopy (cellase.tfm.msm): analytic fields and the network's truth."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

import cellase
from cellase.build import monolayer
from cellase.build.geometry import polygon_area
from cellase.errors import GeometryError, ParameterError
from cellase.stress import cell_stresses, network_stresses
from cellase.tfm.msm import (
    COMPONENTS,
    PATCH_POINTS,
    compare_stresses,
    fa_traction_field,
    infer_stress,
    patch_loads,
    sheet_mesh,
    sheet_outline,
)
from cellase.tfm.traction import TractionField

# -- an analytic field: u = (α x² y, β x y²), σ = C : ε(u), t = ∇·σ ------------------

L = 40.0
ALPHA, BETA = 1e-3, -2e-3
SQUARE = [[0.0, 0.0], [L, 0.0], [L, L], [0.0, L]]


def _field(young, nu):
    c = young / (1 - nu**2)
    mu = young / (2 * (1 + nu))

    def sigma(x):
        xx, yy = x[0], x[1]
        sxx = 2 * c * xx * yy * (ALPHA + nu * BETA)
        syy = 2 * c * xx * yy * (BETA + nu * ALPHA)
        sxy = mu * (ALPHA * xx**2 + BETA * yy**2)
        return np.array([[sxx, sxy], [sxy, syy]])

    def div(x):  # ∇·σ = t, the traction the sheet applies to the substrate
        xx, yy = x[0], x[1]
        return np.array(
            [
                2 * c * yy * (ALPHA + nu * BETA) + 2 * mu * BETA * yy,
                2 * mu * ALPHA * xx + 2 * c * xx * (BETA + nu * ALPHA),
            ]
        )

    return sigma, div


def _grid(div, pixel):
    xs = np.arange(pixel / 2, L, pixel)
    xx, yy = np.meshgrid(xs, xs)
    return TractionField(div(np.array([xx, yy])), pixel_um=pixel, origin=(pixel / 2, pixel / 2))


def test_analytic_field_is_recovered_with_falling_error():
    young, nu = 3.0, 0.3
    sigma, div = _field(young, nu)
    tf = _grid(div, 0.25)

    def edge(x, n):
        return np.einsum("ij...,j...->i...", sigma(x), n)

    errors = []
    for h in (8.0, 4.0, 2.0):
        ms = infer_stress(
            tf, domain=SQUARE, poisson=nu, young=young, mesh_um=h, edge_traction=edge
        )
        x, w, s = ms.quadrature()
        exact = sigma(x.T).transpose(2, 0, 1)
        err = np.sqrt((w[:, None, None] * (s - exact) ** 2).sum())
        errors.append(err / np.sqrt((w[:, None, None] * exact**2).sum()))
        # the loads (grid tractions and edge tractions) balance up to the pixel rule
        assert np.abs(ms.imbalance_force).max() < 1e-9
    assert errors[0] > errors[1] > errors[2]
    assert errors[0] < 1e-2 and errors[2] < 1e-3
    # a cell average of the recovered field: the exact one to the discretisation error
    quarter = [[0.0, 0.0], [L / 2, 0.0], [L / 2, L / 2], [0.0, L / 2]]
    inside = (x[:, 0] < L / 2) & (x[:, 1] < L / 2)
    exact_mean = (exact[inside] * w[inside, None, None]).sum(0) / w[inside].sum()
    got = ms.cell_means([quarter])[0]
    assert np.abs(got - exact_mean).max() < 1e-2 * np.abs(exact_mean).max()


def test_stress_does_not_depend_on_E_but_on_nu():
    pos = np.array([[-12.0, 3.0], [10.0, -2.0], [1.0, 11.0], [-4.0, -9.0]])
    f = -0.3 * (pos - pos.mean(axis=0))  # contractile, balanced in force and torque
    sq = [[-30.0, -30.0], [30.0, -30.0], [30.0, 30.0], [-30.0, 30.0]]
    cells = [[[-30.0, -30.0], [0.0, -30.0], [0.0, 0.0], [-30.0, 0.0]]]
    kw = dict(positions=pos, forces=f, patch=(2.0, 1.0), domain=sq, mesh_um=4.0)
    a = infer_stress(poisson=0.45, young=1.0, **kw)
    b = infer_stress(poisson=0.45, young=1000.0, **kw)
    assert np.allclose(a.cell_means(cells), b.cell_means(cells), rtol=1e-9, atol=1e-13)
    c = infer_stress(poisson=0.3, **kw)
    assert not np.allclose(a.cell_means(cells), c.cell_means(cells), rtol=1e-3)
    # but the whole-sheet integral is minus the first moment of the forces, whatever ν
    moment = -(pos[:, :, None] * f[:, None, :]).sum(0)
    for ms in (a, c):
        assert np.allclose(ms.integral(), moment, rtol=1e-9, atol=1e-9)


def test_sign_contraction_is_tension():
    sq = [[-30.0, -30.0], [30.0, -30.0], [30.0, 30.0], [-30.0, 30.0]]
    band = [[-8.0, -2.0], [8.0, -2.0], [8.0, 2.0], [-8.0, 2.0]]
    pos = [[-10.0, 0.0], [10.0, 0.0]]
    pull = [[5.0, 0.0], [-5.0, 0.0]]  # the cell pulls the substrate inwards
    s = infer_stress(positions=pos, forces=pull, domain=sq, mesh_um=2.0).cell_means([band])[0]
    assert s[0, 0] > 0 and abs(s[0, 1]) < 1e-2 * s[0, 0]
    push = infer_stress(positions=pos, forces=-np.asarray(pull), domain=sq, mesh_um=2.0)
    assert np.allclose(push.cell_means([band])[0], -s, rtol=1e-10)


def test_unbalanced_and_outside_loads_are_removed_and_reported():
    sq = [[0.0, 0.0], [20.0, 0.0], [20.0, 20.0], [0.0, 20.0]]
    pos = [[5.0, 5.0], [15.0, 12.0], [30.0, 0.0]]
    f = [[1.0, 0.0], [0.0, 2.0], [7.0, 7.0]]
    # FA loads: the one outside is moved onto the edge (at (20, 0)), so all are applied
    ms = infer_stress(positions=pos, forces=f, domain=sq, mesh_um=4.0)
    assert np.allclose(ms.imbalance_force, [8.0, 9.0], atol=1e-10)
    assert np.allclose(ms.dropped_force, 0.0)
    torque = -(5 - 10) * 1.0 + (15 - 10) * 2.0 + (20 - 10) * 7.0 - (0 - 10) * 7.0
    assert ms.imbalance_torque == pytest.approx(torque, abs=1e-4)
    assert "imbalance" in repr(ms)
    tot = ms.integral()  # what was solved is balanced: a finite, symmetric total
    assert np.isfinite(tot).all() and abs(tot[0, 1] - tot[1, 0]) < 1e-8 * np.abs(tot).max()
    # traction pixels outside the domain are dropped and reported
    t = np.zeros((2, 6, 6))
    t[0, 1, 1], t[0, 1, 2], t[1, 5, 5], t[1, 3, 2] = 1.0, -1.0, 0.5, 0.25
    tf = TractionField(
        t, pixel_um=4.0, origin=(2.0, 2.0)
    )  # (5, 5) at (22, 22), (3, 2) at (10, 14)
    ms = infer_stress(tf, domain=[[0.0, 0.0], [12.0, 0.0], [12.0, 12.0], [0.0, 12.0]], mesh_um=3.0)
    # (22, 22) is 14 µm out: dropped; (10, 14) is 2 µm out (< SNAP_UM + Δ): moved onto the edge
    assert np.allclose(ms.dropped_force, [0.0, 8.0]) and np.allclose(ms.imbalance_force, [0, 4])


# -- loads, grids, meshes -------------------------------------------------------------


def test_patch_loads_and_traction_grid_keep_force_and_moment():
    pos = np.array([[0.0, 0.0], [10.0, 4.0], [-3.0, 8.0]])
    f = np.array([[2.0, 1.0], [-1.5, -0.5], [-0.5, -0.5]])
    pts, loads = patch_loads(pos, f)
    assert pts.shape == (3 * PATCH_POINTS, 2)
    assert np.allclose(loads.reshape(3, PATCH_POINTS, 2).sum(1), f)
    moment = (pos[:, :, None] * f[:, None, :]).sum(0)
    assert np.allclose((pts[:, :, None] * loads[:, None, :]).sum(0), moment)
    # the patch lies within the 2 × 1 µm ellipse along the force
    d = pts[:PATCH_POINTS] - pos[0]
    e = f[0] / np.linalg.norm(f[0])
    along, across = d @ e, d @ np.array([-e[1], e[0]])
    assert ((along / 1.0) ** 2 + (across / 0.5) ** 2 <= 1.0 + 1e-9).all()
    assert np.array_equal(patch_loads(pos, f, patch=None)[0], pos)
    tf = fa_traction_field(pos, f, 0.5)
    assert np.allclose(tf.net_force, 0.0, atol=1e-12)
    assert tf.total_force() <= np.linalg.norm(f, axis=1).sum() + 1e-9
    with pytest.raises(ParameterError, match="orientations"):
        patch_loads(pos, f, orientations=[0.0])


def test_sheet_mesh_and_outline():
    ell = [[0, 0], [20, 0], [20, 8], [8, 8], [8, 20], [0, 20]]  # non-convex
    m = sheet_mesh(ell, 2.0)
    x, y = m.p[:, m.t]
    area = 0.5 * np.abs((x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0]))
    assert area.sum() == pytest.approx(polygon_area(np.asarray(ell, float)), rel=1e-12)
    assert area.min() > 0.05
    small = monolayer(n_cells=2, area=2 * 5000.0, seed=0)
    out = sheet_outline(small)
    assert polygon_area(out) > 0 and polygon_area(out) < 10000.0


#: The convex-hull outline of a 203-cell monolayer coupled at 10 % (seed 0): its long,
#: nearly straight sides gave Delaunay slivers (area ~1e-11 µm², 150 µm long) that made
#: the sheet's stiffness indefinite (2 pivots <= 0) in floating point.
HULL_203 = [
    [-522.998536, 45.212665], [-522.899757, -204.611869], [-522.550729, -480.066419],
    [-522.229997, -518.761482], [-521.429396, -521.321234], [-521.090419, -522.028464],
    [-493.778686, -522.992717], [-476.097099, -523.095722], [-241.576996, -523.48796],
    [119.813235, -522.970223], [344.839747, -522.544514], [507.091405, -521.865662],
    [520.880758, -521.401139], [520.988891, -520.281239], [521.207296, -517.6306],
    [522.248833, -466.270863], [522.950096, -335.742709], [523.079246, 229.252955],
    [523.019853, 425.668357], [522.597472, 514.507961], [521.200649, 522.28646],
    [515.780138, 522.70393], [513.005441, 522.808879], [507.956972, 522.990048],
    [-5.572973, 523.069423], [-473.056127, 522.865909], [-492.125778, 522.685647],
    [-519.692808, 521.875989], [-520.459981, 520.188832], [-522.058369, 516.65926],
    [-522.540232, 501.367652], [-522.991587, 409.494419],
]  # fmt: skip


def test_a_long_nearly_straight_outline_meshes_without_slivers():
    m = sheet_mesh(HULL_203, 4.0)
    x, y = m.p[:, m.t]
    cross = np.abs((x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0]))
    longest = np.max(
        [(x[i] - x[j]) ** 2 + (y[i] - y[j]) ** 2 for i, j in ((0, 1), (1, 2), (2, 0))], 0
    )
    assert (cross / longest).min() > 0.1  # no sliver (a lattice triangle: √3/2)
    assert 0.5 * cross.sum() == pytest.approx(polygon_area(np.asarray(HULL_203)), rel=1e-9)
    # the sheet is solvable: a balanced pair of point loads
    ms = infer_stress(positions=[[-100.0, 0.0], [100.0, 0.0]], forces=[[1.0, 0.0], [-1.0, 0.0]],
                      domain=HULL_203, mesh_um=10.0)  # fmt: skip
    s = ms.element_stress
    assert np.isfinite(s).all() and np.abs(s).max() > 1e-4


def test_points_are_located_in_their_triangles():
    """Every point inside the sheet is found in a triangle that holds it; outside: -1.

    Far from the origin (a monolayer's coordinates) and with points on edges and
    nodes, where a trapezoid-map finder can call a valid mesh invalid.
    """
    from cellase.build.geometry import locate_in_triangles

    ell = 480.0 + np.array([[0, 0], [20, 0], [20, 8], [8, 8], [8, 20], [0, 20]], float)
    m = sheet_mesh(ell, 1.5)
    p, t = m.p.T, m.t.T
    rng = np.random.default_rng(3)
    q = np.concatenate(
        [
            rng.uniform(478.0, 502.0, size=(3000, 2)),
            0.5 * (p[t[:, 0]] + p[t[:, 1]]),  # edge midpoints
            p[:50],  # nodes
        ]
    )
    cell = locate_in_triangles(p, t, q)
    shape = shapely.Polygon(ell).buffer(1e-9)
    inside = shapely.contains_xy(shape, q[:, 0], q[:, 1])
    assert np.array_equal(cell >= 0, inside)
    a, b, c = p[t[cell[inside], 0]], p[t[cell[inside], 1]], p[t[cell[inside], 2]]
    qq = q[inside]

    def area(u, v, w):
        return (v[:, 0] - u[:, 0]) * (w[:, 1] - u[:, 1]) - (w[:, 0] - u[:, 0]) * (
            v[:, 1] - u[:, 1]
        )

    # the three sub-triangles of a held point have the triangle's orientation (skfem sorts
    # each element's nodes, so either) or none, and add up to it
    whole = area(a, b, c)
    parts = np.stack([area(qq, b, c), area(a, qq, c), area(a, b, qq)]) * np.sign(whole)
    assert parts.min() > -1e-9
    np.testing.assert_allclose(parts.sum(axis=0), np.abs(whole), rtol=1e-9)


# -- the truth: a relaxed monolayer on a rigid substrate ------------------------------


@pytest.fixture(scope="module")
def relaxed():
    layer = monolayer(n_cells=6, area=6 * 4926.0, seed=7)
    return cellase.relax(layer, area_strain=0.1, fmax=1e-6)


@pytest.fixture(scope="module")
def truth(relaxed):
    return cell_stresses(relaxed.atoms, fa_indices=relaxed.fa_indices, fa_forces=relaxed.fa_forces)


def test_inferred_cell_stresses_match_the_network(relaxed, truth):
    pos = relaxed.atoms.positions[relaxed.fa_indices, :2]
    dom = sheet_outline(relaxed.atoms)
    ms = infer_stress(
        positions=pos,
        forces=relaxed.fa_forces,
        patch=(2.0, 1.0),
        domain=dom,
        poisson=0.45,
        mesh_um=6.0,
    )
    inferred = ms.cell_means(truth.polygons)
    c = compare_stresses(truth, inferred)
    assert c.n == 6 and set(c.correlation) == set(COMPONENTS)
    # the mean stress of each cell within 15 %, its average within 5 %
    rel = np.abs(0.5 * np.trace(inferred, axis1=1, axis2=2) / truth.mean_stress - 1)
    assert rel.max() < 0.15
    assert abs(c.ratio["mean"] - 1) < 0.05 and c.correlation["mean"] > 0.5
    # the sheet's total is the network's (all bonds, junctions split) to round-off
    split = network_stresses(relaxed, junctions="split").cells
    total = (split.stress * split.area[:, None, None]).sum(0)
    points = infer_stress(positions=pos, forces=relaxed.fa_forces, domain=dom, mesh_um=6.0)
    assert np.allclose(points.integral(), total, rtol=1e-8)
    # patches at the edge are moved onto it: the moment changes by < 1e-4
    assert np.abs(ms.integral() - total).max() < 1e-4 * np.abs(total).max()
    assert np.allclose(ms.dropped_force, 0.0) and np.abs(ms.imbalance_force).max() < 1e-5
    # and a traction grid (as TFM would give) infers the same to the pixel
    tf = fa_traction_field(pos, relaxed.fa_forces, 1.0)
    grid = infer_stress(tf, domain=dom, poisson=0.45, mesh_um=6.0).cell_means(truth.polygons)
    assert np.abs(grid - inferred).max() < 0.05 * np.abs(inferred).max()


def test_inference_from_a_displacement_field_as_a_lab_would(relaxed, truth):
    """FA forces → substrate displacement (Layer, forward FTTC) → FTTC → MSM."""
    from cellase.tfm.fourier import traction_to_displacement
    from cellase.tfm.fttc import fttc

    pos = relaxed.atoms.positions[relaxed.fa_indices, :2]
    true = fa_traction_field(pos, relaxed.fa_forces, 2.0, margin_um=30.0)
    u = traction_to_displacement(true.traction, 2.0)
    tf = fttc(u, 2.0, regularization=1.0, origin=true.origin)
    ms = infer_stress(tf, domain=sheet_outline(relaxed.atoms), poisson=0.45, mesh_um=6.0)
    inferred = ms.cell_means(truth.polygons)
    c = compare_stresses(truth, inferred)
    rel = np.abs(0.5 * np.trace(inferred, axis1=1, axis2=2) / truth.mean_stress - 1)
    assert rel.max() < 0.2 and abs(c.ratio["mean"] - 1) < 0.08
    # FTTC spreads a little traction beyond the monolayer: dropped, and reported
    assert 0 < np.hypot(*ms.dropped_force) < 0.05 * np.abs(relaxed.fa_forces).sum()
    # FTTC confined to the monolayer (+ 2 µm) infers what the true tractions give
    dom = sheet_outline(relaxed.atoms)
    pts = true.points
    mask = shapely.contains_xy(shapely.Polygon(dom).buffer(2.0), pts[..., 0], pts[..., 1])
    conf = fttc(u, 2.0, regularization=1.0, origin=true.origin, support=mask)
    got = infer_stress(conf, domain=dom, poisson=0.45, mesh_um=6.0).cell_means(truth.polygons)
    ref = infer_stress(true, domain=dom, poisson=0.45, mesh_um=6.0).cell_means(truth.polygons)
    assert np.abs(got - ref).max() < 0.03 * np.abs(ref).max()


def test_compare_stresses():
    rng = np.random.default_rng(0)
    s = rng.normal(size=(10, 2, 2))
    s = s + s.transpose(0, 2, 1) + 4 * np.eye(2)
    same = compare_stresses(s, s)
    for k in COMPONENTS:
        assert same.correlation[k] == pytest.approx(1.0)
        assert same.slope[k] == pytest.approx(1.0) and same.rms[k] == 0.0
        assert same.intercept[k] == pytest.approx(0.0, abs=1e-12)
    half = compare_stresses(s, 0.5 * s)
    assert half.slope["xx"] == pytest.approx(0.5) and half.ratio["mean"] == pytest.approx(0.5)
    assert half.rms_relative["mean"] == pytest.approx(0.5)
    shifted = compare_stresses(s, s + np.eye(2))
    assert shifted.intercept["mean"] == pytest.approx(1.0) and shifted.rms["xy"] == 0.0
    assert [r["measure"] for r in same.rows()] == list(COMPONENTS)
    assert "mean stress r = 1.000" in repr(same)
    flat = compare_stresses(np.repeat(np.eye(2)[None], 3, 0), np.repeat(np.eye(2)[None], 3, 0))
    assert np.isnan(flat.correlation["mean"]) and flat.rms["mean"] == 0.0


# -- bad input ------------------------------------------------------------------------


def test_bad_inputs_are_refused(truth):
    sq = [[0.0, 0.0], [20.0, 0.0], [20.0, 20.0], [0.0, 20.0]]
    kw = dict(positions=[[5.0, 5.0]], forces=[[0.0, 0.0]], domain=sq)
    with pytest.raises(ParameterError, match="neither"):
        infer_stress(domain=sq)
    with pytest.raises(ParameterError, match="both"):
        infer_stress(TractionField(np.zeros((2, 3, 3)), 1.0), **kw)
    with pytest.raises(ParameterError, match="TractionField"):
        infer_stress(np.zeros((2, 3, 3)), domain=sq)
    with pytest.raises(ParameterError, match="need positions"):
        infer_stress(forces=[[1.0, 0.0]], domain=sq)
    with pytest.raises(ParameterError, match="Poisson"):
        infer_stress(poisson=0.6, **kw)
    with pytest.raises(ParameterError, match="young"):
        infer_stress(young=0.0, **kw)
    with pytest.raises(ParameterError, match="mesh_um"):
        infer_stress(mesh_um=-1.0, **kw)
    with pytest.raises(ParameterError, match="expected"):
        infer_stress(positions=[[5.0, 5.0]], forces=[[1.0, 0.0], [0.0, 1.0]], domain=sq)
    with pytest.raises(ParameterError, match="NaN|finite|inf"):
        infer_stress(positions=[[5.0, np.nan]], forces=[[1.0, 0.0]], domain=sq)
    with pytest.raises(GeometryError, match="not a simple polygon"):
        infer_stress(
            positions=[[5.0, 5.0]],
            forces=[[0.0, 0.0]],
            domain=[[0, 0], [10, 10], [10, 0], [0, 5]],
        )
    with pytest.raises(ParameterError, match="k >= 3"):
        sheet_mesh([[0, 0], [1, 1]], 1.0)
    with pytest.raises(GeometryError, match="zero area"):
        sheet_mesh([[0, 0], [1, 1], [2, 2]], 1.0)
    ms = infer_stress(mesh_um=5.0, **kw)
    with pytest.raises(GeometryError, match="no quadrature point"):
        ms.cell_means([[[100.0, 100.0], [101.0, 100.0], [101.0, 101.0]]])
    with pytest.raises(ParameterError, match="at least 2"):
        compare_stresses(truth.stress[:1], truth.stress[:1])
    with pytest.raises(ParameterError, match="cells but"):
        compare_stresses(truth, truth.stress[:2])
    with pytest.raises(ParameterError, match="n_cells, 2, 2"):
        compare_stresses(truth, np.zeros((6, 3)))
    with pytest.raises(ParameterError, match="NaN"):
        compare_stresses(truth, np.full((6, 2, 2), np.nan))
    with pytest.raises(ParameterError, match="pixel_um"):
        fa_traction_field([[0.0, 0.0]], [[1.0, 0.0]], 0.0)
