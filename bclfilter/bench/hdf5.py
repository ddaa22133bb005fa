"""Read and write correspondence sets in the HDF5 layout of the OANet dump scripts.

The public YFCC100M / SUN3D dumps (``yfcc-sift-2000-train.hdf5`` and friends, made by the
OANet ``dump_match`` scripts and used unchanged by CLNet, NCMNet, ConvMatch and BCLNet) are one
HDF5 file per split. The file holds one group per quantity; each group holds one dataset per
image pair, keyed ``"0"``, ``"1"``, ... Different pairs may have a different number N of
correspondences. On disk (all float32)::

    xs       (1, N, 4)  normalized correspondences [x1 y1 x2 y2]        required
    ys       (N, 1)     GT symmetric epipolar distance                    required
    Rs       (3, 3)     relative rotation                                 required
    ts       (3, 1)     relative translation (unit norm)                  required
    ratios   (N,)       Lowe ratio of each match                          optional
    mutuals  (N,)       1 if the match is mutual nearest neighbour, else 0 optional
    cx1s cy1s cx2s cy2s (1,)  principal points                            optional
    f1s f2s  (1, 2)     focal lengths                                     optional

:func:`write_pairs` writes exactly these shapes. The readers are tolerant: ``ys``, ``ratios``
and ``mutuals`` may be (N,) or (N, 1), ``xs`` may be (N, 4), ``ts`` (3,), ``f1s`` (2,), and any
dtype is cast to float32; a missing optional group gives ``None`` in :class:`PairRecord`.

h5py is an optional dependency (``pip install bclfilter[data]``); it is imported only when a
file is opened, so this module imports without it.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, fields
from operator import index as _as_index
from typing import Any, Callable

import numpy as np

__all__ = [
    "OPTIONAL_GROUPS",
    "REQUIRED_GROUPS",
    "OANetDataset",
    "OANetLayoutError",
    "PairRecord",
    "count_pairs",
    "read_pairs",
    "write_pairs",
]

#: Groups every OANet-layout file must have.
REQUIRED_GROUPS = ("xs", "ys", "Rs", "ts")
#: Groups that may be absent (the corresponding :class:`PairRecord` field is then None).
OPTIONAL_GROUPS = ("ratios", "mutuals", "cx1s", "cy1s", "cx2s", "cy2s", "f1s", "f2s")

# PairRecord field <-> HDF5 group
_FIELD_TO_GROUP = {
    "xs": "xs",
    "ys": "ys",
    "R": "Rs",
    "t": "ts",
    "ratios": "ratios",
    "mutuals": "mutuals",
    "cx1": "cx1s",
    "cy1": "cy1s",
    "cx2": "cx2s",
    "cy2": "cy2s",
    "f1": "f1s",
    "f2": "f2s",
}
_OPTIONAL_FIELDS = ("ratios", "mutuals", "cx1", "cy1", "cx2", "cy2", "f1", "f2")


class OANetLayoutError(ValueError):
    """A file (or one pair in it) does not follow the OANet HDF5 layout."""


def _require_h5py():
    try:
        import h5py
    except ImportError as exc:  # pragma: no cover - exercised in a subprocess test
        raise ImportError(
            "reading or writing OANet HDF5 files needs h5py, an optional dependency of "
            "bclfilter: pip install bclfilter[data]  (or: pip install h5py)"
        ) from exc
    return h5py


# --------------------------------------------------------------------------- shape coercion


def _f32(value, name: str) -> np.ndarray:
    try:
        return np.asarray(value, dtype=np.float32)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot convert to a float32 array ({exc})") from exc


def _vector(value, name: str, length: int | None) -> np.ndarray:
    """(L,) float32 from (L,), (L, 1) or (1, L); ``length`` None accepts any L."""
    arr = _f32(value, name)
    shape = arr.shape
    ok = arr.ndim == 1 or (arr.ndim == 2 and 1 in shape)
    if ok:
        arr = arr.reshape(-1)
    if not ok or (length is not None and arr.shape[0] != length):
        want = "L" if length is None else str(length)
        raise ValueError(f"{name}: expected shape ({want},) or ({want}, 1), got {shape}")
    return arr


def _points(value, name: str = "xs") -> np.ndarray:
    """(N, 4) float32 from (N, 4) or (1, N, 4)."""
    arr = _f32(value, name)
    shape = arr.shape
    if arr.ndim == 3 and shape[0] == 1:
        arr = arr[0]
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"{name}: expected shape (N, 4) or (1, N, 4), got {shape}")
    return arr


def _rotation(value, name: str = "R") -> np.ndarray:
    """(3, 3) float32 from (3, 3), (1, 3, 3) or (9,)."""
    arr = _f32(value, name)
    if arr.shape not in ((3, 3), (1, 3, 3), (9,)):
        raise ValueError(f"{name}: expected shape (3, 3), got {arr.shape}")
    return arr.reshape(3, 3)


def _scalar(value, name: str) -> float:
    arr = _f32(value, name)
    if arr.size != 1:
        raise ValueError(f"{name}: expected a scalar or shape (1,), got {arr.shape}")
    return float(arr.reshape(()))


# --------------------------------------------------------------------------- record


@dataclass(eq=False)
class PairRecord:
    """One image pair of an OANet-layout file (N correspondences).

    Array fields are normalized on construction to float32 and to the shapes below; the
    constructor also accepts the on-disk shapes (xs (1, N, 4), ys (N, 1), t (3, 1), f (1, 2)).

    Attributes:
        xs: (N, 4) float32 normalized correspondences ``[x1, y1, x2, y2]``.
        ys: (N,) float32 ground-truth symmetric epipolar distance (inlier if < 1e-4).
        R: (3, 3) float32 relative rotation.
        t: (3,) float32 relative translation (unit norm in the public dumps).
        ratios: (N,) float32 Lowe ratio of each match, or None.
        mutuals: (N,) float32 1.0 for a mutual nearest neighbour, else 0.0, or None.
        cx1, cy1, cx2, cy2: principal points (float), or None. In the YFCC calibration these
            are offsets from the image centre.
        f1, f2: (2,) float32 focal lengths ``(fx, fy)``, or None.
    """

    xs: np.ndarray
    ys: np.ndarray
    R: np.ndarray
    t: np.ndarray
    ratios: np.ndarray | None = None
    mutuals: np.ndarray | None = None
    cx1: float | None = None
    cy1: float | None = None
    cx2: float | None = None
    cy2: float | None = None
    f1: np.ndarray | None = None
    f2: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.xs = _points(self.xs, "xs")
        n = self.xs.shape[0]
        self.ys = _vector(self.ys, "ys", n)
        self.R = _rotation(self.R, "R")
        self.t = _vector(self.t, "t", 3)
        if self.ratios is not None:
            self.ratios = _vector(self.ratios, "ratios", n)
        if self.mutuals is not None:
            self.mutuals = _vector(self.mutuals, "mutuals", n)
        for name in ("cx1", "cy1", "cx2", "cy2"):
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, _scalar(value, name))
        for name in ("f1", "f2"):
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, _vector(value, name, 2))

    @property
    def num_points(self) -> int:
        """N, the number of correspondences."""
        return int(self.xs.shape[0])

    def to_dict(self) -> dict[str, Any]:
        """The fields as a plain dict (None fields included)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def _on_disk(record: PairRecord, field: str) -> np.ndarray:
    """The field of ``record`` in the exact shape of the public dumps (float32)."""
    value = getattr(record, field)
    if field == "xs":
        return value.reshape(1, -1, 4)
    if field == "ys":
        return value.reshape(-1, 1)
    if field == "R":
        return value.reshape(3, 3)
    if field == "t":
        return value.reshape(3, 1)
    if field in ("ratios", "mutuals"):
        return value.reshape(-1)
    if field in ("cx1", "cy1", "cx2", "cy2"):
        return np.asarray([value], dtype=np.float32)
    if field in ("f1", "f2"):
        return value.reshape(1, 2)
    raise KeyError(field)  # pragma: no cover


# --------------------------------------------------------------------------- writing


def write_pairs(path: str | os.PathLike, records: Iterable[PairRecord]) -> int:
    """Write pairs to ``path`` in exactly the OANet layout (see the module docstring).

    The file is written to a temporary name next to ``path`` and moved into place when
    complete, so an existing ``path`` is replaced only on success. An optional group
    (ratios, mutuals, cx1s, ..., f2s) is written when the first record has that field set;
    then every record must have it set, and when the first record has it None, every record
    must have it None.

    Args:
        path: destination file, e.g. ``"mydata-sift-2000-train.hdf5"``.
        records: the pairs, keyed "0", "1", ... in iteration order.

    Returns:
        The number of pairs written.

    Raises:
        TypeError: if a record is not a :class:`PairRecord`.
        ValueError: if an optional field is set on some records but None on others.
        ImportError: if h5py is not installed.
    """
    h5py = _require_h5py()
    path = os.fspath(path)
    tmp = f"{path}.tmp-{os.getpid()}"
    count = 0
    try:
        with h5py.File(tmp, "w") as f:
            for group in REQUIRED_GROUPS:
                f.create_group(group)
            present: dict[str, bool] | None = None
            for i, rec in enumerate(records):
                if not isinstance(rec, PairRecord):
                    raise TypeError(f"records[{i}]: expected PairRecord, got {type(rec).__name__}")
                has = {name: getattr(rec, name) is not None for name in _OPTIONAL_FIELDS}
                if present is None:
                    present = has
                    for name, is_set in has.items():
                        if is_set:
                            f.create_group(_FIELD_TO_GROUP[name])
                else:
                    for name in _OPTIONAL_FIELDS:
                        if has[name] != present[name]:
                            state = "set" if present[name] else "None"
                            raise ValueError(
                                f"records[{i}].{name} is {'set' if has[name] else 'None'} but "
                                f"records[0].{name} is {state}: an optional field must be set "
                                "on all records or on none"
                            )
                key = str(i)
                for name, group in _FIELD_TO_GROUP.items():
                    if getattr(rec, name) is not None:
                        f[group].create_dataset(key, data=_on_disk(rec, name))
                count += 1
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise
    return count


# --------------------------------------------------------------------------- reading


def _check_layout(f, path: str) -> None:
    missing = [g for g in REQUIRED_GROUPS if g not in f]
    if missing:
        raise OANetLayoutError(
            f"{path}: not an OANet-layout file, required group(s) {missing} missing "
            f"(found: {sorted(f.keys())}; required: {list(REQUIRED_GROUPS)})"
        )


def _count(f) -> int:
    return len(f["xs"])


def _normalize_index(i, n: int) -> int:
    try:
        i = _as_index(i)
    except TypeError:
        raise TypeError(f"pair index must be an integer, got {type(i).__name__}") from None
    j = i + n if i < 0 else i
    if not 0 <= j < n:
        raise IndexError(f"pair index {i} out of range for a file with {n} pairs")
    return j


def _read_one(f, i: int, path: str) -> PairRecord:
    key = str(i)
    values: dict[str, Any] = {}
    for name, group in _FIELD_TO_GROUP.items():
        if group not in f:
            continue  # only optional groups can be absent here (checked by _check_layout)
        if key not in f[group]:
            if group in REQUIRED_GROUPS:
                raise OANetLayoutError(
                    f"{path}: pair {key} missing from required group '{group}' "
                    f"('xs' has {_count(f)} pairs, '{group}' has {len(f[group])})"
                )
            continue
        values[name] = f[group][key][()]
    try:
        return PairRecord(**values)
    except ValueError as exc:
        raise OANetLayoutError(f"{path}: pair {key}: {exc}") from exc


def count_pairs(path: str | os.PathLike) -> int:
    """Number of pairs in an OANet-layout file (the number of datasets in group ``xs``).

    Raises:
        OANetLayoutError: if a required group is missing.
        ImportError: if h5py is not installed.
    """
    h5py = _require_h5py()
    path = os.fspath(path)
    with h5py.File(path, "r") as f:
        _check_layout(f, path)
        return _count(f)


def read_pairs(
    path: str | os.PathLike, indices: Sequence[int] | None = None
) -> list[PairRecord]:
    """Read pairs from an OANet-layout file.

    Args:
        path: an HDF5 file in the OANet layout (public dump or :func:`write_pairs` output).
        indices: pair indices to read, in that order (negative values count from the end);
            None reads all pairs.

    Returns:
        One :class:`PairRecord` per index, arrays float32; fields of absent optional groups
        are None.

    Raises:
        OANetLayoutError: if a required group or a pair's dataset is missing, or a dataset has
            a shape outside the layout.
        IndexError: if an index is out of range.
        ImportError: if h5py is not installed.
    """
    h5py = _require_h5py()
    path = os.fspath(path)
    with h5py.File(path, "r") as f:
        _check_layout(f, path)
        n = _count(f)
        wanted = range(n) if indices is None else [_normalize_index(i, n) for i in indices]
        return [_read_one(f, i, path) for i in wanted]


class OANetDataset:
    """Lazy, map-style dataset over an OANet-layout HDF5 file.

    The file is opened on the first ``__getitem__`` in each process (and reopened after a
    fork), never pickled, so the dataset can be handed to ``torch.utils.data.DataLoader``
    with worker processes. Pairs have different N: give the DataLoader a ``collate_fn``
    (or use ``batch_size=None``). No torch import happens here.

    Args:
        path: an HDF5 file in the OANet layout.
        transform: optional callable applied to each :class:`PairRecord` before it is
            returned (e.g. conversion to tensors).

    Raises:
        OANetLayoutError: (on construction) if a required group is missing.
        ImportError: if h5py is not installed.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        transform: Callable[[PairRecord], Any] | None = None,
    ) -> None:
        self.path = os.fspath(path)
        self.transform = transform
        self._len = count_pairs(self.path)
        self._file = None
        self._pid: int | None = None

    def __len__(self) -> int:
        return self._len

    def _handle(self):
        if self._file is None or self._pid != os.getpid():
            h5py = _require_h5py()
            self._file = h5py.File(self.path, "r")
            self._pid = os.getpid()
            _check_layout(self._file, self.path)
        return self._file

    def __getitem__(self, i) -> Any:
        j = _normalize_index(i, self._len)
        record = _read_one(self._handle(), j, self.path)
        return record if self.transform is None else self.transform(record)

    def close(self) -> None:
        """Close the file handle of this process (it is reopened on the next access)."""
        if self._file is not None and self._pid == os.getpid():
            self._file.close()
        self._file = None
        self._pid = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_file"] = None
        state["_pid"] = None
        return state

    def __repr__(self) -> str:
        return f"OANetDataset({self.path!r}, num_pairs={self._len})"
