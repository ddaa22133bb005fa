"""Tests of the versioned benchmark suites (bclfilter.bench.suites)."""

from __future__ import annotations

import numpy as np
import pytest

from bclfilter.bench import suites
from bclfilter.bench.hdf5 import PairRecord, write_pairs
from bclfilter.bench.suites import RATIO_BUCKETS, SUITES, bucket_of, load_suite
from bclfilter.bench.synthetic import SyntheticConfig, generate_pairs

pytest.importorskip("h5py")

FIELDS = ("xs", "ys", "R", "t", "K1", "K2")


@pytest.fixture(autouse=True)
def _cache(tmp_path, monkeypatch):
    monkeypatch.setenv(suites.CACHE_ENV_VAR, str(tmp_path / "cache"))


def assert_same_pairs(a, b):
    assert len(a) == len(b)
    for p, q in zip(a, b):
        assert (p.index, p.bucket, p.f1, p.f2) == (q.index, q.bucket, q.f1, q.f2)
        for name in FIELDS:
            np.testing.assert_array_equal(getattr(p, name), getattr(q, name))


def test_registry_and_sizes():
    assert {"synthetic-v1", "rendered-v1", "synthetic-tiny", "rendered-tiny"} <= set(
        suites.list_suites())
    assert SUITES["synthetic-v1"].size == 400 and SUITES["rendered-v1"].size == 200
    assert SUITES["synthetic-v1"].buckets == ("5%", "10%", "20%", "40%")
    keys = {s.cache_key() for s in SUITES.values()}
    assert len(keys) == len(SUITES)  # different params -> different cache files


def test_synthetic_v1_is_the_seeded_generator():
    s = load_suite("synthetic-v1", limit=8, cache=False)
    assert [p.bucket for p in s] == ["5%", "10%", "20%", "40%"] * 2  # interleaved
    for p in s:
        assert p.n == 2000
    # suite pair 5 is pair 1 of the 10 % bucket, seed 41010
    ref = generate_pairs(41010, 1, SyntheticConfig.from_dict(
        {"n_points": 2000, "inlier_ratio": 0.10}), start=1)[0]
    p = s.pairs[5]
    np.testing.assert_array_equal(p.xs, ref.xs.astype(np.float32))
    np.testing.assert_array_equal(p.ys, ref.ys.astype(np.float32))
    assert np.allclose(p.K1, ref.K1) and np.allclose(p.R, ref.R, atol=1e-7)
    assert p.f1 == pytest.approx(0.5 * (ref.K1[0, 0] + ref.K1[1, 1]), rel=1e-6)
    assert p.nominal_ratio == pytest.approx(ref.inlier_ratio)


def test_synthetic_buckets_have_the_requested_ratio():
    s = load_suite("synthetic-tiny", cache=False)
    by = s.by_bucket()
    assert list(by) == ["5%", "10%", "20%", "40%"]
    for label, r in zip(by, (0.05, 0.10, 0.20, 0.40)):
        assert len(by[label]) == 3
        for p in by[label]:
            assert p.n == 256
            assert abs(p.nominal_ratio - r) <= 0.5 / 256 + 1e-12  # fixed per bucket
            assert p.inlier_ratio == pytest.approx(np.mean(p.ys < 1e-4))
            # labels differ from construction (noisy inliers out, near-misses in), not much
            assert abs(p.inlier_ratio - p.nominal_ratio) < 0.15
    means = [np.mean([p.inlier_ratio for p in by[b]]) for b in by]
    assert means == sorted(means)


def test_deterministic_and_cache_round_trip(tmp_path):
    fresh = load_suite("synthetic-tiny", cache=False)
    assert_same_pairs(fresh, load_suite("synthetic-tiny", cache=False))
    first = load_suite("synthetic-tiny", limit=5)  # empty cache: generates 5
    assert first.info["generated"] == 5 and first.info["from_cache"] == 0
    full = load_suite("synthetic-tiny")  # extends the cached prefix
    assert full.info["from_cache"] == 5 and full.info["generated"] == 7
    again = load_suite("synthetic-tiny")
    assert again.info["from_cache"] == 12 and again.info["generated"] == 0
    prefix = load_suite("synthetic-tiny", limit=3)
    assert prefix.info["generated"] == 0
    for s in (full, again):
        assert_same_pairs(fresh, s)
    assert_same_pairs(fresh.pairs[:3], prefix.pairs)
    assert (tmp_path / "cache").is_dir()
    other = load_suite("synthetic-tiny", cache_directory=tmp_path / "elsewhere", limit=2)
    assert other.info["generated"] == 2


def test_rendered_tiny_buckets_by_actual_ratio():
    s = load_suite("rendered-tiny")
    assert len(s) == 4 and s.buckets == tuple(label for _, label in RATIO_BUCKETS)
    cached = load_suite("rendered-tiny")
    assert cached.info["from_cache"] == 4
    assert_same_pairs(s, cached)
    for p in s:
        assert p.bucket == bucket_of(p.inlier_ratio)
        assert p.K1.shape == (3, 3) and p.has_focal and p.nominal_ratio is None
        assert p.ratios.shape == (p.n,) and set(np.unique(p.mutuals)) <= {0.0, 1.0}
        assert p.threshold_normalized(2.0) == pytest.approx(2.0 / (0.5 * (p.f1 + p.f2)))
        assert p.K1[0, 0] == pytest.approx(p.f1, rel=0.02)
    assert sum(len(v) for v in s.by_bucket().values()) == 4


def test_bucket_edges():
    assert bucket_of(0.0) == "<7.5%"
    assert bucket_of(0.0749) == "<7.5%"
    assert bucket_of(0.075) == "7.5-15%"
    assert bucket_of(0.2999) == "15-30%"
    assert bucket_of(0.3) == ">=30%" and bucket_of(1.0) == ">=30%"


def _records(n_pairs, with_focal, rng):
    out = []
    for i in range(n_pairs):
        ys = np.where(rng.random(100) < 0.05 + 0.2 * i, 1e-6, 1e-2)
        extra = {"f1": [500.0, 510.0], "f2": [600.0, 600.0]} if with_focal else {}
        out.append(PairRecord(xs=rng.normal(size=(100, 4)), ys=ys, R=np.eye(3),
                              t=[0.0, 0.0, 1.0], **extra))
    return out


def test_h5_suite(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "user.hdf5"
    write_pairs(path, _records(3, True, rng))
    s = load_suite(f"h5:{path}")
    assert s.name == f"h5:{path}" and len(s) == 3
    p = s.pairs[0]
    assert (p.f1, p.f2) == (505.0, 600.0) and p.K1 is None
    assert p.threshold_normalized(1.0) == pytest.approx(1.0 / 552.5)
    assert [q.bucket for q in s] == [bucket_of(q.inlier_ratio) for q in s]
    assert len(load_suite(f"h5:{path}", limit=2)) == 2
    bare = tmp_path / "bare.hdf5"
    write_pairs(bare, _records(2, False, rng))
    s = load_suite(f"h5:{bare}")
    assert not s.pairs[0].has_focal and s.info["pairs_without_focal"] == 2
    assert s.pairs[0].threshold_normalized(1.0) == pytest.approx(1.0 / suites.ASSUMED_FOCAL_PX)


def test_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown suite 'nope'"):
        load_suite("nope")
    with pytest.raises(FileNotFoundError, match="no such file"):
        load_suite(f"h5:{tmp_path / 'missing.hdf5'}")
    with pytest.raises(ValueError, match="limit"):
        load_suite("synthetic-tiny", limit=-1)
