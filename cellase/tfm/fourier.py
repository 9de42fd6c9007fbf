"""The substrate's Green's function on a pixel grid, in Fourier space.

The pieces of FTTC that only know the substrate model and the grid: the
periodic extension of a field of view (:func:`extend`, :data:`PAD_MODES`),
its spectrum split into longitudinal and transverse parts with the kernels
``A(k)``, ``B(k)`` of the model at each mode (:class:`Spectrum`), the way
back (:func:`field_from_spectra`), the exact aperiodic convolution with the
band-limited kernel (:class:`AperiodicConvolution`, Hockney's embedding)
and the forward map :func:`traction_to_displacement`. The method and its
conventions: the module docstring of :mod:`cellase.tfm.fttc`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.fft
from numpy.typing import ArrayLike, NDArray

from ..errors import ParameterError
from .traction import check_field, check_pixel

__all__ = ["PAD_MODES", "AperiodicConvolution", "Spectrum", "traction_to_displacement"]

#: Ways to extend the field of view to a periodic grid (module docstring of
#: :mod:`cellase.tfm.fttc`).
PAD_MODES = ("zero", "reflect", "none")


# -- the substrate model -------------------------------------------------------------------


def check_model(model: Any) -> Any:
    """The substrate model of FTTC: ``Layer()`` for None, else one with a Fourier kernel.

    Parameters
    ----------
    model : substrate model or None
        Anything with ``fourier_kernel(k) -> (A, B)``.

    Returns
    -------
    The model (a new :class:`~cellase.substrate.Layer` for None).

    Raises
    ------
    ParameterError
        ``model`` has no callable ``fourier_kernel``.

    Examples
    --------
    >>> type(check_model(None)).__name__
    'Layer'
    """
    if model is None:
        from ..substrate import Layer

        return Layer()
    if not callable(getattr(model, "fourier_kernel", None)):
        raise ParameterError(
            f"model = {model!r} has no Fourier kernel; FTTC needs a linear substrate model "
            "with fourier_kernel(k), e.g. cellase.substrate.Layer() or HalfSpace()"
        )
    return model


# -- spectra -------------------------------------------------------------------------------


def extend(u: NDArray, pad: str) -> NDArray:
    """The field extended to the periodic grid of the FFT.

    Parameters
    ----------
    u : ndarray, shape (2, ny, nx)
    pad : {"zero", "reflect", "none"}
        ``"zero"``: embedded in zeros on a fast FFT length ≥ 2n per axis;
        ``"reflect"``: its mirror images, period 2n; ``"none"``: ``u`` itself
        (module docstring of :mod:`cellase.tfm.fttc`, "Field of view").

    Returns
    -------
    ndarray, shape (2, py, px)

    Examples
    --------
    >>> extend(np.ones((2, 5, 6)), "zero").shape, extend(np.ones((2, 5, 6)), "reflect").shape
    ((2, 10, 12), (2, 10, 12))
    """
    if pad not in PAD_MODES:
        raise ParameterError(f"pad = {pad!r}; expected one of {', '.join(map(repr, PAD_MODES))}")
    if pad == "none":
        return u
    ny, nx = u.shape[1:]
    if pad == "reflect":
        return np.pad(u, ((0, 0), (0, ny), (0, nx)), mode="symmetric")
    py, px = scipy.fft.next_fast_len(2 * ny, real=True), scipy.fft.next_fast_len(2 * nx, real=True)
    out = np.zeros((2, py, px))
    out[:, :ny, :nx] = u
    return out


@dataclass
class Spectrum:
    """Longitudinal and transverse parts of a field's spectrum and the kernels there.

    From :func:`spectrum`; arrays on the rfft modes ``(py, px // 2 + 1)``
    of the grid ``shape``.
    """

    shape: tuple[int, int]
    kx: NDArray
    ky: NDArray
    A: NDArray
    B: NDArray
    live: NDArray  # modes that are inverted (not k = 0, not Nyquist)
    ex: NDArray  # k̂ (components, broadcast to the spectrum)
    ey: NDArray
    lon: NDArray  # k̂ · f̃ (complex)
    tra: NDArray  # k̂⊥ · f̃
    weight: NDArray  # multiplicity of each rfft mode in the full spectrum


def spectrum(ext: NDArray, pixel: float, model: Any) -> Spectrum:
    """The spectrum of a periodic field (2, py, px) and the model's kernels at its modes.

    Parameters
    ----------
    ext : ndarray, shape (2, py, px)
        The field on its periodic grid (:func:`extend`).
    pixel : float
        Pixel size Δ [µm].
    model : substrate model
        With ``fourier_kernel(k) -> (A, B)``.

    Returns
    -------
    Spectrum
        The k = 0 and Nyquist modes are not ``live`` (their kernels are 0).

    Examples
    --------
    >>> from cellase.substrate import Layer
    >>> spec = spectrum(np.zeros((2, 8, 8)), 1.0, Layer())
    >>> spec.lon.shape, int(spec.live.sum())        # 8 × 5 modes, k = 0 and Nyquist dropped
    ((8, 5), 27)
    """
    py, px = ext.shape[1:]
    f = scipy.fft.rfft2(ext, workers=1)
    kx = 2.0 * np.pi * scipy.fft.rfftfreq(px, d=pixel)
    ky = 2.0 * np.pi * scipy.fft.fftfreq(py, d=pixel)
    kk = np.hypot(kx[None, :], ky[:, None])
    live = kk > 0.0
    if px % 2 == 0:
        live[:, -1] = False
    if py % 2 == 0:
        live[py // 2, :] = False
    safe = np.where(live, kk, 1.0)
    ex, ey = kx[None, :] / safe, ky[:, None] / safe
    a, b = model.fourier_kernel(safe)
    weight = np.full(kk.shape, 2.0)
    weight[:, 0] = 1.0
    if px % 2 == 0:
        weight[:, -1] = 1.0
    return Spectrum(
        shape=(py, px),
        kx=kx,
        ky=ky,
        A=np.where(live, a, 0.0),
        B=np.where(live, b, 0.0),
        live=live,
        ex=ex,
        ey=ey,
        lon=ex * f[0] + ey * f[1],
        tra=-ey * f[0] + ex * f[1],
        weight=weight,
    )


def field_from_spectra(spec: Spectrum, lon: NDArray, tra: NDArray) -> NDArray:
    """The real field (2, py, px) of longitudinal and transverse spectra.

    The inverse of the split of :func:`spectrum`: ``f̃ = k̂ lon + k̂⊥ tra``.

    Parameters
    ----------
    spec : Spectrum
        Gives the grid and k̂.
    lon, tra : ndarray, complex
        Spectra on the rfft modes of ``spec``.

    Returns
    -------
    ndarray, shape (2, py, px)
    """
    ex, ey = spec.ex, spec.ey
    ft = np.stack([ex * lon - ey * tra, ey * lon + ex * tra])
    return scipy.fft.irfft2(ft, s=spec.shape, workers=1)


# -- the aperiodic convolution and the forward map -----------------------------------------


class AperiodicConvolution:
    """The exact (aperiodic) discrete convolution ``u = g * t`` from a grid onto itself.

    The band-limited discrete kernel ``g`` (the inverse DFT of G̃ sampled on a
    grid of period Q ≥ n + reach, so its periodic images are negligible:
    Q = n + max(n, min(3n, 8h/Δ)); a half-space's 1/r tail is cut at 3n) is
    taken at the offsets |d| < n and embedded in a 2n grid, whose FFT then
    gives the aperiodic convolution of a field on the n grid exactly
    (Hockney's embedding). On the Nyquist lines of the Q grid the xy coupling
    is taken as zero (the mean of its values at ±k_N).

    Parameters
    ----------
    shape : (ny, nx)
        The grid of the traction and of the displacement.
    pixel : float
        Pixel size Δ [µm].
    model : substrate model
        With ``fourier_kernel(k)`` (and ``thickness`` [µm] for a layer).
    grid : (py, px)
        The embedding grid, at least ``(2 ny − 1, 2 nx − 1)``.

    Examples
    --------
    >>> from cellase.substrate import Layer
    >>> op = AperiodicConvolution((8, 8), 1.0, Layer(), (16, 16))
    >>> op(np.zeros((2, 8, 8))).shape                  # u [µm] of t [kPa]
    (2, 8, 8)
    """

    def __init__(self, shape: tuple[int, int], pixel: float, model, grid: tuple[int, int]):
        ny, nx = shape
        h = getattr(model, "thickness", None)
        q = []
        for n in (ny, nx):
            reach = 3 * n if h is None else min(3 * n, math.ceil(8.0 * float(h) / pixel))
            q.append(scipy.fft.next_fast_len(n + max(n, reach), real=True))
        qy, qx = q
        kx = 2.0 * np.pi * scipy.fft.rfftfreq(qx, d=pixel)
        ky = 2.0 * np.pi * scipy.fft.fftfreq(qy, d=pixel)
        kk = np.hypot(kx[None, :], ky[:, None])
        safe = np.where(kk > 0.0, kk, 1.0)
        ex, ey = kx[None, :] / safe, ky[:, None] / safe
        a, b = model.fourier_kernel(safe)
        a0, b0 = (float(v) for v in model.fourier_kernel(0.0))
        zero = kk == 0.0
        a = np.where(zero, a0 if math.isfinite(a0) else 0.0, a)
        b = np.where(zero, b0 if math.isfinite(b0) else 0.0, b)
        cxy = (a - b) * ex * ey
        if qx % 2 == 0:
            cxy[:, -1] = 0.0
        if qy % 2 == 0:
            cxy[qy // 2, :] = 0.0
        g = scipy.fft.irfft2(
            np.stack([b + (a - b) * ex * ex, cxy, b + (a - b) * ey * ey]), s=(qy, qx), workers=1
        )
        py, px = grid
        dy = np.arange(-(ny - 1), ny)
        dx = np.arange(-(nx - 1), nx)
        emb = np.zeros((3, py, px))
        rows, cols = (dy % py)[:, None], (dx % px)[None, :]
        emb[:, rows, cols] = g[:, (dy % qy)[:, None], (dx % qx)[None, :]]
        self.kernel = scipy.fft.rfft2(emb, workers=1).real  # g is even: its DFT is real
        self.shape = shape
        self.grid = grid

    def __call__(self, t: NDArray) -> NDArray:
        ny, nx = self.shape
        e = np.zeros((2,) + self.grid)
        e[:, :ny, :nx] = t
        f = scipy.fft.rfft2(e, workers=1)
        gxx, gxy, gyy = self.kernel
        out = np.stack([gxx * f[0] + gxy * f[1], gxy * f[0] + gyy * f[1]])
        return scipy.fft.irfft2(out, s=self.grid, workers=1)[:, :ny, :nx]


def traction_to_displacement(
    traction: ArrayLike, pixel_um: float, model=None, *, periodic: bool = False
) -> NDArray[np.float64]:
    """The surface displacement (2, ny, nx) [µm] of a traction field on a grid (forward FTTC).

    Parameters
    ----------
    traction : array_like, shape (2, ny, nx)
        ``t_x, t_y`` [kPa], zero outside the grid.
    pixel_um : float
        Pixel size [µm].
    model : substrate model, optional
        Anything with ``fourier_kernel(k)``; default ``Layer()`` (SPEC §5).
    periodic : bool
        False (default): the aperiodic convolution with the band-limited
        kernel (the traction is zero outside the grid; the model that
        ``fttc(..., support=...)`` inverts). True: the periodic convolution
        on the grid itself, ``ũ = G̃ t̃`` per DFT mode with the k = 0 and
        Nyquist modes dropped (what ``fttc(..., pad="none")`` inverts
        exactly).

    Examples
    --------
    >>> import numpy as np
    >>> t = np.zeros((2, 16, 16)); t[0, 8, 6], t[0, 8, 10] = 1.0, -1.0
    >>> u = traction_to_displacement(t, 1.0)
    >>> bool(u[0, 8, 6] > 0 > u[0, 8, 10])          # the pulled points move inwards
    True
    """
    px = check_pixel(pixel_um)
    t = check_field(traction, "traction", "kPa")
    mod = check_model(model)
    ny, nx = t.shape[1:]
    if periodic:
        spec = spectrum(t, px, mod)
        return field_from_spectra(spec, spec.A * spec.lon, spec.B * spec.tra)
    grid = extend(t, "zero").shape[1:]
    return AperiodicConvolution((ny, nx), px, mod, grid)(t)
