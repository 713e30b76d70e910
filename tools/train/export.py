"""Export a trained checkpoint to ONNX (the decoder contract of DESIGN.md) and check it.

    cd tools/train
    ../../.venv/bin/python export.py --ckpt ../../out/default_cpu/best.pt --out ../../models/trajdecoder.onnx

Graph: input `poses` f32 [batch, L, 9] (batch dynamic); outputs `class_logits` [batch, C],
`seg_logits` [batch, L, C], `size` [batch] (m), `normal` [batch, 3] (unit). Feature building is part
of the graph. Opset 17 through the TorchScript exporter (plain MatMul / Softmax / LayerNormalization;
ONNX Runtime and tract both run it); an LSTM decoder (arch 'lstm') exports under the same contract as
an unrolled cell of plain ops (lstm_decoder.py). Metadata (all strings, JSON where structured):
class_names, rate_hz, window, window_s, features, inputs, outputs, model_args, training_config,
dataset_config, dataset_name, dataset_seed, generator_version, val_metrics, exporter. Next to the
.onnx file goes a .json with model_args and config (STYLE.md section 9). After writing, the export
runs ONNX Runtime on fixture-like inputs and fails if any output differs from PyTorch by more than 1e-4.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from model import DecoderConfig, MultiTaskDecoder, build_decoder  # noqa: E402
from swarmsign_data import CLASS_NAMES  # noqa: E402

OUTPUTS = ("class_logits", "seg_logits", "size", "normal")
OPSET = 17
PARITY_TOL = 1e-4


class _Graph(torch.nn.Module):
    """The model with outputs as a tuple in the contract's order."""

    def __init__(self, model: MultiTaskDecoder):
        super().__init__()
        self.model = model

    def forward(self, poses):
        out = self.model(poses)
        return tuple(out[k] for k in OUTPUTS)


def load_checkpoint(path: str | Path, device="cpu") -> tuple[MultiTaskDecoder, dict]:
    """The decoder (Transformer or LSTM, as model_args say) rebuilt from a checkpoint, with its
    weights, in eval mode."""
    ckpt = torch.load(path, map_location=device, weights_only=False)
    model = build_decoder(DecoderConfig(**ckpt["model_args"]))
    model.load_state_dict(ckpt["model"])
    return model.to(device).eval(), ckpt


def build_metadata(model: MultiTaskDecoder, ckpt: dict | None = None) -> dict[str, str]:
    """The ONNX metadata DESIGN.md lists; `ckpt` adds the training and dataset configs."""
    ckpt = ckpt or {}
    dcfg = ckpt.get("dataset_config") or {}
    sampling = dcfg.get("sampling", {"rate_hz": 30.0, "window_s": model.cfg.window / 30.0})
    meta = {
        "class_names": json.dumps(list(CLASS_NAMES[: model.cfg.n_classes])),
        "rate_hz": str(sampling["rate_hz"]),
        "window": str(model.cfg.window),
        "window_s": str(sampling["window_s"]),
        "features": json.dumps(list(model.cfg.features)),
        "inputs": json.dumps({"poses": ["batch", model.cfg.window, 9]}),
        "outputs": json.dumps({"class_logits": ["batch", model.cfg.n_classes],
                               "seg_logits": ["batch", model.cfg.window, model.cfg.n_classes],
                               "size": ["batch"], "normal": ["batch", 3]}),
        "poses_layout": "position x, y, z (observer frame: x right, y down, z depth; m), then R6D "
                        "(first two columns of the rotation body -> observer, column-major)",
        "model_args": json.dumps(model.cfg.to_dict()),
        "training_config": json.dumps(ckpt.get("config", {}), default=str),
        "dataset_config": json.dumps(dcfg),
        "dataset_name": str(dcfg.get("dataset", {}).get("name", "")),
        "dataset_seed": str(dcfg.get("dataset", {}).get("seed", "")),
        "val_metrics": json.dumps(ckpt.get("val_metrics", {})),
        "train_info": json.dumps(ckpt.get("train_info", {})),
        "exporter": f"swarmsign tools/train/export.py, torch {torch.__version__}, opset {OPSET}",
    }
    return meta


def export(model: MultiTaskDecoder, path: str | Path, metadata: dict[str, str], batch: int = 2) -> None:
    """Writes the ONNX graph of `model` with dynamic batch and the given metadata."""
    import onnx

    model = model.cpu().eval()
    example = torch.zeros(batch, model.cfg.window, 9)
    example[:, :, 3] = 1.0  # identity R6D
    example[:, :, 7] = 1.0
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    dynamic = {"poses": {0: "batch"}, **{k: {0: "batch"} for k in OUTPUTS}}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(_Graph(model), (example,), str(path), dynamo=False, opset_version=OPSET,
                          input_names=["poses"], output_names=list(OUTPUTS), dynamic_axes=dynamic,
                          do_constant_folding=True)
    proto = onnx.load(str(path))
    del proto.metadata_props[:]
    for key, value in metadata.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = key, value
    onnx.checker.check_model(proto)
    onnx.save(proto, str(path))


def run_onnx(path: str | Path, poses: np.ndarray) -> dict[str, np.ndarray]:
    """ONNX Runtime outputs (CPU) for poses (B, L, 9)."""
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    values = sess.run(list(OUTPUTS), {"poses": np.ascontiguousarray(poses, dtype=np.float32)})
    return dict(zip(OUTPUTS, values))


@torch.no_grad()
def run_torch(model: MultiTaskDecoder, poses: np.ndarray) -> dict[str, np.ndarray]:
    model = model.cpu().eval()
    out = model(torch.from_numpy(np.ascontiguousarray(poses, dtype=np.float32)))
    return {k: out[k].numpy() for k in OUTPUTS}


def parity(model: MultiTaskDecoder, path: str | Path, poses: np.ndarray) -> dict[str, float]:
    """Max abs difference per output between PyTorch and ONNX Runtime."""
    a, b = run_torch(model, poses), run_onnx(path, poses)
    return {k: float(np.max(np.abs(a[k] - b[k]))) for k in OUTPUTS}


def example_windows(n: int, window: int = 360, seed: int = 0) -> np.ndarray:
    """(n, window, 9) f32 plausible pose windows: a drifting walk with a planar loop in the middle,
    seen a few metres away, and a slowly turning body orientation (valid R6D)."""
    rng = np.random.default_rng(seed)
    t = np.arange(window) / 30.0                                        # (L,) s
    out = np.empty((n, window, 9), dtype=np.float32)
    for i in range(n):
        centre = rng.uniform([-3, -3, 2], [3, 3, 6])
        drift = rng.normal(0, 0.05, (1, 3)) * t[:, None]                # (L, 3)
        r = rng.uniform(0.1, 0.5)
        phase = 2 * np.pi * t / rng.uniform(3, 12)
        u, v = np.linalg.qr(rng.normal(size=(3, 3)))[0][:, :2].T        # an orthonormal plane basis
        loop = r * (np.cos(phase)[:, None] * u + np.sin(phase)[:, None] * v)
        pos = centre + drift + loop + rng.normal(0, 0.01, (window, 3))
        yaw = rng.uniform(-np.pi, np.pi) + 0.1 * np.sin(phase)         # (L,) rad, about the y (down) axis
        c, s = np.cos(yaw), np.sin(yaw)
        col0 = np.stack([c, np.zeros_like(c), -s], axis=-1)            # rotation about y: first column
        col1 = np.stack([np.zeros_like(c), np.ones_like(c), np.zeros_like(c)], axis=-1)
        out[i] = np.concatenate([pos, col0, col1], axis=-1)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ckpt", required=True, help="checkpoint written by train.py (best.pt)")
    ap.add_argument("--out", required=True, help="the .onnx file to write")
    args = ap.parse_args(argv)
    model, ckpt = load_checkpoint(args.ckpt)
    export(model, args.out, build_metadata(model, ckpt))
    side = Path(args.out).with_suffix(".json")
    side.write_text(json.dumps({"model_args": ckpt["model_args"], "config": ckpt["config"],
                                "dataset_config": ckpt.get("dataset_config"), "state": ckpt.get("state"),
                                "val_metrics": ckpt.get("val_metrics"), "train_info": ckpt.get("train_info")},
                               indent=2, default=str))
    diff = parity(model, args.out, example_windows(4, model.cfg.window))
    print(f"wrote {args.out} ({Path(args.out).stat().st_size / 1e6:.2f} MB) and {side}; "
          f"parity max |torch - onnxruntime|: " + ", ".join(f"{k} {v:.2e}" for k, v in diff.items()))
    if max(diff.values()) > PARITY_TOL:
        raise SystemExit(f"parity check failed: {diff} exceeds {PARITY_TOL}")


if __name__ == "__main__":
    main()
