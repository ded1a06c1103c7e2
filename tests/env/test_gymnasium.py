"""qjax's Gymnasium environments against Gymnasium's CartPole-v1 (teacher forcing in float64)
and Gymnasium's own env_checker."""

import gymnasium
import numpy as np
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv as GymCartPole
from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv as GymVector
from gymnasium.utils.env_checker import check_env

import qjax.env.gymnasium as qgym


def random_states(rng, n):
    return np.stack([rng.uniform(-2.6, 2.6, n), rng.uniform(-3, 3, n),
                     rng.uniform(-0.25, 0.25, n), rng.uniform(-3.5, 3.5, n)], -1)


def test_make_at_33hz_passes_env_checker():
    env = gymnasium.make("qjax/CartPole-v1", frequency_hz=33)
    assert env.unwrapped.params.tau == pytest.approx(0.03)
    assert env.unwrapped.params.max_steps == 333
    check_env(env.unwrapped, skip_render_check=True)
    with pytest.raises(ValueError, match="action"):
        env.reset(seed=0)
        env.step(2)


@pytest.mark.parametrize("frequency_hz", [20.0, 33, 50.0, 100.0])
def test_teacher_forced_equals_gymnasium(frequency_hz):
    """From 300 shared states: next observation, reward and termination equal Gymnasium's
    (tau = 1/f), to float64 rounding; the same seed gives the same reset."""
    ours = gymnasium.make("qjax/CartPole-v1", frequency_hz=frequency_hz).unwrapped
    ref = GymCartPole()
    ref.tau = ours.params.tau
    o1, _ = ours.reset(seed=4)
    o2, _ = ref.reset(seed=4)
    np.testing.assert_array_equal(o1, o2)
    rng = np.random.default_rng(int(frequency_hz))
    for s in random_states(rng, 300):
        a = int(rng.integers(0, 2))
        ours.state, ref.state, ref.steps_beyond_terminated = s.copy(), s.copy(), None
        ours.steps = 0
        got, want = ours.step(a), ref.step(a)
        np.testing.assert_allclose(ours.state, ref.state, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(got[0], want[0], rtol=1e-6, atol=1e-7)
        assert got[1:3] == want[1:3]


def test_truncation_at_max_steps():
    env = gymnasium.make("qjax/CartPole-v1", frequency_hz=20, episode_seconds=1.0,
                         x_threshold=1e9, theta_threshold_radians=1e9)
    env.reset(seed=0)
    flags = [env.step(1)[2:4] for _ in range(20)]
    assert flags[-1] == (False, True) and not any(t for _, t in flags[:-1])
    # a step limit truncates earlier, as a shorter TimeLimit would
    env = gymnasium.make("qjax/CartPole-v1", frequency_hz=20, episode_seconds=1.0,
                         step_limit=7, x_threshold=1e9, theta_threshold_radians=1e9)
    env.reset(seed=0)
    flags = [env.step(1)[2:4] for _ in range(7)]
    assert flags[-1] == (False, True) and not any(t for _, t in flags[:-1])


def test_vector_env_equals_gymnasium_vector_env():
    """make_vec's vector env and Gymnasium's CartPoleVectorEnv, teacher-forced from the same
    states with the same seed: same observations, rewards, flags and next-step resets."""
    n, f = 16, 33
    ours = gymnasium.make_vec("qjax/CartPole-v1", num_envs=n, frequency_hz=f,
                              vectorization_mode="vector_entry_point")
    assert isinstance(ours, qgym.CartPoleVectorEnv)
    ref = GymVector(num_envs=n, max_episode_steps=ours.params.max_steps)
    ref.tau = ours.params.tau
    np.testing.assert_array_equal(ours.reset(seed=1)[0], ref.reset(seed=1)[0])
    rng = np.random.default_rng(0)
    ended = 0
    for t in range(60):
        a = rng.integers(0, 2, n)
        got, want = ours.step(a), ref.step(a)
        np.testing.assert_allclose(ours.state, ref.state, rtol=1e-12, atol=1e-12)
        for g, w in zip(got[1:4], want[1:4]):
            np.testing.assert_array_equal(g, w)
        ended += int(np.sum(got[2] | got[3]))
        ours.state = ref.state.copy()  # teacher forcing: both continue from Gymnasium's state
    assert ended > 5  # episodes ended and were reset on the next step
    assert got[0].shape == (n, 4) and ours.observation_space.contains(got[0])


def test_bad_construction_refused():
    with pytest.raises(ValueError, match="frequency_hz"):
        gymnasium.make("qjax/CartPole-v1", frequency_hz=-1)
    with pytest.raises(ValueError, match="num_envs"):
        qgym.CartPoleVectorEnv(num_envs=0)
