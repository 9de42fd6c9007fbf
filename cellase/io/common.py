"""File plumbing shared by the formats of :mod:`cellase.io`.

:func:`atomic_path` is how every writer of the package puts a file in place
(the HDF5 network file, the LAMMPS data file); :func:`package_version` is the
version string the writers record (HDF5 attribute ``cellase_version``, DCD
title).

Examples
--------
>>> import os, tempfile
>>> p = os.path.join(tempfile.mkdtemp(), "note.txt")
>>> with atomic_path(p, overwrite=True) as tmp:
...     _ = tmp.write_text("done")
>>> open(p).read(), os.listdir(os.path.dirname(p))
('done', ['note.txt'])
"""

from __future__ import annotations

import errno
import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

__all__ = ["PathLike", "atomic_path", "package_version"]

#: A file name as the readers and writers of :mod:`cellase.io` accept it.
PathLike = str | os.PathLike


def package_version() -> str:
    """Version of the installed cellase package, or ``"unknown"``.

    Returns
    -------
    str
        ``importlib.metadata.version("cellase")``; ``"unknown"`` if the package
        metadata is not installed.

    Examples
    --------
    >>> isinstance(package_version(), str)
    True
    """
    try:
        from importlib.metadata import PackageNotFoundError, version

        return version("cellase")
    except PackageNotFoundError:
        return "unknown"


@contextmanager
def atomic_path(path: PathLike, overwrite: bool) -> Iterator[Path]:
    """Yield a fresh temp path beside *path*; move it onto *path* if the block succeeds.

    Parameters
    ----------
    path : str or os.PathLike
        The target file; its directory must exist.
    overwrite : bool
        If False, an existing *path* raises :class:`FileExistsError`.

    Yields
    ------
    pathlib.Path
        An empty temporary file ``.<name>.<random>.tmp`` in the target's
        directory (mode ``0o666 & ~umask``). Write it completely inside the
        ``with`` block: on success it is flushed to disk (:func:`os.fsync`) and
        moved onto *path* with :func:`os.replace`; on any exception (including
        :class:`KeyboardInterrupt`) it is removed and *path* is left as it was.

    Raises
    ------
    FileExistsError, FileNotFoundError, IsADirectoryError
        *path* exists (with ``overwrite=False``), its directory is missing, or
        it is a directory.

    Examples
    --------
    See the module docstring.
    """
    target = Path(os.fspath(path))
    if target.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a directory, not a file name", str(target))
    if not overwrite and target.exists():
        raise FileExistsError(
            errno.EEXIST, "file exists; pass overwrite=True to replace it", str(target)
        )
    parent = target.parent
    if not parent.is_dir():
        raise FileNotFoundError(
            errno.ENOENT, "cannot write there: the directory does not exist", str(parent)
        )
    for _ in range(100):
        tmp = parent / f".{target.name}.{secrets.token_hex(6)}.tmp"
        try:  # mode 0o666 & ~umask, like an ordinary new file
            fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
        except FileExistsError:  # pragma: no cover - 48 random bits collided
            continue
        os.close(fd)
        break
    else:  # pragma: no cover
        raise FileExistsError(errno.EEXIST, "could not create a temporary file", str(parent))
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        with suppress(OSError):
            os.unlink(tmp)
        raise
