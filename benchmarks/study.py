"""Benchmark: the full default parameter study (``inputs/study.toml``) on this machine.

Runs ``cellase.study.run("inputs/study.toml", workers=N)`` — 7 variants × 10
cells × 2 load cases = 140 full coupled-TFM runs — into a fresh file, and
prints its wall time, the per-run cost by stage (generation, couple, regions,
direct projection, images, registration, traction recovery; mean, median
and max over the runs, summed over the marker sets) and the summary table.
``--cells 1`` for a quick look (14 runs).
"""

from __future__ import annotations

import argparse
import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"

import json  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import h5py  # noqa: E402
import numpy as np  # noqa: E402

import cellase  # noqa: E402
from cellase.study import Study  # noqa: E402

HERE = Path(__file__).resolve().parent
STAGES = ("generation", "couple", "regions", "direct", "images", "registration", "traction")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=None, help="default: all CPUs")
    ap.add_argument("--cells", type=int, default=None, help="override the study's cell count")
    ap.add_argument("--out", default=None, help="study file (default: a temporary one)")
    args = ap.parse_args()
    study = Study.from_file(HERE.parent / "inputs" / "study.toml")
    if args.cells:
        study.cells = args.cells
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp()) / "study.h5"
    workers = args.workers or len(os.sched_getaffinity(0))
    print(
        f"# parameter study benchmark ({platform.node()}, {os.cpu_count()} cores, "
        f"{workers} workers)\n"
    )
    t = time.perf_counter()
    summary = cellase.study.run(study, out, workers=workers, progress=False, verbose=False)
    wall = time.perf_counter() - t
    print(
        f"{len(summary.runs)} runs ({summary.n_executed} computed, {summary.n_reused} reused) "
        f"in {wall:.0f} s = {wall / 60:.1f} min wall; "
        f"{wall * workers / max(summary.n_executed, 1):.1f} core-seconds per run\n"
    )
    times = []
    with h5py.File(out) as f:
        f["runs"].visititems(
            lambda n, g: (
                times.append(json.loads(g.attrs["timings"]))
                if isinstance(g, h5py.Group) and g.attrs.get("complete", False)
                else None
            )
        )
    print("## Per-run cost by stage [s]\n")
    print("| stage | mean | median | max | share |")
    print("|---|---|---|---|---|")
    total = np.array([sum(t.values()) for t in times])
    for st in STAGES:
        v = np.array([t.get(st, 0.0) for t in times])
        print(
            f"| {st} | {v.mean():.2f} | {np.median(v):.2f} | {v.max():.2f} | "
            f"{v.sum() / total.sum():.0%} |"
        )
    print(f"| total | {total.mean():.2f} | {np.median(total):.2f} | {total.max():.2f} | 100% |")
    print("\n## Summary\n")
    print(summary.table())


if __name__ == "__main__":
    main()
