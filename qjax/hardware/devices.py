"""The instruments' limits: Zurich Instruments HDAWG (drive) and UHFQA (readout).

Every limit a calibration, a program or a waveform is checked against lives here, with its
source:

- HDAWG User Manual, Specifications: sample rate up to 2.4 GSa/s; waveform memory 64 MSa
  per channel (the ME option extends it; the check uses the base instrument); waveform
  length a multiple of 16 samples, at least 32 (the sequencer's ``playWave`` granularity;
  ``zhinst.core.compile_seqc`` enforces the same grid for ``placeholder``).
- UHFQA User Manual, Specifications: sample rate 1.8 GSa/s (fixed); integration weights of
  at most 4096 samples; result logger of at most 2^20 results (``qas/0/result/length``).
- HDAWG command table: at most 1024 entries (``zhinst/toolkit/resources/ct_schema_hdawg.json``,
  ``table.maxItems``).
- The sequencer's ``repeat(n)`` takes a signed 32-bit count (``zhinst.core.compile_seqc``
  refuses ``repeat(4294967295)``); ``playZero(n)`` compiles up to ``n = 2^32`` samples,
  the largest wait checked here.
"""

from __future__ import annotations

__all__ = [
    "HDAWG_MAX_SAMPLE_RATE_HZ",
    "HDAWG_SAMPLE_RATE_HZ",
    "HDAWG_WAVEFORM_MEMORY_SAMPLES",
    "MAX_CT_ENTRIES",
    "MAX_PLAYZERO_SAMPLES",
    "MAX_SHOTS",
    "UHFQA_MAX_INTEGRATION",
    "UHFQA_SAMPLE_RATE_HZ",
    "WAVEFORM_GRANULARITY",
    "WAVEFORM_MIN_LENGTH",
]

HDAWG_SAMPLE_RATE_HZ = 2.4e9
HDAWG_MAX_SAMPLE_RATE_HZ = 2.4e9
HDAWG_WAVEFORM_MEMORY_SAMPLES = 64 * 2**20  # per channel, base instrument
WAVEFORM_GRANULARITY = 16
WAVEFORM_MIN_LENGTH = 32
MAX_CT_ENTRIES = 1024
MAX_PLAYZERO_SAMPLES = 2**32
UHFQA_SAMPLE_RATE_HZ = 1.8e9
UHFQA_MAX_INTEGRATION = 4096
MAX_SHOTS = 2**20
