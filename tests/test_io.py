"""Tests of cellase.io: the HDF5 network file and LAMMPS data files."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest
from ase import Atoms
from ase.constraints import FixAtoms, FixCartesian, FixConstraint

from cellase import io
from cellase.errors import GeometryError, ParameterError, TopologyError
from cellase.io.hdf5 import h5name
from cellase.materials import FIBRE_CLASSES, NODE_KINDS
from cellase.topology import TOPOLOGY_KEY, get_bonds, get_topology, set_bonds


def make_network(seed: int = 0, n: int = 60, m: int = 150) -> Atoms:
    """A random network with every kind of stored data."""
    rng = np.random.default_rng(seed)
    pos = np.zeros((n, 3))
    pos[:, :2] = rng.uniform(-30.0, 30.0, (n, 2))
    atoms = Atoms(positions=pos, cell=[100.0, 80.0, 1.0], pbc=[False, False, True])
    # non-trivial node ids: unique, unordered, with gaps
    atoms.new_array("node_id", rng.permutation(np.arange(n, dtype=np.int64) * 7 + 3))
    pairs = set()
    while len(pairs) < m:  # unique undirected pairs (MDAnalysis merges duplicates)
        i, j = rng.integers(0, n, 2)
        if i != j and (j, i) not in pairs:
            pairs.add((int(i), int(j)))
    i, j = np.array(sorted(pairs)).T
    set_bonds(
        atoms,
        i,
        j,
        fibre_class=rng.integers(0, len(FIBRE_CLASSES), m),
        r0=rng.uniform(0.5, 3.0, m),
        activation=rng.uniform(0.8, 1.0, m),
        k_t=rng.uniform(10.0, 100.0, m),
        k_c=rng.uniform(0.0, 10.0, m),
        fibre_id=rng.integers(0, m // 2, m),
    )
    atoms.arrays["node_kind"][:] = rng.integers(0, len(NODE_KINDS), n)
    atoms.arrays["fa"][:] = rng.random(n) < 0.25
    atoms.arrays["cell_id"][:] = rng.integers(0, 3, n)
    atoms.arrays["reference"][:] = pos + rng.normal(0.0, 0.1, (n, 3)) * [1.0, 1.0, 0.0]
    # arbitrary other arrays
    atoms.new_array("stress", rng.normal(size=(n, 2, 2)).astype(np.float32))
    atoms.new_array("flags", rng.random((n, 3)) < 0.5)
    atoms.new_array("level", rng.integers(0, 255, n).astype(np.uint8))
    atoms.new_array("small", rng.integers(-100, 100, n).astype(np.int16))
    atoms.new_array("phase", rng.normal(size=n) + 1j * rng.normal(size=n))
    atoms.new_array("label", np.array([f"n{k}é" for k in range(n)]))
    atoms.new_array("tag_bytes", np.array([b"ab", b"c"] * (n // 2) + [b"x"] * (n % 2)))
    atoms.new_array("per/node", rng.normal(size=n))
    atoms.set_momenta(rng.normal(size=(n, 3)))
    atoms.info.update(
        {
            "cellase_convention": "reference",
            "cellase_nucleus": {"centre": [1.5, -2.25], "semi_axes": [8.0, 5.0], "angle": 0.3},
            "cellase_membrane": [[float(x), float(y)] for x, y in rng.normal(size=(8, 2))],
            "seed": seed,
            "energy_nNum": 1.0 / 3.0,
            "flag": True,
            "nothing": None,
            "nested": {"a": [1, 2, {"b": "c"}], "empty": {}, "np_float": np.float64(0.1)},
            "field": rng.normal(size=(4, 5)),
            "int_field": np.arange(6, dtype=np.int32).reshape(2, 3),
            "scalar32": np.float32(2.5),
            "scalar_i": np.int64(-7),
            "weird/key.name%": "slash and percent",
            "grid/values%": np.arange(3.0),
            ".": np.ones(2),
        }
    )
    atoms.set_constraint(
        [FixAtoms(indices=np.flatnonzero(atoms.arrays["fa"])), FixCartesian([0, 1], [0, 0, 1])]
    )
    return atoms


def assert_same_array(a: np.ndarray, b: np.ndarray, what: str) -> None:
    assert type(a) is type(b), what
    assert a.dtype == b.dtype, f"{what}: {a.dtype} != {b.dtype}"
    assert a.shape == b.shape, what
    assert a.tobytes() == b.tobytes(), f"{what}: bits differ"


def assert_same_network(a: Atoms, b: Atoms) -> None:
    assert len(a) == len(b)
    assert list(a.arrays) == list(b.arrays)
    for name in a.arrays:
        assert_same_array(a.arrays[name], b.arrays[name], f"array {name!r}")
    assert_same_array(a.cell.array, b.cell.array, "cell")
    assert_same_array(a.pbc, b.pbc, "pbc")
    assert_same_array(a.get_celldisp(), b.get_celldisp(), "celldisp")
    assert list(a.info) == list(b.info)
    for key, v in a.info.items():
        w = b.info[key]
        if key == TOPOLOGY_KEY:
            ca, cb = v.columns(), w.columns()
            assert list(ca) == list(cb)
            for col in ca:
                assert_same_array(ca[col], cb[col], f"topology column {col!r}")
        elif isinstance(v, np.ndarray):
            assert_same_array(v, w, f"info {key!r}")
        elif isinstance(v, np.generic):
            assert type(w) is type(v) and w == v, key
        else:
            assert w == v, key
    assert [c.todict() for c in a.constraints] == [c.todict() for c in b.constraints]
    if TOPOLOGY_KEY in a.info:
        ba, bb = get_bonds(a), get_bonds(b)
        for f in ("i", "j", "fibre_class", "r0", "activation", "k_t", "k_c", "fibre_id", "rows"):
            assert_same_array(getattr(ba, f), getattr(bb, f), f"bonds.{f}")


# --------------------------------------------------------------------------
# HDF5 round trip
# --------------------------------------------------------------------------


@pytest.mark.parametrize("as_path", [False, True])
def test_round_trip_bit_for_bit(tmp_path, as_path):
    atoms = make_network(1)
    p = tmp_path / "net.h5"
    io.write(p if as_path else str(p), atoms)
    back = io.read(p if as_path else str(p))
    assert_same_network(atoms, back)
    # spot checks on real values
    assert back.info["cellase_nucleus"]["centre"] == [1.5, -2.25]
    assert back.info["energy_nNum"] == 1.0 / 3.0
    assert type(back.info["scalar32"]) is np.float32
    assert back.info["weird/key.name%"] == "slash and percent"
    assert isinstance(back.constraints[0], FixAtoms)
    assert np.array_equal(back.constraints[0].index, np.flatnonzero(atoms.arrays["fa"]))
    assert isinstance(back.constraints[1], FixCartesian)
    assert back.arrays["label"][3] == "n3é"
    # the topology is immutable again and the same type
    topo = get_topology(back)
    assert not topo.r0.flags.writeable


def test_round_trip_after_deleting_atoms_keeps_dangling_bonds(tmp_path):
    atoms = make_network(2)
    n_stored = len(get_topology(atoms))
    atoms.set_constraint(atoms.constraints[0])  # ASE deletes atoms only under FixAtoms
    del atoms[[0, 5, 6, 17, 40]]
    b = get_bonds(atoms)
    assert len(b) < n_stored  # some bonds now dangle
    assert len(get_topology(atoms)) == n_stored
    io.write(tmp_path / "cut.h5", atoms)
    back = io.read(tmp_path / "cut.h5")
    assert_same_network(atoms, back)
    assert len(get_topology(back)) == n_stored
    assert np.array_equal(get_bonds(back).rows, b.rows)


def test_round_trip_after_reordering_and_slicing(tmp_path):
    atoms = make_network(3)
    perm = np.random.default_rng(0).permutation(len(atoms))
    sub = atoms[perm][: len(atoms) // 2]
    io.write(tmp_path / "sub.h5", sub)
    assert_same_network(sub, io.read(tmp_path / "sub.h5"))


def test_round_trip_nan_inf_info(tmp_path):
    atoms = make_network(4, n=6, m=5)
    atoms.info["bad_numbers"] = [math.nan, math.inf, -math.inf]
    io.write(tmp_path / "nan.h5", atoms)
    v = io.read(tmp_path / "nan.h5").info["bad_numbers"]
    assert math.isnan(v[0]) and v[1] == math.inf and v[2] == -math.inf


def test_round_trip_plain_and_empty_atoms(tmp_path):
    plain = Atoms("H2O", positions=[[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    io.write(tmp_path / "plain.h5", plain)
    back = io.read(tmp_path / "plain.h5")
    assert_same_network(plain, back)
    assert back.get_chemical_symbols() == ["H", "H", "O"]
    assert TOPOLOGY_KEY not in back.info

    empty = Atoms()
    set_bonds(empty, [], [], "cortex")
    io.write(tmp_path / "empty.h5", empty)
    back = io.read(tmp_path / "empty.h5")
    assert_same_network(empty, back)
    assert len(back) == 0 and len(get_topology(back)) == 0


def test_file_layout(tmp_path):
    atoms = make_network(5, n=10, m=12)
    io.write(tmp_path / "net.h5", atoms)
    with h5py.File(tmp_path / "net.h5", "r") as f:
        assert f.attrs["cellase_format"] == 2 == io.FORMAT_VERSION
        assert len(f.attrs["cellase_sha256"]) == 64  # the checksum of the whole group
        assert f.attrs["n_atoms"] == 10
        assert json.loads(f.attrs["info_keys"]) == list(atoms.info)
        assert list(f["arrays"]) == [h5name(k) for k in atoms.arrays]
        assert f["arrays/node_id"].dtype == np.int64
        assert f["arrays/fa"].dtype == bool
        assert f["topology"].attrs["n_bonds"] == 12
        assert set(f["topology"]) == set(get_topology(atoms).columns())
        assert json.loads(f["info"].attrs["cellase_convention"]) == "reference"
        assert f["info/field"].shape == (4, 5)
        assert json.loads(f["info"].attrs["weird/key.name%"]) == "slash and percent"
        assert f["info/grid%2Fvalues%25"].attrs["kind"] == "array"
        assert f["info/scalar32"].attrs["kind"] == "scalar"
        assert f["arrays/per%2Fnode"].attrs["numpy_dtype"] == "<f8"
        assert f["constraints/0"].attrs["name"] == "FixAtoms"
        assert np.array_equal(f["constraints/0/indices"][()], np.flatnonzero(atoms.arrays["fa"]))


def test_several_networks_in_one_file(tmp_path):
    nets = [make_network(s, n=8, m=10) for s in range(3)]
    with h5py.File(tmp_path / "study.h5", "w") as f:
        for k, a in enumerate(nets):
            io.write_group(f.create_group(f"runs/{k}"), a)
        with pytest.raises(ValueError, match="not empty"):
            io.write_group(f["runs/0"], nets[0])
    with h5py.File(tmp_path / "study.h5", "r") as f:
        for k, a in enumerate(nets):
            assert_same_network(a, io.read_group(f[f"runs/{k}"]))


# --------------------------------------------------------------------------
# atomic writing
# --------------------------------------------------------------------------


def test_atomic_write_leaves_no_temp_file_and_overwrites(tmp_path):
    a1, a2 = make_network(6, n=10, m=9), make_network(7, n=12, m=11)
    p = tmp_path / "net.h5"
    io.write(p, a1)
    assert os.listdir(tmp_path) == ["net.h5"]
    io.write(p, a2)
    assert os.listdir(tmp_path) == ["net.h5"]
    assert_same_network(a2, io.read(p))
    with pytest.raises(FileExistsError, match="overwrite=True"):
        io.write(p, a1, overwrite=False)
    assert_same_network(a2, io.read(p))
    io.write(tmp_path / "new.h5", a1, overwrite=False)
    assert sorted(os.listdir(tmp_path)) == ["net.h5", "new.h5"]


@pytest.mark.parametrize("stage", ["written", "synced"])
def test_interrupted_write_keeps_old_file(tmp_path, monkeypatch, stage):
    old = make_network(8, n=10, m=9)
    p = tmp_path / "net.h5"
    io.write(p, old)

    if stage == "written":
        real_exit = h5py.File.__exit__

        def crash(self, *exc):
            real_exit(self, *exc)  # the temp file is fully written and closed ...
            raise KeyboardInterrupt  # ... and then the process is interrupted

        owner, name = h5py.File, "__exit__"
    else:

        def crash(src, dst):  # ... even once it is on disk, just before it replaces *p*
            raise KeyboardInterrupt

        owner, name = os, "replace"

    with monkeypatch.context() as m:
        m.setattr(owner, name, crash)
        with pytest.raises(KeyboardInterrupt):
            io.write(p, make_network(9))
    assert os.listdir(tmp_path) == ["net.h5"]
    assert_same_network(old, io.read(p))


def test_refused_value_writes_nothing(tmp_path):
    atoms = make_network(10, n=6, m=5)
    p = tmp_path / "net.h5"
    io.write(p, atoms)
    atoms.info["bad"] = {1, 2}
    with pytest.raises(TypeError, match=r"atoms.info\['bad'\]"):
        io.write(p, atoms)
    assert os.listdir(tmp_path) == ["net.h5"]
    del atoms.info["bad"]
    assert_same_network(atoms, io.read(p))


def test_write_into_missing_directory(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        io.write(tmp_path / "nope" / "net.h5", make_network(0, n=4, m=3))
    with pytest.raises(IsADirectoryError):
        io.write(tmp_path, make_network(0, n=4, m=3))


# --------------------------------------------------------------------------
# refused inputs
# --------------------------------------------------------------------------


class _Custom(FixConstraint):
    def adjust_positions(self, atoms, new):
        pass

    def get_removed_dof(self, atoms):
        return 0


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda a: a.info.__setitem__("obj", object()), r"info\['obj'\].*object"),
        (lambda a: a.info.__setitem__("tup", (1, 2)), r"info\['tup'\] is a tuple"),
        (lambda a: a.info.__setitem__("deep", {"x": [1, (2,)]}), r"info\['deep'\]\['x'\]\[1\]"),
        (lambda a: a.info.__setitem__("keys", {1: 2}), r"info\['keys'\].*non-str dict key"),
        (lambda a: a.info.__setitem__(3, "x"), "info key 3 is not a str"),
        (lambda a: a.info.__setitem__("c", 1 + 2j), r"info\['c'\]"),
        (lambda a: a.info.__setitem__("arr", [np.zeros(2)]), r"info\['arr'\]\[0\].*numpy array"),
        (lambda a: a.info.__setitem__("t2", get_topology(a)), "only under 'cellase_topology'"),
        (lambda a: a.info.__setitem__("objarr", np.array([None])), r"info\['objarr'\].*dtype"),
        (lambda a: a.new_array("objs", np.array([object()] * len(a))), r"arrays\['objs'\]"),
        (lambda a: a.set_constraint(_Custom()), r"constraint 0 \(_Custom\)"),
    ],
)
def test_unstorable_values_raise_type_error(tmp_path, mutate, match):
    atoms = make_network(11, n=6, m=5)
    mutate(atoms)
    with pytest.raises(TypeError, match=match):
        io.write(tmp_path / "x.h5", atoms)
    assert os.listdir(tmp_path) == []


def test_write_rejects_non_atoms(tmp_path):
    with pytest.raises(TypeError, match="expected an ase.Atoms"):
        io.write(tmp_path / "x.h5", [1, 2, 3])


def test_read_errors(tmp_path):
    missing = tmp_path / "missing.h5"
    with pytest.raises(FileNotFoundError, match="missing.h5"):
        io.read(missing)
    text = tmp_path / "text.h5"
    text.write_text("hello")
    with pytest.raises(io.FileFormatError, match="not an HDF5 file"):
        io.read(text)
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.arange(3)
    with pytest.raises(io.FileFormatError, match="no 'cellase_format'"):
        io.read(foreign)
    newer = tmp_path / "newer.h5"
    io.write(newer, make_network(12, n=4, m=3))
    with h5py.File(newer, "a") as f:
        f.attrs["cellase_format"] = np.int64(io.FORMAT_VERSION + 1)
    with pytest.raises(io.FileFormatError, match="newer"):
        io.read(newer)
    damaged = tmp_path / "damaged.h5"
    io.write(damaged, make_network(13, n=4, m=3))
    with h5py.File(damaged, "a") as f:
        del f["topology/r0"]
    with pytest.raises(io.FileFormatError, match="group /topology is damaged"):
        io.read(damaged)  # a member gone: the group's checksum no longer matches
    assert issubclass(io.FileFormatError, ValueError)


# --------------------------------------------------------------------------
# LAMMPS data
# --------------------------------------------------------------------------


def _sections(path: Path) -> tuple[list[str], dict[str, list[list[str]]]]:
    header, sections, current = [], {}, None
    for raw in path.read_text().splitlines()[1:]:
        line = raw.partition("#")[0].strip()
        if not line:
            continue
        if line in ("Masses", "Atoms", "Bonds"):
            current = sections.setdefault(line, [])
        elif current is None:
            header.append(line)
        else:
            current.append(line.split())
    return header, sections


def test_lammps_data_values_exact(tmp_path):
    atoms = make_network(20)
    atoms.set_constraint()
    del atoms[[1, 2, 30]]  # dangling bonds must not be written
    b = get_bonds(atoms)
    p = tmp_path / "cell.data"
    types = io.write_lammps_data(p, atoms, box_margin=2.5)
    header, sec = _sections(p)
    n, m = len(atoms), len(b)
    assert f"{n} atoms" in header and f"{m} bonds" in header
    assert "3 atom types" in header and f"{len(FIBRE_CLASSES)} bond types" in header
    pos = atoms.positions
    box = {line.split()[-1]: [float(v) for v in line.split()[:2]] for line in header[4:]}
    assert box["xhi"] == [pos[:, 0].min() - 2.5, pos[:, 0].max() + 2.5]
    assert box["yhi"] == [pos[:, 1].min() - 2.5, pos[:, 1].max() + 2.5]
    assert box["zhi"] == [-0.5, 0.5]
    rows = np.array(sec["Atoms"], dtype=object)
    assert rows[:, 0].astype(int).tolist() == list(range(1, n + 1))
    assert np.array_equal(rows[:, 1].astype(int), atoms.arrays["cell_id"] + 1)
    assert np.array_equal(rows[:, 2].astype(int), atoms.arrays["node_kind"] + 1)
    assert np.array_equal(rows[:, 3:6].astype(np.float64), pos)  # bit-exact text
    bonds = np.array(sec["Bonds"], dtype=np.int64)
    assert bonds[:, 0].tolist() == list(range(1, m + 1))
    assert np.array_equal(bonds[:, 1], b.fibre_class + 1)
    assert np.array_equal(bonds[:, 2], b.i + 1) and np.array_equal(bonds[:, 3], b.j + 1)
    assert sec["Masses"] == [["1", "1.0"], ["2", "1.0"], ["3", "1.0"]]
    assert types.atom_types == {1: "cortex", 2: "membrane", 3: "nuclear_membrane"}
    assert types.bond_types == {c + 1: name for c, name in enumerate(FIBRE_CLASSES)}
    assert np.array_equal(types.bond_rows, b.rows)
    assert os.listdir(tmp_path) == ["cell.data"]


def _universe(path):
    mda = pytest.importorskip("MDAnalysis")
    return mda.Universe(str(path), format="DATA", atom_style="id resid type x y z")


def _mda_bonds(u) -> dict[tuple[int, int], str]:
    return {tuple(sorted(map(int, bond.indices))): bond.type for bond in u.bonds}


def test_lammps_data_read_by_mdanalysis_class_types(tmp_path):
    atoms = make_network(21)
    atoms.set_constraint()
    del atoms[[4, 9]]
    b = get_bonds(atoms)
    p = tmp_path / "cell.data"
    types = io.write_lammps_data(p, atoms)
    u = _universe(p)
    assert len(u.atoms) == len(atoms)
    assert np.allclose(u.atoms.positions, atoms.positions, atol=1e-5)
    assert np.array_equal(u.atoms.resids, atoms.arrays["cell_id"] + 1)
    assert u.atoms.types.tolist() == [str(k + 1) for k in atoms.arrays["node_kind"]]
    got = _mda_bonds(u)
    want = {
        tuple(sorted((int(i), int(j)))): str(c + 1)
        for i, j, c in zip(b.i, b.j, b.fibre_class, strict=True)
    }
    assert len(u.bonds) == len(b)
    assert got == want
    names = io.bond_type_names()
    assert {k: names[v] for k, v in got.items()} == {
        tuple(sorted((int(i), int(j)))): FIBRE_CLASSES[c]
        for i, j, c in zip(b.i, b.j, b.fibre_class, strict=True)
    }
    bond_types = [bond.type for bond in u.bonds]
    assert all(isinstance(t, str) for t in bond_types)
    assert types.bond_class(bond_types).tolist() == [names[t] for t in bond_types]
    assert types.atom_kind(u.atoms.types).tolist() == [
        NODE_KINDS[k] for k in atoms.arrays["node_kind"]
    ]


def test_lammps_data_per_bond_and_fa_type(tmp_path):
    atoms = make_network(22)
    b = get_bonds(atoms)
    p = tmp_path / "cell.data"
    masses = {"cortex": 1.0, "membrane": 2.0, "nuclear_membrane": 3.0, "fa": 0.1}
    types = io.write_lammps_data(p, atoms, bond_types="per-bond", fa_type=True, masses=masses)
    u = _universe(p)
    got = _mda_bonds(u)
    ends = zip(b.i.tolist(), b.j.tolist(), strict=True)
    want = {tuple(sorted((i, j))): str(k + 1) for k, (i, j) in enumerate(ends)}
    assert got == want
    fa = atoms.arrays["fa"]
    expected_types = np.where(fa, 4, atoms.arrays["node_kind"] + 1).astype(str)
    assert u.atoms.types.tolist() == expected_types.tolist()
    assert types.atom_types[4] == "fa"
    assert types.bond_types == {k + 1: FIBRE_CLASSES[c] for k, c in enumerate(b.fibre_class)}
    by_string = {str(k): v for k, v in types.bond_types.items()}
    assert io.bond_type_names("per-bond", atoms) == by_string
    assert io.atom_type_names(fa_type=True) == {
        "1": "cortex",
        "2": "membrane",
        "3": "nuclear_membrane",
        "4": "fa",
    }
    _, sec = _sections(p)
    assert sec["Masses"] == [["1", "1.0"], ["2", "2.0"], ["3", "3.0"], ["4", "0.1"]]


def test_lammps_data_bad_inputs(tmp_path):
    atoms = make_network(23, n=8, m=7)
    p = tmp_path / "x.data"
    with pytest.raises(ParameterError, match="bond_types='typo'"):
        io.write_lammps_data(p, atoms, bond_types="typo")
    with pytest.raises(ParameterError, match="box_margin"):
        io.write_lammps_data(p, atoms, box_margin=0.0)
    with pytest.raises(ParameterError, match="lacks atom type"):
        io.write_lammps_data(p, atoms, masses={"cortex": 1.0})
    with pytest.raises(ParameterError, match="unknown atom type"):
        io.write_lammps_data(p, atoms, masses={"fa": 1.0})
    with pytest.raises(ParameterError, match="mass of 'cortex'"):
        io.write_lammps_data(p, atoms, masses=-1.0)
    with pytest.raises(ParameterError, match="needs the atoms"):
        io.bond_type_names("per-bond")
    high = atoms.copy()
    high.positions[3, 2] = 0.5
    with pytest.raises(GeometryError, match="atom 3 has z = 0.5"):
        io.write_lammps_data(p, high)
    with pytest.raises(TopologyError, match="no cellase bond topology"):
        io.write_lammps_data(p, Atoms("H", positions=[[0, 0, 0]]))
    with pytest.raises(ParameterError, match="unknown bond type"):
        io.write_lammps_data(p, atoms).bond_class(["99"])
    with pytest.raises(FileExistsError):
        io.write_lammps_data(p, atoms, overwrite=False)


_LAMMPS_SCRIPT = textwrap.dedent(
    """
    import ctypes, glob, os, sys
    for lib in glob.glob(os.path.join(sys.prefix, "lib", "libmpi.so.12*")):
        ctypes.CDLL(lib, ctypes.RTLD_GLOBAL)
        break
    import lammps
    lmp = lammps.lammps(cmdargs=["-log", "none", "-screen", "none"])
    lmp.commands_string('''units lj
    dimension 2
    boundary f f p
    atom_style bond
    atom_modify map array sort 0 0
    read_data {path}
    ''')
    import json
    print(json.dumps([lmp.get_natoms(), lmp.extract_global("nbonds"),
                      lmp.numpy.extract_atom("type").tolist(),
                      lmp.numpy.extract_atom("molecule").tolist()]))
    """
)


def test_lammps_reads_data_file(tmp_path):
    atoms = make_network(24)
    p = tmp_path / "cell.data"
    io.write_lammps_data(p, atoms, fa_type=True)
    res = subprocess.run(
        [sys.executable, "-c", _LAMMPS_SCRIPT.format(path=p)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    natoms, nbonds, typ, mol = json.loads(res.stdout.strip().splitlines()[-1])
    assert natoms == len(atoms) and nbonds == len(get_bonds(atoms))
    assert typ == np.where(atoms.arrays["fa"], 4, atoms.arrays["node_kind"] + 1).tolist()
    assert mol == (atoms.arrays["cell_id"] + 1).tolist()
