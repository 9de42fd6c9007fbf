"""The cortex: a Voronoi network in the membrane polygon (SPEC §1, steps 4 and 5).

Poisson-disc seeds (:func:`cellase.build.sampling.poisson_disc`) over the
polygon's bounding box plus :data:`CORTEX_MARGIN_RADII` radii, their Voronoi
diagram clipped to the polygon (:func:`voronoi_cortex`); each crossing of a
Voronoi edge with the membrane is a membrane connection point. Then short
fibres are contracted, dangling cortex nodes and unconnected fragments
pruned, and the nodes renumbered (:func:`contract_and_prune`); the rules are
in :mod:`cellase.build.cell`. :func:`build_cortex` does both. Lengths in µm.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import Voronoi

from ..errors import GeometryError
from .geometry import boundary_position, clip_segments, points_in_convex_polygon
from .sampling import poisson_disc

__all__ = [
    "CORTEX_MARGIN_RADII",
    "DEGENERATE_BOND_LENGTH",
    "Cortex",
    "build_cortex",
    "contract_and_prune",
    "voronoi_cortex",
]

#: Margin of the Poisson-disc seed box around the polygon's bounding box, in
#: Poisson radii: enough that every Voronoi edge near the polygon is finite.
CORTEX_MARGIN_RADII = 4.0

#: Bonds shorter than this are contracted even when ``min_fibre_length`` is 0
#: (coincident Voronoi vertices; never seen in practice) [µm].
DEGENERATE_BOND_LENGTH = 1e-6


@dataclass
class Cortex:
    """The cortex and membrane nodes of one cell (the output of :func:`build_cortex`).

    Attributes
    ----------
    positions : ndarray, shape (n, 2)
        Cortex nodes first, then the membrane ring in boundary order [µm].
    n_cortex : int
        Number of cortex (non-membrane) nodes.
    ring : ndarray of int64
        Membrane node indices in boundary order (CCW, from polygon vertex 0).
    corners : ndarray of int64
        Node index of each polygon vertex.
    bonds : ndarray of int64, shape (m, 2)
        Cortex-class bonds.
    """

    positions: NDArray[np.float64]  # cortex nodes, then membrane ring in order
    n_cortex: int
    ring: NDArray[np.int64]  # membrane node indices in boundary order
    corners: NDArray[np.int64]  # node index of each polygon vertex
    bonds: NDArray[np.int64]  # (m, 2) cortex-class bonds


def voronoi_cortex(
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


def contract_and_prune(
    positions: NDArray[np.float64],
    is_membrane: NDArray[np.bool_],
    is_corner: NDArray[np.bool_],
    arc: NDArray[np.float64],
    bonds: NDArray[np.int64],
    min_length: float,
) -> Cortex:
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
    return Cortex(pos_arr, n_cortex, ring_nodes, corners, pairs)


def build_cortex(
    polygon: NDArray[np.float64], radius: float, min_length: float, rng: np.random.Generator
) -> Cortex:
    """The cortex of a convex polygon: :func:`voronoi_cortex`, then :func:`contract_and_prune`.

    Parameters
    ----------
    polygon : ndarray, shape (k, 2)
        CCW convex membrane polygon [µm].
    radius : float
        Poisson-disc radius of the seeds [µm] (``cortex.poisson_radius``).
    min_length : float
        Fibres shorter than this are contracted [µm] (``cortex.min_fibre_length``).
    rng : numpy.random.Generator

    Returns
    -------
    Cortex

    Examples
    --------
    >>> import numpy as np
    >>> square = np.array([[0.0, 0.0], [40.0, 0.0], [40.0, 40.0], [0.0, 40.0]])
    >>> cx = build_cortex(square, 2.0, 0.5, np.random.default_rng(0))
    >>> cx.positions.shape[1], len(cx.corners), cx.n_cortex > 0
    (2, 4, True)
    """
    raw = voronoi_cortex(polygon, radius, rng)
    return contract_and_prune(*raw, min_length=min_length)
