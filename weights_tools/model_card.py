"""Write a shipped weights file's model-card section from its own records.

    python -m weights_tools.model_card bclfilter/weights/bclnet_outdoor_synth_v2.pt \
        --log weights_tools/logs/bclnet_v2_run/log.jsonl \
        --eval weights_tools/logs/bclnet_v2_run/eval/v1 \
               weights_tools/logs/bclnet_v2_run/eval/shipped_v2

Everything in the section comes from three places, so that a number in the card is a number
some command measured: the file itself (size, SHA-256, config, the step and weight average it
was exported from, ``weights_tools.export_weights``'s provenance), the run's ``log.jsonl``
(pairs seen, wall time, throughput per phase, the settings each resume changed, every
validation), and two ``weights_tools.evaluate_weights`` output directories (the previous
default and this file, measured with the same code: the side-by-side table and the rule of
issue 10). Prints markdown to stdout (``--out`` writes it to a file).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from .evaluate_weights import compare


def read_log(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def phases(rows: list[dict], upto: int) -> list[dict]:
    """The run cut at its resumes, up to step ``upto``: per phase its first and last step, the
    settings its resume changed, and its throughput (pairs per hour of wall time, measured
    between the phase's first and last ``train`` rows)."""
    out, cur = [], {"start": 0, "changed": {}, "train": []}
    for r in rows:
        if r.get("step", 0) > upto:
            break
        if r["kind"] == "resume":
            out.append(cur)
            cur = {"start": r["step"], "changed": r.get("changed", {}), "train": []}
        elif r["kind"] == "train":
            cur["train"].append(r)
    out.append(cur)
    result = []
    for ph in out:
        t = ph["train"]
        if len(t) < 2:
            continue
        hours = (t[-1]["time"] - t[0]["time"]) / 3600.0
        pairs = t[-1]["pairs_seen"] - t[0]["pairs_seen"]
        result.append({"start": ph["start"], "end": t[-1]["step"], "changed": ph["changed"],
                       "pairs_per_hour": pairs / hours if hours > 0 else float("nan")})
    return result


def section(weights: Path, log: Path, eval_old: Path, eval_new: Path,
            hardware: str) -> str:
    obj = torch.load(weights, map_location="cpu", weights_only=True)
    meta, config = obj["meta"], obj["config"]
    rows = read_log(log)
    step = int(meta["step"])
    train = [r for r in rows if r["kind"] == "train" and r["step"] <= step]
    at = train[-1]
    wall_h = at["time"] / 3600.0
    params = sum(v.numel() for v in obj["model"].values() if v.is_floating_point())
    lines = [f"## `{weights.name}`", "",
             "| | |", "|---|---|",
             f"| file | fp16 state dict + config + provenance, {weights.stat().st_size:,} bytes, "
             f"SHA-256 of the tensors `{meta['sha256']}` (checked by every load) |",
             f"| config | {', '.join(f'{k} {v}' for k, v in config.items())}; "
             f"{params:,} floating-point values |",
             f"| weights | {'the weight EMA' if meta.get('weights') == 'ema' else 'raw weights'}"
             f" of training step {step:,}"
             + (f" (averaged from {meta['averaged_from']})" if meta.get("averaged_from") else "")
             + " |",
             f"| iterations, pairs seen | {step:,} iterations of batch "
             f"{at['pairs_seen'] // max(at['step'], 1)}, {at['pairs_seen']:,} training pairs |",
             f"| wall time | {wall_h:.1f} h of training (the log's clock, summed over resumes) |",
             f"| throughput | {at['pairs_seen'] / wall_h:,.0f} pairs/h over the run |",
             f"| hardware | {hardware} |", ""]
    lines += ["Phases of the run (each resume's changed settings, throughput between its first "
              "and last logged step):", "",
              "| steps | changed at the resume | pairs/h |", "|---|---|---|"]
    for ph in phases(rows, step):
        changed = ", ".join(f"`{k}` {a} -> {b}" for k, (a, b) in ph["changed"].items()) \
            or ("-" if ph["start"] == 0 else "none (resumed as it was)")
        lines.append(f"| {ph['start']:,}-{ph['end']:,} | {changed} | "
                     f"{ph['pairs_per_hour']:,.0f} |")
    vals = [r for r in rows if r["kind"] == "val" and r["step"] <= step]
    lines += ["", "Validation (network only, mAP5 %; rendered-v1 first 48 pairs / strecha-mini "
              "640 px; `best.pt` keeps the best mean, then F):", "",
              "| step | rendered-v1:48 | strecha-mini | mean | F | weights |",
              "|---|---|---|---|---|---|"]
    for r in vals:
        lines.append(f"| {r['step']:,} | {100 * r['rendered-v1:48/mAP5']:.1f} | "
                     f"{100 * r['images:strecha-mini/mAP5']:.1f} | {100 * r['mAP5']:.1f} | "
                     f"{r['f1']:.3f} | {r.get('weights', 'raw')} |")
    text, _ = compare(eval_old, eval_new)
    lines += ["", f"Measured with `python -m weights_tools.evaluate_weights FILE --out DIR` on "
              f"this file (`{eval_new.name}`) and on the previous default (`{eval_old.name}`), "
              f"same code, one thread per process; compare with `python -m "
              f"weights_tools.evaluate_weights --compare {eval_old.name} {eval_new.name}`:", "",
              text]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m weights_tools.model_card",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("weights", type=Path)
    ap.add_argument("--log", type=Path, required=True, help="the run's log.jsonl")
    ap.add_argument("--eval", nargs=2, type=Path, required=True, metavar=("OLD", "NEW"),
                    help="evaluate_weights output directories of the previous default and "
                         "of this file")
    ap.add_argument("--hardware", default="2-core Intel Xeon (AMX-BF16, avx512_bf16), 24 GB, "
                    f"no GPU; torch {torch.__version__}; one training thread")
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    text = section(args.weights, args.log, *args.eval, args.hardware)
    if args.out:
        args.out.write_text(text)
    else:
        print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
