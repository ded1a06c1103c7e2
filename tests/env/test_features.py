"""The paper's encoding: arctan against float64 NumPy, and the same bits at any batch size."""

import jax
import jax.numpy as jnp
import numpy as np

from qjax.env import encode_beta
from qjax.env.features import arctan


def test_arctan_against_float64():
    x = np.concatenate([np.linspace(-50, 50, 200_001), np.geomspace(1e-30, 1e30, 2001),
                        -np.geomspace(1e-30, 1e30, 2001),
                        [0.0, -0.0, 0.41421356, 2.4142136, np.inf, -np.inf]]).astype(np.float32)
    got = np.asarray(arctan(jnp.asarray(x)), np.float64)
    ref = np.arctan(x.astype(np.float64))
    assert np.max(np.abs(got - ref)) <= 1.4e-7
    assert np.all(np.sign(got) == np.sign(ref))  # odd, with arctan(+-0) = +-0
    assert np.isnan(np.asarray(arctan(jnp.float32(np.nan))))
    # other dtypes: NumPy's function
    np.testing.assert_array_equal(np.asarray(arctan(np.float16([0.5, 3.0]))),
                                  np.arctan(np.float16([0.5, 3.0])))


def test_encoding_is_the_same_in_a_batch_of_any_size():
    """An agent's features do not depend on how many agents share its batch (a compacted
    or split training batch): each row of every prefix equals the full batch's, bit for
    bit, under jit and vmap as the trainers call it."""
    obs = jnp.asarray(np.random.default_rng(3).normal(scale=2.0, size=(64, 4)), jnp.float32)
    f = jax.jit(jax.vmap(encode_beta))
    full = np.asarray(f(obs))
    for n in [1, 2, 3, 5, 6, 7, 12, 13, 16, 25, 50]:
        np.testing.assert_array_equal(np.asarray(f(obs[:n])), full[:n], err_msg=f"batch {n}")
    np.testing.assert_allclose(full, np.arctan(np.asarray(obs, np.float64)[:, 1:]), atol=1.4e-7)
