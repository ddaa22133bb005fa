"""Mapping between bclfilter's state dict and the official BCLNet checkpoint layout.

Each module of ours may declare ``official_names`` (child name -> official name, ``""`` for a
grouping of ours that the official code does not have). Walking the module tree with those
names gives, for every parameter and buffer, its official key. Shapes differ only where we use
``Conv1d`` (weight ``(out, in, 1)``) for the official 1x1 ``Conv2d`` (``(out, in, 1, 1)``):
such weights are reshaped; any other shape difference is an error.
"""

from __future__ import annotations

from typing import Mapping

import torch
from torch import nn


def official_key_map(model: nn.Module) -> dict[str, str]:
    """``{our_key: official_key}`` for every entry of ``model.state_dict()``."""
    mapping: dict[str, str] = {}

    def join(*parts: str) -> str:
        return ".".join(p for p in parts if p)

    def walk(module: nn.Module, ours: str, theirs: str) -> None:
        names = getattr(module, "official_names", {})
        for name, _ in list(module.named_parameters(recurse=False)) + \
                list(module.named_buffers(recurse=False)):
            if name in module._non_persistent_buffers_set:
                continue
            mapping[join(ours, name)] = join(theirs, names.get(name, name))
        for name, child in module.named_children():
            if child is None:
                continue
            walk(child, join(ours, name), join(theirs, names.get(name, name)))

    walk(model, "", "")
    expected = set(model.state_dict())
    if set(mapping) != expected or len(set(mapping.values())) != len(mapping):
        raise AssertionError("official_names do not cover the state dict one to one")
    return mapping


def _strip_prefix(state: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    # Peer checkpoints saved from DataParallel prefix every key with "module.".
    if state and all(k.startswith("module.") for k in state):
        return {k[len("module."):]: v for k, v in state.items()}
    return dict(state)


def _reshaped(value: torch.Tensor, shape: torch.Size, key: str, source_key: str) -> torch.Tensor:
    if value.shape == shape:
        return value
    squeeze = tuple(s for s in value.shape)
    if value.numel() == torch.Size(shape).numel() and \
            [s for s in squeeze if s != 1] == [s for s in shape if s != 1]:
        return value.reshape(shape)
    raise ValueError(f"shape mismatch for {source_key} -> {key}: checkpoint has "
                     f"{tuple(value.shape)}, model expects {tuple(shape)}")


def _check_keys(given: set[str], wanted: set[str], what: str) -> None:
    missing = sorted(wanted - given)
    unexpected = sorted(given - wanted)
    if missing or unexpected:
        def show(keys: list[str]) -> str:
            return ", ".join(keys[:10]) + (f", ... ({len(keys)} in all)" if len(keys) > 10 else "")
        parts = []
        if missing:
            parts.append(f"missing {len(missing)} keys: {show(missing)}")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)} keys: {show(unexpected)}")
        raise ValueError(f"{what} does not match the BCLNet layout: " + "; ".join(parts))


def from_official(model: nn.Module, official_state: Mapping[str, torch.Tensor]
                  ) -> dict[str, torch.Tensor]:
    """Convert an official-layout state dict into ``model``'s layout (strict).

    Every official key must be used exactly once and every shape must agree (up to the
    trailing singleton dimensions of 1x1 convolutions); otherwise ``ValueError`` lists the
    missing / unexpected keys or the mismatching shape. A ``module.`` prefix is stripped.
    The result loads with ``model.load_state_dict(..., strict=True)``.
    """
    official_state = _strip_prefix(official_state)
    mapping = official_key_map(model)
    _check_keys(set(official_state), set(mapping.values()), "official checkpoint")
    ours = model.state_dict()
    return {key: _reshaped(official_state[off], ours[key].shape, key, off)
            for key, off in mapping.items()}


def to_official(model: nn.Module, state: Mapping[str, torch.Tensor] | None = None
                ) -> dict[str, torch.Tensor]:
    """Convert ``state`` (default ``model.state_dict()``) into the official layout.

    1x1 convolution weights get the official ``(out, in, 1, 1)`` shape. Strict like
    ``from_official``.
    """
    state = model.state_dict() if state is None else dict(state)
    mapping = official_key_map(model)
    _check_keys(set(state), set(mapping), "state dict")
    out = {}
    for key, off in mapping.items():
        value = state[key]
        if value.dim() == 3 and key.endswith("weight") and value.shape[-1] == 1:
            value = value.unsqueeze(-1)
        out[off] = value
    return out
