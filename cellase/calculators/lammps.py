"""ASE calculator on LAMMPS with the exact bilinear bond (``bond_style bilinear/cellase``).

One persistent ``lammps.lammps`` instance per calculator. The topology is sent
once (library calls: ``create_atoms``, one bond type per bond with its own
``r_a``, ``create_bonds single/bond ... special no``) and rebuilt only when the
topology, the atoms or the law settings change; each energy/force call writes
the positions into LAMMPS' own coordinate array (zero-copy NumPy view), runs
one force evaluation (``run 1 pre no post no``: no integrator fix is defined,
so nothing moves) and reads the forces back.

Neighbour lists stay out of the way: there is no pair style at all, so
LAMMPS builds no pair neighbour list; bonds are found through the atom map.
``boundary s s p`` lets the box follow the network (with ``f`` boundaries an
atom leaving the box is dropped); in serial there are no ghost atoms, so bonds
of any length (SFs of ~100 µm) are handled. Units: LAMMPS ``lj`` with
µm, nN, nN·µm (consistent: energy = force × length).

Without a C++ compiler (or with ``CELLASE_NO_PLUGIN=1``) the default
``bond_style="auto"`` falls back to LAMMPS' ``bond_style table`` with one table
per bond (:ref:`below <table-fallback>`); ``bond_style="table"`` forces it and
``"plugin"`` refuses it.

.. _table-fallback:

Table fallback
--------------
Each bond gets its own table file (one file per bond type: tables sharing one
file make setup quadratic in the number of bonds, because every
``bond_coeff`` scans the file from its start for its keyword) with
``table_points`` = N equally spaced lengths over
``[table_range[0]·r_a, table_range[1]·r_a]`` (default ``[0.05, 3]·r_a``),
widened to contain ``[0.5 r, 1.5 r]`` of the bond's current length *r* and
``r_a + 1 µm`` (short bonds next to a displaced FA are stretched transiently
beyond 3 r_a by LAMMPS' minimisers). The
grid is shifted (by less than one spacing) so that r_a is a grid point, and
the file values are the exact law (:func:`cellase.law.energy`,
``-`` :func:`cellase.law.tension`) at exactly the lengths LAMMPS resamples at
(``lo + i·(hi - lo)/(N - 1)``), so ``bond_style table linear N`` reproduces
them at the nodes. Consequences:

* forces: the bilinear law's force is piecewise linear with its kink at a
  node, so linear interpolation is exact (to rounding, ~1e-12 relative);
* energy: linear interpolation of the piecewise-quadratic energy overestimates
  it by at most ``c K h² / (8 r_a²)`` per bond (h the grid spacing, c = r_a
  in the force-strain convention, 1 in the printed one) — about
  ``2.7e-7 K r_a`` at N = 2000 with the default range. Energy and force are
  therefore not exactly consistent (finite differences of the energy differ
  from the force by up to ``c K h / (4 r_a²)``);
* cost: ~12·N doubles of LAMMPS memory and ~45·N bytes of file per bond, and
  setup time linear in the bond count (see ``benchmarks/lammps_table.py``);
* a bond leaving its table is a hard LAMMPS error: it is raised as
  :class:`LammpsError` naming the bond and its table, the instance is closed,
  and the next call rebuilds the tables around the current lengths.

Examples
--------
>>> import cellase
>>> from cellase.calculators import LammpsCalculator, NetworkCalculator
>>> cell = cellase.build.endothelial_cell(seed=1)
>>> cell.calc = LammpsCalculator()
>>> e_lmp = cell.get_potential_energy()
>>> cell.calc = NetworkCalculator()
>>> abs(e_lmp - cell.get_potential_energy()) < 1e-9 * abs(e_lmp) + 1e-12
True
"""

from __future__ import annotations

import os
import re
import shutil
import tempfile
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from ase import Atoms
from ase.calculators.calculator import all_changes

from .. import law
from ..checks import check_tolerance
from ..errors import ParameterError
from ..topology import TOPOLOGY_KEY, Bonds, fixed_dof_mask, get_bonds, get_topology
from .lammps_runtime import PLUGIN_STYLE, LammpsError, load_lammps, load_plugin, new_lammps
from .network import BondNetworkCalculator, check_positions

__all__ = ["BOND_STYLES", "LammpsCalculator", "MinimizeResult"]

_MIN_STYLES = ("cg", "fire")
BOND_STYLES: tuple[str, ...] = ("auto", "plugin", "table")
TABLE_INTERPOLATIONS: tuple[str, ...] = ("linear", "spline")
#: Default table range as multiples of each bond's r_a.
DEFAULT_TABLE_RANGE: tuple[float, float] = (0.05, 3.0)
DEFAULT_TABLE_POINTS = 2000
#: Every table reaches at least this far beyond r_a [µm]: short bonds next to a
#: displaced FA are stretched transiently far beyond 3 r_a by the minimisers.
_TABLE_REACH = 1.0
_TABLE_ERR_RE = re.compile(
    r"Bond length ([<>]) table (?:inner|outer) cutoff: type (\d+) length ([-+.\deE]+)"
)
_EVALS_RE = re.compile(r"Iterations, force evaluations\s*=\s*(\d+)\s+(\d+)")
_STOP_RE = re.compile(r"Stopping criterion\s*=\s*(.+)")


@dataclass
class MinimizeResult:
    """Outcome of :meth:`LammpsCalculator.minimize`.

    Attributes
    ----------
    n_iter, n_evaluations : int
        LAMMPS minimiser iterations and force evaluations.
    residual : float
        2-norm of the forces on the free nodes at the end [nN].
    stop_reason : str
        LAMMPS' stopping criterion (e.g. "force tolerance").
    wall_time : float
        Seconds inside ``minimize``.
    """

    n_iter: int
    n_evaluations: int
    residual: float
    stop_reason: str
    wall_time: float


class LammpsCalculator(BondNetworkCalculator):
    """Energy and forces of a fibre network from LAMMPS, and LAMMPS' own minimiser.

    Parameters
    ----------
    activated : bool
        Use the bonds' activation (``r_a = a r0``); False uses ``r0``.
    convention : {"force-strain", "printed"}, optional
        Energy convention; default: the Atoms' ``info["cellase_convention"]``.
    bond_style : {"auto", "plugin", "table"}
        ``"plugin"``: the exact ``bilinear/cellase`` plugin, else
        :class:`~cellase.calculators.lammps_runtime.LammpsError`;
        ``"table"``: one ``bond_style table`` per bond (module docstring);
        ``"auto"`` (default): the plugin if it loads, else the table with a
        ``RuntimeWarning`` (once per calculator) giving the reason.
    table_points : int
        Points N per table (≥ 10). Forces are exact for any N; the energy
        error falls as 1/N², memory and setup grow as N.
    table_range : (float, float)
        Table range as multiples of each bond's r_a (0 < lo < 1 < hi),
        widened to contain [0.5, 1.5] × the bond's length at setup and r_a + 1 µm.
    table_interpolation : {"linear", "spline"}
        LAMMPS' table interpolation. ``"linear"`` (default) is exact for the
        force; ``"spline"`` rings around the kink (kept for comparison).

    Attributes
    ----------
    bond_style_used : str or None
        ``"plugin"`` or ``"table"``, once set up.
    table_ranges : ndarray, shape (m, 2) or None
        Each bond's table range [µm] (table style only).
    setup_seconds : float
        Wall time of the last setup (table files included).

    Notes
    -----
    The ``bilinear/cellase`` bond-style plugin is compiled on first use with
    the system C++ compiler (:mod:`cellase.calculators.lammps_runtime`). A
    LAMMPS error during a call is raised as ``LammpsError`` with LAMMPS'
    message; the instance is then closed and the next call rebuilds it.
    """

    implemented_properties = ["energy", "free_energy", "forces"]
    default_parameters = {
        **BondNetworkCalculator.default_parameters,
        "bond_style": "auto",
        "table_points": DEFAULT_TABLE_POINTS,
        "table_range": DEFAULT_TABLE_RANGE,
        "table_interpolation": "linear",
    }

    def __init__(
        self,
        activated: bool = True,
        convention: str | None = None,
        bond_style: str = "auto",
        table_points: int = DEFAULT_TABLE_POINTS,
        table_range: tuple[float, float] = DEFAULT_TABLE_RANGE,
        table_interpolation: str = "linear",
        **kwargs,
    ):
        if bond_style not in BOND_STYLES:
            raise ParameterError(
                f"bond_style {bond_style!r} is not known; valid: {', '.join(BOND_STYLES)}"
            )
        if table_interpolation not in TABLE_INTERPOLATIONS:
            raise ParameterError(
                f"table_interpolation {table_interpolation!r} is not known; "
                f"valid: {', '.join(TABLE_INTERPOLATIONS)}"
            )
        if isinstance(table_points, bool) or not (
            isinstance(table_points, int | np.integer) and table_points >= 10
        ):
            raise ParameterError(f"table_points = {table_points!r} must be an integer >= 10")
        try:
            lo, hi = (float(v) for v in table_range)
        except (TypeError, ValueError):
            raise ParameterError(
                f"table_range = {table_range!r} must be two multiples of r_a (lo, hi)"
            ) from None
        if not (0.0 < lo < 1.0 < hi < np.inf):
            raise ParameterError(
                f"table_range = {table_range!r} must satisfy 0 < lo < 1 < hi (multiples of r_a)"
            )
        super().__init__(
            activated=activated,
            convention=convention,
            bond_style=bond_style,
            table_points=int(table_points),
            table_range=(lo, hi),
            table_interpolation=table_interpolation,
            **kwargs,
        )
        self.lmp = None
        self._key = None
        self.n_setups = 0
        self.bond_style_used: str | None = None
        self.table_ranges: np.ndarray | None = None
        self.setup_seconds = 0.0
        self._table_dir: str | None = None
        self._warned = False

    # -- lifecycle ---------------------------------------------------------------
    def close(self) -> None:
        """Close the LAMMPS instance (a later call opens a new one)."""
        try:
            if self.lmp is not None:
                try:
                    self.lmp.close()
                finally:
                    self.lmp = None
                    self._key = None
        finally:
            if self._table_dir is not None:
                shutil.rmtree(self._table_dir, ignore_errors=True)
                self._table_dir = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def _setup_key(self, atoms: Atoms):
        return (
            id(get_topology(atoms)),
            atoms.arrays["node_id"].tobytes(),
            self.convention_for(atoms),
            bool(self.parameters.activated),
        )

    def _ensure_setup(self, atoms: Atoms) -> bool:
        """Build the LAMMPS system for *atoms* unless it is current; True if it was built."""
        key = self._setup_key(atoms)
        if self.lmp is not None and key == self._key:
            return False
        self.close()
        bonds = get_bonds(atoms)
        self._build(atoms, bonds)
        self._key = key
        self._topology_used = atoms.info.get(TOPOLOGY_KEY)
        return True

    def _choose_style(self, lmp) -> str:
        want = self.parameters.bond_style
        if want == "table":
            return "table"
        if load_plugin(lmp):
            return "plugin"
        from .lammps_runtime import plugin_status

        st = plugin_status()
        why = f"{st.get('state')}: {st.get('reason')}"
        if want == "plugin":
            raise LammpsError(
                f"the LAMMPS bond style {PLUGIN_STYLE} is not available ({why}); it needs "
                "a C++ compiler (g++); bond_style='table' (or 'auto') uses LAMMPS' "
                "bond_style table instead"
            )
        if not self._warned:
            self._warned = True
            n = self.parameters.table_points
            lo, hi = self.parameters.table_range
            warnings.warn(
                f"LAMMPS bond style {PLUGIN_STYLE} is not available ({why}); falling back "
                f"to bond_style table ({self.parameters.table_interpolation} {n}: one table "
                f"file per bond over [{lo:g}, {hi:g}] x r_a). Forces stay exact, the energy "
                f"is overestimated by up to c*K*h^2/(8 r_a^2) per bond; it costs about "
                f"{96 * n / 1e6:.2g} MB of LAMMPS memory and {45 * n / 1e6:.2g} MB of "
                "files per bond, seconds of setup per thousand bonds, and a bond leaving "
                "its table is a LammpsError. Install a C++ compiler (g++) for the exact "
                "plugin, or pass bond_style='table' to choose the table knowingly.",
                RuntimeWarning,
                stacklevel=5,
            )
        return "table"

    def _table_coeffs(self, bonds: Bonds, r_a: np.ndarray, r_now: np.ndarray, conv: str):
        """Write one table file per bond into a fresh temporary directory.

        Yields the ``bond_coeff`` commands in chunks; the next chunk's files are
        formatted in a worker thread while LAMMPS reads the current one (ctypes
        releases the GIL), which overlaps the two halves of the setup cost.
        """
        n = self.parameters.table_points
        a_lo, a_hi = self.parameters.table_range
        lo = np.minimum(a_lo * r_a, 0.5 * r_now)
        hi = np.maximum(np.maximum(a_hi * r_a, 1.5 * r_now), r_a + _TABLE_REACH)
        h = (hi - lo) / (n - 1)
        # shift the grid up by < h so that r_a is (to rounding) node k: the kink is exact
        k = np.floor((r_a - lo) / h)
        lo = r_a - k * h
        hi = lo + (n - 1) * h
        # LAMMPS reads lo/hi back from the file (12 significant digits) and resamples at
        # lo + i*(hi - lo)/(n - 1): round them first so that our nodes are LAMMPS' nodes
        lo = np.array([float(f"{v:.12g}") for v in lo.tolist()])
        hi = np.array([float(f"{v:.12g}") for v in hi.tolist()])
        delta = (hi - lo) / (n - 1)
        r = lo[:, None] + np.arange(n)[None, :] * delta[:, None]
        r[:, -1] = hi
        ra, kt, kc = r_a[:, None], bonds.k_t[:, None], bonds.k_c[:, None]
        e = law.energy(r[..., None], ra, kt, kc, conv)
        t, dt = law.tension(r, ra, kt, kc, conv)
        fplo, fphi = (-dt[:, 0]).tolist(), (-dt[:, -1]).tolist()
        self.table_ranges = np.c_[lo, hi]
        self._table_dir = tempfile.mkdtemp(prefix="cellase-bondtable-")
        folder = self._table_dir
        row = "%d %.12g %.12g %.12g\n" * n

        def write(bs: range) -> list[str]:
            cols = np.empty((n, 4))
            cols[:, 0] = np.arange(1, n + 1)
            cmds = []
            for b in bs:
                cols[:, 1], cols[:, 2], cols[:, 3] = r[b], e[b], -t[b]
                path = os.path.join(folder, f"b{b + 1}.table")
                with open(path, "w", encoding="ascii") as fh:
                    fh.write(f"B\nN {n} FP {fplo[b]!r} {fphi[b]!r}\n\n")
                    fh.write(row % tuple(cols.ravel().tolist()))
                cmds.append(f"bond_coeff {b + 1} {path} B")
            return cmds

        m = len(r_a)
        chunk = max(16, min(256, m // 8 + 1))
        starts = list(range(0, m, chunk))
        with ThreadPoolExecutor(max_workers=1) as pool:
            fut = pool.submit(write, range(0, min(chunk, m)))
            for s0 in starts:
                cmds = fut.result()
                if s0 + chunk < m:
                    fut = pool.submit(write, range(s0 + chunk, min(s0 + 2 * chunk, m)))
                yield cmds

    def _build(self, atoms: Atoms, bonds: Bonds) -> None:
        t0 = time.perf_counter()
        load_lammps()
        lmp = new_lammps()
        try:
            style = self._choose_style(lmp)
        except Exception:
            lmp.close()
            raise
        n, m = len(atoms), len(bonds)
        if m == 0:
            lmp.close()
            raise ParameterError("the network has no bonds: nothing for LAMMPS to compute")
        pos = atoms.get_positions()
        r_a = bonds.r_a(self.parameters.activated)
        conv = self.convention_for(atoms)
        lo = (pos[:, :2].min(axis=0) - 1.0).tolist()  # plain floats: repr must be a number
        hi = (pos[:, :2].max(axis=0) + 1.0).tolist()
        degree = np.bincount(np.r_[bonds.i, bonds.j], minlength=n).max()
        if style == "plugin":
            bond_style = f"bond_style {PLUGIN_STYLE} {conv}\n"
        else:
            interp = self.parameters.table_interpolation
            bond_style = f"bond_style table {interp} {self.parameters.table_points}\n"
        try:
            lmp.commands_string(
                "units lj\ndimension 2\nboundary s s p\natom_style bond\n"
                "atom_modify map array sort 0 0\n"
                f"region box block {lo[0]!r} {hi[0]!r} {lo[1]!r} {hi[1]!r} -0.5 0.5\n"
                f"create_box 1 box bond/types {m} extra/bond/per/atom {int(degree) + 1}\n"
                "mass 1 1.0\n" + bond_style
            )
            ids = np.arange(1, n + 1, dtype=np.int64)
            xyz = np.c_[pos[:, :2], np.zeros(n)].ravel()
            lmp.create_atoms(n, ids.tolist(), [1] * n, xyz.tolist())
            if lmp.get_natoms() != n:
                raise LammpsError(f"LAMMPS created {lmp.get_natoms()} of {n} atoms")
            if style == "plugin":
                coeffs = [
                    f"bond_coeff {t + 1} {ra!r} {kt!r} {kc!r}"
                    for t, (ra, kt, kc) in enumerate(
                        zip(r_a.tolist(), bonds.k_t.tolist(), bonds.k_c.tolist(), strict=True)
                    )
                ]
                self.table_ranges = None
            else:
                coeffs = []
                for cmds in self._table_coeffs(bonds, r_a, bonds.lengths(pos), conv):
                    lmp.commands_list(cmds)
            lmp.commands_list(coeffs)
            lmp.commands_list(
                [
                    f"create_bonds single/bond {t + 1} {i + 1} {j + 1} special no"
                    for t, (i, j) in enumerate(
                        zip(bonds.i.tolist(), bonds.j.tolist(), strict=True)
                    )
                ]
            )
            cutoff = 1.5 * float(np.max(bonds.lengths(pos))) + 1.0
            lmp.commands_string(
                f"comm_modify cutoff {cutoff!r}\n"
                "thermo_style custom step pe fnorm\nthermo_modify norm no\n"
                "fix cellase_2d all enforce2d\nrun 0 post no\n"
            )
        except Exception:
            lmp.close()
            if self._table_dir is not None:
                shutil.rmtree(self._table_dir, ignore_errors=True)
                self._table_dir = None
            raise
        self.lmp = lmp
        self.bond_style_used = style
        self.n_setups += 1
        self.setup_seconds = time.perf_counter() - t0

    # -- positions and forces ---------------------------------------------------
    def _local_order(self):
        nlocal = self.lmp.extract_setting("nlocal")
        ids = self.lmp.numpy.extract_atom("id")[:nlocal]
        return nlocal, np.asarray(ids, dtype=np.int64) - 1

    def _scatter(self, positions: np.ndarray) -> None:
        nlocal, idx = self._local_order()
        x = self.lmp.numpy.extract_atom("x")
        x[:nlocal, 0] = positions[idx, 0]
        x[:nlocal, 1] = positions[idx, 1]
        x[:nlocal, 2] = 0.0

    def _gather(self, name: str, n: int) -> np.ndarray:
        nlocal, idx = self._local_order()
        out = np.zeros((n, 3))
        out[idx] = self.lmp.numpy.extract_atom(name)[:nlocal]
        return out

    def _table_error(self, exc: LammpsError) -> LammpsError | None:
        """A clearer LammpsError for "bond outside its table", else None."""
        m = _TABLE_ERR_RE.search(exc.lammps_message or str(exc))
        if m is None or self.table_ranges is None:
            return None
        b = int(m.group(2)) - 1
        lo, hi = self.table_ranges[b]
        side = "shorter than" if m.group(1) == "<" else "longer than"
        lim = self.parameters.table_range
        return LammpsError(
            f"bond {b} has length {float(m.group(3)):.6g} µm, {side} its bond_style table "
            f"([{lo:.6g}, {hi:.6g}] µm; table_range = {lim[0]:g}..{lim[1]:g} x r_a, widened "
            "to 0.5..1.5 x the length at setup): LAMMPS cannot evaluate it. The LAMMPS "
            "instance was closed; the next call rebuilds the tables around the current "
            "lengths. Pass a wider table_range (e.g. (0.01, 10)) with more table_points, "
            "or use the exact plugin (needs a C++ compiler)",
            lammps_message=exc.lammps_message,
            fatal=exc.fatal,
        )

    def _run(self, command: str) -> None:
        try:
            self.lmp.command(command)
        except LammpsError as exc:
            better = self._table_error(exc)
            self.close()  # the next call rebuilds a clean instance
            if better is not None:
                raise better from exc
            raise

    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        super().calculate(atoms, properties, system_changes)
        atoms = self.atoms
        pos = atoms.get_positions()
        check_positions(pos)
        if self._ensure_setup(atoms):
            self._run("run 0 post no")  # already at these positions
        else:
            self._scatter(pos)
            self._run("run 1 pre no post no")
        energy = float(self.lmp.get_thermo("pe"))
        forces = self._gather("f", len(atoms))
        forces[:, 2] = 0.0
        self.results = {"energy": energy, "free_energy": energy, "forces": forces}

    # -- LAMMPS' own minimiser -------------------------------------------------------
    def minimize(
        self,
        atoms: Atoms,
        fmax: float = 1e-3,
        style: str = "cg",
        steps: int = 1_000_000,
        max_evaluations: int | None = None,
    ) -> MinimizeResult:
        """Relax *atoms* with LAMMPS' minimiser in one call; write the result back.

        Atoms held by ASE ``FixAtoms`` (e.g. the FA nodes after their
        prescribed displacement) are held in LAMMPS by ``fix setforce 0 0 0``.

        Parameters
        ----------
        atoms : ase.Atoms
            The network (positions updated in place).
        fmax : float
            Tolerance on the 2-norm of the global (free-node) force vector [nN]
            — LAMMPS' ``ftol``.
        style : {"cg", "fire"}
            ``cg``: conjugate gradient with ``min_modify line forcezero`` (the
            reference's settings); ``fire``: LAMMPS' FIRE.
        steps, max_evaluations : int
            Iteration and force-evaluation caps (default evaluations: 10 × steps).

        Returns
        -------
        MinimizeResult
        """
        if style not in _MIN_STYLES:
            raise ParameterError(f"style {style!r} is not known; valid: {', '.join(_MIN_STYLES)}")
        fmax = check_tolerance(fmax, "fmax")
        self.calculate(atoms, ["energy", "forces"])  # set up and sync positions
        fixed = fixed_dof_mask(atoms)
        if np.any(fixed.any(axis=1) != fixed.all(axis=1)):
            raise ParameterError(
                "LAMMPS minimize holds whole atoms only (FixAtoms), not FixCartesian"
            )
        held = np.flatnonzero(fixed.all(axis=1)) + 1
        maxeval = 10 * steps if max_evaluations is None else int(max_evaluations)
        cmds = ["unfix cellase_2d"]
        if held.size:
            cmds += [
                "group cellase_held id " + " ".join(map(str, held.tolist())),
                "fix cellase_hold cellase_held setforce 0.0 0.0 0.0",
            ]
        cmds += ["fix cellase_2d all enforce2d", f"min_style {style}"]
        if style == "cg":
            # forcezero can loop without end on the table's inconsistent energy (FACTS):
            # the table uses LAMMPS' default quadratic line search
            line = "forcezero" if self.bond_style_used == "plugin" else "quadratic"
            cmds.append(f"min_modify line {line}")
            if line == "quadratic":
                warnings.warn(
                    "LAMMPS CG on the bond_style table fallback stalls near 1 nN (its "
                    "interpolated energy is not consistent with its exact forces; measured in "
                    "benchmarks/lammps_table.py): use style='fire' (engine='lammps-fire') or "
                    "the Newton engine for tight tolerances",
                    RuntimeWarning,
                    stacklevel=2,
                )
        log = tempfile.NamedTemporaryFile(prefix="cellase-min-", suffix=".log", delete=False)
        log.close()
        t0 = time.perf_counter()
        try:
            self.lmp.commands_list(cmds)
            self.lmp.command(f'log "{log.name}"')
            step0 = int(self.lmp.get_thermo("step"))
            self._run(f"minimize 0.0 {float(fmax)!r} {int(steps)} {maxeval}")
            wall = time.perf_counter() - t0
            n_iter = int(self.lmp.get_thermo("step")) - step0
            self.lmp.command("log none")
            text = open(log.name, encoding="utf-8", errors="replace").read()
            cleanup = ["unfix cellase_2d"]
            if held.size:
                cleanup += ["unfix cellase_hold", "group cellase_held delete"]
            self.lmp.commands_list(cleanup + ["fix cellase_2d all enforce2d"])
        except LammpsError:
            self.close()
            raise
        finally:
            os.unlink(log.name)
        m = _EVALS_RE.search(text)
        stop = _STOP_RE.search(text)
        pos = self._gather("x", len(atoms))
        new = atoms.get_positions()
        new[:, :2] = pos[:, :2]
        atoms.set_positions(new, apply_constraint=False)
        self.calculate(atoms, ["energy", "forces"])
        free = ~fixed.all(axis=1)
        residual = float(np.linalg.norm(self.results["forces"][free, :2]))
        return MinimizeResult(
            n_iter=n_iter,
            n_evaluations=int(m.group(2)) if m else -1,
            residual=residual,
            stop_reason=stop.group(1).strip() if stop else "unknown",
            wall_time=wall,
        )
