"""``multirate-arm animate``: replay a run's logged angles on the arm in Meshcat (DESIGN §1).

    multirate-arm animate RUN_DIR [--out FILE.html]

Reads ``RUN_DIR/log.csv`` (columns ``t``, ``phi1 …``, ``q1 …``) and ``RUN_DIR/config.toml``
(the arm: plant.* or plant.urdf), builds a separate visualisation diagram — a MultibodyPlant
registered with a SceneGraph, parsed from the same URDF, and a MeshcatVisualizer; nothing is
simulated — and sets the plant's positions frame by frame (motor_i = φ_i, spring_i = q_i − φ_i)
at the visualizer's frame rate (linear interpolation of the log) while Meshcat records. The
recording is saved as Meshcat's static HTML (its JavaScript inlined: it opens offline).
Default output: ``RUN_DIR/animation.html``. The simulation itself never carries geometry.
A rigid ``plant.urdf`` (§10) is drawn in its flexible form with the rigid file's visuals (the
meshes of ``package://`` URIs found through a ``package.xml`` above the file or on
ROS_PACKAGE_PATH), or, where they do not load, as a stick figure (a sphere at each link frame,
a rod along each joint offset).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from multirate_arm.systems.errors import UserInputError
from ..schema import ScenarioConfig
from .output import read_csv_columns

PROG = "multirate-arm"


def add_arguments(p) -> None:
    p.add_argument("run_dir", metavar="RUN_DIR", help="a run folder written by 'simulate' (log.csv, config.toml)")
    from ..config import Once

    p.add_argument("--out", metavar="FILE.html", action=Once, help="output file (default: RUN_DIR/animation.html)")


def read_run(run_dir) -> tuple[dict, dict]:
    """(config, columns) of a run folder, or a one-line UserInputError naming what is missing."""
    from .. import config as cfg

    run = Path(run_dir)
    if not run.is_dir():
        what = "is a file, not a folder" if run.exists() else "does not exist"
        raise UserInputError(f"run folder {str(run)!r} {what} (give a folder written by 'simulate')")
    log, conf = run / "log.csv", run / "config.toml"
    for path in (log, conf):
        if path.is_dir():
            raise UserInputError(f"run folder {str(run)!r}: its {path.name} is a folder, not the file 'simulate' "
                                 "writes (give a folder written by 'simulate')")
        if not path.is_file():
            raise UserInputError(f"run folder {str(run)!r} has no {path.name} (give a folder written by 'simulate')")
    config = cfg.load_config(str(conf))
    return config, read_csv_columns(log)


def joint_angles(columns: dict, num_joints: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, φ (rows × n_j), q) from the log's columns."""
    need = ["t"] + [f"phi{i + 1}" for i in range(num_joints)] + [f"q{i + 1}" for i in range(num_joints)]
    missing = [c for c in need if c not in columns]
    if missing:
        raise UserInputError(f"log.csv lacks the column(s) {', '.join(missing)} (needs {' '.join(need)})")
    phi = np.column_stack([columns[f"phi{i + 1}"] for i in range(num_joints)])
    q = np.column_stack([columns[f"q{i + 1}"] for i in range(num_joints)])
    t = np.asarray(columns["t"], float)
    # the log's line of a row is its index + 2 (the header is line 1)
    bad = np.flatnonzero(~np.isfinite(t) | ~np.all(np.isfinite(phi), axis=1) | ~np.all(np.isfinite(q), axis=1))
    if bad.size and bad[0] >= 2:   # a run that blew up between two guard checks: shown up to there
        import warnings

        warnings.warn(f"log.csv line {bad[0] + 2} onwards is not finite (a diverged run): animated up to "
                      f"t = {t[bad[0] - 1]:g} s", UserWarning, stacklevel=2)
        t, phi, q = t[:bad[0]], phi[:bad[0]], q[:bad[0]]
    elif bad.size:
        raise UserInputError(f"log.csv line {bad[0] + 2}: a time or joint angle is not finite; the animation needs "
                             "finite angles at increasing times (a log as simulate writes it)")
    back = np.flatnonzero(np.diff(t) <= 0)
    if back.size:
        raise UserInputError(f"log.csv line {back[0] + 3}: t = {t[back[0] + 1]:g} s does not increase (the line "
                             f"before has {t[back[0]]:g} s); the animation needs increasing times")
    return t, phi, q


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
    arm = cfg.flexible_arm(config, "plant") if urdf else None
    if arm is not None:   # a rigid URDF: its flexible form, with the rigid file's visuals where they load
        text = with_visuals(arm.urdf, read_user_urdf(urdf))
    else:
        text = read_user_urdf(urdf) if urdf else arm_urdf(params)

    def parsed(text):
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        parser = Parser(plant)
        if urdf:
            add_packages_upward(parser.package_map(), Path(urdf))
        parser.AddModelsFromString(text, "urdf")
        return builder, plant, scene_graph

    try:
        builder, plant, scene_graph = parsed(text)
    except RuntimeError as err:
        if arm is None:
            raise UserInputError(f"plant.urdf = {urdf!r}: not a URDF Drake can parse "
                                 f"({str(err).splitlines()[0][:160]})") from None
        # meshes that are not there (or in no package found upward of the file): drawn as
        # spheres at the link frames and rods along the joint offsets instead
        builder, plant, scene_graph = parsed(with_stick_figure(arm.urdf))
    plant.Finalize()
    vis_params = MeshcatVisualizerParams()
    visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, vis_params)
    return builder.Build(), plant, visualizer, vis_params.publish_period, params


#: how many folders above a URDF file are searched for the package.xml its package:// meshes need
PACKAGE_SEARCH_DEPTH = 4


def add_packages_upward(package_map, urdf_path: Path) -> None:
    """Register the ROS packages a vendor URDF's ``package://`` URIs name: the ``package.xml``
    files in the URDF's folder and up to ``PACKAGE_SEARCH_DEPTH`` folders above it (a ROS
    description package keeps its URDF in a subfolder), and ROS_PACKAGE_PATH."""
    folder = urdf_path.resolve().parent
    for candidate in [folder, *folder.parents][:PACKAGE_SEARCH_DEPTH + 1]:
        xml = candidate / "package.xml"
        if xml.is_file():
            try:
                package_map.AddPackageXml(str(xml))
            except RuntimeError:   # a package of that name is known already, or the file is not one
                pass
    package_map.PopulateFromRosPackagePath()


def with_visuals(flexible: str, rigid: str) -> str:
    """The flexible URDF text with each link's ``<visual>`` elements copied from the rigid URDF
    of the same link name, and the rigid file's named ``<material>`` colours (the conversion
    drops them: the plant needs no geometry, §10)."""
    import xml.etree.ElementTree as ET

    source = ET.fromstring(rigid)
    visuals = {link.get("name"): link.findall("visual") for link in source.findall("link")}
    root = ET.fromstring(flexible)
    for material in source.findall("material"):   # the named colours the visuals refer to
        root.insert(0, material)
    for link in root.findall("link"):
        for visual in visuals.get(link.get("name"), ()):
            link.append(visual)
    return ET.tostring(root, encoding="unicode")


#: the stick figure of an arm without loadable meshes [m]: sphere and rod radii
STICK_JOINT_RADIUS, STICK_ROD_RADIUS = 0.035, 0.018


def with_stick_figure(flexible: str) -> str:
    """The flexible URDF text with every ``<visual>`` replaced by a stick figure: a sphere at each
    link frame with mass and a rod from each joint's parent frame to the joint's origin."""
    import xml.etree.ElementTree as ET

    from pydrake.math import RollPitchYaw, RotationMatrix

    root = ET.fromstring(flexible)
    links = {link.get("name"): link for link in root.findall("link")}
    for link in links.values():
        for visual in link.findall("visual"):
            link.remove(visual)

    def add(link, geometry: str, xyz=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0)):
        link.append(ET.fromstring(f'<visual><origin xyz="{" ".join(map(repr, map(float, xyz)))}" '
                                  f'rpy="{" ".join(map(repr, map(float, rpy)))}"/><geometry>{geometry}</geometry>'
                                  '<material name="stick"><color rgba="0.55 0.6 0.7 1"/></material></visual>'))

    for link in links.values():
        if link.find("inertial") is not None:
            add(link, f'<sphere radius="{STICK_JOINT_RADIUS}"/>')
    for joint in root.findall("joint"):   # the robot's joints (not a transmission's references)
        parent = links.get(joint.find("parent").get("link"))
        origin = joint.find("origin")
        offset = np.array([float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()])
        length = float(np.linalg.norm(offset))
        if parent is None or length < 1e-6:
            continue
        rpy = RollPitchYaw(RotationMatrix.MakeFromOneVector(offset / length, 2)).vector()
        add(parent, f'<cylinder radius="{STICK_ROD_RADIUS}" length="{length!r}"/>', offset / 2, rpy)
    return ET.tostring(root, encoding="unicode")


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
    if out.is_dir():
        raise UserInputError(f"--out {str(out)!r} is a folder; give a file name ending in .html")
    if not out.parent.is_dir():
        raise UserInputError(f"--out {str(out)!r}: folder {str(out.parent)!r} does not exist")
    html = animation_html(config, columns)
    tmp = out.with_name(f".{out.name}.tmp")
    try:
        tmp.write_text(html)
        tmp.replace(out)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise UserInputError(f"--out {str(out)!r}: cannot write it ({err.strerror or err})") from None
    return out


def command(args) -> int:
    try:
        path = write_animation(args.run_dir, args.out)
    except MeshcatUnavailable as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 1
    print(path)
    return 0
