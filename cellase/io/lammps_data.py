"""LAMMPS data files of a network (``atom_style bond``), readable by MDAnalysis.

:func:`write_lammps_data` writes ``atom_style bond`` (``atom-ID molecule-ID
atom-type x y z``) with Masses and Bonds, readable by LAMMPS ``read_data``
and by MDAnalysis::

    MDAnalysis.Universe(path, format="DATA", atom_style="id resid type x y z")

Atom IDs are the atom indices + 1, molecule IDs ``cell_id + 1``, atom types
``node_kind + 1`` (optionally a 4th type for FA nodes), bond IDs follow
:func:`cellase.topology.get_bonds` order. :func:`atom_type_names` and
:func:`bond_type_names` map the type numbers (as MDAnalysis' type strings) to
node kind and fibre class names.

Examples
--------
>>> import os, tempfile
>>> from ase import Atoms
>>> from cellase import io, topology
>>> atoms = Atoms(positions=[[0, 0, 0], [1, 0, 0], [1, 1, 0]])
>>> _ = topology.set_bonds(atoms, i=[0, 1], j=[1, 2], fibre_class="cortex")
>>> types = io.write_lammps_data(os.path.join(tempfile.mkdtemp(), "cell.data"), atoms)
>>> types.bond_types[1], atom_type_names()["1"]
('cortex', 'cortex')
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from ase import Atoms
from numpy.typing import ArrayLike, NDArray

from ..errors import GeometryError, ParameterError, TopologyError
from ..materials import FIBRE_CLASSES, NODE_KINDS
from ..topology import get_bonds
from .common import PathLike, atomic_path

__all__ = [
    "LammpsTypes",
    "atom_type_names",
    "bond_type_names",
    "write_lammps_data",
]

_BOND_TYPE_STYLES = ("class", "per-bond")
#: Atom type name of the FA nodes with ``write_lammps_data(fa_type=True)``.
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
        Target file (written atomically, like :func:`cellase.io.write`).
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
    with atomic_path(path, overwrite) as tmp:
        tmp.write_text(text, encoding="ascii")
    return LammpsTypes(
        atom_types={k + 1: name for k, name in enumerate(type_names)},
        bond_types=bmap,
        bond_style=bond_types,
        bond_rows=np.array(bonds.rows, dtype=np.int64),
    )
