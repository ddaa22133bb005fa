"""benchmarks/colmap_eval.py records which weights its bclfilter verification ran with."""

from __future__ import annotations

from bclfilter.weights import DEFAULT_WEIGHTS, SHIPPED, load_state_dict
from script_helpers import benchmark_script


def test_weights_record_names_the_default_and_the_env_override(monkeypatch):
    with benchmark_script("colmap_eval") as ce:
        monkeypatch.delenv("BCLFILTER_WEIGHTS", raising=False)
        rec = ce.weights_record()
        assert rec == {"file": DEFAULT_WEIGHTS.name,
                       "sha256": load_state_dict(DEFAULT_WEIGHTS)[1]["sha256"]}
        monkeypatch.setenv("BCLFILTER_WEIGHTS", "v1")
        rec1 = ce.weights_record()
    assert rec1["file"] == SHIPPED["v1"] and rec1["sha256"] != rec["sha256"]
