"""Statistics of long streams in constant memory: a robot that runs for days keeps no lists.

Every per-tick number (belief errors, step times, update times) used to be appended to a list
for the report's mean, max and percentiles; over a simulated hour that was tens of megabytes
of Python floats, growing for as long as the run lasted. These accumulators keep what the
report prints and nothing else:

- :class:`Running`: count, mean, standard deviation (Welford), min, max and the last value,
  exact.
- :class:`Quantiles`: the same plus percentiles from a log-spaced histogram (bins 1 % wide
  between ``low`` and ``high``), so a p50 / p99 is within 1 % of the exact one. It is meant
  for wall-clock timings, which are not part of the deterministic report anyway.

Both have ``append`` so they drop in where a list was.
"""

from __future__ import annotations

import math

import numpy as np


class Running:
    """Count, mean, std, min, max and last value of a stream of floats."""

    __slots__ = ("count", "_mean", "_m2", "min", "max", "last")

    def __init__(self) -> None:
        self.count = 0
        self._mean = 0.0
        self._m2 = 0.0
        self.min = math.inf
        self.max = -math.inf
        self.last = math.nan

    def append(self, value: float) -> None:
        value = float(value)
        self.count += 1
        delta = value - self._mean
        self._mean += delta / self.count
        self._m2 += delta * (value - self._mean)
        self.min = min(self.min, value)
        self.max = max(self.max, value)
        self.last = value

    def __len__(self) -> int:
        return self.count

    def __bool__(self) -> bool:
        return self.count > 0

    @property
    def mean(self) -> float:
        return self._mean if self.count else math.nan

    @property
    def std(self) -> float:
        """Population standard deviation (numpy's default, ddof=0)."""
        return math.sqrt(self._m2 / self.count) if self.count else math.nan


class Quantiles(Running):
    """:class:`Running` plus approximate percentiles from a fixed log-spaced histogram.

    low, high: the range of the bins (values outside land in the first or last bin, and
    min / max stay exact). Memory: about ``log(high / low) / log(1.01)`` integers.
    """

    __slots__ = ("_low", "_step", "_bins")

    def __init__(self, low: float = 1e-4, high: float = 1e5) -> None:
        super().__init__()
        self._low = math.log(low)
        self._step = math.log(1.01)
        self._bins = np.zeros(int(math.ceil((math.log(high) - self._low) / self._step)) + 1, int)

    def append(self, value: float) -> None:
        super().append(value)
        position = (math.log(value) - self._low) / self._step if value > 0 else 0.0
        self._bins[min(max(int(position), 0), len(self._bins) - 1)] += 1

    def percentile(self, q: float) -> float:
        """The q-th percentile (0..100), within a bin's 1 %; nan when empty."""
        if not self.count:
            return math.nan
        rank = q / 100.0 * (self.count - 1)
        cumulative = np.cumsum(self._bins)
        row = int(np.searchsorted(cumulative, rank + 1))
        value = math.exp(self._low + (row + 0.5) * self._step)
        return min(max(value, self.min), self.max)
