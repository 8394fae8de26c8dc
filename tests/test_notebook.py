"""notebooks/quickstart.ipynb executes end to end (slow: within 3 minutes on CPU; -m slow), and
the cheap static check CI runs."""

import os
from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "quickstart.ipynb"


@pytest.mark.slow  # about 90 s on 2 CPU cores; CI runs the static check below
def test_quickstart_notebook_runs(data_dir, tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.setenv("SHINE_DATA", str(data_dir))
    monkeypatch.chdir(tmp_path)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbclient.NotebookClient(nb, timeout=180, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert (tmp_path / "out" / "quickstart" / "episode.png").is_file()


def test_quickstart_notebook_parses_compiles_and_names_exist():
    """The cheap check of the notebook in CI (its execution above is slow-marked)."""
    from notebook_static import check_notebook

    check_notebook(NOTEBOOK)
