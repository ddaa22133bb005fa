"""The per-image feature cache: a hit returns the same arrays without recomputing; another
image, extractor or setting misses; a damaged file is recomputed; None writes nothing."""

import numpy as np
import pytest

from bclfilter.features import extract as ex
from bclfilter.features import extract_features
from bclfilter.features.cache import feature_key
from tests.features import LEUVEN, leuven_crop
from tests.helpers import skip_without_learned

pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture
def calls(monkeypatch):
    """Counts the OpenCV extractions."""
    count = {"n": 0}
    real = ex._opencv

    def counted(*args):
        count["n"] += 1
        return real(*args)

    monkeypatch.setattr(ex, "_opencv", counted)
    return count


def _same(a, b):
    for name in ("keypoints", "descriptors", "scores"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)
    assert a.image_size == b.image_size and a.extractor == b.extractor


@pytest.mark.parametrize("extractor", ["sift", "orb"])
def test_a_hit_returns_the_same_arrays_without_recomputing(tmp_path, calls, extractor):
    path = LEUVEN / "leuvenA.jpg"
    first = extract_features(path, extractor, 300, cache_directory=tmp_path)
    assert calls["n"] == 1 and len(list(tmp_path.glob(f"{extractor}-*.npz"))) == 1
    again = extract_features(path, extractor, 300, cache_directory=tmp_path)
    assert calls["n"] == 1
    _same(first, again)
    _same(first, extract_features(path, extractor, 300))  # the uncached result
    assert calls["n"] == 2


def test_other_settings_and_images_miss(tmp_path, calls):
    path = LEUVEN / "leuvenA.jpg"
    extract_features(path, "sift", 300, cache_directory=tmp_path)
    extract_features(path, "sift", 301, cache_directory=tmp_path)
    extract_features(path, "orb", 300, cache_directory=tmp_path)
    copy = tmp_path / "copy.jpg"
    copy.write_bytes(path.read_bytes())
    extract_features(copy, "sift", 300, cache_directory=tmp_path)  # same bytes: a hit
    assert calls["n"] == 3
    edited = bytearray(path.read_bytes())
    edited[-10] ^= 1
    copy.write_bytes(bytes(edited))
    extract_features(copy, "sift", 300, cache_directory=tmp_path)  # other bytes: a miss
    assert calls["n"] == 4 and len(list(tmp_path.glob("*.npz"))) == 4


def test_arrays_are_keyed_by_content(tmp_path, calls):
    img = leuven_crop()
    a = extract_features(img, "sift", 200, cache_directory=tmp_path)
    b = extract_features(img.copy(), "sift", 200, cache_directory=tmp_path)
    assert calls["n"] == 1
    _same(a, b)
    extract_features(img[:, :200], "sift", 200, cache_directory=tmp_path)
    extract_features(img.reshape(128, 512, 3), "sift", 200, cache_directory=tmp_path)
    assert calls["n"] == 3  # other pixels, other shape: misses


def test_a_damaged_file_is_recomputed(tmp_path, calls):
    img = leuven_crop()
    a = extract_features(img, "sift", 200, cache_directory=tmp_path)
    (cached,) = tmp_path.glob("sift-*.npz")
    cached.write_bytes(b"PK\x03\x04 damaged")
    b = extract_features(img, "sift", 200, cache_directory=tmp_path)
    assert calls["n"] == 2
    _same(a, b)
    extract_features(img, "sift", 200, cache_directory=tmp_path)  # rewritten: a hit
    assert calls["n"] == 2


def test_no_directory_no_cache(tmp_path, calls, monkeypatch):
    monkeypatch.chdir(tmp_path)
    extract_features(leuven_crop(), "sift", 100)
    extract_features(leuven_crop(), "sift", 100)
    assert calls["n"] == 2 and list(tmp_path.iterdir()) == []


def test_the_key_depends_on_everything_it_names():
    base = feature_key(b"img", "sift", 10, {"opencv": "5.1"})
    assert base == feature_key(b"img", "sift", 10, {"opencv": "5.1"}) and len(base) == 32
    others = {feature_key(b"imh", "sift", 10, {"opencv": "5.1"}),
              feature_key(b"img", "orb", 10, {"opencv": "5.1"}),
              feature_key(b"img", "sift", 11, {"opencv": "5.1"}),
              feature_key(b"img", "sift", 10, {"opencv": "5.2"})}
    assert base not in others and len(others) == 4


def test_learned_features_are_cached_too(tmp_path, monkeypatch):
    skip_without_learned("disk")
    count = {"n": 0}
    real = ex._learned

    def counted(*args):
        count["n"] += 1
        return real(*args)

    monkeypatch.setattr(ex, "_learned", counted)
    img = leuven_crop(size=128)
    a = extract_features(img, "disk", 100, cache_directory=tmp_path)
    b = extract_features(img, "disk", 100, cache_directory=tmp_path)
    assert count["n"] == 1 and len(list(tmp_path.glob("disk-*.npz"))) == 1
    _same(a, b)
