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
import tempfile
import time
from dataclasses import dataclass

import numpy as np
from ase import Atoms
from ase.calculators.calculator import Calculator, all_changes

from .. import law
from ..errors import ParameterError
from ..optimize import fixed_dof_mask
from ..topology import TOPOLOGY_KEY, Bonds, get_bonds, get_topology
from .lammps_runtime import PLUGIN_STYLE, LammpsError, load_lammps, load_plugin, new_lammps

__all__ = ["LammpsCalculator", "MinimizeResult"]

_MIN_STYLES = ("cg", "fire")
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


class LammpsCalculator(Calculator):
    """Energy and forces of a fibre network from LAMMPS, and LAMMPS' own minimiser.

    Parameters
    ----------
    activated : bool
        Use the bonds' activation (``r_a = a r0``); False uses ``r0``.
    convention : {"force-strain", "printed"}, optional
        Energy convention; default: the Atoms' ``info["cellase_convention"]``.

    Notes
    -----
    Needs the ``bilinear/cellase`` bond-style plugin, compiled on first use
    with the system C++ compiler (:mod:`cellase.calculators.lammps_runtime`);
    without a compiler this calculator raises
    :class:`~cellase.calculators.lammps_runtime.LammpsError`. A LAMMPS error
    during a call is raised as ``LammpsError`` with LAMMPS' message; the
    instance is then closed and the next call rebuilds it.
    """

    implemented_properties = ["energy", "free_energy", "forces"]
    default_parameters = {"activated": True, "convention": None}
    nolabel = True

    def __init__(self, activated: bool = True, convention: str | None = None, **kwargs):
        if convention is not None:
            law.check_convention(convention)
        super().__init__(activated=activated, convention=convention, **kwargs)
        self.lmp = None
        self._key = None
        self._topology_used = None
        self.n_setups = 0

    # -- lifecycle ---------------------------------------------------------------
    def close(self) -> None:
        """Close the LAMMPS instance (a later call opens a new one)."""
        if self.lmp is not None:
            try:
                self.lmp.close()
            finally:
                self.lmp = None
                self._key = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

    def check_state(self, atoms: Atoms, tol: float = 1e-15) -> list[str]:
        changes = super().check_state(atoms, tol)
        if atoms.info.get(TOPOLOGY_KEY) is not self._topology_used:
            changes.append("topology")
        return changes

    def convention_for(self, atoms: Atoms) -> str:
        """The energy convention used for *atoms*."""
        conv = self.parameters.convention or atoms.info.get("cellase_convention", "force-strain")
        return law.check_convention(conv)

    def _setup_key(self, atoms: Atoms):
        return (
            id(get_topology(atoms)),
            atoms.arrays["node_id"].tobytes(),
            self.convention_for(atoms),
            bool(self.parameters.activated),
        )

    def _ensure_setup(self, atoms: Atoms) -> None:
        key = self._setup_key(atoms)
        if self.lmp is not None and key == self._key:
            return
        self.close()
        bonds = get_bonds(atoms)
        self._build(atoms, bonds)
        self._key = key
        self._topology_used = atoms.info.get(TOPOLOGY_KEY)

    def _build(self, atoms: Atoms, bonds: Bonds) -> None:
        load_lammps()
        lmp = new_lammps()
        if not load_plugin(lmp):
            from .lammps_runtime import plugin_status

            lmp.close()
            st = plugin_status()
            raise LammpsError(
                f"the LAMMPS bond style {PLUGIN_STYLE} is not available "
                f"({st.get('state')}: {st.get('reason')}); it needs a C++ compiler (g++)"
            )
        n, m = len(atoms), len(bonds)
        if m == 0:
            lmp.close()
            raise ParameterError("the network has no bonds: nothing for LAMMPS to compute")
        pos = atoms.get_positions()
        r_a = bonds.r_a(self.parameters.activated)
        lo = (pos[:, :2].min(axis=0) - 1.0).tolist()  # plain floats: repr must be a number
        hi = (pos[:, :2].max(axis=0) + 1.0).tolist()
        degree = np.bincount(np.r_[bonds.i, bonds.j], minlength=n).max()
        try:
            lmp.commands_string(
                "units lj\ndimension 2\nboundary s s p\natom_style bond\n"
                "atom_modify map array sort 0 0\n"
                f"region box block {lo[0]!r} {hi[0]!r} {lo[1]!r} {hi[1]!r} -0.5 0.5\n"
                f"create_box 1 box bond/types {m} extra/bond/per/atom {int(degree) + 1}\n"
                "mass 1 1.0\n"
                f"bond_style {PLUGIN_STYLE} {self.convention_for(atoms)}\n"
            )
            ids = np.arange(1, n + 1, dtype=np.int64)
            xyz = np.c_[pos[:, :2], np.zeros(n)].ravel()
            lmp.create_atoms(n, ids.tolist(), [1] * n, xyz.tolist())
            if lmp.get_natoms() != n:
                raise LammpsError(f"LAMMPS created {lmp.get_natoms()} of {n} atoms")
            lmp.commands_list(
                [
                    f"bond_coeff {t + 1} {ra!r} {kt!r} {kc!r}"
                    for t, (ra, kt, kc) in enumerate(
                        zip(r_a.tolist(), bonds.k_t.tolist(), bonds.k_c.tolist(), strict=True)
                    )
                ]
            )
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
            raise
        self.lmp = lmp
        self.n_setups += 1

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

    def _run(self, command: str) -> None:
        try:
            self.lmp.command(command)
        except LammpsError:
            self.close()  # the next call rebuilds a clean instance
            raise

    def calculate(self, atoms=None, properties=("energy",), system_changes=all_changes):
        super().calculate(atoms, properties, system_changes)
        atoms = self.atoms
        fresh = self.lmp is None or self._key != self._setup_key(atoms)
        self._ensure_setup(atoms)
        pos = atoms.get_positions()
        if fresh:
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
        if not fmax > 0:
            raise ParameterError(f"fmax = {fmax!r} must be a positive force [nN]")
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
            cmds.append("min_modify line forcezero")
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
