"""Paths as the repository names them, so that checkpoints, ONNX metadata, reports and the model card
are true on every machine (a path outside the repository is kept as given)."""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

# Training-config keys that hold paths (relative to the directory train.py runs in).
PATH_KEYS = ("train_dir", "val_dir", "out_dir", "init_ckpt", "config_files", "online_config", "swarmsign_bin")


def repo_path(p: str | Path, cwd: str | Path | None = None) -> str:
    """`p` (relative to `cwd`, default the working directory) relative to the repository root."""
    if str(p) == "":
        return ""
    q = Path(p)
    if not q.is_absolute():
        q = Path(cwd or Path.cwd()) / q
    try:
        return q.resolve().relative_to(REPO).as_posix()
    except ValueError:
        return str(p)


def repo_config(cfg: dict, cwd: str | Path | None = None) -> dict:
    """A copy of a training config with its path values made repository-relative."""
    out = dict(cfg)
    for k in PATH_KEYS:
        v = out.get(k)
        if isinstance(v, (list, tuple)):
            out[k] = [repo_path(x, cwd) for x in v]
        elif k == "online_config" and "," in str(v):  # a mix: a comma list of TOMLs
            out[k] = ",".join(repo_path(x.strip(), cwd) for x in str(v).split(","))
        elif isinstance(v, (str, Path)):
            out[k] = repo_path(v, cwd)
    return out
