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

With a list of rows in ``timing.schedule`` the command shows that schedule instead, checked as
``simulate`` checks it (``wiring.scheduled.run_schedule``: a bad row is a one-line error, exit
status 2): its rows, controller updates per second and figure, with no predicted error (that is
the automatic design's; ``timing.schedule = "auto"`` or ``[]`` shows the automatic schedule).
"""

from __future__ import annotations

import numpy as np

from ..schema import ScenarioConfig
from ..config import default_folder


def add_arguments(p) -> None:
    from ..config import Once, add_config_arguments

    p.description = ("The automatic sampling schedule of a tracking scenario (timing.schedule = \"auto\", "
                     "DESIGN §9): the longest candidate period within timing.tolerance along the path. With "
                     "a list of [t, T_s, N] rows in timing.schedule it shows that schedule instead, checked as "
                     "simulate checks it (a bad row is a one-line error); --set 'timing.schedule=\"auto\"' "
                     "shows the automatic one.")
    add_config_arguments(p)
    p.add_argument("--out", metavar="DIR", action=Once, help="output folder (default: runs/SCENARIO_schedule)")


def updates_per_s(config: ScenarioConfig, schedule, candidates) -> tuple[dict, float]:
    """(controller updates/s of each fixed candidate (T_s, N), by name; of ``schedule``)."""
    from multirate_arm.systems.scheduling.sampling_schedule import Schedule, controller_updates

    feedback, t_final = config.feedback.kind != "none", config.sim.t_final
    fixed = {f"{Ts * 1e3:g} ms x {N}": controller_updates(Schedule.fixed(Ts, N), t_final, observer=feedback,
                                                         servo=feedback).per_second
             for Ts, N in candidates}
    return fixed, controller_updates(schedule, t_final, observer=feedback, servo=feedback).per_second


def design_schedule(config: ScenarioConfig):
    """(ScheduleDesign, trajectory, fixed-candidate updates/s, schedule updates/s) of a
    configuration: the design a run with ``timing.schedule = "auto"`` uses
    (``wiring.scheduled.automatic_design``)."""
    from ..wiring import controllers as ctl
    from ..wiring.scheduled import automatic_design

    model = ctl.controller_model(config)
    trajectory = ctl.make_trajectory(config)
    ctl.check_trajectory_fits(config, trajectory)
    design = automatic_design(config, model, trajectory)
    return (design, trajectory, *updates_per_s(config, design.schedule, design.candidates))


def given_schedule(config: ScenarioConfig):
    """(Schedule, trajectory) of ``timing.schedule``'s rows, checked as a run checks them
    (``wiring.scheduled.run_schedule``)."""
    from ..wiring import controllers as ctl
    from ..wiring.scheduled import run_schedule

    model = ctl.controller_model(config)
    trajectory = ctl.make_trajectory(config)
    ctl.check_trajectory_fits(config, trajectory)
    return run_schedule(config, model, trajectory), trajectory


def plot_schedule(design, trajectory, t_final: float, title: str):
    """Period against time above the path's speed and acceleration; ``design``: the
    ``ScheduleDesign``, or a ``Schedule`` (the one given in timing.schedule)."""
    import matplotlib.pyplot as plt

    sched = getattr(design, "schedule", design)
    t = np.linspace(0.0, t_final, 2001)
    _, qd, qdd = trajectory.evaluate(t, 2)
    fig, (a0, a1, a2) = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    starts = list(sched.start_times) + [t_final]
    periods = list(sched.sub_periods)
    a0.step(starts, [p * 1e3 for p in periods] + [periods[-1] * 1e3], where="post", color="C0", lw=2)
    a0.set_ylabel("sub-period $T_s$ [ms]")
    a0.set_yscale("log", base=2)
    ticks = sorted({c[0] * 1e3 for c in getattr(design, "candidates", ())} | {p * 1e3 for p in periods})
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
    given = bool(config.timing.schedule) and config.timing.schedule != "auto"
    if given:
        schedule, trajectory = given_schedule(config)        # before any folder is made
        fixed, auto = updates_per_s(config, schedule, config.timing.candidates)
        info = {"scenario": name, "source": "timing.schedule", "schedule": schedule.entries(),
                "controller_updates_per_s": auto, "fixed_controller_updates_per_s": fixed}
        title = f"{name}: the schedule given in timing.schedule (§9)"
    else:
        design, trajectory, fixed, auto = design_schedule(config)   # before any folder is made
        schedule = design.schedule
        info = {
            "scenario": name,
            "source": "automatic",
            "schedule": schedule.entries(),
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
        title = f"{name}: automatic schedule within {design.tolerance:.2g} rad (§9)"
    out = prepare_output_dir(target)
    check_output_names(out, "schedule")
    writer = ResultWriter(out, kind="schedule")
    writer.path("schedule.json").write_text(json_text(info))
    fig = plot_schedule(schedule if given else design, trajectory, config.sim.t_final, title)
    fig.savefig(writer.path("schedule.png"), dpi=110)
    writer.commit()
    if given:
        print("the schedule given in timing.schedule (timing.schedule = \"auto\" shows the automatic one):")
    for row in schedule.entries():
        print(f"from t = {row[0]:g} s: T_s = {row[1] * 1e3:g} ms, N = {row[2]}")
    print(f"{auto:.0f} controller updates/s; fixed: " + ", ".join(f"{k} {v:.0f}/s" for k, v in fixed.items()))
    if not given and not np.all(design.met):
        print(f"note: in {int(np.sum(~design.met))} window(s) no candidate meets timing.tolerance; "
              "the one with the smallest predicted error is taken")
    print(out / "schedule.json")
    print(out / "schedule.png")
    return 0
