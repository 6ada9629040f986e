"""``multirate-arm reproduce``: the paper's experiments (DESIGN §8) into figures and a report."""

from __future__ import annotations

import json
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path

from .config import load_config
from .graphviz import export_diagram
from .output import prepare_output_dir
from .runner import simulate_and_write
from .scenario_builders import build_scenario


@dataclass
class Experiment:
    name: str
    scenario: str
    caption: str
    sets: list[str] = field(default_factory=list)


EXPERIMENTS = [
    Experiment("ptc_linear", "ptc_linear", "Perfect tracking on the nominal linear plant (§4), exact reference"),
    Experiment("ptc_linear_seed", "ptc_linear", "The same with the seed's reference (V1 dropped, Eq. 43–46)",
               ['feedforward.reference="seed"']),
    Experiment("ff_only", "ff_only", "Multirate feedforward alone on the full plant: friction and a disturbance step"),
    Experiment("mr_ff_observer", "mr_ff_observer", "Fig. 6: multirate feedforward + LQR on the motor-encoder observer"),
    Experiment("mr_ff_observer_friction_at_rest", "mr_ff_observer",
               "The flagship with observer.friction_at_rest: the observer predicts with the Coulomb "
               "friction's slope while the reference is at rest", ["observer.friction_at_rest=true"]),
    Experiment("fb_observer", "fb_observer", "Fig. 7: LQR on the motor-encoder observer, no feedforward"),
    Experiment("mr_ff_link_encoder", "mr_ff_link_encoder", "Fig. 8: multirate feedforward + LQR, observer on the link encoders"),
    Experiment("passivity_observer", "passivity_observer", "Multirate feedforward + passivity-based feedback on the observer"),
    Experiment("disturbance_rejection_lqr", "disturbance_rejection", "At rest, disturbance step: LQR servo"),
    Experiment("disturbance_rejection_passivity", "disturbance_rejection", "At rest, disturbance step: passivity feedback",
               ['feedback.kind="passivity"']),
]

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


def reproduce(out: str | Path, experiments=EXPERIMENTS, progress=print) -> Path:
    """Run every experiment into ``out``/<name>/, export the flagship diagram, write report.md."""
    configs = [(e, load_config(e.scenario, None, e.sets)) for e in experiments]
    for e, config in configs:  # validate everything before writing anything
        build_scenario(config)
    out = prepare_output_dir(out)
    rows = []
    start = time.perf_counter()
    for k, (e, config) in enumerate(configs, start=1):
        t0 = time.perf_counter()
        run_dir = out / e.name
        run_dir.mkdir(exist_ok=True)
        _, metrics = simulate_and_write(config, run_dir, e.name)
        rows.append((e, metrics))
        progress(f"[{k}/{len(configs)}] {e.name}: {time.perf_counter() - t0:.1f} s "
                 f"(max |e| = {metrics['joints']['joint1']['max_error_rad']:.2e}, "
                 f"{metrics['joints']['joint2']['max_error_rad']:.2e} rad)")
    comparison = sampling_period_comparison(out / "comparison", progress)
    comparison += robustness_section(out / "robustness", progress)
    diagram_path, note = export_diagram(build_scenario(load_config("mr_ff_observer")).diagram,
                                        out / "mr_ff_observer_diagram.svg")
    if note:
        progress(note)
    total = time.perf_counter() - start
    (out / "report.md").write_text(report_markdown(rows, diagram_path.name, total) + comparison)
    (out / "metrics.json").write_text(json.dumps({e.name: m for e, m in rows}, indent=2) + "\n")
    progress(f"wrote {out / 'report.md'} ({total:.1f} s)")
    return out / "report.md"


#: Frame periods T_l of the multirate vs single-rate comparison (issue 5), T_s = T_l / 4.
COMPARISON_FRAME_PERIODS = (0.004, 0.008, 0.016, 0.032)
COMPARISON_PLANTS = {
    "linear, feedforward only": ("ptc_linear", []),
    "linear + feedback": ("ptc_linear", ['feedback.kind="lqr"']),
    "full + feedback": ("mr_ff_observer", []),
}


def sampling_period_comparison(out: Path, progress=print, jobs: int = 2) -> str:
    """Tracking error vs frame period for multirate, sampled-inverse and ZPETC feedforward with
    the same LQR + observer feedback, on the nominal linear plant and on the full plant; the
    multirate feedforward also without model compensation on the full plant (a like-for-like
    comparison: the baselines have none). Returns the report section (Markdown)."""
    import csv

    import matplotlib.pyplot as plt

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
            progress(f"comparison: {plant}{'' if k == 0 else ', multirate without model compensation'}")
            csv_path = run_sweep(scenario, [f"{key}={values}", f"timing.Ts={periods}"], jobs, folder,
                                 sets=extra, progress=lambda line, end=False: None)
            with open(csv_path) as f:
                for row in csv.DictReader(f):
                    kind = row["feedforward.kind"].strip('"') + ("" if k == 0 else " (no compensation)")
                    err = max(float(row.get("joint1.max_error_rad") or "nan"), float(row.get("joint2.max_error_rad") or "nan"))
                    frames = max(float(row.get("joint1.max_error_frames_rad") or "nan"),
                                 float(row.get("joint2.max_error_frames_rad") or "nan"))
                    series.setdefault((plant, kind), []).append((4 * float(row["timing.Ts"]), err, frames, row["status"]))
    fig, axes = plt.subplots(1, len(COMPARISON_PLANTS), figsize=(5.5 * len(COMPARISON_PLANTS), 4))
    for ax, plant in zip(axes, COMPARISON_PLANTS):
        for (p, kind), points in sorted(series.items()):
            if p != plant:
                continue
            points.sort()
            ax.loglog([1e3 * T for T, *_ in points], [e for _, e, *_ in points], "o-", label=kind)
        ax.set_xlabel("frame period $T_l = 4 T_s$ [ms]")
        ax.set_ylabel("max link tracking error, both joints [rad]")
        ax.set_title(f"{plant}", fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "comparison.png", dpi=130)
    fig.savefig(out / "comparison.svg")
    plt.close(fig)
    lines = ["", "## Multirate vs single-rate feedforward over the sampling period", "",
             "The nominal linear plant with the feedforward alone (`ptc_linear`), the same with LQR + "
             "motor-encoder observer feedback, and the full plant with friction and the disturbance step "
             "with that feedback (`mr_ff_observer`): the same feedback and disturbance for every "
             "feedforward. T_s = T_l/4; observer poles fixed in z (their bandwidth scales with 1/T_s). "
             "Max link tracking error over both joints [rad], at frame instants i·T_l in brackets.", "",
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
    lines += _comparison_explanation(series)
    return "\n".join(lines) + "\n"


def _comparison_explanation(series) -> list[str]:
    """What the comparison says, with the figures at the paper's T_l = 8 ms."""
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
        f"(≈4.8e-6 rad) and the feedback it drives set the floor: {lm[0]:.1e} rad (multirate) vs "
        f"{ls[0]:.1e} rad (sampled inverse).",
        f"- **Full plant with friction and the [5, 2.5] N m step:** the multirate feedforward with its "
        f"model compensation (friction and rigid-body torques along the reference) reaches {fm[0]:.1e} rad; "
        f"without the compensation it reaches {fu[0]:.1e} rad, the same as the single-rate baselines "
        f"({fs[0]:.1e}, {fz[0]:.1e} rad), which have none. Here the errors come from what no "
        "feedforward of the linear model anticipates (Coulomb friction, the disturbance step) and from "
        "the feedback's reaction to them, so the feedforward's exactness matters less than its model; "
        "the multirate structure itself buys little on this plant.", ""]


ROBUSTNESS_SCENARIOS = ("mr_ff_observer", "passivity_observer")
ROBUSTNESS_SPREADS = (0.1, 0.2)
ROBUSTNESS_RUNS = 6


def robustness_section(out: Path, progress=print, jobs: int = 2) -> str:
    """Model mismatch (issue 8): worst and median tracking error over seeded draws of model
    errors (k, inertias, friction) at ±10 % and ±20 %. Returns the report section."""
    from .montecarlo import STABLE_ERROR_RAD, run_montecarlo

    lines = ["", "## Robustness to model errors", "",
             f"{ROBUSTNESS_RUNS} seeded draws per row (`multirate-arm montecarlo SCENARIO --runs "
             f"{ROBUSTNESS_RUNS} --spread S --seed 0`): the controllers' and observer's model has k, Mr1, Mr2, "
             "R, Im, DmC, DrC each off by a uniform relative error in ±S (the simulated arm is nominal). "
             f"Stable: finished without diverging, link error below {STABLE_ERROR_RAD} rad.", "",
             "| scenario | spread | stable runs | median max error [rad] | worst max error [rad] |",
             "|---|---|---|---|---|"]
    for scenario in ROBUSTNESS_SCENARIOS:
        for spread in ROBUSTNESS_SPREADS:
            progress(f"robustness: {scenario} at ±{spread:.0%}")
            summary = run_montecarlo(scenario, ROBUSTNESS_RUNS, spread, 0, jobs,
                                     out / f"{scenario}_{int(round(spread * 100))}pct")
            med, worst = summary["median_max_error_rad"], summary["worst_max_error_rad"]
            lines.append(f"| {scenario} | ±{spread:.0%} | {summary['stable_runs']}/{summary['runs']} | "
                         f"{_fmt(med) if med is not None else 'n/a'} | "
                         f"{_fmt(worst) if worst is not None else 'a run failed'} |")
    return "\n".join(lines) + "\n"


def report_markdown(rows, diagram_name: str, total_s: float) -> str:
    lines = ["# multirate-arm: the paper's experiments reproduced", "",
             f"Generated by `multirate-arm reproduce` in {total_s:.1f} s on {platform.machine()} "
             f"({platform.python_implementation()} {platform.python_version()}). Errors are e = q_d − q "
             "from the true link angles (never from estimates); counts are link-encoder counts "
             "(2π/1,382,400 rad). DESIGN §8 defaults: septic move of 1 rad / 0.5 rad in 1 s from "
             "t = 0.1 s, Coulomb friction, a [5, 2.5] N m link-side disturbance step at t = 0.5 s, "
             "T_s = 2 ms, N = 4 (T_l = 8 ms).", "",
             "| run | " + " | ".join(c for c, _ in COLUMNS) + " |",
             "|---|" + "---|" * len(COLUMNS)]
    for e, m in rows:
        lines.append(f"| {e.name} | " + " | ".join(_fmt(f(m["joints"])) for _, f in COLUMNS) + " |")
    lines += ["", f"The flagship diagram: ![diagram]({diagram_name})", ""]
    for e, m in rows:
        lines += [f"## {e.name}", "", e.caption + ".", "",
                  f"Configuration: `multirate-arm simulate {e.scenario}"
                  + "".join(f" --set {s}" for s in e.sets) + "`; "
                  f"cond(B_l) = {m.get('cond_Bl', float('nan')):.3g}; wall time {m['wall_time_s']:.2f} s "
                  f"(real-time factor {m['realtime_factor']:.1f}).", ""]
        for fig in ("angles", "control", "error"):
            lines.append(f"![{e.name} {fig}]({e.name}/{fig}.png)")
        lines.append("")
    return "\n".join(lines)
