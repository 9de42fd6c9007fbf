"""Plane geometry for the cell networks: convex polygons, ellipses, triangle meshes.

Conventions: points are arrays of shape ``(..., 2)`` in µm; polygons are
``(k, 2)`` vertex arrays, counter-clockwise (CCW) once validated, without a
repeated closing vertex; angles are in degrees, counter-clockwise from +x.

A convex polygon is described by its edge half-planes: for the CCW edge
``P[e] -> P[e+1]`` the unit inward normal ``n[e]`` and the offset ``c[e]``, so
that ``n[e] @ x - c[e]`` is the signed distance of *x* to the edge's line,
positive inside. For a point inside a convex polygon, its distance to the
boundary is the smallest of these.

An :class:`Ellipse` is a filled ellipse (the nucleus); the distance between it
and a line follows from its support function, which makes the clearance and
"passes near but not through" tests exact and vectorised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..errors import GeometryError

__all__ = [
    "Ellipse",
    "boundary_position",
    "locate_in_triangles",
    "clip_convex_polygon",
    "clip_segments",
    "convex_hull",
    "edge_halfplanes",
    "point_segment_distance",
    "points_in_convex_polygon",
    "polygon_area",
    "polygon_centroid",
    "sample_in_convex_polygon",
    "validate_convex_polygon",
]

#: Relative tolerance for "collinear" (|cross| of two edges <= tol * |e1| |e2|).
COLLINEAR_TOL = 1e-10

#: Points used to tabulate an ellipse's arc length when splitting its boundary.
ELLIPSE_ARC_SAMPLES = 4096


# --------------------------------------------------------------------------
# polygons
# --------------------------------------------------------------------------


def polygon_area(vertices: ArrayLike) -> float:
    """Signed area of a polygon (shoelace formula) [µm²]; > 0 if CCW."""
    p = np.asarray(vertices, dtype=float)
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def polygon_centroid(vertices: ArrayLike) -> NDArray[np.float64]:
    """Area centroid of a simple polygon [µm], shape (2,).

    Raises
    ------
    GeometryError
        If the polygon has zero area.
    """
    p = np.asarray(vertices, dtype=float)
    q = np.roll(p, -1, axis=0)
    cross = p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    area = 0.5 * cross.sum()
    if area == 0.0:
        raise GeometryError("polygon has zero area; its centroid is undefined")
    return ((p + q) * cross[:, None]).sum(axis=0) / (6.0 * area)


def convex_hull(points: ArrayLike) -> NDArray[np.int64]:
    """Indices of the convex-hull vertices of 2D points, CCW (monotone chain).

    Points on a hull edge but not at a corner (collinear) are not vertices.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        Points [µm].

    Returns
    -------
    ndarray of int
        Indices into *points*, counter-clockwise, starting at the lowest-x
        (then lowest-y) point.
    """
    p = np.asarray(points, dtype=float)
    order = np.lexsort((p[:, 1], p[:, 0])).tolist()
    if len(order) < 3:
        return np.array(order, dtype=np.int64)
    pts = p.tolist()

    def turn(o: int, a: int, b: int) -> float:
        return (pts[a][0] - pts[o][0]) * (pts[b][1] - pts[o][1]) - (pts[a][1] - pts[o][1]) * (
            pts[b][0] - pts[o][0]
        )

    lower: list[int] = []
    for i in order:
        while len(lower) >= 2 and turn(lower[-2], lower[-1], i) <= 0:
            lower.pop()
        lower.append(i)
    upper: list[int] = []
    for i in reversed(order):
        while len(upper) >= 2 and turn(upper[-2], upper[-1], i) <= 0:
            upper.pop()
        upper.append(i)
    return np.array(lower[:-1] + upper[:-1], dtype=np.int64)


def _segments_intersect(p1: NDArray, p2: NDArray, q1: NDArray, q2: NDArray) -> bool:
    """True if closed segments p1p2 and q1q2 share a point."""

    def orient(a: NDArray, b: NDArray, c: NDArray) -> float:
        return float((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]))

    def on_segment(a: NDArray, b: NDArray, c: NDArray) -> bool:
        return bool(
            min(a[0], b[0]) <= c[0] <= max(a[0], b[0])
            and min(a[1], b[1]) <= c[1] <= max(a[1], b[1])
        )

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    if d1 * d2 < 0 and d3 * d4 < 0:
        return True
    return (
        (d1 == 0 and on_segment(q1, q2, p1))
        or (d2 == 0 and on_segment(q1, q2, p2))
        or (d3 == 0 and on_segment(p1, p2, q1))
        or (d4 == 0 and on_segment(p1, p2, q2))
    )


def validate_convex_polygon(vertices: ArrayLike) -> NDArray[np.float64]:
    """Check that *vertices* form a simple, strictly convex polygon.

    Parameters
    ----------
    vertices : array_like, shape (k, 2)
        Polygon vertices [µm] in order, either orientation, without repeating
        the first vertex at the end.

    Returns
    -------
    ndarray, shape (k, 2)
        The vertices, counter-clockwise (reversed if given clockwise).

    Raises
    ------
    GeometryError
        Fewer than 3 vertices, non-finite or coinciding vertices, a
        self-intersecting boundary, three collinear consecutive vertices, or a
        reflex (non-convex) vertex; the message names the vertices.

    Examples
    --------
    >>> from cellase.build.geometry import validate_convex_polygon
    >>> validate_convex_polygon([[0, 0], [0, 1], [1, 0]]).tolist()   # CW in, CCW out
    [[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]]
    """
    p = np.asarray(vertices, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise GeometryError(f"polygon must be a list of [x, y] vertices, got shape {p.shape}")
    k = len(p)
    if k < 3:
        raise GeometryError(f"polygon has {k} vertices; at least 3 are needed")
    if not np.all(np.isfinite(p)):
        raise GeometryError("polygon has non-finite vertex coordinates")
    e = np.roll(p, -1, axis=0) - p
    elen = np.hypot(e[:, 0], e[:, 1])
    for i in range(k):
        if elen[i] == 0.0:
            raise GeometryError(
                f"polygon vertices {i} and {(i + 1) % k} coincide at {p[i].tolist()}"
            )
    for i in range(k):
        for j in range(i + 2, k):
            if i == 0 and j == k - 1:
                continue  # adjacent through the closing edge
            if _segments_intersect(p[i], p[i + 1], p[j], p[(j + 1) % k]):
                raise GeometryError(
                    f"polygon is self-intersecting: edge {i}-{(i + 1) % k} meets "
                    f"edge {j}-{(j + 1) % k}"
                )
    e_prev = np.roll(e, 1, axis=0)
    cross = e_prev[:, 0] * e[:, 1] - e_prev[:, 1] * e[:, 0]
    scale = np.roll(elen, 1) * elen
    flat = np.abs(cross) <= COLLINEAR_TOL * scale
    if flat.any():
        i = int(np.flatnonzero(flat)[0])
        raise GeometryError(
            f"polygon has collinear vertices {(i - 1) % k}, {i}, {(i + 1) % k} "
            "(a vertex on a straight edge); remove the middle one"
        )
    sign = np.sign(polygon_area(p))
    reflex = np.sign(cross) != sign
    if reflex.any():
        i = int(np.flatnonzero(reflex)[0])
        raise GeometryError(
            f"polygon is not convex: vertex {i} at {p[i].tolist()} is a reflex corner"
        )
    return p[::-1].copy() if sign < 0 else p.copy()


def edge_halfplanes(polygon: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Unit inward normals and offsets of the edges of a CCW convex polygon.

    Returns
    -------
    normals : ndarray, shape (k, 2)
        ``normals[e]`` is the inward unit normal of edge ``e`` (vertex e to e+1).
    offsets : ndarray, shape (k,)
        ``normals @ x - offsets`` is the signed distance of *x* to the edge
        lines [µm], positive inside.
    """
    p = np.asarray(polygon, dtype=float)
    e = np.roll(p, -1, axis=0) - p
    n = np.stack([-e[:, 1], e[:, 0]], axis=1)
    n /= np.hypot(n[:, 0], n[:, 1])[:, None]
    return n, np.einsum("ij,ij->i", n, p)


def points_in_convex_polygon(
    points: ArrayLike, polygon: ArrayLike, margin: float = 0.0
) -> NDArray[np.bool_]:
    """Which points lie strictly inside a CCW convex polygon.

    Parameters
    ----------
    points : array_like, shape (n, 2)
        Points [µm].
    polygon : array_like, shape (k, 2)
        CCW convex polygon [µm].
    margin : float, optional
        Required distance to the boundary [µm]: a point counts as inside if its
        distance to every edge line exceeds *margin*.

    Returns
    -------
    ndarray of bool, shape (n,)
    """
    n, c = edge_halfplanes(polygon)
    d = np.asarray(points, dtype=float).reshape(-1, 2) @ n.T - c
    return (d > margin).all(axis=1)


def clip_convex_polygon(
    polygon: ArrayLike, normal: ArrayLike, offset: float
) -> NDArray[np.float64]:
    """Intersect a convex polygon with the half-plane ``normal @ x >= offset``.

    Sutherland–Hodgman step for one half-plane.

    Returns
    -------
    ndarray, shape (m, 2)
        The clipped polygon (CCW if the input is); ``m < 3`` if it is empty or
        degenerate.
    """
    p = np.asarray(polygon, dtype=float)
    nrm = np.asarray(normal, dtype=float)
    d = p @ nrm - offset
    out: list[NDArray] = []
    k = len(p)
    for i in range(k):
        j = (i + 1) % k
        if d[i] >= 0:
            out.append(p[i])
        if (d[i] >= 0) != (d[j] >= 0):
            t = d[i] / (d[i] - d[j])
            out.append(p[i] + t * (p[j] - p[i]))
    return np.array(out, dtype=float).reshape(-1, 2)


def sample_in_convex_polygon(polygon: ArrayLike, rng: np.random.Generator) -> NDArray[np.float64]:
    """One point uniformly distributed in a convex polygon [µm], shape (2,).

    The polygon is split into a fan of triangles from vertex 0; a triangle is
    picked with probability proportional to its area and a point drawn
    uniformly in it (two random numbers and one choice per call).
    """
    p = np.asarray(polygon, dtype=float)
    a, b, c = p[0], p[1:-1], p[2:]
    areas = 0.5 * np.abs((b[:, 0] - a[0]) * (c[:, 1] - a[1]) - (b[:, 1] - a[1]) * (c[:, 0] - a[0]))
    tri = int(rng.choice(len(areas), p=areas / areas.sum()))
    u, v = rng.random(2)
    if u + v > 1.0:
        u, v = 1.0 - u, 1.0 - v
    return a + u * (b[tri] - a) + v * (c[tri] - a)


def clip_segments(
    a: ArrayLike, b: ArrayLike, polygon: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int64], NDArray[np.int64]]:
    """Clip segments against a CCW convex polygon (Cyrus–Beck), vectorised.

    Segment ``s`` is ``a[s] + t (b[s] - a[s])`` for ``t`` in [0, 1]; its part
    inside the polygon is ``t_in < t < t_out``.

    Parameters
    ----------
    a, b : array_like, shape (m, 2)
        Segment ends [µm].
    polygon : array_like, shape (k, 2)
        CCW convex polygon [µm].

    Returns
    -------
    t_in, t_out : ndarray, shape (m,)
        Parameters where the segment enters and leaves the polygon; ``t_in =
        0`` if ``a`` is inside, ``t_out = 1`` if ``b`` is inside. No part of
        the segment is inside where ``t_in >= t_out``.
    edge_in, edge_out : ndarray of int, shape (m,)
        Edge crossed at ``t_in`` / ``t_out`` (``-1`` where the end is inside).
    """
    n, c = edge_halfplanes(polygon)
    a = np.asarray(a, dtype=float).reshape(-1, 2)
    b = np.asarray(b, dtype=float).reshape(-1, 2)
    alpha = a @ n.T - c  # (m, k) distance of a to each edge line
    beta = (b - a) @ n.T  # rate of change along the segment
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -alpha / beta
    entering = np.where(beta > 0, t, -np.inf)
    leaving = np.where(beta < 0, t, np.inf)
    edge_in = np.argmax(entering, axis=1)
    edge_out = np.argmin(leaving, axis=1)
    rows = np.arange(len(a))
    t_in = np.maximum(entering[rows, edge_in], 0.0)
    t_out = np.minimum(leaving[rows, edge_out], 1.0)
    parallel_out = ((beta == 0) & (alpha < 0)).any(axis=1)
    t_out = np.where(parallel_out, -np.inf, t_out)
    edge_in = np.where(entering[rows, edge_in] > 0, edge_in, -1)
    edge_out = np.where(leaving[rows, edge_out] < 1, edge_out, -1)
    return t_in, t_out, edge_in, edge_out


def boundary_position(
    points: ArrayLike, edges: ArrayLike, polygon: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Project points onto given polygon edges; their arc-length coordinate.

    Parameters
    ----------
    points : array_like, shape (m, 2)
        Points near the boundary [µm].
    edges : array_like of int, shape (m,)
        Edge of each point (edge ``e`` joins vertex e to e+1).
    polygon : array_like, shape (k, 2)
        The polygon [µm].

    Returns
    -------
    projected : ndarray, shape (m, 2)
        The points moved onto their edge segment [µm].
    arc : ndarray, shape (m,)
        Boundary arc length from vertex 0, in the polygon's vertex order [µm].
    """
    p = np.asarray(polygon, dtype=float)
    e = np.asarray(edges, dtype=np.int64)
    x = np.asarray(points, dtype=float).reshape(-1, 2)
    start = p[e]
    vec = np.roll(p, -1, axis=0)[e] - start
    elen = np.hypot(vec[:, 0], vec[:, 1])
    u = np.clip(np.einsum("ij,ij->i", x - start, vec) / elen**2, 0.0, 1.0)
    all_len = np.hypot(*(np.roll(p, -1, axis=0) - p).T)
    cum = np.concatenate([[0.0], np.cumsum(all_len)[:-1]])
    return start + u[:, None] * vec, cum[e] + u * elen


def point_segment_distance(points: ArrayLike, a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Distances from points to segments, broadcast [µm].

    *points* has shape ``(..., 2)``, *a* and *b* broadcast against it.
    """
    x = np.asarray(points, dtype=float)
    a = np.asarray(a, dtype=float)
    d = np.asarray(b, dtype=float) - a
    w = x - a
    t = np.clip((w * d).sum(-1) / (d * d).sum(-1), 0.0, 1.0)
    r = w - t[..., None] * d
    return np.hypot(r[..., 0], r[..., 1])


# --------------------------------------------------------------------------
# ellipses
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Ellipse:
    """A filled ellipse.

    Attributes
    ----------
    centre : tuple of float
        Centre (x, y) [µm].
    semi_major, semi_minor : float
        Semi-axes [µm], ``semi_major >= semi_minor > 0``.
    angle_deg : float
        Angle of the major axis from +x, counter-clockwise [degrees].
    """

    centre: tuple[float, float]
    semi_major: float
    semi_minor: float
    angle_deg: float

    @property
    def axes(self) -> NDArray[np.float64]:
        """Unit vectors of the major and minor axes, rows of a (2, 2) array."""
        t = math.radians(self.angle_deg)
        return np.array([[math.cos(t), math.sin(t)], [-math.sin(t), math.cos(t)]])

    def _local(self, points: ArrayLike) -> NDArray[np.float64]:
        """Points in the ellipse frame, scaled so the ellipse is the unit disc."""
        x = np.asarray(points, dtype=float) - np.asarray(self.centre)
        return (x @ self.axes.T) / np.array([self.semi_major, self.semi_minor])

    def contains(self, points: ArrayLike) -> NDArray[np.bool_]:
        """Which points lie inside or on the ellipse; shape ``points.shape[:-1]``."""
        q = self._local(points)
        return (q * q).sum(-1) <= 1.0

    def support(self, normals: ArrayLike) -> NDArray[np.float64]:
        """Support function ``max_{x in E} n·(x - centre)`` for unit normals [µm]."""
        m = np.asarray(normals, dtype=float) @ self.axes.T
        return np.hypot(self.semi_major * m[..., 0], self.semi_minor * m[..., 1])

    def gap_to_polygon(self, polygon: ArrayLike) -> float:
        """Smallest distance from the ellipse to the boundary of a convex polygon [µm].

        Positive: the ellipse is inside with that clearance. Zero or negative:
        it touches or crosses the boundary (or lies outside).
        """
        n, c = edge_halfplanes(polygon)
        return float((n @ np.asarray(self.centre) - c - self.support(-n)).min())

    def centre_region(self, polygon: ArrayLike, clearance: float) -> NDArray[np.float64]:
        """Centres for which this ellipse (same axes) fits with *clearance* [µm].

        Returns
        -------
        ndarray, shape (m, 2)
            The convex region (the polygon with each edge moved inwards by the
            ellipse's extent across it plus *clearance*); ``m < 3`` if empty.
        """
        region = np.asarray(polygon, dtype=float)
        n, c = edge_halfplanes(region)
        shift = self.support(-n) + clearance
        for e in range(len(n)):
            region = clip_convex_polygon(region, n[e], c[e] + shift[e])
            if len(region) < 3:
                break
        return region

    def boundary(self, segment_length: float) -> NDArray[np.float64]:
        """Points splitting the boundary into arcs of equal length near *segment_length*.

        Parameters
        ----------
        segment_length : float
            Target arc length between consecutive points [µm].

        Returns
        -------
        ndarray, shape (n, 2)
            Counter-clockwise points [µm], ``n = max(3, round(perimeter /
            segment_length))``, the first on the positive major axis.
        """
        t = np.linspace(0.0, 2.0 * math.pi, ELLIPSE_ARC_SAMPLES + 1)
        local = np.stack([self.semi_major * np.cos(t), self.semi_minor * np.sin(t)], axis=1)
        step = np.hypot(*np.diff(local, axis=0).T)
        arc = np.concatenate([[0.0], np.cumsum(step)])
        n = max(3, int(math.floor(arc[-1] / segment_length + 0.5)))
        tk = np.interp(np.arange(n) * arc[-1] / n, arc, t)
        local = np.stack([self.semi_major * np.cos(tk), self.semi_minor * np.sin(tk)], axis=1)
        return local @ self.axes + np.asarray(self.centre)

    def segment_intersects(self, a: ArrayLike, b: ArrayLike) -> NDArray[np.bool_]:
        """Whether segments ``a``–``b`` (shape (..., 2)) meet the filled ellipse."""
        p, q = self._local(a), self._local(b)
        d = q - p
        t = np.clip(-(p * d).sum(-1) / (d * d).sum(-1), 0.0, 1.0)
        r = p + t[..., None] * d
        return (r * r).sum(-1) <= 1.0

    def line_relation(
        self, a: ArrayLike, b: ArrayLike
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Gap between the lines through ``a``, ``b`` and the ellipse, and where.

        Parameters
        ----------
        a, b : array_like, shape (..., 2)
            Two distinct points of each line [µm].

        Returns
        -------
        gap : ndarray
            Distance from the line to the ellipse [µm]; <= 0 if the line
            meets the ellipse.
        t : ndarray
            Position of the line's point closest to the ellipse, as the
            parameter of ``a + t (b - a)``: the segment ``a``–``b`` misses the
            ellipse and is closest to it at an interior point exactly when
            ``gap > 0`` and ``0 < t < 1`` (then *gap* is the segment's
            distance too).
        """
        a = np.asarray(a, dtype=float)
        d = np.asarray(b, dtype=float) - a
        length = np.hypot(d[..., 0], d[..., 1])
        m = np.stack([-d[..., 1], d[..., 0]], axis=-1) / length[..., None]
        s = ((np.asarray(self.centre) - a) * m).sum(-1)  # signed centre-line distance
        h = self.support(m)
        # the ellipse point nearest the line: support point towards the line
        toward = -np.sign(s)[..., None] * m
        ml = toward @ self.axes.T
        ext = np.stack([self.semi_major**2 * ml[..., 0], self.semi_minor**2 * ml[..., 1]], -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            point = np.asarray(self.centre) + (ext @ self.axes) / h[..., None]
            t = ((point - a) * d).sum(-1) / length**2
        return np.abs(s) - h, t

    def to_info(self) -> dict[str, object]:
        """Plain JSON-able description: ``centre``, ``semi_axes``, ``angle_deg``."""
        return {
            "centre": [float(self.centre[0]), float(self.centre[1])],
            "semi_axes": [float(self.semi_major), float(self.semi_minor)],
            "angle_deg": float(self.angle_deg),
        }


def locate_in_triangles(
    nodes: ArrayLike, triangles: ArrayLike, points: ArrayLike, *, chunk: int = 4096
) -> NDArray[np.int64]:
    """The triangle of a mesh holding each point (-1 outside every one).

    Candidates are the triangles with the nearest centroids (8, then 64, then
    every triangle, for the few points left), tested by barycentric
    coordinates with a relative tolerance of 1e-10, so that a point on an edge
    is found in one of the two triangles. Needs no valid triangulation in any
    stronger sense (slivers, nearly coincident nodes are fine), memory
    O(points + triangles) per round.

    Parameters
    ----------
    nodes : array_like, shape (2, n) or (n, 2)
        Node coordinates (``(2, n)`` as scikit-fem's ``mesh.p`` when n != 2).
    triangles : array_like of int, shape (3, m) or (m, 3)
        Node indices of each triangle (``(3, m)`` as ``mesh.t`` when m != 3).
    points : array_like, shape (k, 2)
        Query points.
    chunk : int
        Points per vectorised batch.

    Returns
    -------
    ndarray of int, shape (k,)

    Examples
    --------
    >>> nodes = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]
    >>> tris = [[0, 1, 2], [1, 3, 2]]
    >>> locate_in_triangles(nodes, tris, [[0.2, 0.2], [0.9, 0.8], [0.4, 0.4], [2.0, 0.0]])
    array([ 0,  1,  0, -1])
    """
    from scipy.spatial import cKDTree

    p = np.asarray(nodes, dtype=float).reshape(-1, 2)
    t = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
    q = np.asarray(points, dtype=float).reshape(-1, 2)
    out = np.full(len(q), -1, dtype=np.int64)
    if not len(q) or not len(t):
        return out
    a, b, c = p[t[:, 0]], p[t[:, 1]], p[t[:, 2]]
    e1, e2 = b - a, c - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    tree = cKDTree((a + b + c) / 3.0)

    def inside(idx: NDArray, cand: NDArray) -> NDArray:
        # barycentric (λ1, λ2) of q[idx] in each candidate triangle, (len(idx), k)
        d = q[idx, None, :] - a[cand]
        l1 = (d[..., 0] * e2[cand, 1] - d[..., 1] * e2[cand, 0]) / det[cand]
        l2 = (e1[cand, 0] * d[..., 1] - e1[cand, 1] * d[..., 0]) / det[cand]
        tol = 1e-10  # barycentric coordinates are dimensionless
        return (l1 >= -tol) & (l2 >= -tol) & (l1 + l2 <= 1.0 + tol) & (det[cand] != 0)

    todo = np.arange(len(q))
    for k in (8, 64):
        k = min(k, len(t))
        for s in range(0, len(todo), chunk):
            idx = todo[s : s + chunk]
            _, cand = tree.query(q[idx], k=k)
            cand = np.asarray(cand).reshape(len(idx), k)
            hit = inside(idx, cand)
            got = hit.any(axis=1)
            out[idx[got]] = cand[got, np.argmax(hit[got], axis=1)]
        todo = todo[out[todo] < 0]
        if not len(todo) or k == len(t):
            return out
    every = np.arange(len(t))
    step = max(1, chunk * 64 // len(t))
    for s in range(0, len(todo), step):  # the few left: every triangle
        idx = todo[s : s + step]
        hit = inside(idx, np.broadcast_to(every, (len(idx), len(t))))
        got = hit.any(axis=1)
        out[idx[got]] = np.argmax(hit[got], axis=1)
    return out
