"""LammpsCalculator: the exact bilinear bond in LAMMPS against the NumPy engine."""

import numpy as np
import pytest
from ase.optimize import FIRE, LBFGS, BFGSLineSearch
from networks import delaunay_network, perturbed

import cellase
from cellase import law, topology
from cellase.calculators import LammpsCalculator, NetworkCalculator
from cellase.calculators.lammps_runtime import LammpsError
from cellase.optimize import Newton


@pytest.fixture(scope="module")
def cell():
    return cellase.build.endothelial_cell(seed=1)


@pytest.mark.parametrize("conv", law.CONVENTIONS)
def test_energy_and_forces_equal_numpy(cell, conv):
    w = perturbed(cell, conv)
    w.calc = NetworkCalculator()
    e0, f0 = w.get_potential_energy(), w.get_forces(apply_constraint=False)
    tens = w.calc.get_bond_tensions(w)
    assert (tens > 0).any() and (tens < 0).any()  # both branches of the law are exercised
    w.calc = LammpsCalculator()
    for _ in range(3):  # first call sets up, later calls scatter positions
        e1, f1 = w.get_potential_energy(), w.get_forces(apply_constraint=False)
        assert e1 == pytest.approx(e0, rel=1e-10)
        np.testing.assert_allclose(f1, f0, rtol=0, atol=1e-10 * np.abs(f0).max())
        p = w.get_positions()
        p[:, :2] += 0.05
        w.set_positions(p, apply_constraint=False)
        ref = w.copy()
        ref.calc = NetworkCalculator()
        e0, f0 = ref.get_potential_energy(), ref.get_forces(apply_constraint=False)
    assert w.calc.n_setups == 1


def test_topology_change_rebuilds(cell):
    w = perturbed(cell, "force-strain")
    calc = LammpsCalculator()
    w.calc = calc
    e = w.get_potential_energy()
    b = topology.get_bonds(w)
    topology.update_bonds(w, k_t=2 * b.k_t, k_c=2 * b.k_c)
    assert w.get_potential_energy() == pytest.approx(2 * e, rel=1e-12)
    assert calc.n_setups == 2
    del w[[5, 9]]  # deleting atoms changes the node set: rebuilt, still exact
    e_lmp = w.get_potential_energy()
    ref = w.copy()
    ref.calc = NetworkCalculator()
    assert e_lmp == pytest.approx(ref.get_potential_energy(), rel=1e-10)


def delaunay(seed=3, n=120):
    return delaunay_network(seed=seed, n=n, size=40.0, activation=0.85, hold_every=6)


@pytest.mark.parametrize("style", ["cg", "fire"])
def test_lammps_minimize_reaches_newtons_minimum(style):
    atoms = delaunay()
    ref = atoms.copy()
    ref.calc = NetworkCalculator()
    assert Newton(ref, norm="l2").run(fmax=1e-11, steps=100)
    calc = LammpsCalculator()
    atoms.calc = calc
    res = calc.minimize(atoms, fmax=1e-10, style=style)
    assert res.residual < 1e-10
    assert res.n_evaluations >= res.n_iter > 0
    np.testing.assert_allclose(atoms.positions, ref.positions, rtol=0, atol=1e-6)
    held = atoms.constraints[0].index
    np.testing.assert_array_equal(atoms.positions[held], delaunay().positions[held])


def test_relax_engine_lammps(cell):
    res = cellase.relax(cell, area_strain=0.1, engine="lammps", fmax=1e-3)
    assert res.converged and res.residual < 1e-3
    ref = cellase.relax(cell, area_strain=0.1, fmax=1e-9)
    # at 1 pN, CG's FA forces are within a few pN of the exact minimum's
    assert np.abs(res.fa_forces - ref.fa_forces).max() < 0.05
    f = res.fa_forces
    assert np.linalg.norm(f.sum(axis=0)) < 1e-3


def test_relax_engine_lammps_mpi_on_two_ranks(cell):
    res = cellase.relax(cell, area_strain=0.1, engine="lammps-mpi", ranks=2, fmax=1e-3)
    assert res.engine == "lammps-mpi"
    assert res.converged and res.residual < 1e-3  # evaluated by the NumPy calculator
    ref = cellase.relax(cell, area_strain=0.1, fmax=1e-9)
    assert np.abs(res.fa_forces - ref.fa_forces).max() < 0.05
    assert isinstance(res.atoms.calc, NetworkCalculator)


@pytest.mark.parametrize(
    "optimizer, fmax, atol",
    [(FIRE, 1e-6, 1e-4), (LBFGS, 1e-8, 1e-6), (BFGSLineSearch, 1e-8, 1e-6)],
)
def test_ase_optimisers_on_lammps_forces(optimizer, fmax, atol):
    """The interactive path: ASE optimisers with FixAtoms driving LAMMPS forces."""
    atoms = delaunay(n=60)
    ref = atoms.copy()
    ref.calc = NetworkCalculator()
    assert Newton(ref, norm="l2").run(fmax=1e-11, steps=100)
    atoms.calc = LammpsCalculator()
    assert optimizer(atoms, logfile=None).run(fmax=fmax, steps=5000)
    np.testing.assert_allclose(atoms.positions, ref.positions, rtol=0, atol=atol)


def test_lammps_errors_surface_and_calculator_recovers(cell):
    w = perturbed(cell, "force-strain")
    calc = LammpsCalculator()
    w.calc = calc
    e = w.get_potential_energy()
    with pytest.raises(LammpsError, match="Unknown command"):
        calc._run("not_a_lammps_command 1 2")
    assert calc.lmp is None  # closed cleanly ...
    p = w.get_positions()
    p[0, 0] += 1e-3
    w.set_positions(p, apply_constraint=False)
    ref = w.copy()
    ref.calc = NetworkCalculator()
    assert w.get_potential_energy() == pytest.approx(ref.get_potential_energy(), rel=1e-10)
    assert abs(w.get_potential_energy() - e) < 1.0  # ... and usable again (rebuilt)
    assert calc.n_setups == 2
    with pytest.raises(cellase.errors.ParameterError, match="style"):
        calc.minimize(w, style="sd")
