"""The single endothelial-cell network (SPEC §1).

:func:`endothelial_cell` builds one cell as an :class:`ase.Atoms`;
:func:`cell_network` is the per-polygon core (arrays only) that monolayer
builders reuse. All lengths are in µm, areas in µm².

Construction, in the order the random numbers are drawn:

1. **Membrane polygon** (``membrane.polygon``): explicit vertices (validated:
   simple, strictly convex, either orientation, stored CCW), or ``"random"``:
   ``n_vertices`` uniform points in a ``polygon_box`` square, accepted when all
   are convex-hull vertices and the hull area is at least ``min_cell_area``
   (and, for :func:`endothelial_cell`, when the nucleus fits; otherwise
   redrawn).
2. **Frame**: :func:`endothelial_cell` translates everything so that the
   polygon's area centroid is the origin (the centre of the equibiaxial
   stretch of SPEC §4). An explicit ``nucleus.centre`` is given in the input
   frame of the polygon, before this translation.
3. **Nucleus**: an ellipse with semi-axes uniform in ``semi_major_range`` and
   ``semi_minor_range`` (the larger is the major one), angle uniform in [0°,
   180°) or ``angle_deg``, centre uniform over all positions that keep the
   whole ellipse at least ``nucleus_clearance`` from the membrane (this region
   is computed exactly, so the draw is the rejection-sampling distribution
   without rejections). Its boundary is split into equal arcs of about
   ``nuclear_segment_length`` (nuclear-membrane ring), and
   ``n_nuclear_actin`` chords join random distinct, non-adjacent pairs.
4. **Cortex**: Poisson-disc seeds (radius ``poisson_radius``) over the
   polygon's bounding box plus :data:`CORTEX_MARGIN_RADII` radii, their
   Voronoi diagram clipped to the polygon; each crossing of a Voronoi edge
   with the membrane is a membrane connection point. Membrane nodes (polygon
   vertices and connection points) are joined along the boundary by membrane
   bonds. The cortex also covers the floor under the nucleus; it is not
   bonded to the nucleus.
5. **Short fibres** (shorter than ``min_fibre_length``; 0 keeps the raw
   Voronoi network) are contracted, shortest first: cortex–cortex to the
   midpoint, cortex–membrane onto the membrane node, membrane–membrane to
   the midpoint on the boundary, a polygon vertex absorbing its neighbour
   (vertices never move; an edge between two vertices is kept). Self-loops
   and duplicates disappear; a cortex bond that duplicates a membrane bond is
   dropped. Then cortex nodes of degree < 2 are removed (repeatedly),
   membrane connection points left without a cortex bond are removed from the
   ring, and cortex fragments not connected to the membrane are dropped (they
   carry no FA yet).
6. **Focal adhesions**: a count uniform in ``n_fa_range`` (SPEC: 200–300;
   the reference's ≈ 0.04 FA/µm² is then a consequence, not an input — the
   random hexagons here have a median area of ≈ 3,700 µm², so a density rule
   would pin almost every cell at the lower bound), chosen among cortex
   (non-membrane) nodes without replacement, weight ``fa_nucleus_weight``
   under the nucleus and 1 elsewhere.
7. **Ventral SFs**: a count uniform in ``n_ventral_range``; random distinct FA
   pairs at least ``ventral_min_length`` apart, one straight bond each.
8. **Perinuclear SFs**: a count uniform in ``n_perinuclear_range``; random
   distinct FA pairs (not already joined by a ventral SF) at least
   ``perinuclear_min_length`` apart whose segment misses the nucleus, passes
   within ``perinuclear_max_gap`` of it and is closest to it at an interior
   point; each is relayed through the nuclear-membrane node nearest the
   segment (two bonds with one ``fibre_id``). Two such SFs from one FA
   relayed by the same node have coinciding FA–node bonds (kept: two fibres).

Every bond's ``r0`` is its built length (the network is stress-free at
``a = 1``); activation and stiffness come from ``params.fibre(class)``.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Mapping
from dataclasses import dataclass
from os import PathLike
from typing import Any, TypeAlias

import numpy as np
from ase import Atoms
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Voronoi

from ..errors import GeometryError
from ..materials import FIBRE_CLASSES, Parameters, fibre_code, load_params, node_kind_code
from ..topology import set_bonds
from .geometry import (
    Ellipse,
    boundary_position,
    clip_segments,
    convex_hull,
    point_segment_distance,
    points_in_convex_polygon,
    polygon_area,
    polygon_centroid,
    sample_in_convex_polygon,
    validate_convex_polygon,
)
from .sampling import poisson_disc

__all__ = [
    "CellNetwork",
    "cell_network",
    "endothelial_cell",
    "network_to_atoms",
    "place_nucleus",
    "random_polygon",
    "set_class_bonds",
]

#: Random polygons drawn before giving up (a random hexagon is in convex
#: position with probability ~0.12 and must also be large enough).
MAX_POLYGON_ATTEMPTS = 10_000

#: Draws of random nucleus axes/angle tried before a polygon is declared too
#: small for the nucleus.
MAX_NUCLEUS_ATTEMPTS = 50

#: Margin of the Poisson-disc seed box around the polygon's bounding box, in
#: Poisson radii: enough that every Voronoi edge near the polygon is finite.
CORTEX_MARGIN_RADII = 4.0

#: Bonds shorter than this are contracted even when ``min_fibre_length`` is 0
#: (coincident Voronoi vertices; never seen in practice) [µm].
DEGENERATE_BOND_LENGTH = 1e-6

#: Anything :func:`cellase.materials.load_params` accepts.
ParamsLike: TypeAlias = Parameters | Mapping[str, Any] | str | PathLike | None

_CORTEX = node_kind_code("cortex")
_MEMBRANE = node_kind_code("membrane")
_NUCLEAR = node_kind_code("nuclear_membrane")


# --------------------------------------------------------------------------
# result container
# --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class CellNetwork:
    """A cell network as plain arrays (the output of :func:`cell_network`).

    Attributes
    ----------
    positions : ndarray, shape (n, 2)
        Node positions [µm]: cortex nodes first, then membrane nodes in
        boundary order (CCW from polygon vertex 0), then nuclear-membrane
        nodes (CCW).
    node_kind : ndarray of int8, shape (n,)
        Codes of :data:`cellase.materials.NODE_KINDS`.
    fa : ndarray of bool, shape (n,)
        Focal-adhesion flag.
    bond_i, bond_j : ndarray of int64, shape (m,)
        Node indices of the bond ends.
    fibre_class : ndarray of int8, shape (m,)
        Codes of :data:`cellase.materials.FIBRE_CLASSES`.
    fibre_id : ndarray of int64, shape (m,)
        Fibre of each bond (the two bonds of a perinuclear SF share one).
    r0 : ndarray, shape (m,)
        Generated bond lengths [µm].
    polygon : ndarray, shape (k, 2)
        Membrane polygon, CCW [µm].
    nucleus : Ellipse
        The nucleus.
    membrane_ring : ndarray of int64
        Membrane node indices in boundary order (CCW, from polygon vertex 0).
    corner_nodes : ndarray of int64, shape (k,)
        Node index of each polygon vertex.
    """

    positions: NDArray[np.float64]
    node_kind: NDArray[np.int8]
    fa: NDArray[np.bool_]
    bond_i: NDArray[np.int64]
    bond_j: NDArray[np.int64]
    fibre_class: NDArray[np.int8]
    fibre_id: NDArray[np.int64]
    r0: NDArray[np.float64]
    polygon: NDArray[np.float64]
    nucleus: Ellipse
    membrane_ring: NDArray[np.int64]
    corner_nodes: NDArray[np.int64]

    def __repr__(self) -> str:
        counts = np.bincount(self.fibre_class, minlength=len(FIBRE_CLASSES))
        body = ", ".join(f"{c}={n}" for c, n in zip(FIBRE_CLASSES, counts, strict=True) if n)
        return (
            f"CellNetwork({len(self.positions)} nodes, {int(self.fa.sum())} FAs, "
            f"{len(self.r0)} bonds: {body})"
        )


# --------------------------------------------------------------------------
# membrane polygon and nucleus
# --------------------------------------------------------------------------


def _draw_polygon(params: Parameters, rng: np.random.Generator) -> NDArray[np.float64] | None:
    """One random polygon draw, or None if it is rejected."""
    n = params["membrane.n_vertices"]
    pts = rng.random((n, 2)) * params["membrane.polygon_box"]
    hull = convex_hull(pts)
    if len(hull) != n:
        return None
    poly = pts[hull]
    if polygon_area(poly) < params["membrane.min_cell_area"]:
        return None
    return poly


def random_polygon(params: Parameters, rng: np.random.Generator) -> NDArray[np.float64]:
    """Random convex membrane polygon (SPEC §1) [µm].

    ``n_vertices`` points uniform in ``[0, polygon_box]²``, redrawn until all
    are vertices of their convex hull and the hull has area at least
    ``min_cell_area``.

    Parameters
    ----------
    params : Parameters
        Uses ``membrane.n_vertices``, ``membrane.polygon_box``,
        ``membrane.min_cell_area``.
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
        poly = _draw_polygon(params, rng)
        if poly is not None:
            return poly
    raise _polygon_failure(params)


def _polygon_failure(params: Parameters) -> GeometryError:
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


def _nuclear_chords(n: int, count: int, rng: np.random.Generator) -> NDArray[np.int64]:
    """*count* random distinct pairs of non-adjacent ring nodes 0..n-1."""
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


# --------------------------------------------------------------------------
# cortex
# --------------------------------------------------------------------------


@dataclass
class _Cortex:
    positions: NDArray[np.float64]  # cortex nodes, then membrane ring in order
    n_cortex: int
    ring: NDArray[np.int64]  # membrane node indices in boundary order
    corners: NDArray[np.int64]  # node index of each polygon vertex
    bonds: NDArray[np.int64]  # (m, 2) cortex-class bonds


def _voronoi_cortex(
    polygon: NDArray[np.float64], radius: float, rng: np.random.Generator
) -> tuple[NDArray, NDArray, NDArray, NDArray, NDArray]:
    """Raw clipped Voronoi network.

    Returns positions, is_membrane, is_corner, arc coordinate (membrane nodes)
    and the (m, 2) cortex-class bonds. Corners are nodes 0..k-1.
    """
    k = len(polygon)
    margin = CORTEX_MARGIN_RADII * radius
    lo = polygon.min(axis=0) - margin
    hi = polygon.max(axis=0) + margin
    seeds = poisson_disc((lo[0], lo[1], hi[0], hi[1]), radius, rng)
    vor = Voronoi(seeds)
    verts = vor.vertices
    ridges = np.asarray(vor.ridge_vertices, dtype=np.int64).reshape(-1, 2)
    inside = points_in_convex_polygon(verts, polygon)
    finite = (ridges >= 0).all(axis=1)
    if inside[ridges[~finite].max(axis=1)].any():  # pragma: no cover - margin guards it
        raise GeometryError("an unbounded Voronoi edge reaches into the cell; widen the margin")
    ridges = ridges[finite]
    ia, ib = inside[ridges[:, 0]], inside[ridges[:, 1]]
    # orient one-end-inside ridges so that the inside end comes first
    flip = ~ia & ib
    ridges[flip] = ridges[flip][:, ::-1]
    ia, ib = ia | flip, ib & ~flip
    both = ia & ib
    part = ~both
    a, b = verts[ridges[part, 0]], verts[ridges[part, 1]]
    t_in, t_out, e_in, e_out = clip_segments(a, b, polygon)
    one = ia[part]  # inside-to-outside: one crossing at t_out
    two = ~one & (t_in < t_out)  # outside-outside through the polygon: two crossings
    # node numbering: corners 0..k-1, membrane points, then cortex vertices
    vmap = np.full(len(verts), -1, dtype=np.int64)
    used = np.zeros(len(verts), dtype=bool)
    used[ridges[both].ravel()] = True
    used[ridges[part][one, 0]] = True
    cortex_vertices = np.flatnonzero(used)
    # membrane points: crossings at t_out of `one`, and (t_in, t_out) of `two`
    ao, bo = a[one], b[one]
    p_one = ao + t_out[one, None] * (bo - ao)
    at, bt = a[two], b[two]
    p_two_in = at + t_in[two, None] * (bt - at)
    p_two_out = at + t_out[two, None] * (bt - at)
    cross_pts = np.concatenate([p_one, p_two_in, p_two_out])
    cross_edges = np.concatenate([e_out[one], e_in[two], e_out[two]])
    cross_pts, cross_arc = boundary_position(cross_pts, cross_edges, polygon)
    corner_pts, corner_arc = boundary_position(polygon, np.arange(k), polygon)
    n_cross = len(cross_pts)
    n_mem = k + n_cross
    vmap[cortex_vertices] = n_mem + np.arange(len(cortex_vertices))
    positions = np.concatenate([corner_pts, cross_pts, verts[cortex_vertices]])
    arc = np.concatenate([corner_arc, cross_arc, np.full(len(cortex_vertices), np.nan)])
    is_membrane = np.zeros(len(positions), dtype=bool)
    is_membrane[:n_mem] = True
    is_corner = np.zeros(len(positions), dtype=bool)
    is_corner[:k] = True
    n1, n2 = int(one.sum()), int(two.sum())
    m_one = k + np.arange(n1)
    m_in = k + n1 + np.arange(n2)
    m_out = k + n1 + n2 + np.arange(n2)
    bonds = np.concatenate(
        [
            vmap[ridges[both]],
            np.stack([vmap[ridges[part][one, 0]], m_one], axis=1),
            np.stack([m_in, m_out], axis=1),
        ]
    )
    return positions, is_membrane, is_corner, arc, bonds


def _contract_and_prune(
    positions: NDArray[np.float64],
    is_membrane: NDArray[np.bool_],
    is_corner: NDArray[np.bool_],
    arc: NDArray[np.float64],
    bonds: NDArray[np.int64],
    min_length: float,
) -> _Cortex:
    """Contract short bonds, prune dangling ends and fragments; renumber."""
    n = len(positions)
    pos = positions.tolist()
    membrane = is_membrane.tolist()
    corner = is_corner.tolist()
    alive = [True] * n
    adj: list[set[int]] = [set() for _ in range(n)]
    for u, v in bonds.tolist():
        adj[u].add(v)
        adj[v].add(u)
    # membrane ring as a doubly linked list in boundary order (corners first on ties)
    mem = np.flatnonzero(is_membrane)
    order = mem[np.lexsort((~is_corner[mem], arc[mem]))].tolist()
    nxt = [-1] * n
    prv = [-1] * n
    for x, y in zip(order, order[1:] + order[:1], strict=True):
        nxt[x] = y
        prv[y] = x

    def length(u: int, v: int) -> float:
        return math.hypot(pos[v][0] - pos[u][0], pos[v][1] - pos[u][1])

    threshold = max(min_length, DEGENERATE_BOND_LENGTH)
    heap: list[tuple[float, int, int, int]] = []
    for u, v in bonds.tolist():
        d = length(u, v)
        if d < threshold:
            heap.append((d, 0, u, v))
    for u in order:
        d = length(u, nxt[u])
        if d < threshold:
            heap.append((d, 1, u, nxt[u]))
    heapq.heapify(heap)

    def ring_run(u: int, v: int) -> list[int]:
        """Membrane nodes from u to v along the shorter way round (in ring order)."""
        fwd, bwd = [u], [u]
        while True:
            fwd.append(nxt[fwd[-1]])
            if fwd[-1] == v:
                return fwd
            bwd.append(prv[bwd[-1]])
            if bwd[-1] == v:
                return bwd[::-1]

    def merge(members: list[int], survivor: int, new_pos: list[float]) -> None:
        group = set(members)
        for x in members:
            if x == survivor:
                continue
            for y in adj[x]:
                adj[y].discard(x)
                if y not in group:
                    adj[y].add(survivor)
                    adj[survivor].add(y)
            adj[x] = set()
            alive[x] = False
        adj[survivor] -= group
        pos[survivor] = new_pos
        ring = [x for x in members if membrane[x]]
        if len(ring) > 1:  # members are a contiguous run of the ring, in order
            p, q = prv[ring[0]], nxt[ring[-1]]
            nxt[p], prv[survivor] = survivor, p
            nxt[survivor], prv[q] = q, survivor

    while heap:
        d, tag, u, v = heapq.heappop(heap)
        if not (alive[u] and alive[v]):
            continue
        if (tag == 0 and v not in adj[u]) or (tag == 1 and nxt[u] != v):
            continue
        if length(u, v) != d:
            continue  # stale: the moved bond was pushed again
        if membrane[u] and membrane[v]:
            run = [u, v] if tag == 1 else ring_run(u, v)
            corners = [x for x in run if corner[x]]
            if len(corners) > 1:
                continue  # polygon vertices never move
            if corners:
                survivor, new_pos = corners[0], pos[corners[0]]
            else:
                survivor = u
                new_pos = [0.5 * (pos[u][0] + pos[v][0]), 0.5 * (pos[u][1] + pos[v][1])]
            merge(run, survivor, new_pos)
        elif membrane[u] or membrane[v]:
            survivor = u if membrane[u] else v
            merge([u, v], survivor, pos[survivor])
        else:
            survivor = u
            merge([u, v], u, [0.5 * (pos[u][0] + pos[v][0]), 0.5 * (pos[u][1] + pos[v][1])])
        for y in adj[survivor]:
            dy = length(survivor, y)
            if dy < threshold:
                heapq.heappush(heap, (dy, 0, survivor, y))
        if membrane[survivor]:
            for x, y in ((prv[survivor], survivor), (survivor, nxt[survivor])):
                dy = length(x, y)
                if dy < threshold:
                    heapq.heappush(heap, (dy, 1, x, y))

    ring_start = 0  # polygon vertex 0 never dies
    ring = [ring_start]
    while nxt[ring[-1]] != ring_start:
        ring.append(nxt[ring[-1]])
    # a cortex bond parallel to a membrane bond is a duplicate: keep the membrane one
    for x in ring:
        adj[x].discard(nxt[x])
        adj[nxt[x]].discard(x)
    # dangling cortex nodes (degree < 2) go, repeatedly
    stack = [x for x in range(n) if alive[x] and not membrane[x] and len(adj[x]) < 2]
    while stack:
        x = stack.pop()
        if not alive[x]:
            continue
        alive[x] = False
        for y in adj[x]:
            adj[y].discard(x)
            if not membrane[y] and alive[y] and len(adj[y]) < 2:
                stack.append(y)
        adj[x] = set()
    # membrane connection points without a cortex bond leave the ring
    ring = [x for x in ring if corner[x] or adj[x]]
    for x in set(order) - set(ring):
        alive[x] = False

    cortex = [x for x in range(n) if alive[x] and not membrane[x]]
    index = np.full(n, -1, dtype=np.int64)
    index[cortex] = np.arange(len(cortex))
    index[ring] = len(cortex) + np.arange(len(ring))
    pairs = np.array(
        sorted((index[u], index[v]) for u in cortex + ring for v in adj[u] if u < v),
        dtype=np.int64,
    ).reshape(-1, 2)
    pos_arr = np.array([pos[x] for x in cortex + ring], dtype=float).reshape(-1, 2)
    m = len(pos_arr)
    # cortex fragments not connected to the membrane ring are dropped
    ring_idx = np.arange(len(cortex), m)
    ring_pairs = np.stack([ring_idx, np.roll(ring_idx, -1)], axis=1)
    allp = np.concatenate([pairs, ring_pairs])
    graph = coo_matrix((np.ones(len(allp)), (allp[:, 0], allp[:, 1])), shape=(m, m))
    _, label = connected_components(graph, directed=False)
    keep = label == label[len(cortex)]
    if not keep.all():
        new = np.cumsum(keep) - 1
        pairs = new[pairs[keep[pairs[:, 0]] & keep[pairs[:, 1]]]]
        pos_arr = pos_arr[keep]
        n_cortex = int(keep[: len(cortex)].sum())
    else:
        n_cortex = len(cortex)
    ring_nodes = np.arange(n_cortex, len(pos_arr))
    corners = ring_nodes[[i for i, x in enumerate(ring) if corner[x]]]
    return _Cortex(pos_arr, n_cortex, ring_nodes, corners, pairs)


def _cortex(
    polygon: NDArray[np.float64], radius: float, min_length: float, rng: np.random.Generator
) -> _Cortex:
    raw = _voronoi_cortex(polygon, radius, rng)
    return _contract_and_prune(*raw, min_length=min_length)


# --------------------------------------------------------------------------
# the cell network
# --------------------------------------------------------------------------


def _pick(count: int, candidates: NDArray, rng: np.random.Generator, what: str) -> NDArray:
    if count > len(candidates):
        raise GeometryError(
            f"{count} {what} requested but only {len(candidates)} eligible FA pairs exist"
        )
    return candidates[np.sort(rng.choice(len(candidates), size=count, replace=False))]


def cell_network(
    polygon: ArrayLike,
    params: ParamsLike = None,
    rng: np.random.Generator | int | None = None,
    *,
    nucleus: Ellipse | None = None,
    frame_origin: tuple[float, float] | NDArray[np.float64] = (0.0, 0.0),
) -> CellNetwork:
    """Build the network of one cell in an explicit convex polygon.

    Parameters
    ----------
    polygon : array_like, shape (k, 2)
        Membrane polygon [µm], either orientation; used in its own frame (no
        translation).
    params : Parameters, mapping, path or None
        Anything :func:`cellase.materials.load_params` accepts.
    rng : numpy.random.Generator, int or None
        Source of every random number.
    nucleus : Ellipse, optional
        A nucleus already placed (e.g. by :func:`place_nucleus`); default:
        draw one.
    frame_origin : (2,) array_like, optional
        Input-frame position of the polygon frame's origin, used to convert an
        explicit ``nucleus.centre`` [µm].

    Returns
    -------
    CellNetwork

    Raises
    ------
    GeometryError
        Invalid polygon, nucleus outside the cell, more FAs than cortex nodes,
        too few eligible FA pairs for the SFs, or no perinuclear SF to hold
        the nucleus.

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.build.cell import cell_network
    >>> square = [[0, 0], [80, 0], [80, 80], [0, 80]]
    >>> net = cell_network(square, rng=np.random.default_rng(0))
    >>> int(net.fa.sum())
    256
    """
    params = load_params(params)
    rng = np.random.default_rng(rng)
    poly = validate_convex_polygon(polygon)
    if nucleus is None:
        nucleus = place_nucleus(poly, params, rng, frame_origin)

    # nucleus: ring and chords
    nuc_pts = nucleus.boundary(params["nucleus.nuclear_segment_length"])
    n_nuc = len(nuc_pts)
    chords = _nuclear_chords(n_nuc, params["nucleus.n_nuclear_actin"], rng)

    # cortex and membrane
    cx = _cortex(poly, params["cortex.poisson_radius"], params["cortex.min_fibre_length"], rng)
    n_cm = len(cx.positions)
    pos = np.concatenate([cx.positions, nuc_pts])
    nuc0 = n_cm
    kind = np.full(len(pos), _CORTEX, dtype=np.int8)
    kind[cx.ring] = _MEMBRANE
    kind[nuc0:] = _NUCLEAR

    # focal adhesions
    lo, hi = params["focal_adhesions.n_fa_range"]
    n_fa = int(rng.integers(lo, hi + 1))
    weights = np.where(
        nucleus.contains(cx.positions[: cx.n_cortex]),
        params["focal_adhesions.fa_nucleus_weight"],
        1.0,
    )
    if n_fa > cx.n_cortex:
        raise GeometryError(
            f"more FAs than cortex nodes: n_FA = {n_fa} (drawn from n_fa_range {[lo, hi]}) "
            f"but the cortex has {cx.n_cortex} nodes"
        )
    if n_fa > np.count_nonzero(weights):
        raise GeometryError(
            f"more FAs than eligible cortex nodes: n_FA = {n_fa} but only "
            f"{np.count_nonzero(weights)} cortex nodes lie outside the nucleus "
            "(fa_nucleus_weight = 0)"
        )
    fa_nodes = np.empty(0, dtype=np.int64)
    if n_fa:
        p_fa = weights / weights.sum()
        fa_nodes = np.sort(rng.choice(cx.n_cortex, size=n_fa, replace=False, p=p_fa))
    fa = np.zeros(len(pos), dtype=bool)
    fa[fa_nodes] = True

    # candidate FA pairs
    fi, fj = np.triu_indices(n_fa, 1)
    pa, pb = pos[fa_nodes[fi]], pos[fa_nodes[fj]]
    dist = np.hypot(*(pb - pa).T)
    pair_index = np.arange(len(fi))

    # ventral SFs
    lo, hi = params["ventral_sf.n_ventral_range"]
    n_ventral = int(rng.integers(lo, hi + 1))
    ventral = _pick(
        n_ventral,
        pair_index[dist >= params["ventral_sf.ventral_min_length"]],
        rng,
        "ventral SFs",
    )

    # perinuclear SFs
    lo, hi = params["perinuclear_sf.n_perinuclear_range"]
    n_peri = int(rng.integers(lo, hi + 1))
    gap, t = nucleus.line_relation(pa, pb)
    eligible = (
        (dist >= params["perinuclear_sf.perinuclear_min_length"])
        & (gap > 0.0)
        & (gap <= params["perinuclear_sf.perinuclear_max_gap"])
        & (t > 0.0)
        & (t < 1.0)
    )
    eligible[ventral] = False
    peri = _pick(n_peri, pair_index[eligible], rng, "perinuclear SFs")
    relay_d = point_segment_distance(nuc_pts[None, :, :], pa[peri, None, :], pb[peri, None, :])
    relay = nuc0 + np.argmin(relay_d, axis=1)

    # bonds, in class blocks
    ring = cx.ring
    nuc_ring = nuc0 + np.arange(n_nuc)
    blocks = [
        ("cortex", cx.bonds[:, 0], cx.bonds[:, 1]),
        ("membrane", ring, np.roll(ring, -1)),
        ("nuclear_membrane", nuc_ring, np.roll(nuc_ring, -1)),
        ("nuclear_actin", nuc0 + chords[:, 0], nuc0 + chords[:, 1]),
        ("ventral_sf", fa_nodes[fi[ventral]], fa_nodes[fj[ventral]]),
    ]
    bi = [b[1] for b in blocks]
    bj = [b[2] for b in blocks]
    cls = [np.full(len(b[1]), fibre_code(b[0]), dtype=np.int8) for b in blocks]
    n_single = sum(len(x) for x in bi)
    fid = [np.arange(n_single)]
    # perinuclear: FA -> relay, relay -> FA, one fibre id per pair
    bi += [fa_nodes[fi[peri]], relay]
    bj += [relay, fa_nodes[fj[peri]]]
    cls += [np.full(2 * len(peri), fibre_code("perinuclear_sf"), dtype=np.int8)]
    peri_id = n_single + np.arange(len(peri))
    fid += [peri_id, peri_id]
    bond_i = np.concatenate(bi).astype(np.int64)
    bond_j = np.concatenate(bj).astype(np.int64)
    fibre_class = np.concatenate(cls)
    fibre_id = np.concatenate(fid).astype(np.int64)
    r0 = np.hypot(*(pos[bond_j] - pos[bond_i]).T)
    if not np.all(r0 > 1e-9):
        k = int(np.argmin(r0))
        raise GeometryError(  # pragma: no cover - contraction prevents it
            f"zero-length {FIBRE_CLASSES[fibre_class[k]]} bond {k} ({r0[k]:.3g} µm)"
        )

    # one connected component
    n = len(pos)
    graph = coo_matrix((np.ones(len(bond_i)), (bond_i, bond_j)), shape=(n, n))
    n_comp, label = connected_components(graph, directed=False)
    if n_comp > 1:
        if label[nuc0] != label[0]:
            raise GeometryError(
                "the nucleus is not connected to the cortex: it is held only by perinuclear "
                f"SFs and there are {len(peri)}; raise n_perinuclear_range"
            )
        raise GeometryError(  # pragma: no cover - fragments were removed
            f"the network has {n_comp} disconnected pieces"
        )

    return CellNetwork(
        positions=pos,
        node_kind=kind,
        fa=fa,
        bond_i=bond_i,
        bond_j=bond_j,
        fibre_class=fibre_class,
        fibre_id=fibre_id,
        r0=r0,
        polygon=poly,
        nucleus=nucleus,
        membrane_ring=ring,
        corner_nodes=cx.corners,
    )


def set_class_bonds(
    atoms: Atoms,
    bond_i: NDArray[np.int64],
    bond_j: NDArray[np.int64],
    fibre_class: NDArray[np.int8],
    r0: NDArray[np.float64],
    fibre_id: NDArray[np.int64],
    params: Parameters,
) -> None:
    """Attach bonds whose activation and stiffness come from their class's law.

    ``activation``, ``k_t`` and ``k_c`` of each bond are ``params.fibre(class)``
    (see :func:`cellase.topology.set_bonds` for the other columns).
    """
    table = np.full((len(FIBRE_CLASSES), 3), np.nan)
    for code in np.unique(fibre_class).tolist():
        law = params.fibre(FIBRE_CLASSES[code])
        table[code] = (law.a, law.K_t, law.K_c)
    per_bond = table[fibre_class]
    set_bonds(
        atoms,
        bond_i,
        bond_j,
        fibre_class=fibre_class,
        r0=r0,
        activation=per_bond[:, 0],
        k_t=per_bond[:, 1],
        k_c=per_bond[:, 2],
        fibre_id=fibre_id,
    )


def network_to_atoms(net: CellNetwork, params: ParamsLike = None, cell_id: int = 0) -> Atoms:
    """Turn a :class:`CellNetwork` into an :class:`ase.Atoms` with its bonds.

    Parameters
    ----------
    net : CellNetwork
    params : Parameters, mapping, path or None
        Supplies activation, ``K_t``, ``K_c`` per fibre class and the energy
        convention.
    cell_id : int, optional
        Value of the ``cell_id`` array.

    Returns
    -------
    ase.Atoms
        Positions in the z = 0 plane [µm]; arrays ``node_id``, ``node_kind``,
        ``fa``, ``cell_id``, ``reference``; bonds in
        ``info["cellase_topology"]``; ``info["cellase_convention"]``,
        ``info["cellase_nucleus"]`` and ``info["cellase_membrane"]`` (polygon
        vertices) as plain Python values.
    """
    params = load_params(params)
    n = len(net.positions)
    pos3 = np.zeros((n, 3))
    pos3[:, :2] = net.positions
    atoms = Atoms(positions=pos3)
    atoms.new_array("node_kind", net.node_kind.astype(np.int8))
    atoms.new_array("fa", net.fa.astype(bool))
    atoms.new_array("cell_id", np.full(n, cell_id, dtype=np.int32))
    atoms.new_array("reference", pos3.copy())
    set_class_bonds(atoms, net.bond_i, net.bond_j, net.fibre_class, net.r0, net.fibre_id, params)
    atoms.info["cellase_convention"] = params.convention
    atoms.info["cellase_nucleus"] = net.nucleus.to_info()
    atoms.info["cellase_membrane"] = net.polygon.tolist()
    return atoms


def endothelial_cell(
    params: ParamsLike = None, seed: int | np.random.Generator | None = None
) -> Atoms:
    """Random network model of one endothelial cell (SPEC §1).

    Parameters
    ----------
    params : Parameters, mapping, path or None
        Anything :func:`cellase.materials.load_params` accepts (default: the
        shipped HUVEC input). See the module docstring for how each key is
        used.
    seed : int, numpy.random.Generator or None
        Every random number comes from ``numpy.random.default_rng(seed)``: the
        same seed gives a bit-identical network.

    Returns
    -------
    ase.Atoms
        One node per atom, in the z = 0 plane [µm], in the cell's frame: the
        membrane polygon's area centroid is the origin (the centre of the
        equibiaxial stretch). An explicit ``nucleus.centre`` is read in the
        polygon's input frame (before this translation); a random polygon's
        input frame is the ``[0, polygon_box]²`` box. See
        :func:`network_to_atoms` for the arrays and info entries.

    Raises
    ------
    GeometryError
        Invalid explicit polygon, nucleus outside the cell, more FAs than
        cortex nodes, not enough eligible FA pairs.
    ParameterError, UnknownParameterError
        Invalid parameter values or keys (from :func:`cellase.materials.load_params`).

    Examples
    --------
    >>> from cellase.build import endothelial_cell
    >>> atoms = endothelial_cell(seed=1)
    >>> atoms.info["cellase_convention"]
    'force-strain'
    >>> 200 <= int(atoms.arrays["fa"].sum()) <= 300
    True
    """
    params = load_params(params)
    rng = np.random.default_rng(seed)
    spec = params["membrane.polygon"]
    if spec == "random":
        for _ in range(MAX_POLYGON_ATTEMPTS):
            raw = _draw_polygon(params, rng)
            if raw is None:
                continue
            origin = polygon_centroid(raw)
            poly = raw - origin
            try:
                nucleus = place_nucleus(poly, params, rng, origin)
            except GeometryError:
                if params["nucleus.centre"] != "random":
                    raise
                continue  # the nucleus does not fit: draw another polygon
            break
        else:
            raise _polygon_failure(params)
    else:
        raw = validate_convex_polygon(spec)
        origin = polygon_centroid(raw)
        poly = raw - origin
        nucleus = place_nucleus(poly, params, rng, origin)
    net = cell_network(poly, params, rng, nucleus=nucleus, frame_origin=origin)
    return network_to_atoms(net, params)
