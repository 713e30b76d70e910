"""The paper's image baselines ("Creation of an image dataset"): classifiers of a rendered window
(images.py), images (B, 1, S, S) in [0, 1] -> class logits (B, n_classes).

    resnet32  He et al. (2016), section 4.2, the CIFAR network: a 3x3 convolution of 16 channels,
              3 stages of 5 basic blocks (16, 32, 64 channels, stride 2 into stages 2 and 3), global
              average pooling, a linear classifier: 6 x 5 + 2 = 32 layers. Shortcuts are identities,
              zero-padded where the channels double ("option A", as the paper's CIFAR runs).
    vit       a small Vision Transformer (Dosovitskiy et al. 2021): non-overlapping patches embedded
              by a strided convolution, a learnable [CLS] and learnable position embeddings, the
              decoder's pre-LN encoder layers (model.EncoderLayer), an MLP head on the final [CLS].
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from images import NORMAL_SOURCES
from model import DecoderConfig, EncoderLayer, mlp

IMAGE_ARCHS = ("resnet32", "vit")


@dataclass
class ImageConfig:
    arch: str = "resnet32"
    image_size: int = 64             # px (the paper's figure: 740)
    normal_source: str = "pca"       # the plane the windows are drawn on (images.py)
    n_classes: int = 10
    # vit only
    patch: int = 8                   # px per patch side: (64 / 8)^2 = 64 tokens
    d_model: int = 64
    n_head: int = 4
    n_layer: int = 4
    d_ff: int = 128
    dropout: float = 0.1

    def __post_init__(self):
        if self.arch not in IMAGE_ARCHS:
            raise ValueError(f"arch must be one of {IMAGE_ARCHS}, got {self.arch!r}")
        if self.normal_source not in NORMAL_SOURCES:
            raise ValueError(f"normal_source must be one of {NORMAL_SOURCES}, got {self.normal_source!r}")
        if self.arch == "vit" and self.image_size % self.patch:
            raise ValueError(f"image_size {self.image_size} must be a multiple of patch {self.patch}")
        if self.arch == "resnet32" and self.image_size % 4:
            raise ValueError(f"image_size {self.image_size} must be a multiple of 4 (two stride-2 stages)")

    def to_dict(self) -> dict:
        return asdict(self)


class BasicBlock(nn.Module):
    """Two 3x3 convolutions with batch norm; the identity shortcut subsamples and zero-pads the
    channels when the block halves the resolution (option A)."""

    def __init__(self, c_in: int, c_out: int, stride: int):
        super().__init__()
        self.conv1 = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(c_out)
        self.conv2 = nn.Conv2d(c_out, c_out, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(c_out)
        self.stride, self.pad = stride, c_out - c_in

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # (B, c_in, H, W) -> (B, c_out, H/s, W/s)
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        shortcut = x[:, :, ::self.stride, ::self.stride]
        if self.pad:
            shortcut = F.pad(shortcut, (0, 0, 0, 0, 0, self.pad))
        return F.relu(y + shortcut)


class ResNet32(nn.Module):
    BLOCKS_PER_STAGE = 5  # n = 5: 6n + 2 = 32 layers
    WIDTHS = (16, 32, 64)

    def __init__(self, cfg: ImageConfig):
        super().__init__()
        self.cfg = cfg
        self.stem = nn.Sequential(nn.Conv2d(1, 16, 3, padding=1, bias=False), nn.BatchNorm2d(16), nn.ReLU())
        blocks, c_in = [], 16
        for stage, c_out in enumerate(self.WIDTHS):
            for b in range(self.BLOCKS_PER_STAGE):
                blocks.append(BasicBlock(c_in, c_out, stride=2 if stage and not b else 1))
                c_in = c_out
        self.blocks = nn.Sequential(*blocks)
        self.fc = nn.Linear(c_in, cfg.n_classes)
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")  # He et al.'s init

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        x = self.blocks(self.stem(images))                         # (B, 64, S/4, S/4)
        return self.fc(x.mean(dim=(2, 3)))                         # (B, n_classes)


class VisionTransformer(nn.Module):
    def __init__(self, cfg: ImageConfig):
        super().__init__()
        self.cfg = cfg
        tokens = (cfg.image_size // cfg.patch) ** 2
        self.embed = nn.Conv2d(1, cfg.d_model, kernel_size=cfg.patch, stride=cfg.patch)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, cfg.d_model))
        self.pos_embed = nn.Parameter(torch.zeros(1, tokens + 1, cfg.d_model))
        self.drop = nn.Dropout(cfg.dropout)
        # the decoder's encoder layer, configured by the fields it reads
        layer_cfg = DecoderConfig(d_model=cfg.d_model, n_head=cfg.n_head, d_ff=cfg.d_ff, dropout=cfg.dropout)
        self.layers = nn.ModuleList(EncoderLayer(layer_cfg) for _ in range(cfg.n_layer))
        self.ln_f = nn.LayerNorm(cfg.d_model)
        self.head = mlp(cfg.d_model, cfg.d_model, cfg.n_classes)
        nn.init.normal_(self.cls_token, std=0.02)
        nn.init.normal_(self.pos_embed, std=0.02)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        B = images.shape[0]
        x = self.embed(images).flatten(2).transpose(1, 2)          # (B, T, C), T = (S / patch)^2
        x = torch.cat([self.cls_token.expand(B, -1, -1), x], dim=1)  # (B, T+1, C)
        x = self.drop(x + self.pos_embed)
        for layer in self.layers:
            x = layer(x)
        return self.head(self.ln_f(x[:, 0]))                       # (B, n_classes)


def build_image_model(cfg: ImageConfig) -> nn.Module:
    return ResNet32(cfg) if cfg.arch == "resnet32" else VisionTransformer(cfg)
