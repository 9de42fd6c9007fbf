"""The finite-element substrate block (cellase.substrate.fem, FEBlock).

References are independent of the implementation: scikit-fem's own assembly
of the same bilinear form, the residual of the full (uncondensed) system,
the analytic rigid-patch estimate and the Layer Green's function.
"""

import numpy as np
import pytest
from skfem import Basis, BilinearForm, ElementHex1, ElementVectorH1, MeshHex
from skfem.helpers import ddot, sym_grad, trace

from cellase.errors import GeometryError, ParameterError
from cellase.substrate import FEBlock, Layer, fem

MU, KAPPA = 2.332, 2.0 / 1.2008e-3
#: Rigid 2 × 1 µm bonded patch on the half-space at E = 7 kPa (FACTS.md) [nN/µm]
RIGID_ALONG, RIGID_ACROSS = 8.6, 9.6
#: A small, fast block for unit tests (single FA stiffness within 0.5 % of the
#: 1000 × 100 µm block at the same h; growth 2 vs 1.5 changes it by 0.4 %)
SMALL = dict(size=200.0, thickness=50.0, h=0.5, growth=2.0)


@pytest.fixture(scope="module")
def single():
    return FEBlock(**SMALL).bind([[0.0, 0.0]], orientations=[0.0])


def test_kernel_matches_scikit_fem():
    """Einsum Q1-SRI assembly = scikit-fem (2×2×2 deviatoric + 1-point volumetric)."""
    m = MeshHex.init_tensor(
        np.array([0, 0.5, 1.3, 3]), np.array([0, 1.0, 1.7]), np.array([-2, -0.4, 0])
    )
    e = ElementVectorH1(ElementHex1())

    @BilinearForm
    def dev(u, v, w):
        eu, ev = sym_grad(u), sym_grad(v)
        return 2 * MU * ddot(eu, ev) - 2 * MU / 3 * trace(eu) * trace(ev)

    @BilinearForm
    def vol(u, v, w):
        return KAPPA * trace(sym_grad(u)) * trace(sym_grad(v))

    centre = (np.full((3, 1), 0.5), np.ones(1))
    k = dev.assemble(Basis(m, e, intorder=3)) + vol.assemble(Basis(m, e, quadrature=centre))
    perm = Basis(m, e).nodal_dofs.T.ravel()  # DOF 3 node + comp -> scikit-fem's
    mine = fem._assemble(m.p, m.t, MU, KAPPA)
    assert abs(k[perm][:, perm] - mine).max() < 1e-12 * abs(mine).max()


def test_graded_coordinates():
    x = fem.graded_coordinates(-500.0, 500.0, [(-3.0, 3.0), (40.0, 46.0)], 0.5, 1.5)
    assert x[0] == -500.0 and x[-1] == 500.0 and np.all(np.diff(x) > 0)
    dx = np.diff(x)
    fine = ((x[:-1] >= -3.0) & (x[1:] <= 3.0)) | ((x[:-1] >= 40.0) & (x[1:] <= 46.0))
    assert np.all(dx[fine] <= 0.5 + 1e-12)
    assert dx.max() > 50.0  # graded out to the faces
    ratio = dx[1:] / dx[:-1]
    assert np.all((ratio < 1.5 * 1.35) & (ratio > 1 / (1.5 * 1.35)))  # smooth grading


def test_single_fa_stiffness(single):
    """Symmetric PD, no x–y coupling along the patch axes, near the rigid-patch estimate."""
    k = single.stiffness()
    assert k.shape == (2, 2)
    assert np.allclose(k, k.T) and np.all(np.linalg.eigvalsh(k) > 0)
    assert abs(k[0, 1]) < 1e-8 * k[0, 0]
    assert abs(k[0, 0] / RIGID_ALONG - 1) < 0.10  # 8.14 at h = 0.5
    assert abs(k[1, 1] / RIGID_ACROSS - 1) < 0.10  # 9.84
    assert single.info.patch_nodes == (7,)


def test_rotated_patch_swaps_axes(single):
    rot = FEBlock(**SMALL).bind([[0.0, 0.0]], orientations=[np.pi / 2]).stiffness()
    k = single.stiffness()
    assert np.allclose(rot.diagonal(), k.diagonal()[::-1], rtol=1e-8)


def test_forces_are_the_patch_reactions(single):
    """−forces(u) = the residual K U of the full system summed over each patch's nodes."""
    u = np.array([[0.1, -0.05]])
    f = single.forces(u)
    assert np.allclose(f, -(single.stiffness() @ u.ravel()).reshape(-1, 2))
    assert np.isclose(single.energy(u), 0.5 * u.ravel() @ single.stiffness() @ u.ravel())
    field = single.displacement_field(u)  # (3, n_nodes)
    m = single.model
    kfull = fem._assemble(single.mesh.p, single.mesh.t, m.mu, m.kappa)
    r = (kfull @ field.T.ravel()).reshape(-1, 3)
    p = single.mesh.p
    rel = p[:2].T - single.positions[0]
    inside = (p[2] == 0) & ((rel[:, 0] / 1.0) ** 2 + (rel[:, 1] / 0.5) ** 2 <= 1 + 1e-9)
    assert inside.sum() == 7
    assert np.allclose(field[:2, inside].T, u[0])  # rigid patch
    assert np.allclose(r[inside, :2].sum(axis=0), -f[0], rtol=1e-8)
    # free nodes are in equilibrium (the z of the patch nodes too: z is free)
    fixed = (
        (np.abs(np.abs(p[0]) - 100) < 1e-9)
        | (np.abs(np.abs(p[1]) - 100) < 1e-9)
        | (np.abs(p[2] + 50) < 1e-9)
    )
    free = ~fixed & ~inside
    assert np.abs(r[free]).max() < 1e-8 * np.abs(f).max()
    assert np.abs(r[inside, 2]).max() < 1e-8 * np.abs(f).max()


def test_surface_displacement(single):
    u = np.array([[0.1, 0.0]])
    s = single.surface_displacement([[0.0, 0.0], [0.25, 0.0], [20.0, 0.0], [0.0, 20.0]], u=u)
    assert np.allclose(s[:2], u)  # on the rigid patch (between two patch nodes)
    assert 0 < s[2, 0] < 0.1 * u[0, 0] and 0 < s[3, 0] < 0.1 * u[0, 0]
    loads = (single.stiffness() @ u.ravel()).reshape(-1, 2)
    s2 = single.surface_displacement([[0.0, 0.0]], loads)
    assert np.allclose(s2, u)
    with pytest.raises(GeometryError, match="outside the block"):
        single.surface_displacement([[150.0, 0.0]], u=u)
    with pytest.raises(ParameterError, match="exactly one"):
        single.surface_displacement([[0.0, 0.0]])


def test_superlu_matches_cholmod():
    pytest.importorskip("sksparse.cholmod")
    kw = dict(size=60.0, thickness=20.0, h=0.5, growth=2.0)
    a = FEBlock(solver="superlu", **kw).bind([[0.0, 0.0]], [0.3]).stiffness()
    b = FEBlock(solver="cholmod", **kw).bind([[0.0, 0.0]], [0.3]).stiffness()
    assert np.allclose(a, b, rtol=1e-9)


def test_far_fas_decouple_and_match_layer():
    """Two FAs 40 µm apart: PD, weak coupling of the sign and size of the Layer kernel."""
    pos = [[0.0, 0.0], [40.0, 0.0]]
    sub = FEBlock(**SMALL).bind(pos, orientations=[0.0, 0.0])
    k = sub.stiffness()
    assert np.allclose(k, k.T) and np.all(np.linalg.eigvalsh(k) > 0)
    assert np.abs(k[:2, 2:]).max() < 0.05 * k[0, 0]
    single = FEBlock(**SMALL).bind([pos[0]], orientations=[0.0]).stiffness()
    assert np.allclose(k[:2, :2], single, rtol=0.01)  # each as if alone
    g = sub.compliance()
    gl = Layer(thickness=50.0).bind(pos, orientations=[0.0, 0.0]).compliance()
    # Cross compliance vs the (infinite) layer. Measured FE/Layer: along the
    # line 0.84 (growth 2), 0.87 (1.5), 0.88 (1.5, h_max 4); across it only
    # 0.43-0.54 -- not yet explained (the 200 µm block with fixed sides 60 µm
    # from an FA is one suspect). Self terms: 0.98 along, 0.91 across.
    assert abs(g[0, 2] / gl[0, 2] - 1) < 0.20
    assert 0 < g[1, 3] < gl[1, 3]
    assert abs(g[0, 0] / gl[0, 0] - 1) < 0.10 and abs(g[1, 1] / gl[1, 1] - 1) < 0.15


def test_errors():
    with pytest.raises(ParameterError, match="refine the surface mesh"):
        FEBlock(size=100.0, thickness=20.0, h=1.0).bind([[0.0, 0.0]], [0.0])
    with pytest.raises(NotImplementedError, match="pre-stretch"):
        FEBlock().bind([[0.0, 0.0]], [0.0], area_strain=0.1)
    with pytest.raises(NotImplementedError, match="neo-hookean"):
        FEBlock(material="neo-hookean")
    with pytest.raises(GeometryError, match="not inside the block"):
        FEBlock(size=100.0, center=(0.0, 0.0)).bind([[49.0, 0.0]], [0.0])
    with pytest.raises(ParameterError, match="growth"):
        FEBlock(growth=0.5)
    with pytest.raises(ParameterError, match="nu"):
        FEBlock(nu=0.5)
