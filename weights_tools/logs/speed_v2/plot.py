"""Side-by-side curves of the fp32 and bf16 training runs of this folder (issue 9).

    python weights_tools/logs/speed_v2/plot.py      # reads fp32/log.jsonl, bf16/log.jsonl
"""
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

HERE = Path(__file__).resolve().parent
runs = {name: [json.loads(line) for line in (HERE / name / "log.jsonl").read_text().splitlines()
               if line.strip()] for name in ("fp32", "bf16")}
fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
for name, rows in runs.items():
    tr = [r for r in rows if r["kind"] == "train"]
    va = [r for r in rows if r["kind"] == "val"]
    ax[0].plot([r["step"] for r in tr], [r["cls"] for r in tr], label=f"{name} classification")
    ax[1].plot([r["step"] for r in tr], [r["ess"] for r in tr], label=f"{name} essential")
    if va:
        ax[2].plot([r["step"] for r in va], [r["mAP20"] for r in va], marker="o",
                   label=f"{name} val mAP20")
for a, title in zip(ax, ("classification loss", "essential loss", "validation")):
    a.set_xlabel("iteration")
    a.set_title(title)
    a.legend()
fig.suptitle("B = 8, N = 500, seed 0, same data: float32 vs bfloat16 autocast (eager)")
fig.tight_layout()
out = HERE / "curves_fp32_vs_bf16.png"
fig.savefig(out, dpi=90)
print(out, file=sys.stderr)
