"""The ``multirate-arm`` command line.

Exit status: 0 success, 1 the diagram renderer failed (one line), 2 a user mistake, a diagram
format nothing installed renders included (one line on stderr, nothing half-written left in the
output folder), 3 the simulation
diverged (the log up to then is kept, marked incomplete; ``sweep``: every run failed), 130
interrupted, 141 the reader of stdout went away (``multirate-arm scenarios | head -1``: quiet,
like any Unix tool).
"""

from __future__ import annotations

import argparse
import importlib.metadata
import os
import sys
import warnings
from pathlib import Path

# One OpenBLAS thread unless the user chose otherwise, set before numpy loads OpenBLAS: the
# command's matrices have at most a few dozen rows, where a second BLAS thread does no work but
# spins after each call, on the core the simulation needs (the 10 s flagship on the symbolic plant
# with RK2 ran at 34.5-35.0x real time after its build, 40.0-40.8x with one thread; the
# MultibodyPlant flagship the same either way). Study workers are given one thread as well. Where
# numpy is loaded already (this module imported into a Python session, a test) the variable would
# not act on this process, only say so falsely (``blas.one_blas_thread`` reads it as the user's).
if "numpy" not in sys.modules:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from multirate_arm.systems.errors import UserInputError  # noqa: E402

from .config import Once, add_config_arguments  # noqa: E402
from .config import default_folder  # noqa: E402

from .wiring.simulation import SimulationDiverged  # noqa: E402

PROG = "multirate-arm"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage too by default)
        raise UserInputError(f"{message} (see '{self.prog} --help')")


def package_version() -> str:
    """The installed distribution's version (``pyproject.toml``), from the package metadata."""
    try:
        return importlib.metadata.version("multirate-arm")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"


def make_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Multirate control of flexible-joint robot arms, simulated with Drake.")
    parser.add_argument("--version", action="version", version=f"{PROG} {package_version()}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")
    sub.add_parser("scenarios", help="list the shipped scenarios")
    p = sub.add_parser("simulate", help="run one scenario; writes log.csv, metrics.json, config.toml, figures")
    add_config_arguments(p)
    p.add_argument("--out", action=Once, metavar="DIR", help="output folder (default: runs/NAME, NAME the run's scenario.name: the scenario's name or a file's stem)")
    p = sub.add_parser("config", help="print the effective configuration of a scenario as TOML")
    add_config_arguments(p)
    p = sub.add_parser("urdf", help="write the simulated arm's flexible URDF (plant.urdf converted, DESIGN §10); "
                                    "the gear springs and the Coulomb friction, which a URDF cannot hold, are "
                                    "named in a comment at its top")
    add_config_arguments(p)
    p.add_argument("--out", action=Once, metavar="FILE", required=True, help="the URDF file to write")
    p = sub.add_parser("diagram", help="export the wired block diagram (Graphviz)")
    add_config_arguments(p)
    p.add_argument("--out", action=Once, metavar="FILE", help="FILE.svg, FILE.png, FILE.pdf (system Graphviz only) or "
                                                 "FILE.dot (default: SCENARIO.svg)")
    p.add_argument("--depth", type=int, default=None,
                   help="how many levels of subdiagrams to expand (default: every level)")
    p.add_argument("--no-loggers", action="store_false", dest="loggers",
                   help="leave out the VectorLogSink loggers (the plant, sensors and controllers stay)")
    p.add_argument("--renderer", choices=("auto", "dot", "graphviz-pure"), default="auto",
                   help="auto (default): Graphviz's dot when on PATH, else graphviz-pure (installed with "
                        "this package)")
    from .studies.sweep import add_arguments as add_sweep_arguments

    add_sweep_arguments(sub.add_parser("sweep", help="run a scenario over the cartesian product of --vary "
                                                     "values; sweep.csv and plots in DIR"))
    from .studies.schedule import add_arguments as add_schedule_arguments

    add_schedule_arguments(sub.add_parser("schedule", help="the sampling period chosen along the path "
                                                           "(automatic schedule, DESIGN §9): schedule.json, schedule.png"))
    from .studies.montecarlo import add_arguments as add_montecarlo_arguments

    add_montecarlo_arguments(sub.add_parser("montecarlo", help="model-mismatch robustness: seeded draws of "
                                                              "model.* errors; montecarlo.csv in DIR"))
    from multirate_arm.benchmarks.bench import add_arguments as add_bench_arguments

    add_bench_arguments(sub.add_parser("bench", help="benchmark the flagship closed loop (JSON + Markdown table)"))
    from .studies.analysis import add_arguments as add_analyze_arguments

    add_analyze_arguments(sub.add_parser("analyze", help="linear analysis of the observer + feedback loop: poles, "
                                                         "margins, sensitivity; analysis.json and figures in DIR"))
    from .outputs.animation import add_arguments as add_animate_arguments

    add_animate_arguments(sub.add_parser("animate", help="replay a run's link angles on the arm in Meshcat; "
                                                         "a self-contained HTML file"))
    p = sub.add_parser("reproduce", help="run the paper's experiments; figures and report.md in DIR")
    p.add_argument("--out", action=Once, metavar="DIR", default="results", help="output folder (default: results)")
    p.add_argument("--quiet", action="store_true",
                   help="no progress lines (by default one line per step on stderr: time, elapsed, estimate of the rest)")
    return parser


def cmd_reproduce(args) -> int:
    from .studies.reproduce import reproduce, stderr_line

    reproduce(args.out, progress=None if args.quiet else stderr_line)
    return 0


def cmd_scenarios(args) -> int:
    from .config import scenario_config, scenario_names

    names = scenario_names()
    width = max(len(n) for n in names)
    for name in names:
        print(f"{name:<{width}}  {scenario_config(name).get('scenario', {}).get('description', '')}")
    return 0


def cmd_config(args) -> int:
    from .config import dumps_toml, load_config, printed_table

    print(dumps_toml(printed_table(load_config(args.scenario, args.config, args.sets)), annotate=True), end="")
    return 0


def cmd_urdf(args) -> int:
    from multirate_arm.systems.plant.arm_plant import arm_urdf, read_user_urdf, urdf_with_its_force_elements_noted

    from .config import arm_parameters, flexible_arm, load_config

    out = Path(args.out)
    if out.suffix.lower() != ".urdf":
        raise UserInputError(f"--out {args.out!r}: the flexible arm is written as a .urdf file")
    config = load_config(args.scenario, args.config, args.sets)
    for key, urdf, what in (("plant.urdf", config.plant.urdf, "the URDF it is converted from"),
                            ("model.urdf", config.model.urdf, "the controllers' model")):
        if urdf and out.exists() and out.resolve() == Path(urdf).resolve():
            raise UserInputError(f"--out {args.out!r} is {key}, {what}; give another file name")
    arm = flexible_arm(config, "plant")
    if arm is not None:
        text = arm.urdf                         # a rigid plant.urdf, converted (DESIGN §10)
    elif config.plant.urdf:
        text = read_user_urdf(config.plant.urdf)  # already in the flexible form
    else:
        text = arm_urdf(arm_parameters(config, "plant"))   # the generated two-link arm
    text = urdf_with_its_force_elements_noted(text, arm_parameters(config, "plant"))
    try:
        out.write_text(text)
    except OSError as err:
        raise UserInputError(f"--out {args.out!r}: cannot write it ({err.strerror or err})") from None
    print(args.out)
    return 0


def cmd_simulate(args) -> int:
    from .config import load_config
    from .outputs.runner import simulate_and_write

    config = load_config(args.scenario, args.config, args.sets)
    name = config.scenario.name
    written, metrics = simulate_and_write(config, Path(args.out or default_folder(name)), name)
    for path in written:
        print(path)
    for line in headline(metrics):
        print(line)
    return 0


def _g(x, fmt: str = ".3g") -> str:
    return "–" if x is None else format(x, fmt)


def _counts(x) -> str:
    """Link-encoder counts: one decimal, or two significant digits below 0.1 (not "0.0")."""
    return "–" if x is None else format(x, ".1f" if abs(x) >= 0.1 or x == 0 else ".2g")


def headline(metrics: dict) -> list[str]:
    """A few lines of a run's main figures (from its metrics.json): per joint the max and rms
    link error in rad and link-encoder counts and the peak torque, then the real-time factor."""
    lines = []
    for joint, m in metrics.get("joints", {}).items():
        label = f"{joint[:5]} {joint[5:]}:" if joint.startswith("joint") else f"{joint}:"
        if "max_error_rad" in m:
            lines.append(f"{label} max |e| {_g(m['max_error_rad'])} rad ({_counts(m.get('max_error_counts'))} "
                         f"counts), rms {_g(m.get('rms_error_rad'))} rad ({_counts(m.get('rms_error_counts'))} "
                         f"counts), peak torque {_g(m.get('peak_torque_Nm'), '.1f')} N m")
        else:   # open loop: no reference, no error
            lines.append(f"{label} max |q| {_g(m.get('max_abs_angle_rad'))} rad, "
                         f"peak torque {_g(m.get('peak_torque_Nm'), '.1f')} N m")
    if "realtime_factor" in metrics:
        lines.append(f"real-time factor {_g(metrics['realtime_factor'], '.2f')} "
                     f"({_g(metrics.get('wall_time_s'), '.2f')} s wall)")
    return lines


def cmd_diagram(args) -> int:
    from .config import load_config
    from .outputs.graphviz import export_diagram
    from .wiring.scenario_builders import build_scenario

    # the per-block controller systems (sim.controller = "systems") unless asked otherwise: the
    # diagram explains the loop; a run fuses them into one update (DESIGN §7.4)
    sets = list(args.sets)
    if not any(s.split("=")[0].strip() == "sim.controller" for s in sets):
        sets.append('sim.controller="systems"')
    config = load_config(args.scenario, args.config, sets)
    scenario = build_scenario(config)
    path, note = export_diagram(scenario.diagram, args.out or f"{Path(args.scenario).stem}.svg", args.depth,
                                loggers=args.loggers, renderer=None if args.renderer == "auto" else args.renderer)
    if note:
        print(f"{PROG}: {note}", file=sys.stderr)
    print(path)
    return 0


def cmd_bench(args) -> int:
    from multirate_arm.benchmarks.bench import command

    return command(args)


def cmd_schedule(args) -> int:
    from .studies.schedule import command

    return command(args)


def cmd_montecarlo(args) -> int:
    from .studies.montecarlo import command

    return command(args)


def cmd_sweep(args) -> int:
    from .studies.sweep import command

    return command(args)


def cmd_analyze(args) -> int:
    from .studies.analysis import command

    return command(args)


def cmd_animate(args) -> int:
    from .outputs.animation import command

    return command(args)


COMMANDS = {"schedule": cmd_schedule, "bench": cmd_bench, "sweep": cmd_sweep, "montecarlo": cmd_montecarlo,
            "scenarios": cmd_scenarios, "simulate": cmd_simulate, "config": cmd_config, "urdf": cmd_urdf,
            "diagram": cmd_diagram, "reproduce": cmd_reproduce}
COMMANDS.update(analyze=cmd_analyze, animate=cmd_animate)


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    print(f"{PROG}: warning: {message}", file=sys.stderr)


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush cannot fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):   # stdout is no file (captured in tests)
        pass


def _named_after_its_file(message: str, args) -> str:
    """``message`` with the scenario or --config file that set its key in front (a design's error
    raised after the configuration was read, e.g. a wrong-length feedback.Q), as ``config.name_the_file``."""
    scenario = getattr(args, "scenario", None)
    if not isinstance(scenario, str):
        return message
    from .config import name_the_file

    return name_the_file(message, scenario, getattr(args, "config", None), getattr(args, "sets", None) or ())


def main(argv=None) -> int:
    from .outputs.graphviz import RenderError

    warnings.showwarning = _one_line_warning
    args = None
    try:
        try:
            words = list(sys.argv[1:] if argv is None else argv)
            args, extra = make_parser().parse_known_args(words)
            if extra:   # the help that lists the options: the subcommand's where they followed it
                after = args.command in words and words.index(extra[0]) > words.index(args.command)
                from .config import _shown

                raise UserInputError(f"unrecognized arguments: {' '.join(_shown(word) for word in extra)} "
                                     f"(see '{PROG}{' ' + args.command if after else ''} --help')")
        except SystemExit as done:  # --help, --version: printed, then argparse exits
            sys.stdout.flush()
            return done.code if isinstance(done.code, int) else 0
        code = COMMANDS[args.command](args)
        sys.stdout.flush()          # a closed pipe shows here, not at the interpreter's exit
        return code
    except BrokenPipeError:
        _silence_stdout()
        return 141                  # 128 + SIGPIPE, what the shell reports for any tool cut off
    except UserInputError as err:
        print(f"{PROG}: error: {_named_after_its_file(str(err), args)}", file=sys.stderr)
        return 2
    except RenderError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 1
    except SimulationDiverged as err:
        print(f"{PROG}: error: {err} (log kept up to there, marked incomplete in metrics.json)", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
