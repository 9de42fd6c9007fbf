r"""Cell on a deformable substrate (SPEC §6): the FA force balance, two ways.

At every focal adhesion k the force of the cell network on the FA node,
``f_C(k)``, and the force of the substrate on it, ``f_S(k)``, must balance at
a common FA displacement u(k):

.. math::

    R(k) = f_S(k) + f_C(k) = 0, \qquad
    R_\text{cell} = \sqrt{\textstyle\sum_k |R(k)|^2}\ \text{[nN]}.

``u(k)`` is measured from the FA's position on the pre-stretched, cell-free
substrate, ``√(1 + ε_A) X`` (SPEC §4: the FAs start there), so the 0 % and
10 % load cases differ only in where the FAs start and in the substrate's
state (:mod:`cellase.substrate`).

``method="monolithic"``
    The equilibrium is the minimum of the network energy plus the
    substrate's energy in the FA displacements, over all node positions with
    the FAs free. :class:`cellase.optimize.Newton` minimises it with the
    network's sparse Hessian plus the substrate's dense condensed FA
    stiffness in the FA rows (``SumCalculator`` of
    :class:`~cellase.calculators.NetworkCalculator` and
    :class:`~cellase.substrate.SubstrateCalculator`), each coupled step
    followed by a relaxation of the interior with the FAs held (the
    network's own Newton with its local refinement, to
    :data:`INTERIOR_ETA` × the FA residual). Both lower the same total energy
    (block descent), so the minimum is the monolithic one; but the slow,
    local buckling of the soft membrane is relaxed with the network's cheap
    factorisations instead of costing a factorisation with the dense FA block
    per step: 5–10 coupled steps instead of 26–120 (``benchmarks/README.md``,
    "Interactive speed"). A nonlinear substrate
    (the neo-Hookean :class:`~cellase.substrate.FEBlock`) is replaced by its
    quadratic model about the current FA displacements (force and tangent
    there), the coupled problem is solved with it, and the substrate is
    re-linearised at the new FA displacements until ``R_cell < tol`` — Newton's
    method on the FA balance, one outer iteration per nonlinear substrate
    solve.
``method="krylov"``
    The same equilibrium for monolayers, without the dense FA block: the
    substrate's compliance applied matrix-free and Newton's steps solved by
    GMRES on the FA loads (:mod:`cellase.coupling_krylov`); a HalfSpace or
    Layer only. ``method="auto"`` (the default) takes it from
    :data:`~cellase.coupling_krylov.KRYLOV_MIN_FA` FAs on, "monolithic"
    below.
``method="lm"``
    The reference's staggered scheme: relax the cell with its FAs held at
    ``λX + u``, evaluate the substrate at u, and update each FA by a damped
    Gauss–Newton (Levenberg–Marquardt) step with its own 2 × 2 Jacobian
    ``J_k = ∂R(k)/∂u(k)``, cross terms between FAs neglected.
    ``jacobian="fd"`` (as the reference): finite differences, each FA moved
    alone by δ along x and along y and the cell relaxed again (2 n_FA warm
    started relaxations per iteration); the substrate's part is the FA's
    diagonal block of its stiffness — exact for the linear models, the
    tangent (the δ → 0 limit) for the neo-Hookean block, whose finite
    differences would cost 2 n_FA nonlinear solves. ``jacobian="tangent"``
    takes the cell's part from the diagonal blocks of the condensed cell
    stiffness too (one factorisation of the network Hessian; the δ → 0
    limit of the same differences, and far cheaper). Both are computed at
    the current state, every iteration.

    The reference took the full per-FA step (``search="none"``): its
    cross terms are large (FAs ~1 µm apart share the substrate, SFs join FA
    pairs), so it oscillates and leaves a median 14–26 % (up to 50 %) of the
    initial R_cell after 10 iterations on the default cells, where the
    reference reported 5–7 %; ``"subspace"`` leaves 2–4 % (at most 6.9 %).
    ``search="subspace"`` (default) keeps what makes the scheme — one cell
    relaxation per iteration, each FA's step from its own 2 × 2 block and
    residual, no FA–FA terms in it — and chooses only a few scalars: the step
    is ``s = a d + b R + c J_k R + β s_prev`` per FA (d the LM step
    ``−(JᵀJ + μ)⁻¹ Jᵀ R`` of the FA, s_prev the previous step), with
    (a, b, c, β) minimising the tangent model ``|R + J s|`` of R_cell, J the
    full Jacobian ``−(K_S + K_C)`` (condensed cell stiffness plus the
    substrate's, cross terms included: they enter only these four numbers;
    the tangent model also with ``jacobian="fd"``, which sets only the
    per-FA blocks).
    The momentum term makes it a conjugate-residual-like iteration with the
    per-FA blocks as preconditioner; the two extra per-FA directions let the search
    weight stiff and soft FAs differently (``R`` against ``J_k⁻¹ R``).
    ``"two-term"`` uses (a d + β s_prev) only and ``"line"`` the optimal
    scalar step a d alone. A step that does not lower R_cell is rejected
    (the state before it restored, no relaxation needed) and replaced by the
    optimal step along d, then by that halved, each trial one more
    relaxation (``extra["rejected_steps"]``), so R_cell decreases strictly;
    if no trial of an iteration lowers it (R_cell at the noise of the
    relaxations) the LM loop ends there (``extra["stalled"]``). Measured in
    ``benchmarks/lm.py`` (``benchmarks/README.md``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from ase import Atoms
from ase.calculators.mixing import SumCalculator
from ase.constraints import FixAtoms
from numpy.typing import ArrayLike, NDArray

from .calculators import NetworkCalculator
from .checks import check_tolerance
from .coupling_krylov import KRYLOV_MIN_FA, krylov_coupled
from .errors import ConvergenceError, ParameterError, TopologyError
from .linalg import factorize
from .loading import Prestretch, as_prestretch
from .optimize import CHOLMOD_MODE, Newton
from .relaxation import RelaxResult, relax
from .substrate.analytic import HalfSpace, Layer
from .substrate.base import BoundSubstrate, SubstrateModel, first_moment
from .substrate.calculator import SubstrateCalculator
from .substrate.linearized import LinearizedSubstrate
from .substrate.mesh import MeshSubstrate

__all__ = ["LM_SEARCHES", "METHODS", "CoupledResult", "LinearizedSubstrate", "couple"]

#: Methods of :func:`couple` ("auto": "krylov" from :data:`KRYLOV_MIN_FA` FAs on a HalfSpace
#: or Layer, else "monolithic").
METHODS = ("auto", "monolithic", "lm", "krylov")

#: Step searches of ``couple(method="lm")`` (the first is the default; module docstring).
LM_SEARCHES = ("subspace", "two-term", "line", "none")


@dataclass
class CoupledResult:
    """Outcome of :func:`couple`.

    Attributes
    ----------
    atoms : ase.Atoms
        The relaxed network on the deformed substrate (FA nodes at
        ``λ X + u``), with a :class:`~cellase.calculators.NetworkCalculator`.
    substrate : BoundSubstrate
        The substrate bound to the FAs (its ``surface_displacement`` gives
        the field for TFM; :meth:`surface_displacement` here applies it to
        this state).
    fa_indices : ndarray of int
        Atom indices of the FA nodes (row order of the FA arrays).
    fa_displacements : ndarray, shape (n_FA, 2)
        u(k) [µm], from the pre-stretched position λ X.
    fa_forces_cell : ndarray, shape (n_FA, 2)
        f_C(k): the force of the network on each FA node [nN] — the traction
        force the cell transmits to the substrate.
    fa_forces_substrate : ndarray, shape (n_FA, 2)
        f_S(k): the force of the substrate on each FA node [nN].
    R_cell : float
        ``sqrt(Σ |f_S + f_C|²)`` [nN].
    history : list of float
        R_cell after each iteration; the first entry is the start, the cell
        relaxed with its FAs held at λ X (the uncoupled cell problem, whose
        FA forces the substrate has not yet answered). Monolithic: per
        Newton step (per outer iteration for a nonlinear substrate); LM: per
        LM iteration.
    residual_network : float
        2-norm of the forces on the non-FA nodes [nN] (the cell's own
        equilibrium).
    iterations : int
    wall_time : float
        Seconds.
    converged : bool
        ``R_cell < tol`` and the network in equilibrium to tol.
    method : str
    area_strain : float
    energy_cell, energy_substrate : float
        Network and substrate energies [nN·µm].
    damping : float
        LM: the damping used (0 for monolithic).
    history_time : list of float
        Seconds since the call began at each history entry (the set-up —
        the rigid relaxation and binding the substrate — comes first).
    load : Prestretch
        The load case (:mod:`cellase.loading`); ``area_strain`` is its area strain.
    start : RelaxResult
        The uncoupled start (the cell relaxed on its FAs held at λX), to pass
        as ``couple(..., start=)`` for another method on the same cell and
        load case.
    extra : dict
        Method details: ``inner_newton_steps`` of the nonlinear monolithic
        path; for LM ``jacobian``, ``search``, ``relaxations`` (cell
        relaxations with the FAs held, the start's included: one per
        iteration plus ``rejected_steps`` plus, for ``jacobian="fd"``,
        2 n_FA per iteration), ``rejected_steps`` and ``stalled``.
    """

    atoms: Atoms
    substrate: BoundSubstrate
    fa_indices: NDArray
    fa_displacements: NDArray
    fa_forces_cell: NDArray
    fa_forces_substrate: NDArray
    R_cell: float
    history: list[float]
    residual_network: float
    iterations: int
    wall_time: float
    converged: bool
    method: str
    area_strain: float
    energy_cell: float
    energy_substrate: float
    damping: float = 0.0
    history_time: list[float] = field(default_factory=list)
    extra: dict = field(default_factory=dict)
    start: RelaxResult | None = field(default=None, repr=False)
    load: Prestretch = field(default_factory=Prestretch)

    def __repr__(self) -> str:
        return (
            f"CoupledResult(method={self.method!r}, area_strain={self.area_strain:g}, "
            f"n_fa={len(self.fa_indices)}, R_cell={self.R_cell:.3e} nN, "
            f"iterations={self.iterations}, wall_time={self.wall_time:.2f} s, "
            f"converged={self.converged})"
        )

    @property
    def residuals(self) -> NDArray[np.float64]:
        """R(k) = f_S(k) + f_C(k) per FA (n_FA, 2) [nN]."""
        return self.fa_forces_substrate + self.fa_forces_cell

    @property
    def fa_force_magnitudes(self) -> NDArray[np.float64]:
        """|f_C(k)| per FA [nN] (the traction forces)."""
        return np.linalg.norm(self.fa_forces_cell, axis=1)

    @property
    def mean_fa_force(self) -> float:
        """Mean traction force per FA [nN]."""
        return float(self.fa_force_magnitudes.mean())

    def fa_force_histogram(self, bins: int | ArrayLike = 20, range=None):
        """``np.histogram`` of the FA force magnitudes [nN]: (counts, bin edges)."""
        return np.histogram(self.fa_force_magnitudes, bins=bins, range=range)

    @property
    def strain_energy(self) -> float:
        """Elastic energy the cell has put into the substrate [nN·µm = fJ]."""
        return self.energy_substrate

    @property
    def dipole_moment(self) -> NDArray[np.float64]:
        """First moment of the traction forces ``M_ij = Σ_k x_i(k) f_j(k)`` [nN·µm].

        ``x`` the FA position relative to the FA centroid, ``f`` the force
        the cell applies to the substrate (f_C). For forces in balance it
        does not depend on the origin. The one definition is
        :func:`cellase.substrate.base.first_moment` (shared with TFM's
        :attr:`~cellase.tfm.fttc.TractionField.dipole_moment`).
        """
        return first_moment(self.atoms.positions[self.fa_indices, :2], self.fa_forces_cell)

    @property
    def contractile_moment(self) -> float:
        """``−tr M`` [nN·µm]: positive for a cell that pulls its FAs inwards."""
        return float(-np.trace(self.dipole_moment))

    def surface_displacement(self, points: ArrayLike, include_prestretch: bool = False):
        """Substrate surface displacement [µm] at reference points (..., 2) in this state."""
        return self.substrate.surface_displacement(
            points, u=self.fa_displacements, include_prestretch=include_prestretch
        )


# -- helpers ---------------------------------------------------------------------------------


class _Trace(list):
    """R_cell history that also stamps each entry with ``time.perf_counter()``."""

    def __init__(self):
        super().__init__()
        self.times: list[float] = []

    def append(self, value):
        super().append(value)
        self.times.append(time.perf_counter())


def _bind(
    cell: Atoms, substrate, area_strain: float, orientations, rigid_forces
) -> BoundSubstrate:
    fa = np.flatnonzero(cell.arrays["fa"])
    ref = np.asarray(cell.arrays["reference"], float)[fa, :2]
    if isinstance(substrate, BoundSubstrate):
        if substrate.n_fa != len(fa) or not np.allclose(substrate.positions, ref):
            raise ParameterError(
                f"the bound substrate has {substrate.n_fa} FAs at other positions than the "
                f"cell's {len(fa)} FA nodes; pass the model (e.g. Layer()) to bind it here"
            )
        if as_prestretch(area_strain).key != substrate.prestretch.key:
            raise ParameterError(
                f"area_strain = {area_strain!r} differs from the bound substrate's "
                f"({substrate.prestretch.label})"
            )
        return substrate
    if not isinstance(substrate, SubstrateModel):
        raise ParameterError(
            "substrate must be a cellase.substrate model (HalfSpace(), Layer(), FEBlock()) "
            f"or a bound substrate, not {type(substrate).__name__}"
        )
    return substrate.bind(ref, _orientations(orientations, rigid_forces), area_strain)


def _orientations(orientations, rigid_forces):
    """The ``orientations`` argument of :func:`couple` resolved ("forces": the rigid FA forces)."""
    if isinstance(orientations, str):
        if orientations != "forces":
            raise ParameterError(
                f"orientations = {orientations!r}; expected 'forces', None (towards the FA "
                "centroid) or (n_FA,) angles / (n_FA, 2) vectors"
            )
        return rigid_forces
    return orientations


def _bind_mesh(cell: Atoms, substrate, area_strain: float, orientations, rigid_forces):
    """The substrate of ``method="krylov"``: a :class:`MeshSubstrate` (matrix-free)."""
    if isinstance(substrate, MeshSubstrate):
        return _bind(cell, substrate, area_strain, orientations, rigid_forces)
    fa = np.flatnonzero(cell.arrays["fa"])
    ref = np.asarray(cell.arrays["reference"], float)[fa, :2]
    return MeshSubstrate(substrate, ref, _orientations(orientations, rigid_forces), area_strain)


def _open_log(logfile):
    """A file object for a log name ("-": stdout) or a file object, or None."""
    if logfile is None or hasattr(logfile, "write"):
        return logfile
    if logfile == "-":
        import sys

        return sys.stdout
    return open(logfile, "a")  # noqa: SIM115 - closed with the process, as ASE's logfiles


def _check_start(start, cell: Atoms, area_strain: float) -> RelaxResult:
    """A given uncoupled start, checked against the cell and the load case."""
    if not isinstance(start, RelaxResult):
        raise ParameterError(
            "start must be the RelaxResult of relax(cell, area_strain), "
            f"not {type(start).__name__}"
        )
    fa = np.flatnonzero(cell.arrays["fa"])
    same = len(start.atoms) == len(cell) and np.array_equal(start.fa_indices, fa)
    if not same or not np.array_equal(start.atoms.arrays["reference"], cell.arrays["reference"]):
        raise ParameterError(
            f"start relaxes another network ({len(start.atoms)} nodes, {len(start.fa_indices)} "
            f"FAs) than the cell ({len(cell)} nodes, {len(fa)} FAs)"
        )
    if start.load.key != as_prestretch(area_strain).key:
        raise ParameterError(
            f"start was relaxed at {start.load.label}, not {as_prestretch(area_strain).label}"
        )
    return start


def _fa_forces(net: NetworkCalculator, atoms: Atoms, fa: NDArray) -> tuple[NDArray, float, float]:
    """(f_C at the FAs, residual of the other nodes, network energy)."""
    net.calculate(atoms, ["energy", "forces"], ["positions"])
    f = net.results["forces"][:, :2]
    other = np.ones(len(atoms), bool)
    other[fa] = False
    return f[fa].copy(), float(np.linalg.norm(f[other])), float(net.results["energy"])


def _result(work, sub, fa, method, area_strain, history, its, t0, tol, damping=0.0, **extra):
    u = work.positions[fa, :2] - sub.reference_positions
    net = NetworkCalculator(activated=True)
    f_c, res_net, e_c = _fa_forces(net, work, fa)
    f_s = sub.forces(u)
    r_cell = float(np.linalg.norm(f_s + f_c))
    out = work.copy()
    out.set_constraint(FixAtoms(indices=fa))
    out.calc = NetworkCalculator(activated=True)
    return CoupledResult(
        atoms=out,
        substrate=sub,
        fa_indices=fa,
        fa_displacements=u,
        fa_forces_cell=f_c,
        fa_forces_substrate=f_s,
        R_cell=r_cell,
        history=list(history),
        history_time=[t - t0 for t in getattr(history, "times", [])],
        residual_network=res_net,
        iterations=its,
        wall_time=time.perf_counter() - t0,
        converged=bool(r_cell < tol and res_net < tol),
        method=method,
        area_strain=as_prestretch(area_strain).area_strain,
        load=as_prestretch(area_strain),
        energy_cell=e_c,
        energy_substrate=float(sub.energy(u)),
        damping=damping,
        extra=extra,
    )


# -- monolithic ------------------------------------------------------------------------------


#: The interior relaxations of the monolithic solve (FAs held) stop at this fraction of
#: the FA residual left by the coupled step before them (module docstring).
INTERIOR_ETA = 0.1


def _monolithic_inner(work, sub, fa, tol, steps, history, logfile) -> tuple[int, int]:
    """Newton on network + (linear) substrate; R_cell appended to history per coupled step.

    Each coupled Newton step (the network's sparse Hessian plus the dense FA
    block) is followed by a relaxation of the interior with the FAs held
    (the network's own Newton, with its local refinement) to
    :data:`INTERIOR_ETA` times the FA residual: both lower the total energy,
    and the interior, where the slow buckling of the soft membrane lives, no
    longer costs a factorisation with the dense block per step. Returns
    (coupled steps, interior Newton steps).
    """
    work.calc = SumCalculator([NetworkCalculator(activated=True), SubstrateCalculator(sub)])
    work.set_constraint()
    inner = work.copy()
    inner.set_constraint(FixAtoms(indices=fa))
    inner.calc = NetworkCalculator(activated=True)
    coupled = Newton(work, logfile=logfile, norm="l2")
    interior = Newton(inner, logfile=None, norm="l2")
    f = work.get_forces()[:, :2]
    history.append(float(np.linalg.norm(f[fa])))
    while float(np.linalg.norm(f)) >= tol and coupled.nsteps < steps:
        coupled.run(fmax=tol, steps=1)
        f = work.get_forces()[:, :2]
        if float(np.linalg.norm(f)) >= tol:
            inner.set_positions(work.positions, apply_constraint=False)
            r_fa = float(np.linalg.norm(f[fa]))
            interior.run(fmax=max(INTERIOR_ETA * r_fa, 0.1 * tol), steps=1000)
            work.set_positions(inner.positions, apply_constraint=False)
            f = work.get_forces()[:, :2]
        history.append(float(np.linalg.norm(f[fa])))
    return int(coupled.nsteps), int(interior.nsteps)


def _monolithic(work, sub, fa, tol, max_iter, logfile):
    history = _Trace()
    if sub.linear:
        its, n_interior = _monolithic_inner(work, sub, fa, tol, max_iter, history, logfile)
        return its, history, {"interior_newton_steps": n_interior}
    # nonlinear substrate: outer Newton on the FA balance, substrate re-linearised each time
    outer = 0
    u = work.positions[fa, :2] - sub.reference_positions
    inner_total = interior_total = 0
    net = NetworkCalculator(activated=True)
    while True:
        f_c, res_net, _ = _fa_forces(net, work, fa)
        r = float(np.linalg.norm(sub.forces(u) + f_c))
        history.append(r)
        if (r < tol and res_net < tol) or outer >= max_iter:
            break
        lin = LinearizedSubstrate(sub, u)
        its, n_interior = _monolithic_inner(work, lin, fa, 0.1 * tol, 1000, [], logfile)
        inner_total += its
        interior_total += n_interior
        u = work.positions[fa, :2] - sub.reference_positions
        outer += 1
    return (
        outer,
        history,
        {"inner_newton_steps": inner_total, "interior_newton_steps": interior_total},
    )


# -- the reference LM scheme ----------------------------------------------------------------


def _cell_forces_at(work: Atoms, fa: NDArray, x_fa: NDArray, tol: float) -> tuple[NDArray, float]:
    """Relax the network with its FAs held at x_fa (warm start); f_C at the FAs."""
    pos = work.get_positions()
    pos[fa, :2] = x_fa
    work.set_constraint()
    work.set_positions(pos)
    work.set_constraint(FixAtoms(indices=fa))
    work.calc = NetworkCalculator(activated=True)
    Newton(work, logfile=None, norm="l2").run(fmax=tol, steps=1000)
    f = work.get_forces(apply_constraint=False)[:, :2]
    other = np.ones(len(work), bool)
    other[fa] = False
    return f[fa].copy(), float(np.linalg.norm(f[other]))


def _cell_condensed_stiffness(work: Atoms, fa: NDArray, solver: str) -> NDArray:
    """The cell's condensed FA stiffness ``K_C`` (2 n_FA, 2 n_FA) [nN/µm], DOF ``2 k + c``.

    ``K_C = H_ff − H_fi H_ii⁻¹ H_if`` of the network Hessian at the relaxed
    state (i: non-FA nodes): one factorisation of ``H_ii`` and a solve with
    the 2 n_FA FA columns.
    """
    net = NetworkCalculator(activated=True)
    h = net.get_hessian(work, modified=True).tocsr()
    n = len(work)
    is_fa = np.zeros(n, bool)
    is_fa[fa] = True
    dof_f = (2 * fa[:, None] + np.arange(2)).ravel()
    dof_i = np.flatnonzero(~np.repeat(is_fa, 2))
    h_ii = h[dof_i][:, dof_i].tocsc()
    scale = max(float(np.mean(np.abs(h_ii.diagonal()))), 1e-300)
    h_ii = h_ii + 1e-10 * scale * sp.identity(len(dof_i), format="csc")
    h_if = h[dof_i][:, dof_f].toarray()
    h_ff = h[dof_f][:, dof_f].toarray()
    solve = factorize(h_ii.tocsc(), solver, check_pd=False, cholmod_mode=CHOLMOD_MODE).solve
    return h_ff - h_if.T @ solve(h_if)


def _diagonal_blocks(k: NDArray) -> NDArray:
    """The per-FA 2 × 2 diagonal blocks (n, 2, 2) of a (2n, 2n) FA matrix (DOF ``2 k + c``)."""
    m = k.shape[0] // 2
    return k.reshape(m, 2, m, 2)[np.arange(m), :, np.arange(m), :].copy()


#: Trial steps per LM iteration before it gives up (the searched step, then the
#: optimal step a d along the LM direction alone, then that halved; "line": a d
#: and its halvings).
_LM_TRIALS = 6


def _search_directions(jac: NDArray, r: NDArray, d: NDArray, search: str) -> list[NDArray]:
    """The per-FA directions (each (n, 2)) that the step of one LM iteration combines.

    ``d`` (the LM step of each FA) first; for "subspace" also the residual
    itself and ``J_k R(k)`` — both, like ``d``, from FA k's own 2 × 2 block
    only.
    """
    if search != "subspace":
        return [d]
    return [d, r.copy(), np.einsum("kij,kj->ki", jac, r)]


def _lm(work, sub, fa, tol, max_iter, damping, jacobian, fd_step, search):
    lam = sub.reference_positions
    n = len(fa)
    u = work.positions[fa, :2] - lam
    history = _Trace()
    counts = {"relaxations": 0, "rejected_steps": 0}

    def residual_at(u_new: NDArray) -> NDArray:
        counts["relaxations"] += 1
        f_c, _ = _cell_forces_at(work, fa, lam + u_new, 0.1 * tol)
        return sub.forces(u_new) + f_c

    def restore(positions: NDArray) -> None:
        work.set_constraint()
        work.set_positions(positions)
        work.set_constraint(FixAtoms(indices=fa))

    r = residual_at(u)
    history.append(float(np.linalg.norm(r)))
    its = 0
    last_step = None  # the previous accepted step: the momentum direction of the searches
    stalled = False
    while history[-1] >= tol and its < max_iter:
        # the substrate's per-FA blocks (exact differences for the linear models), at u
        ks = sub.stiffness(u)
        jac = -_diagonal_blocks(ks)  # (n, 2, 2)
        kc = None
        if jacobian == "tangent" or search != "none":
            kc = _cell_condensed_stiffness(work, fa, "auto")  # at the state relaxed at u
        if jacobian == "tangent":
            jac -= _diagonal_blocks(kc)
        else:  # per-FA finite differences: each FA alone moved by δ along x, then y
            base = work.get_positions()
            f_c = r - sub.forces(u)
            for k in range(n):
                for c in range(2):
                    x = lam + u
                    x[k, c] += fd_step
                    counts["relaxations"] += 1
                    f_p, _ = _cell_forces_at(work, fa, x, 0.1 * tol)
                    jac[k, :, c] += (f_p[k] - f_c[k]) / fd_step
                    restore(base)
        jtj = np.einsum("kji,kjl->kil", jac, jac)
        tr = np.trace(jtj, axis1=1, axis2=2)[:, None, None] / 2.0
        mu = (damping + 1e-12) * tr  # (the floor keeps a degenerate J solvable)
        rhs = np.einsum("kji,kj->ki", jac, r)[..., None]
        d = -np.linalg.solve(jtj + mu * np.eye(2), rhs)[..., 0]
        its += 1
        if search == "none":  # the reference: the full per-FA step, whatever it does to R_cell
            u = u + d
            r = residual_at(u)
            history.append(float(np.linalg.norm(r)))
            continue
        # the step: a combination of per-FA directions whose few scalar coefficients minimise
        # the tangent model |R + J s| of R_cell (J the full Jacobian, cross terms included)
        dirs = _search_directions(jac, r, d, search)
        if search != "line" and last_step is not None:
            dirs.append(last_step)
        k_full = ks + kc
        a = np.stack([-(k_full @ x.ravel()) for x in dirs], axis=1)
        col = np.maximum(np.linalg.norm(a, axis=0), 1e-300)
        coef = np.linalg.lstsq(a / col, -r.ravel(), rcond=None)[0] / col
        jd = a[:, 0]
        alpha = -float(r.ravel() @ jd) / max(float(jd @ jd), 1e-300)
        if search == "line":  # a d, then halved
            trials = [(0.5**j * alpha) * d for j in range(_LM_TRIALS)]
        else:  # the searched step, then a d, then halved
            trials = [sum(c * x for c, x in zip(coef, dirs, strict=True))]
            trials += [(0.5**j * alpha) * d for j in range(_LM_TRIALS - 1)]
        base = work.get_positions()
        for trial in trials:  # a step that does not lower R_cell is rejected
            r_new = residual_at(u + trial)
            if float(np.linalg.norm(r_new)) < history[-1]:
                u, r, last_step = u + trial, r_new, trial
                break
            counts["rejected_steps"] += 1
            restore(base)
        else:  # no trial lowered R_cell (R_cell at the noise of the relaxations): stop here
            stalled = True
            history.append(history[-1])
            break
        history.append(float(np.linalg.norm(r)))
    return its, history, {"jacobian": jacobian, "search": search, "stalled": stalled, **counts}


# -- the entry point ----------------------------------------------------------------------------


def couple(
    cell: Atoms,
    substrate: SubstrateModel | BoundSubstrate,
    area_strain: float = 0.0,
    method: str = "auto",
    tol: float = 1e-6,
    *,
    max_iter: int | None = None,
    orientations: ArrayLike | str | None = "forces",
    damping: float = 0.0,
    jacobian: str = "tangent",
    fd_step: float = 1e-3,
    search: str = "subspace",
    logfile: str | None = None,
    raise_on_failure: bool = False,
    start: RelaxResult | None = None,
) -> CoupledResult:
    """Relax a cell on a deformable substrate: the FA force balance of SPEC §6.

    Parameters
    ----------
    cell : ase.Atoms
        A network from :mod:`cellase.build` (not modified).
    substrate : SubstrateModel or BoundSubstrate
        E.g. ``cellase.substrate.Layer()``; bound here to the cell's FA
        reference positions (with the pre-stretch of the load case).
    area_strain : float or Prestretch
        Substrate area strain of the load case (0.0 or 0.1 in SPEC §4): the
        substrate is pre-stretched equibiaxially, the FAs start at
        ``√(1 + ε_A) X``; or a :class:`~cellase.loading.Prestretch` (e.g.
        ``Prestretch(uniaxial=0.2)``: stretched along x).
    method : {"auto", "monolithic", "lm", "krylov"}
        Exact monolithic minimisation, the reference's staggered
        Levenberg–Marquardt scheme (module docstring), or the matrix-free
        Newton–Krylov path for monolayers (:mod:`cellase.coupling_krylov`:
        a HalfSpace or Layer applied by FFT, the dense FA block never
        formed). "auto" (default): "krylov" from
        :data:`~cellase.coupling_krylov.KRYLOV_MIN_FA` FAs on a HalfSpace or
        Layer, else "monolithic".
    tol : float
        Target R_cell [nN] (also the network's own residual; default 1e-6);
        finite and > 0.
    max_iter : int, optional
        Iteration cap: Newton steps (monolithic, linear substrate; default
        1000; krylov: coupled steps, default 100), outer re-linearisations
        (nonlinear substrate; default 20) or LM iterations (default 10, as in the reference).
    orientations : "forces", None or array_like
        Patch orientations when a model is bound here: "forces" (default) —
        along the FA forces of the rigid-substrate relaxation; None — towards
        the FA centroid; or (n_FA,) angles / (n_FA, 2) vectors.
    damping : float
        LM: Levenberg–Marquardt damping μ of the per-FA step, relative to the
        mean diagonal of each FA's JᵀJ (default 0: Gauss–Newton per FA; with
        a search it shapes the direction, the search its length).
    jacobian : {"tangent", "fd"}
        LM: per-FA 2 × 2 Jacobians from the tangent stiffnesses or from
        finite differences (module docstring).
    fd_step : float
        LM with ``jacobian="fd"``: the FA perturbation δ [µm].
    search : {"subspace", "two-term", "line", "none"}
        LM: how the per-FA steps are scaled and combined (module docstring).
        ``"subspace"`` (default): the per-FA LM step, residual and ``J_k R``
        plus the previous step, four scalars from the tangent model of
        R_cell; ``"two-term"``: LM step and previous step; ``"line"``: the
        optimal scalar step along the LM step; ``"none"``: the reference's
        full per-FA step. All but ``"none"`` reject steps that raise R_cell.
    logfile : str, optional
        Newton's log ("-" for stdout).
    raise_on_failure : bool
        Raise :class:`~cellase.errors.ConvergenceError` when R_cell ≥ tol
        (monolithic only; LM is expected to stop short).
    start : RelaxResult, optional
        The uncoupled start, ``relax(cell, area_strain, fmax=0.1 * tol)``,
        when the caller has it already (e.g. from an earlier call on the same
        cell and load case with another method: :attr:`CoupledResult.start`);
        default: computed here.

    Returns
    -------
    CoupledResult

    Examples
    --------
    >>> import cellase
    >>> from cellase.substrate import Layer
    >>> cell = cellase.build.endothelial_cell(seed=1)
    >>> res = cellase.couple(cell, Layer(), area_strain=0.1)
    >>> res.converged, res.R_cell < 1e-6
    (True, True)
    """
    if method not in METHODS:
        raise ParameterError(f"method = {method!r}; expected one of {', '.join(METHODS)}")
    tol = check_tolerance(tol, "tol")
    if jacobian not in ("tangent", "fd"):
        raise ParameterError(f"jacobian = {jacobian!r}; expected 'tangent' or 'fd'")
    if not isinstance(search, str) or search not in LM_SEARCHES:
        raise ParameterError(
            f"search = {search!r}; expected one of {', '.join(map(repr, LM_SEARCHES))}"
        )
    if not (damping >= 0 and math.isfinite(damping)):
        raise ParameterError(f"damping = {damping!r} must be a finite number >= 0")
    if not (fd_step > 0 and math.isfinite(fd_step)):
        raise ParameterError(f"fd_step = {fd_step!r} must be a positive length [µm]")
    if max_iter is not None and max_iter < 0:
        raise ParameterError(f"max_iter = {max_iter!r} must be >= 0")
    as_prestretch(area_strain)  # validates
    if "fa" not in cell.arrays or not np.any(cell.arrays["fa"]):
        raise TopologyError("the cell has no FA nodes (atoms.arrays['fa']): nothing to couple")
    green = isinstance(substrate, (HalfSpace, Layer, MeshSubstrate))
    if method == "auto":
        n_fa = int(np.count_nonzero(cell.arrays["fa"]))
        method = "krylov" if green and n_fa >= KRYLOV_MIN_FA else "monolithic"
    if method == "krylov" and not green:
        raise ParameterError(
            "method='krylov' needs a HalfSpace() or Layer() (applied matrix-free), not "
            f"{type(substrate).__name__}; use method='monolithic' for it"
        )
    t0 = time.perf_counter()
    # both methods start from the cell relaxed on its FAs at λX (the uncoupled problem), aimed
    # at 0.1 tol; a start that stalls short of that (Newton can cycle near 1e-7 nN on bonds at
    # the law's kink) is still a good start as long as it is within the coupled tolerance
    if start is None:
        rigid = relax(cell, area_strain, fmax=0.1 * tol, warn=False)
    else:
        rigid = _check_start(start, cell, area_strain)
    if not rigid.residual < tol:
        raise ConvergenceError(
            f"couple: the uncoupled start (relax on the held FAs) stopped after "
            f"{rigid.n_iter} iterations at a residual of {rigid.residual:.3e} nN > "
            f"tol = {tol:g} nN"
        )
    if method == "krylov":
        sub = _bind_mesh(cell, substrate, area_strain, orientations, rigid.fa_forces)
    else:
        sub = _bind(cell, substrate, area_strain, orientations, rigid.fa_forces)
    work = rigid.atoms.copy()  # prepared, relaxed, FAs held by FixAtoms; no calculator
    fa = rigid.fa_indices
    if method == "krylov":
        cap = 100 if max_iter is None else max_iter
        history = _Trace()
        its, history, extra = krylov_coupled(
            work,
            sub,
            fa,
            rigid.fa_forces,
            tol,
            cap,
            interior_eta=INTERIOR_ETA,
            logfile=_open_log(logfile),
            history=history,
        )
        damp = 0.0
    elif method == "monolithic":
        cap = max_iter if max_iter is not None else (1000 if sub.linear else 20)
        its, history, extra = _monolithic(work, sub, fa, tol, cap, logfile)
        damp = 0.0
    else:
        cap = 10 if max_iter is None else max_iter
        its, history, extra = _lm(work, sub, fa, tol, cap, damping, jacobian, fd_step, search)
        damp = damping
    res = _result(work, sub, fa, method, area_strain, history, its, t0, tol, damp, **extra)
    res.start = rigid
    if method in ("monolithic", "krylov") and not res.converged and raise_on_failure:
        raise ConvergenceError(
            f"couple(method={method!r}) stopped after {its} iterations at R_cell = "
            f"{res.R_cell:.3e} nN (network residual {res.residual_network:.3e} nN) > "
            f"tol = {tol:g} nN"
        )
    return res
