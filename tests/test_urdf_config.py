"""Any arm from its URDF through the configuration and the command line (DESIGN §10, issue 14).

A 7-joint serial arm (``tests/data/seven_joint_arm.urdf``, rigid, with effort limits) and a
1-joint arm are configured by TOML files naming the URDF and per-joint values, as a user would.
"""

import csv
import json
import math
import re
import warnings
import tomllib
from pathlib import Path

import numpy as np
import pytest

from multirate_arm.diagrams import config as cfg
from multirate_arm.diagrams.cli import main
from multirate_arm.diagrams.wiring.controllers import controller_model
from multirate_arm.systems.models.rigid_body_model import RigidBodyModel
from multirate_arm.systems.plant.parameters import ArmParameters, mass_matrix_table1

DATA = Path(__file__).parent / "data"
SEVEN = DATA / "seven_joint_arm.urdf"
ONE = DATA / "one_joint_arm.urdf"
TABLE1 = DATA / "table1_arm.urdf"
EFFORT = [320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0]   # the URDF's effort limits

SEVEN_TOML = """
[plant]
urdf = "{urdf}"
Im = [1.4e-4, 1.4e-4, 8e-5, 8e-5, 5e-5, 3e-5, 3e-5]
n = [160, 160, 160, 160, 100, 160, 160]
k = [2e4, 2e4, 1e4, 1e4, 5e3, 3e3, 3e3]
Dm = [10, 10, 5, 5, 3, 2, 2]
dn = [10, 10, 5, 5, 3, 2, 2]
Dr = [5, 5, 3, 3, 2, 1, 1]
DmC = [5, 5, 3, 3, 2, 1, 1]
DrC = [5, 5, 3, 3, 2, 1, 1]
{plant_extra}
[trajectory]
amplitude = [0.5, 0.4, 0.3, 0.3, 0.3, 0.3, 0.3]
{extra}
"""


def write_toml(tmp_path, urdf=SEVEN, plant_extra="", extra="", name="my_arm.toml") -> str:
    path = tmp_path / name
    path.write_text(SEVEN_TOML.format(urdf=urdf, plant_extra=plant_extra, extra=extra))
    return str(path)


def read_log(folder) -> dict:
    rows = list(csv.DictReader(open(Path(folder) / "log.csv")))
    return {key: np.array([float(r[key]) for r in rows]) for key in rows[0]}


def test_ptc_linear_on_the_seven_joint_arm_is_exact_at_frames(tmp_path):
    """PTC on the nominal linear plant of the URDF's §3 model: zero error at the frames up to
    rounding amplified by cond(B_l) (~1e7 here): 1e-9 rad is the issue's acceptance bound."""
    out = tmp_path / "ptc"
    assert main(["simulate", "ptc_linear", "--config", write_toml(tmp_path), "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert len(metrics["joints"]) == 7
    for joint, m in metrics["joints"].items():
        assert m["max_error_frames_rad"] <= 1e-9, joint
    # the move happened: the error is small relative to a real reference, not a still arm
    log = read_log(out)
    assert np.max(np.abs(log["q1"])) > 0.49


def test_open_loop_under_gravity_holds_still_at_equilibrium(tmp_path):
    """Started at the gravity equilibrium (springs wound K(φ0 − q0) = G(q0)) with the holding
    torque G(q0) as command, friction off: the arm stays at rest (|q̇|, |φ̇| < 1e-9 rad/s over 1 s)."""
    q0 = [0.3, 0.5, -0.2, -1.0, 0.4, 0.6, 0.1]
    toml = write_toml(tmp_path, plant_extra="gravity = true\nfriction = false",
                      extra=f"[sim]\nq0 = {q0}\nt_final = 1.0\n[input]\ntorque = 0.0")
    out = tmp_path / "hold"
    assert main(["simulate", "open_loop", "--config", toml, "--out", str(out)]) == 0
    log = read_log(out)
    assert log["t"][-1] == pytest.approx(1.0)
    rates = np.concatenate([log[f"{p}{i}"] for p in ("dq", "dphi") for i in range(1, 8)])
    assert np.max(np.abs(rates)) < 1e-9
    # the command is G(q0) of an independent MultibodyPlant of the rigid URDF
    config = cfg.load_config("open_loop", toml)
    G = RigidBodyModel(cfg.flexible_arm(config)).gravity(q0)
    assert np.max(np.abs(G)) > 10      # gravity does load the joints
    tau = np.array([log[f"tau{i}"][0] for i in range(1, 8)])
    np.testing.assert_allclose(tau, G, rtol=1e-9, atol=1e-9)
    phi0 = np.array([log[f"phi{i}"][0] for i in range(1, 8)])
    np.testing.assert_allclose(phi0 - np.array(q0), G / np.array(config.plant.k), rtol=1e-9, atol=1e-15)


def test_effort_limits_are_the_saturation_and_tau_logs_what_the_plant_received(tmp_path):
    toml = write_toml(tmp_path, extra="[sim]\nt_final = 0.02\n[input]\ntorque = [0, 0, 0, 0, 0, 0, 100.0]")
    config = cfg.load_config("open_loop", toml)
    assert cfg.arm_parameters(config).torque_limit == tuple(EFFORT)
    override = cfg.load_config("open_loop", toml, ["plant.torque_limit=50.0"])
    assert cfg.arm_parameters(override).torque_limit == (50.0,) * 7
    out = tmp_path / "sat"
    assert main(["simulate", "open_loop", "--config", toml, "--out", str(out)]) == 0
    log = read_log(out)
    np.testing.assert_array_equal(log["tau7"], 40.0)          # 100 N m commanded, 40 N m applied
    np.testing.assert_array_equal(log["tau1"], 0.0)


def test_a_command_beyond_100_times_the_limit_is_a_divergence(tmp_path, capsys):
    toml = write_toml(tmp_path, extra="[sim]\nt_final = 0.02\n[input]\ntorque = [0, 0, 0, 0, 0, 0, 4001.0]")
    assert main(["simulate", "open_loop", "--config", toml, "--out", str(tmp_path / "div")]) == 3
    assert "commanded torque tau7 = 4e+03 N m exceeds 100 x its limit 40 N m" in capsys.readouterr().err
    ok = write_toml(tmp_path, extra="[sim]\nt_final = 0.02\n[input]\ntorque = [0, 0, 0, 0, 0, 0, 3999.0]",
                    name="ok.toml")
    assert main(["simulate", "open_loop", "--config", ok, "--out", str(tmp_path / "ok")]) == 0


def test_controllers_model_comes_from_the_urdf(tmp_path):
    """M(q*) of the controllers is the URDF plant's; on the Table 1 rigid URDF it equals §1's
    closed form (independent), and a model.* value perturbs only the model."""
    values = {f: getattr(ArmParameters(), f) for f in ("Im", "n", "Dm", "Dr", "DmC", "DrC", "k", "dn")}
    lines = "\n".join(f"{k} = {list(v)}" for k, v in values.items())
    path = tmp_path / "table1.toml"
    path.write_text(f'[plant]\nurdf = "{TABLE1}"\n{lines}\n[model]\nq_star = [0.0, 0.7]\n')
    config = cfg.load_config("mr_ff_observer", str(path))
    model = controller_model(config)
    assert model.rigid is not None
    np.testing.assert_allclose(model.M0, mass_matrix_table1(ArmParameters(), 0.7), atol=1e-12, rtol=0)
    perturbed = controller_model(cfg.load_config("mr_ff_observer", str(path), ["model.k=[9000.0, 2700.0]"]))
    assert perturbed.params.k == (9000.0, 2700.0) and cfg.arm_parameters(config).k == (10000.0, 3000.0)
    nj = 2
    # A[motor rows, φ] = −K/J_m: the perturbed stiffness is in the model
    np.testing.assert_allclose(-np.diag(perturbed.linear.A[2 * nj:3 * nj, :nj]) * ArmParameters().Jm,
                               [9000.0, 2700.0], rtol=1e-12)


def test_locked_positions_table_base_pose_and_gravity_direction(tmp_path):
    """joint_7 welded at 0.5 rad ({joint = value} inline table): 6 controlled joints. Gravity
    along world −z: joint_1 of the z-up arm has a vertical axis and carries no gravity torque;
    base_pose rolled by π/2 makes it horizontal, and it then does."""
    six = "\n".join(line for line in SEVEN_TOML.splitlines() if not line.startswith(("Im", "n ", "k ", "D", "dn")))
    path = tmp_path / "six.toml"
    path.write_text(six.format(urdf=SEVEN, plant_extra='Im = 1e-4\nn = 160\nk = 1e4\nDm = 1\nDr = 1\nDmC = 0\n'
                               'DrC = 0\ndn = 1\njoints = ["joint_1", "joint_2", "joint_3", "joint_4", '
                               '"joint_5", "joint_6"]\nlocked_positions = {joint_7 = 0.5}\ngravity = true',
                               extra="").replace("0.3, 0.3, 0.3, 0.3, 0.3]", "0.3, 0.3, 0.3, 0.3]"))
    config = cfg.load_config("ptc_linear", str(path))
    assert config.num_joints == 6 and config.plant.locked_positions == (("joint_7", 0.5),)
    arm = cfg.flexible_arm(config)
    assert arm.joints == tuple(f"joint_{i}" for i in range(1, 7))
    q = np.random.default_rng(3).uniform(-1, 1, 6)
    assert abs(RigidBodyModel(arm).gravity(q)[0]) < 1e-12
    rolled = cfg.flexible_arm(cfg.load_config("ptc_linear", str(path),
                                              [f"plant.base_pose=[0, 0, 0, {math.pi / 2}, 0, 0]"]))
    assert abs(RigidBodyModel(rolled).gravity(q)[0]) > 1.0


@pytest.mark.parametrize("extra, sets, message", [
    ("", ['plant.urdf="/nonexistent/arm.urdf"'], "plant.urdf = '/nonexistent/arm.urdf': no such file"),
    ("", ['plant.joints=["joint_9"]'], "plant.joints: no joint named 'joint_9' in the URDF"),
    ("", ['plant.joints=["flange_joint"]'], "plant.joints: joint 'flange_joint' is fixed, not revolute"),
    ("", ["plant.Im=[1e-4, 1e-4, 1e-4]"],
     "plant.Im has 3 values; it needs 7 (one per joint of plant.urdf: joint_1, joint_2, joint_3, joint_4, "
     "joint_5, joint_6, joint_7)"),
    ("", ["plant.k=[2e4, 2e4, 1e4, 1e4, 5e3, 3e3, -3e3]"], "plant.k = [20000.0, 20000.0, 10000.0, 10000.0, "
                                                           "5000.0, 3000.0, -3000.0]: every value must be > 0"),
    ("", ["plant.Im=0.0"], "plant.Im = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]: every value must be > 0"),
    ("", ["plant.base_pose=[0, 0, 1]"], "plant.base_pose = [0, 0, 1]: must be 6 finite numbers"),
    ("", ['plant.locked_positions=[["joint_1", 0.1]]'],
     "plant.locked_positions: joint 'joint_1' is controlled (plant.joints); only the other joints can be locked"),
    # the URDF's position limits (joint_1 ±2.96, joint_2 ±2.09, joint_7 ±3.05 rad)
    ("", ["trajectory.amplitude=[3.5, 0.4, 0.3, 0.3, 0.3, 0.3, 0.3]", "disturbance.torque=0.0"],
     "trajectory.amplitude: the reference takes joint 1 ('joint_1') to 3.5 rad at t = 1.1 s, beyond its URDF "
     "limits [-2.96, 2.96] rad; a move must stay within them"),
    ("", ["trajectory.waypoints=[[0, 0, 0, 0, 0, 0, 0], [0, -2.5, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0]]",
          "trajectory.waypoint_times=[0.1, 0.6, 1.1]", "disturbance.torque=0.0"],
     "trajectory.waypoints: the reference takes joint 2 ('joint_2') to -2.5 rad at t = 0.6 s, beyond its URDF "
     "limits [-2.09, 2.09] rad"),
    ("", ["sim.q0=[0, 0, 0, 0, 0, 0, 3.1]", "disturbance.torque=0.0"],
     "sim.q0 = [0, 0, 0, 0, 0, 0, 3.1]: joint 7 ('joint_7') at 3.1 rad is beyond its URDF limits [-3.05, 3.05] rad"),
    ("", ["model.q_star=[0, 2.5, 0, 0, 0, 0, 0]", "disturbance.torque=0.0"],
     "model.q_star = [0, 2.5, 0, 0, 0, 0, 0]: joint 2 ('joint_2') at 2.5 rad is beyond its URDF limits "
     "[-2.09, 2.09] rad"),
    ("", ['plant.joints=["joint_1", "joint_2"]', "plant.Im=1e-4", "plant.n=160", "plant.k=1e4", "plant.Dm=1",
          "plant.dn=1", "plant.Dr=1", "plant.DmC=1", "plant.DrC=1", "trajectory.amplitude=[0.5, 0.4]",
          "plant.locked_positions={joint_3 = 3.5}"],
     "plant.locked_positions.joint_3 = 3.5: beyond the joint's URDF limits [-2.96, 2.96]"),
    ("", ['plant.joints=["joint_1", "joint_2"]', "plant.Im=1e-4", "plant.n=160", "plant.k=1e4", "plant.Dm=1",
          "plant.dn=1", "plant.Dr=1", "plant.DmC=1", "plant.DrC=1", "trajectory.amplitude=[0.5, 0.4]",
          "plant.locked_positions={joint_9 = 0.1}"],
     "plant.locked_positions: no joint named 'joint_9' in the URDF; the joints it can lock (not fixed, not in "
     "plant.joints) are joint_3, joint_4, joint_5, joint_6, joint_7"),
    ("", ['plant.joints=["joint_1", "joint_2"]'],
     "plant.Im has 7 values; it needs 2 (one per joint in plant.joints: joint_1, joint_2)"),
])
def test_bad_input_is_one_line_exit_2_nothing_written(tmp_path, capsys, extra, sets, message):
    out = tmp_path / "out"
    args = ["simulate", "mr_ff_observer", "--config", write_toml(tmp_path, extra=extra), "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and "Traceback" not in err
    assert not out.exists()


def test_a_reference_at_a_limit_passes_and_one_faster_than_the_velocity_limits_is_warned(tmp_path):
    """The reference's extremes are its rest points (each segment's profile is monotonic), so a move
    ending exactly at joint_2's limit 2.09 rad builds; its speed peaks mid-segment at
    |Δ| max p' / T (septic: 35/16), warned against the URDF's velocity limits, joints named."""
    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario

    toml = write_toml(tmp_path, extra="[disturbance]\ntorque = 0.0")
    fast = cfg.load_config("ff_only", toml, ["trajectory.duration=0.3", "sim.t_final=0.5"])
    with pytest.warns(RuntimeWarning) as record:
        build_scenario(fast)
    (text,) = [str(w.message) for w in record if "velocity limits" in str(w.message)]
    peak = 35 / 16 * 0.5 / 0.3   # joint 1: 0.5 rad in 0.3 s
    assert text.startswith(f"the reference (trajectory.amplitude, duration) is faster than the URDF's velocity "
                           f"limits: joint_1 {peak:.3g} > 1.48, ")
    assert "rad/s at t = 0.25 s;" in text and "a longer trajectory.duration fits" in text
    assert "joint_5" not in text   # 0.3 rad in 0.3 s: 2.19 rad/s, within its 2.27
    at_limit = cfg.load_config("ff_only", toml, ["trajectory.amplitude=[0.5, 2.09, 0.3, 0.3, 0.3, 0.3, 0.3]",
                                                 "trajectory.duration=3.5", "sim.t_final=3.7"])
    with warnings.catch_warnings(record=True) as record:
        warnings.simplefilter("always")
        build_scenario(at_limit)   # 2.09 rad in 3.5 s peaks at 1.306 rad/s: within the limits
    assert not [w for w in record if "URDF" in str(w.message)]


def test_open_loop_refuses_a_start_beyond_the_urdfs_limits(tmp_path, capsys):
    """open_loop has no reference: its sim.q0 is checked on its own (one line, exit 2, nothing written)."""
    out = tmp_path / "out"
    toml = write_toml(tmp_path, extra="[disturbance]\ntorque = 0.0\n[input]\ntorque = 0.0")
    assert main(["simulate", "open_loop", "--config", toml, "--set", "sim.q0=[0, 0, 0, -2.1, 0, 0, 0]",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("sim.q0 = [0, 0, 0, -2.1, 0, 0, 0]: joint 4 ('joint_4') at -2.1 rad is beyond its URDF "
                        "limits [-2.09, 2.09] rad") and "\n" not in err
    assert not out.exists()


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.replace("<robot", "<rob", 1), "not a URDF"),
    (lambda t: t.replace("</robot>", '<link name="world"/><joint name="free" type="floating"><parent link="world"/>'
                                     '<child link="base_link"/></joint></robot>'), "is floating; the arm needs a fixed base"),
    (lambda t: t.replace('<mass value="', '<mass value="0" old="', 3), "has zero mass"),
])
def test_bad_urdf_files_are_one_line_errors(tmp_path, capsys, edit, message):
    bad = tmp_path / "bad.urdf"
    bad.write_text(edit(SEVEN.read_text()))
    out = tmp_path / "out"
    assert main(["simulate", "mr_ff_observer", "--config", write_toml(tmp_path, urdf=bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
    assert not out.exists()


def test_urdf_subcommand_writes_the_converted_arm(tmp_path, capsys):
    toml = write_toml(tmp_path)
    out = tmp_path / "flexible.urdf"
    assert main(["urdf", "ptc_linear", "--config", toml, "--out", str(out)]) == 0
    assert capsys.readouterr().out == f"{out}\n"
    config = cfg.load_config("ptc_linear", toml)
    text, converted = out.read_text(), cfg.flexible_arm(config).urdf
    # the converted arm, with one comment after the declaration naming what a URDF cannot hold
    declaration, note, rest = text.split("\n", 2)
    assert f"{declaration}\n{rest}" == converted
    assert note.startswith("<!-- multirate-arm: a URDF has no spring element") and note.endswith("-->")
    assert "k = [20000, 20000, 10000, 10000, 5000, 3000, 3000] N m/rad" in note and "DrC = [5, 5, 3, 3, 2, 1, 1]" in note
    assert len(re.findall(r'<joint name="motor_\d" type="revolute"', text)) == 7
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(0.0)
    Parser(plant).AddModels(str(out))          # still a URDF Drake reads
    plant.Finalize()
    assert plant.num_positions() == 14
    try:
        code = main(["urdf", "--help"])
    except SystemExit as done:      # argparse's own exit, if main lets it through
        code = done.code
    assert code == 0 and capsys.readouterr().out.startswith("usage: multirate-arm urdf")


def test_urdf_subcommand_refuses_to_overwrite_other_files(tmp_path, capsys):
    """--out must be a .urdf file other than plant.urdf or model.urdf (it overwrote the configuration file and
    any other file given as --out): one line, exit 2, the file untouched."""
    toml = write_toml(tmp_path)
    source = tmp_path / "arm.urdf"
    source.write_text(SEVEN.read_text())
    own = write_toml(tmp_path, urdf=source, name="own.toml")
    model = tmp_path / "model.urdf"
    model.write_text((DATA / "table1_arm.urdf").read_text())
    for config, out, message in ((toml, toml, "the flexible arm is written as a .urdf file"),
                                 (toml, tmp_path / "notes.txt", "the flexible arm is written as a .urdf file"),
                                 (own, source, "is plant.urdf, the URDF it is converted from"),
                                 (None, model, "is model.urdf, the controllers' model")):
        before = Path(out).read_bytes() if Path(out).exists() else None
        given = ["ptc_linear", "--config", str(config)] if config else ["mr_ff_observer", "--set", f'model.urdf="{model}"']
        assert main(["urdf", *given, "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1
        assert (Path(out).read_bytes() if Path(out).exists() else None) == before


def test_relative_urdf_path_is_relative_to_the_toml_file(tmp_path):
    (tmp_path / "arms").mkdir()
    (tmp_path / "arms" / "a.urdf").write_text(SEVEN.read_text())
    config = cfg.load_config("ptc_linear", write_toml(tmp_path, urdf="arms/a.urdf"))
    assert config.plant.urdf == str((tmp_path / "arms" / "a.urdf").resolve())


def test_a_relative_set_urdf_is_from_the_current_directory_and_saved_absolute(tmp_path, monkeypatch, capsys):
    """A run's config.toml reads paths relative to its own folder: a relative --set plant.urdf /
    model.urdf is saved as the absolute path, so that animate RUN and simulate RUN/config.toml work."""
    (tmp_path / "u").mkdir()
    (tmp_path / "u" / "a.urdf").write_text((DATA / "table1_arm.urdf").read_text())
    monkeypatch.chdir(tmp_path)
    sets = ["sim.t_final=0.3", "trajectory.duration=0.15", "disturbance.t_on=0.2", "trajectory.amplitude=0.05",
            "disturbance.torque=0", 'plant.urdf="u/a.urdf"', 'model.urdf="u/a.urdf"']
    argv = ["simulate", "ff_only", *(w for s in sets for w in ("--set", s))]
    assert main(argv + ["--out", "runs/a"]) == 0
    absolute = str((tmp_path / "u" / "a.urdf").resolve())
    saved = tomllib.loads((tmp_path / "runs" / "a" / "config.toml").read_text())
    assert saved["plant"]["urdf"] == saved["model"]["urdf"] == absolute
    capsys.readouterr()
    assert main(["config", *argv[1:]]) == 0
    assert f'urdf = "{absolute}"' in capsys.readouterr().out
    monkeypatch.chdir(tmp_path / "u")      # the saved configuration reads from another folder too
    assert main(["simulate", str(tmp_path / "runs" / "a" / "config.toml"), "--out", str(tmp_path / "b")]) == 0


ONE_TOML = """
[plant]
urdf = "{urdf}"
Im = 1e-4
n = 100
k = 5000.0
Dm = 2.0
dn = 2.0
Dr = 1.0
DmC = 0.0
DrC = 0.0
[trajectory]
amplitude = 0.5
[disturbance]
torque = 0.0
"""


@pytest.mark.parametrize("kind, bound", [("multirate", 1e-9), ("sampled_inverse", 1e-2), ("zpetc", 1e-2)])
def test_one_joint_arm_through_every_feedforward_kind(tmp_path, kind, bound):
    """Feedforward alone on the nominal linear plant of a 1-joint arm: PTC exact at frames
    (1e-9 rad); the single-rate baselines are not exact on the flexible arm (their error here
    is ~1e-3 rad on a 0.5 rad move): 1e-2 rad says that they run and track the move."""
    path = tmp_path / "one.toml"
    path.write_text(ONE_TOML.format(urdf=ONE))
    out = tmp_path / kind
    assert main(["simulate", "ptc_linear", "--config", str(path), "--out", str(out),
                 "--set", f'feedforward.kind="{kind}"', "--set", "sim.t_final=1.3"]) == 0
    joint = json.loads((out / "metrics.json").read_text())["joints"]["joint1"]
    assert joint["max_error_frames_rad"] <= bound
    assert np.max(np.abs(read_log(out)["q1"])) > 0.49


def test_the_automatic_schedule_of_a_closed_loop_takes_m_of_q_from_the_urdf(tmp_path, capsys):
    """The automatic schedule's model-error torques need M(q) along the path; for any arm but the
    generated two-link one they were refused with an internal message ("model_error_torques:
    give mass_matrix ..."), so `schedule` and `timing.schedule = "auto"` with feedback failed on
    every URDF arm. M(q) now comes from the URDF's model; checked against it here."""
    from multirate_arm.diagrams.wiring import scheduled
    from multirate_arm.systems.scheduling import schedule_design

    path = tmp_path / "one.toml"
    path.write_text(ONE_TOML.format(urdf=ONE).replace("DmC = 0.0", "DmC = 2.0").replace("DrC = 0.0", "DrC = 2.0"))
    config = cfg.load_config("mr_ff_observer", str(path), ['timing.candidates=[[0.001, 4], [0.002, 4]]'])
    seen = []
    original = schedule_design.model_error_torques

    def spy(params, trajectory, times, model_error=0.1, friction_error=0.1, mass_matrix=None):
        seen.append(mass_matrix)
        return original(params, trajectory, times, model_error, friction_error, mass_matrix)

    schedule_design.model_error_torques = spy
    try:
        design = scheduled.automatic_design(config)
    finally:
        schedule_design.model_error_torques = original
    model = controller_model(config)
    assert seen and all(m is not None for m in seen) and design.schedule.segments
    q = np.array([0.3])
    np.testing.assert_allclose(seen[0](q), model.rigid.mass_matrix(q), rtol=1e-12)
    out = tmp_path / "sched"
    assert main(["schedule", "mr_ff_observer", "--config", str(path), "--out", str(out),
                 "--set", "timing.candidates=[[0.001, 4], [0.002, 4]]"]) == 0
    assert (out / "schedule.json").exists()


def readme_arm_toml() -> str:
    text = (Path(__file__).parents[1] / "README.md").read_text(encoding="utf-8")
    section = text.split("## Your own arm", 1)[1]
    return section.split("```toml\n", 1)[1].split("```", 1)[0]


def test_the_seven_joint_flagship_from_python_is_the_commands_bit_for_bit(tmp_path, monkeypatch):
    """The command runs one BLAS thread (OPENBLAS_NUM_THREADS = 1 before numpy loads); a Python run
    builds and runs inside blas.one_blas_thread(). On the 7-joint arm the designs' last bits depend
    on the thread count (with only numpy's pool limited, 98 of 114 log columns differed, up to 2
    link counts): with numpy's and scipy's pools limited the two logs are the same."""
    import subprocess
    import sys

    from multirate_arm.diagrams.outputs.output import read_csv_columns
    from multirate_arm.diagrams.outputs.runner import simulate_config

    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    (tmp_path / "tests" / "data").mkdir(parents=True)
    (tmp_path / "tests" / "data" / "seven_joint_arm.urdf").write_text(SEVEN.read_text())
    path = tmp_path / "my_arm.toml"
    path.write_text(readme_arm_toml())
    out = tmp_path / "cli"
    subprocess.run([sys.executable, "-m", "multirate_arm.diagrams", "simulate", "mr_ff_observer", "--config",
                    str(path), "--set", "sim.t_final=1.2", "--out", str(out)], check=True, capture_output=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, result, _ = simulate_config(cfg.load_config("mr_ff_observer", str(path), ["sim.t_final=1.2"]))
    command = read_csv_columns(out / "log.csv")
    assert set(command) <= set(result.columns)
    for name, values in command.items():
        np.testing.assert_array_equal(result.columns[name], values, err_msg=name)


def test_readme_my_arm_toml_is_a_valid_seven_joint_configuration(tmp_path):
    (tmp_path / "tests" / "data").mkdir(parents=True)
    (tmp_path / "tests" / "data" / "seven_joint_arm.urdf").write_text(SEVEN.read_text())
    path = tmp_path / "my_arm.toml"
    path.write_text(readme_arm_toml())
    config = cfg.load_config("mr_ff_observer", str(path))
    assert config.num_joints == 7 and config.plant.gravity and len(config.disturbance.torque) == 7
    assert cfg.arm_parameters(config).torque_limit == tuple(EFFORT)


def test_config_of_a_urdf_arm_leaves_out_the_table1_keys_and_round_trips(tmp_path, capsys):
    """`multirate-arm config … --config my_arm.toml` printed the two-link arm's Table 1 keys
    (Mr1, R, l1, …), which this arm takes from its URDF and refuses when set; they are left out,
    and the printed text loads as the same configuration."""
    (tmp_path / "tests" / "data").mkdir(parents=True)
    (tmp_path / "tests" / "data" / "seven_joint_arm.urdf").write_text(SEVEN.read_text())
    path = tmp_path / "my_arm.toml"
    path.write_text(readme_arm_toml())
    assert main(["config", "mr_ff_observer", "--config", str(path)]) == 0
    printed = capsys.readouterr().out
    plant = tomllib.loads(printed)["plant"]
    assert not set(plant) & {"Mr1", "Mr2", "R", "l1", "lc1", "m1", "lc2"}
    assert {"Im", "k", "urdf", "joints"} <= set(plant)
    again = tmp_path / "printed.toml"
    again.write_text(printed)
    assert cfg.load_config("mr_ff_observer", str(again)).to_dict() == cfg.load_config("mr_ff_observer", str(path)).to_dict()
    assert main(["config", "mr_ff_observer"]) == 0   # the generated two-link arm keeps them
    assert "Mr1 = 2.21" in capsys.readouterr().out


def test_readme_my_arm_commands_build_as_written(tmp_path):
    """Every `multirate-arm simulate … --config my_arm.toml …` line of the README's own-arm section
    builds (the ptc_linear line failed: the linear plant has no disturbance input and my_arm.toml
    sets one)."""
    import shlex

    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario

    (tmp_path / "tests" / "data").mkdir(parents=True)
    (tmp_path / "tests" / "data" / "seven_joint_arm.urdf").write_text(SEVEN.read_text())
    path = tmp_path / "my_arm.toml"
    path.write_text(readme_arm_toml())
    section = (Path(__file__).parents[1] / "README.md").read_text(encoding="utf-8").split("## Your own arm", 1)[1]
    lines = [line.split("#", 1)[0].strip() for line in section.splitlines()
             if line.strip().startswith("multirate-arm simulate") and "--config my_arm.toml" in line]
    assert len(lines) == 3, lines
    for line in lines:
        words = shlex.split(line)[2:]
        scenario, sets = words[0], [words[k + 1] for k, w in enumerate(words) if w == "--set"]
        build_scenario(cfg.load_config(scenario, str(path), sets))


def test_integration_for_an_arm_from_its_urdf(tmp_path):
    """The 7-joint arm's stiffest mode (Coulomb slope DC/ε over the wrist) needs a fixed RK3
    step far below T_s/4: the automatic setting uses error control; the two-link flagship keeps
    fixed steps of T_s/4; a user's fixed step too coarse for the URDF arm warns. The linear plant
    has no friction law: its stiffest mode is the free model's (safe step 0.67 ms), so it keeps
    fixed steps of T_s/4 and is not warned about at 0.5 ms (it was, from the stuck mode). An implicit
    scheme at fixed steps gets sim.accuracy as its Newton tolerance (Drake's ApplySimulatorConfig
    leaves it NaN without error control)."""
    from multirate_arm.systems.models.integration_step import IntegrationStepWarning, choose_fixed_step
    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario
    from multirate_arm.diagrams.wiring.simulation import (integrator_step, make_simulator, simulator_config,
                                                         uses_error_control)

    full = ["sim.fixed_step=true", 'sim.plant="full"']
    config = cfg.load_config("ptc_linear", write_toml(tmp_path), full)
    arm = cfg.flexible_arm(config)
    choice = choose_fixed_step(arm.params, RigidBodyModel(arm).mass_matrix(np.zeros(7)), period=config.timing.Ts)
    assert choice.model == "stuck" and choice.step < config.timing.Ts / 4
    assert uses_error_control(config) and simulator_config(config).max_step_size == config.timing.Ts / 4
    flagship = cfg.load_config("mr_ff_observer")
    assert not uses_error_control(flagship) and simulator_config(flagship).max_step_size == flagship.timing.Ts / 4
    # the other schemes with an error estimate switch too (review: fixed RK5 took 15 µs steps), RK2 cannot
    for scheme in ("runge_kutta5", "bogacki_shampine3"):
        other = cfg.load_config("ptc_linear", write_toml(tmp_path), [*full, f'sim.integrator="{scheme}"'])
        assert uses_error_control(other) and simulator_config(other).max_step_size == other.timing.Ts / 4
    rk2 = cfg.load_config("ptc_linear", write_toml(tmp_path), [*full, 'sim.integrator="runge_kutta2"'])
    assert not uses_error_control(rk2) and simulator_config(rk2).max_step_size < 2e-5
    coarse = cfg.load_config("ptc_linear", write_toml(tmp_path), [*full, "sim.max_step=0.0005"])
    with pytest.warns(IntegrationStepWarning, match="sim.max_step = 0.0005 s is too coarse"):
        integrator_step(coarse)            # the check of build_scenario's validation
    with warnings.catch_warnings():        # once: the simulator's settings do not warn again
        warnings.simplefilter("error", IntegrationStepWarning)
        simulator_config(coarse)
        linear = cfg.load_config("ptc_linear", write_toml(tmp_path), ["sim.fixed_step=true"])
        assert not uses_error_control(linear) and simulator_config(linear).max_step_size == linear.timing.Ts / 4
        integrator_step(cfg.load_config("ptc_linear", write_toml(tmp_path), ["sim.fixed_step=true",
                                                                             "sim.max_step=0.0005"]))
    radau = cfg.load_config("ptc_linear", write_toml(tmp_path), ['sim.integrator="radau3"', "sim.fixed_step=true",
                                                                   "sim.max_step=0.0005", "sim.accuracy=1e-7"])
    integrator = make_simulator(build_scenario(radau).diagram, radau).get_integrator()
    assert integrator.get_fixed_step_mode() and integrator.get_target_accuracy() == 1e-7
    rk3 = cfg.load_config("ptc_linear", write_toml(tmp_path), ["sim.fixed_step=true", "sim.max_step=0.00001"])
    explicit = make_simulator(build_scenario(rk3).diagram, rk3).get_integrator()
    assert explicit.get_fixed_step_mode() and math.isnan(explicit.get_target_accuracy())   # left alone


@pytest.mark.slow
def test_stiff_arm_default_integration_is_within_a_tenth_of_a_count(tmp_path):
    """Issue 14: the default integrator keeps the integration error <= 0.1 link-encoder count.
    The 7-joint flagship with gravity, friction, a fast move (0.15 s) and the disturbance step
    at 0.1 s, 0.3 s with fine encoders (so that both runs read the same): the default (RK3 with
    error control at 1e-6, this arm's stiffest mode being too stiff for fixed T_s/4) against RK5
    at 1e-10. Measured: 0.035 count; Radau3 at fixed T_s/4, 3.9x faster on the README's slower
    move (0.03 count there), is 3.8 counts off here (DESIGN §10)."""
    from multirate_arm.diagrams.outputs.runner import simulate_config

    fine = ["sensors.motor_ppr=4194304", "sensors.link_ppr=1073741824", "sim.t_final=0.3", "disturbance.t_on=0.1",
            "trajectory.t_start=0.05", "trajectory.duration=0.15",
            "disturbance.torque=[5.0, 5.0, 2.0, 2.0, 1.0, 0.5, 0.5]"]
    from multirate_arm.diagrams.wiring.simulation import uses_error_control

    toml = write_toml(tmp_path, plant_extra="gravity = true")
    assert uses_error_control(cfg.load_config("mr_ff_observer", toml, fine))   # the default chosen for this arm
    runs = {}
    for name, sets in (("default", []),
                       ("reference", ['sim.integrator="runge_kutta5"', "sim.fixed_step=false", "sim.accuracy=1e-10"])):
        config = cfg.load_config("mr_ff_observer", toml, fine + sets)
        with pytest.warns(RuntimeWarning):   # B_l's conditioning on this arm
            _, result, _ = simulate_config(config)
        runs[name] = np.column_stack([result.columns[f"q{i}"] for i in range(1, 8)])
    count = 2 * math.pi / 1_382_400   # one count of the default link encoder (sensors.link_ppr)
    error = np.max(np.abs(runs["default"] - runs["reference"]))
    assert error <= 0.1 * count, error / count


def test_model_mass_and_inertia_scales_perturb_the_model_only(tmp_path):
    """model.mass_scale / inertia_scale rewrite the model's URDF; its M(q) and G(q) equal those
    of RigidBodyModel's own scaling of the plant's URDF (Drake's spatial inertias, an independent
    path) to 1e-12, while the simulated plant keeps the URDF's."""
    sm = [1.1, 0.9, 1.2, 1.0, 0.8, 1.3, 0.7]
    si = [0.9, 1.1, 1.0, 1.2, 1.3, 0.8, 1.5]
    toml = write_toml(tmp_path, plant_extra="gravity = true")
    config = cfg.load_config("ptc_linear", toml, [f"model.mass_scale={sm}", f"model.inertia_scale={si}"])
    model_arm, plant_arm = cfg.flexible_arm(config, "model"), cfg.flexible_arm(config, "plant")
    reference = RigidBodyModel(plant_arm, mass_scale=sm, inertia_scale=si)
    scaled = RigidBodyModel(model_arm)
    for q in np.random.default_rng(5).uniform(-1.5, 1.5, (5, 7)):
        np.testing.assert_allclose(scaled.mass_matrix(q), reference.mass_matrix(q), atol=1e-12, rtol=0)
        np.testing.assert_allclose(scaled.gravity(q), reference.gravity(q), atol=1e-11, rtol=0)
    M_plant = RigidBodyModel(plant_arm).mass_matrix(np.zeros(7))
    assert np.max(np.abs(controller_model(config).M0 - M_plant)) > 1e-3
    assert cfg.flexible_arm(cfg.load_config("ptc_linear", toml), "model") == plant_arm
    with pytest.raises(cfg.UserInputError, match="model.mass_scale / model.inertia_scale need an arm"):
        cfg.flexible_arm(cfg.load_config("mr_ff_observer", None, ["model.mass_scale=1.1"]), "model")


def test_a_flexible_urdf_with_more_joints_than_configured_is_a_one_line_error(tmp_path, capsys):
    """A URDF already in the flexible form with 7 motor_i joints, with the two-link configuration
    or with its own 7-joint one: one message that says what loads (a new user's trial went in a
    circle between "the configuration describes 2" and "the Table 1 keys describe the two-link
    arm")."""
    flexible = tmp_path / "flex7.urdf"
    assert main(["urdf", "ptc_linear", "--config", write_toml(tmp_path), "--out", str(flexible)]) == 0
    capsys.readouterr()
    out = tmp_path / "out"
    own = tmp_path / "flex7.toml"
    own.write_text(Path(write_toml(tmp_path)).read_text().replace(str(SEVEN), str(flexible)))
    for args in (["open_loop", "--set", f'plant.urdf="{flexible}"'],
                 ["ptc_linear", "--config", str(own), "--set", "plant.gravity=false"]):
        assert main(["simulate", *args, "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip()
        assert "is already in the flexible form (motor_i / spring_i joints) with 7 joints: that form loads for the " \
            "two-link arm only; give the rigid URDF it was made from" in err and "\n" not in err
        assert not out.exists()


def test_a_two_joint_sub_arm_is_modelled_from_its_urdf(tmp_path):
    """Two joints of the 7-joint arm, the others welded at 0: the controllers' M(q*) is that of
    the URDF's plant (not Table 1's), and the simulated plant has the same links."""
    toml = tmp_path / "sub.toml"
    toml.write_text(f'[plant]\nurdf = "{SEVEN}"\njoints = ["joint_2", "joint_4"]\nIm = 1e-4\nn = 160\n'
                    f'k = 1e4\nDm = 1.0\nDr = 1.0\ndn = 1.0\nDmC = 0.0\nDrC = 0.0\n[model]\nq_star = [0.3, -0.8]\n')
    config = cfg.load_config("mr_ff_observer", str(toml))
    model = controller_model(config)
    rigid = RigidBodyModel(cfg.flexible_arm(config))
    np.testing.assert_allclose(model.M0, rigid.mass_matrix([0.3, -0.8]), atol=1e-12, rtol=0)
    assert not np.allclose(model.M0, mass_matrix_table1(ArmParameters(), -0.8), atol=1e-2)
    assert rigid.plant.num_positions() == 2       # the base is welded, the other joints locked


@pytest.mark.parametrize("assignment", ["plant.Mr1=2.5", "model.R=0.3"])
def test_table1_keys_with_a_urdf_are_refused_not_ignored(tmp_path, assignment):
    """Refused when the configuration is read (a key set through --set or a file), and where a
    configuration made otherwise reaches the models."""
    key = assignment.split("=")[0]
    with pytest.raises(cfg.UserInputError, match=f"{key} describes the generated two-link arm"):
        cfg.load_config("ptc_linear", write_toml(tmp_path), [assignment])
    import dataclasses

    config = cfg.load_config("ptc_linear", write_toml(tmp_path))
    table, name = key.split(".")
    config = dataclasses.replace(config, **{table: dataclasses.replace(getattr(config, table), **{name: 2.5})})
    with pytest.raises(cfg.UserInputError, match=f"{key} describes the generated two-link arm"):
        controller_model(config) if key.startswith("model") else cfg.arm_parameters(config)


@pytest.mark.parametrize("assignment", ['plant.joints=["joint_1"]', "plant.locked_positions={joint_7=0.5}",
                                        "plant.base_pose=[0,0,1,0,0,0]", 'model.joints=["joint_2"]'])
def test_urdf_keys_without_a_urdf_are_refused_not_ignored(assignment, capsys, tmp_path):
    """The keys that choose what of a URDF is the arm, given with no URDF: one line naming the key,
    exit 2 (they were ignored: the two-link arm ran with both joints). At their defaults (a
    `config` dump: joints = [], locked_positions = {}, a zero base pose) they pass."""
    key = assignment.split("=")[0]
    with pytest.raises(cfg.UserInputError, match=rf"^{key} = .* chooses what of a URDF is the arm, and neither "
                                                 r"plant.urdf nor model.urdf is given: set one, or leave"):
        cfg.load_config("ptc_linear", None, [assignment])
    from multirate_arm.diagrams.cli import main

    assert main(["simulate", "ptc_linear", "--set", assignment, "--out", str(tmp_path / "unwritten")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and not (tmp_path / "unwritten").exists()
    defaults = ['plant.joints=[]', "plant.locked_positions={}", "plant.base_pose=[0,0,0,0,0,0]"]
    assert cfg.load_config("ptc_linear", None, defaults).plant.joints == ()


def test_urdf_keys_in_a_users_scenario_file_are_refused_and_model_urdf_alone_takes_them(tmp_path):
    """A scenario file of the user's own (SCENARIO.toml) with plant.joints and no URDF is refused as
    --config is; with model.urdf alone the [plant] keys choose the model's arm and pass."""
    scenario = tmp_path / "mine.toml"
    scenario.write_text('[scenario]\nkind = "tracking"\n[plant]\njoints = ["joint_1"]\n')
    # the error names the file that holds the key
    with pytest.raises(cfg.UserInputError, match=rf"^{re.escape(str(scenario))}: plant.joints = \['joint_1'\] "
                                                 r"chooses what of a URDF"):
        cfg.load_config(str(scenario))
    urdf = Path(__file__).parent / "data" / "table1_arm.urdf"
    config = cfg.load_config("mr_ff_observer", None, [f'model.urdf="{urdf}"', 'plant.joints=["joint_2", "joint_1"]'])
    assert config.model_value("joints") == ("joint_2", "joint_1")
    # a URDF already in the flexible form loads as it is: choosing joints or a base pose of it is refused
    flexible = Path(__file__).parents[1] / "systems" / "plant" / "data" / "flexible_arm.urdf"
    with pytest.raises(cfg.UserInputError, match=r"^plant.base_pose = .* is already in the flexible form"):
        cfg.load_config("open_loop", None, [f'plant.urdf="{flexible}"', "plant.base_pose=[0,0,0,1.5,0,0]"])
    assert cfg.load_config("open_loop", None, [f'plant.urdf="{flexible}"']).num_joints == 2


def test_a_scenarios_two_link_vector_on_another_arm_is_named_or_spread_when_it_is_one_value(tmp_path, capsys):
    """On a one-joint arm: disturbance_rejection's trajectory.amplitude = [0.0, 0.0] (hold still) is
    0 on its joint, as a repeated default is; its disturbance.torque = [5.0, 2.5] is refused in one
    line that names the scenario it came from (the user never wrote it)."""
    urdf = Path(__file__).parent / "data" / "one_joint_arm.urdf"
    arm = tmp_path / "one.toml"
    arm.write_text(f'[plant]\nurdf = "{urdf}"\nIm = 1e-4\nn = 100\nk = 5000.0\nDm = 2.0\ndn = 2.0\n'
                   "Dr = 1.0\nDmC = 1.0\nDrC = 1.0\n")
    with pytest.raises(cfg.UserInputError, match=r"^disturbance.torque has 2 values; it needs 1 .* \(the value of "
                                                 r"scenario 'disturbance_rejection': set disturbance.torque for this arm\)$"):
        cfg.load_config("disturbance_rejection", str(arm))
    config = cfg.load_config("disturbance_rejection", str(arm), ["disturbance.torque=[2.0]"])
    assert config.trajectory.amplitude == (0.0,) and config.disturbance.torque == (2.0,)
    # written by the user, a two-value vector is the user's mistake, said as before
    with pytest.raises(cfg.UserInputError, match=r"^trajectory.amplitude has 2 values; it needs 1 .*joint$"):
        cfg.load_config("disturbance_rejection", str(arm), ["disturbance.torque=[2.0]", "trajectory.amplitude=[0.0, 0.0]"])
    # a scenario file's [plant] vector is not spread (the arm's per-joint values must be given), nor is a
    # one-element list on the two-link arm (it is no two-link value repeated)
    mine = tmp_path / "mine.toml"
    mine.write_text('[scenario]\nkind = "tracking"\n[plant]\ntorque_limit = [100.0, 100.0]\n')
    with pytest.raises(cfg.UserInputError, match=r"^\S*mine.toml: plant.torque_limit has 2 values; it needs 1 .*\(the value of "
                                                 r"scenario 'mine'"):
        cfg.load_config(str(mine), str(arm))
    mine.write_text('[scenario]\nkind = "tracking"\n[sim]\nq0 = [0.3]\n')
    with pytest.raises(cfg.UserInputError, match=r"^\S*mine.toml: sim.q0 has 1 value; it needs 2"):
        cfg.load_config(str(mine))
    # a scenario file's value that is wrong for another reason than the joint count: said as it is
    mine.write_text('[scenario]\nkind = "tracking"\n[timing]\ncandidates = [[0.001]]\n')
    with pytest.raises(cfg.UserInputError) as err:
        cfg.load_config(str(mine))
    assert "the value of scenario" not in str(err.value)


def test_weights_and_observer_intensities_for_n_joints_follow_the_rules(tmp_path, capsys):
    """feedback.weights = "auto" and observer.disturbance_noise = [] (the defaults) are the
    stiffness rule (§7.1) and the friction rule (§6) on the 7-joint arm; a two-joint weight set
    there is a one-line error (exit 2, nothing written); explicit intensities are used as given."""
    from multirate_arm.diagrams.wiring.controllers import disturbance_noise, lqr_weights
    from multirate_arm.systems.estimation.observer_design import friction_disturbance_noise
    from multirate_arm.systems.feedback.lqr_design import stiffness_lqr_weights

    toml = write_toml(tmp_path, extra="[disturbance]\ntorque = 1.0")
    config = cfg.load_config("mr_ff_observer", toml)
    params = controller_model(config).params
    assert config.feedback.weights == "auto" and config.observer.disturbance_noise == ()
    Q, R = lqr_weights(config, params)
    rule_Q, rule_R = stiffness_lqr_weights(params.vector("k"))
    np.testing.assert_array_equal(Q, rule_Q)
    np.testing.assert_array_equal(R, rule_R)
    np.testing.assert_array_equal(disturbance_noise(config, params),
                                  friction_disturbance_noise(params.vector("DmC"), params.vector("DrC")))
    given = cfg.load_config("mr_ff_observer", toml, ["observer.disturbance_noise=3.0"])
    assert disturbance_noise(given, params) == (3.0,) * 7
    out = tmp_path / "settling"
    assert main(["simulate", "mr_ff_observer", "--config", toml, "--set", 'feedback.weights="settling"',
                 "--out", str(out)]) == 2
    errors = capsys.readouterr().err.splitlines()   # the one line, before any design warning
    assert errors == ["multirate-arm: error: feedback.weights = 'settling' is a set for two joints; this arm has 7: "
                      "use \"auto\" or \"stiffness\" (the rule for any arm), \"table2\", or feedback.Q/R"]
    assert not out.exists()


def test_n_joint_rest_design_is_certified_or_softened_or_refused(tmp_path):
    """feedback.at_rest = "certified" on 7 joints (NJOINT_REST, §7.3): at T_s = 2 ms the first
    design certifies (rest_loop_radius < 0.9992, the bound the two-joint search used); at 8 ms only
    the last softer variant does (LQR weights × 0.01); at 16 ms none does: a one-line warning and
    the moving design throughout (None)."""
    from multirate_arm.diagrams.wiring import controllers as ctl
    from multirate_arm.systems.feedback.lqr_design import stiffness_lqr_weights

    toml = write_toml(tmp_path, extra="[disturbance]\ntorque = 1.0")

    def rest_at(Ts):
        config = cfg.load_config("mr_ff_observer", toml, [f"timing.Ts={Ts}"])
        model = controller_model(config)
        return config, model, ctl.rest_design(config, model, ctl.make_trajectory(config))

    Q = np.diag(stiffness_lqr_weights(cfg.arm_parameters(cfg.load_config("mr_ff_observer", toml)).vector("k"))[0])
    config, model, rest = rest_at(0.002)
    assert ctl.rest_loop_radius(config, model, rest.observer, rest.servo) < 0.9992
    np.testing.assert_array_equal(rest.servo.Q, Q)
    assert rest.slope == ctl.NJOINT_REST["slope"] and rest.at_rest[0] and not rest.at_rest.all()
    config, model, rest = rest_at(0.008)
    assert ctl.rest_loop_radius(config, model, rest.observer, rest.servo) < 1
    np.testing.assert_allclose(rest.servo.Q, ctl.NJOINT_REST_VARIANTS[-1][1] * Q, rtol=1e-15)
    with pytest.warns(RuntimeWarning, match=r"not used at timing.Ts = 0.016 s: .* for its 4 variants"):
        assert rest_at(0.016)[2] is None
    # the passivity controller's rest gains are the two-joint arm's: on 7 joints its moving design
    # runs at rest too, judged on every held arm (the closed loop: the README test below)
    passive = cfg.load_config("mr_ff_observer", toml, ['feedback.kind="passivity"'])
    model = controller_model(passive)
    assert ctl.rest_design(passive, model, ctl.make_trajectory(passive)) is None
    assert ctl.held_arms_judge_the_moving_design(passive, model)
    assert passive.feedback.Lambda == (8.0,) * 7 and passive.feedback.KD == (330.0,) * 7
    # "friction" is "certified" for passivity; the automatic schedule has no rest design to restrict
    from multirate_arm.diagrams.wiring import scheduled as sched

    friction = cfg.load_config("mr_ff_observer", toml, ['feedback.kind="passivity"', 'feedback.at_rest="friction"'])
    assert ctl.held_arms_judge_the_moving_design(friction, controller_model(friction))
    assert sched.rest_certified_mask(passive, model, ctl.make_trajectory(passive)) is None
    lqr = cfg.load_config("mr_ff_observer", toml)
    assert sched.rest_certified_mask(lqr, controller_model(lqr), ctl.make_trajectory(lqr)) is not None
    # the README arm moves every joint together: no partly held pattern lasts 50 ms
    config, model, rest = rest_at(0.002)
    assert rest.partly_held == [] and set(rest.schedule) == {0, 1}


def test_n_joint_partly_held_design_is_certified(tmp_path):
    """On 7 joints with joint 1 moving alone (§7.3): one partly held design, NJOINT_REST's recipe
    on the model with NJOINT_REST's slope on joints 2-7 and 0 on joint 1, certified on those arms;
    it runs over joint 1's move."""
    from multirate_arm.diagrams.wiring import controllers as ctl

    toml = write_toml(tmp_path, extra="[disturbance]\ntorque = 1.0")
    config = cfg.load_config("mr_ff_observer", toml, ["trajectory.amplitude=[0.5, 0, 0, 0, 0, 0, 0]"])
    model = controller_model(config)
    trajectory = ctl.make_trajectory(config)
    rest = ctl.rest_design(config, model, trajectory)
    assert [d.held for d in rest.partly_held] == [(False,) + (True,) * 6]
    design = rest.partly_held[0]
    np.testing.assert_array_equal(design.slope, [0.0] + [ctl.NJOINT_REST["slope"]] * 6)
    arms = [np.where(design.held, s, 0.0) for s in ctl.REST_SLOPES]
    assert design.radius == ctl.rest_loop_radius(config, model, design.observer, design.servo, arms) < 1
    moving = ~ctl.joints_at_rest(config, model, trajectory)[:, 0]
    np.testing.assert_array_equal(rest.schedule, np.where(moving, 2, 1))


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["lqr", "passivity"])
def test_readme_seven_joint_closed_loop_through_the_command_line(tmp_path, capsys, kind):
    """Issue 14's acceptance, the README's my_arm.toml as it is: `multirate-arm simulate
    mr_ff_observer --config my_arm.toml` on the 7-joint arm with gravity, Coulomb friction and a
    disturbance step during the move tracks within 1e-3 rad on every joint and is settled at rest
    (t >= 0.3 s after the move ends: max |e| <= 10 link-encoder counts, std(u_fb) <= 2 N m), with
    both closed-loop certificates < 1. The same with `--set feedback.kind="passivity"` (DESIGN
    §7.2: the two-link default gains' first values on every joint, the moving design judged on
    every held arm; measured max |e| <= 6.9e-4 rad, at rest <= 1.2 counts, std(u_fb) <= 0.65 N m
    in metrics.json, certificates 0.985 / 0.998; the LQR design 6.2e-4 rad, 1.6 counts, 0.88 N m)."""
    (tmp_path / "tests" / "data").mkdir(parents=True)
    (tmp_path / "tests" / "data" / "seven_joint_arm.urdf").write_text(SEVEN.read_text())
    path = tmp_path / "my_arm.toml"
    path.write_text(readme_arm_toml())
    config = cfg.load_config("mr_ff_observer", str(path))
    assert config.plant.gravity and config.plant.friction and min(np.abs(config.disturbance.torque)) > 0
    out = tmp_path / "run"
    assert main(["simulate", "mr_ff_observer", "--config", str(path), "--out", str(out),
                 "--set", f'feedback.kind="{kind}"']) == 0
    # the one warning is B_l's conditioning on this arm: the rest design is certified (no warning)
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and "lifted input matrix B_l has cond 1.7e+07" in warnings[0]
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["closed_loop_spectral_radius_free"] < 1 and metrics["closed_loop_spectral_radius_stuck"] < 1
    log = read_log(out)
    t = log["t"]
    t_end = max(np.add(config.trajectory.t_start, config.trajectory.duration))
    assert t_end + 0.3 < t[-1] and config.disturbance.t_on < t_end
    rest = t >= t_end + 0.3
    count = 2 * math.pi / config.sensors.link_ppr
    for i in range(1, 8):
        e = log[f"q{i}_ref"] - log[f"q{i}"]
        assert np.max(np.abs(e)) <= 1e-3, i
        assert np.max(np.abs(e[rest])) <= 10 * count, i
        assert np.std(log[f"ufb{i}"][rest]) <= 2.0, i
        assert metrics["joints"][f"joint{i}"]["rest_feedback_torque_std_Nm"] <= 2.0, i   # from 0.4 s after


def test_a_configuration_error_after_a_design_warning_is_the_only_line(tmp_path, capsys):
    """observer.poles with the Kalman gain is refused while the scenario is built, after the
    feedforward's B_l warning on this arm: only the error's line is printed (the warning is
    about a design that is not built); the same build without the mistake prints the warning."""
    toml = write_toml(tmp_path, extra="[disturbance]\ntorque = 1.0")
    assert main(["simulate", "mr_ff_observer", "--config", toml, "--set", "observer.poles=[0.5]",
                 "--out", str(tmp_path / "bad")]) == 2
    assert capsys.readouterr().err.splitlines() == [
        'multirate-arm: error: observer.poles is set but observer.gain = "kalman" does not use poles; '
        'set observer.gain = "poles" to place them']
    assert main(["analyze", "mr_ff_observer", "--config", toml, "--set", "observer.poles=[0.5]",
                 "--out", str(tmp_path / "bad")]) == 2
    assert len(capsys.readouterr().err.splitlines()) == 1
    assert not (tmp_path / "bad").exists()
    assert main(["analyze", "mr_ff_observer", "--config", toml, "--out", str(tmp_path / "good")]) == 0
    assert "warning: lifted input matrix B_l has cond" in capsys.readouterr().err


def test_a_two_link_default_written_out_for_another_arm_is_refused(tmp_path, capsys):
    """A new user's trial: on a URDF arm, --set 'trajectory.amplitude=[1.0, 0.5]' (the two-link
    default, written out) was silently replaced by 1.0 on every joint; left unset, the default
    still takes its first value on every joint (README "Your own arm"). A default of one repeated
    value (sim.q0 = [0.0, 0.0]) fits any arm and is still spread."""
    no_amplitude = tmp_path / "no_amplitude.toml"
    no_amplitude.write_text(Path(write_toml(tmp_path)).read_text().replace(
        "amplitude = [0.5, 0.4, 0.3, 0.3, 0.3, 0.3, 0.3]", ""))
    step = "disturbance.torque=0.0"   # the scenario's own two-joint step, out of the way
    assert cfg.load_config("mr_ff_observer", str(no_amplitude), [step]).trajectory.amplitude == (1.0,) * 7
    for key in ("trajectory.amplitude=[1.0, 0.5]", "faults.torque_limit=[60.0, 20.0]"):
        assert main(["config", "mr_ff_observer", "--config", str(no_amplitude), "--set", step, "--set", key]) == 2
        err = capsys.readouterr().err
        assert f"{key.split('=')[0]} has 2 values; it needs 7 (one per joint of plant.urdf" in err


def test_an_arm_from_its_urdf_with_per_joint_keys_left_at_their_two_link_defaults(tmp_path):
    """Only plant.urdf set: the length error says the key was not set (its default is the two-link
    arm's) and that a scalar would do; a Table 1 key set beside the URDF is said first, before any
    per-joint length."""
    from multirate_arm.diagrams.config import load_config
    from multirate_arm.systems.errors import UserInputError

    urdf = Path(__file__).parent / "data" / "seven_joint_arm.urdf"
    only = tmp_path / "only.toml"
    only.write_text(f'[plant]\nurdf = "{urdf}"\n')
    with pytest.raises(UserInputError) as err:
        load_config("ff_only", str(only))
    assert str(err.value).startswith("plant.Im has 2 values (not set: its default is the two-link arm's); "
                                     "it needs 7 (one per joint of plant.urdf: joint_1, ")
    assert str(err.value).endswith(") or one scalar for every joint")
    with_mr1 = tmp_path / "mr1.toml"
    with_mr1.write_text(f'[plant]\nurdf = "{urdf}"\nMr1 = 3.0\n')
    with pytest.raises(UserInputError) as err:
        load_config("ff_only", str(with_mr1))
    assert str(err.value).startswith(f"{with_mr1}: plant.Mr1 describes the generated two-link arm")   # its file named


def test_table1_keys_at_their_defaults_beside_a_urdf_are_accepted(tmp_path):
    """A `config` dump holds every Table 1 key at its default: naming a (two-joint) rigid URDF in it
    is accepted, the URDF replacing those links; a Table 1 key changed from its default is refused,
    before anything else is said."""
    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.schema import annotated_toml
    from multirate_arm.systems.errors import UserInputError

    dumped = load_config("mr_ff_observer").to_dict()
    dumped["plant"]["urdf"] = str(Path(__file__).parent / "data" / "table1_arm.urdf")
    path = tmp_path / "dump.toml"
    path.write_text(annotated_toml(dumped))
    assert load_config("mr_ff_observer", str(path)).plant.urdf.endswith("table1_arm.urdf")
    dumped["plant"]["Mr1"] = 3.0
    path.write_text(annotated_toml(dumped))
    with pytest.raises(UserInputError, match="plant.Mr1 describes the generated two-link arm"):
        load_config("mr_ff_observer", str(path))


@pytest.mark.filterwarnings("ignore::RuntimeWarning")   # the link rates are not the certified design
def test_a_one_segment_schedule_judges_seven_joint_passivity_as_the_fixed_run(tmp_path):
    """Passivity on the 7-joint arm has no rest design (its moving design runs at rest and is judged
    on every held arm, §7.3). On a one-segment schedule at 2 ms its certificates are the fixed run's:
    the stuck figure over the held arms (it took the fully stuck arm alone: 1.1337 against 1.1766
    with the link rates), and no partly held figure or warning where joints rest while others move
    (there are no partly held designs to run; the schedule had reported 0.9977 and warned that none
    certifies)."""
    import multirate_arm as mra

    sets = {"feedback.passivity_rates": "link", "sim.t_final": 1.5, "disturbance.torque": 0.0,
            "trajectory.amplitude": [0.5, 0.0, 0.3, 0.0, 0.3, 0.0, 0.3]}
    path = write_toml(tmp_path)
    fixed = mra.build("passivity_observer", path, **sets).scenario.facts
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sched = mra.build("passivity_observer", path, **sets, **{"timing.schedule": [[0.0, 2e-3, 4]]}).scenario.facts
    assert not any("partly held" in str(w.message) for w in caught)
    keys = {k for k in fixed if "spectral_radius" in k}
    assert keys == {k for k in sched if "spectral_radius" in k} and "closed_loop_spectral_radius_partly_held" not in keys
    for key in keys:
        assert sched[key] == pytest.approx(fixed[key], rel=0, abs=1e-12), key


def test_a_urdf_runs_caption_names_the_file_and_what_the_run_changes_first(tmp_path):
    """The figures' run line on an arm from its URDF: the URDF by its file name, then the keys the
    run sets outside [plant], the arm's per-joint values after them; a two-link default spread over
    the 7 joints (sim.q0 = 0, feedback.Lambda = 8) is no change of the user's and is not listed."""
    from multirate_arm.diagrams.outputs.runner import run_caption

    toml = write_toml(tmp_path, extra="[disturbance]\ntorque = 1.0")
    caption = run_caption(cfg.load_config("mr_ff_observer", toml))
    listed = caption.split(", changed from the shipped scenario")[0]
    assert listed.startswith('plant.urdf="seven_joint_arm.urdf", disturbance.torque=[1.0, 1.0, 1.0, 1.0, 1.0, 1.0, '
                             '1.0], trajectory.amplitude=[0.5, 0.4, 0.3, 0.3, 0.3, 0.3, 0.3], plant.Im=')
    assert str(DATA) not in caption and "sim.q0" not in caption and "Lambda" not in caption
    # a value the user gives is listed, even one value on every joint (the scenario's own
    # disturbance.torque must be given for this arm: it is the user's)
    mine = run_caption(cfg.load_config("mr_ff_observer", toml, ["disturbance.torque=5.0"]))
    assert "disturbance.torque=[5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0]" in mine
    # a list key that is not per joint, shorter than the shipped one, is listed too
    assert run_caption(cfg.load_config("scheduled_observer", None, ["timing.candidates=[[0.001, 4]]"])).startswith(
        "timing.candidates=[[0.001, 4]], changed from the shipped scenario")


def test_defaults_outside_a_urdfs_limits_are_named_as_defaults(tmp_path, capsys):
    """An arm whose joint_7 lives in [0.5, 1.0] rad: its default q* = 0 and its default welding
    position 0 (a sub-arm of joints 1 and 2) are refused, and the error says the value was the
    default and what to set; within the limits both build."""
    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario

    urdf = tmp_path / "arm.urdf"
    text = SEVEN.read_text()
    assert text.count('lower="-3.05" upper="3.05"') == 1
    urdf.write_text(text.replace('lower="-3.05" upper="3.05"', 'lower="0.5" upper="1.0"'))
    toml = write_toml(tmp_path, urdf=urdf, extra="[disturbance]\ntorque = 0.0")
    q0 = "sim.q0=[0, 0, 0, 0, 0, 0, 0.7]"
    assert main(["simulate", "ff_only", "--config", toml, "--set", q0, "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("model.q_star = [0, 0, 0, 0, 0, 0, 0] (the default: set it inside the range the arm moves "
                        "through, e.g. to sim.q0): joint 7 ('joint_7') at 0 rad is beyond its URDF limits [0.5, 1] rad")
    build_scenario(cfg.load_config("ff_only", toml, [q0, "model.q_star=[0, 0, 0, 0, 0, 0, 0.7]"]))
    sub = ['plant.joints=["joint_1", "joint_2"]', "plant.Im=1e-4", "plant.n=160", "plant.k=1e4", "plant.Dm=1",
           "plant.dn=1", "plant.Dr=1", "plant.DmC=1", "plant.DrC=1", "trajectory.amplitude=[0.5, 0.4]",
           "disturbance.torque=0.0"]
    args = ["simulate", "ff_only", "--config", toml, "--out", str(tmp_path / "b")]
    assert main(args + [a for s in sub for a in ("--set", s)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith("plant.locked_positions.joint_7 = 0 (the default; set plant.locked_positions for it): "
                        "beyond the joint's URDF limits [0.5, 1] (rad, or m)")
    build_scenario(cfg.load_config("ff_only", toml, sub + ["plant.locked_positions={joint_7 = 0.75}"]))
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
