"""A finished case: its table row (:class:`TableRow`) and its record (:class:`CaseRecord`).

A case is one cell in one load case (of one variant of a study). Workers
return a :class:`CaseRecord` — plain arrays and values, picklable — and the
calling process writes it into the results store
(:mod:`cellase.experiment.store`); the tables
(:mod:`cellase.experiment.tables`) are made of :class:`TableRow`.

Examples
--------
>>> row = TableRow(cell=0, seed=0, n_fa=250, n_sf=50, area_strain=0.1, converged=True,
...                R_cell=1e-8, mean_fa_force=2.0, strain_energy=1.0, contractile_moment=50.0,
...                delta_eps_A=0.033, delta_eps_A_spread=0.001, delta_eps_A_direct=0.034,
...                wall_time=20.0)
>>> row["delta_eps_A"], row.variant
(0.033, 'main')
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np
from ase import Atoms
from numpy.typing import NDArray

__all__ = ["LATER_SCALARS", "SCALARS", "CaseRecord", "TableRow", "case_name", "case_record"]

#: Scalar datasets of a case group (the table's numeric measures).
SCALARS = (
    "R_cell",
    "mean_fa_force",
    "strain_energy",
    "contractile_moment",
    "delta_eps_A",
    "delta_eps_A_spread",
    "delta_eps_A_direct",
    "delta_eps_A_exact",
    "delta_eps_A_robust",
    "delta_eps_A_robust_direct",
)
#: Scalars added after ``format_version = 2`` was first written: read as NaN where absent.
LATER_SCALARS = ("delta_eps_A_exact", "delta_eps_A_robust", "delta_eps_A_robust_direct")


def case_name(area_strain: float) -> str:
    """The name of a load case (its HDF5 group), ``area_strain_<ε:g>``.

    Examples
    --------
    >>> case_name(0.1), case_name(0.0)
    ('area_strain_0.1', 'area_strain_0')
    """
    return f"area_strain_{area_strain:g}"


@dataclass(frozen=True)
class TableRow:
    """One finished case as a line of a table.

    Fields are read as attributes or, like a mapping, as ``row["R_cell"]``.
    Units: forces [nN], energies and moments [nN·µm], ``wall_time`` [s].
    Measures a stage did not compute are NaN. ``delta_eps_A_exact``: the
    reference protocol's comparison, the direct Δε_A of the exact
    equilibrium (:func:`cellase.experiment.case.run_case`).
    ``delta_eps_A_robust`` / ``_robust_direct``: the robust contraction
    measure (:attr:`cellase.tfm.TFMResult.delta_eps_A_robust`) from the images
    and from the direct projection.
    """

    cell: int
    seed: int
    n_fa: int
    n_sf: int
    area_strain: float
    converged: bool
    R_cell: float
    mean_fa_force: float
    strain_energy: float
    contractile_moment: float
    delta_eps_A: float
    delta_eps_A_spread: float
    delta_eps_A_direct: float
    wall_time: float
    variant: str = "main"
    delta_eps_A_exact: float = math.nan
    delta_eps_A_robust: float = math.nan
    delta_eps_A_robust_direct: float = math.nan

    def __getitem__(self, key: str) -> Any:
        if key not in self.keys():
            raise KeyError(key)
        return getattr(self, key)

    def keys(self) -> list[str]:
        """The field names, in order."""
        return [f.name for f in fields(self)]

    def __iter__(self) -> Iterator[str]:
        return iter(self.keys())

    def as_dict(self) -> dict[str, Any]:
        """The row as a plain dict."""
        return asdict(self)


@dataclass
class CaseRecord:
    """Everything the results store keeps of one finished case.

    Attributes
    ----------
    row : TableRow
        The case's line of the table.
    method : str
        Coupling scheme.
    iterations : int
        Coupling iterations.
    timings : dict
        Wall time per stage [s].
    traction : dict or None
        FTTC against the true FA forces (:meth:`cellase.tfm.fttc.TractionComparison.as_dict`).
    arrays, compressed : dict of arrays
        Datasets of the case group by relative path (``compressed``: gzip).
    group_attrs : dict of dicts
        Attributes of the case's subgroups (``maps``, ``bins``).
    relaxed : ase.Atoms
        The coupled network.
    built : ase.Atoms
        The network as built (before activation), stored once per cell.
    area_um2 : float
        Area of the cell's footprint [µm²].
    pid : int
        Process that computed it.
    """

    row: TableRow
    method: str
    iterations: int
    timings: dict[str, float]
    traction: dict[str, float] | None
    arrays: dict[str, NDArray] = field(repr=False)
    compressed: dict[str, NDArray] = field(repr=False)
    group_attrs: dict[str, dict[str, Any]] = field(repr=False)
    relaxed: Atoms = field(repr=False)
    built: Atoms = field(repr=False)
    area_um2: float = float("nan")
    pid: int = 0

    def attrs(self) -> dict[str, Any]:
        """The case group's attributes (the store adds ``finished`` and ``complete``)."""
        r = self.row
        out = {
            "cell": int(r.cell),
            "seed": int(r.seed),
            "n_fa": int(r.n_fa),
            "n_sf": int(r.n_sf),
            "area_strain": r.area_strain,
            "converged": r.converged,
            "method": self.method,
            "iterations": int(self.iterations),
            "timings": json.dumps(self.timings),
            "variant": r.variant,
            "pid": int(self.pid),
        }
        if self.traction is not None:
            out["traction"] = json.dumps(self.traction, default=float)
        return out


def case_record(coupled, tfm, row: TableRow, built: Atoms, pid: int = 0) -> CaseRecord:
    """The record of a finished case from the coupling and TFM results.

    Parameters
    ----------
    coupled : cellase.CoupledResult
    tfm : cellase.tfm.TFMResult
    row : TableRow
    built : ase.Atoms
        The network before activation.
    pid : int
        The computing process.
    """
    data: dict[str, Any] = {key: float(row[key]) for key in SCALARS}
    compressed = {}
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
    return CaseRecord(
        row=row,
        method=coupled.method,
        iterations=int(coupled.iterations),
        timings=dict(tfm.timings),
        traction=None if tfm.traction is None else tfm.traction.as_dict(),
        arrays=data,
        compressed=compressed,
        group_attrs={
            "maps": {
                "origin": np.asarray(tfm.fov.origin),
                "shape": np.asarray(tfm.fov.shape),
                "pixel_um": tfm.fov.pixel_um,
            },
            "bins": bin_values,
        },
        relaxed=coupled.atoms,
        built=built,
        area_um2=float(tfm.regions.area_under_um2),
        pid=pid,
    )
