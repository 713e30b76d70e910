"""Repository-relative paths in what the kit records (checkpoints, reports, the card)."""
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from paths import REPO, repo_config, repo_path  # noqa: E402


def test_paths_inside_the_repository_are_named_from_its_root(tmp_path):
    assert repo_path(REPO / "models" / "trajdecoder.onnx") == "models/trajdecoder.onnx"
    # train.py runs in tools/train, where the data is ../../data/...
    assert repo_path("../../data/live", cwd=REPO / "tools/train") == "data/live"
    assert repo_path("config/smoke.py", cwd=REPO / "tools/train") == "tools/train/config/smoke.py"
    outside = tmp_path / "elsewhere.onnx"
    assert repo_path(outside) == str(outside)
    assert repo_path("") == ""


def test_a_training_config_records_only_repository_paths():
    cfg = {"train_dir": "../../data/live", "val_dir": "", "out_dir": str(REPO / "out/run"),
           "init_ckpt": "../../out/x/best.pt", "config_files": ["config/live_finetune.py"], "k": 4}
    got = repo_config(cfg, cwd=REPO / "tools/train")
    assert got == {"train_dir": "data/live", "val_dir": "", "out_dir": "out/run", "init_ckpt": "out/x/best.pt",
                   "config_files": ["tools/train/config/live_finetune.py"], "k": 4}
    assert cfg["train_dir"] == "../../data/live", "the input is not modified"


def test_the_shipped_card_and_model_name_no_machine_paths():
    import json
    import re

    import onnx

    card = (REPO / "models/trajdecoder.md").read_text()
    assert not re.findall(r"`/[^`]*`", card), "absolute paths in the card"
    assert "`../" not in card
    meta = {p.key: p.value for p in onnx.load(str(REPO / "models/trajdecoder.onnx"), load_external_data=False)
            .metadata_props}
    cfg = json.loads(meta["training_config"])
    for k in ("train_dir", "val_dir", "out_dir", "init_ckpt"):
        assert not cfg[k].startswith(("/", "..")), (k, cfg[k])
