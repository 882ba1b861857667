"""The statistics of every report: paired tests over trials, intervals, Holm's correction, the
difference a test could detect, and how they are written.

Every comparison in fleet_rl's reports pairs two experiments (or strategies) by trial seed: the
same seed gives both the same start states, so the paired difference removes the seeds' common
luck. The tests are two-sided at :data:`ALPHA`.

References:
    Student's paired t-test: e.g. scipy.stats.ttest_rel.
    E. B. Wilson. Probable inference, the law of succession, and statistical inference. JASA 1927.
    S. Holm. A simple sequentially rejective multiple test procedure. Scand. J. Statist. 1979.
    J. Cohen. Statistical Power Analysis for the Behavioral Sciences, 2nd ed. 1988 (power of the
    t-test through the noncentral t distribution).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy import optimize, stats

__all__ = [
    "ALPHA",
    "POWER",
    "Paired",
    "ci95",
    "mean_table",
    "paired",
    "wilson",
    "holm",
    "detectable_difference",
    "format_p",
    "format_mean_ci",
    "format_values",
    "verdict",
]

ALPHA = 0.05  # significance level of every test
POWER = 0.8  # the power at which a detectable difference is stated


def ci95(values) -> float:
    """Half width of the 95% confidence interval of the mean of ``values`` (Student t), NaNs left out.

    NaN for fewer than 2 values (one trial gives no interval).
    """
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    n = len(v)
    if n < 2:
        return math.nan
    return float(stats.t.ppf(0.975, n - 1) * v.std(ddof=1) / math.sqrt(n))


def mean_table(df: pd.DataFrame, by: list[str], value: str) -> pd.DataFrame:
    """Per group of ``by``: its ``n`` rows, and the ``mean`` and ``ci95`` half width of column
    ``value`` over them (NaN values left out of both).

    Returns a frame with the columns ``[*by, "n", "mean", "ci95"]``, one row per group.
    """
    g = df.groupby(by)[value]
    return pd.DataFrame({"n": g.size(), "mean": g.mean(), "ci95": g.agg(ci95)}).reset_index()


@dataclass(frozen=True)
class Paired:
    """``a`` against ``b`` on the trials both ran.

    Attributes:
        a, b: the two sides' values on those trials, ``[n]`` each, indexed by trial.
        diff: ``a - b``, ``[n]``.
        p: two-sided paired t-test p-value (NaN for fewer than 2 pairs; where every difference is
            the same, the test's limit: 1 if they are all 0, else 0).
    """

    a: pd.Series
    b: pd.Series
    diff: pd.Series
    p: float

    @property
    def n(self) -> int:
        """The number of pairs."""
        return len(self.diff)

    @property
    def mean_diff(self) -> float:
        """Mean of ``a - b`` (NaN without pairs)."""
        return float(self.diff.mean()) if self.n else math.nan

    @property
    def higher(self) -> int:
        """In how many pairs ``a`` is higher."""
        return int((self.diff > 0).sum())

    @property
    def greater(self) -> bool:
        """``a`` is significantly higher than ``b`` (at :data:`ALPHA`)."""
        return self.n >= 2 and self.mean_diff > 0 and self.p < ALPHA

    @property
    def lower(self) -> bool:
        """``a`` is significantly lower than ``b`` (at :data:`ALPHA`)."""
        return self.n >= 2 and self.mean_diff < 0 and self.p < ALPHA

    @property
    def detectable(self) -> float:
        """The smallest mean difference these many pairs could detect at :data:`POWER`, given the
        differences' observed spread (:func:`detectable_difference`)."""
        sd = float(self.diff.std(ddof=1)) if self.n >= 2 else math.nan
        return detectable_difference(sd, self.n)


def paired(a: pd.Series, b: pd.Series) -> Paired:
    """Pair ``a`` and ``b`` by index (trial seed) and test ``a - b`` (two-sided paired t-test).

    Only the trials both hold a value for count: a trial that one side has not run (or that is NaN
    there) is left out of both.

    Args:
        a, b: one value per trial, ``[n_a]`` and ``[n_b]``, indexed by trial.

    Raises:
        ValueError: an index that names a trial twice (the pairing would be ambiguous).
    """
    for name, s in (("a", a), ("b", b)):
        if not s.index.is_unique:
            raise ValueError(f"{name} holds a trial twice ({sorted(s.index[s.index.duplicated()].unique())})")
    both = pd.concat([a.rename("a"), b.rename("b")], axis=1, join="inner").astype(float).dropna()
    diff = both["a"] - both["b"]
    if len(both) < 2:
        p = math.nan
    elif np.ptp(diff.to_numpy()) == 0:
        p = 1.0 if diff.iloc[0] == 0 else 0.0  # no spread: the t statistic is 0/0 or ±inf
    else:
        p = float(stats.ttest_rel(both["a"], both["b"]).pvalue)
    return Paired(both["a"], both["b"], diff, p)


def wilson(k: int, n: int) -> tuple[float, float]:
    """Wilson's 95% interval of a proportion, ``k`` of ``n`` (NaNs for ``n = 0``).

    Raises:
        ValueError: ``k`` outside ``[0, n]``.
    """
    if not 0 <= k <= n:
        raise ValueError(f"wilson needs 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return math.nan, math.nan
    z = stats.norm.ppf(0.975)
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def holm(pvalues) -> np.ndarray:
    """Holm's step-down adjusted p-values, ``[m]`` for ``[m]`` p-values, in the input's order.

    Reject a hypothesis at level ``ALPHA`` where its adjusted p-value is below ``ALPHA``: the
    family-wise error rate of all ``m`` tests is then at most ``ALPHA``. NaN p-values (tests
    that could not be run) stay NaN and do not count towards ``m``.
    """
    p = np.asarray(pvalues, dtype=float)
    out = np.full(p.shape, math.nan)
    ok = np.flatnonzero(~np.isnan(p))
    m = len(ok)
    order = ok[np.argsort(p[ok], kind="stable")]
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out


def detectable_difference(sd: float, n: int, alpha: float = ALPHA, power: float = POWER) -> float:
    """The smallest true mean difference that a two-sided paired t-test over ``n`` pairs detects
    with probability ``power`` at level ``alpha``, for differences of standard deviation ``sd``.

    Solves ``P(|T| > t_{1-alpha/2, n-1}) = power`` for ``T`` noncentral t with ``n - 1`` degrees
    of freedom and noncentrality ``delta * sqrt(n) / sd``. NaN for fewer than 2 pairs or an
    unknown ``sd``; 0 for ``sd = 0``.
    """
    if n < 2 or not math.isfinite(sd):
        return math.nan
    if sd == 0:
        return 0.0
    df = n - 1
    crit = stats.t.ppf(1 - alpha / 2, df)

    def shortfall(nc: float) -> float:
        upper = stats.nct.sf(crit, df, nc)
        if math.isnan(upper):
            upper = 1.0 - stats.nct.cdf(crit, df, nc)
        lower = stats.nct.cdf(-crit, df, nc)  # the wrong-sign rejections: tiny, and where scipy's
        return upper + (0.0 if math.isnan(lower) else lower) - power  # series fails (NaN), taken as 0

    hi = 1.0
    while shortfall(hi) < 0:
        hi *= 2
    nc = optimize.brentq(shortfall, 0.0, hi, xtol=1e-10)
    return float(nc * sd / math.sqrt(n))


def format_p(p: float) -> str:
    """A p-value as the reports write it: 3 decimals, 2 significant digits below 0.001, ``n/a``."""
    return "n/a" if math.isnan(p) else (f"{p:.2g}" if p < 0.001 else f"{p:.3f}")


def format_mean_ci(mean: float, half_width: float, sep: str = " ± ") -> str:
    """``"mean ± half_width"`` with 2 decimals, ``n/a`` for a missing half width (one trial)."""
    return f"{mean:.2f}{sep}" + ("n/a" if math.isnan(half_width) else f"{half_width:.2f}")


def format_values(values, sep: str = " ± ") -> str:
    """:func:`format_mean_ci` of the mean of ``values`` and its :func:`ci95`, NaNs left out."""
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    return format_mean_ci(float(v.mean()) if len(v) else math.nan, ci95(v), sep)


def verdict(parts: list[bool] | bool | None, so_far: bool = False) -> str:
    """A claim's verdict from its parts: holds (all), partly holds (some), fails (none); ``None``:
    not measured. ``so_far``: judged on runs that have not reached their last episode (the verdict
    may change), and said so."""
    if parts is None:
        return "not measured"
    parts = [parts] if isinstance(parts, bool) else list(parts)
    word = "**holds**" if all(parts) else ("**partly holds**" if any(parts) else "**fails**")
    return f"{word} so far" if so_far else word
