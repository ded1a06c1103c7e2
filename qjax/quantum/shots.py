"""Finite-shot estimates of <Z> and the parameter-shift rule as a ``jax.custom_vjp``.

A shot estimate draws ``k ~ Binomial(N, P(1))`` and returns ``1 - 2 k / N``: mean <Z>
(the readout-distorted one under a noise profile), variance ``(1 - <Z>^2) / N``.

:func:`shot_expval` is differentiable: its backward pass is the parameter-shift rule
(Schuld et al. 2019; the paper's Appendix A),

    d f / d theta = [f(theta + pi/2) - f(theta - pi/2)] / 2,

with each shifted term estimated from its own fresh N shots, exactly as hardware would
(and likewise for each of b1, b2, b3, which enter through Pauli rotations too). The rule
is exact for the noisy circuit as well, because the noise channels do not depend on the
angles. With ``shots=None`` the shifted terms are exact and the rule equals autodiff.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from qjax import validate
from qjax.quantum.circuit import check_beta, expval
from qjax.quantum.noise import mitigate_prob_one, prob_one
from qjax.quantum.sampling import binomial

__all__ = [
    "check_shots",
    "estimate_from_prob_one",
    "measured_expval",
    "observed_shot_expval",
    "parameter_shift_expval",
    "pqc_expval",
    "sample_counts",
    "shot_expval",
]

SHIFT = math.pi / 2


def check_shots(shots) -> None:
    """Refuse a shot count that is not a positive integer (eager; arrays checked if concrete)."""
    if shots is None:
        return
    if isinstance(shots, jax.core.Tracer):
        return
    validate.array_in_range(shots, "shots", lo=1, whole=True)


def sample_counts(key: jax.Array, p_one: jax.Array, shots, *,
                  uniforms: jax.Array | None = None) -> jax.Array:
    """Number of 1-outcomes in ``shots`` draws, ``Binomial(shots, p_one)`` (float array;
    :func:`qjax.quantum.sampling.binomial`, whose ``uniforms`` may be drawn ahead)."""
    p = jnp.clip(jnp.asarray(p_one), 0.0, 1.0)
    return binomial(key, shots, p, uniforms=uniforms)


def estimate_from_prob_one(key: jax.Array, p_one: jax.Array, shots, noise=None, *,
                           mitigate: bool = False,
                           uniforms: jax.Array | None = None) -> jax.Array:
    """Shot estimate ``1 - 2 k/N`` of <Z>; with ``mitigate`` the readout confusion of
    ``noise`` is inverted first and the result clipped to [-1, 1]. ``uniforms``: the
    sampler's, drawn ahead (:func:`qjax.quantum.sampling.binomial_uniforms` of ``key``)."""
    p = jnp.asarray(p_one)
    k = sample_counts(key, p, shots, uniforms=uniforms)
    p_hat = _mitigated(k / jnp.asarray(shots, p.dtype), noise, mitigate)
    return jnp.clip(1.0 - 2.0 * p_hat, -1.0, 1.0)


def _mitigated(p: jax.Array, noise, mitigate) -> jax.Array:
    """``p`` with the readout confusion inverted where ``mitigate`` (a bool, or a traced
    bool scalar: both modes in one batch) holds."""
    if isinstance(mitigate, bool | np.bool_) and not mitigate:
        return p
    if noise is None:
        raise ValueError("readout mitigation needs a noise profile")
    p_mit = mitigate_prob_one(p, noise)
    return p_mit if isinstance(mitigate, bool | np.bool_) else jnp.where(mitigate, p_mit, p)


def measured_expval(beta, theta, noise=None, *, mitigate: bool = False) -> jax.Array:
    """The infinite-shot limit of the estimator: ``1 - 2 P(read 1)`` (mitigated if asked)."""
    p = _mitigated(prob_one(beta, theta, noise), noise, mitigate)
    return jnp.clip(1.0 - 2.0 * p, -1.0, 1.0)


@partial(jax.custom_vjp, nondiff_argnums=(4, 5))
def _shot_expval(key, beta, theta, shots, noise, mitigate):
    return estimate_from_prob_one(key, prob_one(beta, theta, noise), shots, noise,
                                  mitigate=mitigate)


def _fwd(key, beta, theta, shots, noise, mitigate):
    out = _shot_expval(key, beta, theta, shots, noise, mitigate)
    return out, (key, beta, theta, shots)


def _bwd(noise, mitigate, res, g):
    key, beta, theta, shots = res
    g_beta, g_theta = _shift_cotangents(jax.random.fold_in(key, 1), beta, theta, shots,
                                        noise, mitigate, g)
    return None, g_beta, g_theta, None


def _shift_cotangents(key, beta, theta, shots, noise, mitigate, g):
    """Cotangents of ``beta`` and ``theta`` by the N-shot parameter-shift rule: each shifted
    circuit is a fresh N-shot estimate (one sampler call per (+, -) pair)."""
    keys = jax.random.split(key, 4)

    def shifted_pair(k, b_plus, b_minus, t_plus, t_minus):
        p = jnp.stack([prob_one(b_plus, t_plus, noise), prob_one(b_minus, t_minus, noise)])
        f = estimate_from_prob_one(k, p, shots, noise, mitigate=mitigate)
        return 0.5 * (f[0] - f[1])

    d_theta = shifted_pair(keys[0], beta, beta, theta + SHIFT, theta - SHIFT)
    # theta may have been broadcast against beta's batch: sum back to its shape.
    g_theta = _unbroadcast(g * d_theta, jnp.shape(theta))
    d_beta = []
    for i in range(3):  # dead code (and skipped by XLA) when beta needs no gradient
        e = jnp.zeros((3,), beta.dtype).at[i].set(SHIFT)
        d_beta.append(shifted_pair(keys[1 + i], beta + e, beta - e, theta, theta))
    g_beta = _unbroadcast(g[..., None] * jnp.stack(d_beta, -1), beta.shape)
    return g_beta, g_theta


def _unbroadcast(x, shape):
    x = jnp.asarray(x)
    extra = x.ndim - len(shape)
    if extra > 0:
        x = x.sum(axis=tuple(range(extra)))
    axes = tuple(i for i, n in enumerate(shape) if n == 1 and x.shape[i] != 1)
    if axes:
        x = x.sum(axis=axes, keepdims=True)
    return x.reshape(shape)


_shot_expval.defvjp(_fwd, _bwd)


def shot_expval(key: jax.Array, beta: jax.Array, theta: jax.Array, shots, noise=None, *,
                mitigate: bool = False) -> jax.Array:
    """N-shot estimate of <Z> whose gradient is the N-shot parameter-shift estimate.

    Args:
        key: PRNG key; the forward pass and each shifted term use independent streams.
        beta: ``(..., 3)`` encoding angles (radians).
        theta: Rx angle (radians), broadcastable against ``beta[..., 0]``.
        shots: positive integer N (Python int or array leaf, so it can be swept in a batch).
        noise: ``NoiseProfile`` or None (ideal circuit).
        mitigate: invert the readout confusion of ``noise`` before forming <Z>.
    Returns:
        The estimate, shape ``broadcast(beta.shape[:-1], theta.shape)``.
    """
    beta_b, theta, theta_b, shots = _circuit_batch(beta, theta, shots)
    return _shot_expval_bcast(key, beta_b, theta, theta_b, shots, noise, mitigate)


def _circuit_batch(beta, theta, shots):
    """Checked inputs broadcast to the circuit batch: ``(beta_b, theta, theta_b, shots)``
    with ``beta_b`` of shape ``batch + (3,)``, ``theta_b`` of shape ``batch``."""
    check_shots(shots)
    beta = check_beta(beta)
    theta = jnp.asarray(theta, beta.dtype)
    out_shape = jnp.broadcast_shapes(beta.shape[:-1], theta.shape)
    return (jnp.broadcast_to(beta, out_shape + (3,)), theta,
            jnp.broadcast_to(theta, out_shape), jnp.asarray(shots, beta.dtype))


def _shot_expval_bcast(key, beta_b, theta, theta_b, shots, noise, mitigate):
    # theta is broadcast outside the custom_vjp so that its cotangent is reduced by JAX.
    del theta
    return _shot_expval(key, beta_b, theta_b, shots, noise, mitigate)


@partial(jax.custom_vjp, nondiff_argnums=(5, 6))
def _observed(z, key, beta, theta, shots, noise, mitigate):
    del key, beta, theta, shots
    return z


def _observed_fwd(z, key, beta, theta, shots, noise, mitigate):
    return z, (key, beta, theta, shots)


def _observed_bwd(noise, mitigate, res, g):
    key, beta, theta, shots = res
    g_beta, g_theta = _shift_cotangents(key, beta, theta, shots, noise, mitigate, g)
    return None, None, g_beta, g_theta, None


_observed.defvjp(_observed_fwd, _observed_bwd)


def observed_shot_expval(z: jax.Array, key: jax.Array, beta: jax.Array, theta: jax.Array,
                         shots, noise=None, *, mitigate: bool = False) -> jax.Array:
    """An N-shot estimate ``z`` that was *already measured* (e.g. while acting), made
    differentiable: returns ``z`` unchanged; its gradient is the N-shot parameter-shift
    estimate with fresh shots drawn from ``key``, exactly as :func:`shot_expval`'s.

    This is how the paper's stack trains: the forward circuit runs once, when the action is
    chosen, and the backward pass runs the shifted circuits. ``z`` carries no gradient.

    Args:
        z: the measured estimate, shape ``broadcast(beta.shape[:-1], theta.shape)``.
        key: PRNG key of the shifted circuits (use a fresh one per gradient).
        beta, theta, shots, noise, mitigate: as for :func:`shot_expval`.
    """
    beta_b, _, theta_b, shots = _circuit_batch(beta, theta, shots)
    z = jnp.asarray(z, beta_b.dtype)
    if z.shape != theta_b.shape:
        raise ValueError(f"z has shape {z.shape}, the circuit batch is {theta_b.shape}")
    return _observed(jax.lax.stop_gradient(z), key, beta_b, theta_b, shots, noise, mitigate)


@partial(jax.custom_vjp, nondiff_argnums=(2, 3))
def parameter_shift_expval(beta: jax.Array, theta: jax.Array, noise=None,
                           mitigate: bool = False) -> jax.Array:
    """Exact (infinite-shot) <Z> whose backward pass is the parameter-shift rule on exact
    values. It equals autodiff to float precision; it exists to test the rule in isolation
    and to model a shot-free device whose gradients still come from shifted circuits."""
    return measured_expval(beta, theta, noise, mitigate=mitigate)


def _ps_fwd(beta, theta, noise, mitigate):
    return parameter_shift_expval(beta, theta, noise, mitigate), (beta, theta)


def _ps_bwd(noise, mitigate, res, g):
    beta, theta = res
    f = partial(measured_expval, noise=noise, mitigate=mitigate)
    d_theta = 0.5 * (f(beta, theta + SHIFT) - f(beta, theta - SHIFT))
    eye = jnp.eye(3, dtype=beta.dtype) * SHIFT
    d_beta = jnp.stack([0.5 * (f(beta + eye[i], theta) - f(beta - eye[i], theta))
                        for i in range(3)], -1)
    return (_unbroadcast(g[..., None] * d_beta, beta.shape),
            _unbroadcast(g * d_theta, jnp.shape(theta)))


parameter_shift_expval.defvjp(_ps_fwd, _ps_bwd)


def pqc_expval(key: jax.Array | None, beta: jax.Array, theta: jax.Array, *, shots=None,
               noise=None, mitigate: bool = False) -> jax.Array:
    """The PQC output in any of the three modes the models use.

    * ``shots is None and noise is None``: exact <Z> (:func:`expval`), autodiff gradients.
    * ``shots`` given: N-shot estimate with parameter-shift gradients, on the ideal circuit
      (``noise=None``) or on a device-noise profile.
    * ``shots is None`` with ``noise``: the exact noisy expectation (infinite shots).
    """
    if shots is None:
        if noise is None:
            return expval(beta, theta)
        return measured_expval(beta, theta, noise, mitigate=mitigate)
    if key is None:
        raise ValueError("a shot-based PQC needs a PRNG key")
    return shot_expval(key, beta, theta, shots, noise, mitigate=mitigate)
