r"""Field of view and fluorescent markers on the substrate surface (SPEC §7).

Conventions
-----------
A :class:`FieldOfView` is a grid of ``ny × nx`` pixels of side ``pixel_um``
(default 0.229 µm, SPEC §7) in the substrate's reference (unstretched,
cell-free) frame: pixel (row i, column j) is centred at
``x = x0 + j · pixel_um``, ``y = y0 + i · pixel_um``. Rows therefore run
along +y (plot with ``origin="lower"``). Pixel coordinates ``(x, y)`` =
(column, row) are what :mod:`cellase.tfm.images` and
:mod:`cellase.tfm.registration` use; :meth:`FieldOfView.to_pixels` and
:meth:`FieldOfView.to_um` convert.

Marker density
--------------
Markers are uniformly random points (a binomial point process: a fixed
number ``round(density · area)`` of independent uniform points) at
:data:`DEFAULT_DENSITY` = 0.25 markers/µm². Measured bead densities span
roughly 0.1–1.5 /µm²: the upper end is Han et al., Nat. Methods 12, 415
(2015) — 40 nm beads on a TIRF-compatible silicone gel, 1.54 beads/µm²,
0.42 µm between neighbours. With the SPEC's spots of 9 px (2.06 µm 1/e²
diameter at 0.229 µm/px) that density would fill the image with overlapping
spots (five per spot area); 0.25 /µm² keeps the spots mostly resolved
(one per 1.2 spot areas, mean nearest-neighbour distance 1.0 µm), as for
0.2 µm beads imaged at that resolution. The benchmark
(``benchmarks/tfm.py``) shows how Δε_A depends on the density.

Examples
--------
>>> from cellase.tfm.markers import FieldOfView, random_markers
>>> fov = FieldOfView(origin=(-10.0, -10.0), shape=(88, 88))
>>> fov.extent_um
(-10.0, 9.923, -10.0, 9.923)
>>> pts = random_markers(fov.bounds_um(margin_um=2.0), seed=1)
>>> len(pts)                       # 0.25 /µm² over 23.9 µm × 23.9 µm
143
>>> fov.to_pixels([[-10.0, -10.0]]).tolist()
[[0.0, 0.0]]
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..checks import check_positive, check_seed
from ..errors import ParameterError

__all__ = [
    "DEFAULT_DENSITY",
    "MESH_SPACING_UM",
    "PIXEL_UM",
    "FieldOfView",
    "random_markers",
    "snap_to_mesh",
]

#: Pixel size of the images [µm/px] (SPEC §7).
PIXEL_UM = 0.229
#: Default marker density [markers/µm²] (module docstring: the source of the number).
DEFAULT_DENSITY = 0.25
#: Node spacing of the surface mesh that :func:`snap_to_mesh` snaps markers to [µm]: the
#: reference model's substrate was graded to about 1 µm at the surface (SPEC §5).
MESH_SPACING_UM = 1.0


@dataclass(frozen=True)
class FieldOfView:
    """A square-pixel image grid on the substrate surface (reference frame).

    Parameters
    ----------
    origin : (float, float)
        Centre of pixel (row 0, column 0), ``(x0, y0)`` [µm].
    shape : (int, int)
        ``(ny, nx)`` pixels.
    pixel_um : float
        Pixel side [µm] (default :data:`PIXEL_UM`).
    """

    origin: tuple[float, float]
    shape: tuple[int, int]
    pixel_um: float = PIXEL_UM

    def __post_init__(self):
        try:
            ox, oy = (float(v) for v in self.origin)
        except (TypeError, ValueError):
            raise ParameterError(f"origin must be (x0, y0) in µm, got {self.origin!r}") from None
        if not (math.isfinite(ox) and math.isfinite(oy)):
            raise ParameterError(f"origin = {self.origin!r}; expected finite coordinates")
        try:
            ny, nx = (int(v) for v in self.shape)
        except (TypeError, ValueError):
            raise ParameterError(f"shape must be (ny, nx) pixels, got {self.shape!r}") from None
        if ny < 8 or nx < 8 or (ny, nx) != tuple(self.shape):
            raise ParameterError(
                f"shape = {self.shape!r}; expected two integers >= 8 (pixels per side)"
            )
        object.__setattr__(self, "origin", (ox, oy))
        object.__setattr__(self, "shape", (ny, nx))
        object.__setattr__(self, "pixel_um", check_positive(self.pixel_um, "pixel_um", "µm"))

    @classmethod
    def covering(
        cls, points: ArrayLike, margin_um: float = 5.0, pixel_um: float = PIXEL_UM
    ) -> FieldOfView:
        """The smallest square field of view holding ``points`` [µm] plus a margin.

        The square is centred on the points' bounding box; its side is the
        larger box side plus ``2 · margin_um``, rounded up to whole pixels.

        Examples
        --------
        >>> fov = FieldOfView.covering([[-20.0, -5.0], [20.0, 5.0]], margin_um=5.0)
        >>> fov.shape, round(fov.size_um, 3)
        ((220, 220), 50.151)
        """
        pts = np.asarray(points, dtype=float).reshape(-1, 2)
        if len(pts) == 0 or not np.all(np.isfinite(pts)):
            raise ParameterError("points must be a non-empty array of finite (x, y) [µm]")
        margin = float(margin_um)
        if not math.isfinite(margin) or margin < 0:
            raise ParameterError(f"margin_um = {margin_um!r}; expected a finite value >= 0")
        px = check_positive(pixel_um, "pixel_um", "µm")
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        side = float(np.max(hi - lo)) + 2.0 * margin
        n = max(8, math.ceil(side / px - 1e-9) + 1)
        centre = 0.5 * (lo + hi)
        half = 0.5 * (n - 1) * px
        return cls(origin=(centre[0] - half, centre[1] - half), shape=(n, n), pixel_um=px)

    @property
    def size_um(self) -> float:
        """Side of the field along x, pixel centre to pixel centre [µm]."""
        return (self.shape[1] - 1) * self.pixel_um

    @property
    def extent_um(self) -> tuple[float, float, float, float]:
        """``(x_min, x_max, y_min, y_max)`` of the pixel centres [µm] (rounded to 1e-9)."""
        ny, nx = self.shape
        x0, y0 = self.origin
        vals = (x0, x0 + (nx - 1) * self.pixel_um, y0, y0 + (ny - 1) * self.pixel_um)
        return tuple(round(v, 9) for v in vals)

    def bounds_um(self, margin_um: float = 0.0) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the field grown by ``margin_um`` [µm]."""
        xmin, xmax, ymin, ymax = self.extent_um
        m = float(margin_um)
        return (xmin - m, ymin - m, xmax + m, ymax + m)

    def axes_um(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Pixel-centre coordinates ``(x (nx,), y (ny,))`` [µm]."""
        ny, nx = self.shape
        x0, y0 = self.origin
        return x0 + self.pixel_um * np.arange(nx), y0 + self.pixel_um * np.arange(ny)

    def grid_um(self, stride: int = 1) -> NDArray[np.float64]:
        """Pixel centres as points ``(ny', nx', 2)`` [µm], every ``stride``-th pixel."""
        x, y = self.axes_um()
        xx, yy = np.meshgrid(x[::stride], y[::stride])
        return np.stack([xx, yy], axis=-1)

    def to_pixels(self, points_um: ArrayLike) -> NDArray[np.float64]:
        """Pixel coordinates ``(x, y)`` = (column, row) of points [µm]."""
        p = np.asarray(points_um, dtype=float)
        return (p - np.asarray(self.origin)) / self.pixel_um

    def to_um(self, points_px: ArrayLike) -> NDArray[np.float64]:
        """Points [µm] of pixel coordinates ``(x, y)``."""
        p = np.asarray(points_px, dtype=float)
        return p * self.pixel_um + np.asarray(self.origin)


def random_markers(
    bounds_um: ArrayLike,
    density: float = DEFAULT_DENSITY,
    seed: int | np.random.Generator | np.random.SeedSequence | None = None,
) -> NDArray[np.float64]:
    """Uniformly random marker positions in a rectangle [µm].

    Parameters
    ----------
    bounds_um : (x_min, y_min, x_max, y_max)
        The rectangle [µm] (e.g. :meth:`FieldOfView.bounds_um` with a margin
        larger than the largest displacement, so that the deformed image has
        no empty border).
    density : float
        Markers per µm² (default :data:`DEFAULT_DENSITY`); the count is
        ``round(density · area)``.
    seed
        Seed or generator: the same seed gives the same markers.

    Returns
    -------
    (n, 2) float array of positions [µm].

    Examples
    --------
    >>> a = random_markers((0, 0, 10, 10), density=0.5, seed=3)
    >>> b = random_markers((0, 0, 10, 10), density=0.5, seed=3)
    >>> a.shape, bool((a == b).all())
    ((50, 2), True)
    """
    try:
        x0, y0, x1, y1 = (float(v) for v in np.asarray(bounds_um, dtype=float).ravel())
    except ValueError:
        raise ParameterError(
            f"bounds_um must be (x_min, y_min, x_max, y_max) in µm, got {bounds_um!r}"
        ) from None
    if not all(math.isfinite(v) for v in (x0, y0, x1, y1)) or x1 <= x0 or y1 <= y0:
        raise ParameterError(
            f"bounds_um = {bounds_um!r}; expected finite x_min < x_max and y_min < y_max"
        )
    rho = check_positive(density, "density", "markers/µm²")
    n = int(round(rho * (x1 - x0) * (y1 - y0)))
    if n > 50_000_000:
        raise ParameterError(
            f"density = {density!r} /µm² over {(x1 - x0):.4g} × {(y1 - y0):.4g} µm gives "
            f"{n} markers; expected at most 5e7"
        )
    rng = np.random.default_rng(check_seed(seed))
    return rng.uniform((x0, y0), (x1, y1), size=(n, 2))


def snap_to_mesh(
    points_um: ArrayLike, spacing_um: float = MESH_SPACING_UM, origin_um=(0.0, 0.0)
) -> NDArray[np.float64]:
    """Move markers to the nearest node of a square surface mesh, as the reference did.

    The reference model placed its markers at surface nodes of the substrate
    mesh (SPEC §7). Each point moves to the nearest node of the square grid
    ``origin + spacing · (i, j)``; points that land on the same node become
    one marker (the first one's place in the order is kept).

    Parameters
    ----------
    points_um : (n, 2) array_like
        Marker positions [µm] (e.g. from :func:`random_markers`).
    spacing_um : float
        Node spacing [µm] (default :data:`MESH_SPACING_UM`).
    origin_um : (2,) array_like
        A node of the mesh [µm] (default the origin of the cell's frame).

    Returns
    -------
    (m, 2) float array, m ≤ n, of distinct node positions [µm].

    Examples
    --------
    >>> snap_to_mesh([[0.2, 0.9], [2.6, -0.4], [0.1, 1.2]]).tolist()
    [[0.0, 1.0], [3.0, 0.0]]
    """
    pts = np.asarray(points_um, dtype=float).reshape(-1, 2)
    h = check_positive(spacing_um, "spacing_um", "µm")
    o = np.asarray(origin_um, dtype=float).reshape(2)
    ij = np.rint((pts - o) / h).astype(np.int64)
    _, first = np.unique(ij, axis=0, return_index=True)
    return o + ij[np.sort(first)] * h
