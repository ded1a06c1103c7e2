"""The host loop's own parts: the plant against Gymnasium and qjax.env, the numpy head and θ
against the flax module, and a step that dispatches no JAX."""

import time

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qjax.env import CartPoleParams, reset, step
from qjax.hardware import make_backend
from qjax.hardware.compile import StepCompiler
from qjax.hardware.loop import (
    CartPole,
    HybridPolicy,
    cartpole_step,
    numpy_head,
    policy_theta,
    run_episode,
)
from qjax.models import make_models


@pytest.mark.parametrize("integrator", ["euler", "semi-implicit"])
def test_plant_is_gymnasiums_cartpole_bit_for_bit(integrator):
    env = gym.make("CartPole-v1", max_episode_steps=None).unwrapped
    env.kinematics_integrator = "euler" if integrator == "euler" else "semi-implicit"
    plant = CartPole(CartPoleParams(integrator=integrator))
    rng = np.random.default_rng(0)
    for ep in range(10):
        env.reset(seed=ep)
        state = np.array(env.state, dtype=np.float64)
        for _ in range(200):
            a = int(rng.integers(2))
            _, _, term, _, _ = env.step(a)
            state, fell = cartpole_step(plant, state, a)
            np.testing.assert_array_equal(state, env.state)
            assert fell == term
            if fell:
                break


def test_plant_follows_qjax_env_in_float32():
    plant = CartPole.at(50.0)
    jstep = jax.jit(lambda s, a: step(None, s, a, plant.params))
    for ep in range(5):
        key = jax.random.key(ep)
        obs, st = reset(key, plant.params)
        state = plant.reset(key)
        np.testing.assert_array_equal(state, np.asarray(obs, np.float64))
        for t in range(60):
            a = t % 2
            obs, st, _, term, _, _ = jstep(st, a)
            state, fell = cartpole_step(plant, state, a)
            # float32 vs float64 rounding over 60 steps: a few float32 ulps of |state| <= 3
            np.testing.assert_allclose(state, np.asarray(obs), atol=1e-5)
            assert fell == bool(term)


def _actor():
    actor, _ = make_models("hybrid_exact")
    return actor, jax.tree.map(np.asarray, actor.init(jax.random.key(3), jnp.zeros((4,))))


def test_numpy_head_equals_flax_head():
    actor, variables = _actor()
    head = numpy_head(actor, variables)
    for z in np.linspace(-1, 1, 41):
        ref = np.asarray(actor.apply(variables, jnp.float32(z), method="head"))
        np.testing.assert_allclose(head(z), ref, atol=1e-5)


def test_theta_is_the_modules():
    actor, variables = _actor()
    theta = policy_theta(actor, variables)
    assert theta == float(variables["params"]["theta"])
    # and it is the angle the circuit uses: the module's exact <Z> at the PRX angles
    obs = jnp.array([0.0, 0.3, -0.1, 0.2])
    moved = jax.tree.map(lambda x: x, variables)
    moved["params"]["theta"] = np.float32(theta + 2 * np.pi)
    z0 = actor.apply(variables, obs, method="expval")
    z1 = actor.apply(moved, obs, method="expval")
    np.testing.assert_allclose(z0, z1, atol=1e-5)


def test_a_step_dispatches_no_jax(episode_without_jax):
    """With JAX's transfer guard set to disallow, any jax.numpy call on host data inside the
    step raises; the episode (reset precomputed) runs through."""
    actor, variables = _actor()
    pol = HybridPolicy(theta=policy_theta(actor, variables), head=numpy_head(actor, variables),
                       source={})
    ep = episode_without_jax(pol, StepCompiler())
    assert ep["score"] >= 1 and len(ep["host_s"]) == ep["score"]
    with pytest.raises(Exception, match="[Dd]isallowed"), jax.transfer_guard("disallow"):
        jnp.asarray(np.ones(3)) + 1


def _paced(shots, frequency_hz):
    comp = StepCompiler()
    be = make_backend("emulator", noise="noiseless", seed=0)
    prog = comp.program(shots=shots)
    be.setup(prog)
    # push right whatever the PQC says: the pole falls within a second of simulated time
    pol = HybridPolicy(theta=0.0, head=lambda z: np.array([0.0, 1.0]), source={})
    plant = CartPole.at(frequency_hz)
    be.execute(comp.compile(np.zeros(3), 0.0))  # warm: first-call costs are not the loop's
    plant.reset(jax.random.key(0))
    t0 = time.perf_counter()
    ep = run_episode(policy=pol, compiler=comp, backend=be, plant=plant,
                     key=jax.random.key(0), pace_s=1.0 / frequency_hz)
    return ep, (time.perf_counter() - t0) / ep["score"], prog.device_time_s


def test_pace_waits_out_the_device_time_and_the_period():
    from qjax.hardware.loop import _pace

    # work 1 ms + device 3 ms (0.5 ms of it spent in the backend) inside a 10 ms period:
    # no miss, the next step starts at the deadline
    t = time.perf_counter()
    missed, nxt = _pace(t + 0.001, 0.003, 0.0005, t, 0.010)
    assert (missed, nxt) == (0, t + 0.010) and time.perf_counter() >= t + 0.010
    # device 20 ms: the deadline is missed, the next step starts when the device is done
    t = time.perf_counter()
    missed, nxt = _pace(t + 0.001, 0.020, 0.0, t, 0.010)
    assert missed == 1 and nxt == pytest.approx(t + 0.021, abs=1e-9)
    assert time.perf_counter() >= nxt
    # a live backend that spent the device time itself is not waited for again
    t = time.perf_counter()
    missed, nxt = _pace(t + 0.001, 0.003, 0.004, t, 0.010)
    assert (missed, nxt) == (0, t + 0.010)


def test_realtime_episode_never_runs_faster_than_the_period_and_counts_misses():
    # 8 shots: 3.2 ms of device time in a 10 ms period; steps come no faster than 10 ms
    # (misses here come only from the shared machine's scheduling, so they are not asserted)
    ep, per_step, dev = _paced(8, 100.0)
    assert dev < 0.005 and per_step >= 0.0099
    assert ep["deadline_misses"] == len(ep["missed_steps"])
    # 256 shots = 102 ms of device time per step: every 10 ms deadline is missed, and the
    # loop runs at the device's pace (the emulator waits it out)
    ep, per_step, dev = _paced(256, 100.0)
    assert ep["deadline_misses"] == ep["score"]
    assert dev <= per_step < dev + 0.02
