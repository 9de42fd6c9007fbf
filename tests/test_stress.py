"""Network stresses (cellase.stress): bond and junction tensions, cell stresses, HDF5, figures."""

from __future__ import annotations

import h5py
import matplotlib
import numpy as np
import pytest
from ase import Atoms
from ase.constraints import FixAtoms

import cellase
from cellase import io, topology
from cellase.build import monolayer
from cellase.build.geometry import polygon_area
from cellase.errors import FileFormatError, GeometryError, ParameterError, TopologyError
from cellase.materials import node_kind_code
from cellase.stress import (
    CellStresses,
    NetworkStresses,
    bond_tensions,
    cell_stresses,
    junction_tensions,
    membrane_polygons,
    network_stresses,
    principal_stresses,
    read_stresses,
    write_stresses,
)

matplotlib.use("Agg")

K = 10.0  # nN
EPS = 0.1


def _ring(points, stretch=1.0 + EPS, k=K):
    """A closed ring of membrane bonds through *points*, each stretched by *stretch*."""
    p = np.asarray(points, dtype=float)
    n = len(p)
    atoms = Atoms(positions=np.c_[p, np.zeros(n)])
    i = np.arange(n)
    j = np.roll(i, -1)
    r = np.linalg.norm(p[j] - p[i], axis=1)
    topology.set_bonds(atoms, i, j, "membrane", r0=r / stretch, k_t=k, k_c=k / 10)
    atoms.arrays["node_kind"][:] = node_kind_code("membrane")
    atoms.arrays["fa"][:] = True
    return atoms


def _square_lattice(n, m, spacing=1.0, angle=0.0):
    """n × m nodes, nearest-neighbour bonds all stretched by ε (T = K ε); edge nodes held."""
    jj, ii = np.meshgrid(np.arange(n), np.arange(m))
    p = np.stack([jj.ravel(), ii.ravel()], axis=1) * spacing
    idx = (ii * n + jj).ravel()
    bi = np.r_[idx[(jj < n - 1).ravel()], idx[(ii < m - 1).ravel()]]
    bj = np.r_[bi[: (n - 1) * m] + 1, bi[(n - 1) * m :] + n]
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    p = p @ rot.T
    atoms = Atoms(positions=np.c_[p, np.zeros(len(p))])
    topology.set_bonds(atoms, bi, bj, "cortex", r0=spacing / (1 + EPS), k_t=K, k_c=K / 10)
    edge = ((jj == 0) | (jj == n - 1) | (ii == 0) | (ii == m - 1)).ravel()
    atoms.arrays["fa"][:] = edge
    outline = np.array([[0, 0], [n - 1, 0], [n - 1, m - 1], [0, m - 1]]) * spacing @ rot.T
    return atoms, outline, rot


# -- analytic cases -------------------------------------------------------------------


def test_bond_tensions_follow_the_law():
    atoms = _ring([[0, 0], [2, 0], [2, 2], [0, 2]])
    assert np.allclose(bond_tensions(atoms), K * EPS, rtol=1e-12)
    atoms.info["cellase_convention"] = "printed"  # T = K ε / r_a
    r_a = 2 / (1 + EPS)
    assert np.allclose(bond_tensions(atoms), K * EPS / r_a, rtol=1e-12)
    assert np.allclose(bond_tensions(atoms, convention="force-strain"), K * EPS)
    # not activated: r_a = r0 (activation is 1 here, so the same)
    assert np.allclose(bond_tensions(atoms, activated=False, convention="force-strain"), K * EPS)


def test_square_of_bonds_under_corner_loads():
    side = 2.0
    atoms = _ring([[0, 0], [side, 0], [side, side], [0, side]])
    cs = cell_stresses(atoms)
    t = K * EPS
    # σ = (1/L²) Σ T L r̂⊗r̂ = 2 T / L I, both forms, and the corner loads balance
    assert np.allclose(cs.stress[0], 2 * t / side * np.eye(2), rtol=1e-12)
    assert np.allclose(cs.boundary_stress[0], cs.stress[0], rtol=1e-12)
    assert np.allclose(cs.net_force, 0, atol=1e-12) and abs(cs.torque[0]) < 1e-12
    assert cs.area[0] == pytest.approx(side**2) and np.allclose(cs.centroid[0], side / 2)
    assert cs.mean_stress[0] == pytest.approx(2 * t / side) and cs.max_shear[0] == pytest.approx(0)


def test_equilateral_triangle_with_given_loads():
    side = 3.0
    pts = side * np.array([[0, 0], [1, 0], [0.5, np.sqrt(3) / 2]])
    atoms = _ring(pts)
    t = K * EPS
    # the external load at each corner: T √3 outwards along the bisector (from the centroid)
    c = pts.mean(axis=0)
    out = (pts - c) / np.linalg.norm(pts - c, axis=1)[:, None]
    loads = np.sqrt(3) * t * out
    # as fa_forces: the force the network exerts on the node is minus the load
    cs = cell_stresses(atoms, fa_indices=np.arange(3), fa_forces=-loads)
    expected = 2 * np.sqrt(3) * t / side * np.eye(2)  # (3/2) T L / (√3 L² / 4)
    assert np.allclose(cs.stress[0], expected, rtol=1e-12)
    assert np.allclose(cs.boundary_stress[0], expected, rtol=1e-12)
    # the default reactions (minus the bond forces at the held nodes) are the same loads
    assert np.allclose(cell_stresses(atoms).boundary_stress, cs.boundary_stress, rtol=1e-12)


@pytest.mark.parametrize("angle", [0.0, 0.4])
def test_uniformly_stretched_lattice(angle):
    n, m, a = 9, 6, 1.5
    atoms, outline, rot = _square_lattice(n, m, a, angle)
    cs = cell_stresses(atoms, polygons=[outline])
    t = K * EPS
    # horizontal bonds: (n-1) m of them, each T a x̂x̂, over (n-1)(m-1) a²; vertical alike
    expected = np.diag([t * m / ((m - 1) * a), t * n / ((n - 1) * a)])
    assert np.allclose(cs.stress[0], rot @ expected @ rot.T, rtol=1e-12, atol=1e-14)
    assert np.allclose(cs.boundary_stress[0], cs.stress[0], rtol=1e-10, atol=1e-12)
    # σ is the stress known from the bond stiffness: K ε / a per direction (+ the edge row)
    assert cs.principal[0, 1] == pytest.approx(K * EPS / a * n / (n - 1), rel=1e-12)


def test_principal_stresses_and_angles():
    th = 0.3
    r = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    s = r @ np.diag([3.0, -1.0]) @ r.T
    v, a = principal_stresses(s[None])
    assert np.allclose(v, [[3.0, -1.0]]) and a[0] == pytest.approx(th)
    v, a = principal_stresses(np.diag([1.0, 1.0])[None])
    assert np.allclose(v, 1.0)
    with pytest.raises(ParameterError, match="2, 2"):
        principal_stresses(np.zeros((3, 3)))


# -- relaxed monolayers ---------------------------------------------------------------


@pytest.fixture(scope="module")
def small():
    return monolayer(n_cells=3, area=3 * 4926.0, seed=5)


@pytest.fixture(scope="module")
def relaxed(small):
    return {eps: cellase.relax(small, area_strain=eps, fmax=1e-7) for eps in (0.0, 0.1)}


@pytest.mark.parametrize("eps", [0.0, 0.1])
@pytest.mark.parametrize("rule", ["boundary", "split"])
def test_both_forms_agree_on_a_relaxed_monolayer(relaxed, eps, rule):
    res = relaxed[eps]
    cs = cell_stresses(
        res.atoms, fa_indices=res.fa_indices, fa_forces=res.fa_forces, junctions=rule
    )
    scale = np.abs(cs.stress).max()
    # force and moment balance of every cell: FA reactions and junction forces
    assert np.abs(cs.net_force).max() < 1e-5
    assert np.abs(cs.torque).max() < 1e-8 * (scale * cs.area).max()
    # the junction forces are consistent with the cell stresses: both forms agree
    assert cs.mismatch.max() < 1e-6 * scale
    # symmetric in equilibrium (the bond form by construction, the boundary form by balance)
    assert np.allclose(cs.stress, cs.stress.transpose(0, 2, 1), rtol=0, atol=1e-15 * scale)
    bs = cs.boundary_stress
    assert np.abs(bs - bs.transpose(0, 2, 1)).max() < 1e-6 * scale
    # the default support forces (reactions at the FA nodes) give the same
    assert np.allclose(cell_stresses(res.atoms, junctions=rule).boundary_stress, bs, atol=1e-9)


def test_split_rule_adds_up_to_the_monolayer_virial(relaxed):
    res = relaxed[0.1]
    split = cell_stresses(res.atoms, junctions="split")
    bound = cell_stresses(res.atoms)
    b = topology.get_bonds(res.atoms)
    d = res.atoms.positions[b.j, :2] - res.atoms.positions[b.i, :2]
    t = bond_tensions(res.atoms)
    total = np.einsum("b,bi,bj->ij", t / np.linalg.norm(d, axis=1), d, d)
    assert np.allclose((split.stress * split.area[:, None, None]).sum(0), total, rtol=1e-12)
    # = minus the first moment of the FA forces (free domain edge)
    x = res.atoms.positions[res.fa_indices, :2]
    moment = -(x[:, :, None] * res.fa_forces[:, None, :]).sum(0)
    assert np.allclose(total, moment, rtol=1e-8)
    # the rules differ by half the junction virials
    jt = junction_tensions(res.atoms)
    full = (jt.tension * jt.length).sum()  # half of each to each of its two cells
    diff = ((split.stress - bound.stress) * split.area[:, None, None]).sum(0)
    assert np.trace(diff) == pytest.approx(full, rel=1e-12)


def test_a_stretched_monolayer_is_tensile(relaxed):
    s0 = network_stresses(relaxed[0.0])
    s1 = network_stresses(relaxed[0.1])
    # contractile cells on a rigid substrate pull: tension at 0 %, more at 10 % stretch
    assert (s0.cells.mean_stress > 0).all()
    assert (s1.cells.mean_stress > s0.cells.mean_stress).all()
    assert (s1.cells.principal[:, 1] > 0).all()  # both principal stresses tensile
    assert s1.junctions.tension.mean() > s0.junctions.tension.mean() > 0
    assert s1.info["area_strain"] == 0.1 and s1.info["engine"] == "newton"


def test_junction_tensions(relaxed, small):
    res = relaxed[0.0]
    jt = junction_tensions(res.atoms)
    b = topology.get_bonds(res.atoms)
    t = bond_tensions(res.atoms)
    assert len(jt) == small.info["cellase_monolayer"]["n_junctions"]
    assert np.array_equal(jt.tension, t[jt.bonds])
    assert (jt.cells[:, 0] != jt.cells[:, 1]).all()
    assert np.array_equal(b.i[jt.bonds], jt.i) and np.array_equal(b.j[jt.bonds], jt.j)
    pairs = sorted(jt.per_pair())
    assert [list(p) for p in pairs] == small.info["cellase_monolayer"]["neighbours"]
    assert sum(jt.per_pair().values()) == pytest.approx(jt.tension.sum())
    assert "junctions between 3 cell pairs" in repr(jt)
    # a single cell has none
    assert len(junction_tensions(cellase.build.endothelial_cell(seed=1))) == 0


def test_areas_are_the_current_membrane_polygons(relaxed, small):
    res = relaxed[0.1]
    polys = membrane_polygons(res.atoms)
    ref = [polygon_area(np.asarray(p)) for p in small.info["cellase_membranes"]]
    cs = cell_stresses(res.atoms)
    assert np.allclose(cs.area, [polygon_area(p) for p in polys])
    assert all(polygon_area(p) > 0 for p in polys)  # CCW
    # the current rings of the unrelaxed network are the built polygons
    assert np.allclose([polygon_area(p) for p in membrane_polygons(small)], ref, rtol=1e-9)
    # given outlines are used as given (orientation fixed)
    alt = cell_stresses(res.atoms, polygons=[p[::-1] for p in polys])
    assert np.allclose(alt.stress, cs.stress)


def test_single_cell_stresses():
    res = cellase.relax(cellase.build.endothelial_cell(seed=1), fmax=1e-7)
    ns = network_stresses(res)
    assert len(ns.cells) == 1 and len(ns.junctions) == 0
    cs = ns.cells
    assert cs.mismatch[0] < 1e-6 * np.abs(cs.stress).max()
    assert cs.mean_stress[0] > 0
    assert "1 cells" in repr(cs) and "NetworkStresses(" in repr(ns)


# -- HDF5 -----------------------------------------------------------------------------


def test_hdf5_round_trip(relaxed, tmp_path):
    res = relaxed[0.1]
    ns = network_stresses(res, junctions="split")
    p = tmp_path / "s.h5"
    write_stresses(p, ns, res.atoms)
    back = read_stresses(p)
    assert isinstance(back, NetworkStresses) and isinstance(back.cells, CellStresses)
    assert np.array_equal(back.bond_tension, ns.bond_tension)
    for name in ("cell_ids", "area", "centroid", "stress", "boundary_stress", "torque"):
        assert np.array_equal(getattr(back.cells, name), getattr(ns.cells, name))
    for name in ("bonds", "i", "j", "cells", "tension", "length", "midpoint"):
        assert np.array_equal(getattr(back.junctions, name), getattr(ns.junctions, name))
    assert all(
        np.array_equal(a, b) for a, b in zip(back.cells.polygons, ns.cells.polygons, strict=True)
    )
    assert back.cells.junction_rule == "split" and back.info == ns.info
    with h5py.File(p, "r") as f:  # the network beside them
        assert np.array_equal(io.read_group(f["network"]).positions, res.atoms.positions)
    # into a group of another file, beside what is there
    with h5py.File(tmp_path / "store.h5", "w") as f:
        g = f.create_group("case/0")
        write_stresses(g, ns, res.atoms)
        assert np.array_equal(read_stresses(g).cells.stress, ns.cells.stress)
        assert len(io.read_group(g["network"])) == len(res.atoms)
        with pytest.raises(ValueError, match="already has"):
            write_stresses(g, ns)
    with pytest.raises(FileExistsError):
        write_stresses(p, ns, overwrite=False)


def test_hdf5_refuses_damaged_and_foreign_files(relaxed, tmp_path):
    ns = network_stresses(relaxed[0.0])
    p = tmp_path / "s.h5"
    write_stresses(p, ns)
    with h5py.File(p, "a") as f:
        f["stresses/cells/stress"][0, 0, 0] += 1.0
    with pytest.raises(FileFormatError, match="damaged"):
        read_stresses(p)
    io.write(tmp_path / "net.h5", relaxed[0.0].atoms)
    with pytest.raises(FileFormatError, match="no 'stresses'"):
        read_stresses(tmp_path / "net.h5")
    (tmp_path / "x.h5").write_text("not hdf5")
    with pytest.raises(FileFormatError, match="not an HDF5"):
        read_stresses(tmp_path / "x.h5")
    with pytest.raises(FileNotFoundError):
        read_stresses(tmp_path / "none.h5")
    with pytest.raises(ParameterError, match="NetworkStresses"):
        write_stresses(tmp_path / "y.h5", ns.cells)


# -- bad input ------------------------------------------------------------------------


def test_bad_inputs_are_refused(relaxed):
    res = relaxed[0.0]
    atoms = res.atoms
    with pytest.raises(ParameterError, match="junction rule"):
        cell_stresses(atoms, junctions="half")
    with pytest.raises(ParameterError, match="fa_forces has shape"):
        cell_stresses(atoms, fa_indices=res.fa_indices, fa_forces=res.fa_forces[:-1])
    with pytest.raises(ParameterError, match="needs fa_forces"):
        cell_stresses(atoms, fa_indices=res.fa_indices)
    with pytest.raises(ParameterError, match="out of range"):
        cell_stresses(atoms, fa_indices=[len(atoms)], fa_forces=[[0.0, 0.0]])
    with pytest.raises(ParameterError, match="integer"):
        cell_stresses(atoms, fa_indices=[0.5], fa_forces=[[0.0, 0.0]])
    with pytest.raises(ParameterError, match="tensions has shape"):
        cell_stresses(atoms, tensions=np.zeros(3))
    with pytest.raises(ParameterError, match="finite"):
        junction_tensions(atoms, tensions=np.full(len(topology.get_bonds(atoms)), np.nan))
    with pytest.raises(ParameterError, match="polygons has 1"):
        cell_stresses(atoms, polygons=[[[0, 0], [1, 0], [0, 1]]])
    with pytest.raises(ParameterError, match=r"polygons\[0\] has shape"):
        cell_stresses(atoms, polygons=[[[0, 0], [1, 0]]] * 3)
    with pytest.raises(GeometryError, match="zero area"):
        cell_stresses(atoms, polygons=[[[0, 0], [1, 0], [2, 0]]] * 3)
    with pytest.raises(ParameterError, match="RelaxResult or ase.Atoms"):
        network_stresses("cell.h5")
    with pytest.raises(TopologyError, match="no cellase bond topology"):
        bond_tensions(Atoms("H2", positions=[[0, 0, 0], [1, 0, 0]]))
    bad = atoms.copy()
    bad.positions[3, 0] = np.nan
    with pytest.raises(GeometryError, match="non-finite"):
        cell_stresses(bad)
    with pytest.raises(ParameterError, match="not known"):
        bond_tensions(atoms, convention="virial")


def test_degenerate_networks_are_refused():
    atoms = _ring([[0, 0], [2, 0], [2, 2], [0, 2]])
    flat = atoms.copy()
    flat.positions[1] = flat.positions[0]
    with pytest.raises(TopologyError, match="zero length"):
        cell_stresses(flat)
    lattice, outline, _ = _square_lattice(3, 3)
    with pytest.raises(TopologyError, match="no membrane ring"):
        cell_stresses(lattice)
    assert cell_stresses(lattice, polygons=[outline]).stress.shape == (1, 2, 2)
    # a membrane node with three membrane bonds is not a ring
    three = _ring([[0, 0], [2, 0], [2, 2], [0, 2]])
    b = topology.get_bonds(three)
    topology.set_bonds(
        three, np.r_[b.i, 0], np.r_[b.j, 2], "membrane", r0=np.r_[b.r0, 2.0], k_t=1.0
    )
    with pytest.raises(TopologyError, match="exactly 2"):
        cell_stresses(three)
    # two rings in one cell
    two = _ring([[0, 0], [1, 0], [0, 1], [5, 5], [6, 5], [5, 6]])
    topology.set_bonds(two, [0, 1, 2, 3, 4, 5], [1, 2, 0, 4, 5, 3], "membrane", k_t=1.0)
    with pytest.raises(TopologyError, match="more than one ring"):
        cell_stresses(two)
    # a node held by a constraint (not an FA) carries its reaction too
    held = _ring([[0, 0], [2, 0], [2, 2], [0, 2]])
    held.arrays["fa"][:] = [True, True, True, False]
    held.set_constraint(FixAtoms(indices=[3]))
    assert cell_stresses(held).mismatch[0] < 1e-12


def test_cross_cell_bond_must_be_a_junction(small):
    bad = small.copy()
    b = topology.get_bonds(bad)
    cls = np.asarray(topology.get_topology(bad).fibre_class).copy()
    j = int(np.flatnonzero(b.fibre_class == 6)[0])  # a junction bond
    cls[b.rows[j]] = 0  # relabelled cortex
    topology.set_bonds(
        bad, b.i, b.j, cls[b.rows], r0=b.r0, activation=b.activation, k_t=b.k_t, k_c=b.k_c
    )
    with pytest.raises(TopologyError, match="is not a junction"):
        cell_stresses(bad)


# -- figures --------------------------------------------------------------------------


def test_figures(relaxed, tmp_path):
    import matplotlib.pyplot as plt

    from cellase.plot import (
        plot_cell_stress_map,
        plot_junction_tension_map,
        plot_stress_histograms,
        save_figure,
    )

    ns = {eps: network_stresses(r) for eps, r in relaxed.items()}
    ax = plot_cell_stress_map(ns[0.1].cells)
    gids = [c.get_gid() for c in ax.collections]
    assert "cellase:cells" in gids and "cellase:principal" in gids
    cells = next(c for c in ax.collections if c.get_gid() == "cellase:cells")
    assert np.allclose(cells.get_array(), ns[0.1].cells.mean_stress)
    assert save_figure(ax, tmp_path / "cells.png").stat().st_size > 0
    ax = plot_junction_tension_map(
        relaxed[0.1].atoms, ns[0.1].junctions, outlines=ns[0.1].cells.polygons
    )
    lines = next(c for c in ax.collections if c.get_gid() == "cellase:junctions")
    assert len(lines.get_segments()) == len(ns[0.1].junctions)
    fig = plot_stress_histograms({"0 %": ns[0.0], "10 %": ns[0.1]})
    assert len(fig.axes) == 2 and "10 %" in fig.axes[0].get_legend().get_texts()[1].get_text()
    with pytest.raises(ParameterError, match="stress has shape"):
        plot_cell_stress_map(ns[0.1].cells, stress=np.zeros((1, 2, 2)))
    plt.close("all")
