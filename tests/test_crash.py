"""Crash at any instant, resume without damage; Ctrl-C is clean.

A real child process runs the main job (or a study) and is killed with
SIGKILL at a chosen point of a write — inside a network group, inside a case
group, inside the study's summary — or interrupted with SIGINT like a
terminal's Ctrl-C. The rerun of the same command must give the results of an
uninterrupted run.
"""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from networks import SMALL

import cellase

TESTS = Path(__file__).resolve().parent
#: the small main job of these tests: one cell, both load cases, one marker set, in-process
JOB = dict(overrides=SMALL, cells=1, seed=4, marker_sets=1, traction=False, workers=1)
STUDY = {
    "cells": 1,
    "seed": 4,
    "area_strains": [0.0],
    "tfm": {"images": False},
    "variants": {"control": SMALL, "soft": {**SMALL, "fibres.cortex.K_t": 20.0}},
}


def _datasets(path) -> dict:
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(
            lambda n, o: (
                out.__setitem__(n, np.asarray(o[()]).tobytes())
                if isinstance(o, h5py.Dataset)
                else None
            )
        )
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    d = tmp_path_factory.mktemp("reference")
    job = cellase.tfm.run(out=d / "r.h5", figures=False, progress=False, verbose=False, **JOB)
    study = cellase.study.run(STUDY, d / "s.h5", workers=1, progress=False, verbose=False)
    return d / "r.h5", job, d / "s.h5", study


def _killed_at(tmp_path, patch: str, call: str) -> int:
    """Run ``call`` in a child that SIGKILLs itself where ``patch`` says; return its code."""
    script = tmp_path / "child.py"
    script.write_text(
        textwrap.dedent(f"""
        import os, signal, sys
        sys.path.insert(0, {str(TESTS)!r})
        import cellase, cellase.tfm, cellase.study
        from test_crash import JOB, STUDY

        def die(*args, **kwargs):
            os.kill(os.getpid(), signal.SIGKILL)

        def nth(fn, n):
            count = [0]
            def wrapper(*args, **kwargs):
                count[0] += 1
                if count[0] == n:
                    die()
                return fn(*args, **kwargs)
            return wrapper
        """)
        + textwrap.dedent(patch)
        + "\n"
        + call
        + "\n"
    )
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(TESTS.parent)}
    return subprocess.run([sys.executable, str(script)], env=env, timeout=600).returncode


@pytest.mark.parametrize(
    "where, patch",
    [
        (  # the cell's network written, not yet sealed nor marked complete
            "network",
            "import cellase.io.hdf5 as h\nh.seal = nth(h.seal, 1)",
        ),
        (  # the first case's datasets written, not yet sealed nor marked complete
            "case",
            "import cellase.experiment.store as s\ns.seal = nth(s.seal, 2)",
        ),
        (  # in the middle of the second case's datasets
            "dataset",
            "import h5py\nh5py.Group.create_dataset = nth(h5py.Group.create_dataset, 60)",
        ),
    ],
)
def test_kill_during_a_write_then_resume(reference, tmp_path, where, patch):
    ref_path, ref_job, _, _ = reference
    out = tmp_path / "r.h5"
    call = (
        f"cellase.tfm.run(out={str(out)!r}, figures=False, progress=False, verbose=False, **JOB)"
    )
    assert _killed_at(tmp_path, patch, call) == -signal.SIGKILL
    assert out.exists()
    again = cellase.tfm.run(out=out, figures=False, progress=False, verbose=False, **JOB)
    assert [r.delta_eps_A for r in again.rows] == [r.delta_eps_A for r in ref_job.rows]
    assert _datasets(out) == _datasets(ref_path)


def test_kill_during_the_study_summary_then_resume(reference, tmp_path):
    _, _, ref_path, ref_study = reference
    out = tmp_path / "s.h5"
    patch = "import cellase.plot as p\np.save_figure = nth(p.save_figure, 1)"
    call = f"cellase.study.run(STUDY, {str(out)!r}, workers=1, progress=False, verbose=False)"
    assert _killed_at(tmp_path, patch, call) == -signal.SIGKILL
    again = cellase.study.run(STUDY, out, workers=1, progress=False, verbose=False)
    assert again.n_reused == 2 and again.n_executed == 0
    assert json.dumps(again.rows) == json.dumps(ref_study.rows)  # NaN-aware
    assert _datasets(out) == _datasets(ref_path)
    for suffix in ("_summary.md", "_summary.csv"):
        ref = ref_path.with_name(f"s{suffix}").read_text()
        assert out.with_name(f"s{suffix}").read_text() == ref
    assert out.with_name("s_sensitivity.png").stat().st_size > 1000


#: sitecustomize of the Ctrl-C test's job: with CELLASE_TEST_SLOW set, every case after a
#: worker's first sleeps 3 s, so the job is surely still running when the signal lands
#: (CI's runs of small cases could all finish between the first saved case and the signal)
SLOW_CASES = """
import os, time
if os.environ.get("CELLASE_TEST_SLOW"):
    import cellase.experiment.case as c
    _inner, _count = c._execute, [0]
    def _slow(case):
        _count[0] += 1
        if _count[0] > 1:
            time.sleep(3.0)
        return _inner(case)
    c._execute = _slow
"""


def test_ctrl_c_is_clean(tmp_path):
    """SIGINT to the whole process group (a terminal's Ctrl-C) during a 2-worker run."""
    out = tmp_path / "r.h5"
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(SLOW_CASES)
    sets = [a for k, v in SMALL.items() for a in ("--set", f"{k}={json.dumps(v)}")]
    cmd = [sys.executable, "-m", "cellase", "tfm", "--cells", "3", "--seed", "4", *sets]
    cmd += ["--marker-sets", "1", "--no-figures", "--workers", "2", "--no-progress"]
    cmd += ["--out", str(out)]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": f"{hook}:{TESTS.parent}"}
    # the job must start with Ctrl-C live, as from a terminal: a runner started in the
    # background of a non-interactive shell ignores SIGINT, and children inherit that
    proc = subprocess.Popen(
        cmd,
        env={**env, "CELLASE_TEST_SLOW": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and proc.poll() is None:
            if _complete(out) >= 1:
                break
            time.sleep(0.2)
        assert proc.poll() is None, "the job ended before the interruption"
        t0 = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        seconds = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    err = err.decode()
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    saved = _complete(out)
    assert 1 <= saved < 6
    line = f"interrupted: {saved} of 6 cases saved in {out}; rerun the same command to resume"
    assert err.strip().splitlines() == [line]
    print(f"Ctrl-C to exit: {seconds:.1f} s")  # shown with -s
    rerun = subprocess.run(cmd, env=env, capture_output=True, timeout=600)
    assert rerun.returncode == 0 and _complete(out) == 6


def _complete(path) -> int:
    try:
        with h5py.File(path, "r", locking=False) as f:
            return sum(
                1
                for name in f
                if name.startswith("cell_")
                for c in f[name].values()
                if isinstance(c, h5py.Group) and c.attrs.get("complete", False)
            )
    except (OSError, KeyError):
        return 0
