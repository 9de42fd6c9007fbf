"""Benchmark: virtual TFM — cost of each stage against what it changes in Δε_A.

For ``cellase.build.endothelial_cell(seed=0)`` coupled to the default
substrate (``Layer``, 100 µm) at ε_A = 0 and 0.1:

1. **Direct projection stride**: the exact field sampled every 1, 2, 4, 8
   pixels and projected onto the 8 × 8 B-spline basis — wall time and Δε_A
   (the stride-1 value is the reference).
2. **Marker density**: 0.1 … 1.0 markers/µm² — Δε_A from the images (mean of
   3 marker sets), its spread over the sets, the difference from the direct
   Δε_A, the registration's RMS distance from the 8 × 8 projection of the
   exact field, and the time per registration.
3. **Stage breakdown** of the default experiment (what ``cellase tfm`` runs
   per cell and load case): couple, regions, direct, images, registration,
   traction recovery; and the FTTC recovery ratios.

Prints Markdown tables. ``--quick``: one load case, fewer densities (~2 min).
About 6 min on 2 cores in full.
"""

from __future__ import annotations

import argparse
import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"

import platform  # noqa: E402
import statistics  # noqa: E402
import time  # noqa: E402

import cellase  # noqa: E402
from cellase.tfm import virtual_tfm  # noqa: E402


def stride_table(res, eps: float) -> None:
    rows = []
    for stride in (1, 2, 4, 8):
        t = time.perf_counter()
        tfm = virtual_tfm(res, images=False, direct_stride=stride)
        rows.append((stride, time.perf_counter() - t, tfm.delta_eps_A_direct))
    ref = rows[0][2]
    for stride, dt, d in rows:
        print(f"| {eps:g} | {stride} | {dt:.2f} | {d:.5f} | {abs(d - ref):.1e} |")


def density_table(res, eps: float, densities) -> None:
    direct = virtual_tfm(res, images=False, direct_stride=1).delta_eps_A_direct
    for rho in densities:
        tfm = virtual_tfm(res, density=rho, traction=False, direct_stride=4, seed=11)
        per_reg = tfm.timings["registration"] / len(tfm.measures)
        print(
            f"| {eps:g} | {rho:g} | {tfm.delta_eps_A:.5f} | {tfm.delta_eps_A_spread:.1e} | "
            f"{tfm.delta_eps_A - direct:+.1e} | {statistics.mean(tfm.registration_error_um):.4f} "
            f"| {per_reg:.2f} |"
        )


def breakdown(cell, eps: float) -> None:
    t = time.perf_counter()
    res = cellase.couple(cell, cellase.substrate.Layer(), area_strain=eps)
    t_couple = time.perf_counter() - t
    tfm = virtual_tfm(res, seed=1)
    tm = tfm.timings
    total = t_couple + sum(tm.values())
    tr = tfm.traction
    print(
        f"| {eps:g} | {t_couple:.1f} | {tm['regions']:.2f} | {tm['direct']:.2f} | "
        f"{tm['images']:.2f} | {tm['registration']:.1f} | {tm['traction']:.2f} | {total:.1f} | "
        f"{tr.strain_energy_ratio:.2f} | {tr.contractile_moment_ratio:.2f} | "
        f"{tr.total_force_ratio:.2f} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one load case, fewer densities")
    args = ap.parse_args()
    cases = (0.0,) if args.quick else (0.0, 0.1)
    densities = (0.1, 0.25, 0.5) if args.quick else (0.1, 0.25, 0.5, 1.0)
    print(f"# virtual TFM benchmark ({platform.node()}, {os.cpu_count()} cores)\n")
    cell = cellase.build.endothelial_cell(seed=0)
    coupled = {
        eps: cellase.couple(cell, cellase.substrate.Layer(), area_strain=eps) for eps in cases
    }
    fov = virtual_tfm(coupled[0.0], images=False).fov
    print(
        f"cell seed 0: {len(coupled[0.0].fa_indices)} FAs; field of view {fov.shape} px "
        f"({fov.size_um:.1f} µm)\n"
    )

    print("## Direct Δε_A: sampling stride of the exact field\n")
    print("| ε_A | stride [px] | wall [s] | Δε_A direct | abs diff from stride 1 |")
    print("|---|---|---|---|---|")
    for eps in cases:
        stride_table(coupled[eps], eps)

    print("\n## Images: marker density (3 marker sets, default registration)\n")
    print(
        "| ε_A | markers/µm² | Δε_A images | spread (max − min) | images − direct | "
        "RMS(u_reg − u_proj) [µm] | s / registration |"
    )
    print("|---|---|---|---|---|---|---|")
    for eps in cases:
        density_table(coupled[eps], eps, densities)

    print("\n## Stage breakdown of the default experiment (one cell, one load case) [s]\n")
    print(
        "| ε_A | couple | regions | direct | images | registration (3 sets) | traction | "
        "total | FTTC/true energy | FTTC/true moment | FTTC/true total force |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for eps in cases:
        breakdown(cell, eps)


if __name__ == "__main__":
    main()
