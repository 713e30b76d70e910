"""Decoder inference speed: PyTorch eager and ONNX Runtime (Python) on the same model, then the Rust
decoder (tract and ONNX Runtime through `ort`, `benches/decoder.rs`) on the same ONNX file, in one run.

The model is the paper's default size (tools/train/model.py DecoderConfig: d_model 64, 3 layers,
k = 4; `--n_layer` changes the depth), untrained: speed does not depend on the weights. It is
exported with tools/train/export.py to target/bench/decoder_default.onnx (or --out). Measured:
batch 1 with one thread (latency per window), and batch 16 (throughput, windows/s), after a warm-up.

Run from the repository root (the Rust part takes a release build of tract the first time):

  .venv/bin/python tools/bench/decoder_speed.py            # Python anchors + cargo bench
  .venv/bin/python tools/bench/decoder_speed.py --no-rust  # Python anchors only
  .venv/bin/python tools/bench/decoder_speed.py --n_layer 6 --out target/bench/decoder_l6.onnx  # 6 layers
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools/train"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--no-rust", action="store_true", help="skip cargo bench")
    ap.add_argument("--out", default=str(ROOT / "target/bench/decoder_default.onnx"))
    ap.add_argument("--n_layer", type=int, default=3, help="encoder layers (the default size has 3)")
    args = ap.parse_args()

    import onnxruntime as ort
    import torch

    from evaluate import median_call_s
    from export import build_metadata, example_windows, export
    from model import DecoderConfig, TrajDecoder

    torch.manual_seed(1337)
    model = TrajDecoder(DecoderConfig(n_layer=args.n_layer)).eval()
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    export(model, out, build_metadata(model))
    print(f"model: {out} (d_model {model.cfg.d_model}, {model.cfg.n_layer} layers)")

    rows = []
    torch.set_num_threads(1)
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(out), so, providers=["CPUExecutionProvider"])
    for batch in (1, 16):
        x = example_windows(batch, model.cfg.window)
        xt = torch.from_numpy(x)
        with torch.no_grad():
            t_torch = median_call_s(lambda: model(xt))
        t_ort = median_call_s(lambda: sess.run(None, {"poses": x}))
        rows.append((f"PyTorch {torch.__version__} eager", batch, t_torch))
        rows.append((f"onnxruntime-python {ort.__version__}", batch, t_ort))
    print("\nPython anchors (one thread):")
    print(f"{'runtime':<36} {'batch':>5} {'ms / call':>10} {'windows/s':>10}")
    for name, b, t in rows:
        print(f"{name:<36} {b:>5} {1e3 * t:>10.3f} {b / t:>10.1f}")

    if not args.no_rust:
        env = dict(os.environ, SWARMSIGN_BENCH_MODEL=str(out))
        print("\nRust (criterion; batch 1 = latency per window, batch 16 = throughput):", flush=True)
        subprocess.run(["cargo", "bench", "--bench", "decoder"], cwd=ROOT, env=env, check=True)


if __name__ == "__main__":
    main()
