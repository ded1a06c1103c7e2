"""qjax's CartPole as a gymnax ``Environment`` (gymnax >= 1.0, in qjax's ``dev`` extra).

:class:`CartPoleEnv` subclasses ``gymnax.environments.environment.Environment``, so gymnax's
own ``step`` wraps qjax's physics: the key is split into a transition key and a reset key,
a finished episode is auto-reset (the returned observation and state start the next
episode; ``info["final_observation"]`` is the last observation of the finished one),
``truncated`` marks ``params.max_steps`` reached and ``info["discount"]`` is 0 on a
termination and 1 otherwise. gymnax's wrappers (``LogWrapper``, ``LegacyStepAPIWrapper``,
``GymnaxToGymWrapper``, ...) and loops written for ``gymnax.make("CartPole-v1")`` run on it.

Parameters are :class:`qjax.env.CartPoleParams` (any control frequency; leaves vmappable);
the env object itself only fixes the defaults::

    env = CartPoleEnv(frequency_hz=100/3)
    obs, state = env.reset(key, env.default_params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, 1, env.default_params)
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

try:
    from gymnax.environments import environment, spaces
except ImportError as e:  # gymnax is optional: qjax's own reset/step need nothing
    raise ImportError(
        "qjax.env.gymnax needs gymnax >= 1.0: pip install 'gymnax>=1.0,<2' "
        "(it is in qjax's dev and bench extras)") from e

from qjax.env.cartpole import CartPoleParams, CartPoleState, observation, reset, step

__all__ = ["CartPoleEnv"]


class CartPoleEnv(environment.Environment[CartPoleState, CartPoleParams]):
    """CartPole-v1 at any control frequency, with gymnax's interface and auto-reset.

    Args:
        frequency_hz: control frequency of :attr:`default_params` (Hz).
        episode_seconds: simulated seconds of a full episode in :attr:`default_params`.
        **params: any other :class:`CartPoleParams` field for :attr:`default_params`.

    The state is :class:`CartPoleState` (its ``time`` counts steps, as gymnax's states do);
    observations are ``(x, x_dot, theta, theta_dot)``, float32 of shape ``(4,)``; actions are
    0 (push left) and 1 (push right).
    """

    def __init__(self, frequency_hz: float = 50.0, episode_seconds: float = 10.0, **params):
        super().__init__()
        self._default_params = CartPoleParams(
            frequency_hz=frequency_hz, episode_seconds=episode_seconds, **params)
        self.obs_shape = (4,)

    @property
    def default_params(self) -> CartPoleParams:
        """CartPole-v1 at the frequency and episode length given to the constructor."""
        return self._default_params

    def step_env(self, key: jax.Array, state: CartPoleState, action, params: CartPoleParams):
        """qjax's :func:`qjax.env.step`; gymnax's ``step`` adds truncation and the reset."""
        obs, state, reward, terminated, _, info = step(key, state, jnp.asarray(action), params)
        return obs, state, reward, terminated, info

    def reset_env(self, key: jax.Array, params: CartPoleParams):
        """qjax's :func:`qjax.env.reset`: Uniform(-0.05, 0.05) on the four variables."""
        return reset(key, params)

    def observe(self, key, state: CartPoleState, action, params: CartPoleParams) -> jax.Array:
        """``(x, x_dot, theta, theta_dot)``, shape ``(4,)``."""
        del key, action, params
        return observation(state)

    def is_truncated(self, state: CartPoleState, params: CartPoleParams) -> jax.Array:
        """The episode has run ``params.episode_steps`` (``max_steps = round(episode_seconds
        * frequency_hz)`` unless a ``step_limit`` is set)."""
        return state.time >= params.episode_steps

    def is_terminated(self, state: CartPoleState, params: CartPoleParams) -> jax.Array:
        """The pole passed ``theta_threshold_radians`` or the cart ``x_threshold``."""
        return ((jnp.abs(state.x) > params.x_threshold)
                | (jnp.abs(state.theta) > params.theta_threshold_radians))

    @property
    def name(self) -> str:
        return "qjax/CartPole-v1"

    @property
    def num_actions(self) -> int:
        return 2

    def action_space(self, params: CartPoleParams | None = None) -> spaces.Discrete:
        """``Discrete(2)``: 0 pushes left, 1 pushes right."""
        return spaces.Discrete(2)

    def observation_space(self, params: CartPoleParams) -> spaces.Box:
        """Gymnasium's bounds: twice the termination thresholds, float32 max for velocities."""
        return spaces.Box(-_obs_high(params), _obs_high(params), (4,), dtype=jnp.float32)

    def state_space(self, params: CartPoleParams) -> spaces.Dict:
        high = _obs_high(params)
        box: dict[str, Any] = {
            name: spaces.Box(-high[i], high[i], (), jnp.float32)
            for i, name in enumerate(("x", "x_dot", "theta", "theta_dot"))}
        return spaces.Dict({**box, "time": spaces.Discrete(params.max_steps)})


def _obs_high(params: CartPoleParams) -> jax.Array:
    big = jnp.finfo(jnp.float32).max
    return jnp.array([params.x_threshold * 2, big, params.theta_threshold_radians * 2, big],
                     jnp.float32)
