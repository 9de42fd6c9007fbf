"""Benchmark: building and relaxing monolayers (SPEC §2, §4) with Newton.

1. Generation of the reference-size monolayer (``cellase.build.monolayer()``:
   203 cells over 1 mm², seed 0): wall time, size, peak memory.
2. Relaxation to 1 pN (2-norm of the free-node forces, 1e-3 nN) at 0 % and
   10 % area strain with :class:`cellase.optimize.Newton` — SciPy's SuperLU
   and, where scikit-sparse is installed, CHOLMOD — with its local refinement
   on (the default) and, at a smaller size, off: iterations, factorisations,
   wall time, peak memory.

3. ``--cells N`` (the scale mode, issue 17): one monolayer of N cells at the
   reference's cell density (:data:`AREA_PER_CELL`; 2,000 cells ≈ 10 mm²),
   built once (wall and CPU time, peak memory; saved to a temporary HDF5
   file) and relaxed to 1 pN at each ``--strains`` with each of
   ``--solver`` (comma-separated; default ``amg``: CG preconditioned by
   smoothed-aggregation AMG, :mod:`cellase.linalg`): Newton iterations, CG
   iterations, AMG set-ups, wall and CPU time, the load average (1 min)
   before and after, peak memory. ``--amg-min-size`` overrides
   :data:`cellase.linalg.AMG_MIN_SIZE` in the relaxations (e.g. ``100000``
   to run the global steps of a 203-cell monolayer on CG + AMG rather than
   factorising them). A child whose resident memory passes ``--max-rss`` GB
   (default 15) is killed (the machine is shared).

Every run is a child process of its own (``--one``), so peak resident memory
(``ru_maxrss``) is that run's. LAMMPS CG on 1 and 2 MPI ranks is measured by
``benchmarks/monolayer_lammps.py``.

Run ``python benchmarks/monolayer.py`` (about 10 minutes on 2 cores),
``--quick`` (a 20-cell monolayer, under a minute) or ``--cells 2000``
(see ``benchmarks/README.md`` for its time). Run it with the repository on
``PYTHONPATH`` (or cellase installed editable), so that the children import
this checkout.
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

AREA_PER_CELL = 1.0e6 / 203  # the reference's 203 cells over 1 mm²


def _build(n_cells: int, seed: int):
    from cellase.build import monolayer

    return monolayer(n_cells=n_cells, area=n_cells * AREA_PER_CELL, seed=seed)


def one(
    kind: str,
    n_cells: int,
    seed: int,
    strain: float,
    solver: str,
    localize: str,
    path: str | None = None,
) -> dict:
    """A single measurement, in this process.

    With *path*, ``kind="build"`` saves the monolayer there and
    ``kind="relax"`` reads it instead of building it.
    """
    import cellase
    from cellase import io, linalg
    from cellase.calculators import NetworkCalculator
    from cellase.optimize import Newton
    from cellase.relaxation import prepare

    t0, c0 = time.perf_counter(), time.process_time()
    if kind == "relax" and path:
        layer = io.read(path)
        out = {"n_cells": n_cells, "seed": seed, "load_s": time.perf_counter() - t0}
    else:
        layer = _build(n_cells, seed)
        out = {"n_cells": n_cells, "seed": seed, "build_s": time.perf_counter() - t0}
        # the cell networks are built by a process pool: its workers' CPU time counts too
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        out["build_cpu_s"] = time.process_time() - c0 + children.ru_utime + children.ru_stime
        out["workers_peak_rss_gb"] = children.ru_maxrss / 1e6
        if kind == "build" and path:
            io.write(path, layer)
    info = cellase.summary(layer)
    out.update(nodes=info["n_nodes"], bonds=info["n_bonds"], junctions=info["bonds"]["junction"])
    out["fa"] = info["n_fa"]
    if kind == "relax":
        if os.environ.get("CELLASE_BENCH_AMG_MIN_SIZE"):
            linalg.AMG_MIN_SIZE = int(os.environ["CELLASE_BENCH_AMG_MIN_SIZE"])
        work = prepare(layer, strain)
        work.calc = NetworkCalculator(activated=True)
        del layer
        # the scale mode's children log every Newton step on stderr (see scale())
        log = sys.stderr if os.environ.get("CELLASE_BENCH_LOG") else None
        opt = Newton(work, logfile=log, norm="l2", solver=solver, localize=localize == "on")
        linalg.reset_amg_counters()
        t0, c0 = time.perf_counter(), time.process_time()
        ok = opt.run(fmax=1e-3, steps=2000)
        free_dofs = int(2 * np.count_nonzero(~work.arrays["fa"]))
        out.update(
            strain=strain,
            # "auto" picks by size: name what factorised the global systems
            solver=f"auto: {linalg.auto_backend(free_dofs)}" if solver == "auto" else opt.solver,
            localize=localize,
            relax_s=time.perf_counter() - t0,
            relax_cpu_s=time.process_time() - c0,
            converged=bool(ok),
            residual=float(np.linalg.norm(work.get_forces()[:, :2])),
            free_dofs=free_dofs,
            n_iter=opt.nsteps,
            n_local_steps=opt.n_local_steps,
            n_local_iterations=opt.n_local_iterations,
            n_factorizations=opt.n_factorizations,
            n_modified=opt.n_modified,
            energy=float(work.get_potential_energy()),
            amg=dict(linalg.AMG_COUNTERS),
            amg_min_size=linalg.AMG_MIN_SIZE,
        )
    out["peak_rss_gb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    return out


def _rss_gb(pid: int) -> float:
    """Resident memory of a process and its children [GB] (Linux /proc), 0 if unknown."""
    total = 0.0
    try:
        pids = [pid] + [int(p) for p in open(f"/proc/{pid}/task/{pid}/children").read().split()]
        for p in pids:
            for line in open(f"/proc/{p}/status"):
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1]) / 1e6
    except (OSError, ValueError):
        pass
    return total


def _child(
    *args: str,
    max_rss_gb: float | None = None,
    log: bool = False,
    env: dict | None = None,
    script: str = __file__,
) -> dict:
    """Run ``one(*args)`` of *script* in a child process; kill it if it passes *max_rss_gb*.

    *log*: the child's stderr (its Newton log) goes to this process's stderr.
    *env*: more environment variables for the child. *script*: a benchmark
    with the same ``--one`` protocol (``benchmarks/monolayer_coupled.py``).
    The child's last stdout line is its JSON result.
    """
    cmd = [sys.executable, script, "--one", *args]
    env = {**os.environ, **(env or {}), **({"CELLASE_BENCH_LOG": "1"} if log else {})}
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        proc = subprocess.Popen(cmd, stdout=out, stderr=None if log else err, text=True, env=env)
        while proc.poll() is None:
            time.sleep(2.0)
            if max_rss_gb is not None and _rss_gb(proc.pid) > max_rss_gb:
                proc.kill()
                proc.wait()
                raise RuntimeError(f"{' '.join(cmd)}: killed above {max_rss_gb:g} GB resident")
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    if proc.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed (exit {proc.returncode}):\n{stderr[-2000:]}")
    return json.loads(stdout.strip().splitlines()[-1])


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
    ap.add_argument("--cells", type=int, default=None, help="scale mode: one monolayer of N cells")
    ap.add_argument("--strains", default="0", help="scale mode: area strains, comma-separated")
    ap.add_argument(
        "--solver", default="auto", help="scale mode: Newton's solvers, comma-separated (auto)"
    )
    ap.add_argument(
        "--amg-min-size", type=int, default=None, help="scale mode: linalg.AMG_MIN_SIZE"
    )
    ap.add_argument("--max-rss", type=float, default=15.0, help="scale mode: kill above (GB)")
    ap.add_argument("--one", nargs="+", metavar="ARG", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        kind, n, seed, strain, solver, loc, *path = args.one
        res = one(kind, int(n), int(seed), float(strain), solver, loc, *path)
        print(json.dumps(res))
        return
    if args.cells is not None:
        scale(args)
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


def scale(args: argparse.Namespace) -> None:
    """The scale mode: one monolayer of ``args.cells`` cells, built once, relaxed per case."""
    n, seed = str(args.cells), str(args.seed)
    strains = [float(e) for e in args.strains.split(",")]
    solvers = args.solver.split(",")
    env = {}
    if args.amg_min_size is not None:
        env["CELLASE_BENCH_AMG_MIN_SIZE"] = str(args.amg_min_size)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "layer.h5")
        print(f"# build {n} cells; load {os.getloadavg()[0]:.2f}", file=sys.stderr)
        load0 = os.getloadavg()[0]
        gen = _child("build", n, seed, "0", "auto", "on", path, max_rss_gb=args.max_rss, log=True)
        gen["load"] = (load0, os.getloadavg()[0])
        print(f"# built: {json.dumps(gen)}", file=sys.stderr)
        for solver in solvers:
            for eps in strains:
                load0 = os.getloadavg()[0]
                print(
                    f"# relax {n} cells, {solver}, ε_A = {eps}; load {load0:.2f}", file=sys.stderr
                )
                row = _child(
                    "relax",
                    n,
                    seed,
                    str(eps),
                    solver,
                    "on",
                    path,
                    max_rss_gb=args.max_rss,
                    log=True,
                    env=env,
                )
                row["load"] = (load0, os.getloadavg()[0])
                print(f"# relaxed: {json.dumps(row)}", file=sys.stderr)
                rows.append(row)
    g = gen
    print(f"\n## Monolayer of {g['n_cells']} cells (seed {args.seed}): generation\n")
    print(
        "| cells | nodes | FAs | bonds | junctions | build [s] | build CPU [s] | load | "
        "peak RSS [GB] (workers) |"
    )
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    print(
        f"| {g['n_cells']} | {g['nodes']} | {g['fa']} | {g['bonds']} | {g['junctions']} | "
        f"{g['build_s']:.0f} | {g['build_cpu_s']:.0f} | {g['load'][0]:.1f}–{g['load'][1]:.1f} | "
        f"{g['peak_rss_gb']:.2f} ({g['workers_peak_rss_gb']:.2f}) |"
    )
    print("\n## Newton relaxation to 1 pN (2-norm), local refinement on\n")
    print(
        "| cells | free DOFs | ε_A | solver | iterations (global + local) | patch iterations | "
        "CG iterations | AMG set-ups (+ reused) | set-up [s] | factorisations | read [s] | "
        "relax [s] | relax CPU [s] | load | residual [nN] | peak RSS [GB] |"
    )
    print("|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        a = r["amg"]
        print(
            f"| {r['n_cells']} | {r['free_dofs']} | {r['strain']:g} | {r['solver']} | "
            f"{r['n_iter']} ({r['n_iter'] - r['n_local_steps']} + {r['n_local_steps']}) | "
            f"{r['n_local_iterations']} | {a['iterations']} | {a['setups']} (+ {a['reuses']}) | "
            f"{a['setup_s']:.0f} | {r['n_factorizations']} | {r['load_s']:.0f} | "
            f"{r['relax_s']:.0f} | {r['relax_cpu_s']:.0f} | "
            f"{r['load'][0]:.1f}–{r['load'][1]:.1f} | "
            f"{r['residual']:.2e}{'' if r['converged'] else ' (not converged)'} | "
            f"{r['peak_rss_gb']:.2f} |"
        )
    if len(solvers) > 1:
        for eps in strains:
            e = {r["solver"]: r["energy"] for r in rows if r["strain"] == eps}
            ref = e[min(e)]
            spread = max(abs(v - ref) for v in e.values()) / abs(ref)
            print(f"\nε_A = {eps:g}: energies of {', '.join(e)} agree to {spread:.1e} (relative)")
    if args.out:
        with open(args.out, "w") as fh:
            json.dump({"generation": gen, "relax": rows}, fh, indent=2)


if __name__ == "__main__":
    main()
