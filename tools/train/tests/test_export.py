"""ONNX export: parity with PyTorch (<= 1e-4, pre-LN and post-LN layers), dynamic batch, metadata,
the committed fixtures, and the evaluate.py path on an exported model."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

import evaluate
import export
from model import DecoderConfig, TrajDecoder

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"
TINY = dict(d_model=16, n_head=2, n_layer=1, d_ff=32, d_head=16, dropout=0.0)


@pytest.fixture(scope="module", params=[True, False], ids=["pre-LN", "post-LN"])
def exported(tmp_path_factory, request):
    torch.manual_seed(11)
    model = TrajDecoder(DecoderConfig(features=("pos", "relpos", "orient"), norm_first=request.param, **TINY)).eval()
    path = tmp_path_factory.mktemp("onnx") / "m.onnx"
    export.export(model, path, export.build_metadata(model))
    return model, path


@pytest.mark.parametrize("batch", [1, 5])
def test_parity_and_dynamic_batch(exported, batch):
    model, path = exported
    diff = export.parity(model, path, export.example_windows(batch, 360, seed=batch))
    assert max(diff.values()) <= export.PARITY_TOL, diff


def test_graph_contract_and_metadata(exported):
    _, path = exported
    proto = onnx.load(str(path))
    assert max(o.version for o in proto.opset_import if o.domain in ("", "ai.onnx")) >= 17
    (inp,) = proto.graph.input
    dims = [d.dim_param or d.dim_value for d in inp.type.tensor_type.shape.dim]
    assert inp.name == "poses" and dims == ["batch", 360, 9]
    assert [o.name for o in proto.graph.output] == ["class_logits", "seg_logits", "size", "normal"]
    meta = {p.key: p.value for p in proto.metadata_props}
    assert json.loads(meta["class_names"])[7] == "lemniscate" and len(json.loads(meta["class_names"])) == 10
    assert float(meta["rate_hz"]) == 30.0 and int(meta["window"]) == 360
    for key in ("model_args", "training_config", "dataset_config", "features"):
        json.loads(meta[key])


def test_committed_fixture_onnx_reproduces_outputs():
    """What the Rust parity test does: run tiny_model.onnx on parity_inputs.json."""
    inputs = json.loads((FIXTURES / "parity_inputs.json").read_text())
    expected = json.loads((FIXTURES / "parity_outputs.json").read_text())
    poses = np.array(inputs["poses"], dtype=np.float32)
    assert list(poses.shape) == inputs["shape"]
    got = export.run_onnx(FIXTURES / "tiny_model.onnx", poses)
    for k in export.OUTPUTS:
        np.testing.assert_allclose(got[k], np.array(expected[k], dtype=np.float32), atol=1e-5, rtol=0)


def test_committed_fixture_checkpoint_matches_its_onnx():
    model, _ = export.load_checkpoint(FIXTURES / "tiny_model.pt")
    poses = np.array(json.loads((FIXTURES / "parity_inputs.json").read_text())["poses"], dtype=np.float32)
    expected = json.loads((FIXTURES / "parity_outputs.json").read_text())
    got = export.run_torch(model, poses)
    for k in export.OUTPUTS:
        assert np.max(np.abs(got[k] - np.array(expected[k], dtype=np.float32))) <= export.PARITY_TOL, k


def test_export_cli_and_evaluate_agree_with_the_checkpoint(synthetic_dir, tmp_path):
    onnx_path = tmp_path / "tiny.onnx"
    export.main(["--ckpt", str(FIXTURES / "tiny_model.pt"), "--out", str(onnx_path)])
    side = json.loads(onnx_path.with_suffix(".json").read_text())
    assert side["model_args"]["d_model"] == 16
    a = evaluate.evaluate(str(onnx_path), str(synthetic_dir))
    b = evaluate.evaluate(str(FIXTURES / "tiny_model.pt"), str(synthetic_dir))
    for k in ("size_mae_m", "eg_mean_deg", "f1_classif"):
        assert a["metrics"][k] == pytest.approx(b["metrics"][k], abs=1e-3)
    assert a["dataset"]["samples"] == 120 and set(a["gaps"]) == {"f1_classif", "f1_seg", "size_mae_m", "eg_mean_deg",
                                                                 "eg_median_deg", "acc_30deg"}
    assert b["model"] == "tools/train/fixtures/tiny_model.pt", "reports name files from the repository root"
    assert a["latency_ms"] > 0 and b["latency_ms"] is None, "one window's latency is measured on ONNX Runtime only"
    text = evaluate.markdown(a)
    assert "91.13" in text and "| 7 | lemniscate |" in text
    assert f"one window {a['latency_ms']:.2f} ms (ONNX Runtime, batch 1, one thread)" in text
