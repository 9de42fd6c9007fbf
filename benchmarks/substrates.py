"""Benchmark: the substrate models' cost and how far apart they are (SPEC §5, issue 5).

For the FA set of ``cellase.build.endothelial_cell(seed=1)`` (patch major
axes along the FA forces of the rigid-substrate relaxation, loads = the force
the relaxed network exerts on its FAs, ``cellase.relax(cell, 0.0).fa_forces``):

1. **Cost** of each model: time to build the condensed FA stiffness (analytic:
   compliance G and K = G⁻¹; FE: mesh, assembly, factorisation, Schur
   complement), time to evaluate the surface displacement on a 512 × 512
   grid covering the cell (its node bounding box + 10 µm), and for the FE
   block the DOFs and the peak memory of each mesh level (each level runs in
   its own process, so ``ru_maxrss`` is that level's peak).
2. **Accuracy**: the FA displacements ``u = G f`` under the cell's loads,
   and their difference from the finest linear FE block (the reference),
   per model; the same for the surface field on the grid.
3. **Mesh convergence** of the FE block: a single FA's stiffness over the
   surface element size h and the grading ``growth_distance``, and, for the
   whole FA set, each level's FA displacements and the FA forces it needs
   to hold the finest level's displacements, against the finest level.
4. **Linear vs neo-Hookean** at the cell's load level, 0 % and 10 % area
   strain (``--nh-level``): the neo-Hookean forces at the linear block's FA
   displacements (displacement control) and its FA displacements under the
   cell's loads (load control), with Newton's cost and the peak memory.

Printed as Markdown tables. ``python benchmarks/substrates.py`` takes about
half an hour on 2 cores and ~8 GB at the finest level, plus the
neo-Hookean part (two solves per load case, tens of minutes each at h = 0.5,
g = 1; ``--no-nh`` skips it); ``--quick`` runs
the two coarsest FE levels only (~3 min). Finished FE levels are kept in
``--cache`` (default ``benchmarks/.substrates_cache``) and reused by a rerun.
"""

from __future__ import annotations

import argparse
import logging
import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"  # modest CPU use; timings of one core

import multiprocessing as mp  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

import cellase  # noqa: E402
from cellase.errors import GeometryError  # noqa: E402
from cellase.substrate import FEBlock, HalfSpace, Layer, layer_kernel  # noqa: E402

#: FE mesh levels (h [µm], growth_distance), coarse to fine; the last is the reference
LEVELS = [(0.5, 1.0), (0.5, 2.0), (0.25, 1.0), (0.25, 1.5)]
#: single-FA convergence grid
SINGLE_H = [0.5, 0.25, 0.125]
SINGLE_G = [1.0, 2.0, 3.0]
#: an FA whose centre is within this of a folded top face [µm] is "at a fold"
FOLD_RADIUS = 2.0


def timed(fn, *args, **kwargs):
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def setup():
    cell = cellase.build.endothelial_cell(seed=1)
    fa = cell.positions[cell.arrays["fa"], :2]
    loads = cellase.relax(cell, 0.0).fa_forces  # force on the substrate at each FA [nN]
    lo = cell.positions[:, :2].min(axis=0) - 10.0
    hi = cell.positions[:, :2].max(axis=0) + 10.0
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 512), np.linspace(lo[1], hi[1], 512))
    return fa, loads, np.stack([gx, gy], axis=-1), lo, hi


def peak_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


def fe_level(
    h: float,
    g: float,
    material: str = "linear",
    area_strain: float = 0.0,
    u_from=None,
    verbose: int = 0,
) -> dict:
    """One FE level, in a fresh process: build, FA displacements, 512² field, peak memory."""
    if verbose:  # the neo-Hookean load increments (and, -vv, every Newton iteration)
        level = logging.DEBUG if verbose > 1 else logging.INFO
        logging.basicConfig(format="%(asctime)s %(name)s: %(message)s", datefmt="%H:%M:%S")
        logging.getLogger("cellase.substrate.fem").setLevel(level)
    fa, loads, grid, _, _ = setup()
    base = peak_gb()
    model = FEBlock(h=h, growth_distance=g, material=material)
    sub, t_build = timed(model.bind, fa, loads, area_strain)
    newton = forces = u_nh = newton_loads = t_loads = None
    if material == "linear":
        u, t_u = timed(sub.fa_displacements, loads)
    else:  # displacement control at the linear block's FA displacements
        u = np.load(u_from)
        forces, t_u = timed(sub.forces, u)
        newton = sub.newton
    field, t_field = timed(sub.surface_displacement, grid, u=u)
    folds = None
    if material != "linear":  # and load control: the FA displacements under the cell's loads
        folds = [sub.surface_folds(u)]
        u_nh, t_loads = timed(sub.fa_displacements, loads)
        newton_loads = sub.newton
        folds.append(sub.surface_folds(u_nh))
    out = dict(
        h=h, g=g, material=material, area_strain=area_strain, info=sub.info,
        t_build=t_build, t_u=t_u, t_field=t_field, u=u, field=field,
        rss_gb=peak_gb(), rss_setup_gb=base, newton=newton, forces=forces,
        u_nh=u_nh, newton_loads=newton_loads, t_loads=t_loads, folds=folds,
    )  # fmt: skip
    if material == "linear":
        out["k"] = sub.stiffness()
    return out


def in_process(fn, *args, **kwargs):
    """Run fn in a fresh spawned process (its own peak memory), return its result."""
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(fn, args, kwargs)


def cached(cache: str | None, key: str, fn, *args, **kwargs):
    import pickle

    path = os.path.join(cache, key + ".pkl") if cache else None
    if path and os.path.isfile(path):
        with open(path, "rb") as fh:
            return pickle.load(fh)
    out = in_process(fn, *args, **kwargs)
    if path:
        os.makedirs(cache, exist_ok=True)
        with open(path + ".tmp", "wb") as fh:
            pickle.dump(out, fh)
        os.replace(path + ".tmp", path)
    return out


def single_fa(h: float, g: float) -> tuple:
    sub, t = timed(FEBlock(h=h, growth_distance=g).bind, [[0.0, 0.0]], [0.0])
    k = sub.stiffness()
    return sub.info.n_dofs, sub.info.patch_nodes[0], sub.info.h_min, k[0, 0], k[1, 1], t


def rel(a, b) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the two coarsest FE levels only")
    ap.add_argument(
        "--cache", default=os.path.join(os.path.dirname(__file__), ".substrates_cache")
    )
    ap.add_argument("--no-cache", action="store_true")
    ap.add_argument("--nh-level", type=int, default=0, help="index into LEVELS for neo-Hookean")
    ap.add_argument("--no-nh", action="store_true", help="skip the neo-Hookean comparison")
    ap.add_argument(
        "-v", "--verbose", action="count", default=0,
        help="log the neo-Hookean load increments to stderr (-vv: every Newton iteration)",
    )  # fmt: skip
    args = ap.parse_args(argv)
    cache = None if args.no_cache else args.cache
    levels = LEVELS[:2] if args.quick else LEVELS
    fa, loads, grid, lo, hi = setup()

    print(f"# Substrate models — endothelial_cell(seed=1), {len(fa)} FAs\n")
    print(
        f"Python {platform.python_version()}, numpy {np.__version__}, 1 BLAS thread, "
        f"{os.cpu_count()} cores; grid 512 × 512 over {hi[0] - lo[0]:.0f} × "
        f"{hi[1] - lo[1]:.0f} µm ({(hi[0] - lo[0]) / 511:.3f} µm spacing); FA loads: mean "
        f"|f| = {np.linalg.norm(loads, axis=1).mean():.2f} nN, max {np.abs(loads).max():.2f} nN.\n"
    )

    _, t_table = timed(layer_kernel.correction_splines, Layer().nu)
    _, t_uniform = timed(layer_kernel.correction_grid, Layer().nu)
    rows = {}
    for name, model in {
        "HalfSpace": HalfSpace(),
        "Layer h = 100 µm": Layer(thickness=100.0),
        "Layer h = 10 mm": Layer(thickness=1e4),
    }.items():
        sub = model.bind(fa, orientations=loads)
        _, t_g = timed(sub.compliance)
        k, t_k = timed(sub.stiffness)
        field, t_field = timed(sub.surface_displacement, grid, loads)
        rows[name] = dict(
            t_build=t_g + t_k, t_field=t_field, u=sub.fa_displacements(loads), field=field,
            k=k, dofs="–", mem="–",
        )  # fmt: skip

    fe = {}
    for h, g in levels:
        r = cached(cache, f"fe-linear-h{h:g}-g{g:g}", fe_level, h, g)
        fe[(h, g)] = r
        name = f"FEBlock linear h = {h:g}, g = {g:g}"
        rows[name] = dict(
            t_build=r["t_build"], t_field=r["t_field"], u=r["u"], field=r["field"], k=r["k"],
            dofs=f"{r['info'].n_dofs:,}", mem=f"{r['rss_gb']:.1f}",
        )  # fmt: skip
    ref_name = f"FEBlock linear h = {levels[-1][0]:g}, g = {levels[-1][1]:g}"
    ref = rows[ref_name]

    print("## Cost\n")
    print("| model | DOFs | build K [s] | 512² surface field [s] | peak memory [GB] | "
          "self stiffness diag(K) median [nN/µm] |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for name, r in rows.items():
        print(
            f"| {name} | {r['dofs']} | {r['t_build']:.2f} | {r['t_field']:.2f} | {r['mem']} | "
            f"{np.median(np.diag(r['k'])):.2f} |"
        )
    print(
        f"\nLayer kernel table (once per ν, cached): {t_table:.2f} s spline + "
        f"{t_uniform:.2f} s uniform lookup table. FE build = mesh + assembly + "
        "factorisation + Schur complement on the 2n FA DOFs; peak memory of the "
        "level's own process (set-up alone: "
        f"{next(iter(fe.values()))['rss_setup_gb']:.2f} GB).\n"
    )
    print("| FE level | elements | nodes | DOFs | patch nodes min / median | h_min [µm] | "
          "mesh [s] | factor [s] | Schur [s] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|")
    for (h, g), r in fe.items():
        i = r["info"]
        print(
            f"| h = {h:g}, g = {g:g} | {i.n_elements:,} | {i.n_nodes:,} | {i.n_dofs:,} | "
            f"{min(i.patch_nodes)} / {int(np.median(i.patch_nodes))} | {i.h_min:.3f} | "
            f"{i.t_mesh:.1f} | {i.t_factor:.1f} | {i.t_schur:.1f} |"
        )

    print(f"\n## FA displacements under the cell's loads, against {ref_name}\n")
    print("| model | mean abs(u) [µm] | max abs(u) [µm] | max abs(Δu) [µm] | "
          "‖Δu‖ / ‖u_ref‖ | max abs(Δ field) on the grid [µm] | "
          "‖Δ field‖ / ‖field_ref‖ |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        du = r["u"] - ref["u"]
        mag = np.linalg.norm(r["u"], axis=1)
        dfield = np.linalg.norm(r["field"] - ref["field"], axis=-1).max()
        print(
            f"| {name} | {mag.mean():.4f} | {mag.max():.4f} | "
            f"{np.linalg.norm(du, axis=1).max():.3f} | {rel(r['u'], ref['u']):.3f} | "
            f"{dfield:.3f} | {rel(r['field'], ref['field']):.3f} |"
        )
    print(
        "\nFA forces each FE level needs to hold the reference level's FA "
        "displacements, ‖K u_ref − f‖ / ‖f‖: "
        + ", ".join(
            f"h = {h:g}, g = {g:g}: {rel(r['k'] @ ref['u'].ravel(), loads.ravel()):.3f}"
            for (h, g), r in fe.items()
        )
        + ".\n"
    )

    print("## Mesh convergence: one FA (2 × 1 µm rigid patch) on the 1000 × 1000 × 100 µm block\n")
    print("| h [µm] | finest edge [µm] | g | DOFs | patch nodes | K along [nN/µm] | "
          "K across [nN/µm] | build [s] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for h in SINGLE_H:
        for g in SINGLE_G:
            n, npn, hmin, ka, kc, t = single_fa(h, g)
            print(
                f"| {h:g} | {hmin:.3f} | {g:g} | {n:,} | {npn} | {ka:.3f} | {kc:.3f} | {t:.1f} |"
            )
    kl = Layer().bind([[0.0, 0.0]], [0.0]).stiffness()
    print(f"\nLayer (uniform traction on the ellipse): {kl[0, 0]:.3f} / {kl[1, 1]:.3f} nN/µm.\n")

    if args.no_nh:
        return
    h, g = levels[args.nh_level]
    lin = fe[(h, g)]
    print(
        f"## Linear vs neo-Hookean at the cell's load level (FE level h = {h:g}, g = {g:g})\n\n"
        "Displacement control: the FAs displaced as the linear block displaces them under the "
        "cell's loads, u_lin = G f; the neo-Hookean block's forces f_NH at u_lin against the "
        "loads f. Load control: the neo-Hookean block's FA displacements u_NH under the loads "
        "f, against u_lin. Newton iterations are global ones (each a factorisation of the "
        "block's tangent), over all load increments; local = the local relaxations of "
        "snap-throughs at the patch rims (solves / iterations); folded top faces = faces of "
        "the top surface that the solution turns over (creases ahead of strongly displaced "
        "patches; no self-contact is modelled).\n"
    )
    print("| ε_A | control | Newton iterations | increments (failed) | local | solve [s] | "
          "relative difference, all FAs | relative difference, FAs away from folds | "
          "median per-FA difference | mean abs NH / mean abs linear, away from folds | "
          "folded top faces | FAs at folds | peak memory [GB] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    u_path = os.path.join(cache or ".", f"u-lin-h{h:g}-g{g:g}.npy")
    os.makedirs(os.path.dirname(u_path), exist_ok=True)
    np.save(u_path, lin["u"])
    for eps in (0.0, 0.1):
        t0 = time.perf_counter()
        try:
            r = cached(
                cache, f"fe-nh-h{h:g}-g{g:g}-e{eps:g}", fe_level, h, g, "neo-hookean", eps,
                u_path, args.verbose,
            )  # fmt: skip
        except GeometryError as exc:  # reported, not hidden: the block found no equilibrium
            t_fail = time.perf_counter() - t0
            print(f"| {eps:g} | | failed after {t_fail:.0f} s: {exc} |" + " |" * 10)
            continue
        f_nh = -r["forces"]  # force on the substrate, comparable to the loads
        cases = [
            ("u = u_lin: f_NH vs f [nN]", r["newton"], r["t_u"], f_nh, loads),
            ("loads f: u_NH vs u_lin [µm]", r["newton_loads"], r["t_loads"], r["u_nh"], lin["u"]),
        ]
        for (name, nw, t_solve, a, b), where in zip(cases, r["folds"], strict=True):
            # the FAs next to a fold carry the missing self-contact: the others apart
            gap = np.linalg.norm(where[:, None, :] - fa[None, :, :], axis=-1).min(
                axis=0, initial=np.inf
            )
            far = gap > FOLD_RADIUS
            per_fa = np.linalg.norm(a - b, axis=1) / np.linalg.norm(b, axis=1)
            mag = np.linalg.norm(a[far], axis=1).mean() / np.linalg.norm(b[far], axis=1).mean()
            print(
                f"| {eps:g} | {name} | {nw.iterations} | {nw.increments} ({nw.failed_increments}) "
                f"| {nw.local_solves} / {nw.local_iterations} | {t_solve:.0f} | {rel(a, b):.4f} | "
                f"{rel(a[far], b[far]):.4f} | {np.median(per_fa):.4f} | {mag:.4f} | "
                f"{nw.folded_faces} | {(~far).sum()} | {r['rss_gb']:.1f} |"
            )


if __name__ == "__main__":
    main()
