"""The command line as a user runs it: files written, and one-line errors with exit status 2."""

import argparse
import csv
import importlib.metadata
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from multirate_arm.diagrams.cli import main, make_parser
from multirate_arm.diagrams.config import load_config

FOUNDATION_COLUMNS = ["t", "phi1", "phi2", "q1", "q2", "dphi1", "dphi2", "dq1", "dq2",
                      "tau1", "tau2", "enc_motor1", "enc_motor2", "enc_link1", "enc_link2"]


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "multirate_arm.diagrams", *args],
                          capture_output=True, text=True, timeout=300)


def test_open_loop_through_the_command_line_writes_documented_files(tmp_path):
    out = tmp_path / "ol"
    r = run_cli("simulate", "open_loop", "--out", str(out), "--set", "sim.t_final=0.2",
                "--set", "input.torque=[30.0, 10.0]")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in out.iterdir()) == ["config.toml", "log.csv", "metrics.json", "response.png",
                                                    "response.svg"]
    with open(out / "log.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0][: len(FOUNDATION_COLUMNS)] == FOUNDATION_COLUMNS
    times = [float(r[0]) for r in rows[1:]]
    # Sampled every T_s = 2 ms from 0 to t_final inclusive.
    assert len(times) == 101 and times[0] == 0 and abs(times[-1] - 0.2) < 1e-12
    assert all(abs(float(r[9]) - 30.0) < 1e-12 for r in rows[1:])
    effective = tomllib.loads((out / "config.toml").read_text())
    assert effective["input"]["torque"] == [30.0, 10.0] and effective["sim"]["t_final"] == 0.2
    text = (out / "metrics.json").read_text()
    assert text.endswith("}\n")                         # a text file: its last line ends
    metrics = json.loads(text)
    assert metrics["joints"]["joint1"]["peak_torque_Nm"] == 30.0
    assert metrics["realtime_factor"] > 0
    # The effective configuration reproduces the run.
    assert load_config(str(out / "config.toml")).to_dict() == effective


def test_scenarios_lists_open_loop(capsys):
    assert main(["scenarios"]) == 0
    assert any(line.startswith("open_loop ") for line in capsys.readouterr().out.splitlines())


@pytest.mark.parametrize("args,needle", [
    (["simulate", "open_loop", "--set", "plant.Kxyz=3"], "unknown key 'plant.Kxyz'; valid keys of [plant]: "),
    (["simulate", "open_loop", "--set", "plnt.k=3"], "unknown table 'plnt' (did you mean 'plant'?)"),
    (["simulate", "open_loop", "--set", "timing.TS=0.002"], "unknown key 'timing.TS' (did you mean 'Ts'?); valid"),
    (["simulate", "open_loop", "--set", "plant.urdf=nope/arm.urdf"], f"plant.urdf = '{Path('nope/arm.urdf').resolve()}': no such file"),   # --set: from the current directory
    (["simulate", "mr_ff_observer", "--set", "feedback.Q=[1, 2, 3]"], "feedback.Q has 3 values; it must be 10 values"),
    (["simulate", "open_loop", "--bogus"], "unrecognized arguments: --bogus (see 'multirate-arm simulate --help')"),
    (["simulate", "open_loop", "--set", "plant.k=[1.0, 2.0, 3.0]"], "plant.k has 3 values"),
    (["simulate", "open_loop", "--set", "timing.Ts=0"], "timing.Ts = 0"),
    (["simulate", "open_loop", "--set", "timing.Ts=-0.002"], "must be a positive number"),
    (["simulate", "open_loop", "--set", "plant.k=[0.0, 3000.0]"], "plant.k = [0.0, 3000.0]: every value must be > 0"),
    (["simulate", "open_loop", "--set", "plant.Im=[-1.0, 7e-5]"], "plant.Im"),
    (["simulate", "open_loop", "--set", "plant.Mr2=-1"], "plant.Mr2"),
    (["simulate", "open_loop", "--set", "timing.N=2.5"], "timing.N = 2.5: must be a whole number"),
    (["simulate", "open_loop", "--set", "timing.N=0"], "timing.N = 0: must be a positive integer"),
    (["simulate", "open_loop", "--set", "timing.N=true"], "timing.N"),
    (["simulate", "no_such_scenario"], "unknown scenario 'no_such_scenario'; known: "),
    (["simulate", "open_loop", "--config", "/nonexistent/x.toml"], "does not exist"),
    (["simulate", "open_loop", "--set", "sim.integrator=\"euler_x\""], "sim.integrator = 'euler_x'; allowed:"),
    (["simulate", "open_loop", "--set", "nokey"], "expected KEY=VALUE"),
    (["simulate", "open_loop", "--set", "sim.t_final=[1,"], "is not a TOML value"),
    (["simulate", "open_loop", "--set", "sim.log_period=0.003"], "sim.log_period = 0.003"),
    (["frobnicate"], "invalid choice"),
    (["simulate", "open_loop", "--set", 'plant.urdf="/nonexistent/arm.urdf"'], "plant.urdf = '/nonexistent/arm.urdf': no such file"),
    # extreme values a new user's trial found: a traceback before (an OverflowError choosing the
    # step, numpy's LinAlgError, a memory error allocating terabytes of tables), a hang, a flood of
    # numpy warnings, a wrong exit status, or (where the run never used the value) nothing at all
    (["simulate", "mr_ff_observer", "--set", "timing.Ts=1e308"], "timing.Ts = 1e+308 s is longer than sim.t_final = 2 s"),
    (["analyze", "mr_ff_observer", "--set", "timing.Ts=1e308"], "timing.Ts = 1e+308 s is longer than sim.t_final"),
    (["diagram", "mr_ff_observer", "--set", "timing.Ts=1e308"], "timing.Ts = 1e+308 s is longer than sim.t_final"),
    (["simulate", "open_loop", "--set", "plant.k=[1e308, 1e308]"], "the §3 model overflows double precision"),
    (["simulate", "mr_ff_observer", "--set", 'timing.schedule="auto"', "--set", "timing.base_tick=1e-12"],
     "sim.t_final / timing.base_tick = 2e+12 base ticks; at most 5,000,000"),
    (["simulate", "mr_ff_observer", "--set", "timing.schedule=[[0.0, 0.002, 4], [0.016, 0.004, 4]]",
      "--set", "timing.base_tick=1e-9"], "sim.t_final / timing.base_tick = 2e+09 base ticks"),
    (["simulate", "mr_ff_observer", "--set", "timing.schedule=[[0.0, 0.002, 4], [1e308, 0.004, 4]]"],
     "timing.schedule[1] start time = 1e+308 s is more base ticks than a run may count"),
    (["simulate", "mr_ff_observer", "--set", 'timing.schedule="auto"', "--set", "timing.candidates=[[1e-9, 4]]"],
     "sim.t_final / timing.candidates[0] sub-period = 2e+09 base ticks"),                    # 48 s of swapping
    (["simulate", "mr_ff_observer", "--set", 'timing.schedule="auto"', "--set", "timing.candidates=[[1e308, 4]]"],
     "timing.candidates[0] sub-period = 1e+308 s is longer than sim.t_final"),               # blamed the plant
    (["simulate", "mr_ff_observer", "--set", "sim.max_step=1e-9"], "2e+09 integrator steps; at most 50,000,000"),
    (["simulate", "mr_ff_observer", "--set", "sim.log_period=1e-9"], "2e+09 log rows; at most 5,000,000"),
    (["simulate", "mr_ff_observer", "--set", "sim.t_final=0.3", "--set", "sim.log_period=0.5"],   # one row, max |e| = 0
     "sim.log_period = 0.5 s is longer than sim.t_final = 0.3 s: the run would not reach its second log row"),
    (["simulate", "mr_ff_observer", "--set", "sim.t_final=0.3", "--set", "timing.schedule=[[0.0, 0.5, 4]]"],
     "timing.schedule[0] sub-period = 0.5 s is longer than sim.t_final = 0.3 s: the run would not reach its second sample"),
    (["simulate", "mr_ff_observer", "--set", "sim.q0=100"], "sim.q0 = [100.0, 100.0]: beyond sim.max_abs_angle"),
    (["simulate", "mr_ff_observer", "--set", "sim.q0=1e308"], "beyond sim.max_abs_angle = 20 rad"),   # Drake's Failure
    (["simulate", "mr_ff_observer", "--set", "trajectory.amplitude=1e308"],
     "sim.q0 + trajectory.amplitude reaches 1e+308 rad; a move must stay within ±1000 rad"),
    (["simulate", "mr_ff_observer", "--set", "faults.glitch_t=0.1", "--set", "faults.glitch_counts=nan"],
     "faults.glitch_counts = nan: must be a number of counts"),       # exit 3, and the earlier run replaced
    (["simulate", "mr_ff_observer", "--set", "faults.noise_counts=1e308"], "faults.noise_counts = 1e+308"),
    (["simulate", "mr_ff_observer", "--set", "timing.model_error=1e308"], "timing.model_error = 1e+308: must be a fraction"),
    (["simulate", "mr_ff_observer", "--set", "plant.gravity_vector=[1e308, 1e308, 0]"], "of magnitude at most 1000"),
    (["simulate", "mr_ff_observer", "--set", 'scenario.name="a\\nb"'], "without / or \\ or a control character"),
    (["simulate", "mr_ff_observer", "--set", 'feedback.at_rest="friction"', "--set", "timing.schedule=[[0.0, 0.002, 4]]"],
     'timing.schedule with feedback.at_rest = "friction": not supported'),                    # it diverged
    (["simulate", "mr_ff_observer", "--set", 'model.urdf="nothere.urdf"'], f"model.urdf = '{Path('nothere.urdf').resolve()}': no such file"),
    (["simulate", "mr_ff_observer", "--set", 'plant.urdf="/"'], "plant.urdf = '/' is a folder"),
    (["simulate", "mr_ff_observer", "--set", f'model.urdf="{Path(__file__).parent / "data" / "one_joint_arm.urdf"}"'],
     "model.urdf's arm has 1 controlled joint (shoulder) and the plant's has 2"),   # blamed plant.Im, never set
    (["simulate", "mr_ff_observer", "--set", "plant.m1=-1"], "plant.m1 = -1: must be a positive number"),
    (["simulate", "ptc_linear", "--set", "trajectory.waypoint_times=[0.1, 0.6]"],
     "trajectory.waypoint_times without trajectory.waypoints"),                 # ignored without a word
    (["simulate", "ff_only", "--set", "trajectory.waypoints=[[0.0, 0.0]]", "--set", "trajectory.waypoint_times=[0.1, 0.2]"],
     "trajectory.waypoint_times has 2 values; it needs one time per waypoint (1)"),
    (["simulate", "open_loop", "--config", "a.toml", "--config", "b.toml"], "--config given twice (a.toml and b.toml)"),
    (["sweep", "ptc_linear", "--vary", "timing.Ts=0.002", "--config", "a.toml", "--config", "b.toml"],
     "--config given twice (a.toml and b.toml)"),
    (["montecarlo", "mr_ff_observer", "--config", "a.toml", "--config", "b.toml"], "--config given twice"),
    # a second --out replaced the first without a word (the run went where the last one said)
    *[([*command, "--out", "o1", "--out", "o2"], "--out given twice (o1 and o2); give it once")
      for command in (["simulate", "open_loop"], ["sweep", "ptc_linear", "--vary", "timing.Ts=0.002"],
                      ["montecarlo", "mr_ff_observer"], ["analyze", "mr_ff_observer"], ["schedule", "mr_ff_observer"],
                      ["diagram", "mr_ff_observer"], ["urdf", "mr_ff_observer"], ["animate", "runs/x"],
                      ["reproduce"], ["bench", "--quick"])],
    (["simulate", "passivity_observer", "--set", 'observer.disturbance="both"', "--set", "timing.Ts=0.008",
      "--set", 'sim.plant="linear"', "--set", "disturbance.torque=0.0"],       # ran: its Riccati returned, 1.6 kN m
     'observer.disturbance = "both" with feedback.measurement = "motor"'),
    (["simulate", "mr_ff_link_encoder", "--set", 'timing.schedule="auto"'],      # "in some window (…)", no why
     "no candidate of timing.candidates may run in the window from t = 0 s, where the reference is at rest"),
    # a key given twice by --set: the last one had silently won (the Python API refuses it too)
    (["simulate", "mr_ff_observer", "--set", "timing.Ts=0.001", "--set", "timing.Ts=0.004"],
     "--set timing.Ts given twice (timing.Ts=0.001 and timing.Ts=0.004); give it once"),
    (["sweep", "mr_ff_observer", "--vary", "timing.Ts=0.001,0.002", "--set", "sim.t_final=1.2",
      "--set", "sim.t_final = 1.4"], "--set sim.t_final given twice"),
    (["montecarlo", "mr_ff_observer", "--set", "sim.t_final=1.2", "--set", "sim.t_final=1.4"],
     "--set sim.t_final given twice"),
    (["config", "mr_ff_observer", "--bo\ngus"], "unrecognized arguments: '--bo\\ngus'"),
    # a value with a line break in it is shown escaped: the error stays one line (found by the fuzz test)
    (["diagram", "mr_ff_observer", "--set", "disturbance.side=0", "--set", "disturbance.side=\r"],
     "--set disturbance.side given twice (disturbance.side=0 and 'disturbance.side=\\r'); give it once"),
    (["simulate", "mr_ff_observer", "--set", 'observer.gain="poles"', "--set", 'feedback.at_rest="same"',
      "--set", 'observer.disturbance="both"'], 'observer.disturbance = "both" with feedback.measurement = "motor"'),
])
def test_bad_input_is_one_line_exit_2(args, needle, capsys, tmp_path):
    out = ["--out", str(tmp_path / ("o.svg" if args[0] == "diagram" else "o"))] if args[0] != "frobnicate" else []
    out = [] if "--out" in args else out
    code = main(args + out)
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and err.startswith("multirate-arm: error: "), err
    assert needle in err, err
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.svg").exists()  # nothing written


def test_unreadable_and_invalid_config_files(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[plant\nk = 3")
    assert main(["simulate", "open_loop", "--config", str(bad)]) == 2
    assert "is not valid TOML" in capsys.readouterr().err
    bad.write_bytes(b"\xff\xfe\x00")
    assert main(["simulate", "open_loop", "--config", str(bad)]) == 2
    assert "cannot read config file" in capsys.readouterr().err


def test_a_toml_file_with_a_byte_order_mark_or_a_capital_suffix_is_read(tmp_path, capsys):
    """Some editors start a UTF-8 file with a byte order mark: it was "not valid TOML (at line 1,
    column 1)"; a scenario file MINE.TOML was "a scenario file must end in .toml"."""
    path = tmp_path / "MINE.TOML"
    path.write_bytes(b"\xef\xbb\xbf" + b'[scenario]\nkind = "open_loop"\n[sim]\nt_final = 0.25\n')
    for argv in (["config", str(path)], ["config", "open_loop", "--config", str(path)]):
        assert main(argv) == 0, capsys.readouterr().err
        assert "t_final = 0.25" in capsys.readouterr().out


def test_output_folder_that_is_a_file_or_unwritable(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("keep me")
    assert main(["simulate", "open_loop", "--out", str(f)]) == 2
    assert "exists and is not a folder" in capsys.readouterr().err
    assert f.read_text() == "keep me"
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "old.txt").write_text("previous result")
    ro.chmod(0o500)
    try:
        import os
        if os.access(ro, os.W_OK):  # root ignores permission bits; use a path under a file instead
            target = f / "sub"
        else:
            target = ro
        assert main(["simulate", "open_loop", "--out", str(target)]) == 2
        assert "output folder" in capsys.readouterr().err
    finally:
        ro.chmod(0o700)
    assert (ro / "old.txt").read_text() == "previous result"


def test_console_script_error_has_no_traceback():
    r = run_cli("simulate", "open_loop", "--set", "plant.k=[1.0]")
    assert r.returncode == 2 and "Traceback" not in r.stderr and r.stderr.count("\n") == 1, r.stderr


def test_user_urdf_file(tmp_path, capsys):
    from multirate_arm.systems.plant.arm_plant import shipped_urdf

    good = tmp_path / "arm.urdf"
    good.write_text(shipped_urdf())
    assert main(["simulate", "open_loop", "--out", str(tmp_path / "ok"), "--set", f'plant.urdf="{good}"',
                 "--set", "sim.t_final=0.05"]) == 0
    broken = tmp_path / "broken.urdf"
    broken.write_text(shipped_urdf().replace("spring_2", "gear_2"))
    assert main(["simulate", "open_loop", "--out", str(tmp_path / "no"), "--set", f'plant.urdf="{broken}"']) == 2
    assert "no joint named spring_2" in capsys.readouterr().err
    garbage = tmp_path / "garbage.urdf"
    garbage.write_text("<robot")
    assert main(["simulate", "open_loop", "--out", str(tmp_path / "no"), "--set", f'plant.urdf="{garbage}"']) == 2
    assert "not a URDF" in capsys.readouterr().err
    assert not (tmp_path / "no").exists()


def test_log_ends_at_t_final(tmp_path):
    """The last row is t_final itself (Drake's event times k·T_s can round past t_final + T_s)."""
    for t_final in ("2.0", "0.7"):
        out = tmp_path / t_final
        assert main(["simulate", "open_loop", "--out", str(out), "--set", f"sim.t_final={t_final}"]) == 0
        last = (out / "log.csv").read_text().splitlines()[-1]
        assert abs(float(last.split(",")[0]) - float(t_final)) < 1e-12


def _subcommands() -> list[str]:
    parser = make_parser()
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return sorted(actions[0].choices)


def _exit_code(argv):
    try:
        return main(argv)
    except SystemExit as done:      # argparse's own exit, if main lets it through
        return done.code


def test_subcommands_are_the_documented_ones():
    assert _subcommands() == ["analyze", "animate", "bench", "config", "diagram", "montecarlo", "reproduce",
                              "scenarios", "schedule", "simulate", "sweep", "urdf"]


@pytest.mark.parametrize("command", [None, *_subcommands()])
def test_every_help_exits_0(command, capsys):
    argv = ["--help"] if command is None else [command, "--help"]
    assert _exit_code(argv) == 0
    out, err = capsys.readouterr()
    assert out.startswith(f"usage: multirate-arm{'' if command is None else ' ' + command}") and err == ""


def test_version_from_the_package_metadata(capsys):
    assert _exit_code(["--version"]) == 0
    out = capsys.readouterr().out
    assert out == f"multirate-arm {importlib.metadata.version('multirate-arm')}\n"
    # the metadata is the project's own version
    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert out.split()[1] == pyproject["project"]["version"]


@pytest.mark.parametrize("args", [["scenarios"], ["config", "mr_ff_observer"], ["--help"], ["--version"]])
def test_closed_pipe_is_quiet(args):
    """``multirate-arm scenarios | head -1``: the reader is gone before anything is written."""
    proc = subprocess.Popen([sys.executable, "-m", "multirate_arm.diagrams", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()             # long before the interpreter has started the command
    err = proc.stderr.read().decode()
    # quiet: 141 = 128 + SIGPIPE as for any tool cut off (argparse's --help/--version swallow
    # the error themselves and exit 0), never a traceback
    assert proc.wait(timeout=120) in (0, 141) and err == "", err


def test_simulate_prints_its_headline_metrics(tmp_path):
    out = tmp_path / "ptc"
    r = run_cli("simulate", "ptc_linear", "--out", str(out), "--set", "sim.t_final=0.3",
                "--set", "trajectory.duration=[0.1,0.1]", "--set", "trajectory.t_start=[0.05,0.05]",
                "--set", "feedforward.reference=\"seed\"")
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    files = sorted(str(p) for p in out.iterdir())
    assert sorted(lines[: len(files)]) == files            # first the files written, every one
    m = json.loads((out / "metrics.json").read_text())
    head = lines[len(files):]
    assert len(head) == 3
    for line, j in zip(head, ("joint1", "joint2")):
        mj = m["joints"][j]
        assert line == (f"joint {j[5]}: max |e| {mj['max_error_rad']:.3g} rad ({mj['max_error_counts']:.1f} counts), "
                        f"rms {mj['rms_error_rad']:.3g} rad ({mj['rms_error_counts']:.1f} counts), "
                        f"peak torque {mj['peak_torque_Nm']:.1f} N m")
        # counts are link-encoder counts: 2 pi / 1,382,400 rad each
        assert mj["max_error_counts"] == pytest.approx(mj["max_error_rad"] / (2 * 3.141592653589793 / 1382400))
    assert head[2] == f"real-time factor {m['realtime_factor']:.2f} ({m['wall_time_s']:.2f} s wall)"
    # where the per-joint figures count from: no disturbance here, the move of its --set keys
    assert m["disturbance_t_on_s"] is None and m["reference_move_s"] == pytest.approx([0.05, 0.15])


def test_a_reused_output_folder_keeps_no_figure_of_the_earlier_run(tmp_path, capsys):
    """simulate ptc_linear into a folder that holds an open_loop run: the earlier run's
    response.png/.svg are removed (they sat beside the new run's data), a file of the user's is
    kept; the same for a sweep whose runs all fail after one that plotted two metrics."""
    out = tmp_path / "run"
    assert main(["simulate", "open_loop", "--out", str(out), "--set", "sim.t_final=0.2"]) == 0
    (out / "notes.txt").write_text("mine")
    assert {"response.png", "response.svg"} <= {p.name for p in out.iterdir()}
    assert main(["simulate", "ptc_linear", "--out", str(out), "--set", "sim.t_final=1.2"]) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {"notes.txt", "log.csv", "metrics.json", "config.toml", "angles.png", "angles.svg",
                     "control.png", "control.svg", "error.png", "error.svg"}, names
    sweep = tmp_path / "sweep"
    assert main(["sweep", "ptc_linear", "--vary", "timing.Ts=0.002,0.004", "--jobs", "1", "--out", str(sweep),
                 "--quiet"]) == 0
    assert (sweep / "max_error_rad.png").is_file()
    assert main(["sweep", "ptc_linear", "--vary", "sim.max_abs_angle=0.01", "--jobs", "1", "--out", str(sweep),
                 "--quiet"]) == 3
    assert sorted(p.name for p in sweep.iterdir()) == ["config.toml", "sweep.csv"]
    capsys.readouterr()


def test_a_run_never_overwrites_another_commands_results(tmp_path, capsys, monkeypatch):
    """simulate into a reproduce report's folder, into one of its experiment folders with another
    configuration, or into a sweep's folder; analyze beside a run of another configuration; a
    sweep or a montecarlo into a run's folder or into the report's own studies: one line, exit 2, every file as it was. Allowed: the
    report's experiment rerun with its own configuration (its description aside, which reproduce
    words itself), and a plain simulate after reproduce, which goes to runs/, not results/."""
    report = tmp_path / "results"
    experiment = report / "open_loop"
    assert main(["simulate", "open_loop", "--out", str(experiment), "--set", "sim.t_final=0.2",
                 "--set", 'scenario.description="the report\'s own caption"']) == 0
    (report / "report.md").write_text("# report\n")
    (report / "metrics.json").write_text('{"open_loop": {}}\n')
    sweep = tmp_path / "sweep"
    sweep.mkdir()
    (sweep / "sweep.csv").write_text("run\n0\n")
    run = tmp_path / "run"
    assert main(["simulate", "open_loop", "--out", str(run), "--set", "sim.t_final=0.2"]) == 0
    studied = {"montecarlo": report / "robustness" / "mr_ff_observer_10pct", "sweep": report / "comparison" / "full"}
    for kind, folder in studied.items():     # the report's own studies
        folder.mkdir(parents=True)
        (folder / f"{kind}.csv").write_text("run\n0\n")

    def snapshot():
        return {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}

    before = snapshot()
    cases = [(["simulate", "open_loop", "--out", str(report)], "holds the report of `reproduce` (report.md)"),
             (["simulate", "open_loop", "--out", str(experiment), "--set", "sim.t_final=0.3"],
              "is an experiment of the reproduce report"),
             (["simulate", "open_loop", "--out", str(experiment / "."), "--set", "sim.t_final=0.3"],
              "is an experiment of the reproduce report"),
             (["simulate", "ptc_linear", "--out", str(sweep)], "holds the results of `sweep` (sweep.csv)"),
             (["analyze", "mr_ff_observer", "--out", str(experiment)], "is an experiment of the reproduce report"),
             (["analyze", "mr_ff_observer", "--out", str(run)], "holds a run of another configuration"),
             (["sweep", "open_loop", "--vary", "sim.t_final=0.2,0.3", "--out", str(run), "--quiet"],
              "holds a run (log.csv, config.toml); write the sweep into another folder"),
             (["montecarlo", "mr_ff_observer", "--runs", "2", "--out", str(run), "--quiet"],
              "holds a run (log.csv, config.toml); write the montecarlo into another folder"),
             (["montecarlo", "mr_ff_observer", "--runs", "2", "--out", str(studied["montecarlo"]), "--quiet"],
              f"is part of the reproduce report in {str(report)!r}; write the montecarlo into another folder"),
             (["sweep", "open_loop", "--vary", "sim.t_final=0.2,0.3", "--out", str(studied["sweep"]), "--quiet"],
              f"is part of the reproduce report in {str(report)!r}; write the sweep into another folder")]
    for argv, message in cases:
        capsys.readouterr()
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0] and "Traceback" not in err[0], err
        assert snapshot() == before, argv
    # the experiment's own configuration again (its caption aside): allowed
    assert main(["simulate", "open_loop", "--out", str(experiment), "--set", "sim.t_final=0.2"]) == 0
    # the default folder is runs/SCENARIO, beside (not inside) a report in results/
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "open_loop", "--set", "sim.t_final=0.2"]) == 0
    assert (tmp_path / "runs" / "open_loop" / "log.csv").is_file()
    # a scenario file names its folder by its scenario.name, else by its stem
    (tmp_path / "mine.toml").write_text('[scenario]\nkind = "open_loop"\n[sim]\nt_final = 0.3\n')
    assert main(["simulate", str(tmp_path / "mine.toml")]) == 0
    assert (tmp_path / "runs" / "mine" / "log.csv").is_file()
    (tmp_path / "named.toml").write_text('[scenario]\nkind = "open_loop"\nname = "custom"\n[sim]\nt_final = 0.3\n')
    assert main(["simulate", str(tmp_path / "named.toml")]) == 0
    assert (tmp_path / "runs" / "custom" / "log.csv").is_file()
    # the Python API refuses before it runs
    import multirate_arm as mra
    from multirate_arm.systems.errors import UserInputError

    with pytest.raises(UserInputError, match="holds the results of `sweep`"):
        mra.simulate("open_loop", out=sweep, **{"sim.t_final": 0.2})


def test_a_refused_output_folder_is_the_only_line(tmp_path, capsys):
    """The folder is checked before the build: a refused run printed the design's warning first
    (B_l's condition number at timing.Ts = 0.001) above the refusal."""
    report = tmp_path / "results"
    short = [w for s in ("sim.t_final=0.3", "trajectory.duration=0.15", "disturbance.t_on=0.2") for w in ("--set", s)]
    assert main(["simulate", "mr_ff_observer", *short, "--out", str(report / "mr_ff_observer")]) == 0
    (report / "report.md").write_text("# report\n")
    (report / "metrics.json").write_text('{"mr_ff_observer": {}}\n')
    capsys.readouterr()
    argv = ["simulate", "mr_ff_observer", *short, "--set", "timing.Ts=0.001", "--out", str(report / "mr_ff_observer")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is an experiment of the reproduce report" in err[0], err


def test_a_run_replacing_another_configuration_retires_its_analysis(tmp_path):
    """simulate, analyze and simulate again with the same configuration: the analysis stays beside
    the run; simulate another configuration into that folder: the earlier analysis.json and its
    figures go (they described the configuration replaced), a file of the user's stays. The same
    when the analysis was written first, into a folder of its own."""
    sets = ["--set", "sim.t_final=1.2"]
    analysis = {"analysis.json", "poles.png", "sensitivity.png", "loop_gain.png"}
    for first in ("simulate", "analyze"):
        out = tmp_path / first
        assert main([first, "mr_ff_observer", "--out", str(out), *sets]) == 0
        if first == "simulate":
            assert main(["analyze", "mr_ff_observer", "--out", str(out), *sets]) == 0
        (out / "notes.txt").write_text("mine")
        assert analysis <= {p.name for p in out.iterdir()}
        assert main(["simulate", "mr_ff_observer", "--out", str(out), *sets]) == 0      # the same configuration
        assert analysis <= {p.name for p in out.iterdir()}
        assert main(["simulate", "mr_ff_observer", "--out", str(out), "--set", "timing.Ts=0.004", *sets]) == 0
        names = {p.name for p in out.iterdir()}
        assert not (names & (analysis | {"poles.svg"})), (first, names)
        assert {"notes.txt", "log.csv", "metrics.json", "config.toml"} <= names


def test_reproduce_refuses_a_folder_of_runs_that_are_not_its_own(tmp_path, capsys, monkeypatch):
    """reproduce into a folder whose experiment folder holds a user's run of another configuration
    (no report there): one line, exit 2, before any experiment runs; a folder holding a run
    itself: the same. An experiment folder holding that experiment's own run (a reproduce
    interrupted before its report) is not refused by the check."""
    from multirate_arm.diagrams.outputs.output import check_study_folder
    from multirate_arm.diagrams.studies import reproduce as rp

    out = tmp_path / "results"
    assert main(["simulate", "open_loop", "--out", str(out / "ptc_linear"), "--set", "sim.t_final=0.2"]) == 0
    capsys.readouterr()
    ran = []
    monkeypatch.setattr(rp, "run_experiments", lambda *a, **k: ran.append(1) or [])
    assert main(["reproduce", "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not a reproduce report but" in err[0] and "ptc_linear" in err[0], err
    assert main(["reproduce", "--out", str(out / "ptc_linear"), "--quiet"]) == 2
    assert "holds a run (log.csv, config.toml); write the reproduce into another folder" in capsys.readouterr().err
    assert not ran
    from multirate_arm.diagrams.config import dumps_toml

    mine = rp.EXPERIMENTS[0]
    own = tmp_path / "own" / mine.name
    own.mkdir(parents=True)
    (own / "log.csv").write_text("t\n0\n")
    (own / "config.toml").write_text(dumps_toml(rp.experiment_config(mine)))
    check_study_folder(own.parent, "reproduce", [(mine.name, rp.experiment_config(mine))])   # no error


def test_headline_counts_below_a_tenth_keep_two_digits():
    """A new user's trial: ptc_linear's error, 1e-4 link counts, was printed as "(0.0 counts)"."""
    from multirate_arm.diagrams.cli import headline

    line = headline({"joints": {"joint1": {"max_error_rad": 4.4e-10, "max_error_counts": 9.7e-5,
                                           "rms_error_rad": 1.6e-10, "rms_error_counts": 0.25,
                                           "peak_torque_Nm": 115.0}}})[0]
    assert line == "joint 1: max |e| 4.4e-10 rad (9.7e-05 counts), rms 1.6e-10 rad (0.2 counts), peak torque 115.0 N m"


def test_diagram_into_a_path_below_a_file_names_the_file(tmp_path, capsys):
    """``--out afile/x.svg`` said the folder does not exist; it exists, as a file (as simulate says)."""
    (tmp_path / "afile").write_text("mine")
    assert main(["diagram", "mr_ff_observer", "--out", str(tmp_path / "afile" / "x.svg")]) == 2
    err = capsys.readouterr().err
    assert f"'{tmp_path / 'afile'}' exists and is not a folder" in err and err.count("\n") == 1
    assert (tmp_path / "afile").read_text() == "mine"


def test_a_design_failing_only_on_the_free_arm_is_not_called_unstable_at_rest(tmp_path, capsys):
    """The paper's passivity law (link rates) fails the free-arm certificate (1.0277) and passes the
    held one: the warning said "not certified stable at rest". (On the flagship it diverges, exit 3.)"""
    assert main(["simulate", "mr_ff_observer", "--set", 'feedback.kind="passivity"', "--set",
                 'feedback.passivity_rates="link"', "--set", "sim.t_final=1.2", "--out", str(tmp_path / "o")]) == 3
    warning = next(line for line in capsys.readouterr().err.splitlines() if "not certified" in line)
    assert "not certified stable on the free arm: closed_loop_spectral_radius_free = 1.02" in warning
    assert "closed_loop_spectral_radius_stuck" not in warning


def test_a_folder_that_cannot_take_the_run_is_refused_or_left_as_it_was(tmp_path, capsys, monkeypatch):
    """A folder named log.csv where the run writes its log: refused before the run (one line, exit 2,
    nothing written). A file that cannot be replaced at the end (a locked log.csv, simulated by a
    rename that fails for it): one line, exit 2, and the folder holds the earlier run whole (its log,
    metrics, config and figures), not a mix of two configurations."""
    import os

    blocked = tmp_path / "blocked"
    (blocked / "log.csv").mkdir(parents=True)
    assert main(["simulate", "open_loop", "--out", str(blocked), "--set", "sim.t_final=0.2"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "'log.csv', which is not a file" in err, err
    assert sorted(p.name for p in blocked.iterdir()) == ["log.csv"]
    out = tmp_path / "run"
    assert main(["simulate", "open_loop", "--out", str(out), "--set", "sim.t_final=0.2"]) == 0
    (out / "notes.txt").write_text("mine")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    real_replace = os.replace

    def locked_log(src, dst, *args, **kwargs):
        if Path(src) == out / "log.csv":           # the earlier log cannot be moved aside
            raise PermissionError(1, "Operation not permitted", str(src))
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", locked_log)
    assert main(["simulate", "open_loop", "--out", str(out), "--set", "sim.t_final=0.3"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot replace 'log.csv'" in err and "nothing was changed" in err, err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before   # no staging folder left either
    # and a failure after some files were already moved in is undone too (the last one fails)
    def last_fails(src, dst, *args, **kwargs):
        if Path(dst) == out / "response.svg" and ".staging-" in str(src):
            raise PermissionError(1, "Operation not permitted", str(dst))
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", last_fails)
    assert main(["simulate", "open_loop", "--out", str(out), "--set", "sim.t_final=0.3"]) == 2
    assert "nothing was changed" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_folder_under_any_output_name_is_never_moved_aside(tmp_path):
    """analyze also writes config.toml, which its pre-run check does not name: a folder called
    config.toml (with the user's files in it) makes the commit refuse with one line, and the
    folder and its files stay (it was moved aside with the earlier files and deleted)."""
    from multirate_arm.diagrams.outputs.output import ResultWriter
    from multirate_arm.systems.errors import UserInputError

    out = tmp_path / "a"
    (out / "config.toml").mkdir(parents=True)
    (out / "config.toml" / "precious.txt").write_text("mine")
    writer = ResultWriter(out, kind="analyze")
    writer.path("analysis.json").write_text("{}")
    writer.write_config(load_config("open_loop"))
    with pytest.raises(UserInputError, match="'config.toml', which is not a file.*nothing was changed"):
        writer.commit()
    assert (out / "config.toml" / "precious.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == ["config.toml"]      # no staging folder left


def test_a_failed_commit_whose_new_file_cannot_go_back_removes_it(tmp_path, monkeypatch):
    """The rollback when a file of this run, already moved in, cannot go back into the staging
    folder: where no earlier file takes its place again it is removed, so the folder holds the
    earlier run only, and the message says nothing was changed."""
    import os

    from multirate_arm.diagrams.outputs.output import ResultWriter
    from multirate_arm.systems.errors import UserInputError

    out = tmp_path / "r"
    out.mkdir()
    (out / "log.csv").write_text("old log")
    writer = ResultWriter(out, kind="analyze")
    writer.path("analysis.json").write_text("{}")         # placed first: no earlier counterpart
    writer.path("log.csv").write_text("new log")          # then this one fails to move in
    real_replace = os.replace

    def flaky(src, dst, *args, **kwargs):
        src, dst = Path(src), Path(dst)
        if src.name == "log.csv" and ".staging-" in str(src):
            raise PermissionError(1, "Operation not permitted", str(dst))
        if src == out / "analysis.json" and ".staging-" in str(dst):
            raise PermissionError(1, "Operation not permitted", str(dst))
        return real_replace(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", flaky)
    with pytest.raises(UserInputError, match="cannot replace 'log.csv'.*nothing was changed"):
        writer.commit()
    assert sorted(p.name for p in out.iterdir()) == ["log.csv"] and (out / "log.csv").read_text() == "old log"


def test_a_description_with_a_newline_round_trips_through_the_run_folder(tmp_path, capsys):
    """A new user's trial: scenario.description = "two\\nlines" made `config` print a raw newline
    inside "…" (invalid TOML) and the run's config.toml unreadable (animate refused the folder).
    Control characters are escaped now; the folder's config.toml reads back as the same text."""
    import tomllib

    out = tmp_path / "o"
    assert main(["simulate", "ptc_linear", "--set", 'scenario.description="two\\nlines\\tand a tab"',
                 "--out", str(out)]) == 0
    written = tomllib.loads((out / "config.toml").read_text())
    assert written["scenario"]["description"] == "two\nlines\tand a tab"
    capsys.readouterr()
    assert main(["config", "ptc_linear", "--set", 'scenario.description="a\\nb"']) == 0
    assert tomllib.loads(capsys.readouterr().out)["scenario"]["description"] == "a\nb"


def test_a_schedule_is_refused_with_the_friction_rest_design_only_where_that_design_is_built(tmp_path, capsys):
    """feedback.at_rest = "friction" with a schedule diverged (its slope-scheduled gains do not
    follow one), so it is refused; where no friction-law design is built (the linear plant, a
    model without friction) the run is as it was, and exits 0 (a reviewer found the first
    version of the refusal refusing those too)."""
    schedule = ["--set", "timing.schedule=[[0.0, 0.002, 4]]", "--set", 'feedback.at_rest="friction"']
    assert main(["simulate", "mr_ff_observer", *schedule, "--out", str(tmp_path / "a")]) == 2
    assert 'timing.schedule with feedback.at_rest = "friction": not supported' in capsys.readouterr().err
    for scenario, extra in (("ptc_linear", ['feedback.kind="lqr"']), ("mr_ff_observer", ["plant.friction=false"])):
        sets = [a for e in extra for a in ("--set", e)]
        assert main(["simulate", scenario, *schedule, *sets, "--out", str(tmp_path / scenario)]) == 0


def test_schedule_refuses_a_reproduce_report_folder(tmp_path, capsys):
    """A new user's trial: schedule wrote schedule.json and its figure into a reproduce report's
    root beside report.md. It is refused now, as the other commands refuse a study's folder."""
    report = tmp_path / "report"
    report.mkdir()
    (report / "report.md").write_text("# multirate-arm reproduce report\n")   # a report: these two files
    (report / "metrics.json").write_text('{"mr_ff_observer": {}}')
    assert main(["schedule", "mr_ff_observer", "--out", str(report)]) == 2
    assert "holds the report of `reproduce`" in capsys.readouterr().err and not (report / "schedule.json").exists()


def test_the_scheduled_scenario_takes_an_explicit_schedule_or_none(tmp_path):
    """scheduled_observer sets timing.schedule = "auto"; a --set of [] or of rows was refused there
    ("must be a string (like "auto")"), though both are the key's documented values."""
    for value in ("[]", "[[0.0, 0.002, 4]]"):
        out = tmp_path / str(len(value))
        assert main(["simulate", "scheduled_observer", "--set", f"timing.schedule={value}", "--out", str(out)]) == 0


def test_a_feedforward_beyond_the_torque_limit_is_said(tmp_path, capsys):
    """A new user's trial: a move whose feedforward needs more than the torque limit ran to the
    end with exit 0 and no word (a 1-joint arm 0.46 rad off, u_ff 318 N m against 60 N m). One
    warning line names the joint, the peak and the limit; within the limit nothing is said."""
    assert main(["simulate", "ff_only", "--set", "plant.torque_limit=[100.0, 100.0]", "--out", str(tmp_path / "a")]) == 0
    err = capsys.readouterr().err
    assert "the feedforward asks for up to 143 N m on joint 1 (limit 100): the command saturates" in err, err
    assert "joint 2" not in err.split("feedforward asks")[1].split(":")[0]      # joint 2's 37 N m fits
    assert main(["simulate", "ff_only", "--out", str(tmp_path / "b")]) == 0
    assert "saturates" not in capsys.readouterr().err


def test_the_command_runs_one_blas_thread_unless_the_user_set_another():
    """The command's matrices are small; a second OpenBLAS thread only spins after each call, on
    the core the simulation needs (the symbolic flagship ran 15 % slower after its build). The
    command sets OPENBLAS_NUM_THREADS = 1 before numpy loads OpenBLAS, and keeps a user's value:
    asked of numpy's and scipy's OpenBLAS themselves where they can be found (``blas.blas_threads``)."""
    import os

    code = ("import os; import multirate_arm.diagrams.cli; from multirate_arm.diagrams.blas import blas_threads; "
            "print(os.environ['OPENBLAS_NUM_THREADS'], "
            "*(blas_threads(p) or 'unknown' for p in ('numpy', 'scipy')))")
    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    for given, expected in ((None, "1"), ("2", "2")):
        run_env = env if given is None else {**env, "OPENBLAS_NUM_THREADS": given}
        variable, *threads = subprocess.run([sys.executable, "-c", code], env=run_env, capture_output=True,
                                            text=True, check=True).stdout.split()
        assert variable == expected and all(t in (expected, "unknown") for t in threads), threads


def test_an_option_given_once_is_taken_and_a_default_does_not_count_as_given():
    """--out and --config are refused the second time (above); once, with or without a default
    (reproduce's "results", bench's "benchmark.json"), they are what the user gave."""
    parser = make_parser()
    assert parser.parse_args(["reproduce", "--out", "mine"]).out == "mine"
    assert parser.parse_args(["reproduce"]).out == "results"
    assert parser.parse_args(["bench", "--out", "b.json"]).out == "b.json"
    args = parser.parse_args(["simulate", "open_loop", "--config", "a.toml", "--out", "o"])
    assert (args.config, args.out) == ("a.toml", "o")


def _options(command: str) -> set[str]:
    sub = next(a for a in make_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices[command]
    return {o for a in sub._actions for o in a.option_strings}


@pytest.mark.parametrize("command", [c for c in _subcommands() if "--out" in _options(c)])
def test_an_empty_out_or_config_is_refused_on_every_command(command, tmp_path, capsys, monkeypatch):
    """--out "" (an unset $OUT) wrote into the default folder, replacing the run there; --config ""
    was no file at all: one line naming the option, exit 2, nothing written."""
    monkeypatch.chdir(tmp_path)
    first = {"bench": [], "reproduce": [], "animate": ["run"]}.get(command, ["open_loop"])
    for option in sorted({"--out", "--config"} & _options(command)):
        capsys.readouterr()
        assert _exit_code([command, *first, option, ""]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"{option} '': an empty path; give a " in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_the_readmes_simulate_lines_build_as_written():
    """Every `multirate-arm simulate SCENARIO …` line of the README's "Using it" block names a
    shipped scenario and --set values that build (the waypoints line: a point-to-point move at
    rest at each waypoint, whose reference passes through them at their times)."""
    import shlex

    import numpy as np

    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario

    text = (Path(__file__).parents[1] / "README.md").read_text(encoding="utf-8")
    block = text.split("## Using it", 1)[1].split("```", 2)[1]
    lines = [line.split("   #", 1)[0].strip() for line in block.splitlines()
             if line.startswith("multirate-arm simulate") and ".toml" not in line.split("#", 1)[0]]
    assert len(lines) == 4, lines
    for line in lines:
        words = shlex.split(line)[2:]
        scenario, sets = words[0], [words[k + 1] for k, w in enumerate(words) if w == "--set"]
        scenario_built = build_scenario(load_config(scenario, None, sets))
        if any(s.startswith("trajectory.waypoints=") for s in sets):
            ref = scenario_built.reference.evaluate([0.1, 0.6, 1.2])[0]
            np.testing.assert_allclose(ref, [[0, 0], [0.5, 0.2], [1, 0.5]], atol=1e-12)


def test_a_run_that_diverges_under_saturation_says_the_feedforward_asked_beyond_the_limit(tmp_path, capsys):
    """A 0.4 s move asks the feedforward for up to 495 N m on joint 1 against a 40 N m limit; the
    saturated loop diverges (exit 3, at 0.19 s). The warning that names the cause came only with a
    finished run; it now comes with the divergence too, from the log up to the stop."""
    out = tmp_path / "saturated"
    assert main(["simulate", "mr_ff_observer", "--set", "plant.torque_limit=[40.0, 10.0]", "--set",
                 "trajectory.duration=0.4", "--set", "sim.t_final=1.0", "--out", str(out)]) == 3
    err = capsys.readouterr().err
    assert "the feedforward asks for up to " in err and "on joint 1 (limit 40)" in err
    assert err.index("the feedforward asks for") < err.index("error: simulation diverged")
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["incomplete"] is True and metrics["reference_move_s"] == [0.1, 0.5]
    assert metrics["disturbance_t_on_s"] is None   # the run stopped at 0.19 s, before the step at 0.5 s
