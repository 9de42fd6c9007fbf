"""Bond topology carried by an :class:`ase.Atoms` (the cellase data model).

A cell or monolayer is one ``ase.Atoms`` in the z = 0 plane. Per-node data live
in ``atoms.arrays`` (so ASE slices, deletes, reorders and copies them):

========================  =======  =============================================
array                     dtype    meaning
========================  =======  =============================================
``node_id``               int64    stable identity of a node (never reused)
``node_kind``             int8     index into :data:`cellase.materials.NODE_KINDS`
``fa``                    bool     the node is a focal adhesion
``cell_id``               int32    which cell of a monolayer (0 for one cell)
``reference``             float64  (n, 3) reference position X [µm]
========================  =======  =============================================

The bonds are one immutable :class:`Topology` in ``atoms.info["cellase_topology"]``.
It refers to nodes by ``node_id``, not by index, so it stays right when atoms
are deleted, sliced or reordered: :func:`get_bonds` resolves it against the
current ``node_id`` array and drops bonds that lost an end. Because it is
never mutated in place (every change stores a new object), Atoms that share
it after slicing cannot corrupt each other; ``atoms.copy()`` deep-copies it.

Examples
--------
>>> import numpy as np
>>> from ase import Atoms
>>> from cellase import topology
>>> atoms = Atoms(positions=[[0, 0, 0], [1, 0, 0], [2, 0, 0]])
>>> topology.set_bonds(atoms, i=[0, 1], j=[1, 2], fibre_class="cortex",
...                    r0=[1.0, 1.0], activation=0.95, k_t=29.1, k_c=2.91)
Topology(2 bonds: cortex=2)
>>> del atoms[0]
>>> b = topology.get_bonds(atoms)
>>> b.i.tolist(), b.j.tolist()
([0], [1])
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
from ase import Atoms
from ase.constraints import FixAtoms, FixCartesian
from numpy.typing import ArrayLike, NDArray

from .errors import TopologyError
from .materials import FIBRE_CLASSES, NODE_KINDS, fibre_code

__all__ = [
    "TOPOLOGY_KEY",
    "Bonds",
    "Topology",
    "ensure_node_arrays",
    "fixed_dof_mask",
    "format_summary",
    "get_bonds",
    "get_topology",
    "has_bonds",
    "set_bonds",
    "summary",
    "update_bonds",
]

TOPOLOGY_KEY = "cellase_topology"

_BOND_VALUE_FIELDS = ("fibre_class", "r0", "activation", "k_t", "k_c", "fibre_id")


def _frozen(a: ArrayLike, dtype) -> NDArray:
    out = np.array(a, dtype=dtype, copy=True).reshape(-1)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class Topology:
    """Stored bond table (immutable; ends given by ``node_id``).

    Attributes
    ----------
    a, b : ndarray of int64
        ``node_id`` of the two ends of each bond.
    fibre_class : ndarray of int8
        Index into :data:`cellase.materials.FIBRE_CLASSES`.
    r0 : ndarray of float64
        Generated (stress-free, unactivated) length [µm].
    activation : ndarray of float64
        Activation a; the zero-force length is ``a * r0`` once activated.
    k_t, k_c : ndarray of float64
        Tensile and compressive axial stiffness [nN].
    fibre_id : ndarray of int64
        Fibre a bond belongs to: a relayed perinuclear SF has two bonds with
        one id; every other bond is a fibre of its own.
    """

    a: NDArray
    b: NDArray
    fibre_class: NDArray
    r0: NDArray
    activation: NDArray
    k_t: NDArray
    k_c: NDArray
    fibre_id: NDArray

    DTYPES = {
        "a": np.int64,
        "b": np.int64,
        "fibre_class": np.int8,
        "r0": np.float64,
        "activation": np.float64,
        "k_t": np.float64,
        "k_c": np.float64,
        "fibre_id": np.int64,
    }

    def __post_init__(self):
        n = None
        for name, dt in self.DTYPES.items():
            arr = _frozen(getattr(self, name), dt)
            object.__setattr__(self, name, arr)
            if n is None:
                n = len(arr)
            elif len(arr) != n:
                raise TopologyError(f"bond field {name!r} has {len(arr)} entries, expected {n}")
        self._validate()

    def _validate(self) -> None:
        if np.any(self.a == self.b):
            k = int(np.flatnonzero(self.a == self.b)[0])
            raise TopologyError(f"bond {k} joins node {self.a[k]} to itself")
        bad_cls = (self.fibre_class < 0) | (self.fibre_class >= len(FIBRE_CLASSES))
        if np.any(bad_cls):
            raise TopologyError(f"fibre_class codes must be in [0, {len(FIBRE_CLASSES) - 1}]")
        for name, cond, want in (
            ("r0", ~(self.r0 > 0), "> 0"),
            ("activation", ~(self.activation > 0), "> 0"),
            ("k_t", ~(self.k_t >= 0), ">= 0 and not NaN"),
            ("k_c", ~(self.k_c >= 0), ">= 0 and not NaN"),
        ):
            if np.any(cond):
                k = int(np.flatnonzero(cond)[0])
                raise TopologyError(
                    f"bond {k}: {name} = {getattr(self, name)[k]!r} is invalid; must be {want}"
                )

    def __len__(self) -> int:
        return len(self.a)

    def __repr__(self) -> str:
        counts = np.bincount(self.fibre_class, minlength=len(FIBRE_CLASSES))
        body = ", ".join(f"{c}={n}" for c, n in zip(FIBRE_CLASSES, counts, strict=True) if n)
        return f"Topology({len(self)} bonds: {body})"

    def __deepcopy__(self, memo):
        return self  # immutable: sharing is safe and keeps copies cheap

    def columns(self) -> dict[str, NDArray]:
        """All fields as a dict of arrays (for I/O)."""
        return {name: getattr(self, name) for name in self.DTYPES}


@dataclass(frozen=True, eq=False)
class Bonds:
    """Bonds resolved against the current atoms: ends as atom *indices*.

    Attributes are those of :class:`Topology` with ``i``, ``j`` (atom indices)
    instead of node ids, plus ``rows``, the row of each bond in the stored
    :class:`Topology` (used by :func:`update_bonds`).
    """

    i: NDArray
    j: NDArray
    fibre_class: NDArray
    r0: NDArray
    activation: NDArray
    k_t: NDArray
    k_c: NDArray
    fibre_id: NDArray
    rows: NDArray

    def __len__(self) -> int:
        return len(self.i)

    def r_a(self, activated: bool = True) -> NDArray:
        """Zero-force lengths: ``activation * r0`` if *activated*, else ``r0`` [µm]."""
        return self.activation * self.r0 if activated else self.r0.copy()

    def of_class(self, name: str) -> NDArray:
        """Boolean mask of the bonds of fibre class *name*."""
        return self.fibre_class == fibre_code(name)

    def lengths(self, positions: ArrayLike) -> NDArray:
        """Current bond lengths for *positions* (n, 3) [µm]."""
        p = np.asarray(positions, dtype=float)
        return np.linalg.norm(p[self.j] - p[self.i], axis=1)


def ensure_node_arrays(atoms: Atoms) -> None:
    """Give *atoms* the per-node arrays of the data model where missing.

    New nodes get fresh ``node_id`` values (larger than any present), kind
    ``cortex``, no FA flag, ``cell_id`` 0 and their current position as
    reference.
    """
    n = len(atoms)
    if "node_id" not in atoms.arrays:
        atoms.new_array("node_id", np.arange(n, dtype=np.int64))
    defaults = {
        "node_kind": (np.zeros(n, np.int8), None),
        "fa": (np.zeros(n, bool), None),
        "cell_id": (np.zeros(n, np.int32), None),
        "reference": (atoms.get_positions().astype(np.float64), (3,)),
    }
    for name, (value, _) in defaults.items():
        if name not in atoms.arrays:
            atoms.new_array(name, value)
    ids = atoms.arrays["node_id"]
    if len(np.unique(ids)) != n:
        raise TopologyError("node_id values are not unique")
    kinds = atoms.arrays["node_kind"]
    if n and (kinds.min() < 0 or kinds.max() >= len(NODE_KINDS)):
        raise TopologyError(f"node_kind codes must be in [0, {len(NODE_KINDS) - 1}]")


def _broadcast(value: ArrayLike, m: int, name: str) -> NDArray:
    arr = np.asarray(value)
    if arr.ndim == 0:
        return np.full(m, arr.item())
    if arr.shape != (m,):
        raise TopologyError(f"bond field {name!r} has shape {arr.shape}, expected ({m},)")
    return arr


def set_bonds(
    atoms: Atoms,
    i: ArrayLike,
    j: ArrayLike,
    fibre_class: str | ArrayLike,
    r0: ArrayLike | None = None,
    activation: ArrayLike = 1.0,
    k_t: ArrayLike = 0.0,
    k_c: ArrayLike = 0.0,
    fibre_id: ArrayLike | None = None,
) -> Topology:
    """Replace the bonds of *atoms* with new ones given by atom indices.

    Parameters
    ----------
    atoms : ase.Atoms
        Gets the per-node arrays (:func:`ensure_node_arrays`) if missing.
    i, j : array_like of int
        Atom indices of the two ends.
    fibre_class : str or array_like
        A class name for all bonds, or per-bond names or codes.
    r0 : array_like, optional
        Generated lengths [µm]; default: the current distances.
    activation, k_t, k_c : float or array_like
        Per bond or one value for all.
    fibre_id : array_like of int, optional
        Default: every bond a fibre of its own (``0 .. m-1``).

    Returns
    -------
    Topology
        The stored table.
    """
    ensure_node_arrays(atoms)
    i = np.asarray(i, dtype=np.int64).reshape(-1)
    j = np.asarray(j, dtype=np.int64).reshape(-1)
    m = len(i)
    if len(j) != m:
        raise TopologyError(f"i has {m} entries but j has {len(j)}")
    n = len(atoms)
    for name, idx in (("i", i), ("j", j)):
        if m and (idx.min() < 0 or idx.max() >= n):
            raise TopologyError(f"bond end index in {name} out of range [0, {n - 1}]")
    if isinstance(fibre_class, str):
        cls = np.full(m, fibre_code(fibre_class), np.int8)
    else:
        raw = np.asarray(fibre_class).reshape(-1)
        cls = np.array([fibre_code(c) for c in raw] if raw.dtype.kind in "US" else raw)
        cls = _broadcast(cls, m, "fibre_class")
    if r0 is None:
        p = atoms.get_positions()
        r0 = np.linalg.norm(p[j] - p[i], axis=1)
    ids = atoms.arrays["node_id"]
    topo = Topology(
        a=ids[i],
        b=ids[j],
        fibre_class=cls,
        r0=_broadcast(r0, m, "r0"),
        activation=_broadcast(activation, m, "activation"),
        k_t=_broadcast(k_t, m, "k_t"),
        k_c=_broadcast(k_c, m, "k_c"),
        fibre_id=np.arange(m) if fibre_id is None else _broadcast(fibre_id, m, "fibre_id"),
    )
    atoms.info[TOPOLOGY_KEY] = topo
    return topo


def has_bonds(atoms: Atoms) -> bool:
    """True if *atoms* carries a cellase bond topology."""
    return isinstance(atoms.info.get(TOPOLOGY_KEY), Topology)


def get_topology(atoms: Atoms) -> Topology:
    """The stored :class:`Topology` of *atoms* (raises TopologyError if absent)."""
    topo = atoms.info.get(TOPOLOGY_KEY)
    if not isinstance(topo, Topology):
        raise TopologyError(
            "these Atoms carry no cellase bond topology; build them with "
            "cellase.build.* or cellase.topology.set_bonds"
        )
    if "node_id" not in atoms.arrays:
        raise TopologyError("Atoms have a topology but no 'node_id' array")
    return topo


def get_bonds(atoms: Atoms) -> Bonds:
    """Resolve the topology of *atoms* to atom indices.

    Bonds with an end that is no longer among the atoms are left out.
    """
    topo = get_topology(atoms)
    ids = np.asarray(atoms.arrays["node_id"])
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]

    def locate(nid: NDArray) -> tuple[NDArray, NDArray]:
        pos = np.searchsorted(sorted_ids, nid)
        pos_c = np.minimum(pos, max(len(ids) - 1, 0))
        found = (pos < len(ids)) & (sorted_ids[pos_c] == nid) if len(ids) else pos < 0
        return order[pos_c] if len(ids) else pos, found

    ia, fa = locate(topo.a)
    ib, fb = locate(topo.b)
    keep = fa & fb
    rows = np.flatnonzero(keep)
    return Bonds(
        i=ia[keep],
        j=ib[keep],
        rows=rows,
        **{name: getattr(topo, name)[keep] for name in _BOND_VALUE_FIELDS},
    )


def update_bonds(atoms: Atoms, **values: ArrayLike) -> Topology:
    """Store new per-bond values (``activation``, ``k_t``, ``k_c``, ``r0``, ...).

    Each value is a scalar or an array aligned with :func:`get_bonds` order.
    Bonds not present in *atoms* (dangling after a deletion) keep theirs.

    Examples
    --------
    >>> from cellase.build import endothelial_cell
    >>> atoms = endothelial_cell(seed=1)
    >>> b = get_bonds(atoms)
    >>> _ = update_bonds(atoms, k_t=1.1 * b.k_t)
    >>> bool(np.allclose(get_bonds(atoms).k_t, 1.1 * b.k_t))
    True
    """
    unknown = set(values) - set(_BOND_VALUE_FIELDS)
    if unknown:
        raise TopologyError(
            f"cannot update bond field(s) {sorted(unknown)}; valid: {list(_BOND_VALUE_FIELDS)}"
        )
    topo = get_topology(atoms)
    rows = get_bonds(atoms).rows
    new = {}
    for name, v in values.items():
        col = np.array(getattr(topo, name), copy=True)
        col[rows] = _broadcast(v, len(rows), name)
        new[name] = col
    topo = replace(topo, **new)
    atoms.info[TOPOLOGY_KEY] = topo
    return topo


def summary(atoms: Atoms) -> dict[str, Any]:
    """Counts of a network: nodes, FAs, bonds, and fibres per class.

    Returns
    -------
    dict
        ``n_nodes``, ``n_fa``, ``n_bonds``, ``n_cells``, ``fibres`` (number of
        fibres per class; a relayed perinuclear SF counts once), ``bonds``
        (number of bonds per class) and ``nodes`` (nodes per kind).

    Examples
    --------
    >>> import cellase
    >>> s = cellase.summary(cellase.build.endothelial_cell(seed=1))
    >>> s["n_fa"], s["fibres"]["ventral_sf"], s["fibres"]["perinuclear_sf"]
    (281, 37, 18)
    """
    b = get_bonds(atoms)
    fibres: dict[str, int] = {}
    bonds: dict[str, int] = {}
    for code, name in enumerate(FIBRE_CLASSES):
        mask = b.fibre_class == code
        if name == "junction" and not mask.any():
            continue
        bonds[name] = int(mask.sum())
        fibres[name] = int(len(np.unique(b.fibre_id[mask])))
    kinds = np.asarray(atoms.arrays["node_kind"])
    return {
        "n_nodes": len(atoms),
        "n_fa": int(np.count_nonzero(atoms.arrays["fa"])),
        "n_bonds": len(b),
        "n_cells": int(len(np.unique(atoms.arrays["cell_id"]))) if len(atoms) else 0,
        "fibres": fibres,
        "bonds": bonds,
        "nodes": {k: int(np.count_nonzero(kinds == c)) for c, k in enumerate(NODE_KINDS)},
    }


def format_summary(info: Mapping[str, Any]) -> str:
    """A few readable lines for :func:`summary`'s dict."""
    fib = ", ".join(f"{k} {v}" for k, v in info["fibres"].items())
    return (
        f"{info['n_nodes']} nodes ({info['n_fa']} FAs), {info['n_bonds']} bonds, "
        f"{info['n_cells']} cell(s)\nfibres: {fib}"
    )


# keep the field list honest if Topology changes
assert {f.name for f in fields(Topology)} == set(Topology.DTYPES)


def fixed_dof_mask(atoms: Atoms) -> NDArray[np.bool_]:
    """Boolean (n, 2) mask of the in-plane DOFs held by the ASE constraints.

    Understands :class:`ase.constraints.FixAtoms` and
    :class:`ase.constraints.FixCartesian`; any other constraint raises
    ``NotImplementedError`` (the Newton relaxation and the LAMMPS minimisers
    cannot honour it exactly).

    Parameters
    ----------
    atoms : ase.Atoms
        The network with its constraints.

    Returns
    -------
    ndarray of bool, shape (n, 2)
        True where the x (column 0) or y (column 1) coordinate of a node is held.

    Examples
    --------
    >>> from ase import Atoms
    >>> from ase.constraints import FixAtoms, FixCartesian
    >>> atoms = Atoms(positions=[[0, 0, 0], [1, 0, 0], [2, 0, 0]])
    >>> atoms.set_constraint([FixAtoms(indices=[0]), FixCartesian(2, mask=(False, True, False))])
    >>> fixed_dof_mask(atoms).tolist()
    [[True, True], [False, False], [False, True]]
    """
    fixed = np.zeros((len(atoms), 3), bool)
    for c in atoms.constraints:
        if isinstance(c, FixAtoms):
            fixed[c.index] = True
        elif isinstance(c, FixCartesian):
            fixed[c.index] |= np.asarray(c.mask, bool)
        else:
            raise NotImplementedError(
                f"Newton supports FixAtoms and FixCartesian constraints, not {type(c).__name__}"
            )
    return fixed[:, :2]
