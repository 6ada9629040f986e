"""Tests of systems/feedforward/zpetc_feedforward.py (Tomizuka's ZPETC per joint, DESIGN §3, §8) and the
comparison of the multirate feedforward (§4) with both single-rate baselines on the linear plant."""

import numpy as np
import pytest
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LinearSystem, LogVectorOutput

from multirate_arm.systems.models.discretization import discretize
from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.feedforward.multirate_feedforward import MultirateFeedforward
from multirate_arm.systems.plant.parameters import ArmParameters, mass_matrix_table1
from multirate_arm.systems.feedforward.sampled_inverse_feedforward import SampledInverseFeedforward
from multirate_arm.systems.feedforward.trajectory import rest_to_rest
from multirate_arm.systems.feedforward.zpetc_feedforward import ZpetcFeedforward, decoupled_joint_models

TS, TF, N = 2e-3, 2.0, 4
OMEGA = np.array([1e-3, 0.01, 0.1, 0.5, 1.0, 2.0, 3.0])     # rad/sample (π = Nyquist)


@pytest.fixture(scope="module")
def zp(model, traj):
    return ZpetcFeedforward(model.A, model.B, TS, traj, TF)


def _siso_response(A, B, C, omega):
    """C (e^{jω} I − A_s)⁻¹ B_s of the ZOH model, straight from the state space."""
    As, Bs = discretize(A, B, TS)
    return np.array([(C @ np.linalg.solve(np.exp(1j * w) * np.eye(len(As)) - As, Bs))[0, 0] for w in omega])


def test_decoupled_models_use_diagonal_inertia(model, zp):
    np.testing.assert_allclose(zp.M, mass_matrix_table1(ArmParameters(), 0.0), rtol=1e-12)
    p = ArmParameters()
    for i, (A, B, C) in enumerate(zp.joint_models):
        # joint i alone: J φ'' = τ − D_m φ' − k(φ − q) − d_n(φ' − q'),  M_ii q'' = −D_r q' + k(φ − q) + d_n(φ' − q')
        k, dn, Dr, J, Mii = p.k[i], p.dn[i], p.Dr[i], p.Jm[i], zp.M[i, i]
        np.testing.assert_allclose(A[3], [k / Mii, -k / Mii, dn / Mii, -(Dr + dn) / Mii], rtol=1e-12)
        np.testing.assert_allclose(A[2], model.A[4 + i, [i, 2 + i, 4 + i, 6 + i]], rtol=0)
        np.testing.assert_allclose(B[:, 0], [0, 0, 1 / J, 0], rtol=1e-12)
    with pytest.raises(UserInputError, match="4 states per joint"):
        decoupled_joint_models(model.A[:6, :6], model.B[:6])


def test_zeros_poles_and_preview(zp):
    # §3: each joint's ZOH model has one sampling zero outside the unit circle
    unstable = [dz.unstable_zeros for dz in zp.designs]
    np.testing.assert_allclose(np.real(np.concatenate(unstable)), [-4.780, -4.449], atol=2e-3)
    for dz in zp.designs:
        assert dz.d == 1 and dz.s == 1 and dz.preview == 2          # 2 samples = 4 ms of preview
        assert np.all(np.abs(dz.zeros[np.abs(dz.zeros) < 1]) < 0.41)  # cancelled: ≈ 0.28/0.40, −0.38/−0.34
        assert np.isclose(np.max(np.abs(dz.poles)), 1.0, atol=1e-12)   # the free link angle
    assert zp.preview == 2 and zp.dropped_preinput == 0.0


@pytest.mark.parametrize("radius", [1.0, 0.3])
def test_zero_phase_and_predicted_gain(model, traj, radius):
    """ZPETC in series with the ZOH model: phase 0, gain |B^u(e^{jω})|²/B^u(1)² at every ω."""
    zp = ZpetcFeedforward(model.A, model.B, TS, traj, TF, radius=radius)
    for dz, (A, B, C) in zip(zp.designs, zp.joint_models):
        H = _siso_response(A, B, C, OMEGA) * dz.response(OMEGA)
        zu = dz.unstable_zeros
        formula = np.prod([np.abs(1 - z * np.exp(-1j * OMEGA)) ** 2 / (1 - z) ** 2 for z in zu], axis=0).real
        np.testing.assert_allclose(dz.predicted_gain(OMEGA), formula, rtol=1e-12)
        # measured: |phase| ≤ 1.8e-12 rad, relative gain error ≤ 3.8e-12 (both radii, both joints)
        assert np.abs(np.angle(H)).max() < 1e-10
        np.testing.assert_allclose(H.real, formula, rtol=1e-10)
        assert formula[0] == pytest.approx(1.0, abs=1e-6)          # unit DC gain
    if radius == 1.0:
        # one zero at ≈ −4.78: gain 1 − 2|z|(1 − cos ω)/(1 + |z|)² falls to 0.43 near Nyquist
        np.testing.assert_allclose(zp.designs[0].predicted_gain(OMEGA[[3, 6]]), [0.965, 0.4306], atol=1e-3)
    else:
        assert [dz.s for dz in zp.designs] == [2, 3]               # |z| ≥ 0.3: −0.38 (and 0.40) kept too


def test_time_domain_on_siso_model(zp, traj):
    """The table on each decoupled ZOH model gives y(k) = (b y_d(k−1) + (1+b²) y_d(k) + b y_d(k+1))/(1+b)²."""
    K = len(zp.u_table)
    yd = traj.evaluate(np.arange(-1, K + 1) * TS, 0)[0]
    for i, (dz, (A, B, C)) in enumerate(zip(zp.designs, zp.joint_models)):
        As, Bs = discretize(A, B, TS)
        x, y = np.zeros(4), []
        for k in range(K):
            y.append((C @ x)[0])
            x = As @ x + Bs[:, 0] * zp.u_table[k, i]
        b = -dz.unstable_zeros[0].real
        expected = (b * yd[:-2, i] + (1 + b * b) * yd[1:-1, i] + b * yd[2:, i]) / (1 + b) ** 2
        # measured 4.8e-12 (joint 1), 2.5e-13 (joint 2), flat after the move: no drift, since the
        # pole at z = 1 is applied as an exact difference (u = 0 exactly at rest)
        np.testing.assert_allclose(y, expected[:K], rtol=0, atol=2e-11)
        assert np.abs(zp.u_table[-50:, i]).max() < 1e-100   # the 1/B^a transient decays to nothing


def test_events_release_the_table(zp):
    sim = Simulator(zp)
    sim.Initialize()
    ctx = sim.get_context()
    for k in range(0, 600, 7):
        sim.AdvanceTo((k + 0.5) * TS)
        np.testing.assert_array_equal(zp.GetOutputPort("feedforward_torque").Eval(ctx), zp.u_table[k])
        np.testing.assert_array_equal(zp.GetOutputPort("reference_state").Eval(ctx), zp.x_r[k])
    np.testing.assert_array_equal(zp.GetOutputPort("known_response").Eval(ctx), np.zeros(8))
    assert (zp.N, zp.T_l, zp.compensation) == (1, TS, None) and np.isnan(zp.cond_Bl)


def test_validation_and_preview_warning(model, traj):
    for change, pattern in [(dict(radius=0.0), "radius"), (dict(radius=1.5), "radius"),
                            (dict(radius=True), "radius"), (dict(T_s=-1.0), "T_s"),
                            (dict(t_final=1.0), "t_final >= 1.1"), (dict(reference="x"), "reference")]:
        args = dict(A_c=model.A, B_c=model.B, T_s=TS, trajectory=traj, t_final=TF)
        args.update(change)
        with pytest.raises(UserInputError, match=pattern):
            ZpetcFeedforward(**args)
    with pytest.warns(RuntimeWarning, match="preview"):               # move starting at t = 0
        zp = ZpetcFeedforward(model.A, model.B, TS, rest_to_rest([0, 0], [1, 0.5], 0.0, 1.0), TF)
    assert zp.dropped_preinput > 0


# --- multirate vs single-rate on the nominal linear plant -----------------------------------
def _simulate(ff, A, B, t_final=TF):
    """ff → Drake LinearSystem (like the ptc_linear scenario), started on x_r(0); RK5, 1e-12."""
    n, m = B.shape
    b = DiagramBuilder()
    b.AddSystem(ff)
    plant = b.AddSystem(LinearSystem(A, B, np.eye(n), np.zeros((n, m))))
    b.Connect(ff.GetOutputPort("feedforward_torque"), plant.get_input_port())
    logger = LogVectorOutput(plant.get_output_port(), b, publish_period=TS)
    sim = Simulator(b.Build())
    ctx = sim.get_mutable_context()
    plant.GetMyMutableContextFromRoot(ctx).SetContinuousState(ff.x_r[0])
    ResetIntegratorFromFlags(sim, "runge_kutta5", TS).set_target_accuracy(1e-12)
    sim.Initialize()
    sim.AdvanceTo(t_final)
    log = logger.FindLog(ctx)
    return log.sample_times(), log.data().T


def _frame_errors(t, X, traj):
    e = np.abs(X[:, 2:4] - traj.evaluate(t, 0)[0])
    frames = np.isclose(np.mod(t + 1e-12, N * TS), 0, atol=1e-9)
    return e[frames].max(axis=0)


def test_multirate_beats_single_rate_baselines(model, traj, zp):
    """Feedforward alone, T_s = 2 ms, flagship move, max |q_d − q| at frame instants i T_l over 2 s.

    measured [joint 1, joint 2] rad: multirate 6e-14, 3e-14; sampled inverse 2.20e-3, 1.10e-3;
    with the half-sample advance 1.10e-5, 2.90e-6; ZPETC 1.31e-2, 9.03e-2 on the coupled plant,
    4.30e-6, 2.25e-6 on the decoupled plant it is designed for (so the coupling through
    M(q*) costs ≈ 3000× / 40000×; what is left is the ZPETC gain error ≈ 0.14 ω² y_d).
    """
    A, B = model.A, model.B
    results = {}
    for name, ff in [("multirate", MultirateFeedforward(A, B, TS, N, traj, TF)),
                     ("sampled", SampledInverseFeedforward(A, B, TS, traj, TF)),
                     ("advanced", SampledInverseFeedforward(A, B, TS, traj, TF, advance=0.5)),
                     ("zpetc", zp)]:
        results[name] = _frame_errors(*_simulate(ff, A, B), traj)
    # ZPETC on the plant it assumes: the decoupled joints (M replaced by diag M)
    Ad, Bd = np.zeros_like(A), np.zeros_like(B)
    for i, (Ai, Bi, _) in enumerate(zp.joint_models):
        idx = [i, 2 + i, 4 + i, 6 + i]
        Ad[np.ix_(idx, idx)], Bd[idx, i] = Ai, Bi[:, 0]
    zp2 = ZpetcFeedforward(A, B, TS, traj, TF)                 # a system belongs to one diagram
    results["zpetc_decoupled"] = _frame_errors(*_simulate(zp2, Ad, Bd), traj)
    measured = dict(multirate=[6e-14, 3e-14], sampled=[2.20e-3, 1.10e-3], advanced=[1.10e-5, 2.90e-6],
                    zpetc=[1.31e-2, 9.03e-2], zpetc_decoupled=[4.30e-6, 2.25e-6])
    assert results["multirate"].max() < 1e-12
    for name in ("sampled", "advanced", "zpetc", "zpetc_decoupled"):
        np.testing.assert_allclose(results[name], measured[name], rtol=0.02)
        assert results[name].min() > 1e5 * results["multirate"].max()     # orders of magnitude
