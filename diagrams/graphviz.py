"""Exporting a scenario's wired diagram with Drake's ``GetGraphvizString`` and Graphviz's dot."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from multirate_arm.systems.errors import UserInputError

FORMATS = (".svg", ".png", ".dot")


def export_diagram(diagram, out: str | Path, depth: int | None = None) -> tuple[Path, str]:
    """Write the diagram to ``out`` (.svg/.png via dot, or .dot text); returns (path, note).

    Without Graphviz's ``dot`` an .svg/.png request writes the .dot text beside it and says so.
    """
    out = Path(out)
    if out.suffix not in FORMATS:
        raise UserInputError(f"--out {str(out)!r}: the file must end in {', '.join(FORMATS)}")
    if depth is not None and depth < 0:
        raise UserInputError(f"--depth {depth}: must be >= 0")
    if out.exists() and out.is_dir():
        raise UserInputError(f"--out {str(out)!r} is a folder; give a file name")
    if not out.parent.is_dir():
        raise UserInputError(f"--out {str(out)!r}: folder {str(out.parent)!r} does not exist")
    dot_text = diagram.GetGraphvizString() if depth is None else diagram.GetGraphvizString(max_depth=depth)
    if out.suffix == ".dot":
        return _write(out, dot_text), ""
    dot = shutil.which("dot")
    if dot is None:
        fallback = out.with_suffix(".dot")
        return _write(fallback, dot_text), f"Graphviz 'dot' not found: wrote the .dot text to {fallback} instead"
    try:
        rendered = subprocess.run([dot, f"-T{out.suffix[1:]}"], input=dot_text.encode(),
                                  capture_output=True, check=True, timeout=120).stdout
    except subprocess.CalledProcessError as err:
        raise UserInputError(f"dot failed: {err.stderr.decode(errors='replace').strip().splitlines()[-1:]}") from None
    try:
        out.write_bytes(rendered)
    except OSError as err:
        raise UserInputError(f"cannot write {str(out)!r}: {err.strerror or err}") from None
    return out, ""


def _write(path: Path, text: str) -> Path:
    try:
        path.write_text(text)
    except OSError as err:
        raise UserInputError(f"cannot write {str(path)!r}: {err.strerror or err}") from None
    return path
