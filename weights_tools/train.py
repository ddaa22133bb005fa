"""Train BCLNet with the paper's loss on generated or OANet-layout data.

    python -m weights_tools.train --out runs/synth --iters 20000 --batch 8 --n 1000
    python -m weights_tools.train --resume runs/synth/last.pt          # continue a run
    python -m weights_tools.train --init bclfilter/weights/X.pt ...    # fine-tune from weights
    python -m weights_tools.train --h5 yfcc-sift-2000-train.hdf5 --val-h5 yfcc-...-val.hdf5 \
        --device cuda --batch 32 --n 2000 --iters 500000          # the paper's setting
    python -m weights_tools.train --data v2 --pool-dir /work/cache/pool-v2 --pool-pairs 4000 \
        --out runs/v2 ...                                         # training data v2
    python -m weights_tools.train ... --procs 2 --threads 1      # two data-parallel processes

``--data v2`` (:mod:`weights_tools.data.mix`) draws N per batch (256-4000) and mixes geometric pairs
made on the fly with rendered pairs read from a disk pool (:mod:`weights_tools.data.pool`) that
``--pool-workers`` background processes fill while training runs; the loop never waits for
them (it uses the pairs complete at its last refresh, every ``--pool-refresh`` steps, and only
geometric pairs while the pool is empty). v2 validates on ``--val`` suites (default: the first
48 pairs of rendered-v1 and, when the suite exists, images:strecha-mini) and keeps as
``best.pt`` the checkpoint with the highest mean network-only mAP5 over those suites, ties
broken by the mean F.

Writes into --out: ``last.pt`` (model, optimiser, scheduler, step, RNG states, the pool size
in use: ``--resume`` continues exactly as an uninterrupted run),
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

from bclfilter.bench.evaluation import evaluate_network_only
from bclfilter.bench.synthetic import SyntheticConfig, generate_pairs, sample_batch
from bclfilter.geometry import essential_from_pose, virtual_correspondences
from bclfilter.model import BCLNet, BCLNetConfig, from_official
from bclfilter.model.compiled import compile_model, compile_supported
from bclfilter.model.precision import PRECISIONS, autocast, resolve_precision
from weights_tools.data.mix import MixConfig, sample_v2_batch
from weights_tools.loss import BCLNetLoss, distillation_loss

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


def v2_source(batch: int, mix: MixConfig, pool=None) -> Callable:
    """``(rng, n=None) -> batch dict`` of training data v2 (``pool``: a PoolReader or None;
    ``n``: force N, default drawn from ``rng``)."""
    def draw(rng: np.random.Generator, n: int | None = None) -> dict:
        return sample_v2_batch(rng, batch, mix, pool, n=n)
    return draw


def h5_source(path: str, n: int, batch: int) -> Callable:
    """``rng -> batch dict`` from an OANet-layout HDF5 file (e.g. the YFCC100M dumps).

    Pairs are drawn uniformly; each contributes ``n`` correspondences drawn without
    replacement (with replacement if it has fewer than ``n``).
    """
    from bclfilter.bench.hdf5 import OANetDataset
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


def real_mix_source(base: Callable, path: str, share: float, batch: int) -> Callable:
    """``(rng, n=None) -> batch dict``: ``base``'s batch with a ``Binomial(batch, share)``
    draw of its pairs replaced by real pairs of OANet-layout files (``real_data export``;
    ``path``: one file or a comma list, read as one pool), at the batch's N. A real pair with
    at least N matches is preferred; one with fewer gives its matches with replacement (as
    ``h5_source``)."""
    from bclfilter.bench.hdf5 import OANetDataset

    if not 0.0 <= share <= 1.0:
        raise ValueError(f"--real-share must be in [0, 1], got {share}")
    files = [OANetDataset(p) for p in str(path).split(",")]
    index = [(f, i) for f in files for i in range(len(f))]
    sizes = np.array([f[i].xs.shape[0] for f, i in index])

    def record(k: int):
        f, i = index[k]
        return f[i]

    def draw(rng: np.random.Generator, n: int | None = None) -> dict:
        b = base(rng, n)
        n_pts = b["xs"].shape[1]
        k = int(rng.binomial(batch, share))
        if k == 0:
            return b
        b = {**b, **{key: np.array(b[key]) for key in ("xs", "ys", "E", "R", "t") if key in b}}
        if "sources" in b:
            b["sources"] = list(b["sources"])
        big = np.flatnonzero(sizes >= n_pts)
        for j in range(k):
            rec = record(int(rng.choice(big) if len(big) else rng.integers(len(index))))
            m = rec.xs.shape[0]
            sel = rng.choice(m, n_pts, replace=m < n_pts)
            t = rec.t.astype(np.float64) / np.linalg.norm(rec.t)
            b["xs"][j], b["ys"][j] = rec.xs[sel], rec.ys[sel]
            b["E"][j] = essential_from_pose(rec.R.astype(np.float64), t)
            if "R" in b:
                b["R"][j], b["t"][j] = rec.R, t
            if "sources" in b:
                b["sources"][j] = "real"
        return b
    return draw


def to_tensors(batch: dict, device: torch.device) -> tuple[torch.Tensor, ...]:
    """xs (B, N, 4), ys (B, N), virtual (B, 400, 4) on ``device``."""
    virt = np.stack([virtual_correspondences(e.astype(np.float64)) for e in batch["E"]])
    return (torch.as_tensor(batch["xs"], device=device),
            torch.as_tensor(batch["ys"], device=device),
            torch.as_tensor(virt, dtype=torch.float32, device=device))


# ----------------------------------------------------------------------------- data parallel
class ProcessGroup:
    """The processes of a data-parallel run (``--procs``) and the few collectives the loop
    needs; ``size == 1`` (the default run) has no process group and every call is local.

    Every process holds the same model, optimiser and schedule (same initial weights, the same
    averaged gradient at every step), draws its own ``--batch / --procs`` pairs from its own
    random stream, and takes part in every collective in the same order.
    """

    def __init__(self, rank: int = 0, size: int = 1):
        self.rank, self.size = int(rank), int(size)

    @property
    def main(self) -> bool:
        return self.rank == 0

    def mean_(self, tensors: list[torch.Tensor]) -> None:
        """Average ``tensors`` (one dtype) over the processes, in place (one all-reduce of one
        buffer, in their own dtype: the logged float64 loss parts stay float64)."""
        if self.size == 1 or not tensors:
            return
        import torch.distributed as dist
        flat = torch.cat([t.detach().reshape(-1) for t in tensors])
        dist.all_reduce(flat)
        flat /= self.size
        i = 0
        for t in tensors:
            t.copy_(flat[i:i + t.numel()].view_as(t))
            i += t.numel()

    def all_true(self, flag: bool) -> bool:
        """``flag`` and the same on every other process."""
        if self.size == 1:
            return bool(flag)
        import torch.distributed as dist
        v = torch.tensor([1 if flag else 0], dtype=torch.int64)
        dist.all_reduce(v, op=dist.ReduceOp.MIN)
        return bool(v.item())

    def from_main(self, value: int) -> int:
        """The main process's ``value`` on every process (a decision only it takes)."""
        if self.size == 1:
            return int(value)
        import torch.distributed as dist
        v = torch.tensor([int(value)], dtype=torch.int64)
        dist.broadcast(v, src=0)
        return int(v.item())

    def gather(self, obj) -> list:
        """``[obj of process 0, obj of process 1, ...]`` on every process."""
        if self.size == 1:
            return [obj]
        import torch.distributed as dist
        out = [None] * self.size
        dist.all_gather_object(out, obj)
        return out

    def barrier(self) -> None:
        if self.size > 1:
            import torch.distributed as dist
            dist.barrier()


def shared_n(seed: int, step: int, n_range: tuple[int, int]) -> int:
    """N of step ``step`` of a data-parallel v2 run: the same on every process (each step waits
    for the slowest process, so all draw equal N), from its own stream so that it depends only
    on ``(seed, step)`` (a resume needs no extra state)."""
    from weights_tools.data.mix import sample_n
    return sample_n(np.random.default_rng([int(seed), 7_919, int(step)]), tuple(n_range))


# ----------------------------------------------------------------------------- schedule
def lr_lambda(total: int, warmup: int, final_frac: float,
              start: int = 0) -> Callable[[int], float]:
    """The lr factor at a step: linear warm-up, then cosine to ``final_frac`` at ``total``.

    ``start`` > 0 (a run that begins at that step from given weights, ``--init-step``): the
    cosine keeps its place (the factor at ``start`` is the plan's), and a fresh linear warm-up
    of ``warmup`` steps from ``start`` multiplies it (Adam's moments begin at zero there)."""
    def cosine(step: int) -> float:
        p = min(1.0, (step - warmup) / max(1, total - warmup))
        return final_frac + (1 - final_frac) * 0.5 * (1 + math.cos(math.pi * p))

    def f(step: int) -> float:
        if start > 0:
            return cosine(max(step, warmup)) * min(1.0, (step - start + 1) / max(1, warmup))
        if step < warmup:
            return (step + 1) / warmup
        return cosine(step)
    return f


# ----------------------------------------------------------------------------- state
def load_init_weights(model: BCLNet, path: str) -> None:
    """Load our layout (a state dict, a training checkpoint, or a shipped fp16 file) or the
    official layout (``{'state_dict': ...}`` with ``ds_0.`` keys), strictly."""
    from bclfilter.weights import resolve_weights

    obj = torch.load(resolve_weights(path), map_location="cpu", weights_only=True)
    state = obj.get("model", obj.get("state_dict", obj)) if isinstance(obj, dict) else obj
    keys = list(state)
    if any(k.startswith(("ds_0.", "module.ds_0.")) for k in keys):
        state = from_official(model, state)
    model.load_state_dict({k: v.float() if v.is_floating_point() else v
                           for k, v in state.items()}, strict=True)


def save_checkpoint(path: Path, model, optim, sched, step: int, rng: np.random.Generator,
                    best: dict, args: argparse.Namespace, ema: dict | None = None,
                    extra: dict | None = None) -> None:
    """``last.pt``; ``extra``: more entries (a data-parallel run's per-process RNG states)."""
    tmp = path.with_suffix(".tmp")
    torch.save({**(extra or {}),
                "model": model.state_dict(), "ema": ema, "optimizer": optim.state_dict(),
                "scheduler": sched.state_dict(), "step": step,
                "numpy_rng": json.dumps(rng.bit_generator.state),
                "torch_rng": torch.get_rng_state(), "best": best,
                "pool_size": int(getattr(args, "_pool_size", 0)),
                "config": model.config.to_dict(),
                "args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}},
               tmp)
    tmp.replace(path)


# settings that do not change what is trained (where it runs, how it reports)
_RESUME_NEUTRAL = {"resume", "out", "threads", "no_progress", "log_every", "ckpt_every",
                   "time_limit", "stop_after", "pool_workers", "pool_pairs", "device"}


def resume_changes(saved: dict, args: argparse.Namespace, defaults: dict | None = None) -> dict:
    """``{name: [checkpoint value, this run's value]}`` for training settings a resume changes.

    A setting the checkpoint predates counts as its ``defaults`` value (the flag did not exist,
    so the run behaved as its default); without ``defaults`` such settings are not compared.
    """
    now = {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()}
    out = {}
    for k, v in now.items():
        if k.startswith("_") or k in _RESUME_NEUTRAL:
            continue
        if k in saved:
            old = saved[k]
        elif defaults is not None and k in defaults:
            old = defaults[k]
        else:
            continue
        if (list(old) if isinstance(old, (list, tuple)) else old) != \
                (list(v) if isinstance(v, (list, tuple)) else v):
            out[k] = [old, v]
    return out


# ----------------------------------------------------------------------------- training
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m weights_tools.train",
                                description="Train BCLNet (paper loss) on generated or "
                                            "OANet-layout data.")
    p.add_argument("--out", type=Path, default=Path("runs/bclnet"))
    p.add_argument("--resume", type=Path,
                   help="continue exactly from a last.pt of this script on this machine (a "
                        "new machine starts a new phase from the shipped weights: --init)")
    p.add_argument("--init", help="start from these weights (ours or the official layout)")
    p.add_argument("--init-step", type=int, default=0, metavar="S",
                   help="with --init: the weights are step S of this run's plan (e.g. a "
                        "shipped EMA whose last.pt is gone): steps, pairs seen and the lr "
                        "schedule continue from S, Adam starts fresh with a --warmup ramp")
    p.add_argument("--iters", type=int, default=20_000, help="total iterations of the run")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--n", type=int, default=1000, help="correspondences per pair")
    p.add_argument("--clusters", type=int, default=150)
    p.add_argument("--channels", type=int, default=128,
                   help="a fresh model's width (BCLNetConfig.channels; the paper's 128)")
    p.add_argument("--graph", choices=("per_conv", "shared"), default="per_conv",
                   help="a fresh model's k-NN graphs (BCLNetConfig.graph): the paper's one per "
                        "graph convolution, or one per pruning module (the fast model)")
    p.add_argument("--teacher", default=None,
                   help="weights (a path or a shipped name) of a network whose first "
                        "pruning module's logits the model also learns "
                        "(loss.distillation_loss), e.g. v2 for the fast model")
    p.add_argument("--distill-weight", type=float, default=1.0,
                   help="with --teacher: weight of the distillation term")
    p.add_argument("--eight-point", choices=("official", "conditioned"), default="official",
                   help="the network's eight-point (BCLNetConfig.eight_point); 'conditioned' "
                        "adds Hartley's weighted normalization (docs/decisions.md)")
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--lr-final", type=float, default=0.05, help="final lr as a fraction")
    p.add_argument("--ema", type=float, default=0.0, metavar="DECAY",
                   help="keep an exponential moving average of the weights (e.g. 0.999) and "
                        "validate / select best.pt with it; 0 (default) = off")
    p.add_argument("--warmup", type=int, default=200)
    p.add_argument("--essential-start", type=int, default=None,
                   help="first iteration with the essential loss (default: 4%% of --iters, "
                        "the paper's 20k of 500k)")
    p.add_argument("--essential-weight", type=float, default=BCLNetLoss.essential_weight,
                   help="lambda of the essential loss (default: the paper's, "
                        f"{BCLNetLoss.essential_weight})")
    p.add_argument("--scene", choices=["outdoor", "indoor"], default="outdoor")
    p.add_argument("--h5", help="train on this OANet-layout HDF5 file instead of generated data")
    p.add_argument("--real-h5", help="with --data v2: real pairs (weights_tools.real_data "
                                      "export; a comma list of files is one pool) replacing "
                                      "--real-share of each batch's pairs")
    p.add_argument("--real-share", type=float, default=0.25,
                   help="with --real-h5: expected share of real pairs per batch (default 0.25)")
    p.add_argument("--data", choices=["v1", "v2"], default="v1",
                   help="generated data: v1 (one geometric preset, fixed --n) or v2 "
                        "(weights_tools.data.mix: scenarios, N per batch, rendered pool)")
    p.add_argument("--n-range", type=int, nargs=2, default=(256, 4000), metavar=("LO", "HI"),
                   help="v2: N per batch, log-uniform")
    p.add_argument("--rendered-share", type=float, default=0.5,
                   help="v2: fraction of pairs taken from the rendered pool (once it has pairs)")
    p.add_argument("--v1-share", type=float, default=0.0,
                   help="v2: fraction of pairs replaying v1's generator (keeps what v1 knew)")
    p.add_argument("--pool-dir", type=Path, help="v2: rendered pool directory")
    p.add_argument("--pool-pairs", type=int, default=0,
                   help="v2: fill the pool up to this many pairs in the background")
    p.add_argument("--pool-workers", type=int, default=1, help="v2: background render processes")
    p.add_argument("--pool-variant", choices=["v2", "tiny"], default="v2")
    p.add_argument("--pool-seed", type=int, default=70_001)
    p.add_argument("--pool-refresh", type=int, default=200,
                   help="v2: re-read the pool's size every this many steps")
    p.add_argument("--val", default=None,
                   help="comma list of suites SUITE[:LIMIT] to validate on, or 'generated' "
                        "(v1's 48 generated pairs); default: generated for v1, "
                        "'rendered-v1:48,images:strecha-mini' for v2 (missing suites skipped)")
    p.add_argument("--stop-after", type=int, default=None,
                   help="stop after this step (saving last.pt), e.g. to test --resume")
    p.add_argument("--val-h5", help="validate on this OANet-layout HDF5 file")
    p.add_argument("--val-every", type=int, default=500)
    p.add_argument("--val-pairs", type=int, default=48)
    p.add_argument("--val-n", type=int, default=2000)
    p.add_argument("--log-every", type=int, default=25)
    p.add_argument("--ckpt-every", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads (per process with --procs; default there 1)")
    p.add_argument("--procs", type=int, default=1,
                   help="data-parallel training processes on this machine (gloo; gradients "
                        "averaged every step; --batch is the whole batch, split evenly; each "
                        "process draws its own pairs, all of one N per step). On this 2-core "
                        "Xeon two one-thread processes train faster than one two-thread one "
                        "(docs/training.md)")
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


def validation_sets(args) -> list[tuple[str, tuple[list, list, list, list]]]:
    """``[(name, (xs, ys, Rs, ts)), ...]``: ``--val`` suites, or the single v1 set."""
    spec = args.val or ("rendered-v1:48,images:strecha-mini" if args.data == "v2" else
                        "generated")
    if args.val_h5 or spec == "generated":
        return [("generated" if not args.val_h5 else "val-h5", validation_set(args))]
    from bclfilter.bench.suites import load_suite
    out = []
    for item in spec.split(","):
        item = item.strip()
        name, limit = item, None
        head, sep, tail = item.rpartition(":")
        if sep and tail.isdigit():  # SUITE:LIMIT
            name, limit = head, int(tail)
        try:
            suite = load_suite(name, limit=limit)
        except (ValueError, FileNotFoundError) as exc:  # e.g. images:strecha-mini not shipped
            print(f"validation suite {item!r} skipped: {exc}", file=sys.stderr)
            continue
        out.append((item, ([p.xs for p in suite], [p.ys for p in suite],
                           [p.R for p in suite], [p.t for p in suite])))
    if not out:
        raise ValueError(f"none of the validation suites {spec!r} could be loaded")
    return out


def validation_set(args) -> tuple[list, list, list, list]:
    if args.val_h5:
        from bclfilter.bench.hdf5 import read_pairs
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
        keys = [k for k in va[-1] if k.endswith("mAP5")] + (["mAP20"] if "mAP20" in va[-1] else [])
        for key in keys:
            ax[1].plot(steps, [r.get(key, np.nan) for r in va], marker="o", label=key)
        ax[1].legend()
        ax[1].set_title("validation pose mAP")
        for key in [k for k in va[-1] if k.endswith(("precision", "recall", "f1"))]:
            ax[2].plot(steps, [r.get(key, np.nan) for r in va], marker="o", label=key)
        ax[2].legend()
        ax[2].set_title("validation P / R / F")
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


def train(args: argparse.Namespace, group: ProcessGroup | None = None) -> dict:
    """Run (or continue) training; returns the best validation record.

    ``group``: this process's place in a data-parallel run (``--procs``; :func:`main` starts
    the processes); None = a single process.
    """
    group = group or ProcessGroup()
    if args.batch % group.size:
        raise ValueError(f"--batch {args.batch} must be a multiple of --procs {group.size}")
    local_batch = args.batch // group.size
    if group.size > 1 and local_batch < 2:   # BatchNorm in training needs two per process
        raise ValueError(f"--batch {args.batch} over --procs {group.size} leaves {local_batch} "
                         "pair per process; BatchNorm in training needs at least 2")
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    ckpt = torch.load(args.resume, map_location="cpu", weights_only=True) if args.resume else None
    config = BCLNetConfig.from_dict(ckpt["config"]) if ckpt else \
        BCLNetConfig(clusters=args.clusters, eight_point=args.eight_point,
                     channels=args.channels, graph=args.graph)
    torch.manual_seed(args.seed)  # the initial weights follow --seed (a resume restores its state)
    model = BCLNet(config).to(device).train()
    if args.init and not ckpt:
        load_init_weights(model, args.init)
    optim = torch.optim.Adam(model.parameters(), lr=args.lr)
    start = args.init_step
    if start and not (args.init or ckpt):
        raise ValueError(f"--init-step {start} needs --init (the weights of step {start})")
    if not 0 <= start < args.iters:
        raise ValueError(f"--init-step must be in [0, --iters {args.iters}), got {start}")
    fresh_at = start if start and not ckpt else 0   # a new phase that begins at step S
    if fresh_at:   # LambdaLR resumes from last_epoch only with the groups' initial_lr set
        for g in optim.param_groups:
            g["initial_lr"] = g["lr"]
    sched = torch.optim.lr_scheduler.LambdaLR(
        optim, lr_lambda(args.iters, args.warmup, args.lr_final, start),
        last_epoch=fresh_at - 1)   # its first step puts it at S: lr = initial_lr * f(S)
    # process 0 draws from --seed as a single process does; process r > 0 from (seed, r)
    rng = np.random.default_rng(args.seed if group.main else [args.seed, group.rank])
    step, best = fresh_at, {"mAP5": -1.0, "f1": -1.0}   # a resume sets both from its file
    if ckpt:
        model.load_state_dict(ckpt["model"], strict=True)
        optim.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["scheduler"])
        step, best = ckpt["step"], ckpt["best"]
        ranks = ckpt.get("numpy_rng_ranks")
        if ranks is not None and len(ranks) == group.size:   # the same processes again
            rng.bit_generator.state = json.loads(ranks[group.rank])
            torch.set_rng_state(ckpt["torch_rng_ranks"][group.rank])
        elif group.main:
            rng.bit_generator.state = json.loads(ckpt["numpy_rng"])
            torch.set_rng_state(ckpt["torch_rng"])
        else:  # more processes than the checkpoint had: a fresh stream per (seed, rank, step)
            rng = np.random.default_rng([args.seed, group.rank, step])
    if not 0.0 <= args.ema < 1.0:
        raise ValueError(f"--ema must be in [0, 1) (0 = off), got {args.ema}")
    ema = None
    # every floating entry of the state dict: parameters and BN statistics
    if args.ema > 0 and group.main:
        saved = ckpt.get("ema") if ckpt else None
        ema = ({k: v.clone() for k, v in saved.items()} if saved else
               {k: v.detach().clone() for k, v in model.state_dict().items()
                if v.is_floating_point()})
        # (average, live tensor) pairs, built once: the state dict's tensors share storage with
        # the parameters and buffers, which the optimiser and BatchNorm update in place
        live = model.state_dict()
        ema_pairs = [(ema[k], live[k]) for k in ema]
    ess_start = args.essential_start if args.essential_start is not None else \
        BCLNetLoss.for_run(args.iters).essential_start
    loss_fn = BCLNetLoss(essential_start=ess_start,
                         essential_weight=args.essential_weight)
    teacher = None
    if args.teacher:
        from bclfilter.weights import load_model
        teacher = load_model(args.teacher, device=device, precision="fp32")
    pool = None
    if args.h5:
        draw = h5_source(args.h5, args.n, local_batch)
    elif args.data == "v2":
        if args.pool_dir is not None:
            from weights_tools.data.pool import PoolReader, start_background_fill
            if args.pool_pairs > 0 and args.pool_workers > 0 and group.main:
                start_background_fill(args.pool_dir, args.pool_pairs, seed=args.pool_seed,
                                      variant=args.pool_variant, workers=args.pool_workers)
            elif not (args.pool_dir / "manifest.json").is_file():
                raise ValueError(f"--pool-dir {args.pool_dir} is not a pool; give --pool-pairs "
                                 "to fill it")
            pool = PoolReader(args.pool_dir)
            # every process uses the pool size the main process found (or the checkpoint's)
            pool.refresh(group.from_main(pool.refresh(ckpt.get("pool_size", 0) if ckpt
                                                      else None)) if group.size > 1
                         else (ckpt.get("pool_size", 0) if ckpt else None))
        mix = MixConfig(n_range=tuple(args.n_range), rendered_share=args.rendered_share,
                        v1_share=args.v1_share)
        if args.compile is None:  # N changes every batch: a compiled step would keep recompiling
            args.compile = False
        draw = v2_source(local_batch, mix, pool)
        if args.real_h5:
            draw = real_mix_source(draw, args.real_h5, args.real_share, local_batch)
    else:
        draw = synthetic_source(args.n, local_batch, args.scene)
    args._pool_size = pool.size if pool is not None else 0
    vals = validation_sets(args) if args.val_every > 0 and group.main else None
    do_val = args.val_every > 0
    pairs_last, time_last = step * args.batch, time.time()
    log_path, png = args.out / "log.jsonl", args.out / "curves.png"

    def log(row: dict) -> None:
        if not group.main:
            return
        with open(log_path, "a") as fh:
            fh.write(json.dumps(row) + "\n")

    def ema_model() -> BCLNet:
        """A copy of the model holding the averaged weights (integer buffers from the model)."""
        m = BCLNet(config).to(device)
        m.load_state_dict({**model.state_dict(), **ema}, strict=True)
        return m

    def validate() -> None:
        nonlocal best
        judged = ema_model() if ema is not None else model
        per = {name: evaluate_network_only(judged, *data, device=device) for name, data in vals}
        if len(per) == 1:
            res = dict(next(iter(per.values())))
        else:  # selection score: mean mAP5 (and F) over the validation suites
            res = {"mAP5": float(np.mean([r["mAP5"] for r in per.values()])),
                   "f1": float(np.mean([r["f1"] for r in per.values()])),
                   **{f"{name}/{k}": v for name, r in per.items() for k, v in r.items()}}
        row = {"kind": "val", "step": step, "time": time.time() - t0 + elapsed0,
               "pairs_seen": step * args.batch, **{k: float(v) for k, v in res.items()}}
        if ema is not None:
            row["weights"] = f"ema {args.ema}"
        log(row)
        if (res["mAP5"], res["f1"]) > (best["mAP5"], best["f1"]):
            best = row
            torch.save({"model": judged.state_dict(), "config": config.to_dict(),
                        "step": step, "val": row}, args.out / "best.pt")
        plot_curves(log_path, png)

    elapsed0 = float(ckpt["args"].get("_elapsed", 0.0)) if ckpt else 0.0
    if ckpt:  # a resume with other settings starts a new phase of the run: say so in the log
        changed = resume_changes(ckpt["args"], args, vars(build_parser().parse_args([])))
        # threads change the throughput, not the result: logged beside, not as a change
        log({"kind": "resume", "step": step, "time": elapsed0, "changed": changed,
             "threads": args.threads})
        if changed and group.main:
            print(f"resuming at step {step} with changed settings: {changed}", file=sys.stderr)
    elif start:   # a new phase from given weights: the log says where its steps come from
        log({"kind": "init", "step": step, "time": 0.0, "init": str(args.init),
             "lr": sched.get_last_lr()[0], "note": "weights from --init counted as step "
             f"{step}; Adam's moments and the weight average start fresh there"})
    t0 = time.time()
    bar = None
    if not args.no_progress and group.main:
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
    if group.main:
        print(f"training step: precision {step_precision}, compile {bool(use_compile)}"
              + (f", {group.size} processes" if group.size > 1 else ""), file=sys.stderr)
    params = list(model.parameters())
    buffers = [b for b in model.buffers() if b.is_floating_point()]
    while step < args.iters:
        batch = (draw(rng, n=shared_n(args.seed, step, args.n_range))
                 if group.size > 1 and args.data == "v2" and not args.h5 else draw(rng))
        xs, ys, virt = to_tensors(batch, device)
        optim.zero_grad(set_to_none=True)
        skipped = None
        try:
            with autocast(step_precision, device):   # loss below in float32
                out = step_model(xs)
            loss, parts = loss_fn(out, ys, virt, step)
            if teacher is not None:
                with torch.no_grad():
                    t_out = teacher(xs)
                distill = distillation_loss(out, t_out)
                parts["distill"] = float(distill.detach())
                loss = loss + args.distill_weight * distill
                parts["loss"] = float(loss.detach())
            if not torch.isfinite(loss):
                skipped = f"non-finite loss ({float(loss)})"
            else:
                loss.backward()
        except torch.linalg.LinAlgError as exc:   # e.g. eigh of a NaN eight-point system
            skipped = f"{type(exc).__name__}: {str(exc).splitlines()[0]}"
        if not group.all_true(skipped is None) and skipped is None:
            skipped = "a bad batch in another process"   # every process skips the step
        if skipped is None and group.size > 1:   # the whole batch's gradient: the mean
            for q in params:
                if q.grad is None:
                    q.grad = torch.zeros_like(q)
            group.mean_([q.grad for q in params])
        if skipped is None and not all(torch.isfinite(q.grad).all() for q in params
                                       if q.grad is not None):
            skipped = "non-finite gradient"
        if group.size > 1:
            # BatchNorm's running statistics follow each process's own pairs: average them
            # every step (36k numbers), so that every process holds the same state always (and
            # the weight average sees the averaged statistics)
            group.mean_(buffers)
        if skipped is None:
            optim.step()
            if ema is not None:
                with torch.no_grad():
                    for avg, v in ema_pairs:
                        avg.mul_(args.ema).add_(v, alpha=1.0 - args.ema)
        else:  # a bad batch must not poison the weights: no update, the schedule moves on
            optim.zero_grad(set_to_none=True)
            log({"kind": "skipped", "step": step + 1, "reason": skipped})
            if group.main:
                print(f"step {step + 1}: skipped the update ({skipped})", file=sys.stderr)
            parts = {"loss": float("nan")}
        sched.step()
        step += 1
        if bar is not None:
            bar.update(1)
            bar.set_postfix(loss=f"{parts['loss']:.3f}", best_mAP5=f"{best['mAP5']:.3f}")
        if step % args.log_every == 0 or step == args.iters:
            if group.size > 1 and "cls" in parts:   # the logged loss: the mean over processes
                keys = sorted(parts)
                v = torch.tensor([parts[k] for k in keys], dtype=torch.float64)
                group.mean_([v])
                parts = {k: float(x) for k, x in zip(keys, v)}
            now = time.time()
            rate = (step * args.batch - pairs_last) / max(now - time_last, 1e-9) * 3600.0
            pairs_last, time_last = step * args.batch, now
            extra = {}
            if args.data == "v2" and not args.h5:
                extra = {"n": int(xs.shape[1]), "pool_size": args._pool_size}
            log({"kind": "train", "step": step, "lr": sched.get_last_lr()[0],
                 "time": now - t0 + elapsed0, "samples": step * args.batch,
                 "pairs_seen": step * args.batch, "pairs_per_hour": rate, **extra, **parts})
        timed_out = args.time_limit is not None and time.time() - t0 > args.time_limit
        timed_out = bool(group.from_main(timed_out or (args.stop_after is not None
                                                       and step >= args.stop_after)))
        val_now = do_val and (step % args.val_every == 0 or step == args.iters)
        ckpt_now = step % args.ckpt_every == 0 or step == args.iters or timed_out
        if val_now:
            if vals is not None:
                validate()
                model.train()
            group.barrier()   # the other processes wait for the main one's validation
        if pool is not None and step % args.pool_refresh == 0:
            args._pool_size = pool.refresh(group.from_main(pool.refresh())
                                           if group.size > 1 else None)
        if ckpt_now:
            args._elapsed = time.time() - t0 + elapsed0
            extra = None
            if group.size > 1:   # every process's random streams, for an exact resume
                sums = group.gather(float(torch.cat([q.detach().reshape(-1) for q in params])
                                          .double().sum()))
                if len(set(sums)) > 1:   # the averaged updates keep them equal, bit for bit
                    raise RuntimeError(f"data-parallel processes hold different weights at "
                                       f"step {step} (parameter sums {sums})")
                states = group.gather((json.dumps(rng.bit_generator.state),
                                       torch.get_rng_state()))
                extra = {"numpy_rng_ranks": [a for a, _ in states],
                         "torch_rng_ranks": [b for _, b in states]}
            if group.main:
                save_checkpoint(args.out / "last.pt", model, optim, sched, step, rng, best,
                                args, ema, extra)
        if timed_out:
            stopped_early = True
            break
    if bar is not None:
        bar.close()
    return {"best": best, "step": step, "stopped_early": stopped_early,
            "loss": asdict(loss_fn)}


def _die_with_parent(parent: int) -> None:
    """End this process when the launching one ends (a stopped run must not leave its
    processes training on and writing into ``--out``): Linux's parent-death signal."""
    import ctypes
    import os
    import signal
    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):   # not Linux: the launcher's own cleanup remains
        return
    if os.getppid() != parent:   # the launcher ended before the signal was armed
        os._exit(1)


def _process(rank: int, args: argparse.Namespace, address: str, parent: int) -> None:
    """One process of a data-parallel run (``torch.multiprocessing.spawn`` entry point)."""
    import torch.distributed as dist
    _die_with_parent(parent)
    dist.init_process_group("gloo", init_method=address, rank=rank, world_size=args.procs)
    try:
        result = train(args, ProcessGroup(rank, args.procs))
        if rank == 0:
            print(json.dumps(result, indent=2))
    finally:
        dist.destroy_process_group()


def run_processes(args: argparse.Namespace) -> None:
    """``--procs`` training processes on this machine (gloo; they meet through a file in a
    fresh temporary folder, so no port can be taken in between), each with ``--threads``
    threads (default 1)."""
    import os
    import tempfile

    import torch.multiprocessing as mp
    if args.threads is None:
        args.threads = 1
    with tempfile.TemporaryDirectory() as tmp:
        mp.spawn(_process, args=(args, f"file://{tmp}/rendezvous", os.getpid()),
                 nprocs=args.procs, join=True)


def main(argv: list[str] | None = None) -> None:
    args = build_parser().parse_args(argv)
    if args.procs < 1:
        raise ValueError(f"--procs must be >= 1, got {args.procs}")
    if args.procs > 1:
        run_processes(args)
        return
    result = train(args)
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
