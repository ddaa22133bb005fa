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


def test_irls_steps_default_to_the_paper_and_fall_geometrically():
    assert BCLNetConfig().irls_steps == 0 and BCLNetConfig().irls_thresholds == ()
    cfg = BCLNetConfig(irls_steps=4, irls_final_threshold=1e-7)
    ths = cfg.irls_thresholds
    assert len(ths) == 4 and ths[0] == pytest.approx(1e-4) and ths[-1] == pytest.approx(1e-7)
    assert ths[1] / ths[0] == pytest.approx(ths[3] / ths[2]) == pytest.approx(0.1)
    assert BCLNetConfig(irls_steps=1).irls_thresholds == (1e-7,)
    assert BCLNetConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize("kw,match", [({"irls_steps": -1}, "irls_steps"),
                                      ({"irls_steps": True}, "irls_steps"),
                                      ({"irls_steps": 2.5}, "irls_steps"),
                                      ({"irls_steps": 101}, "irls_steps"),
                                      ({"irls_final_threshold": 0.0}, "irls_final_threshold"),
                                      ({"irls_final_threshold": 1e-3}, "inlier_threshold")])
def test_irls_fields_are_checked(kw, match):
    with pytest.raises((ValueError, TypeError), match=match):
        BCLNetConfig(**kw)


def test_min_kept_floor_keeps_more_of_small_inputs_only():
    plain, floored = BCLNetConfig(), BCLNetConfig(min_kept=200)
    assert plain.min_kept == 0 and plain.kept_sizes(363) == (181, 90)
    # N = 363 (ratio-tested matches): module 0 keeps 200 of 363, module 1 all 200 of them
    assert floored.kept_sizes(363) == (200, 200)
    assert floored.kept_sizes(150) == (150, 150)      # fewer than the floor: everything
    assert floored.kept_sizes(600) == (300, 200)      # the floor binds in module 1 only
    assert floored.kept_sizes(2000) == plain.kept_sizes(2000) == (1000, 500)
    assert floored.min_correspondences == plain.min_correspondences == 32   # not lowered
    assert BCLNetConfig.from_dict(floored.to_dict()) == floored


@pytest.mark.parametrize("v", [-1, 2.5, True, 100_001])
def test_min_kept_is_checked(v):
    with pytest.raises(ValueError, match="min_kept"):
        BCLNetConfig(min_kept=v)
