"""The data model: bond topology that travels with ase.Atoms."""

import numpy as np
import pytest
from ase import Atoms

from cellase import topology
from cellase.errors import TopologyError
from cellase.materials import FIBRE_CLASSES


def ring(n=8):
    ang = 2 * np.pi * np.arange(n) / n
    atoms = Atoms(positions=np.c_[np.cos(ang), np.sin(ang), np.zeros(n)])
    i = np.arange(n)
    topology.set_bonds(
        atoms,
        i,
        (i + 1) % n,
        ["cortex", "membrane"] * (n // 2),
        activation=np.linspace(0.9, 1.0, n),
        k_t=np.arange(1.0, n + 1),
        k_c=0.1 * np.arange(1.0, n + 1),
    )
    return atoms


def pairs(atoms):
    """Bonds as sets of node-id pairs with their stiffness (index-independent)."""
    b = topology.get_bonds(atoms)
    ids = atoms.arrays["node_id"]
    ends = zip(b.i, b.j, b.k_t, strict=True)
    return {(frozenset((int(ids[i]), int(ids[j]))), float(k)) for i, j, k in ends}


def test_copy_keeps_bonds_and_values():
    atoms = ring()
    c = atoms.copy()
    assert pairs(c) == pairs(atoms)
    b0, b1 = topology.get_bonds(atoms), topology.get_bonds(c)
    for name in ("i", "j", "fibre_class", "r0", "activation", "k_t", "k_c", "fibre_id"):
        np.testing.assert_array_equal(getattr(b0, name), getattr(b1, name))
    np.testing.assert_allclose(b0.r0, 2 * np.sin(np.pi / 8))


def test_delete_drops_bonds_of_deleted_nodes_and_reindexes():
    atoms = ring()
    del atoms[[0, 3]]
    b = topology.get_bonds(atoms)
    assert len(b) == 4  # ring bonds 7-0, 0-1, 2-3, 3-4 lost
    ids = atoms.arrays["node_id"]
    kept = {frozenset((int(ids[i]), int(ids[j]))) for i, j in zip(b.i, b.j, strict=True)}
    assert kept == {frozenset(p) for p in [(1, 2), (4, 5), (5, 6), (6, 7)]}
    assert b.i.max() < len(atoms) and b.j.max() < len(atoms)


def test_reordering_and_slicing():
    atoms = ring()
    perm = np.random.default_rng(0).permutation(len(atoms))
    shuffled = atoms[perm]
    assert pairs(shuffled) == pairs(atoms)
    # lengths are the same bond by bond: indices follow the permutation
    b = topology.get_bonds(shuffled)
    np.testing.assert_allclose(b.lengths(shuffled.positions), b.r0)
    half = atoms[:4]
    assert len(topology.get_bonds(half)) == 3


def test_topology_is_immutable_and_shared_safely():
    atoms = ring()
    part = atoms[:5]
    topo = topology.get_topology(atoms)
    with pytest.raises(ValueError):
        topo.k_t[0] = 99.0
    b = topology.get_bonds(part)
    topology.update_bonds(part, k_t=2 * b.k_t)
    # the slice got a new table; the original is untouched
    assert topology.get_topology(atoms) is topo
    np.testing.assert_array_equal(topology.get_bonds(atoms).k_t, np.arange(1.0, 9.0))
    np.testing.assert_array_equal(topology.get_bonds(part).k_t, 2 * b.k_t)


def test_update_bonds_after_deletion_keeps_dangling_rows():
    atoms = ring()
    del atoms[0]
    b = topology.get_bonds(atoms)
    topology.update_bonds(atoms, activation=0.5)
    topo = topology.get_topology(atoms)
    assert np.all(topo.activation[b.rows] == 0.5)
    assert np.count_nonzero(topo.activation != 0.5) == 2  # the two bonds of node 0


def test_summary_counts_fibres_not_bonds():
    atoms = Atoms(positions=[[0, 0, 0], [1, 0, 0], [2, 0, 0], [1, 1, 0]])
    topology.set_bonds(
        atoms,
        [0, 1, 1],
        [1, 2, 3],
        ["perinuclear_sf", "perinuclear_sf", "cortex"],
        fibre_id=[5, 5, 6],
        k_t=1.0,
        k_c=0.1,
    )
    atoms.arrays["fa"][[0, 2]] = True
    s = topology.summary(atoms)
    assert s["fibres"]["perinuclear_sf"] == 1 and s["bonds"]["perinuclear_sf"] == 2
    assert s["n_nodes"] == 4 and s["n_fa"] == 2 and s["n_bonds"] == 3
    assert set(s["fibres"]) == set(FIBRE_CLASSES) - {"junction"}
    assert "perinuclear_sf=2" in repr(topology.get_topology(atoms))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"i": [0], "j": [0]}, "itself"),
        ({"i": [0], "j": [5]}, "out of range"),
        ({"i": [0, 1], "j": [1]}, "entries"),
        ({"r0": [0.0]}, "r0"),
        ({"activation": [-1.0]}, "activation"),
        ({"k_t": [float("nan")]}, "k_t"),
        ({"k_c": [-0.1]}, "k_c"),
        ({"fibre_class": "stress_fibre"}, "unknown fibre class"),
    ],
)
def test_set_bonds_rejects_bad_input(kwargs, match):
    atoms = Atoms(positions=[[0, 0, 0], [1, 0, 0]])
    args = {
        "i": [0],
        "j": [1],
        "fibre_class": "cortex",
        "r0": [1.0],
        "activation": [1.0],
        "k_t": [1.0],
        "k_c": [0.1],
        **kwargs,
    }
    with pytest.raises((TopologyError, ValueError), match=match):
        topology.set_bonds(atoms, **args)


def test_missing_topology_is_a_clear_error():
    with pytest.raises(TopologyError, match="no cellase bond topology"):
        topology.get_bonds(Atoms(positions=[[0, 0, 0]]))
    with pytest.raises(TopologyError, match="cannot update"):
        topology.update_bonds(ring(), colour=1)
