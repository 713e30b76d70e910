"""The recipe options of train.py: post-LN layers, label smoothing, AdamW, the warm-up + cosine
schedule (and its resume), and the checks that refuse a bad combination."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F

import export
import train
from model import DecoderConfig, LossWeights, TrajDecoder, losses
from optimisation import WarmupCosine, make_optimizer

KIT = Path(__file__).resolve().parents[1]
TINY = dict(d_model=16, n_head=2, n_layer=1, d_ff=32, d_head=16, dropout=0.0)


def test_post_ln_layers_share_the_parameters_and_old_checkpoints_stay_pre_ln():
    torch.manual_seed(0)
    pre = TrajDecoder(DecoderConfig(**TINY)).eval()
    post = TrajDecoder(DecoderConfig(norm_first=False, **TINY)).eval()
    post.load_state_dict(pre.state_dict())  # same names and shapes: only the order of operations differs
    x = torch.from_numpy(export.example_windows(2, 360, seed=1))
    assert not torch.allclose(pre(x)["class_logits"], post(x)["class_logits"])
    # the committed fixture predates the field and loads as the pre-LN model it was trained as
    model, ckpt = export.load_checkpoint(KIT / "fixtures" / "tiny_model.pt")
    assert "norm_first" not in ckpt["model_args"] and model.cfg.norm_first


def test_label_smoothing_changes_only_the_cross_entropies():
    torch.manual_seed(0)
    out = TrajDecoder(DecoderConfig(**TINY)).eval()(torch.from_numpy(export.example_windows(4, 360, seed=2)))
    g = torch.Generator().manual_seed(0)
    batch = {"class": torch.tensor([0, 3, 5, 0]), "seg": torch.randint(0, 10, (4, 360), generator=g),
             "size": torch.tensor([0.0, 0.5, 0.2, 0.0]), "normal": F.normalize(torch.randn(4, 3, generator=g), dim=-1)}
    plain, smooth = losses(out, batch, LossWeights()), losses(out, batch, LossWeights(), label_smoothing=0.1)
    torch.testing.assert_close(smooth["cls"], F.cross_entropy(out["class_logits"], batch["class"], label_smoothing=0.1))
    assert not torch.isclose(smooth["cls"], plain["cls"]) and not torch.isclose(smooth["seg"], plain["seg"])
    torch.testing.assert_close(smooth["size"], plain["size"])
    torch.testing.assert_close(smooth["normal"], plain["normal"])


def test_adamw_decays_matrices_and_kernels_only():
    model = TrajDecoder(DecoderConfig(**TINY))
    opt = make_optimizer(model, {"optimizer": "adamw", "learning_rate": 1e-3, "weight_decay": 0.05})
    assert isinstance(opt, torch.optim.AdamW)
    decayed, other = opt.param_groups
    assert decayed["weight_decay"] == 0.05 and all(p.dim() >= 2 for p in decayed["params"])
    assert other["weight_decay"] == 0.0 and all(p.dim() < 2 for p in other["params"])
    assert len(decayed["params"]) + len(other["params"]) == len(list(model.parameters()))


def _cosine(total: int = 12) -> WarmupCosine:
    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=0.0)
    return WarmupCosine(opt, peak=1e-3, floor=1e-5, warmup=4, total=total)


def test_cosine_warms_up_linearly_then_decays_to_the_floor_and_resumes():
    sched = _cosine()
    lrs = []
    for _ in range(14):
        lrs.append(sched.opt.param_groups[0]["lr"])
        sched.step()
    assert lrs[:4] == pytest.approx([0.25e-3, 0.5e-3, 0.75e-3, 1e-3])
    assert all(a > b for a, b in zip(lrs[4:12], lrs[5:12]))                        # decays
    assert lrs[8] == pytest.approx(1e-5 + 0.5 * (1e-3 - 1e-5))                     # half-way down at mid-decay
    assert lrs[12:] == pytest.approx([1e-5, 1e-5])                                 # held at the floor
    again = _cosine(total=99)
    again.load_state_dict(sched.state_dict())
    assert again.total == 12 and again.opt.param_groups[0]["lr"] == sched.opt.param_groups[0]["lr"]


def test_a_wall_time_cap_shortens_the_cosine_to_the_pace_of_the_first_epoch():
    sched = _cosine(total=1000)
    for _ in range(10):
        sched.step()
    sched.fit_budget(budget_s=300.0, wall_s=60.0)  # 10 steps a minute, 5 minutes
    assert sched.total == 50
    sched.fit_budget(budget_s=6000.0, wall_s=60.0)  # never longer than max_epochs allow
    assert sched.total == 50


def _rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_recipe_options_train_and_a_stopped_cosine_run_resumes_where_it_was(synthetic_dir, tmp_path, monkeypatch):
    common = [str(KIT / "config" / "smoke.py"), f"--train_dir={synthetic_dir}", "--batch_size=16", "--max_epochs=3",
              "--norm_first=False", "--optimizer=adamw", "--weight_decay=0.05", "--schedule=cosine",
              "--warmup_steps=3", "--learning_rate=2e-3", "--label_smoothing=0.1"]
    straight = train.main(common + [f"--out_dir={tmp_path / 'straight'}"])
    assert straight["state"]["epoch"] == 3 and straight["stopped"] == "max_epochs 3 reached"
    rows = _rows(tmp_path / "straight" / "metrics.csv")
    lrs = [float(r["lr"]) for r in rows]
    # 6 steps an epoch, 18 planned: past the warm-up after epoch 1, decaying, at min_lr at the end
    assert lrs[2] < lrs[1] < lrs[0] < 2e-3 and lrs[2] == pytest.approx(1e-5)
    ckpt = torch.load(tmp_path / "straight" / "ckpt.pt", weights_only=False)
    assert ckpt["model_args"]["norm_first"] is False and ckpt["scheduler"]["total"] == 18
    # the same run stopped after epoch 1 (as a kill after the checkpoint would) and resumed
    stop_reason = train.stop_reason
    monkeypatch.setattr(train, "stop_reason", lambda state, cfg, *_: "test stop" if state["epoch"] == 1 else "")
    train.main(common + [f"--out_dir={tmp_path / 'stopped'}"])
    monkeypatch.setattr(train, "stop_reason", stop_reason)
    train.main(common + [f"--out_dir={tmp_path / 'stopped'}", "--init_from=resume"])
    resumed = _rows(tmp_path / "stopped" / "metrics.csv")
    assert [float(r["lr"]) for r in resumed] == lrs
    assert [float(r["loss_total"]) for r in resumed] == pytest.approx([float(r["loss_total"]) for r in rows], rel=1e-6)
    # its optimiser and scheduler state load only into the same kinds
    with pytest.raises(ValueError, match="schedule='cosine'"):
        train.main(common + [f"--out_dir={tmp_path / 'stopped'}", "--init_from=resume", "--schedule=plateau"])


@pytest.mark.parametrize("override", ["--optimizer=sgd", "--schedule=step", "--init_from=nowhere",
                                      "--online_config=x.toml"])
def test_bad_option_values_fail_before_any_data_loads(tmp_path, override):
    with pytest.raises(ValueError):
        train.main([f"--train_dir={tmp_path / 'missing'}", f"--out_dir={tmp_path}", override])



@pytest.mark.parametrize("asked, native, autocast", [(True, True, True), (True, False, False), (False, True, False)])
def test_bf16_autocast_on_the_cpu_only_when_asked_and_native(synthetic_dir, tmp_path, monkeypatch, asked, native,
                                                             autocast):
    """amp_cpu autocasts where the CPU has bf16 instructions; elsewhere (emulated bf16 is slower) and
    by default (old runs stay exact) it trains in fp32."""
    seen = []
    real = torch.autocast

    def spy(*args, **kwargs):
        seen.append((kwargs.get("device_type"), kwargs.get("enabled")))
        return real(*args, **kwargs)

    monkeypatch.setattr(torch, "autocast", spy)
    monkeypatch.setattr(train, "cpu_has_bf16", lambda: native)
    info = train.main([str(KIT / "config" / "smoke.py"), f"--train_dir={synthetic_dir}", "--batch_size=16",
                       "--max_epochs=1", "--device=cpu", f"--amp_cpu={asked}", f"--out_dir={tmp_path / 'run'}"])
    assert info["state"]["epoch"] == 1
    assert seen and all(device == "cpu" and enabled == autocast for device, enabled in seen)


def test_cpu_bf16_detection_reads_the_cpu_flags(monkeypatch):
    flags = {"flags": ["fpu avx512f avx512_vnni"]}
    monkeypatch.setattr(train, "cpuinfo_values", lambda key: flags.get(key, []))
    assert not train.cpu_has_bf16()
    flags["flags"] = ["fpu avx512f amx_bf16 amx_tile"]
    assert train.cpu_has_bf16()
    flags["flags"] = ["fpu avx512_bf16"]
    assert train.cpu_has_bf16()


def test_a_session_budget_stops_before_an_epoch_that_would_overrun_it():
    cfg = {**train.DEFAULTS, "session_minutes": 10.0}
    state = {"bad_epochs": 0, "wall_s": 5000.0, "epoch": 3}
    assert train.stop_reason(state, cfg, session_s=500.0, epoch_s=90.0) == ""
    assert "session budget" in train.stop_reason(state, cfg, session_s=520.0, epoch_s=90.0)
    # without a session budget only the run's own caps count
    assert train.stop_reason(state, {**cfg, "session_minutes": 0.0}, session_s=1e6, epoch_s=90.0) == ""
