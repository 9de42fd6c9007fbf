"""Benchmark: what the integrity checks (cellase.io.integrity) cost on a large network file.

Builds the 203-cell reference monolayer (``cellase.build.monolayer(seed=0)``:
~302k nodes, ~499k bonds), then writes and reads it with ``cellase.io``
five times each, with the checksums (the shipped behaviour) and without them
(sealing and verification replaced by no-ops, the file read as format 1), in
one process, side by side. Prints the medians as a Markdown table. About
1 min on 2 cores (most of it building the monolayer).
"""

from __future__ import annotations

import os

os.environ["OPENBLAS_NUM_THREADS"] = "1"

import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import h5py  # noqa: E402
import numpy as np  # noqa: E402

from cellase import io  # noqa: E402
from cellase.build import monolayer  # noqa: E402
from cellase.io import hdf5  # noqa: E402
from cellase.topology import get_topology  # noqa: E402


def median_seconds(fn, n: int = 5) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    layer = monolayer(n_cells=203, seed=0)
    path = os.path.join(tempfile.mkdtemp(), "layer.h5")
    write_on = median_seconds(lambda: io.write(path, layer))
    read_on = median_seconds(lambda: io.read(path))
    size = os.path.getsize(path)
    seal, verify = hdf5.seal, hdf5.verify
    try:
        hdf5.seal = lambda group, only=None: None
        hdf5.verify = lambda group, where=None, only=None: None
        write_off = median_seconds(lambda: io.write(path, layer))
        with h5py.File(path, "a") as f:
            f.attrs["cellase_format"] = np.int64(1)  # a file without checksums
        read_off = median_seconds(lambda: io.read(path))
    finally:
        hdf5.seal, hdf5.verify = seal, verify
    print(
        f"203-cell monolayer: {len(layer)} nodes, {len(get_topology(layer))} bonds, "
        f"file {size / 1e6:.1f} MB (median of 5, page-cached)\n"
    )
    print("| | without checksums | with checksums | cost |")
    print("|---|---|---|---|")
    for name, off, on in (("write", write_off, write_on), ("read", read_off, read_on)):
        print(f"| {name} | {off:.2f} s | {on:.2f} s | +{on - off:.2f} s |")


if __name__ == "__main__":
    main()
