"""The cell's outline: the membrane polygon and the nucleus (SPEC §1, steps 1 and 3).

:func:`random_polygon` draws a random convex membrane polygon,
:func:`place_nucleus` the nucleus ellipse inside a polygon, and
:func:`nuclear_chords` the nuclear actin chords across the nuclear-membrane
ring. The order of the random draws is part of the network's definition
(:mod:`cellase.build.cell`): the same generator state gives the same cell.
Lengths in µm, areas in µm², angles in degrees.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..errors import GeometryError
from ..materials import SIZE_RULES, Parameters
from .geometry import (
    Ellipse,
    convex_hull,
    polygon_area,
    polygon_centroid,
    sample_in_convex_polygon,
)

__all__ = [
    "MAX_NUCLEUS_ATTEMPTS",
    "MAX_POLYGON_ATTEMPTS",
    "SIZE_RULES",
    "nuclear_chords",
    "place_nucleus",
    "random_polygon",
]

#: Random polygons drawn before giving up (a random hexagon is in convex
#: position with probability ~0.12 and must also be large enough).
MAX_POLYGON_ATTEMPTS = 10_000

#: Draws of random nucleus axes/angle tried before a polygon is declared too
#: small for the nucleus.
MAX_NUCLEUS_ATTEMPTS = 50


def draw_polygon(params: Parameters, rng: np.random.Generator) -> NDArray[np.float64] | None:
    """One random polygon draw (CCW, box frame) [µm], or None if it is rejected.

    The single draw behind :func:`random_polygon`, for callers that add their
    own acceptance test (:func:`cellase.build.endothelial_cell` also needs the
    nucleus to fit). With ``membrane.size_rule = "area"`` an accepted shape is
    then scaled about its area centroid to an area drawn uniformly from
    ``membrane.cell_area_range`` (one more random number); with ``"box"`` it
    is returned as drawn.
    """
    n = params["membrane.n_vertices"]
    pts = rng.random((n, 2)) * params["membrane.polygon_box"]
    hull = convex_hull(pts)
    if len(hull) != n:
        return None
    poly = pts[hull]
    area = polygon_area(poly)
    if area < params["membrane.min_cell_area"]:
        return None
    if params["membrane.size_rule"] == "area":
        target = rng.uniform(*params["membrane.cell_area_range"])
        centre = polygon_centroid(poly)
        poly = centre + (poly - centre) * math.sqrt(target / area)
    return poly


def random_polygon(params: Parameters, rng: np.random.Generator) -> NDArray[np.float64]:
    """Random convex membrane polygon (SPEC §1) [µm].

    ``n_vertices`` points uniform in ``[0, polygon_box]²``, redrawn until all
    are vertices of their convex hull and the hull has area at least
    ``min_cell_area`` (which, under the default ``size_rule = "area"``, only
    rejects slivers: the shape is then scaled to an area uniform in
    ``cell_area_range``, :func:`draw_polygon`).

    Parameters
    ----------
    params : Parameters
        Uses ``membrane.n_vertices``, ``membrane.polygon_box``,
        ``membrane.min_cell_area``, ``membrane.size_rule``,
        ``membrane.cell_area_range``.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (n_vertices, 2)
        CCW vertices, in the box frame.

    Raises
    ------
    GeometryError
        No acceptable polygon in :data:`MAX_POLYGON_ATTEMPTS` draws.
    """
    for _ in range(MAX_POLYGON_ATTEMPTS):
        poly = draw_polygon(params, rng)
        if poly is not None:
            return poly
    raise polygon_failure(params)


def polygon_failure(params: Parameters) -> GeometryError:
    """The error for no polygon accepted in :data:`MAX_POLYGON_ATTEMPTS` draws."""
    return GeometryError(
        f"no random polygon of {params['membrane.n_vertices']} vertices in convex position "
        f"with area >= min_cell_area = {params['membrane.min_cell_area']:g} µm² (box "
        f"{params['membrane.polygon_box']:g} µm) in {MAX_POLYGON_ATTEMPTS} draws; lower "
        "min_cell_area or n_vertices"
    )


def place_nucleus(
    polygon: NDArray[np.float64],
    params: Parameters,
    rng: np.random.Generator,
    frame_origin: tuple[float, float] | NDArray[np.float64] = (0.0, 0.0),
) -> Ellipse:
    """Draw the nucleus ellipse inside a convex polygon (SPEC §1).

    Parameters
    ----------
    polygon : ndarray, shape (k, 2)
        CCW convex membrane polygon in the working frame [µm].
    params : Parameters
        Uses the ``nucleus`` section.
    rng : numpy.random.Generator
    frame_origin : (2,) array_like, optional
        Position of the working frame's origin in the input frame [µm]: an
        explicit ``nucleus.centre`` (input frame) becomes ``centre -
        frame_origin``.

    Returns
    -------
    Ellipse
        In the working frame.

    Raises
    ------
    GeometryError
        "nucleus outside the cell": an explicit centre/axes/angle leaves less
        than ``nucleus_clearance`` between nucleus and membrane, or no random
        position fits in :data:`MAX_NUCLEUS_ATTEMPTS` draws of the random
        axes/angle.
    """
    centre = params["nucleus.centre"]
    angle = params["nucleus.angle_deg"]
    clearance = params["nucleus.nucleus_clearance"]
    major_range = params["nucleus.semi_major_range"]
    minor_range = params["nucleus.semi_minor_range"]
    fixed = angle != "random" and major_range[0] == major_range[1]
    fixed = fixed and minor_range[0] == minor_range[1]
    attempts = 1 if fixed else MAX_NUCLEUS_ATTEMPTS
    for _ in range(attempts):
        a = rng.uniform(*major_range)
        b = rng.uniform(*minor_range)
        a, b = max(a, b), min(a, b)
        theta = rng.uniform(0.0, 180.0) if angle == "random" else float(angle)
        if centre == "random":
            region = Ellipse((0.0, 0.0), a, b, theta).centre_region(polygon, clearance)
            if len(region) >= 3 and polygon_area(region) > 0.0:
                c = sample_in_convex_polygon(region, rng)
                return Ellipse((float(c[0]), float(c[1])), a, b, theta)
        else:
            c = np.asarray(centre, dtype=float) - np.asarray(frame_origin, dtype=float)
            ell = Ellipse((float(c[0]), float(c[1])), a, b, theta)
            gap = ell.gap_to_polygon(polygon)
            if gap >= clearance:
                return ell
    tried = "" if fixed else f" (last of {attempts} draws of the random axes/angle)"
    if centre == "random":
        raise GeometryError(
            f"nucleus outside the cell: no nucleus with semi-axes in {major_range} / "
            f"{minor_range} µm fits in this polygon (area {polygon_area(polygon):.4g} µm²) "
            f"with nucleus_clearance = {clearance:g} µm{tried}"
        )
    raise GeometryError(
        f"nucleus outside the cell: centre {list(centre)} (input frame) with semi-axes "
        f"[{a:.3g}, {b:.3g}] µm at {theta:.3g}° leaves a gap of {gap:.3g} µm to the "
        f"membrane{tried}; nucleus_clearance = {clearance:g} µm is required"
    )


def nuclear_chords(n: int, count: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """*count* random distinct pairs of non-adjacent ring nodes 0..n-1 (nuclear actin).

    Raises
    ------
    GeometryError
        Fewer non-adjacent pairs than *count*.

    Examples
    --------
    >>> import numpy as np
    >>> nuclear_chords(6, 2, np.random.default_rng(0)).shape
    (2, 2)
    """
    i, j = np.triu_indices(n, 1)
    ok = (j - i != 1) & ~((i == 0) & (j == n - 1))
    i, j = i[ok], j[ok]
    if count > len(i):
        raise GeometryError(
            f"n_nuclear_actin = {count} chords requested but the nuclear membrane has only "
            f"{n} nodes ({len(i)} non-adjacent pairs); lower n_nuclear_actin or "
            "nuclear_segment_length"
        )
    pick = np.sort(rng.choice(len(i), size=count, replace=False))
    return np.stack([i[pick], j[pick]], axis=1)
