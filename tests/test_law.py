"""The bilinear law: finite-difference checks of energy → force → stiffness."""

import numpy as np
import pytest

from cellase import law
from cellase.errors import ParameterError

CONVENTIONS = law.CONVENTIONS


def _bond_energy(d, r_a, k_t, k_c, conv):
    return law.energy(d[None], np.array([r_a]), np.array([k_t]), np.array([k_c]), conv)[0]


@pytest.mark.parametrize("conv", CONVENTIONS)
@pytest.mark.parametrize("stretch", [1.3, 1.02, 0.97, 0.6])  # tension and compression
def test_force_is_minus_energy_gradient(conv, stretch):
    rng = np.random.default_rng(1)
    direction = rng.normal(size=2)
    direction /= np.linalg.norm(direction)
    r_a, k_t, k_c = 1.7, 29.1, 2.91
    d = stretch * r_a * direction
    f = law.forces(d[None], [r_a], [k_t], [k_c], conv)[0]
    h = 1e-6
    grad = np.array(
        [
            (
                _bond_energy(d + h * e, r_a, k_t, k_c, conv)
                - _bond_energy(d - h * e, r_a, k_t, k_c, conv)
            )
            / (2 * h)
            for e in np.eye(2)
        ]
    )
    np.testing.assert_allclose(f, -grad, rtol=1e-7, atol=1e-10)


@pytest.mark.parametrize("conv", CONVENTIONS)
@pytest.mark.parametrize("stretch", [1.3, 1.02, 0.97, 0.6])
def test_stiffness_is_force_jacobian(conv, stretch):
    rng = np.random.default_rng(2)
    direction = rng.normal(size=2)
    direction /= np.linalg.norm(direction)
    r_a, k_t, k_c = 0.8, 20.2, 2.02
    d = stretch * r_a * direction
    k = law.bond_stiffness(d[None], [r_a], [k_t], [k_c], conv)[0]
    h = 1e-6
    jac = np.column_stack(
        [
            -(
                law.forces((d + h * e)[None], [r_a], [k_t], [k_c], conv)[0]
                - law.forces((d - h * e)[None], [r_a], [k_t], [k_c], conv)[0]
            )
            / (2 * h)
            for e in np.eye(2)
        ]
    )
    np.testing.assert_allclose(k, jac, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(k, k.T)


@pytest.mark.parametrize("conv", CONVENTIONS)
def test_kink_is_c1(conv):
    """At r = r_a energy and force are continuous (force 0), stiffness jumps K_t/K_c."""
    r_a, k_t, k_c = 2.0, 10.0, 1.0
    d0 = np.array([[r_a, 0.0]])
    h = 1e-7
    f_plus = law.forces(d0 * (1 + h), [r_a], [k_t], [k_c], conv)[0, 0]
    f_minus = law.forces(d0 * (1 - h), [r_a], [k_t], [k_c], conv)[0, 0]
    assert law.forces(d0, [r_a], [k_t], [k_c], conv)[0, 0] == 0.0
    assert abs(f_plus) < 1e-5 and abs(f_minus) < 1e-5
    c = r_a if conv == "force-strain" else 1.0
    # one-sided axial stiffnesses: K_t c / r_a² in tension, K_c c / r_a² in compression
    np.testing.assert_allclose(-f_plus / (r_a * h), k_t * c / r_a**2, rtol=1e-6)
    np.testing.assert_allclose(-f_minus / (-r_a * h), k_c * c / r_a**2, rtol=1e-6)


def test_force_strain_convention_is_k_times_strain():
    """Default convention: bond tension T = K ε (K in nN, force per unit strain)."""
    r_a = np.array([3.0, 3.0])
    t, dt = law.tension(np.array([3.3, 2.7]), r_a, np.array([20.2, 20.2]), np.array([2.02, 2.02]))
    np.testing.assert_allclose(t, [20.2 * 0.1, -2.02 * 0.1])
    np.testing.assert_allclose(dt, [20.2 / 3.0, 2.02 / 3.0])
    t_p, _ = law.tension(np.array([3.3]), r_a[:1], [20.2], [2.02], "printed")
    np.testing.assert_allclose(t_p, 20.2 * 0.1 / 3.0)


def test_modified_stiffness_drops_negative_geometric_term():
    d = np.array([[0.0, 0.9]])  # compressed, along y
    exact = law.bond_stiffness(d, [1.0], [10.0], [1.0])[0]
    mod = law.bond_stiffness(d, [1.0], [10.0], [1.0], modified=True)[0]
    assert exact[0, 0] < 0  # transverse geometric stiffness of a compressed bond
    assert mod[0, 0] == 0.0
    assert mod[1, 1] == exact[1, 1]
    assert np.all(np.linalg.eigvalsh(mod) >= 0)


def test_unknown_convention_rejected():
    with pytest.raises(ParameterError, match="force-strain"):
        law.energy([[1.0, 0.0]], [1.0], [1.0], [1.0], convention="linear")
