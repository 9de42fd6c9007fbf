"""NetworkCalculator against the law by finite differences, and Newton on analytic cases."""

import numpy as np
import pytest
from ase import Atoms
from ase.constraints import FixAtoms

from cellase import law, topology
from cellase.calculators import NetworkCalculator
from cellase.optimize import Newton


def random_network(seed=0, n=40, conv="force-strain"):
    """A small random Delaunay network with mixed tension/compression after activation."""
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, 10, (n, 2))
    edges = set()
    for s in Delaunay(pts).simplices:
        for a, b in ((0, 1), (1, 2), (0, 2)):
            edges.add(tuple(sorted((s[a], s[b]))))
    e = np.array(sorted(edges))
    atoms = Atoms(positions=np.c_[pts, np.zeros(n)])
    m = len(e)
    topology.set_bonds(
        atoms,
        e[:, 0],
        e[:, 1],
        "cortex",
        activation=rng.uniform(0.8, 1.2, m),
        k_t=rng.uniform(1, 30, m),
        k_c=rng.uniform(0.1, 3, m),
    )
    atoms.info["cellase_convention"] = conv
    atoms.calc = NetworkCalculator()
    return atoms


@pytest.mark.parametrize("conv", law.CONVENTIONS)
def test_forces_are_energy_gradient(conv):
    atoms = random_network(1, conv=conv)
    f = atoms.get_forces()
    pos = atoms.get_positions()
    h = 1e-6
    for a in range(0, len(atoms), 7):
        for c in range(2):
            p = pos.copy()
            p[a, c] += h
            atoms.set_positions(p)
            ep = atoms.get_potential_energy()
            p[a, c] -= 2 * h
            atoms.set_positions(p)
            em = atoms.get_potential_energy()
            assert f[a, c] == pytest.approx(-(ep - em) / (2 * h), rel=1e-6, abs=1e-9)
    assert np.all(f[:, 2] == 0.0)


@pytest.mark.parametrize("conv", law.CONVENTIONS)
def test_hessian_is_force_jacobian(conv):
    atoms = random_network(2, n=25, conv=conv)
    hess = atoms.calc.get_hessian(atoms).toarray()
    pos = atoms.get_positions()
    h = 1e-6
    fd = np.zeros_like(hess)
    for k in range(2 * len(atoms)):
        p = pos.copy()
        p[k // 2, k % 2] += h
        atoms.set_positions(p)
        fp = atoms.get_forces()[:, :2].ravel()
        p[k // 2, k % 2] -= 2 * h
        atoms.set_positions(p)
        fm = atoms.get_forces()[:, :2].ravel()
        fd[:, k] = -(fp - fm) / (2 * h)
    atoms.set_positions(pos)
    np.testing.assert_allclose(hess, fd, rtol=1e-5, atol=1e-6 * np.abs(hess).max())
    np.testing.assert_allclose(hess, hess.T, atol=1e-12)
    mod = atoms.calc.get_hessian(atoms, modified=True).toarray()
    assert np.linalg.eigvalsh(mod).min() > -1e-9 * np.abs(mod).max()


def test_energy_sums_bond_energies_and_caches():
    atoms = random_network(3)
    e = atoms.get_potential_energy()
    assert e == pytest.approx(atoms.calc.get_bond_energies(atoms).sum(), rel=1e-14)
    assert atoms.get_potential_energies().sum() == pytest.approx(e, rel=1e-12)
    # a topology change (new stiffnesses) must invalidate the cached result
    b = topology.get_bonds(atoms)
    topology.update_bonds(atoms, k_t=2 * b.k_t, k_c=2 * b.k_c)
    assert atoms.get_potential_energy() == pytest.approx(2 * e, rel=1e-12)


def test_activated_flag_uses_r0():
    atoms = random_network(4)
    atoms.calc = NetworkCalculator(activated=False)
    assert atoms.get_potential_energy() == 0.0  # generated lengths are the current ones


def chain(n_bonds, length, r0, activation, k_t, k_c, conv="force-strain"):
    """Collinear chain of bonds between two held ends a distance *length* apart."""
    x = np.linspace(0.0, length, n_bonds + 1)
    atoms = Atoms(positions=np.c_[x, np.zeros((n_bonds + 1, 2))])
    idx = np.arange(n_bonds)
    topology.set_bonds(
        atoms, idx, idx + 1, "ventral_sf", r0=r0, activation=activation, k_t=k_t, k_c=k_c
    )
    atoms.info["cellase_convention"] = conv
    atoms.set_constraint(FixAtoms(indices=[0, n_bonds]))
    atoms.calc = NetworkCalculator()
    return atoms


@pytest.mark.parametrize("length", [12.0, 7.0])  # tension / compression
def test_chain_closed_form(length):
    """Bonds in series carry one tension T = (L − Σ r_a) / Σ (r_a / K)."""
    rng = np.random.default_rng(5)
    n = 6
    r0 = rng.uniform(1, 2, n)
    a = rng.uniform(0.8, 1.0, n)
    k_t, k_c = rng.uniform(5, 30, n), rng.uniform(0.5, 3, n)
    atoms = chain(n, length, r0, a, k_t, k_c)
    r_a = a * r0
    k = k_t if length > r_a.sum() else k_c
    t_exact = (length - r_a.sum()) / np.sum(r_a / k)
    assert Newton(atoms, norm="l2").run(fmax=1e-12, steps=50)
    f_end = atoms.get_forces(apply_constraint=False)
    np.testing.assert_allclose(f_end[n, 0], -t_exact, rtol=1e-10)
    np.testing.assert_allclose(f_end[0, 0], t_exact, rtol=1e-10)
    lengths = np.diff(atoms.positions[:, 0])
    np.testing.assert_allclose(lengths, r_a * (1 + t_exact / k), rtol=1e-10)


def test_symmetric_star():
    """A centre node pulled by k symmetric spokes returns to the centre; FA pull = T."""
    k, radius = 7, 10.0
    ang = 2 * np.pi * np.arange(k) / k
    rim = np.c_[radius * np.cos(ang), radius * np.sin(ang), np.zeros(k)]
    pos = np.vstack([[1.5, -0.7, 0.0], rim])
    atoms = Atoms(positions=pos)
    topology.set_bonds(
        atoms,
        np.zeros(k, int),
        np.arange(1, k + 1),
        "cortex",
        r0=np.full(k, 10.0),
        activation=0.95,
        k_t=29.1,
        k_c=2.91,
    )
    atoms.set_constraint(FixAtoms(indices=np.arange(1, k + 1)))
    atoms.calc = NetworkCalculator()
    assert Newton(atoms, norm="l2").run(fmax=1e-12, steps=50)
    np.testing.assert_allclose(atoms.positions[0], 0.0, atol=1e-12)
    t = 29.1 * (radius / 9.5 - 1)
    f = atoms.get_forces(apply_constraint=False)[1:, :2]
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), t, rtol=1e-10)
    np.testing.assert_allclose(f, -t * pos[1:, :2] / radius, atol=1e-10)


def test_newton_rejects_calculator_without_hessian():
    from ase.calculators.emt import EMT

    atoms = Atoms("Cu2", positions=[[0, 0, 0], [2.5, 0, 0]])
    atoms.calc = EMT()
    with pytest.raises(TypeError, match="get_hessian"):
        Newton(atoms)


def test_newton_rejects_unsupported_constraint():
    from ase.constraints import FixBondLength

    atoms = chain(3, 5.0, np.ones(3), 1.0, 1.0, 0.1)
    atoms.set_constraint(FixBondLength(0, 1))
    with pytest.raises(NotImplementedError, match="FixBondLength"):
        Newton(atoms)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_non_finite_position_is_named_and_huge_finite_ones_pass(bad):
    """check_positions names the first bad atom; finite positions whose sum overflows pass."""
    from cellase.calculators.network import check_positions
    from cellase.errors import GeometryError

    pos = np.zeros((5, 3))
    pos[3, 1] = bad
    with pytest.raises(GeometryError, match=r"atom 3 has a non-finite position .* 1 atom\(s\)"):
        check_positions(pos)
    check_positions(np.full((5, 3), 1e308))  # sum is inf, every entry finite


def test_a_zero_length_bond_is_refused():
    from cellase.errors import TopologyError

    atoms = Atoms(positions=[[0, 0, 0], [1.0, 0, 0], [1.0, 0, 0]])
    topology.set_bonds(atoms, [0, 1], [1, 2], "cortex", r0=[1.0, 1.0], k_t=10.0, k_c=1.0)
    atoms.calc = NetworkCalculator()
    with pytest.raises(TopologyError, match=r"bond 1 \(atoms 1-2\) has zero length"):
        atoms.get_potential_energy()


@pytest.mark.parametrize("one_bond_per_pair", [False, True])
def test_hessian_pattern_assembles_what_coo_summation_gives(one_bond_per_pair):
    """HessianPattern's one-bincount assembly: the matrix COO summation gives, sorted CSR.

    Random bonds, repeated pairs and both orientations of a pair included;
    every 2×2 block entry is in the pattern (explicit zeros kept).
    """
    import scipy.sparse as sp

    from cellase.calculators.network import HessianPattern

    rng = np.random.default_rng(7)
    n = 40
    i, j = rng.integers(0, n, 300), rng.integers(0, n, 300)
    i, j = i[i != j], j[i != j]
    i[:5], j[:5] = j[5:10], i[5:10]  # a pair in both orientations
    if one_bond_per_pair:  # the rule in cellase's networks: off-diagonal blocks scattered
        _, first = np.unique(np.minimum(i, j) * n + np.maximum(i, j), return_index=True)
        i, j = i[np.sort(first)], j[np.sort(first)]
    k = rng.normal(size=(len(i), 2, 2))
    pattern = HessianPattern(i, j, n)
    assert pattern._split == one_bond_per_pair
    h = pattern.assemble(k)
    rows, cols, vals = [], [], []
    for a, b, sign in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
        for c in range(2):
            for d in range(2):
                rows.append(2 * a + c)
                cols.append(2 * b + d)
                vals.append(sign * k[:, c, d])
    ref = sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=h.shape
    ).tocsr()
    ref.sum_duplicates()
    assert h.has_sorted_indices
    np.testing.assert_allclose(h.toarray(), ref.toarray(), rtol=0, atol=1e-12)
    blocks = {
        (2 * a + c, 2 * b + d)
        for a, b in zip(np.r_[i, j, i, j], np.r_[i, j, j, i], strict=True)
        for c in range(2)
        for d in range(2)
    }
    stored = {
        (r, cc) for r in range(h.shape[0]) for cc in h.indices[h.indptr[r] : h.indptr[r + 1]]
    }
    assert stored == blocks and h.nnz == len(blocks)
