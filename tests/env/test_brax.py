"""qjax's CartPole driven by brax's own wrappers and PPO, and qjax's hybrid networks as
brax's PPO ``network_factory``."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qjax import env as qenv

pytestmark = pytest.mark.brax
brax = pytest.importorskip("brax", reason="pip install 'qjax[brax]'")
from brax.envs.wrappers import training as brax_training
from brax.training.agents.ppo import train as brax_ppo

from qjax.env.brax import BraxCartPole, push_of
from qjax.interop.brax_networks import make_hybrid_ppo_networks
from qjax.models import HybridActor, HybridCritic


def test_push_mapping():
    np.testing.assert_array_equal(push_of(jnp.array([[-1.0], [-0.0], [1e-6], [0.7]])),
                                  [0, 0, 1, 1])


def test_brax_wrappers_step_qjax_physics():
    """brax's wrap (vmap, episode, auto-reset): each step equals qjax's step with the mapped
    push; a termination sets done and brax restores the episode's first observation."""
    params = qenv.CartPoleParams()
    env = brax_training.wrap(BraxCartPole(params), episode_length=params.max_steps)
    n = 8
    state = jax.jit(env.reset)(jax.random.split(jax.random.PRNGKey(0), n))  # brax: raw keys
    first = state.obs
    step = jax.jit(env.step)
    actions = jnp.where(jnp.arange(n)[:, None] % 2 == 0, 0.5, -0.5)  # right / left pushes
    done_seen = np.zeros(n, bool)
    for _ in range(60):
        prev = state
        state = step(prev, actions)
        want = jax.vmap(lambda s, a: qenv.step(None, s, a, params))(
            prev.pipeline_state, push_of(actions))
        done = np.asarray(state.done, bool)
        np.testing.assert_array_equal(done, np.asarray(want[3]))
        live = ~done
        np.testing.assert_allclose(np.asarray(state.obs)[live], np.asarray(want[0])[live],
                                   rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(np.asarray(state.obs)[done], np.asarray(first)[done])
        done_seen |= done
    assert done_seen.all()  # constant pushes topple every pole within 60 steps


def test_episode_wrapper_truncates_at_max_steps():
    params = qenv.CartPoleParams(frequency_hz=20.0, episode_seconds=1.0, x_threshold=1e9,
                                 theta_threshold_radians=1e9)
    env = brax_training.wrap(BraxCartPole(params), episode_length=params.max_steps)
    state = env.reset(jax.random.split(jax.random.PRNGKey(1), 2))
    step = jax.jit(env.step)
    trunc = []
    for _ in range(params.max_steps):
        state = step(state, jnp.ones((2, 1)))
        trunc.append(float(state.info["truncation"][0]))
    assert trunc[-1] == 1.0 and sum(trunc) == 1.0


def test_hybrid_network_factory_is_qjax_models():
    nets = make_hybrid_ppo_networks(4, 1)
    key = jax.random.key(2)
    pp, vp = nets.policy_network.init(key), nets.value_network.init(key)
    obs = jax.random.normal(jax.random.key(3), (5, 4))
    logits = nets.policy_network.apply(None, pp, obs)
    assert logits.shape == (5, 2) and nets.parametric_action_distribution.param_size == 2
    np.testing.assert_array_equal(logits, HybridActor(out=2).apply(pp, obs))
    np.testing.assert_array_equal(nets.value_network.apply(None, vp, obs),
                                  HybridCritic().apply(vp, obs))
    assert set(pp["params"]) == {"theta", "hidden_layer", "output_layer"}
    with pytest.raises(ValueError, match="4 observations"):
        make_hybrid_ppo_networks(3, 1)


@pytest.mark.slow
def test_brax_ppo_trains_hybrid_networks_on_qjax_cartpole():
    """brax's PPO runs end to end on BraxCartPole with qjax's hybrid networks; the policy
    it returns acts through brax's inference function."""
    curve = []
    make_inference, params, _ = brax_ppo.train(
        BraxCartPole(qenv.CartPoleParams(episode_seconds=2.0)), num_timesteps=4096,
        episode_length=100, num_envs=16, batch_size=16, num_minibatches=4, unroll_length=8,
        num_updates_per_batch=2, num_evals=2, num_eval_envs=8, seed=0,
        network_factory=make_hybrid_ppo_networks,
        progress_fn=lambda step, m: curve.append((step, float(m["eval/episode_reward"]))))
    assert len(curve) == 2 and curve[-1][0] >= 4096
    assert all(1.0 <= r <= 100.0 for _, r in curve)
    policy = make_inference(params, deterministic=True)
    action, _ = policy(jnp.zeros((3, 4)), jax.random.key(0))
    assert action.shape == (3, 1) and bool(jnp.all(jnp.abs(action) <= 1.0))
