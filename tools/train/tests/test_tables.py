"""tables.py and config/tables/: every row's config loads and differs from the Transformer's where the
paper's row does, the tables cover the paper's columns, and the command end to end on the synthetic
set with a budget of a few hundredths of a second (every row one epoch), resuming to a no-op."""

from __future__ import annotations

import itertools
import json
import os
from pathlib import Path

import pytest

import tables
import train
import train_images
from configurator import configure
from model import FEATURE_DIMS

SCRIPTS = {tables.DECODER: train, tables.IMAGES: train_images}


def _config(name: str) -> dict:
    """A row's config as its script sees it: the defaults, base.py, then the row's file."""
    module = SCRIPTS[tables.ROWS[name]]
    cfg = dict(module.DEFAULTS)
    configure(cfg, [str(tables.CONFIGS / "base.py"), str(tables.CONFIGS / f"{name}.py")])
    module.check_config(cfg)
    return cfg


def _changed(name: str, reference: str) -> dict:
    a, b = _config(name), _config(reference)
    return {k: v for k, v in a.items() if v != b[k] and k != "config_files"}


def test_every_row_has_a_config_and_every_config_is_a_row():
    files = {p.stem for p in tables.CONFIGS.glob("*.py")} - {"base"}
    assert files == set(tables.ROWS)
    assert {c.row for t in tables.TABLES for c in t.columns} == set(tables.ROWS)
    assert [len(t.columns) for t in tables.TABLES] == [6, 7, 5]  # 4 + 2 gt-normal image rows, 7 inputs, 5 heads
    assert all(len(c.paper) == len(tables.METRICS) for t in tables.TABLES for c in t.columns)


def test_the_rows_differ_from_the_transformer_as_the_paper_s_columns_do():
    transformer = _config("transformer")
    assert transformer["arch"] == "transformer" and transformer["features"] == ("pos", "relpos", "orient")
    assert transformer["train_shards"] == "0,4,8" and transformer["val_shards"] == "9"
    assert _changed("lstm", "transformer") == {"arch": "lstm"}
    inputs = [_config(n)["features"] for n in tables.ROWS if n.startswith("inputs_")] + [transformer["features"]]
    every_subset = {c for r in (1, 2, 3) for c in itertools.combinations(FEATURE_DIMS, r)}
    assert set(inputs) == every_subset and len(inputs) == 7
    for name in (n for n in tables.ROWS if n.startswith("inputs_")):
        assert set(_changed(name, "transformer")) == {"features"}, name
    heads = {n: {h for h in ("cls", "seg", "size", "normal") if _config(n)[f"w_{h}"] > 0}
             for n in tables.ROWS if n.startswith("heads_")}
    assert heads == {"heads_classif": {"cls"}, "heads_classif_seg": {"cls", "seg"},
                     "heads_classif_size": {"cls", "size"}, "heads_classif_normal": {"cls", "normal"}}
    for name in heads:
        assert set(_changed(name, "transformer")) <= {"w_seg", "w_size", "w_normal"}, name
    image_rows = [n for n, script in tables.ROWS.items() if script == tables.IMAGES]
    images = {n: (_config(n)["arch"], _config(n)["normal_source"]) for n in image_rows}
    assert images == {"resnet32": ("resnet32", "pca"), "vit": ("vit", "pca"), "resnet32_gt": ("resnet32", "gt"),
                      "vit_gt": ("vit", "gt")}
    assert _changed("vit", "resnet32") == {"arch": "vit"}
    assert _changed("resnet32_gt", "resnet32") == {"normal_source": "gt"}
    # the base's data and optimisation reach the image rows unchanged
    assert {k: _config("vit")[k] for k in ("train_shards", "val_shards", "batch_size", "amp_cpu")} == {
        k: transformer[k] for k in ("train_shards", "val_shards", "batch_size", "amp_cpu")}


def test_overrides_go_to_the_rows_whose_script_has_the_key():
    shared = tables.parse_sets(["num_threads=2", "image_size=32", "d_head=8"])
    assert tables.overrides_for(tables.DECODER, shared) == {"num_threads": "2", "d_head": "8"}
    assert tables.overrides_for(tables.IMAGES, shared) == {"num_threads": "2", "image_size": "32"}
    with pytest.raises(ValueError, match="neither"):
        tables.parse_sets(["nonsense=1"])


def _in_process(calls: list):
    """tables.launch, without a process per row: the script's main() here."""
    def launch(cmd: list[str]) -> int:
        calls.append(Path(cmd[1]).name)
        SCRIPTS[Path(cmd[1]).name].main(cmd[2:])
        return 0
    return launch


def test_the_command_fills_every_row_and_a_rerun_skips_them(synthetic_dir, tmp_path, monkeypatch, capsys):
    out, md = tmp_path / "runs", tmp_path / "tables.md"
    tiny = [f"train_dir={synthetic_dir}", "train_shards=", "val_dir=", "val_shards=", "val_fraction=0.2",
            "d_model=16", "n_head=2", "n_layer=1", "d_ff=32", "d_head=16", "batch_size=48", "image_size=16",
            "num_threads=1", "amp_cpu=False"]
    argv = ["--minutes", "0.0005", "--out", str(out), "--md", str(md), "--test", str(synthetic_dir),
            *(f"--set={kv}" for kv in tiny)]
    assert tables.main(argv + ["--dry-run"]) == 0
    assert not out.exists() and not md.exists(), "a dry run writes nothing"
    calls: list = []
    monkeypatch.setattr(tables, "launch", _in_process(calls))
    assert tables.main(argv) == 0
    assert calls.count(tables.IMAGES) == 4 and len(calls) == len(tables.ROWS)
    text = md.read_text()
    for t in tables.TABLES:
        assert f"## {t.title}" in text
    assert "–" not in text and "not trained yet" not in text, "every row filled"
    assert "0.0005 min of wall clock per row" in text and "(CPU" in text  # "(CPU, bf16)" where it has bf16
    transformer = json.loads((out / "transformer" / "eval_test.json").read_text())
    f1 = tables.fmt(transformer["metrics"]["f1_classif"], "f1_classif")
    assert f"| F1 classif (%) ↑ | {f1} (91.13) |" in text
    for row in ("lstm", "resnet32"):  # a decoder row and an image row
        source = next(line for line in text.splitlines()
                      if f"`{tables.repo_path(out / row / 'eval_test.json')}`" in line)
        assert " samples/s in its last epoch on " in source and "(CPU" in source, f"{row}: where and how fast"
    seg_rows = [line for line in text.splitlines() if line.startswith("| F1 seg")]
    assert [r.count("X") for r in seg_rows] == [4, 0, 3]  # the image columns; the heads without segmentation
    # everything done: nothing trains or measures again
    calls.clear()
    capsys.readouterr()
    assert tables.main(argv) == 0
    assert calls == []
    said = capsys.readouterr().out
    assert said.count("skipped") == len(tables.ROWS) and said.count("measured, kept") == len(tables.ROWS)


def test_a_missing_test_set_stops_before_any_training(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(tables, "launch", lambda cmd: pytest.fail("trained without a test set"))
    assert tables.main(["--test", str(tmp_path / "none"), "--out", str(tmp_path)]) == 2
    assert "configs/dataset/test.toml" in capsys.readouterr().out


def test_a_row_measured_elsewhere_needs_no_checkpoint(tmp_path):
    run = tmp_path / "lstm"
    run.mkdir()
    assert not tables.measured(run)
    (run / "eval_test.json").write_text("{}")
    assert tables.measured(run), "the committed measurement, its checkpoints not committed"
    (run / "best.pt").write_text("newer weights")
    os.utime(run / "eval_test.json", (1, 1))
    assert not tables.measured(run), "a checkpoint newer than the measurement is measured again"
