"""The FE block model: :class:`FEBlock` (the material and mesh parameters) and its bound state.

:class:`FEBlockSubstrate` is an :class:`FEBlock` bound to FAs: it builds the
mesh (:mod:`~cellase.substrate.fem.mesh`), assembles
(:mod:`~cellase.substrate.fem.assembly`), condenses to the FA DOFs and, for
the neo-Hookean material, solves equilibria on demand
(:mod:`~cellase.substrate.fem.solver`). The method: :mod:`cellase.substrate.fem`.
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from ...checks import as_points, check_patch_size, check_positive
from ...errors import GeometryError, ParameterError
from ...linalg import (
    HAVE_CHOLMOD,
    HAVE_PARDISO,
    SymbolicCache,
    check_backend,
    factorize,
    resolve_backend,
)
from ...loading import as_prestretch
from ..analytic import C10, D1
from ..base import BoundSubstrate, SubstrateModel
from ..neohookean import NeoHookeanBoxes, homogeneous_stretch
from .assembly import assemble_stiffness
from .mesh import (
    BlockMesh,
    MeshInfo,
    folded_faces,
    octree_mesh,
    patch_owners,
    reduced_prolongation,
    tensor_mesh,
    tensor_surface_interpolation,
    top_faces,
)
from .solver import NeoHookeanEquilibrium, NewtonInfo

__all__ = ["FEBlock", "FEBlockSubstrate"]


class FEBlock(SubstrateModel):
    r"""The SPEC §5 elastomer block by finite elements, FAs as rigid elliptic patches.

    Parameters
    ----------
    size, thickness : float
        Lateral size and thickness of the block [µm] (1000, 100).
    h : float
        Element size on the surface at the FA patches [µm] (default 0.5; a
        patch must hold at least ``min_patch_nodes`` surface nodes).
    mesh : {"octree", "tensor"}
        ``"octree"`` (default): boxes refined towards the patches with
        hanging nodes (:mod:`cellase.substrate.octree`), ~h at the patches,
        growing linearly with the distance from them (``growth_distance``).
        ``"tensor"``: a graded tensor-product mesh (``growth``, ``margin``,
        ``h_max``), cheap for a few FAs, ~1 M DOFs for a whole cell's.
    growth_distance : float
        Octree: an element at distance d from the nearest patch has size
        ≈ max(h, d / growth_distance) (default 2).
    growth : float
        Tensor mesh: ratio of neighbouring element sizes away from the FAs
        and the surface (default 1.5).
    margin : float
        Tensor mesh: width of the uniformly meshed band around each FA
        patch's bounding box [µm] (default 2).
    h_max : float
        Tensor mesh: largest element size [µm] (default: unlimited).
    material : {"linear", "neo-hookean"}
        ``"neo-hookean"``: the SPEC material, C₁₀ = 1.166 kPa, D₁ = 1.2008
        MPa⁻¹, mean-dilatation Q1 (:mod:`cellase.substrate.neohookean`),
        solved by Newton; FA forces are nonlinear in u and the stiffness is
        the tangent about the state. ``"linear"``: its small-strain limit
        (μ = 2 C₁₀, κ = 2 / D₁, E = 6.99 kPa, ν = 0.4993), the same element
        linearised at u = 0; the FA response is one Schur complement.
    E, nu : float, optional
        Linear material only: override E [kPa] and ν (< 0.5).
    patch_size : (float, float)
        Full major and minor axes of the FA patches [µm] (2 × 1).
    center : (float, float), optional
        Lateral centre of the block in the cell's frame [µm] (default: the
        centre of the FA bounding box).
    min_patch_nodes : int
        Fewest surface nodes a patch may hold (default 4).
    solver : {"auto", "cholmod", "qdldl", "pardiso", "superlu"}
        Sparse factorisation (:mod:`cellase.linalg`; auto: PARDISO when MKL
        is loadable, else CHOLMOD when scikit-sparse is importable, else
        SuperLU — not QDLDL, the networks' default, which without supernodes
        factorises these 3-D tangents 2–3× slower than SuperLU; PARDISO
        refactorises them 6–14× faster than SuperLU, 63k DOFs in 0.9–1.3 s;
        ``"splu"`` is accepted for ``"superlu"``). Resolved when the block is
        bound (:attr:`MeshInfo.solver`).
    newton_tol : float
        Neo-Hookean: converged when every residual force component is below
        this [nN] (default 1e-8).
    max_newton : int
        Neo-Hookean: most Newton iterations per load increment (default 30;
        more, up to twice, only while each cuts the residual tenfold); an
        increment that needs more is halved (down to 2⁻¹⁰ of the path).

    Notes
    -----
    Formulation, mesh, patch coupling and pre-stretch:
    :mod:`cellase.substrate.fem`.

    Examples
    --------
    >>> from cellase.substrate import FEBlock
    >>> sub = FEBlock(size=200.0, thickness=50.0, h=0.5, mesh="tensor", growth=2.0).bind(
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
        mesh: str = "octree",
        growth_distance: float = 2.0,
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
        newton_tol: float = 1e-8,
        max_newton: int = 30,
    ):
        self.size = check_positive(size, "size", "µm")
        self.thickness = check_positive(thickness, "thickness", "µm")
        self.h = check_positive(h, "h", "µm")
        if mesh not in ("octree", "tensor"):
            raise ParameterError(f"mesh = {mesh!r}; expected 'octree' or 'tensor'")
        self.mesh = mesh
        self.growth_distance = check_positive(growth_distance, "growth_distance", "")
        self.growth = check_positive(growth, "growth", "")
        if self.growth < 1.0:
            raise ParameterError(f"growth = {growth!r} must be >= 1 (element size ratio)")
        self.margin = float(margin)
        if not (math.isfinite(self.margin) and self.margin >= 0.0):
            raise ParameterError(f"margin = {margin!r} must be a finite length >= 0 µm")
        self.h_max = math.inf if h_max is None else check_positive(h_max, "h_max", "µm")
        if material not in ("linear", "neo-hookean"):
            raise ParameterError(f"material = {material!r}; expected 'linear' or 'neo-hookean'")
        self.material = material
        mu, kappa = 2.0 * C10, 2.0 / D1
        if E is not None or nu is not None:
            if material != "linear":
                raise ParameterError(
                    "E and nu override the linear material only; the neo-Hookean block uses "
                    "the SPEC constants C10 = 1.166 kPa, D1 = 1.2008e-3 1/kPa"
                )
            from ..analytic import default_material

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
        self.solver = check_backend(solver)
        if self.solver == "amg":
            raise ParameterError(
                "solver = 'amg' is the iterative backend for network Newton steps; the "
                "finite-element block needs a direct one: 'auto', 'cholmod' or 'superlu'"
            )
        self.newton_tol = check_positive(newton_tol, "newton_tol", "nN")
        self.max_newton = int(max_newton)
        if self.max_newton < 1:
            raise ParameterError(f"max_newton = {max_newton!r} must be >= 1")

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

    def thickness_stretch(self, area_strain: float) -> float:
        """λ_z of the homogeneous pre-stretched block (traction-free top) at area strain ε_A."""
        lam = as_prestretch(area_strain).stretch  # equibiaxial only (the FE block's state)
        if self.material == "neo-hookean":
            return homogeneous_stretch(lam, 0.5 * self.mu, 2.0 / self.kappa)
        lam_e = 3.0 * self.kappa - 2.0 * self.mu  # linear: ε_zz = −2λ_L/(λ_L + 2μ) ε_xx
        ratio = lam_e / 3.0 / (lam_e / 3.0 + 2.0 * self.mu)
        return 1.0 - 2.0 * ratio * (lam - 1.0)

    def __repr__(self) -> str:
        return (
            f"FEBlock(size={self.size:g} µm, thickness={self.thickness:g} µm, h={self.h:g} µm, "
            f"mesh={self.mesh!r}, material={self.material!r})"
        )

    def bind(self, positions, orientations=None, area_strain=0.0) -> FEBlockSubstrate:
        return FEBlockSubstrate(self, positions, orientations, area_strain)


class FEBlockSubstrate(BoundSubstrate):
    """An :class:`FEBlock` bound to FAs: mesh, FA response, surface field.

    ``FEBlock.bind`` builds the mesh and, for the linear material, the
    condensed stiffness (one factorisation and the Schur complement). The
    neo-Hookean block solves equilibrium on demand, per FA displacement state
    (cached: the last few states and their tangents;
    :class:`~cellase.substrate.fem.solver.NeoHookeanEquilibrium`). :attr:`info`
    reports sizes and times, :attr:`newton` the last nonlinear solve.
    """

    def __init__(self, model: FEBlock, positions, orientations=None, area_strain=0.0):
        super().__init__(model, positions, orientations, area_strain)
        # "auto" is PARDISO, CHOLMOD or SuperLU here, not QDLDL (FEBlock's docstring: `solver`)
        auto = "pardiso" if HAVE_PARDISO else "cholmod" if HAVE_CHOLMOD else "superlu"
        self._backend = auto if model.solver == "auto" else resolve_backend(model.solver)
        ext_lo, ext_hi = self._frame()
        t0 = time.perf_counter()
        mesh = self._mesh(ext_lo, ext_hi)
        self.p, self.t = p, t = mesh.p, mesh.t
        self._grid, self._octree = mesh.grid, mesh.octree
        counts = self._patches(mesh)
        self._prol, free = reduced_prolongation(
            mesh, self._owner, self.n_fa, self._lo, self._hi, model.thickness, 1e-9 * model.size
        )
        self._n_i = len(free)
        self._prestretch_state()
        h_min = float((p[:, t].max(axis=1) - p[:, t].min(axis=1)).min())
        self._top_faces = top_faces(p, t)
        self._g: NDArray | None = None  # linear material: the cached compliance
        self._states: dict[bytes, NDArray] = {}
        self._tangents: dict[bytes, tuple[NDArray, float, float]] = {}
        self.newton: NewtonInfo | None = None
        # neo-Hookean: CHOLMOD's analyses of the tangent's patterns, reused by every Newton step
        self._symbolic = None if model.material == "linear" else SymbolicCache()
        if model.material == "linear":
            self._nh = None
            kfull = assemble_stiffness(p, t, model.mu, model.kappa)
        else:
            self._nh = NeoHookeanBoxes(p, t, 0.5 * model.mu, 2.0 / model.kappa)
            self._equilibrium = self._neohookean_equilibrium(free, h_min)
        self._info_base = dict(
            mesh=model.mesh,
            n_elements=t.shape[1],
            n_nodes=p.shape[1],
            n_dofs=self._n_i + 2 * self.n_fa,
            patch_nodes=tuple(int(v) for v in counts),
            shape=mesh.shape,
            h_min=h_min,
            t_mesh=time.perf_counter() - t0,
        )
        if self._nh is None:
            self._bind_linear(kfull)
        else:
            self._bind_neohookean()

    # -- construction, one piece at a time ---------------------------------------------
    def _frame(self) -> tuple[NDArray, NDArray]:
        """Centre and extent of the block; the uniformly meshed box around each patch.

        Raises :class:`GeometryError` if a patch (with its margin) is not
        inside the block.
        """
        m = self.model
        a, b = m.semi_axes
        pos = self.positions
        ctr = 0.5 * (pos.min(axis=0) + pos.max(axis=0)) if m.center is None else m.center.copy()
        self.center = ctr
        c, s = np.cos(self.angles), np.sin(self.angles)
        half = np.stack([np.hypot(a * c, b * s), np.hypot(a * s, b * c)], axis=1)  # bbox
        lo_b, hi_b = ctr - 0.5 * m.size, ctr + 0.5 * m.size
        ext_lo, ext_hi = pos - half - m.margin, pos + half + m.margin
        clear = np.maximum(m.margin, 2.0 * m.h)
        bad = np.flatnonzero(
            np.any((pos - half - clear <= lo_b) | (pos + half + clear >= hi_b), axis=1)
        )
        if len(bad):
            k = int(bad[0])
            raise GeometryError(
                f"FA {k} at {pos[k].tolist()} (with its patch and margin) is not inside the "
                f"block [{lo_b[0]:g}, {hi_b[0]:g}] × [{lo_b[1]:g}, {hi_b[1]:g}] µm; enlarge "
                "size or move the block centre"
            )
        self._lo, self._hi = lo_b, hi_b
        return ext_lo, ext_hi

    def _mesh(self, ext_lo: NDArray, ext_hi: NDArray) -> BlockMesh:
        """The mesh of the model's kind: graded tensor product or octree."""
        m = self.model
        if m.mesh == "tensor":
            return tensor_mesh(
                self._lo, self._hi, ext_lo, ext_hi, m.thickness, m.h, m.growth, m.h_max
            )
        return octree_mesh(
            self._lo, self._hi, m.thickness, self.positions, m.semi_axes, self.angles, m.h,
            m.growth_distance,
        )  # fmt: skip

    def _patches(self, mesh: BlockMesh) -> NDArray[np.int64]:
        """Assign the surface nodes to the FA patches (``_owner``); nodes per patch.

        Raises :class:`ParameterError` if a patch holds fewer than
        ``min_patch_nodes`` nodes.
        """
        m = self.model
        self._owner, counts = patch_owners(
            mesh.p, mesh.independent, self.positions, self.angles, m.semi_axes
        )
        few = np.flatnonzero(counts < m.min_patch_nodes)
        if len(few):
            k = int(few[0])
            pos = self.positions
            raise ParameterError(
                f"the patch of FA {k} at {pos[k].tolist()} holds {int(counts[k])} surface "
                f"node(s) (< min_patch_nodes = {m.min_patch_nodes}) with h = {m.h:g} µm: refine "
                f"the surface mesh (e.g. h <= {0.5 * m.semi_axes[1]:g} µm), or merge FAs that "
                "(nearly) coincide"
            )
        return counts

    def _prestretch_state(self) -> None:
        """The homogeneous pre-stretched state (exact for the Q1 mesh: it is linear)."""
        m, p = self.model, self.p
        lam = self.prestretch.stretch
        lam_z = m.thickness_stretch(self.prestretch.area_strain)
        self.thickness_stretch = lam_z
        hom = np.stack(
            [(lam - 1.0) * p[0], (lam - 1.0) * p[1], (lam_z - 1.0) * (p[2] + m.thickness)]
        )
        self._hom = hom.T.ravel()

    def _neohookean_equilibrium(self, free: NDArray, h_min: float) -> NeoHookeanEquilibrium:
        """The nonlinear solver of the neo-Hookean block."""
        m = self.model
        lam = self.prestretch.stretch
        volume = m.size**2 * m.thickness
        return NeoHookeanEquilibrium(
            self._nh, self.p, self.t, self._prol, free, self._hom, self.positions,
            self._top_faces,
            max_step=h_min,  # Newton's step cap: one element edge at the patches per iteration
            # round-off of Π: ~1e-14 of C10 × the block's volume × (strain + 1e-3)
            energy_noise=1e-14 * 0.5 * m.mu * volume * (abs(lam - 1.0) + 1e-3),
            volume=volume, backend=self._backend, newton_tol=m.newton_tol,
            max_newton=m.max_newton, symbolic=self._symbolic,
        )  # fmt: skip

    def _bind_linear(self, kfull: sp.spmatrix) -> None:
        """Linear material: the condensed FA stiffness, once."""
        self._k, self._solver, self._k_if, tf, ts = self._condense(kfull)
        self._set_info(tf, ts)

    def _bind_neohookean(self) -> None:
        """Neo-Hookean: the equilibrium of the pre-stretched block (round-off only)."""
        self._set_info(0.0, 0.0)
        zero = np.zeros(2 * self.n_fa)
        t0 = time.perf_counter()
        r, its, res, why = self._equilibrium.newton(
            np.zeros(self._n_i + 2 * self.n_fa), fixed_fa=True
        )
        if r is None:  # the homogeneous state is exact: only round-off to remove
            raise GeometryError(
                f"the pre-stretched block is not in equilibrium ({why}; residual {res:.3g} nN)"
            )
        self.newton = NewtonInfo(its, res, 0.0, time.perf_counter() - t0)
        self._states[zero.tobytes()] = r

    @property
    def linear(self) -> bool:
        """True for the linear material (constant stiffness)."""
        return self._nh is None

    def _set_info(self, t_factor: float, t_schur: float) -> None:
        self.info = MeshInfo(
            solver=self._backend, t_factor=t_factor, t_schur=t_schur, **self._info_base
        )

    # -- linear algebra ------------------------------------------------------------------
    def _condense(self, kfull: sp.spmatrix):
        """Schur complement on the FA DOFs of ``Pᵀ K P``: (S, solver of K_ii, K_if, times)."""
        n_i = self._n_i
        kred = (self._prol.T @ kfull @ self._prol).tocsc()
        k_ii = kred[:n_i, :n_i]
        k_if = kred[:n_i, n_i:].toarray()
        k_ff = kred[n_i:, n_i:].toarray()
        t0 = time.perf_counter()
        solver = factorize(k_ii, self._backend, check_pd=not self.linear, symbolic=self._symbolic)
        t_fac = time.perf_counter() - t0
        t0 = time.perf_counter()
        schur = k_ff.copy()
        for s0 in range(0, k_if.shape[1], 64):
            x = solver.solve(k_if[:, s0 : s0 + 64])
            schur[:, s0 : s0 + 64] -= k_if.T @ x
        t_schur = time.perf_counter() - t0
        return 0.5 * (schur + schur.T), solver, k_if, t_fac, t_schur

    def _solve(self, r0: NDArray, target: NDArray, fixed_fa: bool) -> NDArray:
        """Equilibrium from the equilibrium r0 to FA displacements (or loads) ``target``.

        :meth:`~cellase.substrate.fem.solver.NeoHookeanEquilibrium.solve`;
        records how it went in :attr:`newton`.
        """
        r, self.newton = self._equilibrium.solve(r0, target, fixed_fa)
        return r

    def _state(self, u: NDArray) -> NDArray:
        """Reduced solution vector with the FA DOFs at u (n, 2) (nonlinear: cached solve)."""
        key = np.ascontiguousarray(u, float).ravel().tobytes()
        if key not in self._states:
            start = min(
                self._states.values(),
                key=lambda rr: float(np.abs(rr[self._n_i :] - u.ravel()).max()),
            )
            if len(self._states) >= 8:
                self._states.pop(next(iter(self._states)))
            self._states[key] = self._solve(start, u.ravel().astype(float), fixed_fa=True)
        return self._states[key]

    # -- the interface -----------------------------------------------------------------
    def stiffness(self, u: ArrayLike | None = None) -> NDArray[np.float64]:
        """Condensed FA stiffness (2n, 2n) [nN/µm]: the tangent about FA displacements u.

        Linear block: independent of u. Neo-Hookean: the Schur complement of
        the Hessian at the equilibrium state with the FAs at u (default 0,
        the pre-stretched state).
        """
        uu = np.zeros((self.n_fa, 2)) if u is None else self.fa_vectors(u, "u")
        if self._nh is None:
            return self._k
        key = uu.ravel().tobytes()
        if key not in self._tangents:
            hess = self._nh.hessian(self._equilibrium.full(self._state(uu)))
            k, _, _, tf, ts = self._condense(hess)
            self._set_info(tf, ts)
            if len(self._tangents) >= 4:
                self._tangents.pop(next(iter(self._tangents)))
            self._tangents[key] = k
        return self._tangents[key]

    def compliance(self, u: ArrayLike | None = None) -> NDArray[np.float64]:
        """Condensed FA compliance ``K(u)⁻¹`` (2n, 2n) [µm/nN]."""
        if self._nh is None and self._g is not None:
            return self._g
        g = super().compliance(u)
        if self._nh is None:
            self._g = g
        return g

    def forces(self, u: ArrayLike) -> NDArray[np.float64]:
        """Force on each FA from the substrate (n, 2) [nN]: the patch reactions at u."""
        uu = self.fa_vectors(u, "u")
        if self._nh is None:
            return -(self._k @ uu.ravel()).reshape(-1, 2)
        r = self._state(uu)
        g = self._prol.T @ self._nh.gradient(self._equilibrium.full(r))
        return -g[self._n_i :].reshape(-1, 2)

    def energy(self, u: ArrayLike) -> float:
        """Strain energy [nN·µm] stored by FA displacements u, relative to the pre-stretch."""
        uu = self.fa_vectors(u, "u")
        if self._nh is None:
            return 0.5 * float(uu.ravel() @ (self._k @ uu.ravel()))
        eq = self._equilibrium
        return eq.nh.energy(eq.full(self._state(uu))) - eq.e_pre

    def fa_displacements(self, loads: ArrayLike) -> NDArray[np.float64]:
        """FA displacements u (n, 2) [µm] under FA loads (force on the substrate) [nN]."""
        f = self.fa_vectors(loads, "loads")
        if self._nh is None:
            return (self.compliance() @ f.ravel()).reshape(-1, 2)
        zero = self._state(np.zeros((self.n_fa, 2)))
        r = self._solve(zero, f.ravel(), fixed_fa=False)
        u = r[self._n_i :].reshape(-1, 2)
        self._states[u.ravel().tobytes()] = r
        return u.copy()

    def _field(self, u: NDArray) -> NDArray:
        """Cell-induced nodal displacement (3 n_nodes,) for FA displacements u."""
        if self._nh is None:
            xi = -self._solver.solve(self._k_if @ u.ravel())
            return self._prol @ np.concatenate([xi, u.ravel()])
        return self._prol @ self._state(u)

    def displacement_field(self, u: ArrayLike) -> NDArray[np.float64]:
        """Nodal displacement (3, n_nodes) [µm] of the block for FA displacements u.

        Relative to the pre-stretched state (add :attr:`prestretch_field` for
        the displacement from the unstretched block).
        """
        return self._field(self.fa_vectors(u, "u")).reshape(-1, 3).T

    @property
    def prestretch_field(self) -> NDArray[np.float64]:
        """Nodal displacement (3, n_nodes) [µm] of the homogeneous pre-stretched state."""
        return self._hom.reshape(-1, 3).T

    def surface_folds(self, u: ArrayLike) -> NDArray[np.float64]:
        """Reference centres (m, 2) [µm] of the top-surface faces that FA displacements u fold.

        A face is folded where the in-plane area at one of its corners is ≤ 0:
        seen from above, the deformed surface overhangs itself — a crease
        ahead of a strongly displaced patch (neo-Hookean), or a sign that the
        displacements are far outside the small-strain range (linear). No
        self-contact is modelled, so the surface may overlap itself there.

        Examples
        --------
        >>> sub = FEBlock(size=60.0, thickness=20.0, mesh="tensor", growth=2.0).bind(
        ...     [[0.0, 0.0]], [0.0])
        >>> len(sub.surface_folds([[0.2, 0.0]])), len(sub.surface_folds([[3.0, 0.0]])) > 0
        (0, True)
        """
        d = self._field(self.fa_vectors(u, "u")) + self._hom
        faces = self._top_faces[:, folded_faces(self.p, self._top_faces, d)]
        return self.p[:2, faces].mean(axis=1).T

    def surface_matrix(self, points: ArrayLike) -> sp.csr_matrix:
        """Sparse (m, n_nodes) interpolation of nodal values to surface points (m, 2)."""
        flat = as_points(points, "points").reshape(-1, 2)
        lo, hi = self._lo, self._hi
        out_of = np.any((flat < lo) | (flat > hi), axis=1)
        if np.any(out_of):
            k = int(np.flatnonzero(out_of)[0])
            raise GeometryError(
                f"points[{k}] = {flat[k].tolist()} is outside the block's surface "
                f"[{lo[0]:g}, {hi[0]:g}] × [{lo[1]:g}, {hi[1]:g}] µm"
            )
        if self.model.mesh == "octree":
            return self._octree.surface_interpolation(flat)
        return tensor_surface_interpolation(self.p, self._grid, flat)

    def surface_displacement(self, points, loads=None, *, u=None, include_prestretch=False):
        """In-plane surface displacement [µm] at reference points (..., 2) (see BoundSubstrate).

        The FE field on the top surface, interpolated with the mesh's own
        bilinear face functions (exact for the discrete solution). Give the FA
        ``loads`` [nN] (then u solves the block under them) or the FA
        displacements ``u`` [µm]. Without ``include_prestretch`` it is the
        cell-induced part, relative to the pre-stretched block.
        """
        if (loads is None) == (u is None):
            raise ParameterError(
                "give exactly one of loads (FA forces, nN) or u (FA displacements)"
            )
        uu = self.fa_displacements(loads) if loads is not None else self.fa_vectors(u, "u")
        pts = as_points(points, "points")
        w = self.surface_matrix(pts)
        field = self._field(uu).reshape(-1, 3)
        res = (w @ field[:, :2]).reshape(pts.shape)
        if include_prestretch:
            res = res + self.prestretch.displacement(pts)
        return res
