r"""The finite-element substrate block (SPEC §5): :class:`FEBlock`.

**Status.** Small-strain linear elasticity of the block with rigid elliptic
FA patches, condensed to the dense FA stiffness. The nearly incompressible
neo-Hookean material, the Newton solve and the 10 % equibiaxial pre-stretch
(SPEC §5, issue 5 item 4) are not implemented yet: ``area_strain != 0`` and
``material="neo-hookean"`` raise :class:`NotImplementedError`.

Geometry and mesh
-----------------
The block is ``size × size × thickness`` (1000 × 1000 × 100 µm), top surface
``z = 0``, bottom ``z = −thickness``, centred laterally at ``center`` (default:
the centre of the FA bounding box). Lateral faces and the bottom are fixed.
The mesh is a hexahedral tensor mesh (``skfem.MeshHex.init_tensor``): along x
and y the *fine set* is the union of the FAs' patch extents (the bounding box
of each rotated ellipse) plus ``margin``, meshed uniformly with spacing ≤ h;
the element size then grows geometrically with ratio ``growth`` away from it
(symmetrically in gaps between two fine intervals, capped at ``h_max``). In z
the first element below the surface has size h and the sizes grow by
``growth`` towards the bottom. FAs far apart in x *and* y thus get separate
fine clusters, but a tensor mesh carries every fine x line through the whole
y range: the DOF count grows like (fine extent / h)² for a spread-out FA set.

Element: Q1 with selective reduced integration (≡ B-bar)
-------------------------------------------------------
Trilinear hexahedra (Hex1). The bilinear form is split as
``2μ dev ε(u) : dev ε(v) + κ div u div v``; the deviatoric part is
integrated exactly (2 × 2 × 2 Gauss), the volumetric part with the element
centre point. On the axis-parallel boxes of a tensor mesh this is exactly
the B-bar method with a constant dilatation per element (the mean of
``∂N/∂x`` over a box is its centre value), i.e. the Q1/P0 mixed element with
the pressure condensed out. Full integration locks at ν = 0.4993
(κ/μ ≈ 714); Q1/P0 does not lock, but it is not inf–sup stable: its pressure
can checkerboard under a *point* load. The FA load is carried by a rigid
patch spanning several elements (≥ ``min_patch_nodes`` surface nodes), which
removes the checkerboard from the displacements (FACTS.md); only
displacements and reactions are used here. Why not Taylor–Hood / u–p P2/P1:
the Q2 element costs ~8× the DOFs of Q1 on the same mesh, and the sparse
direct solve is the bottleneck (FACTS.md: ≈ 0.8 M DOFs is the practical limit
on this machine). The element stiffness of a box with edge lengths
``L = (L_x, L_y, L_z)`` is ``Σ_ab V/(L_a L_b) T_ab`` with nine fixed 24 × 24
matrices ``T_ab``, so assembly is one ``einsum`` (no scikit-fem forms: they
are ~7× slower for 3D vector problems); ``tests/test_fem.py`` checks it
against scikit-fem's own assembly.

FA patches: rigid in-plane translation, by condensation
-------------------------------------------------------
Each FA is an ellipse with semi-axes ``patch_size / 2`` (1 × 0.5 µm), major
axis along its orientation, on the top surface. The surface nodes inside it
(elliptic distance ≤ 1; a node inside several patches goes to the one of
smallest elliptic distance) move rigidly with the FA's in-plane
displacement: their x and y DOFs are *replaced* by the FA's two DOFs (a
sparse 0/1 prolongation ``P`` from the reduced DOFs ``[free non-patch DOFs
and patch z DOFs; 2 per FA]`` to the full DOFs; ``K_red = Pᵀ K P``). The
patch nodes' z DOFs stay free: the patch is traction-free normally, like the
tangential loads of the analytic models (for ν → ½ the tangential and normal
responses decouple, so z free or fixed differs by O(1 − 2ν)). No in-plane
rotation of the patch (translation only). The FA force is the reaction, the
condensed residual at the FA DOFs, and the condensed FA stiffness is the
Schur complement ``S = K_ff − K_fi K_ii⁻¹ K_if`` (``K_ii`` factorised once,
2n right-hand sides). ``f_S = −S u``.

Sparse solver: CHOLMOD (scikit-sparse) when importable, else SciPy's SuperLU
with a symmetric (minimum-degree on Aᵀ + A) ordering.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike, NDArray

from ..errors import GeometryError, ParameterError
from .analytic import C10, D1
from .base import BoundSubstrate, SubstrateModel, as_points, check_patch_size, check_positive

__all__ = ["FEBlock", "FEBlockSubstrate", "graded_coordinates"]

try:  # optional: much faster and leaner than SuperLU on the block
    from sksparse.cholmod import cholesky as _cholmod_cholesky
except ImportError:  # pragma: no cover - depends on the environment
    _cholmod_cholesky = None


# -- 1D graded coordinates ---------------------------------------------------------------


def _graded_sizes(length: float, h0: float, growth: float, h_max: float) -> NDArray:
    """Element sizes ``h0·g, h0·g², …`` (capped at h_max) rescaled to sum exactly to length."""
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
    left = _graded_sizes(merged[0][0] - lo, h, growth, h_max)
    pts.append(merged[0][0] - np.cumsum(left)[::-1])
    for k, (a, b) in enumerate(merged):
        n = max(1, math.ceil((b - a) / h - 1e-9)) if b > a else 0
        pts.append(np.linspace(a, b, n + 1))
        if k + 1 < len(merged):  # symmetric grading across the gap to the next interval
            gap = merged[k + 1][0] - b
            half = _graded_sizes(0.5 * gap, h, growth, h_max)
            sizes = np.concatenate([half, half[::-1]])
            if len(sizes):
                pts.append(b + np.cumsum(sizes)[:-1])
    right = _graded_sizes(hi - merged[-1][1], h, growth, h_max)
    pts.append(merged[-1][1] + np.cumsum(right))
    x = np.unique(np.concatenate(pts))
    x[0], x[-1] = lo, hi
    return x


# -- the element -------------------------------------------------------------------------


def _box_tensors(bits: NDArray, mu: float, kappa: float) -> NDArray[np.float64]:
    """The nine 24 × 24 matrices ``T_ab`` of the Q1-SRI box stiffness ``Σ V/(L_a L_b) T_ab``.

    ``bits`` (8, 3): the corner (0/1 per axis) of each local node. Local DOF
    ``3 i + p``.
    """
    sgn = 2.0 * bits - 1.0  # φ'_0 = −1, φ'_1 = +1 on [0, 1]
    same = bits[:, None, :] == bits[None, :, :]  # (8, 8, 3)
    mass = np.where(same, 1.0 / 3.0, 1.0 / 6.0)  # ∫ φ_m φ_n
    full = np.empty((3, 3, 8, 8))  # ∫ ∂ξ_a N_i ∂ξ_b N_j over the unit cube
    cent = np.empty((3, 3, 8, 8))  # the same at the centre point
    for a in range(3):
        for b in range(3):
            f = np.ones((8, 8))
            c = np.ones((8, 8))
            for d in range(3):
                si, sj = sgn[:, d][:, None], sgn[:, d][None, :]
                if d == a and d == b:
                    f = f * (si * sj)
                    c = c * (si * sj)
                elif d == a:
                    f = f * (0.5 * si) * np.ones((1, 8))
                    c = c * si * 0.5
                elif d == b:
                    f = f * (0.5 * sj) * np.ones((8, 1))
                    c = c * sj * 0.5
                else:
                    f = f * mass[:, :, d]
                    c = c * 0.25
            full[a, b], cent[a, b] = f, c
    t = np.zeros((3, 3, 8, 3, 8, 3))  # [a, b, i, p, j, q]
    for a in range(3):
        for p in range(3):
            t[a, a, :, p, :, p] += mu * full[a, a]  # μ δ_pq ∇N_i·∇N_j
    for p in range(3):
        for q in range(3):
            t[q, p, :, p, :, q] += mu * full[q, p]  # μ ∂_q N_i ∂_p N_j
            t[p, q, :, p, :, q] += -2.0 * mu / 3.0 * full[p, q] + kappa * cent[p, q]
    return t.reshape(3, 3, 24, 24)


def _assemble(p: NDArray, t: NDArray, mu: float, kappa: float, chunk: int = 8192) -> sp.csr_matrix:
    """Global Q1-SRI stiffness (3 N × 3 N, DOF ``3 node + comp``) of a box hex mesh."""
    lo = p[:, t].min(axis=1)  # (3, ne)
    hi = p[:, t].max(axis=1)
    bits = (p[:, t[:, 0]] > lo[:, :1] + 0.5 * (hi[:, :1] - lo[:, :1])).T.astype(float)
    # every element of init_tensor has the same local node ordering: check it
    corner = (p[:, t] - lo[:, None, :]) > 0.5 * (hi - lo)[:, None, :]
    if not np.all(corner == bits.T[:, :, None].astype(bool)):
        raise GeometryError("the hex mesh does not have a uniform local node ordering")
    tens = _box_tensors(bits, mu, kappa)
    n = 3 * p.shape[1]
    out = sp.csr_matrix((n, n))
    dof_loc = np.arange(3)
    for s in range(0, t.shape[1], chunk):
        tt = t[:, s : s + chunk]
        size = (hi - lo)[:, s : s + chunk]  # (3, m)
        vol = size.prod(axis=0)
        coef = vol[:, None, None] / (size.T[:, :, None] * size.T[:, None, :])  # (m, 3, 3)
        ke = np.einsum("mab,abIJ->mIJ", coef, tens)
        dofs = (3 * tt.T[:, :, None] + dof_loc).reshape(-1, 24).astype(np.int32)
        rows = np.broadcast_to(dofs[:, :, None], ke.shape).ravel()
        cols = np.broadcast_to(dofs[:, None, :], ke.shape).ravel()
        out = out + sp.csr_matrix((ke.ravel(), (rows, cols)), shape=(n, n))
    return out


# -- the sparse SPD solver ---------------------------------------------------------------


class _SPDSolver:
    """Factorisation of a sparse SPD matrix: CHOLMOD if importable, else SuperLU."""

    def __init__(self, a: sp.spmatrix, backend: str = "auto"):
        if backend not in ("auto", "cholmod", "superlu"):
            raise ParameterError(f"solver = {backend!r}; expected 'auto', 'cholmod' or 'superlu'")
        if backend == "cholmod" and _cholmod_cholesky is None:
            raise ParameterError("solver='cholmod' needs scikit-sparse, which is not importable")
        use_cholmod = backend == "cholmod" or (backend == "auto" and _cholmod_cholesky)
        a = sp.csc_matrix(a)
        if use_cholmod:
            self.backend = "cholmod"
            self._f = _cholmod_cholesky(a)
        else:
            self.backend = "superlu"
            self._f = spla.splu(
                a,
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )

    def solve(self, b: NDArray) -> NDArray:
        if self.backend == "cholmod":
            return self._f(b)
        return self._f.solve(b)


# -- the model ---------------------------------------------------------------------------


@dataclass(frozen=True)
class MeshInfo:
    """Size and cost of a bound FE block (for convergence studies and benchmarks)."""

    n_elements: int
    n_nodes: int
    n_dofs: int  #: unknowns after the Dirichlet and patch condensation
    patch_nodes: tuple[int, ...]  #: surface nodes in each FA's patch
    shape: tuple[int, int, int]  #: elements along x, y, z
    solver: str
    t_assemble: float  #: seconds
    t_factor: float
    t_schur: float


class FEBlock(SubstrateModel):
    r"""The SPEC §5 elastomer block by finite elements, FAs as rigid elliptic patches.

    Parameters
    ----------
    size, thickness : float
        Lateral size and thickness of the block [µm] (1000, 100).
    h : float
        Element size on the surface near the FAs [µm] (default 0.5; a patch
        must hold at least ``min_patch_nodes`` surface nodes).
    growth : float
        Ratio of neighbouring element sizes away from the FAs and the surface
        (default 1.5).
    margin : float
        Width of the uniformly meshed band around each FA patch's bounding
        box [µm] (default 2).
    h_max : float
        Largest element size [µm] (default: unlimited).
    material : {"linear"}
        ``"linear"``: small-strain isotropic elasticity with μ = 2 C₁₀,
        κ = 2 / D₁ (the SPEC material's small-strain limit, E = 6.99 kPa,
        ν = 0.4993). ``"neo-hookean"`` is not implemented yet.
    E, nu : float, optional
        Override the linear material (Young's modulus [kPa], Poisson ratio < 0.5).
    patch_size : (float, float)
        Full major and minor axes of the FA patches [µm] (2 × 1).
    center : (float, float), optional
        Lateral centre of the block in the cell's frame [µm] (default: the
        centre of the FA bounding box).
    min_patch_nodes : int
        Fewest surface nodes a patch may hold (default 4).
    solver : {"auto", "cholmod", "superlu"}
        Sparse factorisation (auto: CHOLMOD when scikit-sparse is importable).

    Notes
    -----
    Formulation, mesh and patch coupling: :mod:`cellase.substrate.fem`.

    Examples
    --------
    >>> from cellase.substrate import FEBlock
    >>> sub = FEBlock(size=200.0, thickness=50.0, h=0.5, growth=2.0).bind(
    ...     [[0.0, 0.0]], orientations=[0.0])
    >>> sub.info.n_dofs, sub.info.patch_nodes
    (12063, (7,))
    >>> sub.stiffness().diagonal().round(2).tolist()     # along, across [nN/µm]
    [8.14, 9.84]
    """

    def __init__(
        self,
        size: float = 1000.0,
        thickness: float = 100.0,
        h: float = 0.5,
        growth: float = 1.5,
        margin: float = 2.0,
        h_max: float | None = None,
        material: str = "linear",
        E: float | None = None,
        nu: float | None = None,
        patch_size=(2.0, 1.0),
        center: ArrayLike | None = None,
        min_patch_nodes: int = 4,
        solver: str = "auto",
    ):
        self.size = check_positive(size, "size", "µm")
        self.thickness = check_positive(thickness, "thickness", "µm")
        self.h = check_positive(h, "h", "µm")
        self.growth = check_positive(growth, "growth", "")
        if self.growth < 1.0:
            raise ParameterError(f"growth = {growth!r} must be >= 1 (element size ratio)")
        self.margin = float(margin)
        if not (math.isfinite(self.margin) and self.margin >= 0.0):
            raise ParameterError(f"margin = {margin!r} must be a finite length >= 0 µm")
        self.h_max = math.inf if h_max is None else check_positive(h_max, "h_max", "µm")
        if material == "neo-hookean":
            raise NotImplementedError(
                "FEBlock(material='neo-hookean') is not implemented yet: only the "
                "small-strain linear block (material='linear') is available"
            )
        if material != "linear":
            raise ParameterError(f"material = {material!r}; expected 'linear'")
        self.material = material
        mu, kappa = 2.0 * C10, 2.0 / D1
        if E is not None or nu is not None:
            from .analytic import default_material

            e0, nu0 = default_material()
            e = e0 if E is None else check_positive(E, "E", "kPa")
            v = nu0 if nu is None else float(nu)
            if not (-1.0 < v < 0.5):
                raise ParameterError(
                    f"nu = {nu!r} must lie in (-1, 0.5): the FE block needs a finite bulk modulus"
                )
            mu = e / (2.0 * (1.0 + v))
            kappa = e / (3.0 * (1.0 - 2.0 * v))
        self.mu, self.kappa = mu, kappa
        major, minor = check_patch_size(patch_size)
        self.patch_size = (major, minor)
        self.center = None if center is None else as_points(center, "center", n=None)
        if self.center is not None and self.center.shape != (2,):
            raise ParameterError(f"center has shape {self.center.shape}; expected (2,)")
        self.min_patch_nodes = int(min_patch_nodes)
        if self.min_patch_nodes < 1:
            raise ParameterError(f"min_patch_nodes = {min_patch_nodes!r} must be >= 1")
        self.solver = solver
        if solver not in ("auto", "cholmod", "superlu"):
            raise ParameterError(f"solver = {solver!r}; expected 'auto', 'cholmod' or 'superlu'")

    @property
    def E(self) -> float:
        """Young's modulus of the small-strain material [kPa]."""
        return 9.0 * self.kappa * self.mu / (3.0 * self.kappa + self.mu)

    @property
    def nu(self) -> float:
        """Poisson's ratio of the small-strain material."""
        return (3.0 * self.kappa - 2.0 * self.mu) / (2.0 * (3.0 * self.kappa + self.mu))

    @property
    def semi_axes(self) -> tuple[float, float]:
        """Patch semi-axes (a, b) [µm]."""
        return 0.5 * self.patch_size[0], 0.5 * self.patch_size[1]

    def __repr__(self) -> str:
        return (
            f"FEBlock(size={self.size:g} µm, thickness={self.thickness:g} µm, h={self.h:g} µm, "
            f"growth={self.growth:g}, material={self.material!r})"
        )

    def bind(self, positions, orientations=None, area_strain=0.0) -> FEBlockSubstrate:
        if float(area_strain) != 0.0:
            raise NotImplementedError(
                "FEBlock with a pre-stretch (area_strain != 0) is not implemented yet: it needs "
                "the neo-Hookean Newton solve; use area_strain=0 or an analytic model"
            )
        return FEBlockSubstrate(self, positions, orientations, area_strain)


class FEBlockSubstrate(BoundSubstrate):
    """An :class:`FEBlock` bound to FAs: mesh, condensed stiffness, surface field.

    Built eagerly by ``FEBlock.bind``: mesh, assembly, factorisation of the
    interior block and the Schur complement on the FA DOFs. :attr:`info`
    reports sizes and times.
    """

    def __init__(self, model: FEBlock, positions, orientations=None, area_strain=0.0):
        super().__init__(model, positions, orientations, area_strain)
        m = model
        a, b = m.semi_axes
        pos = self.positions
        ctr = 0.5 * (pos.min(axis=0) + pos.max(axis=0)) if m.center is None else m.center.copy()
        self.center = ctr
        c, s = np.cos(self.angles), np.sin(self.angles)
        half = np.stack([np.hypot(a * c, b * s), np.hypot(a * s, b * c)], axis=1)  # bbox
        lo_b, hi_b = ctr - 0.5 * m.size, ctr + 0.5 * m.size
        ext_lo, ext_hi = pos - half - m.margin, pos + half + m.margin
        bad = np.flatnonzero(np.any((ext_lo <= lo_b) | (ext_hi >= hi_b), axis=1))
        if len(bad):
            k = int(bad[0])
            raise GeometryError(
                f"FA {k} at {pos[k].tolist()} (with its patch and margin) is not inside the "
                f"block [{lo_b[0]:g}, {hi_b[0]:g}] × [{lo_b[1]:g}, {hi_b[1]:g}] µm; enlarge "
                "size or move the block centre"
            )
        t0 = time.perf_counter()
        xs = graded_coordinates(
            lo_b[0],
            hi_b[0],
            list(zip(ext_lo[:, 0], ext_hi[:, 0], strict=True)),
            m.h,
            m.growth,
            m.h_max,
        )
        ys = graded_coordinates(
            lo_b[1],
            hi_b[1],
            list(zip(ext_lo[:, 1], ext_hi[:, 1], strict=True)),
            m.h,
            m.growth,
            m.h_max,
        )
        dz = np.concatenate([[m.h], _graded_sizes(m.thickness - m.h, m.h, m.growth, m.h_max)])
        zs = np.concatenate([[-m.thickness], -m.thickness + np.cumsum(dz[::-1])])
        zs[-1] = 0.0
        self._xs, self._ys, self._zs = xs, ys, zs
        from skfem import MeshHex

        mesh = MeshHex.init_tensor(xs, ys, zs)
        self.mesh = mesh
        p, t = mesh.p, mesh.t
        nn = p.shape[1]
        kfull = _assemble(p, t, m.mu, m.kappa)
        t_asm = time.perf_counter() - t0

        # node index on the (x, y) grid of the top surface, patches
        top = np.flatnonzero(p[2] == 0.0)
        rel = p[:2, top].T[:, None, :] - pos[None, :, :]  # (ntop, n, 2)
        loc_x = rel[..., 0] * c + rel[..., 1] * s
        loc_y = -rel[..., 0] * s + rel[..., 1] * c
        rho = np.hypot(loc_x / a, loc_y / b)
        inside = rho <= 1.0 + 1e-9
        owner_top = np.where(inside.any(axis=1), np.argmin(rho, axis=1), -1)
        counts = np.bincount(owner_top[owner_top >= 0], minlength=self.n_fa)
        few = np.flatnonzero(counts < m.min_patch_nodes)
        if len(few):
            k = int(few[0])
            raise ParameterError(
                f"the patch of FA {k} at {pos[k].tolist()} holds {int(counts[k])} surface "
                f"node(s) (< min_patch_nodes = {m.min_patch_nodes}) with h = {m.h:g} µm: refine "
                f"the surface mesh (e.g. h <= {0.5 * b:g} µm), or merge FAs that (nearly) "
                "coincide"
            )
        owner = np.full(nn, -1)
        owner[top] = owner_top

        # DOF classes: fixed (lateral, bottom), patch x/y (-> FA DOFs), free
        tol = 1e-9 * m.size
        fixed_node = (
            (np.abs(p[0] - lo_b[0]) < tol)
            | (np.abs(p[0] - hi_b[0]) < tol)
            | (np.abs(p[1] - lo_b[1]) < tol)
            | (np.abs(p[1] - hi_b[1]) < tol)
            | (np.abs(p[2] + m.thickness) < tol)
        )
        ndof = 3 * nn
        comp = np.tile(np.arange(3), nn)
        node = np.repeat(np.arange(nn), 3)
        own = owner[node]
        is_fa = (own >= 0) & (comp < 2)
        is_free = ~fixed_node[node] & ~is_fa
        free = np.flatnonzero(is_free)
        n_i = len(free)
        red = np.full(ndof, -1)
        red[free] = np.arange(n_i)
        red[is_fa] = n_i + 2 * own[is_fa] + comp[is_fa]
        used = np.flatnonzero(red >= 0)
        n_red = n_i + 2 * self.n_fa
        prol = sp.csr_matrix((np.ones(len(used)), (used, red[used])), shape=(ndof, n_red))
        kred = (prol.T @ kfull @ prol).tocsc()
        k_ii = kred[:n_i, :n_i]
        k_if = kred[:n_i, n_i:].toarray()
        k_ff = kred[n_i:, n_i:].toarray()
        t0 = time.perf_counter()
        self._solver = _SPDSolver(k_ii, m.solver)
        t_fac = time.perf_counter() - t0
        t0 = time.perf_counter()
        schur = k_ff.copy()
        for s0 in range(0, 2 * self.n_fa, 64):
            x = self._solver.solve(k_if[:, s0 : s0 + 64])
            schur[:, s0 : s0 + 64] -= k_if.T @ x
        self._k = 0.5 * (schur + schur.T)
        t_schur = time.perf_counter() - t0
        self._k_if = k_if
        self._prol = prol
        self._n_i = n_i
        self._top_grid = (len(xs), len(ys))
        self.info = MeshInfo(
            n_elements=t.shape[1],
            n_nodes=nn,
            n_dofs=n_red,
            patch_nodes=tuple(int(v) for v in counts),
            shape=(len(xs) - 1, len(ys) - 1, len(zs) - 1),
            solver=self._solver.backend,
            t_assemble=t_asm,
            t_factor=t_fac,
            t_schur=t_schur,
        )

    # -- the interface -----------------------------------------------------------------
    def stiffness(self, u: ArrayLike | None = None) -> NDArray[np.float64]:
        """Condensed FA stiffness (2n, 2n) [nN/µm] (linear block: independent of u)."""
        if u is not None:
            self._vector(u, "u")
        return self._k

    def forces(self, u: ArrayLike) -> NDArray[np.float64]:
        """Force on each FA from the substrate, ``−S u`` (n, 2) [nN] (the patch reactions)."""
        uu = self._vector(u, "u").ravel()
        return -(self._k @ uu).reshape(-1, 2)

    def energy(self, u: ArrayLike) -> float:
        """Strain energy ``½ uᵀ S u`` [nN·µm] of FA displacements u."""
        uu = self._vector(u, "u").ravel()
        return 0.5 * float(uu @ (self._k @ uu))

    def displacement_field(self, u: ArrayLike) -> NDArray[np.float64]:
        """Nodal displacement (3, n_nodes) [µm] of the block for FA displacements u."""
        uu = self._vector(u, "u").ravel()
        xi = -self._solver.solve(self._k_if @ uu)
        full = self._prol @ np.concatenate([xi, uu])
        return full.reshape(-1, 3).T

    def surface_displacement(self, points, loads=None, *, u=None, include_prestretch=False):
        """In-plane surface displacement [µm] at reference points (..., 2) (see BoundSubstrate).

        Bilinear interpolation of the FE field on the top surface (exact for
        the discrete solution). Give the FA ``loads`` [nN] (then ``u = G
        loads``) or the FA displacements ``u`` [µm].
        """
        if (loads is None) == (u is None):
            raise ParameterError(
                "give exactly one of loads (FA forces, nN) or u (FA displacements)"
            )
        if loads is not None:
            f = self._vector(loads, "loads").ravel()
            uu = (self.compliance() @ f).reshape(-1, 2)
        else:
            uu = self._vector(u, "u")
        pts = as_points(points, "points")
        flat = pts.reshape(-1, 2)
        xs, ys = self._xs, self._ys
        out_of = (
            (flat[:, 0] < xs[0])
            | (flat[:, 0] > xs[-1])
            | (flat[:, 1] < ys[0])
            | (flat[:, 1] > ys[-1])
        )
        if np.any(out_of):
            k = int(np.flatnonzero(out_of)[0])
            raise GeometryError(
                f"points[{k}] = {flat[k].tolist()} is outside the block's surface "
                f"[{xs[0]:g}, {xs[-1]:g}] × [{ys[0]:g}, {ys[-1]:g}] µm"
            )
        field = self.displacement_field(uu)
        p = self.mesh.p
        top = np.flatnonzero(p[2] == 0.0)
        ix = np.searchsorted(xs, p[0, top]).clip(0, len(xs) - 1)
        iy = np.searchsorted(ys, p[1, top]).clip(0, len(ys) - 1)
        grid = np.zeros((len(xs), len(ys), 2))
        grid[ix, iy] = field[:2, top].T
        i = np.clip(np.searchsorted(xs, flat[:, 0], side="right") - 1, 0, len(xs) - 2)
        j = np.clip(np.searchsorted(ys, flat[:, 1], side="right") - 1, 0, len(ys) - 2)
        tx = ((flat[:, 0] - xs[i]) / (xs[i + 1] - xs[i]))[:, None]
        ty = ((flat[:, 1] - ys[j]) / (ys[j + 1] - ys[j]))[:, None]
        res = (
            (1 - tx) * (1 - ty) * grid[i, j]
            + tx * (1 - ty) * grid[i + 1, j]
            + (1 - tx) * ty * grid[i, j + 1]
            + tx * ty * grid[i + 1, j + 1]
        )
        res = res.reshape(pts.shape)
        if include_prestretch:
            res = res + self.prestretch.displacement(pts)
        return res
