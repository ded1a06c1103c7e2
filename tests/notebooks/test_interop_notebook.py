"""notebooks/interop.ipynb: stored with its outputs, and it runs top to bottom."""

import json
from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[2] / "notebooks" / "interop.ipynb"


def test_interop_notebook_stored_with_outputs():
    nb = json.loads(NOTEBOOK.read_text())
    code = [c for c in nb["cells"] if c["cell_type"] == "code"]
    text = "".join("".join(o.get("text", "")) for c in code for o in c["outputs"])
    assert [c["execution_count"] for c in code] == list(range(1, len(code) + 1))
    assert not any(o.get("output_type") == "error" for c in code for o in c["outputs"])
    assert any("image/png" in o.get("data", {}) for c in code for o in c["outputs"])
    for shown in ("episode lengths of 64 physics in one call", "same as batched: True",
                  "check_env passed", "max |qjax - gymnax|", "brax PPO with the hybrid PQC"):
        assert shown in text, shown


@pytest.mark.slow
@pytest.mark.brax
def test_interop_notebook_runs(run_notebook):
    pytest.importorskip("brax", reason="pip install 'qjax[brax]'")
    pytest.importorskip("gymnax", reason="pip install 'gymnax>=1.0,<2' (qjax's dev extra)")
    _, text = run_notebook("interop.ipynb", timeout=900)
    assert "same as batched: True" in text and "check_env passed" in text
    assert "brax PPO with the hybrid PQC networks" in text
