"""Substrate models: the FA response of the soft substrate (SPEC §5).

One interface (:mod:`cellase.substrate.base`): a :class:`SubstrateModel`
holds the material; ``model.bind(fa_positions, orientations, area_strain)``
gives a :class:`BoundSubstrate` with the FA forces, the dense condensed FA
stiffness / compliance, the surface displacement field and the pre-stretch
state. :class:`SubstrateCalculator` turns either into an ASE calculator for
coupled cell–substrate systems.

Models: :class:`HalfSpace` (Boussinesq–Cerruti), :class:`Layer` (finite
thickness on a rigid base, the default for TFM: within a few % of the FE
block at a fraction of a second — ``benchmarks/README.md``), :class:`FEBlock`
(finite elements on an octree mesh, rigid elliptic FA patches, linear or the
SPEC neo-Hookean solid with its 10 % pre-stretch). :class:`LinearizedSubstrate`
is any bound substrate's quadratic model about a state (what the monolithic
coupling solves with for a nonlinear one). Units: µm, nN, kPa, nN·µm.

Examples
--------
>>> import numpy as np
>>> import cellase
>>> from cellase.substrate import HalfSpace
>>> cell = cellase.build.endothelial_cell(seed=1)
>>> fa = cell.positions[cell.arrays["fa"], :2]
>>> sub = HalfSpace().bind(fa)                 # patches pointing to the FA centroid
>>> sub
GreenSubstrate(HalfSpace(E=6.99274 kPa, nu=0.4993), n_fa=281, area_strain=0)
>>> bool(np.all(np.linalg.eigvalsh(sub.compliance()) > 0))
True
"""

from __future__ import annotations

from .analytic import GreenSubstrate, HalfSpace, Layer, default_material, patch_self_compliance
from .base import (
    BoundSubstrate,
    LinearBoundSubstrate,
    Prestretch,
    SubstrateModel,
    orientation_angles,
)
from .calculator import SubstrateCalculator
from .fem import FEBlock
from .linearized import LinearizedSubstrate
from .mesh import MeshCompliance, MeshSubstrate

__all__ = [
    "BoundSubstrate",
    "FEBlock",
    "GreenSubstrate",
    "HalfSpace",
    "Layer",
    "LinearBoundSubstrate",
    "LinearizedSubstrate",
    "MeshCompliance",
    "MeshSubstrate",
    "Prestretch",
    "SubstrateCalculator",
    "SubstrateModel",
    "default_material",
    "orientation_angles",
    "patch_self_compliance",
]
