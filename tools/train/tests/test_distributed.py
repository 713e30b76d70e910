"""train.py under torchrun (distributed.py): two CPU ranks (gloo) stay in step and train the steps one
process trains, on fixed shards (with a resume between the epochs) and on online data (each rank
generating its share with --shard K/N, and a rank without rows in a batch); the ranks' losses add up
to the batch's; campaign.py's --nproc.

The runs use Adam with L2 weight decay and no gradient clipping: Adam's step barely changes when
every gradient is scaled by one factor, but the decay term in the gradient does not scale with it,
so a DDP gradient off by the factor WORLD (averaged instead of summed) moves the weights elsewhere."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

import campaign
import distributed
import train
from model import LossWeights, losses
from paths import REPO
from swarmsign_data import load_dataset

KIT = Path(__file__).resolve().parents[1]
RECIPE = [str(KIT / "config" / "smoke.py"), "--device=cpu", "--batch_size=16", "--dropout=0.0", "--optimizer=adam",
          "--weight_decay=0.1", "--grad_clip=0"]
LOSSES = ("loss_total", "loss_cls", "loss_seg", "loss_size", "loss_normal")

FAKE_GENERATOR = '''#!{python}
"""`swarmsign dataset` stand-in: sample i of seed s is sample (s + i) mod n of {source}, so that a
sample does not depend on the shard layout (as the generator's does not); writes the manifest and
the shard files --shard K/N owns, and logs each call's --shard, samples and shard_size."""
import json, math, sys, tomllib
from pathlib import Path
import numpy as np
from safetensors.numpy import save_file
sys.path.insert(0, {kit!r})
from swarmsign_data import load_dataset
rest = [a for a in sys.argv[2:] if a != "--quiet"]  # argv: dataset --config C --out O --quiet [--shard K/N]
args = dict(zip(rest[::2], rest[1::2]))
d = tomllib.load(open(args["--config"], "rb"))["dataset"]
seed, samples, size = d["seed"], d["samples"], d["shard_size"]
k, n = map(int, args.get("--shard", "0/1").split("/"))
src = load_dataset({source!r})
out = Path(args["--out"])
out.mkdir()
count = math.ceil(samples / size)
shards = [{{"file": f"shard-{{j:05}}-of-{{count:05}}.safetensors", "first": j * size,
            "samples": min(size, samples - j * size)}} for j in range(count)]
(out / "manifest.json").write_text(json.dumps({{**src.metadata["manifest"], "seed": seed, "samples": samples,
                                                "shards": shards}}))
for j in range(k, count, n):
    e = shards[j]
    i = (seed + np.arange(e["first"], e["first"] + e["samples"])) % len(src)
    arrays = {{"poses": src.poses[i], "class": src.cls[i], "seg": src.seg[i], "size": src.size[i],
              "normal": src.normal[i], "completeness": src.completeness[i], "snr": src.snr[i],
              "t_exec_s": src.t_exec_s[i]}}
    meta = {{"format": "swarmsign-dataset", "seed": str(seed), "first_sample": str(e["first"]),
            "samples": str(e["samples"]), "shard": str(j), "config": src.metadata["config"]}}
    save_file(arrays, str(out / e["file"]), metadata=meta)
with open({log!r}, "a") as f:
    f.write(f"{{args.get('--shard', '-')}} {{samples}} {{size}}\\n")
'''


def _torchrun(args: list[str], ranks: int = 2) -> None:
    """train.py on `ranks` CPU processes; fails the test with the ranks' output if the run fails."""
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={ranks}",
           str(KIT / "train.py"), *args]
    run = subprocess.run(cmd, cwd=KIT, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-6000:]


def _rows(out: Path) -> list[dict]:
    with (out / "metrics.csv").open() as f:
        return list(csv.DictReader(f))


def _same_training(one: Path, two: Path, val_poses: np.ndarray) -> None:
    """The two-rank run `two` is in step and ends where the one-process run `one` does."""
    ckpt = torch.load(two / "ckpt.pt", weights_only=False)
    assert not any(k.startswith("module.") for k in ckpt["model"]), "a checkpoint holds the bare model's keys"
    model = train.model_from(ckpt, "cpu")
    info = json.loads((two / "train_info.json").read_text())
    # (a) in step: both ranks' weights at the end are bit for bit the weights rank 0 saved
    assert info["rank_params_sha256"] == [distributed.params_digest(model)] * 2
    # (b) the steps of one process: the same losses every epoch and the same model at the end
    rows_one, rows_two = _rows(one), _rows(two)
    assert [r["epoch"] for r in rows_two] == [r["epoch"] for r in rows_one]
    for a, b in zip(rows_one, rows_two):
        for k in LOSSES:
            assert float(b[k]) == pytest.approx(float(a[k]), rel=1e-5), (a["epoch"], k)
    single = train.predict(train.model_from(torch.load(one / "ckpt.pt", weights_only=False), "cpu"), val_poses)
    double = train.predict(model, val_poses)
    for k in ("class_logits", "size", "normal"):
        np.testing.assert_allclose(double[k], single[k], atol=1e-4, err_msg=k)
    assert info["train_samples"] == json.loads((one / "train_info.json").read_text())["train_samples"]


def test_the_ranks_losses_add_up_to_the_whole_batch():
    g = torch.Generator().manual_seed(3)
    n, length = 12, 8
    unit = lambda: torch.nn.functional.normalize(torch.randn(n, 3, generator=g))  # noqa: E731
    out = {"class_logits": torch.randn(n, 10, generator=g), "seg_logits": torch.randn(n, length, 10, generator=g),
           "size": torch.rand(n, generator=g), "normal": unit()}
    batch = {"class": torch.tensor([0, 3, 5, 0, 1, 0, 9, 2, 0, 0, 4, 7]), "size": torch.rand(n, generator=g),
             "seg": torch.randint(0, 10, (n, length), generator=g), "normal": unit()}
    whole = losses(out, batch, LossWeights(), label_smoothing=0.1)
    totals = (n, (batch["class"] > 0).sum())
    parts = [losses({k: v[rows] for k, v in out.items()}, {k: v[rows] for k, v in batch.items()}, LossWeights(),
                    label_smoothing=0.1, totals=totals) for rows in (slice(0, 5), slice(5, None))]  # uneven shares
    for k, v in whole.items():
        assert float(parts[0][k] + parts[1][k]) == pytest.approx(float(v), rel=1e-6), k


def test_two_ranks_train_the_steps_of_one_process_and_resume(synthetic_dir, tmp_path):
    data = [f"--train_dir={synthetic_dir}"]
    train.main(RECIPE + data + [f"--out_dir={tmp_path / 'one'}"])
    # two ranks: epoch 1, then a resume (rank 0 reads the checkpoint for both) for epoch 2
    two = tmp_path / "two"
    _torchrun(RECIPE + data + [f"--out_dir={two}", "--max_epochs=1"])
    _torchrun(RECIPE + data + [f"--out_dir={two}", "--init_from=resume"])
    assert sorted(p.name for p in two.iterdir()) == ["best.pt", "ckpt.pt", "metrics.csv", "train_info.json"]
    _same_training(tmp_path / "one", two, load_dataset(synthetic_dir, shards=[3]).poses)


def test_two_ranks_generate_a_share_each_of_the_online_set(synthetic_dir, tmp_path):
    log = tmp_path / "generator.log"
    fake = tmp_path / "swarmsign"
    fake.write_text(FAKE_GENERATOR.format(python=sys.executable, source=str(synthetic_dir), kit=str(KIT),
                                          log=str(log)))
    fake.chmod(0o755)
    tiny = REPO / "configs" / "dataset" / "tiny.toml"  # shard_size 64: one file per part for one process
    # batch_size 1: at every step one rank holds none of the batch and steps on a placeholder row
    common = RECIPE + [f"--online_config={tiny},{tiny}", "--online_samples=60", "--online_seed_base=5",
                       f"--swarmsign_bin={fake}", f"--val_dir={synthetic_dir}", "--val_shards=3", "--max_epochs=1",
                       "--batch_size=1"]
    train.main(common + [f"--out_dir={tmp_path / 'one'}"])
    one_calls = log.read_text().split("\n")[:-1]
    log.unlink()
    _torchrun(common + [f"--out_dir={tmp_path / 'two'}"])
    # a mix of two parts of 30: one process generates each whole; each rank its half, in a file of its own
    assert sorted(one_calls) == ["- 30 64"] * 2
    assert sorted(log.read_text().split("\n")[:-1]) == ["0/2 30 15"] * 2 + ["1/2 30 15"] * 2
    assert not any(p.name.startswith("online") for p in (tmp_path / "two").iterdir()), "no set left on disk"
    _same_training(tmp_path / "one", tmp_path / "two", load_dataset(synthetic_dir, shards=[3]).poses)


def test_the_campaign_launches_train_py_under_torchrun():
    plain = campaign.train_command(0, 30, None)
    launched = campaign.train_command(0, 30, None, nproc=4)
    assert launched == [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=4",
                        *plain[1:]]
