"""Figures of a main-job results file (``cellase tfm``), drawn from the HDF5 alone.

The layout read here is :mod:`cellase.experiment.store`'s.

:func:`write_figures` writes, in a folder:

* ``cell_NNN.png`` per cell, one row per load case: the relaxed network over
  its reference outline; a marker overlay (reference → deformed, 16 µm
  around the FA that moved most); the area-strain map from the images and
  the directly projected one, each with the region under the cell (``//``)
  and its vicinity (``\\\\``) hatched; the 4-bin histograms of both regions
  with the values the rule took;
* ``fa_forces.png``: the FA-force histogram per load case, all cells pooled;
* ``delta_eps_A.png``: Δε_A per cell from the images (with the spread over
  marker sets) and direct, per load case.
"""

from __future__ import annotations

import os
from pathlib import Path

import h5py
import numpy as np

from ..errors import FileFormatError
from .store import FORMATS

__all__ = ["write_figures"]

_WINDOW_UM = 16.0


def _extent(maps: h5py.Group) -> tuple[float, float, float, float]:
    ox, oy = (float(v) for v in maps.attrs["origin"])
    ny, nx = (int(v) for v in maps.attrs["shape"])
    px = float(maps.attrs["pixel_um"])
    return (ox, ox + (nx - 1) * px, oy, oy + (ny - 1) * px)


def _bins(g: h5py.Group, source: str) -> dict:
    out = {}
    b = g["bins"]
    for region in ("under", "around"):
        key = f"{source}_{region}"
        if f"{key}_edges" not in b:
            return {}
        edges, counts = b[f"{key}_edges"][()], b[f"{key}_counts"][()]
        out[f"{region} ({source})"] = (edges, counts, float(b.attrs[f"{key}_value"]))
    return out


def _cell_figure(cg: h5py.Group, path: Path) -> Path:
    import matplotlib.pyplot as plt

    from .. import io
    from ..plot import plot_bins, plot_markers, plot_network, plot_strain_map, save_figure

    cases = sorted(
        (g for g in cg.values() if isinstance(g, h5py.Group) and g.attrs.get("complete", False)),
        key=lambda g: float(g.attrs["area_strain"]),
    )
    fig, axes = plt.subplots(
        len(cases), 5, figsize=(27, 5.2 * len(cases)), squeeze=False, layout="constrained"
    )
    for row, g in zip(axes, cases, strict=True):
        eps = float(g.attrs["area_strain"])
        maps = g["maps"]
        extent = _extent(maps)
        outline, vicinity = maps["outline"][()], maps["vicinity"][()]
        tag = f"cell {int(cg.attrs['cell'])}, ε_A = {eps:g}"
        plot_network(
            io.read_group(g["relaxed"]),
            ax=row[0],
            reference=True,
            legend=False,
            title=f"{tag}: relaxed over reference",
        )
        if "markers" in maps:
            u = g["fa_displacements"][()]
            centre = g["fa_positions"][()][int(np.argmax(np.linalg.norm(u, axis=1)))]
            h = _WINDOW_UM / 2
            plot_markers(
                maps["markers"][()],
                maps["markers_deformed"][()],
                window=(centre[0] - h, centre[0] + h, centre[1] - h, centre[1] + h),
                ax=row[1],
                title="markers near the largest FA displacement",
            )
        else:
            row[1].set_axis_off()
        # the colour scale is centred on the far-field strain of the load case
        centre_eps = (
            eps
            if "strain_direct" not in maps
            else float(np.median(maps["strain_direct"][()][maps["around"][()]]))
        )
        for ax, name, label in (
            (row[2], "strain_images", "images (registration)"),
            (row[3], "strain_direct", "direct (exact field, projected)"),
        ):
            if name in maps:
                plot_strain_map(
                    maps[name][()],
                    extent,
                    outline,
                    vicinity,
                    ax=ax,
                    centre=centre_eps,
                    title=f"ε_A, {label}",
                )
            else:
                ax.set_axis_off()
        bins = {**_bins(g, "images"), **_bins(g, "direct")}
        if bins:
            d = g["delta_eps_A"][()]
            dd = g["delta_eps_A_direct"][()]
            plot_bins(bins, ax=row[4], title=f"4 bins: Δε_A images {d:.4f}, direct {dd:.4f}")
        else:
            row[4].set_axis_off()
    out = save_figure(fig, path)
    plt.close(fig)
    return out


def _summary_figures(f: h5py.File, folder: Path) -> list[Path]:
    import matplotlib.pyplot as plt

    from ..plot import plot_fa_force_histogram, save_figure

    forces: dict[str, list] = {}
    delta: dict[float, list] = {}
    for name in sorted(k for k in f if k.startswith("cell_")):
        for g in f[name].values():
            if not (isinstance(g, h5py.Group) and g.attrs.get("complete", False)):
                continue
            eps = float(g.attrs["area_strain"])
            forces.setdefault(f"ε_A = {eps:g}", []).append(g["fa_forces"][()])
            sets = g["delta_eps_A_sets"][()]
            delta.setdefault(eps, []).append(
                (int(f[name].attrs["cell"]), sets, float(g["delta_eps_A_direct"][()]))
            )
    written = []
    fig, ax = plt.subplots(figsize=(6, 4))
    plot_fa_force_histogram(
        {k: np.concatenate(v) for k, v in forces.items()}, ax=ax, title="FA forces, all cells"
    )
    written.append(save_figure(fig, folder / "fa_forces.png"))
    plt.close(fig)
    fig, axes = plt.subplots(1, len(delta), figsize=(5 * len(delta), 4), squeeze=False)
    for ax, (eps, rows) in zip(axes[0], sorted(delta.items()), strict=True):
        cells = np.array([r[0] for r in rows])
        for c, sets, _ in rows:
            if len(sets):
                ax.errorbar(
                    c - 0.1,
                    sets.mean(),
                    yerr=[[sets.mean() - sets.min()], [sets.max() - sets.mean()]],
                    fmt="o",
                    color="#0072B2",
                    capsize=3,
                )
        ax.plot(cells + 0.1, [r[2] for r in rows], "s", color="#D55E00", label="direct")
        ax.plot([], [], "o", color="#0072B2", label="images (range over marker sets)")
        ax.set_xlabel("cell")
        ax.set_ylabel("Δε_A")
        ax.set_title(f"ε_A = {eps:g}")
        ax.legend(fontsize="small", frameon=False)
    written.append(save_figure(fig, folder / "delta_eps_A.png"))
    plt.close(fig)
    return written


def write_figures(path: str | os.PathLike, folder: str | os.PathLike) -> list[Path]:
    """Write the figures of a ``cellase tfm`` results file into ``folder``; return their paths.

    Raises
    ------
    FileFormatError
        ``path`` is not a ``cellase tfm`` results file.
    """
    out = Path(os.fspath(folder))
    out.mkdir(parents=True, exist_ok=True)
    written = []
    with h5py.File(os.fspath(path), "r") as f:
        if f.attrs.get("format") != FORMATS["tfm"][0]:
            raise FileFormatError(f"{path} is not a cellase tfm results file")
        for name in sorted(k for k in f if k.startswith("cell_")):
            written.append(_cell_figure(f[name], out / f"{name}.png"))
        written += _summary_figures(f, out)
    return written
