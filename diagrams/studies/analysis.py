"""``multirate-arm analyze``: linear analysis of a scenario's observer + feedback loop (DESIGN §3, §6, §7).

    multirate-arm analyze SCENARIO [--config FILE] [--set KEY=VALUE]... [--out DIR]

The scenario is built exactly as ``simulate`` builds it; the analysis reads the design
matrices of the built ``disturbance_observer`` (A_a, B_a, C_a, L) and ``lqr_servo`` (K_x,
K_v, C_i, G_d) — or linearizes the built ``passivity_controller`` at rest at sim.q0 — as the
run uses them (``controllers.loop_compensators``, the same compensators as the certificates in
metrics.json) and closes them around the linear model of the *plant* at model.q_star, ZOH at
T_s (``systems/models/loop_analysis.py`` has the equations; metrics.json's certificates are the
worst over the postures where the reference rests, DESIGN §7.3, so on an arm whose inertia
changes along the move they can differ from these). Two plants:

* ``free``  — the linear model's viscous dampings (the arm moving), with the moving design;
* ``stuck`` — dampings D + DC/ε: the slope of the smoothed Coulomb friction at zero velocity,
  how the arm at rest behaves (only with plant.friction), with the design the run uses at rest
  (``feedback.at_rest``, ``observer.friction_at_rest``).

Written to DIR (all or nothing): ``analysis.json`` (poles, spectral radii, margins with their
crossover frequencies, the design period), ``poles.png``, ``sensitivity.png`` (singular values
of S and T up to Nyquist), ``loop_gain.png`` (each channel's loop with the others closed). A
plant whose closed loop is unstable (ρ ≥ 1) has no stability margins: none are given for it
(``channel_margins`` and ``disk_margin`` null, ``margins_note`` says why), printed or drawn.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.models.loop_analysis import spectral_radius as la_spectral_radius

from .. import config as cfg
from ..schema import ScenarioConfig
from ..wiring.simulation import controller_system

#: feedback kinds analyze linearizes
ANALYZED = ("lqr", "passivity")

#: what each analysed plant is, for the figures (metrics.json's closed_loop_spectral_radius_stuck
#: of a rest design is the worst over the held arms, REST_SLOPES of the slope; the stuck arm here
#: is the full slope)
PLANTS = {"free": "free arm (viscous dampings)", "stuck": "stuck arm (full Coulomb slope DC/ε)"}
#: the curves of each plant; the partly held arms (§7.3) take the others in turn
LINE_STYLES = {"free": "-", "stuck": "--"}
PARTLY_HELD_LINE_STYLES = (":", "-.", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 3)), (0, (8, 2)))
#: a figure keeps its legends inside the axes up to this many entries each, else one under them
LEGEND_INSIDE = 10


def line_style(analyses: dict, name: str):
    """The curves' style of plant ``name`` among ``analyses``: the free and the stuck arm's fixed,
    each partly held arm's its own."""
    if name in LINE_STYLES:
        return LINE_STYLES[name]
    others = [n for n in analyses if n not in LINE_STYLES]
    return PARTLY_HELD_LINE_STYLES[others.index(name) % len(PARTLY_HELD_LINE_STYLES)]


def place_legends(fig, placements, footnote: float = 0.0) -> float:
    """Each (axes, legend keywords) of ``placements`` gets its legend inside it; where one of them
    would hold more than LEGEND_INSIDE entries (many partly held arms, an n-joint arm's staggered
    move) one legend of all their entries for the figure instead, under the axes and above a
    ``footnote`` of that many inches, in columns, the figure taller by its height. Returns the
    inches it takes."""
    entries, most = {}, 0
    for ax, _ in placements:
        handles, labels = ax.get_legend_handles_labels()
        most = max(most, len(labels))
        for handle, label in zip(handles, labels):
            entries.setdefault(label, handle)
    if most <= LEGEND_INSIDE:
        for ax, keywords in placements:
            ax.legend(**keywords)
        return 0.0
    columns = 2 if len(entries) <= 40 else 3
    below = 0.14 * math.ceil(len(entries) / columns) + 0.15
    width, height = fig.get_size_inches()
    fig.set_size_inches(width, height + below)
    fig.legend(list(entries.values()), list(entries), loc="lower center", ncol=columns, fontsize=6.5,
               bbox_to_anchor=(0.5, footnote / (height + below)))
    return below


#: the printout's and analysis.json's word for an unstable plant in place of its margins
NO_MARGINS = ("no stability margins: the closed loop is unstable (ρ ≥ 1), so there is no stable loop whose "
              "distance to instability a margin would measure")


def add_arguments(p) -> None:
    from ..config import Once, add_config_arguments

    add_config_arguments(p)
    p.add_argument("--out", metavar="DIR", action=Once, help="output folder (default: runs/NAME, NAME the run's scenario.name: the scenario's name or a file's stem)")


def _complex_list(values) -> list:
    return [[float(np.real(v)), float(np.imag(v))] for v in values]


def _finite(x):
    return None if x is None or not math.isfinite(x) else float(x)


def _json_safe(d: dict) -> dict:
    """Infinite figures (a disk margin α ≥ 1 tolerates any gain increase) as null in the JSON."""
    return {k: [_finite(x) for x in v] if isinstance(v, list) else _finite(v) for k, v in d.items()}


def loop_systems(config: ScenarioConfig, scenario=None):
    """(scenario, feedback facts, {plant name: (sampled plant, compensator)}) of a scenario's
    observer + feedback loop: the compensators the run uses (``controllers.loop_compensators``:
    the moving design on the free plant, the rest design, if any, on the stuck plant; and per
    partly held pattern, §7.3, the arm with those joints stuck and the others free, closed with
    its partly held design, or the moving one where none certified)."""
    from multirate_arm.systems.models import loop_analysis as la
    from multirate_arm.systems.models.linear_model import linear_model
    from multirate_arm.systems.models.loop_certificates import compensator_matrices, stuck_parameters

    from ..wiring import controllers as ctl
    from ..wiring.scenario_builders import build_scenario

    kind = config.feedback.kind
    if kind not in ANALYZED:
        raise UserInputError(f"feedback.kind = {kind!r}: analyze covers a feedback loop around the observer "
                             f"(allowed: {', '.join(repr(k) for k in ANALYZED)})")
    cfg.require_tracking(config, "analyze covers a feedback loop around the observer")
    if config.timing.schedule:
        rows = config.timing.schedule if isinstance(config.timing.schedule, str) else [list(r) for r in config.timing.schedule]
        raise UserInputError(f"timing.schedule = {rows!r}: analyze covers the loop at one sampling "
                             "period (a scheduled run switches between several); analyze each with "
                             "--set timing.schedule=[] --set timing.Ts=PERIOD")
    scenario = scenario or build_scenario(config)
    observer = controller_system(scenario.diagram, "disturbance_observer")
    feedback = controller_system(scenario.diagram, "lqr_servo" if kind == "lqr" else "passivity_controller")
    moving, rest = ctl.loop_compensators(config, ctl.controller_model(config), observer, feedback, kind)
    n = observer.design.num_states
    Ts = observer.period
    C_meas = observer.C_a[:, :n]
    fb = {"kind": kind, "G_d": getattr(feedback, "G_d", None), "period": Ts}
    if kind == "lqr":
        fb["design_poles"] = feedback.design.closed_loop_poles
    else:
        fb["linearized_at_q"] = list(config.sim.q0)

    def compensator(c):
        return la.StateSpace(*compensator_matrices(c, n), Ts)

    params = cfg.arm_parameters(config, "plant")
    q_star = list(config.model.q_star)
    free = linear_model(params, q_star)
    loops = {"free": (la.sampled_plant(free.A, free.B, C_meas, Ts), compensator(moving))}
    if params.friction:
        stuck = linear_model(stuck_parameters(params), q_star)
        loops["stuck"] = (la.sampled_plant(stuck.A, stuck.B, C_meas, Ts), compensator(rest or moving))
    # which design each plant is closed with (the run's: the rest design runs where the arm is held)
    fb["designs"] = {"free": "moving", "stuck": "rest" if rest is not None else "moving"}
    held_designs = scenario.rest
    if params.friction and held_designs is not None:
        partly = ctl.partly_held_compensators(config, observer, feedback, kind, held_designs, moving)
        eps = params.coulomb_velocity
        for held, comp, design in ([(h, c, "partly held") for h, c in partly]
                                   + [(np.array(p), moving, "moving") for p in held_designs.uncovered]):
            name = f"joint{'s' if held.sum() > 1 else ''} {ctl._joint_list(held)} stuck"
            arm = linear_model(params.replace(Dm=tuple(params.vector("Dm") + held * params.vector("DmC") / eps),
                                              Dr=tuple(params.vector("Dr") + held * params.vector("DrC") / eps)), q_star)
            loops[name] = (la.sampled_plant(arm.A, arm.B, C_meas, Ts), compensator(comp))
            fb["designs"][name] = design
    return scenario, fb, loops


def _margins_json(margins: dict) -> dict:
    hz = 1 / (2 * math.pi)
    out = {
        "gain_margin": _finite(margins["gain_margin"]),
        "gain_margin_dB": _finite(margins["gain_margin_dB"]),
        "phase_crossover_hz": None if margins["phase_crossover_rad_s"] is None else margins["phase_crossover_rad_s"] * hz,
        "phase_margin_deg": margins["phase_margin_deg"],
        "gain_crossover_hz": None if margins["gain_crossover_rad_s"] is None else margins["gain_crossover_rad_s"] * hz,
        "gain_margin_upper": _finite(margins["gain_margin_upper"]),
        "gain_margin_lower": _finite(margins["gain_margin_lower"]),
        "phase_crossovers_hz": [c["omega_rad_s"] * hz for c in margins["phase_crossovers"]],
        "gain_crossovers_hz": [c["omega_rad_s"] * hz for c in margins["gain_crossovers"]],
    }
    return out


def analyze_config(config: ScenarioConfig, scenario=None) -> tuple[dict, dict]:
    """(analysis.json content, {plant name: LoopAnalysis}) of a configuration."""
    from multirate_arm.systems.models import loop_analysis as la

    scenario, fb, loops = loop_systems(config, scenario)
    observer = controller_system(scenario.diagram, "disturbance_observer")
    Ts = observer.period
    results, analyses = {}, {}
    hz = 1 / (2 * math.pi)
    for name, (plant, comp) in loops.items():
        a = la.analyze_loop(plant, comp)
        analyses[name] = a
        poles, kappa = la.eigenvalues_and_conditions(a.A_cl)
        radius = float(np.max(np.abs(poles)))
        s_max = np.linalg.svd(a.S, compute_uv=False)[:, 0]
        t_max = np.linalg.svd(a.T, compute_uv=False)[:, 0]
        ks, kt = int(np.argmax(s_max)), int(np.argmax(t_max))
        stable = radius < 1
        results[name] = {
            "design": fb["designs"][name],
            "closed_loop_poles": _complex_list(poles),
            # κ_i = 1/|y_iᴴ x_i| (unit left/right eigenvectors): pole i is known to about κ_i·ε·‖A_cl‖
            "closed_loop_pole_condition": kappa.tolist(),
            "spectral_radius": radius,
            "stable": stable,
            "margins_apply": stable,
            "compensator_poles": _complex_list(comp.poles),
            "compensator_spectral_radius": la.spectral_radius(comp.A),
            "channel_margins": [{"channel": i + 1, **_margins_json(m)} for i, m in enumerate(a.channel_margins)]
            if stable else None,
            "disk_margin": {"alpha": a.disk_margin, "frequency_hz": a.disk_margin_omega * hz,
                            **_json_safe(la.disk_margin_bounds(a.disk_margin))} if stable else None,
            "peak_sensitivity_dB": 20 * math.log10(s_max[ks]), "peak_sensitivity_hz": float(a.omega[ks] * hz),
            "peak_complementary_sensitivity_dB": 20 * math.log10(t_max[kt]),
            "peak_complementary_sensitivity_hz": float(a.omega[kt] * hz),
        }
        if not stable:
            results[name]["margins_note"] = NO_MARGINS
    info = {
        "scenario": config.scenario.name,
        "period_s": Ts,
        "nyquist_hz": 1 / (2 * Ts),
        "measurement": observer.design.measurement,
        "observer_disturbance_model": observer.design.disturbance,
        "feedback": fb["kind"],
        "disturbance_compensation": fb["G_d"] is not None,
        "plant_linearized_at_q": list(config.model.q_star),
        "loop_broken_at": "plant input",
        "observer_error_poles": _complex_list(np.linalg.eigvals(observer.design.error_dynamics)),
        "plants": results,
    }
    if "design_poles" in fb:
        info["lqr_design_poles"] = _complex_list(fb["design_poles"])
    if "linearized_at_q" in fb:
        info["feedback_linearized_at_q"] = fb["linearized_at_q"]
    # metrics.json's certificates are the worst over the rest postures (DESIGN §7.3); this analysis
    # is at model.q_star: both are given
    for key in ("certificate_postures_rad", "certificate_worst_posture_rad"):
        if key in scenario.facts:
            info[key] = scenario.facts[key]
    info["certificates"] = {k: v for k, v in scenario.facts.items() if "spectral_radius" in k}
    return info, analyses


def _plot_poles(analyses: dict, title: str):
    import matplotlib.pyplot as plt

    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(11, 5))
    theta = np.linspace(0, 2 * np.pi, 400)
    styles = {"free": ("x", "C0"), "stuck": ("+", "C3")}
    others = [n for n in analyses if n not in styles]   # the partly held arms, markers and colours in turn
    styles.update({name: ("sd^v<>"[k % 6], f"C{4 + k % 6}") for k, name in enumerate(others)})
    first = next(iter(analyses.values()))
    rest_design = "stuck" in analyses and not np.allclose(analyses["stuck"].compensator.A, first.compensator.A)
    for a_ in (ax, zoom):
        a_.plot(np.cos(theta), np.sin(theta), color="k", lw=0.8, label="unit circle")
        c = first.compensator.poles
        a_.plot(c.real, c.imag, "o", mfc="none", color="C2",
                label="compensator's own poles" + (" (the moving design)" if rest_design else ""))
        for name, a in analyses.items():
            p = a.closed_loop_poles
            marker, color = styles[name]
            rho = np.max(np.abs(p))
            a_.plot(p.real, p.imag, marker, color=color, ms=8,
                    label=f"closed loop, {PLANTS.get(name, name + ' plant')} (ρ = {rho:.4f}"
                          f"{'' if rho < 1 else ', UNSTABLE'})")
        a_.set_aspect("equal")
        a_.grid(alpha=0.3)
        a_.set_xlabel("Re z")
        a_.set_ylabel("Im z")
    drawn = [first.compensator.A]
    if rest_design:
        c = analyses["stuck"].compensator.poles
        ax.plot(c.real, c.imag, "s", mfc="none", color="C1", label="compensator at rest")
        drawn.append(analyses["stuck"].compensator.A)
    for name, a in analyses.items():   # a partly held arm's own design (§7.3): its compensator too
        A = a.compensator.A
        if name in ("free", "stuck") or any(B.shape == A.shape and np.allclose(B, A) for B in drawn):
            continue
        marker, color = styles[name]
        c = a.compensator.poles
        ax.plot(c.real, c.imag, marker, mfc="none", color=color, ms=6,
                label=f"compensator of the {PLANTS.get(name, name + ' plant')}'s design")
        drawn.append(A)
    ax.set_title("poles (z-plane)")
    footnote = 0.3 if "stuck" in analyses else 0.0     # inches of the note at the bottom
    below = place_legends(fig, [(ax, dict(loc="lower left", fontsize=7))], footnote)
    zoom.set_xlim(0.6, 1.1)
    zoom.set_ylim(-0.3, 0.3)
    zoom.set_title("near z = 1")
    fig.suptitle(title, fontsize=10)
    if "stuck" in analyses:
        from ..wiring.controllers import REST_SLOPES

        fig.text(0.5, 0.01, "stuck arm: dampings D + DC/ε, the full slope of the smoothed Coulomb friction at rest; "
                 "metrics.json's closed_loop_spectral_radius_stuck (and _partly_held) may be the worst over several "
                 f"held arms\n(slopes {', '.join(f'{s:g}' for s in REST_SLOPES)} × DC/ε on the held joints) and then "
                 "exceed this figure's ρ",
                 ha="center", va="bottom", fontsize=7)
    fig.tight_layout(rect=(0, (footnote + below) / fig.get_size_inches()[1], 1, 1))
    return fig


def _plot_sensitivity(analyses: dict, title: str, Ts: float):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, which, label in ((axes[0], "S", "output sensitivity S"), (axes[1], "T", "complementary sensitivity T")):
        for name, a in analyses.items():
            sv = np.linalg.svd(getattr(a, which), compute_uv=False)
            if which == "T":   # rank T ≤ m inputs < p outputs when both encoders are measured
                sv = sv[:, :a.L_in.shape[-1]]
            f = a.omega / (2 * np.pi)
            ls = line_style(analyses, name)
            plant = f"{name} plant" + ("" if la_spectral_radius(a.A_cl) < 1 else " (closed loop unstable)")
            # linestyle=: a dash tuple is not a format string (the third partly held arm's raised)
            ax.semilogx(f, 20 * np.log10(sv[:, 0]), linestyle=ls, color="C0", label=f"σ_max, {plant}")
            ax.semilogx(f, 20 * np.log10(sv[:, -1]), linestyle=ls, color="C1", label=f"σ_min, {plant}")
        ax.axvline(1 / (2 * Ts), color="k", lw=0.8, ls=":", label="Nyquist 1/(2 T_s)")
        ax.axhline(0, color="k", lw=0.5)
        ax.set_title(label)
        ax.set_xlabel("frequency [Hz]")
        ax.grid(alpha=0.3, which="both")
    below = place_legends(fig, [(axes[0], dict(fontsize=7, loc="lower right")),
                                (axes[1], dict(fontsize=7, loc="lower left"))])
    axes[0].set_ylabel("singular values [dB]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, below / fig.get_size_inches()[1], 1, 1))
    return fig


def phase_deg(loop) -> np.ndarray:
    """∠ l in degrees along the frequency grid: unwrapped, and shifted by a whole number of turns
    to start in (−360°, 0], where the −180° crossings (the phase crossovers) are read."""
    phase = np.degrees(np.unwrap(np.angle(loop)))
    return phase - 360.0 * np.ceil(phase[0] / 360.0 - 1e-9)


def _plot_loop_gain(analyses: dict, title: str, Ts: float):
    import matplotlib.pyplot as plt

    from multirate_arm.systems.models.loop_analysis import channel_loops

    fig, (mag, phase) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    low, high = -180.0, -180.0
    for name, a in analyses.items():
        loops = channel_loops(a.L_in)
        f = a.omega / (2 * np.pi)
        stable = la_spectral_radius(a.A_cl) < 1
        for i in range(loops.shape[1]):
            ls = line_style(analyses, name)
            mag.semilogx(f, 20 * np.log10(np.abs(loops[:, i])), linestyle=ls, color=f"C{i}",
                         label=f"channel {i + 1}, {name} plant" + ("" if stable else " (closed loop unstable: no margins)"))
            angle = phase_deg(loops[:, i])
            low, high = min(low, angle.min()), max(high, angle.max())
            phase.semilogx(f, angle, linestyle=ls, color=f"C{i}")
            m = a.channel_margins[i]
            if name == "free" and stable:     # every crossover of 0 dB; the phase margin's is the filled one
                for c in m["gain_crossovers"]:
                    filled = c["omega_rad_s"] == m["gain_crossover_rad_s"]
                    mag.plot(c["omega_rad_s"] / (2 * np.pi), 0, "o", color=f"C{i}", mfc=None if filled else "none")
    mag.axhline(0, color="k", lw=0.6, label="0 dB (gain crossovers)")
    for k, level in enumerate(np.arange(180.0 * (2 * np.ceil((low + 180) / 360) - 1), high + 1e-9, 360.0)):
        phase.axhline(level, color="k", lw=0.6, ls="--", label="−180° + k·360° (phase crossovers)" if k == 0 else None)
    mag.set_ylabel("|l_i| [dB]")
    mag.set_title("loop gain broken at plant input i, other loops closed (dots: the free arm's gain crossovers;\n"
                  "filled: the one its phase margin is taken at)", fontsize=9)
    phase.set_ylabel("∠ l_i [deg] (from (−360°, 0])")
    phase.set_xlabel("frequency [Hz]")
    for ax in (mag, phase):
        ax.axvline(1 / (2 * Ts), color="k", lw=0.8, ls=":", label="Nyquist 1/(2 T_s)" if ax is mag else None)
        ax.grid(alpha=0.3, which="both")
    below = place_legends(fig, [(mag, dict(fontsize=7)), (phase, dict(fontsize=7, loc="lower left"))])
    fig.suptitle(title, fontsize=10)
    fig.tight_layout(rect=(0, below / fig.get_size_inches()[1], 1, 1))
    return fig


def write_analysis(config: ScenarioConfig, out: Path) -> tuple[list[Path], dict]:
    """Analyze ``config`` and write analysis.json and the figures into ``out`` (all or nothing)."""
    from ..outputs.output import ResultWriter, check_run_folder, json_text, prepare_output_dir
    from ..outputs.runner import deferred_warnings

    check_run_folder(out, config, kind="analyze")
    with deferred_warnings():
        info, analyses = analyze_config(config)
    out = prepare_output_dir(out)
    writer = ResultWriter(out, kind="analyze")
    try:
        writer.path("analysis.json").write_text(json_text(info))
        from ..outputs.output import holds_run

        if not holds_run(out):   # the configuration analysed (a run's own config.toml is kept)
            writer.write_config(config)
        from ..outputs import plotting

        what = {"lqr": "LQR servo", "passivity": "passivity controller (linearized at rest)"}[info["feedback"]]
        title = f"{config.scenario.name}: {what} + observer loop at T_s = {info['period_s'] * 1e3:g} ms"
        plotting.save(_plot_poles(analyses, title), writer.path("poles"))
        plotting.save(_plot_sensitivity(analyses, title, info["period_s"]), writer.path("sensitivity"))
        plotting.save(_plot_loop_gain(analyses, title, info["period_s"]), writer.path("loop_gain"))
        return writer.commit(), info
    except BaseException:
        writer.discard()
        raise


def gain_margin_text(m: dict) -> str:
    """The channel's gain margins: the loop-gain changes (dB) down to and up to which the loop
    keeps its stability, and the frequency of the nearer one."""
    lower, upper = m.get("gain_margin_lower"), m.get("gain_margin_upper")
    if lower is None and upper is None:
        return "none (no phase crossover)"
    down = "none" if lower is None else f"{20 * math.log10(lower):+.2f} dB"
    up = "none" if upper is None else f"{20 * math.log10(upper):+.2f} dB"
    return f"{down} / {up} (the nearer at {m['phase_crossover_hz']:.3g} Hz)"


#: printed under a plant whose channels have a lower gain margin
LOWER_MARGIN_NOTE = ("    (a negative gain margin is a gain reduction that destabilizes the loop: an open loop with "
                     "unstable poles, here the compensator's or the plant's, needs at least that much gain)")


def summary_lines(info: dict) -> list[str]:
    lines = [f"{info['scenario']}: {info['feedback']} feedback + observer, T_s = {info['period_s'] * 1e3:g} ms, "
             f"measuring {info['measurement']} encoders, loop broken at the plant input"]
    for name, r in info["plants"].items():
        design = f" ({r['design']} design)" if "design" in r else ""
        lines.append(f"  {name} plant{design}: closed-loop spectral radius {r['spectral_radius']:.6f} "
                     f"({'stable' if r['stable'] else 'UNSTABLE'}), compensator's own {r['compensator_spectral_radius']:.4f}")
        if not r["stable"]:
            lines.append(f"    {r['margins_note']}")
            continue
        for m in r["channel_margins"]:
            pm = "none" if m["phase_margin_deg"] is None else f"{m['phase_margin_deg']:.1f}° at {m['gain_crossover_hz']:.3g} Hz"
            lines.append(f"    channel {m['channel']}: gain margins {gain_margin_text(m)}, phase margin {pm}")
        if r["stable"] and any(m.get("gain_margin_lower") is not None for m in r["channel_margins"]):
            lines.append(LOWER_MARGIN_NOTE)
        d = r["disk_margin"]
        hi = "∞" if d["gain_range"][1] is None else f"{d['gain_range'][1]:.3f}"
        lines.append(f"    disk margin α = {d['alpha']:.3f} at {d['frequency_hz']:.3g} Hz: gains "
                     f"[{d['gain_range'][0]:.3f}, {hi}], phase ±{d['phase_deg']:.1f}° in all channels at once")
    worst = info.get("certificate_worst_posture_rad")
    if worst:
        from ..wiring.controllers import posture_text

        figures = ", ".join(f"{key.replace('closed_loop_spectral_radius_', '')} {info['certificates'][key]:.6f} at q = "
                            f"{posture_text(worst[key])}" for key in worst
                            if key.startswith("closed_loop") and key in info["certificates"])
        lines.append(f"  these plants are at model.q_star = {posture_text(info['plant_linearized_at_q'])}; the run's certificates "
                     f"(simulate's metrics.json, analysis.json's certificates) are the worst over the rest postures "
                     f"(DESIGN §7.3): {figures}")
    return lines


def command(args) -> int:
    config = cfg.load_config(args.scenario, args.config, args.sets)
    written, info = write_analysis(config, Path(args.out or cfg.default_folder(config.scenario.name)))
    for line in summary_lines(info):
        print(line)
    for path in written:
        print(path)
    return 0
