"""Circuits as data: a few-qubit parametrised circuit imported from Qiskit, simulated in JAX.

:func:`from_qiskit` reads a ``qiskit.QuantumCircuit`` whose angles are numbers, Parameters
or expressions linear in one parameter (``2*x``, ``x + 0.3``) into a :class:`Circuit`: an
immutable list of primitive operations (fixed gates, Pauli rotations ``exp(-i a P/2)``,
``RZZ``), each angle ``offset + coeff * v`` with ``v`` one input, one weight or nothing.

Gates (Qiskit's definitions): ``h, x, y, z, s, sdg, t, tdg, sx, sxdg, id`` (fixed),
``rx, ry, rz, p`` (one rotation; ``p`` is ``rz`` up to a global phase), ``r`` (PRX:
``Rz(phi) Rx(theta) Rz(-phi)``), ``u`` (``Rz(phi) Ry(theta) Rz(lam)`` up to a global
phase), ``cz, cx, rzz``. ``barrier`` and final ``measure`` are skipped (every qubit is
measured in Z at the end).

Simulation keeps the batch as the *last* axis, so every gate is elementwise arithmetic
that XLA fuses. One qubit: the closed form, the product of the gates as unit quaternions
(SU(2) up to a global phase), ``<Z> = w^2 + z^2 - x^2 - y^2``. Exact outputs of several
qubits: the statevector as a list of its amplitudes, each a batch array, with each run of
single-qubit gates on a qubit merged into one quaternion (one fused loop over the batch).
Shot estimates sample from a statevector tensor ``(2,) * n + (B,)`` rewritten once per
gate, and under :class:`~qjax.quantum.device_noise.DeviceNoise` from a density matrix
``(2,) * 2n + (B,)``. Angles in radians.
Qubit ``i`` is Qiskit's qubit ``i``; bitstring index ``k = sum_i b_i 2^i`` (Qiskit's order).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from qjax.quantum._simulate import FIXED_Q

__all__ = ["Angle", "Circuit", "Op", "from_qiskit"]

_ROT_AXIS = {"rx": 1, "ry": 2, "rz": 3, "p": 3}
_TWO_QUBIT = ("cz", "cx", "rzz")
_SKIP = ("barrier", "id", "delay")
SUPPORTED_GATES = (tuple(FIXED_Q) + tuple(_ROT_AXIS) + ("r", "u") + _TWO_QUBIT
                   + _SKIP + ("measure",))


@dataclasses.dataclass(frozen=True)
class Angle:
    """``offset + coeff * value`` where value is ``inputs[index]`` (``source="input"``),
    ``weights[index]`` (``"weight"``) or 0 (``"const"``). Radians."""

    source: str
    index: int
    coeff: float
    offset: float


@dataclasses.dataclass(frozen=True)
class Op:
    """One primitive operation.

    Attributes:
        kind: ``"fixed"`` (a gate of ``FIXED_Q``, named by ``gate``), ``"rot"``
            (``exp(-i angle P / 2)``, ``P`` = X, Y, Z for ``axis`` 1, 2, 3), ``"cz"``,
            ``"cx"`` (control first) or ``"rzz"`` (``exp(-i angle Z Z / 2)``).
        qubits: the qubit(s) it acts on.
        gate: the Qiskit gate it came from.
        axis: rotation axis for ``"rot"``.
        angle: the :class:`Angle` for ``"rot"`` and ``"rzz"``.
        native_end: ``"prx"`` / ``"cz"`` on the last primitive of an IQM native gate (``r``,
            ``cz``): where the device-noise channels act.
    """

    kind: str
    qubits: tuple[int, ...]
    gate: str
    axis: int = 0
    angle: Angle | None = None
    native_end: str | None = None


def _angle(expr, names: dict, gate: str) -> Angle:
    """An :class:`Angle` from a number or a Qiskit ParameterExpression linear in one
    parameter (refused otherwise, naming the gate and the expression)."""
    from qiskit.circuit import ParameterExpression

    if not isinstance(expr, ParameterExpression):
        value = float(expr)
        if not math.isfinite(value):
            raise ValueError(f"gate {gate}: angle {value} is not finite")
        return Angle("const", 0, 0.0, value)
    params = list(expr.parameters)
    if not params:
        return Angle("const", 0, 0.0, float(expr))
    if len(params) > 1:
        raise ValueError(f"gate {gate}: angle {expr} depends on {len(params)} parameters; "
                         "each angle may depend on one parameter, linearly")
    (p,) = params
    if p not in names:
        raise ValueError(f"gate {gate}: parameter {p} is in neither inputs nor weights")
    grad = expr.gradient(p)
    if isinstance(grad, ParameterExpression) and grad.parameters:
        raise ValueError(f"gate {gate}: angle {expr} is not linear in {p}")
    coeff, offset = float(grad), float(expr.bind({p: 0.0}))
    source, index = names[p]
    return Angle(source, index, coeff, offset)


def _lower(name: str, qubits: tuple[int, ...], params, names: dict) -> list[Op]:
    """The primitive ops of one Qiskit instruction (time order)."""
    if name in FIXED_Q:
        return [Op("fixed", qubits, name)]
    if name in _ROT_AXIS:
        return [Op("rot", qubits, name, _ROT_AXIS[name], _angle(params[0], names, name))]
    if name == "r":
        theta, phi = (_angle(p, names, name) for p in params)
        neg = dataclasses.replace(phi, coeff=-phi.coeff, offset=-phi.offset)
        return [Op("rot", qubits, name, 3, neg), Op("rot", qubits, name, 1, theta),
                Op("rot", qubits, name, 3, phi, native_end="prx")]
    if name == "u":
        theta, phi, lam = (_angle(p, names, name) for p in params)
        return [Op("rot", qubits, name, 3, lam), Op("rot", qubits, name, 2, theta),
                Op("rot", qubits, name, 3, phi)]
    if name in ("cz", "cx"):
        return [Op(name, qubits, name, native_end="cz" if name == "cz" else None)]
    if name == "rzz":
        return [Op("rzz", qubits, name, angle=_angle(params[0], names, name))]
    raise ValueError(f"unsupported gate {name!r}; supported: {', '.join(SUPPORTED_GATES)}")


def _parameter_names(circuit, inputs, weights) -> dict:
    names = {}
    for source, params in (("input", inputs), ("weight", weights)):
        for i, p in enumerate(params):
            if p in names:
                raise ValueError(f"parameter {p} is listed twice in inputs/weights")
            names[p] = (source, i)
    unknown = [str(p) for p in circuit.parameters if p not in names]
    if unknown:
        raise ValueError(f"circuit parameters {unknown} are in neither inputs nor weights")
    return names


def from_qiskit(circuit, inputs: Sequence = (), weights: Sequence = ()) -> Circuit:
    """A :class:`Circuit` from a ``qiskit.QuantumCircuit``.

    Args:
        circuit: the circuit; angles are numbers or expressions linear in one parameter.
            Gates after a measurement on the same qubit, and classical control, are refused.
        inputs: the ordered Parameters fed by features (``x[..., i]`` feeds ``inputs[i]``).
        weights: the ordered trainable Parameters (``w[j]`` feeds ``weights[j]``).
    Raises:
        ValueError: an unsupported gate, a non-linear or multi-parameter angle, a circuit
            parameter missing from ``inputs``/``weights``, or a gate after a measurement.
    """
    inputs, weights = list(inputs), list(weights)
    names = _parameter_names(circuit, inputs, weights)
    ops: list[Op] = []
    measured: set[int] = set()
    for inst in circuit.data:
        name = inst.operation.name
        qubits = tuple(circuit.find_bit(q).index for q in inst.qubits)
        if name == "measure":
            measured.update(qubits)
            continue
        if name in _SKIP:
            continue
        if getattr(inst.operation, "condition", None) is not None:
            raise ValueError(f"gate {name}: classically controlled gates are not supported")
        if measured.intersection(qubits):
            raise ValueError(f"gate {name} on qubits {qubits} follows a measurement; only "
                             "final measurements are supported")
        ops.extend(_lower(name, qubits, inst.operation.params, names))
    return Circuit(n_qubits=circuit.num_qubits, n_inputs=len(inputs),
                   n_weights=len(weights), ops=tuple(ops),
                   input_names=tuple(str(p) for p in inputs),
                   weight_names=tuple(str(p) for p in weights), name=circuit.name)




@dataclasses.dataclass(frozen=True)
class Circuit:
    """A parametrised circuit (immutable, hashable): build it with :func:`from_qiskit`.

    Inputs ``x`` have shape ``(..., n_inputs)`` (the leading axes are the batch), weights
    ``w`` shape ``(n_weights,)``; every method is jittable and vmappable (over ``x`` and
    over ``w``). Outputs follow Qiskit's qubit order.

    Attributes:
        n_qubits, n_inputs, n_weights: sizes.
        ops: the primitive operations in time order (:class:`Op`).
        input_names, weight_names: the Qiskit parameter names, in order.
        name: the Qiskit circuit's name.
    """

    n_qubits: int
    n_inputs: int
    n_weights: int
    ops: tuple[Op, ...]
    input_names: tuple[str, ...] = ()
    weight_names: tuple[str, ...] = ()
    name: str = "circuit"

    # ------------------------------------------------------------------ exact values
    def expval(self, x, w, *, noise=None, pairs: Sequence[tuple[int, int]] = ()):
        """Exact ``<Z_i>`` for every qubit, shape ``(..., n_qubits)``; with ``pairs``,
        ``<Z_i Z_j>`` for each ``(i, j)`` appended, shape ``(..., n_qubits + len(pairs))``.

        Args:
            x: ``(..., n_inputs)`` inputs (radians where they are angles).
            w: ``(n_weights,)`` weights.
            noise: a :class:`~qjax.quantum.device_noise.DeviceNoise` (the read-out
                expectation under device noise) or None (ideal).
            pairs: qubit pairs for ``<Z_i Z_j>``.

        Differentiable for ``x`` and ``w`` in reverse mode (``jax.grad``, ``jax.vjp``);
        the ideal circuits of several qubits have no forward mode (``jax.jvp``): their
        VJP is a ``custom_vjp`` (autodiff of the per-gate statevector tensor).
        """
        from qjax.quantum import _circuit_ops as co

        return co.exact(self, x, w, noise, self._pairs(pairs, noise))

    def probs(self, x, w, *, noise=None):
        """P(bitstring k), ``k = sum_i b_i 2^i`` (Qiskit's order), shape ``(..., 2^n)``."""
        from qjax.quantum import _circuit_ops as co

        self._check(noise)
        A, batch = co.angles(self, x, w)
        return co.to_batch(co.flat_probs(self, A, noise), batch)

    def counts(self, key, x, w, shots: int, *, noise=None):
        """``shots`` measurements per circuit as counts over bitstrings, shape ``(..., 2^n)``
        (one multinomial draw, so correlations between qubits are those of the state)."""
        from qjax.quantum import _circuit_ops as co

        self._check(noise)
        shots = co.check_shot_count(shots)
        A, batch = co.angles(self, x, w)
        return co.to_batch(co.sample(key, co.flat_probs(self, A, noise), shots), batch)

    def readout_estimate(self, key, x, w, shots=None, *, noise=None, mitigate=False):
        """``<Z_i>`` ``(..., n_qubits)`` as an inference run reads it, no gradient rule:
        exact (``shots=None``), or from ``shots`` measurements (one multinomial draw over
        bitstrings; ``shots`` may be a traced integer array, so a sweep does not
        recompile), with readout-error mitigation of ``noise``'s confusion per qubit where
        ``mitigate`` (a bool or a traced bool)."""
        from qjax.quantum import _circuit_ops as co

        self._check(noise)
        if isinstance(shots, (int, np.integer, bool)):
            shots = co.check_shot_count(shots)
        if noise is None and isinstance(mitigate, bool) and mitigate:
            raise ValueError("readout mitigation needs a noise model")
        return co.readout_estimate(self, key, x, w, shots, noise, mitigate)

    # ------------------------------------------------------------------ parameter shift
    def shot_expval(self, key, x, w, shots: int | None, *, noise=None,
                    pairs: Sequence[tuple[int, int]] = ()):
        """The outputs of :meth:`expval` estimated from ``shots`` measurements (exact with
        ``shots=None``), whose gradient (for ``w``, and ``x``) is the parameter-shift rule:
        each variable angle ``a = offset + coeff * v`` is shifted by ``+-pi/2`` with fresh
        shots, ``d out / d a = [out(a + pi/2) - out(a - pi/2)] / 2``, and the chain rule
        adds ``coeff`` times that into ``v``'s gradient for every occurrence. The inputs'
        angles are shifted only when ``x`` carries a derivative (else their pairs would be
        discarded; the weights' pairs keep their shots either way)."""
        from qjax.quantum import _circuit_ops as co

        pairs = self._pairs(pairs, noise)
        shots = None if shots is None else co.check_shot_count(shots)
        return co.shot_estimate(self, key, x, w, shots, noise, pairs)

    def observed_shot_expval(self, z, key, x, w, shots: int, *, noise=None,
                             pairs: Sequence[tuple[int, int]] = ()):
        """``z`` (the outputs of :meth:`shot_expval`, already measured, e.g. while acting)
        returned unchanged, with :meth:`shot_expval`'s parameter-shift gradient on fresh
        shots from ``key``; ``z`` carries no gradient."""
        from qjax.quantum import _circuit_ops as co

        pairs = self._pairs(pairs, noise)
        shots = co.check_shot_count(shots)
        return co.observed_estimate(self, z, key, x, w, shots, noise, pairs)

    # ------------------------------------------------------------------ export
    def to_qiskit(self, x, w, *, measure: bool = True, native: bool = False):
        """A bound ``qiskit.QuantumCircuit`` for one input ``x (n_inputs,)`` and ``w``: the
        primitive ops as ``rx/ry/rz/rzz/cz/cx`` and the fixed gates, or with ``native=True``
        IQM's natives: every single-qubit gate as ``r`` (PRX) gates (``rx(a) = r(a, 0)``,
        ``ry(a) = r(a, pi/2)``, anything else two ``r`` by Qiskit's ``RR`` Euler
        decomposition), ``cx`` as ``H cz H`` in ``r``; ``rzz`` is refused."""
        from qjax.quantum import _circuit_ops as co

        return co.to_qiskit(self, x, w, measure, native)

    def to_native(self, couplers: Sequence[tuple[int, int]] | None = None) -> Circuit:
        """The same unitary in IQM's gate set, for :class:`DeviceNoise`: ``rx(a) = r(a, 0)``,
        ``ry(a) = r(a, pi/2)`` (one PRX each), ``rz`` kept as a virtual (noiseless) Z,
        ``h = rz(pi) r(-pi/2, pi/2)``, ``x, y, sx, sxdg`` one PRX, ``z, s, sdg, t, tdg`` a
        virtual Z, ``cx = H_t cz H_t``. With ``couplers`` (pairs of circuit qubits the
        device couples, e.g. :meth:`DeviceNoise.coupled_pairs`), a ``cz`` on an uncoupled
        pair is routed through a qubit coupled to both, ``SWAP(a, c) cz(c, b) SWAP(a, c)``
        with ``SWAP`` as three ``H cz H``. ``u`` becomes ``rz ry rz``; ``rzz`` is refused.

        Raises:
            ValueError: a gate with no native form here, or an uncoupled pair with no
                common neighbour.
        """
        from qjax.quantum import _circuit_ops as co

        return co.to_native(self, couplers)

    @property
    def n_variable_angles(self) -> int:
        """How many angles read an input or a weight (the parameter-shift circuit pairs)."""
        return sum(op.angle is not None and op.angle.source != "const" for op in self.ops)

    def _check(self, noise):
        if noise is not None:
            noise.check(self)

    def _pairs(self, pairs, noise):
        self._check(noise)
        pairs = tuple((int(i), int(j)) for i, j in pairs)
        for i, j in pairs:
            if not (0 <= i < self.n_qubits and 0 <= j < self.n_qubits) or i == j:
                raise ValueError(f"pair {(i, j)}: need two different qubits in "
                                 f"0..{self.n_qubits - 1}")
        return pairs
