"""Scenario diagrams: each builder turns a configuration into a wired ``Scenario``.

A shipped scenario is a TOML file in ``scenarios/`` whose ``scenario.kind`` names a builder
here; the user can copy it, edit it and run it with ``simulate FILE.toml``.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.scheduling.sampling_schedule import MAX_TICKS
from multirate_arm.systems.models.linear_model import state_names

from ..schema import ScenarioConfig
from .arm_diagram import add_simulated_arm, joint_columns, log_encoder_readings
from .simulation import Scenario, integrator_step, internal_log_period


def add_arm_logs(scenario: Scenario, torque_port) -> None:
    """The foundation log columns: true state, applied torque, held encoder readings."""
    arm = scenario.arm
    nj = arm.params.num_joints
    scenario.log(arm.link_side_state.get_output_port(), state_names(nj), held=False)
    scenario.log(torque_port, joint_columns("tau", nj), held=True)
    log_encoder_readings(scenario, arm.encoders, nj)


def connect_torque(builder, arm, command_port):
    """Connect a commanded torque to the arm; returns the port of the torque applied."""
    return arm.connect_command(builder, command_port)


def set_arm_initial_state(scenario: Scenario, x0: np.ndarray):
    def initial_state(diagram, context):
        arm = scenario.arm
        plant_context = arm.plant.GetMyMutableContextFromRoot(context)
        arm.plant.SetPositionsAndVelocities(plant_context, arm.indices.drake_state(x0))
    scenario.initial_state = initial_state


def build_open_loop(config: ScenarioConfig) -> Scenario:
    """Constant link-side torque G(q0) + ``input.torque`` on the arm at rest at ``sim.q0`` (no
    controller); G(q0) holds the arm at its gravity equilibrium (0 without gravity)."""
    if config.sim.plant == "linear":
        raise UserInputError(f"sim.plant = {config.sim.plant!r}: the open_loop scenario simulates the "
                             "nonlinear arm only (allowed: \"full\", \"symbolic\")")
    from .controllers import check_start_within_limits

    check_start_within_limits(config)
    builder = DiagramBuilder()
    scenario = Scenario(config, builder)
    scenario.arm = arm = add_simulated_arm(builder, config)
    # Under gravity the arm starts at its equilibrium (springs wound) and input.torque is added
    # to the holding torque G(q0) (DESIGN §10): a zero input.torque holds the arm still.
    source = builder.AddNamedSystem("constant_torque",
                                    ConstantVectorSource(np.asarray(config.input.torque) + arm.hold_torque))
    applied = connect_torque(builder, arm, source.get_output_port())
    add_arm_logs(scenario, applied)
    set_arm_initial_state(scenario, arm.x0)
    return scenario


from .tracking_diagram import build_tracking  # noqa: E402

BUILDERS = {
    "open_loop": build_open_loop,
    "tracking": build_tracking,
}


#: the most sampling instants a run may have (its design tables cover every one); the same bound
#: as a schedule's base ticks
MAX_SAMPLES = MAX_TICKS
#: the largest angle a reference may reach [rad] (about 160 turns; beyond any arm's range)
MAX_REFERENCE_RAD = 1e3
#: the most integrator steps sim.t_final / sim.max_step may ask for (a fixed step runs every one)
MAX_STEPS = 50_000_000


def validate_run_settings(config: ScenarioConfig) -> None:
    """Checks of the keys every scenario uses, before anything is built or written."""
    Ts = config.timing.Ts
    t_final = config.sim.t_final
    schedule = config.timing.schedule
    first = [("timing.schedule[0] sub-period", schedule[0][1], "sample")] if schedule and schedule != "auto" else \
        [("timing.Ts", Ts, "sample")]
    for key, period, what in first + [("sim.log_period", config.sim.log_period, "log row")]:
        if period > t_final:    # one row, and metrics of nothing (max |e| = 0)
            raise UserInputError(f"{key} = {period:g} s is longer than sim.t_final = {t_final:g} s: the run would "
                                 f"not reach its second {what}; give {key} <= sim.t_final")
    samples = t_final / Ts
    if samples > MAX_SAMPLES:
        raise UserInputError(f"sim.t_final / timing.Ts = {samples:.3g} sampling instants; at most "
                             f"{MAX_SAMPLES:,} are allowed (the design tables cover the whole run)")
    step = integrator_step(config)
    if t_final / step > MAX_STEPS:
        raise UserInputError(f"sim.t_final / sim.max_step = {t_final / step:.3g} integrator steps; at most "
                             f"{MAX_STEPS:,} are allowed (give sim.max_step = 0, T_s/4, or a longer step)")
    log_period = internal_log_period(config)
    if t_final / log_period > MAX_SAMPLES:
        raise UserInputError(f"sim.t_final / sim.log_period = {t_final / log_period:.3g} log rows; at most "
                             f"{MAX_SAMPLES:,} are allowed (give sim.log_period = 0, T_s, or a longer period)")
    _check_angles_within_the_guard(config)
    _warn_events_after_the_end(config)
    _warn_faults_nothing_reads(config)


def _warn_faults_nothing_reads(config: ScenarioConfig) -> None:
    """A one-line warning for a sensor fault on encoders no observer reads (a run with no
    feedback, or a channel outside feedback.measurement) and for a fault reaction without feedback:
    the fault shows in the logged readings only (it ran without a word, and no flag could rise).
    Faults after the end of the run are left to ``_warn_events_after_the_end``."""
    import warnings

    f, t_final = config.faults, config.sim.t_final
    feedback = config.scenario.kind == "tracking" and config.feedback.kind != "none"
    measurement = config.feedback.measurement if feedback else None
    read = {"motor": ("motor",), "link": ("link",), "both": ("motor", "link")}.get(measurement, ())

    def acts(key) -> bool:
        t = getattr(f, key)
        return 0 <= t <= t_final and not (key == "glitch_t" and _glitch_read_after_the_end(config) is not None)

    unread = [f"faults.{key} = {getattr(f, key):g} s on {getattr(f, channel)}"
              for key, channel in (("stuck_t", "stuck_channel"), ("glitch_t", "glitch_channel"))
              if acts(key) and not getattr(f, channel).startswith(read or ("-",))]
    if not read and acts("noise_t"):
        unread.append(f"faults.noise_t = {f.noise_t:g} s")
    if not feedback and f.reaction != "none":
        unread.append(f'faults.reaction = "{f.reaction}"')
    if not unread:
        return
    if feedback:
        why = f"the observer reads the {measurement} encoders only (feedback.measurement = \"{measurement}\")"
    elif config.scenario.kind == "tracking":
        why = "no observer reads the encoders (feedback.kind = \"none\")"
    else:
        why = f"no observer reads the encoders (scenario.kind = \"{config.scenario.kind}\")"
    warnings.warn(f"{', '.join(unread)}: {why}, so the fault shows in the logged readings only (no effect on "
                  "the arm, no fault flag); faults.torque_limit_t acts on any run", UserWarning, stacklevel=3)


def _check_angles_within_the_guard(config: ScenarioConfig) -> None:
    """sim.q0 within the divergence guard's sim.max_abs_angle (beyond it the run stopped at its
    first check as diverged, exit 3), and a tracking scenario's move (q0 + trajectory.amplitude,
    or its waypoints) within MAX_REFERENCE_RAD or that bound (a larger one overflowed the feedforward's
    tables in floods of numpy warnings). A move past the guard's bound is left to the guard: a
    small sim.max_abs_angle is a way to see it act."""
    bound = config.sim.max_abs_angle
    q0 = np.asarray(config.sim.q0, float)
    if np.any(np.abs(q0) > bound):
        raise UserInputError(f"sim.q0 = {list(map(float, q0))}: beyond sim.max_abs_angle = {bound:g} rad, the "
                             "divergence guard's bound; give |q0| <= it (or raise sim.max_abs_angle)")
    if config.scenario.kind != "tracking":
        return
    t = config.trajectory
    targets = np.asarray(t.waypoints, float) if t.waypoints else (q0 + np.asarray(t.amplitude, float))[None, :]
    limit = max(MAX_REFERENCE_RAD, bound)   # a user who raises the guard's bound may move that far
    if np.any(np.abs(targets) > limit):
        what = "trajectory.waypoints" if t.waypoints else "sim.q0 + trajectory.amplitude"
        raise UserInputError(f"{what} reaches {float(np.max(np.abs(targets))):.6g} rad; a move must stay within "
                             f"±{limit:g} rad")


def _glitch_read_after_the_end(config: ScenarioConfig) -> float | None:
    """The sampling instant faults.glitch_t falls on (the first at or after it, on the T_s grid)
    where that is after sim.t_final though glitch_t is not; None otherwise (and on a schedule)."""
    t = config.faults.glitch_t
    if not 0 <= t <= config.sim.t_final or config.timing.schedule:
        return None
    from multirate_arm.systems.plant.sensor_faults import grid_instant

    read = grid_instant(config.timing.Ts)(t)
    return read if read > config.sim.t_final + 1e-9 * config.timing.Ts else None


def _warn_events_after_the_end(config: ScenarioConfig) -> None:
    """A one-line warning for a disturbance step or a fault timed after sim.t_final (it never acts)."""
    import warnings

    t_final = config.sim.t_final
    late = []
    if any(config.disturbance.torque) and config.disturbance.t_on > t_final:
        late.append(f"disturbance.t_on = {config.disturbance.t_on:g} s")
    for key in ("stuck_t", "glitch_t", "noise_t", "torque_limit_t"):
        t = getattr(config.faults, key)
        if t > t_final:
            late.append(f"faults.{key} = {t:g} s")
        elif key == "glitch_t" and (read := _glitch_read_after_the_end(config)) is not None:
            late.append(f"faults.glitch_t = {t:g} s (its reading at {read:g} s)")
    schedule = config.timing.schedule
    if schedule and schedule != "auto":
        late += [f"timing.schedule[{k}] (start {row[0]:g} s)" for k, row in enumerate(schedule) if row[0] >= t_final]
    if late:
        warnings.warn(f"{', '.join(late)} after sim.t_final = {t_final:g} s: never reached in this run",
                      UserWarning, stacklevel=3)


def build_scenario(config: ScenarioConfig) -> Scenario:
    """The wired, built scenario of ``config`` (every setting validated on the way)."""
    kind = config.scenario.kind
    if kind not in BUILDERS:
        raise UserInputError(f"scenario.kind = {kind!r}; known kinds: {', '.join(sorted(BUILDERS))}")
    validate_run_settings(config)
    from ..blas import one_blas_thread

    with one_blas_thread():    # the designs' last bits as the command's (one BLAS thread, ``blas``)
        scenario = BUILDERS[kind](config)
        scenario.build()
    return scenario
