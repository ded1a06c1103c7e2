"""The paper's single-qubit PQC, exactly: closed form, statevector and density-matrix paths.

Circuit (time order): ``|0> - H - Rz(b1) - Ry(b2) - Rz(b3) - Rx(theta) - measure Z``
with ``beta = arctan(x_dot, phi, phi_dot)`` (Ngo, Mehtola et al., §2.3; after Hsiao et al.
2022). All angles are radians. The closed form

    <Z> = sin(theta) (cos b1 cos b2 sin b3 + sin b1 cos b3) - cos(theta) cos b1 sin b2

is what :func:`expval` evaluates (in float32 with :func:`sincos`, a range-reduced
polynomial that XLA vectorises on CPU, where its ``sin``/``cos`` do not);
:func:`circuit_unitary`, :func:`statevector` and :func:`density_matrix` multiply the gate
matrices and are the general path it is tested against (and that the noise model builds
on).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from qjax.quantum import gates

__all__ = [
    "check_beta",
    "circuit_unitary",
    "density_matrix",
    "expval",
    "expval_density",
    "expval_statevector",
    "sincos",
    "statevector",
]

# pi = _PI_A + _PI_B + _PI_C, each exactly representable in float32 with few mantissa
# bits (Cody-Waite; cephes' sinf split times 4), so k * _PI_A and k * _PI_B are exact
# for |k| < 2**13
_PI_A, _PI_B, _PI_C = 3.140625, 9.67502593994140625e-4, 1.509957990978376432e-7
# Taylor coefficients of sin(r)/r and cos(r) in r**2; the truncation error at |r| = pi/2
# is below 1e-9
_SIN = (1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800, 1 / 6227020800)
_COS = (1.0, -1 / 2, 1 / 24, -1 / 720, 1 / 40320, -1 / 3628800, 1 / 479001600,
        -1 / 87178291200)


def check_beta(beta: jax.Array) -> jax.Array:
    """Return ``beta`` as an array, refusing anything whose last axis is not 3."""
    beta = jnp.asarray(beta)
    if beta.ndim < 1 or beta.shape[-1] != 3:
        raise ValueError(
            f"beta must have a last axis of size 3 (b1, b2, b3), got shape {beta.shape}")
    if not jnp.issubdtype(beta.dtype, jnp.floating):
        beta = beta.astype(jnp.zeros(()).dtype)
    return beta


#: Largest |x| for which the polynomial path's reduction is exact (k * _PI_A, k * _PI_B
#: exact for |k| < 2**13, so |x| < 2**13 pi ~ 25700; beyond, up to ~1e5, the error stays
#: below 2e-7, the bound tests/quantum/test_circuit.py checks). Larger |x| use XLA's
#: sin/cos, whose reduction is exact for every finite float32 (Payne-Hanek).
_REDUCE_EXACT_ABOVE = 1e5


def _sincos_poly(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    k = jnp.round(x * (1.0 / math.pi))
    r = ((x - k * _PI_A) - k * _PI_B) - k * _PI_C
    sign = 1.0 - 4.0 * (0.5 * k - jnp.floor(0.5 * k))  # (-1)^k (XLA's remainder is slow)
    r2 = r * r
    s = _SIN[-1]
    for c in _SIN[-2::-1]:
        s = s * r2 + c
    c_ = _COS[-1]
    for c in _COS[-2::-1]:
        c_ = c_ * r2 + c
    return sign * (r * s), sign * c_


@jax.jit  # one compiled program per shape when called eagerly (inlined under jit)
def sincos(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(sin x, cos x)`` elementwise.

    float32: one reduction ``x = k pi + r`` (``|r| <= pi/2``) and Horner polynomials in
    ``r`` (multiplies, adds and a floor only): 2-5x faster than XLA's ``sin`` plus ``cos``
    on CPU from ~1e4 elements (benchmarks/README.md); absolute error <= 2e-7 for
    ``|x| <= 1e5`` (XLA's: 3e-8; ``tests/quantum/test_circuit.py`` checks it against
    float64 NumPy). Elements with ``|x| > 1e5`` take XLA's ``sin``/``cos`` instead (exact
    range reduction for every finite float32), so every finite input gives values in
    [-1, 1]. Differentiable (autodiff of the selected path). Other dtypes: ``jnp.sin``,
    ``jnp.cos``.
    """
    x = jnp.asarray(x)
    if x.dtype != jnp.float32:
        return jnp.sin(x), jnp.cos(x)
    # selects around the polynomial, not a branch: the polynomial's fused program (and so
    # every value in the normal range, bit for bit) stays as it is, and XLA's exact sin/cos
    # fuse into the same kernel (training runs measured no slower). The polynomial sees 0
    # where |x| is large, so neither its value nor its gradient there is inf or NaN.
    big = jnp.abs(x) > _REDUCE_EXACT_ABOVE
    s, c = _sincos_poly(jnp.where(big, 0.0, x))
    return jnp.where(big, jnp.sin(x), s), jnp.where(big, jnp.cos(x), c)


def expval(beta: jax.Array, theta: jax.Array) -> jax.Array:
    """Exact <Z> of the circuit (closed form).

    Args:
        beta: ``(..., 3)`` encoding angles b1, b2, b3 (radians).
        theta: trainable Rx angle (radians), broadcastable against ``beta[..., 0]``.
    Returns:
        <Z> in [-1, 1], shape ``broadcast(beta.shape[:-1], theta.shape)``.
    """
    beta = check_beta(beta)
    theta = jnp.asarray(theta, dtype=beta.dtype)
    s, c = sincos(beta)
    # theta broadcast first: one fused kernel (a separate scalar one costs ~10 us per call)
    s_t, c_t = sincos(jnp.broadcast_to(theta, jnp.broadcast_shapes(theta.shape,
                                                                    beta.shape[:-1])))
    return (s_t * (c[..., 0] * c[..., 1] * s[..., 2] + s[..., 0] * c[..., 2])
            - c_t * c[..., 0] * s[..., 1])


def circuit_unitary(beta: jax.Array, theta: jax.Array) -> jax.Array:
    """``Rx(theta) Rz(b3) Ry(b2) Rz(b1) H`` as a ``(..., 2, 2)`` matrix."""
    beta = check_beta(beta)
    theta = jnp.asarray(theta, dtype=beta.dtype)
    h = jnp.asarray(gates.H, gates.complex_dtype())
    u = gates.rz(beta[..., 0]) @ h
    u = gates.ry(beta[..., 1]) @ u
    u = gates.rz(beta[..., 2]) @ u
    return gates.rx(theta)[..., :, :] @ u


def statevector(beta: jax.Array, theta: jax.Array) -> jax.Array:
    """Final state ``(..., 2)`` from ``|0>``."""
    return circuit_unitary(beta, theta)[..., :, 0]


def density_matrix(beta: jax.Array, theta: jax.Array) -> jax.Array:
    """Final density matrix ``(..., 2, 2)`` from ``|0><0|``."""
    psi = statevector(beta, theta)
    return psi[..., :, None] * jnp.conj(psi[..., None, :])


def expval_statevector(beta: jax.Array, theta: jax.Array) -> jax.Array:
    """<Z> by the statevector path: |a0|^2 - |a1|^2."""
    p = jnp.abs(statevector(beta, theta)) ** 2
    return p[..., 0] - p[..., 1]


def expval_density(rho: jax.Array) -> jax.Array:
    """<Z> = Tr(Z rho) for ``(..., 2, 2)`` density matrices."""
    return jnp.real(rho[..., 0, 0] - rho[..., 1, 1])
