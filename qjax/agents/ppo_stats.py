"""Statistics of the hybrid-versus-classical comparison: the paper's solve criterion over a
stream of episodes, per-run solve summaries, and a bootstrap confidence interval of a ratio
of means.

These are host-side NumPy functions on a finished run's records (the A2C ensemble, a
sweep, or PPO with its vmapped environments); they return data and never print.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from qjax import validate

__all__ = [
    "bootstrap_ratio_ci",
    "first_solve_index",
    "solve_summary",
]


def first_solve_index(returns: np.ndarray, max_return: float, window: int = 100) -> int:
    """The paper's solve criterion on one ordered stream of completed episodes.

    Args:
        returns: ``(n,)`` undiscounted returns of the episodes in the order they ended.
        max_return: the maximum return (``10 f``); an episode is perfect at ``>=`` it.
        window: consecutive perfect episodes needed (the paper: 100).
    Returns:
        The 1-based index ``e`` of the first episode whose last ``window`` episodes
        (``e - window + 1 .. e``) were all perfect, or -1 if none.
    """
    window = validate.positive_int(window, "window")
    perfect = np.asarray(returns, dtype=np.float64) >= max_return
    if perfect.ndim != 1:
        raise ValueError(f"returns must be one stream of shape (n,), got {perfect.shape}")
    if perfect.size < window:
        return -1
    # count of perfect episodes in every window ending at e (1-based e >= window)
    c = np.concatenate([[0], np.cumsum(perfect)])
    full = np.flatnonzero(c[window:] - c[:-window] == window)
    return int(full[0] + window) if full.size else -1


def solve_summary(solved_episode: Sequence[int], cap: int) -> dict:
    """Solved fraction, mean ± std (ddof=0) and median over solved agents, and the mean
    with unsolved agents (``-1``) counted at ``cap``.

    Args:
        solved_episode: ``(n,)`` 1-based solve episodes (or env-steps), -1 = unsolved.
        cap: the budget an unsolved agent is counted at.
    Returns:
        dict with ``n``, ``n_solved``, ``solved_fraction``, ``mean``, ``std``, ``median``
        (NaN when none solved) and ``mean_capped``.
    """
    se = np.asarray(solved_episode, dtype=np.float64)
    if se.ndim != 1 or se.size == 0:
        raise ValueError(f"solved_episode must be a non-empty 1-d array, got shape {se.shape}")
    solved = se[se >= 0]
    nan = float("nan")
    return {
        "n": int(se.size),
        "n_solved": int(solved.size),
        "solved_fraction": float(solved.size / se.size),
        "mean": float(solved.mean()) if solved.size else nan,
        "std": float(solved.std()) if solved.size else nan,
        "median": float(np.median(solved)) if solved.size else nan,
        "mean_capped": float(np.where(se >= 0, se, cap).mean()),
    }


def bootstrap_ratio_ci(numerator: Sequence[float], denominator: Sequence[float], *,
                       seed: int = 0, n_boot: int = 10_000,
                       level: float = 0.95) -> dict:
    """Percentile bootstrap confidence interval of ``mean(numerator) / mean(denominator)``.

    The two samples are independent (different agents): each bootstrap replicate resamples
    each sample with replacement at its own size (Efron & Tibshirani 1993, ch. 13), the
    ratio of the replicate means is recorded, and the interval is its
    ``(1 - level) / 2`` and ``(1 + level) / 2`` quantiles.

    Args:
        numerator, denominator: 1-d samples (e.g. episodes-to-solve of the hybrid and of
            the classical agents), each non-empty and finite; the denominator's mean > 0.
        seed: seed of the NumPy generator that draws the resamples.
        n_boot: number of bootstrap replicates.
        level: confidence level in (0, 1).
    Returns:
        dict with ``ratio`` (the point estimate), ``lo``, ``hi``, ``level``, ``n_boot`` and
        the sample sizes ``n_numerator``, ``n_denominator``.
    """
    a = validate.finite_array(numerator, "numerator")
    b = validate.finite_array(denominator, "denominator")
    for name, x in (("numerator", a), ("denominator", b)):
        if x.ndim != 1 or x.size == 0:
            raise ValueError(f"{name} must be a non-empty 1-d sample, got shape {x.shape}")
    if not b.mean() > 0:
        raise ValueError("the denominator's mean must be > 0")
    n_boot = validate.integer(n_boot, "n_boot", lo=100)
    level = validate.in_range(level, "level", 0.0, 1.0, lo_open=True, hi_open=True)
    rng = np.random.default_rng(seed)
    ma = a[rng.integers(0, a.size, (n_boot, a.size))].mean(axis=1)
    mb = b[rng.integers(0, b.size, (n_boot, b.size))].mean(axis=1)
    ratios = ma / np.where(mb > 0, mb, np.nan)  # a replicate mean of 0 cannot occur if b > 0
    lo, hi = np.nanquantile(ratios, [(1 - level) / 2, (1 + level) / 2])
    return {"ratio": float(a.mean() / b.mean()), "lo": float(lo), "hi": float(hi),
            "level": level, "n_boot": n_boot, "n_numerator": int(a.size),
            "n_denominator": int(b.size)}
