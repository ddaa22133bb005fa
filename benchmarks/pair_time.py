"""Time per pair of bclfilter's default path beside cv2 USAC_MAGSAC and PoseLib, stage by stage,
on an idle machine or beside a load.

    python benchmarks/pair_time.py --sizes 500,1000,2000,4000 --pairs 20 --out pair_time.md
    python benchmarks/pair_time.py --sizes 2000 --pairs 6 --load none,busy,bclfilter \\
        --policies auto,2 --out load.md

Real pairs: the Strecha validation scenes (``benchmarks/data/strecha``, SIFT ``N`` features,
plain nearest-neighbour matches, gaps 2-4, 1 px), the first ``--pairs`` of them. For each N
and each pair, the methods run interleaved (so drift in the machine's speed hits all alike),
after one warm-up pair:

* ``magsac``: ``cv2.findEssentialMat(p1, p2, K, USAC_MAGSAC, 0.999, 1.0)`` (pixels; K1 == K2
  in these scenes);
* ``poselib``: ``poselib.estimate_relative_pose`` with its default options;
* ``default``: ``BCLFilter(config=PipelineConfig(threads=POLICY)).find_essential`` (what
  ``bclfilter.find_essential_bcl`` runs), its per-stage timings from ``info["timings"]``
  (network; guided estimator; refit; never-worse competition; verify);
* ``network``: the same with ``refine=None``, the network alone.

``--weights`` compares networks (shipped names or files: ``v2,fast``), ``--net-points``
settings of ``PipelineConfig.network_max_points`` (the network on a subset of large inputs),
``--guided-min`` of ``PipelineConfig.guided_min_iters`` (PoseLib's minimum iterations behind
the network). ``--load`` runs each
configuration beside: ``none``; ``busy`` (one pure-Python busy loop);
``bclfilter`` (a second process calling ``find_essential_bcl`` on one pair in a loop, with
torch's default threads and the default policy). ``--policies`` are the network's thread
policies compared (``PipelineConfig.threads``: ``auto``, or a fixed count), ``--clean`` the
clean-input shortcut settings (``PipelineConfig.clean_inlier_ratio``). The table gives
medians in milliseconds, each as a multiple of USAC_MAGSAC's median in the same run, and
the CPU model; compare only rows of one machine.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STRECHA = ROOT / "benchmarks" / "data" / "strecha"
STAGES = ("network", "guided", "refit", "compete", "verify")

_LOADS = {
    "none": None,
    "busy": "while True:\n    pass\n",
    "bclfilter": (
        "import numpy as np, bclfilter\n"
        "rng = np.random.default_rng(0)\n"
        "p1 = rng.uniform(0, 1000, (2000, 2)); p2 = p1 + rng.normal(0, 2, (2000, 2))\n"
        "K = np.array([[1000.0, 0, 500], [0, 1000.0, 500], [0, 0, 1]])\n"
        "while True:\n    bclfilter.find_essential_bcl(p1, p2, K)\n"),
}


def cpu_model() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return "unknown"


def load_pairs(n: int, count: int):
    from bclfilter.bench.images import load_images_suite

    suite = load_images_suite(str(STRECHA), gaps=(2, 3, 4), n_features=n)
    return list(suite)[:count]


def _time(fn):
    t0 = time.perf_counter()
    out = fn()
    return (time.perf_counter() - t0) * 1e3, out


def run_pairs(pairs, config, weights: str | None = None) -> dict[str, list]:
    import poselib

    from bclfilter.api.core import BCLFilter

    default = BCLFilter(config=config, weights=weights)
    network = BCLFilter(config=config, refine=None, weights=weights)
    rows = {k: [] for k in ("magsac", "poselib", "default", "network", *STAGES)}
    for k, q in enumerate(pairs):
        p1, p2, K = q.pts1, q.pts2, q.K1
        cam = {"model": "PINHOLE", "width": int(2 * K[0, 2]), "height": int(2 * K[1, 2]),
               "params": [K[0, 0], K[1, 1], K[0, 2], K[1, 2]]}
        steps = {
            "magsac": lambda: cv2.findEssentialMat(p1, p2, K, cv2.USAC_MAGSAC, 0.999, 1.0),
            "poselib": lambda: poselib.estimate_relative_pose(p1, p2, cam, cam),
            "default": lambda: default.find_essential(p1, p2, K, return_info=True),
            "network": lambda: network.find_essential(p1, p2, K),
        }
        if k == 0:  # warm-up: model load, first forward, caches
            for step in steps.values():
                step()
        for name, step in steps.items():
            ms, out = _time(step)
            rows[name].append(ms)
            if name == "default":
                timings = out[2]["timings"]
                for s in STAGES:
                    rows[s].append(timings.get(s, 0.0))
    return rows


def start_load(kind: str):
    code = _LOADS[kind]
    if code is None:
        return None
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT)
    time.sleep(8.0 if kind == "bclfilter" else 1.0)  # its model loaded, its loop running
    return proc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="2000", help="comma list of SIFT feature counts N")
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--load", default="none", help=f"comma list of {list(_LOADS)}")
    ap.add_argument("--policies", default="auto",
                    help="comma list of network thread policies: auto, or an integer")
    ap.add_argument("--clean", default="none",
                    help="comma list of clean-input shortcut ratios (PipelineConfig."
                         "clean_inlier_ratio): none, or a number such as 0.8")
    ap.add_argument("--threads", type=int, default=2, help="torch.set_num_threads first")
    ap.add_argument("--net-points", default="none",
                    help="comma list of PipelineConfig.network_max_points: none, or a count")
    ap.add_argument("--guided-min", default="none",
                    help="comma list of PipelineConfig.guided_min_iters: none, or a count")
    ap.add_argument("--weights", default="v2",
                    help="comma list of weights (shipped names or paths), e.g. v2,fast")
    ap.add_argument("--out", default=None, help="also write the markdown table here")
    args = ap.parse_args(argv)

    import torch

    from bclfilter.pipeline import PipelineConfig

    torch.set_num_threads(args.threads)
    sizes = [int(s) for s in args.sizes.split(",")]
    loads = args.load.split(",")
    for kind in loads:
        if kind not in _LOADS:
            ap.error(f"--load: expected some of {list(_LOADS)}, got {kind!r}")
    policies = [p if p == "auto" else int(p) for p in args.policies.split(",")]
    cleans = [None if c == "none" else float(c) for c in args.clean.split(",")]
    weights = args.weights.split(",")
    net_points = [None if c == "none" else int(c) for c in args.net_points.split(",")]
    guided_min = [None if c == "none" else int(c) for c in args.guided_min.split(",")]
    head = (["load", "weights", "net points", "guided min", "policy", "clean", "N", "pairs",
             "magsac ms", "poselib ms", "default ms",
             "default / magsac", "network-only ms"] + [f"{s} ms" for s in STAGES])
    lines = [f"CPU: {cpu_model()}, torch threads {args.threads}, "
             f"{os.cpu_count()} CPUs, torch {torch.__version__}, OpenCV {cv2.__version__}", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    print("\n".join(lines), flush=True)
    pairs = {n: load_pairs(n, args.pairs) for n in sizes}
    for kind in loads:
        proc = start_load(kind)
        try:
            for w, m, g, policy, clean in [(w, m, g, p, c) for w in weights
                                           for m in net_points for g in guided_min
                                           for p in policies for c in cleans]:
                config = PipelineConfig(threads=policy, clean_inlier_ratio=clean,
                                        network_max_points=m, guided_min_iters=g)
                for n in sizes:
                    rows = run_pairs(pairs[n], config, w)
                    med = {k: statistics.median(v) for k, v in rows.items() if v}
                    mean_n = np.mean([len(q.pts1) for q in pairs[n]])
                    cells = [kind, w, str(m), str(g), str(policy), str(clean),
                             f"{mean_n:.0f}", str(len(pairs[n])),
                             f"{med['magsac']:.1f}", f"{med['poselib']:.1f}",
                             f"{med['default']:.1f}", f"{med['default'] / med['magsac']:.1f}x",
                             f"{med['network']:.1f}"] + [f"{med[s]:.1f}" for s in STAGES]
                    line = "| " + " | ".join(cells) + " |"
                    lines.append(line)
                    print(line, flush=True)
        finally:
            if proc is not None:
                proc.kill()
                proc.wait()
    if args.out:
        Path(args.out).write_text("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
