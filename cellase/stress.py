r"""Stresses of a relaxed network: bond and junction tensions, cell-averaged stresses.

Everything comes from the bond forces of :mod:`cellase.law` at the current
positions: bond tensions ``T_b = dE_b/dr`` [nN], positive when stretched
(:func:`bond_tensions`), the junctions' with the cells they join
(:func:`junction_tensions`), and the cell stresses (:func:`cell_stresses`):

Cell stress (stress resultant, nN/µm)
    The virial average over the cell's own bonds (both ends in the cell),

    .. math::  \sigma_c = \frac{1}{A_c}\sum_{b \in c} T_b\,\hat r_b \otimes \mathbf r_b
               = \frac{1}{A_c}\sum_{b \in c} T_b\, r_b\,\hat r_b\otimes\hat r_b ,

    :math:`\mathbf r_b = \mathbf x_j - \mathbf x_i`, :math:`A_c` the area of
    the cell's **current membrane polygon** (:func:`membrane_polygons`).
    Tension positive (a stretched cell has ``tr σ > 0``); symmetric.
Boundary form
    At equilibrium every free node is balanced, and the same tensor is the
    first moment of the *external* forces on the cell's nodes,

    .. math::  \sigma_c A_c = \sum_{a \in c} (\mathbf x_a - \bar{\mathbf x}_c)\otimes\mathbf F_a ,

    (row: position, column: force; :math:`\bar{\mathbf x}_c` the area
    centroid), :math:`\mathbf F_a` the support forces at the FAs (the force
    the substrate exerts on the cell, ``−RelaxResult.fa_forces``) and the
    junction forces on its membrane nodes (a stretched junction pulls its
    node towards the other cell). It equals the bond form, and is symmetric,
    only at equilibrium (:attr:`CellStresses.mismatch`, ``net_force``,
    ``torque`` measure how far from it).
Junction rule (``junctions=``)
    ``"boundary"`` (default): a junction belongs to no cell; its force acts
    on each cell at that cell's membrane node, so σ_c is the stress of the
    material inside the membrane polygon. ``"split"``: each junction's
    virial ``T r r̂⊗r̂`` goes half to each of its cells (its force acts at the
    bond's midpoint); then ``Σ_c σ_c A_c = Σ_b T_b r̂_b⊗r_b``, the whole
    monolayer's virial (with a free domain edge, minus the first moment of
    the FA forces). The rules differ by ``½ T r`` per junction (≈ 2 δ long).

Positions [µm] are the current ones; stresses are 2-D stress resultants
[nN/µm] (a 3-D stress [kPa] times a thickness [µm]); principal values
largest first, the σ₁ axis at an angle in (−π/2, π/2] from x; mean stress
``tr σ / 2``, maximum shear ``(σ₁ − σ₂)/2``.

Examples
--------
A square ring of four stretched bonds (T = 1 nN, side 2 µm) held at its corners:

>>> import numpy as np
>>> from ase import Atoms
>>> from cellase import topology
>>> from cellase.stress import cell_stresses
>>> sq = Atoms(positions=[[0, 0, 0], [2, 0, 0], [2, 2, 0], [0, 2, 0]])
>>> _ = topology.set_bonds(sq, [0, 1, 2, 3], [1, 2, 3, 0], "membrane",
...                        r0=2 / 1.1, k_t=10.0, k_c=1.0)
>>> sq.arrays["node_kind"][:] = 1; sq.arrays["fa"][:] = True
>>> cs = cell_stresses(sq)                    # σ = 2 T / L I = 1 nN/µm I
>>> cs.stress[0].round(12).tolist(), cs.boundary_stress[0].round(12).tolist()
([[1.0, 0.0], [0.0, 1.0]], [[1.0, 0.0], [0.0, 1.0]])
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import h5py
import numpy as np
import scipy.sparse as sp
from ase import Atoms
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import depth_first_order

from . import law
from .build.geometry import polygon_area, polygon_centroid
from .calculators.network import check_positions
from .errors import FileFormatError, GeometryError, ParameterError, TopologyError
from .io.common import atomic_path, package_version
from .io.hdf5 import write_group
from .io.integrity import LIBVER, read_errors, seal, verify
from .materials import fibre_code
from .topology import Bonds, fixed_dof_mask, get_bonds

__all__ = [
    "JUNCTION_RULES",
    "STRESS_FORMAT",
    "CellStresses",
    "JunctionTensions",
    "NetworkStresses",
    "bond_tensions",
    "cell_stresses",
    "junction_tensions",
    "membrane_polygons",
    "network_stresses",
    "principal_stresses",
    "read_stresses",
    "write_stresses",
]

#: How junction bonds enter the cell stresses (module docstring).
JUNCTION_RULES: tuple[str, ...] = ("boundary", "split")
#: Layout version of the group written by :func:`write_stresses`.
STRESS_FORMAT = 1

_JUNCTION = fibre_code("junction")
_MEMBRANE = fibre_code("membrane")


# -- bonds and junctions ------------------------------------------------------------------


def _convention(atoms: Atoms, convention: str | None) -> str:
    return law.check_convention(convention or atoms.info.get("cellase_convention", "force-strain"))


def _bond_vectors(atoms: Atoms, bonds: Bonds) -> NDArray[np.float64]:
    pos = atoms.get_positions()
    check_positions(pos)
    return pos[bonds.j, :2] - pos[bonds.i, :2]


def bond_tensions(
    atoms: Atoms, *, activated: bool = True, convention: str | None = None
) -> NDArray[np.float64]:
    """Tension of every bond [nN], positive in tension (:func:`~cellase.topology.get_bonds` order).

    Parameters
    ----------
    atoms : ase.Atoms
        A network with a cellase topology; positions [µm].
    activated : bool
        Zero-force length ``a r0`` (True, the relaxed problem) or ``r0``.
    convention : {"force-strain", "printed"}, optional
        Energy convention of :mod:`cellase.law`; default the Atoms'
        ``info["cellase_convention"]``, else ``"force-strain"``.

    Returns
    -------
    ndarray, shape (n_bonds,)
        ``T = dE/dr`` [nN] from :func:`cellase.law.tension`.

    Raises
    ------
    TopologyError, GeometryError
        No topology; a non-finite position.

    Examples
    --------
    >>> from ase import Atoms
    >>> from cellase import topology
    >>> a = Atoms(positions=[[0, 0, 0], [1.1, 0, 0]])
    >>> _ = topology.set_bonds(a, [0], [1], "cortex", r0=[1.0], k_t=10.0, k_c=1.0)
    >>> bond_tensions(a).round(12).tolist()        # K ε = 10 nN × 0.1
    [1.0]
    """
    b = get_bonds(atoms)
    r = np.linalg.norm(_bond_vectors(atoms, b), axis=1)
    return law.tension(r, b.r_a(activated), b.k_t, b.k_c, _convention(atoms, convention))[0]


@dataclass
class JunctionTensions:
    """The junction bonds of a monolayer and their tensions.

    Attributes (m junctions)
    ------------------------
    bonds, i, j : ndarray of int, shape (m,)
        Row in :func:`~cellase.topology.get_bonds` order; atom indices of the ends.
    cells : ndarray of int, shape (m, 2)
        ``cell_id`` of the ``i`` and the ``j`` end.
    tension, length, midpoint : ndarray, shapes (m,), (m,), (m, 2)
        Tension [nN] (positive stretched), current length and midpoint [µm].

    Examples
    --------
    See :func:`junction_tensions`.
    """

    bonds: NDArray[np.int64]
    i: NDArray[np.int64]
    j: NDArray[np.int64]
    cells: NDArray[np.int64]
    tension: NDArray[np.float64]
    length: NDArray[np.float64]
    midpoint: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.bonds)

    def __repr__(self) -> str:
        t = self.tension if len(self) else np.zeros(1)
        return (
            f"JunctionTensions({len(self)} junctions between {len(self.per_pair())} cell pairs, "
            f"tension mean {t.mean():.4g} nN, range [{t.min():.4g}, {t.max():.4g}] nN)"
        )

    def per_pair(self) -> dict[tuple[int, int], float]:
        """Total junction tension [nN] of each pair of neighbouring cells ``(low, high)``."""
        out: dict[tuple[int, int], float] = {}
        for (a, b), t in zip(np.sort(self.cells, axis=1).tolist(), self.tension, strict=True):
            out[(a, b)] = out.get((a, b), 0.0) + float(t)
        return out


def junction_tensions(
    atoms: Atoms,
    *,
    tensions: ArrayLike | None = None,
    activated: bool = True,
    convention: str | None = None,
) -> JunctionTensions:
    """Tension of every junction bond (fibre class ``"junction"``) with the cells it joins.

    Parameters
    ----------
    atoms : ase.Atoms
        A monolayer (``arrays["cell_id"]``); positions [µm].
    tensions : array_like, optional
        All bond tensions [nN] (:func:`bond_tensions`), to avoid recomputing.
    activated, convention
        As :func:`bond_tensions`.

    Returns
    -------
    JunctionTensions
        Empty for a network without junctions.

    Examples
    --------
    >>> from cellase.build import monolayer
    >>> jt = junction_tensions(monolayer(n_cells=2, area=2 * 5000.0, seed=0))
    >>> len(jt) > 0, bool(abs(jt.tension).max() < 1e-9)   # unrelaxed: junctions at rest
    (True, True)
    """
    b = get_bonds(atoms)
    t = _tensions(atoms, b, tensions, activated, convention)
    sel = np.flatnonzero(b.fibre_class == _JUNCTION)
    pos = atoms.get_positions()[:, :2]
    cid = np.asarray(atoms.arrays["cell_id"], dtype=np.int64)
    i, j = b.i[sel], b.j[sel]
    return JunctionTensions(
        bonds=sel,
        i=i,
        j=j,
        cells=np.stack([cid[i], cid[j]], axis=1),
        tension=t[sel],
        length=np.linalg.norm(pos[j] - pos[i], axis=1),
        midpoint=0.5 * (pos[i] + pos[j]),
    )


def _tensions(atoms, b, tensions, activated, convention) -> NDArray[np.float64]:
    if tensions is None:
        return bond_tensions(atoms, activated=activated, convention=convention)
    t = np.asarray(tensions, dtype=float)
    if t.shape != (len(b),) or not np.all(np.isfinite(t)):
        raise ParameterError(
            f"tensions has shape {t.shape}; expected ({len(b)},) finite nN, one per bond in "
            "get_bonds order"
        )
    return t


def membrane_polygons(atoms: Atoms) -> list[NDArray[np.float64]]:
    """The membrane ring of every cell at the current positions, CCW [µm].

    The nodes joined by each cell's ``membrane`` bonds, walked round the ring.

    Parameters
    ----------
    atoms : ase.Atoms
        A cell or monolayer (``arrays["cell_id"]``).

    Returns
    -------
    list of ndarray, shape (k_c, 2)
        In the order of ``numpy.unique(cell_id)`` (the generators' 0 .. n−1).

    Raises
    ------
    TopologyError
        A cell whose membrane bonds are not one closed ring (names the cell).

    Examples
    --------
    >>> from cellase.build import endothelial_cell
    >>> from cellase.build.geometry import polygon_area
    >>> cell = endothelial_cell(seed=1)
    >>> ring = membrane_polygons(cell)[0]
    >>> ref = np.asarray(cell.info["cellase_membrane"])
    >>> bool(abs(polygon_area(ring) - polygon_area(ref)) < 1e-6 * polygon_area(ref))
    True
    """
    b = get_bonds(atoms)
    return _rings(atoms, b)[1]


def _rings(atoms: Atoms, b: Bonds) -> tuple[NDArray[np.int64], list[NDArray[np.float64]]]:
    cid = np.asarray(atoms.arrays["cell_id"], dtype=np.int64)
    cells, n = np.unique(cid), len(atoms)
    pos = atoms.get_positions()[:, :2]
    mem = (b.fibre_class == _MEMBRANE) & (cid[b.i] == cid[b.j])
    bi, bj = b.i[mem], b.j[mem]
    deg = np.bincount(np.r_[bi, bj], minlength=n)
    graph = sp.coo_matrix((np.ones(len(bi)), (bi, bj)), shape=(n, n)).tocsr()
    polys = []
    for c in cells.tolist():
        nodes = np.flatnonzero((cid == c) & (deg > 0))
        if len(nodes) < 3:
            raise TopologyError(
                f"cell {c} has {len(nodes)} membrane node(s): no membrane ring to take its "
                "area from; pass polygons= (one outline per cell, µm)"
            )
        bad = nodes[deg[nodes] != 2]
        if len(bad):
            raise TopologyError(
                f"cell {c}: membrane node {int(bad[0])} has {int(deg[bad[0]])} membrane bonds; "
                "a membrane ring needs exactly 2 per node (pass polygons= instead)"
            )
        ring = depth_first_order(graph, nodes[0], directed=False, return_predecessors=False)
        if len(ring) != len(nodes):  # depth first round a cycle: the ring in order
            raise TopologyError(
                f"cell {c}: its membrane bonds form more than one ring (the ring through "
                f"node {int(nodes[0])} has {len(ring)} of its {len(nodes)} membrane nodes)"
            )
        p = pos[ring]
        polys.append(p if polygon_area(p) > 0 else p[::-1].copy())
    return cells, polys


def _check_polygons(polygons, n_cells: int) -> list[NDArray[np.float64]]:
    if len(polygons) != n_cells:
        raise ParameterError(f"polygons has {len(polygons)} outline(s); expected {n_cells}")
    out = []  # CCW copies
    for k, p in enumerate(polygons):
        a = np.asarray(p, dtype=float)
        if a.ndim != 2 or a.shape[1] != 2 or len(a) < 3 or not np.all(np.isfinite(a)):
            raise ParameterError(
                f"polygons[{k}] has shape {a.shape}; expected (k >= 3, 2) finite points [µm]"
            )
        if (area := polygon_area(a)) == 0.0:
            raise GeometryError(f"polygons[{k}] has zero area")
        out.append(a if area > 0 else a[::-1].copy())
    return out


# -- cell stresses ------------------------------------------------------------------------


def principal_stresses(stress: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Principal values (largest first) and the angle of the first axis of 2×2 stresses.

    Parameters
    ----------
    stress : array_like, shape (..., 2, 2)
        Stresses [any unit, e.g. nN/µm]; the symmetric part is used.

    Returns
    -------
    values, angle : ndarray, shapes (..., 2), (...)
        ``σ₁ ≥ σ₂`` [same unit]; the σ₁ axis from x [rad], in (−π/2, π/2].

    Examples
    --------
    >>> v, a = principal_stresses([[[1.0, 0.0], [0.0, 3.0]]])
    >>> v.tolist(), round(float(a[0]), 6)
    ([[3.0, 1.0]], 1.570796)
    """
    s = np.asarray(stress, dtype=float)
    if s.ndim < 2 or s.shape[-2:] != (2, 2):
        raise ParameterError(f"stress has shape {s.shape}; expected (..., 2, 2)")
    sxx, syy, sxy = s[..., 0, 0], s[..., 1, 1], 0.5 * (s[..., 0, 1] + s[..., 1, 0])
    mean, rad = 0.5 * (sxx + syy), np.hypot(0.5 * (sxx - syy), sxy)
    angle = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    angle = np.where(angle <= -np.pi / 2, angle + np.pi, angle)
    return np.stack([mean + rad, mean - rad], axis=-1), angle


@dataclass
class CellStresses:
    """Cell-averaged stress (stress resultant) of every cell.

    Attributes
    ----------
    cell_ids : ndarray of int, shape (n,)
        The cells, in increasing ``cell_id``.
    area, centroid : ndarray, shapes (n,), (n, 2)
        ``A_c`` [µm²] and area centroid [µm] of the outline (default the
        current membrane polygon).
    stress : ndarray, shape (n, 2, 2)
        Bond form ``(1/A_c) Σ_b T_b r̂_b ⊗ r_b`` [nN/µm], tension positive.
    boundary_stress : ndarray, shape (n, 2, 2)
        Boundary form ``(1/A_c) Σ_a (x_a − x̄_c) ⊗ F_a`` over the external
        forces [nN/µm] (row: position, column: force).
    net_force, torque : ndarray, shapes (n, 2), (n,)
        Sum [nN] and moment about the centroid [nN·µm] of the external
        forces on each cell (0 at equilibrium).
    polygons : list of ndarray
        The outlines used [µm].
    junction_rule : str
        ``"boundary"`` or ``"split"`` (module docstring).

    Examples
    --------
    See :func:`cell_stresses` and the module docstring.
    """

    cell_ids: NDArray[np.int64]
    area: NDArray[np.float64]
    centroid: NDArray[np.float64]
    stress: NDArray[np.float64]
    boundary_stress: NDArray[np.float64]
    net_force: NDArray[np.float64]
    torque: NDArray[np.float64]
    polygons: list[NDArray[np.float64]] = field(repr=False, default_factory=list)
    junction_rule: str = "boundary"

    def __len__(self) -> int:
        return len(self.cell_ids)

    def __repr__(self) -> str:
        m = self.mean_stress  # nN/µm
        return (
            f"CellStresses({len(self)} cells, junctions={self.junction_rule!r}, mean stress "
            f"{m.mean():.4g} nN/µm (range [{m.min():.4g}, {m.max():.4g}]), "
            f"max |bond − boundary| {self.mismatch.max():.3g} nN/µm)"
        )

    @property
    def mean_stress(self) -> NDArray[np.float64]:
        """``tr σ / 2`` per cell [nN/µm] (bond form), positive in tension."""
        return 0.5 * (self.stress[:, 0, 0] + self.stress[:, 1, 1])

    @property
    def principal(self) -> NDArray[np.float64]:
        """Principal stresses ``σ₁ ≥ σ₂`` per cell, shape (n, 2) [nN/µm]."""
        return principal_stresses(self.stress)[0]

    @property
    def principal_angle(self) -> NDArray[np.float64]:
        """Angle of the σ₁ axis from x per cell [rad], in (−π/2, π/2]."""
        return principal_stresses(self.stress)[1]

    @property
    def max_shear(self) -> NDArray[np.float64]:
        """``(σ₁ − σ₂)/2`` per cell [nN/µm] (the anisotropy of the stress)."""
        p = self.principal
        return 0.5 * (p[:, 0] - p[:, 1])

    @property
    def mismatch(self) -> NDArray[np.float64]:
        """``max |σ_bond − σ_boundary|`` per cell [nN/µm] (0 at equilibrium)."""
        return np.abs(self.stress - self.boundary_stress).reshape(len(self), 4).max(axis=1)


def _support_forces(
    atoms: Atoms, b: Bonds, t: NDArray, d: NDArray, fa_indices, fa_forces
) -> NDArray[np.float64]:
    """External (substrate/support) force on every node [nN], (n, 2)."""
    n = len(atoms)
    out = np.zeros((n, 2))
    if fa_forces is None:
        if fa_indices is not None:
            raise ParameterError("fa_indices needs fa_forces (the force on each of those nodes)")
        held = np.asarray(atoms.arrays.get("fa", np.zeros(n, bool)), bool).copy()
        if atoms.constraints:
            held |= fixed_dof_mask(atoms).any(axis=1)
        r = np.linalg.norm(d, axis=1)
        fj = -(t / r)[:, None] * d  # force of each bond on its j end
        f_net = np.zeros((n, 2))
        for c in range(2):
            f_net[:, c] = np.bincount(b.j, fj[:, c], n) - np.bincount(b.i, fj[:, c], n)
        out[held] = -f_net[held]
        return out
    f = np.asarray(fa_forces, dtype=float)
    idx = np.asarray(np.flatnonzero(atoms.arrays["fa"]) if fa_indices is None else fa_indices)
    if idx.ndim != 1 or idx.dtype.kind not in "iu":
        raise ParameterError(f"fa_indices must be a 1-D integer array, got {idx!r:.60}")
    if len(idx) and (idx.min() < 0 or idx.max() >= n):
        raise ParameterError(f"fa_indices out of range [0, {n - 1}]")
    if f.shape != (len(idx), 2) or not np.all(np.isfinite(f)):
        raise ParameterError(
            f"fa_forces has shape {f.shape}; expected ({len(idx)}, 2) finite nN, one row per "
            "index of fa_indices (the force the network exerts on the node)"
        )
    np.add.at(out, idx, -f)
    return out


def cell_stresses(
    atoms: Atoms,
    *,
    fa_indices: ArrayLike | None = None,
    fa_forces: ArrayLike | None = None,
    junctions: str = "boundary",
    polygons: list[ArrayLike] | None = None,
    tensions: ArrayLike | None = None,
    activated: bool = True,
    convention: str | None = None,
) -> CellStresses:
    """Cell-averaged stress of every cell, in the bond and in the boundary form.

    Parameters
    ----------
    atoms : ase.Atoms
        A relaxed cell or monolayer; positions [µm], ``arrays["cell_id"]``.
    fa_indices, fa_forces : array_like, optional
        Held nodes and the force the network exerts on each [nN], as
        ``RelaxResult.fa_indices`` / ``fa_forces`` (with ``fixed_edge`` add
        ``edge_indices`` / ``edge_forces``); the support force is minus that.
        Default: every FA node and every node held by a constraint carries
        the reaction −Σ(its bond forces).
    junctions : {"boundary", "split"}
        How junction bonds enter (module docstring).
    polygons : list of array_like, optional
        One outline per cell [µm], in increasing ``cell_id``; default the
        current membrane rings (:func:`membrane_polygons`).
    tensions : array_like, optional
        All bond tensions [nN] (:func:`bond_tensions`), to avoid recomputing.
    activated, convention
        As :func:`bond_tensions`.

    Returns
    -------
    CellStresses
        Stresses [nN/µm], areas [µm²], net forces [nN] and torques [nN·µm].

    Raises
    ------
    ParameterError, TopologyError
        Unknown ``junctions``, misshaped ``fa_forces``/``fa_indices``/``tensions``/``polygons``;
        no topology, a zero-length bond, a cell without a membrane ring.

    Examples
    --------
    >>> import cellase
    >>> from cellase.build import monolayer
    >>> res = cellase.relax(monolayer(n_cells=2, area=2 * 5000.0, seed=0), fmax=1e-6)
    >>> cs = cell_stresses(res.atoms, fa_indices=res.fa_indices, fa_forces=res.fa_forces)
    >>> bool((cs.mean_stress > 0).all())               # contractile cells are in tension
    True
    >>> bool(cs.mismatch.max() < 1e-6 * abs(cs.stress).max())
    True
    """
    if junctions not in JUNCTION_RULES:
        raise ParameterError(
            f"junctions = {junctions!r} is not a junction rule; valid: {', '.join(JUNCTION_RULES)}"
        )
    b = get_bonds(atoms)
    d = _bond_vectors(atoms, b)
    r = np.linalg.norm(d, axis=1)
    if np.any(r == 0.0):
        k = int(np.flatnonzero(r == 0.0)[0])
        raise TopologyError(
            f"bond {k} (atoms {b.i[k]}-{b.j[k]}) has zero length: its direction is undefined"
        )
    t = _tensions(atoms, b, tensions, activated, convention)
    cid = np.asarray(atoms.arrays["cell_id"], dtype=np.int64)
    if polygons is None:
        cells, polys = _rings(atoms, b)
    else:
        cells = np.unique(cid)
        polys = _check_polygons(polygons, len(cells))
    n_cells, slot = len(cells), np.searchsorted(cells, cid)  # slot: atom -> row of its cell
    area = np.array([polygon_area(p) for p in polys])
    centroid = np.array([polygon_centroid(p) for p in polys]).reshape(n_cells, 2)

    # bond form: virial of each bond T r r̂⊗r̂ = T d⊗d / r
    vir = (t / r)[:, None, None] * d[:, :, None] * d[:, None, :]
    junc = b.fibre_class == _JUNCTION
    own = (cid[b.i] == cid[b.j]) & ~junc
    cross = cid[b.i] != cid[b.j]
    if np.any(cross & ~junc):
        k = int(np.flatnonzero(cross & ~junc)[0])
        raise TopologyError(
            f"bond {k} joins cells {cid[b.i[k]]} and {cid[b.j[k]]} but is not a junction"
        )
    virial = np.zeros((n_cells, 2, 2))
    np.add.at(virial, slot[b.i[own]], vir[own])
    if junctions == "split":
        np.add.at(virial, slot[b.i[junc]], 0.5 * vir[junc])
        np.add.at(virial, slot[b.j[junc]], 0.5 * vir[junc])

    # boundary form: external forces at their points of application
    pos = atoms.get_positions()[:, :2]
    support = _support_forces(atoms, b, t, d, fa_indices, fa_forces)
    loaded = np.flatnonzero(np.any(support != 0.0, axis=1))
    ji, jj = b.i[junc], b.j[junc]
    fji = (t[junc] / r[junc])[:, None] * d[junc]  # a stretched junction pulls i towards j
    mid = 0.5 * (pos[ji] + pos[jj])
    at_i, at_j = (mid, mid) if junctions == "split" else (pos[ji], pos[jj])
    rows = np.concatenate([slot[loaded], slot[ji], slot[jj]])
    where = np.concatenate([pos[loaded], at_i, at_j])
    force = np.concatenate([support[loaded], fji, -fji])
    lever = where - centroid[rows]
    moment = np.zeros((n_cells, 2, 2))
    np.add.at(moment, rows, lever[:, :, None] * force[:, None, :])
    net = np.zeros((n_cells, 2))
    np.add.at(net, rows, force)  # and the torque is the antisymmetric part of the moment
    return CellStresses(
        cell_ids=cells,
        area=area,
        centroid=centroid,
        stress=virial / area[:, None, None],
        boundary_stress=moment / area[:, None, None],
        net_force=net,
        torque=moment[:, 0, 1] - moment[:, 1, 0],
        polygons=polys,
        junction_rule=junctions,
    )


@dataclass
class NetworkStresses:
    """Everything :func:`network_stresses` measures on one relaxed network.

    Attributes
    ----------
    bond_tension : ndarray, shape (n_bonds,)
        Tension of every bond [nN], :func:`~cellase.topology.get_bonds` order.
    junctions : JunctionTensions
        The junction bonds and their tensions [nN].
    cells : CellStresses
        The cell-averaged stresses [nN/µm].
    info : dict
        ``area_strain``, ``engine`` (and ``load``, its label) from a RelaxResult.

    Examples
    --------
    See :func:`network_stresses`.
    """

    bond_tension: NDArray[np.float64]
    junctions: JunctionTensions
    cells: CellStresses
    info: dict = field(default_factory=dict)

    def __repr__(self) -> str:
        return (
            f"NetworkStresses({len(self.bond_tension)} bonds, {len(self.junctions)} junctions, "
            f"{len(self.cells)} cells, mean cell stress {self.cells.mean_stress.mean():.4g} nN/µm)"
        )


def network_stresses(
    result_or_atoms, *, junctions: str = "boundary", polygons: list[ArrayLike] | None = None
) -> NetworkStresses:
    """Bond tensions, junction tensions and cell stresses of a relaxed network.

    Parameters
    ----------
    result_or_atoms : RelaxResult, CoupledResult or ase.Atoms
        A :class:`cellase.RelaxResult` (its atoms, FA and edge forces [nN]), a
        :class:`cellase.CoupledResult` (its FA forces f_C; ``engine`` is its
        method) or relaxed Atoms (support forces as :func:`cell_stresses`'s default).
    junctions, polygons
        As :func:`cell_stresses`.

    Returns
    -------
    NetworkStresses

    Examples
    --------
    >>> import cellase
    >>> from cellase.build import monolayer
    >>> res = cellase.relax(monolayer(n_cells=2, area=2 * 5000.0, seed=0), fmax=1e-6)
    >>> ns = network_stresses(res)
    >>> len(ns.cells), len(ns.junctions) > 0, ns.info["area_strain"]
    (2, True, 0.0)
    """
    kw, info, res, atoms = {}, {}, result_or_atoms, result_or_atoms
    fa_f = getattr(res, "fa_forces", getattr(res, "fa_forces_cell", None))  # Relax/CoupledResult
    if not isinstance(res, Atoms) and hasattr(res, "atoms") and fa_f is not None:
        atoms = res.atoms
        idx = np.r_[res.fa_indices, getattr(res, "edge_indices", np.empty(0, np.int64))]
        f = np.r_[fa_f, getattr(res, "edge_forces", np.empty((0, 2)))].reshape(-1, 2)
        kw = {"fa_indices": idx.astype(np.int64), "fa_forces": f}
        how = getattr(res, "engine", getattr(res, "method", ""))
        info = {"area_strain": float(res.area_strain), "engine": str(how)}
        if hasattr(getattr(res, "load", None), "label"):  # the load case, when relax records it
            info["load"] = str(res.load.label)
    elif not isinstance(res, Atoms):
        raise ParameterError(
            "network_stresses needs a RelaxResult or ase.Atoms, got "
            f"{type(result_or_atoms).__name__}"
        )
    t = bond_tensions(atoms)
    return NetworkStresses(
        bond_tension=t,
        junctions=junction_tensions(atoms, tensions=t),
        cells=cell_stresses(atoms, tensions=t, junctions=junctions, polygons=polygons, **kw),
        info=info,
    )


# -- HDF5 ---------------------------------------------------------------------------------

_CELL_FIELDS = ("cell_ids", "area", "centroid", "stress", "boundary_stress", "net_force", "torque")
_JUNCTION_FIELDS = ("bonds", "i", "j", "cells", "tension", "length", "midpoint")


def _write_stress_group(g: h5py.Group, st: NetworkStresses) -> None:
    g.attrs["cellase_stress_format"] = STRESS_FORMAT
    g.attrs["cellase_version"] = package_version()
    g.attrs["junction_rule"] = st.cells.junction_rule
    g.attrs["units"] = "tension nN, stress nN/µm, area µm², position µm, torque nN·µm"
    for k, v in st.info.items():
        g.attrs[f"info_{k}"] = v
    g["bond_tension"] = st.bond_tension
    for name, obj, fields in (
        ("junctions", st.junctions, _JUNCTION_FIELDS),
        ("cells", st.cells, _CELL_FIELDS),
    ):
        sub = g.create_group(name)
        for f in fields:
            sub[f] = getattr(obj, f)
    sub["polygon_sizes"] = np.array([len(p) for p in st.cells.polygons], dtype=np.int64)
    sub["polygon_points"] = np.concatenate([*st.cells.polygons, np.empty((0, 2))])
    seal(g)


def _read_stress_group(root: h5py.Group, where: str) -> NetworkStresses:
    g = root.get("stresses")
    if not isinstance(g, h5py.Group) or "cellase_stress_format" not in g.attrs:
        raise FileFormatError(f"{where} has no 'stresses' group (write it with write_stresses)")
    version = int(g.attrs["cellase_stress_format"])
    if version > STRESS_FORMAT:
        raise FileFormatError(
            f"{where} has stress format {version}, newer than this cellase reads "
            f"(<= {STRESS_FORMAT}); upgrade cellase"
        )
    verify(g, where)
    jg, cg = g["junctions"], g["cells"]
    sizes = cg["polygon_sizes"][()]
    polys = np.split(cg["polygon_points"][()], np.cumsum(sizes)[:-1]) if len(sizes) else []
    info = {k[5:]: g.attrs[k] for k in g.attrs if k.startswith("info_")}
    info = {k: v.item() if isinstance(v, np.generic) else v for k, v in info.items()}
    return NetworkStresses(
        bond_tension=g["bond_tension"][()],
        junctions=JunctionTensions(**{n: jg[n][()] for n in _JUNCTION_FIELDS}),
        cells=CellStresses(
            **{n: cg[n][()] for n in _CELL_FIELDS},
            polygons=[np.asarray(p) for p in polys],
            junction_rule=str(g.attrs["junction_rule"]),
        ),
        info=info,
    )


def write_stresses(
    target: str | os.PathLike | h5py.Group,
    stresses: NetworkStresses,
    atoms: Atoms | None = None,
    *,
    overwrite: bool = True,
) -> None:
    """Store stresses (and the network they belong to) in HDF5.

    Layout: group ``stresses`` (attributes ``cellase_stress_format``,
    ``junction_rule``, ``info_*``; ``bond_tension`` [nN]; ``junctions/<field>``
    and ``cells/<field>`` as the dataclasses, outlines as ``polygon_points``
    [µm] + ``polygon_sizes``) and, with *atoms*, group ``network`` in the
    layout of :mod:`cellase.io.hdf5`; both sealed (:mod:`cellase.io.integrity`).

    Parameters
    ----------
    target : path or h5py.Group
        A file (written atomically; replaced if *overwrite*, else
        FileExistsError) or an open writable group (e.g. a store's case).
    stresses : NetworkStresses
        From :func:`network_stresses`.
    atoms : ase.Atoms, optional
        The relaxed network, stored beside them.
    overwrite : bool
        For a path: replace an existing file.

    Raises
    ------
    ParameterError, ValueError
        *stresses* is not a NetworkStresses; the group has a ``stresses`` /
        ``network`` member already.

    Examples
    --------
    >>> import os, tempfile, cellase
    >>> from cellase.build import monolayer
    >>> res = cellase.relax(monolayer(n_cells=2, area=2 * 5000.0, seed=0), fmax=1e-6)
    >>> ns = network_stresses(res)
    >>> p = os.path.join(tempfile.mkdtemp(), "stresses.h5")
    >>> write_stresses(p, ns, res.atoms)
    >>> back = read_stresses(p)
    >>> bool(np.array_equal(back.cells.stress, ns.cells.stress)), back.info["area_strain"]
    (True, 0.0)
    """
    if not isinstance(stresses, NetworkStresses):
        raise ParameterError(
            f"stresses must be a NetworkStresses (from network_stresses), got "
            f"{type(stresses).__name__}"
        )
    if isinstance(target, h5py.Group):
        for name in ("stresses",) + (("network",) if atoms is not None else ()):
            if name in target:
                raise ValueError(f"HDF5 group {target.name!r} already has a {name!r} member")
        _write_both(target, stresses, atoms)
        return
    with (
        atomic_path(target, overwrite) as tmp,
        h5py.File(tmp, "w", track_order=True, libver=LIBVER) as f,
    ):
        _write_both(f, stresses, atoms)


def _write_both(root: h5py.Group, stresses: NetworkStresses, atoms: Atoms | None) -> None:
    if atoms is not None:
        write_group(root.create_group("network"), atoms)
    _write_stress_group(root.create_group("stresses"), stresses)


def read_stresses(target: str | os.PathLike | h5py.Group) -> NetworkStresses:
    """Read what :func:`write_stresses` stored (the network: ``io.read_group(f["network"])``).

    Parameters
    ----------
    target : path or h5py.Group
        The file, or the group given to :func:`write_stresses`.

    Returns
    -------
    NetworkStresses

    Raises
    ------
    FileNotFoundError, FileFormatError
        No such file; not HDF5, no stresses in it, a newer format or damage.

    Examples
    --------
    See :func:`write_stresses`.
    """
    if isinstance(target, h5py.Group):
        return _read_stress_group(target, f"{target.file.filename}:{target.name}")
    p = os.fspath(target)
    if not os.path.exists(p):
        raise FileNotFoundError(f"no such stress file: {p}")
    if not h5py.is_hdf5(p):
        raise FileFormatError(f"{p} is not an HDF5 file (not a cellase stress file)")
    with read_errors(p):
        f = h5py.File(p, "r")
    with f:
        return _read_stress_group(f, p)
