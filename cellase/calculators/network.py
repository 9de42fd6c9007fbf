"""Vectorised NumPy calculator of a fibre network (energy, forces, sparse Hessian)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from ase import Atoms
from ase.calculators.calculator import Calculator, all_changes
from numpy.typing import NDArray

from .. import law
from ..errors import GeometryError, TopologyError
from ..topology import TOPOLOGY_KEY, Bonds, get_bonds, get_topology

__all__ = [
    "BondNetworkCalculator",
    "HessianPattern",
    "NetworkCalculator",
    "assemble_hessian",
    "bond_vectors",
    "check_positions",
]


def check_positions(positions: NDArray) -> None:
    """Raise GeometryError if any position is NaN or infinite (names the first atom)."""
    with np.errstate(over="ignore", invalid="ignore"):
        if np.isfinite(np.sum(positions)):  # the common case in one pass (overflow: see below)
            return
    bad = ~np.isfinite(positions).all(axis=1)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise GeometryError(
            f"atom {k} has a non-finite position {positions[k].tolist()}: "
            f"{int(bad.sum())} atom(s) are not finite (NaN or inf); positions must be finite µm"
        )


def bond_vectors(positions: NDArray, i: NDArray, j: NDArray) -> NDArray:
    """In-plane bond vectors ``x_j − x_i`` (m, 2) [µm], checked for the law.

    Raises GeometryError for a non-finite position (:func:`check_positions`)
    and TopologyError for a bond of zero length (its direction, force and
    stiffness are undefined).
    """
    check_positions(positions)
    xy = np.ascontiguousarray(positions[:, :2])
    d = np.take(xy, j, axis=0) - np.take(xy, i, axis=0)  # 4× faster than xy[j] - xy[i]
    zero = (d[:, 0] == 0.0) & (d[:, 1] == 0.0)
    if zero.any():
        k = int(np.flatnonzero(zero)[0])
        raise TopologyError(
            f"bond {k} (atoms {i[k]}-{j[k]}) has zero length: its direction, force "
            "and stiffness are undefined; move one of its nodes"
        )
    return d


class HessianPattern:
    """The sparsity pattern of a network's in-plane Hessian, built once.

    Assembling the Hessian by COO → CSR conversion sorts all 16 entries of
    every bond on each call; with the pattern (and the position of each
    entry in it) computed once per topology, an assembly is a single
    ``bincount``. Every matrix made from one pattern shares its ``indptr``
    and ``indices`` arrays (so consumers can cache work on the pattern).

    Parameters
    ----------
    i, j : ndarray of int
        Atom indices of the bond ends.
    n_atoms : int
        Number of atoms; the matrix is (2 n_atoms) × (2 n_atoms), DOF ``2 a + c``.
    """

    def __init__(self, i: NDArray, j: NDArray, n_atoms: int):
        n, n2, m = int(n_atoms), 2 * int(n_atoms), len(i)
        # node pairs of each bond's four 2×2 blocks: (i,i) +k, (j,j) +k, (i,j) −k, (j,i) −k;
        # the DOF pattern is the node pattern with every pair expanded to its 2×2 block, so
        # the sort is over 4 keys per bond instead of 16 (a 2,000-cell monolayer: 3 s, not 14 s)
        a = np.concatenate([i, j, i, j]).astype(np.int64)
        b = np.concatenate([i, j, j, i]).astype(np.int64)
        pairs, pair_of = np.unique(a * n + b, return_inverse=True)
        row_node, col_node = pairs // n, pairs % n
        degree = np.bincount(row_node, minlength=n)  # stored pairs per node row
        first = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(degree, out=first[1:])
        # DOF row 2a + c holds columns 2b, 2b + 1 of every pair (a, b), b ascending:
        # entry (a, b, c, c') sits at 4 first[a] + 2 c degree[a] + 2 (pair − first[a]) + c'
        base = 4 * first[row_node] + 2 * (np.arange(len(pairs)) - first[row_node])
        c = np.arange(2)
        offset = 2 * c[None, :, None] * degree[row_node][:, None, None] + c[None, None, :]
        where = base[:, None, None] + offset  # (pairs, c, c')
        dtype = np.int32 if n2 < 2**31 else np.int64
        self.indices = np.empty(4 * len(pairs), dtype=dtype)
        self.indices[where.ravel()] = (
            (2 * col_node[:, None, None] + c[None, None, :]).repeat(2, axis=1).ravel()
        )
        self.indptr = np.zeros(n2 + 1, dtype=dtype)
        np.cumsum(np.repeat(2 * degree, 2), out=self.indptr[1:])
        # slot of each bond's 16 entries, in the order assemble() lays out its values
        self._slot = where[pair_of.reshape(4, m)].ravel()
        self.shape = (n2, n2)
        self.n_bonds = m
        # with one bond per node pair (the rule), each off-diagonal block is one bond's −k
        # (scattered), and only the diagonal blocks sum: half the work of summing all 16 m
        off = pair_of[2 * m :]
        self._split = bool(len(off) == 0 or np.bincount(off).max() == 1)
        if self._split:
            self._off = self._slot[8 * m :]
            diag_slot = self._slot[: 8 * m]
            hit = np.zeros(len(self.indices), bool)
            hit[diag_slot] = True
            self._diag = np.flatnonzero(hit)  # the diagonal blocks' slots, ascending
            where_in = np.empty(len(self.indices), dtype=np.int64)
            where_in[self._diag] = np.arange(len(self._diag))
            self._diag_of = where_in[diag_slot]

    def assemble(self, k: NDArray) -> sp.csr_matrix:
        """The Hessian from per-bond 2×2 stiffness blocks ``k`` (m, 2, 2) [nN/µm]."""
        k = np.asarray(k, dtype=float).reshape(self.n_bonds, 4)
        if not self._split:
            vals = np.concatenate([k, k, -k, -k]).ravel()
            data = np.bincount(self._slot, weights=vals, minlength=len(self.indices))
        else:
            data = np.empty(len(self.indices))
            minus = -k.ravel()
            data[self._off[: 4 * self.n_bonds]] = minus
            data[self._off[4 * self.n_bonds :]] = minus
            both = np.concatenate([k, k]).ravel()
            data[self._diag] = np.bincount(self._diag_of, weights=both, minlength=len(self._diag))
        return sp.csr_matrix((data, self.indices, self.indptr), shape=self.shape, copy=False)


def assemble_hessian(bonds: Bonds, k: NDArray, n_atoms: int) -> sp.csr_matrix:
    """Global in-plane Hessian from per-bond 2×2 stiffness blocks.

    Parameters
    ----------
    bonds : Bonds
        Resolved bonds (ends ``i``, ``j``).
    k : ndarray, shape (m, 2, 2)
        Bond stiffness blocks d²E/dd² [nN/µm].
    n_atoms : int
        Number of atoms; the matrix is (2 n_atoms) × (2 n_atoms), DOF ``2 a + c``.

    Returns
    -------
    scipy.sparse.csr_matrix
        With sorted indices and no duplicates; explicit zeros where bond
        blocks cancel are kept (the pattern is that of the bond graph). For
        repeated assembly on one topology use :class:`HessianPattern`.
    """
    return HessianPattern(bonds.i, bonds.j, n_atoms).assemble(k)


class BondNetworkCalculator(Calculator):
    """What every cellase network calculator shares.

    The ``activated`` / ``convention`` parameters, the energy convention of
    an Atoms, and cache invalidation when the bond topology changes (ASE's
    own state check compares positions, numbers and cell, not
    ``atoms.info``).
    """

    default_parameters = {"activated": True, "convention": None}
    nolabel = True

    def __init__(self, activated: bool = True, convention: str | None = None, **kwargs):
        if convention is not None:
            law.check_convention(convention)
        super().__init__(activated=activated, convention=convention, **kwargs)
        self._topology_used = None

    def check_state(self, atoms: Atoms, tol: float = 1e-15) -> list[str]:
        """What changed since the last calculation.

        Only positions, the node set (``node_id``) and the topology enter the
        network energy, so only they are compared: ASE's generic check
        (every array, cell, pbc, magmoms) cost a quarter of a Newton run.
        """
        old = self.atoms
        if old is None or len(old) != len(atoms):
            return list(all_changes)
        changes = []
        same = np.array_equal(atoms.positions, old.positions)  # the common case, one pass
        if not same and np.any(np.abs(atoms.positions - old.positions) > tol):
            changes.append("positions")
        if not np.array_equal(atoms.arrays.get("node_id"), old.arrays.get("node_id")):
            changes.append("numbers")
        if atoms.info.get(TOPOLOGY_KEY) is not self._topology_used:
            changes.append("topology")
        return changes

    def convention_for(self, atoms: Atoms) -> str:
        """The energy convention used for *atoms*."""
        conv = self.parameters.convention or atoms.info.get("cellase_convention", "force-strain")
        return law.check_convention(conv)


class NetworkCalculator(BondNetworkCalculator):
    """Energy and forces of a bilinear fibre network, in NumPy.

    Works on any Atoms carrying a cellase topology (:mod:`cellase.topology`).
    The network lives in the z = 0 plane: z forces are zero and the Hessian
    covers the in-plane DOFs only.

    Parameters
    ----------
    activated : bool
        Use the bonds' activation (zero-force length ``a r0``); ``False`` uses
        ``r0`` (the stress-free generated network).
    convention : {"force-strain", "printed"}, optional
        Energy convention (:mod:`cellase.law`); default: the Atoms'
        ``info["cellase_convention"]``, else ``"force-strain"``.

    Examples
    --------
    >>> from ase import Atoms
    >>> from cellase import topology
    >>> from cellase.calculators import NetworkCalculator
    >>> atoms = Atoms(positions=[[0, 0, 0], [1.1, 0, 0]])
    >>> _ = topology.set_bonds(atoms, [0], [1], "cortex", r0=[1.0], k_t=10.0, k_c=1.0)
    >>> atoms.calc = NetworkCalculator()
    >>> round(atoms.get_potential_energy(), 12)
    0.05
    >>> atoms.get_forces()[1].round(12).tolist()    # T = K ε = 1 nN pulling back
    [-1.0, 0.0, 0.0]
    """

    implemented_properties = ["energy", "free_energy", "energies", "forces"]

    def __init__(self, activated: bool = True, convention: str | None = None, **kwargs):
        super().__init__(activated=activated, convention=convention, **kwargs)
        self._bond_cache: tuple | None = None
        self._pattern: HessianPattern | None = None

    def bonds(self, atoms: Atoms) -> Bonds:
        """Resolved bonds of *atoms*, cached while topology and node ids are unchanged."""
        topo = get_topology(atoms)
        ids = atoms.arrays["node_id"]
        cache = self._bond_cache
        if cache is not None and cache[0] is topo and np.array_equal(cache[1], ids):
            return cache[2]
        bonds = get_bonds(atoms)
        self._bond_cache = (topo, ids.copy(), bonds)
        self._pattern = None
        return bonds

    def _law_args(self, atoms: Atoms, positions: NDArray):
        b = self.bonds(atoms)
        d = bond_vectors(positions, b.i, b.j)
        return b, d, (b.r_a(self.parameters.activated), b.k_t, b.k_c, self.convention_for(atoms))

    # -- ASE protocol ----------------------------------------------------------
    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        super().calculate(atoms, properties, system_changes)
        atoms = self.atoms
        pos = atoms.get_positions()
        b, d, args = self._law_args(atoms, pos)
        e_bond, f_j = law.energy_and_forces(d, *args)
        n = len(atoms)
        f = np.zeros((n, 3))
        for c in range(2):
            f[:, c] = np.bincount(b.j, f_j[:, c], n) - np.bincount(b.i, f_j[:, c], n)
        # per-atom energies: half of each bond's energy to each end
        e_atom = 0.5 * (np.bincount(b.i, e_bond, n) + np.bincount(b.j, e_bond, n))
        energy = float(e_bond.sum())
        self.results = {
            "energy": energy,
            "free_energy": energy,
            "energies": e_atom,
            "forces": f,
        }
        self._topology_used = atoms.info.get(TOPOLOGY_KEY)

    def get_bond_energies(self, atoms: Atoms | None = None) -> NDArray:
        """Energy of each bond [nN·µm], in :func:`cellase.topology.get_bonds` order."""
        atoms = atoms if atoms is not None else self.atoms
        _, d, args = self._law_args(atoms, atoms.get_positions())
        return law.energy(d, *args)

    def get_bond_tensions(self, atoms: Atoms | None = None) -> NDArray:
        """Tension of each bond [nN] (positive when stretched), in get_bonds order."""
        atoms = atoms if atoms is not None else self.atoms
        b, d, (r_a, k_t, k_c, conv) = self._law_args(atoms, atoms.get_positions())
        return law.tension(law.lengths(d), r_a, k_t, k_c, conv)[0]

    def get_hessian(self, atoms: Atoms | None = None, modified: bool = False) -> sp.csr_matrix:
        """Sparse in-plane Hessian d²E/dx² [nN/µm], shape (2n, 2n), DOF ``2 a + c``.

        Parameters
        ----------
        atoms : ase.Atoms, optional
            Default: the last Atoms calculated.
        modified : bool
            Drop the negative geometric stiffness of compressed bonds (positive
            semi-definite result; see :func:`cellase.law.bond_stiffness`).
        """
        atoms = atoms if atoms is not None else self.atoms
        if atoms is None:
            raise ValueError("get_hessian needs Atoms (none calculated yet)")
        b, d, args = self._law_args(atoms, atoms.get_positions())
        k = law.bond_stiffness(d, *args, modified=modified)
        if self._pattern is None or self._pattern.shape[0] != 2 * len(atoms):
            self._pattern = HessianPattern(b.i, b.j, len(atoms))
        return self._pattern.assemble(k)
