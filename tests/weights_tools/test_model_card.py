import json

import torch

from bclfilter import BCLNet, BCLNetConfig
from bclfilter.weights import state_digest
from weights_tools.evaluate_weights import summarise
from weights_tools.model_card import phases, section


def _eval_dir(out, strecha_default):
    out.mkdir()
    for suite in ("synthetic-v1", "rendered-v1"):
        (out / f"{suite}.json").write_text(json.dumps({"results": {"default": {
            "5%": {"num_pairs": 100, "mAP5": 0.5, "median_err_R": 1.0}}}}))
    (out / "strecha_gaps234_nn.json").write_text(json.dumps(
        {"default": {"mAP5": strecha_default, "median": 0.1, "errs": [0.1] * 60}}))
    (out / "summary.json").write_text(json.dumps({"rows": summarise(out)}))


def _log(path):
    rows = [{"kind": "train", "step": s, "time": 36.0 * s, "pairs_seen": 8 * s}
            for s in (10, 20, 30, 40)]
    rows.insert(2, {"kind": "resume", "step": 20, "time": 720.0, "changed": {"ema": [0, 0.999]}})
    rows.append({"kind": "val", "step": 40, "mAP5": 0.25, "f1": 0.8,
                 "rendered-v1:48/mAP5": 0.2, "images:strecha-mini/mAP5": 0.3,
                 "weights": "ema 0.999"})
    rows.append({"kind": "train", "step": 50, "time": 1800.0, "pairs_seen": 400})
    path.write_text("\n".join(json.dumps(r) for r in rows) + "\n")


def test_phases_split_at_resumes_and_measure_throughput():
    rows = [{"kind": "train", "step": 10, "time": 0.0, "pairs_seen": 80},
            {"kind": "train", "step": 20, "time": 3600.0, "pairs_seen": 160},
            {"kind": "resume", "step": 20, "changed": {"v1_share": [0.0, 0.25]}},
            {"kind": "train", "step": 30, "time": 3700.0, "pairs_seen": 240},
            {"kind": "train", "step": 40, "time": 3800.0, "pairs_seen": 320},
            {"kind": "train", "step": 50, "time": 3900.0, "pairs_seen": 400}]
    ph = phases(rows, upto=40)
    assert [(p["start"], p["end"]) for p in ph] == [(0, 20), (20, 40)]
    assert ph[0]["pairs_per_hour"] == 80.0 and ph[1]["pairs_per_hour"] == 80 * 36.0
    assert ph[1]["changed"] == {"v1_share": [0.0, 0.25]}


def test_section_takes_every_number_from_the_file_log_and_evaluations(tmp_path):
    model = BCLNet(BCLNetConfig(eight_point="conditioned"))
    state = {k: v.half() if v.is_floating_point() else v for k, v in model.state_dict().items()}
    w = tmp_path / "w.pt"
    torch.save({"model": state, "config": model.config.to_dict(),
                "meta": {"step": 40, "weights": "ema", "sha256": state_digest(state)}}, w)
    _log(tmp_path / "log.jsonl")
    _eval_dir(tmp_path / "old", 98.3)
    _eval_dir(tmp_path / "new", 100.0)
    text = section(w, tmp_path / "log.jsonl", tmp_path / "old", tmp_path / "new", "test box")
    assert f"{w.stat().st_size:,} bytes" in text and state_digest(state) in text
    assert "the weight EMA of training step 40" in text
    assert "40 iterations of batch 8, 320 training pairs" in text
    assert "0.4 h of training" in text and "800 pairs/h over the run" in text  # 320 / (1440 s)
    assert "| 20-40 | `ema` 0 -> 0.999 | 800 |" in text                      # the step-50 row
    assert "| 40 | 20.0 | 30.0 | 25.0 | 0.800 | ema 0.999 |" in text          # is past the file
    assert "| strecha_gaps234_nn default | 98.3 / 0.10 | 100.0 / 0.10 | +1.7 |" in text
    assert "shipping rule (no gated row worse): PASS" in text and "| hardware | test box |" in text
