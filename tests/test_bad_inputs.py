"""Issue 16, item 5: the remaining bad inputs — each a clear error (or accepted) before any work.

One section per kind of input: parameter sources, seeds, NumPy scalars,
tolerances, studies, the command line, parameters a model does not use.
"""

import errno
import math
import os
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
from networks import SMALL

import cellase
import cellase.materials
from cellase.build import endothelial_cell, monolayer
from cellase.build.cell import cell_network
from cellase.build.monolayer import tessellate
from cellase.build.sampling import poisson_disc
from cellase.checks import as_python_number, check_seed, check_tolerance
from cellase.cli import main
from cellase.errors import ParameterError, TopologyError, UnknownParameterError
from cellase.materials import (
    Parameters,
    UnusedParameterWarning,
    default_input_path,
    load_params,
    unused_parameters,
)
from cellase.study import Study

INPUTS = Path(__file__).resolve().parents[1] / "inputs"
SQUARE = [[0, 0], [80, 0], [80, 80], [0, 80]]
#: a monolayer small enough for a test (4 cells of 5000 µm²)
TINY_LAYER = {"n_cells": 4, "area": 4 * 5000.0}


# -- 1. what a parameter source may be ---------------------------------------------------


@pytest.fixture
def no_file_descriptors(monkeypatch):
    """Make an ``open(int)`` in cellase.materials fail loudly instead of closing stdout.

    Today's code would open file descriptor 1 (and close it: pytest's capture
    with it) or read stdin as TOML; the guard keeps a failing run harmless.
    """
    real_open = open

    def guarded(file, *args, **kwargs):
        if isinstance(file, int):
            raise AssertionError(f"cellase opened file descriptor {file}")
        return real_open(file, *args, **kwargs)

    monkeypatch.setattr(cellase.materials, "open", guarded, raising=False)


@pytest.mark.parametrize("params", [0, 1, True, 2.5, b"huvec.toml", [("cortex.K_t", 1.0)]])
def test_params_of_another_kind_is_a_parameter_error(no_file_descriptors, params):
    kind = type(params).__name__
    for call in (lambda: endothelial_cell(params=params, seed=0), lambda: load_params(params)):
        with pytest.raises(ParameterError, match=rf"params = .* \({kind}\).*mapping.*path"):
            call()
    os.fstat(1)  # stdout is still open


@pytest.mark.parametrize("overrides", [1, "fibres.cortex.K_t=3", [("a", 1)]])
def test_overrides_must_be_a_mapping(overrides):
    with pytest.raises(ParameterError, match="overrides = .*expected a mapping"):
        load_params(overrides=overrides)
    with pytest.raises(ParameterError, match="overrides = .*expected a mapping"):
        load_params().replace(overrides)


def test_every_valid_params_kind_is_accepted(tmp_path):
    path = tmp_path / "cell.toml"
    path.write_text("[cortex]\nmin_fibre_length = 0.5\n")
    loaded = [
        load_params(path),  # os.PathLike
        load_params(str(path)),
        load_params({"cortex.min_fibre_length": 0.5}),
        load_params(load_params({"cortex.min_fibre_length": 0.5})),  # a Parameters
    ]
    assert all(isinstance(p, Parameters) and p["min_fibre_length"] == 0.5 for p in loaded)
    assert load_params(None) == load_params()


def test_a_directory_as_the_input_file(tmp_path):
    with pytest.raises(ParameterError, match="is a directory; expected a TOML input file"):
        load_params(tmp_path)
    with pytest.raises(ParameterError, match="is a directory"):
        endothelial_cell(params=str(tmp_path), seed=0)


# -- 2. seeds ------------------------------------------------------------------------------


BAD_SEEDS = [-1, 1.5, "1", True, np.float64(2.0), [1, 2]]


@pytest.mark.parametrize("seed", BAD_SEEDS)
def test_bad_seed_of_a_cell(seed):
    with pytest.raises(ParameterError, match=r"seed = .*expected an integer >= 0"):
        endothelial_cell(seed=seed)


@pytest.mark.parametrize("seed", [*BAD_SEEDS, np.random.default_rng(0)])
def test_bad_seed_of_a_monolayer_before_any_work(seed, monkeypatch):
    ml = sys.modules["cellase.build.monolayer"]  # (cellase.build.monolayer is the function)

    def no_work(*args, **kwargs):
        raise AssertionError("the monolayer was built before its seed was checked")

    monkeypatch.setattr(ml, "tessellate", no_work)
    with pytest.raises(ParameterError, match=r"seed = .*expected an integer >= 0.*SeedSequence"):
        monolayer(**TINY_LAYER, seed=seed)


@pytest.mark.parametrize("seed", [-1, 1.5, "1"])
def test_bad_rng_of_the_other_generators(seed):
    with pytest.raises(ParameterError, match="rng = "):
        cell_network(SQUARE, rng=seed)
    with pytest.raises(ParameterError, match="rng = "):
        tessellate(4, 100.0, seed)
    with pytest.raises(ParameterError, match="rng = "):
        poisson_disc((0, 0, 10, 10), 1.0, seed)


def _same_network(a, b) -> bool:
    ta, tb = cellase.topology.get_bonds(a), cellase.topology.get_bonds(b)
    return np.array_equal(a.positions, b.positions) and np.array_equal(ta.r0, tb.r0)


def test_good_seeds_are_accepted_and_numpy_integers_are_the_same_seed():
    ref = endothelial_cell(seed=5)
    assert _same_network(endothelial_cell(seed=np.int64(5)), ref)
    assert _same_network(endothelial_cell(seed=np.uint8(5)), ref)
    assert _same_network(endothelial_cell(seed=np.random.default_rng(5)), ref)
    assert _same_network(endothelial_cell(seed=np.random.SeedSequence(5)), ref)
    # the lower-level generators take a generator as before, and a seed
    a = poisson_disc((0, 0, 10, 10), 1.0, np.random.default_rng(3))
    assert np.array_equal(poisson_disc((0, 0, 10, 10), 1.0, 3), a)
    assert np.array_equal(poisson_disc((0, 0, 10, 10), 1.0, np.int32(3)), a)
    t = tessellate(4, 100.0, np.random.default_rng(2))
    assert np.array_equal(tessellate(4, 100.0, 2).seeds, t.seeds)


def test_monolayer_numpy_integer_seed_is_the_same_seed():
    a = monolayer(**TINY_LAYER, seed=0)
    b = monolayer(**TINY_LAYER, seed=np.int64(0))
    c = monolayer(**TINY_LAYER, seed=np.random.SeedSequence(0))
    assert _same_network(a, b) and _same_network(a, c)


def test_check_seed():
    assert check_seed(np.int64(7)) == 7 and type(check_seed(np.int64(7))) is int
    gen = np.random.default_rng(1)
    assert check_seed(gen) is gen and check_seed(None) is None
    with pytest.raises(ParameterError, match=r"seed = .*; expected an integer >= 0, None$"):
        check_seed(gen, accept=())


# -- 3. NumPy scalars where numbers belong ----------------------------------------------------


@pytest.mark.parametrize(
    "key, value, python",
    [
        ("fibres.cortex.a", np.float32(0.9), 0.9),
        ("fibres.cortex.K_t", np.float64(37.8), 37.8),
        ("fibres.cortex.K_t", np.int64(30), 30.0),
        ("nucleus.n_nuclear_actin", np.int64(5), 5),
        ("nucleus.n_nuclear_actin", np.float32(5.0), 5),
        ("focal_adhesions.n_fa_range", [np.int64(150), np.int32(250)], [150, 250]),
        ("nucleus.semi_major_range", (np.float32(8.5), 10.0), [8.5, 10.0]),
        ("nucleus.centre", [np.float32(40.5), np.int64(40)], [40.5, 40.0]),
        ("nucleus.angle_deg", np.float32(30.0), 30.0),
    ],
)
def test_numpy_scalars_in_overrides_are_the_python_number(key, value, python):
    got = load_params(overrides={key: value})
    assert got == load_params(overrides={key: python})
    stored = got[key]
    assert stored == python
    assert repr(stored) == repr(python)  # Python values (no np.float32(...) inside)


def test_numpy_bools_and_strings_stay_rejected():
    for v in (np.True_, True, "0.9", np.array([0.9])):
        with pytest.raises(ParameterError, match="fibres.cortex.a"):
            load_params(overrides={"fibres.cortex.a": v})
    assert as_python_number(np.bool_(False)) is None


@pytest.fixture(scope="module")
def small_cell():
    return endothelial_cell(params=SMALL, seed=2)


def test_numpy_fmax_is_accepted(small_cell):
    res = cellase.relax(small_cell, fmax=np.float32(1e-3))
    ref = cellase.relax(small_cell, fmax=1e-3)
    assert res.converged and res.residual == ref.residual and res.n_iter == ref.n_iter
    assert check_tolerance(np.float32(1e-3), "fmax") == 1e-3


def test_numpy_tol_of_couple_passes_the_argument_check(small_cell):
    from cellase.substrate import Layer

    no_fa = small_cell.copy()
    no_fa.arrays["fa"][:] = False
    # the tolerance is accepted: the next check (no FA nodes) is the one that fails
    with pytest.raises(TopologyError, match="no FA nodes"):
        cellase.couple(no_fa, Layer(), tol=np.float32(1e-6))


# -- 4. tolerances must be finite and > 0 -----------------------------------------------------


@pytest.mark.parametrize("fmax", [math.inf, np.float32("inf"), math.nan, 0.0, -1e-3, "1e-3", True])
def test_bad_fmax_of_relax(small_cell, fmax):
    with pytest.raises(ParameterError, match="fmax = .* must be a finite number > 0"):
        cellase.relax(small_cell, fmax=fmax)


@pytest.mark.parametrize("tol", [math.inf, math.nan, 0.0, "1e-6", np.float64("inf")])
def test_bad_tol_of_couple(small_cell, tol):
    from cellase.substrate import Layer

    with pytest.raises(ParameterError, match="tol = .* must be a finite number > 0"):
        cellase.couple(small_cell, Layer(), tol=tol)


# -- 5. studies -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "body, key",
    [
        ({"fibres.cortex.K_t": "stiff"}, "fibres.cortex.K_t"),  # today: a raw ValueError
        ({"fibres.cortex.K_t": "37.8"}, "fibres.cortex.K_t"),
        ({"fibres.cortex.a": "high"}, "fibres.cortex.a"),
        ({"fibres.cortex.K_t": [37.8]}, "fibres.cortex.K_t"),
    ],
)
def test_study_variant_with_a_string_for_a_number(body, key):
    data = {"cells": 1, "variants": {"control": {}, "stiff": body}}
    with pytest.raises(ParameterError, match=rf"variant 'stiff': {key} = "):
        Study.from_mapping(data)


def test_study_variant_errors_name_the_variant():
    with pytest.raises(UnknownParameterError, match="variant 'x': unknown parameter"):
        Study.from_mapping({"variants": {"control": {}, "x": {"no_such_key": 1.0}}})
    with pytest.raises(ParameterError, match="variant 'x': fibres.cortex.K_t = -1.0 is out"):
        Study.from_mapping({"variants": {"control": {}, "x": {"fibres.cortex.K_t": -1.0}}})
    name = "fibres.cortex.a=high"
    with pytest.raises(ParameterError, match=f"variant '{name}'"):
        Study.from_mapping({"one_at_a_time": {"fibres.cortex.a": ["high"]}})


def test_study_control_that_names_no_listed_variant_is_an_error():
    variants = {"control": {}, "soft": {"fibres.cortex.K_t": 20.0}}
    # today: a third, unchanged variant 'ctrl' besides the unchanged 'control'
    with pytest.raises(ParameterError, match=r"control = 'ctrl' names none of .*'soft'"):
        Study.from_mapping({"cells": 1, "control": "ctrl", "variants": variants})


def test_study_default_control_would_duplicate_an_unchanged_variant():
    variants = {"base": {}, "soft": {"fibres.cortex.K_t": 20.0}}
    with pytest.raises(ParameterError, match="variant 'base' is the unchanged input.*'base'"):
        Study.from_mapping({"cells": 1, "variants": variants})
    s = Study.from_mapping({"cells": 1, "control": "base", "variants": variants})
    assert [v.name for v in s.variants] == ["base", "soft"] and s.control == "base"


def test_study_control_rules_that_add_or_keep_it():
    soft = {"fibres.cortex.K_t": 20.0}
    # the control names a listed variant: nothing added
    s = Study.from_mapping({"cells": 1, "control": "soft", "variants": {"soft": soft}})
    assert [v.name for v in s.variants] == ["soft"]
    # no control given and none listed: the unchanged input is added as "control"
    s = Study.from_mapping({"cells": 1, "variants": {"soft": soft}})
    assert [v.name for v in s.variants] == ["control", "soft"]
    assert s.variants[0].overrides == {} and s.variants[0].cov == {}
    # only generated variants: a given control name is added, unchanged
    oat = {"min_fibre_length": [0.5]}
    s = Study.from_mapping({"cells": 1, "control": "ctrl", "one_at_a_time": oat})
    assert [v.name for v in s.variants] == ["ctrl", "min_fibre_length=0.5"]
    # ... unless a generated variant has that name
    s = Study.from_mapping({"cells": 1, "control": "min_fibre_length=0.5", "one_at_a_time": oat})
    assert [v.name for v in s.variants] == ["min_fibre_length=0.5"]


@pytest.mark.parametrize(
    "data, match",
    [
        ({"control": 3}, "control = 3"),
        ({"variants": [{"a": 1}]}, r"\[variants\] must be a table"),
        ({"grid": ["a"]}, r"\[grid\] must be a table"),
        ({"variants": {3: {}}}, "variant name 3"),
        ({"input": 5}, "input = 5"),
        ({"variants": {"control": {}, "v": {"cov": {"cortex": np.float32(0.25)}}}}, None),
    ],
)
def test_study_shapes(no_file_descriptors, data, match):
    if match is None:
        s = Study.from_mapping(data)
        assert s.variants[1].cov == {"cortex": 0.25}
        return
    with pytest.raises(ParameterError, match=match):
        Study.from_mapping(data)


def test_shipped_study_still_expands_the_same():
    s = Study.from_file(INPUTS / "study.toml")
    assert [v.name for v in s.variants] == ["control", *(f"rep{i}" for i in range(1, 7))]


# -- 6. the command line ----------------------------------------------------------------------


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("cellase: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    return err


@pytest.fixture
def a_file(tmp_path) -> Path:
    p = tmp_path / "a_file"
    p.write_text("not a directory\n")
    return p


@pytest.mark.parametrize(
    "argv",
    [
        ["relax", "--out", "{f}/sub"],
        ["relax", "--out", "{f}"],
        ["tfm", "--cells", "1", "--no-progress", "--out", "{f}/results.h5"],
        ["study", str(INPUTS / "study.toml"), "--no-progress", "--out", "{f}/study.h5"],
    ],
)
def test_cli_output_where_a_file_is_not_a_directory(a_file, capsys, monkeypatch, argv):
    import cellase.experiment.executor as ex

    monkeypatch.setattr(ex, "run_cases", lambda *a, **k: pytest.fail("work started"))
    assert main([a.format(f=a_file) for a in argv]) == 2
    err = _one_line_error(capsys)
    assert str(a_file) in err and "directory is needed" in err


def test_cli_output_into_a_read_only_directory(tmp_path, capsys, monkeypatch):
    """As root, chmod does not stop writes: the file system's answer is simulated."""
    import h5py

    ro = tmp_path / "read_only"
    ro.mkdir()
    real = h5py.File

    def refuse(name, mode="r", *args, **kwargs):
        if Path(os.fsdecode(name)).parent == ro and mode != "r":
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), os.fsdecode(name))
        return real(name, mode, *args, **kwargs)

    monkeypatch.setattr(h5py, "File", refuse)
    argv = ["relax", "--area-strain", "0", "--set", "n_fa_range=[40, 50]", "--out", str(ro)]
    assert main(argv) == 2
    assert "Permission denied" in _one_line_error(capsys)
    assert main(["tfm", "--cells", "1", "--no-progress", "--out", str(ro / "r.h5")]) == 2
    assert "Permission denied" in _one_line_error(capsys)


@pytest.mark.parametrize(
    "argv",
    [["relax", "{d}"], ["tfm", "--input", "{d}", "--out", "none"], ["study", "{d}"]],
)
def test_cli_directory_as_the_input_file(tmp_path, capsys, argv):
    assert main([a.format(d=tmp_path) for a in argv]) == 2
    err = _one_line_error(capsys)
    assert str(tmp_path) in err and "directory" in err


def test_cli_bad_numbers_fail_before_building(capsys, monkeypatch):
    import cellase.build

    monkeypatch.setattr(cellase.build, "endothelial_cell", lambda *a, **k: pytest.fail("built"))
    assert main(["relax", "--fmax", "inf"]) == 2
    assert "--fmax = inf must be a finite number > 0" in _one_line_error(capsys)


def test_cli_keeps_programming_errors_loud(monkeypatch):
    import cellase.cli

    def broken(args):
        raise TypeError("a bug")

    parser = cellase.cli.build_parser()
    monkeypatch.setattr(cellase.cli, "build_parser", lambda: parser)
    parser._subparsers._group_actions[0].choices["relax"].set_defaults(func=broken)
    with pytest.raises(TypeError, match="a bug"):
        main(["relax"])


# -- 7. parameters the model does not use -----------------------------------------------------


def test_junction_law_on_a_single_cell_warns():
    with pytest.warns(UnusedParameterWarning, match=r"fibres\.junction\.K_t .*not used.*junction"):
        endothelial_cell({"fibres.junction.K_t": 10.0}, seed=0)
    with pytest.warns(UserWarning, match=r"monolayer\.n_cells"):
        endothelial_cell({"monolayer.n_cells": 10}, seed=0)


def test_membrane_polygon_on_a_monolayer_warns():
    with pytest.warns(UnusedParameterWarning, match=r"membrane\.n_vertices .*tessellation"):
        monolayer(**TINY_LAYER, params={"membrane.n_vertices": 5}, seed=0)


def test_unused_parameters_lists_only_what_is_set():
    assert unused_parameters(load_params(), "cell") == []
    assert unused_parameters(load_params(base="monolayer"), "monolayer") == []
    assert unused_parameters(load_params({"fibres.junction.a": 1.0}), "cell") == [
        "fibres.junction.a"
    ]
    with pytest.raises(ParameterError, match="model"):
        unused_parameters(load_params(), "tissue")


@pytest.mark.parametrize("name", ["huvec.toml", "fibroblast.toml"])
def test_shipped_cell_inputs_build_without_warnings(name):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        endothelial_cell(params=INPUTS / name, seed=0)
        endothelial_cell(params=str(INPUTS / name), seed=1)


def test_shipped_defaults_build_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        endothelial_cell(seed=0)
        endothelial_cell(params=default_input_path("huvec"), seed=0)
        monolayer(**TINY_LAYER, seed=0)


def test_shipped_monolayer_input_builds_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        monolayer(**TINY_LAYER, params=INPUTS / "monolayer.toml", seed=0)
        monolayer(**TINY_LAYER, params=default_input_path("monolayer"), seed=1)


@pytest.mark.parametrize("seed", [-1, 1.5, "1", True])
def test_bad_seeds_of_markers_tfm_and_cov(seed):
    from cellase.experiment.case import apply_cov
    from cellase.tfm import random_markers, virtual_tfm

    with pytest.raises(ParameterError, match="seed = "):
        random_markers((0, 0, 5, 5), seed=seed)
    with pytest.raises(ParameterError, match="seed = "):
        virtual_tfm(object(), seed=seed)  # checked before the result is looked at
    with pytest.raises(ParameterError, match="seed = "):
        apply_cov(endothelial_cell(seed=1), {"cortex": 0.3}, seed=seed)


def test_lammps_minimize_refuses_an_infinite_fmax():
    from cellase.calculators import LammpsCalculator

    with pytest.raises(ParameterError, match="fmax = inf"):
        LammpsCalculator().minimize(endothelial_cell(seed=1), fmax=math.inf)
