"""The tutorials run, and their headline numbers stay what they were."""

import importlib.util
from pathlib import Path

import numpy as np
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
    assert (c["n_nodes"], c["n_fa"], c["n_bonds"]) == (2323, 281, 3689)
    assert c["fibres"]["ventral_sf"] == 37 and c["fibres"]["perinuclear_sf"] == 18
    r0, r10 = out["results"][0.0], out["results"][0.1]
    for r in (r0, r10):
        assert r["residual"] < 1e-9
        # bond forces cancel in pairs: the FA forces balance the free-node residual,
        # whose sum is at most sqrt(n_free) times its 2-norm
        assert r["net_force"] <= np.sqrt(c["n_nodes"] - c["n_fa"]) * r["residual"]
        assert abs(r["net_torque"]) < 1e-7
        assert r["contractile_moment"] < 0  # the cell pulls its FAs inwards
    assert r0["mean_fa_force"] == pytest.approx(1.952, abs=1e-3)
    assert r10["mean_fa_force"] == pytest.approx(3.037, abs=1e-3)
    assert out["figure"].stat().st_size > 50_000
    for name in ("01_cell.h5", "01_relaxed_10.h5", "01_cell.data"):
        assert (tmp_path / name).is_file()


@pytest.mark.filterwarnings("ignore:DCDReader currently makes independent timesteps")
def test_02_monolayer(tmp_path):
    pytest.importorskip("MDAnalysis")
    out = load("02_monolayer").main(seed=0, out_dir=tmp_path, n_cells=2, interval=2)
    c = out["counts"]
    # regression numbers of the seed-0 two-cell monolayer (generator + default input)
    assert (c["n_nodes"], c["n_fa"], c["n_bonds"], c["n_cells"]) == (3913, 457, 6310, 2)
    assert out["n_junctions"] == c["bonds"]["junction"] == 62
    assert out["n_mda_bonds"] == 6309  # MDAnalysis merges the one doubled perinuclear pair
    assert out["converged"] and out["residual"] < 1e-3
    assert out["net_fa_force"] < 1e-3
    assert out["mean_fa_force"] == pytest.approx(2.1644, abs=1e-3)
    # the trajectory: step 0, every 2nd step, and the final state once
    n = out["n_iter"]
    assert out["steps"] == sorted(set(range(0, n, 2)) | {n})
    assert out["n_frames"] == len(out["steps"]) == len(out["junction_strain"])
    # junctions start at their generated length and stretch as the cells contract
    j = out["junction_strain"]
    assert np.all(np.abs(j[0]) < 1e-5)
    assert j[-1, 1] == pytest.approx(0.03020, abs=1e-4)  # median; Newton and LBFGS agree
    assert (j[-1, 0], j[-1, 2]) == pytest.approx((0.01464, 0.03712), abs=1e-4)  # quartiles
    assert np.mean(out["final_junction_strain"] > 0) > 0.9
    s = out["stretch"]
    assert np.allclose(s["ventral_sf"], 1 / 0.81, rtol=1e-6)  # FA to FA: held at r0 = r_a / a
    assert s["cortex"][0, 1] == pytest.approx(1 / 0.95, rel=1e-6)
    assert s["cortex"][-1, 1] == pytest.approx(1.0456, abs=1e-3)
    for p in (*out["figures"], *out["trajectory"]):
        assert p.is_file() and p.stat().st_size > 0
    assert out["figures"][0].stat().st_size > 100_000
    assert out["trajectory"][1].stat().st_size == 92 + 252 + 12 + out["n_frames"] * 3 * (
        4 * 3913 + 8
    )


def test_03_virtual_tfm(tmp_path):
    from networks import SMALL

    out = load("03_virtual_tfm").main(seed=1, out_dir=tmp_path, overrides=SMALL, marker_sets=2)
    r0, r10 = out["results"][0.0], out["results"][0.1]
    for r in (r0, r10):
        assert r["R_cell"] < 1e-6
        # the image pipeline reproduces the directly projected field's measure: the robust
        # measure closely, the 4-bin rule (its bins between min and max) less so
        assert r["delta_eps_A_robust"] == pytest.approx(r["delta_eps_A_robust_direct"], abs=1.2e-3)
        assert r["delta_eps_A"] == pytest.approx(r["delta_eps_A_direct"], abs=2.5e-3)
        assert max(r["registration_error_um"]) < 0.02
    # regression numbers of the seed-1 small cell (generator, coupling, projection)
    assert r0["mean_fa_force"] == pytest.approx(1.8204, abs=1e-3)
    assert r10["mean_fa_force"] == pytest.approx(3.3589, abs=1e-3)
    assert r0["delta_eps_A_direct"] == pytest.approx(0.01033, abs=2e-4)
    assert r10["delta_eps_A_direct"] == pytest.approx(0.01980, abs=2e-4)
    assert r0["delta_eps_A_robust_direct"] == pytest.approx(0.00921, abs=2e-4)
    assert r10["delta_eps_A_robust_direct"] == pytest.approx(0.01853, abs=2e-4)
    assert out["figure"].stat().st_size > 100_000
    from cellase.tfm.images import load_image

    img = load_image(tmp_path / "03_deformed_10.tif")
    assert img.dtype == np.uint16 and img.max() == 65535 and img.ndim == 2


def test_04_sensitivity(tmp_path):
    from networks import SMALL

    out = load("04_sensitivity").main(
        out_dir=tmp_path, cells=2, overrides=SMALL, workers=1, images=False
    )
    rows = {r["variant"]: r for r in out["summary"].rows}
    assert list(rows) == ["control", "rep1", "rep4", "rep6"]
    assert all(r["n"] == 2 for r in rows.values())
    # regression numbers (direct Δε_A of the two small cells); stiffer cortex and
    # more activated ventral SFs both raise the contraction measure
    assert rows["control"]["delta_eps_A_direct"] == pytest.approx(0.00976, abs=2e-4)
    assert rows["rep1"]["relative_direct"] == pytest.approx(0.072, abs=0.01)
    assert rows["rep4"]["relative_direct"] == pytest.approx(0.217, abs=0.02)
    assert [r["delta_eps_A_direct"] for r in out["loaded"].rows] == [
        r["delta_eps_A_direct"] for r in out["summary"].rows
    ]
    assert out["figure"].stat().st_size > 10_000


def test_05_measure_experiment(tmp_path):
    from networks import SMALL

    out = load("05_measure_experiment").main(seed=1, out_dir=tmp_path, overrides=SMALL, cells=2)
    h0, h10 = out["by_hand"]["0"], out["by_hand"]["10"]
    for h in (h0, h10):
        assert h["drift_error_px"] < 0.05  # the applied (3.2, −1.7) px and 0.1° recovered
        assert h["drift_angle_deg"] == pytest.approx(0.1, abs=0.01)
        assert h["delta_eps_A_robust"] == pytest.approx(h["delta_eps_A_robust_true"], abs=2e-3)
        assert h["knot_spacing_um"] == pytest.approx(15.03, abs=0.01)
    assert h10["global_stretch"] == pytest.approx(0.10, abs=0.003)  # the pre-stretch
    assert abs(h0["global_stretch"]) < 0.003
    # the batch through the CLI measured both cells, both load cases, and compare read it
    for eps in (0.0, 0.1):
        assert len(out["measured"][eps]) == len(out["simulation"][eps]) == 2
        row = out["comparison"][eps]
        assert row["n_sim"] == row["n_exp"] == 2
        # the same cells: simulation and degraded "experiment" differ by the imaging only
        assert abs(row["difference"]) < 3e-3
    assert out["by_hand"]["0"]["delta_eps_A"] == pytest.approx(out["measured"][0.0][0], abs=1e-12)
    assert out["figure"].stat().st_size > 10_000
    assert "cell_00/reference.tif" in out["files"] and "cell_01/outline.roi" in out["files"]


def test_06_monolayer_on_substrate(tmp_path):
    out = load("06_monolayer_on_substrate").main(seed=0, out_dir=tmp_path, n_cells=3)
    c = out["counts"]
    assert (c["n_nodes"], c["n_fa"]) == (5743, 700)
    r = out["results"]
    for case in r.values():
        assert case["converged"] and case["R_cell"] < 1e-6
        assert case["net_fa_force"] < 1e-6  # the network's forces are internal
        assert np.all(case["mean_cell_stress"] > 0)  # contractile cells are in tension
    # regression numbers of the seed-0 three-cell monolayer on the 100 µm Layer
    assert r["0 %"]["mean_fa_force"] == pytest.approx(1.549, abs=1e-3)
    assert r["10 %"]["mean_fa_force"] == pytest.approx(2.137, abs=1e-3)
    assert r["uniaxial 20 %"]["mean_fa_force"] == pytest.approx(2.482, abs=1e-3)
    # stretching adds tension; the uniaxial stretch along x makes the cells' σ_xx > σ_yy
    assert np.all(r["10 %"]["mean_cell_stress"] > r["0 %"]["mean_cell_stress"])
    s = r["uniaxial 20 %"]["cell_stress"]
    assert np.all(s[:, 0, 0] > s[:, 1, 1])
    assert out["dense_diff"] < 1e-6  # the matrix-free path and the dense one agree
    for p in out["figures"]:
        assert p.is_file() and p.stat().st_size > 10_000
    assert len(list(tmp_path.glob("06_stresses_*.h5"))) == 3
