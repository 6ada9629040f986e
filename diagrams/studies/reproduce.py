"""``multirate-arm reproduce``: the paper's experiments (DESIGN §8) into figures and a report.

``report.md`` holds the summary table, the paper's claims (Figs. 6–10, abstract) beside what
this run measured, the log-scale error overlay of the compared controllers, Table 1 / Table 2
beside the values used, the flagship diagram, one section per experiment, the multirate vs
single-rate comparison and the robustness table. Every measured number in it is computed from
this run's metrics and logs.
"""

from __future__ import annotations

import platform
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from multirate_arm.systems.errors import UserInputError

from .. import config as cfg
from ..blas import blas_kernel
from ..config import load_config
from ..outputs.graphviz import export_diagram
from ..outputs.output import check_study_folder, json_text, prepare_output_dir, read_csv_columns
from ..outputs.metrics import REST_TORQUE_STD_NM
from ..outputs.runner import figure_marks, link_resolution, simulate_and_write
from ..wiring.scenario_builders import build_scenario
from ..schema import ScenarioConfig, SensorsSection


@dataclass
class Experiment:
    name: str
    scenario: str
    caption: str
    sets: list[str] = field(default_factory=list)


EXPERIMENTS = [
    Experiment("ptc_linear", "ptc_linear",
               "Perfect tracking (§4): multirate feedforward alone on the nominal linear plant, exact reference"),
    Experiment("ptc_linear_seed", "ptc_linear",
               "Multirate feedforward alone on the nominal linear plant with the seed's reference "
               "(Eq. 43–46, V1 dropped): not perfect tracking", ['feedforward.reference="seed"']),
    Experiment("ff_only", "ff_only", "Multirate feedforward alone on the full plant: friction and a disturbance step"),
    Experiment("mr_ff_observer", "mr_ff_observer", "The paper's Fig. 6 set-up: multirate feedforward + LQR on the motor-encoder observer"),
    Experiment("mr_ff_observer_single_design", "mr_ff_observer",
               "Variant of Fig. 6 with one observer + LQR design for the whole run (feedback.at_rest = "
               "\"same\", the paper's loop): it hunts at rest in stick-slip", ['feedback.at_rest="same"', 'observer.gain="poles"']),
    Experiment("mr_ff_observer_friction_at_rest", "mr_ff_observer",
               "Variant of Fig. 6 with one design and observer.friction_at_rest = true: the observer predicts "
               "with the Coulomb friction's slope while the reference is at rest",
               ['feedback.at_rest="same"', 'observer.gain="poles"', "observer.friction_at_rest=true"]),
    Experiment("mr_ff_observer_gravity", "mr_ff_observer",
               "The flagship in a vertical plane: gravity, starting at the gravity equilibrium (springs wound)",
               ["plant.gravity=true"]),
    Experiment("mr_ff_observer_Ts1ms", "mr_ff_observer", "The flagship at T_s = 1 ms (N = 4)", ["timing.Ts=0.001"]),
    Experiment("mr_ff_observer_Ts4ms", "mr_ff_observer", "The flagship at T_s = 4 ms (N = 4)", ["timing.Ts=0.004"]),
    Experiment("mr_ff_observer_joint1_alone", "mr_ff_observer",
               "The flagship with joint 1 moving alone: joint 2 rests under its partly held design (§7.3)",
               ["trajectory.amplitude=[1.0, 0.0]"]),
    Experiment("mr_ff_observer_table2", "mr_ff_observer",
               "The flagship with Table 2's LQR weights (mapped, §7.1) and the same rest design",
               ['feedback.weights="table2"']),
    Experiment("fb_observer", "fb_observer", "The paper's Fig. 7 set-up: LQR on the motor-encoder observer, no feedforward"),
    Experiment("mr_ff_link_encoder", "mr_ff_link_encoder", "The paper's Fig. 8 set-up: multirate feedforward + LQR, observer on the link encoders"),
    Experiment("passivity_observer", "passivity_observer", "Multirate feedforward + passivity-based feedback on the observer"),
    Experiment("disturbance_rejection_lqr", "disturbance_rejection", "At rest, disturbance step: LQR servo"),
    Experiment("disturbance_rejection_lqr_friction", "disturbance_rejection",
               "At rest, disturbance step: LQR servo with the friction-law rest design (feedback.at_rest = "
               "\"friction\", §7.5; fast on the nominal model, not robust to its errors)",
               ['feedback.at_rest="friction"']),
    Experiment("disturbance_rejection_passivity", "disturbance_rejection", "At rest, disturbance step: passivity feedback",
               ['feedback.kind="passivity"']),
]

#: The controllers compared on one log-scale |e| figure in the report (as notebook 03 draws it).
OVERLAY_RUNS = ("mr_ff_observer", "fb_observer", "mr_ff_link_encoder", "passivity_observer")
#: the runs of the settling table (DESIGN §7.3): the flagship and its variants, disturbance rejection
SETTLING_RUNS = ("mr_ff_observer", "mr_ff_observer_gravity", "mr_ff_observer_Ts1ms", "mr_ff_observer_Ts4ms",
                 "mr_ff_observer_joint1_alone",
                 "mr_ff_observer_table2", "mr_ff_observer_single_design", "mr_ff_observer_friction_at_rest",
                 "passivity_observer", "disturbance_rejection_lqr", "disturbance_rejection_lqr_friction", "disturbance_rejection_passivity")
#: fewer samples than this in a window: no figure for it (a run that ends there)
MIN_WINDOW_SAMPLES = 50
#: the windows of the settling figures [s]: the move before the step, at rest after the move
MOVE_WINDOW, REST_FROM, CHATTER_FROM = (0.1, 0.5), 1.4, 1.5


def settling_figures(columns: dict, config: ScenarioConfig, metrics: dict) -> dict:
    """The closed loop's settling figures from a run's log (DESIGN §7.3): max |e| during the move
    before the disturbance step, the peak after it against |d|/k, max |e| at rest and std(u_fb)
    there, per joint; with the recovery time and the certificates from ``metrics``."""
    t = np.asarray(columns["t"])
    nj = config.num_joints
    e = np.column_stack([columns[f"q{j}_ref"] - columns[f"q{j}"] for j in range(1, nj + 1)])
    fb = np.column_stack([columns[f"ufb{j}"] for j in range(1, nj + 1)]) if "ufb1" in columns else None
    d = np.asarray(config.disturbance.torque, float)
    t_on = config.disturbance.t_on if np.any(d) else None
    move = (t >= MOVE_WINDOW[0]) & (t < min(MOVE_WINDOW[1], t_on if t_on is not None else np.inf))
    moving = bool(np.any(np.abs(columns["q1_ref"] - columns["q1_ref"][0]) > 0))
    rest, chatter = t >= REST_FROM, t >= CHATTER_FROM
    out = {"move_max_error_rad": np.abs(e[move]).max(axis=0).tolist() if moving and move.any() else None,
           "rest_max_error_rad": (np.abs(e[rest]).max(axis=0).tolist()
                                  if rest.sum() >= MIN_WINDOW_SAMPLES else None),
           "rest_feedback_std_Nm": (fb[chatter].std(axis=0).tolist()
                                    if fb is not None and chatter.sum() >= MIN_WINDOW_SAMPLES else None),
           "recovery_time_s": [metrics["joints"][f"joint{j}"].get("recovery_time_s") for j in range(1, nj + 1)]}
    if t_on is not None:
        peak = np.abs(e[t >= t_on]).max(axis=0)
        out["peak_over_d_over_k"] = (peak / (np.abs(d) / np.asarray(config.plant.k, float))).tolist()
    for key in ("closed_loop_spectral_radius_free", "closed_loop_spectral_radius_stuck", "controller_spectral_radius",
                "closed_loop_spectral_radius_partly_held"):
        out[key] = metrics.get(key)
    return out


def settling_table(logs: dict, configs: dict, metrics: dict) -> list[str]:
    """Markdown: the settling figures of SETTLING_RUNS beside the acceptance of the closed loop."""
    res = 2 * np.pi / SensorsSection().link_ppr
    lines = ["## Does the closed loop settle?", "",
             f"From each run's log: max |e| during the move before the disturbance step ({MOVE_WINDOW[0]:g}–"
             f"{MOVE_WINDOW[1]:g} s; target ≤ 5e-5 rad), the peak after the step against |d|/k (target ≤ 1.75), "
             f"max |e| at rest from {REST_FROM:g} s (target ≤ 10 link-encoder counts = {10 * res:.2g} rad), "
             f"std of the feedback torque from {CHATTER_FROM:g} s (target ≤ 2 N m), the recovery time "
             "(target ≤ 0.3 s on the flagship, 0.4 s for disturbance rejection) and the spectral radii of "
             "the loop linearized at rest (free arm, motors stuck) and of the compensator with its "
             "measurement held, with partly held designs also theirs on their arms (DESIGN §7.3).", "",
             r"| run | move max \|e\| [rad] | peak / (\|d\|/k) | rest max \|e\| [rad] | rest std u_fb [N m] | "
             "recovery [s] | ρ free / stuck / compensator |", "|---|---|---|---|---|---|---|"]
    for name in SETTLING_RUNS:
        if "t" not in logs.get(name, {}) or "q1_ref" not in logs[name] or name not in metrics:
            continue
        f = settling_figures(logs[name], configs[name], metrics[name])
        radii = " / ".join("–" if f[k] is None else f"{f[k]:.4f}" for k in (
            "closed_loop_spectral_radius_free", "closed_loop_spectral_radius_stuck", "controller_spectral_radius"))
        if f.get("closed_loop_spectral_radius_partly_held") is not None:   # its partly held designs (§7.3)
            radii += f"; partly held {f['closed_loop_spectral_radius_partly_held']:.4f}"
        lines.append(f"| {name} | {_per_joint_text(f['move_max_error_rad'])} | {_per_joint_text(f.get('peak_over_d_over_k'), '.2f')} | "
                     f"{_per_joint_text(f['rest_max_error_rad'])} | {_per_joint_text(f['rest_feedback_std_Nm'], '.2f')} | "
                     f"{_per_joint_text(f['recovery_time_s'], '.3f', 'none')} | {radii} |")
    return lines + [""]


def _per_joint_text(values, fmt: str = ".2e", missing: str = "–") -> str:
    """Per-joint values as "a / b" (``missing`` for a None value; "–" for no values)."""
    if values is None:
        return "–"
    return " / ".join(missing if v is None else format(v, fmt) for v in values)
#: The experiment whose configuration the parameter table reports.
FLAGSHIP = "mr_ff_observer"

_MISSING = "–"
COLUMNS = [
    ("max err j1 [rad]", lambda j: j["joint1"]["max_error_rad"]),
    ("max err j2 [rad]", lambda j: j["joint2"]["max_error_rad"]),
    ("rms err j1 [rad]", lambda j: j["joint1"]["rms_error_rad"]),
    ("rms err j2 [rad]", lambda j: j["joint2"]["rms_error_rad"]),
    ("max err at frames j1/j2 [rad]", lambda j: (j["joint1"]["max_error_frames_rad"], j["joint2"]["max_error_frames_rad"])),
    ("max err j1/j2 [counts]", lambda j: (j["joint1"]["max_error_counts"], j["joint2"]["max_error_counts"])),
    ("max estimation err j1/j2 [rad]", lambda j: (j["joint1"].get("max_estimation_error_rad", _MISSING),
                                                  j["joint2"].get("max_estimation_error_rad", _MISSING))),
    ("recovery j1/j2 [s]", lambda j: (j["joint1"].get("recovery_time_s", _MISSING),
                                      j["joint2"].get("recovery_time_s", _MISSING))),
    ("peak torque j1/j2 [N m]", lambda j: (j["joint1"]["peak_torque_Nm"], j["joint2"]["peak_torque_Nm"])),
]


def _fmt(value) -> str:
    if value is None:
        return "not recovered"
    if isinstance(value, tuple):
        return " / ".join(_fmt(v) for v in value)
    if isinstance(value, str):
        return value
    return f"{value:.3g}"


def stderr_line(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class Progress:
    """One line per finished step: the time elapsed and an estimate of the rest.

    ``weights`` (one per step, e.g. simulated seconds per process) set the estimate: the rest
    takes elapsed × (weight still to run) / (weight done), said once a tenth of the weight is done
    (before, the first steps' worker start-up would dominate it). A step's own time is not
    printed: steps run in parallel, so the time between two lines is not either step's.
    ``write=None`` is silent.
    """

    #: the share of the weight done before the rest is estimated
    ESTIMATE_AFTER = 0.1

    def __init__(self, weights, write=stderr_line, clock=time.perf_counter):
        self.weights = [float(w) for w in weights]
        self.write = write
        self.clock = clock
        self.start = clock()
        self.count = 0

    def done(self, label: str, detail: str = "") -> str:
        elapsed = self.clock() - self.start
        self.count += 1
        k, n = self.count, len(self.weights)
        finished, rest = sum(self.weights[:k]), sum(self.weights[k:])
        if k >= n:
            tail = "done"
        elif finished > 0 and finished >= self.ESTIMATE_AFTER * (finished + rest):
            tail = f"about {elapsed * rest / finished:.0f} s left"
        else:
            tail = "the rest estimated after more steps"
        line = f"[{k}/{n}] {label} done{detail}; {elapsed:.0f} s elapsed, {tail}"
        if self.write is not None:
            self.write(line)
        return line


def step_weights(configs, sweep_t_final: float, jobs: int) -> list[float]:
    """Relative cost of reproduce's steps, for the progress estimate: an experiment 2 units per
    simulated second plus 2.5 for its figures (PNG + SVG) over the processes, a sweep run its
    simulated seconds over the processes, a Monte Carlo run 1.8 times that (worker start included); proportions taken
    from one reproduce run."""
    weights = [(2 * c.sim.t_final + 2.5) / jobs for c in configs]   # the experiments in parallel too
    weights += [len(COMPARISON_FRAME_PERIODS) * sweep_t_final * n / jobs for n in (3, 3, 3, 1)]
    weights += [1.8 * ROBUSTNESS_RUNS * sweep_t_final / jobs] * (len(ROBUSTNESS_SCENARIOS) * len(ROBUSTNESS_SPREADS))
    weights += [4 * 7 * 0.6, 4 * 7 * sweep_t_final]   # the schedule's Pareto cases: 7 runs each, in-process
    return weights


def experiment_config(e: Experiment) -> dict:
    """The effective configuration of an experiment, named and described as the experiment
    (its figures' titles, config.toml and metrics.json say what the run is)."""
    config = load_config(e.scenario, None, e.sets)
    return config.replace("scenario", name=e.name, description=e.caption)


def _condition_text(cond) -> str:
    """cond(B_l) for the report: a single-rate baseline has no lifted model (None or NaN)."""
    return f"{cond:.3g}" if cond is not None and np.isfinite(cond) else "none (single-rate, no lifted model)"


def reproduce(out: str | Path, experiments=EXPERIMENTS, progress=stderr_line) -> Path:
    """Run every experiment into ``out``/<name>/, the comparison and robustness sweeps, export
    the flagship diagram, write report.md. ``progress``: a line callback (stderr by default;
    None: silent), one line per step with the elapsed time and an estimate of the rest."""

    configs = [(e, experiment_config(e)) for e in experiments]
    jobs = 2
    for e, config in configs:  # validate everything before writing anything
        with warnings.catch_warnings():
            if jobs > 1:   # the workers' runs raise them again, each with its experiment's name
                warnings.simplefilter("ignore")
            build_scenario(config)
    check_study_folder(out, "reproduce", [(e.name, config) for e, config in configs])
    out = prepare_output_dir(out)
    tracker = Progress(step_weights([c for _, c in configs], load_config("mr_ff_observer").sim.t_final, jobs),
                       progress)
    rows = run_experiments(configs, out, tracker, jobs)
    comparison, series = sampling_period_comparison(out / "comparison", tracker, jobs)
    robustness = robustness_section(out / "robustness", tracker, jobs)
    from .schedule_pareto import pareto_section

    pareto = pareto_section(out, tracker)
    config_of = {e.name: c for e, c in configs}
    flagship_config = config_of.get(FLAGSHIP, load_config(FLAGSHIP))
    # the diagram shows the per-block controller systems (its runs fuse them, DESIGN §7.4)
    flagship = build_scenario(flagship_config.replace("sim", controller="systems"))
    try:
        diagram_path, note = export_diagram(flagship.diagram, out / f"{FLAGSHIP}_diagram.svg")
        export_diagram(flagship.diagram, out / f"{FLAGSHIP}_controller.svg", loggers=False)
    except (UserInputError, RuntimeError, OSError) as err:  # no renderer: the Graphviz text, linked
        diagram_path, _ = export_diagram(flagship.diagram, out / f"{FLAGSHIP}_diagram.dot")
        note = f"no SVG rendering ({err})"
    if note and progress is not None:
        progress(note)
    logs = {e.name: read_csv_columns(out / e.name / "log.csv") for e, _ in rows
            if e.name in OVERLAY_RUNS + SETTLING_RUNS + (FLAGSHIP,)}
    overlay = write_error_overlay(out, {n: logs[n] for n in OVERLAY_RUNS if n in logs}, config_of)
    total = time.perf_counter() - tracker.start
    text = report_markdown(rows, diagram_path.name, total, configs=config_of, series=series, logs=logs,
                           overlay=overlay, diagram_note=note, flagship_diagram=flagship.diagram)
    (out / "report.md").write_text(text + comparison + robustness + pareto)
    (out / "metrics.json").write_text(json_text({e.name: m for e, m in rows}))
    if progress is not None:
        progress(f"wrote {out / 'report.md'} ({total:.1f} s)")
    return out / "report.md"


def _experiment_done(tracker: "Progress", name: str, metrics: dict) -> None:
    tracker.done(name, f" (max |e| = {metrics['joints']['joint1']['max_error_rad']:.2e}, "
                       f"{metrics['joints']['joint2']['max_error_rad']:.2e} rad; simulated in "
                       f"{metrics['wall_time_s']:.1f} s)")


def run_experiments(configs, out: Path, tracker: "Progress", jobs: int) -> list:
    """Simulate each (experiment, configuration) into ``out``/<name>/ (log, metrics, figures) on
    ``jobs`` worker processes (one: here, in order); returns [(experiment, metrics)] in the
    experiments' order. Drawing the figures takes most of an experiment's time (the flagship's
    six files 2.5 s, its run 0.3 s), so each worker draws its own runs'. A worker's warnings are
    raised again here as its run finishes, prefixed with the experiment's name; a divergence
    stops the rest (exit status 3, as in one process)."""
    if jobs < 2 or len(configs) < 2:
        rows = []
        for e, config in configs:
            run_dir = out / e.name
            run_dir.mkdir(exist_ok=True)
            _, metrics = simulate_and_write(config, run_dir, e.name, check_folder=False)
            rows.append((e, metrics))
            _experiment_done(tracker, e.name, metrics)
        return rows
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    from ..wiring.simulation import SimulationDiverged
    from .sweep import _mp_context, _one_blas_thread_per_worker, _worker_init

    results = {}
    with _one_blas_thread_per_worker():
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=_mp_context(), initializer=_worker_init)
        try:
            pending = {pool.submit(_experiment_in_worker, config.to_dict(), str(out / e.name), e.name): k
                       for k, (e, config) in enumerate(configs)}
            while pending:
                finished, _ = wait(pending, return_when=FIRST_COMPLETED)
                for future in finished:
                    k = pending.pop(future)
                    metrics, caught, diverged = future.result()
                    for message, category in caught:
                        warnings.warn(f"{configs[k][0].name}: {message}", category, stacklevel=2)
                    if diverged is not None:
                        raise SimulationDiverged(f"{configs[k][0].name}: {diverged}", None)
                    results[k] = metrics
                    _experiment_done(tracker, configs[k][0].name, metrics)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    return [(e, results[k]) for k, (e, _) in enumerate(configs)]


def _experiment_in_worker(table: dict, run_dir: str, name: str):
    """``simulate_and_write`` of one experiment in a worker process: (metrics, its warnings as
    (text, category), the divergence's one line or None)."""
    from ..schema import parse
    from ..wiring.simulation import SimulationDiverged

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        Path(run_dir).mkdir(exist_ok=True)
        try:
            _, metrics = simulate_and_write(parse(table), Path(run_dir), name, check_folder=False)
            diverged = None
        except SimulationDiverged as err:
            metrics, diverged = None, str(err)
    return metrics, list(dict.fromkeys((str(w.message), w.category) for w in caught)), diverged


def write_error_overlay(out: Path, logs: dict, configs: dict) -> str | None:
    """The log-scale |q_d − q| of the compared controllers as ``out``/error_overlay.png (and .svg);
    returns the PNG's name, or None when none of them ran."""
    if not logs:
        return None
    from ..outputs import plotting
    from ..outputs.plotting import Marks

    first = next(iter(logs))
    marks = figure_marks(configs[first], logs[first])
    marks = Marks(disturbance_on=marks.disturbance_on, move_end=marks.move_end)
    fig = plotting.plot_error_overlay(logs, "Tracking error of the compared controllers, true link angles "
                                      "(log scale)", link_resolution(configs[first]), marks)
    plotting.save(fig, out / "error_overlay", ("png", "svg"))
    return "error_overlay.png"


#: Frame periods T_l of the multirate vs single-rate comparison (issue 5), T_s = T_l / 4.
COMPARISON_FRAME_PERIODS = (0.004, 0.008, 0.016, 0.032)
COMPARISON_PLANTS = {
    "linear, feedforward only": ("ptc_linear", []),
    "linear + feedback": ("ptc_linear", ['feedback.kind="lqr"']),
    "full + feedback": ("mr_ff_observer", []),
}


def sampling_period_comparison(out: Path, progress: "Progress | None" = None, jobs: int = 2):
    """Tracking error vs frame period for multirate, sampled-inverse and ZPETC feedforward with
    the same LQR + observer feedback, on the nominal linear plant and on the full plant; the
    multirate feedforward also without model compensation on the full plant (a like-for-like
    comparison: the baselines have none). Returns (the report section (Markdown), the series
    {(plant, feedforward): [(T_l, max error, max error at frames, status), ...]})."""
    import csv

    from ..outputs import plotting
    from .sweep import run_sweep

    out.mkdir(parents=True, exist_ok=True)
    periods = ",".join(repr(T / 4) for T in COMPARISON_FRAME_PERIODS)
    series = {}
    for plant, (scenario, sets) in COMPARISON_PLANTS.items():
        variants = [("feedforward.kind", '"multirate","sampled_inverse","zpetc"', sets)]
        if plant.startswith("full"):
            variants.append(("feedforward.kind", '"multirate"', sets + ['feedforward.compensation="none"']))
        for k, (key, values, extra) in enumerate(variants):
            folder = out / (plant.replace(", ", "_").replace(" + ", "_").replace(" ", "_")
                            + ("" if k == 0 else "_uncompensated"))
            csv_path = run_sweep(scenario, [f"{key}={values}", f"timing.Ts={periods}"], jobs, folder,
                                 sets=extra, progress=lambda line, end=False: None)
            with open(csv_path) as f:
                for row in csv.DictReader(f):
                    kind = row["feedforward.kind"].strip('"') + ("" if k == 0 else " (no compensation)")
                    err = max(float(row.get("joint1.max_error_rad") or "nan"), float(row.get("joint2.max_error_rad") or "nan"))
                    frames = max(float(row.get("joint1.max_error_frames_rad") or "nan"),
                                 float(row.get("joint2.max_error_frames_rad") or "nan"))
                    series.setdefault((plant, kind), []).append((4 * float(row["timing.Ts"]), err, frames, row["status"]))
            if progress is not None:
                progress.done(f"comparison: {plant}{'' if k == 0 else ', multirate without model compensation'}")
    fig = plotting.plot_comparison(series, COMPARISON_PLANTS, COMPARISON_FRAME_PERIODS)
    plotting.save(fig, out / "comparison", ("png", "svg"))
    lines = ["", "## Multirate vs single-rate feedforward over the sampling period", "",
             "The nominal linear plant with the feedforward alone (`ptc_linear`), the same with LQR + "
             "motor-encoder observer feedback, and the full plant with friction and the disturbance step "
             "with that feedback (`mr_ff_observer`): the same feedback and disturbance for every "
             "feedforward. T_s = T_l/4; the default Kalman observer and servo designed at each T_s. "
             "Max link tracking error over both joints [rad], at frame instants i·T_l in brackets. In the "
             "figure each feedforward has its own marker and line style, and its points are shifted "
             "slightly in T_l (a few per cent) so that equal values do not hide one another; the ticks "
             "are the frame periods run.", "",
             "| plant | feedforward | " + " | ".join(f"T_l = {1e3 * T:g} ms" for T in COMPARISON_FRAME_PERIODS) + " |",
             "|---|---|" + "---|" * len(COMPARISON_FRAME_PERIODS)]
    for (plant, kind), points in sorted(series.items()):
        cells = {round(T, 6): (e, fr, st) for T, e, fr, st in points}
        row = []
        for T in COMPARISON_FRAME_PERIODS:
            e, fr, st = cells.get(round(T, 6), (float("nan"), float("nan"), "missing"))
            row.append(f"{e:.2e} [{fr:.1e}]" if st == "ok" else st)
        lines.append(f"| {plant} | {kind} | " + " | ".join(row) + " |")
    lines += ["", "![comparison](comparison/comparison.png)", ""]
    lines += _comparison_explanation(series, load_config(COMPARISON_PLANTS['full + feedback'][0]))
    return "\n".join(lines) + "\n", series


def _comparison_explanation(series, full_config: dict) -> list[str]:
    """What the comparison says, with the figures at the paper's T_l = 8 ms (the motor-encoder
    resolution and the disturbance from ``full_config``, the full-plant scenario's)."""
    from ..wiring.arm_diagram import measured_resolution

    motor = measured_resolution(full_config, cfg.arm_parameters(full_config, "plant"))
    step = full_config.disturbance.torque
    def at8(plant, kind):
        for T, e, fr, st in series.get((plant, kind), []):
            if abs(T - 0.008) < 1e-9 and st == "ok":
                return e, fr
        return float("nan"), float("nan")

    ff = "linear, feedforward only"
    mr, si, zp = at8(ff, "multirate"), at8(ff, "sampled_inverse"), at8(ff, "zpetc")
    fb = "linear + feedback"
    full = "full + feedback"
    fm, fs, fz, fu = (at8(full, k) for k in ("multirate", "sampled_inverse", "zpetc", "multirate (no compensation)"))
    lm, ls = at8(fb, "multirate"), at8(fb, "sampled_inverse")
    return [
        "What it shows, at the paper's T_l = 8 ms:", "",
        f"- **Nominal linear plant, feedforward alone:** at frame instants the multirate feedforward "
        f"tracks to {mr[1]:.1e} rad (perfect tracking up to the integrator's error), the sampled inverse "
        f"to {si[1]:.1e} rad and ZPETC to {zp[1]:.1e} rad: {si[1] / mr[1]:.0e} and {zp[1] / mr[1]:.0e} "
        "times larger. The sampled inverse suffers the ZOH's half-sample delay; ZPETC is designed per "
        "joint on the decoupled model, and the coupling through M(q*) is its main error.",
        f"- **Linear plant with feedback:** the observer's view through quantized motor encoders "
        f"({' / '.join(f'{v:.2g}' for v in motor)} rad per count) and the feedback it drives set the floor: {lm[0]:.1e} rad (multirate) vs "
        f"{ls[0]:.1e} rad (sampled inverse).",
        f"- **Full plant with friction and the [{_nums(step)}] N m step:** the multirate feedforward with its "
        f"model compensation (friction and rigid-body torques along the reference) reaches {fm[0]:.1e} rad; "
        f"without the compensation it reaches {fu[0]:.1e} rad, {_versus(fu[0], min(fs[0], fz[0]))} the "
        f"single-rate baselines ({fs[0]:.1e}, {fz[0]:.1e} rad), which have none. Here the errors come from "
        "what no feedforward of the linear model anticipates (Coulomb friction, the disturbance step) and "
        "from the feedback's reaction to them, so the feedforward's model matters as much as its exactness.",
        ""]


def _versus(value: float, reference: float, tolerance: float = 0.1) -> str:
    """'about the same as' (within ±tolerance), 'better than' or 'worse than' a reference error."""
    if not (np.isfinite(value) and np.isfinite(reference)) or reference <= 0:
        return "compared with"
    if abs(value / reference - 1) <= tolerance:
        return f"about the same as (within {tolerance:.0%})"
    return "better than" if value < reference else "worse than"


ROBUSTNESS_SCENARIOS = ("mr_ff_observer", "passivity_observer")
ROBUSTNESS_SPREADS = (0.1, 0.2)
ROBUSTNESS_RUNS = 6


def robustness_section(out: Path, progress: "Progress | None" = None, jobs: int = 2) -> str:
    """Model mismatch (issue 8): worst and median tracking error over seeded draws of model
    errors (k, inertias, friction) at ±10 % and ±20 %. Returns the report section."""
    from .montecarlo import STABLE_ERROR_RAD, run_montecarlo

    lines = ["", "## Robustness to model errors", "",
             f"{ROBUSTNESS_RUNS} seeded draws per row (`multirate-arm montecarlo SCENARIO --runs "
             f"{ROBUSTNESS_RUNS} --spread S --seed 0`): the controllers' and observer's model has k, Mr1, Mr2, "
             "R, Im, DmC, DrC each off by a uniform relative error in ±S (the simulated arm is nominal). "
             f"Stable: finished without diverging, link error below {STABLE_ERROR_RAD} rad. At rest: the "
             "draws within 10 link counts of 0 and of the floor a wrong model stiffness leaves, from 0.3 s "
             "after the move with std(u_fb) ≤ 2 N m (the criterion of the closed loop), and the median time "
             "after the move from which every joint stays within 10 counts of its floor.", "",
             "| scenario | spread | stable runs | median max error [rad] | worst max error [rad] | "
             "settled at rest (of the floor) | settling from the floor, median [s] |",
             "|---|---|---|---|---|---|---|"]
    for scenario in ROBUSTNESS_SCENARIOS:
        for spread in ROBUSTNESS_SPREADS:
            summary = run_montecarlo(scenario, ROBUSTNESS_RUNS, spread, 0, jobs,
                                     out / f"{scenario}_{int(round(spread * 100))}pct")
            med, worst = summary["median_max_error_rad"], summary["worst_max_error_rad"]
            settle = summary.get("median_settling_time_from_floor_s")
            at_rest = (f"{summary['settled_runs']}/{summary['runs']} ({summary['settled_at_floor_runs']}/"
                       f"{summary['runs']})" if "settled_runs" in summary else "–")
            late = "–"
            if "median_settling_time_from_floor_s" in summary:
                unsettled = summary["unsettled_at_end_runs"]
                late = ("no median" if settle is None else f"{settle:.3g}") + (
                    f" ({unsettled}/{summary['runs']} not by the end)" if unsettled else "")
            lines.append(f"| {scenario} | ±{spread:.0%} | {summary['stable_runs']}/{summary['runs']} | "
                         f"{_fmt(med) if med is not None else 'n/a'} | "
                         f"{_fmt(worst) if worst is not None else 'a run failed'} | {at_rest} | {late} |")
            if progress is not None:
                progress.done(f"robustness: {scenario} at ±{spread:.0%}")
    return "\n".join(lines) + "\n"


# --- the report ---------------------------------------------------------------------------------
#: Table 1 of the paper as printed: (symbols, printed values, unit as printed, configuration key,
#: unit used, why the value or unit used differs when it does).
PAPER_TABLE1 = [
    ("Mr1", (2.21,), "Kgm2", "plant.Mr1", "kg m²", ""),
    ("Mr2", (0.42,), "Kgm2", "plant.Mr2", "kg m²", ""),
    ("R", (0.2,), "Kgm2", "plant.R", "kg m²", ""),
    ("Im1, Im2", (2.45e-4, 7.62e-5), "Kgm2", "plant.Im", "kg m²", ""),
    ("n1, n2", (161, 121), "(No-dim.)", "plant.n", "–", ""),
    ("Dm1, Dm2", (15.88, 6.52), "Nms/rad", "plant.Dm", "N m s/rad", ""),
    ("Dr1, Dr2", (15.88, 6.52), "Nms/rad", "plant.Dr", "N m s/rad", ""),
    ("DmC1, DmC2", (9.53, 8.48), "Nm", "plant.DmC", "N m", ""),
    ("DrC1, DrC2", (18.39, 8.66), "Nm", "plant.DrC", "N m", ""),
    ("kn1, kn2", (10000, 3000), "Nm/rad", "plant.k", "N m/rad", ""),
    ("dn1, dn2", (15.88, 6.52), "Nm/rad", "plant.dn", "N m s/rad",
     "unit: a damping, N m s/rad (the print says Nm/rad)"),
    ("Resm", (8196,), "Pls/rev", "sensors.motor_ppr", "pulses/motor rev",
     "8,196 is not a power of two; an encoder of 2¹³ = 8192 pulses is meant (DESIGN §1)"),
    ("Resj", (1382400,), "Pls/rev", "sensors.link_ppr", "pulses/rev", ""),
]
#: Table 2 of the paper as printed.
PAPER_TS_MS, PAPER_TL_MS = 2.0, 8.0
PAPER_OBSERVER_POLES = (0.68, 0.69, 0.70, 0.71, 0.72, 0.73, 0.74, 0.75)
PAPER_Q = (1e4, 1e4, 1e4, 1, 1, 1, 1, 5e8, 5e7)
PAPER_R = (1e2, 1e2)


def _num(v) -> str:
    """A parameter as a reader writes it: 1382400, 0.000245, 7.62e-5, 1e8."""
    if not isinstance(v, (int, float, np.floating, np.integer)):
        return str(v)
    v = float(v)
    if v.is_integer() and abs(v) < 1e7:
        return str(int(v))
    return f"{v:.6g}".replace("e+0", "e").replace("e+", "e").replace("e-0", "e-")


def _observer_poles_row(config, observer) -> str:
    """The parameter table's row for Table 2's observer poles against the design this run uses."""
    paper = _nums(PAPER_OBSERVER_POLES)
    if observer is None:
        return f"| poles of the observer | {paper} | not used in this run | `observer.poles` | |"
    poles = np.asarray(observer.design.poles, complex)
    if config.observer.gain == "kalman":   # the error poles the Kalman gain gives, as |z|
        return (f"| poles of the observer | {paper} | ≠ Kalman gain, \\|z\\| = {_nums(np.round(np.sort(np.abs(poles)), 3))} "
                "| `observer.gain` | unique, unlike a placement of these clustered poles (DESIGN §6); "
                "`observer.gain = \"poles\"` places them |")
    used = np.sort(np.real_if_close(poles))
    extra = [v for v in used if not np.any(np.isclose(v, PAPER_OBSERVER_POLES, rtol=0, atol=1e-12))]
    if _same(PAPER_OBSERVER_POLES, used):
        note = ""
    elif len(used) - len(extra) == len(PAPER_OBSERVER_POLES):
        note = (f"the augmented model [x; d] has {len(used)} states: Table 2's {len(PAPER_OBSERVER_POLES)} poles "
                f"and {_nums(extra)} (DESIGN §6)")
    else:
        note = "set in this run's configuration"
    return f"| poles of the observer | {paper} | {'' if not note else '≠ '}{_nums(used)} | `observer.poles` | {note} |"


def _nums(values) -> str:
    return ", ".join(_num(float(v)) for v in values)


def _diag(values) -> str:
    """diag(...) with runs of equal entries written once: diag(1e+08 ×4, 1e+04 ×4, 1e+11)."""
    parts, values = [], [float(v) for v in values]
    k = 0
    while k < len(values):
        r = k
        while r + 1 < len(values) and values[r + 1] == values[k]:
            r += 1
        parts.append(_num(values[k]) + (f" ×{r - k + 1}" if r > k else ""))
        k = r + 1
    return "diag(" + ", ".join(parts) + ")"


def _same(a, b) -> bool:
    a, b = np.atleast_1d(np.asarray(a, float)), np.atleast_1d(np.asarray(b, float))
    return a.shape == b.shape and np.allclose(a, b, rtol=1e-9, atol=0)


def _used_table1(config: ScenarioConfig, key: str):
    params = cfg.arm_parameters(config, "plant")
    table, name = key.split(".")
    if table == "sensors":
        return (getattr(config.sensors, name),)
    if name in ("Mr1", "Mr2", "R"):
        return (getattr(params, name),)   # from the geometry realising M(q) (§1)
    return tuple(getattr(params, name))


def parameter_table(config: ScenarioConfig, diagram=None) -> list[str]:
    """Markdown: Table 1 and Table 2 of the paper beside the values this configuration uses
    (read from the configuration, ``ArmParameters`` and the designs in ``diagram``); a
    difference is marked ≠ with the reason."""
    from ..wiring.controllers import controller_model, weights_name
    from multirate_arm.systems.feedback.lqr_design import design_lqr_servo, table2_lqr_weights

    diagram = diagram if diagram is not None else build_scenario(config).diagram
    lines = ["## The paper's parameters beside the values used", "",
             f"Table 1 (physical parameters), the simulated plant of `{config.scenario.name}`; "
             "≠ marks a value that differs from the print.", "",
             "| symbol | paper (as printed) | used | unit used | key | note |", "|---|---|---|---|---|---|"]
    for symbol, printed, unit, key, used_unit, why in PAPER_TABLE1:
        used = _used_table1(config, key)
        same = _same(printed, used)
        note = why if (not same or "unit" in why) else ""
        if not same and not why:
            note = "set in this run's configuration"
        lines.append(f"| {symbol} | {_nums(printed)} {unit} | {'' if same else '≠ '}{_nums(used)} | {used_unit} | "
                     f"`{key}` | {note} |")
    p = config.plant
    lines += ["", f"Not in Table 1: Coulomb friction {'on' if p.friction else 'off'} (`plant.friction`), "
              f"smoothed as DC·tanh(v/ε) with ε = {_num(p.coulomb_velocity)} rad/s (`plant.coulomb_velocity`); "
              f"the geometry realising M(q): l1 = {_num(p.l1)} m, lc2 = {_num(p.lc2)} m, "
              f"m2 = R/(l1 lc2) = {_num(p.R / (p.l1 * p.lc2))} kg.", ""]

    Ts, N = config.timing.Ts, config.timing.N
    lines += ["Table 2 (control parameters), the designs built for this run.", "",
              "| parameter | paper (as printed) | used | key | note |", "|---|---|---|---|---|"]
    lines.append(f"| sampling time T_s | {PAPER_TS_MS:g} ms | {'' if _same(PAPER_TS_MS, 1e3 * Ts) else '≠ '}"
                 f"{_num(1e3 * Ts)} ms | `timing.Ts` | |")
    lines.append(f"| frame period T_l = N T_s | {PAPER_TL_MS:g} ms (printed as a second \"Ts\") | "
                 f"{'' if _same(PAPER_TL_MS, 1e3 * N * Ts) else '≠ '}{_num(1e3 * N * Ts)} ms (N = {N}) | "
                 "`timing.N` | the second \"Sampling time Ts\" row is the frame period |")
    lines.append(_observer_poles_row(config, _subsystem(diagram, "disturbance_observer")))
    servo = _subsystem(diagram, "lqr_servo")
    if servo is None:
        lines.append(f"| LQR Q, R | diag({_nums(PAPER_Q)}), diag({_nums(PAPER_R)}) | not used in this run | "
                     "`feedback.Q`, `feedback.R` | |")
    else:
        Q, R = np.diag(servo.design.Q), np.diag(servo.design.R)
        Q2, R2 = table2_lqr_weights(len(R), len(Q) - 4 * len(R))
        if _same(Q, Q2) and _same(R, R2):
            note_q = ("Table 2 mapped to the 10 servo states [φ, q, φ', q' errors; integrals]: the print has 9 "
                      "entries, one 1e4 lost (DESIGN §7)")
            note_r = ""
        else:
            model = controller_model(config).linear
            slow2 = np.abs(design_lqr_servo(model, Ts, Q2, R2).closed_loop_poles).max()
            slow = np.abs(servo.design.closed_loop_poles).max()
            note_r = "see Q"
            resolved = weights_name(config, len(R))
            note_q = (f"`feedback.weights = \"{config.feedback.weights}\"`"
                      + ("" if resolved == config.feedback.weights else f" ({resolved})")
                      + (" with `feedback.Q`/`R` set" if config.feedback.Q or config.feedback.R else "")
                      + f": the slowest closed-loop servo pole is at \\|z\\| = {slow:.4f}; with Table 2's "
                      f"weights (mapped to the 10 servo states: {_diag(Q2)}, {_diag(R2)}) it would be at "
                      f"\\|z\\| = {slow2:.4f} (DESIGN §7)")
        lines.append(f"| LQR Q | diag({_nums(PAPER_Q)}) | {'≠ ' if not _same(Q, Q2) else ''}{_diag(Q)} | "
                     f"`feedback.weights`, `feedback.Q` | {note_q} |")
        lines.append(f"| LQR R | diag({_nums(PAPER_R)}) | {'≠ ' if not _same(R, R2) else ''}{_diag(R)} | "
                     f"`feedback.R` | {note_r} |")
    return lines + [""]


def _subsystem(diagram, name: str):
    from ..wiring.simulation import controller_system

    return controller_system(diagram, name)


def _joints(metrics: dict | None, key: str):
    """Per-joint values of a metric (None when the run or the metric is missing)."""
    if not metrics or "joints" not in metrics:
        return None
    values = [metrics["joints"][j].get(key, _MISSING) for j in sorted(metrics["joints"])]
    return None if any(v is _MISSING for v in values) else values


def _pair(values, unit: str = "", digits: int = 3) -> str:
    return " / ".join(f"{v:.{digits}g}" for v in values) + (f" {unit}" if unit else "")


def _model_differs(config: ScenarioConfig) -> list[str]:
    return [k for k, v in config.model.items() if k != "q_star" and v != getattr(config.plant, k)]


def claims_table(metrics: dict, configs: dict, series: dict | None = None, logs: dict | None = None) -> list[str]:
    """Markdown: each claim of the paper (Figs. 6–10, abstract, conclusion, Eq. 41) beside what
    this run measured and what follows from it; computed from ``metrics`` (experiment name →
    metrics.json), ``series`` (the sampling-period comparison) and ``logs`` (name → columns)."""
    series, logs = series or {}, logs or {}
    default_resolution = 2 * np.pi / SensorsSection().link_ppr   # the default link encoder
    rows = []

    def counts(name, values):
        res = link_resolution(configs[name]) if name in configs else default_resolution
        return [v / res for v in values]

    # Fig. 6: estimates follow the reference.
    name = "mr_ff_observer"
    est, err = _joints(metrics.get(name), "max_estimation_error_rad"), _joints(metrics.get(name), "max_error_rad")
    if est and err:
        cols = logs.get(name)
        moves = ([float(np.ptp(cols[f"q{i}_ref"])) for i in range(1, len(est) + 1)] if cols and "q1_ref" in cols else
                 [abs(v) for v in configs[name].trajectory.amplitude] if name in configs else None)
        share = max(e / m for e, m in zip(est, moves) if m > 0) if moves and max(moves) > 0 else None
        verdict = (f"at the scale of the move, yes (the estimate is off by at most {100 * share:.2g} % of it); "
                   if share is not None and share < 0.01 else
                   f"no: the estimate is off by up to {100 * share:.2g} % of the move; " if share is not None else "")
        rows.append(("Fig. 6", "the estimates of the joint angles are in accordance with the reference angles",
                     f"`{name}`: max \\|q̂ − q\\| = {_pair(est, 'rad')} ({_pair(counts(name, est), 'counts')}); "
                     f"max \\|q_d − q\\| = {_pair(err, 'rad')}",
                     verdict + f"at encoder scale it is off by up to {max(counts(name, est)):.0f} counts "
                     "(angles.png, lower row)"))
    # Fig. 6 vs 7: the feedforward improves the result.
    a, b = metrics.get("mr_ff_observer"), metrics.get("fb_observer")
    if _joints(a, "max_error_rad") and _joints(b, "max_error_rad"):
        ratio = [y / x for x, y in zip(_joints(a, "max_error_rad"), _joints(b, "max_error_rad"))]
        rms = [y / x for x, y in zip(_joints(a, "rms_error_rad"), _joints(b, "rms_error_rad"))]
        verdict = ("holds" if min(ratio + rms) > 1 else "does not hold" if max(ratio + rms) < 1 else "mixed")
        rows.append(("Fig. 6 vs Fig. 7", "with the multirate feedforward the results are better than without it",
                     f"max \\|e\\| without / with feedforward: ×{_pair(ratio, digits=2)} (joint 1 / 2); "
                     f"RMS: ×{_pair(rms, digits=2)}", verdict))
    # Figs. 6–7: small estimation differences, attributed to parameter errors.
    if est and name in configs:
        differs = _model_differs(configs[name])
        if differs:
            verdict = f"the model differs from the plant in {', '.join(differs)} here"
        elif max(counts(name, est)) > 10:
            verdict = "the differences are there although the model equals the plant: not (only) parameter errors"
        else:
            verdict = "the estimate is within 10 counts with an exact model"
        rows.append(("Figs. 6–7", "small differences between the estimates and the real data, due to slight "
                     "parameter errors of the model", f"`{name}`: max \\|q̂ − q\\| = {_pair(counts(name, est), 'counts')}; "
                     f"model parameters different from the plant: {', '.join(differs) or 'none'}", verdict))
    # Fig. 8: link encoders.
    c = metrics.get("mr_ff_link_encoder")
    if _joints(c, "max_error_rad"):
        err8 = _joints(c, "max_error_rad")
        text = f"`mr_ff_link_encoder`: max \\|q_d − q\\| = {_pair(err8, 'rad')} ({_pair(counts('mr_ff_link_encoder', err8), 'counts')})"
        verdict = "see the figures"
        if _joints(a, "max_error_rad"):
            ratio = [x / y for x, y in zip(_joints(a, "max_error_rad"), err8)]
            text += f"; the motor-encoder loop's (`mr_ff_observer`) is {_pair(ratio, digits=2)} times larger"
            verdict = "better than from the motor encoders" if min(ratio) > 1 else "not better than from the motor encoders"
        rows.append(("Fig. 8", "very good tracking of the real joint angles with feedback from the high-precision "
                     "link encoders", text, verdict))
    # Fig. 9: control signals settle.
    if "tau1" in logs.get("mr_ff_observer", {}) and _joints(a, "peak_torque_Nm"):
        cols = logs["mr_ff_observer"]
        t = cols["t"]
        tail = t >= t[0] + 0.9 * (t[-1] - t[0])
        nj = len(_joints(a, "peak_torque_Nm"))
        spans = [float(np.ptp(cols[f"tau{i}"][tail])) for i in range(1, nj + 1)]
        peaks = _joints(a, "peak_torque_Nm")
        settled = all(s < 0.05 * p for s, p in zip(spans, peaks))
        text = (f"`mr_ff_observer`: peak \\|τ\\| = {_pair(peaks, 'N m')}; over the last 10 % of the run "
                f"(from t = {t[tail][0]:.2f} s) τ spans {_pair(spans, 'N m')}")
        spread = _joints(a, "rest_feedback_torque_std_Nm")
        if settled:
            verdict = "holds: settled (span below 5 % of the peak)"
        elif spread is not None and max(spread) <= REST_TORQUE_STD_NM:
            text += f"; std u_fb at rest {_pair(spread, 'N m', digits=2)}"
            verdict = (f"holds in the mean: τ settles to its holding value with a chatter of up to "
                       f"{100 * max(s / p for s, p in zip(spans, peaks)):.1f} % of its peak (above the 5 % taken "
                       f"as settled), the feedback's std at rest within the at-rest criterion's "
                       f"{REST_TORQUE_STD_NM:g} N m (control.png)")
        else:
            verdict = "does not hold: the torque still swings at the end of the run (control.png)"
        rows.append(("Fig. 9", "the control signals converge over an acceptable period", text, verdict))
    # Fig. 10: tracking errors converge.
    rec, fin = _joints(a, "recovery_time_s"), _joints(a, "final_error_rad")
    if rec is not None and fin is not None:
        rows.append(("Fig. 10", "the tracking errors converge to zero over an acceptable period",
                     f"`mr_ff_observer`: final error {_pair(counts('mr_ff_observer', fin), 'counts')}; "
                     f"back within 10 counts after the disturbance step: " + " / ".join(
                         "never" if r is None else f"{r:.3g} s" for r in rec),
                     "holds" if all(r is not None for r in rec) else
                     "does not hold within the run on joint(s) " + ", ".join(str(k + 1) for k, r in enumerate(rec) if r is None)))
    # Abstract: disturbance rejection.
    parts, verdicts = [], []
    for name in ("disturbance_rejection_lqr", "disturbance_rejection_passivity"):
        rec, mx_ = _joints(metrics.get(name), "recovery_time_s"), _joints(metrics.get(name), "max_error_rad")
        if rec is None or mx_ is None:
            continue
        parts.append(f"`{name}`: peak {_pair(counts(name, mx_), 'counts')}, back within 10 counts after "
                     + " / ".join("never" if r is None else f"{r:.3g} s" for r in rec))
        verdicts.append(f"{name.rsplit('_', 1)[1]}: " + ("rejected" if all(r is not None for r in rec) else
                                                        "not back within 10 counts on every joint"))
    if parts:
        rows.append(("Abstract", "input disturbance rejection can be achieved (a constant bounded disturbance, "
                     "at rest)", "; ".join(parts), "; ".join(verdicts)))
    # Abstract / conclusion: multirate vs single-rate.
    def at8(plant, kind, k):
        for point in series.get((plant, kind), []):
            if abs(point[0] - 0.008) < 1e-9 and point[3] == "ok":
                return point[k]
        return None

    parts, holds, uncompensated = [], [], []
    for plant, k, what in (("linear, feedforward only", 2, "at frames"), ("full + feedback", 1, "")):
        mr = at8(plant, "multirate", k)
        base = [v for v in (at8(plant, "sampled_inverse", k), at8(plant, "zpetc", k)) if v is not None]
        if mr is None or not base:
            continue
        parts.append(f"{plant}: multirate {mr:.2e} rad{' ' + what if what else ''}, best single-rate "
                     f"{min(base):.2e} rad (×{min(base) / mr:.3g})")
        holds.append(min(base) > mr)
        unc = at8(plant, "multirate (no compensation)", k)
        if unc is not None:
            parts.append(f"{plant}, multirate without model compensation: {unc:.2e} rad (×{min(base) / unc:.3g})")
            uncompensated.append(min(base) > unc)
    if parts:
        verdict = "holds" if all(holds) else "does not hold on every plant"
        if uncompensated and not all(uncompensated):
            verdict += ("; on the full plant the advantage comes from the model compensation: without it the "
                        "multirate feedforward is not better than the best single-rate one")
        rows.append(("Abstract, conclusion", "high-precision tracking compared to the continuous or single-rate "
                     "controls", "at T_l = 8 ms: " + "; ".join(parts), verdict))
    # Conclusion: passivity-based control.
    p = metrics.get("passivity_observer")
    if _joints(p, "max_error_rad") and _joints(a, "max_error_rad"):
        ratio = [x / y for x, y in zip(_joints(p, "max_error_rad"), _joints(a, "max_error_rad"))]
        rows.append(("Conclusion", "a passivity-based control eliminates the effect of the disturbance",
                     f"`passivity_observer`: max \\|e\\| = {_pair(_joints(p, 'max_error_rad'), 'rad')}, "
                     f"{_pair(ratio, digits=2)} times the LQR loop's (`mr_ff_observer`)",
                     "bounded, but looser than the LQR servo" if min(ratio) > 1 else "as good as the LQR servo or better"))
    # Eq. 41: perfect tracking.
    frames = _joints(metrics.get("ptc_linear"), "max_error_frames_rad")
    if frames:
        text = f"`ptc_linear`: max \\|e(i T_l)\\| = {_pair(frames, 'rad')}"
        seed = _joints(metrics.get("ptc_linear_seed"), "max_error_frames_rad")
        if seed:
            text += f"; with the seed's reference (V1 dropped) {_pair(seed, 'rad')}"
        rows.append(("Eq. 41 (§4)", "perfect tracking: the multirate feedforward makes the error zero at the frame "
                     "instants on the nominal linear plant", text,
                     "holds (below 1e-8 rad, 0.002 counts)" if max(frames) < 1e-8 else "does not hold (above 1e-8 rad)"))
    lines = ["## The paper's claims beside what this run measured", "",
             "Each claim of the paper's results (Sec. 5: Figs. 6–10), abstract and conclusion, with the figures "
             "of this run (errors from the true link angles; counts are link-encoder counts).", "",
             "| paper | claim | measured here | verdict |", "|---|---|---|---|"]
    lines += [f"| {a_} | {b_} | {c_} | {d_} |" for a_, b_, c_, d_ in rows]
    return lines + [""]


#: the libraries whose rounding the figures depend on (in the third digit: DESIGN §7.4)
VERSIONED = ("drake", "numpy", "scipy")


def _library_versions() -> str:
    """'drake 1.51.1, numpy 2.4.6 (OpenBLAS kernel SkylakeX), scipy 1.17.1': the installed
    versions of ``VERSIONED`` and the BLAS kernel numpy chose for this CPU."""
    from importlib.metadata import PackageNotFoundError, version

    def one(name):
        try:
            text = f"{name} {version(name)}"
        except PackageNotFoundError:
            return f"{name} ?"
        core = blas_kernel() if name == "numpy" else None
        return text + (f" (OpenBLAS kernel {core})" if core else "")
    return ", ".join(one(n) for n in VERSIONED)


def _setup_sentence(config: ScenarioConfig) -> str:
    """The flagship's setup, read from its configuration."""
    tr, d = config.trajectory, config.disturbance
    Ts, N = config.timing.Ts, config.timing.N
    move = (f"a {tr.profile} rest-to-rest move of {_nums(tr.amplitude)} rad in {_nums(tr.duration)} s "
            f"from t = {_nums(tr.t_start)} s" if not tr.waypoints else "a move through trajectory.waypoints")
    dist = (f"a [{_nums(d.torque)}] N m {d.side}-side disturbance step at t = {_num(d.t_on)} s"
            if any(d.torque) else "no disturbance")
    return (f"{move}, {'Coulomb friction' if config.plant.friction else 'no Coulomb friction'}, {dist}, "
            f"T_s = {_num(1e3 * Ts)} ms, N = {N} (T_l = {_num(1e3 * N * Ts)} ms), run of "
            f"{_num(config.sim.t_final)} s")


def report_markdown(rows, diagram_name: str, total_s: float, configs: dict | None = None, series=None,
                    logs=None, overlay: str | None = None, diagram_note: str = "", flagship_diagram=None) -> str:
    """report.md without the comparison and robustness sections (appended by ``reproduce``).

    rows: [(Experiment, metrics)]; configs: experiment name → effective configuration (the
    parameter table reports ``FLAGSHIP``'s); the diagram is embedded as an image when it is
    .svg/.png, otherwise linked with a note."""
    configs = configs or {}
    flagship = configs.get(FLAGSHIP)
    res = link_resolution(flagship) if flagship else None
    lines = ["# multirate-arm: the paper's experiments reproduced", "",
             f"Generated by `multirate-arm reproduce` in {total_s:.1f} s on {platform.machine()} "
             f"({platform.python_implementation()} {platform.python_version()}, {_library_versions()}). "
             "Errors are e = q_d − q "
             "from the true link angles (never from estimates); counts are link-encoder counts"
             + (f" ({res:.4g} rad)" if res else "") + "."
             + (f" Flagship (`{FLAGSHIP}`): {_setup_sentence(flagship)}." if flagship else ""), "",
             "| run | " + " | ".join(c for c, _ in COLUMNS) + " |",
             "|---|" + "---|" * len(COLUMNS)]
    for e, m in rows:
        lines.append(f"| {e.name} | " + " | ".join(_fmt(f(m["joints"])) for _, f in COLUMNS) + " |")
    lines.append("")
    lines += settling_table(logs or {}, configs, {e.name: m for e, m in rows})
    lines += claims_table({e.name: m for e, m in rows}, configs, series, logs)
    if overlay:
        names = ", ".join(f"`{n}`" for n in OVERLAY_RUNS if n in (logs or {}))
        lines += ["## The compared controllers", "",
                  f"\\|q_d − q\\| on a log axis for {names}, with the 10-count line (the recovery threshold) and "
                  "the disturbance step and end of the move marked.", "", f"![error overlay]({overlay})", ""]
    if flagship:
        lines += parameter_table(flagship, flagship_diagram)
    if Path(diagram_name).suffix in (".svg", ".png"):
        controller = Path(diagram_name).with_name(f"{FLAGSHIP}_controller{Path(diagram_name).suffix}").name
        lines += ["## The flagship diagram", "", f"The wired controller of {FLAGSHIP} (the loggers left out):", "",
                  f"![the wired controller of {FLAGSHIP}]({controller})", "",
                  "The whole diagram, with the loggers that record `log.csv`:", "",
                  f"![the wired diagram of {FLAGSHIP}]({diagram_name})", ""]
    else:
        lines += ["## The flagship diagram", "", f"The wired diagram of {FLAGSHIP} as Graphviz text: "
                  f"[{diagram_name}]({diagram_name}).", "",
                  f"Note: {diagram_note or 'no SVG/PNG renderer was available'}; render it with "
                  f"`dot -Tsvg {diagram_name}`.", ""]
    for e, m in rows:
        lines += [f"## {e.name}", "", e.caption + ".", "",
                  f"Configuration: `multirate-arm simulate {e.scenario}"
                  + "".join(f" --set {s}" for s in e.sets) + "`; "
                  f"cond(B_l) = {_condition_text(m.get('cond_Bl'))}; wall time {m['wall_time_s']:.2f} s "
                  f"(real-time factor {m['realtime_factor']:.1f}).", ""]
        for fig in ("angles", "control", "error"):
            lines.append(f"![{e.name} {fig}]({e.name}/{fig}.png)")
        lines.append("")
    return "\n".join(lines)
