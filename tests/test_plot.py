"""Tests of cellase.plot (Agg backend, no display)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from ase import Atoms  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402

from cellase.errors import ParameterError  # noqa: E402
from cellase.materials import FIBRE_CLASSES  # noqa: E402
from cellase.plot import CLASS_COLOURS, plot_network, save_figure  # noqa: E402
from cellase.topology import get_bonds, set_bonds  # noqa: E402

# bonds per class of the synthetic network; nuclear_actin and junction absent
COUNTS = {
    "cortex": 30,
    "ventral_sf": 5,
    "perinuclear_sf": 3,
    "membrane": 12,
    "nuclear_membrane": 8,
}


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def make_network(seed: int = 0, n: int = 40) -> Atoms:
    rng = np.random.default_rng(seed)
    pos = np.zeros((n, 3))
    pos[:, :2] = rng.uniform(-20.0, 20.0, (n, 2))
    atoms = Atoms(positions=pos)
    classes = np.concatenate([[name] * k for name, k in COUNTS.items()])
    m = len(classes)
    i = rng.integers(0, n, m)
    j = (i + rng.integers(1, n, m)) % n
    set_bonds(atoms, i, j, fibre_class=classes)
    atoms.arrays["fa"][:] = False
    atoms.arrays["fa"][[1, 4, 9, 16]] = True
    atoms.arrays["reference"][:, :2] = pos[:, :2] * 1.1  # a larger reference shape
    return atoms


def bond_collections(ax) -> dict[str, object]:
    return {c.get_label(): c for c in ax.collections if c.get_gid() == "cellase:bonds"}


def test_segments_per_class_colours_and_positions():
    atoms = make_network()
    ax = plot_network(atoms)
    lcs = bond_collections(ax)
    assert {k: len(lc.get_segments()) for k, lc in lcs.items()} == COUNTS
    b = get_bonds(atoms)
    for name, lc in lcs.items():
        assert np.allclose(lc.get_colors()[0], to_rgba(CLASS_COLOURS[name]))
        mask = b.of_class(name)
        want = np.stack([atoms.positions[b.i[mask], :2], atoms.positions[b.j[mask], :2]], axis=1)
        assert np.array_equal(np.array(lc.get_segments()), want)
    fa = [c for c in ax.collections if c.get_gid() == "cellase:fa"]
    assert len(fa) == 1
    assert np.array_equal(fa[0].get_offsets(), atoms.positions[[1, 4, 9, 16], :2])
    legend = [t.get_text() for t in ax.get_legend().get_texts()]
    assert legend == [
        "cortex",
        "ventral sf",
        "perinuclear sf",
        "membrane",
        "nuclear membrane",
        "focal adhesion",
    ]
    assert ax.get_xlabel() == "x [µm]" and ax.get_ylabel() == "y [µm]"
    assert ax.get_aspect() == 1.0
    x0, x1 = ax.get_xlim()
    assert x0 <= atoms.positions[:, 0].min() and x1 >= atoms.positions[:, 0].max()


def test_every_class_has_a_distinct_colour():
    assert set(CLASS_COLOURS) == set(FIBRE_CLASSES)
    assert len({to_rgba(c) for c in CLASS_COLOURS.values()}) == len(FIBRE_CLASSES)


@pytest.mark.parametrize("kind", ["true", "array", "atoms"])
def test_reference_outline(kind):
    atoms = make_network(1)
    ref_pos = atoms.arrays["reference"]
    if kind == "true":
        reference = True
    elif kind == "array":
        reference = ref_pos.copy()
    else:
        reference = atoms.copy()
        reference.positions = ref_pos
    ax = plot_network(atoms, reference=reference, title="relaxed over reference")
    (ref,) = [c for c in ax.collections if c.get_gid() == "cellase:reference"]
    b = get_bonds(atoms)
    mask = b.of_class("membrane") | b.of_class("nuclear_membrane")
    assert len(ref.get_segments()) == COUNTS["membrane"] + COUNTS["nuclear_membrane"]
    want = np.stack([ref_pos[b.i[mask], :2], ref_pos[b.j[mask], :2]], axis=1)
    assert np.allclose(np.array(ref.get_segments()), want)
    assert ref.get_linestyle()[0][1] is not None  # dashed
    assert ref.get_zorder() < min(c.get_zorder() for c in bond_collections(ax).values())
    assert ax.get_title() == "relaxed over reference"
    assert [t.get_text() for t in ax.get_legend().get_texts()][-1] == "reference"


def test_options_and_given_axes():
    atoms = make_network(2)
    fig, ax = plt.subplots()
    out = plot_network(atoms, ax=ax, show_fa=False, legend=False, linewidth=2.0)
    assert out is ax
    assert ax.get_legend() is None
    assert not [c for c in ax.collections if c.get_gid() == "cellase:fa"]
    assert all(lc.get_linewidths()[0] == 2.0 for lc in bond_collections(ax).values())
    ax2 = plot_network(atoms, linewidth={"cortex": 0.25})
    lcs = bond_collections(ax2)
    assert lcs["cortex"].get_linewidths()[0] == 0.25
    assert lcs["ventral_sf"].get_linewidths()[0] == 1.2


def test_bad_inputs():
    atoms = make_network(3)
    with pytest.raises(ParameterError, match="reference positions have shape"):
        plot_network(atoms, reference=np.zeros((3, 3)))
    with pytest.raises(ParameterError, match="unknown fibre class"):
        plot_network(atoms, linewidth={"actin": 1.0})
    with pytest.raises(ParameterError, match="linewidth"):
        plot_network(atoms, linewidth=0.0)
    with pytest.raises(TypeError, match="Figure or Axes"):
        save_figure("not a figure", "x.png")


def test_save_png(tmp_path):
    atoms = make_network(4)
    ax = plot_network(atoms, reference=True)
    path = save_figure(ax, tmp_path / "figs" / "deep" / "network.png", dpi=80)
    assert path == tmp_path / "figs" / "deep" / "network.png"
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
    img = plt.imread(path)
    assert img.ndim == 3 and img.shape[0] > 50 and img.shape[1] > 50
    assert img[..., :3].std() > 0  # not blank
    pdf = save_figure(ax.figure, tmp_path / "network.pdf")
    assert pdf.read_bytes()[:5] == b"%PDF-"


def test_large_network_single_collection_per_class():
    rng = np.random.default_rng(5)
    n, m = 3000, 5000
    atoms = Atoms(positions=np.c_[rng.uniform(0, 100, (n, 2)), np.zeros(n)])
    i = rng.integers(0, n, m)
    j = (i + rng.integers(1, n, m)) % n
    cls = rng.integers(0, len(FIBRE_CLASSES), m)
    set_bonds(atoms, i, j, fibre_class=cls)
    ax = plot_network(atoms)
    lcs = bond_collections(ax)
    assert len(lcs) == len(FIBRE_CLASSES)
    assert {k: len(v.get_segments()) for k, v in lcs.items()} == {
        name: int(np.sum(cls == c)) for c, name in enumerate(FIBRE_CLASSES)
    }
