"""Benchmark: relaxing one endothelial-cell network (SPEC §1, §3, §4).

Builds random HUVEC networks (``cellase.build.endothelial_cell``) and solves
the cell boundary value problem (activated fibres, FA nodes held at their
prescribed displacement) for the two load cases of SPEC §4 (substrate area
strain 0 and 0.1) with three engines: cellase's sparse Newton and ASE's FIRE
and LBFGSLineSearch (what ``cellase.relax(engine="lbfgs")`` uses) on the same
:class:`cellase.calculators.NetworkCalculator`.

Printed (Markdown):

1. Solver table: iterations and wall time to reach a free-force 2-norm of
   1 pN (1e-3 nN, the reference's criterion) and 1e-9 nN, for the raw Voronoi
   network (``min_fibre_length = 0``) and the default one (the shipped input's value).
2. Agreement: distance of the FIRE/LBFGS states to Newton's minimum.
3. Minimum-fibre-length study: network size, Newton cost and how aggregate
   FA traction measures differ from the raw network of the same seed.

Each run mirrors :func:`cellase.relax` (``cellase.relaxation.prepare`` plus
an activated ``NetworkCalculator``) but drives the optimiser's ``irun``
directly, once to the tight tolerance, and records the first iteration at
which the residual dropped below 1 pN. The time spent in that per-iteration
check is measured and subtracted from every timing (its share is printed).
Newton is cross-checked against ``cellase.relax`` itself.

Run ``python benchmarks/relax_single_cell.py`` (about 7 minutes on 2 cores)
or ``--quick`` for a smoke run of seconds; ``--out raw.json`` keeps the raw
numbers.
"""

from __future__ import annotations

import os

# one BLAS thread: ASE's FIRE spends ~40 ms per np.vdot with OpenBLAS threads on (FACTS.md)
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402
from collections.abc import Callable, Iterable, Sequence  # noqa: E402
from dataclasses import asdict, dataclass, field  # noqa: E402
from typing import Any  # noqa: E402

import ase  # noqa: E402
import numpy as np  # noqa: E402
import scipy  # noqa: E402
from ase import Atoms  # noqa: E402
from numpy.typing import NDArray  # noqa: E402

import cellase  # noqa: E402
from cellase.calculators import NetworkCalculator  # noqa: E402
from cellase.materials import load_params  # noqa: E402
from cellase.optimize import Newton  # noqa: E402
from cellase.relaxation import ase_optimizer, prepare  # noqa: E402

LOOSE = 1e-3  # nN: the reference's 1 pN on the global force 2-norm
TIGHT = 1e-9  # nN
LOAD_CASES = (0.0, 0.1)  # substrate area strain (SPEC §4)
RAW = 0.0  # min_fibre_length of the raw network [µm]
DEFAULT = float(load_params()["min_fibre_length"])  # the shipped default [µm]
ENGINES = ("newton", "fire", "lbfgs")
ENGINE_NAMES = {"newton": "Newton", "fire": "ASE FIRE", "lbfgs": "ASE LBFGSLineSearch"}
NETWORK_NAMES = {RAW: "raw (0 µm)", DEFAULT: f"default ({DEFAULT:g} µm)"}


# --------------------------------------------------------------------------
# one relaxation
# --------------------------------------------------------------------------


@dataclass
class Run:
    """Raw numbers of one relaxation (times in s, forces in nN, lengths in µm)."""

    seed: int
    min_fibre_length: float
    area_strain: float
    engine: str
    n_nodes: int
    n_bonds: int
    n_fa: int
    cap: int
    initial_residual: float
    loose_iter: int | None = None  # first iteration with residual < LOOSE
    loose_time: float | None = None
    tight_iter: int | None = None
    tight_time: float | None = None
    n_iter: int = 0
    wall_time: float = 0.0  # whole run, check time excluded
    check_time: float = 0.0  # spent in the per-iteration residual check (excluded)
    final_residual: float = float("nan")
    best_residual: float = float("nan")
    n_modified: int | None = None
    n_factorizations: int | None = None
    n_evaluations: int | None = None
    warnings: list[str] = field(default_factory=list)
    mean_fa_force: float = float("nan")  # final state
    total_fa_force: float = float("nan")
    contractile_moment: float = float("nan")  # trace of sum_k x_k (x) f_k [nN µm]
    # agreement with Newton's minimum of the same network and load (filled later)
    dx_loose: float | None = None
    df_loose: float | None = None
    dx_final: float | None = None
    df_final: float | None = None


@dataclass
class States:
    """Positions (n, 2) and FA forces (n_FA, 2) kept for the agreement table."""

    pos_loose: NDArray | None = None
    fa_loose: NDArray | None = None
    pos_final: NDArray | None = None
    fa_final: NDArray | None = None


def traction_measures(positions: NDArray, fa_forces: NDArray) -> tuple[float, float, float]:
    """Mean and total FA force magnitude [nN] and the contractile moment tr M [nN·µm]."""
    mag = np.linalg.norm(fa_forces, axis=1)
    return float(mag.mean()), float(mag.sum()), float(np.einsum("ij,ij->", positions, fa_forces))


def make_optimizer(engine: str, atoms: Atoms) -> Any:
    """The optimiser of *engine* as :func:`cellase.relax` builds it."""
    if engine == "newton":
        return Newton(atoms, logfile=None, norm="l2")
    return ase_optimizer(engine)(atoms, logfile=None)


def relax_run(
    cell: Atoms, seed: int, mfl: float, area_strain: float, engine: str, cap: int
) -> tuple[Run, States]:
    """Relax *cell* to TIGHT (at most *cap* iterations), noting the first LOOSE crossing."""
    info = cellase.summary(cell)
    work = prepare(cell, area_strain)
    work.calc = NetworkCalculator(activated=True)
    opt = make_optimizer(engine, work)
    fa_idx = np.flatnonzero(work.arrays["fa"])
    run = Run(
        seed=seed,
        min_fibre_length=mfl,
        area_strain=area_strain,
        engine=engine,
        n_nodes=info["n_nodes"],
        n_bonds=info["n_bonds"],
        n_fa=info["n_fa"],
        cap=cap,
        initial_residual=float(np.linalg.norm(work.get_forces()[:, :2])),
    )
    states = States()
    best = np.inf
    check = 0.0
    residual = run.initial_residual
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t0 = time.perf_counter()
        for _ in opt.irun(fmax=0.0, steps=cap):  # fmax=0: we stop on the 2-norm ourselves
            tc = time.perf_counter()
            elapsed = tc - t0 - check
            residual = float(np.linalg.norm(work.get_forces()[:, :2]))
            best = min(best, residual)
            done = residual < TIGHT
            if run.loose_iter is None and residual < LOOSE:
                run.loose_iter, run.loose_time = int(opt.nsteps), elapsed
                states.pos_loose = work.positions[:, :2].copy()
                states.fa_loose = work.get_forces(apply_constraint=False)[fa_idx, :2].copy()
            if done:
                run.tight_iter, run.tight_time = int(opt.nsteps), elapsed
            check += time.perf_counter() - tc
            if done:
                break
        run.wall_time = time.perf_counter() - t0 - check
    run.check_time = check
    run.warnings = sorted({str(w.message) for w in caught})
    run.n_iter = int(opt.nsteps)
    run.final_residual = residual
    run.best_residual = float(best)
    for name in ("n_modified", "n_factorizations", "n_evaluations"):
        setattr(run, name, getattr(opt, name, None))  # Newton only (n_modified may not exist)
    states.pos_final = work.positions[:, :2].copy()
    states.fa_final = work.get_forces(apply_constraint=False)[fa_idx, :2].copy()
    run.mean_fa_force, run.total_fa_force, run.contractile_moment = traction_measures(
        work.positions[fa_idx, :2], states.fa_final
    )
    return run, states


def relax_api(cell: Atoms, area_strain: float, fmax: float, steps: int) -> dict[str, Any]:
    """``cellase.relax`` (Newton) with its non-convergence RuntimeWarning caught and recorded."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = cellase.relax(cell, area_strain=area_strain, engine="newton", fmax=fmax, steps=steps)
    return {
        "fmax": fmax,
        "n_iter": res.n_iter,
        "wall_time": res.wall_time,
        "converged": res.converged,
        "residual": res.residual,
        "fa_forces": res.fa_forces,
        "warnings": sorted({str(w.message) for w in caught}),
    }


# --------------------------------------------------------------------------
# formatting
# --------------------------------------------------------------------------


def _fmt(x: float, spec: str) -> str:
    return format(x, spec)


def spread(values: Sequence[float], spec: str = ".3g") -> str:
    """``median (min–max)`` of *values*, or the single value."""
    v = np.asarray(values, float)
    if len(v) == 0:
        return "—"
    if len(v) == 1:
        return _fmt(float(v[0]), spec)
    return (
        f"{_fmt(float(np.median(v)), spec)} "
        f"({_fmt(float(v.min()), spec)}–{_fmt(float(v.max()), spec)})"
    )


def _cap_text(runs: Sequence[Run]) -> str:
    caps = sorted({r.n_iter for r in runs})
    cap = str(caps[0]) if len(caps) == 1 else f"{caps[0]}–{caps[-1]}"
    return f"not reached (residual {spread([r.final_residual for r in runs], '.2g')} after {cap})"


def iter_cell(runs: Sequence[Run], which: str) -> str:
    """Iterations to a tolerance ('loose' or 'tight') over seeds, or the capped state."""
    got = [r for r in runs if getattr(r, f"{which}_iter") is not None]
    missed = [r for r in runs if getattr(r, f"{which}_iter") is None]
    text = spread([getattr(r, f"{which}_iter") for r in got], ".0f") if got else ""
    if not missed:
        return text
    if not got:
        return _cap_text(missed)
    return f"{text} in {len(got)}/{len(runs)}; {len(missed)}× {_cap_text(missed)}"


def time_cell(runs: Sequence[Run], which: str) -> str:
    got = [getattr(r, f"{which}_time") for r in runs if getattr(r, f"{which}_time") is not None]
    if len(got) == len(runs):
        return spread(got)
    capped = [r.wall_time for r in runs if getattr(r, f"{which}_time") is None]
    text = f"— ({spread(capped)} at cap)"
    return text if not got else f"{spread(got)} in {len(got)}/{len(runs)}; {text}"


def md_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def network_name(mfl: float) -> str:
    return NETWORK_NAMES.get(mfl, f"{mfl:g} µm")


# --------------------------------------------------------------------------
# machine
# --------------------------------------------------------------------------


def machine_info() -> dict[str, Any]:
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    info: dict[str, Any] = {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="minutes"),
        "nproc": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "cpu_count": os.cpu_count(),
        "cpu": cpu,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "ase": ase.__version__,
        "cellase": cellase.__version__,
        "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS"),
        "loadavg_1min": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
    }
    try:
        from threadpoolctl import threadpool_info

        info["blas"] = [
            f"{d.get('internal_api')} {d.get('version')} ({d.get('num_threads')} thread(s))"
            for d in threadpool_info()
            if d.get("user_api") == "blas"
        ]
    except ImportError:
        pass
    return info


# --------------------------------------------------------------------------
# the benchmark
# --------------------------------------------------------------------------


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--seeds", default="0,1,2", help="comma-separated network seeds (default 0,1,2)"
    )
    p.add_argument("--quick", action="store_true", help="smoke run: first seed, short caps")
    p.add_argument("--out", help="write the raw numbers to this JSON file")
    p.add_argument("--fire-steps", type=int, default=20000, help="FIRE cap (default 20000)")
    p.add_argument("--lbfgs-steps", type=int, default=5000, help="LBFGS cap (default 5000)")
    p.add_argument(
        "--newton-steps",
        type=int,
        default=1000,
        help="Newton cap (default 1000, as cellase.relax)",
    )
    p.add_argument(
        "--lengths",
        default="0,0.02,0.25,0.5,0.75,1.0",
        help="min_fibre_length values of the study [µm]; 0.02 merges only a handful of bonds "
        "and measures the FA re-draw noise (default 0,0.02,0.25,0.5,0.75,1.0)",
    )
    args = p.parse_args(argv)
    args.seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    args.lengths = sorted({float(s) for s in args.lengths.split(",") if s.strip()} | {RAW})
    if args.quick:
        args.seeds = args.seeds[:1]
        args.fire_steps = min(args.fire_steps, 300)
        args.lbfgs_steps = min(args.lbfgs_steps, 150)
        args.lengths = [x for x in args.lengths if x in (RAW, 0.02, DEFAULT, 1.0)]
    return args


def warm_up(cell: Atoms) -> None:
    """First calls of splu, the calculator and the ASE optimisers, off the clock."""
    for engine in ENGINES:
        relax_run(cell, -1, DEFAULT, 0.1, engine, 3)


def solver_table(runs: dict[tuple, Run], seeds: Sequence[int]) -> str:
    rows = []
    for mfl in (RAW, DEFAULT):
        for eps in LOAD_CASES:
            for engine in ENGINES:
                rs = [runs[(s, mfl, eps, engine)] for s in seeds]
                rows.append(
                    [
                        network_name(mfl),
                        f"{eps:g}",
                        spread([r.n_nodes for r in rs], ".0f"),
                        spread([r.n_bonds for r in rs], ".0f"),
                        ENGINE_NAMES[engine],
                        iter_cell(rs, "loose"),
                        time_cell(rs, "loose"),
                        iter_cell(rs, "tight"),
                        time_cell(rs, "tight"),
                    ]
                )
    header = [
        "network",
        "ε_A",
        "nodes",
        "bonds",
        "engine",
        "iterations to 1 pN",
        "time to 1 pN [s]",
        "iterations to 1e-9 nN",
        "time to 1e-9 nN [s]",
    ]
    return md_table(header, rows)


def fill_agreement(runs: dict[tuple, Run], states: dict[tuple, States]) -> None:
    """Distances of every run's states to Newton's minimum of the same network and load."""
    for key, run in runs.items():
        seed, mfl, eps, _ = key
        ref_key = (seed, mfl, eps, "newton")
        if ref_key not in runs:
            continue
        ref = states[ref_key]
        st = states[key]

        def dist(a: NDArray | None, b: NDArray | None) -> float | None:
            if a is None or b is None:
                return None
            return float(np.max(np.linalg.norm(a - b, axis=1)))

        run.dx_loose = dist(st.pos_loose, ref.pos_final)
        run.df_loose = dist(st.fa_loose, ref.fa_final)
        if run.engine != "newton":
            run.dx_final = dist(st.pos_final, ref.pos_final)
            run.df_final = dist(st.fa_final, ref.fa_final)


def _opt_spread(values: Sequence[float | None], spec: str = ".2g") -> str:
    v = [x for x in values if x is not None]
    return spread(v, spec) if v else "—"


def agreement_table(runs: dict[tuple, Run], seeds: Sequence[int]) -> str:
    rows = []
    for mfl in (RAW, DEFAULT):
        for eps in LOAD_CASES:
            for engine in ENGINES:
                rs = [runs[(s, mfl, eps, engine)] for s in seeds]
                n_ok = sum(r.loose_iter is not None for r in rs)
                end = "—"
                if engine != "newton":
                    end = (
                        f"{_opt_spread([r.dx_final for r in rs])} µm, "
                        f"{_opt_spread([r.df_final for r in rs])} nN "
                        f"(residual {spread([r.final_residual for r in rs], '.2g')})"
                    )
                rows.append(
                    [
                        network_name(mfl),
                        f"{eps:g}",
                        ENGINE_NAMES[engine],
                        f"{n_ok}/{len(rs)}",
                        _opt_spread([r.dx_loose for r in rs]),
                        _opt_spread([r.df_loose for r in rs]),
                        end,
                    ]
                )
    header = [
        "network",
        "ε_A",
        "engine",
        "reached 1 pN",
        "max node distance at 1 pN [µm]",
        "max FA-force difference at 1 pN [nN]",
        "at the end of the run: distance, FA-force difference",
    ]
    return md_table(header, rows)


def _rel(run: Run, raw: Run, name: str) -> float:
    return 100.0 * (getattr(run, name) / getattr(raw, name) - 1.0)


def length_table(runs: dict[tuple, Run], seeds: Sequence[int], lengths: Sequence[float]) -> str:
    rows = []
    for eps in LOAD_CASES:
        for mfl in lengths:
            rs = [runs[(s, mfl, eps, "newton")] for s in seeds]
            raws = [runs[(s, RAW, eps, "newton")] for s in seeds]
            frac = [
                100.0 * r.n_modified / r.n_iter
                for r in rs
                if r.n_modified is not None and r.n_iter > 0
            ]

            def rel(
                name: str, rs: list[Run] = rs, raws: list[Run] = raws, mfl: float = mfl
            ) -> str:
                if mfl == RAW:
                    return "—"
                return spread([_rel(r, r0, name) for r, r0 in zip(rs, raws, strict=True)], "+.1f")

            rows.append(
                [
                    f"{mfl:g}",
                    f"{eps:g}",
                    spread([r.n_nodes for r in rs], ".0f"),
                    spread([r.n_bonds for r in rs], ".0f"),
                    iter_cell(rs, "tight"),
                    time_cell(rs, "tight"),
                    spread(frac, ".0f") if frac else "n/a",
                    spread([r.mean_fa_force for r in rs], ".3f"),
                    rel("mean_fa_force"),
                    rel("total_fa_force"),
                    spread([r.contractile_moment for r in rs], ".4g"),
                    rel("contractile_moment"),
                ]
            )
    header = [
        "min_fibre_length [µm]",
        "ε_A",
        "nodes",
        "bonds",
        "Newton iterations to 1e-9 nN",
        "time [s]",
        "modified-Hessian iterations [%]",
        "mean FA force [nN]",
        "Δ mean ‖f‖ [%]",
        "Δ Σ‖f‖ [%]",
        "tr M [nN·µm]",
        "Δ tr M [%]",
    ]
    return md_table(header, rows)


def cross_check(
    runs: dict[tuple, Run], api: dict[tuple, dict[str, Any]], states: dict[tuple, States]
) -> list[str]:
    """Compare the direct Newton runs with ``cellase.relax`` at both tolerances."""
    lines = []
    for fmax, which in ((LOOSE, "loose"), (TIGHT, "tight")):
        same, ratios, dfs, warn = 0, [], [], []
        keys = [k for k in api if k[-1] == fmax]
        for key in keys:
            res = api[key]
            run = runs[(*key[:3], "newton")]
            it = getattr(run, f"{which}_iter")
            same += it is not None and res["n_iter"] == it
            t = getattr(run, f"{which}_time")
            if t:
                ratios.append(res["wall_time"] / t)
            if which == "tight":
                dfs.append(
                    float(np.max(np.abs(res["fa_forces"] - states[(*key[:3], "newton")].fa_final)))
                )
            warn += res["warnings"]
        text = (
            f"- `cellase.relax(engine='newton', fmax={fmax:g})`: same iteration count as the "
            f"direct run in {same}/{len(keys)} cases; its wall_time / the direct run's time "
            f"= {spread(ratios, '.2f')}"
        )
        if dfs:
            text += f"; max FA-force difference {max(dfs):.2g} nN"
        if warn:
            text += f"; {len(warn)} RuntimeWarning(s), e.g. “{warn[0]}”"
        lines.append(text + ".")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    t_start = time.perf_counter()
    minfo = machine_info()
    say: Callable[..., None] = print
    say("# Single-cell relaxation benchmark\n")
    say(
        f"{minfo['date']}; {minfo['nproc']} CPU(s) available ({minfo['cpu']}); "
        f"Python {minfo['python']}, numpy {minfo['numpy']}, scipy {minfo['scipy']}, "
        f"ase {minfo['ase']}, cellase {minfo['cellase']}; "
        f"OPENBLAS_NUM_THREADS={minfo['OPENBLAS_NUM_THREADS']}"
        + (f"; BLAS: {', '.join(minfo['blas'])}" if minfo.get("blas") else "")
    )
    say(
        f"\nseeds {args.seeds}; caps: Newton {args.newton_steps}, FIRE {args.fire_steps}, "
        f"LBFGS {args.lbfgs_steps} iterations; residual = 2-norm of the free-node forces; "
        "cells show median (min–max) over seeds\n"
    )
    sys.stdout.flush()

    caps = {"newton": args.newton_steps, "fire": args.fire_steps, "lbfgs": args.lbfgs_steps}
    cells: dict[tuple[int, float], Atoms] = {}
    for seed in args.seeds:
        for mfl in sorted(set(args.lengths) | {RAW, DEFAULT}):
            cells[(seed, mfl)] = cellase.build.endothelial_cell(
                params={"min_fibre_length": mfl}, seed=seed
            )
    warm_up(cells[(args.seeds[0], DEFAULT)])

    runs: dict[tuple, Run] = {}
    states: dict[tuple, States] = {}
    api: dict[tuple, dict[str, Any]] = {}
    for seed in args.seeds:
        for mfl in (RAW, DEFAULT):
            for eps in LOAD_CASES:
                cell = cells[(seed, mfl)]
                for engine in ENGINES:
                    key = (seed, mfl, eps, engine)
                    runs[key], states[key] = relax_run(cell, seed, mfl, eps, engine, caps[engine])
                    r = runs[key]
                    print(
                        f"  [{time.perf_counter() - t_start:6.1f} s] seed {seed} "
                        f"mfl {mfl:g} ε_A {eps:g} {engine}: {r.n_iter} it, "
                        f"{r.wall_time:.2f} s, residual {r.final_residual:.2e}",
                        file=sys.stderr,
                    )
                for fmax in (LOOSE, TIGHT):
                    api[(seed, mfl, eps, fmax)] = relax_api(cell, eps, fmax, args.newton_steps)
    for seed in args.seeds:
        for mfl in args.lengths:
            for eps in LOAD_CASES:
                key = (seed, mfl, eps, "newton")
                if key not in runs:
                    runs[key], states[key] = relax_run(
                        cells[(seed, mfl)], seed, mfl, eps, "newton", caps["newton"]
                    )
    fill_agreement(runs, states)

    say("## 1. Solvers: iterations and wall time to a free-force 2-norm of 1 pN and 1e-9 nN\n")
    say(solver_table(runs, args.seeds))
    say("")
    for line in cross_check(runs, api, states):
        say(line)
    shares = [r.check_time / (r.wall_time + r.check_time) for r in runs.values() if r.n_iter]
    per_it = {
        e: [r.wall_time / r.n_iter for r in runs.values() if r.engine == e and r.n_iter]
        for e in ENGINES
    }
    say(
        "- The per-iteration residual check (the stop test `cellase.relax` also makes) took "
        f"{spread([100 * s for s in shares], '.2f')} % of each run and is excluded from the "
        "times."
    )
    say(
        "- Cost per iteration [ms]: "
        + ", ".join(f"{ENGINE_NAMES[e]} {spread([1e3 * x for x in v])}" for e, v in per_it.items())
        + "."
    )
    warned = sorted({w for r in runs.values() for w in r.warnings})
    if warned:
        say(f"- Warnings during the runs: {'; '.join(warned)}.")

    say("\n## 2. Agreement with Newton's minimum (1e-9 nN) of the same network and load\n")
    say(agreement_table(runs, args.seeds))

    say("\n## 3. Minimum fibre length (Newton to 1e-9 nN; Δ: relative to the raw network, 0 µm)\n")
    say(length_table(runs, args.seeds, args.lengths))
    same_nfa = all(
        runs[(s, m, e, "newton")].n_fa == runs[(s, RAW, e, "newton")].n_fa
        for s in args.seeds
        for m in args.lengths
        for e in LOAD_CASES
    )
    say(
        "\n- FA nodes (and SFs) are drawn after merging, so every row has its own FA set: "
        "the 0.02 µm row (a handful of bonds merged) measures that re-draw noise. "
        + (
            "n_FA itself is the same in every row of a seed, so Δ mean ‖f‖ = Δ Σ‖f‖."
            if same_nfa
            else "n_FA differs between rows."
        )
    )
    say("- tr M = Σ_k x_k · f_k over FAs (f: force of the network on the FA; < 0 is contractile).")
    total = time.perf_counter() - t_start
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    say(
        f"\nTotal run time: {total:.0f} s (1-min load average {minfo['loadavg_1min']:.2f} at the "
        f"start, {load:.2f} at the end)."
    )

    if args.out:
        payload = {
            "machine": minfo,
            "args": {k: v for k, v in vars(args).items()},
            "tolerances": {"loose": LOOSE, "tight": TIGHT},
            "runs": [asdict(r) for r in runs.values()],
            "relax_api": [
                {
                    "seed": k[0],
                    "min_fibre_length": k[1],
                    "area_strain": k[2],
                    **{n: v for n, v in res.items() if n != "fa_forces"},
                }
                for k, res in api.items()
            ],
            "total_time": total,
        }
        with open(args.out, "w", encoding="utf-8") as fh:
            json.dump(payload, fh, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
