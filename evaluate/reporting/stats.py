"""The statistics of the evaluation tables: paired bootstrap intervals, Wilcoxon signed-rank and sign tests.

Trial i of every algorithm starts from the same seeded start state, so the trials of two rows are
pairs, and with 10 trials a normal approximation is not to be trusted. Hence:

- `bootstrap_counts` / `bootstrap_interval`: a percentile bootstrap of a mean over trials. One set of
  resampled trial indices (from a fixed seeded Generator) serves every row of a table, so the rows'
  intervals and those of their paired differences come from the same resamples, and the tables are
  the same bytes on every rebuild.
- `wilcoxon_signed_rank`: the exact two-sided test on paired differences (zeros dropped, midranks
  for ties) from the distribution over all 2^n sign assignments, or a seeded Monte Carlo estimate
  of it for larger n.
- `sign_test`: the exact two-sided binomial test on the signs alone, which assumes nothing about the
  differences' sizes.

Pure numpy and the standard library (scipy is not a dependency).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

CI_LEVEL = 0.95
BOOTSTRAP_RESAMPLES = 10_000
BOOTSTRAP_SEED = 0  # fixed: the same resamples on every rebuild
EXACT_MAX_N = 20  # 2^20 sign assignments: still exact in well under a second
MONTE_CARLO_DRAWS = 100_000
MONTE_CARLO_SEED = 0
_MC_CHUNK = 10_000  # sign assignments drawn at a time, to bound memory for large n


def bootstrap_counts(n_trials: int, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> np.ndarray:
    """(resamples, n_trials) int64: how often each trial index is drawn in each resample of
    n_trials indices with replacement. Shared by every row so that their intervals are paired."""
    if n_trials <= 0:
        return np.zeros((resamples, 0), np.int64)
    drawn = np.random.default_rng(seed).integers(0, n_trials, size=(resamples, n_trials))
    flat = (drawn + n_trials * np.arange(resamples)[:, None]).ravel()  # resample b's index t -> cell b * n + t
    return np.bincount(flat, minlength=resamples * n_trials).reshape(resamples, n_trials).astype(np.int64)


def resampled_means(values, counts: np.ndarray) -> np.ndarray:
    """Each resample's mean of `values` (one per trial index, NaN where that trial is missing).
    A resample's mean is over the drawn trials that are present; a resample that drew none of them
    has no mean and is left out (NaN), so a row with missing trials still shares the resamples."""
    v = np.asarray(values, np.float64)
    present = ~np.isnan(v)
    weights = counts[:, present].astype(np.float64)
    drawn = weights.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        means = weights @ v[present] / drawn
    return np.where(drawn > 0, means, np.nan)


def percentile_interval(samples, level: float = CI_LEVEL) -> tuple[float | None, float | None]:
    """The (1 - level) / 2 and (1 + level) / 2 percentiles of the finite samples (None, None if none)."""
    s = np.asarray(samples, np.float64)
    s = s[np.isfinite(s)]
    if not s.size:
        return None, None
    low, high = np.percentile(s, [50 * (1 - level), 50 * (1 + level)])
    return float(low), float(high)


def bootstrap_interval(
    values, counts: np.ndarray | None = None, level: float = CI_LEVEL
) -> tuple[float | None, float | None]:
    """Percentile bootstrap interval of the mean of `values` (per trial index, NaN or None: missing),
    over the resamples `counts` (default: bootstrap_counts(len(values)), the fixed seed)."""
    v = np.asarray([np.nan if x is None else x for x in values], np.float64)
    if counts is None:
        counts = bootstrap_counts(len(v))
    return percentile_interval(resampled_means(v, counts), level)


def midranks(values) -> np.ndarray:
    """Ranks 1..n of the values, tied values sharing the mean of the ranks they span."""
    v = np.asarray(values, np.float64)
    _, group, size = np.unique(v, return_inverse=True, return_counts=True)
    first = np.concatenate([[0], np.cumsum(size)[:-1]])  # ranks before each group of ties
    return (first + (size + 1) / 2.0)[group.ravel()]


@dataclass(frozen=True)
class SignedRankTest:
    n: int  # non-zero differences ranked
    zeros: int  # zero differences dropped
    w_plus: float  # sum of the ranks of the positive differences
    w_minus: float  # of the negative ones
    p: float | None  # two-sided p-value (None without a non-zero difference)
    method: str | None  # "exact" or "monte_carlo"


def _extreme(sums2: np.ndarray, observed2: int, total2: int) -> np.ndarray:
    """Whether each (doubled) rank sum is at least as far from its null mean as the observed one."""
    return np.abs(2 * sums2 - total2) >= abs(2 * observed2 - total2)


def wilcoxon_signed_rank(
    differences, exact_max_n: int = EXACT_MAX_N, draws: int = MONTE_CARLO_DRAWS, seed: int = MONTE_CARLO_SEED
) -> SignedRankTest:
    """Two-sided Wilcoxon signed-rank test of paired differences against a distribution symmetric about 0.

    Zero differences are dropped (Wilcoxon's convention) and tied |differences| get midranks. Under
    the null each rank's sign is + or - with probability 1/2, independently, so W+ (the positive
    ranks' sum) has the distribution of the 2^n equally likely sign assignments. p is the share of
    assignments whose W+ is at least as far from its mean as the observed one. With n <= exact_max_n
    that share is counted exactly (all 2^n assignments, tallied by rank sum so it is quick);
    above, it is estimated from `draws` seeded random assignments as (hits + 1) / (draws + 1), which
    never claims p = 0 from a finite sample. Midranks are multiples of 1/2, so doubled ranks are
    integers and the comparison has no rounding."""
    d = np.asarray(list(differences), np.float64)
    nonzero = d[d != 0]
    n, zeros = int(nonzero.size), int(d.size - nonzero.size)
    if n == 0:
        return SignedRankTest(0, zeros, 0.0, 0.0, None, None)
    ranks2 = np.rint(2 * midranks(np.abs(nonzero))).astype(np.int64)
    total2 = int(ranks2.sum())
    observed2 = int(ranks2[nonzero > 0].sum())
    w_plus, w_minus = observed2 / 2.0, (total2 - observed2) / 2.0
    if n <= exact_max_n:
        ways = np.zeros(total2 + 1, np.int64)  # ways[s]: sign assignments with doubled W+ = s
        ways[0] = 1
        for r in ranks2:  # each rank is either in W+ or not
            ways[r:] = ways[r:] + ways[: total2 + 1 - r]  # the sum is built before it is stored
        hits = int(ways[_extreme(np.arange(total2 + 1), observed2, total2)].sum())
        return SignedRankTest(n, zeros, w_plus, w_minus, hits / 2.0**n, "exact")
    rng = np.random.default_rng(seed)
    hits, left = 0, draws
    while left:
        k = min(left, _MC_CHUNK)
        sums2 = rng.integers(0, 2, size=(k, n), dtype=np.int64) @ ranks2
        hits += int(_extreme(sums2, observed2, total2).sum())
        left -= k
    return SignedRankTest(n, zeros, w_plus, w_minus, (hits + 1) / (draws + 1), "monte_carlo")


def sign_test(positives: int, negatives: int) -> float | None:
    """Exact two-sided sign test: under the null each non-zero difference is positive with
    probability 1/2, so p = 2 P(Binomial(n, 1/2) <= min(positives, negatives)), capped at 1
    (None without a non-zero difference)."""
    n = positives + negatives
    if n == 0:
        return None
    tail = sum(math.comb(n, k) for k in range(min(positives, negatives) + 1))
    return min(1.0, 2 * tail / 2**n)
