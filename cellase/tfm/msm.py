r"""Monolayer stress microscopy (MSM): intercellular stress from tractions, by traction balance.

The standard method (Tambe et al., Nat. Mater. 10, 469 (2011); Tambe et al.,
PLoS One 8, e55172 (2013)) takes the monolayer as a thin 2-D elastic sheet in
equilibrium with the tractions the substrate exerts on it, and solves for its
stress by finite elements (here scikit-fem, P2 triangles). This module is that
inference (issue 20, part 4); :func:`compare_stresses` compares it, cell by
cell, with the network's own cell stresses (:func:`cellase.stress.cell_stresses`).

Sign (cellase's convention)
    ``t`` is the traction the **cell applies to the substrate**
    (:class:`~cellase.tfm.traction.TractionField.traction`, and the FA forces
    ``RelaxResult.fa_forces`` / ``CoupledResult`` f_C). The substrate pushes
    back on the sheet with ``−t``, so the sheet's equilibrium
    ``∇·σ + b = 0`` with body force ``b = −t`` reads

    .. math::  \nabla\cdot\sigma = \mathbf t ,

    σ the stress resultant [nN/µm] (a 3-D stress times the sheet thickness
    h: the thickness never enters). A contracting cell pulls the substrate
    inwards, so σ is tensile inside and falls to zero at a free edge.
Weak form
    ``∫ σ(u):ε(v) dA = −∫ t·v dA + ∮ g·v ds`` for all v: tractions as point
    loads (FA forces at their points, spread over their 2 × 1 µm patches, or
    one point load ``t Δ²`` per pixel centre of a grid), ``g`` an optional
    edge traction [nN/µm] (default 0: the monolayer's edge is free, which is
    exact for a monolayer island whose outer cells are free, as in
    ``cellase.relax`` without ``fixed_edge``). Tambe's field-of-view
    boundary conditions are not needed here: the whole island is in view.
Material
    Plane stress, isotropic: ``σ = E/(1 − ν²) [(1 − ν) ε + ν tr ε I]``; ``E``
    is the sheet's 2-D modulus (E h, nN/µm). With traction boundary
    conditions σ does not depend on E at all (σ scales out; checked to round
    off in the tests), but it does depend on ν: the loads are body forces,
    and compatibility of the strains brings ν in (without body forces, on a
    simply connected domain, it would not). What does not depend on ν
    either, by the divergence theorem: the integral of σ over the whole
    sheet, ``∫ σ dA = −∫ x ⊗ t dA`` (about any point, for balanced loads and
    a free edge) — minus the first moment of the tractions, i.e. the
    monolayer's contractile moment tensor, whatever is assumed. The
    network's cell virials add up to the same tensor (junction rule
    ``"split"`` of :mod:`cellase.stress`).
Balance
    A free sheet needs balanced loads. The net force ``F`` and torque ``M``
    of the loads that reach the sheet (a traction field's border artefacts,
    pixels outside the domain, noise) are removed by a rigid-mode body force
    (uniform plus rotational, the L²-smallest correction that balances the
    discrete load vector), and reported (``MonolayerStress.imbalance_force``,
    ``imbalance_torque``). Then three DOFs are pinned (exact for balanced loads:
    the pins carry no reaction).
Mesh
    :func:`sheet_mesh`: boundary points every ``mesh_um`` along the outline,
    a triangular lattice of that spacing inside, Delaunay, triangles outside
    the outline dropped. The stress of P2 elements is linear per element.
Cell averages
    ``MonolayerStress.cell_means(polygons)``: ``(1/A) ∫_cell σ dA`` by the
    quadrature points (6 per element, degree 4) that fall inside each
    polygon; the error of the membership is O(mesh_um / cell size).

Units: µm, nN, kPa = nN/µm² (tractions), nN/µm (stress resultants, edge
tractions, the 2-D modulus E).

Examples
--------
Two opposite 5 nN forces 20 µm apart pull the sheet in tension between them
(a contractile dipole: t points inwards):

>>> import numpy as np
>>> from cellase.tfm.msm import infer_stress
>>> square = [[-30.0, -30.0], [30.0, -30.0], [30.0, 30.0], [-30.0, 30.0]]
>>> ms = infer_stress(positions=[[-10.0, 0.0], [10.0, 0.0]],
...                   forces=[[5.0, 0.0], [-5.0, 0.0]], domain=square, mesh_um=3.0)
>>> total = ms.integral()                   # ∫σ dA = −Σ x ⊗ t = 2 × 10 µm × 5 nN
>>> round(float(total[0, 0]), 6), round(float(abs(total[1, 1])), 6)
(100.0, 0.0)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import Delaunay

from ..build.geometry import convex_hull, locate_in_triangles, polygon_area
from ..checks import as_points, check_patch_size, check_poisson, check_positive
from ..errors import GeometryError, ParameterError
from ..linalg import factorize
from .traction import TractionField

__all__ = [
    "COMPONENTS",
    "PATCH_POINTS",
    "PROBE_CHUNK",
    "SNAP_UM",
    "MonolayerStress",
    "StressComparison",
    "compare_stresses",
    "fa_traction_field",
    "infer_stress",
    "patch_loads",
    "sheet_mesh",
    "sheet_outline",
]

#: Stress measures compared by :func:`compare_stresses` (all in nN/µm).
COMPONENTS: tuple[str, ...] = ("xx", "yy", "xy", "mean", "shear")

#: Load points whose basis functions are evaluated at once (bounds the memory).
PROBE_CHUNK = 2000

#: Traction pixels whose centre lies within this plus one pixel of the domain are moved
#: onto its edge (an FA patch's half-length: rasterised patches overhang the outline) [µm].
SNAP_UM = 1.0

#: Points per FA patch of :func:`patch_loads` (a sunflower pattern of equal weights).
PATCH_POINTS = 19


# -- geometry ---------------------------------------------------------------------------


def _polygon(domain: ArrayLike, name: str = "domain") -> NDArray[np.float64]:
    p = as_points(domain, name)
    if p.ndim != 2 or len(p) < 3:
        raise ParameterError(f"{name} has shape {p.shape}; expected (k >= 3, 2) vertices [µm]")
    a = polygon_area(p)
    if a == 0.0:
        raise GeometryError(f"{name} has zero area")
    if not shapely.Polygon(p).is_valid:
        raise GeometryError(f"{name} is not a simple polygon (its edges cross)")
    return p if a > 0 else p[::-1].copy()


def sheet_outline(atoms) -> NDArray[np.float64]:
    """The monolayer's outline: convex hull of all its nodes at the current positions [µm].

    All nodes, not only the membrane's: on a stretched substrate a cell's
    edge contracts inwards past the FAs that hold it, and every FA must lie
    on the sheet.

    Parameters
    ----------
    atoms : ase.Atoms
        A cell or monolayer; positions [µm].

    Returns
    -------
    ndarray, shape (k, 2)
        CCW vertices [µm]. For a non-convex island pass your own outline to
        :func:`infer_stress`.

    Examples
    --------
    >>> from cellase.build import monolayer
    >>> from cellase.build.geometry import polygon_area
    >>> m = monolayer(n_cells=2, area=2 * 5000.0, seed=0)
    >>> 0.95 < polygon_area(sheet_outline(m)) / 10000.0 < 1.0   # the domain less the δ rim
    True
    """
    pts = atoms.get_positions()[:, :2]
    if len(pts) < 3:
        raise GeometryError("the network has fewer than 3 nodes: no outline")
    return pts[convex_hull(pts)]


def _snap_inside(shape, pts: NDArray, h: float, within: float = np.inf) -> NDArray[np.float64]:
    """Move points outside a polygon, up to *within* from it, onto it (a hair inside)."""
    out = ~shapely.contains_xy(shape, pts[:, 0], pts[:, 1])
    if np.any(out):
        out[out] = shapely.distance(shape, shapely.points(pts[out])) <= within
    if not np.any(out):
        return pts
    pts = pts.copy()
    ring = shape.exterior
    near = shapely.get_coordinates(
        shapely.line_interpolate_point(
            ring, shapely.line_locate_point(ring, shapely.points(pts[out]))
        )
    )
    c = np.asarray(shapely.centroid(shape).coords[0])
    d = c - near
    pts[out] = near + 1e-6 * h * d / np.linalg.norm(d, axis=1)[:, None]
    return pts


def sheet_mesh(domain: ArrayLike, mesh_um: float):
    """A triangle mesh of a polygon with elements of about ``mesh_um`` [µm].

    Parameters
    ----------
    domain : array_like, shape (k, 2)
        A simple polygon [µm] (either orientation).
    mesh_um : float
        Target edge length [µm] (> 0).

    Returns
    -------
    skfem.MeshTri

    Examples
    --------
    >>> m = sheet_mesh([[0, 0], [10, 0], [10, 10], [0, 10]], 2.0)
    >>> x, y = m.p[:, m.t]                                    # (3, n_elem) corners
    >>> area = 0.5 * abs((x[1] - x[0]) * (y[2] - y[0]) - (x[2] - x[0]) * (y[1] - y[0]))
    >>> bool((area > 0.1).all()), round(float(area.sum()), 9)
    (True, 100.0)
    """
    from skfem import MeshTri

    poly = _polygon(domain)
    h = check_positive(mesh_um, "mesh_um", "µm")
    shape = shapely.Polygon(poly)
    # boundary points every ≈ h along each edge (vertices kept)
    bnd = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        n = max(1, math.ceil(np.hypot(*(b - a)) / h))
        bnd.append(a + (b - a) * (np.arange(n) / n)[:, None])
    bnd = np.concatenate(bnd)
    if len(bnd) > 2_000_000:
        raise ParameterError(
            f"mesh_um = {h:g} µm gives {len(bnd)} boundary points; use a coarser mesh"
        )
    x0, y0, x1, y1 = shape.bounds
    ny = math.ceil((y1 - y0) / (h * math.sqrt(3) / 2)) + 1
    nx = math.ceil((x1 - x0) / h) + 2
    if nx * ny > 5_000_000:
        raise ParameterError(
            f"mesh_um = {h:g} µm over a {x1 - x0:.4g} × {y1 - y0:.4g} µm domain gives "
            f"{nx * ny} interior points; use a coarser mesh"
        )
    jj, ii = np.meshgrid(np.arange(nx), np.arange(ny))
    lat = np.stack(
        [x0 + h * (jj + 0.5 * (ii % 2)), y0 + h * math.sqrt(3) / 2 * ii], axis=-1
    ).reshape(-1, 2)
    inside = shapely.contains_xy(shape, lat[:, 0], lat[:, 1])
    lat = lat[inside]
    far = shapely.distance(shape.exterior, shapely.points(lat)) > 0.45 * h
    pts = np.concatenate([bnd, lat[far]])
    tri = Delaunay(pts).simplices
    c = pts[tri].mean(axis=1)
    keep = shapely.contains_xy(shape, c[:, 0], c[:, 1])
    tri = tri[keep]
    # no flat triangle: Delaunay also fills the hull of nearly collinear boundary points (a
    # long edge of a convex hull outline) with slivers of area ~1e-11 µm² and 150 µm long,
    # whose stiffness made the sheet's matrix indefinite in floating point. (No orientation
    # fix: MeshTri sorts each element's nodes, and nothing here needs one.)
    d1, d2 = pts[tri[:, 1]] - pts[tri[:, 0]], pts[tri[:, 2]] - pts[tri[:, 0]]
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    longest = np.max([(d1**2).sum(1), (d2**2).sum(1), ((d2 - d1) ** 2).sum(1)], axis=0)
    tri = tri[np.abs(cross) > 1e-6 * longest]
    used = np.unique(tri)
    remap = np.full(len(pts), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return MeshTri(pts[used].T.copy(), remap[tri].T.copy())


# -- loads ------------------------------------------------------------------------------


def patch_loads(
    positions: ArrayLike,
    forces: ArrayLike,
    patch: tuple[float, float] | None = (2.0, 1.0),
    orientations: ArrayLike | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Spread FA forces uniformly over elliptical patches, as equal point loads.

    Each force is split into :data:`PATCH_POINTS` equal parts at the points
    of a sunflower pattern filling the ellipse (full axes ``patch`` [µm],
    major axis along the force as in SPEC §5, or at ``orientations`` [rad]),
    shifted so that their centroid is the FA: force and first moment of the
    loads are those of the FAs exactly.

    Parameters
    ----------
    positions : array_like, shape (n, 2)
        FA positions [µm].
    forces : array_like, shape (n, 2)
        The force each FA applies to the substrate [nN].
    patch : (float, float) or None
        Full major and minor axis [µm]; None keeps point loads.
    orientations : array_like, shape (n,), optional
        Major-axis angles [rad] (default: along each force).

    Returns
    -------
    points : ndarray, shape (m, 2)
        Load points [µm].
    loads : ndarray, shape (m, 2)
        Their forces [nN].

    Examples
    --------
    >>> p, f = patch_loads([[0.0, 0.0]], [[3.0, 4.0]])
    >>> p.shape, f.sum(axis=0).round(12).tolist(), p.mean(axis=0).round(12).tolist()
    ((19, 2), [3.0, 4.0], [0.0, 0.0])
    """
    pos = as_points(positions, "positions")
    if pos.ndim != 2:
        raise ParameterError(f"positions has shape {pos.shape}; expected (n, 2) [µm]")
    f = as_points(forces, "forces", n=len(pos))
    if patch is None:
        return pos.copy(), f.copy()
    major, minor = check_patch_size(patch, "patch")
    if orientations is None:
        theta = np.arctan2(f[:, 1], f[:, 0])
    else:
        theta = np.asarray(orientations, dtype=float).reshape(-1)
        if theta.shape != (len(pos),) or not np.all(np.isfinite(theta)):
            raise ParameterError(f"orientations must be {len(pos)} finite angles [rad]")
    k = np.arange(PATCH_POINTS)
    rad = np.sqrt((k + 0.5) / PATCH_POINTS)
    ang = k * math.pi * (3.0 - math.sqrt(5.0))
    local = np.stack([0.5 * major * rad * np.cos(ang), 0.5 * minor * rad * np.sin(ang)], axis=1)
    local -= local.mean(axis=0)
    c, s = np.cos(theta)[:, None], np.sin(theta)[:, None]
    px = pos[:, None, 0] + c * local[None, :, 0] - s * local[None, :, 1]
    py = pos[:, None, 1] + s * local[None, :, 0] + c * local[None, :, 1]
    pts = np.stack([px, py], axis=-1).reshape(-1, 2)
    loads = np.repeat(f / PATCH_POINTS, PATCH_POINTS, axis=0)
    return pts, loads


def fa_traction_field(
    positions: ArrayLike,
    forces: ArrayLike,
    pixel_um: float,
    *,
    patch: tuple[float, float] | None = (2.0, 1.0),
    margin_um: float = 5.0,
) -> TractionField:
    """Rasterise FA forces to a traction field on a pixel grid (as FTTC would give it).

    Each FA force is spread over its patch (:func:`patch_loads`) and every
    load point's force is put in the pixel that holds it, divided by the
    pixel area: ``Σ t Δ² = Σ f`` exactly.

    Parameters
    ----------
    positions, forces : array_like, shape (n, 2)
        FA positions [µm] and the force each applies to the substrate [nN].
    pixel_um : float
        Pixel size Δ [µm].
    patch : (float, float) or None
        FA patch axes [µm] (None: point loads).
    margin_um : float
        Grid margin around the FAs [µm].

    Returns
    -------
    TractionField
        ``traction`` [kPa] on a grid covering the FAs.

    Examples
    --------
    >>> tf = fa_traction_field([[0.0, 0.0], [10.0, 0.0]], [[1.0, 0.0], [-1.0, 0.0]], 0.5)
    >>> tf.net_force.round(12).tolist(), round(tf.total_force(), 9)
    ([0.0, 0.0], 2.0)
    """
    pix = check_positive(pixel_um, "pixel_um", "µm")
    margin = check_positive(margin_um, "margin_um", "µm")
    pts, loads = patch_loads(positions, forces, patch)
    lo = np.floor((pts.min(axis=0) - margin) / pix) * pix
    hi = pts.max(axis=0) + margin
    nx, ny = (np.ceil((hi - lo) / pix).astype(int) + 1).tolist()
    if nx * ny > 50_000_000:
        raise ParameterError(f"pixel_um = {pix:g} µm gives a {ny} × {nx} grid; use larger pixels")
    col = np.rint((pts[:, 0] - lo[0]) / pix).astype(int)
    row = np.rint((pts[:, 1] - lo[1]) / pix).astype(int)
    t = np.zeros((2, ny, nx))
    for c in range(2):
        np.add.at(t[c], (row, col), loads[:, c] / pix**2)
    return TractionField(t, pixel_um=pix, origin=(float(lo[0]), float(lo[1])))


# -- the solve --------------------------------------------------------------------------


def _lame(young: float, nu: float) -> tuple[float, float]:
    """Plane-stress λ* and μ [nN/µm] of a 2-D modulus E and Poisson's ratio ν."""
    return young * nu / (1.0 - nu * nu), young / (2.0 * (1.0 + nu))


@dataclass
class MonolayerStress:
    """The stress field of the elastic sheet (:func:`infer_stress`).

    Attributes
    ----------
    mesh : skfem.MeshTri
        The sheet's mesh [µm].
    basis : skfem.CellBasis
        P2 vector basis (quadrature of degree 4) of the solution.
    displacement : ndarray, shape (basis.N,)
        Sheet displacement DOFs [µm per (nN/µm) of E]: only meaningful up to
        the assumed E and a rigid motion.
    poisson, young : float
        Assumed ν and 2-D modulus E [nN/µm].
    mesh_um : float
        Target element size [µm].
    imbalance_force : ndarray, shape (2,)
        Net traction force on the substrate that reached the sheet, less the
        edge tractions' [nN] (``Σ t Δ²`` or ``Σ f`` for a free edge; 0 for
        balanced FA forces), removed before solving.
    imbalance_torque : float
        The same for the torque about the domain centroid [nN·µm].
    dropped_force : ndarray, shape (2,)
        Sum of the traction-field loads too far outside the domain, not
        applied [nN] (nearer ones, and all FA loads, are moved onto its edge).

    Examples
    --------
    See :func:`infer_stress` and the module docstring.
    """

    mesh: object = field(repr=False)
    basis: object = field(repr=False)
    displacement: NDArray[np.float64] = field(repr=False)
    poisson: float
    young: float
    mesh_um: float
    imbalance_force: NDArray[np.float64]
    imbalance_torque: float
    dropped_force: NDArray[np.float64]
    _cache: dict = field(default_factory=dict, repr=False)

    def __repr__(self) -> str:
        return (
            f"MonolayerStress({self.mesh.t.shape[1]} P2 triangles, mesh_um={self.mesh_um:g}, "
            f"nu={self.poisson:g}, imbalance {np.hypot(*self.imbalance_force):.3g} nN / "
            f"{abs(self.imbalance_torque):.3g} nN·µm)"
        )

    def quadrature(self) -> tuple[NDArray, NDArray, NDArray]:
        """Quadrature points (m, 2) [µm], weights (m,) [µm²] and stresses (m, 2, 2) [nN/µm]."""
        if "q" not in self._cache:
            b = self.basis
            grad = b.interpolate(self.displacement).grad  # (2, 2, n_elem, n_qp)
            eps = 0.5 * (grad + grad.transpose(1, 0, 2, 3))
            lam, mu = _lame(self.young, self.poisson)
            tr = eps[0, 0] + eps[1, 1]
            sig = 2.0 * mu * eps
            sig[0, 0] += lam * tr
            sig[1, 1] += lam * tr
            x = np.asarray(b.global_coordinates())  # (2, n_elem, n_qp)
            self._cache["q"] = (
                x.reshape(2, -1).T.copy(),
                np.asarray(b.dx).ravel().copy(),
                sig.reshape(2, 2, -1).transpose(2, 0, 1).copy(),
            )
        return self._cache["q"]

    @property
    def element_stress(self) -> NDArray[np.float64]:
        """Area average of σ over each element, (n_elem, 2, 2) [nN/µm] (for maps)."""
        _, w, s = self.quadrature()
        n = self.mesh.t.shape[1]
        w = w.reshape(n, -1)
        return (s.reshape(n, -1, 2, 2) * w[:, :, None, None]).sum(1) / w.sum(1)[:, None, None]

    def integral(self, polygon: ArrayLike | None = None) -> NDArray[np.float64]:
        """``∫ σ dA`` over the sheet or over *polygon* [nN·µm], shape (2, 2)."""
        x, w, s = self.quadrature()
        if polygon is not None:
            poly = shapely.Polygon(_polygon(polygon, "polygon"))
            inside = shapely.contains_xy(poly, x[:, 0], x[:, 1])
            w, s = w[inside], s[inside]
        return (s * w[:, None, None]).sum(axis=0)

    def cell_means(self, polygons: list[ArrayLike]) -> NDArray[np.float64]:
        """``(1/A) ∫_cell σ dA`` for each polygon, (n, 2, 2) [nN/µm].

        A is the polygon's area covered by quadrature points (the polygon
        area to O(mesh_um / cell size)); a polygon with no quadrature point
        inside raises GeometryError. A ring that crosses itself (a buckled
        membrane on a soft substrate) counts by its valid pieces
        (``shapely.make_valid``).
        """
        x, w, s = self.quadrature()
        out = np.empty((len(polygons), 2, 2))
        for k, p in enumerate(polygons):
            poly = as_points(p, f"polygons[{k}]")
            shape = shapely.Polygon(poly)
            if not shape.is_valid:  # a buckled membrane's ring may cross itself: its pieces
                parts = shapely.get_parts(shapely.make_valid(shape))
                shape = shapely.MultiPolygon([q for q in parts if q.geom_type == "Polygon"])
            lo, hi = poly.min(axis=0), poly.max(axis=0)
            box = np.flatnonzero(np.all((x >= lo) & (x <= hi), axis=1))
            inside = box[shapely.contains_xy(shape, x[box, 0], x[box, 1])]
            if not len(inside):
                raise GeometryError(
                    f"polygons[{k}] holds no quadrature point of the sheet: it lies outside "
                    "the domain or is smaller than the mesh (use a finer mesh_um)"
                )
            ww = w[inside]
            out[k] = (s[inside] * ww[:, None, None]).sum(axis=0) / ww.sum()
        return out


def _point_load_vector(basis, pts: NDArray, loads: NDArray) -> tuple[NDArray, NDArray]:
    """Load vector of point forces ``loads`` (m, 2) [nN] at ``pts`` (m, 2), and the found mask.

    Elements are found by :func:`~cellase.build.geometry.locate_in_triangles`
    (nearest centroids, then barycentric tests; skfem's own finder falls back
    to testing every element, which needs memory ∝ points × elements), then
    the basis functions are evaluated at each point, vectorised over them.
    """
    mesh = basis.mesh
    out = np.zeros(basis.N)
    if not len(pts):
        return out, np.zeros(0, dtype=bool)
    cells = locate_in_triangles(mesh.p.T, mesh.t.T, pts)
    found = cells >= 0
    cells, pts, loads = cells[found], pts[found], loads[found]
    for k in range(0, len(pts), PROBE_CHUNK):
        c = cells[k : k + PROBE_CHUNK]
        x = pts[k : k + PROBE_CHUNK].T[:, :, None]
        f = loads[k : k + PROBE_CHUNK]
        ref = basis.mapping.invF(x, tind=c)
        for b in range(basis.Nbfun):
            phi = basis.elem.gbasis(basis.mapping, ref, b, tind=c)[0]  # (2, m, 1)
            np.add.at(
                out, basis.element_dofs[b, c], phi[0, :, 0] * f[:, 0] + phi[1, :, 0] * f[:, 1]
            )
    return out, found


def infer_stress(
    tractions: TractionField | None = None,
    *,
    positions: ArrayLike | None = None,
    forces: ArrayLike | None = None,
    patch: tuple[float, float] | None = None,
    domain: ArrayLike,
    poisson: float = 0.45,
    young: float = 1.0,
    mesh_um: float = 5.0,
    edge_traction: Callable[[NDArray, NDArray], ArrayLike] | None = None,
    backend: str = "auto",
) -> MonolayerStress:
    """Stress of a thin elastic sheet in equilibrium with the given tractions (MSM).

    Give either a traction field (one point load ``t Δ²`` per pixel centre)
    or FA ``positions`` and ``forces`` (point loads, or spread over their
    ``patch``). Load points outside ``domain`` — a patch overhanging the
    edge, its pixels — are moved onto the edge (FA loads always; pixels up
    to :data:`SNAP_UM` + Δ away); farther pixels are dropped and their sum
    reported (``dropped_force``).

    Parameters
    ----------
    tractions : TractionField, optional
        Traction the cells apply to the substrate [kPa] (e.g.
        :func:`cellase.tfm.fttc.fttc` or :func:`fa_traction_field`), in the
        frame of ``domain``.
    positions, forces : array_like, shape (n, 2), optional
        FA positions [µm] and the force each applies to the substrate [nN]
        (``RelaxResult.fa_forces``).
    patch : (float, float), optional
        With ``forces``: spread each over an elliptical patch with these full
        axes [µm] along its force (:func:`patch_loads`); default point loads.
    domain : array_like, shape (k, 2)
        The sheet's outline [µm] (e.g. :func:`sheet_outline`).
    poisson : float
        Assumed Poisson's ratio ν in (−1, 0.5] (plane stress; 0.5 allowed).
    young : float
        Assumed 2-D modulus E h [nN/µm] (σ does not depend on it).
    mesh_um : float
        Element size [µm].
    edge_traction : callable, optional
        ``g(x, n) -> (2, ...)`` [nN/µm], the traction the outside applies to
        the sheet's edge at points ``x`` (2, ...) [µm] with outward unit
        normals ``n`` (2, ...) (e.g. ``σ_out(x) · n``); default a free edge.
    backend : str
        Sparse SPD solver of :func:`cellase.linalg.factorize` (``"auto"``:
        QDLDL, else CHOLMOD if installed, else SuperLU; ``"amg"`` for very
        large sheets).

    Returns
    -------
    MonolayerStress

    Raises
    ------
    ParameterError
        Neither or both load inputs, misshaped or non-finite loads, ν
        outside (−1, 0.5], E or mesh_um ≤ 0, a load field without any
        load inside the domain.
    GeometryError
        A degenerate or self-intersecting domain.

    Examples
    --------
    A uniform stretch: a sheet pulled by 2 nN/µm on all edges is under 2 nN/µm:

    >>> sq = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]
    >>> ms = infer_stress(positions=np.zeros((0, 2)), forces=np.zeros((0, 2)), domain=sq,
    ...                   mesh_um=5.0, edge_traction=lambda x, n: 2.0 * n)
    >>> (ms.cell_means([sq])[0].round(9) + 0.0).tolist()
    [[2.0, 0.0], [0.0, 2.0]]
    """
    from skfem import (
        Basis,
        BilinearForm,
        ElementTriP2,
        ElementVector,
        FacetBasis,
        LinearForm,
        asm,
    )
    from skfem.helpers import dot
    from skfem.models.elasticity import linear_elasticity

    nu = check_poisson(poisson)
    e2d = check_positive(young, "young", "nN/µm")
    h = check_positive(mesh_um, "mesh_um", "µm")
    poly = _polygon(domain)
    if (tractions is None) == (forces is None):
        raise ParameterError(
            "give either tractions (a TractionField) or FA positions and forces, not "
            + ("both" if tractions is not None else "neither")
        )
    if tractions is not None:
        if not isinstance(tractions, TractionField):
            raise ParameterError(
                f"tractions must be a TractionField, got {type(tractions).__name__}"
            )
        pts = tractions.points.reshape(-1, 2)
        loads = np.moveaxis(tractions.traction, 0, -1).reshape(-1, 2) * tractions.pixel_area
        nz = np.any(loads != 0.0, axis=1)
        pts, loads = pts[nz], loads[nz]
    else:
        if positions is None:
            raise ParameterError("forces need positions (the FA positions, µm)")
        pts, loads = patch_loads(positions, forces, patch)

    shape = shapely.Polygon(poly)
    # loads a little outside (FA patches, pixels at the edge) are moved onto the edge
    near = np.inf if tractions is None else SNAP_UM + tractions.pixel_um
    pts = _snap_inside(shape, pts, h, near)
    inside = shapely.contains_xy(shape, pts[:, 0], pts[:, 1])
    dropped = loads[~inside].sum(axis=0) if np.any(~inside) else np.zeros(2)
    pts, loads = pts[inside], loads[inside]

    mesh = sheet_mesh(poly, h)
    elem = ElementVector(ElementTriP2())
    basis = Basis(mesh, elem, intorder=4)
    lam, mu = _lame(e2d, nu)
    stiff = asm(linear_elasticity(lam, mu), basis)
    # the sheet's body force is −t: the load vector of the point loads is −Σ t Δ² v(x)
    rhs, found = _point_load_vector(basis, pts, loads)
    rhs = -rhs
    if not np.all(found):  # inside the outline but on no element (round-off at the edge)
        dropped = dropped + loads[~found].sum(axis=0)
    if edge_traction is not None:
        fb = FacetBasis(mesh, elem, facets=mesh.boundary_facets(), intorder=4)

        @LinearForm
        def edge(v, w):
            g = np.asarray(edge_traction(w.x, w.n), dtype=float)
            return dot(g, v)

        rhs = rhs + asm(edge, fb)

    # rigid modes (x, y translations, rotation about the centroid) and their mass products
    cx, cy = shapely.centroid(shape).coords[0]
    modes = np.zeros((basis.N, 3))
    ix, iy = basis.split_indices()
    xd = basis.doflocs  # (2, N): where each DOF's Lagrange node is
    modes[ix, 0] = 1.0
    modes[iy, 1] = 1.0
    modes[ix, 2] = -(xd[1, ix] - cy)
    modes[iy, 2] = xd[0, iy] - cx

    @BilinearForm
    def mass(u, v, w):
        return dot(u, v)

    m_modes = asm(mass, basis) @ modes
    applied = modes.T @ rhs  # net Fx, Fy and torque of the loads that reached the sheet
    alpha = np.linalg.solve(modes.T @ m_modes, -applied)
    rhs = rhs + m_modes @ alpha

    # pin 3 DOFs: both components at the vertex nearest the centroid, y at the farthest in x
    p = mesh.p
    a = int(np.argmin(np.hypot(p[0] - cx, p[1] - cy)))
    bfar = int(np.argmax(np.abs(p[0] - p[0, a]) - 1e-3 * np.abs(p[1] - p[1, a])))
    nd = basis.nodal_dofs
    pins = np.array([nd[0, a], nd[1, a], nd[1, bfar]])
    free = np.setdiff1d(np.arange(basis.N), pins)
    u = np.zeros(basis.N)
    u[free] = factorize(stiff[free][:, free].tocsc(), backend).solve(rhs[free])
    return MonolayerStress(
        mesh=mesh,
        basis=basis,
        displacement=u,
        poisson=nu,
        young=e2d,
        mesh_um=h,
        # the loads on the sheet are −t: report the imbalance of t itself
        imbalance_force=-applied[:2].copy(),
        imbalance_torque=float(-applied[2]),
        dropped_force=dropped,
    )


# -- comparison -------------------------------------------------------------------------


def _measures(s: NDArray) -> dict[str, NDArray]:
    sxx, syy, sxy = s[:, 0, 0], s[:, 1, 1], 0.5 * (s[:, 0, 1] + s[:, 1, 0])
    return {
        "xx": sxx,
        "yy": syy,
        "xy": sxy,
        "mean": 0.5 * (sxx + syy),
        "shear": np.hypot(0.5 * (sxx - syy), sxy),
    }


@dataclass
class StressComparison:
    """Cell-by-cell agreement of inferred and network stresses, per measure.

    For each measure of :data:`COMPONENTS` (``xx``, ``yy``, ``xy``; ``mean``
    = tr σ / 2; ``shear`` = (σ₁ − σ₂)/2, the anisotropy), over the n cells:

    Attributes
    ----------
    n : int
        Number of cells.
    correlation : dict
        Pearson r of inferred against network.
    slope, intercept : dict
        Least-squares line ``inferred ≈ slope · network + intercept``
        (slope < 1: the inference underestimates the spread) [-, nN/µm].
    ratio : dict
        ``Σ inferred / Σ network`` (the bias of the average) [-].
    rms : dict
        RMS difference [nN/µm].
    rms_relative : dict
        RMS difference over the RMS of the network values [-].

    Examples
    --------
    See :func:`compare_stresses`.
    """

    n: int
    correlation: dict[str, float]
    slope: dict[str, float]
    intercept: dict[str, float]
    ratio: dict[str, float]
    rms: dict[str, float]
    rms_relative: dict[str, float]

    def __repr__(self) -> str:
        m = "mean"
        return (
            f"StressComparison({self.n} cells: mean stress r = {self.correlation[m]:.3f}, "
            f"slope {self.slope[m]:.3f}, ratio {self.ratio[m]:.3f}, "
            f"RMS {self.rms_relative[m]:.3f}; shear r = {self.correlation['shear']:.3f})"
        )

    def rows(self) -> list[dict[str, float | str]]:
        """One dict per measure: ``measure``, ``r``, ``slope``, ``intercept``, ``ratio``, ``rms``,
        ``rms_rel`` (stresses in nN/µm)."""
        return [
            {
                "measure": c,
                "r": self.correlation[c],
                "slope": self.slope[c],
                "intercept": self.intercept[c],
                "ratio": self.ratio[c],
                "rms": self.rms[c],
                "rms_rel": self.rms_relative[c],
            }
            for c in COMPONENTS
        ]


def _as_stresses(x, name: str) -> NDArray[np.float64]:
    s = np.asarray(getattr(x, "stress", x), dtype=float)
    if s.ndim != 3 or s.shape[1:] != (2, 2):
        raise ParameterError(f"{name} has shape {s.shape}; expected (n_cells, 2, 2) [nN/µm]")
    if not np.all(np.isfinite(s)):
        raise ParameterError(f"{name} has NaN or inf entries")
    return s


def compare_stresses(dnm, inferred) -> StressComparison:
    """Compare inferred cell stresses with the network's own, cell by cell.

    Parameters
    ----------
    dnm : CellStresses or array_like, shape (n, 2, 2)
        The truth, :func:`cellase.stress.cell_stresses` [nN/µm].
    inferred : array_like, shape (n, 2, 2)
        The same cells' inferred stresses, e.g.
        ``infer_stress(...).cell_means(cells.polygons)`` [nN/µm].

    Returns
    -------
    StressComparison
        NaN correlation/slope where the network values do not vary.

    Raises
    ------
    ParameterError
        Misshaped or non-finite inputs, different cell counts, fewer than 2 cells.

    Examples
    --------
    >>> s = np.array([np.diag([1.0, 2.0]), np.diag([2.0, 3.0]), np.diag([3.0, 3.0])])
    >>> c = compare_stresses(s, 0.9 * s)
    >>> round(c.correlation["mean"], 12), round(c.slope["mean"], 12), round(c.ratio["xx"], 12)
    (1.0, 0.9, 0.9)
    """
    a = _as_stresses(dnm, "dnm")
    b = _as_stresses(inferred, "inferred")
    if a.shape != b.shape:
        raise ParameterError(f"dnm has {len(a)} cells but inferred has {len(b)}")
    if len(a) < 2:
        raise ParameterError(f"comparing needs at least 2 cells, got {len(a)}")
    ma, mb = _measures(a), _measures(b)
    out: dict[str, dict[str, float]] = {
        k: {} for k in ("correlation", "slope", "intercept", "ratio", "rms", "rms_relative")
    }
    for c in COMPONENTS:
        x, y = ma[c], mb[c]
        dx = x - x.mean()
        vx = float(dx @ dx)
        vy = float((y - y.mean()) @ (y - y.mean()))
        slope = float(dx @ (y - y.mean()) / vx) if vx > 0 else math.nan
        out["slope"][c] = slope
        out["intercept"][c] = float(y.mean() - slope * x.mean()) if vx > 0 else math.nan
        out["correlation"][c] = (
            float(dx @ (y - y.mean()) / math.sqrt(vx * vy)) if vx > 0 and vy > 0 else math.nan
        )
        out["ratio"][c] = float(y.sum() / x.sum()) if x.sum() != 0 else math.nan
        rms = float(np.sqrt(np.mean((y - x) ** 2)))
        ref = float(np.sqrt(np.mean(x**2)))
        out["rms"][c] = rms
        out["rms_relative"][c] = rms / ref if ref > 0 else math.nan
    return StressComparison(n=len(a), **out)
