"""ASE calculator of a substrate acting on the FA nodes of a cell (SPEC §6, monolithic).

With the network calculator it makes the coupled cell–substrate system::

    from ase.calculators.mixing import SumCalculator
    atoms.calc = SumCalculator([NetworkCalculator(), SubstrateCalculator(HalfSpace())])

whose minimum is the balance ``f_S(k) + f_C(k) = 0`` at every FA (the FA
nodes must then be free, not held by ``FixAtoms``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from ase import Atoms
from ase.calculators.calculator import Calculator, all_changes
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError, TopologyError
from ..loading import as_prestretch
from .base import BoundSubstrate, SubstrateModel

__all__ = ["SubstrateCalculator"]


class SubstrateCalculator(Calculator):
    r"""Energy ``½ uᵀ K u`` and forces ``−K u`` of a substrate on the FA nodes of an Atoms.

    ``u`` is the in-plane displacement of the FA nodes from their positions
    in the pre-stretched substrate, ``u = x − √(1 + ε_A) X``, with X the
    reference positions ``atoms.arrays["reference"]`` of the FA nodes
    (``atoms.arrays["fa"]``) — the same ``√(1 + ε_A) X`` that
    :func:`cellase.relaxation.prepare` imposes on the FAs, so that a
    prepared cell starts at ``u = 0``. Atoms without a ``"reference"`` array
    use the FA positions at the first calculation as X. Non-FA atoms get no
    energy and zero force; z forces are zero.

    The model is bound (:meth:`SubstrateModel.bind`) to the FA reference
    positions at the first calculation, and again whenever the FA set or
    its reference positions change. A nonlinear model is linearised about
    the current FA displacements (its ``forces(u)``, ``energy(u)`` and
    ``stiffness(u)``).

    Parameters
    ----------
    model : SubstrateModel or BoundSubstrate
        A model (bound here), or a substrate already bound to the Atoms' FA
        set (its FA order must be that of ``np.flatnonzero(atoms.arrays["fa"])``).
    area_strain : float, optional
        Equibiaxial pre-stretch ε_A of the substrate (default 0; a bound
        substrate brings its own).
    orientations : array_like, optional
        Patch orientations passed to ``model.bind`` (default: towards the
        FA centroid; better: the directions of the FA forces).

    Examples
    --------
    >>> import numpy as np
    >>> import cellase
    >>> from cellase.substrate import HalfSpace, SubstrateCalculator
    >>> atoms = cellase.build.endothelial_cell(seed=1)
    >>> atoms.calc = SubstrateCalculator(HalfSpace())
    >>> atoms.get_potential_energy()                 # FAs at their reference positions
    0.0
    >>> k = int(np.flatnonzero(atoms.arrays["fa"])[0])
    >>> atoms.positions[k, 0] += 0.1                 # pull one FA by 0.1 µm along x
    >>> f = atoms.get_forces()
    >>> bool(f[k, 0] < 0), round(float(atoms.get_potential_energy()), 4)
    (True, 0.0456)
    """

    implemented_properties = ["energy", "free_energy", "energies", "forces"]
    nolabel = True

    def __init__(
        self,
        model: SubstrateModel | BoundSubstrate,
        area_strain: float | None = None,
        orientations: ArrayLike | None = None,
        **kwargs,
    ):
        super().__init__(**kwargs)
        if isinstance(model, BoundSubstrate):
            if area_strain is not None and float(area_strain) != model.prestretch.area_strain:
                raise ParameterError(
                    f"area_strain = {area_strain!r} differs from that of the bound substrate "
                    f"({model.prestretch.area_strain:g}); bind the model with the wanted "
                    "area_strain, or pass the model itself"
                )
            if orientations is not None:
                raise ParameterError(
                    "orientations apply when binding a model; this substrate is already bound"
                )
        elif not isinstance(model, SubstrateModel):
            raise ParameterError(
                f"model must be a cellase.substrate.SubstrateModel (e.g. HalfSpace()) or a "
                f"bound substrate, not {type(model).__name__}"
            )
        self.model = model
        self.area_strain = (
            model.prestretch.area_strain
            if isinstance(model, BoundSubstrate)
            else as_prestretch(0.0 if area_strain is None else area_strain).area_strain
        )
        self.orientations = orientations
        self._bound: BoundSubstrate | None = model if isinstance(model, BoundSubstrate) else None
        self._key: tuple | None = None
        self._first_reference: NDArray | None = None
        self._fa_used: NDArray | None = None
        self._hessian: tuple | None = None

    def __repr__(self) -> str:
        return f"SubstrateCalculator({self.model!r}, area_strain={self.area_strain:g})"

    # -- FA set ----------------------------------------------------------------------
    @staticmethod
    def fa_indices(atoms: Atoms) -> NDArray[np.int64]:
        """Atom indices of the FA nodes (``atoms.arrays["fa"]``), TopologyError if none."""
        if "fa" not in atoms.arrays or not np.any(atoms.arrays["fa"]):
            raise TopologyError(
                "the Atoms have no FA nodes (atoms.arrays['fa']): the substrate acts on FAs only"
            )
        return np.flatnonzero(atoms.arrays["fa"])

    def _reference(self, atoms: Atoms, idx: NDArray) -> NDArray:
        if "reference" in atoms.arrays:
            return np.asarray(atoms.arrays["reference"], float)[idx, :2]
        if self._first_reference is None or len(self._first_reference) != len(idx):
            self._first_reference = atoms.positions[idx, :2].copy()
        return self._first_reference

    def bound(self, atoms: Atoms) -> BoundSubstrate:
        """The substrate bound to the FA set of *atoms* (cached)."""
        idx = self.fa_indices(atoms)
        if isinstance(self.model, BoundSubstrate):
            if len(idx) != self.model.n_fa:
                raise TopologyError(
                    f"the bound substrate has {self.model.n_fa} FAs but the Atoms have "
                    f"{len(idx)} FA nodes"
                )
            return self.model
        ref = self._reference(atoms, idx)
        key = (len(atoms), idx.tobytes(), ref.tobytes())
        if self._bound is None or key != self._key:
            self._bound = self.model.bind(ref, self.orientations, self.area_strain)
            self._key = key
        return self._bound

    def fa_displacements(self, atoms: Atoms) -> NDArray[np.float64]:
        """In-plane FA displacements ``u = x − λ X`` (n_FA, 2) [µm] of *atoms*."""
        sub = self.bound(atoms)
        idx = self.fa_indices(atoms)
        return atoms.positions[idx, :2] - sub.reference_positions

    # -- ASE protocol ----------------------------------------------------------------
    def check_state(self, atoms: Atoms, tol: float = 1e-15) -> list[str]:
        """Only positions and the FA set enter the substrate energy: compare those."""
        old = self.atoms
        if old is None or len(old) != len(atoms):
            return list(all_changes)
        if not np.array_equal(atoms.arrays.get("fa"), self._fa_used) or not np.array_equal(
            atoms.arrays.get("reference"), old.arrays.get("reference")
        ):
            return list(all_changes)  # another FA set: rebind
        if np.any(np.abs(atoms.positions - old.positions) > tol):
            return ["positions"]
        return []

    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        super().calculate(atoms, properties, system_changes)
        atoms = self.atoms
        idx = self.fa_indices(atoms)
        sub = self.bound(atoms)
        u = atoms.positions[idx, :2] - sub.reference_positions
        f_fa = sub.forces(u)
        e = sub.energy(u)
        forces = np.zeros((len(atoms), 3))
        forces[idx, :2] = f_fa
        energies = np.zeros(len(atoms))
        # per-FA share ½ u_k · (K u)_k; sums to the total for a linear model
        energies[idx] = -0.5 * np.einsum("ij,ij->i", u, f_fa)
        self.results = {
            "energy": e,
            "free_energy": e,
            "energies": energies,
            "forces": forces,
        }
        self._fa_used = np.array(atoms.arrays["fa"], copy=True)

    def get_hessian(self, atoms: Atoms | None = None, modified: bool = False) -> sp.csr_matrix:
        """Sparse in-plane Hessian [nN/µm], shape (2n, 2n), DOF ``2 a + c``.

        The condensed FA stiffness K (dense) sits in the FA rows and
        columns; everything else is zero. ``modified`` is accepted for the
        :class:`cellase.optimize.Newton` protocol; K is positive definite,
        so it changes nothing. For a linear model the matrix is built once
        and returned again while the FA set is unchanged (do not modify it).
        """
        atoms = atoms if atoms is not None else self.atoms
        if atoms is None:
            raise ParameterError("get_hessian needs Atoms (none calculated yet)")
        idx = self.fa_indices(atoms)
        sub = self.bound(atoms)
        linear = sub.linear
        key = (id(sub), len(atoms), idx.tobytes())
        if linear and self._hessian is not None and self._hessian[0] == key:
            return self._hessian[1]  # K is constant: the same matrix every call
        k = sub.stiffness(atoms.positions[idx, :2] - sub.reference_positions)
        # rows of the FA DOFs (2a + c, ascending since idx is), each holding the dense K row
        dof = (2 * idx[:, None] + np.arange(2)[None, :]).ravel()
        n2 = 2 * len(atoms)
        counts = np.zeros(n2, dtype=np.int64)
        counts[dof] = len(dof)
        indptr = np.concatenate([[0], np.cumsum(counts)])
        indices = np.tile(dof, len(dof))
        hess = sp.csr_matrix((k.ravel(), indices, indptr), shape=(n2, n2))
        if linear:
            self._hessian = (key, hess)
        return hess
