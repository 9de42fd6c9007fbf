r"""The FA compliance of the Green's-function substrates without the dense matrix.

:class:`~cellase.substrate.HalfSpace` and :class:`~cellase.substrate.Layer`
assemble the FA compliance ``C`` (2n × 2n) densely (:mod:`.analytic`): 32 n²
bytes, 80 GB for the 50,000 FAs of a 203-cell monolayer. :class:`MeshCompliance`
applies the same ``C`` to all FA loads at once in O(n log n) time and O(n)
memory, so that a monolayer can be coupled to its substrate
(:mod:`cellase.coupling`).

What it computes is exactly what the dense path computes
(:meth:`GreenSubstrate.compliance <.analytic.GreenSubstrate.compliance>`):

* **self** blocks: the closed-form patch self compliance;
* **near** pairs (centres closer than ``LINE_RADIUS`` = 10 major semi-axes):
  the exact line integral of the half-space kernel;
* **far** pairs: the 4-point ("moment4") rule on both patches with the
  half-space kernel;
* a **layer** adds ΔG = G_layer − G_half-space, averaged with the 4-point
  rule over both patches, for every pair (self included).

**The split (Ewald).** The half-space kernel ``G = [(1 − ν) I + ν x̂x̂] /
(2πμ r)`` is split into a smooth long-range part and a short-range rest,

.. math::  G_\ell(x) = \frac{1}{2\pi\mu}\Big[(1-\nu)\,I\,\frac{\operatorname{erf}(r/\xi)}{r}
           + \nu\,x x^\mathsf{T}\,\frac{\operatorname{erf}(r/\xi)^3}{r^3}\Big],
           \qquad G_s = G - G_\ell,

``erf(z)/z`` being an even entire function, ``G_ℓ`` is smooth (entire in x)
with scale ξ, and ``G_s`` falls like ``erfc(r/ξ)`` (the cube makes the
anisotropic part smooth at r = 0 too; ``1 − erf³ = erfc (1 + erf + erf²)`` is
evaluated without cancellation). Then

* the **mesh part**: the smooth kernel ``K = G_ℓ (+ ΔG)`` is summed over all
  pairs of the FAs' 4-point-rule points on a regular mesh of spacing h:
  each point's load is spread to its ``order × order`` nearest mesh nodes by
  tensor-product Lagrange interpolation weights, the mesh loads are
  convolved with ``K`` sampled at the mesh offsets (zero-padded FFT, so the
  convolution is aperiodic: no images), and the mesh displacements are
  interpolated back with the same weights — the operator ``Sᵀ K S`` is
  symmetric by construction;
* the **sparse part**: for every pair closer than ``max(10 a, r_s + 2a)``
  (r_s where ``erfc(r/ξ)`` falls below ~1e-9), the exact block minus the mesh
  part's ``G_ℓ`` (self and near pairs), or the 4-point rule with ``G_s``
  (farther pairs), as one sparse symmetric matrix.

The error against the dense path is the mesh interpolation of the smooth
``G_ℓ + ΔG`` (falls like ``(h/ξ)^order``) and the truncation of ``G_s``
(~1e-9 relative); ``benchmarks/monolayer_coupled.py`` and the tests measure
it (defaults: about 2e-10 relative in the FA displacements).

Lengths in µm, forces in nN, compliances in µm/nN.
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.fft as sfft
import scipy.sparse as sp
import scipy.special as sps
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ..errors import GeometryError, ParameterError
from .analytic import LINE_RADIUS, GreenSubstrate, Layer
from .base import BoundSubstrate
from .patches import pair_compliance, patch_points, patch_self_compliance, rotations

__all__ = ["MeshCompliance", "MeshSubstrate", "long_range_kernel", "short_range_kernel"]

#: ``1 − s(z) = erfc z + (2/√π) z e^{−z²} < 1e-9`` from z = 4.8 on: the short-range part
#: is dropped beyond ``SHORT_RANGE_Z ξ``.
SHORT_RANGE_Z = 4.8
_TWO_OVER_SQRT_PI = 2.0 / math.sqrt(math.pi)


def _erf_over(z: NDArray) -> NDArray:
    """``erf(z)/z`` for z ≥ 0, its series below 1e-3 (exact to round-off at 0)."""
    small = z < 1e-3
    zs = np.where(small, 1.0, z)
    z2 = z * z
    return np.where(small, _TWO_OVER_SQRT_PI * (1.0 - z2 / 3.0 + z2 * z2 / 10.0), sps.erf(zs) / zs)


def _cubic_over(z: NDArray) -> NDArray:
    """``s(z)/z³`` for z ≥ 0, ``s(z) = erf z − (2/√π) z e^{−z²}`` (series below 0.1)."""
    small = z < 0.1
    zs = np.where(small, 1.0, z)
    direct = (sps.erf(zs) - _TWO_OVER_SQRT_PI * zs * np.exp(-zs * zs)) / zs**3
    z2 = z * z
    # s(z) = (4/√π) Σ (−1)ⁿ z^(2n+3) / (n! (2n + 3))
    series = (
        2.0
        * _TWO_OVER_SQRT_PI
        * (1.0 / 3.0 - z2 * (1.0 / 5.0 - z2 * (1.0 / 14.0 - z2 * (1.0 / 54.0 - z2 / 264.0))))
    )
    return np.where(small, series, direct)


def _assemble(iso: NDArray, t: NDArray, dx: NDArray) -> NDArray:
    """``iso I + t x xᵀ`` (…, 2, 2)."""
    out = np.empty(dx.shape[:-1] + (2, 2))
    out[..., 0, 0] = iso + t * dx[..., 0] ** 2
    out[..., 1, 1] = iso + t * dx[..., 1] ** 2
    out[..., 0, 1] = out[..., 1, 0] = t * dx[..., 0] * dx[..., 1]
    return out


def long_range_kernel(dx: NDArray, mu: float, nu: float, xi: float) -> NDArray:
    """The smooth long-range part ``G_ℓ`` (…, 2, 2) [µm/nN] of the Cerruti kernel at offsets dx.

    Finite and smooth everywhere (module docstring); ``G_ℓ → G`` for r ≫ ξ.

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.substrate.cerruti import cerruti_kernel
    >>> far = np.array([60.0, 0.0])
    >>> g, g_l = cerruti_kernel(far, 2.332, 0.4993), long_range_kernel(far, 2.332, 0.4993, 3.0)
    >>> bool(np.allclose(g_l, g, rtol=1e-12))
    True
    >>> long_range_kernel(np.zeros(2), 2.332, 0.4993, 3.0).round(5).tolist()   # finite at r = 0
    [[0.01285, 0.0], [0.0, 0.01285]]
    """
    r = np.hypot(dx[..., 0], dx[..., 1])
    z = r / xi
    c = 1.0 / (2.0 * np.pi * mu)
    return _assemble(c * (1.0 - nu) * _erf_over(z) / xi, c * nu * _cubic_over(z) / xi**3, dx)


def short_range_kernel(dx: NDArray, mu: float, nu: float, xi: float) -> NDArray:
    """``G_s = G − G_ℓ`` (…, 2, 2) [µm/nN] at offsets dx, r > 0; falls like ``z e^{−z²}``, z = r/ξ.

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.substrate.cerruti import cerruti_kernel
    >>> x = np.array([1.5, 0.5])
    >>> g = long_range_kernel(x, 2.332, 0.4993, 3.0) + short_range_kernel(x, 2.332, 0.4993, 3.0)
    >>> bool(np.allclose(g, cerruti_kernel(x, 2.332, 0.4993), rtol=1e-14))
    True
    """
    r = np.hypot(dx[..., 0], dx[..., 1])
    z = r / xi
    ec = sps.erfc(z)
    c = 1.0 / (2.0 * np.pi * mu)
    rest = ec + _TWO_OVER_SQRT_PI * z * np.exp(-z * z)  # 1 − s(z)
    return _assemble(c * (1.0 - nu) * ec / r, c * nu * rest / r**3, dx)


def _lagrange_weights(t: NDArray, order: int) -> NDArray:
    """Lagrange basis of nodes 0 … order−1 at t (m,) → (m, order)."""
    out = np.ones((len(t), order))
    for j in range(order):
        for m in range(order):
            if m != j:
                out[:, j] *= (t - m) / (j - m)
    return out


class MeshCompliance:
    """The FA compliance of a HalfSpace or Layer applied matrix-free (module docstring).

    Parameters
    ----------
    model : HalfSpace or Layer
        The substrate.
    positions : array_like, shape (n, 2)
        FA patch centres [µm].
    angles : array_like, shape (n,)
        Major-axis angles of the patches [rad].
    xi : float
        Split length ξ [µm] (default 6: the sparse part holds the pairs
        closer than ``4.8 ξ + 2a`` = 30.8 µm).
    spacing : float, optional
        Mesh spacing h [µm] (default ξ / 6).
    order : int
        Interpolation points per direction (default 14). At the defaults
        the FA displacements are within ~2e-10 (relative to the largest) of
        the dense path's; order 10 gives ~1e-8 at the same cost (the FFTs
        dominate), h = ξ/5 ~2e-9 (``benchmarks/monolayer_coupled.py``).
    workers : int, optional
        Threads of the FFTs (scipy.fft; default 1).

    Attributes
    ----------
    near : scipy.sparse.csr_matrix
        The sparse part (2n × 2n) [µm/nN].
    mesh_shape : tuple of int
        Mesh nodes per direction.
    setup_time : dict
        Seconds of the set-up's parts (``pairs``, ``exact``, ``mesh``).

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.substrate import Layer
    >>> rng = np.random.default_rng(0)
    >>> pos = rng.uniform(-30.0, 30.0, (40, 2))
    >>> ang = rng.uniform(0.0, np.pi, 40)
    >>> op = MeshCompliance(Layer(), pos, ang)
    >>> dense = Layer().bind(pos, ang).compliance()
    >>> f = rng.normal(size=80)
    >>> err = np.abs(op.matvec(f) - dense @ f).max() / np.abs(dense @ f).max()
    >>> bool(err < 1e-6)
    True
    """

    def __init__(
        self,
        model,
        positions: ArrayLike,
        angles: ArrayLike,
        *,
        xi: float = 6.0,
        spacing: float | None = None,
        order: int = 14,
        workers: int | None = None,
    ):
        pos = np.asarray(positions, dtype=float)
        ang = np.asarray(angles, dtype=float)
        if pos.ndim != 2 or pos.shape[1] != 2 or len(pos) == 0 or ang.shape != (len(pos),):
            raise ParameterError(
                f"positions {pos.shape} and angles {ang.shape}: expected (n, 2) and (n,), n >= 1"
            )
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(ang))):
            raise ParameterError("positions and angles must be finite")
        if not (isinstance(order, int) and 2 <= order <= 16 and order % 2 == 0):
            raise ParameterError(f"order = {order!r}; expected an even integer in [2, 16]")
        self.model = model
        self.positions = pos
        self.angles = ang
        a, b = model.semi_axes
        self._a, self._b = a, b
        near_r = LINE_RADIUS * a
        self.xi = float(xi)
        if not self.xi > 0:
            raise ParameterError(f"xi = {xi!r} µm; expected > 0")
        self.spacing = float(spacing) if spacing is not None else self.xi / 6.0
        if not self.spacing > 0:
            raise ParameterError(f"spacing = {spacing!r} µm; expected > 0")
        self.order = order
        self.workers = workers
        self.setup_time: dict[str, float] = {}
        self._points, self._w = patch_points(pos, ang, a, b, "moment4")  # (n, 4, 2), (4,)
        t0 = time.perf_counter()
        self._build_mesh()
        self.setup_time["mesh"] = time.perf_counter() - t0
        self.near = self._build_near(max(near_r, SHORT_RANGE_Z * self.xi + 2.0 * a))

    @property
    def n_fa(self) -> int:
        """Number of FAs."""
        return len(self.positions)

    @property
    def shape(self) -> tuple[int, int]:
        """(2n, 2n)."""
        return (2 * self.n_fa, 2 * self.n_fa)

    # -- mesh part ---------------------------------------------------------------------
    def _build_mesh(self) -> None:
        h, p = self.spacing, self.order
        pts = self._points.reshape(-1, 2)
        lo = pts.min(axis=0) - p * h
        hi = pts.max(axis=0) + p * h
        dims = np.ceil((hi - lo) / h).astype(int) + 1
        self.mesh_shape = (int(dims[0]), int(dims[1]))
        self._origin = lo
        s = (pts - lo) / h
        base = np.floor(s).astype(np.int64) - (p // 2 - 1)
        t = s - base
        wx = _lagrange_weights(t[:, 0], p)  # (m, p)
        wy = _lagrange_weights(t[:, 1], p)
        ix = base[:, 0, None] + np.arange(p)  # (m, p)
        iy = base[:, 1, None] + np.arange(p)
        node = (ix[:, :, None] * dims[1] + iy[:, None, :]).reshape(len(pts), -1)
        wt = (wx[:, :, None] * wy[:, None, :]).reshape(len(pts), -1)
        wt *= np.tile(self._w, self.n_fa)[:, None]
        fa = np.repeat(np.arange(self.n_fa), len(self._w))
        self._spread = sp.csr_matrix(
            (wt.ravel(), (node.ravel(), np.repeat(fa, p * p))),
            shape=(int(dims[0] * dims[1]), self.n_fa),
        )
        self._gather = self._spread.T.tocsr()
        fft_shape = tuple(sfft.next_fast_len(2 * int(d) - 1, real=True) for d in dims)
        self._fft_shape = fft_shape
        ox = np.arange(fft_shape[0])
        oy = np.arange(fft_shape[1])
        ox = np.where(ox < fft_shape[0] // 2 + 1, ox, ox - fft_shape[0]) * h
        oy = np.where(oy < fft_shape[1] // 2 + 1, oy, oy - fft_shape[1]) * h
        kx = np.empty((3,) + fft_shape[:1] + (fft_shape[1] // 2 + 1,), dtype=complex)
        for rows in range(0, fft_shape[0], 256):  # the kernel in slabs (memory)
            d = np.stack(np.broadcast_arrays(ox[rows : rows + 256, None], oy[None, :]), axis=-1)
            kern = self._smooth_kernel(d)
            if rows == 0:
                full = np.empty((3,) + fft_shape)
            full[0, rows : rows + 256] = kern[..., 0, 0]
            full[1, rows : rows + 256] = kern[..., 0, 1]
            full[2, rows : rows + 256] = kern[..., 1, 1]
        for c in range(3):
            kx[c] = sfft.rfft2(full[c], workers=self.workers)
        self._kernel_hat = kx

    def _smooth_kernel(self, d: NDArray) -> NDArray:
        m = self.model
        k = long_range_kernel(d, m.mu, m.nu, self.xi)
        if isinstance(m, Layer):
            k += m.correction(d)
        return k

    def _mesh_apply(self, f: NDArray) -> NDArray:
        """Mesh part: (n, 2) loads → (n, 2) displacements."""
        dims, shp = self.mesh_shape, self._fft_shape
        fx = (self._spread @ f[:, 0]).reshape(dims)
        fy = (self._spread @ f[:, 1]).reshape(dims)
        hx = sfft.rfft2(fx, s=shp, workers=self.workers)
        hy = sfft.rfft2(fy, s=shp, workers=self.workers)
        kxx, kxy, kyy = self._kernel_hat
        ux = sfft.irfft2(kxx * hx + kxy * hy, s=shp, workers=self.workers)[: dims[0], : dims[1]]
        uy = sfft.irfft2(kxy * hx + kyy * hy, s=shp, workers=self.workers)[: dims[0], : dims[1]]
        out = np.empty_like(f)
        out[:, 0] = self._gather @ ux.ravel()
        out[:, 1] = self._gather @ uy.ravel()
        return out

    # -- sparse part -------------------------------------------------------------------
    def _point_sum(self, kern, i: NDArray, j: NDArray) -> NDArray:
        """Σ_pq w_p w_q kern(x_ip − x_jq) for pairs (i, j) → (P, 2, 2)."""
        w = self._w
        out = np.zeros((len(i), 2, 2))
        for s in range(0, len(i), 4096):
            ii, jj = i[s : s + 4096], j[s : s + 4096]
            dx = self._points[ii][:, :, None, :] - self._points[jj][:, None, :, :]
            out[s : s + 4096] = np.einsum("p,q,npqij->nij", w, w, kern(dx))
        return out

    def _build_near(self, radius: float) -> sp.csr_matrix:
        m = self.model
        mu, nu, xi = m.mu, m.nu, self.xi
        a, b = self._a, self._b
        n = self.n_fa
        t0 = time.perf_counter()
        pairs = cKDTree(self.positions).query_pairs(radius, output_type="ndarray")
        i, j = pairs[:, 0], pairs[:, 1]
        dist = np.linalg.norm(self.positions[j] - self.positions[i], axis=1)
        self.setup_time["pairs"] = time.perf_counter() - t0
        t0 = time.perf_counter()

        def g_long(dx):
            return long_range_kernel(dx, mu, nu, xi)

        def g_short(dx):
            return short_range_kernel(dx, mu, nu, xi)

        blocks = np.empty((len(i), 2, 2))
        close = dist < LINE_RADIUS * a
        ci = np.flatnonzero(close)
        pos, ang = self.positions, self.angles
        for s in range(0, len(ci), 256):
            k = ci[s : s + 256]
            blocks[k] = pair_compliance(pos[i[k]], ang[i[k]], pos[j[k]], ang[j[k]], a, b, mu, nu)
        blocks[ci] -= self._point_sum(g_long, i[ci], j[ci])
        fi = np.flatnonzero(~close)
        blocks[fi] = self._point_sum(g_short, i[fi], j[fi])
        diag = np.arange(n)
        self_blocks = self._half_space_self() - self._point_sum(g_long, diag, diag)
        self.setup_time["exact"] = time.perf_counter() - t0
        rows = np.concatenate([i, j, diag])
        cols = np.concatenate([j, i, diag])
        data = np.concatenate([blocks, blocks.transpose(0, 2, 1), self_blocks])
        self.n_pairs = int(len(i))
        return _block_csr(rows, cols, data, n)

    # -- application -------------------------------------------------------------------
    def matvec(self, loads: ArrayLike) -> NDArray[np.float64]:
        """FA displacements ``C f`` [µm] of FA loads f [nN], (2n,) or (n, 2) → same shape."""
        f = np.asarray(loads, dtype=float)
        flat = f.shape == (2 * self.n_fa,)
        if not flat and f.shape != (self.n_fa, 2):
            raise ParameterError(
                f"loads has shape {f.shape}; expected ({2 * self.n_fa},) or ({self.n_fa}, 2)"
            )
        f2 = f.reshape(-1, 2)
        u = self._mesh_apply(f2) + (self.near @ f2.ravel()).reshape(-1, 2)
        return u.ravel() if flat else u

    def _half_space_self(self) -> NDArray[np.float64]:
        """The closed-form half-space self blocks of the patches (n, 2, 2) [µm/nN]."""
        rot = rotations(self.angles)
        local = patch_self_compliance(self._a, self._b, self.model.mu, self.model.nu)
        return rot @ local @ rot.transpose(0, 2, 1)

    def diagonal_blocks(self) -> NDArray[np.float64]:
        """The exact self blocks ``C_kk`` (n, 2, 2) [µm/nN] (the dense path's diagonal)."""
        out = self._half_space_self()
        if isinstance(self.model, Layer):
            diag = np.arange(self.n_fa)
            out += self._point_sum(self.model.correction, diag, diag)
        return out

    def aslinearoperator(self):
        """This operator as a :class:`scipy.sparse.linalg.LinearOperator` on (2n,) vectors."""
        from scipy.sparse.linalg import LinearOperator

        return LinearOperator(self.shape, matvec=self.matvec, rmatvec=self.matvec, dtype=float)


def _block_csr(rows: NDArray, cols: NDArray, data: NDArray, n: int) -> sp.csr_matrix:
    """CSR (2n × 2n) from 2 × 2 blocks at block positions (rows, cols)."""
    r = (2 * rows[:, None, None] + np.arange(2)[None, :, None]).repeat(2, axis=2)
    c = (2 * cols[:, None, None] + np.arange(2)[None, None, :]).repeat(2, axis=1)
    return sp.csr_matrix((data.ravel(), (r.ravel(), c.ravel())), shape=(2 * n, 2 * n))


#: Relative residual of the conjugate-gradient solves ``C t = u`` of :class:`MeshSubstrate`.
SOLVE_RTOL = 1e-12


class MeshSubstrate(BoundSubstrate):
    """A HalfSpace or Layer bound to FAs with the matrix-free compliance (:class:`MeshCompliance`).

    The same substrate as ``model.bind(...)`` (:class:`~.analytic.GreenSubstrate`)
    without its dense (2n × 2n) matrices: the compliance is applied by
    :attr:`operator`, the FA forces at displacements u need ``C⁻¹ u``,
    solved by conjugate gradients preconditioned with the exact 2 × 2 self
    blocks (:data:`SOLVE_RTOL`). For monolayers (tens of thousands of FAs);
    :func:`cellase.couple` uses it through ``method="krylov"``.

    Parameters
    ----------
    model : HalfSpace or Layer
    positions, orientations, area_strain
        As for :meth:`~.base.SubstrateModel.bind`.
    **mesh
        Keyword arguments of :class:`MeshCompliance` (``xi``, ``spacing``,
        ``order``, ``workers``).

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.substrate import Layer
    >>> pos = [[0.0, 0.0], [5.0, 0.0], [0.0, 7.0]]
    >>> sub = MeshSubstrate(Layer(), pos, [0.0, 0.5, 1.0])
    >>> dense = Layer().bind(pos, [0.0, 0.5, 1.0])
    >>> u = [[0.1, 0.0], [0.0, -0.05], [0.02, 0.02]]
    >>> bool(np.allclose(sub.forces(u), dense.forces(u), rtol=1e-6, atol=1e-9))
    True
    """

    linear = True

    def __init__(self, model, positions, orientations=None, area_strain=0.0, **mesh):
        super().__init__(model, positions, orientations, area_strain)
        self.operator = MeshCompliance(model, self.positions, self.angles, **mesh)
        blocks = self.operator.diagonal_blocks()
        self.self_stiffness = np.linalg.inv(blocks)  # (n, 2, 2): the local FA self-stiffness
        self.n_solve_iterations = 0
        self._last: tuple[bytes, NDArray] | None = None  # (u, C⁻¹ u) of the last solve
        self._green: GreenSubstrate | None = None  # the dense path, for the surface field only

    def apply_self_stiffness(self, v: NDArray) -> NDArray[np.float64]:
        """``W v`` with W the block diagonal of the self stiffnesses (2n,) → (2n,)."""
        return np.einsum("nij,nj->ni", self.self_stiffness, v.reshape(-1, 2)).ravel()

    def loads_at(self, u: ArrayLike, guess: ArrayLike | None = None) -> NDArray[np.float64]:
        """FA loads t = C⁻¹ u (n, 2) [nN] giving FA displacements u [µm] (CG solve).

        ``guess``: loads to start from (default ``W u``); close loads (e.g. those
        of a coupled solve) leave CG only their small correction to do. The
        last solve is kept, so ``forces(u)`` and ``energy(u)`` at the same u
        cost one solve.
        """
        from scipy.sparse.linalg import LinearOperator, cg

        uu = self.fa_vectors(u, "u").ravel()
        if not np.any(uu):
            return np.zeros((self.n_fa, 2))
        if self._last is not None and self._last[0] == uu.tobytes():
            return self._last[1].copy()
        n2 = 2 * self.n_fa
        prec = LinearOperator((n2, n2), matvec=self.apply_self_stiffness, dtype=float)
        count = [0]

        def cb(_):
            count[0] += 1

        t, info = cg(
            self.operator.aslinearoperator(),
            uu,
            x0=self.apply_self_stiffness(uu)
            if guess is None
            else np.asarray(guess, dtype=float).reshape(-1),
            rtol=SOLVE_RTOL,
            atol=0.0,
            maxiter=10 * n2,
            M=prec,
            callback=cb,
        )
        self.n_solve_iterations += count[0]
        if info != 0:
            raise GeometryError(
                f"the FA compliance solve of {self!r} did not converge in {info} iterations"
            )
        self._last = (uu.tobytes(), t.reshape(-1, 2))
        return t.reshape(-1, 2).copy()

    def forces(self, u: ArrayLike) -> NDArray[np.float64]:
        return -self.loads_at(u)

    def stiffness(self, u: ArrayLike | None = None) -> NDArray[np.float64]:
        raise ParameterError(
            f"{type(self).__name__} never forms the dense (2n x 2n) stiffness of its {self.n_fa} "
            "FAs; use forces(u), fa_displacements(loads) or .operator, or model.bind(...) "
            "for the dense matrices"
        )

    def compliance(self, u: ArrayLike | None = None) -> NDArray[np.float64]:
        raise ParameterError(
            f"{type(self).__name__} never forms the dense (2n x 2n) compliance; "
            "use .operator.matvec (or model.bind(...) for the dense matrix)"
        )

    def energy(self, u: ArrayLike) -> float:
        uu = self.fa_vectors(u, "u")
        return 0.5 * float(np.sum(uu * self.loads_at(uu)))

    def fa_displacements(self, loads: ArrayLike) -> NDArray[np.float64]:
        return self.operator.matvec(self.fa_vectors(loads, "loads"))

    def fa_loads(self, loads=None, u=None) -> NDArray[np.float64]:
        if (loads is None) == (u is None):
            raise ParameterError(
                "give exactly one of loads (FA forces, nN) or u (FA displacements)"
            )
        return self.fa_vectors(loads, "loads") if loads is not None else self.loads_at(u)

    def surface_displacement(self, points, loads=None, *, u=None, include_prestretch=False):
        """Surface displacement [µm] at reference points (..., 2), as the dense path's.

        Same tiered patch rules as :meth:`.analytic.GreenSubstrate.surface_displacement`
        (cost ~40 ns per (point, FA) pair).
        """
        if self._green is None:  # its compliance is never assembled: the loads are given
            self._green = GreenSubstrate(self.model, self.positions, self.angles, self.prestretch)
        return self._green.surface_displacement(
            points, self.fa_loads(loads, u), include_prestretch=include_prestretch
        )
