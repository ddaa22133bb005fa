"""bclfilter.viz: match drawings colour kept / kept-outlier / rejected matches."""

import numpy as np
import pytest
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgba

from bclfilter import viz


def _matches(n=60, seed=0):
    """Random pixel matches with a kept mask and a ground-truth mask, (n, 2) and (n,)."""
    rng = np.random.default_rng(seed)
    p1 = rng.uniform(0, 300, (n, 2))
    p2 = p1 + rng.normal(0, 3, (n, 2))
    kept = rng.random(n) > 0.4
    gt = rng.random(n) > 0.3
    return p1, p2, kept, gt


def _lines(ax):
    """{rgb colour: number of segments} of the LineCollections on an axis."""
    out = {}
    for c in ax.collections:
        if isinstance(c, LineCollection) and len(c.get_segments()):
            rgb = tuple(np.round(c.get_colors()[0][:3], 3))
            out[rgb] = out.get(rgb, 0) + len(c.get_segments())
    return out


def _rgb(name):
    return tuple(np.round(to_rgba(name)[:3], 3))


def test_colours_follow_kept_and_ground_truth(tmp_path):
    p1, p2, kept, gt = _matches()
    img = np.zeros((320, 330, 3), np.uint8)
    out = tmp_path / "m.png"
    fig = viz.draw_matches(img, img, p1, p2, kept.astype(np.uint8)[:, None], gt=gt, out=out)
    counts = _lines(fig.axes[0])
    assert counts[_rgb(viz.KEPT)] == (kept & gt).sum()
    assert counts[_rgb(viz.KEPT_OUTLIER)] == (kept & ~gt).sum()
    assert counts[_rgb(viz.REJECTED)] == (~kept).sum()
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_without_ground_truth_every_kept_match_is_green():
    p1, p2, kept, _ = _matches()
    fig = viz.draw_matches(None, None, p1, p2, kept, size1=(320, 240), size2=(320, 240))
    counts = _lines(fig.axes[0])
    assert counts[_rgb(viz.KEPT)] == kept.sum() and _rgb(viz.KEPT_OUTLIER) not in counts


def test_comparison_has_one_row_per_mask_and_limits_rejected(tmp_path):
    p1, p2, kept, gt = _matches(n=500)
    fig = viz.draw_comparison(np.zeros((300, 300)), np.zeros((300, 300)), p1, p2,
                              {"a": kept, "b": ~kept}, gt=gt, max_rejected=50,
                              out=tmp_path / "c.png", suptitle="two")
    assert len(fig.axes) == 2
    assert [ax.get_title().split(":")[0] for ax in fig.axes] == ["a", "b"]
    assert _lines(fig.axes[0])[_rgb(viz.REJECTED)] == 50
    assert (tmp_path / "c.png").stat().st_size > 1000


def test_bad_input():
    p1, p2, kept, _ = _matches()
    with pytest.raises(ValueError, match="must have N = 60 entries, got 59"):
        viz.draw_matches(None, None, p1, p2, kept[:-1], size1=(9, 9), size2=(9, 9))
    with pytest.raises(ValueError, match=r"pts1 and pts2 must both be \(N, 2\)"):
        viz.draw_matches(None, None, p1, p2[:-1], kept, size1=(9, 9), size2=(9, 9))
    with pytest.raises(ValueError, match="give an image or its size"):
        viz.draw_matches(None, None, p1, p2, kept)
    with pytest.raises(ValueError, match=r"images must have shape"):
        viz.draw_matches(np.zeros((4, 4, 5)), None, p1, p2, kept, size2=(9, 9))


def test_missing_matplotlib_names_the_package(monkeypatch):
    monkeypatch.setitem(__import__("sys").modules, "matplotlib.figure", None)
    with pytest.raises(ImportError, match="pip install 'bclfilter\\[viz\\]'"):
        viz._matplotlib()
