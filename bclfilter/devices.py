"""Which torch device the network runs on: ``resolve_device``.

    resolve_device(None)      # "auto": CUDA if present, else MPS, else CPU
    resolve_device("cuda:1")  # ValueError naming the devices this machine has, if absent
"""

from __future__ import annotations

import re

import torch

__all__ = ["available_devices", "resolve_device"]

_PATTERN = re.compile(r"^(cpu|cuda|mps)(?::(\d+))?$")


def _mps_available() -> bool:
    mps = getattr(torch.backends, "mps", None)
    return bool(mps is not None and mps.is_available())


def available_devices() -> list[str]:
    """The devices this torch build can use here, e.g. ``["cpu", "cuda:0", "cuda:1"]``."""
    found = ["cpu"]
    if torch.cuda.is_available():
        found += [f"cuda:{i}" for i in range(torch.cuda.device_count())]
    if _mps_available():
        found.append("mps")
    return found


def resolve_device(device: str | torch.device | None = "auto") -> torch.device:
    """A ``torch.device`` that exists on this machine.

    Args:
        device: ``None`` or ``"auto"`` (CUDA, then MPS, then CPU), ``"cpu"``, ``"cuda"``,
            ``"cuda:i"``, ``"mps"``, or a ``torch.device`` of one of these.
    Returns:
        ``torch.device``; ``"cuda"`` becomes ``cuda:<current device>``.
    Raises:
        TypeError: not a string, ``torch.device`` or ``None``.
        ValueError: an unknown name, or a device this machine does not have (the message
            lists the ones it has).
    """
    if device is None or (isinstance(device, str) and device.strip().lower() == "auto"):
        if torch.cuda.is_available():
            return torch.device("cuda", torch.cuda.current_device())
        if _mps_available():
            return torch.device("mps")
        return torch.device("cpu")
    if isinstance(device, torch.device):
        text = str(device)
    elif isinstance(device, str):
        text = device.strip().lower()
    else:
        raise TypeError(f"device must be None, 'auto', a device name ('cpu', 'cuda', 'cuda:0', "
                        f"'mps') or a torch.device, got {type(device).__name__} {device!r}")
    m = _PATTERN.match(text)
    have = available_devices()
    if m is None:
        raise ValueError(f"device must be 'auto', 'cpu', 'cuda', 'cuda:<index>' or 'mps', got "
                         f"{device!r}; this machine has {have}")
    kind, index = m.group(1), m.group(2)
    if kind == "cpu":
        return torch.device("cpu")
    if kind == "mps":
        if not _mps_available():
            raise ValueError(f"device {device!r}: MPS is not available in this torch build or "
                             f"on this machine; available: {have}")
        return torch.device("mps")
    if not torch.cuda.is_available():
        raise ValueError(f"device {device!r}: CUDA is not available (torch "
                         f"{torch.__version__}, CUDA build: {torch.version.cuda or 'no'}); "
                         f"available: {have}")
    i = torch.cuda.current_device() if index is None else int(index)
    if i >= torch.cuda.device_count():
        raise ValueError(f"device {device!r}: there are {torch.cuda.device_count()} CUDA "
                         f"devices; available: {have}")
    return torch.device("cuda", i)
