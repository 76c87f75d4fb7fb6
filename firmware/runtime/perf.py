"""Perf counters: what the loop measures about itself, in constant memory and constant time per
sample whatever the uptime (PX4's ``perf_counter`` is the model: an interval counter with count,
min, max, mean and a histogram, never a list of samples).

A duration is kept in an HdrHistogram (the ``hdrhistogram`` package, HdrHistogram's own Python
port) of whole microseconds from 1 us to an hour at two significant digits, so every quantile it
reports is within 1 % of the true one; min, max and the mean are exact. The histogram is a fixed
array of 3 328 counts allocated once: recording is 1.3 us here (3.7 through the package's own
``record_value``), and the summary costs the same after a minute and after a week. The quantiles
are read off that array with numpy, exactly as the package's own ``get_value_at_percentile``
reads them (the first count at or past the target, its highest equivalent value), but in tens of
microseconds rather than its Python loop's milliseconds (14-40 ms per checkpoint under load: a
checkpoint in the loop overran it).
"""

from __future__ import annotations

import functools
import math

import numpy as np
from hdrh.histogram import HdrHistogram

_HIGHEST_US = 3_600_000_000  # an hour: anything longer is clamped (and still counted in max)
_DIGITS = 2
QUANTILES = (50.0, 99.0, 99.9)


def _index_constants() -> tuple[int, int, int]:
    """(sub-bucket mask, half-count magnitude, half count) of this module's histogram layout,
    read off the package's own instance: ``Perf.record`` computes the package's counts index
    inline (``_counts_index_for``: three method calls and a ``bin()`` string per sample, which
    several counters a tick paid for in every firmware)."""
    h = HdrHistogram(1, _HIGHEST_US, _DIGITS)
    assert h.unit_magnitude == 0  # the inline formula below leaves the unit shift out
    return h.sub_bucket_mask, h.sub_bucket_half_count_magnitude, h.sub_bucket_half_count


_MASK, _HALF_MAG, _HALF = _index_constants()


class Perf:
    """One duration counter [s]."""

    __slots__ = ("_h", "n", "total_s", "min_s", "max_s")

    def __init__(self) -> None:
        self._h = HdrHistogram(1, _HIGHEST_US, _DIGITS)
        self.reset()
        # The quantiles' table of highest values is built once per process, in the package's own
        # Python (about 7 ms here): at start-up, not in the loop's first checkpoint.
        _highest_values(self._h.lowest_trackable_value, self._h.highest_trackable_value, self._h.significant_figures)

    def reset(self) -> None:
        self._h.reset()
        self.n = 0
        self.total_s = 0.0
        self.min_s = math.inf
        self.max_s = -math.inf

    def record(self, seconds: float) -> None:
        if not math.isfinite(seconds):
            return  # a clock that went wrong is not a duration; nothing downstream may see a NaN
        self.n += 1
        self.total_s += seconds
        if seconds < self.min_s:
            self.min_s = seconds
        if seconds > self.max_s:
            self.max_s = seconds
        us = int(seconds * 1e6)
        v = 0 if us < 0 else _HIGHEST_US if us > _HIGHEST_US else us
        # hdrh's record_value, inlined: bucket = bit length of (v | mask) less the half-count
        # magnitude + 1, then its counts index (tested equal to the package's for every value).
        h = self._h
        bucket = (v | _MASK).bit_length() - _HALF_MAG - 1
        h.counts[((bucket + 1) << _HALF_MAG) + (v >> bucket) - _HALF] += 1
        h.total_count += 1
        if v < h.min_value:
            h.min_value = v
        if v > h.max_value:
            h.max_value = v

    def quantiles(self) -> dict[float, float]:
        """{percentile: seconds} for QUANTILES; empty before the first sample."""
        h = self._h
        if not h.total_count:
            return {}
        cum = np.cumsum(np.ctypeslib.as_array(h.counts)[: h.counts_len])
        top = _highest_values(h.lowest_trackable_value, h.highest_trackable_value, h.significant_figures)
        out = {}
        for q in QUANTILES:
            target = max(int(q * h.total_count / 100 + 0.5), 1)  # as hdrh's get_target_count_at_percentile
            i = min(int(np.searchsorted(cum, target, side="left")), len(top) - 1)
            out[q] = float(top[i]) / 1e6
        return out

    def summary(self, name: str) -> dict[str, float | int | None]:
        """``name_p50_s``, ``_p99_s``, ``_p999_s``, ``_max_s``, ``_mean_s``, ``_n`` (None when empty)."""
        q = self.quantiles()
        return {
            f"{name}_p50_s": q.get(50.0),
            f"{name}_p99_s": q.get(99.0),
            f"{name}_p999_s": q.get(99.9),
            f"{name}_max_s": self.max_s if self.n else None,
            f"{name}_mean_s": self.total_s / self.n if self.n else None,
            f"{name}_n": self.n,
        }

    def merge(self, other: Perf) -> None:
        """Add another counter's samples (a window into the whole run's counter)."""
        if not other.n:
            return
        self._h.add(other._h)
        self.n += other.n
        self.total_s += other.total_s
        self.min_s = min(self.min_s, other.min_s)
        self.max_s = max(self.max_s, other.max_s)

    @property
    def footprint(self) -> int:
        """Counts held (a constant): what tests check stays the same after 1 000 and 100 000 samples."""
        return self._h.counts_len


@functools.lru_cache(maxsize=4)
def _highest_values(lowest: int, highest: int, digits: int) -> np.ndarray:
    """Each count index's highest equivalent value [us], once per histogram layout."""
    h = HdrHistogram(lowest, highest, digits)
    return np.array([h.get_highest_equivalent_value(h.get_value_from_index(i)) for i in range(h.counts_len)], dtype=np.float64)
