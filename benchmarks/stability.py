"""Numerical stress tests of the relaxation engines: does each converge, and to what?

For each stress case (SPEC-scale cell networks pushed to extremes) the script
relaxes the 10 % load case (0 % where stated) with cellase's Newton to
1e-9 nN and with LAMMPS CG (bilinear plugin, ``min_modify line forcezero``)
to 1 pN, and prints whether each converged, its residual, iterations, time,
any non-finite value, and the largest FA-force difference of LAMMPS CG from
Newton's minimum. Run from the repository root::

    python benchmarks/stability.py [--seed 4] [--cg-steps 200000]
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
import warnings  # noqa: E402

import numpy as np  # noqa: E402

import cellase  # noqa: E402

CASES: list[tuple[str, dict, float]] = [
    ("default network", {}, 0.1),
    (
        "activation a = 0.5 (cortex, SFs)",
        {"fibres.cortex.a": 0.5, "fibres.ventral_sf.a": 0.5, "fibres.perinuclear_sf.a": 0.5},
        0.0,
    ),
    (
        "stiffness contrast 3.4e4 (cortex /1000)",
        {"fibres.cortex.K_t": 0.0291, "fibres.cortex.K_c": 0.00291},
        0.1,
    ),
    ("50 % equibiaxial stretch", {}, 1.25),
    ("raw network (min_fibre_length 0)", {"min_fibre_length": 0.0}, 0.1),
]


def run_case(params: dict, eps: float, seed: int, cg_steps: int) -> dict:
    cell = cellase.build.endothelial_cell(params=params, seed=seed)
    b = cellase.topology.get_bonds(cell)
    lengths = b.r0
    out = {
        "nodes": len(cell),
        "bonds": len(b),
        "shortest/median": float(lengths.min() / np.median(lengths)),
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        t0 = time.perf_counter()
        nt = cellase.relax(cell, area_strain=eps, fmax=1e-9)
        out["newton"] = (nt.converged, nt.residual, nt.n_iter, time.perf_counter() - t0)
        try:
            t0 = time.perf_counter()
            cg = cellase.relax(cell, area_strain=eps, engine="lammps", fmax=1e-3, steps=cg_steps)
            out["cg"] = (cg.converged, cg.residual, cg.n_iter, time.perf_counter() - t0)
            out["finite"] = bool(
                np.all(np.isfinite(cg.atoms.positions)) and np.all(np.isfinite(nt.atoms.positions))
            )
            out["dF"] = float(np.abs(cg.fa_forces - nt.fa_forces).max())
        except cellase.errors.CellaseError as exc:  # a clear failure is an acceptable outcome
            out["cg"] = (False, float("nan"), 0, time.perf_counter() - t0)
            out["error"] = f"{type(exc).__name__}: {str(exc).splitlines()[0]}"
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--cg-steps", type=int, default=200_000)
    args = ap.parse_args()
    print(f"seed {args.seed}; Newton to 1e-9 nN, LAMMPS CG to 1e-3 nN (cap {args.cg_steps})\n")
    print(
        "| case | ε_A | nodes | bonds | shortest/median bond | Newton: converged, residual [nN], "
        "iterations, time [s] | LAMMPS CG: converged, residual [nN], iterations, time [s] | "
        "all finite | max FA-force difference CG − Newton [nN] |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for name, params, eps in CASES:
        r = run_case(params, eps, args.seed, args.cg_steps)

        def fmt(t):
            return f"{'yes' if t[0] else 'NO'}, {t[1]:.1e}, {t[2]}, {t[3]:.2f}"

        cg = fmt(r["cg"]) + (f" ({r['error']})" if "error" in r else "")
        d_f = r.get("dF", float("nan"))
        print(
            f"| {name} | {eps:g} | {r['nodes']} | {r['bonds']} | {r['shortest/median']:.1e} | "
            f"{fmt(r['newton'])} | {cg} | {r.get('finite', '—')} | {d_f:.1e} |"
        )


if __name__ == "__main__":
    main()
