"""Host-side hardware path (numpy, no jit): the paper's low-latency inference (§2.6).

From ``(beta, theta)`` to what a Zurich Instruments HDAWG + UHFQA plays: three PRX pulses
(:func:`prx_sequence`; any other one-qubit circuit: one merged PRX pulse and a virtual Z), IQM-style DRAG waveforms (:mod:`~qjax.hardware.waveforms`), the
HDAWG command table (:mod:`~qjax.hardware.command_table`), the fixed SeqC programs
(:mod:`~qjax.hardware.seqc`), the per-step compiler (:mod:`~qjax.hardware.compile`), the
backend interface (:mod:`~qjax.hardware.backend`) with a pulse-level emulated QPU
(:mod:`~qjax.hardware.emulator`), and the closed loop ``python -m qjax.hardware.run``.
"""

from qjax.hardware.backend import (
    BACKENDS,
    Backend,
    ExecResult,
    Program,
    StepArtifacts,
    backend_names,
    make_backend,
    register_backend,
)
from qjax.hardware.calibration import (
    RESET_WAIT_DEFAULT_US,
    RESET_WAIT_OPTIMISED_US,
    Calibration,
)
from qjax.hardware.command_table import validate as validate_command_table
from qjax.hardware.compile import GateStepCompiler, StepCompiler, make_compiler
from qjax.hardware.emulator import AnalyticBackend, EmulatorBackend
from qjax.hardware.seqc import hdawg_program, uhfqa_program
from qjax.hardware.waveforms import drag_base, drag_waveform, gaussian_envelope, wrap_angle
from qjax.quantum.prx import prx_sequence

__all__ = [
    "BACKENDS",
    "RESET_WAIT_DEFAULT_US",
    "RESET_WAIT_OPTIMISED_US",
    "AnalyticBackend",
    "Backend",
    "Calibration",
    "EmulatorBackend",
    "ExecResult",
    "GateStepCompiler",
    "Program",
    "StepArtifacts",
    "StepCompiler",
    "backend_names",
    "drag_base",
    "drag_waveform",
    "gaussian_envelope",
    "hdawg_program",
    "make_backend",
    "make_compiler",
    "prx_sequence",
    "register_backend",
    "uhfqa_program",
    "validate_command_table",
    "wrap_angle",
]
