"""bf16 autocast on this CPU: training throughput with and without it, side by side in one run.

Whether bf16 pays depends on the CPU: with AMX or AVX512-BF16 it trained 1.3-1.5x faster here
(shared/NOTES.md); without them PyTorch emulates bf16 and it is slower than fp32. train.py's
`amp_cpu = True` autocasts only where the CPU has the instructions; this measures that choice.

  .venv/bin/python tools/bench/amp_cpu.py                 # the campaign's model (d64, 3 layers)
  .venv/bin/python tools/bench/amp_cpu.py --d-model 128 --layers 4 --rounds 3

Each round times `--steps` optimiser steps (batch 128, random windows: speed does not depend on
the data) in fp32, then in bf16; prints samples/s per mode and the ratio bf16 / fp32 per round.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools/train"))
from model import DecoderConfig, LossWeights, build_decoder, losses  # noqa: E402
from train import cpu_has_bf16  # noqa: E402


def random_batch(cfg: DecoderConfig, batch: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
    normal = torch.nn.functional.normalize(torch.randn(batch, 3, generator=gen), dim=-1)
    return {"poses": torch.randn(batch, cfg.window, 9, generator=gen),
            "class": torch.randint(0, cfg.n_classes, (batch,), generator=gen),
            "seg": torch.randint(0, 2, (batch, cfg.window), generator=gen),
            "size": torch.rand(batch, generator=gen), "normal": normal}


def steps_per_s(model, opt, data, steps: int, amp: bool) -> float:
    """Optimiser steps per second, as train.py's epoch loop takes them."""
    t0 = time.perf_counter()
    for _ in range(steps):
        with torch.autocast(device_type="cpu", dtype=torch.bfloat16, enabled=amp):
            out = model(data["poses"])
        loss = losses({k: v.float() for k, v in out.items()}, data, LossWeights(), 0.1)
        opt.zero_grad(set_to_none=True)
        loss["total"].backward()
        opt.step()
    return steps / (time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--d-model", type=int, default=64)
    ap.add_argument("--layers", type=int, default=3)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--steps", type=int, default=20, help="timed steps per mode and round")
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args(argv)
    cfg = DecoderConfig(d_model=a.d_model, n_layer=a.layers, d_ff=4 * a.d_model)
    model = build_decoder(cfg)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    data = random_batch(cfg, a.batch, torch.Generator().manual_seed(0))
    print(f"d_model {a.d_model}, {a.layers} layers, batch {a.batch}, {torch.get_num_threads()} threads; "
          f"CPU bf16 instructions (AMX or AVX512-BF16): {'yes' if cpu_has_bf16() else 'no'}")
    for amp in (False, True):
        steps_per_s(model, opt, data, 3, amp)                       # warm-up: allocator, kernels
    ratios = []
    for r in range(a.rounds):
        fp32 = steps_per_s(model, opt, data, a.steps, False) * a.batch
        bf16 = steps_per_s(model, opt, data, a.steps, True) * a.batch
        ratios.append(bf16 / fp32)
        print(f"round {r + 1}: fp32 {fp32:.0f} samples/s, bf16 {bf16:.0f} samples/s, bf16/fp32 {bf16 / fp32:.2f}x")
    print(f"median bf16/fp32: {statistics.median(ratios):.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
