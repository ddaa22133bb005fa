"""Average the weights of several checkpoints of one run (stochastic weight averaging on saved
snapshots), into a checkpoint that ``export_weights`` / ``load_model`` / ``--init`` accept.

    python -m weights_tools.average_weights runs/v2/snap/step3000.pt runs/v2/snap/step3500.pt \\
        --out runs/v2/avg_3000_3500.pt

Why: at a constant learning rate the run's checkpoints scatter around a good region (the v2
run's default-path results swing by several points between checkpoints 500 steps apart);
their mean sits nearer its centre. Floating tensors (parameters and BatchNorm running
statistics) are averaged in float32; integer buffers (``num_batches_tracked``) are taken from
the last file. All files must hold the same keys, shapes and model config.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from bclfilter.weights import load_state_dict, resolve_weights


def average_states(paths: list[str | Path]) -> tuple[dict[str, torch.Tensor], dict]:
    """``(averaged state dict, metadata of the last file)``; raises ``ValueError`` on
    mismatched files."""
    if len(paths) < 2:
        raise ValueError(f"average_weights needs at least two files, got {len(paths)}")
    states, metas = [], []
    for p in paths:
        state, meta = load_state_dict(resolve_weights(p))
        states.append(state)
        metas.append(meta)
    keys = set(states[0])
    for p, s, m in zip(paths[1:], states[1:], metas[1:]):
        if set(s) != keys:
            raise ValueError(f"{p} holds other keys than {paths[0]}: "
                             f"{sorted(set(s) ^ keys)[:5]}")
        bad = [k for k in keys if s[k].shape != states[0][k].shape]
        if bad:
            raise ValueError(f"{p}: shapes differ from {paths[0]} at {bad[:5]}")
        if m.get("config") and metas[0].get("config") and m["config"] != metas[0]["config"]:
            raise ValueError(f"{p}: model config differs from {paths[0]}'s")
    out = {}
    for k in sorted(keys):
        if states[0][k].is_floating_point():
            out[k] = torch.stack([s[k].float() for s in states]).mean(0)
        else:
            out[k] = states[-1][k].clone()
    return out, metas[-1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m weights_tools.average_weights",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+", help="two or more checkpoints of one run")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    state, meta = average_states(args.checkpoints)
    obj = {"model": state, "averaged_from": [str(p) for p in args.checkpoints]}
    for key in ("config", "step"):
        if key in meta:
            obj[key] = meta[key]
    torch.save(obj, args.out)
    print(f"wrote {args.out}: mean of {len(args.checkpoints)} checkpoints")
    return 0


if __name__ == "__main__":
    sys.exit(main())
