r"""A 2:1-balanced octree hexahedral mesh of a box block, refined towards surface patches.

The FE block of :mod:`cellase.substrate.fem` needs elements of edge ≤ h only
near the FA patches on the top surface, growing away from them. A tensor
mesh cannot do that for a spread-out FA set; an octree can.
:func:`octree_block` builds one and returns an :class:`OctreeMesh`.

Construction
------------
1. **Roots.** The block ``[lo, hi]`` is split into a grid of ``roots =
   (nx, ny, nz)`` equal root boxes, by default as close to cubes as possible
   (``n_i = round(L_i / min L)``: 1000 × 1000 × 100 → 10 × 10 × 1). A box is
   refined by bisecting all three axes (8 children). ``depth`` is the smallest
   level at which the largest root edge / 2**depth ≤ h.
2. **Refinement rule.** A leaf of largest edge ``E`` is refined while
   ``E > max(h, dist / growth_distance)``, ``dist`` being the distance from the
   leaf (a solid box) to the nearest target patch, with its z component
   scaled by ``depth_weight``. Size thus grows about linearly with distance
   (geometric grading), and every leaf touching a patch has edge ≤ h. For the
   distance each ellipse is replaced by the intersection of its bounding circle
   (radius a) and its axis-parallel bounding rectangle; this is a lower bound of
   the exact distance, so the mesh is never coarser than the exact rule asks.
   The pairs (box, candidate target) are carried down the tree (a child can only
   be near a target its parent was near), so the cost is proportional to the
   number of boxes near targets, not to boxes × targets.
3. **2:1 balance.** Leaves sharing a face, an edge or a vertex differ by at
   most one level. Going from the finest level to the coarsest, for every leaf
   at level ``l`` the parents of its 26 neighbours must exist, i.e. their
   parents (level ``l − 2``) and all their ancestors are split. One pass
   suffices: splits made while processing level ``l`` only create leaves at
   coarser levels, which are processed afterwards.
4. **Nodes.** Node identity is exact: corners are integer points of the finest
   lattice (``roots · 2**depth`` cells per axis), deduplicated by ``np.unique``
   on their integer codes. Elements are sorted by their lower corner, nodes
   lexicographically by (x, y, z): the same input gives a bit-identical mesh.
5. **Hanging nodes.** With 2:1 balance a node that is not a corner of a leaf it
   touches is the midpoint of one of that leaf's edges (value = mean of the 2
   edge ends) or the centre of one of its faces (mean of the 4 face corners).
   The constraints are composed until they refer to independent (regular)
   nodes only, giving :attr:`OctreeMesh.prolongation`. (With the vertex
   balance used here a master is in fact never hanging: the fine leaves next
   to a hanging node also touch its masters, so a master hanging on a leaf two
   levels coarser would violate the balance. The composition is kept as a
   safeguard; it costs one sparse check.) Nodes on the block boundary are
   treated the same way.

The trial space ``{prolongation @ u}`` is the continuous piecewise trilinear
space on the leaves. With :func:`cellase.substrate.fem.assembly.assemble_stiffness` (which
takes any box mesh in the local order below) the reduced stiffness is
``Pᵀ K P`` with ``P = mesh.dof_prolongation()``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from ..checks import as_points, check_patch_size, check_positive
from ..errors import GeometryError, ParameterError

__all__ = ["OctreeMesh", "octree_block"]

#: Local corner bits (bx, by, bz) of the 8 nodes of an element, as MeshHex.init_tensor
_CORNERS = np.array(
    [(0, 0, 0), (0, 1, 0), (1, 0, 0), (0, 0, 1), (1, 1, 0), (0, 1, 1), (1, 0, 1), (1, 1, 1)],
    dtype=np.int64,
)
#: Largest finest-lattice size (nodes per axis product) that keeps codes in int64
_MAX_CODE = 2**62


def _hanging_templates() -> tuple[NDArray, NDArray, NDArray, NDArray]:
    """Edge midpoints and face centres of an element and their master corners.

    Returns ``(edge_offset (12, 3), edge_masters (12, 2), face_offset (6, 3),
    face_masters (6, 4))``; offsets in half edge lengths (0, 1 or 2 per axis),
    masters as local corner indices.
    """
    out: dict[int, tuple[list, list]] = {1: ([], []), 2: ([], [])}
    for hb in itertools.product((0, 1, 2), repeat=3):
        n_mid = sum(v == 1 for v in hb)
        if n_mid not in out:
            continue
        masters = [
            k
            for k, c in enumerate(_CORNERS)
            if all(hb[a] == 1 or 2 * c[a] == hb[a] for a in range(3))
        ]
        out[n_mid][0].append(hb)
        out[n_mid][1].append(masters)
    e_off, e_m = (np.array(v, dtype=np.int64) for v in out[1])
    f_off, f_m = (np.array(v, dtype=np.int64) for v in out[2])
    return e_off, e_m, f_off, f_m


_EDGE_OFF, _EDGE_MASTERS, _FACE_OFF, _FACE_MASTERS = _hanging_templates()


def _encode(ijk: NDArray, dims: NDArray) -> NDArray[np.int64]:
    """Integer code of lattice points ``ijk`` (3, ...) in a grid of ``dims`` (3,) points."""
    return (ijk[0] * dims[1] + ijk[1]) * dims[2] + ijk[2]


def _decode(code: NDArray, dims: NDArray) -> NDArray[np.int64]:
    """Inverse of :func:`_encode`: (3, ...) lattice points."""
    iz = code % dims[2]
    rest = code // dims[2]
    return np.stack([rest // dims[1], rest % dims[1], iz])


def _member(sorted_codes: NDArray, codes: NDArray) -> tuple[NDArray[np.bool_], NDArray]:
    """``(found, position)`` of each of ``codes`` in the sorted unique array ``sorted_codes``."""
    codes = np.asarray(codes)
    if len(sorted_codes) == 0:
        return np.zeros(codes.shape, dtype=bool), np.zeros(codes.shape, dtype=np.int64)
    pos = np.minimum(np.searchsorted(sorted_codes, codes), len(sorted_codes) - 1)
    return sorted_codes[pos] == codes, pos


@dataclass(frozen=True, eq=False, repr=False)
class OctreeMesh:
    """A 2:1-balanced octree hex mesh of a box block with hanging-node constraints.

    Attributes
    ----------
    p : ndarray, shape (3, n_nodes)
        Coordinates of all element corner nodes (regular and hanging) [µm].
    t : ndarray, shape (8, n_elements)
        Corner node indices; local corner ``k`` has bits ``(bx, by, bz)`` =
        (0,0,0), (0,1,0), (1,0,0), (0,0,1), (1,1,0), (0,1,1), (1,0,1),
        (1,1,1) (0: low coordinate of the box along that axis, 1: high), the
        order of ``skfem.MeshHex.init_tensor``.
    prolongation : scipy.sparse.csr_matrix, shape (n_nodes, n_independent)
        Nodal values of all nodes = ``prolongation @`` values of the
        independent nodes: a single 1 in the rows of regular nodes, dyadic
        averaging weights (summing to 1) of regular nodes for hanging ones.
    independent : ndarray, shape (n_independent,)
        Node index of each independent (regular) node, in column order of
        ``prolongation``.
    level : ndarray, shape (n_elements,)
        Refinement level of each leaf (0: a root box).
    ijk : ndarray, shape (3, n_nodes)
        Integer coordinates of the nodes on the finest lattice
        (``lattice`` cells per axis).
    lo, hi : ndarray, shape (3,)
        The block [µm]; the top surface is ``z = hi[2]``.
    roots : tuple of int
        Root boxes along x, y, z.
    depth : int
        The finest level (edge ≤ h there).

    Examples
    --------
    >>> m = octree_block((-10, -10, -5), (10, 10, 0), [[0.0, 0.0]], (1.0, 0.5), [0.3], 0.5)
    >>> m
    OctreeMesh(n_elements=1556, n_nodes=2261, n_independent=1505, levels 1..4)
    >>> float(m.surface_interpolation([[0.2, -0.1]]).sum())
    1.0
    """

    p: NDArray[np.float64]
    t: NDArray[np.int64]
    prolongation: sp.csr_matrix
    independent: NDArray[np.int64]
    level: NDArray[np.int64]
    ijk: NDArray[np.int64]
    lo: NDArray[np.float64]
    hi: NDArray[np.float64]
    roots: tuple[int, int, int]
    depth: int

    def __repr__(self) -> str:
        return (
            f"OctreeMesh(n_elements={self.n_elements}, n_nodes={self.n_nodes}, "
            f"n_independent={self.n_independent}, levels {int(self.level.min())}.."
            f"{int(self.level.max())})"
        )

    @property
    def n_elements(self) -> int:
        """Number of leaves."""
        return int(self.t.shape[1])

    @property
    def n_nodes(self) -> int:
        """Number of element corner nodes, hanging ones included."""
        return int(self.p.shape[1])

    @property
    def n_independent(self) -> int:
        """Number of independent (regular) nodes: the unknowns per component."""
        return int(self.independent.shape[0])

    @property
    def lattice(self) -> NDArray[np.int64]:
        """Cells of the finest lattice along x, y, z (``roots · 2**depth``)."""
        return np.asarray(self.roots, dtype=np.int64) << self.depth

    @property
    def hanging(self) -> NDArray[np.int64]:
        """Indices of the hanging (constrained) nodes, ascending."""
        mask = np.ones(self.n_nodes, dtype=bool)
        mask[self.independent] = False
        return np.flatnonzero(mask)

    def dof_prolongation(self, ncomp: int = 3) -> sp.csr_matrix:
        """``kron(prolongation, I_ncomp)``: DOF ``ncomp·node + comp`` from independent DOFs.

        Parameters
        ----------
        ncomp : int
            Components per node (3 for displacements).

        Returns
        -------
        scipy.sparse.csr_matrix
            Shape ``(ncomp · n_nodes, ncomp · n_independent)``.

        Examples
        --------
        >>> m = octree_block((0, 0, -2), (2, 2, 0), [[1.0, 1.0]], (0.2, 0.1), [0.0], 0.5)
        >>> m.dof_prolongation().shape == (3 * m.n_nodes, 3 * m.n_independent)
        True
        """
        if not isinstance(ncomp, int | np.integer) or ncomp < 1:
            raise ParameterError(f"ncomp = {ncomp!r} must be an integer >= 1")
        return sp.kron(self.prolongation, sp.identity(int(ncomp), format="csr"), format="csr")

    def top_nodes(self) -> NDArray[np.int64]:
        """Indices of the nodes on the top surface ``z = hi[2]`` (hanging ones included).

        Examples
        --------
        >>> m = octree_block((0, 0, -2), (2, 2, 0), [[1.0, 1.0]], (0.2, 0.1), [0.0], 0.5)
        >>> bool(abs(m.p[2, m.top_nodes()]).max() == 0.0)
        True
        """
        return np.flatnonzero(self.ijk[2] == self.lattice[2])

    @cached_property
    def _level_index(self) -> list[tuple[int, NDArray, NDArray]]:
        """Per level: (level, sorted box codes of its leaves, their element indices)."""
        out = []
        low = self.ijk[:, self.t[0]]  # lower corners on the finest lattice
        for lev in np.unique(self.level):
            e = np.flatnonzero(self.level == lev)
            dims = np.asarray(self.roots, dtype=np.int64) << int(lev)
            codes = _encode(low[:, e] >> (self.depth - int(lev)), dims)
            order = np.argsort(codes, kind="stable")
            out.append((int(lev), codes[order], e[order]))
        return out

    def locate(self, points: ArrayLike) -> NDArray[np.int64]:
        """Index of a leaf containing each point.

        A point on a face shared by several leaves goes to the one on the high
        side (except on the block's high faces).

        Parameters
        ----------
        points : array_like, shape (m, 3)
            Points in the closed block [µm].

        Returns
        -------
        ndarray, shape (m,)
            Element indices.

        Raises
        ------
        ParameterError
            Wrong shape or non-finite entries.
        GeometryError
            A point outside the block (the first one is named).

        Examples
        --------
        >>> m = octree_block((0, 0, -8), (8, 8, 0), [[1.0, 1.0]], (0.2, 0.1), [0.0], 0.5)
        >>> e = m.locate([[1.0, 1.0, 0.0], [7.9, 7.9, -7.9]])
        >>> m.level[e].tolist()  # finest (edge 0.5) at the patch, edge 2 far from it
        [4, 2]
        """
        x = self._points3(points, "points")
        n = self.lattice
        u = (x - self.lo) / (self.hi - self.lo) * n
        cells = np.clip(np.floor(u).astype(np.int64), 0, n - 1).T  # (3, m)
        elem = np.full(x.shape[0], -1, dtype=np.int64)
        for lev, codes, e in self._level_index:
            dims = np.asarray(self.roots, dtype=np.int64) << lev
            found, pos = _member(codes, _encode(cells >> (self.depth - lev), dims))
            elem[found] = e[pos[found]]
        if np.any(elem < 0):  # pragma: no cover - the leaves partition the lattice
            raise RuntimeError("octree point location failed: the leaves do not cover the block")
        return elem

    def interpolation(self, points: ArrayLike) -> sp.csr_matrix:
        """Sparse ``W`` (m, n_nodes): ``W @ nodal_values`` = the trilinear field at ``points``.

        Each row holds the trilinear weights of the 8 corners of the leaf
        containing the point: exactly the mesh's trial function there
        (hanging nodes carry their constrained values). Zero weights are
        dropped.

        Parameters
        ----------
        points : array_like, shape (m, 3)
            Points in the closed block [µm].

        Returns
        -------
        scipy.sparse.csr_matrix
            Rows sum to 1.

        Examples
        --------
        >>> m = octree_block((0, 0, -2), (2, 2, 0), [[1.0, 1.0]], (0.2, 0.1), [0.0], 0.5)
        >>> w = m.interpolation([[0.3, 1.7, -0.4]])
        >>> float((w @ m.p[0])[0]), float((w @ m.p[2])[0])
        (0.3, -0.4)
        """
        x = self._points3(points, "points")
        elem = self.locate(x)
        nodes = self.t[:, elem]  # (8, m)
        blo = self.p[:, self.t[0, elem]]
        bhi = self.p[:, self.t[7, elem]]
        xi = np.clip((x.T - blo) / (bhi - blo), 0.0, 1.0)  # (3, m)
        w = np.ones((8, x.shape[0]))
        for a in range(3):
            bit = _CORNERS[:, a][:, None]
            w = w * np.where(bit == 1, xi[a], 1.0 - xi[a])
        rows = np.broadcast_to(np.arange(x.shape[0]), (8, x.shape[0]))
        out = sp.csr_matrix(
            (w.T.ravel(), (rows.T.ravel(), nodes.T.ravel())), shape=(x.shape[0], self.n_nodes)
        )
        out.eliminate_zeros()
        return out

    def surface_interpolation(self, points: ArrayLike) -> sp.csr_matrix:
        """Sparse ``W`` (m, n_nodes): bilinear interpolation on the top surface ``z = hi[2]``.

        Row ``i`` holds the weights of the 4 top corners of the leaf whose top
        face contains point ``i``: ``W @ nodal_values`` is the mesh's trial
        function on the surface.

        Parameters
        ----------
        points : array_like, shape (m, 2)
            (x, y) on the top surface [µm].

        Returns
        -------
        scipy.sparse.csr_matrix
            Rows sum to 1.

        Raises
        ------
        ParameterError
            Wrong shape or non-finite entries.
        GeometryError
            A point outside the top surface (the first one is named).

        Examples
        --------
        >>> m = octree_block((0, 0, -2), (2, 2, 0), [[1.0, 1.0]], (0.2, 0.1), [0.0], 0.5)
        >>> w = m.surface_interpolation([[0.3, 1.7]])
        >>> w.nnz, round(float((w @ m.p[1])[0]), 12)
        (4, 1.7)
        """
        try:
            arr = np.asarray(points, dtype=float)
        except (TypeError, ValueError):
            raise ParameterError("points must be an array of numbers of shape (m, 2)") from None
        if arr.ndim != 2 or arr.shape[1] != 2:
            raise ParameterError(f"points has shape {arr.shape}; expected (m, 2) [x, y in µm]")
        xy = as_points(arr, "points")
        self._check_inside(xy, self.lo[:2], self.hi[:2], "top surface")
        x = np.column_stack([xy, np.full(xy.shape[0], self.hi[2])])
        return self.interpolation(x)

    def _points3(self, points: ArrayLike, name: str) -> NDArray[np.float64]:
        try:
            x = np.asarray(points, dtype=float)
        except (TypeError, ValueError):
            raise ParameterError(f"{name} must be an array of numbers of shape (m, 3)") from None
        if x.ndim != 2 or x.shape[1] != 3:
            raise ParameterError(f"{name} has shape {x.shape}; expected (m, 3) [x, y, z in µm]")
        if not np.all(np.isfinite(x)):
            i = int(np.argwhere(~np.isfinite(x))[0, 0])
            raise ParameterError(f"{name}[{i}] = {x[i].tolist()} is not finite")
        self._check_inside(x, self.lo, self.hi, "block")
        return x

    @staticmethod
    def _check_inside(x: NDArray, lo: NDArray, hi: NDArray, what: str) -> None:
        bad = np.flatnonzero(np.any((x < lo) | (x > hi), axis=1))
        if len(bad):
            i = int(bad[0])
            box = " × ".join(f"[{a:g}, {b:g}]" for a, b in zip(lo, hi, strict=True))
            raise GeometryError(
                f"point {i} at {x[i].tolist()} is outside the {what} {box} µm "
                f"({len(bad)} point(s) outside)"
            )


# -- input checks --------------------------------------------------------------------------


def _vector3(value, name: str) -> NDArray[np.float64]:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{name} = {value!r} must be three numbers (x, y, z) in µm") from None
    if v.shape != (3,):
        raise ParameterError(f"{name} has shape {v.shape}; expected (3,) [x, y, z in µm]")
    if not np.all(np.isfinite(v)):
        raise ParameterError(f"{name} = {v.tolist()} must be finite")
    return v


def _root_grid(size: NDArray, roots) -> NDArray[np.int64]:
    if roots is None:
        return np.maximum(1, np.rint(size / size.min())).astype(np.int64)
    try:
        r = np.asarray(roots)
        ok = r.shape == (3,) and np.issubdtype(r.dtype, np.integer) and bool(np.all(r >= 1))
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ParameterError(f"roots = {roots!r} must be three integers >= 1 (nx, ny, nz)")
    return r.astype(np.int64)


def _check_targets(
    centres, semi_axes, angles, lo: NDArray, hi: NDArray
) -> tuple[NDArray[np.float64], float, float, NDArray[np.float64]]:
    c = as_points(centres, "centres")
    if c.ndim != 2:
        raise ParameterError(f"centres has shape {c.shape}; expected (n, 2) [x, y in µm]")
    a, b = check_patch_size(semi_axes, "semi_axes", "semi-axis")
    try:
        ang = np.asarray(angles, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError("angles must be an array of numbers (radians)") from None
    if ang.shape != (c.shape[0],):
        raise ParameterError(
            f"angles has shape {ang.shape}; expected ({c.shape[0]},) [one per centre, radians]"
        )
    if not np.all(np.isfinite(ang)):
        i = int(np.flatnonzero(~np.isfinite(ang))[0])
        raise ParameterError(f"angles[{i}] = {ang[i]} is not finite")
    bad = np.flatnonzero(np.any((c < lo[:2]) | (c > hi[:2]), axis=1))
    if len(bad):
        i = int(bad[0])
        raise GeometryError(
            f"target {i} at {c[i].tolist()} is outside the top surface "
            f"[{lo[0]:g}, {hi[0]:g}] × [{lo[1]:g}, {hi[1]:g}] µm"
        )
    return c, a, b, ang


# -- building the tree ---------------------------------------------------------------------


def _children(ijk: NDArray) -> NDArray[np.int64]:
    """The 8 children (3, 8 k) of boxes ``ijk`` (3, k); child ``8 j + c`` of box ``j``."""
    return (2 * ijk[:, :, None] + _CORNERS.T[:, None, :]).reshape(3, -1)


def _refine(
    lo: NDArray,
    root_size: NDArray,
    roots: NDArray,
    depth: int,
    targets: tuple[NDArray, float, NDArray],
    g: float,
    depth_weight: float,
    max_elements: int,
) -> list[NDArray[np.int64]]:
    """Sorted codes of the boxes split by the refinement rule, per level 0 .. depth − 1."""
    centres, radius, half = targets
    zmax = lo[2] + root_size[2] * roots[2]
    ijk = np.indices(tuple(roots)).reshape(3, -1)
    nt = centres.shape[0]
    pb = np.repeat(np.arange(ijk.shape[1]), nt)  # candidate pairs (box, target)
    pt = np.tile(np.arange(nt), ijk.shape[1])
    n_leaves = ijk.shape[1]
    split: list[NDArray[np.int64]] = []
    for lev in range(depth):
        size = root_size / 2.0**lev
        blo = lo[:, None] + ijk[:, pb] * size[:, None]  # lower corner of each pair's box
        bhi = blo + size[:, None]
        c = centres[pt].T  # (2, npairs)
        gap_c = np.maximum(np.maximum(blo[:2] - c, c - bhi[:2]), 0.0)
        d_circle = np.maximum(np.hypot(gap_c[0], gap_c[1]) - radius, 0.0)
        hw = half[pt].T
        gap_r = np.maximum(np.maximum(blo[:2] - (c + hw), (c - hw) - bhi[:2]), 0.0)
        d_lat = np.maximum(d_circle, np.hypot(gap_r[0], gap_r[1]))
        dz = depth_weight * (zmax - bhi[2])
        keep = d_lat**2 + dz**2 < (g * size.max()) ** 2
        pb, pt = pb[keep], pt[keep]
        boxes, pos = np.unique(pb, return_inverse=True)
        split.append(np.sort(_encode(ijk[:, boxes], roots << lev)))
        n_leaves += 7 * len(boxes)
        if n_leaves > max_elements:
            raise ParameterError(
                f"the octree exceeds max_elements = {max_elements} leaves at level {lev + 1} "
                f"of {depth}; increase h or reduce growth_distance (or raise max_elements)"
            )
        ijk = _children(ijk[:, boxes])
        pb = (8 * pos[:, None] + np.arange(8)).ravel()
        pt = np.repeat(pt, 8)
    return split


def _leaf_boxes(split: list[NDArray], lev: int, roots: NDArray) -> NDArray[np.int64]:
    """Lattice indices (3, k) of the leaves at level ``lev``."""
    dims = roots << lev
    if lev == 0:
        boxes = np.indices(tuple(roots)).reshape(3, -1)
    else:
        boxes = _children(_decode(split[lev - 1], roots << (lev - 1)))
    if lev < len(split):
        found, _ = _member(split[lev], _encode(boxes, dims))
        boxes = boxes[:, ~found]
    return boxes


def _balance(split: list[NDArray], roots: NDArray) -> None:
    """Refine ``split`` (in place) until face/edge/vertex neighbours differ by ≤ 1 level."""
    depth = len(split)
    for lev in range(depth, 1, -1):
        leaves = _leaf_boxes(split, lev, roots)
        if leaves.shape[1] == 0:
            continue
        # grandparents of the 26 neighbours (and of the leaf): per axis ix >> 2 and the
        # adjacent grandparent when the leaf sits at the low / high end of its own
        a = leaves >> 2
        r = leaves & 3
        b = np.where(r == 0, a - 1, np.where(r == 3, a + 1, a))
        gdims = roots << (lev - 2)
        cand = []
        for choice in itertools.product((0, 1), repeat=3):
            g = np.stack([b[k] if choice[k] else a[k] for k in range(3)])
            ok = np.all((g >= 0) & (g < gdims[:, None]), axis=0)
            cand.append(_encode(g[:, ok], gdims))
        need = np.unique(np.concatenate(cand))
        found, _ = _member(split[lev - 2], need)
        new = need[~found]
        if new.size == 0:
            continue
        split[lev - 2] = np.union1d(split[lev - 2], new)
        anc = _decode(new, gdims)
        for k in range(lev - 3, -1, -1):
            codes = np.unique(_encode(anc >> (lev - 2 - k), roots << k))
            split[k] = np.union1d(split[k], codes)


def _constraints(
    ijk_nodes: NDArray, node_codes: NDArray, t: NDArray, level: NDArray, depth: int, dims: NDArray
) -> tuple[sp.csr_matrix, NDArray[np.int64]]:
    """The prolongation (n_nodes, n_independent) and the independent node indices."""
    n = ijk_nodes.shape[1]
    coarse = np.flatnonzero(level < depth)
    low = ijk_nodes[:, t[0, coarse]]  # (3, k)
    half = np.left_shift(1, depth - level[coarse] - 1)  # half edge on the lattice
    hang, mast, wts = [], [], []
    for off, masters in ((_EDGE_OFF, _EDGE_MASTERS), (_FACE_OFF, _FACE_MASTERS)):
        pos = low[:, :, None] + off.T[:, None, :] * half[None, :, None]  # (3, k, nq)
        found, idx = _member(node_codes, _encode(pos, dims))
        e_loc, q = np.nonzero(found)
        hang.append(idx[e_loc, q])
        mast.append(t[masters[q].T, coarse[e_loc]].T)  # (nh, nm)
        wts.append(np.full(len(q), 1.0 / masters.shape[1]))
    nh_edge = len(hang[0])
    all_hang = np.concatenate(hang)
    uniq, first = np.unique(all_hang, return_index=True)  # one constraint per hanging node
    is_edge = first < nh_edge
    e_first = first[is_edge]
    f_first = first[~is_edge] - nh_edge
    rows = [np.repeat(uniq[is_edge], 2), np.repeat(uniq[~is_edge], 4)]
    cols = [mast[0][e_first].ravel(), mast[1][f_first].ravel()]
    vals = [np.full(2 * len(e_first), 0.5), np.full(4 * len(f_first), 0.25)]
    regular = np.ones(n, dtype=bool)
    regular[uniq] = False
    indep = np.flatnonzero(regular)
    rows.append(indep)
    cols.append(indep)
    vals.append(np.ones(len(indep)))
    c = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    )
    prol = c.copy()
    for _ in range(depth + 2):  # a chain of masters is at most depth long
        if not np.any(prol[:, uniq].getnnz(axis=0)):
            break
        prol = prol @ c
    else:  # pragma: no cover - bounded by the 2:1 structure
        raise RuntimeError("hanging-node constraints did not resolve to independent nodes")
    prol = sp.csr_matrix(prol[:, indep])
    prol.sum_duplicates()
    prol.sort_indices()
    return prol, indep


def octree_block(
    lo: ArrayLike,
    hi: ArrayLike,
    centres: ArrayLike,
    semi_axes: ArrayLike,
    angles: ArrayLike,
    h: float,
    *,
    growth_distance: float = 2.0,
    roots: ArrayLike | None = None,
    depth_weight: float = 1.0,
    max_elements: int = 5_000_000,
) -> OctreeMesh:
    """A 2:1-balanced octree hex mesh of the block [lo, hi], fine (≤ h) at elliptic patches.

    See the module docstring for the construction.

    Parameters
    ----------
    lo, hi : array_like, shape (3,)
        Corners of the block [µm], ``lo < hi`` on every axis; the patches lie
        on the top surface ``z = hi[2]``.
    centres : array_like, shape (n, 2)
        Patch centres (x, y) on the top surface [µm] (n may be 0).
    semi_axes : (float, float)
        Semi-axes ``(a, b)`` of every patch, ``a >= b > 0`` [µm].
    angles : array_like, shape (n,)
        Angle of each patch's major axis to the x axis [rad].
    h : float
        Largest element edge at the patches [µm] (> 0).
    growth_distance : float
        A leaf of largest edge ``E`` at distance ``d`` from the nearest patch is
        refined while ``E > max(h, d / growth_distance)``: larger values give
        more fine elements around each patch and slower grading (> 0).
    roots : (int, int, int), optional
        Root boxes along x, y, z. Default: as close to cubes as possible.
    depth_weight : float
        Factor on the z component of the distance (>= 0; 1: Euclidean, > 1:
        coarser with depth).
    max_elements : int
        Guard against run-away meshes: ParameterError if the tree exceeds it.

    Returns
    -------
    OctreeMesh

    Raises
    ------
    ParameterError
        Non-positive h / growth_distance, negative depth_weight, bad roots,
        wrong shapes or non-finite values, or a mesh beyond max_elements.
    GeometryError
        ``lo >= hi`` on an axis, or a patch centre outside the top surface.

    Examples
    --------
    >>> m = octree_block((-50, -50, -20), (50, 50, 0), [[0.0, 0.0], [3.0, 0.0]],
    ...                  (1.0, 0.5), [0.0, 1.2], 0.5)
    >>> m.roots, m.depth, m.n_elements, m.n_independent
    ((5, 5, 1), 6, 3042, 2828)
    >>> float(m.p[0, m.t[7]].max() - m.p[0, m.t[0]].min())  # the leaves span the block
    100.0
    """
    lo = _vector3(lo, "lo")
    hi = _vector3(hi, "hi")
    bad = np.flatnonzero(hi <= lo)
    if len(bad):
        k = int(bad[0])
        raise GeometryError(
            f"the block is empty along {'xyz'[k]}: lo[{k}] = {lo[k]:g} >= hi[{k}] = {hi[k]:g}; "
            "lo must be < hi on every axis"
        )
    h = check_positive(h, "h", "µm")
    g = check_positive(growth_distance, "growth_distance", "(a ratio)")
    try:
        w = float(depth_weight)
    except (TypeError, ValueError):
        raise ParameterError(f"depth_weight = {depth_weight!r} must be a number >= 0") from None
    if not (math.isfinite(w) and w >= 0.0):
        raise ParameterError(f"depth_weight = {depth_weight!r} must be a finite number >= 0")
    if not isinstance(max_elements, int | np.integer) or max_elements < 1:
        raise ParameterError(f"max_elements = {max_elements!r} must be an integer >= 1")
    centres, a, b, ang = _check_targets(centres, semi_axes, angles, lo, hi)
    size = hi - lo
    nroot = _root_grid(size, roots)
    root_size = size / nroot
    depth = 0
    while root_size.max() / 2.0**depth > h:
        depth += 1
    lat = (nroot << depth) + 1  # nodes per axis of the finest lattice
    if depth > 40 or int(lat[0]) * int(lat[1]) * int(lat[2]) >= _MAX_CODE:
        raise ParameterError(
            f"h = {h:g} µm is too small for the block of {size.tolist()} µm with roots "
            f"{nroot.tolist()}: it needs {depth} levels, beyond the integer lattice"
        )
    cs, sn = np.cos(ang), np.sin(ang)
    half = np.stack([np.hypot(a * cs, b * sn), np.hypot(a * sn, b * cs)], axis=1)
    split = _refine(lo, root_size, nroot, depth, (centres, a, half), g, w, max_elements)
    _balance(split, nroot)

    # -- leaves, nodes, constraints
    corners, levels = [], []
    for lev in range(depth + 1):
        boxes = _leaf_boxes(split, lev, nroot)
        s = 1 << (depth - lev)
        corners.append((boxes * s)[:, :, None] + _CORNERS.T[:, None, :] * s)  # (3, k, 8)
        levels.append(np.full(boxes.shape[1], lev, dtype=np.int64))
    corner = np.concatenate(corners, axis=1)
    level = np.concatenate(levels)
    order = np.argsort(_encode(corner[:, :, 0], lat), kind="stable")
    corner, level = corner[:, order], level[order]
    if corner.shape[1] > max_elements:
        raise ParameterError(
            f"the balanced octree has {corner.shape[1]} leaves > max_elements = {max_elements}; "
            "increase h or reduce growth_distance (or raise max_elements)"
        )
    node_codes, inv = np.unique(_encode(corner, lat), return_inverse=True)
    t = inv.reshape(corner.shape[1], 8).T.astype(np.int64)
    ijk = _decode(node_codes, lat).astype(np.int64)
    ncell = lat - 1
    p = lo[:, None] + size[:, None] * (ijk / ncell[:, None])
    p = np.where(ijk == ncell[:, None], hi[:, None], p)
    prol, indep = _constraints(ijk, node_codes, t, level, depth, lat)
    return OctreeMesh(
        p=p,
        t=t,
        prolongation=prol,
        independent=indep,
        level=level,
        ijk=ijk,
        lo=lo,
        hi=hi,
        roots=(int(nroot[0]), int(nroot[1]), int(nroot[2])),
        depth=depth,
    )
