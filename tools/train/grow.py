"""Deepen a trained decoder without changing what it computes, so that a run can go on with more
layers from where a smaller model stopped:

    train.py CONFIG --init_from=finetune --init_ckpt=campaign/run/best.pt --grow_layers=6

A pre-LN layer adds its attention and its feed-forward output to the residual stream; with both
output projections at zero it adds nothing, so the new layers start as the identity and the
grown model's outputs equal the old one's. Training moves them from there: the zeroed
projections get gradients at once, and through them the rest of the layer.
The new layers go after the old ones, right before the final LayerNorm.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from export import example_windows  # noqa: E402
from model import DecoderConfig, EncoderLayer, TrajDecoder  # noqa: E402

MAX_DIFFERENCE = 1e-5  # float32 round-off only: the identity layers add exact zeros


def identity_layer(cfg: DecoderConfig, seed: int) -> EncoderLayer:
    """A pre-LN layer that adds zero to the residual stream: its two output projections are 0."""
    with torch.random.fork_rng():  # seeds this layer only: the caller's RNG stream goes on as it was
        torch.manual_seed(seed)
        layer = EncoderLayer(cfg)
    for proj in (layer.attn.proj, layer.ff[2]):
        torch.nn.init.zeros_(proj.weight)
        torch.nn.init.zeros_(proj.bias)
    return layer


def deepen(model: TrajDecoder, n_layer: int, seed: int = 0) -> TrajDecoder:
    """`model` with identity layers appended up to `n_layer` encoder layers (a new model)."""
    cfg = model.cfg
    if cfg.arch != "transformer":
        raise ValueError(f"only the Transformer decoder grows by layers, not arch {cfg.arch!r}")
    if not cfg.norm_first:
        raise ValueError("only pre-LN layers can start as the identity (norm_first=False adds a LayerNorm)")
    if n_layer <= cfg.n_layer:
        raise ValueError(f"n_layer {n_layer} must exceed the model's {cfg.n_layer} layers")
    grown = TrajDecoder(dataclasses.replace(cfg, n_layer=n_layer))
    state = grown.state_dict()
    state.update(model.state_dict())  # every old tensor keeps its name: the first layers, embed, heads
    grown.load_state_dict(state)
    for i in range(cfg.n_layer, n_layer):
        grown.layers[i] = identity_layer(grown.cfg, seed + i)
    return grown


def max_difference(a: TrajDecoder, b: TrajDecoder) -> float:
    """Largest output difference of two decoders on plausible pose windows (eval mode)."""
    poses = torch.from_numpy(example_windows(4, a.cfg.window, seed=0))
    with torch.no_grad():
        out_a, out_b = a.eval()(poses), b.eval()(poses)
    return max(float((out_a[k] - out_b[k]).abs().max()) for k in out_a)
