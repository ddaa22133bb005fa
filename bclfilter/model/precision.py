"""Numeric precision of BCLNet's forward: ``"fp32"``, ``"bf16"`` or ``"auto"``.

``"bf16"`` runs the matrix products (1x1 convolutions, graph-convolution projections, channel
attention, Order-Aware pooling) under ``torch.autocast(dtype=torch.bfloat16)``, which on CPUs
with AMX-BF16 / AVX512-BF16 and on GPUs is several times the float32 matrix rate and halves
the memory traffic of the (B, C, N) feature maps. Kept in float32 (autocast off, inputs cast
up), because there a rounding change would change a decision:

* the k-NN distances and their top-k (a swapped neighbour changes the graph; see
  ``graph_conv.knn_indices_chunked``);
* the logits of the two pruning classifiers (their top-k picks the kept points; bfloat16's
  8-bit mantissa would create ties among thousands of logits) and the eight-point head;
* the weighted eight-point and the full-size verification.

The norms' statistics: PyTorch's CPU and CUDA instance / layer / batch norm kernels accumulate
bfloat16 inputs in float32, so only their outputs are rounded.

``"auto"`` (the default) picks bfloat16 only where the device has fast bfloat16 matrix units
(:func:`bf16_supported`) AND the accuracy guard holds (``AUTO_BF16_INFERENCE``,
``AUTO_BF16_TRAINING``); float32 elsewhere.
"""

from __future__ import annotations

import contextlib
import functools

import torch

PRECISIONS = ("fp32", "bf16", "auto")

#: Whether ``"auto"`` runs inference in bfloat16 where supported. False: with bfloat16 matrix
#: products the kept sets of the shipped weights agree with float32 on 96.7 / 92.8 % (module 0)
#: and 93.1 / 89.1 % (module 1) of the points on synthetic-v1 / rendered-v1 (guard: >= 98 %;
#: ``benchmarks/speed.py --guard``), and bfloat16 k-NN distances change neighbours even as a
#: candidate list for a float32 re-rank (``--knn-check``); docs/speed.md.
AUTO_BF16_INFERENCE = False
#: Whether ``"auto"`` trains under bfloat16 autocast where supported (``weights_tools.train``).
#: False until a longer side-by-side run shows it converges like float32: in 100 iterations
#: (B = 8, N = 500, same data; docs/decisions.md) the training losses track
#: float32 closely, but validation at step 100 (16 pairs) was F1 0.63 vs 0.70, mAP20 0 vs 0.125.
AUTO_BF16_TRAINING = False


@functools.lru_cache(maxsize=None)
def _cpu_flags() -> frozenset[str]:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


@functools.lru_cache(maxsize=None)
def cpu_has_bf16_units() -> bool:
    """Whether this CPU has AMX-BF16 or AVX512-BF16 (where bfloat16 products are fast).

    Asks torch first (``torch.cpu._is_amx_tile_supported`` / ``_is_avx512_bf16_supported``,
    private but present since torch 2.2), then ``/proc/cpuinfo`` flags.
    ``torch.backends.cpu.get_cpu_capability()`` only says ``"AVX512"`` on such CPUs, so it
    cannot tell.
    """
    for name in ("_is_amx_tile_supported", "_is_avx512_bf16_supported"):
        fn = getattr(torch.cpu, name, None)
        if fn is not None:
            try:
                if fn():
                    return True
            except Exception:  # noqa: BLE001 - a private probe; fall back to the flags
                pass
    return bool(_cpu_flags() & {"amx_bf16", "avx512_bf16"})


def bf16_supported(device: torch.device | str) -> bool:
    """Whether ``"auto"`` picks bfloat16 on ``device``: CUDA devices with bf16 support, or a
    CPU with AMX-BF16 / AVX512-BF16."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        return cpu_has_bf16_units()
    return False


def check_precision(precision: str) -> str:
    """``precision`` if it is one of ``PRECISIONS``, else ``ValueError``."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    return precision


def resolve_precision(precision: str, device: torch.device | str,
                      training: bool = False) -> str:
    """``"fp32"`` or ``"bf16"``: what ``precision`` means on ``device`` for inference (or,
    with ``training``, for a training step)."""
    check_precision(precision)
    if precision == "auto":
        wanted = AUTO_BF16_TRAINING if training else AUTO_BF16_INFERENCE
        return "bf16" if wanted and bf16_supported(device) else "fp32"
    return precision


def autocast(precision: str, device: torch.device) -> contextlib.AbstractContextManager:
    """The autocast context of a resolved precision (a no-op context for ``"fp32"``)."""
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


def float32_region(device: torch.device) -> contextlib.AbstractContextManager:
    """Autocast switched off (inside a bf16 region); the caller casts its inputs to float32
    (a no-op where autocast is not on)."""
    return torch.autocast(device.type, enabled=False)
