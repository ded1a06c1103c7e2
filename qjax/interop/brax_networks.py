"""qjax's hybrid PQC actor and critic as a brax PPO ``network_factory``.

brax's PPO builds its networks with ``network_factory(observation_size, action_size,
preprocess_observations_fn=...)``; :func:`make_hybrid_ppo_networks` answers with
:class:`qjax.models.HybridActor` as the policy (its output layer widened to the
``2 * action_size`` parameters of brax's tanh-Gaussian) and :class:`qjax.models.HybridCritic`
as the value function::

    from brax.training.agents.ppo import train as ppo
    make_inference_fn, params, metrics = ppo.train(
        env, num_timesteps=..., network_factory=make_hybrid_ppo_networks)

The hybrid networks read a 4-vector observation, drop its first entry and encode the other
three as the rotation angles arctan(obs[1:]) of the single-qubit PQC (CartPole's reduced
state; for brax's ``inverted_pendulum``, ``(slider, hinge, slider_vel, hinge_vel)``, the hinge
angle and both velocities). The PQC is evaluated exactly (brax's network ``apply`` has no
key for shots).
"""

from __future__ import annotations

import functools

import jax.numpy as jnp

try:
    from brax.training import distribution, networks, types
    from brax.training.agents.ppo.networks import PPONetworks
except ImportError as e:
    raise ImportError("qjax.interop.brax_networks needs brax: pip install 'qjax[brax]'") from e

from qjax.interop._jax_compat import ensure_device_put_replicated
from qjax.models import HybridActor, HybridCritic, PQCConfig

ensure_device_put_replicated()  # brax 0.14.2 PPO on jax 0.10

__all__ = ["make_hybrid_ppo_networks"]


def _feed_forward(module, obs_size: int, preprocess) -> networks.FeedForwardNetwork:
    def init(key):
        return module.init(key, jnp.zeros((1, obs_size)))

    def apply(processor_params, params, obs):
        return module.apply(params, preprocess(obs, processor_params))

    return networks.FeedForwardNetwork(init=init, apply=apply)


def make_hybrid_ppo_networks(
    observation_size: int,
    action_size: int,
    preprocess_observations_fn: types.PreprocessObservationFn = types.identity_observation_preprocessor,
    *,
    pqc: PQCConfig | None = None,
    hybrid_critic: bool = True,
) -> PPONetworks:
    """brax ``PPONetworks`` with qjax's hybrid PQC actor (and critic).

    Args:
        observation_size: brax's observation size; must be 4 (the hybrid encoding's input).
        action_size: continuous action dimension; the actor outputs ``2 * action_size``
            (tanh-Gaussian loc and scale).
        preprocess_observations_fn: brax's observation normaliser (applied before the PQC).
        pqc: the PQC's execution mode; only the exact ``PQCConfig()`` (no shots).
        hybrid_critic: ``False`` gives brax's default value MLP instead of the hybrid critic.
    """
    pqc = PQCConfig() if pqc is None else pqc
    if pqc.shots is not None:
        raise ValueError("brax's networks take no PRNG key: use the exact PQC (pqc.shots=None)")
    obs_size = observation_size if isinstance(observation_size, int) else None
    if obs_size is None and isinstance(observation_size, tuple) and len(observation_size) == 1:
        obs_size = observation_size[0]
    if obs_size != 4:
        raise ValueError(f"the hybrid networks read 4 observations, got {observation_size!r}")
    dist = distribution.NormalTanhDistribution(event_size=action_size)
    policy = _feed_forward(HybridActor(pqc=pqc, out=dist.param_size), obs_size,
                           preprocess_observations_fn)
    if hybrid_critic:
        value = _feed_forward(HybridCritic(pqc=pqc), obs_size, preprocess_observations_fn)
    else:
        value = networks.make_value_network(obs_size, preprocess_observations_fn)
    return PPONetworks(policy_network=policy, value_network=value,
                       parametric_action_distribution=dist)


#: The factory with a brax MLP critic (only the policy is hybrid).
make_hybrid_policy_ppo_networks = functools.partial(make_hybrid_ppo_networks,
                                                    hybrid_critic=False)
