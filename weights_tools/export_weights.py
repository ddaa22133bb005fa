"""Turn a training checkpoint into the shipped weights file (fp16 state dict + provenance).

    python -m weights_tools.export_weights runs/v1/best.pt \
        --out bclfilter/weights/bclnet_outdoor_synth_v1.pt --log runs/v1/log.jsonl

The file holds ``{"model": fp16 state dict, "config": BCLNetConfig dict, "meta": {...}}`` and
loads with ``torch.load(weights_only=True)`` (``bclfilter.load_model``). BatchNorm step counters
stay int64; every float tensor is stored as float16 and widened again on load. The export
checks that the fp16 round trip changes the network's output by little on a fixed input and
prints the difference.

Integrity: ``meta["sha256"]`` is ``bclfilter.weights.state_digest`` of the stored (fp16) state
dict, checked by every load. ``--add-digest FILE`` adds (or renews) it in an existing file and
keeps its tensors bit-identical:

    python -m weights_tools.export_weights --add-digest bclfilter/weights/bclnet_outdoor_synth_v1.pt

``--set KEY=VALUE`` changes a field of the stored config (``--configure FILE``: in an exported
file, tensors kept, the change listed in ``meta["config_changes"]``), e.g. the eight-point's
re-solves (``BCLNetConfig.irls_steps``):

    python -m weights_tools.export_weights --set irls_steps=10 --set irls_final_threshold=1e-7 \
        --configure bclfilter/weights/bclnet_outdoor_synth_v2.pt
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import torch

from bclfilter.model import BCLNet, BCLNetConfig
from bclfilter.weights import load_model, state_digest


def _portable(path) -> str:
    """A path as shipped weights may record it: relative to the working directory when it lies
    below it, else the last two components (no development machine's layout in the file)."""
    p = Path(path)
    try:
        return Path(os.path.relpath(p.resolve(), Path.cwd())).as_posix() if \
            p.resolve().is_relative_to(Path.cwd()) else Path(*p.parts[-2:]).as_posix()
    except ValueError:
        return Path(*p.parts[-2:]).as_posix()

def parse_config_settings(items: list[str]) -> dict:
    """``["irls_steps=10", "irls_final_threshold=1e-7"]`` -> ``{"irls_steps": 10, ...}``: each
    value read as JSON (numbers, lists, quoted strings) or else kept as a plain string."""
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set expects KEY=VALUE, got {item!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def export(checkpoint: Path, out: Path, log: Path | None = None, note: str = "",
           use_ema: bool = False, config_settings: dict | None = None,
           parent_log: Path | None = None) -> dict:
    """Write ``out`` from ``checkpoint`` (a ``best.pt`` / ``last.pt`` of weights_tools.train);
    ``use_ema``: the weight average a ``last.pt`` of a run with ``--ema`` carries;
    ``config_settings``: fields of the stored ``BCLNetConfig`` to change (parameter-free
    ones such as ``irls_steps``; range-checked); ``parent_log``: for a run begun from another
    run's weights (``train --init-step``), that run's log, joined before ``log`` so that the
    recorded wall time covers both (``weights_tools.model_card.join_logs``).

    Returns the metadata written.
    """
    ckpt = torch.load(checkpoint, map_location="cpu", weights_only=True)
    config = BCLNetConfig.from_dict({**ckpt["config"], **(config_settings or {})})
    model = BCLNet(config)
    state = ckpt["model"]
    if use_ema:
        if not isinstance(ckpt.get("ema"), dict):
            raise ValueError(f"{checkpoint} holds no weight average (train with --ema)")
        state = {**state, **ckpt["ema"]}
    model.load_state_dict(state, strict=True)
    half = {k: v.half() if v.is_floating_point() else v for k, v in model.state_dict().items()}
    # a best.pt of a run with --ema holds the weight average it validated (its val row says so)
    validated_ema = str((ckpt.get("val") or {}).get("weights", "")).startswith("ema")
    meta = {"source": _portable(checkpoint), "step": int(ckpt.get("step", -1)), "note": note,
            "weights": "ema" if use_ema or validated_ema else "model"}
    if isinstance(ckpt.get("averaged_from"), list):   # weights_tools.average_weights
        meta["averaged_from"] = [_portable(x) for x in ckpt["averaged_from"]]
    if isinstance(ckpt.get("val"), dict):
        meta["validation"] = {k: float(v) for k, v in ckpt["val"].items()
                              if isinstance(v, (int, float))}
    if log is not None and log.exists():
        from weights_tools.model_card import read_log
        rows = read_log(log, parent_log)
        train_rows = [r for r in rows if r.get("kind") == "train"]
        if train_rows:
            meta["samples_seen_at_step"] = int(meta["step"]) * int(
                train_rows[-1]["samples"] / max(train_rows[-1]["step"], 1))
            meta["log_last_step"] = int(train_rows[-1]["step"])
            meta["log_wall_time_s"] = float(train_rows[-1]["time"])
    out.parent.mkdir(parents=True, exist_ok=True)
    meta["sha256"] = state_digest(half)
    torch.save({"model": half, "config": config.to_dict(), "meta": meta}, out)

    # The fp16 round trip must not change the network's decisions much.
    g = torch.Generator().manual_seed(0)
    x = torch.rand(1, 1000, 4, generator=g) * 2 - 1
    with torch.no_grad():
        full = model.eval()(x)
        shipped = load_model(out)(x)
    meta["fp16_max_logit_diff"] = max(float((a - b).abs().max())
                                      for a, b in zip(full.logits[:2], shipped.logits[:2]))
    meta["size_bytes"] = out.stat().st_size
    return meta


def _load_exported(path: Path) -> dict:
    """The ``{"model", "config", "meta"}`` dict of an exported file, or ValueError saying what
    the file holds instead."""
    obj = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(obj, dict) or not isinstance(obj.get("model"), dict):
        raise ValueError(f"{path}: expected an exported weights file {{'model', 'config', "
                         f"'meta'}}, got {type(obj).__name__} with keys "
                         f"{sorted(obj) if isinstance(obj, dict) else '-'}")
    return obj


def add_digest(path: Path, out: Path | None = None) -> str:
    """Store ``state_digest`` of the file's state dict in its ``meta["sha256"]`` (written to
    ``out``, default in place); tensors, config and the other metadata are kept as they are.
    Returns the digest."""
    obj = _load_exported(path)
    digest = state_digest(obj["model"])
    meta = dict(obj.get("meta") or {})
    meta["sha256"] = digest
    obj["meta"] = meta
    torch.save(obj, out or path)
    return digest


def configure(path: Path, settings: dict, out: Path | None = None) -> dict:
    """Change fields of the ``BCLNetConfig`` stored in an exported file (written to ``out``,
    default in place); tensors (and so the digest) and metadata are kept, and the change is
    recorded in ``meta["config_changes"]``. Only parameter-free fields may change (the
    eight-point and its re-solves, the verification threshold): a field the state dict's
    shapes depend on would no longer fit the tensors. Returns the new config dict."""
    obj = _load_exported(path)
    free = {"eight_point", "irls_steps", "irls_final_threshold", "inlier_threshold", "min_kept"}
    bad = sorted(set(settings) - free)
    if bad:
        raise ValueError(f"only the parameter-free config fields {sorted(free)} can change in "
                         f"an exported file, got {bad}")
    stored = dict(obj.get("config") or {})
    new = BCLNetConfig.from_dict({**BCLNetConfig.from_dict(stored).to_dict(), **settings})
    meta = dict(obj.get("meta") or {})
    changes = list(meta.get("config_changes") or [])
    # [before, after]; before is None where the file did not store the field (older files)
    changes.append({k: [stored.get(k), new.to_dict()[k]] for k in sorted(settings)})
    meta["config_changes"] = changes
    obj["config"], obj["meta"] = new.to_dict(), meta
    torch.save(obj, out or path)
    load_model(out or path)          # still loads strictly, digest included
    return new.to_dict()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m weights_tools.export_weights",
                                description=__doc__.splitlines()[0])
    p.add_argument("checkpoint", type=Path, nargs="?")
    p.add_argument("--add-digest", type=Path, metavar="FILE",
                   help="add the SHA-256 digest to an exported FILE in place (no checkpoint)")
    p.add_argument("--out", type=Path,
                   default=Path("bclfilter/weights/bclnet_outdoor_synth_v2.pt"))
    p.add_argument("--log", type=Path, help="the run's log.jsonl (for samples and wall time)")
    p.add_argument("--parent-log", type=Path,
                   help="with --log of a run begun from another run's weights "
                        "(train --init-step): that run's log.jsonl")
    p.add_argument("--note", default="")
    p.add_argument("--ema", action="store_true",
                   help="export the weight average of a last.pt trained with --ema")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="change a field of the stored BCLNetConfig (repeatable), e.g. "
                        "irls_steps=10; with --configure FILE, in an exported file")
    p.add_argument("--configure", type=Path, metavar="FILE",
                   help="apply the --set changes to an exported FILE in place (no checkpoint)")
    args = p.parse_args(argv)
    try:
        settings = parse_config_settings(args.set)
    except ValueError as exc:
        p.error(str(exc))
    if args.configure is not None:
        if not settings:
            p.error("--configure FILE needs at least one --set KEY=VALUE")
        print(json.dumps(configure(args.configure, settings), indent=2))
        return 0
    if args.add_digest is not None:
        print(f"{args.add_digest}: sha256 {add_digest(args.add_digest)}")
        return 0
    if args.checkpoint is None:
        p.error("give a checkpoint to export, or --add-digest FILE")
    meta = export(args.checkpoint, args.out, args.log, args.note, use_ema=args.ema,
                  config_settings=settings, parent_log=args.parent_log)
    print(json.dumps(meta, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
