"""Write the repository's own regression vector for the BCLNet forward.

The official-layout reference checkpoint is too large to ship, so the test suite also checks a
small vector produced by this script: a model whose every parameter and BatchNorm statistic is
drawn from numpy's PCG64 with a fixed seed (reproducible on any platform, unlike torch's
initialisers across versions), run in float64 on a fixed input.

    python -m weights_tools.make_regression_vector  # rewrites tests/model/data/...
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from bclfilter.model import BCLNet, BCLNetConfig

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "tests" / "model" / "data" / \
    "bclnet_regression_vector.pt"


def build_model(seed: int, config: BCLNetConfig) -> BCLNet:
    """A float64, eval-mode BCLNet with every state entry drawn from ``seed``."""
    model = BCLNet(config).double().eval()
    rng = np.random.default_rng(seed)
    state = {}
    for key, value in sorted(model.state_dict().items()):
        shape = tuple(value.shape)
        if key.endswith("num_batches_tracked"):
            arr = np.zeros(shape)
        elif key.endswith("running_var") or key.endswith("temperature"):
            arr = rng.uniform(0.5, 1.5, shape)
        elif key.endswith("running_mean") or key.endswith("bias"):
            arr = rng.normal(0.0, 0.1, shape)
        elif value.dim() == 1:  # BatchNorm / LayerNorm scale
            arr = rng.uniform(0.5, 1.5, shape)
        else:
            fan_in = int(np.prod(shape[1:]))
            arr = rng.normal(0.0, 1.0 / np.sqrt(fan_in), shape)
        state[key] = torch.as_tensor(arr, dtype=value.dtype)
    model.load_state_dict(state, strict=True)
    return model


def make_vector(seed: int = 2024, n: int = 256, batch: int = 2, clusters: int = 150) -> dict:
    config = BCLNetConfig(clusters=clusters)
    model = build_model(seed, config)
    rng = np.random.default_rng(seed + 1)
    x = torch.as_tensor(rng.uniform(-1.0, 1.0, (batch, n, 4)))
    with torch.no_grad():
        out = model(x)
    return {"seed": seed, "config": config.to_dict(), "x": x, "logits": out.logits,
            "kept": out.kept, "E_hat": out.E_hat, "residuals": out.residuals}


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args(argv)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(make_vector(), args.out)
    print(f"wrote {args.out} ({args.out.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
