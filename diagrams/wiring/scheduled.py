"""The controllers of a run on a sampling schedule, made from its configuration (DESIGN §9).

``timing.schedule`` = [] keeps the fixed (timing.Ts, timing.N) and none of this is used. A list
of [t, T_s, N] rows or ``"auto"`` (``automatic_schedule`` over ``timing.candidates``) gives a
``Schedule``; then every discrete system follows it on the base tick: the multirate feedforward
(with model compensation) or a single-rate baseline (each row's T_s, N = 1), the encoders' sampling, the observer and the LQR servo (one design
per distinct T_s and mode, each made by the fixed-rate functions of ``controllers`` at that
T_s), the passivity controller and the fault monitor. The simulation clock (loggers, integrator
step from the rule of T_s = T_b, divergence guard) is the base tick (:func:`clock_config`).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.scheduling.sampling_schedule import SampleClock, Schedule, composed_response

from ..schema import ScenarioConfig
from . import controllers as ctl


def uses_schedule(config: ScenarioConfig) -> bool:
    return bool(config.timing.schedule)


def base_tick(config: ScenarioConfig):
    return config.timing.base_tick or None


def automatic_design(config: ScenarioConfig, model=None, trajectory=None):
    """The ``ScheduleDesign`` of ``automatic_schedule`` for this configuration (§9): the scenario's
    reference, its controllers' model and — with LQR feedback — the sampled loop of the run's own
    moving observer and servo at each candidate T_s (``controllers.observer_design``, the LQR on
    ``controllers.design_model``), the model-error torques and the scenario's disturbance step."""
    from multirate_arm.systems.feedback.lqr_design import design_lqr_servo, disturbance_compensation_matrix
    from multirate_arm.systems.scheduling.schedule_design import lqr_observer_closed_loop

    from .arm_diagram import measured_resolution

    check_candidates(config)
    model = model or ctl.controller_model(config)
    if trajectory is None:
        trajectory = ctl.make_trajectory(config)
        ctl.check_trajectory_fits(config, trajectory)
    loop = None
    if config.feedback.kind == "lqr":
        Q, R = ctl.lqr_weights(config, model.params)
        resolution = measured_resolution(config, model.params)
        G_d = (disturbance_compensation_matrix(config.observer.disturbance, model.params.num_joints)
               if config.feedback.disturbance_compensation else None)

        def loop(Ts: float):
            at = config.replace("timing", Ts=Ts)
            observer = ctl.observer_design(at, model)
            servo = design_lqr_servo(ctl.design_model(at, model), Ts, Q, R)
            return lqr_observer_closed_loop(model.linear, observer, servo, resolution, G_d)
    d = config.disturbance
    disturbance = np.asarray(d.torque) if any(d.torque) and d.side == "link" else None
    with warnings.catch_warnings():   # a candidate's cond(B_l) warning: the run's feedforward warns if it uses it
        warnings.filterwarnings("ignore", message="lifted input matrix")
        return _automatic(config, model, trajectory, loop, disturbance)


def _automatic(config, model, trajectory, loop, disturbance):
    from multirate_arm.systems.scheduling.schedule_design import automatic_schedule

    d = config.disturbance
    return automatic_schedule(
        model.linear.A, model.linear.B, trajectory, config.sim.t_final,
        candidates=[list(c) for c in config.timing.candidates], tolerance=config.timing.tolerance,
        min_dwell=config.timing.min_dwell, base_tick=base_tick(config), closed_loop=loop, params=model.params,
        model_error=config.timing.model_error, friction_error=config.timing.friction_error,
        disturbance=disturbance, disturbance_time=d.t_on if disturbance is not None else None,
        max_cond=config.feedforward.max_condition, reference=config.feedforward.reference,
        feedback=config.feedback.kind != "none", allowed=rest_certified_mask(config, model, trajectory),
        mass_matrix=model.rigid.mass_matrix if model.rigid is not None else None)   # M(q) from the URDF


def rest_certified_mask(config: ScenarioConfig, model, trajectory):
    """For ``automatic_schedule``: with feedback and a rest design (§7.3), a candidate T_s whose rest
    design is not certified (``controllers.rest_design`` returns None) is not allowed in a window
    where the reference is at rest at some instant (the rest design would run there: at 8 ms the
    moving design would hold the arm instead, and its stuck loop is not stable), nor in one where
    the reference keeps a partly held pattern (§7.3) whose design is not certified at that T_s.
    None otherwise, and for passivity on an arm of other than two joints, which has no rest design
    (its moving design runs at rest too, ``controllers.held_arms_judge_the_moving_design``)."""
    if config.feedback.kind == "none" or config.feedback.at_rest == "same" or config.sim.plant == "linear" \
            or not model.params.friction or ctl.held_arms_judge_the_moving_design(config, model):
        return None
    fine = min(Ts for Ts, _ in config.timing.candidates)
    times = np.arange(int(np.ceil(config.sim.t_final / fine)) + 3) * fine
    patterns, rows = ctl.partly_held_patterns(config, model, trajectory, times)
    certified, partly = [], []   # per candidate: its rest design, and its partly held design per pattern
    for Ts, _ in config.timing.candidates:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            rest = ctl.rest_design(config.replace("timing", Ts=float(Ts)), model, trajectory, times)
        certified.append(rest is not None)
        held = set() if rest is None else {d.held for d in rest.partly_held}
        partly.append([pattern in held for pattern in patterns])
    certified = np.array(certified)
    partly = np.array(partly, dtype=bool).reshape(len(certified), len(patterns))

    def allowed(starts, window):
        out = np.ones((len(starts), len(certified)), dtype=bool)
        for w, t0 in enumerate(starts):
            t = t0 + np.arange(int(round(window / fine))) * fine
            if np.any(ctl.reference_at_rest(config, model, trajectory, t)):
                out[w] = certified
            k = np.clip(np.round(t / fine).astype(int), 0, len(rows) - 1)
            for g in set(rows[k][rows[k] >= 0].tolist()):   # a partly held pattern here: its design too
                out[w] &= partly[:, g]
        return out

    return allowed


def run_schedule(config: ScenarioConfig, model=None, trajectory=None) -> Schedule | None:
    """The run's ``Schedule`` (None without ``timing.schedule``); bad entries are one-line errors."""
    entries = config.timing.schedule
    if not entries:
        return None
    if config.observer.friction_at_rest:
        raise UserInputError("timing.schedule with observer.friction_at_rest = true: not supported; the default "
                             "feedback.at_rest = \"certified\" rest design follows the schedule")
    if model is not None and ctl.uses_friction_rest(config, model.params, trajectory is not None):
        # the friction-law design's gain schedule is not part of the scheduled systems: the run diverged
        raise UserInputError("timing.schedule with feedback.at_rest = \"friction\": not supported (its slope-"
                             "scheduled gains do not follow a sampling schedule); use the default "
                             "feedback.at_rest = \"certified\", whose rest design does")
    if entries != "auto" and base_tick(config) is not None:   # "auto": automatic_design checks it
        _check_ticks(config, base_tick(config))                 # (before the rows count their ticks)
    if entries == "auto":
        chosen = automatic_design(config, model, trajectory).schedule
        if base_tick(config) is None:      # the clock of the periods actually chosen, when it divides them
            try:
                return Schedule.from_entries(chosen.entries())
            except UserInputError:
                pass
        return chosen
    schedule = Schedule.from_entries([list(e) for e in entries], base_tick(config))
    if base_tick(config) is None:   # the tick the rows' periods give (a given one was checked above)
        _check_ticks(config, schedule.base_tick)
    return schedule


def check_candidates(config: ScenarioConfig) -> None:
    """timing.candidates against the run, before any design (as timing.Ts is): each sub-period
    within sim.t_final, and the run's ticks at it within the sampling instants a run may have."""
    if config.timing.base_tick:
        _check_ticks(config, config.timing.base_tick)
    for k, (Ts, _) in enumerate(config.timing.candidates):
        if Ts > config.sim.t_final:
            raise UserInputError(f"timing.candidates[{k}] sub-period = {Ts:g} s is longer than sim.t_final = "
                                 f"{config.sim.t_final:g} s; give candidates shorter than the run")
        _check_ticks(config, Ts, f"timing.candidates[{k}] sub-period")


def _check_ticks(config: ScenarioConfig, tick: float, what: str = "timing.base_tick") -> None:
    """The run's base ticks, sim.t_final / T_b, within the sampling instants a run may have."""
    from .scenario_builders import MAX_SAMPLES

    ticks = config.sim.t_final / tick
    if ticks > MAX_SAMPLES:
        raise UserInputError(f"sim.t_final / {what} = {ticks:.3g} base ticks; at most {MAX_SAMPLES:,} "
                             f"are allowed (the schedule's tables cover every tick of the run)")


def clock_config(config: ScenarioConfig, schedule: Schedule) -> ScenarioConfig:
    """The configuration the simulation reads its clock from: timing.Ts = the base tick (loggers
    at T_b unless sim.log_period says otherwise, the fixed step chosen for T_s = T_b: T_b/4 or
    shorter, DESIGN §10; the divergence guard at T_b)."""
    return config.replace("timing", Ts=schedule.base_tick)


def _periods(schedule: Schedule) -> list[int]:
    """Distinct sub-periods (ticks) in order of first use."""
    return list(dict.fromkeys(s.Ts for s in schedule.segments))


def _entry(schedule: Schedule, Ts_ticks: int) -> str:
    k = next(i for i, s in enumerate(schedule.segments) if s.Ts == Ts_ticks)
    return f"timing.schedule[{k}] (T_s = {Ts_ticks * schedule.base_tick * 1e3:.6g} ms)"


@dataclass
class ScheduledTiming:
    """Per sample instant t_k of the run (k < K): its period's index, its mode, its design."""

    schedule: Schedule
    clock: SampleClock
    periods: list            # distinct T_s [ticks]
    ticks: np.ndarray        # t_k [ticks] (K,)
    period_index: np.ndarray  # (K,) index into periods
    at_rest: np.ndarray      # (K,) the reference at rest at t_k
    mode: np.ndarray         # (K,) 0 the moving design, 1 the rest design (at rest and certified at that
    #                          T_s), 2 + g the partly held design of patterns[g] (where certified at that T_s)
    rest: list               # per period: RestDesign or None
    design: np.ndarray       # (K,) modes · period_index + mode
    patterns: list = field(default_factory=list)   # the partly held patterns (controllers.partly_held_patterns)
    uncovered: list = field(default_factory=list)  # (period, pattern index) running the moving design there

    @property
    def modes(self) -> int:
        """Designs per period: the moving, the rest and one per partly held pattern."""
        return 2 + len(self.patterns)

    @property
    def times(self) -> np.ndarray:
        return self.ticks * self.schedule.base_tick


def scheduled_timing(config: ScenarioConfig, model, trajectory, schedule: Schedule, feedback: bool) -> ScheduledTiming:
    """The sample instants up to t_final plus two of the longest frames, and, with feedback, the
    rest design at each distinct T_s (``controllers.rest_design``; where it is not certified at a
    T_s the moving design runs at rest in that T_s's segments, with a one-line warning)."""
    clock = SampleClock(schedule)
    Tl_max = max(s.Tl for s in schedule.segments) * schedule.base_tick
    K = clock.count(config.sim.t_final + 2 * Tl_max) + 1
    ticks = clock.ticks(np.arange(K))
    periods = _periods(schedule)
    period_index = np.array([periods.index(p) for p in clock.periods(np.arange(K))])
    times = ticks * schedule.base_tick
    at_rest = ctl.reference_at_rest(config, model, trajectory, times)
    rest = [None] * len(periods)
    patterns, pattern_rows = [], np.full(K, -1)
    if feedback:
        if (config.feedback.at_rest == "certified" and model.params.friction and config.sim.plant != "linear"
                and not ctl.held_arms_judge_the_moving_design(config, model)):   # that one has no rest design
            patterns, pattern_rows = ctl.partly_held_patterns(config, model, trajectory, times)
        for i, p in enumerate(periods):
            at = config.replace("timing", Ts=p * schedule.base_tick)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                try:
                    rest[i] = ctl.rest_design(at, model, trajectory, times)
                except UserInputError as exc:
                    raise UserInputError(f"{_entry(schedule, p)}: {exc}") from None
            used_at_rest = bool(np.any(at_rest & (period_index == i)))
            if caught and rest[i] is None and config.feedback.at_rest != "same" and used_at_rest:
                warnings.warn(f"feedback.at_rest = \"{config.feedback.at_rest}\" not certified at "
                              f"{_entry(schedule, p)}: the moving design runs at rest in its segments",
                              RuntimeWarning, stacklevel=2)
    available = np.array([r is not None for r in rest])
    mode = (at_rest & available[period_index]).astype(int)
    uncovered = []   # (period, pattern) where a partly held pattern lasts and that period has no design for it
    for g, pattern in enumerate(patterns):   # where that period's partly held design for it certified
        designed = np.array([r is not None and any(d.held == pattern for d in r.partly_held) for r in rest])
        mode[(pattern_rows == g) & designed[period_index]] = 2 + g
        for i in np.unique(period_index[(pattern_rows == g) & ~designed[period_index]]):
            uncovered.append((int(i), g))
            warnings.warn(f"feedback.at_rest = \"certified\": at {_entry(schedule, periods[i])} no partly held design "
                          f"certifies with joints {ctl._joint_list(np.array(pattern))} held; the moving design runs "
                          "there", RuntimeWarning, stacklevel=2)
    return ScheduledTiming(schedule, clock, periods, ticks, period_index, at_rest, mode, rest,
                           (2 + len(patterns)) * period_index + mode, patterns, uncovered)


# --- the systems ------------------------------------------------------------------------------------
def make_scheduled_feedforward(config: ScenarioConfig, model, trajectory, schedule: Schedule):
    """``ScheduledMultirateFeedforward`` (§9) with the configured model compensation (§4.2) on the
    base-tick grid; N·m = n and cond(B_l) ≤ feedforward.max_condition per distinct (T_s, N)."""
    from multirate_arm.systems.feedforward.model_compensation import ModelCompensation
    from multirate_arm.systems.scheduling.scheduled_feedforward import ScheduledMultirateFeedforward

    if config.feedforward.method != 2:
        raise UserInputError(f"timing.schedule with feedforward.method = {config.feedforward.method}: the "
                             "scheduled feedforward is Method 2 (physical coordinates) only")
    level = config.feedforward.compensation

    def compensation(generator, T_b, ticks):
        return ModelCompensation(model.params, model.linear, model.M0, trajectory, generator.states,
                                 T_b, 1, ticks, level)

    ff = ScheduledMultirateFeedforward(model.linear.A, model.linear.B, schedule, trajectory, config.sim.t_final,
                                       reference=config.feedforward.reference,
                                       max_cond=config.feedforward.max_condition,
                                       compensation=None if level == "none" else compensation)
    ff.T_s = float(min(schedule.sub_periods))
    ff.N = int(max(s.N for s in schedule.segments))
    return ff


def make_scheduled_baseline(config: ScenarioConfig, model, trajectory, schedule: Schedule):
    """The single-rate baseline of feedforward.kind on the schedule (§9, §8.1): each row's T_s with
    N = 1, one design per distinct T_s, on the schedule's sample instants."""
    from multirate_arm.systems.scheduling.scheduled_baselines import (ScheduledSampledInverseFeedforward,
                                                                      ScheduledZpetcFeedforward)

    ff = config.feedforward
    cls, key = ((ScheduledSampledInverseFeedforward, "advance") if ff.kind == "sampled_inverse"
                else (ScheduledZpetcFeedforward, "radius"))
    return cls(model.linear.A, model.linear.B, schedule, trajectory, config.sim.t_final,
               reference=ff.reference, **{key: ctl.baseline_option(config)})


def known_table(config: ScenarioConfig, model, ff, timing: ScheduledTiming):
    """w(k) over each sample interval k → k+1 for the observer's prediction model of that interval
    (the moving design model, or the rest design's or a partly held design's where it runs),
    composed from the base-tick
    responses (``ModelCompensation.scheduled_interval_response``); None without compensation."""
    from scipy.linalg import expm

    comp = ff.compensation
    if comp is None:
        return None
    p = model.params
    eps = p.coulomb_velocity
    s0 = ctl.design_slope(config)
    rest = next((r for r in timing.rest if r is not None), None)
    models = [ctl.design_model(config, model)] + ([rest.model] if rest is not None else [])
    slopes = [s0] + ([rest.slope] if rest is not None else [])
    for pattern in timing.patterns if rest is not None else ():   # the partly held designs' models (the same at
        level = np.where(pattern, rest.slope, s0)                   # every T_s; none without a rest design)
        models.append(ctl.friction_slope_model(config, model, level))
        slopes.append(level)
    K_ticks = comp.interval_response.shape[0]
    per_tick = np.zeros(K_ticks, dtype=int)
    starts, ends = timing.ticks[:-1], timing.ticks[1:]
    for a, b, mode in zip(starts, ends, timing.mode[:-1]):
        per_tick[min(a, K_ticks):min(b, K_ticks)] = mode
    w_tick = comp.scheduled_interval_response(models, per_tick, [s * p.vector("DmC") / eps for s in slopes],
                                              [s * p.vector("DrC") / eps for s in slopes])
    T_b = timing.schedule.base_tick
    out = np.zeros((len(starts), w_tick.shape[1]))
    for mode, lin in enumerate(models):
        rows = np.flatnonzero(timing.mode[:-1] == mode)
        if rows.size:
            out[rows] = composed_response(w_tick, expm(np.asarray(lin.A, float) * T_b), starts[rows], ends[rows])
    return out


def _designs(config: ScenarioConfig, model, timing: ScheduledTiming):
    """[(observer design, servo design or None)] per design index ``timing.modes``·period + mode (a
    design not made at a period, the moving one)."""
    from multirate_arm.systems.feedback.lqr_design import design_lqr_servo

    Q, R = ctl.lqr_weights(config, model.params)
    out = []
    for i, p in enumerate(timing.periods):
        Ts = p * timing.schedule.base_tick
        at = config.replace("timing", Ts=Ts)
        try:
            observer = ctl.observer_design(at, model)
            servo = design_lqr_servo(ctl.design_model(at, model), Ts, Q, R) if config.feedback.kind == "lqr" else None
        except UserInputError as exc:
            raise UserInputError(f"{_entry(timing.schedule, p)}: {exc}") from None
        rest = timing.rest[i]
        out.append((observer, servo))
        out.append((rest.observer, rest.servo) if rest is not None else (observer, servo))
        partly = {d.held: d for d in rest.partly_held} if rest is not None else {}
        out += [(partly[h].observer, partly[h].servo) if h in partly else (observer, servo) for h in timing.patterns]
    return out


def make_scheduled_observer(config: ScenarioConfig, model, x0, timing: ScheduledTiming, known=None):
    """``ScheduledDisturbanceObserver``: one design per (T_s, mode); the prediction over interval
    k−1 → k with sample k−1's design, the correction at t_k with sample k's."""
    from multirate_arm.systems.scheduling.scheduled_observer import ScheduledDisturbanceObserver

    designs = _designs(config, model, timing)
    obs = [(d.A_a, d.B_a, d.L) for d, _ in designs]
    first = designs[0][0]
    predict = np.concatenate([[timing.design[0]], timing.design[:-1]])
    xa0 = np.concatenate([x0, np.zeros(first.num_augmented_states - first.num_states)])
    observer = ScheduledDisturbanceObserver(timing.clock, obs, predict, timing.design, first.C_a,
                                            first.num_states, xa0, known)
    observer.design = first
    observer.scheduled_designs = designs
    return observer


def make_scheduled_lqr(config: ScenarioConfig, model, timing: ScheduledTiming, observer):
    from multirate_arm.systems.scheduling.scheduled_feedback import ScheduledLqrServo

    designs = observer.scheduled_designs
    gains = [(s.K_x, s.K_v) for _, s in designs]
    fb = config.feedback
    return ScheduledLqrServo(timing.clock, gains, timing.design, timing.mode, designs[0][1].C_i,
                             model.linear.num_states,
                             config.observer.disturbance if fb.disturbance_compensation else None)


def make_scheduled_passivity(config: ScenarioConfig, model, trajectory, timing: ScheduledTiming, feedback_only: bool):
    from multirate_arm.systems.scheduling.scheduled_feedback import ScheduledPassivityController

    table = trajectory.evaluate(timing.times, 2)
    fb = config.feedback
    use_rest = bool(timing.mode.any()) and model.params.num_joints == 2
    gains, masks = ctl.passivity_rest_gains(config, model, timing.patterns) if use_rest else (None, None)
    return ScheduledPassivityController(model.params, timing.clock, table, fb.Lambda, fb.KD, fb.KI,
                                        feedback_only=feedback_only, rest_gains=gains, rest_link_rates=masks,
                                        rest_schedule=timing.mode if use_rest else None,
                                        disturbance_compensation=(config.observer.disturbance
                                                                  if fb.disturbance_compensation else None),
                                        rates=fb.passivity_rates)


def scheduled_certificates(config: ScenarioConfig, model, observer, kind: str, timing: ScheduledTiming,
                           feedback=None, postures=None, at: dict | None = None) -> dict:
    """The §7.3 certificates of each distinct T_s's loop, frozen at that T_s, the largest over the
    periods (a switched loop has no single spectral radius): free for every period, stuck for the
    periods that run where the reference is at rest (their rest design, or the moving one), partly
    held for the partly held designs that run (on their arms, §7.3). ``kind``: "lqr" (the designs'
    servos) or "passivity" (``feedback``, the built ScheduledPassivityController, its law with each
    design's gain set linearized at rest at sim.q0 and Σσ advancing by that T_s:
    ``controllers.passivity_compensator``). Each figure is the worst over the rest ``postures``
    (``controllers.worst_over_postures``, which fills ``at``; None: at model.q_star)."""
    if kind not in ("lqr", "passivity"):
        return {}
    return ctl.worst_over_postures(config, model, postures, lambda c, m: _scheduled_certificates_at_posture(
        c, m, observer, kind, timing, feedback), at)


def _scheduled_certificates_at_posture(config: ScenarioConfig, model, observer, kind: str, timing: ScheduledTiming,
                                       feedback) -> dict:
    """``scheduled_certificates`` at the one posture of ``config`` and ``model``."""
    from multirate_arm.systems.models import loop_certificates as lc
    from multirate_arm.systems.feedback.lqr_design import disturbance_compensation_matrix

    G_d = (disturbance_compensation_matrix(config.observer.disturbance, model.params.num_joints)
           if config.feedback.disturbance_compensation else None)
    n = model.linear.num_states
    designs = observer.scheduled_designs
    stuck_model = ctl.rest_linear_model(config, model, lc.stuck_parameters(model.params))
    periods = list(dict.fromkeys(d[0].period for d in designs))
    M = timing.modes

    def compensator(i: int, mode: int, Ts: float):
        """The loop's compensator of design ``mode`` (0 moving, 1 rest, 2 + g partly held) at period i."""
        o, s = designs[M * i + mode]
        if kind == "lqr":
            return lc.lqr_compensator(o.A_a, o.B_a, o.C_a, o.L, s.K_x, s.K_v, s.C_i, Ts, G_d)
        return ctl.passivity_compensator(feedback, o, config.sim.q0, feedback._gains[mode], period=Ts)

    free = stuck = ctrl_moving = 0.0
    ctrl_rest = crossed = None
    partly, ctrl_partly = [], []
    for i, Ts in enumerate(periods):
        o, o_r = designs[M * i][0], designs[M * i + 1][0]
        at_rest_here = bool(np.any(timing.at_rest & (timing.period_index == i)))
        comp = compensator(i, 0, Ts)
        for g, pattern in enumerate(timing.patterns):   # the partly held designs this period runs, on their arms
            if (i, g) in timing.uncovered:              # the moving design runs there: judged there
                partly.append(ctl.held_arms_radius(config, model, comp, ctl.held_pattern_arms(pattern), Ts))
            if not np.any((timing.mode == 2 + g) & (timing.period_index == i)):
                continue
            comp_p = compensator(i, 2 + g, Ts)
            partly.append(ctl.held_arms_radius(config, model, comp_p, ctl.held_pattern_arms(pattern), Ts))
            ctrl_partly.append(lc.spectral_radius(lc.controller_matrix(comp_p, n)))
        free = max(free, lc.spectral_radius(lc.closed_loop_matrix(*lc.plant_pair(model.linear, Ts), comp)))
        ctrl_moving = max(ctrl_moving, lc.spectral_radius(lc.controller_matrix(comp, n)))
        if not at_rest_here:
            continue
        if o_r is not o:
            comp_r = compensator(i, 1, Ts)
            stuck = max(stuck, ctl.held_arms_radius(config, model, comp_r, period=Ts))
            ctrl_rest = max(ctrl_rest or 0.0, lc.spectral_radius(lc.controller_matrix(comp_r, n)))
            crossed = max(crossed or 0.0,   # each design on the other's arm, as the fixed-period loop reports
                          lc.spectral_radius(lc.closed_loop_matrix(*lc.plant_pair(stuck_model, Ts), comp)),
                          lc.spectral_radius(lc.closed_loop_matrix(*lc.plant_pair(model.linear, Ts), comp_r)))
        elif ctl.held_arms_judge_the_moving_design(config, model):   # no rest design by design: every held arm
            stuck = max(stuck, ctl.held_arms_radius(config, model, comp, period=Ts))
        else:
            pl = lc.plant_pair(stuck_model, Ts)
            stuck = max(stuck, lc.spectral_radius(lc.closed_loop_matrix(*pl, comp)))
    out = {"closed_loop_spectral_radius_free": free, "closed_loop_spectral_radius_stuck": stuck,
           "controller_spectral_radius": max(ctrl_moving, ctrl_rest or 0.0)}
    if ctrl_rest is not None:     # a rest design ran somewhere: each compensator, as the fixed-period loop gives
        out.update(controller_spectral_radius_moving=ctrl_moving, controller_spectral_radius_rest=ctrl_rest,
                   closed_loop_spectral_radius_crossed=crossed)
    if partly:                    # partly held patterns ran somewhere (§7.3)
        out["closed_loop_spectral_radius_partly_held"] = max(partly)
    if ctrl_partly:               # … with their own designs
        out.update(controller_spectral_radius_partly_held=max(ctrl_partly),
                   controller_spectral_radius=max(out["controller_spectral_radius"], max(ctrl_partly)))
    return out
