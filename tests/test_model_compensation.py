"""Known model torques along the reference (systems/feedforward/model_compensation.py)."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.models.linear_model import analytic_linear_model, link_mass_matrix
from multirate_arm.systems.feedforward.model_compensation import ModelCompensation
from multirate_arm.systems.plant.parameters import ArmParameters
from multirate_arm.systems.feedforward.reference import ReferenceGenerator
from multirate_arm.systems.feedforward.trajectory import flagship_move

Ts, N, FRAMES = 0.002, 4, 160


@pytest.fixture(scope="module")
def setup():
    p = ArmParameters()
    model = analytic_linear_model(p)
    traj = flagship_move()
    ref = ReferenceGenerator(model, traj, "exact")
    mc = ModelCompensation(p, model, link_mass_matrix(p), traj, ref.states, Ts, N, FRAMES, "full")
    return p, model, traj, ref, mc


def test_reference_satisfies_the_full_link_equation(setup):
    """x_r + Δx meets §1's nonlinear link row with q = q_d exactly (independent formula)."""
    p, model, traj, ref, mc = setup
    t = mc.times
    x = ref.states(t) + mc.state_offset
    Y = traj.evaluate(t, 2)
    q, qd, qdd = Y[0], Y[1], Y[2]
    np.testing.assert_allclose(x[:, 2:4], q, atol=1e-12)
    spring = np.array(p.k) * (x[:, 0:2] - q) + np.array(p.dn) * (x[:, 4:6] - qd)
    rhs = np.empty_like(q)
    for k in range(len(t)):
        c2, s2 = math.cos(q[k, 1]), math.sin(q[k, 1])
        M = np.array([[2.63 + 0.4 * c2, 0.42 + 0.2 * c2], [0.42 + 0.2 * c2, 0.42]])
        Cq = np.array([-0.2 * s2 * (2 * qd[k, 0] * qd[k, 1] + qd[k, 1] ** 2), 0.2 * s2 * qd[k, 0] ** 2])
        rhs[k] = M @ qdd[k] + Cq + np.array(p.Dr) * qd[k] + np.array(p.DrC) * np.tanh(qd[k] / 0.01)
    # Torques of O(50) N m; 1e-9 N m is rounding of the filter recursion over 640 steps.
    np.testing.assert_allclose(spring, rhs, atol=1e-9)


def test_offset_solves_the_filter_ode(setup):
    """Δφ from the exponential quadrature equals an independent ODE solution of D_n Δφ' + K Δφ = −f_q."""
    p, _, _, _, mc = setup
    k, dn = np.array(p.k), np.array(p.dn)
    sol = solve_ivp(lambda t, y: (-mc.link_torques(np.array([t]))[0] - k * y) / dn, (0, mc.times[-1]),
                    np.zeros(2), t_eval=mc.times, rtol=1e-11, atol=1e-15, method="DOP853")
    # Offsets reach 3e-3 rad; both are accurate to ~1e-12 rad, 1e-10 leaves margin.
    np.testing.assert_allclose(mc.state_offset[:, 0:2], sol.y.T, atol=1e-10)
    rate = (-mc.link_torques(mc.times) - k * sol.y.T) / dn
    np.testing.assert_allclose(mc.state_offset[:, 4:6], rate, atol=1e-7)


def test_lifted_known_input_equals_an_ode_integration(setup):
    p, model, traj, ref, mc = setup
    nj = 2

    def rhs(t, z):
        fq = mc.link_torques(np.array([t]))[0]
        # motor velocity along the reference: linear x_r plus the offset's rate, interpolated.
        rate_off = np.array([np.interp(t, mc.times, mc.state_offset[:, 4 + j]) for j in range(nj)])
        fphi = mc.motor_torques(ref.states(np.array([t]))[0, 4:6] + rate_off)
        return model.A @ z + model.B @ fphi + model.E @ fq

    for i in (30, 60, 140):
        t0 = i * N * Ts
        sol = solve_ivp(rhs, (t0, t0 + N * Ts), np.zeros(8), rtol=1e-11, atol=1e-14, method="DOP853")
        # The ODE uses a linearly interpolated Δφ' (motor friction at a slightly different
        # velocity): agreement to 1e-5 of the largest w entries over the run.
        scale = np.abs(mc.lifted_input).max(axis=0)
        ratio = np.abs(mc.lifted_input[i] - sol.y[:, -1]) / scale
        assert ratio.max() < 1e-5, (i, ratio)


def test_none_level_is_zero_and_bad_level_rejected(setup):
    p, model, traj, ref, _ = setup
    mc = ModelCompensation(p, model, link_mass_matrix(p), traj, ref.states, Ts, N, 10, "none")
    assert not mc.lifted_input.any() and not mc.state_offset.any()
    with pytest.raises(UserInputError, match="feedforward.compensation = 'most'"):
        ModelCompensation(p, model, link_mass_matrix(p), traj, ref.states, Ts, N, 10, "most")
