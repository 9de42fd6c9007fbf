"""Integrity of what cellase writes to HDF5: a SHA-256 tree over datasets and attributes.

Every dataset cellase writes carries the digest of its dtype, shape, data and
attributes (``cellase_sha256``); every group the digest of its attributes and
of its children's names and digests, so a group's digest covers its whole
subtree (a Merkle tree). :func:`seal` writes the digests of a finished
group; :func:`verify` recomputes them on read and raises
:class:`~cellase.errors.FileFormatError` naming the file and the first
dataset or group whose bytes changed. Damage that HDF5 itself notices — a
truncated file, a damaged header, a chunk that no longer decompresses — is
reported the same way (:func:`read_errors`), so no raw ``OSError`` or
``KeyError`` of h5py reaches a user.

Files are written in the HDF5 1.8 format (:data:`LIBVER`), whose superblock
and object headers carry HDF5's own checksums and which a process killed
while writing leaves readable.

Examples
--------
>>> import tempfile, pathlib, h5py, numpy as np
>>> p = pathlib.Path(tempfile.mkdtemp()) / "x.h5"
>>> with h5py.File(p, "w", libver=LIBVER) as f:
...     f["a"] = np.arange(4.0)
...     f.attrs["note"] = "kept"
...     seal(f)
>>> with h5py.File(p, "r") as f:
...     verify(f)                                   # silent: intact
>>> with h5py.File(p, "a") as f:
...     f["a"][1] = 7.0                             # change one value behind cellase's back
>>> with h5py.File(p, "r") as f:
...     verify(f)                                   # doctest: +ELLIPSIS
Traceback (most recent call last):
...
cellase.errors.FileFormatError: ...x.h5: dataset /a is damaged (checksum mismatch)...
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

import h5py
import numpy as np

from ..errors import FileFormatError

__all__ = ["DIGEST", "LIBVER", "READ_ERRORS", "digest_of", "read_errors", "seal", "verify"]

#: Attribute holding an object's SHA-256 (hex).
DIGEST = "cellase_sha256"
#: HDF5 file-format bounds for every file cellase writes: the 1.8 format has checksums on
#: its superblock and object headers; the 1.10+ format ("latest") would add a consistency flag
#: that leaves every file killed while open for writing unreadable (measured: 15 of 15 kills).
LIBVER = ("v108", "v108")
#: Attributes outside the digest: the digest itself, and the completion mark set after it.
UNSEALED = (DIGEST, "complete")
#: What h5py raises on a damaged file (wrapped by :func:`read_errors`).
READ_ERRORS = (OSError, KeyError, ValueError, RuntimeError, TypeError, IndexError)


def _value_bytes(value) -> bytes:
    if isinstance(value, bytes):
        return b"b:" + value
    if isinstance(value, str):
        return b"s:" + value.encode("utf-8", "surrogatepass")
    arr = np.asarray(value)
    if arr.dtype.kind == "O":
        return b"o:" + b"\x00".join(_value_bytes(v) for v in arr.ravel().tolist())
    head = f"{arr.dtype.str}{arr.shape}:".encode()
    return head + np.ascontiguousarray(arr).tobytes()


def _attrs_hash(h, obj) -> None:
    for key in sorted(obj.attrs):
        if key in UNSEALED:
            continue
        h.update(key.encode() + b"=" + _value_bytes(obj.attrs[key]) + b";")


def _dataset_digest(ds: h5py.Dataset) -> str:
    h = hashlib.sha256(f"dataset {ds.dtype.str} {ds.shape}|".encode())
    if h5py.check_string_dtype(ds.dtype) is not None:
        data = ds.asstr()[()]
        h.update(_value_bytes(np.asarray(data, dtype=object)))
    else:
        h.update(_value_bytes(ds[()]))
    _attrs_hash(h, ds)
    return h.hexdigest()


def _group_digest(group: h5py.Group, only=None) -> str:
    h = hashlib.sha256(b"group|")
    _attrs_hash(h, group)
    for name in sorted(group if only is None else only):
        child = group[name]
        h.update(name.encode() + b":" + str(child.attrs.get(DIGEST, "")).encode() + b";")
    return h.hexdigest()


def digest_of(obj: h5py.Group | h5py.Dataset) -> str:
    """The digest an object should carry, from its present content (children as sealed)."""
    return _dataset_digest(obj) if isinstance(obj, h5py.Dataset) else _group_digest(obj)


def seal(group: h5py.Group, only: Sequence[str] | None = None) -> None:
    """Write the digests of a finished group and of everything below it not sealed yet.

    ``only``: the members the group's digest covers (default all); a group
    that gains members later (a cell and its load cases) seals its attributes
    and the members it has when finished, and each later member seals itself.
    """
    for name in group if only is None else only:
        child = group[name]
        if DIGEST in child.attrs:
            continue  # sealed when it was finished (a network written by write_group)
        if isinstance(child, h5py.Group):
            seal(child)
        else:
            child.attrs[DIGEST] = _dataset_digest(child)
    group.attrs[DIGEST] = _group_digest(group, only)


def verify(group: h5py.Group, where: str | None = None, only: Sequence[str] | None = None) -> None:
    """Check the digests of a group's subtree; raise FileFormatError at the first mismatch.

    Parameters
    ----------
    group : h5py.Group
        A group written and sealed by cellase.
    where : str, optional
        How to name the file in messages (default its filename).
    only : sequence of str, optional
        The members the group was sealed with (:func:`seal`).
    """
    file = where or group.file.filename
    with read_errors(file, group.name):
        for name in group if only is None else only:
            child = group[name]
            if DIGEST not in child.attrs:
                kind = "dataset" if isinstance(child, h5py.Dataset) else "group"
                raise FileFormatError(
                    f"{file}: {kind} {child.name} has no checksum: the file is damaged "
                    "(or was changed outside cellase)"
                )
            if isinstance(child, h5py.Group):
                verify(child, where)
            elif _dataset_digest(child) != child.attrs[DIGEST]:
                raise FileFormatError(
                    f"{file}: dataset {child.name} is damaged (checksum mismatch); "
                    "the file cannot be trusted"
                )
        if group.attrs.get(DIGEST) != _group_digest(group, only):
            raise FileFormatError(
                f"{file}: group {group.name} is damaged (checksum mismatch of its attributes "
                "or members); the file cannot be trusted"
            )


@contextmanager
def read_errors(file, obj: str = "/") -> Iterator[None]:
    """Turn what h5py raises on a damaged file into FileFormatError naming the file and object."""
    try:
        yield
    except FileFormatError:
        raise
    except READ_ERRORS as exc:
        raise FileFormatError(
            f"{file}: {obj} cannot be read: the file is damaged ({exc})"
        ) from None
