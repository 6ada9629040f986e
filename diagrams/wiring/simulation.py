"""Building a scenario's diagram, running it with Drake's Simulator, and reading its logs."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import LogVectorOutput, Multiplexer

from multirate_arm.systems.errors import UserInputError
from ..schema import ScenarioConfig



@dataclass
class LogGroup:
    """The VectorLogSink of a scenario and what its rows are: ``columns`` (log.csv names, in the
    order of the ``Scenario.log`` calls) with each its ``rows`` index in the sink's vector and
    whether it is ``held``.

    ``held`` marks a piecewise-constant signal of the discrete controllers: Drake's logger
    records at t the value held *before* the events at t, the log shows the value held on
    [t, t + T_s) (what the plant receives from t on), see ``collect_log``.
    """

    sink: object
    columns: list[str]
    rows: list[int]
    held: list[bool]


@dataclass
class Scenario:
    """A wired diagram ready to simulate, with its loggers and design facts."""

    config: ScenarioConfig
    builder: DiagramBuilder
    arm: object = None
    log_groups: list[LogGroup] = field(default_factory=list)
    facts: dict = field(default_factory=dict)   # design figures for metrics.json (N, cond_Bl, ...)
    initial_state: callable = None              # f(diagram, context) setting the initial state
    reference: object = None                    # trajectory y_d(t) for metrics, or None
    diagram: object = None
    controllers: dict = field(default_factory=dict)   # name → the per-block controller systems (designs)
    rest: object = None                         # its controllers.RestDesign (fixed period), for analyze

    _pending: list = field(default_factory=list)   # (port, rows, columns, held) until build()

    def log(self, port, columns: list[str], held: bool, rows: slice | None = None) -> None:
        """Record ``port`` in log.csv as ``columns`` (``held``: a discrete controller's signal);
        ``rows``: only those entries of the port (another call may record others of it)."""
        rows = range(port.size())[rows] if rows is not None else range(port.size())
        if len(rows) != len(columns):
            raise ValueError(f"log: port {port.get_name()!r} has {len(rows)} values to log, {len(columns)} columns")
        self._pending.append((port, rows, list(columns), held))

    def _add_loggers(self) -> None:
        """One VectorLogSink for every logged port, multiplexed (each port once, however many
        calls log parts of it): every logger is a system whose context Drake updates at every
        integrator step (about 0.3 µs each, a multiplexer as much)."""
        if not self._pending:
            return
        offsets, ports, keys = {}, [], []
        for port, *_ in self._pending:
            key = (port.get_system().get_name(), int(port.get_index()))
            keys.append(key)
            if key not in offsets:
                offsets[key] = sum(p.size() for p in ports)
                ports.append(port)
        if len(ports) == 1:
            signal = ports[0]
        else:
            mux = self.builder.AddNamedSystem("log_signals", Multiplexer([p.size() for p in ports]))
            for i, port in enumerate(ports):
                self.builder.Connect(port, mux.get_input_port(i))
            signal = mux.get_output_port(0)
        sink = LogVectorOutput(signal, self.builder, internal_log_period(self.config))
        sink.set_name("log")
        columns, rows, held = [], [], []
        for key, (_, port_rows, names, h) in zip(keys, self._pending):
            offset = offsets[key]
            columns += names
            rows += [offset + r for r in port_rows]
            held += [h] * len(names)
        self.log_groups.append(LogGroup(sink, columns, rows, held))
        self._pending.clear()

    def _add_divergence_guard(self) -> None:
        if self.arm is None or not hasattr(self.arm, "link_side_state"):
            return
        from multirate_arm.systems.models.linear_model import state_names

        names = state_names(self.arm.params.num_joints)
        command = getattr(self.arm, "commanded_torque", None)
        limit = np.asarray(self.arm.params.torque_limit, dtype=float)
        watch = command is not None and bool(np.any(np.isfinite(limit)))
        guard = self.builder.AddNamedSystem("divergence_guard", DivergenceGuard(
            names, self.config.sim.max_abs_angle, self.config.sim.max_abs_velocity, guard_period(self.config),
            torque_limit=limit if watch else None))
        self.builder.Connect(self.arm.link_side_state.get_output_port(), guard.get_input_port(0))
        if watch:
            self.builder.Connect(command, guard.GetInputPort("commanded_torque"))

    def build(self):
        self._add_loggers()
        self._add_divergence_guard()
        self.diagram = self.builder.Build()
        self.diagram.set_name(self.config.scenario.name or self.config.scenario.kind or "scenario")
        return self.diagram


#: the names of the per-block controller systems a tracking scenario may hold (``controller_system``)
CONTROLLER_BLOCKS = ("multirate_feedforward", "sampled_inverse_feedforward", "zpetc_feedforward",
                     "reference_generator", "disturbance_observer", "lqr_servo", "passivity_controller",
                     "fault_monitor")


def controller_system(diagram, name: str):
    """The per-block controller system ``name`` (one of ``CONTROLLER_BLOCKS``) of a scenario's
    diagram: its subsystem, or with sim.controller = "fused" the reference system its
    ``FusedController`` was made from (which holds the same design); None if the scenario has
    none. Another name is a one-line error (a typo would otherwise read as "no such block")."""
    if name not in CONTROLLER_BLOCKS:
        from ..config import _did_you_mean

        raise UserInputError(f"no controller block is named {name!r}{_did_you_mean(str(name), CONTROLLER_BLOCKS)}; "
                             f"the blocks: {', '.join(CONTROLLER_BLOCKS)}")
    if diagram.HasSubsystemNamed(name):
        return diagram.GetSubsystemByName(name)
    if diagram.HasSubsystemNamed("fused_controller"):
        return diagram.GetSubsystemByName("fused_controller").reference_systems.get(name)
    return None


def guard_period(config: ScenarioConfig) -> float:
    """The divergence guard's period: the frame period T_l = N T_s (a Python check at every T_s
    cost about 8 % of a flagship run; a diverging arm leaves its bounds within milliseconds anyway)."""
    return config.timing.Ts * max(1, int(config.timing.N))


def internal_log_period(config: ScenarioConfig) -> float:
    """The loggers' period: sim.log_period if it divides T_s, else T_s (decimated later)."""
    Ts = config.timing.Ts
    p = config.sim.log_period
    if p == 0:
        return Ts
    if not (isinstance(p, (int, float)) and p > 0 and math.isfinite(p)):
        raise UserInputError(f"sim.log_period = {p!r}: must be 0 (meaning T_s) or a positive number")
    ratio = Ts / p
    if ratio >= 1 and abs(ratio - round(ratio)) < 1e-9:
        return Ts / round(ratio)
    if ratio < 1 and abs(1 / ratio - round(1 / ratio)) < 1e-9:
        return Ts
    raise UserInputError(f"sim.log_period = {p}: must be T_s/L or L·T_s for a whole number L (T_s = {Ts})")


def log_decimation(config: ScenarioConfig) -> int:
    Ts = config.timing.Ts
    p = config.sim.log_period
    return 1 if p == 0 or p <= Ts else int(round(p / Ts))


def fixed_explicit_scheme(config: ScenarioConfig) -> str | None:
    """sim.integrator where it takes fixed explicit steps that a stiff mode limits (a scheme of
    ``integration_step.CHECKED_SCHEMES``), else None (error control, implicit schemes)."""
    from multirate_arm.systems.models.integration_step import CHECKED_SCHEMES, NO_ERROR_ESTIMATE

    scheme = config.sim.integrator
    if scheme == "cenic":
        raise UserInputError('sim.integrator = "cenic": Drake\'s CENIC integrator needs a MultibodyPlant named '
                             '"plant" with a SceneGraph and a mass on every body, and this arm has none of them '
                             '(its rotors are massless; DESIGN §10); choose another scheme, e.g. runge_kutta3 '
                             'or radau3')
    if not config.sim.fixed_step and scheme in NO_ERROR_ESTIMATE:
        raise UserInputError(f"sim.fixed_step = false with sim.integrator = \"{scheme}\": that scheme has no error "
                             "estimate and always takes fixed steps of sim.max_step; set sim.fixed_step = true, or "
                             "choose a scheme with error control (runge_kutta3, runge_kutta5, bogacki_shampine3, "
                             "radau3, ...)")
    return scheme if config.sim.fixed_step and scheme in CHECKED_SCHEMES else None


def _checked_as(config: ScenarioConfig, scheme: str) -> tuple[str, str | None]:
    """(the scheme whose stability applies, how a warning names it): Drake's semi-explicit Euler
    integrates a state without a position/velocity split (the linear plant's ``LinearSystem``, the
    symbolic plant's ``SymbolicVectorSystem``) by explicit Euler."""
    from multirate_arm.systems.models.integration_step import SEMI_EXPLICIT_EULER

    if scheme == SEMI_EXPLICIT_EULER and config.sim.plant != "full":
        return "explicit_euler", f"semi-explicit Euler (explicit Euler on the {config.sim.plant} plant's state)"
    return scheme, None


def _urdf_step_choice(config: ScenarioConfig, scheme: str = "runge_kutta3"):
    """``integration_step.choose_fixed_step`` for an arm from its URDF at M(sim.q0), or None."""
    from .. import config as cfg

    arm = cfg.flexible_arm(config, "plant")
    if arm is None:
        return None, None
    from multirate_arm.systems.models.integration_step import choose_fixed_step
    from multirate_arm.systems.models.rigid_body_model import RigidBodyModel

    # the linear plant is the model at model.q_star; the full arm starts at sim.q0
    q = config.model.q_star if config.sim.plant == "linear" else config.sim.q0
    M = RigidBodyModel(arm).mass_matrix(list(q))
    params = _without_friction_on_a_linear_plant(config, arm.params)
    return choose_fixed_step(params, M, period=config.timing.Ts, scheme=scheme), (params, M)


def _without_friction_on_a_linear_plant(config: ScenarioConfig, params):
    """The linear plant has no friction law: its stiffest mode is the free model's, not the stuck one."""
    return params.replace(friction=False) if config.sim.plant == "linear" else params


def _step_choice(config: ScenarioConfig, scheme: str = "runge_kutta3"):
    """(``choose_fixed_step`` of ``scheme`` with the period T_s, (params, M)) for the generated
    two-link arm (M over q2 ∈ [0, π] and at sim.q0) or an arm from its rigid URDF (M at sim.q0);
    (None, None) for a URDF already in the flexible form (its model is not known here). On the
    linear plant (no friction law) the free model's modes limit the step."""
    if config.plant.urdf:
        return _urdf_step_choice(config, scheme)
    from .. import config as cfg
    from multirate_arm.systems.models.integration_step import choose_fixed_step
    from multirate_arm.systems.plant.parameters import mass_matrix_table1

    params = _without_friction_on_a_linear_plant(config, cfg.arm_parameters(config, "plant"))
    # the arm sticks wherever a move ends, not only at sim.q0: the worst over q2 ∈ [0, π] and q0
    angles = np.append(np.linspace(0.0, math.pi, 7), float(config.sim.q0[1]))
    M = np.array([mass_matrix_table1(params, q2) for q2 in angles])
    return choose_fixed_step(params, M, period=config.timing.Ts, scheme=scheme), (params, M)


def integrator_step(config: ScenarioConfig, warn: bool = True) -> float:
    """sim.max_step, or when it is 0 the default: T_s/4, shortened to T_s/m (m > 4) where the
    arm's stiffest mode needs it for the fixed explicit scheme (``integration_step.choose_fixed_step``,
    a fraction of the scheme's stability limit on the Coulomb-stuck mode, 2/3 or RK2's 0.854). On the two-link arm with RK3
    the step is then at most 0.504 ms (from T_s ≈ 2.02 ms on; 0.5 ms at T_s = 4 and 8 ms): at
    T_s/4 = 1 ms (beyond that mode's stability limit, 0.76 ms) the
    feedforward alone was 12 link counts off at 4 ms and 690 at 6 ms, against 1.0 and 9.8 with
    0.5 ms steps (DESIGN §10); with RK2 (limit 0.60 ms, 0.854 of it taken) it is T_s/4 = 0.5 ms at 2 ms. An arm from
    its URDF whose mode needs less than T_s/4 uses error control instead with a scheme that has an
    error estimate (RK3, Bogacki–Shampine 3, RK5: ``uses_error_control``). ``warn``: a user's fixed
    explicit step longer than that safe step gives an ``IntegrationStepWarning``
    (``integration_step.check_fixed_step``)."""
    step = config.sim.max_step
    if not (isinstance(step, (int, float)) and step >= 0 and math.isfinite(step)):
        raise UserInputError(f"sim.max_step = {step!r}: must be 0 (meaning T_s/4) or a positive number [s]")
    from multirate_arm.systems.models.integration_step import ERROR_ESTIMATE

    scheme = fixed_explicit_scheme(config)
    if step == 0:
        default = config.timing.Ts / 4
        # a URDF arm needing less than T_s/4 with an error estimate: error control (``uses_error_control``)
        if scheme is not None and not (config.plant.urdf and scheme in ERROR_ESTIMATE):
            choice, _ = _step_choice(config, _checked_as(config, scheme)[0])
            if choice is not None:
                return min(default, choice.step)
        return default   # fixed, or with error control up to it (``uses_error_control``)
    if scheme is not None and warn:
        checked, name = _checked_as(config, scheme)
        choice, model = _step_choice(config, checked)
        if choice is not None:
            from multirate_arm.systems.models.integration_step import check_fixed_step

            check_fixed_step(float(step), *model, scheme=checked, name=name)
    return float(step)


def uses_error_control(config: ScenarioConfig) -> bool:
    """Whether the integrator controls its error: sim.fixed_step = false, or automatically for an
    arm from its URDF with sim.max_step = 0 whose stiffest mode (the Coulomb slope DC/ε over its
    lightest link, ``integration_step.choose_fixed_step``) needs a fixed step of its scheme below
    T_s/4, for the schemes with an error estimate (RK3, Bogacki–Shampine 3, RK5): error control at
    sim.accuracy is then the faster accurate choice (7-joint test arm, feedforward alone with
    friction and gravity: the same log to 5e-10 rad as fixed RK3 at the 11.6 µs safe step, 3.3x
    faster)."""
    from multirate_arm.systems.models.integration_step import ERROR_ESTIMATE

    if not config.sim.fixed_step:
        return True
    if config.sim.max_step != 0 or config.sim.integrator not in ERROR_ESTIMATE:
        return False
    choice, _ = _urdf_step_choice(config, config.sim.integrator)
    return choice is not None and choice.step < config.timing.Ts / 4


def simulator_config(config: ScenarioConfig) -> SimulatorConfig:
    """The sim.* integrator keys as Drake's ``SimulatorConfig`` (applied by ``ApplySimulatorConfig``).

    sim.integrator → integration_scheme, sim.max_step (0: T_s/4) → max_step_size, sim.accuracy →
    accuracy, ``uses_error_control`` → use_error_control (schemes without an error estimate, e.g.
    runge_kutta2, take fixed steps of max_step_size; with sim.fixed_step = false they are refused).
    """
    return SimulatorConfig(integration_scheme=config.sim.integrator, max_step_size=integrator_step(config, warn=False),
                           accuracy=float(config.sim.accuracy),
                           use_error_control=uses_error_control(config))


#: schemes that solve each step by Newton iterations (at fixed steps their tolerance is sim.accuracy)
IMPLICIT_SCHEMES = ("implicit_euler", "radau1", "radau3", "velocity_implicit_euler")


class ArmSimulator(Simulator):
    """Drake's ``Simulator`` whose ``AdvanceTo`` refuses, with a one-line UserInputError, a time
    before the context's (or not finite): Drake's own check there aborts the process (a
    ``DRAKE_DEMAND``), which in a notebook kills the kernel."""

    def AdvanceTo(self, boundary_time):
        now = self.get_context().get_time()
        if not (isinstance(boundary_time, (int, float, np.number)) and not isinstance(boundary_time, bool)
                and math.isfinite(boundary_time) and boundary_time >= now):
            raise UserInputError(f"AdvanceTo({boundary_time!r}): a simulator only advances, to a finite time at or "
                                 f"after its context's t = {now:g} s (for an earlier time build the scenario again)")
        return super().AdvanceTo(boundary_time)


def make_simulator(diagram, config: ScenarioConfig):
    """A Simulator with the configured integrator (settings validated in build_scenario).

    An implicit scheme at fixed steps gets sim.accuracy as its Newton tolerance: Drake's
    ApplySimulatorConfig sets the accuracy only with error control and leaves it NaN otherwise
    (a loose default; on the 7-joint flagship Radau3's error then did not shrink with the step,
    1.8e-7 rad at T_s/4 and 5.1e-7 at T_s/8; with the tolerance, 1.3e-7 and 8.2e-8, DESIGN §10)."""
    simulator = ArmSimulator(diagram)
    settings = simulator_config(config)
    ApplySimulatorConfig(settings, simulator)
    if settings.integration_scheme in IMPLICIT_SCHEMES and not settings.use_error_control:
        simulator.get_mutable_integrator().set_target_accuracy(settings.accuracy)
    return simulator


@dataclass
class RunResult:
    columns: dict[str, np.ndarray]
    wall_time_s: float
    t_final: float
    integrator_steps: int
    derivative_evaluations: int
    diverged: str | None = None   # the one-line reason when the run was stopped early


class SimulationDiverged(RuntimeError):
    """The plant state became non-finite or left the configured bounds (exit status 3)."""

    def __init__(self, message: str, result: "RunResult"):
        super().__init__(message)
        self.result = result


class DivergenceGuard(LeafSystem):
    """Stops the simulation when the arm's state is non-finite or out of bounds.

    in ``link_side_state`` (4 n_j) [φ, q, φ', q'], checked by a periodic publish event every
    ``period`` (the scenarios: the frame period T_l = N T_s, ``guard_period``): |angle| ≤ sim.max_abs_angle, |rate| ≤ sim.max_abs_velocity, or
    the event returns ``ReachedTermination`` with a one-line reason. With ``torque_limit``
    (n_j, link side) also in ``commanded_torque`` (n_j): the command before saturation, a
    divergence when |τ_i| > ``TORQUE_FACTOR`` × limit_i (the saturation hides it from the plant).
    """

    #: a command beyond this multiple of the torque limit is a divergence
    TORQUE_FACTOR = 100.0

    def __init__(self, names, max_abs_angle: float, max_abs_velocity: float, period: float, torque_limit=None):
        super().__init__()
        n = len(names)
        self._names = list(names)
        self._bounds = np.concatenate([np.full(n // 2, max_abs_angle), np.full(n - n // 2, max_abs_velocity)])
        self._state = self.DeclareVectorInputPort("link_side_state", n)
        self._torque = None
        if torque_limit is not None:
            limit = np.asarray(torque_limit, dtype=float).ravel()
            self._torque = self.DeclareVectorInputPort("commanded_torque", limit.size)
            self._torque_bounds = self.TORQUE_FACTOR * limit
        self.DeclarePeriodicPublishEvent(period, 0.0, self._check)

    def _check(self, context):
        x = self._state.Eval(context)
        bad = ~(np.abs(x) <= self._bounds)   # also true for NaN
        if self._torque is not None and not bad.any():
            tau = self._torque.Eval(context)
            over = ~(np.abs(tau) <= self._torque_bounds)
            if over.any():
                k = int(np.flatnonzero(over)[0])
                return EventStatus.ReachedTermination(
                    self, f"simulation diverged at t = {context.get_time():.6g} s: commanded torque tau{k + 1} = "
                          f"{tau[k]:.3g} N m exceeds {self.TORQUE_FACTOR:g} x its limit {self._torque_bounds[k] / self.TORQUE_FACTOR:g} N m")
        if not bad.any():
            return EventStatus.Succeeded()
        k = int(np.flatnonzero(bad)[0])
        what = "is not finite" if not np.isfinite(x[k]) else f"= {x[k]:.3g} exceeds {self._bounds[k]:g}"
        return EventStatus.ReachedTermination(
            self, f"simulation diverged at t = {context.get_time():.6g} s: {self._names[k]} {what} "
                  f"(bounds sim.max_abs_angle, sim.max_abs_velocity)")


#: Drake log samples kept between drains when sim.log_period is a multiple L > 1 of T_s (``run``)
LOG_CHUNK_SAMPLES = 2000


def run(scenario: Scenario) -> RunResult:
    """Simulate ``scenario`` to sim.t_final and return its log (as documented for log.csv).

    With sim.log_period = L·T_s (L > 1) the logger still records at T_s (a held signal's row needs
    the sample one T_s after it, ``LogGroup``), but the run advances in chunks of
    ``LOG_CHUNK_SAMPLES`` logger periods, keeps the rows log.csv shows and clears Drake's log
    after each (``DecimatedLog``): the memory a run holds grows with t_final / sim.log_period, not
    with t_final / T_s. The chunk ends are the logger's own event times, where the integrator stops
    anyway, so the log is the one a single ``AdvanceTo`` gives, bit for bit.

    Raises ``SimulationDiverged`` (carrying the log up to the stop) when the state diverges.
    """
    config = scenario.config
    t_final = config.sim.t_final
    diagram = scenario.diagram or scenario.build()
    simulator = make_simulator(diagram, config)
    context = simulator.get_mutable_context()
    if scenario.initial_state is not None:
        scenario.initial_state(diagram, context)
    period = internal_log_period(config)
    step = log_decimation(config)
    log = DecimatedLog(scenario, context)
    # One extra logger period so that held signals at t_final are known (see LogGroup);
    # 1.5 periods because Drake's event times k·period can round just past t_final + period.
    end = t_final + 1.5 * period
    stop: list[str] = []
    start = time.perf_counter()
    try:
        status = simulator.Initialize()
        if not status.succeeded():
            stop.append(status.message())
        else:
            k = 0
            while True:
                k += LOG_CHUNK_SAMPLES
                target = min(k * period, end) if step > 1 else end   # k·period: the logger's event time
                status = simulator.AdvanceTo(target)
                if status.reason() == status.ReturnReason.kReachedTerminationCondition:
                    stop.append(status.message())
                    break
                if target >= end:
                    break
                log.drain()
    except RuntimeError as err:  # Drake's own NaN checks, integrator failures
        stop.append(f"simulation failed at t = {context.get_time():.6g} s: {str(err).splitlines()[0]}")
    wall = time.perf_counter() - start
    integrator = simulator.get_integrator()
    t_end = min(t_final, context.get_time()) if stop else t_final
    columns = log.columns(t_end)
    result = RunResult(columns, wall, t_end, integrator.get_num_steps_taken(),
                       integrator.get_num_derivative_evaluations(), stop[0] if stop else None)
    if stop:
        raise SimulationDiverged(stop[0], result)
    return result


class DecimatedLog:
    """The rows of a run's log that log.csv shows, every ``step``-th logger sample (``step`` = L
    for sim.log_period = L·T_s, else 1): of logger sample g (counted from the run's first), a
    continuous signal's value where g = r L, a held signal's where g = r L + 1 (the value held
    on [t_g−1, t_g), ``LogGroup``). ``drain`` takes them from Drake's logs and clears those
    (``run``: memory bounded by the log period), ``columns`` gives the log.csv columns up to
    ``t_final`` (the rest of the log taken as it is, not cleared)."""

    def __init__(self, scenario: Scenario, context):
        self._groups = scenario.log_groups
        self._context = context
        self._step = log_decimation(scenario.config)
        self._seen = [0] * len(self._groups)                    # samples drained so far, per group
        self._parts = [([], [], []) for _ in self._groups]       # (times, continuous, held) chunks

    def drain(self, clear: bool = True) -> None:
        for i, group in enumerate(self._groups):
            log = group.sink.FindMutableLog(self._context)
            n = log.num_samples()
            if n == 0:
                continue
            # samples g0, g0 + 1, ... of this chunk: those at g ≡ 0 and at g ≡ 1 (mod L), g ≥ 1
            # (slices of Drake's own arrays: views, copied only when the log is then cleared and reused)
            g0, step = self._seen[i], self._step
            first_held = (1 - g0) % step
            if g0 + first_held < 1:
                first_held += step
            at_row, after_row = slice((-g0) % step, None, step), slice(first_held, None, step)
            times, data = log.sample_times(), log.data()
            keep = np.array if clear else np.asarray
            t_parts, continuous, held = self._parts[i]
            t_parts.append(keep(times[at_row]))
            continuous.append(keep(data[:, at_row]))
            held.append(keep(data[:, after_row]))
            self._seen[i] += n
            if clear:
                log.Clear()

    def columns(self, t_final: float) -> dict[str, np.ndarray]:
        self.drain(clear=False)
        columns: dict[str, np.ndarray] = {}
        t = None
        for group, (t_parts, continuous, held) in zip(self._groups, self._parts):
            width = group.sink.get_input_port().size()
            times, at, after = (_joined(t_parts, (0,), 0), _joined(continuous, (width, 0), 1),
                                _joined(held, (width, 0), 1))
            if any(group.held):   # a row needs the sample after it
                times = times[:min(len(times), after.shape[1])]
            t = times if t is None else t[:min(len(t), len(times))]
            for name, row, h in zip(group.columns, group.rows, group.held):
                columns[name] = after[row, :len(times)] if h else at[row, :len(times)]
        index = np.flatnonzero(t <= t_final + 1e-9)
        out = {"t": t[index]}
        for name, row in columns.items():
            out[name] = row[index]
        return out


def _joined(parts: list, empty_shape: tuple, axis: int) -> np.ndarray:
    """``parts`` joined along ``axis`` (a single part as it is, not copied)."""
    if not parts:
        return np.zeros(empty_shape)
    return parts[0] if len(parts) == 1 else np.concatenate(parts, axis=axis)


def collect_log(scenario: Scenario, context, t_final: float) -> dict[str, np.ndarray]:
    """The log.csv columns recorded in ``context`` up to ``t_final`` (``DecimatedLog``; Drake's
    logs are left as they are)."""
    return DecimatedLog(scenario, context).columns(t_final)
