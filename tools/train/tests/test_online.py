"""Online data (train.py online_config): the TOML copy with the epoch's seed, a fresh set every
epoch, the data cursor across a resume, nothing left on disk. A fake generator stands in for the
Rust binary: it copies the synthetic set with the seed of the TOML it is given stamped into the
manifest and the shards (what the loader checks), in a process that starts fast."""

from __future__ import annotations

import csv
import sys
import tomllib
from pathlib import Path

import pytest

import online
import train
from paths import REPO

KIT = Path(__file__).resolve().parents[1]
FAKE_GENERATOR = """
import json, sys, tomllib
from pathlib import Path
from safetensors.numpy import load_file, safe_open, save_file
src, toml, out = Path(sys.argv[1]), sys.argv[2], Path(sys.argv[3])
seed = tomllib.load(open(toml, "rb"))["dataset"]["seed"]
out.mkdir()
manifest = json.loads((src / "manifest.json").read_text())
for e in manifest["shards"]:
    with safe_open(str(src / e["file"]), framework="numpy") as f:
        meta = f.metadata()
    save_file(load_file(str(src / e["file"])), str(out / e["file"]), metadata={**meta, "seed": str(seed)})
(out / "manifest.json").write_text(json.dumps({**manifest, "seed": seed}))
"""


def test_the_toml_copy_replaces_the_seed_and_the_sample_count_only():
    text = (REPO / "configs" / "dataset" / "train.toml").read_text()
    copy = online.with_seed_and_samples(text, seed=1_000_003, samples=500)
    a, b = tomllib.loads(text), tomllib.loads(copy)
    assert b["dataset"] == {**a["dataset"], "seed": 1_000_003, "samples": 500}
    assert {k: v for k, v in b.items() if k != "dataset"} == {k: v for k, v in a.items() if k != "dataset"}
    assert "# [Hz] onboard RGB pose estimator rate" in copy, "comments stay"
    with pytest.raises(ValueError, match="seed"):
        online.with_seed_and_samples("[dataset]\nname = 'x'\nsamples = 3\n[walk]\nseed = 1\n", 5, 3)


def test_a_fresh_seed_every_epoch_and_resume_goes_on_with_the_next(synthetic_dir, tmp_path, monkeypatch):
    monkeypatch.setattr(online, "command", lambda binary, config, out: [sys.executable, "-c", FAKE_GENERATOR,
                                                                         str(synthetic_dir), str(config), str(out)])
    loaded = []  # the seed of each set the run trained on, as its shards say
    load_dataset = online.load_dataset

    def spy(directory):
        ds = load_dataset(directory)
        loaded.append(int(ds.metadata["seed"]))
        return ds

    monkeypatch.setattr(online, "load_dataset", spy)
    out = tmp_path / "run"
    common = [str(KIT / "config" / "smoke.py"), f"--out_dir={out}", "--batch_size=30", "--max_epochs=3",
              f"--online_config={REPO / 'configs' / 'dataset' / 'tiny.toml'}", "--online_seed_base=500",
              f"--val_dir={synthetic_dir}", "--val_shards=3"]
    # stopped after epoch 1 while epoch 2's set is being generated: the generator is stopped, the set removed
    stop_reason = train.stop_reason
    monkeypatch.setattr(train, "stop_reason", lambda state, cfg, *_: "test stop" if state["epoch"] == 1 else "")
    info = train.main(common)
    assert info["train_samples"] == 120 and not (out / "online").exists()
    monkeypatch.setattr(train, "stop_reason", stop_reason)
    info = train.main(common + ["--init_from=resume"])
    assert info["state"]["epoch"] == 3 and info["state"]["data_cursor"] == 3
    with (out / "metrics.csv").open() as f:
        assert [int(r["data_seed"]) for r in csv.DictReader(f)] == [500, 501, 502]
    assert loaded == [500, 501, 502]
    assert not (out / "online").exists(), "no set left on disk"


def test_a_mix_generates_every_part_each_epoch_with_its_own_seed(synthetic_dir, tmp_path, monkeypatch):
    calls = []  # (seed, samples) of every generation, as the TOML copies say

    def fake(binary, config, out):
        d = tomllib.loads(Path(config).read_text())["dataset"]
        calls.append((d["seed"], d["samples"]))
        return [sys.executable, "-c", FAKE_GENERATOR, str(synthetic_dir), str(config), str(out)]

    monkeypatch.setattr(online, "command", fake)
    tiny = REPO / "configs" / "dataset" / "tiny.toml"
    transits = tmp_path / "transits.toml"
    transits.write_text(tiny.read_text() + "\n[walk]\ntransit_share = 0.5\n")
    data = online.OnlineData(f"{tiny},{transits}", 1000, 70, "", tmp_path / "work", shares=(3, 1))
    assert data.counts == [750, 250]
    one = len(online.load_dataset(synthetic_dir))
    first = data.take(0, prefetch=True)
    second = data.take(1, prefetch=False)
    data.close()
    # epoch c, part j: seed 70 + 2c + j; both parts of an epoch in its set
    assert calls == [(70, 750), (71, 250), (72, 750), (73, 250)]
    assert len(first) == len(second) == 2 * one
    assert first.poses.shape[1:] == (first.window, 9)
    assert not (tmp_path / "work").exists()


def test_a_mix_refuses_parts_in_different_boxes_and_bad_shares(tmp_path):
    tiny = REPO / "configs" / "dataset" / "tiny.toml"
    narrow = tmp_path / "narrow.toml"
    narrow.write_text(tiny.read_text() + "\n[walk]\nbounds_x_m = [-3.0, 3.0]\n")
    with pytest.raises(ValueError, match="position box"):
        online.OnlineData(f"{tiny},{narrow}", 100, 0, "", tmp_path / "w1")
    with pytest.raises(ValueError, match="one positive share per"):
        online.OnlineData(f"{tiny},{tiny}", 100, 0, "", tmp_path / "w2", shares=(1,))
    assert online.split_samples(30000, [0.7, 0.3]) == [21000, 9000]
    assert sum(online.split_samples(1001, [1, 1, 1])) == 1001
