"""The monolayer generator (SPEC §2) and relaxing monolayers."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

import cellase
from cellase import io
from cellase.build import monolayer
from cellase.build.geometry import polygon_area
from cellase.build.monolayer import junction_pairs, shrink_polygon, tessellate
from cellase.errors import GeometryError, ParameterError, TopologyError
from cellase.materials import FIBRE_CLASSES, fibre_code, load_params, node_kind_code
from cellase.topology import get_bonds

N_CELLS = 6
AREA = N_CELLS * 4926.0  # the reference's ≈ 1 mm² / 203 per cell
DELTA = 1.0


@pytest.fixture(scope="module")
def layer():
    return monolayer(n_cells=N_CELLS, area=AREA, delta=DELTA, seed=7)


@pytest.fixture(scope="module")
def bonds(layer):
    return get_bonds(layer)


def _class(bonds, name):
    return bonds.fibre_class == fibre_code(name)


def test_every_cell_is_complete_and_in_spec_ranges(layer, bonds):
    cid = layer.arrays["cell_id"]
    assert np.unique(cid).tolist() == list(range(N_CELLS))
    assert len(layer.info["cellase_membranes"]) == N_CELLS
    assert len(layer.info["cellase_nuclei"]) == N_CELLS
    kind = layer.arrays["node_kind"]
    cell_of_bond = cid[bonds.i]
    for c in range(N_CELLS):
        mine = cell_of_bond == c
        n_fa = int(layer.arrays["fa"][cid == c].sum())
        assert 200 <= n_fa <= 300
        assert 35 <= int((mine & _class(bonds, "ventral_sf")).sum()) <= 40
        peri = np.unique(bonds.fibre_id[mine & _class(bonds, "perinuclear_sf")])
        assert 10 <= len(peri) <= 20
        assert int((mine & _class(bonds, "nuclear_actin")).sum()) == 50
        # closed membrane and nuclear rings: every ring node has two ring bonds
        for cls, nk in (("membrane", "membrane"), ("nuclear_membrane", "nuclear_membrane")):
            sel = mine & _class(bonds, cls)
            deg = np.bincount(np.r_[bonds.i[sel], bonds.j[sel]], minlength=len(layer))
            ring_nodes = (cid == c) & (kind == node_kind_code(nk))
            assert np.all(deg[ring_nodes] == 2)
        # the cell's own bonds connect all of its nodes
        nodes = np.flatnonzero(cid == c)
        local = np.full(len(layer), -1)
        local[nodes] = np.arange(len(nodes))
        own = mine & ~_class(bonds, "junction")
        g = coo_matrix(
            (np.ones(own.sum()), (local[bonds.i[own]], local[bonds.j[own]])),
            shape=(len(nodes), len(nodes)),
        )
        assert connected_components(g, directed=False)[0] == 1


def test_only_junctions_cross_cells(layer, bonds):
    cid = layer.arrays["cell_id"]
    crossing = cid[bonds.i] != cid[bonds.j]
    assert np.array_equal(crossing, _class(bonds, "junction"))


def test_junctions_join_facing_connection_points_of_neighbours(layer, bonds):
    cid = layer.arrays["cell_id"]
    j = _class(bonds, "junction")
    assert j.sum() == layer.info["cellase_monolayer"]["n_junctions"] > 0
    kind = layer.arrays["node_kind"]
    assert np.all(kind[bonds.i[j]] == node_kind_code("membrane"))
    assert np.all(kind[bonds.j[j]] == node_kind_code("membrane"))
    pairs = {tuple(p) for p in layer.info["cellase_monolayer"]["neighbours"]}
    polys = [shapely.Polygon(p) for p in layer.info["cellase_membranes"]]
    for a, b in {tuple(sorted(p)) for p in zip(cid[bonds.i[j]], cid[bonds.j[j]], strict=True)}:
        assert (int(a), int(b)) in pairs
        # independent check: the two membranes face each other across the ~2δ gap
        assert polys[a].distance(polys[b]) < 2.5 * DELTA
    # every neighbour pair with a long shared edge is joined
    joined = {
        tuple(sorted(map(int, p))) for p in zip(cid[bonds.i[j]], cid[bonds.j[j]], strict=True)
    }
    for a, b in pairs:
        gap = polys[a].buffer(1.5 * DELTA).intersection(polys[b].buffer(1.5 * DELTA))
        if gap.length > 2 * 20.0:  # a shared edge of > ~20 µm carries cortex crossings
            assert (a, b) in joined
    # junction lengths: across the gap, not along the membrane
    r0 = bonds.r0[j]
    assert r0.min() > 0.5 * DELTA
    assert np.median(r0) < 4 * DELTA


def test_no_corner_nodes_in_junctions(layer, bonds):
    j = _class(bonds, "junction")
    ends = np.unique(np.r_[bonds.i[j], bonds.j[j]])
    corners = []
    for poly in layer.info["cellase_membranes"]:
        corners.extend(map(tuple, np.round(poly, 9)))
    pos = {tuple(p) for p in np.round(layer.positions[ends, :2], 9)}
    assert not pos & set(corners)


def test_monolayer_is_connected_and_junction_free_cells_are_not(layer, bonds):
    n = len(layer)
    g = coo_matrix((np.ones(len(bonds.i)), (bonds.i, bonds.j)), shape=(n, n))
    assert connected_components(g, directed=False)[0] == 1
    keep = ~_class(bonds, "junction")
    g2 = coo_matrix((np.ones(keep.sum()), (bonds.i[keep], bonds.j[keep])), shape=(n, n))
    assert connected_components(g2, directed=False)[0] == N_CELLS


def test_cells_are_disjoint_and_inside_the_domain(layer):
    polys = [shapely.Polygon(p) for p in layer.info["cellase_membranes"]]
    x0, y0, x1, y1 = layer.info["cellase_monolayer"]["domain"]
    box = shapely.box(x0, y0, x1, y1)
    assert x1 - x0 == pytest.approx(np.sqrt(AREA))
    for a in range(N_CELLS):
        assert box.contains(polys[a])
        for b in range(a + 1, N_CELLS):
            assert not polys[a].intersects(polys[b])
    # the gaps are all that is missing: each edge moved inwards by at most δ
    covered = sum(p.area for p in polys)
    perimeter = sum(p.length for p in polys)
    assert 0.4 * DELTA * perimeter < AREA - covered < DELTA * perimeter
    # every node inside its own cell's membrane
    cid = layer.arrays["cell_id"]
    for c in range(N_CELLS):
        pts = shapely.points(layer.positions[cid == c, :2])
        assert np.all(polys[c].buffer(1e-6).covers(pts))


def test_domain_edge_nodes_lie_on_the_boundary(layer):
    edge = layer.arrays["domain_edge"]
    x0, y0, x1, y1 = layer.info["cellase_monolayer"]["domain"]
    xy = layer.positions[:, :2]
    dist = np.min(np.abs(np.c_[xy[:, 0] - x0, x1 - xy[:, 0], xy[:, 1] - y0, y1 - xy[:, 1]]), 1)
    assert edge.sum() > 0
    assert np.all(edge <= (layer.arrays["node_kind"] == node_kind_code("membrane")))
    assert dist[edge].max() < 1.5 * DELTA  # vertices move δ towards a centroid
    membrane = layer.arrays["node_kind"] == node_kind_code("membrane")
    assert dist[membrane & ~edge].min() > 0.0


def test_summary_counts_junctions(layer, bonds):
    info = cellase.summary(layer)
    assert info["n_cells"] == N_CELLS
    assert info["bonds"]["junction"] == int(_class(bonds, "junction").sum())
    assert set(info["bonds"]) <= set(FIBRE_CLASSES)


def test_same_seed_same_monolayer():
    a = monolayer(n_cells=3, area=3 * 4926.0, seed=11)
    b = monolayer(n_cells=3, area=3 * 4926.0, seed=11)
    c = monolayer(n_cells=3, area=3 * 4926.0, seed=12)
    assert np.array_equal(a.positions, b.positions)
    ta, tb = cellase.topology.get_topology(a), cellase.topology.get_topology(b)
    assert all(
        np.array_equal(x, y)
        for x, y in zip(ta.columns().values(), tb.columns().values(), strict=True)
    )
    assert len(a) != len(c) or not np.array_equal(a.positions, c.positions)


def test_parallel_build_gives_the_same_monolayer():
    one = monolayer(n_cells=3, area=3 * 4926.0, seed=4, workers=1)
    two = monolayer(n_cells=3, area=3 * 4926.0, seed=4, workers=2)
    assert np.array_equal(one.positions, two.positions)
    assert np.array_equal(one.arrays["fa"], two.arrays["fa"])
    assert len(get_bonds(one)) == len(get_bonds(two))
    with pytest.raises(ParameterError, match="workers"):
        monolayer(n_cells=3, area=3 * 4926.0, workers=0)


def test_junction_law_from_monolayer_input(layer, bonds):
    law = load_params(base="monolayer").fibre("junction")
    j = _class(bonds, "junction")
    assert np.all(bonds.k_t[j] == law.K_t) and np.all(bonds.k_c[j] == law.K_c)
    assert np.all(bonds.activation[j] == law.a)
    stiff = monolayer(n_cells=2, area=2 * 4926.0, seed=1, params={"fibres.junction.K_t": 5.0})
    b2 = get_bonds(stiff)
    assert np.all(b2.k_t[_class(b2, "junction")] == 5.0)


def test_hdf5_round_trip(layer, tmp_path):
    io.write(tmp_path / "layer.h5", layer)
    back = io.read(tmp_path / "layer.h5")
    assert np.array_equal(back.arrays["domain_edge"], layer.arrays["domain_edge"])
    assert back.info["cellase_monolayer"] == layer.info["cellase_monolayer"]
    assert back.info["cellase_membranes"] == layer.info["cellase_membranes"]


# --- pieces ---------------------------------------------------------------


def test_tessellation_tiles_the_domain():
    t = tessellate(30, 500.0, np.random.default_rng(3), lloyd_iterations=2)
    assert t.areas.sum() == pytest.approx(500.0**2, rel=1e-12)
    assert np.all(t.areas > 0)
    for c, (poly, nb) in enumerate(zip(t.polygons, t.neighbours, strict=True)):
        assert polygon_area(poly) > 0  # CCW
        assert len(nb) == len(poly)
        for e, other in enumerate(nb.tolist()):
            if other < 0:  # on the boundary: both ends on the domain edge
                ends = np.array([poly[e], poly[(e + 1) % len(poly)]])
                assert np.any(np.isclose(np.abs(ends), 250.0).all(axis=0))
            else:
                assert c in t.neighbours[other].tolist()


def test_lloyd_steps_even_out_the_cells():
    spread = []
    for it in (0, 5):
        t = tessellate(100, 700.0, np.random.default_rng(0), lloyd_iterations=it)
        spread.append(t.areas.min() / t.areas.mean())
    assert spread[1] > 2 * spread[0]


def test_shrink_moves_vertices_by_delta_towards_centroid():
    sq = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    out = shrink_polygon(sq, np.sqrt(2.0))
    assert np.allclose(out, [[1, 1], [3, 1], [3, 3], [1, 3]])
    with pytest.raises(GeometryError, match="larger than the cell"):
        shrink_polygon(sq, 3.0)


def test_junction_pairs_both_ways():
    a = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    b = np.array([[0.0, 2.0], [3.0, 2.0]])
    assert junction_pairs(a, b).tolist() == [[0, 0], [1, 0], [2, 1], [3, 1]]
    assert junction_pairs(a, b[:0]).shape == (0, 2)


# --- bad input ------------------------------------------------------------


def test_bad_inputs_are_rejected():
    with pytest.raises(ParameterError, match="n_cells"):
        monolayer(n_cells=0)
    with pytest.raises(GeometryError, match="delta = 50 µm is larger than a cell"):
        monolayer(n_cells=4, area=4 * 4926.0, delta=50.0)
    with pytest.raises(GeometryError, match="domain too small"):
        monolayer(n_cells=100, area=100 * 300.0)
    with pytest.raises(ParameterError, match="area"):
        monolayer(n_cells=4, area=-1.0)
    with pytest.raises(ParameterError, match="nucleus.centre"):
        monolayer(n_cells=2, area=2 * 4926.0, params={"nucleus.centre": [0.0, 0.0]})


def test_a_cell_too_small_for_its_network_is_named():
    # plain random seeds leave tiny cells: the error names the cell and the remedy
    with pytest.raises(GeometryError, match=r"cell \d+ of the monolayer.*lloyd_iterations"):
        monolayer(n_cells=40, area=40 * 4926.0, seed=0, lloyd_iterations=0)


# --- relaxing monolayers --------------------------------------------------


@pytest.fixture(scope="module")
def small():
    return monolayer(n_cells=3, area=3 * 4926.0, seed=5)


@pytest.mark.parametrize("area_strain", [0.0, 0.1])
def test_relax_monolayer_balances_forces(small, area_strain):
    res = cellase.relax(small, area_strain=area_strain, fmax=1e-6)
    assert res.converged and res.engine == "newton"
    assert res.residual < 1e-6
    # bond forces cancel pairwise: the held nodes' forces balance the free residual
    free = np.setdiff1d(np.arange(len(small)), res.fa_indices)
    f_free = res.atoms.get_forces(apply_constraint=False)[free, :2].sum(axis=0)
    assert np.allclose(res.fa_forces.sum(axis=0), -f_free, rtol=0, atol=1e-12)
    assert np.abs(f_free).max() <= np.sqrt(len(free)) * res.residual
    # the FAs are held at the equibiaxial stretch of their reference position
    fa = res.fa_indices
    stretch = np.sqrt(1.0 + area_strain)
    assert np.allclose(res.atoms.positions[fa], stretch * small.arrays["reference"][fa])


def test_fixed_edge_holds_the_domain_boundary(small):
    res = cellase.relax(small, area_strain=0.1, fixed_edge=True, fmax=1e-6)
    edge = res.edge_indices
    assert len(edge) > 0 and res.converged
    assert np.allclose(res.atoms.positions[edge], np.sqrt(1.1) * small.arrays["reference"][edge])
    total = res.fa_forces.sum(axis=0) + res.edge_forces.sum(axis=0)
    held = np.r_[res.fa_indices, edge]
    free = np.setdiff1d(np.arange(len(small)), held)
    f_free = res.atoms.get_forces(apply_constraint=False)[free, :2].sum(axis=0)
    assert np.allclose(total, -f_free, rtol=0, atol=1e-12)
    assert np.abs(total).max() <= np.sqrt(len(free)) * res.residual
    free = cellase.relax(small, area_strain=0.1, fmax=1e-6)
    assert res.energy != pytest.approx(free.energy, rel=1e-6)
    with pytest.raises(TopologyError, match="domain_edge"):
        cellase.relax(cellase.build.endothelial_cell(seed=1), fixed_edge=True)


def test_local_refinement_reaches_the_same_minimum(small):
    from cellase.calculators import NetworkCalculator
    from cellase.optimize import Newton
    from cellase.relaxation import prepare

    out = {}
    for localize in (False, True):
        w = prepare(small, 0.0)
        w.calc = NetworkCalculator(activated=True)
        opt = Newton(w, norm="l2", localize=localize)
        assert opt.run(fmax=1e-8, steps=2000)
        out[localize] = (w.positions.copy(), w.get_potential_energy(), opt)
    assert out[True][2].n_local_steps > 0 and out[False][2].n_local_steps == 0
    assert out[True][1] == pytest.approx(out[False][1], rel=1e-12)
    # slack patches make the minimum degenerate: a node whose every bond is slack moves
    # at no cost, so such nodes may differ (by < 0.1 µm; ~1 % of them here); every
    # other node must coincide
    diff = np.linalg.norm(out[True][0] - out[False][0], axis=1)
    moved = diff > 1e-6
    assert diff.max() < 0.1 and moved.mean() < 0.05
    bonds = NetworkCalculator().bonds(small)
    for positions in (out[True][0], out[False][0]):
        w = prepare(small, 0.0)
        w.positions = positions
        w.calc = NetworkCalculator(activated=True)
        t = np.abs(w.calc.get_bond_tensions(w))
        largest = np.zeros(len(w))
        np.maximum.at(largest, bonds.i, t)
        np.maximum.at(largest, bonds.j, t)
        assert largest[moved].max(initial=0.0) < 1e-6  # floppy: all their bonds slack


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_relax_writes_a_trajectory_mdanalysis_reads(small, tmp_path):
    pytest.importorskip("MDAnalysis")
    res = cellase.relax(small, area_strain=0.1, trajectory=tmp_path / "run", trajectory_interval=3)
    u = io.read_trajectory(tmp_path / "run")
    assert len(u.atoms) == len(small)
    # frames: step 0, every 3rd step, and the minimum
    assert len(u.trajectory) == len(set(range(0, res.n_iter + 1, 3)) | {res.n_iter})
    u.trajectory[0]
    start = np.sqrt(1.1) * small.arrays["reference"]
    assert np.allclose(u.atoms.positions, start.astype(np.float32), atol=1e-4)
    u.trajectory[-1]
    assert np.allclose(u.atoms.positions, res.atoms.positions.astype(np.float32), atol=1e-4)
    b = get_bonds(small)
    junction_type = [t for t, c in io.bond_type_names().items() if c == "junction"]
    n_junction = sum(str(bond.type) in junction_type for bond in u.bonds)
    assert n_junction == int(_class(b, "junction").sum())


def test_monolayer_parameters_complete_a_single_cell_set():
    single = load_params({"fibres.cortex.K_t": 30.0})
    full = load_params(single, base="monolayer")
    assert full["fibres.cortex.K_t"] == 30.0
    assert full["monolayer.n_cells"] == 203
    assert full.fibre("junction") == load_params(base="monolayer").fibre("junction")
    with pytest.raises(ParameterError, match="no parameters"):
        single.fibre("junction")
    with pytest.raises(ParameterError, match="no shipped input named 'nope'"):
        load_params(base="nope")
