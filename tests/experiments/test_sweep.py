"""The sweep CLI: grid parsing and refusals, one batch equal to separate runs (results and
collapse diagnostics), resume."""

import argparse
import csv
import json

import jax
import numpy as np
import pytest

from experiments import sweep
from qjax.agents import TrainConfig, train

TINY = ["--model", "hybrid_exact", "--seeds", "3,7", "--episodes", "4",
        "--episode-seconds", "0.2", "--chunk", "2", "--no-progress",
        "--grid", "lr=0.01,0.2", "--grid", "gamma=0.9,0.99"]


def test_parse_grid_refuses_bad_keys_and_values():
    with pytest.raises(argparse.ArgumentTypeError, match="valid keys: lr, actor_lr"):
        sweep.parse_grid("episodes=10,20")
    with pytest.raises(argparse.ArgumentTypeError, match="not a number"):
        sweep.parse_grid("gamma=0.9,abc")
    with pytest.raises(argparse.ArgumentTypeError, match="repeated"):
        sweep.parse_grid("lr=0.1,0.10")
    with pytest.raises(argparse.ArgumentTypeError, match="at least one value"):
        sweep.parse_grid("lr=")
    assert sweep.parse_grid("normalize_returns=true,0") == ("normalize_returns", [True, False])
    assert sweep.parse_grid(" lr = 1e-3, 0.5") == ("lr", [1e-3, 0.5])


def test_every_key_is_a_trainer_array_leaf():
    from qjax.agents import HParams

    for k in sweep.sweep_keys():
        for field in sweep.TIED.get(k, (k,)):
            assert field in HParams._fields


def test_overlapping_keys_and_bad_values_refused(tmp_path, capsys):
    base = TrainConfig(model="classical", episodes=4)
    with pytest.raises(ValueError, match="overlap"):
        sweep.build_batch(base, {"lr": [0.1], "actor_lr": [0.2]}, [0])
    assert sweep.main(["--model", "classical", "--seeds", "2", "--grid", "gamma=0.5,1.5",
                       "--out", str(tmp_path / "s")]) == 2
    assert "gamma must be" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()


def test_build_batch_order_and_tied_lr():
    base = TrainConfig(model="classical", episodes=4)
    points, configs, seeds = sweep.build_batch(base, {"lr": [0.1, 0.2], "gamma": [0.5]}, [4, 5])
    assert points == [{"lr": 0.1, "gamma": 0.5}, {"lr": 0.2, "gamma": 0.5}]
    assert seeds == [4, 5, 4, 5]
    assert [(c.actor_lr, c.critic_lr, c.gamma) for c in configs] == \
        [(0.1, 0.1, 0.5)] * 2 + [(0.2, 0.2, 0.5)] * 2


def test_last_mean_return_skips_unplayed():
    r = np.array([[1.0, 2.0, 3.0, np.nan], [np.nan] * 4, [5.0, 6.0, 7.0, 8.0]])
    got = sweep.last_mean_return(r, n=2)
    assert got[0] == 2.5 and np.isnan(got[1]) and got[2] == 7.5


@pytest.fixture(scope="module")
def tiny_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "s"
    assert sweep.main(TINY + ["--out", str(out)]) == 0
    return out


def _rows(out):
    with open(out / "sweep.csv") as f:
        return list(csv.DictReader(f))


def test_outputs_match_separate_runs(tiny_out):
    rows = _rows(tiny_out)
    assert list(rows[0]) == ["lr", "gamma", "seed", "solved_episode", "last100_mean_return"]
    assert len(rows) == 8
    assert [(float(r["lr"]), float(r["gamma"]), int(r["seed"])) for r in rows[:4]] == \
        [(0.01, 0.9, 3), (0.01, 0.9, 7), (0.01, 0.99, 3), (0.01, 0.99, 7)]
    # agent (lr=0.2, gamma=0.99) in the batch == the same config trained on its own
    cfg = TrainConfig(model="hybrid_exact", episodes=4, episode_seconds=0.2, actor_lr=0.2,
                      critic_lr=0.2, gamma=0.99)
    alone = train(cfg, [7], progress=False)
    row = next(r for r in rows if float(r["lr"]) == 0.2 and float(r["gamma"]) == 0.99
               and r["seed"] == "7")
    assert int(row["solved_episode"]) == int(alone.solved_episode[0])
    assert float(row["last100_mean_return"]) == pytest.approx(
        float(np.mean(alone.returns[0])), abs=0.006)
    # diagnostics.npz: agents in sweep.csv's order, the alone run's diagnostics for this one
    with np.load(tiny_out / "diagnostics.npz", allow_pickle=False) as f:
        d = {k: f[k] for k in f.files}
    assert d["grid_lr"].tolist() == [float(r["lr"]) for r in rows]
    assert d["grid_gamma"].tolist() == [float(r["gamma"]) for r in rows]
    assert d["seed"].tolist() == [int(r["seed"]) for r in rows]
    assert d["solved_episode"].tolist() == [int(r["solved_episode"]) for r in rows]
    a = rows.index(row)
    np.testing.assert_array_equal(d["returns"][a], alone.returns[0])
    for name in ("entropy", "max_abs_logit", "theta", "head_norm"):
        np.testing.assert_allclose(d[name][a], getattr(alone.diagnostics, name)[0],
                                   rtol=1e-5, atol=1e-6, err_msg=name)
    assert np.all((d["entropy"] >= 0) & (d["entropy"] <= np.log(2) + 1e-6))
    # the final head: the alone agent's actor at every z, and its live units in NumPy
    actor, _ = cfg.make_models()
    p0 = jax.tree.map(lambda x: x[0], alone.actor_params)
    logits = np.asarray(actor.apply(p0, np.asarray(d["head_z"], np.float32), method="head"))
    np.testing.assert_allclose(d["final_logit_gap"][a], logits[:, 1] - logits[:, 0],
                               rtol=1e-5, atol=1e-5)
    h = {k: np.asarray(v, np.float64) for k, v in
         actor.apply(p0, method="head_arrays").items()}
    pre = d["head_z"][:, None] * h["hidden_kernel"].sum(0) + h["hidden_bias"]  # (z, units)
    assert d["final_live_units"][a] == int((pre > 0).any(0).sum())
    rec = json.loads((tiny_out / "sweep.json").read_text())
    assert len(rec["points"]) == 4 and set(rec["best"]) == {"lr", "gamma"}
    assert rec["best_summary"]["mean_capped"] == min(p["mean_capped"] for p in rec["points"])
    assert (tiny_out / "sweep.png").stat().st_size > 0


def test_resume_and_refuse_other_run(tiny_out, capsys):
    before = (tiny_out / "sweep.csv").read_text()
    assert not json.loads((tiny_out / "sweep.json").read_text())["resumed"]
    assert sweep.main(TINY + ["--out", str(tiny_out), "--resume"]) == 0
    assert (tiny_out / "sweep.csv").read_text() == before
    assert json.loads((tiny_out / "sweep.json").read_text())["resumed"]  # (its wall time
    # is that invocation's only)
    other = [a if a != "lr=0.01,0.2" else "lr=0.01,0.3" for a in TINY]
    assert sweep.main(other + ["--out", str(tiny_out)]) == 2
    assert "error:" in capsys.readouterr().err


def test_bounds_so_far_decides_only_when_intervals_separate():
    points = [{"lr": 0.1}, {"lr": 0.2}]
    # after 50 of 100 episodes: point 0 all solved (mean 30), point 1 one unsolved
    rec = sweep.bounds_so_far(points, [0, 1], np.array([20, 40, 45, -1]), 50, 100)
    assert rec["points"][0]["lo"] == rec["points"][0]["hi"] == 30.0
    assert rec["points"][1]["lo"] == (45 + 51) / 2 and rec["points"][1]["hi"] == (45 + 100) / 2
    assert rec["leader"] == {"lr": 0.1} and rec["decided"]
    rec = sweep.bounds_so_far(points, [0, 1], np.array([20, 40, 5, -1]), 50, 100)
    assert not rec["decided"]  # point 1 may still end at (5 + 51) / 2 < 30
