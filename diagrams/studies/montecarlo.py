"""``multirate-arm montecarlo``: model-mismatch robustness (issue 8).

Each run draws relative errors of the *controllers' model* (``model.*``; the simulated arm
keeps ``plant.*``), independently and uniformly in ±spread, seeded: gear stiffness k, the
inertias (Mr1, Mr2, R, Im) and the Coulomb friction (DmC, DrC), per joint where the
parameter is a vector. The runs go through the sweep's worker pool; ``montecarlo.csv`` has one
row per draw (its factors, status, ``stable`` and every metric), written as results arrive.
A run is *stable* when it finished without diverging and its link error stayed below
``STABLE_ERROR_RAD`` on every joint (for feedforward alone, which has no loop to be stable, the
summary says "within the bound"; ``closed_loop`` in ``summary.json``); a stable draw may still hunt
or not settle at rest, which the summary counts beside it (``stable_hunting_runs``,
``stable_unsettled_runs``). ``summary.json`` holds the counts and the median and worst error (the
worst over every draw, None when one failed; ``worst_finished_max_error_rad`` over the finished ones); ``montecarlo.png`` the distribution: the max link
error of every finished draw, per joint, as a strip plot with its median, and where the runs
reach the rest window each draw's max error at rest in link counts against the at-rest
criterion (``settled``), the draws that hunt crossed. After a move the summary also counts the draws settled at rest (``settled_runs``,
``settled_at_floor_runs``) and gives the median time after the move from which each draw's
slowest joint stays within 10 counts of its floor (``median_settling_time_from_floor_s``, None
when half or more never do) with ``unsettled_at_end_runs``. The command prints every file
written; one progress line per finished draw goes to stderr (``--quiet``: none).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from multirate_arm.systems.errors import UserInputError

from .. import config as cfg
from ..outputs.metrics import REST_COUNTS, REST_ERROR_AFTER_S, REST_TORQUE_AFTER_S, REST_TORQUE_STD_NM
from ..progress import Progress
from .sweep import (WARNING_LIST, _CsvSink, add_executor_arguments, check_executor, execute, plotting_preloaded,
                    start_worker_server)
from ..schema import ScenarioConfig

DRAWN = ("k", "Mr1", "Mr2", "R", "Im", "DmC", "DrC")
#: … on an arm from its rigid URDF, whose masses and inertias come from the URDF: the model's
#: mass and inertia scale of each controlled link instead of Table 1's Mr1, Mr2, R
DRAWN_URDF = ("k", "mass_scale", "inertia_scale", "Im", "DmC", "DrC")


STABLE_ERROR_RAD = 0.05


def drawn_keys(config: ScenarioConfig) -> tuple[str, ...]:
    """The model keys the draws perturb: DRAWN, or DRAWN_URDF where the controllers' model is an arm
    from its rigid URDF (plant.urdf, or model.urdf over the generated arm)."""
    return DRAWN_URDF if cfg.flexible_arm(config, "model") is not None else DRAWN


def joint_max_errors(row: dict) -> list:
    """A draw's max link error of every joint (``jointN.max_error_rad``, None where missing): every
    joint of the arm, not only the first two (a 7-joint arm's draw was judged on joints 1 and 2)."""
    keys = sorted((k for k in row if k.startswith("joint") and k.endswith(".max_error_rad")),
                  key=lambda k: int(k[5:].split(".")[0]))
    return [None if row[k] in (None, "") else float(row[k]) for k in keys]


def draw_model_errors(config: ScenarioConfig, runs: int, spread: float, seed: int):
    """Per draw: (the relative factors {name: [..]}, the --set lines for the model)."""
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise UserInputError(f"--runs {runs!r}: must be a whole number >= 1")
    if not (0 < spread < 0.9):
        raise UserInputError(f"--spread {spread!r}: must be a fraction in (0, 0.9), e.g. 0.1 for ±10 %")
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(runs):
        factors, sets = {}, []
        for name in drawn_keys(config):
            # around the model's own value when the user set one, else the plant's (a scale: 1 per link)
            nominal = (config.model_value(name) if name not in ("mass_scale", "inertia_scale")
                       else getattr(config.model, name) or (1.0,) * config.num_joints)
            f = 1 + rng.uniform(-spread, spread, size=np.shape(nominal))
            value = (np.asarray(nominal, float) * f).tolist()
            factors[name] = np.atleast_1d(f).tolist()
            sets.append(f"model.{name}={cfg._toml_value(value)}")
        draws.append((factors, sets))
    return draws


def run_montecarlo(scenario: str, runs: int, spread: float, seed: int, jobs: int, out: Path,
                   config_file=None, sets=(), progress=None, quiet: bool = False, files: list | None = None,
                   executor: str = "local", scheduler: str | None = None) -> dict:
    """Run the draws into ``out``; returns the summary (also written as ``summary.json``).

    ``progress(line)`` receives one line per finished draw and a closing one (default: no
    lines, as a library call inside other work; the command passes stderr unless --quiet);
    ``files``, if given, is extended by the paths written; ``executor``/``scheduler``: where
    the runs go (``sweep.execute``: local processes or Dask).
    """
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise UserInputError(f"--jobs {jobs!r}: must be a whole number >= 1")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise UserInputError(f"--seed {seed!r}: must be a whole number >= 0")
    check_executor(executor, scheduler)
    base = cfg.load_config(scenario, config_file, list(sets))
    if base.scenario.kind != "tracking":
        raise UserInputError(f"montecarlo: scenario {scenario!r} has no controller model to perturb; "
                             "use a tracking scenario (e.g. mr_ff_observer)")
    if runs > 1:
        start_worker_server(executor, scheduler, jobs)   # its imports overlap the draws' parsing
    draws = draw_model_errors(base, runs, spread, seed)
    configs = []
    for factors, extra in draws:
        try:
            configs.append(cfg.load_config(scenario, config_file, list(sets) + extra))
        except UserInputError as err:
            raise UserInputError(f"{err} (in a drawn model, --spread {spread:g})") from None
    from ..outputs.output import check_study_folder, json_text, prepare_output_dir

    check_study_folder(out, "montecarlo")
    drawn = drawn_keys(base)
    lead = [f"{name}_factor{j + 1}" for name in drawn for j in range(len(draws[0][0][name]))]
    state: dict = {}

    def ready() -> None:
        """The first draw built (the design checks of the scenario): now the folder and CSV."""
        state["out"] = prepare_output_dir(out)
        state["sink"] = _CsvSink(state["out"] / "montecarlo.csv", lead + ["stable"])

    ticker = Progress(runs, "montecarlo", quiet=quiet or progress is None, write=progress)
    closed_loop = base.feedback.kind != "none"    # feedforward alone has no loop to be stable

    def record(row):
        row.pop(WARNING_LIST, None)
        factors = draws[row["run"]][0]
        lead_values = {f"{n}_factor{j + 1}": v for n in drawn for j, v in enumerate(factors[n])}
        errs = joint_max_errors(row)
        stable = row["status"] == "ok" and bool(errs) and all(e is not None and e < STABLE_ERROR_RAD for e in errs)
        state["sink"].add({"run": row["run"], **lead_values, "stable": stable, **row})
        over = "unstable" if closed_loop else f"over {STABLE_ERROR_RAD:g} rad"
        ticker.step(f"draw_{row['run']:04d}", "" if stable else (over if row["status"] == "ok" else "failed"))

    # the first draw is built before anything is written (bad input: one line, no folder); a
    # later draw whose design fails is a failed row, as a diverged one
    try:
        with plotting_preloaded():   # matplotlib's import while the draws run
            execute(configs, jobs, record, ready, validate=[0], executor=executor, scheduler=scheduler)
    finally:
        if "sink" in state:
            state["sink"].finalize()
    sink, out = state["sink"], state["out"]
    from ..outputs.runner import link_resolution

    summary = summarize(sink.rows, scenario, spread, seed, link_resolution(base))
    summary["closed_loop"] = closed_loop
    ticker.done(f"{summary['stable_runs']} {stable_word(summary)}")
    (out / "summary.json").write_text(json_text(summary))
    figure = plot_distribution(sink.rows, summary, out / "montecarlo.png", link_resolution(base))
    if files is not None:
        files += [out / "montecarlo.csv", out / "summary.json", figure]
    return summary


def max_errors(rows) -> dict[str, np.ndarray]:
    """{joint: max link errors [rad] of the finished draws, in draw order} (failed draws left out)."""
    done = _finished(rows)
    joints = sorted({k.split(".")[0] for r in done for k in r if k.startswith("joint") and k.endswith(".max_error_rad")})
    return {j: np.array([float(r[f"{j}.max_error_rad"]) for r in done]) for j in joints}


def plot_distribution(rows, summary: dict, path: Path, count: float | None = None) -> Path:
    """Write ``distribution_figure`` to ``path`` (PNG); returns the path."""
    from ..outputs.plotting import save

    return save(distribution_figure(rows, summary, count), path.with_suffix(""), ("png",))[0]


def _finished(rows) -> list[dict]:
    return sorted((r for r in rows if r["status"] == "ok"), key=lambda r: r["run"])


def _strip(ax, values: dict, rng) -> None:
    """Per joint k at x = k, the values of the draws jittered (fixed seed) and their median bar."""
    for k, (joint, e) in enumerate(values.items()):
        x = k + rng.uniform(-0.15, 0.15, size=e.size)
        ax.plot(x, e, "o", linestyle="none", alpha=0.7, color=f"C{k}")
        if e.size:
            ax.hlines(np.median(e), k - 0.3, k + 0.3, colors="k", linewidth=2, label="median" if k == 0 else None)
    ax.set_xticks(range(len(values)), [f"joint {j[5:]}" for j in values])
    ax.set_xlim(-0.6, max(len(values), 1) - 0.4)
    ax.set_yscale("log")
    ax.grid(True, which="both", axis="y", alpha=0.3)


def distribution_figure(rows, summary: dict, count: float | None = None):
    """Per joint, the max link error of each finished draw (a strip plot, log scale, the
    median as a bar) and the stability bound ``STABLE_ERROR_RAD``; with ``count`` (the link
    encoder's resolution [rad]) and a log that reaches the rest window, a second panel: each
    draw's max |e| at rest in counts against the ``REST_COUNTS`` line of the at-rest criterion
    (``settled``), the draws whose std(u_fb) exceeds ``REST_TORQUE_STD_NM`` crossed."""
    from ..outputs.plotting import plt

    errors = max_errors(rows)
    done = _finished(rows)
    joints = list(errors)
    rest = count is not None and bool(done) and all(r.get(f"{j}.rest_max_error_rad") not in (None, "")
                                                    for r in done for j in joints)
    fig, axes = plt.subplots(1, 2 if rest else 1, figsize=(11.5 if rest else 6.4, 4.4), squeeze=False)
    ax = axes[0, 0]
    _strip(ax, errors, np.random.default_rng(0))   # jitter only, fixed: the same figure every time
    ax.axhline(STABLE_ERROR_RAD, color="tab:red", linestyle="--", linewidth=1,
               label=f"{'stability ' if summary.get('closed_loop', True) else ''}bound {STABLE_ERROR_RAD} rad")
    ax.set_ylabel("max link error $\\max|q_d - q|$ per draw [rad]")
    failed = summary["runs"] - len(done)
    ax.set_title(f"over the run: {summary['stable_runs']} of {summary['runs']} {stable_word(summary)}"
                 + (f", {failed} failed (not shown)" if failed else ""), fontsize=9)
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=2, frameon=False)
    if rest:
        ax = axes[0, 1]
        at_rest = {j: np.array([float(r[f"{j}.rest_max_error_rad"]) / count for r in done]) for j in joints}
        rng = np.random.default_rng(1)
        _strip(ax, at_rest, rng)
        label = f"std($u_{{fb}}$) > {REST_TORQUE_STD_NM:g} N m (hunts)"
        for k, (joint, e) in enumerate(at_rest.items()):
            hunt = np.array([float(r[f"{joint}.rest_feedback_torque_std_Nm"]) > REST_TORQUE_STD_NM for r in done])
            if hunt.any():
                ax.plot(np.full(hunt.sum(), k + 0.22), e[hunt], "x", color="tab:red", linestyle="none", label=label)
                label = None
        ax.axhline(REST_COUNTS, color="k", linestyle=":", linewidth=1, label=f"{REST_COUNTS} link-encoder counts")
        ax.set_ylabel("max $|q_d - q|$ at rest per draw [link-encoder counts]")
        ax.set_title(f"at rest, from {REST_ERROR_AFTER_S:g} s after the move: {summary.get('settled_runs', 0)} of "
                     f"{summary['runs']} within {REST_COUNTS} counts\nwith std($u_{{fb}}$) ≤ {REST_TORQUE_STD_NM:g} N m "
                     f"({summary.get('settled_at_floor_runs', 0)} of its floor)", fontsize=9)   # two lines: it fits the panel
        ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, frameon=False)
    fig.suptitle(f"{summary['scenario']}: the controllers' model off by up to ±{100 * summary['spread']:g} %, "
                 f"{summary['runs']} draws (seed {summary['seed']})", fontsize=10)
    fig.tight_layout()
    return fig


def settled(row: dict, count: float, from_floor: bool) -> bool:
    """The at-rest criterion on every joint of a finished draw: max |e| (or max |e − floor| with
    ``from_floor``) <= 10 link counts after the move and std(u_fb) <= 2 N m; False when the run
    has no at-rest window or failed."""
    key = "rest_max_error_from_floor_rad" if from_floor else "rest_max_error_rad"
    joints = sorted({k.split(".")[0] for k in row if k.endswith(".rest_max_error_rad")})
    return row["status"] == "ok" and bool(joints) and all(
        row.get(f"{j}.{key}") is not None and float(row[f"{j}.{key}"]) <= REST_COUNTS * count
        and float(row[f"{j}.rest_feedback_torque_std_Nm"]) <= REST_TORQUE_STD_NM for j in joints)


def hunts(row: dict) -> bool:
    """A finished draw whose feedback torque at rest varies by more than REST_TORQUE_STD_NM on a joint."""
    return any(k.endswith(".rest_feedback_torque_std_Nm") and v not in (None, "") and float(v) > REST_TORQUE_STD_NM
               for k, v in row.items())


def summarize(rows, scenario: str, spread: float, seed: int, count: float | None = None) -> dict:
    """Counts of stable and settled draws and the max errors. ``settled_runs``: the at-rest
    criterion (``settled``); ``settled_at_floor_runs``: the same around the floor a motor-encoder
    observer with a wrong stiffness cannot get under (|e| → δ (1 − k/k_model), DESIGN §8.2)."""
    worst = [max((np.inf if e is None else e for e in joint_max_errors(r)), default=np.inf)
             if r["status"] == "ok" else np.inf for r in rows]
    finite = [w for w in worst if np.isfinite(w)]
    out = {"scenario": scenario, "spread": spread, "seed": seed, "runs": len(rows),
           "joints": max((len(joint_max_errors(r)) for r in rows), default=0),
           "stable_runs": int(sum(bool(r["stable"]) for r in rows)),
           "failed_runs": int(sum(r["status"] != "ok" for r in rows)),
           "median_max_error_rad": float(np.median(finite)) if finite else None,
           "worst_max_error_rad": float(max(worst)) if finite and len(finite) == len(worst) else None,
           "worst_finished_max_error_rad": float(max(finite)) if finite else None}
    if count is not None and any(k.endswith(".rest_max_error_rad") for r in rows for k in r):
        out["settled_runs"] = int(sum(settled(r, count, False) for r in rows))
        out["settled_at_floor_runs"] = int(sum(settled(r, count, True) for r in rows))
        stable = [r for r in rows if r["stable"] and r["status"] == "ok"]
        # the stable draws that still hunt at rest, and those not settled there (around the floor)
        out["stable_hunting_runs"] = int(sum(hunts(r) for r in stable))
        out["stable_unsettled_runs"] = int(sum(not settled(r, count, True) for r in stable))
    done = _finished(rows)
    if any(k.endswith(".rest_settling_time_from_floor_s") for r in done for k in r):
        times = [settling_time(r) for r in done]
        median = float(np.median([np.inf if t is None else t for t in times]))
        out["median_settling_time_from_floor_s"] = median if np.isfinite(median) else None
        out["unsettled_at_end_runs"] = int(sum(t is None for t in times))
    return out


def stable_word(summary: dict) -> str:
    """How the summary names its ``stable_runs``: "stable" for a closed loop, "within the bound"
    for feedforward alone (it has no loop to be stable; the CSV column keeps the name)."""
    return "stable" if summary.get("closed_loop", True) else "within the bound"


def settling_text(summary: dict) -> str:
    """The summary's settling figure as a sentence: the median draw's time after the move from which
    every joint stays within 10 counts of its floor, and how many draws are not there by the end
    (when half or more are not, there is no median time)."""
    median, late = summary["median_settling_time_from_floor_s"], summary["unsettled_at_end_runs"]
    done = summary["runs"] - summary["failed_runs"]
    draws = f"finished draw{'s' if done != 1 else ''}"
    if median is None:
        return (f"no median time: {late} of the {done} {draws} {'does' if late == 1 else 'do'} not have every joint "
                f"within {REST_COUNTS} counts of its floor by the end")
    there = (f"all {done} {draws} are there by the end" if late == 0 else
             f"{late} of the {done} {draws} {'is' if late == 1 else 'are'} not there by the end")
    return (f"the median draw has every joint within {REST_COUNTS} counts of its floor from {median:.3g} s "
            f"after the move; {there}")


def summary_line(summary: dict) -> str:
    """The command's one-line summary: the stable draws and what "stable" means, how many of them
    still hunt or do not settle at rest, the median and worst max error over the finished draws, and
    the failed draws."""
    median, worst = summary["median_max_error_rad"], summary["worst_finished_max_error_rad"]
    finished, failed = summary["runs"] - summary["failed_runs"], summary["failed_runs"]
    closed = summary.get("closed_loop", True)
    line = (f"{summary['stable_runs']}/{summary['runs']} {stable_word(summary)} (finished, link error below "
            f"{STABLE_ERROR_RAD:g} rad on every joint{'' if closed else '; no feedback, no loop to be stable'})")
    if closed and "stable_hunting_runs" in summary:
        unsettled, hunting = summary["stable_unsettled_runs"], summary["stable_hunting_runs"]
        line += (f", of which {unsettled} {'does' if unsettled == 1 else 'do'} not settle at rest (within "
                 f"{REST_COUNTS} counts of the floor from {REST_ERROR_AFTER_S:g} s after the move on, with std(u_fb) "
                 f"<= {REST_TORQUE_STD_NM:g} N m from {REST_TORQUE_AFTER_S:g} s on), {hunting} of "
                 f"{'it' if unsettled == 1 else 'them'} hunting (std(u_fb) > {REST_TORQUE_STD_NM:g} N m)")
    joints = {1: "the joint", 2: "both joints"}.get(summary.get("joints", 2), f"all {summary.get('joints')} joints")
    line += (f"; max error over the {finished} finished draw{'s' if finished != 1 else ''} ({joints}): median "
             f"{'–' if median is None else f'{median:.3g} rad'}, worst {'–' if worst is None else f'{worst:.3g} rad'}")
    return line + (f"; {failed} draw{'s' if failed != 1 else ''} failed" if failed else "")


def settling_time(row: dict):
    """The time after the move from which every joint of a finished draw stays within 10 counts of
    its floor (``rest_settling_time_from_floor_s``, the largest over the joints), None when one
    joint is not there by the end of the run (or the draw has no such metric)."""
    keys = [k for k in row if k.endswith(".rest_settling_time_from_floor_s")]
    values = [row[k] for k in keys]
    if not keys or any(v in (None, "") for v in values):
        return None
    return max(float(v) for v in values)


def add_arguments(p) -> None:
    p.add_argument("scenario", help="a shipped scenario name or a scenario .toml file")
    p.add_argument("--runs", type=int, default=16, help="number of draws (default 16)")
    p.add_argument("--spread", type=float, default=0.1,
                   help="relative error bound, a fraction in (0, 0.9), e.g. 0.2 for ±20 %% (default 0.1)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: the number of CPUs)")
    p.add_argument("--out", metavar="DIR", action=cfg.Once, help="output folder (default: runs/montecarlo_SCENARIO)")
    p.add_argument("--config", metavar="FILE", action=cfg.Once, help="your own TOML file, applied over the scenario")
    p.add_argument("--set", metavar="KEY=VALUE", action=cfg.SetOnce, default=[], dest="sets",
                   help="override one key for every draw, the value in TOML syntax (repeatable, each key once)")
    add_executor_arguments(p)
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def command(args) -> int:
    import os

    from ..outputs.output import check_not_a_report_part

    out = Path(args.out or cfg.default_folder(Path(args.scenario).stem, prefix="montecarlo_"))
    check_not_a_report_part(out, "montecarlo")
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    files: list[Path] = []
    summary = run_montecarlo(args.scenario, args.runs, args.spread, args.seed, jobs, out, args.config, args.sets,
                             progress=lambda line: print(line, file=sys.stderr, flush=True),
                             quiet=getattr(args, "quiet", False), files=files,
                             executor=getattr(args, "executor", "local"), scheduler=getattr(args, "scheduler", None))
    for path in files:
        print(path)
    print(summary_line(summary))
    if "settled_runs" in summary:
        print(f"at rest (|e| from {REST_ERROR_AFTER_S:g} s after the move on, u_fb from {REST_TORQUE_AFTER_S:g} s): "
              f"{summary['settled_runs']}/{summary['runs']} within {REST_COUNTS} link counts with std(u_fb) <= "
              f"{REST_TORQUE_STD_NM:g} N m; {summary['settled_at_floor_runs']}/{summary['runs']} within {REST_COUNTS} "
              "counts of the floor a wrong model stiffness leaves (motor encoders)")
    if "median_settling_time_from_floor_s" in summary:
        print(f"settling (at whatever time after the move): {settling_text(summary)}")
    failed = summary.get("failed_runs", 0)
    if summary["runs"] and failed == summary["runs"]:   # as sweep: nothing finished is exit status 3
        print(f"multirate-arm: montecarlo: every draw failed ({failed} of {summary['runs']}); their errors are in "
              f"{out / 'montecarlo.csv'}", file=sys.stderr)
        return 3
    return 0
