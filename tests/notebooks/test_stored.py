"""The committed notebooks teach and carry their outputs: a markdown cell (with equations)
before the code it explains, every code cell executed in order, and the figures stored."""

import json
from pathlib import Path

import pytest

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"


@pytest.mark.parametrize("name", ["quickstart.ipynb", "ensemble.ipynb",
                                  "transfer_matrix.ipynb"])
def test_stored_with_outputs_and_explanations(name):
    nb = json.loads((NOTEBOOKS / name).read_text())
    cells = nb["cells"]
    code = [c for c in cells if c["cell_type"] == "code"]
    markdown = ["".join(c["source"]) for c in cells if c["cell_type"] == "markdown"]
    assert cells[0]["cell_type"] == "markdown" and len(markdown) >= len(code) - 1
    assert sum("$" in m for m in markdown) >= 2  # the concept's equations
    assert any("Look at" in m for m in markdown)  # what to read off the outputs
    # executed top to bottom in one kernel, outputs kept, no execution timestamps
    assert [c["execution_count"] for c in code] == list(range(1, len(code) + 1))
    assert sum(bool(c["outputs"]) for c in code) >= len(code) - 1
    assert not any("execution" in c.get("metadata", {}) for c in cells)
    assert not any(o.get("output_type") == "error" for c in code for o in c["outputs"])
    assert any("image/png" in o.get("data", {}) for c in code for o in c["outputs"])
