"""Tutorial 3 — virtual traction force microscopy of one cell, end to end.

Run it from the repository root::

    python tutorials/03_virtual_tfm.py            # writes tutorial_output/03_*

What it shows
-------------
1. ``cellase.couple`` puts a HUVEC network on the default substrate (a
   100 µm elastic layer, ``cellase.substrate.Layer``) at 0 % and 10 % area
   strain and balances cell and substrate forces at every FA.
2. ``cellase.tfm.virtual_tfm`` replays the lab's analysis: random markers on
   the substrate, a reference and a deformed image (9 px spots at
   0.229 µm/px), elastic B-spline registration 1 → 2 → 4 → 8 intervals, the
   area strain ε_A = det F − 1, the regions under and around the cell and the
   4-bin rule: Δε_A = around − under, from three marker sets. The direct
   Δε_A projects the exact substrate field onto the same 8 × 8 B-spline
   basis (no images), so the difference between the two is what the image
   pipeline itself changes.
3. FTTC of the registered field recovers the cell's strain energy and
   contractile moment, compared with the true FA forces.
4. The figures: the relaxed network over its outline, a marker overlay, the
   two strain maps with the regions hatched, and the 4-bin histograms; the
   marker images of the first set as 16-bit TIFFs (``03_reference_00.tif``,
   ``03_deformed_00.tif``, … ``_10``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import cellase  # noqa: E402
from cellase.plot import (  # noqa: E402
    plot_bins,
    plot_markers,
    plot_network,
    plot_strain_map,
    save_figure,
)
from cellase.tfm import virtual_tfm  # noqa: E402
from cellase.tfm.images import save_image  # noqa: E402


def main(
    seed: int = 1,
    out_dir: str | Path = "tutorial_output",
    overrides: dict | None = None,
    marker_sets: int = 3,
) -> dict:
    """Run the tutorial; return its headline numbers (``overrides``: input overrides)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cell = cellase.build.endothelial_cell(params=overrides, seed=seed)
    print(cellase.topology.format_summary(cellase.summary(cell)))
    substrate = cellase.substrate.Layer()

    results = {}
    fig, axes = plt.subplots(2, 5, figsize=(30, 11))
    for row, eps in zip(axes, (0.0, 0.1), strict=True):
        coupled = cellase.couple(cell, substrate, area_strain=eps)
        tfm = virtual_tfm(coupled, seed=seed, marker_sets=marker_sets, keep_images=True)
        results[eps] = {
            "R_cell": coupled.R_cell,
            "mean_fa_force": coupled.mean_fa_force,
            "delta_eps_A": tfm.delta_eps_A,
            "delta_eps_A_sets": tfm.delta_eps_A_sets,
            "delta_eps_A_direct": tfm.delta_eps_A_direct,
            "delta_eps_A_robust": tfm.delta_eps_A_robust,
            "delta_eps_A_robust_direct": tfm.delta_eps_A_robust_direct,
            "registration_error_um": tfm.registration_error_um,
            "traction": tfm.traction.as_dict(),
            "timings": tfm.timings,
        }
        print(
            f"{eps:4.0%}: R_cell {coupled.R_cell:.1e} nN, mean FA force "
            f"{coupled.mean_fa_force:.3f} nN; Δε_A images {tfm.delta_eps_A:.4f} "
            f"(sets {np.round(tfm.delta_eps_A_sets, 4).tolist()}), direct "
            f"{tfm.delta_eps_A_direct:.4f}; robust measure: images "
            f"{tfm.delta_eps_A_robust:.4f}, direct {tfm.delta_eps_A_robust_direct:.4f}"
        )
        t = tfm.traction
        print(
            f"      FTTC/true: strain energy {t.strain_energy_ratio:.2f}, contractile "
            f"moment {t.contractile_moment_ratio:.2f}, total force {t.total_force_ratio:.2f}"
        )
        tag = f"{round(100 * eps):02d}"
        for name, image in zip(("reference", "deformed"), tfm.images, strict=True):
            save_image(out / f"03_{name}_{tag}.tif", image)  # 16-bit grey-scale TIFF
        plot_network(
            coupled.atoms,
            ax=row[0],
            reference=True,
            legend=False,
            title=f"{eps:.0%}: relaxed on the substrate (dashed: reference)",
        )
        k = int(np.argmax(np.linalg.norm(coupled.fa_displacements, axis=1)))
        cx, cy = coupled.substrate.positions[k]
        plot_markers(
            tfm.markers,
            tfm.markers_deformed,
            window=(cx - 8, cx + 8, cy - 8, cy + 8),
            ax=row[1],
            title="markers: reference → deformed",
        )
        r = tfm.regions
        for ax, eps_map, label in (
            (row[2], tfm.strain_images, "images"),
            (row[3], tfm.strain_direct, "direct"),
        ):
            plot_strain_map(
                eps_map,
                tfm.fov.extent_um,
                r.outline,
                r.vicinity,
                ax=ax,
                centre=tfm.direct.around.value,
                title=f"ε_A ({label})",
            )
        first = tfm.measures[0]
        bins = {
            f"{region} ({source})": (b.edges, b.counts, b.value)
            for source, m in (("images", first), ("direct", tfm.direct))
            for region, b in (("under", m.under), ("around", m.around))
        }
        plot_bins(
            bins,
            ax=row[4],
            title=f"4 bins: Δε_A {first.delta:.4f} (images, set 1), "
            f"{tfm.direct.delta:.4f} (direct)",
        )
    figure = save_figure(fig, out / "03_virtual_tfm.png")
    plt.close(fig)
    print(f"figure: {figure}")
    return {"results": results, "figure": figure}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", default="tutorial_output")
    a = ap.parse_args()
    main(seed=a.seed, out_dir=a.out)
