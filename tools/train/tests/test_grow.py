"""grow.py: a deepened decoder computes what the original did, and its new layers train."""

from __future__ import annotations

import pytest
import torch

import grow
from export import example_windows
from model import DecoderConfig, LossWeights, TrajDecoder, losses

TINY = dict(d_model=16, n_head=2, n_layer=2, d_ff=32, d_head=16, dropout=0.0)


def _trained_like(cfg: DecoderConfig) -> TrajDecoder:
    """A small decoder with non-trivial weights in every tensor (as a trained one has)."""
    torch.manual_seed(1)
    model = TrajDecoder(cfg)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return model


def test_a_deepened_decoder_gives_the_same_outputs():
    model = _trained_like(DecoderConfig(**TINY))
    grown = grow.deepen(model, 5)
    assert grown.cfg.n_layer == 5 and len(grown.layers) == 5
    assert grown.num_params() > model.num_params()
    assert grow.max_difference(model, grown) <= grow.MAX_DIFFERENCE
    for old, new in zip(model.layers, grown.layers):  # the old layers come first, unchanged
        torch.testing.assert_close(old.ff[0].weight, new.ff[0].weight)


def test_the_new_layers_get_gradients_from_the_first_step():
    grown = grow.deepen(_trained_like(DecoderConfig(**TINY)), 3).train()
    poses = torch.from_numpy(example_windows(4, grown.cfg.window, seed=2))
    batch = {"class": torch.tensor([0, 1, 2, 3]), "seg": torch.randint(0, 10, (4, grown.cfg.window)),
             "size": torch.rand(4), "normal": torch.nn.functional.normalize(torch.randn(4, 3), dim=-1)}
    losses(grown(poses), batch, LossWeights())["total"].backward()
    new = grown.layers[2]
    assert new.attn.proj.weight.grad.abs().sum() > 0
    assert new.ff[2].weight.grad.abs().sum() > 0


def test_deepen_refuses_what_cannot_start_as_the_identity():
    with pytest.raises(ValueError, match="pre-LN"):
        grow.deepen(TrajDecoder(DecoderConfig(**{**TINY, "norm_first": False})), 4)
    with pytest.raises(ValueError, match="must exceed"):
        grow.deepen(TrajDecoder(DecoderConfig(**TINY)), 2)
