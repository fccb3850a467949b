"""Requests per second per caller: one token bucket each, in this process.

A bucket holds up to ``burst`` requests and refills at ``rate`` a second,
so a client may be quick for a moment and steady for ever, but not quick
for ever.  The buckets are per process: with several workers a caller gets
the rate from each, which is the price of not asking a shared store on
every request.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable

MAX_BUCKETS = 65_536
"""Past this many callers the full, idle buckets are dropped (a full bucket is no state)."""


class RateLimiter:
    def __init__(
        self, rate: float, burst: int, *, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.rate = rate
        self.burst = burst
        self.clock = clock
        self._buckets: dict[str, tuple[float, float]] = {}
        """caller -> (requests left, when it was counted)"""
        self._lock = threading.Lock()

    def take(self, key: str) -> int:
        """0 when ``key`` may go now, else the whole seconds until it may (Retry-After)."""
        now = self.clock()
        with self._lock:
            left, then = self._buckets.get(key, (float(self.burst), now))
            left = min(float(self.burst), left + (now - then) * self.rate)
            if left >= 1.0:
                self._buckets[key] = (left - 1.0, now)
                if len(self._buckets) > MAX_BUCKETS:
                    self._prune(now)
                return 0
            self._buckets[key] = (left, now)
            return max(1, math.ceil((1.0 - left) / self.rate))

    def _prune(self, now: float) -> None:
        full = [
            k
            for k, (left, then) in self._buckets.items()
            if left + (now - then) * self.rate >= self.burst
        ]
        for k in full:
            del self._buckets[k]
