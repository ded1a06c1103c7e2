"""The advantage page's PPO learning-rate choice and collapse statistics against direct
NumPy computations on synthetic run outputs, and the page rendered from a real sweep's
diagnostics."""

import json

import numpy as np
import pytest

from experiments import advantage, sweep
from qjax.agents.ppo_stats import bootstrap_ratio_ci, solve_summary


def _ppo_run(seeds, lr, nets, budget=512 * 10):
    """A PPO results.json payload: nets maps network -> (solved_env_steps, last100)."""
    out = {"seeds": seeds, "networks": {}}
    for n, (steps, last) in nets.items():
        steps = np.asarray(steps)
        eps = np.where(steps >= 0, steps // 50, -1)
        out["networks"][n] = {
            "config": {"lr": lr, "total_timesteps": budget, "num_envs": 4, "num_steps": 128},
            "summary": {"episodes": solve_summary(eps, int(eps.max()) + 1),
                        "env_steps": solve_summary(steps, budget)},
            "solved_episode": eps.tolist(), "solved_env_steps": steps.tolist(),
            "last100_mean_return": [last] * len(steps)}
    return out


def test_ppo_choice_lowest_capped_steps_and_edges():
    seeds = [1000, 1001]
    runs = [_ppo_run(seeds, 1e-3, {"classical": ([1000, -1], 300.0)}),
            _ppo_run(seeds, 1e-2, {"classical": ([2000, 2500], 500.0)}),
            _ppo_run(seeds, 1e-1, {"classical": ([-1, -1], 9.0)})]
    ch = advantage.ppo_choice([advantage.ppo_summaries(r) for r in runs])
    # capped means: (1000 + 5120) / 2 = 3060 > (2000 + 2500) / 2 = 2250 < 5120
    assert ch["classical"]["lr"] == 1e-2 and not ch["classical"]["on_edge"]
    ch = advantage.ppo_choice([advantage.ppo_summaries(r) for r in runs[:2]])
    assert ch["classical"]["lr"] == 1e-2 and ch["classical"]["on_edge"]


def test_ppo_final_takes_the_tuned_rate_and_ratios_in_env_steps():
    rng = np.random.default_rng(1)
    cl = rng.integers(100_000, 300_000, 30)
    hy = np.concatenate([rng.integers(50_000, 200_000, 25), [-1] * 5])
    study = [_ppo_run(list(range(30)), 1e-2, {"classical": (cl, 500.0)}),
             _ppo_run(list(range(30)), 1e-1, {"hybrid_exact": (hy, 400.0)}),
             _ppo_run(list(range(30)), 1e-2, {"hybrid_exact": (hy[::-1], 400.0)})]
    tune = [_ppo_run([1000], 1e-2, {"classical": ([100], 500.0)}),
            _ppo_run([1000], 1e-1, {"hybrid_exact": ([100], 500.0)})]
    choice = advantage.ppo_choice([advantage.ppo_summaries(r) for r in tune])
    final = advantage.ppo_final(advantage._group_by_lr(
        [advantage.ppo_summaries(r) for r in study]), choice)
    assert final["hybrid_exact"]["lr"] == 1e-1 and final["classical"]["lr"] == 1e-2
    r = advantage._ppo_ratios(final)["hybrid_exact"]
    assert r["steps"] == bootstrap_ratio_ci(hy[hy >= 0], cl, seed=0)
    budget = 512 * 10
    assert r["steps_capped"]["ratio"] == pytest.approx(
        np.where(hy >= 0, hy, budget).mean() / cl.mean())
    ref = _ppo_run([0, 1], 2.5e-4, {"purejaxrl": ([3000, 4000], 500.0)})
    text = advantage.render(None, {}, {}, study, ppo_tuning=tune, ppo_reference=ref)
    assert "`purejaxrl` at PureJaxRL's lr 0.00025, 5120 env-steps, seeds 2 (0–1): solved " \
        "2/2 in 3500 ± 500 (median 3500) env-steps" in text
    assert "--networks purejaxrl --lr 0.00025 --timesteps 5120 --out RUNS/ppo_reference" \
        in text
    assert f"{r['steps']['ratio']:.2f} [{r['steps']['lo']:.2f}, {r['steps']['hi']:.2f}]" \
        in text
    assert "| hybrid_exact | 0.1 | 5120 | 30 (0–29) | 25/30 |" in text


def test_parameter_steps_wrap_the_angle():
    theta = np.array([[3.1, -3.1, -3.0, np.nan]])
    head = np.array([[1.0, 1.5, 1.25, 2.0]])
    s = advantage.parameter_steps(theta, head)
    np.testing.assert_allclose(s["theta_step"][0, :2], [2 * np.pi - 6.2, 0.1], atol=1e-12)
    assert np.isnan(s["theta_step"][0, 2])
    np.testing.assert_allclose(s["head_step"][0], [0.5, 0.25, 0.75])


def test_collapse_stats_against_numpy():
    rng = np.random.default_rng(0)
    n, e = 6, 300
    se = np.array([150, 200, -1, 120, -1, -1])
    diag = {"grid_lr": np.full(n, 0.05), "seed": np.arange(n), "solved_episode": se,
            "returns": rng.uniform(0, 500, (n, e)), "entropy": rng.uniform(0, 0.7, (n, e)),
            "max_abs_logit": rng.uniform(0, 30, (n, e)),
            "theta": rng.uniform(-3, 3, (n, e)), "head_norm": rng.uniform(1, 20, (n, e))}
    diag["entropy"][se < 0, -100:] = 1e-4          # the collapsed: deterministic ...
    diag["theta"][2, -101:] = 0.5                  # ... one of them frozen
    diag["head_norm"][2, -101:] = 7.0
    (g,) = advantage.collapse_groups(diag, "hybrid_exact")
    s = advantage.collapse_stats(g)
    a, b = advantage.COLLAPSE_WINDOW
    ent = np.median(diag["entropy"][:, a - 1:b], axis=1)
    assert s["entropy"]["solved"] == pytest.approx(np.median(ent[se >= 0]))
    assert s["entropy"]["unsolved"] == pytest.approx(np.median(ent[se < 0]))
    step = np.abs(np.angle(np.exp(1j * np.diff(diag["theta"], axis=1))))
    per = np.median(step[:, a - 1:b], axis=1)
    assert s["theta_step"]["unsolved"] == pytest.approx(np.median(per[se < 0]))
    assert s["n_solved"] == 3 and s["n_unsolved"] == 3
    assert s["unsolved_deterministic"] == 1.0
    assert s["unsolved_stopped"] == pytest.approx(1 / 3)
    # a learning rate whose agents all solved (or all failed) gives no group
    diag["grid_lr"] = np.array([0.05, 0.05, 0.1, 0.05, 0.1, 0.1])
    assert advantage.collapse_groups(diag, "m") == []


def test_page_from_a_real_sweep(tmp_path):
    out = tmp_path / "faithful_diag_hybrid_exact"
    args = ["--model", "hybrid_exact", "--seeds", "3,7,11", "--episodes", "4",
            "--episode-seconds", "0.2", "--chunk", "2", "--no-progress", "--grid", "lr=0.2"]
    assert sweep.main(args + ["--out", str(out)]) == 0
    with np.load(out / "diagnostics.npz") as f:
        se = f["solved_episode"].copy()
    # 4 episodes cannot solve (window 100): mark one agent solved to give both groups
    rec = json.loads((out / "sweep.json").read_text())
    with np.load(out / "diagnostics.npz") as f:
        d = {k: f[k] for k in f.files}
    assert (se == -1).all()
    d["solved_episode"] = np.array([3, -1, -1])
    np.savez(out / "diagnostics.npz", **d)
    assert rec["model"] == "hybrid_exact"
    page = tmp_path / "docs" / "advantage.md"
    assert advantage.main(["--runs", str(tmp_path), "--out", str(page)]) == 0
    text = page.read_text()
    assert "## Why seeds collapse" in text and "| hybrid_exact | 0.2 | 1 / 2 |" in text
    assert (page.parent / "advantage_collapse.png").stat().st_size > 0
    assert "No tuning sweep was run." in text
    assert ("python -m experiments.sweep --model hybrid_exact --seeds 3,7,11 --episodes 4 "
            "--grid lr=0.2 --out RUNS/faithful_diag_hybrid_exact") in text
    assert "not the paper-faithful ensemble's run" in text  # no ensemble in tmp_path
