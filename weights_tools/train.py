"""Train BCLNet with the paper's loss on generated or OANet-layout data.

    python -m weights_tools.train --out runs/synth --iters 20000 --batch 8 --n 1000
    python -m weights_tools.train --resume runs/synth/last.pt          # continue a run
    python -m weights_tools.train --init bclfilter/weights/X.pt ...    # fine-tune from weights
    python -m weights_tools.train --h5 yfcc-sift-2000-train.hdf5 --val-h5 yfcc-...-val.hdf5 \
        --device cuda --batch 32 --n 2000 --iters 500000          # the paper's setting

Writes into --out: ``last.pt`` (model, optimiser, scheduler, step, RNG states: resumable),
``best.pt`` (best validation mAP5, ties broken by F), ``log.jsonl`` (one JSON object per log
or validation event) and ``curves.png``.

Learning rate: Adam 1e-3 as in the paper, with a short linear warm-up and a cosine decay to
``--lr-final`` (default 5 % of the peak) over the run. The paper keeps 1e-3 for 500k
iterations; our runs are hundreds of times shorter, and decaying at the end lets a short run
settle instead of stopping mid-oscillation. Validation uses held-out generator seeds.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from bclfilter.data.synthetic import SyntheticConfig, generate_pairs, sample_batch
from bclfilter.evaluation import evaluate_network_only
from bclfilter.geometry import essential_from_pose, virtual_correspondences
from bclfilter.loss import BCLNetLoss
from bclfilter.model import BCLNet, BCLNetConfig, from_official
from bclfilter.model.compiled import compile_model, compile_supported
from bclfilter.model.precision import PRECISIONS, autocast, resolve_precision

VAL_SEED = 900_001  # training draws from --seed; validation pairs from this disjoint seed
COMPILE_MIN_ITERS = 1000  # --compile defaults to on from this run length (amortises compiling)


# ----------------------------------------------------------------------------- data sources
def synthetic_source(n: int, batch: int, scene: str = "outdoor") -> Callable:
    """``rng -> batch dict`` drawing fresh pairs from the geometric generator."""
    cfg = SyntheticConfig.from_dict({"n_points": n, "scene": scene})

    def draw(rng: np.random.Generator) -> dict:
        b = sample_batch(rng, batch, cfg)
        return {"xs": b["xs"], "ys": b["ys"], "E": b["E"]}
    return draw


def h5_source(path: str, n: int, batch: int) -> Callable:
    """``rng -> batch dict`` from an OANet-layout HDF5 file (e.g. the YFCC100M dumps).

    Pairs are drawn uniformly; each contributes ``n`` correspondences drawn without
    replacement (with replacement if it has fewer than ``n``).
    """
    from bclfilter.data.hdf5 import OANetDataset
    data = OANetDataset(path)

    def draw(rng: np.random.Generator) -> dict:
        xs, ys, es = [], [], []
        for i in rng.integers(0, len(data), batch):
            rec = data[int(i)]
            m = rec.xs.shape[0]
            sel = rng.choice(m, n, replace=m < n)
            xs.append(rec.xs[sel])
            ys.append(rec.ys[sel])
            es.append(essential_from_pose(torch.as_tensor(rec.R, dtype=torch.float64),
                                          torch.as_tensor(rec.t, dtype=torch.float64)).numpy())
        return {"xs": np.stack(xs).astype(np.float32), "ys": np.stack(ys).astype(np.float32),
                "E": np.stack(es).astype(np.float32)}
    return draw


def to_tensors(batch: dict, device: torch.device) -> tuple[torch.Tensor, ...]:
    """xs (B, N, 4), ys (B, N), virtual (B, 400, 4) on ``device``."""
    virt = np.stack([virtual_correspondences(e.astype(np.float64)) for e in batch["E"]])
    return (torch.as_tensor(batch["xs"], device=device),
            torch.as_tensor(batch["ys"], device=device),
            torch.as_tensor(virt, dtype=torch.float32, device=device))


# ----------------------------------------------------------------------------- schedule
def lr_lambda(total: int, warmup: int, final_frac: float) -> Callable[[int], float]:
    def f(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        p = min(1.0, (step - warmup) / max(1, total - warmup))
        return final_frac + (1 - final_frac) * 0.5 * (1 + math.cos(math.pi * p))
    return f


# ----------------------------------------------------------------------------- state
def load_init_weights(model: BCLNet, path: str) -> None:
    """Load our layout (a state dict, a training checkpoint, or a shipped fp16 file) or the
    official layout (``{'state_dict': ...}`` with ``ds_0.`` keys), strictly."""
    obj = torch.load(path, map_location="cpu", weights_only=True)
    state = obj.get("model", obj.get("state_dict", obj)) if isinstance(obj, dict) else obj
    keys = list(state)
    if any(k.startswith(("ds_0.", "module.ds_0.")) for k in keys):
        state = from_official(model, state)
    model.load_state_dict({k: v.float() if v.is_floating_point() else v
                           for k, v in state.items()}, strict=True)


def save_checkpoint(path: Path, model, optim, sched, step: int, rng: np.random.Generator,
                    best: dict, args: argparse.Namespace) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save({"model": model.state_dict(), "optimizer": optim.state_dict(),
                "scheduler": sched.state_dict(), "step": step,
                "numpy_rng": json.dumps(rng.bit_generator.state),
                "torch_rng": torch.get_rng_state(), "best": best,
                "config": model.config.to_dict(),
                "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}},
               tmp)
    tmp.replace(path)


# ----------------------------------------------------------------------------- training
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m weights_tools.train",
                                description="Train BCLNet (paper loss) on generated or "
                                            "OANet-layout data.")
    p.add_argument("--out", type=Path, default=Path("runs/bclnet"))
    p.add_argument("--resume", type=Path, help="continue from a last.pt of this script")
    p.add_argument("--init", help="start from these weights (ours or the official layout)")
    p.add_argument("--iters", type=int, default=20_000, help="total iterations of the run")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--n", type=int, default=1000, help="correspondences per pair")
    p.add_argument("--clusters", type=int, default=150)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--lr-final", type=float, default=0.05, help="final lr as a fraction")
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--essential-start", type=int, default=None,
                   help="first iteration with the essential loss (default: 4%% of --iters, "
                        "the paper's 20k of 500k)")
    p.add_argument("--scene", choices=["outdoor", "indoor"], default="outdoor")
    p.add_argument("--h5", help="train on this OANet-layout HDF5 file instead of generated data")
    p.add_argument("--val-h5", help="validate on this OANet-layout HDF5 file")
    p.add_argument("--val-every", type=int, default=500)
    p.add_argument("--val-pairs", type=int, default=48)
    p.add_argument("--val-n", type=int, default=2000)
    p.add_argument("--log-every", type=int, default=25)
    p.add_argument("--ckpt-every", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--time-limit", type=float, default=None,
                   help="stop (saving last.pt) after this many seconds")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--precision", choices=PRECISIONS, default="auto",
                   help="forward/backward under bfloat16 autocast (bf16) or not (fp32); auto "
                        "(default): bf16 where the device has fast bf16 units and "
                        "bclfilter.model.precision.AUTO_BF16_TRAINING allows it (currently "
                        "not: fp32); loss, k-NN, logits and eight-point stay float32")
    p.add_argument("--compile", action=argparse.BooleanOptionalAction, default=None,
                   help="torch.compile the training forward/backward (default: on where "
                        "inductor can run and the run has >= %d iterations: compiling costs "
                        "minutes on a CPU)" % COMPILE_MIN_ITERS)
    return p


def validation_set(args) -> tuple[list, list, list, list]:
    if args.val_h5:
        from bclfilter.data.hdf5 import read_pairs
        recs = read_pairs(args.val_h5)[: args.val_pairs]
    else:
        recs = generate_pairs(VAL_SEED, args.val_pairs,
                              SyntheticConfig.from_dict({"n_points": args.val_n,
                                                         "scene": args.scene}))
    return ([r.xs for r in recs], [r.ys for r in recs], [r.R for r in recs],
            [r.t for r in recs])


def plot_curves(log_path: Path, png: Path) -> None:
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:  # optional: pip install bclfilter[viz]
        return
    rows = [json.loads(line) for line in log_path.read_text().splitlines() if line.strip()]
    tr = [r for r in rows if r["kind"] == "train"]
    va = [r for r in rows if r["kind"] == "val"]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    if tr:
        ax[0].plot([r["step"] for r in tr], [r["cls"] for r in tr], label="classification")
        ax[0].plot([r["step"] for r in tr], [r["ess"] for r in tr], label="essential")
        ax[0].set_yscale("log")
        ax[0].legend()
        ax[0].set_xlabel("iteration")
        ax[0].set_title("training loss")
    if va:
        steps = [r["step"] for r in va]
        for key in ("mAP5", "mAP20"):
            ax[1].plot(steps, [r[key] for r in va], marker="o", label=key)
        ax[1].legend()
        ax[1].set_title("validation pose mAP")
        for key in ("precision", "recall", "f1"):
            ax[2].plot(steps, [r[key] for r in va], marker="o", label=key)
        ax[2].legend()
        ax[2].set_title("validation P / R / F")
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


def train(args: argparse.Namespace) -> dict:
    """Run (or continue) training; returns the best validation record."""
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    ckpt = torch.load(args.resume, map_location="cpu", weights_only=True) if args.resume else None
    config = BCLNetConfig.from_dict(ckpt["config"]) if ckpt else \
        BCLNetConfig(clusters=args.clusters)
    model = BCLNet(config).to(device).train()
    if args.init and not ckpt:
        load_init_weights(model, args.init)
    optim = torch.optim.Adam(model.parameters(), lr=args.lr)
    sched = torch.optim.lr_scheduler.LambdaLR(optim, lr_lambda(args.iters, args.warmup,
                                                               args.lr_final))
    rng = np.random.default_rng(args.seed)
    step, best = 0, {"mAP5": -1.0, "f1": -1.0}
    if ckpt:
        model.load_state_dict(ckpt["model"], strict=True)
        optim.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["scheduler"])
        step, best = ckpt["step"], ckpt["best"]
        rng.bit_generator.state = json.loads(ckpt["numpy_rng"])
        torch.set_rng_state(ckpt["torch_rng"])
    ess_start = args.essential_start if args.essential_start is not None else \
        BCLNetLoss.for_run(args.iters).essential_start
    loss_fn = BCLNetLoss(essential_start=ess_start)
    draw = h5_source(args.h5, args.n, args.batch) if args.h5 else \
        synthetic_source(args.n, args.batch, args.scene)
    val = validation_set(args) if args.val_every > 0 else None
    log_path, png = args.out / "log.jsonl", args.out / "curves.png"

    def log(row: dict) -> None:
        with open(log_path, "a") as fh:
            fh.write(json.dumps(row) + "\n")

    def validate() -> None:
        nonlocal best
        res = evaluate_network_only(model, *val, device=device)
        row = {"kind": "val", "step": step, "time": time.time() - t0 + elapsed0,
               **{k: float(v) for k, v in res.items()}}
        log(row)
        if (res["mAP5"], res["f1"]) > (best["mAP5"], best["f1"]):
            best = row
            torch.save({"model": model.state_dict(), "config": config.to_dict(),
                        "step": step, "val": row}, args.out / "best.pt")
        plot_curves(log_path, png)

    elapsed0 = float(ckpt["args"].get("_elapsed", 0.0)) if ckpt else 0.0
    t0 = time.time()
    bar = None
    if not args.no_progress:
        try:
            from tqdm import tqdm
            bar = tqdm(total=args.iters, initial=step, dynamic_ncols=True, file=sys.stderr)
        except ImportError:
            bar = None
    stopped_early = False
    step_precision = resolve_precision(args.precision, device, training=True)
    use_compile = args.compile if args.compile is not None else \
        compile_supported(device)[0] and args.iters >= COMPILE_MIN_ITERS
    step_model = compile_model(model) if use_compile else model   # eager fallback inside
    print(f"training step: precision {step_precision}, compile {bool(use_compile)}",
          file=sys.stderr)
    while step < args.iters:
        xs, ys, virt = to_tensors(draw(rng), device)
        with autocast(step_precision, device):   # loss below in float32
            out = step_model(xs)
        loss, parts = loss_fn(out, ys, virt, step)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        sched.step()
        step += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{parts['loss']:.3f}", best_mAP5=f"{best['mAP5']:.3f}")
        if step % args.log_every == 0 or step == args.iters:
            log({"kind": "train", "step": step, "lr": sched.get_last_lr()[0],
                 "time": time.time() - t0 + elapsed0, "samples": step * args.batch, **parts})
        if val is not None and (step % args.val_every == 0 or step == args.iters):
            validate()
            model.train()
        timed_out = args.time_limit is not None and time.time() - t0 > args.time_limit
        if step % args.ckpt_every == 0 or step == args.iters or timed_out:
            args._elapsed = time.time() - t0 + elapsed0
            save_checkpoint(args.out / "last.pt", model, optim, sched, step, rng, best, args)
        if timed_out:
            stopped_early = True
            break
    if bar is not None:
        bar.close()
    return {"best": best, "step": step, "stopped_early": stopped_early,
            "loss": asdict(loss_fn)}


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    result = train(args)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
