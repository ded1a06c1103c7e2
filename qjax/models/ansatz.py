"""Ansätze for the hybrid models: a :class:`~qjax.quantum.Circuit`, the feature map from the
CartPole observation to its inputs, and how its ``<Z_i>`` are read.

Feature maps (on the reduced state ``s = (x_dot, phi, phi_dot)``; circuit input ``i`` reads
feature ``features[i]``):

* ``"arctan"``: ``arctan(s_k)`` in radians (the paper's encoding, ``beta``);
* ``"scaled"``: ``lambda_i * s_k`` with a trainable input scaling ``lambda_i`` per circuit
  input, initialised to 1 (Jerbi et al. 2021; Skolik et al. 2022).

Presets (:func:`make_ansatz`, names in :data:`ANSATZ_NAMES`):

* ``paper``: the paper's circuit, evaluated by the closed form of the original models;
* ``reupload``: one qubit, ``L`` layers of ``Rx(in) Ry(in) Rz(in)`` on the three scaled
  features, each followed by trainable ``Ry(w) Rz(w)`` (Pérez-Salinas et al. 2020);
* ``hsiao``: three unentangled qubits, qubit k: ``H, Rz(arctan s_k), Ry(w), Rz(w), Rx(w)``
  (Hsiao et al. 2022), ``<Z_k>`` of each into the head;
* ``skolik``: ``n`` qubits (one per feature, n = 3), ``L`` layers of trainable
  ``Ry(w) Rz(w)`` on every qubit, a ring of CZ, and ``Rx(lambda s_k)`` encodings, then a final
  trainable ``Ry Rz`` layer (Skolik et al. 2022).
"""

from __future__ import annotations

import dataclasses

from qjax import validate
from qjax.quantum.circuits import Circuit, from_qiskit

__all__ = ["ANSATZ_NAMES", "FEATURE_MAPS", "Ansatz", "make_ansatz"]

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


def _hsiao():
    from qiskit import QuantumCircuit
    from qiskit.circuit import ParameterVector

    x, w = ParameterVector("x", 3), ParameterVector("w", 9)
    qc = QuantumCircuit(3, name="hsiao")
    for k in range(3):
        qc.h(k)
        qc.rz(x[k], k)
        qc.ry(w[3 * k], k)
        qc.rz(w[3 * k + 1], k)
        qc.rx(w[3 * k + 2], k)
    return Ansatz(from_qiskit(qc, x, w), features=(0, 1, 2), feature_map="arctan",
                  name="hsiao")


def _skolik(layers: int, n: int = 3):
    from qiskit import QuantumCircuit
    from qiskit.circuit import ParameterVector

    x, w = ParameterVector("x", n * layers), ParameterVector("w", 2 * n * (layers + 1))
    qc = QuantumCircuit(n, name=f"skolik_L{layers}")

    def variational(layer):
        for q in range(n):
            qc.ry(w[2 * (n * layer + q)], q)
            qc.rz(w[2 * (n * layer + q) + 1], q)
        for q in range(n):
            qc.cz(q, (q + 1) % n)

    for layer in range(layers):
        variational(layer)
        for q in range(n):
            qc.rx(x[n * layer + q], q)
    for q in range(n):  # final trainable layer
        qc.ry(w[2 * (n * layers + q)], q)
        qc.rz(w[2 * (n * layers + q) + 1], q)
    return Ansatz(from_qiskit(qc, x, w), features=tuple(q % 3 for q in range(n)) * layers,
                  feature_map="scaled", observable_weights=True, name="skolik")


def make_ansatz(name: str, *, layers: int = 3) -> Ansatz | None:
    """A preset by name; ``None`` for ``"paper"`` (the models' closed form).

    Args:
        name: one of :data:`ANSATZ_NAMES`.
        layers: ``L`` of ``reupload`` and ``skolik``.
    Raises:
        ValueError: unknown name (listing the valid ones) or ``layers < 1``.
    """
    validate.choice(name, "ansatz", ANSATZ_NAMES)
    layers = validate.positive_int(layers, "layers")
    if name == "paper":
        return None
    return {"reupload": lambda: _reupload(layers), "hsiao": _hsiao,
            "skolik": lambda: _skolik(layers)}[name]()
