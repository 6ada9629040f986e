"""The §3 linear model: Drake's Linearize equals the analytic matrices (DESIGN §3)."""

import numpy as np
import pytest
from scipy.linalg import eigvals

from conftest import three_joint_params
from multirate_arm.systems.models.linear_model import analytic_linear_model, drake_linear_model, linear_model
from multirate_arm.systems.plant.parameters import ArmParameters


@pytest.mark.parametrize("q2", [0.0, 0.7, -2.0])
def test_drake_linearization_equals_analytic_model(q2):
    p = ArmParameters()
    a = analytic_linear_model(p, q2)
    d = drake_linear_model(p, [0.3, q2])
    # Entries reach ~1.6e3 (k/J_m); Linearize uses autodiff, exact to rounding: 1e-9 relative.
    for name in "ABCE":
        np.testing.assert_allclose(getattr(d, name), getattr(a, name), rtol=1e-9, atol=1e-9 * np.abs(getattr(a, name)).max())


def test_three_joint_model_from_drake():
    p = three_joint_params()
    a, d = linear_model(p, [0.0, 0.4, -0.3]), drake_linear_model(p, [0.0, 0.4, -0.3])
    assert a.A.shape == (12, 12) and a.B.shape == (12, 3)
    for name in "ABCE":
        np.testing.assert_allclose(getattr(d, name), getattr(a, name), rtol=1e-9, atol=1e-9 * np.abs(getattr(a, name)).max())


def test_transmission_zeros_are_the_design_values():
    """DESIGN §3/§5: continuous plant zeros ≈ −630 and −460 rad/s (from the gear damping d_n)."""
    m = analytic_linear_model(ArmParameters())
    n = m.A.shape[0]
    rosenbrock = np.block([[m.A, m.B], [m.C, np.zeros((2, 2))]])
    E = np.block([[np.eye(n), np.zeros((n, 2))], [np.zeros((2, n + 2))]])
    z = eigvals(rosenbrock, E)
    z = np.sort(z[np.isfinite(z)].real)
    np.testing.assert_allclose(z, [-629.7, -460.1], atol=0.1)
