"""Figures of a main-job results file: ``write_figures``, ``cellase plot``, ``--figures``."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest
from networks import SMALL
from PIL import Image

import cellase
from cellase.cli import main
from cellase.errors import FileFormatError, ParameterError
from cellase.experiment.figures import FIGURE_KINDS, figure_kinds, write_figures
from cellase.experiment.store import ResultsStore

ALL = ["cell_000.png", "delta_eps_A.png", "fa_forces.png"]
SUMMARY = ["delta_eps_A.png", "fa_forces.png"]


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _names(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Path:
    """A small finished main job (one cell, both load cases), asked for the summaries only."""
    out = tmp_path_factory.mktemp("figures") / "results.h5"
    cellase.tfm.run(
        out=out,
        overrides=SMALL,
        cells=1,
        seed=2,
        marker_sets=1,
        which_figures="summary",
        workers=1,
        progress=False,
        verbose=False,
    )
    return out


@pytest.fixture
def copy(results, tmp_path) -> Path:
    """A copy of the results file to change; with a second cell (cell 1, a copy of cell 0)."""
    p = tmp_path / "run.h5"
    shutil.copy(results, p)
    with h5py.File(p, "a") as f:
        f.copy("cell_000", "cell_001")
        f["cell_001"].attrs["cell"] = 1
    return p


def test_main_job_draws_only_what_was_asked(results):
    assert _names(results.with_name("results_figures")) == SUMMARY


def test_cli_plot_draws_every_figure_and_leaves_the_file(results, tmp_path, capsys):
    before = _digest(results)
    out = tmp_path / "figs"
    assert main(["plot", str(results), "--out", str(out)]) == 0
    assert _names(out) == ALL
    assert all((out / n).stat().st_size > 10_000 for n in ALL)
    assert f"written: 3 figures in {out}/" in capsys.readouterr().out
    assert _digest(results) == before
    # a cell figure has one row of five panels per load case: 27 x 5.2 in each at 150 dpi
    assert Image.open(out / "cell_000.png").size == (4050, 1560)


def test_cli_plot_chooses_cells_and_figures(copy, capsys):
    assert main(["plot", str(copy), "--which", "cells", "--cells", "1"]) == 0
    folder = copy.with_name("run_figures")  # the default: beside the file
    assert _names(folder) == ["cell_001.png"]
    assert main(["plot", str(copy), "--which", "fa_forces,cells", "--cells", "0,1,0"]) == 0
    assert _names(folder) == ["cell_000.png", "cell_001.png", "fa_forces.png"]
    out = capsys.readouterr().out
    assert "written: 3 figures" in out and "delta_eps_A.png" not in out


def test_unfinished_cases_are_left_out(copy, tmp_path):
    with h5py.File(copy, "a") as f:
        f["cell_001/area_strain_0.1"].attrs["complete"] = False
        f["cell_000/area_strain_0"].attrs["complete"] = False
        f["cell_000/area_strain_0.1"].attrs["complete"] = False
    written = write_figures(copy, tmp_path / "f", which="cells")
    assert [p.name for p in written] == ["cell_001.png"]  # cell 0 has no finished case
    assert Image.open(written[0]).size == (4050, 780)  # one row: one load case
    with pytest.raises(ParameterError, match=r"cell 0 is not in .*finished case: 1\)"):
        write_figures(copy, tmp_path / "g", cells=[0])
    with h5py.File(copy, "a") as f:
        f["cell_001/area_strain_0"].attrs["complete"] = False
    with pytest.raises(FileFormatError, match="run.h5 holds no finished case to draw"):
        write_figures(copy, tmp_path / "h")
    assert not (tmp_path / "g").exists() and not (tmp_path / "h").exists()


def test_write_figures_choices(results, tmp_path):
    assert write_figures(results, tmp_path / "none", which="none") == []
    assert not (tmp_path / "none").exists()
    written = write_figures(results, tmp_path / "s", which=["delta_eps_A"])
    assert [p.name for p in written] == ["delta_eps_A.png"]
    assert figure_kinds("all") == FIGURE_KINDS
    assert figure_kinds("summary") == ("fa_forces", "delta_eps_A")
    assert figure_kinds(" delta_eps_A , cells ") == ("cells", "delta_eps_A")
    assert figure_kinds(["none", "fa_forces"]) == ("fa_forces",)
    with pytest.raises(ParameterError, match=r"--figures = 'cell': expected one of all"):
        figure_kinds("summary,cell", "--figures")
    with pytest.raises(ParameterError, match="selects cell figures"):
        write_figures(results, tmp_path / "x", which="summary", cells=[0])
    with pytest.raises(ParameterError, match="not a cell number"):
        write_figures(results, tmp_path / "x", cells=["0"])
    assert not (tmp_path / "x").exists()


def _study(p: Path) -> None:
    ResultsStore(p, "study", {}, "{}")


def _other_hdf5(p: Path) -> None:
    with h5py.File(p, "w") as f:
        f["data"] = np.arange(3)


@pytest.mark.parametrize(
    "make, match",
    [
        (None, "r.h5: no such file (expected a cellase tfm results file)"),
        (
            lambda p: p.write_text("my notes\n"),
            "r.h5 is not a cellase tfm results file: it cannot be read as HDF5",
        ),
        (
            _study,
            "r.h5 holds a cellase study file, not a cellase tfm results file",
        ),
        (
            _other_hdf5,
            "r.h5 is not a cellase tfm results file: an HDF5 file without a cellase",
        ),
        (lambda p: p.mkdir(), "r.h5 is a directory, not a cellase tfm results file"),
    ],
)
def test_cli_plot_refuses_what_is_not_a_results_file(tmp_path, capsys, make, match):
    p = tmp_path / "r.h5"
    if make is not None:
        make(p)
    before = _digest(p) if p.is_file() else None
    assert main(["plot", str(p)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cellase: error: ") and str(p) in err and match in err
    assert "Traceback" not in err
    assert (_digest(p) if p.is_file() else None) == before
    assert not (tmp_path / "r_figures").exists()


@pytest.mark.parametrize(
    "argv, match",
    [
        (["--which", "bogus"], "--which = 'bogus': expected one of all, summary, none"),
        (["--cells", "0,x"], "--cells expects cell numbers separated by commas"),
        (["--cells", "7"], "cell 7 is not in {p} (cells with a finished case: 0)"),
        (["--which", "summary", "--cells", "0"], "--which summary draws none"),
    ],
)
def test_cli_plot_refuses_bad_choices(results, tmp_path, capsys, argv, match):
    out = tmp_path / "figs"
    assert main(["plot", str(results), "--out", str(out), *argv]) == 2
    assert match.format(p=results) in capsys.readouterr().err
    assert not out.exists()


def test_cli_plot_into_a_file(results, tmp_path, capsys):
    out = tmp_path / "a_file"
    out.write_text("not a folder\n")
    assert main(["plot", str(results), "--out", str(out)]) == 2
    assert "is a file, where a directory is needed" in capsys.readouterr().err


def test_cli_tfm_figures_option(monkeypatch, capsys):
    seen = []

    def fake_run(*args, **kwargs):
        seen.append((kwargs["figures"], kwargs["which_figures"]))
        return SimpleNamespace(rows=[])

    monkeypatch.setattr(cellase.tfm, "run", fake_run)
    assert main(["tfm", "--no-progress"]) == 0
    assert main(["tfm", "--no-progress", "--figures", "all"]) == 0
    assert main(["tfm", "--no-progress", "--figures", "cells,fa_forces"]) == 0
    assert main(["tfm", "--no-progress", "--no-figures"]) == 0  # the old spelling
    assert main(["tfm", "--no-progress", "--figures", "none"]) == 0
    assert seen == [
        (True, "summary"),
        (True, "all"),
        (True, "cells,fa_forces"),
        (False, "none"),
        (False, "none"),
    ]
    assert main(["tfm", "--no-progress", "--figures", "some"]) == 2  # before any work
    assert len(seen) == 5
    assert "--figures = 'some'" in capsys.readouterr().err
