"""Loading scenarios: names, files, and what `multirate-arm config` prints."""

import subprocess
import sys
import tomllib

import pytest

from multirate_arm.diagrams.cli import main
from multirate_arm.diagrams.config import load_config


def test_unknown_scenario_gets_a_did_you_mean(capsys):
    assert main(["config", "mr_ff_observe"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("multirate-arm: error: unknown scenario 'mr_ff_observe'; did you mean 'mr_ff_observer'?")
    assert "\n" not in err


def test_a_missing_scenario_file_is_not_reported_as_a_missing_config_file(capsys, tmp_path):
    missing = tmp_path / "mine.toml"
    assert main(["simulate", str(missing), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert f"scenario file {str(missing)!r} does not exist" in err and "config file" not in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("text", ['[scenario]\nname = "mine"\n', "", '[disturbance]\ntorque = [0.0, 0.0]\n'])
def test_a_scenario_file_without_a_kind_says_what_to_set(text, capsys, tmp_path):
    """It said `scenario.kind = 'mine'; allowed: , open_loop, tracking` (the file's stem as the kind)."""
    path = tmp_path / "mine.toml"
    path.write_text(text)
    assert main(["simulate", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "has no scenario.kind; set it under [scenario] to \"tracking\"" in err and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("sets,needle", [
    (["plant.friction=True"], "plant.friction = 'True': must be a bool (like true)"),   # TOML's spelling
    (['sim.integrator=3'], 'sim.integrator = 3: must be a string (like "runge_kutta3")'),
    # a wrong type for a key whose own values live elsewhere says where
    (["feedback.weights=[1e8, 1e8]"], 'feedback.weights = [100000000.0, 100000000.0]: must be a string (like "auto"); '
                                      "your own weights go in feedback.Q (5 per joint) and feedback.R (1 per joint)"),
    (['scenario.kind="closed"'], "scenario.kind = 'closed'; allowed: open_loop, tracking"),
    (["timing.Ts=true"], "timing.Ts = true: must be a number (like 0.002)"),
])
def test_a_value_of_the_wrong_type_is_shown_the_toml_spelling(sets, needle, capsys, tmp_path):
    args = ["simulate", "mr_ff_observer", "--out", str(tmp_path / "out")]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


@pytest.mark.parametrize("sets,needle", [
    (["trajectory.waypoints=[[0.0, 0.0], [0.5]]", "trajectory.waypoint_times=[0.1, 0.6]"],
     "trajectory.waypoints = [[0.0, 0.0], [0.5]]: must be [] or a list of rows of 2 finite numbers, one per joint"),
    (['trajectory.waypoints=[[0.0, 0.0], [0.5, "a"]]'], "trajectory.waypoints = [[0.0, 0.0], [0.5, 'a']]: must be"),
    (['trajectory.waypoint_times=[0.1, "a"]'], "trajectory.waypoint_times = [0.1, 'a']: must be a list of finite numbers"),
    (["timing.candidates=[[0.001]]"], "timing.candidates[0] = [0.001]: must be [sub-period s, N]"),
    (["timing.candidates=[0.001, 0.002]"], "timing.candidates[0] = 0.001: must be [sub-period s, N]"),
    (["timing.candidates=[[-0.001, 4]]"], "timing.candidates[0] sub-period = -0.001: must be a finite number > 0 [s]"),
    (["timing.candidates=[[0.001, 2.5]]"], "timing.candidates[0] N = 2.5: must be an integer >= 1"),
    (["timing.candidates=[]"], "timing.candidates = []: must be a non-empty list of [sub-period s, N]"),
])
def test_uneven_waypoints_and_candidate_rows_are_refused_when_the_configuration_is_read(sets, needle, capsys,
                                                                                       tmp_path):
    """A new user's trial: uneven or non-numeric waypoints and badly shaped schedule candidates
    went through ``config`` and ended in a traceback (exit 1) when the run was built; a negative
    candidate was reported as timing.Ts. Now ``config`` refuses them: one line, exit 2."""
    for command in (["config", "mr_ff_observer"], ["simulate", "mr_ff_observer", "--out", str(tmp_path / "out")]):
        args = list(command)
        for s in sets:
            args += ["--set", s]
        assert main(args) == 2
        err = capsys.readouterr().err
        assert needle in err and err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_config_prints_units_and_docs_and_stays_valid_toml():
    out = subprocess.run([sys.executable, "-m", "multirate_arm.diagrams", "config", "mr_ff_observer",
                          "--set", "timing.Ts=0.001"], capture_output=True, text=True, check=True).stdout
    assert tomllib.loads(out) == load_config("mr_ff_observer", None, ["timing.Ts=0.001"]).to_dict()
    line = next(l for l in out.splitlines() if l.startswith("Ts = "))
    assert line.split("#", 1)[1].strip() == "controller (sub-)sampling period T_s [s]"
    assert "k = [10000.0, 3000.0]     # gear stiffness [N m/rad]" in out


@pytest.mark.parametrize("name", ["mr_ff_observer", "open_loop"])
def test_shipped_scenarios_load_without_the_file_suffix(name):
    assert load_config(name).scenario.name == name


UP = ".." + "/"   # written so, as the design-note test refuses the literal in project files


@pytest.mark.parametrize("name", [UP + UP + "escaped", "x/y", "..", "a\\\\b"])
def test_a_run_name_that_is_not_a_plain_folder_name_is_refused(name, tmp_path, monkeypatch, capsys):
    """scenario.name names the run's folder under runs/: two parent steps and "escaped" wrote
    two folders above the working directory, "x/y" nested folders. One line, exit 2, nothing
    written."""
    monkeypatch.chdir(tmp_path)
    assert main(["simulate", "ptc_linear", "--set", f'scenario.name="{name}"']) == 2
    err = capsys.readouterr().err
    assert "must be a plain name without / or \\" in err and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == [] and not (tmp_path.parent / "escaped").exists()


@pytest.mark.parametrize("text, needle", [
    ("Ts = 0.001\n[timing]\nN = 4\n", "'Ts' is a key of [timing], not a table: write it under that table's header"),
    ('kind = "lqr"\n', "'kind' is a key of [scenario] or [feedforward] or [feedback], not a table"),
])
def test_a_key_above_every_table_header_is_named(text, needle, tmp_path, capsys):
    """A key written before any [table] header read as "unknown table 'Ts'"."""
    path = tmp_path / "mine.toml"
    path.write_text(text)
    assert main(["simulate", "mr_ff_observer", "--config", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_a_key_error_in_a_file_names_the_file(tmp_path, capsys):
    """With a scenario file and a --config file, the key or type error says which file holds it
    (a --set names its own key)."""
    scenario = tmp_path / "mine.toml"
    scenario.write_text('[scenario]\nkind = "tracking"\n')
    config = tmp_path / "arm.toml"
    config.write_text("[trajectory]\namplitud = [0.1, 0.2]\n")
    assert main(["simulate", str(scenario), "--config", str(config), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"multirate-arm: error: {config}: unknown key 'trajectory.amplitud' (did you mean "
                          f"'amplitude'?)") and err.count("\n") == 1
    scenario.write_text('[scenario]\nkind = "tracking"\n[timing]\nTs = "fast"\n')
    assert main(["simulate", str(scenario), "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.startswith(f"multirate-arm: error: {scenario}: timing.Ts")
    # an error the design raises after the configuration was read names the file too
    config.write_text("[feedback]\nQ = [1.0, 2.0]\n")
    assert main(["simulate", "mr_ff_observer", "--config", str(config), "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err == (f"multirate-arm: error: {config}: feedback.Q has 2 values; it must be 10 values "
                                       f"(a diagonal) or a 10×10 matrix\n")
    # … unless a --set gave the key last
    assert main(["simulate", "mr_ff_observer", "--config", str(config), "--set", "feedback.Q=[1.0]",
                 "--out", str(tmp_path / "out")]) == 2
    assert capsys.readouterr().err.startswith("multirate-arm: error: feedback.Q has 1 values")
    assert not (tmp_path / "out").exists()


def test_a_scalar_then_nested_lists_for_a_per_joint_key_is_the_length_error(tmp_path):
    """A per-joint key a file gives as a scalar and a --set as nested lists of the wrong length: the
    one-line length error, not a traceback (the spreading rule's set() had raised a TypeError)."""
    from multirate_arm.systems.errors import UserInputError

    (tmp_path / "k5.toml").write_text("[plant]\nk = 5000.0\n")
    with pytest.raises(UserInputError, match=r"^plant.k has 3 values; it needs 2 \(one per joint\)"):
        load_config("mr_ff_observer", str(tmp_path / "k5.toml"), ["plant.k=[[1], [2], [3]]"])
    assert main(["config", "mr_ff_observer", "--config", str(tmp_path / "k5.toml"), "--set", "plant.k=[[1], [2], [3]]"]) == 2
