"""Checkpoint save -> restore -> identical actions; inference rollouts (evaluate)."""

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qjax.agents import (
    CheckpointError,
    TrainConfig,
    evaluate,
    load_agent,
    make_policy,
    save_checkpoint,
    train,
)
from qjax.env import CartPoleParams

# the same static config as the CLI test's hybrid_ps run (shares its compilation)
CFG = TrainConfig(model="hybrid_ps", shots=64, episode_seconds=0.1, episodes=4,
                  solve_window=100)


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ckpt") / "run"
    result = train(CFG, [4, 9], out_dir=out, progress=False, chunk_episodes=2)
    return out, result


def test_restore_gives_identical_actions(run):
    out, result = run
    actor, _ = CFG.make_models()
    obs = jax.random.uniform(jax.random.key(0), (64, 4), minval=-0.2, maxval=0.2)
    for i, seed in enumerate([4, 9]):
        ck = load_agent(out, seed)
        assert ck.seed == seed and ck.config == CFG and ck.solved_episode == -1
        live = jax.tree.map(lambda x, i=i: x[i], result.actor_params)
        # same PQC mode (training's shots) and the same key: bitwise the same logits
        policy = make_policy(ck, use_training_pqc=True)
        key = jax.random.key(7)
        action, logits = policy(key, obs)
        k_pqc, k_act = jax.random.split(key)
        want = jax.jit(actor.apply)(live, obs, k_pqc)  # jit vs jit: same XLA program
        np.testing.assert_array_equal(np.asarray(logits), np.asarray(want))
        np.testing.assert_array_equal(action, jax.random.categorical(k_act, want))
        # and exact-PQC greedy policies agree too
        a1, _ = make_policy(ck, greedy=True)(key, obs)
        a2 = jnp.argmax(_exact_logits(actor, live, obs), -1)
        np.testing.assert_array_equal(a1, a2)


def _exact_logits(actor, params, obs):
    from qjax.env import encode_beta
    from qjax.quantum import expval

    z = expval(encode_beta(obs), params["params"]["theta"])
    return actor.apply(params, z, method="head")


def test_corrupted_or_missing_agent_checkpoint(run, tmp_path):
    out, _ = run
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_agent(out, 123)
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    for f in (copy / "agents" / "seed_4" / "params").rglob("*"):
        if f.is_file():
            f.write_bytes(b"\x00garbage")
    with pytest.raises(CheckpointError, match="corrupted"):
        load_agent(copy, 4)
    (copy / "agents" / "seed_9" / "config.json").write_text("{")
    with pytest.raises(CheckpointError, match="corrupted"):
        load_agent(copy, 9)


def test_checkpoint_of_wrong_shapes_is_refused(tmp_path):
    actor, critic = TrainConfig(model="classical").make_models()
    a = actor.init(jax.random.key(0), jnp.zeros(4))
    c = critic.init(jax.random.key(0), jnp.zeros(4))
    # a classical agent's parameters stored under a hybrid config
    save_checkpoint(tmp_path, seed=0, config=TrainConfig(model="hybrid_exact"),
                    actor_params=a, critic_params=c, solved_episode=-1)
    with pytest.raises(CheckpointError):
        load_agent(tmp_path, 0)


def test_evaluate_vmaps_over_agents_episodes_and_shots(run):
    _, result = run
    actor, _ = CFG.make_models()
    env = CartPoleParams(episode_seconds=0.5)  # 25 steps
    shots = jnp.array([16, 128, 1024])
    keys = jax.random.split(jax.random.key(3), 5)

    def one(params, key, n_shots):
        return evaluate(key, params, env, actor=actor, shots=n_shots)

    f = jax.jit(jax.vmap(jax.vmap(jax.vmap(one, (None, None, 0)), (None, 0, None)),
                         (0, None, None)))
    steps = np.asarray(f(result.actor_params, keys, shots))
    assert steps.shape == (2, 5, 3)
    assert steps.dtype == np.int32
    assert np.all((steps >= 1) & (steps <= env.max_steps))
    # a pure function: same inputs, same result
    np.testing.assert_array_equal(steps, np.asarray(f(result.actor_params, keys, shots)))


def test_evaluate_greedy_exact_matches_manual_rollout():
    from qjax.env import reset, step

    cfg = TrainConfig(model="hybrid_exact")
    actor, _ = cfg.make_models()
    params = actor.init(jax.random.key(0), jnp.zeros(4))
    env = CartPoleParams(episode_seconds=2.0)
    key = jax.random.key(42)
    got = int(jax.jit(lambda k: evaluate(k, params, env, actor=actor, greedy=True))(key))
    k_reset, _ = jax.random.split(key)
    obs, state = reset(k_reset, env)
    n = 0
    for _ in range(env.max_steps):
        a = int(jnp.argmax(actor.apply(params, obs)))
        obs, state, _, term, trunc, _ = step(key, state, jnp.asarray(a), env)
        n += 1
        if bool(term) or bool(trunc):
            break
    assert got == n


def test_run_record_without_newer_config_fields_still_matches(tmp_path):
    """A run.json written before a config field existed matches the same run today: the
    missing field takes its default (which reproduces the earlier behaviour); a stored
    value that differs from the default is still a different run."""
    import json

    from qjax.agents import check_run_dir
    from qjax.agents.checkpoint import start_run_dir

    cfg = TrainConfig(model="hybrid_exact", episodes=3)
    start_run_dir(tmp_path, [cfg, cfg], [0, 1])
    path = tmp_path / "run.json"
    record = json.loads(path.read_text())
    for name in ("block_steps", "entropy_coef", "max_grad_norm", "ansatz"):
        record["configs"][0].pop(name)
    path.write_text(json.dumps(record))
    check_run_dir(tmp_path, cfg, [0, 1])
    record["configs"][0]["block_steps"] = 25
    path.write_text(json.dumps(record))
    with pytest.raises(CheckpointError, match="block_steps"):
        check_run_dir(tmp_path, cfg, [0, 1])
