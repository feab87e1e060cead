"""Execute every notebook under ``notebooks/`` end to end: a failing cell fails the test.

Each notebook runs in a fresh ``python3`` kernel (the interpreter running the tests, through ipykernel's native
kernel spec) with ``notebooks/`` as working directory, so ``import _common`` and the installed packages resolve as
they do for a user. The committed files must carry no outputs, and every notebook must draw at least one figure.
"""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError

NOTEBOOKS_DIR = Path(__file__).resolve().parent.parent / "notebooks"
EXPECTED = (
    "01_integrity_monitor.ipynb",
    "02_gated_vs_ungated.ipynb",
    "03_paper_experiments.ipynb",
    "04_your_run.ipynb",
)
KERNEL = "python3"


def _notebooks() -> list[Path]:
    return sorted(NOTEBOOKS_DIR.glob("*.ipynb"))


def test_the_expected_notebooks_exist() -> None:
    assert tuple(p.name for p in _notebooks()) == EXPECTED


@pytest.fixture(scope="module")
def kernel_name() -> str:
    try:
        KernelSpecManager().get_kernel_spec(KERNEL)
    except NoSuchKernel:
        pytest.fail(f"no Jupyter kernel spec {KERNEL!r}; install one with: python -m ipykernel install --sys-prefix")
    return KERNEL


@pytest.mark.slow
@pytest.mark.parametrize("path", _notebooks(), ids=lambda p: p.stem)
def test_notebook_runs(path: Path, kernel_name: str) -> None:
    nb = nbformat.read(path, as_version=4)
    code_cells = [c for c in nb.cells if c.cell_type == "code"]
    assert code_cells, f"{path.name}: no code cells"
    stored = [c.get("id", "?") for c in code_cells if c.outputs or c.execution_count is not None]
    assert not stored, f"{path.name}: commit notebooks without outputs (cells {stored} have some)"

    client = NotebookClient(
        nb, timeout=300, kernel_name=kernel_name, resources={"metadata": {"path": str(NOTEBOOKS_DIR)}}
    )
    try:
        client.execute()
    except CellExecutionError as exc:
        pytest.fail(f"{path.name}: a cell failed:\n{exc}")

    outputs = [o for c in code_cells for o in c.outputs]
    errors = [o for o in outputs if o.output_type == "error"]
    assert not errors, f"{path.name}: error outputs {[(e.ename, e.evalue) for e in errors]}"
    figures = [o for o in outputs if o.output_type == "display_data" and "image/png" in o.get("data", {})]
    assert figures, f"{path.name}: drew no figure"
    assert all(c.execution_count is not None for c in code_cells), f"{path.name}: not every cell ran"
