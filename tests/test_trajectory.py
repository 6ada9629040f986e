"""Tests of systems/feedforward/trajectory.py (DESIGN §5)."""

import time

import numpy as np
import pytest

from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.feedforward.trajectory import (
    PROFILES, PolynomialTrajectory, flagship_move, rest_to_rest, through_waypoints)


def _numeric_derivative(f, t, h):
    """4th-order central difference."""
    return (-f(t + 2 * h) + 8 * f(t + h) - 8 * f(t - h) + f(t - 2 * h)) / (12 * h)


def test_flagship_values_and_rest():
    tr = flagship_move()
    assert tr.num_joints == 2 and tr.smoothness == 3 and tr.profile == "septic"
    assert tr.t_start == pytest.approx(0.1) and tr.t_end == pytest.approx(1.1)
    t = np.array([0.0, 0.1, 0.6, 1.1, 2.0])
    Y = tr.evaluate(t, 3)
    assert Y.shape == (4, 5, 2)
    np.testing.assert_allclose(Y[0, :, 0], [0, 0, 0.5, 1, 1], atol=1e-15)   # symmetric profile: half way at mid
    np.testing.assert_allclose(Y[0, :, 1], [0, 0, 0.25, 0.5, 0.5], atol=1e-15)
    np.testing.assert_allclose(Y[1:, [0, 1, 3, 4]], 0, atol=1e-12)           # at rest, derivs 1..3 vanish
    # peak velocity of the septic: p'(1/2) = 35/16 per unit amplitude and duration
    assert Y[1, 2, 0] == pytest.approx(35 / 16)


@pytest.mark.parametrize("profile", list(PROFILES))
def test_derivatives_match_finite_differences(profile):
    tr = rest_to_rest([0.2, -0.1], [1.0, -0.5], [0.1, 0.3], [1.0, 0.5], profile)
    t = np.linspace(0.12, 0.78, 37)
    order = tr.smoothness
    Y = tr.evaluate(t, order)
    h = 1e-4
    for r in range(order):
        fd = _numeric_derivative(lambda s: tr.evaluate(s, order)[r], t, h)
        # truncation O(h⁴ y^{(r+5)}) + rounding O(eps |y^{(r)}| / h): < 1e-6 of the scale
        np.testing.assert_allclose(fd, Y[r + 1], rtol=0, atol=1e-6 * max(1, np.abs(Y[r + 1]).max()))


@pytest.mark.parametrize("profile", list(PROFILES))
def test_smoothness_is_exactly_as_documented(profile):
    """Derivatives up to the smoothness are continuous at the ends; the next one jumps."""
    tr = rest_to_rest(0.0, 1.0, 0.5, 1.0, profile)
    r = tr.smoothness
    for tb in (0.5, 1.5):
        L = tr.evaluate_piecewise([tb], r + 1, side="left")[:, 0, 0]
        R = tr.evaluate_piecewise([tb], r + 1, side="right")[:, 0, 0]
        np.testing.assert_allclose(L[1:r + 1], 0, atol=1e-9)
        np.testing.assert_allclose(R[1:r + 1], 0, atol=1e-9)
        assert abs(L[r + 1] - R[r + 1]) > 1.0        # e.g. septic: |Δy''''| = 840/T⁴
    if profile == "septic":
        R = tr.evaluate_piecewise([0.5], 4, side="right")[4, 0, 0]
        assert R == pytest.approx(840.0)


def test_order_above_smoothness_is_refused():
    tr = flagship_move()
    with pytest.raises(UserInputError, match="C\\^3") as e:
        tr.evaluate([0.5], 4)
    assert "\n" not in str(e.value) and "nonic" in str(e.value)
    assert flagship_move("nonic").evaluate([0.5], 4).shape == (5, 1, 2)


def test_waypoints_rest_at_each_waypoint():
    times = [0.0, 0.5, 1.5, 2.0]
    pos = np.array([[0, 0], [1, -1], [0.5, -1], [0.5, 0.2]])
    tr = through_waypoints(times, pos, "nonic")
    Y = tr.evaluate(np.array(times), 4)
    np.testing.assert_allclose(Y[0], pos, atol=1e-14)
    np.testing.assert_allclose(Y[1:], 0, atol=1e-9)
    # each segment is the same profile: mid-segment value is the mean of its end points
    mid = tr.evaluate(np.array([0.25, 1.0, 1.75]), 0)[0]
    np.testing.assert_allclose(mid, (pos[:-1] + pos[1:]) / 2, atol=1e-14)
    np.testing.assert_allclose(tr.breaks, times)
    # joint 1 rests at 0.5 from t = 1.5 s on: its own move ends there, joint 2's at 2 s
    assert tr.joint_ends == (1.5, 2.0) and tr.t_end == 2.0


def test_each_joint_ends_its_own_move():
    """The end of each joint's last moving segment (the figures mark it on that joint's panels);
    a joint that does not move has none."""
    assert rest_to_rest([0, 0, 0], [1, 0.5, 0], [0.1, 0.1, 0.0], [0.6, 0.8, 2.0]).joint_ends == (0.7, 0.9, None)


def test_vectorized_and_fast():
    tr = flagship_move()
    t = np.linspace(0, 2, 200001)
    t0 = time.perf_counter()
    Y = tr.evaluate(t, 3)
    dt = time.perf_counter() - t0
    assert Y.shape == (4, len(t), 2)
    assert dt < 0.5        # 200k samples × 4 orders: vectorized Horner (≈ 0.05 s measured)


def test_validation_errors():
    for kwargs, pattern in [
        (dict(duration=0.0), "duration"),
        (dict(duration=-1.0), "duration"),
        (dict(t_start=-0.1), "start time"),
        (dict(profile="cubic"), "unknown"),
    ]:
        args = dict(start=0.0, amplitude=1.0, t_start=0.0, duration=1.0)
        args.update(kwargs)
        with pytest.raises(UserInputError, match=pattern) as e:
            rest_to_rest(**args)
        assert "\n" not in str(e.value)
    with pytest.raises(UserInputError, match="increasing"):
        through_waypoints([0.0, 1.0, 1.0], [[0], [1], [2]])
    with pytest.raises(UserInputError, match="one row per time"):
        through_waypoints([0.0, 1.0], [[0, 1, 2]])
    with pytest.raises(UserInputError, match="integer"):
        flagship_move().evaluate([0.0], -1)
    with pytest.raises(UserInputError, match=">= 0"):
        PolynomialTrajectory([[-1.0, 1.0]], [[0.0, 1.0]])


@pytest.mark.parametrize("profile", sorted(PROFILES))
def test_peak_speed_and_extreme_angles_against_a_dense_sampling(profile):
    """The limit checks' two figures (URDF position and velocity limits): the angles at the breaks
    bound the trajectory (each segment's profile is monotonic) and the peak speed is
    |Δ| p'(1/2) / T per segment; both against 200,001 samples of evaluate(), to 1e-9 relative
    (the sampling's own error at the peak, where the speed is flat, is below that)."""
    tr = PolynomialTrajectory.through_waypoints([0.1, 0.6, 1.4, 1.5], [[0.0, 0.2], [1.0, -0.3], [0.4, -0.3], [0.5, 0.9]],
                                                profile)
    t = np.linspace(0.0, 1.6, 200001)
    y = tr.evaluate(t, 1)
    for j in range(2):
        times, angles = tr.positions_at_breaks(j)
        np.testing.assert_allclose(times, [0.1, 0.6, 1.4, 1.5])
        assert angles.min() == pytest.approx(y[0, :, j].min(), abs=1e-12)
        assert angles.max() == pytest.approx(y[0, :, j].max(), abs=1e-12)
        speed, at = tr.peak_speed(j)
        sampled = np.abs(y[1, :, j])
        assert speed == pytest.approx(sampled.max(), rel=1e-9)
        assert at == pytest.approx(t[np.argmax(sampled)], abs=1e-5)
