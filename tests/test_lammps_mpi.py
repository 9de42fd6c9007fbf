"""minimize_mpi: LAMMPS' minimiser on 1 and 2 MPI ranks (mpiexec of the mpich wheel).

Tolerances. On a rigid (triangulated) network with a unique, well-conditioned
minimum, LAMMPS CG reaches 1e-10 nN on 1 and on 2 ranks, and both land on
Newton's minimum to 1e-6 µm — the same bound as the in-process test of
``test_lammps_calculator.py``. On a cell at 1 pN the minimum is only
approached: 1 and 2 ranks sum forces in a different order, so CG takes a
different path from the first iteration and stops at a different 1-pN state
(measured: 0.016 µm apart, energies 2.3e-9 relative apart); LAMMPS' 1-pN states
are 0.16–1.4 µm from the exact minimum (benchmarks/README.md, solvers), so the
test asks for 0.2 µm and 1e-7 relative energy, and FA forces within 0.05 nN
(the bound the in-process CG test uses against Newton's minimum).
"""

import json
import os
import stat
from pathlib import Path

import numpy as np
import pytest
from ase.constraints import FixAtoms, FixCartesian
from networks import delaunay_network

import cellase
from cellase.calculators import LammpsCalculator, NetworkCalculator
from cellase.calculators import lammps_mpi as lm
from cellase.calculators.lammps_runtime import LammpsError
from cellase.errors import ParameterError, TopologyError
from cellase.optimize import Newton
from cellase.relaxation import prepare

pytestmark = pytest.mark.skipif(lm.default_mpiexec() is None, reason="no mpiexec")


@pytest.fixture(scope="module")
def prepared():
    return prepare(cellase.build.endothelial_cell(seed=1), 0.1)


@pytest.fixture(scope="module")
def runs(prepared):
    return {r: lm.minimize_mpi(prepared, ranks=r, fmax=1e-3, timeout=300) for r in (1, 2)}


def test_one_rank_is_the_in_process_minimiser(prepared, runs):
    res = runs[1]
    w = prepared.copy()
    w.calc = LammpsCalculator(activated=True)
    ref = w.calc.minimize(w, fmax=1e-3)
    # same data, same commands, one rank: the same run bit for bit
    assert (res.n_iter, res.n_evaluations) == (ref.n_iter, ref.n_evaluations)
    np.testing.assert_array_equal(res.atoms.positions, w.positions)
    assert res.energy == w.calc.results["energy"]
    assert res.residual == ref.residual and res.stop_reason == ref.stop_reason
    assert res.world_size == 1 and res.rank_stats[0]["nghost"] == 0


def test_two_ranks_share_the_domain_and_reach_the_same_minimum(prepared, runs):
    one, two = runs[1], runs[2]
    assert two.world_size == 2 and len(two.rank_stats) == 2
    n = len(prepared)
    assert sum(s["nlocal"] for s in two.rank_stats) == n
    assert all(0 < s["nlocal"] < n and s["nghost"] > 0 for s in two.rank_stats)
    for res in (one, two):
        assert res.converged and res.residual < 1e-3 and res.stop_reason == "force tolerance"
        assert res.fnorm == pytest.approx(res.residual, rel=1e-6)
        assert res.peak_rss_mb > 0 and res.setup_time > 0
    assert two.energy == pytest.approx(one.energy, rel=1e-7)
    assert np.abs(two.atoms.positions - one.atoms.positions).max() < 0.2
    assert np.abs(two.fa_forces - one.fa_forces).max() < 0.05
    np.testing.assert_array_equal(two.fa_indices, np.flatnonzero(prepared.arrays["fa"]))
    # held nodes did not move; the input was not touched
    np.testing.assert_array_equal(
        two.atoms.positions[two.fa_indices], prepared.positions[two.fa_indices]
    )
    assert prepared.calc is None


@pytest.mark.parametrize("ranks", [1, 2])
def test_fa_forces_are_the_numpy_forces_at_the_final_positions(runs, ranks):
    res = runs[ranks]
    a = res.atoms.copy()
    a.calc = NetworkCalculator(activated=True)
    f = a.get_forces(apply_constraint=False)[:, :2]
    scale = np.abs(f).max()
    np.testing.assert_allclose(res.fa_forces, f[res.fa_indices], rtol=0, atol=1e-12 * scale)
    free = np.ones(len(a), bool)
    free[res.fa_indices] = False
    assert res.residual == pytest.approx(np.linalg.norm(f[free]), rel=1e-9, abs=1e-12)
    assert res.energy == pytest.approx(a.get_potential_energy(), rel=1e-12)
    assert np.linalg.norm(res.fa_forces.sum(axis=0)) < 1e-3  # balanced


def test_same_minimum_exactly_on_a_rigid_network():
    atoms = delaunay_network(seed=3, n=120, size=40.0, activation=0.85, hold_every=6)
    ref = atoms.copy()
    ref.calc = NetworkCalculator()
    assert Newton(ref, norm="l2").run(fmax=1e-11, steps=100)
    for ranks in (1, 2):
        res = lm.minimize_mpi(atoms, ranks=ranks, fmax=1e-10, timeout=120)
        assert res.world_size == ranks and res.residual < 1e-10
        np.testing.assert_allclose(res.atoms.positions, ref.positions, rtol=0, atol=1e-6)
        assert res.energy == pytest.approx(ref.get_potential_energy(), rel=1e-10)


def test_bad_input_is_rejected(prepared):
    cell = cellase.build.endothelial_cell(seed=1)  # not prepared: nothing held
    with pytest.raises(TopologyError, match="no atom is held"):
        lm.minimize_mpi(cell, ranks=1)
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ParameterError, match="ranks"):
            lm.minimize_mpi(prepared, ranks=bad)
    for kw in ({"fmax": 0}, {"fmax": float("nan")}, {"steps": 0}, {"ghost_cutoff": -1.0}):
        with pytest.raises(ParameterError, match=next(iter(kw))):
            lm.minimize_mpi(prepared, **kw)
    with pytest.raises(ParameterError, match="style"):
        lm.minimize_mpi(prepared, style="sd")
    partial = prepared.copy()
    partial.set_constraint([FixAtoms(indices=[0]), FixCartesian(1, mask=(True, False, False))])
    with pytest.raises(ParameterError, match="FixCartesian"):
        lm.minimize_mpi(partial)


def test_missing_mpiexec_is_a_clear_error(prepared, tmp_path, monkeypatch):
    with pytest.raises(LammpsError, match="mpiexec not found.*lammps\\[mpi\\]"):
        lm.minimize_mpi(prepared, mpiexec=tmp_path / "no-mpiexec")
    monkeypatch.setenv("CELLASE_MPIEXEC", str(tmp_path / "nothing-here"))
    assert lm.default_mpiexec() is None
    with pytest.raises(LammpsError, match="mpiexec not found"):
        lm.minimize_mpi(prepared)


def test_error_on_one_rank_surfaces(prepared, tmp_path):
    """error->one (a bond partner beyond the ghost cut-off) on the ranks: LammpsError."""
    with pytest.raises(LammpsError, match="Bond atoms .* missing") as info:
        lm.minimize_mpi(prepared, ranks=2, ghost_cutoff=1.0, timeout=60, workdir=tmp_path)
    assert info.value.fatal
    assert "ERROR" in info.value.lammps_message
    assert list(tmp_path.glob("error-rank*.json"))


def test_error_on_all_ranks_surfaces(prepared, tmp_path):
    """error->all (a bad command every rank runs): LammpsError with LAMMPS' message."""
    res = lm.minimize_mpi(prepared, ranks=1, fmax=1.0, workdir=tmp_path)
    assert res.workdir == str(tmp_path) and (tmp_path / "system.data").is_file()
    job_path = tmp_path / "job.json"
    job = json.loads(job_path.read_text())
    job["min_style"] = "no_such_style"
    job_path.write_text(json.dumps(job))
    with pytest.raises(LammpsError, match="min.style") as info:
        lm._launch(job, job_path, 2, lm.default_mpiexec(), (), 60)
    assert not info.value.fatal
    assert "reported by ranks [0, 1]" in str(info.value)


def test_launcher_of_another_mpi_is_detected(prepared, tmp_path):
    """Two independent one-rank runs (what a foreign mpiexec gives) are refused."""
    fake = tmp_path / "mpiexec"
    fake.write_text('#!/bin/sh\nshift 2\n"$@" &\n"$@"\nwait\n')
    fake.chmod(fake.stat().st_mode | stat.S_IEXEC)
    with pytest.raises(LammpsError, match="world of 1 rank"):
        lm.minimize_mpi(prepared, ranks=2, fmax=1.0, mpiexec=fake, timeout=60)


def test_timeout_ends_the_ranks(prepared, tmp_path):
    with pytest.raises(LammpsError, match="timeout"):
        lm.minimize_mpi(prepared, ranks=2, fmax=1e-12, timeout=1.0, workdir=tmp_path)
    # nothing of ours is left running on this job file
    job = str(tmp_path / "job.json")
    for proc in Path("/proc").iterdir():
        try:
            cmd = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        assert job.encode() not in cmd, f"process {proc.name} still runs the job"


def test_entry_point_usage():
    assert lm.main([]) == 64
    assert os.path.basename(str(lm.default_mpiexec())) == "mpiexec"


@pytest.mark.slow
def test_small_monolayer_one_and_two_ranks():
    ml = cellase.build.monolayer(n_cells=4, area=4 * 4926.0, seed=0)
    w = prepare(ml, 0.1)
    one = lm.minimize_mpi(w, ranks=1, fmax=1e-3, timeout=900)
    two = lm.minimize_mpi(w, ranks=2, fmax=1e-3, timeout=900)
    assert one.converged and two.converged and two.world_size == 2
    assert two.energy == pytest.approx(one.energy, rel=1e-7)
    assert np.abs(two.atoms.positions - one.atoms.positions).max() < 1.0
    a = two.atoms.copy()
    a.calc = NetworkCalculator(activated=True)
    f = a.get_forces(apply_constraint=False)[two.fa_indices, :2]
    np.testing.assert_allclose(two.fa_forces, f, rtol=0, atol=1e-12 * np.abs(f).max())
