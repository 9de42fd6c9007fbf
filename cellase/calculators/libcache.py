"""Verified shared libraries in a cache directory: atomic installs, digests, self-healing.

Public API: :func:`obtain`, :func:`verify`, :func:`library_problem`,
:func:`digest_path`, :data:`USABLE`.

A library compiled at run time (the LAMMPS bond-style plugin of
:mod:`cellase.calculators.lammps_runtime`) is cached per user. Handing the
dynamic loader a damaged file is not an error but a crash: ``dlopen`` of a
truncated ELF file maps pages past its end and the process dies of SIGBUS
(exit 135, no message). So a cached library is used only after two checks:

* its headers say it is a complete shared library (ELF: header, program and
  section header tables and every segment inside the file; Mach-O: the magic
  number), and
* its SHA-256 equals the digest stored beside it (``<name>.sha256``, the
  ``sha256sum`` format), written when it was built.

Builds go to a temporary file in the cache directory that is renamed onto the
final name (``os.replace``, atomic), then the digest is written the same way:
another process sees the old file or the new one, never a partial one, and a
library that does not match its digest (say, a crash between the two renames)
is rebuilt. If the cache directory cannot be written, the library is built in
a private ``tempfile.mkdtemp`` directory removed at exit, with one
``RuntimeWarning``.

Examples
--------
>>> from pathlib import Path
>>> from cellase.calculators.libcache import verify
>>> verify(Path("/nonexistent/libx.so"))
('missing', None)
"""

from __future__ import annotations

import atexit
import hashlib
import os
import re
import shutil
import struct
import tempfile
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["DIGEST_SUFFIX", "USABLE", "digest_path", "library_problem", "obtain", "verify"]

#: Suffix of the file beside each cached library that holds its SHA-256 digest.
DIGEST_SUFFIX = ".sha256"
#: States of :func:`obtain` that come with a usable, verified library.
USABLE = ("cached", "built", "rebuilt", "temporary")

_private_dir: list[Path] = []  # this process' temporary build directory
_warned: set[str] = set()  # cache directories already warned about


def digest_path(library: Path) -> Path:
    """The digest file of *library*: ``<name>.sha256`` beside it."""
    return library.with_name(library.name + DIGEST_SUFFIX)


def _sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _elf_problem(fh, size: int) -> str | None:
    head = fh.read(64)
    if len(head) < 52 or head[4] not in (1, 2) or head[5] not in (1, 2):
        return "its ELF header is incomplete or invalid"
    wide, end = head[4] == 2, "<" if head[5] == 1 else ">"
    if wide and len(head) < 64:
        return "its ELF header is incomplete"
    (e_type,) = struct.unpack_from(end + "H", head, 16)
    if e_type != 3:  # ET_DYN
        return f"it is an ELF file of type {e_type}, not a shared object (type 3)"
    if wide:  # Elf64_Ehdr / Elf64_Phdr: p_offset at 8, p_filesz at 32
        phoff, shoff = struct.unpack_from(end + "QQ", head, 32)
        phentsize, phnum, shentsize, shnum = struct.unpack_from(end + "HHHH", head, 54)
        word, at = end + "Q", (8, 32)
    else:  # Elf32: p_offset at 4, p_filesz at 16
        phoff, shoff = struct.unpack_from(end + "II", head, 28)
        phentsize, phnum, shentsize, shnum = struct.unpack_from(end + "HHHH", head, 42)
        word, at = end + "I", (4, 16)
    for what, start, length in (
        ("program header table", phoff, phentsize * phnum),
        ("section header table", shoff, shentsize * shnum),
    ):
        if start and start + length > size:
            return f"it is truncated: its {what} ends at byte {start + length} of {size}"
    if phnum == 0 or phentsize < at[1] + struct.calcsize(word):
        return "it has no program headers"
    fh.seek(phoff)
    table = fh.read(phentsize * phnum)
    for k in range(phnum):
        (offset,) = struct.unpack_from(word, table, k * phentsize + at[0])
        (filesz,) = struct.unpack_from(word, table, k * phentsize + at[1])
        if offset + filesz > size:
            return f"it is truncated: a segment ends at byte {offset + filesz} of {size}"
    return None


_MACHO = {b"\xfe\xed\xfa\xce", b"\xfe\xed\xfa\xcf", b"\xce\xfa\xed\xfe", b"\xcf\xfa\xed\xfe"}


def library_problem(path: str | os.PathLike) -> str | None:
    """Why *path* is not a complete shared library, read from its headers.

    Parameters
    ----------
    path : str or path-like
        The file.

    Returns
    -------
    str or None
        ``None`` if it is one (ELF: the header, the program and section header
        tables and every segment lie inside the file; Mach-O: only the magic
        number is checked), else the reason (``"it is truncated: ..."``).

    Examples
    --------
    >>> from cellase.calculators.libcache import library_problem
    >>> library_problem(__file__)
    'it is not a shared library (no ELF or Mach-O header)'
    """
    try:
        with open(path, "rb") as fh:
            size = os.fstat(fh.fileno()).st_size
            magic = fh.read(4)
            fh.seek(0)
            if size == 0:
                return "it is empty"
            if magic == b"\x7fELF":
                return _elf_problem(fh, size)
            if magic in _MACHO or magic == b"\xca\xfe\xba\xbe":
                return None
            return "it is not a shared library (no ELF or Mach-O header)"
    except OSError as exc:
        return f"it cannot be read ({exc})"


def verify(path: Path) -> tuple[str | None, str | None]:
    """Check a cached library against its headers and its stored digest.

    Parameters
    ----------
    path : pathlib.Path
        The library; its digest is :func:`digest_path` ``(path)``.

    Returns
    -------
    tuple
        ``(None, sha256)`` if *path* is a complete shared library whose SHA-256
        is the stored one; else ``(problem, None)`` (``"missing"`` if there is
        no file). Never raises.
    """
    try:
        if not path.is_file():
            return ("missing" if not os.path.lexists(path) else "it is not a regular file"), None
        text = digest_path(path).read_text(encoding="ascii", errors="replace")
    except FileNotFoundError:
        return f"its digest file {digest_path(path).name} is missing", None
    except OSError as exc:
        return f"its digest file cannot be read ({exc})", None
    problem = library_problem(path)
    if problem is not None:
        return problem, None
    expected = (text.split() or [""])[0].lower()
    if not re.fullmatch(r"[0-9a-f]{64}", expected):
        return f"its digest file {digest_path(path).name} holds no SHA-256 digest", None
    try:
        actual = _sha256(path)
    except OSError as exc:
        return f"it cannot be read ({exc})", None
    if actual != expected:
        return f"its SHA-256 {actual[:16]}... is not the stored {expected[:16]}...", None
    return None, actual


def _write_atomically(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}-", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        _discard(tmp)


def _discard(path: str) -> None:
    try:
        if os.path.lexists(path):
            os.unlink(path)
    except OSError:
        pass


def _unwritable(directory: Path, exc: OSError | None = None) -> str | None:
    """Why *directory* cannot be written: a file in its way, or *exc*."""
    for p in (directory, *directory.parents):
        if os.path.lexists(p):
            if not p.is_dir():
                return f"{p} is a file, not a directory"
            if exc is None and not os.access(p, os.W_OK | os.X_OK):
                return f"{p} is not writable"
            break
    return None if exc is None else str(exc)


def _private_build_dir() -> Path:
    if not _private_dir or not _private_dir[0].is_dir():
        d = Path(tempfile.mkdtemp(prefix="cellase-lib-"))
        atexit.register(shutil.rmtree, d, True)
        _private_dir[:] = [d]
    return _private_dir[0]


def _install(target: Path, build: Callable[[str], str | None]) -> dict[str, Any]:
    """Build *target* via a temporary file beside it; rename it and its digest into place."""
    out: dict[str, Any] = {"path": None, "sha256": None, "seconds": None, "reason": None}
    out["unwritable"] = None
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.stem}-", suffix=".tmp")
        os.close(fd)
    except OSError as exc:
        out["unwritable"] = _unwritable(target.parent, exc)
        return out
    try:
        t0 = time.perf_counter()
        try:
            out["reason"] = build(tmp)
        finally:
            out["seconds"] = time.perf_counter() - t0
        if out["reason"] is None and (problem := library_problem(tmp)) is not None:
            out["reason"] = f"the build's output is not a complete shared library: {problem}"
        if out["reason"] is not None:
            return out
        digest = _sha256(tmp)
        try:
            os.chmod(tmp, 0o755)
            os.replace(tmp, target)
            _write_atomically(digest_path(target), f"{digest}  {target.name}\n".encode())
        except OSError as exc:
            out["unwritable"] = _unwritable(target.parent, exc)
            return out
        out.update(path=target, sha256=digest)
        return out
    except OSError as exc:
        out["reason"] = f"the build failed: {exc}"
        return out
    finally:
        _discard(tmp)


def obtain(
    target: Path, build: Callable[[str], str | None], *, allow_build: bool = True, what: str
) -> dict[str, Any]:
    """A verified copy of the library *target*: the cached one, or a fresh build.

    Parameters
    ----------
    target : pathlib.Path
        Where the library is cached (its name is its cache key).
    build : callable
        ``build(output_path)`` writes the library to *output_path* and returns
        ``None``, or the reason it failed (a string). It should not raise.
    allow_build : bool
        Build when there is no valid cached library; ``False`` only looks.
    what : str
        What the library is, for the warning (``"the bilinear/cellase plugin"``).

    Returns
    -------
    dict
        ``state``: ``"cached"`` (verified), ``"built"``, ``"rebuilt"`` (the
        cached file failed verification, see ``rejected``), ``"temporary"``
        (built in a private temporary directory removed at exit, because the
        cache cannot be written: ``cache_problem``), ``"not-built"`` /
        ``"invalid"`` (nothing valid cached and ``allow_build=False``) or
        ``"failed"`` (``reason``). Also ``path`` (the usable library or
        ``None``), ``verified``, ``library_sha256``, ``build_seconds``.
        Never raises for a damaged or unwritable cache; warns once per cache
        directory (``RuntimeWarning``) when it falls back to a temporary one.
    """
    st: dict[str, Any] = {"state": "failed", "path": None, "verified": False, "reason": None}
    st.update(rejected=None, cache_problem=None, build_seconds=None, library_sha256=None)
    problem, digest = verify(target)
    if problem is None:
        st.update(state="cached", path=target, verified=True, library_sha256=digest)
        return st
    present = os.path.lexists(target)
    if present:
        st["rejected"] = f"the cached library {target} failed verification: {problem}"
    if not allow_build:
        if present:
            st.update(state="invalid", reason=f"{st['rejected']}; it is rebuilt on first use")
        else:
            st.update(state="not-built", reason="not compiled yet (it is built on first use)")
        if guess := _unwritable(target.parent):
            st["cache_problem"] = guess
            st["reason"] += f"; the cache cannot be written ({guess}): a temporary dir is used"
        return st
    res = _install(target, build)
    if res["unwritable"] is not None:
        st["cache_problem"] = res["unwritable"]
        try:
            private = _private_build_dir()
        except OSError as exc:
            st["reason"] = (
                f"the cache {target.parent} cannot be written ({st['cache_problem']}) and "
                f"no temporary directory can be made either ({exc})"
            )
            return st
        res = _install(private / target.name, build)
        if res["unwritable"] is not None:
            res["reason"] = (
                f"neither the cache {target.parent} ({st['cache_problem']}) nor the "
                f"temporary directory {private} ({res['unwritable']}) can be written"
            )
        elif res["path"] is not None and str(target.parent) not in _warned:
            _warned.add(str(target.parent))
            warnings.warn(
                f"the cache {target.parent} cannot be written ({st['cache_problem']}); built "
                f"{what} in the temporary directory {private} instead (removed at exit, so "
                "every process compiles it again). Fix the cache, or set CELLASE_CACHE to a "
                "writable directory.",
                RuntimeWarning,
                stacklevel=4,
            )
    st["build_seconds"] = res["seconds"]
    if res["path"] is None:
        st["reason"] = res["reason"]
        return st
    state = "temporary" if st["cache_problem"] else "rebuilt" if present else "built"
    st.update(state=state, path=res["path"], verified=True, library_sha256=res["sha256"])
    return st
