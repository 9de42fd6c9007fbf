r"""Marker images: Gaussian spots, 16-bit grey-scale TIFF/PNG files (SPEC §7).

Coordinates are pixel coordinates ``(x, y)`` = (column, row) with pixel
centres at integer values, as in :mod:`cellase.tfm.bspline`.

Spot model
----------
Each marker is an isotropic Gaussian ``peak · exp(−r² / (2σ²))`` centred at
its exact sub-pixel position (no rounding). ``diameter`` is the **1/e²
diameter** (the optics convention for a Gaussian spot): the intensity falls
to ``peak / e²`` at radius ``diameter / 2``, so ``σ = diameter / 4`` (2.25 px
for the SPEC's 9 px spots). Spots are summed. Each spot is evaluated within
``cutoff · σ`` of its centre along each axis (a square window; the dropped
tail is below ``exp(−cutoff²/2)`` = 3.4e-4 of the peak for ``cutoff = 4``), as
the outer product of two 1-D Gaussians; the sum of all these outer products is
one sparse matrix product ``Gyᵀ Gx`` (rows: the spots' 1-D stamps along y and
x), each pixel summing its spots in marker order (1.8 × 10⁴ spots on
1086 × 1086 px in ~0.05 s, 1.7× faster than scatter-adding the stamps with
:func:`numpy.bincount`).

Examples
--------
>>> import numpy as np
>>> from cellase.tfm.images import render_spots
>>> img = render_spots([[10.5, 5.0], [24.0, 16.25]], (24, 32))
>>> img.shape
(24, 32)
>>> round(float(img[5, 15]), 4), round(float(np.exp(-2.0)), 4)   # 4.5 px = 1/e² radius
(0.1353, 0.1353)
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import scipy.sparse
from numpy.typing import ArrayLike, NDArray

from ..checks import check_positive
from ..errors import FileFormatError, ParameterError

__all__ = ["render_spots", "to_uint16", "save_image", "load_image", "IMAGE_SUFFIXES"]

#: File suffixes :func:`save_image` and :func:`load_image` accept.
IMAGE_SUFFIXES = (".tif", ".tiff", ".png")

_MAX16 = 65535


def render_spots(
    points: ArrayLike,
    shape: tuple[int, int],
    diameter: float = 9.0,
    *,
    sigma: float | None = None,
    peak: float = 1.0,
    cutoff: float = 4.0,
) -> NDArray[np.float64]:
    """Render one Gaussian spot per marker, summed (module docstring).

    Parameters
    ----------
    points : array_like, shape (n, 2)
        Marker positions ``(x, y)`` [px] (column, row); markers outside the
        image contribute the part of their spot that falls inside.
    shape : (ny, nx)
        Image shape [px].
    diameter : float
        1/e² spot diameter [px] (default 9), σ = diameter / 4.
    sigma : float, optional
        Gaussian σ [px]; overrides ``diameter``.
    peak : float
        Peak intensity of a single spot.
    cutoff : float
        Half-width of the evaluation window in σ (default 4).

    Returns
    -------
    ndarray, float64, shape (ny, nx)

    Examples
    --------
    >>> img = render_spots([[3.5, 3.5]], (8, 8), sigma=1.0)
    >>> round(float(img.sum()), 3)                  # ≈ 2πσ² peak
    6.283
    >>> render_spots(np.zeros((0, 2)), (4, 5)).shape
    (4, 5)
    """
    try:
        ny, nx = (int(s) for s in shape)
    except (TypeError, ValueError):
        raise ParameterError(f"shape = {shape!r}; expected (ny, nx) pixels") from None
    if ny < 1 or nx < 1:
        raise ParameterError(f"shape = {shape!r}; expected positive (ny, nx)")
    s = (
        check_positive(diameter, "diameter", "px") / 4.0
        if sigma is None
        else check_positive(sigma, "sigma", "px")
    )
    cut = check_positive(cutoff, "cutoff", "σ")
    try:
        amp = float(peak)
    except (TypeError, ValueError):
        raise ParameterError(f"peak must be a number, got {peak!r}") from None
    if not math.isfinite(amp):
        raise ParameterError(f"peak = {peak!r}; expected a finite number")
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ParameterError(f"points have shape {p.shape}; expected (n, 2) as (x, y) pixels")
    if not np.all(np.isfinite(p)):
        raise ParameterError("points contain NaN or infinite coordinates")
    reach = cut * s
    keep = (
        (p[:, 0] > -reach - 1)
        & (p[:, 0] < nx + reach)
        & (p[:, 1] > -reach - 1)
        & (p[:, 1] < ny + reach)
    )
    p = p[keep]
    if len(p) == 0:
        return np.zeros((ny, nx))
    r = int(math.ceil(reach))
    offsets = np.arange(-r, r + 2)  # window floor(c) - r … floor(c) + r + 1

    def axis_stamps(c: NDArray, n: int) -> tuple[NDArray, NDArray]:
        idx = np.floor(c).astype(np.intp)[:, None] + offsets  # (P, K)
        d = idx - c[:, None]
        g = np.exp(-0.5 * (d / s) ** 2)
        g[(np.abs(d) > reach) | (idx < 0) | (idx >= n)] = 0.0
        return np.clip(idx, 0, n - 1), g

    ix, gx = axis_stamps(p[:, 0], nx)
    iy, gy = axis_stamps(p[:, 1], ny)
    # image = Σ_p gy_p ⊗ gx_p = Gyᵀ Gx with Gy (P × ny), Gx (P × nx) sparse, k entries per row
    k = offsets.size
    ptr = np.arange(0, len(p) * k + 1, k)
    gy_t = scipy.sparse.csc_matrix((gy.ravel(), iy.ravel(), ptr), shape=(ny, len(p)))
    g_x = scipy.sparse.csr_matrix((gx.ravel(), ix.ravel(), ptr), shape=(len(p), nx))
    out = (gy_t @ g_x).toarray()
    if amp != 1.0:
        out *= amp
    return out


def to_uint16(image: ArrayLike, vmax: float | None = None) -> NDArray[np.uint16]:
    """Scale an image to the full 16-bit range and clip.

    Parameters
    ----------
    image : array_like, 2-D
        Intensities (NaN not allowed).
    vmax : float, optional
        Intensity mapped to 65535 (default: the image maximum); values
        below 0 map to 0, above ``vmax`` to 65535.

    Returns
    -------
    ndarray of uint16

    Examples
    --------
    >>> to_uint16([[0.0, 0.5, 1.0, 2.0]], vmax=1.0).tolist()
    [[0, 32768, 65535, 65535]]
    """
    a = np.asarray(image, dtype=float)
    if a.ndim != 2:
        raise ParameterError(f"image has {a.ndim} dimensions; expected a 2-D grey-scale image")
    if not np.all(np.isfinite(a)):
        raise ParameterError("image contains NaN or infinite values")
    top = float(a.max()) if vmax is None and a.size else vmax
    if top is None or not math.isfinite(float(top)) or float(top) <= 0.0:
        raise ParameterError(f"vmax = {top!r}; expected a finite value > 0 (image maximum)")
    scaled = np.rint(np.clip(a / float(top), 0.0, 1.0) * _MAX16)
    return scaled.astype(np.uint16)


def _suffix(path: str | Path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        raise ParameterError(
            f"image file suffix {Path(path).suffix!r} is not supported; "
            f"valid: {', '.join(IMAGE_SUFFIXES)}"
        )
    return suffix


def save_image(path: str | Path, image: ArrayLike) -> Path:
    """Write a 16-bit grey-scale TIFF or PNG (chosen by the suffix) with Pillow.

    Parameters
    ----------
    path : str or Path
        ``.tif``, ``.tiff`` or ``.png``.
    image : array_like, 2-D
        An unsigned or signed integer array with values in 0 … 65535 is
        written as is; a float array is scaled by :func:`to_uint16`.

    Returns
    -------
    Path

    Examples
    --------
    >>> import tempfile, os
    >>> d = tempfile.mkdtemp()
    >>> img = to_uint16(render_spots([[8.0, 6.0]], (12, 16)))
    >>> p = save_image(os.path.join(d, "ref.tif"), img)
    >>> bool((load_image(p) == img).all())
    True
    """
    from PIL import Image

    path = Path(path)
    _suffix(path)
    a = np.asarray(image)
    if a.ndim != 2:
        raise ParameterError(f"image has {a.ndim} dimensions; expected a 2-D grey-scale image")
    if np.issubdtype(a.dtype, np.integer):
        if a.size and (int(a.min()) < 0 or int(a.max()) > _MAX16):
            raise ParameterError(
                f"integer image values span {int(a.min())} … {int(a.max())}; expected 0 … 65535"
            )
        a16 = a.astype(np.uint16)
    else:
        a16 = to_uint16(a)
    Image.fromarray(np.ascontiguousarray(a16)).save(path)
    return path


def load_image(path: str | Path) -> NDArray[np.uint16]:
    """Read a grey-scale TIFF or PNG as a uint16 array ``(ny, nx)``.

    8-bit files are returned with their values unchanged (0 … 255).

    Examples
    --------
    >>> load_image("markers.jpg")
    Traceback (most recent call last):
    ...
    cellase.errors.ParameterError: image file suffix '.jpg' is not supported; valid: .tif, ...
    """
    from PIL import Image

    _suffix(path)
    with Image.open(path) as im:
        mode = im.mode
        if mode not in ("I;16", "I;16B", "I;16L", "I", "L"):
            raise FileFormatError(f"{path}: image mode {mode!r} is not grey-scale (16 or 8 bit)")
        a = np.asarray(im)
    if a.ndim != 2:
        raise FileFormatError(f"{path}: expected a 2-D grey-scale image, got shape {a.shape}")
    if a.size and (int(a.min()) < 0 or int(a.max()) > _MAX16):
        raise FileFormatError(f"{path}: values {int(a.min())} … {int(a.max())} exceed 16 bit")
    return a.astype(np.uint16)
