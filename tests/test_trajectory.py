"""Tests of cellase.io's trajectories: LAMMPS data + DCD, read back by MDAnalysis."""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import textwrap
import warnings

import numpy as np
import pytest
from ase import Atoms

import cellase
from cellase import io
from cellase.build import monolayer
from cellase.errors import FileFormatError, ParameterError, TopologyError
from cellase.materials import FIBRE_CLASSES
from cellase.optimize import Newton
from cellase.topology import get_bonds, set_bonds

mda = pytest.importorskip("MDAnalysis")

pytestmark = pytest.mark.filterwarnings(
    "ignore:DCDReader currently makes independent timesteps:DeprecationWarning"
)


@pytest.fixture(scope="module")
def network() -> Atoms:
    """A two-cell monolayer (3,066 nodes, 55 junctions)."""
    return monolayer(n_cells=2, area=2 * 5000.0, seed=0)


def _prepared(atoms: Atoms) -> Atoms:
    work = cellase.relaxation.prepare(atoms, 0.0)
    work.calc = cellase.calculators.NetworkCalculator(activated=True)
    return work


def _header(path) -> dict[str, int]:
    raw = path.read_bytes()[:92]
    v = struct.unpack("<i4s4i4iifi8iii", raw)
    return {"nset": v[2], "istart": v[3], "nsavc": v[4], "nstep": v[5], "version": v[-2]}


def _pairs_with_class(bond_pairs, classes) -> dict[tuple[int, int], str]:
    return {tuple(sorted(map(int, ij))): str(c) for ij, c in zip(bond_pairs, classes, strict=True)}


@pytest.fixture(scope="module")
def relaxed_trajectory(network, tmp_path_factory):
    """Newton relaxation of the monolayer, every 4th step written, plus the final state."""
    work = _prepared(network)
    opt = Newton(work, logfile=None, norm="l2")
    stem = tmp_path_factory.mktemp("traj") / "relax"
    writer = io.TrajectoryWriter(stem, work, interval=4)
    writer.attach(opt)
    expected = []  # what the writer must have written, recorded independently
    opt.attach(lambda: expected.append((opt.nsteps, work.positions.astype(np.float32))), 4)
    assert opt.run(fmax=1e-3)
    n = writer.finish(step=opt.nsteps)
    if opt.nsteps % 4:
        expected.append((opt.nsteps, work.positions.astype(np.float32)))
    return {"writer": writer, "n": n, "expected": expected, "work": work, "opt": opt}


def test_relaxation_trajectory_read_by_mdanalysis(network, relaxed_trajectory):
    t = relaxed_trajectory
    writer, expected, work = t["writer"], t["expected"], t["work"]
    n_steps = t["opt"].nsteps
    assert n_steps > 8
    assert writer.closed
    grid_and_final = sorted(set(range(0, n_steps, 4)) | {n_steps})
    assert writer.steps == [s for s, _ in expected] == grid_and_final
    assert t["n"] == writer.n_frames == len(expected)

    u = io.read_trajectory(writer.dcd_path)
    assert u.atoms.n_atoms == len(network) == 3913
    assert len(u.trajectory) == len(expected)
    for ts in u.trajectory:
        step, pos = expected[ts.frame]
        assert ts.positions.dtype == np.float32
        assert np.array_equal(ts.positions, pos)  # the float32 values, bit for bit
        if step % 4 == 0:
            assert ts.time == step  # optimiser step (frames on the interval grid)
        assert ts.dimensions is None
    assert np.array_equal(u.trajectory[0].positions, network.positions.astype(np.float32))
    final = u.trajectory[-1].positions
    assert np.array_equal(final, work.positions.astype(np.float32))
    assert not np.array_equal(final, network.positions.astype(np.float32))

    # topology: bonds as index pairs, their types the fibre classes
    b = get_bonds(network)
    bonds = u.bonds
    # MDAnalysis merges bonds joining the same pair: two perinuclear SFs of this network
    # share an FA and their nuclear relay point, so one pair has two bonds
    assert len(b) == 6310
    assert len(bonds) == len(np.unique(np.sort(np.stack([b.i, b.j], 1), axis=1), axis=0)) == 6309
    names = io.bond_type_names()
    got = _pairs_with_class(bonds.indices, [names[bond.type] for bond in bonds])
    want = _pairs_with_class(np.stack([b.i, b.j], 1), [FIBRE_CLASSES[c] for c in b.fibre_class])
    assert got == want
    assert sum(c == "junction" for c in got.values()) == 62
    assert np.array_equal(u.atoms.resids, network.arrays["cell_id"] + 1)
    kinds = io.atom_type_names()
    assert [kinds[x] for x in u.atoms.types] == [
        cellase.materials.NODE_KINDS[k] for k in network.arrays["node_kind"]
    ]

    # bond lengths through MDAnalysis = the relaxed network's (to float32 precision)
    u.trajectory[-1]
    mda_len = dict(
        zip(map(tuple, np.sort(bonds.indices, axis=1).tolist()), bonds.values(), strict=True)
    )
    ours = get_bonds(work).lengths(work.positions)
    theirs = np.array(
        [mda_len[(min(i, j), max(i, j))] for i, j in zip(b.i.tolist(), b.j.tolist(), strict=True)]
    )
    assert np.allclose(theirs, ours, rtol=0, atol=2e-5)

    h = _header(writer.dcd_path)
    assert h == {"nset": len(expected), "istart": 0, "nsavc": 4, "nstep": n_steps, "version": 24}
    from MDAnalysis.lib.formats.libdcd import DCDFile

    with DCDFile(str(writer.dcd_path)) as f:
        assert (f.header["natoms"], f.header["nsavc"], f.header["istart"]) == (3913, 4, 0)
        assert f.header["is_periodic"] == 0
        assert "cellase relaxation trajectory" in f.header["remarks"]


def test_file_layout(network, tmp_path):
    """Header + title + natom records, then 3 × (4 n + 8) bytes per frame."""
    w = io.TrajectoryWriter(tmp_path / "x.dcd", network)
    header = 92 + (8 + 4 + 3 * 80) + 12
    assert w.dcd_path.stat().st_size == header
    w.write()
    w.write(network)
    w.close()
    n = len(network)
    raw = w.dcd_path.read_bytes()
    assert len(raw) == header + 2 * 3 * (4 * n + 8)
    first = raw[header:]
    for d in range(3):
        rec = first[d * (4 * n + 8) : (d + 1) * (4 * n + 8)]
        assert struct.unpack("<i", rec[:4])[0] == 4 * n == struct.unpack("<i", rec[-4:])[0]
        coords = np.frombuffer(rec[4:-4], dtype="<f4")
        assert np.array_equal(coords, network.positions[:, d].astype(np.float32))
    assert struct.unpack("<iii", raw[header - 12 : header]) == (4, n, 4)
    assert _header(w.dcd_path)["nset"] == 2
    assert w.steps == [0, 1]
    assert w.data_path.read_text().splitlines()[2] == f"{n} atoms"


def test_interrupted_writer_leaves_readable_file(network, tmp_path):
    """A process killed without close() leaves the frames written so far."""
    h5 = tmp_path / "net.h5"
    io.write(h5, network)
    script = textwrap.dedent(
        f"""
        import os
        import numpy as np
        from cellase import io
        atoms = io.read({str(h5)!r})
        w = io.TrajectoryWriter({str(tmp_path / "run")!r}, atoms, interval=10)
        for k in range(3):
            atoms.positions += np.array([0.01 * k, -0.02 * k, 0.0])
            w.write(step=10 * k)
        os._exit(3)  # no close(), no interpreter clean-up
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert proc.returncode == 3, proc.stderr
    expected = []
    p = network.positions.copy()
    for k in range(3):
        p = p + np.array([0.01 * k, -0.02 * k, 0.0])
        expected.append(p.astype(np.float32))
    dcd = tmp_path / "run.dcd"
    assert _header(dcd)["nset"] == 3 and _header(dcd)["nstep"] == 20
    u = io.read_trajectory(tmp_path / "run")
    assert len(u.trajectory) == 3
    for ts in u.trajectory:
        assert np.array_equal(ts.positions, expected[ts.frame])
        assert ts.time == 10 * ts.frame

    # a frame cut short (killed in the middle of a write) is ignored by readers ...
    with open(dcd, "ab") as fh:
        fh.write(_frame_bytes_of(network.positions)[:1000])
    assert len(io.read_trajectory(dcd).trajectory) == 3
    # ... and cut off when appending
    with io.TrajectoryWriter(dcd, network, interval=10, mode="a") as w:
        assert w.n_frames == 3 and w.types is None  # the data file was kept
        w.write(network, step=30)
    u = io.read_trajectory(dcd)
    assert len(u.trajectory) == 4
    assert np.array_equal(u.trajectory[3].positions, network.positions.astype(np.float32))
    assert np.array_equal(u.trajectory[2].positions, expected[2])
    assert _header(dcd) == {"nset": 4, "istart": 0, "nsavc": 10, "nstep": 30, "version": 24}


def _frame_bytes_of(positions) -> bytes:
    xyz = np.asarray(positions, dtype="<f4")
    m = struct.pack("<i", 4 * len(xyz))
    return b"".join(m + np.ascontiguousarray(xyz[:, d]).tobytes() + m for d in range(3))


def test_open_writer_is_readable(network, tmp_path):
    w = io.TrajectoryWriter(tmp_path / "open", network)
    w.write()
    w.write(step=7)
    u = io.read_trajectory(tmp_path / "open.data")
    assert len(u.trajectory) == 2 and w.n_frames == 2 and not w.closed
    assert np.array_equal(u.trajectory[1].positions, network.positions.astype(np.float32))
    w.close()
    w.close()  # idempotent
    assert w.steps == [0, 7]


def test_wrong_atoms_rejected(network, tmp_path):
    w = io.TrajectoryWriter(tmp_path / "t", network)
    with pytest.raises(TopologyError, match=r"frame of 3912 atoms .* has 3913 atoms"):
        w.write(network[:-1])
    swapped = network[np.r_[1, 0, 2 : len(network)]]
    with pytest.raises(TopologyError, match="node_id order differs"):
        w.write(swapped)
    with pytest.raises(TypeError, match="ase.Atoms"):
        w.write(network.positions)
    assert w.n_frames == 0 and w.dcd_path.stat().st_size == 92 + 252 + 12
    w.close()
    with pytest.raises(ValueError, match="closed"):
        w.write()
    with pytest.raises(ValueError, match="closed"):
        w.finish()
    # appending another network
    small = Atoms(positions=[[0, 0, 0], [1, 0, 0]])
    set_bonds(small, [0], [1], "cortex")
    with pytest.raises(TopologyError, match="holds frames of 3913 atoms; these atoms are 2"):
        io.TrajectoryWriter(tmp_path / "t", small, mode="a")
    with pytest.raises(ParameterError, match="interval"):
        w2 = io.TrajectoryWriter(tmp_path / "u", small)
        w2.write()
        w2.close()
        io.TrajectoryWriter(tmp_path / "u", small, interval=3, mode="a")


def test_bad_arguments(network, tmp_path):
    for bad in (0, -2, 1.5, True, "2"):
        with pytest.raises(ParameterError, match="interval"):
            io.TrajectoryWriter(tmp_path / "t", network, interval=bad)
    with pytest.raises(ParameterError, match="mode"):
        io.TrajectoryWriter(tmp_path / "t", network, mode="r")
    assert not (tmp_path / "t.dcd").exists() and not (tmp_path / "t.data").exists()
    no_bonds = Atoms(positions=[[0, 0, 0]])
    with pytest.raises(TopologyError, match="no cellase bond topology"):
        io.TrajectoryWriter(tmp_path / "t", no_bonds)
    io.TrajectoryWriter(tmp_path / "t", network).close()
    with pytest.raises(FileExistsError):
        io.TrajectoryWriter(tmp_path / "t", network, mode="x")
    (tmp_path / "junk.dcd").write_bytes(b"\0" * 400)
    with pytest.raises(FileFormatError, match="not a little-endian DCD"):
        io.TrajectoryWriter(tmp_path / "junk", network, mode="a")
    for cut, what in ((50, "too short"), (94, "title record"), (300, "truncated DCD header")):
        (tmp_path / "short.dcd").write_bytes(_header_bytes(tmp_path)[:cut])
        with pytest.raises(FileFormatError, match=what):
            io.TrajectoryWriter(tmp_path / "short", network, mode="a")
    with pytest.raises(FileNotFoundError):
        io.read_trajectory(tmp_path / "missing")


def _header_bytes(tmp_path) -> bytes:
    atoms = Atoms(positions=[[0, 0, 0], [1, 0, 0]])
    set_bonds(atoms, [0], [1], "cortex")
    io.TrajectoryWriter(tmp_path / "h", atoms).close()
    return (tmp_path / "h.dcd").read_bytes()


def test_observer_forms_and_finish_without_duplicate(network, tmp_path):
    # the writer itself as observer (__call__), every step: finish adds nothing
    work = _prepared(network)
    opt = Newton(work, logfile=None, norm="l2")
    w = io.TrajectoryWriter(tmp_path / "every", work)
    opt.attach(w, interval=1)
    opt.run(fmax=1e-3, steps=5)
    assert w.n_frames == 6  # step 0 and 5 steps
    assert w.finish() == 6
    assert w.steps == list(range(6))
    # writer.write as observer, every 2nd step of 5: the final state is added once
    work = _prepared(network)
    opt = Newton(work, logfile=None, norm="l2")
    w = io.TrajectoryWriter(tmp_path / "every2", work, interval=2)
    opt.attach(w.write, interval=2)
    opt.run(fmax=1e-3, steps=5)
    assert w.n_frames == 3  # steps 0, 2, 4
    assert w.finish(step=opt.nsteps) == 4
    assert w.steps == [0, 2, 4, 5]
    u = io.read_trajectory(tmp_path / "every2.dcd")
    assert [ts.time for ts in u.trajectory][:3] == [0.0, 2.0, 4.0]
    assert np.array_equal(u.trajectory[3].positions, work.positions.astype(np.float32))


def test_plain_mdanalysis_universe(network, tmp_path):
    """Without read_trajectory: the documented Universe call, times ≈ steps."""
    with io.TrajectoryWriter(tmp_path / "p", network, interval=5) as w:
        for _ in range(3):
            w.write()
    u = mda.Universe(
        str(w.data_path),
        str(w.dcd_path),
        topology_format="DATA",
        atom_style="id resid type x y z",
    )
    assert len(u.trajectory) == 3
    assert [ts.time for ts in u.trajectory] == pytest.approx([0.0, 5.0, 10.0], rel=1e-6)


def test_trajectory_paths():
    assert io.trajectory_paths("a/b.dcd") == (
        io.trajectory_paths("a/b")[0],
        io.trajectory_paths("a/b.data")[1],
    )
    assert [str(p) for p in io.trajectory_paths("a/b.DCD")] == ["a/b.data", "a/b.dcd"]
    assert [str(p) for p in io.trajectory_paths(os.path.join("a", "b.c"))] == [
        "a/b.c.data",
        "a/b.c.dcd",
    ]


def test_read_trajectory_without_mdanalysis(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "MDAnalysis", None)
    with pytest.raises(ImportError, match="pip install MDAnalysis"):
        io.read_trajectory(tmp_path / "whatever")


def test_no_mdanalysis_import_in_package():
    code = (
        "import sys, cellase, cellase.io, cellase.relaxation; print('MDAnalysis' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.stdout.strip() == "False", out.stderr


def test_no_warning_on_write(network, tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with io.TrajectoryWriter(tmp_path / "q", network) as w:
            w.write()
