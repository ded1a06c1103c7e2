"""Shared helpers for the benchmarks: timing, peers that may be missing, JSON output.

Every benchmark measures qjax and its peers *in the same process* and prints the ratio,
because on a shared machine ratios are far steadier than absolute numbers. Timings are the
median of several repeats after a warm-up (calls of microseconds timed in samples of many
back-to-back calls, the two peers of a ratio in alternating rounds: :func:`time_pair`);
compile time is measured separately (ahead of time, ``jit(f).lower(...).compile()``) and
never mixed into a throughput figure.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as _dt
import importlib
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "PairTiming",
    "Timing",
    "base_parser",
    "environment_info",
    "fmt_rate",
    "fmt_ratio",
    "optional_import",
    "skip_line",
    "time_call",
    "time_compile",
    "time_pair",
    "write_json",
]

DEFAULT_OUT_DIR = Path("runs/benchmarks")


@dataclasses.dataclass(frozen=True)
class Timing:
    """Wall-clock seconds of ``repeats`` calls after warm-up (``median`` is the figure used)."""

    median: float
    best: float
    worst: float
    repeats: int
    samples: tuple[float, ...]

    def as_dict(self) -> dict[str, Any]:
        return {"median_s": self.median, "best_s": self.best, "worst_s": self.worst,
                "repeats": self.repeats, "samples_s": list(self.samples)}


def time_call(fn: Callable[[], Any], *, repeats: int = 5, warmup: int = 1) -> Timing:
    """Time ``fn()`` (which must block until its result is ready) ``repeats`` times.

    Args:
        fn: zero-argument callable; for JAX results wrap it so it calls
            ``jax.block_until_ready`` on what it returns.
        repeats: timed calls; the median is the figure reported.
        warmup: untimed calls first (compilation, caches).
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    for _ in range(warmup):
        fn()
    return _timing([_per_call(fn, 1) for _ in range(repeats)])


def _calls_per_sample(fn: Callable[[], Any], min_sample_s: float) -> int:
    """How many back-to-back calls of ``fn`` make one timed sample of at least
    ``min_sample_s`` (one untimed call measures a call)."""
    t0 = time.perf_counter()
    fn()
    return max(1, math.ceil(min_sample_s / max(time.perf_counter() - t0, 1e-9)))


def _per_call(fn: Callable[[], Any], calls: int) -> float:
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    return (time.perf_counter() - t0) / calls


def _timing(samples: list[float]) -> Timing:
    return Timing(median=statistics.median(samples), best=min(samples), worst=max(samples),
                  repeats=len(samples), samples=tuple(samples))


@dataclasses.dataclass(frozen=True)
class PairTiming:
    """Seconds per call of two peers timed in alternating rounds (:func:`time_pair`).

    ``ratio`` is the median over rounds of ``b``'s time per call over ``a``'s in the same
    round (how many times faster ``a`` is), ``ratio_min`` / ``ratio_max`` its range.
    """

    a: Timing
    b: Timing | None
    ratio: float
    ratio_min: float
    ratio_max: float


def time_pair(fa: Callable[[], Any], fb: Callable[[], Any] | None, *, repeats: int = 5,
              min_sample_s: float = 0.1, warmup: int = 1) -> PairTiming:
    """Time two peers (each call must block until its result is ready) in ``repeats``
    alternating rounds: a sample of ``fa``, then one of ``fb``, each of enough back-to-back
    calls to last at least ``min_sample_s``, reported per call. A load swing then hits both
    samples of a round, and the ratio is taken within each round. ``fb`` None times ``fa``
    alone (``b`` None, ratios NaN)."""
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    fns = [f for f in (fa, fb) if f is not None]
    for _ in range(warmup):
        for f in fns:
            f()
    calls = [_calls_per_sample(f, min_sample_s) for f in fns]
    samples = [[] for _ in fns]
    for _ in range(repeats):
        for f, n, out in zip(fns, calls, samples):
            out.append(_per_call(f, n))
    if fb is None:
        return PairTiming(a=_timing(samples[0]), b=None, ratio=math.nan, ratio_min=math.nan,
                          ratio_max=math.nan)
    ratios = [b / a for a, b in zip(*samples)]
    return PairTiming(a=_timing(samples[0]), b=_timing(samples[1]),
                      ratio=statistics.median(ratios), ratio_min=min(ratios),
                      ratio_max=max(ratios))


def time_compile(jitted, *args, **kwargs):
    """Compile ``jitted`` for these arguments ahead of time.

    Returns:
        ``(compiled, seconds)``: the compiled executable (call it like the function) and the
        wall-clock seconds that tracing, lowering and XLA compilation took.
    """
    t0 = time.perf_counter()
    compiled = jitted.lower(*args, **kwargs).compile()
    return compiled, time.perf_counter() - t0


def time_train(config, seeds, *, chunk_episodes: int):
    """Train a batch twice with ``qjax.agents.train``: the first call compiles, the second
    (cached) is timed. Returns ``(result, run_s, first_call_s)``; compile ~ first - run."""
    from qjax.agents import train

    t0 = time.perf_counter()
    train(config, seeds, progress=False, chunk_episodes=chunk_episodes)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = train(config, seeds, progress=False, chunk_episodes=chunk_episodes)
    run_s = time.perf_counter() - t0
    return result, run_s, first


def optional_import(module: str, *, peer: str | None = None, hint: str = ""):
    """Import a peer's module, or print one clear skip line and return ``None``.

    Args:
        module: dotted module name, e.g. ``"gymnax"``.
        peer: the column name to print (default: ``module``).
        hint: how to install it, appended to the message.
    """
    try:
        return importlib.import_module(module)
    except (ImportError, OSError, AttributeError, RuntimeError) as err:  # broken installs too
        skip_line(peer or module, f"cannot import {module} ({type(err).__name__}: {err})"
                  + (f"; {hint}" if hint else ""))
        return None


def skip_line(peer: str, reason: str) -> str:
    """Print and return the one-line message for a skipped peer column."""
    line = f"[skip] {peer}: {reason}"
    print(line, flush=True)
    return line


def base_parser(name: str, description: str) -> argparse.ArgumentParser:
    """Argument parser with the flags every benchmark takes: ``--quick --out --repeats``."""
    p = argparse.ArgumentParser(prog=f"python -m benchmarks.{name}", description=description)
    p.add_argument("--quick", action="store_true",
                   help="tiny configuration (seconds) for smoke tests; figures are not meaningful")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT_DIR / f"{name}.json",
                   help="where to write the JSON results (default: %(default)s)")
    p.add_argument("--repeats", type=int, default=None,
                   help="timed repeats per measurement (median reported)")
    return p


def environment_info() -> dict[str, Any]:
    """What produced the figures: date, machine, library versions, JAX devices."""
    info: dict[str, Any] = {
        "date_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "command": " ".join([os.path.basename(sys.executable), "-m",
                             _module_name()] + sys.argv[1:]),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_model": cpu_model(),
        "cpu_count": os.cpu_count(),
    }
    import jax

    info["jax"] = jax.__version__
    info["jax_backend"] = jax.default_backend()
    info["jax_devices"] = [str(d) for d in jax.devices()]
    return info


def cpu_model() -> str | None:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else :func:`platform.processor`);
    ``None`` where neither says."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or None


def _module_name() -> str:
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    return spec.name if spec is not None and spec.name else (sys.argv[0] or "?")


def write_json(path: Path | str, payload: dict[str, Any]) -> Path:
    """Write ``payload`` plus :func:`environment_info` as indented JSON; return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"environment": environment_info(), **payload}
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2, default=_json_default) + "\n")
    tmp.replace(path)
    print(f"wrote {path}", flush=True)
    return path


def _json_default(obj):
    try:
        import numpy as np

        if isinstance(obj, np.generic):
            return obj.item()
        if isinstance(obj, np.ndarray):
            return obj.tolist()
    except ImportError:  # pragma: no cover
        pass
    if dataclasses.is_dataclass(obj):
        return dataclasses.asdict(obj)
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def fmt_rate(x: float | None, unit: str = "/s") -> str:
    """``12345678 -> '12.3M/s'``; ``None -> 'skipped'``."""
    if x is None:
        return "skipped"
    for scale, suffix in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if abs(x) >= scale:
            return f"{x / scale:.3g}{suffix}{unit}"
    return f"{x:.3g}{unit}"


def fmt_ratio(x: float | None) -> str:
    """``123.4 -> '123x'``; ``None -> '-'``."""
    if x is None:
        return "-"
    return f"{x:.3g}x" if x < 1000 else f"{x:,.0f}x"
