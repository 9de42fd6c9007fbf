r"""The bilinear fibre law: the one definition every engine is tested against.

Each bond has a zero-force length :math:`r_a = a\,r_0` (activation *a* times the
generated length :math:`r_0`) and the strain :math:`\varepsilon = (r - r_a)/r_a`.
Tension and compression have different axial stiffnesses :math:`K_t`, :math:`K_c`
(both in nN, force per unit strain). Two energy conventions are available
(SPEC §3):

``"force-strain"`` (default)
    :math:`E = \tfrac12 r_a [K_t\langle\varepsilon\rangle^2 + K_c\langle-\varepsilon\rangle^2]`,
    bond tension :math:`T = dE/dr = K\varepsilon` [nN].
``"printed"``
    :math:`E = \tfrac12 [K_t\langle\varepsilon\rangle^2 + K_c\langle-\varepsilon\rangle^2]`
    (the formula as printed in the method paper), :math:`T = K\varepsilon/r_a`.

Both are :math:`E = \tfrac12 c K \varepsilon^2` with :math:`c = r_a` or ``1``, so
:math:`T = cK\varepsilon/r_a` and :math:`dT/dr = cK/r_a^2`.

All functions are vectorised over bonds and work in 2D or 3D (the trailing axis
of ``d`` is the spatial dimension). Units: µm, nN, nN·µm.

Examples
--------
>>> import numpy as np
>>> from cellase import law
>>> d = np.array([[1.1, 0.0]])          # bond vector of one bond, r = 1.1 µm
>>> e = law.energy(d, r_a=np.array([1.0]), k_t=np.array([10.0]), k_c=np.array([1.0]))
>>> float(np.round(e[0], 12))            # ½ · 1.0 · 10 · 0.1²
0.05
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError

Convention = Literal["force-strain", "printed"]
CONVENTIONS: tuple[str, ...] = ("force-strain", "printed")

__all__ = [
    "CONVENTIONS",
    "Convention",
    "bond_stiffness",
    "check_convention",
    "energy",
    "energy_and_forces",
    "forces",
    "lengths",
    "tension",
]


def check_convention(convention: str) -> str:
    """Return *convention* if it is one of :data:`CONVENTIONS`, else raise ParameterError."""
    if convention not in CONVENTIONS:
        raise ParameterError(
            f"energy convention {convention!r} is not known; valid: {', '.join(CONVENTIONS)}"
        )
    return convention


def _prefactor(r_a: NDArray, convention: str) -> NDArray | float:
    return r_a if check_convention(convention) == "force-strain" else 1.0


def _strain_and_k(r: NDArray, r_a: NDArray, k_t: NDArray, k_c: NDArray):
    eps = (r - r_a) / r_a
    k = np.where(eps > 0.0, k_t, k_c)
    return eps, k


def _tension(eps: NDArray, k: NDArray, r_a: NDArray, convention: str) -> NDArray:
    return _prefactor(r_a, convention) * k * eps / r_a


def _energy(eps: NDArray, k: NDArray, r_a: NDArray, convention: str) -> NDArray:
    return 0.5 * _prefactor(r_a, convention) * k * eps * eps


def _forces(d, r, eps, k, r_a, convention: str) -> NDArray:
    return -(_tension(eps, k, r_a, convention) / r)[:, None] * d


def _bonds(d: ArrayLike, r_a: ArrayLike, k_t: ArrayLike, k_c: ArrayLike):
    """(d, r_a, r, ε, K): bond vectors, zero-force and current lengths, strain, stiffness."""
    d = np.asarray(d, dtype=float)
    r_a = np.asarray(r_a, dtype=float)
    r = lengths(d)
    eps, k = _strain_and_k(r, r_a, np.asarray(k_t, float), np.asarray(k_c, float))
    return d, r_a, r, eps, k


def lengths(d: ArrayLike) -> NDArray:
    """Length of each vector of *d* (its trailing axis), shape ``d.shape[:-1]`` [µm].

    The value of ``np.linalg.norm(d, axis=-1)`` bit for bit (the squares
    summed in the same order), without its temporaries: 3× faster on the
    (m, 2) bond vectors of a monolayer.

    Examples
    --------
    >>> import numpy as np
    >>> lengths(np.array([[3.0, 4.0], [1.0, 0.0]])).tolist()
    [5.0, 1.0]
    """
    d = np.asarray(d, dtype=float)
    s = d[..., 0] * d[..., 0]
    for c in range(1, d.shape[-1]):
        s += d[..., c] * d[..., c]
    return np.sqrt(s, out=s)


def energy(
    d: ArrayLike,
    r_a: ArrayLike,
    k_t: ArrayLike,
    k_c: ArrayLike,
    convention: Convention = "force-strain",
) -> NDArray:
    """Energy of each bond [nN·µm].

    Parameters
    ----------
    d : array_like, shape (m, dim)
        Bond vectors x_j − x_i [µm].
    r_a : array_like, shape (m,)
        Zero-force lengths a·r₀ [µm], positive.
    k_t, k_c : array_like, shape (m,)
        Tensile and compressive axial stiffness [nN].
    convention : {"force-strain", "printed"}
        Energy convention (module docstring).

    Returns
    -------
    ndarray, shape (m,)
    """
    d, r_a, r, eps, k = _bonds(d, r_a, k_t, k_c)
    return _energy(eps, k, r_a, convention)


def tension(
    r: ArrayLike,
    r_a: ArrayLike,
    k_t: ArrayLike,
    k_c: ArrayLike,
    convention: Convention = "force-strain",
) -> tuple[NDArray, NDArray]:
    """Bond tension T = dE/dr [nN] and axial stiffness dT/dr [nN/µm] at lengths *r*.

    T is positive in tension. At the kink (r = r_a) T = 0 and the returned
    stiffness is the compressive one (the law is C¹ there, not C²).
    """
    r = np.asarray(r, dtype=float)
    r_a = np.asarray(r_a, dtype=float)
    eps, k = _strain_and_k(r, r_a, np.asarray(k_t, float), np.asarray(k_c, float))
    c = _prefactor(r_a, convention)
    return _tension(eps, k, r_a, convention), c * k / (r_a * r_a)


def forces(
    d: ArrayLike,
    r_a: ArrayLike,
    k_t: ArrayLike,
    k_c: ArrayLike,
    convention: Convention = "force-strain",
) -> NDArray:
    """Force on the *j* end of each bond [nN] (the *i* end gets the opposite).

    ``f_j = −dE/dx_j = −T d/r``: a stretched bond pulls *j* towards *i*.
    """
    d, r_a, r, eps, k = _bonds(d, r_a, k_t, k_c)
    return _forces(d, r, eps, k, r_a, convention)


def energy_and_forces(
    d: ArrayLike,
    r_a: ArrayLike,
    k_t: ArrayLike,
    k_c: ArrayLike,
    convention: Convention = "force-strain",
) -> tuple[NDArray, NDArray]:
    """:func:`energy` and :func:`forces` of the same bonds, bit for bit, in one pass.

    The lengths and strains are computed once (what an energy-and-forces
    evaluation of a network costs most).

    Examples
    --------
    >>> import numpy as np
    >>> e, f = energy_and_forces(np.array([[1.1, 0.0]]), [1.0], [10.0], [1.0])
    >>> round(float(e[0]), 12), f.round(12).tolist()
    (0.05, [[-1.0, -0.0]])
    """
    d, r_a, r, eps, k = _bonds(d, r_a, k_t, k_c)
    return _energy(eps, k, r_a, convention), _forces(d, r, eps, k, r_a, convention)


def bond_stiffness(
    d: ArrayLike,
    r_a: ArrayLike,
    k_t: ArrayLike,
    k_c: ArrayLike,
    convention: Convention = "force-strain",
    modified: bool = False,
) -> NDArray:
    r"""Exact stiffness d²E/dd² of each bond, shape (m, dim, dim) [nN/µm].

    :math:`k = T' \, n n^T + (T/r)(I - n n^T)`, the axial and the geometric
    term. The bond's block in the global Hessian is ``[[k, -k], [-k, k]]``.

    Parameters
    ----------
    modified : bool
        Drop the negative geometric term of compressed bonds (T < 0), which
        makes every bond block positive semi-definite (the Newton "modified
        Hessian").
    """
    d = np.asarray(d, dtype=float)
    r = lengths(d)
    t, dt = tension(r, r_a, k_t, k_c, convention)
    n = d / r[:, None]
    geo = t / r
    if modified:
        geo = np.maximum(geo, 0.0)
    axial = dt - geo
    dim = d.shape[-1]
    # entry by entry: the same products as axial ⊗ (n nᵀ) + geo I, without (m, dim, dim)
    # temporaries (a monolayer's Hessian spent 40 % of its assembly here)
    k = np.empty((len(r), dim, dim))
    for a in range(dim):
        for b in range(a, dim):
            k[:, a, b] = axial * (n[:, a] * n[:, b])
            if a == b:
                k[:, a, a] += geo
            else:
                k[:, b, a] = k[:, a, b]
    return k
