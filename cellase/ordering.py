"""Fill-reducing orderings from the geometry of a network: nested dissection.

SuperLU's minimum-degree ordering (``MMD_AT_PLUS_A``, :mod:`cellase.linalg`)
serves the Newton relaxation well while the FA nodes are held; with the FAs
free (the coupled monolayer, :mod:`cellase.coupling_krylov`) the stress
fibres join distant parts of every cell and the ordering itself becomes the
cost (a 20-cell monolayer: 2.2 s with minimum degree, 0.55 s with this
ordering and the natural order in SuperLU; ``benchmarks/monolayer_coupled.py``).

:func:`nested_dissection` orders the nodes of a planar-ish graph by
recursive coordinate bisection: split the nodes at the median of the longer
side of their bounding box, take as separator the nodes on the smaller side
of the bonds that cross the cut, order the two halves (recursively) and the
separator last. For 2-D meshes this is George's nested dissection, with fill
O(n log n); the networks' long stress fibres only widen the separators.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray

from .errors import ParameterError

__all__ = ["dof_permutation", "nested_dissection"]


def nested_dissection(points: ArrayLike, adjacency: sp.spmatrix, leaf: int = 64) -> NDArray:
    """A nested-dissection order of the nodes (a permutation of ``range(n)``).

    Parameters
    ----------
    points : array_like, shape (n, 2) or (n, 3)
        Node positions (only x, y are used) [µm].
    adjacency : sparse matrix, shape (n, n)
        Node graph (nonzero where two nodes share a bond or a Hessian block).
    leaf : int
        Parts of at most this many nodes are not split further.

    Returns
    -------
    ndarray of int
        ``order[k]`` is the node eliminated k-th.

    Examples
    --------
    >>> import numpy as np
    >>> import scipy.sparse as sp
    >>> x, y = np.meshgrid(np.arange(8.0), np.arange(8.0))      # an 8 × 8 grid graph
    >>> pts = np.c_[x.ravel(), y.ravel()]
    >>> d = np.abs(pts[:, None] - pts[None]).sum(-1)
    >>> order = nested_dissection(pts, sp.csr_matrix(d == 1), leaf=8)
    >>> sorted(order.tolist()) == list(range(64)), len(set(order[-8:] % 8))   # last: a grid line
    (True, 1)
    """
    pos = np.asarray(points, dtype=float)[:, :2]
    n = len(pos)
    adj = sp.csr_matrix(adjacency)
    if adj.shape != (n, n):
        raise ParameterError(f"adjacency has shape {adj.shape}; expected ({n}, {n})")
    if not (isinstance(leaf, int) and leaf >= 1):
        raise ParameterError(f"leaf = {leaf!r}; expected an integer >= 1")
    adj = (abs(adj) + abs(adj).T).astype(bool).astype(np.float64).tocsr()
    out: list[NDArray] = []
    # depth-first: a part is [nodes] to split, or ("sep", nodes) to emit once its halves are done
    stack: list = [np.arange(n)]
    side = np.zeros(n)
    while stack:
        item = stack.pop()
        if isinstance(item, tuple):
            out.append(item[1])
            continue
        nodes = item
        p = pos[nodes]
        if len(nodes) <= leaf:
            out.append(nodes)
            continue
        axis = int(np.argmax(p.max(axis=0) - p.min(axis=0)))
        left = p[:, axis] <= np.median(p[:, axis])
        if left.all() or not left.any():
            out.append(nodes)
            continue
        a_nodes, b_nodes = nodes[left], nodes[~left]
        side[b_nodes] = 1.0
        on_a = (adj[a_nodes] @ side) > 0  # nodes of A bonded across the cut
        side[b_nodes] = 0.0
        side[a_nodes] = 1.0
        on_b = (adj[b_nodes] @ side) > 0
        side[a_nodes] = 0.0
        if on_b.sum() < on_a.sum():
            sep, a_nodes, b_nodes = b_nodes[on_b], a_nodes, b_nodes[~on_b]
        else:
            sep, a_nodes = a_nodes[on_a], a_nodes[~on_a]
        # emitted in order: A's subtree, B's subtree, then the separator
        stack.append(("sep", sep))
        stack.append(b_nodes)
        stack.append(a_nodes)
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


def dof_permutation(order: ArrayLike, ncomp: int = 2) -> NDArray:
    """The DOF permutation of a node order, DOF ``ncomp · node + c`` (components together).

    Examples
    --------
    >>> dof_permutation([2, 0, 1]).tolist()
    [4, 5, 0, 1, 2, 3]
    """
    o = np.asarray(order, dtype=np.int64)
    return (ncomp * o[:, None] + np.arange(ncomp)).ravel()
