"""The reference protocol (SPEC §6-7): the published procedure beside the exact one."""

import numpy as np
import pytest
from networks import SMALL

import cellase
from cellase.errors import ParameterError
from cellase.experiment.case import (
    BUNWARPJ_REGISTRATION,
    REFERENCE_LM_ITERATIONS,
    check_protocol,
    reference_options,
)
from cellase.tfm import TFMOptions
from cellase.tfm.markers import snap_to_mesh


def test_snap_to_mesh_moves_each_marker_to_its_nearest_node():
    rng = np.random.default_rng(4)
    pts = rng.uniform(-20, 20, (2000, 2))
    nodes = snap_to_mesh(pts, 1.0)
    # on the lattice, distinct, and every marker is within half a diagonal of a node
    np.testing.assert_array_equal(nodes, np.rint(nodes))
    assert len(np.unique(nodes, axis=0)) == len(nodes)
    d = np.min(np.linalg.norm(pts[:, None, :] - nodes[None, :, :], axis=2), axis=1)
    assert d.max() <= np.sqrt(0.5) + 1e-12
    # 2000 markers over 1600 nodes: a Poisson share 1 - exp(-1.25) of the nodes is taken
    assert len(nodes) == pytest.approx(1600 * (1 - np.exp(-1.25)), rel=0.05)
    with pytest.raises(ParameterError, match="spacing_um"):
        snap_to_mesh(pts, 0.0)


def test_protocol_settings_are_checked():
    assert check_protocol("exact") == ("exact", "monolithic")
    assert check_protocol("exact", "lm") == ("exact", "lm")
    assert check_protocol("reference", "lm") == ("reference", "lm")
    with pytest.raises(ParameterError, match="expected one of \\['exact', 'reference'\\]"):
        check_protocol("published")
    with pytest.raises(ParameterError, match="markers = 'beads'"):
        TFMOptions(markers="beads")
    o = reference_options(TFMOptions())
    assert o.markers == "mesh-nodes" and o.registration == BUNWARPJ_REGISTRATION


@pytest.fixture(scope="module")
def both_protocols():
    kw = dict(
        cells=1,
        area_strains=[0.1],
        overrides=SMALL,
        marker_sets=1,
        traction=False,
        out=None,
        figures=False,
        workers=1,
        progress=False,
        verbose=False,
    )
    return cellase.tfm.run(**kw), cellase.tfm.run(protocol="reference", **kw)


def test_reference_protocol_reports_the_exact_direct_value(both_protocols):
    exact, ref = both_protocols
    e, r = exact.rows[0], ref.rows[0]
    assert ref.settings["protocol"] == "reference" and ref.settings["method"] == "lm"
    # the comparison column is the exact protocol's direct Δε_A of the same case, bit for bit
    assert r.delta_eps_A_exact == e.delta_eps_A_direct
    assert np.isnan(e.delta_eps_A_exact)
    # the reference state is the 10-iteration LM one: not converged, but close (SPEC §6)
    assert not r.converged and e.converged
    assert e.R_cell < 1e-6 < r.R_cell
    # ... and its measurement differs from the exact one, by a bounded amount
    assert r.delta_eps_A != e.delta_eps_A
    assert abs(r.delta_eps_A_direct / e.delta_eps_A_direct - 1) < 0.35
    text = str(ref)
    assert "Δε_A exact" in text and "NOT CONVERGED" not in text
    assert "Δε_A exact" not in str(exact)


def test_reference_protocol_uses_ten_lm_iterations():
    assert REFERENCE_LM_ITERATIONS == 10
    with pytest.raises(ParameterError, match="couples with method = 'lm'"):
        cellase.tfm.run(protocol="reference", method="monolithic", out=None)
