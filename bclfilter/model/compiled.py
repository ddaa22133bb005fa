"""``torch.compile`` for BCLNet with a clean eager fallback.

    step = compile_model(model)          # compiles lazily, on the first call
    out = step(x)                        # compiled; eager (one warning) if compiling fails

Inductor fuses the element-wise chains that follow every matrix product (instance norm +
ReLU + residual add, the k-NN distance assembly, the graph-convolution gathers) into single
passes over the (B, C, N) tensors, which eager PyTorch runs as separate kernels. Compiling is
paid once per process and per input shape (``dynamic=None``: torch recompiles once with
symbolic sizes when a second N arrives, then reuses that graph); docs/speed.md has the
compile times.
"""

from __future__ import annotations

import functools
import os
import shutil
import warnings
from typing import Any

import torch
from torch import nn


@functools.lru_cache(maxsize=None)
def _cxx_compiler() -> str | None:
    for name in (os.environ.get("CXX"), "g++", "c++", "clang++"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def compile_supported(device: torch.device | str) -> tuple[bool, str]:
    """``(supported, reason)``: whether ``torch.compile`` (inductor) can run on ``device``
    here: torch has it, the Python version is one dynamo supports, and there is a C++
    compiler (CPU) or Triton (CUDA). ``reason`` says what is missing."""
    device = torch.device(device)
    if not hasattr(torch, "compile"):
        return False, "this torch has no torch.compile"
    if device.type == "cpu":
        if _cxx_compiler() is None:
            return False, "no C++ compiler (g++ / c++ / clang++ / $CXX) for inductor's CPU code"
        return True, f"inductor with {_cxx_compiler()}"
    if device.type == "cuda":
        try:
            import triton  # noqa: F401
        except ImportError:
            return False, "triton is not installed (inductor's GPU code generator)"
        return True, "inductor with triton"
    return False, f"no compile support planned for device type {device.type!r}"


class CompiledModel:
    """Callable wrapper: ``module`` compiled by ``torch.compile`` on the first call, the eager
    ``module`` if compilation fails (a ``RuntimeWarning`` names the error once;
    :attr:`fallback_reason` keeps it). Input errors (``ValueError``, ``TypeError``) raised by
    the module's own checks propagate unchanged.

    Attributes:
        module: the wrapped ``nn.Module`` (parameters shared with the compiled graph).
        compiled: whether calls currently go through the compiled graph.
        fallback_reason: ``None``, or why the eager module is used.
    """

    def __init__(self, module: nn.Module, **compile_kwargs: Any):
        self.module = module
        self.fallback_reason: str | None = None
        ok, reason = compile_supported(next(module.parameters()).device)
        self._compiled = None
        if not ok:
            self._fall_back(reason)
            return
        try:  # raises here e.g. on a Python version dynamo does not support
            self._compiled = torch.compile(module, **compile_kwargs)
        except Exception as exc:  # noqa: BLE001
            self._fall_back(f"torch.compile raised {type(exc).__name__}: {exc}")

    @property
    def compiled(self) -> bool:
        return self._compiled is not None

    def _fall_back(self, reason: str) -> None:
        self.fallback_reason = reason
        warnings.warn(f"torch.compile unavailable, running eager: {reason}", RuntimeWarning,
                      stacklevel=3)

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if self._compiled is not None:
            try:
                return self._compiled(*args, **kwargs)
            except (ValueError, TypeError):
                raise
            except Exception as exc:  # noqa: BLE001 - inductor/dynamo raise many types
                self._compiled = None
                self._fall_back(f"compilation failed: {type(exc).__name__}: "
                                f"{str(exc).splitlines()[0] if str(exc) else ''}")
        return self.module(*args, **kwargs)


def compile_model(module: nn.Module, **compile_kwargs: Any) -> CompiledModel:
    """``CompiledModel(module, **compile_kwargs)``: see there."""
    return CompiledModel(module, **compile_kwargs)
