"""bclfilter.export: ONNX / TorchScript export on the shipped weights: dynamic N (and B), the
exported graph equal to the eager model at N = 300 and 1500, load_exported behind
find_essential_bcl, the CLI. Building the files takes minutes: every test that builds or reads
one is marked slow."""

import subprocess
import sys

import numpy as np
import pytest
import torch

import bclfilter
from bclfilter.bench.synthetic import SyntheticConfig, generate_pairs
from bclfilter.export import OUTPUT_NAMES, export_model, load_exported
from bclfilter.geometry import sampson_distance

NS = (300, 1500)


@pytest.fixture(scope="module")
def model(shipped_model):
    return shipped_model


@pytest.fixture(scope="module")
def scenes():
    return {n: generate_pairs(3, 1, SyntheticConfig.from_dict({"n_points": n,
                                                               "inlier_ratio": 0.3}))[0]
            for n in NS}


def _x(p):
    x1 = np.linalg.solve(p.K1, np.c_[p.kp1, np.ones(len(p.kp1))].T).T[:, :2]
    x2 = np.linalg.solve(p.K2, np.c_[p.kp2, np.ones(len(p.kp2))].T).T[:, :2]
    return torch.from_numpy(np.c_[x1, x2]).float()[None]


@pytest.fixture(scope="module")
def torchscript_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("export") / "bclnet.pt"
    out = subprocess.run([sys.executable, "-m", "bclfilter.cli", "export", "--format",
                          "torchscript", "--out", str(path)], capture_output=True, text=True,
                         timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    assert "written to" in out.stderr
    return path


@pytest.fixture(scope="module")
def onnx_file(tmp_path_factory, model):
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    path = tmp_path_factory.mktemp("export") / "bclnet.onnx"
    export_model(path, format="onnx", model=model)  # about a minute on 2 cores
    return path


def _check_against_eager(exported, model, scenes):
    for n, p in scenes.items():
        x = _x(p)
        with torch.inference_mode():
            ref = model(x)
        kept, w = exported.graph(torch.cat([x, x]))  # B = 2: the batch dim is dynamic too
        n2 = model.config.kept_sizes(n)[1]
        assert kept.shape == (2, n2) and w.shape == (2, n2)
        assert torch.equal(kept[0], kept[1])
        # the same points, but for a tie at the N/4 cut: float32 rounding differs (the export
        # uses the "reference" graph convolution), which may swap the last kept point
        a, b = set(kept[0].tolist()), set(ref.kept[1][0].tolist())
        assert len(a - b) <= 1 and len(b - a) <= 1
        order = {int(i): j for j, i in enumerate(ref.kept[1][0])}
        both = [j for j, i in enumerate(kept[0].tolist()) if i in b]
        w_ref = ref.eight_point_weights[0, [order[int(kept[0][j])] for j in both]]
        # exp() of the weight logit amplifies the rounding: a few per cent in L1 at most
        assert (w[0, both] - w_ref).abs().sum() / w_ref.abs().sum() < 0.05
        out = exported(x.double())
        e, e_ref = out.E_hat[0], ref.E_hat[0].double()
        if a == b:
            assert torch.allclose(e * torch.sign((e * e_ref).sum()), e_ref, atol=1e-2)
        else:   # one point swapped at a tie at the cut moves E: measured 2.3 degrees as a
            # 9-vector (cos 0.9992) at N = 1500 with a floor of 384 (384 kept, 30 % inliers)
            assert abs(float((e * e_ref).sum())) >= 0.998
        # the final masks: identical after the default refinement, ~identical network-only
        for refine in ("magsac", None):
            E0, m0, info0 = bclfilter.find_essential_bcl(p.kp1, p.kp2, p.K1, cameraMatrix2=p.K2,
                                                         refine=refine, model=model,
                                                         return_info=True)
            E1, m1, info = bclfilter.find_essential_bcl(p.kp1, p.kp2, p.K1, cameraMatrix2=p.K2,
                                                        refine=refine, model=exported,
                                                        return_info=True)
            # the same decisions as the eager model, a fallback included (whether one happens
            # on these generated pairs depends on the shipped weights, not on the export)
            assert info["fallback"] == info0["fallback"], (n, refine, info0["fallback"])
            if refine is None:  # the rounding above moves the network's E a little (0.19
                # degrees at N = 1500 with the step-31,300 v2 weights), and points at the 1 px
                # threshold flip: 34 of 1500 there (4 with the step-14,200 file, whose E had
                # fewer points near it), all 0.8-1.2 px from the eager E. So: only points near
                # the threshold may flip, and few of them.
                flipped = (m0 != m1).ravel()
                assert flipped.mean() <= 0.05, (n, flipped.sum())
                # squared Sampson distance in normalized units, then pixels via the focal
                d2 = sampson_distance(x.double(), torch.from_numpy(E0)[None])[0].numpy()
                d_px = np.sqrt(d2) * p.K1[0, 0]
                assert np.all((d_px[flipped] > 0.5) & (d_px[flipped] < 2.0)), d_px[flipped]
            else:
                np.testing.assert_array_equal(m0, m1)


@pytest.mark.slow
def test_torchscript_export_is_dynamic_in_n_and_equals_eager(torchscript_file, model, scenes):
    exported = load_exported(torchscript_file)
    assert exported.exported_format == "torchscript" and exported.config == model.config
    _check_against_eager(exported, model, scenes)


@pytest.mark.slow
def test_onnx_export_is_dynamic_in_n_and_equals_eager(onnx_file, model, scenes):
    import onnx

    proto = onnx.load(str(onnx_file))
    assert max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) >= 17
    assert [o.name for o in proto.graph.output] == list(OUTPUT_NAMES)
    dims = proto.graph.input[0].type.tensor_type.shape.dim
    assert [d.dim_param != "" for d in dims] == [True, True, False] and dims[2].dim_value == 4
    exported = load_exported(onnx_file)
    assert exported.exported_format == "onnx"
    _check_against_eager(exported, model, scenes)
    # the torch API takes it too
    p = scenes[300]
    out = bclfilter.find_essential_torch(torch.from_numpy(p.kp1), torch.from_numpy(p.kp2),
                                         torch.from_numpy(p.K1), torch.from_numpy(p.K2),
                                         refine="magsac", model=exported)
    _, m = bclfilter.find_essential_bcl(p.kp1, p.kp2, p.K1, cameraMatrix2=p.K2, model=model,
                                        refine="magsac")
    np.testing.assert_array_equal(out["inliers"].numpy(), m[:, 0] > 0)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_min_kept_floor_stays_dynamic_in_the_exported_graph(tmp_path, fmt):
    """One file, every N: under a min_kept floor the kept sizes follow config.kept_sizes on
    both sides of the floor (N = 100: all kept; 300: the floor; 1500: N / 4), the same points
    as the eager model. Python's max / min in the graph would bake the example N's branch."""
    from bclfilter.model import BCLNet, BCLNetConfig

    if fmt == "onnx":
        pytest.importorskip("onnxruntime")
        pytest.importorskip("onnxscript")
    torch.manual_seed(0)
    model = BCLNet(BCLNetConfig(clusters=8, min_kept=120)).eval()
    path = export_model(tmp_path / f"m.{fmt}", format=fmt, model=model, example_n=512)
    exported = load_exported(path)
    g = torch.Generator().manual_seed(1)
    for n, n2 in ((100, 100), (300, 120), (1500, 375)):
        assert model.config.kept_sizes(n)[1] == n2
        x = torch.rand(1, n, 4, generator=g) * 2 - 1
        kept, _ = exported.graph(x)
        with torch.inference_mode():
            ref = model(x).kept[1][0]
        assert kept.shape == (1, n2)
        assert len(set(kept[0].tolist()) ^ set(ref.tolist())) <= 2   # a tie at the cut


def test_export_arguments_are_checked_first(tmp_path, model):
    with pytest.raises(ValueError, match="format"):
        export_model(tmp_path / "a", format="tflite", model=model)
    with pytest.raises(ValueError, match="precision"):
        export_model(tmp_path / "a", format="torchscript", model=model, precision="int8")
    with pytest.raises(ValueError, match="opset"):
        export_model(tmp_path / "a", format="onnx", model=model, opset=13)
    assert not (tmp_path / "a").exists()
    with pytest.raises(FileNotFoundError):
        load_exported(tmp_path / "missing.onnx")


@pytest.mark.slow
def test_a_foreign_torchscript_file_is_refused(tmp_path):
    foreign = tmp_path / "foreign.pt"
    torch.jit.save(torch.jit.script(torch.nn.Linear(2, 2)), str(foreign))
    with pytest.raises(ValueError, match="no bclfilter export metadata"):
        load_exported(foreign)


@pytest.mark.slow
@pytest.mark.parametrize("fmt", ["torchscript", "onnx"])
def test_a_shared_graph_model_exports_dynamic_in_n(tmp_path, fmt):
    """The fast model's shared graph is searched by the reference k-NN in the exported graph
    (no row-chunk loop baked at the example N): the same kept points as eager at other N."""
    from bclfilter.model import BCLNet, BCLNetConfig

    if fmt == "onnx":
        pytest.importorskip("onnxruntime")
        pytest.importorskip("onnxscript")
    torch.manual_seed(0)
    model = BCLNet(BCLNetConfig(channels=16, clusters=8, graph="shared")).eval()
    exported = load_exported(export_model(tmp_path / f"fast.{fmt}", format=fmt,
                                          model=model, example_n=256))
    g = torch.Generator().manual_seed(2)
    for n in (200, 700, 1600):
        x = torch.rand(1, n, 4, generator=g) * 2 - 1
        kept, _ = exported.graph(x)
        with torch.inference_mode():
            ref = model(x).kept[1][0]
        assert len(set(kept[0].tolist()) ^ set(ref.tolist())) <= 2
