"""Quantized, sampled motor and link encoders (DESIGN §2).

``RotaryEncoders`` quantizes the link-side motor angles φ_i (resolution 2π/(ppr_motor · n_i),
the motor encoder referred to the link side) and link angles q_i (resolution 2π/ppr_link); a
``ZeroOrderHold`` at T_s samples them. Input ``link_side_state`` x = [φ, q, φ', q'].

``add_quantized_encoders`` adds these systems to a builder (the arm diagram: flat, no
sub-diagram, DESIGN §7.4). Its ports (``EncoderPorts``): ``readings`` [motor; link] (quantized,
unsampled: a discrete controller's periodic event samples them at its own instants),
``motor_angles`` and ``link_angles`` (its halves, a ``Demultiplexer`` added when first asked
for), ``held_readings`` (the readings at the last sample instant kT_s, held; None where the
arm diagram leaves the sampler out because only a logger at T_s would read it).
``QuantizedEncoders`` is the same as one Diagram with the outputs ``motor_angles``,
``link_angles``, ``held_motor_angles`` and ``held_link_angles``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import Demultiplexer, ZeroOrderHold
from pydrake.systems.sensors import RotaryEncoders

from ..errors import UserInputError
from .parameters import ArmParameters


#: the largest tick count per revolution RotaryEncoders takes (a C++ int)
MAX_TICKS = 2**31 - 1


def encoder_ticks(params: ArmParameters, motor_ppr: int, link_ppr: int) -> np.ndarray:
    """Ticks per link-side revolution: motor channels ppr_motor·n_i, link channels ppr_link."""
    for name, v in (("sensors.motor_ppr", motor_ppr), ("sensors.link_ppr", link_ppr)):
        if int(v) != v or v <= 0:
            raise UserInputError(f"{name} = {v}: must be a positive integer [pulses/rev]")
    ticks = [motor_ppr * g for g in params.n] + [link_ppr] * params.num_joints
    for j, t in enumerate(ticks[: params.num_joints]):
        if not (math.isfinite(t) and round(t) >= 1):
            raise UserInputError(f"sensors.motor_ppr · plant.n[{j}] = {t:g}: must be at least one tick per link "
                                 "revolution (plant.n is the gear ratio, e.g. 50 or 160)")
        if abs(t - round(t)) > 1e-9:
            raise UserInputError(
                f"sensors.motor_ppr · plant.n[{j}] = {t}: must be a whole number of ticks per link revolution")
    for j, t in enumerate(ticks):
        if round(t) > MAX_TICKS:
            what = f"sensors.motor_ppr · plant.n[{j}]" if j < params.num_joints else "sensors.link_ppr"
            shown = round(t) if t < 1e15 else f"{t:.6g}"
            raise UserInputError(f"{what} = {shown} ticks per link revolution: at most {MAX_TICKS} "
                                 "(Drake's RotaryEncoders counts in a 32-bit integer)")
    return np.array([int(round(t)) for t in ticks])


def encoder_resolution(params: ArmParameters, motor_ppr: int, link_ppr: int) -> np.ndarray:
    """Link-side resolution [rad] of [motor encoders; link encoders]."""
    return 2 * np.pi / encoder_ticks(params, motor_ppr, link_ppr)


@dataclass
class EncoderPorts:
    """The encoder systems of ``add_quantized_encoders`` in a builder: the input port
    ``link_side_state`` and the output ports ``readings``, ``held_readings`` (or None),
    ``motor_angles`` and ``link_angles`` (module doc); ``resolution`` [rad] per channel."""

    builder: DiagramBuilder
    inputs: dict
    outputs: dict
    resolution: np.ndarray
    num_joints: int

    # the port API of the ``QuantizedEncoders`` diagram, for code that takes either
    def GetInputPort(self, name: str):
        if name not in self.inputs:
            raise KeyError(f"the encoders have no input port {name!r}; they have: {', '.join(self.inputs)}")
        return self.inputs[name]

    def GetOutputPort(self, name: str):
        if name in ("motor_angles", "link_angles") and name not in self.outputs:
            if self.builder.already_built():
                raise KeyError(f"the encoders of this built diagram have no {name!r} port: nothing read it, so the "
                               "readings were not split; use 'readings' ([motor; link])")
            nj = self.num_joints   # the halves of the readings, split when first asked for (before Build)
            split = self.builder.AddNamedSystem("encoder_channels", Demultiplexer([nj, nj]))
            self.builder.Connect(self.outputs["readings"], split.get_input_port())
            self.outputs.update(motor_angles=split.get_output_port(0), link_angles=split.get_output_port(1))
        if name not in self.outputs:
            names = [*self.outputs, *(n for n in ("motor_angles", "link_angles") if n not in self.outputs)]
            raise KeyError(f"the encoders have no output port {name!r}; they have: {', '.join(names)}")
        return self.outputs[name]


def add_quantized_encoders(builder: DiagramBuilder, params: ArmParameters, motor_ppr: int, link_ppr: int,
                           Ts: float, faults=None, sample_hold=None, hold: bool = True) -> EncoderPorts:
    """Add the encoders of the module doc to ``builder`` (flat: no sub-diagram, whose change
    propagation costs Drake about 0.5 µs per integrator step). ``faults``: an optional factory
    f(resolution) of a ``SensorFaults`` system inserted after the quantizer (everything
    downstream reads the faulty readings). ``sample_hold``: an optional factory f(size) of the
    sampler (one vector input, one output), default ``ZeroOrderHold(Ts, size)``; a sampling
    schedule passes one that holds the readings of its own sample instants (DESIGN §9).
    ``hold = False``: no sampler (``held_readings`` None) where nothing but a logger at T_s reads
    the held readings (it records at kT_s the readings the sampler would latch then)."""
    nj = params.num_joints
    ticks = encoder_ticks(params, motor_ppr, link_ppr)
    quantizer = builder.AddNamedSystem(
        "encoders", RotaryEncoders(4 * nj, list(range(2 * nj)), [int(t) for t in ticks]))
    readings = quantizer.get_output_port()
    if faults is not None:
        fault_system = builder.AddNamedSystem("sensor_faults", faults(2 * np.pi / ticks))
        builder.Connect(readings, fault_system.get_input_port())
        readings = fault_system.get_output_port()
    held = None
    if hold or sample_hold is not None:
        sampler = builder.AddNamedSystem("encoder_sample_and_hold", ZeroOrderHold(Ts, 2 * nj) if sample_hold is None
                                         else sample_hold(2 * nj))
        builder.Connect(readings, sampler.get_input_port())
        held = sampler.get_output_port()
    return EncoderPorts(builder, {"link_side_state": quantizer.get_input_port()},
                        {"readings": readings, "held_readings": held}, 2 * np.pi / ticks, nj)


class QuantizedEncoders(Diagram):
    """Motor and link encoders: quantized by RotaryEncoders, sampled by a ZeroOrderHold at T_s
    (the systems of ``add_quantized_encoders`` as one Diagram, with its sampler, for use on its
    own; the arm diagram adds them flat). ``faults``, ``sample_hold`` as ``add_quantized_encoders``."""

    def __init__(self, params: ArmParameters, motor_ppr: int, link_ppr: int, Ts: float, faults=None,
                 sample_hold=None):
        super().__init__()
        nj = params.num_joints
        builder = DiagramBuilder()
        ports = add_quantized_encoders(builder, params, motor_ppr, link_ppr, Ts, faults, sample_hold)
        split_held = builder.AddNamedSystem("split_held", Demultiplexer([nj, nj]))
        builder.Connect(ports.outputs["held_readings"], split_held.get_input_port())
        builder.ExportInput(ports.inputs["link_side_state"], "link_side_state")
        builder.ExportOutput(ports.GetOutputPort("motor_angles"), "motor_angles")
        builder.ExportOutput(ports.GetOutputPort("link_angles"), "link_angles")
        builder.ExportOutput(split_held.get_output_port(0), "held_motor_angles")
        builder.ExportOutput(split_held.get_output_port(1), "held_link_angles")
        builder.BuildInto(self)
        self.resolution = ports.resolution
