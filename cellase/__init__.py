"""cellase — discrete fibre-network models of endothelial cells and virtual TFM.

The toolkit's stages talk through :class:`ase.Atoms` carrying a bond topology
(:mod:`cellase.topology`). Units: µm, nN, nN·µm, kPa.

Examples
--------
>>> import cellase
>>> atoms = cellase.build.endothelial_cell(seed=1)
>>> res = cellase.relax(atoms, area_strain=0.1)
>>> res.converged, res.residual < 1e-3
(True, True)
"""

from __future__ import annotations

from . import build, experiment, io, law, materials, study, substrate, tfm, topology
from .coupling import CoupledResult, couple
from .loading import Prestretch
from .relaxation import RelaxResult, relax
from .topology import summary
from .version import __version__

__all__ = [
    "CoupledResult",
    "Prestretch",
    "RelaxResult",
    "__version__",
    "build",
    "couple",
    "experiment",
    "io",
    "law",
    "materials",
    "relax",
    "study",
    "substrate",
    "summary",
    "tfm",
    "topology",
]
