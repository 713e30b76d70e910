"""Decode a recorded demo offline: how well does a model read each kineme the demo flew?

`swarmsign demo --record DIR --summary DIR/summary.json` writes each receiver's observed poses
(`DIR/rx<i>.jsonl`, the JSON lines the listener got) and the kinemes' flight times. This script
cuts, for every kineme and receiver, the windows the live decoder would have seen while the kineme
was fully inside them (one every `--stride` s) and decodes them with an ONNX model. It reports,
per receiver range:

- class accuracy of the centred window and of all full-kineme windows (the signal itself: a miss
  here is the model, not the tracker),
- size level accuracy (head's size, nearest codebook level),
- direction accuracy (segment-PCA normal, as the receiver computes it),
- class-0 share of windows that hold no kineme (the hovers between kinemes).

With `--listen BINARY`, it also replays each recording through `BINARY listen --replay` (the
receiver's real windowing and message tracker, as fast as it goes) and scores the reports as the
demo does: a report matches the kineme it overlaps by more than half of the shorter of the two;
exact = word, level and direction; latency = stream time of the decision minus the kineme's end
(the live figure adds the inference time).

    python tools/train/demo_eval.py out/rec1 --model models/trajdecoder.onnx --listen target/debug/swarmsign
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate import predict_onnx, segment_normals  # noqa: E402

RATE_HZ, WINDOW = 30.0, 360
SHAPES = ["square", "circle", "triangle", "spiral", "star", "heart", "lemniscate", "lissajous", "rose"]
DIRECTIONS = {"right": (1, 0, 0), "left": (-1, 0, 0), "up": (0, -1, 0), "down": (0, 1, 0),
              "toward": (0, 0, -1), "away": (0, 0, 1)}
SIGN_FREE_AXIS = {"left": "right", "down": "up", "away": "toward"}


def quat_to_r6d(q: np.ndarray) -> np.ndarray:
    """R6D (first two columns of R, column-major) of unit quaternions [w, x, y, z]."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    c0 = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], 1)
    c1 = np.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], 1)
    return np.concatenate([c0, c1], 1)


def load_stream(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Observed poses on the 30 Hz grid: times (N,) and features (N, 9)."""
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    t = np.array([r["t"] for r in rows])
    order = np.argsort(t, kind="stable")
    t = t[order]
    p = np.array([r["p"] for r in rows])[order]
    q = np.array([r["q"] for r in rows])[order]
    grid = np.arange(t[0], t[-1], 1.0 / RATE_HZ)
    pos = np.stack([np.interp(grid, t, p[:, k]) for k in range(3)], 1)
    # Frames are 33 ms apart: nearest-sample orientation is within the estimator's own noise.
    idx = np.clip(np.searchsorted(t, grid), 0, len(t) - 1)
    return grid, np.concatenate([pos, quat_to_r6d(q[idx])], 1).astype(np.float32)


def codebook(path: Path) -> tuple[dict[str, int], list[float]]:
    book = tomllib.loads(path.read_text())
    word_class = {word: SHAPES.index(shape) + 1 for shape, word in book["words"].items()}
    return word_class, book["size"]["levels_m"]


def nearest_direction(n: np.ndarray) -> str:
    return max(DIRECTIONS, key=lambda d: float(np.dot(DIRECTIONS[d], n)))


def analyse(rec: Path, model: Path, book: Path, stride_s: float) -> dict:
    summary = json.loads((rec / "summary.json").read_text())
    word_class, levels = codebook(book)
    out = {}
    for i, rx in enumerate(summary["receivers"]):
        grid, feats = load_stream(rec / f"rx{i}.jsonl")
        starts, truth, centred = [], [], []
        for k, s in enumerate(summary["sent"]):
            first = np.searchsorted(grid, s["end_s"]) - WINDOW
            last = np.searchsorted(grid, s["start_s"])
            mid = int(np.searchsorted(grid, 0.5 * (s["start_s"] + s["end_s"])) - WINDOW // 2)
            step = max(1, int(round(stride_s * RATE_HZ)))
            full = set(range(max(first, 0), min(last, len(grid) - WINDOW) + 1, step))
            for w0 in sorted(full | {mid}):
                if 0 <= w0 <= len(grid) - WINDOW:
                    starts.append(w0)
                    truth.append(k)
                    centred.append(w0 == mid)
        # windows between kinemes (hover, take-off): should read class 0
        spans = [(s["start_s"], s["end_s"]) for s in summary["sent"]]
        idle = [w0 for w0 in range(0, len(grid) - WINDOW, int(RATE_HZ))
                if all(grid[w0 + WINDOW - 1] < a or grid[w0] > b for a, b in spans)]
        poses = np.stack([feats[w:w + WINDOW] for w in starts + idle])
        pred = predict_onnx(str(model), poses)
        cls = pred["class_logits"].argmax(-1)
        normals = segment_normals(poses, cls, pred["seg_pred"], pred["normal"])
        n = len(starts)
        rows = []
        for j in range(n):
            m = summary["sent"][truth[j]]["message"]
            want = word_class[m["word"]]
            level = int(np.argmin([abs(pred["size"][j] - lv) for lv in levels]))
            d = nearest_direction(normals[j])
            if want in (7, 8):
                d = SIGN_FREE_AXIS.get(d, d)
            rows.append((centred[j], cls[j] == want, level == m["level"], d == m["direction"]))
        r = np.array(rows, dtype=bool)
        c = r[r[:, 0]]
        out[f"{rx['placement']['range_m']:.1f} m"] = {
            "kinemes": len(summary["sent"]),
            "centred class %": 100 * c[:, 1].mean(),
            "centred level %": 100 * c[:, 2].mean(),
            "centred direction %": 100 * c[:, 3].mean(),
            "centred exact %": 100 * c[:, 1:].all(1).mean(),
            "all-window class %": 100 * r[:, 1].mean(),
            "idle windows": len(idle),
            "idle read as class 0 %": 100 * float((cls[n:] == 0).mean()) if idle else float("nan"),
        }
    return out


def overlap(a: tuple[float, float], b: tuple[float, float]) -> float:
    shorter = max(min(a[1] - a[0], b[1] - b[0]), 1e-9)
    return (min(a[1], b[1]) - max(a[0], b[0])) / shorter


def score_reports(sent: list[dict], reports: list[dict]) -> dict:
    """The demo's scoring (src/demo.rs, score_receiver) of one receiver's reports."""
    used = [False] * len(reports)
    exact, latency = 0, []
    for s in sent:
        for j, r in enumerate(reports):
            if not used[j] and overlap((s["start_s"], s["end_s"]), (r["start_s"], r["end_s"])) > 0.5:
                used[j] = True
                exact += r.get("meaning") == s["message"]
                latency.append(r["decoded_at_s"] - s["end_s"])
                break
    lat = np.array(latency) if latency else np.array([np.nan])
    return {"exact %": 100 * exact / len(sent), "decoded": len(latency), "spurious": used.count(False),
            "latency median s": float(np.median(lat)), "latency max s": float(np.max(lat))}


def replay(rec: Path, binary: Path, model: Path, stride_s: float) -> dict:
    summary = json.loads((rec / "summary.json").read_text())
    out = {}
    for i, rx in enumerate(summary["receivers"]):
        run = subprocess.run([str(binary), "listen", "--replay", str(rec / f"rx{i}.jsonl"), "--model", str(model),
                              "--stride", str(stride_s), "--log", "error"], capture_output=True, text=True, check=True)
        reports = [json.loads(line) for line in run.stdout.splitlines() if line.startswith("{")]
        out[f"{rx['placement']['range_m']:.1f} m"] = score_reports(summary["sent"], reports)
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recording", type=Path, help="directory written by `swarmsign demo --record`")
    ap.add_argument("--model", type=Path, default=Path("models/trajdecoder.onnx"))
    ap.add_argument("--codebook", type=Path, default=Path("configs/codebook.toml"))
    ap.add_argument("--stride", type=float, default=0.5, help="seconds between windows (the live decoder's)")
    ap.add_argument("--listen", type=Path, metavar="BINARY", help="also score `BINARY listen --replay` on each recording")
    a = ap.parse_args(argv)
    results = [("windows", analyse(a.recording, a.model, a.codebook, a.stride))]
    if a.listen:
        results.append(("listen", replay(a.recording, a.listen, a.model, a.stride)))
    for what, res in results:
        for rng, v in res.items():
            print(what, rng, "  ".join(f"{k}: {x:.2f}" if isinstance(x, float) else f"{k}: {x}" for k, x in v.items()))


if __name__ == "__main__":
    main()
