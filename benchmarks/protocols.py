"""Benchmark: the reference protocol against the exact one, and each open choice of SPEC §7.

For the 5 default cells (``endothelial_cell(seed=s)``, s = 0..4) on the
default substrate (``Layer``) at ε_A = 0 and 0.1, with the main job's marker
seeds (``cellase.experiment.case.case_seed``):

1. **Protocols, one change at a time.** Δε_A (images, mean of 3 marker sets)
   of the exact protocol (cellase's default), then with one of the reference's
   choices at a time — the state after 10 LM iterations instead of the exact
   equilibrium; bUnwarpJ's default weights (inverse consistency 10); markers
   at the nodes of a 1 µm surface mesh — and all three together (the
   reference protocol, ``cellase tfm --protocol reference``).
2. **The other open choices of SPEC §7**, each alone on the exact state:
   the vicinity ("about four times bigger": linear scale 2 = area ×4, against
   1.8 and 2.2), the marker density (0.25 /µm² against 0.1 and 0.5) and the
   direct projection instead of the images.

Prints Markdown tables: the mean ± SEM over the cells per load case and the
mean paired change against the exact protocol, for Δε_A and the robust
measure (``TFMResult.delta_eps_A_robust``). About 25 min on one core.
``--cells 2`` for a quick look.
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ["OPENBLAS_NUM_THREADS"] = "1"

import time  # noqa: E402

import numpy as np  # noqa: E402

import cellase  # noqa: E402
from cellase.experiment.case import (  # noqa: E402
    REFERENCE_LM_ITERATIONS,
    Case,
    Variant,
    case_seed,
    reference_options,
)
from cellase.experiment.tables import mean_sem, paired_change  # noqa: E402
from cellase.substrate import Layer  # noqa: E402
from cellase.tfm import TFMOptions, virtual_tfm  # noqa: E402

BASE = TFMOptions(traction=False)
BUNWARPJ = reference_options(BASE).replace(markers="random")
LM_ITERATIONS = REFERENCE_LM_ITERATIONS
#: (name, coupled state, options): the rows of table 1 and 2
VARIANTS = (
    ("exact (cellase default)", "exact", BASE),
    ("10 LM iterations", "lm", BASE),
    (
        "bUnwarpJ weights (consistency 10)",
        "exact",
        reference_options(BASE).replace(markers="random"),
    ),
    ("mesh-node markers (1 µm)", "exact", BASE.replace(markers="mesh-nodes")),
    ("reference protocol (all three)", "lm", reference_options(BASE)),
    ("vicinity scale 1.8", "exact", BASE.replace(vicinity_scale=1.8)),
    ("vicinity scale 2.2", "exact", BASE.replace(vicinity_scale=2.2)),
    ("marker density 0.1 /µm²", "exact", BASE.replace(density=0.1)),
    ("marker density 0.5 /µm²", "exact", BASE.replace(density=0.5)),
    ("direct projection (no images)", "exact", BASE.replace(images=False)),
)


def measure(cells: int) -> dict:
    out: dict = {}
    for s in range(cells):
        cell = cellase.build.endothelial_cell(seed=s)
        for eps in (0.0, 0.1):
            t0 = time.perf_counter()
            states = {
                "exact": cellase.couple(cell, Layer(), eps),
                "lm": cellase.couple(
                    cell, Layer(), eps, method="lm", max_iter=REFERENCE_LM_ITERATIONS
                ),
            }
            lm = states["lm"]
            seed = case_seed(Case(Variant("main"), s, s, eps))
            for name, state, opts in VARIANTS:
                tfm = virtual_tfm(states[state], opts, seed=seed)
                value = tfm.delta_eps_A if opts.images else tfm.delta_eps_A_direct
                out.setdefault((name, eps), []).append(value)
                robust = tfm.delta_eps_A_robust if opts.images else tfm.delta_eps_A_robust_direct
                out.setdefault((name, eps, "robust"), []).append(robust)
            out.setdefault(("lm ratio", eps), []).append(lm.history[-1] / lm.history[0])
            print(
                f"cell {s} ε {eps:g}: {time.perf_counter() - t0:.0f} s, LM R10/R0 "
                f"{lm.history[-1] / lm.history[0]:.3f}",
                file=sys.stderr,
            )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=5)
    args = ap.parse_args()
    t0 = time.perf_counter()
    res = measure(args.cells)
    print(f"## Protocols and open choices: {args.cells} default cells, Layer\n")
    print(
        "| variant | ε_A | Δε_A (mean ± SEM) | change vs exact [95 % CI] "
        "| robust (mean ± SEM) | change vs exact [95 % CI] |"
    )
    print("|---|---|---|---|---|---|")
    for name, _, _ in VARIANTS:
        for eps in (0.0, 0.1):
            cells = []
            for tag in ((), ("robust",)):
                v = np.array(res[(name, eps, *tag)])
                m, e = mean_sem(v)
                pc = paired_change(v, np.array(res[(VARIANTS[0][0], eps, *tag)]))
                ci = (
                    ""
                    if name == VARIANTS[0][0]
                    else f"{pc.relative:+.1%} [{100 * pc.low:+.1f}, {100 * pc.high:+.1f}]"
                )
                cells.append(f"{m:.4f} ± {e:.4f} | {ci}")
            print(f"| {name} | {eps:g} | {' | '.join(cells)} |")
    for eps in (0.0, 0.1):
        r = np.array(res[("lm ratio", eps)])
        print(
            f"\nLM R_cell after 10 iterations / initial at ε_A = {eps:g}: "
            f"mean {r.mean():.3f}, max {r.max():.3f}"
        )
    print(f"\nwall time {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
