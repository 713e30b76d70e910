"""The model (shapes, features, heads, losses), the configurator, and a CPU smoke run of train.py."""

from __future__ import annotations

import csv
import itertools
from pathlib import Path

import numpy as np
import pytest
import torch

import train
from configurator import configure
from export import example_windows
from model import FEATURE_DIMS, DecoderConfig, LossWeights, TrajDecoder, losses, sinusoidal_encoding

KIT = Path(__file__).resolve().parents[1]
TINY = dict(d_model=16, n_head=2, n_layer=1, d_ff=32, d_head=16, dropout=0.0)


def _poses(b: int = 2) -> torch.Tensor:
    return torch.from_numpy(example_windows(b, 360, seed=3))


def test_output_shapes_and_unit_normal():
    torch.manual_seed(0)
    model = TrajDecoder(DecoderConfig()).eval()  # the default size
    out = model(_poses(3))
    assert out["class_logits"].shape == (3, 10)
    assert out["seg_logits"].shape == (3, 360, 10)
    assert out["size"].shape == (3,)
    assert out["normal"].shape == (3, 3)
    torch.testing.assert_close(out["normal"].norm(dim=-1), torch.ones(3))
    assert model.pos_enc.shape == (1, 360 // 4 + 1, 64)  # L / k tokens plus [CLS]


def test_features_relative_normalised_and_orientation():
    cfg = DecoderConfig(pos_min=(-6, -6, 0), pos_max=(6, 6, 7), **TINY)
    model = TrajDecoder(cfg)
    poses = _poses(2)
    poses[0, 0, :3] = torch.tensor([-6.0, 6.0, 0.0])  # extrema map to -1 / +1
    f = model.features(poses)
    assert f.shape == (2, 360, 12)
    torch.testing.assert_close(f[0, 0, 0:3], torch.tensor([-1.0, 1.0, -1.0]))
    torch.testing.assert_close(f[:, 0, 3:6], torch.zeros(2, 3))       # relpos of the first pose
    torch.testing.assert_close(f[:, 5, 3:6], poses[:, 5, :3] - poses[:, 0, :3])
    torch.testing.assert_close(f[..., 6:], poses[..., 3:])             # R6D as given


@pytest.mark.parametrize("features", [c for r in (1, 2, 3) for c in itertools.combinations(FEATURE_DIMS, r)])
def test_every_input_ablation_builds_and_runs(features):
    cfg = DecoderConfig(features=features, **TINY)
    model = TrajDecoder(cfg).eval()
    assert model.embed.in_channels == sum(FEATURE_DIMS[f] for f in features)
    assert model(_poses(1))["seg_logits"].shape == (1, 360, 10)


def test_bad_config_is_refused():
    with pytest.raises(ValueError):
        DecoderConfig(features=("velocity",))
    with pytest.raises(ValueError):
        DecoderConfig(window=361)
    with pytest.raises(ValueError):
        DecoderConfig(d_model=30, n_head=4)


def test_sinusoidal_encoding_values():
    pe = sinusoidal_encoding(5, 8)
    assert pe.shape == (5, 8)
    assert torch.allclose(pe[0], torch.tensor([0.0, 1.0] * 4))
    assert torch.isclose(pe[3, 2], torch.tensor(np.sin(3 / 10000 ** (2 / 8)), dtype=torch.float32))


def _batch(b: int = 4) -> dict:
    g = torch.Generator().manual_seed(0)
    cls = torch.tensor([0, 3, 5, 0])
    n = torch.nn.functional.normalize(torch.randn(b, 3, generator=g), dim=-1) * (cls > 0)[:, None]
    return {"class": cls, "seg": torch.randint(0, 10, (b, 360), generator=g),
            "size": torch.tensor([0.0, 0.5, 0.2, 0.0]), "normal": n}


def test_losses_follow_the_paper_and_mask_non_communicative():
    torch.manual_seed(0)
    model = TrajDecoder(DecoderConfig(**TINY)).eval()
    batch = _batch()
    out = model(_poses(4))
    l = losses(out, batch, LossWeights())
    comm = batch["class"] > 0
    torch.testing.assert_close(l["size"], (out["size"][comm] - batch["size"][comm]).abs().mean())
    torch.testing.assert_close(l["normal"], (1 - (out["normal"][comm] * batch["normal"][comm]).sum(-1)).mean())
    torch.testing.assert_close(l["cls"], torch.nn.functional.cross_entropy(out["class_logits"], batch["class"]))
    torch.testing.assert_close(l["total"], l["cls"] + l["seg"] + l["size"] + l["normal"])
    # labels of non-communicative windows do not matter for size and normal
    other = dict(batch, size=batch["size"] + 9 * (~comm), normal=batch["normal"] + (~comm)[:, None])
    l2 = losses(out, other, LossWeights())
    torch.testing.assert_close(l2["size"], l["size"])
    torch.testing.assert_close(l2["normal"], l["normal"])
    # the perfect normal costs nothing; a weight of 0 switches a head off
    perfect = dict(batch, normal=out["normal"].detach())
    assert losses(out, perfect, LossWeights())["normal"].abs() < 1e-6
    off = losses(out, batch, LossWeights(size=0.0, normal=0.0))
    torch.testing.assert_close(off["total"], l["cls"] + l["seg"])


def test_configurator_types_and_unknown_keys(tmp_path):
    cfg = {"batch_size": 128, "learning_rate": 1e-3, "features": ("pos",), "train_shards": "", "amp": True}
    f = tmp_path / "c.py"
    f.write_text("# why\nbatch_size = 16\n")
    configure(cfg, [str(f), "--learning_rate=1", "--features=['relpos','orient']", "--train_shards=9", "--amp=False"])
    assert cfg == {"batch_size": 16, "learning_rate": 1.0, "features": ("relpos", "orient"), "train_shards": "9",
                   "amp": False}
    with pytest.raises(KeyError):
        configure(cfg, ["--batch_sise=3"])
    with pytest.raises(TypeError):
        configure(cfg, ["--batch_size=0.5"])
    (tmp_path / "bad.py").write_text("nonsense_key = 1\n")
    with pytest.raises(KeyError):
        configure(cfg, [str(tmp_path / "bad.py")])


def test_position_extrema_from_the_dataset_config():
    dcfg = {"walk": {"bounds_x_m": [-6, 6], "bounds_y_m": [-6, 6], "bounds_z_m": [0.3, 7]},
            "kineme": {"size_m": [0.01, 1.0], "centre_x_m": [-5, 5], "centre_y_m": [-5.5, 5], "centre_z_m": [0.5, 6.5]}}
    lo, hi = train.position_extrema(dcfg)
    assert lo == (-6, -6.5, -0.5) and hi == (6, 6, 7.5)


def _rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_smoke_training_checkpoints_log_and_resume(synthetic_dir, tmp_path):
    out = tmp_path / "run"
    common = [str(KIT / "config" / "smoke.py"), f"--train_dir={synthetic_dir}", f"--out_dir={out}", "--batch_size=16"]
    info = train.main(common)
    assert info["state"]["epoch"] == 2 and info["val_samples"] == 24 and info["train_samples"] == 96
    rows = _rows(out / "metrics.csv")
    assert [r["epoch"] for r in rows] == ["1", "2"]
    assert {"lr", "loss_total", "f1_classif", "f1_seg", "size_mae_m", "eg_mean_deg", "score", "wall_s"} <= set(rows[0])
    ckpt = torch.load(out / "best.pt", weights_only=False)
    assert {"model", "model_args", "config", "dataset_config", "state", "val_metrics"} <= set(ckpt)
    model = TrajDecoder(DecoderConfig(**ckpt["model_args"]))  # rebuilt from model_args alone
    model.load_state_dict(ckpt["model"])
    # same seed, same data: the same first epoch
    again = train.main(common + [f"--out_dir={tmp_path / 'again'}", "--max_epochs=1"])
    assert _rows(tmp_path / "again" / "metrics.csv")[0]["loss_total"] == rows[0]["loss_total"]
    # resume goes on from the last checkpoint
    info = train.main(common + ["--init_from=resume", "--max_epochs=3"])
    assert info["state"]["epoch"] == 3
    assert [r["epoch"] for r in _rows(out / "metrics.csv")] == ["1", "2", "3"]


def test_a_classif_only_run_picks_its_best_epoch_on_the_class_f1(synthetic_dir, tmp_path):
    out = tmp_path / "classif"
    train.main([str(KIT / "config" / "smoke.py"), f"--train_dir={synthetic_dir}", f"--out_dir={out}", "--batch_size=16",
                "--w_seg=0", "--w_size=0", "--w_normal=0"])
    for r in _rows(out / "metrics.csv"):
        assert float(r["score"]) == pytest.approx(float(r["f1_classif"]) / 100.0)


def test_explicit_validation_shards(synthetic_dir, tmp_path):
    info = train.main([str(KIT / "config" / "smoke.py"), f"--train_dir={synthetic_dir}", "--train_shards=0,1",
                       f"--val_dir={synthetic_dir}", "--val_shards=3", "--val_samples=20", "--max_epochs=1",
                       f"--out_dir={tmp_path}", "--batch_size=20"])
    assert info["train_samples"] == 60 and info["val_samples"] == 20


def test_finetune_starts_from_the_weights_with_a_fresh_optimiser(synthetic_dir, tmp_path):
    base = [str(KIT / "config" / "smoke.py"), f"--train_dir={synthetic_dir}", "--batch_size=16"]
    train.main(base + [f"--out_dir={tmp_path / 'base'}", "--max_epochs=1", "--d_model=24", "--n_head=3"])
    start = torch.load(tmp_path / "base" / "best.pt", weights_only=False)
    info = train.main(base + [f"--out_dir={tmp_path / 'tuned'}", "--init_from=finetune",
                              f"--init_ckpt={tmp_path / 'base' / 'best.pt'}", "--max_epochs=1"])
    # a fresh run of one epoch, but on the base model's architecture (its d_model, not smoke.py's)
    assert info["state"]["epoch"] == 1
    tuned = torch.load(tmp_path / "tuned" / "ckpt.pt", weights_only=False)
    assert tuned["model_args"] == start["model_args"] and tuned["model_args"]["d_model"] == 24
    # the weights moved from the base model's
    moved = [not torch.equal(tuned["model"][k], start["model"][k]) for k in start["model"] if "weight" in k]
    assert any(moved)
    with pytest.raises(ValueError, match="init_ckpt"):
        train.main(base + [f"--out_dir={tmp_path / 'x'}", "--init_from=finetune"])


def test_finetune_can_grow_the_start_model_by_identity_layers(synthetic_dir, tmp_path):
    base = [str(KIT / "config" / "smoke.py"), f"--train_dir={synthetic_dir}", "--batch_size=16"]
    train.main(base + [f"--out_dir={tmp_path / 'base'}", "--max_epochs=1"])
    start = torch.load(tmp_path / "base" / "best.pt", weights_only=False)
    train.main(base + [f"--out_dir={tmp_path / 'grown'}", "--init_from=finetune", "--grow_layers=3",
                       f"--init_ckpt={tmp_path / 'base' / 'best.pt'}", "--max_epochs=1", "--learning_rate=0"])
    grown = torch.load(tmp_path / "grown" / "ckpt.pt", weights_only=False)
    assert start["model_args"]["n_layer"] == 1 and grown["model_args"]["n_layer"] == 3
    # at learning rate 0 the old layer is the start model's and the new ones are still identities
    torch.testing.assert_close(grown["model"]["layers.0.ff.0.weight"], start["model"]["layers.0.ff.0.weight"])
    assert not grown["model"]["layers.2.ff.2.weight"].any()
    with pytest.raises(ValueError, match="grow_layers"):
        train.main(base + [f"--out_dir={tmp_path / 'x'}", "--grow_layers=3"])


def test_scaled_embedding_multiplies_the_patch_embedding():
    torch.manual_seed(0)
    plain = TrajDecoder(DecoderConfig(d_model=16, n_head=2, n_layer=1, d_ff=32, d_head=16))
    scaled = TrajDecoder(DecoderConfig(d_model=16, n_head=2, n_layer=1, d_ff=32, d_head=16, scale_embed=True))
    # the same as a plain model whose embedding weights are 4 (sqrt 16) times larger
    state = dict(scaled.state_dict())
    state["embed.weight"] = state["embed.weight"] * 4.0
    state["embed.bias"] = state["embed.bias"] * 4.0
    plain.load_state_dict(state)
    plain.eval(), scaled.eval()
    x = torch.randn(2, 360, 9)
    a, b = plain(x), scaled(x)
    for k in a:
        assert torch.allclose(a[k], b[k], atol=1e-5), k
