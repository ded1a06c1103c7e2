"""Ansätze for the hybrid models: a :class:`~qjax.quantum.Circuit`, the feature map from the
CartPole observation to its inputs, and how its ``<Z_i>`` are read.

Feature maps (on the reduced state ``s = (x_dot, phi, phi_dot)``; circuit input ``i`` reads
feature ``features[i]``):

* ``"arctan"``: ``arctan(s_k)`` in radians (the paper's encoding, ``beta``);
* ``"scaled"``: ``lambda_i * s_k`` with a trainable input scaling ``lambda_i`` per circuit
  input, initialised to 1 (Jerbi et al. 2021; Skolik et al. 2022).

Presets (:func:`make_ansatz`, names in :data:`ANSATZ_NAMES`; ``"NAME:N"`` builds ``hsiao``
and ``skolik`` on N qubits, :data:`PRESET_QUBITS`):

* ``paper``: the paper's circuit, evaluated by the closed form of the original models;
* ``reupload``: one qubit, ``L`` layers of ``Rx(in) Ry(in) Rz(in)`` on the three scaled
  features, each followed by trainable ``Ry(w) Rz(w)`` (Pérez-Salinas et al. 2020);
* ``hsiao``: ``n`` unentangled qubits (default 3), qubit q: ``H``, its encodings, then
  trainable ``Ry(w) Rz(w) Rx(w)`` (Hsiao et al. 2022), ``<Z_q>`` of each into the head;
* ``skolik``: ``n`` qubits (default 3), ``L`` layers of trainable ``Ry(w) Rz(w)`` on every
  qubit, a ring of CZ (one CZ for n = 2), and ``Rx(lambda s_k)`` encodings, then a final
  trainable ``Ry Rz`` layer (Skolik et al. 2022).

N qubits for 3 features: the circuit's input slots are dealt round-robin, slot ``j`` on
qubit ``j mod n`` reading feature ``j mod 3``. ``skolik`` has ``n`` slots per layer (so with
n = 2 or 4 the features rotate over the qubits from layer to layer; n = 4 reads one
feature twice per layer); ``hsiao`` has ``ceil(3 / n)`` slots per qubit, alternately
``Rz(arctan s)`` and ``Ry(arctan s)`` (n = 1: ``Rz Ry Rz`` of the three features;
n = 2: qubit 0 ``Rz(s_0) Ry(s_2)``, qubit 1 ``Rz(s_1) Ry(s_0)``;
n = 4: qubit 3 reads ``x_dot`` again). With n = 3 both are the published circuits.
"""

from __future__ import annotations

import dataclasses

from qjax import validate
from qjax.quantum.circuits import Circuit, from_qiskit

__all__ = ["ANSATZ_NAMES", "DEFAULT_QUBITS", "FEATURE_MAPS", "PRESET_QUBITS", "Ansatz",
           "make_ansatz", "parse_spec"]

ANSATZ_NAMES = ("paper", "reupload", "hsiao", "skolik")
FEATURE_MAPS = ("arctan", "scaled")


@dataclasses.dataclass(frozen=True)
class Ansatz:
    """A circuit with its feature map and readout (static: hashable).

    Attributes:
        circuit: the circuit (its inputs fed by the feature map, its weights trainable).
        features: for each circuit input, the index 0..2 of the reduced-state feature.
        feature_map: ``"arctan"`` or ``"scaled"`` (see the module docstring).
        observable_weights: multiply each ``<Z_i>`` by a trainable weight (init 1).
        name: a label.
    """

    circuit: Circuit
    features: tuple[int, ...]
    feature_map: str = "arctan"
    observable_weights: bool = False
    name: str = "custom"

    def __post_init__(self):
        validate.choice(self.feature_map, "feature_map", FEATURE_MAPS)
        if len(self.features) != self.circuit.n_inputs:
            raise ValueError(f"the circuit has {self.circuit.n_inputs} inputs, features "
                             f"names {len(self.features)}")
        for i, k in enumerate(self.features):  # an index into the reduced state
            validate.integer(k, f"features[{i}]", lo=0, hi=2)

    @property
    def n_outputs(self) -> int:
        return self.circuit.n_qubits

    @property
    def n_parameters(self) -> int:
        """Trainable circuit-side parameters: weights, input scalings, observable weights."""
        return (self.circuit.n_weights + (self.circuit.n_inputs if self.feature_map == "scaled"
                                          else 0)
                + (self.n_outputs if self.observable_weights else 0))


def _reupload(layers: int):
    from qiskit import QuantumCircuit
    from qiskit.circuit import ParameterVector

    x, w = ParameterVector("x", 3 * layers), ParameterVector("w", 2 * layers)
    qc = QuantumCircuit(1, name=f"reupload_L{layers}")
    for layer in range(layers):
        qc.rx(x[3 * layer], 0)
        qc.ry(x[3 * layer + 1], 0)
        qc.rz(x[3 * layer + 2], 0)
        qc.ry(w[2 * layer], 0)
        qc.rz(w[2 * layer + 1], 0)
    return Ansatz(from_qiskit(qc, x, w), features=(0, 1, 2) * layers, feature_map="scaled",
                  name="reupload")


def _slot(qc, kind, angle, q):
    """An encoding gate: ``kind`` 0 -> Rz, 1 -> Ry (alternating on a qubit's slots)."""
    (qc.rz if kind % 2 == 0 else qc.ry)(angle, q)


def _hsiao(n: int = 3):
    from qiskit import QuantumCircuit
    from qiskit.circuit import ParameterVector

    m = -(-3 // n)  # encoding slots per qubit: every feature on some qubit
    x, w = ParameterVector("x", n * m), ParameterVector("w", 3 * n)
    qc = QuantumCircuit(n, name="hsiao" if n == 3 else f"hsiao_n{n}")
    for q in range(n):
        qc.h(q)
        for i in range(m):  # input slot j = q + n i reads feature j mod 3
            _slot(qc, i, x[q + n * i], q)
        qc.ry(w[3 * q], q)
        qc.rz(w[3 * q + 1], q)
        qc.rx(w[3 * q + 2], q)
    return Ansatz(from_qiskit(qc, x, w), features=tuple(j % 3 for j in range(n * m)),
                  feature_map="arctan", name="hsiao" if n == 3 else f"hsiao:{n}")


def _entangler(qc, n):
    """The CZ ring of Skolik et al. (one CZ for two qubits, none for one)."""
    pairs = [(q, (q + 1) % n) for q in range(n)] if n > 2 else [(0, 1)] * (n == 2)
    for a, b in pairs:
        qc.cz(a, b)


def _skolik(layers: int, n: int = 3):
    from qiskit import QuantumCircuit
    from qiskit.circuit import ParameterVector

    x, w = ParameterVector("x", n * layers), ParameterVector("w", 2 * n * (layers + 1))
    qc = QuantumCircuit(n, name=f"skolik_L{layers}" + ("" if n == 3 else f"_n{n}"))

    def variational(layer):
        for q in range(n):
            qc.ry(w[2 * (n * layer + q)], q)
            qc.rz(w[2 * (n * layer + q) + 1], q)

    for layer in range(layers):
        variational(layer)
        _entangler(qc, n)
        for q in range(n):  # input slot j = n layer + q reads feature j mod 3
            qc.rx(x[n * layer + q], q)
    variational(layers)  # final trainable layer
    return Ansatz(from_qiskit(qc, x, w), features=tuple(j % 3 for j in range(n * layers)),
                  feature_map="scaled", observable_weights=True,
                  name="skolik" if n == 3 else f"skolik:{n}")


#: Qubit counts each preset can be built with (``NAME:N``; ``NAME`` alone is the default).
PRESET_QUBITS = {"paper": (1,), "reupload": (1,), "hsiao": (1, 2, 3, 4, 5),
                 "skolik": (1, 2, 3, 4, 5)}
DEFAULT_QUBITS = {"paper": 1, "reupload": 1, "hsiao": 3, "skolik": 3}


def parse_spec(spec: str) -> tuple[str, int]:
    """``"NAME"`` or ``"NAME:N"`` (N qubits) -> ``(name, n_qubits)``.

    Raises:
        ValueError: unknown name (listing the valid ones) or a qubit count the preset
            does not take.
    """
    name, _, n = str(spec).partition(":")
    validate.choice(name, "ansatz", ANSATZ_NAMES)
    if not n:
        return name, DEFAULT_QUBITS[name]
    valid = PRESET_QUBITS[name]
    validate.choice(n, f"ansatz {name!r}: qubits", tuple(map(str, valid)))
    return name, int(n)


def make_ansatz(name: str, *, layers: int = 3) -> Ansatz | None:
    """A preset by name, ``"NAME"`` or ``"NAME:N"`` for N qubits (:func:`parse_spec`);
    ``None`` for ``"paper"`` (the models' closed form).

    Args:
        name: one of :data:`ANSATZ_NAMES`, optionally with ``:N``.
        layers: ``L`` of ``reupload`` and ``skolik``.
    Raises:
        ValueError: unknown name (listing the valid ones), a qubit count the preset does
            not take, or ``layers < 1``.
    """
    name, n = parse_spec(name)
    layers = validate.positive_int(layers, "layers")
    if name == "paper":
        return None
    return {"reupload": lambda: _reupload(layers), "hsiao": lambda: _hsiao(n),
            "skolik": lambda: _skolik(layers, n)}[name]()
