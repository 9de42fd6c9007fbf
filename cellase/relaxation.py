"""The cell boundary value problem (SPEC §4): activate, displace the FAs, relax."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field
from os import PathLike

import numpy as np
from ase import Atoms
from ase.constraints import FixAtoms
from numpy.typing import NDArray

from .calculators import NetworkCalculator
from .checks import check_tolerance
from .errors import ConvergenceError, ParameterError, TopologyError
from .loading import Prestretch, as_prestretch
from .optimize import Newton
from .topology import get_topology

__all__ = [
    "DEFAULT_ENGINE",
    "ENGINES",
    "RelaxResult",
    "ase_optimizer",
    "fa_stretch",
    "prepare",
    "relax",
]

#: Engines accepted by :func:`relax` ("auto" resolves to :data:`DEFAULT_ENGINE`).
ENGINES: tuple[str, ...] = (
    "auto",
    "newton",
    "fire",
    "lbfgs",
    "lammps",
    "lammps-fire",
    "lammps-mpi",
)

#: The fastest engine measured, for single cells and monolayers alike
#: (``benchmarks/README.md``): Newton with local refinement.
DEFAULT_ENGINE = "newton"


def ase_optimizer(engine: str):
    """The ASE optimiser class behind a :func:`relax` engine name ("fire" or "lbfgs").

    "lbfgs" is ASE's ``LBFGSLineSearch``: plain ``LBFGS`` (no line search)
    raises the energy and diverges on cell networks (measured in
    ``benchmarks/``), while the line-search variant converges.
    """
    from ase.optimize import FIRE, LBFGSLineSearch

    table = {"fire": FIRE, "lbfgs": LBFGSLineSearch}
    if engine not in table:
        raise ParameterError(f"no ASE optimiser for engine {engine!r}; valid: {sorted(table)}")
    return table[engine]


@dataclass
class RelaxResult:
    """Outcome of :func:`relax`.

    Attributes
    ----------
    atoms : ase.Atoms
        The relaxed network (a copy; the input is untouched), with its
        calculator attached and the FA nodes held by ``FixAtoms``.
    fa_indices : ndarray of int
        Atom indices of the FA nodes (row order of ``fa_forces``).
    fa_forces : ndarray, shape (n_FA, 2)
        Force the network exerts on each FA node [nN] (the pull that the
        substrate must resist; minus the support reaction). Sums to zero
        net force and torque at equilibrium.
    residual : float
        2-norm of the forces on all free nodes [nN].
    n_iter : int
        Optimiser iterations.
    wall_time : float
        Seconds spent relaxing.
    converged : bool
        ``residual < fmax``.
    energy : float
        Network energy at the minimum [nN·µm].
    area_strain : float
        The substrate area strain of the load case.
    engine : str
        The engine used ("auto" resolved).
    edge_indices : ndarray of int
        Atom indices of the domain-edge nodes held with ``fixed_edge=True``
        (empty otherwise).
    edge_forces : ndarray, shape (n_edge, 2)
        Force the network exerts on each of them [nN]; with ``fa_forces`` it
        sums to zero.
    load : Prestretch
        The load case (:mod:`cellase.loading`: equibiaxial or uniaxial).
    """

    atoms: Atoms
    fa_indices: NDArray
    fa_forces: NDArray
    residual: float
    n_iter: int
    wall_time: float
    converged: bool
    energy: float
    area_strain: float
    engine: str
    edge_indices: NDArray = field(default_factory=lambda: np.empty(0, dtype=np.int64))
    edge_forces: NDArray = field(default_factory=lambda: np.empty((0, 2)))
    load: Prestretch = field(default_factory=Prestretch)

    def __repr__(self) -> str:
        return (
            f"RelaxResult(engine={self.engine!r}, area_strain={self.area_strain:g}, "
            f"n_fa={len(self.fa_indices)}, residual={self.residual:.3e} nN, "
            f"n_iter={self.n_iter}, wall_time={self.wall_time:.3f} s, "
            f"converged={self.converged})"
        )

    @property
    def mean_fa_force(self) -> float:
        """Mean FA force magnitude [nN]."""
        return float(np.mean(np.linalg.norm(self.fa_forces, axis=1)))


def fa_stretch(area_strain: float) -> float:
    """Linear stretch ``√(1 + ε_A)`` of an equibiaxial area strain ε_A."""
    return as_prestretch(area_strain).stretch


def prepare(
    atoms: Atoms, area_strain: float | Prestretch = 0.0, fixed_edge: bool = False
) -> Atoms:
    """The initial state of the cell problem, as a new Atoms.

    Every node is mapped affinely from its reference position X to
    ``√(1 + ε_A) X`` (a uniaxial :class:`~cellase.loading.Prestretch`:
    ``diag(λ_x, λ_y) X``) — the substrate stretch about the origin of
    the cell's frame (the generators put the membrane polygon's area centroid,
    or a monolayer's domain centre, at the origin) — so the FA nodes carry
    their prescribed displacement ``u₀ = (√(1 + ε_A) − 1) X`` (SPEC §4), and
    they are held there by ``FixAtoms``. Activation is switched on by the
    calculator attached (:class:`~cellase.calculators.NetworkCalculator`
    with ``activated=True``).

    Parameters
    ----------
    atoms : ase.Atoms
        A cell or monolayer network (not modified).
    area_strain : float or Prestretch
        Equibiaxial substrate area strain ε_A (> -1), or a load case of
        :mod:`cellase.loading` (e.g. ``Prestretch(uniaxial=0.2)``).
    fixed_edge : bool
        Monolayers: also hold the membrane nodes on the domain boundary
        (``atoms.arrays["domain_edge"]``) at their stretched positions, as if
        the monolayer continued beyond the domain.
    """
    stretches = np.asarray(as_prestretch(area_strain).stretches)
    get_topology(atoms)  # raises a clear error for Atoms without bonds
    if "fa" not in atoms.arrays or not np.any(atoms.arrays["fa"]):
        raise TopologyError("the network has no FA nodes (atoms.arrays['fa']): nothing holds it")
    held = np.asarray(atoms.arrays["fa"], bool)
    if fixed_edge:
        if "domain_edge" not in atoms.arrays:
            raise TopologyError(
                "fixed_edge=True needs the domain-edge nodes of a monolayer "
                "(atoms.arrays['domain_edge'], from cellase.build.monolayer)"
            )
        held = held | np.asarray(atoms.arrays["domain_edge"], bool)
    out = atoms.copy()
    ref = np.asarray(out.arrays["reference"], float)
    out.set_constraint()
    pos = ref.copy()
    pos[:, :2] *= stretches
    out.set_positions(pos, apply_constraint=False)
    out.set_constraint(FixAtoms(mask=held))
    return out


def _free_residual(atoms: Atoms) -> float:
    return float(np.linalg.norm(atoms.get_forces()[:, :2]))


def relax(
    atoms: Atoms,
    area_strain: float = 0.0,
    engine: str = "auto",
    fmax: float = 1e-3,
    steps: int | None = None,
    *,
    fixed_edge: bool = False,
    ranks: int = 2,
    trajectory: str | PathLike | None = None,
    trajectory_interval: int = 10,
    convention: str | None = None,
    logfile: str | None = None,
    raise_on_failure: bool = False,
    warn: bool = True,
) -> RelaxResult:
    """Relax an activated cell network on prescribed FA displacements.

    Parameters
    ----------
    atoms : ase.Atoms
        A network from :mod:`cellase.build` (not modified).
    area_strain : float or Prestretch
        Equibiaxial substrate area strain ε_A: 0.0 or 0.1 in SPEC §4 (any
        value > -1). FAs are displaced by ``(√(1 + ε_A) − 1) X`` about the
        origin of the cell's frame (see :func:`prepare`). A
        :class:`~cellase.loading.Prestretch` for other load cases
        (``Prestretch(uniaxial=0.2)``).
    engine : {"auto", "newton", "fire", "lbfgs", "lammps", "lammps-fire", "lammps-mpi"}
        ``"auto"`` (default): the fastest engine measured,
        :data:`DEFAULT_ENGINE`, for cells and monolayers.
        ``"newton"``: :class:`cellase.optimize.Newton` (exact, fast; with
        local refinement of the last slowly converging patches).
        ``"lammps"``, ``"lammps-fire"``: LAMMPS' own minimiser in one call
        (CG with ``min_modify line forcezero`` — the reference's settings — or
        FIRE; FAs held by ``fix setforce 0 0 0``) through
        :class:`~cellase.calculators.LammpsCalculator`.
        ``"fire"``, ``"lbfgs"``: ASE's optimisers on the same calculator
        (:func:`ase_optimizer`: FIRE, LBFGSLineSearch).
        ``"lammps-mpi"``: LAMMPS CG under ``mpiexec -n ranks``
        (:func:`cellase.calculators.lammps_mpi.minimize_mpi`), the path for
        monolayers beyond one machine; the result is evaluated with the NumPy
        calculator.
    fmax : float
        Tolerance on the 2-norm of the forces on all free nodes [nN], finite
        and > 0 (a NumPy float is taken as the Python number)
        (stricter than ASE's largest-atom-force criterion; LAMMPS' ``ftol``).
        The default 1e-3 nN is the reference's 1 pN.
    steps : int, optional
        Iteration cap (default 1000 for Newton, 10⁵ for FIRE/LBFGS, 10⁶ for LAMMPS).
    fixed_edge : bool
        Monolayers: also hold the nodes on the domain boundary (see
        :func:`prepare`).
    ranks : int
        MPI ranks of ``engine="lammps-mpi"`` (default 2).
    trajectory : str or path, optional
        Write the relaxation as ``<stem>.data`` (LAMMPS data: topology, bond
        types by fibre class) + ``<stem>.dcd`` (frames), which MDAnalysis
        reads together (:func:`cellase.io.read_trajectory`): the start, every
        *trajectory_interval*-th optimiser step and the minimum. The LAMMPS
        engines run their minimiser in one call: start and minimum only.
    trajectory_interval : int
        Optimiser steps between frames (default 10).
    convention : {"force-strain", "printed"}, optional
        Energy convention; default: the network's own.
    logfile : str, optional
        Optimiser log ("-" for stdout).
    raise_on_failure : bool
        Raise :class:`~cellase.errors.ConvergenceError` instead of warning
        when ``fmax`` is not reached.
    warn : bool
        Warn (``RuntimeWarning``) when ``fmax`` is not reached; ``False`` for
        a caller that checks ``converged`` itself.

    Returns
    -------
    RelaxResult

    Examples
    --------
    >>> import numpy as np, cellase
    >>> cell = cellase.build.endothelial_cell(seed=3)
    >>> res = cellase.relax(cell, area_strain=0.1, fmax=1e-9)
    >>> res.converged, bool(np.abs(res.fa_forces.sum(axis=0)).max() < 1e-8)  # ≈ −Σ f_free
    (True, True)
    """
    if engine not in ENGINES:
        raise ParameterError(f"engine {engine!r} is not known; valid: {', '.join(ENGINES)}")
    fmax = check_tolerance(fmax, "fmax")  # finite (inf would "converge" at any residual)
    engine = DEFAULT_ENGINE if engine == "auto" else engine
    load = as_prestretch(area_strain)
    work = prepare(atoms, load, fixed_edge=fixed_edge)
    if engine in ("lammps", "lammps-fire"):
        from .calculators import LammpsCalculator

        work.calc = LammpsCalculator(activated=True, convention=convention)
    else:
        work.calc = NetworkCalculator(activated=True, convention=convention)

    writer = None
    if trajectory is not None:
        from .io import TrajectoryWriter

        writer = TrajectoryWriter(trajectory, work, interval=trajectory_interval)
    t0 = time.perf_counter()
    if engine.startswith("lammps") and writer is not None:
        writer.write(step=0)
    if engine == "lammps-mpi":
        from .calculators.lammps_mpi import minimize_mpi

        cap = 10**6 if steps is None else steps
        stats = minimize_mpi(work, ranks=ranks, fmax=fmax, steps=cap, convention=convention)
        work.set_positions(stats.atoms.positions, apply_constraint=False)
        n_iter = stats.n_iter
    elif engine.startswith("lammps"):
        cap = 10**6 if steps is None else steps
        stats = work.calc.minimize(
            work, fmax=fmax, style="fire" if engine == "lammps-fire" else "cg", steps=cap
        )
        n_iter = stats.n_iter
    elif engine == "newton":
        opt = Newton(work, logfile=logfile, norm="l2")
        if writer is not None:
            writer.attach(opt)
        opt.run(fmax=fmax, steps=1000 if steps is None else steps)
        n_iter = opt.nsteps
    else:
        opt = ase_optimizer(engine)(work, logfile=logfile)
        # same stopping test as Newton: the 2-norm of the (constrained) gradient ASE has
        # already computed, i.e. of the free-node forces
        opt.gradient_converged = lambda g: bool(np.linalg.norm(g) < fmax)
        if writer is not None:
            writer.attach(opt)
        opt.run(fmax=fmax, steps=10**5 if steps is None else steps)
        n_iter = opt.nsteps
    wall = time.perf_counter() - t0
    if writer is not None:
        writer.finish(work, step=int(n_iter))

    residual = _free_residual(work)
    converged = residual < fmax
    if not converged:
        msg = (
            f"relax(engine={engine!r}) stopped after {n_iter} iterations at a residual of "
            f"{residual:.3e} nN > fmax = {fmax:g} nN"
        )
        if raise_on_failure:
            raise ConvergenceError(msg)
        if warn:
            warnings.warn(msg, RuntimeWarning, stacklevel=2)
    fa_idx = np.flatnonzero(work.arrays["fa"])
    edge_idx = np.empty(0, dtype=np.int64)
    if fixed_edge:
        edge_idx = np.flatnonzero(work.arrays["domain_edge"] & ~work.arrays["fa"])
    forces = work.get_forces(apply_constraint=False)[:, :2]
    return RelaxResult(
        atoms=work,
        fa_indices=fa_idx,
        fa_forces=forces[fa_idx].copy(),
        residual=residual,
        n_iter=int(n_iter),
        wall_time=wall,
        converged=converged,
        energy=float(work.get_potential_energy()),
        area_strain=load.area_strain,
        engine=engine,
        edge_indices=edge_idx,
        edge_forces=forces[edge_idx].copy(),
        load=load,
    )
