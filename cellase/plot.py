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
    "plot_network",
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
