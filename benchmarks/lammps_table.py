"""Cost and accuracy of LammpsCalculator's bond_style table fallback against the plugin.

Run: ``OPENBLAS_NUM_THREADS=1 python benchmarks/lammps_table.py`` (prints Markdown).
"""

import os
import time
import warnings

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from solvers import LARGE_PARAMS  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

import cellase  # noqa: E402
from cellase.calculators import LammpsCalculator, NetworkCalculator  # noqa: E402
from cellase.relaxation import prepare  # noqa: E402


def dir_bytes(path):
    return sum(os.path.getsize(os.path.join(path, f)) for f in os.listdir(path))


def errors(atoms, calc):
    ref = atoms.copy()
    ref.calc = NetworkCalculator()
    f0 = ref.get_forces(apply_constraint=False)[:, :2]
    atoms.calc = calc
    f1 = atoms.get_forces(apply_constraint=False)[:, :2]
    scale = np.abs(f0).max()
    de = atoms.get_potential_energy() / ref.get_potential_energy() - 1
    return np.abs(f1 - f0).max() / scale, np.sqrt(np.mean((f1 - f0) ** 2)) / scale, de


def main():
    warnings.simplefilter("ignore", RuntimeWarning)
    cell = cellase.build.endothelial_cell(seed=1)
    relaxed = cellase.relax(cell, area_strain=0.1, fmax=1e-6).atoms
    rnd = prepare(cell, 0.1)
    p = rnd.get_positions()
    p[:, :2] += np.random.default_rng(0).normal(scale=0.3, size=(len(rnd), 2))
    rnd.set_positions(p, apply_constraint=False)
    print(
        "| style | N | setup s | files MB | ms/force | relaxed: max/RMS rel. force err, dE/E "
        "| random: max/RMS, dE/E | FIRE to 1e-2 nN: iters, s |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for style, interp, n in [
        ("plugin", "linear", 10),
        ("table", "linear", 500),
        ("table", "linear", 2000),
        ("table", "spline", 2000),
        ("table", "linear", 10000),
    ]:
        calc = LammpsCalculator(bond_style=style, table_points=n, table_interpolation=interp)
        w = relaxed.copy()
        emax, erms, de = errors(w, calc)
        setup = calc.setup_seconds
        mb = dir_bytes(calc._table_dir) / 1e6 if calc._table_dir else 0.0
        t0 = time.perf_counter()
        for k in range(50):
            q = w.get_positions()
            q[0, 0] += 1e-6 * (1 if k % 2 else -1)
            w.set_positions(q, apply_constraint=False)
            w.get_forces()
        ms = (time.perf_counter() - t0) / 50 * 1e3
        calc.close()
        calc = LammpsCalculator(bond_style=style, table_points=n, table_interpolation=interp)
        rmax, rrms, rde = errors(rnd.copy(), calc)  # tables built around this configuration
        w2 = prepare(cell, 0.1)
        w2.calc = calc
        res = calc.minimize(w2, fmax=1e-2, style="fire")
        label = style if style == "plugin" else f"table {interp}"
        print(
            f"| {label} | {n if style == 'table' else '-'} | {setup:.2f} | {mb:.0f} | {ms:.2f} "
            f"| {emax:.1e} / {erms:.1e}, {de:.1e} | {rmax:.1e} / {rrms:.1e}, {rde:.1e} "
            f"| {res.n_iter}, {res.wall_time:.1f} |",
            flush=True,
        )
        calc.close()
    setup_scaling()


#: larger single cells standing in for multi-cell networks (≈ 1×, 2×, 5× the bonds)
SIZES = [
    ("1×", {}),
    (
        "≈2×",
        {
            "membrane.polygon_box": 141.0,
            "membrane.min_cell_area": 7000.0,
            "n_fa_range": [400, 600],
            "n_ventral_range": [70, 80],
            "n_perinuclear_range": [20, 40],
        },
    ),
    ("≈5×", LARGE_PARAMS),
]


def setup_scaling(n_points: int = 500) -> None:
    """Setup time and table-file size of the fallback against the bond count."""
    print(f"\nSetup cost against network size (table linear, N = {n_points}):\n")
    print("| network | bonds | plugin setup s | table setup s | table files MB |")
    print("|---|---|---|---|---|")
    for label, params in SIZES:
        cell = cellase.build.endothelial_cell(params=params, seed=1)
        w = prepare(cell, 0.1)
        out = []
        for style in ("plugin", "table"):
            calc = LammpsCalculator(bond_style=style, table_points=n_points)
            w.calc = calc
            w.get_forces()
            mb = dir_bytes(calc._table_dir) / 1e6 if calc._table_dir else 0.0
            out.append((calc.setup_seconds, mb))
            calc.close()
        nb = len(cellase.topology.get_bonds(cell))
        print(
            f"| {label} | {nb} | {out[0][0]:.2f} | {out[1][0]:.2f} | {out[1][1]:.0f} |", flush=True
        )


if __name__ == "__main__":
    main()
