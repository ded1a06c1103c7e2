"""The ansatz-scaling command: run plan, refused flags, the summary tables, a tiny run."""

import json

import pytest

from experiments import ansatz_scaling


def test_plan_orders_by_qubits_and_limits_parameter_shift():
    args = ansatz_scaling.parse_args(["--ansatze", "skolik:4,paper,hsiao:2",
                                      "--ps-max-qubits", "2"])
    assert ansatz_scaling.plan(args) == [
        ("paper", "hybrid_exact"), ("paper", "hybrid_ps"), ("hsiao:2", "hybrid_exact"),
        ("hsiao:2", "hybrid_ps"), ("skolik:4", "hybrid_exact")]
    default = ansatz_scaling.parse_args([])
    assert len(default.seeds) == 50 and default.transfer_shots == [128, 256, 512, 1024]
    assert {ansatz_scaling.info(a)["qubits"] for a in default.ansatze} == {1, 2, 3, 4}
    cfg = ansatz_scaling.train_config("hsiao:2", "hybrid_ps", default)
    assert cfg.shots == 1024  # the exact model's tuned lr, for both networks
    assert cfg.actor_lr == cfg.critic_lr == ansatz_scaling.TUNED_LR["hsiao:2"]
    with pytest.raises(ValueError, match="no tuned learning rate for 'hsiao:5'"):
        ansatz_scaling.train_config("hsiao:5", "hybrid_exact", default)


@pytest.mark.parametrize("argv", [["--ansatze", "hsiao:9"], ["--ansatze", "nope"],
                                  ["--models", "classical"], ["--ansatze", "paper,paper"],
                                  ["--transfer-shots", "0"], ["--ps-max-qubits", "0"]])
def test_bad_flags_are_argparse_errors(argv):
    with pytest.raises(SystemExit) as e:
        ansatz_scaling.parse_args(argv)
    assert e.value.code == 2


def test_tables_show_every_row_and_cell():
    t = {"frequencies_hz": [50.0, 100.0], "shots": [128, 1024], "episodes_per_agent": 2,
         "mean_s": [[1.0, 2.0], [3.0, 4.5]], "sem_s": [[0.1, 0.2], [0.3, 0.4]],
         "full_seconds": [10.0, 10.0]}
    rows = [{"ansatz": "hsiao:2", "model": "hybrid_exact", "qubits": 2,
             "circuit_parameters": 6, "lr": 0.01, "episodes": 500, "seeds": 3, "solved": 2,
             "episodes_to_solve_mean": 120.4, "episodes_to_solve_sem": 10.2,
             "train_wall_s": 12.0, "transfer": t}]
    md = ansatz_scaling.tables(rows, 500)
    assert "| hsiao:2 | 2 | 6 | hybrid_exact | 0.01 | 500 | 2/3 | 120 ± 10 |" in md
    assert "| hsiao:2 | hybrid_exact | 1.00 ± 0.10 | 2.00 ± 0.20 | 3.00 ± 0.30 | 4.50 ± 0.40 |" in md
    assert "50 Hz, 128 | 50 Hz, 1024 | 100 Hz, 128 | 100 Hz, 1024" in md


def test_merge_orders_rows_and_refuses_duplicates(tmp_path):
    def run(name, rows):
        d = tmp_path / name
        d.mkdir()
        (d / "summary.json").write_text(json.dumps({"rows": rows}))
        return d

    def row(a, m, q):
        return {"ansatz": a, "model": m, "qubits": q}

    a = run("a", [row("paper", "hybrid_ps", 1), row("skolik:2", "hybrid_exact", 2)])
    b = run("b", [row("hsiao:4", "hybrid_exact", 4), row("paper", "hybrid_exact", 1)])
    got = [(r["ansatz"], r["model"]) for r in ansatz_scaling.merge([a, b])[0]]
    assert got == [("paper", "hybrid_exact"), ("paper", "hybrid_ps"),
                   ("skolik:2", "hybrid_exact"), ("hsiao:4", "hybrid_exact")]
    with pytest.raises(ValueError, match="in two of the merged runs"):
        ansatz_scaling.merge([a, a])
    with pytest.raises(ValueError, match="no summary.json"):
        ansatz_scaling.merge([a, tmp_path])


def test_tuning_rows_travel_with_the_summary(tmp_path):
    """A run's ``summary.json`` keeps its tuning rows, so a merge of summaries alone (the
    sweeps' directories gone) still writes the tuning table; a complete sweep wins over a
    stopped one, and a sweep on disk under ``--out`` over both."""
    def run(name, tuning):
        d = tmp_path / name
        d.mkdir()
        rows = [{"ansatz": t["ansatz"], "model": "hybrid_exact", "qubits": 2} for t in tuning]
        (d / "summary.json").write_text(json.dumps({"rows": rows, "tuning": tuning}))
        return d

    stopped = {"ansatz": "skolik:2", "lr_used": 0.01, "choice": 0.02, "solved": 3, "n": 16,
               "lo": 400.0, "hi": 900.0, "complete": False, "episodes_done": 300,
               "episodes": 1500, "decided": False}
    done = {"ansatz": "hsiao:2", "lr_used": 0.01, "choice": 0.01, "solved": 7, "n": 16,
            "mean_capped": 1135.2, "on_edge": False, "complete": True}
    a, b = run("a", [stopped]), run("b", [done])
    rows, tuning = ansatz_scaling.merge([a, b])
    assert [r["ansatz"] for r in rows] == [t["ansatz"] for t in tuning] == ["hsiao:2",
                                                                            "skolik:2"]
    md = ansatz_scaling.tuning_markdown(tuning)
    assert "| hsiao:2 | 0.01 | 0.01 | 7/16 | 1135 | no | complete |" in md
    assert "| skolik:2 | 0.01 | 0.02 | 3/16 | 400-900 | - | stopped at episode 300" in md
    sweep = ansatz_scaling.tune_dir(tmp_path / "out", "skolik:2")
    sweep.mkdir(parents=True)
    (sweep / "sweep.json").write_text(json.dumps({
        "best_summary": {"lr": 0.01, "n_solved": 12, "n": 16, "mean_capped": 913.0},
        "best_on_edge": {"lr": False}}))
    _, tuning = ansatz_scaling.merge([a, b], tmp_path / "out")
    assert tuning[1]["complete"] and tuning[1]["solved"] == 12


@pytest.mark.slow
def test_tiny_run_writes_summary_and_figure(tmp_path):
    out = tmp_path / "as"
    ansatz_scaling.main(["--seeds", "2", "--episodes", "2", "--ansatze", "paper,skolik:2",
                         "--models", "hybrid_exact", "--transfer-episodes", "1",
                         "--transfer-shots", "128", "--transfer-frequencies", "50",
                         "--no-progress", "--out", str(out)])
    data = json.loads((out / "summary.json").read_text())
    assert [(r["ansatz"], r["model"]) for r in data["rows"]] == [
        ("paper", "hybrid_exact"), ("skolik:2", "hybrid_exact")]
    assert data["rows"][1]["transfer"]["noise"]["qubits"] == ["QB3", "QB1"]
    for r in data["rows"]:
        assert 0 < r["transfer"]["mean_s"][0][0] <= 10.0
    assert (out / "ansatz_scaling.png").read_bytes()[:4] == b"\x89PNG"
    assert "| skolik:2 | 2 |" in (out / "summary.md").read_text()


def test_tuning_table_reads_finished_and_stopped_sweeps(tmp_path):
    done = ansatz_scaling.tune_dir(tmp_path, "hsiao:2")
    done.mkdir(parents=True)
    (done / "sweep.json").write_text(json.dumps({
        "best_summary": {"lr": 0.01, "n_solved": 7, "n": 16, "mean_capped": 1135.2},
        "best_on_edge": {"lr": False}}))
    stopped = ansatz_scaling.tune_dir(tmp_path, "skolik:4")
    stopped.mkdir(parents=True)
    (stopped / "sweep_status.json").write_text(json.dumps({
        "episodes_done": 400, "episodes": 1500, "leader": {"lr": 0.01}, "decided": False,
        "points": [{"lr": 0.005, "n_solved": 5, "n": 16, "lo": 372.1, "hi": 1127.7},
                   {"lr": 0.01, "n_solved": 7, "n": 16, "lo": 346.7, "hi": 964.9}]}))
    md = ansatz_scaling.tuning_markdown(
        ansatz_scaling.tuning_rows(tmp_path, ["hsiao:2", "skolik:4", "paper"]))
    lr = ansatz_scaling.TUNED_LR
    assert f"| hsiao:2 | {lr['hsiao:2']} | 0.01 | 7/16 | 1135 | no | complete |" in md
    assert (f"| skolik:4 | {lr['skolik:4']} | 0.01 | 7/16 | 347-965 | - | stopped at episode "
            "400 of 1500 (leader, undecided) |") in md
    assert "| paper |" not in md  # no sweep on disk: no row
    assert ansatz_scaling.tuning_markdown(ansatz_scaling.tuning_rows(tmp_path, ["paper"])) == ""


def test_a_finished_rows_deployment_is_read_back_not_rerun(tmp_path, monkeypatch):
    import qjax.transfer

    argv = ["--seeds", "2", "--episodes", "2", "--ansatze", "paper", "--models", "hybrid_exact",
            "--transfer-episodes", "1", "--transfer-shots", "128", "--transfer-frequencies", "50",
            "--no-progress", "--out", str(tmp_path)]
    ansatz_scaling.main(argv)
    first = json.loads((tmp_path / "summary.json").read_text())["rows"]
    calls = []
    real = qjax.transfer.run_transfer
    monkeypatch.setattr(qjax.transfer, "run_transfer",
                        lambda *a, **k: calls.append(k["shots"]) or real(*a, **k))
    ansatz_scaling.main(argv)
    again = json.loads((tmp_path / "summary.json").read_text())["rows"]
    assert calls == []
    assert again[0]["transfer"] == first[0]["transfer"] and not again[0]["trained_now"]
    # other deployment settings: deployed again
    ansatz_scaling.main([a if a != "128" else "256" for a in argv])
    assert calls == [[256]]
    assert json.loads((tmp_path / "summary.json").read_text())["rows"][0]["transfer"]["shots"] \
        == [256]
