"""Colour: white balance from the table's pixels, and each pixel's palette type by hue."""

from __future__ import annotations

import cv2
import numpy as np

from pickgraph.plugins.perception.hsv.bins import median_of_histogram
from pickgraph.plugins.perception.hsv.depth import CHUNK, MIN_TABLE_PIXELS


def white_balance_gains(colour: np.ndarray, on_table: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per-channel gains that make the median colour of the pixels ``on_table`` the ``reference``
    (the cell's ``table_rgb``); no gain without enough table in view."""
    if np.count_nonzero(on_table) < MIN_TABLE_PIXELS:
        return np.ones(3)
    mask = on_table.view(np.uint8)
    median = np.array(
        [median_of_histogram(cv2.calcHist([colour], [c], mask, [256], [0, 256])) for c in range(3)]
    )
    return np.asarray(np.clip(reference / np.maximum(median, 1.0), 0.2, 8.0))


def balanced(colour: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """``colour`` (uint8 RGB, contiguous) times per-channel ``gains``, clipped (one table lookup)."""
    lut = np.clip(np.round(np.arange(256.0)[:, None] * gains[None, :]), 0, 255).astype(np.uint8)
    return np.asarray(cv2.LUT(colour, lut.reshape(1, 256, 3)))


def nearest_hue(
    hue_deg: np.ndarray, hues: np.ndarray, tolerances: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel the palette type nearest in hue (the first of equally near ones; int16), and
    whether it is within that type's tolerance (degrees), a chunk of pixels at a time."""
    nearest = np.empty(len(hue_deg), dtype=np.int16)
    within = np.empty(len(hue_deg), dtype=bool)
    for start in range(0, len(hue_deg), CHUNK):
        part = hue_deg[start : start + CHUNK]
        gap = np.abs((part[:, None] - hues + 180.0) % 360.0 - 180.0)
        best = np.argmin(gap, axis=1)
        nearest[start : start + CHUNK] = best
        within[start : start + CHUNK] = gap[np.arange(len(gap)), best] <= tolerances[best]
    return nearest, within
