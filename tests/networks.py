"""Small test networks shared by the test modules (one definition each)."""

import numpy as np
from ase import Atoms
from ase.constraints import FixAtoms
from scipy.spatial import Delaunay

from cellase import linalg, topology
from cellase.relaxation import prepare

#: a small cell (≈ 560 nodes) for the slower cross-checks
SMALL = {
    "membrane.polygon": [[0, 0], [45, 0], [50, 30], [20, 45], [-5, 25]],
    "n_fa_range": [40, 50],
    "n_ventral_range": [6, 8],
    "ventral_min_length": 20.0,
    "n_perinuclear_range": [3, 4],
    "perinuclear_min_length": 20.0,
    "semi_major_range": [5.0, 6.0],
    "semi_minor_range": [3.0, 4.0],
    "nucleus_clearance": 4.0,
}

#: a tiny cell (≈ 160 nodes, 9 FAs) for the neo-Hookean FE coupling
TINY = {
    "membrane.polygon": [[0, 0], [22, 0], [24, 14], [9, 21], [-3, 12]],
    "n_fa_range": [8, 10],
    "n_ventral_range": [2, 3],
    "ventral_min_length": 8.0,
    "n_perinuclear_range": [1, 2],
    "perinuclear_min_length": 8.0,
    "semi_major_range": [2.5, 3.0],
    "semi_minor_range": [1.5, 2.0],
    "nucleus_clearance": 2.0,
    "nucleus.n_nuclear_actin": 10,
}


def delaunay_network(seed=7, n=80, size=20.0, activation=0.9, hold_every=None):
    """A triangulated (rigid) random network: its minimum is unique.

    Every bond is cortex-like (K_t 29.1, K_c 2.91 nN) with an activation
    uniform in [activation, 1]; ``hold_every=k`` holds every k-th node by FixAtoms.
    """
    rng = np.random.default_rng(seed)
    pts = rng.uniform(0, size, (n, 2))
    edges = {
        tuple(sorted((s[a], s[b])))
        for s in Delaunay(pts).simplices
        for a, b in ((0, 1), (1, 2), (0, 2))
    }
    e = np.array(sorted(edges))
    atoms = Atoms(positions=np.c_[pts, np.zeros(n)])
    topology.set_bonds(
        atoms,
        e[:, 0],
        e[:, 1],
        "cortex",
        activation=rng.uniform(activation, 1.0, len(e)),
        k_t=29.1,
        k_c=2.91,
    )
    if hold_every:
        atoms.set_constraint(FixAtoms(indices=np.arange(0, n, hold_every)))
    return atoms


def perturbed(cell, conv, scale=0.5, seed=0):
    """The 10 % load state of *cell* with random in-plane noise on every node."""
    w = prepare(cell, 0.1)
    w.info["cellase_convention"] = conv
    rng = np.random.default_rng(seed)
    p = w.get_positions()
    p[:, :2] += rng.normal(scale=scale, size=(len(w), 2))
    w.set_positions(p, apply_constraint=False)
    return w


def need_backend(backend: str) -> None:
    """Skip the calling test when the optional package *backend* needs is missing."""
    import pytest

    if backend == "pardiso":
        if not linalg.HAVE_PARDISO:
            pytest.skip("MKL's PARDISO is not loadable here (pip install mkl)")
    elif backend in ("cholmod", "qdldl"):
        pytest.importorskip("sksparse.cholmod" if backend == "cholmod" else "qdldl")
