"""Counting values without arrays as wide as their range: the fullest bin, the median of a histogram."""

from __future__ import annotations

import numpy as np


def fullest_bin(bins: np.ndarray) -> tuple[float, int]:
    """The most common of ``bins`` (floored values; the lowest of equally common ones) and its
    count: by a histogram where it is at most a few times as wide as there are values, else by
    sorting (no array as wide as the values' range)."""
    low = float(bins.min())
    width = float(bins.max()) - low + 1
    if width <= 4 * len(bins) + 1024:
        counts = np.bincount((bins - low).astype(np.int64))
        k = int(np.argmax(counts))
        return low + k, int(counts[k])
    values, counts = np.unique(bins, return_counts=True)
    k = int(np.argmax(counts))
    return float(values[k]), int(counts[k])


def median_of_histogram(histogram: np.ndarray) -> float:
    """The median of uint8 values from their histogram (cv2.calcHist: faster than np.median)."""
    cumulative = np.cumsum(histogram.ravel())
    return float(np.searchsorted(cumulative, cumulative[-1] / 2.0))
