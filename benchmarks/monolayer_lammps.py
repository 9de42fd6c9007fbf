"""Benchmark: LAMMPS CG on a whole monolayer, on 1 and 2 MPI ranks.

Builds ``cellase.build.monolayer(seed=0)`` (203 cells over 1 mm², ~300k nodes,
~500k bonds), prepares both load cases of SPEC §4 (substrate area strain 0
and 0.1: ``cellase.relaxation.prepare``, FA nodes held) and relaxes each with
LAMMPS CG + ``min_modify line forcezero`` to a global free-force 2-norm of
1 pN (1e-3 nN) through :func:`cellase.calculators.lammps_mpi.minimize_mpi` on
1 and on 2 ranks (``mpiexec -n``). ``minimize_mpi(ranks=1)`` is the in-process
``LammpsCalculator.minimize`` bit for bit (``tests/test_lammps_mpi.py``), so
the 1-rank row is also the in-process number; ``--in-process`` runs that too.

Printed (Markdown):

1. The system: nodes, bonds, FAs, longest bond, the ghost cut-off, set-up
   costs (in-process ``LammpsCalculator`` set-up, data file, ``read_data``).
2. Runs: iterations, force evaluations, final residual, stop reason, wall
   time, time per evaluation, ghosts and peak resident memory per rank.
3. 1 against 2 ranks: max node distance, energy and FA-force differences.
4. Ghost cut-off cost on 2 ranks: a fixed number of CG iterations at several
   ``comm_modify cutoff`` values (ghost atoms, time per evaluation).

Caps: ``--steps`` (default 200000 iterations) and ``--max-time`` (default
3600 s per minimisation, LAMMPS ``timer timeout``); a run that hits one is
reported with the residual it reached. Run in the background::

    OPENBLAS_NUM_THREADS=1 nohup python benchmarks/monolayer_lammps.py > ml.md 2> ml.log &

``--cells 20 --area 98520`` measures a 20-cell monolayer (scaling);
``--quick`` is a smoke run (4 small cells, seconds).
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import numpy as np  # noqa: E402

import cellase  # noqa: E402
from cellase.calculators import LammpsCalculator  # noqa: E402
from cellase.calculators.lammps_mpi import default_ghost_cutoff, minimize_mpi  # noqa: E402
from cellase.relaxation import prepare  # noqa: E402
from cellase.topology import get_bonds  # noqa: E402


def log(*a: Any) -> None:
    print(*a, file=sys.stderr, flush=True)


def rss_mb() -> float:
    for line in open("/proc/self/status", encoding="ascii"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def g(x: float, digits: int = 3) -> str:
    return "—" if x is None or not np.isfinite(x) else f"{x:.{digits}g}"


def run_record(res, strain: float, label: str, steps: int) -> dict[str, Any]:
    capped = res.stop_reason in ("max iterations", "max force evaluations")
    capped = capped or res.stop_reason == "walltime limit reached"
    return {
        "strain": strain,
        "engine": label,
        "ranks": res.ranks,
        "world_size": res.world_size,
        "n_iter": res.n_iter,
        "n_evaluations": res.n_evaluations,
        "residual": res.residual,
        "fnorm": res.fnorm,
        "stop_reason": res.stop_reason,
        "capped": capped,
        "converged": res.converged,
        "wall_time": res.wall_time,
        "setup_time": res.setup_time,
        "write_time": res.write_time,
        "total_time": res.total_time,
        "energy": res.energy,
        "ghost_cutoff": res.ghost_cutoff,
        "rank_stats": res.rank_stats,
        "peak_rss_mb": res.peak_rss_mb,
        "sum_rss_mb": res.sum_rss_mb,
        "steps_cap": steps,
    }


def load_cached(folder: str | None, key: str) -> dict[str, Any] | None:
    """A finished run saved by :func:`save_cached`, or None."""
    if not folder or not os.path.isfile(os.path.join(folder, key + ".npz")):
        return None
    with np.load(os.path.join(folder, key + ".npz"), allow_pickle=False) as z:
        return {
            "rec": json.loads(str(z["rec"])),
            "positions": z["positions"].copy(),
            "fa_forces": z["fa_forces"].copy(),
        }


def save_cached(folder: str | None, key: str, got: dict[str, Any]) -> None:
    if not folder:
        return
    os.makedirs(folder, exist_ok=True)
    tmp = os.path.join(folder, f".{key}.tmp.npz")
    np.savez(
        tmp,
        rec=np.array(json.dumps(got["rec"], default=float)),
        positions=got["positions"],
        fa_forces=got["fa_forces"],
    )
    os.replace(tmp, os.path.join(folder, key + ".npz"))


def in_process_setup(work) -> dict[str, Any]:
    """The in-process LammpsCalculator's set-up at this size (first energy call)."""
    w = work.copy()
    before = rss_mb()
    calc = LammpsCalculator(activated=True)
    w.calc = calc
    t0 = time.perf_counter()
    w.get_potential_energy()
    first = time.perf_counter() - t0
    out = {"setup_seconds": calc.setup_seconds, "first_call": first, "rss_gain_mb": 0.0}
    out["rss_gain_mb"] = rss_mb() - before
    calc.close()
    return out


def in_process_minimize(work, fmax: float, steps: int) -> dict[str, Any]:
    w = work.copy()
    calc = LammpsCalculator(activated=True)
    w.calc = calc
    t0 = time.perf_counter()
    st = calc.minimize(w, fmax=fmax, steps=steps)
    total = time.perf_counter() - t0
    rec = {
        "engine": "LammpsCalculator.minimize (in-process)",
        "n_iter": st.n_iter,
        "n_evaluations": st.n_evaluations,
        "residual": st.residual,
        "stop_reason": st.stop_reason,
        "wall_time": st.wall_time,
        "setup_time": calc.setup_seconds,
        "total_time": total,
        "energy": float(calc.results["energy"]),
        "positions": w.positions.copy(),
    }
    calc.close()
    return rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cells", type=int, default=None, help="cells (default 203)")
    ap.add_argument("--area", type=float, default=None, help="domain area [µm²] (default 1e6)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--strains", default="0,0.1")
    ap.add_argument("--ranks", default="1,2")
    ap.add_argument("--fmax", type=float, default=1e-3, help="free-force 2-norm [nN]")
    ap.add_argument("--steps", type=int, default=200_000, help="CG iteration cap")
    ap.add_argument("--max-time", type=float, default=3600.0, help="seconds per minimisation")
    ap.add_argument("--cutoff-steps", type=int, default=500, help="0: skip the cut-off study")
    ap.add_argument("--cutoffs", default="", help="cut-offs [µm] of the study (default: auto)")
    ap.add_argument("--in-process", action="store_true", help="also LammpsCalculator.minimize")
    ap.add_argument("--quick", action="store_true", help="4 small cells, smoke run")
    ap.add_argument("--out", default=None, help="raw numbers as JSON")
    ap.add_argument(
        "--cache", default=None, help="directory keeping each finished run (re-used on a rerun)"
    )
    args = ap.parse_args(argv)
    if args.quick:
        args.cells, args.area = args.cells or 4, args.area or 4 * 4926.0
        args.max_time = min(args.max_time, 60.0)
        args.cutoff_steps = min(args.cutoff_steps, 200)
    strains = [float(s) for s in args.strains.split(",") if s]
    ranks = [int(r) for r in args.ranks.split(",") if r]
    t_all = time.perf_counter()
    stamp = datetime.datetime.now(datetime.UTC).isoformat(timespec="minutes")
    try:
        cpu = next(
            ln.split(":", 1)[1].strip()
            for ln in open("/proc/cpuinfo", encoding="ascii")
            if ln.startswith("model name")
        )
    except (OSError, StopIteration):
        cpu = platform.processor()
    print(
        f"{stamp}; {os.cpu_count()} CPU(s) ({cpu}); Python {platform.python_version()}, "
        f"numpy {np.__version__}, cellase {cellase.__version__}; "
        f"1-min load average {os.getloadavg()[0]:.2f}\n"
    )

    log("building the monolayer ...")
    t0 = time.perf_counter()
    ml = cellase.build.monolayer(n_cells=args.cells, area=args.area, seed=args.seed)
    build_time = time.perf_counter() - t0
    bonds = get_bonds(ml)
    n_cells = int(np.unique(ml.arrays["cell_id"]).size)
    log(f"built {len(ml)} nodes, {len(bonds)} bonds in {build_time:.1f} s")
    raw: dict[str, Any] = {"args": vars(args), "build_time": build_time, "runs": []}

    works = {eps: prepare(ml, eps) for eps in strains}
    first = works[strains[0]]
    lengths = bonds.lengths(first.positions)
    cut = default_ghost_cutoff(first)
    log("in-process LammpsCalculator set-up ...")
    setup = in_process_setup(first)
    raw["in_process_setup"] = setup

    print("### System\n")
    print("| cells | nodes | bonds | FAs | longest bond [µm] | default ghost cut-off [µm] |")
    print("|---|---|---|---|---|---|")
    print(
        f"| {n_cells} | {len(ml)} | {len(bonds)} | {int(ml.arrays['fa'].sum())} | "
        f"{lengths.max():.1f} | {cut:.1f} |"
    )
    print(
        f"\nBuild {build_time:.1f} s. In-process `LammpsCalculator` set-up (one `bond_coeff` "
        f"and one `create_bonds` per bond): {setup['setup_seconds']:.2f} s, "
        f"+{setup['rss_gain_mb']:.0f} MB resident.\n"
    )

    results: dict[tuple[float, Any], dict[str, Any]] = {}
    rows = []
    for eps in strains:
        for r in ranks:
            key = f"c{n_cells}-n{len(ml)}-s{args.seed}-e{eps:g}-r{r}-f{args.fmax:g}-"
            key += f"it{args.steps}-t{args.max_time:g}"
            got = load_cached(args.cache, key)
            if got is None:
                log(f"eps_A = {eps:g}, {r} rank(s) ...")
                res = minimize_mpi(
                    works[eps],
                    ranks=r,
                    fmax=args.fmax,
                    steps=args.steps,
                    max_time=args.max_time,
                    timeout=args.max_time + 1800,
                )
                log(f"  {res}")
                got = {
                    "rec": run_record(res, eps, f"minimize_mpi ranks={r}", args.steps),
                    "positions": res.atoms.positions,
                    "fa_forces": res.fa_forces,
                }
                save_cached(args.cache, key, got)
            else:
                log(f"eps_A = {eps:g}, {r} rank(s): from the cache ({key})")
            results[(eps, r)] = got
            raw["runs"].append(got["rec"])
            rows.append(got["rec"])
        if args.in_process:
            log(f"eps_A = {eps:g}, in-process ...")
            rec = in_process_minimize(works[eps], args.fmax, args.steps)
            rec["strain"] = eps
            results[(eps, "in-process")] = rec
            raw["runs"].append({k: v for k, v in rec.items() if k != "positions"})
            log(f"  {rec['stop_reason']} {rec['residual']:.3e} after {rec['wall_time']:.1f} s")

    print(f"### Runs: LAMMPS CG + forcezero to a free-force 2-norm of {args.fmax:g} nN\n")
    print(
        f"Caps: {args.steps} iterations, {args.max_time:g} s per minimisation "
        "(`timer timeout`); ✗ = cap hit or CG stalled. Times in seconds; memory = peak "
        "resident set (VmHWM) of each rank.\n"
    )
    print(
        "| ε_A | ranks | data file + read_data [s] | iterations | force evaluations | "
        "final residual [nN] | stop | minimize wall [s] | ms / evaluation | "
        "atoms / ghosts per rank | peak RSS per rank [MB] | total [s] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for rec in rows:
        mark = "" if rec["converged"] else " ✗"
        per = ", ".join(f"{s.get('nlocal')}/{s.get('nghost')}" for s in rec["rank_stats"])
        mem = ", ".join(f"{s.get('peak_rss_mb', float('nan')):.0f}" for s in rec["rank_stats"])
        ms = 1e3 * rec["wall_time"] / max(rec["n_evaluations"], 1)
        print(
            f"| {rec['strain']:g} | {rec['ranks']} | {rec['write_time']:.1f} + "
            f"{rec['setup_time']:.1f} | {rec['n_iter']} | {rec['n_evaluations']} | "
            f"{rec['residual']:.3g}{mark} | {rec['stop_reason']} | {rec['wall_time']:.1f} | "
            f"{ms:.2f} | {per} | {mem} | {rec['total_time']:.0f} |"
        )
    for eps in strains:
        rec = results.get((eps, "in-process"))
        if rec:
            ms = 1e3 * rec["wall_time"] / max(rec["n_evaluations"], 1)
            print(
                f"| {eps:g} | 1 (in-process) | {rec['setup_time']:.1f} | {rec['n_iter']} | "
                f"{rec['n_evaluations']} | {rec['residual']:.3g} | {rec['stop_reason']} | "
                f"{rec['wall_time']:.1f} | {ms:.2f} | — | — | {rec['total_time']:.0f} |"
            )

    if len(ranks) > 1:
        print("\n### Same minimum? 1 rank against the others\n")
        print(
            "| ε_A | ranks | max node distance [µm] | energy difference [nN·µm] | "
            "relative | max FA-force difference [nN] | both below fmax |"
        )
        print("|---|---|---|---|---|---|---|")
        for eps in strains:
            a = results.get((eps, ranks[0]))
            for r in ranks[1:]:
                b = results.get((eps, r))
                if a is None or b is None:
                    continue
                d = np.abs(a["positions"] - b["positions"]).max()
                de = b["rec"]["energy"] - a["rec"]["energy"]
                df = np.abs(a["fa_forces"] - b["fa_forces"]).max()
                both = "yes" if a["rec"]["converged"] and b["rec"]["converged"] else "no"
                raw.setdefault("agreement", []).append(
                    {"strain": eps, "ranks": [ranks[0], r], "max_dx": d, "de": de, "dfa": df}
                )
                print(
                    f"| {eps:g} | {ranks[0]} vs {r} | {d:.3g} | {de:.3g} | "
                    f"{de / abs(a['rec']['energy']):.2g} | {df:.3g} | {both} |"
                )
            ip = results.get((eps, "in-process"))
            if a is not None and ip is not None:
                d = np.abs(a["positions"] - ip["positions"]).max()
                print(
                    f"| {eps:g} | {ranks[0]} vs in-process | {d:.3g} | "
                    f"{ip['energy'] - a['rec']['energy']:.3g} | — | — | — |"
                )

    if args.cutoff_steps > 0 and max(ranks) > 1:
        r = max(ranks)
        if args.cutoffs:
            cuts = [float(c) for c in args.cutoffs.split(",")]
        else:
            cuts = [float(np.ceil(lengths.max() + 1.0)), cut, 2 * cut]
        eps = max(strains)
        print(
            f"\n### Ghost cut-off cost: {r} ranks, ε_A = {eps:g}, {args.cutoff_steps} CG "
            "iterations from the prepared state\n"
        )
        print(
            "| comm cut-off [µm] | ghosts per rank | force evaluations | wall [s] | "
            "ms / evaluation | peak RSS per rank [MB] | outcome |"
        )
        print("|---|---|---|---|---|---|---|")
        for c in cuts:
            log(f"cut-off {c:g} ...")
            try:
                res = minimize_mpi(
                    works[eps],
                    ranks=r,
                    fmax=args.fmax,
                    steps=args.cutoff_steps,
                    ghost_cutoff=c,
                    timeout=args.max_time + 1800,
                )
            except cellase.errors.CellaseError as exc:
                print(f"| {c:.1f} | — | — | — | — | — | {str(exc).splitlines()[0][:120]} |")
                continue
            gh = ", ".join(str(s.get("nghost")) for s in res.rank_stats)
            mem = ", ".join(f"{s.get('peak_rss_mb', float('nan')):.0f}" for s in res.rank_stats)
            ms = 1e3 * res.wall_time / max(res.n_evaluations, 1)
            raw.setdefault("cutoffs", []).append(
                {"cutoff": c, **run_record(res, eps, f"cutoff {c:g}", args.cutoff_steps)}
            )
            print(
                f"| {c:.1f} | {gh} | {res.n_evaluations} | {res.wall_time:.1f} | {ms:.2f} | "
                f"{mem} | {res.stop_reason} |"
            )

    total = time.perf_counter() - t_all
    print(
        f"\nTotal run time: {total:.0f} s (1-min load average at the end "
        f"{os.getloadavg()[0]:.2f})."
    )
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            json.dump(raw, fh, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
