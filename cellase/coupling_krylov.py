r"""Monolayers on a soft substrate: the coupled equilibrium without the dense FA block.

``couple(monolayer, Layer(), method="krylov")`` (also what ``method="auto"``
picks above :data:`KRYLOV_MIN_FA` FAs). The dense monolithic path of
:mod:`cellase.coupling` puts the substrate's condensed FA stiffness — dense,
2n × 2n — into the network's Hessian: 80 GB for the 50,000 FAs of a 203-cell
monolayer. Here the substrate enters only through its compliance ``C``,
applied matrix-free (:class:`~cellase.substrate.mesh.MeshCompliance`).

**Unknowns and equations.** Node positions x and the FA loads t (the force
each FA puts on the substrate, so the substrate pushes back with −t):

* every node in equilibrium, ``r = f_net(x) − Pᵀ t = 0`` (P picks the FA
  DOFs);
* every FA where the substrate puts it, ``g = u(x) − C t = 0``, with u the
  FA displacement from the pre-stretched position λX.

At ``r = g = 0`` the FA balance of SPEC §6 holds exactly:
``R = f_C + f_S = r_FA − C⁻¹ g``.

**Newton step.** With K the network's Hessian, the step (dx, dt) solves

.. math::  K\,dx + P^\mathsf{T} dt = r, \qquad P\,dx - C\,dt = -g .

K alone is singular (the network floats: rigid motions), so both equations
are shifted by the FAs' local self-stiffness W (the inverses of the exact
2 × 2 self blocks of C): with ``A = K + Pᵀ W P`` (sparse, SPD, factorised
once per step by :mod:`cellase.linalg`) and ``Z = P A⁻¹ Pᵀ``,

.. math::  \big[C + Z\,(I - W C)\big]\,dt = g + P A^{-1}(r - P^\mathsf{T} W g),
           \qquad dx = A^{-1}\big[r - P^\mathsf{T} W g + P^\mathsf{T}(W C - I)\,dt\big].

The FA system is solved by GMRES preconditioned with W: were C its own
block diagonal (``C = W⁻¹``) the operator would be ``W⁻¹`` exactly, so the
iterations count only the FA–FA coupling through the substrate. Each GMRES
iteration costs one matrix-free C and one pair of triangular solves with A;
the dense block is never formed.

As in the dense path each coupled step is followed by a relaxation of the
interior with the FAs held (the network's Newton with its local refinement)
to :data:`~cellase.coupling.INTERIOR_ETA` × the FA residual: the slow buckling
of the soft membrane costs the network's cheap factorisations only.

**Which Hessian.** Far from the solution the modified one (compressed bonds'
negative geometric stiffness dropped: K and A positive definite). Near it
(FA residual below :data:`EXACT_BELOW`) the exact one, for quadratic
convergence: A need not be definite there, only invertible — W is not the
substrate's stiffness C⁻¹, so ``K + PᵀWP`` can be indefinite where the true
``K + PᵀC⁻¹P`` is positive definite (requiring it made a 203-cell monolayer
under a 20 % uniaxial stretch stall on the modified Hessian's linear rate).
An exact step along which the Lagrangian rises is replaced by the modified
one.

**Coupled local refinement.** Near the solution the residual can sit on a few
FAs whose nodes hang on slack bonds at the law's tension/compression kink:
the exact Hessian is nearly singular there, the global step sends those nodes
several nm, across the kink, and its line search cuts it to α ~ 1e-3 (a
203-cell monolayer under a 20 % uniaxial stretch stalled at 1.1e-6 nN so).
As :class:`~cellase.optimize.Newton` does for the network alone, once the
nodes carrying all but ``(LOCAL_ETA · tol)²`` of the squared residual, grown
by three bond rings, are few (:data:`LOCAL_FRACTION`, :data:`LOCAL_MAX_FA`),
each connected patch of them is relaxed on its own — its bonded neighbours
held, its FAs on the dense compliance of the patch with the other FAs' loads
held (:class:`_PatchSubstrate`) — by Newton's many cheap steps and kink-aware
line search; the other FAs then feel the patches' new loads through one
compliance application, which the next global step takes up.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
from ase import Atoms
from ase.calculators.mixing import SumCalculator
from ase.constraints import FixAtoms
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.linalg import LinearOperator, gmres

from .calculators import NetworkCalculator
from .errors import ConvergenceError
from .linalg import NotPositiveDefiniteError, SymbolicCache, factorize, resolve_backend
from .optimize import (
    CHOLMOD_MODE,
    LOCAL_STEPS,
    Newton,
    bond_adjacency,
    patch_networks,
    residual_patches,
)
from .ordering import dof_permutation, nested_dissection
from .substrate.analytic import GreenSubstrate
from .substrate.base import BoundSubstrate
from .substrate.calculator import SubstrateCalculator
from .substrate.mesh import MeshSubstrate

__all__ = ["KRYLOV_MIN_FA", "krylov_coupled"]

#: ``couple(method="auto")`` uses the matrix-free path from this many FAs on (the dense
#: FA block of 3,000 FAs is 290 MB; its Cholesky factor costs ~5 s).
KRYLOV_MIN_FA = 3000
#: The exact Hessian is used once the FA residual is below this [nN] (the modified one
#: before: far from the solution the exact steps of a monolayer's buckling membrane are
#: poor, and finding that out costs a whole factorisation).
EXACT_BELOW = 1e-2
#: Largest displacement of one node in one coupled step [µm] (each node capped on its own).
MAX_STEP = 2.0
#: Bounds of GMRES's relative residual (forcing term), ``η = clip(‖F‖/‖F₀‖, …)``.
GMRES_RTOL = (1e-10, 1e-3)
#: GMRES restart length (Krylov vectors of 2 n_FA kept: 200 × 100,000 × 8 B = 160 MB at
#: 50,000 FAs).
GMRES_RESTART = 200
#: Trial points of one line search.
MAX_TRIALS = 20
#: Relative diagonal shift of ``A`` for floppy nodes (as :class:`~cellase.optimize.Newton`).
SHIFT = 1e-10
#: Coupled local refinement (:func:`_local_refinement`): below :data:`LOCAL_BELOW`, the nodes
#: carrying all but ``(LOCAL_ETA · tol)²`` of the squared residual, grown by ``LOCAL_RINGS``
#: bond rings, are relaxed on their own with their FAs on the substrate — when they are at
#: most ``LOCAL_FRACTION`` of the nodes and hold at most ``LOCAL_MAX_FA`` FAs (each patch's
#: dense FA block).
LOCAL_BELOW = EXACT_BELOW
LOCAL_ETA = 0.25
#: ... or, looser, all but ``(LOCAL_SHARE · ‖residual‖)²`` (the patches carrying 99 % of it).
LOCAL_SHARE = 0.1
LOCAL_RINGS = 3
LOCAL_FRACTION = 0.05
LOCAL_MAX_FA = 1000
#: A step cut by the line search below this α, near the solution, is also tried whole with
#: a local refinement where it failed (:func:`_repaired_step`), in up to REPAIR_PASSES passes.
REPAIR_BELOW = 0.5
REPAIR_PASSES = 3


def _node_graph(a: sp.spmatrix) -> sp.csr_matrix:
    """The node graph (n × n) of a (2n × 2n) DOF matrix (DOF 2 node + c)."""
    c = a.tocoo()
    n = a.shape[0] // 2
    return sp.csr_matrix((np.ones(c.nnz), (c.row // 2, c.col // 2)), shape=(n, n))


def _fa_dofs(fa: NDArray) -> NDArray:
    return (2 * fa[:, None] + np.arange(2)).ravel()


def _residuals(net, work, fa, ref, t, ct):
    """(r over all in-plane DOFs, g over the FA DOFs, the Lagrangian L) at loads t, ``C t = ct``.

    ``L = E_net(x) + t·u − ½ t·C t``: the total energy Π = E_net + ½ u·C⁻¹u
    where ``g = 0`` (and below it by ½ gᵀC⁻¹g otherwise), the line search's
    merit, at no compliance application (C t is carried along the step).
    """
    net.calculate(work, ["energy", "forces"], ["positions"])
    r = net.results["forces"][:, :2].ravel().copy()
    dof = _fa_dofs(fa)
    r[dof] -= t.ravel()
    u = (work.positions[fa, :2] - ref).ravel()
    tt = t.ravel()
    lag = float(net.results["energy"]) + float(tt @ u) - 0.5 * float(tt @ ct)
    return r, u - ct, lag


def _estimate(r: NDArray, g: NDArray, dof: NDArray, wmul) -> float:
    """``‖(r_FA, W g)‖`` [nN]: the FA residual without a compliance solve.

    ``W g`` stands in for ``C⁻¹ g`` (W: the FAs' self stiffness); the exact
    R_cell (:func:`_r_cell`) is evaluated once this falls below the tolerance.
    """
    return float(np.hypot(np.linalg.norm(r[dof]), np.linalg.norm(wmul(g))))


def _r_cell(sub: MeshSubstrate, r: NDArray, t: NDArray, u: NDArray, dof: NDArray) -> float:
    """``‖f_C − C⁻¹ u‖ = ‖r_FA + t − C⁻¹ u‖`` [nN], the FA balance of SPEC §6.

    ``C⁻¹ u`` by CG from the current loads t (their small correction only);
    the solve is kept by the substrate for the result's forces and energy.
    """
    f_s = -sub.loads_at(u, guess=t).ravel()
    return float(np.linalg.norm(r[dof] + t.ravel() + f_s))


def _step(factor, sub: MeshSubstrate, dof: NDArray, r: NDArray, g: NDArray, eta: float):
    """One Newton step (dx, dt, C dt, GMRES iterations, GMRES info) by the FA Schur system."""
    n2, nf2 = len(r), len(dof)
    cmul, wmul = sub.operator.matvec, sub.apply_self_stiffness

    def z_apply(v):  # P A⁻¹ Pᵀ v
        full = np.zeros(n2)
        full[dof] = v
        return factor.solve(full)[dof]

    def m_apply(v):
        cv = cmul(v)
        return cv + z_apply(v - wmul(cv))

    rhs_x = r.copy()
    rhs_x[dof] -= wmul(g)
    y = factor.solve(rhs_x)
    rhs = g + y[dof]
    count = [0]
    dt, info = gmres(
        LinearOperator((nf2, nf2), matvec=m_apply, dtype=float),
        rhs,
        x0=wmul(rhs),
        rtol=eta,
        atol=0.0,
        restart=GMRES_RESTART,
        maxiter=20,
        M=LinearOperator((nf2, nf2), matvec=wmul, dtype=float),
        callback=lambda _: count.__setitem__(0, count[0] + 1),
        callback_type="pr_norm",
    )
    corr = np.zeros(n2)
    cdt = cmul(dt)
    corr[dof] = wmul(cdt) - dt
    return y + factor.solve(corr), dt, cdt, count[0], info


def _self_stiffness_matrix(sub: MeshSubstrate, dof: NDArray, n2: int) -> sp.csr_matrix:
    """``PᵀWP`` (n2 × n2): the FAs' 2 × 2 self stiffnesses W in their DOF rows and columns."""
    pairs = dof.reshape(-1, 2)
    rows = np.repeat(pairs[:, :, None], 2, axis=2).ravel()
    cols = np.repeat(pairs[:, None, :], 2, axis=1).ravel()
    return sp.csr_matrix((sub.self_stiffness.ravel(), (rows, cols)), shape=(n2, n2))


def _shifted(h: sp.spmatrix) -> sp.csc_matrix:
    """``h + σ I`` with σ = :data:`SHIFT` × the mean |diagonal| (floppy nodes), as CSC."""
    scale = float(np.mean(np.abs(h.diagonal())))
    return (h + SHIFT * scale * sp.identity(h.shape[0], format="csr")).tocsc()


def _factor_hessian(h: sp.spmatrix, modified: bool, solver: str, perm, symbolic):
    """``A = K + PᵀWP`` (h), shifted (:func:`_shifted`), factorised; None if singular.

    The exact K need not be definite (nor A: it only shifts the saddle system), so it is
    factorised as it is (LDLᵀ without pivoting: QDLDL, SuperLU without pivoting, CHOLMOD
    simplicial); the modified K is PSD and A positive definite. *perm* (SuperLU's order)
    may be None; *symbolic* keeps QDLDL's and CHOLMOD's analyses of the pattern.
    """
    try:
        return factorize(
            _shifted(h),
            solver,
            check_pd=False,
            symbolic=symbolic,
            cholmod_mode=CHOLMOD_MODE if modified else "simplicial",
            perm=perm,
        )
    except NotPositiveDefiniteError:  # exactly singular
        return None


class _PatchSubstrate(BoundSubstrate):
    r"""The substrate under the FAs of one patch, the other FAs' loads held.

    With the loads :math:`t_o` of all other FAs held, the patch's FA
    displacements are :math:`u_F = C_{FF} t_F + C_{Fo} t_o`: the patch sees
    the dense stiffness :math:`K_{FF} = C_{FF}^{-1}` about the offset
    :math:`u_\mathrm{off} = C_{Fo} t_o = (C t)_F - C_{FF} t_F`, and
    :math:`f_S = -K_{FF}(u - u_\mathrm{off})`. ``C_FF`` is the dense compliance
    of the patch's FAs (:class:`~cellase.substrate.analytic.GreenSubstrate`:
    the pairs' rules are those the matrix-free operator reproduces).

    Parameters
    ----------
    sub : MeshSubstrate
        The whole substrate.
    rows : ndarray of int
        The patch's FAs (rows of ``sub``).
    loads, displacements : ndarray, shape (len(rows), 2)
        Their current loads t_F [nN] and ``(C t)_F`` [µm], t of all FAs.
    """

    linear = True

    def __init__(self, sub: MeshSubstrate, rows: NDArray, loads: NDArray, displacements: NDArray):
        super().__init__(sub.model, sub.positions[rows], sub.angles[rows], sub.prestretch)
        self._green = GreenSubstrate(self.model, self.positions, self.angles, self.prestretch)
        c_ff = self._green.compliance()
        self.offset = displacements - (c_ff @ loads.ravel()).reshape(-1, 2)

    def forces(self, u: ArrayLike) -> NDArray[np.float64]:
        return self._green.forces(self.fa_vectors(u, "u") - self.offset)

    def stiffness(self, u: ArrayLike | None = None) -> NDArray[np.float64]:
        return self._green.stiffness()

    def energy(self, u: ArrayLike) -> float:
        return self._green.energy(self.fa_vectors(u, "u") - self.offset)

    def surface_displacement(self, points, loads=None, *, u=None, include_prestretch=False):
        """The field of the patch's own loads (given, or ``K (u − u_off)``); the held ones' not."""
        if u is not None:
            loads = -self.forces(u)
        return self._green.surface_displacement(
            points, loads, include_prestretch=include_prestretch
        )


def _where_local(r, g, dof, wmul, adjacency, tol) -> NDArray | None:
    """The patches of a coupled local refinement (-1: none), or None when a global step is due.

    Per node its squared residual ``|r|²`` (plus ``|W g|²`` at an FA); the
    region of :func:`~cellase.optimize.residual_patches` (budget ``LOCAL_ETA · tol``
    or ``LOCAL_SHARE · ‖residual‖``, the looser) if it is within
    :data:`LOCAL_FRACTION` of the nodes and :data:`LOCAL_MAX_FA` FAs.
    """
    n = len(r) // 2
    fa = dof[::2] // 2
    f2 = (r.reshape(n, 2) ** 2).sum(axis=1)
    f2[fa] += (wmul(g).reshape(-1, 2) ** 2).sum(axis=1)
    budget = max(LOCAL_ETA * tol, LOCAL_SHARE * float(np.sqrt(f2.sum())))
    patch = residual_patches(
        adjacency, f2, budget, np.ones(n, bool), LOCAL_FRACTION * n, rings=LOCAL_RINGS
    )
    if patch is None or np.count_nonzero(patch[fa] >= 0) > LOCAL_MAX_FA:
        return None
    return patch


def _local_refinement(work, sub, fa, t, ct, patch, tol, solver):
    """Relax each patch of nodes with its FAs on the substrate, the rest held; (t, C t, stats).

    Each patch (:func:`~cellase.optimize.residual_patches`) is a network of its
    own (its bonded neighbours held, :func:`~cellase.optimize.patch_networks`)
    whose FAs stand on :class:`_PatchSubstrate` — the other FAs' loads held —
    relaxed by :class:`~cellase.optimize.Newton` (exact or modified Hessian,
    the kink-aware line search) to its share of half the budget,
    ``LOCAL_ETA · tol / (2 √patches)``, or 100× down from its start if
    that is looser. Where the whole step's linear model fails within a few
    nm — nodes of slack bonds next to FAs, crossing the law's kink, with
    near-singular stiffness — this takes the many cheap steps instead of
    global ones. The patches' new loads move the other FAs by ``C Δt`` (one
    compliance application): ``g`` stays exact, the next global step takes it
    up. ``work`` is moved in place.
    """
    net = NetworkCalculator(activated=True)
    row = np.full(len(work), -1, dtype=np.int64)
    row[fa] = np.arange(len(fa))
    pos0 = work.positions.copy()
    pos = pos0.copy()
    t_new = t.copy()
    ct2 = ct.reshape(-1, 2)
    n_patch = int(patch.max()) + 1
    target = 0.5 * LOCAL_ETA * tol / np.sqrt(n_patch)
    pieces = patch_networks(pos0, net.bonds(work), patch, range(n_patch), net.convention_for(work))
    stats = {"patches": n_patch, "nodes": 0, "fas": 0, "iterations": 0}
    for _, nodes, n_in, atoms in pieces:
        rows = row[nodes[:n_in]]
        mask = rows >= 0
        rows = rows[mask]
        inner = NetworkCalculator(activated=True)
        if rows.size:
            atoms.arrays["fa"] = np.concatenate([mask, np.zeros(len(nodes) - n_in, bool)])
            held = _PatchSubstrate(sub, rows, t[rows], ct2[rows])
            atoms.calc = SumCalculator([inner, SubstrateCalculator(held)])
        else:
            atoms.calc = inner
        opt = Newton(atoms, logfile=None, norm="l2", solver=solver, localize=False)
        f = atoms.get_forces()[:n_in, :2]
        opt.run(fmax=max(target, 1e-2 * float(np.linalg.norm(f))), steps=LOCAL_STEPS)
        pos[nodes[:n_in]] = atoms.positions[:n_in]
        if rows.size:
            t_new[rows] = -held.forces(
                atoms.positions[:n_in][mask, :2] - sub.reference_positions[rows]
            )
        stats["nodes"] += n_in
        stats["fas"] += int(rows.size)
        stats["iterations"] += opt.nsteps
    work.set_positions(pos, apply_constraint=False)
    ct_new = ct + sub.operator.matvec((t_new - t).ravel())
    return t_new, ct_new, stats


def _end_step(logfile, steps, history, extra, ts, r, g, dof, wmul, other, what, detail=""):
    """Record a finished step (its FA residual, its seconds) and log it (with a logfile)."""
    history.append(_estimate(r, g, dof, wmul))
    extra["step_time"].append(time.perf_counter() - ts)
    if logfile is not None:
        print(
            f"krylov step {steps}: FA residual {history[-1]:.3e} nN, network "
            f"{float(np.linalg.norm(r[other])):.3e} nN, {what}, "
            f"{extra['step_time'][-1]:.1f} s{detail}",
            file=logfile,
            flush=True,
        )


def _repaired_step(net, work, sub, fa, state, step, adjacency, tol, solver, beat):
    """The whole step, relaxed locally where its linear model failed; None if not below *beat*.

    Where the line search cut a step near the solution, its linear model failed
    somewhere — typically on a few nodes of slack bonds that the nearly singular
    exact Hessian sends across the law's kink — while it holds on the rest. The
    whole step (α = 1) is taken and the patches that carry its residual are
    relaxed on their own (:func:`_local_refinement`, up to
    :data:`REPAIR_PASSES` passes while the residual falls). Kept when the FA and
    network residual ``‖(r, W g)‖`` ends below *beat* (the line search's);
    otherwise ``work`` is put back. Returns ((t, C t, r, g, L), stats) or None.
    """
    pos0, t0, ct0 = state[:3]
    kept = work.positions.copy()
    dof = _fa_dofs(fa)
    wmul = sub.apply_self_stiffness
    t, ct, r, g, lag = _trial(net, work, fa, sub.reference_positions, pos0, t0, ct0, step, 1.0)
    est = _estimate(r, g, dof, wmul)
    best = work.positions.copy()
    total = {"patches": 0, "nodes": 0, "fas": 0, "iterations": 0}
    for _ in range(REPAIR_PASSES):
        patch = _where_local(r, g, dof, wmul, adjacency, tol)
        if patch is None:
            break
        t1, ct1, stats = _local_refinement(work, sub, fa, t, ct, patch, tol, solver)
        r1, g1, lag1 = _residuals(net, work, fa, sub.reference_positions, t1, ct1)
        est1 = _estimate(r1, g1, dof, wmul)
        for key in total:
            total[key] += stats[key]
        if est1 >= est:
            break
        t, ct, r, g, lag, est = t1, ct1, r1, g1, lag1, est1
        best = work.positions.copy()
    work.set_positions(best if est < beat else kept, apply_constraint=False)
    return ((t, ct, r, g, lag), total) if est < beat else None


def _line_search(net, work, fa, ref, state, step, alpha, wmul):
    """Move along (dx, dt) by a line search on the Lagrangian; the new state.

    φ(α) = L(x + α dx, t + α dt) and its slope φ'(α) = −r(α)·dx + g(α)·dt
    come from one network evaluation per trial (C t is linear in α). Where
    the change of L is resolved, Armijo backtracking (the minimum of the
    quadratic through φ(0), φ'(0), φ(α)). Below round-off — the last steps:
    a residual of 1e-6 nN moves L by ~1e-12 of itself — φ', exact there,
    decides: a trial is kept when |φ'(α)| ≤ ¼ |φ'(0)|, or when the full step
    still descends; a trial past the line minimum (φ' > 0 — bonds crossing
    the law's tension/compression kink) is bracketed and refined by secant
    steps on φ'. Backtracking on the residual norm there took steps of 1e-4
    and stalled. Where φ'(0) ≥ 0 (a modified Hessian far from the minimum)
    the FA and network residual ``‖(r, W g)‖`` must fall instead. Returns
    (α, t, C t, r, g, L).
    """
    t0, ct0, r0, g0, lag0 = state
    dx, dt, _ = step
    slope = -float(r0 @ dx) + float(g0 @ dt)
    merit0 = float(np.hypot(np.linalg.norm(r0), np.linalg.norm(wmul(g0))))
    e_tol = 64 * np.finfo(float).eps * max(abs(lag0), 1e-300)
    pos0 = work.positions.copy()
    lo, d_lo, hi, d_hi = 0.0, slope, None, None
    for _ in range(MAX_TRIALS):
        state = _trial(net, work, fa, ref, pos0, t0, ct0, step, alpha)
        t, ct, r, g, lag = state
        if slope >= 0:
            if float(np.hypot(np.linalg.norm(r), np.linalg.norm(wmul(g)))) < merit0:
                break
            alpha *= 0.5
            continue
        d = -float(r @ dx) + float(g @ dt)
        if abs(lag - lag0) > e_tol:  # L resolves the change: Armijo
            if lag <= lag0 + 1e-4 * alpha * slope:
                break
            hi, d_hi = alpha, d
            # minimum of the quadratic through φ(0), φ'(0), φ(α), kept in [0.1 α, 0.5 α]
            quad = -slope * alpha * alpha / (2.0 * (lag - lag0 - slope * alpha))
            new = float(np.clip(quad, 0.1 * alpha, 0.5 * alpha))
        else:  # below round-off: the slope decides
            if abs(d) <= 0.25 * abs(slope) or (d < 0 and hi is None):
                break
            if d > 0:
                hi, d_hi = alpha, d
            else:
                lo, d_lo = alpha, d
            new = lo - d_lo * (hi - lo) / (d_hi - d_lo) if d_hi > 0 else 0.5 * (lo + hi)
        width = hi - lo
        if width <= 1e-10 * hi:
            break
        alpha = float(np.clip(new, lo + 0.1 * width, hi - 0.1 * width))
    return (alpha, *state)


def _trial(net, work, fa, ref, pos0, t0, ct0, step, alpha):
    """The state (t, C t, r, g, L) at α along the step; ``work`` moved there."""
    dx, dt, cdt = step
    pos = pos0.copy()
    pos[:, :2] += alpha * dx.reshape(-1, 2)
    work.set_positions(pos, apply_constraint=False)
    t = t0 + alpha * dt.reshape(-1, 2)
    ct = ct0 + alpha * cdt
    return (t, ct, *_residuals(net, work, fa, ref, t, ct))


def krylov_coupled(
    work: Atoms,
    sub: MeshSubstrate,
    fa: NDArray,
    loads: NDArray,
    tol: float,
    max_iter: int,
    *,
    solver: str = "auto",
    interior_eta: float = 0.1,
    logfile=None,
    history: list | None = None,
) -> tuple[int, list, dict]:
    """The coupled equilibrium by Newton–Krylov on (x, t); ``work`` is moved in place.

    Parameters
    ----------
    work : ase.Atoms
        The network (the uncoupled start: relaxed with the FAs at λX), no
        constraints needed; its positions are updated.
    sub : MeshSubstrate
        The substrate bound to the FAs.
    fa : ndarray of int
        FA node indices (row order of ``sub``).
    loads : ndarray, shape (n_FA, 2)
        Starting FA loads t [nN] (the start's FA forces).
    tol : float
        Target R_cell and network residual [nN].
    max_iter : int
        Cap on coupled Newton steps.
    solver : str
        Sparse backend for A (:mod:`cellase.linalg`).
    interior_eta : float
        Interior relaxations stop at this fraction of the FA residual.
    logfile : file-like, optional
        One line per step.
    history : list, optional
        Appended per step (the start first): the FA residual ``‖(r_FA, W g)‖``
        (:func:`_estimate`, no compliance solve), and the exact R_cell at
        the step that converged.

    Returns
    -------
    (steps, history, extra)
        ``extra``: ``gmres_iterations`` (per step), ``interior_newton_steps``,
        ``factorizations``, ``modified_steps``, ``rejected_exact`` (exact steps
        replaced by modified ones: ascent directions of the Lagrangian),
        ``compliance_solves`` (CG
        iterations of the R_cell evaluations), ``step_time`` (seconds per
        step), ``factorize_s``, ``gmres_s`` (with the line search), ``interior_s``
        (seconds in each),
        ``capped_nodes`` (node moves capped at :data:`MAX_STEP`, summed over steps),
        ``local_steps``, ``repaired_steps`` and ``local_iterations`` (steps by coupled
        local refinement, global steps taken whole with a local repair, and the Newton
        steps of all their patch solves).
    """
    history = [] if history is None else history
    net = NetworkCalculator(activated=True)
    work.set_constraint()
    work.calc = None
    inner = work.copy()
    inner.set_constraint(FixAtoms(indices=fa))
    inner.calc = NetworkCalculator(activated=True)
    interior = Newton(inner, logfile=None, norm="l2", solver=solver)
    dof = _fa_dofs(fa)
    n2 = 2 * len(work)
    ref = sub.reference_positions
    t = np.array(loads, dtype=float).reshape(-1, 2)
    ptwp = _self_stiffness_matrix(sub, dof, n2)
    wmul = sub.apply_self_stiffness
    perm = None  # the nested-dissection order of A, from the first Hessian's pattern
    ordered = resolve_backend(solver) == "superlu"  # the others order by themselves
    symbolic = SymbolicCache()
    extra = {
        "gmres_iterations": [],
        "interior_newton_steps": 0,
        "factorizations": 0,
        "modified_steps": 0,
        "rejected_exact": 0,
        "step_time": [],
        "factorize_s": 0.0,
        "gmres_s": 0.0,
        "interior_s": 0.0,
        "capped_nodes": 0,
        "local_steps": 0,
        "local_iterations": 0,
        "repaired_steps": 0,
    }
    ct = sub.operator.matvec(t.ravel())
    r, g, lag = _residuals(net, work, fa, ref, t, ct)
    history.append(_estimate(r, g, dof, wmul))
    f0 = None
    steps = 0
    other = np.ones(n2, bool)
    other[dof] = False
    adjacency = bond_adjacency(net.bonds(work), len(work))
    local_ok = True
    while True:
        res_net = float(np.linalg.norm(r[other]))
        if history[-1] < tol and res_net < tol:
            u = work.positions[fa, :2] - ref
            history[-1] = _r_cell(sub, r, t, u, dof)  # the exact FA balance decides
            if history[-1] < tol:
                break
        if steps >= max_iter:
            break
        ts = time.perf_counter()
        near = local_ok and history[-1] < LOCAL_BELOW
        patch = _where_local(r, g, dof, wmul, adjacency, tol) if near else None
        if patch is not None:  # the residual sits in a few patches: relax them on their own
            before = history[-1]
            t, ct, stats = _local_refinement(work, sub, fa, t, ct, patch, tol, solver)
            r, g, lag = _residuals(net, work, fa, ref, t, ct)
            steps += 1
            extra["local_steps"] += 1
            extra["local_iterations"] += stats["iterations"]
            what = (
                f"local refinement of {stats['patches']} patches ({stats['nodes']} nodes, "
                f"{stats['fas']} FAs), {stats['iterations']} Newton steps"
            )
            _end_step(logfile, steps, history, extra, ts, r, g, dof, wmul, other, what)
            local_ok = history[-1] < 0.5 * before  # else a global step next
            continue
        local_ok = True
        fnorm = float(np.hypot(np.linalg.norm(r), np.linalg.norm(wmul(g))))
        f0 = fnorm if f0 is None else f0
        eta = float(np.clip(fnorm / f0, *GMRES_RTOL))
        # the modified Hessian (PSD) far from the solution; near it the exact one, which
        # needs only be invertible (A shifts the saddle system, it need not be definite);
        # the modified one again when the exact step does not descend
        modified = history[-1] >= EXACT_BELOW
        t_factor = t_gmres = 0.0
        while True:
            tk = time.perf_counter()
            h = net.get_hessian(work, modified=modified).tocsr() + ptwp
            if perm is None and ordered:  # nested dissection, from the first Hessian's pattern
                perm = dof_permutation(nested_dissection(work.positions, _node_graph(h)))
            factor = _factor_hessian(h, modified, solver, perm, symbolic)
            extra["factorizations"] += 1
            tg = time.perf_counter()
            t_factor += tg - tk
            if factor is None:  # exactly singular: the exact A can be, the shifted modified not
                if modified:
                    raise ConvergenceError(
                        f"couple(method='krylov'): the modified Hessian K + PᵀWP is exactly "
                        f"singular at coupled step {steps + 1}"
                    )
                modified = True
                continue
            dx, dt, cdt, its, info = _step(factor, sub, dof, r, g, eta)
            if not modified and float(g @ dt) - float(r @ dx) >= 0.0:
                t_gmres += time.perf_counter() - tg
                extra["rejected_exact"] += 1  # an ascent direction of the Lagrangian
                modified = True
                continue
            # nodes held only by slack bonds (floppy) may be sent far by the shifted solve:
            # each node's move is capped on its own (the interior relaxation places them)
            move = np.hypot(dx[0::2], dx[1::2])
            dx = (
                dx.reshape(-1, 2) * np.minimum(1.0, MAX_STEP / np.maximum(move, 1e-300))[:, None]
            ).ravel()
            state = (t, ct, r, g, lag)
            pos_before = work.positions.copy()
            alpha, t, ct, r, g, lag = _line_search(
                net, work, fa, ref, state, (dx, dt, cdt), 1.0, wmul
            )
            repaired = None
            if alpha < REPAIR_BELOW and history[-1] < LOCAL_BELOW:
                repaired = _repaired_step(
                    net,
                    work,
                    sub,
                    fa,
                    (pos_before, *state),
                    (dx, dt, cdt),
                    adjacency,
                    tol,
                    solver,
                    _estimate(r, g, dof, wmul),
                )
            if repaired is not None:
                (t, ct, r, g, lag), stats = repaired
                alpha = 1.0
                extra["repaired_steps"] += 1
                extra["local_iterations"] += stats["iterations"]
            t_gmres += time.perf_counter() - tg
            break
        extra["capped_nodes"] += int(np.count_nonzero(move > MAX_STEP))
        extra["modified_steps"] += int(modified)
        extra["factorize_s"] += t_factor
        extra["gmres_s"] += t_gmres
        extra["gmres_iterations"].append(its)
        # the interior (FAs held) relaxed on its own to a fraction of the FA residual
        ti = time.perf_counter()
        r_fa = float(np.linalg.norm(r[dof]))
        if float(np.linalg.norm(r[other])) > interior_eta * r_fa:
            inner.set_positions(work.positions, apply_constraint=False)
            before = interior.nsteps
            interior.run(fmax=max(interior_eta * r_fa, 0.1 * tol), steps=1000)
            extra["interior_newton_steps"] += interior.nsteps - before
            work.set_positions(inner.positions, apply_constraint=False)
            r, g, lag = _residuals(net, work, fa, ref, t, ct)
        extra["interior_s"] += time.perf_counter() - ti
        steps += 1
        what = (
            f"alpha {alpha:.3g}{'' if repaired is None else ' (whole step, locally repaired)'}, "
            f"{'modified' if modified else 'exact'} Hessian, GMRES {its} (info {info}, eta "
            f"{eta:.1e})"
        )
        detail = (
            f" (factorise {t_factor:.1f}, GMRES + line search {t_gmres:.1f}, interior "
            f"{time.perf_counter() - ti:.1f})"
        )
        _end_step(logfile, steps, history, extra, ts, r, g, dof, wmul, other, what, detail)
    extra["loads"] = t
    extra["compliance_solves"] = sub.n_solve_iterations
    return steps, history, extra
