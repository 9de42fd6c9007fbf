"""One pyramid level of the registration: its objective and the optimisers.

:class:`Level` sums the image term(s), the regularisation and the
inverse-consistency terms of one coarse-to-fine level;
:func:`solve_lm` (Levenberg–Marquardt) and :func:`solve_lbfgs` minimise it
(the registration module docstring, "Optimiser").
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from ..errors import ParameterError
from .bspline import BSplineGrid
from .regularization import Consistency, bending_matrix, regularization_matrix
from .similarity import ImageTerm

__all__ = ["FTOL", "Level", "solve_lbfgs", "solve_lm"]

#: A level also stops when a step lowers the objective by less than this fraction.
FTOL = 1e-6


# -- the objective of one level ------------------------------------------------------------


class Level:
    """The objective of one pyramid level: image term(s), regularisation, consistency.

    The unknown z stacks the flat coefficients [level px] of the forward
    transform and, when bidirectional, of the backward one (:meth:`split`).

    Parameters
    ----------
    images : (reference, deformed)
        The level's images (normalised intensities), arrays or their
        :class:`~cellase.tfm.pyramid.CubicImage` interpolants.
    mask : (ny, nx) bool array or None
        Pixels of the similarity (None: all).
    grid : BSplineGrid
        Over the level's image shape.
    full_grid : BSplineGrid
        The same intervals over the full-resolution image: the
        regularisation is integrated there, in full-resolution pixels.
    scale : (s_y, s_x)
        Full-resolution pixels per level pixel.
    weights : (w_c, w_div, w_curl)
        Consistency (> 0: bidirectional), divergence and curl weights.
    bending : float
        Thin-plate bending weight w_b (default 0).

    Attributes
    ----------
    size : int
        Length of z.
    bidirectional : bool
        Whether the backward transform is registered too.

    Examples
    --------
    >>> from cellase.tfm.bspline import BSplineGrid
    >>> img = np.random.default_rng(0).random((16, 16))
    >>> grid = BSplineGrid((16, 16), 1)
    >>> level = Level((img, img), None, grid, grid, (1.0, 1.0), (0.0, 0.0, 0.0))
    >>> f, sims, states = level.value(np.zeros(level.size))
    >>> level.size, round(f, 12)
    (32, 0.0)
    """

    def __init__(
        self,
        images: tuple[NDArray, NDArray],
        mask: NDArray | None,
        grid: BSplineGrid,
        full_grid: BSplineGrid,
        scale: tuple[float, float],
        weights: tuple[float, float, float],
        bending: float = 0.0,
    ) -> None:
        wc, wd, wr = weights
        ref, dfm = images
        self.grid = grid
        self.m = grid.size[0] * grid.size[1]
        self.bidirectional = wc > 0.0
        self.terms = [ImageTerm(ref, dfm, mask, grid)]
        self.cons = None
        if self.bidirectional:
            self.terms.append(ImageTerm(dfm, ref, mask, grid))
            self.cons = Consistency(grid, scale, wc)
        sdiag = np.repeat([scale[1], scale[0]], self.m)  # level px → full px per component
        q = regularization_matrix(full_grid, wd, wr) if (wd or wr) else None
        if bending > 0.0:
            qb = bending * bending_matrix(full_grid)
            q = qb if q is None else q + qb
        self.reg = None if q is None else sdiag[:, None] * q * sdiag[None, :]
        self.size = 2 * self.m * len(self.terms)

    def split(self, z: NDArray) -> list[NDArray]:
        n = 2 * self.m
        return [z[k * n : (k + 1) * n] for k in range(len(self.terms))]

    def change_maps(self, step: NDArray) -> list[NDArray]:
        """Per image term, ``max(|Δu_x|, |Δu_y|)`` [level px] of a step at its mask pixels."""
        shape = self.grid.coef_shape
        return [
            t.change_map(c.reshape(shape))
            for t, c in zip(self.terms, self.split(step), strict=True)
        ]

    def field_change(self, step: NDArray, states, maps: list[NDArray] | None = None) -> float:
        """max |Δu| [level px] of a coefficient step over the pixels that see the image.

        (Pixels mapped outside the image do not constrain the field there;
        the weakly determined corner control points may still drift.)
        ``maps``: :meth:`change_maps` of the step, if already computed.
        """
        maps = self.change_maps(step) if maps is None else maps
        pairs = zip(self.terms, maps, states, strict=False)  # states: consistency ones last
        return max(t.field_change(d, st) for t, d, st in pairs)

    def _pairs(self, z: NDArray):
        u, v = self.split(z)
        return ((u, v, 0, 2 * self.m), (v, u, 2 * self.m, 0))

    def value(self, z: NDArray, derivatives: bool = True):
        """(E, image similarities, states); E = inf if an image term has no pixel left."""
        f, sims, states = 0.0, [], []
        for term, c in zip(self.terms, self.split(z), strict=True):
            fi, st = term.value(c.reshape(self.grid.coef_shape), derivatives)
            f += fi
            sims.append(fi)
            states.append(st)
        if not math.isfinite(f):
            return math.inf, sims, None
        if self.reg is not None:
            f += sum(float(c @ self.reg @ c) for c in self.split(z))
        if self.bidirectional:
            for a, b, _, _ in self._pairs(z):
                fc, st = self.cons.value(a, b)
                f += fc
                states.append(st)
        return f, sims, states

    def derivatives(self, z: NDArray, states, hessian: bool = True):
        """Exact gradient (size,) and Gauss–Newton Hessian of E at z."""
        n = 2 * self.m
        g = np.zeros(self.size)
        h = np.zeros((self.size, self.size)) if hessian else None
        k = len(self.terms)
        for i, term in enumerate(self.terms):
            gi, hi = term.derivatives(states[i], hessian)
            sl = slice(i * n, (i + 1) * n)
            g[sl] += gi
            if self.reg is not None:
                g[sl] += 2.0 * self.reg @ z[sl]
            if hessian:
                h[sl, sl] += hi if self.reg is None else hi + 2.0 * self.reg
        if self.bidirectional:
            for (_, _, oa, ob), st in zip(self._pairs(z), states[k:], strict=True):
                gc, hc = self.cons.derivatives(st, oa, ob, self.size)
                g += gc
                if hessian:
                    h += hc
        return g, h


# -- optimisers ----------------------------------------------------------------------------


def _start(level: Level, z: NDArray):
    f, sims, states = level.value(z)
    if states is None:
        raise ParameterError("no pixel of the reference maps inside the deformed image")
    return f, sims, states


def solve_lm(level: Level, z: NDArray, tol: float, max_iter: int):
    """Levenberg–Marquardt on the Gauss–Newton Hessian of a level's objective.

    Parameters
    ----------
    level : Level
    z : ndarray, shape ``(level.size,)``
        Starting coefficients [level px].
    tol : float
        Stop when an accepted step changes u by at most this many level
        pixels where the image is seen (or lowers E by less than
        :data:`FTOL` relative).
    max_iter : int
        Iteration cap.

    Returns
    -------
    z : ndarray
        The coefficients.
    iterations : int
    converged : bool
    objective : float
        E at z.
    similarities : list of float
        E_img of each image term at z.

    Raises
    ------
    ParameterError
        No pixel of the reference maps inside the deformed image at z.

    Notes
    -----
    A trial point is evaluated without the image derivatives when the
    step, measured on the current pixels with ω = 1, already meets
    ``tol`` (or it is the last iteration): if it is accepted the level
    stops there, so they would not be used (if the test on the new pixel
    set disagrees, the point is evaluated again with them). The iterates
    are the same as when always evaluating them.
    """
    f, sims, states = _start(level, z)
    g, h = level.derivatives(z, states)
    lam, nu = 1e-3, 2.0
    it = 0
    while it < max_iter:
        it += 1
        d = np.diag(h)
        damp = d + 1e-9 * max(float(d.mean()), 1e-300)
        while True:
            if lam > 1e12:
                return z, it, True, f, sims  # no descent direction left: stationary
            try:
                cf = scipy.linalg.cho_factor(h + lam * np.diag(damp), check_finite=False)
            except (np.linalg.LinAlgError, scipy.linalg.LinAlgError):
                lam, nu = lam * nu, nu * 2.0
                continue
            step = -scipy.linalg.cho_solve(cf, g, check_finite=False)
            maps = level.change_maps(step)
            full = it < max_iter and level.field_change(step, states, maps) > tol
            f_new, sims_new, states_new = level.value(z + step, derivatives=full)
            if f_new < f:
                pred = -(g @ step + 0.5 * step @ h @ step)
                rho = (f - f_new) / pred if pred > 0 else 0.0
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                break
            lam, nu = lam * nu, nu * 2.0
        stalled = f - f_new <= FTOL * f
        z, f, sims, states = z + step, f_new, sims_new, states_new
        if stalled or level.field_change(step, states, maps) <= tol:
            return z, it, True, f, sims
        if it == max_iter:
            break
        if not full:  # the new pixel set says go on: the derivatives are needed after all
            f, sims, states = level.value(z)
        g, h = level.derivatives(z, states)
    return z, it, False, f, sims


def solve_lbfgs(level: Level, z: NDArray, tol: float, max_iter: int):
    """scipy's L-BFGS-B on the same objective and exact gradient.

    Parameters and returns as :func:`solve_lm` (``tol`` is not used:
    L-BFGS-B stops by its own tolerances or after ``max_iter`` iterations,
    and counts as converged if it stopped before).
    """
    from scipy.optimize import minimize

    _start(level, z)

    def fun(x):
        f, _, states = level.value(x)
        if states is None:
            return 1e300, np.zeros_like(x)
        return f, level.derivatives(x, states, hessian=False)[0]

    res = minimize(
        fun, z, jac=True, method="L-BFGS-B",
        options=dict(maxiter=max_iter, ftol=1e-12, gtol=1e-10, maxcor=20),
    )  # fmt: skip
    f, sims, _ = level.value(res.x, derivatives=False)
    return res.x, int(res.nit), int(res.nit) < max_iter, f, sims
