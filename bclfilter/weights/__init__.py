"""Loading BCLNet weights: the shipped default, a path, or ``$BCLFILTER_WEIGHTS``.

    model = bclfilter.load_model()                   # shipped weights (see the model card)
    model = bclfilter.load_model("my_run/best.pt")   # a checkpoint of weights_tools/train.py
    model = bclfilter.load_model("official.pth")     # the authors' checkpoint, converted
    model = bclfilter.load_model("v2")               # a shipped version by name (SHIPPED)

Files are read with ``torch.load(weights_only=True)`` and loaded with strict keys. Accepted
contents: a bare state dict (bclfilter or official key names, fp16 or fp32), or a dict holding
one under ``"model"`` (our training checkpoints) or ``"state_dict"`` (the official layout).

Integrity: a file whose metadata holds ``"sha256"`` (``weights_tools/export_weights.py``
writes it; the shipped file must have it) is checked against ``state_digest`` of its tensors;
every floating tensor must be finite; the config is range-checked (``BCLNetConfig``) before the
network is built. Any failure is a ``WeightsError`` naming the file.
"""

from __future__ import annotations

import hashlib
import os
import stat
from pathlib import Path

import torch

from bclfilter.devices import resolve_device
from bclfilter.model import BCLNet, BCLNetConfig, from_official

__all__ = ["DEFAULT_WEIGHTS", "ENV_VAR", "RETIRED", "SHIPPED", "WeightsError",
           "default_weights_path",
           "load_model", "load_state_dict", "resolve_weights", "state_digest"]

_WEIGHTS_DIR = Path(__file__).parent
#: Weights shipped in the package, by short name (trained by bclfilter on generated and
#: rendered data; docs/weights/MODEL_CARD.md describes them). ``load_model("v2")``,
#: ``--weights v2`` and ``BCLFILTER_WEIGHTS=v2`` accept these names and the files' stems.
SHIPPED: dict[str, str] = {"v2": "bclnet_outdoor_synth_v2.pt"}
#: Files that shipped once and left the package: name -> (file, commit that still holds it).
RETIRED: dict[str, tuple[str, str]] = {"v1": ("bclnet_outdoor_synth_v1.pt", "f086cdb")}
#: The default of the shipped ones.
DEFAULT_WEIGHTS = _WEIGHTS_DIR / SHIPPED["v2"]
#: Environment variable that overrides the default weights file.
ENV_VAR = "BCLFILTER_WEIGHTS"


class WeightsError(ValueError):
    """A weights file is missing, corrupt, or does not fit the model."""


def _shipped_paths() -> set[Path]:
    return {(_WEIGHTS_DIR / f).resolve() for f in SHIPPED.values()} | {DEFAULT_WEIGHTS.resolve()}


def resolve_weights(spec: str | os.PathLike) -> Path:
    """The file a weights argument names: a shipped name (``"v2"``, a key of ``SHIPPED``, or a
    shipped file's stem such as ``"bclnet_outdoor_synth_v2"``) or else a path, unchanged; a
    retired name (``RETIRED``) raises ``WeightsError`` saying where the file is.

    A path that is also a shipped name is taken as the shipped file only when no such file
    exists in the working directory.
    """
    if isinstance(spec, str) and spec and os.sep not in spec and "/" not in spec \
            and not Path(spec).exists():
        stems = {Path(f).stem: f for f in SHIPPED.values()}
        name = SHIPPED.get(spec) or stems.get(spec)
        if name is not None:
            return _WEIGHTS_DIR / name
        retired = RETIRED.get(spec) or {Path(f).stem: (f, c) for f, c in RETIRED.values()}.get(spec)
        if retired is not None:
            file, commit = retired
            raise WeightsError(
                f"the {spec!r} weights no longer ship with bclfilter (the shipped ones: "
                f"{sorted(SHIPPED)}); get the file from the repository's history with "
                f"`git show {commit}:bclfilter/weights/{file} > {file}` and load that path")
    return Path(spec)


def default_weights_path() -> Path:
    """``$BCLFILTER_WEIGHTS`` (a path or a shipped name) if set, else ``DEFAULT_WEIGHTS``."""
    env = os.environ.get(ENV_VAR)
    return resolve_weights(env) if env else DEFAULT_WEIGHTS


def state_digest(state: dict[str, torch.Tensor]) -> str:
    """SHA-256 (hex) of a state dict as stored: for each key in sorted order, the key, the
    dtype, the shape and the tensor's raw bytes. Independent of the file's zip/pickle layout."""
    h = hashlib.sha256()
    for key in sorted(state):
        t = state[key].detach().cpu().contiguous()
        h.update(f"{key}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


def _check_is_regular_file(path: Path) -> None:
    """Name what is at ``path`` when it is not a readable regular file (never opens a FIFO)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        hint = ""
        if os.sep not in str(path) and "/" not in str(path) and not path.suffix:
            hint = f" (not a shipped name either; those are {', '.join(sorted(SHIPPED))})"
        raise WeightsError(f"weights file not found: {path}{hint}") from None
    except OSError as exc:
        raise WeightsError(f"cannot access weights file {path}: {exc}") from None
    if stat.S_ISDIR(mode):
        raise WeightsError(f"weights path {path} is a directory, not a weights file")
    if not stat.S_ISREG(mode):
        kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(mode) else
                "a character device" if stat.S_ISCHR(mode) else
                "a block device" if stat.S_ISBLK(mode) else
                "a socket" if stat.S_ISSOCK(mode) else "not a regular file")
        raise WeightsError(f"weights path {path} is {kind}, not a weights file")
    if not os.access(path, os.R_OK):
        raise WeightsError(f"weights file {path} is not readable (permissions)")


def _check_integrity(path: Path, state: dict[str, torch.Tensor], meta: dict) -> None:
    expected = meta.get("sha256")
    if expected is None:
        if path.resolve() in _shipped_paths():
            raise WeightsError(f"{path}: the shipped weights file carries no SHA-256 digest; "
                               f"the install is damaged (reinstall bclfilter)")
    elif not isinstance(expected, str) or state_digest(state) != expected:
        raise WeightsError(f"{path}: SHA-256 of the tensors does not match the digest stored "
                           f"in the file: the file is corrupt (re-download or re-export it)")
    for key, value in state.items():
        if value.is_floating_point() and not bool(torch.isfinite(value).all()):
            bad = int((~torch.isfinite(value)).sum())
            raise WeightsError(f"{path}: tensor {key} holds {bad} NaN/inf values of "
                               f"{value.numel()}; refusing to load non-finite weights")


def load_state_dict(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict]:
    """Read a weights file: ``(state_dict as stored, metadata dict)``.

    Raises:
        WeightsError: missing file, a directory / FIFO / device, not a torch file, no state
            dict inside, a SHA-256 mismatch, or non-finite tensors.
    """
    path = Path(path)
    _check_is_regular_file(path)
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad file
        raise WeightsError(f"could not read {path} as a torch weights file "
                           f"(weights_only=True): {type(exc).__name__}: {exc}") from exc
    meta: dict = {}
    if isinstance(obj, dict) and isinstance(obj.get("model"), dict):
        meta = {k: v for k, v in obj.items() if k != "model" and not isinstance(v, dict)}
        meta.update(obj.get("meta", {}) if isinstance(obj.get("meta"), dict) else {})
        if isinstance(obj.get("config"), dict):
            meta["config"] = obj["config"]
        obj = obj["model"]
    elif isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict) or not obj or not all(
            isinstance(k, str) and isinstance(v, torch.Tensor) for k, v in obj.items()):
        raise WeightsError(f"{path} holds no state dict (expected a dict of tensors, or one "
                           f"under 'model' or 'state_dict'), got {type(obj).__name__}")
    _check_integrity(path, obj, meta)
    return obj, meta


def _clusters_of(state: dict[str, torch.Tensor]) -> int | None:
    """The Order-Aware cluster count stored in the weights (DiffPool's output channels)."""
    for key, value in state.items():
        if key.endswith("order_aware.pool.conv.weight") or key.endswith("down_1.conv.3.weight"):
            return int(value.shape[0])
    return None


def load_model(path: str | os.PathLike | None = None, *, device: str | torch.device | None = None,
               config: BCLNetConfig | None = None, precision: str = "auto") -> BCLNet:
    """A BCLNet in eval mode with weights loaded strictly, as float32.

    Args:
        path: weights file or shipped name (``"v2"``, see ``SHIPPED``); default
            ``$BCLFILTER_WEIGHTS`` or the shipped default.
        device: where to put the model (default CPU; ``"auto"``, ``"cuda:1"``, ... as in
            ``bclfilter.devices.resolve_device``).
        config: model config; default: outdoor, with the cluster count read from the weights.
        precision: ``"auto"`` (default), ``"bf16"`` or ``"fp32"``: ``BCLNet.set_precision``.
    Raises:
        WeightsError: missing, corrupt or mismatched file (the message lists missing and
            unexpected keys or the shape mismatch), an out-of-range config in the file.
        ValueError: a device this machine does not have.
    """
    target = resolve_device("cpu" if device is None else device)  # fail before reading
    if config is not None and not isinstance(config, BCLNetConfig):
        raise TypeError(f"config must be a BCLNetConfig or None, got {type(config).__name__} "
                        f"{config!r}")
    path = resolve_weights(path) if path is not None else default_weights_path()
    state, meta = load_state_dict(path)
    if config is None:
        cfg = meta.get("config") or {}
        try:
            if isinstance(cfg, dict) and cfg:
                config = BCLNetConfig.from_dict(cfg)
            else:
                clusters = _clusters_of(state)
                config = BCLNetConfig(clusters=clusters) if clusters else BCLNetConfig()
        except (ValueError, TypeError) as exc:
            raise WeightsError(f"{path}: invalid model config in the file: {exc}") from None
    model = BCLNet(config, precision=precision)
    state = {k.removeprefix("module."): v for k, v in state.items()}
    ours = model.state_dict()
    try:
        if set(state) != set(ours) and any(k.startswith("ds_") for k in state):
            state = from_official(model, state)
        for key, value in state.items():
            if key in ours and ours[key].shape != value.shape:
                raise WeightsError(f"{path}: {key} has shape {tuple(value.shape)}, the model "
                                   f"({config}) expects {tuple(ours[key].shape)}")
        state = {k: v.to(ours[k].dtype) if k in ours and v.is_floating_point() else v
                 for k, v in state.items()}
        model.load_state_dict(state, strict=True)
    except WeightsError:
        raise
    except (RuntimeError, KeyError, ValueError) as exc:
        raise WeightsError(f"{path} does not fit BCLNet({config}): {exc}") from exc
    return model.to(target).eval()
