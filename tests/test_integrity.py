"""Damaged files are detected, never read as data (cellase.io.integrity)."""

import h5py
import numpy as np
import pytest

from cellase import io
from cellase.build import endothelial_cell
from cellase.errors import FileFormatError
from cellase.io.integrity import LIBVER, seal, verify
from cellase.topology import get_topology


def _same_network(a, b) -> bool:
    if a.arrays.keys() != b.arrays.keys():
        return False
    if not all(np.array_equal(a.arrays[k], b.arrays[k]) for k in a.arrays):
        return False
    ta, tb = get_topology(a).columns(), get_topology(b).columns()
    if not all(np.array_equal(ta[k], tb[k]) for k in ta):
        return False
    keys = set(a.info) - {"cellase_topology"}
    return keys == set(b.info) - {"cellase_topology"} and all(
        str(a.info[k]) == str(b.info[k]) for k in keys
    )


@pytest.fixture(scope="module")
def network_file(tmp_path_factory):
    cell = endothelial_cell(seed=1)
    path = tmp_path_factory.mktemp("net") / "cell.h5"
    io.write(path, cell)
    return cell, path, path.read_bytes()


def test_overwritten_bytes_never_read_as_data(network_file, tmp_path):
    """≥ 50 random 1–4 KiB overwrites: each read raises FileFormatError or gives the network."""
    cell, _, data = network_file
    rng = np.random.default_rng(20261216)
    outcomes = {"error": 0, "identical": 0}
    for k in range(60):
        size = int(rng.integers(1024, 4097))
        offset = int(rng.integers(0, len(data) - size))
        damaged = bytearray(data)
        damaged[offset : offset + size] = rng.integers(0, 256, size, dtype=np.uint8).tobytes()
        p = tmp_path / f"d{k}.h5"
        p.write_bytes(bytes(damaged))
        try:
            back = io.read(p)
        except FileFormatError:
            outcomes["error"] += 1
            continue
        assert _same_network(cell, back), (offset, size)
        outcomes["identical"] += 1
    assert outcomes["error"] >= 30  # most of a network file is its data


def test_truncated_files_raise(network_file, tmp_path):
    _, _, data = network_file
    rng = np.random.default_rng(7)
    for k, n in enumerate([0, 7, 512, *rng.integers(1, len(data), 30).tolist()]):
        p = tmp_path / f"t{k}.h5"
        p.write_bytes(data[:n])
        with pytest.raises(FileFormatError, match=str(p.name)):
            io.read(p)


def test_a_changed_value_is_named(network_file, tmp_path):
    cell, path, data = network_file
    p = tmp_path / "edited.h5"
    p.write_bytes(data)
    with h5py.File(p, "a") as f:
        f["topology/k_t"][3] = 1.0  # a plausible value, written behind cellase's back
    with pytest.raises(FileFormatError, match="dataset /topology/k_t is damaged"):
        io.read(p)
    p.write_bytes(data)
    with h5py.File(p, "a") as f:
        f.attrs["n_atoms"] = np.int64(len(cell) - 1)
    with pytest.raises(FileFormatError, match="group / is damaged"):
        io.read(p)


def test_seal_covers_attributes_strings_and_scalars(tmp_path):
    p = tmp_path / "x.h5"
    with h5py.File(p, "w", libver=LIBVER) as f:
        g = f.create_group("g")
        g["scalar"] = 1.5
        g.create_dataset(
            "text", data=np.array(["a", "bc"], dtype=object), dtype=h5py.string_dtype()
        )
        g.attrs["json"] = '{"k": 1}'
        seal(g)
        g.attrs["complete"] = True  # outside the digest (set after it)
    for change in (
        lambda g: g["scalar"].__setitem__((), 2.5),
        lambda g: g["text"].__setitem__(1, "bd"),
        lambda g: g.attrs.__setitem__("json", '{"k": 2}'),
    ):
        q = tmp_path / "y.h5"
        q.write_bytes(p.read_bytes())
        with h5py.File(q, "a") as f:
            verify(f["g"])
            change(f["g"])
            with pytest.raises(FileFormatError, match="damaged"):
                verify(f["g"])
