"""Speed benchmark of BCLNet: the reference and the fast path side by side, in one run.

For every configuration (mode, N correspondences, batch B, torch threads) both
implementations (``BCLNet(impl="reference")`` and ``impl="fast"``, same parameters) are timed
in a fresh Python process each: a few warm-up runs, then the median of ``--repeats`` runs
(fewer when a run is slow: repeating stops after ``--budget-s`` seconds of timed runs, and the
table says how many ran). The same process reports its peak resident memory.

* forward: ``model.eval()``, ``torch.no_grad()``, ``x (B, N, 4)`` uniform in [-1, 1].
* forward+backward (one training step without the optimiser): ``model.train()``, the scalar
  ``sum(logit.mean() for logit in logits) + residuals.mean()``, ``.backward()``, gradients
  zeroed between runs.

Beside the timings it reports

* the FLOPs of one forward (``torch.utils.flop_counter.FlopCounterMode``, which counts matrix
  products and convolutions; element-wise ops, top-k, gathers and norms are not counted),
  split into the k-NN distance products of the 16 grouped graph convolutions and the rest;
* this machine's float32 ``torch.mm`` throughput per thread count (GFLOP/s);
* the compute limit ``fast-path FLOPs / matmul throughput``: the time the fast algorithm's
  arithmetic needs at this machine's peak matrix-product rate, and each fast timing as a
  multiple of it (1.0 would be the physical limit; the uncounted memory-bound work is why it
  is never reached);
* optionally (``--large N``) one fast-path forward at a large N in its own process, with its
  wall time and peak resident memory against ``--large-limit-gb``;
* when CUDA is available, GPU timings at N = 2000, B = 1 and 32 (fast path in float32 and
  under float16 autocast, reference in float32).

Peak memory is the child's ``VmHWM`` (``/proc/self/status``: the high-water mark of the
process's own address space). ``getrusage`` is not used: on Linux a child's ``ru_maxrss``
keeps the high-water mark of the image it was exec'ed from, which for a vfork-spawned child is
the parent's. The base RSS (after the model and input are built, before the first forward) is
reported beside it, so the increase due to the forward itself is visible.

Writes a markdown table (``--out``, default ``speed_<hostname>.md`` in the working directory) and
the raw numbers as JSON next to it, and prints the markdown to stdout; progress goes to
stderr. ``--quick`` is a seconds-long smoke run (two small N, one thread, one worker process).

Usage::

    bclfilter bench --speed                      # the full benchmark (about 10-30 minutes)
    bclfilter bench --speed --large 50000        # ... plus the large-input check
    bclfilter bench --speed --quick --out /tmp/speed.md
"""

from __future__ import annotations

import argparse
import datetime
import gc
import json
import os
import platform
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Callable, Iterable

#: The checkout this module runs from, when it is one (for the git revision in the report).
REPO = Path(__file__).resolve().parents[2]
RESULT_PREFIX = "@@SPEED@@ "
IMPLS = ("reference", "fast")
GB = 1e9
MB = 1e6

# Rough memory model of one forward (bytes), used only to skip configurations that would not
# fit (see ``estimate_memory``). Checked against measured peaks on a 2-core Xeon: within a
# factor of about 1.5, on the safe (over-estimating) side for the reference path.
_BASE_BYTES = 0.45 * GB          # interpreter + torch + model
_LIVE_FEATURE_MAPS = 24          # (B, C, N) float32 maps alive at once in a forward
_TRAIN_SAVED_MAPS = 400          # (B, C, N) float32 maps saved for backward (training step)


# ---------------------------------------------------------------------------------------------
# Small helpers (both processes)
# ---------------------------------------------------------------------------------------------

def _proc_status_bytes(field: str) -> int | None:
    """A ``kB`` field of ``/proc/self/status`` (``VmHWM``, ``VmRSS``) in bytes, or None."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _peak_rss() -> int | None:
    """Peak resident memory of this process in bytes (``VmHWM``, else ``ru_maxrss``)."""
    peak = _proc_status_bytes("VmHWM")
    if peak is None:
        try:
            import resource
            peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux
        except (ImportError, OSError):
            return None
    return peak


def _reset_peak_rss() -> bool:
    """Reset ``VmHWM`` to the current RSS (Linux >= 4.0, ``clear_refs`` value 5)."""
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def _meminfo_bytes(field: str) -> int | None:
    """A ``kB`` field of ``/proc/meminfo`` (``MemTotal``, ``MemAvailable``) in bytes."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith(field + ":"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def _git_revision() -> str:
    try:
        out = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain",
                                "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)
        if out.returncode == 0:
            return out.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return "unknown"


def knn_flops_analytic(n: int, b: int = 1, channels: int = 128, ratio: float = 0.5,
                       convs_per_module: int = 8) -> int:
    """FLOPs of the k-NN distance products of one forward: every grouped graph convolution
    multiplies its ``(N_i, C)`` features by their transpose, ``2 N_i^2 C`` FLOPs per pair.

    Args:
        n: correspondences N; module 0 sees N points, module 1 ``floor(N * ratio)``.
        b: batch size.
        channels: C.
        convs_per_module: 8 (2 consensus stages x (3 in BCMA + 1 in BCR)).
    """
    n1 = int(n * ratio)
    return b * convs_per_module * 2 * channels * (n * n + n1 * n1)


def estimate_memory(impl: str, mode: str, n: int, b: int, channels: int = 128,
                    knn: tuple[int, int] = (9, 6), ratio: float = 0.5) -> float:
    """Rough peak resident memory (bytes) of one measurement, to skip what would not fit.

    Reference path: each graph convolution's k-NN builds about three ``(B, N_i, N_i)`` float32
    matrices at once, and its edge tensor ``(B, 2C, N_i, k)`` exists about 2.5 times (gather,
    concatenation, the convolution's contiguous copy). Fast path: the chunked k-NN holds about
    four ``(B, 512, N_i)`` blocks and the tap gather about ``1.5 (B, N_i, k, C)``. Plus the
    feature maps alive in a forward (or saved for backward in a training step) and a base.
    """
    n1 = int(n * ratio)
    peak_conv = 0.0
    for n_i, k in ((n, knn[0]), (n1, knn[1])):
        if impl == "reference":
            conv = max(3 * b * n_i * n_i * 4, 5 * b * n_i * k * channels * 4)
        else:
            conv = 4 * b * min(n_i, 512) * n_i * 4 + 1.5 * b * n_i * k * channels * 4
        peak_conv = max(peak_conv, conv)
    maps = _TRAIN_SAVED_MAPS if mode == "train" else _LIVE_FEATURE_MAPS
    saved_edges = 0.0
    if mode == "train" and impl == "reference":  # every edge tensor is saved for backward
        saved_edges = sum(8 * 2 * b * n_i * k * channels * 4
                          for n_i, k in ((n, knn[0]), (n1, knn[1])))
    return _BASE_BYTES + maps * b * channels * n * 4 + saved_edges + peak_conv


# ---------------------------------------------------------------------------------------------
# Child process: the measurements
# ---------------------------------------------------------------------------------------------

def _set_threads(threads: int) -> None:
    import torch
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)


def _make_inputs(b: int, n: int, device: str = "cpu"):
    """``(B, N, 4)`` float32 correspondences uniform in [-1, 1] (seeded)."""
    import torch
    g = torch.Generator().manual_seed(1234 + n + 7 * b)
    return (torch.rand(b, n, 4, generator=g) * 2 - 1).to(device)


def _make_model(impl: str, device: str = "cpu"):
    import torch

    from bclfilter.model import BCLNet
    torch.manual_seed(0)
    return BCLNet(impl=impl).to(device)


def _scalar_loss(out):
    """A scalar touching every output the training loss uses (logits and residuals)."""
    return sum(logit.mean() for logit in out.logits) + out.residuals.mean()


def _time_runs(step: Callable[[], None], warmup: int, repeats: int, budget_s: float,
               after: Callable[[], None] | None = None,
               clock: Callable[[], float] = time.perf_counter) -> dict[str, Any]:
    """Warm-up then timed runs of ``step``; seconds of each run.

    Warm-up stops early once it took more than ``budget_s / 2``; timed runs stop once they
    took ``budget_s`` in total (at least one runs). ``after`` runs untimed after every run.
    """
    warm = []
    for _ in range(warmup):
        t0 = clock()
        step()
        warm.append(clock() - t0)
        if after:
            after()
        if sum(warm) > budget_s / 2:
            break
    times = []
    for _ in range(max(1, repeats)):
        t0 = clock()
        step()
        times.append(clock() - t0)
        if after:
            after()
        if sum(times) >= budget_s:
            break
    return {"ms": statistics.median(times) * 1e3, "times_ms": [t * 1e3 for t in times],
            "runs": len(times), "warmup_runs": len(warm), "warmup_ms": [t * 1e3 for t in warm]}


def _measure_cpu(spec: dict[str, Any]) -> dict[str, Any]:
    """One (impl, mode, N, B, threads) measurement on the CPU: times and memory."""
    import torch
    _set_threads(spec["threads"])
    model = _make_model(spec["impl"])
    x = _make_inputs(spec["b"], spec["n"])
    if spec["mode"] == "forward":
        model.eval()

        def step() -> None:
            with torch.no_grad():
                model(x)
        after = None
    else:
        model.train()

        def step() -> None:
            _scalar_loss(model(x)).backward()

        def after() -> None:
            model.zero_grad(set_to_none=True)
    gc.collect()
    base = _proc_status_bytes("VmRSS")
    res = _time_runs(step, spec["warmup"], spec["repeats"], spec["budget_s"], after)
    res.update(peak_rss=_peak_rss(), base_rss=base)
    return res


#: Fast-path variants timed side by side (one process, interleaved runs): name -> (precision,
#: compiled).
VARIANTS = {"fp32": ("fp32", False), "bf16": ("bf16", False), "fp32+compiled": ("fp32", True),
            "bf16+compiled": ("bf16", True)}


def _measure_variants(spec: dict[str, Any]) -> dict[str, Any]:
    """The fast path as fp32 / bf16 / compiled variants on one input, in ONE process, runs
    interleaved (variant a, b, c, a, b, c, ...) so that a shared machine's load hits all
    alike. Same parameters (copies of one model). The first call of a compiled variant is
    reported as its compile time (``first_call_ms``, includes one run)."""
    import copy

    import torch

    from bclfilter.model.compiled import compile_model
    _set_threads(spec["threads"])
    base = _make_model("fast")
    x = _make_inputs(spec["b"], spec["n"])
    train = spec["mode"] == "train"
    steps, out = {}, {}
    for name in spec["variants"]:
        precision, compiled = VARIANTS[name]
        model = copy.deepcopy(base).set_precision(precision)
        model.train(train)
        fn = compile_model(model) if compiled else model
        if train:
            def step(fn=fn, model=model) -> None:
                _scalar_loss(fn(x)).backward()
                model.zero_grad(set_to_none=True)
        else:
            def step(fn=fn) -> None:
                with torch.no_grad():
                    fn(x)
        t0 = time.perf_counter()
        step()
        out[name] = {"first_call_ms": (time.perf_counter() - t0) * 1e3,
                     "compiled": bool(getattr(fn, "compiled", False)),
                     "fallback": getattr(fn, "fallback_reason", None), "times_ms": []}
        steps[name] = step
    for _ in range(spec["warmup"]):
        for step in steps.values():
            step()
    t_start = time.perf_counter()
    for _ in range(spec["repeats"]):
        for name, step in steps.items():
            t0 = time.perf_counter()
            step()
            out[name]["times_ms"].append((time.perf_counter() - t0) * 1e3)
        if time.perf_counter() - t_start >= spec["budget_s"] * len(steps):
            break
    for r in out.values():
        r["ms"] = statistics.median(r["times_ms"])
        r["runs"] = len(r["times_ms"])
    return {"variants": out, "peak_rss": _peak_rss(), "load_avg": os.getloadavg()}


def run_guard(suites: list[str], limit: int, precisions: tuple[str, ...] = ("bf16", "auto"),
              weights: str | None = None) -> tuple[str, dict[str, Any]]:
    """The accuracy guard of the precision setting, measured (not timed): on the first
    ``limit`` pairs of each suite, the shipped (or ``weights``) model in fp32 vs each of
    ``precisions``: agreement of the kept sets of pruning module 0 / 1 (``|A & B| / |A|``,
    mean and minimum over pairs), agreement of the verification's inlier decisions, and the
    network-only protocol metrics (mAP5/mAP20, median rotation / translation errors) of
    each. Returns ``(markdown, JSON)``."""
    import numpy as np
    import torch

    from bclfilter.bench.evaluation import evaluate_network_only
    from bclfilter.bench.suites import load_suite
    from bclfilter.weights import load_model
    model = load_model(weights)
    header = ["suite", "pairs", "precision", "kept 0 agree mean / min", "kept 1 agree mean / min",
              "inlier decisions agree", "mAP5", "mAP20", "med. R err deg", "med. t err deg"]
    rows, doc = [], {}
    for name in suites:
        suite = load_suite(name, limit=limit)
        xs = [p.xs for p in suite]
        args = (xs, [p.ys for p in suite], [p.R for p in suite], [p.t for p in suite])
        outs: dict[str, list] = {}
        metrics: dict[str, dict] = {}
        for prec in ("fp32",) + tuple(precisions):
            model.set_precision(prec)
            with torch.no_grad():
                outs[prec] = [model(torch.as_tensor(x, dtype=torch.float32)[None]) for x in xs]
                metrics[prec] = evaluate_network_only(model, *args)
        model.set_precision("auto")
        for prec in ("fp32",) + tuple(precisions):
            agree = {0: [], 1: [], "inl": []}
            for a, b in zip(outs["fp32"], outs[prec]):
                for i in (0, 1):
                    ka, kb = set(a.kept[i][0].tolist()), set(b.kept[i][0].tolist())
                    agree[i].append(len(ka & kb) / len(ka))
                agree["inl"].append(float((a.inliers == b.inliers).float().mean()))
            m = metrics[prec]
            med = {k: m.get(k) for k in m if "median" in k or k.startswith("med")}
            rows.append([name, str(len(xs)), prec,
                         f"{np.mean(agree[0]):.4f} / {np.min(agree[0]):.4f}",
                         f"{np.mean(agree[1]):.4f} / {np.min(agree[1]):.4f}",
                         f"{np.mean(agree['inl']):.4f}", f"{m['mAP5']:.3f}", f"{m['mAP20']:.3f}",
                         *(f"{v:.2f}" if isinstance(v, float) else "-"
                           for v in list(med.values())[:2] + [None] * (2 - len(med)))])
            doc[f"{name}/{prec}"] = {"kept0": agree[0], "kept1": agree[1],
                                     "inliers": agree["inl"],
                                     "metrics": {k: float(v) for k, v in m.items()
                                                 if isinstance(v, (int, float))}}
    md = "\n".join(["## Precision guard (shipped weights, fp32 vs each precision)", "",
                    *_table(header, rows), ""])
    return md, doc


def knn_bf16_check(n: int = 2000, pairs: int = 2, weights: str | None = None
                   ) -> tuple[str, dict[str, Any]]:
    """Would a bfloat16 distance product with a float32 re-rank of a short candidate list keep
    the k-NN graphs? For the inputs of all 16 grouped graph convolutions of the shipped model
    on ``pairs`` synthetic pairs of N points (fp32 forward): the rows whose exact k nearest
    neighbours are NOT all among the top ``m * k`` of the bfloat16 distances (m = 1..4); an
    exact re-rank of that list would give the float32 graph only where this is 0."""
    import torch

    from bclfilter.bench.synthetic import SyntheticConfig, generate_pairs
    from bclfilter.model.graph_conv import GroupedGraphConv, knn_indices_chunked
    from bclfilter.weights import load_model
    model = load_model(weights).set_precision("fp32")
    feats = []
    hooks = [m.register_forward_pre_hook(lambda mod, a: feats.append((a[0].detach(), mod.k)))
             for m in model.modules() if isinstance(m, GroupedGraphConv)]
    with torch.no_grad():
        for r in generate_pairs(7, pairs, SyntheticConfig.from_dict({"n_points": n})):
            model(torch.as_tensor(r.xs, dtype=torch.float32)[None])
    for h in hooks:
        h.remove()
    miss, rows = {m: 0 for m in (1, 2, 3, 4)}, 0
    for f, k in feats:
        exact = knn_indices_chunked(f, k)[0]
        fb = f.bfloat16()
        approx = torch.bmm(fb.transpose(1, 2), fb)[0].float() * 2 - (f ** 2).sum(1)
        for m in miss:
            cand = approx.topk(k * m, dim=-1)[1]
            inside = (exact.unsqueeze(-1) == cand.unsqueeze(1)).any(-1).all(-1)
            miss[m] += int((~inside).sum())
        rows += f.shape[-1]
    md = (f"## bfloat16 k-NN candidates (shipped weights, {pairs} synthetic pairs, N = {n})\n\n"
          f"rows (points x graph convolutions): {rows}; rows with a true neighbour outside the "
          "bf16 top-(m k): " + ", ".join(f"m = {m}: {v} ({v / rows:.1%})" for m, v in miss.items())
          + "\n")
    return md, {"rows": rows, "miss": miss}


def measure_matmul(spec: dict[str, Any]) -> dict[str, Any]:
    """``torch.mm`` throughput (GFLOP/s, median) for a square and the model's shapes, float32
    (``matmul``) and bfloat16 (``matmul_bf16``: AMX-BF16 / AVX512-BF16 where the CPU has
    them)."""
    import torch
    _set_threads(spec["threads"])
    size = spec["size"]
    shapes = {"square": (size, size, size),              # (M, K, N): (M, K) @ (K, N)
              "knn": (2000, 128, 2000),                   # k-NN distance product, N = 2000
              "pointwise": (2000, 128, 128)}              # per-point linear layer, N = 2000
    g = torch.Generator().manual_seed(0)
    out: dict[str, Any] = {}
    out_bf16: dict[str, Any] = {}
    for (name, (m, k, n)), dtype in [(item, dt) for dt in (torch.float32, torch.bfloat16)
                                     for item in shapes.items()]:
        a = torch.randn(m, k, generator=g).to(dtype)
        bm = torch.randn(k, n, generator=g).to(dtype)
        flops = 2 * m * k * n
        # Enough calls per sample that each sample lasts >= ~20 ms even for the small shapes.
        inner = max(1, int(2e8 // flops))

        def step(a=a, bm=bm, inner=inner) -> None:
            for _ in range(inner):
                torch.mm(a, bm)
        res = _time_runs(step, 2, spec["repeats"], spec["budget_s"])
        (out if dtype == torch.float32 else out_bf16)[name] = {
            "shape": [m, k, n], "gflops_per_s": flops * inner / (res["ms"] / 1e3) / 1e9,
            "runs": res["runs"]}
    return {"matmul": out, "matmul_bf16": out_bf16}


def count_matmul_flops(fn: Callable[[], None]) -> dict[str, Any]:
    """FLOPs of ``fn()``: total, k-NN distance products, and per aten op."""
    from torch.utils.flop_counter import FlopCounterMode

    import bclfilter.model.graph_conv as graph_conv
    counter = FlopCounterMode(display=False)
    knn = [0]
    names = ("knn_indices", "knn_indices_chunked")
    originals = {name: getattr(graph_conv, name) for name in names}

    def wrap(f):
        def counted(*args, **kwargs):
            before = counter.get_total_flops()
            result = f(*args, **kwargs)
            knn[0] += counter.get_total_flops() - before
            return result
        return counted
    try:
        for name, f in originals.items():
            setattr(graph_conv, name, wrap(f))
        with counter:
            fn()
    finally:
        for name, f in originals.items():
            setattr(graph_conv, name, f)
    by_op = {str(op): int(v) for op, v in counter.get_flop_counts().get("Global", {}).items()}
    total = int(counter.get_total_flops())
    return {"total": total, "knn": int(knn[0]), "rest": total - int(knn[0]), "by_op": by_op}


def _count_flops(spec: dict[str, Any]) -> dict[str, Any]:
    """FLOP counts: both impls at ``flops_n`` (B = 1), the fast path per N (B = 1), and both
    impls' training step at the training configuration."""
    import torch
    _set_threads(spec["threads"])
    models = {impl: _make_model(impl) for impl in IMPLS}

    def forward(impl: str, n: int):
        model = models[impl].eval()
        x = _make_inputs(1, n)

        def fn() -> None:
            with torch.no_grad():
                model(x)
        return count_matmul_flops(fn)

    def train(impl: str, n: int, b: int):
        model = models[impl].train()
        x = _make_inputs(b, n)

        def fn() -> None:
            _scalar_loss(model(x)).backward()
        res = count_matmul_flops(fn)
        model.zero_grad(set_to_none=True)
        return res

    out: dict[str, Any] = {"at_n": spec["flops_n"], "forward": {}, "fast_per_n": {},
                           "train": {}}
    for impl in IMPLS:
        out["forward"][impl] = forward(impl, spec["flops_n"])
    for n in spec["sizes"]:
        out["fast_per_n"][str(n)] = (out["forward"]["fast"] if n == spec["flops_n"]
                                     else forward("fast", n))
    if spec.get("train"):
        n, b = spec["train"]
        for impl in IMPLS:
            out["train"][impl] = train(impl, n, b)
    return {"flops": out}


def _cuda_variant(impl: str, precision: str, n: int, b: int, repeats: int,
                  budget_s: float) -> dict[str, Any]:
    """Time one GPU forward variant; its tensors are freed when this returns."""
    import torch
    model = _make_model(impl, "cuda").eval()
    x = _make_inputs(b, n, "cuda")
    half = precision != "float32"

    def step() -> None:
        with torch.no_grad(), torch.autocast("cuda", dtype=torch.float16, enabled=half):
            model(x)
        torch.cuda.synchronize()
    torch.cuda.synchronize()
    torch.cuda.reset_peak_memory_stats()
    res = _time_runs(step, 3, max(10, repeats), budget_s)
    res["peak_gpu_bytes"] = int(torch.cuda.max_memory_allocated())
    return res


def _measure_cuda(spec: dict[str, Any]) -> dict[str, Any]:
    """GPU timings at one N for several batch sizes: fast fp32, fast fp16 autocast, reference
    fp32; ``torch.cuda.synchronize`` after every run, peak allocated memory per variant."""
    import torch
    rows = []
    variants = (("fast", "float32"), ("fast", "float16 autocast"), ("reference", "float32"))
    for b in spec["batches"]:
        for impl, precision in variants:
            row: dict[str, Any] = {"n": spec["n"], "b": b, "impl": impl, "precision": precision}
            try:
                row.update(_cuda_variant(impl, precision, spec["n"], b, spec["repeats"],
                                         spec["budget_s"]))
            except Exception as exc:  # noqa: BLE001 - reported in the table, run goes on
                row["error"] = f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
            gc.collect()
            torch.cuda.empty_cache()
            rows.append(row)
    return {"cuda_rows": rows, "gpu": torch.cuda.get_device_name(0)}


def _run_spec(spec: dict[str, Any]) -> dict[str, Any]:
    kind = spec["kind"]
    if kind == "matmul":
        return measure_matmul(spec)
    if kind == "flops":
        return _count_flops(spec)
    if kind == "cuda":
        return _measure_cuda(spec)
    if kind == "variants":
        return _measure_variants(spec)
    return _measure_cpu(spec)


def _child_main(spec_path: str) -> int:
    """Run the specs in ``spec_path`` (a JSON list) one after the other, printing one result
    line (``RESULT_PREFIX`` + JSON) per spec as soon as it is done."""
    specs = json.loads(Path(spec_path).read_text())
    shared = len(specs) > 1
    for spec in specs:
        gc.collect()
        reset = _reset_peak_rss() if shared else True
        t0 = time.perf_counter()
        try:
            res = _run_spec(spec)
        except Exception as exc:  # noqa: BLE001 - reported in the table, next spec goes on
            last = traceback.format_exception_only(type(exc), exc)[-1].strip()
            res = {"error": last[:300]}
        res.update(id=spec["id"], child_wall_s=time.perf_counter() - t0,
                   isolated=not shared, peak_reset=reset)
        print(RESULT_PREFIX + json.dumps(res), flush=True)
    return 0


# ---------------------------------------------------------------------------------------------
# Parent process: plan, run, report
# ---------------------------------------------------------------------------------------------

def _run_children(specs: list[dict[str, Any]], timeout_s: float,
                  progress: Callable[[dict[str, Any], dict[str, Any]], None]
                  ) -> dict[str, dict[str, Any]]:
    """Run ``specs`` in one fresh Python process; results by spec id (failures included)."""
    threads = max(int(s.get("threads", 1)) for s in specs)
    env = dict(os.environ)
    env["OMP_NUM_THREADS"] = env["MKL_NUM_THREADS"] = str(threads)
    by_id = {s["id"]: s for s in specs}
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="bcl_speed_") as tmp:
        spec_path = Path(tmp) / "specs.json"
        spec_path.write_text(json.dumps(specs))
        err_path = Path(tmp) / "stderr.txt"
        t0 = time.perf_counter()
        with open(err_path, "w") as err:
            proc = subprocess.Popen([sys.executable, "-m", "bclfilter.bench.speed", "--child",
                                     str(spec_path)],
                                    stdout=subprocess.PIPE, stderr=err, text=True, env=env)
            timer = threading.Timer(timeout_s, proc.kill)
            timer.start()
            try:
                for line in proc.stdout:
                    if line.startswith(RESULT_PREFIX):
                        res = json.loads(line[len(RESULT_PREFIX):])
                        res["process_wall_s"] = time.perf_counter() - t0
                        results[res["id"]] = res
                        progress(by_id[res["id"]], res)
                rc = proc.wait()
            finally:
                timer.cancel()
        timed_out = time.perf_counter() - t0 >= timeout_s
        tail = err_path.read_text().strip().splitlines()[-3:]
    if timed_out:
        why = f"timed out after {timeout_s:.0f} s"
    elif rc < 0:
        why = f"killed by signal {-rc}" + (" (out of memory?)" if -rc == signal.SIGKILL else "")
    else:
        why = f"worker exited with {rc}" + (f": {tail[-1][:200]}" if tail else "")
    for spec in specs:
        if spec["id"] in results:
            continue
        results[spec["id"]] = {"id": spec["id"], "error": why}
        progress(spec, results[spec["id"]])
        why = "not run (the worker died on an earlier measurement)"
    return results


def _parse_ints(text: str, what: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise SystemExit(f"speed.py: {what} must be comma-separated integers, got {text!r}")
    if not values or min(values) < 1:
        raise SystemExit(f"speed.py: {what} must be positive integers, got {text!r}")
    return values


def _parse_threads(text: str) -> list[int]:
    """``"2,all"`` -> ``[2, os.cpu_count()]`` without duplicates, in order."""
    cores = os.cpu_count() or 1
    out: list[int] = []
    for item in text.split(","):
        item = item.strip().lower()
        if not item:
            continue
        t = cores if item == "all" else _parse_ints(item, "--threads")[0]
        if t not in out:
            out.append(t)
    if not out:
        raise SystemExit(f"speed.py: --threads needs at least one value, got {text!r}")
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="bclfilter bench --speed",
        description="BCLNet speed: reference vs fast path, FLOPs, matmul throughput, compute "
                    "limit, peak memory; writes a markdown table and JSON.")
    p.add_argument("--sizes", default="500,1000,2000,4000,8000",
                   help="forward N values, comma-separated (default %(default)s)")
    p.add_argument("--batches", default="1,8", help="forward batch sizes (default %(default)s)")
    p.add_argument("--threads", default="2,all",
                   help="torch thread counts; 'all' = os.cpu_count() (default %(default)s)")
    p.add_argument("--repeats", type=int, default=5,
                   help="timed runs per configuration, median reported (default %(default)s)")
    p.add_argument("--warmup", type=int, default=2, help="warm-up runs (default %(default)s)")
    p.add_argument("--budget-s", type=float, default=20.0,
                   help="stop repeating after this many seconds of timed runs and report the "
                        "median of those that ran (default %(default)s)")
    p.add_argument("--max-mem-gb", type=float, default=12.0,
                   help="skip configurations whose estimated peak memory exceeds this (or 90%% "
                        "of the available memory) (default %(default)s)")
    p.add_argument("--train", default="1000,8", metavar="N,B",
                   help="forward+backward configuration (default %(default)s)")
    p.add_argument("--no-train", action="store_true", help="skip forward+backward")
    p.add_argument("--flops-n", type=int, default=2000,
                   help="N of the FLOP count of both impls, B = 1 (default %(default)s)")
    p.add_argument("--matmul-size", type=int, default=2048,
                   help="square torch.mm size for the throughput (default %(default)s)")
    p.add_argument("--large", type=int, default=0, metavar="N",
                   help="also run one fast-path forward at this N (B = 1, all requested "
                        "threads' maximum) in its own process, e.g. 50000")
    p.add_argument("--large-limit-gb", type=float, default=4.0,
                   help="peak RSS limit of the --large run, GB = 1e9 bytes (default "
                        "%(default)s); exceeding it makes the exit status 1")
    p.add_argument("--no-cuda", action="store_true", help="skip the GPU timings")
    p.add_argument("--guard", default="", metavar="SUITES",
                   help="instead of timing: the precision guard (kept-set agreement and "
                        "network-only metrics, fp32 vs bf16 vs auto) on these suites, e.g. "
                        "synthetic-v1,rendered-v1")
    p.add_argument("--guard-limit", type=int, default=40, help="pairs per guard suite")
    p.add_argument("--knn-check", action="store_true",
                   help="instead of timing (or with --guard): whether bfloat16 k-NN distances "
                        "with a float32 re-rank would keep the neighbours (knn_bf16_check)")
    p.add_argument("--only-variants", action="store_true",
                   help="time only the matmul rates and the side-by-side variants (no FLOP "
                        "count, no reference/fast table)")
    p.add_argument("--impls", default=",".join(IMPLS),
                   help="implementations of the main table (default %(default)s)")
    p.add_argument("--variants", default=",".join(VARIANTS),
                   help="fast-path precision / compile variants timed side by side "
                        "(default %(default)s; empty to skip)")
    p.add_argument("--variant-sizes", default="2000,8000",
                   help="N of the side-by-side variant forwards, B = 1 (default %(default)s); "
                        "fwd+bwd at --train")
    p.add_argument("--isolation", choices=("config", "batch"), default=None,
                   help="'config': a fresh process per measurement (default); 'batch': one "
                        "worker process for all (faster start, peak RSS only approximate: "
                        "reset with clear_refs before each measurement)")
    p.add_argument("--timeout-s", type=float, default=1800.0,
                   help="wall-clock limit per worker process (default %(default)s)")
    p.add_argument("--out", default=None,
                   help="markdown output (default speed_<hostname>.md; "
                        "JSON beside it)")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: N in {200, 400}, B = 1, 1 thread, no warm-up, 1 repeat, "
                        "train at N = 200 B = 2, FLOPs at N = 200, one worker process, no "
                        "large run, no GPU")
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    return p


def _resolve(args: argparse.Namespace) -> dict[str, Any]:
    """The run's settings from the parsed arguments (``--quick`` overrides)."""
    train = None if args.no_train else _parse_ints(args.train, "--train")
    if train is not None and len(train) != 2:
        raise SystemExit(f"speed.py: --train must be N,B, got {args.train!r}")
    cfg = dict(sizes=_parse_ints(args.sizes, "--sizes"),
               batches=_parse_ints(args.batches, "--batches"),
               threads=_parse_threads(args.threads), repeats=max(1, args.repeats),
               warmup=max(0, args.warmup), budget_s=args.budget_s, max_mem_gb=args.max_mem_gb,
               train=train, flops_n=args.flops_n, matmul_size=args.matmul_size,
               large=args.large, large_limit_gb=args.large_limit_gb,
               cuda=not args.no_cuda, isolation=args.isolation or "config",
               timeout_s=args.timeout_s, quick=args.quick,
               variants=[v for v in args.variants.split(",") if v.strip()],
               variant_sizes=_parse_ints(args.variant_sizes, "--variant-sizes"),
               impls=[v for v in args.impls.split(",") if v.strip()],
               only_variants=args.only_variants)
    if not set(cfg["impls"]) <= set(IMPLS) or not cfg["impls"]:
        raise SystemExit(f"speed.py: --impls must be a subset of {IMPLS}, got {args.impls!r}")
    unknown = sorted(set(cfg["variants"]) - set(VARIANTS))
    if unknown:
        raise SystemExit(f"speed.py: unknown --variants {unknown}; expected {list(VARIANTS)}")
    if args.quick:
        cfg.update(sizes=[200, 400], batches=[1], threads=[1], repeats=1, warmup=0,
                   budget_s=5.0, train=None if args.no_train else [200, 2], flops_n=200,
                   matmul_size=512, large=0, cuda=False,
                   isolation=args.isolation or "batch", variant_sizes=[200],
                   variants=[v for v in cfg["variants"] if not VARIANTS[v][1]])
    host = socket.gethostname().split(".")[0] or "host"
    default = Path((
        f"speed_{host}_quick.md" if args.quick else f"speed_{host}.md"))
    cfg["out"] = Path(args.out) if args.out else default
    return cfg


def _plan(cfg: dict[str, Any]) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(specs to run, skipped configurations)."""
    available = _meminfo_bytes("MemAvailable")
    limit = cfg["max_mem_gb"] * GB
    if available:
        limit = min(limit, 0.9 * available)
    common = dict(repeats=cfg["repeats"], warmup=cfg["warmup"], budget_s=cfg["budget_s"])
    specs: list[dict[str, Any]] = [
        dict(id="flops", kind="flops", threads=max(cfg["threads"]), flops_n=cfg["flops_n"],
             sizes=cfg["sizes"], train=cfg["train"])]
    for t in cfg["threads"]:
        specs.append(dict(id=f"matmul/{t}", kind="matmul", threads=t, size=cfg["matmul_size"],
                          repeats=max(3, cfg["repeats"]), budget_s=min(cfg["budget_s"], 5.0)))
    skipped = []
    configs = [("forward", n, b, t) for t in cfg["threads"] for b in cfg["batches"]
               for n in cfg["sizes"]]
    if cfg["train"]:
        configs += [("train", cfg["train"][0], cfg["train"][1], t) for t in cfg["threads"]]
    if cfg.get("only_variants"):
        specs, configs = specs[1:], []
    for mode, n, b, t in configs:
        for impl in cfg.get("impls", IMPLS):
            est = estimate_memory(impl, mode, n, b)
            key = f"{mode}/{impl}/{n}/{b}/{t}"
            if est > limit:
                skipped.append(dict(id=key, est_bytes=est, limit_bytes=limit))
                continue
            specs.append(dict(id=key, kind="cpu", mode=mode, impl=impl, n=n, b=b, threads=t,
                              est_bytes=est, **common))
    if cfg["variants"]:
        vconf = [("forward", n, 1) for n in cfg["variant_sizes"]]
        if cfg["train"]:
            vconf.append(("train", cfg["train"][0], cfg["train"][1]))
        for mode, n, b in vconf:
            specs.append(dict(id=f"variants/{mode}/{n}/{b}", kind="variants", mode=mode, n=n,
                              b=b, threads=min(cfg["threads"]), variants=cfg["variants"],
                              **common))
    if cfg["cuda"]:
        specs.append(dict(id="cuda", kind="cuda", n=2000, batches=[1, 32], threads=1,
                          repeats=cfg["repeats"], budget_s=cfg["budget_s"]))
    if cfg["large"]:
        specs.append(dict(id="large", kind="cpu", mode="forward", impl="fast", n=cfg["large"],
                          b=1, threads=max(cfg["threads"]), repeats=1, warmup=0,
                          budget_s=cfg["budget_s"]))
    return specs, skipped


def _progress(spec: dict[str, Any], res: dict[str, Any]) -> None:
    if "error" in res:
        msg = f"FAILED: {res['error']}"
    elif "variants" in res:
        msg = ", ".join(f"{k} {v['ms']:.1f} ms" for k, v in res["variants"].items())
    elif "ms" in res:
        msg = f"{res['ms']:.1f} ms ({res['runs']} runs), peak RSS {res['peak_rss'] / MB:.0f} MB"
    else:
        msg = f"done in {res.get('child_wall_s', 0):.1f} s"
    print(f"[speed] {spec['id']}: {msg}", file=sys.stderr, flush=True)


def _fmt_ms(res: dict[str, Any] | None, repeats: int) -> str:
    if res is None:
        return "-"
    if "skipped" in res:
        return f"skipped (est. {res['skipped'] / GB:.1f} GB)"
    if "error" in res:
        return f"failed: {res['error'][:60]}"
    text = f"{res['ms']:.1f}" if res["ms"] < 1000 else f"{res['ms']:.0f}"
    if res["runs"] < repeats:
        text += f" ({res['runs']}/{repeats} runs)"
    return text


def _fmt_rss(res: dict[str, Any] | None) -> str:
    if not res or "peak_rss" not in res or res["peak_rss"] is None:
        return "-"
    text = f"{res['peak_rss'] / MB:.0f}"
    if res.get("base_rss"):
        text += f" ({(res['peak_rss'] - res['base_rss']) / MB:+.0f})"
    return text


def _gflop(x: float) -> str:
    return f"{x / 1e9:.2f}"


def _table(header: list[str], rows: Iterable[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _report(cfg: dict[str, Any], specs: list[dict[str, Any]], skipped: list[dict[str, Any]],
            results: dict[str, dict[str, Any]], wall_s: float) -> tuple[str, dict[str, Any], bool]:
    """(markdown, JSON document, ok) from the results."""
    import torch
    for s in skipped:
        results[s["id"]] = {"id": s["id"], "skipped": s["est_bytes"]}
    ok = all("error" not in results.get(s["id"], {"error": "missing"}) for s in specs
             if s["kind"] != "cuda")
    flops = results.get("flops", {}).get("flops")
    matmul = {t: results.get(f"matmul/{t}", {}).get("matmul") for t in cfg["threads"]}
    matmul_bf16 = {t: results.get(f"matmul/{t}", {}).get("matmul_bf16") for t in cfg["threads"]}
    peak_bf16 = {t: (m["square"]["gflops_per_s"] * 1e9 if m else None)
                 for t, m in matmul_bf16.items()}
    peak = {t: (m["square"]["gflops_per_s"] * 1e9 if m else None) for t, m in matmul.items()}
    rep = cfg["repeats"]
    isolated = cfg["isolation"] == "config"

    total_mem = _meminfo_bytes("MemTotal")
    lines = ["# BCLNet speed: reference vs fast path", ""]
    lines += [
        f"- machine: {_cpu_model()}, {os.cpu_count()} logical cores"
        + (f", {total_mem / GB:.1f} GB RAM" if total_mem else "")
        + f", host `{socket.gethostname()}`",
        f"- software: torch {torch.__version__}, Python {platform.python_version()}, "
        f"bclfilter git {_git_revision()}, "
        f"{datetime.datetime.now().astimezone().strftime('%Y-%m-%d %H:%M %Z')}"
        + (" (--quick smoke run: numbers not meaningful)" if cfg["quick"] else ""),
        "- model: BCLNet default config (C = 128, k = (9, 6), groups = (3, 2), 150 clusters), "
        "random init (seed 0); inputs (B, N, 4) uniform in [-1, 1]",
        f"- timing: {cfg['warmup']} warm-up run(s), then the median of up to {rep} run(s), "
        f"repeating stopped after {cfg['budget_s']:g} s of timed runs ('n/{rep} runs' says "
        "fewer ran). Forward: eval, no_grad. Forward+backward: train mode, scalar of all "
        "logits and residuals, backward, grads zeroed between runs (untimed).",
        ("- memory: each measurement in a fresh process; peak RSS = that process's VmHWM in "
         "MB (1e6 bytes), (+x) = increase over the RSS after building model and input"
         if isolated else
         "- memory: all measurements in ONE worker process (--isolation batch); peak RSS = "
         "VmHWM reset before each measurement, approximate (memory freed earlier may stay "
         "resident), MB, (+x) over the RSS after building model and input"),
    ]
    json_doc: dict[str, Any] = {"settings": {k: (str(v) if isinstance(v, Path) else v)
                                             for k, v in cfg.items()},
                                "machine": {"cpu": _cpu_model(), "cores": os.cpu_count(),
                                            "mem_total_bytes": total_mem,
                                            "host": socket.gethostname(),
                                            "torch": torch.__version__,
                                            "git": _git_revision(),
                                            "date": datetime.datetime.now().isoformat()},
                                "wall_s": wall_s}

    # FLOPs.
    if flops:
        n0 = flops["at_n"]
        fr, ff = flops["forward"]["reference"], flops["forward"]["fast"]
        lines += [
            f"- FLOPs of one forward at N = {n0}, B = 1 (torch FlopCounterMode: matrix products "
            "and convolutions only; element-wise ops, top-k, gathers, norms uncounted):",
            f"  - reference: {_gflop(fr['total'])} GFLOP (k-NN distance products "
            f"{_gflop(fr['knn'])}, rest {_gflop(fr['rest'])})",
            f"  - fast: {_gflop(ff['total'])} GFLOP (k-NN distance products "
            f"{_gflop(ff['knn'])}, rest {_gflop(ff['rest'])}); reference / fast = "
            f"{fr['total'] / max(ff['total'], 1):.2f}",
            f"  - analytic k-NN distance products, 16 x 2 N_i^2 C: "
            f"{_gflop(knn_flops_analytic(n0))} GFLOP",
            "  - by op (GFLOP, reference / fast): " + ", ".join(
                f"{op} {_gflop(fr['by_op'].get(op, 0))} / {_gflop(ff['by_op'].get(op, 0))}"
                for op in sorted(set(fr["by_op"]) | set(ff["by_op"]))),
        ]
        if flops.get("train"):
            tn, tb = cfg["train"]
            tr, tf = flops["train"]["reference"], flops["train"]["fast"]
            lines.append(f"  - forward+backward at N = {tn}, B = {tb}: reference "
                         f"{_gflop(tr['total'])} GFLOP, fast {_gflop(tf['total'])} GFLOP")
    else:
        lines.append("- FLOPs: not counted ("
                     + results.get("flops", {}).get("error", "missing") + ")")

    # Matmul throughput and compute limit.
    mm_parts = []
    for t, m in matmul.items():
        if m:
            mm_parts.append(f"{t} threads: " + ", ".join(
                f"{'x'.join(map(str, v['shape']))} {v['gflops_per_s']:.1f}"
                for v in m.values()))
        else:
            mm_parts.append(f"{t} threads: failed")
    lines.append("- float32 torch.mm throughput, GFLOP/s, shape M x K x N = (M, K) @ (K, N): "
                 + "; ".join(mm_parts))
    lines.append("- bfloat16 torch.mm throughput, GFLOP/s: " + "; ".join(
        f"{t} threads: " + ", ".join(f"{'x'.join(map(str, v['shape']))} {v['gflops_per_s']:.1f}"
                                     for v in m.values())
        for t, m in matmul_bf16.items() if m))
    if flops:
        ff_total = flops["forward"]["fast"]["total"]
        lines.append(f"- compute limit = fast-path FLOPs / square-matmul throughput, at "
                     f"N = {flops['at_n']}, B = 1: float32 " + "; ".join(
                         f"{t} threads {ff_total / peak[t] * 1e3:.2f} ms" for t in peak
                         if peak[t]) + "; bfloat16 " + "; ".join(
                         f"{t} threads {ff_total / peak_bf16[t] * 1e3:.2f} ms"
                         for t in peak_bf16 if peak_bf16[t]))
        lines.append("- 'limit ms' column: fast-path FLOPs counted per N at B = 1 (one "
                     "forward each), times B (every op is per pair); forward+backward counted "
                     "at its own N and B; divided by that thread count's square-matmul "
                     "throughput")

    def limit_s(mode: str, n: int, b: int, t: int) -> float | None:
        if not flops or not peak.get(t):
            return None
        if mode == "forward":
            f = flops["fast_per_n"].get(str(n))
            return f["total"] * b / peak[t] if f else None
        f = flops.get("train", {}).get("fast")
        return f["total"] / peak[t] if f else None

    # Main table.
    header = ["mode", "N", "B", "threads", "reference ms", "fast ms", "speed-up", "limit ms",
              "fast / limit", "peak RSS ref MB", "peak RSS fast MB"]
    rows, json_rows = [], []
    seen = []
    for s in specs + [dict(s, kind="cpu") for s in skipped]:
        if s["kind"] != "cpu" or s["id"] == "large":
            continue
        mode, _, n, b, t = s["id"].split("/")
        key = (mode, int(n), int(b), int(t))
        if key not in seen:
            seen.append(key)
    seen.sort(key=lambda k: (k[0] != "forward", k[3], k[2], k[1]))
    for mode, n, b, t in seen:
        ref = results.get(f"{mode}/reference/{n}/{b}/{t}")
        fast = results.get(f"{mode}/fast/{n}/{b}/{t}")
        lim = limit_s(mode, n, b, t)
        good = [r for r in (ref, fast) if r and "ms" in r]
        speedup = (f"{ref['ms'] / fast['ms']:.2f}x" if len(good) == 2 else "-")
        ratio = (f"{fast['ms'] / 1e3 / lim:.1f}" if lim and fast and "ms" in fast else "-")
        rows.append(["forward" if mode == "forward" else "fwd+bwd", str(n), str(b), str(t),
                     _fmt_ms(ref, rep), _fmt_ms(fast, rep), speedup,
                     f"{lim * 1e3:.2f}" if lim else "-", ratio, _fmt_rss(ref), _fmt_rss(fast)])
        json_rows.append(dict(mode=mode, n=n, b=b, threads=t, reference=ref, fast=fast,
                              limit_ms=lim * 1e3 if lim else None))
    if rows:
        lines += ["", *_table(header, rows)]

    # Precision / compile variants of the fast path, side by side.
    vspecs = [sp for sp in specs if sp["kind"] == "variants"]
    if vspecs:
        names = cfg["variants"]
        lines += ["", f"## Fast path: precision and compile variants, side by side "
                      f"({min(cfg['threads'])} threads, one process per row, runs interleaved)",
                  ""]
        vheader = ["mode", "N", "B"] + [f"{v} ms" for v in names] + \
            [f"fp32 / {v}" for v in names if v != "fp32"] + \
            [f"{v} first call s" for v in names if VARIANTS[v][1]] + ["load avg (1 min)"]
        vrows = []
        for sp in vspecs:
            r = results.get(sp["id"], {})
            v = r.get("variants")
            mode = "forward" if sp["mode"] == "forward" else "fwd+bwd"
            if not v:
                vrows.append([mode, str(sp["n"]), str(sp["b"]),
                              f"failed: {r.get('error', 'missing')[:60]}"]
                             + ["-"] * (len(vheader) - 4))
                continue
            cells = [mode, str(sp["n"]), str(sp["b"])]
            cells += [_fmt_ms(v[k], rep) + ("" if not VARIANTS[k][1] or v[k]["compiled"]
                                            else " (eager fallback)") for k in names]
            cells += [f"{v['fp32']['ms'] / v[k]['ms']:.2f}x" if "fp32" in v else "-"
                      for k in names if k != "fp32"]
            cells += [f"{v[k]['first_call_ms'] / 1e3:.0f}" for k in names if VARIANTS[k][1]]
            cells.append(f"{r['load_avg'][0]:.1f}")
            vrows.append(cells)
        lines += _table(vheader, vrows)
        json_doc["variants"] = {sp["id"]: results.get(sp["id"]) for sp in vspecs}
    if skipped:
        lines += ["", f"Skipped: estimated peak memory above {skipped[0]['limit_bytes'] / GB:.1f}"
                      " GB (--max-mem-gb, or 90% of the memory available at start)."]

    # Large run.
    large_ok = True
    if cfg["large"]:
        r = results.get("large", {})
        lines += ["", f"## Large input: fast path, N = {cfg['large']}, B = 1, "
                      f"{max(cfg['threads'])} threads, own process", ""]
        if "ms" in r:
            large_ok = r["peak_rss"] is not None and r["peak_rss"] < cfg["large_limit_gb"] * GB
            lines.append(
                f"one forward (first call, no warm-up): {r['ms'] / 1e3:.2f} s; process wall "
                f"time incl. start-up {r['process_wall_s']:.1f} s; peak RSS "
                f"{r['peak_rss'] / GB:.2f} GB (base {r['base_rss'] / GB:.2f} GB): "
                + ("PASS" if large_ok else "FAIL")
                + f" (limit {cfg['large_limit_gb']:g} GB = {cfg['large_limit_gb'] * GB:.1e} "
                  "bytes)")
        else:
            large_ok = False
            lines.append(f"failed: {r.get('error', 'missing')}")
        json_doc["large"] = dict(r, ok=large_ok)

    # GPU.
    cuda = results.get("cuda")
    if cuda:
        lines += ["", "## GPU" + (f": {cuda['gpu']}" if "gpu" in cuda else ""), ""]
        if "cuda_rows" in cuda:
            lines += _table(
                ["impl", "precision", "N", "B", "ms", "peak GPU MB"],
                [[r["impl"], r["precision"], str(r["n"]), str(r["b"]),
                  (f"failed: {r['error'][:60]}" if "error" in r
                   else _fmt_ms(r, max(10, rep))),
                  f"{r['peak_gpu_bytes'] / MB:.0f}" if "peak_gpu_bytes" in r else "-"]
                 for r in cuda["cuda_rows"]])
        else:
            lines.append(f"failed: {cuda.get('error', 'missing')}")
        json_doc["cuda"] = cuda

    failed = [s["id"] for s in specs if "error" in results.get(s["id"], {})]
    if failed:
        lines += ["", "Failed: " + ", ".join(failed)]
    lines += ["", f"Total benchmark wall time {wall_s / 60:.1f} min."]
    json_doc.update(rows=json_rows, flops=flops, matmul=matmul, skipped=skipped,
                    failed=failed, results=results)
    return "\n".join(lines) + "\n", json_doc, ok and large_ok


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns 0, or 1 when a measurement failed or the large run went over
    its memory limit (skipped configurations and GPU failures do not count)."""
    args = build_parser().parse_args(argv)
    if args.child:
        return _child_main(args.child)
    cfg = _resolve(args)
    import torch
    if args.guard or args.knn_check:
        md, doc = run_guard([v for v in args.guard.split(",") if v.strip()],
                            args.guard_limit) if args.guard else ("", {})
        if args.knn_check:
            knn_md, doc["knn_bf16"] = knn_bf16_check()
            md += "\n" + knn_md
        md = (f"# BCLNet precision guard\n\n- command: `bclfilter bench --speed "
              f"{' '.join(argv if argv is not None else sys.argv[1:])}`\n- machine: "
              f"{_cpu_model()}, load average {os.getloadavg()[0]:.1f}\n\n" + md)
        out = Path(cfg["out"])
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(md)
        out.with_suffix(".json").write_text(json.dumps(doc, indent=1) + "\n")
        sys.stdout.write(md)
        return 0
    if cfg["cuda"] and not torch.cuda.is_available():
        cfg["cuda"] = False
    specs, skipped = _plan(cfg)
    for s in skipped:
        print(f"[speed] {s['id']}: skipped (est. {s['est_bytes'] / GB:.1f} GB)",
              file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    results: dict[str, dict[str, Any]] = {}
    alone = [s for s in specs if s["id"] in ("large", "cuda")]
    rest = [s for s in specs if s not in alone]
    if cfg["isolation"] == "batch":
        groups = [rest] + [[s] for s in alone]
    else:
        groups = [[s] for s in specs]
    for group in groups:
        if group:
            results.update(_run_children(group, cfg["timeout_s"], _progress))
    wall = time.perf_counter() - t0
    markdown, doc, ok = _report(cfg, specs, skipped, results, wall)
    out = Path(cfg["out"])
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(markdown)
    out.with_suffix(".json").write_text(json.dumps(doc, indent=1, default=str) + "\n")
    sys.stdout.write(markdown)
    print(f"[speed] wrote {out} and {out.with_suffix('.json')}", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
