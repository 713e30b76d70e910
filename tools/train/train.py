"""Train the 3DTrajDecoder on swarmsign dataset shards.

    cd tools/train
    ../../.venv/bin/python train.py config/smoke.py                    # seconds, synthetic-size run
    ../../.venv/bin/python train.py config/default_cpu.py              # the shipped default model
    ../../.venv/bin/python train.py config/full_gpu.py                 # paper size, on a GPU
    ../../.venv/bin/python train.py config/default_cpu.py --init_from=resume   # go on after a stop
    ../../.venv/bin/python train.py config/smoke.py --batch_size=16 --features="('relpos','orient')"

Config files and --key=value overrides change the DEFAULTS below (configurator.py). Paths are
relative to the current directory. Each epoch: one pass over the train split, then the paper's
metrics on the validation split; ReduceLROnPlateau and early stopping follow the paper's score.
Writes to out_dir: ckpt.pt (last epoch, for --init_from=resume), best.pt (best score; export.py
reads it), metrics.csv (one row per epoch) and train_info.json (wall time, hardware, throughput).
CUDA is used when present (device='auto'), with bf16 autocast; the CPU otherwise.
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
import metrics  # noqa: E402
from configurator import configure  # noqa: E402
from model import DecoderConfig, LossWeights, TrajDecoder, losses  # noqa: E402
from paths import repo_config  # noqa: E402
from swarmsign_data import load_dataset  # noqa: E402

DEFAULTS = dict(
    # data: folders written by `swarmsign dataset`; shards as comma lists of indices ('' = every file present)
    train_dir="data/train", train_shards="", train_samples=0,   # 0 = every loaded sample
    val_dir="", val_shards="", val_samples=0,                   # val_dir '' = split off the train set
    val_fraction=0.1,                                           # used only when val_dir is ''
    pos_min=(), pos_max=(),                                     # () = derived from the dataset config
    # model (model.DecoderConfig)
    features=("pos", "relpos", "orient"), k=4, d_model=64, n_head=4, n_layer=3, d_ff=256, d_head=64,
    dropout=0.1, scale_embed=False,
    # loss weights per head (0 = head off: the paper's head ablation)
    w_cls=1.0, w_seg=1.0, w_size=1.0, w_normal=1.0,
    # optimisation: Adam + ReduceLROnPlateau on the validation score, early stopping on it
    batch_size=128, learning_rate=1e-3, weight_decay=0.0, grad_clip=1.0,
    max_epochs=30, max_minutes=0.0,                             # 0 = no wall-time cap
    lr_factor=0.5, lr_patience=2, min_lr=1e-5, early_stop_patience=6,
    eval_batch_size=512,
    # system
    out_dir="out/default", init_from="scratch",                 # or 'resume' (out_dir/ckpt.pt), or
    init_ckpt="",                                               # 'finetune': weights of init_ckpt, fresh optimiser
    seed=1337, device="auto", num_threads=0, amp=True, progress=True,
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
def predict(model: TrajDecoder, poses, batch_size: int = 512, device="cpu", amp: bool = False) -> dict:
    """Model outputs over (N, L, 9) poses (numpy or tensor) as numpy: class_logits (N, C),
    seg_pred (N, L) argmax ids, size (N,), normal (N, 3)."""
    model.eval()
    parts: dict[str, list] = {"class_logits": [], "seg_pred": [], "size": [], "normal": []}
    for i in range(0, len(poses), batch_size):
        x = torch.as_tensor(poses[i:i + batch_size]).to(device)
        with torch.autocast(device_type="cuda", dtype=torch.bfloat16, enabled=amp):
            out = model(x)
        parts["class_logits"].append(out["class_logits"].float().cpu().numpy())
        parts["seg_pred"].append(out["seg_logits"].argmax(dim=-1).to(torch.uint8).cpu().numpy())
        parts["size"].append(out["size"].float().cpu().numpy())
        parts["normal"].append(out["normal"].float().cpu().numpy())
    return {k: np.concatenate(v) for k, v in parts.items()}


def evaluate_split(model, ds, cfg: dict, device, amp: bool) -> dict:
    out = predict(model, ds.poses, cfg["eval_batch_size"], device, amp)
    return metrics.compute(ds.cls, out["class_logits"].argmax(-1), ds.seg, out["seg_pred"],
                           ds.size, out["size"], ds.normal, out["normal"])


# ------------------------------------------------------------------------------------------ training

def hardware(device: torch.device) -> str:
    if device.type == "cuda":
        return f"{torch.cuda.get_device_name(device)} (CUDA)"
    cpu = platform.processor() or platform.machine()
    try:
        names = [l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")]
        cpu = names[0] if names else cpu
    except OSError:
        pass
    return f"{cpu}, {torch.get_num_threads()} threads (CPU)"


def train_epoch(model, opt, data, cfg, weights, device, epoch, amp) -> dict:
    """One pass in an order fixed by (seed, epoch); returns mean losses and samples/s."""
    model.train()
    n = data["poses"].shape[0]
    order = torch.randperm(n, generator=torch.Generator().manual_seed(cfg["seed"] * 1000 + epoch))
    sums: dict[str, float] = {}
    seen, t0 = 0, time.time()
    bar = tqdm(range(0, n, cfg["batch_size"]), desc=f"epoch {epoch}", disable=not cfg["progress"],
               leave=False, dynamic_ncols=True)
    for i in bar:
        idx = order[i:i + cfg["batch_size"]].to(device)
        batch = {k: v[idx] for k, v in data.items()}                 # poses (B, L, 9) ...
        with torch.autocast(device_type="cuda", dtype=torch.bfloat16, enabled=amp):
            out = model(batch["poses"])
        out = {k: v.float() for k, v in out.items()}
        loss = losses(out, batch, weights)
        opt.zero_grad(set_to_none=True)
        loss["total"].backward()
        if cfg["grad_clip"] > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg["grad_clip"])
        opt.step()
        b = idx.numel()
        seen += b
        for k, v in loss.items():
            sums[k] = sums.get(k, 0.0) + float(v.detach()) * b
        bar.set_postfix(loss=f"{sums['total'] / seen:.4f}")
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


def main(argv: list[str]) -> dict:
    cfg = dict(DEFAULTS)
    cfg["config_files"] = configure(cfg, argv)
    out_dir = Path(cfg["out_dir"])
    recorded_cfg = repo_config(cfg)  # what checkpoints and train_info.json say: repository paths
    out_dir.mkdir(parents=True, exist_ok=True)
    device = torch.device(("cuda" if torch.cuda.is_available() else "cpu") if cfg["device"] == "auto" else cfg["device"])
    if cfg["num_threads"]:
        torch.set_num_threads(cfg["num_threads"])
    amp = bool(cfg["amp"]) and device.type == "cuda"
    torch.manual_seed(cfg["seed"])
    np.random.seed(cfg["seed"])

    # data: train split, validation split (a separate folder or shard list, else the tail of train)
    train = load_split(cfg["train_dir"], cfg["train_shards"], cfg["train_samples"])
    if cfg["val_dir"] or cfg["val_shards"]:
        val = load_split(cfg["val_dir"] or cfg["train_dir"], cfg["val_shards"], cfg["val_samples"])
    else:
        n_val = max(1, int(round(len(train) * cfg["val_fraction"])))
        train, val = subset(train, slice(0, len(train) - n_val)), subset(train, slice(len(train) - n_val, None))
    dataset_config = train.config()
    print(f"train {len(train)} samples, val {len(val)} samples, device {device}")

    lo, hi = position_extrema(dataset_config)
    margs = DecoderConfig(
        window=train.window, features=cfg["features"], pos_min=cfg["pos_min"] or lo, pos_max=cfg["pos_max"] or hi,
        k=cfg["k"], d_model=cfg["d_model"], n_head=cfg["n_head"], n_layer=cfg["n_layer"], d_ff=cfg["d_ff"],
        d_head=cfg["d_head"], dropout=cfg["dropout"], scale_embed=cfg["scale_embed"],
    )
    model = TrajDecoder(margs).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=cfg["learning_rate"], weight_decay=cfg["weight_decay"])
    sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, mode="max", factor=cfg["lr_factor"],
                                                       patience=cfg["lr_patience"], min_lr=cfg["min_lr"])
    state = {"epoch": 0, "best_score": -math.inf, "best_epoch": 0, "bad_epochs": 0, "wall_s": 0.0}
    if cfg["init_from"] == "resume":
        ckpt = torch.load(out_dir / "ckpt.pt", map_location=device, weights_only=False)
        model = TrajDecoder(DecoderConfig(**ckpt["model_args"])).to(device)
        model.load_state_dict(ckpt["model"])
        opt = torch.optim.Adam(model.parameters(), lr=cfg["learning_rate"], weight_decay=cfg["weight_decay"])
        opt.load_state_dict(ckpt["optimizer"])
        sched.optimizer = opt
        sched.load_state_dict(ckpt["scheduler"])
        state = ckpt["state"]
        torch.set_rng_state(ckpt["rng"])
        margs = model.cfg
        print(f"resumed from {out_dir / 'ckpt.pt'} after epoch {state['epoch']}")
    elif cfg["init_from"] == "finetune":
        if not cfg["init_ckpt"]:
            raise ValueError("init_from='finetune' needs init_ckpt, the checkpoint to start from")
        ckpt = torch.load(cfg["init_ckpt"], map_location=device, weights_only=False)
        model = TrajDecoder(DecoderConfig(**ckpt["model_args"])).to(device)
        model.load_state_dict(ckpt["model"])
        opt = torch.optim.Adam(model.parameters(), lr=cfg["learning_rate"], weight_decay=cfg["weight_decay"])
        sched = torch.optim.lr_scheduler.ReduceLROnPlateau(opt, mode="max", factor=cfg["lr_factor"],
                                                           patience=cfg["lr_patience"], min_lr=cfg["min_lr"])
        margs = model.cfg
        print(f"fine-tuning {cfg['init_ckpt']} (trained {ckpt['state']['epoch']} epochs)")
    elif cfg["init_from"] != "scratch":
        raise ValueError(f"init_from must be 'scratch', 'resume' or 'finetune', got {cfg['init_from']!r}")
    print(f"model: {model.num_params():,} parameters, features {margs.features}")

    weights = LossWeights(cfg["w_cls"], cfg["w_seg"], cfg["w_size"], cfg["w_normal"])
    data = to_tensors(train, device)
    info = {"hardware": hardware(device), "torch": torch.__version__, "train_samples": len(train),
            "val_samples": len(val), "parameters": model.num_params()}
    started = time.time() - state["wall_s"]
    while state["epoch"] < cfg["max_epochs"]:
        epoch = state["epoch"] + 1
        tr = train_epoch(model, opt, data, cfg, weights, device, epoch, amp)
        m = evaluate_split(model, val, cfg, device, amp)
        sched.step(m["score"])
        improved = m["score"] > state["best_score"]
        state.update(epoch=epoch, wall_s=time.time() - started, train_samples_per_s=tr["samples_per_s"])
        if improved:
            state.update(best_score=m["score"], best_epoch=epoch, bad_epochs=0)
        else:
            state["bad_epochs"] += 1
        row = {"epoch": epoch, "lr": opt.param_groups[0]["lr"], "wall_s": round(state["wall_s"], 1), **tr,
               **{k: m[k] for k in ("f1_classif", "f1_seg", "size_mae_m", "size_mse_m2", "eg_mean_deg",
                                    "eg_median_deg", "acc_10deg", "acc_30deg", "score")}, "best": improved}
        log_row(out_dir / "metrics.csv", row)
        print(f"epoch {epoch}: loss {tr['loss_total']:.4f} | val F1 {m['f1_classif']:.2f} seg {m['f1_seg']:.2f} "
              f"MAE {m['size_mae_m']:.4f} E_G {m['eg_mean_deg']:.2f} | score {m['score']:.4f}"
              f"{' *' if improved else ''} | {tr['samples_per_s']:.0f} samples/s, {state['wall_s'] / 60:.1f} min")
        ckpt = dict(model=model.state_dict(), optimizer=opt.state_dict(), scheduler=sched.state_dict(),
                    model_args=margs.to_dict(), config=recorded_cfg, state=dict(state), rng=torch.get_rng_state(),
                    dataset_config=dataset_config, val_metrics=m, train_info=info)
        save(out_dir / "ckpt.pt", **ckpt)
        if improved:
            save(out_dir / "best.pt", **ckpt)
        # The run's record after every epoch, so that a stopped run still says what it did.
        (out_dir / "train_info.json").write_text(json.dumps({**info, "state": state, "config": recorded_cfg}, indent=2))
        if state["bad_epochs"] >= cfg["early_stop_patience"]:
            print(f"early stop: no better score for {state['bad_epochs']} epochs")
            break
        if cfg["max_minutes"] and state["wall_s"] >= 60 * cfg["max_minutes"]:
            print(f"stop: wall-time cap of {cfg['max_minutes']} min reached")
            break
    info.update(state=state, config=recorded_cfg)
    (out_dir / "train_info.json").write_text(json.dumps(info, indent=2))
    return info


if __name__ == "__main__":
    main(sys.argv[1:])
