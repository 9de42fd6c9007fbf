"""LammpsCalculator's bond_style table fallback (no C++ compiler) against the NumPy engine."""

import warnings

import numpy as np
import pytest
from networks import SMALL, perturbed

import cellase
from cellase import law
from cellase.calculators import LammpsCalculator, NetworkCalculator
from cellase.calculators.lammps_runtime import LammpsError


@pytest.fixture(scope="module")
def small():
    return cellase.build.endothelial_cell(params=SMALL, seed=0)


@pytest.mark.parametrize("conv", law.CONVENTIONS)
def test_table_matches_numpy(small, conv):
    w = perturbed(small, conv, scale=0.3)
    w.calc = NetworkCalculator()
    e0, f0 = w.get_potential_energy(), w.get_forces(apply_constraint=False)
    n = 500
    calc = LammpsCalculator(bond_style="table", table_points=n)
    w.calc = calc
    e1, f1 = w.get_potential_energy(), w.get_forces(apply_constraint=False)
    assert calc.bond_style_used == "table"
    # linear interpolation of the piecewise-linear force with the kink on a node: exact
    np.testing.assert_allclose(f1, f0, rtol=0, atol=1e-9 * np.abs(f0).max())
    # energy: overestimated by at most c K h^2 / (8 r_a^2) per bond
    b = cellase.topology.get_bonds(w)
    r_a = b.r_a(True)
    h = np.diff(calc.table_ranges, axis=1)[:, 0] / (n - 1)
    c = r_a if conv == "force-strain" else 1.0
    bound = np.sum(c * np.maximum(b.k_t, b.k_c) * h**2 / (8 * r_a**2))
    assert -1e-9 * abs(e0) <= e1 - e0 <= bound + 1e-9 * abs(e0)
    # the kink is a table node
    k = (r_a - calc.table_ranges[:, 0]) / h
    np.testing.assert_allclose(k, np.round(k), atol=1e-6)
    d = calc._table_dir
    calc.close()
    assert d is not None and not __import__("os").path.exists(d)


def test_auto_falls_back_with_warning(small, monkeypatch):
    monkeypatch.setenv("CELLASE_NO_PLUGIN", "1")
    w = perturbed(small, "force-strain", scale=0.3)
    calc = LammpsCalculator(table_points=200)
    w.calc = calc
    with pytest.warns(RuntimeWarning, match="CELLASE_NO_PLUGIN.*bond_style table"):
        w.get_potential_energy()
    assert calc.bond_style_used == "table"
    with pytest.raises(LammpsError, match="not available"):
        w.calc = LammpsCalculator(bond_style="plugin")
        w.get_potential_energy()


def test_bond_outside_table_raises_and_recovers(small):
    w = perturbed(small, "force-strain", scale=0.3)
    calc = LammpsCalculator(bond_style="table", table_points=200)
    w.calc = calc
    w.get_potential_energy()
    b = cellase.topology.get_bonds(w)
    p0 = w.get_positions()
    p = p0.copy()
    p[b.j[0], 0] += 500.0
    w.set_positions(p, apply_constraint=False)
    with pytest.raises(LammpsError, match="bond_style table.*table_range"):
        w.get_potential_energy()
    assert calc.lmp is None
    w.set_positions(p0, apply_constraint=False)
    ref = w.copy()
    ref.calc = NetworkCalculator()
    np.testing.assert_allclose(
        w.get_forces(apply_constraint=False),
        ref.get_forces(apply_constraint=False),
        atol=1e-9 * np.abs(ref.get_forces(apply_constraint=False)).max(),
    )
    assert calc.n_setups == 2


@pytest.mark.slow  # ~30 s; its parts: the table's forces (above), the fallback's choice
# (above), LAMMPS FIRE (test_lammps_calculator)
def test_relax_under_fallback(small, monkeypatch):
    monkeypatch.setenv("CELLASE_NO_PLUGIN", "1")
    ref = cellase.relax(small, area_strain=0.1, fmax=1e-8)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = cellase.relax(small, area_strain=0.1, engine="lammps-fire", fmax=1e-2)
    assert res.converged and res.residual < 1e-2
    assert np.abs(res.fa_forces - ref.fa_forces).max() < 0.1
