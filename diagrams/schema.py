"""The configuration schema: one frozen dataclass per TOML table (DESIGN §12).

Every key is a dataclass field declared with :func:`setting`: its default, unit, allowed values,
rule and one-line doc live here and nowhere else. ``scenarios/defaults.toml`` is generated from
this module (``python -m multirate_arm.diagrams.schema > diagrams/scenarios/defaults.toml``) and a
test checks the shipped file against it.

:func:`parse` turns a merged raw table (defaults ← scenario ← ``--config`` ← ``--set``) into a
:class:`ScenarioConfig`, checking every value once; everything downstream receives typed
sections (``config.timing.Ts`` …), never raw dicts. Checks that need a design (cond(B_l), the
number of LQR weights, a trajectory that fits the run) stay with the design that needs them.
"""

from __future__ import annotations

import math
import re
from dataclasses import MISSING, dataclass, field, fields, make_dataclass

from multirate_arm.systems.errors import UserInputError

INF = math.inf


def setting(default, doc: str, unit: str = "", allowed=(), rule: str = ""):
    """A configuration field.

    rule: ``positive`` (> 0), ``nonnegative`` (≥ 0), ``positive_or_zero_auto`` (0 or > 0),
    ``fraction`` (in [0, 1)), ``unit_interval`` (in (0, 1]), ``unit_closed`` (in [0, 1]), ``unit_open`` (in
    (0, 1)), ``positive_int``,
    ``nonnegative_int`` (a seed), ``numbers`` (a list of finite numbers), ``joint_rows`` (rows of
    one finite number per joint), ``candidates`` ([[T_s > 0, integer N >= 1], ...]), ``joint_vector``
    (one value per joint, or a scalar broadcast to every joint), ``positive_joint_vector``, ``nonnegative_joint_vector``,
    ``optional_positive_joint_vector`` ([] or a positive joint vector), ``positive_limit_joint_vector`` (a
    positive joint vector in which inf means no limit; every other joint vector is finite), ``time``
    (a start time; negative means off), ``run_name`` (a folder name: no / or \\ or control character,
    not . or ..), ``counts`` (encoder counts within ±MAX_COUNTS), ``nonnegative_counts`` (in
    [0, MAX_COUNTS]), ``error_fraction`` (in [0, 10]), ``gravity`` (3 finite numbers of magnitude at
    most MAX_GRAVITY) or ``""`` (type only).
    """
    return field(default=default, metadata={"doc": doc, "unit": unit, "allowed": tuple(allowed), "rule": rule})


def _vector(*values):
    return tuple(float(v) for v in values)


# --- the tables ----------------------------------------------------------------------------------
class Section:
    """Base of the configuration's sections: ``items()`` lists the keys that are set (a [model]
    key left None, "as the plant", is not)."""

    def items(self):
        return [(f.name, getattr(self, f.name)) for f in fields(self) if getattr(self, f.name) is not None]


@dataclass(frozen=True)
class ScenarioSection(Section):
    """[scenario] What the run is."""

    name: str = setting("", "the run's name (default: the scenario's name or file stem); also its folder under runs/",
                        rule="run_name")
    kind: str = setting("", "which diagram the scenario builds (set by the scenario file)",
                        allowed=("", "open_loop", "tracking"))
    description: str = setting("", "one line saying what the scenario shows")


@dataclass(frozen=True)
class PlantSection(Section):
    """[plant] The simulated arm: Table 1 of the paper and the geometry that realises it (§1).
    Link-side units: motor angles divided by the gear ratio, torques multiplied by it."""

    Mr1: float = setting(2.21, "Table 1 inertia parameter Mr1", "kg m^2", rule="positive")
    Mr2: float = setting(0.42, "Table 1 inertia parameter Mr2", "kg m^2", rule="positive")
    R: float = setting(0.2, "Table 1 coupling inertia R = m2 l1 lc2", "kg m^2", rule="positive")
    l1: float = setting(0.4, "link 1 length", "m", rule="positive")
    lc1: float = setting(0.2, "link 1 centre of mass from joint 1 (matters with gravity only)", "m",
                         rule="nonnegative")
    m1: float = setting(5.0, "link 1 mass (matters with gravity only)", "kg", rule="positive")
    lc2: float = setting(0.2, "link 2 centre of mass from joint 2; m2 = R/(l1 lc2)", "m", rule="positive")
    Im: tuple = setting(_vector(2.45e-4, 7.62e-5), "rotor inertia", "kg m^2", rule="positive_joint_vector")
    n: tuple = setting(_vector(161, 121), "gear ratio", "-", rule="positive_joint_vector")
    Dm: tuple = setting(_vector(15.88, 6.52), "motor viscous damping", "N m s/rad",
                        rule="nonnegative_joint_vector")
    Dr: tuple = setting(_vector(15.88, 6.52), "link viscous friction", "N m s/rad",
                        rule="nonnegative_joint_vector")
    DmC: tuple = setting(_vector(9.53, 8.48), "motor Coulomb friction", "N m", rule="nonnegative_joint_vector")
    DrC: tuple = setting(_vector(18.39, 8.66), "link Coulomb friction", "N m", rule="nonnegative_joint_vector")
    k: tuple = setting(_vector(10000, 3000), "gear stiffness", "N m/rad", rule="positive_joint_vector")
    dn: tuple = setting(_vector(15.88, 6.52), "gear damping", "N m s/rad", rule="nonnegative_joint_vector")
    friction: bool = setting(True, "Coulomb friction on (viscous terms are always on)")
    coulomb_velocity: float = setting(0.01, "tanh smoothing velocity eps of the Coulomb friction", "rad/s",
                                      rule="positive")
    gravity: bool = setting(False, "true: gravity along plant.gravity_vector (the two-link arm then moves in "
                                   "a vertical plane; the arm starts at its gravity equilibrium, springs wound)")
    gravity_vector: tuple = setting(_vector(0, 0, -9.81), "gravity acceleration in the world frame when "
                                                           "plant.gravity = true", "m/s^2", rule="gravity")
    torque_limit: tuple = setting((INF, INF), "symmetric link-side torque limit; inf everywhere: the URDF's "
                                              "effort limits (none for the generated arm)", "N m",
                                  rule="positive_limit_joint_vector")
    urdf: str = setting("", "your arm's URDF instead of the two-link arm generated from these parameters: a "
                            "rigid URDF (revolute joints, link inertias; converted to the flexible form, DESIGN "
                            "§10) or one already with motor_i / spring_i joints; a relative path is relative to "
                            "the TOML file naming it (to the current directory in --set), saved absolute")
    joints: tuple = setting((), "with a rigid plant.urdf (or model.urdf, for the model; refused without one): "
                                "the joints to control, in order; [] = every revolute joint in tree order",
                            rule="names")
    locked_positions: tuple = setting((), "with a rigid plant.urdf (or model.urdf, for the model; refused without "
                                          "one): positions at which the other joints are welded, {joint = value} or "
                                          "[[joint, value], ...]; default 0", "rad", rule="locked")
    base_pose: tuple = setting(_vector(0, 0, 0, 0, 0, 0), "with a rigid plant.urdf (or model.urdf, for the model; "
                                                          "refused without one): pose of the URDF's base in the "
                                                          "world, [x, y, z, roll, pitch, yaw]", "m, rad",
                               rule="vector6")


@dataclass(frozen=True)
class SensorsSection(Section):
    """[sensors] Quantized encoders, sampled at T_s (§2)."""

    motor_ppr: int = setting(8192, "motor encoder pulses per motor revolution (Table 1 prints 8,196)",
                             "pulses/rev", rule="positive_int")
    link_ppr: int = setting(1382400, "link encoder pulses per revolution", "pulses/rev", rule="positive_int")


@dataclass(frozen=True)
class TimingSection(Section):
    """[timing] The controllers' sampling (§3, §4)."""

    Ts: float = setting(0.002, "controller (sub-)sampling period T_s", "s", rule="positive")
    N: int = setting(4, "sub-inputs per frame, T_l = N T_s; must equal n/m = 4", "-", rule="positive_int")
    # The automatic schedule along the path (§9, `multirate-arm schedule`): per window of the
    # reference, the longest candidate whose predicted tracking error stays within the tolerance.
    candidates: tuple = setting(((0.001, 4), (0.002, 4), (0.004, 4), (0.008, 4)),
                                "schedule candidates [[sub-period T_s in s, N], ...]", "s, -", rule="candidates")
    tolerance: float = setting(2e-3, "automatic schedule: predicted max tracking error allowed per window",
                               "rad", rule="positive")
    min_dwell: float = setting(0.05, "automatic schedule: shortest segment (rounded up to whole frames)", "s",
                               rule="positive")
    model_error: float = setting(0.1, "automatic schedule: fraction of M(q) q''_ref the model may get wrong",
                                 "-", rule="error_fraction")
    friction_error: float = setting(0.1, "automatic schedule: fraction of the Coulomb friction the model may "
                                         "get wrong", "-", rule="error_fraction")
    # A run on a sampling schedule (§9): every discrete system follows it; [] is the fixed (Ts, N) above.
    schedule: tuple = setting((), "sampling schedule of the run: [] (the fixed timing.Ts, timing.N), [[start "
                                  "time, sub-period T_s, N], ...] (first start 0, switches on frame boundaries of "
                                  "both neighbours) or \"auto\" (the automatic schedule from timing.candidates)",
                              "s, s, -", rule="schedule")
    base_tick: float = setting(0.0, "controller clock of a schedule, every period a whole multiple of it; 0: the "
                                    "smallest sub-period of the schedule (or of timing.candidates with \"auto\")",
                               "s", rule="positive_or_zero_auto")


#: Drake's integration schemes (pydrake.systems.analysis.GetIntegrationSchemes(); a test checks)
INTEGRATORS = ("bogacki_shampine3", "cenic", "explicit_euler", "implicit_euler", "radau1", "radau3", "runge_kutta2",
               "runge_kutta3", "runge_kutta5", "semi_explicit_euler", "velocity_implicit_euler")


@dataclass(frozen=True)
class SimSection(Section):
    """[sim] The simulation (Drake's Simulator, integrator settings as Drake's SimulatorConfig)."""

    plant: str = setting("full", "full: the Drake MultibodyPlant of §1; symbolic: the same equations (and "
                                 "the friction law) from the MultibodyPlant as a C++ SymbolicVectorSystem "
                                 "(faster; up to 2 joints, "
                                 "else the MultibodyPlant with a note); linear: the §3 model as a Drake "
                                 "LinearSystem", allowed=("full", "symbolic", "linear"))
    t_final: float = setting(2.0, "simulated time", "s", rule="positive")
    controller: str = setting("affine", "affine: the feedforward, observer, LQR servo and fault latch as one "
                                        "affine map per T_s, one matrix-vector product (AffineFusedController, "
                                        "DESIGN §7.4; each update equal to fused to rounding, a run within a few "
                                        "link-encoder counts of it); fused: the same equations as "
                                        "the blocks' own operations in their order (FusedController, bit-identical "
                                        "to systems); systems: one LeafSystem per block (the reference); the "
                                        "passivity controller and a sampling schedule run their own systems",
                                 allowed=("affine", "fused", "systems"))
    integrator: str = setting("runge_kutta3", "integration scheme (Drake's; cenic is refused: its integrator "
                                              "needs a SceneGraph and a mass on every body). On the flagship at "
                                              "the default step, link-encoder counts off an exact integration: "
                                              "runge_kutta3 0.06, bogacki_shampine3 0.07, runge_kutta2 0.15, "
                                              "runge_kutta5 0.001, explicit_euler 11, semi_explicit_euler 9 "
                                              "(first order; DESIGN §10)",
                              allowed=INTEGRATORS)
    fixed_step: bool = setting(True, "true: steps of exactly sim.max_step (faster and, at T_s/4, more "
                                     "accurate than error control on the two-link arm); an arm from its "
                                     "URDF with sim.max_step = 0 whose stiffest mode needs a shorter RK3 step "
                                     "uses error control instead")
    accuracy: float = setting(1e-6, "integrator target accuracy (error-controlled integrators with "
                                    "fixed_step = false; the Newton tolerance of implicit_euler, radau1, "
                                    "radau3 and velocity_implicit_euler at fixed steps)", rule="unit_open")
    max_step: float = setting(0.0, "integrator (maximum) step; 0 means T_s/4, shortened to T_s/m where the arm's "
                                   "stiffest mode needs it (on the two-link arm at most 0.504 ms: 0.5 ms at T_s = 4 ms, DESIGN §10)",
                              "s", rule="positive_or_zero_auto")
    max_abs_angle: float = setting(20.0, "divergence guard: stop when |phi| or |q| exceeds this (checked at "
                                         "every frame instant, T_l = N T_s)", "rad", rule="positive")
    max_abs_velocity: float = setting(500.0, "divergence guard: stop when |phi'| or |q'| exceeds this (checked at "
                                             "every frame instant, T_l = N T_s)", "rad/s", rule="positive")
    q0: tuple = setting(_vector(0, 0), "initial link angles; the arm starts at rest, springs relaxed", "rad",
                        rule="joint_vector")
    log_period: float = setting(0.0, "logging period; 0 means T_s. The metrics are taken at the logged rows: "
                                       "coarser than T_s, a maximum between two rows is not seen (a warning "
                                       "says so)", "s", rule="positive_or_zero_auto")


@dataclass(frozen=True)
class InputSection(Section):
    """[input] Open loop."""

    torque: tuple = setting(_vector(0, 0), "open loop: constant link-side torque", "N m", rule="joint_vector")


@dataclass(frozen=True)
class DisturbanceSection(Section):
    """[disturbance] A step disturbance torque (§1)."""

    torque: tuple = setting(_vector(0, 0), "step disturbance torque", "N m", rule="joint_vector")
    t_on: float = setting(0.5, "step time", "s", rule="nonnegative")
    side: str = setting("link", "where the disturbance acts", allowed=("link", "motor"))


@dataclass(frozen=True)
class TrajectorySection(Section):
    """[trajectory] Desired link motion y_d(t): a rest-to-rest move per joint from sim.q0 (§8
    flagship), or, when waypoints is not empty, point-to-point moves through waypoints at
    waypoint_times."""

    profile: str = setting("septic", "septic (C3) | nonic (C4) | quintic (C2)",
                           allowed=("septic", "nonic", "quintic"))
    amplitude: tuple = setting(_vector(1.0, 0.5), "move per joint", "rad", rule="joint_vector")
    t_start: tuple = setting(_vector(0.1, 0.1), "start of the move per joint", "s", rule="joint_vector")
    duration: tuple = setting(_vector(1.0, 1.0), "duration of the move per joint", "s", rule="joint_vector")
    waypoints: tuple = setting((), "e.g. [[0.0, 0.0], [0.5, 0.2], [1.0, 0.5]] (the first must be sim.q0)", "rad",
                               rule="joint_rows")
    waypoint_times: tuple = setting((), "e.g. [0.1, 0.6, 1.2], increasing", "s", rule="numbers")


@dataclass(frozen=True)
class FeedforwardSection(Section):
    """[feedforward] The multirate PTC feedforward (§4, §5) or a single-rate baseline (§8)."""

    kind: str = setting("multirate", "multirate | sampled_inverse | zpetc (single-rate baselines, §8) | none",
                        allowed=("multirate", "sampled_inverse", "zpetc", "none"))
    method: int = setting(2, "1: canonical coordinates (seed Method 1), 2: physical model (Method 2)",
                          allowed=(1, 2))
    reference: str = setting("exact", "exact (flat-output filter with V1) | seed (the paper's Eq. 43-46, "
                                      "V1 dropped)", allowed=("exact", "seed"))
    compensation: str = setting("full", "none | friction | full: known model torques along the reference "
                                        "(model_compensation)", allowed=("none", "friction", "full"))
    max_condition: float = setting(1e9, "largest cond(B_l) accepted", rule="positive")
    advance: float = setting(0.0, "sampled_inverse: u(k) = u_r((k + advance) T_s); 0.5 = half-sample "
                                  "advance (ZOH delay)", "T_s", rule="fraction")
    zpetc_radius: float = setting(1.0, "zpetc: zeros with |z| >= zpetc_radius are not cancelled",
                                  rule="unit_interval")


@dataclass(frozen=True)
class FeedbackSection(Section):
    """[feedback] LQR servo on the observer's estimate or passivity-based feedback (§7)."""

    kind: str = setting("lqr", "lqr | passivity | none", allowed=("lqr", "passivity", "none"))
    measurement: str = setting("motor", "what the observer measures: motor | link | both (encoders)",
                               allowed=("motor", "link", "both"))
    weights: str = setting("auto", "LQR weights when Q/R are empty: auto (settling on a two-joint arm, "
                                   "stiffness on any other) | stiffness (the rule for any arm: errors weighed as "
                                   "the gear spring's torque k_i e, DESIGN §7.1) | settling (two joints: tuned, "
                                   "integrals 2e11, 2.5e10) | tuned (earlier default) | table2 (Table 2, mapped) "
                                   "| robust (slow, certified)",
                           allowed=("auto", "stiffness", "settling", "tuned", "table2", "robust"))
    Q: tuple = setting((), "LQR weights on [phi, q, phi', q' errors; integral of q error], 5 per joint: "
                           "10 values (diagonal) or 10x10 on two joints, 5n or 5n x 5n on n")
    R: tuple = setting((), "LQR input weights: one per joint (2 on two joints) or n x n")
    design_friction_slope: float = setting(0.0, "observer and LQR designed on the dampings D + s DC/eps (s in "
                                                "[0, 1]; 0: free arm, 1: motors stuck)", rule="unit_closed")
    at_rest: str = setting("certified", "observer + feedback design wherever the reference is at rest (bumpless "
                                        "switch; passivity: its rest gains): certified (certified on the held and "
                                        "stuck arm; passivity on an arm of other than two joints: its moving "
                                        "design throughout, judged on the held arms) | friction (predicts through the Coulomb law, gains scheduled on the "
                                        "estimate's friction slope, DESIGN §7.5: fast on the nominal model, not robust "
                                        "to its errors; two-joint arm, LQR; passivity: as certified) | stuck "
                                        "(Kalman + these weights on the stuck arm) | same",
                           allowed=("certified", "friction", "stuck", "same"))
    rest_speed: float = setting(1.0, "the rest design runs wherever every joint's reference speed is <= this "
                                     "times plant.coulomb_velocity (the steep part of the Coulomb law; 0: only "
                                     "where the reference is exactly at rest)", rule="nonnegative")
    disturbance_compensation: bool = setting(True, "subtract the observer's estimate of the unknown disturbance "
                                                   "(LQR and passivity)")
    # The passivity gains, one per joint (the diagonal; a full matrix through the Python API,
    # passivity_controller.positive_definite_gain): an arm from its URDF takes the first value on
    # every joint unless given.
    Lambda: tuple = setting(_vector(8, 11), "passivity: sliding-surface gain per joint", "1/s",
                            rule="positive_joint_vector")
    KD: tuple = setting(_vector(330, 70), "passivity: damping gain per joint", "N m s/rad",
                        rule="positive_joint_vector")
    KI: tuple = setting(_vector(4000, 2000), "passivity: integral (disturbance-estimate) gain per joint",
                        "N m/rad", rule="positive_joint_vector")
    passivity_rates: str = setting("motor", "passivity: the rates in the law: motor (the link reference's rate plus "
                                            "the motor's rate error, collocated damping; DESIGN §7.2) | link (the "
                                            "estimated link rates, as the paper's law; with the paper's "
                                            "gains Lambda = 10, KD = [50, 15], KI = [200, 60])", allowed=("motor", "link"))


@dataclass(frozen=True)
class ObserverSection(Section):
    """[observer] The disturbance observer (§6)."""

    poles: tuple = setting((), "discrete error-dynamics poles (10 for the link disturbance model); "
                               "[] = Table 2 + 0.66, 0.67")
    disturbance: str = setting("link", "where the observer's constant disturbance acts: link | motor | both",
                               allowed=("link", "motor", "both"))
    gain: str = setting("kalman", "kalman (encoder quantization D^2/12, disturbance_noise; unique) | poles "
                                  "(placed at observer.poles; Table 2's clustered poles leave the gain set by "
                                  "rounding, DESIGN §6)", allowed=("kalman", "poles"))
    disturbance_noise: tuple = setting((), "kalman: random-walk intensity of each joint's disturbance; [] = "
                                           "[300, 40] on a two-joint arm, on any other the friction rule "
                                           "(DmC + DrC)^2 / 16 s per joint (DESIGN §6)", "(N m)^2/s",
                                       rule="optional_positive_joint_vector")
    torque_noise: float = setting(0.001, "kalman: unmodelled motor torque, process covariance Ts*q*B*B' on the "
                                       "plant states", "(N m)^2 s", rule="nonnegative")
    friction_at_rest: bool = setting(False, "true: while the reference is at rest, predict with the Coulomb "
                                            "friction's slope DC/eps (the large damping near zero velocity)")


@dataclass(frozen=True)
class FaultsSection(Section):
    """[faults] Each fault starts at its time; a negative time means the fault is off."""

    stuck_t: float = setting(-1.0, "encoder stuck at its last reading from this time", "s", rule="time")
    stuck_channel: str = setting("motor1", "the stuck encoder", allowed=("motor1", "motor2", "link1", "link2"))
    glitch_t: float = setting(-1.0, "one reading off by glitch_counts: the sample at this time, or the first after it", "s", rule="time")
    glitch_channel: str = setting("motor1", "the glitching encoder", allowed=("motor1", "motor2", "link1", "link2"))
    glitch_counts: float = setting(200.0, "size of the glitch", "encoder counts", rule="counts")
    noise_t: float = setting(-1.0, "Gaussian measurement noise on every encoder from this time", "s", rule="time")
    noise_counts: float = setting(1.0, "noise standard deviation", "encoder counts", rule="nonnegative_counts")
    seed: int = setting(0, "noise seed (same seed, same run)", rule="nonnegative_int")
    torque_limit_t: float = setting(-1.0, "the torque limit drops to faults.torque_limit at this time", "s",
                                    rule="time")
    torque_limit: tuple = setting(_vector(60, 20), "the dropped limit", "N m", rule="positive_limit_joint_vector")
    residual_threshold_counts: float = setting(50.0, "fault flag when |observer residual| exceeds this many "
                                                     "counts", "encoder counts", rule="positive")
    reaction: str = setting("none", "on the fault flag: none (flag only) | feedforward_only (cut the "
                                    "feedback; for fault studies)", allowed=("none", "feedforward_only"))


def _model_section():
    """[model] q_star plus every [plant] key, None meaning "as the plant"."""
    extra = [(f.name, object, setting(None, f.metadata["doc"], f.metadata["unit"], f.metadata["allowed"],
                                      f.metadata["rule"]))
             for f in fields(PlantSection)]
    cls = make_dataclass(
        "ModelSection",
        [("q_star", tuple, setting(_vector(0, 0), "linearization configuration of the §3 model", "rad",
                                   rule="joint_vector")),
         ("mass_scale", object, setting(None, "with plant.urdf: the model's mass of each controlled joint's "
                                              "child link, times the URDF's (unset: 1)", "-",
                                        rule="positive_joint_vector")),
         ("inertia_scale", object, setting(None, "with plant.urdf: the model's rotational inertia about the "
                                                 "centre of mass of each controlled joint's child link, times "
                                                 "the URDF's (unset: 1)", "-",
                                           rule="positive_joint_vector"))] + extra,
        bases=(Section,), frozen=True)
    cls.__module__ = __name__
    cls.__doc__ = ("[model] The controllers' and observer's model of the arm: any plant.* key set here "
                   "overrides the simulated plant's value for the model only (default: the model equals "
                   "the plant).")
    return cls


ModelSection = _model_section()
#: [model] keys that are not [plant] keys and default to None ("unset"), with their TOML type
MODEL_ONLY_KEYS = {"mass_scale": [1.0], "inertia_scale": [1.0]}

#: table name → section class, in the order of defaults.toml
SECTIONS = {
    "scenario": ScenarioSection, "plant": PlantSection, "sensors": SensorsSection, "timing": TimingSection,
    "sim": SimSection, "input": InputSection, "disturbance": DisturbanceSection,
    "trajectory": TrajectorySection, "feedforward": FeedforwardSection, "feedback": FeedbackSection,
    "observer": ObserverSection, "model": ModelSection, "faults": FaultsSection,
}


@dataclass(frozen=True)
class ScenarioConfig:
    """The effective configuration of one run, validated: one typed section per table."""

    def replace(self, table: str, **values) -> "ScenarioConfig":
        """A copy with ``values`` set in ``table`` (checked like a ``--set``)."""
        import dataclasses

        section = getattr(self, table)
        checked = {k: _check(table, k, v, field_doc(table, k), self.num_joints) for k, v in values.items()}
        return dataclasses.replace(self, **{table: dataclasses.replace(section, **checked)})

    scenario: ScenarioSection
    plant: PlantSection
    sensors: SensorsSection
    timing: TimingSection
    sim: SimSection
    input: InputSection
    disturbance: DisturbanceSection
    trajectory: TrajectorySection
    feedforward: FeedforwardSection
    feedback: FeedbackSection
    observer: ObserverSection
    model: ModelSection
    faults: FaultsSection

    @property
    def num_joints(self) -> int:
        return len(self.plant.Im)

    def to_dict(self) -> dict:
        """The plain nested table (TOML types: lists, not tuples; model keys left as the plant's omitted)."""
        out = {}
        for table in SECTIONS:
            section = getattr(self, table)
            out[table] = {f.name: _plain(getattr(section, f.name)) for f in fields(section)
                          if not (table == "model" and getattr(section, f.name) is None)}
        return out

    def model_value(self, key: str):
        """A [model] key, falling back to the plant's value."""
        value = getattr(self.model, key)
        return getattr(self.plant, key) if value is None else value


def _plain(value):
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def field_doc(table: str, key: str) -> dict:
    """The metadata of ``table.key``: doc, unit, allowed, rule."""
    return next(f.metadata for f in fields(SECTIONS[table]) if f.name == key)


# --- defaults -------------------------------------------------------------------------------------
def defaults_dict() -> dict:
    """The default raw table (what defaults.toml holds)."""
    out = {}
    for table, cls in SECTIONS.items():
        out[table] = {f.name: _plain(f.default) for f in fields(cls)
                      if f.default is not MISSING and not (table == "model" and f.default is None)}
    return out


# --- parsing --------------------------------------------------------------------------------------
def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _as_tuple(value):
    if isinstance(value, list):
        return tuple(_as_tuple(v) for v in value)
    return value


#: the largest encoder glitch or noise a fault may be given [counts] (far beyond any encoder's range)
MAX_COUNTS = 1e9
#: the largest gravity acceleration plant.gravity_vector may have [m/s²]
MAX_GRAVITY = 1000.0


def _check(table: str, key: str, value, meta: dict, num_joints: int, given: bool = True):
    """The checked, typed value of ``table.key`` (one-line UserInputError otherwise); ``given``:
    False for a default the configuration left as it is (said in a length error)."""
    where = f"{table}.{key}"
    rule, allowed = meta["rule"], meta["allowed"]
    if allowed and value not in allowed:
        raise UserInputError(f"{where} = {value!r}; allowed: {', '.join(str(a) for a in allowed if a != '')}")
    if rule in ("positive", "nonnegative", "positive_or_zero_auto", "fraction", "unit_interval", "unit_closed",
                "unit_open", "time"):
        if not (_is_number(value) and math.isfinite(value)):
            raise UserInputError(f"{where} = {value!r}: must be a finite number")
        ok = {"positive": value > 0, "nonnegative": value >= 0, "positive_or_zero_auto": value >= 0,
              "fraction": 0 <= value < 1, "unit_interval": 0 < value <= 1, "unit_closed": 0 <= value <= 1,
              "unit_open": 0 < value < 1, "time": True}[rule]
        if not ok:
            what = {"positive": "a positive number", "nonnegative": "a number >= 0",
                    "positive_or_zero_auto": "0 (automatic) or a positive number",
                    "fraction": "a fraction in [0, 1)", "unit_interval": "in (0, 1]",
                    "unit_closed": "a fraction in [0, 1]", "unit_open": "in (0, 1), e.g. 1e-6"}[rule]
            raise UserInputError(f"{where} = {value!r}: must be {what}")
        return float(value)
    if rule in ("counts", "nonnegative_counts", "error_fraction"):
        low, high, what = {"counts": (-MAX_COUNTS, MAX_COUNTS, f"a number of counts within ±{MAX_COUNTS:g}"),
                           "nonnegative_counts": (0.0, MAX_COUNTS, f"a number of counts in [0, {MAX_COUNTS:g}]"),
                           "error_fraction": (0.0, 10.0, "a fraction in [0, 10]")}[rule]
        if not (_is_number(value) and math.isfinite(value) and low <= value <= high):
            raise UserInputError(f"{where} = {value!r}: must be {what}")
        return float(value)
    if rule == "gravity":
        if not (isinstance(value, (list, tuple)) and len(value) == 3
                and all(_is_number(v) and math.isfinite(v) for v in value)
                and math.hypot(*(float(v) for v in value)) <= MAX_GRAVITY):
            raise UserInputError(f"{where} = {_plain(value)!r}: must be 3 finite numbers of magnitude at most "
                                 f"{MAX_GRAVITY:g} m/s^2 (about 100 g)")
        return tuple(float(v) for v in value)
    if rule == "run_name":
        if isinstance(value, str) and (value in (".", "..") or any(c in value for c in '/\\\0')
                                       or any(ord(c) < 32 or ord(c) == 127 for c in value)):
            raise UserInputError(f"{where} = {value!r}: must be a plain name without / or \\ or a control "
                                 f"character (not . or ..): it names the run's folder under runs/")
        return value
    if rule == "schedule":
        return _check_schedule(where, value)
    if rule == "candidates":
        from multirate_arm.systems.scheduling.candidates import candidate_rows

        return tuple(candidate_rows(value))
    if rule == "numbers":
        if not (isinstance(value, (list, tuple)) and all(_is_number(v) and math.isfinite(v) for v in value)):
            raise UserInputError(f"{where} = {_plain(value)!r}: must be a list of finite numbers")
        return tuple(float(v) for v in value)
    if rule == "joint_rows":
        if not (isinstance(value, (list, tuple)) and all(
                isinstance(row, (list, tuple)) and len(row) == num_joints
                and all(_is_number(v) and math.isfinite(v) for v in row) for row in value)):
            raise UserInputError(f"{where} = {_plain(value)!r}: must be [] or a list of rows of {num_joints} "
                                 "finite numbers, one per joint")
        return tuple(tuple(float(v) for v in row) for row in value)
    if rule in ("positive_int", "nonnegative_int"):
        low = 1 if rule == "positive_int" else 0
        if not (isinstance(value, int) and not isinstance(value, bool) and value >= low):
            raise UserInputError(f"{where} = {value!r}: must be {'a positive integer' if low else 'an integer >= 0'}")
        return value
    if rule in ("vector3", "vector6"):
        size = int(rule[-1])
        if not (isinstance(value, (list, tuple)) and len(value) == size
                and all(_is_number(v) and math.isfinite(v) for v in value)):
            raise UserInputError(f"{where} = {value!r}: must be {size} finite numbers")
        return tuple(float(v) for v in value)
    if rule == "names":
        if not (isinstance(value, (list, tuple)) and all(isinstance(v, str) and v for v in value)):
            raise UserInputError(f"{where} = {value!r}: must be a list of joint names (strings)")
        return tuple(value)
    if rule == "locked":
        pairs = list(value.items()) if isinstance(value, dict) else value
        if not (isinstance(pairs, (list, tuple)) and all(
                isinstance(p, (list, tuple)) and len(p) == 2 and isinstance(p[0], str) and _is_number(p[1])
                and math.isfinite(p[1]) for p in pairs)):
            raise UserInputError(f"{where} = {value!r}: must be {{joint = value}} or [[joint, value], ...] with "
                                 f"finite values [rad]")
        return tuple((str(name), float(v)) for name, v in pairs)
    if rule.startswith("optional_"):            # [] leaves the value to a rule of the design
        if isinstance(value, (list, tuple)) and not value:
            return ()
        rule = rule[len("optional_"):]
    if rule.endswith("joint_vector"):
        if _is_number(value):
            value = [value] * num_joints       # a scalar is broadcast to every joint
        if len(value) != num_joints:
            unset = "" if given else " (not set: its default is the two-link arm's)"
            raise UserInputError(f"{where} has {len(value)} value{'s' if len(value) != 1 else ''}{unset}; it needs "
                                 f"{num_joints} (one per joint"
                                 f"{_COUNT_SOURCE.get('source', '')}) or one scalar for every joint")
        limit = "limit" in rule                # a limit may be inf (none); every other value is finite
        bad = [v for v in value if not (_is_number(v) and (math.isfinite(v) or (limit and v == INF)))]
        if bad:
            raise UserInputError(f"{where} = {_plain(value)!r}: values must be finite numbers"
                                 + (" or inf (no limit)" if limit else ""))
        if rule.startswith("positive") and not all(v > 0 for v in value):
            raise UserInputError(f"{where} = {value!r}: every value must be > 0")
        if rule.startswith("nonnegative") and not all(v >= 0 for v in value):
            raise UserInputError(f"{where} = {value!r}: every value must be >= 0")
        return tuple(float(v) for v in value)
    return _as_tuple(value)


def _check_schedule(where: str, value):
    """timing.schedule: "auto", [] or rows [start time, sub-period, N] of numbers (the rules that
    need the periods together — ticks, frame boundaries, increasing times — are the Schedule's)."""
    if value == "auto":
        return value
    if not isinstance(value, (list, tuple)):
        raise UserInputError(f"{where} = {value!r}: must be \"auto\", [] (the fixed timing.Ts, timing.N) or "
                             "[[start time s, sub-period s, N], ...]")
    rows = []
    for k, row in enumerate(value):
        if not (isinstance(row, (list, tuple)) and len(row) == 3
                and all(_is_number(v) and math.isfinite(v) for v in row)):
            raise UserInputError(f"{where}[{k}] = {_plain(row)!r}: must be [start time s, sub-period s, N], "
                                 "three finite numbers")
        rows.append(tuple(row))
    return tuple(rows)


#: per-joint [plant] keys, any of which fixes the number of joints (the others may be scalars)
JOINT_KEYS = ("Im", "n", "k", "Dm", "Dr", "DmC", "DrC", "dn")


#: where the joint count came from, for the length messages (set by ``parse``)
_COUNT_SOURCE: dict = {}


def urdf_arm_joints(raw_plant: dict):
    """The controlled joints of ``plant.urdf`` when it is a rigid URDF (None: no URDF, or one
    already in the flexible form, whose joint count the per-joint vectors give)."""
    from multirate_arm.systems.plant.urdf_arm import cached_flexible_arm, flexible_form_joint_count

    path = raw_plant.get("urdf") or ""
    if not path:
        return None
    if not isinstance(path, str):
        raise UserInputError(f"plant.urdf = {path!r}: must be a file path (a string)")
    motors, springs = flexible_form_joint_count(path)
    if motors == springs and motors not in (0, 2):   # (a missing motor_i or spring_i is named where it is read)
        raise UserInputError(f"plant.urdf = {path!r} is already in the flexible form (motor_i / spring_i joints) with "
                             f"{motors} joint{'s' if motors != 1 else ''}: that form loads for the two-link arm only; "
                             "give the rigid URDF it was made from (multirate-arm urdf writes the flexible form for "
                             "inspection)")
    if min(motors, springs) > 0:
        chosen = chosen_urdf_keys(raw_plant)
        if chosen:     # the flexible form is the arm as it is: nothing is converted, so nothing to choose
            raise UserInputError(f"plant.{chosen[0]} = {raw_plant[chosen[0]]!r} chooses what of a rigid URDF is the "
                                 f"arm, and plant.urdf = {path!r} is already in the flexible form (motor_i / "
                                 f"spring_i joints), which loads as it is; give the rigid URDF, or leave "
                                 f"plant.{chosen[0]} out")
        return None
    meta = {f.name: f.metadata for f in fields(PlantSection)}
    options = {key: _check("plant", key, raw_plant[key], meta[key], 0)
               for key in ("joints", "locked_positions", "base_pose") if key in raw_plant}
    arm = cached_flexible_arm(path, {"Im": 1.0, "n": 1.0, "k": 1.0}, joints=options.get("joints") or None,
                              locked_positions=options.get("locked_positions") or None,
                              base_pose=options.get("base_pose"))
    return arm.joints


def joint_count(raw: dict) -> int:
    """The number of joints: the controlled joints of ``plant.urdf`` when it is a rigid URDF,
    else the length of the first per-joint [plant] vector (JOINT_KEYS)."""
    joints = urdf_arm_joints(raw["plant"])
    if joints is not None:
        return len(joints)
    for key in JOINT_KEYS:
        if isinstance(raw["plant"].get(key), list):
            return len(raw["plant"][key])
    raise UserInputError(f"plant: every per-joint key ({', '.join(JOINT_KEYS)}) is a scalar; give one of them "
                         "as a list, one value per joint, so that the number of joints is known")


#: the [plant] keys of Table 1 that describe the generated two-link arm's links (and [model]'s)
TABLE1_KEYS = ("Mr1", "Mr2", "R", "l1", "lc1", "m1", "lc2")


def table1_key_error(where: str) -> UserInputError:
    """The error for a Table 1 key (``where`` = "plant.Mr1", ...) set with a rigid plant.urdf."""
    return UserInputError(f"{where} describes the generated two-link arm; with plant.urdf the links' "
                          f"inertias come from the URDF (perturb the model with model.mass_scale / "
                          f"model.inertia_scale)")


#: the [plant] (and [model]) keys that choose what of a URDF is the arm: without plant.urdf or model.urdf
#: they have nothing to act on
URDF_ONLY_KEYS = ("joints", "locked_positions", "base_pose")


def chosen_urdf_keys(raw_table: dict) -> list[str]:
    """The URDF_ONLY_KEYS a raw [plant] or [model] table sets to another value than their default."""
    defaults = {f.name: _plain(f.default) for f in fields(PlantSection)}
    return [key for key in URDF_ONLY_KEYS if raw_table.get(key) not in (None, [], {}, defaults[key])]


def _refuse_urdf_keys_without_a_urdf(raw: dict) -> None:
    """A URDF-only key set to another value than its default (in a file, a scenario file or a
    --set) while neither plant.urdf nor model.urdf is given is a mistake, not ignored (the
    generated two-link arm has its two joints and its base at the origin; with model.urdf alone
    the [plant] keys choose the model's arm, ``config.model_value``)."""
    if raw["plant"].get("urdf") or raw["model"].get("urdf"):
        return
    for table in ("plant", "model"):
        for key in chosen_urdf_keys(raw[table])[:1]:
            raise UserInputError(f"{table}.{key} = {raw[table][key]!r} chooses what of a URDF is the arm, and neither "
                                 f"plant.urdf nor model.urdf is given: set one, or leave {table}.{key} out (the "
                                 "generated two-link arm has joints 1 and 2 and its base at the origin)")


def parse(raw: dict, explicit: frozenset = frozenset()) -> ScenarioConfig:
    """Check every value of a merged raw table once and return the typed configuration.

    ``raw`` must already have the schema's keys and TOML types (``config._merge`` checks those).
    ``explicit``: the "table.key" names the user gave (``config.merged_table``): a two-link
    default the user wrote out is the user's value, not a default to spread over another arm.
    """
    _refuse_urdf_keys_without_a_urdf(raw)
    num_joints = joint_count(raw)
    joints = urdf_arm_joints(raw["plant"]) if raw["plant"].get("urdf") else None
    _COUNT_SOURCE.clear()
    if joints is not None:
        _COUNT_SOURCE["source"] = (f" in plant.joints: {', '.join(joints)}" if raw["plant"].get("joints")
                                   else f" of plant.urdf: {', '.join(joints)}")
        # a Table 1 key the user set to another value than its default is the first thing to say
        # (before the per-joint lengths); at its default (a `config` dump) it is what the URDF replaces
        defaults = {f.name: f.default for f in fields(SECTIONS["plant"])}
        for table, key in ((t, k) for t in ("plant", "model") for k in TABLE1_KEYS):
            value = raw[table].get(key)
            changed = value is not None if table == "model" else value != defaults[key]
            if f"{table}.{key}" in explicit and changed:
                raise table1_key_error(f"{table}.{key}")
    sections = {}
    for table, cls in SECTIONS.items():
        values = {}
        for f in fields(cls):
            if f.name not in raw[table]:
                continue
            value = raw[table][f.name]
            is_default = value == _plain(f.default)
            user_given = f"{table}.{f.name}" in explicit
            from_scenario = not user_given and not is_default
            urdf_arm_outside_plant = joints is not None and table != "plant"
            misfit = (f.metadata["rule"].endswith("joint_vector") and isinstance(value, list) and value
                      and len(value) != num_joints)
            one_value = misfit and all(isinstance(v, (int, float, str)) for v in value) and len(set(value)) == 1
            if misfit and ((is_default and (one_value or (urdf_arm_outside_plant and not user_given)))
                           or (from_scenario and urdf_arm_outside_plant and len(value) >= 2 and one_value)):
                # A default that is one value repeated (0, inf, ...) fits any arm; for an arm from
                # its URDF a two-link default left unset outside [plant] (trajectory.amplitude,
                # faults.torque_limit ...) takes its first value on every joint (README "Your own
                # arm"); the [plant] per-joint values must be given. Set by the user (even to
                # the default, e.g. sim.q0 = [0.0, 0.5]), a vector of the wrong length is refused.
                # On an arm from its URDF, a scenario file's vector outside [plant] of one value
                # repeated (disturbance_rejection's amplitude [0.0, 0.0]: hold still) is that value
                # on every joint, as such a default is.
                value = value[0]
            if not (table == "model" and value is None):
                given = user_given or value != _plain(f.default)
                try:
                    value = _check(table, f.name, value, f.metadata, num_joints, given)
                except UserInputError as err:
                    rule = f.metadata["rule"]
                    wrong_length = isinstance(value, list) and (
                        (rule.endswith("joint_vector") and len(value) != num_joints)
                        or (rule == "joint_rows" and any(isinstance(row, list) and len(row) != num_joints
                                                         for row in value)))
                    if not (from_scenario and wrong_length):
                        raise
                    # the user never wrote it: say where it comes from and what to set
                    raise UserInputError(f"{err} (the value of scenario {raw['scenario']['name']!r}: set "
                                         f"{table}.{f.name} for this arm)") from None
            values[f.name] = value
        sections[table] = cls(**values)
    return ScenarioConfig(**sections)


# --- writing --------------------------------------------------------------------------------------
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_TOML_ESCAPES = {"\n": "\\n", "\t": "\\t", "\r": "\\r", "\b": "\\b", "\f": "\\f"}


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        if math.isnan(v):
            return "nan"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):   # a TOML basic string: backslash, quote and control characters escaped
        escaped = v.replace("\\", "\\\\").replace('"', '\\"')
        escaped = "".join(_TOML_ESCAPES.get(c, f"\\u{ord(c):04x}") if ord(c) < 32 or ord(c) == 127 else c
                          for c in escaped)
        return '"' + escaped + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):      # an inline table; keys bare where TOML allows it, quoted otherwise
        return "{" + ", ".join(f"{k if _BARE_KEY.fullmatch(str(k)) else toml_value(str(k))} = {toml_value(x)}"
                               for k, x in v.items()) + "}"
    raise TypeError(f"cannot write {v!r} as TOML")


def _comment(meta: dict) -> str:
    unit = f" [{meta['unit']}]" if meta["unit"] and meta["unit"] != "-" else ""
    return f"{meta['doc']}{unit}"


def annotated_toml(table_values: dict, header: str = "") -> str:
    """TOML text of a raw table with each table's doc and each key's doc and unit as comments."""
    lines = [f"# {line}" for line in header.splitlines()] + ([""] if header else [])
    for table, values in table_values.items():
        cls = SECTIONS[table]
        lines.append(f"[{table}]")
        doc = " ".join((cls.__doc__ or "").split())
        doc = doc.split("] ", 1)[1] if doc.startswith(f"[{table}]") else doc
        if doc:
            lines += [f"# {line}" for line in _wrap(doc, 96)]
        metas = {f.name: f.metadata for f in fields(cls)}
        for key, value in values.items():
            assignment = f"{key} = {toml_value(value)}"
            lines.append(f"{assignment:<25} # {_comment(metas[key])}")
        lines.append("")
    return "\n".join(lines)


def _wrap(text: str, width: int) -> list[str]:
    import textwrap

    return textwrap.wrap(text, width)


DEFAULTS_HEADER = """Every configuration key of multirate-arm with its default (DESIGN §8 flagship defaults).
Generated from diagrams/schema.py (the one place each key is declared); do not edit by hand:
python -m multirate_arm.diagrams.schema > diagrams/scenarios/defaults.toml
Scenario files and the user's --config / --set override these; an unknown key is an error.
Units: SI, link side (angles of the motor divided by the gear ratio, torques times it)."""


def defaults_toml() -> str:
    """The text of ``scenarios/defaults.toml``."""
    return annotated_toml(defaults_dict(), DEFAULTS_HEADER)


if __name__ == "__main__":
    print(defaults_toml(), end="")
