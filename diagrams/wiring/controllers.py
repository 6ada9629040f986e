"""The controller systems of a scenario, made from its configuration (DESIGN §4–§7).

Every function validates the keys it reads and raises ``UserInputError`` on a mistake.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from multirate_arm.systems.estimation.disturbance_observer import DisturbanceObserver
from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.models.design_cache import memoize
from multirate_arm.systems.models.linear_model import link_mass_matrix, linear_model, with_gravity_stiffness
from multirate_arm.systems.feedback.lqr_servo import LqrServo
from multirate_arm.systems.feedforward.model_compensation import ModelCompensation
from multirate_arm.systems.feedforward.multirate_feedforward import MultirateFeedforward
from multirate_arm.systems.feedback.passivity_controller import PassivityController
from multirate_arm.systems.feedforward.sampled_inverse_feedforward import SampledInverseFeedforward
from multirate_arm.systems.feedforward.trajectory import PolynomialTrajectory
from multirate_arm.systems.plant.urdf_arm import LIMIT_TOLERANCE, outside_limits

from .. import config as cfg
from ..schema import ScenarioConfig

FEEDFORWARD_KINDS = ("multirate", "sampled_inverse", "zpetc", "none")
FEEDBACK_KINDS = ("lqr", "passivity", "none")
MEASUREMENTS = ("motor", "link", "both")


@dataclass
class ControllerModel:
    """The controllers' model of the arm: parameters, §3 linear model, M(q*); ``rigid``: the
    ``RigidBodyModel`` (M(q), C, G from the URDF) of an arm from its URDF, else None;
    ``gravity_stiffness``: ∂G/∂q(q*) carried on the link rows of every §3 model made from it
    (a rest posture's model under gravity, ``posture_model``; None: gravity dropped, as in §3)."""

    params: object
    linear: object
    M0: np.ndarray
    rigid: object = None
    gravity_stiffness: np.ndarray | None = None


def controller_model(config: ScenarioConfig) -> ControllerModel:
    """The controllers' model: [model] keys over the plant's (DESIGN §3, §10).

    An arm from its rigid URDF: the §3 model at q* with M(q*) of a MultibodyPlant of the same
    URDF (``RigidBodyModel``; any model.* per-joint value, model.urdf, model.joints … perturbs
    it). The generated two-link arm: the Table 1 planar formulas of §1."""
    params = cfg.arm_parameters(config, "model")
    q_star = list(config.model.q_star)
    arm = cfg.flexible_arm(config, "model")
    rigid = None
    if arm is not None:
        from multirate_arm.systems.models.rigid_body_model import RigidBodyModel

        _check_posture_within_limits(arm, "model.q_star", q_star)
        rigid = RigidBodyModel(arm)
    M0, linear = _mass_matrix_and_model(params, rigid, q_star)
    return ControllerModel(params, linear, M0, rigid)


def _mass_matrix_and_model(params, rigid, q) -> tuple:
    """(M(q), the §3 model at q) of ``params``: from ``rigid`` (a ``RigidBodyModel``) for an arm from
    its URDF, else §1's closed form (or Drake's plant) through ``linear_model``."""
    if rigid is not None:
        return rigid.mass_matrix(q), rigid.linear_model(params, q)
    return link_mass_matrix(params, q), linear_model(params, q)


def posture_text(q) -> str:
    """Link angles as the warnings and summaries print them: [0.5, 0.4, …] (4 significant digits)."""
    return "[" + ", ".join(f"{v:.4g}" for v in q) + "]"


def rest_linear_model(config: ScenarioConfig, model: ControllerModel, params):
    """The §3 model of ``params`` at model.q_star, with ``model``'s gravity stiffness where it has
    one (``posture_model``)."""
    lin = linear_model(params, list(config.model.q_star))
    if model.gravity_stiffness is None:
        return lin
    return with_gravity_stiffness(lin, model.M0, model.gravity_stiffness)


def rest_postures(config: ScenarioConfig, model: ControllerModel, trajectory) -> list[np.ndarray]:
    """The link angles at which the arm rests: one per window of samples k T_s up to sim.t_final
    where every joint is at rest by the rest design's own test (``reference_at_rest``: reference
    speed ≤ feedback.rest_speed × ε), the reference's position at the window's slowest sample (the
    start, each waypoint it stops at, the end), in order, repeats (within 1e-9 rad) left out:
    where the certificates are judged (§7.3). A rest-to-rest reference rests at t = 0, so there is
    always one."""
    Ts = config.timing.Ts
    times = np.arange(int(np.ceil(config.sim.t_final / Ts)) + 1) * Ts
    at_rest = reference_at_rest(config, model, trajectory, times)
    positions, rates = trajectory.evaluate(times, 1)
    speed = np.max(np.abs(rates), axis=1)
    postures: list[np.ndarray] = []
    edges = np.flatnonzero(np.diff(np.concatenate(([0], at_rest.astype(int), [0]))))
    for start, stop in zip(edges[::2], edges[1::2]):        # the windows [start, stop) at rest
        q = positions[start + int(np.argmin(speed[start:stop]))]
        if not any(np.max(np.abs(q - p)) <= 1e-9 for p in postures):
            postures.append(np.array(q, dtype=float))
    return postures


def posture_model(config: ScenarioConfig, model: ControllerModel, q) -> tuple[ScenarioConfig, ControllerModel]:
    """(config, model) at the rest posture q (§7.3): model.q_star and sim.q0 set to q (the §3
    model's and the passivity law's linearisation point), the model's M(q) and §3 model there,
    and under gravity (the model's plant.gravity) ∂G/∂q(q) on the link rows: gravity is
    compensated at the reference, the error's own gravity torque is not."""
    from multirate_arm.systems.feedback.passivity_controller import RigidArmModel
    from multirate_arm.systems.models.rigid_body_model import central_gravity_stiffness

    q = tuple(float(v) for v in np.asarray(q, dtype=float).ravel())
    posed = dataclasses.replace(config, model=dataclasses.replace(config.model, q_star=q),
                                sim=dataclasses.replace(config.sim, q0=q))
    p = model.params
    M0, linear = _mass_matrix_and_model(p, model.rigid, q)
    dG = None
    if p.gravity:
        dG = (model.rigid.gravity_stiffness(q) if model.rigid is not None
              else central_gravity_stiffness(RigidArmModel(p).gravity, q))
        linear = with_gravity_stiffness(linear, M0, dG)
    return posed, ControllerModel(p, linear, M0, model.rigid, dG)


def worst_over_postures(config: ScenarioConfig, model: ControllerModel, postures, certificates,
                        at: dict | None = None) -> dict:
    """Each figure of ``certificates(config, model)`` (a dict of spectral radii), the largest over
    the rest ``postures`` (``posture_model``); None or empty: at the configured q* and sim.q0.
    ``at``, if given, receives figure → the posture (a list) where it is largest, for the figures
    that differ between the postures (an LQR compensator's own radius does not)."""
    if not postures:
        return certificates(config, model)
    out: dict = {}
    where: dict = {}
    least: dict = {}
    for q in postures:
        for key, value in certificates(*posture_model(config, model, q)).items():
            least[key] = min(least.get(key, value), value)
            if key not in out or value > out[key]:
                out[key], where[key] = value, [float(v) for v in q]
    if at is not None:
        at.update({key: q for key, q in where.items() if out[key] != least[key]})
    return out


def make_trajectory(config: ScenarioConfig) -> PolynomialTrajectory:
    nj = len(config.plant.Im)
    tr = config.trajectory
    q0 = list(config.sim.q0)
    if tr.waypoint_times and not tr.waypoints:   # the move of trajectory.amplitude ran, the times unused
        raise UserInputError("trajectory.waypoint_times without trajectory.waypoints: give the waypoints too "
                             "(or leave both [] for the move of trajectory.amplitude)")
    if tr.waypoints:
        points = np.asarray(tr.waypoints, dtype=float)
        if points.ndim != 2 or points.shape[1] != nj:
            raise UserInputError(f"trajectory.waypoints must be a list of [{nj} angles] rows")
        if not np.allclose(points[0], q0):
            raise UserInputError(f"trajectory.waypoints[0] = {points[0].tolist()} must equal sim.q0 = {q0}")
        times = np.asarray(tr.waypoint_times, dtype=float)
        if times.shape != (len(points),):
            raise UserInputError(f"trajectory.waypoint_times has {times.size} value{'s' * (times.size != 1)}; it needs "
                                 f"one time per waypoint ({len(points)})")
        if times[0] < 0:
            raise UserInputError(f"trajectory.waypoint_times[0] = {times[0]}: the trajectory must start at t >= 0")
        return PolynomialTrajectory.through_waypoints(times, points, tr.profile)
    t_start = list(config.trajectory.t_start)
    duration = list(config.trajectory.duration)
    if min(t_start) < 0:
        raise UserInputError(f"trajectory.t_start = {t_start}: the trajectory must start at t >= 0")
    if min(duration) <= 0:
        raise UserInputError(f"trajectory.duration = {duration}: every duration must be > 0 [s]")
    return PolynomialTrajectory.rest_to_rest(q0, list(config.trajectory.amplitude),
                                             t_start, duration, tr.profile)


def check_trajectory_fits(config: ScenarioConfig, trajectory) -> None:
    """The reference fits the run (it ends by sim.t_final) and the arm: on an arm from its rigid
    URDF, sim.q0 and every angle of the reference within the URDF's position limits (a one-line
    error), and a reference speed beyond a joint's velocity limit warned (the plant does not
    enforce it)."""
    t_final = config.sim.t_final
    if trajectory.t_end > t_final + 1e-12:
        raise UserInputError(f"the trajectory ends at {trajectory.t_end:g} s, after sim.t_final = {t_final:g} s; "
                             f"set sim.t_final >= {trajectory.t_end:g}")
    arm = check_start_within_limits(config)
    if arm is None:
        return
    key = "trajectory.waypoints" if config.trajectory.waypoints else "trajectory.amplitude"
    fast = []
    for j, name in enumerate(arm.joints):
        lo, hi = arm.position_lower[j], arm.position_upper[j]
        times, angles = trajectory.positions_at_breaks(j)
        beyond = np.flatnonzero(outside_limits(lo, hi, angles))
        if beyond.size:
            k = beyond[0]
            raise UserInputError(f"{key}: the reference takes joint {j + 1} ({name!r}) to {angles[k]:.10g} rad at "
                                 f"t = {times[k]:g} s, beyond its URDF limits [{lo:.10g}, {hi:.10g}] rad; a move must "
                                 f"stay within them")
        speed, at = trajectory.peak_speed(j)
        if speed > arm.velocity_limit[j] * (1 + LIMIT_TOLERANCE):
            fast.append((name, speed, arm.velocity_limit[j], at))
    if fast:
        same_time = len({at for *_, at in fast}) == 1
        listed = ", ".join(f"{name} {_digits_apart(speed, limit)} > {limit:g}" + ("" if same_time else f" (t = {at:g} s)")
                           for name, speed, limit, at in fast)
        keys = ("trajectory.waypoints, waypoint_times" if config.trajectory.waypoints
                else "trajectory.amplitude, duration")
        slower = "later trajectory.waypoint_times" if config.trajectory.waypoints else "a longer trajectory.duration"
        warnings.warn(f"the reference ({keys}) is faster than the URDF's velocity limits: {listed} rad/s"
                      f"{f' at t = {fast[0][3]:g} s' if same_time else ''}; the simulated arm does not enforce "
                      f"them, a real one would not follow ({slower} fits)", RuntimeWarning, stacklevel=2)


def _digits_apart(value: float, limit: float) -> str:
    """``value`` to 3 significant digits, more where those would print it as ``limit``."""
    digits = 3
    while digits < 12 and f"{value:.{digits}g}" == f"{limit:.{digits}g}":
        digits += 1
    return f"{value:.{digits}g}"


def check_start_within_limits(config: ScenarioConfig):
    """sim.q0 within the position limits of a rigid plant.urdf (a one-line error); returns that
    arm (``urdf_arm.FlexibleArm``), or None for the generated arm or a flexible-form URDF."""
    arm = cfg.flexible_arm(config, "plant")
    if arm is not None:
        _check_posture_within_limits(arm, "sim.q0", list(config.sim.q0))
    return arm


def _check_posture_within_limits(arm, key: str, q) -> None:
    """A posture (sim.q0, model.q_star) of an arm from its rigid URDF within the URDF's position
    limits, else a one-line error naming the joint."""
    for j, name in enumerate(arm.joints):
        lo, hi = arm.position_lower[j], arm.position_upper[j]
        if outside_limits(lo, hi, q[j]):
            default = (" (the default: set it inside the range the arm moves through, e.g. to sim.q0)"
                       if key == "model.q_star" and not any(q) else "")
            raise UserInputError(f"{key} = {posture_text(q)}{default}: joint {j + 1} ({name!r}) at {q[j]:.10g} rad "
                                 f"is beyond its URDF limits [{lo:.10g}, {hi:.10g}] rad")


#: the model-compensation tables, cached per process on their inputs (design_cache)
_model_compensation = memoize(ModelCompensation)


def make_feedforward(config: ScenarioConfig, model: ControllerModel, trajectory) -> MultirateFeedforward:
    """The multirate PTC feedforward (§4) on the controllers' model, with model compensation."""
    Ts, N = config.timing.Ts, config.timing.N
    n, m = model.linear.B.shape
    if N * m != n:
        raise UserInputError(f"timing.N = {N}: the multirate design needs N = n/m = {n // m} "
                             f"({n} states, {m} inputs) so that B_l is square")
    ff = config.feedforward
    method = ff.method
    if method not in (1, 2):
        raise UserInputError(f"feedforward.method = {method!r}; allowed: 1, 2")
    reference = config.feedforward.reference
    level = config.feedforward.compensation
    max_cond = config.feedforward.max_condition

    def compensation(generator, Ts_, N_, frames):
        return _model_compensation(model.params, model.linear, model.M0, trajectory, generator.states,
                                   Ts_, N_, frames, level)

    return MultirateFeedforward(model.linear.A, model.linear.B, Ts, N, trajectory,
                                config.sim.t_final, method=method, reference=reference,
                                max_cond=max_cond, compensation=None if level == "none" else compensation)


def make_baseline_feedforward(config: ScenarioConfig, model: ControllerModel, trajectory):
    """The single-rate baselines of §8 on the controllers' model (feedforward.kind
    "sampled_inverse" or "zpetc"); they take no model compensation (feedforward.compensation
    applies to the multirate feedforward only)."""
    Ts = config.timing.Ts
    ff = config.feedforward
    t_final = config.sim.t_final
    reference = config.feedforward.reference
    if ff.kind == "sampled_inverse":
        return SampledInverseFeedforward(model.linear.A, model.linear.B, Ts, trajectory, t_final,
                                         advance=baseline_option(config), reference=reference)
    from multirate_arm.systems.feedforward.zpetc_feedforward import ZpetcFeedforward   # scipy.signal: only here

    return ZpetcFeedforward(model.linear.A, model.linear.B, Ts, trajectory, t_final, radius=baseline_option(config),
                            reference=reference)


def baseline_option(config: ScenarioConfig) -> float:
    """The baseline's one option, checked: feedforward.advance (sampled inverse) or feedforward.zpetc_radius."""
    ff = config.feedforward
    if ff.kind == "sampled_inverse":
        advance = ff.advance
        if not 0 <= advance < 1:
            raise UserInputError(f"feedforward.advance = {advance!r}: must be a fraction of T_s in [0, 1) "
                                 "(0: none, 0.5: half-sample advance)")
        return float(advance)
    radius = ff.zpetc_radius
    if not 0 < radius <= 1:
        raise UserInputError(f"feedforward.zpetc_radius = {radius!r}: must be in (0, 1] (zeros with |z| >= it "
                             "are not cancelled)")
    return float(radius)


#: the at-rest prediction model is used only when the observer gain contracts its error this fast
REST_MODEL_MAX_RADIUS = 0.999


def joints_at_rest(config: ScenarioConfig, model: ControllerModel, trajectory, times=None) -> np.ndarray:
    """Per sample k T_s (rows; k = 0 … t_final/T_s + 2, or at ``times``) and joint (columns): true
    where the joint's reference speed is at most feedback.rest_speed × ε, the Coulomb law's
    smoothing velocity, i.e. where a motor that follows the reference sits on the steep part of its
    friction law and behaves as held (§7.3). At the start and end of a move the reference creeps at
    a fraction of ε for several samples; the joint counts as at rest there too."""
    if times is None:
        Ts = config.timing.Ts
        times = np.arange(int(np.ceil(config.sim.t_final / Ts)) + 3) * Ts
    speed = np.abs(trajectory.evaluate(np.asarray(times, float), 1)[1])
    return speed <= config.feedback.rest_speed * model.params.coulomb_velocity


def reference_at_rest(config: ScenarioConfig, model: ControllerModel, trajectory, times=None) -> np.ndarray:
    """Per sample: true where every joint is at rest (``joints_at_rest``), where the rest design runs."""
    return np.all(joints_at_rest(config, model, trajectory, times), axis=1)


def friction_at_rest_model(config: ScenarioConfig, model: ControllerModel, trajectory, disturbance: str, measurement: str):
    """(A_a, B_a) of the observer's model with the Coulomb friction linearized at zero velocity
    (damping D + DC/ε) and the schedule of samples where the reference is at rest (§6, §8)."""
    from multirate_arm.systems.estimation.observer_design import augmented_discrete_model

    p = model.params
    eps = p.coulomb_velocity
    rest_params = p.replace(Dm=tuple(p.vector("Dm") + p.vector("DmC") / eps),
                            Dr=tuple(p.vector("Dr") + p.vector("DrC") / eps))
    rest = linear_model(rest_params, list(config.model.q_star))
    Ts = config.timing.Ts
    A_r, B_r, _ = augmented_discrete_model(rest, Ts, disturbance, measurement)
    times = np.arange(int(np.ceil(config.sim.t_final / Ts)) + 3) * Ts
    at_rest = np.all(trajectory.evaluate(times, 1)[1] == 0.0, axis=1)
    return (A_r, B_r), at_rest


def friction_slope_model(config: ScenarioConfig, model: ControllerModel, level) -> object:
    """The §3 model with the dampings D + s DC/ε (s per joint or scalar; 0: free, 1: stuck).

    DC/ε is the slope of the tanh-smoothed Coulomb friction at zero velocity (848–1,839 N m s/rad on Table 1's arm).
    """
    p = model.params
    level = np.broadcast_to(np.asarray(level, float), (p.num_joints,))
    if not p.friction or not np.any(level):
        return model.linear
    eps = p.coulomb_velocity
    slope = p.replace(Dm=tuple(p.vector("Dm") + level * p.vector("DmC") / eps),
                      Dr=tuple(p.vector("Dr") + level * p.vector("DrC") / eps))
    return rest_linear_model(config, model, slope)


def design_slope(config: ScenarioConfig) -> float:
    s = config.feedback.design_friction_slope
    if not (isinstance(s, (int, float)) and 0 <= s <= 1):
        raise UserInputError(f"feedback.design_friction_slope = {s!r}: must be a fraction in [0, 1] "
                             "(0: the free arm's dampings, 1: the Coulomb slope DC/eps added in full)")
    return float(s)


def design_model(config: ScenarioConfig, model: ControllerModel):
    """The linear model the observer and the LQR are designed on (feedback.design_friction_slope)."""
    return friction_slope_model(config, model, design_slope(config))


def known_response_table(config: ScenarioConfig, model: ControllerModel, compensation):
    """The observer's known increments w(k) for its design model when that is not the free model
    (None otherwise: the feedforward's ``known_response`` port is then exact)."""
    s = design_slope(config)
    if compensation is None or s == 0 or not model.params.friction:
        return None
    p = model.params
    eps = p.coulomb_velocity
    K = compensation.interval_response.shape[0]
    return compensation.scheduled_interval_response([design_model(config, model)], np.zeros(K, int),
                                                    [s * p.vector("DmC") / eps], [s * p.vector("DrC") / eps])


def observer_design(config: ScenarioConfig, model: ControllerModel):
    """ObserverDesign of ``observer.gain`` on the design model (§6)."""
    from multirate_arm.systems.estimation.observer_design import design_disturbance_observer, design_kalman_observer

    from .arm_diagram import measured_resolution

    Ts = config.timing.Ts
    measurement = config.feedback.measurement
    disturbance = config.observer.disturbance
    lin = design_model(config, model)
    if config.observer.gain == "kalman" and config.observer.poles:
        raise UserInputError("observer.poles is set but observer.gain = \"kalman\" does not use poles; "
                             "set observer.gain = \"poles\" to place them")
    if config.observer.gain == "kalman":
        qt = config.observer.torque_noise
        if not (isinstance(qt, (int, float)) and qt >= 0):
            raise UserInputError(f"observer.torque_noise = {qt!r}: must be >= 0 [(N m)^2 s]")
        return design_kalman_observer(lin, Ts, measured_resolution(config, model.params),
                                      disturbance_noise(config, model.params), disturbance, measurement,
                                      torque_noise=float(qt))
    return design_disturbance_observer(lin, Ts, observer_poles(config, lin), disturbance, measurement)


#: observer.disturbance_noise = [] on a two-joint arm: the intensities chosen on the flagship (§6)
TWO_JOINT_DISTURBANCE_NOISE = (300.0, 40.0)


def disturbance_noise(config: ScenarioConfig, params) -> tuple:
    """observer.disturbance_noise, or for [] (the default) the intensities of §6: on a two-joint
    arm TWO_JOINT_DISTURBANCE_NOISE, on any other the friction rule (DmC_i + DrC_i)²/16 s."""
    from multirate_arm.systems.estimation.observer_design import friction_disturbance_noise

    if config.observer.disturbance_noise:
        return config.observer.disturbance_noise
    if params.num_joints == 2:
        return TWO_JOINT_DISTURBANCE_NOISE
    return tuple(friction_disturbance_noise(params.vector("DmC"), params.vector("DrC")))


#: the sampling period of Table 2, at which its observer poles are given
TABLE2_PERIOD = 2e-3


def observer_poles(config: ScenarioConfig, lin):
    """observer.poles, or the default: Table 2's poles (0.75 − 0.01 k, §6) fixed in z for
    T_s ≥ 2 ms and, below, mapped z = z0^(T_s / 2 ms), i.e. kept at Table 2's continuous-time
    speed at 2 ms. Fixed in z they would be twice as fast at T_s = 1 ms: the moving compensator's
    own spectral radius was then 2.56 and the arm did not settle (measured max |e| 7.4e-4 /
    6.6e-4 rad for t >= 1.4 s); mapped it is 1.37 and the arm settles (7.3e-6 / 2.5e-5 rad).
    Above 2 ms the mapped poles were worse (4 ms: joint 2 at rest 5.2e-5 rad, recovery 1.38 s)."""
    from multirate_arm.systems.estimation.observer_design import augmented_discrete_model, table2_observer_poles

    if config.observer.poles:
        return config.observer.poles
    Ts = config.timing.Ts
    if Ts >= TABLE2_PERIOD:
        return None
    na = augmented_discrete_model(lin, Ts, config.observer.disturbance, config.feedback.measurement)[0].shape[0]
    return table2_observer_poles(na) ** (Ts / TABLE2_PERIOD)


@dataclass
class PartlyHeldDesign:
    """The observer + servo for the samples where some joints' references are at rest and the
    others move (§7.3): the rest design's recipe on the model whose held joints have the rest
    slope and whose moving ones the moving design's, certified on the arms with those joints held
    (REST_SLOPES) and the others free."""

    held: tuple             # per joint: at rest in this pattern
    observer: object        # ObserverDesign
    servo: object           # LqrServoDesign
    model: object           # its §3 design model
    slope: np.ndarray       # per joint: its fraction of the Coulomb slope
    radius: float           # its certificate: the worst loop on its held arms


@dataclass
class RestDesign:
    """A second observer + servo design for the samples where the reference is at rest, and the
    partly held designs for those where only some joints' references are (§7.3)."""

    observer: object        # ObserverDesign
    servo: object           # LqrServoDesign
    model: object           # its §3 design model
    slope: float            # its fraction of the Coulomb slope
    at_rest: np.ndarray     # per sample: every joint's reference at rest
    friction: object = None  # SlopeScheduledRest (feedback.at_rest = "friction"), else None
    partly_held: list = field(default_factory=list)   # PartlyHeldDesign: modes 2, 3, …
    uncovered: list = field(default_factory=list)     # patterns none certified: the moving design runs there
    modes: np.ndarray | None = None   # per sample: 0 the moving design, 1 this one, m ≥ 2 partly_held[m − 2]

    @property
    def schedule(self) -> np.ndarray:
        """The design per sample (``modes``; without partly held designs 0 moving, 1 at rest)."""
        return self.at_rest.astype(int) if self.modes is None else self.modes


#: feedback.at_rest = "certified": the design used wherever the reference is at rest. Kalman
#: observer and LQR on the model with 0.4 of the Coulomb slope (dampings D + 0.4 DC/ε), disturbance
#: random walk 11.9 (N m)²/s, motor-torque noise 0.416 (N m)² s, the LQR weights below (R = I).
#: Found by a random search (log-normal steps on the 13 numbers) whose filter was the certificate:
#: every loop with the plant's friction slope s in REST_SLOPES (a barely held to a stuck arm) at
#: T_s = 1, 2 and 4 ms must have spectral radius < 0.9992; the objective was the time the linear
#: stuck loop (s = 1, T_s = 2 ms) takes back within 10 link counts after the [5, 2.5] N m step.
#: Measured (disturbance_rejection): recovery 0.508 / 0.544 s (the previous rest design 1.10 s /
#: never); a faster design (0.27 / 0.52 s, feedback.at_rest = "stuck") is unstable on the held arms.
CERTIFIED_REST = dict(slope=0.4, disturbance_noise=11.9, torque_noise=0.416,
                      weights=([2.8e8, 2.1e9, 1.5e6, 3.2e9, 220.0, 3.8e5, 2.3e5, 580.0, 4.3e11, 2.1e11],
                               [1.0, 1.0]))
#: feedback.at_rest = "friction" (§7.5): the observer predicts through the Coulomb law and, at rest,
#: the Kalman gain and LQR gains are those designed at the estimate's friction slope (a grid,
#: friction_rest_design). Kalman: disturbance random walk per joint [(N m)²/s], unmodelled motor
#: torque per joint [(N m)² s]; LQR weights on [φ, q, φ', q', ∫q] (R = I). Found by an evolution
#: strategy on a one-joint-per-axis surrogate with the friction law, then checked on the full
#: plant: disturbance_rejection recovers in 0.124 / 0.194 s at T_s = 2 ms (certified: 0.508 /
#: 0.544 s), 0.126 / 0.181 s at 1 ms, 0.120 / 0.256 s at 4 ms (SkylakeX BLAS kernel; joint 2 at
#: 4 ms not back within 2 s with the Sandybridge kernel, DESIGN §7.5); with the controllers' model ±10 %
#: off it hunts (§7.5), so it is opt-in.
FRICTION_REST = dict(disturbance_noise=(5.95, 11.32), torque_noise=(7.05e-4, 2.218e-4),
                     weights=([6.65e7, 1.529e7, 2.63e7, 5.17e8, 1.19e3, 6.935e5, 4.27e6, 1.322e4, 3.37e13, 4.537e12],
                              [1.0, 1.0]))
#: feedback.at_rest = "stuck": Kalman (disturbance noise 1) and the configured weights on the stuck arm
STUCK_REST = dict(slope=1.0, disturbance_noise=1.0, torque_noise=0.0)
#: the rest observer's disturbance intensity is scaled by these in turn until its loop certifies
#: on the model at hand: with the controllers' model off by ±10 % (montecarlo), 3 of 32 draws
#: failed at 1 (radius up to 1.0028) and all certified at 0.5 (0.9968-0.9976)
REST_SOFTENING = (1.0, 0.5, 0.25)
#: … and preferred, among them, the first whose slowest mode on the held arms decays with a time
#: constant of at most this (|z| < exp(−T_s / it)): at T_s = 4 ms the unsoftened design certifies
#: with |z| = 0.9979 (1.9 s) but joint 2 drifts through ±30 counts for seconds under a constant
#: disturbance; the design softened by 0.5 (|z| = 0.9965, 1.1 s) settles. At 1 and 2 ms the
#: unsoftened design decays within 0.6 / 0.7 s and is kept.
REST_DECAY_TIME = 1.5
#: a pattern of held and moving joints gets its partly held design (§7.3) where it lasts at least
#: this long [s]; in a shorter window (the creeping ends of a coordinated move, 12 ms on the
#: flagship) the moving design rides through, as measured, and two hand-overs in a few samples cost
#: a transient (passivity_observer: joint 2's estimate 32 link counts off, resting at 11 counts)
PARTLY_HELD_MIN_DWELL = 0.05
#: friction slopes s of the plant over which the rest design is certified (loop_certificates)
REST_SLOPES = (0.02, 0.1, 0.3, 1.0)
#: feedback.at_rest = "certified" on an arm with other than two joints (§7.3): Kalman observer and
#: LQR on the model with 0.1 of the Coulomb slope, the disturbance intensities of the friction rule
#: (§6) times 1/4, an unmodelled motor torque of 1/10 of them per joint, the stiffness weights
#: (§7.1). Chosen on the Table 1 arm and the README's 7-joint arm, where it certifies (< 0.9992 on
#: every held arm) at T_s = 1, 2 and 4 ms; on the Table 1 arm the disturbance intensity is 12.2
#: (CERTIFIED_REST's search found 11.9).
NJOINT_REST = dict(slope=0.1, disturbance_scale=0.25, torque_scale=0.1)
#: the softer variants tried in turn when NJOINT_REST does not certify on an arm: (torque-noise
#: factor, LQR weight factor) on the NJOINT_REST observer and the stiffness weights
NJOINT_REST_VARIANTS = ((1.0, 1.0), (10.0, 1.0), (10.0, 0.1), (30.0, 0.01))


def uses_friction_rest(config: ScenarioConfig, model_params, trajectory_moves: bool = True) -> bool:
    """Whether feedback.at_rest = "friction" builds the friction-law design (§7.5) here: an LQR on
    the two-joint arm with Coulomb friction in its model, a reference, a plant that is not the
    linear one (elsewhere ``rest_design`` runs none or the certified one)."""
    return (config.feedback.at_rest == "friction" and config.feedback.kind == "lqr" and model_params.friction
            and trajectory_moves and config.sim.plant != "linear" and model_params.num_joints == 2)


def rest_design(config: ScenarioConfig, model: ControllerModel, trajectory, times=None) -> RestDesign | None:
    """feedback.at_rest: "same" (None), "certified" (CERTIFIED_REST; with passivity feedback its
    observer numbers PASSIVITY_REST_OBSERVER, judged on the passivity loop), "friction" (FRICTION_REST: the
    friction-law design, §7.5; with passivity feedback, or on an arm other than the two-joint one,
    "certified") or "stuck" (STUCK_REST with the configured weights): the observer and servo used
    wherever the reference is at rest (before and after the move; the whole run when the reference
    never moves). ``times``: the sample instants its schedule covers (default k T_s, ``joints_at_rest``)."""
    kind = config.feedback.at_rest
    # the linear plant (sim.plant = "linear") has no Coulomb friction to hold it: nothing sticks
    if kind == "same" or not model.params.friction or trajectory is None or config.sim.plant == "linear":
        return None
    if kind == "friction" and config.feedback.kind == "passivity":
        kind = "certified"        # the friction design's gains are an LQR's; passivity keeps its rest gains
    if kind == "friction" and model.params.num_joints != 2:
        warnings.warn(f"feedback.at_rest = \"friction\" is tuned for the two-joint arm; this arm has "
                      f"{model.params.num_joints} joints, so the certified rest design runs", RuntimeWarning, stacklevel=2)
        kind = "certified"
    if model.params.num_joints != 2 and kind == "certified":
        if config.feedback.kind == "passivity":
            # PASSIVITY_REST's gains are the two-joint arm's; with the motor rates (§7.2) the moving
            # design itself is certified on every held arm (loop_certificates judges it there)
            return None
        return njoint_rest_design(config, model, trajectory, times)
    if kind == "friction":   # here exactly where uses_friction_rest holds (run_schedule asks it)
        return friction_rest(config, model, trajectory)
    passivity = config.feedback.kind == "passivity"
    if kind == "certified":
        spec = {**CERTIFIED_REST, **PASSIVITY_REST_OBSERVER} if passivity else CERTIFIED_REST
        Q, R = spec["weights"]
    else:
        spec = STUCK_REST
        Q, R = lqr_weights(config, model.params)
    Ts = config.timing.Ts
    margin = math.exp(-Ts / REST_DECAY_TIME)
    held = np.ones(model.params.num_joints, bool)
    # judged on the loop that runs at rest: the LQR servo's, or the passivity law's with PASSIVITY_REST
    radius_of = ((lambda v: _passivity_partly_held_radius(config, model, v[0], held, REST_SLOPES)) if passivity
                 else (lambda v: rest_loop_radius(config, model, v[0], v[1])))
    choice, tried = _certified_choice(_rest_variants(config, model, spec, spec["slope"], Q, R), radius_of, margin)
    if choice is not None:
        obs, servo, lin = choice
        rest = RestDesign(obs, servo, lin, spec["slope"], reference_at_rest(config, model, trajectory, times))
        if kind != "certified":
            return rest
        return _with_partly_held(config, model, trajectory, rest,
                                 lambda level, held: _rest_variants(config, model, spec, level, Q, R, held), margin,
                                 times)
    why = ("it is certified for motor encoders on Table 1's arm at T_s = 1, 2 and 4 ms" if kind == "certified" else
           "\"stuck\" is designed on the fully stuck arm alone, which is not what holds the barely held "
           "ones; feedback.at_rest = \"certified\" is the rest design that certifies")
    warnings.warn(f"feedback.at_rest = {kind!r} not used at timing.Ts = {Ts:g} s: the rest design's loop on "
                  f"the held arm has spectral radius {min(r for _, r in tried):.4f} at best (needs < 1; {why}); the "
                  "moving design runs throughout", RuntimeWarning, stacklevel=2)
    return None


def _rest_variants(config: ScenarioConfig, model: ControllerModel, spec: dict, level, Q, R, held=None):
    """The two-joint rest design's candidates (observer, servo, model), softest last: ``spec``'s
    Kalman observer with its disturbance intensity × REST_SOFTENING and the LQR (Q, R), both on
    the model with the dampings D + ``level`` DC/ε (per joint or scalar). ``held``: a partly held
    pattern, whose moving joints take the moving design's numbers (``_partly_held_numbers``)."""
    from multirate_arm.systems.estimation.observer_design import design_kalman_observer
    from multirate_arm.systems.feedback.lqr_design import design_lqr_servo

    from .arm_diagram import measured_resolution

    Ts = config.timing.Ts
    lin = friction_slope_model(config, model, level)
    noise, torque = spec["disturbance_noise"], spec["torque_noise"]
    if held is not None:
        noise, torque, Q, R = _partly_held_numbers(config, model, held, noise, torque, Q, R)
    servo = design_lqr_servo(lin, Ts, Q, R)
    for softer in REST_SOFTENING:
        yield design_kalman_observer(lin, Ts, measured_resolution(config, model.params),
                                     np.multiply(noise, softer), config.observer.disturbance,
                                     config.feedback.measurement, torque_noise=torque), servo, lin


def _partly_held_numbers(config: ScenarioConfig, model: ControllerModel, held, noise, torque, Q, R):
    """(Kalman disturbance intensities, torque noises, Q, R) of a partly held design (§7.3): the
    rest design's ``noise``, ``torque``, ``Q``, ``R`` on the ``held`` joints, the moving design's
    (observer.disturbance_noise / torque_noise, the LQR weights) on the others; the weights as
    P_h W_rest P_h + P_m W_moving P_m over each joint's states and input, no coupling between the
    two sets."""
    p = model.params
    nj = p.num_joints
    held = np.asarray(held, dtype=bool)
    noise = np.where(held, np.broadcast_to(np.asarray(noise, float), (nj,)), disturbance_noise(config, p))
    torque = np.where(held, np.broadcast_to(np.asarray(torque, float), (nj,)), float(config.observer.torque_noise))
    from multirate_arm.systems.feedback.lqr_design import per_joint_mix

    Q_moving, R_moving = lqr_weights(config, p)
    return noise, torque, per_joint_mix(Q, Q_moving, held, 5), per_joint_mix(R, R_moving, held)


def _certified_choice(variants, radius_of, margin: float):
    """(the first of ``variants`` whose certificate ``radius_of`` is below ``margin``, else the
    first below 1, else None; [(variant, radius)] of those tried). Lazy: stops at the first below
    ``margin``."""
    tried = []
    for variant in variants:
        tried.append((variant, radius_of(variant)))
        if tried[-1][1] < margin:
            return variant, tried
    return next((v for v, r in tried if r < 1), None), tried


def _with_partly_held(config: ScenarioConfig, model: ControllerModel, trajectory, rest: RestDesign,
                      variants_at, margin: float, times=None) -> RestDesign:
    """``rest`` with a design for every pattern of held and moving joints the reference passes
    through (some joints at rest, not all; §7.3): ``variants_at(level, held)``'s first candidate
    certified (``_certified_choice``) on the arms with the held joints at the slopes REST_SLOPES
    and the moving ones free, on the model with the rest design's slope on the held joints and the
    moving design's on the others (and the moving design's numbers there, else the rest design's
    on every joint); for passivity feedback judged with its own partly held gains
    (``_passivity_partly_held_radius``). A pattern none certifies keeps the moving design
    (``rest.uncovered``, judged there by ``loop_certificates``), with one warning."""
    patterns, rows = partly_held_patterns(config, model, trajectory, times)
    modes = rest.at_rest.astype(int)
    s0 = design_slope(config)
    failed = []
    for index, pattern in enumerate(patterns):
        mask = np.array(pattern)
        arms = held_pattern_arms(mask)
        level = np.where(mask, rest.slope, s0)
        if config.feedback.kind == "passivity":
            radius_of = lambda v: _passivity_partly_held_radius(config, model, v[0], mask, arms)  # noqa: E731
        else:
            radius_of = lambda v: rest_loop_radius(config, model, v[0], v[1], arms)  # noqa: E731
        # the moving joints with the moving design's numbers first, then with the rest design's
        choice, tried = _certified_choice(itertools.chain(variants_at(level, mask), variants_at(level, None)),
                                          radius_of, margin)
        if choice is None:
            failed.append(f"joints {_joint_list(mask)} held: {min(r for _, r in tried):.4f}")
            rest.uncovered.append(pattern)
            continue
        radius = next(r for v, r in tried if v is choice)
        rest.partly_held.append(PartlyHeldDesign(pattern, choice[0], choice[1], choice[2], level, radius))
        modes[rows == index] = len(rest.partly_held) + 1
    rest.modes = modes
    if failed:
        warnings.warn(f"feedback.at_rest = \"certified\": no partly held design certifies where {'; '.join(failed)} "
                      "(spectral radius at best, needs < 1); the moving design runs there", RuntimeWarning, stacklevel=3)
    return rest


def _passivity_partly_held_radius(config: ScenarioConfig, model: ControllerModel, observer, held, arms) -> float:
    """The largest spectral radius, on ``arms``, of the passivity loop a partly held design runs:
    ``observer`` (an ObserverDesign) with each joint's own gains and rates (``passivity_rest_gains``),
    linearized at rest at sim.q0 (``passivity_compensator``)."""
    fb = config.feedback
    nj = model.params.num_joints
    gains, masks = passivity_rest_gains(config, model, [held])
    controller = PassivityController(model.params, config.timing.Ts, np.zeros((3, 2, nj)), fb.Lambda, fb.KD, fb.KI,
                                     rest_gains=gains, rest_schedule=[0, 2], rest_link_rates=masks, rates=fb.passivity_rates,
                                     disturbance_compensation=config.observer.disturbance if fb.disturbance_compensation else None)
    comp = passivity_compensator(controller, observer, config.sim.q0, controller._gains[2])
    return held_arms_radius(config, model, comp, arms)


def partly_held_patterns(config: ScenarioConfig, model: ControllerModel, trajectory, times=None):
    """([pattern], rows): the patterns of held (True) and moving joints, some of each, that the
    reference keeps for at least PARTLY_HELD_MIN_DWELL (``joints_at_rest`` at ``times``, default
    k T_s), in order of first appearance, and per sample the index of its pattern there (−1: none:
    every joint moving or at rest, or a shorter window)."""
    if times is None:
        Ts = config.timing.Ts
        times = np.arange(int(np.ceil(config.sim.t_final / Ts)) + 3) * Ts
    times = np.asarray(times, float)
    held = joints_at_rest(config, model, trajectory, times)
    mixed = held.any(axis=1) & ~held.all(axis=1)
    ends = np.append(times[1:], 2 * times[-1] - times[-2]) if len(times) > 1 else times + config.timing.Ts
    patterns, rows = [], np.full(len(times), -1)
    start = 0
    for k in range(1, len(times) + 1):   # runs of one pattern; a mixed run long enough is kept
        if k == len(times) or not np.array_equal(held[k], held[start]):
            if mixed[start] and ends[k - 1] - times[start] >= PARTLY_HELD_MIN_DWELL - 1e-9:
                pattern = tuple(bool(h) for h in held[start])
                if pattern not in patterns:
                    patterns.append(pattern)
                rows[start:k] = patterns.index(pattern)
            start = k
    return patterns, rows


def _joint_list(mask) -> str:
    return ", ".join(str(j + 1) for j in np.flatnonzero(mask))


def friction_rest(config: ScenarioConfig, model: ControllerModel, trajectory) -> RestDesign:
    """feedback.at_rest = "friction" (FRICTION_REST, §7.5): the RestDesign whose ``friction`` is the
    SlopeScheduledRest; its ``observer`` and ``servo`` are the design at the stuck arm (slope 1),
    the compensator of a motor that sits still."""
    from multirate_arm.systems.estimation.observer_design import design_kalman_observer, disturbance_input_matrix
    from multirate_arm.systems.feedback.friction_rest_design import SlopeScheduledRest
    from multirate_arm.systems.feedback.lqr_design import design_lqr_servo

    from .arm_diagram import measured_resolution

    p = model.params
    Ts = config.timing.Ts
    spec = FRICTION_REST
    Q, R = spec["weights"]
    resolution = measured_resolution(config, p)
    designs = {}

    def design_at(key):
        lin = friction_slope_model(config, model, np.asarray(key))
        obs = design_kalman_observer(lin, Ts, resolution, spec["disturbance_noise"], config.observer.disturbance,
                                     config.feedback.measurement, torque_noise=spec["torque_noise"])
        servo = design_lqr_servo(lin, Ts, Q, R)
        designs[key] = (obs, servo, lin)
        return obs.L, servo.K_x, servo.K_v

    free = model.linear
    scheduled = SlopeScheduledRest(design_at, free.A, free.B, free.E,
                                   disturbance_input_matrix(free, config.observer.disturbance),
                                   p.vector("DmC"), p.vector("DrC"), p.coulomb_velocity, Ts)
    stuck = (1.0,) * p.num_joints
    scheduled.gains(stuck)
    obs, servo, lin = designs[stuck]
    return RestDesign(obs, servo, lin, 1.0, reference_at_rest(config, model, trajectory), friction=scheduled)


def njoint_rest_design(config: ScenarioConfig, model: ControllerModel, trajectory, times=None) -> RestDesign | None:
    """The certified rest design for any joint count (NJOINT_REST, §7.3): its certificate
    (rest_loop_radius < 1) is checked here, at this arm and T_s; when it fails the softer variants
    NJOINT_REST_VARIANTS are tried in turn; when none passes, a one-line warning and None (the
    moving design throughout). With its partly held designs (``_with_partly_held``, the same
    variants)."""
    Ts = config.timing.Ts
    spec = NJOINT_REST
    choice, tried = _certified_choice(_njoint_rest_variants(config, model, spec["slope"]),
                                      lambda v: rest_loop_radius(config, model, v[0], v[1]), 1.0)
    if choice is not None:
        obs, servo, lin = choice
        rest = RestDesign(obs, servo, lin, spec["slope"], reference_at_rest(config, model, trajectory, times))
        return _with_partly_held(config, model, trajectory, rest,
                                 lambda level, held: _njoint_rest_variants(config, model, level, held), 1.0, times)
    warnings.warn(f"feedback.at_rest = \"certified\" not used at timing.Ts = {Ts:g} s: the rest design's loop on the "
                  f"held arm has spectral radius {', '.join(f'{r:.4f}' for _, r in tried)} for its {len(tried)} "
                  "variants (needs < 1); the moving design runs throughout", RuntimeWarning, stacklevel=2)
    return None


def _njoint_rest_variants(config: ScenarioConfig, model: ControllerModel, level, held=None):
    """NJOINT_REST's candidates (observer, servo, model) in the order NJOINT_REST_VARIANTS, on the
    model with the dampings D + ``level`` DC/ε (per joint or scalar); ``held``: a partly held
    pattern, whose moving joints take the moving design's numbers (``_partly_held_numbers``)."""
    from multirate_arm.systems.estimation.observer_design import design_kalman_observer, friction_disturbance_noise
    from multirate_arm.systems.feedback.lqr_design import design_lqr_servo, stiffness_lqr_weights

    from .arm_diagram import measured_resolution

    p = model.params
    Ts = config.timing.Ts
    spec = NJOINT_REST
    lin = friction_slope_model(config, model, level)
    rule = friction_disturbance_noise(p.vector("DmC"), p.vector("DrC"))
    Q, R = stiffness_lqr_weights(p.vector("k"))
    for torque_factor, weight_factor in NJOINT_REST_VARIANTS:
        noise, torque, Q_w, R_w = spec["disturbance_scale"] * rule, spec["torque_scale"] * torque_factor * rule, \
            weight_factor * np.asarray(Q, float), R
        if held is not None:
            noise, torque, Q_w, R_w = _partly_held_numbers(config, model, held, noise, torque, Q_w, R_w)
        obs = design_kalman_observer(lin, Ts, measured_resolution(config, p), noise, config.observer.disturbance,
                                     config.feedback.measurement, torque_noise=torque)
        yield obs, design_lqr_servo(lin, Ts, Q_w, R_w), lin


def held_pattern_arms(held) -> list:
    """The arms with the ``held`` joints (a mask) at each friction slope of REST_SLOPES, the others
    free: the arms a partly held design is certified on (§7.3)."""
    return [np.where(held, s, 0.0) for s in REST_SLOPES]


def held_arms_radius(config: ScenarioConfig, model: ControllerModel, compensator, arms=REST_SLOPES,
                     period: float | None = None) -> float:
    """The largest spectral radius of the loop ``compensator`` (``loop_certificates.Compensator``)
    closes on the held ``arms``: the plant with the dampings D + s DC/ε for each s of ``arms``
    (scalars or per joint, default REST_SLOPES, a barely held to a stuck arm), ZOH at ``period``
    (default T_s)."""
    from multirate_arm.systems.models import loop_certificates as lc

    Ts = config.timing.Ts if period is None else float(period)
    return max(lc.spectral_radius(lc.closed_loop_matrix(*lc.plant_pair(friction_slope_model(config, model, arm), Ts),
                                                        compensator)) for arm in arms)


def rest_loop_radius(config: ScenarioConfig, model: ControllerModel, observer, servo, slopes=REST_SLOPES) -> float:
    """The largest spectral radius of the rest design's loop (its own observer and servo) on the
    held arms (``slopes`` of the Coulomb slope, scalars or per joint, default REST_SLOPES; 0 is the
    free arm; loop_certificates): < 1 on REST_SLOPES is its certificate."""
    from multirate_arm.systems.feedback.lqr_design import disturbance_compensation_matrix
    from multirate_arm.systems.models import loop_certificates as lc

    Ts = config.timing.Ts
    G_d = (disturbance_compensation_matrix(config.observer.disturbance, model.params.num_joints)
           if config.feedback.disturbance_compensation else None)
    c = lc.lqr_compensator(observer.A_a, observer.B_a, observer.C_a, observer.L, servo.K_x, servo.K_v,
                           servo.C_i, Ts, G_d)
    return held_arms_radius(config, model, c, slopes)


def rest_known_table(config: ScenarioConfig, model: ControllerModel, compensation, rest: RestDesign):
    """Known increments w(k): the moving design's model while moving, the rest design's at rest, a
    partly held design's where only some joints are; with the friction-law rest design only the
    rigid-body terms (its prediction has the friction)."""
    if rest.friction is not None:
        return compensation.rigid_interval_response(model.linear)
    p = model.params
    eps = p.coulomb_velocity
    K = compensation.interval_response.shape[0]
    models = [design_model(config, model), rest.model] + [d.model for d in rest.partly_held]
    slopes = [design_slope(config), rest.slope] + [d.slope for d in rest.partly_held]
    return compensation.scheduled_interval_response(models, rest.schedule[:K],
                                                    [s * p.vector("DmC") / eps for s in slopes],
                                                    [s * p.vector("DrC") / eps for s in slopes])


def make_observer(config: ScenarioConfig, model: ControllerModel, x0: np.ndarray,
                  known_torques: bool = False, trajectory=None, known_table=None,
                  rest: RestDesign | None = None) -> DisturbanceObserver:
    Ts = config.timing.Ts
    measurement = config.feedback.measurement
    disturbance = config.observer.disturbance
    poles = config.observer.poles or None
    observer = DisturbanceObserver(model.linear, Ts, poles, disturbance, measurement, initial_state=x0,
                                   known_response=known_torques, design=observer_design(config, model),
                                   known_table=known_table, prior_at_start=True)
    if rest is not None:
        designs = [rest.observer] + [d.observer for d in rest.partly_held]
        return DisturbanceObserver(model.linear, Ts, poles, disturbance, measurement, initial_state=x0,
                                   known_response=known_torques, design=observer.design, known_table=known_table,
                                   rest_model=[(r.A_a, r.B_a, r.L) for r in designs], rest_schedule=rest.schedule,
                                   prior_at_start=True, friction_rest=rest.friction)
    if config.observer.friction_at_rest and model.params.friction and trajectory is not None:
        (A_r, B_r), rest_schedule = friction_at_rest_model(config, model, trajectory, disturbance, measurement)
        n_a = A_r.shape[0]
        radius = max(abs(np.linalg.eigvals((np.eye(n_a) - observer.L @ observer.C_a) @ A_r)))
        if radius < REST_MODEL_MAX_RADIUS:
            observer = DisturbanceObserver(model.linear, Ts, poles, disturbance, measurement, initial_state=x0,
                                           known_response=known_torques, design=observer.design,
                                           rest_model=(A_r, B_r), rest_schedule=rest_schedule, prior_at_start=True)
        else:
            warnings.warn(f"observer.friction_at_rest not used: the observer gain leaves the at-rest model's "
                          f"error dynamics with spectral radius {radius:.4f} (needs < {REST_MODEL_MAX_RADIUS})",
                          RuntimeWarning)
    return observer


#: The default LQR weights: positions 1e8, rates 1e4, integrals 1e11 / 1e10, R = 1 (found by
#: a search over the flagship scenarios; see README). Table 2's mapping is ``lqr_design.table2_lqr_weights``.
TUNED_WEIGHTS = ([1e8] * 4 + [1e4] * 4 + [1e11, 1e10], [1.0, 1.0])
#: The default: TUNED_WEIGHTS with the integral weights raised, joint 1's 1e11 → 2e11 and joint 2's
#: 1e10 → 2.5e10 (DESIGN §7.3): joint 2 then returns within 10 link counts 0.28 s after the
#: flagship's disturbance step (0.44 s with TUNED_WEIGHTS; both measured with the default rest design).
SETTLING_WEIGHTS = ([1e8] * 4 + [1e4] * 4 + [2e11, 2.5e10], [1.0, 1.0])
#: Slow weights whose loop is certified on the free and the stuck arm at T_s = 1, 2, 4 ms
#: with feedback.design_friction_slope = 0.03 and a Kalman observer (disturbance_noise 0.01):
#: angles 1e6, rates 1e5, integrals 1e6 / 1e5, R = 1 (loop_certificates; see README).
ROBUST_WEIGHTS = ([1e6] * 4 + [1e5] * 4 + [1e6, 1e5], [1.0, 1.0])


#: the weight sets searched on the two-joint Table 1 arm (feedback.weights)
TWO_JOINT_WEIGHTS = {"settling": SETTLING_WEIGHTS, "tuned": TUNED_WEIGHTS, "robust": ROBUST_WEIGHTS}


def weights_name(config: ScenarioConfig, num_joints: int) -> str:
    """feedback.weights with "auto" resolved: "settling" on a two-joint arm, "stiffness" (the rule
    of §7.1) on any other; a two-joint set on another joint count is a one-line error."""
    kind = config.feedback.weights
    if kind == "auto":
        return "settling" if num_joints == 2 else "stiffness"
    if kind in TWO_JOINT_WEIGHTS and num_joints != 2:
        raise UserInputError(f"feedback.weights = {kind!r} is a set for two joints; this arm has {num_joints}: "
                             "use \"auto\" or \"stiffness\" (the rule for any arm), \"table2\", or feedback.Q/R")
    return kind


def lqr_weights(config: ScenarioConfig, params):
    """(Q, R) of the LQR servo from feedback.Q/R, or the named weight set when they are empty
    (§7.1; ``params``: the controllers' ArmParameters, whose stiffnesses the rule scales by)."""
    from multirate_arm.systems.feedback.lqr_design import stiffness_lqr_weights, table2_lqr_weights

    fb = config.feedback
    num_joints = params.num_joints
    if fb.Q and fb.R:
        return fb.Q, fb.R   # the named set is not used
    kind = weights_name(config, num_joints)
    if kind == "table2":
        Qd, Rd = table2_lqr_weights(num_joints)
    elif kind == "stiffness":
        Qd, Rd = stiffness_lqr_weights(params.vector("k"))
    else:
        Qd, Rd = TWO_JOINT_WEIGHTS[kind]
    return (fb.Q or Qd), (fb.R or Rd)


def make_lqr(config: ScenarioConfig, model: ControllerModel, disturbance: str | None,
             rest: RestDesign | None = None) -> LqrServo:
    from multirate_arm.systems.feedback.lqr_design import design_lqr_servo

    Ts = config.timing.Ts
    fb = config.feedback
    Q, R = lqr_weights(config, model.params)
    design = design_lqr_servo(design_model(config, model), Ts, Q, R)
    return LqrServo(model.linear, Ts, Q, R, design=design,
                    disturbance_compensation=disturbance if fb.disturbance_compensation else None,
                    rest_design=None if rest is None else [rest.servo] + [d.servo for d in rest.partly_held],
                    rest_schedule=None if rest is None else rest.schedule,
                    rest_gains=None if rest is None or rest.friction is None else _scheduled_servo_gains(rest.friction))


def _scheduled_servo_gains(scheduled):
    """x̂ → (K_x, K_v) of the friction-law rest design at the estimate's slope."""
    def gains(x_est):
        _, K_x, K_v = scheduled.gains(scheduled.key(x_est))
        return K_x, K_v
    return gains


#: Passivity gains (Λ, K_D, K_I) wherever the reference is at rest (feedback.at_rest = "certified",
#: "stuck"): the held arm (friction slope DC/ε) tolerates a stiffer loop than the free one.
#: Found by a random search (log-normal steps on the 6 gains, the link rates in the law, §7.2, the
#: observer's d̂ subtracted) whose filter is the rest design's own rule: on every held arm
#: (REST_SLOPES) at T_s = 1, 2 and 4 ms the slowest mode decays within REST_DECAY_TIME (radii
#: 0.99854 / 0.99707 / 0.99511 against 0.99933 / 0.99867 / 0.99734), and whose objective is
#: disturbance_rejection's recovery at 2 ms on the full arm. Measured: recovery 1.09 / 1.13 s
#: (1.26 / 1.16 s at 4 ms). The earlier gains ([108, 1.7], [208, 640], [300, 24000]: 1.36 / 1.30 s)
#: certified below 1 but not within the decay rule (0.99882 at 4 ms, a 3.4 s mode): with two of
#: the four OpenBLAS kernels, passivity_observer at 4 ms rested at 13 and 21 counts on joint 2;
#: these rest within 7.6 counts in every case and kernel of that machine; on an AVX2 CPU two of
#: its three kernels rested at 4 ms at 12.1 / 12.9 counts (joint 2), a rounding-decided transient
#: carried by the 0.8 s held mode (§7.4, tests/test_blas_kernels.py).
PASSIVITY_REST = ([150.0, 2.1], [234.0, 1180.0], [732.0, 29100.0])
#: the passivity controller's rest observer (feedback.kind = "passivity", feedback.at_rest =
#: "certified"): CERTIFIED_REST's Kalman recipe (softened as REST_SOFTENING says) with these numbers,
#: judged on the passivity loop with PASSIVITY_REST (``rest_design``)
PASSIVITY_REST_OBSERVER = dict(slope=0.4, disturbance_noise=11.9, torque_noise=0.416)


def make_passivity(config: ScenarioConfig, model: ControllerModel, trajectory, feedback_only: bool,
                   rest: RestDesign | None = None) -> PassivityController:
    Ts = config.timing.Ts
    t_final = config.sim.t_final
    times = np.arange(int(np.ceil(t_final / Ts)) + 2) * Ts
    table = trajectory.evaluate(times, 2)
    fb = config.feedback
    use_rest = rest is not None and model.params.num_joints == 2
    gains, masks = passivity_rest_gains(config, model, [d.held for d in rest.partly_held]) if use_rest else (None, None)
    return PassivityController(model.params, Ts, table, fb.Lambda, fb.KD, fb.KI,
                               feedback_only=feedback_only, rest_gains=gains,
                               rest_schedule=rest.schedule if use_rest else None, rest_link_rates=masks,
                               disturbance_compensation=config.observer.disturbance if fb.disturbance_compensation else None,
                               rates=fb.passivity_rates)


def passivity_rest_gains(config: ScenarioConfig, model: ControllerModel, patterns) -> tuple[list, list]:
    """(gain sets, link-rate masks) after the moving gains: PASSIVITY_REST with the link rates, then
    per partly held pattern (§7.3) each joint's own design's gains and rates (the rest gains and link
    rates where held, the moving gains and feedback.passivity_rates where moving)."""
    from multirate_arm.systems.feedback.passivity_controller import partly_held_gains, positive_definite_gain

    fb = config.feedback
    nj = model.params.num_joints
    moving = [positive_definite_gain(g, nj, f"feedback.{name}") for g, name in
              zip((fb.Lambda, fb.KD, fb.KI), ("Lambda", "KD", "KI"))]
    rest_gains = [np.diag(g) for g in PASSIVITY_REST]
    held = [np.array(h) for h in patterns]
    return ([PASSIVITY_REST] + [partly_held_gains(moving, rest_gains, h) for h in held],
            [np.ones(nj, bool)] + [h | (fb.passivity_rates == "link") for h in held])


def passivity_compensator(controller: PassivityController, design, q_rest, gains=None, period: float | None = None):
    """The passivity law with ``gains`` (default its moving gains) linearized at rest at q_rest
    (central differences of Eq. 23) on the observer ``design`` (an ObserverDesign), its integral
    Σσ advancing by ``period`` (default the controller's T_s) per sample."""
    from multirate_arm.systems.models.loop_certificates import Compensator

    nj = controller.nj
    Ts = controller.Ts if period is None else float(period)
    n, na = design.num_states, design.num_augmented_states
    q_rest = np.asarray(q_rest, float)
    zero = np.zeros(nj)

    def law(xa, integral):
        x = xa[:n]
        u, sigma = controller.law(x, q_rest, zero, zero, integral, Lam, KD, KI,
                                  rates=controller.rates_of(controller._gains[0] if gains is None else gains))
        return (u if controller.G_d is None else u - controller.G_d @ xa[n:]), sigma

    Lam, KD, KI = (controller.Lam, controller.KD, controller.KI) if gains is None else gains

    h = 1e-6
    base = np.concatenate([np.zeros(n), np.zeros(na - n)])
    base[:2 * nj] = np.concatenate([q_rest, q_rest])
    F, H = np.zeros((nj, na)), np.zeros((nj, na))
    for j in range(na):
        e = np.zeros(na)
        e[j] = h
        (up, sp), (um, sm) = law(base + e, zero), law(base - e, zero)
        F[:, j], H[:, j] = (up - um) / (2 * h), Ts * (sp - sm) / (2 * h)
    F_v = -KI
    return Compensator(design.A_a, design.B_a, design.C_a, design.L, F, F_v, H, np.zeros((nj, nj)))


def loop_compensators(config: ScenarioConfig, model: ControllerModel, observer, feedback, kind: str):
    """(moving, rest) ``loop_certificates.Compensator`` of the observer + feedback actually built,
    linearized at rest; ``rest`` is None when the run uses one design throughout (§6, §7)."""
    from multirate_arm.systems.models import loop_certificates as lc

    Ts = config.timing.Ts
    d = observer.design
    if kind == "lqr":
        c = lc.lqr_compensator(d.A_a, d.B_a, d.C_a, d.L, feedback.K_x, feedback.K_v, feedback.C_i, Ts,
                               feedback.G_d)
    else:
        c = passivity_compensator(feedback, observer.design, config.sim.q0)
    if getattr(observer, "_models", None) is None:
        return c, None
    # A rest design (feedback.at_rest, observer.friction_at_rest): the observer's rest model and
    # gain, and the servo's rest gains where it has them.
    A_r, B_r, L_r = observer._models[1]
    F, F_v = c.F, c.F_v
    H = c.H
    if kind == "lqr" and feedback._rest is not None:
        K_x, K_v = feedback._gains[1]
        r = lc.lqr_compensator(A_r, B_r, c.C_a, L_r, K_x, K_v, feedback.C_i, Ts, feedback.G_d)
        F, F_v = r.F, r.F_v
    elif kind == "passivity" and len(feedback._gains) > 1:
        r = passivity_compensator(feedback, observer.design, config.sim.q0, feedback._gains[1])
        F, F_v, H = r.F, r.F_v, r.H
    return c, lc.Compensator(A_r, B_r, c.C_a, L_r, F, F_v, H, c.H_v)


def partly_held_compensators(config: ScenarioConfig, observer, feedback, kind: str, rest: RestDesign,
                             moving) -> list:
    """[(held joints' mask, ``loop_certificates.Compensator``)] of ``rest``'s partly held designs
    as the observer + feedback built run them (modes 2, 3, …), linearized at rest; ``moving`` the
    moving design's compensator (``loop_compensators``), whose measurement and integral maps they share."""
    from multirate_arm.systems.models import loop_certificates as lc

    c = moving
    out = []
    for mode, design in enumerate(rest.partly_held, start=2):
        A, B, L = observer._models[mode]
        if kind == "lqr":
            K_x, K_v = feedback._gains[mode]
            r = lc.lqr_compensator(A, B, c.C_a, L, K_x, K_v, feedback.C_i, config.timing.Ts, feedback.G_d)
            H = c.H
        else:
            r = passivity_compensator(feedback, observer.design, config.sim.q0, feedback._gains[mode])
            H = r.H
        out.append((np.array(design.held), lc.Compensator(A, B, c.C_a, L, r.F, r.F_v, H, c.H_v)))
    return out


def loop_certificates(config: ScenarioConfig, model: ControllerModel, observer, feedback, kind: str,
                      rest: RestDesign | None = None, postures=None, at: dict | None = None) -> dict:
    """closed_loop_spectral_radius_free / _stuck and controller_spectral_radius (loop_certificates)
    of the observer + feedback actually built, on the controllers' model at rest; with ``rest``'s
    partly held designs also closed_loop_spectral_radius_partly_held (the worst of them on its arms:
    its held joints at REST_SLOPES, the others free) and controller_spectral_radius_partly_held
    (the controller figure is then the worst of all its designs). Each figure is the worst over
    the rest ``postures`` (``rest_postures``, ``worst_over_postures``, which fills ``at``; None: at
    model.q_star)."""
    return worst_over_postures(config, model, postures, lambda c, m: _certificates_at_posture(
        c, m, observer, feedback, kind, rest, (config, model)), at)


def _certificates_at_posture(config: ScenarioConfig, model: ControllerModel, observer, feedback, kind: str,
                             rest: RestDesign | None, design=None) -> dict:
    """``loop_certificates`` at the one posture of ``config`` and ``model``; ``design`` the
    (config, model) the observer was designed on (default the same)."""
    moving, rest_comp = loop_compensators(config, model, observer, feedback, kind)
    figures = _loop_certificates(config, model, observer, feedback, moving, rest_comp, design)
    if rest is None or not (rest.partly_held or rest.uncovered):
        return figures
    from multirate_arm.systems.models import loop_certificates as lc

    n = observer.design.num_states
    comps = partly_held_compensators(config, observer, feedback, kind, rest, moving)
    # the patterns none certified run the moving design: it is judged there too
    judged = comps + [(np.array(pattern), moving) for pattern in rest.uncovered]
    figures["closed_loop_spectral_radius_partly_held"] = max(
        held_arms_radius(config, model, comp, held_pattern_arms(held)) for held, comp in judged)
    if comps:
        figures["controller_spectral_radius_partly_held"] = max(lc.spectral_radius(lc.controller_matrix(comp, n))
                                                                for _, comp in comps)
        figures["controller_spectral_radius"] = max(figures["controller_spectral_radius"],
                                                    figures["controller_spectral_radius_partly_held"])
    return figures


def _loop_certificates(config: ScenarioConfig, model: ControllerModel, observer, feedback, c, c_rest,
                       design=None) -> dict:
    """``loop_certificates`` of the moving and the rest design (compensators ``c``, ``c_rest``:
    ``loop_compensators``)."""
    from multirate_arm.systems.models import loop_certificates as lc

    Ts = config.timing.Ts
    stuck = rest_linear_model(config, model, lc.stuck_parameters(model.params))
    plants = {"free": lc.plant_pair(model.linear, Ts), "stuck": lc.plant_pair(stuck, Ts)}
    n = observer.design.num_states
    rho = lambda comp, pl: lc.spectral_radius(lc.closed_loop_matrix(*pl, comp))  # noqa: E731

    if c_rest is None:
        figures = lc.certificates(plants, [c], n)
        if held_arms_judge_the_moving_design(config, model):   # one design, at rest judged on every held arm
            figures["closed_loop_spectral_radius_stuck"] = held_arms_radius(config, model, c)
        return figures
    if getattr(observer, "_friction", None) is not None:   # §7.5: every frozen-slope loop
        rest_radius = max(frozen_slope_radii(config, model, observer._friction, feedback, design))
    else:
        # the moving design is judged on the free arm, the rest design on the held arms; the
        # crossed pairs are reported too.
        rest_radius = held_arms_radius(config, model, c_rest)
    return {
        "closed_loop_spectral_radius_free": rho(c, plants["free"]),
        "closed_loop_spectral_radius_stuck": rest_radius,
        # the worse of the two compensators, and each (analyze prints them per plant)
        "controller_spectral_radius": max(lc.spectral_radius(lc.controller_matrix(x, n)) for x in (c, c_rest)),
        "controller_spectral_radius_moving": lc.spectral_radius(lc.controller_matrix(c, n)),
        "controller_spectral_radius_rest": lc.spectral_radius(lc.controller_matrix(c_rest, n)),
        "closed_loop_spectral_radius_crossed": max(rho(c, plants["stuck"]), rho(c_rest, plants["free"])),
    }


def held_arms_judge_the_moving_design(config: ScenarioConfig, model: ControllerModel) -> bool:
    """Passivity feedback on an arm other than the two-joint one with feedback.at_rest = "certified"
    (or "friction", which is "certified" for passivity): no rest design, the moving design runs at
    rest too and is certified on every held arm (§7.3)."""
    return (config.feedback.kind == "passivity" and config.feedback.at_rest in ("certified", "friction")
            and model.params.num_joints != 2 and model.params.friction and config.sim.plant != "linear")


def frozen_slope_radii(config: ScenarioConfig, model: ControllerModel, scheduled, feedback, design=None) -> list:
    """The friction-law rest design's certificate (§7.5): the spectral radius of every grid
    point's frozen loop, its observer and servo on the arm with that friction slope (the
    compensator alone is judged at the stuck-arm design, where a held encoder leaves the
    estimate: ``loop_certificates``). The arm is ``config`` and ``model``'s (a rest posture's,
    §7.3); the observer's prediction at that slope is on ``design`` = (config, model) it was
    designed on (default the same)."""
    from multirate_arm.systems.estimation.observer_design import augmented_discrete_model
    from multirate_arm.systems.models import loop_certificates as lc

    Ts = config.timing.Ts
    radii = []
    for key in scheduled.grid_keys():
        L, K_x, K_v = scheduled.gains(key)
        lin = friction_slope_model(config, model, np.asarray(key))
        predicted = lin if design is None else friction_slope_model(*design, np.asarray(key))
        A_a, B_a, C_a = augmented_discrete_model(predicted, Ts, config.observer.disturbance,
                                                 config.feedback.measurement)
        comp = lc.lqr_compensator(A_a, B_a, C_a, L, K_x, K_v, feedback.C_i, Ts, feedback.G_d)
        radii.append(lc.spectral_radius(lc.closed_loop_matrix(*lc.plant_pair(lin, Ts), comp)))
    return radii


def _changed_design_keys(config: ScenarioConfig) -> list[str]:
    """The [feedback] design keys of its law and the [observer] keys of ``config`` that differ from
    their defaults (a certificate that fails there is the changed design's, not the default's)."""
    from dataclasses import fields

    law = ("weights", "Q", "R", "design_friction_slope") if config.feedback.kind == "lqr" else \
        ("Lambda", "KD", "KI", "passivity_rates")
    keys = {"feedback": law + ("rest_speed", "disturbance_compensation"),
            "observer": ("poles", "disturbance", "gain", "disturbance_noise", "torque_noise", "friction_at_rest")}
    changed = []
    for table, names in keys.items():
        section = getattr(config, table)
        defaults = {f.name: f.default for f in fields(type(section))}
        changed += [f"{table}.{k}" for k in names if getattr(section, k) != defaults[k]]
    return changed


def check_certificates(figures: dict, config: ScenarioConfig | None = None, at: dict | None = None) -> None:
    """Warn (one line) when a closed-loop certificate is not < 1; the hint names the default design
    unless ``config`` already runs it (then the model, measurement or timing is what it was not
    certified for). ``at``: figure → the rest posture where it was judged (``worst_over_postures``),
    named in the line."""
    def posture(key):
        if not at or key not in at:
            return ""
        return " at q = " + posture_text(at[key])

    bad = [f"{k} = {v:.4f}{posture(k)}" for k, v in figures.items()
           if k.startswith("closed_loop") and not k.endswith("crossed") and not v < 1]
    if not bad:
        return
    fb = None if config is None else config.feedback
    changed = [] if config is None else _changed_design_keys(config)
    if fb is not None and fb.at_rest == "certified" and fb.kind in ("lqr", "passivity") and changed:
        hint = (f"needs < 1; the design key{'s' if len(changed) > 1 else ''} {', '.join(changed)} "
                f"differ{'' if len(changed) > 1 else 's'} from the certified defaults")
    elif fb is not None and fb.at_rest == "certified" and fb.kind in ("lqr", "passivity"):
        hint = (f"needs < 1; this is the default certified design (feedback.kind = \"{fb.kind}\", feedback.at_rest "
                f"= \"certified\"), certified for the shipped arm with motor encoders at T_s = 1-4 ms: here the "
                f"model, the measurement (feedback.measurement = \"{fb.measurement}\") or the timing differs")
    else:
        hint = ("needs < 1; feedback.kind = \"lqr\" with the default feedback.at_rest = \"certified\" passes; "
                "passivity: the defaults (feedback.at_rest = \"certified\", the default gains and "
                "feedback.passivity_rates = \"motor\") pass")
    where = " or ".join(label for key, label in (("closed_loop_spectral_radius_free", "on the free arm"),
                                                 ("closed_loop_spectral_radius_stuck", "at rest"),
                                                 ("closed_loop_spectral_radius_partly_held",
                                                  "where some joints rest while others move"))
                        if any(b.startswith(key + " ") for b in bad)) or "at rest"
    if at and any(key in at for key in figures if key.startswith("closed_loop")):
        q_star = posture_text(config.model.q_star) if config is not None else "q*"
        hint += (f"; designed at model.q_star = {q_star}, judged at every posture where the reference rests: "
                 "a q* inside the range the arm moves through may pass")
    warnings.warn(f"the feedback design is not certified stable {where}: {', '.join(bad)} ({hint})",
                  RuntimeWarning, stacklevel=2)
