"""Fixtures shared by the hardware tests."""

import socket

import pytest


@pytest.fixture
def closed_port() -> int:
    """A localhost TCP port that nothing listens on (bound, read, released)."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory):
    """An untrained hybrid agent (seed 7) saved with qjax.agents' own checkpoint format."""
    import jax
    import jax.numpy as jnp

    from qjax.agents import TrainConfig, save_checkpoint
    from qjax.models import make_models

    out = tmp_path_factory.mktemp("ckpt")
    config = TrainConfig(model="hybrid_exact", episodes=100)
    actor, critic = make_models("hybrid_exact")
    a = actor.init(jax.random.key(0), jnp.zeros((4,)))
    c = critic.init(jax.random.key(1), jnp.zeros((4,)))
    save_checkpoint(out, seed=7, config=config, actor_params=a, critic_params=c,
                    solved_episode=-1)
    return out


@pytest.fixture(scope="session")
def ansatz_checkpoint(tmp_path_factory):
    """``ansatz_checkpoint(name)``: an untrained ``hybrid_exact`` agent on that ansatz (seed 3,
    random init), saved with qjax.agents' checkpoint format (made once per name)."""
    import jax
    import jax.numpy as jnp

    from qjax.agents import TrainConfig, save_checkpoint

    made = {}

    def make(name: str):
        if name not in made:
            out = tmp_path_factory.mktemp(f"ckpt_{name}")
            config = TrainConfig(model="hybrid_exact", episodes=100, ansatz=name)
            actor, critic = config.make_models()
            a = actor.init(jax.random.key(5), jnp.zeros((4,)))
            c = critic.init(jax.random.key(6), jnp.zeros((4,)))
            save_checkpoint(out, seed=3, config=config, actor_params=a, critic_params=c,
                            solved_episode=-1)
            made[name] = out
        return made[name]

    return make
