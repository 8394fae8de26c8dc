"""notebooks/differentiable.ipynb executes end to end at its toy sizes (a gradient through an
episode checked against a central difference, a short tune, one attack), and its gradient
agrees with the central difference: the notebook asserts it in a cell tagged "gradient-check",
and this test checks that the cell ran and re-checks the printed numbers against the bound."""

import os
import re
from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "differentiable.ipynb"
TOLERANCE = 0.05  # the notebook's TOLERANCE: relative error of the gradient
LINE = re.compile(r"^(\S+)\s+gradient ([-+]\d\.\d+e[-+]\d+)\s+central difference "
                  r"([-+]\d\.\d+e[-+]\d+)\s+relative error", re.M)


def _text(cell) -> str:
    return "".join(o.get("text", "") for o in cell.get("outputs", []))


def gradient_rows(nb) -> dict:
    """{parameter: (gradient, central difference)} printed by the notebook's code cells."""
    rows = {}
    for cell in nb.cells:
        if cell.cell_type == "code":
            for name, g, fd in LINE.findall(_text(cell)):
                rows[name] = (float(g), float(fd))
    return rows


def check_gradient_agreement(nb) -> None:
    """The assertion cell exists, asserts the bound, ran without error; the printed numbers
    satisfy the bound."""
    (cell,) = [c for c in nb.cells if "gradient-check" in c.metadata.get("tags", [])]
    assert "assert worst <= TOLERANCE" in cell.source
    assert f"TOLERANCE = {TOLERANCE}" in "".join(c.source for c in nb.cells)
    assert cell.get("execution_count"), "the gradient-check cell did not run"
    assert not [o for o in cell.outputs if o.get("output_type") == "error"]
    assert "gradient check passed" in _text(cell)
    rows = gradient_rows(nb)
    assert set(rows) == {"mpc.w_goal", "mpc.w_omega", "crowd.strength"}, rows
    for name, (g, fd) in rows.items():
        assert abs(fd) > 1e-4, (name, fd)  # the parameter moves the objective
        assert abs(g - fd) <= TOLERANCE * abs(fd), (name, g, fd)


@pytest.mark.slow  # about 100 s on 2 CPU cores; CI runs the static check below
def test_differentiable_notebook_runs(tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    monkeypatch.chdir(tmp_path)
    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbclient.NotebookClient(nb, timeout=400, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    check_gradient_agreement(nb)
    assert (tmp_path / "out" / "differentiable" / "attack" / "attack.json").is_file()


def test_the_check_rejects_disagreeing_numbers():
    """The parser and the bound on a made-up executed notebook: agreement passes, a gradient
    off by 10 % fails, a missing or unexecuted assertion cell fails."""
    nbformat = pytest.importorskip("nbformat")

    def notebook(w_goal_gradient: float, ran: bool = True):
        lines = "".join(f"{n:16s} gradient {g:+.6e}   central difference {fd:+.6e}   "
                        f"relative error {abs(g - fd) / abs(fd):.2e}\n"
                        for n, g, fd in (("mpc.w_goal", w_goal_gradient, 5.0e-4),
                                         ("mpc.w_omega", -5.0e-4, -5.01e-4),
                                         ("crowd.strength", -4.8e-3, -4.8e-3)))
        grad = nbformat.v4.new_code_cell("TOLERANCE = 0.05", execution_count=1, outputs=[
            nbformat.v4.new_output("stream", name="stdout", text=lines)])
        check = nbformat.v4.new_code_cell("assert worst <= TOLERANCE",
                                          execution_count=2 if ran else None, outputs=[
            nbformat.v4.new_output("stream", name="stdout", text="gradient check passed")])
        check.metadata["tags"] = ["gradient-check"]
        return nbformat.v4.new_notebook(cells=[grad, check])

    check_gradient_agreement(notebook(5.1e-4))
    with pytest.raises(AssertionError):
        check_gradient_agreement(notebook(5.5e-4))
    with pytest.raises(AssertionError, match="did not run"):
        check_gradient_agreement(notebook(5.1e-4, ran=False))
    nb = notebook(5.1e-4)
    nb.cells[1].metadata["tags"] = []
    with pytest.raises(ValueError):  # no assertion cell
        check_gradient_agreement(nb)


def test_differentiable_notebook_parses_compiles_and_names_exist():
    """The cheap check of the notebook in CI (its execution above is slow-marked); the
    gradient-check cell is present and asserts the bound."""
    nbformat = pytest.importorskip("nbformat")
    from notebook_static import check_notebook

    check_notebook(NOTEBOOK)
    nb = nbformat.read(NOTEBOOK, as_version=4)
    (cell,) = [c for c in nb.cells if "gradient-check" in c.metadata.get("tags", [])]
    assert "assert worst <= TOLERANCE" in cell.source
    assert f"TOLERANCE = {TOLERANCE}" in "".join(c.source for c in nb.cells)
