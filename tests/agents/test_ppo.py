"""PPO (qjax.agents.ppo) and the comparison statistics (qjax.agents.ppo_stats).

References: float64 NumPy recursions written out here (GAE, the solve criterion), SciPy's
percentile bootstrap, conservation of env-steps, and PureJaxRL's published CartPole-v1
result (return 500 within 5e5 steps; slow)."""

import math

import numpy as np
import pytest
import scipy.stats

from qjax.agents.ppo import PPOConfig, Rollout, gae, solve_record, train_seeds
from qjax.agents.ppo_stats import bootstrap_ratio_ci, first_solve_index, solve_summary


def _gae_numpy(reward, value, done, last_value, gamma, lam):
    t_len = reward.shape[0]
    adv = np.zeros_like(reward, dtype=np.float64)
    next_adv = np.zeros(reward.shape[1])
    next_v = np.asarray(last_value, np.float64)
    for t in reversed(range(t_len)):
        nd = 1.0 - done[t]
        delta = reward[t] + gamma * next_v * nd - value[t]
        next_adv = delta + gamma * lam * nd * next_adv
        adv[t] = next_adv
        next_v = value[t]
    return adv


def test_gae_matches_numpy_recursion():
    rng = np.random.default_rng(0)
    t_len, e = 37, 3
    reward = rng.uniform(0, 2, (t_len, e)).astype(np.float32)
    value = rng.normal(size=(t_len, e)).astype(np.float32)
    done = rng.uniform(size=(t_len, e)) < 0.15
    last = rng.normal(size=e).astype(np.float32)
    z = np.zeros((t_len, e), np.float32)
    traj = Rollout(obs=z, action=z, log_prob=z, value=value, reward=reward, done=done,
                   episode_return=z)
    adv, targets = gae(traj, last, 0.97, 0.9)
    ref = _gae_numpy(reward, value, done, last, 0.97, 0.9)
    np.testing.assert_allclose(np.asarray(adv), ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.asarray(targets), ref + value, rtol=1e-5, atol=1e-5)


def _first_solve_loop(r, max_return, window):
    streak = 0
    for i, x in enumerate(r):
        streak = streak + 1 if x >= max_return else 0
        if streak >= window:
            return i + 1
    return -1


def test_first_solve_index_matches_streak_loop():
    rng = np.random.default_rng(1)
    for _ in range(200):
        n = int(rng.integers(0, 40))
        r = np.where(rng.uniform(size=n) < 0.8, 500.0, rng.uniform(0, 499, n))
        w = int(rng.integers(1, 6))
        assert first_solve_index(r, 500.0, w) == _first_solve_loop(r, 500.0, w)
    with pytest.raises(ValueError, match="window"):
        first_solve_index(np.ones(3), 1.0, 0)


def test_solve_summary():
    s = solve_summary([100, -1, 300, 200], cap=1500)
    assert s["n_solved"] == 3 and s["solved_fraction"] == 0.75
    assert s["mean"] == 200.0 and s["median"] == 200.0
    assert s["std"] == pytest.approx(np.std([100, 300, 200]))
    assert s["mean_capped"] == (100 + 1500 + 300 + 200) / 4
    assert np.isnan(solve_summary([-1, -1], cap=10)["mean"])


def test_bootstrap_ratio_ci_matches_scipy():
    rng = np.random.default_rng(2)
    a = rng.gamma(4.0, 40.0, 40)
    b = rng.gamma(9.0, 45.0, 50)
    ours = bootstrap_ratio_ci(a, b, seed=3, n_boot=20_000)
    ref = scipy.stats.bootstrap((a, b), lambda x, y, axis=-1: x.mean(axis) / y.mean(axis),
                                method="percentile", n_resamples=20_000, random_state=4,
                                vectorized=True)
    assert ours["ratio"] == pytest.approx(a.mean() / b.mean())
    assert ours["lo"] < ours["ratio"] < ours["hi"]
    # two independent Monte Carlo estimates of the same quantiles: agree to a few percent
    # of the interval width (the 2.5 % quantile of 2e4 replicates has sd ~ 1 % of it)
    width = ours["hi"] - ours["lo"]
    assert abs(ours["lo"] - ref.confidence_interval.low) < 0.05 * width
    assert abs(ours["hi"] - ref.confidence_interval.high) < 0.05 * width
    with pytest.raises(ValueError, match="non-empty"):
        bootstrap_ratio_ci([], b)


def test_config_refuses_bad_input():
    with pytest.raises(ValueError, match="network must be one of classical, .*purejaxrl"):
        PPOConfig(network="transformer")
    for kw, says in (({"shots": True}, "shots"), ({"num_envs": 0}, r"num_envs .*\[1, inf\)"),
                     ({"lr": 0.0}, r"lr .*\(0, inf\)"), ({"clip_eps": math.inf}, "clip_eps"),
                     ({"gae_lambda": -0.1}, r"gae_lambda .*\[0, 1\]"),
                     ({"ent_coef": -1e-3}, r"ent_coef .*\[0, inf\)"),
                     ({"anneal_lr": 1}, "anneal_lr must be true or false")):
        with pytest.raises(ValueError, match=says):
            PPOConfig(**kw)
    with pytest.raises(ValueError, match="divisible"):
        PPOConfig(num_envs=3, num_steps=5, num_minibatches=4)
    with pytest.raises(ValueError, match="less than one rollout"):
        PPOConfig(total_timesteps=100)
    with pytest.raises(ValueError, match="gamma"):
        PPOConfig(gamma=1.5)
    with pytest.raises(ValueError, match="seeds"):
        train_seeds(PPOConfig(total_timesteps=512), [1, 1])


SMALL = {"total_timesteps": 2 * 4 * 32, "num_steps": 32, "episode_seconds": 0.4, "shots": 64}


@pytest.mark.parametrize("network", [pytest.param("classical", marks=pytest.mark.slow),
                                     "hybrid_ps"])
def test_every_env_step_belongs_to_one_episode(network):
    """Rewards are 1 per step: finished-episode returns plus the running returns of the
    unfinished ones add up to all env-steps taken; episodes end no later than 10 f steps."""
    c = PPOConfig(network=network, **SMALL)
    state, m = train_seeds(c, [3, 4])
    rec = solve_record(m, c)
    for i in range(2):
        total = rec.returns[i].sum() + float(np.asarray(state.running_return)[i].sum())
        assert total == c.num_updates * c.batch_size
        assert rec.returns[i].max() <= c.env_params.max_steps
        assert np.all(np.diff(rec.env_steps[i]) >= 0)
    assert np.all(np.isfinite(np.asarray(m.actor_loss)))
    # two actions: entropy <= log 2
    assert np.all(np.asarray(m.entropy) <= np.log(2) + 1e-6)


def test_seeds_reproducible_and_distinct():
    """An agent's run depends on its seed only (not on its place in the batch), with
    shots; different seeds differ."""
    c = PPOConfig(network="hybrid_ps", **SMALL)
    _, m1 = train_seeds(c, [3, 4])
    _, m2 = train_seeds(c, [4, 3])  # same batch shape: the compiled function is reused
    r1, r2 = np.asarray(m1.episode_return), np.asarray(m2.episode_return)
    np.testing.assert_array_equal(r1[0], r2[1])
    np.testing.assert_array_equal(r1[1], r2[0])
    assert not np.array_equal(r1[0], r1[1])


@pytest.mark.slow
def test_purejaxrl_reference_reaches_500():
    """PureJaxRL's CartPole-v1 PPO reaches return 500 within its default 5e5 steps."""
    c = PPOConfig(network="purejaxrl")
    _, m = train_seeds(c, [0, 1, 2, 3])
    rec = solve_record(m, c)
    for r in rec.returns:
        assert r.max() == 500.0
        assert r[-20:].mean() > 450.0
