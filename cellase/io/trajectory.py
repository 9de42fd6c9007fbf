"""Relaxation trajectories for MDAnalysis: a LAMMPS data file plus a DCD file.

:class:`TrajectoryWriter` writes a relaxation as ``<stem>.data`` (the LAMMPS
data file of :mod:`cellase.io.lammps_data`, bond types by class) plus
``<stem>.dcd`` (a CHARMM/NAMD DCD file, float32 positions in µm as they are,
one frame per write; written by cellase itself, MDAnalysis is not needed to
write; layout in :class:`TrajectoryWriter`). It is an ASE optimiser observer
(:meth:`TrajectoryWriter.attach`), keeps the file readable after an
interruption, and :func:`read_trajectory` opens the pair as an
``MDAnalysis.Universe`` (``u.bonds`` with the class as bond type).

Examples
--------
>>> [p.name for p in trajectory_paths("out/relax")]
['relax.data', 'relax.dcd']
"""

from __future__ import annotations

import errno
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from ase import Atoms
from numpy.typing import NDArray

from ..errors import FileFormatError, ParameterError, TopologyError
from .common import PathLike, package_version
from .lammps_data import LammpsTypes, write_lammps_data

if TYPE_CHECKING:
    import MDAnalysis

__all__ = ["TrajectoryWriter", "read_trajectory", "trajectory_paths"]

_TRAJECTORY_MODES = ("w", "a", "x")
#: CHARMM version written in the DCD header (as MDAnalysis and NAMD do).
_DCD_CHARMM_VERSION = 24
#: DELTA of the DCD header, in AKMA time units (1 AKMA = 48.88821 fs): one
#: optimiser step reads as 1 ps in MDAnalysis (``ts.time`` ≈ the step number).
_DCD_DELTA_AKMA = 1.0 / 4.888821e-2
_DCD_HEADER = struct.Struct("<i4s4i4iifi8iii")  # the 84-byte header record, with its markers
_DCD_NTITLE = 3


def trajectory_paths(path: PathLike) -> tuple[Path, Path]:
    """The LAMMPS data and DCD file names of a trajectory *path*.

    A path ending in ``.dcd`` or ``.data`` names the pair by its stem; any
    other path is a prefix to which ``.data`` and ``.dcd`` are appended.

    Examples
    --------
    >>> [p.name for p in trajectory_paths("out/relax.dcd")]
    ['relax.data', 'relax.dcd']
    >>> [p.name for p in trajectory_paths("out/run.1")]
    ['run.1.data', 'run.1.dcd']
    """
    p = Path(os.fspath(path))
    base = p.with_suffix("") if p.suffix.lower() in (".dcd", ".data") else p
    return Path(f"{base}.data"), Path(f"{base}.dcd")


def _dcd_titles(data_name: str) -> bytes:
    lines = [
        f"cellase relaxation trajectory (cellase {package_version()})",
        "positions in um written as-is (DCD readers label them Angstrom)",
        f"topology: {data_name} (LAMMPS data, atom_style bond)",
    ]
    return b"".join(line.encode("ascii", "replace")[:80].ljust(80) for line in lines[:_DCD_NTITLE])


def _dcd_header(
    n_atoms: int, nset: int, istart: int, nsavc: int, nstep: int, titles: bytes
) -> bytes:
    """Header, title and NATOM records of a CHARMM-style DCD (no unit cell, 3 dims)."""
    ntitle = len(titles) // 80
    head = _DCD_HEADER.pack(
        84, b"CORD", nset, istart, nsavc, nstep, 0, 0, 0, 0,
        0,  # NAMNF: no fixed atoms (every frame holds every atom)
        _DCD_DELTA_AKMA,
        0,  # no unit-cell block
        0, 0, 0, 0, 0, 0, 0, 0,
        _DCD_CHARMM_VERSION, 84,
    )  # fmt: skip
    size = 4 + 80 * ntitle
    title = struct.pack("<ii", size, ntitle) + titles + struct.pack("<i", size)
    return head + title + struct.pack("<iii", 4, n_atoms, 4)


@dataclass(frozen=True)
class _DcdInfo:
    n_atoms: int
    nset: int
    istart: int
    nsavc: int
    header_size: int
    n_whole: int  # whole frames present (from the file size)


def _read_dcd_info(path: Path) -> _DcdInfo:
    """Header of a DCD written by :class:`TrajectoryWriter` (or one of the same layout)."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        raw = fh.read(_DCD_HEADER.size)
        if len(raw) < _DCD_HEADER.size:
            raise FileFormatError(f"{path} is too short for a DCD header ({size} bytes)")
        v = _DCD_HEADER.unpack(raw)
        if v[0] != 84 or v[1] != b"CORD" or v[-1] != 84:
            raise FileFormatError(
                f"{path} is not a little-endian DCD coordinate file (no 84/'CORD' header "
                "record) as cellase.io.TrajectoryWriter writes"
            )
        nset, istart, nsavc = v[2], v[3], v[4]
        namnf, has_cell, four_dims, version = v[10], v[12], v[13], v[-2]
        if version == 0 or has_cell or four_dims or namnf:
            raise FileFormatError(
                f"{path} is a DCD of another layout than cellase.io.TrajectoryWriter's "
                f"(CHARMM version {version}, unit cell {has_cell}, 4 dims {four_dims}, "
                f"{namnf} fixed atoms); to append, write a new trajectory with mode='w'"
            )
        raw = fh.read(4)
        tsize = struct.unpack("<i", raw)[0] if len(raw) == 4 else -1
        if tsize < 4 or (tsize - 4) % 80:
            raise FileFormatError(f"{path}: bad DCD title record size {tsize}")
        fh.seek(tsize, os.SEEK_CUR)
        tail = fh.read(16)
        if len(tail) < 16:
            raise FileFormatError(f"{path}: truncated DCD header")
        end, four, n_atoms, four2 = struct.unpack("<4i", tail)
        if end != tsize or four != 4 or four2 != 4 or n_atoms < 0:
            raise FileFormatError(f"{path}: damaged DCD header (title or NATOM record)")
        header_size = fh.tell()
    frame = 3 * (4 * n_atoms + 8)
    return _DcdInfo(n_atoms, nset, istart, nsavc, header_size, (size - header_size) // frame)


def _frame_bytes(positions: NDArray) -> bytes:
    """One DCD frame: the X, Y and Z records (float32, little-endian, Fortran markers)."""
    xyz = np.asarray(positions, dtype="<f4")
    marker = struct.pack("<i", 4 * len(xyz))
    return b"".join(marker + np.ascontiguousarray(xyz[:, d]).tobytes() + marker for d in range(3))


class TrajectoryWriter:
    """Write a relaxation trajectory that MDAnalysis reads with its bond topology.

    Two files: ``<stem>.data``, a LAMMPS data file of the network
    (:func:`write_lammps_data`, bond types by fibre class, so that each bond's
    class is its MDAnalysis bond type, see :func:`~cellase.io.bond_type_names`), and
    ``<stem>.dcd``, a binary CHARMM/NAMD DCD file with one frame of positions
    per :meth:`write`. Read them back with :func:`read_trajectory`.

    Parameters
    ----------
    path : str or os.PathLike
        ``<stem>.dcd``, ``<stem>.data`` or a prefix ``<stem>``
        (:func:`trajectory_paths`); its directory must exist.
    atoms : ase.Atoms
        The network (with a topology and the ``node_kind`` and ``cell_id``
        arrays). The data file is written from it; :meth:`write` without an
        argument writes *its* current positions, so pass the Atoms the
        optimiser moves.
    interval : int, default 1
        Optimiser steps between frames: used by :meth:`attach` and stored as
        the DCD's NSAVC. :meth:`write` itself writes every time it is called.
    mode : {"w", "a", "x"}, default "w"
        ``"w"``: (over)write both files. ``"x"``: like ``"w"`` but raise
        :class:`FileExistsError` if either file exists. ``"a"``: append
        frames to an existing DCD of the same number of atoms (a partial
        last frame of an interrupted run is cut off first; the data file is
        kept, or written if missing); without an existing DCD, like ``"w"``.

    Attributes
    ----------
    data_path, dcd_path : pathlib.Path
        The two files.
    n_atoms : int
        Atoms per frame.
    n_frames : int
        Frames in the DCD so far.
    interval : int
        As given.
    steps : list of int
        Optimiser step of each frame written by this writer: the ``step``
        passed to :meth:`write` / :meth:`finish` (:meth:`attach` passes the
        optimiser's), else the DCD's regular grid ``ISTART + k * interval``.
    types : LammpsTypes or None
        Type numbering of the data file written (None if ``mode="a"`` kept
        an existing one).

    Raises
    ------
    ParameterError
        *interval* not a positive int, or an unknown *mode*.
    TopologyError
        *atoms* lacks a topology or a per-node array; in mode ``"a"``, an
        existing DCD with another number of atoms.
    FileFormatError
        In mode ``"a"``, an existing file that is not such a DCD.

    Notes
    -----
    The constructor writes no frame: the first :meth:`write` (ASE calls
    observers at step 0 too, before the first step) writes frame 0.

    **Units.** Positions are written as they are, in µm, as float32.
    MDAnalysis labels DCD lengths Å; with no unit conversion between Å and
    its own length unit (Å), the numbers it returns are the µm values
    (``convert_units`` changes nothing). The header's DELTA makes one
    optimiser step read as 1 "ps": ``ts.time`` of frame k is ``ISTART + k *
    interval`` (exactly so through :func:`read_trajectory`; a frame written
    off that grid, like the final one of :meth:`finish`, keeps its step only
    in :attr:`steps`).

    **Layout** (little-endian; each record framed by its byte length as a
    4-byte int before and after, as Fortran unformatted files are): header
    record of 84 bytes — ``"CORD"``, NSET (frames), ISTART, NSAVC (=
    *interval*), NSTEP (last step written), four zeros, NAMNF = 0 (no fixed
    atoms), DELTA (float32), 0 (no unit cell), eight zeros, CHARMM version
    24; title record (NTITLE = 3 lines of 80 characters); NATOM record; then
    per frame the X, Y and Z records of NATOM float32 each. No unit-cell
    block: MDAnalysis reports no box dimensions.

    **Interruption.** Every :meth:`write` appends a whole frame, updates the
    header counts in place and flushes to the operating system, so a run that
    stops at any point (an exception, a killed process) leaves a DCD that
    reads with the frames written so far.

    Examples
    --------
    >>> import os, tempfile
    >>> import numpy as np
    >>> from ase import Atoms
    >>> from cellase import io, topology
    >>> atoms = Atoms(positions=[[0, 0, 0], [1, 0, 0], [1, 1, 0]])
    >>> _ = topology.set_bonds(atoms, [0, 1], [1, 2], ["cortex", "ventral_sf"])
    >>> stem = os.path.join(tempfile.mkdtemp(), "relax")
    >>> with io.TrajectoryWriter(stem, atoms) as traj:
    ...     for k in range(3):
    ...         atoms.positions[:, 0] *= 1.1
    ...         traj.write()
    >>> traj.n_frames, traj.dcd_path.name, traj.data_path.name
    (3, 'relax.dcd', 'relax.data')
    >>> u = io.read_trajectory(stem)                                  # doctest: +SKIP
    >>> len(u.trajectory), [io.bond_type_names()[b.type] for b in u.bonds]  # doctest: +SKIP
    (3, ['cortex', 'ventral_sf'])

    As an ASE observer, with the final state written once:

    >>> import cellase
    >>> cell = cellase.relaxation.prepare(cellase.build.endothelial_cell(seed=1))
    >>> cell.calc = cellase.calculators.NetworkCalculator(activated=True)
    >>> opt = cellase.optimize.Newton(cell, logfile=None, norm="l2")
    >>> traj = io.TrajectoryWriter(stem + "_cell.dcd", cell, interval=10)
    >>> traj.attach(opt)
    >>> opt.run(fmax=1e-3)
    True
    >>> traj.finish(step=opt.nsteps) == len(range(0, opt.nsteps, 10)) + 1
    True
    """

    def __init__(
        self, path: PathLike, atoms: Atoms, *, interval: int = 1, mode: str = "w"
    ) -> None:
        if not isinstance(atoms, Atoms):
            raise TypeError(f"expected an ase.Atoms, got {type(atoms).__name__}")
        if isinstance(interval, bool) or not isinstance(interval, int | np.integer):
            raise ParameterError(f"interval = {interval!r} must be an int >= 1 (optimiser steps)")
        if interval < 1:
            raise ParameterError(f"interval = {interval!r} must be >= 1 (optimiser steps)")
        if mode not in _TRAJECTORY_MODES:
            raise ParameterError(
                f"mode = {mode!r} is not valid; choose one of {_TRAJECTORY_MODES}"
            )
        self.data_path, self.dcd_path = trajectory_paths(path)
        self.atoms = atoms
        self.n_atoms = len(atoms)
        self.interval = int(interval)
        self.steps: list[int] = []
        self.types: LammpsTypes | None = None
        self._node_id = (
            np.array(atoms.arrays["node_id"], copy=True) if "node_id" in atoms.arrays else None
        )
        self._fh = None
        self._last: bytes | None = None
        self._frame_size = 3 * (4 * self.n_atoms + 8)

        if mode == "x":
            for p in (self.data_path, self.dcd_path):
                if p.exists():
                    raise FileExistsError(
                        errno.EEXIST, "trajectory file exists; use mode='w' to replace it", str(p)
                    )
        if mode == "a" and self.dcd_path.is_file():
            self._open_append()
        else:
            self.types = write_lammps_data(self.data_path, atoms, bond_types="class")
            self._istart = 0
            self._n_frames = 0
            self._header_size = 0
            self._fh = open(self.dcd_path, "wb")
            header = _dcd_header(self.n_atoms, 0, 0, self.interval, 0, self._titles())
            self._header_size = len(header)
            self._fh.write(header)
            self._fh.flush()

    def _titles(self) -> bytes:
        return _dcd_titles(self.data_path.name)

    def _open_append(self) -> None:
        info = _read_dcd_info(self.dcd_path)
        if info.n_atoms != self.n_atoms:
            raise TopologyError(
                f"{self.dcd_path} holds frames of {info.n_atoms} atoms; these atoms are "
                f"{self.n_atoms}: append only the same network (or use mode='w')"
            )
        if info.nsavc != self.interval and info.n_whole:
            raise ParameterError(
                f"interval = {self.interval} differs from the existing trajectory's "
                f"{info.nsavc} ({self.dcd_path}); append with interval={info.nsavc}"
            )
        if not self.data_path.is_file():
            self.types = write_lammps_data(self.data_path, self.atoms, bond_types="class")
        self._istart = info.istart if info.n_whole else 0
        self._n_frames = info.n_whole
        self._header_size = info.header_size
        self._fh = open(self.dcd_path, "r+b")
        end = info.header_size + info.n_whole * self._frame_size
        self._fh.truncate(end)  # a partial frame of an interrupted run
        if info.n_whole:
            self._fh.seek(end - self._frame_size)
            self._last = self._fh.read(self._frame_size)
        self._fh.seek(end)
        self._update_header(self._istart + max(info.n_whole - 1, 0) * self.interval)

    # ------------------------------------------------------------------
    @property
    def n_frames(self) -> int:
        """Frames in the DCD so far."""
        return self._n_frames

    @property
    def closed(self) -> bool:
        """True once :meth:`close` (or :meth:`finish`) was called."""
        return self._fh is None

    def __repr__(self) -> str:
        state = "closed" if self.closed else "open"
        return (
            f"TrajectoryWriter({str(self.dcd_path)!r}, n_atoms={self.n_atoms}, "
            f"n_frames={self.n_frames}, interval={self.interval}, {state})"
        )

    def _update_header(self, nstep: int) -> None:
        fh = self._fh
        end = fh.tell()
        fh.seek(8)  # NSET, ISTART, NSAVC, NSTEP follow the marker and "CORD"
        fh.write(struct.pack("<4i", self._n_frames, self._istart, self.interval, nstep))
        fh.seek(end)
        fh.flush()

    def _frame(self, atoms: Atoms | None) -> bytes:
        if atoms is None:
            atoms = self.atoms
        elif not isinstance(atoms, Atoms):
            raise TypeError(f"expected an ase.Atoms or None, got {type(atoms).__name__}")
        if len(atoms) != self.n_atoms:
            raise TopologyError(
                f"cannot write a frame of {len(atoms)} atoms to {self.dcd_path.name}: the "
                f"trajectory has {self.n_atoms} atoms (write the same atoms, in the same order)"
            )
        if self._node_id is not None and "node_id" in atoms.arrays:
            same = np.array_equal(atoms.arrays["node_id"], self._node_id)
            if not same:
                raise TopologyError(
                    f"the atoms' node_id order differs from that of the trajectory "
                    f"{self.dcd_path.name}: write the same atoms, in the same order"
                )
        return _frame_bytes(atoms.positions)

    def write(self, atoms: Atoms | None = None, *, step: int | None = None) -> None:
        """Append one frame: the positions of *atoms* [µm] (default: the writer's atoms).

        Parameters
        ----------
        atoms : ase.Atoms, optional
            The same network as at construction (same atoms, same order); its
            positions are written as float32.
        step : int, optional
            Optimiser step of the frame (recorded in :attr:`steps`; the
            first frame's step becomes the DCD's ISTART).

        Raises
        ------
        TopologyError
            Another number of atoms, or another ``node_id`` order.
        ValueError
            The writer is closed.
        """
        if self._fh is None:
            raise ValueError(f"cannot write to {self.dcd_path.name}: the trajectory is closed")
        frame = self._frame(atoms)
        if step is not None:
            step = int(step)
        if self._n_frames == 0:
            self._istart = 0 if step is None else step
        if step is None:
            step = self._istart + self._n_frames * self.interval
        self._fh.write(frame)
        self._n_frames += 1
        self._last = frame
        self.steps.append(step)
        self._update_header(step)

    def __call__(self, atoms: Atoms | None = None) -> None:
        """Same as :meth:`write` (so the writer itself can be an ASE observer)."""
        self.write(atoms)

    def attach(self, optimizer: Any) -> None:
        """Attach to an ASE optimiser: a frame every :attr:`interval` steps, with its step.

        ASE calls observers at step 0 and after every step whose number is a
        multiple of the interval; the writer writes its own atoms (the ones
        the optimiser moves) and records ``optimizer.nsteps`` in :attr:`steps`.
        """
        optimizer.attach(self._observe, self.interval, optimizer)

    def _observe(self, optimizer: Any) -> None:
        self.write(step=optimizer.nsteps)

    def finish(self, atoms: Atoms | None = None, *, step: int | None = None) -> int:
        """Write the final state unless it is the last frame already, then close.

        Parameters
        ----------
        atoms : ase.Atoms, optional
            The final state (default: the writer's atoms).
        step : int, optional
            Its optimiser step (see :meth:`write`).

        Returns
        -------
        int
            Frames in the finished trajectory.
        """
        if self._fh is None:
            raise ValueError(f"cannot finish {self.dcd_path.name}: the trajectory is closed")
        if self._frame(atoms) != self._last:
            self.write(atoms, step=step)
        self.close()
        return self._n_frames

    def close(self) -> None:
        """Close the DCD file (the header is up to date after every write). Idempotent."""
        if self._fh is not None:
            fh, self._fh = self._fh, None
            fh.close()

    def __enter__(self) -> TrajectoryWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_trajectory(path: PathLike, **universe_kwargs: Any) -> MDAnalysis.Universe:
    """Read a trajectory written by :class:`TrajectoryWriter` as an MDAnalysis Universe.

    Parameters
    ----------
    path : str or os.PathLike
        ``<stem>.dcd``, ``<stem>.data`` or the prefix ``<stem>``.
    **universe_kwargs
        Passed to :class:`MDAnalysis.Universe` (e.g. ``in_memory=True``).

    Returns
    -------
    MDAnalysis.Universe
        Topology from ``<stem>.data`` (``format="DATA"``, ``atom_style="id
        resid type x y z"``: atom index = atom index of the Atoms, ``resid`` =
        ``cell_id + 1``, atom types as :func:`~cellase.io.atom_type_names`, bond types
        as :func:`~cellase.io.bond_type_names`), frames from ``<stem>.dcd``; positions are
        the µm values (MDAnalysis calls them Å), ``ts.time`` is the optimiser
        step on the DCD's grid (see :class:`TrajectoryWriter`).

    Raises
    ------
    ImportError
        MDAnalysis is not installed (``pip install MDAnalysis``).
    FileNotFoundError
        One of the two files is missing.
    FileFormatError
        The DCD is not one of :class:`TrajectoryWriter`'s layout.

    Notes
    -----
    MDAnalysis merges bonds that join the same two atoms: where a network
    has two such bonds (two relayed perinuclear SFs sharing an FA and their
    nuclear relay point), ``len(u.bonds)`` is less than the topology's bond
    count. Cache ``u.bonds``: each access rebuilds the group (~0.1 s at 20k
    bonds).

    Examples
    --------
    Bond lengths per fibre class over the frames:

    >>> import numpy as np
    >>> from cellase.io import bond_type_names
    >>> u = read_trajectory("relax.dcd")                             # doctest: +SKIP
    >>> bonds = u.bonds                                              # doctest: +SKIP
    >>> names = bond_type_names()
    >>> cls = np.array([names[b.type] for b in bonds])               # doctest: +SKIP
    >>> for ts in u.trajectory:                                      # doctest: +SKIP
    ...     sf = bonds.values()[cls == "ventral_sf"]  # lengths [µm]
    """
    try:
        import MDAnalysis
    except ImportError as exc:
        raise ImportError(
            "reading a trajectory needs MDAnalysis, which is not installed: "
            "pip install MDAnalysis (or pip install 'cellase[test]')"
        ) from exc
    data, dcd = trajectory_paths(path)
    for p in (data, dcd):
        if not p.is_file():
            raise FileNotFoundError(errno.ENOENT, "trajectory file not found", str(p))
    info = _read_dcd_info(dcd)
    kwargs: dict[str, Any] = {"dt": float(max(info.nsavc, 1))}  # ts.time = optimiser step
    kwargs.update(universe_kwargs)
    return MDAnalysis.Universe(
        str(data),
        str(dcd),
        topology_format="DATA",
        format="DCD",
        atom_style="id resid type x y z",
        **kwargs,
    )
