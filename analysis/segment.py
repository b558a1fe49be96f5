"""Plant / background segmentation by colour.

The walking-skeleton method: a hue-saturation window around green in HSV,
cleaned by a 5x5 median filter as paper 000 does after its pixel classifier.
The SVM of paper 000 replaces it in the analysis issue; this one stays as the
baseline it is compared against.
"""

from __future__ import annotations

import cv2
import numpy as np

# OpenCV hue runs 0..179 (degrees / 2). Green foliage sits near 60-150 degrees.
HUE_RANGE = (25, 80)
MIN_SATURATION = 60
MIN_VALUE = 25


def plant_mask(rgb: np.ndarray) -> np.ndarray:
    """Boolean mask of plant (green) pixels of an RGB uint8 image."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    m = (h >= HUE_RANGE[0]) & (h <= HUE_RANGE[1]) & (s >= MIN_SATURATION) & (v >= MIN_VALUE)
    m = cv2.medianBlur(m.astype(np.uint8) * 255, 5)
    return m > 0


def accuracy(mask: np.ndarray, truth: np.ndarray) -> float:
    """Share of pixels where the mask agrees with a boolean truth, nothing excluded."""
    return float(np.mean(mask == truth))
