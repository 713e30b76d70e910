"""The paper's LSTM baseline ("Multiple models comparison"): the 3DTrajDecoder with its Transformer
encoder replaced by a unidirectional LSTM, everything else the same (model.py).

    features (B, L, D_i) -> Conv1d(k, stride k) -> (B, T, d) -> n_layer LSTM layers of width d
    -> per-step states (B, T, d) -> LayerNorm -> heads:
        class, size, normal   MLPs on the last step's state (all the LSTM has read; the causal
                              counterpart of the Transformer's [CLS])
        seg                   the transposed convolution on the per-step states, as the Transformer's

The paper gives no size for its LSTM; the kit's d_model and n_layer set it (n_head, d_ff and
norm_first are unused). The k = 4 embedding keeps the recurrence at L / k = 90 steps.

Export: PyTorch trains with the fused nn.LSTM; while torch.onnx.export traces, the same weights run
as an unrolled cell (`unrolled_lstm`, 90 steps per layer), so the ONNX graph holds the ops of the
shipped Transformer graph (MatMul, Add, Mul, Split, Gather, Unsqueeze, Concat, ...) plus the
element-wise Sigmoid and Tanh, instead of the ONNX LSTM op, whose support in tract (the Rust
runtime) this project has never tested. export.parity checks the two forms against each other
(<= 1e-4).
"""

from __future__ import annotations

import torch
import torch.nn as nn

from model import DecoderConfig, FeatureBuilder, MultiTaskDecoder


def lstm_cell(x_proj: torch.Tensor, h: torch.Tensor | None, c: torch.Tensor | None, w_hh: torch.Tensor):
    """One step of PyTorch's LSTM (gates i, f, g, o in that order). x_proj (B, 4H): the input's
    projection with both biases; h, c (B, H) or None for the zero state of the first step (no zero
    tensor of a dynamic batch in the graph)."""
    gates = x_proj if h is None else x_proj + h @ w_hh.T          # (B, 4H)
    i, f, g, o = gates.split(w_hh.shape[1], dim=-1)                # 4 x (B, H); a static H: one Split node
    c_new = torch.sigmoid(i) * torch.tanh(g)
    if c is not None:
        c_new = c_new + torch.sigmoid(f) * c
    return torch.sigmoid(o) * torch.tanh(c_new), c_new


def unrolled_lstm(lstm: nn.LSTM, x: torch.Tensor) -> torch.Tensor:
    """nn.LSTM's output (batch_first, unidirectional, eval: no inter-layer dropout) computed step by
    step from its weights: x (B, T, C) -> (B, T, H)."""
    for layer in range(lstm.num_layers):
        w_ih = getattr(lstm, f"weight_ih_l{layer}")                # (4H, C)
        w_hh = getattr(lstm, f"weight_hh_l{layer}")                # (4H, H)
        bias = getattr(lstm, f"bias_ih_l{layer}") + getattr(lstm, f"bias_hh_l{layer}")
        x_proj = x @ w_ih.T + bias                                 # (B, T, 4H): every step's input at once
        h = c = None
        states = []
        for t in range(x.shape[1]):
            h, c = lstm_cell(x_proj[:, t], h, c, w_hh)
            states.append(h)
        x = torch.stack(states, dim=1)                             # (B, T, H)
    return x


class LstmDecoder(MultiTaskDecoder):
    def __init__(self, cfg: DecoderConfig):
        super().__init__()
        self.cfg = cfg
        self.features = FeatureBuilder(cfg)
        self.embed = nn.Conv1d(cfg.in_dim, cfg.d_model, kernel_size=cfg.k, stride=cfg.k)
        self.drop = nn.Dropout(cfg.dropout)
        self.lstm = nn.LSTM(cfg.d_model, cfg.d_model, num_layers=cfg.n_layer, batch_first=True,
                            dropout=cfg.dropout if cfg.n_layer > 1 else 0.0)
        self.ln_f = nn.LayerNorm(cfg.d_model)
        self.build_heads(cfg)

    def forward(self, poses: torch.Tensor) -> dict[str, torch.Tensor]:
        x = self.features(poses)                                   # (B, L, D_i)
        x = self.drop(self.embed(x.transpose(1, 2)).transpose(1, 2))  # (B, T, C), T = L / k
        if torch.onnx.is_in_onnx_export():
            h = unrolled_lstm(self.lstm, x)                        # plain ops in the graph
        else:
            h = self.lstm(x)[0]                                    # (B, T, C) fused kernel
        h = self.ln_f(h)
        return self.head_outputs(h[:, -1], h)                      # the last state, every step's state
