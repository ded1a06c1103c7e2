"""Latency model of one control step on the low-level path, fitted to the paper's Table 2.

One iteration (one policy evaluation = one circuit at ``N`` shots) costs

    t(N) = t_host                                  host compile (policy, PRX, waveforms, CT)
         + B / R + n_tr · t_tr                     upload: bytes over the link + round trips
         + N · (3 · t_pulse + t_ro + t_reset)      the shots themselves (device physics)
         + N · t_shot                              per-shot overhead beyond the physics
         + N · b_res / R                           result readback (one float per shot)

with ``B`` the bytes written per step (waveforms + command-table JSON), ``R`` the link rate,
``n_tr`` the round trips to the data server per step (waveform write, CT upload, CT status,
result-logger arm, UHFQA enable, HDAWG enable, wait-done poll, result read: 8 in waveform
mode, 7 in CT-only mode; :data:`WAVEFORM_MODE_TRANSFERS`) and ``t_tr`` the latency of one.

Only the intercept and the slope of ``t(N)`` are identifiable from Table 2, so the fit has two
free parameters: ``transfer_latency_s`` (the intercept minus the host and byte terms, divided
by ``n_tr``) and ``shot_overhead_s`` (the slope minus the physics). Least squares in time on
the low-level column (6.23, 5.62, 4.28, 2.71 iter/s at 128/256/512/1024 shots) gives
121.3 ms + 237.5 µs/shot. With the 220 µs optimised reset the physics is 221.36 µs/shot and
the overhead is +15.7 µs/shot; with the 398 µs default it would be 399.36 µs/shot, more than the
measured 237.5 µs slope (a negative overhead of −162 µs/shot, impossible). Table 2 therefore
ran at the 220 µs reset wait. The IQM-stack column (≈ 0.144 iter/s) is one fitted fixed cost
(≈ 6.87 s: SeqC recompile and full re-upload every step) plus the same per-shot cost.

Every parameter can be overridden from a JSON file (:meth:`LatencyModel.from_json`).
``python -m qjax.hardware.timing`` (:mod:`qjax.hardware.cli.timing`) prints, per shot count,
the paper's rate, the model, the physical ceiling and the what-ifs (CT-only upload,
398 → 220 µs reset, active reset, restless measurement, and what it takes to reach the
tens-of-Hz goal), and writes a figure. Host-side numpy only.
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from qjax import validate
from qjax.hardware.zhinst_plan import (
    CT_MODE_TRANSFERS,
    WAVEFORM_MODE_TRANSFERS,
    step_round_trips,
)

__all__ = [
    "CT_MODE_TRANSFERS",
    "PAPER_IQM_STACK_HZ",
    "PAPER_IQM_STACK_STD_HZ",
    "PAPER_LOW_LEVEL_HZ",
    "PAPER_LOW_LEVEL_STD_HZ",
    "PAPER_SHOTS",
    "RESET_SCHEMES_S",
    "WAVEFORM_MODE_TRANSFERS",
    "Fit",
    "LatencyModel",
    "ShotPhysics",
    "StepTraffic",
    "fit_fixed_cost",
    "fit_low_level",
    "iqm_stack_s",
    "lean_loop_rates",
    "max_fixed_overhead_s",
    "max_shots",
    "measure_default_step_s",
    "measure_host_compile_s",
    "program_model",
    "scenarios",
]

# ---- the paper's Table 2 (iterations per second, mean ± std over five runs of ten episodes) ---
PAPER_SHOTS = (128, 256, 512, 1024)
PAPER_LOW_LEVEL_HZ = (6.23, 5.62, 4.28, 2.71)
PAPER_LOW_LEVEL_STD_HZ = (0.01, 0.00, 0.01, 0.01)
PAPER_IQM_STACK_HZ = (0.144, 0.143, 0.142, 0.144)
PAPER_IQM_STACK_STD_HZ = (0.001, 0.001, 0.001, 0.002)

_PULSES = 3  # the PQC compiles to three PRX pulses
_RAW_BYTES_PER_SAMPLE_PAIR = 4  # HDAWG native format: interleaved uint16 I and Q
_CT_JSON_BYTES = 305  # the three-entry waveform-mode table, compact JSON (StepCompiler)


def _pos(name: str, value, *, strict: bool = False) -> float:
    """A finite number ``> 0`` (``strict``) or ``>= 0``: :mod:`qjax.validate`'s check."""
    return validate.number(value, name, lo=0.0, lo_open=strict)


@dataclass(frozen=True, kw_only=True)
class ShotPhysics:
    """Device time of one shot: the three PRX pulses, the readout, the reset wait.

    Attributes:
        n_pulses: drive pulses per shot (3 for this circuit).
        pulse_duration_s: one PRX pulse (120 ns).
        readout_duration_s: readout window (1 µs).
        reset_wait_s: passive reset wait between shots (220 µs: what Table 2 ran at, see the
            module docstring; 398 µs is VTT Q5's default). 0 for restless measurement.
    """

    n_pulses: int = _PULSES
    pulse_duration_s: float = 120e-9
    readout_duration_s: float = 1e-6
    reset_wait_s: float = 220e-6

    def __post_init__(self):
        validate.nonneg_int(self.n_pulses, "n_pulses")
        _pos("pulse_duration_s", self.pulse_duration_s)
        _pos("readout_duration_s", self.readout_duration_s)
        _pos("reset_wait_s", self.reset_wait_s)

    @property
    def shot_s(self) -> float:
        """Seconds per shot: ``n_pulses · pulse + readout + reset``."""
        return self.n_pulses * self.pulse_duration_s + self.readout_duration_s + self.reset_wait_s

    @classmethod
    def from_calibration(cls, cal, *, reset_wait_us: float | None = None) -> ShotPhysics:
        """From a :class:`qjax.hardware.calibration.Calibration` (duck-typed: reads
        ``pulse_duration_ns``, ``readout_duration_us``, ``reset_wait_us``)."""
        wait = cal.reset_wait_us if reset_wait_us is None else reset_wait_us
        return cls(pulse_duration_s=cal.pulse_duration_ns * 1e-9,
                   readout_duration_s=cal.readout_duration_us * 1e-6,
                   reset_wait_s=wait * 1e-6)


@dataclass(frozen=True, kw_only=True)
class StepTraffic:
    """What one control step sends to the instruments.

    Attributes:
        waveform_bytes: waveform samples written per step (native HDAWG format; 0 in
            CT-only mode, where one fixed waveform is uploaded once at setup).
        command_table_bytes: command-table JSON written per step.
        transfers: names of the round trips to the data server per step.
    """

    waveform_bytes: int = _PULSES * 288 * _RAW_BYTES_PER_SAMPLE_PAIR
    command_table_bytes: int = _CT_JSON_BYTES
    transfers: tuple[str, ...] = WAVEFORM_MODE_TRANSFERS

    def __post_init__(self):
        for name in ("waveform_bytes", "command_table_bytes"):
            validate.nonneg_int(getattr(self, name), name)
        object.__setattr__(self, "transfers", tuple(str(t) for t in self.transfers))

    @property
    def bytes(self) -> int:
        """Bytes uploaded per step."""
        return self.waveform_bytes + self.command_table_bytes

    @property
    def n_transfers(self) -> int:
        """Round trips per step."""
        return len(self.transfers)

    @classmethod
    def waveform_mode(cls, *, pulse_samples: int = 288,
                      command_table_bytes: int = _CT_JSON_BYTES,
                      plan: str = "sequential", n_pulses: int = _PULSES) -> StepTraffic:
        """The paper's path: new I/Q waveforms (three; ``n_pulses`` for another circuit) and
        a new command table per step, with the round trips of the zhinst backend's ``plan``
        (``"sequential"``: the paper's loop, what Table 2 is fitted with; ``"lean"``: two)."""
        return cls(waveform_bytes=n_pulses * pulse_samples * _RAW_BYTES_PER_SAMPLE_PAIR,
                   command_table_bytes=command_table_bytes,
                   transfers=step_round_trips(plan, "waveforms"))

    @classmethod
    def ct_mode(cls, *, command_table_bytes: int = _CT_JSON_BYTES,
                plan: str = "sequential") -> StepTraffic:
        """CT-only upload: amplitude and phase per entry, no waveform write."""
        return cls(waveform_bytes=0, command_table_bytes=command_table_bytes,
                   transfers=step_round_trips(plan, "ct"))


@dataclass(frozen=True, kw_only=True)
class LatencyModel:
    """Per-iteration time of the low-level path (module docstring for the equation).

    Attributes:
        host_compile_s: host time per step to build the artifacts (policy, PRX, waveforms,
            command table, serialisation); measured (:func:`measure_host_compile_s`) or given.
        link_rate_bytes_per_s: effective host → instrument rate of vector writes (assumed
            10 MB/s; at ≈ 4 kB per step the byte term is < 0.5 ms, so the fit barely
            depends on it).
        transfer_latency_s: latency of one round trip to the data server (fitted).
        shot_overhead_s: per-shot time beyond the physics (fitted): trigger and readout
            latencies, sequencer loop overhead.
        result_bytes_per_shot: readback bytes per shot (one float32 result per shot).
        physics: per-shot device time.
        traffic: bytes and round trips per step.
    """

    host_compile_s: float = 1.0e-3
    link_rate_bytes_per_s: float = 10e6
    transfer_latency_s: float = 14.99e-3
    shot_overhead_s: float = 15.7e-6
    result_bytes_per_shot: int = 4
    physics: ShotPhysics = dataclasses.field(default_factory=ShotPhysics)
    traffic: StepTraffic = dataclasses.field(default_factory=StepTraffic)

    def __post_init__(self):
        _pos("host_compile_s", self.host_compile_s)
        _pos("link_rate_bytes_per_s", self.link_rate_bytes_per_s, strict=True)
        _pos("transfer_latency_s", self.transfer_latency_s)
        # a fitted overhead may come out slightly negative; the physics may not
        if not math.isfinite(float(self.shot_overhead_s)):
            raise ValueError(f"shot_overhead_s must be finite, got {self.shot_overhead_s}")
        _pos("result_bytes_per_shot", self.result_bytes_per_shot)

    # ---- the model ---------------------------------------------------------------------
    def fixed_s(self) -> float:
        """Shot-independent part: host + bytes / rate + round trips."""
        return (self.host_compile_s + self.traffic.bytes / self.link_rate_bytes_per_s
                + self.traffic.n_transfers * self.transfer_latency_s)

    def per_shot_s(self) -> float:
        """Marginal seconds per shot: physics + overhead + readback bytes."""
        return (self.physics.shot_s + self.shot_overhead_s
                + self.result_bytes_per_shot / self.link_rate_bytes_per_s)

    def breakdown(self, shots: int) -> dict[str, float]:
        """The terms of ``t(shots)`` in seconds, keyed by name (they sum to the total)."""
        shots = _shots(shots)
        return {
            "host compile": self.host_compile_s,
            "upload bytes": self.traffic.bytes / self.link_rate_bytes_per_s,
            "round trips": self.traffic.n_transfers * self.transfer_latency_s,
            "shots (physics)": shots * self.physics.shot_s,
            "shot overhead": shots * self.shot_overhead_s,
            "readback bytes": shots * self.result_bytes_per_shot / self.link_rate_bytes_per_s,
        }

    def iteration_s(self, shots) -> np.ndarray:
        """Seconds per iteration at each shot count (array-valued)."""
        n = np.asarray(shots, dtype=float)
        return self.fixed_s() + n * self.per_shot_s()

    def rate_hz(self, shots) -> np.ndarray:
        """Iterations per second."""
        return 1.0 / self.iteration_s(shots)

    def ceiling_hz(self, shots) -> np.ndarray:
        """Physical ceiling: the shots alone, no host, link or per-shot overhead."""
        return 1.0 / (np.asarray(shots, dtype=float) * self.physics.shot_s)

    # ---- construction / IO --------------------------------------------------------------
    def replace(self, **changes) -> LatencyModel:
        """A copy with some fields changed; ``physics``/``traffic`` accept dicts of changes."""
        for key in ("physics", "traffic"):
            if isinstance(changes.get(key), dict):
                changes[key] = dataclasses.replace(getattr(self, key), **changes[key])
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["traffic"]["transfers"] = list(self.traffic.transfers)
        return d

    @classmethod
    def from_dict(cls, data: dict, *, base: LatencyModel | None = None) -> LatencyModel:
        """Overrides on top of ``base`` (default: the fitted defaults); unknown keys refused."""
        if not isinstance(data, dict):
            raise TypeError(f"latency parameters must be a mapping, got {type(data).__name__}")
        base = cls() if base is None else base
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown latency-model fields {unknown}; known: {sorted(known)}")
        for key, sub in (("physics", ShotPhysics), ("traffic", StepTraffic)):
            if key in data:
                if not isinstance(data[key], dict):
                    raise ValueError(f"latency-model field {key} must be a mapping")
                sub_known = {f.name for f in dataclasses.fields(sub)}
                bad = sorted(set(data[key]) - sub_known)
                if bad:
                    raise ValueError(f"unknown {key} fields {bad}; known: {sorted(sub_known)}")
        return base.replace(**dict(data))

    @classmethod
    def from_json(cls, source: str | Path, *, base: LatencyModel | None = None) -> LatencyModel:
        """From a JSON file (or JSON text) of overrides, e.g. a lab's measured link latency::

            {"transfer_latency_s": 0.004, "physics": {"reset_wait_s": 5e-6}}
        """
        path = Path(source)
        text = path.read_text() if path.suffix == ".json" or path.is_file() else str(source)
        try:
            data = json.loads(text)
        except json.JSONDecodeError as e:
            raise ValueError(f"latency parameters are not valid JSON ({source}): {e}") from None
        return cls.from_dict(data, base=base)


def _shots(shots) -> int:
    validate.array_in_range(shots, "shots", lo=1, whole=True)  # 8 or 8.0
    return int(shots)


# ---- fitting -------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class Fit:
    """A least-squares fit of ``t(N) = a + b N`` to measured rates.

    Attributes:
        model: the latency model with the fitted parameters.
        intercept_s, slope_s: ``a`` (seconds) and ``b`` (seconds per shot).
        intercept_std_s, slope_std_s: their standard errors from the residual scatter
            (NaN with fewer than three points).
        shots: the shot counts fitted.
        measured_hz, model_hz: the measured and fitted rates.
        residual_s: measured minus model iteration time (seconds).
    """

    model: LatencyModel
    intercept_s: float
    slope_s: float
    intercept_std_s: float
    slope_std_s: float
    shots: tuple[int, ...]
    measured_hz: tuple[float, ...]
    model_hz: tuple[float, ...]
    residual_s: tuple[float, ...]

    @property
    def residual_hz(self) -> tuple[float, ...]:
        """Measured minus model rate."""
        return tuple(m - f for m, f in zip(self.measured_hz, self.model_hz, strict=True))

    @property
    def rms_residual_s(self) -> float:
        return float(np.sqrt(np.mean(np.square(self.residual_s))))


def _check_series(shots, rates_hz):
    n = np.asarray([_shots(s) for s in shots], dtype=float)
    r = np.asarray(rates_hz, dtype=float)
    if n.shape != r.shape or n.ndim != 1 or len(n) < 2:
        raise ValueError(f"need >= 2 matching shot counts and rates, got {n.shape}, {r.shape}")
    if not np.all(np.isfinite(r)) or np.any(r <= 0):
        raise ValueError(f"rates must be finite and > 0, got {r.tolist()}")
    return n, r


def fit_low_level(shots: Sequence[int] = PAPER_SHOTS,
                  rates_hz: Sequence[float] = PAPER_LOW_LEVEL_HZ, *,
                  base: LatencyModel | None = None) -> Fit:
    """Fit ``transfer_latency_s`` and ``shot_overhead_s`` by least squares in time.

    The host, byte, and physics terms are taken from ``base`` (given, not fitted): the
    intercept minus them is shared out over ``base.traffic.n_transfers`` round trips and the
    slope minus the physics is the per-shot overhead.

    Args:
        shots: shot counts (default: Table 2's 128, 256, 512, 1024).
        rates_hz: measured iterations per second (default: Table 2's low-level column).
        base: the model whose given parameters are kept (default: :class:`LatencyModel`).
    Returns:
        The :class:`Fit`.
    Raises:
        ValueError: if the intercept is smaller than the given host + byte terms (the fixed
            parameters are inconsistent with the data).
    """
    base = LatencyModel() if base is None else base
    n, r = _check_series(shots, rates_hz)
    t = 1.0 / r
    a, b, sa, sb = _ols(n, t)
    byte_s = base.traffic.bytes / base.link_rate_bytes_per_s
    rest = a - base.host_compile_s - byte_s
    if rest < 0:
        raise ValueError(
            f"fitted fixed cost {a * 1e3:.2f} ms is below the given host compile "
            f"{base.host_compile_s * 1e3:.2f} ms + upload {byte_s * 1e3:.2f} ms")
    latency = rest / max(base.traffic.n_transfers, 1)
    overhead = b - base.physics.shot_s - base.result_bytes_per_shot / base.link_rate_bytes_per_s
    model = base.replace(transfer_latency_s=latency, shot_overhead_s=overhead)
    return _make_fit(model, a, b, sa, sb, n, r)


def fit_fixed_cost(shots: Sequence[int] = PAPER_SHOTS,
                   rates_hz: Sequence[float] = PAPER_IQM_STACK_HZ, *,
                   per_shot_s: float) -> tuple[float, float, tuple[float, ...]]:
    """Fit only the fixed cost ``a`` of ``t(N) = a + N · per_shot_s`` (the IQM stack).

    Returns:
        ``(a_s, a_std_s, residual_s)``: the fixed seconds per iteration, its standard error,
        and measured minus model time per point.
    """
    n, r = _check_series(shots, rates_hz)
    t = 1.0 / r - n * per_shot_s
    a = float(np.mean(t))
    res = tuple(float(v) for v in (t - a))
    std = float(np.std(t, ddof=1) / np.sqrt(len(t))) if len(t) > 1 else float("nan")
    return a, std, res


def _ols(n, t):
    design = np.stack([np.ones_like(n), n], 1)
    coef, *_ = np.linalg.lstsq(design, t, rcond=None)
    dof = len(n) - 2
    if dof > 0:
        s2 = float(np.sum((t - design @ coef) ** 2)) / dof
        cov = s2 * np.linalg.inv(design.T @ design)
        sa, sb = float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))
    else:
        sa = sb = float("nan")
    return float(coef[0]), float(coef[1]), sa, sb


def _make_fit(model, a, b, sa, sb, n, r):
    pred = 1.0 / (a + b * n)
    return Fit(model=model, intercept_s=a, slope_s=b, intercept_std_s=sa, slope_std_s=sb,
               shots=tuple(int(v) for v in n), measured_hz=tuple(float(v) for v in r),
               model_hz=tuple(float(v) for v in pred),
               residual_s=tuple(float(v) for v in (1.0 / r - (a + b * n))))


def program_model(program, *, base: LatencyModel | None = None) -> LatencyModel:
    """The low-level model of a :class:`qjax.hardware.backend.Program`: its pulses, readout
    and reset wait (calibration + ``program.reset_wait_us``) and its mode's traffic (CT-only
    in ``"ct"`` mode), with the other parameters from ``base`` (default: the fitted ones)."""
    base = LatencyModel() if base is None else base
    physics = dataclasses.replace(
        ShotPhysics.from_calibration(program.calibration, reset_wait_us=program.reset_wait_us),
        n_pulses=len(program.sequence))
    ct_bytes = base.traffic.command_table_bytes
    traffic = StepTraffic.ct_mode(command_table_bytes=ct_bytes) if program.mode == "ct" else \
        StepTraffic.waveform_mode(pulse_samples=program.waveform_length,
                                  command_table_bytes=ct_bytes,
                                  n_pulses=len(program.sequence))
    return base.replace(physics=physics, traffic=traffic)


def iqm_stack_s(shots, model: LatencyModel | None = None) -> np.ndarray:
    """Seconds per iteration of the paper's VTT Q5 IQM stack at ``shots``.

    The fixed cost is fitted to Table 2's IQM column (:func:`fit_fixed_cost`, with the
    per-shot cost of the fitted default model, i.e. the 220 µs reset Table 2 ran at); the
    shots then cost ``model.per_shot_s()`` each (default: the fitted model).
    """
    fixed = fit_fixed_cost(per_shot_s=LatencyModel().per_shot_s())[0]
    per = (LatencyModel() if model is None else model).per_shot_s()
    return fixed + np.asarray(shots, dtype=float) * per


# ---- what-ifs ------------------------------------------------------------------------------
def scenarios(model: LatencyModel, *, default_reset_s: float = 398e-6,
              optimised_reset_s: float = 220e-6,
              active_reset_s: float = 5e-6) -> dict[str, LatencyModel]:
    """The paper's Discussion as models, each one change away from ``model``.

    Returns:
        ``{name: LatencyModel}``: ``"fitted (paper)"``; ``"CT-only upload"`` (no waveform
        write); ``"reset 398 us"`` and ``"reset 220 us"`` (passive waits); ``"active reset"``
        (``active_reset_s`` in place of the wait, e.g. a measure-and-flip of a few µs);
        ``"restless"`` (no reset at all); ``"restless + CT-only"``.
    """
    ct = StepTraffic.ct_mode(command_table_bytes=model.traffic.command_table_bytes)
    phys = model.physics
    return {
        "fitted (paper)": model,
        "CT-only upload": model.replace(traffic=ct),
        "reset 398 us": model.replace(physics=dataclasses.replace(phys,
                                                                  reset_wait_s=default_reset_s)),
        "reset 220 us": model.replace(physics=dataclasses.replace(phys,
                                                                  reset_wait_s=optimised_reset_s)),
        "active reset": model.replace(physics=dataclasses.replace(phys,
                                                                  reset_wait_s=active_reset_s)),
        "restless": model.replace(physics=dataclasses.replace(phys, reset_wait_s=0.0)),
        "restless + CT-only": model.replace(
            traffic=ct, physics=dataclasses.replace(phys, reset_wait_s=0.0)),
    }


RESET_SCHEMES_S = {"reset 398 us": 398e-6, "reset 220 us": 220e-6, "active reset": 5e-6,
                   "restless": 0.0}


def lean_loop_rates(model: LatencyModel, *, shots: Sequence[int] = PAPER_SHOTS,
                    round_trips_s: Sequence[float] = (14.99e-3, 1e-3),
                    resets_s: dict[str, float] | None = None,
                    mode: str = "waveforms") -> dict[str, dict[float, dict[int, float]]]:
    """Iterations/s of the zhinst backend's lean plan (its round-trip count read from
    :func:`qjax.hardware.zhinst_plan.step_round_trips`), per reset scheme, round-trip
    latency and shot count; host, bytes and per-shot overhead are ``model``'s.

    Returns:
        ``{scheme: {round_trip_s: {shots: rate_hz}}}``.
    """
    resets_s = RESET_SCHEMES_S if resets_s is None else resets_s
    traffic = dataclasses.replace(model.traffic, transfers=step_round_trips("lean", mode))
    if mode == "ct":
        traffic = dataclasses.replace(traffic, waveform_bytes=0)
    out: dict = {}
    for name, reset in resets_s.items():
        physics = dataclasses.replace(model.physics, reset_wait_s=_pos("reset", reset))
        out[name] = {}
        for rt in round_trips_s:
            m = model.replace(traffic=traffic, physics=physics,
                              transfer_latency_s=_pos("round trip", rt))
            out[name][float(rt)] = {int(n): float(m.rate_hz(_shots(n))) for n in shots}
    return out


def max_fixed_overhead_s(model: LatencyModel, *, shots: int, target_hz: float,
                         with_shot_overhead: bool = True) -> float:
    """Largest shot-independent cost (host + upload + round trips) that still reaches
    ``target_hz`` at ``shots``; negative when the shots alone are too slow."""
    per = model.per_shot_s() if with_shot_overhead else model.physics.shot_s
    return 1.0 / _pos("target_hz", target_hz, strict=True) - _shots(shots) * per


def max_shots(model: LatencyModel, *, target_hz: float) -> int:
    """Largest shot count at which ``model`` still reaches ``target_hz`` (0 if none)."""
    spare = 1.0 / _pos("target_hz", target_hz, strict=True) - model.fixed_s()
    return max(math.floor(spare / model.per_shot_s()), 0) if spare > 0 else 0


def measure_host_compile_s(build: Callable[[], object], *, repeats: int = 200,
                           warmup: int = 5) -> float:
    """Median wall time (seconds) of ``build()``, e.g. one step's artifact compilation."""
    for _ in range(max(warmup, 0)):
        build()
    times = []
    for _ in range(_shots(repeats)):
        t0 = time.perf_counter()
        build()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def measure_default_step_s(calibration=None) -> float:
    """Host compile of one waveform-mode step (PRX, DRAG waveforms, command table, JSON)
    with :class:`qjax.hardware.compile.StepCompiler`, measured here (median, seconds)."""
    from qjax.hardware.compile import StepCompiler

    comp = StepCompiler(calibration, mode="waveforms")
    rng = np.random.default_rng(0)
    betas = rng.uniform(-1.2, 1.2, (64, 3))
    state = {"k": 0}

    def build():
        state["k"] = (state["k"] + 1) % len(betas)
        comp.compile(betas[state["k"]], 0.7)

    return measure_host_compile_s(build)


if __name__ == "__main__":
    from qjax.hardware.cli.timing import main

    raise SystemExit(main())
