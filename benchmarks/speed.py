"""Benchmark: the coupled solve and the rigid relaxation, side by side with another checkout.

Issue 17's per-cell targets: ``cellase.couple(cell, Layer(), ε)`` on the
default cells (median < 2 s per case to R_cell < 1e-6 nN, the same
equilibrium) and the rigid relaxation (``relax`` with the FAs held, to
1e-9 nN: Newton iterations). Each case runs in two long-lived worker
processes in turn — this checkout and, with ``--vs DIR``, the code in DIR
(e.g. a ``git worktree`` of the commit before the change) — so the ratio of
each pair is measured on the same machine state. Reported per case: the
couple() wall time, its set-up (rigid relaxation and binding, the first
entry of ``history_time``), coupled steps, interior Newton steps, R_cell,
and the largest difference of the FA forces between the two codes; for the
rigid relaxation: iterations, local-refinement steps and patch iterations,
factorisations and wall time.

``--results A.h5 [B.h5]`` prints the per-stage medians of main-job results
files instead (the ``timings`` the store keeps per case), side by side.

Run ``python benchmarks/speed.py --vs /tmp/base`` (about 4 minutes on 2
cores) or ``--quick`` (two cells).
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

_WORKER = r"""
import json, sys, time
import numpy as np
import cellase
from cellase.calculators import NetworkCalculator
from cellase.optimize import Newton
from cellase.relaxation import prepare
from cellase.substrate import Layer

for line in sys.stdin:
    job = json.loads(line)
    cell = cellase.build.endothelial_cell(seed=job["seed"])
    eps = job["eps"]
    if job["kind"] == "couple":
        t0 = time.perf_counter()
        res = cellase.couple(cell, Layer(), area_strain=eps)
        wall = time.perf_counter() - t0
        out = dict(wall=wall, setup=res.history_time[0], steps=res.iterations,
                   interior=res.extra.get("interior_newton_steps", 0), R=res.R_cell,
                   converged=res.converged, fa_forces=res.fa_forces_cell.tolist())
    else:
        work = prepare(cell, eps)
        work.calc = NetworkCalculator(activated=True)
        opt = Newton(work, logfile=None, norm="l2")
        t0 = time.perf_counter()
        opt.run(fmax=1e-9, steps=1000)
        wall = time.perf_counter() - t0
        f = work.get_forces()[:, :2]
        out = dict(wall=wall, its=opt.nsteps, local=opt.n_local_steps,
                   patch=opt.n_local_iterations, fac=opt.n_factorizations,
                   R=float(np.linalg.norm(f)))
    print(json.dumps(out), flush=True)
"""


class _Worker:
    def __init__(self, code: str | None):
        env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
        if code:
            env["PYTHONPATH"] = os.path.abspath(code)
        self.proc = subprocess.Popen(
            [sys.executable, "-c", _WORKER],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
            cwd="/" if code else None,
        )

    def run(self, **job) -> dict:
        self.proc.stdin.write(json.dumps(job) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"the worker died on {job}")
        return json.loads(line)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def _cases(args) -> list[tuple[int, float]]:
    seeds = range(2) if args.quick else range(args.cells)
    return [(s, e) for s in seeds for e in (0.0, 0.1)]


def _pairs(args, kind: str, new: _Worker, old: _Worker | None) -> list[tuple[dict, dict | None]]:
    out = []
    for s, e in _cases(args):
        a = new.run(kind=kind, seed=s, eps=e)
        b = old.run(kind=kind, seed=s, eps=e) if old else None
        out.append(((s, e), a, b))
    return out


def _ratio(a: float, b: float | None) -> str:
    return "—" if b is None else f"{a / b:.2f}"


def coupled_table(rows) -> None:
    print("### Coupled solve: cellase.couple(cell, Layer(), ε), default cells\n")
    print(
        "| cell | ε_A | wall [s] | set-up [s] | coupled steps | interior Newton steps | "
        "R_cell [nN] | before: wall [s] | before: steps | ratio | max FA-force difference [nN] |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    walls, olds, ratios, diffs = [], [], [], []
    for (s, e), a, b in rows:
        walls.append(a["wall"])
        diff = "—"
        if b is not None:
            olds.append(b["wall"])
            ratios.append(a["wall"] / b["wall"])
            d = float(np.abs(np.subtract(a["fa_forces"], b["fa_forces"])).max())
            diffs.append(d)
            diff = f"{d:.1e}"
        print(
            f"| {s} | {e:g} | {a['wall']:.2f} | {a['setup']:.2f} | {a['steps']} | "
            f"{a['interior']} | {a['R']:.1e} | {b['wall'] if b else float('nan'):.2f} | "
            f"{b['steps'] if b else '—'} | {_ratio(a['wall'], b['wall'] if b else None)} | "
            f"{diff} |"
        )
    print(
        f"\nmedian wall {np.median(walls):.2f} s"
        + (
            f" (before {np.median(olds):.2f} s; median ratio {np.median(ratios):.2f}, "
            f"range {min(ratios):.2f}–{max(ratios):.2f}); largest FA-force difference "
            f"{max(diffs):.1e} nN"
            if olds
            else ""
        )
        + "\n"
    )


def rigid_table(rows) -> None:
    print("### Rigid relaxation to 1e-9 nN (Newton, FAs held), default cells\n")
    print(
        "| cell | ε_A | iterations | local steps / patch iterations | factorisations | "
        "wall [s] | before: iterations | before: wall [s] |"
    )
    print("|---|---|---|---|---|---|---|---|")
    its = []
    for (s, e), a, b in rows:
        its.append(a["its"])
        print(
            f"| {s} | {e:g} | {a['its']} | {a['local']} / {a['patch']} | {a['fac']} | "
            f"{a['wall']:.2f} | {b['its'] if b else '—'} | "
            f"{b['wall'] if b else float('nan'):.2f} |"
        )
    print(f"\nmedian iterations {np.median(its):g}\n")


def stage_table(paths: list[str]) -> None:
    import h5py

    per = []
    for path in paths:
        timings = []
        with h5py.File(path, "r") as f:

            def visit(name, obj, timings=timings):
                if isinstance(obj, h5py.Group) and "timings" in obj.attrs:
                    timings.append(json.loads(obj.attrs["timings"]))

            f.visititems(visit)
        per.append(timings)
    stages = list(dict.fromkeys(k for ts in per for t in ts for k in t))
    print("### Per-case stage times [s] (median over the cases; sum in brackets)\n")
    print(
        "| stage | " + " | ".join(os.path.basename(os.path.dirname(p)) or p for p in paths) + " |"
    )
    print("|---|" + "---|" * len(paths))
    for k in [*stages, "total"]:
        cells = []
        for ts in per:
            v = np.array([sum(t.values()) if k == "total" else t.get(k, 0.0) for t in ts])
            cells.append(f"{np.median(v):.2f} ({v.sum():.1f})")
        print(f"| {k} | " + " | ".join(cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--vs", metavar="DIR", help="another checkout to run side by side")
    ap.add_argument("--cells", type=int, default=5)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--results", nargs="+", metavar="H5", help="stage tables of main jobs")
    args = ap.parse_args()
    if args.results:
        stage_table(args.results)
        return
    t0 = time.perf_counter()
    new = _Worker(None)
    old = _Worker(args.vs) if args.vs else None
    print(
        f"{time.strftime('%Y-%m-%dT%H:%M%z')}; {os.cpu_count()} CPU(s); 1-min load "
        f"{os.getloadavg()[0]:.2f}; before = {args.vs or '—'}\n"
    )
    coupled_table(_pairs(args, "couple", new, old))
    rigid_table(_pairs(args, "rigid", new, old))
    new.close()
    if old:
        old.close()
    print(f"({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
