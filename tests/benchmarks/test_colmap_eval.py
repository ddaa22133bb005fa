"""benchmarks/colmap_eval.py records which weights its bclfilter verification ran with."""

from __future__ import annotations

import pytest
import torch

from bclfilter.model import BCLNet, BCLNetConfig
from bclfilter.weights import DEFAULT_WEIGHTS, load_state_dict
from tests.benchmarks.helpers import benchmark_script
from weights_tools.export_weights import add_digest

pytestmark = pytest.mark.slow


def test_weights_record_names_the_default_and_the_env_override(monkeypatch, tmp_path):
    torch.manual_seed(0)
    other = tmp_path / "other.pt"
    torch.save({"model": BCLNet(BCLNetConfig()).state_dict(),
                "config": BCLNetConfig().to_dict(), "meta": {}}, other)
    digest = add_digest(other)
    with benchmark_script("colmap_eval") as ce:
        monkeypatch.delenv("BCLFILTER_WEIGHTS", raising=False)
        rec = ce.weights_record()
        assert rec == {"file": DEFAULT_WEIGHTS.name,
                       "sha256": load_state_dict(DEFAULT_WEIGHTS)[1]["sha256"]}
        monkeypatch.setenv("BCLFILTER_WEIGHTS", str(other))
        rec1 = ce.weights_record()
    assert rec1 == {"file": "other.pt", "sha256": digest} and digest != rec["sha256"]
