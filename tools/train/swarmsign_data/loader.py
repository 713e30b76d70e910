"""Load swarmsign dataset shards written by `swarmsign dataset` (src/dataset/shard.rs).

Layout (DESIGN.md, "Dataset shards"), per shard of n samples and windows of L poses:

    poses         f32 (n, L, 9)  position x, y, z (observer frame: x right, y down, z depth; m),
                                 then R6D = r00, r10, r20, r01, r11, r21: the first two columns of the
                                 rotation body (FLU) -> observer, column-major
    class         u8  (n,)       0 = non-communicative, 1..9 = kineme class
    seg           u8  (n, L)     per-pose class id (0 on random walk and hover)
    size          f32 (n,)       kineme size (largest distance between two path points; m), 0 for class 0
    normal        f32 (n, 3)     unit normal of the kineme plane (observer frame), zero for class 0
    completeness  f32 (n,)       Phi_r = (seg == class).sum() / (t_exec_s * rate_hz), 0 for class 0
    snr           f32 (n,)       true kineme size / observed size, NaN for class 0
    t_exec_s      f32 (n,)       kineme duration (s), 0 for class 0

The folder's manifest.json lists the shards; every shard's metadata repeats the config, seed and
generator version, and holds the shard's rejection counts.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from safetensors.numpy import load_file, safe_open

CLASS_NAMES = (
    "none", "square", "circle", "triangle", "spiral",
    "star", "heart", "lemniscate", "lissajous", "rose",
)

TENSORS = ("poses", "class", "seg", "size", "normal", "completeness", "snr", "t_exec_s")
DTYPES = {
    "poses": np.float32, "class": np.uint8, "seg": np.uint8, "size": np.float32,
    "normal": np.float32, "completeness": np.float32, "snr": np.float32, "t_exec_s": np.float32,
}
FORMAT = "swarmsign-dataset"


@dataclass
class Dataset:
    """Column arrays of a set of samples plus the metadata they came with."""

    poses: np.ndarray         # (N, L, 9) f32
    cls: np.ndarray           # (N,) u8  (`class` in the files; a Python keyword)
    seg: np.ndarray           # (N, L) u8
    size: np.ndarray          # (N,) f32
    normal: np.ndarray        # (N, 3) f32
    completeness: np.ndarray  # (N,) f32
    snr: np.ndarray           # (N,) f32
    t_exec_s: np.ndarray      # (N,) f32
    metadata: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.cls.shape[0])

    @property
    def window(self) -> int:
        return int(self.poses.shape[1])

    @property
    def communicative(self) -> np.ndarray:
        """Mask (N,) of samples with a kineme (their size, normal and SNR are defined)."""
        return self.cls > 0

    def config(self) -> dict:
        """The generator config (parsed from the metadata)."""
        return json.loads(self.metadata["config"])

    def rejections(self) -> list[dict]:
        """Attempt outcomes per class id, summed over the loaded shards."""
        return self.metadata.get("rejections_total", [])

    def batch(self, index) -> dict:
        """The samples at `index` (int, slice or array) as a dict of arrays, keys as in the files."""
        return {
            "poses": self.poses[index], "class": self.cls[index], "seg": self.seg[index],
            "size": self.size[index], "normal": self.normal[index],
            "completeness": self.completeness[index], "snr": self.snr[index],
            "t_exec_s": self.t_exec_s[index],
        }


def _check(arrays: dict, path: Path) -> None:
    missing = [k for k in TENSORS if k not in arrays]
    if missing:
        raise ValueError(f"{path}: missing tensors {missing}")
    for k, dt in DTYPES.items():
        if arrays[k].dtype != dt:
            raise ValueError(f"{path}: {k} has dtype {arrays[k].dtype}, expected {np.dtype(dt)}")
    n, length, dim = arrays["poses"].shape
    if dim != 9:
        raise ValueError(f"{path}: poses must be (n, L, 9), got {arrays['poses'].shape}")
    shapes = {"class": (n,), "seg": (n, length), "size": (n,), "normal": (n, 3),
              "completeness": (n,), "snr": (n,), "t_exec_s": (n,)}
    for k, shape in shapes.items():
        if arrays[k].shape != shape:
            raise ValueError(f"{path}: {k} has shape {arrays[k].shape}, expected {shape}")


def load_shard(path: str | Path) -> Dataset:
    """One shard file."""
    path = Path(path)
    with safe_open(str(path), framework="numpy") as f:
        metadata = dict(f.metadata() or {})
    if metadata.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} shard (format = {metadata.get('format')!r})")
    arrays = load_file(str(path))
    _check(arrays, path)
    metadata["rejections_total"] = json.loads(metadata.get("rejections", '{"per_class": []}'))["per_class"]
    return Dataset(
        poses=arrays["poses"], cls=arrays["class"], seg=arrays["seg"], size=arrays["size"],
        normal=arrays["normal"], completeness=arrays["completeness"], snr=arrays["snr"],
        t_exec_s=arrays["t_exec_s"], metadata=metadata,
    )


def _sum_rejections(a: list[dict], b: list[dict]) -> list[dict]:
    if not a:
        return [dict(x) for x in b]
    return [{k: x[k] + y[k] for k in x} for x, y in zip(a, b)]


def load_dataset(directory: str | Path, shards: list[int] | None = None) -> Dataset:
    """Every shard listed in `directory/manifest.json` (or the given shard indices), concatenated
    in sample order. Fails if a listed shard is missing or disagrees with the manifest."""
    directory = Path(directory)
    manifest = json.loads((directory / "manifest.json").read_text())
    if manifest.get("format") != FORMAT:
        raise ValueError(f"{directory}: manifest format is {manifest.get('format')!r}, expected {FORMAT}")
    entries = manifest["shards"]
    if shards is not None:
        entries = [entries[i] for i in shards]
    parts = []
    for e in entries:
        path = directory / e["file"]
        if not path.exists():
            raise FileNotFoundError(f"{path}: listed in the manifest but missing (generated with --shard?)")
        d = load_shard(path)
        if len(d) != e["samples"] or int(d.metadata["first_sample"]) != e["first"]:
            raise ValueError(f"{path}: holds {len(d)} samples from {d.metadata['first_sample']}, "
                             f"manifest says {e['samples']} from {e['first']}")
        if int(d.metadata["seed"]) != manifest["seed"]:
            raise ValueError(f"{path}: seed {d.metadata['seed']} differs from the manifest's {manifest['seed']}")
        parts.append(d)
    if not parts:
        raise ValueError(f"{directory}: no shards selected")
    rejections: list[dict] = []
    for d in parts:
        rejections = _sum_rejections(rejections, d.metadata["rejections_total"])
    metadata = {k: v for k, v in parts[0].metadata.items() if k not in ("shard", "first_sample", "samples", "rejections")}
    metadata["rejections_total"] = rejections
    metadata["manifest"] = manifest
    cat = lambda name: np.concatenate([getattr(d, name) for d in parts])  # noqa: E731
    return Dataset(
        poses=cat("poses"), cls=cat("cls"), seg=cat("seg"), size=cat("size"), normal=cat("normal"),
        completeness=cat("completeness"), snr=cat("snr"), t_exec_s=cat("t_exec_s"), metadata=metadata,
    )


def r6d_to_matrix(r6d: np.ndarray) -> np.ndarray:
    """(..., 6) R6D -> (..., 3, 3) rotation matrices (Gram-Schmidt; Zhou et al. 2019)."""
    a = r6d[..., 0:3]
    b = r6d[..., 3:6]
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b - a * np.sum(a * b, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    c = np.cross(a, b)
    return np.stack([a, b, c], axis=-1)
