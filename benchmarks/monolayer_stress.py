"""MSM against the network's own cell stresses on a rigid substrate (issue 20, part 4).

    OPENBLAS_NUM_THREADS=1 python monolayer_stress.py --cells 100 --strain 0.0 --seed 3

Relaxes a monolayer (rigid substrate: the FA forces are the tractions), stores
its stresses beside it, then infers the stress from the FA forces alone
(cellase.tfm.msm) for several sheet assumptions and prints, per measure,
r / slope / ratio / RMS_rel of inferred against the network, cell by cell.
"""

from __future__ import annotations

import argparse
import time

import cellase
from cellase.build import monolayer
from cellase.stress import network_stresses, write_stresses
from cellase.tfm.msm import compare_stresses, fa_traction_field, infer_stress, sheet_outline

MEASURES = ("mean", "xx", "yy", "xy", "shear")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=20)
    ap.add_argument("--strain", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--store", default=None, help="write the stresses and network here (.h5)")
    a = ap.parse_args()
    t0 = time.perf_counter()
    layer = monolayer(n_cells=a.cells, area=a.cells * 4926.0, seed=a.seed, workers=1)
    res = cellase.relax(layer, area_strain=a.strain, fmax=1e-6)
    ns = network_stresses(res)
    print(f"{res}\nbuilt + relaxed + stresses in {time.perf_counter() - t0:.1f} s")
    if a.store:
        write_stresses(a.store, ns, res.atoms)
    cs = ns.cells
    print(
        f"network: mean stress {cs.mean_stress.mean():.3f} ± {cs.mean_stress.std():.3f} nN/µm, "
        f"max shear {cs.max_shear.mean():.3f} ± {cs.max_shear.std():.3f} nN/µm"
    )
    pos, f = res.atoms.positions[res.fa_indices, :2], res.fa_forces
    dom = sheet_outline(res.atoms)
    rows = [
        (f"patch, nu = {nu}, h = 4 um", dict(positions=pos, forces=f, patch=(2, 1), poisson=nu))
        for nu in (0.0, 0.3, 0.45, 0.5)
    ]
    rows += [
        (
            "patch, nu = 0.45, h = 4 um, E x 1000",
            dict(positions=pos, forces=f, patch=(2, 1), poisson=0.45, young=1000.0),
        )
    ]
    rows += [
        (
            f"patch, nu = 0.45, h = {h:g} um",
            dict(positions=pos, forces=f, patch=(2, 1), poisson=0.45, mesh_um=h),
        )
        for h in (8.0, 2.0)
    ]
    rows += [("points, nu = 0.45, h = 4 um", dict(positions=pos, forces=f, poisson=0.45))]
    rows += [
        (
            f"grid {px:g} um px, nu = 0.45, h = 4 um",
            dict(tractions=fa_traction_field(pos, f, px), poisson=0.45),
        )
        for px in (2.0, 1.0, 0.5)
    ]
    print("| sheet | " + " | ".join(MEASURES) + " | s |")
    for label, kw in rows:
        kw.setdefault("mesh_um", 4.0)
        t = time.perf_counter()
        ms = infer_stress(domain=dom, **kw)
        c = compare_stresses(cs, ms.cell_means(cs.polygons))
        cells_ = " | ".join(
            f"{c.correlation[m]:.3f} / {c.slope[m]:.2f} / "
            f"{c.ratio[m]:.3f} / {c.rms_relative[m]:.3f}"
            for m in MEASURES
        )
        print(f"| {label} | {cells_} | {time.perf_counter() - t:.1f} |", flush=True)


if __name__ == "__main__":
    main()
