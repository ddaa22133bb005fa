import json

import numpy as np
import torch

from bclfilter.loss import BCLNetLoss
from bclfilter.model import BCLNet, BCLNetConfig
from weights_tools.train import build_parser, synthetic_source, to_tensors, train

SMALL = ["--clusters", "8", "--batch", "2", "--n", "64", "--val-pairs", "2", "--val-n", "64",
         "--no-progress", "--log-every", "1", "--warmup", "1"]


def test_one_step_reduces_the_loss_on_a_fixed_batch():
    torch.manual_seed(0)
    model = BCLNet(BCLNetConfig(clusters=8)).train()
    xs, ys, virt = to_tensors(synthetic_source(128, 4)(np.random.default_rng(0)), "cpu")
    loss_fn = BCLNetLoss(essential_start=0)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    losses = []
    for _ in range(3):
        loss, _ = loss_fn(model(xs), ys, virt, step=0)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert losses[-1] < losses[0]


def test_time_limit_then_resume_matches_uninterrupted(tmp_path):
    full, part = tmp_path / "full", tmp_path / "part"
    args = SMALL + ["--iters", "3", "--val-every", "0"]
    torch.manual_seed(0)
    train(build_parser().parse_args(args + ["--out", str(full)]))
    torch.manual_seed(0)
    res = train(build_parser().parse_args(args + ["--out", str(part), "--time-limit", "0"]))
    assert res["stopped_early"] and res["step"] == 1
    res = train(build_parser().parse_args(args + ["--out", str(part), "--resume",
                                                  str(part / "last.pt")]))
    assert res["step"] == 3

    def losses(d):
        return [json.loads(x)["loss"] for x in (d / "log.jsonl").read_text().splitlines()]
    a, b = losses(full), losses(part)
    assert len(a) == len(b) == 3
    assert np.allclose(a, b, rtol=1e-5, atol=1e-6)
    fa = torch.load(full / "last.pt", weights_only=True)["model"]
    fb = torch.load(part / "last.pt", weights_only=True)["model"]
    assert all(torch.allclose(fa[k].float(), fb[k].float(), atol=1e-5) for k in fa)


def test_validation_writes_best_and_curves(tmp_path):
    out = tmp_path / "v"
    train(build_parser().parse_args(SMALL + ["--out", str(out), "--iters", "2",
                                             "--val-every", "2"]))
    best = torch.load(out / "best.pt", weights_only=True)
    assert best["step"] == 2 and "mAP5" in best["val"]
    assert (out / "curves.png").stat().st_size > 1000
