"""Why tests/model/test_faithfulness.py replays float64 k-NN graphs, and what its tolerances
still catch: prints, for the official-layout random checkpoint and its official vectors,

* stage by stage (teacher forced), the max |logit - official| with our float32 k-NN graphs,
  with the graphs of a float64 run replayed, and all in float64, plus 1 % weight noise in
  module 1's first BCR graph convolution under the replay;
* every point whose float32 k-NN graph differs from the float64 one (graph call, point,
  the first two neighbours that differ);
* end to end (own top-k and k-NN), per path, the worst share of module 1's sorted logits
  within 1e-3 and the worst median difference, for the checkpoint and with 1 % weight noise.

    python benchmarks/faithfulness_near_ties.py --reference ../shared/reference
"""
import argparse
import copy
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "model"))
import test_faithfulness as tf  # noqa: E402  (the test's own teacher forcing and replay)

from bclfilter.model import BCLNet, BCLNetConfig, from_official  # noqa: E402

NOISY = ("pruning_1.stage_a.bcr.weight.local.group_conv.weight",
         "pruning_0.stage_a.bcr.weight.local.group_conv.weight")


def noisy(model, name, seed=0):
    bad = copy.deepcopy(model)
    w = dict(bad.named_parameters())[name]
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        w.add_(torch.randn(w.shape, generator=g) * w.std() * 0.01)
    return bad


def end_to_end(model, case, impl):
    with torch.no_grad():
        out = model.set_impl(impl)(case["x"][None])
    model.set_impl("reference")
    ds = [(a[0].sort().values - b.sort().values).abs()
          for a, b in zip(out.logits[2:], case["logits"][2:])]
    return (min((d <= 1e-3).float().mean().item() for d in ds),
            max(d.median().item() for d in ds))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reference", type=Path, required=True)
    a = p.parse_args()
    ck = torch.load(a.reference / "official_layout_random_checkpoint.pth", map_location="cpu",
                    weights_only=True)
    model = BCLNet(BCLNetConfig(clusters=150), impl="reference")
    model.load_state_dict(from_official(model, ck["state_dict"]), strict=True)
    model.eval()
    cases = torch.load(a.reference / "official_forward_vectors.pt", weights_only=True)["cases"]
    fmt = lambda ls, c: " ".join(f"{(x.double() - y.double()).abs().max().item():.1e}"  # noqa
                                 for x, y in zip(ls, c["logits"]))
    for n in (1000, 2000):
        c, x = cases[n], cases[n]["x"][None]
        with torch.no_grad():
            with tf._knn_graphs() as g32:
                plain, _ = tf._teacher_forced(model, x, c["logits"])
            g64 = tf._float64_graphs(model, x, c["logits"])
            with tf._knn_graphs(replay=g64):
                rep, _ = tf._teacher_forced(model, x, c["logits"])
            with tf._knn_graphs(replay=g64):
                bad, _ = tf._teacher_forced(noisy(model, NOISY[0]), x, c["logits"])
            l64, _ = tf._teacher_forced(copy.deepcopy(model).double(), x.double(),
                                        [t.double() for t in c["logits"]])
        print(f"N={n} teacher forced, max |diff| per output (w0 w1 w0' w1' m):")
        print(f"  float32 graphs        {fmt(plain, c)}")
        print(f"  float64 graphs        {fmt(rep, c)}")
        print(f"  all float64           {fmt(l64, c)}")
        print(f"  1% noise, f64 graphs  {fmt(bad, c)}")
        for gi, (i32, i64) in enumerate(zip(g32, g64)):   # graphs in call order
            rows = (i32 != i64).any(-1)[0].nonzero().flatten().tolist()
            for pt in rows:
                j = int((i32[0, pt] != i64[0, pt]).nonzero()[0])
                print(f"  graph {gi}: point {pt}, from rank {j}: float32 "
                      f"{i32[0, pt, j:j + 2].tolist()}, float64 {i64[0, pt, j:j + 2].tolist()}")
        for impl in ("reference", "fast"):
            s, m = end_to_end(model, c, impl)
            print(f"  end to end {impl:9s} share within 1e-3 {s:.3f}, median {m:.1e}")
        for name in NOISY:
            s, m = end_to_end(noisy(model, name), c, "fast")
            print(f"  end to end fast, 1% noise in {name.split('.')[0]}: {s:.3f}, {m:.1e}")


if __name__ == "__main__":
    main()
