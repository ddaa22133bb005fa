"""Versioned, deterministic benchmark suites of two-view correspondence sets.

    suite = load_suite("synthetic-v1")          # or "rendered-v1", "h5:/data/yfcc-test.hdf5"
    for bucket, pairs in suite.by_bucket().items():
        ...  # pair.xs (N, 4), pair.ys (N,), pair.R, pair.t, pair.threshold_normalized(1.0)

Suites
------
``synthetic-v1``
    :mod:`bclfilter.bench.synthetic` (default outdoor preset), ``N = 2000``, four buckets of 100
    pairs with the construction inlier ratio FIXED at 5 / 10 / 20 / 40 %. Bucket ``r`` uses the
    seed ``41000 + 100 r`` (41005, 41010, 41020, 41040); pairs are interleaved bucket by
    bucket (suite pair ``k`` is pair ``k // 4`` of bucket ``k % 4``), so ``limit`` keeps the
    buckets balanced. Note that the protocol's labels (``ys < 1e-4``) count more inliers than
    the construction does (near-miss outliers sliding along the epipolar line fall inside the
    label band): the 5 % bucket has about 10 % label inliers. Both ratios are kept per pair.
    Generation: about 0.006 CPU-seconds per pair (3.4 s wall for the suite on a busy machine).
``rendered-v1``
    :mod:`weights_tools.data.rendered` (``RenderConfig()``, 640 x 480, SIFT 2000, NN matching
    without ratio test), 200 pairs from seed 52001, bucketed by their actual label inlier ratio:
    ``<7.5%``, ``7.5-15%``, ``15-30%``, ``>=30%`` (17 / 45 / 106 / 32 pairs with OpenCV 5.1).
    Generation: about 0.45 CPU-seconds per pair on one core (measured 0.44: about 90 CPU-seconds
    for the suite; 3 minutes of wall time on a busy 2-core machine), once: it is cached.
``synthetic-tiny``, ``rendered-tiny``
    Small variants for tests and smoke runs (3 pairs per bucket with ``N = 256``; 4 rendered
    pairs at 320 x 240 with 500 SIFT features).
``h5:PATH``
    A user's OANet-layout HDF5 file (:mod:`bclfilter.bench.hdf5`), pairs in file order,
    bucketed by label inlier ratio like ``rendered-v1``. A pixel threshold needs the focal
    lengths (groups ``f1s``/``f2s``); a pair without them uses ``threshold_px /
    ASSUMED_FOCAL_PX`` (1000 px, so the default 1 px becomes 1e-3, the normalized RANSAC
    threshold of the OANet / BCLNet reference code).
``images:DIR``, ``images:strecha-mini``
    Real photographs with ground-truth cameras (:mod:`bclfilter.bench.images`): a scene folder
    (images + ``cameras.json``) or a folder of them; every pair ``gap`` apart (default 2, 3,
    4; ``gaps=``), SIFT 2000 + plain nearest neighbour (``ratio=``, ``mutual=`` for the
    filtered variants), bucketed ``gap 2``, ``gap 3``, ... ``strecha-mini`` is the shipped
    set (three Strecha scenes at 640 px). Per-image features are cached; pairs are not.

Caching
-------
Generated suites are written once to ``$BCLFILTER_CACHE`` (default ``~/.cache/bclfilter``)
as an OANet-layout HDF5 file (``xs ys Rs ts [ratios mutuals] cx1s cy1s cx2s cy2s f1s f2s``,
principal points absolute, plus groups ``K1s``/``K2s`` with the full intrinsics and
``nominal`` with the construction inlier ratio). The file name holds a hash of the suite name,
version, generator parameters, the generator's source code, the textures and the OpenCV
version (SIFT), so a change to any of them regenerates instead of reading stale data. The
cache keeps a prefix of the suite: ``limit`` smaller than what is cached reads a prefix,
larger generates the missing pairs (pair ``k`` depends only on the seed and ``k``).
Fresh and cached pairs are identical: both pass through the float32 OANet record.
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bclfilter.bench.hdf5 import PairRecord, count_pairs, read_pairs, write_pairs
from bclfilter.bench.pairs import (
    ASSUMED_FOCAL_PX,
    CACHE_ENV_VAR,
    INLIER_THRESHOLD,
    RATIO_BUCKETS,
    Suite,
    SuitePair,
    bucket_of,
    cache_dir,
)

__all__ = [
    "ASSUMED_FOCAL_PX",
    "CACHE_ENV_VAR",
    "INLIER_THRESHOLD",
    "RATIO_BUCKETS",
    "SUITES",
    "Suite",
    "SuitePair",
    "SuiteSpec",
    "bucket_of",
    "cache_dir",
    "list_suites",
    "load_suite",
]

_CACHE_FORMAT = 1


def _mean_focal(f) -> float | None:
    return None if f is None else float(np.mean(f))


def _pair_from_record(index: int, rec: PairRecord, bucket: str | None, K1=None, K2=None,
                      nominal: float | None = None) -> SuitePair:
    ratio = float(np.mean(rec.ys < INLIER_THRESHOLD)) if rec.num_points else 0.0
    return SuitePair(
        index=index, xs=rec.xs, ys=rec.ys, R=rec.R.astype(np.float64),
        t=rec.t.astype(np.float64), K1=None if K1 is None else np.asarray(K1, np.float64),
        K2=None if K2 is None else np.asarray(K2, np.float64), f1=_mean_focal(rec.f1),
        f2=_mean_focal(rec.f2), inlier_ratio=ratio,
        bucket=bucket if bucket is not None else bucket_of(ratio), nominal_ratio=nominal,
        ratios=rec.ratios, mutuals=rec.mutuals)


@dataclass(frozen=True)
class SuiteSpec:
    """A generated suite: name, version, size, how pair ``k`` is made, how it is bucketed.

    ``make(start, count)`` returns ``[(PairRecord, K1, K2, nominal_ratio_or_None), ...]``
    for suite pairs ``start .. start + count - 1``; ``bucket(k, nominal, ratio)`` labels them.
    """

    name: str
    version: int
    description: str
    size: int
    buckets: tuple[str, ...]
    params: dict
    make: Callable[[int, int], list]
    bucket: Callable[[int, float | None, float], str]
    sources: tuple[str, ...]  # modules whose source code is part of the cache key

    def cache_key(self) -> str:
        import cv2

        h = hashlib.sha256()
        h.update(json.dumps({"name": self.name, "version": self.version,
                             "params": self.params, "format": _CACHE_FORMAT,
                             "opencv": cv2.__version__}, sort_keys=True, default=str).encode())
        for mod in self.sources:
            module = _renderer() if mod == _RENDERER else importlib.import_module(mod)
            h.update(inspect.getsource(module).encode())
        if _RENDERER in self.sources:
            for p in sorted(_renderer().texture_dir().glob("*.jpg")):
                h.update(p.name.encode())
                h.update(hashlib.sha256(p.read_bytes()).digest())
        return h.hexdigest()[:16]


# -- synthetic


_SYN_RATIOS = (0.05, 0.10, 0.20, 0.40)


def _syn_label(r: float) -> str:
    return f"{round(r * 100)}%"


def _syn_seed(r: float) -> int:
    return 41000 + round(r * 100)


def _synthetic_spec(name: str, per_bucket: int, n_points: int, description: str) -> SuiteSpec:
    def make(start: int, count: int) -> list:
        from bclfilter.bench.synthetic import SyntheticConfig, generate_pairs

        out = []
        for k in range(start, start + count):
            r = _SYN_RATIOS[k % len(_SYN_RATIOS)]
            cfg = SyntheticConfig.from_dict({"n_points": n_points, "inlier_ratio": r})
            p = generate_pairs(_syn_seed(r), 1, cfg, start=k // len(_SYN_RATIOS))[0]
            out.append((p.to_record(), p.K1, p.K2, float(p.inlier_ratio)))
        return out

    def bucket(k: int, nominal: float | None, ratio: float) -> str:
        return _syn_label(_SYN_RATIOS[k % len(_SYN_RATIOS)])

    return SuiteSpec(
        name=name, version=1, description=description, size=per_bucket * len(_SYN_RATIOS),
        buckets=tuple(_syn_label(r) for r in _SYN_RATIOS),
        params={"n_points": n_points, "ratios": _SYN_RATIOS, "per_bucket": per_bucket,
                "seeds": [_syn_seed(r) for r in _SYN_RATIOS], "interleaved": True},
        make=make, bucket=bucket, sources=("bclfilter.bench.synthetic",))


# -- rendered

#: The rendered-scene generator is training code: a source checkout has it, the wheel does not.
_RENDERER = "weights_tools.data.rendered"


def _renderer():
    try:
        return importlib.import_module(_RENDERER)
    except ModuleNotFoundError as exc:
        if exc.name not in ("weights_tools", "weights_tools.data", _RENDERER):
            raise
        raise ModuleNotFoundError(
            "the rendered suites (rendered-v1, rendered-tiny) are made by "
            f"{_RENDERER}, the training tools of a source checkout of bclfilter, which the "
            "installed package does not ship: run `python -m bclfilter bench ...` from the "
            "repository root of a checkout (pip install -e .)", name=_RENDERER) from exc


def _rendered_spec(name: str, size: int, seed: int, overrides: dict,
                   description: str) -> SuiteSpec:
    def make(start: int, count: int) -> list:
        rendered = _renderer()
        cfg = rendered.RenderConfig.from_dict(overrides)
        out = []
        for p in rendered.generate_rendered_pairs(seed, count, cfg, start=start):
            out.append((p.to_record(), p.K1, p.K2, None))
        return out

    def bucket(k: int, nominal: float | None, ratio: float) -> str:
        return bucket_of(ratio)

    return SuiteSpec(
        name=name, version=1, description=description, size=size,
        buckets=tuple(label for _, label in RATIO_BUCKETS),
        params={"seed": seed, "size": size, "config": overrides},
        make=make, bucket=bucket,
        sources=(_RENDERER, "bclfilter.bench.synthetic"))


SUITES: dict[str, SuiteSpec] = {
    s.name: s for s in (
        _synthetic_spec("synthetic-v1", 100, 2000,
                        "synthetic generator, N=2000, construction inlier ratio 5/10/20/40 %, "
                        "100 pairs each"),
        _synthetic_spec("synthetic-tiny", 3, 256,
                        "synthetic generator, N=256, 5/10/20/40 %, 3 pairs each (tests)"),
        _rendered_spec("rendered-v1", 200, 52001, {},
                       "rendered textured scenes, 640x480, SIFT 2000 + NN matching, 200 pairs, "
                       "bucketed by actual inlier ratio"),
        _rendered_spec("rendered-tiny", 4, 52001,
                       {"image_size": (320, 240), "n_features": 500},
                       "rendered textured scenes, 320x240, SIFT 500, 4 pairs (tests)"),
    )
}


def list_suites() -> list[str]:
    """Names of the built-in suites (``h5:PATH`` and ``images:DIR`` are accepted too)."""
    return list(SUITES)


# ----------------------------------------------------------------------------- cache I/O


def _write_cache(path: Path, items: list, key: str, spec: SuiteSpec) -> None:
    import h5py

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f"{path.name}.part-{os.getpid()}")
    try:
        write_pairs(tmp, [it[0] for it in items])
        with h5py.File(tmp, "a") as f:
            for group, j in (("K1s", 1), ("K2s", 2)):
                g = f.create_group(group)
                for i, it in enumerate(items):
                    g.create_dataset(str(i), data=np.asarray(it[j], np.float64))
            f.create_dataset("nominal", data=np.array(
                [np.nan if it[3] is None else it[3] for it in items], np.float64))
            f.attrs["suite"] = spec.name
            f.attrs["version"] = spec.version
            f.attrs["key"] = key
            f.attrs["params"] = json.dumps(spec.params, default=str)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _read_cache(path: Path, count: int) -> list:
    import h5py

    records = read_pairs(path, list(range(count)))
    with h5py.File(path, "r") as f:
        K1 = [f["K1s"][str(i)][()] for i in range(count)]
        K2 = [f["K2s"][str(i)][()] for i in range(count)]
        nominal = f["nominal"][:count]
    return [(rec, k1, k2, None if np.isnan(nm) else float(nm))
            for rec, k1, k2, nm in zip(records, K1, K2, nominal)]


def _cached_count(path: Path) -> int:
    if not path.is_file():
        return 0
    try:
        return count_pairs(path)
    except Exception:  # noqa: BLE001 - a corrupt cache file is regenerated
        return 0


# ----------------------------------------------------------------------------- loading


def _check_limit(limit) -> int | None:
    if limit is None:
        return None
    if int(limit) != limit or limit < 0:
        raise ValueError(f"limit must be a non-negative integer or None, got {limit!r}")
    return int(limit)


def _generate(spec: SuiteSpec, start: int, count: int, progress: bool) -> list:
    if not progress or count <= 1:
        return spec.make(start, count)
    from tqdm import tqdm

    out = []
    for k in tqdm(range(start, start + count), desc=f"generating {spec.name}", unit="pair",
                  leave=False):
        out += spec.make(k, 1)
    return out


def _load_generated(spec: SuiteSpec, limit: int | None, cache: bool, progress: bool,
                    directory: Path | None) -> Suite:
    want = spec.size if limit is None else min(limit, spec.size)
    key = spec.cache_key()
    path = (directory or cache_dir()) / f"{spec.name}-v{spec.version}-{key}.hdf5"
    have = _cached_count(path) if cache else 0
    t0 = time.perf_counter()
    items = _read_cache(path, min(have, want)) if have else []
    read_s = time.perf_counter() - t0
    generated, gen_s = 0, 0.0
    if len(items) < want:  # the cache holds a shorter prefix (or nothing): extend it
        generated = want - len(items)
        t0 = time.perf_counter()
        items += _generate(spec, len(items), generated, progress)
        gen_s = time.perf_counter() - t0
        if cache:
            try:
                _write_cache(path, items, key, spec)
            except (OSError, ImportError) as exc:  # a read-only home must not stop a benchmark
                import warnings

                warnings.warn(f"could not write the suite cache {path}: {exc}", stacklevel=3)
    pairs = [_pair_from_record(k, rec, spec.bucket(k, nominal, float(np.mean(
        rec.ys < INLIER_THRESHOLD)) if rec.num_points else 0.0), K1, K2, nominal)
             for k, (rec, K1, K2, nominal) in enumerate(items)]
    info = {"cache_path": str(path) if cache else None, "from_cache": min(have, want),
            "generated": generated, "generation_seconds": gen_s, "cache_read_seconds": read_s,
            "seconds_per_generated_pair": gen_s / generated if generated else None,
            "version": spec.version, "key": key}
    return Suite(spec.name, spec.description, spec.buckets, pairs, info)


def _load_h5(path: str, limit: int | None) -> Suite:
    if not Path(path).is_file():
        raise FileNotFoundError(f"suite 'h5:{path}': no such file")
    n = count_pairs(path)
    want = n if limit is None else min(limit, n)
    records = read_pairs(path, list(range(want)))
    pairs = [_pair_from_record(k, rec, None) for k, rec in enumerate(records)]
    missing = sum(not p.has_focal for p in pairs)
    desc = f"OANet-layout HDF5 file {path} ({n} pairs)"
    info = {"path": path, "pairs_in_file": n, "pairs_without_focal": missing,
            "assumed_focal_px": ASSUMED_FOCAL_PX if missing else None}
    return Suite(f"h5:{path}", desc, tuple(label for _, label in RATIO_BUCKETS), pairs, info)


def load_suite(name: str, *, limit: int | None = None, cache: bool = True,
               progress: bool = False, cache_directory: str | os.PathLike | None = None,
               gaps=None, ratio: float | None = None, mutual: bool = False,
               features: str = "sift", matcher: str | None = None,
               n_features: int | None = None) -> Suite:
    """Load (generate, or read from the cache) a benchmark suite.

    Args:
        name: one of :func:`list_suites` or ``"h5:PATH"`` for an OANet-layout file.
        limit: keep only the first ``limit`` pairs in suite order (``synthetic-*`` suites
            interleave their buckets, so the buckets stay balanced); None keeps all.
        cache: read / write the generated pairs under :func:`cache_dir` (``h5:`` suites are
            read directly and never cached).
        progress: a tqdm bar while generating.
        cache_directory: overrides :func:`cache_dir`.
        gaps, ratio, mutual, features, matcher, n_features: options of the ``images:``
            suites only
            (:func:`bclfilter.bench.images.load_images_suite`).

    Returns:
        A :class:`Suite`.

    Raises:
        ValueError: unknown suite name or a bad ``limit``.
        FileNotFoundError: an ``h5:`` path that does not exist.
    """
    limit = _check_limit(limit)
    if not isinstance(name, str):
        raise TypeError(f"suite name must be a string, got {type(name).__name__}")
    if name.startswith("images:"):
        from bclfilter.bench.images import load_images_suite

        return load_images_suite(name[7:], gaps=gaps, ratio=ratio, mutual=mutual, limit=limit,
                                 cache=cache, cache_directory=cache_directory,
                                 progress=progress, features=features, matcher=matcher,
                                 **({} if n_features is None else {"n_features": n_features}))
    if gaps is not None or ratio is not None or mutual or features != "sift" or matcher \
            or n_features is not None:
        raise ValueError(f"gaps / ratio / mutual / features / matcher / n_features apply to "
                         f"'images:' suites only, not {name!r}")
    if name.startswith("h5:"):
        return _load_h5(name[3:], limit)
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r}; expected one of {list_suites()}, "
                         "'h5:/path/to/file.hdf5' or 'images:DIR' / 'images:strecha-mini'")
    directory = Path(cache_directory) if cache_directory is not None else None
    return _load_generated(SUITES[name], limit, cache, progress, directory)
