"""Per-step compilation: ``(beta, theta)`` → PRX pulses → waveforms + command table.

:class:`StepCompiler` holds what is fixed for a run (calibration, mode, the unit DRAG pulse,
the programs) and turns each control step's angles into :class:`StepArtifacts`:

1. ``prx_sequence(beta, theta)`` (:mod:`qjax.quantum.prx`, the one PRX decomposition):
   three ``(angle, phase)``.
2. Wrap angles and phases to (−π, π] (:func:`qjax.quantum.prx.wrap_angle`). A rotation by ``x + 2πk`` equals the rotation by ``x``
   times ``(−1)^k`` (a global phase), so wrapping changes no measurement; it keeps
   ``|A_π · angle/π| ≤ A_π ≤ 1`` for any trained θ.
3. Amplitudes ``A_π · angle/π``; waveform mode bakes amplitude and phase into three I/Q
   sample arrays, CT mode writes them into the table's amplitude/phase fields.
4. The command table, checked (amplitudes in [−1, 1], ≤ 1024 entries, waveform lengths).

Everything is refused with a clear ``ValueError`` before any artifact exists (NaN angles,
an amplitude beyond full scale, ...). Steps are cheap numpy (no zhinst calls): the schema
validation with zhinst-toolkit runs once per program in :meth:`StepCompiler.program` and in
the tests.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time

import numpy as np

from qjax import validate
from qjax.hardware import command_table as ct
from qjax.hardware import seqc
from qjax.hardware.backend import Mode, Program, StepArtifacts
from qjax.hardware.calibration import Calibration
from qjax.hardware.waveforms import check_waveform, drag_base, drag_waveforms, wrap_angle
from qjax.quantum.prx import prx_sequence

__all__ = ["BYTES_PER_SAMPLE_PAIR", "StepCompiler", "wrapped_pulses"]

BYTES_PER_SAMPLE_PAIR = 4  # HDAWG native format: interleaved 16-bit I and Q words
_PI = math.pi
_DEG = 180.0 / math.pi


def wrapped_pulses(beta, theta) -> tuple[np.ndarray, np.ndarray]:
    """The PRX ``(angles, phases)`` of the circuit, each ``(3,)``, wrapped to (−π, π].

    Args:
        beta: ``(3,)`` encoding angles (radians).
        theta: trainable angle (radians, any real number).
    Raises:
        ValueError: non-finite input or wrong shape.
    """
    angles, phases = _pulses(beta, theta)
    return np.array(angles), np.array(phases)


def _pulses(beta, theta) -> tuple[list[float], list[float]]:
    pulses = prx_sequence(beta, theta)  # refuses a wrong shape and non-finite angles
    return [wrap_angle(a) for a, _ in pulses], [wrap_angle(p) for _, p in pulses]


class StepCompiler:
    """Compiles control steps for one calibration and mode.

    Args:
        calibration: the qubit's calibration.
        mode: ``"waveforms"`` (phase baked into samples, three waveforms per step; the
            paper's path) or ``"ct"`` (one fixed waveform, amplitude/phase from the table).
        header_version: command-table header version (``"0.2"`` offline; a device's own).
        phase1_offset_deg: CT mode: phase of sine generator 1 relative to 0 (degrees).
        trigger: HDAWG → UHFQA link, ``"trigger"`` or ``"dio"``.
    """

    def __init__(self, calibration: Calibration | None = None, *, mode: Mode = "waveforms",
                 header_version: str = ct.DEFAULT_HEADER_VERSION,
                 phase1_offset_deg: float = ct.PHASE1_OFFSET_DEG, trigger: str = "trigger"):
        if mode not in ("waveforms", "ct"):
            raise ValueError(f"mode must be 'waveforms' or 'ct', got {mode!r}")
        self.calibration = cal = calibration if calibration is not None else Calibration()
        self.mode: Mode = mode
        self.header_version = header_version
        self.phase1_offset_deg = float(phase1_offset_deg)
        self.trigger = trigger
        self.base_i, self.base_q = drag_base(cal.pulse_samples, cal.dt_s,
                                             cal.drag_coefficient_s, cal.gaussian_g0)
        # The unit pulse times A_π must fit full scale (DRAG adds a Q lobe).
        check_waveform(cal.pi_amplitude * self.base_i, cal.pi_amplitude * self.base_q,
                       name="pi pulse")
        self.waveform_length = cal.pulse_samples
        self._header_json = json.dumps({"version": header_version}, separators=(",", ":"))
        self._wave_table_json = ct.to_json(ct.command_table(
            ct.ct_entries([1.0] * 3, [0.0] * 3, mode="waveforms"), header_version=header_version))

    # ---- once per run ------------------------------------------------------------------------
    def program(self, *, shots: int, reset_wait_us: float | None = None,
                validate_schema: dict | None | bool = None) -> Program:
        """The :class:`Program` for ``shots`` and a reset wait (µs; default: calibration's).

        Args:
            validate_schema: a device schema to validate tables against, ``None`` for the
                offline schema (only when the header version is the offline "0.2"), ``False``
                to skip.
        """
        cal = self.calibration
        wait = cal.reset_wait_us if reset_wait_us is None else float(reset_wait_us)
        validate.number(wait, "reset_wait_us", lo=0.0)
        p = seqc.seqc_params(cal, shots=shots, reset_wait_us=wait, mode=self.mode,
                             trigger=self.trigger)
        waveforms = {}
        if self.mode == "ct":
            waveforms = {0: (self.base_i.copy(), self.base_q.copy())}
        program = Program(shots=p.shots, reset_wait_us=p.reset_samples / cal.sample_rate_hz * 1e6,
                          mode=self.mode, hdawg_seqc=seqc.hdawg_program(p),
                          uhfqa_seqc=seqc.uhfqa_program(p), calibration=cal,
                          sequence=tuple(range(p.n_pulses)), waveforms=waveforms,
                          waveform_length=p.waveform_length, n_waveform_slots=p.n_waveforms,
                          ct_header_version=self.header_version)
        by = "nothing (validate_schema=False)"
        if validate_schema is not False:
            schema = validate_schema if isinstance(validate_schema, dict) else None
            probe = self.compile(np.zeros(3), 0.0)
            if schema is not None or self.header_version == ct.DEFAULT_HEADER_VERSION:
                by = ct.validate(probe.command_table, schema)
            else:
                ct.check_command_table(probe.command_table)
                by = (f"{ct.OFFLINE_CHECK}; header version {self.header_version} is a "
                      "device's, whose schema the zhinst backend checks at setup")
        return dataclasses.replace(program, ct_validated_by=by)

    # ---- per control step --------------------------------------------------------------------
    def compile(self, beta, theta) -> StepArtifacts:
        """``(beta, theta)`` → :class:`StepArtifacts` (timed: ``compile_s``)."""
        t0 = time.perf_counter()
        angles, phases = _pulses(beta, theta)
        a_pi = self.calibration.pi_amplitude
        amps = [a_pi * a / _PI for a in angles]
        if max(abs(a) for a in amps) > 1.0:
            raise ValueError(f"pulse amplitudes {amps} outside [-1, 1]")
        header = self._header_json
        if self.mode == "waveforms":
            wi, wq = drag_waveforms(amps, phases, self.base_i, self.base_q)
            peak = max(float(np.abs(wi).max()), float(np.abs(wq).max()))
            if peak > 1.0:
                raise ValueError(f"waveform peak {peak:.4g} exceeds the AWG full scale 1")
            waveforms = {0: (wi[0], wq[0]), 1: (wi[1], wq[1]), 2: (wi[2], wq[2])}
            entries = [{"index": k, "waveform": {"index": k}, "amplitude0": {"value": 1.0},
                        "amplitude1": {"value": 1.0}} for k in range(3)]
            text = self._wave_table_json
            wave_bytes = 3 * self.waveform_length * BYTES_PER_SAMPLE_PAIR
        else:
            waveforms = {}
            entries, parts = [], []
            off = self.phase1_offset_deg
            for k in range(3):
                a = amps[k]
                p0 = wrap_angle(phases[k] * _DEG, 180.0)
                p1 = wrap_angle(p0 + off, 180.0)
                entries.append({"index": k, "waveform": {"index": 0},
                                "amplitude0": {"value": a}, "amplitude1": {"value": a},
                                "phase0": {"value": p0}, "phase1": {"value": p1}})
                parts.append(f'{{"index":{k},"waveform":{{"index":0}},'
                             f'"amplitude0":{{"value":{a!r}}},"amplitude1":{{"value":{a!r}}},'
                             f'"phase0":{{"value":{p0!r}}},"phase1":{{"value":{p1!r}}}}}')
            text = f'{{"header":{header},"table":[{",".join(parts)}]}}'
            wave_bytes = 0
        table = {"header": {"version": self.header_version}, "table": entries}
        compile_s = time.perf_counter() - t0
        return StepArtifacts(command_table=table, waveforms=waveforms,
                             beta=np.array(beta, dtype=float), theta=float(theta),
                             pulses=tuple(zip(angles, phases, strict=True)),
                             compile_s=compile_s, upload_bytes=wave_bytes + len(text),
                             command_table_json=text)
