"""Real image pairs with ground-truth cameras: scene folders of ``*.jpg`` + ``cameras.json``.

A scene folder holds images and a ``cameras.json``::

    {"scene": "fountain-P11",
     "cameras": {"0000.jpg": {"K": 3x3 pixels, "R": 3x3, "t": 3, "width": W, "height": H},
                 ...}}

with ``X_cam = R @ X_world + t``, ``K`` in OpenCV's pixel-centre convention (the centre of the
top-left pixel is ``(0, 0)``) and no lens distortion. The relative pose of a pair ``(i, j)``
is ``R_ij = R_j @ R_i.T``, ``t_ij = t_j - R_ij @ t_i`` (camera ``i`` to camera ``j``).

The package ships three downscaled Strecha scenes in this format
(:func:`strecha_mini_dir`, see ``assets/strecha/PROVENANCE.md``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

__all__ = [
    "downscale_scene",
    "rescale_intrinsics",
    "strecha_mini_dir",
]


def strecha_mini_dir() -> Path:
    """The shipped Strecha mini set: ``assets/strecha/<scene>/`` (640 px long side)."""
    return Path(__file__).resolve().parent / "assets" / "strecha"


def rescale_intrinsics(K, sx: float, sy: float) -> np.ndarray:
    """``K`` of an image resized by ``(sx, sy)`` (new size / old size per axis).

    Pixel-centre convention: the image edge lies at ``-0.5``, so a pixel coordinate maps as
    ``u' = sx * (u + 0.5) - 0.5``; hence ``f' = s f`` and ``c' = s (c + 0.5) - 0.5``
    (skew scales with ``sx``).

    Args:
        K: ``(3, 3)`` intrinsics in pixels.
        sx, sy: scale factors along x (width) and y (height).

    Returns:
        ``(3, 3)`` float64.
    """
    K = np.asarray(K, np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"K must have shape (3, 3), got {K.shape}")
    S = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    return S @ K


def downscale_scene(src: str | os.PathLike, dst: str | os.PathLike, long_side: int = 640,
                    quality: int = 88) -> dict:
    """Write a downscaled copy of one scene folder (images and rescaled ``cameras.json``).

    Each image is resized with ``cv2.INTER_AREA`` to a long side of ``long_side`` px (the
    other side rounded to the nearest pixel) and written as JPEG of ``quality``; its ``K`` is
    rescaled by :func:`rescale_intrinsics` with the per-axis factors actually applied
    (``new / old`` width and height), ``width`` / ``height`` updated, ``R`` and ``t`` copied.

    Returns:
        The new ``cameras.json`` content.
    """
    import cv2

    src, dst = Path(src), Path(dst)
    meta = json.loads((src / "cameras.json").read_text())
    dst.mkdir(parents=True, exist_ok=True)
    cams = {}
    for name, cam in sorted(meta["cameras"].items()):
        img = cv2.imread(str(src / name), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"could not read image {src / name}")
        h, w = img.shape[:2]
        if (w, h) != (cam["width"], cam["height"]):
            raise ValueError(f"{src / name}: image is {w}x{h}, cameras.json says "
                             f"{cam['width']}x{cam['height']}")
        s = long_side / max(w, h)
        nw, nh = int(round(w * s)), int(round(h * s))
        small = cv2.resize(img, (nw, nh), interpolation=cv2.INTER_AREA)
        if not cv2.imwrite(str(dst / name), small, [cv2.IMWRITE_JPEG_QUALITY, int(quality)]):
            raise OSError(f"could not write {dst / name}")
        K = rescale_intrinsics(cam["K"], nw / w, nh / h)
        cams[name] = {"K": K.tolist(), "R": cam["R"], "t": cam["t"], "width": nw,
                      "height": nh}
    out = {k: v for k, v in meta.items() if k != "cameras"}
    out["cameras"] = cams
    (dst / "cameras.json").write_text(json.dumps(out, indent=1) + "\n")
    return out
