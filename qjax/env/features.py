"""The paper's state encoding: drop the cart position, then arctan element-wise."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

__all__ = ["arctan", "encode_beta", "reduced_state"]


def reduced_state(obs: jax.Array) -> jax.Array:
    """``(x, x_dot, theta, theta_dot) -> (x_dot, theta, theta_dot)`` on the last axis.

    Args:
        obs: shape ``(..., 4)``.
    Returns:
        shape ``(..., 3)``.
    """
    obs = jnp.asarray(obs)
    if obs.ndim < 1 or obs.shape[-1] != 4:
        raise ValueError(f"obs must have a last axis of size 4, got shape {obs.shape}")
    return obs[..., 1:]


def encode_beta(obs: jax.Array) -> jax.Array:
    """β = arctan(x_dot, theta, theta_dot) in radians, each in (−π/2, π/2).

    Args:
        obs: shape ``(..., 4)`` (full observation).
    Returns:
        β, shape ``(..., 3)``: the rotation angles β1, β2, β3 of the PQC.
    """
    return arctan(reduced_state(obs))


def arctan(x: jax.Array) -> jax.Array:
    """``arctan(x)`` elementwise (radians), the same bit for bit in a batch of any size.

    float32: Cephes' ``atanf`` (range reduction to ``|x| <= tan(pi/8)`` by
    ``arctan x = pi/4 + arctan((x - 1)/(x + 1))`` and ``pi/2 - arctan(1/x)``, then a
    degree-9 odd polynomial; absolute error <= 1.4e-7 against float64 (XLA's: 9e-8), checked in
    ``tests/env/test_features.py``), written in multiplies, adds, one divide and selects.
    XLA's CPU ``atan`` and ``atan2`` round an element differently in a vectorised loop and
    in its scalar tail, so their values depend on the batch size around them; these
    operations do not. Other dtypes: ``jnp.arctan``.
    """
    x = jnp.asarray(x)
    if x.dtype != jnp.float32:
        return jnp.arctan(x)
    a = jnp.abs(x)
    big = a > 2.414213562373095  # tan(3 pi / 8)
    mid = a > 0.4142135623730950  # tan(pi / 8)
    num = jnp.where(big, -1.0, jnp.where(mid, a - 1.0, a))
    den = jnp.where(big, a, jnp.where(mid, a + 1.0, 1.0))
    r = num / den
    y0 = jnp.where(big, math.pi / 2, jnp.where(mid, math.pi / 4, 0.0)).astype(x.dtype)
    z = r * r
    p = (((8.05374449538e-2 * z - 1.38776856032e-1) * z + 1.99777106478e-1) * z
         - 3.33329491539e-1) * z * r + r
    return jnp.where(x < 0, -(y0 + p), y0 + p)
