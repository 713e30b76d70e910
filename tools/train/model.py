"""3DTrajDecoder: the paper's multi-task Transformer over a window of observed poses.

Input `poses` (B, L, 9) f32: position x, y, z (observer frame: x right, y down, z depth; m) and R6D
(first two columns of the rotation body -> observer). The model builds its own features, so the
exported ONNX graph takes the raw window (DESIGN.md, decoder contract):

    pos     position normalised by the extrema of the sampling distribution, (p - mid) / half  -> ~[-1, 1]
    relpos  position minus the window's first position (m)
    orient  R6D as given

`arch` picks the sequence encoder: "transformer" (below, the paper's model) or "lstm" (lstm_decoder.py,
the paper's LSTM baseline); both share the features and the four heads (MultiTaskDecoder).

Pipeline ("Architecture"): features (B, L, D_i) -> Conv1d(k, stride k) -> (B, L/k, d) -> prepend a
learnable [CLS] -> + sinusoidal positional encoding -> N encoder layers -> heads:
    class   MLP on the final [CLS] state          -> (B, n_classes) logits
    size    MLP on [CLS]                          -> (B,) m
    normal  MLP on [CLS], normalised to unit norm -> (B, 3)
    seg     ConvTranspose1d(k, stride k) on the sequence tokens back to L samples, then a per-sample
            linear classifier                     -> (B, L, n_classes) logits
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from metrics import Heads

FEATURE_DIMS = {"pos": 3, "relpos": 3, "orient": 6}
ARCHS = ("transformer", "lstm")


@dataclass
class DecoderConfig:
    window: int = 360                # L: poses per window (12 s at 30 Hz)
    n_classes: int = 10              # 0 non-communicative + 9 kinemes (DESIGN.md class ids)
    features: tuple = ("pos", "relpos", "orient")  # the paper's default: all three inputs
    pos_min: tuple = (-6.0, -6.0, 0.0)  # extrema of the sampling distribution per axis (m);
    pos_max: tuple = (6.0, 6.0, 7.0)    # train.py derives them from the dataset config
    k: int = 4                       # Conv1d downsampling factor (paper: k = 4)
    d_model: int = 64
    n_head: int = 4
    n_layer: int = 3
    d_ff: int = 256                  # feed-forward width of an encoder layer
    d_head: int = 64                 # hidden width of the class / size / normal MLPs
    dropout: float = 0.1
    # Multiply the Conv1d embedding by sqrt(d_model) before the positional encoding is added, as
    # Vaswani et al. do. Tried against slow early learning; no measurable effect over 3 epochs
    # (model card), so off by default.
    scale_embed: bool = False
    # LayerNorm placement in the encoder layers: True = pre-LN (x + f(LN(x)), the layers every
    # shipped checkpoint was trained with, so checkpoints without the field load as True);
    # False = post-LN (LN(x + f(x)), Vaswani et al. and PyTorch's default), for the ablation.
    norm_first: bool = True
    # The sequence encoder: "transformer" (every shipped checkpoint; checkpoints without the field
    # load as it) or "lstm" (lstm_decoder.py: n_layer LSTM layers of width d_model; n_head, d_ff,
    # norm_first unused).
    arch: str = "transformer"

    def __post_init__(self):
        self.features = tuple(self.features)
        self.pos_min = tuple(float(v) for v in self.pos_min)
        self.pos_max = tuple(float(v) for v in self.pos_max)
        unknown = [f for f in self.features if f not in FEATURE_DIMS]
        if unknown or not self.features:
            raise ValueError(f"features must be a non-empty subset of {list(FEATURE_DIMS)}, got {self.features}")
        if self.arch not in ARCHS:
            raise ValueError(f"arch must be one of {ARCHS}, got {self.arch!r}")
        if self.window % self.k:
            raise ValueError(f"window {self.window} must be a multiple of k = {self.k}")
        if self.d_model % self.n_head:
            raise ValueError(f"d_model {self.d_model} must be a multiple of n_head {self.n_head}")

    @property
    def in_dim(self) -> int:
        return sum(FEATURE_DIMS[f] for f in self.features)

    def to_dict(self) -> dict:
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


def sinusoidal_encoding(length: int, dim: int) -> torch.Tensor:
    """(length, dim) encodings of Vaswani et al.: sin on even channels, cos on odd ones."""
    pos = torch.arange(length, dtype=torch.float64)[:, None]                 # (T, 1)
    freq = torch.exp(-math.log(10000.0) * torch.arange(0, dim, 2, dtype=torch.float64) / dim)
    pe = torch.zeros(length, dim, dtype=torch.float64)
    pe[:, 0::2] = torch.sin(pos * freq)
    pe[:, 1::2] = torch.cos(pos * freq[: dim // 2])
    return pe.float()


class FeatureBuilder(nn.Module):
    """poses (B, L, 9) -> features (B, L, D_i), in the order of `cfg.features`."""

    def __init__(self, cfg: DecoderConfig):
        super().__init__()
        self.features = cfg.features
        lo = torch.tensor(cfg.pos_min)
        hi = torch.tensor(cfg.pos_max)
        self.register_buffer("pos_mid", (hi + lo) / 2)   # (3,)
        self.register_buffer("pos_half", (hi - lo) / 2)  # (3,)

    def forward(self, poses: torch.Tensor) -> torch.Tensor:
        p = poses[:, :, 0:3]                              # (B, L, 3) m
        parts = []
        for name in self.features:
            if name == "pos":
                parts.append((p - self.pos_mid) / self.pos_half)
            elif name == "relpos":
                parts.append(p - p[:, 0:1, :])
            else:  # orient
                parts.append(poses[:, :, 3:9])
        return torch.cat(parts, dim=-1)                   # (B, L, D_i)


class SelfAttention(nn.Module):
    """Multi-head self-attention written out (plain MatMul / Softmax in ONNX, any runtime runs it)."""

    def __init__(self, cfg: DecoderConfig):
        super().__init__()
        self.n_head = cfg.n_head
        self.qkv = nn.Linear(cfg.d_model, 3 * cfg.d_model)
        self.proj = nn.Linear(cfg.d_model, cfg.d_model)
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        B, T, C = x.shape
        hs = C // self.n_head
        q, k, v = self.qkv(x).split(C, dim=2)                          # 3 x (B, T, C)
        q = q.reshape(B, T, self.n_head, hs).transpose(1, 2)           # (B, nh, T, hs)
        k = k.reshape(B, T, self.n_head, hs).transpose(1, 2)           # (B, nh, T, hs)
        v = v.reshape(B, T, self.n_head, hs).transpose(1, 2)           # (B, nh, T, hs)
        att = (q @ k.transpose(-2, -1)) * (1.0 / math.sqrt(hs))        # (B, nh, T, T)
        att = self.drop(torch.softmax(att, dim=-1))
        y = (att @ v).transpose(1, 2).reshape(B, T, C)                 # (B, T, C)
        return self.drop(self.proj(y))


class EncoderLayer(nn.Module):
    """Transformer encoder layer, pre-norm by default (pre-norm trains stably without warm-up);
    `cfg.norm_first = False` gives the post-norm layer with the same parameters."""

    def __init__(self, cfg: DecoderConfig):
        super().__init__()
        self.norm_first = cfg.norm_first
        self.ln1 = nn.LayerNorm(cfg.d_model)
        self.attn = SelfAttention(cfg)
        self.ln2 = nn.LayerNorm(cfg.d_model)
        self.ff = nn.Sequential(
            nn.Linear(cfg.d_model, cfg.d_ff), nn.GELU(), nn.Linear(cfg.d_ff, cfg.d_model), nn.Dropout(cfg.dropout),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, T, C) -> (B, T, C)
        if self.norm_first:
            x = x + self.attn(self.ln1(x))
            return x + self.ff(self.ln2(x))
        x = self.ln1(x + self.attn(x))
        return self.ln2(x + self.ff(x))


def mlp(d_in: int, d_hidden: int, d_out: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(d_in, d_hidden), nn.GELU(), nn.Linear(d_hidden, d_out))


class MultiTaskDecoder(nn.Module):
    """What the decoders share: the four heads over an encoder's output, and the output dict of the
    decoder contract. A subclass builds its features and encoder, calls `build_heads` (where it
    calls it fixes the seeded initialisation order) and ends its forward with `head_outputs`."""

    def build_heads(self, cfg: DecoderConfig) -> None:
        self.class_head = mlp(cfg.d_model, cfg.d_head, cfg.n_classes)
        self.size_head = mlp(cfg.d_model, cfg.d_head, 1)
        self.normal_head = mlp(cfg.d_model, cfg.d_head, 3)
        self.seg_up = nn.ConvTranspose1d(cfg.d_model, cfg.d_model, kernel_size=cfg.k, stride=cfg.k)
        self.seg_out = nn.Conv1d(cfg.d_model, cfg.n_classes, kernel_size=1)

    def head_outputs(self, g: torch.Tensor, tokens: torch.Tensor) -> dict[str, torch.Tensor]:
        """g (B, C): the global state; tokens (B, T, C): one state per k poses."""
        n = self.normal_head(g)                                   # (B, 3)
        n = n / torch.sqrt((n * n).sum(dim=-1, keepdim=True) + 1e-12)
        s = F.gelu(self.seg_up(tokens.transpose(1, 2)))           # (B, C, L)
        seg = self.seg_out(s).transpose(1, 2)                     # (B, L, n_classes)
        return {
            "class_logits": self.class_head(g),                   # (B, n_classes)
            "seg_logits": seg,                                    # (B, L, n_classes)
            "size": self.size_head(g).squeeze(-1),                # (B,) m
            "normal": n,                                          # (B, 3) unit
        }

    def num_params(self) -> int:
        return sum(p.numel() for p in self.parameters())


class TrajDecoder(MultiTaskDecoder):
    def __init__(self, cfg: DecoderConfig):
        super().__init__()
        self.cfg = cfg
        T = cfg.window // cfg.k
        self.features = FeatureBuilder(cfg)
        self.embed = nn.Conv1d(cfg.in_dim, cfg.d_model, kernel_size=cfg.k, stride=cfg.k)
        self.embed_scale = math.sqrt(cfg.d_model) if cfg.scale_embed else 1.0
        self.cls_token = nn.Parameter(torch.zeros(1, 1, cfg.d_model))
        self.register_buffer("pos_enc", sinusoidal_encoding(T + 1, cfg.d_model)[None])  # (1, T+1, C)
        self.drop = nn.Dropout(cfg.dropout)
        self.layers = nn.ModuleList(EncoderLayer(cfg) for _ in range(cfg.n_layer))
        self.ln_f = nn.LayerNorm(cfg.d_model)
        self.build_heads(cfg)
        nn.init.normal_(self.cls_token, std=0.02)

    def forward(self, poses: torch.Tensor) -> dict[str, torch.Tensor]:
        B = poses.shape[0]
        x = self.features(poses)                                  # (B, L, D_i)
        x = self.embed(x.transpose(1, 2)).transpose(1, 2) * self.embed_scale  # (B, T, C), T = L / k
        cls = self.cls_token.expand(B, -1, -1)                    # (B, 1, C)
        x = self.drop(torch.cat([cls, x], dim=1) + self.pos_enc)  # (B, T+1, C)
        for layer in self.layers:
            x = layer(x)
        x = self.ln_f(x)                                          # (B, T+1, C)
        return self.head_outputs(x[:, 0], x[:, 1:])               # the [CLS] state, the sequence tokens


def build_decoder(cfg: DecoderConfig) -> MultiTaskDecoder:
    """The decoder `cfg.arch` names."""
    if cfg.arch == "lstm":
        from lstm_decoder import LstmDecoder  # imported here: lstm_decoder.py builds on this module
        return LstmDecoder(cfg)
    return TrajDecoder(cfg)


@dataclass
class LossWeights:
    """Per-head weights; 0 switches a head's loss off (the paper's head ablation)."""

    cls: float = 1.0
    seg: float = 1.0
    size: float = 1.0
    normal: float = 1.0

    def trained(self) -> Heads:
        """Which heads learn (class, seg, size, normal): those with a weight above 0."""
        return (self.cls > 0, self.seg > 0, self.size > 0, self.normal > 0)


def losses(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor], w: LossWeights,
           label_smoothing: float = 0.0, totals: tuple | None = None) -> dict[str, torch.Tensor]:
    """The paper's multi-task loss: CE (class, seg), L1 (size), 1 - n_hat . n (normal); size and
    normal only on communicative samples (class > 0). Returns each term and the weighted `total`.
    `label_smoothing` > 0 smooths both cross-entropies' targets (0 = the paper's plain CE).
    `totals` (samples, communicative samples), when `batch` is one rank's rows of a larger batch
    (distributed.py): the larger batch's counts, the means' denominators, so that the ranks'
    losses add up to the larger batch's."""
    cls = batch["class"].long()                                    # (B,)
    seg = batch["seg"].long()                                      # (B, L)
    comm = cls > 0                                                 # (B,)
    seg_logits = out["seg_logits"].reshape(-1, out["seg_logits"].shape[-1])
    if totals is None:
        l_cls = F.cross_entropy(out["class_logits"], cls, label_smoothing=label_smoothing)
        l_seg = F.cross_entropy(seg_logits, seg.reshape(-1), label_smoothing=label_smoothing)
        n_comm = comm.sum().clamp_min(1)
    else:
        samples, n_comm = totals
        l_cls = F.cross_entropy(out["class_logits"], cls, label_smoothing=label_smoothing, reduction="sum") / samples
        l_seg = F.cross_entropy(seg_logits, seg.reshape(-1), label_smoothing=label_smoothing,
                                reduction="sum") / (samples * seg.shape[1])
        n_comm = n_comm.clamp_min(1)
    l_size = ((out["size"] - batch["size"]).abs() * comm).sum() / n_comm
    dot = (out["normal"] * batch["normal"]).sum(dim=-1)            # (B,)
    l_normal = ((1.0 - dot) * comm).sum() / n_comm
    total = w.cls * l_cls + w.seg * l_seg + w.size * l_size + w.normal * l_normal
    return {"total": total, "cls": l_cls, "seg": l_seg, "size": l_size, "normal": l_normal}
