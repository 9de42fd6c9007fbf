"""Parameter studies: the design, CoV sampling, resume after interruption, any executor."""

import concurrent.futures as cf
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
from cellase.errors import FileFormatError, ParameterError
from cellase.study import Study, apply_cov, execute
from cellase.topology import get_bonds

INPUTS = Path(__file__).resolve().parents[1] / "inputs"

#: a fast study: the small test cell, direct Δε_A only (no images), one load case
FAST = {
    "cells": 2,
    "seed": 3,
    "area_strains": [0.0],
    "tfm": {"images": False},
    "variants": {"control": {}, "soft": {"fibres.cortex.K_t": 20.0}},
}


def fast_study(**changes) -> dict:
    d = {**FAST, **changes}
    d.setdefault("variants", FAST["variants"])
    d = {k: v for k, v in d.items() if v is not None}
    return {**d, "input": None}


def small_overrides(study: dict) -> dict:
    """Give every variant the small cell's geometry (its own overrides on top)."""
    out = dict(study)
    out["variants"] = {n: {**SMALL, **v} for n, v in study["variants"].items()}
    return out


# -- the design ------------------------------------------------------------------------


def test_shipped_study_is_the_spec_design():
    s = Study.from_file(INPUTS / "study.toml")
    assert [v.name for v in s.variants] == [
        "control",
        "rep1",
        "rep2",
        "rep3",
        "rep4",
        "rep5",
        "rep6",
    ]
    assert (s.cells, s.area_strains, s.substrate) == (10, (0.0, 0.1), "layer")
    runs = s.runs()
    assert len(runs) == 7 * 10 * 2 and len({r.key for r in runs}) == 140
    v = {x.name: x for x in s.variants}
    assert v["rep1"].overrides == {"fibres.cortex.K_t": 37.8, "fibres.cortex.K_c": 3.78}
    assert v["rep2"].overrides == {"fibres.cortex.a": 0.935}
    assert v["rep3"].overrides == {"fibres.ventral_sf.K_t": 26.3, "fibres.ventral_sf.K_c": 2.63}
    assert v["rep4"].overrides == {"fibres.ventral_sf.a": 0.75}
    assert v["rep5"].cov == {"cortex": 0.3} and v["rep6"].cov == {"ventral_sf": 0.3}
    assert v["control"].overrides == {} and v["control"].cov == {}
    # common random numbers: the same cell seeds in every variant, seed + i
    for name in v:
        assert sorted({(r.cell, r.cell_seed) for r in runs if r.variant.name == name}) == [
            (i, i) for i in range(10)
        ]


def test_grid_and_one_at_a_time_expand():
    s = Study.from_mapping(
        {
            "cells": 1,
            "one_at_a_time": {"fibres.cortex.a": [0.9, 0.92]},
            "grid": {"fibres.ventral_sf.a": [0.75, 0.81], "fibres.cortex.K_t": [20.0, 30.0]},
        }
    )
    names = [v.name for v in s.variants]
    assert names[0] == "control" and len(names) == 1 + 2 + 4
    assert "fibres.cortex.a=0.92" in names
    grid = [v for v in s.variants if v.name.startswith("fibres.ventral_sf.a=")]
    assert sorted(
        (v.overrides["fibres.ventral_sf.a"], v.overrides["fibres.cortex.K_t"]) for v in grid
    ) == [(0.75, 20.0), (0.75, 30.0), (0.81, 20.0), (0.81, 30.0)]
    assert all(
        v.overrides["fibres.cortex.K_c"] == pytest.approx(0.1 * v.overrides["fibres.cortex.K_t"])
        for v in grid
    )
    assert len(s.runs()) == 7 * 1 * 2


@pytest.mark.parametrize(
    "data, match",
    [
        ({"cells": 0}, "cells"),
        ({"colour": "red"}, "unknown study key"),
        ({"variants": {"x": {"fibres.cortex.K_t": -1.0}}}, "out of range"),
        ({"variants": {"x": {"no_such_key": 1.0}}}, "unknown parameter"),
        ({"variants": {"x": {"cov": {"cortex": -0.1}}}}, "CoV"),
        ({"variants": {"x": {"cov": {"bone": 0.1}}}}, "fibre classes"),
        ({"area_strains": [0.1, 0.1]}, "distinct"),
        ({"substrate": "rubber"}, "substrate"),
        ({"grid": {"fibres.cortex.a": []}}, "non-empty list"),
    ],
)
def test_bad_study(data, match):
    with pytest.raises(cellase.errors.CellaseError, match=match):
        Study.from_mapping(data)


def test_cov_sampling_statistics():
    cell = cellase.build.endothelial_cell(seed=4)
    before = get_bonds(cell)
    apply_cov(cell, {"cortex": 0.3}, seed=np.random.SeedSequence(9))
    after = get_bonds(cell)
    cortex = before.fibre_class == cellase.materials.FIBRE_CLASSES.index("cortex")
    ratio = after.k_t[cortex] / before.k_t[cortex]
    n = ratio.size  # ~1500 bonds: mean 1 ± 3σ/√n, CoV 0.30 within sampling error
    assert abs(ratio.mean() - 1.0) < 3 * 0.3 / np.sqrt(n)
    assert ratio.std() == pytest.approx(0.3, abs=4 * 0.3 / np.sqrt(2 * n))
    assert np.all(ratio >= 0) and np.array_equal(after.k_t[cortex] == 0, ratio == 0)
    np.testing.assert_allclose(after.k_c[cortex], 0.1 * after.k_t[cortex], rtol=1e-12)
    assert np.array_equal(after.k_t[~cortex], before.k_t[~cortex])  # other classes untouched
    # CoV large enough to draw negatives: they are set to 0, not reflected
    c2 = cellase.build.endothelial_cell(seed=4)
    apply_cov(c2, {"cortex": 1.5}, seed=1)
    k = get_bonds(c2).k_t[cortex]
    assert 0.2 < np.mean(k == 0) < 0.35  # P(1 + 1.5 z < 0) = Φ(−2/3) = 0.25


def test_cov_draw_is_reproducible_and_case_independent():
    s = Study.from_mapping({"cells": 1, "variants": {"v": {"cov": {"ventral_sf": 0.3}}}})
    runs = [r for r in s.runs() if r.variant.name == "v"]
    from cellase.study import cov_seed

    assert len(runs) == 2 and cov_seed(runs[0]).entropy == cov_seed(runs[1]).entropy


# -- running ---------------------------------------------------------------------------


def _same(a: list[dict], b: list[dict]) -> bool:
    """Rows equal, NaN equal to NaN."""
    return len(a) == len(b) and all(
        x.keys() == y.keys() and all(x[k] == y[k] or (x[k] != x[k] and y[k] != y[k]) for k in x)
        for x, y in zip(a, b, strict=True)
    )


def _keyed(summary):
    return {(r["variant"], r["cell"], r["area_strain"]): r for r in summary.runs}


def test_serial_run_and_summary(tmp_path):
    study = small_overrides(fast_study())
    out = tmp_path / "s.h5"
    summary = cellase.study.run(study, out, workers=1, progress=False, verbose=False)
    assert summary.n_executed == 4 and summary.n_reused == 0
    runs = _keyed(summary)
    assert len(runs) == 4
    for r in runs.values():
        assert r["R_cell"] < 1e-6 and np.isfinite(r["delta_eps_A_direct"])
        assert np.isnan(r["delta_eps_A"])  # no images in this study
    ctrl, soft = summary.get("control", 0.0), summary.get("soft", 0.0)
    assert ctrl["n"] == soft["n"] == 2 and ctrl["relative_direct"] == 0.0
    mean = np.mean([runs[("soft", i, 0.0)]["delta_eps_A_direct"] for i in range(2)])
    assert soft["delta_eps_A_direct"] == pytest.approx(mean)
    assert soft["relative_direct"] == pytest.approx(mean / ctrl["delta_eps_A_direct"] - 1)
    # one call reads the same numbers back
    back = cellase.study.load(out)
    assert _same(back.rows, summary.rows)
    for suffix in ("_summary.md", "_summary.csv", "_sensitivity.png"):
        assert (tmp_path / f"s{suffix}").stat().st_size > 100
    assert {"generation", "couple", "direct"} <= set(back.stage_seconds)
    # the control equals the main job's run of the same cell and seed
    table = cellase.tfm.run(
        overrides=SMALL,
        cells=1,
        seed=3,
        area_strains=(0.0,),
        out=None,
        images=False,
        progress=False,
        verbose=False,
    )
    assert table.rows[0]["delta_eps_A_direct"] == runs[("control", 0, 0.0)]["delta_eps_A_direct"]
    # rerunning does nothing
    again = cellase.study.run(study, out, workers=1, progress=False, verbose=False)
    assert again.n_executed == 0 and again.n_reused == 4 and _same(again.rows, summary.rows)


def test_other_study_in_the_file_is_refused(tmp_path):
    out = tmp_path / "s.h5"
    with h5py.File(out, "w") as f:
        f.attrs["format"] = "cellase-study"
        f.attrs["format_version"] = 2
        f.attrs["settings_key"] = "something else"
    with pytest.raises(ParameterError, match="holds a different job"):
        cellase.study.run(small_overrides(fast_study()), out, workers=1, progress=False)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "cellase-tfm"
    with pytest.raises(FileFormatError, match="not a cellase study file"):
        cellase.study.load(other)
    with pytest.raises(ParameterError, match="not a cellase study file"):
        cellase.study.run(small_overrides(fast_study()), other, workers=1, progress=False)


def test_resume_after_interruption(tmp_path):
    """SIGINT half-way: the finished runs stay, the rest runs on resume, none twice."""
    study = small_overrides(fast_study(cells=3))
    out = tmp_path / "s.h5"
    script = tmp_path / "go.py"
    script.write_text(
        textwrap.dedent(f"""
        import signal, sys
        signal.signal(signal.SIGINT, signal.default_int_handler)  # even if started ignoring it
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        import cellase.study
        study = {study!r}
        cellase.study.run(study, {str(out)!r}, workers=1, progress=False, verbose=False)
    """)
    )
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(Path(__file__).parents[1])}
    proc = subprocess.Popen([sys.executable, str(script)], env=env)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline:
            if _complete(out) >= 2:
                break
            if proc.poll() is not None:
                pytest.fail(f"the study ended (rc {proc.returncode}) before the interruption")
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    before = _finished_stamps(out)
    assert 2 <= len(before) < 6
    summary = cellase.study.run(study, out, workers=1, progress=False, verbose=False)
    after = _finished_stamps(out)
    assert summary.n_reused == len(before) and summary.n_executed == 6 - len(before)
    assert len(after) == 6
    assert all(after[k] == v for k, v in before.items())  # not redone


def _is_case(name: str, obj) -> bool:
    """A case group (``…/cell_NNN/area_strain_ε``) of the store's layout."""
    return isinstance(obj, h5py.Group) and name.rsplit("/", 1)[-1].startswith("area_strain_")


def _complete(path) -> int:
    try:
        return len(_finished_stamps(path))
    except (OSError, KeyError):
        return 0


def _finished_stamps(path) -> dict:
    out = {}
    with h5py.File(path, "r", locking=False) as f:
        runs = f.get("runs")
        if runs is not None:
            runs.visititems(
                lambda n, g: (
                    out.__setitem__(n, g.attrs["finished"])
                    if _is_case(n, g) and g.attrs.get("complete", False)
                    else None
                )
            )
    return out


def test_process_pool_and_dask_give_identical_results(tmp_path):
    pytest.importorskip("distributed")
    from distributed import Client, LocalCluster

    study = small_overrides(fast_study())
    specs = Study.from_mapping(study).runs()[:2]
    serial = [execute(s) for s in specs]
    pool = cellase.study.run(
        study, tmp_path / "pool.h5", workers=2, progress=False, verbose=False, outputs=False
    )
    with (
        LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
        ) as cluster,
        Client(cluster) as client,
    ):
        dask = cellase.study.run(
            study,
            tmp_path / "dask.h5",
            scheduler=client,
            progress=False,
            verbose=False,
            outputs=False,
        )
    a, b = _keyed(pool), _keyed(dask)
    assert a.keys() == b.keys() and len(a) == 4
    for k in a:
        for col in ("R_cell", "delta_eps_A_direct", "mean_fa_force", "strain_energy"):
            assert a[k][col] == b[k][col], (k, col)
    for rec in serial:  # and both equal the in-process run, bit for bit
        v, cell, eps = rec.row.variant, rec.row.cell, rec.row.area_strain
        assert rec.row.delta_eps_A_direct == a[(v, cell, eps)]["delta_eps_A_direct"]
    with h5py.File(tmp_path / "pool.h5") as f:
        pids = {int(g.attrs["pid"]) for g in _groups(f)}
    assert os.getpid() not in pids  # the pool really ran elsewhere


def _groups(f):
    out = []
    f["runs"].visititems(lambda n, g: out.append(g) if _is_case(n, g) else None)
    return out


def test_any_executor(tmp_path):
    """A user-supplied executor is used as is (here a thread pool)."""
    study = small_overrides(fast_study(cells=1))
    with cf.ThreadPoolExecutor(2) as ex:
        s = cellase.study.run(
            study, tmp_path / "t.h5", executor=ex, progress=False, verbose=False, outputs=False
        )
    assert s.n_executed == 2 and len(s.runs) == 2
