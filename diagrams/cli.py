"""The ``multirate-arm`` command line.

Exit status: 0 success, 2 a user mistake (one line on stderr, nothing half-written left in
the output folder), 3 the simulation diverged (the log up to then is kept, marked incomplete),
130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from multirate_arm.systems.errors import UserInputError

from .simulation import SimulationDiverged

PROG = "multirate-arm"


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2 (argparse prints usage too by default)
        raise UserInputError(f"{message} (see '{self.prog} --help')")


def _add_config_arguments(p):
    p.add_argument("scenario", help="a shipped scenario name (see 'scenarios') or a scenario .toml file")
    p.add_argument("--config", metavar="FILE", help="your own TOML file, applied over the scenario")
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="sets",
                   help="override one key, the value in TOML syntax (repeatable)")


def make_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Multirate control of flexible-joint robot arms, simulated with Drake.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="COMMAND")
    sub.add_parser("scenarios", help="list the shipped scenarios")
    p = sub.add_parser("simulate", help="run one scenario; writes log.csv, metrics.json, config.toml, figures")
    _add_config_arguments(p)
    p.add_argument("--out", metavar="DIR", help="output folder (default: results/SCENARIO)")
    p = sub.add_parser("config", help="print the effective configuration of a scenario as TOML")
    _add_config_arguments(p)
    p = sub.add_parser("diagram", help="export the wired block diagram (Graphviz)")
    _add_config_arguments(p)
    p.add_argument("--out", metavar="FILE", help="FILE.svg, FILE.png or FILE.dot (default: SCENARIO.svg)")
    p.add_argument("--depth", type=int, default=None, help="how many levels of subdiagrams to expand")
    from .sweep import add_arguments as add_sweep_arguments

    add_sweep_arguments(sub.add_parser("sweep", help="run a scenario over the cartesian product of --vary "
                                                     "values; sweep.csv and plots in DIR"))
    from .montecarlo import add_arguments as add_montecarlo_arguments

    add_montecarlo_arguments(sub.add_parser("montecarlo", help="model-mismatch robustness: seeded draws of "
                                                              "model.* errors; montecarlo.csv in DIR"))
    from .benchmark import add_arguments as add_bench_arguments

    add_bench_arguments(sub.add_parser("bench", help="benchmark the flagship closed loop (JSON + Markdown table)"))
    from .analysis import add_arguments as add_analyze_arguments

    add_analyze_arguments(sub.add_parser("analyze", help="linear analysis of the observer + feedback loop: poles, "
                                                         "margins, sensitivity; analysis.json and figures in DIR"))
    from .animation import add_arguments as add_animate_arguments

    add_animate_arguments(sub.add_parser("animate", help="replay a run's link angles on the arm in Meshcat; "
                                                         "a self-contained HTML file"))
    p = sub.add_parser("reproduce", help="run the paper's experiments; figures and report.md in DIR")
    p.add_argument("--out", metavar="DIR", default="results", help="output folder (default: results)")
    return parser


def cmd_reproduce(args) -> int:
    from .reproduce import reproduce

    reproduce(args.out)
    return 0


def cmd_scenarios(args) -> int:
    from .config import scenario_config, scenario_names

    names = scenario_names()
    width = max(len(n) for n in names)
    for name in names:
        print(f"{name:<{width}}  {scenario_config(name).get('scenario', {}).get('description', '')}")
    return 0


def cmd_config(args) -> int:
    from .config import dumps_toml, load_config

    print(dumps_toml(load_config(args.scenario, args.config, args.sets)), end="")
    return 0


def cmd_simulate(args) -> int:
    from .config import load_config
    from .runner import simulate_and_write

    config = load_config(args.scenario, args.config, args.sets)
    name = config["scenario"]["name"]
    written, _ = simulate_and_write(config, Path(args.out or Path("results") / name), name)
    for path in written:
        print(path)
    return 0


def cmd_diagram(args) -> int:
    from .config import load_config
    from .graphviz import export_diagram
    from .scenario_builders import build_scenario

    config = load_config(args.scenario, args.config, args.sets)
    scenario = build_scenario(config)
    path, note = export_diagram(scenario.diagram, args.out or f"{Path(args.scenario).stem}.svg", args.depth)
    if note:
        print(f"{PROG}: {note}", file=sys.stderr)
    print(path)
    return 0


def cmd_bench(args) -> int:
    from .benchmark import command

    return command(args)


def cmd_montecarlo(args) -> int:
    from .montecarlo import command

    return command(args)


def cmd_sweep(args) -> int:
    from .sweep import command

    return command(args)


def cmd_analyze(args) -> int:
    from .analysis import command

    return command(args)


def cmd_animate(args) -> int:
    from .animation import command

    return command(args)


COMMANDS = {"bench": cmd_bench, "sweep": cmd_sweep, "montecarlo": cmd_montecarlo, "scenarios": cmd_scenarios, "simulate": cmd_simulate, "config": cmd_config,
            "diagram": cmd_diagram, "reproduce": cmd_reproduce}
COMMANDS.update(analyze=cmd_analyze, animate=cmd_animate)


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    print(f"{PROG}: warning: {message}", file=sys.stderr)


def main(argv=None) -> int:
    warnings.showwarning = _one_line_warning
    try:
        args = make_parser().parse_args(argv)
        return COMMANDS[args.command](args)
    except UserInputError as err:
        print(f"{PROG}: error: {err}", file=sys.stderr)
        return 2
    except SimulationDiverged as err:
        print(f"{PROG}: error: {err} (log kept up to there, marked incomplete in metrics.json)", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
