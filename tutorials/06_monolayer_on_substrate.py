"""Tutorial 6 — a monolayer on its soft substrate: tractions, junction tensions, cell stresses.

Run it from the repository root::

    python tutorials/06_monolayer_on_substrate.py        # writes tutorial_output/06_*

What it shows
-------------
1. ``cellase.couple(monolayer, Layer(), load, method="krylov")``: the exact
   mechanical equilibrium of a discrete-network monolayer on the 100 µm
   elastomer layer, without the dense FA block — the substrate's compliance
   is applied by FFT (:class:`cellase.substrate.MeshCompliance`) and the
   coupled Newton steps are solved by GMRES on the FA loads
   (:mod:`cellase.coupling_krylov`). ``method="auto"`` (the default) picks it
   from 3,000 FAs on; here, at a size that runs in the tests, it is asked for,
   and checked against the dense monolithic path.
2. Three load cases: 0 %, 10 % equibiaxial and 20 % uniaxial along x
   (``cellase.Prestretch(uniaxial=0.2)``: the sheet contracts across,
   λ_y = 1/√1.2).
3. What a user gets out: the traction forces (the FA forces f_C, which
   balance: Σ f_C = 0), the tension of every junction and the stress of every
   cell from the network's own bond forces (:mod:`cellase.stress`), maps and
   histograms, all in one HDF5 file with the network.
4. Monolayer stress microscopy against that truth: the cells' stresses
   inferred from the tractions alone by the traction balance of a thin
   elastic sheet (:mod:`cellase.tfm.msm`, scikit-fem), compared cell by cell.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402

import cellase  # noqa: E402
from cellase import stress  # noqa: E402
from cellase.plot import (  # noqa: E402
    plot_cell_stress_map,
    plot_junction_tension_map,
    plot_stress_histograms,
    save_figure,
)
from cellase.substrate import Layer  # noqa: E402
from cellase.tfm import msm  # noqa: E402

AREA_PER_CELL = 1.0e6 / 203  # the reference's density: 203 cells per mm²


def main(seed: int = 0, out_dir: str | Path = "tutorial_output", n_cells: int = 3) -> dict:
    """Run the tutorial; return its headline numbers."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    layer = cellase.build.monolayer(n_cells=n_cells, area=n_cells * AREA_PER_CELL, seed=seed)
    info = cellase.summary(layer)
    print(f"{n_cells} cells: {info['n_nodes']} nodes, {info['n_fa']} FAs")

    loads = {
        "0 %": cellase.Prestretch(0.0),
        "10 %": cellase.Prestretch(0.1),
        "uniaxial 20 %": cellase.Prestretch(uniaxial=0.2),
    }
    results, cases, figures = {}, {}, []
    for name, load in loads.items():
        t0 = time.perf_counter()
        start = cellase.relax(layer, load, fmax=1e-7, warn=False)
        res = cellase.couple(layer, Layer(), load, method="krylov", start=start)
        st = stress.network_stresses(res)
        junctions = st.junctions
        cells = st.cells
        # the stress inferred from the tractions alone (FA forces spread on their patches)
        pos = res.atoms.positions[res.fa_indices, :2]
        inferred = msm.infer_stress(
            positions=pos,
            forces=res.fa_forces_cell,
            patch=(2.0, 1.0),
            domain=msm.sheet_outline(res.atoms),
            mesh_um=4.0,
        )
        cmp = msm.compare_stresses(cells, inferred.cell_means(cells.polygons))
        results[name] = {
            "R_cell": res.R_cell,
            "converged": res.converged,
            "steps": res.iterations,
            "gmres": res.extra["gmres_iterations"],
            "mean_fa_force": res.mean_fa_force,
            "net_fa_force": float(np.linalg.norm(res.fa_forces_cell.sum(axis=0))),
            "junction_tension_median": float(np.median(junctions.tension)),
            "mean_cell_stress": cells.mean_stress.copy(),
            "cell_stress": cells.stress.copy(),
            "inferred_mean_correlation": cmp.correlation["mean"],
            "inferred_mean_slope": cmp.slope["mean"],
            "seconds": time.perf_counter() - t0,
            "result": res,
        }
        cases[name] = st
        tag = name.replace(" ", "").replace("%", "pc")
        stress.write_stresses(out_dir / f"06_stresses_{tag}.h5", st, res.atoms)
        figures.append(save_figure(plot_cell_stress_map(cells), out_dir / f"06_cells_{tag}.png"))
        jmap = plot_junction_tension_map(res.atoms, junctions)
        figures.append(save_figure(jmap, out_dir / f"06_junctions_{tag}.png"))
        r = results[name]
        print(
            f"{name:>14}: R_cell {r['R_cell']:.1e} nN in {r['steps']} coupled steps "
            f"(GMRES {r['gmres']}), mean FA force {r['mean_fa_force']:.3f} nN, median "
            f"junction tension {r['junction_tension_median']:.3f} nN, mean cell stress "
            f"{np.round(r['mean_cell_stress'], 3).tolist()} nN/µm; MSM mean-stress "
            f"correlation {r['inferred_mean_correlation']:.2f}, slope "
            f"{r['inferred_mean_slope']:.2f} ({r['seconds']:.0f} s)"
        )
    figures.append(save_figure(plot_stress_histograms(cases), out_dir / "06_histograms.png"))

    # the dense monolithic path on the same start gives the same equilibrium
    res10 = results["10 %"]["result"]
    dense = cellase.couple(layer, Layer(), 0.1, method="monolithic", start=res10.start)
    diff = float(np.abs(dense.fa_forces_cell - res10.fa_forces_cell).max())
    print(f"10 %: Krylov vs dense monolithic FA forces differ by at most {diff:.1e} nN")
    return {"counts": info, "results": results, "dense_diff": diff, "figures": figures}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cells", type=int, default=3)
    ap.add_argument("--out", default="tutorial_output")
    a = ap.parse_args()
    main(seed=a.seed, out_dir=a.out, n_cells=a.cells)
