"""Benchmark: monolayers on a soft substrate (issue 20) — the matrix-free FA compliance and
the Newton–Krylov coupled equilibrium.

1. ``validate`` (default part 1): :class:`cellase.substrate.MeshCompliance`
   against the dense FA compliance (``model.bind(...).compliance()``) on the FA
   sets of 1-, 5- and 20-cell monolayers (the reference's cell density, seed
   0), Layer (100 µm) and HalfSpace, at mesh spacings ξ/4 … ξ/8 (ξ = 6 µm)
   and interpolation orders 10–14 (:data:`MESHES`): largest
   FA-displacement error relative to the largest displacement, for
   random loads; set-up and one application against the dense assembly and
   one dense matrix–vector product.
2. ``couple`` (parts 2, 3, 5): ``cellase.couple(monolayer, Layer(), load)`` with
   ``method="krylov"`` on monolayers of ``--cells`` (default 5, 20, 203) cells
   for each of ``--loads`` (default ``0,0.1,u0.2``: equibiaxial ε_A, or
   ``uN`` for a uniaxial stretch N along x), each in a child process of its
   own (peak resident memory is that run's): the rigid start (relax to 0.1
   tol), binding the substrate (the operator's set-up), the coupled steps
   with their GMRES iterations and R_cell history, wall time, peak RSS; the
   junction tensions and cell stresses of the coupled state, and monolayer
   stress microscopy against them. Up to :data:`DENSE_CHECK_FA` FAs the
   Krylov answer's R_cell is evaluated with the dense substrate; up to
   ``--dense-max`` cells (default 5: at 20 cells the dense monolithic
   factorisation ran out of memory on 24 GB) the dense monolithic path is
   run on the same start and the two equilibria compared (FA forces, FA
   displacements, energy).

Run ``python benchmarks/monolayer_coupled.py`` (about 45 min on 2 cores;
``--quick``: 1- and 5-cell monolayers only, ~3 min). Run it with the
repository on ``PYTHONPATH`` (or cellase installed editable).
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from monolayer import AREA_PER_CELL, _child  # noqa: E402

XI = 6.0
#: The dense compliance (for the residual check) is formed up to this many FAs (20 cells:
#: ~5,000 FAs, 0.8 GB); the dense monolithic solve only up to --dense-max cells (its
#: factorisation with the dense FA block ran out of memory at 20 cells on 24 GB).
DENSE_CHECK_FA = 6000
#: Part 1's meshes: (ξ / h, interpolation order).
MESHES = ((4, 10), (5, 10), (6, 10), (8, 10), (4, 14), (5, 14), (6, 12), (6, 14))


def _build(n_cells: int, seed: int):
    from cellase.build import monolayer

    return monolayer(n_cells=n_cells, area=n_cells * AREA_PER_CELL, seed=seed)


def _fa_set(layer):
    from cellase.substrate import orientation_angles

    fa = np.flatnonzero(layer.arrays["fa"])
    pos = layer.arrays["reference"][fa, :2]
    return pos, orientation_angles(None, pos)


def validate(n_cells: int, seed: int) -> list[dict]:
    """Part 1 on one monolayer's FA set: rows of (model, spacing, error, times)."""
    from cellase.substrate import HalfSpace, Layer, MeshCompliance

    pos, ang = _fa_set(_build(n_cells, seed))
    rng = np.random.default_rng(0)
    f = rng.normal(size=2 * len(pos))
    rows = []
    for model in (Layer(), HalfSpace()):
        t0 = time.perf_counter()
        dense = model.bind(pos, ang).compliance()
        t_dense = time.perf_counter() - t0
        t0 = time.perf_counter()
        ref = dense @ f
        t_dense_mv = time.perf_counter() - t0
        del dense
        for ratio, order in MESHES:
            t0 = time.perf_counter()
            op = MeshCompliance(model, pos, ang, xi=XI, spacing=XI / ratio, order=order)
            t_setup = time.perf_counter() - t0
            times = []
            for _ in range(3):
                t0 = time.perf_counter()
                u = op.matvec(f)
                times.append(time.perf_counter() - t0)
            rows.append(
                dict(
                    cells=n_cells,
                    n_fa=len(pos),
                    model=type(model).__name__,
                    ratio=ratio,
                    order=order,
                    mesh=list(op.mesh_shape),
                    pairs=op.n_pairs,
                    err=float(np.abs(u - ref).max() / np.abs(ref).max()),
                    setup_s=t_setup,
                    matvec_s=float(np.median(times)),
                    dense_s=t_dense,
                    dense_matvec_s=t_dense_mv,
                )
            )
    return rows


def _load(spec: str):
    """A load case from its command-line form: "0.1" (equibiaxial ε_A) or "u0.2" (uniaxial)."""
    from cellase import Prestretch

    if spec.startswith("u"):
        return Prestretch(uniaxial=float(spec[1:]))
    return Prestretch(float(spec))


def _stresses(res) -> dict:
    """Junction tensions, cell stresses and MSM against them, of a coupled state."""
    from cellase.stress import network_stresses
    from cellase.tfm.msm import compare_stresses, infer_stress, sheet_outline

    t0 = time.perf_counter()
    ns = network_stresses(res)
    jt, cs = ns.junctions.tension, ns.cells
    if not len(jt):  # a single cell has no junctions
        jt = np.full(1, np.nan)
    out = {
        "junction_quantiles": np.percentile(jt, [5, 25, 50, 75, 95]).tolist(),
        "junction_mean": float(jt.mean()),
        "junction_compressed": float(np.mean(jt < 0)),
        "cell_mean_stress": [float(cs.mean_stress.mean()), float(cs.mean_stress.std())],
        "cell_xx_yy": [float(cs.stress[:, 0, 0].mean()), float(cs.stress[:, 1, 1].mean())],
        "cell_shear": float(cs.max_shear.mean()),
        "stress_mismatch": float(cs.mismatch.max()),
        "stresses_s": time.perf_counter() - t0,
        "msm": {},
    }
    pos = res.atoms.positions[res.fa_indices, :2]
    for nu in (0.0, 0.45) if len(cs) > 1 else ():  # a comparison needs two cells
        t0 = time.perf_counter()
        ms = infer_stress(
            positions=pos,
            forces=res.fa_forces_cell,
            patch=(2.0, 1.0),
            domain=sheet_outline(res.atoms),
            poisson=nu,
            mesh_um=4.0,
        )
        c = compare_stresses(cs, ms.cell_means(cs.polygons))
        out["msm"][str(nu)] = {
            m: [c.correlation[m], c.slope[m], c.ratio[m]] for m in ("mean", "shear")
        } | {"s": time.perf_counter() - t0}
    return out


def one(n_cells: int, seed: int, spec: str, dense_max: int, path: str = "") -> dict:
    """Part 2: one coupled case in this process."""
    import cellase
    from cellase import io
    from cellase.substrate import Layer

    strain = _load(spec)
    out: dict = {"cells": n_cells, "strain": strain.label}
    t0 = time.perf_counter()
    if path and os.path.exists(path):
        layer = io.read(path)
    else:
        layer = _build(n_cells, seed)
        if path:
            io.write(path, layer)
    out["build_s"] = time.perf_counter() - t0
    out["nodes"], out["n_fa"] = len(layer), int(layer.arrays["fa"].sum())
    t0 = time.perf_counter()
    start = cellase.relax(layer, strain, fmax=1e-7, warn=False)
    out.update(rigid_s=time.perf_counter() - t0, rigid_iter=start.n_iter)
    log = sys.stderr if os.environ.get("CELLASE_BENCH_LOG") else None
    t0 = time.perf_counter()
    res = cellase.couple(layer, Layer(), strain, method="krylov", start=start, logfile=log)
    op = res.substrate.operator
    out.update(
        couple_s=time.perf_counter() - t0,
        setup=op.setup_time,
        mesh=list(op.mesh_shape),
        pairs=op.n_pairs,
        steps=res.iterations,
        gmres=res.extra["gmres_iterations"],
        step_s=res.extra["step_time"],
        interior_steps=res.extra["interior_newton_steps"],
        modified=res.extra["modified_steps"],
        local_steps=res.extra["local_steps"],
        repaired_steps=res.extra["repaired_steps"],
        local_iterations=res.extra["local_iterations"],
        history=res.history,
        history_time=res.history_time,
        R_cell=res.R_cell,
        residual_network=res.residual_network,
        converged=res.converged,
        mean_fa_force=res.mean_fa_force,
        net_force=float(np.linalg.norm(res.fa_forces_cell.sum(axis=0))),
    )
    out["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    out["stresses"] = _stresses(res)
    if out["n_fa"] <= DENSE_CHECK_FA:  # the Krylov answer's residual with the dense substrate
        dense = Layer().bind(res.substrate.positions, res.substrate.angles, strain)
        r = dense.forces(res.fa_displacements) + res.fa_forces_cell
        out["R_cell_dense_substrate"] = float(np.linalg.norm(r))
    if n_cells <= dense_max:
        t0 = time.perf_counter()
        mono = cellase.couple(layer, dense, strain, method="monolithic", start=start)
        out.update(
            dense_couple_s=time.perf_counter() - t0,
            dense_R_cell=mono.R_cell,
            dense_steps=mono.iterations,
            fa_force_diff=float(np.abs(mono.fa_forces_cell - res.fa_forces_cell).max()),
            fa_disp_diff=float(np.abs(mono.fa_displacements - res.fa_displacements).max()),
            energy_diff=float(
                (res.energy_cell + res.energy_substrate)
                - (mono.energy_cell + mono.energy_substrate)
            ),
        )
        out["peak_rss_with_dense_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1- and 5-cell monolayers only")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cells", default=None, help="part 2: cell counts, comma-separated")
    ap.add_argument("--validate", default=None, help="part 1: cell counts, comma-separated")
    ap.add_argument(
        "--loads", default="0,0.1,u0.2", help="part 2: ε_A, or uN for uniaxial N (comma-separated)"
    )
    ap.add_argument(
        "--dense-max", type=int, default=5, help="dense monolithic solve up to N cells"
    )
    ap.add_argument("--max-rss", type=float, default=15.0, help="kill a child above (GB)")
    ap.add_argument("--save", default="", help="part 2: HDF5 path prefix to keep the networks")
    ap.add_argument("--out", default=None, help="raw numbers as JSON")
    ap.add_argument("--one", nargs="+", metavar="ARG", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        kind, *rest = args.one
        if kind == "validate":
            res = validate(int(rest[0]), int(rest[1]))
        else:
            n, seed, eps, dmax, *path = rest
            res = one(int(n), int(seed), eps, int(dmax), *path)
        print(json.dumps(res))
        return
    val_cells = args.validate or ("1,5" if args.quick else "1,5,20")
    cells = args.cells or ("1,5" if args.quick else "5,20,203")
    val = []
    for n in val_cells.split(","):
        print(f"# validate {n} cells", file=sys.stderr)
        val += _child("validate", n, str(args.seed), script=__file__, max_rss_gb=args.max_rss)
    cases = []
    for n in cells.split(","):
        path = f"{args.save}{n}.h5" if args.save else ""
        for eps in args.loads.split(","):
            print(f"# couple {n} cells, load {eps}", file=sys.stderr)
            extra = [path] if path else []
            try:
                case = _child(
                    "couple",
                    n,
                    str(args.seed),
                    eps,
                    str(args.dense_max),
                    *extra,
                    script=__file__,
                    max_rss_gb=args.max_rss,
                    log=True,
                )
            except RuntimeError as err:  # reported, and the other cases still run
                case = {"cells": int(n), "strain": eps, "failed": str(err)[-1500:]}
            cases.append(case)
            if args.out:  # after every case: a later failure loses nothing
                with open(args.out, "w") as fh:
                    json.dump({"validate": val, "couple": cases}, fh, indent=2)
    report(val, cases)


def report(val: list[dict], cases: list[dict]) -> None:
    for c in cases:
        if "failed" in c:
            print(
                f"\n**{c['cells']} cells, load {c['strain']}: failed**\n\n```\n{c['failed']}\n```"
            )
    cases = [c for c in cases if "failed" not in c]
    print(f"\n## Matrix-free FA compliance against the dense one (ξ = {XI:g} µm)\n")
    print(
        "| cells | FAs | substrate | h | order | mesh | sparse pairs | max error (rel.) | "
        "set-up [s] | apply [ms] | dense assembly [s] | dense apply [ms] |"
    )
    print("|---:|---:|---|---|---:|---|---:|---:|---:|---:|---:|---:|")
    for r in val:
        print(
            f"| {r['cells']} | {r['n_fa']} | {r['model']} | ξ/{r['ratio']} | {r['order']} | "
            f"{r['mesh'][0]}×{r['mesh'][1]} | {r['pairs']} | {r['err']:.1e} | "
            f"{r['setup_s']:.2f} | {1e3 * r['matvec_s']:.1f} | {r['dense_s']:.1f} | "
            f"{1e3 * r['dense_matvec_s']:.1f} |"
        )
    print("\n## Coupled monolayer on the Layer (method='krylov', tol 1e-6 nN)\n")
    print(
        "| cells | load | nodes | FAs | rigid start [s] | operator set-up [s] | coupled steps "
        "(GMRES its of the global ones) | local / repaired steps (their Newton steps) | "
        "couple [s] | R_cell [nN] | network [nN] | Σ f_C [nN] | peak RSS [GB] |"
    )
    print("|---:|---:|---:|---:|---:|---:|---|---|---:|---:|---:|---:|---:|")
    for c in cases:
        setup = sum(c["setup"].values())
        print(
            f"| {c['cells']} | {c['strain']} | {c['nodes']} | {c['n_fa']} | "
            f"{c['rigid_s']:.1f} | {setup:.1f} | {c['steps']} ({', '.join(map(str, c['gmres']))})"
            f" | {c['local_steps']} / {c['repaired_steps']} ({c['local_iterations']})"
            f" | {c['couple_s']:.1f} | {c['R_cell']:.1e} | {c['residual_network']:.1e} | "
            f"{c['net_force']:.1e} | {c['peak_rss_gb']:.2f} |"
        )
    dense = [c for c in cases if "R_cell_dense_substrate" in c]
    if dense:
        print("\n## Against the dense monolithic path (same start)\n")
        print(
            "| cells | load | Krylov R_cell with the dense substrate [nN] | dense couple [s] | "
            "dense steps | max FA force diff [nN] | max FA displacement diff [µm] | "
            "energy (Krylov − dense) [nN·µm] |"
        )
        print("|---:|---:|---:|---:|---:|---:|---:|---:|")
        for c in dense:
            if "dense_R_cell" not in c:
                print(
                    f"| {c['cells']} | {c['strain']} | {c['R_cell_dense_substrate']:.1e} | "
                    "not run | | | | |"
                )
                continue
            print(
                f"| {c['cells']} | {c['strain']} | {c['R_cell_dense_substrate']:.1e} | "
                f"{c['dense_couple_s']:.1f} | {c['dense_steps']} | {c['fa_force_diff']:.1e} | "
                f"{c['fa_disp_diff']:.1e} | {c['energy_diff']:.2e} |"
            )
    print("\n## Junction tensions and cell stresses of the coupled monolayer\n")
    print(
        "| cells | load | junction tension [nN]: 5 / 25 / 50 / 75 / 95 % (mean) | compressed | "
        "cell tr σ/2 [nN/µm] | cell σ_xx / σ_yy | max shear | MSM mean stress r / slope / "
        "ratio (ν = 0; 0.45) | MSM shear r / slope / ratio (ν = 0; 0.45) |"
    )
    print("|---:|---|---|---:|---|---|---:|---|---|")
    for c in cases:
        st = c["stresses"]
        q = " / ".join(f"{v:.2f}" for v in st["junction_quantiles"])
        msm = {
            m: "; ".join(" / ".join(f"{v:.2f}" for v in st["msm"][n][m]) for n in st["msm"]) or "–"
            for m in ("mean", "shear")
        }
        print(
            f"| {c['cells']} | {c['strain']} | {q} ({st['junction_mean']:.2f}) | "
            f"{100 * st['junction_compressed']:.1f} % | {st['cell_mean_stress'][0]:.3f} ± "
            f"{st['cell_mean_stress'][1]:.3f} | {st['cell_xx_yy'][0]:.3f} / "
            f"{st['cell_xx_yy'][1]:.3f} | {st['cell_shear']:.3f} | {msm['mean']} | "
            f"{msm['shear']} |"
        )
    print(
        "\n## Convergence history (per coupled step the FA residual ‖(r_FA, W g)‖ [nN], "
        "the last entry the exact R_cell; seconds since the call)\n"
    )
    for c in cases:
        hist = ", ".join(
            f"{h:.1e} ({t:.0f} s)" for h, t in zip(c["history"], c["history_time"], strict=False)
        )
        print(f"- {c['cells']} cells, {c['strain']}: {hist}")


if __name__ == "__main__":
    main()
