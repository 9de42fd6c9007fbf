"""Cell–substrate coupling (cellase.couple): balance, limits, methods, load cases."""

import numpy as np
import pytest
from networks import SMALL, TINY

import cellase
from cellase.errors import ParameterError, TopologyError
from cellase.substrate import FEBlock, HalfSpace, Layer


@pytest.fixture(scope="module")
def cell():
    return cellase.build.endothelial_cell(params=SMALL, seed=2)


@pytest.fixture(scope="module")
def layer_runs(cell):
    return {eps: cellase.couple(cell, Layer(), eps) for eps in (0.0, 0.1)}


@pytest.mark.parametrize("eps", [0.0, 0.1])
def test_monolithic_balance(cell, layer_runs, eps):
    """At convergence f_S + f_C = 0 at every FA, u = G f_C, and the network is relaxed."""
    res = layer_runs[eps]
    assert res.converged and res.R_cell < 1e-6 and res.residual_network < 1e-6
    assert np.abs(res.residuals).max() < 1e-6
    sub = res.substrate
    # u is the substrate's response to the forces on it, −f_S = f_C − r (r: the FA
    # residuals, which R_cell bounds): exactly, and within G r of G f_C
    g_r = sub.fa_displacements(res.residuals)
    np.testing.assert_allclose(
        res.fa_displacements, sub.fa_displacements(res.fa_forces_cell) - g_r, atol=1e-12
    )
    assert np.abs(g_r).max() < 0.1 * res.R_cell + 1e-12  # compliance ≤ 0.1 µm/nN
    # FA nodes sit at λX + u; the history starts at the rigid state and ends at R_cell
    lam = np.sqrt(1.0 + eps)
    x = res.atoms.positions[res.fa_indices, :2]
    ref = cell.arrays["reference"][res.fa_indices, :2]
    np.testing.assert_allclose(x, lam * ref + res.fa_displacements, atol=1e-12)
    rigid = cellase.relax(cell, eps, fmax=1e-9)
    assert res.history[0] == pytest.approx(np.linalg.norm(rigid.fa_forces), rel=1e-6)
    assert res.history[-1] == pytest.approx(res.R_cell, rel=1e-3, abs=1e-9)
    # the soft substrate gives way: less force than on glass, the cell contracts
    assert res.mean_fa_force < rigid.mean_fa_force
    assert res.contractile_moment > 0
    # energy transferred: ½ Σ f·u for a linear substrate
    assert res.strain_energy == pytest.approx(
        0.5 * np.sum(res.fa_forces_cell * res.fa_displacements), rel=1e-6
    )
    counts, edges = res.fa_force_histogram(bins=5)
    assert counts.sum() == len(res.fa_indices) and edges[-1] == pytest.approx(
        res.fa_force_magnitudes.max()
    )
    # the net force on the cell vanishes: the substrate forces balance too
    assert np.abs(res.fa_forces_substrate.sum(axis=0)).max() < 1e-6


@pytest.mark.parametrize("eps", [0.0, 0.1])
def test_interior_relaxations_keep_the_monolithic_equilibrium(cell, layer_runs, eps):
    """The coupled steps with interior relaxations end where one plain coupled Newton ends.

    The plain one: cellase's Newton on network + substrate from the same rigid
    start, all nodes free, no interior relaxations (the solver before 0.3).
    """
    from ase.calculators.mixing import SumCalculator

    from cellase.calculators import NetworkCalculator
    from cellase.optimize import Newton
    from cellase.substrate import SubstrateCalculator

    res = layer_runs[eps]
    rigid = cellase.relax(cell, eps, fmax=1e-7, warn=False)
    work = rigid.atoms.copy()
    work.set_constraint()
    work.calc = SumCalculator(
        [NetworkCalculator(activated=True), SubstrateCalculator(res.substrate)]
    )
    assert Newton(work, logfile=None, norm="l2").run(fmax=1e-9, steps=1000)
    f_c = NetworkCalculator(activated=True).get_forces(work)[res.fa_indices, :2]
    np.testing.assert_allclose(res.fa_forces_cell, f_c, atol=1e-6)
    u = work.positions[res.fa_indices, :2] - res.substrate.reference_positions
    np.testing.assert_allclose(res.fa_displacements, u, atol=1e-7)
    # far fewer coupled steps than the plain Newton's (26-120 on default cells)
    assert res.iterations <= 15
    assert res.extra["interior_newton_steps"] >= 1


def test_a_given_start_and_bound_substrate_are_reused(cell, layer_runs):
    """couple(start=, bound substrate) skips the rigid relaxation and binding, same result."""
    res = layer_runs[0.1]
    again = cellase.couple(cell, res.substrate, 0.1, start=res.start)
    assert again.start is res.start and again.substrate is res.substrate
    np.testing.assert_array_equal(again.fa_forces_cell, res.fa_forces_cell)
    with pytest.raises(ParameterError, match="relaxed at ε_A = 10 %, not ε_A = 0 %"):
        cellase.couple(cell, Layer(), 0.0, start=res.start)
    other = cellase.build.endothelial_cell(params=SMALL, seed=3)
    with pytest.raises(ParameterError, match="another network"):
        cellase.couple(other, Layer(), 0.1, start=res.start)
    with pytest.raises(ParameterError, match="RelaxResult"):
        cellase.couple(cell, Layer(), 0.1, start=res)


def test_surface_field_of_the_result(layer_runs):
    res = layer_runs[0.1]
    pts = res.substrate.positions[:3]
    u = res.surface_displacement(pts)
    # at an FA the surface moves with it (patch average vs centre: same order)
    assert np.allclose(u, res.fa_displacements[:3], rtol=0.5, atol=0.05)
    full = res.surface_displacement(pts, include_prestretch=True)
    np.testing.assert_allclose(full - u, (np.sqrt(1.1) - 1) * pts, atol=1e-12)


def test_rigid_substrate_is_relax(cell):
    res = cellase.couple(cell, HalfSpace(E=1e6), 0.1)
    rigid = cellase.relax(cell, 0.1, fmax=1e-9)
    assert np.abs(res.fa_displacements).max() < 1e-3
    np.testing.assert_allclose(
        res.fa_forces_cell, rigid.fa_forces, atol=1e-3 * np.abs(rigid.fa_forces).max()
    )


def test_soft_substrate_carries_no_force(cell):
    rigid = cellase.relax(cell, 0.0)
    res = cellase.couple(cell, HalfSpace(E=1e-3), 0.0, tol=1e-5)
    assert np.abs(res.fa_forces_cell).max() < 2e-3 * np.abs(rigid.fa_forces).max()
    assert np.abs(res.fa_displacements).max() > 1.0  # the cell contracts freely


def test_lm_agrees_where_it_converges(cell):
    """Given enough iterations the per-FA LM iteration converges, to the monolithic state.

    Measured here: 17 iterations to R_cell < 1e-4 nN with the default
    search, 48 with the reference's full per-FA step.
    """
    sub = HalfSpace(E=70.0)
    mono = cellase.couple(cell, sub, 0.1)
    lm = cellase.couple(cell, sub, 0.1, method="lm", tol=1e-4, max_iter=400)
    assert lm.converged, lm.history[-5:]
    assert lm.iterations <= 30
    np.testing.assert_allclose(lm.fa_displacements, mono.fa_displacements, atol=1e-5)
    np.testing.assert_allclose(lm.fa_forces_cell, mono.fa_forces_cell, atol=1e-4)
    assert lm.history[0] == pytest.approx(mono.history[0], rel=1e-6)
    assert lm.residual_network < 1e-5


@pytest.fixture(scope="module")
def lm_runs(cell):
    """10 LM iterations on the Layer at 0 %, per search."""
    return {
        search: cellase.couple(cell, Layer(), 0.0, method="lm", search=search)
        for search in ("subspace", "two-term", "line", "none")
    }


def test_lm_reference_behaviour(cell, lm_runs):
    """10 iterations of the default LM reach < 0.5 % of R_0 (SPEC §6: the reference 5-7 %).

    Measured on this cell: 0.09 % (0 %); the reference's full per-FA step
    (search="none") 2.6 %.
    """
    lm = lm_runs["subspace"]
    assert lm.iterations == 10 and len(lm.history) == 11 and not lm.converged
    assert lm.extra["search"] == "subspace" and not lm.extra["stalled"]
    # one relaxation per iteration (plus the start and any rejected trial step)
    assert lm.extra["relaxations"] == 11 + lm.extra["rejected_steps"]
    h = np.array(lm.history)
    assert np.all(np.diff(h) < 0)  # rejected steps keep R_cell strictly decreasing
    ratio = h[-1] / h[0]
    assert ratio < 5e-3
    ref = lm_runs["none"]
    ref_ratio = ref.history[-1] / ref.history[0]
    assert 0.01 < ref_ratio < 0.1 and ratio < 0.1 * ref_ratio
    # the state is the one the history reports
    assert lm.R_cell == pytest.approx(h[-1], rel=1e-6)
    fd = cellase.couple(cell, Layer(), 0.0, method="lm", jacobian="fd", max_iter=2)
    tan = cellase.couple(cell, Layer(), 0.0, method="lm", max_iter=2)
    assert tan.history == pytest.approx(lm.history[:3], rel=1e-9)
    np.testing.assert_allclose(fd.history, tan.history, rtol=0.01)  # FD ≈ tangent
    assert fd.extra["relaxations"] == 3 + 2 * 2 * len(fd.fa_indices)
    damped = cellase.couple(cell, Layer(), 0.0, method="lm", damping=1.0, max_iter=2)
    assert damped.damping == 1.0 and damped.history[1] > tan.history[1]


def test_lm_searches(lm_runs):
    """Each search adds to the last: R_10 / R_0 subspace < two-term < line < none (full step)."""
    ratios = {k: r.history[-1] / r.history[0] for k, r in lm_runs.items()}
    # measured: 0.0009, 0.0022, 0.011, 0.026
    assert ratios["subspace"] < ratios["two-term"] < ratios["line"] < ratios["none"]
    assert ratios["two-term"] < 0.5 * ratios["line"]
    for search in ("two-term", "line"):
        h = np.array(lm_runs[search].history)
        assert np.all(np.diff(h) < 0), search
        assert lm_runs[search].extra["relaxations"] == 11 + lm_runs[search].extra["rejected_steps"]
    assert lm_runs["none"].extra["relaxations"] == 11


def test_lm_rejects_steps_that_raise_r_cell(monkeypatch):
    """A wrong tangent model: bad steps are rejected, R_cell still falls; hopeless ones stall."""
    import cellase.coupling as coupling

    cell = cellase.build.endothelial_cell(params=TINY, seed=2)
    exact = coupling._cell_condensed_stiffness
    # a cell 10× too soft in the model: steps overshoot, get rejected and halved
    monkeypatch.setattr(coupling, "_cell_condensed_stiffness", lambda *a: 0.1 * exact(*a))
    soft = cellase.couple(cell, Layer(), 0.0, method="lm")
    assert soft.extra["rejected_steps"] > 0 and not soft.extra["stalled"]  # measured 16
    assert soft.iterations == 10
    assert soft.extra["relaxations"] == 11 + soft.extra["rejected_steps"]
    h = np.array(soft.history)
    assert np.all(np.diff(h) < 0) and h[-1] < 0.05 * h[0]  # measured 0.001
    # a model of the wrong sign: no trial lowers R_cell, the start is kept
    monkeypatch.setattr(coupling, "_cell_condensed_stiffness", lambda *a: -3.0 * exact(*a))
    bad = cellase.couple(cell, Layer(), 0.0, method="lm")
    assert bad.extra["stalled"] and bad.iterations == 1
    assert bad.extra["rejected_steps"] == coupling._LM_TRIALS
    assert bad.extra["relaxations"] == 1 + coupling._LM_TRIALS
    assert bad.history == [bad.history[0]] * 2
    assert bad.R_cell == pytest.approx(bad.history[0], rel=1e-6)
    assert np.abs(bad.fa_displacements).max() == 0.0


@pytest.mark.parametrize("seed", range(5))
def test_five_seeds_both_load_cases(seed):
    cell = cellase.build.endothelial_cell(params=SMALL, seed=seed)
    out = {}
    for eps in (0.0, 0.1):
        res = cellase.couple(cell, Layer(), eps)
        assert res.converged and res.R_cell < 1e-6
        out[eps] = res
    # the stretched substrate loads the cell more (SPEC §4's 10 % case)
    assert out[0.1].mean_fa_force > out[0.0].mean_fa_force


@pytest.mark.parametrize("eps", [0.0, 0.1])
def test_nonlinear_fe_block(eps):
    """Neo-Hookean block: outer re-linearisation converges quadratically to R_cell < tol."""
    cell = cellase.build.endothelial_cell(params=TINY, seed=2)
    kw = dict(size=80.0, thickness=20.0, h=0.5, growth_distance=1.0)
    lin = cellase.couple(cell, FEBlock(**kw), eps)
    nh = cellase.couple(cell, FEBlock(material="neo-hookean", **kw), eps)
    assert lin.converged and nh.converged
    assert np.abs(nh.residuals).max() < 1e-6
    h = nh.history  # measured: 9.9, 0.13, 4.9e-5, 2.7e-9 (0 %)
    assert nh.iterations <= 5 and nh.extra["inner_newton_steps"] > 0
    assert h[2] / h[1] < 0.1 * h[1] / h[0]  # faster than linear convergence
    # the same first-order response: the two materials differ by finite strain only
    rel = np.linalg.norm(nh.fa_displacements - lin.fa_displacements) / np.linalg.norm(
        lin.fa_displacements
    )
    assert 1e-4 < rel < 0.2


def test_errors(cell):
    with pytest.raises(ParameterError, match="method"):
        cellase.couple(cell, Layer(), method="gauss-seidel")
    with pytest.raises(ParameterError, match="tol"):
        cellase.couple(cell, Layer(), tol=0.0)
    with pytest.raises(ParameterError, match="substrate must be"):
        cellase.couple(cell, "layer")
    with pytest.raises(ParameterError, match="jacobian"):
        cellase.couple(cell, Layer(), method="lm", jacobian="broyden")
    with pytest.raises(ParameterError, match="search = 'newton'; expected one of 'subspace'"):
        cellase.couple(cell, Layer(), method="lm", search="newton")
    with pytest.raises(ParameterError, match="search"):
        cellase.couple(cell, Layer(), method="lm", search=True)
    with pytest.raises(ParameterError, match="area_strain"):
        cellase.couple(cell, Layer(), area_strain=-2.0)
    bound = Layer().bind([[0.0, 0.0]])
    with pytest.raises(ParameterError, match="bound substrate"):
        cellase.couple(cell, bound)
    no_fa = cell.copy()
    no_fa.arrays["fa"][:] = False
    with pytest.raises(TopologyError, match="no FA"):
        cellase.couple(no_fa, Layer())
