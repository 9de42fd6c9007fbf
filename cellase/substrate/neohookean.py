r"""Nearly incompressible neo-Hookean box elements with the mean-dilatation method.

The SPEC §5 material (Abaqus' neo-Hookean form)

.. math::

    W(F) = C_{10}\,(\bar I_1 - 3) + \frac{1}{D_1}(J - 1)^2,
    \qquad \bar I_1 = J^{-2/3}\,\mathrm{tr}(F^\mathsf{T} F),

with μ = 2 C₁₀ and κ = 2 / D₁ (κ/μ ≈ 714) locks on plain trilinear
hexahedra. Here the volumetric term is evaluated with the **mean dilatation**
of each element (Nagtegaal, Parks & Rice 1974; Simo, Taylor & Pister 1985):

.. math::

    \Pi(u) = \sum_e \Big[ \int_{\Omega_e} C_{10}(\bar I_1 - 3)\,dV
             + V_e\, U(\theta_e) \Big],
    \qquad \theta_e = \frac{v_e}{V_e} = \frac{1}{V_e}\int_{\Omega_e} J\,dV,

isochoric part with 2 × 2 × 2 Gauss points, U(θ) = (θ − 1)²/D₁. This is
the three-field Hu–Washizu element Q1/P0 (constant pressure and dilatation per
element) with both condensed exactly; because the isochoric invariant
``Ī₁`` does not depend on J, the modified gradient ``F̄ = (θ/J)^{1/3} F``
of the F-bar/mean-dilatation literature changes only the volumetric term, and
the whole discrete problem stays a *potential* ``Π(u)``: its tangent is the
exact, symmetric Hessian (no unsymmetric F-bar tangent), so Newton converges
quadratically and a Cholesky factorisation applies. Linearised at u = 0 it is
exactly the B-bar Q1/P0 element of :func:`cellase.substrate.fem.assembly.assemble_stiffness`
(on a box the mean of ∂N/∂X is its centre value) — tested.

Element derivatives, with ``G_a = ∂N_a/∂X`` (reference), ``f_a = F G_a``,
``h_a = F^{-T} G_a`` (= ∂N_a/∂x) and ``c = 2 C₁₀ J^{-2/3}`` at a Gauss point
(weight w, element volume V):

* gradient: ``V Σ_g w [c (f_a − I₁/3 h_a) + U'(θ) J h_a]``;
* Hessian (a, i; b, k): ``V Σ_g w [c (δ_ik G_a·G_b − ⅔(f_ai h_bk + h_ai f_bk))
  + (2/9 c I₁ + U' J) h_ai h_bk + (⅓ c I₁ − U' J) h_bi h_ak]
  + V U''(θ) b_ai b_bk`` with ``b_a = Σ_g w J h_a``.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from ..errors import GeometryError

__all__ = ["NeoHookeanBoxes", "homogeneous_stretch"]

_GAUSS = 0.5 + np.array([-0.5, 0.5]) / math.sqrt(3.0)


def homogeneous_stretch(stretch: float, c10: float, d1: float) -> float:
    r"""The thickness stretch λ_z of a free-top layer stretched equibiaxially by λ in-plane.

    Solves ``P_zz = 0`` for ``F = diag(λ, λ, λ_z)`` (traction-free top surface):
    ``2 C₁₀ J^{-2/3} (λ_z − I₁/(3 λ_z)) + (2/D₁)(J − 1) J / λ_z = 0``.

    Examples
    --------
    >>> lz = homogeneous_stretch(1.1 ** 0.5, 1.166, 1.2008e-3)
    >>> round(lz, 6), round(1.1 * lz, 6)       # nearly incompressible: J ≈ 1
    (0.909323, 1.000255)
    """
    lam = float(stretch)

    def pzz(lz: float) -> float:
        j = lam * lam * lz
        i1 = 2.0 * lam * lam + lz * lz
        return (
            2.0 * c10 * j ** (-2.0 / 3.0) * (lz - i1 / (3.0 * lz)) + 2.0 / d1 * (j - 1.0) * j / lz
        )

    from scipy.optimize import brentq

    lo, hi = 0.2 / (lam * lam), 5.0 / (lam * lam)
    return float(brentq(pzz, lo, hi, xtol=1e-15, rtol=1e-15, maxiter=200))


class NeoHookeanBoxes:
    """Energy, gradient and Hessian of a mesh of axis-parallel box elements.

    Parameters
    ----------
    p : ndarray, shape (3, n_nodes)
        Reference node coordinates [µm].
    t : ndarray, shape (8, n_elements)
        Corners of each box in the local order of ``skfem.MeshHex.init_tensor``.
    c10 : float
        C₁₀ [kPa].
    d1 : float
        D₁ [1/kPa].
    chunk : int
        Elements per vectorised block (memory ≈ chunk × 10 kB).

    Notes
    -----
    DOF ``3 node + component``; displacements ``d`` of shape (3 n_nodes,).
    Energies in nN·µm, forces in nN, stiffness in nN/µm (kPa · µm³ = nN·µm).

    Examples
    --------
    >>> from skfem import MeshHex
    >>> m = MeshHex.init_tensor(*(np.linspace(0.0, 1.0, 3),) * 3)
    >>> nh = NeoHookeanBoxes(m.p, m.t, 1.166, 1.2008e-3)
    >>> d = (0.01 * m.p).T.ravel()                   # 1 % equi-triaxial stretch
    >>> round(nh.energy(d), 4)                        # V (θ − 1)² / D1, no shear
    0.7646
    """

    def __init__(self, p: NDArray, t: NDArray, c10: float, d1: float, chunk: int = 4096):
        self.c10, self.d1 = float(c10), float(d1)
        self.n_nodes = p.shape[1]
        lo = p[:, t].min(axis=1)
        hi = p[:, t].max(axis=1)
        size = hi - lo  # (3, ne)
        bits = ((p[:, t] - lo[:, None, :]) > 0.5 * size[:, None, :]).astype(float)  # (3, 8, ne)
        if not np.all(bits == bits[:, :, :1]):
            raise GeometryError("the hex mesh does not have a uniform local node ordering")
        bits = bits[:, :, 0].T  # (8, 3)
        # reference gradients dN_a/dξ_d at the 8 Gauss points, (8 qp, 8 nodes, 3)
        qp = np.array([[x, y, z] for x in _GAUSS for y in _GAUSS for z in _GAUSS])
        phi = np.where(bits[None, :, :] == 1.0, qp[:, None, :], 1.0 - qp[:, None, :])
        dphi = 2.0 * bits - 1.0
        dn = np.empty((8, 8, 3))
        for d in range(3):
            others = [e for e in range(3) if e != d]
            dn[:, :, d] = dphi[None, :, d] * phi[:, :, others[0]] * phi[:, :, others[1]]
        self._dn = dn
        self._inv_size = (1.0 / size).T  # (ne, 3)
        self._vol = size.prod(axis=0)  # (ne,)
        self.t = np.ascontiguousarray(t.T)  # (ne, 8)
        self.chunk = int(chunk)
        dofs = (3 * self.t[:, :, None] + np.arange(3)).reshape(-1, 24)
        self._dofs = dofs
        self._pattern: tuple[NDArray, sp.csr_matrix] | None = None

    @property
    def n_elements(self) -> int:
        return len(self.t)

    # -- per-chunk kinematics ------------------------------------------------------------
    def _kinematics(self, d: NDArray, s: slice):
        """F (m, 8, 3, 3), grads G (m, 8, 8, 3) of the elements in slice s."""
        ue = d[self._dofs[s]].reshape(-1, 8, 3)  # (m, a, i)
        g = self._dn[None, :, :, :] * self._inv_size[s][:, None, None, :]  # (m, g, a, J)
        f = np.einsum("mai,mgaj->mgij", ue, g)
        f[..., 0, 0] += 1.0
        f[..., 1, 1] += 1.0
        f[..., 2, 2] += 1.0
        return f, g

    def _chunks(self):
        for s0 in range(0, self.n_elements, self.chunk):
            yield slice(s0, min(s0 + self.chunk, self.n_elements))

    def energy(self, d: NDArray) -> float:
        """Π(d) [nN·µm]; ``inf`` if any element inverts (J ≤ 0 at a Gauss point or θ ≤ 0).

        Evaluated without cancellation from the displacement gradient H = F − I:
        ``J − 1 = tr H + i₂(H) + det H`` and ``Ī₁ − 3 = 3a + (1 + a)(2 tr H + H:H)``
        with ``a = J^{-2/3} − 1 = expm1(−⅔ log1p(J − 1))``, so that an element's
        energy carries a round-off of ε·|H| rather than ε (the far field's
        strains are ~1e-6: energy differences of a Newton step would drown).
        """
        total = 0.0
        for s in self._chunks():
            f, _ = self._kinematics(d, s)
            hm = f.copy()
            hm[..., 0, 0] -= 1.0
            hm[..., 1, 1] -= 1.0
            hm[..., 2, 2] -= 1.0
            tr = hm[..., 0, 0] + hm[..., 1, 1] + hm[..., 2, 2]
            i2 = 0.5 * (tr * tr - np.einsum("mgij,mgji->mg", hm, hm))
            jm1 = tr + i2 + np.linalg.det(hm)
            if np.any(jm1 <= -1.0):
                return math.inf
            a = np.expm1(-2.0 / 3.0 * np.log1p(jm1))
            w_iso = self.c10 * (
                3.0 * a + (1.0 + a) * (2.0 * tr + np.einsum("mgij,mgij->mg", hm, hm))
            )
            theta_m1 = jm1.mean(axis=1)
            total += float(self._vol[s] @ (w_iso.mean(axis=1) + theta_m1**2 / self.d1))
        return total

    def jacobians(self, d: NDArray) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Per element: the smallest Gauss-point J and the mean dilatation θ, for d (3 n_nodes,).

        Both are 1 in the reference state; an element is inverted where either is ≤ 0.
        """
        j_min = np.empty(self.n_elements)
        theta = np.empty(self.n_elements)
        for s in self._chunks():
            f, _ = self._kinematics(d, s)
            j = np.linalg.det(f)
            j_min[s], theta[s] = j.min(axis=1), j.mean(axis=1)
        return j_min, theta

    def _qp_terms(self, f: NDArray):
        j = np.linalg.det(f)
        if np.any(j <= 0.0):
            raise GeometryError(
                "an element of the substrate block inverted (J <= 0): the FA displacements "
                "are too large for the mesh; refine it or reduce the load"
            )
        finv_t = np.swapaxes(np.linalg.inv(f), -1, -2)
        i1 = np.einsum("mgij,mgij->mg", f, f)
        theta = j.mean(axis=1)
        return j, finv_t, i1, theta

    def _tensors(self, d: NDArray, s: slice, hessian: bool):
        """Per-Gauss-point first Piola stress and tangent, scaled for the GEMMs.

        Returns ``P̂`` (m, 3(i), 8(q), 3(J)) = w V P_iJ / L_J and, with
        ``hessian``, ``Â`` (m, 9(i, k), 72(q, J, L)) = w V A_iJkL / (L_J L_L)
        and the volumetric vector ``b`` (m, 8, 3) with ``U''`` V.
        """
        f, _ = self._kinematics(d, s)
        j, h, i1, theta = self._qp_terms(f)  # h = F^{-T}
        inv_l = self._inv_size[s]  # (m, 3)
        wv = self._vol[s][:, None] / 8.0  # (m, 1)
        c = 2.0 * self.c10 * j ** (-2.0 / 3.0) * wv  # (m, q)
        up = (2.0 * (theta - 1.0) / self.d1)[:, None] * wv * j  # U' J w V (m, q)
        pk = c[..., None, None] * (f - (i1 / 3.0)[..., None, None] * h) + up[..., None, None] * h
        p_hat = (pk * inv_l[:, None, None, :]).transpose(0, 2, 1, 3)  # (m, i, q, J)
        if not hessian:
            return p_hat, None, None
        eye = np.eye(3)
        cc, ci = c[..., None, None, None, None], (c * i1)[..., None, None, None, None]
        uj = up[..., None, None, None, None]
        hh = h[..., :, :, None, None] * h[..., None, None, :, :]  # H_iJ H_kL
        hx = hh.transpose(0, 1, 2, 5, 4, 3)  # H_iL H_kJ
        fh = f[..., :, :, None, None] * h[..., None, None, :, :]  # F_iJ H_kL
        a = cc * eye[:, None, :, None] * eye[None, :, None, :]  # δ_ik δ_JL
        a = a - (2.0 / 3.0) * cc * (fh + fh.transpose(0, 1, 4, 5, 2, 3))
        a = a + ((2.0 / 9.0) * ci + uj) * hh + (ci / 3.0 - uj) * hx  # (m, q, i, J, k, L)
        a = a * inv_l[:, None, None, :, None, None] * inv_l[:, None, None, None, None, :]
        a_hat = a.transpose(0, 2, 4, 1, 3, 5).reshape(len(j), 9, 72)
        b = np.einsum("mq,mqij,qaj->mai", j / 8.0, h * inv_l[:, None, None, :], self._dn)
        return p_hat, a_hat, b

    def gradient(self, d: NDArray) -> NDArray[np.float64]:
        """∂Π/∂d (3 n_nodes,) [nN]."""
        out = np.zeros(3 * self.n_nodes)
        dn = self._dn.transpose(0, 2, 1).reshape(24, 8)  # [(q, J), a]
        for s in self._chunks():
            p_hat, _, _ = self._tensors(d, s, hessian=False)
            ge = (p_hat.reshape(-1, 24) @ dn).reshape(-1, 3, 8).transpose(0, 2, 1)  # (m, a, i)
            out += np.bincount(self._dofs[s].ravel(), ge.ravel(), minlength=len(out))
        return out

    def _csr_pattern(self) -> tuple[NDArray, sp.csr_matrix]:
        """The global CSR pattern and, per element entry, its position in ``data``."""
        if self._pattern is None:
            n = 3 * self.n_nodes
            rows = np.repeat(self._dofs, 24, axis=1).ravel()
            cols = np.tile(self._dofs, (1, 24)).ravel()
            key = rows.astype(np.int64) * n + cols
            uniq, pos = np.unique(key, return_inverse=True)
            mat = sp.csr_matrix((np.zeros(len(uniq)), (uniq // n, uniq % n)), shape=(n, n))
            # csr data of a matrix built from sorted unique (row, col) keys is in key order
            self._pattern = (pos.astype(np.int32 if mat.nnz < 2**31 else np.int64), mat)
        return self._pattern

    def hessian(self, d: NDArray) -> sp.csr_matrix:
        """∂²Π/∂d² (3 n_nodes, 3 n_nodes) [nN/µm], symmetric, CSR."""
        pos, mat = self._csr_pattern()
        data = np.zeros(mat.nnz)
        # M[(q, J, L), (a, b)] = dN_a/dξ_J dN_b/dξ_L at Gauss point q
        mm = np.einsum("qaj,qbl->qjlab", self._dn, self._dn).reshape(72, 64)
        upp = 2.0 / self.d1
        for s in self._chunks():
            _, a_hat, b = self._tensors(d, s, hessian=True)
            m = len(a_hat)
            ke = (a_hat.reshape(-1, 72) @ mm).reshape(m, 3, 3, 8, 8).transpose(0, 3, 1, 4, 2)
            ke = ke + (upp * self._vol[s])[:, None, None, None, None] * (
                b[:, :, :, None, None] * b[:, None, None, :, :]
            )
            s_pos = pos[s.start * 576 : s.stop * 576]
            data += np.bincount(s_pos, weights=ke.reshape(-1), minlength=mat.nnz)
        out = mat.copy()
        out.data = data
        return out
