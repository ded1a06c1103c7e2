"""Regenerate the result tables and figures committed under ``docs/`` from full runs.

    python -m experiments.docs --transfer runs/transfer_matrix/paper/fake_adonis_QB3 \\
        runs/transfer_matrix/paper_exact/fake_adonis_QB3 --ensemble runs/ensemble

A doc holds each generated table between two marker comments::

    <!-- generated: transfer/paper-shots/unmitigated-1024 -->
    ...replaced by the table...
    <!-- end generated -->

and the command rewrites what lies between them from a run's own output files (the
transfer study's ``transfer.json`` and ``training.json``, the ensemble's ``summary.md``),
copies the run's figures to ``docs/figures/<study>/`` (``README.md``'s markers are filled
too), and lists the markers it filled and
those it left (no run given for them). Nothing else in a doc changes, so the prose around
a table is written once and the numbers always come from a run.

Block names: ``transfer/<recipe>-<backend>/<block>`` with ``<block>`` one of ``training``,
``claims``, ``<mode>-<N>`` (``unmitigated-128``, ...); ``transfer/claims`` (every
``--transfer`` run side by side); ``ensemble/summary``; ``ansatz_scaling/summary``
(``--ansatz-scaling``); ``circuit_checks`` (``--circuit-checks``, the JSON of
``python -m experiments.circuit_checks``); ``benchmarks/floor`` (``--floor``, the JSON of
``python -m benchmarks.floor``, in ``benchmarks/README.md``); ``benchmarks/kernels``
(``--kernels``, the JSON of ``python -m benchmarks.kernels``, in ``benchmarks/README.md``);
``benchmarks/circuit_import_speed`` (``--circuit-import-speed``, the JSON of ``python -m
benchmarks.circuit_import_speed``).
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import sys
from pathlib import Path

import numpy as np

from experiments.transfer_matrix import claims_table, markdown_blocks, train_backend_of

ROOT = Path(__file__).resolve().parents[1]

_MARKER = re.compile(r"(<!-- generated: (?P<key>[\w./-]+) -->\n)(?P<body>.*?)"
                     r"(<!-- end generated -->)", re.DOTALL)


def fill(text: str, blocks: dict[str, str]) -> tuple[str, list[str], list[str]]:
    """Replace the body of every marker whose key is in ``blocks``.

    Returns:
        ``(new text, keys filled, keys left)`` (left: markers with no block given).

    Raises:
        ValueError: a start marker without its end marker.
    """
    filled, left = [], []

    def sub(m):
        key = m.group("key")
        if key not in blocks:
            left.append(key)
            return m.group(0)
        filled.append(key)
        return m.group(1) + blocks[key].rstrip("\n") + "\n" + m.group(4)

    out = _MARKER.sub(sub, text)
    opened = text.count("<!-- generated: ")
    if opened != len(filled) + len(left):
        raise ValueError(f"{opened} '<!-- generated: ... -->' markers but "
                         f"{len(filled) + len(left)} closed by '<!-- end generated -->'")
    return out, filled, left


def transfer_blocks(run_dirs: list[Path], figures_dir: Path) -> dict[str, str]:
    """Blocks and copied figures of transfer-matrix runs (each a ``<noise>`` output dir)."""
    blocks, claims = {}, {}
    for d in run_dirs:
        data = json.loads((d / "transfer.json").read_text())
        training = json.loads((d / "training.json").read_text())
        key = f"{data['recipe']}-{train_backend_of(data)}"
        if key in claims:
            raise ValueError(f"two --transfer runs are both {key}: {d}")
        durations = np.load(d / "durations.npz")
        for name, table in markdown_blocks(data, training, durations).items():
            blocks[f"transfer/{key}/{name}"] = table
        claims[f"{train_backend_of(data)} training ({data['recipe']} recipe)"] = (
            data, training, durations)
        dest = figures_dir / "transfer_matrix" / key
        dest.mkdir(parents=True, exist_ok=True)
        for png in sorted(d.glob("heatmaps_*.png")) + [d / "training_curves.png"]:
            shutil.copyfile(png, dest / png.name)
    if claims:
        blocks["transfer/claims"] = claims_table(claims)
    return blocks


def ensemble_blocks(run_dir: Path, figures_dir: Path) -> dict[str, str]:
    """The ensemble study's ``summary.md`` table and its two figures."""
    dest = figures_dir / "ensemble"
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("learning_curves.png", "episodes_to_solve.png"):
        shutil.copyfile(run_dir / name, dest / name)
    return {"ensemble/summary": (run_dir / "summary.md").read_text(),
            "ensemble/detail": ensemble_detail(json.loads((run_dir / "results.json").read_text()))}


def ensemble_detail(results: dict) -> str:
    """Per model of an ensemble run's ``results.json``: median and quartiles of the solved
    seeds' episodes to solve, the mean with unsolved seeds at the cap, the unsolved seeds
    and the episodes the batch ran."""
    out = [("| model | median | quartiles | mean with unsolved at the cap | unsolved seeds | "
            "episodes the batch ran |"), "|---|---|---|---|---|---|"]
    seeds = np.asarray(results["seeds"])
    for m, r in results["models"].items():
        se = np.asarray(r["solved_episode"])
        s, cap = se[se > 0], r["config"]["episodes"]
        median, q = ((f"{np.median(s):g}", f"{np.percentile(s, 25):g}–{np.percentile(s, 75):g}")
                     if s.size else ("—", "—"))
        unsolved = ", ".join(str(int(k)) for k in seeds[se < 0]) or "none"
        out.append(f"| {m} | {median} | {q} | {np.where(se > 0, se, cap).mean():.1f} | "
                   f"{unsolved} | {r['summary']['episodes_run']} |")
    return "\n".join(out) + "\n"


def ansatz_scaling_blocks(run_dir: Path, figures_dir: Path) -> dict[str, str]:
    """The ansatz-scaling study's ``summary.md`` tables; its figure and ``summary.json``
    are copied beside the docs (``experiments.ansatz_scaling --merge`` reads that copy, so
    a later run can add rows to these without rerunning them)."""
    dest = figures_dir / "ansatz_scaling"
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("ansatz_scaling.png", "summary.json"):
        shutil.copyfile(run_dir / name, dest / name)
    return {"ansatz_scaling/summary": (run_dir / "summary.md").read_text()}


def circuit_checks_block(path: Path) -> dict[str, str]:
    """The table of ``python -m experiments.circuit_checks``'s JSON."""
    data = json.loads(path.read_text())
    lines = ["| check | worst | limit |", "|---|---|---|"]
    for name, r in data.items():
        key = "worst_z" if "worst_z" in r else "worst_abs_diff"
        lines.append(f"| {name} | {key.replace('_', ' ')} {r[key]:.3g} | {r['limit']:g} |")
    return {"circuit_checks": "\n".join(lines) + "\n"}


def floor_block(path: Path) -> dict[str, str]:
    """The tables of ``python -m benchmarks.floor``'s JSON."""
    from benchmarks.floor import markdown_table

    data = json.loads(path.read_text())
    if data.get("benchmark") != "floor" or data.get("quick"):
        raise ValueError(f"{path} is not the JSON of a full benchmarks.floor run")
    return {"benchmarks/floor": markdown_table(data) + "\n"}


def kernels_block(path: Path) -> dict[str, str]:
    """The summary and kernel table of ``python -m benchmarks.kernels``'s JSON."""
    from benchmarks.kernels import markdown_table

    data = json.loads(path.read_text())
    if data.get("benchmark") != "kernels" or data.get("quick", True):
        raise ValueError(f"{path} is not the JSON of a full benchmarks.kernels run")
    return {"benchmarks/kernels": markdown_table(data) + "\n"}


def circuit_import_speed_block(path: Path) -> dict[str, str]:
    """The tables of ``python -m benchmarks.circuit_import_speed``'s JSON."""
    from benchmarks.circuit_import_speed import markdown_table

    data = json.loads(path.read_text())
    if data.get("benchmark") != "circuit_import_speed" or data.get("quick", True):
        raise ValueError(f"{path} is not the JSON of a full benchmarks.circuit_import_speed run")
    return {"benchmarks/circuit_import_speed": markdown_table(data) + "\n"}


def _run_dir(text: str) -> Path:
    p = Path(text)
    if not p.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is not a directory")
    return p


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.docs", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--transfer", nargs="+", type=_run_dir, default=[], metavar="RUN_DIR",
                   help="transfer-matrix output dirs (<out>/<recipe>[_exact]/<noise>)")
    p.add_argument("--ensemble", type=_run_dir, default=None, metavar="RUN_DIR",
                   help="the ensemble study's --out")
    p.add_argument("--ansatz-scaling", type=_run_dir, default=None, metavar="RUN_DIR",
                   help="the ansatz-scaling study's --out")
    p.add_argument("--circuit-checks", type=Path, default=None, metavar="JSON",
                   help="python -m experiments.circuit_checks's --out")
    p.add_argument("--floor", type=Path, default=None, metavar="JSON",
                   help="python -m benchmarks.floor's --out (fills benchmarks/README.md)")
    p.add_argument("--kernels", type=Path, default=None, metavar="JSON",
                   help="python -m benchmarks.kernels's --out (fills benchmarks/README.md)")
    p.add_argument("--circuit-import-speed", type=Path, default=None, metavar="JSON",
                   help="python -m benchmarks.circuit_import_speed's --out")
    p.add_argument("--docs", type=_run_dir, default=ROOT / "docs",
                   help="the docs directory (default: the repository's docs/)")
    p.add_argument("--readme", type=Path, default=None,
                   help="also fill this file's markers (default: README.md beside --docs)")
    args = p.parse_args(argv)
    try:
        for d in args.transfer:
            for name in ("transfer.json", "training.json", "durations.npz",
                         "training_curves.png"):
                if not (d / name).is_file():
                    raise ValueError(f"{d} holds no {name}: not a transfer-matrix output dir")
        if args.ensemble is not None:
            for name in ("summary.md", "learning_curves.png", "episodes_to_solve.png"):
                if not (args.ensemble / name).is_file():
                    raise ValueError(f"{args.ensemble} holds no {name}: not an ensemble run")
        if args.ansatz_scaling is not None:
            for name in ("summary.md", "summary.json", "ansatz_scaling.png"):
                if not (args.ansatz_scaling / name).is_file():
                    raise ValueError(f"{args.ansatz_scaling} holds no {name}: not an "
                                     "ansatz-scaling run")
        for f in (args.circuit_checks, args.floor, args.kernels, args.circuit_import_speed):
            if f is not None and not f.is_file():
                raise ValueError(f"{f} is not a file")
        figures = args.docs / "figures"
        blocks = transfer_blocks(args.transfer, figures)
        if args.ansatz_scaling is not None:
            blocks.update(ansatz_scaling_blocks(args.ansatz_scaling, figures))
        if args.circuit_checks is not None:
            blocks.update(circuit_checks_block(args.circuit_checks))
        if args.floor is not None:
            blocks.update(floor_block(args.floor))
        if args.kernels is not None:
            blocks.update(kernels_block(args.kernels))
        if args.circuit_import_speed is not None:
            blocks.update(circuit_import_speed_block(args.circuit_import_speed))
        if args.ensemble is not None:
            blocks.update(ensemble_blocks(args.ensemble, figures))
        used = set()
        docs = sorted(args.docs.glob("*.md"))
        readme = args.readme or args.docs.parent / "README.md"
        docs += [f for f in (readme, args.docs.parent / "benchmarks" / "README.md")
                 if f.is_file()]
        for doc in docs:
            text, filled, left = fill(doc.read_text(), blocks)
            if filled:
                doc.write_text(text)
                print(f"{doc}: filled {len(filled)} tables")
            if left:
                print(f"{doc}: left {len(left)} (no run given): {', '.join(left)}")
            used.update(filled)
        unused = sorted(set(blocks) - used)
        if unused:
            print(f"{len(unused)} tables have no marker: {', '.join(unused)}")
    except (ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
