"""The calibration record of one qubit: what a lab measures and the pulse compiler needs.

Defaults are the paper's Table A1 (VTT Q5, qubit 3): drive 4.211 GHz, 120 ns DRAG pulses,
readout 6.157 GHz for 1 µs, reset wait 398 µs (220 µs optimised), HDAWG at 2.4 GSa/s.
The paper does not publish the π-pulse amplitude nor the DRAG coefficient; the defaults
here (``pi_amplitude=0.5``, ``drag_coefficient_s=0``) are placeholders that a lab replaces
with its daily calibration (a JSON or YAML file, :meth:`Calibration.from_json` /
:meth:`Calibration.from_yaml`).

Amplitude → rotation. The AWG sample value ``a(t)`` in [−1, 1] drives the qubit with the
Rabi angular frequency ``Ω(t) = 2π · rabi_hz_per_unit_amplitude · a(t)``, so a pulse of peak
amplitude ``A`` and unit-peak envelope ``g(t)`` rotates by ``A · 2π k ∫ g dt``. A lab
calibrates ``A_π`` (the amplitude that gives π), which fixes ``k = 1 / (2 A_π ∫ g dt)``:
:attr:`Calibration.rabi_hz_per_unit_amplitude` is that derived constant, consistent with
``A_π`` by construction, and the compiler plays ``amplitude = A_π · angle / π``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass
from pathlib import Path

from qjax import validate
from qjax.hardware.devices import (
    HDAWG_MAX_SAMPLE_RATE_HZ,
    HDAWG_SAMPLE_RATE_HZ,
    HDAWG_WAVEFORM_MEMORY_SAMPLES,
    MAX_PLAYZERO_SAMPLES,
    UHFQA_MAX_INTEGRATION,
    UHFQA_SAMPLE_RATE_HZ,
    WAVEFORM_GRANULARITY,
    WAVEFORM_MIN_LENGTH,
)
from qjax.hardware.waveforms import gaussian_envelope

__all__ = ["RESET_WAIT_DEFAULT_US", "RESET_WAIT_OPTIMISED_US", "Calibration"]

RESET_WAIT_DEFAULT_US = 398.0
RESET_WAIT_OPTIMISED_US = 220.0


def _finite(name: str, value) -> float:
    return validate.finite(value, f"calibration field {name}")


@dataclass(frozen=True, kw_only=True)
class Calibration:
    """One qubit's drive/readout calibration (SI units; defaults: the paper's Table A1).

    Attributes:
        qubit: qubit name (``"QB3"`` on VTT Q5).
        drive_frequency_hz: qubit drive frequency ω_d/2π (4.211 GHz).
        readout_frequency_hz: readout resonator frequency ω_RO/2π (6.157 GHz).
        pulse_duration_ns: PRX pulse duration (120 ns).
        sample_rate_hz: HDAWG sample rate (2.4 GSa/s).
        pi_amplitude: AWG amplitude A_π in (0, 1] of a π rotation (placeholder 0.5).
        drag_coefficient_s: DRAG coefficient β in seconds, ``Q(t) = β dI/dt``; for a
            transmon of anharmonicity α (rad/s) the first-order leakage optimum is
            ``β = −1/α`` (placeholder 0: Table A1 does not list it).
        gaussian_g0: truncation level of the Gaussian (IQM: 0.003), σ = w / √(8 ln(1/g0)).
        readout_duration_us: readout pulse / integration window (1 µs).
        reset_wait_us: passive-reset wait between shots (398 µs default; 220 µs optimised).
        readout_sample_rate_hz: UHFQA sample rate (1.8 GSa/s).
        readout_threshold: UHFQA state-discrimination threshold (integration units).
        awg_core: HDAWG core (channel pair) that drives the qubit; outputs 2c+1 (I), 2c+2 (Q).
    """

    qubit: str = "QB3"
    drive_frequency_hz: float = 4.211e9
    readout_frequency_hz: float = 6.157e9
    pulse_duration_ns: float = 120.0
    sample_rate_hz: float = HDAWG_SAMPLE_RATE_HZ
    pi_amplitude: float = 0.5
    drag_coefficient_s: float = 0.0
    gaussian_g0: float = 0.003
    readout_duration_us: float = 1.0
    reset_wait_us: float = RESET_WAIT_DEFAULT_US
    readout_sample_rate_hz: float = UHFQA_SAMPLE_RATE_HZ
    readout_threshold: float = 0.0
    awg_core: int = 0

    def __post_init__(self):
        # Each field is checked on its own first, against the instrument's limits
        # (qjax.hardware.devices), so that no derived quantity (samples, memory) is ever
        # computed from an out-of-range value; every message names the field.
        validate.text(self.qubit, "calibration qubit")
        for name in ("drive_frequency_hz", "readout_frequency_hz", "pulse_duration_ns",
                     "sample_rate_hz", "readout_duration_us", "readout_sample_rate_hz"):
            validate.positive_float(getattr(self, name), f"calibration field {name}")
        if self.sample_rate_hz > HDAWG_MAX_SAMPLE_RATE_HZ:
            raise ValueError(f"calibration field sample_rate_hz = {self.sample_rate_hz:g} exceeds "
                             f"the HDAWG's {HDAWG_MAX_SAMPLE_RATE_HZ:g} Sa/s")
        if self.readout_sample_rate_hz > UHFQA_SAMPLE_RATE_HZ:
            raise ValueError(f"calibration field readout_sample_rate_hz = "
                             f"{self.readout_sample_rate_hz:g} exceeds the UHFQA's "
                             f"{UHFQA_SAMPLE_RATE_HZ:g} Sa/s")
        amp = _finite("pi_amplitude", self.pi_amplitude)
        if not 0 < amp <= 1:
            raise ValueError(
                f"pi_amplitude must be in (0, 1] (AWG full scale is 1), got {amp}: a π pulse "
                "that needs more than full scale cannot be played; lengthen the pulse or raise "
                "the output range")
        _finite("drag_coefficient_s", self.drag_coefficient_s)
        _finite("readout_threshold", self.readout_threshold)
        validate.in_range(self.gaussian_g0, "calibration field gaussian_g0", 0.0, 1.0,
                          lo_open=True, hi_open=True)
        validate.number(self.reset_wait_us, "calibration field reset_wait_us", lo=0.0)
        validate.integer(self.awg_core, "calibration field awg_core (HDAWG8 core)", lo=0, hi=3)
        self._check_sample_counts()

    def _check_sample_counts(self) -> None:
        """The fields' sample counts against the sequencer grid and the memories."""
        n = self.pulse_duration_ns * 1e-9 * self.sample_rate_hz
        # three waveform slots per channel in waveform mode share the waveform memory
        if 3 * n > HDAWG_WAVEFORM_MEMORY_SAMPLES:
            raise ValueError(
                f"calibration field pulse_duration_ns = {self.pulse_duration_ns:g} is {n:.4g} "
                f"samples per pulse at {self.sample_rate_hz:g} Sa/s; three pulses must fit the "
                f"HDAWG's waveform memory of {HDAWG_WAVEFORM_MEMORY_SAMPLES} samples per channel")
        if abs(n - round(n)) > 1e-6:
            raise ValueError(
                f"pulse_duration_ns={self.pulse_duration_ns} at sample_rate_hz="
                f"{self.sample_rate_hz:g} is {n:g} samples, not an integer")
        n = round(n)
        if n < WAVEFORM_MIN_LENGTH or n % WAVEFORM_GRANULARITY:
            raise ValueError(
                f"pulse of {n} samples: HDAWG waveforms must be a multiple of "
                f"{WAVEFORM_GRANULARITY} samples and at least {WAVEFORM_MIN_LENGTH}")
        m = self.readout_duration_us * 1e-6 * self.readout_sample_rate_hz
        if round(m) > UHFQA_MAX_INTEGRATION:
            raise ValueError(
                f"calibration field readout_duration_us = {self.readout_duration_us} is {m:g} "
                f"UHFQA samples; the integration holds at most {UHFQA_MAX_INTEGRATION}")
        w = self.reset_wait_us * 1e-6 * self.sample_rate_hz
        if w > MAX_PLAYZERO_SAMPLES:
            raise ValueError(
                f"calibration field reset_wait_us = {self.reset_wait_us:g} is {w:.4g} HDAWG "
                f"samples; one playZero holds at most {MAX_PLAYZERO_SAMPLES}")

    # ---- derived quantities (never stored) -------------------------------------------------
    @property
    def pulse_samples(self) -> int:
        """Samples per PRX pulse (288 for 120 ns at 2.4 GSa/s)."""
        return round(self.pulse_duration_ns * 1e-9 * self.sample_rate_hz)

    @property
    def dt_s(self) -> float:
        """HDAWG sample period in seconds."""
        return 1.0 / self.sample_rate_hz

    @property
    def readout_samples(self) -> int:
        """HDAWG samples of the readout window."""
        return math.ceil(self.readout_duration_us * 1e-6 * self.sample_rate_hz)

    @property
    def integration_samples(self) -> int:
        """UHFQA integration length in its own samples (1800 for 1 µs at 1.8 GSa/s)."""
        return round(self.readout_duration_us * 1e-6 * self.readout_sample_rate_hz)

    def reset_wait_samples(self, reset_wait_us: float | None = None) -> int:
        """HDAWG samples of the reset wait (528000 for 220 µs at 2.4 GSa/s)."""
        us = self.reset_wait_us if reset_wait_us is None else reset_wait_us
        return round(us * 1e-6 * self.sample_rate_hz)

    @property
    def rabi_hz_per_unit_amplitude(self) -> float:
        """Rabi frequency (Hz) per unit AWG amplitude, fixed by ``pi_amplitude`` and the
        pulse area: ``A_π · 2π k · Σ g · dt = π``."""
        area_s = float(gaussian_envelope(self.pulse_samples, self.gaussian_g0).sum()) * self.dt_s
        return 1.0 / (2.0 * self.pi_amplitude * area_s)

    def shot_time_s(self, reset_wait_us: float | None = None, n_pulses: int = 3) -> float:
        """Device time of one shot: ``n_pulses`` pulses + readout + reset wait (seconds)."""
        us = self.reset_wait_us if reset_wait_us is None else reset_wait_us
        return (n_pulses * self.pulse_duration_ns * 1e-9 + self.readout_duration_us * 1e-6
                + us * 1e-6)

    # ---- construction / IO -----------------------------------------------------------------
    @classmethod
    def vtt_q5(cls, *, optimised_reset: bool = True, **overrides) -> Calibration:
        """Table A1 of the paper, with the optimised 220 µs reset wait unless told otherwise."""
        wait = RESET_WAIT_OPTIMISED_US if optimised_reset else RESET_WAIT_DEFAULT_US
        return cls(**{"reset_wait_us": wait, **overrides})

    def replace(self, **changes) -> Calibration:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self, path: str | Path | None = None) -> str:
        """The record as JSON text; also written to ``path`` if given."""
        text = json.dumps(self.to_dict(), indent=2)
        if path is not None:
            Path(path).write_text(text + "\n")
        return text

    @classmethod
    def from_dict(cls, data: dict) -> Calibration:
        if not isinstance(data, dict):
            raise TypeError(f"a calibration must be a mapping, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown calibration fields {unknown}; known: {sorted(known)}")
        return cls(**data)

    @classmethod
    def from_json(cls, source: str | Path) -> Calibration:
        """From a JSON file path or a JSON string."""
        text = _read(source)
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"calibration is not valid JSON: {e}") from None
        return cls.from_dict(data)

    @classmethod
    def from_yaml(cls, source: str | Path) -> Calibration:
        """From a YAML file path or a YAML string."""
        import yaml

        try:
            data = yaml.safe_load(_read(source))
        except yaml.YAMLError as e:  # safe_load: a python/* tag is refused, never called
            where = getattr(e, "problem_mark", None)
            at = f" (line {where.line + 1}, column {where.column + 1})" if where else ""
            what = getattr(e, "problem", None) or str(e).splitlines()[0]
            raise ValueError(f"calibration is not valid YAML{at}: {what}") from None
        return cls.from_dict(data)

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """From a ``.json``, ``.yaml`` or ``.yml`` file."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"calibration file {path} does not exist")
        if path.suffix.lower() in (".yaml", ".yml"):
            return cls.from_yaml(path)
        return cls.from_json(path)


def _read(source: str | Path) -> str:
    if isinstance(source, Path):
        return source.read_text()
    text = str(source)
    if "\n" not in text and len(text) < 4096 and not text.lstrip().startswith(("{", "[")):
        p = Path(text)
        if p.is_file():
            return p.read_text()
    return text
