"""Every benchmark runs on a tiny config and writes valid JSON; a missing peer is skipped.

These check that the benchmarks run, not how fast anything is: no wall-clock assertions.
They run in-process (JAX is already loaded) with each benchmark's ``--quick`` flag.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from benchmarks import (
    circuit_import_speed,
    circuit_speed,
    deploy_lanes,
    ensemble_vs_paper_loop,
    env_speed,
    scaling,
)
from benchmarks.baselines import paper_loop


def _load(path):
    doc = json.loads(path.read_text())
    assert doc["environment"]["jax"] and doc["environment"]["date_utc"]
    return doc


def test_env_speed_quick(tmp_path):
    out = tmp_path / "env.json"
    env_speed.main(["--quick", "--batch-sizes", "50", "--out", str(out)])
    doc = _load(out)
    (row,) = doc["rows"]
    assert row["batch"] == 50
    for col in ("qjax", "qjax_vmap_reset", "qjax_noreset"):
        assert row[col]["steps_per_s"] > 0 and row[col]["compile_s"] >= 0
    assert doc["target"]["statement"]


def test_circuit_import_speed_quick(tmp_path):
    out = tmp_path / "import.json"
    circuit_import_speed.main(["--quick", "--out", str(out)])
    doc = _load(out)
    assert [r["qubits"] for r in doc["random_circuits"]] == list(circuit_import_speed.SIZES)
    for r in [*doc["random_circuits"], doc["paper"]]:
        lo, hi = r["ratio_range"]
        assert lo <= r["ratio"] <= hi
    (g,) = doc["gradient"]["rows"]  # --quick: skolik:2 only
    assert g["ansatz"] == "skolik:2" and g["qubits"] == 2 and g["shift_pairs"] > 0
    assert g["ps_ms"] > 0 and g["exact_ms"] > 0 and g["ratio"] == g["ps_ms"] / g["exact_ms"]


def test_deploy_lanes_quick(tmp_path):
    out = tmp_path / "lanes.json"
    deploy_lanes.main(["--quick", "--ansatz", "hsiao:2", "--out", str(out)])
    doc = _load(out)
    whole, lanes = doc["rows"]
    assert whole["lanes"] is None and lanes["lanes"] == 3
    assert whole["episodes"] == lanes["episodes"] == 4
    assert whole["steps_sum"] == lanes["steps_sum"] >= 4  # the benchmark checks every step
    assert lanes["ratio_vs_whole"] == whole["median_s"] / lanes["median_s"]


def test_circuit_speed_quick(tmp_path):
    out = tmp_path / "circuit.json"
    circuit_speed.main(["--quick", "--batch-sizes", "10", "--out", str(out)])
    doc = _load(out)
    (row,) = doc["rows"]
    assert row["qjax_exact"]["circuits_per_s"] > 0 and row["qjax_shots"]["circuits_per_s"] > 0
    for col in ("qjax_exact", "qjax_shots", "qjax_exact_xla_trig", "pennylane"):
        assert row[col]["stream_circuits_per_s"] > 0
    assert row["stream_ratio_exact_vs_pennylane"] > 0
    # batch 10 is below the target's range: measured, not judged
    assert doc["target"]["stream"]["met"] is None
    assert doc["target"]["one_call_at_a_time"]["met"] is None
    assert doc["shots"] == 1024


def test_paper_loop_quick(tmp_path):
    out = tmp_path / "paper.json"
    paper_loop.main(["--quick", "--models", "classical", "hybrid_ps", "--out", str(out)])
    doc = _load(out)
    rows = {r["model"]: r for r in doc["rows"]}
    # per step: actor + critic forward, and a +-pi/2 pair each; plus V(s_T) once per episode
    assert rows["hybrid_ps"]["circuits_per_step"] == pytest.approx(6.0 + 1 / 5)
    assert rows["classical"]["circuits_per_step"] == 0
    assert rows["hybrid_ps"]["steps"] == 5 and rows["hybrid_ps"]["s_per_step"] > 0


@pytest.mark.slow  # compiles the trainer (~15-30 s of XLA on this 2-core machine)
def test_ensemble_vs_paper_loop_and_scaling_quick(tmp_path):
    # Same tiny TrainConfig and seed count in both: the trainer compiles once.
    out = tmp_path / "training.json"
    ensemble_vs_paper_loop.main(["--quick", "--out", str(out)])
    doc = _load(out)
    q = doc["qjax"]["hybrid_exact"]
    assert q["seeds"] == 2 and q["episodes"] == 2 and q["run_s"] > 0
    assert q["ratio_at_mean_length"] > 0
    assert doc["extrapolation"]["ensemble_total"]["paper_style_hours"] > 0

    out = tmp_path / "scaling.json"
    scaling.main(["--quick", "--seeds", "2", "--out", str(out)])
    doc = _load(out)
    assert [r["seeds"] for r in doc["rows"]] == [2]
    assert (tmp_path / "scaling.png").stat().st_size > 0


def test_missing_peers_are_skipped_with_a_clear_line(tmp_path, monkeypatch, capsys):
    # A None entry in sys.modules makes ``import`` raise ImportError, as if not installed.
    for mod in ("gymnax", "gymnasium.envs.classic_control.cartpole", "pennylane",
                "qiskit_aer"):
        monkeypatch.setitem(sys.modules, mod, None)
    out = tmp_path / "env.json"
    env_speed.main(["--quick", "--batch-sizes", "50", "--out", str(out)])
    doc = _load(out)
    assert doc["rows"][0]["gymnax"] is None and doc["rows"][0]["gymnasium_vec"] is None
    assert set(doc["skipped"]) == {"gymnax", "gymnasium_vec"}
    assert doc["target"]["met"] is None

    out = tmp_path / "circuit.json"
    circuit_speed.main(["--quick", "--batch-sizes", "10", "--out", str(out)])
    doc = _load(out)
    assert doc["rows"][0]["pennylane"] is None and "qiskit_aer" not in doc["rows"][0]
    assert set(doc["skipped"]) == {"pennylane", "qiskit_aer"}

    text = capsys.readouterr().out
    assert "[skip] gymnax: cannot import gymnax" in text
    assert "[skip] pennylane: cannot import pennylane" in text
    assert "[skip] qiskit_aer: cannot import qiskit_aer" in text


def test_scaling_saturation_point_ignores_a_single_bump():
    """The per-seed cost stops falling where no bigger batch is 20 % cheaper (a noisy
    point in between does not end the fall); None while the last point still falls."""
    rows = [{"seeds": n, "s_per_seed_episode": c}
            for n, c in [(1, 1.35), (10, 0.32), (50, 0.37), (200, 0.213), (1000, 0.21)]]
    assert scaling.saturation_point(rows) == 200
    assert scaling.saturation_point(rows[:4]) is None
    assert scaling.saturation_point([{"seeds": 1, "s_per_seed_episode": 1.0},
                                     {"seeds": 10, "s_per_seed_episode": 0.95}]) == 1


@pytest.mark.slow  # compiles the classical trainer
def test_floor_quick(tmp_path):
    """The floor benchmark's FLOP count is the network shapes' (classical: 3-128-256 MLPs),
    and its wall-time split adds up."""
    from benchmarks import floor

    out = tmp_path / "floor.json"
    doc = floor.main(["--quick", "--models", "classical", "hybrid_exact", "--split", "2",
                      "--transfer", "--grid", "--out", str(out)])
    _load(out)
    t = doc["transfer"]  # --quick: the two highest f_train, 2 seeds each
    assert list(t["rows"]) == ["50 Hz", "100 Hz"] and t["seeds"] == 2
    for r in t["rows"].values():
        assert r["useful_agent_steps"] > 0 and r["circuit_evaluations"] > 0
        parts = r["compile_s"] + r["rollout_s"] + r["update_s"] + r["host_s"]
        assert parts >= 0.99 * r["wall_s"]  # the split covers the whole wall time
    assert t["total_s"] == pytest.approx(t["train_s"] + t["inference_s"])
    assert "The transfer study the CLI's way, into a fresh directory" in floor.markdown_table(doc)
    assert doc["concurrent"]["identical"] is True  # the models at once: the same results
    from qjax.agents.train import usable_cores

    assert ("threads" in doc) == (usable_cores() > 1)
    if "threads" in doc:  # the classical episode loop on threads: the same results
        assert doc["threads"]["identical"] is True
        assert "its agent groups shared out" in floor.markdown_table(doc)
    g = doc["grid"]  # every learning rate x the 2 seeds in one batch, and each alone
    assert g["grid"]["agents"] == len(floor.GRID_LR) * 2 == g["same_config"]["agents"]
    assert g["alone"]["agents"] == 2 and len(g["separate"]) == len(floor.GRID_LR)
    assert g["steps_ratio"] == pytest.approx(g["grid"]["useful_agent_steps"]
                                             / g["alone"]["useful_agent_steps"])
    assert "A learning-rate grid as one batch" in floor.markdown_table(doc)
    for r in [g["alone"], g["grid"], *g["separate"]]:  # the loops' lengths and bounds
        lp = r["loop"]
        assert lp["longest_agent_steps"] <= lp["chunk_sync_steps"] <= lp["loop_steps"]
        assert lp["loop_steps"] * r["agents"] >= r["useful_agent_steps"] >= lp["loop_steps"]
    assert "meeting every chunk" in floor.markdown_table(doc)
    widths = [c["agents"] for c in g["width_curve"]]  # the shares' and batches' widths
    assert widths == [1, 2, 6, 12]
    for c in g["width_curve"]:
        assert c["rollout_us_per_loop_step"] > 0 and c["episode_us_per_loop_step"] > 0
        assert c["loop_steps"] * c["agents"] >= c["useful_agent_steps"] >= c["loop_steps"]
        assert 0 < c["pairs"] <= c["useful_agent_steps"] and c["update_us_per_pair"] > 0
    assert "One episode at each batch width" in floor.markdown_table(doc)
    assert set(doc["split"]["models"]) == {"classical", "hybrid_exact"}
    assert "concurrent batches of its seeds" in floor.markdown_table(doc)
    row = doc["models"]["classical"]
    fa = 2 * (3 * 128 + 128 * 256 + 256 * 2)
    fc = 2 * (3 * 128 + 128 * 256 + 256 * 1)
    assert row["forward_flop_actor"] == fa and row["forward_flop_critic"] == fc
    assert row["useful_flop"] == pytest.approx(row["useful_agent_steps"] * (4 * fa + 3 * fc))
    parts = row["compile_s"] + row["rollout_s"] + row["update_s"] + row["host_s"]
    assert parts >= 0.99 * row["wall_s"]  # the split covers the whole wall time
    assert doc["rates"]["matmul_gflops"] > 0 and row["wall_over_floor"] > 1
    # the floors are at the best of the rates measured at the start and the end
    assert doc["rates"]["matmul_gflops"] == max(doc["rates_start"]["matmul_gflops"],
                                                doc["rates_end"]["matmul_gflops"])
    assert doc["rates"]["loop_iteration_s"] == min(doc["rates_start"]["loop_iteration_s"],
                                                   doc["rates_end"]["loop_iteration_s"])
    assert row["floor"]["matmul_s"] == pytest.approx(
        row["useful_flop"] / (doc["rates"]["matmul_gflops"] * 1e9))


def test_permutation_p_matches_exact_enumeration():
    """The floor benchmark's permutation test against the exact p-value of every relabelling
    (5 sigma of the Monte-Carlo estimate)."""
    import itertools

    from benchmarks.floor import permutation_p

    a, b = np.array([1.0, 2.0, 3.0, 7.0]), np.array([4.0, 5.0, 6.0, 9.0, 8.0])
    both, obs = np.concatenate([a, b]), abs(a.mean() - b.mean())
    splits = list(itertools.combinations(range(9), 4))
    exact = np.mean([abs(both[list(c)].mean() - np.delete(both, c).mean()) >= obs - 1e-12
                     for c in splits])
    n = 10_000
    assert abs(permutation_p(a, b, n=n) - exact) <= 5 * np.sqrt(exact * (1 - exact) / n) + 1 / n


def test_time_pair_alternates_the_peers_in_samples_of_many_calls(monkeypatch):
    """On a fake clock (a call of ``a`` costs 1 ms, of ``b`` 3 ms): each sample is enough
    back-to-back calls to last ``min_sample_s``, the samples alternate a, b, a, b, times
    are per call, and the ratio is taken within each round."""
    from benchmarks import _common

    clock, calls = [0.0], []

    def peer(name, cost):
        def f():
            calls.append(name)
            clock[0] += cost
        return f

    monkeypatch.setattr(_common.time, "perf_counter", lambda: clock[0])
    t = _common.time_pair(peer("a", 1e-3), peer("b", 3e-3), repeats=3, min_sample_s=0.1)
    # warm-up a, b; one call each to size the samples (100 and 34 calls); then 3 rounds
    assert calls[:4] == ["a", "b", "a", "b"]
    rounds = calls[4:]
    assert rounds == (["a"] * 100 + ["b"] * 34) * 3
    assert t.a.samples == pytest.approx((1e-3,) * 3) and t.b.median == pytest.approx(3e-3)
    assert t.ratio == pytest.approx(3.0) and t.ratio_min <= t.ratio <= t.ratio_max
    alone = _common.time_pair(peer("a", 1e-3), None, repeats=2, min_sample_s=0.01)
    assert alone.b is None and np.isnan(alone.ratio) and alone.a.repeats == 2
    with pytest.raises(ValueError, match="repeats"):
        _common.time_pair(peer("a", 1e-3), None, repeats=0)


def test_loop_profile():
    """A one-batch run's loop length and its bounds from the returns (length = return;
    NaN = not played), against sums written out by hand for three agents, four episodes,
    chunks of two."""
    from benchmarks.floor import loop_profile

    returns = np.array([[10, 500, 500, np.nan],   # solved after episode 3
                        [20, 30, 40, 50],
                        [60, 5, 120, 101]])
    lp = loop_profile(returns, chunk=2, block=50)
    assert lp["loop_steps"] == 60 + 500 + 500 + 101  # each episode's longest
    assert lp["chunk_sync_steps"] == max(510, 50, 65) + max(500, 90, 221)
    assert lp["longest_agent_steps"] == 1010
    assert lp["pairs"] == (1 + 10 + 10) + (1 + 1 + 1 + 1) + (2 + 1 + 3 + 3)


def test_fresh_programs_makes_the_next_pass_trace_again():
    """A pass after :func:`benchmarks.floor.fresh_programs` pays what a fresh process pays:
    it traces every program the process's first pass traced (JAX's trace events, by
    function name), none taken from a compiled program the process still holds."""
    import jax

    from benchmarks.floor import fresh_programs
    from qjax.agents import TrainConfig, train

    traced: list[str] = []

    def listen(event, _duration, fun_name=None, **_):
        if event == "/jax/core/compile/jaxpr_trace_duration":
            traced.append(fun_name)

    config = TrainConfig(model="hybrid_exact", episode_seconds=0.6, episodes=4,
                         solve_window=3, block_steps=10, actor_lr=0.0123)
    passes = []
    jax.monitoring.register_event_duration_secs_listener(listen)
    try:
        for fresh in (False, False, True):
            if fresh:
                fresh_programs()
            traced.clear()
            train(config, [0, 1], progress=False)
            passes.append(set(traced))
    finally:
        jax.monitoring.unregister_event_duration_listener(listen)
    first, held, after = passes
    assert "run" in first and "run" not in held  # (the chunk program, held after pass one)
    assert first <= after, first - after
