"""Training throughput on this machine: one process with T threads against P one-thread
processes (``weights_tools.train --procs``), the same run settings otherwise, one after the
other in one invocation.

Each configuration trains ``--steps`` steps of the v2 recipe from ``--init`` (batch ``--batch``,
N fixed at each ``--n`` so both see the same work; the pool at ``--pool-dir`` if given, else
geometric pairs only) into a temporary folder, and the rate is read from its ``log.jsonl``: pairs
per hour between the first logged step after ``--skip`` and the last (start-up, imports and the
first steps' allocations left out).

    python benchmarks/train_procs.py --init bclfilter/weights/bclnet_outdoor_synth_v2.pt \\
        --pool-dir /work/cache/pool-train --n 800,2000 --steps 40 > OUT.md

Nothing else should run beside it (it measures the whole machine).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run(init: str, n: int, steps: int, batch: int, procs: int, threads: int, pool: str | None,
        skip: int, v1_share: float) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [sys.executable, "-m", "weights_tools.train", "--data", "v2", "--init", init,
               "--eight-point", "conditioned", "--out", str(out), "--iters", str(steps),
               "--batch", str(batch), "--warmup", "1", "--essential-start", "0",
               "--n-range", str(n), str(n), "--val-every", "0", "--ckpt-every", str(steps),
               "--log-every", "1", "--threads", str(threads), "--procs", str(procs),
               "--no-progress", "--no-compile", "--precision", "bf16", "--v1-share",
               str(v1_share), "--ema", "0.999"]
        if pool:
            cmd += ["--pool-dir", pool, "--pool-workers", "0"]
        t0 = time.time()
        subprocess.run(cmd, cwd=ROOT, check=True, stdout=subprocess.DEVNULL,
                       env={**os.environ, "OMP_NUM_THREADS": str(threads)})
        wall = time.time() - t0
        rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    tr = [r for r in rows if r["kind"] == "train" and r["step"] > skip]
    a, b = tr[0], tr[-1]
    rate = (b["pairs_seen"] - a["pairs_seen"]) / (b["time"] - a["time"]) * 3600.0
    return {"n": n, "procs": procs, "threads": threads, "pairs_per_hour": rate,
            "s_per_step": (b["time"] - a["time"]) / (b["step"] - a["step"]), "wall_s": wall}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--init", required=True)
    p.add_argument("--pool-dir", default=None)
    p.add_argument("--n", default="800", help="comma list of N")
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--skip", type=int, default=5)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--cores", type=int, default=2, help="T of the one-process configuration "
                   "and P of the other")
    p.add_argument("--v1-share", type=float, default=0.5)
    a = p.parse_args(argv)
    res = []
    for n in [int(v) for v in a.n.split(",")]:
        for procs, threads in ((1, a.cores), (a.cores, 1)):
            r = run(a.init, n, a.steps, a.batch, procs, threads, a.pool_dir, a.skip, a.v1_share)
            print(f"N {n}, {procs} process(es) x {threads} thread(s): "
                  f"{r['pairs_per_hour']:.0f} pairs/h", file=sys.stderr, flush=True)
            res.append(r)
    print(f"Training throughput, batch {a.batch}, steps {a.skip + 1}-{a.steps} of each run "
          f"(`python benchmarks/train_procs.py {' '.join(argv or sys.argv[1:])}`)\n")
    print("| N | processes x threads | pairs / h | s / step | ratio to 1 process |")
    print("|---|---|---|---|---|")
    for i in range(0, len(res), 2):
        one, many = res[i], res[i + 1]
        for r in (one, many):
            print(f"| {r['n']} | {r['procs']} x {r['threads']} | {r['pairs_per_hour']:.0f} | "
                  f"{r['s_per_step']:.2f} | {r['pairs_per_hour'] / one['pairs_per_hour']:.2f} |")
    print("\n```json\n" + json.dumps(res) + "\n```")


if __name__ == "__main__":
    main()
