"""Tests of systems/feedforward/reference.py (DESIGN §5, Eq. 43–46)."""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.models.linear_model import analytic_linear_model, linear_model_from_mass_matrix
from multirate_arm.systems.plant.parameters import ArmParameters
from multirate_arm.systems.feedforward.reference import ReferenceGenerator
from multirate_arm.systems.feedforward.trajectory import flagship_move, rest_to_rest, through_waypoints

from conftest import THREE_JOINT_M, three_joint_params

P3 = three_joint_params()
M3 = THREE_JOINT_M
T = np.linspace(0.0, 2.0, 4001)


@pytest.fixture(scope="module")
def model3():
    return linear_model_from_mass_matrix(P3, M3)


@pytest.fixture(scope="module")
def cases(model, model3):
    return {
        "2-joint flagship": (model, flagship_move()),
        "2-joint waypoints nonic": (model, through_waypoints([0.05, 0.4, 0.9, 1.3],
                                                             [[0, 0], [0.8, -0.4], [0.3, -0.4], [1.0, 0.2]], "nonic")),
        "3-joint": (model3, rest_to_rest([0.0, 0.1, 0.0], [1.0, 0.5, -0.3], [0.1, 0.2, 0.15], [1.0, 0.8, 0.6])),
    }


CASE_NAMES = ["2-joint flagship", "2-joint waypoints nonic", "3-joint"]


@pytest.mark.parametrize("name", CASE_NAMES)
def test_exact_reference_outputs_equal_yd(cases, name):
    m, tr = cases[name]
    rg = ReferenceGenerator(m, tr, "exact")
    X = rg.states(T)
    assert X.shape == (len(T), m.A.shape[0])
    # C x_r = C S⁻¹ z_r = V0 ζ + V1 ζ' = y_d: rounding of |V0 ζ| ≈ |y_d| ~ 1 rad
    np.testing.assert_allclose(X @ m.C.T, tr.evaluate(T, 0)[0], rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", CASE_NAMES)
def test_exact_reference_is_a_plant_trajectory(cases, name):
    """ẋ_r = A x_r + B u_r, checked by 4th-order central differences of x_r."""
    m, tr = cases[name]
    rg = ReferenceGenerator(m, tr, "exact")
    t = np.linspace(0.02, 1.9, 300)
    h = 2e-5
    f = rg.states
    xdot = (-f(t + 2 * h) + 8 * f(t + h) - 8 * f(t - h) + f(t - 2 * h)) / (12 * h)
    rhs = rg.states(t) @ m.A.T + rg.inputs(t) @ m.B.T
    scale = np.abs(rhs).max(axis=0) + 1e-3
    # FD truncation h⁴ x^{(5)} and rounding eps |x|/h ≈ 1e-11 relative to |ẋ| rows; 1e-6 margin
    assert np.max(np.abs(xdot - rhs) / scale) < 1e-6


def test_plant_driven_by_ur_follows_xr(model):
    """Independent: integrate ẋ = A x + B u_r(t) from x_r(0.09) through the move's start."""
    tr = flagship_move()
    rg = ReferenceGenerator(model, tr, "exact")
    ts = np.linspace(0.09, 0.25, 9)
    sol = solve_ivp(lambda t, x: model.A @ x + model.B @ rg.inputs([t])[0], (ts[0], ts[-1]),
                    rg.states(ts[:1])[0], method="DOP853", rtol=1e-11, atol=1e-13, t_eval=ts)
    # tolerance: integrator rtol 1e-11 on states of size ≤ 10 rad/s
    np.testing.assert_allclose(sol.y.T, rg.states(ts), rtol=0, atol=1e-8)


def test_exact_zeta_equals_independent_filter(model):
    """ζ from V1 ζ' + V0 ζ = y_d integrated by Radau (rtol 1e-12) from the rest state."""
    tr = flagship_move()
    rg = ReferenceGenerator(model, tr, "exact")
    V0, V1 = rg.cf.V0, rg.cf.V1
    F, G = -np.linalg.solve(V1, V0), np.linalg.inv(V1)
    ts = np.linspace(0, 1.5, 301)
    sol = solve_ivp(lambda t, z: F @ z + G @ tr.evaluate([t], 0)[0, 0], (0, 1.5), np.zeros(2),
                    method="Radau", jac=F, rtol=1e-12, atol=1e-15, t_eval=ts, max_step=5e-3)
    zeta = rg.flat_outputs(ts, 0)[0]
    # ζ ~ 1e-3 (V0 ~ 1e3): agreement to ~1e-12 relative of the integrator
    np.testing.assert_allclose(sol.y.T, zeta, rtol=0, atol=1e-12)


def test_exact_derivatives_obey_section5_recursion(model):
    tr = flagship_move("nonic")
    rg = ReferenceGenerator(model, tr, "exact")
    t = np.linspace(0, 1.5, 601)
    Z = rg.flat_outputs(t, 4)
    Y = tr.evaluate(t, 4)
    V0, V1 = rg.cf.V0, rg.cf.V1
    for r in range(4):   # ζ^{(r+1)} = V1⁻¹(y_d^{(r)} − V0 ζ^{(r)})
        rec = np.linalg.solve(V1, (Y[r] - Z[r] @ V0.T).T).T
        # the recursion amplifies rounding of V0 ζ^{(r)} by |V1⁻¹ V0| ≈ 1e3
        np.testing.assert_allclose(rec, Z[r + 1], rtol=0, atol=1e-9 * max(1, np.abs(Z[r + 1]).max()))
    np.testing.assert_allclose(Z[0, 0], np.linalg.solve(V0, Y[0, 0]), atol=1e-18)   # rest steady state


def test_seed_reference_error_on_flagship(model):
    tr = flagship_move()
    rg = ReferenceGenerator(model, tr, "seed")
    err = rg.outputs(T) - tr.evaluate(T, 0)[0]
    # seed: ζ = V0⁻¹ y_d, so C x_r = y_d + V1 V0⁻¹ y_d' exactly
    V0, V1 = rg.cf.V0, rg.cf.V1
    np.testing.assert_allclose(err, tr.evaluate(T, 1)[1] @ np.linalg.solve(V0.T, V1.T), atol=1e-12)
    peak = np.abs(err).max(axis=0)
    np.testing.assert_allclose(peak, [2.69e-3, 5.53e-3], rtol=0.01)   # §5 "≈ 5e-3 rad": measured
    # Eq. 44–46: ζ = W y_d with W = V0⁻¹, derivatives likewise
    Z = rg.flat_outputs(T, 3)
    np.testing.assert_allclose(Z, np.einsum("ab,rtb->rta", np.linalg.inv(V0), tr.evaluate(T, 3)), atol=1e-15)


def test_rest_states_and_inputs(model):
    tr = flagship_move()
    rg = ReferenceGenerator(model, tr, "exact")
    x0, x_end = rg.states([0.0, 1.9])
    np.testing.assert_allclose(x0, 0, atol=1e-15)
    # 0.8 s after the move the zero-dynamics transient (τ ≈ 2 ms) is gone: φ = q = y_end
    np.testing.assert_allclose(x_end, [1, 0.5, 1, 0.5, 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(rg.inputs([0.0, 1.9]), 0, atol=1e-9)   # horizontal arm, no friction


def test_no_spring_damping_exact_equals_seed():
    m = analytic_linear_model(ArmParameters(dn=(0.0, 0.0)))
    tr = flagship_move()
    xe = ReferenceGenerator(m, tr, "exact").states(T)
    xs = ReferenceGenerator(m, tr, "seed").states(T)
    np.testing.assert_allclose(xe, xs, atol=1e-12)
    np.testing.assert_allclose(xe @ m.C.T, tr.evaluate(T, 0)[0], atol=1e-9)


def test_smoothness_requirements(model):
    quintic = flagship_move("quintic")
    # exact x_r needs y_d ∈ C² only: ζ''' = V1⁻¹(y_d'' − V0 ζ'')
    rg = ReferenceGenerator(model, quintic, "exact")
    np.testing.assert_allclose(rg.outputs(T), quintic.evaluate(T, 0)[0], atol=1e-12)
    xl, xr = rg.states([0.1 - 1e-9]), rg.states([0.1 + 1e-9])
    assert np.abs(xl - xr).max() < 1e-5                          # x_r continuous at the break
    with pytest.raises(UserInputError, match="C\\^3") as e:
        rg.inputs([0.5])
    assert "\n" not in str(e.value)
    with pytest.raises(UserInputError, match="seed.*C\\^3"):
        ReferenceGenerator(model, quintic, "seed")
    with pytest.raises(UserInputError, match="C\\^4"):
        ReferenceGenerator(model, flagship_move(), "seed").inputs([0.5])
    ReferenceGenerator(model, flagship_move("nonic"), "seed").inputs([0.5])
    with pytest.raises(UserInputError, match="unknown"):
        ReferenceGenerator(model, quintic, "approx")
    with pytest.raises(UserInputError, match="joints"):
        ReferenceGenerator(model, rest_to_rest([0, 0, 0], [1, 1, 1]), "exact")
