import pytest

from bclfilter.model import BCLNetConfig


def test_defaults_are_the_paper_outdoor_model():
    cfg = BCLNetConfig()
    assert (cfg.channels, cfg.clusters, cfg.knn, cfg.groups, cfg.ratio, cfg.heads,
            cfg.reduction) == (128, 150, (9, 6), (3, 2), 0.5, 4, 4)
    assert BCLNetConfig.indoor().clusters == 250
    assert BCLNetConfig.outdoor().clusters == 150


def test_unknown_keys_are_rejected_by_name():
    with pytest.raises(ValueError, match="clustres"):
        BCLNetConfig.from_dict({"clustres": 100})


def test_frozen():
    with pytest.raises(Exception):
        BCLNetConfig().clusters = 3


@pytest.mark.parametrize("kw", [{"knn": (9, 7)}, {"heads": 5}, {"ratio": 1.5}, {"knn": (9,)}])
def test_invalid_values(kw):
    with pytest.raises(ValueError):
        BCLNetConfig(**kw)


def test_round_trip_dict():
    cfg = BCLNetConfig(clusters=250, knn=(9, 6))
    assert BCLNetConfig.from_dict(cfg.to_dict()) == cfg


def test_min_correspondences():
    # 32 -> 16 kept (>= k1 = 6) -> 8 kept (the eight-point needs 8); 31 -> 15 -> 7 is too few.
    assert BCLNetConfig().min_correspondences == 32


def test_eight_point_choice_is_checked_and_round_trips():
    from bclfilter.model import BCLNetConfig
    with pytest.raises(ValueError, match="eight_point"):
        BCLNetConfig(eight_point="hartley")
    cfg = BCLNetConfig(eight_point="conditioned")
    assert BCLNetConfig.from_dict(cfg.to_dict()) == cfg
    assert BCLNetConfig().eight_point == "official"   # official checkpoints keep theirs
