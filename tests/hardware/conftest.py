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


@pytest.fixture
def episode_without_jax():
    """``run(policy, compiler) -> episode``: one emulator episode (VTT Q5 noise, 64 shots,
    50 Hz) from a reset computed beforehand, run under ``jax.transfer_guard("disallow")``,
    so any JAX call on host data inside a control step raises."""
    import dataclasses

    import jax

    from qjax.env import CartPoleParams
    from qjax.hardware import make_backend
    from qjax.hardware.loop import CartPole, run_episode

    def run(policy, compiler):
        be = make_backend("emulator", noise="vtt_q5", seed=0)
        be.setup(compiler.program(shots=64))
        start = CartPole.at(50.0).reset(jax.random.key(0))

        @dataclasses.dataclass(frozen=True)
        class Fixed(CartPole):
            def reset(self, key):
                return start

        with jax.transfer_guard("disallow"):
            return run_episode(policy=policy, compiler=compiler, backend=be,
                               plant=Fixed(CartPoleParams()), key=None)

    return run
