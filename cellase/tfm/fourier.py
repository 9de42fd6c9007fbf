"""The substrate's Green's function on a pixel grid, in Fourier space.

The pieces of FTTC that only know the substrate model and the grid: the
periodic extension of a field of view (:func:`extend`, :func:`padded_shape`,
:data:`PAD_MODES`), the model's kernels ``A(k)``, ``B(k)`` at the modes of
that grid (:func:`kernel_modes`), a field's spectrum split into longitudinal
and transverse parts (:class:`Spectrum`) and the way back
(:func:`field_from_spectra`), the Tikhonov filter as one real 2 × 2 tensor
per mode (:func:`filter_field`, :func:`filter_tensor`, :func:`apply_tensor`),
the exact aperiodic convolution with the band-limited kernel
(:class:`AperiodicConvolution`, Hockney's embedding) and the forward map
:func:`traction_to_displacement`. The method and its conventions: the module
docstring of :mod:`cellase.tfm.fttc`.

Each piece of work is done once: the kernels at each distinct |k| of the grid
(the rows of −k_y mirror those of +k_y; on a square grid only one triangle of
them is evaluated), the transforms of a zero-padded field without the padding
(:func:`forward`, :func:`inverse`: only the field's rows along x), and the
filter applied to the spectrum directly, a band of modes at a time, rather
than to its two parts. On a default 1086² field of view (2187² FFT grid) the
direct inversion takes 0.5 s of CPU instead of 1.1 s, the same traction to
~1e-13 relative (``tests/test_fttc.py``).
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

__all__ = [
    "PAD_MODES",
    "AperiodicConvolution",
    "Modes",
    "Spectrum",
    "apply_tensor",
    "filter_field",
    "filter_tensor",
    "forward",
    "inverse",
    "kernel_modes",
    "padded_shape",
    "spectrum",
    "traction_to_displacement",
]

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
    py, px = padded_shape(u.shape[1:], pad)
    if pad == "none":
        return u
    ny, nx = u.shape[1:]
    if pad == "reflect":
        return np.pad(u, ((0, 0), (0, ny), (0, nx)), mode="symmetric")
    out = np.zeros((2, py, px))
    out[:, :ny, :nx] = u
    return out


def padded_shape(shape: tuple[int, int], pad: str) -> tuple[int, int]:
    """The periodic grid ``(py, px)`` of :func:`extend` for a field of ``shape`` (ny, nx).

    Examples
    --------
    >>> padded_shape((1086, 1086), "zero"), padded_shape((5, 6), "reflect")
    ((2187, 2187), (10, 12))
    """
    if pad not in PAD_MODES:
        raise ParameterError(f"pad = {pad!r}; expected one of {', '.join(map(repr, PAD_MODES))}")
    ny, nx = shape
    if pad == "none":
        return ny, nx
    if pad == "reflect":
        return 2 * ny, 2 * nx
    return scipy.fft.next_fast_len(2 * ny, real=True), scipy.fft.next_fast_len(2 * nx, real=True)


def forward(u: NDArray, pad: str) -> NDArray:
    """``rfft2(extend(u, pad))`` (2, py, px // 2 + 1), the zero padding never formed.

    With ``pad="zero"`` the rows beyond the field are zero: the transform along
    x runs over the field's ny rows only (then along y over all columns),
    about a quarter less work than :func:`scipy.fft.rfft2` of the padded
    grid, with the same 1-D transforms and so the same values, bit for bit.

    Examples
    --------
    >>> u = np.random.default_rng(0).normal(size=(2, 5, 6))
    >>> bool(np.allclose(forward(u, "zero"), scipy.fft.rfft2(extend(u, "zero"))))
    True
    """
    py, px = padded_shape(u.shape[1:], pad)
    if pad != "zero":
        return scipy.fft.rfft2(extend(u, pad), workers=1)
    f = scipy.fft.rfft(u, n=px, axis=-1, workers=1)
    return scipy.fft.fft(f, n=py, axis=-2, workers=1)


def inverse(f: NDArray, grid: tuple[int, int], shape: tuple[int, int]) -> NDArray:
    """``irfft2(f, s=grid)[..., :ny, :nx]``: only the rows and columns of the field of view.

    The transform along y runs over all columns, the one along x over the ny
    rows kept only (about a quarter less work); the same 1-D transforms and
    normalisation as :func:`scipy.fft.irfft2`, so the same values.

    Examples
    --------
    >>> f = scipy.fft.rfft2(np.random.default_rng(0).normal(size=(2, 10, 12)))
    >>> bool(np.allclose(inverse(f, (10, 12), (5, 6)), scipy.fft.irfft2(f, s=(10, 12))[:, :5, :6]))
    True
    """
    (py, px), (ny, nx) = grid, shape
    g = scipy.fft.ifft(f, n=py, axis=-2, norm="forward", workers=1)[..., :ny, :]
    out = scipy.fft.irfft(g, n=px, axis=-1, norm="forward", workers=1)[..., :nx]
    out *= 1.0 / (py * px)
    return out


@dataclass
class Modes:
    """The rfft modes ``(py, px // 2 + 1)`` of a periodic grid and the model's kernels there.

    From :func:`kernel_modes`; :class:`Spectrum` adds a field's spectrum.
    """

    shape: tuple[int, int]
    kx: NDArray
    ky: NDArray
    A: NDArray
    B: NDArray
    live: NDArray  # modes that are inverted (not k = 0, not Nyquist)
    ex: NDArray  # k̂ (components, broadcast to the spectrum)
    ey: NDArray
    weight: NDArray  # multiplicity of each rfft mode in the full spectrum


def _radial(kx: NDArray, ky: NDArray, kk: NDArray, fn) -> list[NDArray]:
    """``fn(kk)`` (a tuple of arrays) on the k_y ≥ 0 rows ``kk`` of an rfft grid.

    On a square grid (the same k_x and k_y axes) those rows are a symmetric
    matrix of |k|, so only its upper triangle is evaluated.
    """
    m = kk.shape[1]
    if kk.shape[0] != m or not np.array_equal(kx, np.abs(ky[:m])):
        return [np.asarray(v, dtype=float) for v in fn(kk)]
    iu = np.triu_indices(m)
    parts = []
    for v in fn(kk[iu]):
        full = np.empty((m, m))
        full[iu] = v
        full[iu[1], iu[0]] = v
        parts.append(full)
    return parts


def kernel_modes(grid: tuple[int, int], pixel: float, model: Any) -> Modes:
    """The rfft modes of a periodic grid (py, px) and the model's kernels ``A, B`` there.

    |k| is even in k_y, so everything is computed on the rows of k_y ≥ 0 and
    mirrored onto those of −k_y (k̂_y changing sign), and on a square grid the
    kernels, which depend on |k| only, on the upper triangle of those rows: each
    distinct mode evaluated once, the same values as on the whole grid.

    Parameters
    ----------
    grid : (py, px)
        The periodic grid (:func:`padded_shape`).
    pixel : float
        Pixel size Δ [µm].
    model : substrate model
        With ``fourier_kernel(k) -> (A, B)``, a function of |k|.

    Returns
    -------
    Modes
        The k = 0 and Nyquist modes are not ``live`` (their kernels are 0).

    Examples
    --------
    >>> from cellase.substrate import Layer
    >>> m = kernel_modes((8, 8), 1.0, Layer())
    >>> m.A.shape, int(m.live.sum())        # 8 × 5 modes, k = 0 and Nyquist dropped
    ((8, 5), 27)
    """
    py, px = grid
    kx = 2.0 * np.pi * scipy.fft.rfftfreq(px, d=pixel)
    ky = 2.0 * np.pi * scipy.fft.fftfreq(py, d=pixel)
    half = py // 2 + 1  # rows 0 … py // 2: k_y ≥ 0, and the Nyquist row of an even py
    kk = np.hypot(kx[None, :], ky[:half, None])
    live = kk > 0.0
    if px % 2 == 0:
        live[:, -1] = False
    if py % 2 == 0:
        live[-1, :] = False
    safe = np.where(live, kk, 1.0)
    ex, ey = kx[None, :] / safe, ky[:half, None] / safe
    a, b = _radial(kx, ky, safe, model.fourier_kernel)
    a, b = np.where(live, a, 0.0), np.where(live, b, 0.0)

    def mirrored(h: NDArray, sign: float = 1.0) -> NDArray:
        full = np.empty((py,) + h.shape[1:], h.dtype)
        full[:half] = h
        full[half:] = h[py - half : 0 : -1]  # row i holds −k_y of row py − i
        if sign < 0:
            full[half:] *= -1.0
        return full

    weight = np.full((py, len(kx)), 2.0)
    weight[:, 0] = 1.0
    if px % 2 == 0:
        weight[:, -1] = 1.0
    return Modes(
        shape=(py, px),
        kx=kx,
        ky=ky,
        A=mirrored(a),
        B=mirrored(b),
        live=mirrored(live),
        ex=mirrored(ex),
        ey=mirrored(ey, -1.0),
        weight=weight,
    )


@dataclass
class Spectrum(Modes):
    """Longitudinal and transverse parts of a field's spectrum and the kernels there.

    From :func:`spectrum`; arrays on the rfft modes ``(py, px // 2 + 1)``
    of the grid ``shape``.
    """

    lon: NDArray | None = None  # k̂ · f̃ (complex)
    tra: NDArray | None = None  # k̂⊥ · f̃


def spectrum(ext: NDArray, pixel: float, model: Any, *, modes: Modes | None = None) -> Spectrum:
    """The spectrum of a periodic field (2, py, px) and the model's kernels at its modes.

    Parameters
    ----------
    ext : ndarray, shape (2, py, px)
        The field on its periodic grid (:func:`extend`), or its transform
        (2, py, px // 2 + 1) (complex, e.g. from :func:`forward`).
    pixel : float
        Pixel size Δ [µm].
    model : substrate model
        With ``fourier_kernel(k) -> (A, B)``.
    modes : Modes, optional
        :func:`kernel_modes` of the grid, if already computed.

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
    if np.iscomplexobj(ext):
        f = ext
        if modes is None:
            raise ParameterError("a transformed field needs its modes (kernel_modes)")
    else:
        f = scipy.fft.rfft2(ext, workers=1)
        if modes is None:
            modes = kernel_modes(ext.shape[1:], pixel, model)
    ex, ey = modes.ex, modes.ey
    return Spectrum(
        **{k: getattr(modes, k) for k in Modes.__dataclass_fields__},
        lon=ex * f[0] + ey * f[1],
        tra=-ey * f[0] + ex * f[1],
    )


def filter_tensor(modes: Modes, fa: NDArray, fb: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """``(F_xx, F_xy, F_yy)`` of the per-mode tensor ``F = fa k̂k̂ + fb (I − k̂k̂)`` (real).

    ``fa, fb``: the longitudinal and transverse factors on the modes of ``modes``.
    """
    return _tensor(modes.ex, modes.ey, fa, fb)


def _tensor(ex: NDArray, ey: NDArray, fa: NDArray, fb: NDArray) -> tuple[NDArray, ...]:
    exx, eyy = ex * ex, ey * ey
    return fa * exx + fb * eyy, (fa - fb) * (ex * ey), fa * eyy + fb * exx


def apply_tensor(
    f: NDArray, tensor: tuple[NDArray, NDArray, NDArray], out: NDArray | None = None
) -> NDArray:
    """``F f̃`` per mode for a spectrum f (2, py, px // 2 + 1) and :func:`filter_tensor` F.

    The same as splitting f into its longitudinal and transverse parts
    (:func:`spectrum`), scaling them by ``fa``, ``fb`` and recombining them
    (:func:`field_from_spectra`), in fewer passes over the complex arrays.
    """
    kxx, kxy, kyy = tensor
    out = np.empty_like(f) if out is None else out
    np.multiply(f[0], kxx, out=out[0])
    out[0] += f[1] * kxy
    np.multiply(f[0], kxy, out=out[1])
    out[1] += f[1] * kyy
    return out


def filter_field(f: NDArray, modes: Modes, lam2: float) -> NDArray:
    r"""Tikhonov-filtered inverse ``t̃ = (G̃ᵀG̃ + λ²)⁻¹ G̃ᵀ ũ`` of a spectrum f (2, py, px//2+1).

    :func:`apply_tensor` with ``fa = A/(A² + λ²)``, ``fb = B/(B² + λ²)`` (0 on
    the modes that are not ``live``), a band of rows at a time so that the
    tensor never leaves the cache (the same values as on the whole grid).
    """
    out = np.empty_like(f)
    step = max(1, 2**15 // f.shape[-1])
    for r in range(0, f.shape[1], step):
        rows = np.s_[r : r + step]
        a, b, live = modes.A[rows], modes.B[rows], modes.live[rows]
        with np.errstate(invalid="ignore", divide="ignore"):
            fa = np.where(live, a / (a * a + lam2), 0.0)
            fb = np.where(live, b / (b * b + lam2), 0.0)
        tensor = _tensor(modes.ex[rows], modes.ey[rows], fa, fb)
        apply_tensor(f[:, rows], tensor, out=out[:, rows])
    return out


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
        py, px = self.grid
        f = scipy.fft.fft(scipy.fft.rfft(t, n=px, axis=-1, workers=1), n=py, axis=-2, workers=1)
        return inverse(apply_tensor(f, self.kernel), self.grid, self.shape)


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
    return AperiodicConvolution((ny, nx), px, mod, padded_shape((ny, nx), "zero"))(t)
