"""campaign.py: the first session starts from a shipped ONNX file, the next resumes the same run,
each leaves a row in sessions.csv and the curve is redrawn."""

from __future__ import annotations

import csv
import xml.etree.ElementTree as ET
from pathlib import Path

import campaign
import export

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


def test_two_sessions_continue_one_run(synthetic_dir, tmp_path, monkeypatch):
    shipped = tmp_path / "shipped.onnx"
    export.main(["--ckpt", str(FIXTURES / "tiny_model.pt"), "--out", str(shipped)])
    run = tmp_path / "campaign" / "run"
    config = tmp_path / "campaign_test.py"
    config.write_text(f"train_dir = {str(synthetic_dir)!r}\ntrain_shards = '0,1,2'\nval_dir = {str(synthetic_dir)!r}\n"
                      f"val_shards = '3'\nout_dir = {str(run)!r}\nbatch_size = 30\nmax_epochs = 6\n"
                      "optimizer = 'adamw'\nschedule = 'cosine'\nwarmup_steps = 2\nprogress = False\n"
                      "early_stop_patience = 1_000_000\n")
    for name, value in dict(CAMPAIGN=tmp_path / "campaign", RUN=run, SESSIONS=tmp_path / "campaign" / "sessions.csv",
                            CONFIG=config, SHIPPED=shipped).items():
        monkeypatch.setattr(campaign, name, value)
    # a budget shorter than any epoch: each session trains exactly one
    assert campaign.main(["--minutes", "0.0001", "--note", "test 1"]) == 0
    assert campaign.main(["--minutes", "0.0001", "--note", "test 2"]) == 0
    with (tmp_path / "campaign" / "sessions.csv").open() as f:
        sessions = list(csv.DictReader(f))
    assert [(s["session"], s["first_epoch"], s["last_epoch"], s["note"]) for s in sessions] == [
        ("1", "1", "1", "test 1"), ("2", "2", "2", "test 2")]
    with (run / "metrics.csv").open() as f:
        assert [r["epoch"] for r in csv.DictReader(f)] == ["1", "2"]
    assert not (tmp_path / "campaign" / "shipped_start.pt").exists(), "the imported start is not kept"
    svg = ET.parse(tmp_path / "campaign" / "curve.svg").getroot()
    assert svg.tag.endswith("svg") and "session 2" in ET.tostring(svg, encoding="unicode")
    assert "2 session(s), 2 epochs" in campaign.status()
