"""The tutorials run, and their headline numbers stay what they were."""

import importlib.util
from pathlib import Path

import pytest

TUTORIALS = Path(__file__).resolve().parents[1] / "tutorials"


def load(name):
    spec = importlib.util.spec_from_file_location(name, TUTORIALS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_01_single_cell(tmp_path):
    out = load("01_single_cell").main(seed=1, out_dir=tmp_path)
    c = out["counts"]
    # regression numbers of the seed-1 HUVEC network (generator + default input)
    assert (c["n_nodes"], c["n_fa"], c["n_bonds"]) == (1110, 264, 1792)
    assert c["fibres"]["ventral_sf"] == 39 and c["fibres"]["perinuclear_sf"] == 10
    r0, r10 = out["results"][0.0], out["results"][0.1]
    for r in (r0, r10):
        assert r["residual"] < 1e-9
        assert r["net_force"] < 1e-9
        assert abs(r["net_torque"]) < 1e-7
        assert r["contractile_moment"] < 0  # the cell pulls its FAs inwards
    assert r0["mean_fa_force"] == pytest.approx(2.019, abs=1e-3)
    assert r10["mean_fa_force"] == pytest.approx(3.011, abs=1e-3)
    assert out["figure"].stat().st_size > 50_000
    for name in ("01_cell.h5", "01_relaxed_10.h5", "01_cell.data"):
        assert (tmp_path / name).is_file()
