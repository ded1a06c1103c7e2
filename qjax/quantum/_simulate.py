"""Simulators of a :class:`qjax.quantum.circuits.Circuit` from its ops' half-angle sines
and cosines (:func:`_half_sincos` of an angle array ``A (P, B)``: one row per variable
angle, the ops whose angle reads an input or a weight, in op order, the batch ``B`` last).
Private: :class:`~qjax.quantum.circuits.Circuit` is the interface.

* :func:`z_single`: one qubit, the product of unit quaternions (closed form).
* :func:`ideal_probs`: the outcome probabilities of an ideal circuit, from its amplitudes
  as a list of batch arrays (:func:`amplitudes`): the exact outputs.
* :func:`statevector_probs`: the same from a statevector tensor ``(2,) * n + (B,)``: what
  the shot estimates sample from.
* :func:`density_step`: one op on a density matrix ``(2,) * 2n + (B,)``, for
  :func:`qjax.quantum.device_noise.noisy_probs` (channels after each native gate, then the
  readout confusion).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from qjax.quantum._stored import kept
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


def _per_op(circuit, variable):
    """Per op: None (no angle), ``(sin(a/2), cos(a/2))`` as floats for a constant angle, or
    the next item of ``variable`` (an iterator over the variable angles' pairs)."""
    out = []
    for op in circuit.ops:
        if op.angle is None:
            out.append(None)
        elif op.angle.source == "const":
            a = 0.5 * op.angle.offset
            out.append((math.sin(a), math.cos(a)))
        else:
            out.append(next(variable))
    return out


def _half_sincos(circuit, A):
    """Per op: ``(sin(a/2), cos(a/2))`` (floats for constant angles, ``(B,)`` arrays else),
    from the angle array ``A (P, B)`` by :func:`~qjax.quantum.circuit.sincos`."""
    s_all, c_all = sincos(0.5 * A) if A.shape[0] else (None, None)
    return _per_op(circuit, ((s_all[r], c_all[r]) for r in range(A.shape[0])))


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


def z_single(circuit, sc):
    """<Z> of a one-qubit circuit from its ops' half-angle sines ``sc`` (a ``(B,)`` array,
    or a float if no angle is variable): ``w^2 + z^2 - x^2 - y^2`` of the gates' quaternion
    product (constant gates fold into Python floats at trace time)."""
    q = (1.0, 0.0, 0.0, 0.0)
    for op, t in zip(circuit.ops, sc):
        q = _qmul(_op_quaternion(op, t), q)
    w, x, y, z = q
    return _s(_m(w, w), _m(z, z), _neg(_m(x, x)), _neg(_m(y, y)))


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


# ---------------------------------------------------------------- ideal statevector
# The ideal state is a list of its 2^n amplitudes, amplitude k = sum_i b_i 2^i (Qiskit's
# order), each a pair (real, imaginary) of ``(B,)`` arrays or Python floats (0.0 where it
# is zero at trace time, as in the quaternion helpers above). Every gate is then
# elementwise arithmetic on whole amplitudes, read at the same batch index, so XLA runs
# the circuit as fused loops over the batch without recomputing any gate: the state of one
# batch element stays in registers instead of one pass over memory per gate.


def _cmul(a, b):
    (ar, ai), (br, bi) = a, b
    return _s(_m(ar, br), _neg(_m(ai, bi))), _s(_m(ar, bi), _m(ai, br))


def _cadd(a, b):
    return _s(a[0], b[0]), _s(a[1], b[1])


def _is_zero(t):
    return isinstance(t, float) and t == 0.0


def _is_z_rotation(quat):
    """Whether a quaternion is statically a Z rotation: it commutes with CZ, RZZ and a
    measurement in Z."""
    return _is_zero(quat[1]) and _is_zero(quat[2])


def _gate_1q(amps, q, quat):
    """``w I - i (x X + y Y + z Z)`` on qubit ``q``."""
    w, x, y, z = quat
    u00, u01, u10, u11 = (w, _neg(z)), (_neg(y), _neg(x)), (y, _neg(x)), (w, z)
    out, bit = list(amps), 1 << q
    for k in range(len(amps)):
        if not k & bit:
            a, b = amps[k], amps[k | bit]
            out[k] = _cadd(_cmul(u00, a), _cmul(u01, b))
            out[k | bit] = _cadd(_cmul(u10, a), _cmul(u11, b))
    return out


def _gate_2q(amps, op, sc):
    ba, bb = (1 << q for q in op.qubits)
    if op.kind == "cx":  # flip the target where the control bit is 1
        return [amps[k ^ bb] if k & ba else amps[k] for k in range(len(amps))]
    if op.kind == "cz":
        return [(_neg(a[0]), _neg(a[1])) if (k & ba and k & bb) else a
                for k, a in enumerate(amps)]
    s, c = sc  # rzz: exp(-i a Z Z / 2) = cos(a/2) - i sin(a/2) z_a z_b
    return [_cmul((c, _neg(s) if bool(k & ba) == bool(k & bb) else s), a)
            for k, a in enumerate(amps)]


#: Largest expression tree (in merged single-qubit gates, per amplitude) :func:`amplitudes`
#: lets grow before it stores the list (:func:`_stored_amplitudes`). XLA fuses the list
#: into kernels that recompute, per batch element, every value they read instead of
#: keeping it; once rotations and entanglers alternate, each amplitude reads all earlier
#: ones, and that work grows exponentially with the depth: ``skolik:2`` and ``skolik:3``
#: (trees of 255 and 4095) ran 100-1000x slower than stored (docs/circuits.md). Shallow
#: circuits (the random 2-qubit ones of ``python -m benchmarks.circuit_import_speed``:
#: 15-31) never store, and their single fused loop stays fastest.
STORE_TREE_SIZE = 64


def _stored_amplitudes(amps):
    """The amplitude list with its arrays stored (:func:`~qjax.quantum._stored.kept`): the
    gates after it read them from memory instead of recomputing them."""
    at = [(k, j) for k, a in enumerate(amps) for j in (0, 1) if not isinstance(a[j], float)]
    if not at:
        return amps
    values = kept([amps[k][j] for k, j in at])
    out = [list(a) for a in amps]
    for (k, j), v in zip(at, values):
        out[k][j] = v
    return [tuple(a) for a in out]


def amplitudes(circuit, sc):
    """The final state of an ideal circuit from ``|0...0>`` as its amplitude list (above),
    from its ops' half-angle sines ``sc`` (:func:`_half_sincos`).

    Runs of single-qubit gates on a qubit are merged into one quaternion (a product per
    batch element where an angle is variable, folded at trace time where none is) and
    applied when a two-qubit gate needs that qubit or at the end; pending Z rotations pass
    CZ and RZZ (both diagonal), and those left at the end are dropped (they change phases,
    not probabilities): the amplitudes are exact up to those final phases. The list is
    stored before a merged rotation would grow an amplitude's expression tree beyond
    :data:`STORE_TREE_SIZE`."""
    n = circuit.n_qubits
    amps = [(0.0, 0.0)] * (2 ** n)
    amps[0] = (1.0, 0.0)
    pending = [None] * n
    # per amplitude: its expression tree's size since the list was last stored
    size = [0] * (2 ** n)

    def flush(amps, q):
        nonlocal size
        quat, pending[q] = pending[q], None
        if quat is None:
            return amps
        bit = 1 << q
        grown = [size[k] + size[k ^ bit] + 1 for k in range(2 ** n)]
        if max(grown) > STORE_TREE_SIZE:
            amps = _stored_amplitudes(amps)
            grown = [1] * (2 ** n)
        size = grown
        return _gate_1q(amps, q, quat)

    for op, t in zip(circuit.ops, sc):
        if len(op.qubits) == 1:
            q, g = op.qubits[0], _op_quaternion(op, t)
            pending[q] = g if pending[q] is None else _qmul(g, pending[q])
            continue
        for q in op.qubits:
            if not (op.kind in ("cz", "rzz") and pending[q] is not None
                    and _is_z_rotation(pending[q])):
                amps = flush(amps, q)
        amps = _gate_2q(amps, op, t)
        if op.kind == "cx":
            ba, bb = (1 << q for q in op.qubits)
            size = [size[k ^ bb] if k & ba else size[k] for k in range(2 ** n)]
    for q in range(n):
        if pending[q] is not None and not _is_z_rotation(pending[q]):
            amps = flush(amps, q)
    return amps


def ideal_probs(circuit, sc):
    """``P(k)`` of an ideal circuit as a list over bitstrings k (Qiskit's order), each a
    ``(B,)`` array or a Python float (0.0 where the amplitude is zero at trace time)."""
    return [_s(_m(re, re), _m(im, im)) for re, im in amplitudes(circuit, sc)]


def statevector_probs(circuit, A):
    """P(outcome) of an ideal circuit as ``(2,) * n + (B,)`` (axis i = qubit i), from a
    complex statevector ``(2,) * n + (B,)`` rewritten once per gate (one kernel each).

    What the shot estimates sample from: kernels that read a row of these probabilities
    (the sampler's) cannot pull the simulation in and recompute it, as they would with the
    fused amplitude list (measured: the 1024-shot skolik:2 weight gradient about 10x slower)."""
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
    return jnp.real(psi) ** 2 + jnp.imag(psi) ** 2


def density_step(rho, op, sc, n):
    """``U rho U^dagger`` for one op on ``rho (2,) * 2n + (B,)``."""
    if len(op.qubits) == 1:
        u = _u2(op, sc)
        rho = _apply1(rho, op.qubits[0], u)
        return _apply1(rho, op.qubits[0] + n, u, conj=True)
    return _apply2(_apply2(rho, op, sc, n, 0), op, sc, n, 1)
