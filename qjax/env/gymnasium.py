"""qjax's CartPole as Gymnasium environments; importing this module registers
``"qjax/CartPole-v1"`` (Gymnasium >= 1.0, in qjax's ``dev`` extra)::

    import gymnasium, qjax.env.gymnasium
    env = gymnasium.make("qjax/CartPole-v1", frequency_hz=33)       # tau = 0.03 s, 333 steps
    envs = gymnasium.make_vec("qjax/CartPole-v1", num_envs=8, frequency_hz=33,
                              vectorization_mode="vector_entry_point")

The physics is qjax's :func:`qjax.env.step` run in float64 (Gymnasium keeps a float64
state and returns float32 observations), so every step equals Gymnasium's CartPole-v1 to
float64 rounding. The reset draws Uniform(-0.05, 0.05) from ``self.np_random``, as
Gymnasium does. The episode length ``round(episode_seconds * frequency_hz)`` depends on the
frequency, so the environment truncates itself (no ``TimeLimit`` wrapper; as with it,
``truncated`` is set at ``max_steps`` even on a terminating step). A frequency
written as the paper writes it (33) means the simulated 100/3 Hz.
"""

from __future__ import annotations

import functools
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
except ImportError as e:
    raise ImportError("qjax.env.gymnasium needs gymnasium >= 1.0: pip install "
                      "'gymnasium>=1.0,<2' (it is in qjax's dev extra)") from e

from qjax import validate
from qjax.env.cartpole import CartPoleParams, CartPoleState, observation, paper_frequency, step

__all__ = ["ENV_ID", "CartPoleEnv", "CartPoleVectorEnv"]

ENV_ID = "qjax/CartPole-v1"


def _params(frequency_hz: float, episode_seconds: float, params: dict) -> CartPoleParams:
    return CartPoleParams(frequency_hz=paper_frequency(frequency_hz),
                          episode_seconds=episode_seconds, **params)


def _spaces(p: CartPoleParams):
    high = np.array([p.x_threshold * 2, np.inf, p.theta_threshold_radians * 2, np.inf],
                    np.float32)
    return spaces.Discrete(2), spaces.Box(-high, high, dtype=np.float32)


@functools.lru_cache(maxsize=16)
def _step_fn(params: CartPoleParams, batched: bool):
    """Jitted float64 step ``(state (n, 4) or (4,), action) -> (next (.., 4), terminated)``."""
    def one(s, a):
        st = CartPoleState(x=s[0], x_dot=s[1], theta=s[2], theta_dot=s[3],
                           time=jnp.zeros((), jnp.int32))
        _, st, _, terminated, _, _ = step(None, st, a, params)
        return observation(st), terminated

    return jax.jit(jax.vmap(one) if batched else one)


def _step64(params: CartPoleParams, state: np.ndarray, action, batched: bool):
    with jax.enable_x64(True):
        nxt, term = _step_fn(params, batched)(jnp.asarray(state, jnp.float64),
                                              jnp.asarray(action, jnp.int32))
        return np.array(nxt, np.float64), np.array(term)


class CartPoleEnv(gymnasium.Env):
    """CartPole-v1 at ``frequency_hz`` with qjax's physics.

    Args:
        frequency_hz: control frequency (Hz); 33 means 100/3 Hz, the paper's tau = 0.03 s.
        episode_seconds: simulated seconds before truncation.
        render_mode: only ``None`` (no rendering).
        **params: other :class:`qjax.env.CartPoleParams` fields (Python floats).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": []}

    def __init__(self, frequency_hz: float = 50.0, episode_seconds: float = 10.0,
                 render_mode: str | None = None, **params):
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (no rendering), got {render_mode!r}")
        self.params = _params(frequency_hz, episode_seconds, params)
        self.render_mode = None
        self.action_space, self.observation_space = _spaces(self.params)
        self.state: np.ndarray | None = None
        self.steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(low=-0.05, high=0.05, size=(4,))
        self.steps = 0
        return self.state.astype(np.float32), {}

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action must be 0 or 1, got {action!r}")
        if self.state is None:
            raise RuntimeError("call reset before step")
        self.state, term = _step64(self.params, self.state, int(action), batched=False)
        self.steps += 1
        terminated = bool(term)
        truncated = self.steps >= self.params.episode_steps  # as Gymnasium's TimeLimit
        return self.state.astype(np.float32), 1.0, terminated, truncated, {}


class CartPoleVectorEnv(VectorEnv):
    """``num_envs`` CartPoles in one vmapped float64 step, with Gymnasium's next-step
    auto-reset (as Gymnasium's own ``CartPoleVectorEnv``): the step after an episode ends
    returns the reset observation with reward 0 and both flags false.

    Args:
        num_envs: batch size.
        frequency_hz, episode_seconds, **params: as :class:`CartPoleEnv`.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, frequency_hz: float = 50.0,
                 episode_seconds: float = 10.0, render_mode: str | None = None, **params):
        num_envs = validate.positive_int(num_envs, "num_envs")
        if render_mode is not None:
            raise ValueError(f"render_mode must be None (no rendering), got {render_mode!r}")
        self.num_envs = num_envs
        self.params = _params(frequency_hz, episode_seconds, params)
        self.render_mode = None
        self.single_action_space, self.single_observation_space = _spaces(self.params)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.state: np.ndarray | None = None  # (4, num_envs), Gymnasium's layout
        self.steps = np.zeros(num_envs, np.int32)
        self.prev_done = np.zeros(num_envs, np.bool_)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = self.np_random.uniform(low=-0.05, high=0.05, size=(4, self.num_envs))
        self.steps = np.zeros(self.num_envs, np.int32)
        self.prev_done = np.zeros(self.num_envs, np.bool_)
        return self.state.T.astype(np.float32), {}

    def step(self, actions):
        actions = np.asarray(actions)
        if not self.action_space.contains(actions):
            raise ValueError(f"actions must be {self.num_envs} integers in {{0, 1}}, got "
                             f"{actions!r}")
        if self.state is None:
            raise RuntimeError("call reset before step")
        nxt, terminated = _step64(self.params, self.state.T, actions, batched=True)
        self.state = nxt.T.copy()
        self.steps += 1
        truncated = self.steps >= self.params.episode_steps
        reward = np.ones(self.num_envs, np.float32)
        done = self.prev_done
        self.state[:, done] = self.np_random.uniform(low=-0.05, high=0.05, size=(4, done.sum()))
        self.steps[done] = 0
        reward[done] = 0.0
        terminated[done] = False
        truncated[done] = False
        self.prev_done = terminated | truncated
        return self.state.T.astype(np.float32), reward, terminated, truncated, {}


if ENV_ID not in gymnasium.registry:
    gymnasium.register(
        id=ENV_ID,
        entry_point=f"{__name__}:CartPoleEnv",
        vector_entry_point=f"{__name__}:CartPoleVectorEnv",
        max_episode_steps=None,
        reward_threshold=None,
    )
