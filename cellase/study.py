r"""Parameter studies at scale (SPEC §8): variants × cells × load cases, each a full TFM run.

A **study** (a TOML file like ``inputs/study.toml``, or a mapping) names a
cell input, the number of cells, the load cases, the substrate, the TFM
settings and the **variants** — parameter sets that differ from the input.
Every run is one variant × one cell × one load case through the main job's
pipeline (:func:`cellase.tfm.job.run_case`: build, couple, virtual TFM).

Study file
----------
.. code-block:: toml

    input = "huvec.toml"        # relative to the study file (default: shipped HUVEC)
    cells = 5                   # cell i is built with seed `seed + i` in every variant
    seed = 0
    area_strains = [0.0, 0.1]
    substrate = "layer"         # as `cellase tfm --substrate`
    method = "monolithic"
    control = "control"         # the variant the relative changes refer to

    [tfm]                       # keyword arguments of cellase.tfm.virtual_tfm
    marker_sets = 3

    [variants.control]          # explicit variants: parameter overrides (dotted keys)
    [variants.rep1]
    "fibres.cortex.K_t" = 37.8
    [variants.rep5]
    cov = { cortex = 0.30 }     # per-bond K_t, K_c ~ N(mean, CoV · mean), negatives → 0

    [one_at_a_time]             # generated variants: each value of each key alone
    "fibres.cortex.a" = [0.935, 0.92]
    [grid]                      # generated variants: every combination
    "fibres.ventral_sf.K_t" = [20.2, 26.3]
    "fibres.ventral_sf.a" = [0.75, 0.81]

Rules
    * **K_c follows K_t** (SPEC: K_c = 0.1 K_t always): a variant that sets a
      class's ``K_t`` but not its ``K_c`` scales ``K_c`` by the same factor.
    * **Per-bond variability** (``cov``): for each bond of the class one
      standard normal z, ``K_t = K̄_t (1 + CoV z)`` and ``K_c = K̄_c (1 + CoV z)``
      (so K_c = 0.1 K_t bond by bond), negatives set to 0. The draw depends on
      the study seed, the cell and the variant name, not on the load case.
    * **Common random numbers**: every variant uses the same networks (cell i:
      seed ``seed + i``) and the same marker sets (as ``cellase tfm``), so
      differences between variants are not masked by sampling noise; the
      control's runs equal ``cellase tfm``'s for the same seed.

Execution and storage
---------------------
Runs go to any :class:`concurrent.futures.Executor` — a process pool sized
to the machine by default, or a Dask ``distributed`` cluster
(``scheduler="tcp://…"``, or a ``Client``) — and each finished run is written
to the study's HDF5 file at once by the calling process. Rerunning the same
study skips the runs already in the file: an interrupted study resumes with
nothing lost and nothing done twice. A file written by a different study is
refused (:class:`~cellase.errors.ParameterError`), never overwritten.

HDF5 layout (``format = "cellase-study"``, ``format_version = 1``)::

    /                              attrs: format, format_version, cellase_version,
                                          study (the study as JSON), settings_key
    /runs/<variant>/cell_NNN/area_strain_<ε>/   the cellase tfm case layout
                                          (cellase.tfm.job), plus attrs variant,
                                          cell, seed, n_fa, n_sf, timings (JSON)

:func:`load` reads the summary back (:class:`StudySummary`); :func:`run`
also writes ``<stem>_summary.md``, ``<stem>_summary.csv`` and
``<stem>_sensitivity.png`` next to the file.

Examples
--------
>>> from cellase.study import Study
>>> s = Study.from_mapping({"cells": 2, "area_strains": [0.0],
...                         "variants": {"control": {}, "stiff": {"fibres.cortex.K_t": 37.8}}})
>>> [r.key for r in s.runs()]                       # doctest: +NORMALIZE_WHITESPACE
['control/cell_000/area_strain_0', 'control/cell_001/area_strain_0',
 'stiff/cell_000/area_strain_0', 'stiff/cell_001/area_strain_0']
>>> s.variants[1].overrides["fibres.cortex.K_c"]     # K_c follows K_t
3.78
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import datetime
import itertools
import json
import math
import os
import sys
import time
import tomllib
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .errors import FileFormatError, ParameterError

__all__ = ["RunSpec", "Study", "StudySummary", "Variant", "apply_cov", "load", "run"]

FORMAT = "cellase-study"
FORMAT_VERSION = 1

_TOP_KEYS = {
    "input",
    "cells",
    "seed",
    "area_strains",
    "substrate",
    "method",
    "control",
    "tfm",
    "variants",
    "one_at_a_time",
    "grid",
}


@dataclass(frozen=True)
class Variant:
    """One parameter set of a study: overrides of the input and per-class CoV."""

    name: str
    overrides: dict[str, Any] = field(default_factory=dict)
    cov: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """JSON-able form."""
        return {"name": self.name, "overrides": dict(self.overrides), "cov": dict(self.cov)}


@dataclass(frozen=True)
class RunSpec:
    """One run: a variant, a cell, a load case (picklable; what a worker receives)."""

    variant: Variant
    cell: int
    cell_seed: int
    area_strain: float
    study_seed: int
    input: Any
    substrate: Any
    method: str
    tfm: dict

    @property
    def key(self) -> str:
        """HDF5 path of the run below ``/runs``."""
        return f"{self.variant.name}/cell_{self.cell:03d}/area_strain_{self.area_strain:g}"


def _kc_follows_kt(overrides: dict[str, Any], base) -> dict[str, Any]:
    out = dict(overrides)
    for key, value in overrides.items():
        parts = key.split(".")
        if len(parts) == 3 and parts[0] == "fibres" and parts[2] == "K_t":
            kc = f"fibres.{parts[1]}.K_c"
            if kc not in overrides:
                k_t0, k_c0 = base[key], base[kc]
                out[kc] = float(f"{float(value) * (k_c0 / k_t0):.12g}") if k_t0 else k_c0
    return out


def _check_cov(name: str, cov) -> dict[str, float]:
    from .materials import FIBRE_CLASSES

    if not isinstance(cov, Mapping):
        raise ParameterError(f"variant {name!r}: cov = {cov!r}; expected {{class = CoV, ...}}")
    out = {}
    for cls, v in cov.items():
        if cls not in FIBRE_CLASSES:
            raise ParameterError(
                f"variant {name!r}: cov names {cls!r}; valid fibre classes: {list(FIBRE_CLASSES)}"
            )
        if isinstance(v, bool) or not isinstance(v, int | float) or not (0 <= v < 10):
            raise ParameterError(f"variant {name!r}: cov[{cls!r}] = {v!r}; expected 0 <= CoV < 10")
        out[cls] = float(v)
    return out


def _value_list(section: str, key: str, values) -> list:
    if not isinstance(values, list) or not values:
        raise ParameterError(f"[{section}] {key!r} = {values!r}; expected a non-empty list")
    return values


@dataclass
class Study:
    """A parameter study: what to run (see the module docstring for the file format)."""

    variants: list[Variant]
    input: str | None = None
    cells: int = 5
    seed: int = 0
    area_strains: tuple[float, ...] = (0.0, 0.1)
    substrate: str = "layer"
    method: str = "monolithic"
    control: str = "control"
    tfm: dict = field(default_factory=dict)
    source: str = "<dict>"

    @classmethod
    def from_file(cls, path: str | os.PathLike) -> Study:
        """Read a study TOML file; ``input`` is resolved relative to it."""
        p = Path(os.fspath(path))
        try:
            with open(p, "rb") as fh:
                data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ParameterError(f"{p}: not valid TOML: {exc}") from None
        if isinstance(data.get("input"), str):
            data["input"] = str((p.parent / data["input"]).resolve())
        return cls.from_mapping(data, source=str(p))

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "<dict>") -> Study:
        """Validate a study given as a mapping (the TOML file's content)."""
        from .materials import load_params
        from .tfm.job import SUBSTRATES

        unknown = set(data) - _TOP_KEYS
        if unknown:
            raise ParameterError(
                f"unknown study key(s) {sorted(unknown)}; valid: {sorted(_TOP_KEYS)}"
            )
        cells = data.get("cells", 5)
        if isinstance(cells, bool) or not isinstance(cells, int) or cells < 1:
            raise ParameterError(f"cells = {cells!r}; expected an integer >= 1")
        seed = data.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ParameterError(f"seed = {seed!r}; expected an integer >= 0")
        eps = data.get("area_strains", [0.0, 0.1])
        if not isinstance(eps, list | tuple) or not eps:
            raise ParameterError(f"area_strains = {eps!r}; expected a non-empty list")
        eps = tuple(float(e) for e in eps)
        if any(not math.isfinite(e) or e <= -1 for e in eps) or len(set(eps)) != len(eps):
            raise ParameterError(f"area_strains = {list(eps)}; expected distinct values > -1")
        substrate = data.get("substrate", "layer")
        if substrate not in SUBSTRATES:
            raise ParameterError(
                f"substrate = {substrate!r}; expected one of {sorted(SUBSTRATES)}"
            )
        method = data.get("method", "monolithic")
        if method not in ("monolithic", "lm"):
            raise ParameterError(f"method = {method!r}; expected 'monolithic' or 'lm'")
        tfm = data.get("tfm", {})
        if not isinstance(tfm, Mapping):
            raise ParameterError(f"[tfm] must be a table of virtual_tfm options, got {tfm!r}")
        input_ = data.get("input")
        base = load_params(input_)

        raw: list[tuple[str, dict, dict]] = []
        for name, body in (data.get("variants") or {}).items():
            if not isinstance(body, Mapping):
                raise ParameterError(f"variant {name!r} must be a table, got {body!r}")
            body = dict(body)
            cov = _check_cov(name, body.pop("cov", {}))
            raw.append((name, body, cov))
        for key, values in (data.get("one_at_a_time") or {}).items():
            for v in _value_list("one_at_a_time", key, values):
                raw.append((f"{key}={v}", {key: v}, {}))
        grid = data.get("grid") or {}
        if grid:
            keys = list(grid)
            lists = [_value_list("grid", k, grid[k]) for k in keys]
            for combo in itertools.product(*lists):
                name = ",".join(f"{k}={v}" for k, v in zip(keys, combo, strict=True))
                raw.append((name, dict(zip(keys, combo, strict=True)), {}))
        control = data.get("control", "control")
        if control not in [r[0] for r in raw]:
            raw.insert(0, (control, {}, {}))  # the unchanged input
        names = [r[0] for r in raw]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ParameterError(f"variant name(s) {dup} appear twice")
        variants = []
        for name, overrides, cov in raw:
            if "/" in name:
                raise ParameterError(f"variant name {name!r} may not contain '/'")
            full = _kc_follows_kt(overrides, base)
            load_params(input_, overrides=full)  # validates every key and value now
            variants.append(Variant(name, full, cov))
        return cls(
            variants=variants,
            input=input_,
            cells=cells,
            seed=seed,
            area_strains=eps,
            substrate=substrate,
            method=method,
            control=control,
            tfm=dict(tfm),
            source=source,
        )

    def runs(self) -> list[RunSpec]:
        """Every run of the design, variant-major, then cell, then load case."""
        return [
            RunSpec(
                v,
                i,
                self.seed + i,
                eps,
                self.seed,
                self.input,
                self.substrate,
                self.method,
                dict(self.tfm),
            )
            for v in self.variants
            for i in range(self.cells)
            for eps in self.area_strains
        ]

    def to_dict(self) -> dict:
        """JSON-able form (stored in the HDF5 file)."""
        return {
            "input": self.input,
            "cells": self.cells,
            "seed": self.seed,
            "area_strains": list(self.area_strains),
            "substrate": self.substrate,
            "method": self.method,
            "control": self.control,
            "tfm": self.tfm,
            "variants": [v.to_dict() for v in self.variants],
        }

    def settings_key(self) -> str:
        """What a file's finished runs must match to be reused (all but the cell count)."""
        from .materials import load_params

        d = self.to_dict()
        d.pop("cells")
        d["input"] = dict(load_params(self.input))  # the parameters, wherever the file lies
        return json.dumps(d, sort_keys=True, default=str)


def apply_cov(atoms, cov: Mapping[str, float], seed) -> None:
    """Draw each bond's K_t, K_c of the given classes with a coefficient of variation.

    ``K = K̄ (1 + CoV z)`` with one standard normal z per bond for both
    K_t and K_c, negatives set to 0 (SPEC §8), in place.

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.build import endothelial_cell
    >>> from cellase.topology import get_bonds
    >>> cell = endothelial_cell(seed=1)
    >>> apply_cov(cell, {"cortex": 0.3}, seed=0)
    >>> b = get_bonds(cell)
    >>> cortex = b.fibre_class == 0
    >>> k = b.k_t[cortex]
    >>> round(float(k.std() / k.mean()), 1), bool(np.allclose(b.k_c[cortex], 0.1 * k))
    (0.3, True)
    """
    from .materials import FIBRE_CLASSES
    from .topology import get_bonds, update_bonds

    if not cov:
        return
    b = get_bonds(atoms)
    rng = np.random.default_rng(seed)
    z = rng.standard_normal(len(b.k_t))  # one draw per bond, whatever the classes
    k_t = np.array(b.k_t, dtype=float)
    k_c = np.array(b.k_c, dtype=float)
    for cls, c in cov.items():
        sel = b.fibre_class == FIBRE_CLASSES.index(cls)
        factor = np.maximum(1.0 + c * z[sel], 0.0)
        k_t[sel] *= factor
        k_c[sel] *= factor
    update_bonds(atoms, k_t=k_t, k_c=k_c)


def _cov_seed(spec: RunSpec) -> np.random.SeedSequence:
    return np.random.SeedSequence(
        (spec.study_seed, spec.cell, zlib.crc32(spec.variant.name.encode()))
    )


def execute(spec: RunSpec) -> dict:
    """Run one study run (in whatever process the executor chose); return its record."""
    from .build import endothelial_cell
    from .materials import load_params
    from .tfm.job import case_record, make_substrate, run_case
    from .topology import summary

    t0 = time.perf_counter()
    params = load_params(spec.input, overrides=spec.variant.overrides)
    cell = endothelial_cell(params=params, seed=spec.cell_seed)
    apply_cov(cell, spec.variant.cov, _cov_seed(spec))
    t_gen = time.perf_counter() - t0
    case_seed = np.random.SeedSequence((spec.study_seed, spec.cell, round(spec.area_strain * 1e6)))
    coupled, tfm, row = run_case(
        cell,
        spec.area_strain,
        make_substrate(spec.substrate),
        seed=case_seed,
        method=spec.method,
        tfm_options=spec.tfm,
    )
    tfm.timings = {"generation": t_gen, **tfm.timings}
    info = summary(cell)
    n_sf = info["fibres"].get("ventral_sf", 0) + info["fibres"].get("perinuclear_sf", 0)
    row.update(variant=spec.variant.name, cell=spec.cell, seed=spec.cell_seed, n_sf=n_sf)
    rec = case_record(coupled, tfm, row)  # its attrs take cell, seed, n_fa, n_sf from the row
    rec["attrs"]["variant"] = spec.variant.name
    rec["key"] = spec.key
    rec["pid"] = os.getpid()
    rec["built"] = cell  # the network before activation (the main job stores it per cell)
    rec["area_um2"] = float(tfm.regions.area_under_um2)
    return rec


# -- the store ---------------------------------------------------------------------------------


def _open(path: Path, study: Study) -> set[str]:
    """Create or check the study file; return the keys of its finished runs."""
    from . import __version__

    key = study.settings_key()
    if path.exists():
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise ParameterError(
                    f"{path} exists and is not a cellase study file; choose another --out"
                )
            if f.attrs.get("settings_key") != key:
                raise ParameterError(
                    f"{path} holds a different study (other variants, seed, load cases or "
                    "settings); choose another --out or delete the file"
                )
            done = set()
            runs = f.get("runs")
            if runs is not None:
                runs.visititems(
                    lambda name, obj: (
                        done.add(name)
                        if isinstance(obj, h5py.Group) and obj.attrs.get("complete", False)
                        else None
                    )
                )
            return done
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["cellase_version"] = __version__
        f.attrs["created"] = datetime.datetime.now(datetime.UTC).isoformat()
        f.attrs["study"] = json.dumps(study.to_dict(), default=str)
        f.attrs["settings_key"] = key
    return set()


def _store(path: Path, rec: dict) -> None:
    from .tfm.job import write_record

    with h5py.File(path, "a") as f:
        name = f"runs/{rec['key']}"
        if name in f:  # a run an interrupted write left incomplete
            del f[name]
        g = f.create_group(name)
        g.attrs["finished"] = datetime.datetime.now(datetime.UTC).isoformat()
        g.attrs["pid"] = rec["pid"]
        write_record(g, rec)


def _rows(f: h5py.File) -> list[dict]:
    from .tfm.job import _row_from_attrs

    rows = []
    runs = f.get("runs")
    if runs is None:
        return rows
    for vname in runs:
        for cname in sorted(runs[vname]):
            for g in runs[vname][cname].values():
                if isinstance(g, h5py.Group) and g.attrs.get("complete", False):
                    row = _row_from_attrs(g)
                    row["variant"] = vname
                    rows.append(row)
    return rows


# -- summary -----------------------------------------------------------------------------------


@dataclass
class StudySummary:
    """Δε_A per variant and load case: mean ± SEM over the cells, and the change to control.

    ``rows`` holds one dict per (variant, load case) with ``n``,
    ``delta_eps_A`` / ``_sem``, ``delta_eps_A_direct`` / ``_sem``,
    ``mean_fa_force`` / ``_sem``, ``relative`` and ``relative_direct``
    (change of the mean to the control's, as a fraction); ``runs`` the
    per-run rows; ``stage_seconds`` the mean wall time per stage;
    ``n_executed`` / ``n_reused`` the runs :func:`run` computed in this call
    and those it found finished in the file.
    """

    rows: list[dict]
    runs: list[dict]
    control: str
    stage_seconds: dict[str, float] = field(default_factory=dict)
    path: str | None = None
    n_executed: int = 0
    n_reused: int = 0

    @classmethod
    def from_runs(
        cls,
        runs: list[dict],
        control: str,
        variants: Sequence[str] | None = None,
        timings: list[dict] | None = None,
        path=None,
    ) -> StudySummary:
        """Summarise per-run rows (``variant``, ``area_strain``, Δε_A columns) by variant."""
        from .tfm.job import mean_sem

        order = list(variants) if variants else list(dict.fromkeys(r["variant"] for r in runs))
        cases = sorted({r["area_strain"] for r in runs})
        rows = []
        for v in order:
            for eps in cases:
                sel = [r for r in runs if r["variant"] == v and r["area_strain"] == eps]
                if not sel:
                    continue
                row = {"variant": v, "area_strain": eps, "n": len(sel)}
                for key in ("delta_eps_A", "delta_eps_A_direct", "mean_fa_force"):
                    row[key], row[key + "_sem"] = mean_sem([r[key] for r in sel])
                rows.append(row)
        ctrl = {r["area_strain"]: r for r in rows if r["variant"] == control}
        for row in rows:
            c = ctrl.get(row["area_strain"])
            for key, rel in (
                ("delta_eps_A", "relative"),
                ("delta_eps_A_direct", "relative_direct"),
            ):
                row[rel] = row[key] / c[key] - 1.0 if c and c[key] else math.nan
        stages: dict[str, list[float]] = {}
        for t in timings or []:
            for k, s in t.items():
                stages.setdefault(k, []).append(s)
        stage_seconds = {k: float(np.mean(v)) for k, v in stages.items()}
        return cls(rows, runs, control, stage_seconds, None if path is None else str(path))

    def table(self) -> str:
        """The summary as a Markdown table."""
        lines = [
            "| variant | ε_A | n | Δε_A images (mean ± SEM) | change | Δε_A direct (mean ± SEM) "
            "| change | FA force [nN] |",
            "|---|---|---|---|---|---|---|---|",
        ]

        from .tfm.job import format_mean_sem
        from .tfm.job import format_number as num

        for r in self.rows:
            lines.append(
                f"| {r['variant']} | {r['area_strain']:g} | {r['n']} | "
                f"{format_mean_sem(r, 'delta_eps_A')} | {num(r['relative'], '+.1%')} | "
                f"{format_mean_sem(r, 'delta_eps_A_direct')} | "
                f"{num(r['relative_direct'], '+.1%')} | {num(r['mean_fa_force'], '.3f')} |"
            )
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.table()

    def __repr__(self) -> str:
        return f"StudySummary({len(self.runs)} runs, {len(self.rows)} variant × load-case rows)"

    def get(self, variant: str, area_strain: float) -> dict:
        """The summary row of one variant and load case."""
        for r in self.rows:
            if r["variant"] == variant and r["area_strain"] == area_strain:
                return r
        raise KeyError(f"no summary row for variant {variant!r} at ε_A = {area_strain:g}")


def _timings(f: h5py.File) -> list[dict]:
    out = []
    runs = f.get("runs")
    if runs is None:
        return out

    def visit(name, obj):
        if isinstance(obj, h5py.Group) and obj.attrs.get("complete", False):
            out.append(json.loads(obj.attrs["timings"]))

    runs.visititems(visit)
    return out


def load(path: str | os.PathLike) -> StudySummary:
    """Read a study file's summary (the same numbers :func:`run` printed and wrote).

    Raises
    ------
    FileFormatError
        Not a cellase study file, or a newer format.
    """
    p = Path(os.fspath(path))
    with h5py.File(p, "r") as f:
        if f.attrs.get("format") != FORMAT:
            raise FileFormatError(
                f"{p} is not a cellase study file (format {f.attrs.get('format')!r})"
            )
        if int(f.attrs["format_version"]) > FORMAT_VERSION:
            raise FileFormatError(
                f"{p} has format_version {int(f.attrs['format_version'])}, "
                f"newer than this cellase reads ({FORMAT_VERSION})"
            )
        study = json.loads(f.attrs["study"])
        runs = _rows(f)
        timings = _timings(f)
    variants = [v["name"] for v in study["variants"]]
    return StudySummary.from_runs(runs, study["control"], variants, timings, path=p)


def _write_outputs(summary: StudySummary, path: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from .plot import plot_sensitivity, save_figure

    stem = path.with_suffix("")
    md = Path(f"{stem}_summary.md")
    md.write_text(summary.table() + "\n", encoding="utf-8")
    csv_path = Path(f"{stem}_summary.csv")
    keys = list(summary.rows[0]) if summary.rows else []
    with open(csv_path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=keys)
        w.writeheader()
        w.writerows(summary.rows)
    fig = plot_sensitivity(summary.rows, summary.control)
    png = save_figure(fig, Path(f"{stem}_sensitivity.png"))
    plt.close(fig)
    return [md, csv_path, png]


def _executor(workers: int | None, scheduler):
    """(executor, owned): the executor to use and whether run() must shut it down."""
    if scheduler is not None:
        try:
            from distributed import Client
        except ImportError:
            raise ParameterError(
                "scheduler= needs Dask distributed: pip install 'cellase[dask]'"
            ) from None
        client = scheduler if isinstance(scheduler, Client) else Client(scheduler)
        return client.get_executor(), client if client is not scheduler else None
    n = workers if workers is not None else len(os.sched_getaffinity(0))
    if n == 1:
        return None, None
    import multiprocessing as mp

    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # one BLAS thread per worker process
    pool = cf.ProcessPoolExecutor(max_workers=n, mp_context=mp.get_context("spawn"))
    return pool, pool


def run(
    study: Study | str | os.PathLike | Mapping,
    out: str | os.PathLike = "study.h5",
    *,
    workers: int | None = None,
    executor: cf.Executor | None = None,
    scheduler=None,
    progress: bool = True,
    verbose: bool = True,
    outputs: bool = True,
) -> StudySummary:
    """Run a study (or its unfinished runs) and return its summary.

    Parameters
    ----------
    study : Study, path or mapping
        The study (module docstring), e.g. ``"inputs/study.toml"``.
    out : path
        The study's HDF5 file; finished runs in it are skipped.
    workers : int, optional
        Size of the default process pool (default: the CPUs this process may
        use; 1 runs in this process).
    executor : concurrent.futures.Executor, optional
        Run on this executor instead (not shut down here).
    scheduler : str or distributed.Client, optional
        A Dask scheduler address (``"tcp://host:8786"``) or client: run on
        that cluster (``pip install 'cellase[dask]'``).
    progress, verbose, outputs : bool
        Progress bar with ETA (stderr); printed summary; the summary table,
        CSV and sensitivity plot next to ``out``.

    Returns
    -------
    StudySummary
    """
    if not isinstance(study, Study):
        study = Study.from_mapping(study) if isinstance(study, Mapping) else Study.from_file(study)
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise ParameterError(f"workers = {workers!r}; expected an integer >= 1")
    path = Path(os.fspath(out))
    done = _open(path, study)
    todo = [r for r in study.runs() if r.key not in done]
    total = len(study.runs())
    say = print if verbose else (lambda *a, **k: None)
    say(
        f"cellase study: {study.source}: {len(study.variants)} variants × {study.cells} cells × "
        f"{len(study.area_strains)} load cases = {total} runs, {total - len(todo)} in {path}"
    )
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(
            total=total,
            initial=total - len(todo),
            unit="run",
            desc="cellase study",
            file=sys.stderr,
            smoothing=0.1,
        )
    owned = None
    try:
        if executor is None and todo:
            executor, owned = _executor(workers, scheduler)
        if executor is None:
            for spec in todo:
                _store(path, execute(spec))
                if bar is not None:
                    bar.update(1)
        else:
            futures = [executor.submit(execute, spec) for spec in todo]
            try:
                for fut in cf.as_completed(futures):
                    _store(path, fut.result())
                    if bar is not None:
                        bar.update(1)
            except BaseException:
                for fut in futures:
                    fut.cancel()
                raise
    finally:
        if bar is not None:
            bar.close()
        if owned is not None:
            if isinstance(owned, cf.Executor):
                owned.shutdown(wait=True, cancel_futures=True)
            else:
                owned.close()
    summary = load(path)
    summary.n_executed, summary.n_reused = len(todo), total - len(todo)
    if outputs and summary.rows:
        written = _write_outputs(summary, path)
        say(summary.table())
        say("written: " + ", ".join(str(p) for p in [path, *written]))
    else:
        say(summary.table())
    return summary
