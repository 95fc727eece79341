"""Run statistics in constant memory: a daemon that runs for hours must not grow.

Latencies go into a fixed histogram (0.1 ms bins up to 2 s, the last bin catching the rest), so
median and p99 cost no per-frame storage; the processing rate is counted over the last second.
"""
from __future__ import annotations

import threading
from collections import deque

import numpy as np


class LatencyHistogram:
    def __init__(self, bin_s=1e-4, max_s=2.0):
        self.bin_s = bin_s
        self.bins = np.zeros(int(round(max_s / bin_s)) + 1, np.int64)
        self.n = 0
        self.total = 0.0
        self.max = 0.0

    def add(self, seconds: float):
        i = min(int(max(seconds, 0.0) / self.bin_s), len(self.bins) - 1)
        self.bins[i] += 1
        self.n += 1
        self.total += seconds
        self.max = max(self.max, seconds)

    def quantile(self, q: float) -> float:
        """Upper edge of the bin holding quantile q (seconds); NaN when empty."""
        if not self.n:
            return float("nan")
        i = int(np.searchsorted(np.cumsum(self.bins), q * self.n, side="left"))
        return (i + 1) * self.bin_s

    def summary_ms(self) -> dict:
        return {"n": self.n, "median_ms": self.quantile(0.5) * 1e3, "p90_ms": self.quantile(0.9) * 1e3,
                "p99_ms": self.quantile(0.99) * 1e3, "max_ms": self.max * 1e3,
                "mean_ms": self.total / self.n * 1e3 if self.n else float("nan")}


class RateMeter:
    """Events per second over a sliding window (ticked by the frame loop, read by the heartbeat)."""

    def __init__(self, window_s=1.0):
        self.window_s = window_s
        self.times = deque()
        self._lock = threading.Lock()

    def tick(self, t: float):
        with self._lock:
            self.times.append(t)
            self._trim(t)

    def _trim(self, now):
        while self.times and now - self.times[0] > self.window_s:
            self.times.popleft()

    def rate(self, now: float) -> float:
        with self._lock:
            self._trim(now)
            return len(self.times) / self.window_s
