"""The FE block's mesh: graded coordinates, the two meshes, FA patches, DOF condensation.

Two meshes of axis-parallel trilinear boxes (:mod:`cellase.substrate.fem`):
:func:`tensor_mesh` (graded tensor product, :func:`graded_coordinates`) and
:func:`octree_mesh` (:mod:`cellase.substrate.octree`, hanging nodes). On
either, :func:`patch_owners` assigns the top-surface nodes to the FA
patches and :func:`reduced_prolongation` builds the map from the reduced
unknowns (free DOFs, two per FA) to the nodal DOFs. :class:`MeshInfo`
reports the size and cost of a bound block.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

__all__ = [
    "BlockMesh",
    "MeshInfo",
    "folded_faces",
    "graded_coordinates",
    "graded_sizes",
    "octree_mesh",
    "patch_owners",
    "reduced_prolongation",
    "tensor_mesh",
    "tensor_surface_interpolation",
    "top_faces",
]


# -- 1D graded coordinates ---------------------------------------------------------------


def graded_sizes(length: float, h0: float, growth: float, h_max: float) -> NDArray:
    """Element sizes ``h0·g, h0·g², …`` (capped at h_max) rescaled to sum exactly to length.

    Parameters
    ----------
    length : float
        Length to fill [µm] (none for ``length <= 0``).
    h0 : float
        Size the grading starts from (the first element is ``h0 · growth``) [µm].
    growth : float
        Ratio of neighbouring element sizes.
    h_max : float
        Largest element size [µm].

    Returns
    -------
    ndarray
        The element sizes, from the fine end.

    Examples
    --------
    >>> graded_sizes(14.0, 1.0, 2.0, 100.0).tolist()
    [2.0, 4.0, 8.0]
    """
    if length <= 0.0:
        return np.zeros(0)
    sizes: list[float] = []
    s, total = h0, 0.0
    while True:
        s = min(s * growth, h_max)
        if total + s >= length:
            # end here (overshoot) or drop this one (undershoot), whichever is closer
            if sizes and (total + s - length) > (length - total):
                break
            sizes.append(s)
            total += s
            break
        sizes.append(s)
        total += s
    out = np.asarray(sizes)
    return out * (length / out.sum())


def graded_coordinates(
    lo: float,
    hi: float,
    fine: list[tuple[float, float]],
    h: float,
    growth: float,
    h_max: float = math.inf,
) -> NDArray[np.float64]:
    """Sorted 1D node coordinates on [lo, hi], uniform (≤ h) on ``fine``, graded outside.

    Parameters
    ----------
    lo, hi : float
        The interval [µm].
    fine : list of (float, float)
        Intervals to mesh uniformly with spacing ≤ h (clipped to [lo, hi] and
        merged where they overlap or are closer than 2 h).
    h : float
        Element size on the fine intervals [µm].
    growth : float
        Ratio of neighbouring element sizes away from the fine set (> 1).
    h_max : float
        Largest element size [µm].

    Returns
    -------
    ndarray
        Node coordinates, starting at lo and ending at hi.

    Examples
    --------
    >>> x = graded_coordinates(-10.0, 10.0, [(-1.0, 1.0)], 0.5, 2.0)
    >>> x.round(3).tolist()
    [-10.0, -4.857, -2.286, -1.0, -0.5, 0.0, 0.5, 1.0, 2.286, 4.857, 10.0]
    """
    iv = sorted((max(lo, a), min(hi, b)) for a, b in fine if min(hi, b) > max(lo, a))
    merged: list[list[float]] = []
    for a, b in iv:
        if merged and a <= merged[-1][1] + 2.0 * h:
            merged[-1][1] = max(merged[-1][1], b)
        else:
            merged.append([a, b])
    if not merged:  # no fine set: grade from lo
        merged = [[lo, lo]]
    pts: list[NDArray] = []
    # left end: graded from the first fine interval down to lo
    left = graded_sizes(merged[0][0] - lo, h, growth, h_max)
    pts.append(merged[0][0] - np.cumsum(left)[::-1])
    for k, (a, b) in enumerate(merged):
        n = max(1, math.ceil((b - a) / h - 1e-9)) if b > a else 0
        pts.append(np.linspace(a, b, n + 1))
        if k + 1 < len(merged):  # symmetric grading across the gap to the next interval
            gap = merged[k + 1][0] - b
            half = graded_sizes(0.5 * gap, h, growth, h_max)
            sizes = np.concatenate([half, half[::-1]])
            if len(sizes):
                pts.append(b + np.cumsum(sizes)[:-1])
    right = graded_sizes(hi - merged[-1][1], h, growth, h_max)
    pts.append(merged[-1][1] + np.cumsum(right))
    x = np.unique(np.concatenate(pts))
    x[0], x[-1] = lo, hi
    return x


# -- the two meshes ----------------------------------------------------------------------


@dataclass(frozen=True)
class BlockMesh:
    """A hex mesh of the block: nodes, boxes and (octree) the hanging-node constraints."""

    p: NDArray  #: (3, n_nodes) node coordinates [µm]
    t: NDArray  #: (8, n_elements) box corners, local order of ``MeshHex.init_tensor``
    independent: NDArray  #: nodes that carry DOFs (all but the hanging ones)
    #: (n_nodes, n_independent) hanging nodes follow the independent ones; None: conforming
    node_prolongation: sp.spmatrix | None
    shape: tuple[int, int, int] | None = None  #: elements along x, y, z (tensor mesh)
    grid: tuple[NDArray, NDArray] | None = None  #: x and y node coordinates (tensor mesh)
    octree: Any = None  #: the :class:`~cellase.substrate.octree.OctreeMesh` (octree mesh)


def tensor_mesh(
    lo: NDArray,
    hi: NDArray,
    ext_lo: NDArray,
    ext_hi: NDArray,
    thickness: float,
    h: float,
    growth: float,
    h_max: float,
) -> BlockMesh:
    """The graded tensor-product mesh: uniform ≤ h on the patch extents, graded away.

    Parameters
    ----------
    lo, hi : ndarray, shape (2,)
        Lateral extent of the block [µm].
    ext_lo, ext_hi : ndarray, shape (n, 2)
        The uniformly meshed box around each FA patch [µm].
    thickness : float
        Block thickness [µm]; the top is z = 0, and the element layers grow
        from h at the top by ``growth`` downwards.
    h, growth, h_max : float
        Fine element size [µm], size ratio of neighbours, largest size [µm].

    Returns
    -------
    BlockMesh

    Examples
    --------
    >>> m = tensor_mesh(np.array([-10.0, -10.0]), np.array([10.0, 10.0]),
    ...                 np.array([[-1.0, -1.0]]), np.array([[1.0, 1.0]]), 5.0, 1.0, 2.0, math.inf)
    >>> m.shape, m.p.shape[1] == len(m.independent)
    ((6, 6, 3), True)
    """
    from skfem import MeshHex

    xs = graded_coordinates(
        lo[0], hi[0], list(zip(ext_lo[:, 0], ext_hi[:, 0], strict=True)), h, growth, h_max
    )
    ys = graded_coordinates(
        lo[1], hi[1], list(zip(ext_lo[:, 1], ext_hi[:, 1], strict=True)), h, growth, h_max
    )
    dz = np.concatenate([[h], graded_sizes(thickness - h, h, growth, h_max)])
    zs = np.concatenate([[-thickness], -thickness + np.cumsum(dz[::-1])])
    zs[-1] = 0.0
    tm = MeshHex.init_tensor(xs, ys, zs)
    return BlockMesh(
        p=tm.p,
        t=tm.t,
        independent=np.arange(tm.p.shape[1]),
        node_prolongation=None,
        shape=(len(xs) - 1, len(ys) - 1, len(zs) - 1),
        grid=(xs, ys),
    )


def octree_mesh(
    lo: NDArray,
    hi: NDArray,
    thickness: float,
    positions: NDArray,
    semi_axes: tuple[float, float],
    angles: NDArray,
    h: float,
    growth_distance: float,
) -> BlockMesh:
    """The octree mesh refined towards the FA patches (:mod:`cellase.substrate.octree`).

    Parameters
    ----------
    lo, hi : ndarray, shape (2,)
        Lateral extent of the block [µm].
    thickness : float
        Block thickness [µm] (top at z = 0).
    positions : ndarray, shape (n, 2)
        FA patch centres [µm].
    semi_axes : (float, float)
        Patch semi-axes [µm].
    angles : ndarray, shape (n,)
        Patch orientations [rad].
    h, growth_distance : float
        Element size at the patches [µm] and the grading (size ≈ max(h, d / growth_distance)).

    Returns
    -------
    BlockMesh
    """
    from ..octree import octree_block

    om = octree_block(
        (lo[0], lo[1], -thickness),
        (hi[0], hi[1], 0.0),
        positions,
        semi_axes,
        angles,
        h,
        growth_distance=growth_distance,
    )
    return BlockMesh(
        p=om.p,
        t=om.t,
        independent=om.independent,
        node_prolongation=om.prolongation,
        octree=om,
    )


# -- FA patches and the reduced unknowns -------------------------------------------------


def patch_owners(
    p: NDArray,
    independent: NDArray,
    positions: NDArray,
    angles: NDArray,
    semi_axes: tuple[float, float],
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """The FA patch of each node (−1: none) and the number of nodes in each patch.

    A patch holds the independent top-surface nodes inside its ellipse
    (elliptic distance ≤ 1); a node inside several goes to the patch of
    smallest elliptic distance.

    Parameters
    ----------
    p : ndarray, shape (3, n_nodes)
        Node coordinates [µm] (top surface z = 0).
    independent : ndarray of int
        Nodes that carry DOFs.
    positions : ndarray, shape (n, 2)
        Patch centres [µm].
    angles : ndarray, shape (n,)
        Orientation of each patch's major axis [rad].
    semi_axes : (float, float)
        Patch semi-axes (a, b) [µm].

    Returns
    -------
    owner : ndarray of int, shape (n_nodes,)
    counts : ndarray of int, shape (n,)
    """
    a, b = semi_axes
    c, s = np.cos(angles), np.sin(angles)
    nn = p.shape[1]
    is_ind = np.zeros(nn, bool)
    is_ind[independent] = True
    top = np.flatnonzero((p[2] == 0.0) & is_ind)
    rel = p[:2, top].T[:, None, :] - positions[None, :, :]  # (ntop, n, 2)
    loc_x = rel[..., 0] * c + rel[..., 1] * s
    loc_y = -rel[..., 0] * s + rel[..., 1] * c
    rho = np.hypot(loc_x / a, loc_y / b)
    inside = rho <= 1.0 + 1e-9
    owner_top = np.where(inside.any(axis=1), np.argmin(rho, axis=1), -1)
    counts = np.bincount(owner_top[owner_top >= 0], minlength=len(positions))
    owner = np.full(nn, -1)
    owner[top] = owner_top
    return owner, counts


def reduced_prolongation(
    mesh: BlockMesh,
    owner: NDArray,
    n_fa: int,
    lo: NDArray,
    hi: NDArray,
    thickness: float,
    tol: float,
) -> tuple[sp.csr_matrix, NDArray[np.int64]]:
    """The prolongation ``P`` from the reduced unknowns to the nodal DOFs, and the free DOFs.

    DOF classes of the independent nodes: held (lateral faces and bottom),
    patch x/y (replaced by the two DOFs of the node's FA) and free. The
    reduced unknowns are ``[free DOFs; 2 per FA]``; ``P`` (3 n_nodes ×
    n_reduced, 0/1, composed with the hanging-node prolongation) maps them
    to the nodal displacements.

    Parameters
    ----------
    mesh : BlockMesh
        The mesh.
    owner : ndarray of int, shape (n_nodes,)
        FA patch of each node (−1: none), from :func:`patch_owners`.
    n_fa : int
        Number of FAs.
    lo, hi : ndarray, shape (2,)
        Lateral extent of the block [µm].
    thickness : float
        Block thickness [µm] (bottom at z = −thickness).
    tol : float
        Distance within which a node is on a held face [µm].

    Returns
    -------
    prol : scipy.sparse.csr_matrix
    free : ndarray of int
        The nodal DOF (``3 node + comp``) of each free unknown, in order.
    """
    p = mesh.p
    nn = p.shape[1]
    is_ind = np.zeros(nn, bool)
    is_ind[mesh.independent] = True
    fixed_node = (
        (np.abs(p[0] - lo[0]) < tol)
        | (np.abs(p[0] - hi[0]) < tol)
        | (np.abs(p[1] - lo[1]) < tol)
        | (np.abs(p[1] - hi[1]) < tol)
        | (np.abs(p[2] + thickness) < tol)
    )
    ndof = 3 * nn
    comp = np.tile(np.arange(3), nn)
    node = np.repeat(np.arange(nn), 3)
    own = owner[node]
    is_fa = (own >= 0) & (comp < 2)
    is_free = ~fixed_node[node] & ~is_fa & is_ind[node]
    free = np.flatnonzero(is_free)
    n_i = len(free)
    red = np.full(ndof, -1)
    red[free] = np.arange(n_i)
    red[is_fa] = n_i + 2 * own[is_fa] + comp[is_fa]
    used = np.flatnonzero(red >= 0)
    n_red = n_i + 2 * n_fa
    prol = sp.csr_matrix((np.ones(len(used)), (used, red[used])), shape=(ndof, n_red))
    if mesh.node_prolongation is not None:  # hanging nodes follow the independent ones
        hang = sp.kron(mesh.node_prolongation, sp.identity(3, format="csr"), format="csr")
        cols = (3 * np.asarray(mesh.independent)[:, None] + np.arange(3)).ravel()
        expand = sp.csr_matrix(
            (np.ones(len(cols)), (cols, np.arange(len(cols)))), shape=(ndof, len(cols))
        )
        prol = (hang @ (expand.T @ prol)).tocsr()
    return prol, free


# -- the top surface ---------------------------------------------------------------------


def top_faces(p: NDArray, t: NDArray) -> NDArray[np.int64]:
    """The top faces (4, m): corners anticlockwise seen from above (local nodes 3, 6, 7, 5)."""
    return t[[3, 6, 7, 5]][:, np.flatnonzero(p[2, t].max(axis=0) == 0.0)]


def folded_faces(p: NDArray, faces: NDArray, d: NDArray) -> NDArray[np.int64]:
    """Indices (into *faces*, from :func:`top_faces`) of the top faces that displacement d folds.

    A face is folded where the in-plane area at one of its corners (the z
    component of the corner's edge cross product) is ≤ 0: seen from above,
    the deformed surface overhangs itself there.

    Parameters
    ----------
    p : ndarray, shape (3, n_nodes)
        Reference node coordinates [µm].
    faces : ndarray, shape (4, m)
        Top faces.
    d : ndarray, shape (3 n_nodes,)
        Nodal displacement [µm], DOF ``3 node + comp``.

    Returns
    -------
    ndarray of int
    """
    x = (p + d.reshape(-1, 3).T)[:2, faces]  # (2, 4, m)
    nxt, prv = np.roll(x, -1, axis=1) - x, np.roll(x, 1, axis=1) - x
    area = nxt[0] * prv[1] - nxt[1] * prv[0]  # (4, m)
    return np.flatnonzero(area.min(axis=0) <= 0.0)


def tensor_surface_interpolation(
    p: NDArray, grid: tuple[NDArray, NDArray], points: NDArray
) -> sp.csr_matrix:
    """Sparse (m, n_nodes) bilinear interpolation of nodal values to surface points (m, 2).

    On the tensor mesh's top surface (``grid``: its x and y node coordinates);
    points are assumed inside the block.
    """
    xs, ys = grid
    node = np.full((len(xs), len(ys)), -1)
    top = np.flatnonzero(p[2] == 0.0)
    node[np.searchsorted(xs, p[0, top]), np.searchsorted(ys, p[1, top])] = top
    i = np.clip(np.searchsorted(xs, points[:, 0], side="right") - 1, 0, len(xs) - 2)
    j = np.clip(np.searchsorted(ys, points[:, 1], side="right") - 1, 0, len(ys) - 2)
    tx = (points[:, 0] - xs[i]) / (xs[i + 1] - xs[i])
    ty = (points[:, 1] - ys[j]) / (ys[j + 1] - ys[j])
    cols = np.stack([node[i, j], node[i + 1, j], node[i, j + 1], node[i + 1, j + 1]], 1)
    w = np.stack([(1 - tx) * (1 - ty), tx * (1 - ty), (1 - tx) * ty, tx * ty], 1)
    rows = np.repeat(np.arange(len(points)), 4)
    return sp.csr_matrix((w.ravel(), (rows, cols.ravel())), shape=(len(points), p.shape[1]))


# -- size and cost -----------------------------------------------------------------------


@dataclass(frozen=True)
class MeshInfo:
    """Size and cost of a bound FE block (for convergence studies and benchmarks)."""

    mesh: str  #: "tensor" or "octree"
    n_elements: int
    n_nodes: int
    n_dofs: int  #: unknowns after the Dirichlet, hanging-node and patch condensation
    patch_nodes: tuple[int, ...]  #: surface nodes in each FA's patch
    shape: tuple[int, int, int] | None  #: elements along x, y, z (tensor mesh)
    h_min: float  #: smallest element edge [µm]
    solver: str
    t_mesh: float  #: seconds: mesh and assembly pattern
    t_factor: float  #: last factorisation
    t_schur: float  #: last Schur complement (2n solves)
