"""Tutorial 1 — one endothelial cell: build, relax at 0 % and 10 %, save, draw.

Run it from the repository root::

    python tutorials/01_single_cell.py            # writes tutorial_output/01_*

What it shows
-------------
1. ``cellase.build.endothelial_cell`` makes the discrete network of SPEC §1
   (membrane, nucleus, nuclear actin, cortex, FAs, ventral and perinuclear
   stress fibres) from the shipped HUVEC input; ``cellase.summary`` counts it.
2. ``cellase.relax`` switches the activation on, holds the FAs at their
   prescribed displacement (0 % and 10 % equibiaxial substrate area strain)
   and relaxes the rest with the sparse Newton solver to 1e-9 nN.
3. The FA forces balance (net force and torque vanish) and grow with the
   substrate stretch.
4. ``cellase.io`` saves the networks (HDF5, bit-for-bit) and a LAMMPS data
   file that MDAnalysis and LAMMPS read; ``cellase.plot`` draws the relaxed
   networks over their reference outline.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import cellase  # noqa: E402
from cellase.plot import plot_network, save_figure  # noqa: E402


def main(seed: int = 1, out_dir: str | Path = "tutorial_output", fmax: float = 1e-9) -> dict:
    """Run the tutorial; return its headline numbers."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cell = cellase.build.endothelial_cell(seed=seed)
    counts = cellase.summary(cell)
    print(cellase.topology.format_summary(counts))

    results = {}
    for eps in (0.0, 0.1):
        res = cellase.relax(cell, area_strain=eps, fmax=fmax)
        f = res.fa_forces
        x = res.atoms.positions[res.fa_indices, :2]
        results[eps] = {
            "residual": res.residual,
            "n_iter": res.n_iter,
            "mean_fa_force": res.mean_fa_force,
            "net_force": float(np.linalg.norm(f.sum(axis=0))),
            "net_torque": float(np.sum(x[:, 0] * f[:, 1] - x[:, 1] * f[:, 0])),
            "contractile_moment": float(np.sum(x * f)),  # trace of Σ x ⊗ f [nN·µm]
            "atoms": res.atoms,
        }
        print(
            f"{eps:4.0%} area strain: residual {res.residual:.1e} nN after {res.n_iter} Newton "
            f"steps ({res.wall_time:.2f} s); mean FA force {res.mean_fa_force:.3f} nN"
        )

    cellase.io.write(out / "01_cell.h5", cell)
    cellase.io.write(out / "01_relaxed_10.h5", results[0.1]["atoms"])
    cellase.io.write_lammps_data(out / "01_cell.data", cell)
    assert cellase.io.read(out / "01_cell.h5").positions.tobytes() == cell.positions.tobytes()

    fig, axes = plt.subplots(1, 2, figsize=(13, 6), constrained_layout=True)
    for ax, eps in zip(axes, (0.0, 0.1), strict=True):
        plot_network(
            results[eps]["atoms"],
            ax=ax,
            reference=True,
            legend=eps == 0.1,
            title=f"relaxed at {eps:.0%} area strain (dashed: reference outline)",
        )
    figure = save_figure(fig, out / "01_single_cell.png")
    plt.close(fig)
    print(f"figure: {figure}")
    return {"counts": counts, "results": results, "figure": figure}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default="tutorial_output")
    a = ap.parse_args()
    main(seed=a.seed, out_dir=a.out)
