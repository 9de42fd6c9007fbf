"""Benchmark: the substrate models' cost and how far apart they are (SPEC §5, issue 5).

For the FA set of ``cellase.build.endothelial_cell(seed=1)`` (patch major
axes along the FA forces of the rigid-substrate relaxation), each model
(:class:`cellase.substrate.HalfSpace`, :class:`cellase.substrate.Layer` with
h = 100 µm, and a 10 mm layer as a convergence check):

1. time to build the dense FA compliance G and the stiffness K = G⁻¹
   (the Layer's one-off kernel table is timed separately: it is cached per ν);
2. time to evaluate the surface displacement on a 512 × 512 grid covering
   the cell (bounding box of its nodes + 10 µm);
3. FA displacements under the cell's FA loads, ``u = G f`` with ``f`` the
   force the relaxed network exerts on its FAs (``cellase.relax(cell,
   0.0).fa_forces``; the substrate pushes back with −f), and the difference
   of each model from the h = 100 µm layer (the SPEC block's thickness) —
   the FE block, when it exists, becomes the reference.

Printed as Markdown tables. Run ``python benchmarks/substrates.py`` (about a
minute on 2 cores).
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # modest CPU use; timings of one core

import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import cellase  # noqa: E402
from cellase.substrate import HalfSpace, Layer, analytic  # noqa: E402


def timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def main() -> None:
    cell = cellase.build.endothelial_cell(seed=1)
    fa = cell.positions[cell.arrays["fa"], :2]
    res = cellase.relax(cell, 0.0)
    loads = res.fa_forces  # force on the substrate at each FA [nN]
    lo = cell.positions[:, :2].min(axis=0) - 10.0
    hi = cell.positions[:, :2].max(axis=0) + 10.0
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 512), np.linspace(lo[1], hi[1], 512))
    grid = np.stack([gx, gy], axis=-1)

    print(f"# Substrate models — endothelial_cell(seed=1), {len(fa)} FAs\n")
    print(
        f"Python {platform.python_version()}, numpy {np.__version__}, 1 BLAS thread; "
        f"grid 512 × 512 over {hi[0] - lo[0]:.0f} × {hi[1] - lo[1]:.0f} µm "
        f"({(hi[0] - lo[0]) / 511:.3f} µm spacing); FA loads: mean |f| = "
        f"{np.linalg.norm(loads, axis=1).mean():.2f} nN, max {np.abs(loads).max():.2f} nN.\n"
    )

    _, t_table = timed(analytic._layer_table, Layer().nu)
    _, t_uniform = timed(analytic._layer_uniform, Layer().nu)
    models = {
        "HalfSpace": HalfSpace(),
        "Layer h = 100 µm": Layer(thickness=100.0),
        "Layer h = 10 mm": Layer(thickness=1e4),
    }
    rows = {}
    for name, model in models.items():
        sub = model.bind(fa, orientations=loads)
        g, t_g = timed(sub.compliance)
        k, t_k = timed(sub.stiffness)
        field, t_field = timed(sub.surface_displacement, grid, loads)
        ev = np.linalg.eigvalsh(g)
        u = sub.fa_displacements(loads)
        rows[name] = dict(t_g=t_g, t_k=t_k, t_field=t_field, ev=ev, u=u, field=field, k=k)

    print("## Cost\n")
    print("| model | build G [s] | K = G⁻¹ (Cholesky) [s] | 512² surface field [s] | "
          "eig(G) min / max [µm/nN] | self stiffness diag(K) median [nN/µm] |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        print(
            f"| {name} | {r['t_g']:.2f} | {r['t_k']:.3f} | {r['t_field']:.1f} | "
            f"{r['ev'].min():.4f} / {r['ev'].max():.3f} | {np.median(np.diag(r['k'])):.2f} |"
        )
    print(
        f"\nLayer kernel table (once per ν, cached): {t_table:.2f} s spline + "
        f"{t_uniform:.2f} s uniform lookup table.\n"
    )

    ref = rows["Layer h = 100 µm"]
    print("## FA displacements under the cell's loads, against Layer h = 100 µm\n")
    print("| model | mean abs(u) [µm] | max abs(u) [µm] | max abs(Δu) [µm] | "
          "‖Δu‖ / ‖u_ref‖ | max abs(Δ field) on the grid [µm] |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        du = r["u"] - ref["u"]
        mag = np.linalg.norm(r["u"], axis=1)
        dfield = np.linalg.norm(r["field"] - ref["field"], axis=-1).max()
        print(
            f"| {name} | {mag.mean():.4f} | {mag.max():.4f} | "
            f"{np.linalg.norm(du, axis=1).max():.2e} | "
            f"{np.linalg.norm(du) / np.linalg.norm(ref['u']):.2e} | {dfield:.2e} |"
        )


if __name__ == "__main__":
    main()
