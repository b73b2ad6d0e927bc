"""The notebooks run top to bottom (fast settings, in a scratch directory) and are committed
without outputs."""

from pathlib import Path

import nbformat
import pytest
from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel
from nbclient import NotebookClient

REPO = Path(__file__).resolve().parents[1]
NOTEBOOKS_DIR = REPO / "notebooks"
NOTEBOOKS = (
    "01_quickstart.ipynb",
    "02_valet_parking.ipynb",
    "03_traffic_light.ipynb",
    "04_solver_comparison.ipynb",
)
CELL_TIMEOUT_S = 300
KERNEL = "python3"


def _read(name: str) -> nbformat.NotebookNode:
    return nbformat.read(NOTEBOOKS_DIR / name, as_version=4)


def _entries() -> set[Path]:
    """What a notebook run in the wrong directory would add to: the repo root and notebooks/."""
    return set(REPO.iterdir()) | set(NOTEBOOKS_DIR.iterdir())


def _code_cells(nb: nbformat.NotebookNode) -> list[nbformat.NotebookNode]:
    return [cell for cell in nb.cells if cell.cell_type == "code"]


@pytest.fixture(scope="module")
def kernel_env(tmp_path_factory) -> dict[str, str]:
    """Environment in which the ``python3`` kernel spec resolves, without touching the user's
    Jupyter directories: ipykernel's spec is written to a scratch dir only if none is found."""
    env = {"MPC_STL_FAST": "1"}
    try:
        KernelSpecManager().get_kernel_spec(KERNEL)
    except NoSuchKernel:
        from ipykernel.kernelspec import install

        prefix = tmp_path_factory.mktemp("jupyter")
        install(kernel_name=KERNEL, prefix=str(prefix))
        env["JUPYTER_PATH"] = str(prefix / "share" / "jupyter")
    return env


def test_the_four_notebooks_are_there():
    assert sorted(p.name for p in NOTEBOOKS_DIR.glob("*.ipynb")) == sorted(NOTEBOOKS)


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_committed_notebook_is_stripped_and_valid(name):
    nb = _read(name)
    nbformat.validate(nb)
    assert nb.metadata["kernelspec"]["name"] == KERNEL
    cells = _code_cells(nb)
    assert cells, "a notebook without code"
    for i, cell in enumerate(cells):
        assert cell.outputs == [], f"code cell {i} has outputs"
        assert cell.execution_count is None, f"code cell {i} has an execution count"
    assert 'os.environ.get("MPC_STL_FAST")' in cells[0].source, "fast switch not in cell 1"
    assert any(cell.cell_type == "markdown" for cell in nb.cells)


@pytest.mark.parametrize("name", NOTEBOOKS)
def test_notebook_executes_without_errors(name, tmp_path, kernel_env, monkeypatch):
    for key, value in kernel_env.items():
        monkeypatch.setenv(key, value)  # the kernel process inherits the environment
    work = tmp_path / "work"
    work.mkdir()
    before = _entries()
    nb = _read(name)
    client = NotebookClient(
        nb,
        timeout=CELL_TIMEOUT_S,
        kernel_name=KERNEL,
        resources={"metadata": {"path": str(work)}},
    )
    client.execute()  # raises CellExecutionError naming the cell on any error

    outputs = [out for cell in _code_cells(nb) for out in cell.outputs]
    assert not [out for out in outputs if out.output_type == "error"]
    figures = [out for out in outputs if "image/png" in out.get("data", {})]
    assert figures, "no figure was displayed inline"
    assert _entries() == before, "the notebook wrote into the repository"
    if name == "04_solver_comparison.ipynb":
        assert (work / "studies" / "notebook-valet-a" / "results.csv").is_file()
