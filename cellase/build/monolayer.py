"""Endothelial monolayer networks (SPEC §2).

:func:`monolayer` builds ``n_cells`` complete cell networks (SPEC §1) on a
Voronoi tessellation of a square domain and joins neighbouring cells by
junction bonds. All lengths are in µm, areas in µm².

Construction, in the order the random numbers are drawn (the root seed is
split by :class:`numpy.random.SeedSequence` into one stream for the
tessellation and one per cell, so a cell's network depends only on its
polygon and its own stream):

1. **Seeds**: ``n_cells`` points uniform in the square domain of area
   ``monolayer.area``, centred on the origin (the centre of the equibiaxial
   stretch of SPEC §4).
2. **Lloyd steps** (``monolayer.lloyd_iterations``): each seed moves to the
   area centroid of its cell. Plain random seeds give a Poisson–Voronoi
   tessellation whose smallest cells (≈ 5 % of the mean area at 203 cells)
   cannot hold a nucleus and 200 FAs; five steps raise the smallest cell to
   ≈ 35 % of the mean while keeping the cells irregular.
3. **Tessellation** (the domain-boundary rule): the Voronoi diagram of the
   seeds together with their mirror images in the four domain sides. The
   cells of the seeds are then exactly the Voronoi cells clipped to the
   domain; a boundary cell's edges on the domain boundary have no neighbour.
4. **Shrink**: every polygon vertex moves a distance ``monolayer.delta``
   straight towards the polygon's area centroid (SPEC §2), so neighbouring
   cells are disjoint, about ``2 δ`` apart.
5. **Cells**: in each shrunk polygon a full cell network —
   :func:`cellase.build.cell.place_nucleus` then
   :func:`cellase.build.cell.cell_network` with the same parameters as a
   single cell (the ``membrane.polygon*`` keys are not used).
6. **Junctions** (the pairing rule): for every edge shared by two cells, the
   membrane connection points of each cell on its copy of that edge (the
   membrane nodes between the edge's two corners; corners, which several
   cells share, are left out) are joined to the nearest connection point of
   the other cell on the facing edge, from both sides; a pair found from
   both sides is one bond. Every connection point on a shared edge thus has
   at least one junction, to a point directly across the gap. An edge too
   short to carry a connection point on both sides carries none.

The result is one :class:`ase.Atoms`: the cells' nodes one cell after the
other (``arrays["cell_id"]``), the bonds of every cell plus the
``junction`` bonds, and ``arrays["domain_edge"]`` marking the membrane nodes
on the domain boundary (held by ``relax(..., fixed_edge=True)``).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np
from ase import Atoms
from numpy.typing import NDArray
from scipy.spatial import Voronoi, cKDTree

from ..checks import check_seed
from ..errors import GeometryError, ParameterError
from ..materials import fibre_code, load_params, warn_unused
from .cell import CellNetwork, ParamsLike, cell_network, place_nucleus, set_class_bonds
from .geometry import polygon_area, polygon_centroid, validate_convex_polygon

__all__ = ["Tessellation", "junction_pairs", "monolayer", "shrink_polygon", "tessellate"]

_JUNCTION = fibre_code("junction")

#: Vertices of one cell closer than this are merged (coinciding Voronoi
#: vertices of nearly cocircular seeds) [µm].
VERTEX_MERGE_TOL = 1e-7


@dataclass(frozen=True, eq=False)
class Tessellation:
    """A Voronoi tessellation of a square domain, clipped to it.

    Attributes
    ----------
    seeds : ndarray, shape (n, 2)
        Generator points after the Lloyd steps [µm].
    polygons : list of ndarray, shape (k_c, 2)
        Cell polygons, CCW [µm].
    neighbours : list of ndarray of int64, shape (k_c,)
        ``neighbours[c][e]`` is the cell across edge ``e`` (vertex e to e+1)
        of cell ``c``, or -1 on the domain boundary.
    side : float
        Side of the square domain ``[-side/2, side/2]²`` [µm].
    """

    seeds: NDArray[np.float64]
    polygons: list[NDArray[np.float64]]
    neighbours: list[NDArray[np.int64]]
    side: float

    @property
    def areas(self) -> NDArray[np.float64]:
        """Cell areas [µm²]."""
        return np.array([polygon_area(p) for p in self.polygons])


def _mirrored(points: NDArray[np.float64], side: float) -> NDArray[np.float64]:
    h = side / 2.0
    x, y = points[:, 0], points[:, 1]
    return np.concatenate(
        [
            points,
            np.stack([-2 * h - x, y], 1),
            np.stack([2 * h - x, y], 1),
            np.stack([x, -2 * h - y], 1),
            np.stack([x, 2 * h - y], 1),
        ]
    )


def _clipped_voronoi(seeds: NDArray[np.float64], side: float) -> Tessellation:
    n = len(seeds)
    vor = Voronoi(_mirrored(seeds, side))
    h = side / 2.0
    verts = np.clip(vor.vertices, -h, h)
    across: dict[tuple[int, int], int] = {}
    for (p, q), (va, vb) in zip(vor.ridge_points, vor.ridge_vertices, strict=True):
        if va < 0 or vb < 0:
            continue
        key = (min(va, vb), max(va, vb))
        if p < n:
            across[(p, *key)] = int(q) if q < n else -1
        if q < n:
            across[(q, *key)] = int(p) if p < n else -1
    polygons, neighbours = [], []
    for c in range(n):
        region = np.asarray(vor.regions[vor.point_region[c]], dtype=np.int64)
        if (region < 0).any():  # pragma: no cover - mirror images bound every cell
            raise GeometryError(f"Voronoi cell {c} is unbounded")
        v = verts[region]
        order = np.argsort(np.arctan2(*(v - v.mean(axis=0)).T[::-1]))
        region, v = region[order], v[order]
        ends = zip(region.tolist(), np.roll(region, -1).tolist(), strict=True)
        nb = np.array([across[(c, min(a, b), max(a, b))] for a, b in ends], dtype=np.int64)
        # drop coinciding vertices (the zero-length edge between them)
        keep = np.hypot(*(np.roll(v, -1, axis=0) - v).T) > VERTEX_MERGE_TOL
        polygons.append(v[keep])
        neighbours.append(nb[keep])
    return Tessellation(seeds=seeds, polygons=polygons, neighbours=neighbours, side=side)


def tessellate(
    n_cells: int, side: float, rng: np.random.Generator, lloyd_iterations: int = 0
) -> Tessellation:
    """Random Voronoi tessellation of the square ``[-side/2, side/2]²``.

    Parameters
    ----------
    n_cells : int
        Number of cells (seeds), ≥ 1.
    side : float
        Domain side [µm].
    rng : numpy.random.Generator (or a seed: int >= 0, SeedSequence)
        Draws the seeds (``2 n_cells`` numbers).
    lloyd_iterations : int
        Lloyd steps (seed → centroid of its clipped cell) before the final
        tessellation.

    Returns
    -------
    Tessellation

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.build.monolayer import tessellate
    >>> t = tessellate(20, 300.0, np.random.default_rng(0), lloyd_iterations=2)
    >>> len(t.polygons), round(float(t.areas.sum()), 6)
    (20, 90000.0)
    """
    rng = np.random.default_rng(check_seed(rng, "rng"))
    seeds = (rng.random((n_cells, 2)) - 0.5) * side
    if n_cells == 1:
        h = side / 2.0
        square = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
        return Tessellation(seeds, [square], [np.full(4, -1, dtype=np.int64)], side)
    for _ in range(lloyd_iterations):
        t = _clipped_voronoi(seeds, side)
        seeds = np.array([polygon_centroid(p) for p in t.polygons])
    return _clipped_voronoi(seeds, side)


def shrink_polygon(polygon: NDArray[np.float64], delta: float) -> NDArray[np.float64]:
    """Move every vertex a distance *delta* straight towards the area centroid.

    Raises
    ------
    GeometryError
        If a vertex is not farther than *delta* from the centroid (the cell is
        too small for this δ).

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.build.monolayer import shrink_polygon
    >>> shrink_polygon(np.array([[-2.0, 0], [2, 0], [0, 2]]), 0.5).round(3).tolist()
    [[-1.526, 0.158], [1.526, 0.158], [0.0, 1.5]]
    """
    c = polygon_centroid(polygon)
    d = polygon - c
    r = np.hypot(d[:, 0], d[:, 1])
    if r.min() <= delta:
        raise GeometryError(
            f"delta = {delta:g} µm is larger than the cell: its vertex {int(np.argmin(r))} is "
            f"only {r.min():.3g} µm from the centroid; use a smaller delta or fewer cells"
        )
    return polygon - delta * d / r[:, None]


def _edge_of_ring(net: CellNetwork) -> NDArray[np.int64]:
    """Polygon edge of each membrane-ring node (corners: the edge they start)."""
    ring = net.membrane_ring
    at = np.full(len(net.positions), -1, dtype=np.int64)
    at[ring] = np.arange(len(ring))
    corner_pos = at[net.corner_nodes]
    if corner_pos[0] != 0 or not np.all(np.diff(corner_pos) > 0):  # pragma: no cover
        raise GeometryError("membrane ring does not start at polygon vertex 0 in CCW order")
    return np.searchsorted(corner_pos, np.arange(len(ring)), side="right") - 1


def junction_pairs(
    a_points: NDArray[np.float64], b_points: NDArray[np.float64]
) -> NDArray[np.int64]:
    """Junction pairing across one shared edge: nearest facing points, both ways.

    Parameters
    ----------
    a_points, b_points : ndarray, shape (p, 2) and (q, 2)
        Connection points of the two cells on their copies of the edge [µm].

    Returns
    -------
    ndarray of int64, shape (m, 2)
        Unique ``(index in a_points, index in b_points)`` pairs, sorted: each
        point of either side joined to its nearest point on the other side.

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.build.monolayer import junction_pairs
    >>> a = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    >>> b = np.array([[0.2, 2.0], [1.9, 2.0]])
    >>> junction_pairs(a, b).tolist()
    [[0, 0], [1, 0], [2, 1]]
    """
    if len(a_points) == 0 or len(b_points) == 0:
        return np.empty((0, 2), dtype=np.int64)
    _, ab = cKDTree(b_points).query(a_points)
    _, ba = cKDTree(a_points).query(b_points)
    pairs = np.concatenate(
        [np.stack([np.arange(len(a_points)), ab], 1), np.stack([ba, np.arange(len(b_points))], 1)]
    )
    return np.unique(pairs.astype(np.int64), axis=0)


def _junctions(
    nets: list[CellNetwork], neighbours: list[NDArray[np.int64]], offsets: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Global node indices of the junction bonds of a monolayer."""
    # connection points of each (cell, edge)
    points: list[dict[int, NDArray[np.int64]]] = []
    for net in nets:
        edge = _edge_of_ring(net)
        ring = net.membrane_ring
        not_corner = ~np.isin(ring, net.corner_nodes)
        points.append({e: ring[(edge == e) & not_corner] for e in range(len(net.polygon))})
    bi, bj = [], []
    for a, nb_a in enumerate(neighbours):
        for ea, b in enumerate(nb_a.tolist()):
            if b <= a:  # boundary (-1) or the pair is done from the other side
                continue
            facing = np.flatnonzero(neighbours[b] == a)
            if len(facing) != 1:  # pragma: no cover - two convex cells share one edge
                raise GeometryError(f"cells {a} and {b} share {len(facing)} edges")
            pa, pb = points[a][ea], points[b][int(facing[0])]
            pairs = junction_pairs(nets[a].positions[pa], nets[b].positions[pb])
            bi.append(offsets[a] + pa[pairs[:, 0]])
            bj.append(offsets[b] + pb[pairs[:, 1]])
    empty = np.empty(0, dtype=np.int64)
    return (np.concatenate(bi) if bi else empty), (np.concatenate(bj) if bj else empty)


#: Monolayers with fewer cells are built in one process (a pool costs more).
PARALLEL_MIN_CELLS = 32


def _workers(workers: int | None, n_cells: int) -> int:
    if workers is None:
        workers = min(os.cpu_count() or 1, 8) if n_cells >= PARALLEL_MIN_CELLS else 1
    if not (isinstance(workers, int) and workers >= 1):
        raise ParameterError(f"workers = {workers!r} must be an integer >= 1 (or None)")
    return workers


def _build_cell(job) -> CellNetwork | str:
    """One cell's network in its shrunk polygon, or the GeometryError's message."""
    _, poly, seq, delta, params = job
    try:
        shrunk = validate_convex_polygon(shrink_polygon(poly, delta))
        rng = np.random.default_rng(seq)
        nucleus = place_nucleus(shrunk, params, rng)
        return cell_network(shrunk, params, rng, nucleus=nucleus)
    except GeometryError as exc:
        return str(exc)


def _check_inputs(n_cells: int, area: float, delta: float, params) -> None:
    """Reject inputs that cannot give a monolayer, before any work."""
    if params["nucleus.centre"] != "random":
        raise ParameterError(
            f"nucleus.centre = {params['nucleus.centre']!r}: a monolayer places each cell's "
            'nucleus at random; set nucleus.centre = "random"'
        )
    mean_area = area / n_cells
    # the smallest cell that can hold a nucleus with its clearance (SPEC §1)
    a_min = params["nucleus.semi_major_range"][0] + params["nucleus.nucleus_clearance"]
    b_min = params["nucleus.semi_minor_range"][0] + params["nucleus.nucleus_clearance"]
    needed = math.pi * a_min * b_min
    if mean_area < needed:
        raise GeometryError(
            f"domain too small for the cell size: area = {area:g} µm² over n_cells = {n_cells} "
            f"gives {mean_area:.4g} µm² per cell, but a cell must hold a nucleus of semi-axes "
            f"≥ [{params['nucleus.semi_major_range'][0]:g}, "
            f"{params['nucleus.semi_minor_range'][0]:g}] µm with nucleus_clearance "
            f"{params['nucleus.nucleus_clearance']:g} µm (≥ {needed:.4g} µm²); use a larger "
            "area or fewer cells"
        )
    radius = math.sqrt(mean_area / math.pi)
    if delta >= radius:
        raise GeometryError(
            f"delta = {delta:g} µm is larger than a cell: the mean cell "
            f"({mean_area:.4g} µm²) has an equivalent radius of {radius:.3g} µm"
        )


def monolayer(
    n_cells: int | None = None,
    area: float | None = None,
    delta: float | None = None,
    params: ParamsLike = None,
    seed: int | np.random.SeedSequence | None = None,
    *,
    lloyd_iterations: int | None = None,
    workers: int | None = None,
) -> Atoms:
    """Random network model of an endothelial monolayer (SPEC §2).

    Parameters
    ----------
    n_cells : int, optional
        Number of cells (default ``monolayer.n_cells`` = 203).
    area : float, optional
        Area of the square domain [µm²] (default ``monolayer.area`` = 10⁶,
        i.e. 1 mm²), centred on the origin.
    delta : float, optional
        Shrink distance of every polygon vertex towards its cell's centroid
        [µm] (default ``monolayer.delta`` = 1).
    params : Parameters, mapping, path or None
        Anything :func:`cellase.materials.load_params` accepts, completed
        from ``inputs/monolayer.toml`` (which adds the junction law and the
        ``monolayer`` section to the single-cell defaults). Explicit
        arguments override it.
    seed : int >= 0, numpy.random.SeedSequence or None
        Root of every random number; the same seed gives a bit-identical
        monolayer (a NumPy integer is the same seed as the Python one).
    lloyd_iterations : int, optional
        Lloyd steps on the seeds (default ``monolayer.lloyd_iterations`` = 5).
    workers : int, optional
        Processes building the cell networks (default: one per CPU, up to 8,
        from :data:`PARALLEL_MIN_CELLS` cells on; 1 below). Each cell draws
        from its own random stream, so the result does not depend on it.

    Returns
    -------
    ase.Atoms
        Positions in the z = 0 plane [µm] in the monolayer's frame (domain
        centre at the origin). Arrays as for a single cell (``node_id``,
        ``node_kind``, ``fa``, ``cell_id``, ``reference``) plus
        ``domain_edge`` (membrane nodes on the domain boundary); bonds in
        ``info["cellase_topology"]`` with class ``junction`` between cells;
        ``info["cellase_membranes"]`` and ``info["cellase_nuclei"]`` (per cell,
        indexed by ``cell_id``) and ``info["cellase_monolayer"]`` (``domain``
        [x0, y0, x1, y1], ``delta``, ``n_junctions``, ``neighbours``: the
        pairs of cells that share a tessellation edge).

    Raises
    ------
    ParameterError
        ``n_cells < 1``, negative ``delta``, non-positive ``area`` or other
        invalid parameters; a seed that is not one of the above.
    GeometryError
        δ larger than a cell, a domain too small for the cell size, or a
        cell whose polygon cannot hold its network (the message names the
        cell).

    Warns
    -----
    UnusedParameterWarning
        A ``[membrane]`` key is set (it has no effect: the polygons come from
        the tessellation; :func:`cellase.materials.warn_unused`).

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.build import monolayer
    >>> atoms = monolayer(n_cells=4, area=4 * 5000.0, seed=0)
    >>> np.unique(atoms.arrays["cell_id"]).tolist()
    [0, 1, 2, 3]
    >>> import cellase
    >>> cellase.summary(atoms)["bonds"]["junction"] > 0
    True
    """
    explicit = {
        k: v
        for k, v in {
            "monolayer.n_cells": n_cells,
            "monolayer.area": area,
            "monolayer.delta": delta,
            "monolayer.lloyd_iterations": lloyd_iterations,
        }.items()
        if v is not None
    }
    seed = check_seed(seed, accept=(np.random.SeedSequence,))
    params = load_params(params, explicit, base="monolayer")
    warn_unused(params, "monolayer")
    n_cells = params["monolayer.n_cells"]
    area = params["monolayer.area"]
    delta = params["monolayer.delta"]
    _check_inputs(n_cells, area, delta, params)
    side = math.sqrt(area)
    root = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(seed)
    tess_seq, *cell_seqs = root.spawn(n_cells + 1)
    tess = tessellate(
        n_cells, side, np.random.default_rng(tess_seq), params["monolayer.lloyd_iterations"]
    )

    jobs = [
        (c, poly, seq, delta, params)
        for c, (poly, seq) in enumerate(zip(tess.polygons, cell_seqs, strict=True))
    ]
    workers = _workers(workers, n_cells)
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as pool:
            results = list(pool.map(_build_cell, jobs, chunksize=max(1, n_cells // (4 * workers))))
    else:
        results = [_build_cell(job) for job in jobs]
    for c, res in enumerate(results):
        if isinstance(res, str):  # the first failing cell, in cell order
            raise GeometryError(
                f"cell {c} of the monolayer (polygon area {polygon_area(tess.polygons[c]):.4g} "
                f"µm², mean {area / n_cells:.4g} µm²): {res}. More lloyd_iterations make the "
                "cells more even"
            )
    nets: list[CellNetwork] = results

    sizes = np.array([len(net.positions) for net in nets], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    ji, jj = _junctions(nets, tess.neighbours, offsets)
    return _assemble(nets, tess, offsets, ji, jj, params, delta)


def _assemble(
    nets: list[CellNetwork],
    tess: Tessellation,
    offsets: NDArray[np.int64],
    ji: NDArray[np.int64],
    jj: NDArray[np.int64],
    params,
    delta: float,
) -> Atoms:
    pos = np.concatenate([net.positions for net in nets])
    n = len(pos)
    pos3 = np.zeros((n, 3))
    pos3[:, :2] = pos
    cell_id = np.concatenate(
        [np.full(len(net.positions), c, dtype=np.int32) for c, net in enumerate(nets)]
    )
    edge = np.zeros(n, dtype=bool)
    for c, net in enumerate(nets):
        on_boundary = tess.neighbours[c][_edge_of_ring(net)] < 0
        # a corner also ends the previous edge
        prev = np.roll(tess.neighbours[c], 1)[_edge_of_ring(net)] < 0
        is_corner = np.isin(net.membrane_ring, net.corner_nodes)
        edge[offsets[c] + net.membrane_ring[on_boundary | (is_corner & prev)]] = True

    fid_offsets = np.cumsum([0] + [int(net.fibre_id.max()) + 1 for net in nets])
    bond_i = np.concatenate([o + net.bond_i for o, net in zip(offsets, nets, strict=True)] + [ji])
    bond_j = np.concatenate([o + net.bond_j for o, net in zip(offsets, nets, strict=True)] + [jj])
    fibre_class = np.concatenate(
        [net.fibre_class for net in nets] + [np.full(len(ji), _JUNCTION, dtype=np.int8)]
    )
    fibre_id = np.concatenate(
        [fo + net.fibre_id for fo, net in zip(fid_offsets, nets, strict=False)]
        + [fid_offsets[-1] + np.arange(len(ji))]
    )
    r0 = np.hypot(*(pos[bond_j] - pos[bond_i]).T)

    atoms = Atoms(positions=pos3)
    atoms.new_array("node_kind", np.concatenate([net.node_kind for net in nets]))
    atoms.new_array("fa", np.concatenate([net.fa for net in nets]))
    atoms.new_array("cell_id", cell_id)
    atoms.new_array("reference", pos3.copy())
    atoms.new_array("domain_edge", edge)
    set_class_bonds(atoms, bond_i, bond_j, fibre_class, r0, fibre_id.astype(np.int64), params)
    h = tess.side / 2.0
    atoms.info["cellase_convention"] = params.convention
    atoms.info["cellase_membranes"] = [net.polygon.tolist() for net in nets]
    atoms.info["cellase_nuclei"] = [net.nucleus.to_info() for net in nets]
    atoms.info["cellase_monolayer"] = {
        "n_cells": len(nets),
        "domain": [-h, -h, h, h],
        "delta": float(delta),
        "n_junctions": int(len(ji)),
        "neighbours": sorted(
            [a, int(b)] for a, nb in enumerate(tess.neighbours) for b in nb.tolist() if b > a
        ),
    }
    return atoms
