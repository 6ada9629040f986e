"""``multirate-arm schedule``: the sampling period chosen along the path (DESIGN §9).

    multirate-arm schedule SCENARIO [--config FILE] [--set KEY=VALUE]... [--out DIR]

For the scenario's reference and its controllers' model, ``schedule_design.automatic_schedule``
predicts, per window of the path and per candidate (``timing.candidates``), the tracking error:
the PTC intersample deviation (Eq. 38's lifted outputs), and — with LQR feedback — the closed
loop's encoder-quantisation floor (a discrete Lyapunov equation), its response to the torque the
model may get wrong (``timing.model_error`` of M(q) q''_ref, ``timing.friction_error`` of the
Coulomb friction) and to the scenario's disturbance step; it picks the longest candidate within
``timing.tolerance``, segments at least ``timing.min_dwell`` long. The closed loop of the
prediction is the run's moving observer and LQR servo at each candidate T_s (the rest design and
its Kalman gains are not modelled). It is the schedule a run with ``timing.schedule = "auto"`` uses.

Writes ``schedule.json`` (the schedule as ``[[t, T_s, N], …]``, the predicted error per window
and candidate, controller updates per second against every fixed candidate) and
``schedule.png`` (period against time above the path's speed and acceleration).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..schema import ScenarioConfig
from ..config import default_folder


def add_arguments(p) -> None:
    from ..config import Once, add_config_arguments

    add_config_arguments(p)
    p.add_argument("--out", metavar="DIR", action=Once, help="output folder (default: runs/SCENARIO_schedule)")


def design_schedule(config: ScenarioConfig):
    """(ScheduleDesign, trajectory, fixed-candidate updates/s, schedule updates/s) of a
    configuration: the design a run with ``timing.schedule = "auto"`` uses
    (``wiring.scheduled.automatic_design``)."""
    from multirate_arm.systems.scheduling.sampling_schedule import Schedule, controller_updates

    from ..wiring import controllers as ctl
    from ..wiring.scheduled import automatic_design

    model = ctl.controller_model(config)
    trajectory = ctl.make_trajectory(config)
    ctl.check_trajectory_fits(config, trajectory)
    feedback = config.feedback.kind != "none"
    design = automatic_design(config, model, trajectory)
    t_final = config.sim.t_final
    fixed = {f"{Ts * 1e3:g} ms x {N}": controller_updates(Schedule.fixed(Ts, N), t_final, observer=feedback,
                                                         servo=feedback).per_second
             for Ts, N in design.candidates}
    auto = controller_updates(design.schedule, t_final, observer=feedback, servo=feedback).per_second
    return design, trajectory, fixed, auto


def plot_schedule(design, trajectory, t_final: float, title: str):
    import matplotlib.pyplot as plt

    sched = design.schedule
    t = np.linspace(0.0, t_final, 2001)
    _, qd, qdd = trajectory.evaluate(t, 2)
    fig, (a0, a1, a2) = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    starts = list(sched.start_times) + [t_final]
    periods = list(sched.sub_periods)
    a0.step(starts, [p * 1e3 for p in periods] + [periods[-1] * 1e3], where="post", color="C0", lw=2)
    a0.set_ylabel("sub-period $T_s$ [ms]")
    a0.set_yscale("log", base=2)
    ticks = sorted({c[0] * 1e3 for c in design.candidates})
    a0.set_yticks(ticks, [f"{v:g}" for v in ticks])
    a0.set_title(title, fontsize=10)
    for j in range(qd.shape[1]):
        a1.plot(t, np.abs(qd[:, j]), label=f"joint {j + 1}")
        a2.plot(t, np.abs(qdd[:, j]), label=f"joint {j + 1}")
    a1.set_ylabel("|q'_ref| [rad/s]")
    a2.set_ylabel("|q''_ref| [rad/s²]")
    a2.set_xlabel("t [s]")
    for ax in (a0, a1, a2):
        ax.grid(alpha=0.3)
    a1.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def command(args) -> int:
    from ..config import load_config, require_tracking
    from ..outputs.output import (ResultWriter, check_output_names, check_schedule_folder, json_text,
                                  prepare_output_dir)

    config = load_config(args.scenario, args.config, args.sets)
    name = config.scenario.name
    require_tracking(config, "schedule chooses the sampling period along a tracking scenario's reference")
    target = args.out or default_folder(name, suffix="_schedule")
    check_schedule_folder(target)
    design, trajectory, fixed, auto = design_schedule(config)   # before any folder is made
    out = prepare_output_dir(target)
    check_output_names(out, "schedule")
    writer = ResultWriter(out, kind="schedule")
    info = {
        "scenario": name,
        "schedule": design.schedule.entries(),
        "tolerance_rad": design.tolerance,
        "window_s": design.window,
        "candidates": [[Ts, N] for Ts, N in design.candidates],
        "window_starts_s": design.window_starts.tolist(),
        "predicted_max_error_rad": design.predicted.tolist(),
        "chosen_candidate": design.chosen.tolist(),
        "within_tolerance": bool(np.all(design.met)),
        "controller_updates_per_s": auto,
        "fixed_controller_updates_per_s": fixed,
    }
    writer.path("schedule.json").write_text(json_text(info))
    fig = plot_schedule(design, trajectory, config.sim.t_final,
                        f"{name}: automatic schedule within {design.tolerance:.2g} rad (§9)")
    fig.savefig(writer.path("schedule.png"), dpi=110)
    writer.commit()
    for row in design.schedule.entries():
        print(f"from t = {row[0]:g} s: T_s = {row[1] * 1e3:g} ms, N = {row[2]}")
    print(f"{auto:.0f} controller updates/s; fixed: " + ", ".join(f"{k} {v:.0f}/s" for k, v in fixed.items()))
    if not np.all(design.met):
        print(f"note: in {int(np.sum(~design.met))} window(s) no candidate meets timing.tolerance; "
              "the one with the smallest predicted error is taken")
    print(out / "schedule.json")
    print(out / "schedule.png")
    return 0
