import json

import pytest
import torch

from weights_tools.checkpoint_parts import join, join_bytes, load_checkpoint, main, split


def _ckpt(tmp_path):
    path = tmp_path / "last.pt"
    torch.save({"model": {"w": torch.arange(10_000, dtype=torch.float32)}, "step": 7}, path)
    return path


def test_split_join_gives_the_file_back_in_parts_under_the_limit(tmp_path):
    path = _ckpt(tmp_path)
    manifest = split(path, tmp_path / "parts", part_bytes=9_000)
    files = sorted((tmp_path / "parts").glob("last.pt.part[0-9]*"))
    assert len(files) == -(-path.stat().st_size // 9_000) and \
        all(f.stat().st_size <= 9_000 for f in files)
    assert join_bytes(manifest) == path.read_bytes()
    assert join(manifest, tmp_path / "back.pt").read_bytes() == path.read_bytes()
    ck = load_checkpoint(manifest)
    assert ck["step"] == 7 and torch.equal(ck["model"]["w"], torch.arange(10_000.0))
    assert load_checkpoint(path)["step"] == 7     # a plain file loads as well


def test_a_new_split_removes_parts_it_no_longer_uses(tmp_path):
    path = _ckpt(tmp_path)
    split(path, tmp_path / "parts", part_bytes=5_000)
    manifest = split(path, tmp_path / "parts", part_bytes=30_000)
    assert sorted(f.name for f in (tmp_path / "parts").glob("last.pt.part[0-9]*")) == \
        [p["file"] for p in json.loads(manifest.read_text())["parts"]]
    assert join_bytes(manifest) == path.read_bytes()


def test_an_altered_or_missing_part_is_named(tmp_path):
    manifest = split(_ckpt(tmp_path), tmp_path / "parts", part_bytes=9_000)
    p1 = tmp_path / "parts" / "last.pt.part01"
    data = bytearray(p1.read_bytes())
    data[100] ^= 1
    p1.write_bytes(bytes(data))
    with pytest.raises(ValueError, match="part last.pt.part01 is .* another SHA-256"):
        join_bytes(manifest)
    p1.unlink()
    with pytest.raises(ValueError, match="part last.pt.part01 is missing"):
        load_checkpoint(manifest)
    bad = tmp_path / "x.parts.json"
    bad.write_text("{}")
    with pytest.raises(ValueError, match="not a checkpoint-parts manifest"):
        join_bytes(bad)


def test_command_line_split_and_join(tmp_path, capsys):
    path = _ckpt(tmp_path)
    main(["split", str(path), str(tmp_path / "p"), "--part-bytes", "20000"])
    manifest = capsys.readouterr().out.strip()
    assert manifest.endswith("last.pt.parts.json")
    main(["join", manifest, str(tmp_path / "j.pt")])
    assert (tmp_path / "j.pt").read_bytes() == path.read_bytes()
