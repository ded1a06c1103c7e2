"""Input validation shared by the library and the command-line tools.

Each helper checks one value, returns it in its canonical type (``int``, ``float``,
``bool``, a ``Path``) and otherwise raises ``ValueError`` with a one-line message that
names the field and the limit::

    episodes = validate.positive_int(episodes, "episodes", hi=validate.INT32_MAX)
    gamma = validate.in_range(gamma, "gamma", 0.0, 1.0)
    seeds = validate.seed_list(seeds)
    t1 = validate.array_in_range(t1, "t1_ns", lo=0.0, lo_open=True, allow_inf=True)

Every refusal is a ``ValueError`` (a wrong type included), so a caller catches one type.
Booleans are never accepted as numbers (``True`` is an ``int`` in Python). The ``parse_*``
helpers read command-line text first (an integer may be written ``1e3`` if it is exactly
integral) and then apply the same checks; ``experiments/_cli.py`` turns them into
``argparse`` types.
"""

from __future__ import annotations

import math
import numbers
import os
import tempfile
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "INT32_MAX",
    "SEED_MAX",
    "array_in_range",
    "boolean",
    "choice",
    "finite",
    "finite_array",
    "in_range",
    "integer",
    "nonneg_int",
    "number",
    "parse_float",
    "parse_int",
    "positive_float",
    "positive_int",
    "seed",
    "seed_list",
    "text",
    "writable_dir",
]

#: Largest value an int32 counter (episode and step counters on device) holds.
INT32_MAX = 2**31 - 1
#: Largest seed ``jax.random.key`` takes without aliasing: with 64-bit mode off the seed is
#: reduced to 32 bits, so ``2**32 + 1`` would give the key of ``1``.
SEED_MAX = 2**32 - 1


def _show(value: Any, limit: int = 60) -> str:
    """``repr(value)``, cut to ``limit`` characters (a message stays one short line even
    for a megabyte string read from a file)."""
    r = repr(value)
    return r if len(r) <= limit else r[:limit - 3] + "..."


def _interval(lo, hi, lo_open: bool, hi_open: bool, allow_inf: bool = False) -> str:
    # an unbounded end is open, unless infinities are admitted
    left = "(" if lo_open or (lo is None and not allow_inf) else "["
    right = ")" if hi_open or (hi is None and not allow_inf) else "]"
    lo_s = "-inf" if lo is None else f"{lo:g}" if isinstance(lo, float) else str(lo)
    hi_s = "inf" if hi is None else f"{hi:g}" if isinstance(hi, float) else str(hi)
    return f"{left}{lo_s}, {hi_s}{right}"


def _bounds_ok(v, lo, hi, lo_open: bool, hi_open: bool) -> bool:
    if lo is not None and (v <= lo if lo_open else v < lo):
        return False
    return not (hi is not None and (v >= hi if hi_open else v > hi))


def integer(value: Any, name: str, *, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as a Python ``int`` in ``[lo, hi]`` (``None``: unbounded).

    Accepts ``int`` and NumPy integers; refuses ``bool``, floats and everything else.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Integral,
                                                                     np.integer)):
        raise ValueError(f"{name} must be an integer in {_interval(lo, hi, False, False)}, "  # noqa: TRY004
                         f"got {_show(value)}")
    v = int(value)
    if not _bounds_ok(v, lo, hi, False, False):
        raise ValueError(f"{name} must be an integer in {_interval(lo, hi, False, False)}, "
                         f"got {v}")
    return v


def positive_int(value: Any, name: str, *, hi: int | None = None) -> int:
    """An integer >= 1 (and <= ``hi``)."""
    return integer(value, name, lo=1, hi=hi)


def nonneg_int(value: Any, name: str, *, hi: int | None = None) -> int:
    """An integer >= 0 (and <= ``hi``)."""
    return integer(value, name, lo=0, hi=hi)


def number(value: Any, name: str, *, lo: float | None = None, hi: float | None = None,
           lo_open: bool = False, hi_open: bool = False, allow_inf: bool = False) -> float:
    """A finite real number as ``float``, inside the interval the bounds give.

    ``lo_open`` / ``hi_open`` exclude the bound itself. NaN is refused, and so are
    infinities unless ``allow_inf`` (and the bounds) admit them.
    """
    ivl = _interval(lo, hi, lo_open, hi_open, allow_inf)
    kind = "a number" if allow_inf else "a finite number"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real,
                                                                     np.integer, np.floating)):
        raise ValueError(f"{name} must be {kind} in {ivl}, got {_show(value)}")  # noqa: TRY004
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf) \
            or not _bounds_ok(v, lo, hi, lo_open, hi_open):
        raise ValueError(f"{name} must be {kind} in {ivl}, got {v!r}")
    return v


def finite(value: Any, name: str) -> float:
    """A finite real number (any sign) as ``float``."""
    return number(value, name)


def positive_float(value: Any, name: str, *, hi: float | None = None) -> float:
    """A finite number > 0 (and <= ``hi``)."""
    return number(value, name, lo=0.0, hi=hi, lo_open=True)


def in_range(value: Any, name: str, lo: float, hi: float, *, lo_open: bool = False,
             hi_open: bool = False) -> float:
    """A finite number in ``[lo, hi]`` (ends excluded with ``lo_open`` / ``hi_open``)."""
    return number(value, name, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open)


def _real_array(value: Any, name: str, dtype) -> np.ndarray:
    try:
        arr = np.asarray(value)
        if arr.dtype == np.bool_ or not (np.issubdtype(arr.dtype, np.integer)
                                         or np.issubdtype(arr.dtype, np.floating)):
            raise TypeError
        return arr.astype(dtype)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be an array of real numbers, got "
                         f"{type(value).__name__}") from None


def finite_array(value: Any, name: str, *, dtype=np.float64) -> np.ndarray:
    """``value`` as a NumPy array of real numbers, refusing NaN and infinities."""
    arr = _real_array(value, name, dtype)
    bad = ~np.isfinite(arr)
    if bad.any():
        idx = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(f"{name} must be finite, got {float(arr[idx])!r} at index {idx}")
    return arr


def array_in_range(value: Any, name: str, *, lo: float | None = None,
                   hi: float | None = None, lo_open: bool = False, hi_open: bool = False,
                   allow_inf: bool = False, whole: bool = False) -> np.ndarray:
    """``value`` (a number or an array of them) as a float64 NumPy array whose every
    element lies in the interval the bounds give (see :func:`number`).

    NaN is always refused, ``+-inf`` unless ``allow_inf`` (and the bounds) admit it;
    ``whole`` asks for integral values (``1024`` or ``1024.0``). A refusal names the
    first offending element and, for an array, its index.
    """
    arr = _real_array(value, name, np.float64)
    ivl = _interval(lo, hi, lo_open, hi_open, allow_inf)
    ok = ~np.isnan(arr) if allow_inf else np.isfinite(arr)
    if lo is not None:
        ok &= arr > lo if lo_open else arr >= lo
    if hi is not None:
        ok &= arr < hi if hi_open else arr <= hi
    if whole:
        ok &= np.isfinite(arr) & (arr == np.round(arr))
    if not ok.all():
        idx = tuple(int(i) for i in np.argwhere(~ok)[0])
        at = f" at index {idx}" if arr.ndim else ""
        kind = "a whole number" if whole else "a number" if allow_inf else "a finite number"
        x = float(arr[idx])
        raise ValueError(f"{name} must be {kind} in {ivl}, "
                         f"got {int(x) if x.is_integer() else x!r}{at}")
    return arr


def boolean(value: Any, name: str) -> bool:
    """A ``bool`` (NumPy bools included); refuses 0/1 and strings."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name} must be true or false, got {_show(value)}")  # noqa: TRY004
    return bool(value)


def text(value: Any, name: str) -> str:
    """A non-empty ``str`` (a name, a host); refuses other types and ``""``."""
    if not isinstance(value, str) or not value:
        raise ValueError(f"{name} must be a non-empty string, got {_show(value)}")
    return value


def choice(value: Any, name: str, options: Iterable) -> Any:
    """``value`` if it is one of ``options``."""
    options = list(options)
    if value not in options:
        raise ValueError(f"{name} must be one of {', '.join(map(str, options))}, "
                         f"got {_show(value)}")
    return value


def seed(value: Any, name: str = "seed") -> int:
    """A PRNG seed in ``[0, SEED_MAX]``, the range ``jax.random.key`` maps one-to-one."""
    return integer(value, name, lo=0, hi=SEED_MAX)


def seed_list(values: Sequence[Any], *, distinct: bool = True, name: str = "seeds") -> list[int]:
    """A non-empty list of seeds (:func:`seed`), distinct unless ``distinct=False``."""
    values = list(values)
    if not values:
        raise ValueError(f"{name} must hold at least one seed")
    out = [seed(s, f"{name}[{i}]") for i, s in enumerate(values)]
    if distinct and len(set(out)) != len(out):
        dup = sorted({s for s in out if out.count(s) > 1})
        raise ValueError(f"{name} must be distinct, got {dup} more than once")
    return out


# ------------------------------------------------------------------------ text parsers

def parse_int(text: str, name: str, *, lo: int | None = None, hi: int | None = None) -> int:
    """An integer written as text (``"600"``, or ``"1e3"`` when exactly integral)."""
    text = str(text).strip()
    try:
        v = int(text)
    except ValueError:
        try:
            f = float(text)
        except ValueError:
            raise ValueError(f"{name} must be an integer, got {text!r}") from None
        if not math.isfinite(f) or not f.is_integer():
            raise ValueError(f"{name} must be an integer, got {text!r}") from None
        v = int(f)
    return integer(v, name, lo=lo, hi=hi)


def parse_float(text: str, name: str, *, lo: float | None = None, hi: float | None = None,
                lo_open: bool = False, hi_open: bool = False) -> float:
    """A finite number written as text, inside the bounds (see :func:`number`)."""
    try:
        v = float(str(text).strip())
    except ValueError:
        raise ValueError(f"{name} must be a number, got {text!r}") from None
    return number(v, name, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open)


# ------------------------------------------------------------------------ output paths

def writable_dir(path: Any, name: str = "--out") -> Path:
    """``path`` as a directory this process can create files in (created if absent).

    Tries to create a file in it (``os.access`` alone is wrong for root and for
    read-only mounts), so a file-valued or unwritable path is refused before any work.
    """
    p = Path(path).expanduser()
    if p.exists() and not p.is_dir():
        raise ValueError(f"{name} {p} is a file, not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=p):
            pass
    except FileExistsError:
        raise ValueError(f"{name} {p}: a part of the path is a file, not a directory") \
            from None
    except OSError as e:
        reason = e.strerror or type(e).__name__
        raise ValueError(f"{name} {p} is not a writable directory ({reason})") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise ValueError(f"{name} {p} is not a writable directory (permission denied)")
    return p
