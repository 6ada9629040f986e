"""The flagship closed loop written again as a plain numpy loop: the benchmark's reference.

Not part of the product: ``multirate-arm bench`` times Drake's diagram against it (see
``bench.py``); it reuses the designed matrices and tables of ``build_scenario`` and
re-implements the plant (§1), the encoders, the observer (§6), the servo (§7) and the loop.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .runs import _median, drake_run, flagship_config

# --- the hand-written numpy baseline -----------------------------------------------------------
class NumpyBaseline:
    """The flagship closed loop as a plain numpy loop (same design objects, own simulation).

    Per T_s interval k (t_k = k T_s), in the order of the Drake diagram's events: the encoders
    quantize the true state at t_k (floor, as ``RotaryEncoders``); the observer corrects its
    prediction from the pre-event torque u(k−1) and known response w(k−1); the LQR integral
    adds T_s C_i (x̂(k−1) − x_r(k−1)); the feedforward releases u_f(k), x_r(k), w(k); the
    torque u(k) = sat(u_f(k) − K_x (x̂(k) − x_r(k)) − K_v v(k) − G_d d̂(k)) is held while RK4
    integrates the §1 plant over [t_k, t_k+1) in ``substeps`` equal steps (split at t_on).
    """

    def __init__(self, scenario):
        from multirate_arm.diagrams import config as cfg

        config = scenario.config
        diagram = scenario.diagram
        self.params = p = cfg.arm_parameters(config, "plant")
        nj = p.num_joints
        if nj != 2:
            raise ValueError("the numpy baseline implements the two-link arm of §1")
        self.nj = nj
        self.Ts, self.N = (config.timing.Ts, config.timing.N)
        # --- plant (§1, link side) ---
        self.Jm = p.Jm
        self.K, self.Dm, self.Dr, self.Dn = (p.vector(f) for f in ("k", "Dm", "Dr", "dn"))
        on = 1.0 if p.friction else 0.0
        self.DmC, self.DrC = on * p.vector("DmC"), on * p.vector("DrC")
        self.inv_eps = 1.0 / p.coulomb_velocity
        self.Mr1, self.Mr2, self.R = p.Mr1, p.Mr2, p.R
        g = 9.81 if p.gravity else 0.0
        m, lc, l1 = p.link_mass, p.link_com, p.link_length[0]
        self.g1, self.g2 = g * (m[0] * lc[0] + m[1] * l1), g * m[1] * lc[1]
        self.limit = np.asarray(p.torque_limit, dtype=float)
        d = config.disturbance
        self.d_step = np.asarray(d.torque)
        self.t_on = float(d.t_on)
        self.d_side = d.side
        # --- design objects from the built scenario ---
        from multirate_arm.diagrams.wiring.simulation import controller_system

        ff = controller_system(diagram, "multirate_feedforward")
        obs = controller_system(diagram, "disturbance_observer")
        lqr = controller_system(diagram, "lqr_servo")
        self.u_ff = ff.feedforward_table().reshape(-1, nj)           # u_f(k) per sub-sample k
        self.x_r = np.asarray(ff.x_r)
        self.known = np.asarray(ff.known_response)
        self.use_known = obs.HasInputPort("known_response")
        self.A_a, self.B_a, self.C_a, self.L = (np.asarray(getattr(obs, a)) for a in ("A_a", "B_a", "C_a", "L"))
        self.n = self.x_r.shape[1]
        self.K_x, self.K_v, self.C_i = np.asarray(lqr.K_x), np.asarray(lqr.K_v), np.asarray(lqr.C_i)
        self.G_d = None if lqr.G_d is None or not config.feedback.disturbance_compensation \
            else np.asarray(lqr.G_d)
        self.resolution = np.asarray(scenario.arm.encoders.resolution)   # [motor; link]
        measurement = config.feedback.measurement
        channels = {"motor": np.arange(nj), "link": nj + np.arange(nj), "both": np.arange(2 * nj)}[measurement]
        self.channels = channels
        self.meas_rows = np.concatenate([np.arange(nj), nj + np.arange(nj)])[channels]  # rows of x
        self.meas_res = self.resolution[channels]
        self.x0 = np.asarray(self.x_r[0], dtype=float).copy()
        self.xa0 = np.concatenate([self.x0, np.zeros(self.A_a.shape[0] - self.n)])
        self.t_final = config.sim.t_final

    # §1 plant: ẋ for x = [φ, q, φ', q'], link-side torque tau, disturbance (motor, link).
    def derivatives(self, x, tau, d_motor, d_link):
        phi, q, dphi, dq = x[0:2], x[2:4], x[4:6], x[6:8]
        spring = self.K * (phi - q) + self.Dn * (dphi - dq)
        ddphi = (tau - self.Dm * dphi - self.DmC * np.tanh(dphi * self.inv_eps) - spring + d_motor) / self.Jm
        c2, s2 = math.cos(q[1]), math.sin(q[1])
        dq1, dq2 = dq[0], dq[1]
        h = self.R * s2
        rhs = spring - self.Dr * dq - self.DrC * np.tanh(dq * self.inv_eps) + d_link
        r1 = rhs[0] + h * dq2 * (2.0 * dq1 + dq2)
        r2 = rhs[1] - h * dq1 * dq1
        if self.g1 or self.g2:
            c12 = math.cos(q[0] + q[1])
            r1 -= self.g1 * math.cos(q[0]) + self.g2 * c12
            r2 -= self.g2 * c12
        m11, m12, m22 = self.Mr1 + self.Mr2 + 2.0 * self.R * c2, self.Mr2 + self.R * c2, self.Mr2
        det = m11 * m22 - m12 * m12
        out = np.empty(8)
        out[0:4] = x[4:8]
        out[4:6] = ddphi
        out[6] = (m22 * r1 - m12 * r2) / det
        out[7] = (m11 * r2 - m12 * r1) / det
        return out

    def _disturbance(self, on: bool):
        z = np.zeros(self.nj)
        if not on or not self.d_step.any():
            return z, z
        return (self.d_step, z) if self.d_side == "motor" else (z, self.d_step)

    def _rk4(self, x, tau, dist, h, steps):
        f = self.derivatives
        dm, dl = dist
        for _ in range(steps):
            k1 = f(x, tau, dm, dl)
            k2 = f(x + 0.5 * h * k1, tau, dm, dl)
            k3 = f(x + 0.5 * h * k2, tau, dm, dl)
            k4 = f(x + h * k3, tau, dm, dl)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x

    def simulate(self, substeps: int, t_final: float | None = None) -> dict:
        """Run to t_final; returns {'t', 'x' (K+1, 8), 'u', 'x_hat', 'derivative_evaluations'}."""
        t_final = self.t_final if t_final is None else t_final
        Ts, n, nj = self.Ts, self.n, self.nj
        steps = int(round(t_final / Ts))
        if len(self.u_ff) < steps + 1 or len(self.x_r) < steps + 1:
            raise ValueError("the feedforward table is shorter than the run")
        A_a, B_a, C_a, L = self.A_a, self.B_a, self.C_a, self.L
        K_x, K_v, TC, G_d = self.K_x, self.K_v, Ts * self.C_i, self.G_d
        rows, res = self.meas_rows, self.meas_res
        lo, hi = -self.limit, self.limit
        saturate = bool(np.isfinite(self.limit).any())
        x = self.x0.copy()
        xa = self.xa0.copy()
        v = np.zeros(K_v.shape[1])
        # pre-event values at t = 0 (the discrete states' initial values)
        ref_prev, known_prev = self.x_r[0], self.known[0]
        u_prev = self.u_ff[0] - K_x @ (xa[:n] - ref_prev) - K_v @ v
        if G_d is not None:
            u_prev = u_prev - G_d @ xa[n:]
        X = np.empty((steps + 1, 8))
        U = np.empty((steps + 1, nj))
        XH = np.empty((steps + 1, xa.size))
        h = Ts / substeps
        evaluations = 0
        for k in range(steps + 1):
            t = k * Ts
            X[k] = x
            y = np.floor(x[rows] / res) * res                       # quantized encoders at t_k
            xp = A_a @ xa + B_a @ u_prev
            if self.use_known:
                xp[:n] += known_prev
            xa_new = xp + L @ (y - C_a @ xp)
            v = v + TC @ (xa[:n] - ref_prev)
            xa = xa_new
            ref, known_prev = self.x_r[k], self.known[k]
            u = self.u_ff[k] - K_x @ (xa[:n] - ref) - K_v @ v
            if G_d is not None:
                u = u - G_d @ xa[n:]
            if saturate:
                u = np.clip(u, lo, hi)
            U[k], XH[k] = u, xa
            u_prev, ref_prev = u, ref
            if k == steps:
                break
            t_next = (k + 1) * Ts
            if t < self.t_on < t_next - 1e-12 and self.d_step.any():   # step inside the interval
                first = max(1, int(round(substeps * (self.t_on - t) / Ts)))
                x = self._rk4(x, u, self._disturbance(False), (self.t_on - t) / first, first)
                rest = max(1, substeps - first)
                x = self._rk4(x, u, self._disturbance(True), (t_next - self.t_on) / rest, rest)
                evaluations += 4 * (first + rest)
            else:
                x = self._rk4(x, u, self._disturbance(t >= self.t_on - 1e-12), h, substeps)
                evaluations += 4 * substeps
        return {"t": np.arange(steps + 1) * Ts, "x": X, "u": U, "x_hat": XH,
                "derivative_evaluations": evaluations}


class ScalarBaseline(NumpyBaseline):
    """The same loop with the plant integrated in plain Python floats: ``scalar_derivatives`` is
    ``NumpyBaseline.derivatives`` written out per component (``math.tanh`` for ``np.tanh``) and
    RK4 runs on tuples, so the per-evaluation cost is Python arithmetic rather than numpy calls on
    2-vectors. The controller part per T_s is the numpy loop's."""

    def scalar_derivatives(self, x, tau, d_motor, d_link):
        phi1, phi2, q1, q2, dphi1, dphi2, dq1, dq2 = x
        k1, k2 = self._k
        dn1, dn2 = self._dn
        s1 = k1 * (phi1 - q1) + dn1 * (dphi1 - dq1)
        s2 = k2 * (phi2 - q2) + dn2 * (dphi2 - dq2)
        e = self.inv_eps
        (dm1, dm2), (dmc1, dmc2), (jm1, jm2) = self._Dm, self._DmC, self._Jm
        ddphi1 = (tau[0] - dm1 * dphi1 - dmc1 * math.tanh(dphi1 * e) - s1 + d_motor[0]) / jm1
        ddphi2 = (tau[1] - dm2 * dphi2 - dmc2 * math.tanh(dphi2 * e) - s2 + d_motor[1]) / jm2
        c2, sn2 = math.cos(q2), math.sin(q2)
        h = self.R * sn2
        (dr1, dr2), (drc1, drc2) = self._Dr, self._DrC
        r1 = s1 - dr1 * dq1 - drc1 * math.tanh(dq1 * e) + d_link[0] + h * dq2 * (2.0 * dq1 + dq2)
        r2 = s2 - dr2 * dq2 - drc2 * math.tanh(dq2 * e) + d_link[1] - h * dq1 * dq1
        if self.g1 or self.g2:
            c12 = math.cos(q1 + q2)
            r1 -= self.g1 * math.cos(q1) + self.g2 * c12
            r2 -= self.g2 * c12
        m11, m12, m22 = self.Mr1 + self.Mr2 + 2.0 * self.R * c2, self.Mr2 + self.R * c2, self.Mr2
        det = m11 * m22 - m12 * m12
        return (dphi1, dphi2, dq1, dq2, ddphi1, ddphi2, (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det)

    def __init__(self, scenario):
        super().__init__(scenario)
        self._k, self._dn, self._Dm, self._DmC, self._Jm, self._Dr, self._DrC = (
            tuple(float(v) for v in a) for a in (self.K, self.Dn, self.Dm, self.DmC, self.Jm, self.Dr, self.DrC))

    def _rk4(self, x, tau, dist, h, steps):
        f = self.scalar_derivatives
        tau = tuple(float(v) for v in tau)
        dm, dl = (tuple(float(v) for v in d) for d in dist)
        x = tuple(float(v) for v in x)
        half, sixth = 0.5 * h, h / 6.0
        for _ in range(steps):
            k1 = f(x, tau, dm, dl)
            k2 = f(tuple(a + half * b for a, b in zip(x, k1)), tau, dm, dl)
            k3 = f(tuple(a + half * b for a, b in zip(x, k2)), tau, dm, dl)
            k4 = f(tuple(a + h * b for a, b in zip(x, k3)), tau, dm, dl)
            x = tuple(a + sixth * (b + 2.0 * c + 2.0 * d + e) for a, b, c, d, e in zip(x, k1, k2, k3, k4))
        return np.array(x)


def dynamics_check(scenario, baseline: NumpyBaseline, samples: int = 5, seed: int = 1) -> float:
    """max |ẋ_numpy − ẋ_Drake| (link side) at random states, torques from the diagram."""
    diagram, arm = scenario.diagram, scenario.arm
    context = diagram.CreateDefaultContext()
    plant_context = arm.plant.GetMyMutableContextFromRoot(context)
    T = arm.indices.link_side_map()
    torque_port = arm.applied_torque if arm.applied_torque is not None else (
        diagram.GetSubsystemByName("fused_controller").GetOutputPort("command")
        if diagram.HasSubsystemNamed("fused_controller") else diagram.GetSubsystemByName("torque_sum").get_output_port())
    torque_context = torque_port.get_system().GetMyContextFromRoot(context)
    rng = np.random.default_rng(seed)
    worst = 0.0
    for _ in range(samples):
        x = np.concatenate([rng.uniform(-1, 1, 4), rng.uniform(-2, 2, 4)])
        arm.plant.SetPositionsAndVelocities(plant_context, arm.indices.drake_state(x))
        tau = torque_port.Eval(torque_context)
        dx_drake = T @ arm.plant.EvalTimeDerivatives(plant_context).CopyToVector()
        dx_numpy = baseline.derivatives(x, tau, *baseline._disturbance(False))
        worst = max(worst, float(np.max(np.abs(dx_drake - dx_numpy) / np.maximum(1.0, np.abs(dx_drake)))))
    return worst


def _departure(error: np.ndarray, t: np.ndarray, threshold: float = 1e-7):
    """First time the link-angle error exceeds ``threshold`` (an encoder count flipped), or None."""
    above = np.flatnonzero(error > threshold)
    return None if not above.size else float(t[above[0]])


FINE_ENCODERS = ["sensors.motor_ppr=4194304", "sensors.link_ppr=1073741824"]   # 2^22, 2^30: ~1e-8 rad
#: the loop this module writes again has one observer and one servo design throughout: the
#: flagship's rest design (feedback.at_rest) switched off on the Drake side for the comparison
SINGLE_DESIGN = ['feedback.at_rest="same"']


def measure_baseline(t_final: float, drake_columns: dict, drake_wall: float, candidates, reference_substeps,
                     repetitions: int, drake_cpu: float | None = None) -> dict:
    """Pick the RK4 substeps matching Drake's accuracy, time that baseline, compare trajectories.

    With the Table 1 encoders, any integration error that flips one encoder count (4.8e-6 rad)
    changes the closed loop's trajectory by counts during the move and by ~1e-4 rad later (the
    loop hunts around the goal in stick-slip): the error against a converged solution only
    says whether a count flipped. So the accuracy match is made with 500× finer encoders
    (``FINE_ENCODERS``, same design, same equations): Drake's run and each candidate against
    the baseline at ``reference_substeps`` (converged to ~1e-12 rad); the smallest candidate
    no less accurate than Drake is timed on the real configuration. The Table 1 figures
    (error, difference Drake − baseline, first flip) are reported as well.
    """
    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario

    drake_cpu = drake_wall if drake_cpu is None else drake_cpu

    def link_angles(columns):
        return np.column_stack([columns["q1"], columns["q2"]])

    # --- accuracy match with fine encoders ---
    fine_config = flagship_config(t_final, FINE_ENCODERS + SINGLE_DESIGN)
    fine_scenario, fine_result, _ = drake_run(fine_config)
    fine = NumpyBaseline(fine_scenario)
    q_ref = fine.simulate(reference_substeps, t_final)["x"][:, 2:4]
    q_fine = link_angles(fine_result.columns)
    n = min(len(q_fine), len(q_ref))
    drake_fine_error = float(np.abs(q_fine[:n] - q_ref[:n]).max())
    fine_errors, chosen = {}, None
    for s in candidates:
        fine_errors[str(s)] = float(np.abs(fine.simulate(s, t_final)["x"][:n, 2:4] - q_ref[:n]).max())
        if chosen is None and fine_errors[str(s)] <= drake_fine_error:
            chosen = s
    chosen = max(candidates) if chosen is None else chosen

    # --- the real configuration (Table 1 encoders) ---
    scenario = build_scenario(flagship_config(t_final, SINGLE_DESIGN))
    baseline = NumpyBaseline(scenario)
    reference = baseline.simulate(reference_substeps, t_final)
    t_ref, q_ref = reference["t"], reference["x"][:, 2:4]
    n = min(len(drake_columns["t"]), len(q_ref))
    t = t_ref[:n]
    move = t <= scenario.reference.t_end + 0.1
    q_drake = link_angles(drake_columns)[:n]
    e_drake = np.abs(q_drake - q_ref[:n]).max(axis=1)
    drake_error = float(e_drake[move].max())
    errors, whole, departures, sims, converged = {}, {}, {}, {}, None
    for s in candidates:
        sims[s] = sim = baseline.simulate(s, t_final)
        e = np.abs(sim["x"][:n, 2:4] - q_ref[:n]).max(axis=1)
        errors[str(s)], whole[str(s)], departures[str(s)] = float(e[move].max()), float(e.max()), _departure(e, t)
        if converged is None and whole[str(s)] < 1e-8:
            converged = s

    def timed(substeps, loop=baseline):
        """(median wall, walls, median CPU, the last run's result) of ``repetitions`` runs."""
        loop.simulate(substeps, min(t_final, 0.2))        # warm-up
        walls, cpus = [], []
        for _ in range(max(1, repetitions)):
            start, cpu = time.perf_counter(), time.process_time()
            run = loop.simulate(substeps, t_final)
            walls.append(time.perf_counter() - start)
            cpus.append(time.process_time() - cpu)
        return _median(walls), walls, _median(cpus), run

    wall, walls, cpu, _ = timed(chosen)
    scalar_wall, _, scalar_cpu, scalar_run = timed(chosen, ScalarBaseline(scenario))
    scalar_difference = float(np.abs(scalar_run["x"][:, 2:4] - sims[chosen]["x"][:, 2:4]).max())
    diff = np.abs(q_drake - sims[chosen]["x"][:n, 2:4])
    out = {"t_final_s": t_final, "method": "fixed-step RK4 inside each T_s (numpy)", "substeps_per_Ts": chosen,
           "reference_substeps_per_Ts": reference_substeps,
           "fine_encoders": FINE_ENCODERS,
           "fine_encoders_drake_link_angle_error_rad": drake_fine_error,
           "fine_encoders_link_angle_error_rad": fine_errors,
           "fine_encoders_drake_integrator_steps": fine_result.integrator_steps,
           "move_window_s": [0.0, float(t[move][-1])],
           "link_angle_error_vs_reference_rad": errors,
           "link_angle_error_vs_reference_whole_run_rad": whole,
           "first_encoder_flip_s": departures,
           "drake_link_angle_error_vs_reference_rad": drake_error,
           "drake_link_angle_error_vs_reference_whole_run_rad": float(e_drake.max()),
           "drake_first_encoder_flip_s": _departure(e_drake, t),
           "max_link_angle_difference_drake_vs_baseline_rad": float(diff[move].max()),
           "max_link_angle_difference_drake_vs_baseline_whole_run_rad": float(diff.max()),
           "rms_link_angle_difference_drake_vs_baseline_rad": float(np.sqrt(np.mean(diff ** 2))),
           "dynamics_max_relative_mismatch": dynamics_check(scenario, baseline),
           "wall_time_s": wall, "wall_times_s": walls, "realtime_factor": t_final / wall, "cpu_time_s": cpu,
           "derivative_evaluations": sims[chosen]["derivative_evaluations"],
           "drake_over_baseline_wall_time": drake_wall / wall,
           "drake_over_baseline_cpu_time": drake_cpu / cpu,
           "scalar_python": {"method": "the same loop, the plant's RK4 in Python floats (ScalarBaseline)",
                             "wall_time_s": scalar_wall, "cpu_time_s": scalar_cpu,
                             "realtime_factor": t_final / scalar_wall,
                             "drake_over_scalar_wall_time": drake_wall / scalar_wall,
                             "numpy_over_scalar_wall_time": wall / scalar_wall,
                             "max_link_angle_difference_vs_numpy_rad": scalar_difference}}
    if converged is not None and converged != chosen:
        cwall, _, ccpu, _ = timed(converged)
        out["converged"] = {"substeps_per_Ts": converged, "wall_time_s": cwall, "cpu_time_s": ccpu,
                            "drake_over_baseline_wall_time": drake_wall / cwall,
                            "drake_over_baseline_cpu_time": drake_cpu / ccpu}
    return out


