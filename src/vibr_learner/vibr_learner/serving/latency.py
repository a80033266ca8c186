"""Latency statistics (p50, p99, max over a sliding window) for the policy node's diagnostics
and the latency benchmark, so both report the same figures the same way."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LatencySummary:
    """Percentiles in milliseconds over the last ``window`` samples; ``total`` counts all samples."""

    count: int
    total: int
    p50_ms: float
    p99_ms: float
    max_ms: float


class LatencyStats:
    """Keeps the last ``window`` latencies (seconds) and summarises them on demand."""

    def __init__(self, window: int = 1000) -> None:
        if window < 1:
            raise ValueError(f"window must be at least 1, got {window}")
        self._samples: deque[float] = deque(maxlen=window)
        self.total = 0

    def add(self, seconds: float) -> None:
        self._samples.append(float(seconds))
        self.total += 1

    def __len__(self) -> int:
        return len(self._samples)

    def summary(self) -> LatencySummary:
        """Percentiles of the window (linear interpolation); NaN while no sample was taken."""
        if not self._samples:
            return LatencySummary(0, self.total, float("nan"), float("nan"), float("nan"))
        ms = np.asarray(self._samples) * 1e3
        p50, p99 = np.percentile(ms, [50, 99])
        return LatencySummary(len(ms), self.total, float(p50), float(p99), float(ms.max()))
