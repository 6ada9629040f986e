"""LQR servo design (DESIGN §7): augmented model, Riccati gain, Table 2 weights, validation."""

import numpy as np
import pytest

from conftest import three_joint_model
from pydrake.systems.controllers import DiscreteTimeLinearQuadraticRegulator

from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.models.linear_model import analytic_linear_model
from multirate_arm.systems.feedback.lqr_design import (
    design_lqr_servo, disturbance_compensation_matrix, lqr_servo_gain, servo_augmented_model,
    table2_lqr_weights)
from multirate_arm.systems.estimation.observer_design import zoh
from multirate_arm.systems.plant.parameters import ArmParameters

T = 2e-3


@pytest.fixture(scope="module")
def model():
    return analytic_linear_model(ArmParameters())


@pytest.fixture(scope="module")
def discrete(model):
    return zoh(model.A, model.B, T)


def test_table2_mapping():
    Q, R = table2_lqr_weights(2)
    np.testing.assert_array_equal(Q, [1e4, 1e4, 1e4, 1e4, 1, 1, 1, 1, 5e8, 5e7])
    np.testing.assert_array_equal(R, [1e2, 1e2])
    Q3, R3 = table2_lqr_weights(3)
    np.testing.assert_array_equal(Q3, [1e4] * 6 + [1] * 6 + [5e8, 5e7, 5e7])
    assert R3.size == 3


def test_servo_augmented_model(discrete, model):
    As, Bs = discrete
    A, B = servo_augmented_model(As, Bs, model.C, T)
    np.testing.assert_array_equal(A[:8, :8], As)
    np.testing.assert_array_equal(A[:8, 8:], 0)
    np.testing.assert_array_equal(A[8:, :8], T * model.C)
    np.testing.assert_array_equal(A[8:, 8:], np.eye(2))
    np.testing.assert_array_equal(B, np.vstack([Bs, np.zeros((2, 2))]))


def test_gain_agrees_with_drake_and_satisfies_riccati(discrete, model):
    As, Bs = discrete
    K, poles = lqr_servo_gain(As, Bs, model.C, T)
    A, B = servo_augmented_model(As, Bs, model.C, T)
    Q, R = (np.diag(w) for w in table2_lqr_weights(2))
    K_drake, S = DiscreteTimeLinearQuadraticRegulator(A, B, Q, R)
    # Two independent DARE solvers (scipy's and Drake's): agree to 1e-8 relative to max |K|
    # (measured 1.4e-10; the Riccati solution spans many decades, which limits the agreement).
    np.testing.assert_allclose(K, K_drake, rtol=0, atol=1e-8 * np.abs(K).max())
    # K is the LQR gain of S: K = (R + BᵀSB)⁻¹ BᵀSA, and S solves the DARE (relative residual).
    np.testing.assert_allclose(K, np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A), rtol=0,
                               atol=1e-6 * np.abs(K).max())
    residual = A.T @ S @ A - S - A.T @ S @ B @ np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A) + Q
    assert np.abs(residual).max() < 1e-6 * np.abs(S).max()
    np.testing.assert_allclose(np.sort_complex(poles), np.sort_complex(np.linalg.eigvals(A - B @ K)))


def test_table2_closed_loop_poles(model, discrete):
    """The figures reported for Table 2 (T_s = 2 ms)."""
    D = design_lqr_servo(model)
    z = D.closed_loop_poles
    s = np.log(z.astype(complex)) / T
    assert np.all(np.abs(z) < 1)
    # slowest |z| = 0.99358 (s = −3.22 ± 5.03j rad/s); the two flexible modes stay essentially at
    # their open-loop values (−26.05 ± 118.03j, −5.93 ± 67.24j rad/s): R = 1e2 makes it low-gain.
    assert np.abs(z).max() == pytest.approx(0.99358, abs=2e-5)
    open_loop = np.linalg.eigvals(model.A)
    for flexible in (open_loop[np.argmax(open_loop.imag)], open_loop[np.argsort(-open_loop.imag)[1]]):
        assert np.min(np.abs(s - flexible)) < 0.01
    assert np.min(np.abs(s - (-3.218 + 5.032j))) < 0.01
    # the alternative reading of the 9 printed weights (angles 1e4 ×3, rates 1 ×5) barely matters
    As, Bs = discrete
    _, alt = lqr_servo_gain(As, Bs, model.C, T, Q=[1e4] * 3 + [1] * 5 + [5e8, 5e7], R=[1e2, 1e2])
    assert max(np.min(np.abs(alt - p)) for p in z) < 5e-5  # measured 2.9e-5
    assert D.K.shape == (2, 10) and D.K_x.shape == (2, 8) and D.K_v.shape == (2, 2)


def test_full_matrix_weights_equal_diagonal_lists(model):
    Q, R = table2_lqr_weights(2)
    a = design_lqr_servo(model, Q=Q, R=R)
    b = design_lqr_servo(model, Q=np.diag(Q), R=np.diag(R))
    np.testing.assert_array_equal(a.K, b.K)


def test_three_joint_design():
    m3 = three_joint_model()
    D = design_lqr_servo(m3)
    assert D.K.shape == (3, 15)
    assert np.abs(D.closed_loop_poles).max() < 1


def test_compensation_matrices():
    np.testing.assert_array_equal(disturbance_compensation_matrix("link", 2), np.eye(2))
    np.testing.assert_array_equal(disturbance_compensation_matrix("motor", 3), np.eye(3))
    np.testing.assert_array_equal(disturbance_compensation_matrix("both", 2), np.hstack([np.eye(2)] * 2))
    with pytest.raises(UserInputError, match="allowed values"):
        disturbance_compensation_matrix("gear", 2)


@pytest.mark.parametrize("kwargs, message", [
    (dict(Q=[1.0] * 9), "feedback.Q has 9 values; it must be 10 values"),
    (dict(Q=np.triu(np.ones((10, 10)))), "feedback.Q must be symmetric"),
    (dict(Q=[1.0] * 9 + [-1.0]), "feedback.Q must be positive semidefinite"),
    (dict(R=[1.0, 0.0]), "feedback.R must be positive definite"),
    (dict(R=[[1.0, 2.0], [2.0, 1.0]]), "feedback.R must be positive definite"),
    (dict(R=[1.0, 1.0, 1.0]), "feedback.R has 3 values"),
    (dict(Q=np.zeros(10)), "Riccati"),
    (dict(Q=[float("inf")] * 10), "finite"),
    (dict(period=-1), "period"),
])
def test_user_errors(model, kwargs, message):
    with pytest.raises(UserInputError) as info:
        design_lqr_servo(model, **kwargs)
    assert message in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("C_i", [
    np.hstack([np.zeros((2, 6)), np.eye(2)]),        # integrating link rates: zero at z = 1
    np.vstack([np.eye(8)[2], np.eye(8)[2]]),          # the same output integrated twice
])
def test_unstabilizable_servo_is_rejected(model, C_i):
    with pytest.raises(UserInputError, match="not stabilizable"):
        design_lqr_servo(model, integral_output=C_i)


def test_stiffness_rule_weighs_errors_as_gear_spring_torques():
    """§7.1's rule: Q = [k², k², (τ_r k)², (τ_r k)², 2e3 k²] on [φ, q, φ', q', v], R = I. Its
    constants are the settling set's joint-1 weights for Table 1's k_1 = 1e4 N m/rad (exactly:
    1e8, 1e4, 2e11); joint 2 (k = 3e3) gets the same per-torque weights, i.e. 1/k_2² less."""
    from multirate_arm.diagrams.wiring.controllers import SETTLING_WEIGHTS
    from multirate_arm.systems.feedback.lqr_design import STIFFNESS_RATE_TIME, stiffness_lqr_weights

    k = np.array([2e4, 1e4, 5e3, 3e3, 3e3])
    Q, R = stiffness_lqr_weights(k)
    nj = k.size
    np.testing.assert_array_equal(R, np.ones(nj))
    np.testing.assert_allclose(Q[:nj], k ** 2, rtol=1e-15)
    np.testing.assert_allclose(Q[nj:2 * nj], k ** 2, rtol=1e-15)
    np.testing.assert_allclose(Q[2 * nj:4 * nj], np.tile((STIFFNESS_RATE_TIME * k) ** 2, 2), rtol=1e-15)
    np.testing.assert_allclose(Q[4 * nj:], 2e3 * k ** 2, rtol=1e-15)
    table1, _ = stiffness_lqr_weights(ArmParameters().vector("k"))
    settling = np.asarray(SETTLING_WEIGHTS[0])
    np.testing.assert_allclose(table1[[0, 2, 4, 6, 8]], settling[[0, 2, 4, 6, 8]], rtol=1e-12)
    # a gear twice as stiff: every weight ×4, so the same servo per unit of spring torque
    np.testing.assert_allclose(stiffness_lqr_weights(2 * k)[0], 4 * Q, rtol=1e-15)
    with pytest.raises(UserInputError, match="positive stiffness per joint"):
        stiffness_lqr_weights([1e4, 0.0])


def test_stiffness_rule_servo_on_the_table1_model_is_stable(model):
    """The rule designs a stabilizing servo on the Table 1 model (every closed-loop pole inside
    the unit circle; design_lqr_servo refuses otherwise) faster than Table 2's: its slowest pole
    is nearer the origin."""
    from multirate_arm.systems.feedback.lqr_design import stiffness_lqr_weights

    rule = design_lqr_servo(model, T, *stiffness_lqr_weights(ArmParameters().vector("k")))
    table2 = design_lqr_servo(model, T, *table2_lqr_weights(2))
    assert np.abs(rule.closed_loop_poles).max() < np.abs(table2.closed_loop_poles).max() < 1


def test_per_joint_mix_takes_each_joints_entries_from_its_own_design():
    """per_joint_mix (§7.3, the partly held designs' weights and gains): joint 2 held, the LQR
    state [φ, q, φ', q', ∫q] of 2 joints (5 blocks): joint 2's rows and columns from the held
    weight, joint 1's from the moving one, every entry coupling the two joints zero; a diagonal
    given as a vector is that diagonal."""
    from multirate_arm.systems.feedback.lqr_design import per_joint_mix

    rng = np.random.default_rng(4)
    held_w, moving_w = rng.normal(size=(10, 10)), rng.normal(size=(10, 10))
    mixed = per_joint_mix(held_w, moving_w, [False, True], per_joint=5)
    joint1, joint2 = [0, 2, 4, 6, 8], [1, 3, 5, 7, 9]
    np.testing.assert_array_equal(mixed[np.ix_(joint2, joint2)], held_w[np.ix_(joint2, joint2)])
    np.testing.assert_array_equal(mixed[np.ix_(joint1, joint1)], moving_w[np.ix_(joint1, joint1)])
    assert not mixed[np.ix_(joint1, joint2)].any() and not mixed[np.ix_(joint2, joint1)].any()
    np.testing.assert_array_equal(per_joint_mix([1.0, 2.0], [3.0, 4.0], [True, False]), np.diag([1.0, 4.0]))
