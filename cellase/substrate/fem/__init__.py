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
equilibrium by adaptive load stepping (:meth:`~.solver.NeoHookeanEquilibrium.solve`):
each increment is a tangent predictor (the interior's linear response to the
moved patches, or the first full Newton step under the added load) and a
Newton correction; an increment that fails (a predictor that inverts an
element, or no convergence within ``max_newton`` iterations) is halved and
restarted from the last converged state, an easy one (≤ ``max_newton`` / 3
iterations) doubles the next. Newton (:func:`~.solver.minimise`) minimises Π: the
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
are relaxed with the rest of the block held (:class:`~.solver.LocalRegions`: the same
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

Sparse solver (:mod:`cellase.linalg`): MKL's PARDISO when MKL is installed,
else CHOLMOD (scikit-sparse) when importable, else SciPy's SuperLU with a
symmetric (minimum-degree on Aᵀ + A) ordering (not QDLDL, the networks'
default: without supernodes it is 2–3× slower on these 3-D tangents); all
refuse a tangent that is not positive definite.

Modules
-------
:mod:`~cellase.substrate.fem.mesh`
    Graded coordinates, the tensor and octree meshes, FA patches, the
    prolongation of the reduced unknowns, :class:`MeshInfo`.
:mod:`~cellase.substrate.fem.assembly`
    The Q1-SRI element kernels and the stiffness assembly.
:mod:`~cellase.substrate.fem.solver`
    Newton minimisation, the local nonlinear elimination, the neo-Hookean
    block's load increments, :class:`NewtonInfo`.
:mod:`~cellase.substrate.fem.block`
    :class:`FEBlock` and :class:`FEBlockSubstrate`.
"""

from __future__ import annotations

from .assembly import assemble_stiffness, box_tensors, box_volumes
from .block import FEBlock, FEBlockSubstrate
from .mesh import MeshInfo, graded_coordinates, graded_sizes
from .solver import NewtonInfo

__all__ = [
    "FEBlock",
    "FEBlockSubstrate",
    "MeshInfo",
    "NewtonInfo",
    "assemble_stiffness",
    "box_tensors",
    "box_volumes",
    "graded_coordinates",
    "graded_sizes",
]
