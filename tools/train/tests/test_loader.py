"""The loader on real shards written by the Rust generator.

Two sources: the tiny set that `cargo test --test dataset` writes to target/test-shards/tiny, and,
when the binary is built (target/debug or target/release), a fresh set generated here with
`swarmsign dataset`. Each test skips, saying why, when its source is missing.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT / "tools" / "train"))

from swarmsign_data import CLASS_NAMES, load_dataset, load_shard, r6d_to_matrix  # noqa: E402

TINY = ROOT / "target" / "test-shards" / "tiny"


def _check_dataset(ds, rate_hz: float = 30.0) -> None:
    n = len(ds)
    assert ds.poses.shape == (n, 360, 9) and ds.poses.dtype == np.float32
    assert ds.seg.shape == (n, 360) and ds.seg.dtype == np.uint8
    assert set(np.unique(ds.cls)) <= set(range(10))
    none = ~ds.communicative
    assert none.any() and ds.communicative.any()
    # Class 0: no kineme sample, no size, no normal, SNR undefined.
    assert (ds.seg[none] == 0).all()
    assert (ds.size[none] == 0).all() and (ds.normal[none] == 0).all() and np.isnan(ds.snr[none]).all()
    # Kineme windows: seg holds only 0 and the class, completeness agrees with seg.
    c = ds.communicative
    hits = (ds.seg == ds.cls[:, None]).sum(axis=1)
    assert ((ds.seg == 0) | (ds.seg == ds.cls[:, None])).all()
    phi = hits[c] / np.round(ds.t_exec_s[c] * rate_hz)
    np.testing.assert_allclose(phi, ds.completeness[c], atol=1e-6)
    assert (ds.completeness[c] > 0).all() and (ds.completeness[c] <= 1).all()
    np.testing.assert_allclose(np.linalg.norm(ds.normal[c], axis=1), 1.0, atol=1e-5)
    assert (ds.snr[c] >= 0.1).all()
    # Orientation: R6D gives proper rotations.
    r = r6d_to_matrix(ds.poses[:5, :, 3:].astype(np.float64))
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(ds.poses[:, :, 3:6], axis=-1), 1.0, atol=1e-4)


def test_tiny_set_written_by_the_rust_tests():
    if not (TINY / "manifest.json").exists():
        pytest.skip(f"{TINY} missing: run `cargo test --test dataset` first (it writes the shards)")
    ds = load_dataset(TINY)
    manifest = json.loads((TINY / "manifest.json").read_text())
    assert len(ds) == manifest["samples"] == 300
    assert ds.config()["dataset"]["seed"] == manifest["seed"]
    _check_dataset(ds)
    rej = ds.rejections()
    assert len(rej) == 10 and sum(r["accepted"] for r in rej) == 300
    # Shards concatenate in sample order: shard 1 alone equals its slice of the whole.
    first = manifest["shards"][1]
    one = load_shard(TINY / first["file"])
    np.testing.assert_array_equal(one.poses, ds.poses[first["first"]:first["first"] + first["samples"]])
    assert CLASS_NAMES[0] == "none" and len(CLASS_NAMES) == 10


def _binary() -> Path | None:
    """The most recently built swarmsign binary (a stale release build must not win)."""
    built = [b for b in (ROOT / "target" / p / "swarmsign" for p in ("release", "debug")) if b.exists()]
    return max(built, key=lambda b: b.stat().st_mtime, default=None)


def test_binary_generates_a_set_the_loader_reads(tmp_path):
    binary = _binary()
    if binary is None:
        pytest.skip("target/{debug,release}/swarmsign not built: run `cargo build`")
    config = tmp_path / "small.toml"
    config.write_text('[dataset]\nname = "small"\nsamples = 40\nseed = 5\nshard_size = 16\n')
    out = tmp_path / "data"
    # Two shares generated separately must make up the whole set.
    for k in (1, 0):
        subprocess.run([str(binary), "dataset", "--config", str(config), "--out", str(out),
                        "--shard", f"{k}/2"], check=True, capture_output=True)
    ds = load_dataset(out)
    assert len(ds) == 40
    _check_dataset(ds)
    whole = tmp_path / "whole"
    subprocess.run([str(binary), "dataset", "--config", str(config), "--out", str(whole)],
                   check=True, capture_output=True)
    for f in sorted(p.name for p in whole.iterdir()):
        assert (whole / f).read_bytes() == (out / f).read_bytes(), f"{f} differs between sharded and whole runs"


def test_corrupt_shard_is_refused(tmp_path):
    if not (TINY / "manifest.json").exists():
        pytest.skip(f"{TINY} missing: run `cargo test --test dataset` first")
    manifest = json.loads((TINY / "manifest.json").read_text())
    (tmp_path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(FileNotFoundError, match="missing"):
        load_dataset(tmp_path)
