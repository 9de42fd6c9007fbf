"""Benchmark: the coupled cell–substrate equilibrium, monolithic against the reference LM.

For ``cellase.build.endothelial_cell(seed=1)`` (264 FAs) on each substrate
model (HalfSpace, Layer h = 100 µm, the linear FE block at h = 0.5 µm,
growth_distance = 1; with ``--nh`` also the neo-Hookean block, monolithic
only) and both load cases (ε_A = 0 and 0.1):

* ``cellase.couple(method="monolithic")`` to R_cell < 1e-6 nN;
* ``method="lm"`` (the reference's per-FA Levenberg–Marquardt, tangent
  Jacobians) for 10 and 50 iterations, without damping and with μ = 0.3;
  for the Layer also with finite-difference Jacobians (``jacobian="fd"``,
  μ = 0.3, 10 iterations).

Each substrate is bound once per load case (patches along the rigid-substrate
FA forces) and shared by the methods, so the times are those of the coupling
itself. Prints Markdown tables (R_cell, R_cell / R_0, iterations, wall time,
traction outputs) and writes ``benchmarks/coupling.png`` (R_cell against wall
time). First, on a small cell, the coupled linear and neo-Hookean FE blocks
side by side (``--nh-small-only``: that table alone, ~20 s); the same for
the default cell on the SPEC block (h = 0.5, g = 1) with ``--nh-cell-only``
(that table alone, ~25 min). About 15 min on 2 cores without ``--nh``.
"""

from __future__ import annotations

import argparse
import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"

import platform  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import cellase  # noqa: E402
from cellase.substrate import FEBlock, HalfSpace, Layer  # noqa: E402
from cellase.tfm import virtual_tfm  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))


def _small_cell_params() -> dict:
    """The tests' TINY network (~160 nodes, 9 FAs; one definition, in tests/networks.py)."""
    import sys

    sys.path.insert(0, os.path.join(HERE, os.pardir, "tests"))
    from networks import TINY

    return TINY


def neo_hookean_coupled(cell, title: str, **kw) -> None:
    """Coupled linear vs neo-Hookean FE block (``FEBlock(**kw)``) for one cell, both load cases."""
    print(f"## Linear vs neo-Hookean block, coupled ({title})\n")
    print(
        "| ε_A | outer iterations | NH wall [s] | linear wall [s] | mean abs(f) linear [nN] | "
        "mean abs(f) NH [nN] | ‖Δu‖ / ‖u_lin‖ | ‖Δf_C‖ / ‖f_C,lin‖ | median per-FA abs(Δf_C) / "
        "abs(f_C) | max abs(u_lin) [µm] | Δε_A direct, linear / NH | "
        "R_cell history (NH) [nN] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for eps in (0.0, 0.1):
        lin = cellase.couple(cell, FEBlock(**kw), eps)
        nh = cellase.couple(cell, FEBlock(material="neo-hookean", **kw), eps)
        du = np.linalg.norm(nh.fa_displacements - lin.fa_displacements)
        df = np.linalg.norm(nh.fa_forces_cell - lin.fa_forces_cell)
        per_fa = np.linalg.norm(nh.fa_forces_cell - lin.fa_forces_cell, axis=1) / np.linalg.norm(
            lin.fa_forces_cell, axis=1
        )
        # the TFM measure from the exact surface fields (no images)
        d_lin, d_nh = (
            virtual_tfm(r, images=False, traction=False).delta_eps_A_direct for r in (lin, nh)
        )
        print(
            f"| {eps:g} | {nh.iterations} | {nh.wall_time:.1f} | {lin.wall_time:.1f} | "
            f"{lin.mean_fa_force:.3f} | {nh.mean_fa_force:.3f} | "
            f"{du / np.linalg.norm(lin.fa_displacements):.4f} | "
            f"{df / np.linalg.norm(lin.fa_forces_cell):.4f} | {np.median(per_fa):.4f} | "
            f"{np.linalg.norm(lin.fa_displacements, axis=1).max():.3f} | "
            f"{d_lin:.4f} / {d_nh:.4f} | " + " → ".join(f"{h:.2g}" for h in nh.history) + " |",
            flush=True,
        )
    print()


def models(nh: bool) -> dict:
    out = {
        "HalfSpace": HalfSpace(),
        "Layer h = 100 µm": Layer(),
        "FEBlock linear h = 0.5": FEBlock(h=0.5, growth_distance=1.0),
    }
    if nh:
        out["FEBlock neo-Hookean h = 0.5"] = FEBlock(
            h=0.5, growth_distance=1.0, material="neo-hookean"
        )
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--nh", action="store_true", help="also the neo-Hookean block (slow)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument(
        "--nh-small-only", action="store_true", help="only the small-cell neo-Hookean table"
    )
    ap.add_argument("--plot", default=os.path.join(HERE, "coupling.png"))
    ap.add_argument(
        "--nh-cell-only", action="store_true",
        help="only the default cell's neo-Hookean table (SPEC block, h = 0.5, g = 1; ~25 min)",
    )  # fmt: skip
    args = ap.parse_args(argv)
    if args.nh_cell_only:
        cell = cellase.build.endothelial_cell(seed=args.seed)
        n_fa = int(cell.arrays["fa"].sum())
        title = f"endothelial_cell(seed={args.seed}), {n_fa} FAs, SPEC block, h = 0.5, g = 1"
        neo_hookean_coupled(cell, title, h=0.5, growth_distance=1.0)
        return
    small = cellase.build.endothelial_cell(params=_small_cell_params(), seed=2)
    neo_hookean_coupled(
        small, "small cell, 9 FAs, 80 × 80 × 20 µm block",
        size=80.0, thickness=20.0, h=0.5, growth_distance=1.0,
    )  # fmt: skip
    if args.nh_small_only:
        return
    cell = cellase.build.endothelial_cell(seed=args.seed)
    n_fa = int(cell.arrays["fa"].sum())
    print(f"# Coupling — endothelial_cell(seed={args.seed}), {len(cell)} nodes, {n_fa} FAs\n")
    print(f"Python {platform.python_version()}, 1 BLAS thread, {os.cpu_count()} cores.\n")
    rows, curves = [], []
    for name, model in models(args.nh).items():
        for eps in (0.0, 0.1):
            rigid = cellase.relax(cell, eps, fmax=1e-7)
            fa = cell.arrays["reference"][rigid.fa_indices, :2]
            t0 = time.perf_counter()
            sub = model.bind(fa, rigid.fa_forces, eps)
            t_bind = time.perf_counter() - t0
            runs = [("monolithic", {})]
            if sub.linear:
                for damping in (0.0, 0.3):
                    runs += [
                        ("lm", {"max_iter": 10, "damping": damping}),
                        ("lm", {"max_iter": 50, "damping": damping}),
                    ]
                if name.startswith("Layer"):
                    runs.append(("lm", {"max_iter": 10, "jacobian": "fd", "damping": 0.3}))
            for method, kw in runs:
                res = cellase.couple(cell, sub, eps, method=method, **kw)
                label = method
                if method == "lm":
                    label = f"lm {kw['max_iter']}, μ = {kw['damping']:g}"
                    if kw.get("jacobian") == "fd":
                        label += ", fd"
                rows.append((name, eps, label, res, t_bind))
                curves.append((name, eps, label, res.history_time, res.history))
                print(f"  {name}, {eps:g}, {label}: {res}", flush=True)

    print("\n## R_cell and cost\n")
    print(
        "| substrate | ε_A | method | iterations | R_0 [nN] | R_cell [nN] | R_cell / R_0 | "
        "wall [s] | bind [s] | mean abs(f) [nN] | contractile moment [nN·µm] | "
        "strain energy [fJ] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, eps, label, r, t_bind in rows:
        print(
            f"| {name} | {eps:g} | {label} | {r.iterations} | {r.history[0]:.2f} | "
            f"{r.R_cell:.2e} | {r.R_cell / r.history[0]:.2e} | {r.wall_time:.1f} | "
            f"{t_bind:.1f} | {r.mean_fa_force:.3f} | {r.contractile_moment:.0f} | "
            f"{r.strain_energy:.2f} |"
        )
    print("\n## What LM leaves behind (difference from the monolithic state)\n")
    print("| substrate | ε_A | method | max abs(Δu) [µm] | ‖Δf_C‖ / ‖f_C‖ | Δ mean abs(f) |")
    print("|---|---|---|---|---|---|")
    ref = {(n, e): r for n, e, lab, r, _ in rows if lab == "monolithic"}
    for name, eps, label, r, _ in rows:
        if label == "monolithic":
            continue
        m = ref[(name, eps)]
        du = np.abs(r.fa_displacements - m.fa_displacements).max()
        df = np.linalg.norm(r.fa_forces_cell - m.fa_forces_cell) / np.linalg.norm(m.fa_forces_cell)
        print(
            f"| {name} | {eps:g} | {label} | {du:.3f} | {df:.3f} | "
            f"{(r.mean_fa_force - m.mean_fa_force) / m.mean_fa_force:+.3f} |"
        )
    if args.plot:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        names = list(dict.fromkeys(c[0] for c in curves))
        fig, axes = plt.subplots(2, len(names), figsize=(4.2 * len(names), 6.5), squeeze=False)
        for i, eps in enumerate((0.0, 0.1)):
            for j, name in enumerate(names):
                ax = axes[i, j]
                for n, e, label, t, hist in curves:
                    if n == name and e == eps and not label.startswith("lm 10,"):
                        ax.semilogy(t, hist, ".-", label=label, ms=3)
                ax.axhline(1e-6, color="0.6", lw=0.8, ls="--")
                ax.set_title(f"{name}, ε_A = {eps:g}", fontsize=9)
                ax.set_xlabel("wall time [s]")
                ax.set_ylabel("R_cell [nN]")
                ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(args.plot, dpi=120)
        print(f"\nPlot: {os.path.relpath(args.plot, HERE)}")


if __name__ == "__main__":
    main()
