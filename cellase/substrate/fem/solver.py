"""The FE block's nonlinear solver: Newton, local nonlinear elimination, load increments.

:func:`minimise` is Newton's method on an energy (Levenberg-shifted tangent,
:func:`shifted_solve`; a step cap; Armijo backtracking), for the whole block
or one local region; :class:`LocalRegions` relaxes the unknowns near the
largest residuals with the rest held (nonlinear elimination of creases);
:class:`NeoHookeanEquilibrium` reaches equilibria of the neo-Hookean block by
adaptive load increments; :class:`NewtonInfo` reports a solve. The method:
:mod:`cellase.substrate.fem`. Set the logger ``cellase.substrate.fem`` to
``INFO`` (increments) or ``DEBUG`` (iterations) to follow a solve.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ...errors import GeometryError
from ...linalg import NotPositiveDefiniteError, SymbolicCache, factorize
from ..neohookean import NeoHookeanBoxes
from .assembly import box_volumes
from .mesh import folded_faces

__all__ = [
    "LocalRegions",
    "Minimisation",
    "NeoHookeanEquilibrium",
    "NewtonInfo",
    "Outcome",
    "minimise",
    "shifted_solve",
]

_log = logging.getLogger("cellase.substrate.fem")  # the package's logger, as documented


def shifted_solve(
    a: sp.csc_matrix,
    g: NDArray,
    backend: str,
    start: float = 0.0,
    symbolic: SymbolicCache | None = None,
) -> tuple[NDArray, float]:
    """The Newton step ``−(A + σ D) ⁻¹ g`` and σ, with σ = 0 if A is positive definite.

    Away from equilibrium the tangent of the neo-Hookean block can be
    indefinite (compressed, sheared elements at a patch rim). Then a
    Levenberg shift of the diagonal D = diag(A), σ = 10⁻⁴, 10⁻³, … 1, is
    added until the factorisation finds it positive definite
    (:func:`cellase.linalg.factorize`) and the step descends. The search starts a decade
    below the previous iteration's σ (*start*; each failed attempt costs a
    factorisation). One step of iterative refinement sharpens the solve (the
    block's tangent is ill-conditioned: κ/μ ≈ 714 and a 100:1 element-size ratio).

    Parameters
    ----------
    a : scipy.sparse.csc_matrix
        The tangent [nN/µm].
    g : ndarray
        The gradient [nN].
    backend : str
        Sparse backend (:mod:`cellase.linalg`).
    start : float
        The previous iteration's shift.
    symbolic : SymbolicCache, optional
        CHOLMOD's analyses of the tangent's pattern.

    Returns
    -------
    step : ndarray
        The step [µm] (zero if even σ = 1 gives no descent).
    sigma : float
        The shift used (1.0 if none worked).
    """
    diag = sp.diags(np.abs(a.diagonal()))
    ladder = (0.0, 1e-4, 1e-3, 1e-2, 1e-1, 1.0)
    first = 0 if start <= 1e-4 else ladder.index(min(ladder, key=lambda v: abs(v - start))) - 1
    for sigma in ladder[first:]:
        mat = a if sigma == 0.0 else (a + sigma * diag).tocsc()
        try:
            solver = factorize(mat, backend, symbolic=symbolic)
        except NotPositiveDefiniteError:
            continue
        x = solver.solve(g)
        x += solver.solve(g - mat @ x)
        if float(g @ x) > 0.0:
            return -x, sigma
    return np.zeros_like(g), 1.0


# -- Newton minimisation with local nonlinear elimination ---------------------------------


@dataclass
class Minimisation:
    """An energy minimisation in unknowns z: the whole block's or one local region's.

    ``energy(z)`` is ``inf`` where an element inverts; ``gradient`` and
    ``hessian`` may raise :class:`GeometryError` there. ``move(s)`` is the
    largest nodal displacement [µm] that a step s of the unknowns causes.
    ``noise`` is the round-off of ``energy`` [nN·µm].
    """

    energy: Callable[[NDArray], float]
    gradient: Callable[[NDArray], NDArray]
    hessian: Callable[[NDArray], sp.spmatrix]
    move: Callable[[NDArray], float]
    noise: float


@dataclass
class Outcome:
    """The end of a :func:`minimise` run: converged (``failure`` None) or why not."""

    z: NDArray  #: the last accepted iterate (its energy never exceeds the start's)
    energy: float
    gradient: NDArray | None  #: at z (None if it could not be evaluated)
    iterations: int
    residual: float
    failure: str | None


def minimise(
    prob: Minimisation,
    z: NDArray,
    *,
    tol: float,
    max_iter: int,
    max_step: float,
    backend: str,
    relax: Callable[[NDArray, NDArray, float], tuple[NDArray, float]] | None = None,
    symbolic: SymbolicCache | None = None,
    label: str = "newton",
) -> Outcome:
    """Newton's method on ``prob``: shifted tangent, step cap, Armijo backtracking.

    Each iteration solves with the tangent (Levenberg-shifted where it is
    indefinite, :func:`shifted_solve`), caps the step so that no node moves
    more than ``max_step`` [µm], and backtracks on the energy (an inverted
    element has infinite energy, so a step never inverts one). Where the
    energy change is at round-off (``prob.noise``) a step that lowers the
    force norm is accepted instead. Converged when every gradient component is
    below ``tol``.

    Past ``max_iter`` iterations it goes on only while each iteration cuts
    the residual tenfold (an iteration that is converging quadratically is
    not thrown away), up to ``2 max_iter``.

    ``relax(z, g, res) -> (z, energy)`` runs after a *poor* step (one that
    the step cap or the backtracking shortened, or whose energy change was
    off the quadratic model's by more than 50 %): the block's nonlinear
    elimination of local snap-throughs. It must not raise the energy.
    Each iteration is logged (``logging.DEBUG``, logger ``cellase.substrate.fem``).

    Parameters
    ----------
    prob : Minimisation
        The energy, its derivatives and the step measure.
    z : ndarray
        The start.
    tol : float
        Converged when every gradient component is below this [nN].
    max_iter : int
        Iteration budget (see above).
    max_step : float
        Largest nodal move of one iteration [µm].
    backend : str
        Sparse backend (:mod:`cellase.linalg`).
    relax : callable, optional
        The nonlinear elimination after a poor step (see above).
    symbolic : SymbolicCache, optional
        CHOLMOD's analyses of the tangent's pattern.
    label : str
        Prefix of the log lines.

    Returns
    -------
    Outcome
    """
    e = prob.energy(z)
    res, g, poor, sigma = math.inf, None, False, 0.0
    history: list[float] = []
    for it in range(2 * max_iter + 1):
        try:
            g = prob.gradient(z)
        except GeometryError:
            return Outcome(z, e, None, it, res, "an element is inverted at the start")
        res = float(np.abs(g).max()) if g.size else 0.0
        if poor and relax is not None and res >= tol:
            z, e = relax(z, g, res)
            g = prob.gradient(z)
            res = float(np.abs(g).max())
        if res < tol:
            return Outcome(z, e, g, it, res, None)
        history.append(res)
        # past max_iter only while converging fast (each iteration cuts the residual tenfold)
        if it >= max_iter and (it == 2 * max_iter or not res < 0.1 * history[-2]):
            return Outcome(z, e, g, it, res, f"not converged in {max_iter} iterations")
        try:
            hess = prob.hessian(z)
        except GeometryError:
            return Outcome(z, e, g, it, res, "an element is inverted")
        step, sigma = shifted_solve(hess, g, backend, sigma, symbolic)
        slope = float(g @ step)
        if not slope < 0.0:  # no descent direction even with the largest shift
            return Outcome(z, e, g, it, res, "no descent direction")
        largest = prob.move(step)
        alpha = min(1.0, max_step / largest) if largest > 0.0 else 1.0
        g_norm = float(np.linalg.norm(g))
        while True:  # backtracking on the energy (inversion -> inf -> shorter step)
            trial = z + alpha * step
            e_new = prob.energy(trial)
            if e_new <= e + 1e-4 * alpha * slope:
                break
            if abs(e_new - e) <= prob.noise:  # round-off: the force norm decides
                try:
                    g_new = prob.gradient(trial)
                except GeometryError:
                    g_new = None
                if g_new is not None and np.linalg.norm(g_new) < g_norm:
                    break
            if alpha < 1e-8:
                return Outcome(z, e, g, it, res, "the line search found no lower energy")
            alpha *= 0.5
        predicted = -(alpha * slope + 0.5 * alpha**2 * float(step @ (hess @ step)))
        off_model = predicted > 100.0 * prob.noise and abs((e - e_new) / predicted - 1.0) > 0.5
        poor = alpha < 1.0 or off_model
        _log.debug(
            "%s %d: residual %.3e nN, energy %.10g nN·µm, step %.3g µm (alpha %.3g), "
            "shift %.0e, actual/predicted decrease %.3g",
            label, it, res, e_new, alpha * largest, alpha, sigma,
            (e - e_new) / predicted if predicted > 0 else math.nan,
        )  # fmt: skip
        z, e = trial, e_new
    raise AssertionError("unreachable: the loop returns by it == 2 max_iter")


class LocalRegions:
    """Interior unknowns near the largest residuals, and local minimisations over them.

    The nonlinear elimination of the neo-Hookean block's Newton solve: at a
    patch rim that a large FA displacement compresses, the free surface
    folds (a crease; it snaps through between neighbouring load levels).
    The global Newton iteration then crawls, each step valid only over a few
    nm of the fold, and each costing a factorisation of the whole block.
    Here, the unknowns within ``radius`` of those whose residual is at least
    ``frac`` of the largest are relaxed with the rest of the block held
    fixed, by the same Newton iteration on the few elements they touch
    (milliseconds per iteration); the energy only decreases.

    Parameters
    ----------
    p : ndarray, shape (3, n_nodes)
        Reference node coordinates [µm].
    t : ndarray, shape (8, n_elements)
        The block's box elements.
    hom : ndarray, shape (3 n_nodes,)
        The pre-stretched state's nodal displacement [µm].
    prol : scipy.sparse matrix, shape (3 n_nodes, n_reduced)
        Prolongation of the reduced unknowns ``r`` (interior, then FA DOFs):
        the nodal displacement is ``hom + prol @ r``.
    prol_interior : scipy.sparse matrix, shape (3 n_nodes, n_i)
        Its interior columns.
    free_node : ndarray of int, shape (n_i,)
        The node of each interior unknown.
    c10, d1 : float
        The neo-Hookean constants [kPa], [1/kPa].
    energy_noise : float
        Round-off of the block's energy [nN·µm].
    volume : float
        The block's volume [µm³] (the local noise is its share of energy_noise).
    max_step : float
        Newton's cap on a nodal move per iteration [µm].
    backend : str
        Sparse factorisation backend (:mod:`cellase.linalg`).
    radius : float
        Radius of a region around each large residual [µm].
    frac : float
        Residuals at least this fraction of the largest seed a region.

    Attributes
    ----------
    solves, iterations : int
        Local relaxations run, and their Newton iterations together.
    """

    def __init__(
        self,
        p: NDArray,
        t: NDArray,
        hom: NDArray,
        prol: sp.spmatrix,
        prol_interior: sp.spmatrix,
        free_node: NDArray,
        c10: float,
        d1: float,
        *,
        energy_noise: float,
        volume: float,
        max_step: float,
        backend: str,
        radius: float,
        frac: float = 0.1,
    ):
        from scipy.spatial import cKDTree

        self.p, self.t = p, t
        self.hom, self.prol_reduced = hom, prol
        self.c10, self.d1 = c10, d1
        self.energy_noise, self.volume = energy_noise, volume
        self.max_step, self.backend = max_step, backend
        self.radius, self.frac = float(radius), float(frac)
        self.prol = prol_interior.tocsc()
        self.xyz = p[:, free_node].T  # (n_i, 3): the node of each interior unknown
        self.tree = cKDTree(self.xyz)
        nn, ne = p.shape[1], t.shape[1]
        self.node_elements = sp.csr_matrix(
            (np.ones(8 * ne), (t.T.ravel(), np.repeat(np.arange(ne), 8))), shape=(nn, ne)
        )
        self.solves = 0
        self.iterations = 0

    def region(self, g_interior: NDArray) -> NDArray[np.int64]:
        """Interior unknowns within ``radius`` of those with ``|g| ≥ frac · max |g|``."""
        top = float(np.abs(g_interior).max())
        hot = np.flatnonzero(np.abs(g_interior) >= self.frac * top)
        centres = np.unique(self.xyz[hot], axis=0)
        near = self.tree.query_ball_point(centres, self.radius)
        return np.unique(np.concatenate([np.asarray(k, dtype=np.int64) for k in near]))

    def relax(self, r: NDArray, dofs: NDArray, tol: float, max_iter: int) -> NDArray:
        """r with its interior unknowns ``dofs`` minimised, every other unknown held."""
        pl = self.prol[:, dofs]
        plt = pl.T.tocsr()
        nodes = np.unique(pl.indices // 3)
        elements = np.unique(self.node_elements[nodes].indices)
        t_local = self.t[:, elements]
        local = NeoHookeanBoxes(self.p, t_local, self.c10, self.d1)
        x0 = self.hom + self.prol_reduced @ r
        z0 = r[dofs]
        # round-off of the local energy: that of the block's share of it, or ~1e-13 of it
        noise = self.energy_noise * float(box_volumes(self.p, t_local).sum()) / self.volume
        noise += 1e-13 * abs(local.energy(x0))

        def field(z):
            return x0 + pl @ (z - z0)

        prob = Minimisation(
            energy=lambda z: local.energy(field(z)),
            gradient=lambda z: plt @ local.gradient(field(z)),
            hessian=lambda z: (plt @ local.hessian(field(z)) @ pl).tocsc(),
            move=lambda s: float(np.abs(pl @ s).max()),
            noise=noise,
        )
        out = minimise(
            prob, z0, tol=tol, max_iter=max_iter, max_step=self.max_step,
            backend=self.backend, label="  local",
        )  # fmt: skip
        _log.debug(
            "  local: %d unknowns, %d elements, %d iterations, residual %.3e nN%s",
            len(dofs), len(elements), out.iterations, out.residual,
            "" if out.failure is None else f" ({out.failure})",
        )  # fmt: skip
        self.solves += 1
        self.iterations += out.iterations
        r = r.copy()
        r[dofs] = out.z  # converged or not, never above the start's energy
        return r


# -- the neo-Hookean block's equilibria ---------------------------------------------------


@dataclass(frozen=True)
class NewtonInfo:
    """How a nonlinear equilibrium solve of the block went."""

    iterations: int  #: Newton iterations, all increments
    residual: float  #: max |∂Π/∂r| over the unknowns at the end [nN]
    energy: float  #: Π − Π(pre-stretched) [nN·µm]
    wall_time: float  #: seconds
    increments: int = 1  #: converged load increments
    failed_increments: int = 0  #: increments that failed and were halved
    local_solves: int = 0  #: local relaxations (nonlinear elimination) run
    local_iterations: int = 0  #: Newton iterations of those, all together
    #: top-surface faces folded over (a corner's in-plane area ≤ 0: the surface overhangs
    #: itself, as in a crease; no self-contact is modelled, so it may overlap itself there)
    folded_faces: int = 0


class NeoHookeanEquilibrium:
    """Equilibria of the neo-Hookean block: Newton with adaptive load increments.

    Works on the reduced unknowns ``r = [interior; 2 per FA]`` of a bound
    block (the nodal displacement from the unstretched block is
    ``hom + prol @ r``). :meth:`solve` reaches a new FA displacement or load
    target from an equilibrium by load increments (:meth:`increment`), each a
    tangent predictor and a Newton correction (:meth:`newton`: :func:`minimise`
    with the nonlinear elimination of :class:`LocalRegions`).

    Parameters
    ----------
    nh : NeoHookeanBoxes
        The block's material and elements.
    p : ndarray, shape (3, n_nodes)
        Reference node coordinates [µm].
    t : ndarray, shape (8, n_elements)
        The box elements.
    prol : scipy.sparse.csr_matrix, shape (3 n_nodes, n_reduced)
        Prolongation of the reduced unknowns to the nodal DOFs.
    free : ndarray of int, shape (n_i,)
        The nodal DOF of each interior unknown.
    hom : ndarray, shape (3 n_nodes,)
        The homogeneous pre-stretched state [µm].
    positions : ndarray, shape (n, 2)
        FA positions [µm] (for the message of a failed solve).
    faces : ndarray, shape (4, m)
        The top faces (:func:`~cellase.substrate.fem.mesh.top_faces`).
    max_step : float
        Newton's cap on a nodal move per iteration [µm].
    energy_noise : float
        Round-off of the block's energy [nN·µm].
    volume : float
        The block's volume [µm³].
    backend : str
        Sparse factorisation backend (:mod:`cellase.linalg`).
    newton_tol : float
        Converged when every residual component is below this [nN].
    max_newton : int
        Most Newton iterations per load increment.
    symbolic : SymbolicCache, optional
        CHOLMOD's analyses of the tangent's patterns, reused by every step.

    Attributes
    ----------
    e_pre : float
        Energy of the pre-stretched state [nN·µm].
    local : LocalRegions or None
        The nonlinear elimination (built at the first solve).
    failed_at : ndarray or None
        Where the last failed increment failed (a point [µm]).
    """

    def __init__(
        self,
        nh: NeoHookeanBoxes,
        p: NDArray,
        t: NDArray,
        prol: sp.csr_matrix,
        free: NDArray,
        hom: NDArray,
        positions: NDArray,
        faces: NDArray,
        *,
        max_step: float,
        energy_noise: float,
        volume: float,
        backend: str,
        newton_tol: float,
        max_newton: int,
        symbolic: SymbolicCache | None = None,
    ):
        self.nh = nh
        self.p, self.t = p, t
        self.prol = prol
        self.n_i = len(free)
        self.hom = hom
        self.positions = positions
        self.top_faces = faces
        self.max_step = max_step
        self.energy_noise = energy_noise
        self.volume = volume
        self.backend = backend
        self.newton_tol = newton_tol
        self.max_newton = max_newton
        self.symbolic = symbolic
        self.e_pre = nh.energy(hom)
        self.free_node = free // 3  # the node of each interior unknown
        self.prol_interior = prol[:, : self.n_i].tocsr()
        self.local: LocalRegions | None = None  # built at the first nonlinear solve
        self.failed_at: NDArray | None = None  # where the last increment failed

    def full(self, r: NDArray) -> NDArray:
        """Full nodal displacement (3 n_nodes,) from the pre-stretched state plus P r."""
        return self.hom + self.prol @ r

    def reduced_hessian(self, r: NDArray) -> sp.csc_matrix:
        """The tangent ``Pᵀ H P`` in the reduced unknowns at state r."""
        return (self.prol.T @ self.nh.hessian(self.full(r)) @ self.prol).tocsc()

    def load_of(self, r: NDArray) -> NDArray:
        """The FA loads (force on the substrate, 2n) that hold state r in equilibrium."""
        return (self.prol.T @ self.nh.gradient(self.full(r)))[self.n_i :]

    def newton(
        self, r: NDArray, fixed_fa: bool, loads: NDArray | None = None
    ) -> tuple[NDArray | None, int, float, str | None]:
        """Minimise Π(hom + P r) − loads·U over the interior (and the FA DOFs unless fixed).

        :func:`minimise` with the nonlinear elimination of local snap-throughs
        (:class:`LocalRegions`). Returns (r, iterations, residual, None) or,
        when it does not converge within ``max_newton`` iterations (or finds no
        descent), (None, iterations, residual, why); the caller shortens the
        increment.
        """
        nh = self.nh
        n_i = self.n_i
        n_z = n_i if fixed_fa else len(r)
        ext = np.zeros(n_z)
        if loads is not None:
            ext[n_i:] = loads
        prol = self.prol_interior if fixed_fa else self.prol
        base = r.copy()

        def state(z):  # the reduced state r with its unknowns z (the FA DOFs from base if fixed)
            rr = base.copy()
            rr[:n_z] = z
            return rr

        def full(z):
            return self.full(state(z))

        def gradient(z):
            return (prol.T @ nh.gradient(full(z))) - ext

        prob = Minimisation(
            energy=lambda z: nh.energy(full(z)) - ext @ z,
            gradient=gradient,
            hessian=lambda z: (prol.T @ nh.hessian(full(z)) @ prol).tocsc(),
            move=lambda s: float(np.abs(prol @ s).max()),
            noise=self.energy_noise,
        )
        if self.local is None:
            self.local = LocalRegions(
                self.p, self.t, self.hom, self.prol, self.prol_interior, self.free_node,
                nh.c10, nh.d1, energy_noise=self.energy_noise, volume=self.volume,
                max_step=self.max_step, backend=self.backend, radius=3.0 * self.max_step,
            )  # fmt: skip
        local = self.local

        def relax(z, g, res):
            dofs = local.region(g[:n_i])
            if len(dofs) > n_i // 4:  # not local: leave it to the global iteration
                return z, prob.energy(z)
            rr = local.relax(
                state(z), dofs, tol=max(self.newton_tol, 1e-3 * res), max_iter=self.max_newton
            )
            return rr[:n_z], prob.energy(rr[:n_z])

        out = minimise(
            prob, r[:n_z].copy(), tol=self.newton_tol, max_iter=self.max_newton,
            max_step=self.max_step, backend=self.backend, relax=relax, symbolic=self.symbolic,
        )  # fmt: skip
        if out.failure is not None:
            if out.gradient is not None and n_i:  # where the residual is largest
                self.failed_at = self.p[:, self.free_node[np.argmax(np.abs(out.gradient[:n_i]))]]
            return None, out.iterations, out.residual, out.failure
        return state(out.z), out.iterations, out.residual, None

    def increment(
        self, r0: NDArray, target: NDArray, fixed_fa: bool
    ) -> tuple[NDArray | None, int, float, str | None]:
        """One load increment from the equilibrium r0 to ``target`` (see :meth:`solve`)."""
        n_i = self.n_i
        if not fixed_fa:  # the first Newton step (full tangent) is the predictor
            return self.newton(r0, False, target)
        # tangent predictor: the interior's linear response to the moved patches
        try:
            kred = self.reduced_hessian(r0)
            g0 = self.prol.T @ self.nh.gradient(self.full(r0))
            solver = factorize(kred[:n_i, :n_i], self.backend, symbolic=self.symbolic)
        except (NotPositiveDefiniteError, GeometryError):
            return None, 0, math.inf, "the tangent at the start is not positive definite"
        r = r0.copy()
        r[n_i:] = target
        r[:n_i] -= solver.solve(g0[:n_i] + kred[:n_i, n_i:] @ (target - r0[n_i:]))
        if not math.isfinite(self.nh.energy(self.full(r))):
            j_min, theta = self.nh.jacobians(self.full(r))
            worst = int(np.argmin(np.minimum(j_min, theta)))
            self.failed_at = self.p[:, self.t[:, worst]].mean(axis=1)
            return None, 0, math.inf, "the tangent predictor inverts an element"
        return self.newton(r, True)

    def solve(self, r0: NDArray, target: NDArray, fixed_fa: bool) -> tuple[NDArray, NewtonInfo]:
        """Equilibrium from the equilibrated state r0 to a new FA displacement or load target.

        ``fixed_fa``: target = FA displacements (2n,), else FA loads (2n,).
        r0 is an equilibrium state (under its own FA displacements or loads).
        Adaptive load stepping along the straight path from r0's FA
        displacements (loads) to the target: each increment is a tangent
        predictor (the interior's response to the moved patches, or the first
        full Newton step under the added load) corrected by :meth:`newton`;
        an increment that fails (an inverting predictor, no convergence) is
        halved and restarted from the last converged state, and after an
        increment that converged in few iterations the next one is doubled.
        Gives up (:class:`GeometryError`, naming where it failed and the FA
        next to it) when the increment falls below ``2⁻¹⁰`` of the path.
        Returns the equilibrium state and how the solve went.
        """
        n_i = self.n_i
        t_start = time.perf_counter()
        start = r0[n_i:].copy() if fixed_fa else self.load_of(r0)
        t, dt, r = 0.0, 1.0, r0
        iterations = increments = failed = 0
        local0 = (self.local.solves, self.local.iterations) if self.local else (0, 0)
        res, why = math.inf, None
        while t < 1.0:
            dt = min(dt, 1.0 - t)  # (a halving must shorten the actual increment)
            t1 = 1.0 if dt == 1.0 - t else t + dt
            goal = target if t1 == 1.0 else start + t1 * (target - start)
            out, its, res, why = self.increment(r, goal, fixed_fa)
            iterations += its
            _log.info(
                "increment %.4g -> %.4g of the path: %s after %d iterations, residual %.3e nN",
                t, t1, "converged" if out is not None else f"failed ({why})", its, res,
            )  # fmt: skip
            if out is None:
                failed += 1
                dt *= 0.5
                if dt < 2.0**-10:
                    raise GeometryError(self.no_equilibrium_message(t, fixed_fa, res, why))
                continue
            r, t = out, t1
            increments += 1
            if its <= self.max_newton // 3:
                dt *= 2.0
        local = self.local
        d = self.full(r)
        info = NewtonInfo(
            iterations=iterations,
            residual=res,
            energy=self.nh.energy(d) - self.e_pre,
            wall_time=time.perf_counter() - t_start,
            increments=increments,
            failed_increments=failed,
            local_solves=(local.solves - local0[0]) if local else 0,
            local_iterations=(local.iterations - local0[1]) if local else 0,
            folded_faces=len(folded_faces(self.p, self.top_faces, d)),
        )
        return r, info

    def no_equilibrium_message(self, t: float, fixed_fa: bool, res: float, why: str | None) -> str:
        """The message of a failed solve: how far it got, where the residual is largest."""
        what = "FA displacements" if fixed_fa else "FA loads"
        where = ""
        if self.failed_at is not None:
            x = self.failed_at
            fa = int(np.argmin(np.linalg.norm(self.positions - x[:2], axis=1)))
            kind = "inverted element" if why and "inverts" in why else "largest residual"
            where = (
                f"; the {kind} is at ({x[0]:.2f}, {x[1]:.2f}, {x[2]:.2f}) µm, next to FA {fa} "
                f"at {self.positions[fa].round(2).tolist()} µm"
            )
        return (
            f"the neo-Hookean block found no equilibrium on the way to the target {what}: "
            f"converged to {100 * t:.1f} % of the way, then even an increment of 2^-10 of it "
            f"failed ({why}; last residual {res:.3g} nN){where}. The FA displacements or "
            "loads are too large for the mesh near the patches: refine h, or reduce them"
        )
