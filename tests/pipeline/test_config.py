"""bclfilter.pipeline.config: PipelineConfig is frozen, range-checked and copied by replace."""

import dataclasses

import pytest

from bclfilter.pipeline import PipelineConfig


def test_replace_copies_and_leaves_the_original():
    cfg = PipelineConfig()
    other = cfg.replace(small_n=64, narrow_divisors=[4])
    assert other.small_n == 64 and cfg.small_n == PipelineConfig().small_n
    assert other.narrow_divisors == (4,)             # lists become tuples: hashable
    assert other != cfg and isinstance(hash(other), int)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.small_n = 3  # type: ignore[misc]
    with pytest.raises(TypeError):
        cfg.replace(smal_n=3)


@pytest.mark.parametrize("field,value", [("min_inliers", -1), ("top_min", 2.5),
                                         ("small_n", True), ("top_verified", -0.1),
                                         ("low_ratio_margin", float("nan")),
                                         ("narrow_divisors", (8, 1)),
                                         ("narrow_divisors", (8.0,))])
def test_out_of_range_values_are_refused_by_name(field, value):
    with pytest.raises(ValueError, match=f"PipelineConfig.{field}"):
        PipelineConfig().replace(**{field: value})
