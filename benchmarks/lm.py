"""Benchmark: the reference LM scheme, R_cell per iteration, old full step against the searches.

For ``cellase.build.endothelial_cell(seed=s)`` (s = 0..4; cell set
"default"), the literal box rule in a 1.5× larger box ("box123":
``membrane.polygon_box = 123``, with ``membrane.size_rule = "box"`` where
that parameter exists) and, where that parameter exists, the literal rule in
the default box ("box100"), each on
``cellase.substrate.Layer()`` in both load cases (ε_A = 0 and 0.1):

* ``cellase.couple(cell, Layer(), ε_A)`` (monolithic Newton, R_cell < 1e-6 nN):
  the reference state;
* ``cellase.couple(..., method="lm", search=S)`` with the default options
  (10 iterations, tangent Jacobians, no damping) for each search S:
  ``"none"`` is the reference's full per-FA step (the scheme as it was),
  ``"subspace"`` the default.

Per run: R_cell / R_cell(0) after iterations 1, 2, 5 and 10, the number of
cell relaxations with the FAs held (the start's included) and of rejected
steps, the wall time of the ``couple`` call, and the distance of the LM state
from the monolithic one — max and RMS over FAs of ``|u_LM − u_mono|``
relative to the RMS of ``|u_mono|``, and the same for the FA forces f_C.
Prints Markdown tables (per run, then a summary per cell set and search) and,
with ``--out``, writes every run's full history as JSON. About 25 min on
2 cores for two cell sets and the four searches; ``--quick``: seed 0,
default cells, ~1 min.
"""

from __future__ import annotations

import argparse
import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"

import json  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import cellase  # noqa: E402
from cellase.build.geometry import polygon_area  # noqa: E402
from cellase.coupling import LM_SEARCHES  # noqa: E402
from cellase.materials import SCHEMA  # noqa: E402
from cellase.substrate import Layer  # noqa: E402

#: R_cell / R_cell(0) is reported after these iterations.
REPORTED = (1, 2, 5, 10)


def cell_sets() -> dict[str, dict | None]:
    """Named build parameters of the cell sets (None: the package defaults)."""
    has_rule = "membrane.size_rule" in SCHEMA
    big = {"membrane.polygon_box": 123.0}
    if has_rule:
        big["membrane.size_rule"] = "box"
    sets: dict[str, dict | None] = {"default": None, "box123": big}
    if has_rule:
        sets["box100"] = {"membrane.size_rule": "box"}  # the literal rule, default box
    return sets


def rel_errors(a: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    """(max, RMS) over FAs of ``|a_k − ref_k|``, both relative to the RMS of ``|ref_k|``."""
    err = np.linalg.norm(a - ref, axis=1)
    scale = float(np.sqrt(np.mean(np.sum(ref**2, axis=1))))
    return float(err.max()) / scale, float(np.sqrt(np.mean(err**2))) / scale


def run_case(cell, eps: float, searches: list[str]) -> list[dict]:
    """The monolithic reference and one LM run per search, as table rows."""
    t0 = time.perf_counter()
    mono = cellase.couple(cell, Layer(), eps)
    t_mono = time.perf_counter() - t0
    if not mono.converged:
        raise RuntimeError(f"the monolithic reference did not converge: {mono!r}")
    rows = []
    for search in searches:
        t0 = time.perf_counter()
        lm = cellase.couple(cell, Layer(), eps, method="lm", search=search)
        wall = time.perf_counter() - t0
        h = np.asarray(lm.history)
        rows.append(
            {
                "search": search,
                "n_fa": len(lm.fa_indices),
                "history": h.tolist(),
                "ratios": (h / h[0]).tolist(),
                "relaxations": lm.extra["relaxations"],
                "rejected": lm.extra["rejected_steps"],
                "stalled": lm.extra["stalled"],
                "wall": wall,
                "wall_mono": t_mono,
                "du": rel_errors(lm.fa_displacements, mono.fa_displacements),
                "df": rel_errors(lm.fa_forces_cell, mono.fa_forces_cell),
            }
        )
    return rows


def ratio_at(row: dict, it: int) -> str:
    r = row["ratios"]
    return f"{r[it]:.3f}" if it < len(r) else "–"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="0,1,2,3,4", help="cell seeds (default 0,1,2,3,4)")
    ap.add_argument(
        "--cells",
        default="default,box123",
        help=f"cell sets, of {', '.join(cell_sets())} (default: default,box123)",
    )
    ap.add_argument(
        "--searches",
        default="none,line,two-term,subspace",
        help=f"LM searches, of {', '.join(LM_SEARCHES)} (default: all four)",
    )
    ap.add_argument("--eps", default="0,0.1", help="load cases ε_A (default 0,0.1)")
    ap.add_argument("--quick", action="store_true", help="seed 0, default cells only")
    ap.add_argument("--out", help="write every run (full R_cell histories) as JSON")
    args = ap.parse_args(argv)
    sets = cell_sets()
    names = ["default"] if args.quick else args.cells.split(",")
    seeds = [0] if args.quick else [int(s) for s in args.seeds.split(",")]
    searches = args.searches.split(",")
    for name in names:
        if name not in sets:
            ap.error(f"unknown cell set {name!r}; expected one of {', '.join(sets)}")
    for search in searches:
        if search not in LM_SEARCHES:
            ap.error(f"unknown search {search!r}; expected one of {', '.join(LM_SEARCHES)}")
    eps_list = [float(e) for e in args.eps.split(",")]

    print(
        f"Python {platform.python_version()}, NumPy {np.__version__}, 1 BLAS thread, "
        f"{os.cpu_count()} cores, {time.strftime('%Y-%m-%d')}.\n"
    )
    print("## LM: R_cell / R_cell(0) per iteration, against the monolithic state\n")
    print(
        "| cells | seed | area [µm²] | n_FA | ε_A | search | "
        + " | ".join(f"it {i}" for i in REPORTED)
        + " | relaxations (rejected) | LM wall [s] | mono wall [s] | max Δu | RMS Δu | "
        "max Δf | RMS Δf |"
    )
    print("|---|---|---|---|---|---|" + "---|" * len(REPORTED) + "---|---|---|---|---|---|---|")
    runs = []
    for name in names:
        for seed in seeds:
            cell = cellase.build.endothelial_cell(params=sets[name], seed=seed)
            area = polygon_area(np.asarray(cell.info["cellase_membrane"], float))
            for eps in eps_list:
                print(f"[{name} seed {seed} ε_A {eps:g}]", file=sys.stderr, flush=True)
                for row in run_case(cell, eps, searches):
                    row.update(cells=name, seed=seed, eps=eps, area=area)
                    runs.append(row)
                    print(
                        f"| {name} | {seed} | {area:.0f} | {row['n_fa']} | {eps:g} | "
                        f"{row['search']} | "
                        + " | ".join(ratio_at(row, i) for i in REPORTED)
                        + f" | {row['relaxations']} ({row['rejected']}) | {row['wall']:.1f} | "
                        f"{row['wall_mono']:.1f} | {row['du'][0]:.3f} | {row['du'][1]:.3f} | "
                        f"{row['df'][0]:.3f} | {row['df'][1]:.3f} |",
                        flush=True,
                    )

    print("\n## Summary over seeds and load cases\n")
    print(
        "| cells | search | runs | R_10 / R_0 median | max | runs ≤ 0.07 | relaxations "
        "(rejected, total) | LM wall median [s] | RMS Δu median | RMS Δf median |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in names:
        for search in searches:
            sel = [r for r in runs if r["cells"] == name and r["search"] == search]
            r10 = np.array([r["ratios"][-1] for r in sel])
            print(
                f"| {name} | {search} | {len(sel)} | {np.median(r10):.3f} | {r10.max():.3f} | "
                f"{int(np.sum(r10 <= 0.07))} | "
                f"{int(np.median([r['relaxations'] for r in sel]))} "
                f"({sum(r['rejected'] for r in sel)}) | "
                f"{np.median([r['wall'] for r in sel]):.1f} | "
                f"{np.median([r['du'][1] for r in sel]):.3f} | "
                f"{np.median([r['df'][1] for r in sel]):.3f} |"
            )
    if args.out:
        with open(args.out, "w") as fh:
            json.dump(runs, fh, indent=1)


if __name__ == "__main__":
    main()
