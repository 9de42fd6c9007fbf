"""Numerical stress tests of the Newton relaxation: converge, or fail clearly — never NaN."""

import warnings

import numpy as np
import pytest
from ase import Atoms
from ase.constraints import FixAtoms

import cellase
from cellase.calculators import NetworkCalculator
from cellase.optimize import Newton


def assert_sound(res, fmax):
    assert np.all(np.isfinite(res.atoms.positions))
    assert np.all(np.isfinite(res.fa_forces))
    assert res.converged and res.residual < fmax
    f = res.fa_forces
    assert np.linalg.norm(f.sum(axis=0)) < 1e-6 * np.abs(f).sum()


@pytest.mark.parametrize(
    "params, eps",
    [
        ({"fibres.cortex.a": 0.5, "fibres.ventral_sf.a": 0.5, "perinuclear_sf.a": 0.5}, 0.0),
        # cortex 1000x softer: nuclear actin / cortex contrast 3.4e4, nuclear / membrane 1e4
        ({"fibres.cortex.K_t": 0.0291, "fibres.cortex.K_c": 0.00291}, 0.1),
        ({}, 1.25),  # 50 % equibiaxial stretch: (1.5)² − 1
        ({"min_fibre_length": 0.0}, 0.1),  # raw Voronoi: bonds down to 1e-4 of the median
    ],
    ids=["activation-0.5", "stiffness-contrast", "stretch-50pct", "raw-network"],
)
def test_extreme_cells_converge(params, eps):
    cell = cellase.build.endothelial_cell(params=params, seed=4)
    res = cellase.relax(cell, area_strain=eps, fmax=1e-6)
    assert_sound(res, 1e-6)


def test_stronger_activation_pulls_harder():
    cell = cellase.build.endothelial_cell(seed=4)
    strong = cellase.build.endothelial_cell(params={"fibres.cortex.a": 0.5}, seed=4)
    f1 = cellase.relax(cell, fmax=1e-6).mean_fa_force
    f2 = cellase.relax(strong, fmax=1e-6).mean_fa_force
    assert f2 > 2 * f1


def test_near_collinear_and_floppy_region():
    """A tensioned triangulated core plus an untensioned, sub-isostatic tail.

    The tail (a zig-zag of nearly collinear nodes at zero strain hanging from
    the core) has zero-stiffness modes; Newton must still converge on the
    core and leave the tail finite and unstressed.
    """
    core = np.array([[0, 0], [10, 0], [5, 8], [5, 3]], float)
    tail = np.array([[10 + 2 * k, 1e-4 * (-1) ** k] for k in range(1, 8)], float)
    pos = np.vstack([core, tail])
    atoms = Atoms(positions=np.c_[pos, np.zeros(len(pos))])
    core_bonds = [(0, 1), (1, 2), (2, 0), (0, 3), (1, 3), (2, 3)]
    tail_bonds = [(1, 4)] + [(k, k + 1) for k in range(4, 10)]
    i, j = np.array(core_bonds + tail_bonds).T
    act = np.r_[np.full(len(core_bonds), 0.9), np.ones(len(tail_bonds))]
    cellase.topology.set_bonds(atoms, i, j, "cortex", activation=act, k_t=29.1, k_c=2.91)
    atoms.set_constraint(FixAtoms(indices=[0, 1, 2]))
    atoms.calc = NetworkCalculator()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no NaN/overflow warnings from NumPy either
        assert Newton(atoms, norm="l2").run(fmax=1e-10, steps=100)
    assert np.all(np.isfinite(atoms.positions))
    t = atoms.calc.get_bond_tensions(atoms)
    assert np.all(np.abs(t[len(core_bonds) :]) < 1e-9)  # the tail stays slack
    # the free core node sits where its three bonds balance: T = K ε with ε < 0 impossible
    assert np.all(t[3:6] > 0)


def test_degenerate_geometry_is_a_clear_error():
    """Two bonded nodes on top of each other: a clear error, not NaN."""
    atoms = Atoms(positions=[[0, 0, 0], [0, 0, 0], [1, 0, 0]])
    cellase.topology.set_bonds(atoms, [0, 1], [1, 2], "cortex", r0=[1.0, 1.0], k_t=1.0, k_c=0.1)
    atoms.calc = NetworkCalculator()
    with pytest.raises(cellase.errors.TopologyError, match="zero length"):
        atoms.get_forces()
