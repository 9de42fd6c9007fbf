"""The main job: virtual TFM of random cells in both load cases (``cellase tfm``).

:func:`run` builds ``cells`` random networks from an input file (cell i with
seed ``seed + i``), couples each to the substrate at every area strain
(default 0 and 0.1), replays the TFM experiment
(:func:`~cellase.tfm.virtual_tfm`), prints one table row per cell and load
case and the means, and writes every finished case to the results store
(:mod:`cellase.experiment.store`, which documents the HDF5 layout) at once.
Rerunning with the same settings skips the cases already in the file (an
interrupted run resumes); a file of other settings, of another job or of
another program is refused unless ``overwrite=True``. The main job is a
one-variant study: its cases are the control's of a study with the same
seed.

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

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

from ..checks import check_area_strains, check_count
from ..tfm.pipeline import DEFAULT_MARKER_SETS, TFMOptions
from .case import Case, Variant, check_protocol, make_substrate
from .executor import interrupted, progress_bar, run_cases
from .records import CaseRecord
from .store import ResultsStore, read, settings_key
from .tables import TFMTable, columns_for

__all__ = ["load", "run"]


def load(path: str | os.PathLike) -> TFMTable:
    """Read the table of a main-job results file (:func:`run`'s ``out``).

    Raises
    ------
    FileFormatError
        The file is not a ``cellase tfm`` results file.
    """
    job = read(path, "tfm")
    return TFMTable(rows=job.rows, settings=job.settings, path=job.path)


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
    method: str | None = None,
    protocol: str = "exact",
    overrides: dict | None = None,
    tfm_options: Mapping | TFMOptions | None = None,
    figures: bool | str | os.PathLike = True,
    which_figures: str | Sequence[str] = "summary",
    workers: int | None = None,
    overwrite: bool = False,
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
        HDF5 results file (:mod:`cellase.experiment.store`); ``None`` keeps
        nothing on disk. Finished cases in an existing file of the same job
        are reused.
    images, direct, traction : bool
        Stages of :func:`~cellase.tfm.virtual_tfm` (``images=False`` skips
        markers, images, registration and traction recovery).
    marker_sets : int
        Independent marker sets per case (3).
    method : {"monolithic", "lm"}, optional
        Coupling scheme (:func:`cellase.couple`; default the protocol's:
        monolithic for ``"exact"``, lm for ``"reference"``).
    protocol : {"exact", "reference"}
        ``"exact"`` (default): the exact equilibrium through cellase's
        analysis. ``"reference"``: the published procedure where it differs —
        the state after the reference's 10 LM iterations, markers at the
        nodes of a 1 µm surface mesh, bUnwarpJ's default weights (inverse
        consistency on) — with the direct Δε_A of the exact equilibrium
        beside it in the table (:func:`cellase.experiment.case.run_case`).
    overrides : dict, optional
        Parameter overrides of the input (as ``--set``).
    tfm_options : mapping or TFMOptions, optional
        Further settings of :func:`~cellase.tfm.virtual_tfm`
        (:class:`~cellase.tfm.TFMOptions`; they take precedence over the four
        flags above), checked before any work.
    figures : bool or path
        Write the figures (next to ``out``, in ``<out stem>_figures/``, or in
        the folder given); needs ``out``. ``cellase plot`` (or
        :func:`~cellase.experiment.figures.write_figures`) draws them later
        from the file alone.
    which_figures : str or sequence of str
        Which figures (:func:`~cellase.experiment.figures.figure_kinds`):
        ``"summary"`` (default: ``fa_forces.png`` and ``delta_eps_A.png``,
        about a second), ``"all"`` (also ``cell_NNN.png`` per cell, about
        1.5 s of CPU each: draw them on demand with ``cellase plot``),
        ``"none"``, or kinds such as ``"cells,fa_forces"``.
    workers : int, optional
        Worker processes for the cases (default: the CPUs this process may
        use; 1 runs everything in this process). Results do not depend on it.
    overwrite : bool
        Replace an existing ``out`` that holds something else (default: refuse it).
    progress, verbose : bool
        Progress bar (stderr) and printed table (stdout).

    Returns
    -------
    TFMTable

    Raises
    ------
    ParameterError
        A bad argument, or ``out`` exists and is not this job's file.
    """
    from ..materials import load_params
    from .figures import figure_kinds

    cells = check_count(cells, "cells", 1)
    seed = check_count(seed, "seed", 0)
    eps_list = list(check_area_strains(area_strains))
    protocol, method = check_protocol(protocol, method)
    kinds = figure_kinds(which_figures, "which_figures") if figures else ()
    if workers is not None:
        check_count(workers, "workers", 1)
    model = make_substrate(substrate)
    params = load_params(input, overrides=overrides)
    flags = dict(images=images, direct=direct, traction=traction, marker_sets=marker_sets)
    if isinstance(tfm_options, TFMOptions):
        tfm_options = tfm_options.to_dict()
    options = TFMOptions.from_mapping({**flags, **dict(tfm_options or {})})
    settings = {
        "input": params.source,
        "overrides": dict(overrides or {}),
        "cells": cells,
        "seed": seed,
        "substrate": repr(model),
        "area_strains": eps_list,
        "method": method,
        "protocol": protocol,
        "tfm": options.to_dict(),
    }
    path = None if out is None else Path(os.fspath(out))
    store = (
        None
        if path is None
        else ResultsStore(
            path, "tfm", settings, settings_key(settings, params), overwrite=overwrite
        )
    )
    say = print if verbose else (lambda *a, **k: None)
    say(f"cellase tfm: {params.source}, {cells} cell(s), seed {seed}, substrate {model!r}")
    variant = Variant("main", dict(overrides or {}))
    cases = [
        Case(variant, i, seed + i, eps, seed, input, model, method, options, protocol)
        for i in range(cells)
        for eps in eps_list
    ]
    wanted = {(c.cell, c.area_strain) for c in cases}
    stored = [] if store is None else read(path, "tfm", check=False).rows  # verified
    rows = {
        (r.cell, r.area_strain): r
        for r in stored
        if (r.cell, r.area_strain) in wanted and store.is_done(variant.name, r.cell, r.area_strain)
    }
    todo = [c for c in cases if (c.cell, c.area_strain) not in rows]
    bar = progress_bar(len(cases), 0, "case", "cellase tfm", progress)
    write = bar.write if bar is not None else say
    cols = columns_for(settings)
    if verbose:
        write(TFMTable.header(cols))
    for key in sorted(rows):
        if verbose:
            write(TFMTable.format_row(rows[key], cols))
        if bar is not None:
            bar.update(1)

    def finished(rec: CaseRecord) -> None:
        if store is not None:
            store.write(rec)
        rows[(rec.row.cell, rec.row.area_strain)] = rec.row
        if verbose:
            write(TFMTable.format_row(rec.row, cols))
        if bar is not None:
            bar.update(1)

    try:
        run_cases(todo, finished, workers=workers)
    except KeyboardInterrupt:
        raise interrupted(len(rows), len(cases), path) from None
    finally:
        if bar is not None:
            bar.close()
    table = TFMTable(
        rows=[rows[(c.cell, c.area_strain)] for c in cases],
        settings=settings,
        path=None if path is None else str(path),
    )
    for line in table.summary_lines():
        say(line)
    if kinds and path is not None:
        from .figures import default_folder, write_figures

        folder = default_folder(path) if isinstance(figures, bool) else Path(os.fspath(figures))
        written = write_figures(path, folder, which=kinds)
        say(f"written: {path} and {len(written)} figures in {folder}/")
        if "cells" not in kinds:
            say(f"per-cell figures: cellase plot {path} [--cells 0,2]")
    elif path is not None:
        say(f"written: {path}")
    return table
