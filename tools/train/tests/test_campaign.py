"""campaign.py: the first session starts from a shipped ONNX file, the next resumes the same run,
a next phase starts from the best checkpoint of the one before, each session leaves a row in
sessions.csv and the curve is redrawn."""

from __future__ import annotations

import csv
import xml.etree.ElementTree as ET
from pathlib import Path

import torch

import campaign
import export
import train
from configurator import configure

FIXTURES = Path(__file__).resolve().parents[1] / "fixtures"


def _phase_config(path: Path, data: Path, run: Path, max_epochs: int) -> Path:
    path.write_text(f"train_dir = {str(data)!r}\ntrain_shards = '0,1,2'\nval_dir = {str(data)!r}\n"
                    f"val_shards = '3'\nout_dir = {str(run)!r}\nbatch_size = 30\nmax_epochs = {max_epochs}\n"
                    "optimizer = 'adamw'\nschedule = 'cosine'\nwarmup_steps = 2\nprogress = False\n"
                    "early_stop_patience = 1_000_000\n")
    return path


def _campaign(tmp_path: Path, monkeypatch, phases: tuple) -> None:
    shipped = tmp_path / "shipped.onnx"
    export.main(["--ckpt", str(FIXTURES / "tiny_model.pt"), "--out", str(shipped)])
    for name, value in dict(CAMPAIGN=tmp_path / "campaign", SESSIONS=tmp_path / "campaign" / "sessions.csv",
                            SHIPPED=shipped, PHASES=phases).items():
        monkeypatch.setattr(campaign, name, value)


def _sessions(tmp_path: Path) -> list[dict]:
    with (tmp_path / "campaign" / "sessions.csv").open() as f:
        return list(csv.DictReader(f))


def test_two_sessions_continue_one_run(synthetic_dir, tmp_path, monkeypatch):
    run = tmp_path / "campaign" / "run"
    _campaign(tmp_path, monkeypatch, (("run", _phase_config(tmp_path / "c.py", synthetic_dir, run, 6)),))
    # a budget shorter than any epoch: each session trains exactly one
    assert campaign.main(["--minutes", "0.0001", "--note", "test 1"]) == 0
    assert campaign.main(["--minutes", "0.0001", "--note", "test 2"]) == 0
    assert [(s["session"], s["phase"], s["first_epoch"], s["last_epoch"], s["note"]) for s in _sessions(tmp_path)] == [
        ("1", "run", "1", "1", "test 1"), ("2", "run", "2", "2", "test 2")]
    with (run / "metrics.csv").open() as f:
        assert [r["epoch"] for r in csv.DictReader(f)] == ["1", "2"]
    assert not (tmp_path / "campaign" / "shipped_start.pt").exists(), "the imported start is not kept"
    svg = ET.parse(tmp_path / "campaign" / "curve.svg").getroot()
    assert svg.tag.endswith("svg") and "session 2" in ET.tostring(svg, encoding="unicode")
    assert "2 session(s), 2 epochs" in campaign.status() and "2 of 6 epochs" in campaign.status()
    assert campaign.best_checkpoint().parent == run


def test_a_next_phase_starts_from_the_best_of_the_last_and_may_grow_it(synthetic_dir, tmp_path, monkeypatch):
    first, second = tmp_path / "campaign" / "run", tmp_path / "campaign" / "run_l3"
    # the second phase's config says only what changes: the first's applies under it
    (tmp_path / "c2.py").write_text(f"out_dir = {str(second)!r}\nmax_epochs = 2\ngrow_layers = 3\n")
    _campaign(tmp_path, monkeypatch, (("run", _phase_config(tmp_path / "c1.py", synthetic_dir, first, 1)),
                                      ("run_l3", tmp_path / "c2.py")))
    # sessions.csv from before phases had no phase column: its rows are the first phase's
    (tmp_path / "campaign").mkdir()
    (tmp_path / "campaign" / "sessions.csv").write_text("session,date,first_epoch,last_epoch,wall_min,samples_per_s,"
                                                        "hardware,best_score,best_epoch,last_score,note\n")
    for i in range(4):  # one epoch each; the fourth finds every phase trained
        assert campaign.main(["--minutes", "0.0001", "--note", f"s{i + 1}"]) == 0
    assert [(s["phase"], s["first_epoch"], s["last_epoch"]) for s in _sessions(tmp_path)] == [
        ("run", "1", "1"), ("run_l3", "1", "1"), ("run_l3", "2", "2")]
    grown = torch.load(second / "ckpt.pt", weights_only=False)
    assert grown["model_args"]["n_layer"] == 3  # the tiny start model has 1 layer
    start = torch.load(first / "best.pt", weights_only=False)
    assert grown["model"]["embed.weight"].shape == start["model"]["embed.weight"].shape
    assert "every phase trained" in campaign.status() and "3 epochs" in campaign.status()
    assert campaign.best_checkpoint().name == "best.pt"
    svg = ET.parse(tmp_path / "campaign" / "curve.svg").getroot()
    assert len(svg.findall("{http://www.w3.org/2000/svg}polyline")) == 2, "one line per phase"
    labels = [t.text for t in svg.findall("{http://www.w3.org/2000/svg}text")]
    assert "run_l3" in labels and "session 3" in labels


def test_every_shipped_phase_is_a_valid_train_py_command():
    for i, (run, config) in enumerate(campaign.PHASES):
        start = None if i == 0 else campaign.CAMPAIGN / campaign.start_phase(i) / "best.pt"
        cmd = campaign.train_command(i, 90, start)
        cfg = dict(train.DEFAULTS)
        configure(cfg, cmd[2:])
        train.check_config(cfg)
        assert cfg["out_dir"] == f"campaign/{run}", run
        assert cfg["max_epochs"] == campaign.planned_epochs(config) > 0, run
        assert cfg["online_config"] and cfg["val_dir"], "every phase keeps the first phase's data and validation"


def test_the_3_layer_flown_phase_starts_from_the_3_layer_run_and_grows_nothing():
    i = [run for run, _ in campaign.PHASES].index("run_flown3")
    assert campaign.start_phase(i) == "run", "the shipped 3 layers, not run_flown's 6"
    assert campaign.start_phase(i - 1) == campaign.PHASES[i - 2][0], "the others: the phase before"
    cfg = dict(train.DEFAULTS)
    configure(cfg, campaign.train_command(i, 90, campaign.CAMPAIGN / "run" / "best.pt")[2:])
    assert cfg["grow_layers"] == 0 and cfg["init_ckpt"].endswith("run/best.pt")
    assert cfg["online_config"] == train_flown_mix() and cfg["online_seed_base"] == 4_000_000


def train_flown_mix() -> str:
    """run_flown's data mix, as its config gives it."""
    cfg = dict(train.DEFAULTS)
    i = [run for run, _ in campaign.PHASES].index("run_flown")
    configure(cfg, campaign.train_command(i, 90, None)[2:])
    return cfg["online_config"]


def test_a_session_can_pin_the_generator_binary(tmp_path):
    cfg = dict(train.DEFAULTS)
    configure(cfg, campaign.train_command(0, 90, None, str(tmp_path / "swarmsign"))[2:])
    assert cfg["swarmsign_bin"] == str(tmp_path / "swarmsign")
    configure(cfg := dict(train.DEFAULTS), campaign.train_command(0, 90, None)[2:])
    assert cfg["swarmsign_bin"] == "", "no pin: online.py picks target/release, else target/debug"


def test_the_plateau_reading_compares_the_best_before_and_after_the_last_two_sessions():
    rows = [{"session": str(i), "best_score": s} for i, s in enumerate(("0.6400", "0.6524", "0.6463", "0.6534"), 1)]
    assert campaign.plateau_line(rows) == ("+0.10 points over sessions 3–4 (best 0.6524 before them, 0.6534 after); "
                                           "under 0.5 is a plateau: it holds")
    rows[-1]["best_score"] = "0.6600"
    assert campaign.plateau_line(rows) == ("+0.76 points over sessions 3–4 (best 0.6524 before them, 0.6600 after); "
                                           "under 0.5 is a plateau: it does not hold")
    rows[1]["best_score"] = "0.6300"
    assert campaign.plateau_line(rows).startswith("+2.00 points over sessions 3–4 (best 0.6400 before them"), \
        "the best of every session before the two"
    assert campaign.plateau_line(rows[:2]) == "not readable before 3 sessions"


def test_the_stray_phase_fine_tunes_the_shipped_weights_on_half_flown_half_paper_data():
    i = [run for run, _ in campaign.PHASES].index("run_stray")
    assert campaign.start_phase(i) == "run", "the shipped 3 layers"
    cfg = dict(train.DEFAULTS)
    configure(cfg, campaign.train_command(i, 90, campaign.CAMPAIGN / "run" / "best.pt")[2:])
    assert cfg["online_config"] == train_flown_mix() and tuple(cfg["online_shares"]) == (0.5, 0.5)
    assert cfg["grow_layers"] == 0 and cfg["online_seed_base"] == 5_000_000 and cfg["max_epochs"] == 24
