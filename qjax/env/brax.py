"""qjax's CartPole as a brax ``Env`` (brax >= 0.12, qjax's ``brax`` extra).

brax's agents act with continuous actions; CartPole-v1 has two pushes. The action here is
one number ``a`` (shape ``(1,)``, brax's PPO gives ``a`` in ``[-1, 1]``): ``a > 0`` pushes
right (+force_mag), ``a <= 0`` pushes left (-force_mag), so the dynamics stay exactly
CartPole-v1's bang-bang force at every control frequency.

``done`` is the termination (pole or cart out of bounds); the episode length belongs to
brax's ``EpisodeWrapper`` (``brax.envs.training.wrap(env, episode_length=params.max_steps)``,
which also marks ``info["truncation"]``), and auto-reset to its ``AutoResetWrapper``.
``pipeline_state`` is the :class:`qjax.env.CartPoleState`. brax works with raw ``uint32[2]`` keys
(``jax.random.PRNGKey``), whose batch shape its wrappers read from ``rng.shape[:-1]``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

try:
    from brax.envs.base import Env, State
except ImportError as e:  # brax is optional: qjax's own reset/step need nothing
    raise ImportError("qjax.env.brax needs brax: pip install 'qjax[brax]'") from e

from qjax.env.cartpole import CartPoleParams, reset, step
from qjax.interop._jax_compat import ensure_device_put_replicated

ensure_device_put_replicated()  # brax 0.14.2 agents on jax 0.10

__all__ = ["BraxCartPole", "push_of"]


def push_of(action: jax.Array) -> jax.Array:
    """The CartPole action (int32 0/1) of a continuous action ``(..., 1)``: 1 iff ``a > 0``."""
    return (jnp.asarray(action)[..., 0] > 0).astype(jnp.int32)


class BraxCartPole(Env):
    """CartPole-v1 at any control frequency with brax's ``reset(rng)``/``step(state, action)``.

    Args:
        params: the CartPole (default CartPole-v1 at 50 Hz, 10 s episodes).

    ``observation_size`` 4 ``(x, x_dot, theta, theta_dot)``; ``action_size`` 1 (see
    :func:`push_of`); reward 1 per step, the terminating step included.
    """

    def __init__(self, params: CartPoleParams | None = None):
        self.params = CartPoleParams() if params is None else params

    def reset(self, rng: jax.Array) -> State:
        obs, pstate = reset(rng, self.params)
        zero = jnp.zeros((), obs.dtype)
        return State(pipeline_state=pstate, obs=obs, reward=zero, done=zero)

    def step(self, state: State, action: jax.Array) -> State:
        obs, pstate, reward, terminated, _, _ = step(
            None, state.pipeline_state, push_of(action), self.params)
        return state.replace(pipeline_state=pstate, obs=obs, reward=reward,
                             done=terminated.astype(reward.dtype))

    @property
    def observation_size(self) -> int:
        return 4

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "qjax"
