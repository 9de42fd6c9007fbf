"""Benchmark: the jitter of the contraction measures, Δε_A (4-bin rule) and robust alternatives.

For the 5 default cells (``endothelial_cell(seed=s)``, s = 0..4) at ε_A = 0
and 0.1, each coupled once to ``Layer()``, every measure of
:mod:`cellase.tfm.strain` is taken from the same strain maps:

* ``Δε_A centre / lower / upper``: SPEC §7's 4-bin rule with a bin's centre
  (the default), lower or upper edge as its value (``measure(point=...)``);
* ``Δε_A, q = 0.02 range``: the 4-bin rule with the bins between the 2 % and
  98 % quantiles of each region (strains beyond them clipped into the end
  bins) — computed here only, to show what a quantile range buys;
* ``delta_robust``: median(around) − lower-half mean(under);
* ``delta_mean``: mean(around) − mean(under).

Sensitivities, per cell and load case, relative to the measure's value:

1. **marker sets**: 5 marker sets (set k: ``virtual_tfm(seed=k, marker_sets=1)``,
   to keep each set's strain map): standard deviation over the sets / |mean|;
2. **w_c = 10**: the same 5 marker sets registered with
   ``consistency_weight=10`` (bUnwarpJ's default): mean over the sets of
   |Δ| / |mean of the default|; and the largest single set;
3. **images − direct**: |mean over the sets − direct projection| / |direct|;
4. **perturbation**: the first set's registered B-spline field plus a random
   field in the same 11 × 11 span whose RMS displacement over the cell and
   its vicinity is 1 % (and 5 %) of the RMS of the cell's own displacement
   there (pre-stretch removed), 10 draws: standard deviation / |unperturbed|.

Prints Markdown tables (stdout) and progress (stderr). About 8–10 min on one
core; ``--quick`` (2 cells, 0 % only, 2 sets, 3 draws) about 1 min.
``--cache DIR`` pickles the coupled cells there and reuses them; ``--out
FILE.npz`` keeps every raw measure.
"""

from __future__ import annotations

import argparse
import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pickle  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import cellase  # noqa: E402
from cellase.substrate import Layer  # noqa: E402
from cellase.tfm import virtual_tfm  # noqa: E402
from cellase.tfm.strain import BIN_POINTS, area_strain, bin_value, measure  # noqa: E402

#: Quantile of the range variant of the 4-bin rule.
RANGE_Q = 0.02
#: RMS of the perturbing field, relative to the cell's own RMS displacement.
LEVELS = (0.01, 0.05)

NAMES = (
    "Δε_A (centre, SPEC default)",
    "Δε_A (lower edges)",
    "Δε_A (upper edges)",
    f"Δε_A, q = {RANGE_Q:g} range",
    "delta_robust",
    "delta_mean",
)


def log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def quantile_bins(eps, regions) -> float:
    """The 4-bin Δε_A with bins between each region's q and 1 − q quantiles."""
    out = []
    for mask, rule in ((regions.under, "under"), (regions.around, "around")):
        v = eps[mask]
        lo, hi = np.quantile(v, [RANGE_Q, 1.0 - RANGE_Q])
        out.append(bin_value(np.clip(v, lo, hi), rule).value)
    return out[1] - out[0]


def all_measures(eps, regions) -> np.ndarray:
    """Every measure of one strain map, in the order of :data:`NAMES`."""
    by_point = {p: measure(eps, regions, point=p) for p in BIN_POINTS}
    c = by_point["centre"]
    return np.array(
        [
            c.delta,
            by_point["lower"].delta,
            by_point["upper"].delta,
            quantile_bins(eps, regions),
            c.delta_robust,
            c.delta_mean,
        ]
    )


def coupled(seed: int, eps: float, cache: Path | None):
    path = cache / f"cell{seed}_eps{eps:g}.pkl" if cache else None
    if path is not None and path.exists():
        with path.open("rb") as f:
            return pickle.load(f), 0.0
    t = time.perf_counter()
    res = cellase.couple(cellase.build.endothelial_cell(seed=seed), Layer(), eps)
    dt = time.perf_counter() - t
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("wb") as f:
            pickle.dump(res, f)
    return res, dt


def perturbed(res, tfm, level: float, draws: int, rng) -> np.ndarray:
    """Measures of the first set's registered field plus ``draws`` random fields."""
    reg, regions, fov = tfm.registration, tfm.regions, tfm.fov
    grid = reg.grid
    vic = regions.under | regions.around
    pts = fov.grid_um(8)[vic[::8, ::8]]
    u_cell = res.surface_displacement(pts, include_prestretch=False) / fov.pixel_um  # px
    rms_cell = float(np.sqrt(np.mean(np.sum(u_cell**2, axis=-1))))
    out = []
    for _ in range(draws):
        dc = rng.normal(size=grid.coef_shape)
        du = grid.evaluate(dc)[:, vic]
        dc *= level * rms_cell / float(np.sqrt(np.mean(np.sum(du**2, axis=0))))
        eps = area_strain(grid.gradient(reg.coefficients + dc))
        out.append(all_measures(eps, regions))
    return np.array(out)


def run_case(res, sets: int, draws: int, seed: int) -> dict[str, np.ndarray]:
    """Every measure of one coupled cell: marker sets, w_c = 10, direct, perturbations.

    Marker set k is ``virtual_tfm(seed=k, marker_sets=1)``, so that each set's
    strain map is at hand (a result keeps only its first set's map).
    """
    t = time.perf_counter()
    runs, runs_cw = [], []
    for k in range(sets):
        runs.append(virtual_tfm(res, seed=k, marker_sets=1, traction=False, direct=k == 0))
        runs_cw.append(
            virtual_tfm(
                res,
                seed=k,
                marker_sets=1,
                traction=False,
                direct=False,
                registration={"consistency_weight": 10.0},
            )
        )
    t_tfm = time.perf_counter() - t
    regions = runs[0].regions
    out = {
        "sets": np.array([all_measures(r.strain_images, regions) for r in runs]),
        "cw": np.array([all_measures(r.strain_images, regions) for r in runs_cw]),
        "direct": all_measures(runs[0].strain_direct, regions),
        "t_tfm": np.array(t_tfm),
    }
    for r, row in zip(runs + runs_cw, np.concatenate([out["sets"], out["cw"]]), strict=True):
        if row[0] != r.measures[0].delta or row[4] != r.measures[0].delta_robust:
            raise RuntimeError("the benchmark's measures differ from the pipeline's")
    t = time.perf_counter()
    rng = np.random.default_rng(seed)
    for level in LEVELS:
        out[f"pert{level:g}"] = perturbed(res, runs[0], level, draws, rng)
    out["base0"] = out["sets"][0]
    out["t_pert"] = np.array(time.perf_counter() - t)
    return out


def rel(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return np.abs(x) / np.abs(ref)


def pct(a: np.ndarray) -> str:
    a = np.asarray(a, dtype=float)
    if np.all(np.isnan(a)):
        return "–"
    return f"{100 * np.nanmean(a):.1f} / {100 * np.nanmax(a):.1f}"


def summary(results: dict, cells, cases) -> None:
    print(
        "\n| measure | ε_A | mean over cells | cell-to-cell CV | marker sets: CV | "
        "w_c = 10: mean abs(Δ) | w_c = 10: worst set | images − direct | "
        "perturbation 1 %: CV | perturbation 5 %: CV |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for j, name in enumerate(NAMES):
        for eps in cases:
            rs = [results[(s, eps)] for s in cells]
            sets = np.array([r["sets"][:, j] for r in rs])  # (cells, sets)
            cw = np.array([r["cw"][:, j] for r in rs])
            mean_sets = sets.mean(axis=1)
            direct = np.array([r["direct"][j] for r in rs])
            cv_sets = sets.std(axis=1, ddof=1) / np.abs(mean_sets)
            d_cw = rel(cw - sets, mean_sets[:, None])
            cw_mean, cw_worst = d_cw.mean(axis=1), d_cw.max(axis=1)
            d_dir = rel(mean_sets - direct, direct)
            perts = []
            for level in LEVELS:
                p = np.array([r[f"pert{level:g}"][:, j] for r in rs])
                b = np.array([r["base0"][j] for r in rs])
                perts.append(p.std(axis=1, ddof=1) / np.abs(b))
            m = mean_sets.mean()
            spread = mean_sets.std(ddof=1) / abs(m) if len(cells) > 1 else np.nan
            print(
                f"| {name} | {eps:g} | {m:.5f} | {100 * spread:.0f} % | {pct(cv_sets)} | "
                f"{pct(cw_mean)} | {pct(cw_worst)} | {pct(d_dir)} | {pct(perts[0])} | "
                f"{pct(perts[1])} |"
            )
    print('\nRelative values in %, "mean / max" over the cells.')


def bin_points(results: dict, cells, cases) -> None:
    print("\n| ε_A | source | Δε_A centre | lower edges | upper edges |")
    print("|---|---|---|---|---|")
    for eps in cases:
        rs = [results[(s, eps)] for s in cells]
        for source in ("images", "direct"):
            if source == "images":
                v = np.array([r["sets"][:, :3].mean(axis=0) for r in rs]).mean(axis=0)
            else:
                v = np.array([r["direct"][:3] for r in rs]).mean(axis=0)
            c = v[0]
            print(
                f"| {eps:g} | {source} | {c:.5f} | {v[1]:.5f} ({100 * (v[1] / c - 1):+.1f} %) | "
                f"{v[2]:.5f} ({100 * (v[2] / c - 1):+.1f} %) |"
            )


def per_cell(results: dict, cells, cases) -> None:
    cols = ((0, "Δε_A"), (4, "delta_robust"), (5, "delta_mean"))
    head = " | ".join(f"{n} | sets CV | w_c = 10 (worst set) | 1 % CV" for _, n in cols)
    print(f"\n| cell | ε_A | {head} |")
    print("|---|---|" + "---|" * 4 * len(cols))
    for eps in cases:
        for s in cells:
            r = results[(s, eps)]
            parts = []
            for j, _ in cols:
                sets = r["sets"][:, j]
                m = sets.mean()
                cv = sets.std(ddof=1) / abs(m)
                dcw = (r["cw"][:, j] - sets) / abs(m)
                worst = dcw[int(np.argmax(np.abs(dcw)))]
                p = r[f"pert{LEVELS[0]:g}"][:, j]
                parts.append(
                    f"{m:.5f} | {100 * cv:.1f} % | {100 * dcw.mean():+.1f} % "
                    f"({100 * worst:+.1f} %) | {100 * p.std(ddof=1) / abs(r['base0'][j]):.2f} %"
                )
            print(f"| {s} | {eps:g} | " + " | ".join(parts) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 cells at 0 %%, 2 sets, 3 draws")
    ap.add_argument("--cache", type=Path, default=None, help="pickle the coupled cells here")
    ap.add_argument("--out", type=Path, default=None, help="raw measures as .npz")
    args = ap.parse_args()
    cells = range(2) if args.quick else range(5)
    cases = (0.0,) if args.quick else (0.0, 0.1)
    sets, draws = (2, 3) if args.quick else (5, 10)
    t0 = time.perf_counter()
    results = {}
    for s in cells:
        for eps in cases:
            res, t_couple = coupled(s, eps, args.cache)
            results[(s, eps)] = r = run_case(res, sets, draws, seed=100 * s + int(1000 * eps))
            log(
                f"cell {s} ε_A {eps:g}: couple {t_couple:.1f} s, TFM {float(r['t_tfm']):.1f} s, "
                f"perturbations {float(r['t_pert']):.1f} s; Δε_A {r['sets'][:, 0].round(4)}, "
                f"robust {r['sets'][:, 4].round(4)}  [{time.perf_counter() - t0:.0f} s]"
            )
    print(
        f"cellase {cellase.__version__}, {len(cells)} cells × {len(cases)} load cases, "
        f"{sets} marker sets, {draws} draws per perturbation level; "
        f"{time.perf_counter() - t0:.0f} s"
    )
    if args.out is not None:
        raw = {f"cell{s}_eps{e:g}_{k}": v for (s, e), r in results.items() for k, v in r.items()}
        np.savez(args.out, names=np.array(NAMES), **raw)
    summary(results, cells, cases)
    bin_points(results, cells, cases)
    per_cell(results, cells, cases)


if __name__ == "__main__":
    main()
