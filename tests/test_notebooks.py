"""The tutorial notebooks run top to bottom, and are committed without outputs.

Each notebook is executed with nbclient in a kernel that runs *this* interpreter
(``sys.executable``): a kernel spec is written to a temporary folder and found through
``JUPYTER_PATH``, so the test works from any venv (CI installs the project into a fresh one)
whatever kernels the machine has registered. ``MULTIRATE_ARM_TEST=1`` makes the notebooks
shorten their simulations; the working directory is a temporary folder, which receives the
figures they save.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import nbformat
import pytest

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("*.ipynb"))
KERNEL_NAME = "multirate-arm-test-python"
CELL_TIMEOUT_S = 180        # per cell; every notebook takes well under a minute in test mode
NOTEBOOK_BUDGET_S = 90      # per notebook, kernel start included


def test_notebooks_are_present():
    names = [p.name for p in NOTEBOOKS]
    assert names[:4] == ["01_flexible_joint_plant.ipynb", "02_multirate_feedforward.ipynb",
                         "03_closed_loop.ipynb", "04_sampling_period_and_robustness.ipynb"], names


@pytest.fixture(scope="module")
def notebook_kernel(tmp_path_factory):
    """Kernel name of a spec running sys.executable, with the test environment set."""
    root = tmp_path_factory.mktemp("jupyter")
    spec_dir = root / "kernels" / KERNEL_NAME
    spec_dir.mkdir(parents=True)
    spec = {"argv": [sys.executable, "-m", "ipykernel_launcher", "-f", "{connection_file}"],
            "display_name": "multirate-arm test kernel", "language": "python"}
    (spec_dir / "kernel.json").write_text(json.dumps(spec))
    patch = pytest.MonkeyPatch()
    others = os.environ.get("JUPYTER_PATH")
    patch.setenv("JUPYTER_PATH", str(root) + (os.pathsep + others if others else ""))
    patch.setenv("MULTIRATE_ARM_TEST", "1")
    patch.setenv("PYDEVD_DISABLE_FILE_VALIDATION", "1")   # quiet the debugger's frozen-modules note
    patch.delenv("MPLBACKEND", raising=False)              # the kernel chooses its inline backend
    yield KERNEL_NAME
    patch.undo()


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path, notebook_kernel, tmp_path):
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell("import sys; print(sys.executable)"))   # which Python ran it
    client = NotebookClient(nb, kernel_name=notebook_kernel, timeout=CELL_TIMEOUT_S, startup_timeout=120,
                            allow_errors=False, resources={"metadata": {"path": str(tmp_path)}})
    start = time.perf_counter()
    client.execute()          # raises CellExecutionError on the first failing cell
    elapsed = time.perf_counter() - start
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors, errors
    ran_with = "".join(o.get("text", "") for o in nb.cells[-1].outputs).strip()
    assert Path(ran_with) == Path(sys.executable), (ran_with, sys.executable)
    assert list((tmp_path / "figures").glob("*.png")), "the notebook saved no figure"
    assert elapsed < NOTEBOOK_BUDGET_S, f"{path.name} took {elapsed:.0f} s under MULTIRATE_ARM_TEST=1"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_committed_notebook_has_no_outputs(path):
    nb = nbformat.read(path, as_version=4)
    nbformat.validate(nb)
    for index, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        assert cell.outputs == [], f"{path.name} cell {index} has outputs: clear them before committing"
        assert cell.execution_count is None, f"{path.name} cell {index} has an execution count"
