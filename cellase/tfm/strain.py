r"""Area strain, the two regions and the 4-bin contraction measure Δε_A (SPEC §7).

Area strain
    ``ε_A = det F − 1 = λ₁λ₂ − 1`` per pixel, Lagrangian: ``F = I + ∇u`` with
    u the displacement in the reference frame (:func:`area_strain`).
Regions
    *Under the cell*: inside the cell's **reference outline** (the membrane
    polygon as built, ``atoms.info["cellase_membrane"]``). The strain maps
    live in the substrate's reference frame, and the substrate points under
    the cell's FAs are their reference positions X (the cell sits on the
    stretched substrate at √(1 + ε) X + u), so the reference outline is the
    cell's footprint in that frame. *Around the cell*: the outline scaled by
    ``vicinity_scale`` = 2 about its area centroid (4× the cell's area,
    SPEC's "about four times bigger"), minus the cell itself
    (:func:`cell_regions`).
The 4-bin rule
    Each region's pixel strains are put in 4 equal bins between the region's
    minimum and maximum. Under the cell the value is the count-weighted mean
    of the centres of the two lower bins; around the cell it is the centre
    of the most populated bin (the lowest such bin on a tie).
    ``Δε_A = around − under`` (:func:`measure`), positive for a cell that
    contracts its footprint. The reference does not say which point of a
    bin is its value; cellase takes the centre, and ``point="lower"`` or
    ``"upper"`` (the bin's lower or upper edge) measure what the choice is
    worth (:func:`bin_value`).
Robust measures
    The bin edges hang on each region's two most extreme pixels, so a small
    change of the field moves Δε_A by up to 10–25 % on single cells
    (benchmarks/README.md, "Contraction measures"). Reported beside it, from
    the same regions (:class:`RegionStatistics`):

    * ``delta_robust = median(around) − lower-half mean(under)``, the lower-half
      mean being the mean of the ⌈n/2⌉ smallest strains under the cell. The
      reference's intent with continuous statistics: the contracted part
      under the cell (the two lower bins hold roughly half of the
      footprint's pixels on the default cells) against the typical strain
      around it (the most populated bin is a coarse mode). Same scale as
      Δε_A, with a fraction of its jitter (up to 40× less in the worst cell).
    * ``delta_mean = mean(around) − mean(under)``, the plain difference of the
      regions' mean strains (smaller than Δε_A: the whole footprint and the
      stretched ring next to it enter).

    Both are continuous in every pixel strain, so no single pixel and no bin
    edge can make them jump.

Examples
--------
>>> import numpy as np
>>> from cellase.tfm.strain import area_strain, bin_value
>>> g = np.zeros((2, 2)); g[0, 0] = g[1, 1] = 0.05          # 5 % equibiaxial
>>> round(float(area_strain(g)), 6)
0.1025
>>> bin_value([0.0, 0.0, 1.0, 2.0, 4.0], "under").value       # bins of width 1
0.8333333333333334
>>> region_statistics([0.0, 1.0, 2.0, 3.0, 10.0]).lower_half_mean   # of 0, 1, 2
1.0
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely import affinity

from ..errors import GeometryError, ParameterError
from .markers import FieldOfView

__all__ = [
    "BIN_POINTS",
    "AreaStrainMeasure",
    "BinnedStrain",
    "RegionStatistics",
    "Regions",
    "area_strain",
    "area_strain_from_field",
    "bin_value",
    "cell_regions",
    "measure",
    "outline_mask",
    "region_statistics",
    "vicinity_polygon",
]

#: Number of bins of the SPEC §7 rule.
N_BINS = 4
#: The point of a bin that stands for it in the 4-bin rule (:func:`bin_value`).
BIN_POINTS = ("centre", "lower", "upper")


def area_strain(gradient: ArrayLike) -> NDArray[np.float64]:
    """``det(I + ∇u) − 1`` from a displacement gradient ``(2, 2, ...)``.

    ``gradient[i, j] = ∂u_i/∂x_j`` (dimensionless; any trailing shape).
    Evaluated as ``u₁,₁ + u₂,₂ + u₁,₁u₂,₂ − u₁,₂u₂,₁`` (no cancellation of 1).
    """
    g = np.asarray(gradient, dtype=float)
    if g.ndim < 2 or g.shape[:2] != (2, 2):
        raise ParameterError(f"gradient has shape {g.shape}; expected (2, 2, ...)")
    return g[0, 0] + g[1, 1] + g[0, 0] * g[1, 1] - g[0, 1] * g[1, 0]


def area_strain_from_field(displacement: ArrayLike, spacing: float = 1.0) -> NDArray:
    """ε_A of a displacement field ``(2, ny, nx)`` sampled on a grid (central differences).

    ``displacement[0]`` is u_x (along columns), ``[1]`` is u_y (along rows),
    in the unit of ``spacing``. For fields with an analytic gradient (the
    B-spline fields of :mod:`cellase.tfm.bspline`) use :func:`area_strain`
    on that gradient instead.
    """
    u = np.asarray(displacement, dtype=float)
    if u.ndim != 3 or u.shape[0] != 2 or min(u.shape[1:]) < 2:
        raise ParameterError(f"displacement has shape {u.shape}; expected (2, ny, nx)")
    g = np.empty((2, 2) + u.shape[1:])
    for i in range(2):
        g[i, 1], g[i, 0] = np.gradient(u[i], spacing)  # axis 0 = rows = y
    return area_strain(g)


@dataclass(frozen=True)
class Regions:
    """Pixel masks of the regions under and around a cell on a field of view."""

    fov: FieldOfView
    under: NDArray[np.bool_] = field(repr=False)
    around: NDArray[np.bool_] = field(repr=False)
    outline: NDArray[np.float64] = field(repr=False)
    vicinity: NDArray[np.float64] = field(repr=False)
    vicinity_scale: float = 2.0

    @property
    def area_under_um2(self) -> float:
        """Area of the cell's outline [µm²]."""
        return float(shapely.Polygon(self.outline).area)


def _cell_polygon(outline: ArrayLike) -> shapely.Polygon:
    pts = np.asarray(outline, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3 or not np.all(np.isfinite(pts)):
        raise GeometryError(
            f"outline has shape {pts.shape}; expected (k >= 3, 2) finite vertices in µm"
        )
    cell = shapely.Polygon(pts)
    if not cell.is_valid or cell.area <= 0.0:
        raise GeometryError(f"the cell outline is not a simple polygon of positive area: {pts}")
    return cell


def _scaled(cell: shapely.Polygon, vicinity_scale: float) -> shapely.Polygon:
    s = float(vicinity_scale)
    if not np.isfinite(s) or s <= 1.0:
        raise ParameterError(f"vicinity_scale = {vicinity_scale!r}; expected a value > 1")
    return affinity.scale(cell, s, s, origin=cell.centroid)


def vicinity_polygon(outline: ArrayLike, vicinity_scale: float = 2.0) -> NDArray[np.float64]:
    """Vertices (k, 2) [µm] of the outline scaled by ``vicinity_scale`` about its centroid.

    Examples
    --------
    >>> vicinity_polygon([[0, 0], [2, 0], [2, 2], [0, 2]]).tolist()
    [[-1.0, -1.0], [3.0, -1.0], [3.0, 3.0], [-1.0, 3.0]]
    """
    return np.asarray(_scaled(_cell_polygon(outline), vicinity_scale).exterior.coords)[:-1]


def outline_mask(outline: ArrayLike, fov: FieldOfView, buffer_um: float = 0.0) -> NDArray:
    """Pixels of ``fov`` inside the outline grown by ``buffer_um`` [µm] (bool, (ny, nx)).

    Examples
    --------
    >>> from cellase.tfm.markers import FieldOfView
    >>> fov = FieldOfView(origin=(-5.0, -5.0), shape=(11, 11), pixel_um=1.0)
    >>> sq = [[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]]
    >>> int(outline_mask(sq, fov).sum()), int(outline_mask(sq, fov, buffer_um=1.0).sum())
    (25, 49)
    """
    poly = _cell_polygon(outline)
    b = float(buffer_um)
    if not np.isfinite(b) or b < 0:
        raise ParameterError(f"buffer_um = {buffer_um!r}; expected a finite value >= 0")
    if b > 0:
        poly = poly.buffer(b)
    return _contains(poly, fov)


def _contains(poly: shapely.Polygon, fov: FieldOfView) -> NDArray[np.bool_]:
    """Pixels of ``fov`` whose centres ``poly`` contains (bool, (ny, nx)).

    :func:`shapely.contains_xy` on the pixels of the polygon's bounding box
    only (the others are outside): the same mask at a fraction of the cost.
    """
    x, y = fov.axes_um()
    out = np.zeros(fov.shape, bool)
    x0, y0, x1, y1 = poly.bounds
    c0, c1 = np.searchsorted(x, x0, "left"), np.searchsorted(x, x1, "right")
    r0, r1 = np.searchsorted(y, y0, "left"), np.searchsorted(y, y1, "right")
    if c1 > c0 and r1 > r0:
        xx, yy = np.meshgrid(x[c0:c1], y[r0:r1])
        out[r0:r1, c0:c1] = shapely.contains_xy(poly, xx, yy)
    return out


def cell_regions(outline: ArrayLike, fov: FieldOfView, vicinity_scale: float = 2.0) -> Regions:
    """The pixels under a cell and in its vicinity.

    Parameters
    ----------
    outline : (k, 2) array
        Cell outline polygon [µm], reference frame.
    fov : FieldOfView
        The image grid; it must hold the whole vicinity.
    vicinity_scale : float
        Linear scale of the vicinity polygon about the outline's centroid
        (default 2: four times the cell's area); "around" is that polygon
        minus the cell.

    Examples
    --------
    >>> from cellase.tfm.markers import FieldOfView
    >>> sq = [[-5, -5], [5, -5], [5, 5], [-5, 5]]
    >>> fov = FieldOfView.covering([[-10, -10], [10, 10]], margin_um=1.0, pixel_um=0.5)
    >>> r = cell_regions(sq, fov)
    >>> int(r.under.sum()), int(r.around.sum())   # centres on the outline are outside
    (361, 1160)
    """
    cell = _cell_polygon(outline)
    vic = _scaled(cell, vicinity_scale)
    xmin, ymin, xmax, ymax = vic.bounds
    fx0, fx1, fy0, fy1 = fov.extent_um
    if xmin < fx0 or xmax > fx1 or ymin < fy0 or ymax > fy1:
        raise GeometryError(
            f"the vicinity ({xmin:.4g}..{xmax:.4g}, {ymin:.4g}..{ymax:.4g} µm) leaves the field "
            f"of view ({fx0:.4g}..{fx1:.4g}, {fy0:.4g}..{fy1:.4g} µm); enlarge the field"
        )
    under = _contains(cell, fov)
    inside = _contains(vic, fov)
    return Regions(
        fov=fov,
        under=under,
        around=inside & ~under,
        outline=np.asarray(cell.exterior.coords)[:-1],
        vicinity=np.asarray(vic.exterior.coords)[:-1],
        vicinity_scale=float(vicinity_scale),
    )


@dataclass(frozen=True)
class BinnedStrain:
    """One region's strains in 4 bins and the value the SPEC rule takes from them.

    Attributes
    ----------
    rule : {"under", "around"}
        The rule applied (:func:`bin_value`).
    value : float
        The rule's value.
    edges : (5,) array
        Bin edges (the region's minimum and maximum at the ends).
    counts : (4,) int array
        Pixels per bin.
    point : {"centre", "lower", "upper"}
        The point of a bin that stood for it.
    """

    rule: str
    value: float
    edges: NDArray[np.float64] = field(repr=False)
    counts: NDArray[np.int64] = field(repr=False)
    point: str = "centre"

    @property
    def centres(self) -> NDArray[np.float64]:
        """Bin centres."""
        return 0.5 * (self.edges[:-1] + self.edges[1:])

    @property
    def points(self) -> NDArray[np.float64]:
        """The value of each bin under :attr:`point` (centres, lower or upper edges)."""
        return _bin_points(self.edges, self.point)


def _check_point(point: str) -> str:
    if not isinstance(point, str) or point not in BIN_POINTS:
        raise ParameterError(
            f"point = {point!r}; expected one of {', '.join(map(repr, BIN_POINTS))}"
        )
    return point


def _bin_points(edges: NDArray[np.float64], point: str) -> NDArray[np.float64]:
    if point == "lower":
        return edges[:-1]
    if point == "upper":
        return edges[1:]
    return 0.5 * (edges[:-1] + edges[1:])


def _region_values(values: ArrayLike, name: str) -> NDArray[np.float64]:
    v = np.asarray(values, dtype=float).ravel()
    if v.size == 0:
        raise GeometryError(f"the region for the {name} holds no pixels")
    if not np.all(np.isfinite(v)):
        raise ParameterError(f"{int(np.sum(~np.isfinite(v)))} strains are NaN or infinite")
    return v


def bin_value(values: ArrayLike, rule: str, point: str = "centre") -> BinnedStrain:
    """Apply the SPEC §7 4-bin rule to a region's strains.

    Parameters
    ----------
    values : array
        The region's pixel strains (any shape; NaNs are an error).
    rule : {"under", "around"}
        ``"under"``: count-weighted mean of the two lower bins' values;
        ``"around"``: value of the most populated bin (the lowest on a tie).
    point : {"centre", "lower", "upper"}
        The point of a bin that is its value: its centre (default, cellase's
        reading of the reference, which leaves it open), its lower edge or
        its upper edge. Lower (upper) edges move each region's value by
        minus (plus) half its bin width. A constant region gives the
        constant whatever the point.

    Returns
    -------
    BinnedStrain

    Raises
    ------
    ParameterError
        An unknown ``rule`` or ``point`` (the message names the valid ones),
        NaN or infinite strains.
    GeometryError
        No values.

    Examples
    --------
    >>> b = bin_value([0.0, 1.0, 1.1, 1.2, 2.0, 4.0], "around")
    >>> b.counts.tolist(), b.value                   # bins [0,1), [1,2), [2,3), [3,4]
    ([1, 3, 1, 1], 1.5)
    >>> [bin_value([0.0, 0.0, 1.0, 2.0, 4.0], "under", p).value for p in BIN_POINTS]
    [0.8333333333333334, 0.3333333333333333, 1.3333333333333333]
    >>> bin_value([1.0, 2.0], "under", point="middle")
    Traceback (most recent call last):
    ...
    cellase.errors.ParameterError: point = 'middle'; expected one of 'centre', 'lower', 'upper'
    """
    if rule not in ("under", "around"):
        raise ParameterError(f"rule = {rule!r}; expected 'under' or 'around'")
    point = _check_point(point)
    v = _region_values(values, f"{rule!r} rule")
    lo, hi = float(v.min()), float(v.max())
    if hi == lo:  # a constant field: every bin rule gives the constant
        edges = lo + np.array([-2.0, -1.0, 0.0, 1.0, 2.0]) * max(abs(lo), 1.0) * 1e-12
        counts = np.array([0, 0, v.size, 0])
        return BinnedStrain(rule, lo, edges, counts, point)
    counts, edges = np.histogram(v, bins=N_BINS, range=(lo, hi))
    values_ = _bin_points(edges, point)
    if rule == "under":
        c = counts[:2]
        value = float(np.dot(c, values_[:2]) / c.sum())
    else:
        value = float(values_[int(np.argmax(counts))])
    return BinnedStrain(rule, value, edges, counts, point)


@dataclass(frozen=True)
class RegionStatistics:
    """Order statistics of one region's strains: the inputs of the robust measures.

    Attributes
    ----------
    n : int
        Pixels in the region.
    mean : float
        Mean strain.
    median : float
        Median strain (the mean of the two middle values for even ``n``).
    lower_half_mean : float
        Mean of the ⌈n/2⌉ smallest strains (the median included for odd
        ``n``): the contracted half of the region.
    """

    n: int
    mean: float
    median: float
    lower_half_mean: float


def region_statistics(values: ArrayLike) -> RegionStatistics:
    """Mean, median and lower-half mean of a region's strains (:class:`RegionStatistics`).

    One partial sort (``np.partition``), O(n); deterministic. Every statistic
    is a continuous function of the strains: moving one pixel by δ moves it
    by at most δ (median) or δ/⌈n/2⌉ (means).

    Parameters
    ----------
    values : array
        The region's pixel strains (any shape; NaNs are an error).

    Returns
    -------
    RegionStatistics

    Raises
    ------
    ParameterError
        NaN or infinite strains.
    GeometryError
        No values.

    Examples
    --------
    >>> region_statistics([3.0, 0.0, 10.0, 1.0, 2.0])
    RegionStatistics(n=5, mean=3.2, median=2.0, lower_half_mean=1.0)
    >>> region_statistics([0.0, 1.0, 3.0, 8.0])        # even n: the 2 smallest
    RegionStatistics(n=4, mean=3.0, median=2.0, lower_half_mean=0.5)
    """
    v = _region_values(values, "region statistics")
    n = v.size
    k = (n + 1) // 2  # ⌈n/2⌉: the lower half, and the (upper) middle index below
    p = np.partition(v, sorted({k - 1, n // 2}))
    median = float(p[k - 1]) if n % 2 else 0.5 * (float(p[k - 1]) + float(p[k]))
    return RegionStatistics(
        n=int(n), mean=float(v.mean()), median=median, lower_half_mean=float(p[:k].mean())
    )


@dataclass(frozen=True)
class AreaStrainMeasure:
    """The contraction measures of one strain map.

    Attributes
    ----------
    under, around : BinnedStrain
        The 4-bin rule of each region; :attr:`delta` is SPEC §7's Δε_A.
    under_stats, around_stats : RegionStatistics or None
        Each region's order statistics (:func:`measure` always sets them;
        None only for a measure built by hand from the bins, whose
        :attr:`delta_mean` and :attr:`delta_robust` are then NaN).
    """

    under: BinnedStrain
    around: BinnedStrain
    under_stats: RegionStatistics | None = None
    around_stats: RegionStatistics | None = None

    @property
    def delta(self) -> float:
        """Δε_A = around − under (dimensionless; > 0 for a contracted footprint)."""
        return self.around.value - self.under.value

    @property
    def delta_robust(self) -> float:
        """``median(around) − lower-half mean(under)``: Δε_A without the extremes.

        The recommended robust measure (module docstring); NaN without the
        region statistics.
        """
        if self.under_stats is None or self.around_stats is None:
            return float("nan")
        return self.around_stats.median - self.under_stats.lower_half_mean

    @property
    def delta_mean(self) -> float:
        """``mean(around) − mean(under)`` (NaN without the region statistics)."""
        if self.under_stats is None or self.around_stats is None:
            return float("nan")
        return self.around_stats.mean - self.under_stats.mean

    def __repr__(self) -> str:
        return (
            f"AreaStrainMeasure(delta={self.delta:.5g}, under={self.under.value:.5g}, "
            f"around={self.around.value:.5g}, delta_robust={self.delta_robust:.5g}, "
            f"delta_mean={self.delta_mean:.5g})"
        )


def measure(strain: ArrayLike, regions: Regions, point: str = "centre") -> AreaStrainMeasure:
    """Δε_A and the robust measures of an area-strain map ``(ny, nx)``.

    Parameters
    ----------
    strain : (ny, nx) array
        Area strain on the regions' field of view.
    regions : Regions
        The pixels under and around the cell (:func:`cell_regions`).
    point : {"centre", "lower", "upper"}
        The point of a bin that is its value in the 4-bin rule
        (:func:`bin_value`; default the centre). It changes only
        :attr:`AreaStrainMeasure.delta`.

    Returns
    -------
    AreaStrainMeasure
        ``.delta`` (Δε_A, SPEC §7), ``.delta_robust`` and ``.delta_mean``.

    Raises
    ------
    ParameterError
        A strain map of another shape, NaN strains, an unknown ``point``.
    GeometryError
        An empty region.

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.tfm.markers import FieldOfView
    >>> fov = FieldOfView.covering([[-10, -10], [10, 10]], margin_um=1.0, pixel_um=0.5)
    >>> r = cell_regions([[-5, -5], [5, -5], [5, 5], [-5, 5]], fov)
    >>> m = measure(np.where(r.under, -0.02, 0.01), r)   # uniform in each region
    >>> round(m.delta, 12), round(m.delta_robust, 12), round(m.delta_mean, 12)
    (0.03, 0.03, 0.03)

    One of the footprint's 361 pixels at −1 sets the bin range: Δε_A jumps
    from 0.03 to 0.8875 (the lowest bin holds that pixel alone), the robust
    measures move by 0.98/181 and 0.98/361:

    >>> eps = np.where(r.under, -0.02, 0.01)
    >>> i, j = np.argwhere(r.under)[0]
    >>> eps[i, j] = -1.0
    >>> m = measure(eps, r)
    >>> round(m.delta, 6), round(m.delta_robust, 6), round(m.delta_mean, 6)
    (0.8875, 0.035414, 0.032715)
    """
    eps = np.asarray(strain, dtype=float)
    if eps.shape != regions.fov.shape:
        raise ParameterError(
            f"strain map has shape {eps.shape}; the regions' field of view is {regions.fov.shape}"
        )
    point = _check_point(point)
    under, around = eps[regions.under], eps[regions.around]
    return AreaStrainMeasure(
        under=bin_value(under, "under", point),
        around=bin_value(around, "around", point),
        under_stats=region_statistics(under),
        around_stats=region_statistics(around),
    )
