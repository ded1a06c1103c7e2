"""qjax.validate.array_in_range against the NumPy predicate it stands for."""

import functools
import math

import jax.numpy as jnp
import numpy as np
import pytest

from qjax import validate


def _first_bad(x, ok):
    return tuple(int(i) for i in np.argwhere(~ok)[0])


@pytest.mark.parametrize("lo, hi, lo_open, hi_open, allow_inf, whole", [
    (0.0, None, True, False, True, False), (0.0, None, False, False, False, False),
    (0.0, 1.0, False, False, False, False), (0.0, 4 / 3, False, True, False, False),
    (1, None, False, False, False, True), (None, 2.0, False, False, True, False),
])
def test_refuses_exactly_the_arrays_numpy_says_are_outside(lo, hi, lo_open, hi_open,
                                                           allow_inf, whole):
    rng = np.random.default_rng(0)
    pool = np.array([-2.0, -0.0, 0.0, 0.5, 1.0, 4 / 3, 1.5, 3.0, 1024.0, np.inf, -np.inf,
                     np.nan])
    for _ in range(300):
        x = rng.choice(pool, size=tuple(rng.integers(1, 4, rng.integers(0, 3))))
        ok = np.isfinite(x) | (allow_inf & ~np.isnan(x))
        if lo is not None:
            ok &= (x > lo) if lo_open else (x >= lo)
        if hi is not None:
            ok &= (x < hi) if hi_open else (x <= hi)
        if whole:
            with np.errstate(invalid="ignore"):
                ok &= np.isfinite(x) & (np.mod(x, 1.0) == 0)
        kw = {"lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open,
              "allow_inf": allow_inf, "whole": whole}
        if ok.all():
            got = validate.array_in_range(x, "field", **kw)
            assert got.dtype == np.float64
            np.testing.assert_array_equal(got, x)
        else:
            with pytest.raises(ValueError, match=r"^field must be .* in [\[(]") as e:
                validate.array_in_range(x, "field", **kw)
            msg = str(e.value)
            assert "\n" not in msg
            if x.ndim:
                assert msg.endswith(f"at index {_first_bad(x, ok)}")


def test_interval_text_scalars_and_inputs():
    t1 = functools.partial(validate.array_in_range, name="t1_ns", lo=0.0, lo_open=True,
                           allow_inf=True)
    assert float(t1(math.inf)) == math.inf and t1(jnp.asarray([3.0, 5.0])).tolist() == [3, 5]
    with pytest.raises(ValueError, match=r"^t1_ns must be a number in \(0, inf\], got 0$"):
        t1(0)
    with pytest.raises(ValueError, match=r"got nan at index \(1,\)$"):
        t1([1.0, math.nan])
    shots = functools.partial(validate.array_in_range, name="shots", lo=1, whole=True)
    assert shots(1024.0) == 1024 and shots(np.array([1, 64], np.int32)).dtype == np.float64
    with pytest.raises(ValueError, match=r"^shots must be a whole number in \[1, inf\), "
                                         r"got 1\.5$"):
        shots(1.5)
    for bad in (True, np.array([True]), "many", [1, "a"], None):
        with pytest.raises(ValueError, match="shots must be an array of real numbers"):
            shots(bad)


def test_text_is_a_non_empty_str():
    assert validate.text("QB3", "qubit") == "QB3"
    for bad in ("", None, 3, b"QB3", ["QB3"]):
        with pytest.raises(ValueError, match=r"^qubit must be a non-empty string, got "):
            validate.text(bad, "qubit")


def test_allow_inf_and_long_values_in_messages():
    assert validate.number(math.inf, "t1_ns", lo=0.0, lo_open=True, allow_inf=True) == math.inf
    for bad in (math.nan, -1.0):
        with pytest.raises(ValueError, match=r"^t1_ns must be a number in \(0, inf\], got "):
            validate.number(bad, "t1_ns", lo=0.0, lo_open=True, allow_inf=True)
    with pytest.raises(ValueError, match=r"^x must be a finite number in \(-inf, inf\)"):
        validate.number(math.inf, "x")
    with pytest.raises(ValueError) as e:
        validate.number("A" * 10**6, "x")
    assert len(str(e.value)) < 120 and str(e.value).endswith("...")
