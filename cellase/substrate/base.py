r"""The substrate interface: what every substrate model answers for the coupling.

A :class:`SubstrateModel` holds material parameters only. Bound to a set of
focal adhesions (FAs) — their reference positions and the orientation of each
FA's elliptic patch — it becomes a :class:`BoundSubstrate`, which answers:

``forces(u)``
    the force the substrate exerts on each FA for FA displacements ``u``
    (``f_S = −K u`` for a linear model) [nN];
``stiffness()`` / ``compliance()``
    the condensed FA stiffness ``K`` [nN/µm] and its inverse ``G`` [µm/nN],
    dense (2n × 2n), DOF order ``2 k + c``, symmetric positive definite;
``fa_displacements(loads)``
    ``u = G f`` under FA loads ``f`` [nN];
``surface_displacement(points, loads)``
    the displacement of the substrate surface at arbitrary points [µm]
    (marker images, strain maps);
``energy(u)``
    the substrate's elastic energy ``½ uᵀ K u`` [nN·µm];
``prestretch``
    the pre-stretch state it is bound in (:class:`Prestretch`).

Sign conventions
----------------
* ``u`` (n, 2) [µm]: FA displacement from its position in the pre-stretched,
  cell-free substrate, i.e. from ``√(1 + ε_A) X`` (:attr:`BoundSubstrate.
  reference_positions`), not from the reference X.
* ``loads`` (n, 2) [nN]: force *applied to the substrate* at each FA — the
  force the cell network exerts on its FA nodes
  (:attr:`cellase.RelaxResult.fa_forces`). In equilibrium ``loads = −f_S``.
* ``forces(u)`` is ``f_S``, the force on the FA node from the substrate.

Points and FA positions are given in the reference (unstretched) frame of the
cell, in µm, in the z = 0 surface plane. Units: µm, nN, kPa (= nN/µm²), nN·µm.

Implementing a model
--------------------
* A linear Green's-function model: subclass :class:`SubstrateModel` (material
  in ``__init__``, ``bind`` returning a :class:`LinearBoundSubstrate`
  subclass that implements ``_assemble_compliance`` and
  ``surface_displacement``); stiffness, forces, energy and FA displacements
  follow.
* A nonlinear model (the FE block): ``prestretch(area_strain)`` solves the
  pre-stretched state and returns a :class:`Prestretch` subclass carrying it;
  ``bind`` returns a :class:`BoundSubstrate` subclass that implements
  ``forces(u)`` (the reaction at the FA reference nodes with the patches
  displaced rigidly by u from the pre-stretched state, sign flipped to the
  force on the FA), ``stiffness(u)`` (the condensed tangent about state u)
  and ``energy(u)`` (strain energy relative to the pre-stretched state) and
  ``surface_displacement``; ``compliance``/``fa_displacements`` default to
  the inverse tangent (override where a solve is cheaper).
  :class:`~cellase.substrate.SubstrateCalculator` then works unchanged.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from ..checks import as_points
from ..errors import GeometryError, ParameterError
from ..loading import Prestretch, as_prestretch

__all__ = [
    "BoundSubstrate",
    "first_moment",
    "LinearBoundSubstrate",
    "Prestretch",
    "SubstrateModel",
    "orientation_angles",
]


def first_moment(
    points: ArrayLike, forces: ArrayLike, centre: ArrayLike | None = None
) -> NDArray[np.float64]:
    """First moment of point forces ``M_ij = Σ_k (x_k − c)_i f_kj`` [nN·µm].

    The one definition, used by ``CoupledResult.dipole_moment`` and by TFM's
    traction measures (:mod:`cellase.tfm.traction`).

    Parameters
    ----------
    points : array_like, shape (n, 2)
        Where the forces act [µm].
    forces : array_like, shape (n, 2)
        The forces [nN] (for TFM: the force the cell applies to the substrate).
    centre : array_like, shape (2,), optional
        The reference point c [µm]; default the (unweighted) centroid of the
        points. For forces in balance M does not depend on it.

    Returns
    -------
    ndarray, shape (2, 2)
        ``−tr M`` is the contractile moment (positive for inward forces).

    Examples
    --------
    >>> M = first_moment([[-1.0, 0.0], [1.0, 0.0]], [[1.0, 0.0], [-1.0, 0.0]])
    >>> M.tolist(), float(-np.trace(M))                # a contractile pair
    ([[-2.0, 0.0], [0.0, 0.0]], 2.0)
    """
    x = np.asarray(points, dtype=float)
    f = np.asarray(forces, dtype=float)
    c = x.mean(axis=0) if centre is None else np.asarray(centre, dtype=float)
    return np.einsum("ki,kj->ij", x - c, f)


def orientation_angles(orientations: ArrayLike | None, positions: NDArray) -> NDArray[np.float64]:
    """The major-axis angle [rad] of each FA patch.

    Parameters
    ----------
    orientations : array_like or None
        ``(n,)`` angles in radians, or ``(n, 2)`` direction vectors (any
        length > 0), or None: each FA's direction towards the centroid of all
        FAs (a contracting cell pulls its FAs roughly inwards; pass the
        directions of the FA forces, e.g. ``relax(cell).fa_forces``, where
        they are known). An FA at the centroid gets angle 0.
    positions : ndarray, shape (n, 2)
        FA positions [µm].

    Returns
    -------
    ndarray, shape (n,)
        Angles in [−π, π]; a patch is symmetric, so θ and θ + π are the same.

    Examples
    --------
    >>> import numpy as np
    >>> orientation_angles([[0.0, 2.0], [1.0, 0.0]], np.zeros((2, 2))).round(4).tolist()
    [1.5708, 0.0]
    """
    n = len(positions)
    if orientations is None:
        d = positions.mean(axis=0) - positions
        return np.arctan2(d[:, 1], d[:, 0])
    try:
        arr = np.asarray(orientations, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError("orientations must be (n,) angles or (n, 2) vectors") from None
    if arr.shape == (n,):
        ang = arr
    elif arr.shape == (n, 2):
        norm = np.hypot(arr[:, 0], arr[:, 1])
        zero = ~(norm > 0)
        if np.any(zero):
            k = int(np.flatnonzero(zero)[0])
            raise ParameterError(
                f"orientations[{k}] = {arr[k].tolist()} is not a direction: orientation "
                "vectors must have a finite length > 0"
            )
        ang = np.arctan2(arr[:, 1], arr[:, 0])
    else:
        raise ParameterError(
            f"orientations has shape {arr.shape}; expected ({n},) angles in radians or "
            f"({n}, 2) direction vectors for the {n} FAs"
        )
    bad = ~np.isfinite(ang)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise ParameterError(f"orientations[{k}] is not finite; angles must be finite radians")
    return ang


# -- the interface ---------------------------------------------------------------------


class SubstrateModel(ABC):
    """A substrate material and geometry, not yet bound to FAs.

    Subclasses: :class:`~cellase.substrate.HalfSpace`,
    :class:`~cellase.substrate.Layer` (and the FE block). Call :meth:`bind`
    to get the FA response.
    """

    #: Full lengths of the FA patch's major and minor axes [µm] (SPEC §5: 2 × 1 µm).
    patch_size: tuple[float, float] = (2.0, 1.0)

    def prestretch(self, area_strain: float | Prestretch = 0.0) -> Prestretch:
        """The pre-stretch state of a load case: an equibiaxial area strain or a
        :class:`~cellase.loading.Prestretch` (e.g. ``Prestretch(uniaxial=0.2)``)."""
        return as_prestretch(area_strain)

    @abstractmethod
    def bind(
        self,
        positions: ArrayLike,
        orientations: ArrayLike | None = None,
        area_strain: float = 0.0,
    ) -> BoundSubstrate:
        """The substrate response at a set of FAs.

        Parameters
        ----------
        positions : array_like, shape (n, 2)
            FA reference positions X [µm] (unstretched frame of the cell).
        orientations : array_like, optional
            Major-axis direction of each FA patch: (n,) angles [rad] or
            (n, 2) vectors; default towards the FA centroid
            (:func:`orientation_angles`).
        area_strain : float
            Equibiaxial pre-stretch (:meth:`prestretch`).
        """


class BoundSubstrate(ABC):
    """A substrate model bound to a set of FAs (see the module docstring for conventions).

    Attributes
    ----------
    model : SubstrateModel
        The model it came from.
    positions : ndarray, shape (n, 2)
        FA reference positions X [µm].
    angles : ndarray, shape (n,)
        Major-axis angle of each FA patch [rad].
    prestretch : Prestretch
        The pre-stretch state the FA response is taken about.
    linear : bool
        True when ``forces`` is linear in u (then ``stiffness`` is constant).
    """

    linear: bool = False

    def __init__(
        self,
        model: SubstrateModel,
        positions: ArrayLike,
        orientations: ArrayLike | None = None,
        area_strain: float = 0.0,
    ):
        pos = as_points(positions, "positions")
        if pos.ndim != 2 or len(pos) == 0:
            raise ParameterError(
                f"positions has shape {pos.shape}; expected (n, 2) with n >= 1 FAs"
            )
        self.model = model
        self.positions = pos.copy()
        self.angles = orientation_angles(orientations, pos)
        self.prestretch = model.prestretch(area_strain)

    @property
    def n_fa(self) -> int:
        """Number of FAs."""
        return len(self.positions)

    @property
    def reference_positions(self) -> NDArray[np.float64]:
        """Where the FAs sit in the pre-stretched substrate without the cell: ``λ X`` [µm]."""
        return self.prestretch.positions(self.positions)

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}({self.model!r}, n_fa={self.n_fa}, "
            f"area_strain={self.prestretch.area_strain:g})"
        )

    def fa_vectors(self, u: ArrayLike, name: str) -> NDArray[np.float64]:
        """One 2-vector per FA as a float array (n_fa, 2), validated.

        Parameters
        ----------
        u : array_like, shape (n_fa, 2)
            FA displacements [µm] or FA loads [nN].
        name : str
            The argument's name, for the error message.

        Returns
        -------
        ndarray, shape (n_fa, 2)

        Raises
        ------
        ParameterError
            Not of shape (n_fa, 2) or not all finite.

        Examples
        --------
        >>> from cellase.substrate import HalfSpace
        >>> sub = HalfSpace().bind([[0.0, 0.0], [10.0, 0.0]])
        >>> sub.fa_vectors([[0.1, 0.0], [0.0, 0.0]], "u").shape
        (2, 2)
        """
        return as_points(u, name, n=self.n_fa)

    @abstractmethod
    def forces(self, u: ArrayLike) -> NDArray[np.float64]:
        """Force the substrate exerts on each FA, ``f_S`` (n, 2) [nN], at FA displacements u."""

    @abstractmethod
    def stiffness(self, u: ArrayLike | None = None) -> NDArray[np.float64]:
        """Condensed FA stiffness ``K = −∂f_S/∂u`` (2n, 2n) [nN/µm], DOF ``2 k + c``.

        ``u``: the state to linearise about (default: the pre-stretched,
        cell-free state); linear models ignore it.
        """

    def compliance(self, u: ArrayLike | None = None) -> NDArray[np.float64]:
        """Condensed FA compliance ``G = K⁻¹`` (2n, 2n) [µm/nN] (default: by Cholesky)."""
        k = self.stiffness(u)
        return _spd_inverse(k, "stiffness", self)

    def energy(self, u: ArrayLike) -> float:
        """Elastic energy stored by FA displacements u: ``½ uᵀ K u`` [nN·µm] (linear models)."""
        uu = self.fa_vectors(u, "u").ravel()
        return 0.5 * float(uu @ (self.stiffness() @ uu))

    def fa_displacements(self, loads: ArrayLike) -> NDArray[np.float64]:
        """FA displacements u (n, 2) [µm] under FA loads (force on the substrate) [nN]."""
        f = self.fa_vectors(loads, "loads").ravel()
        return (self.compliance() @ f).reshape(-1, 2)

    @abstractmethod
    def surface_displacement(
        self,
        points: ArrayLike,
        loads: ArrayLike | None = None,
        *,
        u: ArrayLike | None = None,
        include_prestretch: bool = False,
    ) -> NDArray[np.float64]:
        """Surface displacement [µm] at reference points (..., 2).

        Give the FA ``loads`` (force on the substrate, nN) or the FA
        displacements ``u`` (then ``loads = K u``). ``include_prestretch``
        adds the pre-stretch background field.
        """

    def fa_loads(
        self, loads: ArrayLike | None = None, u: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """FA loads (n_fa, 2) [nN] given either the loads or the FA displacements u [µm].

        Exactly one of the two: ``loads`` is validated (:meth:`fa_vectors`),
        ``u`` gives ``K u`` (the argument convention of
        :meth:`surface_displacement`).

        Examples
        --------
        >>> import numpy as np
        >>> from cellase.substrate import HalfSpace
        >>> sub = HalfSpace().bind([[0.0, 0.0], [10.0, 0.0]])
        >>> u = [[0.1, 0.0], [0.0, 0.0]]
        >>> bool(np.allclose(sub.fa_loads(u=u), -sub.forces(u)))
        True
        """
        if (loads is None) == (u is None):
            raise ParameterError(
                "give exactly one of loads (FA forces, nN) or u (FA displacements)"
            )
        if loads is not None:
            return self.fa_vectors(loads, "loads")
        uu = self.fa_vectors(u, "u").ravel()
        return (self.stiffness() @ uu).reshape(-1, 2)


def _spd_inverse(a: NDArray, what: str, bound: BoundSubstrate) -> NDArray[np.float64]:
    """Inverse of a symmetric positive definite matrix by Cholesky, symmetrised."""
    try:
        c = scipy.linalg.cho_factor(a, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        raise GeometryError(
            f"the FA {what} of {bound!r} is not positive definite: {_closest_pair_note(bound)}"
        ) from None
    inv = scipy.linalg.cho_solve(c, np.eye(len(a)), check_finite=False)
    return 0.5 * (inv + inv.T)


def _closest_pair_note(bound: BoundSubstrate) -> str:
    pos = bound.positions
    if len(pos) < 2:
        return "a single FA"
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    d[np.diag_indices_from(d)] = np.inf
    k, m = np.unravel_index(np.argmin(d), d.shape)
    return (
        f"the closest FAs are {k} and {m}, {d[k, m]:.3g} µm apart; FAs that (nearly) coincide "
        "load the same patch — merge them or move one"
    )


class LinearBoundSubstrate(BoundSubstrate):
    """A linear substrate whose FA compliance ``G`` is primary (Green's-function models).

    Subclasses implement :meth:`_assemble_compliance` and
    :meth:`surface_displacement`; the stiffness is ``G⁻¹`` (Cholesky), both
    computed once and cached. ``f_S = −K u``.
    """

    linear = True

    def __init__(self, model, positions, orientations=None, area_strain=0.0):
        super().__init__(model, positions, orientations, area_strain)
        self._g: NDArray | None = None
        self._k: NDArray | None = None

    @abstractmethod
    def _assemble_compliance(self) -> NDArray[np.float64]:
        """The dense (2n, 2n) FA compliance [µm/nN]."""

    def compliance(self, u: ArrayLike | None = None) -> NDArray[np.float64]:
        if self._g is None:
            g = self._assemble_compliance()
            self._g = 0.5 * (g + g.T)
        return self._g

    def stiffness(self, u: ArrayLike | None = None) -> NDArray[np.float64]:
        if self._k is None:
            self._k = _spd_inverse(self.compliance(), "compliance", self)
        return self._k

    def forces(self, u: ArrayLike) -> NDArray[np.float64]:
        uu = self.fa_vectors(u, "u").ravel()
        return -(self.stiffness() @ uu).reshape(-1, 2)
