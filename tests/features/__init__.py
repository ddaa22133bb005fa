"""Tests of bclfilter.features. Images are crops of the bundled leuven picture (real texture,
small enough for DISK on one core in well under a second)."""

from pathlib import Path

import cv2
import numpy as np

import bclfilter

LEUVEN = Path(bclfilter.__file__).parent / "assets" / "leuven"


def leuven_crop(x: int = 200, y: int = 150, size: int = 256) -> np.ndarray:
    """``(size, size, 3)`` uint8 BGR crop of leuvenA.jpg with its top-left pixel at ``x, y``."""
    img = cv2.imread(str(LEUVEN / "leuvenA.jpg"), cv2.IMREAD_COLOR)
    return np.ascontiguousarray(img[y:y + size, x:x + size])


def shifted_pair(dx: int = 13, dy: int = 7, size: int = 256):
    """Two crops whose content is shifted: a point ``p`` of crop 1 lies at ``p - (dx, dy)`` in
    crop 2."""
    return leuven_crop(200, 150, size), leuven_crop(200 + dx, 150 + dy, size)
