"""Analytic single-qubit simulator: gates, the paper's PQC, shots, parameter shift, noise.

All angles are radians (no half-turns). ``prob_one(beta, theta, noise)`` is the probability
of reading 1: the ideal circuit for ``noise=None``, else the device model of
:mod:`qjax.quantum.noise` (relaxation + depolarizing after each PRX gate, then readout).
"""

from qjax.quantum import gates
from qjax.quantum.circuit import (
    check_beta,
    circuit_unitary,
    density_matrix,
    expval,
    expval_density,
    expval_statevector,
    prob_one_noiseless,
    sincos,
    statevector,
)
from qjax.quantum.noise import (
    NoiseProfile,
    apply_readout,
    mitigate_prob_one,
    noisy_density_matrix,
    prob_one_before_readout,
)
from qjax.quantum.prx import prx_sequence, prx_sequence_jax
from qjax.quantum.qiskit_export import to_qiskit, to_qiskit_prx
from qjax.quantum.sampling import binomial
from qjax.quantum.shots import (
    check_shots,
    estimate_from_prob_one,
    measured_expval,
    observed_shot_expval,
    parameter_shift_expval,
    pqc_expval,
    prob_one,
    sample_counts,
    shot_expval,
)

__all__ = [
    "NoiseProfile",
    "apply_readout",
    "binomial",
    "check_beta",
    "check_shots",
    "circuit_unitary",
    "density_matrix",
    "estimate_from_prob_one",
    "expval",
    "expval_density",
    "expval_statevector",
    "gates",
    "measured_expval",
    "mitigate_prob_one",
    "noisy_density_matrix",
    "observed_shot_expval",
    "parameter_shift_expval",
    "pqc_expval",
    "prob_one",
    "prob_one_before_readout",
    "prob_one_noiseless",
    "prx_sequence",
    "prx_sequence_jax",
    "sample_counts",
    "shot_expval",
    "sincos",
    "statevector",
    "to_qiskit",
    "to_qiskit_prx",
]
