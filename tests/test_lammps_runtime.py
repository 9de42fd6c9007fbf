"""LAMMPS runtime layer: loading the wheel, errors, the bilinear/cellase bond plugin."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from cellase import law
from cellase.calculators import lammps_runtime as rt
from cellase.errors import CellaseError

rt.load_lammps()  # LAMMPS is a dependency: a broken installation must fail, not skip

HAVE_CXX = bool(os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++"))
needs_plugin = pytest.mark.skipif(not HAVE_CXX, reason="no C++ compiler to build the plugin")


def _clean_env() -> dict[str, str]:
    return {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": os.environ["HOME"]}


@pytest.fixture(scope="module")
def plugin_ok():
    if not HAVE_CXX:
        pytest.skip("no C++ compiler: the plugin cannot be built (the table fallback is tested)")
    lmp = rt.new_lammps()
    ok = rt.load_plugin(lmp)
    lmp.close()
    assert ok, rt.plugin_status()
    return True


def _random_network(seed=0, n=80, n_long=6):
    """Random 2D network: one bond type per bond, tension and compression, long bonds."""
    rng = np.random.default_rng(seed)
    x = np.zeros((n, 3))
    x[:, :2] = rng.uniform(0.0, 120.0, (n, 2))
    m = 3 * n
    i = rng.integers(0, n, m)
    j = (i + rng.integers(1, n, m)) % n
    # a few bonds about 100 long: pairs at opposite corners
    far = np.argsort(x[:, 0] + x[:, 1])
    i[:n_long], j[:n_long] = far[:n_long], far[-n_long:][::-1]
    r = np.linalg.norm(x[j] - x[i], axis=1)
    r_a = r * rng.uniform(0.6, 1.4, m)  # both signs of strain
    k_t = rng.uniform(1.0, 1000.0, m)
    k_c = k_t * rng.uniform(0.05, 0.5, m)
    return x, i, j, r_a, k_t, k_c


def _build(lmp, x, i, j, r_a, k_t, k_c, convention, boundary="f f p", pad=1.0):
    n, m = len(x), len(i)
    deg = int(np.bincount(np.r_[i, j], minlength=n).max())
    lo = x[:, :2].min(axis=0) - pad  # "f": atoms leaving this box are lost
    hi = x[:, :2].max(axis=0) + pad
    lmp.commands_string(
        f"""
        units lj
        dimension 2
        boundary {boundary}
        atom_style bond
        atom_modify map array sort 0 0
        region box block {lo[0]} {hi[0]} {lo[1]} {hi[1]} -0.5 0.5
        create_box 1 box bond/types {m} extra/bond/per/atom {deg}
        mass 1 1.0
        bond_style bilinear/cellase {convention}
        """
    )
    lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, x.ravel().tolist())
    lmp.commands_list(
        [
            f"bond_coeff {b + 1} {a!r} {t!r} {c!r}"
            for b, (a, t, c) in enumerate(
                zip(r_a.tolist(), k_t.tolist(), k_c.tolist(), strict=True)
            )
        ]
    )
    lmp.commands_list(
        [
            f"create_bonds single/bond {b + 1} {p + 1} {q + 1} special no"
            for b, (p, q) in enumerate(zip(i.tolist(), j.tolist(), strict=True))
        ]
    )
    r_max = float(np.linalg.norm(x[j] - x[i], axis=1).max())
    lmp.commands_string(
        f"""
        comm_modify cutoff {max(r_max, 1.5 * float(r_a.max())) + 1.0}
        thermo_modify norm no
        fix 2d all enforce2d
        run 0
        """
    )


def _reference(x, i, j, r_a, k_t, k_c, convention):
    d = x[j, :2] - x[i, :2]
    e = law.energy(d, r_a, k_t, k_c, convention)
    fb = law.forces(d, r_a, k_t, k_c, convention)
    f = np.zeros((len(x), 2))
    np.add.at(f, j, fb)
    np.add.at(f, i, -fb)
    return e, f


# --------------------------------------------------------------------------- loading


def test_load_lammps_in_clean_environment():
    code = (
        "import json, cellase.calculators.lammps_runtime as r\n"
        "m = r.load_lammps(); assert r.load_lammps() is m\n"
        "l = r.new_lammps(); l.command('units lj')\n"
        "print(json.dumps({'version': l.version(), 'mpi': r._loaded.get('mpi_library')}))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=_clean_env(), capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    info = json.loads(out.stdout.strip().splitlines()[-1])
    assert info["version"] >= 20210000
    assert info["mpi"] is None or "libmpi" in info["mpi"]


def test_unloadable_lammps_reports_what_to_install():
    code = (
        "import cellase.calculators.lammps_runtime as r\n"
        "r._mpi_candidate_dirs = lambda: []\n"
        "try:\n    r.load_lammps()\n"
        "except r.LammpsError as e:\n    print('ERR', e)\n"
        "else:\n    print('LOADED')\n"  # the system loader found an MPI library
    )
    out = subprocess.run(
        [sys.executable, "-c", code], env=_clean_env(), capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    if not out.stdout.startswith("LOADED"):
        assert out.stdout.startswith("ERR") and "libmpi" in out.stdout
        assert 'pip install "lammps[mpi]"' in out.stdout


def test_lammps_error_is_exception_and_instance_survives():
    lmp = rt.new_lammps()
    with pytest.raises(rt.LammpsError, match="Unknown command: no_such_command") as err:
        lmp.command("no_such_command 1 2")
    assert isinstance(err.value, CellaseError) and isinstance(err.value, Exception)
    assert not err.value.fatal
    assert "Last input line" in err.value.lammps_message
    with pytest.raises(rt.LammpsError, match="Bond_style command when no bonds allowed"):
        lmp.commands_string("units lj\nbond_style harmonic")
    # still usable
    lmp.commands_string(
        "units lj\nregion b block 0 1 0 1 0 1\ncreate_box 1 b\nmass 1 1\n"
        "create_atoms 1 single 0.5 0.5 0.5\nrun 0"
    )
    assert lmp.get_natoms() == 1
    lmp.close()


def test_new_lammps_cmdargs():
    assert rt.DEFAULT_CMDARGS == ("-log", "none", "-screen", "none", "-nocite")
    lmp = rt.new_lammps(cmdargs=["-var", "answer", "42"])
    assert lmp.extract_variable("answer") == "42"
    lmp.close()


def test_lammps_info():
    info = rt.lammps_info()
    assert info["available"]
    assert isinstance(info["version"], int) and info["version"] >= 20210000
    assert info["version_string"]
    assert info["has_plugin_package"] and info["has_molecule_package"]
    assert "MOLECULE" in info["packages"]
    assert info["has_exceptions"]
    assert set(info["plugin"]) >= {"state", "path", "reason", "build_seconds"}


# --------------------------------------------------------------------------- plugin build


@needs_plugin
def test_plugin_builds_then_is_reused(tmp_path, monkeypatch):
    monkeypatch.setenv("CELLASE_CACHE", str(tmp_path))
    monkeypatch.delenv("CELLASE_NO_PLUGIN", raising=False)
    # `cellase info --no-build`: an empty cache is reported, nothing is compiled
    assert rt.plugin_library(build=False) is None
    assert rt.plugin_status()["state"] == "not-built"
    assert not list(tmp_path.rglob("*.so"))
    path = rt.plugin_library()
    st = rt.plugin_status()
    assert path is not None, st
    assert path.is_file() and tmp_path in path.parents
    assert st["state"] == "built" and st["build_seconds"] > 0
    assert str(rt._facts()["version"]) in path.name
    assert not [p for p in path.parent.iterdir() if p.name.endswith(".tmp")]
    t0 = time.perf_counter()
    assert rt.plugin_library() == path
    assert time.perf_counter() - t0 < 0.1
    assert rt.plugin_library(build=False) == path
    # a new process finds the cached file
    cxx = {"CXX": os.environ["CXX"]} if os.environ.get("CXX") else {}
    code = (
        "import json, cellase.calculators.lammps_runtime as r\n"
        "p = r.plugin_library(); l = r.new_lammps(); ok = r.load_plugin(l)\n"
        "print(json.dumps({'path': str(p), 'state': r.plugin_status()['state'], 'ok': ok}))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        env={**_clean_env(), **cxx, "CELLASE_CACHE": str(tmp_path)},
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res == {"path": str(path), "state": "cached", "ok": True}


@needs_plugin
def test_concurrent_builds(tmp_path):
    code = (
        "import json, cellase.calculators.lammps_runtime as r\n"
        "p = r.plugin_library(); ok = r.load_plugin(r.new_lammps())\n"
        "print(json.dumps({'path': str(p), 'ok': ok}))\n"
    )
    cxx = {"CXX": os.environ["CXX"]} if os.environ.get("CXX") else {}
    env = {**_clean_env(), **cxx, "CELLASE_CACHE": str(tmp_path)}
    procs = [
        subprocess.Popen([sys.executable, "-c", code], env=env, stdout=subprocess.PIPE, text=True)
        for _ in range(3)
    ]
    results = [json.loads(p.communicate(timeout=180)[0].strip().splitlines()[-1]) for p in procs]
    assert all(p.returncode == 0 for p in procs)
    assert all(r["ok"] for r in results)
    assert len({r["path"] for r in results}) == 1
    assert [p.name for p in (tmp_path / "lammps").iterdir()] == [Path(results[0]["path"]).name]


def test_no_plugin_env(monkeypatch):
    monkeypatch.setenv("CELLASE_NO_PLUGIN", "1")
    assert rt.plugin_library() is None
    lmp = rt.new_lammps()
    assert rt.load_plugin(lmp) is False  # even if an earlier test loaded the style
    lmp.close()
    st = rt.plugin_status()
    assert st["state"] == "disabled" and st["path"] is None
    assert "CELLASE_NO_PLUGIN" in st["reason"]


def test_missing_or_broken_compiler(tmp_path, monkeypatch):
    monkeypatch.setenv("CELLASE_CACHE", str(tmp_path))
    monkeypatch.delenv("CELLASE_NO_PLUGIN", raising=False)
    assert rt.plugin_library(compiler=tmp_path / "no-such-c++") is None
    st = rt.plugin_status()
    assert st["state"] == "failed" and "not found" in st["reason"]
    false = shutil.which("false")
    if false:
        assert rt.plugin_library(compiler=false) is None
        st = rt.plugin_status()
        assert st["state"] == "failed" and "compiler exited" in st["reason"]
        assert not list((tmp_path / "lammps").glob("*"))


# --------------------------------------------------------------------------- physics


@needs_plugin
@pytest.mark.parametrize("boundary", ["f f p", "s s p"])
@pytest.mark.parametrize("convention", law.CONVENTIONS)
def test_plugin_matches_law(plugin_ok, convention, boundary):
    x, i, j, r_a, k_t, k_c = _random_network(seed=1)
    r = np.linalg.norm(x[j] - x[i], axis=1)
    assert (r > r_a).sum() > 10 and (r < r_a).sum() > 10  # tension and compression
    assert r.max() > 100.0
    lmp = rt.new_lammps()
    assert rt.load_plugin(lmp)
    _build(lmp, x, i, j, r_a, k_t, k_c, convention, boundary=boundary, pad=10.0)
    assert lmp.extract_global("nbonds") == len(i)
    assert lmp.extract_global("nghost") == 0  # 2D, serial, no periodic x/y: no ghosts
    e_ref, f_ref = _reference(x, i, j, r_a, k_t, k_c, convention)

    e_thermo = lmp.get_thermo("pe")
    e_compute = lmp.extract_compute("thermo_pe", 0, 0)
    assert e_thermo == pytest.approx(e_ref.sum(), rel=1e-12)
    assert e_compute == pytest.approx(e_ref.sum(), rel=1e-12)

    n = len(x)
    ids = lmp.numpy.extract_atom("id")[:n]
    f = np.zeros((n, 3))
    f[ids - 1] = lmp.numpy.extract_atom("f")[:n]
    np.testing.assert_allclose(f[:, :2], f_ref, rtol=1e-12, atol=1e-12 * np.abs(f_ref).max())
    assert np.all(f[:, 2] == 0.0)

    # Bond::single() through compute bond/local: energy and force (= fbond·r = −T)
    lmp.commands_string(
        "compute bl all bond/local engpot force\ncompute bt all property/local btype\nrun 0"
    )
    bl = lmp.numpy.extract_compute("bl", 2, 2)
    order = lmp.numpy.extract_compute("bt", 2, 1).astype(int) - 1  # bond type b+1 = bond b
    assert sorted(order) == list(range(len(i)))
    t_ref, _ = law.tension(r, r_a, k_t, k_c, convention)
    np.testing.assert_allclose(bl[:, 0], e_ref[order], rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(bl[:, 1], -t_ref[order], rtol=1e-12, atol=1e-300)

    # moving the atoms (numpy view write) and re-evaluating stays exact
    rng = np.random.default_rng(5)
    x2 = x.copy()
    x2[:, :2] += rng.normal(0.0, 1.0, (n, 2))
    xv = lmp.numpy.extract_atom("x")
    xv[:n] = x2[ids - 1]
    lmp.command("run 1 pre no post no")
    e2, f2_ref = _reference(x2, i, j, r_a, k_t, k_c, convention)
    f2 = np.zeros((n, 3))
    f2[ids - 1] = lmp.numpy.extract_atom("f")[:n]
    assert lmp.extract_compute("thermo_pe", 0, 0) == pytest.approx(e2.sum(), rel=1e-12)
    np.testing.assert_allclose(f2[:, :2], f2_ref, rtol=1e-12, atol=1e-12 * np.abs(f2_ref).max())
    lmp.close()


@needs_plugin
def test_bad_coefficients_and_style_args(plugin_ok):
    lmp = rt.new_lammps()
    lmp.commands_string(
        "units lj\ndimension 2\nboundary f f p\natom_style bond\n"
        "region b block 0 10 0 10 -0.5 0.5\ncreate_box 1 b bond/types 2 extra/bond/per/atom 2\n"
        "mass 1 1\nbond_style bilinear/cellase"
    )
    for bad, msg in [
        ("bond_coeff 1 0 1 1", "r_a = 0 must be positive"),
        ("bond_coeff 1 -2.5 1 1", "r_a = -2.5 must be positive"),
        ("bond_coeff 1 1 -1 1", "K_t = -1 must be >= 0"),
        ("bond_coeff 1 1 1 -1", "K_c = -1 must be >= 0"),
        ("bond_coeff 1 1 1", "needs 4 arguments"),
    ]:
        with pytest.raises(rt.LammpsError, match=msg):
            lmp.command(bad)
    with pytest.raises(rt.LammpsError, match="unknown energy convention 'stretchy'"):
        lmp.command("bond_style bilinear/cellase stretchy")
    # still usable
    lmp.commands_string("bond_style bilinear/cellase printed\nbond_coeff * 1 1 1")
    lmp.close()


@needs_plugin
def test_zero_length_bond_raises(plugin_ok):
    lmp = rt.new_lammps()
    lmp.commands_string(
        "units lj\ndimension 2\nboundary f f p\natom_style bond\natom_modify map array\n"
        "region b block 0 10 0 10 -0.5 0.5\ncreate_box 1 b bond/types 1 extra/bond/per/atom 2\n"
        "mass 1 1\nbond_style bilinear/cellase\nbond_coeff 1 1.0 1.0 0.1\n"
        "create_atoms 1 single 1 1 0\ncreate_atoms 1 single 1 1 0\ncreate_atoms 1 single 3 1 0\n"
        "create_bonds single/bond 1 1 2 special no\nthermo_modify norm no"
    )
    with pytest.raises(rt.LammpsError, match="zero or non-finite length"):
        lmp.command("run 0")
    lmp.commands_string("delete_bonds all bond 1 remove\ncreate_bonds single/bond 1 1 3\nrun 0")
    assert lmp.get_thermo("pe") == pytest.approx(0.5 * 1.0 * 1.0 * 1.0)
    lmp.close()


@needs_plugin
@pytest.mark.parametrize("convention", law.CONVENTIONS)
def test_restart_and_data_round_trip(plugin_ok, tmp_path, convention):
    x, i, j, r_a, k_t, k_c = _random_network(seed=2, n=20, n_long=1)
    e_ref = law.energy(x[j, :2] - x[i, :2], r_a, k_t, k_c, convention).sum()
    lmp = rt.new_lammps()
    _build(lmp, x, i, j, r_a, k_t, k_c, convention)
    lmp.command(f"write_restart {tmp_path / 'a.restart'}")
    lmp.command(f"write_data {tmp_path / 'a.data'}")
    lmp.close()

    # restart: the convention is stored with the coefficients
    lmp = rt.new_lammps()
    lmp.commands_string(f"read_restart {tmp_path / 'a.restart'}\nthermo_modify norm no\nrun 0")
    assert lmp.get_thermo("pe") == pytest.approx(e_ref, rel=1e-12)
    lmp.close()

    # data file: Bond Coeffs written with %.17g; the convention comes from bond_style
    lmp = rt.new_lammps()
    lmp.commands_string(
        f"units lj\ndimension 2\nboundary f f p\natom_style bond\n"
        f"bond_style bilinear/cellase {convention}\nread_data {tmp_path / 'a.data'}\n"
        "thermo_modify norm no\nrun 0"
    )
    assert lmp.get_thermo("pe") == pytest.approx(e_ref, rel=1e-12)
    lmp.close()
