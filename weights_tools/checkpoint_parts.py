"""A training checkpoint kept in the repository as parts under its 15 MB file limit.

``last.pt`` of the v2 run (model, weight average, Adam's two moments, RNG: about 76 MB) is
over the limit, and a checkpoint kept beside the repository is lost with the machine (it
was, once). So the run's resumable state is committed as byte slices of ``last.pt`` with a
manifest of their SHA-256 sums; ``python -m weights_tools.train --resume MANIFEST`` joins and
checks them (:func:`load_checkpoint`), so the resume is as exact as one from ``last.pt``.

    python -m weights_tools.checkpoint_parts split runs/v2/last.pt DIR   # DIR/last.pt.parts.json
    python -m weights_tools.checkpoint_parts join DIR/last.pt.parts.json runs/v2/last.pt

Plain byte slices, not a format of their own: ``cat DIR/last.pt.part* > last.pt`` gives the
file back too. (Git LFS would need a server; compression gains nothing on float tensors.)
"""
from __future__ import annotations

import argparse
import hashlib
import io
import json
from pathlib import Path

MANIFEST_SUFFIX = ".parts.json"
#: bytes per part: under the repository's 15 MB (15,000,000-byte) file limit
PART_BYTES = 14_000_000


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def split(path: str | Path, out_dir: str | Path, part_bytes: int = PART_BYTES) -> Path:
    """Write ``path`` as ``out_dir/NAME.partNN`` slices and ``out_dir/NAME.parts.json``.

    Parts of an earlier split of the same name that the new one does not use are removed, so
    the folder holds one checkpoint. Returns the manifest's path.
    """
    path, out_dir = Path(path), Path(out_dir)
    if part_bytes < 1:
        raise ValueError(f"part_bytes must be >= 1, got {part_bytes}")
    data = path.read_bytes()
    out_dir.mkdir(parents=True, exist_ok=True)
    parts = []
    for i, lo in enumerate(range(0, max(len(data), 1), part_bytes)):
        chunk = data[lo:lo + part_bytes]
        name = f"{path.name}.part{i:02d}"
        (out_dir / name).write_bytes(chunk)
        parts.append({"file": name, "bytes": len(chunk), "sha256": _sha256(chunk)})
    used = {p["file"] for p in parts}
    for old in out_dir.glob(f"{path.name}.part[0-9]*"):
        if old.name not in used:
            old.unlink()
    manifest = out_dir / f"{path.name}{MANIFEST_SUFFIX}"
    manifest.write_text(json.dumps({"file": path.name, "bytes": len(data),
                                    "sha256": _sha256(data), "parts": parts}, indent=1) + "\n")
    return manifest


def join_bytes(manifest: str | Path) -> bytes:
    """The checkpoint's bytes from its manifest's parts, every sum checked.

    Raises ``ValueError`` naming the part that is missing, short or altered."""
    manifest = Path(manifest)
    try:
        meta = json.loads(manifest.read_text())
        parts = meta["parts"]
    except (OSError, ValueError, KeyError) as exc:
        raise ValueError(f"{manifest}: not a checkpoint-parts manifest ({exc})") from exc
    chunks = []
    for p in parts:
        f = manifest.parent / p["file"]
        if not f.is_file():
            raise ValueError(f"{manifest}: part {p['file']} is missing (expected next to it)")
        chunk = f.read_bytes()
        if len(chunk) != p["bytes"] or _sha256(chunk) != p["sha256"]:
            raise ValueError(f"{manifest}: part {p['file']} is {len(chunk)} bytes with another "
                             f"SHA-256 than recorded ({p['bytes']} bytes, {p['sha256'][:12]}…)")
        chunks.append(chunk)
    data = b"".join(chunks)
    if len(data) != meta["bytes"] or _sha256(data) != meta["sha256"]:
        raise ValueError(f"{manifest}: the joined parts do not give the recorded file "
                         f"({len(data)} bytes vs {meta['bytes']})")
    return data


def join(manifest: str | Path, dest: str | Path) -> Path:
    """Write the checkpoint back to ``dest`` (checked as :func:`join_bytes`)."""
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_bytes(join_bytes(manifest))
    return dest


def load_checkpoint(path: str | Path):
    """``torch.load`` of a checkpoint file, or of the parts behind a ``*.parts.json``."""
    import torch
    path = Path(path)
    src = io.BytesIO(join_bytes(path)) if path.name.endswith(MANIFEST_SUFFIX) else path
    return torch.load(src, map_location="cpu", weights_only=True)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m weights_tools.checkpoint_parts",
                                description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("split", help="FILE -> DIR/FILE.partNN + DIR/FILE.parts.json")
    s.add_argument("file", type=Path)
    s.add_argument("out_dir", type=Path)
    s.add_argument("--part-bytes", type=int, default=PART_BYTES)
    j = sub.add_parser("join", help="MANIFEST -> DEST, every SHA-256 checked")
    j.add_argument("manifest", type=Path)
    j.add_argument("dest", type=Path)
    a = p.parse_args(argv)
    if a.cmd == "split":
        print(split(a.file, a.out_dir, a.part_bytes))
    else:
        print(join(a.manifest, a.dest))


if __name__ == "__main__":
    main()
