"""Figures of networks (matplotlib; safe under the non-interactive ``Agg`` backend).

Nothing here calls ``plt.show()``: every function draws into an Axes (a new
one if ``ax=None``) and returns it; :func:`save_figure` writes it to a file.

Colours
-------
One fixed colour per fibre class (:data:`CLASS_COLOURS`), taken from the
Okabe–Ito colour-blind-safe palette plus a light grey for the cortex:

==================  ===========  ==========
class               colour       hex
==================  ===========  ==========
cortex              light grey   ``#BBBBBB``
ventral_sf          vermillion   ``#D55E00``
perinuclear_sf      orange       ``#E69F00``
nuclear_actin       purple       ``#CC79A7``
membrane            black        ``#000000``
nuclear_membrane    blue         ``#0072B2``
junction            green        ``#009E73``
==================  ===========  ==========

Focal adhesions are sky-blue dots (``#56B4E9``) with a dark edge.

Examples
--------
>>> import matplotlib
>>> matplotlib.use("Agg")
>>> import numpy as np
>>> from ase import Atoms
>>> from cellase import topology
>>> from cellase.plot import plot_network
>>> atoms = Atoms(positions=[[0, 0, 0], [1, 0, 0], [1, 1, 0]])
>>> _ = topology.set_bonds(atoms, [0, 1], [1, 2], ["cortex", "ventral_sf"])
>>> ax = plot_network(atoms, reference=True)
>>> sorted(c.get_label() for c in ax.collections if c.get_gid() == "cellase:bonds")
['cortex', 'ventral_sf']
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from ase import Atoms
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure, SubFigure
from matplotlib.lines import Line2D
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError
from .materials import FIBRE_CLASSES
from .topology import get_bonds

__all__ = [
    "CLASS_COLOURS",
    "CLASS_LINEWIDTHS",
    "FA_COLOUR",
    "SERIES_COLOURS",
    "plot_bins",
    "plot_fa_force_histogram",
    "plot_markers",
    "plot_network",
    "plot_sensitivity",
    "plot_strain_map",
    "save_figure",
]

#: Colour of each fibre class (colour-blind friendly, Okabe–Ito + light grey).
CLASS_COLOURS: dict[str, str] = {
    "cortex": "#BBBBBB",
    "ventral_sf": "#D55E00",
    "perinuclear_sf": "#E69F00",
    "nuclear_actin": "#CC79A7",
    "membrane": "#000000",
    "nuclear_membrane": "#0072B2",
    "junction": "#009E73",
}

#: Default line width of each fibre class [points].
CLASS_LINEWIDTHS: dict[str, float] = {
    "cortex": 0.5,
    "ventral_sf": 1.2,
    "perinuclear_sf": 1.2,
    "nuclear_actin": 0.8,
    "membrane": 1.0,
    "nuclear_membrane": 1.0,
    "junction": 1.0,
}

#: Face colour of the focal-adhesion dots.
FA_COLOUR = "#56B4E9"

#: Colours of the series of one plot (regions, load cases), in order (Okabe–Ito).
SERIES_COLOURS = ("#0072B2", "#D55E00", "#009E73", "#CC79A7")

_FALLBACK_COLOURS = ("#F0E442", "#555555", "#882255", "#44AA99")  # for classes added later
_REFERENCE_CLASSES = ("membrane", "nuclear_membrane")
_REFERENCE_STYLE = {"colors": "#888888", "linewidths": 0.6, "linestyles": "--"}
# drawing order, bottom to top (absent names are skipped)
_Z_ORDER = (
    "cortex",
    "junction",
    "nuclear_actin",
    "perinuclear_sf",
    "ventral_sf",
    "nuclear_membrane",
    "membrane",
)


def _colour(name: str) -> str:
    if name in CLASS_COLOURS:
        return CLASS_COLOURS[name]
    return _FALLBACK_COLOURS[FIBRE_CLASSES.index(name) % len(_FALLBACK_COLOURS)]


def _linewidths(linewidth: float | Mapping[str, float] | None) -> dict[str, float]:
    widths = {name: CLASS_LINEWIDTHS.get(name, 1.0) for name in FIBRE_CLASSES}
    if linewidth is None:
        return widths
    if isinstance(linewidth, Mapping):
        unknown = set(linewidth) - set(FIBRE_CLASSES)
        if unknown:
            raise ParameterError(
                f"linewidth for unknown fibre class(es) {sorted(unknown)}; "
                f"valid: {', '.join(FIBRE_CLASSES)}"
            )
        widths.update({k: float(v) for k, v in linewidth.items()})
        return widths
    lw = float(linewidth)
    if not lw > 0:
        raise ParameterError(f"linewidth = {linewidth!r} must be > 0 [points]")
    return dict.fromkeys(FIBRE_CLASSES, lw)


def _segments(xy: NDArray, i: NDArray, j: NDArray) -> NDArray:
    """(m, 2, 2) array of line segments from node positions *xy* (n, 2)."""
    return np.stack([xy[i], xy[j]], axis=1)


def _reference_outline(atoms: Atoms, reference: bool | Atoms | ArrayLike) -> NDArray:
    """Segments of the membrane and nuclear membrane at the reference positions."""
    if isinstance(reference, Atoms):
        source, xy = reference, np.asarray(reference.positions)[:, :2]
    elif reference is True:
        if "reference" not in atoms.arrays:
            raise ParameterError(
                "reference=True needs atoms.arrays['reference']; pass the reference "
                "positions (n, 3) or an Atoms instead"
            )
        source, xy = atoms, np.asarray(atoms.arrays["reference"])[:, :2]
    else:
        arr = np.asarray(reference, dtype=float)
        if arr.ndim != 2 or arr.shape[0] != len(atoms) or arr.shape[1] not in (2, 3):
            raise ParameterError(
                f"reference positions have shape {arr.shape}; expected ({len(atoms)}, 3) "
                f"or ({len(atoms)}, 2), an Atoms, or True"
            )
        source, xy = atoms, arr[:, :2]
    b = get_bonds(source)
    keep = np.isin(b.fibre_class, [FIBRE_CLASSES.index(c) for c in _REFERENCE_CLASSES])
    return _segments(xy, b.i[keep], b.j[keep])


def plot_network(
    atoms: Atoms,
    ax: Axes | None = None,
    reference: bool | Atoms | ArrayLike | None = None,
    show_fa: bool = True,
    linewidth: float | Mapping[str, float] | None = None,
    legend: bool = True,
    title: str | None = None,
) -> Axes:
    """Draw a network: bonds coloured by fibre class, FA nodes as dots.

    Parameters
    ----------
    atoms : ase.Atoms
        A network with a topology; x, y of the positions are drawn [µm].
    ax : matplotlib.axes.Axes, optional
        Where to draw; default a new figure (``plt.subplots()``).
    reference : True, ase.Atoms or array_like (n, 3), optional
        Also draw the reference outline — membrane and nuclear-membrane bonds
        at reference positions — as thin dashed grey lines under the network.
        ``True``: ``atoms.arrays["reference"]``; an array: reference positions
        of the atoms of *atoms* [µm]; an Atoms: that network's own outline.
    show_fa : bool, default True
        Draw the nodes with ``atoms.arrays["fa"]`` set as dots.
    linewidth : float or mapping, optional
        Line width [points] of every class, or a mapping class name -> width
        overriding :data:`CLASS_LINEWIDTHS`.
    legend : bool, default True
        Add a legend with the classes present (and FAs, reference), outside
        the axes on the right (:func:`save_figure` keeps it in the picture).
    title : str, optional
        Axes title.

    Returns
    -------
    matplotlib.axes.Axes
        The Axes. Each fibre class present is one
        :class:`~matplotlib.collections.LineCollection` with the class name as
        label and gid ``"cellase:bonds"``; the reference outline has gid
        ``"cellase:reference"`` and the FA dots ``"cellase:fa"``.

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> from ase import Atoms
    >>> from cellase import topology
    >>> atoms = Atoms(positions=[[0, 0, 0], [1, 0, 0], [1, 1, 0]])
    >>> _ = topology.set_bonds(atoms, [0, 1, 2], [1, 2, 0], "membrane")
    >>> ax = plot_network(atoms, title="triangle")
    >>> ax.get_xlabel()
    'x [µm]'
    """
    bonds = get_bonds(atoms)
    widths = _linewidths(linewidth)
    if ax is None:
        _, ax = plt.subplots()
    xy = np.asarray(atoms.positions, dtype=float)[:, :2]
    handles: dict[str, Line2D] = {}
    ref_handle = None

    if reference is not None and reference is not False:
        seg = _reference_outline(atoms, reference)
        lc = LineCollection(seg, zorder=1, label="reference", **_REFERENCE_STYLE)
        lc.set_gid("cellase:reference")
        ax.add_collection(lc, autolim=True)
        ref_handle = Line2D([], [], color="#888888", lw=0.6, ls="--", label="reference")

    order = [c for c in _Z_ORDER if c in FIBRE_CLASSES]
    order += [c for c in FIBRE_CLASSES if c not in order]
    for z, name in enumerate(order):
        mask = bonds.fibre_class == FIBRE_CLASSES.index(name)
        if not mask.any():
            continue
        lc = LineCollection(
            _segments(xy, bonds.i[mask], bonds.j[mask]),
            colors=_colour(name),
            linewidths=widths[name],
            zorder=2 + 0.01 * z,
            label=name,
        )
        lc.set_gid("cellase:bonds")
        ax.add_collection(lc, autolim=True)
        handles[name] = Line2D(
            [], [], color=_colour(name), lw=max(widths[name], 1.0), label=name.replace("_", " ")
        )

    fa_handle = None
    if show_fa and "fa" in atoms.arrays:
        fa = np.asarray(atoms.arrays["fa"], dtype=bool)
        if fa.any():
            pts = ax.scatter(
                xy[fa, 0],
                xy[fa, 1],
                s=12,
                c=FA_COLOUR,
                edgecolors="#222222",
                linewidths=0.4,
                zorder=3,
                label="focal adhesion",
            )
            pts.set_gid("cellase:fa")
            fa_handle = Line2D(
                [],
                [],
                ls="",
                marker="o",
                markersize=4,
                markerfacecolor=FA_COLOUR,
                markeredgecolor="#222222",
                markeredgewidth=0.4,
                label="focal adhesion",
            )

    ax.autoscale_view()
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [µm]")
    ax.set_ylabel("y [µm]")
    if title is not None:
        ax.set_title(title)
    entries = [handles[c] for c in FIBRE_CLASSES if c in handles]  # legend in class order
    entries += [h for h in (fa_handle, ref_handle) if h is not None]
    if legend and entries:
        ax.legend(
            handles=entries,
            loc="upper left",
            bbox_to_anchor=(1.02, 1.0),
            fontsize="small",
            frameon=False,
            borderaxespad=0.0,
        )
    return ax


def save_figure(
    fig_or_ax: Figure | SubFigure | Axes,
    path: str | os.PathLike,
    dpi: float = 150,
    **savefig_kwargs,
) -> Path:
    """Save a figure (or the figure of an Axes), creating the parent folder.

    Parameters
    ----------
    fig_or_ax : Figure, SubFigure or Axes
        What to save; an Axes or SubFigure saves its whole figure.
    path : str or os.PathLike
        Output file; the format follows the suffix (``.png``, ``.pdf``, ``.svg``, ...).
    dpi : float, default 150
        Resolution of raster output [dots per inch].
    **savefig_kwargs
        Passed to :meth:`matplotlib.figure.Figure.savefig` (default
        ``bbox_inches="tight"``).

    Returns
    -------
    pathlib.Path
        The path written.

    Examples
    --------
    >>> import matplotlib, os, tempfile
    >>> matplotlib.use("Agg")
    >>> import matplotlib.pyplot as plt
    >>> fig, ax = plt.subplots()
    >>> p = save_figure(ax, os.path.join(tempfile.mkdtemp(), "figs", "empty.png"))
    >>> p.stat().st_size > 0
    True
    >>> plt.close(fig)
    """
    if not isinstance(fig_or_ax, Axes | Figure | SubFigure):
        raise TypeError(
            f"save_figure needs a matplotlib Figure or Axes, got {type(fig_or_ax).__name__}"
        )
    fig = fig_or_ax
    for _ in range(100):  # Axes -> (Sub)Figure -> ... -> root Figure
        if isinstance(fig, Figure):
            break
        fig = fig.figure
    out = Path(os.fspath(path))
    out.parent.mkdir(parents=True, exist_ok=True)
    savefig_kwargs.setdefault("bbox_inches", "tight")
    fig.savefig(out, dpi=dpi, **savefig_kwargs)
    return out


# -- virtual TFM -------------------------------------------------------------------------


def _new_ax(ax: Axes | None) -> Axes:
    if ax is None:
        _, ax = plt.subplots()
    return ax


def plot_strain_map(
    strain: ArrayLike,
    extent: tuple[float, float, float, float],
    outline: ArrayLike | None = None,
    vicinity: ArrayLike | None = None,
    ax: Axes | None = None,
    vmax: float | None = None,
    centre: float = 0.0,
    title: str | None = None,
    colorbar: bool = True,
) -> Axes:
    """Draw an area-strain map with the region under the cell and its vicinity hatched.

    Parameters
    ----------
    strain : (ny, nx) array
        ε_A per pixel; row i at y = y_min + i·pixel (drawn with ``origin="lower"``).
    extent : (x_min, x_max, y_min, y_max)
        Pixel-centre extent [µm] (:attr:`cellase.tfm.FieldOfView.extent_um`).
    outline, vicinity : (k, 2) arrays, optional
        The cell outline (hatched ``//``) and the vicinity polygon (hatched ``\\\\``,
        the ring between them is the "around" region) [µm].
    vmax : float, optional
        Half-range of the diverging colour scale about ``centre`` (default:
        the 99th percentile of |ε_A − centre|).
    centre : float
        Strain at the middle of the colour scale (0, or 0.1 for the 10 % case).

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> import numpy as np
    >>> ax = plot_strain_map(np.zeros((10, 10)), (0, 9, 0, 9), [[2, 2], [7, 2], [7, 7]])
    >>> [p.get_hatch() for p in ax.patches]
    ['//']
    """
    from matplotlib.patches import Polygon

    eps = np.asarray(strain, dtype=float)
    ax = _new_ax(ax)
    if vmax is None:
        dev = np.abs(eps - centre)
        vmax = float(np.nanpercentile(dev, 99)) if np.isfinite(dev).any() else 1.0
        vmax = vmax if vmax > 0 else 1.0
    x0, x1, y0, y1 = extent
    dx = (x1 - x0) / max(eps.shape[1] - 1, 1)
    dy = (y1 - y0) / max(eps.shape[0] - 1, 1)
    im = ax.imshow(
        eps,
        origin="lower",
        cmap="RdBu_r",
        vmin=centre - vmax,
        vmax=centre + vmax,
        extent=(x0 - dx / 2, x1 + dx / 2, y0 - dy / 2, y1 + dy / 2),
        interpolation="nearest",
    )
    for poly, hatch, label in ((vicinity, "\\\\", "around"), (outline, "//", "under")):
        if poly is None:
            continue
        patch = Polygon(
            np.asarray(poly, dtype=float)[:, :2],
            closed=True,
            fill=False,
            hatch=hatch,
            edgecolor="#333333",
            linewidth=0.8,
            alpha=0.5,
            label=label,
        )
        ax.add_patch(patch)
    ax.set_xlabel("x [µm]")
    ax.set_ylabel("y [µm]")
    if title is not None:
        ax.set_title(title)
    if colorbar:
        ax.figure.colorbar(im, ax=ax, label="ε_A", shrink=0.8)
    return ax


def plot_bins(
    bins: Mapping[str, tuple[ArrayLike, ArrayLike, float]],
    ax: Axes | None = None,
    title: str | None = None,
) -> Axes:
    """Draw the 4-bin histograms of the SPEC §7 rule, one step outline per region.

    Parameters
    ----------
    bins : mapping
        ``label -> (edges (5,), counts (4,), value)``: each region's bins and
        the value the rule took (drawn as a dashed vertical line).

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> ax = plot_bins({"under": ([0, 1, 2, 3, 4], [5, 3, 1, 1], 0.875)})
    >>> len(ax.lines)
    1
    """
    ax = _new_ax(ax)
    for k, (label, (edges, counts, value)) in enumerate(bins.items()):
        e = np.asarray(edges, dtype=float)
        c = np.asarray(counts, dtype=float)
        frac = c / c.sum() if c.sum() else c
        colour = SERIES_COLOURS[k % len(SERIES_COLOURS)]
        ax.stairs(frac, e, color=colour, linewidth=1.4, label=f"{label}: {value:.4f}")
        ax.axvline(value, color=colour, linestyle="--", linewidth=1.0)
    ax.set_xlabel("ε_A")
    ax.set_ylabel("fraction of pixels")
    ax.legend(fontsize="small", frameon=False)
    if title is not None:
        ax.set_title(title)
    return ax


def plot_fa_force_histogram(
    forces: Mapping[str, ArrayLike],
    ax: Axes | None = None,
    bins: int = 30,
    title: str | None = None,
) -> Axes:
    """Histogram of FA force magnitudes [nN], one step outline per load case.

    Parameters
    ----------
    forces : mapping
        ``label -> (n, 2) forces`` (or (n,) magnitudes) [nN].

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> ax = plot_fa_force_histogram({"0 %": [[1.0, 0.0], [0.0, 2.0]]})
    >>> ax.get_xlabel()
    'FA force [nN]'
    """
    ax = _new_ax(ax)
    mags = {}
    for label, f in forces.items():
        a = np.asarray(f, dtype=float)
        mags[label] = np.linalg.norm(a, axis=-1) if a.ndim == 2 else a.ravel()
    top = max((float(m.max()) for m in mags.values() if m.size), default=1.0)
    edges = np.linspace(0.0, top * 1.02, bins + 1)
    for k, (label, m) in enumerate(mags.items()):
        counts, _ = np.histogram(m, bins=edges)
        ax.stairs(
            counts,
            edges,
            color=SERIES_COLOURS[k % len(SERIES_COLOURS)],
            linewidth=1.4,
            label=f"{label}: mean {m.mean():.2f} nN (n = {m.size})",
        )
    ax.set_xlabel("FA force [nN]")
    ax.set_ylabel("FAs")
    ax.legend(fontsize="small", frameon=False)
    if title is not None:
        ax.set_title(title)
    return ax


def plot_markers(
    reference: ArrayLike,
    deformed: ArrayLike,
    window: tuple[float, float, float, float] | None = None,
    image: ArrayLike | None = None,
    extent: tuple[float, float, float, float] | None = None,
    ax: Axes | None = None,
    title: str | None = None,
) -> Axes:
    """Markers in the reference (open circles) and deformed state (dots), joined by arrows.

    Parameters
    ----------
    reference, deformed : (n, 2) arrays
        Marker positions [µm].
    window : (x_min, x_max, y_min, y_max), optional
        The part to show [µm] (default: everything).
    image, extent : optional
        A grey-scale image drawn underneath, and its pixel-centre extent [µm].

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> ax = plot_markers([[0, 0], [1, 1]], [[0.1, 0], [1, 1.2]])
    >>> len(ax.collections)
    3
    """
    x = np.asarray(reference, dtype=float).reshape(-1, 2)
    y = np.asarray(deformed, dtype=float).reshape(-1, 2)
    ax = _new_ax(ax)
    if window is not None:
        x0, x1, y0, y1 = window
        keep = (x[:, 0] >= x0) & (x[:, 0] <= x1) & (x[:, 1] >= y0) & (x[:, 1] <= y1)
        x, y = x[keep], y[keep]
    if image is not None and extent is not None:
        ax.imshow(np.asarray(image), origin="lower", cmap="gray", extent=extent)
    ax.scatter(
        x[:, 0],
        x[:, 1],
        s=14,
        facecolors="none",
        edgecolors="#0072B2",
        linewidths=0.7,
        label="reference",
    )
    ax.scatter(y[:, 0], y[:, 1], s=6, c="#D55E00", label="deformed")
    d = y - x
    ax.quiver(
        x[:, 0],
        x[:, 1],
        d[:, 0],
        d[:, 1],
        angles="xy",
        scale_units="xy",
        scale=1.0,
        width=0.003,
        color="#444444",
    )
    if window is not None:
        ax.set_xlim(window[0], window[1])
        ax.set_ylim(window[2], window[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x [µm]")
    ax.set_ylabel("y [µm]")
    ax.legend(fontsize="small", frameon=False, loc="upper right")
    if title is not None:
        ax.set_title(title)
    return ax


def plot_sensitivity(rows, control: str = "control") -> Figure:
    """The sensitivity bar plot of a parameter study: Δε_A per variant, absolute and relative.

    Parameters
    ----------
    rows : list of dict
        :attr:`cellase.study.StudySummary.rows` (``variant``, ``area_strain``,
        ``delta_eps_A``, ``delta_eps_A_sem``, ``relative``, and the ``_direct``
        columns).
    control : str
        The control variant (drawn first, its relative change is 0).

    Returns
    -------
    Figure
        Two panels: Δε_A ± SEM per variant and load case (images filled,
        direct hatched), and the change relative to the control [%].

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> rows = [dict(variant=v, area_strain=e, delta_eps_A=d, delta_eps_A_sem=0.001,
    ...              relative=r, delta_eps_A_direct=d, delta_eps_A_direct_sem=0.001,
    ...              relative_direct=r)
    ...         for v, e, d, r in [("control", 0.0, 0.02, 0.0), ("rep1", 0.0, 0.03, 0.5)]]
    >>> fig = plot_sensitivity(rows)
    >>> len(fig.axes)
    2
    """
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    cases = sorted({r["area_strain"] for r in rows})
    fig, (ax_abs, ax_rel) = plt.subplots(1, 2, figsize=(max(8.0, 1.6 * len(variants) + 4), 4.2))
    width = 0.8 / (2 * len(cases))
    x = np.arange(len(variants))
    for c, eps in enumerate(cases):
        by = {r["variant"]: r for r in rows if r["area_strain"] == eps}
        for s, (suffix, hatch, label) in enumerate(
            (("", None, "images"), ("_direct", "//", "direct"))
        ):
            val = [by[v]["delta_eps_A" + suffix] if v in by else np.nan for v in variants]
            err = [by[v]["delta_eps_A" + suffix + "_sem"] if v in by else np.nan for v in variants]
            rel = [100 * by[v]["relative" + suffix] if v in by else np.nan for v in variants]
            off = (2 * c + s - len(cases) + 0.5) * width
            kw = dict(
                width=width,
                color=SERIES_COLOURS[c % len(SERIES_COLOURS)],
                hatch=hatch,
                alpha=0.9 if s == 0 else 0.5,
                edgecolor="#333333",
                linewidth=0.5,
            )
            ax_abs.bar(
                x + off,
                val,
                yerr=np.nan_to_num(err),
                capsize=2,
                label=f"ε_A = {eps:g}, {label}",
                **kw,
            )
            ax_rel.bar(x + off, rel, label=f"ε_A = {eps:g}, {label}", **kw)
    for ax in (ax_abs, ax_rel):
        ax.set_xticks(x, variants, rotation=30, ha="right")
        ax.axhline(0.0, color="#333333", linewidth=0.6)
    ax_abs.set_ylabel("Δε_A (mean ± SEM over cells)")
    ax_rel.set_ylabel(f"change to {control} [%]")
    ax_abs.legend(fontsize="small", frameon=False)
    fig.tight_layout()
    return fig


# -- monolayer stresses (cellase.stress, cellase.tfm.msm) -------------------------------

__all__ += ["plot_cell_stress_map", "plot_junction_tension_map", "plot_stress_histograms"]


def _half_range(values: NDArray, vmax: float | None) -> float:
    vmax = (float(np.abs(values).max()) if values.size else 1.0) if vmax is None else vmax
    return vmax if vmax > 0 else 1.0


def _finish_map(ax: Axes, mappable, label: str, colorbar: bool) -> Axes:
    ax.autoscale_view()
    ax.set_aspect("equal")
    ax.set(xlabel="x [µm]", ylabel="y [µm]")
    if colorbar:
        ax.figure.colorbar(mappable, ax=ax, label=label, shrink=0.8)
    return ax


def plot_cell_stress_map(
    cells,
    ax: Axes | None = None,
    stress: ArrayLike | None = None,
    vmax: float | None = None,
    glyphs: bool = True,
    colorbar: bool = True,
) -> Axes:
    """Cells coloured by their mean stress ``tr σ / 2`` [nN/µm] with principal-axis glyphs.

    Parameters
    ----------
    cells : cellase.stress.CellStresses
        Outlines (``polygons``), ``centroid`` and ``stress`` [µm, nN/µm].
    stress : array_like, shape (n, 2, 2), optional
        Other stresses on the same cells [nN/µm] (e.g. inferred by
        :func:`cellase.tfm.msm.infer_stress`); default ``cells.stress``.
    vmax : float, optional
        Half-range of the diverging colour scale [nN/µm] (default max |mean|).
    glyphs : bool
        A bar along each principal axis through the centroid, length ∝ |σ_i|
        (solid: tension, dashed: compression).

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> from types import SimpleNamespace
    >>> sq = np.array([[0.0, 0], [1, 0], [1, 1], [0, 1]])
    >>> cells = SimpleNamespace(polygons=[sq], centroid=np.array([[0.5, 0.5]]),
    ...                         stress=np.array([[[2.0, 0.0], [0.0, 1.0]]]))
    >>> [c.get_gid() for c in plot_cell_stress_map(cells).collections]
    ['cellase:cells', 'cellase:principal']
    """
    from matplotlib.collections import PolyCollection

    from .build.geometry import polygon_area
    from .stress import principal_stresses

    ax = _new_ax(ax)
    s = np.asarray(cells.stress if stress is None else stress, dtype=float)
    polys = [np.asarray(p, dtype=float) for p in cells.polygons]
    if s.shape != (len(polys), 2, 2):
        raise ParameterError(f"stress has shape {s.shape}; expected ({len(polys)}, 2, 2)")
    mean = 0.5 * (s[:, 0, 0] + s[:, 1, 1])
    vmax = _half_range(mean, vmax)
    pc = PolyCollection(polys, cmap="RdBu_r", edgecolors="#333333", linewidths=0.5)
    pc.set_array(mean)
    pc.set_clim(-vmax, vmax)
    pc.set_gid("cellase:cells")
    ax.add_collection(pc)
    if glyphs and len(polys):
        values, angle = principal_stresses(s)
        size = np.sqrt(np.abs([polygon_area(p) for p in polys]))
        scale = 0.4 * size / max(float(np.abs(values).max()), 1e-300)
        c = np.asarray(cells.centroid, dtype=float)
        segs, styles = [], []
        for k in range(2):
            th = angle + k * np.pi / 2
            half = (scale * np.abs(values[:, k]))[:, None] * np.stack([np.cos(th), np.sin(th)], 1)
            segs.extend(np.stack([c - half, c + half], axis=1))
            styles.extend("solid" if v >= 0 else "dashed" for v in values[:, k])
        lc = LineCollection(segs, colors="#000000", linewidths=1.2, linestyles=styles)
        lc.set_gid("cellase:principal")
        ax.add_collection(lc)
    return _finish_map(ax, pc, "mean stress tr σ / 2 [nN/µm]", colorbar)


def plot_junction_tension_map(
    atoms: Atoms,
    junctions,
    ax: Axes | None = None,
    outlines: list[ArrayLike] | None = None,
    vmax: float | None = None,
    linewidth: float = 2.0,
    colorbar: bool = True,
) -> Axes:
    """The junction bonds of a monolayer coloured by tension [nN], over the cell outlines.

    Parameters
    ----------
    atoms, junctions : ase.Atoms, cellase.stress.JunctionTensions
        The relaxed monolayer (positions [µm]); junction ends ``i``, ``j``, ``tension`` [nN].
    outlines : list of (k, 2) arrays, optional
        Cell outlines drawn underneath [µm] (e.g. ``CellStresses.polygons``).
    vmax : float, optional
        Half-range of the diverging colour scale [nN] (default max |T|).

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> from types import SimpleNamespace
    >>> a = Atoms(positions=[[0, 0, 0], [1, 0, 0]])
    >>> jt = SimpleNamespace(i=np.array([0]), j=np.array([1]), tension=np.array([0.5]))
    >>> [c.get_gid() for c in plot_junction_tension_map(a, jt).collections]
    ['cellase:junctions']
    """
    ax = _new_ax(ax)
    t = np.asarray(junctions.tension, dtype=float)
    vmax = _half_range(t, vmax)
    if outlines is not None:
        rings = [np.vstack([q, q[:1]]) for q in (np.asarray(p, dtype=float) for p in outlines)]
        ol = LineCollection(rings, colors="#888888", linewidths=0.6)
        ol.set_gid("cellase:outlines")
        ax.add_collection(ol)
    xy = atoms.get_positions()[:, :2]
    segs = _segments(xy, np.asarray(junctions.i), np.asarray(junctions.j))
    lc = LineCollection(segs, cmap="RdBu_r", linewidths=linewidth)
    lc.set_array(t)
    lc.set_clim(-vmax, vmax)
    lc.set_gid("cellase:junctions")
    ax.add_collection(lc)
    return _finish_map(ax, lc, "junction tension [nN]", colorbar)


def plot_stress_histograms(cases: Mapping[str, object], bins: int = 30) -> Figure:
    """Histograms of the cells' mean stress [nN/µm] and of the junction tensions [nN].

    Parameters
    ----------
    cases : mapping
        ``label -> cellase.stress.NetworkStresses`` (one step outline per
        load case), or ``label -> (mean_stress, junction_tension)`` arrays.
        Returns a Figure with the two panels.

    Examples
    --------
    >>> import matplotlib
    >>> matplotlib.use("Agg")
    >>> fig = plot_stress_histograms({"0 %": ([1.0, 1.5, 2.0], [0.2, -0.1, 0.8])})
    >>> [a.get_xlabel() for a in fig.axes]
    ['mean cell stress tr σ / 2 [nN/µm]', 'junction tension [nN]']
    """
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.6))
    data = {}
    for label, v in cases.items():
        pair = (v.cells.mean_stress, v.junctions.tension) if hasattr(v, "cells") else v
        data[label] = tuple(np.asarray(a, dtype=float).ravel() for a in pair)
    for ax, k, xlabel, unit, ylabel in (
        (axes[0], 0, "mean cell stress tr σ / 2 [nN/µm]", "nN/µm", "cells"),
        (axes[1], 1, "junction tension [nN]", "nN", "junctions"),
    ):
        vals = np.concatenate([d[k] for d in data.values()] + [np.empty(0)])
        lo, hi = (float(vals.min()), float(vals.max())) if vals.size else (0.0, 1.0)
        lo, hi = (lo - 0.5, hi + 0.5) if hi <= lo else (lo, hi)
        edges = np.linspace(lo, hi, bins + 1)
        for c, (label, d) in enumerate(data.items()):
            mean = float(d[k].mean()) if d[k].size else float("nan")
            ax.stairs(
                np.histogram(d[k], bins=edges)[0],
                edges,
                color=SERIES_COLOURS[c % len(SERIES_COLOURS)],
                linewidth=1.4,
                label=f"{label}: mean {mean:.3g} {unit} (n = {d[k].size})",
            )
        ax.set(xlabel=xlabel, ylabel=ylabel)
        ax.legend(fontsize="small", frameon=False)
    fig.tight_layout()
    return fig
