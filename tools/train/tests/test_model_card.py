"""model_card.py sections that read other tools' output."""

from __future__ import annotations

import model_card


def test_the_duration_sweep_section_lists_every_duration():
    report = {"durations": [
        {"t_exec_s": 3.0, "samples": 120, "class_accuracy_pct": 23.33, "size_mae_m": 0.2, "eg_median_deg": 40.0,
         "not_drawn": 0},
        {"t_exec_s": 7.2, "samples": 118, "class_accuracy_pct": 92.4, "size_mae_m": 0.05, "eg_median_deg": None,
         "not_drawn": 2}]}
    lines = model_card.duration_section(report)
    assert lines[0] == "## Duration sweep"
    assert "| 3 | 120 | 23.3 | 0.200 | 40.0 |" in lines
    assert "| 7.2 | 118 | 92.4 | 0.050 | – |" in lines
    assert model_card.duration_section({}) == [], "an eval without the sweep adds nothing"
