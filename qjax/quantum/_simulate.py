"""Simulators of a :class:`qjax.quantum.circuits.Circuit` on an angle array ``A (P, B)``:
one row per variable angle (the ops whose angle reads an input or a weight, in op order),
the batch ``B`` last. Private: :class:`~qjax.quantum.circuits.Circuit` is the interface.

* :func:`z_single`: one qubit, the product of unit quaternions (closed form).
* :func:`probs`: outcome probabilities ``(2,) * n + (B,)`` (axis i = qubit i) from the
  statevector, or from the density matrix with :class:`~qjax.quantum.device_noise.DeviceNoise`
  (channels after each native gate, then the readout confusion).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from qjax.quantum.circuit import sincos

_S2 = 2 ** -0.5
#: Fixed single-qubit gates as unit quaternions (w, x, y, z) of ``w I - i (x X + y Y + z Z)``
#: (each equal to Qiskit's gate up to a global phase).
FIXED_Q = {
    "h": (0.0, _S2, 0.0, _S2),
    "x": (0.0, 1.0, 0.0, 0.0),
    "y": (0.0, 0.0, 1.0, 0.0),
    "z": (0.0, 0.0, 0.0, 1.0),
    "s": (_S2, 0.0, 0.0, _S2),
    "sdg": (_S2, 0.0, 0.0, -_S2),
    "t": (math.cos(math.pi / 8), 0.0, 0.0, math.sin(math.pi / 8)),
    "tdg": (math.cos(math.pi / 8), 0.0, 0.0, -math.sin(math.pi / 8)),
    "sx": (_S2, _S2, 0.0, 0.0),
    "sxdg": (_S2, -_S2, 0.0, 0.0),
}


def _half_sincos(circuit, A):
    """Per op: ``(sin(a/2), cos(a/2))`` (floats for constant angles, ``(B,)`` arrays else)."""
    out, row = [], 0
    s_all, c_all = sincos(0.5 * A) if A.shape[0] else (None, None)
    for op in circuit.ops:
        if op.angle is None:
            out.append(None)
        elif op.angle.source == "const":
            a = 0.5 * op.angle.offset
            out.append((math.sin(a), math.cos(a)))
        else:
            out.append((s_all[row], c_all[row]))
            row += 1
    return out


# ---------------------------------------------------------------- single qubit (quaternions)
def _m(a, b):
    if isinstance(a, float) and a == 0.0 or isinstance(b, float) and b == 0.0:
        return 0.0
    return a * b


def _s(*terms):
    out = 0.0
    for t in terms:
        if not (isinstance(t, float) and t == 0.0):
            out = t if isinstance(out, float) and out == 0.0 else out + t
    return out


def _qmul(g, q):
    """Hamilton product ``g q`` of quaternions ``(w, x, y, z)``: the gate g after q."""
    w1, x1, y1, z1 = g
    w2, x2, y2, z2 = q
    return (_s(_m(w1, w2), _neg(_m(x1, x2)), _neg(_m(y1, y2)), _neg(_m(z1, z2))),
            _s(_m(w1, x2), _m(x1, w2), _m(y1, z2), _neg(_m(z1, y2))),
            _s(_m(w1, y2), _m(y1, w2), _m(z1, x2), _neg(_m(x1, z2))),
            _s(_m(w1, z2), _m(z1, w2), _m(x1, y2), _neg(_m(y1, x2))))


def _neg(t):
    return -t if not (isinstance(t, float) and t == 0.0) else 0.0


def _op_quaternion(op, sc):
    if op.kind == "fixed":
        return FIXED_Q[op.gate]
    s, c = sc
    q = [c, 0.0, 0.0, 0.0]
    q[op.axis] = s
    return tuple(q)


def z_single(circuit, A):
    """<Z> of a one-qubit circuit, shape ``(B,)``: ``w^2 + z^2 - x^2 - y^2`` of the gates'
    quaternion product (constant gates fold into Python floats at trace time)."""
    q = (1.0, 0.0, 0.0, 0.0)
    for op, sc in zip(circuit.ops, _half_sincos(circuit, A)):
        q = _qmul(_op_quaternion(op, sc), q)
    w, x, y, z = q
    z_val = _s(_m(w, w), _m(z, z), _neg(_m(x, x)), _neg(_m(y, y)))
    return jnp.broadcast_to(jnp.asarray(z_val, A.dtype), A.shape[1:])


# ---------------------------------------------------------------- state / density tensors
def _u2(op, sc):
    """2x2 entries ``(u00, u01, u10, u11)`` of ``w I - i (x X + y Y + z Z)``."""
    w, x, y, z = _op_quaternion(op, sc)
    return (w - 1j * z, -1j * x - y, -1j * x + y, w + 1j * z)


def _sl(ndim, axis, i):
    idx = [slice(None)] * ndim
    idx[axis] = i
    return tuple(idx)


def _apply1(t, axis, u, conj=False):
    u00, u01, u10, u11 = (v.conjugate() if isinstance(v, (float, complex)) else jnp.conj(v)
                          for v in u) if conj else u
    a, b = t[_sl(t.ndim, axis, 0)], t[_sl(t.ndim, axis, 1)]
    return jnp.stack([u00 * a + u01 * b, u10 * a + u11 * b], axis=axis)


def _zz_sign(ndim, a, b):
    """``z_a z_b`` (+-1) as a tensor of ``ndim`` axes (qubit axes a and b of size 2)."""
    za = np.array([1.0, -1.0]).reshape([2 if i == a else 1 for i in range(ndim)])
    zb = np.array([1.0, -1.0]).reshape([2 if i == b else 1 for i in range(ndim)])
    return za * zb


def _cz_sign(ndim, a, b):
    sign = np.ones([2 if i in (a, b) else 1 for i in range(ndim)])
    idx = [slice(None)] * ndim
    idx[a], idx[b] = 1, 1
    sign[tuple(idx)] = -1.0
    return sign


def _apply2(t, op, sc, n, side):
    """The two-qubit op on the row (``side=0``) or column (``side=1``, conjugated) axes of
    ``t`` (one trailing batch axis)."""
    a, b = (q + side * n for q in op.qubits)
    if op.kind == "cx":
        rest = t[_sl(t.ndim, a, 1)]
        flipped = jnp.flip(rest, axis=b - (b > a))
        return jnp.stack([t[_sl(t.ndim, a, 0)], flipped], axis=a)
    if op.kind == "cz":
        return t * _cz_sign(t.ndim, a, b)
    s, c = sc  # rzz: exp(-i a Z Z / 2) = cos(a/2) - i sin(a/2) Z Z
    return t * (c - (1j if side == 0 else -1j) * s * _zz_sign(t.ndim, a, b))


def _statevector(circuit, A):
    n, batch = circuit.n_qubits, A.shape[1:]
    cdt = jnp.result_type(A.dtype, jnp.complex64)
    psi = jnp.zeros((2,) * n + batch, cdt).at[(0,) * n].set(1.0)
    for op, sc in zip(circuit.ops, _half_sincos(circuit, A)):
        if len(op.qubits) == 1:
            psi = _apply1(psi, op.qubits[0], _u2(op, sc))
        else:
            psi = _apply2(psi, op, sc, n, 0)
        # one kernel per gate: XLA would otherwise fuse the whole chain and recompute each
        # gate's output once per slice that reads it (2x per gate)
        psi = jax.lax.optimization_barrier(psi)
    return psi


def probs(circuit, A, noise=None):
    """P(outcome) as ``(2,) * n + (B,)`` (axis i = qubit i), float."""
    if noise is None:
        psi = _statevector(circuit, A)
        return jnp.real(psi) ** 2 + jnp.imag(psi) ** 2
    from qjax.quantum.device_noise import noisy_probs

    return noisy_probs(circuit, A, noise)


def density_step(rho, op, sc, n):
    """``U rho U^dagger`` for one op on ``rho (2,) * 2n + (B,)``."""
    if len(op.qubits) == 1:
        u = _u2(op, sc)
        rho = _apply1(rho, op.qubits[0], u)
        return _apply1(rho, op.qubits[0] + n, u, conj=True)
    return _apply2(_apply2(rho, op, sc, n, 0), op, sc, n, 1)
