"""Wiring of the simulated arm: plant, friction/disturbance, link-side state, encoders (§1–§2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import MatrixGain, Saturation

from multirate_arm.systems.plant.arm_plant import ArmIndices, add_arm_plant
from multirate_arm.systems.plant.symbolic_plant import add_symbolic_arm_plant
from multirate_arm.systems.plant.encoders import EncoderPorts, add_quantized_encoders
from multirate_arm.systems.plant.friction_disturbance import (FrictionPorts, add_friction_and_disturbance,
                                                              friction_expressions)
from multirate_arm.systems.plant.parameters import ArmParameters
from multirate_arm.systems.plant.sensor_faults import SensorFaults
from multirate_arm.systems.plant.torque_limit_schedule import ScheduledSaturation

from .. import config as cfg
from ..schema import ScenarioConfig


@dataclass
class ArmHandles:
    """The systems of the simulated arm inside a DiagramBuilder, with their meaning."""

    params: ArmParameters
    plant: object
    indices: ArmIndices
    friction: FrictionPorts
    link_side_state: MatrixGain
    encoders: EncoderPorts
    torque_input: object      # input port to connect the commanded link-side torque to (``connect_command``)
    applied_torque: object    # output port of the torque actually applied (after saturation; without a
                              # saturation the command itself, from ``connect_command`` on)
    x0: np.ndarray            # initial link-side state (at rest; springs wound under gravity)
    hold_torque: np.ndarray = None       # G(q0): the torque that holds the arm at rest at sim.q0
    commanded_torque: object = None      # output port of the command before saturation (divergence guard)

    def connect_command(self, builder, command_port):
        """Connect the controller's command (link-side torque) to the arm; the divergence guard
        watches that port. Returns the port of the torque applied."""
        builder.Connect(command_port, self.torque_input)
        self.commanded_torque = command_port
        if self.applied_torque is None:
            self.applied_torque = command_port
        return self.applied_torque


def measured_resolution(config: ScenarioConfig, params: ArmParameters) -> np.ndarray:
    """Resolution [rad] of each encoder channel the observer measures (feedback.measurement)."""
    from multirate_arm.systems.plant.encoders import encoder_resolution

    nj = params.num_joints
    res = encoder_resolution(params, config.sensors.motor_ppr, config.sensors.link_ppr)
    return {"motor": res[:nj], "link": res[nj:], "both": res}[config.feedback.measurement]


def sensor_fault_factory(config: ScenarioConfig, nj: int, clock=None):
    """A factory of the configured ``SensorFaults`` (or None when every fault is off); ``clock``:
    a schedule's ``SampleClock`` (its sample instants are the readings a glitch falls on)."""
    f = config.faults
    stuck = (f.stuck_t, f.stuck_channel) if f.stuck_t >= 0 else None
    glitch = (f.glitch_t, f.glitch_channel, f.glitch_counts) if f.glitch_t >= 0 else None
    noise = (f.noise_t, f.noise_counts, f.seed) if f.noise_t >= 0 else None
    if stuck is None and glitch is None and noise is None:
        return None
    Ts = config.timing.Ts
    names = [f"motor{i + 1}" for i in range(nj)] + [f"link{i + 1}" for i in range(nj)]
    t_final = config.sim.t_final
    instant = None if clock is None else clock.first_instant_at_or_after
    return lambda resolution: SensorFaults(Ts, resolution, names, t_final, stuck, glitch, noise, instant)


def add_encoders(builder, config: ScenarioConfig, params: ArmParameters, link_side_state_port,
                 sample_hold=None, clock=None) -> EncoderPorts:
    """``sample_hold``: the sampler factory of a schedule (``add_quantized_encoders``), default a ZOH
    at T_s, left out where the logger records at T_s itself (``log_encoder_readings``); ``clock``:
    the schedule's ``SampleClock`` (``sensor_fault_factory``)."""
    from .simulation import internal_log_period

    encoders = add_quantized_encoders(builder, params, config.sensors.motor_ppr, config.sensors.link_ppr,
                                      config.timing.Ts, faults=sensor_fault_factory(config, params.num_joints, clock),
                                      sample_hold=sample_hold, hold=internal_log_period(config) != config.timing.Ts)
    builder.Connect(link_side_state_port, encoders.GetInputPort("link_side_state"))
    return encoders


def joint_columns(prefix: str, count: int, suffix: str = "") -> list[str]:
    """log.csv column names, one per joint (or channel): ``prefix1suffix``, ``prefix2suffix``, …"""
    return [f"{prefix}{i + 1}{suffix}" for i in range(count)]


def log_encoder_readings(scenario, encoders: EncoderPorts, nj: int) -> None:
    """The log's ``enc_motor*``, ``enc_link*`` columns: the readings held from each sample kT_s.
    Without a sampler (``add_encoders``) they are the unsampled readings recorded at kT_s by the
    logger at T_s, which are the values a sampler would latch at kT_s (bit for bit: both are the
    quantizer's output at the same state and time, before that instant's discrete updates)."""
    columns = joint_columns("enc_motor", nj) + joint_columns("enc_link", nj)
    held = encoders.GetOutputPort("held_readings")
    if held is not None:
        scenario.log(held, columns, held=True)
    else:
        scenario.log(encoders.GetOutputPort("readings"), columns, held=False)


def add_torque_saturation(builder, config: ScenarioConfig, params: ArmParameters, actuation_port):
    """Saturation at plant.torque_limit (and a limit drop fault); returns (input, applied) ports."""
    limit = np.asarray(params.torque_limit)
    f = config.faults
    if f.torque_limit_t >= 0:
        sat = builder.AddNamedSystem("torque_saturation", ScheduledSaturation(
            limit, list(config.faults.torque_limit), f.torque_limit_t))
    elif np.all(np.isinf(limit)):
        return actuation_port, None
    else:
        sat = builder.AddNamedSystem("torque_saturation", Saturation(-limit, limit))
    builder.Connect(sat.get_output_port(), actuation_port)
    return sat.get_input_port(), sat.get_output_port()


def gravity_equilibrium(plant, indices: ArmIndices, params: ArmParameters, q0) -> tuple[np.ndarray, np.ndarray]:
    """(x0, τ_hold) at rest at link angles q0 under the plant's gravity (DESIGN §10): the springs
    carry G(q0), K(φ0 − q0) = G(q0), and the motor torque that holds the arm is τ = G(q0).

    G(q0) = −τ_g on the spring (link) coordinates, Drake's ``CalcGravityGeneralizedForces`` at
    φ = q0, δ = 0 (the links' gravity acts on q = φ + δ). Without gravity φ0 = q0, τ_hold = 0."""
    nj = params.num_joints
    q0 = np.asarray(q0, dtype=float).reshape(nj)
    context = plant.CreateDefaultContext()
    x_rest = np.concatenate([q0, q0, np.zeros(2 * nj)])
    plant.SetPositionsAndVelocities(context, indices.drake_state(x_rest))
    G = -plant.CalcGravityGeneralizedForces(context)[indices.spring_velocities]
    phi0 = q0 + G / np.asarray(params.k)
    return np.concatenate([phi0, q0, np.zeros(2 * nj)]), G


def add_simulated_arm(builder: DiagramBuilder, config: ScenarioConfig, sample_hold=None, clock=None) -> ArmHandles:
    """Add the full nonlinear arm of ``config`` (plant.*, sensors.*, disturbance.*, sim.q0).

    The plant is the generated two-link arm, the flexible form of a rigid ``plant.urdf``
    (``params.rigid_urdf``, DESIGN §10) or an already-flexible ``plant.urdf``, its systems added
    to ``builder`` flat (no sub-diagram: Drake's change propagation costs a nested diagram about
    0.5 µs per integrator step, each system 0.3 µs). The command (``ArmHandles.connect_command``,
    watched by the divergence guard) passes the saturation at
    ``params.torque_limit`` (the URDF's effort limits unless plant.torque_limit overrides
    them); ``applied_torque`` is what the plant receives (the command itself where nothing
    saturates, once connected). ``x0``: rest at sim.q0 at the
    gravity equilibrium, ``hold_torque`` G(q0) its holding torque. ``sample_hold``, ``clock``: see
    :func:`add_encoders`."""
    params = cfg.arm_parameters(config, "plant")
    urdf_path = None if params.rigid_urdf else (config.plant.urdf or None)
    if params.rigid_urdf and config.sim.plant != "symbolic":   # the converted text `urdf` writes
        plant, indices = add_arm_plant(builder, params, name="flexible_arm", urdf_path=config.plant.urdf,
                                       urdf_text=cfg.flexible_arm(config, "plant").urdf)
    elif config.sim.plant == "symbolic":   # the friction law inside the plant's equations
        plant, indices = add_symbolic_arm_plant(builder, params, name="flexible_arm", urdf_path=urdf_path,
                                                friction=friction_expressions)
    else:
        plant, indices = add_arm_plant(builder, params, name="flexible_arm", urdf_path=urdf_path)
    d = config.disturbance
    friction = add_friction_and_disturbance(builder, params, indices, list(config.disturbance.torque),
                                            t_on=float(d.t_on), side=d.side,
                                            friction=not getattr(plant, "includes_friction", False))
    if friction.plant_state is not None:
        builder.Connect(plant.get_state_output_port(), friction.plant_state)
    builder.Connect(friction.generalized_force, plant.get_applied_generalized_force_input_port())
    link_state = builder.AddNamedSystem("link_side_state", MatrixGain(indices.link_side_map()))
    builder.Connect(plant.get_state_output_port(), link_state.get_input_port())
    encoders = add_encoders(builder, config, params, link_state.get_output_port(), sample_hold, clock)
    saturation_input, applied = add_torque_saturation(builder, config, params, plant.get_actuation_input_port())
    if isinstance(plant, MultibodyPlant):
        x0, hold = gravity_equilibrium(plant, indices, params, list(config.sim.q0))
    else:   # the symbolic plant: the same equilibrium from the MultibodyPlant of the same URDF
        model_plant, model_indices = add_arm_plant(None, params, urdf_path=urdf_path)
        x0, hold = gravity_equilibrium(model_plant, model_indices, params, list(config.sim.q0))
    return ArmHandles(params, plant, indices, friction, link_state, encoders, saturation_input, applied, x0, hold)
