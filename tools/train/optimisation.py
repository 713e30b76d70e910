"""Optimisers and learning-rate schedules of train.py (options `optimizer`, `schedule`).

    adam     torch Adam, weight_decay as L2 in the gradient (the paper's optimiser)
    adamw    decoupled weight decay on matrices and kernels only
    plateau  ReduceLROnPlateau on the validation score, stepped once an epoch (the paper's schedule)
    cosine   WarmupCosine, stepped once an optimiser step
"""

from __future__ import annotations

import math

import torch

OPTIMIZERS = ("adam", "adamw")
SCHEDULES = ("plateau", "cosine")


def make_optimizer(model: torch.nn.Module, cfg: dict) -> torch.optim.Optimizer:
    if cfg["optimizer"] == "adam":
        return torch.optim.Adam(model.parameters(), lr=cfg["learning_rate"], weight_decay=cfg["weight_decay"])
    if cfg["optimizer"] == "adamw":
        # Decaying biases and LayerNorm gains only pulls them towards 0; matrices and kernels carry the capacity.
        decay = [p for p in model.parameters() if p.dim() >= 2]
        other = [p for p in model.parameters() if p.dim() < 2]
        groups = [{"params": decay, "weight_decay": cfg["weight_decay"]}, {"params": other, "weight_decay": 0.0}]
        return torch.optim.AdamW(groups, lr=cfg["learning_rate"])
    raise ValueError(f"optimizer must be one of {OPTIMIZERS}, got {cfg['optimizer']!r}")


class WarmupCosine:
    """Linear warm-up to `peak` over `warmup` optimiser steps, then a half cosine from `peak` to
    `floor` at step `total`, held at `floor` after. `total` starts as max_epochs x steps per epoch;
    fit_budget shortens it for a wall-time cap. Its whole state goes into the checkpoint."""

    def __init__(self, opt: torch.optim.Optimizer, peak: float, floor: float, warmup: int, total: int):
        self.opt = opt
        self.peak, self.floor, self.warmup, self.total = peak, floor, warmup, total
        self.steps = 0
        self._apply()

    def lr(self) -> float:
        """The learning rate of the next optimiser step."""
        if self.steps < self.warmup:
            return self.peak * (self.steps + 1) / self.warmup
        progress = min(1.0, (self.steps - self.warmup) / max(1, self.total - self.warmup))
        return self.floor + 0.5 * (self.peak - self.floor) * (1.0 + math.cos(math.pi * progress))

    def _apply(self) -> None:
        for group in self.opt.param_groups:
            group["lr"] = self.lr()

    def step(self) -> None:
        self.steps += 1
        self._apply()

    def fit_budget(self, budget_s: float, wall_s: float) -> None:
        """Ends the cosine where the steps taken in `wall_s` (training, validation and waiting for
        data, as the cap counts them), continued at the same pace, reach `budget_s`."""
        self.total = min(self.total, round(self.steps * budget_s / max(wall_s, 1e-9)))

    def state_dict(self) -> dict:
        return {k: v for k, v in vars(self).items() if k != "opt"}

    def load_state_dict(self, state: dict) -> None:
        vars(self).update(state)
        self._apply()


def make_schedule(opt: torch.optim.Optimizer, cfg: dict, steps_per_epoch: int):
    if cfg["schedule"] == "plateau":
        return torch.optim.lr_scheduler.ReduceLROnPlateau(opt, mode="max", factor=cfg["lr_factor"],
                                                          patience=cfg["lr_patience"], min_lr=cfg["min_lr"])
    if cfg["schedule"] == "cosine":
        return WarmupCosine(opt, cfg["learning_rate"], cfg["min_lr"], cfg["warmup_steps"],
                            cfg["max_epochs"] * steps_per_epoch)
    raise ValueError(f"schedule must be one of {SCHEDULES}, got {cfg['schedule']!r}")
