"""Timings for docs/interop.md, side by side in one process.

1. The network (up to the eight-point's weights) per pair: eager BCLNet ("fast" path),
   eager "reference" path (what the export traces), the TorchScript file and the ONNX file
   (onnxruntime, CPU), at each N, B = 1.
2. find_essential_torch on a batch of B pairs vs find_essential_bcl pair by pair (numpy API),
   network only and with USAC_MAGSAC.

    nice -n 5 python benchmarks/interop.py --ns 500 2000 --threads 1 --repeats 3

Prints markdown tables; the export itself is timed too. Needs the export extra (onnx,
onnxruntime, onnxscript).
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import sys
import tempfile
import time

import numpy as np
import torch


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ns", type=int, nargs="+", default=[500, 2000])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--onnx", help="an existing export to time (default: export now)")
    ap.add_argument("--torchscript", help="an existing export to time (default: export now)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    os.environ.setdefault("ORT_NUM_THREADS", str(args.threads))

    import onnxruntime as ort

    import bclfilter
    from bclfilter.bench.synthetic import SyntheticConfig, generate_pairs
    from bclfilter.export import export_model, load_exported

    model = bclfilter.load_model()
    ref = copy.deepcopy(model).set_impl("reference")
    tmp = tempfile.mkdtemp()
    t0 = time.perf_counter()
    ts_path = args.torchscript or export_model(os.path.join(tmp, "m.pt"), format="torchscript",
                                               model=model)
    t_ts = time.perf_counter() - t0
    t0 = time.perf_counter()
    onnx_path = args.onnx or export_model(os.path.join(tmp, "m.onnx"), format="onnx",
                                          model=model)
    t_onnx = time.perf_counter() - t0
    ts = load_exported(ts_path)
    onx = load_exported(onnx_path)
    so = ort.SessionOptions()
    so.intra_op_num_threads = so.inter_op_num_threads = args.threads
    onx._session = ort.InferenceSession(str(onnx_path), so, providers=["CPUExecutionProvider"])
    print(f"export: TorchScript {t_ts:.0f} s, ONNX {t_onnx:.0f} s (0: given files); torch "
          f"threads "
          f"{args.threads}, onnxruntime threads {args.threads}\n")
    sys.stdout.flush()
    print("| N | eager fast (ms) | eager reference (ms) | TorchScript (ms) | ONNX Runtime (ms) |")
    print("|---|---|---|---|---|")
    for n in args.ns:
        x = torch.rand(1, n, 4) * 2 - 1
        with torch.inference_mode():
            row = [_median_ms(lambda: model(x), args.repeats),
                   _median_ms(lambda: ref(x), args.repeats),
                   _median_ms(lambda: ts.graph(x), args.repeats),
                   _median_ms(lambda: onx.graph(x), args.repeats)]
        print(f"| {n} | " + " | ".join(f"{v:.0f}" for v in row) + " |", flush=True)

    print("\n| N | B | refine | find_essential_torch, one batch (ms) | find_essential_bcl, "
          "pair by pair (ms) |")
    print("|---|---|---|---|---|")
    for n in args.ns:
        pairs = generate_pairs(0, args.batch, SyntheticConfig.from_dict({"n_points": n}))
        k1 = torch.from_numpy(np.stack([p.kp1 for p in pairs]))
        k2 = torch.from_numpy(np.stack([p.kp2 for p in pairs]))
        K1 = torch.from_numpy(np.stack([p.K1 for p in pairs]))
        K2 = torch.from_numpy(np.stack([p.K2 for p in pairs]))
        for refine in (None, "magsac"):
            def torch_api():
                with torch.inference_mode():
                    bclfilter.find_essential_torch(k1, k2, K1, K2, refine=refine, model=model)

            def numpy_api():
                for p in pairs:
                    bclfilter.find_essential_bcl(p.kp1, p.kp2, p.K1, cameraMatrix2=p.K2,
                                                 refine=refine, model=model)
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                a = _median_ms(torch_api, args.repeats)
                b = _median_ms(numpy_api, args.repeats)
            print(f"| {n} | {args.batch} | {refine or 'none'} | {a:.0f} | {b:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
