"""The per-image feature cache: one npz file per image, extractor and setting.

A file is named by :func:`feature_key`, a sha256 of the image's bytes (the file's bytes, or an
array's shape, dtype and bytes), the extractor, ``n_features``, the versions of the libraries
that computed the features and this cache's format, so an edited image, another setting or a
library upgrade misses instead of returning stale features. The cache stores plain arrays; it
knows nothing of :class:`bclfilter.features.Features`.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
import zipfile
from pathlib import Path

import numpy as np

__all__ = ["CACHE_FORMAT", "cache_file", "feature_key", "load_arrays", "save_arrays"]

#: Bumped when what a cache file holds changes (old files then miss).
CACHE_FORMAT = 1


def feature_key(data: bytes, extractor: str, n_features: int, versions: dict) -> str:
    """A 32-hex-digit key: sha256 of ``data`` and of the settings (``versions``: library name
    -> version string, plus any other setting that changes the result)."""
    h = hashlib.sha256(data)
    h.update(json.dumps({"extractor": extractor, "n_features": int(n_features),
                         "versions": versions, "format": CACHE_FORMAT},
                        sort_keys=True).encode())
    return h.hexdigest()[:32]


def cache_file(cache_directory: str | os.PathLike, key: str, extractor: str) -> Path:
    """``<cache_directory>/<extractor>-<key>.npz``."""
    return Path(cache_directory) / f"{extractor}-{key}.npz"


def load_arrays(path: Path) -> dict | None:
    """The arrays of a cache file, or None when it is missing or damaged (then recomputed)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
        return None


def save_arrays(path: Path, arrays: dict) -> None:
    """Write ``arrays`` to ``path`` atomically (a temporary file, then a rename); a cache that
    cannot be written warns instead of stopping the caller."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f"{path.stem}.part-{os.getpid()}.npz")
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    except OSError as exc:
        warnings.warn(f"could not write the feature cache {path}: {exc}", stacklevel=3)
