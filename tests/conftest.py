import numpy as np
import pytest

from multirate_arm.systems.plant.parameters import ArmParameters


def three_joint_params(**changes) -> ArmParameters:
    """A 3-joint flexible arm that exercises the n-joint code paths."""
    p = ArmParameters(
        Im=(2.45e-4, 7.62e-5, 5e-5), n=(161, 121, 101), Dm=(15.88, 6.52, 3.0),
        Dr=(15.88, 6.52, 3.0), DmC=(9.53, 8.48, 4.0), DrC=(18.39, 8.66, 4.0),
        k=(10000, 3000, 2000), dn=(15.88, 6.52, 3.0), link_length=(0.4, 0.4, 0.3),
        link_mass=(5, 2.5, 1.5), link_com=(0.2, 0.2, 0.15), link_inertia=(1.61, 0.32, 0.05),
        torque_limit=(1e3, 1e3, 1e3))
    return p.replace(**changes) if changes else p


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


#: a fixed SPD link mass matrix for the 3-joint test arm (feedforward, reference, canonical form tests)
THREE_JOINT_M = np.array([[3.0, 0.9, 0.2], [0.9, 0.8, 0.15], [0.2, 0.15, 0.09]])


def three_joint_model():
    """The §3 model of the 3-joint test arm with a fixed SPD link mass matrix."""
    from multirate_arm.systems.models.linear_model import linear_model_from_mass_matrix

    M0 = np.array([[3.0, 0.8, 0.2], [0.8, 1.0, 0.15], [0.2, 0.15, 0.1]])
    return linear_model_from_mass_matrix(three_joint_params(), M0)


@pytest.fixture(scope="session")
def model():
    """The §3 linear model of the Table 1 arm at q* = 0 (analytic form)."""
    from multirate_arm.systems.models.linear_model import analytic_linear_model

    return analytic_linear_model(ArmParameters())


@pytest.fixture(scope="session")
def traj():
    """The §8 flagship move: septic, 1 rad / 0.5 rad in 1 s from t = 0.1 s."""
    from multirate_arm.systems.feedforward.trajectory import flagship_move

    return flagship_move()


def servo_context(servo, t: float, v, mode: int, x_est, x_ref=None):
    """An LqrServo context at time ``t`` with integral ``v``, the design in use ``mode`` (that of
    the interval ending at ``t``) and the estimated / reference states fixed (reference 0 by
    default)."""
    ctx = servo.CreateDefaultContext()
    ctx.SetTime(t)
    ctx.SetDiscreteState(0, v)
    ctx.SetDiscreteState(1, [float(mode)])
    servo.GetInputPort("reference_state").FixValue(ctx, np.zeros(len(x_est)) if x_ref is None else x_ref)
    servo.GetInputPort("estimated_state").FixValue(ctx, x_est)
    return ctx
