"""Train the 3DTrajDecoder on swarmsign dataset shards.

    cd tools/train
    ../../.venv/bin/python train.py config/smoke.py                    # seconds, synthetic-size run
    ../../.venv/bin/python train.py config/default_cpu.py              # the shipped default model
    ../../.venv/bin/python train.py config/full_gpu.py                 # paper size, on a GPU
    ../../.venv/bin/python train.py config/default_cpu.py --init_from=resume   # go on after a stop
    ../../.venv/bin/python train.py config/smoke.py --batch_size=16 --features="('relpos','orient')"
    ../../.venv/bin/python train.py config/default_cpu.py --online_config=../../configs/dataset/train.toml \
        --optimizer=adamw --weight_decay=0.05 --schedule=cosine --max_minutes=60   # fresh data, cosine to the cap

Config files and --key=value overrides change the DEFAULTS below (configurator.py). Paths are
relative to the current directory. Each epoch: one pass over the train split, then the paper's
metrics on the validation split; ReduceLROnPlateau (or the cosine schedule) and early stopping
follow the paper's score. With online_config, every epoch trains on a freshly generated set
(online.py). Writes to out_dir: ckpt.pt (last epoch, for --init_from=resume), best.pt (best score;
export.py reads it), metrics.csv (one row per epoch) and train_info.json (wall time, hardware,
throughput, why it stopped). CUDA is used when present (device='auto'), with bf16 autocast; the CPU
otherwise.

Under torchrun (several GPUs or machines) every rank trains the same steps, each on its share of
every batch (distributed.py); rank 0 alone writes out_dir:

    ../../.venv/bin/python -m torch.distributed.run --standalone --nproc_per_node 4 train.py config/full_gpu.py
"""

from __future__ import annotations

import csv
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import distributed  # noqa: E402
import metrics  # noqa: E402
from configurator import configure  # noqa: E402
from grow import deepen  # noqa: E402
from model import ARCHS, DecoderConfig, LossWeights, MultiTaskDecoder, build_decoder, losses  # noqa: E402
from online import OnlineData  # noqa: E402
from optimisation import OPTIMIZERS, SCHEDULES, WarmupCosine, make_optimizer, make_schedule  # noqa: E402
from paths import repo_config  # noqa: E402
from swarmsign_data import load_dataset  # noqa: E402

DEFAULTS = dict(
    # data: folders written by `swarmsign dataset`; shards as comma lists of indices ('' = every file present)
    train_dir="data/train", train_shards="", train_samples=0,   # 0 = every loaded sample
    val_dir="", val_shards="", val_samples=0,                   # val_dir '' = split off the train set
    val_fraction=0.1,                                           # used only when val_dir is ''
    pos_min=(), pos_max=(),                                     # () = derived from the dataset config
    # online data (the paper's pipeline): a fresh set of online_samples every epoch, generated from the
    # dataset TOML online_config with seed online_seed_base + epoch index; '' = train on train_dir.
    # Needs val_dir (validation stays a fixed folder). swarmsign_bin '' = target/release/swarmsign if
    # built, else target/debug/swarmsign. The base stays clear of the committed configs' seeds.
    # A mix: online_config a comma list of TOMLs, online_shares their shares of online_samples
    # (() = equal), every part fresh each epoch (online.py).
    online_config="", online_samples=30000, online_seed_base=1_000_000, swarmsign_bin="", online_shares=(),
    # model (model.DecoderConfig); arch 'lstm' = the paper's LSTM baseline (lstm_decoder.py)
    arch="transformer",
    features=("pos", "relpos", "orient"), k=4, d_model=64, n_head=4, n_layer=3, d_ff=256, d_head=64,
    dropout=0.1, scale_embed=False,
    norm_first=True,                                            # pre-LN layers; False = post-LN (ablation)
    # loss weights per head (0 = head off: the paper's head ablation)
    w_cls=1.0, w_seg=1.0, w_size=1.0, w_normal=1.0,
    label_smoothing=0.0,                                        # on both cross-entropies; 0 = the paper's CE
    # optimisation: Adam + ReduceLROnPlateau on the validation score (the paper's), early stopping on it
    optimizer="adam",                                           # or 'adamw': decoupled weight_decay
    # schedule 'cosine': warm-up, then a cosine to min_lr that ends at max_epochs x steps per epoch, or,
    # with max_minutes, sooner: where the first epoch's pace (steps per wall second) reaches the cap
    schedule="plateau",
    warmup_steps=200,                                           # cosine only: optimiser steps of linear warm-up
    batch_size=128, learning_rate=1e-3, weight_decay=0.0, grad_clip=1.0,  # learning_rate: cosine's peak
    max_epochs=30, max_minutes=0.0,                             # 0 = no wall-time cap
    # this process's share of a campaign (min, 0 = none): no epoch starts that would end past it, at
    # the last epoch's pace; unlike max_minutes it leaves the schedule alone (a resumed cosine keeps its end)
    session_minutes=0.0,
    lr_factor=0.5, lr_patience=2, min_lr=1e-5, early_stop_patience=6,
    eval_batch_size=512,
    # system
    out_dir="out/default", init_from="scratch",                 # or 'resume' (out_dir/ckpt.pt), or
    init_ckpt="",                                               # 'finetune': weights of init_ckpt, fresh optimiser
    grow_layers=0,                                              # finetune: deepen init_ckpt's model to this many
                                                                # layers, the new ones identities (grow.py); resume
                                                                # ignores it (the checkpoint is grown already)
    seed=1337, device="auto", num_threads=0, amp=True, progress=True,
    # bf16 autocast on the CPU too, where the CPU has AMX or AVX512-BF16 (1.3-1.5x there, shared/NOTES.md;
    # without them PyTorch emulates bf16, slower than fp32, so it trains in fp32); off keeps old runs exact
    amp_cpu=False,
)


# ---------------------------------------------------------------------------------------------- data

def parse_indices(text: str) -> list[int] | None:
    return [int(t) for t in text.split(",") if t.strip()] if text.strip() else None


def load_split(directory: str, shards: str = "", limit: int = 0):
    """The listed shards of a dataset folder (or every shard file present), first `limit` samples."""
    manifest = json.loads((Path(directory) / "manifest.json").read_text())
    indices = parse_indices(shards)
    if indices is None:
        indices = [i for i, e in enumerate(manifest["shards"]) if (Path(directory) / e["file"]).exists()]
    ds = load_dataset(directory, shards=indices)
    if limit and limit < len(ds):
        ds = subset(ds, slice(0, limit))
    return ds


def subset(ds, index):
    from swarmsign_data import Dataset
    return Dataset(poses=ds.poses[index], cls=ds.cls[index], seg=ds.seg[index], size=ds.size[index],
                   normal=ds.normal[index], completeness=ds.completeness[index], snr=ds.snr[index],
                   t_exec_s=ds.t_exec_s[index], metadata=ds.metadata)


def split_validation(train, cfg: dict):
    """(train, val): val from its own folder or shard list (val_dir, val_shards, val_samples), else
    the last val_fraction of train, split off."""
    if cfg["val_dir"] or cfg["val_shards"]:
        return train, load_split(cfg["val_dir"] or cfg["train_dir"], cfg["val_shards"], cfg["val_samples"])
    n_val = max(1, int(round(len(train) * cfg["val_fraction"])))
    return subset(train, slice(0, len(train) - n_val)), subset(train, slice(len(train) - n_val, None))


def position_extrema(dataset_config: dict) -> tuple[tuple, tuple]:
    """Per-axis extrema of the sampled positions (m): the random walk's box united with the kineme
    centres' range widened by the largest kineme size (conservative: no kineme point lies farther
    than its size from its centre)."""
    walk, kin = dataset_config["walk"], dataset_config["kineme"]
    margin = kin["size_m"][1]
    lo, hi = [], []
    for axis in "xyz":
        w, c = walk[f"bounds_{axis}_m"], kin[f"centre_{axis}_m"]
        lo.append(min(w[0], c[0] - margin))
        hi.append(max(w[1], c[1] + margin))
    return tuple(lo), tuple(hi)


def to_tensors(ds, device) -> dict[str, torch.Tensor]:
    return {
        "poses": torch.from_numpy(ds.poses).to(device),                 # (N, L, 9) f32
        "class": torch.from_numpy(ds.cls.astype(np.int64)).to(device),  # (N,)
        "seg": torch.from_numpy(ds.seg).to(device),                     # (N, L) u8
        "size": torch.from_numpy(ds.size).to(device),                   # (N,)
        "normal": torch.from_numpy(ds.normal).to(device),               # (N, 3)
    }


# --------------------------------------------------------------------------------------- evaluation

@torch.no_grad()
def predict(model: MultiTaskDecoder, poses, batch_size: int = 512, device="cpu", amp: bool = False) -> dict:
    """Model outputs over (N, L, 9) poses (numpy or tensor) as numpy: class_logits (N, C),
    seg_pred (N, L) argmax ids, size (N,), normal (N, 3)."""
    model.eval()
    parts: dict[str, list] = {"class_logits": [], "seg_pred": [], "size": [], "normal": []}
    for i in range(0, len(poses), batch_size):
        x = torch.as_tensor(poses[i:i + batch_size]).to(device)
        with torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16, enabled=amp):
            out = model(x)
        parts["class_logits"].append(out["class_logits"].float().cpu().numpy())
        parts["seg_pred"].append(out["seg_logits"].argmax(dim=-1).to(torch.uint8).cpu().numpy())
        parts["size"].append(out["size"].float().cpu().numpy())
        parts["normal"].append(out["normal"].float().cpu().numpy())
    return {k: np.concatenate(v) for k, v in parts.items()}


def evaluate_split(model, ds, cfg: dict, device, amp: bool, weights: LossWeights) -> dict:
    """The validation metrics; `score` (the best epoch's pick) counts only the heads that train."""
    out = predict(model, ds.poses, cfg["eval_batch_size"], device, amp)
    return metrics.compute(ds.cls, out["class_logits"].argmax(-1), ds.seg, out["seg_pred"],
                           ds.size, out["size"], ds.normal, out["normal"], heads=weights.trained())


# ------------------------------------------------------------------------------------------ training

def hardware(device: torch.device) -> str:
    if device.type == "cuda":
        return f"{torch.cuda.get_device_name(device)} (CUDA)"
    names = cpuinfo_values("model name")
    cpu = names[0] if names else platform.processor() or platform.machine()
    return f"{cpu}, {torch.get_num_threads()} threads (CPU{', bf16' if cpu_has_bf16() else ''})"


def cpuinfo_values(key: str) -> list[str]:
    """The values of `key` in /proc/cpuinfo, one per core ([] where there is no such file)."""
    try:
        with open("/proc/cpuinfo") as f:
            return [l.split(":", 1)[1].strip() for l in f if l.split(":", 1)[0].strip() == key]
    except OSError:
        return []


def cpu_has_bf16() -> bool:
    """Whether the CPU runs bf16 matrix products natively (AMX or AVX512-BF16): machines here differ
    in this, and autocast without them is slower than fp32."""
    flags = set(" ".join(cpuinfo_values("flags")).split())
    return bool(flags & {"amx_bf16", "avx512_bf16"})


def setup_device(cfg: dict) -> tuple[torch.device, bool]:
    """The device (CUDA when present for 'auto'), the CPU thread count, and whether to autocast to bf16."""
    auto = "cuda" if torch.cuda.is_available() else "cpu"
    device = torch.device(auto if cfg["device"] == "auto" else cfg["device"])
    if cfg["num_threads"]:
        torch.set_num_threads(cfg["num_threads"])
    amp = bool(cfg["amp"]) and (device.type == "cuda" or bool(cfg["amp_cpu"]))
    if amp and device.type == "cpu" and not cpu_has_bf16():
        print("amp_cpu: this CPU has neither AMX nor AVX512-BF16, so bf16 would be emulated (slower): training in fp32")
        amp = False
    return device, amp


def train_epoch(model, opt, data, cfg, weights, device, epoch, amp, ranks: distributed.Ranks, on_step=None) -> dict:
    """One pass in an order fixed by (seed, epoch), calling `on_step` after every optimiser step;
    returns mean losses and samples/s. Under torchrun (`ranks` active) the order runs over the
    whole set, of which `data` holds this rank's rows (distributed.py); the losses and samples/s
    are the whole batches'."""
    model.train()
    n = ranks.samples if ranks.active else data["poses"].shape[0]
    order = torch.randperm(n, generator=torch.Generator().manual_seed(cfg["seed"] * 1000 + epoch))
    sums: dict[str, float] = {}
    seen, held, t0 = 0, 0.0, time.time()  # samples of the whole batches; this rank's rows of them
    bar = tqdm(range(0, n, cfg["batch_size"]), desc=f"epoch {epoch}", disable=not cfg["progress"],
               leave=False, dynamic_ncols=True)
    for i in bar:
        step = order[i:i + cfg["batch_size"]]                        # the batch, as indices into the whole set
        idx, weight = ranks.rows(step)
        idx = idx.to(device)
        batch = {k: v[idx] for k, v in data.items()}                 # poses (B, L, 9) ...
        with torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16, enabled=amp):
            out = model(batch["poses"])
        out = {k: v.float() for k, v in out.items()}
        loss = losses(out, batch, weights, cfg["label_smoothing"], ranks.totals(step.numel(), batch["class"], weight))
        opt.zero_grad(set_to_none=True)
        ranks.backward(loss["total"], weight)
        if cfg["grad_clip"] > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg["grad_clip"])
        opt.step()
        if on_step:
            on_step()
        b = step.numel()
        seen += b
        held += idx.numel() * weight
        for k, v in loss.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach()) * b * weight
        bar.set_postfix(loss=f"{sums['total'] / max(held, 1.0):.4f}")  # over this rank's rows
    sums = ranks.sum(sums)  # each rank's share of every batch's losses
    result = {f"loss_{k}": v / seen for k, v in sums.items()}
    result["samples_per_s"] = seen / max(time.time() - t0, 1e-9)
    return result


def save(path: Path, **state) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def log_row(path: Path, row: dict) -> None:
    new = not path.exists()
    with path.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)


CHOICES = {"init_from": ("scratch", "resume", "finetune"), "optimizer": OPTIMIZERS, "schedule": SCHEDULES,
           "arch": ARCHS}


def check_config(cfg: dict) -> None:
    """Fails before any data is loaded on a value that would fail later."""
    for key, allowed in CHOICES.items():
        if cfg[key] not in allowed:
            raise ValueError(f"{key} must be one of {allowed}, got {cfg[key]!r}")
    if cfg["init_from"] == "finetune" and not cfg["init_ckpt"]:
        raise ValueError("init_from='finetune' needs init_ckpt, the checkpoint to start from")
    if cfg["grow_layers"] and cfg["init_from"] == "scratch":  # resume: the checkpoint is grown already
        raise ValueError("grow_layers deepens init_ckpt's model: it needs init_from='finetune'")
    if cfg["online_config"] and not cfg["val_dir"]:
        raise ValueError("online data needs val_dir: validation stays a fixed folder")


def model_from(ckpt: dict, device) -> MultiTaskDecoder:
    """The checkpoint's model, rebuilt from its model_args alone."""
    model = build_decoder(DecoderConfig(**ckpt["model_args"])).to(device)
    model.load_state_dict(ckpt["model"])
    return model


def check_resumable(ckpt: dict, cfg: dict) -> None:
    """An optimiser or scheduler state only loads into the kind that wrote it."""
    for key in ("optimizer", "schedule"):
        was = ckpt["config"].get(key, DEFAULTS[key])  # checkpoints older than the option: the default
        if was != cfg[key]:
            raise ValueError(f"cannot resume a run trained with {key}={was!r} as {key}={cfg[key]!r}")


def stop_reason(state: dict, cfg: dict, session_s: float = 0.0, epoch_s: float = 0.0) -> str:
    """Why training ends after this epoch ('' = it goes on). `session_s`: seconds this process has
    run; `epoch_s`: how long the last epoch took."""
    if state["bad_epochs"] >= cfg["early_stop_patience"]:
        return f"early stop, no better score for {state['bad_epochs']} epochs"
    if cfg["max_minutes"] and state["wall_s"] >= 60 * cfg["max_minutes"]:
        return f"wall-time cap of {cfg['max_minutes']} min reached"
    if cfg["session_minutes"] and session_s + epoch_s > 60 * cfg["session_minutes"]:
        return f"session budget of {cfg['session_minutes']} min: the next epoch would end past it"
    if state["epoch"] >= cfg["max_epochs"]:
        return f"max_epochs {cfg['max_epochs']} reached"
    return ""


def main(argv: list[str]) -> dict:
    cfg = dict(DEFAULTS)
    cfg["config_files"] = configure(cfg, argv)
    check_config(cfg)
    device, amp = setup_device(cfg)
    ranks = distributed.start(device)  # one process, or one rank of torchrun's
    online = None
    try:
        if cfg["online_config"]:
            # under torchrun each rank generates its own share, in its own folder
            work = Path(cfg["out_dir"]) / ("online" if not ranks.active else f"online-rank{ranks.rank}")
            online = OnlineData(cfg["online_config"], cfg["online_samples"], cfg["online_seed_base"],
                                cfg["swarmsign_bin"], work, shares=cfg["online_shares"],
                                share=(ranks.rank, ranks.world) if ranks.active else None)
        return run(cfg, online, ranks, amp)
    finally:
        if online:
            online.close()  # also on errors: no generator left running, no set left on disk
        distributed.stop(ranks)


def run(cfg: dict, online: OnlineData | None, ranks: distributed.Ranks, amp: bool) -> dict:
    out_dir = Path(cfg["out_dir"])
    recorded_cfg = repo_config(cfg)  # what checkpoints and train_info.json say: repository paths
    out_dir.mkdir(parents=True, exist_ok=True)
    device = ranks.device
    cfg["progress"] = cfg["progress"] and ranks.main  # one progress bar, rank 0's
    torch.manual_seed(cfg["seed"])
    np.random.seed(cfg["seed"])
    state = {"epoch": 0, "best_score": -math.inf, "best_epoch": 0, "bad_epochs": 0, "wall_s": 0.0}
    resumed = None
    if cfg["init_from"] == "resume":
        resumed = ranks.load(out_dir / "ckpt.pt")
        check_resumable(resumed, cfg)
        state = resumed["state"]
    if online:
        state.setdefault("data_cursor", 0)  # the online epoch index: the next set's seed offset

    # data: train split, validation split
    t0 = time.time()
    if online:
        train = online.take(state["data_cursor"], prefetch=state["epoch"] + 1 < cfg["max_epochs"])
    else:
        train = load_split(cfg["train_dir"], cfg["train_shards"], cfg["train_samples"])
    waited_s = time.time() - t0 if online else 0.0  # generation is part of an online run's wall time
    train, val = split_validation(train, cfg)
    dataset_config = train.config()
    n_train = len(train)
    if ranks.active:  # this rank keeps its share of the training set (distributed.py)
        n_train = online.samples if online else len(train)
        owned = online.owned if online else ranks.strided(n_train)
        train = train if online else subset(train, owned)
        ranks.hold(owned, n_train)
    print(f"train {n_train} samples{' (a fresh set each epoch)' if online else ''}, val {len(val)} samples, "
          f"device {device}{f', {ranks.world} ranks' if ranks.active else ''}")

    lo, hi = position_extrema(dataset_config)
    margs = DecoderConfig(
        window=train.window, features=cfg["features"], pos_min=cfg["pos_min"] or lo, pos_max=cfg["pos_max"] or hi,
        k=cfg["k"], d_model=cfg["d_model"], n_head=cfg["n_head"], n_layer=cfg["n_layer"], d_ff=cfg["d_ff"],
        d_head=cfg["d_head"], dropout=cfg["dropout"], scale_embed=cfg["scale_embed"], norm_first=cfg["norm_first"],
        arch=cfg["arch"],
    )
    model = build_decoder(margs).to(device)  # built even when replaced below: the seeded RNG stream stays as it was
    if resumed:
        model = model_from(resumed, device)
    if cfg["init_from"] == "finetune":
        start = ranks.load(cfg["init_ckpt"])
        model = model_from(start, device)
        print(f"fine-tuning {cfg['init_ckpt']} (trained {start['state']['epoch']} epochs)")
        if cfg["grow_layers"]:
            was = model.cfg.n_layer
            model = deepen(model, cfg["grow_layers"], cfg["seed"]).to(device)
            print(f"grown from {was} to {model.cfg.n_layer} layers, the new ones starting as identities")
    opt = make_optimizer(model, cfg)
    sched = make_schedule(opt, cfg, math.ceil(n_train / cfg["batch_size"]))
    if resumed:
        opt.load_state_dict(resumed["optimizer"])
        sched.load_state_dict(resumed["scheduler"])
        torch.set_rng_state(resumed["rng"])
        print(f"resumed from {out_dir / 'ckpt.pt'} after epoch {state['epoch']}")
    margs = model.cfg
    print(f"model: {model.num_params():,} parameters, features {margs.features}")

    cosine = isinstance(sched, WarmupCosine)
    weights = LossWeights(cfg["w_cls"], cfg["w_seg"], cfg["w_size"], cfg["w_normal"])
    info = {"hardware": hardware(device), "torch": torch.__version__, "train_samples": n_train,
            "val_samples": len(val), "parameters": model.num_params()}
    if ranks.active:
        info["hardware"] = f"{ranks.world} ranks, rank 0: {info['hardware']}"
    trained = ranks.wrap(model)
    data = to_tensors(train, device)
    del train  # online, the next sets replace it: no reference may keep the first one in memory
    started = time.time() - state["wall_s"] - waited_s
    session_started = time.time() - waited_s
    first_epoch = state["epoch"] + 1
    while state["epoch"] < cfg["max_epochs"]:
        epoch = state["epoch"] + 1
        epoch_started = time.time()
        ranks.seed(cfg["seed"], epoch)
        if online and epoch > first_epoch:
            data = None  # frees the last set before the next one loads
            data = to_tensors(online.take(state["data_cursor"], prefetch=epoch < cfg["max_epochs"]), device)
        tr = train_epoch(trained, opt, data, cfg, weights, device, epoch, amp, ranks, sched.step if cosine else None)
        # rank 0 evaluates and keeps the time: every rank then takes the same schedule step and stop
        m = ranks.from_rank0(lambda: evaluate_split(model, val, cfg, device, amp, weights))
        state.update(epoch=epoch, wall_s=ranks.from_rank0(lambda: time.time() - started),
                     train_samples_per_s=tr["samples_per_s"])
        if not cosine:
            sched.step(m["score"])
        elif epoch == 1 and cfg["max_minutes"]:
            sched.fit_budget(60 * cfg["max_minutes"], state["wall_s"])
        improved = m["score"] > state["best_score"]
        if improved:
            state.update(best_score=m["score"], best_epoch=epoch, bad_epochs=0)
        else:
            state["bad_epochs"] += 1
        row = {"epoch": epoch, "lr": opt.param_groups[0]["lr"], "wall_s": round(state["wall_s"], 1), **tr,
               **{k: m[k] for k in ("f1_classif", "f1_seg", "size_mae_m", "size_mse_m2", "eg_mean_deg",
                                    "eg_median_deg", "acc_10deg", "acc_30deg", "score")}, "best": improved}
        if online:
            row["data_seed"] = online.seed(state["data_cursor"])
            state["data_cursor"] += 1
        if ranks.active:
            info["rank_params_sha256"] = ranks.check_in_step(model)
        if ranks.main:
            log_row(out_dir / "metrics.csv", row)
        print(f"epoch {epoch}: loss {tr['loss_total']:.4f} | val F1 {m['f1_classif']:.2f} seg {m['f1_seg']:.2f} "
              f"MAE {m['size_mae_m']:.4f} E_G {m['eg_mean_deg']:.2f} | score {m['score']:.4f}"
              f"{' *' if improved else ''} | {tr['samples_per_s']:.0f} samples/s, {state['wall_s'] / 60:.1f} min")
        ckpt = dict(model=model.state_dict(), optimizer=opt.state_dict(), scheduler=sched.state_dict(),
                    model_args=margs.to_dict(), config=recorded_cfg, state=dict(state), rng=torch.get_rng_state(),
                    dataset_config=dataset_config, val_metrics=m, train_info=info)
        now = time.time()
        session_s, epoch_s = ranks.from_rank0(lambda: (now - session_started, now - epoch_started))
        if end_epoch(out_dir, ckpt, improved, info, cfg, session_s, epoch_s, write=ranks.main):
            break
    return finish_run(out_dir, info, state, recorded_cfg, write=ranks.main)


def end_epoch(out_dir: Path, ckpt: dict, improved: bool, info: dict, cfg: dict, session_s: float,
              epoch_s: float, write: bool = True) -> str:
    """After an epoch: ckpt.pt (and best.pt when the score improved) and the run's record, so that a
    stopped run still says what it did (`write` False: another rank writes them); returns why
    training stops ('' = it goes on), noted in `info`."""
    state, recorded_cfg = ckpt["state"], ckpt["config"]
    if write:
        save(out_dir / "ckpt.pt", **ckpt)
        if improved:
            save(out_dir / "best.pt", **ckpt)
        (out_dir / "train_info.json").write_text(json.dumps({**info, "state": state, "config": recorded_cfg},
                                                            indent=2))
    reason = stop_reason(state, cfg, session_s, epoch_s)
    if reason:
        print(f"stop: {reason}")
        info["stopped"] = reason
    return reason


def finish_run(out_dir: Path, info: dict, state: dict, recorded_cfg: dict, write: bool = True) -> dict:
    """The run's final train_info.json (state, config, why it stopped; `write` False: another rank
    writes it); returns it."""
    info.update(state=state, config=recorded_cfg)
    if write:
        (out_dir / "train_info.json").write_text(json.dumps(info, indent=2))
    return info


if __name__ == "__main__":
    main(sys.argv[1:])
