"""import_onnx.py: a shipped ONNX file back into a checkpoint that training can start from."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

import export
import import_onnx

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    """The committed tiny checkpoint, exported by today's export.py."""
    path = tmp_path_factory.mktemp("import") / "tiny.onnx"
    export.main(["--ckpt", str(FIXTURES / "tiny_model.pt"), "--out", str(path)])
    return path


def test_the_weights_come_back_as_they_were_trained(exported):
    model, meta = import_onnx.model_from_onnx(exported)
    trained = torch.load(FIXTURES / "tiny_model.pt", map_location="cpu", weights_only=False)
    state = model.state_dict()
    assert set(state) == set(trained["model"])
    for k, v in trained["model"].items():
        assert torch.allclose(state[k], v, atol=1e-7), k
    assert import_onnx.max_difference(model, exported) <= export.PARITY_TOL


def test_the_checkpoint_starts_a_finetune(exported, tmp_path):
    out = tmp_path / "start.pt"
    assert import_onnx.main(["--onnx", str(exported), "--out", str(out)]) == 0
    ckpt = torch.load(out, map_location="cpu", weights_only=False)
    import train
    model = train.model_from(ckpt, torch.device("cpu"))
    assert model.num_params() > 0 and ckpt["imported_from"].endswith("tiny.onnx")


def test_a_file_without_model_args_is_refused(exported, tmp_path):
    import onnx
    m = onnx.load(str(exported))
    del m.metadata_props[:]
    bare = tmp_path / "bare.onnx"
    onnx.save(m, str(bare))
    with pytest.raises(ValueError, match="model_args"):
        import_onnx.model_from_onnx(bare)
