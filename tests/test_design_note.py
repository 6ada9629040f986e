"""The design note DESIGN.md: every § cited in the repository exists, nothing points outside the
repository for it, the tests it cites exist, and its metric definitions cover what the code writes."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
NOTE = ROOT / "DESIGN.md"
THIS = Path(__file__).resolve()

#: text files of the project (code, tests, notebooks, docs, configuration); generated or
#: installed trees are skipped.
SUFFIXES = {".py", ".md", ".toml", ".ipynb", ".txt", ".cfg", ".ini", ".yml", ".yaml", ".sh"}
SKIP_DIRS = {".git", ".venv", "venv", "__pycache__", "build", "dist", "results", "out",
             ".pytest_cache", ".ipynb_checkpoints", "figures", "node_modules"}

CITATION = re.compile(r"§\s?(\d+(?:\.\d+)?)(?:\s?[–-]\s?§\s?(\d+))?")
HEADING = re.compile(r"^#{2,4} §(\d+(?:\.\d+)?) ", re.MULTILINE)


def project_files() -> list[Path]:
    files = []
    for path in sorted(ROOT.rglob("*")):
        rel = path.relative_to(ROOT)
        if any(part in SKIP_DIRS or part.endswith(".egg-info") for part in rel.parts[:-1]):
            continue
        if any(part.startswith(".") and part != ".ci" for part in rel.parts[:-1]):
            continue
        if path.is_file() and (path.suffix in SUFFIXES or rel.parts[0] == ".ci"):
            files.append(path)
    return files


def text_of(path: Path) -> str:
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".ipynb":   # the cells' text, whatever JSON escaping the file uses
        cells = json.loads(text)["cells"]
        return "\n".join("".join(c["source"]) if isinstance(c["source"], list) else c["source"] for c in cells)
    return text


def note_text() -> str:
    return NOTE.read_text(encoding="utf-8")


def headings() -> set[str]:
    return set(HEADING.findall(note_text()))


def test_design_note_sits_at_the_repository_root():
    """A user who clones or installs from git finds the note beside README.md and pyproject.toml,
    with the twelve sections the project cites, in order."""
    assert NOTE.is_file() and (ROOT / "README.md").is_file() and (ROOT / "pyproject.toml").is_file()
    top = [h for h in HEADING.findall(note_text()) if "." not in h]
    assert top == [str(i) for i in range(1, 13)], top
    titles = dict(re.findall(r"^## §(\d+) (.+)$", note_text(), re.MULTILINE))
    topics = {"1": "plant", "2": "sensors", "3": "lifting", "4": "feedforward", "5": "reference",
              "6": "observer", "7": "feedback", "8": "metrics", "9": "sampling schedule", "10": "urdf",
              "11": "corrections", "12": "map of the code"}
    for number, word in topics.items():
        assert word in titles[number].lower(), (number, titles[number])
    # README and the systems package point at it by its place in the repository.
    assert "[`DESIGN.md`](DESIGN.md)" in (ROOT / "README.md").read_text(encoding="utf-8")
    assert "DESIGN.md`` at the repository root" in (ROOT / "systems" / "__init__.py").read_text(encoding="utf-8")


def test_every_cited_section_is_a_heading():
    """Every §N / §N.M (and every section of a range §N–§M) cited in code, tests, notebooks,
    README, TOML comments and the note itself is a heading of DESIGN.md."""
    known = headings()
    cited: dict[str, set[str]] = {}
    for path in project_files():
        for first, last in CITATION.findall(text_of(path)):
            numbers = [first]
            if last:
                numbers += [str(k) for k in range(int(float(first)) + 1, int(last) + 1)]
            for number in numbers:
                cited.setdefault(number, set()).add(str(path.relative_to(ROOT)))
    # The scan really reads the project: §3 alone is cited in a dozen modules and tests.
    assert len(cited.get("3", ())) >= 10, cited.get("3")
    missing = {n: sorted(where) for n, where in cited.items() if n not in known}
    assert not missing, f"cited but not a heading of DESIGN.md: {missing}"


def test_no_pointer_outside_the_repository():
    """No file names the steering folder, the seed text or any other path outside the
    repository for the design note; DESIGN.md is always named relative to the root."""
    forbidden = [re.compile(p) for p in (r"\bshared/", r"\bseeds/", r"/work/", r"\.\./",
                                         r"[\w.~-]*/DESIGN\.md", r"shared[\\/]DESIGN")]
    hits = []
    for path in project_files():
        if path == THIS:
            continue
        for lineno, line in enumerate(text_of(path).splitlines(), start=1):
            for pattern in forbidden:
                if pattern.search(line):
                    hits.append(f"{path.relative_to(ROOT)}:{lineno}: {line.strip()[:100]}")
    assert not hits, "\n".join(hits)


def test_tests_cited_by_the_note_exist():
    """§11 proves each correction with a test: every tests/<file>.py::<name> it names exists."""
    cited = re.findall(r"`(tests/test_\w+\.py)::(test_\w+)`", note_text())
    assert len(cited) >= 30
    missing = []
    for file, name in cited:
        path = ROOT / file
        if not path.is_file() or not re.search(rf"^def {name}\(", path.read_text(encoding="utf-8"), re.MULTILINE):
            missing.append(f"{file}::{name}")
    assert not missing, missing


def _metrics_section() -> str:
    text = note_text()
    start = text.index("### §8.2")
    return text[start:text.index("## §9", start)]


def test_metric_keys_written_by_the_code_are_defined_in_section_8():
    """Every key metrics.json can hold (per joint and per run) is defined in §8.2."""
    from multirate_arm.diagrams.outputs import metrics as mx
    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.outputs.runner import fault_detection

    t = np.arange(0, 1.0, 0.002)
    columns = {"t": t}
    for i in (1, 2):
        columns.update({f"q{i}": 0.01 * np.sin(t), f"q{i}_ref": np.zeros_like(t), f"phi{i}": np.zeros_like(t),
                        f"dq{i}": np.zeros_like(t), f"tau{i}": np.cos(t), f"q{i}_hat": np.zeros_like(t),
                        f"residual{i}": 1e-6 * t})
    columns["fault_flag"] = (t > 0.5).astype(float)
    keys = set(mx.tracking_metrics(columns, 0.008, 4.5e-6, 0.3, (0.1, 0.6))["joint1"])
    keys |= set(mx.open_loop_metrics(columns)["joint1"])
    result = type("R", (), dict(wall_time_s=1.0, t_final=1.0, integrator_steps=1, derivative_evaluations=1))
    keys |= set(mx.run_metrics(result))
    keys |= set(fault_detection(load_config("mr_ff_observer", None, ["faults.glitch_t=0.4"]), columns))
    # per-run facts and the diverged-run keys (runner.simulate_config, tracking_diagram)
    keys |= {"scenario", "kind", "frame_period_s", "sub_period_s", "N", "cond_Bl", "incomplete", "error"}
    section = _metrics_section()
    undefined = sorted(k for k in keys if f"`{k}`" not in section)
    assert not undefined, f"metrics.json keys without a definition in DESIGN §8.2: {undefined}"


@pytest.mark.parametrize("key", ["rms_error_rad", "max_error_frames_rad", "recovery_time_s"])
def test_section_8_definitions_match_the_code(key):
    """The §8.2 wording of three non-obvious metrics against the code on a hand-made log:
    RMS over every logged instant, maximum over frame instants only, recovery until |e| stays
    below 10 counts (after the last sample at or above them)."""
    from multirate_arm.diagrams.outputs import metrics as mx

    count = 1e-6
    t = np.arange(11) * 0.002                                   # frames every 0.008 s: t = 0, 0.008, 0.016
    e = np.array([0, 3, 0, 0, 1, 50, 20, 5, 2, 0, 0]) * count   # e = q_d − q
    columns = {"t": t, "q1": -e, "q1_ref": np.zeros_like(t), "tau1": np.zeros_like(t)}
    j = mx.tracking_metrics(columns, 0.008, count, disturbance_t_on=0.004)["joint1"]
    expected = {"rms_error_rad": np.sqrt(np.mean(e ** 2)),
                "max_error_frames_rad": 2 * count,              # e at t = 0, 0.008, 0.016: 0, 1, 2 counts
                "recovery_time_s": 0.014 - 0.004}               # last ≥ 10 counts at t = 0.012 (20)
    assert j[key] == pytest.approx(expected[key], rel=1e-12)
