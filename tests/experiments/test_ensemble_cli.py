"""The ensemble CLI on a tiny config: outputs, resume, and bad input refused up front."""

import json
import time

import pytest

from experiments import ensemble
from qjax.models import MODEL_NAMES

TINY = ["--seeds", "2", "--models", "hybrid_exact,hybrid_ps", "--episodes", "4",
        "--episode-seconds", "0.1", "--shots", "64", "--chunk", "2", "--no-progress"]


@pytest.fixture(scope="module")
def tiny_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "ens"
    assert ensemble.main(TINY + ["--out", str(out)]) == 0
    return out


def test_outputs(tiny_out, capsys):
    for name in ("results.json", "returns_hybrid_exact.csv", "returns_hybrid_ps.csv",
                 "solve_episodes.csv", "summary.md", "summary.csv", "learning_curves.png",
                 "episodes_to_solve.png"):
        assert (tiny_out / name).stat().st_size > 0, name
    res = json.loads((tiny_out / "results.json").read_text())
    assert res["seeds"] == [0, 1]
    m = res["models"]["hybrid_ps"]
    assert m["config"]["shots"] == 64 and m["config"]["episode_seconds"] == 0.1
    assert len(m["returns"]) == 2 and len(m["returns"][0]) == 4
    assert res["models"]["hybrid_exact"]["paper"]["mean"] == 161.6
    assert res["tuning"]["chosen"]["hybrid_exact"]["actor_lr"] == \
        m["config"]["actor_lr"]  # hybrid_ps uses the hybrid's tuned values
    table = (tiny_out / "summary.md").read_text()
    assert "161.6 ± 56.3" in table and "hybrid_ps" in table
    # per-agent checkpoints for inference
    assert (tiny_out / "hybrid_exact" / "agents" / "seed_1" / "meta.json").exists()


def test_resume_reproduces(tiny_out):
    before = json.loads((tiny_out / "results.json").read_text())
    assert ensemble.main(TINY + ["--out", str(tiny_out), "--resume"]) == 0
    after = json.loads((tiny_out / "results.json").read_text())
    for m in before["models"]:
        assert after["models"][m]["returns"] == before["models"][m]["returns"]
        assert after["models"][m]["solved_episode"] == before["models"][m]["solved_episode"]


def test_different_run_in_out_refused_before_training(tiny_out, capsys):
    t0 = time.perf_counter()
    other = [a if a != "64" else "128" for a in TINY]  # other shot count
    assert ensemble.main(other + ["--out", str(tiny_out)]) == 2
    err = capsys.readouterr().err
    assert "different run" in err and "shots" in err
    assert time.perf_counter() - t0 < 5  # refused before any compilation or training


@pytest.mark.parametrize("bad", [
    ["--seeds", "0"], ["--seeds", "-3"], ["--seeds", "a"], ["--episodes", "0"],
    ["--episodes", "-1"], ["--shots", "0"], ["--shots", "-8"], ["--models", "dqn"],
    ["--frequency", "0"], ["--frequency", "nan"], ["--shots", "16777217"],
    ["--seeds", "4294967296,0"], ["--episodes", "2147483648"],
    ["--ansatz", "nope"], ["--ansatz", "hsiao:9"], ["--ansatz", "reupload:2"],
])
def test_bad_input(bad, capsys):
    with pytest.raises(SystemExit) as e:
        ensemble.parse_args(bad)
    assert e.value.code == 2
    assert "error" in capsys.readouterr().err


def test_ansatz_on_n_qubits_reaches_the_config():
    args = ensemble.parse_args(["--ansatz", "skolik:4"])
    actor, _ = ensemble.make_config("hybrid_exact", args).make_models()
    assert actor.ansatz.circuit.n_qubits == 4


def test_defaults_are_the_papers_setup():
    args = ensemble.parse_args([])
    assert args.seeds == list(range(50))
    assert args.models == ["classical", "hybrid_exact", "hybrid_ps"]
    assert args.episodes == 1500 and args.frequency == 50.0 and args.shots == 1024
    c = ensemble.make_config("hybrid_ps", args)
    assert c.max_steps == 500 and c.shots == 1024 and c.solve_window == 100


def test_shard_flags_default_is_unsharded_and_bad_counts_are_refused():
    import argparse

    import jax

    from experiments import _cli

    p = _cli.add_shard_flags(argparse.ArgumentParser())
    assert _cli.mesh_from_args(p.parse_args([])) is None
    assert _cli.mesh_from_args(p.parse_args(["--shard"])).devices.size == jax.device_count()
    with pytest.raises(ValueError, match="JAX sees only"):
        _cli.mesh_from_args(p.parse_args(["--shard", str(jax.device_count() + 1)]))


def test_shard_flag_runs_the_sharded_path_with_the_same_results(tiny_out, tmp_path, capsys):
    """``--shard`` routes the run through ``qjax.parallel.train_sharded`` (its multi-device
    equality is tests/test_parallel.py's); on the devices this process has it writes the
    unsharded run's per-seed results, and more devices than exist are refused in one line."""
    import jax

    out = tmp_path / "sharded"
    assert ensemble.main(TINY + ["--models", "hybrid_exact", "--out", str(out), "--shard"]) == 0
    name = "returns_hybrid_exact.csv"
    assert (out / name).read_text() == (tiny_out / name).read_text()
    capsys.readouterr()
    assert ensemble.main(TINY + ["--out", str(tmp_path / "x"), "--shard",
                                 str(jax.device_count() + 1)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "JAX sees only" in err[0], err


def test_split_trains_each_part_as_its_own_batch(tiny_out, tmp_path, capsys):
    """``--split 2`` on 2 seeds: each seed is a batch of its own, its returns those of
    ``train`` on that seed alone (not necessarily the 2-seed batch's); the parts' checkpoint
    directories are the run, resumed only split the same way."""
    import numpy as np

    from qjax.agents import train

    out = tmp_path / "split"
    args = TINY + ["--models", "hybrid_exact", "--out", str(out), "--split", "2"]
    assert ensemble.main(args) == 0
    res = json.loads((out / "results.json").read_text())["models"]["hybrid_exact"]
    cfg = ensemble.make_config("hybrid_exact", ensemble.parse_args(TINY))
    for seed in (0, 1):
        alone = train(cfg, [seed], progress=False, chunk_episodes=2)
        assert np.array_equal(np.array(res["returns"][seed], float), alone.returns[0],
                              equal_nan=True)
        assert (out / "hybrid_exact" / f"part_{seed}" / "run.json").exists()
    assert ensemble.main(args + ["--resume"]) == 0
    again = json.loads((out / "results.json").read_text())["models"]["hybrid_exact"]
    assert (again["returns"], again["solved_episode"]) == (res["returns"],
                                                           res["solved_episode"])
    assert json.loads((out / "results.json").read_text())["split"] == {"hybrid_exact": 2}
    capsys.readouterr()
    # another layout is refused, naming the one on disk, before any training
    assert ensemble.main(TINY + ["--models", "hybrid_exact", "--out", str(out),
                                 "--resume"]) == 2
    assert "trained as 2 batches (--split 2)" in capsys.readouterr().err
    assert ensemble.main(TINY + ["--out", str(tiny_out), "--resume", "--split", "2"]) == 2
    assert "trained as one batch (--split 1)" in capsys.readouterr().err
    # --overwrite discards the other layout: one batch again, the parts gone
    assert ensemble.main(TINY + ["--models", "hybrid_exact", "--out", str(out),
                                 "--overwrite"]) == 0
    assert not list((out / "hybrid_exact").glob("part_*"))
    assert json.loads((out / "results.json").read_text())["split"] == {"hybrid_exact": 1}
    for bad in (args[:-1] + ["3"], TINY + ["--split", "2", "--shard"],
                ["--tune", "--split", "2"]):  # more parts than seeds; sharded; tuning
        with pytest.raises(SystemExit):
            ensemble.parse_args(bad)


def test_default_split_two_classical_batches_one_per_hybrid(tmp_path):
    """Without ``--split`` the classical model trains as two batches (``part_0``, ``part_1``)
    and each hybrid as one; a single seed is one batch whatever the model; ``--split N``
    applies to every model; a sharded run is one batch per model."""
    out = tmp_path / "default"
    assert ensemble.main(TINY[:3] + ["classical,hybrid_exact"] + TINY[4:]
                         + ["--out", str(out)]) == 0
    assert json.loads((out / "results.json").read_text())["split"] == {
        "classical": 2, "hybrid_exact": 1}
    assert [p.name for p in sorted((out / "classical").glob("part_*"))] == ["part_0",
                                                                           "part_1"]
    assert not list((out / "hybrid_exact").glob("part_*"))
    assert "classical as 2" in (out / "summary.md").read_text()
    assert ensemble.parse_args(["--seeds", "1"]).split == {m: 1 for m in MODEL_NAMES}
    assert ensemble.parse_args(["--split", "3"]).split == {m: 3 for m in MODEL_NAMES}
    assert ensemble.parse_args(["--shard"]).split == {m: 1 for m in MODEL_NAMES}
