"""Pictures of filtered matches: the two images side by side, one line per correspondence.

    fig = draw_matches(img1, img2, pts1, pts2, kept, gt=None, out="matches.png")
    fig = draw_comparison(img1, img2, pts1, pts2, {"BCLNet": m1, "USAC_MAGSAC": m2},
                          out="demo.png")

Colours: kept matches green; where ground truth is given, kept OUTLIERS red; rejected matches
faint gray. Uses matplotlib's object-oriented Agg canvas (no pyplot, no global backend
change); matplotlib is an optional extra, imported when a picture is drawn.
"""

from __future__ import annotations

import os
from typing import Mapping

import numpy as np

__all__ = ["draw_comparison", "draw_matches"]

KEPT = "#1a9e3a"
KEPT_OUTLIER = "#e0201b"
REJECTED = "#9a9a9a"


def _matplotlib():
    try:
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("bclfilter.viz needs matplotlib: pip install 'bclfilter[viz]' "
                          "(or pip install matplotlib)") from exc
    return Figure, FigureCanvasAgg


def _image(img, size, bgr: bool) -> np.ndarray:
    """``(H, W)`` / ``(H, W, 3)`` image (BGR if ``bgr``) or None -> ``(H, W, 3)`` float RGB."""
    if img is None:
        if size is None:
            raise ValueError("give an image or its size (w, h)")
        w, h = int(size[0]), int(size[1])
        return np.full((h, w, 3), 0.97)
    a = np.asarray(img)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"images must have shape (H, W) or (H, W, 3), got {a.shape}")
    a = a[..., :3]
    if bgr:
        a = a[..., ::-1]
    a = a.astype(np.float64)
    return a / 255.0 if a.max() > 1.0 else a


def _side_by_side(im1: np.ndarray, im2: np.ndarray, gap: int) -> tuple[np.ndarray, float]:
    h = max(im1.shape[0], im2.shape[0])
    canvas = np.ones((h, im1.shape[1] + gap + im2.shape[1], 3))
    canvas[:im1.shape[0], :im1.shape[1]] = im1
    canvas[:im2.shape[0], im1.shape[1] + gap:] = im2
    return canvas, float(im1.shape[1] + gap)


def _panel(ax, canvas, dx, p1, p2, kept, gt, title, max_rejected, rng):
    from matplotlib.collections import LineCollection

    ax.imshow(canvas, interpolation="bilinear")
    ax.set_axis_off()
    kept = np.asarray(kept, dtype=bool).reshape(-1)
    rejected = np.flatnonzero(~kept)
    if max_rejected is not None and len(rejected) > max_rejected:
        rejected = np.sort(rng.choice(rejected, max_rejected, replace=False))
    segs = np.stack([p1, p2 + [dx, 0.0]], axis=1)  # (N, 2, 2)
    ax.add_collection(LineCollection(segs[rejected], colors=REJECTED, linewidths=0.4,
                                     alpha=0.25))
    good = kept if gt is None else kept & gt
    bad = np.zeros_like(kept) if gt is None else kept & ~gt
    for sel, colour in ((good, KEPT), (bad, KEPT_OUTLIER)):
        ax.add_collection(LineCollection(segs[sel], colors=colour, linewidths=0.7, alpha=0.85))
        ax.scatter(segs[sel, :, 0].ravel(), segs[sel, :, 1].ravel(), s=2, c=colour,
                   linewidths=0)
    ax.set_xlim(0, canvas.shape[1])
    ax.set_ylim(canvas.shape[0], 0)
    if title is None:
        title = f"{int(kept.sum())} / {len(kept)} kept"
        if gt is not None:
            title += f", {int(bad.sum())} of them outliers (red)"
    ax.set_title(title, fontsize=9)


def draw_comparison(img1, img2, pts1, pts2, masks: Mapping[str, np.ndarray], *,
                    gt: np.ndarray | None = None, size1=None, size2=None, bgr: bool = True,
                    out: str | os.PathLike | None = None, max_rejected: int | None = 400,
                    suptitle: str | None = None, dpi: int = 110, seed: int = 0):
    """One row per mask: the same matches, filtered by each method.

    Args:
        img1, img2: ``(H, W)`` or ``(H, W, 3)`` images (uint8 BGR as ``cv2.imread`` gives, or
            RGB with ``bgr=False``), or ``None`` with ``size1`` / ``size2`` = ``(w, h)``.
        pts1, pts2: ``(N, 2)`` pixel coordinates of the ``N`` matches.
        masks: ``{label: (N,) bool or (N, 1) uint8 kept mask}``, one row each.
        gt: optional ``(N,)`` bool ground-truth inliers (kept outliers are drawn red).
        out: PNG path to save to.
        max_rejected: most rejected matches drawn per row (a random subset), ``None`` = all.
    Returns:
        The matplotlib ``Figure``.
    """
    Figure, FigureCanvasAgg = _matplotlib()
    p1 = np.asarray(pts1, dtype=np.float64).reshape(-1, 2)
    p2 = np.asarray(pts2, dtype=np.float64).reshape(-1, 2)
    if p1.shape != p2.shape:
        raise ValueError(f"pts1 and pts2 must both be (N, 2), got {p1.shape} and {p2.shape}")
    n = len(p1)
    checked = {}
    for label, m in masks.items():
        m = np.asarray(m).reshape(-1)
        if m.shape != (n,):
            raise ValueError(f"mask {label!r} must have N = {n} entries, got {m.size}")
        checked[label] = m.astype(bool)
    if not checked:
        raise ValueError("give at least one mask")
    if gt is not None:
        gt = np.asarray(gt, dtype=bool).reshape(-1)
        if gt.shape != (n,):
            raise ValueError(f"gt must have N = {n} entries, got {gt.size}")
    im1, im2 = _image(img1, size1, bgr), _image(img2, size2, bgr)
    canvas, dx = _side_by_side(im1, im2, gap=max(4, im1.shape[1] // 100))
    aspect = canvas.shape[0] / canvas.shape[1]
    width = 10.0
    fig = Figure(figsize=(width, width * aspect * len(checked) + 0.35 * len(checked) + 0.4))
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(checked), 1, squeeze=False)[:, 0]
    rng = np.random.default_rng(seed)
    for ax, (label, m) in zip(axes, checked.items()):
        title = f"{label}: {int(m.sum())} / {n} kept"
        if gt is not None:
            title += f" ({int((m & ~gt).sum())} outliers, red)"
        _panel(ax, canvas, dx, p1, p2, m, gt, title, max_rejected, rng)
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    if out is not None:
        fig.savefig(os.fspath(out), dpi=dpi)
    return fig


def draw_matches(img1, img2, pts1, pts2, kept, *, gt: np.ndarray | None = None,
                 title: str | None = None, out: str | os.PathLike | None = None,
                 **kwargs):
    """One picture of ``N`` matches with a kept mask (see ``draw_comparison`` for the args).

    Args:
        kept: ``(N,)`` bool or ``(N, 1)`` uint8 (e.g. the mask of ``find_essential_bcl``).
    Returns:
        The matplotlib ``Figure``.
    """
    return draw_comparison(img1, img2, pts1, pts2, {title or "kept": kept}, gt=gt, out=out,
                           **kwargs)
