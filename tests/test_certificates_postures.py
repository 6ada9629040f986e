"""The certificates are judged at every posture where the reference rests, with the gravity
stiffness under gravity (DESIGN §7.3)."""

import warnings

import numpy as np
import pytest

from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.wiring import controllers as ctl
from multirate_arm.diagrams.wiring.scenario_builders import build_scenario
from multirate_arm.systems.models import loop_certificates as lc
from multirate_arm.systems.models.linear_model import analytic_linear_model

from test_urdf_config import SEVEN, readme_arm_toml


def closed_form_gravity_stiffness(params, q) -> np.ndarray:
    """∂G/∂q of §1's G(q) = g [(m1 lc1 + m2 l1) cos q1 + m2 lc2 cos(q1 + q2), m2 lc2 cos(q1 + q2)]."""
    g = 9.81
    (m1, m2), (lc1, lc2), l1 = params.link_mass, params.link_com, params.link_length[0]
    s1, s12 = np.sin(q[0]), np.sin(q[0] + q[1])
    a, b = (m1 * lc1 + m2 * l1) * s1, m2 * lc2 * s12
    return -g * np.array([[a + b, b], [b, b]])


def _build(scenario, *sets, config_file=None):
    config = load_config(scenario, config_file, list(sets))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        built = build_scenario(config)
    return config, built, [str(w.message) for w in caught]


def postures_of(*sets):
    config = load_config("mr_ff_observer", None, list(sets))
    return [p.tolist() for p in ctl.rest_postures(config, ctl.controller_model(config), ctl.make_trajectory(config))]


def test_the_rest_postures_are_where_the_reference_stops():
    """One posture per window where the rest design's test holds, at its slowest sample: also a
    waypoint stop between two samples (0.142 s is 0.14200000000000002 on the 2 ms grid, where the
    reference's rate is 1e-48, not 0) and moves of the joints at different times."""
    assert postures_of() == [[0, 0], [1, 0.5]]
    waypoints = "trajectory.waypoints=[[0.0, 0.0], [0.5, 0.2], [1.0, 0.5]]"
    assert postures_of(waypoints, "trajectory.waypoint_times=[0.1, 0.6, 1.2]") == [[0, 0], [0.5, 0.2], [1, 0.5]]
    off_grid = postures_of(waypoints, "trajectory.waypoint_times=[0.1, 0.142, 1.2]")
    np.testing.assert_allclose(off_grid, [[0, 0], [0.5, 0.2], [1, 0.5]], rtol=0, atol=1e-12)
    assert postures_of("trajectory.t_start=[0.1, 1.2]", "trajectory.duration=[0.5, 0.5]") == \
        [[0, 0], [1, 0], [1, 0.5]]


def test_a_postures_model_carries_m_of_q_and_the_closed_form_gravity_stiffness():
    """On the shipped two-link arm under gravity, the model at q is §1's closed-form §3 model at
    q2 with −M(q)⁻¹ ∂G/∂q on the link-acceleration rows (central differences of Drake's G against
    the differentiated closed form: 1e-7 relative)."""
    config = load_config("mr_ff_observer", None, ["plant.gravity=true"])
    model = ctl.controller_model(config)
    q = np.array([1.0, 0.5])
    posed, at_q = ctl.posture_model(config, model, q)
    assert posed.model.q_star == (1.0, 0.5) and posed.sim.q0 == (1.0, 0.5)
    dG = closed_form_gravity_stiffness(model.params, q)
    np.testing.assert_allclose(at_q.gravity_stiffness, dG, rtol=1e-7, atol=1e-7)
    expected = analytic_linear_model(model.params, 0.5).A.copy()
    expected[6:, 2:4] -= np.linalg.solve(at_q.M0, dG)
    np.testing.assert_allclose(at_q.linear.A, expected, rtol=1e-9, atol=1e-9)
    # the held arms' models made from it carry the same term
    stuck = ctl.rest_linear_model(posed, at_q, lc.stuck_parameters(model.params))
    np.testing.assert_allclose(stuck.A[6:, 2:4], expected[6:, 2:4], rtol=1e-9, atol=1e-9)


def test_the_gravity_stiffness_term_is_drakes_plant_linearized_at_its_wound_equilibrium():
    """Sign and place of the term, against the simulated MultibodyPlant itself: at the wound-spring
    rest state at q = [1, 0.5] (K(φ − q) = G(q)), central differences of Drake's link
    accelerations q'' = φ'' + δ'' in the link angles q (φ held) are the §3 model's A[q'', q]
    block with −M⁻¹ ∂G/∂q (with M(q) − M's variation multiplying the zero net static force);
    1e-6 relative: the differences' rounding."""
    from multirate_arm.systems.plant.arm_plant import add_arm_plant

    config = load_config("mr_ff_observer", None, ["plant.gravity=true"])
    model = ctl.controller_model(config)
    q = np.array([1.0, 0.5])
    _, at_q = ctl.posture_model(config, model, q)
    from multirate_arm.systems.feedback.passivity_controller import RigidArmModel

    plant, idx = add_arm_plant(None, model.params)
    context = plant.CreateDefaultContext()
    phi = q + RigidArmModel(model.params).gravity(q) / np.asarray(model.params.vector("k"))

    def link_accelerations(links):
        x = np.concatenate([phi, links, np.zeros(2), np.zeros(2)])
        plant.SetPositionsAndVelocities(context, idx.drake_state(x))
        xdot = idx.link_side_map() @ plant.EvalTimeDerivatives(context).CopyToVector()
        return xdot[6:8]

    np.testing.assert_allclose(link_accelerations(q), 0.0, atol=1e-9)   # at rest there
    h = 1e-6
    block = np.column_stack([(link_accelerations(q + h * e) - link_accelerations(q - h * e)) / (2 * h)
                             for e in np.eye(2)])
    np.testing.assert_allclose(at_q.linear.A[6:, 2:4], block, rtol=1e-6)


def test_the_flagships_free_certificate_is_the_worst_of_its_rest_postures_under_gravity():
    """metrics' closed_loop_spectral_radius_free is the largest over the start and the end of the
    move of ρ of the moving design's loop on §1's closed-form model there with the closed-form
    gravity stiffness (an independent plant; 1e-12: the same eigenvalue problem)."""
    config, built, _ = _build("mr_ff_observer", "plant.gravity=true")
    model = ctl.controller_model(config)
    observer, servo = built.controllers["disturbance_observer"], built.controllers["lqr_servo"]
    moving, _ = ctl.loop_compensators(config, model, observer, servo, "lqr")
    radii = []
    for q in ([0.0, 0.0], [1.0, 0.5]):
        lin = analytic_linear_model(model.params, q[1])
        A = lin.A.copy()
        A[6:, 2:4] -= np.linalg.solve(ctl.link_mass_matrix(model.params, q),
                                      closed_form_gravity_stiffness(model.params, np.array(q)))
        plant = type(lin)(A, lin.B, lin.C, lin.E)
        radii.append(lc.spectral_radius(lc.closed_loop_matrix(*lc.plant_pair(plant, config.timing.Ts), moving)))
    assert built.facts["certificate_postures_rad"] == [[0.0, 0.0], [1.0, 0.5]]
    assert built.facts["closed_loop_spectral_radius_free"] == pytest.approx(max(radii), abs=1e-12)
    # measured: 0.977934 at the start, 0.977894 at the end, where gravity's ∂G/∂q = [[−21.4, −4.9],
    # [−4.9, −4.9]] N m/rad softens the links (without gravity the end gives 0.977936)
    assert radii == pytest.approx([0.977934, 0.977894], abs=2e-6)


def test_the_seven_joint_arm_is_judged_at_the_end_of_its_move_and_a_failure_names_the_posture(tmp_path):
    """The README's 7-joint arm: joint 1's inertia grows from 0.054 to 2.0 kg m² over the move. The
    moving design (made at q* = 0) closes ρ_free = 0.9691 on the upright start and 0.9954 at the
    end (measured): the reported figure is the end's. Designed at the end instead, the loop fails
    at the start (ρ_free 1.0086, ρ_stuck 1.0004) and the warning says where."""
    (tmp_path / "tests" / "data").mkdir(parents=True)
    (tmp_path / "tests" / "data" / "seven_joint_arm.urdf").write_text(SEVEN.read_text())
    path = tmp_path / "my_arm.toml"
    path.write_text(readme_arm_toml())
    config, built, said = _build("mr_ff_observer", config_file=str(path))
    end = [float(v) for v in np.add(config.sim.q0, config.trajectory.amplitude)]
    assert built.facts["certificate_postures_rad"] == [list(config.sim.q0), end]
    model = ctl.controller_model(config)
    observer, servo = built.controllers["disturbance_observer"], built.controllers["lqr_servo"]
    at_start = ctl.loop_certificates(config, model, observer, servo, "lqr", built.rest, [np.zeros(7)])
    free = built.facts["closed_loop_spectral_radius_free"]
    assert free == pytest.approx(0.9954, abs=1e-3) and at_start["closed_loop_spectral_radius_free"] < free - 0.02
    assert not any("not certified" in line for line in said)
    _, _, said = _build("mr_ff_observer", f"model.q_star={end}", config_file=str(path))
    failed = [line for line in said if "not certified" in line]
    assert len(failed) == 1 and "closed_loop_spectral_radius_free = 1.00" in failed[0]
    assert "closed_loop_spectral_radius_free = 1.0086 at q = [0, 0, 0, 0, 0, 0, 0]" in failed[0]


def test_analyze_gives_the_certificates_worst_postures_beside_its_loops_at_q_star():
    """analyze closes its loops at model.q_star; analysis.json and its summary also give
    metrics.json's figures (the worst over the rest postures) and the posture of each."""
    from multirate_arm.diagrams.studies.analysis import analyze_config, summary_lines

    config, built, _ = _build("mr_ff_observer")
    info, _ = analyze_config(config, built)
    assert info["plant_linearized_at_q"] == [0.0, 0.0]
    assert info["certificate_postures_rad"] == [[0.0, 0.0], [1.0, 0.5]]
    assert info["certificate_worst_posture_rad"]["closed_loop_spectral_radius_free"] == [1.0, 0.5]
    # the LQR compensator's own radius is the same at every posture: no posture is named for it
    assert "controller_spectral_radius" not in info["certificate_worst_posture_rad"]
    assert info["certificates"]["closed_loop_spectral_radius_free"] == built.facts["closed_loop_spectral_radius_free"]
    # the free plant at q* is the start's figure, metrics.json's the end's (0.977934 / 0.977936)
    assert info["plants"]["free"]["spectral_radius"] < info["certificates"]["closed_loop_spectral_radius_free"]
    line = summary_lines(info)[-1]
    assert line.startswith("  these plants are at model.q_star = [0, 0]; the run's certificates")
    assert f"free {built.facts['closed_loop_spectral_radius_free']:.6f} at q = [1, 0.5]" in line
