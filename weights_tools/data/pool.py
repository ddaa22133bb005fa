"""A disk pool of precomputed rendered pairs, filled by worker processes, read by training.

Rendering a pair (two views, two SIFT runs, NN matching) costs about a second of CPU; the
training step should never wait for it. So pairs are rendered ahead of time, in
``workers`` processes, into ``.npz`` shards of ``shard_size`` pairs under a pool directory,
and the training loop reads whatever shards are complete (:class:`PoolReader`), mixing them
with geometric pairs drawn on the fly (:mod:`weights_tools.data.mix`).

Layout of a pool directory::

    manifest.json          spec (seed, variant, shard size), generator key, per-shard cost
    shard-000000.npz       pairs 0 .. shard_size - 1 (written to a temp name, then renamed)
    shard-000001.npz       ...

Pool pair ``k`` depends only on ``(seed, k)``, the generator's source and the OpenCV version
(the ``key`` in the manifest; a directory made with another key is refused), so shards may be
written in any order by any number of workers and the pool is append-only.

Variants (the per-pair :class:`~weights_tools.data.rendered.RenderConfig`):

* ``"v2"``: image size 640x480 to 1600x1200, SIFT 2000 (4000 on the two largest sizes),
  FOV 12-100 deg with log-uniform focal, principal points up to 12 % off centre, in-plane roll
  up to 180 deg on a quarter of the pairs (15 deg otherwise), scenes street / room / facade /
  object (turntable) 0.35 / 0.25 / 0.15 / 0.25;
* ``"tiny"``: 320x240, SIFT 500 (tests and smoke runs).

Run it from the command line (``python -m weights_tools.data.pool DIR --pairs 2000 --workers 1``)
or from ``weights_tools.train --data v2 --pool-dir DIR --pool-workers 1``.
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import inspect
import json
import multiprocessing as mp
import os
import textwrap
import time
from pathlib import Path

import numpy as np

__all__ = ["POOL_VARIANTS", "PoolReader", "fill_pool", "pool_key", "render_pool_pair",
           "start_background_fill"]

POOL_VARIANTS = ("v2", "tiny")
_V2_SIZES = ((640, 480), (800, 600), (1024, 768), (1280, 960), (1600, 1200))
_V2_SIZE_WEIGHTS = (0.25, 0.25, 0.2, 0.15, 0.15)


def _variant_config(rng: np.random.Generator, variant: str):
    from weights_tools.data.rendered import RenderConfig

    if variant == "tiny":
        return RenderConfig(image_size=(320, 240), n_features=500)
    if variant != "v2":
        raise ValueError(f"unknown pool variant {variant!r}; expected one of {POOL_VARIANTS}")
    i = int(rng.choice(len(_V2_SIZES), p=np.asarray(_V2_SIZE_WEIGHTS) / sum(_V2_SIZE_WEIGHTS)))
    roll = 180.0 if rng.random() < 0.25 else 15.0
    return RenderConfig(image_size=_V2_SIZES[i], n_features=4000 if i >= 3 else 2000,
                        fov_deg_range=(12.0, 100.0), fov_sampling="log_focal",
                        principal_offset_frac=0.12, roll_deg=roll,
                        scene_mix=(0.35, 0.25, 0.15, 0.25))


def _code_digest(source: str) -> bytes:
    """Digest of the code in ``source``, blind to comments, docstrings and layout."""
    tree = ast.parse(textwrap.dedent(source))
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr) and \
                isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str):
            node.body = body[1:] or [ast.Pass()]
    return hashlib.sha256(ast.dump(tree).encode()).digest()


def pool_key(variant: str) -> str:
    """Hash of the variant, the generators' code (not their comments or docstrings), the
    textures and the OpenCV version."""
    import cv2

    from bclfilter.bench import synthetic
    from weights_tools.data import rendered
    from weights_tools.data.rendered import texture_dir

    h = hashlib.sha256(json.dumps({"variant": variant, "opencv": cv2.__version__,
                                   "format": 1}).encode())
    for mod in (rendered, synthetic):
        h.update(_code_digest(inspect.getsource(mod)))
    h.update(_code_digest(inspect.getsource(_variant_config)))
    for p in sorted(texture_dir().glob("*.jpg")):
        h.update(hashlib.sha256(p.read_bytes()).digest())
    return h.hexdigest()[:16]


def render_pool_pair(seed: int, index: int, variant: str = "v2") -> dict:
    """Pool pair ``index``: arrays ``xs (M, 4)`` float64, ``ys (M,)``, ``ratios (M,)``,
    ``mutuals (M,)`` bool, ``R (3, 3)``, ``t (3,)``, ``K1``, ``K2 (3, 3)``, ``size (2,)`` and the
    scene name; ``M`` = SIFT keypoints of image 1."""
    from bclfilter.bench.synthetic import pair_rng
    from weights_tools.data.rendered import render_pair

    rng = pair_rng(seed, index)
    cfg = _variant_config(rng, variant)
    p = render_pair(rng, cfg)
    return {"xs": p.xs, "ys": p.ys, "ratios": p.ratios, "mutuals": p.mutuals, "R": p.R,
            "t": p.t, "K1": p.K1, "K2": p.K2, "size": np.asarray(p.size1), "scene": p.scene}


def _shard_path(directory: Path, i: int) -> Path:
    return directory / f"shard-{i:06d}.npz"


def _write_shard(directory: str, seed: int, variant: str, shard: int, shard_size: int) -> float:
    """Render and save one shard; returns the CPU-seconds spent (worker entry point)."""
    import torch

    torch.set_num_threads(1)
    directory = Path(directory)
    path = _shard_path(directory, shard)
    if path.is_file():
        return 0.0
    t0 = time.process_time()
    pairs = [render_pool_pair(seed, shard * shard_size + j, variant) for j in range(shard_size)]
    counts = np.array([len(p["ys"]) for p in pairs], np.int64)
    data = {
        "counts": counts,
        "xs": np.concatenate([p["xs"] for p in pairs]).astype(np.float32),
        "ys": np.concatenate([p["ys"] for p in pairs]).astype(np.float32),
        "ratios": np.concatenate([p["ratios"] for p in pairs]).astype(np.float32),
        "mutuals": np.concatenate([p["mutuals"] for p in pairs]).astype(bool),
        "R": np.stack([p["R"] for p in pairs]), "t": np.stack([p["t"] for p in pairs]),
        "K1": np.stack([p["K1"] for p in pairs]), "K2": np.stack([p["K2"] for p in pairs]),
        "size": np.stack([p["size"] for p in pairs]),
        "scene": np.array([p["scene"] for p in pairs]),
    }
    cpu = time.process_time() - t0
    data["cpu_seconds"] = np.float64(cpu)
    tmp = directory / f".{path.name}.{os.getpid()}.tmp.npz"
    np.savez(tmp, **data)
    os.replace(tmp, path)
    return cpu


def _manifest(directory: Path, seed: int, variant: str, shard_size: int) -> dict:
    """Create or check ``manifest.json`` (a pool of another spec or key is refused)."""
    directory.mkdir(parents=True, exist_ok=True)
    spec = {"seed": int(seed), "variant": variant, "shard_size": int(shard_size),
            "key": pool_key(variant)}
    path = directory / "manifest.json"
    if path.is_file():
        have = json.loads(path.read_text())
        if {k: have.get(k) for k in spec} != spec:
            raise ValueError(f"pool {directory} was made with {have}, not {spec}; use another "
                             "--pool-dir (the generator or its settings changed)")
        return have
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(spec, indent=1))
    os.replace(tmp, path)
    return spec


def fill_pool(directory, pairs: int, *, seed: int = 70_001, variant: str = "v2",
              shard_size: int = 16, workers: int = 1) -> dict:
    """Render missing shards until the pool holds at least ``pairs`` pairs.

    Args:
        directory: pool directory (created).
        pairs: target number of pairs (rounded up to whole shards).
        seed, variant, shard_size: the pool's spec (checked against ``manifest.json``).
        workers: processes rendering shards (0 or 1: in this process).

    Returns:
        ``{"shards": written, "cpu_seconds": total, "seconds_per_pair": cpu / pair,
        "wall_seconds": elapsed}`` for the shards written by this call.
    """
    directory = Path(directory)
    _manifest(directory, seed, variant, shard_size)
    n_shards = -(-int(pairs) // int(shard_size))
    todo = [i for i in range(n_shards) if not _shard_path(directory, i).is_file()]
    t0 = time.perf_counter()
    jobs = [(str(directory), seed, variant, i, shard_size) for i in todo]
    if workers <= 1:
        cpu = [_write_shard(*j) for j in jobs]
    else:
        with mp.get_context("spawn").Pool(int(workers)) as pool:
            cpu = pool.starmap(_write_shard, jobs)
    wall = time.perf_counter() - t0
    total = float(sum(cpu))
    res = {"shards": len(todo), "cpu_seconds": total, "wall_seconds": wall,
           "seconds_per_pair": total / (len(todo) * shard_size) if todo else None}
    if todo:  # record the measured cost next to the data
        path = directory / "manifest.json"
        man = json.loads(path.read_text())
        man.setdefault("fills", []).append({**res, "workers": int(workers)})
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(man, indent=1))
        os.replace(tmp, path)
    return res


def _background_main(directory, pairs, seed, variant, shard_size, workers):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        os.nice(5)
    except OSError:
        pass
    fill_pool(directory, pairs, seed=seed, variant=variant, shard_size=shard_size,
              workers=workers)


def start_background_fill(directory, pairs: int, *, seed: int = 70_001, variant: str = "v2",
                          shard_size: int = 16, workers: int = 1) -> mp.Process:
    """Fill the pool in a separate (niced) process; returns the started process.

    The manifest is checked here first, so a mismatching directory raises at once.
    """
    _manifest(Path(directory), seed, variant, shard_size)
    proc = mp.get_context("spawn").Process(
        target=_background_main, args=(str(directory), int(pairs), int(seed), variant,
                                       int(shard_size), max(int(workers), 1)), daemon=True)
    proc.start()
    return proc


class PoolReader:
    """Read access to the complete shards of a pool, for the training loop.

    ``size`` is the number of pairs usable now: the pairs of the contiguous run of complete
    shards from shard 0, as found by the last :meth:`refresh` (or given to it). It changes only
    when :meth:`refresh` is called, so a run that refreshes at fixed steps and records ``size``
    in its checkpoint reads the same pairs after a resume.
    """

    def __init__(self, directory, cache_shards: int = 8):
        self.directory = Path(directory)
        man = self.directory / "manifest.json"
        if not man.is_file():
            raise FileNotFoundError(f"{self.directory} is not a pool (no manifest.json)")
        self.manifest = json.loads(man.read_text())
        self.shard_size = int(self.manifest["shard_size"])
        self.size = 0
        self._cache: dict[int, dict] = {}
        self._cache_shards = int(cache_shards)

    def available(self) -> int:
        """Pairs in the contiguous complete shards on disk now."""
        i = 0
        while _shard_path(self.directory, i).is_file():
            i += 1
        return i * self.shard_size

    def refresh(self, size: int | None = None) -> int:
        """Set ``size`` to what is on disk (or to ``size``, e.g. from a checkpoint)."""
        if size is None:
            self.size = self.available()
        else:
            have = self.available()
            if size > have:
                raise ValueError(f"pool {self.directory} holds {have} complete pairs, the "
                                 f"checkpoint used {size}")
            self.size = int(size)
        return self.size

    def _shard(self, i: int) -> dict:
        if i not in self._cache:
            if len(self._cache) >= self._cache_shards:
                self._cache.pop(next(iter(self._cache)))
            with np.load(_shard_path(self.directory, i)) as z:
                d = {k: z[k] for k in z.files}
            d["offsets"] = np.concatenate([[0], np.cumsum(d["counts"])])
            self._cache[i] = d
        return self._cache[i]

    def get(self, k: int) -> dict:
        """Pool pair ``k`` (< ``size``): ``xs (M, 4)``, ``ys``, ``ratios``, ``mutuals (M,)``,
        ``R``, ``t``, ``K1``, ``K2``, ``size``, ``scene``, ``f`` (mean focal, px)."""
        if not 0 <= k < self.size:
            raise IndexError(f"pool pair {k} outside the usable 0..{self.size - 1}")
        s, j = divmod(int(k), self.shard_size)
        d = self._shard(s)
        a, b = d["offsets"][j], d["offsets"][j + 1]
        K1, K2 = d["K1"][j], d["K2"][j]
        return {"xs": d["xs"][a:b], "ys": d["ys"][a:b], "ratios": d["ratios"][a:b],
                "mutuals": d["mutuals"][a:b], "R": d["R"][j], "t": d["t"][j], "K1": K1, "K2": K2,
                "size": d["size"][j], "scene": str(d["scene"][j]),
                "f": 0.25 * float(K1[0, 0] + K1[1, 1] + K2[0, 0] + K2[1, 1])}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m weights_tools.data.pool",
                                description="Render pairs into a training pool directory.")
    p.add_argument("directory", type=Path)
    p.add_argument("--pairs", type=int, required=True)
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--seed", type=int, default=70_001)
    p.add_argument("--variant", choices=POOL_VARIANTS, default="v2")
    p.add_argument("--shard-size", type=int, default=16)
    a = p.parse_args(argv)
    res = fill_pool(a.directory, a.pairs, seed=a.seed, variant=a.variant,
                    shard_size=a.shard_size, workers=a.workers)
    print(json.dumps(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
