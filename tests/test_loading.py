"""Load cases (cellase.loading): equibiaxial and uniaxial pre-stretch through relax and couple."""

from __future__ import annotations

import math

import numpy as np
import pytest

import cellase
from cellase import Prestretch
from cellase.errors import ParameterError
from cellase.loading import as_prestretch
from cellase.relaxation import prepare
from cellase.substrate import FEBlock, Layer


def test_uniaxial_stretches_keep_the_sheet_volume():
    p = Prestretch(uniaxial=0.2)
    lx, ly = p.stretches
    assert lx == pytest.approx(1.2) and ly == pytest.approx(1 / math.sqrt(1.2))
    assert lx * ly * ly == pytest.approx(1.0)  # λ_z = λ_y: incompressible sheet
    assert p.area_strain == pytest.approx(lx * ly - 1.0)
    np.testing.assert_allclose(p.displacement([[10.0, 5.0]]), [[2.0, 5.0 * (ly - 1.0)]])
    assert not p.equibiaxial and Prestretch(0.1).equibiaxial


def test_equibiaxial_is_the_number():
    assert as_prestretch(0.1) == Prestretch(0.1)
    assert Prestretch(0.1).stretches == (math.sqrt(1.1), math.sqrt(1.1))
    assert as_prestretch(0.1).key != Prestretch(uniaxial=0.1).key


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"area_strain": 0.1, "uniaxial": 0.2}, "not both"),
        ({"uniaxial": -1.5}, "uniaxial = -1.5"),
        ({"area_strain": float("nan")}, "area_strain = nan"),
    ],
)
def test_bad_load_cases(kwargs, match):
    with pytest.raises(ParameterError, match=match):
        Prestretch(**kwargs)


def test_uniaxial_has_no_single_stretch():
    with pytest.raises(ParameterError, match="uniaxial 20 % has no single stretch"):
        _ = Prestretch(uniaxial=0.2).stretch


@pytest.fixture(scope="module")
def cell():
    return cellase.build.endothelial_cell(seed=1)


def test_prepare_maps_every_node_by_the_stretch(cell):
    load = Prestretch(uniaxial=0.2)
    work = prepare(cell, load)
    ref = cell.arrays["reference"][:, :2]
    np.testing.assert_allclose(work.positions[:, :2], ref * np.array(load.stretches))


def test_relax_and_couple_under_uniaxial_stretch(cell):
    load = Prestretch(uniaxial=0.2)
    rigid = cellase.relax(cell, load, fmax=1e-7, warn=False)
    assert rigid.converged and rigid.load == load
    assert rigid.area_strain == pytest.approx(load.area_strain)
    res = cellase.couple(cell, Layer(), load, start=rigid)
    assert res.converged and res.R_cell < 1e-6 and res.load == load
    # the FAs start on the uniaxially stretched substrate
    np.testing.assert_allclose(
        res.substrate.reference_positions,
        cell.arrays["reference"][res.fa_indices, :2] * np.array(load.stretches),
    )
    with pytest.raises(ParameterError, match="start was relaxed at uniaxial 20 %"):
        cellase.couple(cell, Layer(), 0.1, start=rigid)
    # pulled along x: the traction dipole is more tensile along x than y than at 0 %
    iso = cellase.couple(cell, Layer(), 0.0)
    d_uni = res.dipole_moment - iso.dipole_moment
    assert d_uni[0, 0] < d_uni[1, 1]


def test_fe_block_refuses_a_uniaxial_stretch():
    with pytest.raises(ParameterError, match="needs an equibiaxial load case"):
        FEBlock().thickness_stretch(Prestretch(uniaxial=0.1))
