"""Reading and writing networks: one module per file format.

* :mod:`cellase.io.hdf5` — the cellase HDF5 network file (:func:`write`,
  :func:`read`, :func:`write_group`, :func:`read_group`; its layout, format
  version :data:`FORMAT_VERSION`, is documented there);
* :mod:`cellase.io.lammps_data` — LAMMPS data files that LAMMPS and
  MDAnalysis read with their bonds (:func:`write_lammps_data`,
  :class:`LammpsTypes`, :func:`atom_type_names`, :func:`bond_type_names`);
* :mod:`cellase.io.trajectory` — relaxation trajectories, a LAMMPS data file
  plus a DCD file (:class:`TrajectoryWriter`, :func:`read_trajectory`,
  :func:`trajectory_paths`);
* :mod:`cellase.io.common` — what the writers share (atomic writes).

Everything is importable from ``cellase.io`` itself.

Examples
--------
>>> import tempfile, pathlib
>>> from cellase import build, io
>>> cell = build.endothelial_cell(seed=1)
>>> d = pathlib.Path(tempfile.mkdtemp())
>>> io.write(d / "cell.h5", cell)                      # cellase.io.hdf5
>>> io.write_lammps_data(d / "cell.data", cell).bond_types[1]   # cellase.io.lammps_data
'cortex'
"""

from __future__ import annotations

from ..errors import FileFormatError
from .common import PathLike as PathLike  # public, outside __all__ (as before the split)
from .hdf5 import FORMAT_VERSION, read, read_group, write, write_group
from .lammps_data import FA_TYPE_NAME as FA_TYPE_NAME  # public, outside __all__
from .lammps_data import (
    LammpsTypes,
    atom_type_names,
    bond_type_names,
    write_lammps_data,
)
from .trajectory import TrajectoryWriter, read_trajectory, trajectory_paths

__all__ = [
    "FORMAT_VERSION",
    "FileFormatError",
    "LammpsTypes",
    "TrajectoryWriter",
    "atom_type_names",
    "bond_type_names",
    "read",
    "read_group",
    "read_trajectory",
    "trajectory_paths",
    "write",
    "write_group",
    "write_lammps_data",
]
