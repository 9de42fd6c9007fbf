"""An experiment's tables: per case (:class:`TFMTable`), per variant (:class:`StudySummary`).

Both are made of :class:`~cellase.experiment.records.TableRow` and print
``mean ± SEM`` with one pair of formatters (:func:`format_number`,
:func:`format_mean_sem`), so the main job's table and a study's summary
read the same way.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .records import TableRow

__all__ = ["COLUMNS", "StudySummary", "TFMTable", "format_mean_sem", "format_number", "mean_sem"]

#: Columns of the per-case table: (key, header, format).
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


def format_mean_sem(row, key: str, spec: str = ".4f") -> str:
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


@dataclass
class TFMTable:
    """The main job's results: one :class:`TableRow` per cell and load case.

    ``str(table)`` is the printed table with the means per load case;
    :meth:`means` gives those means; ``table.rows`` the rows in order.
    """

    rows: list[TableRow] = field(default_factory=list)
    settings: dict[str, Any] = field(default_factory=dict)
    path: str | None = None

    def __len__(self) -> int:
        return len(self.rows)

    def column(self, key: str, area_strain: float | None = None) -> np.ndarray:
        """The values of one column (optionally of one load case only)."""
        return np.array(
            [r[key] for r in self.rows if area_strain is None or r.area_strain == area_strain],
            dtype=float,
        )

    @property
    def area_strains(self) -> list[float]:
        """The load cases, in order of appearance."""
        return list(dict.fromkeys(r.area_strain for r in self.rows))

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
    def format_row(row: TableRow) -> str:
        """One formatted table line."""
        cells = []
        for key, _, fmt in COLUMNS:
            v = row[key]
            if "d" in fmt:
                cells.append(fmt.format(int(v)))
            else:
                width = len(fmt.format(0.0))
                cells.append(fmt.format(v) if np.isfinite(v) else f"{'–':>{width}}")
        return "  ".join(cells) + ("" if row.converged else "  [NOT CONVERGED]")

    def summary_lines(self) -> list[str]:
        """The lines of the means per load case (printed below the rows)."""
        num = format_number
        lines = []
        for eps, m in self.means().items():
            lines.append(
                f"mean ε_A = {eps:g}: R_cell {num(m['R_cell'], '.2e')} nN, FA force "
                f"{num(m['mean_fa_force'], '.3f')} nN, Δε_A images "
                f"{format_mean_sem(m, 'delta_eps_A')}, direct "
                f"{format_mean_sem(m, 'delta_eps_A_direct')} (± SEM, n = "
                f"{len(self.column('cell', eps))})"
            )
        return lines

    def __str__(self) -> str:
        lines = [self.header()] + [self.format_row(r) for r in self.rows]
        return "\n".join(lines + self.summary_lines())

    def __repr__(self) -> str:
        return f"TFMTable({len(self.rows)} rows, load cases {self.area_strains})"


@dataclass
class StudySummary:
    """Δε_A per variant and load case: mean ± SEM over the cells, and the change to control.

    ``rows`` holds one dict per (variant, load case) with ``n``,
    ``delta_eps_A`` / ``_sem``, ``delta_eps_A_direct`` / ``_sem``,
    ``mean_fa_force`` / ``_sem``, ``relative`` and ``relative_direct``
    (change of the mean to the control's, as a fraction); ``runs`` the
    per-run :class:`TableRow`\\ s; ``stage_seconds`` the mean wall time per
    stage; ``n_executed`` / ``n_reused`` the runs :func:`cellase.study.run`
    computed in this call and those it found finished in the file.
    """

    rows: list[dict]
    runs: list[TableRow]
    control: str
    stage_seconds: dict[str, float] = field(default_factory=dict)
    path: str | None = None
    n_executed: int = 0
    n_reused: int = 0

    @classmethod
    def from_runs(
        cls,
        runs: list[TableRow],
        control: str,
        variants: Sequence[str] | None = None,
        timings: list[dict] | None = None,
        path=None,
    ) -> StudySummary:
        """Summarise per-run rows (``variant``, ``area_strain``, Δε_A columns) by variant."""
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
        num = format_number
        lines = [
            "| variant | ε_A | n | Δε_A images (mean ± SEM) | change | Δε_A direct (mean ± SEM) "
            "| change | FA force [nN] |",
            "|---|---|---|---|---|---|---|---|",
        ]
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
