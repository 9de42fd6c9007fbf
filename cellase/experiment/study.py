r"""Parameter studies at scale (SPEC §8): variants × cells × load cases, each a full TFM run.

A **study** (a TOML file like ``inputs/study.toml``, or a mapping) names a
cell input, the number of cells, the load cases, the substrate, the TFM
settings and the **variants** — parameter sets that differ from the input.
Every run is one variant × one cell × one load case, computed like the main
job's cases (:func:`cellase.experiment.case.execute`: build, couple, virtual TFM).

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

    [tfm]                       # cellase.tfm.TFMOptions (checked when the study is read)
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
    * **The control** (``control``, default ``"control"``) is the variant the
      relative changes refer to. When no variant (listed or generated) has
      its name, the unchanged input is added first under that name — except
      that a ``control`` *given* in a study that lists ``[variants]`` must
      name one of its variants (a misspelt or mismatched name is an error,
      not a silently added extra copy of the input: list the unchanged input
      as ``[variants.control]``, an empty table, as ``inputs/study.toml``
      does), and that the control is not added when a listed variant already
      is the unchanged input (no overrides, no ``cov``): that is an error
      asking for ``control = "<its name>"``, not a duplicate control.
    * **Values**: a variant's values are checked like an input file's when the
      study is read (wrong types, ranges and unknown keys are errors that name
      the variant and the key).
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
(``scheduler="tcp://…"``, or a ``Client``) — through the executor loop of
:mod:`cellase.experiment.executor`, and each finished run is written at once
by the calling process to the results store
(:mod:`cellase.experiment.store`: ``format = "cellase-study"``, each variant
under ``/runs/<variant>/`` in the main job's layout). Rerunning the same
study skips the runs already in the file: an interrupted study resumes with
nothing lost and nothing done twice. A file of a different study, of the
main job or of another program is refused
(:class:`~cellase.errors.ParameterError`), never overwritten, unless
``overwrite=True`` (``--overwrite``).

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
import itertools
import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..checks import as_python_number, check_area_strains, check_count
from ..errors import ParameterError
from ..tfm.pipeline import TFMOptions
from .case import SUBSTRATES, Case, Variant, apply_cov, check_method, execute
from .executor import interrupted, progress_bar, run_cases
from .records import CaseRecord
from .store import ResultsStore, read, settings_key
from .tables import StudySummary

__all__ = [
    "Case",
    "RunSpec",
    "Study",
    "StudySummary",
    "Variant",
    "apply_cov",
    "execute",
    "load",
    "run",
]

#: The name this module used for a case before :class:`~cellase.experiment.case.Case`.
RunSpec = Case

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


def _kc_follows_kt(name: str, overrides: dict[str, Any], base) -> dict[str, Any]:
    out = dict(overrides)
    for key, value in overrides.items():
        parts = key.split(".")
        if len(parts) == 3 and parts[0] == "fibres" and parts[2] == "K_t":
            kc = f"fibres.{parts[1]}.K_c"
            if kc not in overrides and key in base and kc in base:
                k_t = as_python_number(value)
                if k_t is None:
                    raise ParameterError(
                        f"variant {name!r}: {key} = {value!r} must be a number (a stiffness in nN)"
                    )
                k_t0, k_c0 = base[key], base[kc]
                out[kc] = float(f"{k_t * (k_c0 / k_t0):.12g}") if k_t0 else k_c0
    return out


def _check_cov(name: str, cov) -> dict[str, float]:
    from ..materials import FIBRE_CLASSES

    if not isinstance(cov, Mapping):
        raise ParameterError(f"variant {name!r}: cov = {cov!r}; expected {{class = CoV, ...}}")
    out = {}
    for cls, v in cov.items():
        if cls not in FIBRE_CLASSES:
            raise ParameterError(
                f"variant {name!r}: cov names {cls!r}; valid fibre classes: {list(FIBRE_CLASSES)}"
            )
        x = as_python_number(v)
        if x is None or not (0 <= x < 10):
            raise ParameterError(f"variant {name!r}: cov[{cls!r}] = {v!r}; expected 0 <= CoV < 10")
        out[cls] = float(x)
    return out


def _value_list(section: str, key: str, values) -> list:
    if not isinstance(values, list | tuple) or not values:
        raise ParameterError(f"[{section}] {key!r} = {values!r}; expected a non-empty list")
    return list(values)


def _table(data: Mapping[str, Any], key: str) -> Mapping[str, Any]:
    table = data.get(key) or {}
    if not isinstance(table, Mapping):
        raise ParameterError(f"[{key}] must be a table, got {table!r}")
    return table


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
    tfm: TFMOptions = field(default_factory=TFMOptions)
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
        from ..errors import UnknownParameterError
        from ..materials import load_params

        if not isinstance(data, Mapping):
            raise ParameterError(f"a study must be a mapping (a TOML table), got {data!r}")
        unknown = set(data) - _TOP_KEYS
        if unknown:
            raise ParameterError(
                f"unknown study key(s) {sorted(unknown)}; valid: {sorted(_TOP_KEYS)}"
            )
        cells = check_count(data.get("cells", 5), "cells", 1)
        seed = check_count(data.get("seed", 0), "seed", 0)
        eps = data.get("area_strains", [0.0, 0.1])
        if not isinstance(eps, list | tuple):
            raise ParameterError(f"area_strains = {eps!r}; expected a non-empty list")
        eps = check_area_strains(eps)
        substrate = data.get("substrate", "layer")
        if substrate not in SUBSTRATES:
            raise ParameterError(
                f"substrate = {substrate!r}; expected one of {sorted(SUBSTRATES)}"
            )
        method = check_method(data.get("method", "monolithic"))
        tfm = data.get("tfm", {})
        if not isinstance(tfm, Mapping | TFMOptions):
            raise ParameterError(f"[tfm] must be a table of virtual TFM options, got {tfm!r}")
        try:
            tfm = tfm if isinstance(tfm, TFMOptions) else TFMOptions.from_mapping(tfm)
        except ParameterError as exc:
            raise ParameterError(f"{source}: [tfm]: {exc}") from None
        input_ = data.get("input")
        if input_ is not None and not isinstance(input_, str | os.PathLike):
            raise ParameterError(
                f"input = {input_!r}; expected the path of a cell input TOML file (or no "
                "input: the shipped HUVEC)"
            )
        base = load_params(input_)

        raw: list[tuple[str, dict, dict]] = []
        for name, body in _table(data, "variants").items():
            if not isinstance(name, str) or not name:
                raise ParameterError(f"variant name {name!r} must be a non-empty string")
            if not isinstance(body, Mapping):
                raise ParameterError(f"variant {name!r} must be a table, got {body!r}")
            body = dict(body)
            cov = _check_cov(name, body.pop("cov", {}))
            raw.append((name, body, cov))
        explicit = [r[0] for r in raw]
        for key, values in _table(data, "one_at_a_time").items():
            for v in _value_list("one_at_a_time", key, values):
                raw.append((f"{key}={v}", {key: v}, {}))
        grid = _table(data, "grid")
        if grid:
            keys = list(grid)
            lists = [_value_list("grid", k, grid[k]) for k in keys]
            for combo in itertools.product(*lists):
                name = ",".join(f"{k}={v}" for k, v in zip(keys, combo, strict=True))
                raw.append((name, dict(zip(keys, combo, strict=True)), {}))
        control = data.get("control", "control")
        if not isinstance(control, str) or not control:
            raise ParameterError(f"control = {control!r}; expected the name of a variant")
        if control not in [r[0] for r in raw]:  # the rule of the module docstring
            if "control" in data and explicit:
                raise ParameterError(
                    f"control = {control!r} names none of the study's variants "
                    f"{[r[0] for r in raw]}; name one of them, or list the unchanged input "
                    f"as [variants.{control}] (an empty table)"
                )
            copies = [n for n, over, cov in raw[: len(explicit)] if not over and not cov]
            if copies:
                raise ParameterError(
                    f"variant {copies[0]!r} is the unchanged input, and the control "
                    f"{control!r} would be a second copy of it; set control = {copies[0]!r}"
                )
            raw.insert(0, (control, {}, {}))  # the unchanged input
        names = [r[0] for r in raw]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ParameterError(f"variant name(s) {dup} appear twice")
        variants = []
        for name, overrides, cov in raw:
            if "/" in name:
                raise ParameterError(f"variant name {name!r} may not contain '/'")
            try:
                full = _kc_follows_kt(name, overrides, base)
                load_params(input_, overrides=full)  # validates every key and value now
            except (ParameterError, UnknownParameterError) as exc:
                if str(exc).startswith(f"variant {name!r}"):
                    raise
                raise type(exc)(f"variant {name!r}: {exc}") from None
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
            tfm=tfm,
            source=source,
        )

    def runs(self) -> list[Case]:
        """Every run of the design, variant-major, then cell, then load case."""
        return [
            Case(
                v,
                i,
                self.seed + i,
                eps,
                self.seed,
                self.input,
                self.substrate,
                self.method,
                self.tfm,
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
            "tfm": self.tfm.to_dict(),
            "variants": [v.to_dict() for v in self.variants],
        }

    def settings_key(self) -> str:
        """What a file's finished runs must match to be reused (all but the cell count)."""
        from ..materials import load_params

        return settings_key(self.to_dict(), load_params(self.input))


def load(path: str | os.PathLike) -> StudySummary:
    """Read a study file's summary (the same numbers :func:`run` printed and wrote).

    Raises
    ------
    FileFormatError
        Not a cellase study file, or a newer format.
    """
    return _summary(read(path, "study"))


def _summary(job) -> StudySummary:
    variants = [v["name"] for v in job.settings["variants"]]
    return StudySummary.from_runs(
        job.rows, job.settings["control"], variants, job.timings, path=job.path
    )


def write_outputs(summary: StudySummary, path: Path) -> list[Path]:
    """Write ``<stem>_summary.md``, ``_summary.csv`` and ``_sensitivity.png`` next to ``path``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from ..plot import plot_sensitivity, save_figure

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


def run(
    study: Study | str | os.PathLike | Mapping,
    out: str | os.PathLike = "study.h5",
    *,
    workers: int | None = None,
    executor: cf.Executor | None = None,
    scheduler=None,
    overwrite: bool = False,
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
    overwrite : bool
        Replace an existing ``out`` that holds something else (default: refuse it).
    progress, verbose, outputs : bool
        Progress bar with ETA (stderr); printed summary; the summary table,
        CSV and sensitivity plot next to ``out``.

    Returns
    -------
    StudySummary

    Raises
    ------
    ParameterError
        A bad study or argument, or ``out`` exists and is not this study's file.
    """
    if not isinstance(study, Study):
        study = Study.from_mapping(study) if isinstance(study, Mapping) else Study.from_file(study)
    if workers is not None:
        check_count(workers, "workers", 1)
    path = Path(os.fspath(out))
    store = ResultsStore(path, "study", study.to_dict(), study.settings_key(), overwrite=overwrite)
    todo = [c for c in study.runs() if not store.is_done(c.variant.name, c.cell, c.area_strain)]
    total = len(study.runs())
    say = print if verbose else (lambda *a, **k: None)
    say(
        f"cellase study: {study.source}: {len(study.variants)} variants × {study.cells} cells × "
        f"{len(study.area_strains)} load cases = {total} runs, {total - len(todo)} in {path}"
    )
    bar = progress_bar(total, total - len(todo), "run", "cellase study", progress)

    def finished(rec: CaseRecord) -> None:
        store.write(rec)
        if bar is not None:
            bar.update(1)

    try:
        run_cases(todo, finished, workers=workers, executor=executor, scheduler=scheduler)
    except KeyboardInterrupt:
        raise interrupted(len(store.done), total, path) from None
    finally:
        if bar is not None:
            bar.close()
    summary = _summary(read(path, "study", check=False))  # the store verified what it found
    summary.n_executed, summary.n_reused = len(todo), total - len(todo)
    if outputs and summary.rows:
        written = write_outputs(summary, path)
        say(summary.table())
        say("written: " + ", ".join(str(p) for p in [path, *written]))
    else:
        say(summary.table())
    return summary
