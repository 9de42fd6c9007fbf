"""The finite-element substrate block (cellase.substrate.fem, FEBlock).

References are independent of the implementation: scikit-fem's own assembly
of the same bilinear form, the residual of the full (uncondensed) system,
the analytic rigid-patch estimate and the Layer Green's function.
"""

import numpy as np
import pytest
import scipy.sparse as sp
from networks import need_backend
from skfem import Basis, BilinearForm, ElementHex1, ElementVectorH1, MeshHex
from skfem.helpers import ddot, sym_grad, trace

from cellase import linalg
from cellase.errors import GeometryError, ParameterError
from cellase.substrate import FEBlock, Layer, fem
from cellase.substrate.neohookean import NeoHookeanBoxes

MU, KAPPA = 2.332, 2.0 / 1.2008e-3
#: Rigid 2 × 1 µm bonded patch on the half-space at E = 7 kPa (FACTS.md) [nN/µm]
RIGID_ALONG, RIGID_ACROSS = 8.6, 9.6
#: A small, fast block for unit tests (single FA stiffness within 0.5 % of the
#: 1000 × 100 µm block at the same h; growth 2 vs 1.5 changes it by 0.4 %)
SMALL = dict(size=200.0, thickness=50.0, h=0.5, growth=2.0, mesh="tensor")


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
    mine = fem.assemble_stiffness(m.p, m.t, MU, KAPPA)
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
    kfull = fem.assemble_stiffness(single.p, single.t, m.mu, m.kappa)
    r = (kfull @ field.T.ravel()).reshape(-1, 3)
    p = single.p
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


@pytest.mark.parametrize("other", ["cholmod", "qdldl", "pardiso"])
def test_superlu_matches_the_other_backends(other):
    need_backend(other)
    kw = dict(size=60.0, thickness=20.0, h=0.5, growth=2.0, mesh="tensor")
    a = FEBlock(solver="superlu", **kw).bind([[0.0, 0.0]], [0.3]).stiffness()
    b = FEBlock(solver=other, **kw).bind([[0.0, 0.0]], [0.3]).stiffness()
    assert np.allclose(a, b, rtol=1e-9)


@pytest.mark.parametrize("backend", ["superlu", "cholmod", "qdldl", "pardiso"])
def test_spd_solver_detects_indefinite(backend):
    """Every backend refuses a matrix that is not positive definite (Sylvester's inertia)."""
    need_backend(backend)
    rng = np.random.default_rng(3)
    a = sp.random(200, 200, density=0.03, random_state=rng)
    a = (a + a.T).tocsc()
    lam = np.linalg.eigvalsh(a.toarray())
    spd = (a + (0.5 - lam[0]) * sp.identity(200)).tocsc()  # smallest eigenvalue 0.5
    x = linalg.factorize(spd, backend).solve(np.ones(200))
    assert np.allclose(spd @ x, 1.0)
    indefinite = (a - np.median(lam) * sp.identity(200)).tocsc()  # half its eigenvalues < 0
    with pytest.raises(linalg.NotPositiveDefiniteError):
        linalg.factorize(indefinite, backend)
    one_negative = (a - 0.5 * (lam[0] + lam[1]) * sp.identity(200)).tocsc()
    with pytest.raises(linalg.NotPositiveDefiniteError):
        linalg.factorize(one_negative, backend)
    if backend not in ("cholmod", "pardiso"):  # the linear material skips the test
        # (CHOLMOD's and PARDISO's Cholesky factorisations always make it)
        x = linalg.factorize(indefinite, backend, check_pd=False).solve(np.ones(200))
        assert np.allclose(indefinite @ x, 1.0)


def test_spd_solver_vocabulary():
    """One backend vocabulary ("splu" kept as an alias), one error for a bad name."""
    spd = sp.csc_matrix(np.array([[4.0, 1.0], [1.0, 3.0]]))
    assert linalg.factorize(spd, "splu").backend == "superlu"
    auto = "qdldl" if linalg.HAVE_QDLDL else "cholmod" if linalg.HAVE_CHOLMOD else "superlu"
    assert linalg.resolve_backend("auto") == auto
    with pytest.raises(ParameterError, match=r"'lu' is not known; valid: 'auto', 'cholmod'"):
        linalg.factorize(spd, "lu")
    with pytest.raises(ParameterError, match="solver = 'lu' is not known"):
        FEBlock(solver="lu")
    assert FEBlock(solver="splu").solver == "superlu"
    if not linalg.HAVE_CHOLMOD:
        with pytest.raises(ParameterError, match="needs scikit-sparse"):
            linalg.resolve_backend("cholmod")
    # catchable as the FE block's former ArithmeticError and SuperLU's RuntimeError
    assert issubclass(linalg.NotPositiveDefiniteError, ArithmeticError)
    assert issubclass(linalg.NotPositiveDefiniteError, RuntimeError)
    singular = sp.csc_matrix(np.array([[1.0, 0.0], [0.0, 0.0]]))
    with pytest.raises(linalg.NotPositiveDefiniteError, match="singular"):
        linalg.factorize(singular, "superlu", check_pd=False)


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
        FEBlock(size=100.0, thickness=20.0, h=1.0, mesh="tensor").bind([[0.0, 0.0]], [0.0])
    with pytest.raises(GeometryError, match="not inside the block"):
        FEBlock(size=100.0, center=(0.0, 0.0)).bind([[49.0, 0.0]], [0.0])
    with pytest.raises(ParameterError, match="growth"):
        FEBlock(growth=0.5)
    with pytest.raises(ParameterError, match="nu"):
        FEBlock(nu=0.5)
    with pytest.raises(ParameterError, match="material"):
        FEBlock(material="mooney")
    with pytest.raises(ParameterError, match="linear material only"):
        FEBlock(material="neo-hookean", E=10.0)
    with pytest.raises(ParameterError, match="mesh"):
        FEBlock(mesh="tets")


# -- the octree mesh ---------------------------------------------------------------------

OCT = dict(size=200.0, thickness=50.0, h=0.5, growth_distance=2.0)


def test_octree_block_reactions_balance():
    """Hanging nodes: free independent DOFs in equilibrium, patch reactions = −forces."""
    sub = FEBlock(**OCT).bind([[0.0, 0.0], [3.0, 1.0]], orientations=[0.0, 0.7])
    assert sub.info.mesh == "octree" and len(sub._octree.hanging) > 0
    u = np.array([[0.1, -0.05], [-0.02, 0.08]])
    f = sub.forces(u)
    field = sub.displacement_field(u)
    kfull = fem.assemble_stiffness(sub.p, sub.t, sub.model.mu, sub.model.kappa)
    r_red = sub._prol.T @ (kfull @ field.T.ravel())  # residual on the reduced unknowns
    assert np.abs(r_red[: sub._n_i]).max() < 1e-8 * np.abs(f).max()
    assert np.allclose(r_red[sub._n_i :].reshape(-1, 2), -f, rtol=1e-8)
    # the patches move rigidly; hanging nodes follow their masters (continuous field)
    for k in range(2):
        assert np.allclose(field[:2, sub._owner == k].T, u[k])
    k = sub.stiffness()
    assert np.allclose(k, k.T) and np.all(np.linalg.eigvalsh(k) > 0)


def test_octree_convergence_in_grading():
    """More elements away from the patch (growth_distance) changes K by < 1 % from 2 to 3."""
    k2 = FEBlock(**OCT).bind([[0.0, 0.0]], [0.0]).stiffness().diagonal()
    k3 = FEBlock(**{**OCT, "growth_distance": 3.0}).bind([[0.0, 0.0]], [0.0]).stiffness()
    assert np.all(np.abs(k3.diagonal() / k2 - 1) < 0.01)
    assert np.all(k3.diagonal() < k2)  # a finer mesh is softer


# -- neo-Hookean -------------------------------------------------------------------------

#: a tiny octree block: the neo-Hookean tests factorise it ~40 times
TINY = dict(size=60.0, thickness=20.0, h=0.5, growth_distance=1.0)


def test_neohookean_element_derivatives():
    """Gradient and Hessian = finite differences of the energy; at u = 0 the B-bar element."""
    m = MeshHex.init_tensor(
        np.array([0, 0.5, 1.3, 3.0]), np.array([0, 1.0, 1.7]), np.array([-2, -0.4, 0.0])
    )
    nh = NeoHookeanBoxes(m.p, m.t, MU / 2, 2 / KAPPA, chunk=5)
    d = 0.05 * np.random.default_rng(0).standard_normal(3 * m.p.shape[1])
    eye, eps = np.eye(len(d)), 1e-6
    g_fd = [(nh.energy(d + eps * e) - nh.energy(d - eps * e)) / (2 * eps) for e in eye]
    assert np.allclose(nh.gradient(d), g_fd, rtol=0, atol=1e-8 * np.abs(g_fd).max())
    h_fd = np.array(
        [(nh.gradient(d + eps * e) - nh.gradient(d - eps * e)) / (2 * eps) for e in eye]
    )
    h = nh.hessian(d).toarray()
    assert np.abs(h - h_fd).max() < 1e-8 * np.abs(h).max()
    assert np.abs(h - h.T).max() < 1e-12 * np.abs(h).max()
    lin = fem.assemble_stiffness(m.p, m.t, MU, KAPPA).toarray()
    assert np.abs(nh.hessian(0 * d).toarray() - lin).max() < 1e-12 * np.abs(lin).max()
    inverted = np.zeros_like(d)
    inverted[2::3] = -3.0 * (m.p[2] + 2.0)  # squash every element through itself
    assert nh.energy(inverted) == np.inf


@pytest.fixture(scope="module")
def tiny_pair():
    lin = FEBlock(**TINY).bind([[0.0, 0.0]], [0.3])
    nh = FEBlock(material="neo-hookean", **TINY).bind([[0.0, 0.0]], [0.3])
    return lin, nh


def test_neohookean_small_strain_limit(tiny_pair):
    lin, nh = tiny_pair
    assert np.allclose(nh.stiffness(), lin.stiffness(), rtol=1e-9)
    u = np.array([[0.01, 0.004]])
    assert np.allclose(nh.forces(u), lin.forces(u), rtol=2e-3)
    assert nh.energy(u) == pytest.approx(lin.energy(u), rel=2e-3)


def test_neohookean_consistent_tangent(tiny_pair):
    """At 0.4 µm: forces = −dE/du, stiffness = −df/du (FD), and the response is nonlinear."""
    lin, nh = tiny_pair
    u, eps = np.array([[0.4, 0.12]]), 1e-4
    f, k = nh.forces(u), nh.stiffness(u)
    assert nh.newton.residual < nh.model.newton_tol
    for c in range(2):
        du = np.zeros((1, 2))
        du[0, c] = eps
        de = (nh.energy(u + du) - nh.energy(u - du)) / (2 * eps)
        assert -de == pytest.approx(f[0, c], rel=1e-6)
        df = (nh.forces(u + du) - nh.forces(u - du)).ravel() / (2 * eps)
        assert np.allclose(-df, k[:, c], rtol=1e-5, atol=1e-6 * np.abs(k).max())
    assert np.abs(f - lin.forces(u)).max() > 0.01 * np.abs(f).max()  # finite strain shows
    loads = -f
    assert np.allclose(nh.fa_displacements(loads), u, atol=1e-9)


def test_neohookean_prestretch():
    """10 %: the homogeneous state is exact (ε_A = 0.10 at the surface); K about it differs."""
    nh = FEBlock(material="neo-hookean", **TINY).bind([[0.0, 0.0]], [0.3], area_strain=0.1)
    assert nh.newton.iterations <= 1 and nh.newton.residual < nh.model.newton_tol
    lam_z = nh.thickness_stretch
    assert 1.1 * lam_z == pytest.approx(1.0, abs=5e-4)  # nearly incompressible
    loads = np.array([[1.0, -0.5]])
    pts = np.array([[20.0, 20.0], [20.5, 20.0], [20.0, 20.5]])
    w = nh.surface_displacement(pts, loads, include_prestretch=True)
    f = np.eye(2) + np.stack([(w[1] - w[0]) / 0.5, (w[2] - w[0]) / 0.5], axis=1)
    assert np.linalg.det(f) - 1 == pytest.approx(0.10, abs=2e-3)  # far from the FA
    w0 = nh.surface_displacement(pts, np.zeros((1, 2)), include_prestretch=True)
    f0 = np.eye(2) + np.stack([(w0[1] - w0[0]) / 0.5, (w0[2] - w0[0]) / 0.5], axis=1)
    assert np.linalg.det(f0) - 1 == pytest.approx(0.10, abs=1e-12)
    k_pre, k0 = (
        nh.stiffness(),
        FEBlock(material="neo-hookean", **TINY).bind([[0.0, 0.0]], [0.3]).stiffness(),
    )
    assert not np.allclose(k_pre, k0, rtol=1e-3)
    lin = FEBlock(**TINY).bind([[0.0, 0.0]], [0.3], area_strain=0.1)
    assert np.allclose(lin.stiffness(), k0, rtol=1e-9)  # linear: superposition


@pytest.mark.parametrize("solver", ["superlu", "cholmod"])
def test_neohookean_rim_crease_converges(solver):
    """Two close FAs moved ~2 µm: the surface ahead of the patches creases; Newton gets there.

    FAs 76 and 77 of ``endothelial_cell(seed=1)`` (0.26 µm apart, patches
    of 5 and 8 nodes) on the SPEC block (h = 0.5, g = 1, 1982 unknowns) at the
    linear block's FA displacements for the whole cell. Between 73.6 and
    74.0 % of the load a free surface node in front of the patches snaps
    0.55 µm down (a crease); the global Newton iteration needed > 30
    iterations for that increment however small, and the former solver gave
    up after halving it 6 times (GeometryError, residual 0.08 nN). With the
    local relaxation of the crease (nonlinear elimination) it converges in
    ~35 iterations over 3 increments.
    """
    need_backend(solver)
    kw = dict(h=0.5, growth_distance=1.0, center=(0.0, 0.0), solver=solver)
    pos, angles = [[-25.631, 40.320], [-25.644, 40.061]], [-1.121, -0.952]
    u = np.array([[1.009, -1.707], [1.086, -1.686]])
    nh = FEBlock(material="neo-hookean", **kw).bind(pos, angles)
    f = nh.forces(u)
    assert nh.newton.residual < nh.model.newton_tol
    assert nh.newton.local_solves > 0 and nh.newton.iterations < 80
    assert nh.newton.folded_faces > 0  # the crease: the surface overhangs itself
    folds = nh.surface_folds(u)
    assert len(folds) == nh.newton.folded_faces
    assert np.linalg.norm(folds - [-25.6, 40.2], axis=1).max() < 3.0  # at the patches
    assert np.all(np.linalg.eigvalsh(nh.stiffness(u)) > 0)  # a stable equilibrium
    # forces = −dE/du on the (post-crease) branch
    du, eps = np.array([[0.0, 0.0], [1.0, 0.0]]), 1e-4
    de = (nh.energy(u + eps * du) - nh.energy(u - eps * du)) / (2 * eps)
    assert -de == pytest.approx(f[1, 0], rel=1e-5)
    # finite strain: 15-19 % softer than the linear block at these displacements
    f_lin = FEBlock(**kw).bind(pos, angles).forces(u)
    ratio = np.linalg.norm(f, axis=1) / np.linalg.norm(f_lin, axis=1)
    assert np.all((ratio > 0.75) & (ratio < 0.9))


def test_small_strain_block_matches_layer():
    """The linear FE block (full SPEC size) against the Layer of the same thickness.

    Three FAs 10 and 25 µm apart, h = 0.5, growth_distance 2: every
    compliance entry within 5 % (measured: self +3.7/+3.3 %, cross −3.2 %
    along, −2.3 % at 25 µm; growth_distance 3: +4.3 %, −2.5 %, −1.3 %). The
    patch models differ (rigid nodes vs uniform traction on the ellipse),
    which sets the self terms' offset; see benchmarks/README.md.
    """
    pos = [[0.0, 0.0], [10.0, 0.0], [0.0, 25.0]]
    g = FEBlock(h=0.5, growth_distance=2.0).bind(pos, [0.0] * 3).compliance()
    gl = Layer().bind(pos, [0.0] * 3).compliance()
    big = np.abs(gl) > 1e-3 * np.abs(gl).max()  # the entries that are not ~0 by symmetry
    assert big.sum() >= 20
    assert np.all(np.abs(g[big] / gl[big] - 1) < 0.05)
    assert np.abs(g[~big]).max() < 1e-3 * np.abs(gl).max()  # mesh asymmetry: 5e-5
