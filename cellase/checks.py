"""Argument checks shared by every stage: numbers, counts, strains, flags, point arrays.

Each check returns the value in its canonical type (``float``, ``int``,
``bool``, a float array) or raises :class:`~cellase.errors.ParameterError`
with a message that names the argument, the value given and what would be
valid. Stages import these instead of writing their own, so one kind of
argument is validated, and worded, one way everywhere.

Examples
--------
>>> from cellase.checks import check_area_strain, check_count, check_positive
>>> check_positive(2, "E", "kPa"), check_count(3, "cells", 1), check_area_strain(0.1)
(2.0, 3, 0.1)
>>> check_count(0, "cells", 1)
Traceback (most recent call last):
...
cellase.errors.ParameterError: cells = 0; expected an integer >= 1
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError

__all__ = [
    "as_points",
    "as_python_number",
    "check_area_strain",
    "check_area_strains",
    "check_count",
    "check_flag",
    "check_patch_size",
    "check_poisson",
    "check_positive",
    "check_seed",
    "check_tolerance",
]


def check_positive(value, name: str, unit: str) -> float:
    """``float(value)`` if it is a finite number > 0, else ParameterError naming it.

    ``unit`` is printed after the range (``"µm"``, ``"[nN]"``, ``""``).

    Examples
    --------
    >>> check_positive("0.5", "pixel_um", "µm")
    0.5
    """
    if isinstance(value, bool):
        raise ParameterError(f"{name} = {value!r} must be a number > 0 {unit}".rstrip())
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r} must be a number > 0 {unit}".rstrip()) from None
    if not math.isfinite(x) or x <= 0.0:
        raise ParameterError(f"{name} = {value!r} must be a finite number > 0 {unit}".rstrip())
    return x


def as_python_number(value) -> int | float | None:
    """The Python ``int`` or ``float`` of a real number (NumPy scalars too), else None.

    Bools (Python's and NumPy's), strings, complex numbers, arrays and
    everything else give None, so callers word their own error. A NumPy float
    narrower than float64 (float16, float32) becomes the shortest decimal that
    identifies it — ``np.float32(0.9)`` gives ``0.9``, the number that was
    meant, not its binary expansion 0.8999999761581421 — so a value stored from
    it is the one the Python number gives.

    Examples
    --------
    >>> as_python_number(np.float32(0.9)), as_python_number(np.int64(5)), as_python_number("5")
    (0.9, 5, None)
    >>> as_python_number(True) is None
    True
    """
    if isinstance(value, bool | np.bool_):
        return None
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, np.floating) and value.dtype.itemsize < 8:
        return float(str(value))
    if isinstance(value, float | np.floating):
        return float(value)
    return None


def check_tolerance(value, name: str, unit: str = "nN") -> float:
    """A convergence tolerance as a float: a real number (NumPy's too), finite and > 0.

    Unlike :func:`check_positive` it takes no strings: a tolerance comes from
    code, and ``inf`` (which would report convergence at any residual) is
    refused.

    Examples
    --------
    >>> check_tolerance(np.float32(0.001), "fmax")
    0.001
    >>> check_tolerance(float("inf"), "fmax")
    Traceback (most recent call last):
    ...
    cellase.errors.ParameterError: fmax = inf must be a finite number > 0 [nN]
    """
    x = as_python_number(value)
    try:
        ok = x is not None and math.isfinite(x) and x > 0
    except OverflowError:  # an int too large for a float
        ok = False
    if not ok:
        raise ParameterError(f"{name} = {value!r} must be a finite number > 0 [{unit}]")
    return float(x)


#: What :func:`check_seed` accepts besides None and integers, by default.
SEED_OBJECTS: tuple[type, ...] = (
    np.random.Generator,
    np.random.SeedSequence,
    np.random.BitGenerator,
)


def check_seed(seed, name: str = "seed", accept: tuple[type, ...] = SEED_OBJECTS):
    """A random seed: None, an integer >= 0 (NumPy's too, returned as ``int``), or an
    instance of one of ``accept`` (returned as is), else ParameterError.

    ``accept`` lists the NumPy random objects the caller can use (default
    :data:`SEED_OBJECTS`: a Generator, SeedSequence or BitGenerator, all of which
    ``numpy.random.default_rng`` takes); ``()`` for integers only.

    Examples
    --------
    >>> check_seed(np.int64(5)), check_seed(None)
    (5, None)
    >>> check_seed(-1, accept=(np.random.SeedSequence,))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    cellase.errors.ParameterError: seed = -1; expected an integer >= 0, None or a numpy...
    """
    if seed is None or (accept and isinstance(seed, accept)):
        return seed
    if not isinstance(seed, bool | np.bool_) and isinstance(seed, int | np.integer) and seed >= 0:
        return int(seed)
    kinds = " / ".join(t.__name__ for t in accept)
    also = f" or a numpy.random.{kinds}" if accept else ""
    raise ParameterError(f"{name} = {seed!r}; expected an integer >= 0, None{also}")


def check_count(value, name: str, low: int = 0) -> int:
    """``int(value)`` if it is an integer (not a bool) >= ``low``, else ParameterError.

    Examples
    --------
    >>> check_count(np.int64(4), "marker_sets", 1)
    4
    """
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
        raise ParameterError(f"{name} = {value!r}; expected an integer >= {low}")
    return int(value)


def check_flag(value, name: str) -> bool:
    """``bool(value)`` if it is a bool (NumPy's too), else ParameterError.

    Examples
    --------
    >>> check_flag(np.True_, "images")
    True
    """
    if not isinstance(value, bool | np.bool_):
        raise ParameterError(f"{name} = {value!r}; expected True or False")
    return bool(value)


def check_area_strain(value, name: str = "area_strain") -> float:
    """An equibiaxial area strain ε_A as a float: finite and > −1 (the area stays positive).

    Examples
    --------
    >>> check_area_strain(-1.0)
    Traceback (most recent call last):
    ...
    cellase.errors.ParameterError: area_strain = -1.0 must be a finite number > -1
    """
    if isinstance(value, bool):
        raise ParameterError(f"{name} = {value!r} must be a number > -1")
    try:
        eps = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r} must be a number > -1") from None
    if not math.isfinite(eps) or eps <= -1.0:
        raise ParameterError(f"{name} = {value!r} must be a finite number > -1")
    return eps


def check_area_strains(values, name: str = "area_strains") -> tuple[float, ...]:
    """A non-empty sequence of distinct load cases (each :func:`check_area_strain`).

    Examples
    --------
    >>> check_area_strains([0, 0.1])
    (0.0, 0.1)
    >>> check_area_strains([0.1, 0.1])  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    cellase.errors.ParameterError: area_strains = [0.1, 0.1] repeats a load case; ...
    """
    if isinstance(values, str | bytes) or not isinstance(
        values, Sequence | np.ndarray | int | float | np.number
    ):
        raise ParameterError(f"{name} = {values!r}; expected a list of area strains > -1")
    flat = np.atleast_1d(np.asarray(values, dtype=object)).ravel().tolist()
    if not flat:
        raise ParameterError(f"{name} = {values!r}; expected a non-empty list of values > -1")
    eps = tuple(check_area_strain(v, f"{name}[{k}]") for k, v in enumerate(flat))
    if len(set(eps)) != len(eps):
        raise ParameterError(f"{name} = {list(eps)} repeats a load case; expected distinct values")
    return eps


def check_poisson(nu) -> float:
    """Poisson's ratio as a float in (−1, 0.5] (0.5: incompressible), else ParameterError.

    Examples
    --------
    >>> check_poisson(0.4993)
    0.4993
    """
    try:
        x = float(nu)
    except (TypeError, ValueError):
        raise ParameterError(f"nu = {nu!r} must be a number in (-1, 0.5]") from None
    if not (-1.0 < x <= 0.5):  # also rejects NaN
        raise ParameterError(
            f"nu = {nu!r} is not a valid Poisson's ratio: it must lie in (-1, 0.5] "
            "(0.5 is the incompressible limit)"
        )
    return x


def check_patch_size(
    patch_size, name: str = "patch_size", axes: str = "axis"
) -> tuple[float, float]:
    """An ellipse's (major, minor) lengths [µm], validated (major >= minor > 0).

    ``axes``: "axis" for full axis lengths (an FA patch's 2 × 1 µm), "semi-axis"
    for semi-axes; only the messages differ.

    Examples
    --------
    >>> check_patch_size((2, 1))
    (2.0, 1.0)
    """
    try:
        major, minor = (float(v) for v in patch_size)
    except (TypeError, ValueError):
        raise ParameterError(
            f"{name} = {patch_size!r} must be two lengths (major, minor {axes}) in µm"
        ) from None
    major = check_positive(major, f"{name}[0] (major {axes})", "µm")
    minor = check_positive(minor, f"{name}[1] (minor {axes})", "µm")
    if minor > major:
        raise ParameterError(
            f"{name} = {patch_size!r}: the first entry is the major {axes} and must "
            f"be >= the minor {axes}"
        )
    return major, minor


def as_points(points: ArrayLike, name: str, n: int | None = None) -> NDArray[np.float64]:
    """Points as a float array of shape (..., 2) (or exactly (n, 2)), all finite.

    Raises
    ------
    ParameterError
        Wrong shape, non-numeric, or a NaN/inf entry (the first one is named).

    Examples
    --------
    >>> as_points([[0, 1], [2, 3]], "fa_positions", n=2).dtype
    dtype('float64')
    """
    try:
        arr = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} must be an array of numbers of shape (..., 2)") from None
    if n is not None:
        if arr.shape != (n, 2):
            raise ParameterError(
                f"{name} has shape {arr.shape}; expected ({n}, 2) [one row per FA]"
            )
    elif arr.ndim == 0 or arr.shape[-1] != 2:
        raise ParameterError(f"{name} has shape {arr.shape}; expected (..., 2) [x, y in µm]")
    bad = ~np.isfinite(arr)
    if np.any(bad):
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ParameterError(
            f"{name}{list(idx)} = {float(arr[idx])} is not finite; {name} must be finite numbers"
        )
    return arr
