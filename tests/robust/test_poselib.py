"""bclfilter.robust.poselib: without PoseLib installed, the backend and the default pipeline
say how to install it."""

import sys

import pytest

from bclfilter.pipeline import estimate_normalized
from bclfilter.robust import PoseLibBackend
from tests.helpers import normalized_pair, oracle_net


def test_poselib_absent_gives_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "poselib", None)  # import poselib -> ImportError
    with pytest.raises(ImportError, match=r"pip install poselib==2\.0\.5"):
        PoseLibBackend()
    p, x1, x2, th, f = normalized_pair(9, n=100, inlier_ratio=0.3, threshold_px=1.0)
    with pytest.raises(ImportError, match="PoseLib"):
        estimate_normalized(oracle_net(p), x1, x2, th, focal=f)
