"""One run from configuration to files: build, simulate, compute metrics, plot, write."""

from __future__ import annotations

import contextlib
import re
import warnings
from pathlib import Path

import numpy as np

from . import metrics as mx
from .output import ResultWriter, check_run_folder, prepare_output_dir
from ..wiring.scenario_builders import build_scenario
from .. import config as cfg
from ..wiring.simulation import SimulationDiverged, run
from ..schema import ScenarioConfig


def link_resolution(config: ScenarioConfig) -> float:
    return 2 * np.pi / config.sensors.link_ppr


def run_schedule(config: ScenarioConfig, facts: dict | None = None):
    """The run's sampling schedule: the built scenario's (``facts["schedule"]``, §9) or the fixed
    (timing.Ts, N) (N = 1 for the single-rate baselines, on a schedule too: T_s per segment)."""
    from multirate_arm.systems.scheduling.sampling_schedule import Schedule, single_rate

    if facts and facts.get("schedule"):
        schedule = Schedule.from_entries(facts["schedule"], facts["base_tick_s"])
        return schedule if config.feedforward.kind in ("multirate", "none") else single_rate(schedule)
    N = config.timing.N if config.feedforward.kind == "multirate" else 1
    return Schedule.fixed(config.timing.Ts, N)


def controller_update_metrics(config: ScenarioConfig, facts: dict | None = None) -> dict:
    """``controller_updates`` (feedforward frames and sub-samples, observer and servo updates over
    the run) and ``controller_updates_per_s`` (§9: what a slower sampling period saves)."""
    if config.scenario.kind != "tracking":
        return {}
    from multirate_arm.systems.scheduling.sampling_schedule import controller_updates

    feedforward, feedback = config.feedforward.kind != "none", config.feedback.kind != "none"
    counts = controller_updates(run_schedule(config, facts), config.sim.t_final,
                                feedforward=feedforward, observer=feedback, servo=feedback)
    return {"controller_updates": counts.total, "controller_updates_per_s": counts.per_second}


def simulate_config(config: ScenarioConfig, scenario=None):
    """Build (unless given) and run; returns (scenario, result, metrics).

    A diverged run raises ``SimulationDiverged`` whose ``result`` and ``metrics`` hold what
    was logged up to the stop.
    """
    from ..blas import one_blas_thread

    try:
        with one_blas_thread():    # the designs' BLAS threads would spin on the run's core (blas.py)
            scenario = scenario or build_scenario(config)
            result = run(scenario)
    except SimulationDiverged as err:
        err.metrics = {"scenario": config.scenario.name, "kind": config.scenario.kind,
                       "incomplete": True, "error": str(err),
                       **scenario.facts, **mx.run_metrics(err.result),
                       "metrics_sample_period_s": _warn_metrics_from_thinned_rows(scenario.config)}
        if "residual1" in err.result.columns:    # the flag up to the stop: what a fault study compares
            err.metrics.update(fault_detection(config, err.result.columns))
        if scenario.reference is not None:
            err.metrics.update(_reference_instants(config, scenario.reference, err.result.t_final))
            add_reference_columns(err.result.columns, scenario.reference)
            # a saturated feedforward is a likely cause of the divergence: said up to the stop too
            _warn_feedforward_beyond_the_limit(config, err.result.columns)
        raise
    metrics = {"scenario": config.scenario.name, "kind": config.scenario.kind,
               **scenario.facts, **mx.run_metrics(result), **controller_update_metrics(config, scenario.facts),
               "metrics_sample_period_s": _warn_metrics_from_thinned_rows(scenario.config)}
    if scenario.reference is None:
        metrics["joints"] = mx.open_loop_metrics(result.columns)
    else:
        add_reference_columns(result.columns, scenario.reference)
        tr = scenario.reference
        metrics.update(_reference_instants(config, tr, result.t_final))
        t_on = metrics["disturbance_t_on_s"]
        frame_times = None
        if scenario.facts.get("schedule"):
            # the schedule's own frame instants for the baselines too (the same instants as a multirate run)
            from multirate_arm.systems.scheduling.sampling_schedule import Schedule

            sch = Schedule.from_entries(scenario.facts["schedule"], scenario.facts["base_tick_s"])
            frame_times = sch.frame_instants(result.t_final + 1e-9) * sch.base_tick
        metrics["joints"] = mx.tracking_metrics(result.columns, scenario.facts["frame_period_s"],
                                                link_resolution(config), t_on, (tr.t_start, tr.t_end),
                                                frame_times)
        if tr.t_end > tr.t_start:     # a move: how the loop holds the arm after it
            ratio = np.asarray(config.plant.k, float) / np.asarray(config.model_value("k"), float)
            for joint, values in mx.rest_metrics(result.columns, tr.t_end, ratio, link_resolution(config)).items():
                metrics["joints"][joint].update(values)
        if "residual1" in result.columns:
            metrics.update(fault_detection(config, result.columns))
        _warn_feedforward_beyond_the_limit(config, result.columns)
    return scenario, result, metrics


def _reference_instants(config: ScenarioConfig, trajectory, t_final: float) -> dict:
    """Where a tracking run's per-joint figures count from: ``disturbance_t_on_s`` (the step the
    recovery time counts from; None without one within the run) and ``reference_move_s`` ([start,
    end] of the reference's move, of its zero move where it never moves: the at-rest figures
    count from the end)."""
    d = config.disturbance
    return {"disturbance_t_on_s": float(d.t_on) if any(d.torque) and d.t_on < t_final else None,
            "reference_move_s": [trajectory.t_start, trajectory.t_end]}


def _warn_metrics_from_thinned_rows(run_config: ScenarioConfig) -> float:
    """The period of the log rows the figures are taken at (``metrics_sample_period_s``); a one-line
    warning where it is coarser than the run's clock (sim.log_period = L·T_s, L > 1): a maximum
    between two rows is then not seen (the flagship at 10 ms rows: max |q̂ − q| 34 % lower).
    ``run_config``: the built scenario's configuration, whose timing.Ts is the run's clock (on a
    sampling schedule the base tick T_b, ``scheduled.clock_config``)."""
    from ..wiring.simulation import internal_log_period, log_decimation

    decimation = log_decimation(run_config)
    period = internal_log_period(run_config) * decimation
    if decimation > 1:
        clock = "the base tick T_b" if run_config.timing.schedule else "T_s"
        warnings.warn(f"sim.log_period = {run_config.sim.log_period:g} s is {decimation} samples of {clock} = "
                      f"{run_config.timing.Ts * 1e3:g} ms: the metrics and the summary are taken at the logged "
                      f"rows only, so a maximum between two rows is not seen (sim.log_period = 0 takes every sample)",
                      RuntimeWarning, stacklevel=2)
    return period


def _warn_feedforward_beyond_the_limit(config: ScenarioConfig, columns: dict) -> None:
    """A one-line warning where the feedforward alone asks for more than the plant's torque limit
    (plant.torque_limit, or a URDF's effort limits): the saturation then cuts the command and the
    run tracks badly with no other word (a 1-joint arm ended 0.46 rad off, u_ff 318 N m against 60)."""
    limit = np.asarray(cfg.arm_parameters(config, "plant").torque_limit, float)
    over = []
    for j, lim in enumerate(limit, start=1):
        u = columns.get(f"uff{j}")
        if u is not None and np.isfinite(lim) and u.size and np.max(np.abs(u)) > lim:
            over.append(f"{np.max(np.abs(u)):.3g} N m on joint {j} (limit {lim:g})")
    if over:
        warnings.warn(f"the feedforward asks for up to {', '.join(over)}: the command saturates there and the "
                      "tracking suffers; a slower or smaller move (trajectory.duration, amplitude) or a higher "
                      "plant.torque_limit fits", UserWarning, stacklevel=2)


def fault_detection(config: ScenarioConfig, columns: dict) -> dict:
    """Figures of the in-loop fault flag (``fault_monitor``): when it rose, the largest residual
    in counts of the measured encoders, and the detection time after the earliest configured
    fault (DESIGN §6, issue 8)."""
    from ..wiring.arm_diagram import measured_resolution

    measured = measured_resolution(config, cfg.arm_parameters(config, "plant"))
    names = [n for n in columns if n.startswith("residual")]
    r = np.column_stack([columns[n] for n in names])
    flag = columns["fault_flag"] > 0.5
    t = columns["t"]
    first = np.flatnonzero(flag)
    out = {"fault_flag_time_s": fault_flag_time(columns),
           "max_abs_residual_counts": float(np.max(np.abs(r) / measured))}
    f = config.faults
    starts = [t for t in (f.stuck_t, f.glitch_t, f.noise_t, f.torque_limit_t) if t >= 0]
    if not starts and first.size:
        # no fault configured, yet the loop left what the observer's model predicts (a saturated
        # command, a model far off): said on the terminal, not only in the figures
        warnings.warn(f"the fault flag rose at t = {t[first[0]]:.4g} s with no fault configured: the observer's "
                      f"residual reached {out['max_abs_residual_counts']:.3g} counts (faults.residual_threshold_counts "
                      f"= {f.residual_threshold_counts:g}), the arm left what the controllers' model predicts",
                      RuntimeWarning, stacklevel=2)
    if starts:
        t0 = min(starts)
        after = np.flatnonzero(flag & (t >= t0))
        out["fault_start_s"] = t0
        if t0 > t[-1]:     # the log ends before the fault (a run stopped early): nothing to detect
            return out
        out["fault_detection_time_s"] = mx.seconds(t[after[0]] - t0) if after.size else None
        if first.size and t[first[0]] < t0:
            # the latched flag was up before the fault: a false alarm, not a detection in no time
            out["fault_detection_time_s"] = None
            out["fault_false_alarm_s"] = mx.seconds(t[first[0]])
            healthy = float(np.max(np.abs(r[t < t0]) / measured))
            warnings.warn(f"the fault flag rose at t = {t[first[0]]:.4g} s, before the first configured fault "
                          f"(t = {t0:g} s): a false alarm, so no detection time is given (the residual reached "
                          f"{healthy:.3g} counts before the fault; faults.residual_threshold_counts = "
                          f"{f.residual_threshold_counts:g})", RuntimeWarning, stacklevel=2)
    return out


def fault_flag_time(columns: dict) -> float | None:
    """When the logged fault flag first rose [s] (None: it did not, or no flag is logged)."""
    first = np.flatnonzero(np.asarray(columns.get("fault_flag", [])) > 0.5)
    return mx.seconds(columns["t"][first[0]]) if first.size else None


def fault_starts(config: ScenarioConfig, t_last: float) -> tuple:
    """The configured faults that start within the log (faults.*_t in [0, t_last]), as
    (t [s], what) pairs in time order, for the figures' marks."""
    f = config.faults
    limit = ", ".join(f"{v:g}" for v in f.torque_limit)
    events = ((f.stuck_t, f"{f.stuck_channel} encoder stuck"),
              (f.glitch_t, f"{f.glitch_channel} encoder glitch of {f.glitch_counts:g} counts"),
              (f.noise_t, f"encoder noise of {f.noise_counts:g} counts"),
              (f.torque_limit_t, f"torque limit drops to [{limit}] N m"))
    return tuple(sorted((float(t), what) for t, what in events if 0 <= t <= t_last))


def add_reference_columns(columns: dict, trajectory) -> None:
    """q_i_ref = y_d(t) at the log instants, from the trajectory itself (exact)."""
    yd = trajectory.evaluate(columns["t"], 0)[0]
    ordered = {}
    for name, values in columns.items():
        ordered[name] = values
        if name == f"enc_link{trajectory.num_joints}":
            for i in range(trajectory.num_joints):
                ordered[f"q{i + 1}_ref"] = yd[:, i]
    columns.clear()
    columns.update(ordered)


def write_diverged_figures(writer, config, columns, name: str, message: str, metrics: dict | None = None) -> None:
    """A diverged run's PNG/SVG figures up to the stop, marked with ``message``; a plotting
    failure on its wild log only warns (it must not cost the log already written)."""
    try:
        write_figures(writer, config, columns, name, ("png", "svg"), figure_marks(config, columns, message, metrics))
    except Exception as plot_error:  # noqa: BLE001
        warnings.warn(f"the diverged run's figures were not written: {plot_error}", RuntimeWarning)


def figure_marks(config: ScenarioConfig, columns: dict, diverged: str | None = None, metrics: dict | None = None):
    """The events marked on a run's time plots (``plotting.Marks``), from the configuration.

    The disturbance step when its torque is non-zero and t_on lies within the log, the
    trajectory's end time when the reference moves (and each joint's own, for its panels), the
    frame period T_l = N T_s, the starts of the configured faults within the log and the time the
    fault flag rose (metrics' fault_flag_time_s), and a diverged run's one-line reason as
    ``"diverged at t = … s: <reason>"``.
    """
    from .plotting import Marks

    t = columns["t"]
    t_last = float(t[-1]) if len(t) else 0.0
    d = config.disturbance
    t_on = float(d.t_on) if any(d.torque) and 0 <= d.t_on <= t_last else None
    move_end = joint_ends = None
    if "q1_ref" in columns:
        refs = [columns[n] for n in columns if n.endswith("_ref")]
        if any(np.ptp(r) > 0 for r in refs):
            from ..wiring.controllers import make_trajectory

            trajectory = make_trajectory(config)
            move_end, *joint_ends = (e if e is not None and e <= t_last else None
                                     for e in (trajectory.t_end, *trajectory.joint_ends))
            joint_ends = tuple(joint_ends)
    Ts, N = config.timing.Ts, config.timing.N
    text = at = None
    if diverged is not None:  # "simulation diverged|failed at t = T s: reason" (simulation.run)
        found = re.search(r"at t = (\S+) s: (.*)", diverged)
        at = float(found.group(1)) if found else t_last
        reason = found.group(2) if found else diverged
        if found and " failed " in diverged[:found.start() + 1]:
            reason = f"the simulation failed: {reason}"
        text = f"diverged at t = {at:.6g} s: {reason}"
    frame_period, frame_times = Ts * N, None
    if config.timing.schedule:   # the frame period changes along the path: the run's own frames (§9)
        frame_period = None
        if metrics and metrics.get("schedule"):
            from multirate_arm.systems.scheduling.sampling_schedule import Schedule

            schedule = Schedule.from_entries(metrics["schedule"], metrics["base_tick_s"])
            frame_times = tuple(schedule.frame_instants(t_last + 1e-9) * schedule.base_tick)
    return Marks(disturbance_on=t_on, move_end=move_end, frame_period=frame_period, diverged=text, diverged_at=at,
                 frame_times=frame_times, joint_move_ends=joint_ends, faults=fault_starts(config, t_last),
                 fault_flag=fault_flag_time(columns))


#: the changed keys a run's caption names first (which arm: the rest may not fit)
CAPTION_FIRST = ("plant.urdf", "plant.joints", "model.urdf")


def run_caption(config: ScenarioConfig, leave_out=()) -> str:
    """What the run is: its scenario description, or, for a shipped scenario run with its own
    description but other values, the keys that differ from the shipped one first and the shipped
    description after them, named as the shipped one's (so a variant is not taken for it, nor
    the description's "+ LQR" for a run with ``feedback.kind = "passivity"``); ``leave_out``:
    "table.key" names not to list (a sweep's varied keys)."""
    from ..config import _per_joint, _toml_value, defaults, load_config, scenario_names

    description = config.scenario.description
    name = config.scenario.name
    if name not in scenario_names():
        return description
    shipped = load_config(name)
    if shipped.scenario.description != description:
        return description
    ours, theirs = config.to_dict(), shipped.to_dict()

    def shown_value(key, value):
        # a URDF by its file name: the folder it sits in says nothing about the run
        return _toml_value(Path(value).name if key == "urdf" and value else value)

    base = defaults()

    def same(table, key, a, b):
        # a per-joint default of the two-link arm, left unset outside [plant], runs on another arm
        # as its first value on every joint (README "Your own arm"): sim.q0 = 0 or
        # feedback.Lambda = 8 on a 7-joint arm is no change of the user's
        if (table != "plant" and _per_joint(f"{table}.", key) and isinstance(a, list) and isinstance(b, list)
                and a and b and len(a) != len(b) and a == [float(v) for v in base[table][key]]):
            return b == [a[0]] * len(b)
        return a == b

    changed = [f"{table}.{key}={shown_value(key, value)}" for table, keys in ours.items()
               if table != "scenario" for key, value in keys.items()
               if not same(table, key, theirs[table].get(key), value) and f"{table}.{key}" not in leave_out]
    # which arm it is first (the URDF and its joints), then what the run does with it, and the
    # arm's per-joint values last
    changed.sort(key=lambda item: (item.split("=")[0] not in CAPTION_FIRST, item.startswith("plant.")))
    if not changed:
        return description
    shown = ", ".join(changed[:4]) + (f" and {len(changed) - 4} more" if len(changed) > 4 else "")
    return f"{shown}, changed from the shipped scenario ({description})"


def run_figures(config: ScenarioConfig, columns: dict, name: str, marks=None) -> dict:
    """The run's figures as matplotlib Figures, by file stem (``response`` for an open loop;
    ``angles``, ``control``, ``error`` for a tracking run), titled by the run's name and caption."""
    from . import plotting  # matplotlib only where figures are drawn (not in sweep workers)

    marks = marks if marks is not None else figure_marks(config, columns)
    title = f"{name}: {run_caption(config)}"
    if "q1_ref" not in columns:
        return {"response": plotting.plot_open_loop(columns, title, marks)}
    res = link_resolution(config)
    return {"angles": plotting.plot_angles(columns, title, res, marks),
            "control": plotting.plot_control(columns, title, marks),
            "error": plotting.plot_error(columns, title, res, marks)}


def write_figures(writer, config: ScenarioConfig, columns: dict, name: str, formats=("png",), marks=None,
                  metrics: dict | None = None) -> None:
    """The run's figures into ``writer``; ``metrics`` (the run's) give a scheduled run its frames."""
    from . import plotting

    if marks is None:
        marks = figure_marks(config, columns, metrics=metrics)
    for stem, fig in run_figures(config, columns, name, marks).items():
        plotting.save(fig, writer.path(stem), formats)


@contextlib.contextmanager
def deferred_warnings():
    """Hold the warnings given inside the block and give them on a clean exit only: a design
    warning raised before a configuration error would otherwise stand beside the error's one
    line (the error says what to change; the warning is about a design that is not built)."""
    with warnings.catch_warnings(record=True) as caught:
        yield
    for w in caught:   # not reached when the block raised
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)


def simulate_and_write(config: ScenarioConfig, out: Path, name: str, check_folder: bool = True):
    """Validate and build, then create ``out``, run, and write all files (or none).
    ``check_folder``: refuse a folder holding other results first, before the build (whose design
    warnings would stand beside the refusal; ``check_run_folder``; off for ``reproduce``, which
    owns its experiment folders)."""
    if check_folder:
        check_run_folder(out, config)
    with deferred_warnings():
        scenario = build_scenario(config)
    out = prepare_output_dir(out)
    try:
        scenario, result, metrics = simulate_config(config, scenario)
    except SimulationDiverged as err:
        # Keep the log up to the stop, marked incomplete, and the figures up to there, marked
        # as diverged (a plotting failure on a wild log must not cost the log); then report it.
        writer = ResultWriter(out)
        try:
            writer.write_log(err.result.columns)
            writer.write_metrics(err.metrics)
            writer.write_config(config)
            write_diverged_figures(writer, config, err.result.columns, name, str(err), err.metrics)
            writer.commit()
        except BaseException:
            writer.discard()
            raise
        raise
    writer = ResultWriter(out)
    try:
        writer.write_log(result.columns)
        writer.write_metrics(metrics)
        writer.write_config(config)
        write_figures(writer, config, result.columns, name, formats=("png", "svg"), metrics=metrics)
        return writer.commit(), metrics
    except BaseException:
        writer.discard()
        raise
