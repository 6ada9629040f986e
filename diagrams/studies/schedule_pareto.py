"""The trade-off a sampling schedule buys (DESIGN §9): tracking error against controller updates.

For each case — the nominal linear plant with the feedforward alone on a fast move (1 rad /
0.5 rad in 0.3 s), and the flagship (full plant, friction, disturbance step, closed loop) — every
fixed period of ``timing.candidates`` and the automatic schedule at three tolerances are run; each
gives a point (controller updates per second, max and rms tracking error over both joints). The
fixed periods' Pareto front (the points no other fixed point beats in both) is interpolated
log-log at the schedule's updates per second: a schedule point at or below it is a gain.
Part of ``multirate-arm reproduce`` (``schedule_pareto.png`` and a report section).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

#: case → (scenario, --set overrides, the automatic schedule's three tolerances [rad])
CASES = {
    "linear plant, feedforward only (fast move)": (
        "ptc_linear", ["trajectory.duration=[0.3, 0.3]", "sim.t_final=0.6", "sim.log_period=0.000125"],
        (1e-7, 1e-6, 1e-5)),
    "full plant, closed loop (flagship)": ("mr_ff_observer", [], (1e-3, 1.5e-3, 2e-3)),
}


def _point(scenario: str, sets: list[str]) -> dict:
    from ..config import load_config
    from ..outputs.runner import simulate_config

    config = load_config(scenario, None, sets)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        _, _, m = simulate_config(config)
    joints = m["joints"].values()
    return {"updates_per_s": m["controller_updates_per_s"],
            "max_error_rad": max(j["max_error_rad"] for j in joints),
            "rms_error_rad": max(j["rms_error_rad"] for j in joints),
            "schedule": m.get("schedule")}


def pareto_front(points) -> list[tuple[float, float]]:
    """The (updates/s, error) points no other point beats in both (fewer updates and smaller
    error), sorted by updates/s."""
    pts = sorted(points)
    front = []
    for u, e in pts:
        if not front or e < front[-1][1]:
            front.append((u, e))
    return front


def front_at(front, u: float) -> float:
    """The front's error at u updates/s, interpolated log-log (held flat beyond its ends); at one
    of its own points exactly that point's error (exp(log(e)) rounds: a schedule equal to a fixed
    period then compared as 1.0000000000000009 times the front, "above" it)."""
    for point_u, point_e in front:
        if u == point_u:
            return float(point_e)
    us, es = np.log([p[0] for p in front]), np.log([p[1] for p in front])
    return float(np.exp(np.interp(np.log(u), us, es)))


def run_pareto(progress=None) -> dict:
    """case → {"fixed": [{Ts, N, point}], "auto": [{tolerance, point}]} (progress.done per case)."""
    from ..config import load_config

    data = {}
    for case, (scenario, sets, tolerances) in CASES.items():
        candidates = load_config(scenario, None, sets).timing.candidates
        fixed = [dict(Ts=Ts, N=N, **_point(scenario, sets + [f"timing.Ts={Ts}", f"timing.N={N}"]))
                 for Ts, N in candidates]
        auto = [dict(tolerance=tol, **_point(scenario, sets + ['timing.schedule="auto"', f"timing.tolerance={tol}"]))
                for tol in tolerances]
        for key in ("max_error_rad", "rms_error_rad"):
            front = pareto_front([(p["updates_per_s"], p[key]) for p in fixed])
            for p in auto:
                p[f"{key}_over_front"] = p[key] / front_at(front, p["updates_per_s"])
        data[case] = {"scenario": scenario, "sets": sets, "fixed": fixed, "auto": auto}
        if progress is not None:
            progress.done(f"schedule Pareto: {case}")
    return data


def plot_pareto(data: dict):
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, NullFormatter

    fig, axes = plt.subplots(len(data), 2, figsize=(10, 4 * len(data)), squeeze=False)
    for row, (case, d) in enumerate(data.items()):
        for col, (key, label) in enumerate((("max_error_rad", "max |e|"), ("rms_error_rad", "rms e"))):
            ax = axes[row, col]
            fx = sorted((p["updates_per_s"], p[key], p["Ts"]) for p in d["fixed"])
            ax.plot([p[0] for p in fx], [p[1] for p in fx], "o-", color="C0", label="fixed period")
            for u, e, Ts in fx:
                ax.annotate(f"{Ts * 1e3:g} ms", (u, e), textcoords="offset points", xytext=(4, 4), fontsize=8)
            front = pareto_front([(p[0], p[1]) for p in fx])
            ax.plot([p[0] for p in front], [p[1] for p in front], "--", color="C0", alpha=0.4, lw=3,
                    label="fixed Pareto front")
            points: dict = {}   # schedules that coincide (the same updates and error) share one label
            for p in d["auto"]:
                points.setdefault((p["updates_per_s"], p[key]), []).append(p["tolerance"])
            for i, ((u, e), tolerances) in enumerate(points.items()):
                ax.plot(u, e, "s", color="C3", ms=8)
                ax.annotate("auto τ = " + ", ".join(f"{t:.2g}" for t in tolerances), (u, e),
                            textcoords="offset points", xytext=(-6, -13 - 4 * i), ha="right", fontsize=8,
                            color="C3")   # a little lower each: distinct points may be near
            ax.plot([], [], "s", color="C3", label="automatic schedule")
            ax.set_xscale("log")
            ax.set_yscale("log")
            # ticks at the fixed periods' update rates, as plain numbers (a log axis within about a
            # decade labels its minor ticks too, and they overlap)
            ax.set_xticks([u for u, _, _ in fx])
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.0f}"))
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.margins(x=0.12, y=0.12)   # room for the labels of the points at the edges
            ax.set_xlabel("controller updates per second")
            ax.set_ylabel(f"{label} over both joints [rad]")
            ax.set_title(case, fontsize=10)
            ax.grid(alpha=0.3, which="both")
            ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def pareto_section(out: Path, progress=None) -> str:
    """Run the cases, write ``schedule_pareto.png`` and ``schedule_pareto.json`` into ``out``,
    and return the report section (markdown)."""
    from ..outputs.output import json_text, prepare_output_dir

    out = prepare_output_dir(out)   # before the runs: an unwritable folder is refused at once
    data = run_pareto(progress)
    (out / "schedule_pareto.json").write_text(json_text(data))
    fig = plot_pareto(data)
    fig.savefig(out / "schedule_pareto.png", dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    lines = ["", "## The sampling schedule's trade-off (DESIGN §9)", "",
             "Tracking error (max and rms over both joints, from the true link angles) against controller "
             "updates per second (feedforward frames and sub-samples, observer and servo updates) for every "
             "fixed period of `timing.candidates` (N = 4) and for the automatic schedule "
             "(`timing.schedule = \"auto\"`) at three tolerances. \"vs front\": the schedule's error over the "
             "fixed periods' Pareto front interpolated log-log at its updates per second (≤ 1: on or below "
             "the front, a gain).", "", "![schedule Pareto](schedule_pareto.png)", ""]
    for case, d in data.items():
        lines += [f"**{case}** (`{d['scenario']}`" + "".join(f" --set {s}" for s in d["sets"]) + ")", "",
                  "| run | updates/s | max error [rad] | rms error [rad] | max vs front | rms vs front |",
                  "|---|---|---|---|---|---|"]
        for p in d["fixed"]:
            lines.append(f"| fixed {p['Ts'] * 1e3:g} ms | {p['updates_per_s']:.0f} | {p['max_error_rad']:.3g} | "
                         f"{p['rms_error_rad']:.3g} | | |")
        for p in d["auto"]:
            lines.append(f"| auto τ = {p['tolerance']:.2g} rad | {p['updates_per_s']:.0f} | {p['max_error_rad']:.3g} | "
                         f"{p['rms_error_rad']:.3g} | {p['max_error_rad_over_front']:.2f} | "
                         f"{p['rms_error_rad_over_front']:.2f} |")
        wins = [p for p in d["auto"] if p["max_error_rad_over_front"] <= 1]
        rms_wins = [p for p in d["auto"] if p["rms_error_rad_over_front"] <= 1]
        lines += ["", f"Max error: {len(wins)} of {len(d['auto'])} schedules on or below the fixed front; "
                  f"rms error: {len(rms_wins)} of {len(d['auto'])}.", ""]
    return "\n".join(lines) + "\n"
