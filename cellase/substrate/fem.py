r"""The finite-element substrate block (SPEC §5): :class:`FEBlock`.

The SPEC elastomer block, 1000 × 1000 × 100 µm, lateral faces and bottom
held, each FA a rigid elliptic 2 × 1 µm patch on the top surface. Two
materials: the nearly incompressible neo-Hookean solid of SPEC §5 (C₁₀ =
1.166 kPa, D₁ = 1.2008 MPa⁻¹), solved by Newton, and its small-strain limit
(linear, one factorisation). Both give the FA forces for FA displacements,
the condensed FA stiffness (the tangent about the current state), the
surface displacement field and the 10 % equibiaxial pre-stretch.

Geometry and mesh
-----------------
Top surface ``z = 0``, bottom ``z = −thickness``, centred laterally at
``center`` (default: the centre of the FA bounding box). Two meshes of
axis-parallel trilinear boxes (Hex1):

* ``mesh="octree"`` (default, :mod:`cellase.substrate.octree`): root boxes
  of ~thickness size, split in 8 while an element is larger than
  ``max(h, d / growth_distance)``, d its distance to the nearest patch, then
  2:1-balanced; hanging nodes (mid-edge, mid-face) are constrained to their
  coarse neighbours by a sparse prolongation. The finest edge is
  ``root / 2^k ≤ h`` (0.39 µm for h = 0.5 on the 100 µm roots). The real FA
  set of a cell (264 FAs) costs 119k DOFs at h = 0.5, g = 1 and ~0.3 M at
  h = 0.25 (``benchmarks/substrates.py``).
* ``mesh="tensor"``: a graded tensor-product mesh (uniform ≤ h on the union
  of the patch extents plus ``margin``, growing by ``growth`` away from
  them and from the surface). Every fine x-line runs through the whole
  y-range, so a whole cell's FA set costs ~1 M DOFs: kept for a few FAs
  and as an independent mesh in the tests.

Element: Q1 with selective reduced integration (≡ B-bar)
-------------------------------------------------------
Trilinear hexahedra (Hex1). The bilinear form is split as
``2μ dev ε(u) : dev ε(v) + κ div u div v``; the deviatoric part is
integrated exactly (2 × 2 × 2 Gauss), the volumetric part with the element
centre point. On axis-parallel boxes (both meshes) this is exactly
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
displacement — the kinematic coupling of the reference model: their x and y
DOFs are *replaced* by the FA's two DOFs (a sparse 0/1 prolongation ``P``
from the reduced DOFs ``[free DOFs; 2 per FA]`` to the full DOFs, composed
with the hanging-node prolongation). The patch nodes' z DOFs stay free: the
patch is traction-free normally, like the tangential loads of the analytic
models (for ν → ½ the tangential and normal responses decouple). No in-plane
rotation of the patch. The FA force is the reaction, the condensed residual
at the FA DOFs, and the condensed FA stiffness is the Schur complement
``S = K_ff − K_fi K_ii⁻¹ K_if`` (``K_ii`` factorised, 2n right-hand sides).

*Convergence.* A rigid punch has a ~1/√r traction singularity at its rim,
and the node set inside the ellipse spans less than the ellipse (its hull
grows towards it as h → 0), so the patch stiffness converges slowly and
from below in h (one FA, along/across: 7.63/8.56 nN/µm at a finest edge of
0.39 µm, 8.13/9.35 at 0.20, 8.50/9.61 at 0.098; with the node set dilated
by half an element instead, 9.71, 9.62, 9.01 along — the two rules bracket
the limit, ≈ 8.7–8.9 along), while the grading converges fast (0.5 %
from g = 2 to 3). Measured tables: ``benchmarks/README.md``.

Neo-Hookean and the pre-stretch
-------------------------------
``material="neo-hookean"`` uses the mean-dilatation element of
:mod:`cellase.substrate.neohookean`: a potential Π(u), exact symmetric
Hessian, the B-bar element above as its linearisation at u = 0 (tested). The
unknowns are the displacement from the *pre-stretched* state. For ε_A ≠ 0
the block is stretched equibiaxially about the origin of the cell's frame,
``u = ((λ − 1) x, (λ − 1) y, (λ_z − 1)(z + thickness))`` with λ = √(1 + ε_A)
and λ_z from the traction-free top (:func:`~cellase.substrate.neohookean.
homogeneous_stretch`; ≈ 1/λ², J − 1 = 2.5e-4 at 10 %): this field is
prescribed on the lateral faces and the bottom (the bottom slides with the
stretch, as on a stretched membrane; a bottom held at u = 0 would leave the
interior of a 100 µm layer unstretched) and it is the exact equilibrium of the
cell-free block, which the Newton solve confirms at bind (ε_A = 0.1000 at
the surface far from the cell, tested). FA patches take the pre-stretch with
the block and then move rigidly by u; u is measured from ``λ X``, as in
:mod:`cellase.substrate.base`. The linear material with ε_A ≠ 0 is the
same superposition as the analytic models (stiffness independent of ε_A).

The nonlinear solve
-------------------
Each state (FA displacements u, or loads) is reached from the nearest cached
equilibrium by adaptive load stepping (:meth:`FEBlockSubstrate._solve`):
each increment is a tangent predictor (the interior's linear response to the
moved patches, or the first full Newton step under the added load) and a
Newton correction; an increment that fails (a predictor that inverts an
element, or no convergence within ``max_newton`` iterations) is halved and
restarted from the last converged state, an easy one (≤ ``max_newton`` / 3
iterations) doubles the next. Newton (:func:`_minimise`) minimises Π: the
tangent, Levenberg-shifted where it is indefinite, a cap of one element edge
on any nodal move per iteration, Armijo backtracking on Π (an inverted
element has Π = ∞).

*Creases at the patch rims, and why Newton needs help there.* A patch moved
by about its own width (≳ 1 µm) compresses the free surface ahead of its rim
far beyond the strain at which a neo-Hookean surface creases (≈ 35 %
compression; Hong, Zhao & Suo 2009, Appl. Phys. Lett. 95, 111901): the
surface folds. On the mesh this is a snap-through between two nearby load
levels. E.g. FAs 76 and 77 of the default cell (0.26 µm apart, moved ~2 µm,
``tests/test_fem.py``): between 73.6 and 74.0 % of the load a free surface
node ahead of the patches drops by 0.55 µm (more than an element edge),
where neighbouring load levels move it by < 0.02 µm, and the top faces there
turn over. No element inverts (J ≥ 0.29), and the step cap and the shift
are rarely active; but along the fold the quadratic model of Π holds for
only 0.01–0.05 µm, so the global Newton iteration needs ~45 iterations (each
a factorisation of the whole block) to cross it, however small the
increment: with ``max_newton = 30`` halving the increment could not help,
and on the whole default cell the former solver (the same Newton iteration,
increments halved at most 6 times) gave up after ~40 min. A
ratio-controlled Levenberg–Marquardt trust region needs as many (49
iterations, 73 factorisations). The remedy here is *nonlinear elimination*
(Cai & Li 2011, SIAM J. Sci. Comput. 33, 746): after a poor global step
(shortened by the step cap or the line search, or off the quadratic model by
> 50 %), the unknowns within three element edges of the largest residuals
are relaxed with the rest of the block held (:class:`_LocalRegions`: the same
Newton iteration on a few hundred unknowns, milliseconds per iteration),
which only lowers Π; the global iteration then converges quadratically (13
global iterations for that crease instead of 44). On the whole default cell
at h = 0.5 (119k DOFs) a solve to the rigid-substrate loads or to the
linear block's FA displacements takes 25–109 global iterations and 6–29 min;
a coupled relaxation (smaller loads) 3 outer iterations and 7–8.5 min
(``benchmarks/README.md``). CHOLMOD's symbolic analysis of the tangent
(a quarter of a factorisation) is reused across iterations. Set the logger
``cellase.substrate.fem`` to ``INFO`` (increments) or ``DEBUG`` (iterations)
to follow a solve.

*Limits.* The crease is resolved at the element scale, and there is no
self-contact: on a folded face the surface overhangs itself (seen from
above) and may overlap itself (:attr:`NewtonInfo.folded_faces`,
:meth:`FEBlockSubstrate.surface_folds`). The same happens between two FAs
whose patches abut (centres ≲ 1 µm apart) and move relative to each other by
more than an element edge. The forces of the FAs at folds carry that model
error; the far field does not.

Sparse solver: CHOLMOD (scikit-sparse) when importable, else SciPy's SuperLU
with a symmetric (minimum-degree on Aᵀ + A) ordering.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike, NDArray

from ..checks import as_points, check_patch_size, check_positive
from ..errors import GeometryError, ParameterError
from .analytic import C10, D1
from .base import BoundSubstrate, Prestretch, SubstrateModel
from .neohookean import homogeneous_stretch

__all__ = ["FEBlock", "FEBlockSubstrate", "MeshInfo", "NewtonInfo", "graded_coordinates"]

_log = logging.getLogger(__name__)

try:  # optional: much faster and leaner than SuperLU on the block
    from sksparse.cholmod import analyze as _cholmod_analyze
    from sksparse.cholmod import cholesky as _cholmod_cholesky
except ImportError:  # pragma: no cover - depends on the environment
    _cholmod_cholesky = _cholmod_analyze = None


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


class _NotPositiveDefinite(ArithmeticError):
    """A tangent that should be SPD is not (CHOLMOD refused it)."""


class _SPDSolver:
    """Factorisation of a sparse SPD matrix: CHOLMOD if importable, else SuperLU.

    A matrix that is not positive definite raises
    :class:`_NotPositiveDefinite`: CHOLMOD finds it while factorising;
    SuperLU factorises without pivoting off the diagonal (symmetric ordering,
    ``diag_pivot_thresh = 0``), so A = L U with U's diagonal the pivots of
    A = L D Lᵀ, and by Sylvester's law of inertia A is positive definite iff
    they are all positive (checked when ``check_pd``; it costs a copy of U,
    so the linear material, positive definite by construction, skips it).
    Nonlinear callers also check that a Newton step descends. ``symbolic``: a
    dict in which CHOLMOD's symbolic analysis (fill-reducing ordering,
    elimination tree; a quarter of a factorisation of the block's tangent) is
    kept per sparsity pattern and reused (Newton factorises the same pattern
    every iteration).
    """

    def __init__(
        self,
        a: sp.spmatrix,
        backend: str = "auto",
        symbolic: dict | None = None,
        check_pd: bool = True,
    ):
        if backend not in ("auto", "cholmod", "superlu"):
            raise ParameterError(f"solver = {backend!r}; expected 'auto', 'cholmod' or 'superlu'")
        if backend == "cholmod" and _cholmod_cholesky is None:
            raise ParameterError("solver='cholmod' needs scikit-sparse, which is not importable")
        use_cholmod = backend == "cholmod" or (backend == "auto" and _cholmod_cholesky)
        a = sp.csc_matrix(a)
        if use_cholmod:
            self.backend = "cholmod"
            try:
                if symbolic is None:
                    self._f = _cholmod_cholesky(a)
                else:
                    a = a.sorted_indices()  # one canonical pattern per sparsity structure
                    key = (a.shape, a.nnz, hash(a.indptr.tobytes()), hash(a.indices.tobytes()))
                    if key not in symbolic:
                        if len(symbolic) >= 4:
                            symbolic.pop(next(iter(symbolic)))
                        symbolic[key] = _cholmod_analyze(a)
                    self._f = symbolic[key].cholesky(a)
            except Exception as exc:  # CholmodNotPositiveDefiniteError
                if "positive definite" in str(exc):
                    raise _NotPositiveDefinite(str(exc)) from None
                raise
        else:
            self.backend = "superlu"
            self._f = spla.splu(
                a,
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )
            if check_pd:
                if not np.array_equal(self._f.perm_r, self._f.perm_c):  # a zero pivot
                    raise _NotPositiveDefinite("SuperLU pivoted off the diagonal: A is singular")
                negative = int(np.count_nonzero(self._f.U.diagonal() <= 0.0))
                if negative:
                    raise _NotPositiveDefinite(f"{negative} pivots of the matrix are <= 0")

    def solve(self, b: NDArray) -> NDArray:
        if self.backend == "cholmod":
            return self._f(b)
        return self._f.solve(b)


def _shifted_solve(
    a: sp.csc_matrix, g: NDArray, backend: str, start: float = 0.0, symbolic: dict | None = None
) -> tuple[NDArray, float]:
    """The Newton step ``−(A + σ D) ⁻¹ g`` and σ, with σ = 0 if A is positive definite.

    Away from equilibrium the tangent of the neo-Hookean block can be
    indefinite (compressed, sheared elements at a patch rim). Then a
    Levenberg shift of the diagonal D = diag(A), σ = 10⁻⁴, 10⁻³, … 1, is
    added until the factorisation finds it positive definite
    (:class:`_SPDSolver`) and the step descends. The search starts a decade
    below the previous iteration's σ (*start*; each failed attempt costs a
    factorisation). One step of iterative refinement sharpens the solve (the
    block's tangent is ill-conditioned: κ/μ ≈ 714 and a 100:1 element-size ratio).
    """
    diag = sp.diags(np.abs(a.diagonal()))
    ladder = (0.0, 1e-4, 1e-3, 1e-2, 1e-1, 1.0)
    first = 0 if start <= 1e-4 else ladder.index(min(ladder, key=lambda v: abs(v - start))) - 1
    for sigma in ladder[first:]:
        mat = a if sigma == 0.0 else (a + sigma * diag).tocsc()
        try:
            solver = _SPDSolver(mat, backend, symbolic)
        except _NotPositiveDefinite:
            continue
        x = solver.solve(g)
        x += solver.solve(g - mat @ x)
        if float(g @ x) > 0.0:
            return -x, sigma
    return np.zeros_like(g), 1.0


# -- Newton minimisation with local nonlinear elimination ---------------------------------


@dataclass
class _Minimisation:
    """An energy minimisation in unknowns z: the whole block's or one local region's.

    ``energy(z)`` is ``inf`` where an element inverts; ``gradient`` and
    ``hessian`` may raise :class:`GeometryError` there. ``move(s)`` is the
    largest nodal displacement [µm] that a step s of the unknowns causes.
    ``noise`` is the round-off of ``energy`` [nN·µm].
    """

    energy: Callable[[NDArray], float]
    gradient: Callable[[NDArray], NDArray]
    hessian: Callable[[NDArray], sp.spmatrix]
    move: Callable[[NDArray], float]
    noise: float


@dataclass
class _Outcome:
    """The end of a :func:`_minimise` run: converged (``failure`` None) or why not."""

    z: NDArray  #: the last accepted iterate (its energy never exceeds the start's)
    energy: float
    gradient: NDArray | None  #: at z (None if it could not be evaluated)
    iterations: int
    residual: float
    failure: str | None


def _minimise(
    prob: _Minimisation,
    z: NDArray,
    *,
    tol: float,
    max_iter: int,
    max_step: float,
    backend: str,
    relax: Callable[[NDArray, NDArray, float], tuple[NDArray, float]] | None = None,
    symbolic: dict | None = None,
    label: str = "newton",
) -> _Outcome:
    """Newton's method on ``prob``: shifted tangent, step cap, Armijo backtracking.

    Each iteration solves with the tangent (Levenberg-shifted where it is
    indefinite, :func:`_shifted_solve`), caps the step so that no node moves
    more than ``max_step`` [µm], and backtracks on the energy (an inverted
    element has infinite energy, so a step never inverts one). Where the
    energy change is at round-off (``prob.noise``) a step that lowers the
    force norm is accepted instead. Converged when every gradient component is
    below ``tol``.

    Past ``max_iter`` iterations it goes on only while each iteration cuts
    the residual tenfold (an iteration that is converging quadratically is
    not thrown away), up to ``2 max_iter``.

    ``relax(z, g, res) -> (z, energy)`` runs after a *poor* step (one that
    the step cap or the backtracking shortened, or whose energy change was
    off the quadratic model's by more than 50 %): the block's nonlinear
    elimination of local snap-throughs. It must not raise the energy.
    Each iteration is logged (``logging.DEBUG``, logger ``cellase.substrate.fem``).
    """
    e = prob.energy(z)
    res, g, poor, sigma = math.inf, None, False, 0.0
    history: list[float] = []
    for it in range(2 * max_iter + 1):
        try:
            g = prob.gradient(z)
        except GeometryError:
            return _Outcome(z, e, None, it, res, "an element is inverted at the start")
        res = float(np.abs(g).max()) if g.size else 0.0
        if poor and relax is not None and res >= tol:
            z, e = relax(z, g, res)
            g = prob.gradient(z)
            res = float(np.abs(g).max())
        if res < tol:
            return _Outcome(z, e, g, it, res, None)
        history.append(res)
        # past max_iter only while converging fast (each iteration cuts the residual tenfold)
        if it >= max_iter and (it == 2 * max_iter or not res < 0.1 * history[-2]):
            return _Outcome(z, e, g, it, res, f"not converged in {max_iter} iterations")
        try:
            hess = prob.hessian(z)
        except GeometryError:
            return _Outcome(z, e, g, it, res, "an element is inverted")
        step, sigma = _shifted_solve(hess, g, backend, sigma, symbolic)
        slope = float(g @ step)
        if not slope < 0.0:  # no descent direction even with the largest shift
            return _Outcome(z, e, g, it, res, "no descent direction")
        largest = prob.move(step)
        alpha = min(1.0, max_step / largest) if largest > 0.0 else 1.0
        g_norm = float(np.linalg.norm(g))
        while True:  # backtracking on the energy (inversion -> inf -> shorter step)
            trial = z + alpha * step
            e_new = prob.energy(trial)
            if e_new <= e + 1e-4 * alpha * slope:
                break
            if abs(e_new - e) <= prob.noise:  # round-off: the force norm decides
                try:
                    g_new = prob.gradient(trial)
                except GeometryError:
                    g_new = None
                if g_new is not None and np.linalg.norm(g_new) < g_norm:
                    break
            if alpha < 1e-8:
                return _Outcome(z, e, g, it, res, "the line search found no lower energy")
            alpha *= 0.5
        predicted = -(alpha * slope + 0.5 * alpha**2 * float(step @ (hess @ step)))
        off_model = predicted > 100.0 * prob.noise and abs((e - e_new) / predicted - 1.0) > 0.5
        poor = alpha < 1.0 or off_model
        _log.debug(
            "%s %d: residual %.3e nN, energy %.10g nN·µm, step %.3g µm (alpha %.3g), "
            "shift %.0e, actual/predicted decrease %.3g",
            label, it, res, e_new, alpha * largest, alpha, sigma,
            (e - e_new) / predicted if predicted > 0 else math.nan,
        )  # fmt: skip
        z, e = trial, e_new
    raise AssertionError("unreachable: the loop returns by it == 2 max_iter")


class _LocalRegions:
    """Interior unknowns near the largest residuals, and local minimisations over them.

    The nonlinear elimination of the neo-Hookean block's Newton solve: at a
    patch rim that a large FA displacement compresses, the free surface
    folds (a crease; it snaps through between neighbouring load levels).
    The global Newton iteration then crawls, each step valid only over a few
    nm of the fold, and each costing a factorisation of the whole block.
    Here, the unknowns within ``radius`` of those whose residual is at least
    ``frac`` of the largest are relaxed with the rest of the block held
    fixed, by the same Newton iteration on the few elements they touch
    (milliseconds per iteration); the energy only decreases.
    """

    def __init__(self, sub: FEBlockSubstrate, radius: float, frac: float = 0.1):
        from scipy.spatial import cKDTree

        self.sub = sub
        self.radius, self.frac = float(radius), float(frac)
        self.prol = sub._prol_interior.tocsc()
        self.xyz = sub.p[:, sub._free_node].T  # (n_i, 3): the node of each interior unknown
        self.tree = cKDTree(self.xyz)
        nn, ne = sub.p.shape[1], sub.t.shape[1]
        self.node_elements = sp.csr_matrix(
            (np.ones(8 * ne), (sub.t.T.ravel(), np.repeat(np.arange(ne), 8))), shape=(nn, ne)
        )
        self.solves = 0
        self.iterations = 0

    def region(self, g_interior: NDArray) -> NDArray[np.int64]:
        """Interior unknowns within ``radius`` of those with ``|g| ≥ frac · max |g|``."""
        top = float(np.abs(g_interior).max())
        hot = np.flatnonzero(np.abs(g_interior) >= self.frac * top)
        centres = np.unique(self.xyz[hot], axis=0)
        near = self.tree.query_ball_point(centres, self.radius)
        return np.unique(np.concatenate([np.asarray(k, dtype=np.int64) for k in near]))

    def relax(self, r: NDArray, dofs: NDArray, tol: float, max_iter: int) -> NDArray:
        """r with its interior unknowns ``dofs`` minimised, every other unknown held."""
        from .neohookean import NeoHookeanBoxes

        sub, nh = self.sub, self.sub._nh
        pl = self.prol[:, dofs]
        plt = pl.T.tocsr()
        nodes = np.unique(pl.indices // 3)
        elements = np.unique(self.node_elements[nodes].indices)
        local = NeoHookeanBoxes(sub.p, sub.t[:, elements], nh.c10, nh.d1)
        x0 = sub._full(r)
        z0 = r[dofs]
        # round-off of the local energy: that of the block's share of it, or ~1e-13 of it
        noise = sub._energy_noise * float(local._vol.sum()) / sub._volume
        noise += 1e-13 * abs(local.energy(x0))

        def field(z):
            return x0 + pl @ (z - z0)

        prob = _Minimisation(
            energy=lambda z: local.energy(field(z)),
            gradient=lambda z: plt @ local.gradient(field(z)),
            hessian=lambda z: (plt @ local.hessian(field(z)) @ pl).tocsc(),
            move=lambda s: float(np.abs(pl @ s).max()),
            noise=noise,
        )
        out = _minimise(
            prob, z0, tol=tol, max_iter=max_iter, max_step=sub._max_step,
            backend=sub.model.solver, label="  local",
        )  # fmt: skip
        _log.debug(
            "  local: %d unknowns, %d elements, %d iterations, residual %.3e nN%s",
            len(dofs), len(elements), out.iterations, out.residual,
            "" if out.failure is None else f" ({out.failure})",
        )  # fmt: skip
        self.solves += 1
        self.iterations += out.iterations
        r = r.copy()
        r[dofs] = out.z  # converged or not, never above the start's energy
        return r


# -- the model ---------------------------------------------------------------------------


@dataclass(frozen=True)
class MeshInfo:
    """Size and cost of a bound FE block (for convergence studies and benchmarks)."""

    mesh: str  #: "tensor" or "octree"
    n_elements: int
    n_nodes: int
    n_dofs: int  #: unknowns after the Dirichlet, hanging-node and patch condensation
    patch_nodes: tuple[int, ...]  #: surface nodes in each FA's patch
    shape: tuple[int, int, int] | None  #: elements along x, y, z (tensor mesh)
    h_min: float  #: smallest element edge [µm]
    solver: str
    t_mesh: float  #: seconds: mesh and assembly pattern
    t_factor: float  #: last factorisation
    t_schur: float  #: last Schur complement (2n solves)


@dataclass(frozen=True)
class NewtonInfo:
    """How a nonlinear equilibrium solve of the block went."""

    iterations: int  #: Newton iterations, all increments
    residual: float  #: max |∂Π/∂r| over the unknowns at the end [nN]
    energy: float  #: Π − Π(pre-stretched) [nN·µm]
    wall_time: float  #: seconds
    increments: int = 1  #: converged load increments
    failed_increments: int = 0  #: increments that failed and were halved
    local_solves: int = 0  #: local relaxations (nonlinear elimination) run
    local_iterations: int = 0  #: Newton iterations of those, all together
    #: top-surface faces folded over (a corner's in-plane area ≤ 0: the surface overhangs
    #: itself, as in a crease; no self-contact is modelled, so it may overlap itself there)
    folded_faces: int = 0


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
    solver : {"auto", "cholmod", "superlu"}
        Sparse factorisation (auto: CHOLMOD when scikit-sparse is importable).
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
        if solver not in ("auto", "cholmod", "superlu"):
            raise ParameterError(f"solver = {solver!r}; expected 'auto', 'cholmod' or 'superlu'")
        self.solver = solver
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
        lam = Prestretch(area_strain).stretch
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
    (cached: the last few states and their tangents). :attr:`info` reports
    sizes and times, :attr:`newton` the last nonlinear solve.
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
        t0 = time.perf_counter()
        self._lo, self._hi = lo_b, hi_b
        shape = None
        if m.mesh == "tensor":
            xs = graded_coordinates(
                lo_b[0], hi_b[0], list(zip(ext_lo[:, 0], ext_hi[:, 0], strict=True)),
                m.h, m.growth, m.h_max,
            )  # fmt: skip
            ys = graded_coordinates(
                lo_b[1], hi_b[1], list(zip(ext_lo[:, 1], ext_hi[:, 1], strict=True)),
                m.h, m.growth, m.h_max,
            )  # fmt: skip
            dz = np.concatenate([[m.h], _graded_sizes(m.thickness - m.h, m.h, m.growth, m.h_max)])
            zs = np.concatenate([[-m.thickness], -m.thickness + np.cumsum(dz[::-1])])
            zs[-1] = 0.0
            from skfem import MeshHex

            tm = MeshHex.init_tensor(xs, ys, zs)
            p, t = tm.p, tm.t
            self._grid = (xs, ys)
            self._node_prol = None
            independent = np.arange(p.shape[1])
            shape = (len(xs) - 1, len(ys) - 1, len(zs) - 1)
        else:
            from .octree import octree_block

            om = octree_block(
                (lo_b[0], lo_b[1], -m.thickness),
                (hi_b[0], hi_b[1], 0.0),
                pos,
                (a, b),
                self.angles,
                m.h,
                growth_distance=m.growth_distance,
            )
            p, t = om.p, om.t
            self._octree = om
            self._node_prol = om.prolongation
            independent = om.independent
        self.p, self.t = p, t
        nn = p.shape[1]

        # patches: independent top-surface nodes inside each ellipse
        is_ind = np.zeros(nn, bool)
        is_ind[independent] = True
        top = np.flatnonzero((p[2] == 0.0) & is_ind)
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
        self._owner = owner

        # DOF classes of the independent nodes: fixed (lateral, bottom), patch x/y, free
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
        is_free = ~fixed_node[node] & ~is_fa & is_ind[node]
        free = np.flatnonzero(is_free)
        n_i = len(free)
        red = np.full(ndof, -1)
        red[free] = np.arange(n_i)
        red[is_fa] = n_i + 2 * own[is_fa] + comp[is_fa]
        used = np.flatnonzero(red >= 0)
        n_red = n_i + 2 * self.n_fa
        prol = sp.csr_matrix((np.ones(len(used)), (used, red[used])), shape=(ndof, n_red))
        if self._node_prol is not None:  # hanging nodes follow the independent ones
            hang = sp.kron(self._node_prol, sp.identity(3, format="csr"), format="csr")
            cols = (3 * np.asarray(independent)[:, None] + np.arange(3)).ravel()
            expand = sp.csr_matrix(
                (np.ones(len(cols)), (cols, np.arange(len(cols)))), shape=(ndof, len(cols))
            )
            prol = (hang @ (expand.T @ prol)).tocsr()
        self._prol = prol
        self._n_i = n_i

        # the homogeneous pre-stretched state (exact for the Q1 mesh: it is linear)
        lam = self.prestretch.stretch
        lam_z = m.thickness_stretch(self.prestretch.area_strain)
        self.thickness_stretch = lam_z
        hom = np.stack(
            [(lam - 1.0) * p[0], (lam - 1.0) * p[1], (lam_z - 1.0) * (p[2] + m.thickness)]
        )
        self._hom = hom.T.ravel()
        h_min = float((p[:, t].max(axis=1) - p[:, t].min(axis=1)).min())
        # the top faces, corners anticlockwise seen from above (local nodes 3, 6, 7, 5)
        self._top_faces = t[[3, 6, 7, 5]][:, np.flatnonzero(p[2, t].max(axis=0) == 0.0)]
        self._g: NDArray | None = None  # linear material: the cached compliance
        self._states: dict[bytes, NDArray] = {}
        self._tangents: dict[bytes, tuple[NDArray, float, float]] = {}
        self.newton: NewtonInfo | None = None
        # neo-Hookean: CHOLMOD's analyses of the tangent's patterns, reused by every Newton step
        self._symbolic: dict | None = None if m.material == "linear" else {}
        if m.material == "linear":
            kfull = _assemble(p, t, m.mu, m.kappa)
            self._nh = None
            self._e_pre = 0.0
        else:
            from .neohookean import NeoHookeanBoxes

            self._nh = NeoHookeanBoxes(p, t, 0.5 * m.mu, 2.0 / m.kappa)
            self._e_pre = self._nh.energy(self._hom)
            # Newton's step cap: one element edge at the patches per iteration
            self._max_step = h_min
            # round-off of Π: ~1e-14 of C10 × the block's volume × (strain + 1e-3)
            self._volume = m.size**2 * m.thickness
            self._energy_noise = 1e-14 * 0.5 * m.mu * self._volume * (abs(lam - 1.0) + 1e-3)
            self._free_node = free // 3  # the node of each interior unknown
            self._prol_interior = self._prol[:, :n_i].tocsr()
            self._local: _LocalRegions | None = None  # built at the first nonlinear solve
            self._failed_at: NDArray | None = None  # where the last increment failed
        t_mesh = time.perf_counter() - t0
        self._info_base = dict(
            mesh=m.mesh,
            n_elements=t.shape[1],
            n_nodes=nn,
            n_dofs=n_red,
            patch_nodes=tuple(int(v) for v in counts),
            shape=shape,
            h_min=h_min,
            t_mesh=t_mesh,
        )
        if self._nh is None:
            self._k, self._solver, self._k_if, tf, ts = self._condense(kfull)
            self._set_info(tf, ts)
        else:
            self._set_info(0.0, 0.0)
            zero = np.zeros(2 * self.n_fa)
            t0 = time.perf_counter()
            r, its, res, why = self._newton(np.zeros(n_red), fixed_fa=True)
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
        backend = getattr(getattr(self, "_solver", None), "backend", None)
        if backend is None:
            backend = (
                "cholmod" if (self.model.solver != "superlu" and _cholmod_cholesky) else "superlu"
            )
        self.info = MeshInfo(solver=backend, t_factor=t_factor, t_schur=t_schur, **self._info_base)

    # -- linear algebra ------------------------------------------------------------------
    def _condense(self, kfull: sp.spmatrix):
        """Schur complement on the FA DOFs of ``Pᵀ K P``: (S, solver of K_ii, K_if, times)."""
        n_i = self._n_i
        kred = (self._prol.T @ kfull @ self._prol).tocsc()
        k_ii = kred[:n_i, :n_i]
        k_if = kred[:n_i, n_i:].toarray()
        k_ff = kred[n_i:, n_i:].toarray()
        t0 = time.perf_counter()
        solver = _SPDSolver(k_ii, self.model.solver, self._symbolic, check_pd=not self.linear)
        t_fac = time.perf_counter() - t0
        t0 = time.perf_counter()
        schur = k_ff.copy()
        for s0 in range(0, k_if.shape[1], 64):
            x = solver.solve(k_if[:, s0 : s0 + 64])
            schur[:, s0 : s0 + 64] -= k_if.T @ x
        t_schur = time.perf_counter() - t0
        return 0.5 * (schur + schur.T), solver, k_if, t_fac, t_schur

    def _full(self, r: NDArray) -> NDArray:
        """Full nodal displacement (3 n_nodes,) from the pre-stretched state plus P r."""
        return self._hom + self._prol @ r

    def _reduced_hessian(self, r: NDArray) -> sp.csc_matrix:
        return (self._prol.T @ self._nh.hessian(self._full(r)) @ self._prol).tocsc()

    def _newton(
        self, r: NDArray, fixed_fa: bool, loads: NDArray | None = None
    ) -> tuple[NDArray | None, int, float, str | None]:
        """Minimise Π(hom + P r) − loads·U over the interior (and the FA DOFs unless fixed).

        :func:`_minimise` with the nonlinear elimination of local snap-throughs
        (:class:`_LocalRegions`). Returns (r, iterations, residual, None) or,
        when it does not converge within ``max_newton`` iterations (or finds no
        descent), (None, iterations, residual, why); the caller shortens the
        increment.
        """
        m, nh = self.model, self._nh
        n_i = self._n_i
        n_z = n_i if fixed_fa else len(r)
        ext = np.zeros(n_z)
        if loads is not None:
            ext[n_i:] = loads
        prol = self._prol_interior if fixed_fa else self._prol
        base = r.copy()

        def state(z):  # the reduced state r with its unknowns z (the FA DOFs from base if fixed)
            rr = base.copy()
            rr[:n_z] = z
            return rr

        def full(z):
            return self._full(state(z))

        def gradient(z):
            return (prol.T @ nh.gradient(full(z))) - ext

        prob = _Minimisation(
            energy=lambda z: nh.energy(full(z)) - ext @ z,
            gradient=gradient,
            hessian=lambda z: (prol.T @ nh.hessian(full(z)) @ prol).tocsc(),
            move=lambda s: float(np.abs(prol @ s).max()),
            noise=self._energy_noise,
        )
        if self._local is None:
            self._local = _LocalRegions(self, radius=3.0 * self._max_step)
        local = self._local

        def relax(z, g, res):
            dofs = local.region(g[:n_i])
            if len(dofs) > n_i // 4:  # not local: leave it to the global iteration
                return z, prob.energy(z)
            rr = local.relax(
                state(z), dofs, tol=max(m.newton_tol, 1e-3 * res), max_iter=m.max_newton
            )
            return rr[:n_z], prob.energy(rr[:n_z])

        out = _minimise(
            prob, r[:n_z].copy(), tol=m.newton_tol, max_iter=m.max_newton,
            max_step=self._max_step, backend=m.solver, relax=relax, symbolic=self._symbolic,
        )  # fmt: skip
        if out.failure is not None:
            if out.gradient is not None and n_i:  # where the residual is largest
                self._failed_at = self.p[:, self._free_node[np.argmax(np.abs(out.gradient[:n_i]))]]
            return None, out.iterations, out.residual, out.failure
        return state(out.z), out.iterations, out.residual, None

    def _increment(
        self, r0: NDArray, target: NDArray, fixed_fa: bool
    ) -> tuple[NDArray | None, int, float, str | None]:
        """One load increment from the equilibrium r0 to ``target`` (see :meth:`_solve`)."""
        n_i = self._n_i
        if not fixed_fa:  # the first Newton step (full tangent) is the predictor
            return self._newton(r0, False, target)
        # tangent predictor: the interior's linear response to the moved patches
        try:
            kred = self._reduced_hessian(r0)
            g0 = self._prol.T @ self._nh.gradient(self._full(r0))
            solver = _SPDSolver(kred[:n_i, :n_i], self.model.solver, self._symbolic)
        except (_NotPositiveDefinite, GeometryError):
            return None, 0, math.inf, "the tangent at the start is not positive definite"
        r = r0.copy()
        r[n_i:] = target
        r[:n_i] -= solver.solve(g0[:n_i] + kred[:n_i, n_i:] @ (target - r0[n_i:]))
        if not math.isfinite(self._nh.energy(self._full(r))):
            j_min, theta = self._nh.jacobians(self._full(r))
            worst = int(np.argmin(np.minimum(j_min, theta)))
            self._failed_at = self.p[:, self.t[:, worst]].mean(axis=1)
            return None, 0, math.inf, "the tangent predictor inverts an element"
        return self._newton(r, True)

    def _solve(self, r0: NDArray, target: NDArray, fixed_fa: bool) -> NDArray:
        """Equilibrium from the equilibrated state r0 to a new FA displacement or load target.

        ``fixed_fa``: target = FA displacements (2n,), else FA loads (2n,).
        r0 is an equilibrium state (under its own FA displacements or loads).
        Adaptive load stepping along the straight path from r0's FA
        displacements (loads) to the target: each increment is a tangent
        predictor (the interior's response to the moved patches, or the first
        full Newton step under the added load) corrected by :meth:`_newton`;
        an increment that fails (an inverting predictor, no convergence) is
        halved and restarted from the last converged state, and after an
        increment that converged in few iterations the next one is doubled.
        Gives up (:class:`GeometryError`, naming where it failed and the FA
        next to it) when the increment falls below ``2⁻¹⁰`` of the path.
        """
        n_i = self._n_i
        m = self.model
        t_start = time.perf_counter()
        start = r0[n_i:].copy() if fixed_fa else self._load_of(r0)
        t, dt, r = 0.0, 1.0, r0
        iterations = increments = failed = 0
        local0 = (self._local.solves, self._local.iterations) if self._local else (0, 0)
        res, why = math.inf, None
        while t < 1.0:
            dt = min(dt, 1.0 - t)  # (a halving must shorten the actual increment)
            t1 = 1.0 if dt == 1.0 - t else t + dt
            goal = target if t1 == 1.0 else start + t1 * (target - start)
            out, its, res, why = self._increment(r, goal, fixed_fa)
            iterations += its
            _log.info(
                "increment %.4g -> %.4g of the path: %s after %d iterations, residual %.3e nN",
                t, t1, "converged" if out is not None else f"failed ({why})", its, res,
            )  # fmt: skip
            if out is None:
                failed += 1
                dt *= 0.5
                if dt < 2.0**-10:
                    raise GeometryError(self._no_equilibrium(t, fixed_fa, res, why))
                continue
            r, t = out, t1
            increments += 1
            if its <= m.max_newton // 3:
                dt *= 2.0
        local = self._local
        d = self._full(r)
        self.newton = NewtonInfo(
            iterations=iterations,
            residual=res,
            energy=self._nh.energy(d) - self._e_pre,
            wall_time=time.perf_counter() - t_start,
            increments=increments,
            failed_increments=failed,
            local_solves=(local.solves - local0[0]) if local else 0,
            local_iterations=(local.iterations - local0[1]) if local else 0,
            folded_faces=len(self._folds(d)),
        )
        return r

    def _folds(self, d: NDArray) -> NDArray[np.int64]:
        """Indices (into ``_top_faces``) of the top faces that displacement d folds over.

        A face is folded where the in-plane area at one of its corners (the z
        component of the corner's edge cross product) is ≤ 0: seen from above,
        the deformed surface overhangs itself there.
        """
        q = self._top_faces
        x = (self.p + d.reshape(-1, 3).T)[:2, q]  # (2, 4, m)
        nxt, prv = np.roll(x, -1, axis=1) - x, np.roll(x, 1, axis=1) - x
        area = nxt[0] * prv[1] - nxt[1] * prv[0]  # (4, m)
        return np.flatnonzero(area.min(axis=0) <= 0.0)

    def _no_equilibrium(self, t: float, fixed_fa: bool, res: float, why: str | None) -> str:
        """The message of a failed solve: how far it got, where the residual is largest."""
        what = "FA displacements" if fixed_fa else "FA loads"
        where = ""
        if self._failed_at is not None:
            x = self._failed_at
            fa = int(np.argmin(np.linalg.norm(self.positions - x[:2], axis=1)))
            kind = "inverted element" if why and "inverts" in why else "largest residual"
            where = (
                f"; the {kind} is at ({x[0]:.2f}, {x[1]:.2f}, {x[2]:.2f}) µm, next to FA {fa} "
                f"at {self.positions[fa].round(2).tolist()} µm"
            )
        return (
            f"the neo-Hookean block found no equilibrium on the way to the target {what}: "
            f"converged to {100 * t:.1f} % of the way, then even an increment of 2^-10 of it "
            f"failed ({why}; last residual {res:.3g} nN){where}. The FA displacements or "
            "loads are too large for the mesh near the patches: refine h, or reduce them"
        )

    def _load_of(self, r: NDArray) -> NDArray:
        """The FA loads (force on the substrate, 2n) that hold state r in equilibrium."""
        return (self._prol.T @ self._nh.gradient(self._full(r)))[self._n_i :]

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
        uu = np.zeros((self.n_fa, 2)) if u is None else self._vector(u, "u")
        if self._nh is None:
            return self._k
        key = uu.ravel().tobytes()
        if key not in self._tangents:
            hess = self._nh.hessian(self._full(self._state(uu)))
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
        uu = self._vector(u, "u")
        if self._nh is None:
            return -(self._k @ uu.ravel()).reshape(-1, 2)
        r = self._state(uu)
        g = self._prol.T @ self._nh.gradient(self._full(r))
        return -g[self._n_i :].reshape(-1, 2)

    def energy(self, u: ArrayLike) -> float:
        """Strain energy [nN·µm] stored by FA displacements u, relative to the pre-stretch."""
        uu = self._vector(u, "u")
        if self._nh is None:
            return 0.5 * float(uu.ravel() @ (self._k @ uu.ravel()))
        return self._nh.energy(self._full(self._state(uu))) - self._e_pre

    def fa_displacements(self, loads: ArrayLike) -> NDArray[np.float64]:
        """FA displacements u (n, 2) [µm] under FA loads (force on the substrate) [nN]."""
        f = self._vector(loads, "loads")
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
        return self._field(self._vector(u, "u")).reshape(-1, 3).T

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
        d = self._field(self._vector(u, "u")) + self._hom
        faces = self._top_faces[:, self._folds(d)]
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
        xs, ys = self._grid
        node = np.full((len(xs), len(ys)), -1)
        top = np.flatnonzero(self.p[2] == 0.0)
        node[np.searchsorted(xs, self.p[0, top]), np.searchsorted(ys, self.p[1, top])] = top
        i = np.clip(np.searchsorted(xs, flat[:, 0], side="right") - 1, 0, len(xs) - 2)
        j = np.clip(np.searchsorted(ys, flat[:, 1], side="right") - 1, 0, len(ys) - 2)
        tx = (flat[:, 0] - xs[i]) / (xs[i + 1] - xs[i])
        ty = (flat[:, 1] - ys[j]) / (ys[j + 1] - ys[j])
        cols = np.stack([node[i, j], node[i + 1, j], node[i, j + 1], node[i + 1, j + 1]], 1)
        w = np.stack([(1 - tx) * (1 - ty), tx * (1 - ty), (1 - tx) * ty, tx * ty], 1)
        rows = np.repeat(np.arange(len(flat)), 4)
        return sp.csr_matrix((w.ravel(), (rows, cols.ravel())), shape=(len(flat), self.p.shape[1]))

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
        uu = self.fa_displacements(loads) if loads is not None else self._vector(u, "u")
        pts = as_points(points, "points")
        w = self.surface_matrix(pts)
        field = self._field(uu).reshape(-1, 3)
        res = (w @ field[:, :2]).reshape(pts.shape)
        if include_prestretch:
            res = res + self.prestretch.displacement(pts)
        return res
