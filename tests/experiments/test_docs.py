"""The docs regeneration command: tables between markers come from a run's files, the rest
of a doc is untouched, figures are copied, a broken marker or a wrong directory is refused."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments import docs
from experiments.transfer_matrix import summary_markdown, write_outputs
from qjax.transfer import TransferResult


def _result(seed: int) -> TransferResult:
    """Whole-step durations of 4 agents (two per f_train) at two f_inf, two shot counts."""
    rng = np.random.default_rng(seed)
    f_inf = (25.0, 50.0)
    steps = rng.integers(1, 11, size=(4, 2, 1, 2, 5)).astype(float)
    steps[:, 1] = rng.integers(1, 21, size=(4, 1, 2, 5))
    durations = steps / np.asarray(f_inf)[None, :, None, None, None]
    return TransferResult(durations_s=durations,
                          train_frequency_hz=np.array([20.0, 20.0, 50.0, 50.0]),
                          inference_frequencies_hz=f_inf, shots=(128, 1024),
                          mitigate_modes=(False,), seeds=np.array([0, 1, 0, 1]),
                          episode_seconds=0.4, noise={"preset": "fake_adonis", "qubit": "QB3"},
                          wall_time_s={})


def _run_dir(tmp_path, name, result, model):
    d = tmp_path / name
    extra = {"recipe": "paper", "train_config": {"model": model, "episodes": 3, "shots": 64,
                                                 "actor_lr": 0.05}, "greedy": False}
    write_outputs(result, d, extra=extra)
    training = {"summary": {lab: {"max_return": 10.0 * float(lab) * 0.4,
                                  "mean_return_last50": 3.25, "n_solved": 1,
                                  "solved_episode": [2, -1],
                                  "per_agent_return_last50": [100.0, 2.5]}
                            for lab in ("20", "50")}}
    (d / "training.json").write_text(json.dumps(training))
    (d / "training_curves.png").write_bytes((d / "heatmaps_unmitigated.png").read_bytes())
    return d


DOC = """# Study

Prose that stays.

<!-- generated: transfer/paper-shots/unmitigated-1024 -->
| stale | table |
<!-- end generated -->

More prose.

<!-- generated: transfer/claims -->
<!-- end generated -->

<!-- generated: transfer/tuned-shots/training -->
left alone
<!-- end generated -->
"""


def test_tables_regenerated_between_markers(tmp_path, capsys):
    shots_run = _run_dir(tmp_path, "shots", _result(0), "hybrid_ps")
    exact_run = _run_dir(tmp_path, "exact", _result(1), "hybrid_exact")
    docs_dir = tmp_path / "docs"
    docs_dir.mkdir()
    (docs_dir / "study.md").write_text(DOC)
    assert docs.main(["--transfer", str(shots_run), str(exact_run),
                      "--docs", str(docs_dir)]) == 0
    text = (docs_dir / "study.md").read_text()
    assert "stale" not in text and "Prose that stays." in text and "More prose." in text
    assert "left alone" in text  # no tuned run given
    # the 1024-shot cell (f_train 50, f_inf 50) is the pooled mean ± std of its 10 episodes
    res = _result(0)
    pooled = res.durations_s[2:4, 1, 0, 1].reshape(-1)
    row50 = next(line for line in text.splitlines() if line.startswith("| **50** |"))
    cells = [c.strip() for c in row50.strip("|").split("|")]
    assert cells[2] == f"{pooled.mean():.2f} ± {pooled.std():.2f}"
    claims = text.split("<!-- generated: transfer/claims -->")[1].split("<!--")[0]
    assert "shots training (paper recipe)" in claims and "exact training" in claims
    # 20 Hz agents: the episodes lasting the full 0.4 s, counted over every cell
    full = int(np.sum(res.durations_s[0:2, :, 0] >= 0.4 - 1e-9))
    assert f"| {full} of 40 (" in claims
    # agents that learned: the first of each f_train (return 100 >= half of 80 and of 200)
    for a in (0, 2):
        assert f"({res.durations_s[a, :, 0].mean():.2f} s, 1/2 agents)" in claims
    for key in ("paper-shots", "paper-exact"):
        assert (docs_dir / "figures" / "transfer_matrix" / key / "heatmaps_unmitigated.png"
                ).read_bytes()[:4] == b"\x89PNG"
    out = capsys.readouterr().out
    assert "filled 2 tables" in out and "transfer/tuned-shots/training" in out


def test_summary_markdown_holds_every_table(tmp_path):
    d = _run_dir(tmp_path, "run", _result(0), "hybrid_ps")
    md = summary_markdown(json.loads((d / "transfer.json").read_text()),
                          json.loads((d / "training.json").read_text()),
                          ["heatmaps_unmitigated.png"])
    assert md.count("| f_train \\ f_inf |") == 2  # two shot counts, one mode
    assert "shots training" in md and "![heatmaps_unmitigated.png]" in md


def test_unclosed_marker_and_wrong_dirs_refused(tmp_path, capsys):
    with pytest.raises(ValueError, match="closed"):
        docs.fill("<!-- generated: a -->\nno end\n", {"a": "x"})
    assert docs.main(["--transfer", str(tmp_path), "--docs", str(tmp_path)]) == 2
    assert "not a transfer-matrix output dir" in capsys.readouterr().err


def test_readme_beside_the_docs_is_filled_too(tmp_path):
    shots_run = _run_dir(tmp_path, "shots", _result(0), "hybrid_ps")
    docs_dir = tmp_path / "docs"
    docs_dir.mkdir()
    readme = tmp_path / "README.md"
    readme.write_text("# front\n<!-- generated: transfer/claims -->\nstale\n"
                      "<!-- end generated -->\n")
    assert docs.main(["--transfer", str(shots_run), "--docs", str(docs_dir)]) == 0
    text = readme.read_text()
    assert "stale" not in text and "shots training (paper recipe)" in text


def test_ansatz_scaling_and_circuit_checks_fill_their_markers(tmp_path):
    run = tmp_path / "as"
    run.mkdir()
    (run / "summary.md").write_text("| ansatz | model |\n|---|---|\n| hsiao:2 | hybrid_ps |\n")
    (run / "ansatz_scaling.png").write_bytes(b"\x89PNG\r\n\x1a\nfake")
    (run / "summary.json").write_text('{"rows": [], "tuning": []}')
    checks = tmp_path / "checks.json"
    checks.write_text(json.dumps({"statevector_n2": {"worst_abs_diff": 3.1e-7, "limit": 2e-6},
                                  "aer_fake_adonis_2-0": {"worst_z": 2.25, "limit": 5.0,
                                                          "noise_visible": True}}))
    docs_dir = tmp_path / "docs"
    docs_dir.mkdir()
    (docs_dir / "c.md").write_text("a\n<!-- generated: ansatz_scaling/summary -->\nold\n"
                                   "<!-- end generated -->\nb\n<!-- generated: circuit_checks"
                                   " -->\nold\n<!-- end generated -->\n")
    assert docs.main(["--ansatz-scaling", str(run), "--circuit-checks", str(checks),
                      "--docs", str(docs_dir)]) == 0
    text = (docs_dir / "c.md").read_text()
    assert "| hsiao:2 | hybrid_ps |" in text and "old" not in text
    assert "| statevector_n2 | worst abs diff 3.1e-07 | 2e-06 |" in text
    assert "| aer_fake_adonis_2-0 | worst z 2.25 | 5 |" in text
    assert (docs_dir / "figures" / "ansatz_scaling" / "ansatz_scaling.png").is_file()
    # the run's data travels with the docs, for a later --merge
    assert (docs_dir / "figures" / "ansatz_scaling" / "summary.json").read_text() == \
        (run / "summary.json").read_text()
    assert docs.main(["--ansatz-scaling", str(tmp_path), "--docs", str(docs_dir)]) == 2


def test_floor_fills_the_benchmarks_readme(tmp_path, capsys):
    row = {"useful_agent_steps": 5.1e6, "wall_s": 98.7, "compile_s": 10.0, "rollout_s": 40.0,
           "update_s": 48.0, "host_s": 0.7, "achieved_gflops": 20.0, "floor_s": 21.0,
           "wall_over_floor": 4.7, "shape_floor_s": 70.0}
    payload = {"benchmark": "floor", "quick": False, "models": {"classical": row},
               "rates": {"matmul_gflops": 116.0, "circuits_per_s": 6e7,
                         "loop_iteration_s": 4e-8},
               "threads": {"threads": 2, "wall_s": 98.7, "compile_s": 10.0,
                           "one_thread_wall_s": 111.0, "one_thread_compile_s": 9.0,
                           "speedup": 1.15, "identical": True},
               "study_wall_s": 150.0}
    text = _fill_benchmark_block(tmp_path, capsys, "--floor", "floor", payload,
                                 Path("benchmarks") / "README.md")
    assert "| classical | 5.1e+06 | 98.7 |" in text
    assert "98.7 s, 10.0 s of it compiling (one thread: 9.0 s)" in text
    assert "run takes **1.15x** its time" in text


def test_kernels_fills_the_benchmarks_readme(tmp_path, capsys):
    rows = [{"agents": n, "loop_steps": 500, "wall_s": w, "profiled_s": 2 * w,
             "kernels": {}} for n, w in ((50, 0.010), (300, 0.035))]
    payload = {"benchmark": "kernels", "quick": False, "model": "hybrid_exact",
               "warm_episodes": 60, "repeats": 5, "rows": rows, "over_narrowest": [1.0, 3.5],
               "fit": {"fixed_us_per_loop_step": 10.0, "us_per_agent_per_loop_step": 0.2,
                       "fixed_share_at_narrowest": 0.5,
                       "profiled_us_per_agent_per_loop_step": 0.25},
               "top": [{"label": "dot f32[n,1,2]", "us_per_loop_step": [3.0, 16.0],
                        "executions_per_episode": 500, "us_per_agent": 0.052}]}
    text = _fill_benchmark_block(tmp_path, capsys, "--kernels", "kernels", payload,
                                 Path("benchmarks") / "README.md")
    assert "50 agents 20.0 us, 300 agents 70.0 us (3.50x)" in text
    assert "**10.00 us + 200 ns per agent**" in text and "is 50% of the 50-agent" in text
    assert "| dot f32[n,1,2] | 500 | 3.00 | 16.00 | 52.0 |" in text


def test_circuit_import_speed_fills_its_tables(tmp_path, capsys):
    payload = {"benchmark": "circuit_import_speed", "quick": False, "batch": 10000,
               "random_circuits": [{"qubits": 1, "ops": 10, "qjax": 2e7, "pennylane": 4e6,
                                    "ratio": 5.0, "ratio_range": [4.25, 6.5]},
                                   {"qubits": 2, "ops": 16, "qjax": 1e7}],
               "paper": {"from_qiskit": 6e7, "closed_form": 5e7, "ratio": 1.2},
               "gradient": {"batch": 2500, "shots": 1024, "rows": [
                   {"ansatz": "skolik:3", "qubits": 3, "shift_pairs": 33, "ps_ms": 272.0,
                    "ps_first_call_s": 7.5, "exact_ms": 8.4, "exact_first_call_s": 6.0,
                    "ratio": 32.4}]}}
    text = _fill_benchmark_block(tmp_path, capsys, "--circuit-import-speed",
                                 "circuit_import_speed", payload, Path("docs") / "c.md")
    assert "| 1 qubit | 10 | 20M/s | 4M/s | 5.0x (4.2-6.5) |" in text
    assert "| 2 qubits | 16 | 10M/s | not installed | - |" in text
    assert "| skolik:3 | 33 | 272.0 | 7.5 | 8.40 | 6.0 | 32x |" in text and "**1.20x**" in text


def _fill_benchmark_block(tmp_path, capsys, flag, name, payload, doc):
    """Fill ``benchmarks/<name>``'s block in ``tmp_path / doc`` from ``payload`` as the
    JSON of ``flag``; check that nothing else changed and that a ``--quick`` payload is
    refused. Returns the filled text."""
    js = tmp_path / f"{name}.json"
    js.write_text(json.dumps(payload))
    docs_dir = tmp_path / "docs"
    docs_dir.mkdir(exist_ok=True)
    path = tmp_path / doc
    path.parent.mkdir(exist_ok=True)
    path.write_text(f"x\n<!-- generated: benchmarks/{name} -->\nold\n<!-- end generated -->\ny\n")
    assert docs.main([flag, str(js), "--docs", str(docs_dir)]) == 0
    text = path.read_text()
    assert "old" not in text and text.startswith("x\n<!-- generated")
    assert text.endswith("<!-- end generated -->\ny\n")
    js.write_text(json.dumps({**payload, "quick": True}))  # a smoke run's numbers: refused
    assert docs.main([flag, str(js), "--docs", str(docs_dir)]) == 2
    assert f"not the JSON of a full benchmarks.{name} run" in capsys.readouterr().err
    return text


def test_ensemble_detail_against_numpy():
    """The generated per-model detail table of an ensemble run: median and quartiles of the
    solved seeds, the mean with unsolved seeds at the cap, the unsolved seeds by name."""
    from experiments.docs import ensemble_detail

    se = [120, -1, 300, 80, -1, 210]
    results = {"seeds": [10, 11, 12, 13, 14, 15], "models": {
        "hybrid_exact": {"solved_episode": se, "config": {"episodes": 1500},
                         "summary": {"episodes_run": 1500}},
        "classical": {"solved_episode": [-1] * 6, "config": {"episodes": 1500},
                      "summary": {"episodes_run": 1500}}}}
    rows = ensemble_detail(results).strip().splitlines()
    solved = np.array([120, 300, 80, 210])
    capped = np.mean([120, 1500, 300, 80, 1500, 210])
    assert rows[2] == (f"| hybrid_exact | {np.median(solved):g} | {np.percentile(solved, 25):g}–"
                       f"{np.percentile(solved, 75):g} | {capped:.1f} | 11, 14 | 1500 |")
    assert rows[3] == "| classical | — | — | 1500.0 | 10, 11, 12, 13, 14, 15 | 1500 |"
