"""Loading BCLNet weights: the shipped default, a path, or ``$BCLFILTER_WEIGHTS``.

    model = bclfilter.load_model()                   # shipped weights (see the model card)
    model = bclfilter.load_model("my_run/best.pt")   # a checkpoint of weights_tools/train.py
    model = bclfilter.load_model("official.pth")     # the authors' checkpoint, converted

Files are read with ``torch.load(weights_only=True)`` and loaded with strict keys. Accepted
contents: a bare state dict (bclfilter or official key names, fp16 or fp32), or a dict holding
one under ``"model"`` (our training checkpoints) or ``"state_dict"`` (the official layout).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from .model import BCLNet, BCLNetConfig, from_official

__all__ = ["DEFAULT_WEIGHTS", "ENV_VAR", "WeightsError", "default_weights_path",
           "load_model", "load_state_dict"]

#: The weights shipped in the package (trained by bclfilter on generated data; model card
#: next to the file).
DEFAULT_WEIGHTS = Path(__file__).parent / "weights" / "bclnet_outdoor_synth_v1.pt"
#: Environment variable that overrides the default weights file.
ENV_VAR = "BCLFILTER_WEIGHTS"


class WeightsError(ValueError):
    """A weights file is missing, corrupt, or does not fit the model."""


def default_weights_path() -> Path:
    """``$BCLFILTER_WEIGHTS`` if set, else the shipped ``DEFAULT_WEIGHTS``."""
    env = os.environ.get(ENV_VAR)
    return Path(env) if env else DEFAULT_WEIGHTS


def load_state_dict(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict]:
    """Read a weights file: ``(state_dict as stored, metadata dict)``.

    Raises:
        WeightsError: missing file, not a torch file, or no state dict inside.
    """
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"weights file not found: {path}")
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
        path: weights file; default ``$BCLFILTER_WEIGHTS`` or the shipped file.
        device: where to put the model (default CPU).
        config: model config; default: outdoor, with the cluster count read from the weights.
        precision: ``"auto"`` (default), ``"bf16"`` or ``"fp32"``: ``BCLNet.set_precision``.
    Raises:
        WeightsError: missing, corrupt or mismatched file (the message lists missing and
            unexpected keys or the shape mismatch).
    """
    path = Path(path) if path is not None else default_weights_path()
    state, meta = load_state_dict(path)
    if config is None:
        cfg = meta.get("config") or {}
        if isinstance(cfg, dict) and cfg:
            config = BCLNetConfig.from_dict(cfg)
        else:
            clusters = _clusters_of(state)
            config = BCLNetConfig(clusters=clusters) if clusters else BCLNetConfig()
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
    return model.to(device or "cpu").eval()
