"""The default path on Strecha gaps 5-6 (plain NN) with and without the narrower guided runs,
one after the other in one process: mAP5, median error and ms per pair of each setting.

    OMP_NUM_THREADS=1 python weights_tools/logs/bclnet_v2_run/eval/diagnostics/narrow_ab.py \\
        WEIGHTS > narrow_ab_NAME.txt
"""
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[5]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
os.environ["BCLFILTER_WEIGHTS"] = sys.argv[1]

import bclfilter.pipeline as pipeline  # noqa: E402
import strecha_estimation as se  # noqa: E402

if __name__ == "__main__":
    print(f"weights {sys.argv[1]}; NARROW_DIVISORS off, then {pipeline.NARROW_DIVISORS}")
    for divisors in ((), pipeline.NARROW_DIVISORS):
        pipeline.NARROW_DIVISORS = divisors
        se.main(["--gaps", "5,6", "--match", "nn", "--methods", "default"])
