"""Values XLA computes once: the outputs of a loop it cannot remove."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax


def stored(fn, again):
    """``fn()`` (a pytree of arrays), computed as the body of a loop of ``1 + again``
    iterations, so that XLA stores its values once.

    On CPU XLA fuses an elementwise producer into every kernel that reads it and recomputes
    it there (``lax.optimization_barrier`` does not stop that fusion); a loop's outputs are
    stored. ``again``: a traced bool read from the data, so that XLA cannot count the trips
    and drop the loop; it should be false in practice (a second iteration computes the same
    values again).

    Outside a trace (an eager call: ``again`` is a concrete value) it returns ``fn()``: a
    loop bound eagerly is a program of its own per call (its body is a new closure each
    time), compiled and kept by JAX's caches, so a loop of eager calls would compile without
    end and run the process out of memory maps.
    """
    if not isinstance(again, jax.core.Tracer):
        return fn()
    init = jax.tree.map(lambda a: jnp.zeros(a.shape, a.dtype), jax.eval_shape(fn))
    trips = 1 + jnp.asarray(again).astype(jnp.int32)
    return lax.while_loop(lambda c: c[0] < trips, lambda c: (c[0] + 1, fn()),
                          (jnp.zeros((), jnp.int32), init))[1]


@jax.custom_vjp
def kept(x):
    """``x`` (an array or a pytree of arrays) computed once and stored (:func:`stored`),
    with the identity's derivative: for a value many elements of its consumer read, e.g. a
    circuit's output repeated into a dense layer, which XLA would otherwise recompute for
    each of them."""
    first = next((a for a in jax.tree.leaves(x) if a.size), None)
    return stored(lambda: x, False if first is None else jnp.isnan(first.ravel()[0]))


def _kept_fwd(x):
    return kept(x), None


def _kept_bwd(_, g):
    return (g,)


kept.defvjp(_kept_fwd, _kept_bwd)
