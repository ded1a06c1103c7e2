"""Hybrid and classical flax networks: shapes, the PQC inside them, parameters, errors."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from qjax.agents.acting import in_groups
from qjax.env import encode_beta
from qjax.models import (
    MODEL_NAMES,
    ClassicalActor,
    ClassicalCritic,
    HybridActor,
    HybridCritic,
    PQCConfig,
    make_models,
)
from qjax.models.networks import RepeatedDense, TorchDense
from qjax.quantum import expval

OBS = jax.random.uniform(jax.random.key(3), (7, 4), minval=-1.0, maxval=1.0)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_shapes_and_params(name):
    actor, critic = make_models(name)
    key = jax.random.key(0)
    va = actor.init(key, OBS, jax.random.key(1))
    vc = critic.init(key, OBS, jax.random.key(1))
    assert actor.apply(va, OBS, jax.random.key(2)).shape == (7, 2)
    assert critic.apply(vc, OBS, jax.random.key(2)).shape == (7,)
    assert actor.apply(va, OBS[0], jax.random.key(2)).shape == (2,)
    assert critic.apply(vc, OBS[0], jax.random.key(2)).shape == ()
    if name == "classical":
        n = sum(x.size for x in jax.tree.leaves(va))
        assert n == (3 * 128 + 128) + (128 * 256 + 256) + (256 * 2 + 2)
    else:
        p = va["params"]
        assert p["theta"].shape == ()
        assert -np.pi <= float(p["theta"]) <= np.pi
        # one qubit angle + Dense(32) on the 32 copies + Dense(2)
        assert sum(x.size for x in jax.tree.leaves(va)) == 1 + (32 * 32 + 32) + (32 * 2 + 2)


def test_hybrid_is_pqc_then_head():
    actor, critic = HybridActor(), HybridCritic()
    va = actor.init(jax.random.key(0), OBS)
    vc = critic.init(jax.random.key(1), OBS)
    z = expval(encode_beta(OBS), va["params"]["theta"])
    np.testing.assert_allclose(actor.apply(va, OBS), actor.apply(va, z, method="head"),
                               rtol=1e-6)
    np.testing.assert_allclose(actor.apply(va, OBS, method="expval"), z, rtol=1e-6)
    zc = expval(encode_beta(OBS), vc["params"]["theta"])
    np.testing.assert_allclose(critic.apply(vc, OBS), critic.apply(vc, zc, method="head"),
                               rtol=1e-6)
    # the head is the paper's: z repeated 32 times -> Dense(32) ReLU -> Dense(2), here
    # literally (float64 NumPy, the repeated vector through the full matrix)
    k = np.asarray(va["params"]["hidden_layer"]["kernel"], np.float64)
    b = np.asarray(va["params"]["hidden_layer"]["bias"], np.float64)
    w2 = va["params"]["output_layer"]
    rep = np.repeat(np.asarray(z, np.float64)[:, None], 32, axis=1)
    h = np.maximum(rep @ k + b, 0.0)
    np.testing.assert_allclose(actor.apply(va, z, method="head"),
                               h @ np.asarray(w2["kernel"]) + np.asarray(w2["bias"]),
                               rtol=1e-5, atol=1e-6)


def test_repeated_dense_is_dense_on_copies():
    """RepeatedDense = TorchDense on the repeated input: same init (same key), output and
    gradients (to float32 rounding)."""
    z = jax.random.uniform(jax.random.key(3), (17,), minval=-1.0, maxval=1.0)
    fast, dense = RepeatedDense(8, repeat=32), TorchDense(8)
    copies = jnp.repeat(z[:, None], 32, axis=1)
    pf = fast.init(jax.random.key(4), z)
    pd = dense.init(jax.random.key(4), copies)
    for a_, b_ in zip(jax.tree.leaves(pf), jax.tree.leaves(pd)):
        np.testing.assert_array_equal(a_, b_)
    g = jax.random.normal(jax.random.key(5), (17, 8))
    lf = lambda p, z: jnp.sum(g * fast.apply(p, z))
    ld = lambda p, z: jnp.sum(g * dense.apply(p, jnp.repeat(z[:, None], 32, axis=1)))
    np.testing.assert_allclose(fast.apply(pf, z), dense.apply(pd, copies), rtol=1e-5,
                               atol=1e-6)
    for a_, b_ in zip(jax.tree.leaves(jax.grad(lf, argnums=(0, 1))(pf, z)),
                      jax.tree.leaves(jax.grad(ld, argnums=(0, 1))(pd, z))):
        np.testing.assert_allclose(a_, b_, rtol=1e-5, atol=1e-5)


def test_actor_and_critic_thetas_differ_and_seed_dependent():
    actor, critic = make_models("hybrid_exact")
    t = [float(actor.init(jax.random.key(s), OBS)["params"]["theta"]) for s in range(5)]
    assert len(set(t)) == 5
    k_a, k_c = jax.random.split(jax.random.key(0))
    assert float(actor.init(k_a, OBS)["params"]["theta"]) != \
        float(critic.init(k_c, OBS)["params"]["theta"])


def test_shot_mode_is_noisy_exact_mode_is_not():
    actor, _ = make_models("hybrid_ps", pqc=PQCConfig(shots=16))
    v = actor.init(jax.random.key(0), OBS, jax.random.key(0))
    z1 = actor.apply(v, OBS, jax.random.key(1), method="expval")
    z2 = actor.apply(v, OBS, jax.random.key(2), method="expval")
    assert not np.allclose(z1, z2)
    # shot estimates are multiples of 2/N in [-1, 1]
    np.testing.assert_allclose((np.asarray(z1) + 1) * 8, np.round((np.asarray(z1) + 1) * 8),
                               atol=1e-5)
    with pytest.raises(ValueError, match="key"):
        actor.apply(v, OBS)


def test_classical_ignores_cart_position():
    actor, critic = ClassicalActor(), ClassicalCritic()
    va = actor.init(jax.random.key(0), OBS)
    moved = OBS.at[:, 0].add(1.7)
    np.testing.assert_array_equal(actor.apply(va, OBS), actor.apply(va, moved))
    vc = critic.init(jax.random.key(0), OBS)
    np.testing.assert_array_equal(critic.apply(vc, OBS), critic.apply(vc, moved))


def test_make_models_errors():
    with pytest.raises(ValueError, match="valid models: classical, hybrid_exact, hybrid_ps"):
        make_models("quantum")
    with pytest.raises(ValueError, match="hybrid_ps"):
        make_models("hybrid_exact", pqc=PQCConfig(shots=10))
    with pytest.raises(ValueError, match="shot"):
        make_models("hybrid_ps", pqc=PQCConfig())
    with pytest.raises(ValueError, match="classical"):
        make_models("classical", pqc=PQCConfig(shots=10))
    for bad in (0, -3, 1.5, True):
        with pytest.raises(ValueError):
            PQCConfig(shots=bad)
    with pytest.raises(ValueError, match="noise"):
        PQCConfig(mitigate=True)
    actor, _ = make_models("hybrid_ps")
    assert actor.pqc.shots == 1024


def test_noise_profile_passes_through():
    from qjax.quantum.noise import NoiseProfile

    profile = NoiseProfile.fake_adonis()
    actor = HybridActor(pqc=PQCConfig(noise=profile))  # exact noisy expectation
    v = actor.init(jax.random.key(0), OBS)
    z_noisy = actor.apply(v, OBS, method="expval")
    z_ideal = HybridActor().apply(v, OBS, method="expval")
    # the noisy circuit is pulled towards the mixed state and its readout is distorted
    assert not np.allclose(z_noisy, z_ideal)
    assert float(jnp.max(jnp.abs(z_noisy - z_ideal))) < 0.3


def test_measure_is_the_shot_forward_value():
    """``measure`` (what the rollout acts on) is ``expval``'s shot estimate bit for bit,
    with its sampler uniforms drawn from the key or ahead; it refuses exact PQCs."""
    from qjax.quantum.sampling import binomial_uniforms

    actor, _ = make_models("hybrid_ps", pqc=PQCConfig(shots=1024))
    v = actor.init(jax.random.key(0), OBS[0], jax.random.key(0))
    for i in range(len(OBS)):
        key = jax.random.key(10 + i)
        want = actor.apply(v, OBS[i], key, method="expval")
        assert actor.apply(v, OBS[i], key, method="measure") == want
        u = binomial_uniforms(key)
        assert actor.apply(v, OBS[i], key, u, method="measure") == want
    exact, _ = make_models("hybrid_exact")
    ve = exact.init(jax.random.key(0), OBS[0])
    with pytest.raises(ValueError, match="finite-shot"):
        exact.apply(ve, OBS[0], jax.random.key(1), method="measure")


@pytest.mark.parametrize("rows", [3, 32, 70])  # unrolled, and the lax.scan past 64 rows
def test_ordered_sum_and_its_gradient(rows):
    """``ordered_sum`` is NumPy's row-by-row float32 sum bit for bit, and its custom gradient
    (the cotangent broadcast to every row) is what autodiff of the plain chain of adds
    gives, bit for bit, signed zeros included."""
    from qjax.models.networks import ordered_sum

    rng = np.random.default_rng(rows)
    x = rng.normal(size=(rows, 5)).astype(np.float32)
    want = x[0].copy()
    for r in x[1:]:
        want = want + r
    np.testing.assert_array_equal(np.asarray(ordered_sum(jnp.asarray(x))), want)

    def chain(v):
        acc = v[0]
        for r in range(1, v.shape[0]):
            acc = acc + v[r]
        return acc

    w = jnp.asarray(np.array([1.5, -0.0, 0.0, -2.0, 3.0], np.float32))  # -0.0 cotangent
    got = jax.grad(lambda v: jnp.sum(ordered_sum(v) * w))(jnp.asarray(x))
    ref = jax.grad(lambda v: jnp.sum(chain(v) * w))(jnp.asarray(x))
    assert np.asarray(got).tobytes() == np.asarray(ref).tobytes()


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_one_observation_does_not_depend_on_the_batch(name):
    """Actor and critic on one observation per agent, vmapped over agents with their own
    parameters: the same outputs bit for bit in a batch of any size (the rollout's logits;
    the bootstrap value V(s_T) as the trainer computes it, in groups of agents:
    ``qjax.agents.acting.in_groups``). A critic's last layer on one observation is a dot
    product, which XLA rounds differently at different batch sizes: the classical 256-long
    one in batches of up to 12 agents and of 16 or more unless it is a matrix product (the
    classical critic's own two rows), the hybrids' 32-long one below 128 agents and from
    128 on, unless computed in groups; vmapped plainly, the hybrid critics fail here."""
    actor, critic = make_models(name)
    obs = jax.random.normal(jax.random.key(0), (300, 4)) * 0.2
    keys = jax.random.split(jax.random.key(1), 300)
    for module in (actor, critic):
        params = jax.vmap(lambda k, m=module: m.init(k, obs[0], k))(keys)
        f = jax.jit(jax.vmap(module.apply if module is actor else in_groups(module.apply)))
        full = np.asarray(f(params, obs, keys))
        for n in (1, 2, 12, 16, 65, 128):
            sub = jax.tree.map(lambda x, n=n: x[:n], params)
            np.testing.assert_array_equal(np.asarray(f(sub, obs[:n], keys[:n])), full[:n])
