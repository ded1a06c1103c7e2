"""Exact ``Binomial(n, p)`` sampling that stays fast under ``vmap``.

``jax.random.binomial`` runs two data-dependent ``while`` loops on every call (BTRS
rejection rounds and a geometric-sum inversion loop), each iteration drawing fresh
uniforms for every lane; under ``vmap`` every lane pays for the slowest one. In the
parameter-shift training of the hybrid models that sampler was ~80 % of the run time.

This sampler draws the same distribution with a fixed amount of work per lane:

* ``n q >= 10`` (``q = min(p, 1 - p)``): the transformed-rejection algorithm with squeeze,
  BTRS (Hörmann 1993, "The generation of binomial random variates", J. Stat. Comput.
  Simul. 46; the variant TensorFlow and ``jax.random.binomial`` use), with
  :data:`ROUNDS` proposal rounds drawn *at once* and the first accepted one taken. A lane
  that rejects all of them (probability ``< 3e-4`` per lane) continues in a ``while``
  loop, so the result is exact; the loop body runs only when some lane needs it.
* ``n q < 10``: sequential inversion from ``k = 0`` with the pmf recursion
  ``f(k) = f(k - 1) (n - k + 1) / k * q / (1 - q)``, one uniform per lane, in a loop
  that runs only while some lane of the batch is still searching (zero iterations when
  no lane needs it).

Under ``vmap``, one count per lane runs with the lanes as the arrays' last axis (a custom
batching rule), so its kernels vectorise over the batch; the counts are those of each
lane's own call, bit for bit.

Accuracy is that of the float type (float32 by default), as for any sampler.
Tests: ``tests/quantum/test_sampling.py`` (chi-square against the exact pmf of
``scipy.stats.binom`` for small and large ``n q``, both tails, ``p`` in {0, 1}, array ``n``).
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.extend.random import threefry_2x32

from qjax.quantum._stored import stored

__all__ = ["MAX_N", "ROUNDS", "binomial", "binomial_uniforms", "uniform01"]

#: BTRS proposal rounds drawn in one vectorised pass (acceptance is 0.75-0.87 per round
#: for ``n q >= 10``, so 1e-5 to 2e-4 of the lanes fall through to the ``while`` loop).
ROUNDS = 6
#: Largest trial count whose counts float32 (the default dtype of the counts) holds exactly:
#: every integer up to 2**24 is a float32, 2**24 + 1 is not.
MAX_N = 2**24

# Stirling-series tails log(k!) - [(k + 1/2) log(k + 1) - (k + 1) + log(2 pi)/2] for
# k = 0..9 (the table of Hörmann's BTRS; larger k use the series).
_STIRLING_TAIL = (0.0810614667953272, 0.0413406959554092, 0.0276779256849983,
                  0.02079067210376509, 0.0166446911898211, 0.0138761288230707,
                  0.0118967099458917, 0.0104112652619720, 0.00925546218271273,
                  0.00833056343336287)


def _stirling_tail(k: jax.Array) -> jax.Array:
    # the table by compare-and-select (a gather does not fuse on CPU), the series above 9
    kp1sq = (k + 1.0) * (k + 1.0)
    out = (1.0 / 12 - (1.0 / 360 - 1.0 / 1260 / kp1sq) / kp1sq) / (k + 1.0)
    kc = jnp.floor(jnp.clip(k, 0.0, 9.0))
    for j, value in enumerate(_STIRLING_TAIL):
        out = jnp.where((k <= 9.0) & (kc == j), value, out)
    return out


def _btrs_constants(n, q):
    """The per-lane constants of BTRS (the same for every proposal round)."""
    stddev = jnp.sqrt(n * q * (1.0 - q))
    b = 1.15 + 2.53 * stddev
    a = -0.0873 + 0.0248 * b + 0.01 * q
    r = q / (1.0 - q)
    m = jnp.floor((n + 1.0) * q)
    bound_m = ((m + 0.5) * jnp.log((m + 1.0) / (r * (n - m + 1.0)))
               + (n + 1.0) * jnp.log(n - m + 1.0)
               + _stirling_tail(m) + _stirling_tail(n - m))
    return (n, a, b, n * q + 0.5, 0.92 - 4.2 / b, r, (2.83 + 5.1 / b) * stddev, bound_m)


def _btrs_round(u, v, consts):
    """One BTRS proposal per lane: ``(k, accepted)`` (``u``, ``v`` uniform in [0, 1))."""
    n, a, b, c, v_r, r, alpha, bound_m = consts
    u = u - 0.5
    us = 0.5 - jnp.abs(u)
    k = jnp.floor((2.0 * a / us + b) * u + c)
    squeeze = (us >= 0.07) & (v <= v_r)
    outside = (k < 0) | (k > n)
    log_v = jnp.log(v * alpha / (a / (us * us) + b))
    bound = (bound_m - (n + 1.0) * jnp.log(n - k + 1.0)
             + (k + 0.5) * jnp.log(r * (n - k + 1.0) / (k + 1.0))
             - _stirling_tail(k) - _stirling_tail(n - k))
    return k, squeeze | (~outside & (log_v <= bound))


def _btrs(draw, u, rounds, n, q, use, again):
    """BTRS for the lanes where ``use`` (``n q >= 10``), given ``2 rounds`` proposal
    uniforms ``u[2 i], u[2 i + 1]`` per lane; other lanes: any value, ignored. ``draw(i)``:
    the ``(2, *q.shape)`` uniforms of extra round ``i`` (1, 2, ...); ``again``: the traced
    false of :func:`~qjax.quantum._stored.stored`."""
    # the per-lane constants once, materialised (fused, they would be recomputed per round)
    consts = lax.optimization_barrier(_btrs_constants(n, q))
    # all rounds as one leading axis (a graph ROUNDS times smaller to compile than an
    # unrolled loop); the first accepted round wins, picked by a one-hot sum (no gather).
    # The rounds' proposals and acceptance tests are stored (one elementwise kernel, which
    # vectorises over the lanes), not fused into the reductions that read them (a
    # reduction's fused producer runs once per output, lane by lane, and XLA recomputes it
    # in every consumer)
    ks, acc = stored(lambda: _btrs_round(u[0:2 * rounds:2], u[1:2 * rounds:2], consts),
                     again)
    index = jnp.arange(rounds).reshape((rounds,) + (1,) * q.ndim)
    left = jnp.max(jnp.where(acc, rounds - index, 0), axis=0)  # rounds - first accepted
    k = jnp.sum(jnp.where(index == rounds - left, ks, 0.0), axis=0)  # 0 if none accepted
    accepted = (left > 0) | ~use

    def more(carry):  # (the cap only guards against a bug: 0.25**1000 = 0)
        return jnp.any(~carry[1]) & (carry[2] < 1000)

    def another_round(carry):
        k, accepted, i = carry
        uv = draw(i)
        k_new, acc = _btrs_round(uv[0], uv[1], consts)
        take = ~accepted & acc
        return jnp.where(take, k_new, k), accepted | acc, i + 1

    k, _, _ = lax.while_loop(more, another_round, (k, accepted, jnp.ones((), jnp.int32)))
    return k


def _inversion(u, n, q, use):
    """Sequential inversion for the lanes where ``use`` (``n q < 10``), given one uniform
    ``u`` per lane; 0 elsewhere."""
    u = jnp.where(use, u, 0.0)
    r = q / (1.0 - q)
    pmf = jnp.exp(n * jnp.log1p(-q))  # f(0) = (1 - q)^n >= e^-10 here
    cdf = pmf

    def searching(k, cdf, pmf):
        # stop at k = n, and once the pmf has underflowed past the mode (cdf saturated)
        return (u > cdf) & (k < n) & (pmf > 0)

    def more(carry):
        return jnp.any(searching(*carry))

    def next_k(carry):
        k, cdf, pmf = carry
        go = searching(k, cdf, pmf)
        k1 = k + 1.0
        pmf1 = pmf * (n - k) / k1 * r
        return (jnp.where(go, k1, k), jnp.where(go, cdf + pmf1, cdf),
                jnp.where(go, pmf1, pmf))

    k, _, _ = lax.while_loop(more, next_k, (jnp.zeros_like(q), cdf, pmf))
    return k


def uniform01(key: jax.Array, shape=(), dtype=jnp.float32) -> jax.Array:
    """Uniform floats in [0, 1) from a threefry key.

    float32: both 32-bit words of every threefry-2x32 hash (``jax.extend.random
    .threefry_2x32`` over counters ``0 .. n-1``, word ``i`` and ``i + n/2`` from one hash),
    23 of their bits each, as ``jax.random.uniform`` does with one word per hash; half the
    hashing, which is what random numbers cost here. Other dtypes or key kinds:
    ``jax.random.uniform``.
    """
    shape = tuple(shape)
    threefry = (jnp.issubdtype(key.dtype, jax.dtypes.prng_key)
                and str(jax.random.key_impl(key)) == "threefry2x32")
    if jnp.dtype(dtype) != jnp.float32 or not threefry:
        return jax.random.uniform(key, shape, dtype)
    n = math.prod(shape)
    kd = jax.random.key_data(key)
    bits = threefry_2x32((kd[0], kd[1]), jnp.arange(n + n % 2, dtype=jnp.uint32))[:n]
    one_to_two = lax.bitcast_convert_type((bits >> 9) | jnp.uint32(0x3F800000), jnp.float32)
    return (one_to_two - 1.0).reshape(shape)


def binomial_uniforms(key: jax.Array, shape=(), dtype=jnp.float32,
                      rounds: int = ROUNDS) -> jax.Array:
    """The uniforms :func:`binomial` draws from ``key`` for an array of ``shape``:
    ``(2 rounds + 1, *shape)`` (:func:`uniform01`). Drawn ahead (e.g. for a block of
    steps in one vectorised call) and passed back as ``binomial(key, n, p, uniforms=...)``,
    they give exactly the counts ``binomial(key, n, p)`` gives."""
    return uniform01(key, (2 * rounds + 1,) + tuple(shape), dtype)


def _check_concrete(n, p) -> None:
    """Refuse invalid ``n`` / ``p`` when they are concrete values (not JAX tracers)."""
    if not isinstance(n, jax.core.Tracer):
        n_arr = np.asarray(n, dtype=np.float64)
        if np.any(~np.isfinite(n_arr)) or np.any(n_arr < 0):
            bad = n_arr[~(np.isfinite(n_arr) & (n_arr >= 0))].ravel()[:3]
            raise ValueError(f"binomial n must be finite and >= 0, got {bad}")
        if np.any(n_arr > MAX_N) and np.result_type(p) != np.float64:
            raise ValueError(f"binomial n must be <= {MAX_N} (exact float32 counts), got "
                             f"{n_arr.max():g}")
    if not isinstance(p, jax.core.Tracer):
        p_arr = np.asarray(p, dtype=np.float64)
        bad = ~((p_arr >= 0.0) & (p_arr <= 1.0))
        if np.any(bad):
            raise ValueError(f"binomial p must lie in [0, 1], got {p_arr[bad].ravel()[:3]}")


def binomial(key: jax.Array, n, p, rounds: int = ROUNDS,
             uniforms: jax.Array | None = None) -> jax.Array:
    """Draw ``Binomial(n, p)`` counts, elementwise (float array of ``p``'s shape and dtype).

    Called with concrete values, ``n`` outside ``[0, MAX_N]`` (``MAX_N`` holds for float32
    counts) or not finite, and ``p`` outside ``[0, 1]`` (NaN included) raise ``ValueError``
    before any work. Under ``jit`` / ``vmap`` the values are not known when the program is
    built, so they cannot be refused: such lanes return NaN instead (see Returns).

    Args:
        key: PRNG key (one key covers the whole array; lanes are independent).
        n: trial counts, broadcastable to ``p``; non-integer values are floored.
        p: success probabilities in [0, 1].
        rounds: BTRS proposal rounds drawn up front (:data:`ROUNDS`; any value >= 1 gives
            the same distribution, fewer send more lanes through the ``while`` loop).
        uniforms: optional, ``binomial_uniforms(key, p.shape, p.dtype, r)`` drawn ahead
            (the same result as ``rounds=r``; their shape sets the rounds); ``key`` then
            only feeds the extra BTRS rounds.
    Returns:
        counts as ``p``'s float dtype; NaN where ``p`` is NaN or outside [0, 1] or ``n`` is
        negative or not finite (traced calls only; eager calls refuse these).
    """
    _check_concrete(n, p)
    return _binomial(key, n, p, rounds, uniforms)


@functools.partial(jax.jit, static_argnames="rounds")  # eager calls: one program per shape
def _binomial(key, n, p, rounds, uniforms):
    p = jnp.asarray(p)
    if not jnp.issubdtype(p.dtype, jnp.floating):
        p = p.astype(jnp.zeros(()).dtype)
    n = jnp.broadcast_to(jnp.asarray(n, p.dtype), p.shape)
    # one draw of all the uniforms a lane normally needs (random-bit calls, not the
    # arithmetic, are what costs under vmap); the rare extra BTRS rounds fold in 1, 2, ...
    if uniforms is None:
        u = binomial_uniforms(key, p.shape, p.dtype, rounds)
    else:  # drawn for any number of rounds: their count is the leading axis
        u = jnp.asarray(uniforms, p.dtype)
        rounds = (u.shape[0] - 1) // 2 if u.ndim else 0
        if rounds < 1 or u.shape != (2 * rounds + 1,) + p.shape:
            raise ValueError(f"uniforms must have shape (2 rounds + 1, *{p.shape}) "
                             f"(binomial_uniforms), got {u.shape}")
    return _lanes(key, n, p, u)


def _draw_fn(keys, shape, dtype):
    """``draw(i)``: the uniforms ``(2, *shape)`` of extra BTRS round ``i``, from
    ``fold_in(key, i)``: of the one key of the array (``keys`` a scalar key), or of each
    lane's key (``keys`` shaped as the trailing axes of ``shape``, the batch moved last)."""
    lead = shape[:len(shape) - keys.ndim]

    def one(key, i):
        return jax.random.uniform(jax.random.fold_in(key, i), (2,) + lead, dtype)

    if keys.ndim == 0:
        return functools.partial(one, keys)
    return lambda i: jax.vmap(one, (0, None), -1)(keys.ravel(), i).reshape((2,) + shape)


def _counts(key, n, p, u, store_u: bool):
    """The counts of :func:`binomial` from its uniforms ``u`` (``(2 rounds + 1, *p.shape)``);
    ``key``: the key of the extra BTRS rounds, one per trailing axis of ``p`` it has;
    ``store_u``: store ``u`` with the lanes (see :func:`_lanes_vmap`)."""
    rounds = (u.shape[0] - 1) // 2
    # p (the circuit) and n stored once: fused, every kernel of the sampler below would
    # recompute the circuit from its inputs. Uniforms are never negative: the loop runs
    # once.
    again = u.ravel()[0] < 0 if u.size else False
    if store_u:
        n, p, u = stored(lambda: (n, p, u), again)
    else:
        n, p = stored(lambda: (n, p), again)
    n = jnp.floor(n)
    invalid = ~((p >= 0.0) & (p <= 1.0)) | ~jnp.isfinite(n) | (n < 0)
    n = jnp.where(invalid, 0.0, n)
    flip = p > 0.5
    q = jnp.where(invalid, 0.0, jnp.where(flip, 1.0 - p, p))
    use_inv = n * q < 10.0
    # BTRS lanes see (n, q) = (1e4, 0.5) where inversion is used, so the constants are finite
    k_b = _btrs(_draw_fn(key, q.shape, q.dtype), u, rounds, jnp.where(use_inv, 1e4, n),
                jnp.where(use_inv, 0.5, q), ~use_inv, again)
    k_i = _inversion(u[2 * rounds], n, jnp.where(use_inv, q, 0.0), use_inv)
    k = jnp.where(use_inv, k_i, k_b)
    k = jnp.where(flip, n - k, k)
    return jnp.where(invalid, jnp.nan, k)


def _lanes_impl(key, n, p, u):
    return _counts(key, n, p, u, False)


_lanes = jax.custom_jvp(jax.custom_batching.custom_vmap(_lanes_impl))


@_lanes.fun.def_vmap
def _lanes_vmap(axis_size, in_batched, key, n, p, u):
    # Under vmap, one count per lane: the lanes of the batch become the *last* axis (XLA
    # lays arrays out row-major, so the sampler's kernels run along contiguous lanes; with
    # the batch leading, the uniforms' 13-long axis is the minor one and the kernels run
    # lane by lane): the same arithmetic per lane, so the same counts bit for bit, and the
    # extra rounds still draw from each lane's own key. The moved uniforms are stored:
    # fused, their reads (a strided gather from the rollout's block of noise) keep the
    # kernels from vectorising. Lanes that are arrays (the update's) keep vmap's own
    # batching: moving their batch axis is a transpose, which changes how XLA fuses the
    # circuit into the sampler and with it float rounding (a parameter-shift training run
    # batched that way diverged from vmap's batching after 84 episodes).
    lane_ndim = p.ndim - 1 if in_batched[2] else p.ndim
    if lane_ndim > 0:
        return jax.vmap(_lanes_impl, tuple(0 if b else None for b in in_batched))(
            key, n, p, u), True

    def last(x, batched):
        if batched:
            return jnp.moveaxis(x, 0, -1)
        return jnp.broadcast_to(x[..., None], x.shape + (axis_size,))

    key, n, p, u = (last(x, b) for x, b in zip((key, n, p, u), in_batched, strict=True))
    return jnp.moveaxis(_counts(key, n, p, u, True), -1, 0), True


@_lanes.defjvp
def _lanes_jvp(primals, tangents):
    # counts are piecewise constant in p: a zero derivative, as the jnp ops above give
    k = _lanes(*primals)
    return k, jnp.zeros_like(k)
