"""Sparse Newton relaxation of fibre networks, as an ASE optimiser.

Raw Voronoi networks are stiff over four decades: gradient methods need
10⁴–10⁵ iterations on them (LAMMPS CG: 36k–69k force evaluations to 1 pN on a
cell, ``benchmarks/README.md``), while Newton with the exact (or modified)
Hessian and a sparse direct solve needs 20–35 iterations on a cortex with a
stiff membrane and ~50–300 on the default cell, whose very soft membrane
buckles in compression. The slow part of those runs is local: a few slack
patches (fibres near their zero-force length, held by tiny tensions) where
the residual lingers while the rest has converged. :class:`Newton`'s local
refinement relaxes those patches on their own once the residual is
concentrated in them — 6× faster on a 20-cell monolayer, and what brings the
203-cell monolayer under a minute. See :class:`Newton`.

Calculators are recognised by what they provide, as in ASE (duck typing):
Newton needs ``get_hessian(atoms, modified=...)`` (:func:`calc_hessian`;
ASE's ``SumCalculator`` of such calculators too), and its local refinement
needs a calculator that satisfies the :class:`SupportsLocalRefinement`
protocol — a bond network of the bilinear law: ``bonds(atoms)``,
``convention_for(atoms)``, ``get_hessian`` and ASE ``parameters`` with
``activated``; its patches are solved together by
:class:`cellase.patch_newton.PatchNewton` on those bonds.
:class:`cellase.calculators.NetworkCalculator` is one. The sparse solves go
through :mod:`cellase.linalg` (backends ``"auto"``, ``"cholmod"``,
``"superlu"``, and the iterative ``"amg"`` for networks too large to
factorise, solved inexactly to Newton's forcing terms).
"""

from __future__ import annotations

import warnings
from dataclasses import fields
from typing import Any, Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp
from ase import Atoms
from ase.constraints import FixAtoms
from ase.optimize.optimize import Optimizer
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from .linalg import (
    NotPositiveDefiniteError,
    SymbolicCache,
    check_backend,
    factorize,
    resolve_backend,
)
from .patch_newton import PatchNewton, bracketing_line_search
from .topology import Bonds, fixed_dof_mask, set_bonds

__all__ = [
    "Newton",
    "SupportsLocalRefinement",
    "bond_adjacency",
    "calc_hessian",
    "fixed_dof_mask",
    "patch_networks",
    "residual_patches",
    "subnetwork",
]

#: CHOLMOD mode of Newton's factorisations: the supernodal LLᵀ fails on an
#: indefinite matrix (which is how an indefinite exact Hessian is detected);
#: the simplicial LDLᵀ would not.
CHOLMOD_MODE = "supernodal"

#: Bounds of the forcing term η of an iterative backend (``solver="amg"``):
#: step k is solved to ``‖H p − f‖ ≤ η_k ‖f‖`` with ``η_k = min(0.1, max(1e-6,
#: ‖f_k‖ / ‖f_0‖))`` — shrinking with the force norm, as in Dembo, Eisenstat
#: and Steihaug's ``η_k = O(‖f_k‖)`` (SIAM J. Numer. Anal. 19, 1982), which
#: keeps Newton's local quadratic convergence, normalised by the first force
#: norm so that it does not depend on the unit of force. Direct backends
#: solve exactly. Measured by the backend's first author on the 203-cell
#: monolayer (0 %, 1 pN, CG + AMG on the global steps): cap 0.5 — not
#: converged after 38 global steps; η = 0.1 throughout — 33 steps, 175 s;
#: η = 10⁻² throughout — 17 steps, 153 s; this rule — 15 steps, 137 s.
FORCING_RANGE = (1e-6, 0.1)


@runtime_checkable
class SupportsLocalRefinement(Protocol):
    """What :class:`Newton`'s local refinement needs of a calculator (duck typing, as ASE).

    The refinement relaxes patches of the network with their neighbours
    held, all at once, by :class:`cellase.patch_newton.PatchNewton`, which
    evaluates the bilinear law (:mod:`cellase.law`) on the calculator's bonds
    itself. So a calculator qualifies when its energy is that law summed over
    its bonds, and it provides, besides ASE's energy and forces:

    * ``bonds(atoms)``: the resolved :class:`~cellase.topology.Bonds` of the
      network (the patches are grown along them and cut out of them);
    * ``convention_for(atoms)``: the energy convention;
    * ``get_hessian(atoms, modified=...)``: the sparse in-plane Hessian (of
      the global steps);
    * ``parameters``: ASE's parameters, with ``activated`` (zero-force
      lengths ``a r0``, else ``r0``).

    :class:`cellase.calculators.NetworkCalculator` does; an ASE
    ``SumCalculator`` (network + substrate) does not, so Newton takes only
    global steps on it.

    Examples
    --------
    >>> from cellase.calculators import NetworkCalculator
    >>> isinstance(NetworkCalculator(), SupportsLocalRefinement)
    True
    """

    parameters: Any

    def bonds(self, atoms: Atoms) -> Bonds: ...

    def convention_for(self, atoms: Atoms) -> str: ...

    def get_hessian(self, atoms: Atoms | None = None, modified: bool = False) -> sp.spmatrix: ...


def calc_hessian(calc, atoms: Atoms | None, modified: bool = False) -> sp.csr_matrix | None:
    """The sparse in-plane Hessian of a calculator, or of an ASE ``SumCalculator`` of them.

    A calculator with ``get_hessian(atoms, modified=...)`` answers itself;
    for ASE's ``LinearCombinationCalculator`` family (``SumCalculator``,
    ``MixedCalculator``) the members' Hessians are combined with the same
    weights, e.g. ``SumCalculator([NetworkCalculator(), SubstrateCalculator(m)])``.
    With ``atoms=None`` only checks that one is available (returns None).

    Raises
    ------
    TypeError
        A calculator (or a member) without ``get_hessian``.
    """
    if hasattr(calc, "get_hessian"):
        return None if atoms is None else calc.get_hessian(atoms, modified=modified)
    mixer = getattr(calc, "mixer", None)
    members = getattr(mixer, "calcs", None)
    if members:
        weights = mixer.weights
        hs = [calc_hessian(c, atoms, modified) for c in members]
        if atoms is None:
            return None
        return sum(w * h for w, h in zip(weights, hs, strict=True)).tocsr()
    raise TypeError(
        "Newton needs a calculator with get_hessian(atoms, modified=...), e.g. "
        "cellase.calculators.NetworkCalculator (or an ASE SumCalculator of such), "
        f"got {type(calc).__name__}"
    )


def subnetwork(
    positions: NDArray, bonds: Bonds, nodes: NDArray, n_free: int, convention: str
) -> Atoms:
    """A piece of a network as an Atoms of its own: *bonds* among *nodes*.

    Parameters
    ----------
    positions : ndarray, shape (n, 3)
        Positions of the whole network [µm].
    bonds : Bonds
        Bonds of the piece (indices into the whole network); both ends of
        each must be among *nodes*.
    nodes : ndarray of int
        Atom indices of the piece, in the order of the new Atoms.
    n_free : int
        The first *n_free* nodes are free, the others held by ``FixAtoms``.
    convention : str
        Energy convention stored in ``info["cellase_convention"]``.

    Returns
    -------
    ase.Atoms
    """
    order = np.argsort(nodes)
    li = order[np.searchsorted(nodes[order], bonds.i)]
    lj = order[np.searchsorted(nodes[order], bonds.j)]
    sub = Atoms(positions=positions[nodes])
    set_bonds(
        sub,
        li,
        lj,
        fibre_class=bonds.fibre_class,
        r0=bonds.r0,
        activation=bonds.activation,
        k_t=bonds.k_t,
        k_c=bonds.k_c,
        fibre_id=bonds.fibre_id,
    )
    sub.info["cellase_convention"] = convention
    sub.set_constraint(FixAtoms(indices=np.arange(n_free, len(nodes))))
    return sub


def _bond_subset(bonds: Bonds, mask: NDArray) -> Bonds:
    return Bonds(**{f.name: getattr(bonds, f.name)[mask] for f in fields(bonds)})


def bond_adjacency(bonds: Bonds, n: int) -> sp.csr_matrix:
    """The symmetric node adjacency (n × n) of a network's bonds."""
    adj = sp.coo_matrix((np.ones(len(bonds.i)), (bonds.i, bonds.j)), shape=(n, n))
    return (adj + adj.T).tocsr()


def residual_patches(
    adjacency: sp.csr_matrix,
    f2: NDArray,
    budget: float,
    allowed: NDArray,
    max_nodes: float,
    *,
    rings: int = 3,
    norm: str = "l2",
) -> NDArray | None:
    """Where the residual is: a patch label per node (-1: none), or None if it is spread.

    The region is the set of nodes carrying all but ``budget²`` of the squared
    residual (``norm="l2"``) or each above ``budget`` (``"max"``), grown by
    ``rings`` bond rings and restricted to the ``allowed`` nodes; its patches
    are its connected components. None when the region is empty or has more
    than ``max_nodes`` nodes (a global step is due).

    Parameters
    ----------
    adjacency : scipy.sparse.csr_matrix
        Node adjacency (:func:`bond_adjacency`).
    f2 : ndarray, shape (n,)
        Squared residual of each node.
    budget : float
        Residual left outside the region.
    allowed : ndarray of bool, shape (n,)
        Nodes that may belong to a patch (the free ones).
    max_nodes : float
        Largest region.

    Examples
    --------
    >>> import numpy as np
    >>> chain = sp.diags([np.ones(5), np.ones(5)], [-1, 1], shape=(6, 6)).tocsr()
    >>> f2 = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 4.0])
    >>> residual_patches(chain, f2, 0.1, np.ones(6, bool), 6, rings=1)
    array([-1, -1, -1, -1,  0,  0])
    """
    n = len(f2)
    if norm == "l2":
        ascending = np.sort(f2)  # (a value sort: 8× faster than argsort on 3.8 M nodes)
        # the smallest entries that together carry at most budget² stay out, the k others in
        k = n - int(np.searchsorted(np.cumsum(ascending), budget**2, side="right"))
        active = f2 >= ascending[n - k] if k else np.zeros(n, bool)  # (ties at the edge: in)
    else:
        active = f2 > budget**2
    region = active.copy()
    for _ in range(rings):
        region |= (adjacency @ region.astype(np.float64)) > 0
    region &= allowed
    if not region.any() or region.sum() > max_nodes:
        return None
    nodes = np.flatnonzero(region)
    _, label = connected_components(adjacency[nodes][:, nodes], directed=False)
    patch = np.full(n, -1, dtype=np.int64)
    patch[nodes] = label
    return patch


def patch_networks(positions: NDArray, bonds: Bonds, patch: NDArray, todo, convention: str):
    """Each patch of :func:`residual_patches` as a network of its own, its neighbours held.

    Yields ``(p, nodes, n_in, atoms)`` for each patch label p in *todo*: the
    :func:`subnetwork` of every bond touching the patch, whose first ``n_in``
    nodes (``nodes[:n_in]``, global indices) are the patch's (free) and the
    rest their bonded neighbours (held by ``FixAtoms``). No calculator is set.
    """
    # every bond touching a patch belongs to exactly one (patches are components)
    owner = np.where(patch[bonds.i] >= 0, patch[bonds.i], patch[bonds.j])
    touch = owner >= 0
    sub_bonds = _bond_subset(bonds, touch)
    owner = owner[touch]
    by_owner = np.argsort(owner, kind="stable")
    starts = np.searchsorted(owner[by_owner], np.arange(int(patch.max()) + 2))
    for p in list(todo):
        rows = by_owner[starts[p] : starts[p + 1]]
        pb = _bond_subset(sub_bonds, rows)
        ends = np.unique(np.concatenate([pb.i, pb.j]))
        inside = patch[ends] == p
        nodes = np.concatenate([ends[inside], ends[~inside]])
        n_in = int(inside.sum())
        yield p, nodes, n_in, subnetwork(positions, pb, nodes, n_in, convention)


#: Iteration cap of one patch solve of the local refinement (a patch left
#: unconverged is taken up again by the next round).
LOCAL_STEPS = 200

#: A local-refinement step that leaves more than this fraction of the force
#: norm is followed by one global step: the residual it could not remove is
#: coupled beyond its patches (on a single cell the local steps near the end
#: of an interior relaxation took |f| down by only ~0.8 each, at twice the
#: cost of a global step that converges quadratically there).
LOCAL_MIN_REDUCTION = 0.5


class _FreeBlock:
    """Where each entry of a Hessian's free-DOF block sits in the full Hessian's data.

    Built once per sparsity pattern: an extraction is then one gather of the
    data (SciPy's sparse slicing re-derives the index structure on every
    call: 2 ms of a cell's 30 ms Newton step). After :meth:`reorder` the
    gather builds the block with its rows and columns in a factorisation's
    elimination order, so that the next factorisations of the pattern skip
    the ordering (:class:`cellase.linalg.SPDFactor`'s *perm*).
    """

    def __init__(self, h: sp.csr_matrix, free: NDArray):
        self.pattern = (h.indices.copy(), h.indptr.copy())
        self.free = free
        self.n = len(free)
        self.order = None
        self.ordered = None  # the order of a first factorisation, not yet used to gather
        marker = sp.csr_matrix(
            (np.arange(1, h.nnz + 1, dtype=np.float64), h.indices, h.indptr), shape=h.shape
        )
        self._set(marker[free][:, free].tocsc())

    def _set(self, marker: sp.csc_matrix) -> None:
        marker.sort_indices()
        self.take = marker.data.astype(np.int64) - 1
        self.indices, self.indptr = marker.indices, marker.indptr
        rows = np.repeat(np.arange(self.n), np.diff(marker.indptr))
        self.diag = np.flatnonzero(marker.indices == rows)
        if len(self.diag) != self.n:  # a free node without bonds: no diagonal entry
            self.diag = None

    def fits(self, h: sp.csr_matrix) -> bool:
        """Whether *h* has the pattern this map was built for."""
        indices, indptr = self.pattern  # by value: SciPy's csr_matrix() makes new views
        return (
            len(h.indices) == len(indices)
            and np.array_equal(h.indptr, indptr)
            and np.array_equal(h.indices, indices)
        )

    def reorder(self, order: NDArray) -> None:
        """Gather the block in *order* (an elimination order of the free DOFs) from now on."""
        self.ordered = None
        if self.diag is None:
            return
        marker = sp.csc_matrix(
            (self.take + 1.0, self.indices, self.indptr), shape=(self.n, self.n)
        )
        self._set(marker[order][:, order].tocsc())
        self.order = np.asarray(order)

    def extract(self, h: sp.csr_matrix, shift: float) -> sp.csc_matrix:
        """The free block of *h* plus ``shift`` × its mean |diagonal| on the diagonal."""
        if self.diag is None:
            sub = h[self.free][:, self.free].tocsc()
            scale = max(float(np.mean(np.abs(sub.diagonal()))), np.finfo(float).tiny)
            return (sub + shift * scale * sp.identity(self.n, format="csc")).tocsc()
        data = h.data[self.take]
        scale = max(float(np.mean(np.abs(data[self.diag]))), np.finfo(float).tiny)
        data[self.diag] += shift * scale
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


class Newton(Optimizer):
    """Sparse Newton minimiser with a modified Hessian and a backtracking line search.

    Each step solves ``(H + σ I) p = f`` over the free in-plane DOFs, where
    ``H`` is the calculator's sparse Hessian with the negative geometric
    stiffness of compressed bonds dropped (positive semi-definite) and ``σ``
    a tiny shift (``shift`` × mean diagonal) that keeps floppy modes — nodes
    held only by slack bonds — solvable. The step is capped at ``maxstep``
    per node and shortened by an Armijo backtracking line search on the
    energy; near convergence, where energy differences drop below round-off,
    a step is also accepted when it lowers the force norm.

    The calculator must provide ``get_hessian(atoms, modified=...)``
    returning the (2n × 2n) in-plane Hessian (as
    :class:`cellase.calculators.NetworkCalculator` does). Constraints:
    ``FixAtoms`` and ``FixCartesian`` (e.g. FA nodes held after their
    prescribed displacement). The z coordinate is never moved.

    Parameters
    ----------
    atoms : ase.Atoms
        The network with its calculator.
    logfile, trajectory : see :class:`ase.optimize.optimize.Optimizer`.
    maxstep : float
        Largest displacement of one node in one step [µm] (default 10).
    shift : float
        Relative diagonal shift for floppy modes (default 1e-10).
    modified : bool
        Default True: use the exact Hessian where it is positive definite
        (quadratic convergence near the minimum) and fall back to the
        modified one, with the negative geometric terms of compressed bonds
        dropped, where it is not. False: always the exact Hessian.
    norm : {"max", "l2"}
        Convergence test of ``run(fmax)``: ASE's largest per-atom force
        (default) or the 2-norm of all free forces (LAMMPS' ``ftol``).
    solver : {"auto", "cholmod", "qdldl", "pardiso", "superlu", "amg"}
        Sparse solver (:mod:`cellase.linalg`; ``"splu"`` is accepted for
        ``"superlu"``); "auto" picks by the system's size
        (:func:`cellase.linalg.auto_backend`): QDLDL, SciPy's SuperLU below
        :data:`cellase.linalg.QDLDL_MIN_SIZE` unknowns (most patches of the
        local refinement), MKL's PARDISO from
        :data:`cellase.linalg.PARDISO_MIN_SIZE` on where MKL is installed
        (large monolayers); CHOLMOD or SuperLU where qdldl is not installed.
        The ordering and elimination tree of each Hessian pattern are kept
        (:class:`cellase.linalg.SymbolicCache`)
        and only the numeric factorisation is redone. ``"amg"``: CG preconditioned by
        algebraic multigrid on systems of at least
        :data:`cellase.linalg.AMG_MIN_SIZE` unknowns (monolayers of
        thousands of cells), solved to the forcing term
        (:data:`FORCING_RANGE`), direct below. Resolved once:
        :attr:`solver` is ``"cholmod"``, ``"qdldl"``, ``"superlu"`` or ``"amg"``.
    localize : {"auto", True, False}
        Local refinement (default "auto": on where supported, i.e. with a
        calculator satisfying :class:`SupportsLocalRefinement`, such as
        :class:`~cellase.calculators.NetworkCalculator`, and ``FixAtoms``
        constraints; True raises ``ValueError`` where it is not supported).
        Once the residual is concentrated — the nodes that
        carry all but ``b²`` of the squared force norm, ``b = max(local_eta ·
        fmax, local_share · ‖f‖)`` (with ``norm="max"``: the nodes above b,
        ‖f‖ the largest node force), grown by ``local_rings`` bond rings, are
        at most ``local_fraction`` of the free nodes — a step relaxes each
        connected patch of that region as a
        network of its own (Newton, its neighbours held) to ``local_eta ·
        fmax / √(patches)``, instead of a global step (all patches at once:
        :class:`cellase.patch_newton.PatchNewton`, whose block-diagonal
        factorisation is QDLDL's, or SuperLU's with ``solver="superlu"`` or
        without qdldl, whatever *solver* is). Each patch solve
        lowers the total energy (block coordinate descent), so the method
        still converges to a minimum of the whole network; but the few slack
        regions that converge slowly no longer cost a global factorisation
        per iteration, nor hold the step length of the rest (monolayers:
        ``benchmarks/README.md``).
    local_fraction, local_rings, local_eta, local_share : float, int, float, float
        Parameters of the local refinement (defaults 0.25, 3, 0.25, 0.03).
        ``local_share`` lets the refinement take over while the residual is
        still far above the target, as soon as all but 3 % of it sits in a
        few patches: default cells reach 1e-9 nN in a median of 30 Newton
        iterations instead of 53.5 (``benchmarks/README.md``); 0 restores
        the budget ``local_eta · fmax`` alone.

    Attributes
    ----------
    solver : str
        The sparse backend used, ``"cholmod"``, ``"qdldl"``, ``"pardiso"``,
        ``"superlu"`` or ``"amg"`` (with ``"auto"``, each system is factorised
        by :func:`cellase.linalg.auto_backend` of its size, whatever it says).
    n_factorizations : int
        Sparse factorisations (or AMG set-ups) so far (an attempt with the
        exact Hessian that turned out indefinite counts too; a local step's
        factorisation of all its patches counts once).
    n_evaluations : int
        Energy/force evaluations so far (of the whole network, or of all the
        patches of a local step).
    n_modified : int
        Steps (global, or of one patch) that fell back to the modified Hessian.
    n_local_steps, n_local_iterations : int
        Steps done by local refinement, and the Newton iterations of all
        their patch solves.

    Examples
    --------
    >>> from ase.constraints import FixAtoms
    >>> import cellase
    >>> atoms = cellase.build.endothelial_cell(seed=1)
    >>> atoms.calc = cellase.calculators.NetworkCalculator()
    >>> atoms.set_constraint(FixAtoms(mask=atoms.arrays["fa"]))
    >>> Newton(atoms, logfile=None, norm="l2").run(fmax=1e-9)
    True
    """

    defaults = {**Optimizer.defaults, "maxstep": 10.0}

    def __init__(
        self,
        atoms: Atoms,
        logfile=None,
        trajectory=None,
        maxstep: float | None = None,
        shift: float = 1e-10,
        modified: bool = True,
        norm: str = "max",
        solver: str = "auto",
        localize: bool | str = "auto",
        local_fraction: float = 0.25,
        local_rings: int = 3,
        local_eta: float = 0.25,
        local_share: float = 0.03,
        **kwargs,
    ):
        if norm not in ("max", "l2"):
            raise ValueError(f"norm {norm!r} is not known; valid: 'max', 'l2'")
        if not (shift >= 0):
            raise ValueError(f"shift must be >= 0, got {shift!r}")
        self.maxstep = self.defaults["maxstep"] if maxstep is None else float(maxstep)
        if not self.maxstep > 0:
            raise ValueError(f"maxstep must be > 0 µm, got {maxstep!r}")
        self.shift = float(shift)
        self.modified = bool(modified)
        self.norm = norm
        self.solver = resolve_backend(solver)
        # what factorize is asked for: "auto" stays "auto" (it picks SuperLU for small systems)
        self._backend = "auto" if check_backend(solver) == "auto" else self.solver
        self._symbolic = SymbolicCache()  # QDLDL's / CHOLMOD's analysis per Hessian pattern
        self.n_factorizations = 0
        self.n_evaluations = 0
        self.n_modified = 0
        self.n_local_steps = 0
        self.n_local_iterations = 0
        if localize not in ("auto", True, False):
            raise ValueError(f"localize must be 'auto', True or False, got {localize!r}")
        if not 0.0 < local_fraction <= 1.0:
            raise ValueError(f"local_fraction must be in (0, 1], got {local_fraction!r}")
        if not (isinstance(local_rings, int) and local_rings >= 1):
            raise ValueError(f"local_rings must be an integer >= 1, got {local_rings!r}")
        if not 0.0 < local_eta < 1.0:
            raise ValueError(f"local_eta must be in (0, 1), got {local_eta!r}")
        if not 0.0 <= local_share < 1.0:
            raise ValueError(f"local_share must be in [0, 1), got {local_share!r}")
        self.local_share = float(local_share)
        self.local_fraction = float(local_fraction)
        self.local_rings = local_rings
        self.local_eta = float(local_eta)
        super().__init__(atoms, logfile=logfile, trajectory=trajectory, **kwargs)
        calc_hessian(atoms.calc, None)  # TypeError now if no Hessian is available
        fixed = fixed_dof_mask(atoms)
        self._free = np.flatnonzero(~fixed.ravel())
        self._adjacency = None
        self._block_cache = None
        self._skip_exact = False
        self._force0 = None  # ‖f‖ of the first step (forcing terms)
        self._local_from = None  # ‖f‖ before the last step, if it was a local one
        self.localize = self._localizable(atoms, fixed, localize)

    def _localizable(self, atoms: Atoms, fixed: NDArray, localize: bool | str) -> bool:
        if localize is False:
            return False
        why = None
        if not isinstance(atoms.calc, SupportsLocalRefinement):
            why = (
                "needs a calculator with bonds(), convention_for(), get_hessian() and "
                "parameters (SupportsLocalRefinement, e.g. a NetworkCalculator), "
                f"not {type(atoms.calc).__name__}"
            )
        elif np.any(fixed[:, 0] != fixed[:, 1]):
            why = "needs whole nodes held (FixAtoms), not single coordinates"
        if why is not None:
            if localize is True:
                raise ValueError(f"localize=True: local refinement {why}")
            return False
        return True

    def todict(self):
        d = super().todict()
        d.update(
            shift=self.shift,
            modified=self.modified,
            norm=self.norm,
            solver=self.solver,
            localize=self.localize,
        )
        return d

    def gradient_converged(self, gradient: NDArray) -> bool:
        if self.norm == "l2":
            return bool(np.linalg.norm(gradient) < self.fmax)
        return super().gradient_converged(gradient)

    # ------------------------------------------------------------------
    def _shifted_hessian(self, modified: bool) -> tuple[sp.csc_matrix, NDArray | None]:
        """``H + σ I`` on the free DOFs, as CSC, and the order it is permuted in (or None).

        The free-DOF block is cut out of the full Hessian by an index map
        computed once per sparsity pattern (:class:`_FreeBlock`), not by
        sparse slicing on every step; once a factorisation has ordered that
        pattern, the map builds the matrix in that order directly.
        """
        h = calc_hessian(self.atoms.calc, self.atoms, modified=modified)
        block = self._block_cache
        if block is None or not block.fits(h):
            block = self._block_cache = _FreeBlock(h, self._free)
        elif block.order is None and block.ordered is not None:
            # a pattern factorised once is likely to be factorised again (regathering pays from
            # the second time on: the many one-step patch solves of the local refinement skip it)
            block.reorder(block.ordered)
        return block.extract(h, self.shift), block.order

    def _factorize(self, modified: bool, check_pd: bool, rtol: float):
        """Factorise this step's shifted Hessian, in the pattern's remembered order."""
        a, order = self._shifted_hessian(modified)
        fac = factorize(
            a,
            self._backend,
            check_pd=check_pd,
            symbolic=self._symbolic,
            cholmod_mode=CHOLMOD_MODE,
            rtol=rtol,
            perm=order,
            permuted=order is not None,
        )
        if order is None and getattr(fac, "order", None) is not None:
            self._block_cache.ordered = fac.order  # used from the pattern's next factorisation
        return fac

    def _forcing(self, f: NDArray) -> float:
        """The relative residual of this step's solve by an iterative backend (η_k)."""
        norm = float(np.linalg.norm(f))
        if self._force0 is None:
            self._force0 = norm
        lo, hi = FORCING_RANGE
        return min(hi, max(lo, norm / self._force0)) if self._force0 > 0.0 else hi

    def _newton_direction(self, f: NDArray) -> NDArray:
        """Solve H p = f with the exact Hessian where it is positive definite, else modified.

        After a step whose exact Hessian was indefinite (found while
        factorising it or, with an iterative backend, while solving) the next
        step goes straight to the modified one (the exact factorisation would
        most likely be wasted), and the one after tries the exact one again.
        """
        rtol = self._forcing(f)
        if self.modified and not self._skip_exact:
            # exact Hessian first: it converges quadratically near the minimum, where it is PD;
            # the modified one (PSD everywhere) would converge only linearly on soft modes
            self.n_factorizations += 1
            try:
                return self._factorize(False, True, rtol).solve(f)
            except NotPositiveDefiniteError:
                self._skip_exact = True
        elif self._skip_exact:
            self._skip_exact = False
        p = self._factorize(self.modified, False, rtol).solve(f)
        self.n_factorizations += 1
        self.n_modified += 1
        return p

    def _evaluate(self, pos: NDArray) -> tuple[float, NDArray]:
        self.atoms.set_positions(pos, apply_constraint=False)
        e = self.atoms.get_potential_energy()
        f = self.atoms.get_forces(apply_constraint=False)[:, :2].ravel()[self._free]
        self.n_evaluations += 1
        return e, f

    def step(self, forces=None):
        atoms = self.atoms
        free = self._free
        pos0 = atoms.get_positions()
        e0, f0 = self._evaluate(pos0)
        if free.size == 0:
            return
        before, self._local_from = self._local_from, None
        f0_norm = float(np.linalg.norm(f0))
        stalled = before is not None and f0_norm > LOCAL_MIN_REDUCTION * before
        if self.localize and getattr(self, "fmax", None) is not None and not stalled:
            patch = self._local_patches(f0)
            if patch is not None:
                self._local_step(pos0, f0, patch)
                self._local_from = f0_norm
                return
        p = self._newton_direction(f0)
        disp = np.zeros(2 * len(atoms))
        disp[free] = p
        largest = float(np.max(np.linalg.norm(disp.reshape(-1, 2), axis=1)))
        if largest > self.maxstep:
            p *= self.maxstep / largest
        self._line_search(pos0, e0, f0, p)

    # -- local refinement -------------------------------------------------------
    def _local_patches(self, f: NDArray) -> NDArray | None:
        """Patch label of every node (-1: none), or None when a global step is due.

        The region of :func:`residual_patches` (budget ``max(local_eta fmax,
        local_share ‖f‖)``), free nodes only, at most ``local_fraction`` of them.
        """
        n = len(self.atoms)
        if self._adjacency is None:
            self._adjacency = bond_adjacency(self.atoms.calc.bonds(self.atoms), n)
        full = np.zeros(2 * n)
        full[self._free] = f
        free_node = np.zeros(n, bool)
        free_node[self._free // 2] = True
        f2 = (full.reshape(n, 2) ** 2).sum(axis=1)
        size = float(np.sqrt(f2.sum() if self.norm == "l2" else f2.max(initial=0.0)))
        return residual_patches(
            self._adjacency,
            f2,
            max(self.local_eta * self.fmax, self.local_share * size),
            free_node,
            self.local_fraction * free_node.sum(),
            rings=self.local_rings,
            norm=self.norm,
        )

    def _local_step(self, pos0: NDArray, f: NDArray, patch: NDArray) -> None:
        """Relax each patch with its bonded neighbours held; write the result back.

        Patches whose residuals together stay within half the budget are left
        for later; the others are solved to their share of the other half, or
        100× down from where they start if that is looser (the next round
        continues), all at once by :class:`cellase.patch_newton.PatchNewton`.
        """
        calc = self.atoms.calc
        n = len(pos0)
        full = np.zeros(2 * n)
        full[self._free] = f
        n_patch = int(patch.max()) + 1
        r2 = np.bincount(patch[patch >= 0], (full.reshape(n, 2) ** 2).sum(1)[patch >= 0], n_patch)
        half = 0.5 * self.local_eta * self.fmax
        by_size = np.argsort(r2)
        skip = np.zeros(n_patch, bool)
        skip[by_size[np.cumsum(r2[by_size]) <= half**2]] = True
        todo = np.flatnonzero(~skip)
        floor = half / np.sqrt(max(len(todo), 1))
        solver = PatchNewton(
            pos0,
            calc.bonds(self.atoms),
            patch,
            todo,
            np.maximum(floor, 1e-2 * np.sqrt(r2[todo])),
            activated=calc.parameters.activated,
            convention=calc.convention_for(self.atoms),
            maxstep=self.maxstep,
            shift=self.shift,
            modified=self.modified,
            norm=self.norm,
            max_steps=LOCAL_STEPS,
            solver="superlu" if self.solver == "superlu" else None,
        )
        moved = solver.run()
        pos = pos0.copy()
        pos[solver.nodes] = moved
        self.n_local_iterations += int(solver.steps.sum())
        self.n_factorizations += solver.n_factorizations
        self.n_evaluations += solver.n_evaluations
        self.n_modified += solver.n_modified
        self.n_local_steps += 1
        self.atoms.set_positions(pos, apply_constraint=False)

    def _line_search(self, pos0: NDArray, e0: float, f0: NDArray, p: NDArray) -> None:
        """Move to ``pos0 + α p`` with α near the line minimum (:func:`bracketing_line_search`)."""
        free = self._free
        trial = pos0.copy()

        def evaluate(alpha: NDArray) -> tuple[NDArray, NDArray, NDArray]:
            dx = np.zeros(pos0.shape[0] * 2)
            dx[free] = alpha[0] * p
            trial[:, :2] = pos0[:, :2] + dx.reshape(-1, 2)
            e, f = self._evaluate(trial)
            return np.array([e]), np.array([-float(f @ p)]), np.array([np.linalg.norm(f)])

        alpha, stale, failed = bracketing_line_search(
            evaluate, np.array([e0]), np.array([-float(f0 @ p)]), np.array([np.linalg.norm(f0)])
        )
        if stale:
            evaluate(alpha)
        if failed[0]:
            warnings.warn(
                "Newton line search found no decrease along the step; keeping the shortest trial",
                RuntimeWarning,
                stacklevel=3,
            )
