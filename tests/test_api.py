"""The Python API (``import multirate_arm as mra``): simulate, build, Run, __version__."""

import json
import re
import subprocess
import sys
from importlib.metadata import version

import numpy as np
import pytest

import multirate_arm as mra
import multirate_arm.diagrams.api  # noqa: F401 (mra.diagrams.api below, whatever ran before)
from multirate_arm.diagrams.cli import main

#: a short flagship run (the move in 0.3 s, the disturbance step at 0.4 s)
SHORT = {"sim.t_final": 0.5, "trajectory.duration": [0.3, 0.3], "disturbance.t_on": 0.4}
SHORT_SETS = ["sim.t_final=0.5", "trajectory.duration=[0.3, 0.3]", "disturbance.t_on=0.4"]


def _read_csv(path):
    names = path.read_text().splitlines()[0].split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1)
    return names, {n: data[:, k] for k, n in enumerate(names)}


@pytest.fixture(scope="module")
def run():
    return mra.simulate("mr_ff_observer", **SHORT)


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "flag"
    argv = ["simulate", "mr_ff_observer", "--out", str(out)]
    for s in SHORT_SETS:
        argv += ["--set", s]
    assert main(argv) == 0
    return out


def test_columns_equal_the_cli_log(run, cli_run):
    names, log = _read_csv(cli_run / "log.csv")
    assert run.columns == names
    np.testing.assert_array_equal(run.t, log["t"])
    for name in names:   # the same deterministic simulation, written with 17 digits
        np.testing.assert_array_equal(run[name], log[name], err_msg=name)
    assert isinstance(run["q1"], np.ndarray) and "q1_hat" in run and "nope" not in run
    with pytest.raises(KeyError, match="no column 'nope'"):
        run["nope"]


def test_metrics_equal_the_cli_metrics(run, cli_run):
    written = json.loads((cli_run / "metrics.json").read_text())
    timing = {"wall_time_s", "realtime_factor"}          # measured, differ between two runs
    assert set(run.metrics) == set(written)
    assert {k: v for k, v in run.metrics.items() if k not in timing} == \
        {k: v for k, v in written.items() if k not in timing}
    # and the figures describe this run: max error of joint 1 from its own columns
    e = np.max(np.abs(run["q1_ref"] - run["q1"]))
    assert run.metrics["joints"]["joint1"]["max_error_rad"] == pytest.approx(e, rel=1e-12)


def test_overrides_reach_the_configuration_and_the_run():
    config = mra.diagrams.api.configure("mr_ff_observer", **{"timing.Ts": 0.001}, plant__friction=False,
                                        disturbance__torque=np.array([1.0, 0.5]), sim__q0=(0.1, -0.1),
                                        **{"trajectory.waypoints": [[0.1, -0.1], [0.2, 0.0]]})
    assert config.timing.Ts == 0.001 and config.plant.friction is False
    assert config.disturbance.torque == (1.0, 0.5) and config.sim.q0 == (0.1, -0.1)
    assert config.trajectory.waypoints == ((0.1, -0.1), (0.2, 0.0))


def test_override_runs_with_it(run):
    assert run.config.sim.t_final == 0.5 and run.t[-1] == pytest.approx(0.5)
    slow = mra.simulate("mr_ff_observer", **SHORT, **{"timing.Ts": 0.004})
    assert slow.config.timing.Ts == 0.004 and slow.metrics["sub_period_s"] == 0.004
    np.testing.assert_allclose(np.diff(slow.t), 0.004, rtol=1e-9)     # log rows at T_s


def test_bad_key_is_the_cli_error(capsys):
    assert main(["config", "mr_ff_observer", "--set", "timing.Tx=0.001"]) == 2
    cli = capsys.readouterr().err.strip().removeprefix("multirate-arm: error: ")
    with pytest.raises(mra.UserInputError) as err:
        mra.simulate("mr_ff_observer", **{"timing.Tx": 0.001})
    assert str(err.value) == cli and "unknown key 'timing.Tx'" in cli
    with pytest.raises(mra.UserInputError, match="must be a number"):
        mra.build("mr_ff_observer", **{"timing.Ts": "fast"})
    with pytest.raises(mra.UserInputError, match=r"a key is TABLE.NAME"):
        mra.simulate("mr_ff_observer", Ts=0.001)
    with pytest.raises(mra.UserInputError, match=r"timing.Ts = \{'a': 1\}: must be a number"):   # a dict: a TOML table
        mra.simulate("mr_ff_observer", **{"timing.Ts": {"a": 1}})
    with pytest.raises(mra.UserInputError, match="unknown scenario 'nope'"):
        mra.simulate("nope")


def test_build_drives_the_same_simulation(run):
    built = mra.build("mr_ff_observer", **SHORT)
    diagram, context, scenario, config = built
    assert diagram.GetSubsystemByName("fused_controller") is not None and config.sim.t_final == 0.5
    sim = built.simulator()
    sim.Initialize()
    sim.AdvanceTo(0.2)
    log = built.log(0.2 - 0.002)   # held signals are known one period after their row
    n = len(log["t"])
    assert n == 100
    for name in ("q1", "q2", "tau1", "q1_hat", "q1_ref"):
        np.testing.assert_allclose(log[name], run[name][:n], rtol=0, atol=1e-12, err_msg=name)


def test_analyze_and_configure():
    info = mra.analyze("mr_ff_observer", **{"observer.friction_at_rest": True})
    assert info["plants"]["stuck"]["stable"] and info["period_s"] == 0.002   # at-rest model: stable
    assert mra.configure("ff_only", plant__friction=False).plant.friction is False


def test_plot_returns_the_standard_figures(run):
    import matplotlib.pyplot as plt

    from multirate_arm.diagrams.outputs import plotting

    figs = run.plot()
    assert len(figs) == 3
    ylabels = [fig.axes[0].get_ylabel() for fig in figs]
    assert "link angle" in ylabels[0] and "torque" in ylabels[1] and "tracking error" in ylabels[2]
    # simulate's figures, not a plainer version (which had no headline, no encoder-count axes and
    # no event marks): each titled with what it shows, the counts axes, the disturbance step marked
    angles, control, error = figs
    for fig, stem in zip(figs, ("angles", "control", "error")):
        assert fig._suptitle.get_text().split("\n")[0] == plotting.HEADLINES[stem]
    assert any(c.get_ylabel().endswith("[link-encoder counts]") for ax in angles.axes for c in ax.child_axes)
    t_on = run.config.disturbance.t_on
    for fig in (control, error):
        assert any(len(line.get_xdata()) == 2 and line.get_xdata()[0] == t_on == line.get_xdata()[1]
                   for line in fig.axes[0].get_lines())
    plt.close("all")


def test_save_writes_what_simulate_writes(run, cli_run, tmp_path):
    written = run.save(tmp_path / "saved", figures=False)   # (the figures: runner.write_figures)
    assert sorted(p.name for p in written) == ["config.toml", "log.csv", "metrics.json"]
    assert (tmp_path / "saved" / "log.csv").read_bytes() == (cli_run / "log.csv").read_bytes()
    assert (tmp_path / "saved" / "config.toml").read_text() == (cli_run / "config.toml").read_text()
    assert json.loads((tmp_path / "saved" / "metrics.json").read_text()) == run.metrics


def test_version_and_lazy_import():
    assert mra.__version__ == version("multirate-arm")
    code = ("import sys, multirate_arm as m; v = m.__version__; "
            "print(v, 'pydrake' in sys.modules, 'matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == [version("multirate-arm"), "False", "False"]
    with pytest.raises(AttributeError):
        mra.no_such_function


def test_the_flagship_imports_no_scipy_module_it_does_not_use():
    """Issue 16's lazy imports: building and running the flagship imports neither scipy.signal
    (ZPETC only, 0.35 s) nor scipy.optimize (pole matching only, 0.3 s); a ZPETC run does. The
    import of the runner fell from 0.93 to 0.38 s (this machine)."""
    code = ("import sys; from multirate_arm.diagrams.config import load_config; "
            "from multirate_arm.diagrams.outputs.runner import simulate_config; "
            "simulate_config(load_config(sys.argv[1], None, ['sim.t_final=1.2'])); "
            "print('scipy.signal' in sys.modules, 'scipy.optimize' in sys.modules)")
    for scenario, expected in (("mr_ff_observer", ["False", "False"]), ("zpetc_observer", ["True", "True"])):
        out = subprocess.run([sys.executable, "-c", code, scenario], capture_output=True, text=True, check=True)
        assert out.stdout.split() == expected, (scenario, out.stdout, out.stderr[-500:])


def test_a_diverging_run_raises_the_exported_simulation_diverged():
    """README: a diverging run raises mra.SimulationDiverged (it was not exported) with the partial
    Run as its run attribute (the 0.1 rad bound is crossed during the 1 rad move)."""
    with pytest.raises(mra.SimulationDiverged, match="simulation diverged at t = ") as err:
        mra.simulate("ptc_linear", **{"sim.max_abs_angle": 0.1})
    assert 0 < err.value.run.t[-1] < 1.1 and "SimulationDiverged" in mra.__all__



def test_a_diverged_run_saved_from_python_has_its_figures_marked_as_the_command_line_writes(tmp_path):
    """The command line writes a diverged run's figures (marked, up to the stop); `simulate(…,
    out=)` wrote only log.csv, metrics.json and config.toml."""
    out = tmp_path / "diverged"
    with pytest.raises(mra.SimulationDiverged):
        mra.simulate("ptc_linear", out=out, **{"sim.max_abs_angle": 0.1})
    assert {p.name for p in out.iterdir()} >= {"log.csv", "metrics.json", "config.toml", "angles.png", "error.svg"}
    assert json.loads((out / "metrics.json").read_text())["incomplete"] is True
    assert "diverged at t = " in (out / "angles.svg").read_text()


@pytest.mark.parametrize("call, needle", [
    (lambda: mra.configure(None), "scenario = None: must be a scenario name or a scenario .toml file"),
    (lambda: mra.configure(3), "scenario = 3: must be"),
    (lambda: mra.simulate("ptc_linear", {"timing.Ts": 0.001}),
     "config_file = {'timing.Ts': 0.001}: must be a .toml file or None (str or pathlib.Path); overrides are keyword arguments"),
    (lambda: mra.simulate("ptc_linear", None, 5), "out = 5: must be a folder or None"),
    (lambda: mra.configure("ptc_linear", **{"timing.Ts": 0.001, "timing__Ts": 0.004}),
     "override timing.Ts is given twice ('timing.Ts' and 'timing__Ts')"),
])
def test_api_arguments_of_the_wrong_type_are_one_line_errors(call, needle):
    """A Path, None, a number, or overrides passed positionally gave AttributeError / TypeError
    tracebacks from deep inside; now a UserInputError naming the argument and what it takes."""
    with pytest.raises(mra.UserInputError) as err:
        call()
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_a_scenario_file_may_be_a_path(tmp_path):
    from pathlib import Path

    path = Path(__file__).parents[1] / "diagrams" / "scenarios" / "ptc_linear.toml"
    assert mra.configure(path) == mra.configure(str(path))


def test_a_new_users_api_mistakes_and_conveniences(tmp_path, monkeypatch):
    """A new user's trial of the API: a Path for plant.urdf was refused; a string with a newline
    failed with a message about --set; iterating a Run raised KeyError 'no column 0'; save("")
    wrote into the working directory; a bare key (t_final=) and config=/out_dir= got no hint;
    Built.log("0.1") and save(figures="no") ended in a TypeError or did the unexpected."""
    from pathlib import Path

    from multirate_arm.systems.errors import UserInputError

    urdf = Path(__file__).parent / "data" / "table1_arm.urdf"
    assert mra.diagrams.api.configure("mr_ff_observer", **{"plant.urdf": urdf}).plant.urdf == str(urdf)
    text = 'two "lines"\n\tand a \\ backslash'
    assert mra.diagrams.api.configure("mr_ff_observer", **{"scenario.description": text}).scenario.description == text
    for kwargs, needle in (({"t_final": 1.2}, "did you mean sim__t_final?"),
                           ({"config": "my.toml"}, "did you mean the argument config_file=...?"),
                           ({"out_dir": "x"}, "did you mean the argument out=...?")):
        with pytest.raises(UserInputError, match=re.escape(needle)):
            mra.simulate("ptc_linear", **kwargs)
    run = mra.simulate("ptc_linear")
    assert list(run) == run.columns and len(run) == len(run.columns) and dict(run)["t"] is run.t
    monkeypatch.chdir(tmp_path)
    with pytest.raises(UserInputError, match="out = '': empty; give a folder"):
        run.save("")
    with pytest.raises(UserInputError, match="figures = 'no': must be True or False"):
        run.save("runs/x", figures="no")
    assert list(tmp_path.iterdir()) == []
    built = mra.build("ptc_linear")
    for bad in ("0.1", float("nan"), -1.0):   # nan and -1 returned empty columns
        with pytest.raises(UserInputError, match=r"log\(t_final = .*\): must be a finite time >= 0"):
            built.log(bad)


def test_run_columns_and_table_values_from_python():
    """A new user's trial: run["nope"] raised a bare KeyError and run[1:3] "unhashable type";
    a dict for a table key (plant.locked_positions, as --set takes {joint_7 = 0.2}) was refused
    as "not a configuration value". Now one-line UserInputErrors (the missing column a KeyError
    too), and the dict is the TOML table it stands for."""
    from pathlib import Path

    run = mra.simulate("ptc_linear")
    with pytest.raises(mra.UserInputError, match="no column 'nope'; columns: t, ") as err:
        run["nope"]
    assert isinstance(err.value, KeyError)
    for key in (slice(1, 3), ["q1", "q2"]):
        with pytest.raises(mra.UserInputError, match=r"give one column name \(a string\), e.g. run\['q1'\]"):
            run[key]
    urdf = Path(__file__).parent / "data" / "seven_joint_arm.urdf"
    per_joint = {f"plant.{k}": v for k, v in dict(Im=1e-4, n=100, k=1e4, Dm=5, dn=5, Dr=2, DmC=2, DrC=2).items()}
    config = mra.configure("mr_ff_observer", **{"plant.urdf": urdf, "plant.locked_positions": {"joint_7": 0.2},
                                                "plant.joints": [f"joint_{i}" for i in range(1, 7)],
                                                "disturbance.torque": 0.0, **per_joint})
    assert config.plant.locked_positions == (("joint_7", 0.2),) and config.num_joints == 6


def test_analyze_says_it_takes_no_out():
    """mra.analyze(..., out=...) said "override 'out': a key is TABLE.NAME"."""
    with pytest.raises(mra.UserInputError, match=r"analyze\(out=...\): analyze returns the analysis and writes nothing"):
        mra.analyze("mr_ff_observer", out="somewhere")


def test_a_simulator_driven_from_python_refuses_to_go_back_in_time():
    """A new user's trial: built.simulator().AdvanceTo(0.2) then AdvanceTo(0.1) aborted the Python
    process (Drake's DRAKE_DEMAND on the boundary time): in a notebook, the kernel. One line now,
    and the simulator goes on from where it was."""
    built = mra.build("ff_only", **{"sim.t_final": 1.2})
    sim = built.simulator()
    sim.AdvanceTo(0.2)
    for t in (0.1, float("nan"), "0.3"):
        with pytest.raises(mra.UserInputError, match=r"a simulator only advances, to a finite time at or after its "
                                                     r"context's t = 0.2 s"):
            sim.AdvanceTo(t)
    assert sim.AdvanceTo(0.3).succeeded() and built.context.get_time() == pytest.approx(0.3)


def test_an_empty_path_is_refused_before_anything_runs(monkeypatch):
    """simulate(out="") (an unset variable) is refused in one line before the run, as the command
    line refuses --out "" (the run had gone through first)."""
    from multirate_arm.diagrams.outputs import runner

    def never(config):
        raise AssertionError("the run started")

    monkeypatch.setattr(runner, "simulate_config", never)
    with pytest.raises(mra.UserInputError, match=r"^out = '': empty; give a folder or None$"):
        mra.simulate("ptc_linear", out="")
    with pytest.raises(mra.UserInputError, match=r"^out = '  ': empty; give a folder or None$"):
        mra.simulate("ptc_linear", out="  ")
    with pytest.raises(mra.UserInputError, match=r"^config_file = '': empty; give a .toml file or None$"):
        mra.simulate("ptc_linear", "")
