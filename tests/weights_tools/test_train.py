"""weights_tools.train: steps, resume (single file, parts, other settings), validation, the
weight average, --init, and --procs (several processes: slow)."""

import argparse
import json

import numpy as np
import pytest
import torch

from bclfilter.model import BCLNet, BCLNetConfig
from weights_tools.loss import BCLNetLoss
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
        rows = [json.loads(x) for x in (d / "log.jsonl").read_text().splitlines()]
        return [r["loss"] for r in rows if r["kind"] == "train"]
    a, b = losses(full), losses(part)
    assert len(a) == len(b) == 3
    assert np.allclose(a, b, rtol=1e-5, atol=1e-6)
    fa = torch.load(full / "last.pt", weights_only=True)["model"]
    fb = torch.load(part / "last.pt", weights_only=True)["model"]
    assert all(torch.allclose(fa[k].float(), fb[k].float(), atol=1e-5) for k in fa)


@pytest.mark.parametrize("weight", [0.5, 3.0])
def test_essential_weight_reaches_the_logged_loss(tmp_path, weight):
    out = tmp_path / "w"
    res = train(build_parser().parse_args(SMALL + [
        "--out", str(out), "--iters", "2", "--val-every", "0", "--essential-start", "0",
        "--essential-weight", str(weight)]))
    assert res["loss"]["essential_weight"] == weight
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    for r in (r for r in rows if r["kind"] == "train"):
        assert r["ess"] > 0
        assert r["loss"] == pytest.approx(r["cls"] + weight * r["ess"], rel=1e-5)


def test_validation_writes_best_and_curves(tmp_path):
    out = tmp_path / "v"
    train(build_parser().parse_args(SMALL + ["--out", str(out), "--iters", "2",
                                             "--val-every", "2"]))
    best = torch.load(out / "best.pt", weights_only=True)
    assert best["step"] == 2 and "mAP5" in best["val"]
    assert (out / "curves.png").stat().st_size > 1000


# ----------------------------------------------------------------------------- data v2


def _v2_args(pool_dir, out, extra=()):
    return build_parser().parse_args(
        SMALL + ["--data", "v2", "--pool-dir", str(pool_dir), "--pool-variant", "tiny",
                 "--pool-seed", "5", "--n-range", "48", "96", "--rendered-share", "0.5",
                 "--val-every", "0", "--pool-refresh", "2", "--threads", "1",
                 "--out", str(out), *extra])


def test_v2_resume_is_exact(tmp_path):
    """N steps, stop, --resume, M more steps == N + M steps straight: the parameters match
    bitwise (one thread), and the loss curve and pool size too."""
    from weights_tools.data.pool import fill_pool

    pool = tmp_path / "pool"
    fill_pool(pool, 2, seed=5, variant="tiny", shard_size=2)
    full, part = tmp_path / "full", tmp_path / "part"
    threads = torch.get_num_threads()
    try:
        torch.manual_seed(0)
        train(_v2_args(pool, full, ["--iters", "4"]))
        torch.manual_seed(1)  # the resumed run must not depend on the process's torch state
        res = train(_v2_args(pool, part, ["--iters", "4", "--stop-after", "2"]))
        assert res["stopped_early"] and res["step"] == 2
        ck = torch.load(part / "last.pt", weights_only=True)
        assert ck["step"] == 2 and ck["pool_size"] == 2
        torch.manual_seed(2)
        res = train(_v2_args(pool, part, ["--iters", "4", "--resume", str(part / "last.pt")]))
        assert res["step"] == 4
    finally:
        torch.set_num_threads(threads)
    logs = [[json.loads(x) for x in (d / "log.jsonl").read_text().splitlines()]
            for d in (full, part)]
    assert [r for r in logs[1] if r["kind"] == "resume"] == \
        [{"kind": "resume", "step": 2, "time": pytest.approx(ck["args"]["_elapsed"]),
          "changed": {}, "threads": 1}]   # same settings: the log says the resume changed nothing
    rows = [[r for r in rr if r["kind"] == "train"] for rr in logs]
    assert [r["loss"] for r in rows[0]] == [r["loss"] for r in rows[1]]
    assert [r["n"] for r in rows[0]] == [r["n"] for r in rows[1]]
    assert len({r["n"] for r in rows[0]}) > 1  # N changes from batch to batch
    assert all(r["pool_size"] == 2 for r in rows[0])
    assert rows[0][-1]["pairs_seen"] == 8 and rows[0][-1]["pairs_per_hour"] > 0
    fa = torch.load(full / "last.pt", weights_only=True)
    fb = torch.load(part / "last.pt", weights_only=True)
    assert all(torch.equal(fa["model"][k], fb["model"][k]) for k in fa["model"])
    assert fa["numpy_rng"] == fb["numpy_rng"]


def test_resume_with_other_settings_logs_what_changed(tmp_path):
    from weights_tools.data.pool import fill_pool

    pool = tmp_path / "pool"
    fill_pool(pool, 2, seed=5, variant="tiny", shard_size=2)
    out = tmp_path / "run"
    threads = torch.get_num_threads()
    try:
        train(_v2_args(pool, out, ["--iters", "3", "--stop-after", "1"]))
        train(_v2_args(pool, out, ["--iters", "3", "--stop-after", "2", "--n-range", "32", "64",
                                   "--resume", str(out / "last.pt"), "--ckpt-every", "7"]))
    finally:
        torch.set_num_threads(threads)
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    resumes = [r for r in rows if r["kind"] == "resume"]
    # the new N range is a change of what is trained; the checkpoint interval is not
    assert len(resumes) == 1 and resumes[0]["step"] == 1
    assert resumes[0]["changed"] == {"n_range": [[48, 96], [32, 64]]}
    assert 32 <= [r for r in rows if r["kind"] == "train"][-1]["n"] <= 64


def test_v2_validates_on_suites_and_selects_by_their_mean(tmp_path):
    out = tmp_path / "v"
    train(build_parser().parse_args(
        SMALL + ["--data", "v2", "--n-range", "48", "64", "--out", str(out), "--iters", "2",
                 "--val-every", "2", "--val", "synthetic-tiny:2,synthetic-tiny:3,no-such-suite"]))
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    val = [r for r in rows if r["kind"] == "val"][-1]
    assert "no-such-suite/mAP5" not in val  # missing suites are skipped
    parts = [val["synthetic-tiny:2/mAP5"], val["synthetic-tiny:3/mAP5"]]
    assert val["mAP5"] == pytest.approx(np.mean(parts))
    best = torch.load(out / "best.pt", weights_only=True)
    assert best["val"]["mAP5"] == pytest.approx(val["mAP5"])


def test_a_non_finite_gradient_skips_the_update_and_training_goes_on(tmp_path, monkeypatch):
    import weights_tools.train as T

    class PoisonAtStep2(BCLNetLoss):
        """A finite loss whose gradient is NaN at step 2 (sqrt at 0 times 0)."""

        def __call__(self, out, ys, virt, step):
            loss, parts = super().__call__(out, ys, virt, step)
            if step == 1:  # the second iteration (steps count from 0 here)
                loss = loss + torch.sqrt(out.E_hat.flatten()[:1] * 0).sum()
            return loss, parts

    monkeypatch.setattr(T, "BCLNetLoss", PoisonAtStep2)
    out = tmp_path / "run"
    res = train(build_parser().parse_args(SMALL + ["--out", str(out), "--iters", "3",
                                                   "--val-every", "0"]))
    assert res["step"] == 3
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert [r for r in rows if r["kind"] == "skipped"] == \
        [{"kind": "skipped", "step": 2, "reason": "non-finite gradient"}]
    model = torch.load(out / "last.pt", weights_only=True)["model"]
    assert all(torch.isfinite(v).all() for v in model.values() if v.is_floating_point())
    assert np.isfinite([r["loss"] for r in rows if r["kind"] == "train" and r["step"] == 3])


def test_resume_changes_compares_settings_a_checkpoint_predates_with_their_default():
    from weights_tools.train import resume_changes

    saved = {"n_range": [256, 2000], "iters": 10}     # written before --v1-share existed
    now = argparse.Namespace(n_range=(256, 2000), iters=10, v1_share=0.25, threads=2)
    defaults = vars(build_parser().parse_args([]))
    assert resume_changes(saved, now, defaults) == {"v1_share": [0.0, 0.25]}
    now.v1_share = 0.0                                  # the default: the run did just that
    assert resume_changes(saved, now, defaults) == {}
    now.v1_share = 0.25
    assert resume_changes(saved, now) == {}             # without defaults: not compared


def test_ema_averages_every_floating_entry_resumes_exactly_and_is_what_validation_saves(tmp_path):
    from weights_tools.export_weights import export

    d = 0.25
    args = SMALL + ["--iters", "1", "--val-every", "1", "--ema", str(d)]
    out = tmp_path / "one"
    train(build_parser().parse_args(args + ["--out", str(out)]))
    torch.manual_seed(0)                                 # the run's initial weights (--seed 0)
    w0 = BCLNet(BCLNetConfig(clusters=8)).state_dict()
    ck = torch.load(out / "last.pt", weights_only=True)
    assert set(ck["ema"]) == {k for k, v in w0.items() if v.is_floating_point()}
    for k, v in ck["ema"].items():                       # one update: d * w0 + (1 - d) * w1
        torch.testing.assert_close(v, d * w0[k] + (1 - d) * ck["model"][k])
    best = torch.load(out / "best.pt", weights_only=True)  # validation judged the average
    for k, v in ck["ema"].items():
        assert torch.equal(best["model"][k], v)
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert [r["weights"] for r in rows if r["kind"] == "val"] == ["ema 0.25"]
    # export of the average from last.pt; without --ema a run carries none
    meta = export(out / "last.pt", tmp_path / "e.pt", use_ema=True)
    assert meta["weights"] == "ema"
    # best.pt holds the average validation judged: its export says so without --ema
    assert export(out / "best.pt", tmp_path / "b.pt")["weights"] == "ema"
    assert export(out / "last.pt", tmp_path / "m.pt")["weights"] == "model"
    plain = tmp_path / "plain"
    train(build_parser().parse_args(SMALL + ["--iters", "1", "--val-every", "0", "--out",
                                             str(plain)]))
    assert torch.load(plain / "last.pt", weights_only=True)["ema"] is None
    with pytest.raises(ValueError, match="no weight average"):
        export(plain / "last.pt", tmp_path / "x.pt", use_ema=True)
    # resume: 2 steps straight == 1 step, stop, 1 more
    full, part = tmp_path / "full", tmp_path / "part"
    base = SMALL + ["--iters", "2", "--val-every", "0", "--ema", str(d), "--threads", "1"]
    threads = torch.get_num_threads()
    try:
        train(build_parser().parse_args(base + ["--out", str(full)]))
        train(build_parser().parse_args(base + ["--out", str(part), "--stop-after", "1"]))
        train(build_parser().parse_args(base + ["--out", str(part), "--resume",
                                                str(part / "last.pt")]))
    finally:
        torch.set_num_threads(threads)
    resumes = [json.loads(x) for x in (part / "log.jsonl").read_text().splitlines()
               if '"resume"' in x]
    assert [(r["step"], r["threads"]) for r in resumes] == [(1, 1)]
    fa = torch.load(full / "last.pt", weights_only=True)
    fb = torch.load(part / "last.pt", weights_only=True)
    assert fa["step"] == fb["step"] == 2
    assert all(torch.equal(fa["ema"][k], fb["ema"][k]) for k in fa["ema"])
    with pytest.raises(ValueError, match="--ema"):
        train(build_parser().parse_args(SMALL + ["--ema", "1.0", "--out", str(tmp_path / "b")]))


# ----------------------------------------------------------------------------- --procs


@pytest.mark.slow
def test_two_processes_resume_exactly_and_keep_one_model(tmp_path):
    """--procs 2: 4 steps straight == 2 steps, stop, --resume, 2 more (bitwise: weights, weight
    average, both processes' random streams). Each checkpoint also checks that the two
    processes hold the same weights (it raises otherwise), which they only do because every
    step applies the gradient averaged over both."""
    from weights_tools.data.pool import fill_pool
    from weights_tools.train import main

    pool = tmp_path / "pool"
    fill_pool(pool, 2, seed=5, variant="tiny", shard_size=2)
    full, part = tmp_path / "full", tmp_path / "part"
    base = ["--clusters", "8", "--batch", "4", "--no-progress", "--log-every", "1",
            "--warmup", "1", "--data", "v2", "--pool-dir", str(pool), "--pool-variant", "tiny",
            "--pool-seed", "5", "--n-range", "48", "96", "--val-every", "0", "--threads", "1",
            "--procs", "2", "--iters", "4", "--ema", "0.5", "--ckpt-every", "1"]
    main(base + ["--out", str(full)])
    main(base + ["--out", str(part), "--stop-after", "2"])
    main(base + ["--out", str(part), "--resume", str(part / "last.pt")])
    fa = torch.load(full / "last.pt", weights_only=True)
    fb = torch.load(part / "last.pt", weights_only=True)
    assert fa["step"] == fb["step"] == 4
    assert all(torch.equal(fa["model"][k], fb["model"][k]) for k in fa["model"])
    assert all(torch.equal(fa["ema"][k], fb["ema"][k]) for k in fa["ema"])
    assert fa["numpy_rng_ranks"] == fb["numpy_rng_ranks"]
    assert len(set(fa["numpy_rng_ranks"])) == 2          # one stream per process
    rows = [[json.loads(x) for x in (d / "log.jsonl").read_text().splitlines()]
            for d in (full, part)]
    train_rows = [[r for r in rr if r["kind"] == "train"] for rr in rows]
    assert [r["loss"] for r in train_rows[0]] == [r["loss"] for r in train_rows[1]]
    assert train_rows[0][-1]["pairs_seen"] == 16          # --batch is the whole batch
    assert [r["changed"] for r in rows[1] if r["kind"] == "resume"] == [{}]


def test_procs_must_divide_the_batch(tmp_path):
    from weights_tools.train import ProcessGroup

    args = build_parser().parse_args(SMALL + ["--out", str(tmp_path), "--iters", "1"])
    with pytest.raises(ValueError, match="multiple of --procs 3"):
        train(args, ProcessGroup(0, 3))
    with pytest.raises(ValueError, match="at least 2"):   # SMALL's batch 2 over 2 processes
        train(args, ProcessGroup(0, 2))
    with pytest.raises(ValueError, match="--procs must be >= 1"):
        from weights_tools.train import main
        main(SMALL + ["--out", str(tmp_path), "--procs", "0"])


@pytest.mark.slow
def test_stopping_a_multi_process_run_stops_all_its_processes(tmp_path):
    """SIGTERM to the launcher (what stopping a background run does) ends its training
    processes too; they used to train on, writing into --out. Started as a shell starts a
    background job (SIGINT ignored, inherited by the processes), so that the launcher's own
    forwarding of SIGINT cannot end them: only the parent-death signal does."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "weights_tools.train", "--clusters", "8", "--batch", "4",
         "--n-range", "48", "64", "--data", "v2", "--no-progress", "--log-every", "1",
         "--val-every", "0", "--threads", "1", "--procs", "2", "--iters", "100000",
         "--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    try:
        log = out / "log.jsonl"

        def rows() -> int:
            return len(log.read_text().splitlines()) if log.is_file() else 0
        deadline = time.time() + 120
        while rows() < 3 and time.time() < deadline:   # training, a few steps in
            time.sleep(0.5)
        assert rows() >= 3, "the run did not start"
        kids = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True,
                              text=True).stdout.split()
        assert len(kids) >= 2                             # the two training processes
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        deadline = time.time() + 30
        alive = kids
        while alive and time.time() < deadline:
            time.sleep(0.5)
            alive = [k for k in kids if _running(int(k))]
        assert not alive
        n = rows()
        time.sleep(3)
        assert rows() == n                                # nothing writes into --out any more
    finally:
        if proc.poll() is None:
            proc.kill()


def _running(pid: int) -> bool:
    import os
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:   # a zombie (ended, not yet reaped) counts as ended
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_init_step_continues_the_plan_from_given_weights(tmp_path):
    """--init W --init-step S: the run starts at step S with W's weights, its lr is the plan's
    cosine at S times a fresh warm-up ramp, pairs are counted from S, the log says so."""
    import math

    from weights_tools.train import lr_lambda

    src = tmp_path / "src"
    torch.manual_seed(0)
    train(build_parser().parse_args(SMALL + ["--out", str(src), "--iters", "1",
                                             "--val-every", "0", "--seed", "5"]))
    init = src / "last.pt"
    out = tmp_path / "b"
    base = SMALL[:-1] + ["4", "--iters", "20", "--val-every", "0", "--out", str(out),
                         "--init", str(init)]        # --warmup 4
    res = train(build_parser().parse_args(base + ["--init-step", "12", "--stop-after", "13"]))
    assert res["step"] == 13
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    assert rows[0]["kind"] == "init" and rows[0]["step"] == 12 and rows[0]["init"] == str(init)
    t = [r for r in rows if r["kind"] == "train"]
    assert [r["step"] for r in t] == [13] and t[0]["pairs_seen"] == 13 * 2
    f = lr_lambda(20, 4, 0.05, start=12)
    cos = 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * (13 - 4) / 16))
    assert t[0]["lr"] == pytest.approx(1e-3 * cos * 2 / 4)     # second step of the ramp
    assert f(12) == pytest.approx((0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * 8 / 16))) / 4)
    assert f(16) == pytest.approx(0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * 12 / 16)))
    assert lr_lambda(20, 4, 0.05)(2) == pytest.approx(3 / 4)   # start 0: the plain plan
    # the weights it started from are --init's (made from another seed than this run's, so a
    # run that ignored --init would be far off; one Adam step of lr ~1e-4 moves them little).
    # Batch-norm statistics are buffers that one training forward moves a lot: not compared.
    w0 = torch.load(init, weights_only=True)["model"]
    w1 = torch.load(out / "last.pt", weights_only=True)["model"]
    params = [k for k in w0 if "running_" not in k and "num_batches" not in k]
    bad = [k for k in params if not torch.allclose(w0[k], w1[k], atol=5e-3)]
    assert not bad, bad
    with pytest.raises(ValueError, match="--init-step 3 needs --init"):
        train(build_parser().parse_args(SMALL + ["--out", str(tmp_path / "c"), "--iters", "5",
                                                 "--init-step", "3"]))


def test_real_mix_replaces_the_share_of_pairs_with_real_ones_at_the_batchs_n(tmp_path):
    from bclfilter.bench.hdf5 import PairRecord, write_pairs
    from weights_tools.train import real_mix_source

    rng0 = np.random.default_rng(0)
    recs = [PairRecord(xs=rng0.normal(size=(m, 4)), ys=np.full(m, 7.0), R=np.eye(3),
                       t=[0.0, 0.0, 2.0]) for m in (50, 300)]
    path = tmp_path / "real.hdf5"
    write_pairs(path, recs)

    def base(rng, n=None):
        n = n or 200
        return {"xs": np.zeros((4, n, 4), np.float32), "ys": np.zeros((4, n), np.float32),
                "E": np.zeros((4, 3, 3), np.float32), "sources": ["geo"] * 4}

    everything = real_mix_source(base, str(path), 1.0, 4)(np.random.default_rng(1))
    assert everything["sources"] == ["real"] * 4 and np.all(everything["ys"] == 7.0)
    # at N = 200 only the 300-match pair is big enough: no duplicated matches
    assert all(len(np.unique(x, axis=0)) == 200 for x in everything["xs"])
    assert np.allclose(everything["E"][0], [[0, -1, 0], [1, 0, 0], [0, 0, 0]])  # [t]x, unit t
    none = real_mix_source(base, str(path), 0.0, 4)(np.random.default_rng(1))
    assert none["sources"] == ["geo"] * 4 and not np.any(none["ys"])
    shares = [real_mix_source(base, str(path), 0.25, 4)(np.random.default_rng(s))["sources"]
              .count("real") for s in range(200)]
    assert 0.18 < np.mean(shares) / 4 < 0.32
    with pytest.raises(ValueError, match="real-share"):
        real_mix_source(base, str(path), 1.5, 4)


def test_real_mix_reads_a_comma_list_of_files_as_one_pool(tmp_path):
    from bclfilter.bench.hdf5 import PairRecord, write_pairs
    from weights_tools.train import real_mix_source

    for name, label in (("a", 3.0), ("b", 5.0)):
        write_pairs(tmp_path / f"{name}.hdf5",
                    [PairRecord(xs=np.random.default_rng(0).normal(size=(120, 4)),
                                ys=np.full(120, label), R=np.eye(3), t=[0.0, 0.0, 1.0])])

    def base(rng, n=None):
        return {"xs": np.zeros((4, 100, 4), np.float32), "ys": np.zeros((4, 100), np.float32),
                "E": np.zeros((4, 3, 3), np.float32)}

    draw = real_mix_source(base, f"{tmp_path / 'a.hdf5'},{tmp_path / 'b.hdf5'}", 1.0, 4)
    labels = {float(y[0]) for s in range(20) for y in draw(np.random.default_rng(s))["ys"]}
    assert labels == {3.0, 5.0}


def test_a_fast_student_learns_from_a_teacher(tmp_path):
    """--channels/--graph build the student; --teacher adds the distillation term, which the
    logged loss carries with its weight."""
    torch.manual_seed(0)
    teacher = BCLNet(BCLNetConfig(clusters=8)).eval()
    path = tmp_path / "teacher.pt"
    torch.save({"model": teacher.state_dict(), "config": teacher.config.to_dict()}, path)
    out = tmp_path / "student"
    train(build_parser().parse_args(SMALL + [
        "--out", str(out), "--iters", "2", "--val-every", "0", "--channels", "16",
        "--graph", "shared", "--teacher", str(path), "--distill-weight", "2.5",
        "--essential-start", "100"]))
    saved = torch.load(out / "last.pt", weights_only=True)
    assert saved["config"]["channels"] == 16 and saved["config"]["graph"] == "shared"
    rows = [json.loads(x) for x in (out / "log.jsonl").read_text().splitlines()]
    steps = [r for r in rows if r["kind"] == "train"]
    assert len(steps) == 2
    for r in steps:
        assert r["distill"] > 0
        assert r["loss"] == pytest.approx(r["cls"] + 2.5 * r["distill"], rel=1e-5)
