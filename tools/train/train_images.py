"""Train an image baseline of the paper (ResNet32 or a small ViT, image_models.py) on rendered windows.

    cd tools/train
    ../../.venv/bin/python train_images.py config/tables/base.py config/tables/resnet32.py --out_dir=../../out/resnet32
    ../../.venv/bin/python train_images.py config/tables/base.py config/tables/vit.py --max_minutes=10
    ../../.venv/bin/python train_images.py ... --init_from=resume                  # go on after a stop

The data keys, the splits and the loader are train.py's; each window is rendered once (images.py:
on the plane of the estimated normal, normal_source 'pca', or the ground-truth one, 'gt') and held in
memory as uint8. The loss is the decoder's classification loss, cross-entropy over the 10 classes.
Adam (or AdamW), ReduceLROnPlateau and early stopping follow the validation F1 classif. Writes to
out_dir as train.py does: ckpt.pt, best.pt (best validation F1), metrics.csv, train_info.json
(rendering time apart: like loading, it is not part of the wall time max_minutes caps).
`evaluate(ckpt, data_dir)` measures a checkpoint on a dataset folder (tables.py).
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parent))
import metrics  # noqa: E402
from configurator import configure  # noqa: E402
from evaluate import dataset_summary, normal_metrics  # noqa: E402
from image_models import IMAGE_ARCHS, ImageConfig, build_image_model  # noqa: E402
from images import NORMAL_SOURCES, render_windows, window_normals  # noqa: E402
from optimisation import OPTIMIZERS, make_optimizer, make_schedule  # noqa: E402
from paths import repo_config, repo_path  # noqa: E402
from plane import signed_normal  # noqa: E402
from train import (end_epoch, finish_run, hardware, load_split, log_row, setup_device,  # noqa: E402
                   split_validation)

DEFAULTS = dict(
    # data: as train.py
    train_dir="data/train", train_shards="", train_samples=0,
    val_dir="", val_shards="", val_samples=0, val_fraction=0.1,
    # images and model (image_models.ImageConfig); d_model .. dropout size the ViT only
    arch="resnet32", image_size=64, normal_source="pca",
    patch=8, d_model=64, n_head=4, n_layer=4, d_ff=128, dropout=0.1,
    # optimisation: as train.py's defaults, on the validation F1 classif
    optimizer="adam", batch_size=128, learning_rate=1e-3, weight_decay=0.0, grad_clip=1.0,
    max_epochs=30, max_minutes=0.0, session_minutes=0.0,
    lr_factor=0.5, lr_patience=2, min_lr=1e-5, early_stop_patience=6, eval_batch_size=512,
    # system
    out_dir="out/images", init_from="scratch",                  # or 'resume' (out_dir/ckpt.pt)
    seed=1337, device="auto", num_threads=0, amp=True, amp_cpu=False, progress=True,
)
CHOICES = {"arch": IMAGE_ARCHS, "normal_source": NORMAL_SOURCES, "optimizer": OPTIMIZERS,
           "init_from": ("scratch", "resume")}


def check_config(cfg: dict) -> None:
    for key, allowed in CHOICES.items():
        if cfg[key] not in allowed:
            raise ValueError(f"{key} must be one of {allowed}, got {cfg[key]!r}")


def image_config(cfg: dict) -> ImageConfig:
    return ImageConfig(**{k: cfg[k] for k in ImageConfig.__dataclass_fields__ if k in cfg})


def render(ds, icfg: ImageConfig) -> np.ndarray:
    """(N, S, S) uint8 images of a Dataset's windows."""
    return render_windows(ds.poses, window_normals(ds, icfg.normal_source), icfg.image_size)


def as_batch(images: np.ndarray | torch.Tensor, device) -> torch.Tensor:
    """uint8 (B, S, S) -> f32 (B, 1, S, S) in [0, 1]."""
    return (torch.as_tensor(images).to(device).float() / 255.0)[:, None]


@torch.no_grad()
def predict(model, images: np.ndarray, batch_size: int, device, amp: bool = False) -> np.ndarray:
    """(N, n_classes) logits of (N, S, S) uint8 images."""
    model.eval()
    out = []
    for i in range(0, len(images), batch_size):
        with torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16, enabled=amp):
            out.append(model(as_batch(images[i:i + batch_size], device)).float().cpu().numpy())
    return np.concatenate(out)


def classif_metrics(cls_true: np.ndarray, logits: np.ndarray) -> dict:
    """F1 classif (macro, %), per class, and accuracy: the paper's definitions (metrics.py)."""
    pred = logits.argmax(-1)
    per_class, present = metrics.f1_per_class(cls_true, pred)
    return {"n": int(len(cls_true)), "n_communicative": int((cls_true > 0).sum()),
            "f1_classif": 100.0 * metrics.macro_f1(cls_true, pred),
            "f1_per_class": [100.0 * float(v) if m else None for v, m in zip(per_class, present)],
            "accuracy_classif": 100.0 * float(np.mean(cls_true == pred))}


def train_epoch(model, opt, images: torch.Tensor, labels: torch.Tensor, cfg: dict, device, epoch: int,
                amp: bool) -> dict:
    """One pass in an order fixed by (seed, epoch); mean loss and samples/s."""
    model.train()
    n = len(labels)
    order = torch.randperm(n, generator=torch.Generator().manual_seed(cfg["seed"] * 1000 + epoch))
    total, t0 = 0.0, time.time()
    bar = tqdm(range(0, n, cfg["batch_size"]), desc=f"epoch {epoch}", disable=not cfg["progress"], leave=False)
    for i in bar:
        idx = order[i:i + cfg["batch_size"]]
        x, y = as_batch(images[idx], device), labels[idx].to(device)   # (B, 1, S, S), (B,)
        with torch.autocast(device_type=torch.device(device).type, dtype=torch.bfloat16, enabled=amp):
            logits = model(x)
        loss = F.cross_entropy(logits.float(), y)                       # the decoder's class loss
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if cfg["grad_clip"] > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg["grad_clip"])
        opt.step()
        total += float(loss.detach()) * len(idx)
    return {"loss_cls": total / n, "samples_per_s": n / max(time.time() - t0, 1e-9)}


def main(argv: list[str]) -> dict:
    cfg = dict(DEFAULTS)
    cfg["config_files"] = configure(cfg, argv)
    check_config(cfg)
    out_dir = Path(cfg["out_dir"])
    out_dir.mkdir(parents=True, exist_ok=True)
    recorded_cfg = repo_config(cfg)
    device, amp = setup_device(cfg)
    torch.manual_seed(cfg["seed"])
    state = {"epoch": 0, "best_score": -math.inf, "best_epoch": 0, "bad_epochs": 0, "wall_s": 0.0}
    resumed = None
    if cfg["init_from"] == "resume":
        resumed = torch.load(out_dir / "ckpt.pt", map_location=device, weights_only=False)
        state = resumed["state"]
    icfg = ImageConfig(**resumed["model_args"]) if resumed else image_config(cfg)

    train, val = split_validation(load_split(cfg["train_dir"], cfg["train_shards"], cfg["train_samples"]), cfg)
    t0 = time.time()
    train_images, val_images = torch.from_numpy(render(train, icfg)), render(val, icfg)
    render_s = time.time() - t0
    labels = torch.from_numpy(train.cls.astype(np.int64))
    print(f"train {len(train)} images, val {len(val)} ({icfg.image_size} px, {icfg.normal_source} normal, "
          f"rendered in {render_s:.0f} s), device {device}")

    model = build_image_model(icfg).to(device)
    opt = make_optimizer(model, cfg)
    sched = make_schedule(opt, {**cfg, "schedule": "plateau"}, 0)
    if resumed:
        model.load_state_dict(resumed["model"])
        opt.load_state_dict(resumed["optimizer"])
        sched.load_state_dict(resumed["scheduler"])
        torch.set_rng_state(resumed["rng"])
        print(f"resumed from {out_dir / 'ckpt.pt'} after epoch {state['epoch']}")
    n_params = sum(p.numel() for p in model.parameters())
    print(f"model: {icfg.arch}, {n_params:,} parameters")
    info = {"hardware": hardware(device), "torch": torch.__version__, "train_samples": len(train),
            "val_samples": len(val), "parameters": n_params, "render_s": round(render_s, 1)}
    dataset_config = train.config()
    started = time.time() - state["wall_s"]
    session_started = time.time()
    while state["epoch"] < cfg["max_epochs"]:
        epoch = state["epoch"] + 1
        epoch_started = time.time()
        tr = train_epoch(model, opt, train_images, labels, cfg, device, epoch, amp)
        m = classif_metrics(val.cls, predict(model, val_images, cfg["eval_batch_size"], device, amp))
        state.update(epoch=epoch, wall_s=time.time() - started)
        sched.step(m["f1_classif"])
        improved = m["f1_classif"] > state["best_score"]
        if improved:
            state.update(best_score=m["f1_classif"], best_epoch=epoch, bad_epochs=0)
        else:
            state["bad_epochs"] += 1
        log_row(out_dir / "metrics.csv", {"epoch": epoch, "lr": opt.param_groups[0]["lr"],
                                          "wall_s": round(state["wall_s"], 1), **tr, "f1_classif": m["f1_classif"],
                                          "accuracy_classif": m["accuracy_classif"], "best": improved})
        print(f"epoch {epoch}: loss {tr['loss_cls']:.4f} | val F1 {m['f1_classif']:.2f}{' *' if improved else ''} | "
              f"{tr['samples_per_s']:.0f} samples/s, {state['wall_s'] / 60:.1f} min")
        ckpt = dict(model=model.state_dict(), optimizer=opt.state_dict(), scheduler=sched.state_dict(),
                    model_args=icfg.to_dict(), config=recorded_cfg, state=dict(state), rng=torch.get_rng_state(),
                    dataset_config=dataset_config, val_metrics=m, train_info=info)
        now = time.time()
        if end_epoch(out_dir, ckpt, improved, info, cfg, now - session_started, now - epoch_started):
            break
    return finish_run(out_dir, info, state, recorded_cfg)


def evaluate(ckpt_path: str | Path, data_dir: str | Path, limit: int = 0) -> dict:
    """A checkpoint's classification metrics on a dataset folder, and beside them the normal the image
    rows of the paper's table report: the PCA of each communicative window's positions, signed as the
    labels are (plane.py; src/eval/pca.rs's whole-window baseline). The image models predict no normal."""
    device = "cuda" if torch.cuda.is_available() else "cpu"
    ckpt = torch.load(ckpt_path, map_location=device, weights_only=False)
    icfg = ImageConfig(**ckpt["model_args"])
    model = build_image_model(icfg).to(device)
    model.load_state_dict(ckpt["model"])
    ds = load_split(str(data_dir), "", limit)
    logits = predict(model, render(ds, icfg), 512, device)
    comm = np.flatnonzero(ds.communicative)
    pca = np.array([signed_normal(ds.poses[i, :, :3], int(ds.cls[i])) for i in comm]).reshape(-1, 3)
    return {"model": repo_path(ckpt_path), "data": repo_path(data_dir), "dataset": dataset_summary(ds),
            "model_args": icfg.to_dict(), "metrics": classif_metrics(ds.cls, logits),
            "pca_normal": normal_metrics(ds.normal[comm], pca) if len(comm) else {}}


if __name__ == "__main__":
    main(sys.argv[1:])
