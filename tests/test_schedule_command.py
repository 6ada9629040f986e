"""``multirate-arm schedule``: the automatic schedule of a scenario (DESIGN §9)."""

import json

import numpy as np
import pytest

from multirate_arm.diagrams.cli import main


@pytest.fixture(scope="module")
def flagship_schedule(tmp_path_factory):
    out = tmp_path_factory.mktemp("schedule") / "flag"
    assert main(["schedule", "mr_ff_observer", "--out", str(out)]) == 0
    return json.loads((out / "schedule.json").read_text()), out


def test_schedule_switches_on_frame_boundaries_and_meets_its_predicted_tolerance(flagship_schedule):
    info, out = flagship_schedule
    assert (out / "schedule.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    entries = info["schedule"]
    assert entries[0][0] == 0.0
    for (t0, Ts0, N0), (t1, Ts1, N1) in zip(entries, entries[1:]):
        for frame in (Ts0 * N0, Ts1 * N1):     # a switch is a frame instant of both neighbours
            assert abs(t1 / frame - round(t1 / frame)) < 1e-9
        assert t1 - t0 >= 0.05 - 1e-12        # timing.min_dwell
    chosen = np.asarray(info["chosen_candidate"])
    predicted = np.asarray(info["predicted_max_error_rad"])
    picked = predicted[np.arange(len(chosen)), chosen]
    assert info["within_tolerance"] and np.all(picked <= info["tolerance_rad"])
    # the chosen candidate is the schedule's period in each window
    periods = np.array([c[0] for c in info["candidates"]])
    starts = np.array([e[0] for e in entries])
    for t, k in zip(info["window_starts_s"], chosen):
        assert entries[int(np.searchsorted(starts, t + 1e-12)) - 1][1] == periods[k]


def test_the_schedule_runs_slower_at_rest_and_saves_updates(flagship_schedule):
    info, _ = flagship_schedule
    fixed = info["fixed_controller_updates_per_s"]
    assert info["controller_updates_per_s"] < fixed["2 ms x 4"]         # the flagship's fixed period
    first, last = info["schedule"][0], info["schedule"][-1]
    # at rest the longest period with a certified rest design (4 ms; not 8 ms, DESIGN §7.3, §9) …
    assert first[1] == last[1] == 4e-3
    # … and the longest candidate where the move is smooth
    assert max(row[1] for row in info["schedule"]) == max(c[0] for c in info["candidates"])


def test_bad_candidates_are_one_line_errors(tmp_path, capsys):
    out = tmp_path / "bad"
    assert main(["schedule", "ptc_linear", "--out", str(out), "--set", "timing.candidates=[[0.0015, 4], [0.002, 4]]"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("multirate-arm: error: timing.candidates[1] sub-period") and "\n" not in err
    assert not (out / "schedule.json").exists()


def test_schedule_of_an_open_loop_scenario_is_a_one_line_error(tmp_path, capsys):
    """It said the trajectory ends after sim.t_final (open_loop has none); the folder is not made."""
    out = tmp_path / "ol"
    assert main(["schedule", "open_loop", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "scenario 'open_loop' has scenario.kind = 'open_loop': schedule chooses" in err and err.count("\n") == 1
    assert not out.exists()


@pytest.mark.parametrize("scenario, sets, per_s", [
    # frames T_l = 8 ms (125/s) + sub-samples (500/s) of the feedforward, observer and servo at T_s
    ("mr_ff_observer", [], 125 + 500 + 500 + 500),
    ("mr_ff_observer", ["timing.Ts=0.004"], 62.5 + 250 + 250 + 250),
    ("ptc_linear", [], 125 + 500),                 # feedforward only
    ("fb_observer", [], 500 + 500),                # feedback only
])
def test_controller_updates_in_the_metrics(scenario, sets, per_s):
    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.outputs.runner import controller_update_metrics

    config = load_config(scenario, None, sets)
    m = controller_update_metrics(config)
    assert m["controller_updates_per_s"] == pytest.approx(per_s)
    assert m["controller_updates"] == pytest.approx(per_s * config.sim.t_final)


def test_a_schedule_row_starting_after_the_end_is_warned_about():
    """A schedule row from 2.4 s in a 2 s run never acts; the disturbance and fault times after
    sim.t_final were warned about, the row was not (a new user's trial)."""
    import warnings

    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.wiring.scenario_builders import _warn_events_after_the_end

    late = load_config("mr_ff_observer", None, ["timing.schedule=[[0.0, 0.002, 4], [2.4, 0.004, 4]]"])
    with pytest.warns(UserWarning, match=r"timing.schedule\[1\] \(start 2.4 s\) after sim.t_final = 2 s"):
        _warn_events_after_the_end(late)
    inside = load_config("mr_ff_observer", None, ["timing.schedule=[[0.0, 0.002, 4], [1.6, 0.004, 4]]"])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _warn_events_after_the_end(inside)


@pytest.mark.parametrize("rows, message", [
    ("[[0.0, -0.002, 4]]", "timing.schedule[0] sub-period = -0.002: must be > 0"),
    ("[[0.0, 0.002, 4], [0.1, 0.004, 4]]", "timing.schedule[1] switch time 0.1 s is not a frame boundary"),
])
def test_a_bad_given_schedule_is_the_one_line_error_simulate_gives(tmp_path, capsys, rows, message):
    """A control engineer's trial: the command printed the automatic schedule and exited 0 whatever
    timing.schedule held, rows simulate refuses included; it now checks them as simulate does."""
    out = tmp_path / "bad"
    assert main(["schedule", "mr_ff_observer", "--out", str(out), "--set", f"timing.schedule={rows}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"multirate-arm: error: {message}") and err.count("\n") == 1
    assert not out.exists()
    assert main(["simulate", "mr_ff_observer", "--out", str(tmp_path / "run"), "--set", f"timing.schedule={rows}"]) == 2
    assert capsys.readouterr().err == err


def test_a_given_schedule_is_shown_as_given(tmp_path, capsys):
    """Rows in timing.schedule: the command shows that schedule (rows, updates, figure), not the
    automatic one, and says so; the automatic design's predictions are not given for it."""
    out = tmp_path / "given"
    rows = [[0.0, 0.002, 4], [0.096, 0.004, 4]]
    assert main(["schedule", "mr_ff_observer", "--out", str(out), "--set", f"timing.schedule={rows}"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert printed[:3] == ['the schedule given in timing.schedule (timing.schedule = "auto" shows the automatic one):',
                           "from t = 0 s: T_s = 2 ms, N = 4", "from t = 0.096 s: T_s = 4 ms, N = 4"]
    info = json.loads((out / "schedule.json").read_text())
    assert info["source"] == "timing.schedule" and info["schedule"] == rows
    assert "predicted_max_error_rad" not in info
    # 2 ms x 4 up to 0.096 s, then 4 ms x 4, over the 2 s run: frames, sub-samples, observer, servo
    per_s = ((1 / 0.008 + 3 / 0.002) * 0.096 + (1 / 0.016 + 3 / 0.004) * (2.0 - 0.096)) / 2.0
    assert info["controller_updates_per_s"] == pytest.approx(per_s)
    from multirate_arm.diagrams.cli import make_parser

    text = " ".join(make_parser()._subparsers._group_actions[0].choices["schedule"].format_help().split())
    assert "With a list of [t, T_s, N] rows in timing.schedule it shows that schedule instead" in text
