"""Newton on many small networks at once: the patch solves of the local refinement.

:class:`cellase.optimize.Newton`'s local refinement relaxes the slack patches
of a network on their own, each with its bonded neighbours held. The patches
are independent (every bond touching a patch belongs to that patch alone), so
their union is one network whose Hessian is block diagonal and whose energy
is a sum over patches. :class:`PatchNewton` runs one Newton per patch — each
with its own step, its own exact-or-modified Hessian and its own line search,
exactly the iteration of a :class:`~cellase.optimize.Newton` on that patch
alone — but evaluates, assembles and factorises all of them together: one
NumPy evaluation of the union per line-search trial, one sparse
factorisation of the block-diagonal Hessian per Newton iteration (whose
pivots tell which patches' exact Hessians are positive definite,
:meth:`cellase.linalg.SPDFactor.pivots`). On a 2,000-cell monolayer a local
step is ~6,000 patch solves; as ASE optimisers of their own they cost ≈ 5 ms
of Python each.

:func:`bracketing_line_search` is the line search of every Newton step of
cellase, vectorised over independent groups (one group: a global step).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from . import law
from .calculators.network import HessianPattern, bond_vectors
from .linalg import HAVE_QDLDL, NotPositiveDefiniteError, SymbolicCache, factorize
from .topology import Bonds

__all__ = ["PatchNewton", "bracketing_line_search"]

#: Trials of one line search before it keeps the best point seen.
LINE_SEARCH_TRIALS = 40

#: A patch system is rebuilt over its unconverged patches once they hold
#: less than this fraction of its bonds (the converged ones stop costing).
SHRINK_BELOW = 0.5


def bracketing_line_search(
    evaluate: Callable[[NDArray], tuple[NDArray, NDArray, NDArray]],
    e0: NDArray,
    slope: NDArray,
    f0_norm: NDArray,
    searched: NDArray | None = None,
) -> tuple[NDArray, bool, NDArray]:
    """Step lengths α near the line minimum of each of independent groups.

    Each group g works on φ_g(α) = E_g and φ_g'(α) = −f_g(α)·p_g:
    α = 1 is kept when it satisfies Armijo and |φ'(α)| ≤ ¼|φ'(0)| (the
    Newton step near convergence: one evaluation); an overshoot past the
    line minimum (φ' > 0 — typically bonds crossing the tension/compression
    kink) is bracketed and refined by secant steps on φ', an undershoot
    extended (α ≤ 16). This damps the kink chatter that a plain backtracking
    search lets cycle. When energy differences are below round-off
    (64 ε |E_g|), a step that lowers the force norm is accepted. A group that
    finds none of these in :data:`LINE_SEARCH_TRIALS` trials (or whose
    bracket closes) takes its lowest Armijo point, else its last trial.

    Parameters
    ----------
    evaluate : callable
        ``evaluate(alpha) -> (e, d, f_norm)``, arrays of shape (groups,): the
        energy, φ' and force norm of every group at its step length
        ``alpha[g]`` (each group's values depend on its own α only).
    e0, slope, f0_norm : ndarray, shape (groups,)
        φ(0), φ'(0) < 0 and the force norm at α = 0.
    searched : ndarray of bool, optional
        The groups to search (default all); the others stay at α = 0.

    Returns
    -------
    alpha : ndarray, shape (groups,)
        The step lengths taken.
    stale : bool
        The last call of *evaluate* was not at *alpha* (some groups went back
        to their best point): evaluate once more to have the state there.
    failed : ndarray of bool
        Groups that found no decrease (they keep their last trial).

    Examples
    --------
    Two parabolas, E = (α − 1)² − 1 and E = 4 (α − 1/8)² (minima at 1 and 1/8):

    >>> import numpy as np
    >>> c, s = np.array([1.0, 4.0]), np.array([1.0, 0.125])
    >>> def evaluate(a):
    ...     return c * ((a - s) ** 2 - s**2), 2 * c * (a - s), np.abs(2 * c * (a - s))
    >>> e0, slope = np.zeros(2), -2 * c * s
    >>> alpha, stale, failed = bracketing_line_search(evaluate, e0, slope, -slope)
    >>> alpha.round(6).tolist(), stale, failed.tolist()
    ([1.0, 0.125], False, [False, False])
    """
    e0 = np.asarray(e0, dtype=float)
    slope = np.asarray(slope, dtype=float)
    n = len(e0)
    pending = np.ones(n, bool) if searched is None else np.array(searched, dtype=bool)
    e_tol = 64 * np.finfo(float).eps * np.maximum(np.abs(e0), 1e-300)
    alpha = np.where(pending, 1.0, 0.0)
    tried = alpha.copy()
    lo, d_lo = np.zeros(n), slope.copy()
    hi, d_hi = np.full(n, np.nan), np.full(n, np.nan)
    bracketed = np.zeros(n, bool)
    best_e, best_a = np.full(n, np.inf), np.full(n, np.nan)
    exhausted = np.zeros(n, bool)
    for _ in range(LINE_SEARCH_TRIALS):
        if not pending.any():
            break
        tried = alpha.copy()
        e, d, f_norm = evaluate(alpha)
        armijo = e <= e0 + 1e-4 * alpha * slope + e_tol
        roundoff = (np.abs(e - e0) <= e_tol) & (f_norm < f0_norm)
        pending &= ~(roundoff | (armijo & (np.abs(d) <= 0.25 * np.abs(slope))))
        better = pending & armijo & (e < best_e)
        best_e[better], best_a[better] = e[better], alpha[better]
        past = pending & (~armijo | (d > 0))  # past the line minimum
        descending = pending & ~past
        hi[past], d_hi[past] = alpha[past], d[past]
        lo[descending], d_lo[descending] = alpha[descending], d[descending]
        bracketed |= past
        new = alpha.copy()
        extend = pending & ~bracketed
        new[extend] = np.minimum(2.0 * alpha[extend], 16.0)
        stuck = extend & (new == lo)
        width = hi - lo
        with np.errstate(invalid="ignore", divide="ignore"):
            closed = pending & bracketed & (width <= 1e-10 * np.maximum(hi, 1.0))
            refine = pending & bracketed & ~closed
            secant = (d_hi > 0) & (d_lo < 0)
            a_new = np.where(secant, lo - d_lo * width / (d_hi - d_lo), 0.5 * (lo + hi))
        low, high = lo + 0.1 * width, hi - 0.1 * width
        new[refine] = np.clip(a_new[refine], low[refine], high[refine])
        exhausted |= stuck | closed
        pending &= ~(stuck | closed)
        alpha = np.where(pending, new, alpha)
    exhausted |= pending  # out of trials: the last one evaluated is where it stands
    alpha[pending] = tried[pending]
    back = exhausted & np.isfinite(best_a)
    alpha[back] = best_a[back]
    return alpha, bool(back.any()), exhausted & ~back


@dataclass
class _System:
    """The union of some patches as one network: free patch nodes first, then held ones."""

    nodes: NDArray  # global index of each local node
    n_free: int  # nodes[:n_free] are the patches' nodes, grouped by patch
    starts: NDArray  # local node range of group g: starts[g]:starts[g + 1]
    labels: NDArray  # the patch (index into the solver's todo) of each group
    i: NDArray  # local bond ends
    j: NDArray
    owner: NDArray  # group of each bond
    law_args: tuple  # (r_a, k_t, k_c, convention) of the bonds
    pattern: HessianPattern
    take: NDArray  # free block of the Hessian: gather of its data
    indices: NDArray
    indptr: NDArray
    diag: NDArray  # positions of the free block's diagonal in its data
    node_group: NDArray  # group of each free node
    dof_group: NDArray  # group of each free DOF

    @property
    def n_groups(self) -> int:
        return len(self.labels)


class PatchNewton:
    """Relax independent patches of a network, each by Newton with its neighbours held.

    Each patch p is the set of nodes labelled p (free); every bond touching
    it joins it to its bonded neighbours, which are held. Patch p is iterated
    until its force norm (2-norm of its free forces, or with ``norm="max"``
    the largest node force) is below ``fmax[p]`` or it has taken
    ``max_steps`` steps — the iteration of
    :class:`cellase.optimize.Newton` (``localize=False``) on the patch alone:
    the exact Hessian where it is positive definite, else the modified one
    (and straight to the modified one on the step after an indefinite one),
    a shift of ``shift`` × the patch's mean diagonal, steps capped at
    ``maxstep`` per node, :func:`bracketing_line_search`. All patches are
    evaluated and factorised together (module docstring).

    Parameters
    ----------
    positions : ndarray, shape (n, 3)
        The whole network [µm] (not modified).
    bonds : Bonds
        Its resolved bonds.
    patch : ndarray of int, shape (n,)
        Patch label of each node, -1 for none (patches are connected
        components of labelled nodes, as made by
        :func:`cellase.optimize.residual_patches`).
    todo : array_like of int
        The patch labels to relax.
    fmax : array_like of float
        Force target of each patch of *todo* [nN].
    activated : bool
        Zero-force lengths ``a r0`` (True) or ``r0``.
    convention : str
        Energy convention (:mod:`cellase.law`).
    maxstep, shift, modified, norm
        As :class:`cellase.optimize.Newton`'s.
    max_steps : int
        Steps of one patch at most.
    solver : {"qdldl", "superlu"}, optional
        Backend of the block-diagonal factorisation; default QDLDL where qdldl
        is installed, else SuperLU (both give the pivots the definiteness
        test needs).

    Attributes
    ----------
    steps : ndarray of int
        Newton steps taken by each patch of *todo*.
    n_factorizations, n_evaluations, n_modified : int
        Factorisations and evaluations of the union, and patch steps that
        took the modified Hessian.
    n_failed : int
        Patch steps whose line search found no decrease (warned about once,
        at the end of :meth:`run`).
    nodes : ndarray of int
        After :meth:`run`: the global indices of the patches' nodes.

    Examples
    --------
    Two patches of a chain 0–1–2–3–4 with its ends held, stretched by 10 %:

    >>> import numpy as np
    >>> from cellase.topology import Bonds
    >>> m = 4
    >>> bonds = Bonds(i=np.arange(m), j=np.arange(1, m + 1), fibre_class=np.zeros(m, int),
    ...               r0=np.ones(m), activation=np.ones(m), k_t=np.full(m, 10.0),
    ...               k_c=np.ones(m), fibre_id=np.zeros(m, int), rows=np.arange(m))
    >>> pos = np.zeros((5, 3))
    >>> pos[:, 0] = [0.0, 1.3, 2.0, 3.3, 4.4]
    >>> solver = PatchNewton(pos, bonds, np.array([-1, 0, -1, 1, -1]), [0, 1], [1e-9, 1e-9],
    ...                      activated=True, convention="force-strain")
    >>> solver.run()[:, 0].round(9).tolist()          # each node midway between its neighbours
    [1.0, 3.2]
    """

    def __init__(
        self,
        positions: NDArray,
        bonds: Bonds,
        patch: NDArray,
        todo,
        fmax,
        *,
        activated: bool,
        convention: str,
        maxstep: float = 10.0,
        shift: float = 1e-10,
        modified: bool = True,
        norm: str = "l2",
        max_steps: int = 200,
        solver: str | None = None,
    ):
        if norm not in ("max", "l2"):
            raise ValueError(f"norm {norm!r} is not known; valid: 'max', 'l2'")
        if solver is None:
            solver = "qdldl" if HAVE_QDLDL else "superlu"
        if solver not in ("qdldl", "superlu"):
            raise ValueError(f"solver {solver!r}: the patch solves need 'qdldl' or 'superlu'")
        self.positions = np.array(positions, dtype=float)
        self.bonds = bonds
        self.patch = np.asarray(patch)
        self.todo = np.asarray(todo, dtype=np.int64)
        self.fmax = np.broadcast_to(np.asarray(fmax, dtype=float), self.todo.shape).copy()
        self.r_a_all = bonds.r_a(activated)
        self.convention = law.check_convention(convention)
        self.maxstep, self.shift, self.modified = float(maxstep), float(shift), bool(modified)
        self.norm, self.max_steps, self.solver = norm, int(max_steps), solver
        self.steps = np.zeros(len(self.todo), dtype=np.int64)
        self._skip_exact = np.zeros(len(self.todo), bool)
        self.n_factorizations = self.n_evaluations = self.n_modified = 0
        self.n_failed = 0
        self._symbolic = SymbolicCache()
        # the bonds of each patch (a bond touching a patch belongs to it alone)
        self._owner = np.where(self.patch[bonds.i] >= 0, self.patch[bonds.i], self.patch[bonds.j])

    # -- the union of patches ---------------------------------------------------
    def _system(self, groups: NDArray) -> _System:
        """The union of the patches ``todo[groups]`` (a sorted index array)."""
        labels = self.todo[groups]
        group_of = np.full(int(self.patch.max()) + 1, -1, dtype=np.int64)
        group_of[labels] = np.arange(len(labels))
        node_group = np.where(self.patch >= 0, group_of[np.maximum(self.patch, 0)], -1)
        rows = np.flatnonzero((self._owner >= 0) & (group_of[np.maximum(self._owner, 0)] >= 0))
        b = self.bonds
        touched = np.zeros(len(self.positions), bool)
        touched[b.i[rows]] = touched[b.j[rows]] = True
        ends = np.flatnonzero(touched)  # (np.unique's result, without its sort)
        inside = node_group[ends] >= 0
        free = ends[inside]
        free = free[np.argsort(node_group[free], kind="stable")]  # grouped, ascending within
        nodes = np.concatenate([free, ends[~inside]])
        local = np.full(len(self.positions), -1, dtype=np.int64)
        local[nodes] = np.arange(len(nodes))
        n_free = len(free)
        starts = np.zeros(len(labels) + 1, dtype=np.int64)
        np.cumsum(np.bincount(node_group[free], minlength=len(labels)), out=starts[1:])
        i, j = local[b.i[rows]], local[b.j[rows]]
        pattern = HessianPattern(i, j, len(nodes))
        # the free DOFs are the first 2 n_free: the free block is the leading one
        m = 2 * n_free
        counts = np.diff(pattern.indptr[: m + 1])
        row = np.repeat(np.arange(m), counts)
        keep = np.flatnonzero(pattern.indices[: pattern.indptr[m]] < m)
        indices = pattern.indices[keep]
        indptr = np.zeros(m + 1, dtype=pattern.indptr.dtype)
        np.cumsum(np.bincount(row[keep], minlength=m), out=indptr[1:])
        diag = np.flatnonzero(indices == row[keep])
        node_group = np.repeat(np.arange(len(labels)), np.diff(starts))
        return _System(
            nodes=nodes,
            n_free=n_free,
            starts=starts,
            labels=groups,
            i=i,
            j=j,
            owner=group_of[self._owner[rows]],
            law_args=(self.r_a_all[rows], b.k_t[rows], b.k_c[rows], self.convention),
            pattern=pattern,
            take=keep,
            indices=indices,
            indptr=indptr,
            diag=diag,
            node_group=node_group,
            dof_group=np.repeat(node_group, 2),
        )

    def _evaluate(self, s: _System, xy: NDArray) -> tuple[NDArray, NDArray]:
        """Energy of each group and the forces on the free DOFs (2 n_free,) at *xy*."""
        d = bond_vectors(xy, s.i, s.j)
        e_bond, f_j = law.energy_and_forces(d, *s.law_args)
        e = np.bincount(s.owner, e_bond, s.n_groups)
        n = len(s.nodes)
        f = np.empty((s.n_free, 2))
        for c in range(2):
            f[:, c] = (np.bincount(s.j, f_j[:, c], n) - np.bincount(s.i, f_j[:, c], n))[: s.n_free]
        self.n_evaluations += 1
        return e, f.ravel()

    def _group_sum(self, s: _System, values: NDArray) -> NDArray:
        """Per-group sums of a per-free-DOF array."""
        return np.add.reduceat(values, 2 * s.starts[:-1]) if s.n_free else np.zeros(0)

    def _force_norm(self, s: _System, f: NDArray) -> NDArray:
        if self.norm == "l2":
            return np.sqrt(self._group_sum(s, f * f))
        node = (f.reshape(-1, 2) ** 2).sum(axis=1)
        return np.sqrt(np.maximum.reduceat(node, s.starts[:-1]))

    def _hessian(
        self, s: _System, d: NDArray, k_exact: NDArray, modified_groups: NDArray
    ) -> sp.csc_matrix:
        """The shifted free block, modified for the groups *modified_groups* (bool).

        *d* and *k_exact* are the bond vectors and exact bond stiffnesses at
        the current positions.
        """
        k = k_exact
        mod = modified_groups[s.owner]
        if mod.any():
            r_a, k_t, k_c, convention = s.law_args
            k = k_exact.copy()
            k[mod] = law.bond_stiffness(
                d[mod], r_a[mod], k_t[mod], k_c[mod], convention, modified=True
            )
        data = s.pattern.assemble(k).data[s.take]
        diag = np.abs(data[s.diag])
        mean = self._group_sum(s, diag) / (2 * np.diff(s.starts))
        scale = np.maximum(mean, np.finfo(float).tiny)
        data[s.diag] += self.shift * scale[s.dof_group]
        m = 2 * s.n_free
        # CSR of a symmetric matrix is its CSC
        return sp.csc_matrix((data, s.indices, s.indptr), shape=(m, m))

    def _direction(self, s: _System, xy: NDArray, f: NDArray, active: NDArray) -> NDArray:
        """Newton directions of the active groups (the exact Hessian where it is PD)."""
        skip = self._skip_exact[s.labels]
        if self.modified:
            try_exact = active & ~skip
            use_mod = ~try_exact
        else:  # always the exact Hessian (the inactive groups': any PSD block will do)
            try_exact = np.zeros(s.n_groups, bool)
            use_mod = ~active
        d = bond_vectors(xy, s.i, s.j)
        k_exact = law.bond_stiffness(d, *s.law_args, modified=False)
        fac = self._factor(s, d, k_exact, use_mod)
        if try_exact.any():
            if fac is None:  # a zero pivot: no patch's exact Hessian is taken
                bad = try_exact
            else:
                nonpositive = np.bincount(s.dof_group, ~(fac.pivots() > 0.0), s.n_groups)
                bad = try_exact & (nonpositive > 0)
            if bad.any():
                self._skip_exact[s.labels[bad]] = True
                fac = self._factor(s, d, k_exact, use_mod | bad, refuse=False)
            self.n_modified += int(np.count_nonzero(bad))
        went_back = active & skip if self.modified else active
        self._skip_exact[s.labels[active & skip]] = False
        self.n_modified += int(np.count_nonzero(went_back))
        p = fac.solve(f)
        p[~active[s.dof_group]] = 0.0
        return p

    def _factor(
        self, s: _System, d: NDArray, k_exact: NDArray, modified_groups: NDArray, refuse=True
    ):
        """Factorise the free block; None at a zero pivot while trying exact Hessians."""
        a = self._hessian(s, d, k_exact, modified_groups)
        self.n_factorizations += 1
        try:
            return factorize(a, self.solver, check_pd=False, symbolic=self._symbolic)
        except NotPositiveDefiniteError:
            if not refuse or modified_groups.all():
                raise
            return None

    # -- the iteration ------------------------------------------------------------
    def run(self) -> NDArray:
        """Relax the patches; the new positions (k, 3) of their nodes, in :attr:`nodes` order.

        Also sets :attr:`nodes`, the global indices of the patches' nodes.
        Run it once per solver (it starts from and moves its own copy of the
        positions).
        """
        pos = self.positions
        s = self._system(np.arange(len(self.todo)))
        self.nodes = s.nodes[: s.n_free].copy()
        xy = np.ascontiguousarray(pos[s.nodes, :2])
        e, f = self._evaluate(s, xy)
        while True:
            g = self._force_norm(s, f)
            active = (g >= self.fmax[s.labels]) & (self.steps[s.labels] < self.max_steps)
            if not active.any():
                break
            if np.count_nonzero(active[s.owner]) < SHRINK_BELOW * len(s.owner):
                pos[s.nodes[: s.n_free], :2] = xy[: s.n_free]
                s = self._system(s.labels[active])
                xy = np.ascontiguousarray(pos[s.nodes, :2])
                e, f = self._evaluate(s, xy)
                active = np.ones(s.n_groups, bool)
            labels = s.labels
            p = self._direction(s, xy, f, active)
            node_step = np.sqrt((p.reshape(-1, 2) ** 2).sum(axis=1))
            largest = np.maximum.reduceat(node_step, s.starts[:-1])
            cap = np.where(largest > self.maxstep, self.maxstep / np.maximum(largest, 1e-300), 1.0)
            node_group = s.node_group
            p = (p.reshape(-1, 2) * cap[node_group][:, None]).ravel()
            slope = -self._group_sum(s, f * p)
            f_norm = np.sqrt(self._group_sum(s, f * f))
            xy0 = xy.copy()
            last = {}

            def trial(alpha, s=s, xy0=xy0, p=p, node_group=node_group, last=last):
                x = xy0.copy()
                x[: s.n_free] += alpha[node_group][:, None] * p.reshape(-1, 2)
                et, ft = self._evaluate(s, x)
                last.update(x=x, e=et, f=ft)
                return et, -self._group_sum(s, ft * p), np.sqrt(self._group_sum(s, ft * ft))

            alpha, stale, failed = bracketing_line_search(trial, e, slope, f_norm, active)
            if stale:
                trial(alpha)
            xy, e, f = last["x"], last["e"], last["f"]
            self.n_failed += int(np.count_nonzero(failed))
            self.steps[labels[active]] += 1
        pos[s.nodes[: s.n_free], :2] = xy[: s.n_free]
        if self.n_failed:
            warnings.warn(
                f"Newton line search found no decrease along {self.n_failed} patch step(s); "
                "kept their shortest trials",
                RuntimeWarning,
                stacklevel=2,
            )
        return pos[self.nodes]
