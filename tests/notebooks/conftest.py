"""Execute a notebook of ``notebooks/`` top to bottom, as a user would, on its small config.

Notebooks read ``QJAX_NOTEBOOK_SMALL=1`` (set here) to shrink their configs, and
``QJAX_NOTEBOOK_OUT`` for where to write files. The kernel is this interpreter's
(ipykernel's native ``python3`` spec resolves to ``sys.executable``). The stored notebooks
hold the outputs of this same small run (``python -m experiments.notebooks`` refreshes
them).
"""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def run_notebook(tmp_path):
    """``run(name, timeout=...) -> (notebook, printed text)``, executed in ``tmp_path``."""
    from experiments.notebooks import cell_outputs, execute

    def run(name: str, *, timeout: int = 600):
        nb = execute(ROOT / "notebooks" / name, tmp_path, timeout=timeout)
        return nb, cell_outputs(nb)

    return run
