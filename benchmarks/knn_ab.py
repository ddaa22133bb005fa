"""Before / after of a k-NN change, side by side in one process: ``knn_indices_chunked`` of a
given commit (default 2af88a1, before the fused distance product) vs the working tree's, alone
and inside the shipped model's float32 forward (the previous function swapped in). Checks
that both return the same indices.

    python benchmarks/knn_ab.py --threads 2 [--commit 2af88a1]
"""

from __future__ import annotations

import argparse
import importlib.util
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def _previous(commit: str):
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:bclfilter/model/graph_conv.py"],
                         check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "graph_conv_previous.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("bclfilter.model.graph_conv_previous", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.knn_indices_chunked


def _median_ms(fn, n: int) -> float:
    fn()
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--commit", default="2af88a1")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    import bclfilter.model.graph_conv as gc
    from bclfilter.weights import load_model

    old, new = _previous(args.commit), gc.knn_indices_chunked
    print(f"threads {args.threads}; previous = {args.commit}; median of runs, best of 2 "
          f"interleaved rounds")
    print("| what | N | previous ms | now ms | previous / now |")
    print("|---|---|---|---|---|")
    for n, k in ((2000, 9), (2000, 6), (8000, 9)):
        x = torch.randn(1, 128, n)
        assert torch.equal(old(x, k), new(x, k)), "the two k-NN versions disagree"
        r = {"old": [], "new": []}
        for _ in range(2):
            r["old"].append(_median_ms(lambda: old(x, k), 9))
            r["new"].append(_median_ms(lambda: new(x, k), 9))
        a, b = min(r["old"]), min(r["new"])
        print(f"| k-NN, k = {k} | {n} | {a:.1f} | {b:.1f} | {a / b:.2f}x |", flush=True)
    model = load_model(precision="fp32").eval()
    for n in (2000, 8000):
        x = torch.rand(1, n, 4) * 2 - 1

        def fwd():
            with torch.no_grad():
                model(x)
        r = {"old": [], "new": []}
        for _ in range(2):
            for name, fn in (("old", old), ("new", new)):
                gc.knn_indices_chunked = fn   # knn_graph looks the function up at call time
                r[name].append(_median_ms(fwd, 5 if n <= 2000 else 3))
        gc.knn_indices_chunked = new
        a, b = min(r["old"]), min(r["new"])
        print(f"| forward (fp32, shipped model) | {n} | {a:.0f} | {b:.0f} | {a / b:.2f}x |",
              flush=True)


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
