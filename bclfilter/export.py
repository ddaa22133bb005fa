"""Export BCLNet to ONNX or TorchScript with a dynamic number of correspondences.

    bclfilter export --format onnx --out bclnet.onnx            # the command line
    from bclfilter.export import export_model, load_exported
    export_model("bclnet.onnx", format="onnx")                  # the same from Python
    model = load_exported("bclnet.onnx")                        # onnxruntime behind it
    E, mask = bclfilter.find_essential_bcl(p1, p2, K, model=model)

The exported graph is the network up to, and not including, the weighted eight-point: its
``torch.linalg.eigh`` has no ONNX operator, and the eight-point plus the verification are a
few 9 x 9 products cheaper to run outside. So the graph ends with exactly what the eight-point
consumes:

* input ``x``: ``(B, N, 4)`` float32 correspondences ``[x1 y1 x2 y2]`` normalized by the
  intrinsics, ``B >= 1``, ``N >= 32`` (both dynamic);
* output ``kept``: ``(B, N2)`` int64 indices INTO THE INPUT of the ``N2`` points the network
  keeps (``config.kept_sizes(N)[1]``: ``floor(floor(N * ratio) * ratio)``, or more of a small
  input under a ``config.min_kept`` floor; ``BCLNetOutput.kept[1]``, best first);
* output ``weights``: ``(B, N2)`` float32 eight-point weights of those points
  (``BCLNetOutput.eight_point_weights``, summing to ~1 per pair).

:class:`ExportedBCLNet` (what :func:`load_exported` returns) runs the graph and does the rest in
torch with the model's own last step (``bclfilter.model.bclnet.eight_point_and_verify``: the
weighted eight-point on ``x[kept]`` as the config says, the residuals and scores), so it
returns the same ``BCLNetOutput`` fields the pipeline uses (``E_hat``, ``residuals``,
``scores``, ``kept``; ``logits`` is empty).

The two top-k of the pruning modules keep ``k = floor(N * ratio)`` points (at least ``min(N,
min_kept)``): computed from the input's symbolic size inside the graph (``(N * p) // q`` with
``ratio = p / q``, the floor with symbolic max / min), so one file serves every ``N`` (tests
check N = 300 and 1500 against the eager model, and N = 100 / 300 / 1500 under a floor). The
export uses the ``"reference"`` graph convolution (one k-NN top-k over the whole distance row,
no Python loops over row chunks, which would fix N); it computes the same function as the
default ``"fast"`` path from the same parameters.
"""

from __future__ import annotations

import copy
import json
import os
import warnings
from fractions import Fraction
from pathlib import Path

import torch
from torch import nn

from bclfilter.model import BCLNet, BCLNetOutput
from bclfilter.model.bclnet import eight_point_and_verify

__all__ = ["FORMATS", "INPUT_NAMES", "OUTPUT_NAMES", "ExportedBCLNet", "export_model",
           "load_exported"]

FORMATS = ("onnx", "torchscript")
PRECISIONS = ("fp32", "fp16")
INPUT_NAMES = ("x",)
OUTPUT_NAMES = ("kept", "weights")
#: Smallest ONNX opset written (TopK with a tensor K, LayerNormalization from 17).
OPSET = 18


def _ratio_fraction(ratio: float) -> tuple[int, int]:
    """``ratio`` as an exact small fraction ``p / q`` so that ``(n * p) // q == int(n * ratio)``."""
    f = Fraction(ratio).limit_denominator(1000)
    if float(f) != ratio:
        raise ValueError(f"config.ratio={ratio} is not a fraction p/q with q <= 1000; the "
                         f"exported top-k needs k = floor(N * ratio) in integer arithmetic")
    return f.numerator, f.denominator


def _kept_size(n, p: int, q: int, floor: int):
    """``BCLNetConfig.kept_sizes``'s rule, ``max((n * p) // q, min(n, floor))``, on a size
    that stays symbolic in the exported graph: Python's ``max`` / ``min`` would compare and
    bake the example's branch in. ``torch.export`` (ONNX) hands ``n`` over as a SymInt, for
    which ``torch.sym_max`` / ``sym_min`` are recorded; ``torch.jit.trace`` hands it over as
    a 0-dim tensor, for which ``torch.maximum`` / ``clamp`` are."""
    k = (n * p) // q
    if floor <= 0:
        return k
    if isinstance(n, torch.Tensor):
        return torch.maximum(k, torch.clamp(n, max=floor))
    return torch.sym_max(k, torch.sym_min(n, floor))


class _Graph(nn.Module):
    """BCLNet's forward up to the eight-point: ``x (B, N, 4) -> (kept (B, N2), weights (B,
    N2))``. Mirrors ``BCLNet.forward`` step by step (same modules, same parameters); only the
    top-k sizes are integer arithmetic on the symbolic N so that they stay dynamic."""

    def __init__(self, model: BCLNet):
        super().__init__()
        self.pruning_0, self.pruning_1 = model.pruning_0, model.pruning_1
        self.p, self.q = _ratio_fraction(model.config.ratio)
        self.floor = int(model.config.min_kept)

    def forward(self, x: torch.Tensor):
        b, n = x.shape[0], x.shape[1]
        _, w0, w1 = self.pruning_0(x.transpose(1, 2))
        n1 = _kept_size(n, self.p, self.q, self.floor)
        w1_kept, idx0 = torch.topk(w1, n1, dim=1, sorted=True)
        x1 = torch.gather(x, 1, idx0.unsqueeze(-1).expand(b, n1, 4))
        w0_kept = torch.gather(w0, 1, idx0)
        weights = torch.relu(torch.tanh(torch.stack([w0_kept, w1_kept], dim=-1)))
        feats, _, w1b = self.pruning_1(torch.cat([x1, weights], dim=-1).transpose(1, 2))
        n2 = _kept_size(n1, self.p, self.q, self.floor)
        idx1 = torch.topk(w1b, n2, dim=1, sorted=True)[1]
        feats = torch.gather(feats, 2, idx1.unsqueeze(1).expand(b, feats.shape[1], n2))
        head = self.pruning_1.predict_head(feats)
        w = torch.exp(head[:, 1]) * torch.sigmoid(head[:, 0])
        w = w / (w.sum(dim=-1, keepdim=True) + 1e-5)
        return torch.gather(idx0, 1, idx1), w


def _graph_for_export(model: BCLNet, precision: str) -> nn.Module:
    if not isinstance(model, BCLNet):
        raise TypeError(f"model must be a BCLNet, got {type(model).__name__}")
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    m = copy.deepcopy(model).float().cpu().eval().set_impl("reference")
    graph = _Graph(m).eval()
    for p in graph.parameters():
        p.requires_grad_(False)
    if precision == "fp16":
        graph = _Half(graph)
    return graph


class _Half(nn.Module):
    """fp16 parameters and compute; float32 in and out (the pipeline's types)."""

    def __init__(self, graph: _Graph):
        super().__init__()
        self.graph = graph.half()

    def forward(self, x: torch.Tensor):
        kept, w = self.graph(x.half())
        return kept, w.float()


def export_model(out: str | os.PathLike, *, format: str = "onnx", model: BCLNet | None = None,
                 precision: str = "fp32", example_n: int = 512, opset: int = OPSET) -> Path:
    """Write BCLNet (up to the eight-point) as an ONNX or TorchScript file, dynamic in B and N.

    Args:
        out: the file to write (``.onnx`` / ``.pt`` by convention).
        format: ``"onnx"`` (opset ``opset``, >= 17; ``torch.onnx.export`` with
            ``torch.export`` dynamic shapes) or ``"torchscript"`` (``torch.jit.trace`` of the
            same graph: the sizes, including the top-k ``k``, are traced from the input's
            shape, not baked in).
        model: a ``BCLNet``; default the shipped / ``$BCLFILTER_WEIGHTS`` weights.
        precision: ``"fp32"`` or ``"fp16"`` (half parameters and compute; the file still
            takes and returns float32).
        example_n: ``N`` of the example input the export traces (any ``N >= 32``).
        opset: ONNX opset (>= 17).
    Returns:
        The path written. The file's input and outputs are described in the module docstring.
    Raises:
        ValueError: unknown format / precision, an opset below 17, ``example_n < 32``.
    """
    from bclfilter.weights import load_model

    if format not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {format!r}")
    if int(opset) < 17:
        raise ValueError(f"opset must be >= 17, got {opset}")
    model = model if model is not None else load_model()
    graph = _graph_for_export(model, precision)
    n_min = model.config.min_correspondences
    meta = json.dumps({"bclfilter_export": 1, "config": model.config.to_dict(),
                       "precision": precision})
    if example_n < n_min:
        raise ValueError(f"example_n must be >= {n_min}, got {example_n}")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(2, int(example_n), 4, generator=gen) * 2 - 1   # B = 2: keeps B dynamic
    if format == "onnx":
        _export_onnx(graph, x, out, int(opset), meta)
    else:
        with torch.no_grad(), warnings.catch_warnings():
            # "Converting a tensor to a Python boolean": InstanceNorm's size check, constant
            warnings.simplefilter("ignore", torch.jit.TracerWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            warnings.simplefilter("ignore", FutureWarning)
            traced = torch.jit.trace(graph, (x,), check_trace=False)
        traced.save(str(out), _extra_files={"bclfilter.json": meta})
    return out


def _export_onnx(graph: nn.Module, x: torch.Tensor, out: Path, opset: int, meta: str) -> None:
    try:
        import onnx  # noqa: F401
        import onnxscript  # noqa: F401
    except ImportError as exc:
        raise ImportError(f"ONNX export needs the packages onnx and onnxscript (pip install "
                          f"'bclfilter[export]'): {exc}") from None
    n = torch.export.Dim("N", min=32)
    b = torch.export.Dim("B", min=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(graph, (x,), str(out), dynamo=True, opset_version=opset,
                          input_names=list(INPUT_NAMES), output_names=list(OUTPUT_NAMES),
                          dynamic_shapes={"x": {0: b, 1: n}}, verbose=False)
    import onnx

    proto = onnx.load(str(out))
    entry = proto.metadata_props.add()
    entry.key, entry.value = "bclfilter.json", meta
    onnx.save(proto, str(out))


class ExportedBCLNet:
    """An exported BCLNet file behind the interface the pipeline uses (``bclfilter.api.core``,
    ``find_essential_torch``): ``model(x (B, N, 4))`` -> ``BCLNetOutput`` (``E_hat``,
    ``residuals``, ``scores``, ``kept``, ``eight_point_weights``; ``logits`` empty; no
    gradients). The eight-point and the verification run in torch on CPU, in float64.

    Attributes:
        exported_format: ``"onnx"`` or ``"torchscript"``; path: the file; config: the
            ``BCLNetConfig`` (defaults; ``min_correspondences`` and ``inlier_threshold`` are
            what the pipeline reads).
    """

    training = False

    def __init__(self, path: str | os.PathLike):
        from bclfilter.model import BCLNetConfig

        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f"exported model not found: {self.path}")
        self._dtype_probe = torch.zeros(0, dtype=torch.float64)
        if not _is_zip(self.path):  # TorchScript files are zip archives, ONNX is protobuf
            try:
                import onnxruntime as ort
            except ImportError:
                raise ImportError("running an ONNX file needs onnxruntime (pip install "
                                  "'bclfilter[export]')") from None
            self._session = ort.InferenceSession(str(self.path),
                                                 providers=["CPUExecutionProvider"])
            names = tuple(o.name for o in self._session.get_outputs())
            if names != OUTPUT_NAMES:
                raise ValueError(f"{self.path} is not a bclfilter export: outputs {names}, "
                                 f"expected {OUTPUT_NAMES}")
            self.exported_format = "onnx"
            meta = self._session.get_modelmeta().custom_metadata_map.get("bclfilter.json")
        else:
            extra = {"bclfilter.json": ""}
            self._module = torch.jit.load(str(self.path), map_location="cpu",
                                          _extra_files=extra).eval()
            self.exported_format = "torchscript"
            meta = extra["bclfilter.json"]
        if not meta:
            raise ValueError(f"{self.path} carries no bclfilter export metadata; write it with "
                             f"bclfilter export / bclfilter.export.export_model")
        meta = json.loads(meta)
        self.config = BCLNetConfig.from_dict(meta["config"])
        self.precision = meta["precision"]

    def __repr__(self) -> str:
        return f"ExportedBCLNet({self.exported_format}: {self.path})"

    def parameters(self):
        """One empty float64 CPU tensor: tells the pipeline where and in which dtype to put
        its input (``next(model.parameters())``)."""
        return iter([self._dtype_probe])

    def named_parameters(self):
        """None: the weights live in the file (for checks that walk a module's tensors)."""
        return iter(())

    named_buffers = named_parameters

    def eval(self) -> ExportedBCLNet:
        return self

    def to(self, device=None, dtype=None) -> ExportedBCLNet:
        if device is not None and torch.device(device).type != "cpu":
            raise ValueError(f"an exported model runs on CPU here, got device={device}")
        return self

    def graph(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Run the file: ``x (B, N, 4)`` -> ``(kept (B, N2) int64, weights (B, N2) float32)``."""
        x32 = x.detach().to("cpu", torch.float32).contiguous()
        if self.exported_format == "onnx":
            kept, w = self._session.run(list(OUTPUT_NAMES), {INPUT_NAMES[0]: x32.numpy()})
            return torch.from_numpy(kept), torch.from_numpy(w)
        with torch.inference_mode():
            kept, w = self._module(x32)
        return kept, w

    def __call__(self, x: torch.Tensor) -> BCLNetOutput:
        if x.ndim != 3 or x.shape[-1] != 4:
            raise ValueError(f"expected correspondences (B, N, 4), got {tuple(x.shape)}")
        if x.shape[1] < self.config.min_correspondences:
            raise ValueError(f"BCLNet needs at least {self.config.min_correspondences} "
                             f"correspondences per pair, got N={x.shape[1]}")
        kept, w = self.graph(x)
        x64 = x.detach().to("cpu", torch.float64)
        x2 = torch.gather(x64, 1, kept.unsqueeze(-1).expand(-1, -1, 4))
        e_hat, residuals, scores, guide, e_guide = eight_point_and_verify(
            x64, x2, w.double(), self.config)
        # kept[0] (module 0's half) is not an output of the file; kept[1] stands in for it
        return BCLNetOutput(logits=[], kept=[kept, kept], E_hat=e_hat.to(x.dtype),
                            residuals=residuals.to(x.dtype),
                            scores=scores.to(x.dtype),
                            eight_point_weights=w, guide_scores=guide.to(x.dtype),
                            E_guide=e_guide.to(x.dtype))


def _is_zip(path: Path) -> bool:
    with open(path, "rb") as f:
        return f.read(2) == b"PK"


def load_exported(path: str | os.PathLike) -> ExportedBCLNet:
    """Open a file written by ``export_model`` / ``bclfilter export`` (ONNX with onnxruntime,
    or TorchScript); the result is accepted as ``model=`` by ``find_essential_bcl``,
    ``filter_matches``, ``BCLFilter`` and ``find_essential_torch``."""
    return ExportedBCLNet(path)
