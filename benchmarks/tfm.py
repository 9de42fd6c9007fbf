"""Benchmark: virtual TFM — cost of each stage against what it changes in Δε_A.

For ``cellase.build.endothelial_cell(seed=0)`` coupled to the default
substrate (``Layer``, 100 µm) at ε_A = 0 and 0.1:

1. **Direct projection stride**: the exact field sampled every 1, 2, 4, 8
   pixels and projected onto the 8 × 8 B-spline basis — wall time and Δε_A
   (the stride-1 value is the reference).
2. **Marker density**: 0.1 … 1.0 markers/µm² — Δε_A from images (mean of
   3 marker sets), its spread over the sets, the difference from the direct
   Δε_A, the registration's RMS distance from the 8 × 8 projection of the
   exact field, and the time per registration.
3. **Stage cost table** of the default experiment (what ``cellase tfm`` runs
   per cell and load case) over the main job's 10 cases (cells 0–4 ×
   ε_A 0, 0.1, its marker seeds): the median per case of each stage
   (regions, direct, images, registration, traction) and of their sum, and
   the FTTC recovery ratios. Each case runs in a fresh worker process on a
   coupled result pickled once (``--cases DIR`` keeps them between runs).
   ``--vs PATH`` runs every case also through the code at PATH (e.g. a
   ``git worktree`` of the commit before a change), alternating old and new
   case by case, and prints the two side by side with the largest
   differences of Δε_A and of the FTTC measures (same coupled results).
   ``--cpu``: the stage times in CPU seconds (steadier on a shared machine);
   ``--repeats N``: each case N times per code version (medians over all runs).

Prints Markdown tables. ``--quick``: one load case, fewer densities, 2 cases
in the stage table (~3 min). ``--stages``: the stage table only. About 6 min
on 2 cores in full, plus ~2.5 min to couple the 10 cases once and ~10 s per
case and code version.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"

import pickle  # noqa: E402
import platform  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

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


#: The stages of ``TFMResult.timings`` in the stage table, in pipeline order.
STAGES = ("regions", "direct", "images", "registration", "traction")
#: The main job's cases: cells 0–4 (``endothelial_cell(seed=i)``, job seed 0) × ε_A.
CASES = tuple((cell, eps) for cell in range(5) for eps in (0.0, 0.1))
REPO = Path(__file__).resolve().parents[1]


def coupled_case(cell: int, eps: float, cache: Path) -> tuple[Path, float]:
    """The pickled coupled result of one case (coupled once, then read); coupling time [s]."""
    path = cache / f"case_{cell}_{eps:g}.pkl"
    if path.exists():
        return path, float("nan")
    t = time.perf_counter()
    res = cellase.couple(
        cellase.build.endothelial_cell(seed=cell), cellase.substrate.Layer(), area_strain=eps
    )
    dt = time.perf_counter() - t
    with open(path, "wb") as fh:
        pickle.dump(res, fh)
    return path, dt


def worker(path: str, cell: int, eps: float, cpu: bool) -> None:
    """Run the default experiment on one pickled case; print timings and results as JSON.

    ``cpu``: the stage times in CPU seconds of this process (the pipeline's clock
    ``time.perf_counter`` swapped for ``time.process_time``; one thread throughout),
    steadier than wall time on a shared machine.
    """
    if cpu:
        from types import SimpleNamespace

        import cellase.tfm.pipeline as tfm_pipeline

        tfm_pipeline.time = SimpleNamespace(perf_counter=time.process_time)
    with open(path, "rb") as fh:
        res = pickle.load(fh)
    # what a job's worker process has done before a case's TFM: imported the stages and,
    # coupling, tabulated the layer correction (~0.5 s, not a TFM cost)
    for module in ("cellase.tfm.fttc", "cellase.tfm.images", "cellase.tfm.registration"):
        importlib.import_module(module)
    model = res.substrate.model
    if hasattr(model, "correction"):
        model.correction([[0.0, 0.0]])
    seed = np.random.SeedSequence((0, cell, round(eps * 1e6)))  # the main job's case_seed
    tfm = virtual_tfm(res, seed=seed)
    out = {
        "timings": tfm.timings,
        "images": [m.delta for m in tfm.measures],
        "robust": [m.delta_robust for m in tfm.measures],
        "direct": tfm.delta_eps_A_direct,
        "robust_direct": tfm.delta_eps_A_robust_direct,
        "traction": tfm.traction.as_dict(),
        "code": str(Path(cellase.__file__).resolve().parents[1]),
    }
    print(json.dumps(out))


def run_worker(code: Path, path: Path, cell: int, eps: float, cpu: bool) -> dict:
    env = {**os.environ, "PYTHONPATH": str(code), "OPENBLAS_NUM_THREADS": "1"}
    script = str(Path(__file__).resolve())
    cmd = [sys.executable, script, "--worker", str(path), str(cell), str(eps), str(int(cpu))]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True, cwd=code)
    out = json.loads(done.stdout.strip().splitlines()[-1])
    if Path(out["code"]) != code.resolve():
        raise RuntimeError(f"the worker imported cellase from {out['code']}, not {code}")
    return out


def stage_table(cases, cache: Path, vs: Path | None, cpu: bool = False, repeats: int = 1) -> None:
    """Median per case of each stage, new (this checkout) and, with ``vs``, old side by side."""
    codes = {"new": REPO} if vs is None else {"old": vs.resolve(), "new": REPO}
    runs: dict[str, list[dict]] = {k: [] for k in codes}
    t_couple = []
    for i, (cell, eps) in enumerate(cases):
        path, dt = coupled_case(cell, eps, cache)
        t_couple.append(dt)
        for rep in range(repeats):
            order = list(codes) if (i + rep) % 2 == 0 else list(codes)[::-1]  # alternate
            for name in order:
                runs[name].append(run_worker(codes[name], path, cell, eps, cpu))
    if not all(np.isnan(t_couple)):
        print(f"coupled {sum(~np.isnan(t_couple))} case(s): {np.nansum(t_couple):.0f} s\n")
    names = list(codes)
    unit = "CPU s" if cpu else "s"
    head = " | ".join(f"{n} [{unit}]" for n in names)
    print(f"| stage | {head} |" + (" new/old |" if vs else ""))
    print("|---|" + "---|" * len(names) + ("---|" if vs else ""))
    for stage in (*STAGES, "total"):
        med = {}
        for n in names:
            vals = [
                sum(r["timings"].get(k, 0.0) for k in STAGES)
                if stage == "total"
                else r["timings"].get(stage, 0.0)
                for r in runs[n]
            ]
            med[n] = statistics.median(vals)
        line = f"| {stage} | " + " | ".join(f"{med[n]:.3f}" for n in names) + " |"
        if vs:
            line += f" {med['new'] / med['old']:.2f} |"
        print(line)
    new = runs["new"]
    tr = {k: statistics.median(r["traction"][k] for r in new) for k in new[0]["traction"]}
    print(
        f"\nmedian FTTC/true: energy {tr['strain_energy_ratio']:.3f}, moment "
        f"{tr['contractile_moment_ratio']:.3f}, total force {tr['total_force_ratio']:.3f}"
    )
    if not vs:
        return
    old = runs["old"]
    pairs = list(zip(old, new, strict=True))  # the same case, run by run
    diff = {
        key: max(float(np.max(np.abs(np.subtract(a[key], b[key])))) for a, b in pairs)
        for key in ("images", "robust", "direct", "robust_direct")
    }
    rel = max(
        abs(b["traction"][k] - a["traction"][k]) / max(abs(a["traction"][k]), 1e-300)
        for a, b in pairs
        for k in a["traction"]
        if not k.startswith("net_force")
    )
    net = max(
        abs(b["traction"][k] - a["traction"][k])
        for a, b in pairs
        for k in ("net_force_x", "net_force_y")
    )
    print(
        f"\nnew − old over the {len(cases)} case(s) (max abs): Δε_A images (each set) "
        f"{diff['images']:.1e}, direct {diff['direct']:.1e}; robust images {diff['robust']:.1e}, "
        f"direct {diff['robust_direct']:.1e}; FTTC measures {rel:.1e} relative (net force "
        f"{net:.1e} nN)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="one load case, fewer densities")
    ap.add_argument("--stages", action="store_true", help="the stage cost table only")
    ap.add_argument("--vs", type=Path, help="also run the stage table with the code at this path")
    ap.add_argument("--cases", type=Path, help="folder for the pickled coupled cases (kept)")
    ap.add_argument("--cpu", action="store_true", help="stage table in CPU seconds, not wall")
    ap.add_argument("--repeats", type=int, default=1, help="runs of each case per code version")
    ap.add_argument("--worker", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        path, cell, eps, cpu = args.worker
        worker(path, int(cell), float(eps), bool(int(cpu)))
        return
    cases = (0.0,) if args.quick else (0.0, 0.1)
    densities = (0.1, 0.25, 0.5) if args.quick else (0.1, 0.25, 0.5, 1.0)
    print(f"# virtual TFM benchmark ({platform.node()}, {os.cpu_count()} cores)\n")
    if not args.stages:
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

    stage_cases = CASES[:2] if args.quick else CASES
    print(
        f"\n## Stage cost of the default experiment: median per case over {len(stage_cases)} "
        "case(s) [s]\n"
    )
    if args.cases is not None:
        args.cases.mkdir(parents=True, exist_ok=True)
        stage_table(stage_cases, args.cases, args.vs, args.cpu, args.repeats)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            stage_table(stage_cases, Path(tmp), args.vs, args.cpu, args.repeats)


if __name__ == "__main__":
    main()
