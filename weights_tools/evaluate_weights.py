"""Measure one weights file on every suite the v2 weights' targets judge, and compare two files.

    python -m weights_tools.evaluate_weights v1 --out runs/eval/v1          # or a path
    python -m weights_tools.evaluate_weights runs/v2/best_fp16.pt --out runs/eval/v2
    python -m weights_tools.evaluate_weights --compare runs/eval/v1 runs/eval/v2
    python -m weights_tools.evaluate_weights W --heldout DATA --out runs/eval/w   # + real
    python -m weights_tools.evaluate_weights --compare runs/eval/v2 runs/eval/w --rule v3

The measurement runs, each in its own process on one thread (``OMP_NUM_THREADS=1``, the
weights passed as ``--weights`` / ``$BCLFILTER_WEIGHTS``):

* ``bclfilter bench --suite synthetic-v1 --methods default`` and ``--suite rendered-v1
  --methods bcl,default`` (``bcl``: the network only), 1 px, ``--max-iters 10000``;
* ``benchmarks/strecha_estimation.py`` on the real Strecha scenes in ``benchmarks/data/strecha``
  (1024 px; validation only, never trained on): gaps 2-4 plain nearest
  neighbour and Lowe ratio 0.8 (``network``: the paper's network-only protocol, as the bench's
  ``bcl``; ``network-pipeline``: ``find_essential_bcl(refine=None)``, fallbacks scored as
  failures; ``default``, ``default-kp``), gaps 5-6 plain NN (``default``, ``default-kp``);
* with ``--heldout DATA`` (the built held-out real scenes, ``weights_tools.real_data``):
  ``bclfilter bench --suite images:DATA --gaps covisible --methods bcl,default``, plain NN
  (``heldout_nn.json``), ``--ratio 0.8`` (``heldout_ratio.json``) and DISK 2048 with mutual
  nearest neighbours (``heldout_disk.json``; the ``learned`` extra), one bucket per scene.
  The v3 rule gates the first two; the DISK rows are printed beside them.

Each writes its own file under ``--out`` (``synthetic-v1.json``, ``rendered-v1.json``,
``strecha_*.json``) and ``summary.json`` gathers ``{row: {"mAP5": .., "median": ..}}``
(``median``: the rotation error of bench rows, max(rotation, translation) of Strecha rows).
``--compare A B`` prints the rows side by side and the shipping rule: B may
replace A as the default only if no synthetic-v1 / rendered-v1 bucket of the default path and
no Strecha row of the default paths is worse (mAP5; ties allowed). Each gated row also gets a
paired test (exact McNemar on the per-pair 5-degree successes), so a worse row can be told
apart from the pair-to-pair noise of a 100-pair bucket.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _jobs(weights: str, out: Path, heldout: Path | None = None
          ) -> list[tuple[str, list[str]]]:
    """``(file stem, command)`` of each measurement (the Strecha ones get ``--json`` later)."""
    bench = [sys.executable, "-m", "bclfilter.cli", "bench", "--max-iters", "10000",
             "--threads", "1", "--weights", weights]
    strecha = [sys.executable, str(ROOT / "benchmarks" / "strecha_estimation.py")]
    real = [] if heldout is None else [
        (f"heldout_{style}", [sys.executable, "-m", "bclfilter.cli", "bench", "--threads", "1",
                              "--weights", weights, "--suite", f"images:{heldout}", "--gaps",
                              "covisible", "--methods", "bcl,default", *extra, "--json",
                              str(out / f"heldout_{style}.json")])
        for style, extra in (("nn", []), ("ratio", ["--ratio", "0.8"]),
                             ("disk", ["--features", "disk", "--matcher", "mutual",
                                       "--n-features", "2048"]))]
    return real + [
        ("synthetic-v1", bench + ["--suite", "synthetic-v1", "--methods", "default", "--json",
                                  str(out / "synthetic-v1.json")]),
        ("rendered-v1", bench + ["--suite", "rendered-v1", "--methods", "bcl,default", "--json",
                                 str(out / "rendered-v1.json")]),
        ("strecha_gaps234_nn", strecha + ["--gaps", "2,3,4", "--match", "nn", "--methods",
                                          "network,network-pipeline,default,default-kp"]),
        ("strecha_gaps234_ratio", strecha + ["--gaps", "2,3,4", "--match", "ratio", "--methods",
                                             "network,network-pipeline,default,default-kp"]),
        ("strecha_gaps56_nn", strecha + ["--gaps", "5,6", "--match", "nn", "--methods",
                                         "default,default-kp"]),
    ]


def measure(weights: str, out: Path, only: list[str] | None = None,
            heldout: Path | None = None) -> dict:
    """Run every job for ``weights`` (or only the jobs whose file stems ``only`` names, into a
    directory that holds the others' files already); returns (and writes) the summary."""
    jobs = _jobs(weights, out, heldout)
    if only is not None:
        unknown = sorted(set(only) - {stem for stem, _ in jobs})
        if unknown:
            raise ValueError(f"unknown job(s) {unknown}; expected some of "
                             f"{[stem for stem, _ in jobs]}")
        jobs = [(stem, cmd) for stem, cmd in jobs if stem in only]
    out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "BCLFILTER_WEIGHTS": weights}
    previous = {}
    if only is not None and (out / "summary.json").is_file():
        previous = json.loads((out / "summary.json").read_text())
    timings = dict(previous.get("seconds", {}))
    for stem, cmd in jobs:
        if stem.startswith("strecha"):
            cmd = cmd + ["--json", str(out / f"{stem}.json")]
        t0 = time.time()
        res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        (out / f"{stem}.log").write_text(res.stdout + res.stderr)
        if res.returncode != 0:
            raise RuntimeError(f"{stem} failed (exit {res.returncode}); see {out / stem}.log:\n"
                               f"{res.stderr[-2000:]}")
        timings[stem] = round(time.time() - t0, 1)
        print(f"{stem}: {timings[stem]} s", flush=True)
    when = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    summary = {"weights": weights, **weights_record(weights), "rows": summarise(out),
               "seconds": timings, "when": when}
    if only is not None:   # keep the record of the first run; say what was re-measured when
        summary["when"] = previous.get("when", when)
        summary["rerun"] = previous.get("rerun", []) + [{"jobs": list(only), "when": when}]
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def weights_record(weights: str) -> dict:
    """``{"file", "sha256"}`` of the weights a measurement ran with: the resolved file (a
    shipped name becomes its path) and the digest of its tensors that every load checks, so a
    summary says which bytes it measured even after a shipped name points elsewhere."""
    from bclfilter.weights import load_state_dict, resolve_weights

    path = resolve_weights(weights)
    return {"file": str(path), "sha256": load_state_dict(path)[1].get("sha256")}


def summarise(out: Path) -> dict:
    """``{row name: {"mAP5", "median"}}`` from the files a :func:`measure` wrote (a suite
    whose file is not there yet, in a directory that ``--jobs`` filled in part, has no rows)."""
    rows: dict[str, dict] = {}
    for suite in ("synthetic-v1", "rendered-v1", "heldout_nn", "heldout_ratio", "heldout_disk"):
        if not (out / f"{suite}.json").is_file():
            continue
        res = json.loads((out / f"{suite}.json").read_text())
        for method, by_bucket in res["results"].items():
            for bucket, r in by_bucket.items():
                if r.get("num_pairs", 0):
                    rows[f"{suite} {method} {bucket}"] = {
                        "mAP5": round(100 * r["mAP5"], 2), "median": r.get("median_err_R"),
                        "pairs": r["num_pairs"]}
    for f in sorted(out.glob("strecha_*.json")):
        for method, r in json.loads(f.read_text()).items():
            rows[f"{f.stem} {method}"] = {"mAP5": round(r["mAP5"], 2),
                                          "median": round(r["median"], 3),
                                          "pairs": len(r["errs"])}
    return rows


def _gated(row: str) -> bool:
    """Rows of the shipping rule: the default paths, every bucket, every Strecha row."""
    return (" default " in f"{row} " or row.endswith(" default-kp")) and not row.endswith(" all")


def pair_successes(out: Path, row: str) -> list[bool] | None:
    """Per pair of ``row``, whether its pose error is below 5 degrees (what mAP5 averages),
    from the files :func:`measure` wrote; ``None`` where they hold no per-pair record."""
    if row.startswith("strecha_"):
        stem, method = row.split(" ", 1)
        f = out / f"{stem}.json"
        errs = json.loads(f.read_text())[method]["errs"] if f.is_file() else None
        return None if errs is None else [e < 5.0 for e in errs]
    suite, method, bucket = row.split(" ", 2)
    f = out / f"{suite}.json"
    if not f.is_file():
        return None
    res = json.loads(f.read_text())
    pairs = res.get("per_pair", {}).get(method)
    if pairs is None:
        return None
    return [max(p["err_R"], p["err_t"]) < 5.0 for p in pairs
            if bucket == "all" or p["bucket"] == bucket]


def mcnemar_exact(a_ok: list[bool], b_ok: list[bool]) -> tuple[int, int, float]:
    """Paired comparison of two methods on the same pairs: ``(only A succeeds, only B
    succeeds, exact two-sided McNemar p)`` (the binomial test on the discordant pairs; scipy
    is not a dependency, and the sum is exact for the few hundred pairs of a suite)."""
    if len(a_ok) != len(b_ok):
        raise ValueError(f"paired rows differ in length: {len(a_ok)} vs {len(b_ok)}")
    only_a = sum(x and not y for x, y in zip(a_ok, b_ok))
    only_b = sum(y and not x for x, y in zip(a_ok, b_ok))
    n = only_a + only_b
    if n == 0:
        return 0, 0, 1.0
    k = min(only_a, only_b)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0 ** n
    return only_a, only_b, min(1.0, 2.0 * tail)


def compare(a: Path, b: Path, alpha: float = 0.05) -> tuple[str, bool]:
    """Markdown table ``A | B | B - A`` and whether B passes the shipping rule against A.

    Every gated row where B is worse also gets its paired test (:func:`mcnemar_exact` on the
    per-pair 5-degree successes): how many pairs only A solves, only B solves, and p. The
    rule itself stays strict (no gated row worse); the last line says whether each worse row
    is within paired noise (p >= ``alpha``). Pooled over all gated rows (their pairs are
    disjoint once the ``default-kp`` rows, which rerun the ``default`` rows' pairs, are left
    out) the same test says whether B solves significantly more pairs than A. Where the strict
    rule fails, the last line applies the noise-aware rule: every worse row within paired
    noise, no Strecha row worse (real photos), and B better pooled at p < ``alpha``. The
    returned flag is the strict rule's.
    """
    ra = json.loads((a / "summary.json").read_text())["rows"]
    rb = json.loads((b / "summary.json").read_text())["rows"]
    lines = [f"| row | {a.name} mAP5 / med | {b.name} mAP5 / med | diff | gated | paired |",
             "|---|---|---|---|---|---|"]
    ok, worse_rows, pooled_a, pooled_b, strecha_worse = True, [], [], [], False
    for row in ra:
        if row not in rb:
            continue
        x, y = ra[row], rb[row]
        d = y["mAP5"] - x["mAP5"]
        gated = _gated(row)
        worse = gated and d < -1e-9
        ok &= not worse
        paired = ""
        sa, sb = pair_successes(a, row), pair_successes(b, row)
        if gated and sa is not None and sb is not None:
            only_a, only_b, p = mcnemar_exact(sa, sb)
            paired = f"{only_a} / {only_b}, p {p:.2f}"
            if worse:
                worse_rows.append((row, p))
            if not row.endswith(" default-kp"):   # default-kp runs on the default rows' pairs
                pooled_a += sa
                pooled_b += sb
        strecha_worse |= worse and row.startswith("strecha_")
        med = lambda r: "-" if r["median"] is None else f"{r['median']:.2f}"  # noqa: E731
        lines.append(f"| {row} | {x['mAP5']:.1f} / {med(x)} | {y['mAP5']:.1f} / {med(y)} | "
                     f"{d:+.1f}{' WORSE' if worse else ''} | {'yes' if gated else ''} | "
                     f"{paired} |")
    lines.append("")
    lines.append("paired: pairs only A / only B solves within 5 deg, exact McNemar p")
    lines.append(f"shipping rule (no gated row worse): {'PASS' if ok else 'FAIL'}")
    noise = all(p >= alpha for _, p in worse_rows)
    if worse_rows:
        lines.append("worse rows: " + ", ".join(f"{r} (p {p:.2f})" for r, p in worse_rows)
                     + f"; {'all' if noise else 'not all'} within paired noise (p >= {alpha})")
    if pooled_a:
        only_a, only_b, p = mcnemar_exact(pooled_a, pooled_b)
        better = only_b > only_a and p < alpha
        lines.append(f"pooled over the gated rows ({len(pooled_a)} pairs, default-kp rows "
                     f"left out): only A {only_a}, only B {only_b}, p {p:.3f}")
        if not ok:
            noise_ok = noise and better and not strecha_worse
            lines.append(f"noise-aware rule (every worse row within paired noise, no Strecha "
                         f"row worse, B better pooled at p < {alpha}): "
                         f"{'PASS' if noise_ok else 'FAIL'}")
    return "\n".join(lines), ok


#: RULE.md of v3 (docs/weights/v3/RULE.md): (check, rows, least difference B - A).
def _v3_checks(rows_a: dict, rows_b: dict) -> list[tuple[str, bool, str]]:
    def mean(rows, suite, method):
        vals = [r["mAP5"] for k, r in rows.items()
                if k.startswith(f"{suite} {method} ") and not k.endswith(" all")]
        return sum(vals) / len(vals) if vals else float("nan")

    out = []
    d = {s: mean(rows_b, f"heldout_{s}", "bcl") - mean(rows_a, f"heldout_{s}", "bcl")
         for s in ("nn", "ratio")}
    ok1 = (d["nn"] >= 2.0 and d["ratio"] >= -1.0) or (d["ratio"] >= 2.0 and d["nn"] >= -1.0)
    out.append(("1 network only, held-out mean", ok1,
                f"NN {d['nn']:+.2f}, ratio {d['ratio']:+.2f}"))
    d2 = {s: mean(rows_b, f"heldout_{s}", "default") - mean(rows_a, f"heldout_{s}", "default")
          for s in ("nn", "ratio")}
    out.append(("2 default path, held-out mean", min(d2.values()) >= -0.5,
                f"NN {d2['nn']:+.2f}, ratio {d2['ratio']:+.2f}"))
    worst3 = [(k, rows_b[k]["mAP5"] - rows_a[k]["mAP5"]) for k in rows_a
              if k.startswith("strecha_") and k in rows_b and not k.endswith("default-kp")]
    low3 = min(worst3, key=lambda kv: kv[1]) if worst3 else ("-", 0.0)
    out.append(("3 Strecha rows", all(v >= -2.0 for _, v in worst3),
                f"worst {low3[0]} {low3[1]:+.2f}"))
    worst4 = [(k, rows_b[k]["mAP5"] - rows_a[k]["mAP5"]) for k in rows_a
              if k.split(" ")[0] in ("synthetic-v1", "rendered-v1") and " default " in f"{k} "
              and not k.endswith(" all") and k in rows_b]
    low4 = min(worst4, key=lambda kv: kv[1]) if worst4 else ("-", 0.0)
    out.append(("4 generated buckets, default", all(v >= -1.0 for _, v in worst4),
                f"worst {low4[0]} {low4[1]:+.2f}"))
    return out


def compare_v3(a: Path, b: Path) -> tuple[str, bool]:
    """The v3 rule (``docs/weights/v3/RULE.md``): each check, PASS / FAIL, and the figures;
    plus the selection metric (mean of check 1's two held-out network-only means)."""
    ra = json.loads((a / "summary.json").read_text())["rows"]
    rb = json.loads((b / "summary.json").read_text())["rows"]
    checks = _v3_checks(ra, rb)
    lines = ["| check | result | figures |", "|---|---|---|"]
    lines += [f"| {name} | {'PASS' if ok else 'FAIL'} | {fig} |" for name, ok, fig in checks]
    ok = all(c[1] for c in checks)
    lines.append(f"\nv3 rule: {'PASS' if ok else 'FAIL'}")
    return "\n".join(lines), ok


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m weights_tools.evaluate_weights",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("weights", nargs="?", help="weights file or shipped name (v1, ...)")
    ap.add_argument("--out", type=Path, help="directory for the results")
    ap.add_argument("--compare", nargs=2, type=Path, metavar=("A", "B"),
                    help="two --out directories: print them side by side and the rule")
    ap.add_argument("--heldout", type=Path, default=None,
                    help="also the held-out real scenes in this folder (heldout_* jobs)")
    ap.add_argument("--rule", choices=("v2", "v3"), default="v2",
                    help="with --compare: v2's rule (no gated row worse) or v3's RULE.md")
    ap.add_argument("--jobs", help="comma-separated job stems to (re)run into an existing "
                                   "--out, e.g. strecha_gaps234_nn,strecha_gaps234_ratio")
    args = ap.parse_args(argv)
    if args.compare:
        text, ok = compare(*args.compare)
        print(text)
        if args.rule == "v3":
            text, ok = compare_v3(*args.compare)
            print("\n" + text)
        return 0 if ok else 1
    if not args.weights or not args.out:
        ap.error("give WEIGHTS and --out (or --compare A B)")
    summary = measure(args.weights, args.out,
                      args.jobs.split(",") if args.jobs else None, heldout=args.heldout)
    for row, r in summary["rows"].items():
        print(f"{row:45s} mAP5 {r['mAP5']:6.2f}  median {r['median']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
