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

import functools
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
#: below 2e-7, the bound tests/quantum/test_circuit.py checks). Larger |x| are reduced
#: exactly (:func:`sincos`).
_REDUCE_EXACT_ABOVE = 1e5


def _inv_pi_words(n_words: int = 7) -> tuple[int, ...]:
    """The binary digits of 1/pi as 32-bit words, 2**0 digit last in word 0: word ``w``
    holds digits ``2**-(32 w - 31)`` .. ``2**-(32 w)`` (word 0 is zero, 1/pi < 1), from
    integer arithmetic (Machin's formula with 64 guard bits)."""
    bits = 32 * n_words + 64

    def arctan_inv(k):  # arctan(1/k) * 2**bits
        total, term, i, sign = 0, (1 << bits) // k, 1, 1
        while term:
            total += sign * (term // i)
            term //= k * k
            i, sign = i + 2, -sign
        return total

    pi = 16 * arctan_inv(5) - 4 * arctan_inv(239)  # pi * 2**bits
    digits = (1 << (bits + 32 * (n_words - 1))) // pi  # 1/pi * 2**(32 (n_words - 1))
    return tuple((digits >> (32 * (n_words - 1 - w))) & 0xFFFFFFFF for w in range(n_words))


_INV_PI_WORDS = _inv_pi_words()
assert _INV_PI_WORDS[:3] == (0, 0x517CC1B7, 0x27220A94), _INV_PI_WORDS


def _reduce_huge(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(sign, r)`` with ``x = k pi + r`` (``|r| <= pi/2``, ``sign = (-1)**k``) for every
    finite float32 ``|x| > 1e5``, exactly up to the float32 rounding of ``r``: Payne-Hanek
    in 32-bit integer arithmetic (multiplies, shifts and selects, which XLA can vectorise).

    ``|x| = m 2**e`` (``m`` the 24-bit significand); ``|x|/pi mod 2`` needs only the 64
    digits of 1/pi from ``2**-e`` down (the higher ones give even integers times ``m``), so it
    is ``m`` times that 64-bit window, modulo ``2**64``, as two 32-bit words (16-bit limbs
    for the high half of the product). Other lanes: values of no meaning (selected away);
    the result's gradient is that of ``r = x - k pi``, 1.
    """
    u32 = jnp.uint32
    bits = jax.lax.bitcast_convert_type(jnp.abs(jax.lax.stop_gradient(x)), u32)
    m = (bits & u32(0x7FFFFF)) | u32(0x800000)
    # window start: digit 2**-e of 1/pi, e = exponent - 150, as a bit index into the words
    start = jnp.clip((bits >> 23).astype(jnp.int32) - 150 + 31, 0,
                     32 * (len(_INV_PI_WORDS) - 2) - 1)
    q, sh = start >> 5, (start & 31).astype(u32)

    def word(j):  # _INV_PI_WORDS[q + j] by selects (a gather does not fuse on CPU)
        out = jnp.full(q.shape, _INV_PI_WORDS[j], u32)
        for i in range(1, len(_INV_PI_WORDS) - 2):  # q <= len - 3
            out = jnp.where(q == i, u32(_INV_PI_WORDS[i + j]), out)
        return out

    w0, w1, w2 = word(0), word(1), word(2)
    nz = sh != 0  # (a shift by 32 is not defined)
    hi = (w0 << sh) | jnp.where(nz, w1 >> (u32(32) - sh), u32(0))
    lo = (w1 << sh) | jnp.where(nz, w2 >> (u32(32) - sh), u32(0))
    # m (hi 2**32 + lo) mod 2**64: the low word of m hi, plus the full product m lo
    m0, m1, l0, l1 = m & u32(0xFFFF), m >> 16, lo & u32(0xFFFF), lo >> 16
    p00, p01, p10, p11 = m0 * l0, m0 * l1, m1 * l0, m1 * l1
    mid = (p00 >> 16) + (p01 & u32(0xFFFF)) + (p10 & u32(0xFFFF))
    low = (p00 & u32(0xFFFF)) | (mid << 16)
    high = m * hi + p11 + (p01 >> 16) + (p10 >> 16) + (mid >> 16)
    # |x|/pi mod 2 = (high 2**32 + low) 2**-63: the top bit is k's parity before rounding,
    # the next one rounds k up; the rest, read as a signed fraction, is d = (|x|/pi - k)
    parity = ((high >> 31) ^ (high >> 30)) & u32(1)
    g = jax.lax.bitcast_convert_type((high << 1) | (low >> 31), jnp.int32)
    d_hi = (g & jnp.int32(-65536)).astype(jnp.float32) * 2.0**-32  # 16 digits: exact
    d_lo = ((g & jnp.int32(0xFFFF)).astype(jnp.float32) * 2.0**-32
            + (low & u32(0x7FFFFFFF)).astype(jnp.float32) * 2.0**-63)
    # r = d pi: d_hi * _PI_A is exact (16 + 8 digits), the rest is small
    r = d_hi * _PI_A + ((d_hi * _PI_B + d_hi * _PI_C) + d_lo * math.pi)
    r = jnp.where(x < 0, -r, r) + (x - jax.lax.stop_gradient(x))
    return jnp.where(parity == 1, -1.0, 1.0).astype(x.dtype), r


def _reduce(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(sign, r)``: ``x = k pi + r`` by Cody-Waite (``|x| <= 1e5``), ``sign = (-1)**k``."""
    k = jnp.round(x * (1.0 / math.pi))
    r = ((x - k * _PI_A) - k * _PI_B) - k * _PI_C
    sign = 1.0 - 4.0 * (0.5 * k - jnp.floor(0.5 * k))  # (-1)^k (XLA's remainder is slow)
    return sign, r


def _poly(sign: jax.Array, r: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(sign sin r, sign cos r)`` by Horner polynomials in ``r**2`` (``|r| <= pi/2``)."""
    r2 = r * r
    s = _SIN[-1]
    for c in _SIN[-2::-1]:
        s = s * r2 + c
    c_ = _COS[-1]
    for c in _COS[-2::-1]:
        c_ = c_ * r2 + c
    return sign * (r * s), sign * c_


def _sincos_poly(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    return _poly(*_reduce(x))


@functools.partial(jax.jit, static_argnames="huge")  # (inlined under jit)
def sincos(x: jax.Array, huge: str = "xla") -> tuple[jax.Array, jax.Array]:
    """``(sin x, cos x)`` elementwise.

    float32: a reduction ``x = k pi + r`` (``|r| <= pi/2``) and Horner polynomials in
    ``r`` (multiplies and adds, which XLA vectorises on CPU where its ``sin``/``cos`` do
    not: on 1.2e5 elements the polynomial takes 0.2 ms, XLA's sin plus cos 1.9 ms);
    absolute error <= 2e-7 for every finite input (XLA's: 3e-8;
    ``tests/quantum/test_circuit.py`` and ``tests/reliability/test_quantum_range.py`` check
    it against float64 NumPy); inf and NaN give NaN. ``|x| <= 1e5`` reduces by Cody-Waite,
    larger ``|x|`` exactly (every finite float32), selected per element, by ``huge``:

    * ``"xla"``: XLA's ``sin``/``cos``. Where XLA does not vectorise the kernel (the closed
      form's strided reads of ``beta``, the trainers' per-agent arrays under ``vmap``) they
      cost next to nothing unless some ``|x| > 1e5``: the closed form ``expval`` at batch 1e4
      0.31 ms, against 1.36 ms with ``"integers"``.
    * ``"integers"``: :func:`_reduce_huge` (Payne-Hanek in 32-bit integer arithmetic).
      Where XLA vectorises the kernel, it costs less than XLA's ``sin``/``cos``, which are
      then computed for every element: the amplitude-list path of a 2-qubit ``from_qiskit``
      circuit at batch 1e4 0.22 ms, against 0.35 ms with ``"xla"``
      (:data:`qjax.quantum._circuit_ops.INTEGER_REDUCTION_FROM`).

    The values with ``|x| <= 1e5`` are the same bit for bit either way (fused into a larger
    kernel, the arithmetic around them may round differently). Differentiable (autodiff of
    the selected path). Other dtypes: ``jnp.sin``, ``jnp.cos``.
    """
    x = jnp.asarray(x)
    if huge not in ("xla", "integers"):
        raise ValueError(f"huge must be 'xla' or 'integers', got {huge!r}")
    if x.dtype != jnp.float32:
        return jnp.sin(x), jnp.cos(x)
    # selects around the polynomial, not a branch: every value in the normal range is the
    # Cody-Waite path's, bit for bit; that reduction sees 0 where |x| is large, so neither
    # its value nor its gradient there is inf or NaN
    big = jnp.abs(x) > _REDUCE_EXACT_ABOVE
    sign, r = _reduce(jnp.where(big, 0.0, x))
    if huge == "xla":
        s, c = _poly(sign, r)
        return jnp.where(big, jnp.sin(x), s), jnp.where(big, jnp.cos(x), c)
    sign_h, r_h = _reduce_huge(x)
    r_h = jnp.where(jnp.isinf(x), jnp.nan, r_h)
    return _poly(jnp.where(big, sign_h, sign), jnp.where(big, r_h, r))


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
