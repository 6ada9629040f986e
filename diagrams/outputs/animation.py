"""``multirate-arm animate``: replay a run's logged angles on the arm in Meshcat (DESIGN §1).

    multirate-arm animate RUN_DIR [--out FILE.html]

Reads ``RUN_DIR/log.csv`` (columns ``t``, ``phi1 …``, ``q1 …``) and ``RUN_DIR/config.toml``
(the arm: plant.* or plant.urdf), builds a separate visualisation diagram — a MultibodyPlant
registered with a SceneGraph, parsed from the same URDF, and a MeshcatVisualizer; nothing is
simulated — and sets the plant's positions frame by frame (motor_i = φ_i, spring_i = q_i − φ_i)
at the visualizer's frame rate (linear interpolation of the log) while Meshcat records. The
recording is saved as Meshcat's static HTML (its JavaScript inlined: it opens offline).
Default output: ``RUN_DIR/animation.html``. The simulation itself never carries geometry.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from multirate_arm.systems.errors import UserInputError
from ..schema import ScenarioConfig

PROG = "multirate-arm"


def add_arguments(p) -> None:
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run folder written by 'simulate' (log.csv, config.toml)")
    p.add_argument("--out", metavar="FILE.html", help="output file (default: RUN_DIR/animation.html)")


def read_run(run_dir) -> tuple[dict, dict]:
    """(config, columns) of a run folder, or a one-line UserInputError naming what is missing."""
    from .. import config as cfg

    run = Path(run_dir)
    if not run.is_dir():
        raise UserInputError(f"run folder {str(run)!r} does not exist (give a folder written by 'simulate')")
    log, conf = run / "log.csv", run / "config.toml"
    for path in (log, conf):
        if not path.is_file():
            raise UserInputError(f"run folder {str(run)!r} has no {path.name} (give a folder written by 'simulate')")
    config = cfg.load_config(str(conf))
    try:
        with log.open() as f:
            names = f.readline().strip().split(",")
        data = np.loadtxt(log, delimiter=",", skiprows=1, ndmin=2)
    except (OSError, ValueError) as err:
        raise UserInputError(f"{log}: not a log.csv of numbers ({err})") from None
    if data.shape[0] == 0 or data.shape[1] != len(names):
        raise UserInputError(f"{log}: no rows, or rows that do not match its {len(names)} column names")
    columns = {name: data[:, k] for k, name in enumerate(names)}
    return config, columns


def joint_angles(columns: dict, num_joints: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, φ (rows × n_j), q) from the log's columns."""
    need = ["t"] + [f"phi{i + 1}" for i in range(num_joints)] + [f"q{i + 1}" for i in range(num_joints)]
    missing = [c for c in need if c not in columns]
    if missing:
        raise UserInputError(f"log.csv lacks the column(s) {', '.join(missing)} (needs {' '.join(need)})")
    phi = np.column_stack([columns[f"phi{i + 1}"] for i in range(num_joints)])
    q = np.column_stack([columns[f"q{i + 1}"] for i in range(num_joints)])
    return columns["t"], phi, q


def start_meshcat():
    """A Meshcat server on localhost (a free port in 7000–7099); one line if it cannot start."""
    from pydrake.geometry import Meshcat, MeshcatParams

    import logging

    params = MeshcatParams()
    params.host = "localhost"
    drake_log = logging.getLogger("drake")
    level = drake_log.level
    drake_log.setLevel(logging.WARNING)     # not its "listening at http://..." line: nothing is served
    try:
        return Meshcat(params)
    except RuntimeError as err:
        raise MeshcatUnavailable(f"Meshcat cannot start here ({str(err).splitlines()[0]})") from None
    finally:
        drake_log.setLevel(level)


class MeshcatUnavailable(RuntimeError):
    """Meshcat's local server could not be started (exit status 1)."""


def visualization_diagram(config: ScenarioConfig, meshcat):
    """(diagram, plant, visualizer, frame period, params) of the arm for drawing only:
    MultibodyPlant + SceneGraph + MeshcatVisualizer, the arm's URDF (generated from plant.* or
    the user's plant.urdf). The frame period is the visualizer's publish period (1/64 s)."""
    from pydrake.geometry import MeshcatVisualizer, MeshcatVisualizerParams
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from multirate_arm.systems.plant.arm_plant import arm_urdf, read_user_urdf

    from .. import config as cfg

    params = cfg.arm_parameters(config, "plant")
    urdf = config.plant.urdf
    text = read_user_urdf(urdf) if urdf else arm_urdf(params)
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
    try:
        Parser(plant).AddModelsFromString(text, "urdf")
    except RuntimeError as err:
        raise UserInputError(f"plant.urdf = {urdf!r}: not a URDF Drake can parse ({str(err).splitlines()[0][:160]})") from None
    plant.Finalize()
    vis_params = MeshcatVisualizerParams()
    visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, vis_params)
    return builder.Build(), plant, visualizer, vis_params.publish_period, params


def set_arm_angles(plant, plant_context, phi, q) -> None:
    """Drake positions from link-side angles: motor_i = φ_i, spring_i = q_i − φ_i (§1)."""
    positions = plant.GetPositions(plant_context)
    for j in range(len(q)):
        positions[plant.GetJointByName(f"motor_{j + 1}").position_start()] = phi[j]
        positions[plant.GetJointByName(f"spring_{j + 1}").position_start()] = q[j] - phi[j]
    plant.SetPositions(plant_context, positions)


def animation_html(config: ScenarioConfig, columns: dict, meshcat=None) -> str:
    """The static Meshcat HTML of the run's motion (module docstring)."""
    meshcat = meshcat or start_meshcat()
    diagram, plant, visualizer, period, params = visualization_diagram(config, meshcat)
    nj = params.num_joints
    t, phi, q = joint_angles(columns, nj)
    for kind in ("motor", "spring"):
        for j in range(nj):
            if not plant.HasJointNamed(f"{kind}_{j + 1}"):
                raise UserInputError(f"plant.urdf: no joint named {kind}_{j + 1} to animate")
    context = diagram.CreateDefaultContext()
    plant_context = plant.GetMyMutableContextFromRoot(context)
    frames = np.arange(t[0], t[-1] + 0.5 * period, period)

    def show(time):
        phi_t = np.array([np.interp(time, t, phi[:, j]) for j in range(nj)])
        q_t = np.array([np.interp(time, t, q[:, j]) for j in range(nj)])
        context.SetTime(time)
        set_arm_angles(plant, plant_context, phi_t, q_t)
        diagram.ForcedPublish(context)

    show(frames[0])            # the scene's pose before the animation plays
    visualizer.StartRecording(set_transforms_while_recording=False)
    for time in frames:
        show(time)
    visualizer.StopRecording()
    visualizer.PublishRecording()
    return meshcat.StaticHtml()


def write_animation(run_dir, out=None) -> Path:
    config, columns = read_run(run_dir)
    out = Path(out) if out else Path(run_dir) / "animation.html"
    if out.suffix.lower() != ".html":
        raise UserInputError(f"--out {str(out)!r}: the animation is an .html file")
    if not out.parent.is_dir():
        raise UserInputError(f"--out {str(out)!r}: folder {str(out.parent)!r} does not exist")
    html = animation_html(config, columns)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(html)
    tmp.replace(out)
    return out


def command(args) -> int:
    try:
        path = write_animation(args.run_dir, args.out)
    except MeshcatUnavailable as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 1
    print(path)
    return 0
