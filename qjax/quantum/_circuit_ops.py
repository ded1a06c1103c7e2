"""The computations behind :class:`qjax.quantum.circuits.Circuit`'s methods (private).

The angle array ``A (P, B)`` holds one row per variable angle (in op order) and the
flattened batch last; everything downstream is a function of ``A``, so the
parameter-shift rule is a ``custom_vjp`` of ``A`` alone and JAX's chain rule through the
linear map ``A = offset + coeff * v`` sums every occurrence of an input or weight.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from qjax import validate
from qjax.quantum import _simulate as sim
from qjax.quantum.sampling import binomial

SHIFT = math.pi / 2


def angles(circuit, x, w):
    """``(A (P, B), batch shape)`` from inputs ``x (..., n_inputs)`` and ``w (n_weights,)``."""
    w = jnp.asarray(w if w is not None else jnp.zeros((0,)))
    if not jnp.issubdtype(w.dtype, jnp.floating):
        w = w.astype(jnp.zeros(()).dtype)
    if w.shape != (circuit.n_weights,):
        raise ValueError(f"weights must have shape ({circuit.n_weights},), got {w.shape}")
    x = jnp.zeros((0,), w.dtype) if x is None else jnp.asarray(x, w.dtype)
    if x.ndim < 1 or x.shape[-1] != circuit.n_inputs:
        raise ValueError(f"inputs must have a last axis of size {circuit.n_inputs}, got "
                         f"shape {x.shape}")
    batch = x.shape[:-1]
    size = math.prod(batch)
    xf = x.reshape((size, circuit.n_inputs)).T  # (n_inputs, B)
    rows = []
    for op in circuit.ops:
        a = op.angle
        if a is None or a.source == "const":
            continue
        v = xf[a.index] if a.source == "input" else jnp.broadcast_to(w[a.index], (size,))
        rows.append(a.offset + a.coeff * v)
    A = jnp.stack(rows) if rows else jnp.zeros((0, size), w.dtype)
    return A, batch


def to_batch(out, batch):
    """``(k, B)`` -> ``batch + (k,)``."""
    return out.T.reshape(batch + (out.shape[0],))


def _qubit_signs(n, pairs):
    """``(n_out, 2,)*n`` +-1 tensors of ``Z_i`` then ``Z_i Z_j``."""
    z = [np.array([1.0, -1.0]).reshape([2 if k == i else 1 for k in range(n)]) *
         np.ones((2,) * n) for i in range(n)]
    return np.stack(z + [z[i] * z[j] for i, j in pairs])


def outputs(circuit, A, noise, pairs):
    """Exact ``<Z_i>`` (and ``<Z_i Z_j>``), ``(n_out, B)``."""
    if circuit.n_qubits == 1 and noise is None and not pairs:
        return sim.z_single(circuit, A)[None]
    p = sim.probs(circuit, A, noise)
    signs = _qubit_signs(circuit.n_qubits, pairs)
    return jnp.tensordot(signs.astype(p.dtype), p, axes=circuit.n_qubits)


def flat_probs(circuit, A, noise):
    """``(2^n, B)`` in Qiskit's bitstring order (qubit 0 least significant)."""
    n = circuit.n_qubits
    if n == 1 and noise is None:
        p1 = 0.5 * (1.0 - sim.z_single(circuit, A))
        return jnp.stack([1.0 - p1, p1])
    p = sim.probs(circuit, A, noise)
    return jnp.transpose(p, tuple(range(n - 1, -1, -1)) + (n,)).reshape(2 ** n, -1)


def check_shot_count(shots) -> int:
    return validate.positive_int(shots, "shots")


def sample(key, p, shots):
    """Counts ``(2^n, B)``: one multinomial draw of ``shots`` per column, as a chain of
    conditional binomials ``k_m ~ Bin(N - sum_{l<m} k_l, p_m / (1 - sum_{l<m} p_l))``."""
    p = jnp.clip(p, 0.0, 1.0)
    left_n = jnp.full(p.shape[1:], float(shots), p.dtype)
    left_p = jnp.ones(p.shape[1:], p.dtype)
    counts = []
    for m in range(p.shape[0] - 1):
        q = jnp.clip(jnp.where(left_p > 0, p[m] / jnp.maximum(left_p, 1e-30), 0.0), 0.0, 1.0)
        k = binomial(jax.random.fold_in(key, m), left_n, q)
        counts.append(k)
        left_n, left_p = left_n - k, left_p - p[m]
    counts.append(left_n)
    return jnp.stack(counts)


def _estimate(circuit, A, noise, pairs, shots, key):
    if shots is None:
        return outputs(circuit, A, noise, pairs)
    counts = sample(key, flat_probs(circuit, A, noise), shots)
    n = circuit.n_qubits
    signs = _qubit_signs(n, pairs)  # (n_out, 2, ..., 2), axes = qubits
    flat = np.transpose(signs, (0,) + tuple(range(n, 0, -1))).reshape(len(signs), -1)
    return jnp.asarray(flat, counts.dtype) @ counts / shots


@partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2, 3))
def shifted(circuit, noise, pairs, shots, A, key):
    """:func:`_estimate` (shots) or :func:`outputs` (``shots=None``) whose VJP in ``A`` is
    the parameter-shift rule, each shifted pair on fresh shots."""
    return _estimate(circuit, A, noise, pairs, shots, key)


def _shifted_fwd(circuit, noise, pairs, shots, A, key):
    return _estimate(circuit, A, noise, pairs, shots, key), (A, key)


def _shifted_bwd(circuit, noise, pairs, shots, res, g):
    A, key = res
    rows = []
    for o in range(A.shape[0]):
        e = jnp.zeros((A.shape[0], 1), A.dtype).at[o].set(SHIFT)
        k = None if key is None else jax.random.fold_in(key, o + 1)
        both = jnp.concatenate([A + e, A - e], axis=1)  # one sampler call per pair
        f = _estimate(circuit, both, noise, pairs, shots, k)
        d = 0.5 * (f[:, :A.shape[1]] - f[:, A.shape[1]:])
        rows.append(jnp.sum(g * d, axis=0))
    g_A = jnp.stack(rows) if rows else jnp.zeros_like(A)
    return g_A, None


shifted.defvjp(_shifted_fwd, _shifted_bwd)


def to_qiskit(circuit, x, w, measure):
    """A bound Qiskit circuit of the primitive ops for one input."""
    from qiskit import QuantumCircuit

    x = np.asarray(x if x is not None else np.zeros(0), float).reshape(-1)
    w = np.asarray(w if w is not None else np.zeros(0), float).reshape(-1)
    if x.shape != (circuit.n_inputs,) or w.shape != (circuit.n_weights,):
        raise ValueError(f"to_qiskit takes one input ({circuit.n_inputs},) and weights "
                         f"({circuit.n_weights},), got {x.shape} and {w.shape}")
    qc = QuantumCircuit(circuit.n_qubits, name=circuit.name)
    for op in circuit.ops:
        a = op.angle
        if a is not None:
            v = {"const": 0.0, "input": x, "weight": w}[a.source]
            value = a.offset + a.coeff * (v if a.source == "const" else v[a.index])
        if op.kind == "fixed":
            getattr(qc, op.gate)(*op.qubits)
        elif op.kind == "rot":
            getattr(qc, "r" + "xyz"[op.axis - 1])(float(value), *op.qubits)
        elif op.kind == "rzz":
            qc.rzz(float(value), *op.qubits)
        else:
            getattr(qc, op.kind)(*op.qubits)
    if measure:
        qc.measure_all()
    return qc


@partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2, 3))
def observed(circuit, noise, pairs, shots, z, A, key):
    """``z`` (an estimate already measured) unchanged; its VJP in ``A`` is
    :func:`shifted`'s parameter-shift rule on fresh shots from ``key``."""
    del A, key
    return z


def _observed_fwd(circuit, noise, pairs, shots, z, A, key):
    return z, (A, key)


def _observed_bwd(circuit, noise, pairs, shots, res, g):
    g_A, _ = _shifted_bwd(circuit, noise, pairs, shots, res, g)
    return None, g_A, None


observed.defvjp(_observed_fwd, _observed_bwd)
