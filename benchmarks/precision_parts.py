"""Per-part bfloat16 (a part whose guard fails stays float32):
which blocks of the shipped model could run under bfloat16 autocast with the accuracy guard
(kept sets of both pruning modules agree with float32 on >= 98 % of points) holding, and
what each saves; plus the float32 noise floor of the same agreement (1 vs 2 threads, float64,
the reference implementation).

    python benchmarks/precision_parts.py     # 1 thread; 16 pairs of synthetic-v1 and rendered-v1

Each variant wraps the named modules' forward in ``torch.autocast("cpu", torch.bfloat16)``
(outputs cast back to float32); the rest of the network stays float32. Times: median-free
means of 6 forwards at N = 2000, each variant next to a float32 run made right after it.
"""

from __future__ import annotations

import time
import warnings

import numpy as np
import torch

from bclfilter.bench.suites import load_suite
from bclfilter.model.bcma import BCMA
from bclfilter.model.bcr import BCR
from bclfilter.model.order_aware import OrderAwareBranch
from bclfilter.weights import load_model

SUITES = ("synthetic-v1", "rendered-v1")
VARIANTS = [("bcma",), ("oa",), ("bcr",), ("enc",), ("bcma", "oa"), ("oa", "enc"), ("p0",),
            ("p1",)]


def _to_float(o):
    if isinstance(o, torch.Tensor):
        return o.float() if o.dtype == torch.bfloat16 else o
    if isinstance(o, (tuple, list)):
        return type(o)(_to_float(v) for v in o)
    return o


def _wrap_bf16(mod: torch.nn.Module) -> None:
    inner = mod.forward

    def forward(*a, **k):
        with torch.autocast("cpu", dtype=torch.bfloat16):
            return _to_float(inner(*a, **k))
    mod.forward = forward


def _parts(model, parts) -> list[torch.nn.Module]:
    """Modules of ``model`` named by ``parts``: bcma, oa (Order-Aware), bcr, enc (the encoder
    ResNet blocks), p0 / p1 (a whole pruning module)."""
    out = []
    for name, m in model.named_modules():
        if (("bcma" in parts and isinstance(m, BCMA))
                or ("oa" in parts and isinstance(m, OrderAwareBranch))
                or ("bcr" in parts and isinstance(m, BCR))
                or ("enc" in parts and name.endswith("encoder"))
                or ("p0" in parts and name == "pruning_0")
                or ("p1" in parts and name == "pruning_1")):
            out.append(m)
    return out


def _run(model, suites, threads=1, dtype=torch.float32):
    torch.set_num_threads(threads)
    with torch.no_grad():
        return {s: [model(torch.as_tensor(x, dtype=dtype)[None]) for x in xs]
                for s, xs in suites.items()}


def _agree(a, b) -> str:
    out = []
    for s in a:
        r = [[], []]
        for x, y in zip(a[s], b[s]):
            for i in (0, 1):
                ka, kb = set(x.kept[i][0].tolist()), set(y.kept[i][0].tolist())
                r[i].append(len(ka & kb) / len(ka))
        out.append(f"{s}: {np.mean(r[0]):.4f} / {np.mean(r[1]):.4f} "
                   f"(min {np.min(r[0]):.3f} / {np.min(r[1]):.3f})")
    return "  ".join(out)


def _ms(model, x, n=6) -> float:
    with torch.no_grad():
        model(x)
        t0 = time.perf_counter()
        for _ in range(n):
            model(x)
    return (time.perf_counter() - t0) / n * 1e3


def main() -> None:
    warnings.simplefilter("ignore")
    torch.set_num_threads(1)
    suites = {s: [p.xs for p in load_suite(s, limit=16)] for s in SUITES}
    base = load_model(precision="fp32").eval()
    ref = _run(base, suites)
    x = torch.as_tensor(suites["rendered-v1"][0], dtype=torch.float32)[None]
    print("kept-set agreement with float32, module 0 / module 1 (guard: >= 0.98 both)")
    for parts in VARIANTS:
        model = load_model(precision="fp32").eval()
        mods = _parts(model, parts)
        for m in mods:
            _wrap_bf16(m)
        t, t0 = _ms(model, x), _ms(base, x)
        print(f"bf16 in {'+'.join(parts):8s} ({len(mods)} modules): "
              f"{_agree(ref, _run(model, suites))}  | {t:.0f} ms vs fp32 {t0:.0f} ms "
              f"(x{t0 / t:.2f})", flush=True)
    print("float32 noise floor (same agreement against the 1-thread fast float32 forward):")
    print("  2 threads:", _agree(ref, _run(base, suites, 2)))
    print("  float64:", _agree(ref, _run(load_model(precision="fp32").eval().double(), suites,
                                         1, torch.float64)))
    print("  reference implementation:",
          _agree(ref, _run(load_model(precision="fp32").eval().set_impl("reference"), suites)))


if __name__ == "__main__":
    main()
