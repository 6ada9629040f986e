"""Tests of systems/models/discretization.py (DESIGN §3, Eq. 32–38)."""

import warnings

import numpy as np
import pytest
import scipy.linalg
from scipy.signal import cont2discrete

from multirate_arm.systems.models.discretization import (
    check_lifted_input_matrix, check_lifting_ratio, discretize, lift, lifted_input_condition,
    lifted_output)
from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.models.linear_model import linear_model_from_mass_matrix

from conftest import THREE_JOINT_M, three_joint_params

TS, N = 2e-3, 4


@pytest.fixture(scope="module")
def model3():
    return linear_model_from_mass_matrix(three_joint_params(), THREE_JOINT_M)


def _cd(A, B, T):
    n, m = B.shape
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(n), np.zeros((n, m))), T, method="zoh")
    return Ad, Bd


@pytest.mark.parametrize("which", ["model", "model3"])
def test_discretize_equals_scipy_zoh(which, request):
    m = request.getfixturevalue(which)
    As, Bs = discretize(m.A, m.B, TS)
    Ad, Bd = _cd(m.A, m.B, TS)
    # both are one expm of the same block matrix: agreement to rounding of expm (≈1e-14 rel)
    np.testing.assert_allclose(As, Ad, rtol=0, atol=1e-12 * np.abs(Ad).max())
    np.testing.assert_allclose(Bs, Bd, rtol=0, atol=1e-12 * np.abs(Bd).max())


@pytest.mark.parametrize("which", ["model", "model3"])
def test_lifted_model_equals_N_single_rate_steps(which, request):
    m = request.getfixturevalue(which)
    As, Bs = _cd(m.A, m.B, TS)
    nj = m.B.shape[1]
    Al, Bl = lift(*discretize(m.A, m.B, TS), N)
    assert Al.shape == (4 * nj, 4 * nj) and Bl.shape == (4 * nj, 4 * nj)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, u = rng.normal(size=4 * nj), rng.normal(size=(N, nj)) * 10
        xs = x.copy()
        for j in range(N):
            xs = As @ xs + Bs @ u[j]
        # N products of O(1) matrices: rounding ≈ 1e-14 of the state's scale
        np.testing.assert_allclose(Al @ x + Bl @ u.ravel(), xs, rtol=0, atol=1e-11 * np.abs(xs).max())


def test_lifted_output_equals_sampled_substeps(model):
    A, B, C = model.A, model.B, model.C
    T_l = N * TS
    Cl, Dl = lifted_output(A, B, C, T_l, N)
    As, Bs = _cd(A, B, TS)
    rng = np.random.default_rng(1)
    x, u = rng.normal(size=8), rng.normal(size=(N, 2)) * 10
    ys, xs = [], x.copy()
    for j in range(N):           # y(i, k) sampled at (k−1) T_s, before u(i, k) acts
        ys.append(C @ xs)
        xs = As @ xs + Bs @ u[j]
    y = np.concatenate(ys)
    np.testing.assert_allclose(Cl @ x + Dl @ u.ravel(), y, rtol=0, atol=1e-12 * np.abs(y).max())
    # D_l is strictly block lower triangular for v_k = (k−1)/N (Eq. 38: v_k <= μ_{j−1} gives 0)
    for k in range(N):
        assert np.all(Dl[2 * k:2 * k + 2, 2 * k:] == 0)


def test_lifted_output_off_grid_sampling(model):
    """Eq. 38's partial-interval branch (μ_{j−1} < v_k < μ_j) against exact ZOH sub-steps."""
    A, B, C = model.A, model.B, model.C
    T_l = N * TS
    v = np.array([0.1, 0.35, 0.6, 0.9])
    Cl, Dl = lifted_output(A, B, C, T_l, N, v=v)
    rng = np.random.default_rng(2)
    x, u = rng.normal(size=8), rng.normal(size=(N, 2)) * 10
    ys = []
    for vk in v:
        xs, t = x.copy(), 0.0
        for j in range(N):        # propagate segment by segment up to v_k T_l
            t1 = min((j + 1) * TS, vk * T_l)
            if t1 > t:
                Ad, Bd = _cd(A, B, t1 - t)
                xs = Ad @ xs + Bd @ u[j]
                t = t1
        ys.append(C @ xs)
    y = np.concatenate(ys)
    np.testing.assert_allclose(Cl @ x + Dl @ u.ravel(), y, rtol=0, atol=1e-12 * np.abs(y).max())


def test_cond_Bl_at_defaults(model):
    # DESIGN §3 quotes "about 1.8e6" (2 digits): measured 1.781e6
    assert lifted_input_condition(model.A, model.B, TS, N) == pytest.approx(1.78e6, rel=0.01)
    with warnings.catch_warnings():
        warnings.simplefilter("error")           # 1.8e6 < 1e7: no warning at the defaults
        assert check_lifted_input_matrix(model.A, model.B, TS, N) == pytest.approx(1.78e6, rel=0.01)


def test_single_rate_zeros_unstable_but_Bl_invertible(model):
    """§3 fact: ZOH zeros at T_s = 2 ms outside the unit circle (|z| ≈ 4.8, 4.4)."""
    As, Bs = discretize(model.A, model.B, TS)
    n, m = 8, 2
    R = np.block([[As, Bs], [model.C, np.zeros((m, m))]])
    E = np.zeros_like(R)
    E[:n, :n] = np.eye(n)
    z = scipy.linalg.eig(R, E, right=False)
    z = z[np.isfinite(z)]
    big = np.sort(np.abs(z))[::-1][:2]
    # 2-digit figures of DESIGN; measured 4.772, 4.415
    np.testing.assert_allclose(big, [4.77, 4.41], rtol=0.01)
    assert np.sum(np.abs(z) > 1) == 2
    outside = z[np.abs(z) > 1]       # real and negative: sampling zeros (DESIGN §11, item 16)
    assert np.all(outside.real < 0) and np.all(np.abs(outside.imag) < 1e-9 * np.abs(outside))
    np.testing.assert_allclose(np.sort(outside.real), [-4.772, -4.415], atol=5e-4)
    Bl = lift(As, Bs, N)[1]
    assert np.linalg.matrix_rank(Bl) == n


def test_lifting_ratio_errors():
    check_lifting_ratio(8, 2, 4)
    with pytest.raises(UserInputError, match=r"N = n/m = 4") as e:
        check_lifting_ratio(8, 2, 3)
    assert "\n" not in str(e.value)
    with pytest.raises(UserInputError, match="no integer N"):
        check_lifting_ratio(8, 3, 3)
    with pytest.raises(UserInputError, match="integer >= 1"):
        lift(np.eye(2), np.ones((2, 1)), 0)


def test_ill_conditioned_Bl_warns_and_errors(model):
    with pytest.warns(RuntimeWarning, match="cond"):      # 1 ms: cond ≈ 1.5e7 > 1e7
        check_lifted_input_matrix(model.A, model.B, 1e-3, N)
    with pytest.raises(UserInputError) as e:              # 0.2 ms: cond ≈ 2e9 > 1e9
        check_lifted_input_matrix(model.A, model.B, 2e-4, N)
    msg = str(e.value)
    assert "\n" not in msg and "T_s = 0.2 ms" in msg and "ill-conditioned" in msg
    # the works-range starts where the cond scan crosses 1e9 (≈0.25 ms) and reaches 50 ms
    assert "[0.25" in msg or "[0.26" in msg or "[0.24" in msg, msg
    assert "50] ms" in msg


def test_singular_Bl_names_working_range():
    """Undamped oscillator sampled at ω T_s = π loses reachability: B_l is singular."""
    w = 2 * np.pi * 20.0                       # 20 Hz: pathological T_s = π/ω = 25 ms
    A = np.array([[0, 1], [-w ** 2, 0]])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(UserInputError) as e:
        check_lifted_input_matrix(A, B, np.pi / w, 2)
    msg = str(e.value)
    assert "\n" not in msg and "singular at T_s = 25 ms" in msg
    # the scan includes T_s itself, so the working range is split around it
    assert "24.2] ms and [26.9" in msg, msg
    with pytest.raises(UserInputError, match="> 0"):
        discretize(A, B, 0.0)


def test_an_absurd_stiffness_is_a_one_line_error_not_a_linear_algebra_failure():
    """plant.k = 2.38e23 (found by the property test): B_l's SVD does not converge; the check
    reports it as singular with the T_s range that works instead of raising LinAlgError."""
    import warnings

    from multirate_arm.systems.errors import UserInputError
    from multirate_arm.systems.models.discretization import check_lifted_input_matrix
    from multirate_arm.systems.models.linear_model import analytic_linear_model
    from multirate_arm.systems.plant.parameters import ArmParameters

    stiff = analytic_linear_model(ArmParameters().replace(k=(2.38e23, 3000.0)))
    with warnings.catch_warnings(), pytest.raises(UserInputError) as err:
        warnings.simplefilter("ignore")
        check_lifted_input_matrix(stiff.A, stiff.B, 2e-3, 4)
    assert "\n" not in str(err.value) and "B_l is" in str(err.value)


def test_a_model_whose_zoh_is_not_finite_is_a_one_line_error():
    """A Coulomb slope of 1e41 (plant.DmC = 4.7e39, found by the random-override test) made the
    ZOH NaN and an SVD failed later with a traceback; now discretize names the cause."""
    from multirate_arm.systems.errors import UserInputError

    A = np.array([[-1e41, 1e41], [1e41, -1e41]])   # expm overflows to NaN
    B = np.array([[0.0], [1.0]])
    with pytest.raises(UserInputError, match=r"the linear model's ZOH at T = 0.002 s is not finite \(\|A\| up to 1e\+41\)"):
        discretize(A, B, 0.002)
    with pytest.raises(UserInputError, match="not finite"):
        discretize(np.array([[np.inf]]), np.array([[1.0]]), 0.002)

