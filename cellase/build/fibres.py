"""Focal adhesions and stress fibres of one cell (SPEC §1, steps 6 to 8).

:func:`choose_focal_adhesions` picks the FA nodes among the cortex nodes;
:func:`choose_stress_fibres` the ventral SFs (straight FA–FA bonds) and the
perinuclear SFs (FA pairs whose segment passes close to the nucleus, each
relayed through the nearest nuclear-membrane node). The rules and the order
of the random draws are in :mod:`cellase.build.cell`. Lengths in µm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..errors import GeometryError
from ..materials import Parameters
from .geometry import Ellipse, point_segment_distance

__all__ = ["StressFibres", "choose_focal_adhesions", "choose_stress_fibres", "pick_pairs"]


@dataclass(frozen=True, eq=False)
class StressFibres:
    """The stress fibres chosen for one cell, as node indices.

    Attributes
    ----------
    ventral_a, ventral_b : ndarray of int64
        The two FA nodes of each ventral SF.
    perinuclear_a, perinuclear_b : ndarray of int64
        The two FA nodes of each perinuclear SF.
    relay : ndarray of int64
        Index (0-based, in the nuclear-membrane ring) of each perinuclear
        SF's relay node.
    """

    ventral_a: NDArray[np.int64]
    ventral_b: NDArray[np.int64]
    perinuclear_a: NDArray[np.int64]
    perinuclear_b: NDArray[np.int64]
    relay: NDArray[np.int64]


def pick_pairs(count: int, candidates: NDArray, rng: np.random.Generator, what: str) -> NDArray:
    """*count* distinct entries of *candidates* (FA pair indices), in their order.

    Raises
    ------
    GeometryError
        Fewer candidates than *count*; ``what`` names them in the message.

    Examples
    --------
    >>> import numpy as np
    >>> pick_pairs(2, np.array([3, 5, 8]), np.random.default_rng(0), "ventral SFs").tolist()
    [5, 8]
    """
    if count > len(candidates):
        raise GeometryError(
            f"{count} {what} requested but only {len(candidates)} eligible FA pairs exist"
        )
    return candidates[np.sort(rng.choice(len(candidates), size=count, replace=False))]


def choose_focal_adhesions(
    cortex_positions: NDArray[np.float64],
    nucleus: Ellipse,
    params: Parameters,
    rng: np.random.Generator,
) -> NDArray[np.int64]:
    """Draw the FA nodes among the cortex nodes (SPEC §1, step 6).

    A count uniform in ``focal_adhesions.n_fa_range``, then that many
    distinct cortex nodes, weight ``fa_nucleus_weight`` under the nucleus
    and 1 elsewhere.

    Parameters
    ----------
    cortex_positions : ndarray, shape (n_cortex, 2)
        The cortex (non-membrane) nodes [µm].
    nucleus : Ellipse
    params : Parameters
        Uses the ``focal_adhesions`` section.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray of int64
        Sorted indices into ``cortex_positions``.

    Raises
    ------
    GeometryError
        More FAs than (eligible) cortex nodes.

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.build.geometry import Ellipse
    >>> from cellase.materials import load_params
    >>> pts = np.random.default_rng(0).uniform(-50, 50, (400, 2))
    >>> fa = choose_focal_adhesions(pts, Ellipse((0.0, 0.0), 10.0, 6.0, 0.0), load_params(None),
    ...                             np.random.default_rng(1))
    >>> 200 <= len(fa) <= 300
    True
    """
    n_cortex = len(cortex_positions)
    lo, hi = params["focal_adhesions.n_fa_range"]
    n_fa = int(rng.integers(lo, hi + 1))
    weights = np.where(
        nucleus.contains(cortex_positions),
        params["focal_adhesions.fa_nucleus_weight"],
        1.0,
    )
    if n_fa > n_cortex:
        raise GeometryError(
            f"more FAs than cortex nodes: n_FA = {n_fa} (drawn from n_fa_range {[lo, hi]}) "
            f"but the cortex has {n_cortex} nodes"
        )
    if n_fa > np.count_nonzero(weights):
        raise GeometryError(
            f"more FAs than eligible cortex nodes: n_FA = {n_fa} but only "
            f"{np.count_nonzero(weights)} cortex nodes lie outside the nucleus "
            "(fa_nucleus_weight = 0)"
        )
    fa_nodes = np.empty(0, dtype=np.int64)
    if n_fa:
        p_fa = weights / weights.sum()
        fa_nodes = np.sort(rng.choice(n_cortex, size=n_fa, replace=False, p=p_fa))
    return fa_nodes


def choose_stress_fibres(
    positions: NDArray[np.float64],
    fa_nodes: NDArray[np.int64],
    nucleus: Ellipse,
    nuclear_points: NDArray[np.float64],
    params: Parameters,
    rng: np.random.Generator,
) -> StressFibres:
    """Draw the ventral and perinuclear SFs between FAs (SPEC §1, steps 7 and 8).

    Ventral: a count uniform in ``n_ventral_range``, random distinct FA pairs
    at least ``ventral_min_length`` apart. Perinuclear: a count uniform in
    ``n_perinuclear_range``, random distinct FA pairs (not ventral) at least
    ``perinuclear_min_length`` apart whose segment misses the nucleus, passes
    within ``perinuclear_max_gap`` of it and is closest to it at an interior
    point; each relayed through the nuclear-membrane node nearest the segment.

    Parameters
    ----------
    positions : ndarray, shape (n, 2)
        Node positions [µm].
    fa_nodes : ndarray of int64
        The FA nodes (indices into ``positions``).
    nucleus : Ellipse
    nuclear_points : ndarray, shape (n_nuc, 2)
        The nuclear-membrane ring [µm].
    params : Parameters
        Uses the ``ventral_sf`` and ``perinuclear_sf`` sections.
    rng : numpy.random.Generator

    Returns
    -------
    StressFibres

    Raises
    ------
    GeometryError
        Fewer eligible FA pairs than SFs drawn.

    Examples
    --------
    >>> import numpy as np
    >>> from cellase.build.geometry import Ellipse
    >>> from cellase.materials import load_params
    >>> nucleus = Ellipse((0.0, 0.0), 10.0, 6.0, 0.0)
    >>> pts = np.random.default_rng(0).uniform(-50, 50, (300, 2))
    >>> fa = np.flatnonzero(~nucleus.contains(pts))
    >>> sf = choose_stress_fibres(pts, fa, nucleus, nucleus.boundary(1.0), load_params(None),
    ...                           np.random.default_rng(1))
    >>> len(sf.perinuclear_a) == len(sf.relay) > 0
    True
    """
    n_fa = len(fa_nodes)
    # candidate FA pairs
    fi, fj = np.triu_indices(n_fa, 1)
    pa, pb = positions[fa_nodes[fi]], positions[fa_nodes[fj]]
    dist = np.hypot(*(pb - pa).T)
    pair_index = np.arange(len(fi))

    # ventral SFs
    lo, hi = params["ventral_sf.n_ventral_range"]
    n_ventral = int(rng.integers(lo, hi + 1))
    ventral = pick_pairs(
        n_ventral,
        pair_index[dist >= params["ventral_sf.ventral_min_length"]],
        rng,
        "ventral SFs",
    )

    # perinuclear SFs
    lo, hi = params["perinuclear_sf.n_perinuclear_range"]
    n_peri = int(rng.integers(lo, hi + 1))
    gap, t = nucleus.line_relation(pa, pb)
    eligible = (
        (dist >= params["perinuclear_sf.perinuclear_min_length"])
        & (gap > 0.0)
        & (gap <= params["perinuclear_sf.perinuclear_max_gap"])
        & (t > 0.0)
        & (t < 1.0)
    )
    eligible[ventral] = False
    peri = pick_pairs(n_peri, pair_index[eligible], rng, "perinuclear SFs")
    relay_d = point_segment_distance(
        nuclear_points[None, :, :], pa[peri, None, :], pb[peri, None, :]
    )
    return StressFibres(
        ventral_a=fa_nodes[fi[ventral]],
        ventral_b=fa_nodes[fj[ventral]],
        perinuclear_a=fa_nodes[fi[peri]],
        perinuclear_b=fa_nodes[fj[peri]],
        relay=np.argmin(relay_d, axis=1),
    )
