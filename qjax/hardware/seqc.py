"""The fixed SeqC programs of the HDAWG (drive) and the UHFQA (readout).

Compiled and uploaded once; per control step only waveforms and/or the command table change
(the paper's §2.6: "the SeqC code does not require re-compilation"). Shots and the reset
wait are compile-time constants of the programs, set once per run.

HDAWG, per shot (all times in 2.4 GSa/s samples)::

    executeTableEntry(0..2)        three PRX pulses, 3 × 288 samples
    trigger high, readout window    the UHFQA reads out (1 µs = 2400 samples)
    playZero(reset)                passive reset (220 µs = playZero(528000))

UHFQA, per shot: wait for the HDAWG's trigger, play the readout pulse, integrate and
threshold (``startQA``) into the result logger, which the host reads as ``shots`` bits.

The trigger link is either a front-panel trigger (HDAWG ``setTrigger`` → its Trig/Mark
output → UHFQA trigger input 1, ``waitDigTrigger(1, 1)``) or the DIO bus (``setDIO`` →
``waitDIOTrigger``); both need the lab to route the link (see docs/hardware.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from qjax import validate
from qjax.hardware.calibration import Calibration
from qjax.hardware.waveforms import check_waveform_length

__all__ = [
    "HDAWG_DEVTYPE",
    "MAX_SHOTS",
    "UHFQA_DEVTYPE",
    "SeqcParams",
    "compile_hdawg",
    "compile_uhfqa",
    "hdawg_program",
    "playzero_samples",
    "seqc_params",
    "uhfqa_program",
]

HDAWG_DEVTYPE = "HDAWG8"
UHFQA_DEVTYPE = "UHFQA"
MAX_SHOTS = 2**20  # UHFQA result logger length
TRIGGER_SAMPLES = 32  # width of the trigger pulse to the UHFQA (HDAWG samples)
UHFQA_WAVE_GRANULARITY = 8


def playzero_samples(us: float, sample_rate_hz: float) -> int:
    """A wait in µs as HDAWG samples, rounded to the 16-sample grid (0 stays 0; else ≥ 32)."""
    us = validate.number(float(us), "a wait (µs)", lo=0.0)
    n = round(us * 1e-6 * sample_rate_hz / 16.0) * 16
    if n == 0:
        return 0
    return max(n, 32)


@dataclass(frozen=True, kw_only=True)
class SeqcParams:
    """What the programs are built from (all set once per run).

    Attributes:
        shots: shots per execution (``repeat(shots)``).
        n_pulses: command-table entries per shot (3).
        n_waveforms: waveform slots (3 in waveform mode, 1 in CT mode).
        waveform_length: samples per slot (288).
        readout_samples: HDAWG samples of the readout window (2400 for 1 µs).
        reset_samples: HDAWG samples of the reset wait (528000 for 220 µs).
        integration_samples: UHFQA samples of the readout pulse/integration (1800).
        trigger: ``"trigger"`` (front-panel trigger) or ``"dio"``.
        sample_rate_hz: the HDAWG's sample rate.
    """

    shots: int
    n_pulses: int = 3
    n_waveforms: int = 3
    waveform_length: int = 288
    readout_samples: int = 2400
    reset_samples: int = 528000
    integration_samples: int = 1800
    trigger: Literal["trigger", "dio"] = "trigger"
    sample_rate_hz: float = 2.4e9

    def __post_init__(self):
        validate.positive_int(self.shots, "shots (UHFQA result logger)", hi=MAX_SHOTS)
        validate.integer(self.n_pulses, "n_pulses", lo=1, hi=1024)
        validate.integer(self.n_waveforms, "n_waveforms", lo=1, hi=self.n_pulses)
        check_waveform_length(self.waveform_length)
        if self.readout_samples < TRIGGER_SAMPLES + 32 or self.readout_samples % 16:
            raise ValueError(
                f"readout window of {self.readout_samples} samples: must be a multiple of 16 "
                f"and at least {TRIGGER_SAMPLES + 32}")
        if self.reset_samples < 0 or (self.reset_samples and (self.reset_samples < 32
                                                              or self.reset_samples % 16)):
            raise ValueError(
                f"reset wait of {self.reset_samples} samples: must be 0 or a multiple of 16 >= 32")
        if self.integration_samples < 8 or self.integration_samples > 4096 \
                or self.integration_samples % UHFQA_WAVE_GRANULARITY:
            raise ValueError(
                f"UHFQA integration of {self.integration_samples} samples: must be a multiple of "
                f"{UHFQA_WAVE_GRANULARITY} in 8..4096")
        validate.choice(self.trigger, "trigger", ("trigger", "dio"))


def seqc_params(calibration: Calibration, *, shots: int, reset_wait_us: float | None = None,
                mode: str = "waveforms", n_pulses: int = 3,
                trigger: str = "trigger") -> SeqcParams:
    """The program parameters for a calibration, shot count, reset wait and mode."""
    cal = calibration
    wait = cal.reset_wait_us if reset_wait_us is None else reset_wait_us
    validate.choice(mode, "mode", ("waveforms", "ct"))
    ro = math.ceil(cal.readout_duration_us * 1e-6 * cal.sample_rate_hz / 16.0) * 16
    integ = round(cal.integration_samples / UHFQA_WAVE_GRANULARITY) * UHFQA_WAVE_GRANULARITY
    return SeqcParams(shots=shots, n_pulses=n_pulses,
                      n_waveforms=n_pulses if mode == "waveforms" else 1,
                      waveform_length=cal.pulse_samples, readout_samples=ro,
                      reset_samples=playzero_samples(wait, cal.sample_rate_hz),
                      integration_samples=integ, trigger=trigger,
                      sample_rate_hz=cal.sample_rate_hz)


def hdawg_program(p: SeqcParams) -> str:
    """The HDAWG program: placeholders + ``assignWaveIndex``, ``repeat(shots)`` of the entries,
    the trigger to the UHFQA, the readout window and the reset wait."""
    lines = [
        "// qjax: fixed HDAWG program (compiled once; per step only waveforms / command table)",
        f"const SHOTS = {p.shots};",
        f"const PULSE_LEN = {p.waveform_length};",
        f"const READOUT_LEN = {p.readout_samples - TRIGGER_SAMPLES};",
        f"const RESET_LEN = {p.reset_samples};",
        "",
    ]
    for k in range(p.n_waveforms):
        lines += [f"wave w{k}_i = placeholder(PULSE_LEN);",
                  f"wave w{k}_q = placeholder(PULSE_LEN);",
                  f"assignWaveIndex(1, w{k}_i, 2, w{k}_q, {k});"]
    hi, lo = ("setTrigger(1);", "setTrigger(0);") if p.trigger == "trigger" else \
        ("setDIO(1);", "setDIO(0);")
    lines += ["", "repeat (SHOTS) {"]
    lines += [f"  executeTableEntry({k});" for k in range(p.n_pulses)]
    lines += [f"  {hi}  // start the UHFQA readout",
              f"  playZero({TRIGGER_SAMPLES});",
              f"  {lo}",
              "  playZero(READOUT_LEN);  // readout window"]
    if p.reset_samples:
        lines.append("  playZero(RESET_LEN);  // passive reset wait")
    lines += ["}", ""]
    return "\n".join(lines)


def uhfqa_program(p: SeqcParams) -> str:
    """The UHFQA program: per shot wait for the trigger, play the readout pulse, integrate
    and threshold into the result logger (``startQA``)."""
    wait = "waitDigTrigger(1, 1);" if p.trigger == "trigger" else "waitDIOTrigger();"
    return "\n".join([
        "// qjax: fixed UHFQA program (readout pulse uploaded once into slot 0)",
        f"const SHOTS = {p.shots};",
        f"const RO_LEN = {p.integration_samples};",
        "wave ro_i = placeholder(RO_LEN);",
        "wave ro_q = placeholder(RO_LEN);",
        "assignWaveIndex(1, ro_i, 2, ro_q, 0);",
        "",
        "repeat (SHOTS) {",
        f"  {wait}",
        "  playWave(1, ro_i, 2, ro_q);",
        "  startQA(QA_INT_0, true);  // integrate weight 0, threshold, write one result",
        "  waitWave();",
        "}",
        "",
    ])


def compile_hdawg(code: str, *, sample_rate_hz: float = 2.4e9, index: int = 0,
                  devtype: str = HDAWG_DEVTYPE, options: str = "") -> tuple[bytes, dict]:
    """Compile with ``zhinst.core.compile_seqc`` offline; raise ``ValueError`` on failure."""
    import zhinst.core

    try:
        return zhinst.core.compile_seqc(code, devtype, options, index, samplerate=sample_rate_hz)
    except Exception as e:
        raise ValueError(f"HDAWG SeqC does not compile: {e}") from e


def compile_uhfqa(code: str, *, options: str = "") -> tuple[bytes, dict]:
    """Compile the UHFQA program offline (``devtype="UHFQA"``; ``options`` "" or "QA")."""
    import zhinst.core

    try:
        return zhinst.core.compile_seqc(code, UHFQA_DEVTYPE, options, 0)
    except Exception as e:
        raise ValueError(f"UHFQA SeqC does not compile: {e}") from e
