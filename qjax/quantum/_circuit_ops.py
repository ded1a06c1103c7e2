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
from jax.custom_derivatives import SymbolicZero

from qjax import validate
from qjax.quantum import _simulate as sim
from qjax.quantum._stored import stored
from qjax.quantum.circuit import sincos
from qjax.quantum.circuits import Angle, Op
from qjax.quantum.device_noise import noisy_probs
from qjax.quantum.sampling import binomial

SHIFT = math.pi / 2


def _inputs(circuit, x, w):
    """``(x (B, n_inputs), w, batch shape)``, checked."""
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
    return x.reshape((math.prod(batch), circuit.n_inputs)), w, batch


def _variable(circuit):
    return [op.angle for op in circuit.ops
            if op.angle is not None and op.angle.source != "const"]


def _angle_rows(circuit, xf, w):
    """The variable angles ``offset + coeff * v`` (op order): a ``(B,)`` row for an input's,
    a scalar for a weight's."""
    return [a.offset + a.coeff * (xf[:, a.index] if a.source == "input" else w[a.index])
            for a in _variable(circuit)]


def _angle_array(circuit, xf, w):
    """``A (P, B)``: the variable angles, one row per op."""
    size = xf.shape[0]
    rows = [jnp.broadcast_to(r, (size,)) for r in _angle_rows(circuit, xf, w)]
    return jnp.stack(rows) if rows else jnp.zeros((0, size), w.dtype)


def angles(circuit, x, w):
    """``(A (P, B), batch shape)`` from inputs ``x (..., n_inputs)`` and ``w (n_weights,)``."""
    xf, w, batch = _inputs(circuit, x, w)
    return _angle_array(circuit, xf, w), batch


def _rows(values, size, dtype, axis=0):
    """Stack a list of ``(B,)`` arrays and Python floats: ``(len, B)`` (``axis=1``:
    ``(B, len)``)."""
    return jnp.stack([jnp.broadcast_to(jnp.asarray(v, dtype), (size,)) for v in values],
                     axis=axis)


def to_batch(out, batch):
    """``(k, B)`` -> ``batch + (k,)``."""
    return out.T.reshape(batch + (out.shape[0],))


def _qubit_signs(n, pairs):
    """``(n_out, 2,)*n`` +-1 tensors of ``Z_i`` then ``Z_i Z_j``."""
    z = [np.array([1.0, -1.0]).reshape([2 if k == i else 1 for k in range(n)]) *
         np.ones((2,) * n) for i in range(n)]
    return np.stack(z + [z[i] * z[j] for i, j in pairs])


def _ideal_outputs(circuit, sc, pairs, size, dtype):
    """Exact ``<Z_i>`` (and ``<Z_i Z_j>``) of the ideal circuit, ``(B, n_out)``, from its
    ops' half-angle sines ``sc``."""
    n = circuit.n_qubits
    if n == 1 and not pairs:
        return _rows([sim.z_single(circuit, sc)], size, dtype).reshape(size, 1)
    signs = _qubit_signs(n, pairs).reshape(-1, 2 ** n, order="F")  # (n_out, k)
    p = _rows(sim.ideal_probs(circuit, sc), size, dtype, axis=1)  # (B, k)
    return p @ jnp.asarray(signs.T, dtype)


def outputs(circuit, A, noise, pairs):
    """Exact ``<Z_i>`` (and ``<Z_i Z_j>``), ``(n_out, B)``."""
    if noise is None:
        return _ideal_outputs(circuit, sim._half_sincos(circuit, A), pairs, A.shape[1],
                              A.dtype).T
    return _expect(circuit, noisy_probs(circuit, A, noise), pairs)


def _expect(circuit, p, pairs):
    """``<Z_i>`` (and ``<Z_i Z_j>``), ``(n_out, B)``, of probabilities ``(2,) * n + (B,)``."""
    signs = _qubit_signs(circuit.n_qubits, pairs)
    return jnp.tensordot(signs.astype(p.dtype), p, axes=circuit.n_qubits)


def exact(circuit, x, w, noise, pairs):
    """:meth:`Circuit.expval`'s outputs ``batch + (n_out,)``."""
    if noise is not None:
        A, batch = angles(circuit, x, w)
        return to_batch(outputs(circuit, A, noise, pairs), batch)
    xf, w, batch = _inputs(circuit, x, w)
    if circuit.n_qubits == 1 and not pairs:
        out = _fused(circuit, pairs, xf, w)  # the closed form: autodiff stays small
    else:
        out = _fused_with_tensor_vjp(circuit, pairs, xf, w)
    return out.reshape(batch + (out.shape[-1],))


#: the most qubits whose exact path fuses the angles' sines into the gates (see _fused);
#: measured with benchmarks/circuit_import_speed.py
FUSE_MAX_QUBITS = 2
#: Smallest angle row whose large angles :func:`_fused` reduces in integers
#: (``sincos(huge="integers")``; below: XLA's sin/cos). A batch evaluated at once is one
#: vectorised kernel, where the integer reduction costs less (2-qubit random circuit at
#: batch 1e4: 0.22 ms against 0.35 ms, benchmarks/circuit_import_speed.py); the trainers'
#: per-agent arrays under vmap (1 to 50 angles) are not, and there it made a skolik:2
#: hybrid_exact episode 5x slower.
INTEGER_REDUCTION_FROM = 1024


def _fused(circuit, pairs, xf, w):
    """The ideal outputs ``(B, n_out)`` from ``(x (B, n_inputs), w)`` by the amplitude list.

    The sines of a weight's angle are taken once (not per batch element); the large
    angles of a row of :data:`INTEGER_REDUCTION_FROM` or more reduce in integers. Beyond
    :data:`FUSE_MAX_QUBITS` the sines are stored once (:func:`~qjax.quantum._stored.stored`, a
    loop that runs twice only on a NaN weight): fused into the gates' kernels, XLA would
    recompute them in each kernel it splits the longer circuit into (4 qubits: 10x
    slower). Up to ``FUSE_MAX_QUBITS`` the loop costs more than it saves (1 and 2 qubits:
    2x slower)."""
    def sines():
        return [sincos(0.5 * r, huge="integers" if r.size >= INTEGER_REDUCTION_FROM else "xla")
                for r in _angle_rows(circuit, xf, w)]

    if circuit.n_qubits <= FUSE_MAX_QUBITS:
        sc = sines()
    else:
        sc = stored(sines, jnp.any(jnp.isnan(w)))
    sc = sim._per_op(circuit, iter(sc))
    return _ideal_outputs(circuit, sc, pairs, xf.shape[0], w.dtype)


def _tensor_outputs(circuit, pairs, xf, w):
    """:func:`_fused`'s outputs by the per-gate statevector tensor (what its VJP runs)."""
    return _expect(circuit, sim.statevector_probs(circuit, _angle_array(circuit, xf, w)),
                   pairs).T


@partial(jax.custom_vjp, nondiff_argnums=(0, 1))
def _fused_with_tensor_vjp(circuit, pairs, xf, w):
    """:func:`_fused`, whose VJP is autodiff of :func:`_tensor_outputs` (the same function):
    XLA compiles the reverse pass of the amplitude list's program, 2^n arrays per gate,
    far slower than the tensor's (skolik:3's weight gradient: 66 s against 8 s)."""
    return _fused(circuit, pairs, xf, w)


def _fused_fwd(circuit, pairs, xf, w):
    return _fused(circuit, pairs, xf, w), (xf, w)


def _fused_bwd(circuit, pairs, res, g):
    _, vjp = jax.vjp(partial(_tensor_outputs, circuit, pairs), *res)
    return vjp(g)


_fused_with_tensor_vjp.defvjp(_fused_fwd, _fused_bwd)


def flat_probs(circuit, A, noise):
    """``(2^n, B)`` in Qiskit's bitstring order (qubit 0 least significant)."""
    n = circuit.n_qubits
    if n == 1 and noise is None:
        p1 = 0.5 * (1.0 - sim.z_single(circuit, sim._half_sincos(circuit, A)))
        return _rows([1.0 - p1, p1], A.shape[1], A.dtype)
    p = sim.statevector_probs(circuit, A) if noise is None else noisy_probs(circuit, A, noise)
    return jnp.transpose(p, tuple(range(n - 1, -1, -1)) + (n,)).reshape(2 ** n, -1)


def check_shot_count(shots) -> int:
    return validate.positive_int(shots, "shots")


def sample(key, p, shots):
    """Counts ``(2^n, B)``: one multinomial draw of ``shots`` per column, as a chain of
    conditional binomials ``k_m ~ Bin(N - sum_{l<m} k_l, p_m / (1 - sum_{l<m} p_l))``."""
    p = jnp.clip(p, 0.0, 1.0)
    left_n = jnp.broadcast_to(jnp.asarray(shots, p.dtype), p.shape[1:])
    left_p = jnp.ones(p.shape[1:], p.dtype)
    counts = []
    for m in range(p.shape[0] - 1):
        q = jnp.clip(jnp.where(left_p > 0, p[m] / jnp.maximum(left_p, 1e-30), 0.0), 0.0, 1.0)
        k = binomial(jax.random.fold_in(key, m), left_n, q)
        counts.append(k)
        left_n, left_p = left_n - k, left_p - p[m]
    counts.append(left_n)
    return jnp.stack(counts)


def readout_estimate(circuit, key, x, w, shots, noise, mitigate):
    """``<Z_i>`` ``(..., n_qubits)`` for inference: exact (``shots=None``) or from the
    counts of one multinomial draw of ``shots`` (an int or a traced integer array), with
    the per-qubit readout confusion of ``noise`` inverted where ``mitigate`` (a bool or a
    traced bool): ``z = (z_read - (e1 - e0)) / (1 - e0 - e1)``. No gradient rule."""
    A, batch = angles(circuit, x, w)
    n = circuit.n_qubits
    signs = _qubit_signs(n, ())
    flat = np.transpose(signs, (0,) + tuple(range(n, 0, -1))).reshape(n, -1)
    p = flat_probs(circuit, A, noise)
    if shots is None:
        z = jnp.asarray(flat, p.dtype) @ p
    else:
        z = jnp.asarray(flat, p.dtype) @ sample(key, p, shots) / jnp.asarray(shots, p.dtype)
    if noise is not None and not (isinstance(mitigate, bool) and not mitigate):
        e0 = np.asarray(noise.p1_given_0)[:, None]
        e1 = np.asarray(noise.p0_given_1)[:, None]
        z = jnp.where(mitigate, (z - (e1 - e0)) / (1.0 - e0 - e1), z)
    return to_batch(z, batch)


def _estimate(circuit, A, noise, pairs, shots, key):
    if shots is None:
        return outputs(circuit, A, noise, pairs)
    counts = sample(key, flat_probs(circuit, A, noise), shots)
    n = circuit.n_qubits
    signs = _qubit_signs(n, pairs)  # (n_out, 2, ..., 2), axes = qubits
    flat = np.transpose(signs, (0,) + tuple(range(n, 0, -1))).reshape(len(signs), -1)
    return jnp.asarray(flat, counts.dtype) @ counts / shots


@partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2, 3))
def shifted(circuit, noise, pairs, shots, A, key, xf):
    """:func:`_estimate` (shots) or :func:`outputs` (``shots=None``) whose VJP in ``A`` is
    the parameter-shift rule, each shifted pair on fresh shots. ``xf``: the inputs ``A``'s
    input rows were made from; when they carry no derivative (a feature map without
    trainable parameters), the rule shifts only the weights' angles."""
    del xf
    return _estimate(circuit, A, noise, pairs, shots, key)


def shot_estimate(circuit, key, x, w, shots, noise, pairs):
    """:meth:`Circuit.shot_expval`'s outputs ``batch + (n_out,)``: :func:`shifted` of the
    angles of ``x`` and ``w``."""
    xf, w, batch = _inputs(circuit, x, w)
    A = _angle_array(circuit, xf, w)
    return to_batch(shifted(circuit, noise, pairs, shots, A, key, xf), batch)


def shifted_rows(circuit, inputs_perturbed: bool) -> np.ndarray:
    """The rows of ``A`` the parameter-shift rule shifts: every variable angle's, or only
    the weights' when the inputs carry no derivative."""
    if inputs_perturbed:
        return np.arange(len(_variable(circuit)))
    return np.array([o for o, a in enumerate(_variable(circuit)) if a.source != "input"],
                    dtype=np.int32)


def _value(primal):
    """A ``custom_vjp`` argument's value (``symbolic_zeros``: a ``CustomVJPPrimal``, or None
    for an empty pytree such as ``key=None``)."""
    return primal if primal is None else primal.value


def _shifted_fwd(circuit, noise, pairs, shots, A, key, xf):
    A, key = _value(A), _value(key)
    rows = shifted_rows(circuit, xf.perturbed)
    return _estimate(circuit, A, noise, pairs, shots, key), (A, key, jnp.asarray(rows))


def _shift_cotangent(circuit, noise, pairs, shots, A, key, rows, g):
    """The parameter-shift cotangent of ``A (P, B)`` for output cotangent ``g``; only the
    ``rows`` angles are shifted (the others' rows are zero)."""
    P, B = A.shape
    if P == 0 or rows.shape[0] == 0 or isinstance(g, SymbolicZero):
        return jnp.zeros_like(A)

    def pair(o):  # angle o shifted by +-pi/2: one sampler call for both, on key o + 1
        e = jnp.where(jnp.arange(P)[:, None] == o, jnp.asarray(SHIFT, A.dtype),
                      jnp.zeros((), A.dtype))
        k = None if key is None else jax.random.fold_in(key, o + 1)
        f = _estimate(circuit, jnp.concatenate([A + e, A - e], axis=1), noise, pairs, shots, k)
        return jnp.sum(g * (0.5 * (f[:, :B] - f[:, B:])), axis=0)

    # one loop body for all pairs (a program whose size does not grow with P)
    if rows.shape[0] == P:
        return jax.lax.map(pair, jnp.arange(P))
    return jnp.zeros_like(A).at[rows].set(jax.lax.map(pair, rows))


def _shifted_bwd(circuit, noise, pairs, shots, res, g):
    A, key, rows = res
    return _shift_cotangent(circuit, noise, pairs, shots, A, key, rows, g), None, None


shifted.defvjp(_shifted_fwd, _shifted_bwd, symbolic_zeros=True)


def _bound_angle(a, x, w):
    v = {"const": 0.0, "input": x, "weight": w}[a.source]
    return a.offset + a.coeff * (v if a.source == "const" else v[a.index])


def _one_qubit_matrix(op, value):
    q = sim.FIXED_Q[op.gate] if op.kind == "fixed" else None
    if q is None:
        s, c = math.sin(value / 2), math.cos(value / 2)
        q = [c, 0.0, 0.0, 0.0]
        q[op.axis] = s
    w, x, y, z = q
    return np.array([[w - 1j * z, -1j * x - y], [-1j * x + y, w + 1j * z]])


def _native_1q(qc, op, value):
    """One single-qubit op as ``r`` gates: Rx/Ry directly, else Qiskit's RR decomposition."""
    if op.kind == "rot" and op.axis in (1, 2):
        qc.r(float(value), 0.0 if op.axis == 1 else math.pi / 2, op.qubits[0])
        return
    from qiskit.synthesis import OneQubitEulerDecomposer

    sub = OneQubitEulerDecomposer("RR")(_one_qubit_matrix(op, value))
    qc.compose(sub, qubits=list(op.qubits), inplace=True)


def to_qiskit(circuit, x, w, measure, native=False):
    """A bound Qiskit circuit of the primitive ops for one input (IQM natives if asked)."""
    from qiskit import QuantumCircuit

    x = np.asarray(x if x is not None else np.zeros(0), float).reshape(-1)
    w = np.asarray(w if w is not None else np.zeros(0), float).reshape(-1)
    if x.shape != (circuit.n_inputs,) or w.shape != (circuit.n_weights,):
        raise ValueError(f"to_qiskit takes one input ({circuit.n_inputs},) and weights "
                         f"({circuit.n_weights},), got {x.shape} and {w.shape}")
    qc = QuantumCircuit(circuit.n_qubits, name=circuit.name)
    for op in circuit.ops:
        value = None if op.angle is None else _bound_angle(op.angle, x, w)
        if native and op.kind in ("fixed", "rot"):
            _native_1q(qc, op, value)
        elif native and op.kind == "rzz":
            raise ValueError("to_qiskit(native=True): rzz has no native form here")
        elif native and op.kind == "cx":
            c, t = op.qubits
            hop = Op("fixed", (t,), "h")
            _native_1q(qc, hop, None)
            qc.cz(c, t)
            _native_1q(qc, hop, None)
        elif op.kind == "fixed":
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


# ------------------------------------------------------------------ native lowering
_CONST = {"pi": Angle("const", 0, 0.0, math.pi), "-pi/2": Angle("const", 0, 0.0, -math.pi / 2),
          "pi/2": Angle("const", 0, 0.0, math.pi / 2)}
#: fixed gates as (axis, angle) rotations in time order; axis 3 = virtual Z
_FIXED_NATIVE = {"h": ((2, -math.pi / 2), (3, math.pi)), "x": ((1, math.pi),),
                 "y": ((2, math.pi),), "z": ((3, math.pi),), "s": ((3, math.pi / 2),),
                 "sdg": ((3, -math.pi / 2),), "t": ((3, math.pi / 4),),
                 "tdg": ((3, -math.pi / 4),), "sx": ((1, math.pi / 2),),
                 "sxdg": ((1, -math.pi / 2),)}


def _prx_or_z(q, axis, angle):
    if axis == 3:
        return Op("rot", (q,), "rz", 3, angle)
    return Op("rot", (q,), "r", axis, angle, native_end="prx")


def _native_h(q):
    return [_prx_or_z(q, a, Angle("const", 0, 0.0, v)) for a, v in _FIXED_NATIVE["h"]]


def _native_cz(a, b, couplers):
    if couplers is None or tuple(sorted((a, b))) in couplers:
        return [Op("cz", (a, b), "cz", native_end="cz")]
    nbrs = {q for pair in couplers for q in pair}
    common = [c for c in sorted(nbrs) if tuple(sorted((a, c))) in couplers
              and tuple(sorted((b, c))) in couplers]
    if not common:
        raise ValueError(f"cz on circuit qubits {(a, b)}: not coupled and no qubit is "
                         f"coupled to both (couplers {sorted(couplers)})")
    c = common[0]

    def cnot(ctl, tgt):
        return _native_h(tgt) + [Op("cz", (ctl, tgt), "cz", native_end="cz")] + _native_h(tgt)

    swap = cnot(a, c) + cnot(c, a) + cnot(a, c)
    return swap + [Op("cz", (c, b), "cz", native_end="cz")] + swap


def to_native(circuit, couplers):
    """:meth:`Circuit.to_native`."""
    import dataclasses

    couplers = None if couplers is None else {tuple(sorted(p)) for p in couplers}
    ops = []
    for op in circuit.ops:
        q = op.qubits[0]
        if op.kind == "fixed":
            ops += [_prx_or_z(q, a, Angle("const", 0, 0.0, v)) for a, v in _FIXED_NATIVE[op.gate]]
        elif op.kind == "rot" and op.gate == "r":
            ops.append(op)  # already a PRX primitive (three rotations, the last one noisy)
        elif op.kind == "rot":
            ops.append(_prx_or_z(q, op.axis, op.angle))
        elif op.kind == "cz":
            ops += _native_cz(*op.qubits, couplers)
        elif op.kind == "cx":
            t = op.qubits[1]
            ops += _native_h(t) + _native_cz(*op.qubits, couplers) + _native_h(t)
        else:
            raise ValueError(f"to_native: {op.gate} has no native form here")
    return dataclasses.replace(circuit, ops=tuple(ops))
@partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2, 3))
def observed(circuit, noise, pairs, shots, z, A, key, xf):
    """``z`` (an estimate already measured) unchanged; its VJP in ``A`` is
    :func:`shifted`'s parameter-shift rule on fresh shots from ``key`` (``xf`` as there)."""
    del A, key, xf
    return z


def observed_estimate(circuit, z, key, x, w, shots, noise, pairs):
    """:meth:`Circuit.observed_shot_expval`'s outputs: ``z`` (``batch + (n_out,)``, checked)
    through :func:`observed` with the angles of ``x`` and ``w``."""
    xf, w, batch = _inputs(circuit, x, w)
    A = _angle_array(circuit, xf, w)
    n_out = circuit.n_qubits + len(pairs)
    z = jax.lax.stop_gradient(z)
    if z.shape != batch + (n_out,):
        raise ValueError(f"z has shape {z.shape}, the outputs are {batch + (n_out,)}")
    flat = z.reshape((-1, n_out)).T
    return to_batch(observed(circuit, noise, pairs, shots, flat, A, key, xf), batch)


def _observed_fwd(circuit, noise, pairs, shots, z, A, key, xf):
    rows = shifted_rows(circuit, xf.perturbed)
    return _value(z), (_value(A), _value(key), jnp.asarray(rows))


def _observed_bwd(circuit, noise, pairs, shots, res, g):
    A, key, rows = res
    return None, _shift_cotangent(circuit, noise, pairs, shots, A, key, rows, g), None, None


observed.defvjp(_observed_fwd, _observed_bwd, symbolic_zeros=True)
