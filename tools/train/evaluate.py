"""The paper's metrics of a model (ONNX file or train.py checkpoint) on a dataset folder.

    cd tools/train
    ../../.venv/bin/python evaluate.py --model ../../models/trajdecoder.onnx --data ../../data/test \
        --json ../../out/eval_test.json --md ../../out/eval_test.md

Reports (metrics.py for the definitions): the Transformer column of the paper's results table
(F1_classif, F1_seg, size MAE / MSE, mean / median E_G, accuracy < 10 and < 30 deg) beside the
paper's values, per-class F1 (classification and segmentation) beside the paper's per-class table,
the same metrics on slices of the communicative windows (completeness, size, and the paper's
"operating domain" Phi_r >= 0.6 and size >= 0.4 m), inference throughput, and for an ONNX file the
latency of one window (ONNX Runtime, batch 1, one thread: the receiver's case).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import metrics  # noqa: E402
from paths import repo_path  # noqa: E402
from plane import signed_normal  # noqa: E402
from swarmsign_data import CLASS_NAMES  # noqa: E402

MAIN_KEYS = ("f1_classif", "f1_seg", "size_mae_m", "size_mse_m2", "eg_mean_deg", "eg_median_deg",
             "acc_10deg", "acc_30deg")
LABELS = {
    "f1_classif": "F1 classif (%) ↑", "f1_seg": "F1 seg (%) ↑", "size_mae_m": "Size MAE (m) ↓",
    "size_mse_m2": "Size MSE (m²) ↓", "eg_mean_deg": "Mean E_G (°) ↓", "eg_median_deg": "Median E_G (°) ↓",
    "acc_10deg": "Accuracy < 10° (%) ↑", "acc_30deg": "Accuracy < 30° (%) ↑", "score": "Score ↑",
}


def predict_onnx(path: str, poses: np.ndarray, batch_size: int = 256) -> dict:
    import onnxruntime as ort

    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    parts: dict[str, list] = {"class_logits": [], "seg_pred": [], "size": [], "normal": []}
    for i in range(0, len(poses), batch_size):
        cl, seg, size, normal = sess.run(["class_logits", "seg_logits", "size", "normal"],
                                         {"poses": np.ascontiguousarray(poses[i:i + batch_size], dtype=np.float32)})
        parts["class_logits"].append(cl)
        parts["seg_pred"].append(np.argmax(seg, axis=-1).astype(np.uint8))
        parts["size"].append(size)
        parts["normal"].append(normal)
    return {k: np.concatenate(v) for k, v in parts.items()}


def median_call_s(fn, min_time_s: float = 2.0, warmup: int = 5) -> float:
    """Median seconds per call over repeated calls lasting at least min_time_s (and at least 10)."""
    for _ in range(warmup):
        fn()
    times = []
    start = time.perf_counter()
    while time.perf_counter() - start < min_time_s or len(times) < 10:
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def latency_ms(path: str, window: np.ndarray) -> float:
    """Median milliseconds to decode one window [360, 9] with ONNX Runtime on one thread."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    x = np.ascontiguousarray(window[None], dtype=np.float32)
    return 1e3 * median_call_s(lambda: sess.run(None, {"poses": x}))


def predict_checkpoint(path: str, poses: np.ndarray, batch_size: int = 256) -> dict:
    import torch

    from export import load_checkpoint
    from train import predict

    device = "cuda" if torch.cuda.is_available() else "cpu"
    model, _ = load_checkpoint(path, device)
    return predict(model, poses, batch_size, device)


def slice_metrics(ds, pred: dict, mask: np.ndarray) -> dict:
    return metrics.compute(ds.cls[mask], pred["class_logits"][mask].argmax(-1), ds.seg[mask], pred["seg_pred"][mask],
                           ds.size[mask], pred["size"][mask], ds.normal[mask], pred["normal"][mask])


def slices(ds) -> dict[str, np.ndarray]:
    """Named masks of communicative windows by completeness and size."""
    c, phi, size = ds.communicative, ds.completeness, ds.size
    return {
        "communicative, Φ_r < 0.6": c & (phi < 0.6),
        "communicative, Φ_r ≥ 0.6": c & (phi >= 0.6),
        "communicative, size < 0.4 m": c & (size < 0.4),
        "communicative, size ≥ 0.4 m": c & (size >= 0.4),
        "operating domain (Φ_r ≥ 0.6, size ≥ 0.4 m)": c & (phi >= 0.6) & (size >= 0.4),
    }


def segment_normals(poses: np.ndarray, class_pred: np.ndarray, seg_pred: np.ndarray,
                    head: np.ndarray) -> np.ndarray:
    """The receiver's default normal (src/decoder/messages.rs, NormalSource::Segment): PCA of the
    positions the model segmented as its predicted class, signed by the swept area of the path
    smoothed over 1 s (plane.py, src/eval/pca.rs; sign-free shapes: facing the camera); the head's
    normal where fewer than 3 poses are segmented."""
    out = head.astype(np.float64).copy()
    for i in np.flatnonzero(class_pred > 0):
        p = poses[i, seg_pred[i] == class_pred[i], :3]
        if len(p) >= 3:
            out[i] = signed_normal(p, class_pred[i])
    return out


def normal_metrics(normal_true: np.ndarray, normal_pred: np.ndarray) -> dict:
    eg = metrics.geodesic_deg(normal_true, normal_pred)
    return {"eg_mean_deg": float(eg.mean()), "eg_median_deg": float(np.median(eg)),
            "acc_10deg": float((eg < 10).mean() * 100), "acc_30deg": float((eg < 30).mean() * 100)}


def dataset_summary(ds) -> dict:
    """What a report says of the set it measured."""
    manifest = ds.metadata["manifest"]
    return {"name": manifest.get("name"), "seed": manifest.get("seed"), "samples": len(ds),
            "generator_version": manifest.get("generator_version")}


def evaluate(model_path: str, data_dir: str, batch_size: int = 256, limit: int = 0) -> dict:
    from train import load_split

    ds = load_split(data_dir, "", limit)
    t0 = time.time()
    predict_fn = predict_onnx if str(model_path).endswith(".onnx") else predict_checkpoint
    pred = predict_fn(model_path, ds.poses, batch_size)
    elapsed = time.time() - t0
    report = {
        "model": repo_path(model_path),
        "data": repo_path(data_dir),
        "dataset": dataset_summary(ds),
        "metrics": metrics.compute(ds.cls, pred["class_logits"].argmax(-1), ds.seg, pred["seg_pred"],
                                   ds.size, pred["size"], ds.normal, pred["normal"]),
        "slices": {name: {"n": int(m.sum()), **({k: v for k, v in slice_metrics(ds, pred, m).items()
                                                 if k in MAIN_KEYS} if m.any() else {})}
                   for name, m in slices(ds).items()},
        "paper": {"transformer": metrics.PAPER_TRANSFORMER, "per_class_f1": metrics.PAPER_PER_CLASS_F1},
        "segment_normal": {},
        "inference_samples_per_s": len(ds) / max(elapsed, 1e-9),
    }
    report["gaps"] = metrics.gaps(report["metrics"])
    report["latency_ms"] = latency_ms(model_path, ds.poses[0]) if predict_fn is predict_onnx else None
    comm = ds.cls > 0
    seg_n = segment_normals(ds.poses, pred["class_logits"].argmax(-1), pred["seg_pred"], pred["normal"])
    report["segment_normal"] = {"head": normal_metrics(ds.normal[comm], pred["normal"][comm]),
                                "segment": normal_metrics(ds.normal[comm], seg_n[comm])}
    return report


def fmt(v, key: str = "") -> str:
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return "–"
    if key.startswith("size_m"):
        return f"{v:.4f}"
    return f"{v:.2f}" if isinstance(v, float) else str(v)


def markdown(report: dict) -> str:
    m, paper = report["metrics"], report["paper"]["transformer"]
    lines = [f"Model `{report['model']}` on `{report['data']}` ({report['dataset']['samples']} windows, "
             f"{m['n_communicative']} communicative; dataset {report['dataset']['name']}, seed {report['dataset']['seed']}).",
             "", "| metric | ours | paper (Transformer) | target | met |", "| --- | ---: | ---: | ---: | :---: |"]
    for k in MAIN_KEYS:
        g = report["gaps"].get(k)
        target = fmt(g["target"], k) if g else "–"
        met = ("yes" if g["met"] else f"no (short by {fmt(g['shortfall'], k)})") if g else "–"
        lines.append(f"| {LABELS[k]} | {fmt(m[k], k)} | {fmt(paper[k], k)} | {target} | {met} |")
    lines.append(f"| {LABELS['score']} | {m['score']:.4f} | – | – | – |")
    lines += ["", "Per class (F1, %):", "", "| id | class | classif, ours | classif, paper | seg, ours |",
              "| ---: | --- | ---: | ---: | ---: |"]
    for i, name in enumerate(CLASS_NAMES):
        lines.append(f"| {i} | {name} | {fmt(m['f1_per_class'][i])} | {report['paper']['per_class_f1'][i]} | "
                     f"{fmt(m['f1_seg_per_class'][i])} |")
    lines += ["", "Slices of the communicative windows:", "",
              "| slice | n | " + " | ".join(LABELS[k] for k in MAIN_KEYS) + " |",
              "| --- | ---: | " + " | ".join("---:" for _ in MAIN_KEYS) + " |"]
    for name, s in report["slices"].items():
        lines.append(f"| {name} | {s['n']} | " + " | ".join(fmt(s.get(k), k) for k in MAIN_KEYS) + " |")
    if report.get("segment_normal"):
        keys = ("eg_mean_deg", "eg_median_deg", "acc_10deg", "acc_30deg")
        lines += ["", "The normal the receiver reports (communicative windows): the model's normal head, and the PCA "
                  "of the poses the model segmented, signed by the traversal (the receiver's default):", "",
                  "| normal | " + " | ".join(LABELS[k] for k in keys) + " |", "| --- | " + " | ".join("---:" for _ in keys) + " |"]
        for name, label in (("head", "normal head"), ("segment", "PCA of the segment")):
            m = report["segment_normal"][name]
            lines.append(f"| {label} | " + " | ".join(fmt(m[k], k) for k in keys) + " |")
    lines += ["", f"Inference: {report['inference_samples_per_s']:.0f} windows/s (ONNX Runtime or PyTorch, this machine)"
              + (f"; one window {report['latency_ms']:.2f} ms (ONNX Runtime, batch 1, one thread)."
                 if report.get("latency_ms") is not None else ".")]
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--model", required=True, help=".onnx file or train.py checkpoint (.pt)")
    ap.add_argument("--data", required=True, help="dataset folder (manifest.json + shards)")
    ap.add_argument("--json", help="write the report here")
    ap.add_argument("--md", help="write the markdown tables here")
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument("--limit", type=int, default=0, help="first N samples only (0 = all)")
    args = ap.parse_args(argv)
    report = evaluate(args.model, args.data, args.batch_size, args.limit)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=2))
    text = markdown(report)
    if args.md:
        Path(args.md).write_text(text)
    print(text)


if __name__ == "__main__":
    main()
