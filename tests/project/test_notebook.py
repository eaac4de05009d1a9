"""The token-length notebook executes top to bottom on the bundled samples."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).parents[2] / "notebooks" / "token_lengths.ipynb"


@pytest.mark.slow
def test_token_length_notebook_runs():
    nb = nbformat.read(str(NOTEBOOK), as_version=4)
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(NOTEBOOK.parent)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    assert "400ms" in text and "trained (val)" in text
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert images, "the histogram figure is shown"
