"""The matrix-free FA compliance (cellase.substrate.mesh) and the Newton–Krylov coupling.

Checked against the dense path (``model.bind(...).compliance()``, the same
patch rules), by the Ewald split's identity, symmetry, convergence in the mesh
spacing, and the coupled equilibrium against the dense monolithic solve.
"""

from __future__ import annotations

import numpy as np
import pytest

import cellase
from cellase import coupling
from cellase.build import monolayer
from cellase.errors import ParameterError
from cellase.substrate import FEBlock, HalfSpace, Layer, MeshCompliance, MeshSubstrate
from cellase.substrate.base import orientation_angles
from cellase.substrate.cerruti import cerruti_kernel
from cellase.substrate.mesh import SHORT_RANGE_Z, long_range_kernel, short_range_kernel

MU, NU = HalfSpace().mu, HalfSpace().nu


@pytest.fixture(scope="module")
def two_cells():
    return monolayer(n_cells=2, area=2 * 4926.0, seed=5)


@pytest.fixture(scope="module")
def fa_set(two_cells):
    fa = np.flatnonzero(two_cells.arrays["fa"])
    pos = two_cells.arrays["reference"][fa, :2]
    return pos, orientation_angles(None, pos)


def _rel(a, b):
    return float(np.abs(a - b).max() / np.abs(b).max())


def test_split_adds_up_to_the_cerruti_kernel():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 2)) * 6.0
    g = long_range_kernel(x, MU, NU, 4.0) + short_range_kernel(x, MU, NU, 4.0)
    np.testing.assert_allclose(g, cerruti_kernel(x, MU, NU), rtol=1e-13, atol=0)


def test_long_range_part_is_smooth_and_finite_at_the_origin():
    xi = 3.0
    tiny = np.array([[1e-7, 0.0], [0.0, 0.0], [0.05, 0.02], [0.2, 0.0]])
    g = long_range_kernel(tiny, MU, NU, xi)
    # r → 0: (1 − ν) erf(z)/r → (1 − ν) 2/(√π ξ), the x xᵀ part vanishes
    limit = (1 - NU) * 2.0 / (np.sqrt(np.pi) * xi) / (2 * np.pi * MU)
    np.testing.assert_allclose(g[1], limit * np.eye(2), rtol=1e-14)
    np.testing.assert_allclose(g[0], g[1], rtol=1e-12)
    # the series branch and the direct formula meet (no jump at z = 0.1 and 1e-3)
    r = np.array([0.1 * xi * (1 - 1e-9), 0.1 * xi * (1 + 1e-9), 1e-3 * xi * (1 - 1e-9)])
    pts = np.stack([r, np.zeros(3)], 1)
    v = long_range_kernel(pts, MU, NU, xi)
    assert abs(v[0, 0, 0] - v[1, 0, 0]) < 1e-10 * abs(v[0, 0, 0])


def test_short_range_part_is_below_1e_9_beyond_its_cut_off():
    for xi in (2.0, 6.0):
        x = np.array([[SHORT_RANGE_Z * xi, 0.0], [0.0, SHORT_RANGE_Z * xi * 1.1]])
        ratio = (
            np.abs(short_range_kernel(x, MU, NU, xi)).max()
            / np.abs(cerruti_kernel(x, MU, NU)).max()
        )
        assert ratio < 1e-9


@pytest.mark.parametrize("model", [Layer(), HalfSpace(), Layer(thickness=15.0)])
def test_matches_the_dense_compliance_on_a_monolayer(model, fa_set):
    pos, ang = fa_set
    dense = model.bind(pos, ang).compliance()
    op = MeshCompliance(model, pos, ang)
    rng = np.random.default_rng(1)
    f = rng.normal(size=2 * len(pos))
    assert _rel(op.matvec(f), dense @ f) < 5e-8
    # the exact self blocks are the dense diagonal
    d = op.diagonal_blocks()
    i = np.arange(len(pos))
    np.testing.assert_allclose(d[:, 0, 0], dense[2 * i, 2 * i], rtol=1e-12)
    np.testing.assert_allclose(d[:, 0, 1], dense[2 * i, 2 * i + 1], rtol=1e-9, atol=1e-15)


def test_error_falls_with_the_mesh_spacing(fa_set):
    pos, ang = fa_set
    model = Layer()
    dense = model.bind(pos, ang).compliance()
    f = np.random.default_rng(2).normal(size=2 * len(pos))
    errs = [
        _rel(MeshCompliance(model, pos, ang, spacing=6.0 / r).matvec(f), dense @ f)
        for r in (3, 4, 6)
    ]
    assert errs[0] > 5 * errs[1] > 25 * errs[2]


def test_operator_is_symmetric_and_shapes(fa_set):
    pos, ang = fa_set
    op = MeshCompliance(Layer(), pos, ang)
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=(2, 2 * len(pos)))
    assert abs(x @ op.matvec(y) - y @ op.matvec(x)) < 1e-12 * abs(x @ op.matvec(y))
    assert op.matvec(x.reshape(-1, 2)).shape == (len(pos), 2)
    assert op.aslinearoperator().shape == op.shape == (2 * len(pos), 2 * len(pos))


def test_mesh_substrate_forces_and_energy_match_the_dense_ones(fa_set):
    pos, ang = fa_set
    dense = Layer().bind(pos, ang, area_strain=0.1)
    sub = MeshSubstrate(Layer(), pos, ang, area_strain=0.1)
    u = np.random.default_rng(4).normal(scale=0.05, size=(len(pos), 2))
    assert _rel(sub.forces(u), dense.forces(u)) < 1e-6
    assert abs(sub.energy(u) - dense.energy(u)) < 1e-6 * dense.energy(u)
    t = dense.fa_loads(u=u)
    assert _rel(sub.fa_displacements(t), u) < 1e-7
    np.testing.assert_allclose(sub.reference_positions, dense.reference_positions)
    pts = pos[:5] + [[0.3, -0.2]]
    np.testing.assert_allclose(
        sub.surface_displacement(pts, t, include_prestretch=True),
        dense.surface_displacement(pts, t, include_prestretch=True),
        rtol=1e-12,
    )
    with pytest.raises(ParameterError, match="never forms the dense"):
        sub.stiffness()
    with pytest.raises(ParameterError, match="never forms the dense"):
        sub.compliance()


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"order": 7}, "order = 7"),
        ({"xi": -1.0}, "xi = -1.0"),
        ({"spacing": 0.0}, "spacing = 0.0"),
    ],
)
def test_bad_parameters(kwargs, match, fa_set):
    pos, ang = fa_set
    with pytest.raises(ParameterError, match=match):
        MeshCompliance(Layer(), pos, ang, **kwargs)


def test_bad_shapes(fa_set):
    pos, ang = fa_set
    with pytest.raises(ParameterError, match="expected"):
        MeshCompliance(Layer(), pos, ang[:-1])
    op = MeshCompliance(Layer(), pos[:3], ang[:3])
    with pytest.raises(ParameterError, match=r"loads has shape \(5,\)"):
        op.matvec(np.ones(5))


# -- the coupled equilibrium -------------------------------------------------------------


@pytest.fixture(scope="module")
def krylov_vs_dense(two_cells):
    start = cellase.relax(two_cells, 0.1, fmax=1e-7, warn=False)
    # the mesh at ξ/8 (not the default ξ/6): its ~1e-9 relative error leaves the dense
    # substrate's FA balance of the Krylov answer well inside 1e-6 nN (at ξ/6: ~1e-6)
    fa = np.flatnonzero(two_cells.arrays["fa"])
    ref = two_cells.arrays["reference"][fa, :2]
    mesh = MeshSubstrate(Layer(), ref, start.fa_forces, 0.1, spacing=6.0 / 8)
    kr = cellase.couple(two_cells, mesh, 0.1, method="krylov", start=start)
    mono = cellase.couple(two_cells, Layer(), 0.1, method="monolithic", start=start)
    return kr, mono


def test_krylov_coupling_converges_to_the_dense_equilibrium(krylov_vs_dense):
    kr, mono = krylov_vs_dense
    assert kr.converged and kr.method == "krylov"
    assert kr.R_cell < 1e-6 and kr.residual_network < 1e-6
    assert isinstance(kr.substrate, MeshSubstrate)
    np.testing.assert_allclose(kr.fa_forces_cell, mono.fa_forces_cell, atol=1e-6, rtol=0)
    np.testing.assert_allclose(kr.fa_displacements, mono.fa_displacements, atol=1e-7, rtol=0)
    assert kr.extra["gmres_iterations"] and max(kr.extra["gmres_iterations"]) < 200


def test_krylov_equilibrium_is_one_of_the_dense_substrate(krylov_vs_dense):
    kr, _ = krylov_vs_dense
    dense = Layer().bind(kr.substrate.positions, kr.substrate.angles, area_strain=0.1)
    r = dense.forces(kr.fa_displacements) + kr.fa_forces_cell
    assert np.linalg.norm(r) < 1e-6
    # the network's forces are internal: the FA forces balance
    assert np.linalg.norm(kr.fa_forces_cell.sum(axis=0)) < 1e-6


def _knocked(kr, rings=2, size=5e-3):
    """The Krylov equilibrium with the nodes within *rings* bonds of one FA moved by ~size µm."""
    from cellase.calculators import NetworkCalculator
    from cellase.optimize import bond_adjacency

    work = kr.atoms.copy()
    work.set_constraint()
    adj = bond_adjacency(NetworkCalculator().bonds(work), len(work))
    near = np.zeros(len(work), bool)
    near[kr.fa_indices[len(kr.fa_indices) // 2]] = True
    for _ in range(rings):
        near |= (adj @ near.astype(float)) > 0
    pos = work.positions.copy()
    pos[near, :2] += size * np.random.default_rng(1).normal(size=(int(near.sum()), 2))
    work.set_positions(pos)
    return work, near


def test_a_local_refinement_restores_a_knocked_equilibrium(krylov_vs_dense):
    """With the other FAs' loads held at equilibrium, a patch's own equilibrium is the whole one.

    Nodes around one FA knocked by ~5 nm: the coupled local refinement (the patch's
    FAs on the dense compliance of the patch about the held loads' offset) puts
    nodes and loads back where the global solve had them, to solver precision.
    """
    from cellase import coupling_krylov as ck

    kr, _ = krylov_vs_dense
    work, near = _knocked(kr)
    patch = np.where(near, 0, -1)
    t = kr.extra["loads"]
    ct = kr.substrate.operator.matvec(t.ravel())
    t2, ct2 = t, ct
    for _ in range(3):  # each call: to the target or 100× down, whichever is looser
        t2, ct2, stats = ck._local_refinement(
            work, kr.substrate, kr.fa_indices, t2, ct2, patch, 1e-8, "auto"
        )
        assert stats["patches"] == 1 and stats["fas"] >= 1 and stats["nodes"] == near.sum()
    np.testing.assert_allclose(work.positions, kr.atoms.positions, atol=1e-8, rtol=0)
    np.testing.assert_allclose(t2, t, atol=1e-7, rtol=0)
    # the held loads' displacements carried exactly: C t2 by one more application
    np.testing.assert_allclose(ct2, kr.substrate.operator.matvec(t2.ravel()), atol=1e-12, rtol=0)


def test_a_localised_residual_is_taken_by_local_refinement(krylov_vs_dense):
    """The coupled loop picks the local refinement for a residual on a few nodes, and converges."""
    from cellase import coupling_krylov as ck

    kr, _ = krylov_vs_dense
    work, _ = _knocked(kr)
    steps, history, extra = ck.krylov_coupled(
        work, kr.substrate, kr.fa_indices, kr.extra["loads"], 1e-6, 20
    )
    assert history[-1] < 1e-6
    assert extra["local_steps"] >= 1 and extra["local_iterations"] >= 1
    assert steps <= 4
    np.testing.assert_allclose(extra["loads"], kr.extra["loads"], atol=1e-6, rtol=0)
    # the same equilibrium; but a few nodes on slack bonds have neighbouring minima a few
    # pm apart (the solve's round-off picks one: on 9c2637b's code these 5 of 3,819 nodes
    # stayed, now they move by 3e-6 µm, network energy 4e-8 nN·µm lower, at any tol down to
    # 1e-8 nN), as in test_local_refinement_reaches_the_same_minimum
    moved = np.linalg.norm(work.positions - kr.atoms.positions, axis=1)
    assert np.count_nonzero(moved > 1e-6) <= 0.002 * len(moved) and moved.max() < 1e-4


def test_an_indefinite_exact_hessian_is_factorised_not_refused(two_cells):
    """Near the solution the Krylov path steps with the exact A = K + PᵀWP, definite or not.

    A 30 % compressed monolayer: the compressed bonds' geometric stiffness makes A
    indefinite (a Cholesky-type factorisation refuses it); the step's factorisation
    solves with it all the same (requiring A definite stalled a 203-cell monolayer
    under a 20 % uniaxial stretch on the modified Hessian).
    """

    from cellase import coupling_krylov as ck
    from cellase.calculators import NetworkCalculator
    from cellase.linalg import NotPositiveDefiniteError, factorize
    from cellase.relaxation import prepare

    work = prepare(two_cells, -0.3)
    work.set_constraint()
    fa = np.flatnonzero(work.arrays["fa"])
    sub = MeshSubstrate(Layer(), two_cells.arrays["reference"][fa, :2], None, 0.0)
    net = NetworkCalculator(activated=True)
    n2 = 2 * len(work)
    ptwp = ck._self_stiffness_matrix(sub, ck._fa_dofs(fa), n2)
    h = net.get_hessian(work, modified=False).tocsr() + ptwp
    with pytest.raises(NotPositiveDefiniteError):
        factorize(h.tocsc(), "superlu")
    perm = ck.dof_permutation(ck.nested_dissection(work.positions, ck._node_graph(h)))
    a = ck._shifted(h)
    b = np.random.default_rng(0).normal(size=n2)
    for solver in ("auto", "superlu"):  # QDLDL (or CHOLMOD) and SuperLU: LDLᵀ unpivoted
        factor = ck._factor_hessian(h, False, solver, perm, ck.SymbolicCache())
        x = factor.solve(b)
        assert np.linalg.norm(a @ x - b) < 1e-9 * np.linalg.norm(b)


def test_a_singular_hessian_is_named_not_looped_on(two_cells, monkeypatch):
    from cellase import coupling_krylov as ck
    from cellase.errors import ConvergenceError

    monkeypatch.setattr(ck, "_factor_hessian", lambda *args: None)
    with pytest.raises(ConvergenceError, match="exactly singular at coupled step 1"):
        cellase.couple(two_cells, Layer(), 0.1, method="krylov")


def test_auto_picks_krylov_from_the_threshold(two_cells, monkeypatch):
    monkeypatch.setattr(coupling, "KRYLOV_MIN_FA", 10)
    res = cellase.couple(two_cells, HalfSpace(), 0.0, max_iter=0)
    assert res.method == "krylov" and res.iterations == 0


def test_krylov_refuses_the_fe_block(two_cells):
    with pytest.raises(ParameterError, match="method='krylov' needs a HalfSpace"):
        cellase.couple(two_cells, FEBlock(), 0.0, method="krylov")
