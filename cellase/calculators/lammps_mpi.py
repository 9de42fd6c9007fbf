"""LAMMPS minimisation on several MPI ranks: :func:`minimize_mpi`.

The in-process :class:`~cellase.calculators.LammpsCalculator` runs LAMMPS on
one rank. For monolayers too large for that (or for one machine),
:func:`minimize_mpi` writes the prepared network to a LAMMPS data file and a
JSON job file, launches::

    mpiexec -n RANKS python -m cellase.calculators.lammps_mpi JOB.json

and reads the relaxed positions, the FA forces and the minimiser's statistics
back from an ``.npz`` file written by rank 0. Every rank runs the same entry
point (:func:`main`); the LAMMPS wheel's ``liblammps`` initialises MPI itself
(no mpi4py): ``lammps.lammps()`` without a communicator opens on
``MPI_COMM_WORLD``, so under ``mpiexec -n 2`` the two processes form one LAMMPS
run with ``extract_setting("world_size") == 2`` (checked on every run: the
result records it, and a mismatch — e.g. an ``mpiexec`` of another MPI library,
which starts independent one-rank runs — is an error).

What each rank does
-------------------
``units lj`` (µm, nN, nN·µm), ``dimension 2``, ``boundary s s p`` (shrink-wrap:
the box follows the atoms, none is lost), ``processors * * 1``, the ghost
cut-off below, ``special_bonds lj/coul 0.0 1.0 1.0`` (there is no pair style,
so the 1-3/1-4 special lists are never used: skipping them saves 0.8 s and
~160 MB per rank at 500k bonds), ``bond_style bilinear/cellase CONVENTION``,
``read_data`` (one bond type per bond, Bond Coeffs ``r_a K_t K_c`` of the
activated law, held atoms as atom type 4), ``fix setforce 0 0 0`` on the held
atoms, ``fix enforce2d``, ``min_style cg`` + ``min_modify line forcezero`` (or
``fire``), ``minimize 0 FMAX STEPS MAXEVAL``. Then the hold is removed, one
force evaluation (``run 0``) gives the forces on every atom at the final
positions (the FA forces), and ``gather_atoms`` (collective) collects
positions and forces in atom-ID order.

Ghost cut-off (long stress fibres)
----------------------------------
With several ranks, a bond is computed by the rank that owns its first atom,
which needs the second atom as a local or ghost atom; ghosts are the atoms
within ``comm_modify cutoff`` of the rank's sub-domain, refreshed at every
re-neighbouring (the minimisers check every step). So the cut-off must exceed
how far any bond reaches across a sub-domain boundary *at every
re-neighbouring* — bounded by the longest bond: ventral SFs are single
FA-to-FA bonds of up to 104 µm in the 203-cell monolayer at ε_A = 0.1
(perinuclear SFs up to 84 µm, everything else < 23 µm). A missing partner is
never silent: LAMMPS stops with "Bond atoms ... missing", raised here as
:class:`LammpsError`. The rule chosen (:func:`default_ghost_cutoff`)::

    cutoff = 1.5 * max(longest bond now, longest r_a) + 0.3 µm (the neighbour skin)

It is the bound, with room for any bond to stretch by 50 % during the
minimisation, and it is LAMMPS' own bond-length estimate (LAMMPS warns below
``1.5 max r_a + skin``). A shorter cut-off gives bit-identical results as
long as it works (ghosts do not change the arithmetic): on 2 ranks the
203-cell monolayer ran with 90 µm, because no long SF happened to cross the
cut at full length — but that is luck, not a rule. The price is the ghost
layer: at 156 µm on 2 ranks (two 525 µm slabs of the 1050 µm square), ~45k
ghosts per rank, 30 % of its 151k atoms (26k at 90 µm). For a square interior
sub-domain of side d the ghosts are ``(1 + 2c/d)² − 1`` of its atoms (c the
cut-off): 150 % at d = 525 µm, 27 % at d = 2.5 mm. So MPI pays off for
monolayers much larger than the 1 mm² reference (or for memory), with
sub-domains of a few mm; *ghost_cutoff* overrides the rule (measured costs:
``benchmarks/monolayer_lammps.py``).

Beyond one machine
------------------
The job needs only a filesystem that every rank sees: pass a *workdir* on it,
an *mpiexec* of the MPI library ``liblammps`` links (the mpich wheel's
``<sys.prefix>/bin/mpiexec``) and its host options in *mpiexec_args* (e.g.
``["-f", "hostfile"]``); the same Python environment must exist on every host.

Examples
--------
>>> import numpy as np, cellase
>>> from cellase.relaxation import prepare
>>> from cellase.calculators.lammps_mpi import minimize_mpi
>>> cell = prepare(cellase.build.endothelial_cell(seed=1), area_strain=0.1)
>>> res = minimize_mpi(cell, ranks=2, fmax=1e-2)
>>> res.world_size, res.converged, res.residual < 1e-2
(2, True, True)
>>> bool(np.abs(res.fa_forces.sum(axis=0)).max() < 1e-2)  # balanced FA forces
True
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from ase import Atoms
from numpy.typing import NDArray

from .. import io, law
from ..checks import check_count, check_positive
from ..errors import ParameterError, TopologyError
from ..topology import ensure_node_arrays, fixed_dof_mask, get_bonds
from .lammps import MinimizeResult
from .lammps_runtime import (
    PLUGIN_STYLE,
    LammpsError,
    load_lammps,
    new_lammps,
    plugin_library,
    plugin_status,
)

__all__ = [
    "MIN_STYLES",
    "MpiMinimizeResult",
    "default_mpiexec",
    "default_ghost_cutoff",
    "main",
    "minimize_mpi",
]

#: Minimiser styles of :func:`minimize_mpi`.
MIN_STYLES: tuple[str, ...] = ("cg", "fire")
#: LAMMPS' neighbour skin in ``units lj`` (0.3 distance units = µm here).
SKIN = 0.3
#: Version of the job-file layout.
JOB_FORMAT = 1
_HELD_TYPE = 4  # io.write_lammps_data(fa_type=True): the "fa" atom type
_EVALS_RE = re.compile(r"Iterations, force evaluations\s*=\s*(\d+)\s+(\d+)")
_STOP_RE = re.compile(r"Stopping criterion\s*=\s*(.+)")
_FNORM_RE = re.compile(r"Force two-norm initial, final\s*=\s*(\S+)\s+(\S+)")


@dataclass
class MpiMinimizeResult(MinimizeResult):
    """Outcome of :func:`minimize_mpi` (a :class:`~cellase.calculators.lammps.MinimizeResult`).

    Attributes
    ----------
    n_iter, n_evaluations : int
        LAMMPS minimiser iterations and force evaluations.
    residual : float
        2-norm of the forces on the free (not held) nodes at the final
        positions, recomputed after the minimisation [nN].
    stop_reason : str
        LAMMPS' stopping criterion ("force tolerance", "max iterations",
        "linesearch alpha is zero", ...).
    wall_time : float
        Seconds inside LAMMPS' ``minimize`` (rank 0).
    atoms : ase.Atoms
        A copy of the input with the relaxed positions (constraints kept, no
        calculator).
    energy : float
        Network energy at the final positions [nN·µm].
    fa_indices : ndarray of int
        Indices of the held atoms (row order of *fa_forces*).
    fa_forces : ndarray, shape (n_held, 2)
        Force the network exerts on each held (FA) node at the final
        positions [nN] — the same quantity as
        :attr:`cellase.relaxation.RelaxResult.fa_forces`.
    converged : bool
        ``residual < fmax``.
    fmax : float
        The tolerance asked for [nN].
    fnorm : float
        LAMMPS' own final force 2-norm (its stopping quantity) [nN].
    ranks, world_size : int
        MPI ranks asked for and the size of the communicator LAMMPS ran on.
    ghost_cutoff : float
        ``comm_modify cutoff`` used [µm].
    setup_time : float
        Seconds from the LAMMPS instance to the first force evaluation (plugin
        load, ``read_data``) on rank 0.
    write_time : float
        Seconds writing the data file (parent).
    total_time : float
        Seconds of the whole call (files, launch, read-back).
    rank_stats : list of dict
        Per rank: ``rank``, ``nlocal`` / ``nghost`` atoms and ``nbonds`` at
        the start, ``peak_rss_mb`` (``VmHWM``: peak resident set) and
        ``seconds`` (the rank's lifetime inside :func:`main`).
    peak_rss_mb : float
        Largest ``peak_rss_mb`` of the ranks [MB]; ``sum_rss_mb`` their sum.
    workdir : str or None
        The directory kept with data, job, log and output files (None for a
        temporary directory, removed after the call).
    """

    atoms: Atoms = field(repr=False, default=None)  # type: ignore[assignment]
    energy: float = float("nan")
    fa_indices: NDArray = field(repr=False, default=None)  # type: ignore[assignment]
    fa_forces: NDArray = field(repr=False, default=None)  # type: ignore[assignment]
    converged: bool = False
    fmax: float = float("nan")
    fnorm: float = float("nan")
    ranks: int = 1
    world_size: int = 1
    ghost_cutoff: float = float("nan")
    setup_time: float = float("nan")
    write_time: float = float("nan")
    total_time: float = float("nan")
    rank_stats: list[dict[str, Any]] = field(default_factory=list, repr=False)
    peak_rss_mb: float = float("nan")
    sum_rss_mb: float = float("nan")
    workdir: str | None = None


# --------------------------------------------------------------------------- parent side


def default_mpiexec() -> Path | None:
    """The ``mpiexec`` to use: ``$CELLASE_MPIEXEC``, the mpich wheel's, or one on PATH.

    The mpich wheel installs ``<sys.prefix>/bin/mpiexec`` (Hydra), the launcher
    of the MPI library ``liblammps`` is linked against; a system ``mpiexec``
    of another MPI library would start independent one-rank runs.

    Returns
    -------
    pathlib.Path or None
        None if none is found.

    Examples
    --------
    >>> from cellase.calculators.lammps_mpi import default_mpiexec
    >>> default_mpiexec().name
    'mpiexec'
    """
    env = os.environ.get("CELLASE_MPIEXEC", "").strip()
    if env:
        return Path(env) if Path(env).is_file() else None
    for prefix in (sys.prefix, sys.exec_prefix):
        p = Path(prefix) / "bin" / "mpiexec"
        if p.is_file() and os.access(p, os.X_OK):
            return p
    found = shutil.which("mpiexec")
    return Path(found) if found else None


def default_ghost_cutoff(atoms: Atoms, activated: bool = True) -> float:
    """The default ghost cut-off of :func:`minimize_mpi` for *atoms* [µm].

    ``1.5 · max(longest bond, longest r_a) + 0.3`` (LAMMPS' neighbour skin):
    every bond may stretch by 50 % before a rank misses its partner atom
    (module docstring).

    Examples
    --------
    >>> import cellase
    >>> from cellase.calculators.lammps_mpi import default_ghost_cutoff
    >>> cell = cellase.build.endothelial_cell(seed=1)
    >>> 1.5 * 20 < default_ghost_cutoff(cell) < 1.5 * 200  # the longest SF sets it
    True
    """
    bonds = get_bonds(atoms)
    if len(bonds) == 0:
        raise TopologyError("the network has no bonds: nothing for LAMMPS to compute")
    longest = max(float(bonds.lengths(atoms.positions).max()), float(bonds.r_a(activated).max()))
    return 1.5 * longest + SKIN


def _held_mask(atoms: Atoms) -> NDArray:
    try:
        fixed = fixed_dof_mask(atoms)
    except NotImplementedError as exc:
        raise ParameterError(
            f"minimize_mpi holds atoms by FixAtoms only: {exc}; prepare the network with "
            "cellase.relaxation.prepare(atoms, area_strain)"
        ) from None
    if np.any(fixed.any(axis=1) != fixed.all(axis=1)):
        raise ParameterError("LAMMPS minimize holds whole atoms only (FixAtoms), not FixCartesian")
    held = fixed.all(axis=1)
    if not held.any():
        raise TopologyError(
            "no atom is held (no FixAtoms constraint): nothing holds the network, whose "
            "minimum is then not unique; prepare it with cellase.relaxation.prepare(atoms, "
            "area_strain), which holds the FA nodes at their prescribed positions"
        )
    return held


def _read_text(path: Path, tail: int | None = None) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return ""
    if tail is not None:
        text = "\n".join(text.strip().splitlines()[-tail:])
    return text


def _kill_group(proc: subprocess.Popen) -> None:
    """End the launcher we started and its ranks (its own process group)."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            return
        try:
            proc.wait(timeout=5)
            return
        except subprocess.TimeoutExpired:
            continue


def _rank_error(work: Path) -> LammpsError | None:
    """The LammpsError reported by the ranks (rank 0's first, then the lowest rank)."""
    reports = []
    for p in sorted(work.glob("error-rank*.json")):
        try:
            reports.append(json.loads(p.read_text(encoding="utf-8")))
        except (OSError, ValueError):
            continue
    if not reports:
        return None
    reports.sort(key=lambda r: (not r.get("fatal", False), r.get("rank", 0)))
    r = reports[0]
    ranks = sorted({int(x.get("rank", -1)) for x in reports})
    msg = r.get("message", "unknown error")
    where = f"rank {r.get('rank')}" + (f" (reported by ranks {ranks})" if len(ranks) > 1 else "")
    return LammpsError(
        f"LAMMPS failed on {where} of the MPI run: {msg}",
        lammps_message=r.get("lammps_message", msg),
        fatal=bool(r.get("fatal", False)),
    )


def minimize_mpi(
    atoms: Atoms,
    *,
    ranks: int = 2,
    fmax: float = 1e-3,
    style: str = "cg",
    steps: int = 10**6,
    max_evaluations: int | None = None,
    convention: str | None = None,
    activated: bool = True,
    ghost_cutoff: float | None = None,
    workdir: str | os.PathLike | None = None,
    mpiexec: str | os.PathLike | None = None,
    mpiexec_args: Sequence[str] = (),
    max_time: float | None = None,
    timeout: float | None = None,
) -> MpiMinimizeResult:
    """Relax a prepared network with LAMMPS' minimiser on *ranks* MPI ranks.

    Parameters
    ----------
    atoms : ase.Atoms
        A prepared network (:func:`cellase.relaxation.prepare`): FA nodes held
        by ``FixAtoms`` at their prescribed positions. Not modified.
    ranks : int
        MPI ranks (``mpiexec -n``), >= 1.
    fmax : float
        Tolerance on the 2-norm of the global free-node force vector [nN]
        (LAMMPS' ``ftol``; 1e-3 nN = the reference's 1 pN).
    style : {"cg", "fire"}
        ``cg``: conjugate gradient with ``min_modify line forcezero``;
        ``fire``: LAMMPS' FIRE.
    steps, max_evaluations : int
        Iteration and force-evaluation caps (default evaluations: 10 × steps).
    convention : {"force-strain", "printed"}, optional
        Energy convention; default: the Atoms' ``info["cellase_convention"]``.
    activated : bool
        Zero-force lengths ``r_a = a r0`` (True, the cell problem) or ``r0``.
    ghost_cutoff : float, optional
        ``comm_modify cutoff`` [µm]; default :func:`default_ghost_cutoff` (1.5 × the
        longest bond or r_a, + skin). Shorter than a bond crossing two ranks'
        sub-domains gives a :class:`LammpsError` ("Bond atoms ... missing").
    workdir : path, optional
        Directory for the data, job, log and output files, kept after the
        call (created if missing); default: a temporary directory, removed.
    mpiexec : path, optional
        The launcher; default :func:`default_mpiexec`.
    mpiexec_args : sequence of str
        Extra launcher options before the program (e.g. ``["-f", "hosts"]``).
    max_time : float, optional
        Wall-time limit of the minimisation itself [s] (LAMMPS ``timer
        timeout``): it then stops with ``stop_reason`` "walltime limit
        reached" and the state reached is returned.
    timeout : float, optional
        Seconds before the launcher and its ranks are ended (LammpsError,
        nothing returned): a guard against hangs; use *max_time* to cap
        the work.

    Returns
    -------
    MpiMinimizeResult
        Relaxed copy (``.atoms``), FA forces, energy, statistics and per-rank
        memory. Not reaching *fmax* is not an error: see ``converged`` and
        ``stop_reason``.

    Raises
    ------
    ParameterError
        Bad *ranks*, *fmax*, *style*, *steps*, *ghost_cutoff*, or constraints
        other than FixAtoms.
    TopologyError
        No bonds, or no held atom (the network was not prepared).
    LammpsError
        No ``mpiexec``, no compiled plugin, a LAMMPS error on any rank (with
        LAMMPS' message), a crash, a timeout, or an MPI world of the wrong size.

    Examples
    --------
    >>> import cellase
    >>> from cellase.relaxation import prepare
    >>> from cellase.calculators.lammps_mpi import minimize_mpi
    >>> cell = prepare(cellase.build.endothelial_cell(seed=1), 0.1)
    >>> res = minimize_mpi(cell, ranks=1, fmax=1e-2)
    >>> res.converged, res.stop_reason
    (True, 'force tolerance')
    """
    t_start = time.perf_counter()
    if not isinstance(atoms, Atoms):
        raise ParameterError(f"expected an ase.Atoms, got {type(atoms).__name__}")
    ranks = check_count(ranks, "ranks", 1)
    fmax = check_positive(fmax, "fmax", "[nN]")
    if style not in MIN_STYLES:
        raise ParameterError(f"style {style!r} is not known; valid: {', '.join(MIN_STYLES)}")
    steps = check_count(steps, "steps", 1)
    maxeval = 10 * steps if max_evaluations is None else max_evaluations
    maxeval = check_count(maxeval, "max_evaluations", 1)
    if max(steps, maxeval) > 2**31 - 1:
        raise ParameterError("steps and max_evaluations must be < 2**31 (LAMMPS int)")
    if timeout is not None:
        timeout = check_positive(timeout, "timeout", "[s]")
    if max_time is not None:
        max_time = check_positive(max_time, "max_time", "[s]")
    conv = law.check_convention(convention or atoms.info.get("cellase_convention", "force-strain"))
    bonds = get_bonds(atoms)  # TopologyError without a topology
    if len(bonds) == 0:
        raise TopologyError("the network has no bonds: nothing for LAMMPS to compute")
    held = _held_mask(atoms)
    pos = atoms.get_positions()
    if not np.all(np.isfinite(pos)):
        raise ParameterError("atoms have non-finite positions")
    cutoff = default_ghost_cutoff(atoms, activated)
    if ghost_cutoff is not None:
        cutoff = check_positive(ghost_cutoff, "ghost_cutoff", "[µm]")
    launcher = Path(mpiexec) if mpiexec is not None else default_mpiexec()
    if launcher is None or not launcher.is_file():
        raise LammpsError(
            f"mpiexec not found ({'given: ' + str(mpiexec) if mpiexec else 'looked for'} "
            f"$CELLASE_MPIEXEC, {Path(sys.prefix) / 'bin' / 'mpiexec'} and PATH): install "
            'the MPI runtime of the LAMMPS wheel with pip install "lammps[mpi]" (the mpich '
            "wheel brings mpiexec), or pass mpiexec= / set CELLASE_MPIEXEC"
        )
    # compile (or find) the plugin once here, so the ranks never race to build it
    load_lammps()
    plugin = plugin_library(build=True)
    if plugin is None:
        st = plugin_status()
        raise LammpsError(
            f"the LAMMPS bond style {PLUGIN_STYLE} is not available ({st.get('state')}: "
            f"{st.get('reason')}); minimize_mpi needs the compiled plugin (a C++ compiler, "
            "g++) — there is no bond_style table fallback on MPI ranks"
        )

    keep = workdir is not None
    work = Path(workdir) if keep else Path(tempfile.mkdtemp(prefix="cellase-mpi-"))
    work.mkdir(parents=True, exist_ok=True)
    for stale in ("result.npz", "log.lammps", "stdout.txt", "stderr.txt"):
        (work / stale).unlink(missing_ok=True)
    for stale in [*work.glob("error-rank*.json"), *work.glob("rank*.json")]:
        stale.unlink(missing_ok=True)
    try:
        t0 = time.perf_counter()
        out = atoms.copy()
        out.set_constraint()
        ensure_node_arrays(out)
        out.arrays["fa"] = held.copy()  # write_lammps_data(fa_type=True): held atoms -> type 4
        p = out.get_positions()
        p[:, 2] = 0.0
        out.set_positions(p)
        r_a = bonds.r_a(activated)
        io.write_lammps_data(
            work / "system.data",
            out,
            bond_types="per-bond",
            fa_type=True,
            bond_coeffs=np.c_[r_a, bonds.k_t, bonds.k_c],
        )
        write_time = time.perf_counter() - t0
        job = {
            "format": JOB_FORMAT,
            "data": str(work / "system.data"),
            "output": str(work / "result.npz"),
            "log": str(work / "log.lammps"),
            "workdir": str(work),
            "plugin": str(plugin),
            "convention": conv,
            "fmax": fmax,
            "steps": steps,
            "max_evaluations": maxeval,
            "min_style": style,
            "ghost_cutoff": cutoff,
            "max_time": max_time,
            "held_type": _HELD_TYPE,
            "n_atoms": len(atoms),
            "n_held": int(held.sum()),
        }
        (work / "job.json").write_text(json.dumps(job, indent=1), encoding="utf-8")
        res = _launch(job, work / "job.json", ranks, launcher, mpiexec_args, timeout)

        new = atoms.copy()
        xy = np.asarray(res["x"], dtype=np.float64)
        p = new.get_positions()
        p[:, :2] = xy
        new.set_positions(p, apply_constraint=False)
        forces = np.asarray(res["f"], dtype=np.float64)
        fa_idx = np.flatnonzero(held)
        residual = float(np.linalg.norm(forces[~held]))
        rank_stats = res["rank_stats"]
        rss = [r.get("peak_rss_mb", float("nan")) for r in rank_stats]
        log = _read_text(work / "log.lammps")
        m = _EVALS_RE.search(log)
        stop = _STOP_RE.search(log)
        fn = _FNORM_RE.search(log)
        return MpiMinimizeResult(
            n_iter=int(res["n_iter"]),
            n_evaluations=int(m.group(2)) if m else -1,
            residual=residual,
            stop_reason=stop.group(1).strip() if stop else "unknown",
            wall_time=float(res["wall_time"]),
            atoms=new,
            energy=float(res["energy"]),
            fa_indices=fa_idx,
            fa_forces=forces[fa_idx].copy(),
            converged=residual < fmax,
            fmax=fmax,
            fnorm=float(fn.group(2)) if fn else float("nan"),
            ranks=ranks,
            world_size=int(res["world_size"]),
            ghost_cutoff=float(cutoff),
            setup_time=float(res["setup_time"]),
            write_time=write_time,
            total_time=time.perf_counter() - t_start,
            rank_stats=rank_stats,
            peak_rss_mb=float(np.nanmax(rss)) if rss else float("nan"),
            sum_rss_mb=float(np.nansum(rss)) if rss else float("nan"),
            workdir=str(work) if keep else None,
        )
    finally:
        if not keep:
            shutil.rmtree(work, ignore_errors=True)


def _launch(
    job: dict[str, Any],
    job_path: Path,
    ranks: int,
    launcher: Path,
    mpiexec_args: Sequence[str],
    timeout: float | None,
) -> dict[str, Any]:
    """Run the ranks on *job_path*; return rank 0's output (arrays and statistics)."""
    work = Path(job["workdir"])
    cmd = [
        str(launcher),
        *[str(a) for a in mpiexec_args],
        "-n",
        str(ranks),
        sys.executable,
        "-m",
        "cellase.calculators.lammps_mpi",
        str(job_path),
    ]
    env = dict(os.environ)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    env.setdefault("OMP_NUM_THREADS", "1")
    with open(work / "stdout.txt", "wb") as so, open(work / "stderr.txt", "wb") as se:
        try:
            proc = subprocess.Popen(
                cmd, stdout=so, stderr=se, stdin=subprocess.DEVNULL, cwd=work, env=env,
                start_new_session=True,
            )  # fmt: skip
        except OSError as exc:
            raise LammpsError(f"starting {launcher} failed: {exc}") from exc
        try:
            rc = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            _kill_group(proc)
            raise LammpsError(
                f"the MPI run ({ranks} ranks) did not finish within timeout = {timeout:g} s "
                f"and was ended; last log lines:\n{_read_text(work / 'log.lammps', 5)}"
            ) from None
        except BaseException:
            _kill_group(proc)
            raise
    err = _rank_error(work)
    if err is not None:
        raise err
    out_path = Path(job["output"])
    if rc != 0 or not out_path.is_file():
        raise LammpsError(
            f"the MPI run exited with status {rc} without a result "
            f"({shlex.join(cmd)}); stderr:\n{_read_text(work / 'stderr.txt', 20)}\n"
            f"last log lines:\n{_read_text(work / 'log.lammps', 10)}"
        )
    with np.load(out_path, allow_pickle=False) as z:
        res = {k: z[k] for k in z.files}
    stats = json.loads(str(res.pop("stats")))
    res.update(stats)
    if int(res["world_size"]) != ranks:
        raise LammpsError(
            f"LAMMPS ran on an MPI world of {int(res['world_size'])} rank(s), not {ranks}: "
            f"{launcher} does not belong to the MPI library liblammps uses (use the mpich "
            "wheel's mpiexec, <sys.prefix>/bin/mpiexec)"
        )
    rank_stats = []
    for r in range(ranks):
        try:
            rank_stats.append(json.loads((work / f"rank{r}.json").read_text(encoding="utf-8")))
        except (OSError, ValueError):
            rank_stats.append({"rank": r})
    res["rank_stats"] = rank_stats
    return res


# --------------------------------------------------------------------------- rank side


def _peak_rss_mb() -> float:
    try:
        for line in open("/proc/self/status", encoding="ascii"):
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data), encoding="utf-8")
    os.replace(tmp, path)


def _gather(lmp, name: str, n: int) -> NDArray:
    """Collective ``gather_atoms`` of a per-atom 3-vector, in atom-ID order, as (n, 2)."""
    data = lmp.gather_atoms(name, 1, 3)
    arr = np.ctypeslib.as_array(data, shape=(n * 3,)).reshape(n, 3)
    return arr[:, :2].copy()


def _rank_commands(job: dict[str, Any]) -> tuple[list[str], list[str]]:
    """The setup commands and the minimisation commands of one rank."""
    setup = [
        "units lj",
        "dimension 2",
        "boundary s s p",
        "atom_style bond",
        "atom_modify map array sort 0 0",
        "processors * * 1",
        f"comm_modify cutoff {float(job['ghost_cutoff'])!r}",
        "special_bonds lj/coul 0.0 1.0 1.0",
        f"bond_style {PLUGIN_STYLE} {job['convention']}",
        f'read_data "{job["data"]}"',
        f"group cellase_held type {int(job['held_type'])}",
        "thermo_style custom step pe fnorm",
        "thermo_modify norm no",
        "fix cellase_hold cellase_held setforce 0.0 0.0 0.0",
        "fix cellase_2d all enforce2d",
    ]
    minimise = [f"min_style {job['min_style']}"]
    if job.get("max_time"):
        secs = max(1, round(float(job["max_time"])))
        minimise.append(f"timer timeout {secs // 3600}:{secs // 60 % 60:02d}:{secs % 60:02d}")
    if job["min_style"] == "cg":
        minimise.append("min_modify line forcezero")
    return setup, minimise


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of every MPI rank: ``python -m cellase.calculators.lammps_mpi JOB.json``.

    Runs the job written by :func:`minimize_mpi`; rank 0 writes the result
    file, every rank ``rank<r>.json`` (its atoms, ghosts and peak memory) and,
    on a LAMMPS error, ``error-rank<r>.json`` (then exits with status 2, or 3
    after an error only some ranks saw, without waiting for the others).
    """
    t_main = time.perf_counter()
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 1:
        print("usage: python -m cellase.calculators.lammps_mpi JOB.json", file=sys.stderr)
        return 64
    job = json.loads(Path(args[0]).read_text(encoding="utf-8"))
    work = Path(job["workdir"])
    rank = int(os.environ.get("PMI_RANK", os.environ.get("OMPI_COMM_WORLD_RANK", "0")))
    lmp = None

    def fail(exc: BaseException, fatal: bool) -> int:
        msg = getattr(exc, "lammps_message", None) or str(exc)
        _write_json_atomic(
            work / f"error-rank{rank}.json",
            {"rank": rank, "message": str(exc), "lammps_message": msg, "fatal": fatal},
        )
        return 3 if fatal else 2

    try:
        load_lammps()
        lmp = new_lammps(cmdargs=["-log", job["log"]])
        rank = int(lmp.extract_setting("world_rank"))
        world = int(lmp.extract_setting("world_size"))
        # the library the parent compiled (or found): no rank ever compiles it
        if not lmp.has_style("bond", PLUGIN_STYLE):
            lmp.command(f'plugin load "{job["plugin"]}"')
        if not lmp.has_style("bond", PLUGIN_STYLE):
            raise LammpsError(f"plugin load {job['plugin']} did not register {PLUGIN_STYLE}")
        setup, minimise = _rank_commands(job)
        t0 = time.perf_counter()
        lmp.commands_list(setup)
        lmp.command("run 0 post no")
        setup_time = time.perf_counter() - t0
        n = int(lmp.get_natoms())
        if n != int(job["n_atoms"]):
            raise LammpsError(f"LAMMPS read {n} of {job['n_atoms']} atoms")
        start = {
            "rank": rank,
            "nlocal": int(lmp.extract_setting("nlocal")),
            "nghost": int(lmp.extract_setting("nghost")),
            "nbonds": int(lmp.extract_global("nbonds") or 0),
        }
        lmp.commands_list(minimise)
        step0 = int(lmp.get_thermo("step"))
        t0 = time.perf_counter()
        lmp.command(
            f"minimize 0.0 {float(job['fmax'])!r} {int(job['steps'])} "
            f"{int(job['max_evaluations'])}"
        )
        wall = time.perf_counter() - t0
        n_iter = int(lmp.get_thermo("step")) - step0
        lmp.commands_list(["unfix cellase_hold", "timer timeout off"])
        lmp.command("run 0 post no")  # forces on every atom (FAs too) at the final positions
        energy = float(lmp.get_thermo("pe"))
        x = _gather(lmp, "x", n)
        f = _gather(lmp, "f", n)
        stats = {
            "n_iter": n_iter,
            "wall_time": wall,
            "setup_time": setup_time,
            "energy": energy,
            "world_size": world,
        }
        if rank == 0:
            tmp = work / f".result.{os.getpid()}.npz"
            with open(tmp, "wb") as fh:
                np.savez(fh, x=x, f=f, stats=np.array(json.dumps(stats)))
            os.replace(tmp, job["output"])
        lmp.command("log none")
        start.update(peak_rss_mb=_peak_rss_mb(), seconds=time.perf_counter() - t_main)
        _write_json_atomic(work / f"rank{rank}.json", start)
    except Exception as exc:  # noqa: BLE001 - every failure is reported to the parent
        fatal = bool(getattr(exc, "fatal", False))  # LAMMPS' error->one under MPI
        code = fail(exc, fatal)
        if fatal:
            # error->one on this rank only: the others wait in a collective call
            # for ever; leaving at once makes the launcher end them
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(code)
        return code
    lmp.close()
    return 0


if __name__ == "__main__":  # pragma: no cover - runs on the MPI ranks
    sys.exit(main())
