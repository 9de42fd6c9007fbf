"""Random point sets for network generation.

:func:`poisson_disc` is an implementation of Bridson's fast Poisson-disc
sampling (R. Bridson, "Fast Poisson disk sampling in arbitrary dimensions",
SIGGRAPH 2007 sketches) in two dimensions, with the background grid of cell
size ``radius / sqrt(2)`` that holds at most one sample per cell. The test of
the *k* candidates around an active sample is vectorised; every random number
comes from the one :class:`numpy.random.Generator` passed in, so the same
generator state always gives the same points.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..checks import as_python_number, check_seed
from ..errors import ParameterError

__all__ = ["poisson_disc"]

#: Candidates tried around an active sample before it is retired (Bridson's k).
BRIDSON_CANDIDATES = 30

# iterations whose random numbers are drawn in one call
_BLOCK = 256

# offsets (in grid cells) of the neighbourhood that can hold a sample closer
# than ``radius`` to a point: the 5 x 5 block without its four corners
_NEIGHBOURHOOD = np.array(
    [(di, dj) for di in range(-2, 3) for dj in range(-2, 3) if abs(di) + abs(dj) < 4],
    dtype=np.int64,
)


def poisson_disc(
    bounds: Sequence[float],
    radius: float,
    rng: np.random.Generator,
    k: int = BRIDSON_CANDIDATES,
) -> NDArray[np.float64]:
    """Poisson-disc sample of a rectangle (Bridson 2007).

    Every pair of returned points is at least *radius* apart, and (up to the
    *k*-trial approximation of the algorithm) no further point could be added:
    every point of the rectangle lies within about ``2 * radius`` of a sample.

    Parameters
    ----------
    bounds : sequence of 4 floats
        ``(xmin, ymin, xmax, ymax)`` of the rectangle [µm].
    radius : float
        Minimum distance between samples [µm], > 0.
    rng : numpy.random.Generator (or a seed: int >= 0, SeedSequence)
        Source of every random number (same state, same points); a seed is
        turned into a generator by ``numpy.random.default_rng``.
    k : int, optional
        Candidates drawn in the annulus ``[radius, 2 radius]`` around an active
        sample before it is retired (Bridson's *k*, default 30).

    Returns
    -------
    ndarray, shape (n, 2)
        Sample positions [µm], in the order they were accepted.

    Raises
    ------
    ParameterError
        Non-positive or non-numeric radius, empty rectangle, *k* not an
        integer >= 1, or *rng* neither a generator nor a seed.

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.build.sampling import poisson_disc
    >>> pts = poisson_disc((0, 0, 20, 10), 2.0, np.random.default_rng(0))
    >>> from scipy.spatial.distance import pdist
    >>> bool(pdist(pts).min() >= 2.0)
    True
    """
    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    r = as_python_number(radius)
    if r is None or not (math.isfinite(r) and r > 0):
        raise ParameterError(f"poisson_disc radius = {radius!r} must be a finite number > 0")
    radius = float(r)
    if not (xmax > xmin and ymax > ymin):
        raise ParameterError(f"poisson_disc bounds = {tuple(bounds)!r} are an empty rectangle")
    if not isinstance(as_python_number(k), int) or k < 1:
        raise ParameterError(f"poisson_disc k = {k!r} must be an integer >= 1")
    k = int(k)
    rng = np.random.default_rng(check_seed(rng, "rng"))
    width, height = xmax - xmin, ymax - ymin
    cell = radius / math.sqrt(2.0)
    inv_cell = 1.0 / cell
    nx, ny = int(math.ceil(width / cell)), int(math.ceil(height / cell))
    # empty border cells: candidates lie within 2 radius (< 3 cells) of the box,
    # their neighbourhood within 2 cells more, so look-ups never leave the grid
    pad = 6
    stride = ny + 2 * pad
    grid = np.full((nx + 2 * pad) * stride, -1, dtype=np.int64)
    base = pad * stride + pad
    offsets = (_NEIGHBOURHOOD[:, 0] * stride + _NEIGHBOURHOOD[:, 1])[None, :]
    r2 = radius * radius

    # sample store (coordinates relative to xmin, ymin); the extra last entry is
    # a far-away sentinel that grid value -1 points at, so empty cells never
    # reject a candidate
    cap = int(2 * width * height / r2) + 16
    px = np.empty(cap + 1)
    py = np.empty(cap + 1)
    px[-1] = py[-1] = 1e30

    def flat_cell(x: NDArray, y: NDArray) -> NDArray:
        ix = (x * inv_cell).astype(np.int64)
        iy = (y * inv_cell).astype(np.int64)
        return ix * stride + iy + base

    first = rng.random(2) * (width, height)
    px[0], py[0] = first
    grid[flat_cell(first[:1], first[1:])[0]] = 0
    n = 1
    active = [0]
    it = _BLOCK
    while active:
        if it == _BLOCK:  # random numbers for the next _BLOCK iterations
            u = rng.random((_BLOCK, 2 * k + 1))
            picks = u[:, 0].tolist()
            rho = radius * np.sqrt(1.0 + 3.0 * u[:, 1 : k + 1])  # uniform in the annulus
            phi = 2.0 * math.pi * u[:, k + 1 :]
            off_x, off_y = rho * np.cos(phi), rho * np.sin(phi)
            it = 0
        pick = int(picks[it] * len(active))
        centre = active[pick]
        cx = px[centre] + off_x[it]
        cy = py[centre] + off_y[it]
        it += 1
        inside = (cx >= 0.0) & (cx < width) & (cy >= 0.0) & (cy < height)
        cells = flat_cell(cx, cy)
        near = grid[cells[:, None] + offsets]
        d2 = (px[near] - cx[:, None]) ** 2 + (py[near] - cy[:, None]) ** 2
        ok = np.nonzero(inside & (d2 >= r2).all(axis=1))[0]
        if len(ok) == 0:  # k failures: retire the active sample
            active[pick] = active[-1]
            active.pop()
            continue
        # accept the valid candidates in draw order, each only if it is far
        # enough from the ones accepted before it in this round
        xs, ys = cx[ok].tolist(), cy[ok].tolist()
        taken: list[int] = []
        for c in range(len(xs)):
            x, y = xs[c], ys[c]
            if all((x - xs[t]) ** 2 + (y - ys[t]) ** 2 >= r2 for t in taken):
                taken.append(c)
        if n + len(taken) > cap:  # pragma: no cover - cap is generous
            px = np.concatenate([px[:n], np.empty(cap), px[-1:]])
            py = np.concatenate([py[:n], np.empty(cap), py[-1:]])
            cap = len(px) - 1
        for c in taken:
            px[n], py[n] = xs[c], ys[c]
            grid[cells[ok[c]]] = n
            active.append(n)
            n += 1
    return np.stack([px[:n] + xmin, py[:n] + ymin], axis=1)
