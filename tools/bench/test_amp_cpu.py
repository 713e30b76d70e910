"""amp_cpu.py on a tiny model: both modes train, and the report names the CPU's bf16 support."""

from __future__ import annotations

import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import amp_cpu  # noqa: E402


def test_it_times_both_modes_and_reports_their_ratio(capsys):
    assert amp_cpu.main(["--d-model", "16", "--layers", "1", "--batch", "4", "--steps", "1", "--rounds", "2"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"bf16 instructions \(AMX or AVX512-BF16\): (yes|no)", out)
    rounds = re.findall(r"fp32 (\d+) samples/s, bf16 (\d+) samples/s, bf16/fp32 ([\d.]+)x", out)
    assert len(rounds) == 2 and all(int(a) > 0 and int(b) > 0 for a, b, _ in rounds)
    assert re.search(r"median bf16/fp32: [\d.]+x", out)
