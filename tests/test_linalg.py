"""cellase.linalg: the iterative "amg" backend (CG + smoothed-aggregation AMG), Newton on it."""

import numpy as np
import pytest
import scipy.sparse as sp
from networks import SMALL, delaunay_network

import cellase
from cellase import amg, linalg, optimize
from cellase.calculators import NetworkCalculator
from cellase.errors import ParameterError
from cellase.linalg import AMGSolver, NotPositiveDefiniteError, factorize
from cellase.optimize import Newton
from cellase.relaxation import prepare

pytestmark = pytest.mark.skipif(not linalg.HAVE_PYAMG, reason="pyamg is not installed")


def _grid_laplacian(m: int, shift: float = 0.0) -> sp.csr_matrix:
    """The 5-point Laplacian on an m × m grid (SPD, Dirichlet), minus shift · I."""
    t = sp.diags([-np.ones(m - 1), 2.0 * np.ones(m), -np.ones(m - 1)], [-1, 0, 1])
    eye = sp.identity(m)
    return (sp.kron(t, eye) + sp.kron(eye, t) - shift * sp.identity(m * m)).tocsr()


def _network_hessian(seed: int, noise: float = 0.0) -> sp.csc_matrix:
    """Free-DOF block of the modified Hessian of a held Delaunay network (SPD, 2 DOFs a node).

    The pattern depends on the network only (not on *noise*, a random
    displacement of the nodes [µm]).
    """
    atoms = delaunay_network(seed=7, n=300, size=40.0, activation=0.85, hold_every=6)
    p = atoms.get_positions()
    p[:, :2] += np.random.default_rng(seed).normal(scale=noise, size=(len(p), 2))
    atoms.positions = p
    h = NetworkCalculator().get_hessian(atoms, modified=True)
    free = np.flatnonzero(~optimize.fixed_dof_mask(atoms).ravel())
    return (h[free][:, free] + 1e-8 * sp.identity(len(free))).tocsc()


def _explicit_preconditioner(solver: AMGSolver) -> np.ndarray:
    """The V-cycle as a dense matrix (its action on the unit vectors)."""
    n = solver._a.shape[0]
    return np.column_stack([solver._vcycle(e) for e in np.eye(n)])


@pytest.fixture(autouse=True)
def _fresh_state():
    """Every test starts without kept prolongations and with zeroed counters."""
    linalg.clear_amg_cache()
    linalg.reset_amg_counters()
    yield
    linalg.clear_amg_cache()


@pytest.fixture
def multilevel(monkeypatch):
    """A coarsest level of at most 16 blocks, so that small test systems get several levels."""
    monkeypatch.setitem(amg.AMG_OPTIONS, "max_coarse", 16)


def test_amg_solves_an_spd_system_to_the_tolerance():
    a = _grid_laplacian(60)  # 3,600 unknowns
    b = np.random.default_rng(1).standard_normal(a.shape[0])
    exact = sp.linalg.spsolve(a.tocsc(), b)
    for rtol in (1e-2, 1e-8):
        solver = AMGSolver(a, rtol=rtol)
        assert solver.levels >= 3
        x = solver.solve(b)
        true = np.linalg.norm(a @ x - b) / np.linalg.norm(b)
        assert solver.status == "converged" and 1 <= solver.iterations < 60
        assert true <= rtol * (1 + 1e-6)
        assert solver.residual == pytest.approx(true, rel=1e-4)
    assert np.abs(x - exact).max() < 1e-6 * np.abs(exact).max()
    # a CSC matrix (Newton's format) is read as its transpose: same answer
    np.testing.assert_allclose(AMGSolver(a.tocsc(), rtol=1e-8).solve(b), x, rtol=1e-6)
    # several right-hand sides, column by column
    xs = solver.solve(np.c_[b, 2 * b])
    assert xs.shape == (a.shape[0], 2)
    np.testing.assert_allclose(xs[:, 1], 2 * xs[:, 0], rtol=1e-6)


def test_the_preconditioner_is_spd_fresh_and_on_reused_prolongations(multilevel):
    """CG needs a fixed SPD preconditioner: the V-cycle is one, also on kept prolongations."""
    h0, h1 = _network_hessian(0, noise=0.0), _network_hessian(1, noise=0.3)
    assert abs(h1 - h0).max() > 1e-3 * abs(h0).max()  # a different matrix, same pattern
    fresh = AMGSolver(h0)
    reused = AMGSolver(h1)
    assert linalg.AMG_COUNTERS["setups"] == 1 and linalg.AMG_COUNTERS["reuses"] == 1
    assert fresh.levels >= 3 and reused.levels == fresh.levels
    for solver in (fresh, reused):
        m = _explicit_preconditioner(solver)
        assert np.abs(m - m.T).max() <= 1e-10 * np.abs(m).max()
        assert np.linalg.eigvalsh(0.5 * (m + m.T)).min() > 0.0
    # CG on the reused hierarchy reaches the tolerance on the new matrix
    b = np.random.default_rng(3).standard_normal(h1.shape[0])
    x = AMGSolver(h1, rtol=1e-10).solve(b)
    np.testing.assert_allclose(x, sp.linalg.spsolve(h1, b), rtol=1e-6, atol=1e-9 * np.abs(x).max())


def test_prolongations_are_reused_only_for_the_same_pattern(monkeypatch):
    a = _grid_laplacian(50)
    AMGSolver(a)
    AMGSolver(2.0 * a + sp.identity(a.shape[0]))  # same pattern: reused
    assert linalg.AMG_COUNTERS["setups"] == 1 and linalg.AMG_COUNTERS["reuses"] == 1
    other = a + sp.diags(np.ones(a.shape[0] - 3), 3) + sp.diags(np.ones(a.shape[0] - 3), -3)
    AMGSolver(other.tocsr())  # same size, another pattern: set up afresh
    assert linalg.AMG_COUNTERS["setups"] == 2
    monkeypatch.setattr(amg, "AMG_REUSE", 1)
    AMGSolver(other.tocsr())  # reuse 1 of 1
    AMGSolver(other.tocsr())  # used up: afresh
    assert linalg.AMG_COUNTERS["setups"] == 3 and linalg.AMG_COUNTERS["reuses"] == 2


def test_amg_refuses_indefinite_matrices():
    # a negative diagonal entry (a node between compressed bonds): found before any set-up
    a = _grid_laplacian(40).tolil()
    a[5, 5] = -1.0
    with pytest.raises(NotPositiveDefiniteError, match="diagonal"):
        AMGSolver(a.tocsr())
    assert linalg.AMG_COUNTERS["setups"] == 0 and linalg.AMG_COUNTERS["refused"] == 1
    # positive diagonal, 2 × 2 blocks positive definite, still indefinite: CG finds it
    shifted = _grid_laplacian(40, shift=0.5)
    assert shifted.diagonal().min() > 0 and np.linalg.eigvalsh(shifted.toarray()).min() < 0
    b = np.random.default_rng(2).standard_normal(shifted.shape[0])
    with pytest.raises(NotPositiveDefiniteError, match="negative curvature"):
        AMGSolver(shifted, rtol=1e-10).solve(b)
    # check_pd=False: no test; a solve stops at negative curvature with a descent direction
    solver = AMGSolver(shifted, check_pd=False, rtol=1e-10)
    x = solver.solve(b)
    assert solver.status == "negative curvature"
    assert float(b @ x) > 0.0
    assert linalg.AMG_COUNTERS["negative"] == 2


def test_factorize_amg_is_direct_below_the_size_threshold(monkeypatch):
    small = _grid_laplacian(10)
    assert small.shape[0] < linalg.AMG_MIN_SIZE
    assert factorize(small, "amg").backend == factorize(small, "auto").backend
    assert linalg.AMG_COUNTERS["direct"] == 1
    monkeypatch.setattr(linalg, "AMG_MIN_SIZE", 50)
    f = factorize(small, "amg", rtol=1e-10)
    assert isinstance(f, AMGSolver) and f.backend == "amg"
    b = np.ones(small.shape[0])
    np.testing.assert_allclose(small @ f.solve(b), b, atol=1e-8)


def test_backend_vocabulary_knows_amg():
    assert linalg.check_backend("amg") == "amg" == linalg.resolve_backend("amg")
    assert "amg" in linalg.BACKENDS
    valid = "'auto', 'cholmod', 'qdldl', 'pardiso', 'superlu', 'amg'"
    with pytest.raises(ParameterError, match=valid):
        linalg.check_backend("gmres")
    with pytest.raises(ParameterError, match="iterative"):
        linalg.SPDFactor(_grid_laplacian(4), "amg")
    with pytest.raises(ParameterError, match=r"rtol = 2\.0"):
        AMGSolver(_grid_laplacian(4), rtol=2.0)
    with pytest.raises(ParameterError, match="maxiter"):
        AMGSolver(_grid_laplacian(4), maxiter=0)
    with pytest.raises(ParameterError, match="blocksize = 3"):
        AMGSolver(_grid_laplacian(4), blocksize=3)
    atoms = delaunay_network(hold_every=4, n=40)
    atoms.calc = NetworkCalculator()
    assert Newton(atoms, solver="amg").solver == "amg"


def test_newton_with_amg_reaches_superlus_minimum(monkeypatch, multilevel):
    """A rigid random network (unique minimum): the inexact Newton lands on the same point.

    Every step is a CG + AMG solve (no local refinement, no size threshold),
    to the forcing term ``min(0.1, max(1e-6, ‖f_k‖ / ‖f_0‖))``.
    """
    monkeypatch.setattr(linalg, "AMG_MIN_SIZE", 0)
    log = []

    class Spy:  # records every solve's forcing term, force norm and reached residual
        def __init__(self, inner, rtol):
            self.inner, self.rtol = inner, rtol

        def solve(self, b):
            x = self.inner.solve(b)
            log.append((self.rtol, float(np.linalg.norm(b)), getattr(self.inner, "residual", 0)))
            return x

    real = optimize.factorize
    monkeypatch.setattr(
        optimize, "factorize", lambda a, be, **kw: Spy(real(a, be, **kw), kw["rtol"])
    )
    out = {}
    for solver in ("superlu", "amg"):
        log.clear()
        atoms = delaunay_network(seed=7, n=300, size=40.0, activation=0.85, hold_every=6)
        atoms.calc = NetworkCalculator()
        opt = Newton(atoms, norm="l2", solver=solver, localize=False)
        assert opt.run(fmax=1e-9, steps=100)
        out[solver] = (atoms.positions.copy(), atoms.get_potential_energy(), opt.nsteps, list(log))
    counters = linalg.AMG_COUNTERS  # every solve logged, but those that met negative curvature
    assert counters["direct"] == 0 and counters["solves"] == len(log) + counters["negative"]
    assert out["amg"][1] == pytest.approx(out["superlu"][1], rel=1e-12)
    assert np.abs(out["amg"][0] - out["superlu"][0]).max() < 1e-8  # µm
    assert out["amg"][2] <= 2 * out["superlu"][2] + 2  # inexact steps cost few extra iterations
    log = out["amg"][3]
    first = log[0][1]
    for rtol, norm_b, residual in log:
        assert rtol == pytest.approx(min(0.1, max(1e-6, norm_b / first)), rel=1e-12)
        assert residual <= rtol
    assert log[0][0] == 0.1 and log[-1][0] < 1e-4  # the forcing tightens as Newton converges


def test_newton_falls_back_when_the_solve_finds_the_exact_hessian_indefinite(monkeypatch):
    """An iterative backend finds indefiniteness in solve(): Newton takes the modified Hessian.

    The first exact solve is refused as CG would refuse it; the step falls
    back to the modified Hessian, the next step (as after a refused
    factorisation) goes straight to the modified one, the one after tries
    the exact one again — and the minimum is the same.
    """
    calls = []
    real = optimize.factorize

    class Refused:
        def solve(self, b):
            raise NotPositiveDefiniteError("CG met negative curvature (test)")

    def factorize_spy(a, backend, check_pd=True, **kw):
        calls.append("exact" if check_pd else "modified")
        if calls == ["exact"]:
            return Refused()
        return real(a, backend, check_pd=check_pd, **kw)

    energies = []
    for spy in (False, True):
        if spy:
            monkeypatch.setattr(optimize, "factorize", factorize_spy)
        atoms = delaunay_network(seed=7, n=300, size=40.0, activation=0.85, hold_every=6)
        atoms.calc = NetworkCalculator()
        opt = Newton(atoms, norm="l2", solver="superlu", localize=False)
        assert opt.run(fmax=1e-9, steps=100)
        energies.append(atoms.get_potential_energy())
    assert calls[:4] == ["exact", "modified", "modified", "exact"]
    assert opt.n_modified >= 2 and opt.n_factorizations == len(calls)
    assert energies[1] == pytest.approx(energies[0], rel=1e-12)


@pytest.mark.slow
def test_newton_with_amg_on_a_cell_falls_back_to_the_modified_hessian(monkeypatch, multilevel):
    """A cell at 10 %: exact Hessians refused (NotPositiveDefiniteError), modified ones used.

    As on a monolayer: the global system goes to CG + AMG, the patches of the
    local refinement (smaller than AMG_MIN_SIZE) are factorised.
    """
    cell = cellase.build.endothelial_cell(params=SMALL, seed=2)
    work = prepare(cell, 0.1)
    n_free = 2 * int(np.count_nonzero(~work.arrays["fa"]))
    monkeypatch.setattr(linalg, "AMG_MIN_SIZE", n_free // 2)
    energies = {}
    for solver in ("superlu", "amg"):
        work = prepare(cell, 0.1)
        work.calc = NetworkCalculator(activated=True)
        opt = Newton(work, norm="l2", solver=solver)
        assert opt.run(fmax=1e-7, steps=500)
        energies[solver] = work.get_potential_energy()
    counters = linalg.AMG_COUNTERS
    assert counters["solves"] > 0 and counters["direct"] > 0
    assert opt.n_modified > 0
    assert energies["amg"] == pytest.approx(energies["superlu"], rel=1e-9)
