"""Benchmark: the elastic B-spline registration's cost and error (SPEC §7).

Synthetic marker images at the TFM's density (0.25 markers/µm² at
0.229 µm/px, i.e. one marker per ~80 px², 9 px spots), drawn over an area
larger than the image; the deformed image has the markers at x + u(x) for
a known smooth field u. Two fields on a 650 × 650 px image:

* ``smooth`` — sines of wavelength ~1/3 of the image and two Gaussian bumps,
  amplitude ~3 px (not in the 11 × 11 span);
* ``smooth+stretch`` — the same plus a 5 % equibiaxial stretch about the image
  centre (the 10 % area-strain load case of the TFM job: up to 16 px at the
  corners).

For each setting of :func:`cellase.tfm.registration.register`: wall time
(median of ``--repeat`` runs, one core), iterations per level, and the error
over the interior (a 40 px border excluded): RMS displacement error |u − u_exact|
and RMS area-strain error (det(I + ∇u) − 1 against the exact field's), each
also relative to the least-squares projection of the exact field onto the
same 8 × 8-interval basis (the best the basis can do; ratio 1 = as good as
the projection). Printed as Markdown tables.

``--against DIR`` times another checkout's registration (``DIR/cellase``,
e.g. a ``git worktree`` of an older commit) on the same images in the same
process, the two alternating run by run, and prints its time, the ratio of
the medians and its errors next to this checkout's; settings the other
checkout does not have are marked n/a. (``PYTHONPATH=DIR python
benchmarks/registration.py`` runs the other checkout alone; the row labels
describe this script's checkout, the iterations column shows the levels
each code ran.)

``python benchmarks/registration.py`` takes ~4 min on one loaded core
(with ``--against`` the code before issue 17's speed-up: ~17 min);
``--quick`` runs four rows once on a 400 × 400 image (~10 s); ``--size
1000`` is the size of the default cells' fields of view; ``--rows`` picks
rows of SETTINGS.
"""

from __future__ import annotations

import argparse
import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # timings of one core

import importlib.util  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from cellase.tfm import registration as reg  # noqa: E402
from cellase.tfm.bspline import BSplineGrid  # noqa: E402
from cellase.tfm.images import render_spots  # noqa: E402

PX_PER_MARKER = 1.0 / (0.25 * 0.229**2)  # ≈ 76 px² per marker
BORDER = 40  # px excluded from the error statistics


def smooth_field(p: np.ndarray, shape: tuple[int, int], amp: float = 3.0) -> np.ndarray:
    """A smooth field (…, 2) [px] at points (…, 2): sines + two Gaussian bumps."""
    ny, nx = shape
    x, y = p[..., 0] / (nx - 1), p[..., 1] / (ny - 1)
    b1 = np.exp(-((x - 0.4) ** 2 + (y - 0.6) ** 2) / 0.02)
    b2 = np.exp(-((x - 0.7) ** 2 + (y - 0.3) ** 2) / 0.015)
    ux = 0.7 * np.sin(2 * np.pi * x / 0.33 + 0.3) * np.cos(2 * np.pi * y / 0.4) + 0.5 * b1
    uy = 0.7 * np.cos(2 * np.pi * x / 0.37) * np.sin(2 * np.pi * y / 0.3 + 1.0) - 0.5 * b2
    return amp * np.stack([ux, uy], axis=-1)


def make_field(name: str, shape: tuple[int, int]):
    centre = (np.asarray(shape[::-1], dtype=float) - 1.0) / 2.0
    if name == "smooth":
        return lambda p: smooth_field(p, shape)
    if name == "smooth+stretch":
        return lambda p: smooth_field(p, shape) + 0.05 * (p - centre)
    raise KeyError(name)


def make_pair(shape, field, seed: int = 0, margin: float = 40.0):
    ny, nx = shape
    rng = np.random.default_rng(seed)
    n = int(round((nx + 2 * margin) * (ny + 2 * margin) / PX_PER_MARKER))
    pts = rng.uniform([-margin, -margin], [nx - 1 + margin, ny - 1 + margin], (n, 2))
    return render_spots(pts, shape), render_spots(pts + field(pts), shape)


def exact(shape, field, h: float = 1e-3):
    """Exact u (2, ny, nx) and ∇u (2, 2, ny, nx) on the pixel grid (central differences)."""
    ny, nx = shape
    yy, xx = np.mgrid[0:ny, 0:nx].astype(float)
    p = np.stack([xx, yy], axis=-1)
    u = np.moveaxis(field(p), -1, 0)
    g = np.empty((2, 2, ny, nx))
    for j, e in enumerate(np.eye(2)):
        d = (field(p + h * e) - field(p - h * e)) / (2 * h)
        g[:, j] = np.moveaxis(d, -1, 0)
    return u, g


def area_strain(g: np.ndarray) -> np.ndarray:
    return (1 + g[0, 0]) * (1 + g[1, 1]) - g[0, 1] * g[1, 0] - 1


def errors(u, g, u_ex, g_ex):
    s = (slice(None), slice(BORDER, -BORDER), slice(BORDER, -BORDER))
    du = u - u_ex
    e_u = float(np.sqrt(np.mean(np.sum(du[s] ** 2, axis=0))))
    de = area_strain(g) - area_strain(g_ex)
    e_eps = float(np.sqrt(np.mean(de[s[1:]] ** 2)))
    return e_u, e_eps


#: (label, keyword arguments of register, module constants to override)
SETTINGS = [
    ("default (issue 17: LM, 1→2→4→8 at s = 16/8/4/2, then 8 at s = 1)", {}, {}),
    ("L-BFGS-B, ≤ 200 iterations per level", {"method": "lbfgs", "max_iter": 200}, {}),
    ("LM, single level 8", {"levels": [8]}, {}),
    ("LM, levels 1→2→4→8 given: s = 8/4/2/1 (the default before)", {"levels": [1, 2, 4, 8]}, {}),
    ("LM, 2→4→8", {"levels": [2, 4, 8]}, {}),
    ("LM, no image pyramid (all levels full size)", {"scales": [1, 1, 1, 1]}, {}),
    ("LM, last level at ½ resolution", {"scales": [16, 8, 4, 2]}, {}),
    ("LM, double-precision interpolants", {}, {"INTERPOLANT_DTYPE": np.float64}),
    ("LM, pyramid σ = s (not s/2)", {}, {"PYRAMID_SIGMA": 1.0}),
    ("LM, no coarse-level bending", {}, {"COARSE_BENDING": 0.0}),
    ("LM, no null-space stabiliser", {}, {"FINAL_BENDING": 0.0}),
    ("LM, tol 0.1 px", {"tol": 0.1}, {}),
    ("LM, tol 0.001 px", {"tol": 0.001}, {}),
    ("LM, max_iter 3", {"max_iter": 3}, {}),
    ("consistency w_c = 0.1", {"consistency_weight": 0.1}, {}),
    ("consistency w_c = 1", {"consistency_weight": 1.0}, {}),
    ("consistency w_c = 10", {"consistency_weight": 10.0}, {}),
    ("div = curl = 100", {"divergence_weight": 100.0, "curl_weight": 100.0}, {}),
]
QUICK = [0, 3, 8, 16]


def load_other(root: str):
    """``cellase.tfm.registration`` of another checkout, loaded as package ``cellase_other``."""
    init = Path(root) / "cellase" / "__init__.py"
    if not init.is_file():
        raise SystemExit(f"--against {root}: no cellase package there ({init} is missing)")
    spec = importlib.util.spec_from_file_location(
        "cellase_other", init, submodule_search_locations=[str(init.parent)]
    )
    pkg = importlib.util.module_from_spec(spec)
    sys.modules["cellase_other"] = pkg
    spec.loader.exec_module(pkg)
    return importlib.import_module("cellase_other.tfm.registration")


def call(module, ref, dfm, kwargs, consts):
    """(seconds, result) of one register() call of a module, or None if it lacks a setting."""
    if any(not hasattr(module, k) for k in consts):
        return None
    saved = {k: getattr(module, k) for k in consts}
    try:
        for k, v in consts.items():
            setattr(module, k, v)
        t0 = time.perf_counter()
        res = module.register(ref, dfm, 8, **kwargs)
        return time.perf_counter() - t0, res
    finally:
        for k, v in saved.items():
            setattr(module, k, v)


def run_setting(modules, ref, dfm, kwargs, consts, repeat):
    """Per module: (median seconds, last result) or None; the modules alternate run by run."""
    runs: list[list] = [[] for _ in modules]
    for _ in range(repeat):
        for k, module in enumerate(modules):
            runs[k].append(call(module, ref, dfm, kwargs, consts))
    return [
        None if r[0] is None else (float(np.median([t for t, _ in r])), r[-1][1]) for r in runs
    ]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="main rows, one run, 400 × 400 px")
    ap.add_argument("--size", type=int, default=None, help="image side [px] (default 650)")
    ap.add_argument("--repeat", type=int, default=None, help="runs per row (median; default 3)")
    ap.add_argument("--fields", nargs="+", default=["smooth", "smooth+stretch"])
    ap.add_argument("--rows", type=int, nargs="+", default=None, help="indices into SETTINGS")
    ap.add_argument("--against", metavar="DIR", help="another checkout to time side by side")
    args = ap.parse_args(argv)
    size = args.size or (400 if args.quick else 650)
    repeat = args.repeat or (1 if args.quick else 3)
    pick = args.rows if args.rows is not None else (QUICK if args.quick else range(len(SETTINGS)))
    rows = [SETTINGS[i] for i in pick]
    modules = [reg] if args.against is None else [reg, load_other(args.against)]
    shape = (size, size)
    print(f"# Registration benchmark: {size} × {size} px, 8 × 8 intervals, one core")
    print(f"\n{platform.processor() or platform.machine()}, Python {platform.python_version()}")
    print(f"\nthis checkout: {Path(reg.__file__).resolve().parents[2]}")
    if args.against:
        print(f"against: {Path(modules[1].__file__).resolve().parents[2]} (alternating runs)")
    grid = BSplineGrid(shape, 8)
    for name in args.fields:
        field = make_field(name, shape)
        ref, dfm = make_pair(shape, field)
        u_ex, g_ex = exact(shape, field)
        c_proj = grid.project(u_ex)
        p_u, p_eps = errors(grid.evaluate(c_proj), grid.gradient(c_proj), u_ex, g_ex)
        print(f"\n## Field `{name}`: max |u| = {np.abs(u_ex).max():.1f} px\n")
        print(f"Least-squares projection: RMS |Δu| = {p_u:.4f} px, RMS Δε_A = {p_eps:.2e}\n")
        head = "| setting | time [s] | iterations per level | RMS Δu [px] | ÷ proj. "
        head += "| RMS Δε_A | ÷ proj. | converged |"
        rule = "|---|---:|---|---:|---:|---:|---:|---|"
        if args.against:
            head += " other: time [s] | other ÷ this | other: iterations | other ÷ proj. Δu "
            head += "| other ÷ proj. Δε_A |"
            rule += "---:|---:|---|---:|---:|"
        print(head + "\n" + rule)
        for label, kwargs, consts in rows:
            out = run_setting(modules, ref, dfm, kwargs, consts, repeat)
            cells = []
            for k, o in enumerate(out):
                if o is None:
                    cells.append(["n/a"] * (7 if k == 0 else 4))
                    continue
                t, res = o
                e_u, e_eps = errors(res.displacement, res.gradient, u_ex, g_ex)
                its = "/".join(str(h.iterations) for h in res.history)
                if k == 0:
                    conv = "yes" if res.converged else "no"
                    cells.append(
                        [f"{t:.2f}", its, f"{e_u:.4f}", f"{e_u / p_u:.3f}", f"{e_eps:.2e}"]
                        + [f"{e_eps / p_eps:.3f}", conv]
                    )
                else:
                    ratio = f"{t / out[0][0]:.2f}" if out[0] is not None else "n/a"
                    cells.append(
                        [f"{t:.2f}", ratio, its, f"{e_u / p_u:.3f}", f"{e_eps / p_eps:.3f}"]
                    )
            print(f"| {label} | " + " | ".join(c for cs in cells for c in cs) + " |", flush=True)


if __name__ == "__main__":
    main()
