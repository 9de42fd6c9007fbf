"""Tutorial 2 — a small monolayer: build, relax with a trajectory, analyse it with MDAnalysis.

Run it from the repository root::

    python tutorials/02_monolayer.py              # writes tutorial_output/02_*

What it shows
-------------
1. ``cellase.build.monolayer`` tessellates a square domain into cells (about
   5,000 µm² each), fills every cell with its own network and joins
   neighbouring cells by ``junction`` bonds.
2. The activated network relaxes on its FAs (0 % area strain) with the
   sparse Newton solver, an ASE optimiser: a ``cellase.io.TrajectoryWriter``
   attached to it writes every *interval*-th step, and the final state once,
   to ``02_relax.data`` (LAMMPS data file: the bonds, typed by fibre class)
   and ``02_relax.dcd`` (the frames).
3. MDAnalysis reads the pair back (``cellase.io.read_trajectory``): bond
   lengths per fibre class over the frames, as stretches λ = length / r_a
   against the topology's zero-force lengths (r_a = a r0), and the junction
   strain length / r0 − 1. Activation (a < 1) makes the fibres pull: the
   cells contract towards their FAs and the junctions between them stretch.
4. ``cellase.plot`` draws the relaxed monolayer; matplotlib the analysis.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import cellase  # noqa: E402
from cellase.materials import FIBRE_CLASSES  # noqa: E402
from cellase.optimize import Newton  # noqa: E402
from cellase.plot import CLASS_COLOURS, plot_network, save_figure  # noqa: E402
from cellase.topology import get_bonds  # noqa: E402

#: Fibre classes whose stretch is plotted (the membrane is very soft and the
#: nuclear membrane / nuclear actin nearly rigid: they stay near λ = 1).
SHOWN = ("cortex", "ventral_sf", "perinuclear_sf", "junction")


def _bond_rows(mda_pairs: np.ndarray, i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    """Topology row of each MDAnalysis bond, matched by its (unordered) atom pair.

    MDAnalysis merges bonds that join the same two atoms (two relayed
    perinuclear SFs sharing an FA and a nuclear point); such bonds have the
    same class and r0, so either row serves.
    """
    key = np.minimum(i, j) * n + np.maximum(i, j)
    order = np.argsort(key, kind="stable")
    mk = mda_pairs.min(axis=1) * n + mda_pairs.max(axis=1)
    pos = np.searchsorted(key[order], mk)
    rows = order[np.minimum(pos, len(key) - 1)]
    if not np.array_equal(key[rows], mk):
        raise RuntimeError("a bond read by MDAnalysis is not in the topology")
    return rows


def _quartiles(x: np.ndarray) -> tuple[float, float, float]:
    q1, med, q3 = np.percentile(x, [25, 50, 75])
    return float(q1), float(med), float(q3)


def main(
    seed: int = 0,
    out_dir: str | Path = "tutorial_output",
    n_cells: int = 6,
    area_per_cell: float = 5000.0,
    interval: int = 2,
    fmax: float = 1e-3,
) -> dict:
    """Run the tutorial; return its headline numbers."""
    if n_cells < 2:
        raise ValueError(f"n_cells = {n_cells}: a monolayer with junctions needs >= 2 cells")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    # 1. the monolayer
    layer = cellase.build.monolayer(n_cells=n_cells, area=n_cells * area_per_cell, seed=seed)
    counts = cellase.summary(layer)
    n_junctions = counts["bonds"]["junction"]
    print(cellase.topology.format_summary(counts))

    # 2. relax at 0 % area strain, writing the trajectory (what cellase.relax does, by hand)
    work = cellase.relaxation.prepare(layer, area_strain=0.0)
    work.calc = cellase.calculators.NetworkCalculator(activated=True)
    opt = Newton(work, logfile=None, norm="l2")
    traj = cellase.io.TrajectoryWriter(out / "02_relax", work, interval=interval)
    traj.attach(opt)  # a frame at step 0, interval, 2 interval, ...
    converged = opt.run(fmax=fmax, steps=1000)
    n_frames = traj.finish(step=opt.nsteps)  # + the final state, if not written yet
    residual = float(np.linalg.norm(work.get_forces()[:, :2]))
    fa = np.flatnonzero(work.arrays["fa"])
    fa_forces = work.get_forces(apply_constraint=False)[fa, :2]
    print(
        f"relaxed: residual {residual:.1e} nN after {opt.nsteps} Newton steps; "
        f"{n_frames} frames in {traj.dcd_path.name} (steps {traj.steps})"
    )

    # 3. the trajectory through MDAnalysis
    u = cellase.io.read_trajectory(traj.dcd_path)
    bonds = u.bonds  # one access: each rebuilds the group
    b = get_bonds(layer)
    rows = _bond_rows(bonds.indices, b.i, b.j, len(layer))
    names = cellase.io.bond_type_names()
    cls = np.array([names[bond.type] for bond in bonds])
    assert np.array_equal(cls, np.asarray(FIBRE_CLASSES)[b.fibre_class[rows]])
    r_a, r0 = b.r_a(True)[rows], b.r0[rows]
    junction = cls == "junction"
    present = [c for c in FIBRE_CLASSES if np.any(cls == c)]
    steps, stretch, jstrain = [], {c: [] for c in present}, []
    for ts in u.trajectory:
        length = bonds.values()  # [µm]
        steps.append(traj.steps[ts.frame])
        lam = length / r_a
        for c in present:
            stretch[c].append(_quartiles(lam[cls == c]))
        jstrain.append(_quartiles(length[junction] / r0[junction] - 1.0))
    stretch_arr = {c: np.array(v) for c, v in stretch.items()}  # (n_frames, 3): q1, median, q3
    jstrain_arr = np.array(jstrain)
    final_j = length[junction] / r0[junction] - 1.0

    # 4. figures
    fig, (ax, zoom) = plt.subplots(
        1, 2, figsize=(16, 7.5), constrained_layout=True, width_ratios=(1.6, 1)
    )
    plot_network(
        work,
        ax=ax,
        reference=True,
        legend=False,
        title=f"{n_cells}-cell monolayer relaxed at 0 % area strain (dashed: reference outline)",
    )
    # zoom on the junctions nearest the domain centre (the cells are ~2 δ = 2 µm apart)
    jb = b.fibre_class == cellase.materials.fibre_code("junction")
    mid = 0.5 * (work.positions[b.i[jb], :2] + work.positions[b.j[jb], :2])
    cx, cy = mid[np.argmin(np.hypot(*mid.T))]
    plot_network(work, ax=zoom, reference=True, title="junctions near the centre")
    zoom.set_aspect("equal", adjustable="box")
    zoom.set(xlim=(cx - 10, cx + 10), ylim=(cy - 10, cy + 10))
    ax.add_patch(plt.Rectangle((cx - 10, cy - 10), 20, 20, fill=False, ec="k", lw=1))
    fig_network = save_figure(fig, out / "02_monolayer.png")
    plt.close(fig)

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.5), constrained_layout=True)
    ax = axes[0]
    for c in SHOWN:
        if c not in stretch_arr:
            continue
        q = stretch_arr[c]
        ax.plot(steps, q[:, 1], "o-", ms=3, color=CLASS_COLOURS[c], label=c.replace("_", " "))
        ax.fill_between(steps, q[:, 0], q[:, 2], color=CLASS_COLOURS[c], alpha=0.2, lw=0)
    ax.axhline(1.0, color="k", lw=0.5, ls=":")
    ax.set(
        xlabel="Newton step",
        ylabel="length / r_a (median, IQR)",
        title="bond stretch per fibre class",
    )
    ax.legend(fontsize="small", frameon=False, loc="center right")
    ax = axes[1]
    ax.plot(steps, 100 * jstrain_arr[:, 1], "o-", ms=3, color=CLASS_COLOURS["junction"])
    ax.fill_between(
        steps,
        100 * jstrain_arr[:, 0],
        100 * jstrain_arr[:, 2],
        color=CLASS_COLOURS["junction"],
        alpha=0.2,
        lw=0,
    )
    ax.axhline(0.0, color="k", lw=0.5, ls=":")
    ax.set(
        xlabel="Newton step",
        ylabel="junction strain length / r0 − 1 [%]",
        title=f"junction strain ({n_junctions} junctions; median, IQR)",
    )
    ax = axes[2]
    ax.hist(100 * final_j, bins=40, color=CLASS_COLOURS["junction"])
    ax.set(xlabel="junction strain [%]", ylabel="junctions", title="relaxed junction strain")
    fig_analysis = save_figure(fig, out / "02_analysis.png")
    plt.close(fig)
    wall = time.perf_counter() - t0
    print(
        f"junction strain, relaxed: median {100 * jstrain_arr[-1, 1]:.2f} % "
        f"(IQR {100 * jstrain_arr[-1, 0]:.2f} – {100 * jstrain_arr[-1, 2]:.2f} %); "
        f"figures: {fig_network.name}, {fig_analysis.name}; {wall:.1f} s"
    )
    return {
        "counts": counts,
        "n_junctions": n_junctions,
        "converged": bool(converged),
        "residual": residual,
        "n_iter": int(opt.nsteps),
        "mean_fa_force": float(np.mean(np.linalg.norm(fa_forces, axis=1))),
        "net_fa_force": float(np.linalg.norm(fa_forces.sum(axis=0))),
        "n_frames": n_frames,
        "steps": list(traj.steps),
        "n_mda_bonds": len(bonds),
        "stretch": stretch_arr,
        "junction_strain": jstrain_arr,
        "final_junction_strain": final_j,
        "trajectory": (traj.data_path, traj.dcd_path),
        "figures": (fig_network, fig_analysis),
        "wall_time": wall,
    }


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="tutorial_output")
    ap.add_argument("--cells", type=int, default=6, help="number of cells")
    ap.add_argument("--interval", type=int, default=2, help="Newton steps between frames")
    a = ap.parse_args()
    main(seed=a.seed, out_dir=a.out, n_cells=a.cells, interval=a.interval)
