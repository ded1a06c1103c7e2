"""qjax's CartPole through gymnax's own ``Environment.step`` and wrappers, against
gymnax's CartPole-v1 (teacher forcing: both step from the same state with the same key)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gymnax = pytest.importorskip("gymnax", reason="pip install 'gymnax>=1.0,<2' (qjax's dev extra)")
from gymnax.environments.classic_control.cartpole import EnvState as GxState
from gymnax.wrappers import (
    FlattenObservationWrapper,
    GymnaxToGymWrapper,
    GymnaxToVectorGymWrapper,
    LegacyStepAPIWrapper,
    LogWrapper,
)

from qjax import env as qenv
from qjax.env.gymnax import CartPoleEnv


def random_states(rng, n):
    return np.stack([rng.uniform(-2.6, 2.6, n), rng.uniform(-3, 3, n),
                     rng.uniform(-0.25, 0.25, n), rng.uniform(-3.5, 3.5, n)], -1).astype(np.float32)


def test_interface():
    env = CartPoleEnv(frequency_hz=100.0 / 3)
    p = env.default_params
    assert isinstance(env, gymnax.environments.environment.Environment)
    assert env.name == "qjax/CartPole-v1" and env.num_actions == 2
    assert p.max_steps == 333 and p.tau == pytest.approx(0.03)
    assert env.action_space(p).n == 2
    box = env.observation_space(p)
    assert box.shape == (4,) and box.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(box.high)[[0, 2]], [4.8, 2 * p.theta_threshold_radians], rtol=1e-6)
    obs, _state = env.reset(jax.random.key(0), p)
    assert bool(box.contains(obs)) and env.state_space(p).spaces["time"].n == 333
    assert env.action_space(p).contains(jnp.int32(1))
    # the same reset draw as qjax's pure reset
    np.testing.assert_array_equal(obs, qenv.reset(jax.random.key(0), p)[0])


def test_teacher_forced_equals_gymnax_cartpole_at_50hz():
    """gymnax's step (auto-reset included) on both envs, from 2000 shared states, keys and
    actions: observations, rewards, termination, truncation, discount and reset states agree."""
    rng = np.random.default_rng(0)
    n = 2000
    s = random_states(rng, n)
    time = rng.integers(0, 500, n).astype(np.int32)  # some states on their last step
    actions = jnp.asarray(rng.integers(0, 2, n), jnp.int32)
    keys = jax.random.split(jax.random.key(1), n)
    ours, gx = CartPoleEnv(), gymnax.make("CartPole-v1")[0]
    qs = qenv.CartPoleState(*(jnp.asarray(s[:, i]) for i in range(4)), time=jnp.asarray(time))
    gs = GxState(**{k: jnp.asarray(s[:, i]) for i, k in enumerate(("x", "x_dot", "theta", "theta_dot"))},
                 time=jnp.asarray(time))
    step_q = jax.vmap(ours.step, in_axes=(0, 0, 0, None))(keys, qs, actions, ours.default_params)
    step_g = jax.vmap(gx.step, in_axes=(0, 0, 0, None))(keys, gs, actions, gx.default_params)
    (oq, sq, rq, tq, trq, iq), (og, sg, rg, tg, trg, ig) = step_q, step_g
    np.testing.assert_allclose(iq["final_observation"], ig["final_observation"], rtol=2e-6,
                               atol=1e-6)
    final = np.asarray(iq["final_observation"])
    near = (np.abs(np.abs(final[:, 0]) - 2.4) < 1e-5) | (np.abs(np.abs(final[:, 2]) - 0.2094) < 1e-4)
    for a, b in [(tq, tg), (trq, trg), (iq["discount"], ig["discount"])]:
        np.testing.assert_array_equal(np.asarray(a)[~near], np.asarray(b)[~near])
    # gymnax pays 0 for a step *from* a terminal state (never reached under auto-reset)
    live = (np.abs(s[:, 0]) <= 2.4) & (np.abs(s[:, 2]) <= 12 * 2 * np.pi / 360)
    np.testing.assert_array_equal(np.asarray(rq)[live], np.asarray(rg)[live])
    assert (np.asarray(rq) == 1).all()
    done = np.asarray(tq | trq)
    assert 0.05 < done.mean() < 0.95 and np.asarray(trq).sum() > 0
    # after a done both environments return the same fresh reset (same reset key)
    keep = ~near
    np.testing.assert_allclose(np.asarray(oq)[keep], np.asarray(og)[keep], rtol=2e-6, atol=1e-6)
    np.testing.assert_array_equal(np.asarray(sq.time)[keep], np.asarray(sg.time)[keep])
    assert (np.asarray(sq.time)[done] == 0).all()


def test_auto_reset_truncation_and_discount():
    """A 0.2 s episode at 50 Hz truncates after 10 steps: discount stays 1, the state
    restarts at time 0 and info["final_observation"] keeps the last observation."""
    env = CartPoleEnv(episode_seconds=0.2, x_threshold=1e9, theta_threshold_radians=1e9)
    p = env.default_params
    _, state = env.reset(jax.random.key(0), p)

    def body(s, k):
        obs, s, _r, term, trunc, info = env.step(k, s, 1, p)
        return s, (obs, s.time, term, trunc, info["discount"], info["final_observation"])

    _, (obs, time, term, trunc, disc, final) = jax.lax.scan(
        body, state, jax.random.split(jax.random.key(1), 25))
    assert np.asarray(trunc).nonzero()[0].tolist() == [9, 19] and not np.asarray(term).any()
    assert np.asarray(time).tolist()[8:11] == [9, 0, 1]
    assert (np.asarray(disc) == 1).all()
    assert not np.allclose(obs[9], final[9]) and np.array_equal(obs[8], final[8])
    # a termination: discount 0 and a reset
    st = qenv.CartPoleState(*(jnp.float32(v) for v in (0.0, 0.0, 0.2, 2.0)), time=jnp.int32(3))
    _, st2, r, term, trunc, info = CartPoleEnv().step(jax.random.key(2), st, 1)
    assert bool(term) and not bool(trunc) and float(info["discount"]) == 0.0 and float(r) == 1.0
    assert int(st2.time) == 0 and abs(float(st2.theta)) <= 0.05


def test_gymnax_wrappers_run_on_it():
    env = LogWrapper(FlattenObservationWrapper(CartPoleEnv(episode_seconds=0.5)))
    p = env.default_params
    _obs, state = env.reset(jax.random.key(0), p)

    def body(s, k):
        _obs, s, _r, _term, _trunc, info = env.step(k, s, jnp.int32(0), p)
        return s, (info["returned_episode"], info["returned_episode_lengths"])

    _, (ended, lengths) = jax.lax.scan(body, state, jax.random.split(jax.random.key(1), 60))
    ended, lengths = np.asarray(ended), np.asarray(lengths)
    assert ended.sum() >= 2 and (lengths[ended] <= 25).all() and (lengths[ended] >= 5).all()
    legacy = LegacyStepAPIWrapper(CartPoleEnv())
    assert len(legacy.step(jax.random.key(0), legacy.reset(jax.random.key(0))[1], 1)) == 5
    # gymnax's Gymnasium adapters (its single-env one does not seed Gymnasium's np_random,
    # so Gymnasium's env_checker refuses it whatever the env: qjax.env.gymnasium passes it)
    genv = GymnaxToGymWrapper(CartPoleEnv())
    o, _ = genv.reset(seed=0)
    o2, r, *_ = genv.step(1)
    assert genv.observation_space.contains(np.asarray(o2)) and float(r) == 1.0
    venv = GymnaxToVectorGymWrapper(CartPoleEnv(), num_envs=3)
    o, _ = venv.reset(seed=0)
    o2, r, _term, _trunc, _ = venv.step(np.array([0, 1, 1]))
    assert o.shape == o2.shape == (3, 4) and np.asarray(r).tolist() == [1.0, 1.0, 1.0]


def test_vmap_over_params_through_gymnax_step():
    """Domain randomisation through the gymnax interface: one vmapped step, per-member
    physics equal to unbatched steps with each parameter set."""
    env = CartPoleEnv()
    plist = [env.default_params.replace(masspole=m, length=l)
             for m, l in [(0.1, 0.5), (0.3, 0.9), (0.05, 0.3)]]
    params = qenv.stack_params(plist)
    keys = jax.random.split(jax.random.key(0), 3)
    _, st = jax.vmap(env.reset)(keys, params)
    obs, *_ = jax.vmap(env.step)(keys, st, jnp.ones(3, jnp.int32), params)
    for i, p in enumerate(plist):
        _, s_i = env.reset(keys[i], p)
        np.testing.assert_allclose(obs[i], env.step(keys[i], s_i, 1, p)[0], rtol=1e-6, atol=1e-7)
    assert len({float(v) for v in obs[:, 3]}) == 3
