"""A bound substrate replaced by its quadratic model about a state (for the coupling).

:class:`LinearizedSubstrate` is what the monolithic coupling
(:func:`cellase.couple`) hands to Newton for a nonlinear substrate (the
neo-Hookean :class:`~cellase.substrate.FEBlock`) in one outer iteration: the
force and tangent stiffness taken at FA displacements u₀, linear in u.
Units: µm, nN, nN/µm, nN·µm.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .base import BoundSubstrate

__all__ = ["LinearizedSubstrate"]


class LinearizedSubstrate(BoundSubstrate):
    """The quadratic model of a bound substrate about FA displacements u₀.

    ``f(u) = f(u₀) − K(u₀)(u − u₀)``, ``E(u) = E(u₀) − f(u₀)·(u − u₀) +
    ½ (u − u₀)ᵀ K(u₀) (u − u₀)``: what the monolithic Newton sees of a
    nonlinear substrate in one outer iteration.

    Parameters
    ----------
    base : BoundSubstrate
        The substrate to linearise (its FAs, patches and pre-stretch are shared).
    u0 : array_like, shape (n_fa, 2)
        FA displacements [µm] to linearise about.

    Attributes
    ----------
    base : BoundSubstrate
    u0 : ndarray, shape (n_fa, 2)
    f0 : ndarray, shape (2 n_fa,)
        ``f(u₀)`` [nN], DOF order ``2 k + c``.
    e0 : float
        ``E(u₀)`` [nN·µm].
    k0 : ndarray, shape (2 n_fa, 2 n_fa)
        ``K(u₀)`` [nN/µm].

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.substrate import HalfSpace, LinearizedSubstrate
    >>> sub = HalfSpace().bind([[0.0, 0.0], [10.0, 0.0]])
    >>> lin = LinearizedSubstrate(sub, np.zeros((2, 2)))
    >>> u = [[0.1, 0.0], [0.0, 0.0]]
    >>> bool(np.allclose(lin.forces(u), sub.forces(u)))     # exact for a linear model
    True
    """

    linear = True

    def __init__(self, base: BoundSubstrate, u0: ArrayLike):
        self.model = base.model
        self.positions = base.positions
        self.angles = base.angles
        self.prestretch = base.prestretch
        self.base = base
        self.u0 = base.fa_vectors(u0, "u0").copy()
        self.f0 = base.forces(self.u0).ravel()
        self.e0 = base.energy(self.u0)
        self.k0 = base.stiffness(self.u0)

    def forces(self, u: ArrayLike) -> NDArray[np.float64]:
        du = self.fa_vectors(u, "u").ravel() - self.u0.ravel()
        return (self.f0 - self.k0 @ du).reshape(-1, 2)

    def stiffness(self, u: ArrayLike | None = None) -> NDArray[np.float64]:
        return self.k0

    def energy(self, u: ArrayLike) -> float:
        du = self.fa_vectors(u, "u").ravel() - self.u0.ravel()
        return self.e0 - float(self.f0 @ du) + 0.5 * float(du @ (self.k0 @ du))

    def surface_displacement(
        self,
        points: ArrayLike,
        loads: ArrayLike | None = None,
        *,
        u: ArrayLike | None = None,
        include_prestretch: bool = False,
    ) -> NDArray[np.float64]:
        return self.base.surface_displacement(
            points, loads, u=u, include_prestretch=include_prestretch
        )
