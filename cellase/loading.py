r"""Load cases: the homogeneous pre-stretch of the substrate (SPEC §4–5, issue 20).

A load case is the substrate's homogeneous in-plane stretch
``F = diag(λ_x, λ_y)`` about the origin of the cell's (or monolayer's) frame:
the FAs start at ``F X`` (:func:`cellase.relaxation.prepare`), the linear
substrate models superpose the cell's field on the background
``u_pre(X) = (F − I) X``. Two kinds:

* **equibiaxial** (SPEC §4; the 0 % and 10 % cases): area strain ε_A,
  ``λ_x = λ_y = √(1 + ε_A)``. A plain number wherever cellase takes an
  ``area_strain`` means this.
* **uniaxial** (the monolayer loading of issue 20): strain ε along x,
  ``λ_x = 1 + ε``, and the transverse contraction of a thin incompressible
  elastomer sheet whose sides are free, ``λ_y = 1/√λ_x`` (so that
  ``λ_x λ_y λ_z = 1`` with ``λ_z = λ_y``); its area strain is ``√λ_x − 1``.
  ``Prestretch(uniaxial=0.2)``.

:func:`as_prestretch` turns what a user passes (a number or a
:class:`Prestretch`) into the one type.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .checks import as_points, check_area_strain
from .errors import ParameterError

__all__ = ["Prestretch", "as_prestretch"]


@dataclass(frozen=True)
class Prestretch:
    r"""A homogeneous pre-stretch of the substrate: equibiaxial (default) or uniaxial along x.

    For the linear analytic models the pre-stretch is the homogeneous
    background field ``u_pre(X) = (F − I) X`` about the origin of the
    cell's frame; the cell-induced displacements add to it (linear
    superposition), and the FA compliance is that of the unstretched
    substrate. A nonlinear model (the FE block) subclasses this to carry its
    solved (equibiaxial) pre-stretched state.

    Parameters
    ----------
    area_strain : float
        Equibiaxial: surface area strain ε_A (> −1); the linear stretch is
        ``√(1 + ε_A)``. With ``uniaxial`` it is computed (``√(1 + ε) − 1``)
        and must not be given.
    uniaxial : float, optional
        Uniaxial strain ε along x (> −1): ``λ_x = 1 + ε``, ``λ_y = 1/√λ_x``
        (module docstring).

    Examples
    --------
    >>> p = Prestretch(0.1)
    >>> round(p.stretch, 6)
    1.048809
    >>> p.displacement([[10.0, 0.0]]).round(6).tolist()
    [[0.488088, 0.0]]
    >>> q = Prestretch(uniaxial=0.2)
    >>> [round(s, 6) for s in q.stretches], round(q.area_strain, 6), q.label
    ([1.2, 0.912871], 0.095445, 'uniaxial 20 %')
    """

    area_strain: float = 0.0
    uniaxial: float | None = None

    def __post_init__(self):
        if self.uniaxial is None:
            object.__setattr__(self, "area_strain", check_area_strain(self.area_strain))
            return
        eps = check_area_strain(self.uniaxial, "uniaxial")
        if self.area_strain != 0.0 and not math.isclose(
            self.area_strain, math.sqrt(1.0 + eps) - 1.0, rel_tol=1e-12, abs_tol=1e-15
        ):
            raise ParameterError(
                f"give either area_strain ({self.area_strain!r}, equibiaxial) or uniaxial "
                f"({self.uniaxial!r}), not both"
            )
        object.__setattr__(self, "uniaxial", eps)
        object.__setattr__(self, "area_strain", math.sqrt(1.0 + eps) - 1.0)

    @property
    def equibiaxial(self) -> bool:
        """True for the equibiaxial kind."""
        return self.uniaxial is None

    @property
    def stretches(self) -> tuple[float, float]:
        """``(λ_x, λ_y)``."""
        if self.uniaxial is None:
            lam = math.sqrt(1.0 + self.area_strain)
            return lam, lam
        lx = 1.0 + self.uniaxial
        return lx, 1.0 / math.sqrt(lx)

    @property
    def stretch(self) -> float:
        """The linear stretch λ = √(1 + ε_A) of the equibiaxial kind.

        Raises
        ------
        ParameterError
            For a uniaxial stretch (use :attr:`stretches`).
        """
        if self.uniaxial is not None:
            raise ParameterError(
                f"{self.label} has no single stretch (λ_x, λ_y = {self.stretches}); this needs "
                "an equibiaxial load case (a number: the area strain)"
            )
        return math.sqrt(1.0 + self.area_strain)

    @property
    def key(self) -> tuple[float, float | None]:
        """``(area_strain, uniaxial)``: equal for the same load case (subclasses included)."""
        return (self.area_strain, self.uniaxial)

    @property
    def label(self) -> str:
        """``"ε_A = 10 %"`` or ``"uniaxial 20 %"``."""
        if self.uniaxial is None:
            return f"ε_A = {100 * self.area_strain:g} %"
        return f"uniaxial {100 * self.uniaxial:g} %"

    def displacement(self, points: ArrayLike) -> NDArray[np.float64]:
        """Background displacement ``(F − I) X`` [µm] at reference points X (..., 2)."""
        return self.positions(points) - as_points(points, "points")

    def positions(self, points: ArrayLike) -> NDArray[np.float64]:
        """Pre-stretched positions ``F X`` [µm] of reference points X (..., 2)."""
        return as_points(points, "points") * np.asarray(self.stretches)


def as_prestretch(value) -> Prestretch:
    """A load case from a number (equibiaxial area strain) or a :class:`Prestretch`.

    Examples
    --------
    >>> as_prestretch(0.1) == Prestretch(0.1), as_prestretch(Prestretch(uniaxial=0.2)).label
    (True, 'uniaxial 20 %')
    """
    if isinstance(value, Prestretch):
        return value
    return Prestretch(check_area_strain(value))
