"""Exporting a scenario's wired diagram: Drake's ``GetGraphvizString``, rendered by a dot program.

Renderers, in order of preference: Graphviz's own ``dot`` on PATH, else ``graphviz-pure`` (a
dependency of this package: a self-contained, dot-compatible program installed by pip). The
``.dot`` text needs neither. A format no available renderer writes is a ``FormatUnavailable``
naming the format and what is available (the command line exits 2: the user asked for what
this installation cannot do); a renderer that fails is a ``RenderError`` (exit 1).

``loggers=False`` leaves out the ``VectorLogSink`` systems and their edges: the wired
controller as a reader wants to see it, without the 10 or so logging blocks.
"""

from __future__ import annotations

import importlib.metadata
import os
import re
import shutil
import subprocess
import sysconfig
from pathlib import Path

from multirate_arm.systems.errors import UserInputError

FORMATS = (".svg", ".png", ".pdf", ".dot")
#: the formats each renderer writes (graphviz-pure has no PDF output)
RENDERER_FORMATS = {"dot": (".svg", ".png", ".pdf"), "graphviz-pure": (".svg", ".png")}
RENDERERS = tuple(RENDERER_FORMATS)


class RenderError(RuntimeError):
    """The renderer failed (not a user mistake), or (``FormatUnavailable``) none writes the format."""


class FormatUnavailable(RenderError, UserInputError):
    """No renderer here writes the requested format: a request to change (exit status 2)."""


def find_graphviz_pure() -> str | None:
    """The ``graphviz-pure`` program of this installation: from the installed distribution's
    file list (works when the environment's ``bin`` folder is not on PATH), else this
    interpreter's scripts folder, else PATH."""
    candidates = []
    try:
        dist = importlib.metadata.distribution("graphviz-pure")
        candidates += [Path(dist.locate_file(f)) for f in dist.files or ()
                       if Path(str(f)).name in ("graphviz-pure", "graphviz-pure.exe")]
    except importlib.metadata.PackageNotFoundError:
        pass
    scripts = sysconfig.get_path("scripts")
    if scripts:
        candidates += [Path(scripts) / "graphviz-pure", Path(scripts) / "graphviz-pure.exe"]
    for path in candidates:
        if path.is_file() and os.access(path, os.X_OK):
            return str(path.resolve())
    return shutil.which("graphviz-pure")


def available_renderers() -> dict[str, str]:
    """{renderer name: program path} of the renderers present, in order of preference."""
    found = {"dot": shutil.which("dot"), "graphviz-pure": find_graphviz_pure()}
    return {name: path for name, path in found.items() if path}


#: systems that record or watch the run rather than control the arm (diagrams/wiring/simulation.py)
INSTRUMENTATION_NAMES = ("log_signals", "divergence_guard")


def logger_fragments(diagram) -> list[tuple[str, list[str]]]:
    """(Graphviz text, input-port ids) of every ``VectorLogSink`` in ``diagram`` and its subdiagrams,
    and of the instrumentation beside them (the loggers' multiplexers, the divergence guard)."""
    from pydrake.systems.framework import Diagram
    from pydrake.systems.primitives import VectorLogSink

    out = []
    for system in diagram.GetSystems():
        if isinstance(system, VectorLogSink) or system.get_name() in INSTRUMENTATION_NAMES:
            fragment = system.GetGraphvizFragment()
            out.append(("".join(fragment.fragments), list(fragment.input_ports)))
        elif isinstance(system, Diagram):
            out += logger_fragments(system)
    return out


def graphviz_string(diagram, depth: int | None = None, loggers: bool = True) -> str:
    """Drake's Graphviz text of ``diagram``; without the loggers' nodes and edges if ``loggers`` is False.

    Each logger is removed by its own Graphviz fragment (the very text Drake puts in the
    diagram's string) and the edges that end at its input ports.
    """
    text = diagram.GetGraphvizString() if depth is None else diagram.GetGraphvizString(max_depth=depth)
    if loggers:
        return text
    for fragment, inputs in logger_fragments(diagram):
        text = text.replace(fragment, "")
        for port in inputs:
            text = re.sub(rf"^[^\n]*-> {re.escape(port)}(:[nsewc]{{1,2}})?\n", "", text, flags=re.MULTILINE)
    return text


def export_diagram(diagram, out: str | Path, depth: int | None = None, loggers: bool = True,
                   renderer: str | None = None) -> tuple[Path, str]:
    """Write the diagram to ``out`` (.svg/.png/.pdf rendered, or the .dot text); returns (path, note).

    ``renderer``: ``"dot"`` or ``"graphviz-pure"`` to force one; None takes the system ``dot``
    when present, else graphviz-pure. The note is "" (it used to announce a .dot fallback;
    a format nothing renders is now a ``RenderError``).
    """
    out = Path(out)
    suffix = out.suffix.lower()   # x.SVG as x.svg (as the other commands' --out)
    if suffix not in FORMATS:
        raise UserInputError(f"--out {str(out)!r}: the file must end in {', '.join(FORMATS)}")
    if depth is not None and depth < 0:
        raise UserInputError(f"--depth {depth}: must be >= 0")
    if renderer is not None and renderer not in RENDERERS:
        raise UserInputError(f"renderer {renderer!r}; allowed: {', '.join(RENDERERS)}")
    if out.exists() and out.is_dir():
        raise UserInputError(f"--out {str(out)!r} is a folder; give a file name")
    if out.parent.exists() and not out.parent.is_dir():
        raise UserInputError(f"--out {str(out)!r}: {str(out.parent)!r} exists and is not a folder")
    if not out.parent.is_dir():
        raise UserInputError(f"--out {str(out)!r}: folder {str(out.parent)!r} does not exist")
    dot_text = graphviz_string(diagram, depth, loggers)
    if suffix == ".dot":
        _write(out, dot_text.encode())
        return out, ""
    _, program = _choose_renderer(suffix, renderer)
    _write(out, render(dot_text, suffix, program))
    return out, ""


def _choose_renderer(suffix: str, forced: str | None) -> tuple[str, str]:
    present = available_renderers()
    candidates = [forced] if forced else list(RENDERERS)
    for name in candidates:
        if name in present and suffix in RENDERER_FORMATS[name]:
            return name, present[name]
    can = sorted({s for n in present for s in RENDERER_FORMATS[n]} | {".dot"}, key=FORMATS.index)
    have = ", ".join(present) or "neither Graphviz's dot nor graphviz-pure"
    if forced and forced not in present:
        why = (f"--renderer {forced}: Graphviz's dot is not on PATH (the bundled graphviz-pure writes .svg and "
               ".png: --renderer auto)" if forced == "dot" else f"--renderer {forced}: {forced} is not installed")
        raise FormatUnavailable(f"cannot render {suffix} with {why}")
    if forced:
        why = f"{forced} does not write {suffix}"
    elif suffix == ".pdf":
        why = "it needs Graphviz's dot on PATH (graphviz-pure writes .svg and .png)"
    else:
        why = f"no renderer for it (found: {have})"
    raise FormatUnavailable(f"cannot render {suffix}: {why}; available formats: {', '.join(can)}")


def render(dot_text: str, suffix: str, program: str) -> bytes:
    """The bytes of ``dot_text`` rendered to ``suffix`` by the dot-compatible ``program``."""
    try:
        result = subprocess.run([program, f"-T{suffix[1:]}"], input=dot_text.encode(), capture_output=True,
                                timeout=120)
    except (OSError, subprocess.TimeoutExpired) as err:
        raise RenderError(f"{Path(program).name} could not run: {err}") from None
    message = result.stderr.decode(errors="replace").strip().splitlines()
    # graphviz-pure exits 0 on an unknown format, with nothing on stdout: check the output too
    if result.returncode != 0 or not result.stdout:
        raise RenderError(f"{Path(program).name} failed to render {suffix}: "
                          f"{message[-1] if message else f'exit status {result.returncode}'}")
    return result.stdout


def _write(path: Path, data: bytes) -> None:
    try:
        path.write_bytes(data)
    except OSError as err:
        raise UserInputError(f"cannot write {str(path)!r}: {err.strerror or err}") from None
