"""Benchmark: building and relaxing monolayers (SPEC §2, §4) with Newton.

1. Generation of the reference-size monolayer (``cellase.build.monolayer()``:
   203 cells over 1 mm², seed 0): wall time, size, peak memory.
2. Relaxation to 1 pN (2-norm of the free-node forces, 1e-3 nN) at 0 % and
   10 % area strain with :class:`cellase.optimize.Newton` — SciPy's SuperLU
   and, where scikit-sparse is installed, CHOLMOD — with its local refinement
   on (the default) and, at a smaller size, off: iterations, factorisations,
   wall time, peak memory.

Every run is a child process of its own (``--one``), so peak resident memory
(``ru_maxrss``) is that run's. LAMMPS CG on 1 and 2 MPI ranks is measured by
``benchmarks/monolayer_lammps.py``.

Run ``python benchmarks/monolayer.py`` (about 10 minutes on 2 cores) or
``--quick`` (a 20-cell monolayer, under a minute).
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

AREA_PER_CELL = 1.0e6 / 203  # the reference's 203 cells over 1 mm²


def _build(n_cells: int, seed: int):
    from cellase.build import monolayer

    return monolayer(n_cells=n_cells, area=n_cells * AREA_PER_CELL, seed=seed)


def one(kind: str, n_cells: int, seed: int, strain: float, solver: str, localize: str) -> dict:
    """A single measurement, in this process."""
    import cellase
    from cellase.calculators import NetworkCalculator
    from cellase.optimize import Newton
    from cellase.relaxation import prepare

    t0 = time.perf_counter()
    layer = _build(n_cells, seed)
    t_build = time.perf_counter() - t0
    out = {"n_cells": n_cells, "seed": seed, "build_s": t_build}
    info = cellase.summary(layer)
    out.update(nodes=info["n_nodes"], bonds=info["n_bonds"], junctions=info["bonds"]["junction"])
    out["fa"] = info["n_fa"]
    if kind == "relax":
        work = prepare(layer, strain)
        work.calc = NetworkCalculator(activated=True)
        opt = Newton(work, norm="l2", solver=solver, localize=localize == "on")
        t0 = time.perf_counter()
        ok = opt.run(fmax=1e-3, steps=2000)
        out.update(
            strain=strain,
            solver=opt.solver,
            localize=localize,
            relax_s=time.perf_counter() - t0,
            converged=bool(ok),
            residual=float(np.linalg.norm(work.get_forces()[:, :2])),
            n_iter=opt.nsteps,
            n_local_steps=opt.n_local_steps,
            n_local_iterations=opt.n_local_iterations,
            n_factorizations=opt.n_factorizations,
            energy=float(work.get_potential_energy()),
        )
    out["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    return out


def _child(*args: str) -> dict:
    cmd = [sys.executable, __file__, "--one", *args]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if res.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _have_cholmod() -> bool:
    try:
        import sksparse.cholmod  # noqa: F401
    except ImportError:
        return False
    return True


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="20 cells only")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=None, help="raw numbers as JSON")
    ap.add_argument("--one", nargs=6, metavar=("KIND", "N", "SEED", "STRAIN", "SOLVER", "LOC"))
    args = ap.parse_args()
    if args.one:
        kind, n, seed, strain, solver, loc = args.one
        print(json.dumps(one(kind, int(n), int(seed), float(strain), solver, loc)))
        return

    big = 20 if args.quick else 203
    solvers = ["splu"] + (["cholmod"] if _have_cholmod() else [])
    rows = []
    print(f"# generation ({big} cells)", file=sys.stderr)
    gen = _child("build", str(big), str(args.seed), "0", "splu", "on")
    plan = [(big, s, eps, "on") for s in solvers for eps in (0.0, 0.1)]
    plan += [(20, "splu", eps, loc) for eps in (0.0, 0.1) for loc in ("off", "on")]
    for n, solver, eps, loc in plan:
        print(f"# relax {n} cells, {solver}, ε_A = {eps}, local {loc}", file=sys.stderr)
        rows.append(_child("relax", str(n), str(args.seed), str(eps), solver, loc))

    print(f"\n## Monolayer generation (seed {args.seed})\n")
    print("| cells | nodes | FAs | bonds | junctions | build [s] | peak RSS [GB] |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    g = gen
    print(
        f"| {g['n_cells']} | {g['nodes']} | {g['fa']} | {g['bonds']} | {g['junctions']} | "
        f"{g['build_s']:.1f} | {g['peak_rss_gb']:.2f} |"
    )
    print("\n## Newton relaxation to 1 pN (2-norm)\n")
    print(
        "| cells | ε_A | solver | local refinement | iterations (global + local steps) | "
        "patch iterations | factorisations | relax [s] | residual [nN] | peak RSS [GB] |"
    )
    print("|---:|---:|---|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(
            f"| {r['n_cells']} | {r['strain']:g} | {r['solver']} | {r['localize']} | "
            f"{r['n_iter']} ({r['n_iter'] - r['n_local_steps']} + {r['n_local_steps']}) | "
            f"{r['n_local_iterations']} | {r['n_factorizations']} | {r['relax_s']:.1f} | "
            f"{r['residual']:.2e}{'' if r['converged'] else ' (not converged)'} | "
            f"{r['peak_rss_gb']:.2f} |"
        )
    # same minimum with and without local refinement (energy)
    for eps in (0.0, 0.1):
        e = {r["localize"]: r["energy"] for r in rows if r["n_cells"] == 20 and r["strain"] == eps}
        if len(e) == 2:
            print(
                f"\n20 cells, ε_A = {eps:g}: energy with / without local refinement differ "
                f"by {abs(e['on'] - e['off']) / abs(e['off']):.1e} (relative)"
            )
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"generation": gen, "relax": rows}, fh, indent=2)


if __name__ == "__main__":
    main()
