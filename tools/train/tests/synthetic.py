"""A synthetic dataset folder in the generator's format (manifest.json + safetensors shards), so the
kit's tests and timing runs do not depend on the Rust binary. Labels follow the generator's rules
(seg holds 0 and the class, completeness from seg, size / normal / SNR zero / NaN for class 0); the
poses are a walk with a planar loop over the kineme samples, not the generator's physics.

    python tests/synthetic.py OUT_DIR --samples 2000     # also usable from the command line
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
from safetensors.numpy import save_file

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from export import example_windows  # noqa: E402

CONFIG = {
    "dataset": {"name": "synthetic", "samples": 0, "seed": 7, "shard_size": 0, "max_attempts": 1},
    "sampling": {"rate_hz": 30.0, "window_s": 12.0, "min_completeness": 0.0, "centred_share": 0.2, "min_depth_m": 0.2},
    "kineme": {"size_m": [0.01, 1.0], "t_exec_s": [3.0, 12.0], "centre_x_m": [-5.0, 5.0],
               "centre_y_m": [-5.0, 5.0], "centre_z_m": [0.5, 6.0]},
    "walk": {"bounds_x_m": [-6.0, 6.0], "bounds_y_m": [-6.0, 6.0], "bounds_z_m": [0.3, 7.0]},
}


def make_arrays(n: int, first: int, seed: int, window: int = 360) -> dict[str, np.ndarray]:
    rng = np.random.default_rng([seed, first])
    cls = rng.integers(0, 10, n).astype(np.uint8)
    seg = np.zeros((n, window), np.uint8)
    size = np.zeros(n, np.float32)
    normal = np.zeros((n, 3), np.float32)
    completeness = np.zeros(n, np.float32)
    snr = np.full(n, np.nan, np.float32)
    t_exec = np.zeros(n, np.float32)
    poses = example_windows(n, window, seed=seed * 100003 + first)
    for i in np.flatnonzero(cls):
        length = int(rng.integers(90, 361))                          # 3..12 s at 30 Hz
        start = int(rng.integers(-length // 2, window - length // 2))
        lo, hi = max(start, 0), min(start + length, window)
        seg[i, lo:hi] = cls[i]
        t_exec[i] = length / 30.0
        completeness[i] = (hi - lo) / length
        size[i] = rng.uniform(0.01, 1.0)
        n_i = rng.normal(size=3)
        normal[i] = n_i / np.linalg.norm(n_i)
        snr[i] = rng.uniform(0.1, 1.0)
        # a loop of the labelled size in the labelled plane over the kineme samples
        u = np.cross(normal[i], [1.0, 0.0, 0.0] if abs(normal[i][0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(normal[i], u)
        phase = 2 * np.pi * (np.arange(lo, hi) - start) / length * int(cls[i])
        poses[i, lo:hi, :3] += (size[i] / 2) * (np.cos(phase)[:, None] * u + np.sin(phase)[:, None] * v)
    return {"poses": poses, "class": cls, "seg": seg, "size": size, "normal": normal,
            "completeness": completeness, "snr": snr, "t_exec_s": t_exec}


def write_dataset(out: str | Path, samples: int, shard_size: int = 1000, seed: int = 7) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    config = json.loads(json.dumps(CONFIG))
    config["dataset"].update(samples=samples, seed=seed, shard_size=shard_size)
    count = (samples + shard_size - 1) // shard_size
    shards = []
    rejections = json.dumps({"per_class": [{"accepted": 0, "snr_low": 0} for _ in range(10)]})
    for j in range(count):
        first, n = j * shard_size, min(shard_size, samples - j * shard_size)
        name = f"shard-{j:05}-of-{count:05}.safetensors"
        meta = {"format": "swarmsign-dataset", "seed": str(seed), "first_sample": str(first), "samples": str(n),
                "shard": str(j), "shard_count": str(count), "config": json.dumps(config),
                "rejections": rejections, "generator_version": "synthetic", "rate_hz": "30", "window": "360"}
        save_file(make_arrays(n, first, seed), str(out / name), metadata=meta)
        shards.append({"file": name, "first": first, "samples": n})
    manifest = {"format": "swarmsign-dataset", "generator_version": "synthetic", "name": "synthetic",
                "seed": seed, "samples": samples, "rate_hz": 30.0, "window": 360, "config": config,
                "shards": shards}
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--shard-size", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()
    print(write_dataset(a.out, a.samples, a.shard_size, a.seed))
