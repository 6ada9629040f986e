"""Run metrics (DESIGN §8), computed from the logged true plant state, never from estimates."""

from __future__ import annotations

import numpy as np


def joint_count(columns: dict) -> int:
    return sum(1 for name in columns if name.startswith("q") and name[1:].isdigit())


def open_loop_metrics(columns: dict) -> dict:
    nj = joint_count(columns)
    joints = {}
    for i in range(1, nj + 1):
        q, tau = columns[f"q{i}"], columns[f"tau{i}"]
        joints[f"joint{i}"] = {
            "final_angle_rad": float(q[-1]),
            "max_abs_angle_rad": float(np.max(np.abs(q))),
            "final_velocity_rad_s": float(columns[f"dq{i}"][-1]),
            "max_abs_deflection_rad": float(np.max(np.abs(q - columns[f"phi{i}"]))),
            "peak_torque_Nm": float(np.max(np.abs(tau))),
            "rms_torque_Nm": float(np.sqrt(np.mean(tau ** 2))),
        }
    return joints


def run_metrics(result) -> dict:
    return {
        "wall_time_s": result.wall_time_s,
        "realtime_factor": result.t_final / result.wall_time_s if result.wall_time_s > 0 else float("inf"),
        "integrator_steps": result.integrator_steps,
        "derivative_evaluations": result.derivative_evaluations,
    }


def tracking_metrics(columns: dict, frame_period: float, link_resolution: float,
                     disturbance_t_on: float | None = None, move_window=None, frame_times=None) -> dict:
    """Per-joint tracking figures of DESIGN §8, from the true link angles and q_d.

    e = q_d − q at every logged instant (the log may be finer than T_s); ``max_error_frames_rad``
    uses only the frame instants i T_l; counts are link-encoder counts (``link_resolution`` rad).
    ``recovery_time_s`` (with ``disturbance_t_on``): time after the step until |e| stays below
    10 counts for the rest of the run (0 if it never exceeds, None if it has not recovered).
    ``frame_times`` (a sampling schedule, §9): the frame instants [s] instead of the i T_l grid.
    """
    t = columns["t"]
    nj = joint_count(columns)
    if frame_times is None:
        frames = np.abs(t / frame_period - np.round(t / frame_period)) < 1e-6
    else:
        frame_times = np.asarray(frame_times, dtype=float)
        near = np.clip(np.searchsorted(frame_times, t), 1, max(len(frame_times) - 1, 1))
        gap = np.minimum(np.abs(t - frame_times[near - 1]), np.abs(t - frame_times[np.minimum(near, len(frame_times) - 1)]))
        frames = gap < 1e-9
    joints = {}
    for i in range(1, nj + 1):
        e = columns[f"q{i}_ref"] - columns[f"q{i}"]
        tau = columns[f"tau{i}"]
        j = {
            "rms_error_rad": float(np.sqrt(np.mean(e ** 2))),
            "max_error_rad": float(np.max(np.abs(e))),
            "max_error_frames_rad": float(np.max(np.abs(e[frames]))),
            "final_error_rad": float(e[-1]),
            "max_error_counts": float(np.max(np.abs(e)) / link_resolution),
            "rms_error_counts": float(np.sqrt(np.mean(e ** 2)) / link_resolution),
            "peak_torque_Nm": float(np.max(np.abs(tau))),
            "rms_torque_Nm": float(np.sqrt(np.mean(tau ** 2))),
        }
        if move_window is not None:
            during = (t >= move_window[0]) & (t <= move_window[1])
            if np.any(during):
                j["rms_error_move_rad"] = float(np.sqrt(np.mean(e[during] ** 2)))
                j["max_error_move_rad"] = float(np.max(np.abs(e[during])))
        if f"q{i}_hat" in columns:
            j["max_estimation_error_rad"] = float(np.max(np.abs(columns[f"q{i}_hat"] - columns[f"q{i}"])))
        if disturbance_t_on is not None:
            j["recovery_time_s"] = recovery_time(t, e, disturbance_t_on, RECOVERY_COUNTS * link_resolution)
        joints[f"joint{i}"] = j
    return joints


#: the recovery time is measured until |e| stays within this many link-encoder counts (DESIGN §8.2)
RECOVERY_COUNTS = 10


def seconds(value) -> float:
    """A time figure (an instant, or a difference of two) to the picosecond: 0.208, not the
    0.20799999999999996 that 0.708 − 0.5 leaves in binary (the log's instants are sample times)."""
    return round(float(value), 12)


def recovery_time(t, e, t_on: float, threshold: float):
    """Time after ``t_on`` from which |e| stays below ``threshold`` to the end of the log (0 if it
    never reaches it, None if it is still above it at the end)."""
    after = t >= t_on
    above = np.flatnonzero(after & ~(np.abs(e) < threshold))   # NaN (a diverged log) counts as above
    if above.size == 0:
        return 0.0
    last = above[-1]
    if last == len(t) - 1:
        return None  # still above the threshold at the end of the run
    return seconds(t[last + 1] - t_on)


#: the at-rest window starts this long after the reference stops (the issue's criterion: max |e|
#: from 0.3 s after the move, the feedback torque's spread from 0.4 s)
REST_ERROR_AFTER_S, REST_TORQUE_AFTER_S = 0.3, 0.4
#: at rest (DESIGN §8.2): |e| within this many link counts (of 0, or of the stiffness-error floor)
#: and a feedback torque spread below REST_TORQUE_STD_NM
REST_COUNTS, REST_TORQUE_STD_NM = 10, 2.0


def rest_metrics(columns: dict, move_end: float, stiffness_ratio, link_resolution: float | None = None) -> dict:
    """Per joint, after the reference stops at ``move_end`` (DESIGN §8.2): ``rest_max_error_rad``
    (max |e| from move_end + 0.3 s), ``rest_feedback_torque_std_Nm`` (std u_fb from move_end +
    0.4 s), and the floor a motor-encoder observer cannot get under when its model's stiffness
    is wrong: it reads the link as φ − τ_s/k_model while the link sits at φ − τ_s/k, so at rest
    e → δ (1 − k/k_model), δ = φ − q the gear's deflection (``rest_stiffness_error_floor_rad``, the
    mean over the window; ``stiffness_ratio`` = k/k_model per joint), and max |e − floor|
    (``rest_max_error_from_floor_rad``). With ``link_resolution``, and a reference that moves, also
    how long after the move |e| and |e − floor| take to stay within ``RECOVERY_COUNTS`` counts
    (``recovery_time`` from move_end: ``rest_settling_time_s``, ``rest_settling_time_from_floor_s``).
    Empty when the run ends less than 0.4 s after the move."""
    t = columns["t"]
    window, torque_window = t >= move_end + REST_ERROR_AFTER_S, t >= move_end + REST_TORQUE_AFTER_S
    if not np.any(torque_window) or "ufb1" not in columns:
        return {}
    out = {}
    # a reference that does not move (disturbance_rejection) has no move to settle after
    moved = any(np.ptp(columns[f"q{i}_ref"]) > 0 for i in range(1, joint_count(columns) + 1))
    for i in range(1, joint_count(columns) + 1):
        e = (columns[f"q{i}_ref"] - columns[f"q{i}"])[window]
        # + 0.0: an exact model (k/k_model = 1) gives a floor of 0.0, not -0.0
        floor = float(np.mean((columns[f"phi{i}"] - columns[f"q{i}"])[window]) * (1 - stiffness_ratio[i - 1])) + 0.0
        out[f"joint{i}"] = {"rest_max_error_rad": float(np.max(np.abs(e))),
                            "rest_feedback_torque_std_Nm": float(np.std(columns[f"ufb{i}"][torque_window])),
                            "rest_stiffness_error_floor_rad": floor,
                            "rest_max_error_from_floor_rad": float(np.max(np.abs(e - floor)))}
        if link_resolution is not None and moved:
            full, band = columns[f"q{i}_ref"] - columns[f"q{i}"], RECOVERY_COUNTS * link_resolution
            out[f"joint{i}"]["rest_settling_time_s"] = recovery_time(t, full, move_end, band)
            out[f"joint{i}"]["rest_settling_time_from_floor_s"] = recovery_time(t, full - floor, move_end, band)
    return out

