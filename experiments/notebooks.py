"""Execute the notebooks of ``notebooks/`` on their small config and store their outputs.

    python -m experiments.notebooks                       # all of them
    python -m experiments.notebooks quickstart.ipynb      # one

Each notebook reads ``QJAX_NOTEBOOK_SMALL=1`` (set here) to shrink its config and
``QJAX_NOTEBOOK_OUT`` for where to write files (here ``runs/notebooks/<name>``), runs top
to bottom in a fresh kernel with nbclient, and is written back with its outputs (no
execution timestamps), so a reader sees what each cell prints and draws without running
it. ``tests/notebooks/`` executes the same small config.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = ("quickstart.ipynb", "ensemble.ipynb", "transfer_matrix.ipynb")


def execute(path: Path, out_dir: Path, *, timeout: int = 600):
    """Run ``path`` top to bottom on its small config; the executed notebook (raises on any
    cell error). The kernel starts in the repository root and writes under ``out_dir``."""
    import nbformat
    from nbclient import NotebookClient

    nb = nbformat.read(path, as_version=4)
    old = dict(os.environ)
    os.environ.update({"QJAX_NOTEBOOK_SMALL": "1", "QJAX_NOTEBOOK_OUT": str(out_dir),
                       "MPLBACKEND": "module://matplotlib_inline.backend_inline"})
    try:
        client = NotebookClient(nb, timeout=timeout, kernel_name="python3",
                                record_timing=False,
                                resources={"metadata": {"path": str(ROOT)}})
        client.execute()
    finally:
        os.environ.clear()
        os.environ.update(old)
    return nb


def cell_outputs(nb) -> str:
    """All text the notebook printed (stdout streams and text/plain results)."""
    chunks = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            if out.get("output_type") == "stream":
                chunks.append(out.get("text", ""))
            elif "data" in out and "text/plain" in out["data"]:
                chunks.append(out["data"]["text/plain"])
    return "\n".join(chunks)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.notebooks", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("names", nargs="*", default=list(NOTEBOOKS),
                   help=f"notebooks to execute (default: {' '.join(NOTEBOOKS)})")
    p.add_argument("--timeout", type=int, default=1200, help="seconds per cell (1200)")
    args = p.parse_args(argv)
    unknown = [n for n in args.names if not (ROOT / "notebooks" / n).is_file()]
    if unknown:
        print(f"error: no notebook {unknown[0]} in notebooks/; there are: "
              f"{', '.join(sorted(q.name for q in (ROOT / 'notebooks').glob('*.ipynb')))}",
              file=sys.stderr)
        return 2
    import nbformat

    for name in args.names:
        path = ROOT / "notebooks" / name
        out = Path("runs") / "notebooks" / path.stem
        nb = execute(path, out, timeout=args.timeout)
        for cell in nb.cells:
            cell.metadata.pop("execution", None)
        nbformat.write(nb, path)
        print(f"{path.relative_to(ROOT)}: executed, outputs stored")
    return 0


if __name__ == "__main__":
    sys.exit(main())
