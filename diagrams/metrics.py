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
