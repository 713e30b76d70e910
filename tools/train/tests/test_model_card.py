"""model_card.py sections that read other tools' output."""

from __future__ import annotations

import csv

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


def test_the_campaign_section_lists_every_session_the_curve_and_the_studies(tmp_path):
    campaign = tmp_path / "tools" / "campaign"
    (campaign / "recipe_study_10min").mkdir(parents=True)
    (campaign / "next_phase_study_20min").mkdir(parents=True)
    fields = ["session", "phase", "date", "first_epoch", "last_epoch", "wall_min", "samples_per_s", "hardware",
              "best_score", "best_epoch", "last_score", "note"]
    rows = [["1", "run", "2026-12-14", "1", "30", "120.0", "300", "cpu A", "0.5691", "30", "0.5600", "nothing"],
            ["2", "run", "2026-12-15", "31", "40", "60.0", "380", "cpu B", "0.6165", "39", "0.6100", "a build, at nice 19"],
            ["3", "run_l6", "2026-12-16", "1", "5", "60.0", "250", "cpu B", "0.6200", "4", "0.6190", "nothing"]]
    with (campaign / "sessions.csv").open("w", newline="") as f:
        csv.writer(f).writerows([fields, *rows])
    (campaign / "recipe_study_10min" / "table.md").write_text("# Study title\n\n| recipe | score |\n| --- | --- |\n"
                                                             "| bf16_cpu | 0.3676 |\n")
    card_dir = tmp_path / "models"
    card_dir.mkdir()
    (campaign / "next_phase_study_20min" / "table.md").write_text("# Study 2\n\n| recipe | score |\n| --- | --- |\n"
                                                                 "| l6_grown | 0.6600 |\n")
    (campaign / "ship_check_session3.md").write_text("# Ship check\n")
    lines = model_card.campaign_section(campaign, {"best_epoch": 4, "best_score": 0.62}, card_dir, "run_l6")
    text = "\n".join(lines)
    assert lines[0] == "## The campaign"
    assert "3 sessions of `tools/train/campaign.py` (4.0 h of training in all), in 2 phases: " \
           "`run` (sessions 1–2), `run_l6` (sessions 3–3)" in text
    assert "best checkpoint of `run_l6`: epoch 4, validation score 0.6200" in text
    assert "is not what ships" not in text, "the shipped checkpoint is the campaign's best"
    older = "\n".join(model_card.campaign_section(campaign, {"best_epoch": 39, "best_score": 0.6165}, card_dir, "run"))
    assert "The campaign's best validation score, 0.6200 (`run_l6` epoch 4), is not what ships" in older
    assert "![validation score over the campaign](../tools/campaign/curve.svg)" in text
    assert "| 1 | run | 2026-12-14 | 1–30 | 120.0 | 300 | cpu A | 0.5691 (30) | nothing |" in lines
    assert "| 3 | run_l6 | 2026-12-16 | 1–5 | 60.0 | 250 | cpu B | 0.6200 (4) | nothing |" in lines
    assert "| bf16_cpu | 0.3676 |" in text and "Study title" not in text, "the study's table, under the card's heading"
    assert "[ship_check_session3](../tools/campaign/ship_check_session3.md)" in text, "the ship checks, linked"
    assert ("Plateau reading (issue 13's done-when): +5.09 points over sessions 2–3 (best 0.5691 before them, "
            "0.6200 after); under 0.5 is a plateau: it does not hold.") in text
    assert "### The study behind the second phase" in lines and "| l6_grown | 0.6600 |" in text
    assert model_card.campaign_section(tmp_path / "none", {}, card_dir) == [], "no sessions, no section"


def test_online_training_data_is_described_as_the_generators_mix():
    cfg = {"online_config": "configs/dataset/train.toml,configs/dataset/live_wide.toml", "online_shares": [0.7, 0.3],
           "online_samples": 30000, "online_seed_base": 1000000}
    text = model_card.train_data(cfg, {})
    assert text == ("a fresh set of 30000 samples every epoch from the Rust generator (70 % `configs/dataset/train.toml`, "
                    "30 % `configs/dataset/live_wide.toml`; seed 1000000 + epoch)")
    fixed = model_card.train_data({"train_dir": "data/train", "train_shards": "0,4"}, {"train_samples": 20000})
    assert fixed == "`data/train` shards 0,4 (20000 samples)"


def _report(**values):
    import metrics

    m = {"f1_classif": 95.0, "f1_seg": 96.0, "size_mae_m": 0.05, "eg_mean_deg": 10.0, "eg_median_deg": 5.0,
         "acc_30deg": 92.0, **values}
    return {"gaps": metrics.gaps(m), "slices": {}, "latency_ms": 0.9,
            "segment_normal": {"segment": {"eg_mean_deg": 12.0, "eg_median_deg": 5.5, "acc_30deg": 91.0}}}


def test_every_target_is_listed_beside_its_measurement_with_what_it_misses_by():
    sweep = {"durations": [{"t_exec_s": 3.0, "class_accuracy_pct": 70.8}, {"t_exec_s": 5.0, "class_accuracy_pct": 91.0},
                           {"t_exec_s": 6.0, "class_accuracy_pct": 94.1}, {"t_exec_s": 12.0, "class_accuracy_pct": 100.0}]}
    outcomes = [{"correct": True}] * 49 + [{"correct": False}]
    demo = {"sent": [{}] * 50, "receivers": [
        {"placement": {"range_m": 2.0}, "outcomes": outcomes, "spurious": 0},
        {"placement": {"range_m": 4.0}, "outcomes": [{"correct": True}] * 50, "spurious": 2}]}
    lines = model_card.gap_section(_report(f1_classif=76.56, eg_median_deg=8.75), [], sweep, demo)
    assert lines[0] == "6 of the 18 measured targets are missed."
    assert "| test set | F1 classif (%) ↑ | 76.56 | ≥ 91.00 | **no**, short by 14.44 |" in lines
    assert "| test set | F1 seg (%) ↑ | 96.00 | ≥ 94.00 | yes |" in lines
    assert "| test set | Size MAE (m) ↓ | 0.0500 | ≤ 0.0600 | yes |" in lines
    assert "| test set | Median E_G (°) ↓ (normal head) | 8.75 | ≤ 6.00 | **no**, short by 2.75 |" in lines
    assert "| test set | Median E_G (°) ↓ (PCA of the segment) | 5.50 | ≤ 6.00 | yes |" in lines
    assert "| duration sweep | class accuracy (%) ↑ at T_exec 3 s | 70.8 | ≥ 90.0 | **no**, short by 19.2 |" in lines
    assert "| duration sweep | class accuracy (%) ↑ at T_exec 5 s | 91.0 | ≥ 90.0 | yes |" in lines
    assert "| duration sweep | class accuracy (%) ↑ at T_exec 6 s | 94.1 | ≥ 97.0 | **no**, short by 2.9 |" in lines
    assert "| demo, 50 messages | exact (%) ↑ at 2 m | 98.0 | ≥ 99.0 | **no**, short by 1.0 |" in lines
    assert "| demo, 50 messages | spurious readings ↓ at 4 m | 2 | ≤ 1 | **no**, short by 1 |" in lines
    assert "| demo, 50 messages | spurious readings ↓ at 2 m | 0 | ≤ 1 | yes |" in lines
    assert any(line.startswith("| inference | latency per window (ms) ↓") and line.endswith("| 0.90 | ≤ 2.00 | yes |")
               for line in lines)
    assert any(line.startswith("- F1 classif (%) ↑: ") for line in lines), "the curve's evidence for a missed test target"


def test_a_model_that_meets_every_target_says_so():
    lines = model_card.gap_section(_report(), [], {"durations": [{"t_exec_s": 7.2, "class_accuracy_pct": 99.0}]})
    assert lines[0] == "All 11 measured targets are met."
    assert not any("**no**" in line for line in lines)


def test_the_heldout_recipe_has_its_section_and_its_targets():
    def row(recipe, t, word, level=100.0, direction=100.0, misses=()):
        return {"recipe": recipe, "duration_s": t, "kinemes": 192, "exact %": min(word, level, direction),
                "word %": word, "level %": level, "direction %": direction, "found %": 100.0, "spurious": 0,
                "misses": list(misses)}
    heldout = [row("paper", 4.0, 53.6), row("paper", 5.0, 75.0), row("paper", 6.0, 99.5),
               row("paper", 8.0, 99.0, level=92.2, direction=99.5,
                   misses=[{"shape": "star"}, {"shape": "star"}, {"shape": "square"}]),
               row("ours", 8.0, 100.0)]
    rows = model_card.heldout_target_rows(heldout)
    assert [r[1] for r in rows] == ["word (class) accuracy (%) ↑ at T_exec 4 s", "word (class) accuracy (%) ↑ at T_exec 6 s",
                                    "word (class) accuracy (%) ↑ at T_exec 8 s", "level (%) ↑ at T_exec 8 s",
                                    "direction (%) ↑ at T_exec 8 s"], "no target at 5 s, none for our own plans"
    assert rows[0][4] == "**no**, short by 41.4" and rows[1][4] == "yes" and rows[3][4] == "**no**, short by 6.8"
    lines = model_card.heldout_section(heldout)
    assert lines[0].startswith("## Held-out recipe")
    assert "| paper | 4 | 192 | 53.6 | 53.6 | 100.0 | 100.0 | 100.0 | 0 |" in lines
    assert "Misses of the paper's kinemes at 8 s, by shape: star 2, square 1." in lines
    gap = model_card.gap_section(_report(), [], None, None, heldout)
    assert "| held-out recipe | level (%) ↑ at T_exec 8 s | 92.2 | ≥ 99.0 | **no**, short by 6.8 |" in gap
