"""LAMMPS failures surface as Python exceptions with LAMMPS' message; nothing dies."""

import numpy as np
import pytest

from cellase.calculators import lammps_runtime as rt

BOX_2D = (
    "units lj\ndimension 2\nboundary f f p\natom_style bond\natom_modify map array sort 0 0\n"
    "region b block 0 10 0 10 -0.5 0.5\ncreate_box 1 b bond/types 1 extra/bond/per/atom 2\n"
    "mass 1 1.0\n"
)


@pytest.fixture
def lmp():
    inst = rt.new_lammps()
    yield inst
    inst.close()


def _two_bonded_atoms(lmp, style):
    lmp.commands_string(BOX_2D + style)
    lmp.create_atoms(2, [1, 2], [1, 1], [2.0, 5.0, 0.0, 3.0, 5.0, 0.0])
    lmp.command("create_bonds single/bond 1 1 2 special no")


def test_lost_atom_and_missing_bond_atom_are_exceptions(lmp):
    """An atom pushed out of a fixed box: LAMMPS' 'Lost atoms' / 'Bond atoms missing'."""
    _two_bonded_atoms(lmp, "bond_style harmonic\nbond_coeff 1 1.0 1.0\n")
    lmp.commands_string("thermo_modify lost error\nrun 0")
    x = lmp.numpy.extract_atom("x")
    x[1, 0] = 50.0  # far outside the fixed box
    with pytest.raises(rt.LammpsError, match="Lost atoms|Bond atoms .* missing|Out of range"):
        lmp.command("run 1")
    # the interpreter and the instance survive: ask it something
    assert lmp.extract_setting("dimension") == 2


def test_bad_plugin_coefficients_are_exceptions(lmp):
    if not rt.load_plugin(lmp):
        pytest.fail(f"plugin unavailable: {rt.plugin_status()}")
    _two_bonded_atoms(lmp, f"bond_style {rt.PLUGIN_STYLE} force-strain\n")
    for bad in ("1 -1.0 1.0 0.1", "1 1.0 -2.0 0.1", "1 1.0 1.0"):
        with pytest.raises(rt.LammpsError):
            lmp.command(f"bond_coeff {bad}")
    lmp.command("bond_coeff 1 1.0 10.0 1.0")
    lmp.command("run 0")
    assert lmp.get_thermo("pe") == pytest.approx(0.0)  # r = r_a = 1


def test_nan_positions_are_rejected_by_calculators():
    import cellase
    from cellase.calculators import LammpsCalculator, NetworkCalculator

    cell = cellase.build.endothelial_cell(seed=2)
    for calc in (NetworkCalculator(), LammpsCalculator()):
        atoms = cell.copy()
        atoms.calc = calc
        atoms.positions[3, 0] = np.nan
        with pytest.raises((cellase.errors.CellaseError, ValueError), match="finite|NaN|nan"):
            atoms.get_potential_energy()
