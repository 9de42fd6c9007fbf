"""Random point sets for network generation.

:func:`poisson_disc` is an implementation of Bridson's fast Poisson-disc
sampling (R. Bridson, "Fast Poisson disk sampling in arbitrary dimensions",
SIGGRAPH 2007 sketches) in two dimensions, with the background grid of cell
size ``radius / sqrt(2)`` that holds at most one sample per cell. The random
numbers and the *k* candidate offsets around an active sample are computed
with NumPy, a block of iterations at a time; the candidates are then tested in
plain Python, each against a list, kept per grid cell, of the samples in the
cell's neighbourhood (those of the cell and its four edge neighbours first), stopping
at the first sample closer than the radius. Every random number comes from the
one :class:`numpy.random.Generator` passed in, so the same generator state
always gives the same points.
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
_NEIGHBOURHOOD = [(di, dj) for di in range(-2, 3) for dj in range(-2, 3) if abs(di) + abs(dj) < 4]

# where an empty grid cell puts its stand-in sample [µm]
_EMPTY = (1e30, 1e30)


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
    r2 = radius * radius
    # (the sample-store size of earlier versions: an extent whose area / radius²
    # overflows raises the same OverflowError as it always did)
    int(2 * width * height / r2)
    trunc = math.trunc  # = int() on floats, and faster

    # The grid, flat: cell (i, j) is entry i * stride + j. A candidate lies
    # within 2 radius (< 3 cells) of the box, so i >= -2 and j >= -2, and the
    # padding keeps i <= nx + 2 and j <= ny + 2 well away from the entries
    # that negative indices reach (counted from the end of the list, or from
    # the end of the previous column), so the map is one-to-one.
    pad = 6
    stride = ny + 2 * pad
    size = (nx + 2 * pad) * stride
    # near[c]: the samples (x, y) in the neighbourhood of cell c, those in c
    # itself and in its four edge neighbours first (n_first[c] of them), then
    # the rest: most candidates are rejected by the first one.
    # occupant[c]: the sample in cell c, or None.
    n_first = [0] * size
    occupant: list = [None] * size
    # An empty cell counts as a sample at _EMPTY (as it always has), which can
    # reject a candidate in the box only when the box or the radius is
    # astronomically large; then near[c] holds _EMPTY too while a cell of c's
    # neighbourhood is empty.
    empty_rejects = not (width <= 1e29 and height <= 1e29 and r2 <= 1e59)
    if empty_rejects:
        near: list = [[_EMPTY] for _ in range(size)]
        n_filled = [0] * size
    else:
        near = [()] * size
    # the neighbourhood as flat offsets, the cell itself and its edge neighbours first
    around = sorted(
        ((di * stride + dj, abs(di) + abs(dj) < 2) for di, dj in _NEIGHBOURHOOD),
        key=lambda o: not o[1],
    )

    # samples relative to (xmin, ymin); `active` holds their indices
    px: list[float] = []
    py: list[float] = []
    active: list[int] = []
    first = rng.random(2) * (width, height)
    accepted = [tuple(first.tolist())]
    it = _BLOCK
    while True:
        for t in accepted:  # add the samples accepted in the last round
            x, y = t
            g = trunc(x * inv_cell) * stride + trunc(y * inv_cell)
            if occupant[g] is not None:
                # two samples in one cell (rounding, at a distance of ~radius;
                # not seen in practice): as before, the later one replaces the
                # earlier in the grid, and only the grid's samples reject
                for di, dj in _NEIGHBOURHOOD:
                    h = g + di * stride + dj
                    near[h].remove(occupant[g])
                    n_first[h] -= abs(di) + abs(dj) < 2
            elif empty_rejects:
                for di, dj in _NEIGHBOURHOOD:
                    h = g + di * stride + dj
                    n_filled[h] += 1
                    if n_filled[h] == len(_NEIGHBOURHOOD):
                        near[h].remove(_EMPTY)
            occupant[g] = t
            for h, first in around:  # (the order in a list changes no result, only speed)
                h += g
                lst = near[h]
                if not lst:
                    near[h] = [t]
                elif first:
                    lst.insert(n_first[h], t)
                else:
                    lst.append(t)
                n_first[h] += first
            active.append(len(px))
            px.append(x)
            py.append(y)
        if not active:
            break
        if it == _BLOCK:  # random numbers for the next _BLOCK iterations
            u = rng.random((_BLOCK, 2 * k + 1))
            picks = u[:, 0].tolist()
            rho = radius * np.sqrt(1.0 + 3.0 * u[:, 1 : k + 1])  # uniform in the annulus
            phi = 2.0 * math.pi * u[:, k + 1 :]
            offsets = np.empty((_BLOCK, 2 * k))  # x0, y0, x1, y1, ... per iteration
            offsets[:, 0::2] = rho * np.cos(phi)
            offsets[:, 1::2] = rho * np.sin(phi)
            it = 0
        pick = trunc(picks[it] * len(active))
        centre = active[pick]
        cx, cy = px[centre], py[centre]
        row = iter(offsets[it].tolist())
        it += 1
        # the candidates, in draw order, that are in the box and not rejected by
        # a sample (a, b) of their cell's neighbourhood: (a - x) * (a - x) +
        # (b - y) * (b - y) < r2, rounded as NumPy's (a - x) ** 2 + ... was
        valid = []
        for ox, oy in zip(row, row, strict=False):  # (x, y) pairs of the row
            x = cx + ox
            y = cy + oy
            for a, b in near[trunc(x * inv_cell) * stride + trunc(y * inv_cell)]:
                a -= x
                b -= y
                if a * a + b * b < r2:
                    break
            else:
                if x >= 0.0 and x < width and y >= 0.0 and y < height:
                    valid.append((x, y))
        if not valid:  # k failures: retire the active sample
            active[pick] = active[-1]
            active.pop()
            accepted = valid
            continue
        # accept the valid candidates in draw order, each only if it is far
        # enough from the ones accepted before it in this round (Python's **,
        # as always)
        accepted = valid[:1]
        for t in valid[1:]:
            x, y = t
            for a, b in accepted:
                if not ((x - a) ** 2 + (y - b) ** 2 >= r2):
                    break
            else:
                accepted.append(t)
    return np.stack([np.array(px) + xmin, np.array(py) + ymin], axis=1)
