"""The tracking scenarios: multirate feedforward and/or feedback around the arm (DESIGN §4–§8).

    trajectory ─▶ MultirateFeedforward ──u_ff──┐
                      │ reference_state        ▼
                      ▼                      Adder ─▶ Saturation ─▶ arm ─▶ encoders
    encoders ─▶ DisturbanceObserver ─x̂, d̂─▶ LqrServo | PassivityController ─u_fb─┘

``sim.plant = "linear"`` replaces the arm by the §3 model as a continuous Drake
``LinearSystem`` (the nominal plant of perfect tracking). With ``timing.schedule`` every
discrete system is its scheduled version (``scheduled``, DESIGN §9), on the same wiring.
"""

from __future__ import annotations

import sys

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Adder, LinearSystem

from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.estimation.fault_monitor import FaultMonitor
from multirate_arm.systems.feedback.fused_controller import AffineFusedController, FusedController, fused_loop
from multirate_arm.systems.models.linear_model import linear_model, state_names

from .. import config as cfg
from . import controllers as ctl
from . import scheduled as sched
from ..schema import ScenarioConfig
from .arm_diagram import (add_encoders, add_simulated_arm, add_torque_saturation, joint_columns,
                          log_encoder_readings, measured_resolution)
from .simulation import Scenario


class _LinearArm:
    """The §3 linear model standing in for the arm, with the same encoder and torque ports."""

    def __init__(self, builder, config, sample_hold=None, clock=None):
        self.params = cfg.arm_parameters(config, "plant")
        nj = self.params.num_joints
        model = linear_model(self.params, list(config.model.q_star))
        n = model.num_states
        self.system = builder.AddNamedSystem("linear_plant", LinearSystem(
            model.A, model.B, np.eye(n), np.zeros((n, nj))))
        self.link_side_state = self.system
        self.encoders = add_encoders(builder, config, self.params, self.system.get_output_port(), sample_hold, clock)
        self.torque_input, self.applied_torque = add_torque_saturation(
            builder, config, self.params, self.system.get_input_port())

    def connect_command(self, builder, command_port):
        """Connect the command; returns the port of the torque applied. The divergence guard
        does not watch the linear plant's command."""
        builder.Connect(command_port, self.torque_input)
        if self.applied_torque is None:
            self.applied_torque = command_port
        return self.applied_torque


def _residual_thresholds(config: ScenarioConfig, params) -> np.ndarray:
    """faults.residual_threshold_counts in radians of each measured encoder channel."""
    counts = config.faults.residual_threshold_counts
    if not (isinstance(counts, (int, float)) and counts > 0):
        raise UserInputError(f"faults.residual_threshold_counts = {counts!r}: must be > 0")
    return counts * measured_resolution(config, params)


def _fusable(ff, observer, feedback) -> bool:
    """Whether ``FusedController`` reproduces these systems: exactly the per-block classes whose
    updates it performs (a subclass, e.g. one following a sampling schedule, keeps its systems)."""
    from multirate_arm.systems.estimation.disturbance_observer import DisturbanceObserver
    from multirate_arm.systems.feedback.lqr_servo import LqrServo
    from multirate_arm.systems.feedforward.multirate_feedforward import MultirateFeedforward
    from multirate_arm.systems.feedforward.sampled_inverse_feedforward import SampledInverseFeedforward

    if getattr(observer, "_friction", None) is not None:   # the friction-law prediction is not affine
        return False
    kinds = (MultirateFeedforward, SampledInverseFeedforward)
    # a ZpetcFeedforward exists only where its module (and scipy.signal, 0.35 s) was imported to make it
    zpetc = sys.modules.get("multirate_arm.systems.feedforward.zpetc_feedforward")
    if zpetc is not None:
        kinds += (zpetc.ZpetcFeedforward,)
    return type(observer) is DisturbanceObserver and type(feedback) is LqrServo and type(ff) in kinds


def _fused_controller(ff, observer, servo, thresholds, cut: bool, with_feedforward: bool, kind: str = "fused",
                     readings=None):
    """The ``FusedController`` (``kind`` "fused") or ``AffineFusedController`` ("affine") of the
    per-block systems (DESIGN §7.4); they stay its reference. ``readings``: see ``_keep_loop``."""
    loop = fused_loop(ff, observer, servo, thresholds, cut)
    if not with_feedforward:
        loop.U[:] = 0.0
        loop.feedforward = False
    system = AffineFusedController if kind == "affine" else FusedController
    return system(loop, {s.get_name(): s for s in (ff, observer, servo)}, readings)


def _fused_signals(fused, nj: int) -> dict:
    """The logged parts of the fused controller's state: name → (its ``signals`` port, the rows)
    (logged straight from that port: a demultiplexer would be one more system to update at
    every integrator step)."""
    s = fused.slices
    n = s["xa"].start + 4 * nj
    port = fused.GetOutputPort("signals")
    parts = {"x_hat": slice(s["xa"].start, n), "d_hat": slice(n, s["xa"].stop), "v": s["v"], "r": s["r"],
             "u_ff": s["u_ff"], "u_fb": s["u_fb"], "flag": s["flag"]}
    return {name: (port, rows) for name, rows in parts.items()}


def _log_feedback(scenario, nj: int, x_hat, d_hat, u_fb, residual, flag) -> None:
    """Each signal a pair (port, rows): the rows of the port to log, None for all of them."""
    def log(signal, columns):
        port, rows = signal
        scenario.log(port, columns, held=True, rows=rows)

    def size(signal):
        port, rows = signal
        return len(range(port.size())[rows]) if rows is not None else port.size()

    log(x_hat, [f"{name}_hat" for name in state_names(nj)])
    log(d_hat, joint_columns("d", size(d_hat), "_hat"))
    log(u_fb, joint_columns("ufb", nj))
    log(residual, joint_columns("residual", size(residual)))
    log(flag, ["fault_flag"])


def build_tracking(config: ScenarioConfig) -> Scenario:
    """Feedforward (``feedforward.kind``) and feedback (``feedback.kind``) around the arm."""
    ff_kind = config.feedforward.kind
    fb_kind = config.feedback.kind
    plant_kind = config.sim.plant
    if ff_kind == "none" and fb_kind == "none":
        raise UserInputError("feedforward.kind and feedback.kind are both \"none\": nothing drives the arm "
                             "(use the open_loop scenario for a constant torque)")
    builder = DiagramBuilder()
    trajectory = ctl.make_trajectory(config)
    ctl.check_trajectory_fits(config, trajectory)
    model = ctl.controller_model(config)
    if fb_kind == "lqr":
        ctl.lqr_weights(config, model.params)   # a two-joint weight set on another arm: refused before any design
    # A sampling schedule (§9): the simulation's clock is its base tick, the systems follow it.
    schedule = sched.run_schedule(config, model, trajectory)
    timing = sample_hold = clock = None
    run_config = config
    if schedule is not None:
        timing = sched.scheduled_timing(config, model, trajectory, schedule, fb_kind != "none")
        run_config = sched.clock_config(config, schedule)
        from multirate_arm.systems.scheduling.scheduled_observer import ScheduledSampleHold

        clock = timing.clock
        sample_hold = lambda size: ScheduledSampleHold(clock, size)  # noqa: E731
    scenario = Scenario(run_config, builder)
    if plant_kind != "linear":
        arm = add_simulated_arm(builder, run_config, sample_hold, clock)
    else:
        if config.disturbance.torque and any(config.disturbance.torque):
            raise UserInputError("sim.plant = \"linear\" has no disturbance input; set disturbance.torque to zeros")
        if config.plant.gravity:
            raise UserInputError("sim.plant = \"linear\" is the §3 model at q* without gravity; set plant.gravity = "
                                 "false (or sim.plant = \"full\" for the arm under gravity)")
        arm = _LinearArm(builder, run_config, sample_hold, clock)
    scenario.arm = arm
    nj = arm.params.num_joints
    scenario.reference = trajectory

    # Reference (and feedforward torque): the MultirateFeedforward's tables serve both.
    if ff_kind in ("sampled_inverse", "zpetc"):
        ff = (ctl.make_baseline_feedforward(config, model, trajectory) if schedule is None
              else sched.make_scheduled_baseline(config, model, trajectory, schedule))
    else:
        ff = (ctl.make_feedforward(config, model, trajectory) if schedule is None
              else sched.make_scheduled_feedforward(config, model, trajectory, schedule))
    ff.set_name("multirate_feedforward" if ff_kind == "multirate" else
                "reference_generator" if ff_kind == "none" else f"{ff_kind}_feedforward")
    x0 = ff.x_r[0]
    Ts, N = config.timing.Ts, config.timing.N
    # max_error_frames_rad at the same instants i N T_s for every kind (baselines: T_l = T_s, N = 1)
    scenario.facts.update(frame_period_s=Ts * N, sub_period_s=ff.T_s, N=ff.N, cond_Bl=ff.cond_Bl)
    if schedule is not None:   # the longest frame, the shortest sub-period; the segments themselves
        scenario.facts.update(frame_period_s=float(max(schedule.frame_periods)), schedule=schedule.entries(),
                              base_tick_s=schedule.base_tick)

    torques = []
    observer = feedback = monitor = fused = None
    if fb_kind != "none":
        # With the feedforward's model compensation the observer is told what the known model
        # torques along the reference do over each interval, so that d̂ estimates only the
        # unknown disturbance, not friction and rigid-body terms it would follow with lag.
        known_torques = ff_kind == "multirate" and ff.compensation is not None
        # the rest design: observer and feedback gains switched wherever the reference is at rest
        if schedule is None:
            rest = scenario.rest = ctl.rest_design(config, model, trajectory)
            known_table = ctl.known_response_table(config, model, ff.compensation) if known_torques else None
            if rest is not None and known_torques:
                known_table = ctl.rest_known_table(config, model, ff.compensation, rest)
            observer = ctl.make_observer(config, model, x0, known_torques, trajectory, known_table, rest)
        else:
            known_table = sched.known_table(config, model, ff, timing) if known_torques else None
            observer = sched.make_scheduled_observer(config, model, x0, timing, known_table)
        observer.set_name("disturbance_observer")
        disturbance = config.observer.disturbance
        if fb_kind == "lqr":
            feedback = (ctl.make_lqr(config, model, disturbance, rest) if schedule is None
                        else sched.make_scheduled_lqr(config, model, timing, observer))
            feedback.set_name("lqr_servo")
        else:
            feedback = (ctl.make_passivity(config, model, trajectory, feedback_only=ff_kind != "none", rest=rest)
                        if schedule is None
                        else sched.make_scheduled_passivity(config, model, trajectory, timing, ff_kind != "none"))
            feedback.set_name("passivity_controller")
        # judged at every posture where the reference rests (§7.3); the linear plant is the model at q*
        postures = None if plant_kind == "linear" else ctl.rest_postures(config, model, trajectory)
        at: dict = {}
        certificates = (ctl.loop_certificates(config, model, observer, feedback, fb_kind, rest, postures, at)
                        if schedule is None else
                        sched.scheduled_certificates(config, model, observer, fb_kind, timing, feedback, postures, at))
        if plant_kind == "linear":   # no Coulomb friction holds the linear plant: only the free loop applies
            certificates = {k: v for k, v in certificates.items() if "stuck" not in k and "crossed" not in k}
        scenario.facts.update(certificates)
        if postures:
            scenario.facts["certificate_postures_rad"] = [[float(v) for v in q] for q in postures]
            if len(postures) > 1:
                scenario.facts["certificate_worst_posture_rad"] = {k: q for k, q in at.items() if k in certificates}
        ctl.check_certificates(certificates, config, at if postures and len(postures) > 1 else None)
        thresholds = _residual_thresholds(config, arm.params)
        cut = config.faults.reaction == "feedforward_only"
        measurement = config.feedback.measurement
        if config.sim.controller in ("fused", "affine") and schedule is None and _fusable(ff, observer, feedback):
            # the encoders' readings [motor; link] themselves, the measured block chosen inside
            first = {"motor": 0, "link": nj, "both": 0}[measurement]
            fused = builder.AddNamedSystem("fused_controller", _fused_controller(
                ff, observer, feedback, thresholds, cut, with_feedforward=ff_kind != "none",
                kind=config.sim.controller, readings=(2 * nj, first)))
            builder.Connect(arm.encoders.GetOutputPort("readings"), fused.GetInputPort("measured_angles"))
        else:
            builder.AddSystem(ff)
            builder.AddSystem(observer)
            builder.AddSystem(feedback)
            # both: the readings themselves, [motor; link]
            measured = arm.encoders.GetOutputPort("readings" if measurement == "both" else f"{measurement}_angles")
            builder.Connect(measured, observer.GetInputPort("measured_angles"))
            if fb_kind == "lqr" or feedback.HasInputPort("reference_state"):
                builder.Connect(ff.GetOutputPort("reference_state"), feedback.GetInputPort("reference_state"))
            builder.Connect(observer.GetOutputPort("estimated_state"), feedback.GetInputPort("estimated_state"))
            if config.feedback.disturbance_compensation:
                builder.Connect(observer.GetOutputPort("estimated_disturbance"),
                                feedback.GetInputPort("estimated_disturbance"))
            monitor = builder.AddNamedSystem("fault_monitor", FaultMonitor(
                Ts, thresholds, nj, cut_feedback=cut, clock=None if timing is None else timing.clock))
            builder.Connect(observer.GetOutputPort("residual"), monitor.GetInputPort("residual"))
            builder.Connect(feedback.GetOutputPort("torque"), monitor.GetInputPort("feedback_torque"))
            torques.append(monitor.GetOutputPort("gated_torque"))
    else:
        builder.AddSystem(ff)
    if ff_kind != "none" and fused is None:
        torques.insert(0, ff.GetOutputPort("feedforward_torque"))
    scenario.controllers = {s.get_name(): s for s in (ff, observer, feedback) if s is not None}

    if fused is not None:
        command = fused.GetOutputPort("command")
    elif len(torques) == 1:
        command = torques[0]
    else:
        adder = builder.AddNamedSystem("torque_sum", Adder(len(torques), nj))
        for k, port in enumerate(torques):
            builder.Connect(port, adder.get_input_port(k))
        command = adder.get_output_port()
    applied = arm.connect_command(builder, command)

    if fused is not None:
        builder.Connect(applied, fused.GetInputPort("torque"))
    elif observer is not None:
        builder.Connect(applied, observer.GetInputPort("torque"))
        if known_torques and known_table is None:
            builder.Connect(ff.GetOutputPort("known_response"), observer.GetInputPort("known_response"))

    # --- logs ------------------------------------------------------------------------
    scenario.log(arm.link_side_state.get_output_port(), state_names(nj), held=False)
    scenario.log(applied, joint_columns("tau", nj), held=True)
    log_encoder_readings(scenario, arm.encoders, nj)
    if fused is not None:
        signals = _fused_signals(fused, nj)
        if ff_kind != "none":
            port, rows = signals["u_ff"]
            scenario.log(port, joint_columns("uff", nj), held=True, rows=rows)
        _log_feedback(scenario, nj, signals["x_hat"], signals["d_hat"], signals["u_fb"], signals["r"],
                      signals["flag"])
    else:
        if ff_kind != "none":
            scenario.log(ff.GetOutputPort("feedforward_torque"), joint_columns("uff", nj), held=True)
        if observer is not None:
            _log_feedback(scenario, nj, *[(port, None) for port in (
                observer.GetOutputPort("estimated_state"), observer.GetOutputPort("estimated_disturbance"),
                monitor.GetOutputPort("gated_torque"), observer.GetOutputPort("residual"),
                monitor.GetOutputPort("fault_flag"))])

    def initial_state(diagram, context):
        if plant_kind == "linear":
            arm.system.GetMyMutableContextFromRoot(context).SetContinuousState(x0)
        else:
            arm.plant.SetPositionsAndVelocities(arm.plant.GetMyMutableContextFromRoot(context),
                                                arm.indices.drake_state(x0))

    scenario.initial_state = initial_state
    return scenario
