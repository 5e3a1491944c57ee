"""Issue 33: the example notebook (docs/examples/session_api.ipynb) runs top to bottom on a fresh kernel, makes its
plot, and is kept in git with its outputs stripped."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).parents[1] / "docs" / "examples" / "session_api.ipynb"


def test_the_notebook_is_stored_without_outputs():
    cells = json.loads(NOTEBOOK.read_text(encoding="utf-8"))["cells"]
    code = [c for c in cells if c["cell_type"] == "code"]
    assert code, "the example notebook has no code"
    for cell in code:
        assert cell["outputs"] == [] and cell["execution_count"] is None, "strip the outputs before committing"


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_example_notebook_executes_cleanly(tmp_path, monkeypatch):
    nbclient = pytest.importorskip("nbclient", reason="the notebook extra is not installed: "
                                                      "pip install -e '.[notebook]' runs the example notebook")
    import nbformat

    monkeypatch.setenv("TMPDIR", str(tmp_path))  # the notebook's temporary sessions folder lands here
    notebook = nbformat.read(NOTEBOOK, as_version=4)
    client = nbclient.NotebookClient(notebook, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError, with the cell and its traceback, if any cell fails
    outputs = [o for cell in notebook.cells if cell.cell_type == "code" for o in cell.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if o.output_type == "display_data" and "image/png" in o.get("data", {})]
    assert len(images) == 1, "the notebook draws one plot"
    text = "\n".join(o.get("text", "") for o in outputs if o.output_type == "stream")
    assert "<SessionData " in text and "60deg, complete, 6 of 6 steps" in text
    assert "kappa = " in text and "chi2/dof" in text
    assert list(tmp_path.glob("labrig-example-*/sessions/*/session.json")), "the session was made in TMPDIR"
