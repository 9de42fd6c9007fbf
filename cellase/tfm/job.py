r"""The main job: virtual TFM of random cells in both load cases (``cellase tfm``).

:func:`run` builds ``cells`` random networks from an input file (cell i with
seed ``seed + i``), couples each to the substrate at every area strain
(default 0 and 0.1), replays the TFM experiment (:func:`virtual_tfm`), prints
one table row per cell and load case and the means, and writes every
finished case to an HDF5 file at once. Rerunning with the same settings
skips the cases already in the file (an interrupted run resumes); other
settings start the file afresh.

HDF5 layout (``format = "cellase-tfm"``, ``format_version = 1``)
----------------------------------------------------------------
::

    /                       attrs: format, format_version, cellase_version,
                                   settings (JSON), input (parameter source)
    /cell_000/              attrs: cell, seed, n_fa, n_ventral_sf, n_perinuclear_sf,
                                   area_um2
        network/            the built cell (cellase.io.write_group layout)
        area_strain_0/      one group per load case (name: f"area_strain_{ε:g}")
            attrs           cell, seed, n_fa, n_sf, area_strain, converged, method,
                            iterations, timings (JSON),
                            traction (JSON: FTTC against the truth, if run)
            delta_eps_A           Δε_A from the images: mean over the marker sets
            delta_eps_A_sets      (k,) one per marker set
            delta_eps_A_spread    max − min over the sets
            delta_eps_A_direct    Δε_A of the projected exact field
            R_cell                FA force balance residual [nN]
            mean_fa_force         [nN]
            strain_energy         [nN·µm]; contractile_moment [nN·µm]
            fa_indices (n,)       FA node indices in the network
            fa_positions (n, 2)   FA reference positions X [µm]
            fa_forces (n, 2)      f_C, the force the cell applies to the substrate [nN]
            fa_displacements (n, 2)  u from √(1 + ε) X [µm]
            relaxed/              the coupled network (write_group layout)
            maps/                 attrs origin, shape, pixel_um;
                                  strain_direct, strain_images (float32), under,
                                  around (bool), outline, vicinity [µm],
                                  markers, markers_deformed (first set, float32)
            bins/                 {direct,images}_{under,around}_{edges,counts} (first
                                  marker set for images); attrs …_value: the rule's value

Scalars that a stage did not compute are NaN. Read a file back with
:func:`load`.

Examples
--------
One cell, the direct measure only, nothing written (about 10 s):

>>> from cellase.tfm import run
>>> table = run(cells=1, area_strains=(0.0,), out=None, images=False,
...             progress=False, verbose=False)                   # doctest: +SKIP
>>> round(table.rows[0]["delta_eps_A_direct"], 4)                 # doctest: +SKIP
0.0265
"""

from __future__ import annotations

import concurrent.futures as cf
import datetime
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..errors import FileFormatError, ParameterError
from .pipeline import DEFAULT_MARKER_SETS, TFMResult, virtual_tfm

__all__ = [
    "SUBSTRATES",
    "TFMTable",
    "case_record",
    "load",
    "format_mean_sem",
    "format_number",
    "make_substrate",
    "mean_sem",
    "run",
    "run_case",
    "write_record",
]

FORMAT = "cellase-tfm"
FORMAT_VERSION = 1

#: Substrate names of the CLI → constructor (default: "layer", chosen by benchmarks/substrates.py).
SUBSTRATES = {
    "layer": ("Layer", {}),
    "halfspace": ("HalfSpace", {}),
    "fe": ("FEBlock", {}),
    "fe-neo-hookean": ("FEBlock", {"material": "neo-hookean"}),
}
DEFAULT_SUBSTRATE = "layer"

#: Columns of the table: (key, header, format).
COLUMNS = (
    ("cell", "cell", "{:>4d}"),
    ("area_strain", "ε_A", "{:>5.2f}"),
    ("n_fa", "n_FA", "{:>4d}"),
    ("n_sf", "SFs", "{:>3d}"),
    ("R_cell", "R_cell [nN]", "{:>11.2e}"),
    ("mean_fa_force", "FA force [nN]", "{:>13.3f}"),
    ("delta_eps_A", "Δε_A images", "{:>11.4f}"),
    ("delta_eps_A_spread", "spread", "{:>7.4f}"),
    ("delta_eps_A_direct", "Δε_A direct", "{:>11.4f}"),
)


def format_number(x: float, spec: str) -> str:
    """``format(x, spec)``, or "–" for NaN/inf (a stage that did not run).

    Examples
    --------
    >>> format_number(0.01234, ".3f"), format_number(float("nan"), ".3f")
    ('0.012', '–')
    """
    return format(x, spec) if np.isfinite(x) else "–"


def format_mean_sem(row: dict, key: str, spec: str = ".4f") -> str:
    """``"mean ± sem"`` of ``row[key]`` and ``row[key + "_sem"]`` (see :func:`format_number`).

    Examples
    --------
    >>> format_mean_sem({"d": 0.02161, "d_sem": 0.00131}, "d")
    '0.0216 ± 0.0013'
    """
    return f"{format_number(row[key], spec)} ± {format_number(row[key + '_sem'], spec)}"


def mean_sem(values) -> tuple[float, float]:
    """Mean and standard error of the mean of the finite values (NaN where undefined).

    Examples
    --------
    >>> mean_sem([1.0, 2.0, 3.0, float("nan")])
    (2.0, 0.5773502691896258)
    """
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    mean = float(v.mean()) if v.size else math.nan
    sem = float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else math.nan
    return mean, sem


def make_substrate(name):
    """A substrate model from its CLI name (:data:`SUBSTRATES`) or a model instance."""
    from .. import substrate as sub

    if isinstance(name, sub.SubstrateModel):
        return name
    if name not in SUBSTRATES:
        raise ParameterError(f"substrate = {name!r}; expected one of {sorted(SUBSTRATES)}")
    cls, kwargs = SUBSTRATES[name]
    return getattr(sub, cls)(**kwargs)


@dataclass
class TFMTable:
    """The main job's results: one row (a dict) per cell and load case.

    ``str(table)`` is the printed table with the means per load case;
    :meth:`means` gives those means; ``table.rows`` the rows in order.
    """

    rows: list[dict[str, Any]] = field(default_factory=list)
    settings: dict[str, Any] = field(default_factory=dict)
    path: str | None = None

    def __len__(self) -> int:
        return len(self.rows)

    def column(self, key: str, area_strain: float | None = None) -> np.ndarray:
        """The values of one column (optionally of one load case only)."""
        return np.array(
            [r[key] for r in self.rows if area_strain is None or r["area_strain"] == area_strain],
            dtype=float,
        )

    @property
    def area_strains(self) -> list[float]:
        """The load cases, in order of appearance."""
        return list(dict.fromkeys(r["area_strain"] for r in self.rows))

    def means(self) -> dict[float, dict[str, float]]:
        """Per load case: mean and standard error of Δε_A (images, direct) and the rest."""
        out = {}
        keys = ("R_cell", "mean_fa_force", "delta_eps_A", "delta_eps_A_direct", "n_fa", "n_sf")
        for eps in self.area_strains:
            m = {}
            for key in keys:
                m[key], m[key + "_sem"] = mean_sem(self.column(key, eps))
            out[eps] = m
        return out

    @staticmethod
    def header() -> str:
        """The table's header line."""
        widths = [len(fmt.format(0 if "d" in fmt else 0.0)) for _, _, fmt in COLUMNS]
        return "  ".join(f"{h:>{w}}" for (_, h, _), w in zip(COLUMNS, widths, strict=True))

    @staticmethod
    def format_row(row: dict) -> str:
        """One formatted table line."""
        cells = []
        for key, _, fmt in COLUMNS:
            v = row[key]
            if "d" in fmt:
                cells.append(fmt.format(int(v)))
            else:
                width = len(fmt.format(0.0))
                cells.append(fmt.format(v) if np.isfinite(v) else f"{'–':>{width}}")
        return "  ".join(cells) + ("" if row.get("converged", True) else "  [NOT CONVERGED]")

    def __str__(self) -> str:
        lines = [self.header()]
        lines += [self.format_row(r) for r in self.rows]

        num = format_number
        for eps, m in self.means().items():
            lines.append(
                f"mean ε_A = {eps:g}: R_cell {num(m['R_cell'], '.2e')} nN, FA force "
                f"{num(m['mean_fa_force'], '.3f')} nN, Δε_A images "
                f"{format_mean_sem(m, 'delta_eps_A')}, direct "
                f"{format_mean_sem(m, 'delta_eps_A_direct')} (± SEM, n = "
                f"{len(self.column('cell', eps))})"
            )
        return "\n".join(lines)

    def __repr__(self) -> str:
        return f"TFMTable({len(self.rows)} rows, load cases {self.area_strains})"


#: Scalar datasets of a case group (one per table column that is a number).
_SCALARS = (
    "R_cell",
    "mean_fa_force",
    "strain_energy",
    "contractile_moment",
    "delta_eps_A",
    "delta_eps_A_spread",
    "delta_eps_A_direct",
)


def _case_name(eps: float) -> str:
    return f"area_strain_{eps:g}"


def run_case(
    cell,
    area_strain: float,
    substrate,
    *,
    seed,
    method: str = "monolithic",
    tfm_options: dict | None = None,
):
    """Couple one cell at one area strain and replay TFM on it.

    Returns ``(coupled, tfm, row)``: the :class:`~cellase.CoupledResult`,
    the :class:`~cellase.tfm.TFMResult` and the table row (a dict).
    """
    from ..coupling import couple

    t0 = time.perf_counter()
    coupled = couple(cell, substrate, area_strain=area_strain, method=method)
    t_couple = time.perf_counter() - t0
    tfm = virtual_tfm(coupled, seed=seed, **(tfm_options or {}))
    tfm.timings = {"couple": t_couple, **tfm.timings}
    row = {
        "area_strain": float(area_strain),
        "n_fa": len(coupled.fa_indices),
        "R_cell": float(coupled.R_cell),
        "converged": bool(coupled.converged),
        "mean_fa_force": float(coupled.mean_fa_force),
        "strain_energy": float(coupled.strain_energy),
        "contractile_moment": float(coupled.contractile_moment),
        "delta_eps_A": tfm.delta_eps_A,
        "delta_eps_A_spread": tfm.delta_eps_A_spread,
        "delta_eps_A_direct": tfm.delta_eps_A_direct,
        "wall_time": float(sum(tfm.timings.values())),
    }
    return coupled, tfm, row


def case_record(coupled, tfm: TFMResult, row: dict) -> dict:
    """Everything the HDF5 layout stores of one finished case, as plain arrays and values.

    A picklable stand-in for the (large) result objects: worker processes of
    a study return it, and :func:`write_record` writes it.
    """
    compressed = {}
    data = {key: float(row[key]) for key in _SCALARS}
    data["delta_eps_A_sets"] = tfm.delta_eps_A_sets
    data["fa_indices"] = np.asarray(coupled.fa_indices)
    data["fa_positions"] = np.asarray(coupled.substrate.positions)
    data["fa_forces"] = np.asarray(coupled.fa_forces_cell)
    data["fa_displacements"] = np.asarray(coupled.fa_displacements)
    for name in ("strain_direct", "strain_images"):
        arr = getattr(tfm, name)
        if arr is not None:
            compressed[f"maps/{name}"] = arr.astype(np.float32)
    compressed["maps/under"] = tfm.regions.under
    compressed["maps/around"] = tfm.regions.around
    data["maps/outline"] = tfm.regions.outline
    data["maps/vicinity"] = tfm.regions.vicinity
    if tfm.markers is not None:
        compressed["maps/markers"] = tfm.markers.astype(np.float32)
        compressed["maps/markers_deformed"] = tfm.markers_deformed.astype(np.float32)
    bin_values = {}
    for source, m in (
        ("direct", tfm.direct),
        ("images", tfm.measures[0] if tfm.measures else None),
    ):
        if m is None:
            continue
        for region in ("under", "around"):
            b = getattr(m, region)
            data[f"bins/{source}_{region}_edges"] = b.edges
            data[f"bins/{source}_{region}_counts"] = b.counts
            bin_values[f"{source}_{region}_value"] = b.value
    attrs = {
        "cell": int(row["cell"]),
        "seed": int(row["seed"]),
        "n_fa": int(row["n_fa"]),
        "n_sf": int(row["n_sf"]),
        "area_strain": row["area_strain"],
        "converged": row["converged"],
        "method": coupled.method,
        "iterations": int(coupled.iterations),
        "timings": json.dumps(tfm.timings),
    }
    if tfm.traction is not None:
        attrs["traction"] = json.dumps(tfm.traction, default=float)
    return {
        "row": dict(row),
        "attrs": attrs,
        "data": data,
        "compressed": compressed,
        "group_attrs": {
            "maps": {
                "origin": np.asarray(tfm.fov.origin),
                "shape": np.asarray(tfm.fov.shape),
                "pixel_um": tfm.fov.pixel_um,
            },
            "bins": bin_values,
        },
        "networks": {"relaxed": coupled.atoms},
    }


def write_record(g: h5py.Group, record: dict) -> None:
    """Write a :func:`case_record` into an empty group; mark it complete last."""
    from .. import io

    for key, value in record["attrs"].items():
        g.attrs[key] = value
    for key, value in record["data"].items():
        g.create_dataset(key, data=value)
    opts = dict(compression="gzip", compression_opts=4, shuffle=True)
    for key, value in record["compressed"].items():
        g.create_dataset(key, data=value, **opts)
    for name, attrs in record["group_attrs"].items():
        grp = g.require_group(name)
        for key, value in attrs.items():
            grp.attrs[key] = value
    for name, atoms in record["networks"].items():
        io.write_group(g.create_group(name), atoms)
    g.attrs["complete"] = True  # set last: a case without it is redone


def _row_from_attrs(g: h5py.Group) -> dict:
    """The table row of a finished case group (:func:`write_record`)."""
    row = {
        "cell": int(g.attrs["cell"]),
        "seed": int(g.attrs["seed"]),
        "n_fa": int(g.attrs["n_fa"]),
        "n_sf": int(g.attrs["n_sf"]),
        "area_strain": float(g.attrs["area_strain"]),
        "converged": bool(g.attrs["converged"]),
    }
    for key in _SCALARS:
        row[key] = float(g[key][()])
    row["wall_time"] = float(sum(json.loads(g.attrs["timings"]).values()))
    return row


def _settings_key(settings: dict) -> str:
    """What must match for finished cases in a file to be reused (all but the cell count)."""
    return json.dumps({k: v for k, v in settings.items() if k != "cells"}, sort_keys=True)


def _open_store(path: Path, settings: dict) -> set[tuple[int, float]]:
    """Prepare the HDF5 file; return the (cell, ε) cases already finished in it."""
    from .. import __version__

    done: set[tuple[int, float]] = set()
    if path.exists():
        try:
            with h5py.File(path, "r") as f:
                same = f.attrs.get("format") == FORMAT and f.attrs.get(
                    "settings_key"
                ) == _settings_key(settings)
                if same:
                    for name, cg in f.items():
                        if not name.startswith("cell_"):
                            continue
                        for case in cg.values():
                            if isinstance(case, h5py.Group) and case.attrs.get("complete", False):
                                done.add((int(cg.attrs["cell"]), float(case.attrs["area_strain"])))
        except OSError:
            same = False
        if not same:
            path.unlink()
    if not path.exists():
        with h5py.File(path, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["cellase_version"] = __version__
            f.attrs["created"] = datetime.datetime.now(datetime.UTC).isoformat()
            f.attrs["settings"] = json.dumps(settings, sort_keys=True)
            f.attrs["settings_key"] = _settings_key(settings)
    return done


def _store_record(path: Path, rec: dict) -> None:
    """Write one finished case (a :func:`case_record` with the built cell) into the file."""
    from .. import io

    attrs = rec["attrs"]
    with h5py.File(path, "a") as f:
        name = f"cell_{attrs['cell']:03d}"
        if name not in f:
            cg = f.create_group(name)
            for key in ("cell", "seed", "n_fa", "n_sf"):
                cg.attrs[key] = attrs[key]
            cg.attrs["area_um2"] = rec["area_um2"]
            io.write_group(cg.create_group("network"), rec["built"])
        cg = f[name]
        case = _case_name(attrs["area_strain"])
        if case in cg:  # an unfinished write of an interrupted run
            del cg[case]
        write_record(cg.create_group(case), rec)


def load(path) -> TFMTable:
    """Read the table of a main-job HDF5 file (:func:`run`'s ``out``).

    Raises
    ------
    FileFormatError
        The file is not a ``cellase tfm`` results file.
    """
    p = Path(os.fspath(path))
    with h5py.File(p, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise FileFormatError(
                f"{p} is not a cellase tfm results file (format attribute "
                f"{f.attrs.get('format')!r}, expected {FORMAT!r})"
            )
        if int(f.attrs["format_version"]) > FORMAT_VERSION:
            raise FileFormatError(
                f"{p} has format_version {int(f.attrs['format_version'])}, newer than this "
                f"cellase reads ({FORMAT_VERSION})"
            )
        settings = json.loads(f.attrs["settings"])
        rows = []
        for name in sorted(k for k in f if k.startswith("cell_")):
            cg = f[name]
            cases = [g for g in cg.values() if isinstance(g, h5py.Group) and "R_cell" in g]
            for g in sorted(cases, key=lambda g: float(g.attrs["area_strain"])):
                if g.attrs.get("complete", False):
                    rows.append(_row_from_attrs(g))
    return TFMTable(rows=rows, settings=settings, path=str(p))


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, unit="case", desc="cellase tfm", file=sys.stderr, leave=False)


def run(
    input=None,
    *,
    cells: int = 5,
    seed: int = 0,
    substrate="layer",
    area_strains: Sequence[float] = (0.0, 0.1),
    out: str | os.PathLike | None = "results.h5",
    images: bool = True,
    direct: bool = True,
    traction: bool = True,
    marker_sets: int = DEFAULT_MARKER_SETS,
    method: str = "monolithic",
    overrides: dict | None = None,
    tfm_options: dict | None = None,
    figures: bool | str | os.PathLike = True,
    workers: int | None = None,
    progress: bool = True,
    verbose: bool = True,
) -> TFMTable:
    """Run the main job: ``cells`` random cells × load cases, coupled, through virtual TFM.

    Parameters
    ----------
    input : path, mapping or None
        Cell input file (default: the shipped ``inputs/huvec.toml``).
    cells : int
        Number of random cells; cell i is built with seed ``seed + i``.
    seed : int
        Base seed of the networks and of the marker sets.
    substrate : str or SubstrateModel
        ``"layer"`` (default, chosen by the substrate benchmark), ``"halfspace"``,
        ``"fe"`` or ``"fe-neo-hookean"``, or a model instance.
    area_strains : sequence of float
        Load cases (default 0 and 0.1).
    out : path or None
        HDF5 results file (layout in the module docstring); ``None`` keeps
        nothing on disk. Finished cases in an existing file with the same
        settings are reused.
    images, direct, traction : bool
        Stages of :func:`~cellase.tfm.virtual_tfm` (``images=False`` skips
        markers, images, registration and traction recovery).
    marker_sets : int
        Independent marker sets per case (3).
    method : {"monolithic", "lm"}
        Coupling scheme (:func:`cellase.couple`).
    overrides : dict, optional
        Parameter overrides of the input (as ``--set``).
    tfm_options : dict, optional
        Further keyword arguments of :func:`~cellase.tfm.virtual_tfm`.
    figures : bool or path
        Write the figures (next to ``out``, in ``<out stem>_figures/``, or in
        the folder given); needs ``out``.
    workers : int, optional
        Worker processes for the cases (default: the CPUs this process may
        use; 1 runs everything in this process). Results do not depend on it.
    progress, verbose : bool
        Progress bar (stderr) and printed table (stdout).

    Returns
    -------
    TFMTable
    """
    from ..materials import load_params
    from ..study import RunSpec, Variant, _executor, execute

    if isinstance(cells, bool) or not isinstance(cells, int | np.integer) or cells < 1:
        raise ParameterError(f"cells = {cells!r}; expected an integer >= 1")
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise ParameterError(f"seed = {seed!r}; expected an integer >= 0")
    eps_list = [float(e) for e in np.atleast_1d(np.asarray(area_strains, dtype=float))]
    if not eps_list or any(not math.isfinite(e) or e <= -1.0 for e in eps_list):
        raise ParameterError(f"area_strains = {area_strains!r}; expected values > -1")
    if len(set(eps_list)) != len(eps_list):
        raise ParameterError(f"area_strains = {area_strains!r} repeats a load case")
    if method not in ("monolithic", "lm"):
        raise ParameterError(f"method = {method!r}; expected 'monolithic' or 'lm'")
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int | np.integer) or workers < 1
    ):
        raise ParameterError(f"workers = {workers!r}; expected an integer >= 1")
    model = make_substrate(substrate)
    params = load_params(input, overrides=overrides)
    input_path = None if input is None else input
    options = dict(images=images, direct=direct, traction=traction, marker_sets=marker_sets)
    options.update(tfm_options or {})
    settings = {
        "input": params.source,
        "overrides": {k: v for k, v in (overrides or {}).items()},
        "cells": int(cells),
        "seed": int(seed),
        "substrate": repr(model),
        "area_strains": eps_list,
        "method": method,
        "tfm": {k: v for k, v in options.items()},
    }
    path = None if out is None else Path(os.fspath(out))
    done = _open_store(path, settings) if path is not None else set()
    table = TFMTable(settings=settings, path=None if path is None else str(path))
    say = print if verbose else (lambda *a, **k: None)
    say(f"cellase tfm: {params.source}, {cells} cell(s), seed {seed}, substrate {model!r}")
    variant = Variant("main", dict(overrides or {}))
    specs = [
        RunSpec(variant, i, seed + i, eps, seed, input_path, model, method, options)
        for i in range(cells)
        for eps in eps_list
    ]
    todo = [sp for sp in specs if (sp.cell, sp.area_strain) not in done]
    rows = {} if path is None else {(r["cell"], r["area_strain"]): r for r in load(path).rows}
    bar = _progress(len(specs), progress)
    write = bar.write if bar is not None else say
    if verbose:
        write(TFMTable.header())
    for key in sorted(k for k in rows if k in done):
        if verbose:
            write(TFMTable.format_row(rows[key]))
        if bar is not None:
            bar.update(1)

    def finished(rec: dict) -> None:
        row = {k: v for k, v in rec["row"].items() if k != "variant"}
        if path is not None:
            _store_record(path, rec)
        rows[(row["cell"], row["area_strain"])] = row
        if verbose:
            write(TFMTable.format_row(row))
        if bar is not None:
            bar.update(1)

    executor, owned = (None, None) if len(todo) < 2 else _executor(workers, None)
    try:
        if executor is None:
            for sp in todo:
                finished(execute(sp))
        else:
            futures = [executor.submit(execute, sp) for sp in todo]
            try:
                for fut in cf.as_completed(futures):
                    finished(fut.result())
            except BaseException:
                for fut in futures:
                    fut.cancel()
                raise
    finally:
        if bar is not None:
            bar.close()
        if owned is not None:
            owned.shutdown(wait=True, cancel_futures=True)
    table.rows = [rows[(sp.cell, sp.area_strain)] for sp in specs]
    if verbose:
        for line in str(table).splitlines()[1 + len(table.rows) :]:
            say(line)
    if figures and path is not None:
        from .figures import write_figures

        folder = (
            Path(os.fspath(figures))
            if not isinstance(figures, bool)
            else path.with_name(path.stem + "_figures")
        )
        written = write_figures(path, folder)
        say(f"written: {path} and {len(written)} figures in {folder}/")
    elif path is not None:
        say(f"written: {path}")
    return table
