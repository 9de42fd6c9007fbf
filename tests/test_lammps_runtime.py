"""LAMMPS runtime layer: loading the wheel, errors, the bilinear/cellase bond plugin."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from cellase import law
from cellase.calculators import lammps_runtime as rt
from cellase.calculators import libcache
from cellase.errors import CellaseError

rt.load_lammps()  # LAMMPS is a dependency: a broken installation must fail, not skip

HAVE_CXX = bool(os.environ.get("CXX") or shutil.which("c++") or shutil.which("g++"))
needs_plugin = pytest.mark.skipif(not HAVE_CXX, reason="no C++ compiler to build the plugin")


def _clean_env() -> dict[str, str]:
    return {"PATH": os.environ.get("PATH", "/usr/bin:/bin"), "HOME": os.environ["HOME"]}


@pytest.fixture(scope="module")
def plugin_ok(tmp_path_factory):
    if not HAVE_CXX:
        pytest.skip("no C++ compiler: the plugin cannot be built (the table fallback is tested)")
    with pytest.MonkeyPatch.context() as mp:  # never the user's real cache
        mp.setenv("CELLASE_CACHE", str(tmp_path_factory.mktemp("plugin-cache")))
        mp.delenv("CELLASE_NO_PLUGIN", raising=False)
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
    # the library's own digest is stored beside it, in sha256sum format
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    assert (path.parent / (path.name + ".sha256")).read_text() == f"{digest}  {path.name}\n"
    assert st["verified"] and st["library_sha256"] == digest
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
    name = Path(results[0]["path"]).name
    assert sorted(p.name for p in (tmp_path / "lammps").iterdir()) == [name, name + ".sha256"]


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


# --------------------------------------------------------------------------- a damaged cache


def _forget(monkeypatch, cache):
    """Point the plugin cache at *cache* and forget what this process remembered."""
    monkeypatch.setenv("CELLASE_CACHE", str(cache))
    monkeypatch.delenv("CELLASE_NO_PLUGIN", raising=False)
    monkeypatch.setattr(rt, "_plugin", {})
    monkeypatch.setattr(rt, "_last_key", [])
    monkeypatch.setattr(libcache, "_warned", set())


def _sub_env(cache, **extra) -> dict[str, str]:
    """Environment of a child process that runs this checkout of cellase on *cache*."""
    root = str(Path(rt.__file__).resolve().parents[2])
    cxx = {"CXX": os.environ["CXX"]} if os.environ.get("CXX") else {}
    return {**_clean_env(), **cxx, "PYTHONPATH": root, "CELLASE_CACHE": str(cache), **extra}


def _child_json(code: str, env: dict[str, str]):
    """Run *code* in a child Python; it must exit 0; return the JSON of its last line."""
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=180
    )
    assert out.returncode == 0, (out.returncode, out.stderr[-2000:])
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def good_library(tmp_path_factory):
    """(file name, bytes) of a correctly built plugin, built once into a throwaway cache."""
    if not HAVE_CXX:
        pytest.skip("no C++ compiler to build the plugin")
    with pytest.MonkeyPatch.context() as mp:
        _forget(mp, tmp_path_factory.mktemp("good-cache"))
        path = rt.plugin_library()
        assert path is not None, rt.plugin_status()
        return path.name, path.read_bytes()


def _damage(library: Path, good: bytes, how: str) -> None:
    """Put a damaged plugin (and digest) at the cache path *library*."""
    library.parent.mkdir(parents=True, exist_ok=True)
    digest = library.with_name(library.name + ".sha256")
    good_digest = f"{hashlib.sha256(good).hexdigest()}  {library.name}\n"
    rng = np.random.default_rng(7)
    data, text = good, good_digest
    if how == "truncated":  # cut after its digest was written (an interrupted copy, a full disk)
        data = good[: len(good) // 2]
    elif how == "truncated-own-digest":  # the digest even matches: the headers catch it
        data = good[: len(good) // 2]
        text = f"{hashlib.sha256(data).hexdigest()}  {library.name}\n"
    elif how == "random":
        data = rng.bytes(len(good))
    elif how == "random-own-digest":
        data = rng.bytes(len(good))
        text = f"{hashlib.sha256(data).hexdigest()}  {library.name}\n"
    elif how == "elf-header-random-body":
        data = good[:64] + rng.bytes(len(good) - 64)
    elif how == "empty":
        data = b""
    elif how == "wrong-digest":
        text = f"{'0' * 64}  {library.name}\n"
    elif how == "garbled-digest":
        text = "not a digest\n"
    elif how != "missing-digest":
        raise ValueError(how)
    library.write_bytes(data)
    if how == "missing-digest":
        digest.unlink(missing_ok=True)
    else:
        digest.write_text(text)


DAMAGE = [
    "truncated",
    "truncated-own-digest",
    "random",
    "random-own-digest",
    "elf-header-random-body",
    "empty",
    "wrong-digest",
    "garbled-digest",
    "missing-digest",
]


@needs_plugin
@pytest.mark.parametrize("how", DAMAGE)
def test_damaged_cached_plugin_is_rebuilt(good_library, tmp_path, monkeypatch, how):
    _forget(monkeypatch, tmp_path)
    name, good = good_library
    library = tmp_path / "lammps" / name
    _damage(library, good, how)
    assert rt.plugin_library(build=False) is None  # `cellase info --no-build`: not used
    st = rt.plugin_status()
    assert st["state"] == "invalid" and "failed verification" in st["reason"], st
    path = rt.plugin_library()
    st = rt.plugin_status()
    assert path == library, st
    assert st["state"] == "rebuilt" and st["verified"], st
    assert "failed verification" in st["rejected"] and "rebuilt" in st["summary"]
    assert library.read_bytes() == good  # the compiler is deterministic
    assert libcache.verify(library) == (None, hashlib.sha256(good).hexdigest())
    assert not [p for p in library.parent.iterdir() if p.name.endswith(".tmp")]
    _forget(monkeypatch, tmp_path)  # a new process finds the healed cache
    assert rt.plugin_library() == library and rt.plugin_status()["state"] == "cached"


def test_verify_reasons(tmp_path):
    lib = tmp_path / "x.so"
    assert libcache.verify(lib) == ("missing", None)
    lib.write_bytes(b"")
    assert "digest file x.so.sha256 is missing" in libcache.verify(lib)[0]
    (tmp_path / "x.so.sha256").write_text("0" * 64)
    assert libcache.verify(lib)[0] == "it is empty"
    lib.write_bytes(b"\x7fELF" + bytes(60))
    assert "ELF header" in libcache.verify(lib)[0]
    lib.write_bytes(b"hello")
    assert "not a shared library" in libcache.verify(lib)[0]
    assert "not a regular file" in libcache.verify(tmp_path)[0]


@needs_plugin
@pytest.mark.parametrize("how", ["truncated", "random", "missing-digest"])
def test_damaged_plugin_never_reaches_lammps(good_library, tmp_path, how):
    """dlopen of a truncated plugin is SIGBUS (exit 135): a child proves it never happens."""
    name, good = good_library
    _damage(tmp_path / "lammps" / name, good, how)
    code = (
        "import json, cellase.calculators.lammps_runtime as r\n"
        "ok = r.load_plugin(r.new_lammps())\n"
        "print(json.dumps({'ok': ok, 'state': r.plugin_status()['state']}))\n"
    )
    assert _child_json(code, _sub_env(tmp_path)) == {"ok": True, "state": "rebuilt"}


@needs_plugin
def test_plugin_damaged_after_lookup_is_checked_again_before_loading(tmp_path):
    code = (
        "import json, cellase.calculators.lammps_runtime as r\n"
        "p = r.plugin_library(); data = p.read_bytes()\n"
        "p.write_bytes(data[: len(data) // 2])\n"  # damaged between lookup and load
        "ok = r.load_plugin(r.new_lammps())\n"
        "print(json.dumps({'ok': ok, 'state': r.plugin_status()['state'],\n"
        "                  'same': p.read_bytes() == data}))\n"
    )
    res = _child_json(code, _sub_env(tmp_path))
    assert res == {"ok": True, "state": "rebuilt", "same": True}


@needs_plugin
def test_remembered_plugin_is_checked_again(good_library, tmp_path, monkeypatch):
    """A path remembered by this process is verified on every call (minimize_mpi's ranks
    dlopen what plugin_library returns)."""
    _forget(monkeypatch, tmp_path)
    path = rt.plugin_library()
    assert rt.plugin_status()["state"] == "built"
    _damage(path, good_library[1], "truncated")
    assert rt.plugin_library() == path
    assert rt.plugin_status()["state"] == "rebuilt"
    assert path.read_bytes() == good_library[1]


def _fake_compiler(tmp_path: Path, output: bytes) -> Path:
    """A "C++ compiler" that writes *output* to its -o file (a broken toolchain)."""
    blob = tmp_path / "output.bin"
    blob.write_bytes(output)
    script = tmp_path / "fake-c++"
    script.write_text(
        "#!/bin/sh\nout=\nwhile [ $# -gt 0 ]; do\n"
        '  if [ "$1" = "-o" ]; then out="$2"; fi; shift\ndone\n'
        f'[ -n "$out" ] && cat "{blob}" > "$out"\nexit 0\n'
    )
    script.chmod(0o755)
    return script


@needs_plugin
def test_incomplete_build_output_is_never_used(good_library, tmp_path, monkeypatch):
    _forget(monkeypatch, tmp_path / "cache")
    fake = _fake_compiler(tmp_path, good_library[1][:10000])
    assert rt.plugin_library(compiler=fake) is None
    st = rt.plugin_status()
    assert st["state"] == "failed" and "not a complete shared library" in st["reason"], st
    assert "table" in st["summary"]
    assert not [p for p in (tmp_path / "cache" / "lammps").iterdir()]
    # and a process whose compiler does this falls back, alive (no SIGBUS)
    code = (
        "import json, cellase.calculators.lammps_runtime as r\n"
        "ok = r.load_plugin(r.new_lammps())\n"
        "print(json.dumps({'ok': ok, 'state': r.plugin_status()['state']}))\n"
    )
    assert _child_json(code, _sub_env(tmp_path / "cache2", CXX=str(fake))) == {
        "ok": False,
        "state": "failed",
    }


def _make_unwritable(how: str, cache: Path, monkeypatch) -> None:
    """A cache LAMMPS' plugin cannot be written to (root ignores chmod, so no chmod)."""
    if how == "file-as-cache":
        cache.write_text("not a directory")
    elif how == "file-as-lammps-dir":
        cache.mkdir()
        (cache / "lammps").write_text("not a directory")
    elif how in ("read-only", "read-only-late"):
        # a read-only file system: creating files (mkstemp) or renaming into it fails
        (cache / "lammps").mkdir(parents=True)

        def inside(p) -> bool:
            p = Path(p).resolve()
            return p == cache.resolve() or cache.resolve() in p.parents

        if how == "read-only":
            real = tempfile.mkstemp

            def mkstemp(*a, **kw):
                if inside(kw.get("dir") or (a[2] if len(a) > 2 else tempfile.gettempdir())):
                    raise PermissionError(errno.EROFS, "Read-only file system", kw.get("dir"))
                return real(*a, **kw)

            monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
        else:  # the compile works, the rename onto the final name is refused
            real = os.replace

            def replace(src, dst, **kw):
                if inside(dst):
                    raise PermissionError(errno.EACCES, "Permission denied", str(dst))
                return real(src, dst, **kw)

            monkeypatch.setattr(os, "replace", replace)
    else:
        raise ValueError(how)


def _unwritable_cache(how: str, tmp_path: Path, monkeypatch) -> Path:
    """A fresh plugin cache below *tmp_path*, made unwritable (:func:`_make_unwritable`)."""
    cache = tmp_path / "cache"
    _forget(monkeypatch, cache)
    _make_unwritable(how, cache, monkeypatch)
    return cache


UNWRITABLE = ["file-as-cache", "file-as-lammps-dir", "read-only", "read-only-late"]


@needs_plugin
@pytest.mark.parametrize("how", UNWRITABLE)
def test_unwritable_cache_builds_in_a_temporary_directory(tmp_path, monkeypatch, how):
    cache = _unwritable_cache(how, tmp_path, monkeypatch)
    with pytest.warns(RuntimeWarning) as record:
        path = rt.plugin_library()
    st = rt.plugin_status()
    assert path is not None, st
    assert len(record) == 1
    msg = str(record[0].message)
    assert str(cache / "lammps") in msg and "temporary directory" in msg
    why = {"read-only": "Read-only file system", "read-only-late": "Permission denied"}
    assert why.get(how, "is a file, not a directory") in msg
    assert st["state"] == "temporary" and st["verified"], st
    assert cache not in path.parents and path.parent.name.startswith("cellase-lib-")
    assert libcache.verify(path)[0] is None
    assert "built in a temporary directory" in st["summary"] and str(cache) in st["summary"]
    if how.startswith("read-only"):
        assert not list((cache / "lammps").iterdir())  # nothing half-written left behind
    # remembered: no second build, no second warning
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert rt.plugin_library() == path


@needs_plugin
def test_read_only_cache_with_a_damaged_plugin(good_library, tmp_path, monkeypatch):
    cache = _unwritable_cache("read-only", tmp_path, monkeypatch)
    name, good = good_library
    _damage(cache / "lammps" / name, good, "truncated")
    with pytest.warns(RuntimeWarning, match="cannot be written"):
        path = rt.plugin_library()
    st = rt.plugin_status()
    assert st["state"] == "temporary" and path.read_bytes() == good, st
    assert "failed verification" in st["rejected"] and "failed verification" in st["summary"]


@needs_plugin
def test_read_only_cache_with_a_valid_plugin_is_just_used(good_library, tmp_path, monkeypatch):
    cache = _unwritable_cache("read-only", tmp_path, monkeypatch)
    name, good = good_library
    (cache / "lammps" / name).write_bytes(good)
    digest = f"{hashlib.sha256(good).hexdigest()}  {name}\n"
    (cache / "lammps" / f"{name}.sha256").write_text(digest)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert rt.plugin_library() == cache / "lammps" / name
    assert rt.plugin_status()["state"] == "cached"


def test_unwritable_cache_without_a_working_compiler(tmp_path, monkeypatch):
    _unwritable_cache("file-as-cache", tmp_path, monkeypatch)
    false = shutil.which("false")
    if false:  # the cache is tried, then the temporary directory; then the table
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            assert rt.plugin_library(compiler=false) is None
        st = rt.plugin_status()
        assert st["state"] == "failed" and "compiler exited" in st["reason"], st
        assert "is a file, not a directory" in st["cache_problem"]
    assert rt.plugin_library(compiler=tmp_path / "no-such-c++") is None
    st = rt.plugin_status()
    assert st["state"] == "failed" and "not found" in st["reason"]
    assert "fall back to bond_style table" in st["summary"]


def _info(capsys, *args) -> str:
    from cellase import cli

    code = cli.main(["info", *args])
    out = capsys.readouterr().out
    assert code == 0, out
    return next(line for line in out.splitlines() if "bilinear/cellase plugin:" in line)


@needs_plugin
@pytest.mark.parametrize(
    "broken, expect",
    [
        ("truncated", "rebuilt ("),
        ("random", "rebuilt ("),
        ("missing-digest", "rebuilt ("),
        ("wrong-digest", "rebuilt ("),
        ("file-as-cache", "built in a temporary directory"),
        ("file-as-lammps-dir", "built in a temporary directory"),
        ("read-only", "built in a temporary directory"),
        ("no-compiler", "bond_style table"),
    ],
)
def test_cellase_info_on_a_broken_cache(
    good_library, tmp_path, monkeypatch, capsys, broken, expect
):
    cache = tmp_path / "cache"
    _forget(monkeypatch, cache)
    name, good = good_library
    if broken in DAMAGE:
        _damage(cache / "lammps" / name, good, broken)
        line = _info(capsys, "--no-build")
        assert "invalid - the cached library" in line and "failed verification" in line
    elif broken == "no-compiler":
        _make_unwritable("file-as-cache", cache, monkeypatch)
        monkeypatch.setenv("CXX", str(tmp_path / "no-such-c++"))
    else:
        _make_unwritable(broken, cache, monkeypatch)
        line = _info(capsys, "--no-build")
        if broken != "read-only":  # (a monkeypatched read-only cache looks fine unwritten)
            assert "not-built" in line and "a temporary dir is used" in line
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the one warning (tested above)
        line = _info(capsys)
    assert expect in line, line
    if expect.startswith("rebuilt"):
        assert "failed verification" in line and str(cache) in line
    if expect.startswith("built in"):
        assert str(cache) in line and "cannot be written" in line
    if broken == "no-compiler":
        assert "not available (failed:" in line and "not found" in line
    _forget(monkeypatch, cache)
    if broken in DAMAGE:  # healed: the next look finds it cached and verified
        assert "cached and verified" in _info(capsys, "--no-build")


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
