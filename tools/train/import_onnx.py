"""Turn an exported decoder (ONNX) back into a training checkpoint, so that a run can start from the
weights a model file ships with (train.py --init_from=finetune --init_ckpt=OUT).

    cd tools/train
    ../../.venv/bin/python import_onnx.py --onnx ../../models/trajdecoder.onnx --out ../../out/shipped.pt

The architecture comes from the file's `model_args` metadata. The exporter keeps the names of the
parameters it stores as they are, except the Linear weights: those become anonymous MatMul
initializers (transposed). Each is named here by the bias that the graph adds right after it.
After loading, PyTorch and ONNX Runtime run the same inputs and the import fails if any output
differs by more than export.PARITY_TOL.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper

sys.path.insert(0, str(Path(__file__).resolve().parent))
import export  # noqa: E402
from model import DecoderConfig, TrajDecoder  # noqa: E402

PREFIX = "model."  # the exporter's wrapper module holds the decoder as `model`


# Parameter slots of the ops the exporter writes: (input index, parameter, stored transposed).
SLOTS = {"MatMul": ((1, "weight", True),), "Gemm": ((1, "weight", False), (2, "bias", False)),
         "LayerNormalization": ((1, "weight", False), (2, "bias", False)),
         "Conv": ((1, "weight", False), (2, "bias", False)), "ConvTranspose": ((1, "weight", False), (2, "bias", False))}


def module_of(node_name: str) -> str:
    """The module path of a node the exporter named after its scope: '/model/layers.0/ff/ff.0/MatMul'
    -> 'layers.0.ff.0' (a Sequential's child repeats its parent's name: 'ff/ff.0')."""
    parts = node_name.strip("/").split("/")[1:-1]  # drop the wrapper's 'model' and the op's own name
    path: list[str] = []
    for p in parts:
        if path and p.startswith(path[-1] + "."):
            path[-1] = p
        else:
            path.append(p)
    return ".".join(path)


def named_initializers(graph: onnx.GraphProto) -> dict[str, np.ndarray]:
    """Every parameter and buffer under its state-dict name. Stored names are kept; Linear weights
    (anonymous MatMul initializers) are named by the scope of the node that uses them, and tensors
    the exporter stored once for several equal parameters come back through their Identity nodes."""
    tensors = {t.name: numpy_helper.to_array(t) for t in graph.initializer}
    for node in graph.node:  # equal tensors stored once: the others are Identity outputs of it
        if node.op_type == "Identity" and node.input[0] in tensors:
            tensors[node.output[0]] = tensors[node.input[0]]
    out = {name[len(PREFIX):]: value for name, value in tensors.items() if name.startswith(PREFIX)}
    for node in graph.node:
        module = module_of(node.name)
        if node.op_type == "Add" and module:  # a MatMul's bias: the Add in the same scope
            for name in node.input:
                if name in tensors:
                    out[f"{module}.bias"] = tensors[name]
        for index, param, transposed in SLOTS.get(node.op_type, ()):
            if module and index < len(node.input) and node.input[index] in tensors:
                value = tensors[node.input[index]]
                out[f"{module}.{param}"] = value.T if transposed else value
    return out


def model_from_onnx(path: str | Path) -> tuple[TrajDecoder, dict]:
    """The decoder an ONNX file holds, as a PyTorch module in eval mode, and the file's metadata."""
    m = onnx.load(str(path))
    meta = {p.key: p.value for p in m.metadata_props}
    if "model_args" not in meta:
        raise ValueError(f"{path}: no model_args metadata (not written by export.py)")
    model = TrajDecoder(DecoderConfig(**json.loads(meta["model_args"])))
    weights = named_initializers(m.graph)
    state = model.state_dict()
    missing = sorted(set(state) - set(weights))
    unknown = sorted(set(weights) - set(state))
    if missing or unknown:
        raise ValueError(f"{path}: parameters missing {missing}, unknown {unknown}")
    model.load_state_dict({k: torch.from_numpy(np.array(weights[k], copy=True)).to(state[k].dtype) for k in state})
    return model.eval(), meta


def max_difference(model: TrajDecoder, path: str | Path) -> float:
    """Largest output difference between PyTorch and ONNX Runtime on plausible pose windows."""
    return max(export.parity(model, path, export.example_windows(4, model.cfg.window, seed=0)).values())


def checkpoint(model: TrajDecoder, meta: dict, source: str) -> dict:
    """What train.py's init_from='finetune' reads: model_args, weights, and where they came from."""
    info = json.loads(meta.get("train_info", "{}") or "{}")
    epochs = (info.get("state") or {}).get("epoch", 0)
    return {"model_args": model.cfg.to_dict(), "model": model.state_dict(),
            "config": json.loads(meta.get("training_config", "{}") or "{}"),
            "dataset_config": json.loads(meta.get("dataset_config", "{}") or "{}"),
            "state": {"epoch": epochs}, "imported_from": source}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--onnx", required=True, help="the model file (written by export.py)")
    ap.add_argument("--out", required=True, help="the checkpoint to write (.pt)")
    a = ap.parse_args(argv)
    model, meta = model_from_onnx(a.onnx)
    diff = max_difference(model, a.onnx)
    if diff > export.PARITY_TOL:
        print(f"error: PyTorch and ONNX Runtime differ by {diff:.2e} (> {export.PARITY_TOL})", file=sys.stderr)
        return 1
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    torch.save(checkpoint(model, meta, str(a.onnx)), out)
    print(f"wrote {out}: {model.num_params():,} parameters, outputs within {diff:.1e} of ONNX Runtime")
    return 0


if __name__ == "__main__":
    sys.exit(main())
