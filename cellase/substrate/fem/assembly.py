"""Element kernels of the FE block: the Q1-SRI (B-bar) box stiffness and its assembly.

Trilinear hexahedra on axis-parallel boxes; the deviatoric part of
``2μ dev ε(u) : dev ε(v) + κ div u div v`` integrated exactly (2 × 2 × 2
Gauss), the volumetric part at the element centre (:mod:`cellase.substrate.fem`).
The stiffness of a box with edges ``L`` is ``Σ_ab V/(L_a L_b) T_ab`` with nine
fixed 24 × 24 matrices, so assembly is one ``einsum``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ...errors import GeometryError

__all__ = ["assemble_stiffness", "box_tensors", "box_volumes"]


def box_tensors(bits: NDArray, mu: float, kappa: float) -> NDArray[np.float64]:
    """The nine 24 × 24 matrices ``T_ab`` of the Q1-SRI box stiffness ``Σ V/(L_a L_b) T_ab``.

    Parameters
    ----------
    bits : ndarray, shape (8, 3)
        The corner (0/1 per axis) of each local node. Local DOF ``3 i + p``.
    mu, kappa : float
        Shear and bulk modulus [kPa].

    Returns
    -------
    ndarray, shape (3, 3, 24, 24)
        ``T[a, b]``; a box with edges ``L`` has the stiffness
        ``Σ_ab V / (L_a L_b) T[a, b]``.
    """
    sgn = 2.0 * bits - 1.0  # φ'_0 = −1, φ'_1 = +1 on [0, 1]
    same = bits[:, None, :] == bits[None, :, :]  # (8, 8, 3)
    mass = np.where(same, 1.0 / 3.0, 1.0 / 6.0)  # ∫ φ_m φ_n
    full = np.empty((3, 3, 8, 8))  # ∫ ∂ξ_a N_i ∂ξ_b N_j over the unit cube
    cent = np.empty((3, 3, 8, 8))  # the same at the centre point
    for a in range(3):
        for b in range(3):
            f = np.ones((8, 8))
            c = np.ones((8, 8))
            for d in range(3):
                si, sj = sgn[:, d][:, None], sgn[:, d][None, :]
                if d == a and d == b:
                    f = f * (si * sj)
                    c = c * (si * sj)
                elif d == a:
                    f = f * (0.5 * si) * np.ones((1, 8))
                    c = c * si * 0.5
                elif d == b:
                    f = f * (0.5 * sj) * np.ones((8, 1))
                    c = c * sj * 0.5
                else:
                    f = f * mass[:, :, d]
                    c = c * 0.25
            full[a, b], cent[a, b] = f, c
    t = np.zeros((3, 3, 8, 3, 8, 3))  # [a, b, i, p, j, q]
    for a in range(3):
        for p in range(3):
            t[a, a, :, p, :, p] += mu * full[a, a]  # μ δ_pq ∇N_i·∇N_j
    for p in range(3):
        for q in range(3):
            t[q, p, :, p, :, q] += mu * full[q, p]  # μ ∂_q N_i ∂_p N_j
            t[p, q, :, p, :, q] += -2.0 * mu / 3.0 * full[p, q] + kappa * cent[p, q]
    return t.reshape(3, 3, 24, 24)


def assemble_stiffness(
    p: NDArray, t: NDArray, mu: float, kappa: float, chunk: int = 8192
) -> sp.csr_matrix:
    """Global Q1-SRI stiffness (3 N × 3 N, DOF ``3 node + comp``) of a box hex mesh [nN/µm].

    Parameters
    ----------
    p : ndarray, shape (3, n_nodes)
        Node coordinates [µm].
    t : ndarray, shape (8, n_elements)
        Corners of each axis-parallel box, in the local order of
        ``skfem.MeshHex.init_tensor`` (the same for every element).
    mu, kappa : float
        Shear and bulk modulus [kPa].
    chunk : int
        Elements per vectorised block.

    Returns
    -------
    scipy.sparse.csr_matrix

    Raises
    ------
    cellase.errors.GeometryError
        The elements do not share one local node ordering.

    Examples
    --------
    >>> from skfem import MeshHex
    >>> m = MeshHex.init_tensor(*(np.linspace(0.0, 1.0, 2),) * 3)   # one unit cube
    >>> k = assemble_stiffness(m.p, m.t, mu=1.0, kappa=2.0)
    >>> k.shape, bool(abs(k @ np.tile([1.0, 0.0, 0.0], 8)).max() < 1e-12)  # rigid translation
    ((24, 24), True)
    """
    lo = p[:, t].min(axis=1)  # (3, ne)
    hi = p[:, t].max(axis=1)
    bits = (p[:, t[:, 0]] > lo[:, :1] + 0.5 * (hi[:, :1] - lo[:, :1])).T.astype(float)
    # every element of init_tensor has the same local node ordering: check it
    corner = (p[:, t] - lo[:, None, :]) > 0.5 * (hi - lo)[:, None, :]
    if not np.all(corner == bits.T[:, :, None].astype(bool)):
        raise GeometryError("the hex mesh does not have a uniform local node ordering")
    tens = box_tensors(bits, mu, kappa)
    n = 3 * p.shape[1]
    out = sp.csr_matrix((n, n))
    dof_loc = np.arange(3)
    for s in range(0, t.shape[1], chunk):
        tt = t[:, s : s + chunk]
        size = (hi - lo)[:, s : s + chunk]  # (3, m)
        vol = size.prod(axis=0)
        coef = vol[:, None, None] / (size.T[:, :, None] * size.T[:, None, :])  # (m, 3, 3)
        ke = np.einsum("mab,abIJ->mIJ", coef, tens)
        dofs = (3 * tt.T[:, :, None] + dof_loc).reshape(-1, 24).astype(np.int32)
        rows = np.broadcast_to(dofs[:, :, None], ke.shape).ravel()
        cols = np.broadcast_to(dofs[:, None, :], ke.shape).ravel()
        out = out + sp.csr_matrix((ke.ravel(), (rows, cols)), shape=(n, n))
    return out


def box_volumes(p: NDArray, t: NDArray) -> NDArray[np.float64]:
    """Volume of each axis-parallel box element [µm³], shape (n_elements,).

    The product of the box's extents along x, y and z (as
    :class:`~cellase.substrate.neohookean.NeoHookeanBoxes` computes them).

    Examples
    --------
    >>> from skfem import MeshHex
    >>> m = MeshHex.init_tensor(np.array([0.0, 1, 3]), np.array([0.0, 1]), np.array([-1.0, 0]))
    >>> box_volumes(m.p, m.t).tolist()
    [1.0, 2.0]
    """
    lo = p[:, t].min(axis=1)
    hi = p[:, t].max(axis=1)
    return (hi - lo).prod(axis=0)
