"""cellase.patch_newton: the local refinement's patch solves, all at once."""

import numpy as np
import pytest
import scipy.sparse as sp

import cellase
from cellase.calculators import NetworkCalculator
from cellase.errors import ParameterError
from cellase.linalg import SPDFactor
from cellase.optimize import Newton, patch_networks
from cellase.patch_newton import PatchNewton, bracketing_line_search


@pytest.fixture(scope="module")
def slack():
    """A default cell and the patches of its local refinement's steps, as Newton made them."""
    from ase.constraints import FixAtoms

    atoms = cellase.relaxation.prepare(cellase.build.endothelial_cell(seed=1), 0.0)
    atoms.calc = NetworkCalculator()
    atoms.set_constraint(FixAtoms(mask=atoms.arrays["fa"]))
    seen = []

    class Spy(Newton):
        def _local_step(self, pos0, f, patch):
            seen.append((pos0.copy(), patch.copy()))
            super()._local_step(pos0, f, patch)

    Spy(atoms, norm="l2").run(fmax=1e-9, steps=500)
    assert len(seen) >= 3  # three local steps on this cell
    bonds = atoms.calc.bonds(atoms)
    out = []
    for pos, patch in seen:
        work = atoms.copy()
        work.positions = pos
        work.calc = NetworkCalculator()
        f2 = (work.get_forces()[:, :2] ** 2).sum(axis=1)
        todo = np.arange(int(patch.max()) + 1)
        # targets as the refinement sets them, above round-off (1e-12 nN on a cell)
        fmax = np.maximum(1e-9, 1e-2 * np.sqrt(np.bincount(patch[patch >= 0], f2[patch >= 0])))
        out.append((work, patch, todo, fmax))
    return bonds, out


def _one_by_one(atoms, bonds, patch, todo, fmax, **newton):
    """Each patch by an ASE Newton of its own (what the local refinement did before)."""
    pos = atoms.positions.copy()
    steps = {}
    for p, nodes, n_in, sub in patch_networks(atoms.positions, bonds, patch, todo, "force-strain"):
        sub.calc = NetworkCalculator()
        opt = Newton(sub, localize=False, **newton)
        opt.run(fmax=fmax[list(todo).index(p)], steps=200)
        pos[nodes[:n_in]] = sub.positions[:n_in]
        steps[p] = opt.nsteps
    return pos, steps


@pytest.mark.parametrize("norm", ["l2", "max"])
def test_patches_together_take_the_steps_each_takes_alone(slack, norm):
    """Same steps and positions per patch as one ASE Newton per patch (two codes).

    Patches on long paths (tens of steps through the law's kink, or the cap
    of 200) may part from the other code by round-off; they must reach their
    targets (or the cap) all the same.
    """
    bonds, cases = slack
    long_paths = 0
    for atoms, patch, todo, fmax in cases:
        alone, steps = _one_by_one(atoms, bonds, patch, todo, fmax, norm=norm, solver="superlu")
        solver = PatchNewton(
            atoms.positions,
            bonds,
            patch,
            todo,
            fmax,
            activated=True,
            convention="force-strain",
            norm=norm,
        )
        moved = solver.run()
        assert set(solver.nodes.tolist()) == set(np.flatnonzero(patch >= 0).tolist())
        work = atoms.copy()
        work.calc = NetworkCalculator()
        work.positions[solver.nodes] = moved
        f = work.get_forces()[:, :2]
        for k, p in enumerate(todo):
            fp = f[patch == p]
            value = np.linalg.norm(fp) if norm == "l2" else np.linalg.norm(fp, axis=1).max()
            assert value < fmax[k] or solver.steps[k] == 200
            if steps[p] < 20:
                assert solver.steps[k] == steps[p]
                mine = np.isin(solver.nodes, np.flatnonzero(patch == p))
                assert np.abs(moved[mine] - alone[solver.nodes[mine]]).max() < 1e-9
            else:
                long_paths += 1
        assert solver.steps.sum() > 0
    assert long_paths <= 3 * len(cases)


def test_a_subset_of_patches_and_their_own_targets(slack):
    bonds, cases = slack
    atoms, patch, todo, fmax = cases[1]
    todo, fmax = todo[::2], np.geomspace(1e-3, 1e-8, len(todo[::2]))
    _, steps = _one_by_one(atoms, bonds, patch, todo, fmax, norm="l2")
    solver = PatchNewton(
        atoms.positions, bonds, patch, todo, fmax, activated=True, convention="force-strain"
    )
    solver.run()
    short = [steps[p] < 20 for p in todo]
    assert solver.steps[short].tolist() == [steps[p] for p in todo[short]]
    assert np.all(np.isin(patch[solver.nodes], todo))


def test_step_cap_and_the_indefinite_exact_hessian(slack):
    """max_steps caps every patch; a compressed, buckling patch takes the modified Hessian."""
    bonds, cases = slack
    atoms, patch, todo, _ = cases[0]
    pos = atoms.positions.copy()
    pos[patch >= 0, :2] *= 0.97  # compress the patches towards the origin: indefinite
    solver = PatchNewton(
        pos, bonds, patch, todo, 1e-12, activated=True, convention="force-strain", max_steps=2
    )
    solver.run()
    assert solver.steps.max() == 2
    assert solver.n_modified > 0
    moved = atoms.copy()
    moved.positions = pos
    _, steps = _one_by_one(moved, bonds, patch, todo, np.full(len(todo), 1e-12), norm="l2")
    assert max(steps.values()) > 2  # the cap was what stopped them


def test_newton_with_local_refinement_matches_the_global_minimum():
    """Local refinement (batched patches) and global steps only: the same minimum."""
    from networks import delaunay_network

    out = {}
    for localize in (False, True):
        atoms = delaunay_network(seed=3, n=200, size=30.0, hold_every=9)
        atoms.calc = NetworkCalculator()
        opt = Newton(atoms, norm="l2", localize=localize, local_fraction=1.0)
        assert opt.run(fmax=1e-9, steps=300)
        out[localize] = (atoms.positions.copy(), atoms.get_potential_energy(), opt)
    assert out[True][2].n_local_steps > 0
    assert abs(out[True][1] - out[False][1]) < 1e-9 * abs(out[False][1])
    assert np.abs(out[True][0] - out[False][0]).max() < 1e-6


def test_pivots_tell_each_block_s_definiteness():
    rng = np.random.default_rng(4)
    blocks, definite = [], []
    for k in range(12):
        q, _ = np.linalg.qr(rng.normal(size=(5, 5)))
        ev = rng.uniform(0.5, 2.0, 5)
        if k % 3 == 0:
            ev[rng.integers(5)] *= -1.0
        blocks.append(q @ np.diag(ev) @ q.T)
        definite.append(bool(np.all(ev > 0)))
    a = sp.block_diag(blocks, format="csc")
    for backend in ("qdldl", "superlu"):
        piv = SPDFactor(a, backend, check_pd=False).pivots()
        assert [bool(np.all(piv[5 * k : 5 * k + 5] > 0)) for k in range(12)] == definite
        # inertia: as many negative pivots as negative eigenvalues
        assert int(np.sum(piv < 0)) == 12 - sum(definite)
    order = np.random.default_rng(0).permutation(a.shape[0])
    fac = SPDFactor(a[order][:, order], "superlu", check_pd=False, perm=order, permuted=True)
    piv = fac.pivots()
    assert [bool(np.all(piv[5 * k : 5 * k + 5] > 0)) for k in range(12)] == definite


def test_pivots_need_an_ldl_or_lu_factor():
    from networks import need_backend

    need_backend("pardiso")
    with pytest.raises(ParameterError, match="pivots.*QDLDL, SuperLU.*'pardiso'"):
        SPDFactor(sp.identity(3, format="csc"), "pardiso").pivots()


def test_line_search_brackets_the_kink_and_extends_an_undershoot():
    """Three groups: a kinked line (minimum at 0.3), a long one (minimum at 6), a quadratic."""
    kink, far = 0.3, 6.0

    def evaluate(a):
        a = np.asarray(a, float)
        e = np.array(
            [
                np.where(a[0] < kink, -(a[0]), -kink + 50 * (a[0] - kink) ** 2),
                (a[1] - far) ** 2 - far**2,
                (a[2] - 1.0) ** 2 - 1.0,
            ]
        )
        d = np.array(
            [np.where(a[0] < kink, -1.0, 100 * (a[0] - kink)), 2 * (a[1] - far), 2 * (a[2] - 1.0)]
        )
        return e, d, np.abs(d)

    slope = np.array([-1.0, -2 * far, -2.0])
    alpha, stale, failed = bracketing_line_search(evaluate, np.zeros(3), slope, np.abs(slope))
    assert not failed.any()
    assert abs(alpha[0] - kink) < 0.01  # within |φ'| ≤ ¼ |φ'(0)| of the kink's minimum
    assert 4.0 <= alpha[1] <= 8.0  # extended past 1, 2, 4
    assert alpha[2] == 1.0
    e, d, _ = evaluate(alpha)
    assert np.all(e < 0) and np.all(np.abs(d) <= 0.25 * np.abs(slope))
    # a group not searched stays at 0 and is never moved
    alpha, _, _ = bracketing_line_search(
        evaluate, np.zeros(3), slope, np.abs(slope), np.array([True, False, True])
    )
    assert alpha[1] == 0.0 and alpha[2] == 1.0


def test_line_search_without_decrease_keeps_its_last_trial():
    """A line that only rises: no Armijo point, the group fails; another takes its best point."""
    calls = []

    def evaluate(a):
        calls.append(np.array(a, float))
        e = np.array([1.0 + a[0], np.where(a[1] > 0.5, 1.0, -a[1] * 1e-3)])
        d = np.array([1.0, 5.0])  # φ' > 0 everywhere: never accepted
        return e, d, np.ones(2)

    alpha, stale, failed = bracketing_line_search(
        evaluate, np.zeros(2), np.array([-1.0, -1.0]), np.ones(2)
    )
    assert failed.tolist() == [True, False]
    assert alpha[0] == calls[-1][0]  # the last trial of the failed group
    assert 0 < alpha[1] <= 0.5  # the lowest Armijo point of the other
    assert stale == (alpha[1] != calls[-1][1])


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"norm": "inf"}, "norm 'inf' is not known"),
        ({"solver": "pardiso"}, "'qdldl' or 'superlu'"),
    ],
)
def test_bad_arguments(slack, kwargs, match):
    bonds, cases = slack
    atoms, patch, _, _ = cases[0]
    with pytest.raises(ValueError, match=match):
        PatchNewton(
            atoms.positions,
            bonds,
            patch,
            [0],
            [1e-9],
            activated=True,
            convention="force-strain",
            **kwargs,
        )
