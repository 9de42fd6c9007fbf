"""The one results store: its policy for existing files, CLI refusals, options checked early."""

import hashlib
import json
import time

import h5py
import pytest

from cellase.cli import main
from cellase.errors import FileFormatError, ParameterError
from cellase.experiment.store import FORMAT_VERSION, ResultsStore, read
from cellase.study import Study


def _digest(path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_new_store_records_the_job(tmp_path):
    path = tmp_path / "r.h5"
    store = ResultsStore(path, "tfm", {"seed": 0, "cells": 2}, '{"seed": 0}')
    assert store.done == set() and store.repaired == 0
    with h5py.File(path) as f:
        assert f.attrs["format"] == "cellase-tfm"
        assert f.attrs["format_version"] == FORMAT_VERSION
        assert json.loads(f.attrs["settings"]) == {"seed": 0, "cells": 2}
    job = read(path, "tfm")
    assert job.rows == [] and job.settings["cells"] == 2
    # the same job reopens it (resume), and no temporary file is left behind
    ResultsStore(path, "tfm", {"seed": 0, "cells": 5}, '{"seed": 0}')
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.h5"]


@pytest.mark.parametrize(
    "content, match",
    [
        (b"my notes\n", "not a cellase tfm results file .*cannot be read as HDF5"),
        (None, "HDF5 file of another program"),
        ("study", "holds a cellase study file, not a cellase tfm results file"),
        ("old", "format_version 1"),
        ("other", r"different job \(seed: 3 in the file, now 0\)"),
    ],
)
def test_foreign_files_are_refused_and_left_unchanged(tmp_path, content, match):
    path = tmp_path / "out.h5"
    if isinstance(content, bytes):
        path.write_bytes(content)
    elif content is None:
        with h5py.File(path, "w") as f:
            f["data"] = [1, 2, 3]
    elif content == "study":
        ResultsStore(path, "study", {}, "{}")
    elif content == "old":
        with h5py.File(path, "w") as f:
            f.attrs["format"] = "cellase-tfm"
            f.attrs["format_version"] = 1
    else:
        ResultsStore(path, "tfm", {"seed": 3}, json.dumps({"seed": 3}))
    before = _digest(path)
    with pytest.raises(ParameterError, match=match) as err:
        ResultsStore(path, "tfm", {"seed": 0}, json.dumps({"seed": 0}))
    assert str(path) in str(err.value) and "--overwrite" in str(err.value)
    assert _digest(path) == before
    # the explicit overwrite replaces it with this job's empty store
    ResultsStore(path, "tfm", {"seed": 0}, json.dumps({"seed": 0}), overwrite=True)
    assert read(path, "tfm").settings == {"seed": 0}


def test_cli_tfm_refuses_an_unrelated_file(tmp_path, capsys):
    notes = tmp_path / "notes.txt"
    notes.write_text("results of last week's experiment\n")
    before = _digest(notes)
    t0 = time.perf_counter()
    rc = main(["tfm", "--out", str(notes), "--cells", "1", "--no-progress"])
    assert rc == 2 and time.perf_counter() - t0 < 60  # refused before any cell was built
    assert _digest(notes) == before
    err = capsys.readouterr().err
    assert "notes.txt" in err and "not a cellase tfm results file" in err and "--overwrite" in err


def test_cli_study_refuses_a_main_job_file(tmp_path, capsys):
    out = tmp_path / "results.h5"
    ResultsStore(out, "tfm", {"seed": 0}, "{}")  # what `cellase tfm` leaves
    before = _digest(out)
    study = tmp_path / "s.toml"
    study.write_text("cells = 1\narea_strains = [0.0]\n[variants.control]\n")
    assert main(["study", str(study), "--out", str(out), "--no-progress"]) == 2
    assert _digest(out) == before
    err = capsys.readouterr().err
    assert "holds a cellase tfm results file, not a cellase study file" in err


def test_misspelt_tfm_option_fails_before_any_work(tmp_path, capsys):
    study = tmp_path / "s.toml"
    study.write_text("cells = 1\n[tfm]\nmarker_set = 2\n[variants.control]\n")
    out = tmp_path / "s.h5"
    with pytest.raises(
        ParameterError,
        match=r"\[tfm\]: unknown virtual TFM option\(s\) "
        r"\['marker_set'\]; valid: .*'marker_sets'",
    ):
        Study.from_file(study)
    assert main(["study", str(study), "--out", str(out), "--no-progress"]) == 2
    assert not out.exists()  # no empty study file left to block the corrected study
    assert "marker_set" in capsys.readouterr().err
    with pytest.raises(ParameterError, match="unknown registration option"):
        Study.from_mapping({"tfm": {"registration": {"consistency": 1.0}}})
    with pytest.raises(ParameterError, match="marker_sets = 0"):
        Study.from_mapping({"tfm": {"marker_sets": 0}})


def test_read_rejects_other_files(tmp_path):
    p = tmp_path / "x.h5"
    p.write_bytes(b"\x00" * 100)
    with pytest.raises(FileFormatError, match="cannot be read as HDF5"):
        read(p, "tfm")
