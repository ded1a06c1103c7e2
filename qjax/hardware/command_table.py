"""The HDAWG command table as a JSON-able dict, and its validation by zhinst-toolkit.

One entry per PRX pulse; each shot executes the entries in time order. Entries follow the
HDAWG schema (``zhinst/toolkit/resources/ct_schema_hdawg.json``, header version ``"0.2"``):
``index``, ``waveform`` (``{"index": k}`` or ``{"playZero": true, "length": n}``),
``amplitude0``/``amplitude1`` (``{"value": a}``, a ∈ [−1, 1]) and ``phase0``/``phase1``
(``{"value": deg}``). There are no ``amplitude00/01/10/11`` fields (those are the SHFSG's).

Two modes (the calibration's I on AWG channel 0, Q on channel 1):

- ``"waveforms"`` (what the paper did): each entry plays its own waveform (index = entry),
  whose samples already carry amplitude and phase; the entry sets unit amplitude and no
  phase, so the table is correct with or without the AWG's digital modulation.
- ``"ct"``: every entry plays the one fixed unit-amplitude DRAG waveform (index 0); the entry
  scales it with ``amplitude0 = amplitude1 = A_π·angle/π`` and rotates it with
  ``phase0 = φ`` and ``phase1 = φ + phase1_offset_deg`` (degrees). The phase fields act only
  with the HDAWG's digital modulation enabled on both outputs (the two sine generators
  90° apart, ``phase1_offset_deg`` fixed by the lab's IQ-mixer convention, default −90).
"""

from __future__ import annotations

import functools
import json
import re
from collections.abc import Sequence
from importlib import resources
from pathlib import Path

import numpy as np

from qjax import validate as checks  # this module's own validate() checks a whole table
from qjax.hardware.devices import MAX_CT_ENTRIES
from qjax.hardware.waveforms import check_waveform_length, wrap_angle

__all__ = [
    "DEFAULT_HEADER_VERSION",
    "HEADER_VERSION_RE",
    "MAX_ENTRIES",
    "PHASE1_OFFSET_DEG",
    "check_command_table",
    "command_table",
    "ct_entries",
    "load_offline_schema",
    "make_entry",
    "playzero_entry",
    "to_json",
    "validate",
    "wrap_degrees",
]

DEFAULT_HEADER_VERSION = "0.2"
MAX_ENTRIES = MAX_CT_ENTRIES
PHASE1_OFFSET_DEG = -90.0
HEADER_VERSION_RE = re.compile(r"^\d{1,3}\.\d{1,3}(\.\d{1,3})?$")  # "0.2", "1.2.0"
OFFLINE_CHECK = "qjax's structural check (amplitudes, phases, indices, fields)"


def wrap_degrees(x):
    """Wrap degrees to (−180, 180]: :func:`qjax.quantum.prx.wrap_angle` at 180."""
    return wrap_angle(x, 180.0)


def _amp(value: float, where: str) -> float:
    return checks.in_range(float(value), f"{where}: amplitude (AWG full scale)", -1.0, 1.0)


def make_entry(index: int, *, waveform: int, amplitude: float | None = None,
               phase_deg: float | None = None,
               phase1_offset_deg: float = PHASE1_OFFSET_DEG) -> dict:
    """One entry that plays waveform slot ``waveform``.

    Args:
        index: entry index, 0..1023.
        waveform: the ``assignWaveIndex`` index it plays.
        amplitude: scaling of both channels in [−1, 1] (``None``: leave the register alone).
        phase_deg: phase of sine generator 0 in degrees (``None``: no phase fields); sine
            generator 1 gets ``phase_deg + phase1_offset_deg``.
    """
    _index(index)
    checks.integer(waveform, f"entry {index}: waveform index", lo=0, hi=65535)
    entry: dict = {"index": int(index), "waveform": {"index": int(waveform)}}
    if amplitude is not None:
        a = _amp(amplitude, f"entry {index}")
        entry["amplitude0"] = {"value": a}
        entry["amplitude1"] = {"value": a}
    if phase_deg is not None:
        p = checks.finite(float(phase_deg), f"entry {index}: phase")
        entry["phase0"] = {"value": wrap_degrees(p)}
        entry["phase1"] = {"value": wrap_degrees(p + phase1_offset_deg)}
    return entry


def playzero_entry(index: int, length: int) -> dict:
    """An entry that plays ``length`` zero samples (a multiple of 16, ≥ 32)."""
    _index(index)
    return {"index": int(index),
            "waveform": {"playZero": True, "length": check_waveform_length(length)}}


def _index(index) -> None:
    checks.integer(index, "command-table entry index", lo=0, hi=MAX_ENTRIES - 1)


def command_table(entries: Sequence[dict], *, header_version: str = DEFAULT_HEADER_VERSION,
                  user_string: str | None = None, partial: bool | None = None) -> dict:
    """Wrap entries into a table ``{"header": {...}, "table": [...]}`` (≤ 1024 entries)."""
    entries = list(entries)
    if len(entries) > MAX_ENTRIES:
        raise ValueError(
            f"a command table holds at most {MAX_ENTRIES} entries, got {len(entries)}")
    if not isinstance(header_version, str) or not HEADER_VERSION_RE.match(header_version):
        raise ValueError(f"command-table header version must look like 0.2 or 1.2.0, got "
                         f"{header_version!r}")
    header: dict = {"version": header_version}
    if user_string is not None:
        if len(user_string) > 30:
            raise ValueError("command-table userString holds at most 30 characters")
        header["userString"] = user_string
    if partial is not None:
        header["partial"] = bool(partial)
    seen = [e["index"] for e in entries]
    if len(set(seen)) != len(seen):
        raise ValueError(f"duplicate command-table entry indices: {seen}")
    return {"header": header, "table": entries}


def ct_entries(amplitudes, phases_rad, *, mode: str,
               phase1_offset_deg: float = PHASE1_OFFSET_DEG) -> list[dict]:
    """The entries of one control step, one per pulse, indices 0..p−1.

    Args:
        amplitudes: ``(p,)`` pulse amplitudes ``A_π·angle/π`` (used in CT mode).
        phases_rad: ``(p,)`` pulse phases in radians (used in CT mode).
        mode: ``"waveforms"`` (entry k plays waveform k at unit amplitude, no phase) or
            ``"ct"`` (all play waveform 0, scaled and phased by the entry).
    """
    if mode == "waveforms":
        return [{"index": k, "waveform": {"index": k},
                 "amplitude0": {"value": 1.0}, "amplitude1": {"value": 1.0}}
                for k in range(len(amplitudes))]
    if mode == "ct":
        deg = np.degrees(np.asarray(phases_rad, dtype=float))
        out = []
        for k, (a, p) in enumerate(zip(amplitudes, deg, strict=True)):
            a = _amp(a, f"entry {k}")
            checks.finite(p, f"entry {k}: phase")
            out.append({"index": k, "waveform": {"index": 0},
                        "amplitude0": {"value": a}, "amplitude1": {"value": a},
                        "phase0": {"value": wrap_degrees(p)},
                        "phase1": {"value": wrap_degrees(p + phase1_offset_deg)}})
        return out
    return checks.choice(mode, "mode", ("waveforms", "ct"))  # raises: neither mode


def check_command_table(table: dict) -> None:
    """Our own structural checks (cheap; per step): the shapes a device would refuse.

    Every ``amplitude*`` and ``phase*`` value must be a finite number (amplitudes in
    [−1, 1]): a NaN or an infinity is refused here, before any JSON is written or uploaded.
    """
    if not isinstance(table, dict) or "header" not in table:
        raise ValueError("a command table is a dict with a 'header' (and a 'table')")
    entries = table.get("table", [])
    if not isinstance(entries, list):
        raise ValueError("a command table's 'table' is a list of entries")  # noqa: TRY004
    if len(entries) > MAX_ENTRIES:
        raise ValueError(f"a command table holds at most {MAX_ENTRIES} entries, got {len(entries)}")
    for e in entries:
        if not isinstance(e, dict):
            raise ValueError(f"a command-table entry is a dict, got {type(e).__name__}")  # noqa: TRY004
        _index(e.get("index"))
        for key in e:
            if key.startswith("amplitude") and key not in ("amplitude0", "amplitude1"):
                raise ValueError(f"entry {e['index']}: {key} is not an HDAWG field "
                                 "(amplitude00/01/10/11 are the SHFSG's)")
            if key in ("amplitude0", "amplitude1", "phase0", "phase1"):
                _finite_value(e[key], f"entry {e['index']} {key}")
            if key.startswith("amplitude"):
                _amp(e[key]["value"], f"entry {e['index']} {key}")


def _finite_value(field, where: str) -> None:
    value = field.get("value") if isinstance(field, dict) else None
    checks.finite(value, f"{where}: value")


def to_json(table: dict) -> str:
    """Compact JSON text as uploaded to ``awgs/n/commandtable/data`` (refuses NaN/inf)."""
    return json.dumps(table, separators=(",", ":"), allow_nan=False)


@functools.cache
def _offline_schema_text() -> str:
    ref = resources.files("zhinst.toolkit") / "resources" / "ct_schema_hdawg.json"
    return ref.read_text()


def load_offline_schema() -> dict:
    """zhinst-toolkit's bundled HDAWG command-table schema (header version "0.2").

    Raises:
        ImportError: zhinst-toolkit is not installed (``pip install 'qjax[zhinst]'``).
    """
    return json.loads(_offline_schema_text())


def validate(table: dict, schema: dict | str | Path | None = None) -> str:
    """Check ``table`` (our structural checks), then with ``zhinst.toolkit.CommandTable``
    against ``schema`` where zhinst-toolkit is installed.

    Args:
        table: the command-table dict.
        schema: a schema dict (e.g. the one a connected device reports), a path to one, or
            ``None`` for zhinst-toolkit's offline HDAWG schema.
    Returns:
        What validated the table, in words (for the command's output): zhinst-toolkit's
        schema, or only :data:`OFFLINE_CHECK` when zhinst-toolkit is not installed and no
        schema was given.
    Raises:
        ValueError: the table does not validate (the message is the validator's).
        ImportError: a schema was given but zhinst-toolkit is not installed.
    """
    check_command_table(table)
    try:
        from zhinst.toolkit import CommandTable
    except ImportError:
        if schema is not None:
            raise ImportError("validating against a device schema needs zhinst-toolkit: "
                              "pip install 'qjax[zhinst]'") from None
        return (f"{OFFLINE_CHECK}; zhinst-toolkit is not installed, so not its schema "
                "(pip install 'qjax[zhinst]')")
    where = "zhinst-toolkit's offline HDAWG schema"
    if schema is None:
        schema = load_offline_schema()
    elif isinstance(schema, (str, Path)):
        where = f"the schema {schema}"
        schema = json.loads(Path(schema).read_text())
    else:
        where = "the given schema"
    try:
        ct = CommandTable(schema)
        ct.update(table)
        ct.is_valid(raise_for_invalid=True)
    except Exception as e:  # zhinst raises ValidationError / its own types
        raise ValueError(f"command table does not validate against the schema: {e}") from e
    return f"{OFFLINE_CHECK} and zhinst-toolkit's CommandTable against {where}"
