"""Sparse Newton relaxation of fibre networks, as an ASE optimiser.

Raw Voronoi networks are stiff over four decades: gradient methods need
10⁴–10⁵ iterations on them (LAMMPS CG: 36k–69k force evaluations to 1 pN on a
cell, ``benchmarks/README.md``), while Newton with the exact (or modified)
Hessian and a sparse direct solve needs 20–35 iterations on a cortex with a
stiff membrane and ~50–300 on the default cell, whose very soft membrane
buckles in compression. See :class:`Newton`.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from ase import Atoms
from ase.constraints import FixAtoms, FixCartesian
from ase.optimize.optimize import Optimizer
from numpy.typing import NDArray

__all__ = ["Newton", "fixed_dof_mask"]


def fixed_dof_mask(atoms: Atoms) -> NDArray:
    """Boolean (n, 2) mask of the in-plane DOFs held by the ASE constraints.

    Understands :class:`ase.constraints.FixAtoms` and
    :class:`ase.constraints.FixCartesian`; any other constraint raises
    ``NotImplementedError`` (Newton cannot honour it exactly).
    """
    fixed = np.zeros((len(atoms), 3), bool)
    for c in atoms.constraints:
        if isinstance(c, FixAtoms):
            fixed[c.index] = True
        elif isinstance(c, FixCartesian):
            fixed[c.index] |= np.asarray(c.mask, bool)
        else:
            raise NotImplementedError(
                f"Newton supports FixAtoms and FixCartesian constraints, not "
                f"{type(c).__name__}"
            )
    return fixed[:, :2]


def _factorize(h: sp.csc_matrix, solver: str, require_pd: bool):
    """A solve function for ``h``, or None if *require_pd* and ``h`` is not positive definite.

    SuperLU with a symmetric ordering and diagonal pivoting keeps
    ``P h Pᵀ = L U`` congruent to ``h``, so the signs of U's diagonal give
    its inertia (Sylvester) at no extra cost.
    """
    if solver == "cholmod":
        from sksparse.cholmod import CholmodNotPositiveDefiniteError, cholesky

        try:
            # LLᵀ (supernodal) fails on an indefinite matrix; the simplicial LDLᵀ would not
            return cholesky(h, mode="supernodal")
        except CholmodNotPositiveDefiniteError:
            if require_pd:
                return None
            raise
    try:
        lu = spla.splu(
            h, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
        )
    except RuntimeError:  # exactly singular
        if require_pd:
            return None
        raise
    if require_pd and np.any(lu.U.diagonal() <= 0):
        return None
    return lu.solve


def _resolve_solver(solver: str) -> str:
    if solver not in ("auto", "splu", "cholmod"):
        raise ValueError(f"solver {solver!r} is not known; valid: 'auto', 'splu', 'cholmod'")
    if solver == "auto":
        try:
            import sksparse.cholmod  # noqa: F401
        except ImportError:
            return "splu"
        return "cholmod"
    return solver


class Newton(Optimizer):
    """Sparse Newton minimiser with a modified Hessian and a backtracking line search.

    Each step solves ``(H + σ I) p = f`` over the free in-plane DOFs, where
    ``H`` is the calculator's sparse Hessian with the negative geometric
    stiffness of compressed bonds dropped (positive semi-definite) and ``σ``
    a tiny shift (``shift`` × mean diagonal) that keeps floppy modes — nodes
    held only by slack bonds — solvable. The step is capped at ``maxstep``
    per node and shortened by an Armijo backtracking line search on the
    energy; near convergence, where energy differences drop below round-off,
    a step is also accepted when it lowers the force norm.

    The calculator must provide ``get_hessian(atoms, modified=...)``
    returning the (2n × 2n) in-plane Hessian (as
    :class:`cellase.calculators.NetworkCalculator` does). Constraints:
    ``FixAtoms`` and ``FixCartesian`` (e.g. FA nodes held after their
    prescribed displacement). The z coordinate is never moved.

    Parameters
    ----------
    atoms : ase.Atoms
        The network with its calculator.
    logfile, trajectory : see :class:`ase.optimize.optimize.Optimizer`.
    maxstep : float
        Largest displacement of one node in one step [µm] (default 10).
    shift : float
        Relative diagonal shift for floppy modes (default 1e-10).
    modified : bool
        Default True: use the exact Hessian where it is positive definite
        (quadratic convergence near the minimum) and fall back to the
        modified one, with the negative geometric terms of compressed bonds
        dropped, where it is not. False: always the exact Hessian.
    norm : {"max", "l2"}
        Convergence test of ``run(fmax)``: ASE's largest per-atom force
        (default) or the 2-norm of all free forces (LAMMPS' ``ftol``).
    solver : {"auto", "splu", "cholmod"}
        Sparse direct solver; "auto" uses CHOLMOD where scikit-sparse is
        installed, else SciPy's SuperLU.

    Attributes
    ----------
    n_factorizations : int
        Sparse factorisations so far (an attempt with the exact Hessian that
        turned out indefinite counts too).
    n_evaluations : int
        Energy/force evaluations so far.
    n_modified : int
        Steps that fell back to the modified Hessian.

    Examples
    --------
    >>> from ase.constraints import FixAtoms
    >>> import cellase
    >>> atoms = cellase.build.endothelial_cell(seed=1)
    >>> atoms.calc = cellase.calculators.NetworkCalculator()
    >>> atoms.set_constraint(FixAtoms(mask=atoms.arrays["fa"]))
    >>> Newton(atoms, logfile=None, norm="l2").run(fmax=1e-9)
    True
    """

    defaults = {**Optimizer.defaults, "maxstep": 10.0}

    def __init__(
        self,
        atoms: Atoms,
        logfile=None,
        trajectory=None,
        maxstep: float | None = None,
        shift: float = 1e-10,
        modified: bool = True,
        norm: str = "max",
        solver: str = "auto",
        **kwargs,
    ):
        if norm not in ("max", "l2"):
            raise ValueError(f"norm {norm!r} is not known; valid: 'max', 'l2'")
        if not (shift >= 0):
            raise ValueError(f"shift must be >= 0, got {shift!r}")
        self.maxstep = self.defaults["maxstep"] if maxstep is None else float(maxstep)
        if not self.maxstep > 0:
            raise ValueError(f"maxstep must be > 0 µm, got {maxstep!r}")
        self.shift = float(shift)
        self.modified = bool(modified)
        self.norm = norm
        self.solver = _resolve_solver(solver)
        self.n_factorizations = 0
        self.n_evaluations = 0
        self.n_modified = 0
        super().__init__(atoms, logfile=logfile, trajectory=trajectory, **kwargs)
        if not hasattr(atoms.calc, "get_hessian"):
            raise TypeError(
                "Newton needs a calculator with get_hessian(atoms, modified=...), e.g. "
                f"cellase.calculators.NetworkCalculator; got {type(atoms.calc).__name__}"
            )
        fixed = fixed_dof_mask(atoms)
        self._free = np.flatnonzero(~fixed.ravel())

    def todict(self):
        d = super().todict()
        d.update(shift=self.shift, modified=self.modified, norm=self.norm, solver=self.solver)
        return d

    def gradient_converged(self, gradient: NDArray) -> bool:
        if self.norm == "l2":
            return bool(np.linalg.norm(gradient) < self.fmax)
        return super().gradient_converged(gradient)

    # ------------------------------------------------------------------
    def _shifted_hessian(self, modified: bool) -> sp.csc_matrix:
        free = self._free
        h = self.atoms.calc.get_hessian(self.atoms, modified=modified)[free][:, free].tocsc()
        scale = max(float(np.mean(np.abs(h.diagonal()))), np.finfo(float).tiny)
        return (h + self.shift * scale * sp.identity(len(free), format="csc")).tocsc()

    def _newton_direction(self, f: NDArray) -> NDArray:
        """Solve H p = f with the exact Hessian where it is positive definite, else modified."""
        solve = None
        if self.modified:
            # exact Hessian first: it converges quadratically near the minimum, where it is PD;
            # the modified one (PSD everywhere) would converge only linearly on soft modes
            solve = _factorize(self._shifted_hessian(False), self.solver, require_pd=True)
            self.n_factorizations += 1
        if solve is None:
            solve = _factorize(self._shifted_hessian(self.modified), self.solver, False)
            self.n_factorizations += 1
            self.n_modified += 1
        return solve(f)

    def _evaluate(self, pos: NDArray) -> tuple[float, NDArray]:
        self.atoms.set_positions(pos, apply_constraint=False)
        e = self.atoms.get_potential_energy()
        f = self.atoms.get_forces(apply_constraint=False)[:, :2].ravel()[self._free]
        self.n_evaluations += 1
        return e, f

    def step(self, forces=None):
        atoms = self.atoms
        free = self._free
        pos0 = atoms.get_positions()
        e0, f0 = self._evaluate(pos0)
        if free.size == 0:
            return
        p = self._newton_direction(f0)
        disp = np.zeros(2 * len(atoms))
        disp[free] = p
        largest = float(np.max(np.linalg.norm(disp.reshape(-1, 2), axis=1)))
        if largest > self.maxstep:
            p *= self.maxstep / largest
        self._line_search(pos0, e0, f0, p)

    def _line_search(self, pos0: NDArray, e0: float, f0: NDArray, p: NDArray) -> None:
        """Move to ``pos0 + α p`` with α near the line minimum.

        Works on φ(α) = E and φ'(α) = −f(α)·p (both from one evaluation):
        α = 1 is kept when it satisfies Armijo and |φ'(α)| ≤ ¼|φ'(0)| (the
        Newton step near convergence: one evaluation); an overshoot past the
        line minimum (φ' > 0 — typically bonds crossing the tension/compression
        kink) is bracketed and refined by secant steps on φ', an undershoot
        extended. This damps the kink chatter that a plain backtracking search
        lets cycle. When energy differences are below round-off, a step that
        lowers the force norm is accepted.
        """
        free = self._free
        slope = -float(f0 @ p)  # φ'(0) < 0
        f0_norm = float(np.linalg.norm(f0))
        e_tol = 64 * np.finfo(float).eps * max(abs(e0), 1e-300)
        trial = pos0.copy()
        lo, d_lo = 0.0, slope
        hi = d_hi = None
        best = None  # (energy, alpha) of the lowest Armijo point seen
        alpha = 1.0
        for _ in range(40):
            dx = np.zeros(pos0.shape[0] * 2)
            dx[free] = alpha * p
            trial[:, :2] = pos0[:, :2] + dx.reshape(-1, 2)
            e, f = self._evaluate(trial)
            d = -float(f @ p)
            armijo = e <= e0 + 1e-4 * alpha * slope + e_tol
            if abs(e - e0) <= e_tol and np.linalg.norm(f) < f0_norm:
                return  # round-off regime: the force norm decides
            if armijo and abs(d) <= 0.25 * abs(slope):
                return
            if armijo and (best is None or e < best[0]):
                best = (e, alpha)
            if not armijo or d > 0:  # past the line minimum
                hi, d_hi = alpha, d
            else:  # still descending
                lo, d_lo = alpha, d
            if hi is None:
                alpha = min(2.0 * alpha, 16.0)
                if alpha == lo:
                    break
                continue
            width = hi - lo
            if width <= 1e-10 * max(hi, 1.0):
                break
            if d_hi is not None and d_hi > 0 > d_lo:
                a_new = lo - d_lo * width / (d_hi - d_lo)  # secant root of φ'
            else:
                a_new = 0.5 * (lo + hi)
            alpha = float(np.clip(a_new, lo + 0.1 * width, hi - 0.1 * width))
        if best is not None:
            alpha = best[1]
            dx = np.zeros(pos0.shape[0] * 2)
            dx[free] = alpha * p
            trial[:, :2] = pos0[:, :2] + dx.reshape(-1, 2)
            self._evaluate(trial)
            return
        warnings.warn(
            "Newton line search found no decrease along the step; keeping the shortest trial",
            RuntimeWarning,
            stacklevel=3,
        )
