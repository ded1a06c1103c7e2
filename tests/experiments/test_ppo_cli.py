"""The PPO CLI on a tiny config (outputs match the library's record; bad input refused) and
the advantage page rendered from run outputs (every number traced to its inputs)."""

import csv
import json

import numpy as np
import pytest

from experiments import advantage, ppo
from qjax.agents.ppo import PPOConfig, solve_record, train_seeds
from qjax.agents.ppo_stats import bootstrap_ratio_ci

# the same PPOConfig as tests/agents/test_ppo.py's SMALL (its compiled function is reused)
TINY = ["--seeds", "3,4", "--networks", "hybrid_ps", "--timesteps", "256", "--num-steps", "32",
        "--episode-seconds", "0.4", "--shots", "64"]


def test_cli_outputs_match_library(tmp_path):
    out = tmp_path / "ppo"
    assert ppo.main(TINY + ["--out", str(out)]) == 0
    for name in ("results.json", "solve.csv", "summary.md", "summary.csv",
                 "learning_curves.png", "episodes_to_solve.png"):
        assert (out / name).stat().st_size > 0, name
    c = PPOConfig(network="hybrid_ps", total_timesteps=256, num_steps=32, episode_seconds=0.4,
                  shots=64)
    _, m = train_seeds(c, [3, 4])
    rec = solve_record(m, c)
    res = json.loads((out / "results.json").read_text())["networks"]["hybrid_ps"]
    assert res["config"] == c.to_dict()
    assert res["episodes"] == rec.episodes.tolist()
    assert res["max_return"] == [float(r.max()) for r in rec.returns]
    with open(out / "solve.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["seed"]) for r in rows] == [3, 4]
    assert [int(r["episodes"]) for r in rows] == rec.episodes.tolist()


def test_cli_refuses_bad_input(tmp_path, capsys):
    with pytest.raises(SystemExit):
        ppo.main(["--networks", "lstm", "--out", str(tmp_path / "x")])
    assert "valid: classical" in capsys.readouterr().err
    assert ppo.main(["--timesteps", "100", "--out", str(tmp_path / "y")]) == 2
    assert "less than one rollout" in capsys.readouterr().err
    assert not (tmp_path / "y").exists()


def _ensemble(model, solved, lr, cap=1500):
    return {"models": {model: {"config": {"episodes": cap, "actor_lr": lr, "critic_lr": lr},
                               "solved_episode": solved}}}


def test_render_numbers_come_from_inputs():
    rng = np.random.default_rng(0)
    cl = rng.integers(200, 600, 20).tolist() + [-1]
    hy = rng.integers(100, 300, 18).tolist() + [-1, -1, -1]
    default = {"models": {**_ensemble("classical", cl, 0.002)["models"],
                          **_ensemble("hybrid_exact", hy, 0.05)["models"]}}
    text = advantage.render(default, {}, {}, [])
    solved_c = np.array([x for x in cl if x >= 0])
    assert f"20/21: {solved_c.mean():.1f} ± {solved_c.std():.1f}" in text
    ci = bootstrap_ratio_ci([x for x in hy if x >= 0], solved_c, seed=0)
    assert f"{ci['ratio']:.2f} [{ci['lo']:.2f}, {ci['hi']:.2f}]" in text
    assert "161.6 ± 56.3" in text  # the paper's number, from experiments.ensemble.PAPER
    assert "Fairly tuned: not run" in text


def test_readme_block_replaced_and_markers_required():
    block = advantage.readme_section(None, {}, {}, [])
    text = f"intro\n{advantage.README_BEGIN}\nold\n{advantage.README_END}\nrest\n"
    new = advantage.replace_block(text, block)
    assert new.startswith("intro\n") and new.endswith("\nrest\n") and "old" not in new
    assert advantage.replace_block(new, block) == new
    with pytest.raises(ValueError, match="markers"):
        advantage.replace_block("no markers", block)


def test_tuned_column_reuses_faithful_run_only_for_the_same_lr():
    faithful = advantage.ensemble_summaries(_ensemble("classical", [300, -1], 0.002))
    tuning = {"classical": {"best": {"lr": 0.002}}}
    out, same = advantage.tuned_summaries(faithful, tuning, {})
    assert same == ["classical"] and out["classical"] is faithful["classical"]
    out, same = advantage.tuned_summaries(faithful, {"classical": {"best": {"lr": 0.001}}}, {})
    assert same == [] and out == {}
