"""qjax.transfer: the batch is the one inference rollout (:func:`qjax.agents.evaluate`) with
the documented keys (also run in refilled lanes), traced mitigation equals the static flag and a step-by-step reference
built on the trainer's PQC estimator, cells are the pooled statistics, bad input is refused.

The noise model's reference (qiskit-aer with IQMFakeAdonis) is in
tests/quantum/test_noise.py. Short episodes (1-2 s) keep the compilations small.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qjax.agents import TrainConfig, evaluate
from qjax.env import CartPoleParams, encode_beta, reset, step
from qjax.quantum import pqc_expval
from qjax.quantum.noise import NoiseProfile
from qjax.transfer import (
    MAX_SHOTS,
    AgentBatch,
    TransferResult,
    check_frequencies,
    check_shot_counts,
    full_episode_seconds,
    make_batch_fn,
    recipe_config,
    run_transfer,
)

EPISODE_S = 2.0


@pytest.fixture(scope="module")
def agents():
    """Four untrained-but-fixed hybrid actors (two per 'training frequency'), with the
    head scaled so that the PQC output really steers (episodes of varied length)."""
    cfg = TrainConfig(model="hybrid_ps", frequency_hz=50.0, episodes=10, shots=64,
                      solve_window=10)
    actor, _ = cfg.make_models()
    params = [actor.init(jax.random.key(s), jnp.zeros(4), jax.random.key(0))
              for s in range(4)]
    stacked = jax.tree.map(lambda *x: jnp.stack(x), *params)
    return AgentBatch(actor=actor, actor_params=stacked,
                      train_frequency_hz=np.array([25.0, 25.0, 50.0, 50.0]),
                      seeds=np.array([0, 1, 0, 1]), solved_episode=np.full(4, -1))


def _agent(agents, a):
    return jax.tree.map(lambda x: x[a], agents.actor_params)


NOISE = NoiseProfile.fake_adonis("QB3")


@pytest.fixture(scope="module")
def steps_fn(agents):
    """``evaluate`` with a traced ``mitigate``, jitted and vmapped over keys (one compilation
    for every test)."""
    env = CartPoleParams(frequency_hz=50.0, episode_seconds=EPISODE_S)

    def f(keys, params, mitigate, shots):
        return jax.vmap(lambda k: evaluate(k, params, env, actor=agents.actor, shots=shots,
                                           noise=NOISE, mitigate=mitigate))(keys)

    return env, jax.jit(f)


def _reference_decide(actor, env, mitigate, shots):
    """One decision and env step with the trainer's PQC estimator (``pqc_expval``: N-shot
    estimate with its parameter-shift gradient), jitted once."""
    @jax.jit
    def decide(k_t, params, obs, state):
        k_pqc, k_act = jax.random.split(k_t)
        z = pqc_expval(k_pqc, encode_beta(obs), params["params"]["theta"], shots=shots,
                       noise=NOISE, mitigate=mitigate)
        logits = actor.apply(params, z, method="head")
        action = jax.random.categorical(k_act, logits).astype(jnp.int32)
        obs, state, _, term, trunc, _ = step(k_act, state, action, env)
        return obs, state, term | trunc

    return decide


def _reference_steps(decide, key, params, env):
    """Steps survived, one decision at a time on the host, with the documented key use
    (reset/run split; step t folds t into the run key, then splits PQC/action)."""
    k_reset, k_run = jax.random.split(key)
    obs, state = reset(k_reset, env)
    for t in range(env.max_steps):
        obs, state, done = decide(jax.random.fold_in(k_run, t), params, obs, state)
        if bool(done):
            return t + 1
    return env.max_steps


@pytest.mark.parametrize("mitigate", [False, True])
def test_traced_mitigation_equals_static_flag_and_reference(agents, steps_fn, mitigate):
    env, fn = steps_fn
    keys = jax.random.split(jax.random.key(3), 16)
    static_fn = jax.jit(jax.vmap(lambda k, p: evaluate(k, p, env, actor=agents.actor,
                                                       shots=128, noise=NOISE,
                                                       mitigate=mitigate),
                                 in_axes=(0, None)))
    for a in (0, 3):
        p = _agent(agents, a)
        static = np.asarray(static_fn(keys, p))
        got = np.asarray(fn(keys, p, jnp.asarray(mitigate), jnp.asarray(128, jnp.uint32)))
        np.testing.assert_array_equal(got, static)
        assert len(set(static.tolist())) > 1  # the episodes do differ
    decide = _reference_decide(agents.actor, env, mitigate, 128)
    ref = [_reference_steps(decide, k, _agent(agents, 3), env) for k in keys[:4]]
    np.testing.assert_array_equal(got[:4], ref)


def test_batch_uses_documented_keys_and_shares_them_across_modes(agents, steps_fn):
    env, fn_one = steps_fn
    shots = (64, 512)
    fn = make_batch_fn(agents.actor, env, NOISE, episodes=3)
    key = jax.random.key(11)
    steps = np.asarray(fn(key, agents.actor_params,
                          jnp.asarray([25_000, 25_000, 50_000, 50_000], jnp.uint32),
                          jnp.asarray(agents.seeds, jnp.uint32), jnp.asarray([False, True]),
                          jnp.asarray(shots, jnp.uint32)))
    assert steps.shape == (4, 2, 2, 3)
    for a in range(4):
        f_train_mhz = round(1000 * float(agents.train_frequency_hz[a]))
        k_a = jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(key, 50_000),
                                                    f_train_mhz), int(agents.seeds[a]))
        for s, n in enumerate(shots):
            keys = jax.random.split(jax.random.fold_in(k_a, n), 3)
            for m, mit in enumerate((False, True)):
                want = fn_one(keys, _agent(agents, a), jnp.asarray(mit),
                              jnp.asarray(n, jnp.uint32))
                np.testing.assert_array_equal(steps[a, m, s], np.asarray(want))
    # the same batch run 5 episodes at a time, 7 steps per dispatch, lanes refilled
    lanes = make_batch_fn(agents.actor, env, NOISE, episodes=3, lanes=5, chunk_steps=7)
    got = lanes(key, agents.actor_params,
                jnp.asarray([25_000, 25_000, 50_000, 50_000], jnp.uint32),
                jnp.asarray(agents.seeds, jnp.uint32), jnp.asarray([False, True]),
                jnp.asarray(shots, jnp.uint32))
    np.testing.assert_array_equal(got, steps)
    # episodes of many lengths, several longer than a chunk
    assert len(set(steps.ravel().tolist())) > 5 and (steps > 7).sum() > 5
    # in the program of 4x longer episodes (tau, step limit and key as arguments), whole
    # and in lanes: the same steps, episodes truncated at the (short) cap included
    short = env.replace(episode_seconds=0.4)
    batch = (key, agents.actor_params,
             jnp.asarray([25_000, 25_000, 50_000, 50_000], jnp.uint32),
             jnp.asarray(agents.seeds, jnp.uint32), jnp.asarray([False, True]),
             jnp.asarray(shots, jnp.uint32))
    own = np.asarray(make_batch_fn(agents.actor, short, NOISE, episodes=3)(*batch))
    assert (own == short.max_steps).sum() > 5 and (own < short.max_steps).sum() > 5
    for kw in ({}, {"lanes": 5, "chunk_steps": 7}):
        wide = make_batch_fn(agents.actor, short, NOISE, episodes=3,
                             horizon=4 * short.max_steps, **kw)
        np.testing.assert_array_equal(wide(*batch), own)
    with pytest.raises(ValueError, match="shorter than the episode"):
        make_batch_fn(agents.actor, env, NOISE, episodes=3, horizon=env.max_steps - 1)


@pytest.fixture(scope="module")
def result(agents):
    return run_transfer(jax.random.key(0), agents, inference_frequencies_hz=[25, 50],
                        shots=[128, 1024], episodes=4, noise=NOISE, mitigate=True,
                        episode_seconds=EPISODE_S,
                        noise_info={"preset": "fake_adonis", "qubit": "QB3"}, progress=False)


def test_run_transfer_durations_cells_and_subset_invariance(agents, result):
    res = result
    d = res.durations_s
    assert d.shape == (4, 2, 2, 2, 4)
    for i, f in enumerate((25.0, 50.0)):
        steps = d[:, i] * f
        np.testing.assert_allclose(steps, np.round(steps), atol=1e-9)  # whole steps x tau
        assert steps.min() >= 1 and steps.max() <= EPISODE_S * f
    assert res.train_frequencies_hz == (25.0, 50.0)
    c = res.cells(False)
    assert c["mean"].shape == (2, 2, 2)
    # cell (shots 1024, f_train 50, f_inf 25): pooled over the two 50 Hz agents x 4 episodes
    pooled = d[2:4, 0, 0, 1].reshape(-1)
    assert c["mean"][1, 1, 0] == pytest.approx(pooled.mean())
    assert c["std"][1, 1, 0] == pytest.approx(pooled.std())
    assert c["n"][1, 1, 0] == 8
    assert c["full_fraction"][1, 1, 0] == pytest.approx(np.mean(pooled >= EPISODE_S - 1e-9))
    # the same cell from a run with other frequencies / shot counts / one mode: same numbers
    sub = run_transfer(jax.random.key(0), agents, inference_frequencies_hz=[25], shots=[1024],
                       episodes=4, noise=NOISE, mitigate=False, episode_seconds=EPISODE_S,
                       progress=False)
    np.testing.assert_array_equal(sub.durations_s[:, 0, 0, 0], d[:, 0, 0, 1])
    js = res.to_json()
    assert js["matrices"]["mitigated"]["1024"]["mean"] == np.round(
        res.cells(True)["mean"][1], 4).tolist()


def test_mitigation_is_identity_without_readout_error(agents):
    res = run_transfer(jax.random.key(1), agents, inference_frequencies_hz=[50], shots=[256],
                       episodes=3, noise=NoiseProfile.noiseless(), mitigate=True,
                       episode_seconds=EPISODE_S, progress=False)
    np.testing.assert_array_equal(res.durations_s[:, :, 0], res.durations_s[:, :, 1])


def test_recipes():
    paper = recipe_config("paper", 100.0 / 3.0)
    assert (paper.model, paper.episodes, paper.shots) == ("hybrid_ps", 500, 4096)
    assert (paper.actor_lr, paper.critic_lr, paper.adam_b1, paper.adam_b2) == (
        0.05, 0.05, 0.9, 0.999)
    assert paper.max_steps == 333 and paper.episode_seconds == 10.0
    assert paper.noise is None  # trained on the noiseless shot simulator
    tuned = recipe_config("tuned", 20.0)
    assert (tuned.actor_lr, tuned.episodes) == (0.01, 1000)
    assert recipe_config("paper", 50.0, episodes=20).solve_window == 20
    with pytest.raises(ValueError, match="paper, tuned"):
        recipe_config("fast", 50.0)


# ---------------------------------------------------------------- bad input

@pytest.mark.parametrize("bad", [[0], [-20], ["abc"], [math.inf], [0.01], []])
def test_bad_frequencies_list_valid_values(bad):
    with pytest.raises(ValueError, match="20, 25, 33, 50, 100"):
        check_frequencies(bad)


def test_frequency_parsing():
    assert check_frequencies(["33", 50]) == (100.0 / 3.0, 50.0)
    with pytest.raises(ValueError, match="duplicated"):
        check_frequencies([50, "50"])


@pytest.mark.parametrize("bad", [[0], [-128], [1.5], ["x"], [True], []])
def test_bad_shots_list_valid_values(bad):
    with pytest.raises(ValueError, match="128, 256, 512, 1024"):
        check_shot_counts(bad)


def test_shots_bounded_by_the_samplers_integer_type():
    assert check_shot_counts([MAX_SHOTS]) == (2**24,)
    for bad in ([2**24 + 1], ["1e12"], [1e12], [float("inf")]):
        with pytest.raises(ValueError, match="2\\^24|positive integers"):
            check_shot_counts(bad)


def test_a_full_episode_is_the_step_cap_also_at_33_hz():
    # 333 steps of 0.03 s fit in 10 s: a capped 33 Hz episode lasts 9.99 s
    np.testing.assert_allclose(full_episode_seconds([20, 100 / 3, 100]), [10.0, 9.99, 10.0])
    d = np.array([333, 332]) * 0.03
    res = TransferResult(durations_s=d.reshape(1, 1, 1, 1, 2),
                         train_frequency_hz=np.array([50.0]),
                         inference_frequencies_hz=(100 / 3,), shots=(128,),
                         mitigate_modes=(False,), seeds=np.array([0]), episode_seconds=10.0,
                         noise={}, wall_time_s={})
    assert res.cells(False)["full_fraction"][0, 0, 0] == 0.5


def test_difference_cells_pair_episodes(result):
    d = result.difference_cells()
    paired = (result.durations_s[2:4, 0, 1, 1] - result.durations_s[2:4, 0, 0, 1]).reshape(-1)
    assert d["mean"][1, 1, 0] == pytest.approx(paired.mean())
    assert d["std"][1, 1, 0] == pytest.approx(paired.std())


def test_run_transfer_refuses_bad_input(agents):
    kw = {"noise": NoiseProfile.fake_adonis(), "progress": False}
    with pytest.raises(ValueError, match="20, 25, 33, 50, 100"):
        run_transfer(jax.random.key(0), agents, inference_frequencies_hz=[0], **kw)
    with pytest.raises(ValueError, match="positive integers"):
        run_transfer(jax.random.key(0), agents, shots=[0], **kw)
    with pytest.raises(ValueError, match="episodes"):
        run_transfer(jax.random.key(0), agents, episodes=0, **kw)
    with pytest.raises(ValueError, match="noise profile"):
        run_transfer(jax.random.key(0), agents, noise=None, mitigate=True, progress=False)
    with pytest.raises(ValueError, match="lanes"):
        run_transfer(jax.random.key(0), agents, lanes=0, **kw)
