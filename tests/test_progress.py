"""The progress printer of long work (diagrams/progress.py): its lines and its estimate."""

import pytest

from multirate_arm.diagrams.progress import Progress, duration


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_lines_and_the_estimate_of_the_rest():
    clock, lines = Clock(), []
    p = Progress(4, "sweep", write=lines.append, clock=clock)
    clock.t += 2.0
    assert p.step("run_0000") == "sweep 1/4 run_0000 done, 2.0 s elapsed, ~6.0 s left"   # 2 s × 3 left
    clock.t += 4.0
    p.step("run_0003", "failed")
    assert lines[-1] == "sweep 2/4 run_0003 done, failed, 6.0 s elapsed, ~6.0 s left"    # 3 s × 2 left
    clock.t += 24.0
    p.step("run_0001")
    p.step("run_0002")
    assert lines[-1] == "sweep 4/4 run_0002 done, 30 s elapsed, ~0.0 s left"
    assert p.done("1 failed") == "sweep: 4/4 done in 30 s, 1 failed" and len(lines) == 5


def test_stderr_and_quiet(capsys):
    Progress(2, "montecarlo").step("draw_0000")
    assert capsys.readouterr().err.startswith("montecarlo 1/2 draw_0000 done, ")
    quiet = Progress(2, "montecarlo", quiet=True)
    quiet.step("draw_0000")
    quiet.done()
    assert capsys.readouterr() == ("", "")


def test_durations():
    assert [duration(s) for s in (0.04, 4.14, 17.4, 150.0)] == ["0.0 s", "4.1 s", "17 s", "2.5 min"]
    with pytest.raises(ValueError):
        Progress(-1, "x")
