"""Flax actor and critic networks: single-qubit hybrid (the paper's §2.4) and classical MLP."""

from qjax.models.ansatz import ANSATZ_NAMES, Ansatz, make_ansatz
from qjax.models.networks import (
    MODEL_NAMES,
    CircuitActor,
    CircuitCritic,
    ClassicalActor,
    ClassicalCritic,
    HybridActor,
    HybridCritic,
    TorchDense,
    make_models,
    pqc_output_shape,
)
from qjax.models.pqc import PQCConfig

__all__ = [
    "ANSATZ_NAMES",
    "MODEL_NAMES",
    "Ansatz",
    "CircuitActor",
    "CircuitCritic",
    "ClassicalActor",
    "ClassicalCritic",
    "HybridActor",
    "HybridCritic",
    "PQCConfig",
    "TorchDense",
    "make_ansatz",
    "make_models",
    "pqc_output_shape",
]
