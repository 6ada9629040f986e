"""Diagram export (diagrams/outputs/graphviz.py): SVG/PNG from a pip install alone, the diagram without
its loggers, and a clear failure for a format nothing installed can render."""

import os
import shutil
import struct
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest
from pydrake.systems.primitives import VectorLogSink

from multirate_arm.diagrams.outputs import graphviz as gv
from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.wiring.scenario_builders import build_scenario

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
CONTROLLERS = ("multirate_feedforward", "disturbance_observer", "lqr_servo", "fault_monitor", "flexible_arm")


@pytest.fixture(scope="module")
def flagship():
    return build_scenario(load_config("mr_ff_observer", sets=['sim.controller="systems"'])).diagram


def _png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == PNG_MAGIC and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


def _svg_texts(path) -> str:
    root = ET.parse(path).getroot()                   # well-formed XML
    assert root.tag == "{http://www.w3.org/2000/svg}svg"
    return " ".join(t for e in root.iter() for t in [e.text] if t)


def test_graphviz_pure_is_installed_with_the_package():
    program = gv.find_graphviz_pure()
    assert program and os.access(program, os.X_OK)
    assert "graphviz-pure" in subprocess.run([program, "-V"], capture_output=True, text=True).stderr


def test_svg_and_png_with_graphviz_pure(flagship, tmp_path):
    path, note = gv.export_diagram(flagship, tmp_path / "flag.svg", renderer="graphviz-pure")
    assert path == tmp_path / "flag.svg" and note == ""
    text = path.read_text()
    assert "(graphviz-pure)" in text                  # rendered by it, not by a system dot
    labels = _svg_texts(path)
    assert all(f"name={name}" in labels for name in CONTROLLERS + ("log",))
    path, _ = gv.export_diagram(flagship, tmp_path / "flag.png", renderer="graphviz-pure")
    width, height = _png_size(path.read_bytes())
    assert width > 1000 and height > 200              # the whole diagram, not an empty image
    assert not (tmp_path / "flag.dot").exists()


def test_diagram_without_loggers(flagship, tmp_path):
    full = gv.graphviz_string(flagship)
    bare = gv.graphviz_string(flagship, loggers=False)
    loggers = [s for s in flagship.GetSystems() if isinstance(s, VectorLogSink)]
    fragments = gv.logger_fragments(flagship)
    # one logger, its multiplexer, the divergence guard
    assert len(loggers) == 1 and len(fragments) == 3 and all(text in full for text, _ in fragments)
    assert "VectorLogSink" in full and "VectorLogSink" not in bare and "name=log" not in bare
    assert "divergence_guard" in full and "divergence_guard" not in bare
    assert all(f"name={name}" in bare for name in CONTROLLERS)
    # exactly the edges into the loggers are gone (one input port each)
    edges = [line for line in full.splitlines() if " -> " in line]
    into_loggers = {port for _, ports in fragments for port in ports}
    assert [e for e in edges if e.split(" -> ")[1].rsplit(":", 1)[0] not in into_loggers] == [
        line for line in bare.splitlines() if " -> " in line]
    path, _ = gv.export_diagram(flagship, tmp_path / "bare.svg", loggers=False, renderer="graphviz-pure")
    labels = _svg_texts(path)
    assert all(f"name={name}" in labels for name in CONTROLLERS) and "VectorLogSink" not in labels


def test_a_file_suffix_in_capitals_is_its_format(flagship, tmp_path):
    """x.SVG was refused ("the file must end in .svg, ...") where urdf --out p.URDF was taken."""
    path, _ = gv.export_diagram(flagship, tmp_path / "x.SVG", loggers=False, renderer="graphviz-pure")
    assert path == tmp_path / "x.SVG" and _svg_texts(path)
    path, _ = gv.export_diagram(flagship, tmp_path / "x.Dot")
    assert path.read_text().startswith("digraph")


def test_a_format_nothing_renders(flagship, tmp_path, monkeypatch):
    with pytest.raises(gv.RenderError) as e:        # graphviz-pure has no PDF writer
        gv.export_diagram(flagship, tmp_path / "flag.pdf", renderer="graphviz-pure")
    assert str(e.value) == ("cannot render .pdf: graphviz-pure does not write .pdf; "
                            "available formats: .svg, .png, .dot")
    monkeypatch.setattr(gv, "available_renderers", lambda: {})
    with pytest.raises(gv.RenderError) as e:
        gv.export_diagram(flagship, tmp_path / "flag.svg")
    assert "cannot render .svg" in str(e.value) and str(e.value).endswith("available formats: .dot")
    assert list(tmp_path.iterdir()) == []              # no silent .dot instead
    gv.export_diagram(flagship, tmp_path / "flag.dot")          # the text needs no renderer
    assert (tmp_path / "flag.dot").read_text().startswith("digraph")


@pytest.mark.skipif(shutil.which("dot") is None, reason="no system Graphviz here")
def test_system_dot_is_preferred(flagship, tmp_path):
    path, _ = gv.export_diagram(flagship, tmp_path / "flag.svg")
    assert "(graphviz-pure)" not in path.read_text() and "name=lqr_servo" in _svg_texts(path)


def test_a_dot_on_path_is_preferred(flagship, tmp_path, monkeypatch):
    """Auto mode takes the ``dot`` on PATH first (here a stand-in that notes its call and hands
    over to graphviz-pure), and graphviz-pure when there is none."""
    bin_dir, called = tmp_path / "bin", tmp_path / "dot-was-called"
    bin_dir.mkdir()
    (bin_dir / "dot").write_text(f"#!/bin/sh\n: > {called}\nexec {gv.find_graphviz_pure()} \"$@\"\n")
    (bin_dir / "dot").chmod(0o755)
    monkeypatch.setenv("PATH", str(bin_dir))
    assert gv.available_renderers() == {"dot": str(bin_dir / "dot"), "graphviz-pure": gv.find_graphviz_pure()}
    gv.export_diagram(flagship, tmp_path / "a.svg")
    assert called.exists()
    called.unlink()
    gv.export_diagram(flagship, tmp_path / "b.svg", renderer="graphviz-pure")
    assert not called.exists()
    (bin_dir / "dot").unlink()
    gv.export_diagram(flagship, tmp_path / "c.svg")
    assert not called.exists() and (tmp_path / "c.svg").read_text() == (tmp_path / "b.svg").read_text()


def _cli_without_system_dot(tmp_path, *args):
    """The command line with a PATH that holds no program at all (so no system ``dot``)."""
    empty = tmp_path / "empty_path"
    empty.mkdir(exist_ok=True)
    return subprocess.run([sys.executable, "-m", "multirate_arm.diagrams", "diagram", *args],
                          capture_output=True, text=True, timeout=300, env={**os.environ, "PATH": str(empty)})


def test_command_line_without_system_dot(tmp_path):
    r = _cli_without_system_dot(tmp_path, "ptc_linear", "--out", str(tmp_path / "d.png"), "--no-loggers")
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(tmp_path / "d.png")
    _png_size((tmp_path / "d.png").read_bytes())
    r = _cli_without_system_dot(tmp_path, "ptc_linear", "--out", str(tmp_path / "d.svg"))
    assert r.returncode == 0 and "(graphviz-pure)" in (tmp_path / "d.svg").read_text(), r.stderr
    assert "name=log" in _svg_texts(tmp_path / "d.svg").split()
    # a format or renderer this installation lacks is a request to change: exit 2 (it was 1), as the
    # command's docstring says (it said 1)
    from multirate_arm.diagrams import cli

    assert "2 a user mistake, a diagram format nothing installed renders included" in " ".join(cli.__doc__.split())
    r = _cli_without_system_dot(tmp_path, "ptc_linear", "--out", str(tmp_path / "d.pdf"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr, r.stderr
    assert r.stderr.startswith("multirate-arm: error: cannot render .pdf: it needs Graphviz's dot on PATH")
    assert ".svg, .png, .dot" in r.stderr
    assert not (tmp_path / "d.pdf").exists() and not (tmp_path / "d.dot").exists()
    r = _cli_without_system_dot(tmp_path, "ptc_linear", "--renderer", "dot", "--out", str(tmp_path / "e.svg"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "cannot render .svg with --renderer dot: Graphviz's dot is not on PATH" in r.stderr
    assert not (tmp_path / "e.svg").exists()
