"""cellase.relax: the cell boundary value problem (SPEC §4)."""

import math

import numpy as np
import pytest
from ase import Atoms
from ase.constraints import FixAtoms
from ase.optimize import FIRE, LBFGS, LBFGSLineSearch
from networks import SMALL, delaunay_network, need_backend

import cellase
from cellase.calculators import NetworkCalculator
from cellase.errors import ConvergenceError, ParameterError, TopologyError
from cellase.optimize import Newton


@pytest.fixture(scope="module")
def cell():
    return cellase.build.endothelial_cell(seed=1)


@pytest.fixture(scope="module")
def relaxed(cell):
    return {eps: cellase.relax(cell, area_strain=eps, fmax=1e-9) for eps in (0.0, 0.1)}


@pytest.mark.parametrize("eps", [0.0, 0.1])
def test_default_cell_reaches_1e9_nN(relaxed, eps):
    res = relaxed[eps]
    assert res.converged
    assert res.residual < 1e-9
    free = ~res.atoms.arrays["fa"]
    f = res.atoms.get_forces(apply_constraint=False)[free, :2]
    assert np.linalg.norm(f) == pytest.approx(res.residual, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("eps", [0.0, 0.1])
def test_fa_reactions_balance(relaxed, eps):
    """On fixed FAs the reactions carry zero net force and zero net torque."""
    res = relaxed[eps]
    f = res.fa_forces
    x = res.atoms.positions[res.fa_indices, :2]
    scale = np.linalg.norm(f, axis=1).sum()
    torque = x[:, 0] * f[:, 1] - x[:, 1] * f[:, 0]
    assert np.linalg.norm(f.sum(axis=0)) < 1e-9 * scale
    assert abs(torque.sum()) < 1e-9 * np.abs(torque).sum()
    # a contractile cell pulls its FAs inwards: Σ x·f < 0
    assert np.sum(x * f) < 0


def test_load_cases_prescribe_fa_displacement(cell, relaxed):
    fa = cell.arrays["fa"]
    x_ref = cell.arrays["reference"][fa]
    np.testing.assert_array_equal(relaxed[0.0].atoms.positions[fa], x_ref)
    np.testing.assert_allclose(
        relaxed[0.1].atoms.positions[fa], math.sqrt(1.1) * x_ref, rtol=0, atol=1e-12
    )
    # the substrate stretch raises the FA forces
    assert relaxed[0.1].mean_fa_force > relaxed[0.0].mean_fa_force


def test_relax_leaves_input_untouched(cell):
    before = cell.positions.copy()
    cellase.relax(cell, area_strain=0.1, fmax=1e-3)
    np.testing.assert_array_equal(cell.positions, before)
    assert cell.constraints == []
    assert cell.calc is None


def test_relaxed_state_is_a_minimum(relaxed):
    """Newton's end point: exact Hessian restricted to free DOFs is positive semi-definite."""
    atoms = relaxed[0.1].atoms
    free = np.flatnonzero(~np.repeat(atoms.arrays["fa"], 2))
    h = atoms.calc.get_hessian(atoms)[free][:, free].tocsc()
    import scipy.sparse as sp

    from cellase.errors import NotPositiveDefiniteError
    from cellase.linalg import factorize

    # the inertia of a factorisation, not ARPACK: the floppy pockets give a cluster of zero
    # eigenvalues on which shift-invert eigsh from a random start may not converge.
    # H + 1e-8 I positive definite <=> every eigenvalue of H > -1e-8
    shift = 1e-8 * sp.identity(h.shape[0], format="csc")
    factorize(h + shift, "superlu", check_pd=True)
    with pytest.raises(NotPositiveDefiniteError):  # the check can fail: -H is not PSD
        factorize(-h + shift, "superlu", check_pd=True)


@pytest.mark.parametrize("optimizer", [LBFGS, FIRE])
def test_ase_optimisers_find_newtons_minimum(optimizer):
    """Same start, same minimum: positions agree to 1e-6 µm on a rigid network."""
    atoms = delaunay_network()
    held = np.arange(0, 80, 4)
    atoms.set_constraint(FixAtoms(indices=held))
    ref = atoms.copy()
    ref.calc = NetworkCalculator()
    assert Newton(ref, norm="l2").run(fmax=1e-11, steps=100)
    atoms.calc = NetworkCalculator()
    assert optimizer(atoms, logfile=None).run(fmax=1e-9, steps=20000)
    assert np.abs(atoms.positions - ref.positions).max() < 1e-6


def test_ase_lbfgs_linesearch_agrees_with_newton_on_a_cell():
    """On a cell, energy and FA forces agree with Newton's.

    FA-free cortex pockets that the soft membrane cannot tension relax to
    zero strain and become floppy (degree-3 networks without tension are
    mechanisms: zero Hessian eigenvalues at Newton's minimum), so node
    positions there are not unique; the energy and the FA forces are. The
    ASE run starts from a small random perturbation of Newton's minimum.
    (FIRE needs > 20,000 steps here: it is checked on the rigid network.)
    """
    cell = cellase.build.endothelial_cell(params=SMALL, seed=2)
    ref = cellase.relax(cell, area_strain=0.1, fmax=1e-11)
    atoms = ref.atoms.copy()
    atoms.calc = NetworkCalculator()
    free = ~atoms.arrays["fa"]
    rng = np.random.default_rng(0)
    pos = atoms.get_positions()
    pos[free, :2] += rng.normal(scale=1e-3, size=(free.sum(), 2))
    atoms.set_positions(pos)
    assert LBFGSLineSearch(atoms, logfile=None).run(fmax=1e-6, steps=20000)
    f = atoms.get_forces(apply_constraint=False)[ref.fa_indices, :2]
    assert atoms.get_potential_energy() == pytest.approx(ref.energy, rel=1e-10)
    np.testing.assert_allclose(f, ref.fa_forces, atol=1e-5)


# ASE's FIRE takes ~20 s here (slow: FIRE itself is also run on LAMMPS forces in
# test_lammps_calculator)
@pytest.mark.parametrize("engine", ["lbfgs", pytest.param("fire", marks=pytest.mark.slow)])
def test_relax_engines_reach_tolerance(engine):
    cell = cellase.build.endothelial_cell(params=SMALL, seed=3)
    res = cellase.relax(cell, area_strain=0.0, engine=engine, fmax=0.05)
    assert res.converged and res.residual < 0.05
    assert res.engine == engine


def test_newton_honours_fixatoms_on_a_random_network():
    atoms = delaunay_network(activation=0.9)
    held = np.arange(0, 80, 5)
    atoms.set_constraint(FixAtoms(indices=held))
    atoms.calc = NetworkCalculator()
    before = atoms.positions[held].copy()
    assert Newton(atoms, norm="l2").run(fmax=1e-10, steps=100)
    np.testing.assert_array_equal(atoms.positions[held], before)
    assert np.all(atoms.positions[:, 2] == 0.0)


def test_newton_holds_single_coordinates_with_fixcartesian():
    """Held x of some nodes, held nodes elsewhere: an odd free-DOF set, gathered in order."""
    from ase.constraints import FixCartesian

    atoms = delaunay_network(seed=5, n=250, size=35.0, activation=0.9, hold_every=7)
    held_x = np.array([k for k in range(3, 250, 11) if k % 7])  # (every 7th is held whole)
    atoms.set_constraint([*atoms.constraints, FixCartesian(held_x, [1, 0, 0])])
    atoms.calc = NetworkCalculator()
    before = atoms.positions[held_x, 0].copy()
    opt = Newton(atoms, norm="l2", solver="superlu")
    assert not opt.localize  # single coordinates: no local refinement
    assert opt.run(fmax=1e-10, steps=200)
    assert opt._block_cache.order is not None and opt.n_factorizations >= 2
    np.testing.assert_array_equal(atoms.positions[held_x, 0], before)
    f = atoms.get_forces()  # constrained: zero on the held coordinates
    assert np.linalg.norm(f[:, :2]) < 1e-10 and np.all(f[held_x, 0] == 0.0)
    free_y = atoms.get_forces(apply_constraint=False)[held_x, 1]
    assert np.abs(free_y).max() < 1e-10  # their y is free and relaxed


def test_newton_solver_names_and_local_refinement_protocol(cell):
    """Newton's backend vocabulary (cellase.linalg) and the duck-typed local refinement."""
    from ase.calculators.mixing import SumCalculator

    from cellase.optimize import SupportsLocalRefinement

    atoms = cell.copy()
    atoms.calc = NetworkCalculator()
    atoms.set_constraint(FixAtoms(mask=atoms.arrays["fa"]))
    assert Newton(atoms, solver="splu").solver == "superlu"  # the old spelling still works
    with pytest.raises(ParameterError, match="solver = 'lu' is not known; valid: 'auto'"):
        Newton(atoms, solver="lu")
    assert isinstance(atoms.calc, SupportsLocalRefinement)
    assert Newton(atoms).localize
    summed = cell.copy()
    summed.calc = SumCalculator([NetworkCalculator()])
    assert not isinstance(summed.calc, SupportsLocalRefinement)
    assert not Newton(summed).localize
    with pytest.raises(ValueError, match="SupportsLocalRefinement"):
        Newton(summed, localize=True)


def test_superlu_order_is_reused_exactly():
    """A factorisation's elimination order, handed to the next one, gives the same solution.

    ``SPDFactor.order`` is a permutation; factorising ``A[order][:, order]``
    (``permuted=True``) or A with ``perm=order`` solves A x = b as SuperLU's
    own ordering does, with the same fill.
    """
    import scipy.sparse as sp

    from cellase.linalg import SPDFactor

    atoms = delaunay_network(seed=3, n=200, size=30.0, activation=0.9, hold_every=5)
    h = NetworkCalculator().get_hessian(atoms, modified=True)
    free = np.flatnonzero(~cellase.optimize.fixed_dof_mask(atoms).ravel())
    a = (h[free][:, free] + 1e-8 * sp.identity(len(free))).tocsc()
    b = np.random.default_rng(0).normal(size=len(free))
    first = SPDFactor(a, "superlu")
    order = first.order
    assert sorted(order.tolist()) == list(range(len(free)))
    x = first.solve(b)
    np.testing.assert_allclose(a @ x, b, rtol=0, atol=1e-9 * np.abs(b).max())
    again = SPDFactor(a[order][:, order], "superlu", perm=order, permuted=True)
    np.testing.assert_allclose(again.solve(b), x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(SPDFactor(a, "superlu", perm=order).solve(b), x, rtol=1e-10)
    nnz = first._factor.L.nnz + first._factor.U.nnz
    assert again._factor.L.nnz + again._factor.U.nnz == nnz
    assert again.order is not None and np.array_equal(again.order, order)
    with pytest.raises(ParameterError, match="permuted=True needs the permutation"):
        SPDFactor(a, "superlu", permuted=True)


def _held_network_hessian(seed: int = 3, n: int = 300, scale: float = 1.0):
    """The free block of a held Delaunay network's modified Hessian (SPD, ≥ 400 DOFs)."""
    import scipy.sparse as sp

    atoms = delaunay_network(seed=seed, n=n, size=40.0, activation=0.9, hold_every=5)
    h = NetworkCalculator().get_hessian(atoms, modified=True)
    free = np.flatnonzero(~cellase.optimize.fixed_dof_mask(atoms).ravel())
    return (scale * h[free][:, free] + 1e-8 * sp.identity(len(free))).tocsc()


def _shared_pattern_reuse(backend: str):
    """What QDLDL and PARDISO share with a SymbolicCache, checked; the pieces returned.

    Solutions agree with SuperLU's; a second matrix of the pattern
    refactorises the cache's solver in place; the first factor, now stale,
    still solves its own matrix (a copy of its own); 2-D right-hand sides.
    Returns ``(a, a2, b, x, cache, second, indefinite)``: x solves ``a x =
    b``, a2 has a's pattern, indefinite one eigenvalue below zero.
    """
    import scipy.sparse as sp

    from cellase.linalg import SPDFactor, SymbolicCache

    a = _held_network_hessian()
    n = a.shape[0]
    rng = np.random.default_rng(0)
    b = rng.normal(size=n)
    x = SPDFactor(a, "superlu").solve(b)
    cache = SymbolicCache()
    first = SPDFactor(a, backend, symbolic=cache)
    assert first.backend == backend and first.order is None and len(cache) == 1
    np.testing.assert_allclose(first.solve(b), x, rtol=1e-9, atol=1e-12 * np.abs(x).max())
    a2 = (a + sp.diags(rng.uniform(0.1, 1.0, n))).tocsc()  # the same pattern, other values
    second = SPDFactor(a2, backend, symbolic=cache)
    assert len(cache) == 1 and second._factor is first._factor  # refactorised in place
    np.testing.assert_allclose(a2 @ second.solve(b), b, rtol=0, atol=1e-9 * np.abs(b).max())
    np.testing.assert_allclose(first.solve(b), x, rtol=1e-9, atol=1e-12 * np.abs(x).max())
    assert first._factor is not second._factor  # the stale one refactorised a copy of its own
    two = np.column_stack([b, 2.0 * b])
    np.testing.assert_allclose(second.solve(two)[:, 1], 2.0 * second.solve(b), rtol=1e-12)
    assert second.solve(two).shape == (n, 2)
    lam = np.sort(sp.linalg.eigsh(a2, k=2, sigma=0, which="LM", return_eigenvectors=False))
    indefinite = (a2 - lam.mean() * sp.identity(n)).tocsc()  # one eigenvalue below zero
    return a, a2, b, x, cache, second, indefinite


def test_qdldl_refactorises_a_pattern_in_place_and_stays_correct():
    """QDLDL with a SymbolicCache: one solver per pattern, refactorised; old factors still exact.

    Solutions agree with SuperLU's; a factor whose pattern's solver was
    refactorised by a later matrix still solves its own matrix; an
    indefinite matrix is refused by its pivots' signs, and the pattern
    factorises again after that.
    """
    import scipy.sparse as sp

    pytest.importorskip("qdldl")
    from cellase.linalg import QDLDL_MIN_SIZE, NotPositiveDefiniteError, SPDFactor, SymbolicCache

    assert _held_network_hessian().shape[0] >= QDLDL_MIN_SIZE
    a, a2, b, x, cache, second, indefinite = _shared_pattern_reuse("qdldl")
    with pytest.raises(NotPositiveDefiniteError, match="1 pivots of the matrix are <= 0"):
        SPDFactor(indefinite, "qdldl", symbolic=cache)
    y = SPDFactor(indefinite, "qdldl", symbolic=cache, check_pd=False).solve(b)
    np.testing.assert_allclose(indefinite @ y, b, rtol=0, atol=1e-8 * np.abs(b).max())
    again = SPDFactor(a, "qdldl", symbolic=cache)
    np.testing.assert_allclose(again.solve(b), x, rtol=1e-9, atol=1e-12 * np.abs(x).max())
    order = SPDFactor(a, "superlu").order  # handed over, as Newton does: ignored but permuted
    permuted = SPDFactor(a[order][:, order], "qdldl", perm=order, permuted=True)
    np.testing.assert_allclose(permuted.solve(b), x, rtol=1e-9, atol=1e-12 * np.abs(x).max())
    singular = sp.csc_matrix(np.kron(np.ones((2, 2)), np.eye(QDLDL_MIN_SIZE)))
    with pytest.raises(NotPositiveDefiniteError, match="singular"):
        SPDFactor(singular, "qdldl", check_pd=False)
    other = SymbolicCache()
    SPDFactor(a, "qdldl", symbolic=other)
    SPDFactor(_held_network_hessian(seed=4), "qdldl", symbolic=other)  # another pattern
    assert len(other) == 2


def test_auto_uses_superlu_for_small_systems_and_qdldl_above():
    """ "auto": SuperLU below QDLDL_MIN_SIZE unknowns, QDLDL from it on (CHOLMOD or not)."""
    pytest.importorskip("qdldl")
    from cellase import linalg

    a = _held_network_hessian()
    small = a[:100][:, :100].tocsc()
    assert linalg.factorize(small, "auto").backend == "superlu"
    assert linalg.factorize(small, "qdldl").backend == "qdldl"  # asked for: always
    assert linalg.factorize(a, "auto").backend == "qdldl"


def test_pardiso_refactorises_a_pattern_in_place_and_stays_correct():
    """PARDISO with a SymbolicCache: one analysis per pattern, kept through a refusal.

    Solutions agree with SuperLU's; a factor whose pattern's solver was
    refactorised by a later matrix still solves its own matrix; an
    indefinite or singular matrix is refused whatever ``check_pd``, and the
    pattern's analysis survives the refusal.
    """
    import scipy.sparse as sp

    need_backend("pardiso")
    from cellase.linalg import NotPositiveDefiniteError, SPDFactor

    a, a2, b, x, cache, second, indefinite = _shared_pattern_reuse("pardiso")
    for check_pd in (True, False):
        with pytest.raises(NotPositiveDefiniteError, match="PARDISO: a zero or negative pivot"):
            SPDFactor(indefinite, "pardiso", symbolic=cache, check_pd=check_pd)
    analysed = second._factor
    again = SPDFactor(a, "pardiso", symbolic=cache)
    assert again._factor is analysed  # the analysis outlived the refusals
    np.testing.assert_allclose(again.solve(b), x, rtol=1e-9, atol=1e-12 * np.abs(x).max())
    np.testing.assert_allclose(a2 @ second.solve(b), b, rtol=0, atol=1e-9 * np.abs(b).max())
    order = SPDFactor(a, "superlu").order  # handed over, as Newton does: ignored but permuted
    permuted = SPDFactor(a[order][:, order], "pardiso", perm=order, permuted=True)
    np.testing.assert_allclose(permuted.solve(b), x, rtol=1e-9, atol=1e-12 * np.abs(x).max())
    singular = sp.csc_matrix(np.kron(np.ones((2, 2)), np.eye(50)))
    with pytest.raises(NotPositiveDefiniteError, match="not positive definite"):
        SPDFactor(singular, "pardiso", check_pd=False)


def test_pardiso_solver_reads_the_upper_triangle_and_checks_its_pattern():
    """PardisoSolver alone: the upper triangle only, missing diagonals as zeros, one pattern."""
    import scipy.sparse as sp

    need_backend("pardiso")
    from cellase.pardiso import PardisoSolver, upper_csr

    dense = np.array([[4.0, 1.0, 0.0], [1.0, 3.0, 1.0], [0.0, 1.0, 2.0]])
    b = np.array([1.0, 2.0, 3.0])
    lower_garbage = sp.csr_matrix(np.triu(dense) + np.tril(np.full((3, 3), 9.0), -1))
    s = PardisoSolver(lower_garbage)  # the strict lower triangle is never read
    np.testing.assert_allclose(s.solve(b), np.linalg.solve(dense, b), rtol=1e-12)
    s.factor(sp.csr_matrix(2.0 * dense))
    np.testing.assert_allclose(s.solve(b), np.linalg.solve(2.0 * dense, b), rtol=1e-12)
    with pytest.raises(ParameterError, match="pattern is not the analysed one"):
        s.factor(sp.csr_matrix(np.eye(3)))
    with pytest.raises(ParameterError, match="square matrix"):
        PardisoSolver(sp.csr_matrix(np.ones((2, 3))))
    data, indptr, indices = upper_csr(sp.csr_matrix(np.array([[0.0, 1.0], [1.0, 0.0]])))
    assert indptr.tolist() == [0, 2, 3] and indices.tolist() == [0, 1, 1]
    assert data.tolist() == [0.0, 1.0, 0.0]  # the diagonal stored, as PARDISO needs
    from cellase.linalg import NotPositiveDefiniteError, SPDFactor, _SharedPattern

    gap = sp.csc_matrix(np.array([[0.0, 1.0, 0.0], [1.0, 2.0, 0.0], [0.0, 0.0, 3.0]]))
    gap.eliminate_zeros()  # no (0, 0) entry at all: the pattern pads it
    padded = _SharedPattern(gap, "pardiso").triangle(gap)
    for got, want in zip(padded, upper_csr(gap), strict=True):
        assert np.array_equal(got, want)
    with pytest.raises(NotPositiveDefiniteError, match="not positive definite"):
        SPDFactor(gap, "pardiso")


def test_pardiso_gives_bitwise_the_same_solution_every_time():
    """Same matrix, same solution to the last bit (PARDISO's reproducible mode).

    Without it, solutions of this 250k-DOF system differed by ~1e-15 in some
    of four repeats (threads split the factorisation differently).
    """
    import scipy.sparse as sp

    need_backend("pardiso")
    from cellase.pardiso import PardisoSolver

    m = 500
    lap = sp.diags([-np.ones(m - 1), 2.0 * np.ones(m), -np.ones(m - 1)], [-1, 0, 1])
    rng = np.random.default_rng(1)
    a = (sp.kronsum(lap, lap) + sp.diags(rng.uniform(0.01, 0.1, m * m))).tocsc()
    b = rng.standard_normal(m * m)
    first = PardisoSolver(a).solve(b)
    np.testing.assert_allclose(a @ first, b, rtol=0, atol=1e-10)
    for _ in range(3):
        assert np.array_equal(PardisoSolver(a).solve(b), first)


def test_auto_picks_pardiso_from_its_size_on(monkeypatch):
    """ "auto": PARDISO from PARDISO_MIN_SIZE unknowns on; without MKL, 'pardiso' is refused."""
    need_backend("pardiso")
    from cellase import linalg, pardiso

    a = _held_network_hessian()
    monkeypatch.setattr(linalg, "PARDISO_MIN_SIZE", a.shape[0])
    assert linalg.auto_backend(a.shape[0]) == "pardiso"
    assert linalg.factorize(a, "auto").backend == "pardiso"
    assert (
        linalg.factorize(a[:-2][:, :-2].tocsc(), "auto").backend
        == linalg.auto_backend(a.shape[0] - 2)
        != "pardiso"
    )
    monkeypatch.setattr(linalg, "HAVE_PARDISO", False)
    monkeypatch.setattr(pardiso, "HAVE_PARDISO", False)
    assert linalg.factorize(a, "auto").backend != "pardiso"
    with pytest.raises(ParameterError, match="needs Intel MKL's libmkl_rt"):
        linalg.factorize(a, "pardiso")


@pytest.mark.parametrize("backend", ["qdldl", "pardiso"])
def test_newton_reaches_superlus_minimum_analysing_once_per_pattern(monkeypatch, backend):
    """Newton with QDLDL or PARDISO: SuperLU's minimum; one analysis per sparsity pattern."""
    from cellase import linalg

    need_backend(backend)
    made = []

    def counting(make):
        def made_one(*args, **kwargs):
            made.append(1)
            return make(*args, **kwargs)

        return made_one

    if backend == "qdldl":

        class Counting:
            Solver = staticmethod(counting(linalg._qdldl.Solver))

        monkeypatch.setattr(linalg, "_qdldl", Counting)
    else:
        monkeypatch.setattr(linalg, "PardisoSolver", counting(linalg.PardisoSolver))
    ends = {}
    for solver in ("superlu", backend):
        atoms = delaunay_network(seed=3, n=300, size=40.0, activation=0.9, hold_every=5)
        atoms.calc = NetworkCalculator()
        opt = Newton(atoms, norm="l2", solver=solver, localize=False)
        assert opt.run(fmax=1e-10, steps=200)
        ends[solver] = (atoms.positions.copy(), opt.n_factorizations)
    np.testing.assert_allclose(ends[backend][0], ends["superlu"][0], rtol=0, atol=1e-7)
    assert ends[backend][1] >= 4
    assert 1 <= len(made) <= len(opt._symbolic) < ends[backend][1]  # reused, not re-analysed


def test_newton_gathers_its_free_block_once_per_pattern(cell):
    """The free-DOF block map is built once and, after the first factorisation, reordered.

    Every later step gathers the Hessian in that order (no slicing, no
    re-ordering); the matrix it factorises is exactly the free block of the
    calculator's Hessian, permuted.
    """
    import scipy.sparse as sp

    atoms = cellase.relaxation.prepare(cell, 0.0)
    atoms.calc = NetworkCalculator()
    opt = Newton(atoms, norm="l2", solver="superlu", localize=False)
    opt.run(fmax=1e-9, steps=3)
    block = opt._block_cache
    assert block.order is not None  # reordered after the first factorisation
    opt.run(fmax=1e-9, steps=3)
    assert opt._block_cache is block  # the same map for every step of the pattern
    a, order = opt._shifted_hessian(True)
    free = opt._free
    h = NetworkCalculator().get_hessian(atoms, modified=True)[free][:, free].tocsc()
    h = h + opt.shift * np.mean(np.abs(h.diagonal())) * sp.identity(len(free))
    assert order is block.order
    assert abs(a - h.tocsr()[order][:, order]).max() <= 1e-14 * abs(h).max()


def test_a_stalled_local_step_is_followed_by_a_global_one(cell, monkeypatch):
    """A local-refinement step that leaves more than LOCAL_MIN_REDUCTION of ‖f‖: global next."""
    from cellase import optimize

    atoms = cellase.relaxation.prepare(cell, 0.0)
    atoms.calc = NetworkCalculator()
    atoms.set_constraint(FixAtoms(mask=atoms.arrays["fa"]))
    opt = Newton(atoms, norm="l2")
    kinds = []
    real_direction = Newton._newton_direction

    def no_progress(self, pos0, f, patch):  # a local step that moves nothing
        kinds.append("local")
        self.n_local_steps += 1

    def direction(self, f):
        kinds.append("global")
        return real_direction(self, f)

    monkeypatch.setattr(Newton, "_local_step", no_progress)
    monkeypatch.setattr(Newton, "_newton_direction", direction)
    monkeypatch.setattr(optimize, "LOCAL_MIN_REDUCTION", 0.5)
    monkeypatch.setattr(Newton, "_local_patches", lambda self, f: np.zeros(len(atoms), int))
    opt.run(fmax=1e-9, steps=4)
    assert kinds == ["local", "global", "local", "global"]


def test_printed_convention_changes_forces(cell):
    fs = cellase.relax(cell, fmax=1e-6)
    pr = cellase.relax(cell, fmax=1e-6, convention="printed")
    assert pr.converged and fs.converged
    assert not np.allclose(fs.fa_forces, pr.fa_forces)


@pytest.mark.parametrize(
    "kwargs, exc, match",
    [
        ({"area_strain": -1.0}, ParameterError, "area_strain"),
        ({"area_strain": float("nan")}, ParameterError, "area_strain"),
        ({"engine": "cg"}, ParameterError, "newton"),
        ({"fmax": 0.0}, ParameterError, "fmax"),
        ({"convention": "linear"}, ParameterError, "force-strain"),
    ],
)
def test_bad_arguments(cell, kwargs, exc, match):
    with pytest.raises(exc, match=match):
        cellase.relax(cell, **kwargs)


def test_atoms_without_bonds_or_fas():
    with pytest.raises(TopologyError, match="no cellase bond topology"):
        cellase.relax(Atoms(positions=[[0, 0, 0]]))
    atoms = Atoms(positions=[[0, 0, 0], [1, 0, 0]])
    cellase.topology.set_bonds(atoms, [0], [1], "cortex", k_t=1.0, k_c=0.1)
    with pytest.raises(TopologyError, match="no FA"):
        cellase.relax(atoms)


def test_non_convergence_is_reported(cell):
    with pytest.warns(RuntimeWarning, match="stopped after 2 iterations"):
        res = cellase.relax(cell, fmax=1e-9, steps=2)
    assert not res.converged
    with pytest.raises(ConvergenceError, match="fmax"):
        cellase.relax(cell, fmax=1e-9, steps=2, raise_on_failure=True)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"local_share": 1.0}, r"local_share must be in \[0, 1\), got 1.0"),
        ({"local_share": -0.1}, "local_share must be in"),
        ({"local_eta": 0.0}, r"local_eta must be in \(0, 1\)"),
        ({"local_fraction": 1.5}, r"local_fraction must be in \(0, 1\]"),
    ],
)
def test_newton_refuses_bad_local_refinement_parameters(cell, kwargs, match):
    atoms = cell.copy()
    atoms.calc = NetworkCalculator()
    with pytest.raises(ValueError, match=match):
        Newton(atoms, **kwargs)


def test_local_share_lets_the_refinement_take_over_earlier(cell):
    """The residual share (default 3 %) cuts the default cell's iterations, same minimum."""
    runs = {}
    for share in (0.0, 0.03):
        atoms = cellase.relaxation.prepare(cell, 0.0)
        atoms.calc = NetworkCalculator()
        atoms.set_constraint(FixAtoms(mask=atoms.arrays["fa"]))
        opt = Newton(atoms, norm="l2", local_share=share)
        assert opt.run(fmax=1e-9, steps=500)
        runs[share] = (opt.nsteps, opt.n_local_steps, atoms.get_potential_energy())
    assert runs[0.03][0] < 0.75 * runs[0.0][0]  # 34 against 67 on this cell
    # the soft membrane's minima are not unique: here the two land 4.9e-8 apart (relative)
    assert runs[0.03][2] == pytest.approx(runs[0.0][2], rel=1e-7)
