"""The cellase HDF5 network file (format version 2): :func:`write`, :func:`read`.

:func:`write` / :func:`read` store one network (an :class:`ase.Atoms` with
its :class:`~cellase.topology.Topology`) so that it comes back bit for bit:
every per-atom array with its dtype and shape, the cell, pbc, the bond table
(dangling bonds of deleted nodes included), ``atoms.info`` and the
constraints. :func:`write_group` / :func:`read_group` do the same inside any
:class:`h5py.Group`, so that a study file can hold many networks.

Layout of a network group (the file root for :func:`write`)::

    /                                    attributes (metadata):
        cellase_format   int64           2 (this layout; 1: the same without
                                         checksums); readers refuse newer
        cellase_sha256   str             digest of the whole group (every dataset
                                         carries its own too): cellase.io.integrity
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
``%25`` and ``%2F`` (HDF5 names cannot contain ``/``; :func:`h5name`).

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
"""

from __future__ import annotations

import errno
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from ase import Atoms
from ase.constraints import FixAtoms, dict2constraint
from numpy.typing import NDArray

from ..errors import FileFormatError
from ..topology import TOPOLOGY_KEY, Topology
from .common import PathLike, atomic_path, package_version
from .integrity import LIBVER, READ_ERRORS, read_errors, seal, verify

__all__ = [
    "FORMAT_VERSION",
    "FileFormatError",
    "read",
    "read_group",
    "write",
    "write_group",
]

#: Version of the HDF5 layout written by :func:`write` (root attribute ``cellase_format``).
FORMAT_VERSION = 2


# --------------------------------------------------------------------------
# small helpers
# --------------------------------------------------------------------------


def h5name(key: str) -> str:
    """HDF5 member name of an array / info *key*: ``%``, ``/`` escaped (see the layout).

    ``%`` becomes ``%25`` and ``/`` becomes ``%2F``; the name ``"."`` (which
    HDF5 would read as the group itself) becomes ``%2E``.

    Parameters
    ----------
    key : str
        A non-empty ``atoms.arrays`` or ``atoms.info`` key.

    Returns
    -------
    str
        The dataset (or attribute) name under which the entry is stored.

    Raises
    ------
    ValueError
        *key* is empty.

    Examples
    --------
    >>> h5name("grid/values%"), h5name(".")
    ('grid%2Fvalues%25', '%2E')
    """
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
    name = h5name(key)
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
        h5name(name)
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
            h5name(key)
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
    a["cellase_version"] = package_version()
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
    seal(group)  # last: the digests cover everything above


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
    with read_errors(group.file.filename, group.name):
        _check_format(group, where)
        if int(group.attrs["cellase_format"]) >= 2:
            verify(group)
    try:
        return _read_group(group, where)
    except READ_ERRORS as exc:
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
        name = h5name(key)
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
    with (
        atomic_path(path, overwrite) as tmp,
        h5py.File(tmp, "w", track_order=True, libver=LIBVER) as f,
    ):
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
    with read_errors(p):
        f = h5py.File(p, "r")
    with f:
        return read_group(f)
