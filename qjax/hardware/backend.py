"""The execution-backend interface shared by the emulator, Zurich Instruments and IQM paths.

The paper's low-latency path splits the work in two (§2.6): what is set **once** — the SeqC
programs of the HDAWG (drive) and UHFQA (readout), the shot count, the reset wait, and in
command-table mode the one fixed pulse shape — and what changes **per control step** — the
command table and, in waveform mode, the three pulse waveforms. :class:`Program` is the first,
:class:`StepArtifacts` the second; a backend gets the first in :meth:`Backend.setup` and then
one :class:`StepArtifacts` per control step in :meth:`Backend.execute`, and answers with an
:class:`ExecResult` (counts of 1s and timings).

Conventions every backend follows:

- Waveforms are ``{index: (i_samples, q_samples)}``: float64 arrays of equal length in
  [−1, 1] (the AWG's full scale), index = the ``assignWaveIndex`` slot of the SeqC program
  and the ``waveform.index`` of the command table. The waveforms a step plays are
  ``{**program.waveforms, **step.waveforms}`` (CT mode uploads its one waveform at setup and
  nothing per step; waveform mode uploads three per step).
- The command table is the JSON-able dict of :mod:`qjax.hardware.command_table`; each shot
  plays ``program.sequence`` (the entry indices, in time order), then reads out, then waits.
- ``step.pulses`` are the wrapped PRX ``(angle, phase)`` in radians, time order; a backend
  that builds circuits (IQM's standard stack) uses those and ``beta``/``theta`` (the paper's
  PQC) or ``beta``/``weights`` bound into ``program.circuit`` instead of the pulse artifacts.
- ``program.circuit`` is the :class:`~qjax.quantum.circuits.Circuit` the pulses come from
  (``None``: the paper's PQC, three pulses). A circuit on several qubits has no pulse program
  (:class:`~qjax.hardware.compile.GateStepCompiler`: empty sequence and SeqC); only a
  gate-level backend (``iqm``) runs it, the pulse-level ones refuse it at ``setup``.
- A backend never silently reuses a previous step's table: ``execute`` either runs this
  step's artifacts or raises.

Backends are made by name with :func:`make_backend`: ``"emulator"`` (this package's
pulse-level emulated QPU), ``"zhinst"`` (:mod:`qjax.hardware.zhinst_backend`, needs the
``zhinst`` extra and a LabOne data server) and ``"iqm"`` (:mod:`qjax.hardware.iqm_backend`,
needs the ``iqm`` extra). Each module named in :data:`BACKENDS` defines the class given there;
its constructor takes keyword arguments only.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal, Protocol, runtime_checkable

import numpy as np

if TYPE_CHECKING:
    from qjax.hardware.calibration import Calibration
    from qjax.quantum.circuits import Circuit

__all__ = [
    "BACKENDS",
    "Backend",
    "ExecResult",
    "Mode",
    "Program",
    "StepArtifacts",
    "backend_names",
    "make_backend",
    "register_backend",
]

Mode = Literal["waveforms", "ct"]
Waveforms = Mapping[int, tuple[np.ndarray, np.ndarray]]


@dataclass(frozen=True, kw_only=True)
class Program:
    """What is set once per run: programs, shot count, reset wait, mode, calibration.

    Attributes:
        shots: shots per control step (``repeat(shots)`` in the HDAWG program), ``>= 1``.
        reset_wait_us: passive-reset wait after each shot's readout (µs).
        mode: ``"waveforms"`` (new I/Q samples with the phase baked in, uploaded per step)
            or ``"ct"`` (one fixed waveform; amplitude and phase from the command table).
        hdawg_seqc: the HDAWG SeqC source (compiled once).
        uhfqa_seqc: the UHFQA SeqC source (compiled once).
        calibration: the qubit's :class:`~qjax.hardware.calibration.Calibration`.
        sequence: command-table entry indices each shot plays, in time order (``(0, 1, 2)``).
        waveforms: waveforms uploaded once at setup (CT mode: the fixed unit pulse at index 0;
            waveform mode: empty, every step brings its own).
        waveform_length: samples per waveform slot (288 for 120 ns at 2.4 GSa/s).
        n_waveform_slots: number of ``assignWaveIndex`` slots the HDAWG program declares.
        ct_header_version: the command-table header version the tables carry.
        ct_validated_by: what checked the program's tables when it was made, in words
            (:func:`qjax.hardware.command_table.validate`'s answer).
        circuit: the circuit whose steps the program plays (``None``: the paper's PQC).
    """

    shots: int
    reset_wait_us: float
    mode: Mode
    hdawg_seqc: str
    uhfqa_seqc: str
    calibration: Calibration
    sequence: tuple[int, ...] = (0, 1, 2)
    waveforms: Waveforms = field(default_factory=dict)
    waveform_length: int = 288
    n_waveform_slots: int = 3
    ct_header_version: str = "0.2"
    ct_validated_by: str = ""
    circuit: Circuit | None = None

    @property
    def shot_time_s(self) -> float:
        """One shot on the device: the pulses + readout + reset wait (seconds)."""
        return self.calibration.shot_time_s(self.reset_wait_us, n_pulses=len(self.sequence))

    @property
    def device_time_s(self) -> float:
        """Device time of one control step: ``shots × (pulses + readout + reset wait)``."""
        return self.shots * self.shot_time_s


@dataclass(frozen=True, kw_only=True)
class StepArtifacts:
    """What changes per control step (one circuit evaluation).

    Attributes:
        command_table: the HDAWG command table (JSON-able dict, header + ``table`` list).
        waveforms: waveforms to upload this step, ``{index: (i, q)}`` in [−1, 1] (empty in
            CT mode).
        beta: the circuit's inputs: for the paper's PQC the ``(3,)`` encoding angles b1, b2,
            b3 (radians); for ``program.circuit`` its ``(n_inputs,)`` inputs.
        theta: the paper's trainable angle (radians, as trained, not wrapped); NaN for a
            ``program.circuit``, whose weights are ``weights``.
        pulses: the PRX ``(angle, phase)`` in time order, radians, angles wrapped to
            (−π, π] and phases to (−π, π] (three for the paper's PQC, one for a merged
            one-qubit circuit, none for a gate-level program).
        compile_s: host time spent turning ``(beta, theta)`` into these artifacts (seconds).
        upload_bytes: bytes a device upload of this step carries (waveform samples as the
            HDAWG's 16-bit I/Q words + the command-table JSON).
        command_table_json: the compact JSON text of ``command_table`` as uploaded (made once
            by the compiler; ``""`` means "serialise ``command_table`` yourself").
        weights: the ``(n_weights,)`` weights bound into ``program.circuit`` (``None`` for
            the paper's PQC).
        virtual_z: the ``Rz`` angle (radians) that follows the pulses, a frame change a Z
            measurement cannot see.
    """

    command_table: dict
    waveforms: Waveforms
    beta: np.ndarray
    theta: float
    pulses: tuple[tuple[float, float], ...]
    compile_s: float = 0.0
    upload_bytes: int = 0
    command_table_json: str = ""
    weights: np.ndarray | None = None
    virtual_z: float = 0.0


@dataclass(frozen=True, kw_only=True)
class ExecResult:
    """The outcome of one step on a backend.

    Attributes:
        ones: number of shots read as 1 (after the readout's threshold).
        shots: number of shots run.
        compile_s: host compile time of the step's artifacts (seconds, measured).
        upload_bytes: bytes uploaded (or that would be uploaded) for this step.
        device_s: device time of the step, ``shots × (pulses + readout + reset)`` (seconds);
            measured on hardware where the backend can, else the program's model.
        execute_s: host wall time spent inside ``execute`` (seconds, measured).
        info: backend-specific extras (e.g. the emulator's exact P(1), leakage).
        qubit_ones: for a circuit on several qubits, the shots read as 1 on each qubit
            (Qiskit's qubit order; ``ones`` is qubit 0's); empty for one qubit.
    """

    ones: int
    shots: int
    compile_s: float = 0.0
    upload_bytes: int = 0
    device_s: float = 0.0
    execute_s: float = 0.0
    info: dict[str, Any] = field(default_factory=dict)
    qubit_ones: tuple[int, ...] = ()

    @property
    def p_one(self) -> float:
        """Fraction of shots read as 1."""
        return self.ones / self.shots

    @property
    def expval(self) -> float:
        """The shot estimate of ⟨Z⟩, ``1 − 2·ones/shots``."""
        return 1.0 - 2.0 * self.ones / self.shots

    @property
    def expvals(self) -> np.ndarray:
        """The shot estimates of ``<Z_i>`` of every qubit, ``(n_qubits,)`` (``(1,)`` for one)."""
        ones = np.asarray(self.qubit_ones or (self.ones,), dtype=float)
        return 1.0 - 2.0 * ones / self.shots


@runtime_checkable
class Backend(Protocol):
    """An executor of :class:`StepArtifacts` on a (real or emulated) QPU."""

    name: str

    def setup(self, program: Program) -> None:
        """Compile/upload what is set once; raise (leaving nothing half-configured) on error."""
        ...

    def execute(self, step: StepArtifacts) -> ExecResult:
        """Upload the step's table (and waveforms), run ``program.shots`` shots, read counts."""
        ...

    def close(self) -> None:
        """Release devices/connections; safe to call twice."""
        ...


BACKENDS: dict[str, tuple[str, str, str | None]] = {
    # name: (module, class, pip extra that provides its dependencies)
    "emulator": ("qjax.hardware.emulator", "EmulatorBackend", None),
    # the analytic noisy simulator (qjax.quantum.prob_one) as a reference backend
    "analytic": ("qjax.hardware.emulator", "AnalyticBackend", None),
    "zhinst": ("qjax.hardware.zhinst_backend", "ZhinstBackend", "zhinst"),
    "iqm": ("qjax.hardware.iqm_backend", "IQMBackend", "iqm"),
}


def register_backend(name: str, module: str, cls: str, extra: str | None = None) -> None:
    """Add (or replace) a backend in the registry, loaded lazily by :func:`make_backend`.

    A Python-level registration (code naming code): ``module`` must be a dotted module name
    and ``cls`` a class name; nothing is imported until :func:`make_backend` asks for it, and
    the commands only ever pass names that are already keys of :data:`BACKENDS`.

    Raises:
        ValueError: a name that is not an identifier (dotted for ``module``).
    """
    if not (isinstance(name, str) and name.isidentifier()):
        raise ValueError(f"backend name must be an identifier, got {name!r}")
    if not (isinstance(module, str) and all(p.isidentifier() for p in module.split("."))):
        raise ValueError(f"backend module must be a dotted module name, got {module!r}")
    if not (isinstance(cls, str) and cls.isidentifier()):
        raise ValueError(f"backend class must be an identifier, got {cls!r}")
    BACKENDS[name] = (module, cls, extra)


def backend_names() -> list[str]:
    return list(BACKENDS)


def make_backend(name: str, **kwargs) -> Backend:
    """Construct a backend by name (modules are imported only when asked for).

    Args:
        name: a key of :data:`BACKENDS` (``"emulator"``, ``"zhinst"``, ``"iqm"``).
        **kwargs: passed to the backend's constructor.
    Raises:
        ValueError: unknown name, or an argument the backend does not take.
        ImportError: the backend's module or its optional dependencies are missing (the
            message names the module and the ``pip install 'qjax[extra]'`` to run).
    """
    if name not in BACKENDS:
        raise ValueError(f"unknown backend {name!r}; known: {sorted(BACKENDS)}")
    module_name, cls_name, extra = BACKENDS[name]
    hint = f" (install its dependencies with: pip install 'qjax[{extra}]')" if extra else ""
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as e:
        if e.name == module_name:
            raise ImportError(
                f"backend {name!r} is not available: module {module_name} does not exist in "
                "this qjax installation") from e
        raise ImportError(
            f"backend {name!r} needs the package {e.name!r}, which is not installed{hint}"
        ) from e
    try:
        cls = getattr(module, cls_name)
    except AttributeError:
        raise ImportError(f"backend {name!r}: {module_name} defines no {cls_name}") from None
    try:
        return cls(**kwargs)
    except TypeError as e:
        if "unexpected keyword argument" not in str(e):
            raise
        raise ValueError(f"backend {name!r} does not take that argument: {e}") from None
