"""The LSTM baseline (lstm_decoder.py): the decoder contract's shapes, the unrolled cell against
nn.LSTM, the ONNX export (plain ops, dynamic batch, parity <= 1e-4), and arch='lstm' through
train.py, export.py and evaluate.py."""

from __future__ import annotations

import collections
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

import evaluate
import export
import train
from lstm_decoder import LstmDecoder, unrolled_lstm
from model import DecoderConfig, TrajDecoder, build_decoder

KIT = Path(__file__).resolve().parents[1]
TINY = dict(d_model=16, n_layer=2, d_head=16, dropout=0.0)  # 2 layers: the stacking is exercised


def test_output_shapes_and_unit_normal():
    torch.manual_seed(0)
    model = build_decoder(DecoderConfig(arch="lstm")).eval()  # the default size
    assert isinstance(model, LstmDecoder) and model.lstm.num_layers == 3 and model.lstm.hidden_size == 64
    out = model(torch.from_numpy(export.example_windows(3, 360, seed=3)))
    assert out["class_logits"].shape == (3, 10)
    assert out["seg_logits"].shape == (3, 360, 10)
    assert out["size"].shape == (3,)
    torch.testing.assert_close(out["normal"].norm(dim=-1), torch.ones(3))
    assert isinstance(build_decoder(DecoderConfig()), TrajDecoder), "the default stays the Transformer"
    with pytest.raises(ValueError, match="arch"):
        DecoderConfig(arch="gru")


def test_the_unrolled_cell_is_nn_lstm():
    torch.manual_seed(1)
    lstm = torch.nn.LSTM(8, 12, num_layers=2, batch_first=True).eval()
    x = torch.randn(3, 20, 8)
    with torch.no_grad():
        torch.testing.assert_close(unrolled_lstm(lstm, x), lstm(x)[0], atol=1e-6, rtol=0)


def test_the_last_state_sees_the_whole_window_and_a_step_only_its_past():
    torch.manual_seed(2)
    model = build_decoder(DecoderConfig(arch="lstm", **TINY)).eval()
    a = torch.from_numpy(export.example_windows(1, 360, seed=4))
    b = a.clone()
    b[:, 300:, :3] += 1.0  # a change in the last 60 poses (tokens 75..89)
    with torch.no_grad():
        oa, ob = model(a), model(b)
    assert not torch.allclose(oa["class_logits"], ob["class_logits"])
    # causal: segmentation before the changed poses is untouched (relpos keeps p[0])
    torch.testing.assert_close(oa["seg_logits"][:, :300], ob["seg_logits"][:, :300])


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    torch.manual_seed(11)
    model = build_decoder(DecoderConfig(arch="lstm", **TINY)).eval()
    path = tmp_path_factory.mktemp("onnx") / "lstm.onnx"
    export.export(model, path, export.build_metadata(model))
    return model, path


@pytest.mark.parametrize("batch", [1, 5])
def test_onnx_parity_and_dynamic_batch(exported, batch):
    model, path = exported
    diff = export.parity(model, path, export.example_windows(batch, 360, seed=batch))
    assert max(diff.values()) <= export.PARITY_TOL, diff


def test_onnx_graph_keeps_the_contract_in_plain_ops(exported):
    _, path = exported
    proto = onnx.load(str(path))
    (inp,) = proto.graph.input
    assert inp.name == "poses"
    assert [d.dim_param or d.dim_value for d in inp.type.tensor_type.shape.dim] == ["batch", 360, 9]
    assert [o.name for o in proto.graph.output] == list(export.OUTPUTS)
    ops = collections.Counter(n.op_type for n in proto.graph.node)
    # the ops of the Transformer fixture the Rust tests run (tests/common/models.rs), and two activations
    fixture = {n.op_type for n in onnx.load(str(KIT / "fixtures" / "tiny_model.onnx")).graph.node}
    assert set(ops) - fixture == {"Sigmoid", "Tanh"}, ops
    assert ops["Tanh"] == 2 * 90 * TINY["n_layer"]  # unrolled: two per step and layer
    meta = {p.key: p.value for p in proto.metadata_props}
    assert '"arch": "lstm"' in meta["model_args"]


def test_train_py_trains_an_lstm_that_export_and_evaluate_rebuild(synthetic_dir, tmp_path):
    out = tmp_path / "lstm"
    info = train.main([str(KIT / "config" / "smoke.py"), f"--train_dir={synthetic_dir}", f"--out_dir={out}",
                       "--arch=lstm", "--batch_size=32", "--max_epochs=1", "--num_threads=1"])
    assert info["state"]["epoch"] == 1
    model, ckpt = export.load_checkpoint(out / "best.pt")
    assert ckpt["model_args"]["arch"] == "lstm" and isinstance(model, LstmDecoder)
    report = evaluate.evaluate(str(out / "best.pt"), str(synthetic_dir))
    assert report["dataset"]["samples"] == 120 and np.isfinite(report["metrics"]["eg_mean_deg"])
    with pytest.raises(ValueError, match="arch"):
        train.main([f"--train_dir={tmp_path / 'missing'}", f"--out_dir={tmp_path}", "--arch=gru"])


def test_checkpoints_without_arch_load_as_the_transformer():
    model, ckpt = export.load_checkpoint(KIT / "fixtures" / "tiny_model.pt")
    assert "arch" not in ckpt["model_args"] and isinstance(model, TrajDecoder)
