"""Reading and writing networks: the cellase HDF5 file and LAMMPS data files.

HDF5 network file
-----------------
:func:`write` / :func:`read` store one network (an :class:`ase.Atoms` with
its :class:`~cellase.topology.Topology`) so that it comes back bit for bit:
every per-atom array with its dtype and shape, the cell, pbc, the bond table
(dangling bonds of deleted nodes included), ``atoms.info`` and the
constraints. :func:`write_group` / :func:`read_group` do the same inside any
:class:`h5py.Group`, so that a study file can hold many networks.

Layout of a network group (the file root for :func:`write`)::

    /                                    attributes (metadata):
        cellase_format   int64           1 (this layout); readers refuse newer
        cellase_version  str             package version that wrote the file
        n_atoms          int64           number of atoms
        cell             float64 (3, 3)  atoms.cell [µm]
        pbc              bool (3,)       atoms.pbc
        celldisp         float64 (3, 1)  atoms.get_celldisp() [µm]
        info_keys        str             JSON list of the atoms.info keys, in order
    /arrays/<name>                       one dataset per atoms.arrays entry, in
                                         order ("positions" [µm], "numbers",
                                         "node_id", ..., "reference" [µm], any
                                         other); attribute numpy_dtype = the
                                         numpy dtype string (e.g. "<f8")
    /topology/<field>                    a, b, fibre_class, r0, activation, k_t,
                                         k_c, fibre_id (Topology.columns(), with
                                         their dtypes); present only if
                                         atoms.info["cellase_topology"] is a
                                         Topology; attribute n_bonds
    /info                                attributes: <key> = JSON text of a
                                         JSON-able info entry; datasets: <key> =
                                         a numpy array or numpy scalar entry
                                         (attributes numpy_dtype and
                                         kind = "array" | "scalar")
    /constraints/<k>                     one group per constraint, k = 0, 1, ...
                                         in order; attribute name (class name);
                                         FixAtoms: dataset "indices" (int64);
                                         any other: attribute json =
                                         ase.io.jsonio text of constraint.todict()

Dataset names are the array / info key with ``%`` and ``/`` escaped as
``%25`` and ``%2F`` (HDF5 names cannot contain ``/``).

What is stored, and what is refused (:class:`TypeError` naming the key):

* arrays of booleans, integers, floats, complex numbers, bytes or unicode
  strings, any trailing shape (object, structured and datetime arrays are
  refused);
* info values that are JSON data — ``None``, ``bool``, ``int``, ``float``
  (NaN and ±inf included), ``str``, and lists / dicts (with ``str`` keys) of
  them, numpy scalars inside them being stored as their Python value — are
  stored as JSON text and read back equal. Tuples are refused, because JSON
  would turn them into lists and the value would not read back equal: store a
  list. Top-level numpy arrays and numpy scalars are stored as datasets and
  come back with their dtype. A :class:`~cellase.topology.Topology` is stored
  only under ``"cellase_topology"``;
* constraints: :class:`ase.constraints.FixAtoms` as its indices; any other
  ASE constraint through its ``todict()`` (JSON, ``ase.io.jsonio``) if
  rebuilding it with :func:`ase.constraints.dict2constraint` gives the same
  ``todict()`` (checked when writing), else :class:`TypeError`;
* the calculator is not stored.

:func:`write` writes to a temporary file in the target's directory and moves
it into place with :func:`os.replace`, so an interrupted write never leaves a
half-written network under the target name (and never a stray temp file).

LAMMPS data file
----------------
:func:`write_lammps_data` writes ``atom_style bond`` (``atom-ID molecule-ID
atom-type x y z``) with Masses and Bonds, readable by LAMMPS ``read_data``
and by MDAnalysis::

    MDAnalysis.Universe(path, format="DATA", atom_style="id resid type x y z")

Atom IDs are the atom indices + 1, molecule IDs ``cell_id + 1``, atom types
``node_kind + 1`` (optionally a 4th type for FA nodes), bond IDs follow
:func:`cellase.topology.get_bonds` order. :func:`atom_type_names` and
:func:`bond_type_names` map the type numbers (as MDAnalysis' type strings) to
node kind and fibre class names.

Trajectories
------------
:class:`TrajectoryWriter` writes a relaxation as ``<stem>.data`` (the LAMMPS
data file above, bond types by class) plus ``<stem>.dcd`` (a CHARMM/NAMD DCD
file, float32 positions in µm as they are, one frame per write; written by
cellase itself, MDAnalysis is not needed to write). It is an ASE optimiser
observer (:meth:`TrajectoryWriter.attach`), keeps the file readable after an
interruption, and :func:`read_trajectory` opens the pair as an
``MDAnalysis.Universe`` (``u.bonds`` with the class as bond type).

Examples
--------
>>> import tempfile, pathlib
>>> import numpy as np
>>> from ase import Atoms
>>> from cellase import io, topology
>>> atoms = Atoms(positions=[[0, 0, 0], [1, 0, 0], [1, 1, 0]])
>>> _ = topology.set_bonds(atoms, i=[0, 1], j=[1, 2], fibre_class="cortex",
...                        activation=0.95, k_t=29.1, k_c=2.91)
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> io.write(d / "cell.h5", atoms)
>>> back = io.read(d / "cell.h5")
>>> np.array_equal(back.positions, atoms.positions)
True
>>> types = io.write_lammps_data(d / "cell.data", atoms)
>>> types.bond_types[1]
'cortex'
"""

from __future__ import annotations

import errno
import json
import math
import os
import re
import secrets
import struct
from collections.abc import Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from ase import Atoms
from ase.constraints import FixAtoms, dict2constraint
from numpy.typing import ArrayLike, NDArray

from .errors import FileFormatError, GeometryError, ParameterError, TopologyError
from .materials import FIBRE_CLASSES, NODE_KINDS
from .topology import TOPOLOGY_KEY, Topology, get_bonds

__all__ = [
    "FORMAT_VERSION",
    "FileFormatError",
    "LammpsTypes",
    "TrajectoryWriter",
    "atom_type_names",
    "bond_type_names",
    "read",
    "read_group",
    "read_trajectory",
    "trajectory_paths",
    "write",
    "write_group",
    "write_lammps_data",
]

#: Version of the HDF5 layout written by :func:`write` (root attribute ``cellase_format``).
FORMAT_VERSION = 1

PathLike = str | os.PathLike


# --------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------


def _package_version() -> str:
    try:
        from importlib.metadata import PackageNotFoundError, version

        return version("cellase")
    except PackageNotFoundError:
        return "unknown"


def _h5name(key: str) -> str:
    if not key:
        raise ValueError("an empty name cannot be stored as an HDF5 dataset")
    name = key.replace("%", "%25").replace("/", "%2F")
    return "%2E" if name == "." else name


_UNESCAPE = {"%25": "%", "%2F": "/", "%2E": "."}


def _keyname(name: str) -> str:
    return re.sub("%25|%2F|%2E", lambda m: _UNESCAPE[m.group(0)], name)


_NATIVE_KINDS = "biufcS"  # dtype kinds h5py stores as they are


def _check_array(what: str, arr: NDArray) -> None:
    if arr.dtype.kind not in _NATIVE_KINDS + "U" or arr.dtype.fields is not None:
        raise TypeError(
            f"{what} has dtype {arr.dtype}, which cannot be stored; valid: bool, integer, "
            "float, complex, bytes or str arrays"
        )


def _write_array(group: h5py.Group, key: str, arr: NDArray, **attrs: Any) -> None:
    name = _h5name(key)
    if arr.dtype.kind == "U":
        ds = group.create_dataset(name, data=arr.astype(object), dtype=h5py.string_dtype())
    else:
        ds = group.create_dataset(name, data=arr)
    ds.attrs["numpy_dtype"] = arr.dtype.str
    for k, v in attrs.items():
        ds.attrs[k] = v


def _read_array(ds: h5py.Dataset) -> NDArray:
    dt = np.dtype(ds.attrs.get("numpy_dtype", ds.dtype.str))
    if dt.kind == "U":
        return np.array(ds.asstr()[()], dtype=dt)
    arr = np.asarray(ds[()])
    return arr if arr.dtype == dt else arr.astype(dt)


def _json_check(key: str, where: str, v: Any) -> None:
    """Raise TypeError unless *v* is JSON data that reads back equal."""
    if v is None or isinstance(v, bool | int | float | str | np.bool_ | np.number):
        if isinstance(v, np.complexfloating):
            raise TypeError(f"atoms.info[{key!r}]{where} is complex ({v!r}); JSON has no complex")
        return
    if isinstance(v, list):
        for k, x in enumerate(v):
            _json_check(key, f"{where}[{k}]", x)
        return
    if isinstance(v, dict):
        for k, x in v.items():
            if not isinstance(k, str):
                raise TypeError(
                    f"atoms.info[{key!r}]{where} has a non-str dict key {k!r}; JSON keys "
                    "must be str"
                )
            _json_check(key, f"{where}[{k!r}]", x)
        return
    if isinstance(v, tuple):
        raise TypeError(
            f"atoms.info[{key!r}]{where} is a tuple, which would be read back as a list; "
            "store a list instead"
        )
    if isinstance(v, np.ndarray):
        raise TypeError(
            f"atoms.info[{key!r}]{where} is a numpy array nested in a list/dict; store it "
            "as its own info entry (arrays are stored as datasets) or convert with .tolist()"
        )
    raise TypeError(
        f"atoms.info[{key!r}]{where} of type {type(v).__name__} cannot be stored; valid: "
        "JSON data (None, bool, int, float, str, list, dict with str keys), a numpy "
        "array or numpy scalar, or a Topology under 'cellase_topology'"
    )


def _json_default(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")  # pragma: no cover


def _to_json(v: Any) -> str:
    return json.dumps(v, default=_json_default, allow_nan=True, ensure_ascii=False)


# --------------------------------------------------------------------------
# HDF5 network file
# --------------------------------------------------------------------------


@dataclass
class _Plan:
    """Everything to write, validated before anything touches the disk."""

    arrays: list[tuple[str, NDArray]] = field(default_factory=list)
    topology: Topology | None = None
    info_json: list[tuple[str, str]] = field(default_factory=list)
    info_arrays: list[tuple[str, NDArray, str]] = field(default_factory=list)
    constraints: list[tuple[str, NDArray | str]] = field(default_factory=list)
    info_keys: list[str] = field(default_factory=list)


def _plan(atoms: Atoms) -> _Plan:
    if not isinstance(atoms, Atoms):
        raise TypeError(f"expected an ase.Atoms, got {type(atoms).__name__}")
    n = len(atoms)
    plan = _Plan()
    for name, arr in atoms.arrays.items():
        arr = np.asarray(arr)
        _check_array(f"atoms.arrays[{name!r}]", arr)
        if arr.ndim == 0 or arr.shape[0] != n:
            raise ValueError(
                f"atoms.arrays[{name!r}] has shape {arr.shape}; its first axis must be "
                f"the number of atoms ({n})"
            )
        _h5name(name)
        plan.arrays.append((name, arr))

    for key, v in atoms.info.items():
        if not isinstance(key, str):
            raise TypeError(f"atoms.info key {key!r} is not a str; only str keys can be stored")
        plan.info_keys.append(key)
        if isinstance(v, Topology):
            if key != TOPOLOGY_KEY:
                raise TypeError(
                    f"atoms.info[{key!r}] is a Topology; a Topology is stored only under "
                    f"{TOPOLOGY_KEY!r}"
                )
            plan.topology = v
        elif isinstance(v, np.ndarray | np.generic):
            arr = np.asarray(v)
            _check_array(f"atoms.info[{key!r}]", arr)
            _h5name(key)
            plan.info_arrays.append((key, arr, "array" if isinstance(v, np.ndarray) else "scalar"))
        else:
            _json_check(key, "", v)
            plan.info_json.append((key, _to_json(v)))

    for k, c in enumerate(atoms.constraints):
        if type(c) is FixAtoms:
            plan.constraints.append(("FixAtoms", np.asarray(c.get_indices(), dtype=np.int64)))
            continue
        what = f"constraint {k} ({type(c).__name__})"
        try:
            from ase.io.jsonio import decode, encode

            text = encode(c.todict())
            again = encode(dict2constraint(decode(text)).todict())
        except Exception as exc:
            raise TypeError(
                f"{what} cannot be stored: its todict() does not rebuild through "
                f"ase.constraints.dict2constraint ({exc}); FixAtoms and ASE's own "
                "constraints are supported"
            ) from None
        if again != text:
            raise TypeError(f"{what} cannot be stored: it does not round-trip through todict()")
        plan.constraints.append((type(c).__name__, text))
    return plan


def write_group(group: h5py.Group, atoms: Atoms) -> None:
    """Store a network in an (empty) HDF5 group, in the layout of this module.

    Parameters
    ----------
    group : h5py.Group
        An open, writable group (or file) with no members; e.g.
        ``f.create_group("runs/0001")`` of a study file.
    atoms : ase.Atoms
        The network; positions and cell in µm.

    Raises
    ------
    TypeError
        An array, info entry or constraint that cannot be stored (names the key).
    ValueError
        *group* is not empty.

    Examples
    --------
    >>> import h5py, tempfile, os
    >>> from ase import Atoms
    >>> from cellase import io
    >>> p = os.path.join(tempfile.mkdtemp(), "study.h5")
    >>> with h5py.File(p, "w") as f:
    ...     io.write_group(f.create_group("run0"), Atoms("H2", positions=[[0, 0, 0], [1, 0, 0]]))
    ...     len(io.read_group(f["run0"]))
    2
    """
    plan = _plan(atoms)
    _write_plan(group, atoms, plan)


def _write_plan(group: h5py.Group, atoms: Atoms, plan: _Plan) -> None:
    if len(group) or "cellase_format" in group.attrs:
        raise ValueError(f"HDF5 group {group.name!r} is not empty; write a network to a new group")
    a = group.attrs
    a["cellase_format"] = np.int64(FORMAT_VERSION)
    a["cellase_version"] = _package_version()
    a["n_atoms"] = np.int64(len(atoms))
    a["cell"] = np.asarray(atoms.cell.array, dtype=np.float64)
    a["pbc"] = np.asarray(atoms.pbc, dtype=bool)
    a["celldisp"] = np.asarray(atoms.get_celldisp(), dtype=np.float64)
    a["info_keys"] = _to_json(plan.info_keys)

    arrays = group.create_group("arrays", track_order=True)
    for name, arr in plan.arrays:
        _write_array(arrays, name, arr)

    if plan.topology is not None:
        tg = group.create_group("topology", track_order=True)
        tg.attrs["n_bonds"] = np.int64(len(plan.topology))
        for name, col in plan.topology.columns().items():
            _write_array(tg, name, np.asarray(col))

    info = group.create_group("info", track_order=True)
    for key, text in plan.info_json:
        info.attrs[key] = text
    for key, arr, kind in plan.info_arrays:
        _write_array(info, key, arr, kind=kind)

    cg = group.create_group("constraints", track_order=True)
    for k, (name, data) in enumerate(plan.constraints):
        g = cg.create_group(str(k))
        g.attrs["name"] = name
        if isinstance(data, str):
            g.attrs["json"] = data
        else:
            g.create_dataset("indices", data=data)


def _check_format(group: h5py.Group, where: str) -> None:
    if "cellase_format" not in group.attrs:
        raise FileFormatError(
            f"{where} has no 'cellase_format' attribute: it is not a cellase network file "
            "(write one with cellase.io.write)"
        )
    version = group.attrs["cellase_format"]
    if not isinstance(version, np.integer | int) or version < 1:
        raise FileFormatError(f"{where}: invalid cellase_format {version!r}; expected 1")
    if version > FORMAT_VERSION:
        raise FileFormatError(
            f"{where} has cellase_format {int(version)}, newer than this cellase reads "
            f"(<= {FORMAT_VERSION}); upgrade cellase to read it"
        )


def read_group(group: h5py.Group) -> Atoms:
    """Read a network stored by :func:`write_group` (or the root of a :func:`write` file).

    Parameters
    ----------
    group : h5py.Group
        An open group holding a network.

    Returns
    -------
    ase.Atoms
        The network, equal bit for bit to the one written.

    Raises
    ------
    FileFormatError
        The group holds no cellase network, a damaged one, or a newer format.

    Examples
    --------
    See :func:`write_group`.
    """
    where = f"{group.file.filename}:{group.name}"
    _check_format(group, where)
    try:
        return _read_group(group, where)
    except (KeyError, ValueError, TypeError) as exc:
        if isinstance(exc, FileFormatError):
            raise
        raise FileFormatError(f"{where}: damaged cellase network ({exc})") from exc


def _read_group(group: h5py.Group, where: str) -> Atoms:
    a = group.attrs
    n = int(a["n_atoms"])
    arrays: dict[str, NDArray] = {}
    for name, ds in group["arrays"].items():
        arr = _read_array(ds)
        if arr.ndim == 0 or arr.shape[0] != n:
            raise FileFormatError(
                f"{where}: array {_keyname(name)!r} has shape {arr.shape}; n_atoms = {n}"
            )
        arrays[_keyname(name)] = arr
    for required in ("positions", "numbers"):
        if required not in arrays:
            raise FileFormatError(f"{where}: no {required!r} array")
    atoms = Atoms(
        numbers=arrays["numbers"],
        positions=arrays["positions"],
        cell=np.asarray(a["cell"], dtype=np.float64),
        pbc=np.asarray(a["pbc"], dtype=bool),
        celldisp=np.asarray(a["celldisp"], dtype=np.float64),
    )
    atoms.arrays.clear()
    atoms.arrays.update(arrays)

    info_json = group["info"].attrs
    info_ds = group["info"]
    info: dict[str, Any] = {}
    for key in json.loads(a["info_keys"]):
        name = _h5name(key)
        if key in info_json:
            info[key] = json.loads(info_json[key])
        elif name in info_ds:
            ds = info_ds[name]
            arr = _read_array(ds)
            info[key] = arr[()] if ds.attrs.get("kind") == "scalar" else arr
        elif key == TOPOLOGY_KEY and "topology" in group:
            tg = group["topology"]
            missing = [c for c in Topology.DTYPES if c not in tg]
            if missing:
                raise FileFormatError(f"{where}: topology lacks column(s) {missing}")
            info[key] = Topology(**{c: _read_array(tg[c]) for c in Topology.DTYPES})
        else:
            raise FileFormatError(f"{where}: info entry {key!r} is listed but not stored")
    atoms.info = info

    constraints = []
    cg = group["constraints"]
    for k in range(len(cg)):
        g = cg[str(k)]
        if "indices" in g:
            constraints.append(FixAtoms(indices=_read_array(g["indices"])))
        else:
            from ase.io.jsonio import decode

            constraints.append(dict2constraint(decode(g.attrs["json"])))
    if constraints:
        atoms.set_constraint(constraints)
    return atoms


@contextmanager
def _atomic_path(path: PathLike, overwrite: bool) -> Iterator[Path]:
    """Yield a fresh temp path beside *path*; move it onto *path* if the block succeeds."""
    target = Path(os.fspath(path))
    if target.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a directory, not a file name", str(target))
    if not overwrite and target.exists():
        raise FileExistsError(
            errno.EEXIST, "file exists; pass overwrite=True to replace it", str(target)
        )
    parent = target.parent
    if not parent.is_dir():
        raise FileNotFoundError(
            errno.ENOENT, "cannot write there: the directory does not exist", str(parent)
        )
    for _ in range(100):
        tmp = parent / f".{target.name}.{secrets.token_hex(6)}.tmp"
        try:  # mode 0o666 & ~umask, like an ordinary new file
            fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
        except FileExistsError:  # pragma: no cover - 48 random bits collided
            continue
        os.close(fd)
        break
    else:  # pragma: no cover
        raise FileExistsError(errno.EEXIST, "could not create a temporary file", str(parent))
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with suppress(OSError):
            os.unlink(tmp)
        raise


def write(path: PathLike, atoms: Atoms, *, overwrite: bool = True) -> None:
    """Write a network to an HDF5 file (atomically).

    Parameters
    ----------
    path : str or os.PathLike
        Target file (conventionally ``*.h5``); its directory must exist.
    atoms : ase.Atoms
        The network: positions [µm], per-node arrays, topology, info, constraints.
    overwrite : bool, default True
        If False, an existing *path* raises :class:`FileExistsError`.

    Raises
    ------
    TypeError
        An array, info entry or constraint that cannot be stored (names the key;
        see the module docstring for what can be stored). Nothing is written.
    FileExistsError, FileNotFoundError, IsADirectoryError
        *path* exists (with ``overwrite=False``), its directory is missing, or it
        is a directory.

    Notes
    -----
    The file is written to a temporary file in the same directory and moved onto
    *path* with :func:`os.replace`: readers see the old file or the complete new
    one, never a partial one, and a failed write leaves no temporary file.

    Examples
    --------
    >>> import os, tempfile
    >>> from ase import Atoms
    >>> from cellase import io, topology
    >>> atoms = Atoms(positions=[[0, 0, 0], [2, 0, 0]])
    >>> _ = topology.set_bonds(atoms, [0], [1], "ventral_sf", k_t=100.0)
    >>> p = os.path.join(tempfile.mkdtemp(), "net.h5")
    >>> io.write(p, atoms)
    >>> topology.get_bonds(io.read(p)).k_t.tolist()
    [100.0]
    """
    plan = _plan(atoms)
    with _atomic_path(path, overwrite) as tmp, h5py.File(tmp, "w", track_order=True) as f:
        _write_plan(f, atoms, plan)


def read(path: PathLike) -> Atoms:
    """Read a network written by :func:`write`.

    Parameters
    ----------
    path : str or os.PathLike
        The HDF5 network file.

    Returns
    -------
    ase.Atoms
        The network, bit for bit as written (arrays with their dtypes, the
        :class:`~cellase.topology.Topology` in ``info["cellase_topology"]``,
        info entries, constraints).

    Raises
    ------
    FileNotFoundError
        *path* does not exist.
    FileFormatError
        Not an HDF5 file, no ``cellase_format`` attribute, a newer format
        version, or a damaged file.

    Examples
    --------
    See :func:`write`.
    """
    p = Path(os.fspath(path))
    if not p.exists():
        raise FileNotFoundError(errno.ENOENT, "no such network file", str(p))
    if p.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a directory, not a network file", str(p))
    if not h5py.is_hdf5(p):
        raise FileFormatError(f"{p} is not an HDF5 file (not a cellase network file)")
    with h5py.File(p, "r") as f:
        return read_group(f)


# --------------------------------------------------------------------------
# LAMMPS data file
# --------------------------------------------------------------------------

_BOND_TYPE_STYLES = ("class", "per-bond")
FA_TYPE_NAME = "fa"


@dataclass(frozen=True)
class LammpsTypes:
    """Type numbering of a LAMMPS data file written by :func:`write_lammps_data`.

    Attributes
    ----------
    atom_types : dict of int to str
        Atom type -> node kind name (:data:`cellase.materials.NODE_KINDS`),
        ``"fa"`` for the FA type if ``fa_type=True``.
    bond_types : dict of int to str
        Bond type -> fibre class name (:data:`cellase.materials.FIBRE_CLASSES`).
        With ``bond_types="per-bond"`` there is one entry per bond.
    bond_style : str
        ``"class"`` or ``"per-bond"``.
    bond_rows : ndarray of int
        Row of each written bond in the stored Topology (bond ID ``k + 1`` is
        row ``bond_rows[k]``).
    """

    atom_types: dict[int, str]
    bond_types: dict[int, str]
    bond_style: str
    bond_rows: NDArray

    def atom_kind(self, types: ArrayLike) -> NDArray:
        """Node kind names of atom *types* (ints or MDAnalysis' type strings)."""
        return _lookup(self.atom_types, types, "atom")

    def bond_class(self, types: ArrayLike) -> NDArray:
        """Fibre class names of bond *types* (ints or MDAnalysis' type strings).

        Examples
        --------
        >>> t = LammpsTypes({1: "cortex"}, {1: "cortex", 2: "ventral_sf"}, "class",
        ...                 np.arange(0))
        >>> t.bond_class(["2", "1"]).tolist()
        ['ventral_sf', 'cortex']
        """
        return _lookup(self.bond_types, types, "bond")


def _lookup(table: Mapping[int, str], types: ArrayLike, what: str) -> NDArray:
    codes = np.asarray(types).reshape(-1)
    out = np.empty(len(codes), dtype=object)
    for k, t in enumerate(codes.tolist()):
        try:
            out[k] = table[int(t)]
        except (KeyError, ValueError):
            raise ParameterError(
                f"unknown {what} type {t!r}; valid: {sorted(table)[:10]}"
                + (" ..." if len(table) > 10 else "")
            ) from None
    return out.astype(str) if len(out) else np.array([], dtype=str)


def atom_type_names(fa_type: bool = False) -> dict[str, str]:
    """LAMMPS atom type (as a string, like MDAnalysis' ``atoms.types``) -> node kind name.

    Parameters
    ----------
    fa_type : bool, default False
        As passed to :func:`write_lammps_data`: FA nodes have their own last type ``"fa"``.

    Examples
    --------
    >>> atom_type_names()
    {'1': 'cortex', '2': 'membrane', '3': 'nuclear_membrane'}
    """
    names = {str(k + 1): kind for k, kind in enumerate(NODE_KINDS)}
    if fa_type:
        names[str(len(NODE_KINDS) + 1)] = FA_TYPE_NAME
    return names


def bond_type_names(bond_types: str = "class", atoms: Atoms | None = None) -> dict[str, str]:
    """LAMMPS bond type (as a string, like MDAnalysis' ``bonds.types``) -> fibre class name.

    Parameters
    ----------
    bond_types : {"class", "per-bond"}
        As passed to :func:`write_lammps_data`. ``"class"``: type ``c + 1`` is
        fibre class ``c`` of :data:`~cellase.materials.FIBRE_CLASSES`, for every
        class (stable numbering). ``"per-bond"``: type ``k + 1`` is bond ``k``.
    atoms : ase.Atoms, optional
        The network written; required for ``"per-bond"``.

    Examples
    --------
    >>> import MDAnalysis as mda                                     # doctest: +SKIP
    >>> u = mda.Universe("cell.data", format="DATA",
    ...                  atom_style="id resid type x y z")           # doctest: +SKIP
    >>> names = bond_type_names()
    >>> names["2"]
    'ventral_sf'
    >>> classes = [names[bond.type] for bond in u.bonds]             # doctest: +SKIP
    """
    if bond_types not in _BOND_TYPE_STYLES:
        raise ParameterError(
            f"bond_types={bond_types!r} is not valid; choose one of {list(_BOND_TYPE_STYLES)}"
        )
    if bond_types == "class":
        return {str(c + 1): name for c, name in enumerate(FIBRE_CLASSES)}
    if atoms is None:
        raise ParameterError("bond_types='per-bond' needs the atoms written (atoms=...)")
    cls = get_bonds(atoms).fibre_class
    return {str(k + 1): FIBRE_CLASSES[c] for k, c in enumerate(cls.tolist())}


def _masses(masses: float | Mapping[str, float], names: list[str]) -> list[float]:
    if isinstance(masses, Mapping):
        unknown = set(masses) - set(names)
        if unknown:
            raise ParameterError(
                f"masses for unknown atom type(s) {sorted(unknown)}; valid: {names}"
            )
        missing = [n for n in names if n not in masses]
        if missing:
            raise ParameterError(f"masses lacks atom type(s) {missing}; give all of {names}")
        out = [masses[n] for n in names]
    else:
        out = [masses] * len(names)
    for name, m in zip(names, out, strict=True):
        if isinstance(m, bool) or not isinstance(m, int | float | np.number):
            raise ParameterError(f"mass of {name!r} = {m!r} must be a positive number")
        if not (math.isfinite(m) and m > 0):
            raise ParameterError(f"mass of {name!r} = {m!r} must be finite and > 0")
    return [float(m) for m in out]


def write_lammps_data(
    path: PathLike,
    atoms: Atoms,
    *,
    bond_types: str = "class",
    fa_type: bool = False,
    masses: float | Mapping[str, float] = 1.0,
    box_margin: float = 1.0,
    bond_coeffs: ArrayLike | None = None,
    overwrite: bool = True,
) -> LammpsTypes:
    """Write a network as a LAMMPS data file (``atom_style bond``, 2D).

    Parameters
    ----------
    path : str or os.PathLike
        Target file (written atomically, like :func:`write`).
    atoms : ase.Atoms
        A network with a topology and the arrays ``node_kind`` and ``cell_id``
        (and ``fa`` if *fa_type*); all z within (-0.5, 0.5) µm.
    bond_types : {"class", "per-bond"}, default "class"
        ``"class"``: bond type = fibre class code + 1; every class of
        :data:`~cellase.materials.FIBRE_CLASSES` gets a type (7 bond types
        even if some are absent) so the numbering is the same for every
        network. ``"per-bond"``: bond ``k`` has type ``k + 1`` (one type per
        bond, for a bond style with per-bond rest length).
    fa_type : bool, default False
        Give FA nodes their own atom type ``len(NODE_KINDS) + 1`` (= 4, "fa");
        otherwise atom type = node kind code + 1.
    masses : float or mapping, default 1.0
        One mass for every atom type, or a mapping atom-type name -> mass
        (names as in :func:`atom_type_names`).
    box_margin : float, default 1.0
        Gap between the outermost atoms and the box in x and y [µm]; must be
        > 0 so no atom sits on the boundary. z bounds are -0.5 0.5.
    bond_coeffs : array_like, shape (n_bond_types, k), optional
        A ``Bond Coeffs`` section, one row per bond type (row ``t - 1`` for
        type ``t``), written exactly (``repr``). Without it no coefficients
        are written and the engine must set them.
    overwrite : bool, default True
        If False, an existing *path* raises :class:`FileExistsError`.

    Returns
    -------
    LammpsTypes
        Atom type -> node kind and bond type -> class maps, and the topology
        row of each bond.

    Raises
    ------
    TopologyError
        No topology or a missing per-node array.
    GeometryError
        A node with |z| >= 0.5 µm or a non-finite position.
    ParameterError
        Bad *bond_types*, *masses* or *box_margin*.

    Notes
    -----
    Coordinates are written with ``repr`` (shortest exact text of the float64),
    so reading them back as float64 gives the same numbers. Atom IDs are atom
    indices + 1; molecule IDs are ``cell_id + 1``; bonds are listed in
    :func:`~cellase.topology.get_bonds` order (bond-ID bond-type atom1 atom2).
    Bond Coeffs are written only when *bond_coeffs* is given.

    Examples
    --------
    >>> import os, tempfile
    >>> from ase import Atoms
    >>> from cellase import io, topology
    >>> atoms = Atoms(positions=[[0, 0, 0], [1, 0, 0], [1, 1, 0]])
    >>> _ = topology.set_bonds(atoms, [0, 1], [1, 2], ["cortex", "membrane"])
    >>> p = os.path.join(tempfile.mkdtemp(), "cell.data")
    >>> t = io.write_lammps_data(p, atoms, bond_types="per-bond")
    >>> t.bond_types
    {1: 'cortex', 2: 'membrane'}
    """
    if bond_types not in _BOND_TYPE_STYLES:
        raise ParameterError(
            f"bond_types={bond_types!r} is not valid; choose one of {list(_BOND_TYPE_STYLES)}"
        )
    if isinstance(box_margin, bool) or not isinstance(box_margin, int | float | np.number):
        raise ParameterError(f"box_margin = {box_margin!r} must be a number > 0 [µm]")
    if not (math.isfinite(box_margin) and box_margin > 0):
        raise ParameterError(f"box_margin = {box_margin!r} must be finite and > 0 [µm]")
    bonds = get_bonds(atoms)
    needed = ["node_kind", "cell_id"] + (["fa"] if fa_type else [])
    for name in needed:
        if name not in atoms.arrays:
            raise TopologyError(
                f"atoms have no {name!r} array; add the per-node arrays with "
                "cellase.topology.ensure_node_arrays"
            )
    n = len(atoms)
    pos = np.asarray(atoms.positions, dtype=np.float64)
    if not np.all(np.isfinite(pos)):
        k = int(np.flatnonzero(~np.isfinite(pos).all(axis=1))[0])
        raise GeometryError(f"atom {k} has a non-finite position {pos[k].tolist()}")
    bad_z = np.abs(pos[:, 2]) >= 0.5
    if np.any(bad_z):
        k = int(np.flatnonzero(bad_z)[0])
        raise GeometryError(
            f"atom {k} has z = {float(pos[k, 2])!r} µm; a 2D LAMMPS box needs |z| < 0.5 "
            "(use z = 0)"
        )
    kinds = np.asarray(atoms.arrays["node_kind"]).astype(np.int64)
    if n and (kinds.min() < 0 or kinds.max() >= len(NODE_KINDS)):
        raise TopologyError(f"node_kind codes must be in [0, {len(NODE_KINDS) - 1}]")
    atype = kinds + 1
    type_names = list(NODE_KINDS)
    if fa_type:
        atype[np.asarray(atoms.arrays["fa"], dtype=bool)] = len(NODE_KINDS) + 1
        type_names.append(FA_TYPE_NAME)
    mass = _masses(masses, type_names)
    mol = np.asarray(atoms.arrays["cell_id"]).astype(np.int64) + 1

    m = len(bonds)
    if bond_types == "class":
        btype = bonds.fibre_class.astype(np.int64) + 1
        bmap = {c + 1: name for c, name in enumerate(FIBRE_CLASSES)}
    else:
        btype = np.arange(1, m + 1, dtype=np.int64)
        bmap = {k + 1: FIBRE_CLASSES[c] for k, c in enumerate(bonds.fibre_class.tolist())}

    if n:
        lo = pos[:, :2].min(axis=0) - box_margin
        hi = pos[:, :2].max(axis=0) + box_margin
    else:
        lo = np.full(2, -float(box_margin))
        hi = np.full(2, float(box_margin))
    xlo, ylo = (float(v) for v in lo)
    xhi, yhi = (float(v) for v in hi)

    lines = [
        "cellase network: LAMMPS data file, atom_style bond, lengths in um, 2D (z = 0)",
        "",
        f"{n} atoms",
        f"{len(type_names)} atom types",
        f"{m} bonds",
        f"{len(bmap)} bond types",
        "",
        f"{xlo!r} {xhi!r} xlo xhi",
        f"{ylo!r} {yhi!r} ylo yhi",
        "-0.5 0.5 zlo zhi",
        "",
        "Masses",
        "",
    ]
    for k, (mk, name) in enumerate(zip(mass, type_names, strict=True)):
        lines.append(f"{k + 1} {mk!r}  # {name}")
    if bond_coeffs is not None:
        coeffs = np.asarray(bond_coeffs, dtype=np.float64)
        if coeffs.ndim != 2 or coeffs.shape[0] != len(bmap) or not np.all(np.isfinite(coeffs)):
            raise ParameterError(
                f"bond_coeffs must be a finite array of shape ({len(bmap)}, k), one row per "
                f"bond type; got shape {coeffs.shape}"
            )
        lines += ["", "Bond Coeffs", ""]
        lines += [
            f"{t + 1} " + " ".join(repr(v) for v in row) for t, row in enumerate(coeffs.tolist())
        ]
    lines += ["", "Atoms  # bond", ""]
    x, y, z = (pos[:, d].tolist() for d in range(3))
    rows = zip(mol.tolist(), atype.tolist(), x, y, z, strict=True)
    lines += [f"{k + 1} {mo} {t} {u!r} {v!r} {w!r}" for k, (mo, t, u, v, w) in enumerate(rows)]
    if m:
        lines += ["", "Bonds", ""]
        ends = zip(btype.tolist(), bonds.i.tolist(), bonds.j.tolist(), strict=True)
        lines += [f"{k + 1} {t} {i + 1} {j + 1}" for k, (t, i, j) in enumerate(ends)]
    text = "\n".join(lines) + "\n"
    with _atomic_path(path, overwrite) as tmp:
        tmp.write_text(text, encoding="ascii")
    return LammpsTypes(
        atom_types={k + 1: name for k, name in enumerate(type_names)},
        bond_types=bmap,
        bond_style=bond_types,
        bond_rows=np.array(bonds.rows, dtype=np.int64),
    )


# --------------------------------------------------------------------------
# Trajectories for MDAnalysis: LAMMPS data file + DCD
# --------------------------------------------------------------------------

_TRAJECTORY_MODES = ("w", "a", "x")
#: CHARMM version written in the DCD header (as MDAnalysis and NAMD do).
_DCD_CHARMM_VERSION = 24
#: DELTA of the DCD header, in AKMA time units (1 AKMA = 48.88821 fs): one
#: optimiser step reads as 1 ps in MDAnalysis (``ts.time`` ≈ the step number).
_DCD_DELTA_AKMA = 1.0 / 4.888821e-2
_DCD_HEADER = struct.Struct("<i4s4i4iifi8iii")  # the 84-byte header record, with its markers
_DCD_NTITLE = 3


def trajectory_paths(path: PathLike) -> tuple[Path, Path]:
    """The LAMMPS data and DCD file names of a trajectory *path*.

    A path ending in ``.dcd`` or ``.data`` names the pair by its stem; any
    other path is a prefix to which ``.data`` and ``.dcd`` are appended.

    Examples
    --------
    >>> [p.name for p in trajectory_paths("out/relax.dcd")]
    ['relax.data', 'relax.dcd']
    >>> [p.name for p in trajectory_paths("out/run.1")]
    ['run.1.data', 'run.1.dcd']
    """
    p = Path(os.fspath(path))
    base = p.with_suffix("") if p.suffix.lower() in (".dcd", ".data") else p
    return Path(f"{base}.data"), Path(f"{base}.dcd")


def _dcd_titles(data_name: str) -> bytes:
    lines = [
        f"cellase relaxation trajectory (cellase {_package_version()})",
        "positions in um written as-is (DCD readers label them Angstrom)",
        f"topology: {data_name} (LAMMPS data, atom_style bond)",
    ]
    return b"".join(line.encode("ascii", "replace")[:80].ljust(80) for line in lines[:_DCD_NTITLE])


def _dcd_header(n_atoms: int, nset: int, istart: int, nsavc: int, nstep: int, titles: bytes):
    """Header, title and NATOM records of a CHARMM-style DCD (no unit cell, 3 dims)."""
    ntitle = len(titles) // 80
    head = _DCD_HEADER.pack(
        84, b"CORD", nset, istart, nsavc, nstep, 0, 0, 0, 0,
        0,  # NAMNF: no fixed atoms (every frame holds every atom)
        _DCD_DELTA_AKMA,
        0,  # no unit-cell block
        0, 0, 0, 0, 0, 0, 0, 0,
        _DCD_CHARMM_VERSION, 84,
    )  # fmt: skip
    size = 4 + 80 * ntitle
    title = struct.pack("<ii", size, ntitle) + titles + struct.pack("<i", size)
    return head + title + struct.pack("<iii", 4, n_atoms, 4)


@dataclass(frozen=True)
class _DcdInfo:
    n_atoms: int
    nset: int
    istart: int
    nsavc: int
    header_size: int
    n_whole: int  # whole frames present (from the file size)


def _read_dcd_info(path: Path) -> _DcdInfo:
    """Header of a DCD written by :class:`TrajectoryWriter` (or one of the same layout)."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        raw = fh.read(_DCD_HEADER.size)
        if len(raw) < _DCD_HEADER.size:
            raise FileFormatError(f"{path} is too short for a DCD header ({size} bytes)")
        v = _DCD_HEADER.unpack(raw)
        if v[0] != 84 or v[1] != b"CORD" or v[-1] != 84:
            raise FileFormatError(
                f"{path} is not a little-endian DCD coordinate file (no 84/'CORD' header "
                "record) as cellase.io.TrajectoryWriter writes"
            )
        nset, istart, nsavc = v[2], v[3], v[4]
        namnf, has_cell, four_dims, version = v[10], v[12], v[13], v[-2]
        if version == 0 or has_cell or four_dims or namnf:
            raise FileFormatError(
                f"{path} is a DCD of another layout than cellase.io.TrajectoryWriter's "
                f"(CHARMM version {version}, unit cell {has_cell}, 4 dims {four_dims}, "
                f"{namnf} fixed atoms); to append, write a new trajectory with mode='w'"
            )
        raw = fh.read(4)
        tsize = struct.unpack("<i", raw)[0] if len(raw) == 4 else -1
        if tsize < 4 or (tsize - 4) % 80:
            raise FileFormatError(f"{path}: bad DCD title record size {tsize}")
        fh.seek(tsize, os.SEEK_CUR)
        tail = fh.read(16)
        if len(tail) < 16:
            raise FileFormatError(f"{path}: truncated DCD header")
        end, four, n_atoms, four2 = struct.unpack("<4i", tail)
        if end != tsize or four != 4 or four2 != 4 or n_atoms < 0:
            raise FileFormatError(f"{path}: damaged DCD header (title or NATOM record)")
        header_size = fh.tell()
    frame = 3 * (4 * n_atoms + 8)
    return _DcdInfo(n_atoms, nset, istart, nsavc, header_size, (size - header_size) // frame)


def _frame_bytes(positions: NDArray) -> bytes:
    """One DCD frame: the X, Y and Z records (float32, little-endian, Fortran markers)."""
    xyz = np.asarray(positions, dtype="<f4")
    marker = struct.pack("<i", 4 * len(xyz))
    return b"".join(marker + np.ascontiguousarray(xyz[:, d]).tobytes() + marker for d in range(3))


class TrajectoryWriter:
    """Write a relaxation trajectory that MDAnalysis reads with its bond topology.

    Two files: ``<stem>.data``, a LAMMPS data file of the network
    (:func:`write_lammps_data`, bond types by fibre class, so that each bond's
    class is its MDAnalysis bond type, see :func:`bond_type_names`), and
    ``<stem>.dcd``, a binary CHARMM/NAMD DCD file with one frame of positions
    per :meth:`write`. Read them back with :func:`read_trajectory`.

    Parameters
    ----------
    path : str or os.PathLike
        ``<stem>.dcd``, ``<stem>.data`` or a prefix ``<stem>``
        (:func:`trajectory_paths`); its directory must exist.
    atoms : ase.Atoms
        The network (with a topology and the ``node_kind`` and ``cell_id``
        arrays). The data file is written from it; :meth:`write` without an
        argument writes *its* current positions, so pass the Atoms the
        optimiser moves.
    interval : int, default 1
        Optimiser steps between frames: used by :meth:`attach` and stored as
        the DCD's NSAVC. :meth:`write` itself writes every time it is called.
    mode : {"w", "a", "x"}, default "w"
        ``"w"``: (over)write both files. ``"x"``: like ``"w"`` but raise
        :class:`FileExistsError` if either file exists. ``"a"``: append
        frames to an existing DCD of the same number of atoms (a partial
        last frame of an interrupted run is cut off first; the data file is
        kept, or written if missing); without an existing DCD, like ``"w"``.

    Attributes
    ----------
    data_path, dcd_path : pathlib.Path
        The two files.
    n_atoms : int
        Atoms per frame.
    n_frames : int
        Frames in the DCD so far.
    interval : int
        As given.
    steps : list of int
        Optimiser step of each frame written by this writer: the ``step``
        passed to :meth:`write` / :meth:`finish` (:meth:`attach` passes the
        optimiser's), else the DCD's regular grid ``ISTART + k * interval``.
    types : LammpsTypes or None
        Type numbering of the data file written (None if ``mode="a"`` kept
        an existing one).

    Raises
    ------
    ParameterError
        *interval* not a positive int, or an unknown *mode*.
    TopologyError
        *atoms* lacks a topology or a per-node array; in mode ``"a"``, an
        existing DCD with another number of atoms.
    FileFormatError
        In mode ``"a"``, an existing file that is not such a DCD.

    Notes
    -----
    The constructor writes no frame: the first :meth:`write` (ASE calls
    observers at step 0 too, before the first step) writes frame 0.

    **Units.** Positions are written as they are, in µm, as float32.
    MDAnalysis labels DCD lengths Å; with no unit conversion between Å and
    its own length unit (Å), the numbers it returns are the µm values
    (``convert_units`` changes nothing). The header's DELTA makes one
    optimiser step read as 1 "ps": ``ts.time`` of frame k is ``ISTART + k *
    interval`` (exactly so through :func:`read_trajectory`; a frame written
    off that grid, like the final one of :meth:`finish`, keeps its step only
    in :attr:`steps`).

    **Layout** (little-endian; each record framed by its byte length as a
    4-byte int before and after, as Fortran unformatted files are): header
    record of 84 bytes — ``"CORD"``, NSET (frames), ISTART, NSAVC (=
    *interval*), NSTEP (last step written), four zeros, NAMNF = 0 (no fixed
    atoms), DELTA (float32), 0 (no unit cell), eight zeros, CHARMM version
    24; title record (NTITLE = 3 lines of 80 characters); NATOM record; then
    per frame the X, Y and Z records of NATOM float32 each. No unit-cell
    block: MDAnalysis reports no box dimensions.

    **Interruption.** Every :meth:`write` appends a whole frame, updates the
    header counts in place and flushes to the operating system, so a run that
    stops at any point (an exception, a killed process) leaves a DCD that
    reads with the frames written so far.

    Examples
    --------
    >>> import os, tempfile
    >>> import numpy as np
    >>> from ase import Atoms
    >>> from cellase import io, topology
    >>> atoms = Atoms(positions=[[0, 0, 0], [1, 0, 0], [1, 1, 0]])
    >>> _ = topology.set_bonds(atoms, [0, 1], [1, 2], ["cortex", "ventral_sf"])
    >>> stem = os.path.join(tempfile.mkdtemp(), "relax")
    >>> with io.TrajectoryWriter(stem, atoms) as traj:
    ...     for k in range(3):
    ...         atoms.positions[:, 0] *= 1.1
    ...         traj.write()
    >>> traj.n_frames, traj.dcd_path.name, traj.data_path.name
    (3, 'relax.dcd', 'relax.data')
    >>> u = io.read_trajectory(stem)                                  # doctest: +SKIP
    >>> len(u.trajectory), [io.bond_type_names()[b.type] for b in u.bonds]  # doctest: +SKIP
    (3, ['cortex', 'ventral_sf'])

    As an ASE observer, with the final state written once:

    >>> import cellase
    >>> cell = cellase.relaxation.prepare(cellase.build.endothelial_cell(seed=1))
    >>> cell.calc = cellase.calculators.NetworkCalculator(activated=True)
    >>> opt = cellase.optimize.Newton(cell, logfile=None, norm="l2")
    >>> traj = io.TrajectoryWriter(stem + "_cell.dcd", cell, interval=10)
    >>> traj.attach(opt)
    >>> opt.run(fmax=1e-3)
    True
    >>> traj.finish(step=opt.nsteps) == len(range(0, opt.nsteps, 10)) + 1
    True
    """

    def __init__(
        self, path: PathLike, atoms: Atoms, *, interval: int = 1, mode: str = "w"
    ) -> None:
        if not isinstance(atoms, Atoms):
            raise TypeError(f"expected an ase.Atoms, got {type(atoms).__name__}")
        if isinstance(interval, bool) or not isinstance(interval, int | np.integer):
            raise ParameterError(f"interval = {interval!r} must be an int >= 1 (optimiser steps)")
        if interval < 1:
            raise ParameterError(f"interval = {interval!r} must be >= 1 (optimiser steps)")
        if mode not in _TRAJECTORY_MODES:
            raise ParameterError(
                f"mode = {mode!r} is not valid; choose one of {_TRAJECTORY_MODES}"
            )
        self.data_path, self.dcd_path = trajectory_paths(path)
        self.atoms = atoms
        self.n_atoms = len(atoms)
        self.interval = int(interval)
        self.steps: list[int] = []
        self.types: LammpsTypes | None = None
        self._node_id = (
            np.array(atoms.arrays["node_id"], copy=True) if "node_id" in atoms.arrays else None
        )
        self._fh = None
        self._last: bytes | None = None
        self._frame_size = 3 * (4 * self.n_atoms + 8)

        if mode == "x":
            for p in (self.data_path, self.dcd_path):
                if p.exists():
                    raise FileExistsError(
                        errno.EEXIST, "trajectory file exists; use mode='w' to replace it", str(p)
                    )
        if mode == "a" and self.dcd_path.is_file():
            self._open_append()
        else:
            self.types = write_lammps_data(self.data_path, atoms, bond_types="class")
            self._istart = 0
            self._n_frames = 0
            self._header_size = 0
            self._fh = open(self.dcd_path, "wb")
            header = _dcd_header(self.n_atoms, 0, 0, self.interval, 0, self._titles())
            self._header_size = len(header)
            self._fh.write(header)
            self._fh.flush()

    def _titles(self) -> bytes:
        return _dcd_titles(self.data_path.name)

    def _open_append(self) -> None:
        info = _read_dcd_info(self.dcd_path)
        if info.n_atoms != self.n_atoms:
            raise TopologyError(
                f"{self.dcd_path} holds frames of {info.n_atoms} atoms; these atoms are "
                f"{self.n_atoms}: append only the same network (or use mode='w')"
            )
        if info.nsavc != self.interval and info.n_whole:
            raise ParameterError(
                f"interval = {self.interval} differs from the existing trajectory's "
                f"{info.nsavc} ({self.dcd_path}); append with interval={info.nsavc}"
            )
        if not self.data_path.is_file():
            self.types = write_lammps_data(self.data_path, self.atoms, bond_types="class")
        self._istart = info.istart if info.n_whole else 0
        self._n_frames = info.n_whole
        self._header_size = info.header_size
        self._fh = open(self.dcd_path, "r+b")
        end = info.header_size + info.n_whole * self._frame_size
        self._fh.truncate(end)  # a partial frame of an interrupted run
        if info.n_whole:
            self._fh.seek(end - self._frame_size)
            self._last = self._fh.read(self._frame_size)
        self._fh.seek(end)
        self._update_header(self._istart + max(info.n_whole - 1, 0) * self.interval)

    # ------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        """Frames in the DCD so far."""
        return self._n_frames

    @property
    def closed(self) -> bool:
        """True once :meth:`close` (or :meth:`finish`) was called."""
        return self._fh is None

    def __repr__(self) -> str:
        state = "closed" if self.closed else "open"
        return (
            f"TrajectoryWriter({str(self.dcd_path)!r}, n_atoms={self.n_atoms}, "
            f"n_frames={self.n_frames}, interval={self.interval}, {state})"
        )

    def _update_header(self, nstep: int) -> None:
        fh = self._fh
        end = fh.tell()
        fh.seek(8)  # NSET, ISTART, NSAVC, NSTEP follow the marker and "CORD"
        fh.write(struct.pack("<4i", self._n_frames, self._istart, self.interval, nstep))
        fh.seek(end)
        fh.flush()

    def _frame(self, atoms: Atoms | None) -> bytes:
        if atoms is None:
            atoms = self.atoms
        elif not isinstance(atoms, Atoms):
            raise TypeError(f"expected an ase.Atoms or None, got {type(atoms).__name__}")
        if len(atoms) != self.n_atoms:
            raise TopologyError(
                f"cannot write a frame of {len(atoms)} atoms to {self.dcd_path.name}: the "
                f"trajectory has {self.n_atoms} atoms (write the same atoms, in the same order)"
            )
        if self._node_id is not None and "node_id" in atoms.arrays:
            same = np.array_equal(atoms.arrays["node_id"], self._node_id)
            if not same:
                raise TopologyError(
                    f"the atoms' node_id order differs from that of the trajectory "
                    f"{self.dcd_path.name}: write the same atoms, in the same order"
                )
        return _frame_bytes(atoms.positions)

    def write(self, atoms: Atoms | None = None, *, step: int | None = None) -> None:
        """Append one frame: the positions of *atoms* [µm] (default: the writer's atoms).

        Parameters
        ----------
        atoms : ase.Atoms, optional
            The same network as at construction (same atoms, same order); its
            positions are written as float32.
        step : int, optional
            Optimiser step of the frame (recorded in :attr:`steps`; the
            first frame's step becomes the DCD's ISTART).

        Raises
        ------
        TopologyError
            Another number of atoms, or another ``node_id`` order.
        ValueError
            The writer is closed.
        """
        if self._fh is None:
            raise ValueError(f"cannot write to {self.dcd_path.name}: the trajectory is closed")
        frame = self._frame(atoms)
        if step is not None:
            step = int(step)
        if self._n_frames == 0:
            self._istart = 0 if step is None else step
        if step is None:
            step = self._istart + self._n_frames * self.interval
        self._fh.write(frame)
        self._n_frames += 1
        self._last = frame
        self.steps.append(step)
        self._update_header(step)

    def __call__(self, atoms: Atoms | None = None) -> None:
        """Same as :meth:`write` (so the writer itself can be an ASE observer)."""
        self.write(atoms)

    def attach(self, optimizer) -> None:
        """Attach to an ASE optimiser: a frame every :attr:`interval` steps, with its step.

        ASE calls observers at step 0 and after every step whose number is a
        multiple of the interval; the writer writes its own atoms (the ones
        the optimiser moves) and records ``optimizer.nsteps`` in :attr:`steps`.
        """
        optimizer.attach(self._observe, self.interval, optimizer)

    def _observe(self, optimizer) -> None:
        self.write(step=optimizer.nsteps)

    def finish(self, atoms: Atoms | None = None, *, step: int | None = None) -> int:
        """Write the final state unless it is the last frame already, then close.

        Parameters
        ----------
        atoms : ase.Atoms, optional
            The final state (default: the writer's atoms).
        step : int, optional
            Its optimiser step (see :meth:`write`).

        Returns
        -------
        int
            Frames in the finished trajectory.
        """
        if self._fh is None:
            raise ValueError(f"cannot finish {self.dcd_path.name}: the trajectory is closed")
        if self._frame(atoms) != self._last:
            self.write(atoms, step=step)
        self.close()
        return self._n_frames

    def close(self) -> None:
        """Close the DCD file (the header is up to date after every write). Idempotent."""
        if self._fh is not None:
            fh, self._fh = self._fh, None
            fh.close()

    def __enter__(self) -> TrajectoryWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_trajectory(path: PathLike, **universe_kwargs: Any):
    """Read a trajectory written by :class:`TrajectoryWriter` as an MDAnalysis Universe.

    Parameters
    ----------
    path : str or os.PathLike
        ``<stem>.dcd``, ``<stem>.data`` or the prefix ``<stem>``.
    **universe_kwargs
        Passed to :class:`MDAnalysis.Universe` (e.g. ``in_memory=True``).

    Returns
    -------
    MDAnalysis.Universe
        Topology from ``<stem>.data`` (``format="DATA"``, ``atom_style="id
        resid type x y z"``: atom index = atom index of the Atoms, ``resid`` =
        ``cell_id + 1``, atom types as :func:`atom_type_names`, bond types as
        :func:`bond_type_names`), frames from ``<stem>.dcd``; positions are
        the µm values (MDAnalysis calls them Å), ``ts.time`` is the optimiser
        step on the DCD's grid (see :class:`TrajectoryWriter`).

    Raises
    ------
    ImportError
        MDAnalysis is not installed (``pip install MDAnalysis``).
    FileNotFoundError
        One of the two files is missing.
    FileFormatError
        The DCD is not one of :class:`TrajectoryWriter`'s layout.

    Notes
    -----
    MDAnalysis merges bonds that join the same two atoms: where a network
    has two such bonds (two relayed perinuclear SFs sharing an FA and their
    nuclear relay point), ``len(u.bonds)`` is less than the topology's bond
    count. Cache ``u.bonds``: each access rebuilds the group (~0.1 s at 20k
    bonds).

    Examples
    --------
    Bond lengths per fibre class over the frames:

    >>> import numpy as np
    >>> u = read_trajectory("relax.dcd")                             # doctest: +SKIP
    >>> bonds = u.bonds                                              # doctest: +SKIP
    >>> names = bond_type_names()
    >>> cls = np.array([names[b.type] for b in bonds])               # doctest: +SKIP
    >>> for ts in u.trajectory:                                      # doctest: +SKIP
    ...     sf = bonds.values()[cls == "ventral_sf"]  # lengths [µm]
    """
    try:
        import MDAnalysis
    except ImportError as exc:
        raise ImportError(
            "reading a trajectory needs MDAnalysis, which is not installed: "
            "pip install MDAnalysis (or pip install 'cellase[test]')"
        ) from exc
    data, dcd = trajectory_paths(path)
    for p in (data, dcd):
        if not p.is_file():
            raise FileNotFoundError(errno.ENOENT, "trajectory file not found", str(p))
    info = _read_dcd_info(dcd)
    kwargs: dict[str, Any] = {"dt": float(max(info.nsavc, 1))}  # ts.time = optimiser step
    kwargs.update(universe_kwargs)
    return MDAnalysis.Universe(
        str(data),
        str(dcd),
        topology_format="DATA",
        format="DCD",
        atom_style="id resid type x y z",
        **kwargs,
    )
