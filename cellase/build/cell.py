"""The single endothelial-cell network (SPEC §1).

:func:`endothelial_cell` builds one cell as an :class:`ase.Atoms`;
:func:`cell_network` is the per-polygon core (arrays only) that monolayer
builders reuse. All lengths are in µm, areas in µm².

Construction, in the order the random numbers are drawn (the pieces live
beside this module: the outline in :mod:`cellase.build.shape`, the cortex in
:mod:`cellase.build.cortex`, the FAs and SFs in :mod:`cellase.build.fibres`;
this module assembles them):

1. **Membrane polygon** (``membrane.polygon``): explicit vertices (validated:
   simple, strictly convex, either orientation, stored CCW), or ``"random"``:
   ``n_vertices`` uniform points in a ``polygon_box`` square, accepted when all
   are convex-hull vertices and the hull area is at least ``min_cell_area``
   (and, for :func:`endothelial_cell`, when the nucleus fits; otherwise
   redrawn). Under ``size_rule = "area"`` (the default) the accepted shape is
   scaled about its centroid to an area drawn uniformly from
   ``cell_area_range`` (5,000–7,500 µm²: the reference's 200–300 FAs at
   ≈ 0.04 FA/µm², SPEC §1); ``size_rule = "box"`` keeps the literal six
   points in the box (median ≈ 3,650 µm², 0.05–0.08 FA/µm²).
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
   polygon's bounding box plus
   :data:`~cellase.build.cortex.CORTEX_MARGIN_RADII` radii, their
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
6. **Focal adhesions**: a count uniform in ``n_fa_range`` (SPEC: 200–300,
   drawn independently of the area: the density n_FA / area then lies in
   [200/7,500, 300/5,000] = [0.027, 0.060] FA/µm² with its median at
   ≈ 0.040 under the default size rule), chosen among cortex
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

from collections.abc import Mapping
from dataclasses import dataclass
from os import PathLike
from typing import Any, TypeAlias

import numpy as np
from ase import Atoms
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..checks import check_seed
from ..errors import GeometryError
from ..materials import (
    FIBRE_CLASSES,
    Parameters,
    fibre_code,
    load_params,
    node_kind_code,
    warn_unused,
)
from ..topology import set_bonds
from .cortex import build_cortex
from .fibres import choose_focal_adhesions, choose_stress_fibres
from .geometry import Ellipse, polygon_centroid, validate_convex_polygon
from .shape import (
    MAX_POLYGON_ATTEMPTS,
    draw_polygon,
    nuclear_chords,
    place_nucleus,
    polygon_failure,
    random_polygon,
)

__all__ = [
    "CellNetwork",
    "cell_network",
    "endothelial_cell",
    "network_to_atoms",
    "place_nucleus",
    "random_polygon",
    "set_class_bonds",
]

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
# the cell network
# --------------------------------------------------------------------------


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
    rng : numpy.random.Generator, SeedSequence, int >= 0 or None
        Source of every random number (``numpy.random.default_rng(rng)``).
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
    215
    """
    params = load_params(params)
    rng = np.random.default_rng(check_seed(rng, "rng"))
    poly = validate_convex_polygon(polygon)
    if nucleus is None:
        nucleus = place_nucleus(poly, params, rng, frame_origin)

    # nucleus: ring and chords
    nuc_pts = nucleus.boundary(params["nucleus.nuclear_segment_length"])
    n_nuc = len(nuc_pts)
    chords = nuclear_chords(n_nuc, params["nucleus.n_nuclear_actin"], rng)

    # cortex and membrane
    cx = build_cortex(
        poly, params["cortex.poisson_radius"], params["cortex.min_fibre_length"], rng
    )
    n_cm = len(cx.positions)
    pos = np.concatenate([cx.positions, nuc_pts])
    nuc0 = n_cm
    kind = np.full(len(pos), _CORTEX, dtype=np.int8)
    kind[cx.ring] = _MEMBRANE
    kind[nuc0:] = _NUCLEAR

    # focal adhesions
    fa_nodes = choose_focal_adhesions(cx.positions[: cx.n_cortex], nucleus, params, rng)
    fa = np.zeros(len(pos), dtype=bool)
    fa[fa_nodes] = True

    # ventral and perinuclear SFs
    sf = choose_stress_fibres(pos, fa_nodes, nucleus, nuc_pts, params, rng)
    relay = nuc0 + sf.relay

    # bonds, in class blocks
    ring = cx.ring
    nuc_ring = nuc0 + np.arange(n_nuc)
    blocks = [
        ("cortex", cx.bonds[:, 0], cx.bonds[:, 1]),
        ("membrane", ring, np.roll(ring, -1)),
        ("nuclear_membrane", nuc_ring, np.roll(nuc_ring, -1)),
        ("nuclear_actin", nuc0 + chords[:, 0], nuc0 + chords[:, 1]),
        ("ventral_sf", sf.ventral_a, sf.ventral_b),
    ]
    bi = [b[1] for b in blocks]
    bj = [b[2] for b in blocks]
    cls = [np.full(len(b[1]), fibre_code(b[0]), dtype=np.int8) for b in blocks]
    n_single = sum(len(x) for x in bi)
    fid = [np.arange(n_single)]
    # perinuclear: FA -> relay, relay -> FA, one fibre id per pair
    bi += [sf.perinuclear_a, relay]
    bj += [relay, sf.perinuclear_b]
    cls += [np.full(2 * len(relay), fibre_code("perinuclear_sf"), dtype=np.int8)]
    peri_id = n_single + np.arange(len(relay))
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
                f"SFs and there are {len(relay)}; raise n_perinuclear_range"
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
    seed : int >= 0, numpy.random.Generator, SeedSequence or None
        Every random number comes from ``numpy.random.default_rng(seed)``: the
        same seed gives a bit-identical network (a NumPy integer is the same
        seed as the Python one).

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
        Invalid parameter values or keys (from :func:`cellase.materials.load_params`),
        or a seed that is not one of the above (a negative or non-integer number).

    Warns
    -----
    UnusedParameterWarning
        A parameter is set that a single cell does not read (a junction law,
        a ``[monolayer]`` key: :func:`cellase.materials.warn_unused`).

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
    rng = np.random.default_rng(check_seed(seed))
    warn_unused(params, "cell")
    spec = params["membrane.polygon"]
    if spec == "random":
        for _ in range(MAX_POLYGON_ATTEMPTS):
            raw = draw_polygon(params, rng)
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
            raise polygon_failure(params)
    else:
        raw = validate_convex_polygon(spec)
        origin = polygon_centroid(raw)
        poly = raw - origin
        nucleus = place_nucleus(poly, params, rng, origin)
    net = cell_network(poly, params, rng, nucleus=nucleus, frame_origin=origin)
    return network_to_atoms(net, params)
