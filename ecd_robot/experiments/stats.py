"""Confidence intervals over seeds, as Continual World reports them."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

# Continual World's BootstrapCI: 4000 resamples, 90% confidence, seed 0.
BOOTSTRAP_RESAMPLES = 4000
CONFIDENCE = 0.90
BOOTSTRAP_SEED = 0


@dataclass(frozen=True)
class Estimate:
    """A mean over seeds with its bootstrap interval; n is the number of seeds."""

    mean: float
    low: float
    high: float
    n: int

    def text(self, digits: int = 2) -> str:
        if math.isnan(self.mean):
            return "—"
        value = f"{self.mean:.{digits}f}"
        if self.n < 2:
            return value  # one seed: no interval to show
        return f"{value} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


def bootstrap_ci(
    values: Sequence[float],
    resamples: int = BOOTSTRAP_RESAMPLES,
    confidence: float = CONFIDENCE,
    seed: int = BOOTSTRAP_SEED,
) -> Estimate:
    """Percentile bootstrap of the mean: resample the seeds with replacement `resamples` times.

    NaN values (e.g. forward transfer without a reference) are left out; none left gives NaN.
    """
    data = np.asarray([v for v in values if v is not None and not math.isnan(v)], dtype=float)
    if data.size == 0:
        return Estimate(float("nan"), float("nan"), float("nan"), 0)
    mean = float(data.mean())
    if data.size == 1:
        return Estimate(mean, mean, mean, 1)
    rng = np.random.default_rng(seed)
    means = data[rng.integers(0, data.size, size=(resamples, data.size))].mean(axis=1)
    tail = 100 * (1 - confidence) / 2
    low, high = np.percentile(means, [tail, 100 - tail])
    return Estimate(mean, float(low), float(high), int(data.size))
